"""Intervals on independent-generator recordings: a size is not shrunk, an unresolved period says so."""

from __future__ import annotations

from service.diagnosis.api import diagnose
from service.robots import get_robot
from service.sim.independent.cases import make_case


def _param(report, name: str, key: str) -> dict:
    effect = next(e for e in report.data["effects"] if e["name"] == name)
    return next(p for p in effect["params"] if p["key"] == key)


def test_a_large_offset_is_fitted_at_the_noise_level_not_shrunk_by_the_prior():
    case = make_case("iiwa7", 4, 2)  # a 1.2 N·m offset on j6, nothing else
    (truth,) = case.effects
    assert truth["recipe"] == "sensor_offset" and truth["joints"] == [6]
    report = diagnose(case.recording, get_robot("iiwa7"), seed=4)
    p = _param(report, "sensor_offset", "j6")
    offset = truth["parameters"]["offset_Nm"]
    assert p["identified"] and p["ci95"][0] <= offset <= p["ci95"][1]
    # the noise (0.06 N·m over ~4,000 fitting rows) allows about 0.1 %; a prior's pull is several times that
    assert abs(p["value"] - offset) < 2e-3 * offset


def test_a_ripple_whose_period_the_travel_cannot_tell_is_not_identified():
    case = make_case("panda", 4, 4)  # a joint-side ripple of 3 cycles per revolution on j3, Stribeck friction on j1
    ripple = next(e for e in case.effects if e["recipe"] == "gear_ripple_joint")
    assert ripple["joints"] == [3]
    report = diagnose(case.recording, get_robot("panda"), seed=4)
    amp = _param(report, "gear_ripple", "amplitude_j3")
    cycles = _param(report, "gear_ripple", "cycles_per_rev_j3")
    assert not amp["identified"] and not cycles["identified"]
    assert "not resolved" in amp["note"]
    assert amp["ci95"][0] <= ripple["parameters"]["amplitude_Nm"] <= amp["ci95"][1]
