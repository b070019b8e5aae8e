"""Seed 004's window estimator at run time: tendon displacements and tensions over the last n samples -> tip force.

A tendon-driven continuum robot has no rigid Jacobian: the tip force comes from what the tendons measure, and
tendon-sheath friction makes the tensions depend on the loading path (seed 004 §Problem description, Fig. 2), so
the network sees a window of the last n samples (seed 004: n = 50 at 50 Hz) of its features, for seed 004 the 6
channels [q_x+, q_y+, F_Tx+, F_Tx-, F_Ty+, F_Ty-] = tendon_pos_1, tendon_pos_3, tendon_tension_1..4. The joint
positions `q` of `JointInputs` are read only when the bundle's inputs name them (the real TDCR's camera angles);
seed 004's features, and every continuum-twin bundle, leave them out (the twin's q is its unmeasured bending).

Per sample, in a streaming session: the features are picked from `tendon_pos` / `tendon_tension`, min-max scaled
with the bundle's normaliser, pushed into the session's window (a ring held twice over, so the window is one
contiguous view), and the ONNX network (one intra-op thread, session built once) answers the scaled force, which
the output scale maps back to N. The network always runs on one window at a time: an offline batch is the same
sequence of calls as a stream, so `estimate(batch)` (a fresh session over the batch in order) and any chunking of
the same samples into `session().step(...)` calls give bit-identical numbers.

Warm-up: until a session has seen n samples the missing past is filled with its first sample (training pads the
start of every recording the same way); those estimates are finite, answered, and flagged FLAG_WARMING_UP.
Features outside the training range (the bundle's min-max normaliser: each feature's min/max in training) widened
by `range_margin` of its span on each side raise FLAG_OUT_OF_RANGE, and `WrenchEstimate.out_of_range` names them
per sample (channels as `feature_names`: tendon_pos_1, tendon_tension_2, q_4 ...; `envelope.InputEnvelope`).
Intervals (optional, `intervals`): a constant half-width per output, the split-conformal 90 % quantile of |error| on
held-out data (`ConformalIntervals` calibrated with rho = 1: no pose-dependent scale here); sigma [N, 6] carries it on
the output axes (0 on the axes the model does not estimate, whose wrench is 0 too) and widens it outside the
envelope by `envelope.widen_sigma`. Without intervals, sigma is None.
Output: wrench [N, 6] with the bundle's outputs (f_x, f_y) filled in and the rest 0, frame "tip".

Runtime only: numpy and onnxruntime, never torch.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort

from service.errors import NonFiniteInput, ShapeError, WrenchError
from service.estimators.base import (
    FLAG_OUT_OF_RANGE,
    FLAG_WARMING_UP,
    WRENCH_AXES,
    Estimator,
    EstimatorSession,
    JointInputs,
    MissingInput,
    WrenchEstimate,
)
from service.estimators.envelope import InputEnvelope, widen_sigma
from service.estimators.onnx import make_session
from service.estimators.uncertainty import ConformalIntervals

#: Seed 004's 6 features as (input channel, column) pairs.
SEED004_INPUTS: tuple[tuple[str, int], ...] = (("tendon_pos", 0), ("tendon_pos", 2), ("tendon_tension", 0),
                                                ("tendon_tension", 1), ("tendon_tension", 2), ("tendon_tension", 3))
#: Channels a feature may come from. `q` only for robots that measure it (the real TDCR's camera segment angles);
#: the continuum twin's q is ground truth, and its bundles never select it.
INPUT_CHANNELS = ("tendon_pos", "tendon_tension", "q")
#: FLAG_OUT_OF_RANGE when a feature leaves its training range widened by this fraction of the span on each side.
RANGE_MARGIN = 0.05


@dataclass(frozen=True)
class TendonRobot:
    """A robot without a rigid-body description (the continuum twin, the real TDCR), as bundles need one.

    What `write_bundle` / `load_bundle(dir, robot=...)` read of a robot: id, joint names and types (the `q`
    layout), dof, limits and a fingerprint: the sha256 of `description`, canonical JSON of what defines the
    mechanism and its channel layout (a bundle trained for another layout is refused).
    """

    id: str
    joint_names: tuple[str, ...]
    joint_types: tuple[str, ...]
    description: str
    lower_limits: tuple[float, ...]
    upper_limits: tuple[float, ...]
    sensing_mode: str = "tendon"
    has_ft_sensor: bool = False
    n_tendons: int = 4
    name: str = ""

    @property
    def dof(self) -> int:
        return len(self.joint_names)

    @property
    def lower(self) -> np.ndarray:
        return np.asarray(self.lower_limits, dtype=float)

    @property
    def upper(self) -> np.ndarray:
        return np.asarray(self.upper_limits, dtype=float)

    def fingerprint(self) -> str:
        return hashlib.sha256(self.description.encode()).hexdigest()


def continuum_robot() -> TendonRobot:
    """The continuum twin (`service.sim.continuum.CONTINUUM_ROBOT`) as a bundle robot: q = (theta_x, theta_y)."""
    from service.sim.continuum import CONTINUUM_ROBOT, TENDON_NAMES

    like = CONTINUUM_ROBOT
    desc = {"id": like.id, "dof": like.dof, "joint_types": list(like.joint_types), "n_tendons": like.n_tendons,
            "tendons": list(TENDON_NAMES), "q": "bending vector (theta_x, theta_y), rad, force frame",
            "tendon_pos": "m, one pulley per pair (pos_2 = -pos_1, pos_4 = -pos_3)", "tendon_tension": "N",
            "model": "service.sim.continuum constant-curvature 2-DoF segment"}
    limit = float(np.radians(90.0))
    return TendonRobot(id=like.id, joint_names=("theta_x", "theta_y"), joint_types=tuple(like.joint_types),
                       description=json.dumps(desc, sort_keys=True), lower_limits=(-limit, -limit),
                       upper_limits=(limit, limit), n_tendons=like.n_tendons,
                       name="tendon-driven continuum segment (seed 004 twin)")


#: Robots without a rigid-body description that bundles and the registry resolve by id (not in service/robots).
TENDON_ROBOTS = {"continuum": continuum_robot}
_resolved: dict[str, TendonRobot] = {}


def tendon_robot(robot_id: str) -> TendonRobot | None:
    """The tendon robot of that id (the same object on every call), or None when the id is not one."""
    make = TENDON_ROBOTS.get(robot_id)
    if make is None:
        return None
    if robot_id not in _resolved:
        _resolved[robot_id] = make()
    return _resolved[robot_id]


class SequenceBundleError(WrenchError):
    """A sequence bundle that is internally inconsistent."""

    def __init__(self, problem: str):
        super().__init__(f"sequence bundle: {problem}")


class SequenceEstimator(Estimator):
    """Window of tendon features -> ONNX network -> tip force (seed 004), with a sliding window per session."""

    kind = "sequence"
    stateful = True
    models_dynamics = True  # a free-motion model of the moving robot: no inertial torque is ignored

    def __init__(self, robot: Any, session: ort.InferenceSession | str | Path | bytes, *, window: int,
                 low: Sequence[float] | np.ndarray, high: Sequence[float] | np.ndarray,
                 out_mean: Sequence[float] | np.ndarray, out_std: Sequence[float] | np.ndarray,
                 inputs: Sequence[tuple[str, int]] = SEED004_INPUTS, outputs: Sequence[str] = ("f_x", "f_y"),
                 range_margin: float = RANGE_MARGIN, frame: str = "tip", name: str = "sequence",
                 input_name: str | None = None, output_name: str | None = None,
                 intervals: ConformalIntervals | None = None):
        """`low`/`high`: the min-max normaliser (feature -> [-1, 1]); y = y_net * out_std + out_mean (N)."""
        super().__init__(robot)
        self.name = name
        self.frame = frame
        self.window = int(window)
        if self.window < 1:
            raise SequenceBundleError(f"window must be >= 1, got {window}")
        self.inputs = [(str(ch), int(col)) for ch, col in inputs]
        for ch, col in self.inputs:
            if ch not in INPUT_CHANNELS or col < 0:
                raise SequenceBundleError(f"input ({ch!r}, {col}) is not a column of {' or '.join(INPUT_CHANNELS)}")
        self.outputs = list(outputs)
        bad = [o for o in self.outputs if o not in WRENCH_AXES]
        if bad or len(set(self.outputs)) != len(self.outputs):
            raise SequenceBundleError(f"outputs {self.outputs} must be distinct wrench axes ({', '.join(WRENCH_AXES)})")
        self.out_cols = np.array([WRENCH_AXES.index(o) for o in self.outputs])
        f = len(self.inputs)
        self.low = np.asarray(low, dtype=float)
        self.high = np.asarray(high, dtype=float)
        if self.low.shape != (f,) or self.high.shape != (f,):
            raise SequenceBundleError(f"normaliser has {self.low.size}/{self.high.size} values for {f} features")
        if np.any(self.high <= self.low):
            raise SequenceBundleError("normaliser: high must exceed low for every feature")
        self.out_mean = np.asarray(out_mean, dtype=float)
        self.out_std = np.asarray(out_std, dtype=float)
        if self.out_mean.shape != (len(self.outputs),) or self.out_std.shape != (len(self.outputs),):
            raise SequenceBundleError(f"output scale needs {len(self.outputs)} values")
        self.range_margin = float(range_margin)
        self._scale = 2.0 / (self.high - self.low)
        #: The training envelope of the features (the normaliser's min/max, range_margin of the span each side).
        self.envelope = InputEnvelope(tuple(self.feature_names()), self.low, self.high, self.range_margin)
        self.intervals = intervals
        self._half_width = None  # [6]: the calibrated half-width on the output axes, 0 elsewhere
        if intervals is not None:
            if len(intervals.scale) != len(self.outputs):
                raise SequenceBundleError(f"intervals give {len(intervals.scale)} half-widths for "
                                          f"{len(self.outputs)} outputs")
            self._half_width = np.zeros(6)
            self._half_width[self.out_cols] = intervals.half_width(np.asarray(intervals.rho_ref))
        self.onnx_path = Path(session) if isinstance(session, str | Path) else None
        self.session_ort = session if isinstance(session, ort.InferenceSession) else make_session(session)
        self.input_name = input_name or self.session_ort.get_inputs()[0].name
        self.output_name = output_name or self.session_ort.get_outputs()[0].name
        shape = self.session_ort.get_inputs()[0].shape
        if len(shape) != 3 or (isinstance(shape[1], int) and shape[1] != self.window) or (
                isinstance(shape[2], int) and shape[2] != f):
            raise SequenceBundleError(f"network input shape {shape} does not take windows [batch, {self.window}, {f}]")
        out_shape = self.session_ort.get_outputs()[0].shape
        if len(out_shape) != 2 or (isinstance(out_shape[1], int) and out_shape[1] != len(self.outputs)):
            raise SequenceBundleError(f"network output shape {out_shape} does not give {len(self.outputs)} outputs")

    # --- pipeline pieces ----------------------------------------------------------------------------------------
    def features(self, inputs: JointInputs) -> np.ndarray:
        """Raw features [N, F] of the inputs (never `q`)."""
        n = inputs.n_samples
        out = np.empty((n, len(self.inputs)))
        for k, (ch, col) in enumerate(self.inputs):
            arr = getattr(inputs, ch)
            if arr is None:
                raise MissingInput(self.kind, ch, f"send the {ch} columns (features: {self.feature_names()})")
            if arr.shape[0] != n or arr.shape[1] <= col:
                raise ShapeError(ch, f"[{n}, >= {col + 1}]", arr.shape)
            out[:, k] = arr[:, col]
        if not np.all(np.isfinite(out)):
            bad = int(np.argwhere(~np.isfinite(out))[0, 0])
            raise NonFiniteInput(self.inputs[int(np.argwhere(~np.isfinite(out[bad]))[0, 0])][0], bad)
        return out

    def scale(self, x: np.ndarray) -> np.ndarray:
        """Min-max scaling to [-1, 1] over the training range (elementwise: identical row by row or in a batch)."""
        return (x - self.low) * self._scale - 1.0

    def run_window(self, window: np.ndarray) -> np.ndarray:
        """The network on one scaled window [1, W, F] float32: the scaled outputs [n_out]."""
        return self.session_ort.run([self.output_name], {self.input_name: window})[0][0]

    def feature_names(self) -> list[str]:
        return [f"{ch}_{col + 1}" for ch, col in self.inputs]

    @property
    def input_channels(self) -> tuple[str, ...]:
        """The JointInputs channels every sample must carry (in feature order, each once)."""
        return tuple(dict.fromkeys(ch for ch, _ in self.inputs))

    def channel_width(self, channel: str) -> int:
        """The least number of columns `channel` must have (its highest feature column + 1)."""
        return 1 + max(col for ch, col in self.inputs if ch == channel)

    # --- estimator interface ------------------------------------------------------------------------------------
    def _estimate(self, inputs: JointInputs) -> WrenchEstimate:  # pragma: no cover - stateful: session() is used
        return self.session().step(inputs)

    def session(self) -> SequenceSession:
        return SequenceSession(self)

    def describe(self) -> dict[str, Any]:
        return super().describe() | {"name": self.name, "window": self.window, "features": self.feature_names(),
                                     "outputs": self.outputs, "frame": self.frame,
                                     "intervals": self.intervals is not None,
                                     "warm_up": "window padded with the session's first sample, FLAG_WARMING_UP"}


class SequenceSession(EstimatorSession):
    """The sliding window of one stream: a ring buffer [2W, F] (each row written twice: contiguous windows)."""

    def __init__(self, est: SequenceEstimator):
        self.est = est
        self._buf = np.zeros((2 * est.window, len(est.inputs)), dtype=np.float32)
        self.reset()

    def reset(self) -> None:
        self._pos = 0
        self.seen = 0

    def _push(self, row: np.ndarray) -> np.ndarray:
        w = self.est.window
        if self.seen == 0:
            self._buf[:] = row  # warm-up: the missing past is the first sample
        self._buf[self._pos] = row
        self._buf[self._pos + w] = row
        self._pos = (self._pos + 1) % w
        self.seen += 1
        return self._buf[self._pos:self._pos + w][None]

    def step(self, inputs: JointInputs) -> WrenchEstimate:
        est = self.est
        raw = est.features(inputs)
        out_of_range = est.envelope.mask(raw)
        xf = est.scale(raw).astype(np.float32)
        n = raw.shape[0]
        yn = np.empty((n, len(est.outputs)))
        flags = np.zeros(n, dtype=np.int64)
        for i in range(n):
            flags[i] = FLAG_WARMING_UP if self.seen < est.window - 1 else 0
            yn[i] = est.run_window(self._push(xf[i]))
        wrench = np.zeros((n, 6))
        wrench[:, est.out_cols] = yn * est.out_std + est.out_mean
        flags |= np.where(out_of_range.any(axis=1), FLAG_OUT_OF_RANGE, 0)
        sigma = None
        if est._half_width is not None:
            sigma = np.broadcast_to(est._half_width, (n, 6))
            if out_of_range.any():
                sigma = widen_sigma(sigma, est.envelope.distance(raw))
            else:
                sigma = sigma.copy()
        return WrenchEstimate(wrench=wrench, frame=est.frame, sigma=sigma, flags=flags, out_of_range=out_of_range,
                              input_channels=est.envelope.channels)


def from_manifest(robot: Any, manifest: Any, bundle_dir: Any) -> SequenceEstimator:
    """A sequence estimator from a `sequence` bundle.

    Networks: one, role `wrench`, input [batch, W, F] scaled windows, output [batch, n_out] scaled forces.
    normaliser: minmax over the F features (low, high); output_scale: y = y_net * std + mean. settings: `window`
    (W), `inputs` ([[channel, column], ...], default seed 004's six), `outputs` (default [f_x, f_y]), optional
    `range_margin`. output_frame: the frame the force is in (seed 004: the tip). intervals (optional): conformal,
    one scale per output (the constant half-width, N) and rho_ref 1 per output.
    """
    st = manifest.settings
    nets = [n for n in manifest.networks if n.role == "wrench"]
    if len(nets) != 1:
        raise SequenceBundleError("needs exactly one network with role wrench")
    nm = manifest.normaliser
    if nm is None or nm.kind != "minmax" or manifest.output_scale is None:
        raise SequenceBundleError("needs a minmax normaliser and an output_scale")
    if "window" not in st:
        raise SequenceBundleError("settings.window (samples per window) is missing")
    inputs = [tuple(p) for p in st.get("inputs", [list(p) for p in SEED004_INPUTS])]
    if any(len(p) != 2 for p in inputs):
        raise SequenceBundleError("settings.inputs must be [channel, column] pairs")
    net = nets[0]
    bundle_dir = Path(bundle_dir)
    return SequenceEstimator(
        robot, bundle_dir / net.file, window=int(st["window"]), low=nm.low, high=nm.high,
        out_mean=manifest.output_scale.mean, out_std=manifest.output_scale.std,
        inputs=[(str(c), int(k)) for c, k in inputs], outputs=list(st.get("outputs", ["f_x", "f_y"])),
        range_margin=float(st.get("range_margin", RANGE_MARGIN)), frame=manifest.output_frame, name=manifest.name,
        input_name=net.input_name, output_name=net.output_name,
        intervals=(ConformalIntervals.from_dict(manifest.intervals.model_dump()) if manifest.intervals is not None
                   else None))
