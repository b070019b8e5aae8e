"""Per-axis uncertainty calibrated on held-out data (split conformal, locally scaled).

The half-width of the 90 % interval of axis a is c_a · s_a(x), with s_a(x) = 0.5 + 0.5 · rho_a(x) / median(rho_a)
and rho_a(x) = the norm of row a of pinv(J^T): how much joint-torque error reaches wrench axis a at this pose
(large near singularities). c_a is the conformal quantile of |e_a| / s_a(x) on a calibration set, so that on
exchangeable data at least 90 % of errors fall inside (Vovk et al. 2005; Lei et al. 2018 for the scaled form).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def pinv_row_norms(U: np.ndarray, s: np.ndarray, damping: float | np.ndarray = 0.0) -> np.ndarray:
    """Row norms [N, 6] of pinv(J^T) = U diag(1/s) V^T (damped: s/(s² + lambda²)); V orthonormal drops out.

    `damping` is lambda, one value or one per sample [N] (0 on the rows a damped solve leaves exact).
    """
    lam = np.asarray(damping, dtype=float)
    lam2 = lam[:, None] ** 2 if lam.ndim == 1 else lam**2
    with np.errstate(divide="ignore", invalid="ignore"):
        gain = np.where(s > 0, s / (s**2 + lam2), 0.0)
    return np.sqrt(np.einsum("nij,nj->ni", U**2, gain**2))


@dataclass(frozen=True)
class ConformalIntervals:
    """Calibrated per-axis intervals: half_width = scale_a · (0.5 + 0.5 · rho_a / rho_ref_a)."""

    level: float  # nominal coverage, e.g. 0.9
    scale: tuple[float, ...]  # c_a, per wrench axis (N or N·m)
    rho_ref: tuple[float, ...]  # median pinv row norm on the calibration set, per axis

    def local_scale(self, rho: np.ndarray) -> np.ndarray:
        return 0.5 + 0.5 * rho / np.asarray(self.rho_ref)

    def half_width(self, rho: np.ndarray) -> np.ndarray:
        return np.asarray(self.scale) * self.local_scale(rho)

    @staticmethod
    def calibrate(errors: np.ndarray, rho: np.ndarray, level: float = 0.9) -> ConformalIntervals:
        """Fit from held-out absolute errors [N, 6] and the matching pinv row norms [N, 6]."""
        errors = np.abs(np.asarray(errors, dtype=float))
        n = errors.shape[0]
        if n < 20:
            raise ValueError(f"conformal calibration needs at least 20 held-out samples, got {n}")
        rho_ref = np.median(rho, axis=0)
        rho_ref = np.where(rho_ref > 0, rho_ref, 1.0)
        scores = errors / (0.5 + 0.5 * rho / rho_ref)
        # Finite-sample conformal quantile: the ceil((n + 1) level)-th smallest score.
        k = min(n, int(np.ceil((n + 1) * level)))
        scale = np.sort(scores, axis=0)[k - 1]
        return ConformalIntervals(level, tuple(float(x) for x in scale), tuple(float(x) for x in rho_ref))

    def coverage(self, errors: np.ndarray, rho: np.ndarray) -> np.ndarray:
        """Fraction of |errors| [N, 6] inside the intervals, per axis."""
        return np.mean(np.abs(errors) <= self.half_width(rho), axis=0)

    def to_dict(self) -> dict[str, object]:
        return {"kind": "conformal", "level": self.level, "scale": list(self.scale), "rho_ref": list(self.rho_ref)}

    @staticmethod
    def from_dict(d: dict[str, object]) -> ConformalIntervals:
        return ConformalIntervals(float(d["level"]), tuple(d["scale"]), tuple(d["rho_ref"]))  # type: ignore[arg-type]
