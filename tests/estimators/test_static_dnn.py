"""The runtime static-dnn estimator (numpy + onnxruntime): numbers, flags, bundle round trip, no torch."""

import subprocess
import sys

import numpy as np
import pytest
from onnx import TensorProto, helper, numpy_helper

from service.estimators.base import FLAG_NEAR_SINGULAR, FLAG_OUT_OF_RANGE, JointInputs
from service.estimators.contact import DEFAULT_MAX_NOISE_GAIN, characteristic_length
from service.estimators.gravity import NominalGravity, PointMassGravity, payload_torque
from service.estimators.jacobian import observability
from service.estimators.static_dnn import BundleMismatch, StaticDNNEstimator, from_manifest, point_mass_torque
from service.estimators.uncertainty import ConformalIntervals, pinv_row_norms
from service.physics.core import Physics
from service.physics.features import static_feature_spec, static_features
from service.robots import get_robot

HIDDEN = (32, 16)


def mlp_onnx(n_in: int, seed: int = 0) -> tuple[bytes, list[tuple[np.ndarray, np.ndarray]]]:
    """A random ReLU MLP as ONNX (Gemm + Relu, dynamic batch) and its float32 weights for a numpy reference."""
    rng = np.random.default_rng(seed)
    nodes, inits, layers = [], [], []
    prev, width = "features", n_in
    sizes = [*HIDDEN, 6]
    for k, h in enumerate(sizes):
        w = (rng.normal(size=(width, h)) / np.sqrt(width)).astype(np.float32)
        b = rng.normal(scale=0.1, size=h).astype(np.float32)
        layers.append((w, b))
        inits += [numpy_helper.from_array(w, f"W{k}"), numpy_helper.from_array(b, f"b{k}")]
        out = "wrench" if k == len(sizes) - 1 else f"h{k}"
        nodes.append(helper.make_node("Gemm", [prev, f"W{k}", f"b{k}"], [out]))
        prev = out
        if k < len(sizes) - 1:
            nodes.append(helper.make_node("Relu", [prev], [f"r{k}"]))
            prev = f"r{k}"
        width = h
    graph = helper.make_graph(nodes, "mlp", [helper.make_tensor_value_info("features", TensorProto.FLOAT,
                                                                           ["batch", n_in])],
                              [helper.make_tensor_value_info("wrench", TensorProto.FLOAT, ["batch", 6])], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    return model.SerializeToString(), layers


def numpy_mlp(layers, x):
    h = x.astype(np.float32)
    for k, (w, b) in enumerate(layers):
        h = h @ w + b
        if k < len(layers) - 1:
            h = np.maximum(h, 0)
    return h.astype(np.float64)


@pytest.fixture(scope="module")
def iiwa():
    return get_robot("iiwa7")


@pytest.fixture(scope="module")
def parts(iiwa):
    d = 14 * iiwa.dof + 3
    rng = np.random.default_rng(5)
    onnx_bytes, layers = mlp_onnx(d)
    x_mean, x_std = rng.normal(size=d), rng.uniform(0.5, 2.0, size=d)
    y_mean, y_std = rng.normal(size=6), rng.uniform(1.0, 10.0, size=6)
    gravity = PointMassGravity(iiwa, np.array([0.0, 0.0, 7.6, 0.0, 4.8, 0.0, 0.8]))
    intervals = ConformalIntervals(0.9, (1.0, 1.1, 1.2, 0.1, 0.11, 0.12), (3.0, 3.0, 3.0, 1.0, 1.0, 1.0))
    q_lo, q_hi = iiwa.lower * 0.9, iiwa.upper * 0.9
    ranges = {"q": [*q_lo, *q_hi], "tau_delta": [-200.0] * 7 + [200.0] * 7}
    return dict(onnx=onnx_bytes, layers=layers, x=(x_mean, x_std), y=(y_mean, y_std), gravity=gravity,
                intervals=intervals, ranges=ranges)


@pytest.fixture(scope="module")
def estimator(iiwa, parts):
    return StaticDNNEstimator(iiwa, parts["onnx"], parts["x"], parts["y"], parts["gravity"], parts["intervals"],
                              parts["ranges"])


def sample_inputs(robot, n, seed, load=False):
    rng = np.random.default_rng(seed)
    q = robot.random_configurations(n, rng, margin=0.15)
    g = rng.normal(size=(n, 3))
    g = 9.81 * g / np.linalg.norm(g, axis=1, keepdims=True)
    tau = rng.normal(scale=5.0, size=(n, robot.dof))
    fap = np.column_stack([np.zeros(n), np.zeros(n), rng.uniform(0, 0.15, n)])
    kw = dict(load_mass=rng.uniform(0, 2, n), load_com=rng.normal(scale=0.05, size=(n, 3))) if load else {}
    return JointInputs.build(robot, q, tau=tau, gravity=g, fap=fap, **kw)


@pytest.mark.parametrize("load", [False, True])
def test_estimate_equals_the_manual_numpy_pipeline(iiwa, parts, estimator, load):
    inp = sample_inputs(iiwa, 9, 1, load)
    phys = Physics(iiwa)
    tau0 = parts["gravity"].predict(inp.q, inp.gravity) + payload_torque(phys, inp.q, inp.gravity, inp.load_mass,
                                                                         inp.load_com)
    tau_delta = inp.tau - tau0
    X = static_features(phys, inp.q, tau_delta, inp.fap)
    x_mean, x_std = parts["x"]
    y_mean, y_std = parts["y"]
    wrench = numpy_mlp(parts["layers"], (X - x_mean) / x_std) * y_std + y_mean
    est = estimator.estimate(inp)
    np.testing.assert_allclose(est.wrench, wrench, rtol=1e-4, atol=1e-4 * np.max(y_std))
    np.testing.assert_allclose(est.tau_ext, -tau_delta, atol=1e-9)
    U, s, _ = observability(phys.jacobian(inp.q))
    np.testing.assert_allclose(est.singular_values, s, atol=1e-9)
    np.testing.assert_allclose(np.abs(est.weak_directions), np.abs(U), atol=1e-9)
    np.testing.assert_allclose(est.sigma, parts["intervals"].half_width(pinv_row_norms(U, s)), rtol=1e-9)
    # near-singular by the noise gain in N per N·m (moments scaled by the robot's length), not by s_min / s_max
    Js = phys.jacobian(inp.q)
    Js[:, 3:] *= characteristic_length(iiwa)
    lever_m = np.linalg.svd(Js, compute_uv=False)
    weak = (lever_m < 1.0 / DEFAULT_MAX_NOISE_GAIN).any(axis=1)
    np.testing.assert_array_equal((est.flags & FLAG_NEAR_SINGULAR) > 0, weak)
    # A batch and its rows one at a time agree (buffers reused across calls do not leak between them).
    for i in range(3):
        one = estimator.estimate(inp.slice(slice(i, i + 1)))
        np.testing.assert_allclose(one.wrench[0], est.wrench[i], rtol=1e-5, atol=1e-5)


def test_point_mass_torque_and_kinematics_match_the_library(iiwa, estimator):
    rng = np.random.default_rng(2)
    q = iiwa.random_configurations(6, rng)
    g = rng.normal(size=(6, 3))
    w = rng.uniform(0, 5, size=7)
    phys = Physics(iiwa)
    frames, J = estimator.kinematics(q)
    np.testing.assert_allclose(frames, phys.joint_frames(q), atol=1e-12)
    np.testing.assert_allclose(J, phys.jacobian(q, "flange", "local"), atol=1e-12)
    # Against the regressor of seed 000 eq. 21 (PointMassGravity.predict evaluates point_mass_torque itself).
    model = PointMassGravity(iiwa, w)
    np.testing.assert_allclose(point_mass_torque(frames, g, w, iiwa.is_prismatic), model.regressor(q, g) @ w,
                               atol=1e-10)
    np.testing.assert_allclose(model.predict(q, g), model.regressor(q, g) @ w, atol=1e-10)


def test_point_mass_torque_with_a_prismatic_joint(test_arm_path):
    robot = get_robot(test_arm_path)
    assert robot.is_prismatic.any()
    rng = np.random.default_rng(3)
    q = robot.random_configurations(5, rng)
    g = rng.normal(size=(5, 3))
    w = rng.uniform(0, 3, size=robot.dof)
    np.testing.assert_allclose(point_mass_torque(Physics(robot).joint_frames(q), g, w, robot.is_prismatic),
                               PointMassGravity(robot, w).regressor(q, g) @ w, atol=1e-10)


def test_out_of_range_flag(iiwa, estimator):
    inp = sample_inputs(iiwa, 4, 4)
    assert not np.any(estimator.estimate(inp).flags & FLAG_OUT_OF_RANGE)
    q = inp.q.copy()
    q[1, 3] = iiwa.upper[3] * 0.95  # beyond the 0.9 x limit range "seen in training"
    tau = inp.tau.copy()
    tau[2, 0] += 1000.0  # tau_delta far outside +-200
    out = estimator.estimate(JointInputs.build(iiwa, q, tau=tau, gravity=inp.gravity, fap=inp.fap))
    assert [bool(f & FLAG_OUT_OF_RANGE) for f in out.flags] == [False, True, True, False]
    assert "out_of_range" in out.flag_names(1)


def test_for_robot_shares_the_network(iiwa, estimator):
    iiwa14 = get_robot("iiwa14")
    other = estimator.for_robot(iiwa14, NominalGravity(iiwa14))
    assert other.ort is estimator.ort and other.robot is iiwa14
    inp = sample_inputs(iiwa14, 3, 6)
    assert other.estimate(inp).wrench.shape == (3, 6)
    with pytest.raises(BundleMismatch):
        estimator.for_robot(get_robot("ur5"))


def test_from_manifest_round_trip(tmp_path, iiwa, parts, estimator):
    from service.bundles.load import load_bundle
    from service.bundles.write import NetworkSource, provenance, write_bundle

    spec = static_feature_spec(Physics(iiwa))
    path = write_bundle(
        tmp_path / "static-dnn-t", name="t", version="static-dnn-t", robot=iiwa, kind="static-dnn",
        provenance=provenance("pytest", ["synthetic"], 0),
        features={"name": spec.name, "version": spec.version, "size": spec.size, "names": list(spec.names),
                  "units": list(spec.units)},
        normaliser={"kind": "standard", "mean": parts["x"][0].tolist(), "std": parts["x"][1].tolist()},
        output_scale={"mean": parts["y"][0].tolist(), "std": parts["y"][1].tolist()},
        gravity=parts["gravity"], intervals=parts["intervals"], valid_ranges=parts["ranges"],
        networks=[NetworkSource("wrench", parts["onnx"])],
    )
    loaded = load_bundle(path).estimator
    assert isinstance(loaded, StaticDNNEstimator) and loaded.onnx_path == path / "wrench.onnx"
    inp = sample_inputs(iiwa, 5, 7, load=True)
    a, b = loaded.estimate(inp), estimator.estimate(inp)
    np.testing.assert_array_equal(a.wrench, b.wrench)
    np.testing.assert_array_equal(a.sigma, b.sigma)
    np.testing.assert_array_equal(a.flags, b.flags)
    # A tampered network file is refused.
    from service.bundles.load import read_manifest

    manifest, _ = read_manifest(path)
    (path / "wrench.onnx").write_bytes(mlp_onnx(spec.size, seed=1)[0])
    with pytest.raises(BundleMismatch, match="sha256"):
        from_manifest(iiwa, manifest, path)
    with pytest.raises(BundleMismatch, match="feature spec"):
        from_manifest(get_robot("ur5"), manifest, path)


def test_wrong_normaliser_size_is_refused(iiwa, parts):
    with pytest.raises(BundleMismatch):
        StaticDNNEstimator(iiwa, parts["onnx"], (np.zeros(5), np.ones(5)), parts["y"])


def test_runtime_module_does_not_import_torch():
    code = ("import sys, numpy as np\n"
            "import service.estimators.static_dnn as m\n"
            "from service.estimators.factory import estimator_from_manifest\n"
            "assert 'torch' not in sys.modules, sorted(k for k in sys.modules if k.startswith('torch'))\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr


def test_threads_get_the_same_numbers(iiwa, estimator):
    from concurrent.futures import ThreadPoolExecutor

    batches = [sample_inputs(iiwa, 1, 100 + k) for k in range(16)]
    sequential = [estimator.estimate(b).wrench for b in batches]
    with ThreadPoolExecutor(4) as pool:
        parallel = list(pool.map(lambda b: estimator.estimate(b).wrench, batches))
    for a, b in zip(sequential, parallel, strict=True):
        np.testing.assert_array_equal(a, b)


def _fields(est):
    return {name: getattr(est, name) for name in ("wrench", "sigma", "flags", "singular_values", "weak_directions",
                                                  "tau_ext")}


@pytest.mark.parametrize("load", [False, True])
@pytest.mark.parametrize("gravity", ["point_masses", "nominal"])
def test_single_sample_fast_path_equals_the_general_path_bit_for_bit(iiwa, parts, estimator, load, gravity,
                                                                     monkeypatch):
    est = estimator if gravity == "point_masses" else estimator.with_gravity(NominalGravity(iiwa))
    inp = sample_inputs(iiwa, 40, 21, load)
    general = [est.estimate_general(inp.slice(slice(i, i + 1))) for i in range(inp.n_samples)]
    # The fast path must answer every one of these samples itself (the general path is not reached).
    with monkeypatch.context() as m:
        m.setattr(type(est), "estimate_general", lambda self, inputs: pytest.fail("fell back to the general path"))
        fast = [est.estimate(inp.slice(slice(i, i + 1))) for i in range(inp.n_samples)]
    for a, b in zip(fast, general, strict=True):
        for name, value in _fields(a).items():
            assert np.array_equal(value, getattr(b, name)), name
    # Everything before the network is per row, so a batch gives the same physics, features and flags bit for bit;
    # the network itself may round differently by batch size (onnxruntime's float32 GEMM kernels).
    batch = est.estimate(inp)
    for name in ("sigma", "flags", "singular_values", "weak_directions", "tau_ext"):
        assert np.array_equal(np.concatenate([getattr(a, name) for a in fast]), getattr(batch, name)), name
    np.testing.assert_allclose(np.concatenate([a.wrench for a in fast]), batch.wrench, rtol=1e-5, atol=1e-4)
    X_fast = np.concatenate([est.features(inp.slice(slice(i, i + 1)))[0] for i in range(5)])
    assert np.array_equal(X_fast, est.features(inp)[0][:5])


def test_fast_path_features_are_the_training_features(iiwa, estimator):
    inp = sample_inputs(iiwa, 12, 22, load=True)
    X, tau_delta, frames, _J = estimator.features(inp)
    assert np.array_equal(X, static_features(Physics(iiwa), inp.q, tau_delta, inp.fap))
    assert np.array_equal(frames, Physics(iiwa).joint_frames(inp.q))
    ranged = estimator.out_of_range(inp, tau_delta)
    assert np.array_equal(ranged, estimator._out_of_range(X))


def test_non_finite_single_sample_gets_a_clear_error(iiwa, estimator):
    from service.errors import NonFiniteInput

    inp = sample_inputs(iiwa, 1, 23)
    bad_q = JointInputs(q=np.full((1, 7), np.nan), tau=inp.tau, gravity=inp.gravity)
    with pytest.raises(NonFiniteInput, match="q"):
        estimator.estimate(bad_q)
    bad_fap = JointInputs(q=inp.q, tau=inp.tau, gravity=inp.gravity, fap=np.array([[0.0, np.inf, 0.0]]))
    with pytest.raises(NonFiniteInput, match="fap"):
        estimator.estimate(bad_fap)


def test_bound_network_buffers_give_the_plain_run_numbers(iiwa, estimator):
    """Small batches run through per-thread buffers bound to the session; larger ones through a plain run."""
    X = estimator.features(sample_inputs(iiwa, 12, 24))[0]
    for rows in (slice(0, 1), slice(1, 2), slice(0, 3), slice(0, 12)):
        x32 = ((X[rows] - estimator.x_mean) * estimator.x_inv_std).astype(np.float32)
        plain = estimator.ort.run([estimator.output_name], {estimator.input_name: x32})[0]
        expect = plain.astype(np.float64) * estimator.y_std + estimator.y_mean
        assert np.array_equal(estimator.network(X[rows]), expect)
        assert np.array_equal(estimator.network(X[rows]), expect)  # the reused buffers do not carry state
