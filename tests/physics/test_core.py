"""Physical properties of the kinematics/dynamics core, on every shipped robot and a hand-checkable test arm."""

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from service.errors import JointCountMismatch, NonFiniteInput, ShapeError
from service.physics.core import STANDARD_GRAVITY, Physics, transform_wrench
from service.robots import get_robot, list_robot_ids
from service.robots.build import build_robot, load_description
from service.robots.description import FrameEntry

TEST_ARM = str(Path(__file__).parent.parent / "data" / "rpr_arm.yaml")
ROBOTS = list_robot_ids() + [TEST_ARM]


def _poses(robot, n=6, seed=0):
    return robot.random_configurations(n, np.random.default_rng(seed), margin=0.02)


@pytest.mark.parametrize("robot_id", ROBOTS)
def test_jt_f_equals_rnea_difference(robot_id):
    """J^T F (tool frame, local axes) equals rnea(q, 0, 0) - rnea(q, 0, 0, F at the tool)."""
    robot = get_robot(robot_id)
    phys = Physics(robot)
    rng = np.random.default_rng(1)
    q = _poses(robot)
    F = rng.uniform(-20, 20, size=(len(q), 6))
    tau_free = phys.rnea(q)
    tau_loaded = phys.rnea(q, wrench=F, frame="tool")
    np.testing.assert_allclose(phys.external_torque(q, F, "tool"), tau_free - tau_loaded, atol=1e-9)
    # The same wrench expressed in base axes through the base-frame Jacobian gives the same torques.
    R = phys.frame_pose(q, "tool")[:, :3, :3]
    F_base = np.concatenate([np.einsum("nij,nj->ni", R, F[:, :3]), np.einsum("nij,nj->ni", R, F[:, 3:])], axis=1)
    np.testing.assert_allclose(phys.external_torque(q, F_base, "tool", "base"), tau_free - tau_loaded, atol=1e-9)


@pytest.mark.parametrize("robot_id", ROBOTS)
def test_gravity_is_gradient_of_potential_energy(robot_id):
    robot = get_robot(robot_id)
    phys = Physics(robot)
    q = _poses(robot, n=3, seed=2)
    g = np.array([1.5, -2.0, -9.3])
    tau_g = phys.gravity_torque(q, g)
    h = 1e-6
    for k in range(robot.dof):
        dq = np.zeros(robot.dof)
        dq[k] = h
        grad = (phys.potential_energy(q + dq, g) - phys.potential_energy(q - dq, g)) / (2 * h)
        np.testing.assert_allclose(tau_g[:, k], grad, atol=1e-5 * max(1.0, np.abs(tau_g).max()))


@pytest.mark.parametrize("robot_id", ROBOTS)
def test_rotated_gravity_equals_rotated_base(robot_id, tmp_path):
    """A base mounted with rotation R under world gravity g_w == the level robot under gravity R^T g_w."""
    robot = get_robot(robot_id)
    rpy = (0.4, -1.1, 2.0)
    desc = robot.description.model_copy(update={"base": FrameEntry(rpy=rpy)})
    path = Path(TEST_ARM).parent if robot.description.convention != "urdf" else Path(".")
    if desc.convention == "urdf":
        pytest.skip("URDF robots take their base pose from the URDF")
    tilted = build_robot(desc, path)
    R = pin.rpy.rpyToMatrix(*rpy)
    q = _poses(robot, n=4, seed=3)
    tau_tilted = Physics(tilted).gravity_torque(q, STANDARD_GRAVITY)
    tau_level = Physics(robot).gravity_torque(q, R.T @ STANDARD_GRAVITY)
    np.testing.assert_allclose(tau_tilted, tau_level, atol=1e-9)


@pytest.mark.parametrize("robot_id", ROBOTS)
@pytest.mark.parametrize("frame", ["flange", "tool"])
def test_jacobian_matches_finite_differences(robot_id, frame):
    robot = get_robot(robot_id)
    phys = Physics(robot)
    q = _poses(robot, n=3, seed=4)
    J_base = phys.jacobian(q, frame, "base")
    J_local = phys.jacobian(q, frame, "local")
    h = 1e-6
    for k in range(robot.dof):
        dq = np.zeros(robot.dof)
        dq[k] = h
        Tp, Tm = phys.frame_pose(q + dq, frame), phys.frame_pose(q - dq, frame)
        v = (Tp[:, :3, 3] - Tm[:, :3, 3]) / (2 * h)
        np.testing.assert_allclose(J_base[:, :3, k], v, atol=1e-6)
        for i in range(len(q)):
            dR = Tp[i, :3, :3] @ Tm[i, :3, :3].T
            w = pin.log3(dR) / (2 * h)
            np.testing.assert_allclose(J_base[i, 3:, k], w, atol=1e-6)
    # Local and base Jacobians differ by the frame rotation only.
    R = phys.frame_pose(q, frame)[:, :3, :3]
    np.testing.assert_allclose(np.einsum("nij,njk->nik", R, J_local[:, :3]), J_base[:, :3], atol=1e-12)


@pytest.mark.parametrize("robot_id", ROBOTS)
def test_regressor_times_parameters_is_rnea(robot_id):
    robot = get_robot(robot_id)
    phys = Physics(robot)
    rng = np.random.default_rng(5)
    q = _poses(robot, n=4, seed=5)
    qd, qdd = rng.normal(size=q.shape), rng.normal(size=q.shape)
    g = np.array([0.3, 0.2, -9.7])
    Y = phys.regressor(q, qd, qdd, g)
    armature = np.asarray(robot.model.armature)
    tau = phys.rnea(q, qd, qdd, g)
    np.testing.assert_allclose(Y @ robot.inertial_parameters() + armature * qdd, tau, atol=1e-8)


def test_test_arm_gravity_by_hand(test_arm_path):
    """g_j(q) = -z_j · sum_{i>=j} (c_i - p_j) x m_i g for revolute j, -z_j · sum_{i>=j} m_i g for prismatic j."""
    robot = get_robot(test_arm_path)
    phys = Physics(robot)
    q = np.array([[0.3, 0.25, -0.4]])
    frames = phys.joint_frames(q)[0]
    masses = [robot.model.inertias[j].mass for j in (1, 2, 3)]
    assert masses == [2.0, 1.0, 0.5]
    coms = [frames[j - 1, :3, :3] @ robot.model.inertias[j].lever + frames[j - 1, :3, 3] for j in (1, 2, 3)]
    for g in (STANDARD_GRAVITY, np.array([0.0, -9.81, 0.0]), np.array([3.0, 1.0, -8.0])):
        expected = np.zeros(3)
        for j in range(3):
            z, p = frames[j, :3, 2], frames[j, :3, 3]
            for i in range(j, 3):
                if robot.joint_types[j] == "revolute":
                    expected[j] -= z @ np.cross(coms[i] - p, masses[i] * g)
                else:
                    expected[j] -= z @ (masses[i] * g)
        np.testing.assert_allclose(phys.gravity_torque(q, g)[0], expected, atol=1e-12)
    # Level base: joint 1 is vertical (no gravity load) and the slide (vertical too) carries 1.5 kg.
    np.testing.assert_allclose(phys.gravity_torque(q)[0, :2], [0.0, 1.5 * 9.80665], atol=1e-12)


def test_prismatic_joint_moves_the_tool_along_its_axis(test_arm_path):
    robot = get_robot(test_arm_path)
    phys = Physics(robot)
    assert robot.joint_types == ("revolute", "prismatic", "revolute")
    q = np.array([[0.2, 0.3, 0.1]])
    dq = np.array([[0.0, 0.1, 0.0]])
    p0 = phys.frame_pose(q, "tool")[0, :3, 3]
    p1 = phys.frame_pose(q + dq, "tool")[0, :3, 3]
    axis = phys.joint_frames(q)[0, 1, :3, 2]
    np.testing.assert_allclose(p1 - p0, 0.1 * axis, atol=1e-12)
    J = phys.jacobian(q, "tool", "base")[0]
    np.testing.assert_allclose(J[:3, 1], axis, atol=1e-12)
    np.testing.assert_allclose(J[3:, 1], 0.0, atol=1e-12)


def test_condition_number_and_manipulability(test_arm_path):
    robot = get_robot("iiwa7") if "iiwa7" in list_robot_ids() else get_robot(test_arm_path)
    phys = Physics(robot)
    q = _poses(robot, n=5)
    kappa = phys.condition_number(q)
    assert np.all(kappa >= 1.0)
    w = phys.manipulability(q)
    J = phys.jacobian(q, "flange", "base")
    JJt = J @ np.transpose(J, (0, 2, 1)) if robot.dof >= 6 else np.transpose(J, (0, 2, 1)) @ J
    np.testing.assert_allclose(w, np.sqrt(np.linalg.det(JJt)), rtol=1e-8)


def test_reach_is_shoulder_to_wrist_distance(test_arm_path):
    robot = get_robot(test_arm_path)
    phys = Physics(robot)
    q = _poses(robot, n=3)
    frames = phys.joint_frames(q)
    s, w = robot.reach_joints
    np.testing.assert_allclose(phys.reach(q), np.linalg.norm(frames[:, w - 1, :3, 3] - frames[:, s - 1, :3, 3], axis=1))


def test_transform_wrench_moves_force_lever():
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 0.1]
    out = transform_wrench(np.array([[1.0, 0, 0, 0, 0, 0]]), T)
    np.testing.assert_allclose(out, [[1.0, 0, 0, 0, 0.1, 0]])


def test_bad_inputs_name_the_problem(test_arm_path):
    phys = Physics(get_robot(test_arm_path))
    with pytest.raises(JointCountMismatch, match="expected 3 joint values, got 4"):
        phys.gravity_torque(np.zeros((2, 4)))
    with pytest.raises(NonFiniteInput, match="q contains NaN or Inf \\(first at sample 1\\)"):
        phys.gravity_torque(np.array([[0, 0.2, 0], [np.nan, 0.2, 0]]))
    with pytest.raises(ShapeError, match="gravity: expected shape"):
        phys.gravity_torque(np.zeros((2, 3)), np.zeros((3, 3)))
    with pytest.raises(ShapeError, match="wrench"):
        phys.external_torque(np.zeros((2, 3)), np.zeros((2, 5)))


def test_description_is_loaded_and_validated(test_arm_path, tmp_path):
    desc = load_description(test_arm_path)
    assert desc.id == "rpr_arm"
    bad = tmp_path / "bad.yaml"
    bad.write_text(test_arm_path.read_text().replace("lower: 0.1, upper: 0.6", "lower: 0.7, upper: 0.6"))
    from service.errors import RobotDescriptionError

    with pytest.raises(RobotDescriptionError, match="lower limit 0.7 must be below upper 0.6"):
        load_description(bad)


@pytest.mark.parametrize("robot_id", ["iiwa7", "heavy6", TEST_ARM])
def test_one_pass_and_unchecked_variants_give_the_same_numbers(robot_id):
    """gravity_and_jacobian / gravity_jacobian_pose / checked=False equal the separate, validated calls bit for bit,
    with a gravity vector constant over the batch (set once) and one that varies per sample."""
    robot = get_robot(robot_id)
    phys = Physics(robot)
    rng = np.random.default_rng(9)
    q = _poses(robot, 12, 3)
    g_var = rng.normal(size=(12, 3)) * 5.0
    g_const = np.broadcast_to(np.array([1.0, -2.0, -9.0]), (12, 3))
    for g in (g_var, g_const, np.tile(STANDARD_GRAVITY, (12, 1))):
        tau_g = np.stack([phys.gravity_torque(q[i], g[i])[0] for i in range(12)])  # one sample at a time
        J = phys.jacobian(q, "flange", "local")
        T = phys.frame_pose(q, "flange")
        assert np.array_equal(phys.gravity_torque(q, g), tau_g)
        assert np.array_equal(phys.gravity_torque(q, g, checked=False), tau_g)
        a, b = phys.gravity_and_jacobian(q, g, checked=False)
        assert np.array_equal(a, tau_g) and np.array_equal(b, J)
        a, b, c = phys.gravity_jacobian_pose(q, g)
        assert np.array_equal(a, tau_g) and np.array_equal(b, J) and np.array_equal(c, T)
        assert np.array_equal(phys.jacobian(q, checked=False), J)
        assert np.array_equal(phys.joint_frames(q, checked=False), phys.joint_frames(q))
    # The model's gravity follows every call (no stale vector after a varying batch).
    phys.gravity_torque(q, g_var)
    np.testing.assert_array_equal(phys.gravity_torque(q[:1]), phys.gravity_torque(q[:1], STANDARD_GRAVITY))
    assert phys.gravity_torque(np.zeros((0, robot.dof))).shape == (0, robot.dof)
