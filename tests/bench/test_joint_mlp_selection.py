"""Per-joint MLPs (seed 002 §III.A) keep each joint's own best epoch and L2 coefficient on validation (issue 8)."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from service.learning.train_residual import (  # noqa: E402
    TrainConfig,
    split_by_episode,
    train_network,
    train_network_l2,
)


def _data(n_ep: int = 10, per: int = 300):
    rng = np.random.default_rng(3)
    x = rng.uniform(-1, 1, (n_ep * per, 4))
    # joint 0: a smooth function; joint 1: mostly noise (its validation loss turns up early, joint 0's does not)
    y = np.stack([np.sin(2 * x[:, 0]) * x[:, 1], 0.2 * x[:, 2] + rng.standard_normal(n_ep * per)], axis=1)
    return x, y, np.repeat(np.arange(n_ep), per)


def _val_per_joint(net, x, y, ep):
    _, va = split_by_episode(ep, net.train_cfg.val_fraction)
    yn = net.y_norm.transform(y[va])
    pn = net.y_norm.transform(net.predict(x[va]))
    return np.mean((pn - yn) ** 2, axis=0)


def test_each_joint_keeps_its_own_best_epoch():
    x, y, ep = _data()
    net = train_network("joint-mlp", x, y, ep, channels=["a"], target="tau", cfg=TrainConfig(epochs=6, l2=1e-6))
    h = net.history
    assert len(h["best_epoch_per_joint"]) == 2 and h["best_epoch"] == max(h["best_epoch_per_joint"])
    # the returned networks are the ones whose validation losses were recorded, joint by joint
    np.testing.assert_allclose(_val_per_joint(net, x, y, ep), h["best_val_per_joint"], rtol=1e-4)
    assert h["best_val_mse_normalised"] == pytest.approx(sum(h["best_val_per_joint"]))
    curve_total = [c["val"] for c in h["curve"]]
    assert h["best_val_mse_normalised"] <= min(curve_total) + 1e-9


def test_l2_chosen_per_joint():
    x, y, ep = _data()
    cfg = TrainConfig(epochs=4)
    net = train_network_l2("joint-mlp", x, y, ep, l2_grid=(1e-2, 1e-6), channels=["a"], target="tau", cfg=cfg)
    h = net.history
    search = np.array([h["l2_search"]["0.01"], h["l2_search"]["1e-06"]])  # [grid, joints]
    np.testing.assert_allclose(h["best_val_per_joint"], search.min(axis=0))
    assert h["l2_per_joint"] == [(1e-2, 1e-6)[k] for k in np.argmin(search, axis=0)]
    np.testing.assert_allclose(_val_per_joint(net, x, y, ep), search.min(axis=0), rtol=1e-4)
    # the ONNX export is rebuilt from the combined networks
    assert net.verify_onnx(x[:64]) < 1e-4
