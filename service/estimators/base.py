"""The one estimator interface: batch, one-shot HTTP and streaming sessions give identical numbers.

An `Estimator` is built once (Pinocchio data, ONNX sessions, weights loaded at construction) and answers
`estimate(inputs) -> WrenchEstimate` on a batch of samples. Stateful estimators (Kalman filters, sliding windows)
also open `session()`s that take samples in time order; `estimate` on a batch is then defined as a fresh session
run over the batch in order, so offline and streaming numbers agree exactly.

Runtime estimators use numpy, Pinocchio and onnxruntime only: never torch.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar

import numpy as np

from service.errors import JointCountMismatch, NonFiniteInput, ShapeError, WrenchError
from service.physics.core import STANDARD_GRAVITY, as_joint_batch, as_vector_batch
from service.robots.robot import Robot

WRENCH_AXES = ("f_x", "f_y", "f_z", "m_x", "m_y", "m_z")

# Per-sample flag bits of WrenchEstimate.flags.
FLAG_NEAR_SINGULAR = 1  # J^T has a singular value below the observability threshold
FLAG_OUT_OF_RANGE = 2  # an input lies outside the range seen in training
FLAG_WARMING_UP = 4  # a windowed/filtered estimator has not yet seen enough samples
FLAG_DYNAMICS_IGNORED = 8  # a static estimator answers while the robot moves (see WrenchEstimate.dynamics_ignored)
FLAG_NAMES = {FLAG_NEAR_SINGULAR: "near_singular", FLAG_OUT_OF_RANGE: "out_of_range", FLAG_WARMING_UP: "warming_up",
              FLAG_DYNAMICS_IGNORED: "dynamics_ignored"}


class MissingInput(WrenchError):
    def __init__(self, estimator: str, channel: str, hint: str = ""):
        self.estimator = estimator
        self.channel = channel
        super().__init__(f"estimator {estimator} needs input {channel!r}{'; ' + hint if hint else ''}")


@dataclass(frozen=True)
class JointInputs:
    """A batch of what a controller measures, one row per sample (validated shapes, float64).

    q [N, n] rad (m); qd [N, n] rad/s; qdd [N, n] rad/s²; tau [N, n] measured joint torque N·m (N), what the
    actuators exert;
    cur [N, n] motor current A; gravity [N, 3] m/s² base frame; load_mass [N] kg and load_com [N, 3] m (flange
    frame) of a declared payload; fap [N, 3] m: the force application point in the flange frame (seed 000's
    r_com); t [N] s; ft [N, 6] F/T sensor reading (sensor frame); tendon_pos / tendon_tension [N, K].
    """

    q: np.ndarray
    qd: np.ndarray | None = None
    qdd: np.ndarray | None = None
    tau: np.ndarray | None = None
    cur: np.ndarray | None = None
    gravity: np.ndarray | None = None
    load_mass: np.ndarray | None = None
    load_com: np.ndarray | None = None
    fap: np.ndarray | None = None
    t: np.ndarray | None = None
    ft: np.ndarray | None = None
    tendon_pos: np.ndarray | None = None
    tendon_tension: np.ndarray | None = None

    @property
    def n_samples(self) -> int:
        return int(self.q.shape[0])

    @staticmethod
    def build(robot: Robot, q: Any, *, qd: Any = None, qdd: Any = None, tau: Any = None, cur: Any = None,
              gravity: Any = None,
              load_mass: Any = None, load_com: Any = None, fap: Any = None, t: Any = None, ft: Any = None,
              tendon_pos: Any = None, tendon_tension: Any = None) -> JointInputs:
        """Validate and broadcast: gravity [3] -> [N, 3] (default level base), load and fap default to zero."""
        qq = as_joint_batch(q, robot.dof, "q")
        N = qq.shape[0]

        def joints(x: Any, what: str) -> np.ndarray | None:
            if x is None:
                return None
            arr = as_joint_batch(x, robot.dof, what)
            if arr.shape[0] != N:
                raise ShapeError(what, f"[{N}, {robot.dof}]", arr.shape)
            return arr

        lm = None
        if load_mass is not None:
            lm = np.broadcast_to(np.asarray(load_mass, dtype=float), (N,)).copy()
            if not np.all(np.isfinite(lm)):
                raise NonFiniteInput("load_mass")
        tt = None
        if t is not None:
            tt = np.asarray(t, dtype=float).reshape(-1)
            if tt.shape[0] != N:
                raise ShapeError("t", f"[{N}]", tt.shape)
        return JointInputs(
            q=qq, qd=joints(qd, "qd"), qdd=joints(qdd, "qdd"), tau=joints(tau, "tau"),
            cur=joints(cur, "cur"),
            gravity=np.array(as_vector_batch(gravity, N, 3, "gravity", STANDARD_GRAVITY)),
            load_mass=lm,
            load_com=None if load_com is None else np.array(as_vector_batch(load_com, N, 3, "load_com")),
            fap=None if fap is None else np.array(as_vector_batch(fap, N, 3, "fap")),
            t=tt,
            ft=None if ft is None else np.array(as_vector_batch(ft, N, 6, "ft")),
            tendon_pos=None if tendon_pos is None else np.atleast_2d(np.asarray(tendon_pos, dtype=float)),
            tendon_tension=None if tendon_tension is None else np.atleast_2d(np.asarray(tendon_tension, dtype=float)),
        )

    @staticmethod
    def from_recording(rec: Any, robot: Robot, fap_columns: tuple[str, str, str] = ("x_fap_x", "x_fap_y", "x_fap_z"),
                       ) -> JointInputs:
        """The inputs of a `service.recordings.Recording` (fap from its x_fap_* columns when present)."""
        if rec.dof != robot.dof:
            raise JointCountMismatch(f"recording for {rec.robot}", robot.dof, rec.dof)
        fap = None
        if all(c in rec.extra for c in fap_columns):
            fap = np.stack([rec.extra[c] for c in fap_columns], axis=1)
        return JointInputs.build(
            robot, rec.q, qd=rec.qd, qdd=rec.qdd, tau=rec.tau, cur=rec.cur, gravity=rec.gravity,
            load_mass=rec.load_mass,
            load_com=rec.load_com, fap=fap, t=rec.t, ft=rec.ft, tendon_pos=rec.tendon_pos,
            tendon_tension=rec.tendon_tension,
        )

    def slice(self, rows: Any) -> JointInputs:
        values = {}
        for f in self.__dataclass_fields__:
            v = getattr(self, f)
            values[f] = None if v is None else v[rows]
        return JointInputs(**values)

    def joint_torque(self, robot: Robot, estimator: str) -> np.ndarray:
        """Measured joint torque (N·m): `tau`, or K_T·gear·`cur` for a motor-current robot (seed 001 eq. 5)."""
        if self.tau is not None:
            return self.tau
        if self.cur is not None and robot.sensing_mode == "motor_current":
            return self.cur * robot.sensing.current_to_torque
        hint = "send 'cur' (motor currents, A)" if robot.sensing_mode == "motor_current" else ""
        raise MissingInput(estimator, "tau", hint or "send the measured joint torques")

    def require(self, estimator: str, *channels: str) -> None:
        for c in channels:
            if getattr(self, c) is None:
                raise MissingInput(estimator, c)


@dataclass(frozen=True)
class WrenchEstimate:
    """What an estimator answers, one row per sample.

    wrench [N, 6]: the external wrench the environment exerts on the robot, at `frame`'s origin in its axes
    (N, N·m). sigma [N, 6]: half-width of the calibrated 90 % interval per axis (None if not calibrated).
    flags [N] int bit mask (FLAG_*). singular_values [N, 6] of J^T (how well each wrench direction is observed);
    weak_directions [N, 6, 6]: unit wrench directions (columns, in `frame` axes) ordered like singular_values,
    so columns whose singular value is small are the wrench directions the pose cannot observe.
    tau_ext [N, n]: the external joint torque the estimate rests on, N·m (where the estimator has one).
    dynamics_ignored [N]: for a static estimator, |M(q) qdd + C(q, qd) qd| (N·m, nominal model, 2-norm over the
    joints): the inertial joint torque it treats as contact (C qd alone when the samples carry no qdd: its velocity
    part only); None where the estimator models the dynamics or the samples carry no qd (`motion.MotionCheck`).
    out_of_range [N, C] bool with input_channels (C names such as "q_3", "tau_7"): which input channels lie
    outside the model's training envelope, per sample; None for models without an envelope.
    """

    wrench: np.ndarray
    frame: str = "flange"
    sigma: np.ndarray | None = None
    flags: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    singular_values: np.ndarray | None = None
    weak_directions: np.ndarray | None = None
    tau_ext: np.ndarray | None = None
    dynamics_ignored: np.ndarray | None = None
    out_of_range: np.ndarray | None = None
    input_channels: tuple[str, ...] = ()
    #: One sample's flange Jacobian SVD (`contact.FlangeSVD`), kept by the single-sample fast paths so the contact
    #: stage reuses it instead of a second Jacobian and SVD; None otherwise (never part of an answer).
    flange_svd: Any = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.flags.shape[0] != self.wrench.shape[0]:
            object.__setattr__(self, "flags", np.zeros(self.wrench.shape[0], dtype=np.int64))

    @property
    def n_samples(self) -> int:
        return int(self.wrench.shape[0])

    @staticmethod
    def unchecked(wrench: np.ndarray, frame: str, sigma: np.ndarray | None, flags: np.ndarray,
                  singular_values: np.ndarray | None, weak_directions: np.ndarray | None,
                  tau_ext: np.ndarray | None, out_of_range: np.ndarray | None = None,
                  input_channels: tuple[str, ...] = (), flange_svd: Any = None) -> WrenchEstimate:
        """The estimate, built without the frozen dataclass's per-field __init__ (the per-sample hot path).

        The caller guarantees what `__post_init__` would fix: flags is an int64 [N] array, N = wrench rows.
        """
        est = object.__new__(WrenchEstimate)
        est.__dict__.update(wrench=wrench, frame=frame, sigma=sigma, flags=flags, singular_values=singular_values,
                            weak_directions=weak_directions, tau_ext=tau_ext, dynamics_ignored=None,
                            out_of_range=out_of_range, input_channels=input_channels, flange_svd=flange_svd)
        return est

    def flag_names(self, i: int) -> list[str]:
        return [name for bit, name in FLAG_NAMES.items() if int(self.flags[i]) & bit]

    def with_flags(self, extra: np.ndarray) -> WrenchEstimate:
        return replace(self, flags=self.flags | extra)

    @staticmethod
    def concat(parts: list[WrenchEstimate]) -> WrenchEstimate:
        def cat(name: str) -> np.ndarray | None:
            values = [getattr(p, name) for p in parts]
            return None if any(v is None for v in values) else np.concatenate(values)

        return WrenchEstimate(
            wrench=np.concatenate([p.wrench for p in parts]), frame=parts[0].frame, sigma=cat("sigma"),
            flags=np.concatenate([p.flags for p in parts]), singular_values=cat("singular_values"),
            weak_directions=cat("weak_directions"), tau_ext=cat("tau_ext"),
            dynamics_ignored=cat("dynamics_ignored"), out_of_range=cat("out_of_range"),
            input_channels=parts[0].input_channels,
        )


class EstimatorSession(abc.ABC):
    """A streaming session: samples arrive in time order; state (filter, window) lives here."""

    @abc.abstractmethod
    def step(self, inputs: JointInputs) -> WrenchEstimate:
        """Consume the next samples (in order) and answer one estimate per sample."""

    def reset(self) -> None:  # noqa: B027 - stateless sessions have nothing to reset
        """Forget the history (a new contact, a reconnect)."""


class _StatelessSession(EstimatorSession):
    def __init__(self, estimator: Estimator):
        self.estimator = estimator

    def step(self, inputs: JointInputs) -> WrenchEstimate:
        return self.estimator.estimate(inputs)


class Estimator(abc.ABC):
    """A contact-wrench estimator for one robot."""

    kind: ClassVar[str]
    #: Whether estimates depend on earlier samples (Kalman filter, window); then `estimate` = fresh session.
    stateful: ClassVar[bool] = False
    #: Whether the estimator models the inertial torque M(q) qdd + C(q, qd) qd of a moving robot. A static one
    #: (False) answers through `motion.MotionCheck`: dynamics_ignored and FLAG_DYNAMICS_IGNORED when moving.
    models_dynamics: ClassVar[bool] = False

    def __init__(self, robot: Robot):
        self.robot = robot

    @abc.abstractmethod
    def _estimate(self, inputs: JointInputs) -> WrenchEstimate:
        """Stateless estimators implement this; stateful ones implement `session()` instead."""

    def estimate(self, inputs: JointInputs) -> WrenchEstimate:
        """Estimates for a batch; for a stateful estimator the batch is one time-ordered sequence."""
        out = self.session().step(inputs) if self.stateful else self._estimate(inputs)
        if self.models_dynamics or inputs.qd is None:
            return out
        check = self.__dict__.get("_motion_check")
        if check is None:
            from service.estimators.motion import MotionCheck  # motion imports this module

            check = self.__dict__["_motion_check"] = MotionCheck(self.robot)
        return check.mark(inputs, out)

    def session(self) -> EstimatorSession:
        return _StatelessSession(self)

    def describe(self) -> dict[str, Any]:
        return {"kind": self.kind, "robot": self.robot.id, "stateful": self.stateful}
