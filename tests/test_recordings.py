"""The recording format: round trips, validation messages, derived channels, slicing and concatenation."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from service.errors import JointCountMismatch, RecordingError, UnknownRobot
from service.recordings import (
    LEVEL_BASE_GRAVITY,
    METADATA_KEY,
    Recording,
    concat,
    load_recording,
    save_recording,
)
from service.robots import get_robot

ARRAY_FIELDS = ("t", "episode", "q", "qd", "qdd", "tau", "cur", "gravity", "load_mass", "load_com", "wrench",
                "ft", "tendon_pos", "tendon_tension")


def full_recording(robot_id: str = "iiwa7", n: int = 50, seed: int = 0) -> Recording:
    """Every channel present, random full-precision float64 values, two episodes."""
    rng = np.random.default_rng(seed)
    dof = get_robot(robot_id).dof
    t = np.concatenate([np.sort(rng.uniform(0, 1, n // 2)), np.sort(rng.uniform(0, 1, n - n // 2))])
    episode = np.repeat([3, 7], [n // 2, n - n // 2])
    return Recording.from_arrays(
        robot=robot_id, t=t, episode=episode,
        q=rng.standard_normal((n, dof)), qd=rng.standard_normal((n, dof)), qdd=rng.standard_normal((n, dof)),
        tau=rng.standard_normal((n, dof)) * 1e3, cur=rng.standard_normal((n, dof)) * 1e-7,
        gravity=rng.standard_normal((n, 3)), load_mass=rng.uniform(0, 5, n),
        load_com=rng.standard_normal((n, 3)),
        wrench=rng.standard_normal((n, 6)), ft=rng.standard_normal((n, 6)),
        tendon_pos=rng.standard_normal((n, 2)), tendon_tension=rng.standard_normal((n, 2)),
        extra={"x_temperature": rng.standard_normal(n)},
        source="unit test\nsecond line", effects="friction(coulomb=0.5)",
        scenario={"name": "push", "k": [1, 2]},
        units={"x_temperature": "degC"},
    )


def minimal_recording(robot_id: str = "iiwa7", n: int = 20) -> Recording:
    dof = get_robot(robot_id).dof
    t = np.linspace(0.0, 1.0, n)
    return Recording.from_arrays(robot=robot_id, t=t, q=np.outer(t, np.arange(1, dof + 1)),
                                 tau=np.ones((n, dof)))


def assert_same(a: Recording, b: Recording) -> None:
    for name in ARRAY_FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None), name
        if x is not None:
            assert x.dtype == y.dtype, name
            assert np.array_equal(x, y), name  # exact: no rounding allowed
    assert dict(a.extra).keys() == dict(b.extra).keys()
    for name in a.extra:
        assert np.array_equal(a.extra[name], b.extra[name])
    assert (a.robot, a.source, a.effects, a.scenario, a.derived) == (b.robot, b.source, b.effects, b.scenario,
                                                                     b.derived)
    assert dict(a.units) == dict(b.units)


# --- round trips -------------------------------------------------------------------------------------------


@pytest.mark.parametrize("suffix", [".parquet", ".csv"])
def test_round_trip_is_exact(tmp_path: Path, suffix: str) -> None:
    rec = full_recording()
    path = save_recording(rec, tmp_path / f"rec{suffix}")
    back = load_recording(path)
    assert_same(rec, back)
    assert back.derived == frozenset()
    assert back.units["tau_1"] == "N·m" and back.units["x_temperature"] == "degC"


def test_parquet_stores_float64_and_metadata(tmp_path: Path) -> None:
    path = save_recording(full_recording(), tmp_path / "rec.parquet")
    table = pq.read_table(path)
    assert table.schema.field("q_1").type == pa.float64()
    assert table.schema.field("episode").type == pa.int64()
    meta = json.loads(table.schema.metadata[METADATA_KEY])
    assert meta["robot"] == "iiwa7" and meta["format_version"] == 1
    assert meta["units"]["q_1"] == "rad" and meta["units"]["g_z"] == "m/s^2"
    assert meta["scenario"] == {"name": "push", "k": [1, 2]}


@pytest.mark.parametrize("suffix", [".parquet", ".csv"])
def test_defaults_are_recorded_and_survive_a_round_trip(tmp_path: Path, suffix: str) -> None:
    rec = minimal_recording()
    assert rec.derived == {"qd", "gravity", "episode"}
    assert np.array_equal(rec.gravity, np.tile(LEVEL_BASE_GRAVITY, (rec.n_samples, 1)))
    assert np.array_equal(rec.episode, np.zeros(rec.n_samples, dtype=np.int64))
    back = load_recording(save_recording(rec, tmp_path / f"rec{suffix}"))
    assert_same(rec, back)


def test_prismatic_joint_units() -> None:
    robot = get_robot("heavy6")
    prismatic = [i for i, kind in enumerate(robot.joint_types) if kind == "prismatic"]
    assert prismatic, "heavy6 has a prismatic joint 3"
    rec = minimal_recording("heavy6")
    for i in range(robot.dof):
        want = ("m", "m/s", "N") if i in prismatic else ("rad", "rad/s", "N·m")
        assert (rec.units[f"q_{i + 1}"], rec.units[f"qd_{i + 1}"], rec.units[f"tau_{i + 1}"]) == want


def test_csv_metadata_comments_and_robot_from_caller(tmp_path: Path) -> None:
    path = tmp_path / "hand.csv"
    header = "t,q_1,q_2,q_3,q_4,q_5,q_6,q_7,tau_1,tau_2,tau_3,tau_4,tau_5,tau_6,tau_7,x_note"
    rows = "\n".join(",".join([str(0.1 * k)] + ["0.5"] * 14 + [str(k)]) for k in range(4))
    meta = "# robot: iiwa7\n# source: bench A\n# source: run 2\n#\n# scenario: static\n"
    path.write_text(f"{meta}{header}\n{rows}\n")
    rec = load_recording(path)
    assert rec.robot == "iiwa7" and rec.source == "bench A\nrun 2" and rec.scenario == "static"
    assert rec.extra["x_note"].tolist() == [0.0, 1.0, 2.0, 3.0]
    bare = tmp_path / "bare.csv"
    bare.write_text(f"{header}\n{rows}\n")
    assert load_recording(bare, robot="iiwa7").robot == "iiwa7"


def test_validate_robot_false_accepts_an_unregistered_robot(tmp_path: Path) -> None:
    path = tmp_path / "other.csv"
    path.write_text("# robot: my_custom_arm\nt,q_1,q_2,tau_1,tau_2\n0,0,0,1,1\n0.1,0.1,0.2,1,1\n")
    rec = load_recording(path, validate_robot=False)
    assert rec.robot == "my_custom_arm" and rec.dof == 2
    with pytest.raises(UnknownRobot, match="my_custom_arm"):
        load_recording(path)


# --- derived velocity --------------------------------------------------------------------------------------


@pytest.mark.parametrize("uniform", [True, False])
def test_derived_qd_matches_the_analytic_derivative(uniform: bool) -> None:
    rng = np.random.default_rng(1)
    dof = get_robot("iiwa7").dof
    n = 1000
    dt = 1e-3
    t = np.arange(n) * dt if uniform else np.cumsum(rng.uniform(0.5 * dt, 1.5 * dt, n))
    amp, omega, phase = rng.uniform(0.2, 1.0, dof), rng.uniform(1.0, 6.0, dof), rng.uniform(0, 6, dof)
    # Two episodes, the second offset by 1 rad: a derivative taken across the boundary would be ~1000 rad/s.
    episode = np.repeat([0, 1], n // 2)
    q = amp * np.sin(omega * t[:, None] + phase) + episode[:, None] * 1.0
    qd_true = amp * omega * np.cos(omega * t[:, None] + phase)
    rec = Recording.from_arrays(robot="iiwa7", t=t, q=q, tau=np.zeros((n, dof)), episode=episode)
    assert "qd" in rec.derived
    err = np.abs(rec.qd - qd_true)
    # The 50 Hz zero-phase low-pass passes these <= 1 Hz sines unchanged; the central differences err by
    # (w h)²/6 |qd| <= 3.6e-5 rad/s; the fitted end padding keeps the ends as close (measured 2.6e-5 rad/s).
    # (First-order ends would give h/2 |q''| ≈ 2e-2 rad/s, scipy's plain odd padding 0.05-0.4 rad/s: both fail.)
    assert err.max() < 5e-4, err.max()
    assert np.abs(qd_true).max() > 1.0  # the test is not trivially passed by small velocities


def test_given_qd_is_not_replaced() -> None:
    n, dof = 10, get_robot("iiwa7").dof
    qd = np.full((n, dof), 42.0)
    rec = Recording.from_arrays(robot="iiwa7", t=np.arange(n) * 0.1, q=np.zeros((n, dof)), qd=qd,
                                tau=np.zeros((n, dof)))
    assert "qd" not in rec.derived and np.array_equal(rec.qd, qd)


def test_single_sample_episode_cannot_derive_qd() -> None:
    dof = get_robot("iiwa7").dof
    with pytest.raises(RecordingError, match=r"episode 1 has a single sample \(row 2\)"):
        Recording.from_arrays(robot="iiwa7", t=[0.0, 0.1, 0.0], episode=[0, 0, 1], q=np.zeros((3, dof)),
                              tau=np.zeros((3, dof)))


# --- validation: every bad input names the column and the problem ------------------------------------------


Table = tuple[list[str], list[list[object]]]


def _csv(header: list[str], rows: list[list[object]], robot: str | None = "iiwa7",
         extra_meta: str = "") -> str:
    meta = f"# robot: {robot}\n" if robot else ""
    return meta + extra_meta + ",".join(header) + "\n" + "\n".join(",".join(map(str, r)) for r in rows) + "\n"


def _good(n_joints: int = 7, n_rows: int = 4) -> tuple[list[str], list[list[object]]]:
    header = ["t"] + [f"q_{i}" for i in range(1, n_joints + 1)] + [f"tau_{i}" for i in range(1, n_joints + 1)]
    rows = [[0.1 * k] + [0.01 * k] * n_joints + [1.0] * n_joints for k in range(n_rows)]
    return header, rows


def _without(header: list[str], rows: list[list[object]], column: str) -> Table:
    i = header.index(column)
    return header[:i] + header[i + 1:], [r[:i] + r[i + 1:] for r in rows]


def _drop(header: list[str], rows: list[list[object]], prefix: str) -> Table:
    for column in [c for c in header if c.startswith(prefix)]:
        header, rows = _without(header, rows, column)
    return header, rows


def _with(header: list[str], rows: list[list[object]], column: str, values: list[object]):
    return header + [column], [r + [v] for r, v in zip(rows, values, strict=True)]


def _set(header: list[str], rows: list[list[object]], column: str, row: int, value: object):
    rows = [list(r) for r in rows]
    rows[row][header.index(column)] = value
    return header, rows


def _bad_cases():
    h, r = _good()
    g = _good(n_joints=7)
    return [
        ("missing t", _csv(*_without(h, r, "t")), "'t'", "required column missing"),
        ("no q at all", _csv(*_drop(h, r, "q_")), "'q_1'", "required columns q_1..q_n"),
        ("gap in q", _csv(*_without(h, r, "q_3")), "'q_3'", "complete set q_1..q_7"),
        ("short qd set", _csv(*_with(*_with(*g, "qd_1", [0] * 4), "qd_2", [0] * 4)), "'qd_3'",
         "recording has 7 joints"),
        ("tau set too long", _csv(*_with(*g, "tau_8", [0] * 4)), "'tau_8'", "recording has 7 joints"),
        ("NaN", _csv(*_set(h, r, "tau_2", 3, "nan")), "'tau_2'", "NaN at row 3"),
        ("Inf", _csv(*_set(h, r, "q_5", 1, "-inf")), "'q_5'", "Inf at row 1"),
        ("empty cell", _csv(*_set(h, r, "q_2", 2, "")), "'q_2'", "missing value (empty or null) at row 2"),
        ("non-numeric", _csv(*_set(h, r, "q_2", 1, "abc")), "'q_2'", "non-numeric value 'abc' at row 1"),
        ("t repeats", _csv(*_set(h, r, "t", 2, 0.1)), "'t'",
         "not strictly increasing within episode 0 at row 2"),
        ("t decreases", _csv(*_set(h, r, "t", 3, 0.0)), "'t'", "at row 3"),
        ("unknown column", _csv(*_with(h, r, "temperature", [1] * 4)), "'temperature'",
         "unknown column; the format has"),
        ("zero index", _csv(*_with(h, r, "q_0", [1] * 4)), "'q_0'", "numbered from 1"),
        ("no effort", _csv(*_drop(h, r, "tau_")), "'tau_1'", "no joint effort"),
        ("half gravity", _csv(*_with(*_with(h, r, "g_x", [0] * 4), "g_y", [0] * 4)), "'g_z'",
         "must all be present or all absent"),
        ("com without mass", _csv(*_with(*_with(*_with(h, r, "load_com_x", [0] * 4), "load_com_y", [0] * 4),
                                         "load_com_z", [0] * 4)), "'load_mass'", "without the load mass"),
        ("interleaved episodes", _csv(*_with(h, r, "episode", [0, 1, 0, 1])), "'episode'",
         "episode 0 starts again at row 2"),
        ("fractional episode", _csv(*_with(h, r, "episode", [0, 0, 0.5, 1])), "'episode'",
         "non-integer value 0.5 at row 2"),
        ("wrong unit", _csv(h, r, extra_meta='# units: {"q_1": "deg"}\n'), "'q_1'",
         "unit 'deg' but the format requires 'rad'"),
        ("stale unit", _csv(h, r, extra_meta='# units: {"qdd_1": "rad/s^2"}\n'), "'qdd_1'",
         "not a column of the recording"),
        ("no robot", _csv(h, r, robot=None), "no robot id", "pass robot="),
        ("unknown metadata key", _csv(h, r, extra_meta="# operator: bob\n"), "comment line 2", "key one of"),
        ("future version", _csv(h, r, extra_meta="# format_version: 2\n"), "format_version 2",
         "is not supported"),
        ("ragged row", _csv(h, r).replace("\n0.2,", "\n0.2,0,"), "CSV parse error", "Expected 15 columns"),
        ("header only", _csv(h, []), "'t'", "no samples"),
    ]


@pytest.mark.parametrize(("text", "column", "fragment"), [c[1:] for c in _bad_cases()],
                         ids=[c[0] for c in _bad_cases()])
def test_bad_csv_gives_a_clear_error(tmp_path: Path, text: str, column: str, fragment: str) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(RecordingError) as info:
        load_recording(path)
    message = str(info.value)
    assert str(path) in message
    assert column in message, message
    assert fragment in message, message


def test_good_csv_of_the_bad_cases_loads(tmp_path: Path) -> None:
    # The bad cases above are each one edit away from this file: it must load, or they would prove nothing.
    path = tmp_path / "good.csv"
    h, r = _good()
    path.write_text(_csv(*_with(h, r, "episode", [0, 0, 1, 1])))
    rec = load_recording(path)
    assert rec.n_samples == 4 and rec.dof == 7 and rec.episode.tolist() == [0, 0, 1, 1]


def test_time_may_restart_in_a_new_episode(tmp_path: Path) -> None:
    path = tmp_path / "eps.csv"
    h, r = _good()
    h, r = _with(h, r, "episode", [0, 0, 1, 1])
    h, r = _set(h, r, "t", 2, 0.0)
    path.write_text(_csv(h, r))
    assert load_recording(path).t.tolist() == [0.0, 0.1, 0.0, 0.30000000000000004]


def test_unknown_robot(tmp_path: Path) -> None:
    path = tmp_path / "r.csv"
    path.write_text(_csv(*_good(), robot="no_such_arm"))
    with pytest.raises(UnknownRobot, match="no_such_arm"):
        load_recording(path)


def test_joint_count_mismatch(tmp_path: Path) -> None:
    path = tmp_path / "r.csv"
    path.write_text(_csv(*_good(n_joints=6)))
    with pytest.raises(JointCountMismatch, match=r"q_1..q_6 for robot 'iiwa7': expected 7 joint values, "
                                                 "got 6"):
        load_recording(path)


def test_robot_conflict(tmp_path: Path) -> None:
    path = tmp_path / "r.csv"
    path.write_text(_csv(*_good()))
    with pytest.raises(RecordingError, match="the file says robot 'iiwa7' but robot='panda' was given"):
        load_recording(path, robot="panda")


def test_prismatic_unit_checked_against_the_robot(tmp_path: Path) -> None:
    rec = minimal_recording("heavy6")
    path = save_recording(rec, tmp_path / "h.parquet")
    table = pq.read_table(path)
    meta = json.loads(table.schema.metadata[METADATA_KEY])
    prismatic = get_robot("heavy6").joint_types.index("prismatic") + 1
    meta["units"][f"q_{prismatic}"] = "rad"
    pq.write_table(table.replace_schema_metadata({METADATA_KEY: json.dumps(meta)}), path)
    with pytest.raises(RecordingError, match=rf"column 'q_{prismatic}': unit 'rad' but the format requires "
                                             "'m'"):
        load_recording(path)


def test_parquet_non_numeric_and_unknown_columns(tmp_path: Path) -> None:
    cols = minimal_recording().to_columns()
    path = tmp_path / "p.parquet"
    pq.write_table(pa.table({**cols, "x_label": pa.array(["a"] * len(cols["t"]))}), path)
    with pytest.raises(RecordingError, match=r"column 'x_label': non-numeric column \(type string\)"):
        load_recording(path, robot="iiwa7")
    pq.write_table(pa.table({**cols, "f_x_error": cols["t"]}), path)
    with pytest.raises(RecordingError, match="column 'f_x_error': unknown column"):
        load_recording(path, robot="iiwa7")


def test_parquet_metadata_problems(tmp_path: Path) -> None:
    path = save_recording(minimal_recording(), tmp_path / "m.parquet")
    table = pq.read_table(path)
    pq.write_table(table.replace_schema_metadata({METADATA_KEY: b"{not json"}), path)
    with pytest.raises(RecordingError, match="metadata b'wrench' is not valid JSON"):
        load_recording(path)
    meta = b'{"robot": "iiwa7", "colour": "red"}'
    pq.write_table(table.replace_schema_metadata({METADATA_KEY: meta}), path)
    with pytest.raises(RecordingError, match="metadata key 'colour' is not part of format version 1"):
        load_recording(path)
    # No wrench metadata at all (a table written by another tool): the caller names the robot.
    pq.write_table(table.replace_schema_metadata(None), path)
    assert load_recording(path, robot="iiwa7").robot == "iiwa7"


def test_bad_suffix_and_missing_file(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="unknown file type '.txt'"):
        save_recording(minimal_recording(), tmp_path / "r.txt")
    with pytest.raises(RecordingError, match="file does not exist"):
        load_recording(tmp_path / "absent.parquet")


def test_from_arrays_validates_like_the_loader() -> None:
    n, dof = 5, get_robot("iiwa7").dof
    t, q = np.arange(n) * 0.1, np.zeros((n, dof))
    with pytest.raises(RecordingError, match=r"column 'tau_1': length 4, expected 5 \(the length of t\)"):
        Recording.from_arrays(robot="iiwa7", t=t, q=q, tau=np.zeros((n - 1, dof)))
    with pytest.raises(RecordingError, match=r"column 'q_4': NaN at row 2"):
        q_bad = q.copy()
        q_bad[2, 3] = np.nan
        Recording.from_arrays(robot="iiwa7", t=t, q=q_bad, tau=q)
    with pytest.raises(RecordingError, match=r"column 'x_tag': non-numeric column \(dtype <U1\)"):
        Recording.from_arrays(robot="iiwa7", t=t, q=q, tau=q, extra={"x_tag": np.array(list("abcde"))})
    with pytest.raises(RecordingError, match="column 'tag': unknown column"):
        Recording.from_arrays(robot="iiwa7", t=t, q=q, tau=q, extra={"tag": t})
    with pytest.raises(JointCountMismatch):
        Recording.from_arrays(robot="iiwa7", t=t, q=q[:, :6], tau=q[:, :6])
    with pytest.raises(RecordingError, match="column 'wrench': expected 6 columns"):
        Recording.from_arrays(robot="iiwa7", t=t, q=q, tau=q, wrench=np.zeros((n, 3)))


def test_from_arrays_copies_and_freezes() -> None:
    n, dof = 5, get_robot("iiwa7").dof
    q = np.zeros((n, dof))
    rec = Recording.from_arrays(robot="iiwa7", t=np.arange(n) * 0.1, q=q, tau=q, gravity=[0.0, 0.0, -9.81],
                                load_mass=2.0, load_com=[0.0, 0.0, 0.1])
    q[0, 0] = 1.0
    assert rec.q[0, 0] == 0.0
    with pytest.raises(ValueError):
        rec.q[0, 0] = 1.0
    assert rec.gravity.shape == (n, 3) and "gravity" not in rec.derived
    assert rec.load_mass.tolist() == [2.0] * n and rec.load_com[:, 2].tolist() == [0.1] * n


# --- slice and concat --------------------------------------------------------------------------------------


def test_slice_by_mask_and_indices() -> None:
    rec = full_recording(n=20)
    part = rec.slice(rec.episode == 7)
    assert part.n_samples == 10 and set(part.episode.tolist()) == {7}
    assert np.array_equal(part.wrench, rec.wrench[10:]) and np.array_equal(part.extra["x_temperature"],
                                                                            rec.extra["x_temperature"][10:])
    assert np.array_equal(rec.slice([0, 2, 4]).q, rec.q[[0, 2, 4]])
    assert part.source == rec.source and part.derived == rec.derived
    with pytest.raises(RecordingError, match="'t': not strictly increasing"):
        rec.slice([4, 2, 0])
    with pytest.raises(RecordingError, match="selection is empty"):
        rec.slice(np.zeros(rec.n_samples, dtype=bool))
    assert [ep for ep, _ in rec.episodes()] == [3, 7]


def test_concat_renumbers_episodes_and_checks_channels() -> None:
    a, b = minimal_recording(n=10), minimal_recording(n=6)
    both = concat([a, b])
    assert both.n_samples == 16 and both.episode.tolist() == [0] * 10 + [1] * 6
    assert np.array_equal(both.q, np.vstack([a.q, b.q])) and both.derived == a.derived
    with pytest.raises(RecordingError, match="column 'qdd': recording 1 and recording 0 differ"):
        concat([minimal_recording(), full_recording()])
    with pytest.raises(RecordingError, match="robot .iiwa14."):
        concat([minimal_recording(), minimal_recording("iiwa14")])
