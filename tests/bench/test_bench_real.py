"""`wrench bench real --dataset hopper`: the project's own path against the independent reference and the ATI."""

from __future__ import annotations

import numpy as np
import pytest

from service.bench.real import TARGET_RMSE_Z_N, default_data_dir, friction_offset_features, run_hopper

DATA = default_data_dir()


@pytest.mark.skipif(not DATA.is_dir(), reason="needs ../shared/data/hopper_teststand")
def test_hopper_project_path_matches_the_independent_forces_only_solve(tmp_path):
    res = run_hopper(DATA, tmp_path)
    rows = {(r.method, r.rows): r for r in res["rows"]}
    project = rows[("project (force, tool, base)", "all")]
    reference = rows[("(a) forces-only, Pinocchio", "all")]
    assert project.z.rmse < TARGET_RMSE_Z_N
    assert abs(project.z.rmse - reference.z.rmse) <= 0.05 * reference.z.rmse
    assert project.z.corr > 0.9 and project.z.slope > 0  # the sign of the ATI and of the solve agree
    # the sideways force is never seen by two joints about y: null on every sample, with the reason, unflagged
    assert res["unobserved_fy"] == res["n"] and res["near_singular"] == 0
    assert "f_y" in res["reasons"]
    # the 6-D minimum-norm answer is worse on the vertical force than the forces-only model
    assert rows[("(c) 6-D PFEM, min-norm", "all")].z.rmse > project.z.rmse


def test_friction_offset_features_are_odd_in_velocity_except_the_offset():
    qd = np.array([[0.3, -0.2]])
    X, Xm = friction_offset_features(qd), friction_offset_features(-qd)
    np.testing.assert_allclose(X[..., :2], -Xm[..., :2])
    np.testing.assert_array_equal(X[..., 2], np.ones((1, 2)))
