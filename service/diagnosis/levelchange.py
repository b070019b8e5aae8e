"""Does a named friction level change over the recording? A check of what the library's friction laws cannot say.

Every friction law of the library has constant coefficients. A drive's friction is not constant over a long run:
the lubricant's viscosity falls as a gearbox warms up (the Coulomb and viscous levels of harmonic drives drop by
tens of per cent over the first tens of minutes of motion), and wear or a load cycle change it too. A constant
level fitted to such a recording is the level's average: the name (friction at that joint) is right, but what
remains, s(qd_k)·(c(t) - c̄), is systematic, and below the remainder's noise-floor test when the change is a few
per cent of the level.

The check, per joint k with a named friction law of any kind (moving recordings): the final remainder r_k (channel
unit) is regressed on nuisance columns N = [1, s, qd, s·|qd|] (what a mis-shaped constant law leaves; s the sign
shape the friction fit chose, or the twin's) and on level-change probes by least squares. The probes are either a
slow drift, P = [s·τ, s·τ²] with τ = (t - t_0)/span - 1/2 the normalised time, or a first-order warm-up, P =
[s·exp(-(t - t_0)/T)] with T = WARMUP_FRACTIONS x the span (a gearbox's lubricant warms with a thermal time
constant). Each time block is judged by a fit on all the others (leave one block out; the probe set with the
smallest SSE on the others is used): the share of the remainder's squared sum the probes remove beyond the nuisance
fit, over all blocks, and the significance of the per-block improvements (the larger of the paired t statistic and
Wilcoxon's signed-rank z) decide. A share >= MIN_SHARE with t >= MIN_T means the level changes over the recording,
and the joint is reported unexplained with the change of the level from the first to the last sample (in the channel
unit). Every block is judged, not only the held-out ones: a warm-up is over after the first few blocks, and the
held-out blocks alone hold one or two of them.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from service.diagnosis.blocks import significance
from service.diagnosis.data import Prepared
from service.diagnosis.shape import sign_shape
from service.sim.effects.friction import V_SMOOTH

#: Least share of the held-out remainder's squared sum the level-change probes must remove beyond the nuisance fit.
MIN_SHARE = 0.05
#: Least t statistic of the per-block improvement on the held-out blocks.
MIN_T = 3.0
#: Warm-up time constants tried, as fractions of the recording's span.
WARMUP_FRACTIONS = (0.1, 0.2, 0.4)


def level_changes(prep: Prepared, residual: np.ndarray, shapes: dict[int, dict[str, Any]],
                  friction_joints: set[int] | frozenset[int] = frozenset()) -> list[dict[str, Any]]:
    """Joints (0-based) whose named friction level changes over the recording: one dict per joint that fails.

    The joints checked: those with a friction shape (`shape.joint_shapes`, whose best sign shape is used) and the
    other `friction_joints` (a load-dependent friction or backlash named there), with the twin's sign shape.
    """
    shapes = dict(shapes) | {j: {"best_shape": "tanh", "best_transition": V_SMOOTH}
                             for j in friction_joints if j not in shapes}
    if prep.static or not shapes:
        return []
    t = np.asarray(prep.t, float)
    span = float(t.max() - t.min())
    if span <= 0:
        return []
    tau = (t - t.min()) / span - 0.5
    blocks = np.asarray(prep.block)
    out = []
    for j, sh in shapes.items():
        qd = prep.qd[:, j]
        s = sign_shape(qd, sh["best_shape"], float(sh["best_transition"]))
        N = np.stack([np.ones_like(s), s, qd, s * np.abs(qd)], axis=1)
        # (probe columns, level change from the first to the last sample per unit of the first probe coefficient):
        # drift c(tau) = ... + a tau + b tau² changes by a; warm-up a exp(-(t - t_0)/T) by a (exp(-span/T) - 1)
        probe_sets = [(np.stack([s * tau, s * tau**2], axis=1), 1.0)] + [
            ((s * np.exp(-(t - t.min()) / (k * span)))[:, None], float(np.exp(-1.0 / k) - 1.0))
            for k in WARMUP_FRACTIONS]
        designs = [np.concatenate([N, P], axis=1) for P, _ in probe_sets]
        r = residual[:, j]
        ids = np.unique(blocks)
        if len(ids) < 4 or len(r) <= 4 * (N.shape[1] + 2):
            continue
        d, sse_n, sse_x = [], 0.0, 0.0
        for b in ids:  # leave one block out: fit on the others, judge on it
            on, off = blocks == b, blocks != b
            e_n = (r - N @ np.linalg.lstsq(N[off], r[off], rcond=None)[0])[on] ** 2
            e_x = min(((r - X @ np.linalg.lstsq(X[off], r[off], rcond=None)[0]) for X in designs),
                      key=lambda e: float(np.sum(e[off] ** 2)))[on] ** 2
            d.append(float(e_n.sum() - e_x.sum()))
            sse_n += float(e_n.sum())
            sse_x += float(e_x.sum())
        if sse_n <= 0:
            continue
        share = (sse_n - sse_x) / sse_n
        dd = np.asarray(d)
        # Wilcoxon's z beside the t: a warm-up's gain sits in the first blocks only.
        t_stat = significance(dd)
        # The change reported: the probe set that fits all blocks best.
        trials = []
        for X, (_, per_unit) in zip(designs, probe_sets, strict=True):
            beta = np.linalg.lstsq(X, r, rcond=None)[0]
            trials.append((float(np.sum((r - X @ beta) ** 2)), float(beta[N.shape[1]]) * per_unit))
        change = min(trials, key=lambda x: x[0])[1]
        if share >= MIN_SHARE and t_stat >= MIN_T:
            out.append({"joint": f"j{j + 1}", "index": int(j), "share": float(share), "t": float(t_stat),
                        "change": change, "unit": prep.unit[j]})
    return out
