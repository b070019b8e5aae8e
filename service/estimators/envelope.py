"""The training envelope of a learned model: which input channels a sample leaves, and how far.

Used for the per-channel `WrenchEstimate.out_of_range` mask and the rule that widens the answer's sigma there.

Envelope: channel c was seen in training within [low_c, high_c] (the min/max its bundle stores). A sample is out of
range on c when x_c < low_c - tol · span_c or x_c > high_c + tol · span_c, with span_c = high_c - low_c (1 channel
unit where the channel was constant in training, the convention of `scaling.MinMax.fit`) and tol the estimator's
stated tolerance (a fraction of the span; 0 = strict).

Distance outside, in units of the training span: d_c = max(0, low_c - tol·span_c - x_c, x_c - high_c - tol·span_c)
/ span_c, and per sample d = max_c d_c. The calibrated half-widths widen by

    sigma_out = sigma · (1 + SIGMA_GROWTH · d)

(SIGMA_GROWTH = 10: a sample one tenth of a training span beyond the tolerance band doubles its interval). The
factor is 1 exactly wherever no channel is out of range, so intervals calibrated inside the envelope are unchanged
there, and it grows monotonically with the distance outside. It is a stated rule, not a calibration: no data outside
the envelope was available to fit it (the networks are extrapolating there; their error is unbounded in principle).

Hot path (1 kHz streams): bounds and 1/span are precomputed at load; a sample costs two vectorised compares, and the
distance is computed only for the rows that leave the envelope.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

#: sigma_out = sigma · (1 + SIGMA_GROWTH · d), d = the distance outside the envelope in training spans.
SIGMA_GROWTH = 10.0


@dataclass(frozen=True)
class InputEnvelope:
    """Per-channel training range [low, high] (channel units) with a tolerance of `tolerance` · span on each side."""

    channels: tuple[str, ...]
    low: np.ndarray
    high: np.ndarray
    tolerance: float = 0.0
    lower_bound: np.ndarray = field(init=False, repr=False)
    upper_bound: np.ndarray = field(init=False, repr=False)
    inv_span: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        low = np.asarray(self.low, dtype=float).reshape(-1)
        high = np.asarray(self.high, dtype=float).reshape(-1)
        if low.shape != (len(self.channels),) or high.shape != low.shape:
            raise ValueError(f"envelope: {len(self.channels)} channels, {low.size} low and {high.size} high bounds")
        if np.any(high < low):
            bad = self.channels[int(np.argmax(high < low))]
            raise ValueError(f"envelope: channel {bad} has max < min")
        if not self.tolerance >= 0:
            raise ValueError(f"envelope: tolerance must be >= 0, got {self.tolerance}")
        span = np.where(high - low > 0, high - low, 1.0)
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", high)
        object.__setattr__(self, "lower_bound", low - self.tolerance * span)
        object.__setattr__(self, "upper_bound", high + self.tolerance * span)
        object.__setattr__(self, "inv_span", 1.0 / span)

    @property
    def size(self) -> int:
        return len(self.channels)

    def mask(self, x: np.ndarray) -> np.ndarray:
        """[N, C] bool: channel c of sample i outside its tolerance band (x [N, C] in channel order)."""
        return (x < self.lower_bound) | (x > self.upper_bound)

    def distance(self, x: np.ndarray) -> np.ndarray:
        """[N] d = max_c of the distance beyond the tolerance band in units of the channel's training span (>= 0)."""
        below = (self.lower_bound - x) * self.inv_span
        above = (x - self.upper_bound) * self.inv_span
        return np.maximum(np.maximum(below, above).max(axis=1, initial=0.0), 0.0)

    def check(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """(mask [N, C], distance [N] or None when no sample leaves the envelope: the common, cheap case)."""
        m = self.mask(x)
        if not m.any():
            return m, None
        return m, self.distance(x)

    def names_out(self, mask_row: np.ndarray) -> list[str]:
        """The channel names a mask row marks."""
        return [c for c, bad in zip(self.channels, mask_row, strict=True) if bad]

    @staticmethod
    def concat(parts: Sequence[InputEnvelope]) -> InputEnvelope:
        """One envelope over the channels of several (each keeps its bounds; the tolerance must agree)."""
        tols = {p.tolerance for p in parts}
        if len(tols) > 1:
            raise ValueError(f"envelope: cannot join tolerances {sorted(tols)}")
        return InputEnvelope(tuple(c for p in parts for c in p.channels),
                             np.concatenate([p.low for p in parts]), np.concatenate([p.high for p in parts]),
                             tols.pop() if tols else 0.0)


def widening(distance: np.ndarray | None, n: int) -> np.ndarray:
    """[N] factor 1 + SIGMA_GROWTH · d (all ones when `distance` is None)."""
    if distance is None:
        return np.ones(n)
    return 1.0 + SIGMA_GROWTH * distance


def widen_sigma(sigma: np.ndarray | None, distance: np.ndarray | None) -> np.ndarray | None:
    """sigma [N, k] · (1 + SIGMA_GROWTH · d)[:, None]; sigma itself (the same array) where nothing is out of range."""
    if sigma is None or distance is None:
        return sigma
    return sigma * (1.0 + SIGMA_GROWTH * distance)[:, None]


def joint_channel_names(prefix: str, n: int) -> tuple[str, ...]:
    """prefix_1..prefix_n (1-based, as the wire and the tables number joints)."""
    return tuple(f"{prefix}_{k + 1}" for k in range(n))
