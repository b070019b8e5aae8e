"""Contact models: physical properties of the solve J_c^T F_c = tau_ext and the observability report."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from service.estimators.base import JointInputs
from service.estimators.contact import ContactModelError, ContactSolver, ContactSpec, ContactStage
from service.estimators.jacobian import JacobianEstimator
from service.physics.core import Physics
from service.robots import get_robot

DATA = Path(__file__).resolve().parents[1] / "data"
HOPPER = Path(__file__).resolve().parents[3] / "shared" / "data" / "hopper_teststand"


@pytest.fixture(scope="module")
def planar():
    return get_robot(DATA / "planar2.yaml")


def _poses(robot, n, seed=0):
    return robot.random_configurations(n, np.random.default_rng(seed), margin=0.1)


@pytest.mark.parametrize("robot_id", ["ur5", "heavy6", "iiwa7"])
def test_a_pure_force_gives_the_same_force_under_force_and_wrench(robot_id):
    """An arm with 6 joints or more pressed by a pure force at the tool: both models recover it, no moment."""
    robot = get_robot(robot_id)
    q = _poses(robot, 40)
    rng = np.random.default_rng(1)
    f_tool = rng.normal(scale=30.0, size=(40, 3))
    J_tool = Physics(robot).jacobian(q, "tool", "local")
    tau_ext = np.einsum("nij,ni->nj", J_tool[:, :3], f_tool)  # tau_ext = J_v^T f
    as_wrench = ContactSolver(robot, ContactSpec("wrench", "tool", axes="tool")).solve(q, tau_ext)
    as_force = ContactSolver(robot, ContactSpec("force", "tool", axes="tool")).solve(q, tau_ext)
    assert as_wrench.observable.all() and as_force.observable.all()
    np.testing.assert_allclose(as_force.values, f_tool, atol=1e-8)
    np.testing.assert_allclose(as_wrench.values[:, :3], as_force.values, atol=1e-8)
    np.testing.assert_allclose(as_wrench.values[:, 3:], 0.0, atol=1e-8)


def test_the_planar_leg_returns_null_with_the_reason(planar):
    """Two joints about z: a force along z is never seen; f_x, f_y are exact and the answer says why f_z is null."""
    q = _poses(planar, 30)
    f_base = np.random.default_rng(2).normal(scale=10.0, size=(30, 3))
    J = Physics(planar).jacobian(q, "tool", "base")
    tau_ext = np.einsum("nij,ni->nj", J[:, :3], f_base)
    ans = ContactSolver(planar, ContactSpec("force", "tool", axes="base")).solve(q, tau_ext)
    assert ans.components == ("f_x", "f_y", "f_z")
    assert ans.observable[:, :2].all() and not ans.observable[:, 2].any()
    np.testing.assert_allclose(ans.values[:, :2], f_base[:, :2], atol=1e-9)
    assert np.isnan(ans.values[:, 2]).all()
    assert (ans.rank == 2).all()
    reasons = ans.unobservable_reasons(0)
    assert list(reasons) == ["f_z"] and "2 independent combinations of the 3 force components" in reasons["f_z"]
    report = ans.observability(0)
    assert report["noise_gain"][2] is None and report["noise_gain"][0] > 0
    # a structural null is the model, not a singularity: not flagged
    assert not ans.near_singular.any()
    # a 6-D wrench on two joints determines no single component: all null, never a minimum-norm guess
    w = ContactSolver(planar, ContactSpec("wrench", "tool", axes="base")).solve(q, tau_ext)
    assert not w.observable[:, [2, 3, 4]].any() and np.isnan(w.values[:, [2, 3, 4]]).all()


def test_default_contact_model_is_determined(planar):
    assert ContactSpec.default_for(get_robot("iiwa7")) == ContactSpec()
    assert ContactSpec.default_for(planar).model == "force"


def test_axes_rotate_the_components_only():
    robot = get_robot("iiwa7")
    q = _poses(robot, 10)
    f = np.random.default_rng(3).normal(scale=5.0, size=(10, 3))
    J = Physics(robot).jacobian(q, "tool", "local")
    tau_ext = np.einsum("nij,ni->nj", J[:, :3], f)
    world = ContactSolver(robot, ContactSpec("force", "tool", axes="world")).solve(q, tau_ext).values
    flange = ContactSolver(robot, ContactSpec("force", "tool", axes="flange")).solve(q, tau_ext).values
    R_tool = Physics(robot).frame_pose(q, "tool")[:, :3, :3]
    R_flange = Physics(robot).frame_pose(q, "flange")[:, :3, :3]
    np.testing.assert_allclose(world, np.einsum("nij,nj->ni", R_tool, f), atol=1e-9)
    np.testing.assert_allclose(flange, np.einsum("nji,nj->ni", R_flange, world), atol=1e-9)


def test_force_on_link_jacobian_matches_finite_differences():
    """The contact point on a link moves as the finite difference of its forward kinematics says."""
    robot = get_robot("iiwa7")
    link = "link_4"
    offset = (0.02, -0.05, 0.08)
    solver = ContactSolver(robot, ContactSpec("force_on_link", link, offset, axes="world"))
    model = robot.model
    data = model.createData()
    fid = model.getFrameId(link)
    q = _poses(robot, 3)
    for qi in q:
        J = solver.jacobian(qi[None])[0]

        def point(x):
            pin.framesForwardKinematics(model, data, x)
            return data.oMf[fid].act(np.asarray(offset))

        h = 1e-6
        fd = np.stack([(point(qi + h * e) - point(qi - h * e)) / (2 * h) for e in np.eye(robot.dof)], axis=1)
        np.testing.assert_allclose(J, fd, atol=1e-7)


def test_a_stretched_arm_is_flagged_by_noise_gain_not_by_a_ratio():
    robot = get_robot("iiwa7")
    solver = ContactSolver(robot, ContactSpec())
    stretched = solver.solve(np.zeros((1, 7)), np.ones((1, 7)))
    assert stretched.near_singular[0] and stretched.rank[0] < 6
    bent = np.array([[0.3, 0.7, -0.4, -1.4, 0.5, 1.0, 0.2]])
    ans = solver.solve(bent, np.ones((1, 7)))
    assert not ans.near_singular[0]
    assert ans.weakest_gain[0] < solver.max_noise_gain
    # The estimator flags by the same rule: its own answers and the contact stage agree on every pose.
    est = JacobianEstimator(robot)
    q = np.vstack([np.zeros((1, 7)), bent, _poses(robot, 50)])
    inputs = JointInputs.build(robot, q, tau=np.zeros_like(q))
    flags = est.estimate(inputs).flags & 1
    stage = solver.solve(q, np.zeros_like(q)).near_singular
    np.testing.assert_array_equal(flags.astype(bool), stage)


def test_joint_torque_model_is_tau_ext():
    robot = get_robot("iiwa7")
    tau = np.arange(14.0).reshape(2, 7)
    ans = ContactSolver(robot, ContactSpec("joint_torque")).solve(_poses(robot, 2), tau)
    np.testing.assert_array_equal(ans.values, tau)
    assert ans.components[0] == "tau_1" and ans.observable.all()


def test_native_wrench_passes_the_estimate_through():
    robot = get_robot("iiwa7")
    q = _poses(robot, 5)
    est = JacobianEstimator(robot).estimate(JointInputs.build(robot, q, tau=np.ones((5, 7))))
    ans = ContactStage(robot).answer(est, q)
    np.testing.assert_array_equal(ans.values, est.wrench)


@pytest.mark.parametrize("value, what", [
    ("push", "contact model: 'push' is not one of wrench, force, force_on_link, joint_torque"),
    ({"model": "force", "axes": "elbow"}, "contact axes: 'elbow' is not one of flange, tool, base, world"),
    ({"model": "force_on_link"}, "contact contact.point: force_on_link needs the link name in 'point'"),
    ({"model": "force", "colour": 1}, "contact contact.colour: unknown field; known: model, point, offset_m, axes"),
    ({"model": "force", "offset_m": [0, 0]}, "contact contact.offset_m: expected 3 numbers (m, in the point frame)"),
])
def test_bad_contact_specs_are_refused_by_name(value, what):
    with pytest.raises(ContactModelError) as err:
        ContactSpec.parse(value, ContactSpec())
    assert str(err.value) == what


def test_unknown_link_names_the_links():
    with pytest.raises(ContactModelError, match="'forearm' is not a link of robot iiwa7"):
        ContactSolver(get_robot("iiwa7"), ContactSpec("force_on_link", "forearm"))


@pytest.mark.skipif(not HOPPER.exists(), reason="needs ../shared/data/hopper_teststand")
def test_hopper_leg_forces_only(tmp_path):
    """The real 2-joint leg: f_x, f_z answered, f_y (along both joint axes) null and not flagged."""
    import shutil

    shutil.copy(HOPPER / "teststand.urdf", tmp_path / "teststand.urdf")
    (tmp_path / "teststand.yaml").write_text(
        "convention: urdf\nurdf: teststand.urdf\nurdf_joints: [HFE, KFE]\nurdf_lock: {joint_z: 0.0}\n"
        "flange_parent: contact\nsensing: {mode: joint_torque}\n")
    leg = get_robot(tmp_path / "teststand.urdf")
    q = np.array([[0.8, -1.6], [1.0, -2.1]])
    ans = ContactStage(leg).solver().solve(q, np.array([[0.1, 0.3], [-0.2, 0.4]]))
    assert ans.spec.model == "force" and list(ans.unobservable_reasons(0)) == ["f_y"]
    assert not ans.near_singular.any()
