"""Jacobian-transpose estimators: the manufacturer-style baseline (seed 000 §2.2, eq. 4) and its damped variant.

Static balance at the flange: tau = tau_0(q, g) - J^T F (service.physics.core's sign), so with tau_delta =
tau - tau_0 the external wrench solves J^T F = -tau_delta:
- PFEM: F = pinv(J^T) (-tau_delta), the least-squares / minimum-norm solution; blows up near singularities.
- DLS: F = (J J^T + lambda² I)^-1 J (-tau_delta), bounded near singularities at the price of a bias.
J is the flange Jacobian in flange axes, so F is the wrench at the flange origin in flange axes (N, N·m).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from service.estimators import kernels
from service.estimators.base import FLAG_NEAR_SINGULAR, Estimator, JointInputs, WrenchEstimate
from service.estimators.contact import (
    DEFAULT_MAX_NOISE_GAIN,
    RANK_TOLERANCE,
    FlangeSVD,
    characteristic_length,
    flange_rank,
)
from service.estimators.gravity import GravityModel, NominalGravity, payload_wrench
from service.estimators.linalg import svd_full
from service.estimators.uncertainty import ConformalIntervals
from service.physics.core import STANDARD_GRAVITY, Physics, as_joint_batch, as_vector_batch
from service.robots.robot import Robot

#: Relative singular value of J (sigma_i / sigma_max) below which the answers' `weak_directions` list a direction
#: (a display threshold; near_singular is decided by the noise gain, see `near_singular`).
WEAK_DIRECTION_RATIO = 0.05

def observability(J: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """SVD of the flange Jacobian J [N, 6, n] = U S V^T: (U [N, 6, 6], s [N, 6], V^T [N, n, n]).

    J^T = V S U^T, so the columns of U are wrench directions (flange axes) and s how strongly each shows in the
    joint torques; pinv(J^T) = U S^-1 V^T.
    """
    U, s, Vt = svd_full(np.asarray(J, dtype=float))
    if s.shape[1] < 6:  # fewer joints than wrench axes: the missing directions are unobservable
        s = np.concatenate([s, np.zeros((s.shape[0], 6 - s.shape[1]))], axis=1)
    return U, s, Vt


def near_singular(J: np.ndarray, length_m: float, max_noise_gain: float = DEFAULT_MAX_NOISE_GAIN,
                  full_rank: int = 6) -> np.ndarray:
    """Whether each pose of J [N, 6, n] (a point's Jacobian, rows v then w) is ill-conditioned, in physical units.

    The moment rows are scaled by the length L (m): A = [J_v; L J_w], so every singular value s_i of A is a lever
    arm (m) and 1 / s_i the noise gain of that wrench direction, in N of force error per N·m of joint-torque noise.
    A pose is near-singular when a direction the joints do see (s_i above the rank tolerance) has a gain above
    `max_noise_gain`, or when it sees fewer directions than `full_rank` (the rank at a generic pose: a
    configuration singularity). Directions no joint sees at any pose (fewer joints than 6, a planar arm) are
    structural, reported as unobservable by the contact model, not flagged. The rule of `service.estimators.contact`.
    """
    Js = np.array(J, dtype=float)
    Js[:, 3:, :] *= length_m
    with np.errstate(invalid="ignore", over="ignore"):
        s = np.linalg.svd(Js, compute_uv=False)
    seen = s > np.maximum(RANK_TOLERANCE * s[:, :1], 1e-12)
    return (seen & (s < 1.0 / max_noise_gain)).any(axis=1) | (seen.sum(axis=1) < full_rank)


class JacobianSolver:
    """The SVD-basis solve of J^T F = tau_ext shared by the static estimators, one formula for every batch size.

    For J [N, 6, n] = U S V^T: F = U diag(s / (s² + lambda²)) V^T tau_ext, lambda applied only on near-singular
    rows (elsewhere, and with lambda = 0, the pseudo-inverse; zero gain where s = 0), flags FLAG_NEAR_SINGULAR
    where a direction's noise gain exceeds `max_noise_gain` N per N·m (`near_singular`, moments scaled by
    `length_m`), and (with intervals)
    the calibrated half-widths scale_a · (0.5 + 0.5 · rho_a / rho_ref_a), rho_a = |row a of the damped pinv(J^T)|
    (`uncertainty.pinv_row_norms`, `ConformalIntervals.half_width`: the same operations, so the same numbers).
    Every operation is per row (element-wise ufuncs and the same einsum contractions), so a sample answers the
    same numbers alone or inside a batch.
    """

    def __init__(self, dof: int, damping: float = 0.0, intervals: ConformalIntervals | None = None, *,
                 length_m: float = 1.0, max_noise_gain: float = DEFAULT_MAX_NOISE_GAIN, full_rank: int | None = None,
                 compiled: bool = True):
        """A solver for `dof` joints.

        `compiled`: run the arithmetic after the SVD in `kernels.jacobian_rows` where numba is available (the same
        formula); False: the numpy reference.
        """
        self.dof = int(dof)
        self.full_rank = min(6, self.dof) if full_rank is None else int(full_rank)
        self.length_m = float(length_m)
        self.max_noise_gain = float(max_noise_gain)
        self.k = min(6, self.dof)
        self.damping2 = float(damping) ** 2
        self.intervals = intervals
        self._scale = np.asarray(intervals.scale if intervals is not None else np.ones(6), dtype=float)
        self._rho_ref = np.asarray(intervals.rho_ref if intervals is not None else np.ones(6), dtype=float)
        self._kernels = kernels.get() if compiled else None

    def solve(self, J: np.ndarray, tau_ext: np.ndarray,
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
        """(F [N, 6] N and N·m at the flange in flange axes, s [N, 6], U [N, 6, 6], flags [N] int64, sigma or None)."""
        return self.solve_one(J, tau_ext)[:5] if J.shape[0] == 1 else self._solve(J, tau_ext, self._flags(J))

    def solve_one(self, J: np.ndarray, tau_ext: np.ndarray,
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None, FlangeSVD]:
        """`solve` of one sample (J [1, 6, n]), plus the scaled Jacobian's SVD its near-singular test read.

        The test is `near_singular`'s rule on that SVD's singular values (those of the same scaled matrix, taken
        with its U and V, which the contact stage then reuses); F, s, U and sigma are `solve`'s own operations.
        """
        U, s, Vt, fsvd = FlangeSVD.with_scaled(J, self.length_m)
        flags = self._one_flags(fsvd)
        return (*self._solve(J, tau_ext, flags, (U, s, Vt)), fsvd)

    def _solve(self, J: np.ndarray, tau_ext: np.ndarray, flags: np.ndarray, svd: Any = None,
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
        U, s, Vt = svd_full(J) if svd is None else svd
        if self._kernels is not None:
            F, sigma = self._compiled(U, s, Vt, tau_ext, flags, True)
            assert F is not None
            return F, self._padded(s), U, flags, sigma
        k = self.k
        s = self._padded(s)
        proj = np.einsum("nij,nj->ni", Vt[:, :k, :], tau_ext)  # V^T tau_ext, first k components
        gain = self._gain(s[:, :k], flags)
        F = np.einsum("nij,nj->ni", U if k == 6 else U[:, :, :k], gain * proj)
        return F, s, U, flags, self._sigma(U, gain)

    def observe(self, J: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
        """The observability report alone: (s [N, 6], U [N, 6, 6], flags [N] int64, sigma or None)."""
        return self.observe_one(J)[:4] if J.shape[0] == 1 else self._observe(J, self._flags(J))

    def observe_one(self, J: np.ndarray,
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None, FlangeSVD]:
        """`observe` of one sample (J [1, 6, n]), plus the scaled Jacobian's SVD (see `solve_one`)."""
        U, s, Vt, fsvd = FlangeSVD.with_scaled(J, self.length_m)
        flags = self._one_flags(fsvd)
        return (*self._observe(J, flags, (U, s, Vt)), fsvd)

    def _observe(self, J: np.ndarray, flags: np.ndarray, svd: Any = None,
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
        U, s, Vt = svd_full(J) if svd is None else svd
        if self._kernels is not None:
            sigma = self._compiled(U, s, Vt, None, flags, False)[1] if self.intervals is not None else None
            return self._padded(s), U, flags, sigma
        s = self._padded(s)
        gain = self._gain(s[:, :self.k], flags) if self.intervals is not None else None
        return s, U, flags, self._sigma(U, gain)

    def _compiled(self, U: np.ndarray, s: np.ndarray, Vt: np.ndarray, tau_ext: np.ndarray | None, flags: np.ndarray,
                  want_F: bool) -> tuple[np.ndarray | None, np.ndarray | None]:
        """(F [N, 6] or None, sigma [N, 6] or None) from `kernels.jacobian_rows`: `_gain`, F and `_sigma` per row."""
        N = U.shape[0]
        F = np.empty((N, 6))
        sigma = np.empty((N, 6))
        gain = np.empty((N, 6))
        tau = tau_ext if tau_ext is not None else _no_torque(N, Vt.shape[1])
        want_sigma = self.intervals is not None
        tau = kernels.writable(np.asarray(tau, dtype=np.float64))
        flags = kernels.writable(np.asarray(flags, dtype=np.int64))
        kern = self._kernels
        assert kern is not None
        kern.jacobian_rows(U, s, Vt, tau, flags, self.damping2, self.k, self._scale, self._rho_ref, want_F, want_sigma,
                           F, sigma, gain)
        return (F if want_F else None), (sigma if want_sigma else None)

    def _one_flags(self, fsvd: FlangeSVD) -> np.ndarray:
        """One sample's flags [1] (FLAG_NEAR_SINGULAR or 0) from its scaled Jacobian's singular values."""
        weak = fsvd.near_singular(self.max_noise_gain, self.full_rank)
        return np.array([FLAG_NEAR_SINGULAR if weak else 0], dtype=np.int64)

    def _gain(self, sk: np.ndarray, flags: np.ndarray) -> np.ndarray:
        """s / (s² + lambda²) on near-singular rows (flags), 1 / s elsewhere; 0 where s = 0."""
        if self.damping2 == 0.0 or not flags.any():
            denom = sk**2
        else:  # damp only where the pose is ill-conditioned in physical units: elsewhere the exact inverse
            denom = sk**2 + np.where(flags[:, None] != 0, self.damping2, 0.0)
        smallest = sk[:, -1]
        if smallest.shape[0] == 1:
            positive = bool(smallest[0] > 0)
        else:
            positive = bool((smallest > 0).all())  # s is descending: the last one is the smallest
        if positive:
            return sk / denom
        return np.divide(sk, denom, out=np.zeros_like(sk), where=sk > 0)

    def _padded(self, s: np.ndarray) -> np.ndarray:
        if self.k < 6:  # fewer joints than wrench axes: the missing directions are unobservable
            return np.concatenate([s, np.zeros((s.shape[0], 6 - self.k))], axis=1)
        return s

    def _flags(self, J: np.ndarray) -> np.ndarray:
        weak = near_singular(J, self.length_m, self.max_noise_gain, self.full_rank)
        return weak.astype(np.int64) * FLAG_NEAR_SINGULAR

    def _sigma(self, U: np.ndarray, gain: np.ndarray | None) -> np.ndarray | None:
        if self.intervals is None or gain is None:
            return None
        if self.k < 6:
            gain = np.concatenate([gain, np.zeros((gain.shape[0], 6 - self.k))], axis=1)
        rho = np.sqrt(np.einsum("nij,nj->ni", U**2, gain**2))
        return self._scale * (0.5 + 0.5 * rho / self._rho_ref)


def _no_torque(N: int, n: int) -> np.ndarray:
    """A zero tau_ext [N, n] for `observe` (the kernel's F is not computed then)."""
    return np.zeros((N, n))


def single_sample(inputs: JointInputs, dof: int) -> bool:
    """Whether `inputs` is one sample with the shapes the fast paths take as they are.

    q [1, dof] float64 C-contiguous and gravity [1, 3] float64: what JointInputs.build and the API's parsers
    produce.
    """
    q, g = inputs.q, inputs.gravity
    return (type(q) is np.ndarray and q.shape == (1, dof) and q.dtype == np.float64 and q.flags.c_contiguous
            and g is not None and type(g) is np.ndarray and g.shape == (1, 3) and g.dtype == np.float64)


def all_finite(x: np.ndarray) -> bool:
    """Cheap finiteness test of a small array (its squared norm; an overflow counts as not finite)."""
    return math.isfinite(np.vdot(x, x))


class JacobianEstimator(Estimator):
    """PFEM (damping = 0) or damped least squares (damping = lambda, in the units of J's singular values).

    One sample (the streaming case) takes a fast path: no re-validation of arrays the caller already validated
    (`single_sample`), one Pinocchio pass for g(q) and J, the SVD gufunc called directly, the estimate built without
    the dataclass __init__. A batch is validated once and then runs the same per-row operations, so a sample
    answers bit-identical numbers alone, in a batch, over HTTP or in a stream. A non-finite intermediate sends
    the sample to the general path, which names the bad input.
    """

    kind = "jacobian"

    def __init__(self, robot: Robot, gravity: GravityModel | None = None, damping: float = 0.0,
                 intervals: ConformalIntervals | None = None):
        super().__init__(robot)
        self.physics = Physics(robot)
        self.gravity = gravity or NominalGravity(robot)
        self.damping = float(damping)
        self.intervals = intervals
        self.solver = JacobianSolver(robot.dof, self.damping, intervals, length_m=characteristic_length(robot),
                                     full_rank=flange_rank(robot))
        # The nominal model of this robot: g(q) and J from one pass over the estimator's own Pinocchio copy.
        self._fused = type(self.gravity) is NominalGravity and self.gravity.robot is robot

    @property
    def name(self) -> str:
        return "pfem" if self.damping == 0 else f"dls(lambda={self.damping:g})"

    def _statics(self, q: np.ndarray, g: np.ndarray, load_mass: np.ndarray | None,
                 load_com: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """(tau_0 + tau_payload [N, n] N·m, flange Jacobian J [N, 6, n] in flange axes) for validated q, g [N, 3]."""
        phys = self.physics
        payload = load_mass is not None and bool(load_mass.any())
        if self._fused:
            if payload:
                tau0, J, T = phys.gravity_jacobian_pose(q, g, "flange", "local", checked=False)
            else:
                tau0, J = phys.gravity_and_jacobian(q, g, "flange", "local", checked=False)
        else:
            tau0 = self.gravity.predict_unchecked(q, g)
            J = phys.jacobian(q, "flange", "local", checked=False)
            if payload:
                T = phys.frame_pose(q, "flange")
        if payload:
            # gravity.payload_torque with this call's pose and J: tau = -J^T (m R^T g, c × m R^T g).
            assert load_mass is not None
            F = payload_wrench(T[:, :3, :3], g, load_mass, load_com)
            tau0 = tau0 - np.einsum("nij,ni->nj", J, F)
        return tau0, J

    def _validated(self, inputs: JointInputs) -> tuple[np.ndarray, np.ndarray]:
        q = as_joint_batch(inputs.q, self.robot.dof, "q")
        g = np.asarray(as_vector_batch(inputs.gravity, q.shape[0], 3, "gravity", STANDARD_GRAVITY))
        return q, g

    def tau_delta(self, inputs: JointInputs) -> np.ndarray:
        """tau_delta = tau - tau_0(q, g) - tau_payload (N·m): the joint torque the contact causes, negated.

        Motor-current robots may send `cur` instead of `tau` (converted with K_T·gear).
        """
        tau = inputs.joint_torque(self.robot, self.kind)
        q, g = self._validated(inputs)
        tau0, _ = self._statics(q, g, inputs.load_mass, inputs.load_com)
        return tau - tau0

    def _answer(self, tau_delta: np.ndarray, J: np.ndarray) -> WrenchEstimate:
        tau_ext = -tau_delta
        if J.shape[0] == 1:
            F, s, U, flags, sigma, fsvd = self.solver.solve_one(J, tau_ext)
            return WrenchEstimate.unchecked(F, "flange", sigma, flags, s, U, tau_ext, flange_svd=fsvd)
        F, s, U, flags, sigma = self.solver.solve(J, tau_ext)
        return WrenchEstimate.unchecked(F, "flange", sigma, flags, s, U, tau_ext)

    def _estimate(self, inputs: JointInputs) -> WrenchEstimate:
        tau = inputs.joint_torque(self.robot, self.kind)
        if single_sample(inputs, self.robot.dof):
            tau0, J = self._statics(inputs.q, inputs.gravity, inputs.load_mass, inputs.load_com)  # type: ignore[arg-type]
            tau_delta = tau - tau0
            if all_finite(tau_delta):  # else: a non-finite q, gravity or tau, for the general path to name
                return self._answer(tau_delta, J)
        return self.estimate_general(inputs)

    def estimate_general(self, inputs: JointInputs) -> WrenchEstimate:
        """The batch path (any N): inputs validated once, then the per-row operations of the fast path."""
        tau = inputs.joint_torque(self.robot, self.kind)
        q, g = self._validated(inputs)
        tau0, J = self._statics(q, g, inputs.load_mass, inputs.load_com)
        return self._answer(tau - tau0, J)

    def describe(self) -> dict[str, Any]:
        return super().describe() | {"name": self.name, "damping": self.damping, "gravity": self.gravity.kind}


def from_manifest(robot: Robot, manifest: Any, bundle_dir: Any) -> JacobianEstimator:
    """A PFEM/DLS estimator from a `jacobian` bundle: gravity model, damping (settings) and intervals."""
    from service.estimators.gravity import gravity_model_from_dict

    gravity = (gravity_model_from_dict(robot, manifest.gravity.model_dump()) if manifest.gravity is not None
               else NominalGravity(robot))
    intervals = (ConformalIntervals.from_dict(manifest.intervals.model_dump()) if manifest.intervals is not None
                 else None)
    return JacobianEstimator(robot, gravity, float(manifest.settings.get("damping", 0.0)), intervals)
