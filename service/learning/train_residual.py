"""Training the free-motion models of the residual estimators (seeds 001 and 002) and fitting their Kalman filter.

Data: recordings without contact (seed 001 §3: "a wide range of repeated movements within the workspace in a
non-contact state"; seed 002 §III.A: free motion, where the external force is known to be zero). Inputs are the
channels [q, qd] (plus the declared payload mass where the training recording carries several, as seed 001's 100 /
300 / 500 kg loads), min-max scaled to [-1, 1] (seed 001 §5.2; MATLAB's mapminmax default for seed 002); targets the
measured motor current (seed 001) or joint torque (seed 002: torque = current x motor constant), min-max scaled the
same way. Held-out validation = the last `val_fraction` of the episodes (by time; of each declared payload's episodes
when there are several), used for early stopping.

Optimiser: Adam, learning rate 1e-3, batch 200 (seed 001 Table 6), MSE summed over joints (each per-joint network
sees its own joint's loss at full weight). Per-joint and single MLPs: a strong L2 penalty l2 · sum of squared weights
in place of seed 002's Bayesian regularisation (MATLAB trainbr); sequence models: dropout 0.2 (Table 6), no L2.
`optimizer="lbfgs"` trains an MLP full-batch with L-BFGS (strong Wolfe line search; 20 iterations per "epoch"), the
maintained quasi-Newton stand-in for trainbr's Levenberg-Marquardt, which seed 002 used. The best epoch on
validation is kept. Threads: 1 by default (`DEFAULT_THREADS`).

Sequence windows: sample i of an episode sees rows i - W + 1 .. i, the episode's first row repeated before its start
(what the runtime session does with a fresh stream).
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from service.estimators.identified import IdentifiedModel, causal_acceleration
from service.estimators.kalman import KalmanFit, KalmanParams, episode_slices, fit_kalman
from service.estimators.onnx import make_session
from service.estimators.residual import (
    IdentifiedPredictor,
    MinMax,
    NetworkPredictor,
    ResidualEstimator,
    build_features,
    feature_names,
)
from service.learning.dynamics_nets import (
    DynamicsNetConfig,
    JointMLPs,
    ModelKind,
    build_dynamics_net,
    export_onnx,
    onnx_matches_torch,
)
from service.recordings import Recording
from service.robots.robot import Robot

#: torch intra-op threads. 1 by default: these nets are small, and on the shared 2-core machine one thread measured
#: 20x faster per step than two (CNN-GRU: 22 vs 480 ms per batch of 200 under load); never more than 2.
DEFAULT_THREADS = 1
#: Largest |ONNX - torch| (normalised output units) accepted at export.
ONNX_TOLERANCE = 1e-4


def set_threads(n: int = DEFAULT_THREADS) -> None:
    torch.set_num_threads(n)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:
        pass


@dataclass(frozen=True)
class TrainConfig:
    epochs: int = 100  # seed 001 Table 6
    batch: int = 200  # seed 001 Table 6
    lr: float = 1e-3  # seed 001 Table 6 / Table 4
    l2: float = 1e-5  # MLPs: coefficient of sum(w²) (strong L2 in place of Bayesian regularisation)
    patience: int = 20  # epochs without validation improvement before stopping
    val_fraction: float = 0.2  # seed 001 §5.2: 80 % / 20 %
    samples_per_epoch: int | None = None  # subsample the training rows each epoch (None: all)
    lr_final: float = 0.1  # cosine decay to lr · lr_final over the epochs
    optimizer: str = "adam"  # "adam" (seed 001) or "lbfgs" (MLPs only: full-batch quasi-Newton, see module doc)
    lbfgs_rows: int = 100_000  # L-BFGS: largest full batch (rows subsampled once beyond it)
    seed: int = 0
    threads: int = DEFAULT_THREADS

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


# --- data -----------------------------------------------------------------------------------------------------------

def free_episode_rows(rec: Recording) -> np.ndarray:
    """Rows of the episodes without contact.

    x_phase == 0 (heavy-payload), x_contact_episode == 0 (excitation), else the episodes whose ground-truth wrench is
    zero throughout (all rows when the recording has no wrench).
    """
    if "x_phase" in rec.extra:
        return np.asarray(rec.extra["x_phase"]) == 0
    if "x_contact_episode" in rec.extra:
        return np.asarray(rec.extra["x_contact_episode"]) == 0
    if rec.wrench is None:
        return np.ones(rec.n_samples, dtype=bool)
    contact = np.any(rec.wrench != 0, axis=1)
    bad = np.unique(rec.episode[contact])
    return ~np.isin(rec.episode, bad)


def default_channels(rec: Recording) -> list[str]:
    """q, qd, plus load_mass when the recording's declared payload varies."""
    ch = ["q", "qd"]
    if rec.load_mass is not None and np.ptp(rec.load_mass) > 0:
        ch.append("load_mass")
    return ch


def measured(robot: Robot, rec: Recording, target: str) -> np.ndarray:
    """The training target: motor current (A) or joint torque (K_T·gear·I for a motor-current robot)."""
    if target == "cur":
        if rec.cur is None:
            raise ValueError("target cur needs a recording with motor currents")
        return np.asarray(rec.cur)
    if rec.tau is not None:
        return np.asarray(rec.tau)
    if rec.cur is not None and robot.sensing_mode == "motor_current":
        return np.asarray(rec.cur) * robot.sensing.current_to_torque
    raise ValueError("target tau needs joint torques or motor currents")


def split_by_episode(episodes: np.ndarray, val_fraction: float,
                     groups: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Boolean masks (train, val): the last `val_fraction` of the distinct episodes (in time order) validate.

    groups [N] (optional, e.g. the declared payload mass per row): the split is made within each group, so that the
    last `val_fraction` of every group's episodes validate. Without it a recording that runs its loads one after
    the other (heavy-payload: 100, then 300, then 500 kg) would validate on the last load only, and early stopping
    would pick the epoch that suits that load.
    """
    episodes = np.asarray(episodes)
    if groups is not None:
        groups = np.asarray(groups)
        if groups.shape[0] != episodes.shape[0]:
            raise ValueError(f"split_by_episode: {groups.shape[0]} group labels for {episodes.shape[0]} rows")
        val = np.zeros(episodes.shape[0], dtype=bool)
        for g in dict.fromkeys(groups.tolist()):
            sel = groups == g
            _, v = split_by_episode(episodes[sel], val_fraction)
            val[np.flatnonzero(sel)[v]] = True
        return ~val, val
    uniq = list(dict.fromkeys(episodes.tolist()))
    n_val = int(round(val_fraction * len(uniq)))
    if val_fraction > 0 and len(uniq) >= 2:
        n_val = max(1, n_val)
    val_eps = set(uniq[len(uniq) - n_val:]) if n_val else set()
    val = np.isin(episodes, list(val_eps))
    return ~val, val


class Windows:
    """Sliding windows [W, d] ending at each row, built per batch from a padded copy (no [N, W, d] array)."""

    def __init__(self, x: np.ndarray, episodes: np.ndarray | None, window: int):
        self.window = window
        parts, starts = [], []
        offset = 0
        for sl in episode_slices(episodes, x.shape[0]):
            seg = x[sl]
            pad = np.repeat(seg[:1], window - 1, axis=0)
            parts.append(np.concatenate([pad, seg], axis=0))
            starts.append(offset + np.arange(seg.shape[0]))
            offset += seg.shape[0] + window - 1
        self.padded = np.concatenate(parts, axis=0).astype(np.float32)
        self.start = np.concatenate(starts)  # window of row i = padded[start[i] : start[i] + W]
        self._ar = np.arange(window)

    def __len__(self) -> int:
        return int(self.start.shape[0])

    def take(self, rows: np.ndarray) -> np.ndarray:
        return self.padded[self.start[rows][:, None] + self._ar[None, :]]


def _inputs(cfg: DynamicsNetConfig, z: np.ndarray, episodes: np.ndarray | None) -> Callable[[np.ndarray], np.ndarray]:
    if cfg.sequence:
        w = Windows(z, episodes, cfg.window)
        return w.take
    z32 = z.astype(np.float32)
    return lambda rows: z32[rows]


# --- networks ---------------------------------------------------------------------------------------------------------

@dataclass
class FreeMotionNet:
    """A trained free-motion network with its scalers; predicts in the target's units."""

    kind: ModelKind
    net_cfg: DynamicsNetConfig
    model: nn.Module
    x_norm: MinMax
    y_norm: MinMax
    channels: list[str]
    target: str
    train_cfg: TrainConfig
    history: dict[str, Any] = field(default_factory=dict)
    _onnx: bytes | None = None

    def predict(self, x: np.ndarray, episodes: np.ndarray | None = None, batch: int = 8192) -> np.ndarray:
        """Torch prediction [N, n] for raw features x [N, d] (windows restart at each episode)."""
        z = self.x_norm.transform(x)
        take = _inputs(self.net_cfg, z, episodes)
        self.model.eval()
        out = []
        with torch.no_grad():
            for lo in range(0, x.shape[0], batch):
                rows = np.arange(lo, min(lo + batch, x.shape[0]))
                out.append(self.model(torch.from_numpy(take(rows))).numpy())
        yn = np.concatenate(out) if out else np.zeros((0, self.net_cfg.n_outputs))
        return self.y_norm.inverse(yn.astype(float))

    @property
    def onnx(self) -> bytes:
        if self._onnx is None:
            self._onnx = export_onnx(self.model, self.net_cfg)
        return self._onnx

    def verify_onnx(self, x: np.ndarray, episodes: np.ndarray | None = None, n: int = 64) -> float:
        """Largest |ONNX - torch| on the first n inputs (normalised units); raises beyond ONNX_TOLERANCE."""
        z = self.x_norm.transform(x[: max(n, 1)])
        take = _inputs(self.net_cfg, z, None if episodes is None else episodes[: max(n, 1)])
        diff = onnx_matches_torch(self.model, self.onnx, take(np.arange(z.shape[0])))
        if diff > ONNX_TOLERANCE:
            raise RuntimeError(f"ONNX export of {self.kind} differs from torch by {diff:.3g}")
        return diff

    def predictor(self) -> NetworkPredictor:
        window = self.net_cfg.window if self.net_cfg.sequence else 0
        return NetworkPredictor(make_session(self.onnx), self.channels, self.x_norm, self.y_norm.mean,
                                self.y_norm.std, window, kind=self.kind)


def _joint_slices(model: nn.Module, j: int) -> dict[str, tuple[slice | int, ...]]:
    """State-dict entries (name -> index) holding network j of a `JointMLPs` (nothing else depends on them)."""
    h = model.hidden
    rows = slice(j * h, (j + 1) * h)
    return {"first.weight": (rows,), "first.bias": (rows,), "w_out": (j,), "b_out": (j,)}


def _copy_joint(dst: dict[str, torch.Tensor], src: dict[str, torch.Tensor], model: nn.Module, j: int) -> None:
    """Copy network j's parameters from state dict src into state dict dst (in place)."""
    for name, idx in _joint_slices(model, j).items():
        dst[name][idx] = src[name][idx].detach().clone()


def _l2(model: nn.Module) -> torch.Tensor:
    ws = model.weights() if hasattr(model, "weights") else [p for n, p in model.named_parameters() if "weight" in n]
    return sum((w**2).sum() for w in ws)  # type: ignore[return-value]


def train_network(kind: ModelKind, x: np.ndarray, y: np.ndarray, episodes: np.ndarray | None, *,
                  channels: Sequence[str], target: str, cfg: TrainConfig = TrainConfig(), window: int = 16,
                  hidden: int = 100, x_val: np.ndarray | None = None, y_val: np.ndarray | None = None,
                  episodes_val: np.ndarray | None = None, x_norm: MinMax | None = None,
                  groups: np.ndarray | None = None, log: Callable[[str], None] | None = None) -> FreeMotionNet:
    """Train one free-motion network on raw features x [N, d] and targets y [N, n].

    Without x_val the last `cfg.val_fraction` of the episodes validate (of each group's episodes when groups [N]
    is given: `split_by_episode`). Scalers are fitted on the training rows (x_norm overrides the input scaler).
    """
    set_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    if x_val is None:
        ep = np.zeros(x.shape[0], dtype=np.int64) if episodes is None else np.asarray(episodes)
        tr, va = split_by_episode(ep, cfg.val_fraction, groups)
        x_val, y_val, episodes_val = x[va], y[va], ep[va]
        x, y, episodes = x[tr], y[tr], ep[tr]
    assert y_val is not None
    x_norm = x_norm or MinMax.fit(x)
    y_norm = MinMax.fit(y)
    net_cfg = DynamicsNetConfig(kind=kind, n_inputs=x.shape[1], n_outputs=y.shape[1], hidden=hidden, window=window)
    model = build_dynamics_net(net_cfg)
    take_tr = _inputs(net_cfg, x_norm.transform(x), episodes)
    take_va = _inputs(net_cfg, x_norm.transform(x_val), episodes_val)
    yt = torch.from_numpy(y_norm.transform(y).astype(np.float32))
    yv = torch.from_numpy(y_norm.transform(y_val).astype(np.float32))
    use_l2 = kind in ("joint-mlp", "single-mlp") and cfg.l2 > 0
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    n_tr = x.shape[0]
    per_epoch = n_tr if cfg.samples_per_epoch is None else min(n_tr, cfg.samples_per_epoch)
    best, best_state, best_epoch, stale = math.inf, copy.deepcopy(model.state_dict()), 0, 0
    # Per-joint networks are independent (seed 002 §III.A: "each joint's identification error is used to train the
    # respective neural network"): each keeps its own best epoch on its own validation loss, so that one noisy
    # joint's validation curve does not stop or pick the epoch of the others.
    per_joint = isinstance(model, JointMLPs)
    best_j = np.full(net_cfg.n_outputs, math.inf)
    best_epoch_j = np.zeros(net_cfg.n_outputs, dtype=int)
    hist: list[dict[str, float]] = []
    t0 = time.time()

    def val_losses() -> np.ndarray:
        model.eval()
        total = np.zeros(net_cfg.n_outputs)
        with torch.no_grad():
            for lo in range(0, x_val.shape[0], 8192):
                rows = np.arange(lo, min(lo + 8192, x_val.shape[0]))
                pred = model(torch.from_numpy(take_va(rows)))
                total += ((pred - yv[rows]) ** 2).sum(dim=0).double().numpy()
        model.train()
        return total / max(1, x_val.shape[0])

    def keep_best(epoch: int) -> tuple[float, bool]:
        """Validate; keep the best state (per joint for JointMLPs). (validation loss, improved)."""
        nonlocal best, best_state, best_epoch
        vj = val_losses()
        v = float(vj.sum())
        if per_joint:
            better = vj < best_j - 1e-9
            if better.any():
                state = model.state_dict()
                for j in np.flatnonzero(better):
                    _copy_joint(best_state, state, model, int(j))
                best_j[better], best_epoch_j[better] = vj[better], epoch
                best, best_epoch = float(best_j.sum()), epoch
            return v, bool(better.any())
        if v < best - 1e-9:
            best, best_state, best_epoch = v, copy.deepcopy(model.state_dict()), epoch
            return v, True
        return v, False

    if cfg.optimizer == "lbfgs" and not net_cfg.sequence:
        rows_all = np.arange(n_tr) if n_tr <= cfg.lbfgs_rows else np.sort(rng.choice(n_tr, cfg.lbfgs_rows, False))
        xb_all = torch.from_numpy(take_tr(rows_all))
        yb_all = yt[rows_all]
        opt = torch.optim.LBFGS(model.parameters(), lr=1.0, max_iter=20, history_size=50,
                                line_search_fn="strong_wolfe")

        def closure() -> torch.Tensor:
            opt.zero_grad(set_to_none=True)
            loss = ((model(xb_all) - yb_all) ** 2).sum(dim=1).mean()
            total = loss + cfg.l2 * _l2(model) if use_l2 else loss
            total.backward()
            return total

        for epoch in range(cfg.epochs):
            model.train()
            opt.step(closure)
            with torch.no_grad():
                tr_loss = float(((model(xb_all) - yb_all) ** 2).sum(dim=1).mean())
            v, improved = keep_best(epoch)
            hist.append({"epoch": epoch, "train": tr_loss, "val": v, "lr": 1.0})
            if log:
                log(f"{kind} L-BFGS step {epoch + 1}/{cfg.epochs}: train {tr_loss:.4g} val {v:.4g}")
            stale = 0 if improved else stale + 1
            if stale >= cfg.patience:
                break
    for epoch in range(cfg.epochs if not (cfg.optimizer == "lbfgs" and not net_cfg.sequence) else 0):
        frac = epoch / max(1, cfg.epochs - 1)
        lr = cfg.lr * (cfg.lr_final + (1 - cfg.lr_final) * 0.5 * (1 + math.cos(math.pi * frac)))
        for g in opt.param_groups:
            g["lr"] = lr
        model.train()
        order = rng.permutation(n_tr)[:per_epoch]
        run = 0.0
        for lo in range(0, per_epoch, cfg.batch):
            rows = order[lo : lo + cfg.batch]
            xb = torch.from_numpy(take_tr(rows))
            pred = model(xb)
            loss = ((pred - yt[rows]) ** 2).sum(dim=1).mean()
            total = loss + cfg.l2 * _l2(model) if use_l2 else loss
            opt.zero_grad(set_to_none=True)
            total.backward()
            opt.step()
            run += float(loss.detach()) * rows.shape[0]
        v, improved = keep_best(epoch)
        hist.append({"epoch": epoch, "train": run / per_epoch, "val": v, "lr": lr})
        if log:
            log(f"{kind} epoch {epoch + 1}/{cfg.epochs}: train {run / per_epoch:.4g} val {v:.4g}")
        stale = 0 if improved else stale + 1
        if stale >= cfg.patience:
            break
    model.load_state_dict(best_state)
    model.eval()
    history = {"best_epoch": best_epoch, "best_val_mse_normalised": best, "epochs_run": len(hist),
               "seconds": time.time() - t0, "curve": hist}
    if per_joint:
        history |= {"best_epoch_per_joint": best_epoch_j.tolist(), "best_val_per_joint": best_j.tolist()}
    return FreeMotionNet(kind, net_cfg, model, x_norm, y_norm, list(channels), target, cfg, history)


def train_network_l2(kind: ModelKind, x: np.ndarray, y: np.ndarray, episodes: np.ndarray | None, *,
                     l2_grid: Sequence[float], cfg: TrainConfig = TrainConfig(), **kw: Any) -> FreeMotionNet:
    """`train_network` for each L2 coefficient of `l2_grid`; the one with the lowest validation loss (never test)."""
    from dataclasses import replace

    best: FreeMotionNet | None = None
    search = {}
    nets = []
    for l2 in l2_grid:
        net = train_network(kind, x, y, episodes, cfg=replace(cfg, l2=float(l2)), **kw)
        nets.append((float(l2), net))
        search[f"{l2:g}"] = net.history.get("best_val_per_joint", net.history["best_val_mse_normalised"])
        if best is None or net.history["best_val_mse_normalised"] < best.history["best_val_mse_normalised"]:
            best = net
    assert best is not None
    best.history["l2_search"] = search
    best.history["l2"] = best.train_cfg.l2
    if isinstance(best.model, JointMLPs) and len(nets) > 1:
        # Each joint's network takes the coefficient with its own lowest validation loss (the networks are
        # independent; the scalers are fitted on the same rows for every coefficient, so the parts fit together).
        state = best.model.state_dict()
        val_j = np.array([n.history["best_val_per_joint"] for _, n in nets])  # [grid, joints]
        pick = np.argmin(val_j, axis=0)
        for j, k in enumerate(pick):
            _copy_joint(state, nets[int(k)][1].model.state_dict(), best.model, j)
        best.model.load_state_dict(state)
        best.model.eval()
        best._onnx = None
        best.history["l2_per_joint"] = [nets[int(k)][0] for k in pick]
        best.history["best_val_per_joint"] = val_j[pick, np.arange(val_j.shape[1])].tolist()
        best.history["best_val_mse_normalised"] = float(np.sum(best.history["best_val_per_joint"]))
    return best


def train_free_motion(robot: Robot, rec: Recording, kind: ModelKind, *, rows: np.ndarray | None = None,
                      target: str | None = None, channels: Sequence[str] | None = None,
                      cfg: TrainConfig = TrainConfig(), window: int = 16, l2_grid: Sequence[float] | None = None,
                      log: Callable[[str], None] | None = None) -> FreeMotionNet:
    """Train a free-motion network on a recording's rows (default: its free-motion episodes)."""
    rows = free_episode_rows(rec) if rows is None else rows
    target = target or ("cur" if robot.sensing_mode == "motor_current" else "tau")
    channels = list(channels or default_channels(rec))
    x = build_features(channels, np.asarray(rec.q)[rows], np.asarray(rec.qd)[rows],
                       None if rec.load_mass is None else np.asarray(rec.load_mass)[rows])
    y = measured(robot, rec, target)[rows]
    ep = np.asarray(rec.episode)[rows]
    # Several declared payloads (seed 001's 100 / 300 / 500 kg): validate on the last repetitions of each.
    groups = np.asarray(rec.load_mass)[rows] if "load_mass" in channels and rec.load_mass is not None else None
    if l2_grid and kind in ("joint-mlp", "single-mlp"):
        return train_network_l2(kind, x, y, ep, l2_grid=l2_grid, channels=channels, target=target, cfg=cfg,
                                window=window, groups=groups, log=log)
    return train_network(kind, x, y, ep, channels=channels, target=target, cfg=cfg, window=window, groups=groups,
                         log=log)


# --- identified model ---------------------------------------------------------------------------------------------

def fit_identified(robot: Robot, rec: Recording, rows: np.ndarray | None = None, max_samples: int = 30000,
                   seed: int = 0, offset: bool = True) -> IdentifiedModel:
    """Least-squares identification on free-motion rows (qdd by the runtime's backward difference)."""
    rows = free_episode_rows(rec) if rows is None else rows
    qdd = causal_acceleration(rec.qd, rec.t, rec.episode)
    idx = np.flatnonzero(rows)
    # Skip each run's first sample (no acceleration estimate there).
    first = np.concatenate([[True], np.diff(rec.episode) != 0])
    idx = idx[~first[idx]]
    if idx.size > max_samples:
        idx = np.sort(np.random.default_rng(seed).choice(idx, max_samples, replace=False))
    tau = measured(robot, rec, "tau")
    return IdentifiedModel.fit(robot, rec.q[idx], rec.qd[idx], qdd[idx], tau[idx], rec.gravity[idx],
                               None if rec.load_mass is None else rec.load_mass[idx],
                               None if rec.load_com is None else rec.load_com[idx], offset=offset)


def identified_estimator(robot: Robot, model: IdentifiedModel, rec: Recording, kalman: KalmanParams | None = None,
                         **kw: Any) -> ResidualEstimator:
    dt = float(np.median(np.diff(rec.t))) if rec.n_samples > 1 else 1e-3
    return ResidualEstimator(robot, IdentifiedPredictor(model, dt), target="tau", kalman=kalman,
                             name=kw.pop("name", "identified"), **kw)


# --- evaluation helpers ---------------------------------------------------------------------------------------------

def run_by_episode(est: ResidualEstimator, rec: Recording, robot: Robot, rows: np.ndarray | None = None):  # noqa: ANN201
    """A fresh session per episode over `rows` (default all): the concatenated WrenchEstimate."""
    from service.estimators.base import JointInputs, WrenchEstimate

    idx = np.arange(rec.n_samples) if rows is None else np.flatnonzero(rows)
    inputs = JointInputs.from_recording(rec, robot).slice(idx)
    ep = np.asarray(rec.episode)[idx]
    parts = [est.estimate(inputs.slice(sl)) for sl in episode_slices(ep, idx.size)]
    return WrenchEstimate.concat(parts)


def true_tau_ext(robot: Robot, rec: Recording, rows: np.ndarray | None = None) -> np.ndarray:
    """J^T F of the ground-truth wrench (the external joint torque to recover), [N, n]."""
    from service.physics.core import Physics

    idx = np.arange(rec.n_samples) if rows is None else np.flatnonzero(rows)
    assert rec.wrench is not None
    return Physics(robot).external_torque(rec.q[idx], rec.wrench[idx], "flange")


def fit_residual_kalman(est: ResidualEstimator, robot: Robot, rec: Recording, rows: np.ndarray | None = None,
                        metric: str = "mae", seed: int = 0) -> KalmanFit:
    """Fit the Kalman settings of `est` (run without a filter) on a validation recording with ground truth."""
    bare = copy.copy(est)
    bare.kalman = None
    out = run_by_episode(bare, rec, robot, rows)
    idx = np.arange(rec.n_samples) if rows is None else np.flatnonzero(rows)
    truth = true_tau_ext(robot, rec, rows)
    assert out.tau_ext is not None
    return fit_kalman(out.tau_ext, truth, rec.qd[idx], rec.episode[idx], metric=metric, seed=seed)


# --- bundles ----------------------------------------------------------------------------------------------------------

def write_residual_bundle(directory: str | Path, robot: Robot, model: FreeMotionNet | IdentifiedModel, *,
                          version: str, name: str, provenance: Any, kalman: KalmanParams | None = None,
                          damping: float = 0.0, dt: float | None = None, benchmarks: dict[str, Any] | None = None,
                          readme: str | None = None, overwrite: bool = False) -> Path:
    """Write a `residual` bundle (service/bundles/write.py): network or identified model, Kalman settings."""
    import json

    from service.bundles.write import FileSource, NetworkSource, write_bundle
    from service.estimators.jacobian import WEAK_DIRECTION_RATIO

    settings: dict[str, Any] = {"damping": damping, "singular_ratio": WEAK_DIRECTION_RATIO}
    kw: dict[str, Any] = {}
    if isinstance(model, IdentifiedModel):
        settings |= {"model": "identified", "target": "tau", "identified_file": "identified.json",
                     "dt": dt if dt is not None else 1e-3}
        kw["files"] = [FileSource("identified.json", json.dumps(model.to_dict(), indent=1),
                                  "identified rigid-body + friction parameters")]
    else:
        names, units = feature_names(robot, model.channels)
        settings |= {"model": model.kind, "target": model.target, "channels": model.channels,
                     "window": model.net_cfg.window if model.net_cfg.sequence else 0,
                     "network": model.net_cfg.to_dict(), "training": model.train_cfg.to_dict()}
        kw["features"] = {"name": "residual-free-motion", "version": 1, "size": len(names), "names": names,
                          "units": units}
        kw["normaliser"] = {"kind": "minmax", "low": model.x_norm.low.tolist(), "high": model.x_norm.high.tolist()}
        kw["output_scale"] = {"mean": model.y_norm.mean.tolist(), "std": model.y_norm.std.tolist()}
        kw["networks"] = [NetworkSource("free_motion", model.onnx, file="free_motion.onnx")]
        lo, hi = model.x_norm.low, model.x_norm.high
        n = robot.dof
        if model.channels[:2] == ["q", "qd"]:
            kw["valid_ranges"] = {"q": [*lo[:n], *hi[:n]], "qd": [*lo[n:2 * n], *hi[n:2 * n]]}
    return write_bundle(directory, name=name, version=version, robot=robot, kind="residual", provenance=provenance,
                        kalman=None if kalman is None else kalman.to_dict(), settings=settings,
                        benchmarks=benchmarks, readme=readme, overwrite=overwrite, **kw)
