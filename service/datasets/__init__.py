"""Loaders for the real robot datasets of ../shared/data (see its PROVENANCE.md): read in place, never copied.

- `sarcos_ias()`: the IAS/MPI SARCOS split (X = [q, qd, qdd] 21 columns, Y = 7 torques), with the mask of the test
  rows that duplicate a training row (PROVENANCE: 2,785 of 5,569);
- `sarcos_gpml_test()`: the GPML test split (4,449 x 28), with the mask of rows found in the IAS training split;
- `barrett_wam()`: the Barrett WAM training file (12,000 rows in time order, ~50 Hz; X_hyper is a subset of it);
- `baxter()`: the 12 Baxter left-arm trajectories (q, qd, torque at ~100 Hz, no accelerations), read by the
  table map `maps/baxter.yaml`, which lists the files explicitly.

The data directory is $WRENCH_DATA_DIR, else ../shared/data beside the repository. `available(name)` says whether a
dataset's files are there (tests skip without them); `missing_files(name)` names the absent ones. The table maps
under `maps/` (service.importers.table) describe the text datasets' files and columns; their `${DATA}` is
`data_dir()`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

JOINTS7 = tuple(f"j{k}" for k in range(1, 8))
#: Table maps of the real datasets (service.importers.table), one YAML per dataset.
MAPS_DIR = Path(__file__).resolve().parent / "maps"
BAXTER_JOINTS = ("s0", "s1", "e0", "e1", "w0", "w1", "w2")

_FILES = {
    "sarcos": ("sarcos/ias_sarcos_data.mat", "sarcos/sarcos_inv_test.mat"),
    "barrett": ("barrett_wam/barrett_wam_train.npz",),
}
#: Datasets whose file list is the one of their table map under MAPS_DIR.
_MAPPED = ("baxter",)


def data_dir() -> Path:
    """$WRENCH_DATA_DIR, else <repository>/../shared/data."""
    env = os.environ.get("WRENCH_DATA_DIR")
    if env:
        return Path(env)
    return Path(__file__).resolve().parent.parent.parent.parent / "shared" / "data"


def dataset_map(name: str) -> Any:
    """The table map (`service.importers.table.TableMap`) of a dataset: MAPS_DIR/<name>.yaml."""
    from service.importers.table import load_map

    return load_map(MAPS_DIR / f"{name}.yaml")


def missing_files(name: str) -> list[Path]:
    """The files of a dataset that are not under data_dir() (its map's explicit list, or the fixed names)."""
    if name in _MAPPED:
        from service.importers.table import missing_files as map_missing

        return map_missing(dataset_map(name), MAPS_DIR, data_dir())
    return [data_dir() / f for f in _FILES[name] if not (data_dir() / f).is_file()]


def available(name: str) -> bool:
    return not missing_files(name)


class DatasetMissing(FileNotFoundError):
    def __init__(self, name: str, missing: list[Path] | None = None):
        missing = missing_files(name) if missing is None else missing
        names = ", ".join(str(p.relative_to(data_dir())) if p.is_relative_to(data_dir()) else str(p)
                          for p in missing)
        super().__init__(f"dataset {name}: {len(missing)} file(s) not found under {data_dir()}: {names} "
                         "(set WRENCH_DATA_DIR to the shared data directory)")


def _require(name: str) -> Path:
    missing = missing_files(name)
    if missing:
        raise DatasetMissing(name, missing)
    return data_dir()


def row_keys(a: np.ndarray) -> list[bytes]:
    """Exact byte keys of each float64 row (for duplicate detection without tolerance)."""
    arr = np.ascontiguousarray(a, dtype=np.float64)
    return [r.tobytes() for r in arr]


def duplicate_mask(rows: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """True where a row of `rows` equals (bit for bit) some row of `reference`."""
    ref = set(row_keys(reference))
    return np.array([k in ref for k in row_keys(rows)], dtype=bool)


@dataclass(frozen=True)
class SarcosIAS:
    """IAS SARCOS split; `test_duplicate` marks the test rows whose inputs and outputs equal a training row."""

    X_train: np.ndarray
    Y_train: np.ndarray
    X_test: np.ndarray
    Y_test: np.ndarray
    test_duplicate: np.ndarray
    rate_hz: float = 240.0  # PROVENANCE: "about 240 Hz effective"


def sarcos_ias() -> SarcosIAS:
    from scipy.io import loadmat

    d = loadmat(_require("sarcos") / "sarcos/ias_sarcos_data.mat")
    Xtr, Ytr, Xte, Yte = (np.asarray(d[k], dtype=float) for k in ("X_train", "Y_train", "X_test", "Y_test"))
    dup = duplicate_mask(np.hstack([Xte, Yte]), np.hstack([Xtr, Ytr]))
    return SarcosIAS(Xtr, Ytr, Xte, Yte, dup)


@dataclass(frozen=True)
class SarcosGPMLTest:
    """The GPML SARCOS test split; `in_ias_train` marks rows (all 28 columns) found in the IAS training split."""

    X: np.ndarray
    Y: np.ndarray
    in_ias_train: np.ndarray


def sarcos_gpml_test(ias: SarcosIAS | None = None) -> SarcosGPMLTest:
    from scipy.io import loadmat

    ias = ias or sarcos_ias()
    d = np.asarray(loadmat(_require("sarcos") / "sarcos/sarcos_inv_test.mat")["sarcos_inv_test"], dtype=float)
    X, Y = d[:, :21], d[:, 21:28]
    found = duplicate_mask(d, np.hstack([ias.X_train, ias.Y_train]))
    return SarcosGPMLTest(X, Y, found)


@dataclass(frozen=True)
class BarrettWAM:
    X: np.ndarray  # [12000, 21] = [q, qd, qdd], time order
    Y: np.ndarray  # [12000, 7] torques
    X_hyper: np.ndarray
    Y_hyper: np.ndarray
    rate_hz: float = 50.0  # PROVENANCE: "about 50 Hz effective"


def barrett_wam() -> BarrettWAM:
    d = np.load(_require("barrett") / "barrett_wam/barrett_wam_train.npz")
    return BarrettWAM(*(np.asarray(d[k], dtype=float) for k in ("X_train", "Y_train", "X_hyper", "Y_hyper")))


@dataclass(frozen=True)
class BaxterTrajectory:
    name: str
    q: np.ndarray  # [N, 7] rad
    qd: np.ndarray  # [N, 7] rad/s
    tau: np.ndarray  # [N, 7] N·m
    rate_hz: float = 100.0  # PROVENANCE: "about 100 Hz" (no time column)
    columns: list[str] = field(default_factory=list)


def baxter() -> list[BaxterTrajectory]:
    """The 12 trajectories listed in maps/baxter.yaml, in its order (Random first, then the sinusoids).

    Only the listed files are read (another file in the folder is ignored); a missing one is refused by name
    (`DatasetMissing`). `columns` of each trajectory: the file columns read, q then qd then torque.
    """
    from service.importers.table import episode_arrays, read_episodes

    table_map = dataset_map("baxter")
    root = _require("baxter")
    out = []
    for episode in read_episodes(table_map, MAPS_DIR, root, where=str(MAPS_DIR / "baxter.yaml")):
        cols, _, _ = episode_arrays(episode, table_map)

        def block(kind: str, cols: dict[str, np.ndarray] = cols) -> np.ndarray:
            return np.stack([cols[f"{kind}_{k}"] for k in range(1, len(BAXTER_JOINTS) + 1)], axis=1)

        used = [spec if isinstance(spec, str) else spec.from_ for spec in table_map.columns.values()]
        path = episode.paths["trajectory"]
        out.append(BaxterTrajectory(path.name.removesuffix("_ang_vel_torq.csv"), block("q"), block("qd"),
                                    block("tau"), columns=used))
    return out


def savgol_derivative(x: np.ndarray, rate_hz: float, window: int = 15, order: int = 3) -> np.ndarray:
    """d x / d t per column by a Savitzky-Golay filter (cubic over `window` samples, non-causal, offline)."""
    from scipy.signal import savgol_filter

    return savgol_filter(x, window, order, deriv=1, delta=1.0 / rate_hz, axis=0, mode="interp")


__all__ = ["data_dir", "available", "missing_files", "dataset_map", "MAPS_DIR",
           "DatasetMissing", "sarcos_ias", "sarcos_gpml_test", "barrett_wam", "baxter",
           "savgol_derivative", "duplicate_mask", "SarcosIAS", "SarcosGPMLTest", "BarrettWAM", "BaxterTrajectory"]
