"""Residual estimators: identified baseline, residual sign and motor-current scaling, damped mapping, streaming."""

import numpy as np
import pytest

from service.estimators.base import FLAG_NEAR_SINGULAR, FLAG_WARMING_UP, JointInputs
from service.estimators.identified import IdentifiedModel, causal_acceleration, payload_parameters
from service.estimators.jacobian import observability
from service.estimators.kalman import KalmanParams
from service.estimators.onnx import make_session
from service.estimators.residual import (
    IdentifiedPredictor,
    MinMax,
    NetworkPredictor,
    ResidualEstimator,
    condition_number,
    damped_wrench,
)
from service.physics.core import Physics
from service.robots import get_robot
from service.sim.effects import parse_effects
from service.sim.engine import model_with_payload, simulate
from service.sim.scenarios import get_scenarios, no_progress


@pytest.fixture(scope="module")
def iiwa():
    return get_robot("iiwa7")


@pytest.fixture(scope="module")
def heavy():
    return get_robot("heavy6")


FRICTION = ("coulomb(j1=0.5,j2=0.8,j3=0.3,j4=0.4,j5=0.2,j6=0.1,j7=0.12),"
            "viscous(j1=0.3,j2=0.2,j3=0.25,j4=0.1,j5=0.15,j6=0.05,j7=0.04)")


@pytest.fixture(scope="module")
def friction_recording(iiwa):
    sc = get_scenarios()["excitation"]
    return sc.generate(iiwa, 2, 0, parse_effects(FRICTION, iiwa), no_progress, rate_hz=40.0, contact_fraction=0.0)


@pytest.fixture(scope="module")
def identified(iiwa, friction_recording):
    rec = friction_recording
    return IdentifiedModel.fit(iiwa, rec.q, rec.qd, rec.qdd, rec.tau, rec.gravity)


def test_identified_baseline_recovers_known_friction_on_ideal_data(iiwa, identified):
    model = identified
    np.testing.assert_allclose(model.fc, [0.5, 0.8, 0.3, 0.4, 0.2, 0.1, 0.12], rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(model.fv, [0.3, 0.2, 0.25, 0.1, 0.15, 0.05, 0.04], rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(model.offset, 0.0, atol=1e-8)
    # the identified inertial part predicts the rigid-body torque (base parameters are what is identifiable)
    rng = np.random.default_rng(1)
    q = iiwa.random_configurations(50, rng, 0.1)
    qd, qdd = rng.normal(0, 0.5, q.shape), rng.normal(0, 1.0, q.shape)
    tau_true = Physics(iiwa).rnea(q, qd, qdd)
    Y = Physics(iiwa).regressor(q, qd, qdd)
    np.testing.assert_allclose(np.einsum("nij,j->ni", Y, model.pi), tau_true, atol=1e-6)


def test_identified_fit_fails_without_the_friction_it_cannot_see(iiwa, friction_recording, identified):
    # dropping the Coulomb term the recording carries leaves a residual: the comparison can fail
    rec = friction_recording
    model = identified
    wrong = IdentifiedModel(iiwa, model.pi, model.fc * 0, model.fv, model.offset)
    err = np.abs(wrong.predict(rec.q, rec.qd, rec.qdd, rec.gravity) - rec.tau).max()
    assert err > 0.1


def test_payload_parameters_reproduce_the_payload_dynamics(heavy):
    rng = np.random.default_rng(0)
    q = heavy.random_configurations(20, rng, 0.1)
    qd, qdd = rng.normal(0, 0.1, q.shape), rng.normal(0, 0.2, q.shape)
    mass, com = 300.0, np.array([0.05, -0.02, 0.25])
    loaded = Physics(heavy, model_with_payload(heavy, heavy.model, mass, com)).rnea(q, qd, qdd)
    nominal = IdentifiedModel(heavy, heavy.inertial_parameters(), np.zeros(6), np.zeros(6), np.zeros(6))
    pred = nominal.predict(q, qd, qdd, None, np.full(20, mass), np.tile(com, (20, 1)))
    np.testing.assert_allclose(pred, loaded, rtol=1e-9, atol=1e-6)
    assert payload_parameters(heavy, np.zeros(3), None).sum() == 0.0


def test_causal_acceleration_is_a_backward_difference_restarting_per_episode():
    t = np.arange(6) * 0.5
    qd = np.array([[0.0], [1.0], [3.0], [3.0], [0.0], [1.0]])
    ep = np.array([0, 0, 0, 1, 1, 1])
    np.testing.assert_array_equal(causal_acceleration(qd, t, ep)[:, 0], [0, 2, 4, 0, -6, 2])


def test_residual_recovers_a_static_contact_wrench_on_motor_current_robot(heavy):
    rng = np.random.default_rng(2)
    q = heavy.random_configurations(30, rng, 0.15)
    q[:, 4] = rng.choice([-1.0, 1.0], 30) * rng.uniform(0.6, 1.2, 30)  # away from the wrist singularity (q5 = 0)
    F = rng.uniform(-800, 800, (30, 6))
    rec = simulate(heavy, q, static=True, wrench=F)
    assert rec.cur is not None and rec.tau is None
    nominal = IdentifiedModel(heavy, heavy.inertial_parameters(), np.zeros(6), np.zeros(6), np.zeros(6))
    est = ResidualEstimator(heavy, IdentifiedPredictor(nominal, 0.02), target="tau")
    inputs = JointInputs.build(heavy, rec.q, qd=np.zeros_like(q), cur=rec.cur)
    out = est.estimate(inputs)
    kappa = condition_number(out)
    ok = ~(out.flags & FLAG_NEAR_SINGULAR).astype(bool)
    assert ok.sum() > 20
    np.testing.assert_allclose(out.wrench[ok], F[ok], rtol=1e-6, atol=1e-4)
    # tau_ext = J^T F in this project's sign = K_T·gear·(I_pred - I_meas)
    factor = heavy.sensing.current_to_torque
    I_pred = nominal.predict(q, np.zeros_like(q), np.zeros_like(q)) / factor
    np.testing.assert_allclose(out.tau_ext, factor * (I_pred - rec.cur), rtol=1e-9, atol=1e-6)
    np.testing.assert_allclose(out.tau_ext, Physics(heavy).external_torque(q, F), rtol=1e-6, atol=1e-3)
    assert np.all(np.isfinite(kappa)) and np.all(kappa >= 1.0)


def test_damped_mapping_is_exact_away_from_and_bounded_at_a_singular_pose(iiwa):
    phys = Physics(iiwa)
    q_ok = np.array([[0.3, 0.7, -0.4, -1.4, 0.5, 1.0, 0.2]])
    q_sing = np.array([[0.0, 1e-3, 0.0, 1e-3, 0.0, 1e-3, 0.0]])  # nearly stretched out: the iiwa's singularity
    F = np.array([[10.0, -5.0, 20.0, 1.0, 2.0, -1.0]])
    J = phys.jacobian(q_ok)
    F_hat, s, U, flags = damped_wrench(J, phys.external_torque(q_ok, F))
    np.testing.assert_allclose(F_hat, F, atol=1e-9)
    assert flags[0] == 0
    J = phys.jacobian(q_sing)
    _, s, _ = observability(J)
    assert s[0, -1] / s[0, 0] < 1e-3
    tau = np.array([[0.4, -0.3, 0.2, 0.5, -0.1, 0.3, 0.2]])  # torque noise with a component no wrench explains
    F_hat, s, U, flags = damped_wrench(J, tau)
    pinv = np.linalg.pinv(J[0].T) @ tau[0]
    bound = np.linalg.norm(tau) / (0.05 * s[0, 0])  # every gain <= 1 / eps, eps = 0.05 s_max
    assert np.linalg.norm(F_hat) <= bound * (1 + 1e-9)
    assert np.linalg.norm(pinv) > 100 * np.linalg.norm(F_hat)  # the undamped answer explodes
    assert flags[0] & FLAG_NEAR_SINGULAR


def _tiny_network(kind, n_in, n_out, window, seed=0):
    torch = pytest.importorskip("torch")
    from service.learning.dynamics_nets import DynamicsNetConfig, build_dynamics_net, export_onnx

    torch.manual_seed(seed)
    cfg = DynamicsNetConfig(kind=kind, n_inputs=n_in, n_outputs=n_out, window=window, hidden=8, gru_hidden=8)
    return export_onnx(build_dynamics_net(cfg), cfg)


@pytest.mark.parametrize("kind", ["joint-mlp", "gru", "cnn-gru"])
def test_network_residual_streaming_equals_batch_exactly(heavy, kind):
    window = 8 if kind != "joint-mlp" else 0
    onnx = _tiny_network(kind, 13, 6, max(window, 8))
    rng = np.random.default_rng(0)
    N = 60
    q = heavy.random_configurations(N, rng, 0.1)
    qd = rng.normal(0, 0.05, q.shape)
    cur = rng.normal(0, 2.0, q.shape)
    x_lo = np.concatenate([heavy.lower, -0.2 * np.ones(6), [0.0]])
    x_hi = np.concatenate([heavy.upper, 0.2 * np.ones(6), [500.0]])
    pred = NetworkPredictor(make_session(onnx), ["q", "qd", "load_mass"], MinMax(x_lo, x_hi), np.zeros(6),
                            np.full(6, 3.0), window)
    kal = KalmanParams(np.full(6, 10.0), np.full(6, 100.0), np.full(6, 20.0), np.ones(6), np.full(6, 1e3),
                       np.full(6, 1e3))
    est = ResidualEstimator(heavy, pred, target="cur", kalman=kal)
    inputs = JointInputs.build(heavy, q, qd=qd, cur=cur, load_mass=np.full(N, 300.0))
    batch = est.estimate(inputs)
    s = est.session()
    one = [s.step(inputs.slice(slice(i, i + 1))) for i in range(N)]
    for name in ("wrench", "tau_ext", "flags", "singular_values"):
        assert np.array_equal(np.concatenate([getattr(o, name) for o in one]), getattr(batch, name)), name
    s = est.session()
    cuts = [0, 3, 4, 17, 40, N]
    parts = [s.step(inputs.slice(slice(a, b))) for a, b in zip(cuts[:-1], cuts[1:], strict=True)]
    assert np.array_equal(np.concatenate([p.wrench for p in parts]), batch.wrench)
    warm = (batch.flags & FLAG_WARMING_UP) > 0
    assert warm.sum() == max(0, window - 1) and (window == 0 or warm[: window - 1].all())
    # a reset session starts over
    s.reset()
    again = s.step(inputs)
    assert np.array_equal(again.wrench, batch.wrench)


def test_identified_residual_streaming_equals_batch(heavy):
    rng = np.random.default_rng(4)
    N = 40
    t = np.arange(N) * 0.02
    q = heavy.random_configurations(1, rng, 0.2) + 0.01 * np.sin(t)[:, None]
    qd = 0.01 * np.cos(t)[:, None] * np.ones(6)
    cur = rng.normal(0, 1.0, (N, 6))
    nominal = IdentifiedModel(heavy, heavy.inertial_parameters(), np.full(6, 10.0), np.zeros(6), np.zeros(6))
    est = ResidualEstimator(heavy, IdentifiedPredictor(nominal, 0.02), target="tau",
                            kalman=KalmanParams.constant(6, q=1.0, r=100.0))
    inputs = JointInputs.build(heavy, q, qd=qd, cur=cur, t=t)
    batch = est.estimate(inputs)
    s = est.session()
    one = np.concatenate([s.step(inputs.slice(slice(i, i + 1))).wrench for i in range(N)])
    assert np.array_equal(one, batch.wrench)


def test_residual_bundle_round_trip_gives_the_same_numbers(heavy, tmp_path):
    torch = pytest.importorskip("torch")
    from service.bundles.load import load_bundle
    from service.bundles.write import provenance
    from service.learning.dynamics_nets import DynamicsNetConfig, build_dynamics_net
    from service.learning.train_residual import FreeMotionNet, TrainConfig, write_residual_bundle

    torch.manual_seed(0)
    cfg = DynamicsNetConfig(kind="cnn-gru", n_inputs=13, n_outputs=6, window=8, gru_hidden=8)
    x_norm = MinMax(np.concatenate([heavy.lower, -0.2 * np.ones(6), [0.0]]),
                    np.concatenate([heavy.upper, 0.2 * np.ones(6), [500.0]]))
    net = FreeMotionNet("cnn-gru", cfg, build_dynamics_net(cfg).eval(), x_norm, MinMax(-np.ones(6), np.ones(6)),
                        ["q", "qd", "load_mass"], "cur", TrainConfig())
    kal = KalmanParams.constant(6, q=5.0, r=100.0, p0=100.0)
    prov = provenance("pytest", ["unit test"], 0, created="2025-01-01T00:00:00Z", commit="0" * 40)
    path = write_residual_bundle(tmp_path / "residual-t", heavy, net, version="residual-t", name="test",
                                 provenance=prov, kalman=kal)
    loaded = load_bundle(path)
    assert loaded.manifest.kind == "residual" and loaded.estimator.stateful
    direct = ResidualEstimator(heavy, net.predictor(), target="cur", kalman=kal)
    rng = np.random.default_rng(0)
    q = heavy.random_configurations(20, rng, 0.1)
    inputs = JointInputs.build(heavy, q, qd=rng.normal(0, 0.05, q.shape), cur=rng.normal(0, 1, q.shape),
                               load_mass=np.full(20, 100.0))
    assert np.array_equal(loaded.estimator.estimate(inputs).wrench, direct.estimate(inputs).wrench)
