"""The real tool-gravity data: an ATI Axia80 F/T sensor with a gripper (../shared/data/ft_gravity_calib).

Origin: leledeyuan00/Gravity-Compensation-F-T-sensor @ 139efe18 (see PROVENANCE.md there; read in place, never
copied into this repository). Two sets of static poses: 7 (`recorded_messages_pose.txt` / `_wrench.txt`) and 100
(`_100`). Pose rows [x y z (m), qx qy qz qw] of the sensor link in the robot base frame; wrench rows
[Fx Fy Fz (N), Tx Ty Tz (N·m)] already rotated into the base frame (moments about the sensor origin).

`upstream_lsm(data)` is the upstream least-squares method (its `gravity_estimated.m`, "LSM-short"): forces
F_base = G e_z + R b_f (G the tool weight along base z, b_f the force bias in the sensor frame), then moments
T_base = c G (z_y, -z_x, 0) + R b_t (the centroid c on the sensor z axis, z = R e_z) given G. Upstream's result on
the 7 poses (PROVENANCE.md, `gravity_result.txt`): G = -10.80391 N, b_f = [-2.13583, -2.76399, -13.07675] N,
[c, b_t] = [0.05197, -0.15658, -0.07939, 0.12979]; on the 100 poses the force fit gives G about -12.15 N with
0.287 N RMS residual (per component). It is the physical model of `service.estimators.tool_gravity` restricted to
a fixed rotation and the centre of mass on the sensor axis, fitted in the same two linear steps.

The files and columns are the table maps `maps/ft_gravity_7.yaml` and `maps/ft_gravity_100.yaml`
(service.importers.table): two headerless CSVs joined row by row.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from service.importers.table import TableMap

SUBDIR = "ft_gravity_calib"
MAPS_DIR = Path(__file__).resolve().parent / "maps"
FILES = {7: ("recorded_messages_pose.txt", "recorded_messages_wrench.txt"),
         100: ("recorded_messages_pose_100.txt", "recorded_messages_wrench_100.txt")}
#: Upstream figures (PROVENANCE.md): 7-pose force [G, b_f] and torque [c, b_t]; 100-pose force-only G and RMS.
UPSTREAM_7 = {"force": (-10.80391, -2.13583, -2.76399, -13.07675), "torque": (0.05197, -0.15658, -0.07939, 0.12979)}
UPSTREAM_100 = {"G": -12.15, "rms": 0.287}
#: Gravity the upstream fit assumes: along base z only (a level base); its magnitude only sets the mass.
G_BASE = np.array([0.0, 0.0, -9.80665])


def data_root() -> Path:
    """The shared data directory (service.datasets.data_dir: $WRENCH_DATA_DIR, else ../shared/data)."""
    try:
        from service.datasets import data_dir

        return Path(data_dir())
    except ImportError:  # pragma: no cover - the package's __init__ is another module's
        import os

        env = os.environ.get("WRENCH_DATA_DIR")
        return Path(env) if env else Path(__file__).resolve().parents[3] / "shared" / "data"


def _map(poses: int) -> TableMap:
    from service.importers.table import load_map

    return load_map(MAPS_DIR / f"ft_gravity_{poses}.yaml")


def missing_files(poses: int = 7, root: Path | None = None) -> list[Path]:
    """The files of one pose set (its table map's list) that are not under `root` (default: data_root())."""
    from service.importers.table import missing_files as map_missing

    return map_missing(_map(poses), MAPS_DIR, root or data_root())


def available(poses: int = 7, root: Path | None = None) -> bool:
    return not missing_files(poses, root)


class FTGravityMissing(FileNotFoundError):
    def __init__(self, poses: int, root: Path, missing: list[Path] | None = None):
        names = ", ".join(p.name for p in missing) if missing else ", ".join(FILES[poses])
        super().__init__(f"ft_gravity_calib ({poses} poses): {names} not found under "
                         f"{root / SUBDIR} (set WRENCH_DATA_DIR to the shared data directory)")


@dataclass(frozen=True)
class FTGravityData:
    """One pose set.

    position [N, 3] m, quaternion [N, 4] (x, y, z, w), R [N, 3, 3] sensor link in the base, wrench_base [N, 6]
    (N, N·m) in base axes.
    """

    poses: int
    position: np.ndarray
    quaternion: np.ndarray
    R: np.ndarray
    wrench_base: np.ndarray
    source: str

    def __len__(self) -> int:
        return int(self.R.shape[0])

    @property
    def wrench_sensor(self) -> np.ndarray:
        """The reading in the sensor (link) frame: R^T w_base, forces and moments."""
        f = np.einsum("nji,nj->ni", self.R, self.wrench_base[:, :3])
        m = np.einsum("nji,nj->ni", self.R, self.wrench_base[:, 3:])
        return np.concatenate([f, m], axis=1)

    def to_base(self, wrench_sensor: np.ndarray) -> np.ndarray:
        """Sensor-frame wrenches [N, 6] rotated into base axes."""
        w = np.asarray(wrench_sensor, dtype=float)
        return np.concatenate([np.einsum("nij,nj->ni", self.R, w[:, :3]),
                               np.einsum("nij,nj->ni", self.R, w[:, 3:])], axis=1)

    def subset(self, idx: np.ndarray) -> FTGravityData:
        idx = np.asarray(idx)
        return FTGravityData(self.poses, self.position[idx], self.quaternion[idx], self.R[idx],
                             self.wrench_base[idx], self.source)


def quat_xyzw_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices [N, 3, 3] of unit quaternions [N, 4] in (x, y, z, w) order (normalised first)."""
    q = np.asarray(q, dtype=float).reshape(-1, 4)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    x, y, z, w = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], axis=1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], axis=1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=1),
    ], axis=1)


def load_ft_gravity(poses: int = 7, root: Path | None = None) -> FTGravityData:
    """Read one pose set (7 or 100) in place; raises FTGravityMissing if the files are not there."""
    if poses not in FILES:
        raise ValueError(f"ft_gravity_calib has 7- and 100-pose sets, not {poses}")
    from service.importers.table import episode_arrays, read_episodes

    base = root or data_root()
    missing = missing_files(poses, base)
    if missing:
        raise FTGravityMissing(poses, base, missing)
    table_map = _map(poses)
    where = str(MAPS_DIR / f"ft_gravity_{poses}.yaml")
    episode, = read_episodes(table_map, MAPS_DIR, base, where=where)
    lost = [loss.describe() for loss in episode.losses if loss.lost]
    if lost:
        raise ValueError(f"ft_gravity_calib: the pose and wrench files must have one row per pose each; {lost}")
    cols, _, _ = episode_arrays(episode, table_map, where=where)
    P = np.stack([cols[f"x_position_{a}"] for a in "xyz"] + [cols[f"x_quat_{a}"] for a in "xyzw"], axis=1)
    W = np.stack([cols[f"x_force_base_{a}"] for a in "xyz"] + [cols[f"x_moment_base_{a}"] for a in "xyz"], axis=1)
    pose_file, wrench_file = episode.paths["pose"], episode.paths["wrench"]
    return FTGravityData(poses=P.shape[0], position=P[:, :3], quaternion=P[:, 3:7],
                         R=quat_xyzw_to_matrix(P[:, 3:7]), wrench_base=W,
                         source=f"leledeyuan00/Gravity-Compensation-F-T-sensor @ 139efe18 ({pose_file.name}, "
                                f"{wrench_file.name})")


@dataclass(frozen=True)
class UpstreamLSM:
    """Upstream LSM-short: force [G, b_f] and torque [c, b_t], with per-pose residuals (base frame)."""

    force: np.ndarray  # [4]
    torque: np.ndarray  # [4]
    residual: np.ndarray  # [N, 6] measured - predicted, base axes

    @property
    def force_rms(self) -> float:
        """RMS over all force components (upstream's 0.287 N figure on the 100 poses)."""
        return float(np.sqrt(np.mean(self.residual[:, :3] ** 2)))


def upstream_lsm(data: FTGravityData) -> UpstreamLSM:
    """The upstream least squares, literally (gravity_estimated.m): two linear solves in the base frame."""
    N = len(data)
    A = np.zeros((3 * N, 4))
    A[2::3, 0] = 1.0
    for i in range(N):
        A[3 * i:3 * i + 3, 1:] = data.R[i]
    b = data.wrench_base[:, :3].reshape(-1)
    x = np.linalg.lstsq(A, b, rcond=None)[0]
    At = np.zeros((3 * N, 4))
    for i in range(N):
        z = data.R[i][:, 2]
        At[3 * i:3 * i + 3, 0] = x[0] * np.array([z[1], -z[0], 0.0])
        At[3 * i:3 * i + 3, 1:] = data.R[i]
    bt = data.wrench_base[:, 3:].reshape(-1)
    xt = np.linalg.lstsq(At, bt, rcond=None)[0]
    res = np.concatenate([(b - A @ x).reshape(N, 3), (bt - At @ xt).reshape(N, 3)], axis=1)
    return UpstreamLSM(force=x, torque=xt, residual=res)


__all__ = ["FTGravityData", "FTGravityMissing", "UpstreamLSM", "available", "data_root", "load_ft_gravity",
           "quat_xyzw_to_matrix", "upstream_lsm", "UPSTREAM_7", "UPSTREAM_100", "G_BASE"]
