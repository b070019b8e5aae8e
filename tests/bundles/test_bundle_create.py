"""`wrench bundle create` for a user's own robot: a self-contained bundle (the description embedded and hashed),
refused when a piece is missing or an embedded file was altered."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from service.bundles.create import BundleCreateError, create_bundle, free_motion_rows
from service.bundles.load import BundleVerificationError, load_bundle, verify_bundle
from service.bundles.registry import BundleUnavailable, Registry
from service.cli import app
from service.estimators.base import JointInputs
from service.recordings import save_recording
from service.robots import get_robot

DATA = Path(__file__).resolve().parent.parent / "data" / "user_arm"
runner = CliRunner()


@pytest.fixture
def own_files(tmp_path) -> Path:
    """A copy of the user's URDF and sidecar (the test may delete or alter it)."""
    d = tmp_path / "own"
    d.mkdir()
    for name in ("arm3.urdf", "arm3.yaml"):
        shutil.copy(DATA / name, d / name)
    return d / "arm3.urdf"


def test_the_bundle_embeds_the_description_and_serves_without_it(own_files, tmp_path):
    root = tmp_path / "models"
    r = runner.invoke(app, ["bundle", "create", "--robot", str(own_files), "--kind", "pfem", "--registry",
                            str(root)])
    assert r.exit_code == 0, r.output
    path = root / "user_arm3" / "pfem-1"
    manifest = json.loads((path / "manifest.json").read_text())
    assert manifest["robot"]["description_files"] == ["robot/arm3.yaml", "robot/arm3.urdf"]
    listed = {f["file"]: f["sha256"] for f in manifest["files"]}
    assert set(listed) == {"robot/arm3.yaml", "robot/arm3.urdf"}
    assert (path / "robot" / "arm3.urdf").read_bytes() == own_files.read_bytes()
    user_robot = get_robot(own_files)
    assert manifest["robot"]["description_sha256"] == user_robot.identity
    shutil.rmtree(own_files.parent)  # the user's files are gone: the bundle carries the robot
    bundle = Registry(root).get("user_arm3")
    assert bundle.robot.identity == user_robot.identity and bundle.robot.dof == 3
    q = np.array([[0.3, -0.4, 0.9]])
    tau = np.array([[0.5, -3.0, 1.0]])
    want = load_bundle(path, robot=user_robot).estimate(JointInputs.build(user_robot, q, tau=tau))
    got = bundle.estimate(JointInputs.build(bundle.robot, q, tau=tau))
    assert np.array_equal(got.wrench, want.wrench)
    r2 = runner.invoke(app, ["bundle", "create", "--robot", str(DATA / "arm3.urdf"), "--kind", "dls",
                             "--registry", str(root)])
    assert r2.exit_code == 0 and (root / "user_arm3" / "dls-1").is_dir()


def test_a_tampered_embedded_urdf_is_refused(tmp_path):
    made = create_bundle(DATA / "arm3.urdf", "pfem", tmp_path / "models")
    urdf = made.path / "robot" / "arm3.urdf"
    urdf.write_text(urdf.read_text().replace('<mass value="1.2"/>', '<mass value="1.3"/>'))
    checks = {c.name: c for c in verify_bundle(made.path)}
    assert not checks["sha256 robot/arm3.urdf"].ok and "sha256 mismatch" in checks["sha256 robot/arm3.urdf"].detail
    assert not checks["robot"].ok and "modified after the bundle was made" in checks["robot"].detail
    with pytest.raises(BundleVerificationError, match="sha256 robot/arm3.urdf"):
        load_bundle(made.path)
    with pytest.raises(BundleUnavailable):
        Registry(tmp_path / "models").get("user_arm3")
    r = runner.invoke(app, ["bundle", "verify", str(made.path)])
    assert r.exit_code == 1


def test_a_rehashed_tampered_urdf_is_refused_by_the_robot_fingerprint(tmp_path):
    """Updating the sha256 in the manifest too does not help: the description is not the one the model was made for."""
    made = create_bundle(DATA / "arm3.urdf", "pfem", tmp_path / "models")
    urdf = made.path / "robot" / "arm3.urdf"
    urdf.write_text(urdf.read_text().replace('<mass value="1.2"/>', '<mass value="1.3"/>'))
    from service.bundles.manifest import sha256_file

    m = json.loads((made.path / "manifest.json").read_text())
    for f in m["files"]:
        f["sha256"] = sha256_file(made.path / f["file"])
    (made.path / "manifest.json").write_text(json.dumps(m))
    checks = {c.name: c for c in verify_bundle(made.path)}
    assert checks["sha256 robot/arm3.urdf"].ok
    assert not checks["robot fingerprint"].ok


def test_a_sidecar_naming_a_urdf_elsewhere_is_embedded_beside_it(tmp_path):
    (tmp_path / "urdf").mkdir()
    (tmp_path / "cfg").mkdir()
    shutil.copy(DATA / "arm3.urdf", tmp_path / "urdf" / "arm3.urdf")
    text = (DATA / "arm3.yaml").read_text().replace("urdf: arm3.urdf", "urdf: ../urdf/arm3.urdf")
    (tmp_path / "cfg" / "arm3.yaml").write_text(text)
    made = create_bundle(tmp_path / "cfg" / "arm3.yaml", "pfem", tmp_path / "models")
    bundle = load_bundle(made.path)
    assert bundle.robot.identity == get_robot(DATA / "arm3.urdf").identity


def test_identified_fits_the_free_motion_rows(tmp_path):
    from service.sim.scenarios import get_scenarios, no_progress

    robot = get_robot(DATA / "arm3.urdf")
    rec = get_scenarios()["excitation"].generate(robot, 2, 0, [], no_progress)
    path = tmp_path / "ex.parquet"
    save_recording(rec, path)
    free = free_motion_rows(rec)
    assert 0 < free.sum() < rec.n_samples  # the excitation protocol has contact episodes
    made = create_bundle(DATA / "arm3.urdf", "identified", tmp_path / "models", recording=path)
    bundle = load_bundle(made.path)
    assert bundle.kind == "residual" and bundle.manifest.settings["model"] == "identified"
    fit = bundle.manifest.benchmarks["fit"]
    assert fit["free_motion_samples"] > 1000
    # ideal sensors, rigid-body twin: the identified model explains the free-motion torque to well below 1 %
    tau_std = np.std(np.asarray(rec.tau)[free], axis=0)
    assert np.all(np.asarray(fit["torque_rms_residual"]) < 0.01 * tau_std)


def test_identified_refuses_a_recording_without_free_motion(tmp_path):
    from service.sim.scenarios import get_scenarios, no_progress

    robot = get_robot(DATA / "arm3.urdf")
    rec = get_scenarios()["random-wrench"].generate(robot, 50, 0, [], no_progress)
    path = tmp_path / "rw.parquet"
    save_recording(rec, path)
    with pytest.raises(BundleCreateError, match="free-motion samples"):
        create_bundle(DATA / "arm3.urdf", "identified", tmp_path / "models", recording=path)


@pytest.mark.parametrize(("args", "message"), [
    (["--kind", "identified", "--registry", "{tmp}"], "--from"),
    (["--kind", "pfem"], "--registry"),
    (["--kind", "gru", "--registry", "{tmp}"], "--kind"),
    (["--kind", "identified", "--registry", "{tmp}", "--from", "missing.parquet"], "--from"),
])
def test_bad_arguments_exit_2_before_any_work(tmp_path, args, message):
    args = [a.replace("{tmp}", str(tmp_path / "models")) for a in args]
    r = runner.invoke(app, ["bundle", "create", "--robot", str(DATA / "arm3.urdf"), *args])
    assert r.exit_code == 2
    assert message in r.output
    assert not (tmp_path / "models").exists()


def test_a_urdf_without_its_sidecar_is_refused(tmp_path):
    shutil.copy(DATA / "arm3.urdf", tmp_path / "lonely.urdf")
    r = runner.invoke(app, ["bundle", "create", "--robot", str(tmp_path / "lonely.urdf"), "--kind", "pfem",
                            "--registry", str(tmp_path / "models")])
    assert r.exit_code == 2 and "sidecar" in r.output


def test_the_default_contact_model_is_set_at_creation(tmp_path):
    from service.estimators.contact import ContactSpec

    root = tmp_path / "models"
    r = runner.invoke(app, ["bundle", "create", "--robot", str(DATA / "arm3.urdf"), "--kind", "pfem", "--registry",
                            str(root), "--contact", "force", "--axes", "world", "--offset", "0,0,0.05"])
    assert r.exit_code == 0, r.output
    bundle = load_bundle(root / "user_arm3" / "pfem-1")
    assert bundle.manifest.contact.model == "force" and bundle.manifest.contact.damping_m == 0.0
    assert bundle.contact.default == ContactSpec(model="force", point="tool", offset_m=(0.0, 0.0, 0.05), axes="world")
    # a damped kind damps its contact stage's near-singular directions, with or without a given contact model
    given = create_bundle(DATA / "arm3.urdf", "dls", root, damping=0.02, contact={"model": "joint_torque"})
    loaded = load_bundle(given.path)
    assert loaded.manifest.settings["damping"] == 0.02 and loaded.manifest.contact.model == "joint_torque"
    plain_dls = load_bundle(create_bundle(DATA / "arm3.urdf", "dls", root).path)
    assert plain_dls.manifest.contact is None
    assert loaded.contact.damping_m == plain_dls.contact.damping_m > 0
    plain = load_bundle(create_bundle(DATA / "arm3.urdf", "pfem", root).path)
    assert plain.manifest.contact is None and plain.contact.default == ContactSpec.default_for(plain.robot)
    assert plain.contact.damping_m == 0.0


def test_a_contact_point_the_robot_lacks_is_refused_before_writing(tmp_path):
    r = runner.invoke(app, ["bundle", "create", "--robot", str(DATA / "arm3.urdf"), "--kind", "pfem", "--registry",
                            str(tmp_path / "models"), "--contact", "force_on_link", "--point", "wing"])
    assert r.exit_code == 2 and "'wing' is not a link" in r.output
    assert not (tmp_path / "models" / "user_arm3").exists()
