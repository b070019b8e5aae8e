"""How far the gap shrinks: held-out residual before/after, and the downstream wrench error of an estimator.

The estimator, unless a bundle is given, is the model-based Jacobian-transpose estimator (PFEM generalised to
motion): F = pinv(J^T) (tau_free - tau_measured), J the nominal flange Jacobian in flange axes, tau_free the joint
torque its model predicts without contact. "Trained on the nominal simulation" takes tau_free from the nominal
rigid-body model; "trained on the effect-added simulation" takes it from the digital twin with the fitted effects
(a free-motion re-simulation), and divides the contact part by the fitted sensing gain (sensor_gain,
current_constant) as an estimator trained on that twin would. With a bundle, its own estimator runs once on the
recorded inputs and once on inputs from which the twin's fitted effects are removed (what the nominal robot would
have measured) — the same estimator with and without the effects compensated. Both are scored against the
recording's ground-truth wrench (or against no contact, when the recording has none) on the held-out rows; poses
whose Jacobian is near singular (sigma_min / sigma_max < 0.05) are left out of the wrench figures.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from service.diagnosis.data import Prepared
from service.estimators.base import WRENCH_AXES, JointInputs
from service.estimators.jacobian import WEAK_DIRECTION_RATIO, observability
from service.physics.core import Physics
from service.sim.effects.drive import CurrentConstant
from service.sim.effects.sensor import SensorGain


def sensing_gain(effects: list[Any], dof: int) -> np.ndarray:
    """Product of the fitted channel scale factors per joint (sensor gain, 1 / torque-constant factor)."""
    g = np.ones(dof)
    for e in effects:
        if isinstance(e, SensorGain):
            g = g * e.joint("gain")
        elif isinstance(e, CurrentConstant):
            g = g / e.factor()
    return g


def pfem(J: np.ndarray, tau_ext: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """F = pinv(J^T) tau_ext in the SVD basis (`jacobian.observability`); ok [N] = not near singular."""
    U, s, Vt = observability(J)
    k = min(6, J.shape[2])
    proj = np.einsum("nij,nj->ni", Vt[:, :k, :], tau_ext)
    sk = s[:, :k]
    with np.errstate(divide="ignore", invalid="ignore"):
        gain = np.where(sk > 0, 1.0 / sk, 0.0)
    F = np.einsum("nij,nj->ni", U[:, :, :k], gain * proj)
    ok = (s / np.maximum(s[:, :1], 1e-300)).min(axis=1) >= WEAK_DIRECTION_RATIO
    return F, ok


def residual_rms(prep: Prepared, before: np.ndarray, after: np.ndarray) -> dict[str, Any]:
    """Per-joint held-out RMS before/after, the shrink, and the same above the noise floor."""
    h = prep.holdout
    b = np.sqrt(np.mean(before[h] ** 2, axis=0))
    a = np.sqrt(np.mean(after[h] ** 2, axis=0))
    with np.errstate(divide="ignore", invalid="ignore"):
        shrink = np.where(b > 0, 1.0 - a / b, 0.0)
    tot_b = float(np.sqrt(np.mean(before[h] ** 2)))
    tot_a = float(np.sqrt(np.mean(after[h] ** 2)))
    out: dict[str, Any] = {
        "rows": int(h.sum()), "unit": list(prep.unit), "before_rms": b.tolist(), "after_rms": a.tolist(),
        "shrink": shrink.tolist(), "total_before_rms": tot_b, "total_after_rms": tot_a,
        "total_shrink": 1.0 - tot_a / tot_b if tot_b > 0 else 0.0,
    }
    if prep.noise is not None:
        nz = np.asarray(prep.noise)
        eb = np.sqrt(np.maximum(b**2 - nz**2, 0.0))
        ea = np.sqrt(np.maximum(a**2 - nz**2, 0.0))
        out["noise_floor"] = nz.tolist()
        out["excess_before_rms"] = eb.tolist()
        out["excess_after_rms"] = ea.tolist()
        tb, ta = float(np.sqrt(np.sum(eb**2))), float(np.sqrt(np.sum(ea**2)))
        out["total_excess_shrink"] = 1.0 - ta / tb if tb > 0 else 0.0
    return out


class WrenchCheck:
    """The estimator's wrench error on every row (nominal model) and on the held-out rows before/after."""

    def __init__(self, prep: Prepared, bundle: Any = None):
        self.prep = prep
        self.bundle = bundle
        self.truth = prep.wrench
        self.J = Physics(prep.robot).jacobian(prep.q, "flange", "local")
        _, s, _ = observability(self.J)
        self.ok = (s / np.maximum(s[:, :1], 1e-300)).min(axis=1) >= WEAK_DIRECTION_RATIO
        if bundle is not None:
            self.name = f"bundle {getattr(bundle, 'path', '')} ({bundle.estimator.describe().get('kind', '?')})"
        else:
            self.name = ("model-based Jacobian-transpose estimator (PFEM on the free-motion model's residual, "
                         "nominal flange Jacobian)")

    def _bundle_estimate(self, channel: np.ndarray) -> np.ndarray:
        prep = self.prep
        inputs = JointInputs.from_recording(prep.rec, prep.robot)
        field = "cur" if prep.kind == "cur" else "tau"
        inputs = dataclasses.replace(inputs, **{field: np.ascontiguousarray(channel)})
        if field == "cur":
            inputs = dataclasses.replace(inputs, tau=None)
        return np.asarray(self.bundle.estimator.estimate(inputs).wrench, float)

    def nominal_error(self) -> np.ndarray:
        """Wrench error [N, 6] of the estimator on every row with the nominal model (no effects)."""
        prep = self.prep
        if self.bundle is not None:
            return self._bundle_estimate(prep.measured) - self.truth
        tau_ext = prep.nominal_free_tau - prep.measured * prep.factor
        F, _ = pfem(self.J, tau_ext)
        return F - self.truth

    def compare(self, free_twin: np.ndarray, gain: np.ndarray) -> dict[str, Any]:
        """Held-out wrench RMS per axis before and after the effects (free_twin: twin channel without contact)."""
        prep = self.prep
        h = prep.holdout & self.ok
        before = self.nominal_error()[h]
        nominal_free = prep.nominal_free_tau / prep.factor
        if self.bundle is not None:
            corrected = nominal_free + (prep.measured - free_twin) / gain
            after = (self._bundle_estimate(corrected) - self.truth)[h]
        else:
            tau_ext = (free_twin - prep.measured) * prep.factor / gain
            F, _ = pfem(self.J[h], tau_ext[h])
            after = F - self.truth[h]
        if not len(before):
            # No row to compare on: say so (a 0 -> 0 N would read as a perfect estimator).
            return {"estimator": self.name, "rows": 0, "available": False,
                    "excluded_near_singular": int((prep.holdout & ~self.ok).sum()),
                    "reason": "every held-out row is at a near-singular pose of the flange Jacobian (smallest "
                              f"singular value below {WEAK_DIRECTION_RATIO:g} of the largest), where a wrench "
                              "estimate is not defined" if (prep.holdout & ~self.ok).any() else
                              "the recording has no held-out rows",
                    "truth": "the recording's ground-truth wrench" if prep.has_wrench else
                             "no contact (the recording has no ground-truth wrench)",
                    "axes": list(WRENCH_AXES), "before_rms": [float("nan")] * 6, "after_rms": [float("nan")] * 6,
                    "force_before_rms": float("nan"), "force_after_rms": float("nan"),
                    "moment_before_rms": float("nan"), "moment_after_rms": float("nan")}
        b = np.sqrt(np.mean(before**2, axis=0))
        a = np.sqrt(np.mean(after**2, axis=0))
        return {
            "estimator": self.name, "rows": int(h.sum()), "available": True,
            "excluded_near_singular": int((prep.holdout & ~self.ok).sum()),
            "truth": "the recording's ground-truth wrench" if prep.has_wrench else
                     "no contact (the recording has no ground-truth wrench)",
            "axes": list(WRENCH_AXES), "before_rms": b.tolist(), "after_rms": a.tolist(),
            "force_before_rms": float(np.sqrt(np.mean(np.sum(before[:, :3] ** 2, axis=1)))) if len(before) else 0.0,
            "force_after_rms": float(np.sqrt(np.mean(np.sum(after[:, :3] ** 2, axis=1)))) if len(after) else 0.0,
            "moment_before_rms": float(np.sqrt(np.mean(np.sum(before[:, 3:] ** 2, axis=1)))) if len(before) else 0.0,
            "moment_after_rms": float(np.sqrt(np.mean(np.sum(after[:, 3:] ** 2, axis=1)))) if len(after) else 0.0,
        }
