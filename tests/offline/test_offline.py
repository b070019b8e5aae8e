"""`wrench estimate` and `wrench eval` on a user's 3-joint arm: the estimator's own numbers, scores with physical
meaning, components the joints cannot observe named as such."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest
from offline_testlib import FORCE_POINT_M, ROBOT
from typer.testing import CliRunner

from service.cli import app
from service.estimators.base import JointInputs
from service.estimators.contact import ContactSpec
from service.offline.run import METADATA_KEY, episode_runs, load_model
from service.recordings import load_recording

runner = CliRunner()


def invoke(*args: str):
    return runner.invoke(app, list(args), catch_exceptions=False)


def test_estimate_equals_the_estimator_called_directly(registry, point_force_recording, arm3, tmp_path):
    out = tmp_path / "est.parquet"
    r = invoke("estimate", "--model", f"{ROBOT}/pfem-1", "--registry", str(registry), "--in",
               str(point_force_recording), "--out", str(out), "--contact", "joint_torque")
    assert r.exit_code == 0, r.output
    table = pq.read_table(out)
    meta = json.loads(table.schema.metadata[METADATA_KEY])
    assert meta["robot"] == ROBOT and meta["version"] == "pfem-1" and meta["contact"]["model"] == "joint_torque"
    bundle = load_model(f"{ROBOT}/pfem-1", registry)
    rec = load_recording(point_force_recording, validate_robot=False)
    est = bundle.estimator.estimate(JointInputs.from_recording(rec, arm3))
    got = np.stack([table.column(f"tau_ext_{k}").to_numpy() for k in (1, 2, 3)], axis=1)
    assert np.array_equal(got, est.tau_ext)
    assert np.array_equal(table.column("flags").to_numpy(), est.flags & ~1 | np.where(
        bundle.contact.answer(est, rec.q, ContactSpec(model="joint_torque")).near_singular, 1, 0))


def test_estimate_of_a_force_in_base_axes_is_the_contact_stage_answer(registry, point_force_recording, arm3,
                                                                      tmp_path):
    out = tmp_path / "est.parquet"
    r = invoke("estimate", "--model", str(registry / ROBOT / "pfem-1"), "--in", str(point_force_recording),
               "--out", str(out), "--contact", "force", "--axes", "base")
    assert r.exit_code == 0, r.output
    table = pq.read_table(out)
    names = ["f_x_base", "f_y_base", "f_z_base"]
    assert all(c in table.column_names for c in names + [f"observable_{n}" for n in names] + ["rank", "flags"])
    bundle = load_model(str(registry / ROBOT / "pfem-1"))
    rec = load_recording(point_force_recording, validate_robot=False)
    est = bundle.estimator.estimate(JointInputs.from_recording(rec, arm3))
    answer = bundle.contact.answer(est, rec.q, ContactSpec(model="force", point="tool", axes="base"))
    got = np.stack([table.column(n).to_numpy() for n in names], axis=1)
    np.testing.assert_array_equal(got, answer.values)


def test_stateful_estimate_runs_one_fresh_session_per_episode(registry, excitation_recording, arm3, tmp_path):
    out = tmp_path / "ident.parquet"
    r = invoke("estimate", "--model", f"{ROBOT}/identified-1", "--registry", str(registry), "--in",
               str(excitation_recording), "--out", str(out), "--contact", "joint_torque")
    assert r.exit_code == 0, r.output
    bundle = load_model(f"{ROBOT}/identified-1", registry)
    assert bundle.estimator.stateful
    rec = load_recording(excitation_recording, validate_robot=False)
    inputs = JointInputs.from_recording(rec, arm3)
    runs = episode_runs(np.asarray(rec.episode))
    assert len(runs) >= 2
    want = np.concatenate([bundle.estimator.estimate(inputs.slice(sl)).tau_ext for sl in runs])
    got = np.stack([pq.read_table(out).column(f"tau_ext_{k}").to_numpy() for k in (1, 2, 3)], axis=1)
    assert np.array_equal(got, want)


@pytest.mark.parametrize("axes", ["base", "world", "flange", "tool"])
def test_eval_of_the_right_contact_model_scores_zero_error(registry, point_force_recording, axes):
    """Ideal torques of a pure force at FORCE_POINT_M: the force model at that point recovers it in any axes."""
    offset = ",".join(str(v) for v in FORCE_POINT_M)
    r = invoke("eval", "--model", f"{ROBOT}/pfem-1", "--registry", str(registry), "--data",
               str(point_force_recording), "--contact", "force", "--point", "flange", "--offset", offset,
               "--axes", axes, "--json")
    assert r.exit_code == 0, r.output
    scores = json.loads(r.output)["scores"]
    assert [s["component"] for s in scores] == [f"f_{a}_{axes}" for a in "xyz"]
    for s in scores:
        assert s["observable"] and s["n"] > 250  # near-singular poses only lose rows, never a component
        assert s["rmse"] < 1e-6 * s["truth_std"] and abs(s["slope"] - 1) < 1e-6 and s["r"] > 1 - 1e-9


def test_eval_of_the_wrong_point_shows_the_error(registry, point_force_recording):
    r = invoke("eval", "--model", f"{ROBOT}/pfem-1", "--registry", str(registry), "--data",
               str(point_force_recording), "--contact", "force", "--point", "flange", "--axes", "flange", "--json")
    assert r.exit_code == 0, r.output
    scores = json.loads(r.output)["scores"]
    assert max(s["rmse"] / s["truth_std"] for s in scores) > 0.05


def test_eval_names_what_three_joints_cannot_observe(registry, point_force_recording, tmp_path):
    r = invoke("eval", "--model", f"{ROBOT}/pfem-1", "--registry", str(registry), "--data",
               str(point_force_recording), "--contact", "wrench", "--axes", "flange")
    assert r.exit_code == 0, r.output
    lines = r.output.splitlines()
    assert max(len(line) for line in lines) <= 100
    rows = [line for line in lines if line.startswith(("f_", "m_"))]
    assert len(rows) == 6 and all("not observable" in row for row in rows)
    assert not any(ch.isdigit() for row in rows for ch in row.split("N", 1)[1])  # no number printed
    js = invoke("eval", "--model", f"{ROBOT}/pfem-1", "--registry", str(registry), "--data",
                str(point_force_recording), "--contact", "wrench", "--json")
    assert all(s == {"component": s["component"], "unit": s["unit"], "observable": False, "n": 0}
               for s in json.loads(js.output)["scores"])


def test_eval_writes_a_plot(registry, point_force_recording, tmp_path):
    pytest.importorskip("matplotlib")
    png = tmp_path / "eval.png"
    r = invoke("eval", "--model", f"{ROBOT}/pfem-1", "--registry", str(registry), "--data",
               str(point_force_recording), "--plot", str(png))
    assert r.exit_code == 0, r.output
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert max(len(line) for line in r.output.splitlines()) <= 100


@pytest.mark.parametrize(("args", "message"), [
    (["estimate", "--model", "user_arm3/pfem-1", "--in", "{rec}", "--out", "x.txt"], "--out"),
    (["estimate", "--model", "user_arm3/pfem-1", "--in", "missing.parquet", "--out", "x.parquet"], "--in"),
    (["eval", "--model", "user_arm3/pfem-1", "--data", "{rec}", "--contact", "push"], "--contact"),
    (["eval", "--model", "user_arm3/pfem-1", "--data", "{rec}", "--axes", "hand"], "--axes"),
    (["eval", "--model", "user_arm3/pfem-1", "--data", "{rec}", "--offset", "1,2"], "--offset"),
    (["eval", "--model", "user_arm3/nope-9", "--data", "{rec}"], "nope-9"),
    (["eval", "--model", "user_arm3/pfem-1", "--data", "{rec}", "--plot", "p.jpg"], "--plot"),
])
def test_bad_arguments_exit_2_with_the_fix(registry, point_force_recording, args, message):
    args = [a.replace("{rec}", str(point_force_recording)) for a in args] + ["--registry", str(registry)]
    r = runner.invoke(app, args)
    assert r.exit_code == 2
    assert message in r.output


def test_a_recording_without_accelerations_gets_them_derived(registry, excitation_recording, arm3, tmp_path):
    """qdd is derived from q (recordings.derive_missing) before estimating, and the estimate says so."""
    import dataclasses

    from service.recordings import derive_missing, save_recording

    rec = load_recording(excitation_recording, validate_robot=False)
    assert rec.qdd is not None
    bare = tmp_path / "no_qdd.parquet"
    save_recording(dataclasses.replace(rec, qdd=None), bare)
    out = tmp_path / "est.parquet"
    r = invoke("estimate", "--model", f"{ROBOT}/pfem-1", "--registry", str(registry), "--in", str(bare),
               "--out", str(out), "--contact", "joint_torque")
    assert r.exit_code == 0, r.output
    table = pq.read_table(out)
    meta = json.loads(table.schema.metadata[METADATA_KEY])
    assert "qdd" in meta["derived"] and meta["derivation"]["channels"] == ["qdd"]
    derived = derive_missing(load_recording(bare, validate_robot=False))
    bundle = load_model(f"{ROBOT}/pfem-1", registry)
    est = bundle.estimator.estimate(JointInputs.from_recording(derived, arm3))
    assert np.array_equal(table.column("dynamics_ignored").to_numpy(zero_copy_only=False),
                          (est.flags & 8) != 0)
    assert np.any((est.flags & 8) != 0)  # the excitation moves: the static model's flag is raised somewhere
    ev = invoke("eval", "--model", f"{ROBOT}/pfem-1", "--registry", str(registry), "--data", str(bare))
    assert "derived from q: qdd" in ev.output and "flagged: " in ev.output
