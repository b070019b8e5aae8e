"""Selection by physics: one link's mass error against per-joint gains."""

from __future__ import annotations

import pytest

from service.diagnosis.api import diagnose
from service.robots import get_robot
from service.sim.effects import parse_effects
from service.sim.scenarios.moving import excitation

NOISE = "noise(j1=0.006,j2=0.006,j3=0.004,j4=0.004,j5=0.004,j6=0.002,j7=0.002)"


@pytest.fixture(scope="module")
def iiwa7():
    return get_robot("iiwa7")


def test_one_link_mass_error_is_one_coefficient_not_per_joint_gains(iiwa7):
    """Link 4 heavier by 6 %: its gravity torque moves j1-j4 along link 4's regressor, which gains on j2 and j4 also
    fit; one link's mass (one coefficient) is named, not the gains nor a 28-coefficient mass error."""
    rec = excitation(iiwa7, 2, 5, parse_effects(f"mass_error(mass_j4=0.06),{NOISE}", iiwa7), rate_hz=250.0)
    report = diagnose(rec, iiwa7, seed=2)
    assert report.named == ["mass_error"]
    e = report.effect("mass_error")
    assert [c["label"] for c in e["coefficients"]] == ["mass_j4"]
    p = next(p for p in e["params"] if p["key"] == "mass_j4")
    assert p["ci95"][0] <= 0.06 <= p["ci95"][1]
    assert p["value"] == pytest.approx(0.06, rel=0.1)
    assert "link 4: mass" in report.data["selection"]["steps"][0]["decision"]
