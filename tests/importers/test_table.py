"""Table import by a YAML column map: validation, joins, conversions, wrench frame and sign, the hopper log."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import yaml
from typer.testing import CliRunner

from service.errors import ImportError_, RecordingError
from service.importers.table import import_table, load_map, parse_map, table_recording
from service.physics.core import Physics
from service.recordings import load_recording
from service.robots import get_robot

REPO = Path(__file__).resolve().parents[2]
HOPPER_MAP = REPO / "docs" / "examples" / "hopper" / "import.yaml"
HOPPER_DATA = REPO.parent / "shared" / "data" / "hopper_teststand"


def write_map(tmp_path: Path, spec: dict, name: str = "map.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(spec, sort_keys=False, allow_unicode=True))
    return path


def write_ws(path: Path, rows: list[list[float]], header: list[str] | None = None) -> Path:
    lines = ([" ".join(header)] if header else []) + ["\t\t".join(repr(float(v)) for v in row) for row in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def two_file_log(tmp_path: Path) -> tuple[dict, np.ndarray]:
    """A 7-joint log in two headerless whitespace files that overlap on ticks 12..19 (of 10..19 and 12..23)."""
    rng = np.random.default_rng(0)
    q = rng.normal(size=(14, 7))
    tau = rng.normal(size=(14, 7))
    write_ws(tmp_path / "pos.dat", [[10 + i, *q[i]] for i in range(10)])
    write_ws(tmp_path / "eff.dat", [[12 + i, *tau[i]] for i in range(12)])
    spec = {
        "sources": {
            "pos": {"path": "pos.dat", "format": "whitespace", "header": False,
                    "names": ["tick"] + [f"j{k}" for k in range(1, 8)]},
            "eff": {"path": "eff.dat", "format": "whitespace", "header": False,
                    "names": ["tick"] + [f"j{k}" for k in range(1, 8)]},
        },
        "join": {"key": "tick"},
        "time": {"tick": "pos.tick", "rate_hz": 100.0},
        "columns": {**{f"q_{k}": f"pos.j{k}" for k in range(1, 8)},
                    **{f"tau_{k}": f"eff.j{k}" for k in range(1, 8)}},
    }
    return spec, np.hstack([q, tau])


# --- map validation: errors name the key -------------------------------------------------------------------

@pytest.mark.parametrize(("change", "key"), [
    (lambda m: m["sources"]["pos"].update(format="xlsx"), "sources.pos.format"),
    (lambda m: m["sources"]["pos"].update(colour="red"), "sources.pos.colour"),
    (lambda m: m["sources"]["pos"].pop("names"), "sources.pos"),
    (lambda m: m.update(join=None), "join"),
    (lambda m: m["time"].update(rate_hz=-1.0), "time.rate_hz"),
    (lambda m: m["time"].pop("rate_hz"), "time"),
    (lambda m: m["columns"].update(temperature="pos.j1"), "columns"),
    (lambda m: m["columns"].update(f_x="pos.j1"), "columns"),
    (lambda m: m["columns"].update(q_1={"from": "pos.j1", "scale": "big"}), "columns.q_1.scale"),
    (lambda m: m.update(wrench={"frame": "world", "sign": "up", "force": ["a", "b", "c"],
                                "moment": "point_contact"}), "wrench.sign"),
    (lambda m: m.update(wrench={"frame": "world", "sign": "on_robot", "force": ["a", "b"],
                                "moment": "point_contact"}), "wrench.force"),
    (lambda m: m.update(extra_key=1), "extra_key"),
])
def test_map_errors_name_the_key(tmp_path, change, key):
    spec, _ = two_file_log(tmp_path)
    change(spec)
    with pytest.raises(ImportError_) as err:
        load_map(write_map(tmp_path, spec))
    assert f"{key}:" in str(err.value) or f"{key}." in str(err.value), str(err.value)


def test_yaml_on_as_join_key_is_explained():
    with pytest.raises(ImportError_, match="YAML reads the word 'on' as true"):
        parse_map(yaml.safe_load("sources: {a: {path: x, format: csv}, b: {path: y, format: csv}}\n"
                                 "join: {on: tick}\ntime: {rate_hz: 1}\ncolumns: {q_1: a.x}\n"))


def test_unknown_source_in_a_reference_and_missing_column_name_the_key(tmp_path):
    spec, _ = two_file_log(tmp_path)
    spec["columns"]["q_1"] = "j1"  # two sources: the source must be named
    with pytest.raises(ImportError_, match=r"columns\.q_1: 'j1' must name its source"):
        import_table(write_map(tmp_path, spec), "iiwa7")
    spec["columns"]["q_1"] = "pos.j9"
    with pytest.raises(ImportError_, match=r"source pos .*no column 'j9'"):
        import_table(write_map(tmp_path, spec), "iiwa7")
    spec["columns"]["q_1"] = {"from": "pos.j1", "unit": "furlong"}
    with pytest.raises(ImportError_, match=r"columns\.q_1\.unit: unknown unit 'furlong'"):
        import_table(write_map(tmp_path, spec), "iiwa7")
    spec["columns"]["q_1"] = {"from": "pos.j1", "unit": "mm"}  # a length for a revolute joint
    with pytest.raises(ImportError_, match=r"columns\.q_1\.unit: 'mm' converts to 'm' but q_1 is in 'rad'"):
        import_table(write_map(tmp_path, spec), "iiwa7")


# --- join ---------------------------------------------------------------------------------------------------

def test_inner_join_on_tick_reports_the_rows_each_source_lost(tmp_path):
    spec, values = two_file_log(tmp_path)
    rec, episodes = table_recording(load_map(write_map(tmp_path, spec)), tmp_path / "map.yaml", "iiwa7")
    # pos has ticks 10..19, eff 12..23: ticks 12..19 are kept
    assert rec.n_samples == 8
    losses = {loss.source: loss for loss in episodes[0].losses}
    assert (losses["pos"].rows, losses["pos"].lost) == (10, 2)
    assert (losses["pos"].first_lost_key, losses["pos"].last_lost_key) == (10.0, 11.0)
    assert (losses["eff"].rows, losses["eff"].lost) == (12, 4)
    assert (losses["eff"].first_lost_key, losses["eff"].last_lost_key) == (20.0, 23.0)
    assert "pos 10 rows, lost 2 (keys 10 .. 11)" in rec.source
    assert "eff 12 rows, lost 4 (keys 20 .. 23)" in rec.source
    # rows are matched by tick, not by position: q from pos rows 2..9, tau from eff rows 0..7
    np.testing.assert_array_equal(rec.q, values[2:10, :7])
    np.testing.assert_array_equal(rec.tau, values[0:8, 7:])
    np.testing.assert_allclose(rec.t, np.arange(8) / 100.0, rtol=0, atol=1e-15)


def test_duplicated_join_key_is_refused(tmp_path):
    spec, _ = two_file_log(tmp_path)
    rows = [line for line in (tmp_path / "eff.dat").read_text().splitlines()]
    rows[3] = rows[2]  # tick 14 twice
    (tmp_path / "eff.dat").write_text("\n".join(rows) + "\n")
    with pytest.raises(ImportError_, match=r"join\.key: source eff: key tick = 14 appears 2 times"):
        import_table(write_map(tmp_path, spec), "iiwa7")


def test_join_on_row_number(tmp_path):
    a = np.arange(5.0)
    write_ws(tmp_path / "a.dat", [[v] for v in a])
    write_ws(tmp_path / "b.dat", [[10 * v] for v in range(7)])
    spec = {"sources": {"a": {"path": "a.dat", "format": "whitespace", "header": False, "names": ["x"]},
                        "b": {"path": "b.dat", "format": "whitespace", "header": False, "names": ["y"]}},
            "join": {"key": "row"}, "time": {"rate_hz": 2.0},
            **{"columns": {**{f"q_{k}": "a.x" for k in range(1, 8)}, **{f"tau_{k}": "b.y" for k in range(1, 8)}}}}
    rec, episodes = table_recording(load_map(write_map(tmp_path, spec)), tmp_path / "map.yaml", "iiwa7")
    assert rec.n_samples == 5
    np.testing.assert_array_equal(rec.t, [0.0, 0.5, 1.0, 1.5, 2.0])
    np.testing.assert_array_equal(rec.tau[:, 0], 10 * a)
    assert [(loss.source, loss.lost) for loss in episodes[0].losses] == [("a", 0), ("b", 2)]


# --- conversions --------------------------------------------------------------------------------------------

def test_scale_offset_and_named_units(tmp_path):
    n = 6
    t_ms = np.arange(n) * 2.5
    deg = np.linspace(-90, 90, n)
    tau_raw = np.linspace(1, 2, n)
    cols = {"time_ms": t_ms, **{f"a{k}": deg + k for k in range(1, 8)}, **{f"e{k}": tau_raw * k for k in range(1, 8)},
            "temp": np.full(n, 21.5)}
    header = list(cols)
    lines = [",".join(header)] + [",".join(repr(float(cols[c][i])) for c in header) for i in range(n)]
    (tmp_path / "export.csv").write_text("\n".join(lines) + "\n")
    columns = {f"q_{k}": {"from": f"a{k}", "unit": "deg"} for k in range(1, 8)}
    columns["q_2"] = {"from": "a2", "scale": -1.0, "offset": 10.0, "unit": "deg"}  # a sign flip and a zero offset
    columns.update({f"tau_{k}": f"e{k}" for k in range(1, 8)})
    columns["tau_3"] = {"from": "e3", "unit": "N·mm"}
    columns["x_temp"] = {"from": "temp", "unit": "degC"}
    spec = {"sources": {"export": {"path": "export.csv", "format": "csv"}},
            "time": {"column": "time_ms", "unit": "ms"}, "columns": columns}
    out = tmp_path / "rec.parquet"
    rec = import_table(write_map(tmp_path, spec), "iiwa7", out)
    np.testing.assert_allclose(rec.t, t_ms * 1e-3, rtol=0, atol=1e-15)
    np.testing.assert_allclose(rec.q[:, 0], (deg + 1) * math.pi / 180, rtol=1e-15)
    np.testing.assert_allclose(rec.q[:, 1], (-(deg + 2) + 10.0) * math.pi / 180, rtol=1e-15, atol=1e-16)
    np.testing.assert_allclose(rec.tau[:, 2], tau_raw * 3 * 1e-3, rtol=1e-15)
    np.testing.assert_array_equal(rec.tau[:, 3], tau_raw * 4)
    assert rec.units["x_temp"] == "degC" and rec.units["q_1"] == "rad"
    assert "q_2 <- a2 x -1 + 10 (deg -> rad)" in rec.source and "tau_3 <- e3 (N·mm -> N·m)" in rec.source
    back = load_recording(out)
    np.testing.assert_array_equal(back.q, rec.q)
    assert back.robot == "iiwa7" and "table map" in back.source and back.units["x_temp"] == "degC"


def test_parquet_source_and_episodes_from_an_explicit_file_list(tmp_path):
    for k, n in enumerate((4, 6)):
        table = {"t": np.arange(n) * 0.1, **{f"p{j}": np.full(n, 0.1 * j + k) for j in range(1, 8)},
                 **{f"e{j}": np.full(n, float(j)) for j in range(1, 8)}}
        pq.write_table(pa.table(table), tmp_path / f"run{k}.parquet")
    spec = {"sources": {"run": {"format": "parquet"}},
            "episodes": [{"run": "run0.parquet"}, {"run": "run1.parquet"}],
            "time": {"column": "t"},
            "columns": {**{f"q_{j}": f"p{j}" for j in range(1, 8)}, **{f"tau_{j}": f"e{j}" for j in range(1, 8)}}}
    rec = import_table(write_map(tmp_path, spec), "iiwa7")
    assert rec.n_samples == 10
    np.testing.assert_array_equal(rec.episode, [0] * 4 + [1] * 6)
    np.testing.assert_array_equal(rec.q[:, 0], [0.1] * 4 + [1.1] * 6)
    spec["episodes"].append({"run": "run2.parquet"})
    with pytest.raises(ImportError_, match=r"episodes\.2\.run: file .*run2\.parquet does not exist"):
        import_table(write_map(tmp_path, spec), "iiwa7")


def test_data_dir_placeholder(tmp_path):
    spec, _ = two_file_log(tmp_path)
    for src in spec["sources"].values():
        src["path"] = "${DATA}/" + src["path"]
    elsewhere = tmp_path / "maps"
    elsewhere.mkdir()
    path = write_map(elsewhere, spec)
    with pytest.raises(ImportError_, match="pass --data-dir DIR"):
        import_table(path, "iiwa7")
    assert import_table(path, "iiwa7", data_dir=tmp_path).n_samples == 8


# --- wrench: frame and sign ---------------------------------------------------------------------------------

def _wrench_log(tmp_path: Path, frame: str, sign: str, force_on_robot_flange: np.ndarray, q: np.ndarray) -> Path:
    """One CSV with q, tau and a wrench written in `frame` axes with the given sign convention."""
    physics = Physics(get_robot("iiwa7"))
    rot = physics.frame_pose(q, "flange")[:, :3, :3]
    f_flange, m_flange = force_on_robot_flange[:, :3], force_on_robot_flange[:, 3:]
    if frame == "world":
        f, m = np.einsum("nij,nj->ni", rot, f_flange), np.einsum("nij,nj->ni", rot, m_flange)
    else:
        f, m = f_flange, m_flange
    if sign == "by_robot":
        f, m = -f, -m
    n = q.shape[0]
    cols = {"t": np.arange(n) * 0.01, **{f"q{j}": q[:, j - 1] for j in range(1, 8)},
            **{f"tau{j}": np.zeros(n) for j in range(1, 8)},
            "fx": f[:, 0], "fy": f[:, 1], "fz": f[:, 2], "mx": m[:, 0], "my": m[:, 1], "mz": m[:, 2]}
    pq.write_table(pa.table(cols), tmp_path / "log.parquet")
    spec = {"sources": {"log": {"path": "log.parquet", "format": "parquet"}}, "time": {"column": "t"},
            "columns": {**{f"q_{j}": f"q{j}" for j in range(1, 8)}, **{f"tau_{j}": f"tau{j}" for j in range(1, 8)}},
            "wrench": {"frame": frame, "sign": sign, "force": ["fx", "fy", "fz"], "moment": ["mx", "my", "mz"]}}
    return write_map(tmp_path, spec)


@pytest.mark.parametrize(("frame", "sign"), [("flange", "on_robot"), ("world", "on_robot"), ("world", "by_robot")])
def test_wrench_frame_and_sign_end_in_the_flange_frame(tmp_path, frame, sign):
    rng = np.random.default_rng(3)
    robot = get_robot("iiwa7")
    q = robot.random_configurations(12, rng)
    truth = rng.normal(size=(12, 6))
    rec = import_table(_wrench_log(tmp_path, frame, sign, truth, q), "iiwa7")
    np.testing.assert_allclose(rec.wrench, truth, rtol=0, atol=1e-12)
    assert rec.wrench_source_frame == frame
    assert ("negated" in rec.source) == (sign == "by_robot")


def test_wrench_frame_must_be_known(tmp_path):
    q = get_robot("iiwa7").random_configurations(3, np.random.default_rng(0))
    path = _wrench_log(tmp_path, "flange", "on_robot", np.zeros((3, 6)), q)
    spec = yaml.safe_load(path.read_text())
    spec["wrench"]["frame"] = "elbow_camera"
    with pytest.raises(ImportError_, match=r"wrench\.frame: 'elbow_camera' is neither"):
        import_table(write_map(tmp_path, spec), "iiwa7")


def test_recording_errors_still_apply(tmp_path):
    spec, _ = two_file_log(tmp_path)
    spec["time"] = {"rate_hz": 100.0}
    lines = (tmp_path / "pos.dat").read_text().splitlines()
    lines[4] = lines[4].replace(lines[4].split()[1], "nan", 1)
    (tmp_path / "pos.dat").write_text("\n".join(lines) + "\n")
    with pytest.raises(RecordingError, match="NaN"):
        import_table(write_map(tmp_path, spec), "iiwa7")


def test_cli_writes_the_recording_and_reports_losses(tmp_path):
    from service.cli import app

    spec, _ = two_file_log(tmp_path)
    path = write_map(tmp_path, spec)
    out = tmp_path / "rec.csv"
    result = CliRunner().invoke(app, ["import", "table", str(path), "--robot", "iiwa7", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "lost 2" in result.output and "lost 4" in result.output
    assert load_recording(out).n_samples == 8
    bad = CliRunner().invoke(app, ["import", "table", str(path), "--robot", "iiwa7", "--out", str(tmp_path / "r.h5")])
    assert bad.exit_code == 2 and ".parquet or .csv" in bad.output


# --- the hopper log -----------------------------------------------------------------------------------------

HOPPER_SIDECAR = """\
id: teststand
name: hopper test stand (tests)
source: robot_properties_teststand pre_generated_urdf/teststand.urdf
convention: urdf
urdf: {urdf}
urdf_joints: [HFE, KFE]
urdf_lock: {{joint_z: 0.0}}
flange_parent: contact
sensing:
  mode: joint_torque
  torque_sensors: {{range: [2.0, 2.0], resolution: [0.001, 0.001], relative_error: [0.05, 0.05]}}
reach: {{shoulder_joint: 1, wrist_joint: 2}}
"""


@pytest.fixture
def hopper_robot(tmp_path: Path) -> str:
    if not (HOPPER_DATA / "teststand.urdf").is_file():
        pytest.skip(f"hopper data not under {HOPPER_DATA}")
    sidecar = tmp_path / "teststand.yaml"
    sidecar.write_text(HOPPER_SIDECAR.format(urdf=HOPPER_DATA / "teststand.urdf"))
    return str(sidecar)


def test_hopper_map_imports_the_real_log(tmp_path, hopper_robot):
    out = tmp_path / "hopper.parquet"
    rec = import_table(HOPPER_MAP, hopper_robot, out, data_dir=HOPPER_DATA)
    # shape: the 2,991 ticks every file has (the files hold 2,991 to 2,996), 1 kHz, two joints
    assert rec.n_samples == 2991 and rec.dof == 2
    np.testing.assert_allclose(np.diff(rec.t), 1e-3, rtol=0, atol=1e-12)
    assert rec.t[0] == 0.0 and "t = (position.tick - 107949) / 1000 Hz" in rec.source
    assert "sliders 2996 rows, lost 5 (keys 110940 .. 110944)" in rec.source
    assert set(rec.extra) == {"x_contact", "x_slider_1", "x_slider_2", "x_ati_mx", "x_ati_my", "x_ati_mz"}
    # metadata
    back = load_recording(out)
    assert back.robot == hopper_robot and back.wrench_source_frame == "world"
    assert back.units["q_1"] == "rad" and back.units["tau_2"] == "N·m" and back.units["x_ati_mx"] == "N·m"
    np.testing.assert_array_equal(back.wrench, rec.wrench)
    # sign: in stance the ground pushes the foot up, +z in world, by several newtons; in flight about nothing
    rot = Physics(get_robot(hopper_robot)).frame_pose(rec.q, "flange")[:, :3, :3]
    f_world = np.einsum("nij,nj->ni", rot, rec.wrench[:, :3])
    stance = rec.extra["x_contact"] < 0.5
    assert stance.sum() > 2000 and (~stance).sum() > 100
    assert np.median(f_world[stance, 2]) > 3.0
    assert np.median(np.abs(f_world[~stance, 2])) < 2.0
    assert np.all(rec.wrench[:, 3:] == 0.0)  # point contact at the flange
    # ... and the joint torques say the same: tau follows g(q) - J^T F at the knee with F as imported
    physics = Physics(get_robot(hopper_robot))
    jac = physics.jacobian(rec.q[stance], "flange", "local")
    tau_from_force = -np.einsum("nji,nj->ni", jac, rec.wrench[stance])
    assert np.corrcoef(tau_from_force[:, 1], rec.tau[stance, 1])[0, 1] > 0.9


def test_bad_cells_name_the_source_column_and_row(tmp_path):
    spec, _ = two_file_log(tmp_path)
    lines = (tmp_path / "eff.dat").read_text().splitlines()
    fields = lines[5].split()
    (tmp_path / "eff.dat").write_text("\n".join(lines[:5] + ["\t".join([fields[0], "oops"] + fields[2:])]
                                                + lines[6:]) + "\n")
    with pytest.raises(ImportError_, match=r"source eff .*column 'j1': non-numeric value 'oops' in data row 5"):
        import_table(write_map(tmp_path, spec), "iiwa7")
    (tmp_path / "eff.dat").write_text("\n".join(lines[:5] + ["\t".join(fields[:-1])] + lines[6:]) + "\n")
    with pytest.raises(ImportError_, match=r"source eff .*data row 5 has 7 fields, expected 8"):
        import_table(write_map(tmp_path, spec), "iiwa7")


def test_wrench_in_the_tool_or_a_link_frame_is_the_same_wrench_at_the_flange(tmp_path):
    """A wrench at the tool point / link_7's origin, in its axes: the flange equivalent causes the same torques."""
    rng = np.random.default_rng(5)
    q = get_robot("iiwa7").random_configurations(8, rng)
    w_frame = rng.normal(size=(8, 6))
    spec = yaml.safe_load(_wrench_log(tmp_path, "flange", "on_robot", w_frame, q).read_text())
    physics = Physics(get_robot("iiwa7"))
    for frame in ("tool", "link_7"):
        spec["wrench"]["frame"] = frame
        rec = import_table(write_map(tmp_path, spec), "iiwa7")
        tau_frame = np.einsum("nji,nj->ni", physics.jacobian(q, frame, "local"), w_frame)
        tau_flange = np.einsum("nji,nj->ni", physics.jacobian(q, "flange", "local"), rec.wrench)
        np.testing.assert_allclose(tau_flange, tau_frame, rtol=0, atol=1e-10)
        assert rec.wrench_source_frame == frame
    # the iiwa7's tool point is 0.05 m along the flange z: m_F = m_T + p x f
    spec["wrench"]["frame"] = "tool"
    rec = import_table(write_map(tmp_path, spec), "iiwa7")
    np.testing.assert_allclose(rec.wrench[:, 3:], w_frame[:, 3:] + np.cross([0.0, 0.0, 0.05], w_frame[:, :3]),
                               rtol=0, atol=1e-12)
