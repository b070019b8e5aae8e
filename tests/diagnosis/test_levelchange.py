"""The friction-level change check: a level that falls over the recording is found, a constant one (or noise) is not."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from service.diagnosis.levelchange import level_changes

SHAPES = {0: {"best_shape": "tanh", "best_transition": 1e-3}}


def _prep(n: int = 20_000, seed: int = 0) -> SimpleNamespace:
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 200.0, n)
    qd = 0.8 * np.sin(2 * np.pi * 0.13 * t) + 0.3 * np.sin(2 * np.pi * 0.41 * t + 1.0)
    block = np.minimum((np.arange(n) * 40) // n, 39)
    holdout = np.isin(block, rng.choice(40, 12, replace=False))
    return SimpleNamespace(static=False, t=t, qd=qd[:, None], holdout=holdout, block=block, unit=["N·m"])


def test_a_falling_friction_level_is_found_with_its_change():
    prep = _prep()
    s = np.tanh(prep.qd[:, 0] / 1e-3)
    tau = (prep.t - prep.t.min()) / np.ptp(prep.t) - 0.5
    noise = np.random.default_rng(1).normal(0, 0.05, len(s))
    # what a constant Coulomb fit leaves of a level going from 0.6 to 0.3 N·m: s (c(t) - mean c)
    residual = (s * (-0.3 * tau) + noise)[:, None]
    (c,) = level_changes(prep, residual, SHAPES)
    assert c["joint"] == "j1" and c["t"] >= 3 and c["share"] >= 0.05
    assert abs(c["change"] - (-0.3)) < 0.02


def test_a_warm_up_over_the_first_minutes_is_found_though_few_held_out_blocks_see_it():
    prep = _prep(seed=3)
    s = np.tanh(prep.qd[:, 0] / 1e-3)
    # Coulomb level 1.0 -> 0.3 N·m with a time constant of 8 % of the recording: over after its first fifth
    level = 0.3 + 0.7 * np.exp(-(prep.t - prep.t.min()) / (0.08 * np.ptp(prep.t)))
    noise = np.random.default_rng(4).normal(0, 0.05, len(s))
    residual = (s * (level - level.mean()) + noise)[:, None]
    (c,) = level_changes(prep, residual, SHAPES)
    assert c["t"] >= 3 and c["share"] >= 0.05
    assert -0.8 < c["change"] < -0.6  # the level's fall from the first to the last sample, about -0.7 N·m


def test_a_joint_with_another_friction_law_is_checked_with_the_twins_sign():
    # a load-dependent friction or backlash named there: no friction shape was fitted, the joint is still checked
    prep = _prep(seed=5)
    s = np.tanh(prep.qd[:, 0] / 1e-3)
    tau = (prep.t - prep.t.min()) / np.ptp(prep.t) - 0.5
    residual = (s * (-0.3 * tau) + np.random.default_rng(6).normal(0, 0.05, len(s)))[:, None]
    assert level_changes(prep, residual, {}) == []
    (c,) = level_changes(prep, residual, {}, friction_joints={0})
    assert c["joint"] == "j1" and abs(c["change"] - (-0.3)) < 0.02


def test_noise_and_a_mis_shaped_constant_law_show_no_level_change():
    prep = _prep(seed=2)
    qd = prep.qd[:, 0]
    rng = np.random.default_rng(3)
    for residual in (rng.normal(0, 0.05, len(qd)),
                     # a smoother sign transition than the fitted one, constant in time, plus a viscous misfit
                     0.2 * (np.tanh(qd / 0.05) - np.tanh(qd / 1e-3)) + 0.01 * qd + rng.normal(0, 0.05, len(qd))):
        assert level_changes(prep, residual[:, None], SHAPES) == []


def test_static_recordings_and_joints_without_friction_are_not_checked():
    prep = _prep()
    residual = np.ones((len(prep.t), 1))
    assert level_changes(prep, residual, {}) == []
    prep.static = True
    assert level_changes(prep, residual, SHAPES) == []
