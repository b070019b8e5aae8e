"""The diagnosis measures in the recording's channel: torques as torques, currents as currents, on every robot.

A motor-current robot (heavy6, psm, ur5) may also come with joint torques (a drive that reports torque, an added
sensor); its twin must then be re-simulated in torques, not in its default current mode (whose tau is absent).
"""

from __future__ import annotations

import numpy as np
import pytest

from service.diagnosis.api import diagnose
from service.diagnosis.data import DiagnosisError, twin_robot
from service.robots import get_robot
from service.sim.effects import parse_effects
from service.sim.scenarios.moving import excitation

ROBOTS = ("heavy6", "iiwa14", "iiwa7", "lwr4", "panda", "psm", "ur5")
CASES = [(rid, kind) for rid in ROBOTS
         for kind in (("cur", "tau") if get_robot(rid).sensing_mode == "motor_current" else ("tau",))]


@pytest.mark.parametrize(("robot_id", "kind"), CASES)
def test_recording_diagnosed_in_its_own_channel(robot_id, kind):
    robot = get_robot(robot_id)
    sim_robot = twin_robot(robot, kind)
    level = 0.02 * float(robot.effort_limit[1])  # N·m: well above every robot's noise, well inside plausibility
    rec = excitation(sim_robot, 1, 3, parse_effects(f"coulomb(j2={level:.6g})", sim_robot), rate_hz=200.0)
    assert (rec.tau is not None) == (kind == "tau") and (rec.cur is not None) == (kind == "cur")
    report = diagnose(rec, robot, seed=1)
    assert report.data["recording"]["channel"] == kind
    assert report.named == ["coulomb"]
    fitted = next(p["value"] for p in report.effect("coulomb")["params"] if p["key"] == "j2")
    assert fitted == pytest.approx(level, rel=0.05)
    assert np.all(np.isfinite(report.data["shrink"]["shrink"][1:2]))


def test_joint_torque_robot_given_currents_is_refused_with_the_fix():
    robot = get_robot("iiwa7")
    with pytest.raises(DiagnosisError, match="tau_"):
        twin_robot(robot, "cur")
