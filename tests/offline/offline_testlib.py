"""Constants of the offline tests (a uniquely named module: every test folder has its own conftest.py)."""

from __future__ import annotations

from pathlib import Path

URDF = Path(__file__).resolve().parent.parent / "data" / "user_arm" / "arm3.urdf"
ROBOT = "user_arm3"
#: Where the test force acts: this point in flange axes, from the flange origin (m).
FORCE_POINT_M = (0.0, 0.02, 0.05)
