"""Physical bounds on candidates, the friction shape in the intervals, checks without rows, placeholder limits,
named effects on recordings they were not fitted on, and the independent selftest's scoring rules."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest

from service.diagnosis.api import diagnose, predict_other
from service.diagnosis.breakdown import velocity_reference
from service.diagnosis.candidates import Pool, build_candidates, build_context
from service.diagnosis.data import prepare
from service.diagnosis.independent import _found, _named_units, _right
from service.diagnosis.plausible import MASS_FRACTION, link_extent, violation
from service.diagnosis.shrink import WrenchCheck
from service.robots import get_robot
from service.sim.effects import parse_effects
from service.sim.scenarios.moving import excitation

NOISE7 = "noise(j1=0.006,j2=0.006,j3=0.004,j4=0.004,j5=0.004,j6=0.002,j7=0.002)"


@pytest.fixture(scope="module")
def panda_cands():
    robot = get_robot("panda")
    rec = excitation(robot, 1, 2, parse_effects(NOISE7, robot), rate_hz=100.0)
    prep = prepare(rec, robot)
    ctx = build_context(prep)
    cands, _ = build_candidates(ctx, Pool(ctx.R, prep.dof, prep.factor))
    return prep, {c.name: c for c in cands}


def _coef(cand, values: dict[str, float]) -> np.ndarray:
    c = np.zeros(cand.p)
    for k, v in values.items():
        c[cand.labels.index(k)] = v
    return c


def test_bounds_are_physical_and_the_same_for_cross_joint_candidates(panda_cands):
    prep, c = panda_cands
    m = c["mass_error"]
    full = np.ones(m.p, dtype=bool)
    assert violation(m, _coef(m, {"mass_j3": -0.67}), full, prep) is not None  # beyond half the link's mass
    assert violation(m, _coef(m, {"mass_j3": 0.9 * MASS_FRACTION}), full, prep) is None
    ext = link_extent(prep.robot.model)
    assert np.all(ext > 0.0) and np.all(ext < 1.0)  # a panda link reaches less than a metre
    assert violation(m, _coef(m, {"com_x_j2": 0.70}), full, prep) is not None  # 0.7 m: outside the link
    assert violation(m, _coef(m, {"com_x_j2": 0.5 * ext[1]}), full, prep) is None
    e = c["elasticity"]
    assert violation(e, _coef(e, {"inv_k_j2": -e.scales[1]}), np.ones(e.p, dtype=bool), prep) is not None
    # A 0.755 N·m offset on j5 (12 N·m sensor): large against a fraction of the range, but a sensor can read it.
    o = c["sensor_offset"]
    on = o.coef_joint == 4
    assert violation(o, np.array([0.755]), on, prep) is None
    assert violation(o, np.array([13.0]), on, prep) is not None  # beyond the sensor's range: no reading


def test_friction_interval_covers_a_smoother_transition_than_the_twins():
    """Coulomb friction with an arctan transition (v = 0.01 rad/s) the twin's tanh(qd / 0.001) does not have."""
    robot = get_robot("iiwa7")
    rec = excitation(robot, 2, 4, parse_effects(NOISE7, robot), rate_hz=250.0)
    fc, v = 1.2, 0.01
    tau = np.array(rec.tau, float)
    tau[:, 1] += fc * (2 / np.pi) * np.arctan(np.asarray(rec.qd)[:, 1] / v)
    rec = dataclasses.replace(rec, tau=tau)
    report = diagnose(rec, robot, seed=1)
    p = next(p for p in report.effect("coulomb")["params"] if p["key"] == "j2")
    assert p["ci95"][0] <= fc <= p["ci95"][1]
    shape = next(s for s in report.data["friction_shape"] if s["joint"] == "j2")
    assert not shape["twin_shape_accepted"]  # the data tell the twin's shape apart
    assert "arctan" in shape["accepted_shapes"]


def test_wrench_check_without_rows_is_not_available():
    robot = get_robot("iiwa7")
    rec = excitation(robot, 1, 2, (), rate_hz=50.0)
    prep = prepare(rec, robot)
    check = WrenchCheck(prep, None)
    check.ok[:] = False
    out = check.compare(prep.nominal_free_tau / prep.factor, np.ones(prep.dof))
    assert out["available"] is False and out["rows"] == 0 and "near-singular" in out["reason"]
    assert np.isnan(out["force_before_rms"])


def test_placeholder_velocity_limit_gives_bands_of_the_recorded_motion():
    robot = get_robot("iiwa7")
    model = robot.model.copy()
    model.velocityLimit[:] = 1000.0
    fake = dataclasses.replace(robot, model=model)
    qd = np.linspace(-0.5, 0.5, 1001)[:, None] * np.arange(1, 8)[None, :]
    ref, src = velocity_reference(SimpleNamespace(robot=fake, qd=qd, n=len(qd), dof=7))
    assert ref == pytest.approx(np.percentile(np.abs(qd), 99, axis=0))
    assert all("placeholder" in s for s in src)
    ref_real, src_real = velocity_reference(SimpleNamespace(robot=robot, qd=qd, n=len(qd), dof=7))
    assert ref_real == pytest.approx(robot.velocity_limit) and set(src_real) == {"velocity limit"}


def test_named_effects_predict_a_recording_they_were_not_fitted_on():
    robot = get_robot("iiwa7")
    effects = f"coulomb(j2=1.5),{NOISE7}"
    fit = excitation(robot, 1, 3, parse_effects(effects, robot), rate_hz=200.0)
    other = excitation(robot, 1, 11, parse_effects(effects, robot), rate_hz=200.0)
    report = diagnose(fit, robot, seed=1)
    assert report.named == ["coulomb"]
    out = predict_other(report, other, robot)
    assert out["rows"] == other.n_samples
    assert out["shrink"][1] > 0.8


def test_independent_scoring_rules():
    truth = [{"library_class": "friction", "joints": [3], "in_library": True},
             {"library_class": "base_tilt", "joints": [], "in_library": True},
             {"library_class": "joint_spring", "joints": [5], "in_library": False}]
    assert _right(("stribeck", 2), truth) and _right(("coulomb", 2), truth)
    assert not _right(("coulomb", 4), truth)  # the spring's joint: not friction
    assert _right(("base_tilt", None), truth) and not _right(("mass_error", None), truth)
    assert _found(("friction", 2), [("viscous", 2)]) and not _found(("friction", 2), [("viscous", 1)])
    report = SimpleNamespace(data={"effects": [
        {"name": "coulomb", "params": [{"key": "j2"}, {"key": "j5"}]},
        {"name": "stribeck", "params": [{"key": "fc_j3"}, {"key": "fs_j3"}, {"key": "vs_j3"}]},
        {"name": "mass_error", "params": [{"key": "mass_j2"}, {"key": "com_x_j4"}]}]})
    assert _named_units(report) == [("coulomb", 1), ("coulomb", 4), ("stribeck", 2), ("mass_error", None)]


def test_noise_floor_of_a_quantised_channel_with_friction_reversals():
    """MAD of the second differences is 0 for a coarsely quantised channel; sparse jumps must not become noise."""
    from service.diagnosis.data import estimate_noise

    rng = np.random.default_rng(0)
    n = 5000
    rows = [np.arange(n)]
    noise = np.round(rng.normal(0.0, 0.01, (n, 1)) / 0.02) * 0.02  # std 0.01, LSB 0.02
    steps = np.where(np.sin(np.arange(n) / 300.0) > 0, 3.0, -3.0)[:, None]  # friction reversals, 3 N·m
    expected = np.sqrt(np.var(noise))  # the quantised channel's own std
    assert estimate_noise(noise, rows)[0] == pytest.approx(expected, rel=0.25)
    assert estimate_noise(noise + steps, rows)[0] == pytest.approx(expected, rel=0.25)
    assert estimate_noise(steps, rows)[0] == 0.0


def test_a_gap_above_the_floor_with_nothing_named_is_unexplained_not_no_gap():
    """A cubic torque-sensor nonlinearity on iiwa7 j3 (outside the library), 2.6x the floor over the recording."""
    from service.sim.independent.cases import make_case

    case = make_case("iiwa7", 6, 6)
    assert [e["recipe"] for e in case.effects] == ["sensor_cubic"]
    report = diagnose(case.recording, get_robot("iiwa7"), seed=6)
    assert report.verdict == "unexplained" and "j3" in report.data["verdict"]["joints"]
    assert "whole recording" in report.data["verdict"]["text"]
