"""Significance of a per-block difference: whether one fit beats another over the recording's time blocks.

The time blocks are the diagnosis' units of independent evidence (a residual is correlated within a block, far less
between blocks). For per-block differences d_b (e.g. SSE of fit A minus SSE of fit B, one value per block), the
significance is the larger of

- the paired t statistic mean(d) / (std(d) / sqrt(B)), and
- the z score of Wilcoxon's signed-rank statistic, which stays large when the difference is real but sits in some
  blocks only (a joint loaded or fast part of the time, a warm-up over the first blocks, friction shapes that
  differ only near velocity reversals) while the t statistic's standard error grows with the spread.
"""

from __future__ import annotations

import numpy as np


def wilcoxon_z(d: np.ndarray) -> float:
    """z score of Wilcoxon's signed-rank statistic of d (normal approximation; zeros dropped, 0 below 2 values)."""
    d = d[d != 0]
    m = len(d)
    if m < 2:
        return 0.0
    ranks = np.empty(m)
    order = np.argsort(np.abs(d), kind="stable")
    ranks[order] = np.arange(1, m + 1)
    w = float(ranks[d > 0].sum())
    mu = m * (m + 1) / 4.0
    sd = np.sqrt(m * (m + 1) * (2 * m + 1) / 24.0)
    return (w - mu) / sd


def paired_t(d: np.ndarray) -> float:
    """mean(d) / (std(d) / sqrt(len(d))); inf for a positive constant d, 0 for a non-positive one or one value."""
    if len(d) < 2:
        return 0.0
    se = float(d.std(ddof=1) / np.sqrt(len(d)))
    mean = float(d.mean())
    return mean / se if se > 0 else (np.inf if mean > 0 else 0.0)


def significance(d: np.ndarray) -> float:
    """The larger of the paired t and Wilcoxon's z of the per-block differences d [blocks]."""
    d = np.asarray(d, float)
    d = d[np.isfinite(d)]
    return max(paired_t(d), wilcoxon_z(d))
