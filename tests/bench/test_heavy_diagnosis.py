"""`wrench bench heavy` diagnosis (issue 8): the floor and the ideal model measure what the twin adds, no more."""

import numpy as np
import pytest

pytest.importorskip("pinocchio")

from service.bench.heavy import contact_rows, free_motion_diagnosis, heavy_recording  # noqa: E402
from service.estimators.residual import IdentifiedPredictor  # noqa: E402
from service.learning.train_residual import fit_identified  # noqa: E402
from service.robots import get_robot  # noqa: E402


@pytest.fixture(scope="module")
def diagnosis():
    robot = get_robot("heavy6")
    effects = "noise(j1=0.05,j4=0.02)"  # white current noise only: nothing the contact load changes
    train = heavy_recording(robot, effects, 1, 0, 10)
    ident = fit_identified(robot, train)
    test = heavy_recording(robot, effects, 1, 2, 11)
    val = heavy_recording(robot, effects, 1, 2, 12)
    pred = {"identified": IdentifiedPredictor(ident, 0.02)}
    return robot, test, free_motion_diagnosis(robot, effects, pred, test, (1, 2, 11), val, (1, 2, 12))


def test_floor_is_the_removed_noise(diagnosis):
    _, _, d = diagnosis
    assert d["removed_effects"] == ["noise"]
    floor = np.asarray(d["floor_rmse_A"])
    assert floor[0] == pytest.approx(0.05, rel=0.1) and floor[3] == pytest.approx(0.02, rel=0.1)
    assert np.all(floor[[1, 2, 4, 5]] < 1e-9)
    # the identified model of an ideal arm predicts the smooth current closely, the measured one only to the floor
    fm = d["free_motion_rmse_A"]["identified"]
    assert fm["vs_measured"][0] == pytest.approx(floor[0], rel=0.1)
    assert fm["vs_smooth"][0] < 0.2 * floor[0]


def test_ideal_model_without_load_effects_leaves_only_the_mapping(diagnosis):
    robot, test, d = diagnosis
    # No load-dependent effect: the twin's own free-motion current (same noise samples) gives tau_ext = J^T F exactly.
    assert np.max(d["ideal"]["tau_mae"]) < 1e-6
    from service.estimators.residual import damped_wrench
    from service.learning.train_residual import true_tau_ext
    from service.physics.core import Physics

    rows = contact_rows(test)
    F, _, _, _ = damped_wrench(Physics(robot).jacobian(test.q[rows]), true_tau_ext(robot, test, rows))
    payload = np.asarray(test.extra["x_payload_kg"])[rows]
    truth = np.asarray(test.wrench)[rows]
    for m, v in d["ideal"]["wrench_avg"].items():
        sel = payload == float(m)
        assert v == pytest.approx(float(np.mean(np.abs(F[sel] - truth[sel]))), rel=1e-6)
