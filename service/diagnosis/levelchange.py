"""Does a named friction level change over the recording? A check of what the library's friction laws cannot say.

Every friction law of the library has constant coefficients. A drive's friction is not constant over a long run:
the lubricant's viscosity falls as a gearbox warms up (the Coulomb and viscous levels of harmonic drives drop by
tens of per cent over the first tens of minutes of motion), and wear or a load cycle change it too. A constant
level fitted to such a recording is the level's average: the name (friction at that joint) is right, but what
remains, s(qd_k)·(c(t) - c̄), is systematic, and below the remainder's noise-floor test when the change is a few
per cent of the level.

The check, per joint k with a named friction law (moving recordings): the final remainder r_k (channel unit) is
regressed on nuisance columns N = [1, s, qd, s·|qd|] (what a mis-shaped constant law leaves; s the sign shape the
friction fit chose) and on the level-change probes P = [s·τ, s·τ²], τ = (t - t_0)/T - 1/2 the normalised time, by
least squares on the fitting blocks. On the held-out blocks, the share of the remainder the probes remove beyond
the nuisance fit, and its significance over those blocks (per-block SSE differences, t statistic), decide: a
share >= MIN_SHARE with t >= MIN_T means the level changes over the recording, and the joint is reported
unexplained with the change of the level from the start to the end (in the channel unit).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from service.diagnosis.data import Prepared
from service.diagnosis.shape import sign_shape

#: Least share of the held-out remainder's squared sum the level-change probes must remove beyond the nuisance fit.
MIN_SHARE = 0.05
#: Least t statistic of the per-block improvement on the held-out blocks.
MIN_T = 3.0


def level_changes(prep: Prepared, residual: np.ndarray, shapes: dict[int, dict[str, Any]]) -> list[dict[str, Any]]:
    """Joints (0-based) whose named friction level changes over the recording: one dict per joint that fails."""
    if prep.static or not shapes:
        return []
    t = np.asarray(prep.t, float)
    span = float(t.max() - t.min())
    if span <= 0:
        return []
    tau = (t - t.min()) / span - 0.5
    hold = np.asarray(prep.holdout, bool)
    fit = ~hold
    blocks = np.asarray(prep.block)
    out = []
    for j, sh in shapes.items():
        qd = prep.qd[:, j]
        s = sign_shape(qd, sh["best_shape"], float(sh["best_transition"]))
        N = np.stack([np.ones_like(s), s, qd, s * np.abs(qd)], axis=1)
        P = np.stack([s * tau, s * tau**2], axis=1)
        X = np.concatenate([N, P], axis=1)
        r = residual[:, j]
        if fit.sum() <= X.shape[1] or hold.sum() <= X.shape[1]:
            continue
        beta_n = np.linalg.lstsq(N[fit], r[fit], rcond=None)[0]
        beta_x = np.linalg.lstsq(X[fit], r[fit], rcond=None)[0]
        e_n = (r - N @ beta_n)[hold] ** 2
        e_x = (r - X @ beta_x)[hold] ** 2
        sse_n = float(e_n.sum())
        if sse_n <= 0:
            continue
        share = (sse_n - float(e_x.sum())) / sse_n
        ids = np.unique(blocks[hold])
        d = np.array([np.sum(e_n[blocks[hold] == b] - e_x[blocks[hold] == b]) for b in ids])
        t_stat = float(d.mean() / (d.std(ddof=1) / np.sqrt(len(d)))) if len(d) > 2 and d.std(ddof=1) > 0 else 0.0
        if share >= MIN_SHARE and t_stat >= MIN_T:
            # the s-column's level c(tau) = ... + a tau + b tau²: c(1/2) - c(-1/2) = a (the tau² terms cancel)
            a = beta_x[4]
            out.append({"joint": f"j{j + 1}", "index": int(j), "share": float(share), "t": t_stat,
                        "change": float(a), "unit": prep.unit[j]})
    return out
