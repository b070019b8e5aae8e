"""Residual estimators for moving robots (seeds 001 and 002): free-motion model, residual, Kalman filter, Jacobian.

Per sample, in a streaming session:
1. a free-motion model predicts what the joints would measure without contact: an ONNX network (per-joint MLPs or
   the single MLP of seed 002 on [q, qd, ...]; GRU or CNN-GRU of seed 001 over a sliding window kept in the
   session) or the identified rigid-body + friction model (`identified.py`, accelerations differentiated in the
   session);
2. the residual is the external joint torque. Motor-current robots (seed 001 eq. 5-6): I_meas = I_pred + I_e, and
   seed 001's tau_e = K_T·gear·(I_meas - I_pred) is the extra torque the actuators exert; joint-torque robots
   (seed 002 eq. 4): tau - tau_dyn. In this project's sign (service.physics.core: tau = ... - J^T F) the external
   torque the contact causes is its negative, tau_ext = J^T F = K_T·gear·(I_pred - I_meas) (resp. tau_dyn - tau),
   which is what `WrenchEstimate.tau_ext` holds;
3. optionally the per-joint Kalman filter of seed 001 §4 (`kalman.py`, velocity-adaptive Q; state in the session);
4. the wrench at the flange (flange axes): F = J^-T tau_ext (seed 002 eq. 5) solved in the SVD basis of J
   (`jacobian.observability`) with a damped pseudo-inverse: gain s / (s² + λ²) per singular direction, λ² =
   damping² + max(0, ε² - s_min²), ε = singular_ratio · s_max, applied only where the pose is near-singular in
   physical units (`jacobian.near_singular`: a direction the joints see with a noise gain above 50 N per N·m).
   Elsewhere it is the exact inverse; at a near-singular pose the damping rises to ε so that every gain stays
   <= 1/ε: a bounded answer with FLAG_NEAR_SINGULAR instead of 10^4 N. Directions no joint sees (fewer than 6
   joints) are not damped: the contact model answers them as unobservable. `condition_number(estimate)` = s_max / s_min.

`estimate` on a batch is a fresh session over the batch in order; a session fed the same samples one by one or in
any chunks gives identical numbers. FLAG_WARMING_UP marks the first window - 1 samples of a sequence model (the
window is padded with the first sample, as in training); FLAG_OUT_OF_RANGE an input more than 10 % of its training
range (the bundle's min-max normaliser: the min/max of each network input in training) outside it, and
`WrenchEstimate.out_of_range` names the channels (q_k, qd_k, load_mass; `envelope.InputEnvelope`). These estimates
carry no calibrated sigma, so there is no interval to widen.

Runtime: numpy, Pinocchio and onnxruntime only, never torch.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from service.errors import WrenchError
from service.estimators.base import (
    FLAG_NEAR_SINGULAR,
    FLAG_OUT_OF_RANGE,
    FLAG_WARMING_UP,
    Estimator,
    EstimatorSession,
    JointInputs,
    MissingInput,
    WrenchEstimate,
)
from service.estimators.contact import characteristic_length, flange_rank
from service.estimators.envelope import InputEnvelope
from service.estimators.identified import IdentifiedModel
from service.estimators.jacobian import WEAK_DIRECTION_RATIO, near_singular, observability
from service.estimators.kalman import JointKalman, KalmanParams
from service.estimators.onnx import make_session
from service.estimators.scaling import MinMax
from service.robots.robot import Robot

#: Input channels a free-motion network may take, in this order.
CHANNELS = ("q", "qd", "load_mass")
#: How far (fraction of the training range) an input may leave the range before FLAG_OUT_OF_RANGE.
RANGE_MARGIN = 0.1


class ResidualBundleError(WrenchError):
    def __init__(self, problem: str):
        super().__init__(f"residual bundle: {problem}")


def feature_names(robot: Robot, channels: Sequence[str]) -> tuple[list[str], list[str]]:
    """Names and units of the network inputs for `channels` (q_1.., qd_1.., load_mass)."""
    names, units = [], []
    for ch in channels:
        if ch == "q":
            names += [f"q_{k + 1}" for k in range(robot.dof)]
            units += list(robot.joint_units)
        elif ch == "qd":
            names += [f"qd_{k + 1}" for k in range(robot.dof)]
            units += [u + "/s" for u in robot.joint_units]
        elif ch == "load_mass":
            names.append("load_mass")
            units.append("kg")
        else:
            raise ResidualBundleError(f"unknown input channel {ch!r}; known: {', '.join(CHANNELS)}")
    return names, units


def build_features(channels: Sequence[str], q: np.ndarray, qd: np.ndarray | None,
                   load_mass: np.ndarray | None) -> np.ndarray:
    """Network inputs [N, d] in `channels` order (a missing load_mass is 0: no declared payload)."""
    parts = []
    for ch in channels:
        if ch == "q":
            parts.append(q)
        elif ch == "qd":
            if qd is None:
                raise MissingInput("residual", "qd")
            parts.append(qd)
        elif ch == "load_mass":
            parts.append(np.zeros((q.shape[0], 1)) if load_mass is None else np.asarray(load_mass).reshape(-1, 1))
    return np.concatenate(parts, axis=1)


def envelope_channels(channels: Sequence[str], n_features: int) -> tuple[str, ...]:
    """Names of the `n_features` network inputs of `channels` (q_k, qd_k, load_mass; x_k for a generic input)."""
    joint = [c for c in channels if c != "load_mass"]
    width = (n_features - ("load_mass" in channels)) // max(1, len(joint))
    names: list[str] = []
    for ch in channels:
        names += ["load_mass"] if ch == "load_mass" else [f"{ch}_{k + 1}" for k in range(width)]
    if len(names) != n_features:  # a layout this cannot split: number the inputs
        names = [f"x_{k + 1}" for k in range(n_features)]
    return tuple(names)


# --- free-motion predictors ---------------------------------------------------------------------------------------

class NetworkPredictor:
    """An ONNX free-motion network: features (min-max to [-1, 1]) -> measured channel (y = y_n · std + mean)."""

    def __init__(self, session: Any, channels: Sequence[str], normaliser: MinMax, out_mean: np.ndarray,
                 out_std: np.ndarray, window: int = 0, input_name: str = "x", output_name: str = "y",
                 kind: str = "network"):
        self.session = session
        self.channels = tuple(channels)
        self.norm = normaliser
        self.out_mean = np.asarray(out_mean, dtype=float)
        self.out_std = np.asarray(out_std, dtype=float)
        self.window = int(window)
        self.input_name, self.output_name = input_name, output_name
        self.kind = kind
        self._scale = (2.0 / (normaliser.high - normaliser.low)).astype(float)
        self._low = np.asarray(normaliser.low, dtype=float)
        #: The training envelope: the normaliser's min/max per input, RANGE_MARGIN of the span on each side.
        self.envelope = InputEnvelope(envelope_channels(self.channels, self._low.size), self._low,
                                      np.asarray(normaliser.high, dtype=float), RANGE_MARGIN)

    def new_state(self) -> dict[str, Any]:
        return {"buffer": None, "seen": 0}

    def predict(self, state: dict[str, Any], inputs: JointInputs
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Prediction [k, n], warming-up mask [k], out-of-range mask [k, C] (`self.envelope`'s channels)."""
        x = build_features(self.channels, inputs.q, inputs.qd, inputs.load_mass)
        out_of_range = self.envelope.mask(x)
        z = (x - self._low) * self._scale - 1.0
        z32 = z.astype(np.float32)
        k = z32.shape[0]
        if self.window > 0:
            W = self.window
            buf = state["buffer"]
            if buf is None:
                buf = np.repeat(z32[:1], W, axis=0)
            if k == 1:  # streaming: shift the window in place (the same values the batch path builds)
                buf[:-1] = buf[1:]
                buf[-1] = z32[0]
                feed = buf[None]  # [1, W, d], contiguous; ONNX Runtime copies its inputs
                state["buffer"] = buf
            else:
                seq = np.concatenate([buf[1:], z32], axis=0)  # [W - 1 + k, d]
                windows = np.lib.stride_tricks.sliding_window_view(seq, W, axis=0).transpose(0, 2, 1)
                feed = np.ascontiguousarray(windows)  # [k, W, d]
                state["buffer"] = seq[-W:].copy()
            seen = state["seen"]
            warming = (seen + np.arange(k)) < W - 1
            state["seen"] = seen + k
        else:
            feed = z32
            warming = np.zeros(k, dtype=bool)
        y = self.session.run([self.output_name], {self.input_name: feed})[0].astype(float)
        return y * self.out_std + self.out_mean, warming, out_of_range


class IdentifiedPredictor:
    """The identified rigid-body + friction model; qdd by backward difference of qd kept in the session."""

    kind = "identified"
    envelope = None  # a physical model: no training envelope

    def __init__(self, model: IdentifiedModel, dt: float):
        self.model = model
        self.dt = float(dt)

    def new_state(self) -> dict[str, Any]:
        return {"qd": None, "t": None}

    def predict(self, state: dict[str, Any], inputs: JointInputs
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        qd = inputs.qd
        if qd is None:
            raise MissingInput("residual (identified)", "qd")
        k = qd.shape[0]
        qdd = np.zeros_like(qd)
        prev_qd, prev_t = state["qd"], state["t"]
        for i in range(k):
            t_i = None if inputs.t is None else float(inputs.t[i])
            if prev_qd is not None:
                dt = self.dt if (t_i is None or prev_t is None) else t_i - prev_t
                if dt > 0:
                    qdd[i] = (qd[i] - prev_qd) / dt
            prev_qd, prev_t = qd[i], t_i
        state["qd"], state["t"] = prev_qd, prev_t
        assert inputs.gravity is not None
        tau = self.model.predict(inputs.q, qd, qdd, inputs.gravity, inputs.load_mass, inputs.load_com)
        return tau, np.zeros(k, dtype=bool), None


# --- the mapping ----------------------------------------------------------------------------------------------------

def damped_wrench(J: np.ndarray, tau_ext: np.ndarray, damping: float = 0.0,
                  singular_ratio: float = WEAK_DIRECTION_RATIO, length_m: float = 1.0, full_rank: int | None = None,
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """F [N, 6] solving J^T F = tau_ext with the adaptive damping of the module docstring; also s, U, flags.

    J [N, 6, n] (flange, local), tau_ext [N, n]. s [N, 6] singular values of J^T (zero-padded when n < 6), U [N, 6, 6]
    their wrench directions, flags FLAG_NEAR_SINGULAR where `jacobian.near_singular` (moments scaled by length_m).
    """
    U, s, Vt = observability(J)
    n = J.shape[2]
    k = min(6, n)
    sk = s[:, :k]
    eps = singular_ratio * s[:, :1]
    s_min = s[:, k - 1 : k]
    weak = near_singular(J, length_m, full_rank=min(6, n) if full_rank is None else full_rank)
    lam2 = damping**2 + np.where(weak[:, None], np.maximum(eps**2 - s_min**2, 0.0), 0.0)
    proj = np.einsum("nij,nj->ni", Vt[:, :k, :], tau_ext)
    denom = sk**2 + lam2
    gain = np.divide(sk, denom, out=np.zeros_like(sk), where=denom > 0)
    F = np.einsum("nij,nj->ni", U[:, :, :k], gain * proj)
    flags = np.where(weak, FLAG_NEAR_SINGULAR, 0).astype(np.int64)
    return F, s, U, flags


def condition_number(estimate: WrenchEstimate) -> np.ndarray:
    """s_max / s_min of J^T per sample (inf where a direction is unobservable)."""
    s = estimate.singular_values
    if s is None:
        raise ValueError("this estimate carries no singular values")
    with np.errstate(divide="ignore"):
        return np.where(s[:, -1] > 0, s[:, 0] / s[:, -1], np.inf)


# --- the estimator -------------------------------------------------------------------------------------------------

class ResidualEstimator(Estimator):
    """Free-motion model + residual + optional Kalman filter + damped Jacobian mapping (streaming)."""

    kind = "residual"
    stateful = True
    models_dynamics = True  # a free-motion model of the moving robot: no inertial torque is ignored

    def __init__(self, robot: Robot, predictor: NetworkPredictor | IdentifiedPredictor, target: str = "cur",
                 kalman: KalmanParams | None = None, damping: float = 0.0,
                 singular_ratio: float = WEAK_DIRECTION_RATIO, name: str = "residual"):
        """`target`: what the predictor answers, "cur" (motor current, A) or "tau" (joint torque, N·m / N)."""
        super().__init__(robot)
        if target not in ("cur", "tau"):
            raise ResidualBundleError(f"target must be cur or tau, got {target!r}")
        if target == "cur" and robot.sensing_mode != "motor_current":
            raise ResidualBundleError(f"a current model needs a motor-current robot; {robot.id} senses "
                                      f"{robot.sensing_mode}")
        if kalman is not None and kalman.n != robot.dof:
            raise ResidualBundleError(f"kalman settings for {kalman.n} joints, {robot.id} has {robot.dof}")
        self.predictor = predictor
        self.target = target
        self.kalman = kalman
        self.damping = float(damping)
        self.singular_ratio = float(singular_ratio)
        self.length_m = characteristic_length(robot)
        self.full_rank = flange_rank(robot)
        self.name = name
        self.factor = robot.sensing.current_to_torque if robot.sensing_mode == "motor_current" else None
        self._model = robot.model.copy()
        self._data = self._model.createData()
        self._fid = self._model.getFrameId("flange")

    def _estimate(self, inputs: JointInputs) -> WrenchEstimate:  # pragma: no cover - stateful: session() is used
        return self.session().step(inputs)

    def session(self) -> ResidualSession:
        return ResidualSession(self)

    def measured_torque(self, inputs: JointInputs) -> np.ndarray:
        """What the joints measure, as joint torque (N·m, N): K_T·gear·I for motor current, else tau."""
        if self.factor is not None and inputs.cur is not None:
            return inputs.cur * self.factor
        if inputs.tau is not None:
            return inputs.tau
        raise MissingInput(self.kind, "cur" if self.factor is not None else "tau")

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        out = np.empty((q.shape[0], 6, self.robot.dof))
        for i in range(q.shape[0]):
            out[i] = pin.computeFrameJacobian(self._model, self._data, q[i], self._fid, pin.ReferenceFrame.LOCAL)
        return out

    def describe(self) -> dict[str, Any]:
        return super().describe() | {"name": self.name, "model": self.predictor.kind, "target": self.target,
                                     "kalman": self.kalman is not None, "damping": self.damping,
                                     "singular_ratio": self.singular_ratio,
                                     "window": getattr(self.predictor, "window", 0)}


class ResidualSession(EstimatorSession):
    """Window / acceleration history and Kalman state of one stream."""

    def __init__(self, est: ResidualEstimator):
        self.est = est
        self.reset()

    def reset(self) -> None:
        self.state = self.est.predictor.new_state()
        self.filter = JointKalman(self.est.kalman) if self.est.kalman is not None else None

    def step(self, inputs: JointInputs) -> WrenchEstimate:
        est = self.est
        pred, warming, out_of_range = est.predictor.predict(self.state, inputs)
        if est.target == "cur":
            assert est.factor is not None
            pred = pred * est.factor
        tau_ext = pred - est.measured_torque(inputs)
        if self.filter is not None:
            assert inputs.qd is not None
            tau_ext = self.filter.run(tau_ext, inputs.qd)
        J = est.jacobian(inputs.q)
        F, s, U, flags = damped_wrench(J, tau_ext, est.damping, est.singular_ratio, est.length_m, est.full_rank)
        flags = flags | np.where(warming, FLAG_WARMING_UP, 0)
        channels: tuple[str, ...] = ()
        if out_of_range is not None:
            flags = flags | np.where(out_of_range.any(axis=1), FLAG_OUT_OF_RANGE, 0)
            channels = est.predictor.envelope.channels  # type: ignore[union-attr]
        return WrenchEstimate(wrench=F, frame="flange", flags=flags.astype(np.int64), singular_values=s,
                              weak_directions=U, tau_ext=tau_ext, out_of_range=out_of_range,
                              input_channels=channels)


# --- bundles ----------------------------------------------------------------------------------------------------------

def from_manifest(robot: Robot, manifest: Any, bundle_dir: Any) -> ResidualEstimator:
    """A residual estimator from a `residual` bundle.

    settings: model (joint-mlp, single-mlp, gru, cnn-gru or identified), target (cur or tau), channels (network
    inputs), window (sequence models), damping, singular_ratio, dt (sample period for the identified model's
    differentiation when no t is given), identified_file (JSON of `IdentifiedModel.to_dict`). Networks: one, role
    `free_motion`. Normaliser: minmax over the features; output_scale: y = y_n · std + mean. kalman: optional.
    """
    st = manifest.settings
    model = st.get("model")
    target = st.get("target", "cur")
    kalman = KalmanParams.from_dict(manifest.kalman) if manifest.kalman is not None else None
    common = {"kalman": kalman, "damping": float(st.get("damping", 0.0)),
              "singular_ratio": float(st.get("singular_ratio", WEAK_DIRECTION_RATIO)), "name": manifest.name}
    bundle_dir = Path(bundle_dir)
    if model == "identified":
        fname = st.get("identified_file", "identified.json")
        listed = {f.file for f in manifest.files}
        if fname not in listed:
            raise ResidualBundleError(f"settings.identified_file {fname!r} is not a listed bundle file")
        ident = IdentifiedModel.from_dict(robot, json.loads((bundle_dir / fname).read_text()))
        return ResidualEstimator(robot, IdentifiedPredictor(ident, float(st.get("dt", 0.001))), target="tau",
                                 **common)
    if model not in ("joint-mlp", "single-mlp", "gru", "cnn-gru"):
        raise ResidualBundleError(f"settings.model {model!r} is not one of joint-mlp, single-mlp, gru, cnn-gru, "
                                  "identified")
    nets = [n for n in manifest.networks if n.role == "free_motion"]
    if len(nets) != 1:
        raise ResidualBundleError("needs exactly one network with role free_motion")
    if manifest.normaliser is None or manifest.normaliser.kind != "minmax" or manifest.output_scale is None:
        raise ResidualBundleError("needs a minmax normaliser and an output_scale")
    channels = list(st.get("channels", ["q", "qd"]))
    names, _ = feature_names(robot, channels)
    norm = MinMax(np.asarray(manifest.normaliser.low, dtype=float), np.asarray(manifest.normaliser.high, dtype=float))
    if norm.low.shape != (len(names),):
        raise ResidualBundleError(f"normaliser has {norm.low.size} features, channels {channels} give {len(names)}")
    out_mean = np.asarray(manifest.output_scale.mean, dtype=float)
    out_std = np.asarray(manifest.output_scale.std, dtype=float)
    if out_mean.shape != (robot.dof,):
        raise ResidualBundleError(f"output_scale has {out_mean.size} values, {robot.id} has {robot.dof} joints")
    net = nets[0]
    sess = make_session(bundle_dir / net.file)
    window = int(st.get("window", 0)) if model in ("gru", "cnn-gru") else 0
    pred = NetworkPredictor(sess, channels, norm, out_mean, out_std, window, net.input_name, net.output_name,
                            kind=model)
    return ResidualEstimator(robot, pred, target=target, **common)
