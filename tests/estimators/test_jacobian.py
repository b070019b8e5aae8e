"""PFEM / DLS baselines: exact on ideal data away from singularities; DLS bounded near them."""

import numpy as np
import pytest

from service.errors import JointCountMismatch
from service.estimators.base import FLAG_NEAR_SINGULAR, JointInputs, MissingInput
from service.estimators.jacobian import JacobianEstimator, observability
from service.estimators.uncertainty import ConformalIntervals, pinv_row_norms
from service.physics.core import Physics
from service.robots import get_robot


@pytest.fixture(scope="module")
def iiwa():
    return get_robot("iiwa7")


def _ideal(robot, n, seed, tilt=None):
    rng = np.random.default_rng(seed)
    phys = Physics(robot)
    q = robot.random_configurations(n, rng, margin=0.05)
    F = rng.uniform(-20, 20, size=(n, 6))
    g = np.array([0.0, 0.0, -9.81]) if tilt is None else tilt
    tau = phys.gravity_torque(q, g) - phys.external_torque(q, F)
    return q, F, tau, g


def test_pfem_is_exact_on_ideal_data_at_non_singular_poses(iiwa):
    q, F, tau, g = _ideal(iiwa, 200, 0)
    est = JacobianEstimator(iiwa)
    out = est.estimate(JointInputs.build(iiwa, q, tau=tau, gravity=g))
    kappa = Physics(iiwa).condition_number(q)
    ok = kappa < 1e3
    assert ok.sum() > 150
    np.testing.assert_allclose(out.wrench[ok], F[ok], atol=1e-8)
    assert out.frame == "flange"


def test_pfem_works_for_any_gravity_vector(iiwa):
    q, F, tau, g = _ideal(iiwa, 50, 1, tilt=np.array([4.0, -2.0, -8.5]))
    out = JacobianEstimator(iiwa).estimate(JointInputs.build(iiwa, q, tau=tau, gravity=g))
    np.testing.assert_allclose(out.wrench, F, atol=1e-6)


def test_declared_payload_is_compensated(iiwa):
    phys = Physics(iiwa)
    rng = np.random.default_rng(4)
    q = iiwa.random_configurations(30, rng)
    R = phys.frame_pose(q, "flange")[:, :3, :3]
    m, c = 1.5, np.array([0.0, 0.02, 0.08])
    f = m * np.einsum("nji,j->ni", R, np.array([0, 0, -9.80665]))
    W = np.concatenate([f, np.cross(c, f)], axis=1)
    tau = phys.gravity_torque(q) - phys.external_torque(q, W)
    est = JacobianEstimator(iiwa)
    with_payload = est.estimate(JointInputs.build(iiwa, q, tau=tau, load_mass=m, load_com=c))
    np.testing.assert_allclose(with_payload.wrench, 0.0, atol=1e-8)
    without = est.estimate(JointInputs.build(iiwa, q, tau=tau))
    np.testing.assert_allclose(without.wrench, W, atol=1e-8)


def test_near_singular_pose_is_flagged_and_dls_stays_bounded(iiwa):
    q = np.zeros((1, 7))  # stretched straight up: the classic iiwa singularity
    q[0, 3] = 1e-3
    rng = np.random.default_rng(5)
    tau = Physics(iiwa).gravity_torque(q) + rng.normal(0, 0.05, size=(1, 7))  # sensor noise, no contact
    pfem = JacobianEstimator(iiwa).estimate(JointInputs.build(iiwa, q, tau=tau))
    dls = JacobianEstimator(iiwa, damping=0.05).estimate(JointInputs.build(iiwa, q, tau=tau))
    assert pfem.flags[0] & FLAG_NEAR_SINGULAR
    assert np.abs(pfem.wrench).max() > 10 * np.abs(dls.wrench).max()
    # The unobservable direction is reported: the smallest singular value's wrench direction.
    assert pfem.singular_values[0, -1] < 0.05 * pfem.singular_values[0, 0]
    np.testing.assert_allclose(np.linalg.norm(pfem.weak_directions[0, :, -1]), 1.0)


def test_observability_gives_pinv(iiwa):
    q = iiwa.random_configurations(5, np.random.default_rng(6))
    J = Physics(iiwa).jacobian(q)
    U, s, Vt = observability(J)
    for i in range(5):
        pinv = np.linalg.pinv(J[i].T)
        recon = U[i] @ np.diag(1 / s[i]) @ Vt[i, :6]
        np.testing.assert_allclose(recon, pinv, atol=1e-9)
        np.testing.assert_allclose(pinv_row_norms(U, s)[i], np.linalg.norm(pinv, axis=1), rtol=1e-9)


def test_conformal_intervals_cover_held_out_errors(iiwa):
    rng = np.random.default_rng(7)
    q, F, tau, g = _ideal(iiwa, 4000, 8)
    tau_noisy = tau + rng.normal(0, 0.1, size=tau.shape)
    est = JacobianEstimator(iiwa)
    out = est.estimate(JointInputs.build(iiwa, q, tau=tau_noisy, gravity=g))
    rho = pinv_row_norms(out.weak_directions, out.singular_values)
    err = out.wrench - F
    cal = ConformalIntervals.calibrate(err[:2000], rho[:2000], 0.9)
    cover = cal.coverage(err[2000:], rho[2000:])
    assert np.all((cover > 0.85) & (cover < 0.95)), cover


def test_bad_inputs(iiwa):
    est = JacobianEstimator(iiwa)
    with pytest.raises(MissingInput, match="estimator jacobian needs input .tau.; send the measured joint torques"):
        est.estimate(JointInputs.build(iiwa, np.zeros(7)))
    with pytest.raises(JointCountMismatch):
        JointInputs.build(iiwa, np.zeros(7), tau=np.zeros(6))


def _fields(est):
    return {name: getattr(est, name) for name in ("wrench", "sigma", "flags", "singular_values", "weak_directions",
                                                  "tau_ext")}


def _random_inputs(robot, n, seed, load):
    rng = np.random.default_rng(seed)
    q = robot.random_configurations(n, rng, margin=0.02)
    q[: n // 10] = 0.0  # some singular poses
    g = rng.normal(size=(n, 3))
    g = 9.81 * g / np.linalg.norm(g, axis=1, keepdims=True)
    kw = dict(load_mass=rng.uniform(0, 3, n), load_com=rng.normal(scale=0.05, size=(n, 3))) if load else {}
    channel = "cur" if robot.sensing_mode == "motor_current" else "tau"
    kw[channel] = rng.normal(scale=20.0, size=(n, robot.dof))
    return JointInputs.build(robot, q, gravity=g, **kw)


@pytest.mark.parametrize("robot_id", ["iiwa7", "heavy6", "rpr"])
@pytest.mark.parametrize("damping", [0.0, 0.05])
@pytest.mark.parametrize("load", [False, True])
@pytest.mark.parametrize("gravity", ["nominal", "point_masses"])
def test_single_sample_fast_path_equals_general_and_batch_bit_for_bit(robot_id, damping, load, gravity,
                                                                      test_arm_path, monkeypatch):
    from service.estimators.gravity import PointMassGravity

    robot = get_robot(test_arm_path if robot_id == "rpr" else robot_id)
    model = None if gravity == "nominal" else PointMassGravity(robot, np.linspace(0.5, 3.0, robot.dof))
    intervals = ConformalIntervals(0.9, (2.0, 2.1, 2.2, 0.5, 0.6, 0.7), (4.0, 4.0, 4.0, 1.5, 1.5, 1.0))
    est = JacobianEstimator(robot, model, damping, intervals)
    inp = _random_inputs(robot, 60, 30, load)
    general = [est.estimate_general(inp.slice(slice(i, i + 1))) for i in range(inp.n_samples)]
    with monkeypatch.context() as m:  # every sample takes the fast path
        m.setattr(JacobianEstimator, "estimate_general", lambda self, x: pytest.fail("fell back to the general path"))
        fast = [est.estimate(inp.slice(slice(i, i + 1))) for i in range(inp.n_samples)]
    batch = est.estimate(inp)
    for name, value in _fields(batch).items():
        assert np.array_equal(np.concatenate([getattr(a, name) for a in fast]), value), name
        assert np.array_equal(np.concatenate([getattr(a, name) for a in general]), value), name
    for a, b in zip(fast[:3], general[:3], strict=True):
        assert a.frame == b.frame == "flange" and a.flags.dtype == np.int64
    # Chunks of any size give the same numbers too.
    parts = [est.estimate(inp.slice(slice(a, b))) for a, b in [(0, 7), (7, 8), (8, 33), (33, 60)]]
    assert np.array_equal(np.concatenate([p.wrench for p in parts]), batch.wrench)
    # The shared solve is the documented formula: pinv / damped pinv and the conformal half-widths.
    rho = pinv_row_norms(batch.weak_directions, batch.singular_values,
                         np.where(batch.flags & FLAG_NEAR_SINGULAR, damping, 0.0))  # damped only where flagged
    # (equal to rounding: the solver's compiled loop sums in its own order)
    np.testing.assert_allclose(batch.sigma, intervals.half_width(rho), rtol=1e-13, atol=0)
    assert batch.flags[: inp.n_samples // 10].all() if robot_id == "iiwa7" else True


def test_fast_path_matches_the_textbook_formulas(iiwa):
    q, F, tau, g = _ideal(iiwa, 30, 31, tilt=np.array([1.0, -2.0, -9.5]))
    est = JacobianEstimator(iiwa)
    phys = Physics(iiwa)
    for i in range(30):
        one = est.estimate(JointInputs.build(iiwa, q[i], tau=tau[i], gravity=g))
        tau_delta = tau[i] - phys.gravity_torque(q[i], g)[0]
        J = phys.jacobian(q[i])[0]
        np.testing.assert_allclose(one.wrench[0], np.linalg.pinv(J.T) @ (-tau_delta), rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(one.wrench[0], F[i], atol=1e-6)
    dls = JacobianEstimator(iiwa, damping=0.1).estimate(JointInputs.build(iiwa, q[0], tau=tau[0], gravity=g))
    J = phys.jacobian(q[0])[0]
    tau_delta = tau[0] - phys.gravity_torque(q[0], g)[0]
    expect = np.linalg.solve(J @ J.T + 0.01 * np.eye(6), J @ (-tau_delta))
    np.testing.assert_allclose(dls.wrench[0], expect, rtol=1e-9, atol=1e-9)


def test_non_finite_single_sample_gets_a_clear_error(iiwa):
    from service.errors import NonFiniteInput

    est = JacobianEstimator(iiwa)
    g = np.array([[0.0, 0.0, -9.81]])
    with pytest.raises(NonFiniteInput, match="q"):
        est.estimate(JointInputs(q=np.array([[0.1, np.nan, 0, 0, 0, 0, 0]]), tau=np.zeros((1, 7)), gravity=g))
    with pytest.raises(NonFiniteInput, match="gravity"):
        est.estimate(JointInputs(q=np.zeros((1, 7)), tau=np.zeros((1, 7)), gravity=np.array([[0.0, np.inf, 0]])))
    # A non-finite torque is the caller's (JointInputs.build refuses it); the estimate is then not finite.
    out = est.estimate(JointInputs(q=np.full((1, 7), 0.3), tau=np.full((1, 7), np.nan), gravity=g))
    assert not np.isfinite(out.wrench).any()
