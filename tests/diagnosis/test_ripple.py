"""Gear ripple in the diagnosis: periods offered, parameters recovered on twin recordings, no ripple where none is."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from diagnosis_testlib import NOISE, excitation_recording

from service.diagnosis.api import diagnose
from service.diagnosis.ripple import (
    RIPPLE_JOINT_CYCLES,
    cycle_grid,
    periodic_part,
    rate_ok,
    ripple_params,
    screen,
    smooth_basis,
)
from service.recordings import Recording
from service.robots import get_robot


def _with_torque(rec: Recording, extra_Nm: np.ndarray, robot) -> Recording:
    """The recording with extra joint torque [N, n] (N·m) in its channel (currents: divided by K_T gear)."""
    if rec.cur is not None:
        cur = np.asarray(rec.cur) + extra_Nm / robot.sensing.current_to_torque
        return dataclasses.replace(rec, cur=cur, effects=None)
    return dataclasses.replace(rec, tau=np.asarray(rec.tau) + extra_Nm, effects=None)


def _ripple(rec: Recording, joint: int, amp_Nm: float, cycles: float, phase_rad: float) -> np.ndarray:
    q = np.asarray(rec.q)
    out = np.zeros_like(q)
    out[:, joint] = amp_Nm * np.sin(cycles * q[:, joint] + phase_rad)
    return out


def _params(report, name: str) -> dict[str, dict]:
    return {p["key"]: p for p in report.effect(name)["params"]}


def test_cycle_grid_motor_side_from_stated_or_catalogue_gear_ratios():
    grid, real = cycle_grid(None, 3)  # no ratios stated: every standard strain-wave ratio x 1 and x 2
    joint = len(RIPPLE_JOINT_CYCLES)
    assert np.array_equal(grid[0, :joint], np.asarray(RIPPLE_JOINT_CYCLES, float)) and real.all()
    assert list(grid[0, joint:]) == [30.0, 50.0, 60.0, 80.0, 100.0, 120.0, 160.0, 200.0, 240.0, 320.0]
    geared, real = cycle_grid(np.array([101.0, 7.5, 160.0]), 3)
    assert list(geared[0, joint:joint + 2]) == [101.0, 202.0] and list(geared[2, joint:joint + 2]) == [160.0, 320.0]
    # a ratio inside the joint-side grid gives no motor-side period (placeholders, never offered)
    assert real[0].all() and real[2].all() and not real[1, joint:].any() and real[1, :joint].all()
    assert np.all(np.diff(geared, axis=1) > 0) and np.all(np.diff(grid, axis=1) > 0)  # ascending per joint
    mixed, real = cycle_grid(np.array([np.nan, 101.0]), 2)  # one joint stated, one not
    assert real[0].all() and real[1].sum() == joint + 2 and np.all(np.diff(mixed, axis=1) > 0)


def test_amplitude_and_phase_from_the_sine_and_cosine_coefficients():
    A, phi = 0.7, np.deg2rad(250.0)
    # A sin(z q + phi) = A cos(phi) sin(z q) + A sin(phi) cos(z q)
    p = ripple_params(np.array([A * np.cos(phi), 0.0, A * np.sin(phi), 0.0]), np.array([3.0, 5.0]))
    assert p == pytest.approx({"amplitude_j1": A, "cycles_per_rev_j1": 3.0, "phase_deg_j1": 250.0})


def test_a_straight_line_in_the_joint_angle_shows_no_period():
    """A spring's torque -k (q - q0) is a straight line in q: the detrended residual holds no ripple at any period,
    while a true ripple stands out."""
    rng = np.random.default_rng(0)
    q = np.linspace(-1.2, 1.4, 4000) + 0.01 * rng.standard_normal(4000)
    basis = smooth_basis(q)
    spring = -30.0 * (q - 0.3) + 0.05 * rng.standard_normal(4000)
    ripple = 0.3 * np.sin(4.0 * q + 1.0) + 0.05 * rng.standard_normal(4000)
    for z in (2.0, 4.0, 6.0):
        sc = np.stack([np.sin(z * q), np.cos(z * q)], axis=1)
        assert np.allclose(periodic_part(-30.0 * (q - 0.3)[:, None], basis), 0.0, atol=1e-9)
        assert screen(spring, sc, basis)[0] < 10.0
    sc4 = np.stack([np.sin(4.0 * q), np.cos(4.0 * q)], axis=1)
    f_stat, share = screen(ripple, sc4, basis)
    assert f_stat > 1000.0 and share > 0.9


def test_rate_check_drops_periods_the_sample_rate_does_not_resolve():
    qd = np.full(100, 1.0)  # rad/s
    # z = 100 at 1 rad/s: 15.9 Hz; half the Nyquist frequency of 250 Hz is 62.5 Hz, of 50 Hz 12.5 Hz
    assert rate_ok(100.0, qd, 250.0)
    assert not rate_ok(100.0, qd, 50.0)
    assert not rate_ok(3.0, np.zeros(100), 250.0)  # a joint at rest shows no period


def test_joint_side_ripple_recovered_with_its_period_and_amplitude(iiwa7):
    rec = excitation_recording(iiwa7, NOISE, seed=21)
    A, z, phi = 0.8, 6.0, 1.1  # N·m (0.7 % of j4's 110 N·m), cycles per joint revolution, rad
    rec = _with_torque(rec, _ripple(rec, 3, A, z, phi), iiwa7)
    report = diagnose(rec, iiwa7, seed=2)
    assert report.named == ["gear_ripple"]
    p = _params(report, "gear_ripple")
    assert set(p) == {"amplitude_j4", "cycles_per_rev_j4", "phase_deg_j4"}  # the joint that has it, only
    assert p["cycles_per_rev_j4"]["value"] == z
    amp = p["amplitude_j4"]
    assert amp["identified"] and amp["ci95"][0] <= A <= amp["ci95"][1]
    assert amp["value"] == pytest.approx(A, rel=0.03)
    assert p["phase_deg_j4"]["value"] == pytest.approx(np.rad2deg(phi), abs=3.0)
    assert report.verdict == "explained"
    assert report.data["shrink"]["shrink"][3] > 0.8


def test_motor_side_ripple_at_the_stated_gear_ratio():
    """ur5 states its gear ratios (101): a ripple once per motor turn, 101 cycles per joint revolution, in the motor
    currents. (Twice per motor turn, 202 cycles, is not offered on this motion: up to 2 rad/s it reaches 64 Hz, past
    half the Nyquist frequency of the 250 Hz recording.)"""
    ur5 = get_robot("ur5")
    rec = excitation_recording(ur5, "noise(j1=0.02,j2=0.02,j3=0.02,j4=0.006,j5=0.006,j6=0.006)", seed=4)
    gear = float(ur5.sensing.gear_ratio[1])
    A = 1.2  # N·m, 0.8 % of j2's 150 N·m
    rec = _with_torque(rec, _ripple(rec, 1, A, gear, 0.4), ur5)
    report = diagnose(rec, ur5, seed=1)
    assert "gear_ripple" in report.named
    p = _params(report, "gear_ripple")
    assert p["cycles_per_rev_j2"]["value"] == gear
    assert p["amplitude_j2"]["ci95"][0] <= A <= p["amplitude_j2"]["ci95"][1]
    assert not any(k.endswith(("_j1", "_j3", "_j4", "_j5", "_j6")) for k in p)


def test_no_ripple_named_without_one(iiwa7):
    """Friction and a sensor gain name no gear ripple; they are named themselves."""
    rec = excitation_recording(iiwa7, f"coulomb(j2=1.5),viscous(j5=1.0),sensor_gain(j4=1.03),{NOISE}", seed=22)
    report = diagnose(rec, iiwa7, seed=3)
    assert "gear_ripple" not in report.named
    assert {"coulomb", "viscous", "sensor_gain"} <= set(report.named)


def test_a_spring_is_not_named_a_ripple(iiwa7, monkeypatch):
    """A spring at j3, tau = k (q - q0), over a short travel (1-2 rad): a sinusoid of a few periods bends to the
    straight line, but the straight line is removed before a period is offered, so no ripple is named. Without that
    check a 5-cycle ripple of 9 N·m is named for it."""
    import service.diagnosis.ripple as ripple

    rec = excitation_recording(iiwa7, f"coulomb(j2=1.5),{NOISE}", seed=22, velocity_fraction=0.15)
    q = np.asarray(rec.q)
    assert np.ptp(q[:, 2]) < 2.5
    spring = np.zeros_like(q)
    spring[:, 2] = 8.0 * (q[:, 2] - float(np.median(q[:, 2])))  # N·m, k = 8 N·m/rad
    rec = _with_torque(rec, spring, iiwa7)
    report = diagnose(rec, iiwa7, seed=3)
    assert "gear_ripple" not in report.named
    assert "coulomb" in report.named
    # The same recording with the check switched off names the spring a ripple at j3: the check is what prevents it.
    monkeypatch.setattr(ripple, "SCREEN_F", 0.0)
    monkeypatch.setattr(ripple, "MIN_SHARE", 0.0)
    unchecked = diagnose(rec, iiwa7, seed=3)
    assert "gear_ripple" in unchecked.named
    assert {p["key"] for p in unchecked.effect("gear_ripple")["params"]} >= {"amplitude_j3"}
