"""Min-max scaling of network inputs and outputs, shared by training (service.learning) and the runtime estimators.

x_n = 2 (x - low) / (high - low) - 1 maps the fitted range to [-1, 1] (seed 001 §5.2, seed 004 §3); as an output
scale the same map is y = y_n · std + mean with mean = (high + low) / 2 and std = (high - low) / 2, the form the
bundle manifest stores.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class MinMax:
    """x_n = 2 (x - low) / (high - low) - 1, per feature.

    `fit` widens a constant feature to low - 1 .. high + 1, so it maps to 0 instead of dividing by zero.
    """

    low: np.ndarray
    high: np.ndarray

    @staticmethod
    def fit(x: np.ndarray) -> MinMax:
        lo, hi = np.min(x, axis=0), np.max(x, axis=0)
        flat = hi - lo <= 1e-12 * np.maximum(1.0, np.abs(hi))
        return MinMax(np.where(flat, lo - 1.0, lo), np.where(flat, hi + 1.0, hi))

    def transform(self, x: np.ndarray) -> np.ndarray:
        return 2.0 * (x - self.low) / (self.high - self.low) - 1.0

    def inverse(self, z: np.ndarray) -> np.ndarray:
        return (z + 1.0) * 0.5 * (self.high - self.low) + self.low

    @property
    def mean(self) -> np.ndarray:
        """As an output scale y = y_n · std + mean."""
        return 0.5 * (self.high + self.low)

    @property
    def std(self) -> np.ndarray:
        return 0.5 * (self.high - self.low)
