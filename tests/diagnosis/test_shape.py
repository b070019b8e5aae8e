"""The friction-shape refit: levels and Stribeck velocity covered when the law's decay and width are not the twin's."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from service.diagnosis.shape import joint_shapes
from service.sim.effects.friction import V_SMOOTH


def _prep(qd: np.ndarray, seed: int = 0) -> SimpleNamespace:
    n = len(qd)
    block = np.minimum((np.arange(n) * 40) // n, 39)
    holdout = np.isin(block, np.random.default_rng(seed).choice(40, 12, replace=False))
    return SimpleNamespace(static=False, rows=np.arange(n), holdout=holdout, qd=qd[:, None], dof=1,
                           factor=np.ones(1), block=block, seed=seed)


def _stribeck_term(fc: float, dfs: float, vs: float) -> SimpleNamespace:
    cand = SimpleNamespace(name="stribeck", coef_joint=np.array([0, 0]), labels=["fc_j1", "dfs_j1"])
    return SimpleNamespace(cand=cand, theta=np.array([fc, dfs]), mask=np.array([True, True]),
                           gridvals=np.array([vs]))


def _twin_fit(qd: np.ndarray, y: np.ndarray, vs: float) -> tuple[float, float]:
    """What a Stribeck law of the twin's shape (tanh(qd / 1 mm/s), Gaussian decay at vs) makes of y."""
    s = np.tanh(qd / V_SMOOTH)
    X = np.stack([s, s * np.exp(-((np.abs(qd) / vs) ** 2))], axis=1)
    fc, dfs = np.linalg.lstsq(X, y, rcond=None)[0]
    return float(fc), float(dfs)


def test_exponential_stribeck_with_a_velocity_between_grid_points_is_covered():
    # Tustin's exponential decay with vs = 0.059 rad/s and a 2 mm/s transition; the selection's vs (Gaussian law)
    # is 0.097 rad/s. The refit must move vs continuously: on a fixed grid about 0.097 the levels are biased.
    t = np.linspace(0.0, 80.0, 8_000)
    qd = 0.6 * np.sin(2 * np.pi * 0.11 * t) + 0.25 * np.sin(2 * np.pi * 0.37 * t + 0.5)
    fc, fs, vs = 3.5, 6.6, 0.059
    law = (fc + (fs - fc) * np.exp(-np.abs(qd) / vs)) * np.tanh(qd / 0.002)
    rng = np.random.default_rng(4)
    y = law + rng.normal(0.0, 0.05, len(qd))
    vs_sel = 0.097
    fc0, dfs0 = _twin_fit(qd, y, vs_sel)
    s0 = np.tanh(qd / V_SMOOTH)
    residual = (y - (fc0 + dfs0 * np.exp(-((np.abs(qd) / vs_sel) ** 2))) * s0)[:, None]
    (sh,) = joint_shapes(_prep(qd), [_stribeck_term(fc0, dfs0, vs_sel)], residual).values()
    p = sh["params"]
    for key, truth in (("stribeck.fc_j1", fc), ("stribeck.fs_j1", fs), ("stribeck.vs_j1", vs)):
        assert p[key]["lo"] <= truth <= p[key]["hi"], (key, p[key], truth)
    assert sh["best_decay"] == 1.0  # the exponential law, not the twin's Gaussian
    assert abs(sh["best_vs"] / vs - 1.0) < 0.1
    assert not sh["twin_shape_accepted"]


def test_the_twins_own_shape_is_accepted_and_keeps_the_levels():
    t = np.linspace(0.0, 80.0, 8_000)
    qd = 0.6 * np.sin(2 * np.pi * 0.11 * t) + 0.25 * np.sin(2 * np.pi * 0.37 * t + 0.5)
    vs = 0.08
    s0 = np.tanh(qd / V_SMOOTH)
    y = (2.0 + 1.0 * np.exp(-((np.abs(qd) / vs) ** 2))) * s0 + np.random.default_rng(5).normal(0.0, 0.05, len(qd))
    fc0, dfs0 = _twin_fit(qd, y, vs)
    residual = (y - (fc0 + dfs0 * np.exp(-((np.abs(qd) / vs) ** 2))) * s0)[:, None]
    (sh,) = joint_shapes(_prep(qd, seed=1), [_stribeck_term(fc0, dfs0, vs)], residual).values()
    assert sh["twin_shape_accepted"]
    p = sh["params"]
    assert p["stribeck.fc_j1"]["lo"] <= 2.0 <= p["stribeck.fc_j1"]["hi"]
    assert p["stribeck.fs_j1"]["lo"] <= 3.0 <= p["stribeck.fs_j1"]["hi"]
    # an interval no wider than the data allow: a few per cent of the level
    assert p["stribeck.fc_j1"]["hi"] - p["stribeck.fc_j1"]["lo"] < 0.1 * 2.0
