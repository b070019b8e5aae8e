"""Ground-truth wrench given in tool, base, world or link axes: converted into the flange frame on load."""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from service.errors import RecordingError
from service.physics.core import Physics
from service.recordings import METADATA_KEY, Recording, load_recording, save_recording
from service.robots import get_robot

N = 9


def _rot_apply(rot: np.ndarray, wrench: np.ndarray) -> np.ndarray:
    return np.concatenate([np.einsum("nij,nj->ni", rot, wrench[:, :3]),
                           np.einsum("nij,nj->ni", rot, wrench[:, 3:])], axis=1)


def _sample(robot_id: str, seed: int = 0) -> tuple[np.ndarray, np.ndarray, Physics]:
    robot = get_robot(robot_id)
    rng = np.random.default_rng(seed)
    return robot.random_configurations(N, rng), rng.normal(size=(N, 6)) * [10, 10, 10, 1, 1, 1], Physics(robot)


def _arrays(robot_id: str, q: np.ndarray) -> dict:
    return {"robot": robot_id, "t": np.arange(q.shape[0]) * 0.01, "q": q, "tau": np.zeros_like(q)}


def _write_parquet(path, columns: dict, meta: dict) -> None:
    table = pa.table({k: pa.array(np.asarray(v, dtype=float)) for k, v in columns.items()})
    pq.write_table(table.replace_schema_metadata({METADATA_KEY: json.dumps(meta).encode()}), path)


def test_world_axes_round_trip_equals_the_flange_wrench(tmp_path):
    q, w_flange, physics = _sample("iiwa7")
    rot = physics.frame_pose(q, "flange")[:, :3, :3]  # flange axes in base (= world, level base) axes
    w_world = _rot_apply(rot, w_flange)
    # from arrays
    rec = Recording.from_arrays(**_arrays("iiwa7", q), wrench=w_world, wrench_frame="world")
    np.testing.assert_allclose(rec.wrench, w_flange, rtol=0, atol=1e-12)
    assert rec.wrench_source_frame == "world"
    # from a file with suffixed columns, and from one that says so in its metadata
    cols = {"t": np.arange(N) * 0.01, **{f"q_{i + 1}": q[:, i] for i in range(7)},
            **{f"tau_{i + 1}": np.zeros(N) for i in range(7)}}
    names = ("f_x", "f_y", "f_z", "m_x", "m_y", "m_z")
    _write_parquet(tmp_path / "suffix.parquet", cols | {f"{c}_world": w_world[:, i] for i, c in enumerate(names)},
                   {"robot": "iiwa7", "units": {"f_x_world": "N", "m_z_world": "N·m"}})
    _write_parquet(tmp_path / "meta.parquet", cols | {c: w_world[:, i] for i, c in enumerate(names)},
                   {"robot": "iiwa7", "wrench_frame": "world"})
    for name in ("suffix.parquet", "meta.parquet"):
        loaded = load_recording(tmp_path / name)
        np.testing.assert_allclose(loaded.wrench, w_flange, rtol=0, atol=1e-12)
        assert loaded.wrench_source_frame == "world"
    # saving writes flange-axes columns and keeps the history: loading again converts nothing
    for suffix in (".parquet", ".csv"):
        save_recording(rec, tmp_path / f"again{suffix}")
        again = load_recording(tmp_path / f"again{suffix}")
        np.testing.assert_array_equal(again.wrench, rec.wrench)
        assert again.wrench_source_frame == "world"


def test_tool_and_link_frames_transport_the_moment_same_joint_torques():
    """J_X^T w_X = J_F^T w_F: a wrench and its flange equivalent cause the same joint torques (local Jacobians)."""
    for robot_id, frame in (("panda", "tool"), ("iiwa7", "tool"), ("panda", "panda_hand_tcp"), ("iiwa7", "link_7")):
        q, w_frame, physics = _sample(robot_id, seed=1)
        rec = Recording.from_arrays(**_arrays(robot_id, q), wrench=w_frame, wrench_frame=frame)
        tau_frame = np.einsum("nji,nj->ni", physics.jacobian(q, frame, "local"), w_frame)
        tau_flange = np.einsum("nji,nj->ni", physics.jacobian(q, "flange", "local"), rec.wrench)
        np.testing.assert_allclose(tau_flange, tau_frame, rtol=0, atol=1e-10)
        assert rec.wrench_source_frame == frame


def test_tool_frame_force_rotates_and_moment_gains_p_cross_f():
    q, _, physics = _sample("iiwa7")
    force = np.tile([0.0, 0.0, -20.0], (N, 1))  # 20 N pushing back along the tool axis (flange z)
    sideways = np.tile([5.0, 0.0, 0.0], (N, 1))
    for f, want_m in ((force, [0.0, 0.0, 0.0]), (sideways, [0.0, 0.05 * 5.0, 0.0])):
        w_tool = np.concatenate([f, np.zeros((N, 3))], axis=1)
        rec = Recording.from_arrays(**_arrays("iiwa7", q), wrench=w_tool, wrench_frame="tool")
        np.testing.assert_allclose(rec.wrench[:, :3], f, atol=1e-12)  # tool axes = flange axes on the iiwa7
        np.testing.assert_allclose(rec.wrench[:, 3:], np.tile(want_m, (N, 1)), atol=1e-12)  # p = 0.05 m z


def test_base_axes_need_only_the_rotation():
    q, w_flange, physics = _sample("lwr4")
    rot = physics.frame_pose(q, "flange")[:, :3, :3]
    rec = Recording.from_arrays(**_arrays("lwr4", q), wrench=_rot_apply(rot, w_flange), wrench_frame="base")
    np.testing.assert_allclose(rec.wrench, w_flange, rtol=0, atol=1e-12)


def test_refusals():
    q, w, _ = _sample("iiwa7")
    arrays = _arrays("iiwa7", q)
    with pytest.raises(RecordingError, match="needs a level base"):
        Recording.from_arrays(**arrays, wrench=w, wrench_frame="world", gravity=[0.0, 1.0, -9.75])
    Recording.from_arrays(**arrays, wrench=w, wrench_frame="base", gravity=[0.0, 1.0, -9.75])  # base is fine
    with pytest.raises(RecordingError, match="neither one of flange, tool, base, world nor a frame"):
        Recording.from_arrays(**arrays, wrench=w, wrench_frame="camera")
    with pytest.raises(RecordingError, match="needs the robot's kinematics"):
        Recording.from_arrays(**arrays, wrench=w, wrench_frame="world", validate_robot=False)
    with pytest.raises(RecordingError, match="no wrench columns"):
        Recording.from_arrays(**arrays, wrench_frame="world")
    cols = {"t": arrays["t"], **{f"q_{i + 1}": q[:, i] for i in range(7)},
            **{f"tau_{i + 1}": q[:, i] for i in range(7)}}
    with pytest.raises(RecordingError, match="'f_x': both f_x and f_x_world"):
        _load_columns(cols | _named(w, "") | _named(w, "_world"))
    with pytest.raises(RecordingError, match="'m_z_base': missing"):
        _load_columns(cols | {k: v for k, v in _named(w, "_base").items() if k != "m_z_base"})
    with pytest.raises(RecordingError, match="several frames"):
        _load_columns(cols | {k: v for k, v in _named(w, "_base").items() if k.startswith("f")}
                      | {k: v for k, v in _named(w, "_tool").items() if k.startswith("m")})


def _named(w: np.ndarray, suffix: str) -> dict:
    return {f"{c}{suffix}": w[:, i] for i, c in enumerate(("f_x", "f_y", "f_z", "m_x", "m_y", "m_z"))}


def _load_columns(cols: dict):
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "r.parquet"
        _write_parquet(path, cols, {"robot": "iiwa7"})
        return load_recording(path)
