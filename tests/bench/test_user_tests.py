"""`wrench bench ... --test REC`: the user's recordings are checked before any work and scored beside the built-in
test sets with the bench's models (the static bench end to end on a `wrench sim` recording)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from service.bench.user_tests import TestRecordingError, load_test_recordings
from service.cli import app

runner = CliRunner()
MODELS = Path(__file__).resolve().parents[2] / "models"


@pytest.fixture(scope="module")
def sim_recording(tmp_path_factory) -> Path:
    """A small iiwa7 unlevelled-base recording written by `wrench sim` (60 samples, half of them loaded)."""
    path = tmp_path_factory.mktemp("user") / "my-iiwa7.parquet"
    res = runner.invoke(app, ["sim", "unlevelled-base", "--robot", "iiwa7", "--n", "5", "--seed", "3",
                              "--out", str(path)])
    assert res.exit_code == 0, res.output
    return path


@pytest.fixture(scope="module")
def q3_outside(sim_recording, tmp_path_factory) -> Path:
    """The same recording with q_3 beyond the shipped networks' training range on every other loaded sample."""
    from service.recordings import load_recording, save_recording

    rec = load_recording(sim_recording)
    hi = _static_bundle().valid_ranges["q"][1]
    q = np.array(rec.q)
    loaded = np.flatnonzero(rec.extra["x_loaded"] == 1)  # the rows the static bench scores
    q[loaded[::2], 2] = hi[2] + 0.3
    path = tmp_path_factory.mktemp("user") / "q3-outside.parquet"
    save_recording(dataclasses.replace(rec, q=q), path)
    return path


def _static_bundle():  # type: ignore[no-untyped-def]
    from service.bundles.load import load_bundle

    path = MODELS / "iiwa7" / "static-dnn-1"
    if not (path / "manifest.json").exists():
        pytest.skip("shipped bundle iiwa7/static-dnn-1 absent")
    return load_bundle(path).estimator


# --- checks before any work ------------------------------------------------------------------------------------------

def test_load_names_the_problem(sim_recording, tmp_path):
    with pytest.raises(TestRecordingError, match="no such file"):
        load_test_recordings([tmp_path / "absent.parquet"], bench="static")
    with pytest.raises(TestRecordingError, match=r"records robot 'iiwa7'; `wrench bench heavy` scores models of "
                                                 r"heavy6"):
        load_test_recordings([sim_recording], bench="heavy", robots=("heavy6",))
    with pytest.raises(TestRecordingError, match="has no cur columns"):
        load_test_recordings([sim_recording], bench="heavy", needs=("cur",))
    with pytest.raises(TestRecordingError, match="has 7 joints; the models of `wrench bench x` take 6"):
        load_test_recordings([sim_recording], bench="x", dof=6)
    two = load_test_recordings([sim_recording, sim_recording], bench="static", robots=("iiwa7",),
                               needs=("wrench",))
    assert [t.label for t in two] == ["my-iiwa7.parquet", "my-iiwa7.parquet (2)"]


@pytest.mark.parametrize("bench", ["static", "heavy", "psm", "continuum", "tool", "real", "inverse-dynamics"])
def test_every_bench_refuses_a_missing_file_with_exit_2(bench, tmp_path):
    first = {"real": ["--dataset", "hopper"], "inverse-dynamics": ["--dataset", "barrett"]}.get(bench, ["--quick"])
    res = runner.invoke(app, ["bench", bench, *first, "--test", str(tmp_path / "absent.parquet")])
    assert res.exit_code == 2
    assert "--test" in res.output and "no such file" in res.output


def test_benches_refuse_a_recording_of_another_robot(sim_recording):
    for bench, robot in (("heavy", "heavy6"), ("psm", "psm"), ("tool", "lwr4")):
        res = runner.invoke(app, ["bench", bench, "--quick", "--test", str(sim_recording)])
        assert res.exit_code == 2, bench
        assert "records robot 'iiwa7'" in res.output and robot in res.output
    res = runner.invoke(app, ["bench", "continuum", "--quick", "--test", str(sim_recording)])
    assert res.exit_code == 2 and "has no tendon_pos / tendon_tension columns" in res.output


def test_inverse_dynamics_needs_one_dataset_for_test(sim_recording):
    res = runner.invoke(app, ["bench", "inverse-dynamics", "--quick", "--test", str(sim_recording)])
    assert res.exit_code == 2 and "exactly one --dataset" in res.output


def test_inverse_dynamics_turns_a_recording_into_a_test_set(sim_recording):
    from service.bench.inverse_dynamics import user_test_set

    rec = load_test_recordings([sim_recording], bench="inverse-dynamics", dof=7, needs=("tau",))[0].recording
    ts = user_test_set(rec, "barrett", "my.parquet")
    assert ts["X"].shape == (rec.n_samples, 21) and np.array_equal(ts["Y"], rec.tau)
    assert np.array_equal(ts["X"][:, :7], rec.q) and np.array_equal(ts["X"][:, 7:14], rec.qd)
    derived = user_test_set(rec, "baxter", "my.parquet")  # Baxter: qdd by Savitzky-Golay, as in training
    assert "Savitzky-Golay" in derived["note"] and np.allclose(derived["X"][:, :14], ts["X"][:, :14])
    short = dataclasses.replace(rec, episode=np.arange(rec.n_samples) // 10)  # 10-sample episodes
    with pytest.raises(TestRecordingError, match="episode 0 has 10 samples; the qdd derivative needs at least 15"):
        user_test_set(short, "baxter", "my.parquet")


# --- scoring ---------------------------------------------------------------------------------------------------------

def test_static_bench_scores_the_recording_beside_the_built_in_set(q3_outside, tmp_path):
    from service.bench.static import StaticBenchConfig, _loaded, median_abs_error, results_markdown, run_static_bench
    from service.estimators.base import JointInputs

    nn = _static_bundle()
    tests = load_test_recordings([q3_outside], bench="static", robots=("iiwa7",), needs=("wrench",))
    cfg = StaticBenchConfig(quick=True, eval_poses_per_orientation=8, out_dir=tmp_path, nn={"NN_retrain": nn},
                            tests=tests)
    res = run_static_bench(cfg)
    sets = res["test_sets"]
    assert list(sets) == ["unlevelled-base", "q3-outside.parquet"]
    assert set(sets["q3-outside.parquet"]["estimators"]) == {"PFEM", "DLS", "NN_retrain"}
    # The numbers are the network's own on the recording's loaded rows.
    rec = tests[0].recording
    rows = _loaded(rec)
    out = nn.estimate(JointInputs.from_recording(rec.slice(rows), nn.robot))
    entry = sets["q3-outside.parquet"]["estimators"]["NN_retrain"]
    assert np.allclose(entry["median_abs"], median_abs_error(out.wrench - rec.wrench[rows]))
    # Every other loaded sample has q_3 outside the envelope: the table says so and names the channel.
    expected_share = float(np.mean(np.array(rec.q)[rows][:, 2] > nn.valid_ranges["q"][1][2]))
    assert 0 < expected_share < 1
    assert entry["out_of_range"] == pytest.approx(expected_share)
    assert entry["out_of_range_channels"].startswith(f"q_3 {100 * expected_share:.0f}%")
    assert sets["q3-outside.parquet"]["estimators"]["PFEM"]["out_of_range"] is None  # no training envelope
    md = results_markdown(res)
    assert "| q3-outside.parquet | NN_retrain |" in md and "| unlevelled-base | NN_retrain |" in md


@pytest.mark.slow
def test_static_bench_command_with_test(sim_recording, tmp_path):
    import json

    out = tmp_path / "static.json"
    res = runner.invoke(app, ["bench", "static", "--quick", "--out-dir", str(tmp_path), "--json", str(out),
                              "--test", str(sim_recording)])
    assert res.exit_code == 0, res.output
    assert "test sets" in res.output  # the table beside the built-in set is printed
    sets = json.loads(out.read_text())["test_sets"]
    assert list(sets) == ["unlevelled-base", "my-iiwa7.parquet"]
    assert set(sets["my-iiwa7.parquet"]["estimators"]) == {"PFEM", "DLS", "NN_sim", "NN_retrain"}


@pytest.mark.slow
def test_continuum_real_tdcr_trial_as_test_recording_gets_that_fold_numbers(tmp_path):
    """A held-out trial given as --test scores what the leave-one-trial-out fold scores, and names its channels."""
    from service.bench.continuum import ContinuumBenchConfig, check_test_recording, run_real
    from service.datasets import continuum_tdcr as tdcr
    from service.recordings import Recording, save_recording

    if not tdcr.available():
        pytest.skip("../shared/data/continuum_tdcr absent")
    trial = tdcr.trials()[0]  # no-payload: wire lengths and camera angles 5-7 leave the other trials' range
    rec = Recording.from_arrays(robot="tdcr-bigyuun", t=trial.t, q=trial.joint_angle, tendon_pos=trial.wire_length,
                                tendon_tension=trial.loadcell,
                                extra={"x_ft_fx": trial.force[:, 0], "x_ft_fy": trial.force[:, 1]},
                                validate_robot=False)
    path = save_recording(rec, tmp_path / "trial0.parquet")
    tests = load_test_recordings([path], bench="continuum", validate_robot=False)
    check_test_recording(tests[0].recording, path, real=True)
    res = run_real(ContinuumBenchConfig(quick=True, out_dir=tmp_path, tests=tests), folds=[0])
    assert res is not None
    user = res["test_sets"]["trial0.parquet"]
    for kind in ("linear", "mlp", "mlp+angles"):
        assert user[kind]["r2"] == pytest.approx(res["per_trial"][kind][trial.name]["r2"])
    assert user["mlp+angles"]["out_of_range"] > 0.1
    assert user["mlp+angles"]["out_of_range_channels"].split()[0] in ("q_5", "q_6", "q_7")


def test_tool_bench_scores_the_identification_rows_with_the_networks_envelope(tmp_path):
    """tool_test_sets: the rows without contact (x_phase < 0.5), the reading vs the model, the envelope share."""
    from service.bench.tool_gravity import tool_test_sets
    from service.learning.train_tool import tool_data
    from service.robots import get_robot

    path = tmp_path / "tool.parquet"
    res = runner.invoke(app, ["sim", "tool-gravity", "--robot", "lwr4", "--n", "2", "--seed", "5", "--out", str(path)])
    assert res.exit_code == 0, res.output
    tests = load_test_recordings([path], bench="tool", robots=("lwr4",), needs=("ft",))
    robot = get_robot("lwr4")
    data = tool_data(robot, tests[0].recording)
    ident = data.subset(np.flatnonzero(data.phase < 0.5))
    X = ident.features("6d")
    X_train = X[: len(X) // 2]  # an envelope from the first half: part of the second half leaves it
    zero = {"physical": lambda d: np.zeros((len(d), 6)), "network A": lambda d: np.zeros((len(d), 6))}
    built_in = {"physical": {"force_rmse_sum": 1.0}, "network A": {"force_rmse_sum": 2.0}}
    sets = tool_test_sets(robot, zero, built_in, X_train, X_train, "6d", tests)
    assert sets["test recording"]["network A"]["out_of_range"] == 0.0  # its own training rows: inside
    user = sets["tool.parquet"]
    assert user["physical"]["samples"] == len(ident)
    expected = np.sqrt(np.mean(ident.ft[:, :3] ** 2, axis=0)).sum()  # a zero model: the reading's RMS
    assert user["physical"]["force_rmse_sum"] == pytest.approx(expected)
    outside = np.any((X < X_train.min(axis=0)) | (X > X_train.max(axis=0)), axis=1).mean()
    assert 0 < outside < 1 and user["network A"]["out_of_range"] == pytest.approx(outside)
    assert "out_of_range" not in user["physical"]


def test_real_bench_scores_a_recording_of_the_leg_like_its_own_log(tmp_path):
    """The bench's own imported log given back as --test: its row equals the project's row on the whole log."""
    from service.bench.real import default_data_dir, run_hopper

    if not default_data_dir().is_dir():
        pytest.skip("../shared/data/hopper_teststand absent")
    first = run_hopper(default_data_dir(), tmp_path / "a")
    tests = load_test_recordings([first["recording"]], bench="real", dof=2, needs=("tau", "wrench"),
                                 validate_robot=False)
    again = run_hopper(default_data_dir(), tmp_path / "b", tests=tests)
    rows = {(r.method, r.rows): r for r in again["rows"]}
    user = rows[("project (force, tool, base)", "hopper.parquet")]
    whole = rows[("project (force, tool, base)", "all")]
    assert user.z.rmse == pytest.approx(whole.z.rmse, rel=1e-9) and user.x.rmse == pytest.approx(whole.x.rmse)
