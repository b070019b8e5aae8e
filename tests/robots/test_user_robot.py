"""A user's own URDF robot without Python: sidecar defaults, `wrench robot init/show`, identity, limit overrides,
placeholder limits, and recordings matched to the robot by identity.

Fixtures: tests/data/arm3.urdf (3 revolute joints, real-looking limits) and, where ../shared/data is present, the
hopper test stand's URDF (copied into tmp_path, never into the repository).
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from service.cli import app
from service.errors import RecordingError, RobotDescriptionError
from service.recordings import load_recording, save_recording
from service.robots import get_robot, same_robot
from service.robots.sidecar import DEFAULT_TORQUE_RELATIVE_ERROR, DEFAULT_TORQUE_RESOLUTION_PER_RANGE

DATA = Path(__file__).resolve().parents[1] / "data"
ARM3 = DATA / "arm3.urdf"
HOPPER = Path(__file__).resolve().parents[3] / "shared" / "data" / "hopper_teststand" / "teststand.urdf"
needs_hopper = pytest.mark.skipif(not HOPPER.is_file(), reason=f"hopper URDF not under {HOPPER.parent}")
runner = CliRunner()

#: arm3.urdf's limits, joint by joint (yaw, shoulder, elbow).
ARM3_EFFORT = [60.0, 60.0, 25.0]
ARM3_VELOCITY = [2.0, 2.0, 3.0]
MINIMAL = "convention: urdf\nurdf: arm3.urdf\nflange_parent: flange_link\nsensing: {mode: joint_torque}\n"


@pytest.fixture()
def arm(tmp_path: Path) -> Path:
    """arm3.urdf with the four-line minimal sidecar beside it; returns the URDF path."""
    urdf = tmp_path / "arm3.urdf"
    shutil.copy(ARM3, urdf)
    (tmp_path / "arm3.yaml").write_text(MINIMAL)
    return urdf


def test_minimal_sidecar_loads_with_every_other_field_defaulted(arm):
    r = get_robot(arm)
    assert (r.id, r.name, r.dof, r.joint_names) == ("arm3", "arm3", 3, ("yaw", "shoulder", "elbow"))
    assert r.reach_joints == (1, 3)
    np.testing.assert_array_equal(r.sensing.torque_range, ARM3_EFFORT)
    np.testing.assert_allclose(r.sensing.torque_resolution, np.array(ARM3_EFFORT) * DEFAULT_TORQUE_RESOLUTION_PER_RANGE)
    np.testing.assert_array_equal(r.sensing.relative_error, [DEFAULT_TORQUE_RELATIVE_ERROR] * 3)
    assert {"id", "name", "source", "reach", "urdf_joints", "sensing.torque_sensors.range",
            "sensing.torque_sensors.resolution", "sensing.torque_sensors.relative_error"} <= set(r.defaults)
    assert "flange_parent" not in r.defaults and "sensing.mode" not in r.defaults
    assert r.description.source == f"URDF arm3.urdf (sha256 {hashlib.sha256(arm.read_bytes()).hexdigest()})"
    assert r.warnings == ()
    # The flange is flange_link, 0.3 m beyond the elbow along its z: at q = 0 the arm is straight up.
    from service.physics.core import Physics

    pose = Physics(r).frame_pose(np.zeros((1, 3)), "flange")[0]
    np.testing.assert_allclose(pose[:3, 3], [0.0, 0.0, 0.1 + 0.2 + 0.4 + 0.3], atol=1e-12)


@pytest.mark.parametrize("field, hint", [
    ("convention", "add `convention: urdf`"),
    ("urdf", "add `urdf: FILE.urdf`"),
    ("flange_parent", "add `flange_parent: LINK`"),
    ("sensing", "add `sensing: {mode: joint_torque}`"),
])
def test_a_missing_required_field_is_named_with_what_to_put_there(arm, field, hint):
    raw = yaml.safe_load(MINIMAL)
    del raw[field]
    sidecar = arm.with_suffix(".yaml")
    sidecar.write_text(yaml.safe_dump(raw))
    name = "sensing.mode" if field == "sensing" else field
    with pytest.raises(RobotDescriptionError, match=f"missing required field {name} ") as err:
        get_robot(sidecar)
    assert hint in str(err.value)


def test_motor_current_sidecar_needs_the_torque_constants_and_defaults_the_current_range(arm):
    sidecar = arm.with_suffix(".yaml")
    sidecar.write_text(MINIMAL.replace("joint_torque", "motor_current"))
    with pytest.raises(RobotDescriptionError, match="needs sensing.motor_currents.torque_constant, "
                                                    "sensing.motor_currents.gear_ratio"):
        get_robot(sidecar)
    sidecar.write_text(MINIMAL.replace("{mode: joint_torque}", "{mode: motor_current, motor_currents: "
                                       "{torque_constant: [0.1, 0.1, 0.05], gear_ratio: [100, 100, 50]}}"))
    s = get_robot(sidecar).sensing
    # tau = K_T · gear · I: the effort limit is reached at the current range.
    np.testing.assert_allclose(s.current_range * s.current_to_torque, ARM3_EFFORT)
    np.testing.assert_allclose(s.current_resolution, s.current_range / 4096)


def test_relative_absolute_and_sidecar_paths_are_one_robot(arm, monkeypatch):
    monkeypatch.chdir(arm.parent)
    (arm.parent / "sub").mkdir()
    names = ["arm3.urdf", str(arm), "arm3.yaml", str(arm.with_suffix(".yaml")), "sub/../arm3.urdf", Path("arm3.yaml")]
    robots = [get_robot(n) for n in names]
    assert all(r is robots[0] for r in robots)
    assert len({r.identity for r in robots}) == 1 and robots[0].fingerprint() == robots[0].identity
    # Same bytes elsewhere (the sidecar's urdf path is relative to the sidecar): the same robot.
    elsewhere = arm.parent / "copy"
    elsewhere.mkdir()
    shutil.copy(arm, elsewhere / "arm3.urdf")
    shutil.copy(arm.with_suffix(".yaml"), elsewhere / "arm3.yaml")
    assert get_robot(elsewhere / "arm3.urdf") is robots[0]
    # A comment in the sidecar is not part of its parsed content.
    sidecar = arm.with_suffix(".yaml")
    sidecar.write_text("# my arm\n" + sidecar.read_text())
    assert get_robot("arm3.urdf") is robots[0]


def test_a_changed_urdf_byte_changes_the_identity(arm):
    before = get_robot(arm)
    text = arm.read_text()
    arm.write_text(text.replace('<mass value="1.0"/>', '<mass value="1.1"/>'))
    heavier = get_robot(arm)
    assert heavier is not before and heavier.identity != before.identity
    assert heavier.total_mass_kg == pytest.approx(before.total_mass_kg + 0.1)
    arm.write_text(text.replace("Not a real robot", "Not a real robot!"))  # one byte in a comment
    assert get_robot(arm).identity not in (before.identity, heavier.identity)
    arm.write_text(text)
    assert get_robot(arm) is before


def test_limit_overrides_take_effect_in_the_model(arm):
    sidecar = arm.with_suffix(".yaml")
    sidecar.write_text(MINIMAL + "limits:\n  shoulder: {lower: -1.0, upper: 1.5, velocity: 1.2, effort: 40.0}\n"
                                 "  elbow: {velocity: 2.5}\n")
    r = get_robot(sidecar)
    np.testing.assert_array_equal(r.lower, [-2.9, -1.0, -2.5])
    np.testing.assert_array_equal(r.upper, [2.9, 1.5, 2.5])
    np.testing.assert_array_equal(r.velocity_limit, [2.0, 1.2, 2.5])
    np.testing.assert_array_equal(r.effort_limit, [60.0, 40.0, 25.0])
    np.testing.assert_array_equal(r.model.effortLimit, [60.0, 40.0, 25.0])  # the Pinocchio model itself
    np.testing.assert_array_equal(r.sensing.torque_range, [60.0, 40.0, 25.0])  # defaulted from the overridden limits
    assert r.limits()["shoulder"] == {"lower": -1.0, "upper": 1.5, "velocity": 1.2, "effort": 40.0}
    q = r.random_configurations(200, np.random.default_rng(0))
    assert q[:, 1].min() >= -1.0 and q[:, 1].max() <= 1.5
    sidecar.write_text(MINIMAL + "limits:\n  wrist: {velocity: 1.0}\n")
    with pytest.raises(RobotDescriptionError, match=r"limits name joints \['wrist'\] that are not among"):
        get_robot(sidecar)
    sidecar.write_text(MINIMAL + "limits:\n  elbow: {lower: 1.0, upper: 0.5}\n")
    with pytest.raises(RobotDescriptionError, match="joint elbow: lower limit 1.0 must be below upper 0.5"):
        get_robot(sidecar)


def test_a_dh_file_refuses_limit_overrides(tmp_path):
    dh = tmp_path / "rpr.yaml"
    dh.write_text((DATA / "rpr_arm.yaml").read_text() + "limits: {shoulder: {velocity: 1.0}}\n")
    with pytest.raises(RobotDescriptionError, match="limits overrides are for URDF sidecars"):
        get_robot(dh)


def test_init_writes_the_smallest_sidecar_that_loads_and_refuses_to_overwrite(tmp_path):
    urdf = tmp_path / "arm3.urdf"
    shutil.copy(ARM3, urdf)
    res = runner.invoke(app, ["robot", "init", str(urdf)])
    assert res.exit_code == 0, res.output
    sidecar = urdf.with_suffix(".yaml")
    raw = yaml.safe_load(sidecar.read_text())
    assert raw == {"convention": "urdf", "urdf": "arm3.urdf", "flange_parent": "flange_link",
                   "sensing": {"mode": "joint_torque"}}
    out = " ".join(res.output.split())
    assert "flange_parent: flange_link (guessed: the last link of the chain" in out
    for key in ("id", "name", "source", "reach", "sensing.torque_sensors.range"):
        assert f"{key}: " in out
    assert get_robot(urdf).joint_names == ("yaw", "shoulder", "elbow")
    again = runner.invoke(app, ["robot", "init", str(urdf)])
    assert again.exit_code == 2 and "exists already: pass --force" in again.output
    assert yaml.safe_load(sidecar.read_text()) == raw
    forced = runner.invoke(app, ["robot", "init", str(urdf), "--force", "--joints", "yaw,shoulder",
                                 "--lock", "elbow=0.5", "--flange", "link2"])
    assert forced.exit_code == 0, forced.output
    r = get_robot(urdf)
    assert r.joint_names == ("yaw", "shoulder") and r.description.urdf_lock == {"elbow": 0.5}
    assert r.description.flange_parent == "link2" and "guessed" not in forced.output


@pytest.mark.parametrize("args, message", [
    (["--sensing", "strain"], "--sensing strain: use joint_torque or motor_current"),
    (["--lock", "elbow"], "--lock elbow: write JOINT=VALUE"),
    (["--sensing", "motor_current"], "--sensing motor_current needs --torque-constant"),
    (["--out", "arm.json"], "a sidecar ends in .yaml or .yml"),
    (["--joints", "yaw,wrist"], "joints ['wrist'] are not in the URDF"),
])
def test_init_bad_arguments_exit_2_with_the_fix(tmp_path, args, message):
    urdf = tmp_path / "arm3.urdf"
    shutil.copy(ARM3, urdf)
    res = runner.invoke(app, ["robot", "init", str(urdf), *args])
    assert res.exit_code == 2
    assert message in " ".join(res.output.split())
    assert not urdf.with_suffix(".yaml").exists()


@pytest.mark.parametrize("form", [["robot", "show"], ["robot"]])
def test_show_and_the_old_form_print_the_robot_with_its_defaults(arm, form):
    res = runner.invoke(app, [*form, str(arm)])
    assert res.exit_code == 0, res.output
    data = json.loads(res.output)
    r = get_robot(arm)
    assert data["identity"] == data["fingerprint"] == r.identity
    assert data["defaults"]["id"] == "arm3" and "reach" in data["defaulted"] and data["warnings"] == []
    assert data["limits"]["elbow"] == {"lower": -2.5, "upper": 2.5, "velocity": 3.0, "effort": 25.0}
    shipped = runner.invoke(app, [*form, "iiwa7"])
    assert shipped.exit_code == 0 and json.loads(shipped.output)["id"] == "iiwa7"
    bad = runner.invoke(app, [*form, "no_such_robot"])
    assert bad.exit_code == 2 and "unknown robot 'no_such_robot'" in bad.output


@needs_hopper
def test_hopper_placeholder_limits_are_warned_about_until_overridden(tmp_path):
    urdf = tmp_path / "teststand.urdf"
    shutil.copy(HOPPER, urdf)
    res = runner.invoke(app, ["robot", "init", str(urdf), "--joints", "HFE,KFE", "--lock", "joint_z=0"])
    assert res.exit_code == 0, res.output
    out = " ".join(res.output.split())
    assert "flange_parent: contact (guessed" in out  # the foot: the leaf after the knee
    assert "warning: joint HFE: velocity 1000 rad/s, effort 1000 N·m, range [-10, 10] rad look like placeholder" in out
    r = get_robot(urdf)
    assert [w.split(":")[0] for w in r.warnings] == ["joint HFE", "joint KFE"]
    assert "limits: {KFE: {lower: .., upper: .., velocity: .., effort: ..}}" in r.warnings[1]
    sidecar = urdf.with_suffix(".yaml")
    sidecar.write_text(sidecar.read_text() + "limits:\n  HFE: {lower: -3.2, upper: 3.2, velocity: 30.0, effort: 2.7}\n"
                                              "  KFE: {velocity: 30.0, effort: 2.7}\n")
    r = get_robot(urdf)
    assert r.warnings == ("joint KFE: range [-10, 10] rad look like placeholder limits; set the real values in the "
                          "sidecar: limits: {KFE: {lower: .., upper: .., velocity: .., effort: ..}}",)
    np.testing.assert_array_equal(r.velocity_limit, [30.0, 30.0])
    np.testing.assert_array_equal(r.sensing.torque_range, [2.7, 2.7])


def _write_bare_csv(path: Path, rec, robot_line: str | None = None) -> None:
    header = [f"# robot: {robot_line}"] if robot_line else []
    cols = ["t", "episode"] + [f"q_{k + 1}" for k in range(rec.dof)] + [f"tau_{k + 1}" for k in range(rec.dof)]
    rows = np.column_stack([rec.t, rec.episode, rec.q, rec.tau])
    path.write_text("\n".join(header + [",".join(cols)] + [",".join(f"{x:.10g}" for x in row) for row in rows]) + "\n")


def _small_recording(robot):
    from service.sim.scenarios.moving import excitation

    return excitation(robot, 1, 0, [], rate_hz=100.0)


def test_recordings_match_their_robot_by_identity(arm, tmp_path, monkeypatch):
    robot = get_robot(arm)
    rec = _small_recording(robot)
    bare = tmp_path / "bare.csv"
    _write_bare_csv(bare, rec)
    assert load_recording(bare, robot=str(arm)).dof == 3  # no metadata: the given robot
    # A recording naming the URDF by a path relative to itself, loaded from elsewhere with the sidecar's path.
    named = tmp_path / "named.csv"
    _write_bare_csv(named, rec, "arm3.urdf")
    other = tmp_path / "elsewhere"
    other.mkdir()
    monkeypatch.chdir(other)
    assert load_recording(named).dof == 3
    for given in (str(arm.with_suffix(".yaml")), str(arm), robot):
        assert load_recording(named, robot=given).dof == 3
    assert same_robot("arm3.urdf", robot, named_in=named) and same_robot("arm3", robot)
    assert not same_robot("iiwa7", robot)
    with pytest.raises(RecordingError, match="the file says robot 'iiwa7' but robot='arm3' was given"):
        load_recording(_renamed(named, "iiwa7"), robot=robot)
    # Same path, different content: refused.
    changed = tmp_path / "changed"
    changed.mkdir()
    shutil.copy(arm, changed / "arm3.urdf")
    (changed / "arm3.urdf").write_text(arm.read_text().replace('<mass value="1.0"/>', '<mass value="1.2"/>'))
    shutil.copy(arm.with_suffix(".yaml"), changed / "arm3.yaml")
    shutil.copy(named, changed / "named.csv")
    with pytest.raises(RecordingError, match="not the same robot description"):
        load_recording(changed / "named.csv", robot=robot)
    parquet = save_recording(rec, tmp_path / "rec.parquet")  # names the robot by id
    assert load_recording(parquet, robot=str(arm)).robot == str(arm)  # the id "arm3" names this robot


def _renamed(path: Path, robot_line: str) -> Path:
    lines = path.read_text().splitlines()
    out = path.with_name(f"{robot_line}.csv")
    out.write_text("\n".join([f"# robot: {robot_line}"] + lines[1:]) + "\n")
    return out


def test_diagnose_a_csv_without_metadata_for_a_urdf_robot(arm, tmp_path, monkeypatch):
    """`wrench diagnose --robot arm3.urdf --recording X.csv`: no robot id in the file, the URDF robot is used."""
    from service.sim.effects import parse_effects
    from service.sim.scenarios.moving import excitation

    robot = get_robot(arm)
    rec = excitation(robot, 2, 3, parse_effects("coulomb(j2=1.5),noise(j1=0.004,j2=0.004,j3=0.002)", robot),
                     rate_hz=250.0)
    csv = tmp_path / "arm3.csv"
    _write_bare_csv(csv, rec)
    monkeypatch.chdir(tmp_path)
    res = runner.invoke(app, ["diagnose", "--robot", "arm3.urdf", "--recording", "arm3.csv", "--out", "d"])
    assert res.exit_code == 0, res.output
    data = json.loads((tmp_path / "d" / "report.json").read_text())
    coulomb = next(p["value"] for e in data["effects"] if e["name"] == "coulomb" for p in e["params"]
                   if p["key"] == "j2")
    assert coulomb == pytest.approx(1.5, rel=0.05)


def test_two_sidecars_of_one_robot_each_show_their_own_defaults(arm):
    explicit = arm.parent / "explicit.yaml"
    explicit.write_text(MINIMAL + "id: arm3\nreach: {shoulder_joint: 1, wrist_joint: 3}\n")
    assert get_robot(explicit) is get_robot(arm)  # the same parsed content and URDF bytes: one identity
    shown = {p.name: json.loads(runner.invoke(app, ["robot", "show", str(p)]).output)
             for p in (explicit, arm.with_suffix(".yaml"))}
    assert shown["explicit.yaml"]["identity"] == shown["arm3.yaml"]["identity"]
    assert "id" in shown["arm3.yaml"]["defaulted"] and "reach" in shown["arm3.yaml"]["defaulted"]
    assert "id" not in shown["explicit.yaml"]["defaulted"] and "reach" not in shown["explicit.yaml"]["defaulted"]


def test_a_fixed_joint_named_like_its_link_still_builds(tmp_path):
    """Vendor URDFs (Baxter) name fixed joints like their child links: locking joints must still work."""
    urdf = """<robot name="dup">
  <link name="base"/>
  <link name="upper"><inertial><mass value="1"/><origin xyz="0 0 0.1"/>
    <inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="lower"><inertial><mass value="0.5"/><origin xyz="0 0 0.1"/>
    <inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="hand"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="upper"/><axis xyz="0 1 0"/>
    <limit lower="-2" upper="2" effort="50" velocity="2"/></joint>
  <joint name="j2" type="revolute"><parent link="upper"/><child link="lower"/><origin xyz="0 0 0.3"/>
    <axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="30" velocity="2"/></joint>
  <joint name="hand" type="fixed"><parent link="lower"/><child link="hand"/><origin xyz="0 0 0.3"/></joint>
</robot>
"""
    (tmp_path / "dup.urdf").write_text(urdf)
    (tmp_path / "dup.yaml").write_text("convention: urdf\nurdf: dup.urdf\nurdf_joints: [j2]\nurdf_lock: {j1: 0.3}\n"
                                       "flange_parent: hand\nsensing: {mode: joint_torque}\n")
    robot = get_robot(tmp_path / "dup.urdf")
    assert robot.dof == 1 and robot.joint_names == ("j2",)
