"""Gravity models: the seed-000 point-mass fit, the regressor identification and the nominal model."""

import numpy as np
import pytest

from service.estimators.gravity import (
    NominalGravity,
    PointMassGravity,
    RegressorGravity,
    gravity_model_from_dict,
)
from service.physics.core import Physics
from service.robots import get_robot
from service.robots.build import build_robot
from service.robots.description import LinkInertia


def _point_mass_arm(test_arm_path, masses):
    """The RPR test arm with each link a point mass at the origin of the next joint (DH frame {i} origin)."""
    base = get_robot(test_arm_path)
    joints = [j.model_copy(update={"link": LinkInertia(mass=m, com=(0.0, 0.0, 0.0))})
              for j, m in zip(base.description.joints, masses, strict=True)]
    return build_robot(base.description.model_copy(update={"joints": joints}), test_arm_path.parent)


def _random_gravity(n, rng):
    g = rng.normal(size=(n, 3))
    return 9.81 * g / np.linalg.norm(g, axis=1, keepdims=True)


def test_point_mass_fit_recovers_known_masses(test_arm_path):
    masses = [1.7, 0.9, 0.4]
    robot = _point_mass_arm(test_arm_path, masses)
    rng = np.random.default_rng(0)
    q = robot.random_configurations(200, rng)
    g = _random_gravity(200, rng)
    tau = Physics(robot).gravity_torque(q, g)
    model = PointMassGravity(robot)
    info = model.fit(q, tau, g)
    assert info.rank == 3
    np.testing.assert_allclose(model.weights_kg, masses, atol=1e-9)
    q2 = robot.random_configurations(20, rng)
    g2 = _random_gravity(20, rng)
    np.testing.assert_allclose(model.predict(q2, g2), Physics(robot).gravity_torque(q2, g2), atol=1e-9)


def test_point_masses_on_the_iiwa_leave_coincident_masses_unidentifiable():
    """iiwa joints 2/3, 4/5 and 6/7 share origins: only one mass of each pair (and the flange one) can be fitted."""
    robot = get_robot("iiwa7")
    rng = np.random.default_rng(1)
    q = robot.random_configurations(300, rng)
    g = _random_gravity(300, rng)
    tau = Physics(robot).gravity_torque(q, g)
    model = PointMassGravity(robot)
    info = model.fit(q, tau, g)
    # Seed 000 §3.1 found exactly w_3, w_5, w_7 non-zero (elbow, wrist, flange): the same holds here.
    np.testing.assert_array_equal(info.identifiable, [False, False, True, False, True, False, True])
    assert info.rank == 3
    np.testing.assert_array_equal(model.weights_kg[~info.identifiable], 0.0)
    assert np.all(model.weights_kg[info.identifiable] > 0)
    # The real links' CoMs are not at joint origins; joint 5 is served worst (seed 000: only w_7 reaches it).
    relative = info.residual_rms / np.sqrt(np.mean(tau**2, axis=0))
    assert np.all(relative[:4] < 0.05)
    assert np.argmax(relative[:6]) == 4


def test_regressor_identification_is_exact_on_rigid_body_data():
    robot = get_robot("iiwa7")
    rng = np.random.default_rng(2)
    q = robot.random_configurations(150, rng)
    g = _random_gravity(150, rng)
    tau = Physics(robot).gravity_torque(q, g)
    model = RegressorGravity(robot, np.zeros_like(robot.inertial_parameters()))
    model.fit(q, tau, g)
    q2 = robot.random_configurations(10, rng)
    np.testing.assert_allclose(model.predict(q2), NominalGravity(robot).predict(q2), atol=1e-8)


@pytest.mark.parametrize("kind", ["nominal", "point_masses", "regressor"])
def test_gravity_model_round_trips_through_its_dict(kind):
    robot = get_robot("iiwa7")
    model = {"nominal": NominalGravity, "point_masses": PointMassGravity, "regressor": RegressorGravity}[kind](robot)
    if kind == "point_masses":
        model.weights_kg = np.arange(7.0)
    back = gravity_model_from_dict(robot, model.to_dict())
    q = robot.random_configurations(3, np.random.default_rng(3))
    np.testing.assert_array_equal(back.predict(q), model.predict(q))


def test_cross3_is_np_cross_bit_for_bit():
    from service.estimators.gravity import cross3

    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(50, 7, 3)), rng.normal(size=(50, 7, 3))
    assert np.array_equal(cross3(a, b), np.cross(a, b))
    assert np.array_equal(cross3(a[:, 0], b[0, 0]), np.cross(a[:, 0], b[0, 0]))


@pytest.mark.parametrize("robot_id", ["iiwa7", "rpr"])
def test_point_mass_predict_is_the_regressor_model(robot_id, test_arm_path):
    """predict evaluates eq. 21 without building A(q, g): the same torques as A w, batch or one sample."""
    robot = get_robot(test_arm_path if robot_id == "rpr" else robot_id)
    rng = np.random.default_rng(4)
    w = rng.uniform(0.2, 4.0, robot.dof)
    model = PointMassGravity(robot, w)
    q = robot.random_configurations(20, rng)
    g = _random_gravity(20, rng)
    tau = model.predict(q, g)
    np.testing.assert_allclose(tau, model.regressor(q, g) @ w, atol=1e-10)
    assert np.array_equal(model.predict_unchecked(q, g), tau)
    assert np.array_equal(np.concatenate([model.predict(q[i], g[i]) for i in range(20)]), tau)
    assert np.array_equal(NominalGravity(robot).predict_unchecked(q, g), NominalGravity(robot).predict(q, g))
