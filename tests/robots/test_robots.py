"""The shipped robot models are physically consistent and agree with the published figures they cite."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from service.physics.core import Physics
from service.robots import get_robot, list_robot_ids

ROBOTS = list_robot_ids()


@pytest.mark.parametrize("robot_id", ROBOTS)
def test_limits_are_ordered_and_positive(robot_id):
    r = get_robot(robot_id)
    assert r.dof == len(r.joint_names) == len(r.joint_types) == len(r.lower)
    assert np.all(r.lower < r.upper)
    assert np.all(r.velocity_limit > 0) and np.all(r.effort_limit > 0)
    assert len(set(r.joint_names)) == r.dof
    for kind, unit in zip(r.joint_types, r.joint_units, strict=True):
        assert unit == ("m" if kind == "prismatic" else "rad")


@pytest.mark.parametrize("robot_id", ROBOTS)
def test_every_link_inertia_is_physically_realisable(robot_id):
    """m > 0; the rotational inertia about the CoM is positive definite and obeys the triangle inequality."""
    model = get_robot(robot_id).model
    for inertia in list(model.inertias)[1:]:
        assert inertia.mass > 0
        eig = np.linalg.eigvalsh(np.asarray(inertia.inertia))
        assert np.all(eig > 0), eig
        a, b, c = np.sort(eig)
        assert a + b >= c * (1 - 1e-6), (a, b, c)


@pytest.mark.parametrize("robot_id", ROBOTS)
def test_mass_matrix_is_symmetric_positive_definite(robot_id):
    r = get_robot(robot_id)
    ph = Physics(r)
    q = r.random_configurations(20, np.random.default_rng(1))
    m = ph.mass_matrix(q)
    np.testing.assert_allclose(m, np.swapaxes(m, 1, 2), atol=1e-10)
    assert np.all(np.linalg.eigvalsh(m) > 0)


@pytest.mark.parametrize("robot_id", ROBOTS)
def test_random_configurations_respect_limits_and_margin(robot_id):
    r = get_robot(robot_id)
    q = r.random_configurations(500, np.random.default_rng(2), margin=0.1)
    span = r.upper - r.lower
    assert np.all(q >= r.lower + 0.1 * span) and np.all(q <= r.upper - 0.1 * span)
    assert np.all(r.check_within_limits(q))
    bad = q[:1].copy()
    bad[0, 0] = r.upper[0] + 0.5
    assert not r.check_within_limits(bad)[0]


@pytest.mark.parametrize("robot_id", [r for r in ROBOTS if get_robot(r).sensing_mode == "motor_current"])
def test_motor_current_robots_convert_current_to_torque(robot_id):
    s = get_robot(robot_id).sensing
    k = s.current_to_torque
    assert k.shape == (get_robot(robot_id).dof,) and np.all(k > 0)
    np.testing.assert_allclose(k, s.torque_constant * s.gear_ratio)


def test_fingerprint_is_stable_and_tracks_the_description():
    a, b = get_robot("iiwa7"), get_robot("iiwa7")
    assert a.fingerprint() == b.fingerprint()
    assert a.fingerprint() != get_robot("iiwa14").fingerprint()


@pytest.mark.parametrize("robot_id, height_m", [
    ("iiwa7", 0.34 + 0.40 + 0.40 + 0.126),   # KUKA iiwa 7 R800 datasheet lengths (iiwa7.yaml source)
    ("iiwa14", 0.36 + 0.42 + 0.40 + 0.126),  # KUKA iiwa 14 R820 datasheet lengths (iiwa14.yaml source)
])
def test_kuka_flange_height_at_the_straight_pose(robot_id, height_m):
    ph = Physics(get_robot(robot_id))
    frames = ph.joint_frames(np.zeros((1, 7)))
    np.testing.assert_allclose(frames[0, -1, :3, 3], [0.0, 0.0, height_m], atol=1e-12)


def test_iiwa7_mass_matches_the_datasheet():
    """Moving links + the 4.856 kg base link (not part of the model: it never moves) = 23.9 kg (KUKA datasheet)."""
    assert get_robot("iiwa7").total_mass_kg + 4.856 == pytest.approx(23.9, abs=0.01)


def test_inertial_parameters_are_pinocchios_dynamic_parameters():
    r = get_robot("psm")
    p = r.inertial_parameters()
    ref = np.concatenate([r.model.inertias[i].toDynamicParameters() for i in range(1, r.model.njoints)])
    np.testing.assert_allclose(p, ref)
    assert p.shape == (10 * r.dof,) and p[0] == pytest.approx(pin.Inertia(r.model.inertias[1]).mass)
