"""The independent generator: each effect against its equation, the nominal simulator, cases and their files."""

from __future__ import annotations

import json

import numpy as np
import pinocchio as pin
import pytest

from service.errors import EffectSpecError
from service.recordings import load_recording
from service.robots import get_robot
from service.sim.independent import effects as fx
from service.sim.independent.cases import RECIPES, SIZE_BANDS, Context, independent_cases, make_case, write_cases
from service.sim.independent.nominal import (
    G_STANDARD,
    Motion,
    NoiseSpec,
    excitation,
    level_model,
    rigid_torque,
    sensed_torque,
    simulate,
)

OUT_OF_LIBRARY = {"joint_spring", "cable_tension", "sensor_crosstalk", "thermal_friction", "sensor_cubic",
                  "sensor_saturation"}


def motion_of(qd: np.ndarray, q: np.ndarray | None = None, dof: int = 7, rate_hz: float = 1000.0,
              joint: int = 0) -> Motion:
    """A motion with joint `joint` at the given velocity (and position) samples, the others at rest at 0.1 rad."""
    n = qd.shape[0]
    q_all = np.full((n, dof), 0.1)
    qd_all = np.zeros((n, dof))
    qd_all[:, joint] = qd
    if q is not None:
        q_all[:, joint] = q
    return Motion(t=np.arange(n) / rate_hz, q=q_all, qd=qd_all, qdd=np.zeros((n, dof)),
                  episode=np.zeros(n, dtype=np.int64))


@pytest.fixture(scope="module")
def iiwa_motion():
    return excitation(get_robot("iiwa7"), np.random.default_rng(4), rate_hz=200.0, n_episodes=2, episode_s=3.0)


# ------------------------------------------------------------------------------------------ nominal simulator

def test_excitation_stays_within_limits_and_is_differentiated_exactly(iiwa_motion):
    robot = get_robot("iiwa7")
    m = iiwa_motion
    assert m.n_samples == 1200 and [s.stop - s.start for s in m.episode_slices()] == [600, 600]
    assert np.all(m.q > robot.lower) and np.all(m.q < robot.upper)
    assert np.all(np.abs(m.qd) <= 0.6 * robot.velocity_limit + 1e-12)
    assert np.all(np.abs(m.qdd) <= 6.0 + 1e-9)
    h = 1.0 / 200.0
    rows = m.episode_slices()[0]
    q, qd, qdd = m.q[rows], m.qd[rows], m.qdd[rows]
    # central differences of the analytic q: error O(h^2 q''') and O(h^2 q'''')
    assert np.max(np.abs((q[2:] - q[:-2]) / (2 * h) - qd[1:-1])) < 1e-3
    assert np.max(np.abs((qd[2:] - qd[:-2]) / (2 * h) - qdd[1:-1])) < 1e-2
    assert np.all(np.diff(m.t) > 0)


def test_zero_noise_reproduces_the_rigid_torque_on_every_channel(iiwa_motion):
    robot = get_robot("iiwa7")
    sim = simulate(robot, iiwa_motion, [], NoiseSpec.none(7), np.random.default_rng(0))
    model = level_model(robot)
    data = model.createData()
    k = 333
    expected = pin.rnea(model, data, iiwa_motion.q[k], iiwa_motion.qd[k], iiwa_motion.qdd[k])
    assert np.array_equal(sim.effort[k], expected)
    assert np.array_equal(sim.effort, sim.tau_rigid) and np.array_equal(sim.q_logged, iiwa_motion.q)
    assert np.allclose(model.gravity.linear, [0.0, 0.0, -G_STANDARD])

    ur5 = get_robot("ur5")
    motion = excitation(ur5, np.random.default_rng(1), rate_hz=200.0, n_episodes=1, episode_s=2.0)
    cur = simulate(ur5, motion, [], NoiseSpec.none(6), np.random.default_rng(0), channel="cur")
    assert np.allclose(cur.effort * ur5.sensing.current_to_torque, cur.tau_rigid, rtol=1e-14, atol=1e-12)


def test_noise_has_the_stated_std_and_quantisation_the_resolution(iiwa_motion):
    robot = get_robot("iiwa7")
    noise = NoiseSpec.for_robot(robot)
    plain = NoiseSpec(tau_std=noise.tau_std, quantize=False)
    sim = simulate(robot, iiwa_motion, [], plain, np.random.default_rng(2))
    std = np.std(sim.effort - sim.tau_sensed, axis=0)
    assert np.allclose(std, 0.0015 * robot.effort_limit, rtol=0.1)  # 1200 samples: std within ~5 %
    assert np.std(sim.q_logged - iiwa_motion.q) == pytest.approx(2e-5, rel=0.1)
    quantised = simulate(robot, iiwa_motion, [], noise, np.random.default_rng(2))
    steps = quantised.effort / robot.sensing.torque_resolution
    assert np.allclose(steps, np.round(steps), atol=1e-6)


@pytest.mark.parametrize("recipe", RECIPES, ids=[r.name for r in RECIPES])
def test_zero_size_reproduces_the_nominal_torque_exactly(recipe, iiwa_motion):
    robot = get_robot("iiwa7")
    ctx = Context(robot, iiwa_motion, rigid_torque(level_model(robot), iiwa_motion))
    effect = recipe.make(ctx, np.random.default_rng(3))
    nominal = simulate(robot, iiwa_motion, [], NoiseSpec.none(7), np.random.default_rng(0)).effort
    zero = simulate(robot, iiwa_motion, [effect.scaled(0.0)], NoiseSpec.none(7), np.random.default_rng(0)).effort
    assert np.array_equal(zero, nominal)
    # and the unit size does change the reading, on the effect's own joint(s) where it has one
    unit = simulate(robot, iiwa_motion, [effect], NoiseSpec.none(7), np.random.default_rng(0)).effort
    changed = np.flatnonzero(np.any(unit != nominal, axis=0))
    assert changed.size > 0
    if effect.joints() and effect.stage != "model":
        assert set(changed) == {effect.joint}


# --------------------------------------------------------------------------------------- effect equations

def test_coulomb_viscous_shapes():
    qd = np.array([-0.2, -0.01, 0.0, 0.01, 0.2])
    m = motion_of(qd)
    tanh = fx.CoulombViscous(joint=0, coulomb_Nm=2.0, viscous_Nms=0.5, transition_rad_s=0.02, shape="tanh")
    assert tanh.load_torque(m)[3, 0] == pytest.approx(2.0 * np.tanh(0.5) + 0.005, abs=1e-14)
    assert tanh.load_torque(m)[2, 0] == 0.0
    atan = fx.CoulombViscous(joint=0, coulomb_Nm=2.0, viscous_Nms=0.0, transition_rad_s=0.01, shape="arctan")
    assert atan.load_torque(m)[3, 0] == pytest.approx(2.0 * 2 / np.pi * np.pi / 4, abs=1e-14)  # arctan(1) = pi/4
    ramp = fx.CoulombViscous(joint=0, coulomb_Nm=2.0, viscous_Nms=0.0, transition_rad_s=0.05, shape="ramp")
    assert ramp.load_torque(m)[:, 0] == pytest.approx([-2.0, -0.4, 0.0, 0.4, 2.0], abs=1e-14)
    assert np.all(tanh.load_torque(m)[:, 1:] == 0)
    # narrow transitions reach the Coulomb level at 10 v: 0.002 rad/s is a near-sign, 0.1 rad/s a slow blend
    narrow = fx.CoulombViscous(joint=0, coulomb_Nm=1.0, transition_rad_s=0.002)
    wide = fx.CoulombViscous(joint=0, coulomb_Nm=1.0, transition_rad_s=0.1)
    assert narrow.load_torque(m)[3, 0] > 0.99 and wide.load_torque(m)[3, 0] < 0.1
    with pytest.raises(EffectSpecError, match="shape"):
        fx.CoulombViscous(joint=0, shape="sign")


def test_stribeck_exponential_and_gaussian_decay():
    m = motion_of(np.array([0.1, -0.1, 5.0]))
    kw = dict(joint=0, coulomb_Nm=1.0, static_Nm=1.5, stribeck_rad_s=0.05, viscous_Nms=0.2, transition_rad_s=1e-4)
    expo = fx.Stribeck(decay="exponential", **kw).load_torque(m)[:, 0]
    gauss = fx.Stribeck(decay="gaussian", **kw).load_torque(m)[:, 0]
    assert expo[0] == pytest.approx(1.0 + 0.5 * np.exp(-2.0) + 0.02, rel=1e-12)
    assert gauss[0] == pytest.approx(1.0 + 0.5 * np.exp(-4.0) + 0.02, rel=1e-12)
    assert expo[1] == pytest.approx(-expo[0], rel=1e-12)  # odd in qd
    assert expo[2] == pytest.approx(1.0 + 1.0, rel=1e-9)  # fast: Coulomb + viscous only


def test_lugre_steady_sliding_and_presliding_stiffness():
    sigma0, fc, fs, vs, s2 = 2000.0, 1.0, 1.5, 0.02, 0.3
    lugre = fx.LuGre(joint=0, sigma0_Nm_rad=sigma0, sigma1_Nms=3.0, sigma2_Nms=s2, coulomb_Nm=fc, static_Nm=fs,
                     stribeck_rad_s=vs)
    # constant velocity from a reversed start: the bristles settle at g(v) + s2 v
    v = 0.03
    qd = np.r_[np.full(50, -v), np.full(1950, v)]
    f = lugre.load_torque(motion_of(qd))[:, 0]
    assert f[-1] == pytest.approx(fc + (fs - fc) * np.exp(-(v / vs) ** 2) + s2 * v, rel=1e-6)
    assert f[49] == pytest.approx(-(fc + (fs - fc) * np.exp(-(v / vs) ** 2) + s2 * v), rel=1e-6)
    # micro-motion from rest (1 urad, far below the breakaway deflection g / s0 = 0.5 mrad): a spring of
    # stiffness s0
    t = np.arange(2000) / 1000.0
    amp, w = 1e-6, 2 * np.pi * 1.0
    micro = motion_of(amp * w * np.sin(w * t))
    micro_f = lugre.load_torque(micro)[:, 0]
    displacement = amp * (1 - np.cos(w * t))
    slope = np.polyfit(displacement, micro_f - micro_f.mean(), 1)[0]
    assert slope == pytest.approx(sigma0, rel=0.02)


def test_dahl_reversal_follows_the_exponential_approach():
    sigma, fc, v = 500.0, 2.0, 0.05
    dahl = fx.Dahl(joint=0, stiffness_Nm_rad=sigma, coulomb_Nm=fc, substeps=50)
    qd = np.r_[np.full(100, -v), np.full(900, v)]
    f = dahl.load_torque(motion_of(qd))[:, 0]
    assert f[99] == pytest.approx(-fc, rel=1e-9)
    # after the reversal, F(x) = Fc - 2 Fc exp(-sigma x / Fc), x the travel since qd = 0; qd ramps linearly
    # between samples 99 and 100, crossing 0 at 99.5 ms, so x(100 ms) = v/2 * 0.5 ms
    x = v * (np.arange(100, 1000) - 100 + 0.25) / 1000.0
    assert f[100:] == pytest.approx(fc - 2 * fc * np.exp(-sigma * x / fc), abs=1e-4)


def test_thermal_friction_decays_with_its_time_constant():
    n = 3000
    m = motion_of(np.full(n, 1.0))
    th = fx.ThermalFriction(joint=0, coulomb_cold_Nm=3.0, coulomb_warm_Nm=1.0, time_constant_s=1.0,
                            transition_rad_s=0.01)
    f = th.load_torque(m)[:, 0]
    assert f[0] == pytest.approx(3.0, rel=1e-12)
    assert f[1000] == pytest.approx(1.0 + 2.0 / np.e, rel=1e-12)  # t = 1 s = one time constant
    assert np.all(np.diff(f) < 0)


def test_gear_ripple_joint_and_motor_side():
    m = motion_of(np.zeros(2), q=np.array([0.3, 0.01]))
    joint_side = fx.GearRipple(joint=0, amplitude_Nm=0.4, cycles_per_rev=3.0, gear_ratio=1.0, phase_rad=0.2)
    assert joint_side.load_torque(m)[0, 0] == pytest.approx(0.4 * np.sin(1.1), rel=1e-12)
    motor_side = fx.GearRipple(joint=0, amplitude_Nm=0.4, cycles_per_rev=2.0, gear_ratio=100.0, phase_rad=0.0)
    assert motor_side.load_torque(m)[1, 0] == pytest.approx(0.4 * np.sin(2.0), rel=1e-12)
    # one joint revolution holds cycles_per_rev ripple periods
    q = np.linspace(0, 2 * np.pi, 10001)
    r = fx.GearRipple(joint=0, amplitude_Nm=1.0, cycles_per_rev=6.0).load_torque(motion_of(np.zeros_like(q), q))
    assert np.count_nonzero(np.diff(np.sign(r[:-1, 0])) > 0) == 6


def test_joint_spring_and_cable():
    m = motion_of(np.zeros(3), q=np.array([0.5, 0.1, -0.3]), joint=2)
    spring = fx.JointSpring(joint=2, stiffness_Nm_rad=4.0, rest_angle_rad=0.1)
    assert spring.load_torque(m)[:, 2] == pytest.approx([1.6, 0.0, -1.6], abs=1e-14)
    cable = fx.CableTension(joint=1, coupled_joint=2, pretension_N=10.0, stiffness_N_m=1000.0, lever_m=0.05,
                            wrap_radius_m=0.04, rest_angle_rad=0.1)
    tau = cable.load_torque(m)
    # T = max(0, 10 + 1000 * 0.04 * (q_j - 0.1)): 26 N, 10 N, slack (10 - 16 < 0)
    assert tau[:, 1] == pytest.approx([0.05 * 26.0, 0.05 * 10.0, 0.0], abs=1e-12)
    assert np.all(tau[:, [0, 2, 3, 4, 5, 6]] == 0)
    assert cable.joints() == (1, 2) and cable.truth()["joints"] == [2, 3]


def test_sensor_effects():
    m = motion_of(np.zeros(2))
    tau = np.zeros((2, 7))
    tau[:, 1] = [10.0, -20.0]
    tau[:, 2] = [4.0, 5.0]
    assert fx.SensorOffset(joint=1, offset_Nm=0.7).deviation(tau, m)[:, 1] == pytest.approx([0.7, 0.7])
    assert fx.SensorGain(joint=1, gain_error=0.02).deviation(tau, m)[:, 1] == pytest.approx([0.2, -0.4])
    xt = fx.SensorCrossTalk(joint=2, source_joint=1, coefficient=0.01).deviation(tau, m)
    assert xt[:, 2] == pytest.approx([0.1, -0.2]) and np.all(xt[:, 1] == 0)
    cubic = fx.SensorCubic(joint=1, cubic_per_Nm2=1e-4).deviation(tau, m)[:, 1]
    assert cubic == pytest.approx([0.1, -0.8])
    sat = fx.SensorSaturation(joint=1, saturation_Nm=30.0)
    assert (tau[:, 1] + sat.deviation(tau, m)[:, 1]) == pytest.approx(30.0 * np.tanh(tau[:, 1] / 30.0))
    assert sat.scaled(2.0).saturation_Nm == 15.0


def _gravity_by_com_jacobian(model: pin.Model, q: np.ndarray) -> np.ndarray:
    """Joint gravity torque as -m_total J_com^T g: another path than rnea's recursion."""
    data = model.createData()
    jcom = pin.jacobianCenterOfMass(model, data, q)
    return -pin.computeTotalMass(model) * jcom.T @ model.gravity.linear


def test_link_inertial_change_and_base_tilt_on_gravity():
    robot = get_robot("iiwa7")
    q = np.array([0.3, 0.8, -0.4, -1.2, 0.5, 0.7, 0.1])
    static = Motion(t=np.zeros(1), q=q[None], qd=np.zeros((1, 7)), qdd=np.zeros((1, 7)),
                    episode=np.zeros(1, dtype=np.int64))
    level = level_model(robot)
    change = fx.LinkInertialChange(joint=3, mass_delta_kg=0.8, com_shift_m=(0.01, -0.02, 0.03))
    altered = change.apply(level)
    old, new = level.inertias[4], altered.inertias[4]
    assert new.mass == pytest.approx(old.mass + 0.8)
    assert new.lever == pytest.approx(old.lever + [0.01, -0.02, 0.03])
    assert np.allclose(new.inertia, old.inertia * (old.mass + 0.8) / old.mass)
    tau = sensed_torque(robot, static, [change])[2][0]
    assert tau == pytest.approx(_gravity_by_com_jacobian(altered, q), abs=1e-9)
    # a heavier link 4 loads joints 1..4 (those that carry it), not 5..7
    delta = tau - sensed_torque(robot, static, [])[2][0]
    assert np.all(delta[4:] == pytest.approx(0.0, abs=1e-12)) and np.max(np.abs(delta[:4])) > 0.1

    tilt = fx.BaseTilt(joint=-1, angle_rad=np.deg2rad(3.0), azimuth_rad=0.4)
    g = tilt.apply(level).gravity.linear
    assert np.linalg.norm(g) == pytest.approx(G_STANDARD)
    assert np.degrees(np.arccos(-g[2] / G_STANDARD)) == pytest.approx(3.0)
    assert g[:2] @ [np.cos(0.4), np.sin(0.4)] == pytest.approx(0.0, abs=1e-12)  # tilted about that axis
    tau_tilt = sensed_torque(robot, static, [tilt])[2][0]
    assert tau_tilt == pytest.approx(_gravity_by_com_jacobian(tilt.apply(level), q), abs=1e-9)
    assert tilt.truth()["joints"] == [] and "joint" not in tilt.truth()["parameters"]


# ---------------------------------------------------------------------------------------------------- cases

def test_cases_are_deterministic_per_seed_and_independent_of_n():
    a = independent_cases(("ur5",), n=2, seed=7)
    b = independent_cases(("ur5",), n=2, seed=7)
    assert [c.truth() for c in a] == [c.truth() for c in b]
    for x, y in zip(a, b, strict=True):
        for col, values in x.recording.to_columns().items():
            assert np.array_equal(values, y.recording.to_columns()[col]), col
    assert make_case("ur5", 7, 1).truth() == a[1].truth()
    other = independent_cases(("ur5",), n=2, seed=8)
    assert not np.array_equal(other[0].recording.q, a[0].recording.q)
    assert [c.channel for c in a] == ["tau", "cur"]


def test_case_truth_classification_and_sizes():
    cases = independent_cases(("panda", "iiwa7"), n=6, seed=1)
    bands = dict(SIZE_BANDS)
    names = set()
    for case in cases:
        assert 1 <= len(case.effects) <= 2 and case.channel == "tau"
        assert 3000 <= case.motion_info["n_samples"] <= 6000
        for e in case.effects:
            names.add(e["recipe"])
            assert e["in_library"] == (e["effect"] not in OUT_OF_LIBRARY)
            assert e["in_library"] == (e["recipe"] not in OUT_OF_LIBRARY)
            lo, hi = bands[e["size_band"]]
            if not e["capped"]:
                assert e["signature_to_noise"] == pytest.approx(e["target_snr"], rel=1e-4)
                assert lo <= e["signature_to_noise"] <= hi
            assert all(1 <= j <= get_robot(case.robot).dof for j in e["joints"])
    assert len(names) >= 12  # the shuffled cycle spreads the recipes


def test_recorded_torque_shows_the_effect_over_the_nominal():
    case = make_case("iiwa7", 3, 0)  # one effect
    (effect,) = case.effects
    rec = case.recording
    robot = get_robot("iiwa7")
    tau_nominal = rigid_torque(level_model(robot), Motion(t=rec.t, q=rec.q, qd=rec.qd, qdd=rec.qdd,
                                                           episode=np.asarray(rec.episode)))
    residual = rec.tau - tau_nominal
    sigma = np.asarray(case.noise["tau_std_Nm"])
    # joints without the effect: only noise (torque noise plus the logged kinematics' noise through M)
    others = [j for j in range(7) if j + 1 not in effect["joints"]] if effect["joints"] else []
    for j in others:
        assert np.std(residual[:, j]) < 1.5 * sigma[j]
    if effect["joints"]:
        j = effect["joints"][0] - 1
        assert np.sqrt(np.mean(residual[:, j] ** 2)) > 0.8 * effect["signature_rms_Nm"][j]


def test_write_cases_round_trip(tmp_path):
    paths = write_cases(tmp_path, robot_ids=("ur5",), n=2, seed=2)
    cases = independent_cases(("ur5",), n=2, seed=2)
    index = json.loads((tmp_path / "index.json").read_text())
    assert [c["case_id"] for c in index["cases"]] == [c.case_id for c in cases]
    for path, case in zip(paths, cases, strict=True):
        rec = load_recording(path)
        assert rec.robot == "ur5" if isinstance(rec.robot, str) else True
        assert np.array_equal(rec.q, case.recording.q) and np.array_equal(rec.qdd, case.recording.qdd)
        effort = rec.cur if case.channel == "cur" else rec.tau
        expected = case.recording.cur if case.channel == "cur" else case.recording.tau
        assert np.array_equal(effort, expected)
        assert rec.effects is None or "friction" not in str(rec.effects)  # the truth stays out of the file
        truth = json.loads((tmp_path / f"{case.case_id}.truth.json").read_text())
        assert truth == json.loads(json.dumps(case.truth()))


def test_write_cases_as_csv_loads_back_exactly(tmp_path):
    (path,) = write_cases(tmp_path, robot_ids=("panda",), n=1, seed=5, suffix=".csv")
    (case,) = independent_cases(("panda",), n=1, seed=5)
    rec = load_recording(path)
    assert np.array_equal(rec.tau, case.recording.tau) and np.array_equal(rec.t, case.recording.t)
    assert np.array_equal(rec.gravity, case.recording.gravity)
