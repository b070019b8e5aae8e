"""`wrench bench psm` diagnosis (issue 8): the floor, the mapping and the ideal model measure what the twin adds."""

import numpy as np
import pytest

pytest.importorskip("pinocchio")

from service.bench.psm import (  # noqa: E402
    force_base,
    nrmse_pct,
    psm_diagnosis,
    psm_recording,
    stiffness_fits,
    tool_point_force,
)
from service.estimators.residual import IdentifiedPredictor, ResidualEstimator, damped_wrench  # noqa: E402
from service.learning.train_residual import fit_identified, measured, true_tau_ext  # noqa: E402
from service.robots import get_robot  # noqa: E402

NOISE_A = 0.002
EFFECTS = f"noise(all={NOISE_A}),backlash(width_j4=0.002,torque_j4=0.001,x0_j4=0.01)"
ARGS = {"free": (1, 21), "contact": (2, 22), "palpation": (1, 23)}


@pytest.fixture(scope="module")
def case():
    robot = get_robot("psm")
    recs = {kind: psm_recording(robot, kind, EFFECTS, *a) for kind, a in ARGS.items()}
    train = psm_recording(robot, "free", EFFECTS, 1, 20)
    mapping = ResidualEstimator(robot, IdentifiedPredictor(fit_identified(robot, train), 1e-3), target="tau")
    y = measured(robot, recs["free"], "tau")
    d = psm_diagnosis(robot, EFFECTS, {"measured": y}, recs, ARGS, mapping)
    return robot, recs, mapping, d


def test_floor_is_the_removed_noise_and_backlash_adds_on_its_joint(case):
    robot, recs, _, d = case
    assert d["removed_effects"] == ["noise"] and d["removed_with_backlash"] == ["backlash", "noise"]
    t1 = d["table_I"]
    y = measured(robot, recs["free"], "tau")
    expected = 100.0 * NOISE_A * np.asarray(robot.sensing.current_to_torque) / np.ptp(y, axis=0)
    np.testing.assert_allclose(t1["floor_nrmse_pct"], expected, rtol=0.1)
    with_b = np.asarray(t1["floor_with_backlash_nrmse_pct"])
    assert with_b[3] > 1.2 * t1["floor_nrmse_pct"][3]  # joint 4's hysteresis is not in the smooth variant any more
    np.testing.assert_allclose(np.delete(with_b, 3), np.delete(t1["floor_nrmse_pct"], 3), rtol=0.05)
    # the measured torque as a "model": no error against itself, exactly the floor against the smooth torque
    m = t1["models"]["measured"]
    assert np.max(m["vs_measured"]) == 0.0
    np.testing.assert_allclose(m["vs_smooth"], t1["floor_nrmse_pct"], rtol=1e-9)
    assert np.all(np.asarray(t1["inertial_nrmse_pct"]) > 0)


def test_mapping_and_ideal_model(case):
    robot, recs, mapping, d = case
    rec = recs["contact"]
    F, _, _, _ = damped_wrench(mapping.jacobian(rec.q), true_tau_ext(robot, rec), mapping.damping,
                               mapping.singular_ratio, mapping.length_m)
    f_true = force_base(robot, rec.q, rec.wrench)
    np.testing.assert_allclose(d["table_II"]["mapping"]["nrmse_pct"], nrmse_pct(force_base(robot, rec.q, F), f_true),
                               rtol=1e-9)
    # Noise and a backlash away from the load path: the twin's own contact-free torque (same noise samples) leaves
    # exactly J^T F, so the ideal model scores the mapping alone; the smooth one adds the noise on top.
    ideal, smooth = (np.asarray(d["table_II"][k]["rmse_n"]) for k in ("ideal", "smooth"))
    np.testing.assert_allclose(ideal, d["table_II"]["mapping"]["rmse_n"], rtol=0.02)
    assert np.all(smooth > ideal)
    # a point force at the tool explains J^T F exactly: the tool-point mapping of the true tau_ext is exact
    assert np.max(d["table_II"]["mapping, tool-point force"]["rmse_n"]) < 1e-9
    np.testing.assert_allclose(tool_point_force(robot, rec.q, true_tau_ext(robot, rec)), f_true, atol=1e-9)
    fits = stiffness_fits(robot, recs["palpation"], force_base(
        robot, recs["palpation"].q, damped_wrench(mapping.jacobian(recs["palpation"].q),
                                                  true_tau_ext(robot, recs["palpation"]), mapping.damping,
                                                  mapping.singular_ratio, mapping.length_m)[0]))
    for ph, v in d["table_III"].items():
        assert v["mapping"]["avg_k"] == pytest.approx(fits[ph]["avg_pm"], rel=1e-9)
        assert v["mapping"]["mean_true_force_n"] > 0


def test_bad_kind_is_refused():
    with pytest.raises(ValueError, match="free, contact or palpation"):
        psm_recording(get_robot("psm"), "push", "", 1, 0)
