"""The hopper foot-force reference: its kinematics, solves, loader and scores, and the signs on the real log."""

import math

import numpy as np
import pinocchio as pin
import pytest

from service.bench import hopper_reference as hr

DATA = hr.default_data_dir()
needs_data = pytest.mark.skipif(not (DATA / hr.URDF_NAME).is_file(), reason=f"hopper data not under {DATA}")


@pytest.fixture(scope="module")
def models():
    if not (DATA / hr.URDF_NAME).is_file():
        pytest.skip(f"hopper data not under {DATA}")
    return hr.build_models(DATA / hr.URDF_NAME)


@pytest.fixture(scope="module")
def raw():
    if not (DATA / hr.URDF_NAME).is_file():
        pytest.skip(f"hopper data not under {DATA}")
    return hr.load_hopper_raw(DATA)


def _poses(n, seed=0):
    rng = np.random.default_rng(seed)
    # the log's range: HFE 0.2..1.3 rad, KFE -2.5..-0.5 rad (a bent knee, away from the straight-leg singularity)
    return np.column_stack([rng.uniform(0.2, 1.3, n), rng.uniform(-2.5, -0.5, n)])


def test_foot_jacobian_matches_finite_differences_of_the_foot_position(models):
    q = _poses(20, seed=1)
    p, J = hr.foot_kinematics(models.leg, models.foot_leg, q)
    h = 1e-6
    for i in range(2):
        dq = np.zeros(2)
        dq[i] = h
        p_plus, _ = hr.foot_kinematics(models.leg, models.foot_leg, q + dq)
        p_minus, _ = hr.foot_kinematics(models.leg, models.foot_leg, q - dq)
        np.testing.assert_allclose(J[:, :, i], (p_plus - p_minus) / (2 * h), atol=1e-8)
    # both joints turn about y: the foot never moves along y, so the y row is zero
    assert np.all(J[:, 1, :] == 0.0)
    # thigh 0.16 m + shank 0.16 m below the hip: the foot is 0.1..0.32 m from the hip in the x-z plane
    reach = np.hypot(p[:, 0], p[:, 2])
    assert np.all((reach > 0.05) & (reach < 0.33))


def test_full_model_slider_moves_the_foot_straight_up_and_leaves_the_leg_columns(models):
    q_leg = _poses(5, seed=2)
    q_full = np.column_stack([np.linspace(-0.1, 0.2, 5), q_leg])
    _, J_full = hr.foot_kinematics(models.full, models.foot_full, q_full)
    _, J_leg = hr.foot_kinematics(models.leg, models.foot_leg, q_leg)
    np.testing.assert_allclose(J_full[:, :, 0], np.tile([0.0, 0.0, 1.0], (5, 1)), atol=1e-15)
    np.testing.assert_allclose(J_full[:, :, 1:], J_leg, atol=1e-14)


def test_forces_only_recovers_a_known_foot_force_and_leaves_y_unknown(models):
    q = _poses(50, seed=3)
    rng = np.random.default_rng(4)
    F = rng.uniform(-20, 20, (50, 3))
    _, J = hr.foot_kinematics(models.leg, models.foot_leg, q)
    tau = -np.einsum("nij,ni->nj", J, F) + hr.leg_gravity_torque(models, q)
    est = hr.forces_only_from_torques(models, q, tau)
    np.testing.assert_allclose(est[:, [0, 2]], F[:, [0, 2]], rtol=1e-9, atol=1e-9)
    assert np.isnan(est[:, 1]).all()
    # the sign: a foot pushed up by the ground (F_z > 0) needs the torques -J^T F beyond gravity
    up = hr.forces_only_from_torques(models, q[:1], hr.leg_gravity_torque(models, q[:1]) - 10.0 * J[0, 2])
    np.testing.assert_allclose(up[0, [0, 2]], [0.0, 10.0], atol=1e-9)


def test_gravity_torque_is_what_rnea_needs_to_hold_the_leg_still(models):
    q = _poses(10, seed=5)
    data = models.leg.createData()
    g = hr.leg_gravity_torque(models, q)
    for k in range(10):
        np.testing.assert_allclose(g[k], pin.rnea(models.leg, data, q[k], np.zeros(2), np.zeros(2)), atol=1e-12)
    # the leg's weight (0.186 kg at most 0.3 m from the hip) bounds the hip torque
    assert np.all(np.abs(g[:, 0]) < 0.186 * 9.81 * 0.3)


def test_solve_observable_marks_only_the_undetermined_components():
    A = np.array([[[1.0, 0.0, 2.0], [0.0, 0.0, 1.0]]])  # column 1 (y) never enters: undetermined
    x = hr.solve_observable(A, np.array([[3.0, 1.0]]))
    np.testing.assert_allclose(x[0, [0, 2]], [1.0, 1.0])
    assert math.isnan(x[0, 1])
    A_mixed = np.array([[[1.0, 1.0, 0.0], [0.0, 0.0, 1.0]]])  # only x + y is seen: both unknown, z known
    x = hr.solve_observable(A_mixed, np.array([[2.0, 5.0]]))
    assert np.isnan(x[0, :2]).all() and x[0, 2] == pytest.approx(5.0)


def _smooth_trajectory(n=1500):
    t = np.arange(n) * hr.TICK_PERIOD_S
    q = np.column_stack([0.8 + 0.25 * np.sin(2 * np.pi * 1.5 * t), -1.7 + 0.4 * np.sin(2 * np.pi * 2.0 * t + 0.3)])
    qd = np.column_stack([0.25 * 2 * np.pi * 1.5 * np.cos(2 * np.pi * 1.5 * t),
                          0.4 * 2 * np.pi * 2.0 * np.cos(2 * np.pi * 2.0 * t + 0.3)])
    qdd = np.column_stack([-0.25 * (2 * np.pi * 1.5) ** 2 * np.sin(2 * np.pi * 1.5 * t),
                           -0.4 * (2 * np.pi * 2.0) ** 2 * np.sin(2 * np.pi * 2.0 * t + 0.3)])
    F = np.column_stack([2.0 * np.sin(2 * np.pi * t), np.zeros(n), 8.0 + 6.0 * np.sin(2 * np.pi * 3 * t)])
    return q, qd, qdd, F


def test_dynamics_stance_recovers_the_force_when_the_foot_stays_on_the_ground(models):
    q, qd, qdd, F = _smooth_trajectory()
    q_full = np.column_stack([np.zeros(len(q)), q])
    p, J_full = hr.foot_kinematics(models.full, models.foot_full, q_full)
    # foot fixed: z_base = -p_foot_z(q), so zdd = -d²/dt² p_foot_z = -(J_z qdd + qd^T H qd), by finite differences
    zdd = -np.gradient(np.gradient(p[:, 2], hr.TICK_PERIOD_S), hr.TICK_PERIOD_S)
    data = models.full.createData()
    rnea = np.array([pin.rnea(models.full, data, q_full[k], np.r_[0.0, qd[k]], np.r_[zdd[k], qdd[k]])
                     for k in range(len(q))])
    tau = rnea[:, 1:] - np.einsum("nij,ni->nj", J_full[:, :, 1:], F)
    est = hr.dynamic_force_from_torques(models, q, tau, slider="stance")
    inner = slice(100, -100)  # the filter's end effects stay out of the check
    np.testing.assert_allclose(est[inner][:, [0, 2]], F[inner][:, [0, 2]], atol=0.05)
    assert np.isnan(est[:, 1]).all()
    static = hr.forces_only_from_torques(models, q, tau)
    # the inertial terms matter on this motion: the static solve is visibly worse
    assert np.abs(static[inner][:, 2] - F[inner][:, 2]).max() > 5 * np.abs(est[inner][:, 2] - F[inner][:, 2]).max()


def test_dynamics_passive_slider_recovers_force_and_respects_the_unactuated_rail(models):
    q, qd, qdd, F = _smooth_trajectory()
    n = len(q)
    t = np.arange(n) * hr.TICK_PERIOD_S
    zdd = 5.0 * np.sin(2 * np.pi * 2.5 * t)
    q_full = np.column_stack([np.zeros(n), q])
    _, J_full = hr.foot_kinematics(models.full, models.foot_full, q_full)
    data = models.full.createData()
    rnea = np.array([pin.rnea(models.full, data, q_full[k], np.r_[0.0, qd[k]], np.r_[zdd[k], qdd[k]])
                     for k in range(n)])
    F = F.copy()
    F[:, 2] = rnea[:, 0]  # no rail force: the slider's row of tau = rnea - J^T F reads 0 = rnea_z - F_z
    tau = rnea[:, 1:] - np.einsum("nij,ni->nj", J_full[:, :, 1:], F)
    est = hr.dynamic_force_from_torques(models, q, tau, slider="passive")
    inner = slice(100, -100)
    np.testing.assert_allclose(est[inner][:, [0, 2]], F[inner][:, [0, 2]], atol=0.05)
    assert np.isnan(est[:, 1]).all()


def test_upstream_solve_has_no_gravity_and_reports_y_as_zero(models):
    q = _poses(20, seed=6)
    F = np.random.default_rng(7).uniform(-10, 10, (20, 3))
    _, J = hr.foot_kinematics(models.leg, models.foot_leg, q)
    tau = -np.einsum("nij,ni->nj", J, F)  # no gravity term, as upstream assumes
    est = hr.upstream_from_torques(models, q, tau)
    np.testing.assert_allclose(est[:, [0, 2]], F[:, [0, 2]], rtol=1e-9, atol=1e-9)
    assert np.all(est[:, 1] == 0.0)
    # with gravity in the torques, (a) and (b) differ by exactly the gravity term's force
    tau_g = tau + hr.leg_gravity_torque(models, q)
    diff = hr.upstream_from_torques(models, q, tau_g) - hr.forces_only_from_torques(models, q, tau_g)
    g_force = hr.force_from_external_torque(J, hr.leg_gravity_torque(models, q))
    np.testing.assert_allclose(diff[:, [0, 2]], g_force[:, [0, 2]], atol=1e-9)


def test_colpiv_qr_basic_solution_on_a_rank_deficient_system():
    A = np.array([[2.0, 0.0, 1.0], [0.0, 0.0, 3.0]])
    x = hr.colpiv_qr_solve(A, np.array([4.0, 6.0]))
    np.testing.assert_allclose(A @ x, [4.0, 6.0])
    assert x[1] == 0.0


def test_score_exact_values():
    rng = np.random.default_rng(8)
    truth = rng.normal(size=(200, 3))
    est = 2.0 * truth + 1.0
    est[:, 1] = np.nan
    s = hr.score(est, truth)
    assert s["x"].slope == pytest.approx(2.0) and s["x"].corr == pytest.approx(1.0)
    assert s["z"].bias == pytest.approx(truth[:, 2].mean() + 1.0)
    assert s["z"].rmse == pytest.approx(np.sqrt(np.mean((truth[:, 2] + 1.0) ** 2)))
    assert math.isnan(s["y"].rmse)
    mask = np.arange(200) < 50
    assert hr.score(est, truth, mask)["x"].n == 50


def test_first_no_contact_window_takes_the_earliest_long_run():
    contact = np.ones(1000, bool)
    contact[100:130] = False  # too short
    contact[300:500] = False
    contact[700:900] = False
    w = hr.first_no_contact_window(contact, min_len=100, guard=20)
    assert (w.start, w.stop) == (320, 480)
    assert hr.first_no_contact_window(np.ones(50, bool)) is None


def _write_log(folder, rows_by_signal):
    for name, rows in rows_by_signal.items():
        (folder / f"{hr.FILE_PREFIX}{name}.dat").write_text("\n".join("\t".join(map(str, r)) for r in rows) + "\n")
    (folder / hr.URDF_NAME).write_text((DATA / hr.URDF_NAME).read_text() if (DATA / hr.URDF_NAME).is_file() else "")


def _rows(ticks, width):
    return [[t] + [0.1 * t] * width for t in ticks]


def test_loader_reports_unmatched_duplicated_and_missing_ticks(tmp_path):
    rows = {name: _rows(range(10, 20), hr._WIDTHS[name]) for name in hr.SIGNALS}
    rows["joint_torques"] = _rows([10, 11, 12, 12, 13, 15, 16, 17, 18, 19, 20], 2)  # 12 twice, 14 missing, 20 extra
    _write_log(tmp_path, rows)
    raw = hr.load_hopper_raw(tmp_path)
    assert raw.tick.tolist() == [10, 11, 12, 13, 15, 16, 17, 18, 19]
    assert raw.duplicated_ticks == {"joint_torques": (12,)}
    assert raw.missing_ticks == {"joint_torques": (14,)}
    assert raw.unmatched_ticks["joint_torques"] == (20,)
    assert raw.unmatched_ticks["ati_force"] == (14,)
    assert "1 duplicated (12)" in raw.report()
    np.testing.assert_allclose(raw.joint_torques_nm[:, 0], 0.1 * raw.tick)
    assert raw.ati_force_n.shape == (9, 3) and raw.contact_sensor.shape == (9,)


def test_loader_refuses_a_tick_repeated_with_different_values(tmp_path):
    rows = {name: _rows(range(10, 20), hr._WIDTHS[name]) for name in hr.SIGNALS}
    rows["ati_force"] = rows["ati_force"] + [[15, 9.0, 9.0, 9.0]]
    _write_log(tmp_path, rows)
    with pytest.raises(hr.HopperDataError, match="tick 15 appears 2 times with different values"):
        hr.load_hopper_raw(tmp_path)


@needs_data
def test_real_log_joins_on_the_ticks_and_reports_the_trailing_ones(raw):
    assert len(raw) == 2991 and raw.tick[0] == 107949 and raw.tick[-1] == 110939
    assert np.all(np.diff(raw.tick) == 1)
    assert raw.unmatched_ticks["slider_positions"] == (110940, 110941, 110942, 110943, 110944)
    assert "ati_force" not in raw.unmatched_ticks and not raw.duplicated_ticks and not raw.missing_ticks
    # slider_positions are the board's knobs, not the rail: they hardly move while the leg hops
    assert raw.slider_positions.std(axis=0).max() < 0.002


@needs_data
def test_real_log_signs_ground_pushes_the_foot_up_and_the_solve_agrees(raw, models):
    contact = hr.contact_mask(raw)
    assert np.all(raw.ati_force_n[contact, 2] > 0.0)  # column 2 is vertical and the force on the foot
    est = hr.forces_only_reference(raw, models=models)
    s = hr.score(est, raw.ati_force_n, contact)
    assert s["z"].corr > 0.9 and s["z"].slope > 0.5  # the opposite torque sign would give a negative slope
    assert s["x"].corr > 0.5
    # the start-up zeroing: in flight the ATI reads zero within its noise
    window = hr.first_no_contact_window(contact)
    assert window is not None
    assert np.all(np.abs(raw.ati_force_n[window].mean(axis=0)) < 0.1)
