"""The real tendon (wire)-driven continuum robot of ../shared/data/continuum_tdcr (read in place, never copied).

Source (PROVENANCE.md): Bigyuun/LSTM-force-estimation @ 621b92c9, 16 trials `data_LPF_<timestamp> <condition>.csv`
(low-pass filtered) with `curve_fit_result-joint_angle_<...>.json` (8 segment angles per row from a camera curve
fit, matched to the CSV rows by image file name). Columns used: sec + nanosec (time, s), motor position #0/#1
(encoder counts), wire length #0/#1 (mm, presumably), loadcell #0/#1 (tendon tension, raw units), fx fy (F/T
force, raw units) and the other F/T axes. About 20 Hz (the sine-dynamic trial about 30 Hz). The upstream task is
[wire lengths, load cells, joint angles] -> [fx, fy]; the `*_normalized` copies in the files are not used (their
min-max is per file, which would leak the held-out trial's range).

The trials, their columns and units are the table map `maps/continuum_tdcr.yaml` (service.importers.table), an
explicit list of the 16 CSV files: a missing trial is reported by name, a file dropped beside them is not read.
The angles' JSON files are not tables: they are matched to the CSV rows here, by the stamp in the image name.

Units are raw: errors are reported in the file's units and as a fraction of each channel's range.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from service.datasets import MAPS_DIR, data_dir, dataset_map
from service.errors import ImportError_

SUBDIR = "continuum_tdcr"
N_TRIALS = 16
#: Nominal sample rate of most trials (PROVENANCE: about 20 Hz; the sine-dynamic trial about 30 Hz).
RATE_HZ = 20.0
#: Features of the tendon-only estimators, as (JointInputs channel, column): wire lengths, then load cells.
TDCR_INPUTS: tuple[tuple[str, int], ...] = (("tendon_pos", 0), ("tendon_pos", 1), ("tendon_tension", 0),
                                             ("tendon_tension", 1))


@dataclass(frozen=True)
class TendonRobotLike:
    """What a recording / JointInputs needs of a robot: the real TDCR's 8 camera segment angles are its q."""

    id: str = "tdcr-bigyuun"
    dof: int = 8
    joint_types: tuple[str, ...] = ("revolute",) * 8


TDCR_ROBOT = TendonRobotLike()


@dataclass(frozen=True)
class TdcrTrial:
    """One trial of the real TDCR, one row per sample.

    t [N] s (from the first row), wire_length [N, 2] (mm), loadcell [N, 2] (raw), motor [N, 2] (counts),
    force [N, 2] = fx, fy (raw), ft [N, 6] = fx fy fz tx ty tz (raw), joint_angle [N, 8] (rad, camera).
    """

    name: str
    condition: str
    t: np.ndarray
    wire_length: np.ndarray
    loadcell: np.ndarray
    motor: np.ndarray
    force: np.ndarray
    ft: np.ndarray
    joint_angle: np.ndarray

    @property
    def n_samples(self) -> int:
        return int(self.t.shape[0])

    @property
    def rate_hz(self) -> float:
        return float(1.0 / np.median(np.diff(self.t)))


def root() -> Path:
    return data_dir() / SUBDIR


def _angles_path(csv_path: Path) -> Path:
    return csv_path.with_name(csv_path.name.replace("data_LPF_", "curve_fit_result-joint_angle_")).with_suffix(".json")


def trial_files() -> list[Path]:
    """The 16 trial CSVs the map lists, in its (time) order, whether or not they exist."""
    from service.importers.table import episode_paths

    return [paths["trial"] for paths in episode_paths(dataset_map(SUBDIR), MAPS_DIR, data_dir())]


def missing_files() -> list[Path]:
    """The listed trial CSVs and their angle JSONs that are not there."""
    return [p for csv_path in trial_files() for p in (csv_path, _angles_path(csv_path)) if not p.is_file()]


def available() -> bool:
    return not missing_files()


class TdcrMissing(FileNotFoundError):
    def __init__(self, missing: list[Path] | None = None) -> None:
        missing = missing_files() if missing is None else missing
        super().__init__(f"dataset continuum_tdcr: {len(missing)} of the {2 * N_TRIALS} listed files not found "
                         f"under {root()}: {', '.join(p.name for p in missing)} (set WRENCH_DATA_DIR to the shared "
                         "data directory)")


_NAME = re.compile(r"^data_LPF_(\d{4}-\d{2}-\d{2}-\d{2}-\d{2}-\d{2}) (.+)\.csv$")
#: Camera image names: <frame number>_<sec>-<nanosec>.png, the ROS stamp of the CSV row they belong to.
_IMAGE = re.compile(r"^\d+_(\d+)-(\d+)\.png$")


def load_trial(path: Path) -> TdcrTrial:
    """One trial CSV (read with the map's columns) and its camera angles, matched by the rows' stamps."""
    from service.importers.table import episode_arrays, read_episodes

    table_map = dataset_map(SUBDIR).model_copy(update={"episodes": [{"trial": str(Path(path).resolve())}]})
    where = str(MAPS_DIR / f"{SUBDIR}.yaml")
    episode, = read_episodes(table_map, MAPS_DIR, data_dir(), where=where)
    cols, _, _ = episode_arrays(episode, table_map, where=where)
    # t as the upstream stamp in seconds, from the first row (the recording importer's `time` keeps the
    # nanoseconds better; this keeps the numbers the benches were run with)
    t = cols["x_sec"] + 1e-9 * cols["x_nanosec"]
    angles_path = _angles_path(Path(path))
    by_stamp = {}
    for entry in json.loads(angles_path.read_text()):
        m = _IMAGE.match(entry["Image Filename"])
        if m is None:
            raise ImportError_(str(angles_path), f"image name {entry['Image Filename']!r} is not <n>_<sec>-<ns>.png")
        by_stamp[(int(m.group(1)), int(m.group(2)))] = entry["Joint Angle"]
    stamps = list(zip(cols["x_sec"].astype(np.int64).tolist(), cols["x_nanosec"].astype(np.int64).tolist(),
                      strict=True))
    lacking = [k for k, stamp in enumerate(stamps) if stamp not in by_stamp]
    if lacking:
        raise ImportError_(str(angles_path), f"no joint angles for CSV row {lacking[0]} (stamp "
                                             f"{stamps[lacking[0]][0]} s {stamps[lacking[0]][1]} ns) of {path}")
    angles = np.array([by_stamp[stamp] for stamp in stamps], dtype=float)
    m = _NAME.match(Path(path).name)
    stamp, condition = (m.group(1), m.group(2)) if m else (Path(path).stem, "")

    def pair(a: str, b: str) -> np.ndarray:
        return np.stack([cols[a], cols[b]], axis=1)

    return TdcrTrial(
        name=f"{stamp} {condition}", condition=condition, t=t - t[0],
        wire_length=pair("tendon_pos_1", "tendon_pos_2"),
        loadcell=pair("tendon_tension_1", "tendon_tension_2"),
        motor=pair("x_motor_1", "x_motor_2"),
        force=pair("x_ft_fx", "x_ft_fy"),
        ft=np.stack([cols[f"x_ft_{c}"] for c in ("fx", "fy", "fz", "tx", "ty", "tz")], axis=1),
        joint_angle=angles)


def trials() -> list[TdcrTrial]:
    """The 16 trials the map lists, in time order; `TdcrMissing` names any listed file that is absent."""
    missing = missing_files()
    if missing:
        raise TdcrMissing(missing)
    return [load_trial(p) for p in trial_files()]


def channels(trial: TdcrTrial) -> dict[str, np.ndarray]:
    """The JointInputs channels of a trial: tendon_pos = wire lengths (mm), tendon_tension = load cells (raw)."""
    return {"tendon_pos": trial.wire_length, "tendon_tension": trial.loadcell}


__all__ = ["TDCR_INPUTS", "TDCR_ROBOT", "TdcrTrial", "TdcrMissing", "available", "trials", "load_trial", "channels",
           "root", "RATE_HZ", "trial_files", "missing_files"]
