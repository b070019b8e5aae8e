"""`wrench bundle inspect|verify|list`."""

import json
import subprocess
import sys

from typer.testing import CliRunner

from service.bundles.cli import app

runner = CliRunner()


def test_inspect(tiny_bundle):
    res = runner.invoke(app, ["inspect", str(tiny_bundle)], env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    for text in ("iiwa7", "jacobian", "t-1", "aux.onnx", "test-features", "pytest tests/bundles", "manifest sha256"):
        assert text in res.output
    res = runner.invoke(app, ["inspect", str(tiny_bundle), "--json"])
    assert json.loads(res.output)["version"] == "t-1"


def test_inspect_bad_dir(tmp_path):
    res = runner.invoke(app, ["inspect", str(tmp_path)], env={"COLUMNS": "200"})
    assert res.exit_code == 2 and "no manifest.json" in res.output


def test_verify_ok_and_fail(bundle_copy):
    res = runner.invoke(app, ["verify", str(bundle_copy)], env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    assert "bundle verifies" in res.output and "FAIL" not in res.output
    (bundle_copy / "aux.onnx").write_bytes(b"tampered")
    res = runner.invoke(app, ["verify", str(bundle_copy)], env={"COLUMNS": "200"})
    assert res.exit_code == 1
    assert "FAIL" in res.output and "sha256 aux.onnx" in res.output
    res = runner.invoke(app, ["verify", str(bundle_copy), "--json"])
    data = json.loads(res.output)
    assert res.exit_code == 1 and not data["ok"]
    assert [c["name"] for c in data["checks"] if not c["ok"]][0] == "sha256 aux.onnx"


def test_list(registry_root):
    (registry_root / "iiwa7" / "ACTIVE").write_text("v2\n")
    res = runner.invoke(app, ["list", "--registry", str(registry_root), "--json"])
    assert res.exit_code == 0, res.output
    versions = json.loads(res.output)["robots"]["iiwa7"]
    assert [(v["version"], v["active"], v["valid"]) for v in versions] == [
        ("v1", False, True), ("v2", True, True), ("v10", False, True)]
    res = runner.invoke(app, ["list", "--registry", str(registry_root)], env={"COLUMNS": "200"})
    assert res.exit_code == 0 and "v10" in res.output
    res = runner.invoke(app, ["list", "--registry", str(registry_root / "missing")], env={"COLUMNS": "200"})
    assert res.exit_code == 2 and "does not exist" in res.output


def test_activate_and_rollback_pin_versions_and_keep_history(registry_root):
    active = registry_root / "iiwa7" / "ACTIVE"
    active.write_text("v1\n")
    res = runner.invoke(app, ["activate", "iiwa7", "v2", "--registry", str(registry_root)], env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    assert active.read_text().strip() == "v2"
    history = (registry_root / "iiwa7" / "ACTIVE.history").read_text().split("\n")
    assert [line.split()[1:] for line in history if line] == [["activate", "v1"], ["activate", "v2"]]
    res = runner.invoke(app, ["activate", "iiwa7", "v99", "--registry", str(registry_root)], env={"COLUMNS": "200"})
    assert res.exit_code == 2 and "v99" in res.output and active.read_text().strip() == "v2"
    res = runner.invoke(app, ["rollback", "iiwa7", "--registry", str(registry_root)], env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    assert active.read_text().strip() == "v1"


def test_cli_import_is_light():
    code = ("import sys; import service.bundles.cli, service.bundles.registry, service.bundles; "
            "heavy = [m for m in ('pinocchio', 'onnxruntime', 'torch', 'service.estimators.jacobian') "
            "if m in sys.modules]; assert not heavy, heavy")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)
