"""Static estimators on a moving robot: the ignored inertial torque is reported, and the compensation removes it."""

import numpy as np
import pinocchio as pin
import pytest

from service.estimators.base import FLAG_DYNAMICS_IGNORED, JointInputs
from service.estimators.jacobian import JacobianEstimator
from service.estimators.motion import (
    RESOLUTION_COUNTS,
    CompensationSettings,
    InertiaCompensated,
    JointFriction,
    MotionCheck,
    fit_joint_friction,
    torque_resolution,
    wrap_if_configured,
)
from service.physics.core import STANDARD_GRAVITY, Physics
from service.robots import get_robot


@pytest.fixture(scope="module")
def iiwa():
    return get_robot("iiwa7")


def _moving(robot, n, seed, wrench=None):
    """q, qd, qdd [n, dof] and the joint torque of the nominal model, tau = M qdd + C qd + g - J^T F."""
    rng = np.random.default_rng(seed)
    q = robot.random_configurations(n, rng, margin=0.05)
    qd = rng.uniform(-1.0, 1.0, size=q.shape)
    qdd = rng.uniform(-3.0, 3.0, size=q.shape)
    tau = Physics(robot).rnea(q, qd, qdd, STANDARD_GRAVITY, wrench=wrench)
    return q, qd, qdd, tau


def _independent_inertial_torque(robot, q, qd, qdd):
    """M(q) qdd + C(q, qd) qd from pin.crba and pin.nonLinearEffects (= C qd + g) minus g(q)."""
    model = robot.model.copy()
    model.gravity.linear = STANDARD_GRAVITY.copy()
    data = model.createData()
    out = np.empty_like(q)
    for i in range(q.shape[0]):
        M = pin.crba(model, data, q[i])
        M = np.triu(M) + np.triu(M, 1).T
        c_qd = pin.nonLinearEffects(model, data, q[i], qd[i]) - pin.computeGeneralizedGravity(model, data, q[i])
        out[i] = (M @ qdd[i] if qdd is not None else 0.0) + c_qd
    return out


def test_flag_fires_on_a_moving_sample_and_not_on_a_still_one(iiwa):
    est = JacobianEstimator(iiwa)
    q, qd, qdd, tau = _moving(iiwa, 1, 0)
    moving = est.estimate(JointInputs.build(iiwa, q, qd=qd, qdd=qdd, tau=tau))
    assert moving.flags[0] & FLAG_DYNAMICS_IGNORED
    assert "dynamics_ignored" in moving.flag_names(0)
    assert moving.dynamics_ignored is not None and moving.dynamics_ignored[0] > 1.0  # N·m
    tau_still = Physics(iiwa).gravity_torque(q)
    still = est.estimate(JointInputs.build(iiwa, q, qd=np.zeros_like(q), tau=tau_still))
    assert not still.flags[0] & FLAG_DYNAMICS_IGNORED
    assert still.dynamics_ignored is not None and still.dynamics_ignored[0] == 0.0
    # Without qd the motion is unknown: no value, no flag (and the static answer is unchanged).
    unknown = est.estimate(JointInputs.build(iiwa, q, tau=tau))
    assert unknown.dynamics_ignored is None and not unknown.flags[0] & FLAG_DYNAMICS_IGNORED
    np.testing.assert_array_equal(unknown.wrench, moving.wrench)


@pytest.mark.parametrize("with_qdd", [True, False])
def test_value_is_the_nominal_inertial_torque_norm(iiwa, with_qdd):
    q, qd, qdd, tau = _moving(iiwa, 40, 1)
    est = JacobianEstimator(iiwa)
    inputs = JointInputs.build(iiwa, q, qd=qd, qdd=qdd if with_qdd else None, tau=tau)
    out = est.estimate(inputs)
    expected = np.linalg.norm(_independent_inertial_torque(iiwa, q, qd, qdd if with_qdd else None), axis=1)
    np.testing.assert_allclose(out.dynamics_ignored, expected, rtol=1e-10, atol=1e-10)
    # One sample at a time (the streaming fast path) gives the same numbers as the batch.
    for i in (0, 17, 39):
        one = est.estimate(inputs.slice(slice(i, i + 1)))
        np.testing.assert_allclose(one.dynamics_ignored, out.dynamics_ignored[i:i + 1], rtol=1e-12)
        assert one.flags[0] == out.flags[i]


def test_threshold_rule_counts_and_relative_error(iiwa):
    check = MotionCheck(iiwa)
    res = torque_resolution(iiwa)
    floor = np.linalg.norm(RESOLUTION_COUNTS * res)
    np.testing.assert_allclose(check.threshold(None, 1), [floor])
    tau = np.array([[0.0, 100.0, 0.0, 0.0, 0.0, 0.0, 0.0]])  # 2 % of 100 N·m dominates joint 2's floor
    u = np.maximum(RESOLUTION_COUNTS * res, iiwa.sensing.relative_error * np.abs(tau[0]))
    np.testing.assert_allclose(check.threshold(tau, 1), [np.linalg.norm(u)])
    # Just above / below the threshold, by scaling a velocity-only motion (C qd is quadratic in qd).
    q = np.full((1, 7), 0.4)
    qd = np.full((1, 7), 1.0)
    value = np.linalg.norm(check.inertial(q, qd))
    limit = check.threshold(tau, 1)[0]
    for factor, fires in ((0.98, False), (1.02, True)):
        scaled = qd * np.sqrt(factor * limit / value)
        _, flags = check.evaluate(JointInputs.build(iiwa, q, qd=scaled, tau=tau))
        assert bool(flags[0] & FLAG_DYNAMICS_IGNORED) is fires


def test_motor_current_robot_floor_is_current_counts_times_kt_gear():
    psm = get_robot("psm")
    s = psm.sensing
    np.testing.assert_allclose(torque_resolution(psm), s.current_resolution * s.torque_constant * s.gear_ratio)


def test_dynamic_estimators_declare_that_they_model_dynamics():
    from service.estimators.residual import ResidualEstimator
    from service.estimators.sequence import SequenceEstimator
    from service.estimators.static_dnn import StaticDNNEstimator
    from service.estimators.tool_gravity import ToolGravityEstimator

    assert ResidualEstimator.models_dynamics and SequenceEstimator.models_dynamics
    assert InertiaCompensated.models_dynamics
    assert not (JacobianEstimator.models_dynamics or StaticDNNEstimator.models_dynamics
                or ToolGravityEstimator.models_dynamics)


# --- the compensation ------------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def ideal_twin(iiwa):
    """The ideal twin's excitation episode with pushes at the tool (seconds 2-6: 4000 samples at 1 kHz)."""
    from service.sim.scenarios import get_scenarios, no_progress

    rec = get_scenarios()["excitation"].generate(iiwa, 1, 3, (), no_progress, contact_fraction=1.0)
    rows = slice(2000, 6000)
    assert np.abs(rec.wrench[rows]).max() > 5.0  # a contact to recover
    return rec, rows


def test_compensated_estimator_recovers_the_contact_wrench_on_a_moving_robot(iiwa, ideal_twin):
    rec, rows = ideal_twin
    truth = rec.wrench[rows]
    kappa = Physics(iiwa).condition_number(rec.q[rows])
    ok = kappa < 200
    assert ok.mean() > 0.5
    static = JacobianEstimator(iiwa)
    with_qdd = JointInputs.build(iiwa, rec.q[rows], qd=rec.qd[rows], qdd=rec.qdd[rows], tau=rec.tau[rows],
                                 gravity=rec.gravity[rows], t=rec.t[rows])
    plain = static.estimate(with_qdd)
    err_static = np.abs(plain.wrench - truth)[ok, :3].max()
    assert err_static > 2.0  # the static balance takes the inertial torque for contact (N)
    exact = InertiaCompensated(static).estimate(with_qdd)
    np.testing.assert_allclose(exact.wrench[ok], truth[ok], atol=1e-6)
    assert exact.dynamics_ignored is None and not np.any(exact.flags & FLAG_DYNAMICS_IGNORED)
    # Without qdd the session differentiates qd: backward difference, no filter -> within a fraction of a newton.
    no_qdd = JointInputs(**{**with_qdd.__dict__, "qdd": None})
    diff = InertiaCompensated(static, CompensationSettings(accel_filter_s=0.0)).estimate(no_qdd)
    err = np.abs(diff.wrench - truth)[ok, :3]
    assert err[1:].max() < 0.1 * err_static and np.sqrt(np.mean(err[1:] ** 2)) < 0.1


def test_compensated_session_streams_as_the_batch_and_restarts_at_a_jump(iiwa, ideal_twin):
    rec, rows = ideal_twin
    est = InertiaCompensated(JacobianEstimator(iiwa), CompensationSettings(accel_filter_s=0.01))
    inputs = JointInputs.build(iiwa, rec.q[rows], qd=rec.qd[rows], tau=rec.tau[rows], gravity=rec.gravity[rows],
                               t=rec.t[rows])
    batch = est.estimate(inputs.slice(slice(0, 300)))
    session = est.session()
    steps = [session.step(inputs.slice(slice(i, i + 1))).wrench[0] for i in range(300)]
    np.testing.assert_allclose(np.array(steps), batch.wrench, rtol=0, atol=1e-9)
    # A qd jump (a stream that starts while the robot moves: qd = 0 then the real value) is no acceleration.
    qd = inputs.qd.copy()
    qd[0] = 0.0
    qdd = est.session().acceleration(JointInputs(**{**inputs.__dict__, "qd": qd}).slice(slice(0, 50)))
    assert np.abs(qdd).max() < 10.0  # rad/s²: the excitation's accelerations, not 1e3 from the jump


def test_friction_fit_recovers_coulomb_and_viscous_levels(iiwa):
    rng = np.random.default_rng(4)
    q, qd, qdd, tau = _moving(iiwa, 3000, 4)
    qd = rng.uniform(-1.0, 1.0, size=q.shape)
    tau = Physics(iiwa).rnea(q, qd, qdd)
    true = JointFriction(tuple(np.linspace(0.2, 1.0, 7)), tuple(np.linspace(0.1, 0.5, 7)))
    tau = tau + true.torque(qd) + 0.3  # a sensor offset the fit must not read as friction
    static = JacobianEstimator(iiwa)
    fit, rms = fit_joint_friction(static, JointInputs.build(iiwa, q, qd=qd, tau=tau), qdd)
    np.testing.assert_allclose(fit.fc, true.fc, atol=1e-6)
    np.testing.assert_allclose(fit.fv, true.fv, atol=1e-6)
    assert rms.max() < 1e-6


def test_bundle_setting_wraps_and_rejects_unknown_modes(iiwa):
    static = JacobianEstimator(iiwa)
    assert wrap_if_configured(static, {"damping": 0.0}) is static
    wrapped = wrap_if_configured(static, {"dynamics": "nominal", "accel_filter_s": 0.01})
    assert isinstance(wrapped, InertiaCompensated) and wrapped.settings.accel_filter_s == 0.01
    assert wrapped.kind == "jacobian" and wrapped.stateful
    with pytest.raises(ValueError, match="settings.dynamics 'full' is not one of static, nominal"):
        wrap_if_configured(static, {"dynamics": "full"})


def test_shipped_iiwa7_default_is_compensated_and_equals_the_static_model_at_rest(iiwa):
    from service.bundles.load import load_bundle
    from service.bundles.registry import EMBEDDED_ROOT, Registry

    if not (EMBEDDED_ROOT / "iiwa7" / "static-dnn-2" / "manifest.json").exists():
        pytest.skip("static-dnn-2 not shipped")
    default = Registry(EMBEDDED_ROOT).get("iiwa7")
    assert default.version == "static-dnn-2" and isinstance(default.estimator, InertiaCompensated)
    static = load_bundle(EMBEDDED_ROOT / "iiwa7" / "static-dnn-1").estimator
    rng = np.random.default_rng(5)
    q = iiwa.random_configurations(20, rng, margin=0.1)
    tau = Physics(iiwa).gravity_torque(q) + rng.normal(0, 2.0, size=q.shape)
    rest = JointInputs.build(iiwa, q, qd=np.zeros_like(q), tau=tau)
    np.testing.assert_allclose(default.estimator.estimate(rest).wrench, static.estimate(rest).wrench, atol=1e-12)
