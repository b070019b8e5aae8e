"""The real datasets' table maps: explicit file lists (missing files named, extra files ignored), same values."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from service import datasets as ds
from service.datasets import continuum_tdcr as tdcr
from service.datasets import ft_gravity
from service.importers.table import episode_paths, load_map

SHARED = Path(__file__).resolve().parents[2].parent / "shared" / "data"


def test_every_shipped_map_is_valid_and_lists_its_files():
    counts = {"baxter": 12, "continuum_tdcr": 16, "ft_gravity_7": 1, "ft_gravity_100": 1}
    for name, episodes in counts.items():
        table_map = load_map(ds.MAPS_DIR / f"{name}.yaml")
        paths = episode_paths(table_map, ds.MAPS_DIR, Path("/data"))
        assert len(paths) == episodes
        assert all(str(p).startswith("/data/") for entry in paths for p in entry.values())


def _mirror(tmp_path: Path, subdir: str, skip: set[str] = frozenset(), extra: tuple[str, ...] = ()) -> Path:
    """A data directory of symbolic links to the shared files of `subdir` (none copied), minus `skip`."""
    src = SHARED / subdir
    if not src.is_dir():
        pytest.skip(f"{subdir} data not under {SHARED}")
    (tmp_path / subdir).mkdir()
    for path in src.iterdir():
        if path.name not in skip:
            (tmp_path / subdir / path.name).symlink_to(path)
    for name in extra:  # a file dropped into the folder: an explicit list does not read it
        (tmp_path / subdir / name).symlink_to(next(src.glob("*.csv")))
    return tmp_path


def test_baxter_reads_its_twelve_listed_files_and_names_a_missing_one(tmp_path, monkeypatch):
    root = _mirror(tmp_path, "baxter", skip={"sin_XYZ_12s_T2_Tz_6T_r5_ang_vel_torq.csv"},
                   extra=("zz_extra_ang_vel_torq.csv",))
    monkeypatch.setenv("WRENCH_DATA_DIR", str(root))
    assert not ds.available("baxter")
    assert [p.name for p in ds.missing_files("baxter")] == ["sin_XYZ_12s_T2_Tz_6T_r5_ang_vel_torq.csv"]
    with pytest.raises(ds.DatasetMissing, match="baxter/sin_XYZ_12s_T2_Tz_6T_r5_ang_vel_torq.csv"):
        ds.baxter()
    (root / "baxter" / "sin_XYZ_12s_T2_Tz_6T_r5_ang_vel_torq.csv").symlink_to(
        SHARED / "baxter" / "sin_XYZ_12s_T2_Tz_6T_r5_ang_vel_torq.csv")
    trajectories = ds.baxter()
    assert len(trajectories) == 12 and "zz_extra" not in [t.name for t in trajectories]
    assert trajectories[0].name == "Random" and trajectories[0].q.shape[1] == 7


def test_tdcr_names_missing_files_and_ignores_extra_ones(tmp_path, monkeypatch):
    json_name = "curve_fit_result-joint_angle_2024-10-10-10-57-10 45 tight.json"
    root = _mirror(tmp_path, "continuum_tdcr", skip={json_name}, extra=("data_LPF_2024-12-01-00-00-00 extra.csv",))
    monkeypatch.setenv("WRENCH_DATA_DIR", str(root))
    assert not tdcr.available()
    assert [p.name for p in tdcr.missing_files()] == [json_name]
    with pytest.raises(tdcr.TdcrMissing, match=json_name):
        tdcr.trials()
    assert len(tdcr.trial_files()) == 16 and all("extra" not in p.name for p in tdcr.trial_files())


def test_tdcr_trial_rows_carry_their_own_camera_angles():
    if not tdcr.available():
        pytest.skip("continuum_tdcr data absent")
    path = tdcr.trial_files()[0]
    trial = tdcr.load_trial(path)
    # the first CSV row's image is 1_<sec>-<ns>.png and its angles are the JSON's first entry (PROVENANCE)
    import json

    first = json.loads(Path(str(path).replace("data_LPF_", "curve_fit_result-joint_angle_")
                            .replace(".csv", ".json")).read_text())[0]
    np.testing.assert_array_equal(trial.joint_angle[0], first["Joint Angle"])
    assert trial.t[0] == 0.0 and np.all(np.diff(trial.t) > 0)
    assert trial.wire_length.shape == (trial.n_samples, 2) and trial.ft.shape == (trial.n_samples, 6)


def test_ft_gravity_names_a_missing_file(tmp_path):
    root = _mirror(tmp_path, "ft_gravity_calib", skip={"recorded_messages_wrench_100.txt"})
    assert ft_gravity.available(7, root) and not ft_gravity.available(100, root)
    with pytest.raises(ft_gravity.FTGravityMissing, match="recorded_messages_wrench_100.txt"):
        ft_gravity.load_ft_gravity(100, root)
    data = ft_gravity.load_ft_gravity(7, root)
    assert len(data) == 7 and data.wrench_base.shape == (7, 6)
    np.testing.assert_allclose(np.linalg.norm(data.quaternion, axis=1), 1.0, atol=1e-6)
