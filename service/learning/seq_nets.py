"""Window networks of seed 004 (torch; training side only, serving runs their ONNX export).

Every network maps a window x [B, W, F] of min-max normalised samples (oldest first, the current sample last) to
the normalised tip force y [B, n_out] at the window's last sample (causal):

- `mlp` (seed 004's baseline, "a MLP with the same number of neurons in the two hidden layers"): the current
  sample only, F -> 80 -> 100 -> n_out, ReLU, dropout 0.2. Memoryless by construction: seed 004 explains its
  larger error by "the inability to take into account the time series information".
- `mlp-window`: the same widths on the flattened window (W * F inputs): history without recurrence.
- `srn`, `lstm`, `gru` (seed 004 Fig. 5): two recurrent layers of 80 and 100 units, dropout 0.2 after each, a
  linear layer from the last step's output of the second layer to n_out.
- `tcn` (the temporal convolution alternative): causal dilated 1-D convolutions without padding (kernel 3,
  dilations 1, 2, 4, ... until the receptive field covers the window), ReLU, dropout 0.2 before a linear layer
  from the last step.

`deltas=True` appends each feature's increment x_t - x_{t-1} (zero at the first step), scaled by fixed
per-feature factors stored in the graph, to the window before the first layer (not for `mlp`, which stays
memoryless). It makes the direction of small, slow tendon motions visible to the first layer: what the friction
state depends on.

`groups` builds seed 004's manually decoupled sub-estimators (§Learning with manual decoupling, Fig. 9): one
sub-network per group, each fed only its features and predicting only its outputs, all with the widths given
(40 and 50 for seed 004's half-width sub-estimators); one ONNX graph holds them side by side.

`export_onnx` writes input `x` [batch, W, F] -> output `y` [batch, n_out] with a dynamic batch axis;
`onnx_matches_torch` compares the export with torch. `count_flops` counts the floating-point operations of one
prediction (one window) for the layer types used here.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np
import torch
from torch import nn

from service.estimators.onnx import make_session  # the serving session: the export check runs what serves
from service.learning.dynamics_nets import export_traced

KINDS = ("mlp", "mlp-window", "srn", "lstm", "gru", "tcn")
RECURRENT = ("srn", "lstm", "gru")
#: Largest |ONNX - torch| accepted (float32 rounding through 50 recurrent steps stays far below this).
MAX_ABS_DIFF = 1e-4
#: Seed 004's decoupling of its 6 features [q_x, q_y, T_x+, T_x-, T_y+, T_y-] into x and y sub-estimators.
SEED004_GROUPS = (((0, 2, 3), (0,)), ((1, 4, 5), (1,)))


@dataclass(frozen=True)
class SeqNetConfig:
    kind: str
    n_features: int = 6
    n_outputs: int = 2
    window: int = 50
    hidden: tuple[int, int] = (80, 100)
    dropout: float = 0.2
    deltas: bool = False
    delta_scale: tuple[float, ...] | None = None
    tcn_channels: int = 32
    tcn_kernel: int = 3
    groups: tuple[tuple[tuple[int, ...], tuple[int, ...]], ...] | None = None

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"unknown sequence network kind {self.kind!r}; known: {', '.join(KINDS)}")
        if self.n_features < 1 or self.n_outputs < 1 or self.window < 1:
            raise ValueError("a sequence network needs features, outputs and a window of at least 1 sample")
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        if len(self.hidden) != 2 or min(self.hidden) < 1:
            raise ValueError(f"hidden needs two positive widths, got {self.hidden}")
        if self.delta_scale is not None:
            object.__setattr__(self, "delta_scale", tuple(float(v) for v in self.delta_scale))
            if len(self.delta_scale) != self.n_features:
                raise ValueError(f"delta_scale needs {self.n_features} values, got {len(self.delta_scale)}")
        if self.groups is not None:
            groups = tuple((tuple(int(i) for i in f), tuple(int(o) for o in o_)) for f, o_ in self.groups)
            object.__setattr__(self, "groups", groups)
            outs = sorted(o for _, os_ in groups for o in os_)
            if outs != list(range(self.n_outputs)):
                raise ValueError(f"groups must cover each output exactly once, got {outs}")
            if any(not f or min(f) < 0 or max(f) >= self.n_features for f, _ in groups):
                raise ValueError("every group needs feature indices within the features")

    @property
    def decoupled(self) -> bool:
        return self.groups is not None

    @property
    def in_width(self) -> int:
        """Features per step the first layer sees (with the increments when `deltas`)."""
        return self.n_features * (2 if self.deltas and self.kind != "mlp" else 1)

    def dilations(self) -> tuple[int, ...]:
        """TCN dilations 1, 2, 4, ... with a receptive field 1 + (k - 1) * sum(d) of at most the window."""
        budget = (self.window - 1) // (self.tcn_kernel - 1)
        out: list[int] = []
        d = 1
        while budget > 0:
            step = min(d, budget)
            out.append(step)
            budget -= step
            d *= 2
        return tuple(out) or (1,)

    def receptive_field(self) -> int:
        if self.kind == "mlp":
            return 1
        if self.kind == "tcn":
            return 1 + (self.tcn_kernel - 1) * sum(self.dilations())
        return self.window

    def sub_config(self, group: int) -> SeqNetConfig:
        """The configuration of decoupled sub-network `group` (its features and outputs only)."""
        assert self.groups is not None
        feats, outs = self.groups[group]
        scale = None if self.delta_scale is None else tuple(self.delta_scale[i] for i in feats)
        return replace(self, n_features=len(feats), n_outputs=len(outs), groups=None, delta_scale=scale)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        d["delta_scale"] = None if self.delta_scale is None else list(self.delta_scale)
        d["groups"] = None if self.groups is None else [[list(f), list(o)] for f, o in self.groups]
        return d

    @staticmethod
    def from_dict(d: dict[str, Any]) -> SeqNetConfig:
        d = dict(d)
        d["hidden"] = tuple(d.get("hidden", (80, 100)))
        if d.get("delta_scale") is not None:
            d["delta_scale"] = tuple(d["delta_scale"])
        if d.get("groups") is not None:
            d["groups"] = tuple((tuple(f), tuple(o)) for f, o in d["groups"])
        return SeqNetConfig(**d)


class _Deltas(nn.Module):
    """[B, W, F] -> [B, W, 2F]: the window and its scaled increments (0 at the first step)."""

    def __init__(self, scale: Sequence[float]):
        super().__init__()
        self.register_buffer("scale", torch.tensor(list(scale), dtype=torch.float32))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        d = x[:, 1:] - x[:, :-1]
        d = torch.cat([torch.zeros_like(x[:, :1]), d], dim=1) * self.scale
        return torch.cat([x, d], dim=2)


class _Body(nn.Module):
    """One (sub-)network: window [B, W, F] -> [B, n_out]."""

    def __init__(self, cfg: SeqNetConfig):
        super().__init__()
        self.kind = cfg.kind
        h1, h2 = cfg.hidden
        use_deltas = cfg.deltas and cfg.kind != "mlp"
        self.deltas = _Deltas(cfg.delta_scale or (1.0,) * cfg.n_features) if use_deltas else None
        width = cfg.in_width
        self.drop = nn.Dropout(cfg.dropout)
        self.act = nn.ReLU()
        if cfg.kind in ("mlp", "mlp-window"):
            n_in = width if cfg.kind == "mlp" else width * cfg.window
            self.fc1 = nn.Linear(n_in, h1)
            self.fc2 = nn.Linear(h1, h2)
            self.out = nn.Linear(h2, cfg.n_outputs)
        elif cfg.kind in RECURRENT:
            cell = {"srn": nn.RNN, "lstm": nn.LSTM, "gru": nn.GRU}[cfg.kind]
            self.rnn1 = cell(width, h1, batch_first=True)
            self.rnn2 = cell(h1, h2, batch_first=True)
            self.out = nn.Linear(h2, cfg.n_outputs)
        else:
            layers: list[nn.Module] = []
            c_in = width
            for d in cfg.dilations():
                layers.append(nn.Conv1d(c_in, cfg.tcn_channels, cfg.tcn_kernel, dilation=d))
                layers.append(nn.ReLU())
                c_in = cfg.tcn_channels
            self.convs = nn.Sequential(*layers)
            self.out = nn.Linear(cfg.tcn_channels, cfg.n_outputs)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.kind == "mlp":
            h = self.drop(self.act(self.fc1(x[:, -1])))
            return self.out(self.drop(self.act(self.fc2(h))))
        if self.deltas is not None:
            x = self.deltas(x)
        if self.kind == "mlp-window":
            h = self.drop(self.act(self.fc1(torch.flatten(x, 1))))
            return self.out(self.drop(self.act(self.fc2(h))))
        if self.kind in RECURRENT:
            h, _ = self.rnn1(x)
            h, _ = self.rnn2(self.drop(h))
            return self.out(self.drop(h[:, -1]))
        h = self.convs(x.transpose(1, 2))
        return self.out(self.drop(h[:, :, -1]))


class SeqNet(nn.Module):
    """A window network of `SeqNetConfig`; decoupled (`groups`) = sub-networks side by side."""

    def __init__(self, cfg: SeqNetConfig):
        super().__init__()
        self.config = cfg
        if cfg.groups is None:
            self.body = _Body(cfg)
            self.subs = None
        else:
            self.body = None
            self.subs = nn.ModuleList(_Body(cfg.sub_config(g)) for g in range(len(cfg.groups)))
            order = [o for _, outs in cfg.groups for o in outs]
            self.register_buffer("out_order", torch.tensor(np.argsort(order), dtype=torch.long))
            for g, (feats, _) in enumerate(cfg.groups):
                self.register_buffer(f"feat_{g}", torch.tensor(feats, dtype=torch.long))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.body is not None:
            return self.body(x)
        assert self.subs is not None and self.config.groups is not None
        parts = [sub(torch.index_select(x, 2, getattr(self, f"feat_{g}"))) for g, sub in enumerate(self.subs)]
        return torch.index_select(torch.cat(parts, dim=1), 1, self.out_order)


def build_seq_net(cfg: SeqNetConfig, seed: int | None = None) -> SeqNet:
    if seed is not None:
        torch.manual_seed(seed)
    return SeqNet(cfg)


def example_input(cfg: SeqNetConfig, batch: int = 2) -> torch.Tensor:
    """A batch-2 example (a batch-1 example lets the exporter fix the batch size at 1)."""
    return torch.zeros((batch, cfg.window, cfg.n_features), dtype=torch.float32)


def export_onnx(model: SeqNet) -> bytes:
    """ONNX bytes of `model` (eval mode, float32): input `x` [batch, W, F] -> output `y` [batch, n_out]."""
    return export_traced(model, example_input(model.config))


def torch_predict(model: SeqNet, x: np.ndarray, batch: int = 1024) -> np.ndarray:
    """Eval-mode torch outputs for windows x [N, W, F] (float32)."""
    was_training = model.training
    model.eval()
    out = []
    with torch.no_grad():
        for i in range(0, len(x), batch):
            out.append(model(torch.from_numpy(np.ascontiguousarray(x[i:i + batch], dtype=np.float32))).numpy())
    model.train(was_training)
    return np.concatenate(out) if out else np.zeros((0, model.config.n_outputs), dtype=np.float32)


def onnx_matches_torch(model: SeqNet, onnx_bytes: bytes, x: np.ndarray) -> float:
    """Largest |ONNX - torch| over the windows x [B, W, F] run as one ONNX batch (float32, eval mode)."""
    sess = make_session(onnx_bytes)
    xx = np.ascontiguousarray(x, dtype=np.float32)
    y_onnx = sess.run(["y"], {"x": xx})[0]
    return float(np.max(np.abs(y_onnx - torch_predict(model, xx))))


# --- FLOPs ----------------------------------------------------------------------------------------------------------
# Convention: a multiply-add counts 2 FLOPs; every other elementwise addition, multiplication or activation
# (ReLU, sigmoid, tanh) counts 1 per element. Index selection, concatenation, slicing and dropout (identity at
# inference) count 0. One prediction = one window through the network.

def linear_flops(n_in: int, n_out: int, times: int = 1) -> int:
    """y = W x + b: 2 n_in n_out + n_out per application."""
    return times * (2 * n_in * n_out + n_out)


def recurrent_flops(kind: str, n_in: int, hidden: int, steps: int) -> int:
    """One recurrent layer over `steps` steps (torch/ONNX formulation with two bias vectors).

    Per step with G gates: input and hidden products 2 G H (n_in + H), two biases 2 G H, their sum G H, one
    activation per gate G H; then the state update: LSTM c = f c + i g, h = o tanh(c): 5 H; GRU
    n = tanh(x_n + r (W_hn h + b_hn)) adds 1 H beyond the gate sums, h = (1 - z) n + z h: 4 H; SRN none.
    """
    gates = {"srn": 1, "lstm": 4, "gru": 3}[kind]
    update = {"srn": 0, "lstm": 5, "gru": 5}[kind]
    per_step = 2 * gates * hidden * (n_in + hidden) + 2 * gates * hidden + gates * hidden + gates * hidden
    return steps * (per_step + update * hidden)


def conv1d_flops(c_in: int, c_out: int, kernel: int, out_len: int) -> int:
    """Valid 1-D convolution: 2 c_in k c_out + c_out (bias) per output step."""
    return out_len * (2 * c_in * kernel * c_out + c_out)


def count_flops(cfg: SeqNetConfig) -> int:
    """FLOPs of one prediction (one window) of the network `cfg` (decoupled: the sum of its sub-networks)."""
    if cfg.groups is not None:
        return sum(count_flops(cfg.sub_config(g)) for g in range(len(cfg.groups)))
    h1, h2 = cfg.hidden
    w, width = cfg.window, cfg.in_width
    total = 0
    if cfg.deltas and cfg.kind != "mlp":
        total += 2 * (w - 1) * cfg.n_features  # subtraction and scaling of the increments
    if cfg.kind in ("mlp", "mlp-window"):
        n_in = width if cfg.kind == "mlp" else width * w
        return total + linear_flops(n_in, h1) + h1 + linear_flops(h1, h2) + h2 + linear_flops(h2, cfg.n_outputs)
    if cfg.kind in RECURRENT:
        return (total + recurrent_flops(cfg.kind, width, h1, w) + recurrent_flops(cfg.kind, h1, h2, w)
                + linear_flops(h2, cfg.n_outputs))
    length, c_in = w, width
    for d in cfg.dilations():
        length -= (cfg.tcn_kernel - 1) * d
        total += conv1d_flops(c_in, cfg.tcn_channels, cfg.tcn_kernel, length) + length * cfg.tcn_channels
        c_in = cfg.tcn_channels
    return total + linear_flops(cfg.tcn_channels, cfg.n_outputs)


def count_module_flops(module: nn.Module, x: torch.Tensor) -> int:
    """FLOPs of `module(x)` counted from the layers actually run (forward hooks; same convention).

    Knows nn.Linear, nn.RNN / nn.LSTM / nn.GRU (one layer, batch_first), nn.Conv1d, nn.ReLU and the increments
    layer; per sample of the batch. Cross-checks `count_flops` and counts any network made of these layers.
    """
    total = 0
    batch = int(x.shape[0])

    def hook(mod: nn.Module, args: tuple[Any, ...], out: Any) -> None:
        nonlocal total
        inp = args[0]
        if isinstance(mod, nn.Linear):
            total += linear_flops(mod.in_features, mod.out_features, int(np.prod(inp.shape[:-1])) // batch)
        elif isinstance(mod, nn.RNN | nn.LSTM | nn.GRU):
            kind = "lstm" if isinstance(mod, nn.LSTM) else "gru" if isinstance(mod, nn.GRU) else "srn"
            total += recurrent_flops(kind, mod.input_size, mod.hidden_size, int(inp.shape[1]))
        elif isinstance(mod, nn.Conv1d):
            o = out
            total += conv1d_flops(mod.in_channels, mod.out_channels, int(mod.kernel_size[0]), int(o.shape[-1]))
        elif isinstance(mod, nn.ReLU):
            total += int(np.prod(out.shape)) // batch
        elif isinstance(mod, _Deltas):
            total += 2 * (int(inp.shape[1]) - 1) * int(inp.shape[2])

    handles = [m.register_forward_hook(hook) for m in module.modules()
               if isinstance(m, nn.Linear | nn.RNN | nn.LSTM | nn.GRU | nn.Conv1d | nn.ReLU | _Deltas)]
    try:
        was = module.training
        module.eval()
        with torch.no_grad():
            module(x)
        module.train(was)
    finally:
        for h in handles:
            h.remove()
    return total


def n_parameters(model: nn.Module) -> int:
    return int(sum(p.numel() for p in model.parameters()))
