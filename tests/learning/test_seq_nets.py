"""Seed 004's window networks: shapes, ONNX export (batch 1 and 3), FLOP counter, training smoke test."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from service.estimators.onnx import make_session  # noqa: E402
from service.learning.seq_nets import (  # noqa: E402
    KINDS,
    MAX_ABS_DIFF,
    SEED004_GROUPS,
    SeqNetConfig,
    build_seq_net,
    conv1d_flops,
    count_flops,
    count_module_flops,
    export_onnx,
    linear_flops,
    onnx_matches_torch,
    recurrent_flops,
)
from service.learning.train_sequence import MinMax, SeqData, TrainConfig, train_seq_model  # noqa: E402

WINDOW = 12


def _configs():
    for kind in KINDS:
        yield SeqNetConfig(kind, window=WINDOW)
        yield SeqNetConfig(kind, window=WINDOW, deltas=True, delta_scale=(2.0, 3.0, 1.0, 1.0, 0.5, 4.0))
    yield SeqNetConfig("lstm", window=WINDOW, hidden=(40, 50), groups=SEED004_GROUPS)
    yield SeqNetConfig("gru", window=WINDOW, hidden=(40, 50), deltas=True, groups=SEED004_GROUPS)


@pytest.mark.parametrize("cfg", list(_configs()), ids=lambda c: f"{c.kind}{'-d' if c.deltas else ''}"
                                                                 f"{'-dec' if c.groups else ''}")
def test_onnx_matches_torch_at_batch_1_and_3(cfg):
    net = build_seq_net(cfg, seed=0)
    onnx = export_onnx(net)
    x = np.random.default_rng(1).uniform(-1, 1, (3, cfg.window, cfg.n_features)).astype(np.float32)
    assert onnx_matches_torch(net, onnx, x[:1]) < MAX_ABS_DIFF
    assert onnx_matches_torch(net, onnx, x) < MAX_ABS_DIFF
    sess = make_session(onnx)
    shape = sess.get_inputs()[0].shape
    assert not isinstance(shape[0], int) and shape[1:] == [cfg.window, cfg.n_features]  # dynamic batch only
    # The FLOP count from the configuration equals the one from the layers actually run.
    assert count_flops(cfg) == count_module_flops(net, torch.from_numpy(x))


def test_mlp_is_memoryless_and_the_window_models_are_not():
    x = np.random.default_rng(2).uniform(-1, 1, (2, WINDOW, 6)).astype(np.float32)
    x[1, -1] = x[0, -1]  # same current sample, different past
    for kind, same in (("mlp", True), ("lstm", False), ("tcn", False), ("mlp-window", False)):
        net = build_seq_net(SeqNetConfig(kind, window=WINDOW), seed=0).eval()
        with torch.no_grad():
            y = net(torch.from_numpy(x)).numpy()
        assert np.allclose(y[0], y[1]) == same, kind


def test_decoupled_outputs_depend_only_on_their_tendons():
    cfg = SeqNetConfig("gru", window=WINDOW, hidden=(40, 50), groups=SEED004_GROUPS)
    net = build_seq_net(cfg, seed=0).eval()
    x = torch.from_numpy(np.random.default_rng(3).uniform(-1, 1, (1, WINDOW, 6)).astype(np.float32))
    x2 = x.clone()
    x2[..., [1, 4, 5]] += 0.5  # the y direction's displacement and tensions
    with torch.no_grad():
        a, b = net(x).numpy(), net(x2).numpy()
    assert a[0, 0] == b[0, 0] and a[0, 1] != b[0, 1]


def test_flop_counter_on_known_layers():
    assert linear_flops(10, 5) == 2 * 10 * 5 + 5 == 105
    m = torch.nn.Linear(10, 5)
    assert count_module_flops(m, torch.zeros(4, 10)) == 105  # per sample of the batch
    # One LSTM layer, 6 -> 80 units over 50 steps: 4 gates x (2 * 80 * (6 + 80) products + 2 * 80 biases
    # + 80 sums + 80 activations) + 5 * 80 for the cell and hidden update, per step.
    per_step = 4 * (2 * 80 * 86 + 2 * 80 + 80 + 80) + 5 * 80
    assert recurrent_flops("lstm", 6, 80, 50) == 50 * per_step
    lstm = torch.nn.LSTM(6, 80, batch_first=True)
    assert count_module_flops(lstm, torch.zeros(1, 50, 6)) == 50 * per_step
    conv = torch.nn.Conv1d(6, 8, 3, dilation=2)
    assert count_module_flops(conv, torch.zeros(1, 6, 20)) == conv1d_flops(6, 8, 3, 16) == 16 * (2 * 6 * 3 * 8 + 8)
    # Seed 004: the two half-width sub-estimators take about half the FLOPs of the single estimator.
    single = count_flops(SeqNetConfig("lstm"))
    dec = count_flops(SeqNetConfig("lstm", hidden=(40, 50), groups=SEED004_GROUPS))
    assert 0.45 < dec / single < 0.55


def test_config_round_trip_and_validation():
    cfg = SeqNetConfig("gru", window=30, deltas=True, delta_scale=(1.0,) * 6, groups=SEED004_GROUPS,
                       hidden=(40, 50))
    assert SeqNetConfig.from_dict(cfg.to_dict()) == cfg
    assert SeqNetConfig("tcn", window=50).receptive_field() <= 50
    with pytest.raises(ValueError):
        SeqNetConfig("transformer")
    with pytest.raises(ValueError):
        SeqNetConfig("gru", groups=(((0,), (0,)),))  # output 1 not covered


def test_windows_never_cross_segments_and_pad_with_the_first_sample():
    x = np.arange(10, dtype=float)[:, None]
    data = SeqData.from_segments([(x[:4], x[:4]), (x[4:], x[4:])])
    idx = data.window_index(3)
    assert idx[0].tolist() == [0, 0, 0] and idx[5].tolist() == [4, 4, 5] and idx[9].tolist() == [7, 8, 9]
    sub = data.subset(np.array([0, 1, 2, 6, 7]))
    assert sub.start.tolist() == [0, 0, 0, 3, 3]
    mm = MinMax.fit(np.array([[0.0, 5.0], [2.0, 5.0]]))
    assert np.allclose(mm.transform(np.array([[0.0, 5.0], [2.0, 5.0]])), [[-1, 0], [1, 0]])


def test_training_reduces_the_error_on_a_path_dependent_toy():
    """A relay-hysteresis toy: y is the direction of the last large move of x, which one sample cannot show."""
    rng = np.random.default_rng(0)
    n = 3000
    steps = rng.normal(0, 1, n)
    x = np.cumsum(steps)
    y = np.zeros(n)
    for i in range(1, n):
        y[i] = np.sign(steps[i]) if abs(steps[i]) > 0.3 else y[i - 1]
    data = SeqData.from_segments([(x[:, None], y[:, None])])
    tc = TrainConfig(epochs=8, batch_size=64, seed=0)
    mlp = train_seq_model(SeqNetConfig("mlp", n_features=1, n_outputs=1, window=4), data, data, tc)
    tcn = train_seq_model(SeqNetConfig("tcn", n_features=1, n_outputs=1, window=4, deltas=True), data, data, tc)
    assert tcn.train.best_val_rmse < 0.7 * mlp.train.best_val_rmse
