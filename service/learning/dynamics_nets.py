"""Free-motion dynamics networks of seeds 001 and 002 (torch; training side only, serving runs their ONNX export).

All map normalised inputs to normalised outputs (the measured joint torque or motor current of free motion):
- `JointMLPs` (seed 002 §III.A, Fig. 2): one network per joint, each fed the positions and velocities of all
  joints, one hidden layer of 100 tanh units ("tansig") and one linear output ("purelin"). The n networks are held
  side by side in one module (first layers concatenated, output layer block-diagonal), so one ONNX graph answers
  all joints, but no weight is shared: joint j's output depends only on network j's weights, each joint's loss
  trains only its own network.
- `SingleMLP` (seed 002's SNN): one network, 100 tanh hidden units, n outputs.
- `GRUNet` and `CNNGRUNet` (seed 001 §3, Table 6): a sliding window [B, W, d] of the inputs; CNN-GRU = two 1-D
  convolutions over time (kernel 2, stride 1, 12 filters, ReLU), each followed by max-pooling 2 (stride 2), then two
  GRU layers of 64 units with dropout 0.2 between them, and a linear layer from the last step's hidden state to n
  outputs; GRU = the same without the convolutions. The prediction is for the window's last sample (causal).

`export_onnx` writes a graph with a dynamic batch axis (input `x`, output `y`); `onnx_matches_torch` checks the
export against torch on given inputs.
"""

from __future__ import annotations

import io
import warnings
from dataclasses import asdict, dataclass
from typing import Any, Literal

import numpy as np
import torch
from torch import nn

from service.estimators.onnx import make_session  # the serving session: the export check runs what serves

ModelKind = Literal["joint-mlp", "single-mlp", "gru", "cnn-gru"]
SEQUENCE_KINDS = ("gru", "cnn-gru")
ONNX_OPSET = 17


@dataclass(frozen=True)
class DynamicsNetConfig:
    kind: ModelKind
    n_inputs: int
    n_outputs: int
    hidden: int = 100  # MLPs: seed 002's 100 hidden units
    window: int = 16  # sequence models: samples per window
    gru_hidden: int = 64  # seed 001 Table 6
    gru_layers: int = 2
    filters: int = 12
    kernel: int = 2
    pool: int = 2
    dropout: float = 0.2

    def __post_init__(self) -> None:
        if self.kind not in ("joint-mlp", "single-mlp", "gru", "cnn-gru"):
            raise ValueError(f"unknown dynamics network kind {self.kind!r}")
        if self.n_inputs < 1 or self.n_outputs < 1:
            raise ValueError("a dynamics network needs inputs and outputs")
        if self.kind == "cnn-gru" and self.steps_after_cnn() < 1:
            raise ValueError(f"window {self.window} is too short for two conv(k={self.kernel}) + pool({self.pool})")

    @property
    def sequence(self) -> bool:
        return self.kind in SEQUENCE_KINDS

    def steps_after_cnn(self) -> int:
        w = self.window
        for _ in range(2):
            w = (w - self.kernel + 1) // self.pool
        return w

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @staticmethod
    def from_dict(d: dict[str, Any]) -> DynamicsNetConfig:
        return DynamicsNetConfig(**d)


class JointMLPs(nn.Module):
    """n independent one-hidden-layer tanh networks (one per joint), evaluated side by side."""

    def __init__(self, n_inputs: int, n_joints: int, hidden: int = 100):
        super().__init__()
        self.n_joints, self.hidden = n_joints, hidden
        self.first = nn.Linear(n_inputs, n_joints * hidden)  # columns j*h:(j+1)*h belong to network j
        self.w_out = nn.Parameter(torch.empty(n_joints, hidden))
        self.b_out = nn.Parameter(torch.zeros(n_joints))
        nn.init.uniform_(self.w_out, -1.0 / hidden**0.5, 1.0 / hidden**0.5)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = torch.tanh(self.first(x)).reshape(-1, self.n_joints, self.hidden)
        return (h * self.w_out).sum(dim=-1) + self.b_out

    def weights(self) -> list[torch.Tensor]:
        return [self.first.weight, self.w_out]

    def per_joint_l2(self) -> torch.Tensor:
        """Sum of squared weights of each joint's network, [n] (first-layer rows j*h:(j+1)*h and its output row)."""
        w1 = self.first.weight.reshape(self.n_joints, self.hidden, -1)
        return (w1**2).sum(dim=(1, 2)) + (self.w_out**2).sum(dim=1)


class SingleMLP(nn.Module):
    """One tanh hidden layer shared by all outputs (seed 002's single network)."""

    def __init__(self, n_inputs: int, n_outputs: int, hidden: int = 100):
        super().__init__()
        self.first = nn.Linear(n_inputs, hidden)
        self.out = nn.Linear(hidden, n_outputs)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.out(torch.tanh(self.first(x)))

    def weights(self) -> list[torch.Tensor]:
        return [self.first.weight, self.out.weight]


class GRUNet(nn.Module):
    """Window [B, W, d] -> 2 GRU layers (64) -> linear from the last step -> [B, n]."""

    def __init__(self, cfg: DynamicsNetConfig):
        super().__init__()
        self.gru = nn.GRU(cfg.n_inputs, cfg.gru_hidden, cfg.gru_layers, batch_first=True,
                          dropout=cfg.dropout if cfg.gru_layers > 1 else 0.0)
        self.drop = nn.Dropout(cfg.dropout)
        self.out = nn.Linear(cfg.gru_hidden, cfg.n_outputs)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        o, _ = self.gru(x)
        return self.out(self.drop(o[:, -1]))

    def weights(self) -> list[torch.Tensor]:
        return [p for n, p in self.named_parameters() if "weight" in n]


class CNNGRUNet(nn.Module):
    """Seed 001 Table 6: conv(k2, 12) -> ReLU -> maxpool 2 -> conv(k2, 12) -> ReLU -> maxpool 2 -> GRU(64) x 2."""

    def __init__(self, cfg: DynamicsNetConfig):
        super().__init__()
        self.conv1 = nn.Conv1d(cfg.n_inputs, cfg.filters, cfg.kernel)
        self.conv2 = nn.Conv1d(cfg.filters, cfg.filters, cfg.kernel)
        self.pool = nn.MaxPool1d(cfg.pool, cfg.pool)
        self.gru = nn.GRU(cfg.filters, cfg.gru_hidden, cfg.gru_layers, batch_first=True,
                          dropout=cfg.dropout if cfg.gru_layers > 1 else 0.0)
        self.drop = nn.Dropout(cfg.dropout)
        self.out = nn.Linear(cfg.gru_hidden, cfg.n_outputs)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = x.transpose(1, 2)  # [B, d, W]
        h = self.pool(torch.relu(self.conv1(h)))
        h = self.pool(torch.relu(self.conv2(h)))
        o, _ = self.gru(h.transpose(1, 2))
        return self.out(self.drop(o[:, -1]))

    def weights(self) -> list[torch.Tensor]:
        return [p for n, p in self.named_parameters() if "weight" in n]


def build_dynamics_net(cfg: DynamicsNetConfig) -> nn.Module:
    if cfg.kind == "joint-mlp":
        return JointMLPs(cfg.n_inputs, cfg.n_outputs, cfg.hidden)
    if cfg.kind == "single-mlp":
        return SingleMLP(cfg.n_inputs, cfg.n_outputs, cfg.hidden)
    if cfg.kind == "gru":
        return GRUNet(cfg)
    return CNNGRUNet(cfg)


def example_input(cfg: DynamicsNetConfig, batch: int = 2) -> torch.Tensor:
    """A batch-2 example (a batch-1 example lets an exporter fix the batch size at 1)."""
    shape = (batch, cfg.window, cfg.n_inputs) if cfg.sequence else (batch, cfg.n_inputs)
    return torch.zeros(shape, dtype=torch.float32)


def export_traced(model: nn.Module, example: torch.Tensor) -> bytes:
    """ONNX bytes of `model` (eval mode, float32, TorchScript exporter): input `x` -> output `y`, dynamic batch axis.

    `example` must have a batch of 2 or more: with 1 the exporter may fix the batch size at 1.
    """
    was_training = model.training
    model.eval()
    buf = io.BytesIO()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            torch.onnx.export(model, (example,), buf, input_names=["x"], output_names=["y"],
                              dynamic_axes={"x": {0: "batch"}, "y": {0: "batch"}}, opset_version=ONNX_OPSET,
                              dynamo=False)
    finally:
        model.train(was_training)
    return buf.getvalue()


def export_onnx(model: nn.Module, cfg: DynamicsNetConfig) -> bytes:
    """ONNX bytes of `model` (eval mode, float32), input `x` [batch, (W,) d] -> output `y` [batch, n]."""
    return export_traced(model, example_input(cfg))


def onnx_matches_torch(model: nn.Module, onnx_bytes: bytes, x: np.ndarray) -> float:
    """Largest |ONNX - torch| over the batch x (float32; eval mode): what the export check compares."""
    sess = make_session(onnx_bytes)
    xx = np.ascontiguousarray(x, dtype=np.float32)
    y_onnx = sess.run(["y"], {"x": xx})[0]
    was_training = model.training
    model.eval()
    with torch.no_grad():
        y_torch = model(torch.from_numpy(xx)).numpy()
    model.train(was_training)
    return float(np.max(np.abs(y_onnx - y_torch)))
