"""Helpers of the client tests (a uniquely named module: test folders share one import namespace)."""

from __future__ import annotations

import shutil
import threading
from pathlib import Path
from typing import Any

from clients.sim import ControllerRun, SimulatedController, contact_start, payload_of, twin_recording

REPO = Path(__file__).resolve().parents[2]
DELAY_MS = 40.0  # the slow service's artificial delay
TOKEN = "clients-test-token"
TOOL_GRAVITY = REPO / "models" / "lwr4" / "tool-gravity-1" / "manifest.json"
_RECORDINGS: dict[str, Any] = {}


def copy_registry(dest: Path, active: dict[str, str] | None = None) -> Path:
    """A copy of the shipped bundles with every robot's ACTIVE set to pfem-1 (or `active`'s version).

    A robot without a pfem-1 bundle (the continuum robot: a sequence model only) keeps its shipped ACTIVE.
    """
    src = REPO / "models"
    for robot_dir in sorted(p for p in src.iterdir() if p.is_dir()):
        for version in robot_dir.iterdir():
            if version.is_dir() and (version / "manifest.json").exists():
                shutil.copytree(version, dest / robot_dir.name / version.name)
        if (dest / robot_dir.name).exists():
            default = "pfem-1" if (robot_dir / "pfem-1").is_dir() else (robot_dir / "ACTIVE").read_text().strip()
            (dest / robot_dir.name / "ACTIVE").write_text((active or {}).get(robot_dir.name, default) + "\n")
    return dest


def recording(robot: str) -> Any:
    if robot not in _RECORDINGS:
        _RECORDINGS[robot] = twin_recording(robot)
    return _RECORDINGS[robot]


def drive(adapter: Any, rec: Any, seconds: float, on_tick: Any = None, start_s: float | None = None) -> ControllerRun:
    ctl = SimulatedController(adapter, rec, start_s=contact_start(rec) if start_s is None else start_s)
    return ctl.run(seconds, on_tick=on_tick)


def drive_in_thread(adapter: Any, rec: Any, seconds: float, on_tick: Any = None) -> tuple[threading.Thread, dict]:
    box: dict[str, Any] = {}

    def body() -> None:
        box["run"] = drive(adapter, rec, seconds, on_tick)

    thread = threading.Thread(target=body, daemon=True)
    thread.start()
    return thread, box


__all__ = ["DELAY_MS", "REPO", "TOKEN", "TOOL_GRAVITY", "copy_registry", "drive", "drive_in_thread", "payload_of",
           "recording"]
