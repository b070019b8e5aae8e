"""Free-motion networks of seeds 001/002: shapes, independence of the per-joint nets, ONNX == torch."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("onnxruntime")

from service.estimators.onnx import make_session  # noqa: E402
from service.learning.dynamics_nets import (  # noqa: E402
    DynamicsNetConfig,
    JointMLPs,
    build_dynamics_net,
    export_onnx,
    onnx_matches_torch,
)

KINDS = ("joint-mlp", "single-mlp", "gru", "cnn-gru")


def _cfg(kind):
    return DynamicsNetConfig(kind=kind, n_inputs=13, n_outputs=6, window=16)


@pytest.mark.parametrize("kind", KINDS)
def test_onnx_export_matches_torch_for_batch_sizes_1_and_3(kind):
    torch.manual_seed(0)
    cfg = _cfg(kind)
    model = build_dynamics_net(cfg).eval()
    onnx = export_onnx(model, cfg)
    sess = make_session(onnx)
    assert not isinstance(sess.get_inputs()[0].shape[0], int)  # dynamic batch axis
    rng = np.random.default_rng(1)
    for batch in (1, 3):
        shape = (batch, 16, 13) if cfg.sequence else (batch, 13)
        x = rng.uniform(-1, 1, shape).astype(np.float32)
        y = sess.run(["y"], {"x": x})[0]
        assert y.shape == (batch, 6)
        assert onnx_matches_torch(model, onnx, x) < 1e-5


def test_recurrent_export_is_not_fixed_to_its_example_batch():
    cfg = _cfg("gru")
    model = build_dynamics_net(cfg)
    sess = make_session(export_onnx(model, cfg))
    for batch in (1, 2, 5):
        assert sess.run(["y"], {"x": np.zeros((batch, 16, 13), np.float32)})[0].shape == (batch, 6)


def test_per_joint_networks_share_no_weights():
    torch.manual_seed(0)
    net = JointMLPs(12, 6, 100)
    x = torch.randn(5, 12)
    out = net(x)
    out[:, 2].sum().backward()
    g1 = net.first.weight.grad.reshape(6, 100, 12)
    assert torch.all(g1[[0, 1, 3, 4, 5]] == 0) and torch.any(g1[2] != 0)
    assert torch.all(net.w_out.grad[[0, 1, 3, 4, 5]] == 0)
    assert net.per_joint_l2().shape == (6,)
    # seed 002's sizes: 12 inputs, 100 tanh hidden units and 1 output per joint
    assert sum(p.numel() for p in net.parameters()) == 6 * (12 * 100 + 100 + 100 + 1)


def test_cnn_gru_follows_seed001_table6():
    cfg = _cfg("cnn-gru")
    net = build_dynamics_net(cfg)
    assert net.conv1.kernel_size == (2,) and net.conv1.out_channels == 12 and net.conv2.out_channels == 12
    assert net.pool.kernel_size == 2 and net.pool.stride == 2
    assert net.gru.num_layers == 2 and net.gru.hidden_size == 64 and net.gru.dropout == pytest.approx(0.2)
    assert cfg.steps_after_cnn() == 3
    with pytest.raises(ValueError):
        DynamicsNetConfig(kind="cnn-gru", n_inputs=3, n_outputs=2, window=4)


def test_training_fits_a_smooth_function_and_the_export_agrees():
    from service.learning.train_residual import TrainConfig, train_network

    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, (2000, 4))
    y = np.stack([np.sin(2 * x[:, 0]) + x[:, 1] ** 2, x[:, 2] * x[:, 3]], axis=1)
    ep = np.repeat(np.arange(10), 200)
    net = train_network("joint-mlp", x, y, ep, channels=["x"], target="tau",
                        cfg=TrainConfig(epochs=20, l2=1e-7, batch=100, lr=1e-2))
    x_test = rng.uniform(-0.9, 0.9, (500, 4))
    y_test = np.stack([np.sin(2 * x_test[:, 0]) + x_test[:, 1] ** 2, x_test[:, 2] * x_test[:, 3]], axis=1)
    nrmse = np.sqrt(np.mean((net.predict(x_test) - y_test) ** 2, axis=0)) / np.ptp(y_test, axis=0)
    assert np.all(nrmse < 0.05)
    assert net.verify_onnx(x) < 1e-5
    # the runtime predictor (onnxruntime, min-max scalers) gives the torch numbers
    from service.estimators.base import JointInputs  # noqa: F401  (runtime path is numpy + onnxruntime)

    pred = net.predictor()
    z = pred.session.run(["y"], {"x": net.x_norm.transform(x_test).astype(np.float32)})[0]
    np.testing.assert_allclose(z * pred.out_std + pred.out_mean, net.predict(x_test), atol=1e-4)


def test_validation_split_covers_every_payload():
    """Loads recorded one after another: each load's last repetitions validate, not just the last load's."""
    from service.learning.train_residual import split_by_episode

    episodes = np.repeat(np.arange(15), 4)  # 15 repetitions of 4 samples: 5 at 100 kg, 5 at 300 kg, 5 at 500 kg
    load = np.repeat([100.0, 300.0, 500.0], 20)
    tr, va = split_by_episode(episodes, 0.2)
    assert set(np.unique(load[va])) == {500.0}  # the plain split validates on the last load only
    tr, va = split_by_episode(episodes, 0.2, groups=load)
    assert not np.any(tr & va) and np.all(tr | va)
    assert sorted(np.unique(episodes[va]).tolist()) == [4, 9, 14]  # the last repetition of each load
    with pytest.raises(ValueError, match="group labels"):
        split_by_episode(episodes, 0.2, groups=load[:-1])
