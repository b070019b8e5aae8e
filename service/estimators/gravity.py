"""Static gravity torque models tau_0(q, g): what the joints measure with nothing attached.

Three models with one interface (`predict(q, gravity_base) -> [N, n]`, N·m):
- `NominalGravity`: the rigid-body model of the robot description, g(q) = dV/dq.
- `PointMassGravity`: seed 000 §2.4 eq. 20-21, imaginary point masses w_i at the origin of joint i+1 (w_n at the
  flange), fitted by least squares from unloaded static poses, no inertial parameters needed.
- `RegressorGravity`: full identification of the gravity-relevant inertial parameters from the joint-torque
  regressor Y(q, 0, 0; g) (the well-kept alternative).
Sign: tau_0 is what the actuators exert to hold the arm (Pinocchio's convention, see service.physics.core).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from service.estimators import kernels
from service.physics.core import STANDARD_GRAVITY, Physics, as_joint_batch, as_vector_batch
from service.robots.robot import Robot


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b over the last axis (length 3), broadcasting the others.

    The same products and differences as `np.cross` (a_1 b_2 - a_2 b_1, a_2 b_0 - a_0 b_2, a_0 b_1 - a_1 b_0, so
    bit-identical results) without its axis handling, which costs ~20 µs on small arrays.
    """
    return a[..., _NEXT] * b[..., _PREV] - a[..., _PREV] * b[..., _NEXT]


_NEXT = np.array([1, 2, 0])
_PREV = np.array([2, 0, 1])


def payload_wrench(R: np.ndarray, gravity_base: np.ndarray, load_mass: np.ndarray,
                   load_com: np.ndarray | None) -> np.ndarray:
    """The wrench [N, 6] a payload's weight exerts on the flange, at its origin in its axes (N, N·m).

    f = m R^T g, moment c × f, with R [N, 3, 3] the flange orientation in the base frame, g [N, 3] (m/s², base),
    m [N] kg and c [N, 3] the CoM in the flange frame (m; None: at the flange origin).
    """
    f = load_mass[:, None] * np.einsum("nji,nj->ni", R, gravity_base)
    com = np.zeros_like(f) if load_com is None else load_com
    return np.concatenate([f, cross3(com, f)], axis=1)


def payload_torque(phys: Physics, q: np.ndarray, gravity_base: np.ndarray, load_mass: np.ndarray | None,
                   load_com: np.ndarray | None) -> np.ndarray:
    """Joint torque (N·m) the actuators exert to hold a declared payload: J^T of the weight's wrench, negated.

    The payload of mass m at CoM c (flange frame) exerts F = (m R^T g, c × m R^T g) on the flange; holding it
    takes tau = -J_flange^T F.
    """
    if load_mass is None or not np.any(load_mass):
        return np.zeros_like(q)
    R = phys.frame_pose(q, "flange")[:, :3, :3]
    F = payload_wrench(R, gravity_base, load_mass, load_com)
    return -phys.external_torque(q, F, "flange")


class PointMassTerms:
    """The weight-only parts of seed 000 eq. 21 for fixed weights w [n] (kg), computed once.

    W_j = sum_{i>=j} w_i and the prismatic mask; `torque(frames, g)` then evaluates tau_0 for any batch (see
    `point_mass_torque`).
    """

    __slots__ = ("w", "W", "M", "prismatic", "any_prismatic", "_kernels")

    def __init__(self, weights_kg: np.ndarray, prismatic: np.ndarray, compiled: bool = True):
        """`compiled`: evaluate in `kernels.point_mass_rows` where numba is available (False: numpy, the reference)."""
        self.w = np.array(weights_kg, dtype=float)
        n = self.w.shape[0]
        self.W = np.cumsum(self.w[::-1])[::-1]  # [n]
        # lever_j = C_j - W_j o_j = sum_m M[j, m] x_m over the points x = (o_1..o_n, flange): M[j, j] = -W_j,
        # M[j, i + 1] = w_i for i >= j.
        self.M = np.zeros((n, n + 1))
        for j in range(n):
            self.M[j, j] = -self.W[j]
            self.M[j, j + 1:] = self.w[j:]
        self.prismatic = np.asarray(prismatic, dtype=bool)
        self.any_prismatic = bool(np.any(self.prismatic))
        self._kernels = kernels.get() if compiled else None

    def torque(self, frames: np.ndarray, gravity_base: np.ndarray) -> np.ndarray:
        kern = self._kernels
        if kern is not None and frames.dtype == np.float64 and gravity_base.dtype == np.float64:
            out = np.empty((frames.shape[0], self.M.shape[0]))
            kern.point_mass_rows(kernels.writable(frames), kernels.writable(gravity_base), self.M, self.W,
                                 self.prismatic, out)
            return out
        origins = frames[:, :, :3, 3]  # [N, n+1, 3]: o_1..o_n, then the flange
        axes = frames[:, :-1, :3, 2]  # [N, n, 3]
        lever = np.einsum("jm,nmk->njk", self.M, origins)  # [N, n, 3]
        revolute = -np.einsum("nk,njk->nj", gravity_base, cross3(axes, lever))
        if not self.any_prismatic:
            return revolute
        linear = -self.W[None, :] * np.einsum("nk,njk->nj", gravity_base, axes)
        return np.where(self.prismatic[None, :], linear, revolute)


def point_mass_torque(frames: np.ndarray, gravity_base: np.ndarray, weights_kg: np.ndarray,
                      prismatic: np.ndarray) -> np.ndarray:
    """Seed 000 eq. 21 (`PointMassGravity`) from joint frames already computed, vectorised over samples and joints.

    tau_j = -g·(z_j × sum_{i>=j} w_i (p_{i+1} - o_j)) = -g·(z_j × (C_j - W_j o_j)) with W_j = sum_{i>=j} w_i and
    C_j = sum_{i>=j} w_i p_{i+1} (the lever C_j - W_j o_j as one weighted sum of the points); a prismatic joint:
    -W_j g·z_j. frames [N, n+1, 4, 4] from the base frame
    (joints 1..n, then the flange; m), gravity_base [N, 3] m/s² in base axes, weights kg; tau in N·m (N).
    Every operation is per sample, so a sample gets the same numbers alone or in a batch.
    """
    return PointMassTerms(weights_kg, prismatic).torque(frames, gravity_base)


class GravityModel:
    kind: str = ""

    def __init__(self, robot: Robot):
        self.robot = robot
        self.physics = Physics(robot)

    def predict(self, q: np.ndarray, gravity_base: np.ndarray | None = None) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError

    def predict_unchecked(self, q: np.ndarray, gravity_base: np.ndarray) -> np.ndarray:
        """`predict` for inputs already validated (the estimators' hot path; the same numbers as `predict`).

        q [N, n] and gravity [N, 3], float64, finite.
        """
        return self.predict(q, gravity_base)

    def to_dict(self) -> dict[str, object]:
        return {"kind": self.kind}


class NominalGravity(GravityModel):
    """g(q) of the nominal rigid-body model."""

    kind = "nominal"

    def predict(self, q: np.ndarray, gravity_base: np.ndarray | None = None) -> np.ndarray:
        return self.physics.gravity_torque(q, gravity_base)

    def predict_unchecked(self, q: np.ndarray, gravity_base: np.ndarray) -> np.ndarray:
        return self.physics.gravity_torque(q, gravity_base, checked=False)


@dataclass(frozen=True)
class PointMassFit:
    weights_kg: np.ndarray  # [n] imaginary masses w_1..w_n
    identifiable: np.ndarray  # [n] bool: columns the data can tell apart (others fixed to 0)
    rank: int
    residual_rms: np.ndarray = field(default_factory=lambda: np.zeros(0))  # [n] per-joint fit residual, N·m


class PointMassGravity(GravityModel):
    """Seed 000 eq. 21 with the physical lever arm and any gravity vector.

    tau_j = -sum_{i >= j} w_i g·(z_j × (p_{i+1} - o_j)) for a revolute joint j, -sum_{i >= j} w_i g·z_j for a
    prismatic one; p_{i+1} is the origin of joint i+1 (p_{n+1} the flange), o_j and z_j joint j's origin and
    axis, all in base coordinates (m), g in m/s², w in kg. The regressor is linear in w.
    """

    kind = "point_masses"

    def __init__(self, robot: Robot, weights_kg: np.ndarray | None = None):
        super().__init__(robot)
        self._prismatic = robot.is_prismatic
        self.weights_kg = np.zeros(robot.dof) if weights_kg is None else weights_kg
        self.fit_info: PointMassFit | None = None

    @property
    def weights_kg(self) -> np.ndarray:
        """The imaginary masses w_1..w_n (kg), read-only: assign a new array to change them."""
        return self._terms.w

    @weights_kg.setter
    def weights_kg(self, value: np.ndarray) -> None:
        self._terms = PointMassTerms(value, self._prismatic)
        self._terms.w.flags.writeable = False

    def regressor(self, q: np.ndarray, gravity_base: np.ndarray | None = None) -> np.ndarray:
        """A(q, g) [N, n, n] with tau_0 = A w."""
        q = as_joint_batch(q, self.robot.dof)
        g = as_vector_batch(gravity_base, q.shape[0], 3, "gravity", STANDARD_GRAVITY)
        frames = self.physics.joint_frames(q)  # joints 1..n, then the flange
        origins = frames[:, :, :3, 3]  # [N, n+1, 3]
        axes = frames[:, :-1, :3, 2]  # [N, n, 3]
        n = self.robot.dof
        A = np.zeros((q.shape[0], n, n))
        prismatic = self.robot.is_prismatic
        for j in range(n):
            for i in range(j, n):
                if prismatic[j]:
                    A[:, j, i] = -np.einsum("nk,nk->n", g, axes[:, j])
                else:
                    lever = origins[:, i + 1] - origins[:, j]
                    A[:, j, i] = -np.einsum("nk,nk->n", g, np.cross(axes[:, j], lever))
        return A

    def fit(self, q: np.ndarray, tau_unloaded: np.ndarray, gravity_base: np.ndarray | None = None,
            rcond: float = 1e-8) -> PointMassFit:
        """Least squares over N unloaded static poses; columns the data cannot identify are fixed to zero.

        Rank-revealing QR with column pivoting finds them (e.g. two imaginary masses at the same point, or a mass
        on a joint axis), which is why seed 000 found only some w_i non-zero.
        """
        A = self.regressor(q, gravity_base)
        n = self.robot.dof
        tau = as_joint_batch(tau_unloaded, n, "tau")
        Aflat = A.reshape(-1, n)
        b = tau.reshape(-1)
        _, R, piv = scipy.linalg.qr(Aflat, mode="economic", pivoting=True)
        diag = np.abs(np.diag(R))
        rank = int(np.sum(diag > rcond * diag[0])) if diag.size and diag[0] > 0 else 0
        keep = np.zeros(n, dtype=bool)
        keep[piv[:rank]] = True
        w = np.zeros(n)
        if rank:
            w[keep] = np.linalg.lstsq(Aflat[:, keep], b, rcond=None)[0]
        self.weights_kg = w
        resid = (A @ w) - tau
        self.fit_info = PointMassFit(w.copy(), keep, rank, np.sqrt(np.mean(resid**2, axis=0)))
        return self.fit_info

    def predict(self, q: np.ndarray, gravity_base: np.ndarray | None = None) -> np.ndarray:
        """tau_0 = A(q, g) w (N·m), evaluated without building A: `point_mass_torque` on the joint frames."""
        q = as_joint_batch(q, self.robot.dof)
        g = as_vector_batch(gravity_base, q.shape[0], 3, "gravity", STANDARD_GRAVITY)
        return self.predict_unchecked(q, g)

    def predict_unchecked(self, q: np.ndarray, gravity_base: np.ndarray) -> np.ndarray:
        return self.from_frames(self.physics.joint_frames(q, checked=False), gravity_base)

    def from_frames(self, frames: np.ndarray, gravity_base: np.ndarray) -> np.ndarray:
        """tau_0 (N·m) from joint frames [N, n+1, 4, 4] already computed (`Physics.joint_frames`), g [N, 3]."""
        return self._terms.torque(frames, gravity_base)

    def to_dict(self) -> dict[str, object]:
        return {"kind": self.kind, "weights_kg": [float(w) for w in self.weights_kg]}


class RegressorGravity(GravityModel):
    """tau_0 = Y(q, 0, 0; g) pi with the identifiable combination of inertial parameters fitted by least squares.

    Only the base parameters (the column space of the stacked regressor) are identified; `parameters` holds the
    minimum-norm solution in Pinocchio's standard parameter order (10 per link).
    """

    kind = "regressor"

    def __init__(self, robot: Robot, parameters: np.ndarray | None = None):
        super().__init__(robot)
        self.parameters = robot.inertial_parameters() if parameters is None else np.asarray(parameters, float)

    def fit(self, q: np.ndarray, tau_unloaded: np.ndarray, gravity_base: np.ndarray | None = None) -> int:
        Y = self.physics.regressor(q, None, None, gravity_base)
        tau = as_joint_batch(tau_unloaded, self.robot.dof, "tau")
        Yflat = Y.reshape(-1, Y.shape[-1])
        sol, _, rank, _ = np.linalg.lstsq(Yflat, tau.reshape(-1), rcond=1e-10)
        self.parameters = sol
        return int(rank)

    def predict(self, q: np.ndarray, gravity_base: np.ndarray | None = None) -> np.ndarray:
        return self.physics.regressor(q, None, None, gravity_base) @ self.parameters

    def to_dict(self) -> dict[str, object]:
        return {"kind": self.kind, "parameters": [float(p) for p in self.parameters]}


def gravity_model_from_dict(robot: Robot, spec: dict[str, object]) -> GravityModel:
    kind = spec.get("kind")
    if kind == "nominal":
        return NominalGravity(robot)
    if kind == "point_masses":
        return PointMassGravity(robot, np.asarray(spec["weights_kg"], dtype=float))
    if kind == "regressor":
        return RegressorGravity(robot, np.asarray(spec["parameters"], dtype=float))
    raise ValueError(f"unknown gravity model kind {kind!r}: use nominal, point_masses or regressor")
