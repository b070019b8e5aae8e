"""Train seed 004's window estimators on recordings of tendon channels (torch; the bundle holds ONNX only).

Data: `SeqData` holds per-sample features x [N, F] (raw units), targets y [N, O] and, per sample, the index of
the first sample of its segment (a recording, an episode, a trial), so that no window crosses two segments.
The window of sample t is x[t - W + 1 .. t]; before a segment has W samples the missing past is filled with the
segment's first sample (what the runtime session outputs during warm-up, flagged there).

Scaling (seed 004: "normalized by min-max scaling"): features to [-1, 1] by the training minimum and maximum
(`service.estimators.scaling.MinMax`); targets likewise (stored as the manifest's output scale: mean, std).

Training (seed 004 §Learning overview): Adam (lr 1e-3, betas 0.9/0.999), Huber loss (delta 1.0) on the scaled
targets, batch 64, dropout 0.2 in the network; the epoch with the lowest validation RMSE of |F| is kept (the
validation set is its own recording, never the test interval).
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from service.estimators.scaling import MinMax
from service.learning.seq_nets import SeqNet, SeqNetConfig, build_seq_net, torch_predict

#: Seed 004's 6 features: [q_x+, q_y+, F_Tx+, F_Tx-, F_Ty+, F_Ty-] = tendon_pos_1, tendon_pos_3, tendon_tension_1..4.
SEED004_INPUTS: tuple[tuple[str, int], ...] = (("tendon_pos", 0), ("tendon_pos", 2), ("tendon_tension", 0),
                                                ("tendon_tension", 1), ("tendon_tension", 2), ("tendon_tension", 3))
SEED004_OUTPUTS = ("f_x", "f_y")
WRENCH_AXES = ("f_x", "f_y", "f_z", "m_x", "m_y", "m_z")


def feature_names(inputs: Sequence[tuple[str, int]]) -> list[str]:
    return [f"{ch}_{col + 1}" for ch, col in inputs]


def select_features(channels: dict[str, np.ndarray | None], inputs: Sequence[tuple[str, int]]) -> np.ndarray:
    """Columns `inputs` ((channel, column) pairs) of the named channels, [N, F] float64."""
    cols = []
    for ch, col in inputs:
        arr = channels.get(ch)
        if arr is None:
            raise KeyError(f"input channel {ch!r} missing")
        cols.append(np.asarray(arr, dtype=float)[:, col])
    return np.stack(cols, axis=1)


@dataclass(frozen=True)
class SeqData:
    """Features x [N, F], targets y [N, O], segment start per sample [N] (and an optional time t [N], s)."""

    x: np.ndarray
    y: np.ndarray
    start: np.ndarray
    t: np.ndarray | None = None
    names: tuple[str, ...] = ()

    def __len__(self) -> int:
        return int(self.x.shape[0])

    @staticmethod
    def from_segments(segments: Sequence[tuple[np.ndarray, np.ndarray]], t: Sequence[np.ndarray] | None = None,
                      names: Sequence[str] = ()) -> SeqData:
        xs, ys, starts = [], [], []
        offset = 0
        for x, y in segments:
            xs.append(np.asarray(x, dtype=float))
            ys.append(np.asarray(y, dtype=float))
            starts.append(np.full(len(x), offset, dtype=np.int64))
            offset += len(x)
        return SeqData(np.concatenate(xs), np.concatenate(ys), np.concatenate(starts),
                       None if t is None else np.concatenate([np.asarray(v, dtype=float) for v in t]), tuple(names))

    def subset(self, rows: np.ndarray) -> SeqData:
        """The rows `rows` (sorted); each run of consecutive rows inside one segment becomes its own segment."""
        rows = np.asarray(rows, dtype=np.int64)
        new_start = np.empty(len(rows), dtype=np.int64)
        for i, r in enumerate(rows):
            if i == 0 or r != rows[i - 1] + 1 or self.start[r] != self.start[rows[i - 1]]:
                new_start[i] = i
            else:
                new_start[i] = new_start[i - 1]
        return SeqData(self.x[rows], self.y[rows], new_start, None if self.t is None else self.t[rows], self.names)

    def window_index(self, window: int, rows: np.ndarray | None = None) -> np.ndarray:
        """idx [M, W]: the rows of each sample's window (oldest first), clamped at the segment start."""
        rows = np.arange(len(self)) if rows is None else np.asarray(rows, dtype=np.int64)
        idx = rows[:, None] - (window - 1) + np.arange(window)[None, :]
        return np.maximum(idx, self.start[rows][:, None])

    def segment_position(self) -> np.ndarray:
        """Samples since the segment's first one (0 there): < W - 1 means the window is padded (warm-up)."""
        return np.arange(len(self)) - self.start


@dataclass(frozen=True)
class Scaling:
    x: MinMax
    y: MinMax
    delta_scale: tuple[float, ...] | None = None

    @staticmethod
    def fit(data: SeqData) -> Scaling:
        xs = MinMax.fit(data.x)
        xn = xs.transform(data.x)
        same = data.start[1:] == data.start[:-1]
        inc = np.diff(xn, axis=0)[same]
        sd = np.std(inc, axis=0) if len(inc) else np.ones(xn.shape[1])
        return Scaling(xs, MinMax.fit(data.y), tuple(float(1.0 / s) if s > 0 else 1.0 for s in sd))

    def to_dict(self) -> dict[str, Any]:
        return {"x_low": self.x.low.tolist(), "x_high": self.x.high.tolist(), "y_low": self.y.low.tolist(),
                "y_high": self.y.high.tolist(), "delta_scale": list(self.delta_scale or ())}


@dataclass(frozen=True)
class TrainConfig:
    epochs: int = 100
    batch_size: int = 64
    lr: float = 1e-3
    huber_delta: float = 1.0
    seed: int = 0
    threads: int = 1
    stride: int = 1  # each epoch uses every stride-th window (a random offset per epoch)
    max_seconds: float | None = None  # stop after this much training time (the best epoch so far is kept)
    patience: int | None = None  # stop when the validation RMSE has not improved for this many epochs

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class TrainResult:
    best_epoch: int = 0
    epochs_run: int = 0
    best_val_rmse: float = float("inf")
    seconds: float = 0.0
    history: list[dict[str, float]] = field(default_factory=list)
    stopped: str = "epochs"

    def to_dict(self) -> dict[str, Any]:
        return {"best_epoch": self.best_epoch, "epochs_run": self.epochs_run, "best_val_rmse": self.best_val_rmse,
                "seconds": round(self.seconds, 1), "stopped": self.stopped}


@dataclass
class SeqModel:
    """A trained window network with its scaling (what a bundle needs)."""

    net: SeqNet
    config: SeqNetConfig
    scaling: Scaling
    train: TrainResult | None = None

    def windows(self, data: SeqData, rows: np.ndarray | None = None) -> np.ndarray:
        """Scaled windows [M, W, F] float32 of `data`'s rows."""
        xn = self.scaling.x.transform(data.x).astype(np.float32)
        return xn[data.window_index(self.config.window, rows)]

    def predict(self, data: SeqData, rows: np.ndarray | None = None, batch: int = 2048) -> np.ndarray:
        """Torch (eval) predictions in physical units [M, O] (the bench scores the ONNX runtime instead)."""
        rows = np.arange(len(data)) if rows is None else rows
        out = []
        for i in range(0, len(rows), batch):
            out.append(torch_predict(self.net, self.windows(data, rows[i:i + batch])))
        yn = np.concatenate(out) if out else np.zeros((0, self.config.n_outputs))
        return self.scaling.y.inverse(yn.astype(float))


def rmse_norm(pred: np.ndarray, y: np.ndarray) -> float:
    """RMSE of the force vector's error magnitude, sqrt(mean |F_hat - F|^2)."""
    return float(np.sqrt(np.mean(np.sum((pred - y) ** 2, axis=1))))


def set_threads(threads: int) -> None:
    import torch

    torch.set_num_threads(max(1, int(threads)))


def train_seq_model(cfg: SeqNetConfig, train: SeqData, val: SeqData | None, tc: TrainConfig,
                    progress: Callable[[int, int, dict[str, float]], None] | None = None,
                    scaling: Scaling | None = None) -> SeqModel:
    """Fit `cfg` on `train` (scaling from it unless given); keep the epoch with the best validation RMSE."""
    import torch

    set_threads(tc.threads)
    scaling = scaling or Scaling.fit(train)
    if cfg.deltas and cfg.delta_scale is None:
        cfg = SeqNetConfig.from_dict(cfg.to_dict() | {"delta_scale": list(scaling.delta_scale or ())})
    net = build_seq_net(cfg, tc.seed)
    model = SeqModel(net, cfg, scaling)
    rng = np.random.default_rng(tc.seed)
    xn = torch.from_numpy(scaling.x.transform(train.x).astype(np.float32))
    yn = torch.from_numpy(scaling.y.transform(train.y).astype(np.float32))
    idx_all = torch.from_numpy(train.window_index(cfg.window))
    opt = torch.optim.Adam(net.parameters(), lr=tc.lr, betas=(0.9, 0.999))
    loss_fn = torch.nn.HuberLoss(delta=tc.huber_delta)
    res = TrainResult()
    best_state = copy.deepcopy(net.state_dict())
    t0 = time.perf_counter()
    since_best = 0
    for epoch in range(1, tc.epochs + 1):
        net.train()
        offset = int(rng.integers(tc.stride)) if tc.stride > 1 else 0
        rows = np.arange(offset, len(train), tc.stride)
        rows = rows[rng.permutation(len(rows))]
        total, count = 0.0, 0
        for i in range(0, len(rows), tc.batch_size):
            b = torch.from_numpy(rows[i:i + tc.batch_size])
            xb = xn[idx_all[b]]
            opt.zero_grad()
            loss = loss_fn(net(xb), yn[b])
            loss.backward()
            opt.step()
            total += loss.item() * len(b)
            count += len(b)
        val_rmse = rmse_norm(model.predict(val), val.y) if val is not None else float("nan")
        entry = {"epoch": epoch, "train_loss": total / max(count, 1), "val_rmse": val_rmse,
                 "seconds": time.perf_counter() - t0}
        res.history.append(entry)
        res.epochs_run = epoch
        if val is None:
            res.best_epoch = epoch
            best_state = net.state_dict()
        elif val_rmse < res.best_val_rmse:
            res.best_val_rmse, res.best_epoch = val_rmse, epoch
            best_state = copy.deepcopy(net.state_dict())
            since_best = 0
        else:
            since_best += 1
        if progress is not None:
            progress(epoch, tc.epochs, entry | {"best_val_rmse": res.best_val_rmse})
        if tc.max_seconds is not None and time.perf_counter() - t0 > tc.max_seconds and epoch < tc.epochs:
            res.stopped = "time"
            break
        if tc.patience is not None and since_best >= tc.patience:
            res.stopped = "patience"
            break
    net.load_state_dict(best_state)
    net.eval()
    res.seconds = time.perf_counter() - t0
    model.train = res
    return model


# --- recordings -----------------------------------------------------------------------------------------------------

def data_from_recordings(recordings: Sequence[Any], inputs: Sequence[tuple[str, int]] = SEED004_INPUTS,
                         outputs: Sequence[str] = SEED004_OUTPUTS) -> SeqData:
    """SeqData of recordings (each episode its own segment): tendon features, true wrench components."""
    out_cols = [WRENCH_AXES.index(o) for o in outputs]
    segments, times = [], []
    for rec in recordings:
        if rec.wrench is None:
            raise ValueError(f"recording of {rec.robot} has no true wrench to train on")
        x = select_features({"tendon_pos": rec.tendon_pos, "tendon_tension": rec.tendon_tension}, inputs)
        y = np.asarray(rec.wrench)[:, out_cols]
        ep = np.asarray(rec.episode)
        for e in np.unique(ep):
            m = ep == e
            segments.append((x[m], y[m]))
            times.append(np.asarray(rec.t)[m])
    return SeqData.from_segments(segments, times, feature_names(inputs))


def simulate(seconds: float, seed: int, effects: str | None = None) -> Any:
    """A `continuum` scenario recording (seed 004's random touching at 50 Hz)."""
    from service.sim.scenarios.continuum import generate

    return generate(None, seconds, seed, effects or "")


def channel_ranges(recordings: Sequence[Any], channels: Sequence[str] = ("tendon_pos", "tendon_tension")
                   ) -> dict[str, list[float]]:
    """valid_ranges entries: per channel [min per column..., max per column...] over the recordings."""
    out = {}
    for ch in channels:
        arr = np.concatenate([np.asarray(getattr(r, ch), dtype=float) for r in recordings])
        out[ch] = [*arr.min(axis=0).tolist(), *arr.max(axis=0).tolist()]
    return out


def dry_run_inputs(robot: Any, valid_ranges: dict[str, list[float]], n: int = 1) -> Any:
    """JointInputs of `n` samples at the middle of each tendon channel's valid range (q zero)."""
    from service.estimators.base import JointInputs

    chans = {}
    for ch in ("tendon_pos", "tendon_tension"):
        v = np.asarray(valid_ranges[ch], dtype=float)
        half = len(v) // 2
        chans[ch] = np.tile(0.5 * (v[:half] + v[half:]), (n, 1))
    return JointInputs.build(robot, np.zeros((n, robot.dof)), **chans)


def write_sequence_bundle(directory: str | Path, *, model: SeqModel, onnx_model: bytes, robot: Any, name: str,
                          version: str, provenance: Any, valid_ranges: dict[str, list[float]],
                          inputs: Sequence[tuple[str, int]] = SEED004_INPUTS,
                          outputs: Sequence[str] = SEED004_OUTPUTS, units: Sequence[str] | None = None,
                          settings: dict[str, Any] | None = None, benchmarks: dict[str, Any] | None = None,
                          readme: str | None = None, overwrite: bool = False) -> Path:
    """A `sequence` bundle: the ONNX window network, min-max normaliser, output scale, window and channels.

    Written with `write_bundle`, then verified with every `verify_bundle` check except its dry run (which feeds no
    tendon channels: see the report of issue 10) and a dry run of its own at the middle of the tendon ranges;
    on any failure the directory is removed and the error raised.
    """
    import shutil

    from service.bundles.load import BundleVerificationError, verify_bundle
    from service.bundles.manifest import FeatureSpecModel, Manifest, Normaliser, OutputScale
    from service.bundles.write import NetworkSource, write_bundle
    from service.estimators.factory import estimator_from_manifest

    names = feature_names(inputs)
    unit_of = {"tendon_pos": "m", "tendon_tension": "N", "q": "rad"}
    feats = FeatureSpecModel(name="seed004-window", version=1, size=len(names), names=names,
                             units=list(units) if units is not None else [unit_of[c] for c, _ in inputs])
    st = {"window": model.config.window, "inputs": [[c, int(k)] for c, k in inputs], "outputs": list(outputs),
          "network": model.config.to_dict(), "rate_hz": 50.0,
          "warm_up": "until the session has seen `window` samples the missing past is its first sample; flagged "
                     "FLAG_WARMING_UP", **(settings or {})}
    path = write_bundle(
        directory, name=name, version=version, robot=robot, kind="sequence", provenance=provenance,
        output_frame="tip", features=feats,
        normaliser=Normaliser(kind="minmax", low=model.scaling.x.low.tolist(), high=model.scaling.x.high.tolist()),
        output_scale=OutputScale(mean=model.scaling.y.mean.tolist(), std=model.scaling.y.std.tolist()),
        valid_ranges=valid_ranges, settings=st, benchmarks=benchmarks,
        networks=[NetworkSource("wrench", onnx_model)], readme=readme, overwrite=overwrite, verify=False)
    try:
        failed = [c for c in verify_bundle(path, robot=robot) if not c.ok and c.name != "dry run"]
        if failed:
            raise BundleVerificationError(path, "verification failed: " + "; ".join(f"{c.name}: {c.detail}"
                                                                                    for c in failed), "write")
        manifest = Manifest.model_validate_json((path / "manifest.json").read_text())
        est = estimator_from_manifest(robot, manifest, path)
        out = est.estimate(dry_run_inputs(robot, valid_ranges))
        if out.wrench.shape != (1, 6) or not np.all(np.isfinite(out.wrench)):
            raise BundleVerificationError(path, "dry run at mid-range tendon inputs is not a finite [1, 6] answer",
                                          "dry run")
    except BaseException:
        shutil.rmtree(path, ignore_errors=True)
        raise
    return path
