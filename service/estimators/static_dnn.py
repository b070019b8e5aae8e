"""The learned static estimator of seed 000 (§2.5): eq. 25 features -> ReLU MLP (ONNX) -> flange wrench.

Per call, for each sample: one Pinocchio pass gives the joint frames and the flange Jacobian; the gravity model
(plus the declared payload) gives tau_0, so tau_delta = tau - tau_0 (seed 000 eq. 14); the eq. 25 features are
normalised with the bundle's zero-mean unit-variance normaliser, the network runs in ONNX Runtime (one thread,
session built once), and its output is de-normalised with the bundle's output scale. The SVD of the Jacobian
gives the observability report (singular values of J^T, the wrench directions they belong to, FLAG_NEAR_SINGULAR)
and the local scale of the conformal intervals. The training envelope (the bundle's valid_ranges of q, tau_delta
and fap, strict: no tolerance) is checked per channel (`WrenchEstimate.out_of_range`, channels q_k, tau_delta_k,
fap_x..fap_z); a sample outside raises FLAG_OUT_OF_RANGE and its intervals widen by `envelope.widen_sigma`.

Runtime only: numpy, Pinocchio and onnxruntime, never torch.
"""

from __future__ import annotations

import threading
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort
import pinocchio as pin

from service.errors import WrenchError
from service.estimators import kernels
from service.estimators.base import FLAG_OUT_OF_RANGE, Estimator, JointInputs, WrenchEstimate
from service.estimators.contact import characteristic_length, flange_rank
from service.estimators.envelope import SIGMA_GROWTH, InputEnvelope, joint_channel_names, widen_sigma
from service.estimators.gravity import (
    GravityModel,
    NominalGravity,
    PointMassGravity,
    gravity_model_from_dict,
    payload_wrench,
    point_mass_torque,
)
from service.estimators.jacobian import JacobianSolver, all_finite, single_sample
from service.estimators.onnx import make_session
from service.estimators.uncertainty import ConformalIntervals
from service.physics.core import STANDARD_GRAVITY, Physics, as_joint_batch, as_vector_batch
from service.physics.features import static_feature_spec
from service.robots.robot import Robot

try:  # the gufunc np.linalg.inv runs, without its Python checks (same LAPACK call, same numbers)
    from numpy.linalg import _umath_linalg as _umath_linalg

    _INV: Any = _umath_linalg.inv
except (ImportError, AttributeError):  # pragma: no cover - another numpy layout: the public function
    _INV = None

__all__ = ["BundleMismatch", "StaticDNNEstimator", "from_manifest", "make_session", "point_mass_torque"]

#: Input channels whose training range a bundle may record (valid_ranges keys), in the order they are checked.
RANGE_CHANNELS = ("q", "tau_delta", "fap")
#: Tolerance of the envelope check, as a fraction of each channel's training span: strict (the network saw nothing
#: beyond the recorded min/max).
RANGE_TOLERANCE = 0.0


class BundleMismatch(WrenchError):
    """A static-dnn bundle that does not fit the robot or is internally inconsistent."""

    def __init__(self, problem: str):
        super().__init__(f"static-dnn bundle: {problem}")


def _singular(err: Any, flag: Any) -> None:
    raise np.linalg.LinAlgError("Singular matrix")


def _inv(a: np.ndarray) -> np.ndarray:
    """np.linalg.inv of a float64 stack [N, m, m] (the same gufunc; LinAlgError on a singular matrix)."""
    if _INV is None:  # pragma: no cover
        return np.linalg.inv(a)
    with np.errstate(call=_singular, invalid="call", over="ignore", divide="ignore", under="ignore"):
        return _INV(a, signature="d->d")


def eq25_features(q: np.ndarray, tau_delta: np.ndarray, r_com: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """`service.physics.features.static_features` on validated arrays, without re-validating them.

    The same operations, so the same numbers: training and serving features agree bit for bit.

    q, tau_delta [N, n], r_com [N, 3] (m, flange frame), frames [N, n+1, 4, 4] (`Physics.joint_frames`).
    """
    N, n = q.shape
    T_flange_inv = _inv(frames[:, n])  # ^E T_0
    T_in_flange = np.einsum("nij,nkjl->nkil", T_flange_inv, frames[:, :n])  # ^E T_i, [N, n, 4, 4]
    rot = T_in_flange[:, :, :3, :3].reshape(N, n, 9)
    trans = T_in_flange[:, :, :3, 3]
    poses = np.concatenate([rot, trans], axis=2).reshape(N, 12 * n)
    return np.concatenate([q, tau_delta, poses, r_com], axis=1)


class StaticDNNEstimator(Estimator):
    """NN_sim / NN_retrain at run time (seed 000 §2.5, eq. 25) with intervals and the observability report."""

    kind = "static-dnn"

    def __init__(self, robot: Robot, session: ort.InferenceSession | str | Path | bytes,
                 normaliser: tuple[Sequence[float], Sequence[float]] | Any,
                 output_scale: tuple[Sequence[float], Sequence[float]] | Any,
                 gravity: GravityModel | None = None, intervals: ConformalIntervals | None = None,
                 valid_ranges: Mapping[str, Sequence[float]] | None = None, *, name: str = "nn",
                 input_name: str | None = None, output_name: str | None = None):
        """`normaliser` and `output_scale`: (mean, std) pairs or the manifest's Normaliser / OutputScale."""
        super().__init__(robot)
        self.name = name
        self.physics = Physics(robot)
        self.gravity = gravity or NominalGravity(robot)
        self.intervals = intervals
        #: The ONNX file when built from one (benchmarks time the bare network from it).
        self.onnx_path = Path(session) if isinstance(session, str | Path) else None
        self.ort = session if isinstance(session, ort.InferenceSession) else make_session(session)
        self.input_name = input_name or self.ort.get_inputs()[0].name
        self.output_name = output_name or self.ort.get_outputs()[0].name
        self.spec = static_feature_spec(self.physics)
        self.x_mean, self.x_std = _pair(normaliser, "normaliser")
        self.y_mean, self.y_std = _pair(output_scale, "output_scale")
        d = self.spec.size
        if self.x_mean.shape != (d,) or self.x_std.shape != (d,):
            raise BundleMismatch(f"normaliser has {self.x_mean.size} features, {robot.id} needs {d} (14 n + 3)")
        if np.any(self.x_std <= 0) or np.any(self.y_std <= 0):
            raise BundleMismatch("normaliser and output scale need std > 0")
        if self.y_mean.shape != (6,) or self.y_std.shape != (6,):
            raise BundleMismatch("output scale needs 6 values (f_x..m_z)")
        shape = self.ort.get_inputs()[0].shape
        if len(shape) != 2 or (isinstance(shape[1], int) and shape[1] != d):
            raise BundleMismatch(f"network input shape {shape} does not take {d} features")
        self.x_inv_std = 1.0 / self.x_std
        self.valid_ranges = self._ranges(valid_ranges or {})
        self._prismatic = robot.is_prismatic
        self._fid = self.physics.flange_id
        self._ref = pin.ReferenceFrame.LOCAL
        self.solver = JacobianSolver(robot.dof, 0.0, intervals, length_m=characteristic_length(robot),
                                     full_rank=flange_rank(robot))
        # The range-checked channels are columns of the feature row (q, tau_delta, then r_com = fap or 0 last).
        n, cols, lo, hi, names = robot.dof, [], [], [], []
        offsets = {"q": 0, "tau_delta": n, "fap": self.spec.size - 3}
        for key in RANGE_CHANNELS:
            if key in self.valid_ranges:
                width = 3 if key == "fap" else n
                cols += list(range(offsets[key], offsets[key] + width))
                lo.append(self.valid_ranges[key][0])
                hi.append(self.valid_ranges[key][1])
                names += ["fap_x", "fap_y", "fap_z"] if key == "fap" else list(joint_channel_names(key, n))
        self._range_cols = np.array(cols, dtype=np.intp)
        self._range_lo = np.concatenate(lo) if lo else np.zeros(0)
        self._range_hi = np.concatenate(hi) if hi else np.zeros(0)
        #: The training envelope of the range-checked feature columns (None: the bundle records no ranges).
        self.envelope = (InputEnvelope(tuple(names), self._range_lo, self._range_hi, RANGE_TOLERANCE) if cols
                         else None)
        self._kernels = kernels.get()
        # Input buffers for small batches (the streaming case): no allocation per call for the float32 copy;
        # one set per thread (Physics is per thread too), so concurrent requests never share a buffer.
        self._local = threading.local()

    # --- construction helpers -------------------------------------------------------------------------------------
    def _ranges(self, ranges: Mapping[str, Sequence[float]]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        width = {"q": self.robot.dof, "tau_delta": self.robot.dof, "fap": 3}
        out = {}
        for key, values in ranges.items():
            if key not in width:
                continue  # other channels are informative only
            arr = np.asarray(values, dtype=float)
            if arr.shape != (2 * width[key],):
                raise BundleMismatch(f"valid_ranges[{key!r}] needs {2 * width[key]} values (min..., max...)")
            out[key] = (arr[: width[key]], arr[width[key]:])
        return out

    def for_robot(self, robot: Robot, gravity: GravityModel | None = None) -> StaticDNNEstimator:
        """The same network (session shared) on another robot with the same DoF.

        Seed 000 §3.4's transfer: the gravity refitted on the target, the network not retrained; default gravity:
        the target's nominal.
        """
        if robot.dof != self.robot.dof:
            raise BundleMismatch(f"a network for {self.robot.dof} joints cannot run {robot.id} ({robot.dof} joints)")
        ranges = {k: np.concatenate([lo, hi]).tolist() for k, (lo, hi) in self.valid_ranges.items()}
        twin = StaticDNNEstimator(robot, self.ort, (self.x_mean, self.x_std), (self.y_mean, self.y_std),
                                  gravity or NominalGravity(robot), self.intervals, ranges, name=self.name,
                                  input_name=self.input_name, output_name=self.output_name)
        twin.onnx_path = self.onnx_path
        return twin

    def with_gravity(self, gravity: GravityModel) -> StaticDNNEstimator:
        """The same network and robot with another gravity model."""
        return self.for_robot(self.robot, gravity)

    # --- the pipeline -----------------------------------------------------------------------------------------------
    def kinematics(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Joint frames [N, n+1, 4, 4] and the flange Jacobian [N, 6, n] from one Pinocchio pass per sample.

        Frames: joints 1..n then the flange, in the base frame (`Physics.joint_frames`); J in flange axes
        (`Physics.jacobian(q, "flange", "local")`). q: [N, n] float64 (validated by the caller).
        """
        model, data, fid, ref = self.physics.model, self.physics.data, self._fid, self._ref
        N, n = q.shape
        frames = np.empty((N, n + 1, 4, 4))
        J = np.empty((N, 6, n))
        oMi = data.oMi
        for i in range(N):
            pin.computeJointJacobians(model, data, q[i])  # forward kinematics included
            fr = frames[i]
            for j in range(1, n + 1):
                fr[j - 1] = oMi[j].homogeneous
            fr[n] = pin.updateFramePlacement(model, data, fid).homogeneous
            J[i] = pin.getFrameJacobian(model, data, fid, ref)
        return frames, J

    def _tau0(self, q: np.ndarray, g: np.ndarray, load_mass: np.ndarray | None, load_com: np.ndarray | None,
              frames: np.ndarray, J: np.ndarray) -> np.ndarray:
        """tau_0 = gravity model + declared payload (N·m) for validated q [N, n], g [N, 3], reusing frames and J."""
        if isinstance(self.gravity, PointMassGravity):
            tau0 = self.gravity.from_frames(frames, g)
        else:
            tau0 = self.gravity.predict_unchecked(q, g)
        if load_mass is not None and load_mass.any():
            # payload_torque with this call's R and J: F = (m R^T g, c × m R^T g), tau = -J^T F.
            F = payload_wrench(frames[:, -1, :3, :3], g, load_mass, load_com)
            tau0 = tau0 - np.einsum("nij,ni->nj", J, F)
        return tau0

    def tau0(self, inputs: JointInputs, frames: np.ndarray, J: np.ndarray) -> np.ndarray:
        """tau_0 = gravity model + declared payload (N·m), reusing the frames and Jacobian of this call."""
        q, g, _ = self._validated(inputs)
        return self._tau0(q, g, inputs.load_mass, inputs.load_com, frames, J)

    def _validated(self, inputs: JointInputs) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q [N, n], gravity [N, 3] and r_com [N, 3] (fap, zero when absent), checked once for the batch."""
        q = as_joint_batch(inputs.q, self.robot.dof, "q")
        N = q.shape[0]
        g = np.asarray(as_vector_batch(inputs.gravity, N, 3, "gravity", STANDARD_GRAVITY))
        r_com = np.zeros((N, 3)) if inputs.fap is None else np.asarray(as_vector_batch(inputs.fap, N, 3, "fap"))
        return q, g, r_com

    def features(self, inputs: JointInputs) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(eq. 25 features [N, 14 n + 3], tau_delta [N, n], frames, J) of a batch."""
        tau = inputs.joint_torque(self.robot, self.kind)  # tau, or K_T·gear·cur on a motor-current robot
        q, g, r_com = self._validated(inputs)
        tau_delta = as_joint_batch(tau, self.robot.dof, "tau")  # as static_features checks it
        frames, J = self.kinematics(q)
        tau_delta = tau_delta - self._tau0(q, g, inputs.load_mass, inputs.load_com, frames, J)
        return eq25_features(q, tau_delta, r_com, frames), tau_delta, frames, J

    def network(self, X: np.ndarray) -> np.ndarray:
        """De-normalised network output [N, 6] for raw eq. 25 feature rows X [N, 14 n + 3] (float64).

        Small batches (the streaming case) reuse per-thread float32 input/output buffers bound to the session once
        (ONNX Runtime I/O binding: no input/output conversion per call; the same kernels, so the same numbers).
        """
        N = X.shape[0]
        if N > 8:
            buf = np.empty((N, self.spec.size), dtype=np.float32)
            np.multiply(X - self.x_mean, self.x_inv_std, out=buf, casting="same_kind")
            y = self.ort.run([self.output_name], {self.input_name: buf})[0]
            return y.astype(np.float64) * self.y_std + self.y_mean
        bound = getattr(self._local, "bound", None)
        if bound is None:
            bound = self._local.bound = {}
        entry = bound.get(N)
        if entry is None:
            entry = bound[N] = self._bind(N)
        buf, out, binding = entry
        np.multiply(X - self.x_mean, self.x_inv_std, out=buf, casting="same_kind")
        if binding is None:
            y = self.ort.run([self.output_name], {self.input_name: buf})[0]
        else:
            self.ort.run_with_iobinding(binding)
            y = out
        return y.astype(np.float64) * self.y_std + self.y_mean

    def _bind(self, N: int) -> tuple[np.ndarray, np.ndarray, Any]:
        """(input buffer [N, d] float32, output buffer [N, 6] float32, an I/O binding of both or None)."""
        buf = np.zeros((N, self.spec.size), dtype=np.float32)
        out = np.zeros((N, 6), dtype=np.float32)
        try:
            binding = self.ort.io_binding()
            binding.bind_cpu_input(self.input_name, buf)
            binding.bind_output(self.output_name, "cpu", 0, np.float32, [N, 6], out.ctypes.data)
            self.ort.run_with_iobinding(binding)
        except Exception:  # a network whose output is not [N, 6] float32: plain runs
            binding = None
        return buf, out, binding

    def _out_of_range(self, X: np.ndarray) -> np.ndarray:
        """[N] bool: a range-checked channel (q, tau_delta, fap: columns of X) outside the training range."""
        if self.envelope is None:
            return np.zeros(X.shape[0], dtype=bool)
        return np.asarray(self.envelope.mask(X[:, self._range_cols]).any(axis=1))

    def out_of_range(self, inputs: JointInputs, tau_delta: np.ndarray) -> np.ndarray:
        """[N] bool from the raw inputs (the same test as `_out_of_range` on the feature rows)."""
        if self.envelope is None:
            return np.zeros(inputs.n_samples, dtype=bool)
        values = {"q": inputs.q, "tau_delta": tau_delta,
                  "fap": np.zeros((inputs.n_samples, 3)) if inputs.fap is None else inputs.fap}
        v = np.concatenate([values[key] for key in RANGE_CHANNELS if key in self.valid_ranges], axis=1)
        return np.asarray(self.envelope.mask(v).any(axis=1))

    def _answer(self, X: np.ndarray, tau_delta: np.ndarray, J: np.ndarray) -> WrenchEstimate:
        wrench = self.network(X)
        if J.shape[0] == 1:
            s, U, flags, sigma, fsvd = self.solver.observe_one(J)
        else:
            (s, U, flags, sigma), fsvd = self.solver.observe(J), None
        env = self.envelope
        if env is None:
            return WrenchEstimate.unchecked(wrench, "flange", sigma, flags, s, U, -tau_delta, flange_svd=fsvd)
        if fsvd is not None and self._kernels is not None:  # one sample: the same test in one compiled loop
            mask = np.empty((1, env.size), dtype=bool)
            d = self._kernels.envelope_row(kernels.writable(X[0]), self._range_cols, env.lower_bound,
                                           env.upper_bound, env.inv_span, mask[0])
            if d >= 0.0:
                flags |= FLAG_OUT_OF_RANGE
                sigma = None if sigma is None else sigma * (1.0 + SIGMA_GROWTH * d)
            return WrenchEstimate.unchecked(wrench, "flange", sigma, flags, s, U, -tau_delta, mask, env.channels,
                                            flange_svd=fsvd)
        mask, distance = env.check(X[:, self._range_cols])
        if distance is not None:  # some sample left the envelope: flag it, widen its intervals
            flags |= mask.any(axis=1).astype(np.int64) * FLAG_OUT_OF_RANGE
            sigma = widen_sigma(sigma, distance)
        return WrenchEstimate.unchecked(wrench, "flange", sigma, flags, s, U, -tau_delta, mask, env.channels,
                                        flange_svd=fsvd)

    def _estimate(self, inputs: JointInputs) -> WrenchEstimate:
        """One sample: the fast path (validated arrays taken as they are, see `jacobian.single_sample`).

        A batch, or a sample with a non-finite feature: `estimate_general`. Both run the same per-row operations.
        """
        fap = inputs.fap
        one_fap = fap is None or (type(fap) is np.ndarray and fap.shape == (1, 3))
        if one_fap and single_sample(inputs, self.robot.dof):
            q, g = inputs.q, inputs.gravity
            assert g is not None
            tau = inputs.joint_torque(self.robot, self.kind)
            frames, J = self.kinematics(q)
            tau_delta = tau - self._tau0(q, g, inputs.load_mass, inputs.load_com, frames, J)
            X = eq25_features(q, tau_delta, self._zero_fap if fap is None else fap, frames)
            if all_finite(X):  # else: a non-finite input, for the general path to name
                return self._answer(X, tau_delta, J)
        return self.estimate_general(inputs)

    def estimate_general(self, inputs: JointInputs) -> WrenchEstimate:
        """The batch path (any N): inputs validated once, then the per-row operations of the fast path."""
        X, tau_delta, _frames, J = self.features(inputs)
        return self._answer(X, tau_delta, J)

    @property
    def _zero_fap(self) -> np.ndarray:
        return _ZERO_FAP

    def describe(self) -> dict[str, Any]:
        return super().describe() | {
            "name": self.name, "gravity": self.gravity.kind, "features": self.spec.name,
            "n_features": self.spec.size, "intervals": self.intervals is not None,
            "valid_ranges": sorted(self.valid_ranges),
        }


_ZERO_FAP = np.zeros((1, 3))
_ZERO_FAP.flags.writeable = False


def _pair(spec: Any, what: str) -> tuple[np.ndarray, np.ndarray]:
    if hasattr(spec, "mean") and hasattr(spec, "std"):
        if getattr(spec, "kind", "standard") != "standard":
            raise BundleMismatch(f"{what}: only the zero-mean unit-variance ('standard') normaliser is supported")
        mean, std = spec.mean, spec.std
    else:
        mean, std = spec
    return np.asarray(mean, dtype=float).copy(), np.asarray(std, dtype=float).copy()


def from_manifest(robot: Robot, manifest: Any, bundle_dir: Any, role: str = "wrench") -> StaticDNNEstimator:
    """A StaticDNNEstimator from a verified `static-dnn` bundle (`role` picks the network, e.g. wrench_sim).

    Checks what the loader cannot: the feature spec is seed 000 eq. 25 for this robot's DoF and the network file
    matches its recorded sha256.
    """
    from service.bundles.manifest import sha256_file

    bundle_dir = Path(bundle_dir)
    spec = static_feature_spec(Physics(robot))
    feats = manifest.features
    if feats is None or feats.name != spec.name or feats.version != spec.version or list(feats.names) != list(
            spec.names):
        raise BundleMismatch(f"feature spec {getattr(feats, 'name', None)!r} is not {spec.name} v{spec.version} "
                             f"for {robot.dof} joints")
    if manifest.normaliser is None or manifest.output_scale is None:
        raise BundleMismatch("manifest needs a normaliser and an output_scale")
    nets = {n.role: n for n in manifest.networks}
    if role not in nets:
        raise BundleMismatch(f"no network with role {role!r}; roles: {', '.join(sorted(nets)) or 'none'}")
    net = nets[role]
    path = bundle_dir / net.file
    if not path.is_file():
        raise BundleMismatch(f"network file {net.file} missing in {bundle_dir}")
    if sha256_file(path) != net.sha256:
        raise BundleMismatch(f"network file {net.file} does not match its sha256")
    gravity = (gravity_model_from_dict(robot, manifest.gravity.model_dump(exclude_none=True))
               if manifest.gravity is not None else NominalGravity(robot))
    intervals = (ConformalIntervals.from_dict(manifest.intervals.model_dump()) if manifest.intervals is not None
                 else None)
    return StaticDNNEstimator(robot, path, manifest.normaliser, manifest.output_scale, gravity, intervals,
                              manifest.valid_ranges, name=f"{manifest.name}:{role}", input_name=net.input_name,
                              output_name=net.output_name)
