"""Selection by physics: one link's mass error against per-joint gains, structure left by non-linear readings,
friction intervals that carry what a shape cannot fit."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from service.diagnosis.api import diagnose
from service.diagnosis.shape import Z95, _block_bootstrap
from service.robots import get_robot
from service.sim.effects import parse_effects
from service.sim.scenarios.moving import excitation

NOISE = "noise(j1=0.006,j2=0.006,j3=0.004,j4=0.004,j5=0.004,j6=0.002,j7=0.002)"
SENSOR = {"sensor_gain", "sensor_offset", "current_constant"}


@pytest.fixture(scope="module")
def iiwa7():
    return get_robot("iiwa7")


def _sensor_joints(report) -> set[str]:
    return {p["key"] for e in report.data["effects"] if e["name"] in SENSOR for p in e["params"]}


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


@pytest.mark.parametrize("kind", ["cubic", "saturation"])
def test_non_linear_reading_is_not_named_a_gain(iiwa7, kind):
    """A torque sensor that reads tau + c tau³ (cubic non-linearity, 1 % at the rms torque) or S tanh(tau / S)
    (saturation, S = 1.5 x the largest torque): a gain takes the part along tau, significantly, but the remainder
    keeps the rest of tau³ (the structure test finds it); no sensor effect is named there and the joint stays
    unexplained."""
    rec = excitation(iiwa7, 6, 7, parse_effects(NOISE, iiwa7), rate_hz=250.0)
    read = np.asarray(rec.tau, float)  # the torques as read (their noise is far below the distortion)
    tau = read.copy()
    j = 3 if kind == "cubic" else 1
    if kind == "cubic":
        tau[:, j] += 0.01 * read[:, j] ** 3 / np.mean(read[:, j] ** 2)
    else:
        S = 1.5 * np.max(np.abs(read[:, j]))
        tau[:, j] = S * np.tanh(read[:, j] / S)
    rec = dataclasses.replace(rec, tau=tau, effects=None)
    report = diagnose(rec, iiwa7, seed=3)
    where = f"j{j + 1}"
    assert where not in _sensor_joints(report)
    assert report.verdict == "unexplained" and where in report.data["verdict"]["joints"]
    why = [d for d in report.data["selection"]["dropped"] if "not noise" in d["why"]]
    assert why and all(d["joints"] == [where] and d["structure_explained"] > 0.5 for d in why)
    # and the verdict says so at that joint, with the share
    assert f"At {where} (" in report.data["verdict"]["text"] and "none of which the library models" in \
        report.data["verdict"]["text"]


def test_true_sensor_gain_passes_the_structure_test(iiwa7):
    """The same recording with a linear gain at j4: the remainder is noise; the gain is named, with its value."""
    rec = excitation(iiwa7, 6, 7, parse_effects(f"sensor_gain(j4=1.03),{NOISE}", iiwa7), rate_hz=250.0)
    report = diagnose(rec, iiwa7, seed=3)
    assert report.named == ["sensor_gain"]
    assert next(p["value"] for p in report.effect("sensor_gain")["params"] if p["key"] == "j4") == \
        pytest.approx(1.03, rel=0.003)
    assert report.verdict == "explained"


def test_block_bootstrap_interval_carries_block_to_block_misfit():
    """y = (1 + b_block) s + noise: a level that changes from one stretch of motion to the next (what a shape leaves
    of a law it lacks). The least-squares interval from the residual's variance is far too narrow; the interval
    from resampling blocks covers the mean level, and on white noise alone it matches the analytic width."""
    rng = np.random.default_rng(0)
    blocks, per = 40, 100
    block = np.repeat(np.arange(blocks), per)
    s = np.tanh(rng.standard_normal(blocks * per) * 3)
    X = s[:, None]
    noise = 0.01 * rng.standard_normal(len(s))
    se_unit = 1.0 / np.sqrt(s @ s)
    white = _block_bootstrap((X, ["coulomb.j1"]), s + noise, block, 1)["coulomb.j1"]
    assert (white[1] - white[0]) / 2 == pytest.approx(Z95 * 0.01 * se_unit, rel=0.35)
    drift = 0.05 * rng.standard_normal(blocks)[block]
    y = (1.0 + drift) * s + noise
    coef = float(X[:, 0] @ y) * se_unit**2
    sigma = float(np.std(y - coef * s))
    analytic = Z95 * sigma * se_unit
    lo, hi = _block_bootstrap((X, ["coulomb.j1"]), y, block, 1)["coulomb.j1"]
    assert (hi - lo) / 2 > 3 * analytic
    assert lo <= 1.0 + drift[::per].mean() <= hi
