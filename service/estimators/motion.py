"""What a static estimator leaves out on a moving robot: the nominal inertial joint torque, and its correction.

A moving robot's joints measure (service.physics.core's sign)

    tau = M(q) qdd + C(q, qd) qd + g(q) - J^T F,

while a static estimator (PFEM/DLS, the static DNN, tool gravity) balances tau = g(q) - J^T F: it takes the
inertial joint torque tau_dyn = M(q) qdd + C(q, qd) qd (N·m; N for a prismatic joint) for contact, so its wrench
carries J^+T tau_dyn on top of the true one.

- `InertialTorque` computes tau_dyn with the robot's nominal model, one RNEA per sample on a gravity-free copy of
  the model (pinocchio.rnea(q, qd, qdd) with g = 0 is M qdd + C qd exactly; the same as rnea(q, qd, qdd) - g(q)
  at half the cost). With qdd absent it is C(q, qd) qd alone (the velocity-product part).
- `MotionCheck` is what every static estimator's answer goes through (`Estimator.estimate`, for estimators whose
  `models_dynamics` is False): `WrenchEstimate.dynamics_ignored` = |tau_dyn|_2 (2-norm over the joints, N·m) and
  FLAG_DYNAMICS_IGNORED where it exceeds the torque sensing's own measuring error on that sample (rule below).
  Without qd nothing is known about the motion: the value stays None and no flag is set.
- `InertiaCompensated` wraps a static estimator into a dynamic one: tau - tau_dyn goes into the static model, so
  it recovers J^T F = g(q) + tau_dyn - tau. qdd, which controllers rarely send, is the backward difference of qd
  kept in the session, low-passed (first order, `accel_filter_s`) because qd itself is often a difference of
  encoder counts; a qdd the client sends is used as it is.

Threshold rule (`MotionCheck.threshold`): per joint k, the sensing error floor is
u_k = max(RESOLUTION_COUNTS · resolution_k, relative_error_k · |tau_k|) — ten counts of the torque sensor (of the
motor current times K_T·gear on a motor-current robot, which has no relative error), or the datasheet's
relative measuring error of the reading, whichever is larger; the flag fires when |tau_dyn|_2 > |u|_2. Below that
the ignored torque is inside what the sensors themselves cannot tell apart.

Runtime only: numpy and Pinocchio.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import pinocchio as pin

from service.estimators.base import FLAG_DYNAMICS_IGNORED, Estimator, EstimatorSession, JointInputs, WrenchEstimate
from service.robots.robot import Robot

#: Sensor counts of the resolution below which an ignored inertial torque is not reported (see the module doc).
RESOLUTION_COUNTS = 10.0
#: Default time constant (s) of the low-pass on the differentiated joint acceleration of `InertiaCompensated`.
ACCEL_FILTER_S = 0.005
#: A qd change above JUMP_FACTOR · v_max · dt between two samples (v_max/s = 50 v_max per second: ~85 rad/s² on
#: an iiwa's base joints, ten times what its drives reach) is a discontinuity of the stream, not an acceleration.
JUMP_FACTOR = 50.0
#: Velocity (rad/s, m/s) of the tanh smoothing of sign(qd) in the friction term (as `identified.V_SMOOTH`).
V_SMOOTH = 1e-3


def torque_resolution(robot: Robot) -> np.ndarray:
    """Per-joint resolution of the measured joint torque [n], N·m (N).

    One count of the torque sensor, or K_T·gear times one count of the motor current on a motor-current robot.
    """
    s = robot.sensing
    if s.torque_resolution is not None:
        return np.asarray(s.torque_resolution, dtype=float)
    if s.current_resolution is not None and s.torque_constant is not None and s.gear_ratio is not None:
        return np.asarray(s.current_resolution, dtype=float) * s.current_to_torque
    return np.zeros(robot.dof)


class InertialTorque:
    """tau_dyn = M(q) qdd + C(q, qd) qd of the nominal model (N·m, N), [N, n]; thread-safe (a model copy per thread)."""

    def __init__(self, robot: Robot):
        self.robot = robot
        self.dof = robot.dof
        template = robot.model.copy()
        template.gravity.linear = np.zeros(3)  # RNEA without gravity: M qdd + C qd, one pass
        self._template = template
        self._local = threading.local()
        self._zero = np.zeros(self.dof)
        self._zero.flags.writeable = False

    def _model_data(self) -> tuple[pin.Model, pin.Data]:
        st = getattr(self._local, "st", None)
        if st is None:
            model = self._template.copy()
            st = self._local.st = (model, model.createData())
        return st

    def one(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray | None = None) -> np.ndarray:
        """tau_dyn [n] of one sample: q, qd, qdd [n] (qdd None: C(q, qd) qd)."""
        model, data = self._model_data()
        return pin.rnea(model, data, q, qd, self._zero if qdd is None else qdd)

    def __call__(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray | None = None) -> np.ndarray:
        """q, qd, qdd [N, n] float64 (validated by the caller); qdd None: C(q, qd) qd alone."""
        model, data = self._model_data()
        N = q.shape[0]
        out = np.empty((N, self.dof))
        for i in range(N):
            out[i] = pin.rnea(model, data, q[i], qd[i], self._zero if qdd is None else qdd[i])
        return out


class MotionCheck:
    """|tau_dyn|_2 per sample and FLAG_DYNAMICS_IGNORED above the sensing floor (module docstring's rule)."""

    def __init__(self, robot: Robot):
        self.robot = robot
        self.inertial = InertialTorque(robot)
        self.counts_floor = RESOLUTION_COUNTS * torque_resolution(robot)
        rel = robot.sensing.relative_error
        self.relative_error = None if rel is None else np.asarray(rel, dtype=float)
        self._factor = robot.sensing.current_to_torque if robot.sensing_mode == "motor_current" else None
        self._floor_norm = float(np.linalg.norm(self.counts_floor))

    def threshold(self, tau: np.ndarray | None, n_samples: int) -> np.ndarray:
        """|u|_2 [N] (N·m): u_k = max(RESOLUTION_COUNTS · resolution_k, relative_error_k · |tau_k|)."""
        if tau is None or self.relative_error is None:
            return np.full(n_samples, self._floor_norm)
        return np.linalg.norm(np.maximum(self.counts_floor, self.relative_error * np.abs(tau)), axis=1)

    def measured_torque(self, inputs: JointInputs) -> np.ndarray | None:
        if inputs.tau is not None:
            return inputs.tau
        if inputs.cur is not None and self._factor is not None:
            return inputs.cur * self._factor
        return None

    def evaluate(self, inputs: JointInputs) -> tuple[np.ndarray, np.ndarray] | None:
        """(dynamics_ignored [N] N·m, flags [N] int64 with FLAG_DYNAMICS_IGNORED), or None without qd."""
        qd = inputs.qd
        if qd is None:
            return None
        q = inputs.q
        qdd = inputs.qdd
        tau = self.measured_torque(inputs)
        if q.shape[0] == 1:  # the streaming case: squared norms by dot products, the threshold only when needed
            row = self.inertial.one(q[0], qd[0], None if qdd is None else qdd[0])
            value2 = float(row.dot(row))
            fires = value2 > self._floor_norm**2
            if fires and tau is not None and self.relative_error is not None:
                u = np.maximum(self.counts_floor, self.relative_error * np.abs(tau[0]))
                fires = value2 > float(u.dot(u))
            return np.array([math.sqrt(value2)]), np.array([FLAG_DYNAMICS_IGNORED if fires else 0], dtype=np.int64)
        values = np.linalg.norm(self.inertial(q, qd, qdd), axis=1)
        flags = np.where(values > self.threshold(tau, q.shape[0]), FLAG_DYNAMICS_IGNORED, 0).astype(np.int64)
        return values, flags

    def mark(self, inputs: JointInputs, est: WrenchEstimate) -> WrenchEstimate:
        """`est` with dynamics_ignored filled and the flag set (in place: the estimate was just built), or as is."""
        res = self.evaluate(inputs)
        if res is None:
            return est
        values, flags = res
        object.__setattr__(est, "dynamics_ignored", values)
        object.__setattr__(est, "flags", est.flags | flags)
        return est


# --- the correction --------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class JointFriction:
    """Per-joint friction of the moving robot: tau_f = fc · tanh(qd / v_smooth) + fv · qd (N·m; N if prismatic).

    fc [n] N·m, fv [n] N·m·s/rad, identified on free motion (`fit_joint_friction`).
    """

    fc: tuple[float, ...]
    fv: tuple[float, ...]
    v_smooth: float = V_SMOOTH

    def torque(self, qd: np.ndarray) -> np.ndarray:
        return np.asarray(self.fc) * np.tanh(qd / self.v_smooth) + np.asarray(self.fv) * qd

    def to_dict(self) -> dict[str, Any]:
        return {"fc": [float(x) for x in self.fc], "fv": [float(x) for x in self.fv], "v_smooth": self.v_smooth}

    @staticmethod
    def from_dict(d: dict[str, Any], dof: int) -> JointFriction:
        fc, fv = tuple(float(x) for x in d["fc"]), tuple(float(x) for x in d["fv"])
        if len(fc) != dof or len(fv) != dof:
            raise ValueError(f"settings.friction needs fc and fv with {dof} values each")
        return JointFriction(fc, fv, float(d.get("v_smooth", V_SMOOTH)))


@dataclass(frozen=True)
class CompensationSettings:
    """How `InertiaCompensated` gets qdd and what else it takes out of the measured torque.

    accel_filter_s: first-order low-pass time constant (s) of the differentiated qd; dt: the sample period (s) used
    when samples carry no time; jump_factor: a change of qd between two samples above jump_factor · v_max (the
    joint's velocity limit, per second) · dt is no acceleration a drive makes but a discontinuity of the stream (a
    session that starts while the robot moves, a replay that loops, dropped samples): the differentiation restarts
    there; friction: the moving robot's joint friction, None to leave it in.
    """

    accel_filter_s: float = ACCEL_FILTER_S
    dt: float = 1e-3
    jump_factor: float = JUMP_FACTOR
    friction: JointFriction | None = None

    @staticmethod
    def from_settings(settings: dict[str, Any], dof: int) -> CompensationSettings:
        """From a bundle's settings: {"dynamics": "nominal", "accel_filter_s": 0.005, "friction": {...}, ...}."""
        tc = float(settings.get("accel_filter_s", ACCEL_FILTER_S))
        dt = float(settings.get("dt", 1e-3))
        jump = float(settings.get("jump_factor", JUMP_FACTOR))
        if not (tc >= 0 and math.isfinite(tc)) or not (dt > 0 and math.isfinite(dt)) or not jump > 0:
            raise ValueError(f"settings.accel_filter_s must be >= 0 s, dt > 0 s and jump_factor > 0, got {tc}, {dt}, "
                             f"{jump}")
        fr = settings.get("friction")
        return CompensationSettings(tc, dt, jump, None if fr is None else JointFriction.from_dict(fr, dof))


class InertiaCompensated(Estimator):
    """A static estimator on tau - (M qdd + C qd) (nominal model): its static balance then holds on a moving robot.

    J^T F = g(q) + M(q) qdd + C(q, qd) qd - tau, F at the static estimator's frame (flange, flange axes: N, N·m).
    Stateful: the session differentiates qd to qdd (backward difference, low-passed with time constant
    `accel_filter_s`; 0 at a session's first sample) unless the samples carry qdd. Samples without qd get the
    static answer, with no correction (and no dynamics_ignored value: the motion is unknown).
    """

    stateful = True
    models_dynamics = True
    kind: ClassVar[str]

    def __init__(self, static: Estimator, settings: CompensationSettings | None = None):
        if static.models_dynamics or static.stateful:
            raise ValueError(f"{type(static).__name__} is not a stateless static estimator: nothing to compensate")
        super().__init__(static.robot)
        self.static = static
        self.kind = static.kind  # type: ignore[misc]  # the bundle's kind: the same wrench, frame and flags
        self.settings = settings or CompensationSettings()
        self.inertial = InertialTorque(static.robot)
        #: Per-joint bound of |qd_k - qd_{k-1}| / dt beyond which the stream jumped (rad/s², m/s²).
        self.jump_limit = self.settings.jump_factor * np.asarray(static.robot.velocity_limit, dtype=float)
        friction = self.settings.friction
        self._fc = None if friction is None else np.asarray(friction.fc)
        self._fv = None if friction is None else np.asarray(friction.fv)

    @property
    def last_stage_seconds(self) -> Any:
        """The static estimator's stage timings, if it keeps any (read per streamed sample: no __getattr__ miss)."""
        return getattr(self.static, "last_stage_seconds", None)

    def __getattr__(self, name: str) -> Any:  # name, gravity, intervals, physics...: the static estimator's
        if name == "static":
            raise AttributeError(name)
        return getattr(self.static, name)

    def _estimate(self, inputs: JointInputs) -> WrenchEstimate:  # pragma: no cover - stateful: session() is used
        return self.session().step(inputs)

    def session(self) -> InertiaCompensatedSession:
        return InertiaCompensatedSession(self)

    def corrected(self, inputs: JointInputs, qdd: np.ndarray | None) -> JointInputs:
        """`inputs` with tau replaced by tau - tau_dyn - tau_friction (tau_friction where the settings have one).

        On a motor-current robot cur is converted to joint torque (K_T·gear·I) first.
        """
        assert inputs.qd is not None
        tau = inputs.joint_torque(self.robot, self.kind)
        fields = dict(inputs.__dict__)
        tau_model = self.inertial(inputs.q, inputs.qd, qdd)
        friction = self.settings.friction
        if friction is not None:  # JointFriction.torque with its coefficients as arrays once (the same numbers)
            tau_model += self._fc * np.tanh(inputs.qd / friction.v_smooth) + self._fv * inputs.qd
        fields["tau"] = tau - tau_model
        fields["cur"] = None
        out = object.__new__(JointInputs)
        out.__dict__.update(fields)
        return out

    def describe(self) -> dict[str, Any]:
        return self.static.describe() | {"stateful": True, "dynamics": "nominal",
                                         "accel_filter_s": self.settings.accel_filter_s}


class InertiaCompensatedSession(EstimatorSession):
    """qd and filtered qdd of the previous sample, and its time."""

    def __init__(self, est: InertiaCompensated):
        self.est = est
        self.reset()

    def reset(self) -> None:
        self.prev_qd: np.ndarray | None = None
        self.prev_t: float | None = None
        self.qdd: np.ndarray | None = None
        self.restart = True

    def acceleration(self, inputs: JointInputs) -> np.ndarray:
        """Filtered backward-difference qdd [k, n] for the next k samples (rad/s², m/s²).

        0 at a session's first sample; a non-positive time step or a qd jump (`CompensationSettings.jump_factor`)
        holds the previous value and restarts the filter from the next difference.
        """
        qd = inputs.qd
        assert qd is not None
        t = inputs.t
        out = np.empty_like(qd)
        for i in range(qd.shape[0]):
            out[i] = self._step(qd[i], None if t is None else float(t[i]))
        return out

    def _step(self, qd: np.ndarray, t_i: float | None) -> np.ndarray:
        """One sample (qd [n], t_i s or None): its filtered qdd [n], the filter state moved on."""
        est, st = self.est, self.est.settings
        prev_qd, prev_t, acc = self.prev_qd, self.prev_t, self.qdd
        dt = st.dt if (t_i is None or prev_t is None) else t_i - prev_t
        raw = None
        if prev_qd is not None:
            diff = qd - prev_qd
            if not (dt <= 0 or bool(np.any(np.abs(diff) > est.jump_limit * dt))):  # else a discontinuity
                raw = diff / dt
        if raw is None:
            value = np.zeros(qd.shape[0]) if acc is None else acc
            self.restart = True
        else:
            if acc is None or self.restart or st.accel_filter_s == 0:
                acc = raw
            else:
                alpha = 1.0 - math.exp(-dt / st.accel_filter_s)
                acc = acc + alpha * (raw - acc)
            value = acc
            self.restart = False
        self.prev_qd, self.prev_t = qd.copy(), t_i
        self.qdd = acc  # a fresh array (never written in place), or the previous one
        return value

    def step(self, inputs: JointInputs) -> WrenchEstimate:
        est = self.est
        if inputs.qd is None:
            return est.static._estimate(inputs)
        qdd = inputs.qdd if inputs.qdd is not None else self.acceleration(inputs)
        return est.static._estimate(est.corrected(inputs, qdd))


def wrap_if_configured(estimator: Estimator, settings: dict[str, Any]) -> Estimator:
    """The bundle's estimator, inertia-compensated when its settings say {"dynamics": "nominal"}."""
    mode = settings.get("dynamics", "static")
    if mode == "static":
        return estimator
    if mode != "nominal":
        raise ValueError(f"settings.dynamics {mode!r} is not one of static, nominal")
    return InertiaCompensated(estimator, CompensationSettings.from_settings(settings, estimator.robot.dof))


def fit_joint_friction(static: Estimator, inputs: JointInputs, qdd: np.ndarray,
                       v_smooth: float = V_SMOOTH) -> tuple[JointFriction, np.ndarray]:
    """Per-joint Coulomb + viscous friction of a moving robot seen through a static model, by least squares.

    On free-motion samples (no contact: J^T F = 0) the torque the static model and the nominal dynamics leave,
    r = tau - tau_0(q) - (M qdd + C qd) (tau_0: the static model's own gravity model, N·m), is fitted per joint k as
    r_k = fc_k tanh(qd_k / v_smooth) + fv_k qd_k + b_k. The offset b_k is fitted so that a sensor offset or gravity
    misfit does not bias fc_k, and left out of the model: the static model already has its own (a retrained
    network learned the offsets of its calibration). Returns (friction, residual RMS per joint after the fit, N·m).
    """
    if inputs.qd is None:
        raise ValueError("fitting friction needs qd")
    gravity = getattr(static, "gravity", None)
    if gravity is None:
        raise ValueError(f"{type(static).__name__} has no gravity model to fit friction against")
    q, qd = inputs.q, inputs.qd
    tau = inputs.joint_torque(static.robot, static.kind)
    assert inputs.gravity is not None
    r = tau - gravity.predict(q, inputs.gravity) - InertialTorque(static.robot)(q, qd, qdd)
    n = q.shape[1]
    fc, fv, rms = np.zeros(n), np.zeros(n), np.zeros(n)
    for k in range(n):
        A = np.stack([np.tanh(qd[:, k] / v_smooth), qd[:, k], np.ones(q.shape[0])], axis=1)
        sol, *_ = np.linalg.lstsq(A, r[:, k], rcond=None)
        fc[k], fv[k] = sol[0], sol[1]
        rms[k] = float(np.sqrt(np.mean((r[:, k] - A @ sol) ** 2)))
    return JointFriction(tuple(fc.tolist()), tuple(fv.tolist()), v_smooth), rms
