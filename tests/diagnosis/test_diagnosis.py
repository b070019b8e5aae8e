"""The sim-to-real gap diagnosis on small recordings: named effects, parameters, 'unexplained', files, CSV input."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from diagnosis_testlib import NOISE, excitation_recording

from service.diagnosis.api import diagnose
from service.diagnosis.selftest import PeriodicDisturbance
from service.recordings import Recording, load_recording, save_recording
from service.sim.effects import parse_effects
from service.sim.scenarios import get_scenarios


@pytest.fixture(scope="module")
def two_effects(iiwa7):
    rec = excitation_recording(iiwa7, f"coulomb(j2=1.5),sensor_gain(j4=1.04),{NOISE}")
    return rec, diagnose(rec, iiwa7, seed=1)


def _param(report, effect: str, key: str) -> float:
    return next(p["value"] for p in report.effect(effect)["params"] if p["key"] == key)


def test_two_effect_example_named_with_parameters_and_shrink(two_effects):
    _, report = two_effects
    assert sorted(report.named) == ["coulomb", "sensor_gain"]
    assert _param(report, "coulomb", "j2") == pytest.approx(1.5, rel=0.03)
    assert _param(report, "sensor_gain", "j4") == pytest.approx(1.04, rel=0.005)
    # Only the joints that carry the effects are named.
    assert report.effect("coulomb")["spec"].startswith("coulomb(j2=")
    assert "j4=" in report.effect("sensor_gain")["spec"] and "j2=" not in report.effect("sensor_gain")["spec"]
    shrink = report.data["shrink"]["shrink"]
    assert shrink[1] > 0.8 and shrink[3] > 0.8
    assert report.verdict == "explained"
    w = report.data["wrench"]
    assert w["force_after_rms"] < 0.5 * w["force_before_rms"]


def test_breakdown_shares_sum_to_one(two_effects):
    _, report = two_effects
    bd = report.data["breakdown"]
    for dim in ("joint", "reach", "condition_number", "velocity", "direction", "payload", "base_orientation", "time",
                "joint_velocity"):
        assert sum(c["share"] for c in bd[dim]) == pytest.approx(1.0, abs=1e-9), dim
        shares = [c["share"] for c in bd[dim]]
        assert shares == sorted(shares, reverse=True), dim
    for group in ("force", "moment"):
        assert sum(c["share"] for c in bd["wrench_axis"] if c["group"] == group) == pytest.approx(1.0, abs=1e-9)
    # The gap is at j2 (Coulomb) and j4 (gain), nowhere else.
    assert {c["cell"] for c in bd["joint"][:2]} == {"j2", "j4"}
    assert sum(c["share"] for c in bd["joint"][:2]) > 0.95


def test_zero_effect_recording_names_nothing(iiwa7):
    rec = excitation_recording(iiwa7, NOISE, seed=5)
    report = diagnose(rec, iiwa7)
    assert report.named == []
    assert report.verdict == "no gap"


def test_out_of_library_perturbation_is_unexplained(iiwa7):
    """A disturbance periodic in time (no candidate is) is unexplained, and nothing is named for it."""
    rec = excitation_recording(iiwa7, NOISE, seed=6)
    vib = PeriodicDisturbance(amp=np.array([0.6, 0.8, 0.4, 0.4, 0.3, 0.1, 0.1]), freq_hz=7.3,
                              phase=np.linspace(0, 3, 7))
    rec = dataclasses.replace(rec, tau=np.asarray(rec.tau) + vib.signal(rec), effects=None)
    report = diagnose(rec, iiwa7)
    assert report.named == []
    assert report.verdict == "unexplained"
    assert report.data["verdict"]["joints"]


def test_report_files_are_written(two_effects, tmp_path):
    _, report = two_effects
    paths = report.write(tmp_path / "out")
    data = json.loads((tmp_path / "out" / "report.json").read_text())
    assert data["spec"] == report.data["spec"]
    html = (tmp_path / "out" / "report.html").read_text()
    assert "data:image/png;base64," in html and "Where the gap lies" in html
    for name in ("rms_per_joint", "residual_time", "residual_velocity", "breakdown", "ranking", "wrench"):
        assert paths[name].stat().st_size > 1000


def test_csv_recording_not_from_the_simulator(iiwa7, tmp_path):
    """Only the documented columns: no qdd, no wrench, no x_* channels, no effects metadata."""
    sim = excitation_recording(iiwa7, f"viscous(j3=1.2),sensor_offset(j6=0.3),{NOISE}", seed=8, contact_fraction=0.0)
    bare = Recording.from_arrays(robot="iiwa7", t=sim.t, episode=sim.episode, q=sim.q, qd=sim.qd, tau=sim.tau,
                                 source="a user's logger")
    path = save_recording(bare, tmp_path / "user.csv")
    rec = load_recording(path)
    assert rec.qdd is None and rec.wrench is None and not rec.extra
    report = diagnose(rec, iiwa7)
    assert sorted(report.named) == ["sensor_offset", "viscous"]
    assert _param(report, "viscous", "j3") == pytest.approx(1.2, rel=0.05)
    assert _param(report, "sensor_offset", "j6") == pytest.approx(0.3, rel=0.05)


def test_static_base_tilt(iiwa7):
    spec = "base_tilt(deg=0.8,azimuth_deg=40),noise(all=0.005)"
    rec = get_scenarios()["calibration-weights"].generate(iiwa7, 6, 2, parse_effects(spec, iiwa7), lambda a, b: None)
    report = diagnose(rec, iiwa7)
    assert report.named == ["base_tilt"]
    assert _param(report, "base_tilt", "deg") == pytest.approx(0.8, rel=0.05)
    assert _param(report, "base_tilt", "azimuth_deg") == pytest.approx(40.0, abs=3.0)
    unavailable = {u["effect"] for u in report.data["not_applicable"]}
    assert {"viscous", "time_shift"} <= unavailable


def test_cli_diagnose_and_selftest(iiwa7, tmp_path):
    from typer.testing import CliRunner

    from service.cli import app

    rec = get_scenarios()["calibration-weights"].generate(iiwa7, 3, 4, parse_effects(
        "sensor_offset(j2=0.4),noise(all=0.004)", iiwa7), lambda a, b: None)
    path = save_recording(rec, tmp_path / "real.parquet")
    runner = CliRunner()
    res = runner.invoke(app, ["diagnose", "--robot", "iiwa7", "--real", str(path), "--out", str(tmp_path / "d")])
    assert res.exit_code == 0, res.output
    data = json.loads((tmp_path / "d" / "report.json").read_text())
    assert [e["name"] for e in data["effects"]] == ["sensor_offset"]
    res = runner.invoke(app, ["diagnose", "--robot", "iiwa7", "--out", str(tmp_path / "x")])
    assert res.exit_code == 2
    assert "selftest" in runner.invoke(app, ["diagnose", "--help"]).output


def test_blind_selftest_on_small_static_cases():
    """The blind check itself, on small static scenarios (fast); the 50-case table is a benchmark."""
    from service.diagnosis.selftest import run_selftest

    result = run_selftest(4, seed=11, out_of_library=1,
                          sizes={"calibration-weights": (3, None), "random-wrench": (600, None)})
    s = result["summary"]
    assert not s["errors"]
    assert s["precision"] in (None, 1.0)
    assert s["recall_detectable"] in (None, 1.0)
    assert s["unexplained_ool"] == 1.0 and s["ool_no_false_effect"] == 1.0
    assert len(result["cases"]) == 5


def _html_images(html: str, out_dir) -> dict[str, str]:
    """alt -> src of every <img>; each src must be an embedded PNG or a relative file that exists."""
    import re

    imgs = dict(re.findall(r'<img alt="([^"]*)" src="([^"]*)"', html))
    for alt, src in imgs.items():
        if not src.startswith("data:image/png;base64,"):
            assert "://" not in src and (out_dir / src).is_file(), (alt, src[:60])
    return imgs


def test_done_when_cli_sim_then_diagnose(tmp_path):
    """Issue 7's 'Done when': `wrench sim ... --effects "coulomb(j2=1.5),sensor_gain(j4=1.04)"` then
    `wrench diagnose --robot iiwa7 --real REC --out DIR` names those two effects, their parameters and the shrink,
    and report.html is self-contained with the breakdown tables and the before/after plots."""
    from typer.testing import CliRunner

    from service.cli import app

    runner = CliRunner()
    rec = tmp_path / "real.parquet"
    res = runner.invoke(app, ["sim", "excitation", "--robot", "iiwa7", "--n", "2", "--seed", "4", "--effects",
                              f"coulomb(j2=1.5),sensor_gain(j4=1.04),{NOISE}", "--out", str(rec)])
    assert res.exit_code == 0, res.output
    out = tmp_path / "diag"
    res = runner.invoke(app, ["diagnose", "--robot", "iiwa7", "--real", str(rec), "--out", str(out)])
    assert res.exit_code == 0, res.output
    data = json.loads((out / "report.json").read_text())
    assert sorted(e["name"] for e in data["effects"]) == ["coulomb", "sensor_gain"]
    params = {(e["name"], p["key"]): p for e in data["effects"] for p in e["params"]}
    assert set(params) == {("coulomb", "j2"), ("sensor_gain", "j4")}
    assert params["coulomb", "j2"]["value"] == pytest.approx(1.5, rel=0.1)
    assert params["sensor_gain", "j4"]["value"] == pytest.approx(1.04, rel=0.1 * 0.04)  # 10 % of the gain error
    assert params["coulomb", "j2"]["identified"] and params["sensor_gain", "j4"]["identified"]
    shrink = data["shrink"]["shrink"]
    assert shrink[1] > 0.8 and shrink[3] > 0.8
    assert data["verdict"]["status"] == "explained"
    html = (out / "report.html").read_text()
    imgs = _html_images(html, out)
    assert {"breakdown", "rms_per_joint", "residual_time", "ranking", "wrench"} <= set(imgs)
    for heading in ("Where the gap lies", "Which effect causes it", "How far it shrinks", "<h3>reach",
                    "<h3>velocity", "<h3>time", "coulomb(j2=", "sensor_gain(j4="):
        assert heading in html, heading
    assert html.count("<table") >= 8
    assert "<script" not in html and "<link" not in html


def _write_bare_csv(path, rec: Recording, noise: float, wrench: bool) -> None:
    """A recording as a user's logger would write it: a CSV with only documented columns, no metadata at all."""
    rng = np.random.default_rng(2)
    cols = [np.asarray(rec.t), np.asarray(rec.episode)]
    head = ["t", "episode"]
    q, tau = np.asarray(rec.q), np.asarray(rec.tau)
    for j in range(q.shape[1]):
        cols.append(q[:, j])
        head.append(f"q_{j + 1}")
    for j in range(q.shape[1]):
        cols.append(tau[:, j] + rng.normal(0.0, noise, len(tau)))
        head.append(f"tau_{j + 1}")
    if wrench:
        W = np.asarray(rec.wrench)
        for k, name in enumerate(("f_x", "f_y", "f_z", "m_x", "m_y", "m_z")):
            cols.append(W[:, k])
            head.append(name)
    np.savetxt(path, np.column_stack(cols), delimiter=",", header=",".join(head), comments="", fmt="%.10g")


def test_hand_written_csv_without_any_metadata(iiwa7, tmp_path):
    """No qd, no qdd, no metadata line: the CLI reads the documented columns and names the two effects; without
    the wrench columns the unknown pushes are the remainder, and the report says where (the pushed episodes)."""
    from typer.testing import CliRunner

    from service.cli import app

    sim = excitation_recording(iiwa7, "coulomb(j2=1.5),sensor_gain(j4=1.04)", seed=7, contact_fraction=0.5)
    contact = np.asarray(sim.extra["x_contact"]) > 0
    assert 0 < contact.mean() < 0.5
    runner = CliRunner()
    for wrench in (True, False):
        path = tmp_path / f"user_{wrench}.csv"
        _write_bare_csv(path, sim, 0.005, wrench)
        assert path.read_text().splitlines()[0].startswith("t,episode,q_1")
        out = tmp_path / f"d_{wrench}"
        res = runner.invoke(app, ["diagnose", "--robot", "iiwa7", "--real", str(path), "--out", str(out)])
        assert res.exit_code == 0, res.output
        data = json.loads((out / "report.json").read_text())
        assert data["recording"]["qdd"] == "derived" and data["recording"]["derived"] == ["qd", "qdd"]
        # the default cut-off: a tenth of the file's sample rate, 50 Hz at most
        assert data["recording"]["derivation"]["cutoff_hz"] == pytest.approx(0.1 * data["recording"]["rate_hz"])
        assert "derived from the joint positions: qd, qdd (qd, qdd from q: Butterworth order 4 zero-phase" in \
            " ".join(res.output.split())
        names = sorted(e["name"] for e in data["effects"])
        if wrench:
            assert names == ["coulomb", "sensor_gain"]
            assert data["verdict"]["status"] == "explained"
            gain = next(p["value"] for e in data["effects"] for p in e["params"] if p["key"] == "j4")
            assert gain == pytest.approx(1.04, abs=0.004)
        else:
            assert any("no ground-truth wrench" in n for n in data["notes"])
            assert data["verdict"]["status"] == "unexplained"
            time_cells = [c for c in data["remainder"]["breakdown"]["time"] if c["share"] > 0.5]
            assert time_cells, "the remainder should sit in the pushed episode"


def test_static_friction_settling_fraction_is_reported_not_identifiable(iiwa7):
    """Static poses: the friction held at rest is level · approach · U, U random per pose and recorded nowhere.

    Only the mean is fitted (held = level / 2); the remainder U - 1/2 leaves RMS level / sqrt(12), so the shrink at
    those joints is about 50 %, and the report says why instead of calling the remainder unexplained.
    """
    rec = get_scenarios()["random-wrench"].generate(iiwa7, 1500, 9, parse_effects(
        "coulomb(j2=2.0,j4=1.2),noise(all=0.004)", iiwa7), lambda a, b: None)
    report = diagnose(rec, iiwa7)
    assert report.named == ["coulomb"]
    ni = report.data["not_identifiable"]
    assert len(ni) == 1 and ni[0]["joints"] == ["j2", "j4"]
    expected = np.asarray(ni[0]["expected_rms"])
    assert expected[[1, 3]] == pytest.approx(np.array([2.0, 1.2]) / np.sqrt(12.0), rel=0.15)
    shrink = np.asarray(report.data["shrink"]["shrink"])
    assert np.all((shrink[[1, 3]] > 0.35) & (shrink[[1, 3]] < 0.6))
    assert report.verdict == "explained"
    assert report.data["verdict"]["settling_joints"] == ["j2", "j4"]


def test_selftest_scores_static_friction_on_its_identifiable_part(iiwa7):
    """The selftest's not-identifiable part of a static Coulomb gap: level · approach · (U - 1/2), a quarter of
    the squared gap (E[(U - 1/2)²] / E[U²] = (1/12) / (1/3))."""
    from service.diagnosis.selftest import _detectability, _generate, _resim, noise_std

    hidden = parse_effects("coulomb(j3=1.5)", iiwa7)
    floor = parse_effects("noise(all=0.004)", iiwa7)
    real = _generate(iiwa7, "random-wrench", hidden + floor, 5, 2000)
    status, part = _detectability(real, iiwa7, hidden, floor, 5, True, 2000)
    assert status == {"coulomb": "detectable"}
    clean = _resim(real, iiwa7, hidden, 5, 2000)
    gap = clean - _resim(real, iiwa7, [], 5, 2000)
    assert np.sum(part[:, 2] ** 2) / np.sum(gap[:, 2] ** 2) == pytest.approx(0.25, abs=0.04)
    assert np.allclose(part[:, [0, 1, 3, 4, 5, 6]], 0.0, atol=1e-9)
    assert noise_std(iiwa7, floor)[2] == pytest.approx(0.004)


def test_library_effect_beside_an_out_of_library_disturbance(iiwa7):
    """A viscous friction the library has plus a disturbance periodic in time it lacks: viscous is named with its
    value, nothing else is, and the disturbance's joints stay unexplained."""
    rec = excitation_recording(iiwa7, f"viscous(j3=2.0),{NOISE}", seed=12)
    vib = PeriodicDisturbance(amp=np.array([0.5, 0.7, 0.0, 0.4, 0.0, 0.0, 0.0]), freq_hz=5.9,
                              phase=np.linspace(0, 3, 7))
    rec = dataclasses.replace(rec, tau=np.asarray(rec.tau) + vib.signal(rec), effects=None)
    report = diagnose(rec, iiwa7)
    assert report.named == ["viscous"]
    assert report.effect("viscous")["spec"].startswith("viscous(j3=")
    assert _param(report, "viscous", "j3") == pytest.approx(2.0, rel=0.05)
    assert report.verdict == "unexplained"
    assert {"j1", "j2", "j4"} <= set(report.data["verdict"]["joints"])
    assert "j3" not in report.data["verdict"]["joints"]


@dataclasses.dataclass(frozen=True)
class _MotorMeshRipple:
    """channel_k += amp_k sin(m gear_k q_k + phase_k), m cycles per motor turn (`cycles_per_motor_turn`).

    `random` draws amp and phase as the selftest's earlier out-of-library probe did (two cycles per motor turn), so a
    selftest stream drawn with it reproduces those cases. Three cycles per motor turn is a period the diagnosis does
    not offer (it offers one and two): outside the library.
    """

    amp: np.ndarray
    z: np.ndarray
    phase: np.ndarray

    cycles_per_motor_turn = 3.0

    @staticmethod
    def random(robot, rng):
        from service.sim.effects.sensor import channel_range

        gear = robot.sensing.gear_ratio
        ratio = np.asarray(gear, float) if gear is not None else rng.uniform(80.0, 160.0, robot.dof)
        return _MotorMeshRipple(amp=rng.uniform(0.002, 0.01, robot.dof) * channel_range(robot),
                                z=_MotorMeshRipple.cycles_per_motor_turn * ratio,
                                phase=rng.uniform(0, 2 * np.pi, robot.dof))

    def signal(self, rec):
        return self.amp * np.sin(self.z * np.asarray(rec.q) + self.phase)


@pytest.mark.slow
def test_heldout_confirmation_withdraws_projections_of_a_ripple(monkeypatch):
    """heavy6 repeating one working trajectory with a ripple three times per motor turn, a period the library does
    not offer (selftest seed 2, out-of-library case 33 of the earlier mesh-ripple probe): friction, hysteresis,
    offset and viscous columns fit a few % of the ripple, significantly on the fitting blocks because every
    repetition shows the same ripple; the held-out confirmation withdraws them."""
    import service.diagnosis.api as api
    import service.diagnosis.selftest as selftest
    from service.diagnosis.selftest import case_recording, draw_case

    monkeypatch.setattr(selftest, "PeriodicDisturbance", _MotorMeshRipple)
    rng = np.random.default_rng([2, 2024])
    for _ in range(33):
        draw_case(rng, True)
    draw = draw_case(rng, True)
    assert (draw.robot.id, draw.scenario) == ("heavy6", "heavy-payload")
    real, _ = case_recording(draw)
    report = diagnose(real, draw.robot, seed=33)
    assert report.named == [] and report.verdict == "unexplained"
    assert any(d["why"].startswith("withdrawn") for d in report.data["selection"]["dropped"])
    monkeypatch.setattr(api, "WITHDRAW_FRACTION", 0.0)
    assert diagnose(real, draw.robot, seed=33).named != []


@pytest.mark.slow
def test_motor_side_ripple_on_the_slow_heavy_arm(monkeypatch):
    """The same heavy6 case with the ripple twice per motor turn (2 x its stated gear ratios): heavy6 moves slowly
    enough for its 50 Hz recording to resolve 640 cycles per joint turn, and the ripple is named at every revolute
    joint with its period and amplitude (N·m = A x K_T x gear)."""
    import service.diagnosis.selftest as selftest
    from service.diagnosis.selftest import case_recording, draw_case

    monkeypatch.setattr(selftest, "PeriodicDisturbance", _MotorMeshRipple)
    monkeypatch.setattr(_MotorMeshRipple, "cycles_per_motor_turn", 2.0)
    rng = np.random.default_rng([2, 2024])
    for _ in range(33):
        draw_case(rng, True)
    draw = draw_case(rng, True)
    real, _ = case_recording(draw)
    report = diagnose(real, draw.robot, seed=33)
    assert report.named == ["gear_ripple"]
    p = {q["key"]: q for q in report.effect("gear_ripple")["params"]}
    true_Nm = draw.hidden[0].amp * draw.robot.sensing.current_to_torque
    for k in np.flatnonzero(~np.asarray(draw.robot.is_prismatic)):
        assert p[f"cycles_per_rev_j{k + 1}"]["value"] == pytest.approx(draw.hidden[0].z[k])
        lo, hi = p[f"amplitude_j{k + 1}"]["ci95"]
        assert lo <= true_Nm[k] <= hi
