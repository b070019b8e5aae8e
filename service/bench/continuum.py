"""`wrench bench continuum`: seed 004 (Table 1, Figs. 6-10) on the continuum twin, and the real TDCR data.

Data (the `continuum` scenario: random touching of a tendon-driven segment at 50 Hz, realistic parameters with
tendon-sheath friction unless `effects` says otherwise; fixed seeds):
- training: one recording (`train_s` s); a random 10-s interval of it is held out (seed 004: "a random 10-s
  interval of data was taken as the validation set"; here it is never used for fitting or selection) and the
  training windows stop before it and restart after it;
- validation: its own recording (`val_s` s): the epoch with the lowest RMSE on it is kept;
- test: a separate recording (`test_s` s), streamed through a fresh session like seed 004's real-time run (Fig. 7).
Estimators (seed 004 §Learning overview; `service.learning.seq_nets`): MLP (current sample; the baseline), MLP on
the flattened window, SRN, LSTM, GRU (80 and 100 units, dropout 0.2, Huber delta 1.0, Adam 1e-3, batch 64, min-max
scaling), a TCN, and the decoupled half-width sub-estimators (seed 004 Fig. 9). With `deltas` (default) the window
networks also see each feature's increment (computed inside the ONNX graph). Every number is from the runtime
`SequenceEstimator` (numpy + ONNX Runtime, one window per call), never from torch.

Tables: RMSE and MAE of F_x, F_y and |F_c| (the error of the force magnitude, |F_hat| - |F|) on the held-out
interval and the separate recording; execution time per streaming prediction (`session.step` on one sample) and
of the bare network; FLOPs of single vs decoupled estimators; the coupling error of the decoupled estimators vs
the twin's misalignment; the window-length sweep; the MLP's error near reversals of the loading path (turning
points of the tendon tensions) vs elsewhere, with and without friction; and the real TDCR (../shared/data/
continuum_tdcr) with leave-one-trial-out validation, in the file's units and as a fraction of each channel's
range. Trained networks are cached under `out_dir/cache` by their configuration (pass reuse=False to retrain).
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from service.bench.user_tests import (
    TestRecordingError,
    channels_out,
    flagged_fraction,
    markdown_test_sets,
    out_of_range_channels,
)
from service.estimators.base import FLAG_OUT_OF_RANGE, JointInputs
from service.estimators.sequence import SequenceEstimator
from service.estimators.uncertainty import ConformalIntervals
from service.learning.seq_nets import (
    MAX_ABS_DIFF,
    RECURRENT,
    SEED004_GROUPS,
    SeqNetConfig,
    count_flops,
    export_onnx,
    n_parameters,
    onnx_matches_torch,
)
from service.learning.train_sequence import (
    SEED004_INPUTS,
    MinMax,
    Scaling,
    SeqData,
    TrainConfig,
    data_from_recordings,
    simulate,
    train_seq_model,
)
from service.sim.continuum import CONTINUUM_ROBOT

LABELS = {"mlp": "MLP", "mlp-window": "MLP (window)", "srn": "SRN", "lstm": "LSTM", "gru": "GRU", "tcn": "TCN"}
#: Seed 004 Table 1: RMSE, MAE of F_x, F_y, |F_c| (N) and the execution time per prediction (ms).
PAPER_TABLE1 = {
    "MLP": (0.072, 0.049, 0.121, 0.071, 0.127, 0.083, 26.5),
    "SRN": (0.047, 0.038, 0.088, 0.033, 0.089, 0.027, 28.0),
    "LSTM": (0.037, 0.021, 0.077, 0.030, 0.076, 0.030, 29.6),
    "GRU": (0.048, 0.031, 0.084, 0.034, 0.085, 0.041, 29.1),
}
RATE_HZ = 50.0
HOLDOUT_S = 10.0
TARGET_MS = 0.3  # issue 10: under 0.3 ms per streaming prediction
TRAIN_SEED, VAL_SEED, TEST_SEED = 4001, 4002, 4003


@dataclass(frozen=True)
class Plan:
    """How much of everything a run does (`FULL` / `QUICK`)."""

    train_s: float
    val_s: float
    test_s: float
    kinds: tuple[str, ...]
    epochs: dict[str, int]
    stride: int
    decoupled: tuple[str, ...]
    window: int = 50
    sweep_windows: tuple[int, ...] = (1, 2, 5, 10, 25, 50, 100)
    sweep_kind: str = "gru"
    sweep_train_s: float = 300.0
    sweep_epochs: int = 10
    misalignments: tuple[str, ...] = ("0", "3", "6", "10")
    timing_samples: int = 2000
    raw_kinds: tuple[str, ...] = ()  # also trained without the in-graph increments (seed 004's plain window)
    real_kinds: tuple[str, ...] = ("mlp", "mlp-window", "srn", "lstm", "gru", "tcn")
    real_angle_kinds: tuple[str, ...] = ("mlp", "lstm")  # with the camera segment angles (the upstream inputs)
    real_window: int = 20
    real_epochs: dict[str, int] = field(default_factory=dict)
    real_folds: int | None = None  # None: every trial
    real_stride: int = 1
    more_test_seeds: tuple[int, ...] = ()  # further separate recordings (test_s each) scored with Table 1's networks


FULL = Plan(train_s=600.0, val_s=60.0, test_s=120.0, kinds=("mlp", "mlp-window", "srn", "lstm", "gru", "tcn"),
            epochs={"mlp": 100, "mlp-window": 60, "srn": 20, "lstm": 20, "gru": 20, "tcn": 30}, stride=2,
            decoupled=("lstm",), raw_kinds=("lstm",), sweep_epochs=8,
            real_epochs={"mlp": 30, "mlp-window": 20, "srn": 4, "lstm": 4, "gru": 4, "tcn": 10}, real_stride=2,
            more_test_seeds=(4101, 4102, 4103))
QUICK = Plan(train_s=120.0, val_s=30.0, test_s=60.0, kinds=("mlp", "lstm", "gru", "tcn"),
             epochs={"mlp": 15, "mlp-window": 15, "srn": 2, "lstm": 2, "gru": 2, "tcn": 4}, stride=4,
             decoupled=("gru",), sweep_windows=(1, 10, 50), sweep_train_s=60.0, sweep_epochs=1,
             misalignments=("0", "10"), timing_samples=300, real_kinds=("mlp", "gru"), real_angle_kinds=("mlp",),
             real_folds=3,
             real_epochs={"mlp": 10, "gru": 1}, real_stride=2)


@dataclass
class ContinuumBenchConfig:
    quick: bool = False
    seed: int = 0
    effects: str = ""  # "" = the realistic twin (friction, misalignment 3 deg, noise, quantisation)
    deltas: bool = True
    epochs: int = 0  # > 0: override the recurrent/TCN epochs of the plan
    threads: int = 1
    real: bool = True
    reuse: bool = True
    out_dir: Path = Path("runs/bench-continuum")
    log: Callable[[str], None] = field(default=lambda s: None, repr=False)
    #: filled by `train_or_load`: (name, from the cache, training seconds when it was trained)
    trained: list[tuple[str, bool, float]] = field(default_factory=list, repr=False)
    #: the user's recordings (--test: TestRecording, checked by `check_test_recording`): continuum-twin ones are
    #: scored by Table 1's networks, real-TDCR ones by every leave-one-trial-out fold's networks
    tests: list[Any] = field(default_factory=list, repr=False)

    @property
    def plan(self) -> Plan:
        plan = QUICK if self.quick else FULL
        if self.epochs > 0:
            over = {k: (v if k.startswith("mlp") else self.epochs) for k, v in plan.epochs.items()}
            plan = replace(plan, epochs=over, sweep_epochs=max(1, self.epochs // 3))
        return plan


# --- trained networks (cached) ------------------------------------------------------------------------------------

@dataclass
class Trained:
    name: str
    config: SeqNetConfig
    scaling: Scaling
    onnx: bytes
    info: dict[str, Any]

    def estimator(self, robot: Any = CONTINUUM_ROBOT, inputs: Sequence[tuple[str, int]] = SEED004_INPUTS,
                  outputs: Sequence[str] = ("f_x", "f_y"), intervals: Any = None) -> SequenceEstimator:
        return SequenceEstimator(robot, self.onnx, window=self.config.window, low=self.scaling.x.low,
                                 high=self.scaling.x.high, out_mean=self.scaling.y.mean,
                                 out_std=self.scaling.y.std, inputs=inputs, outputs=outputs, name=self.name,
                                 intervals=intervals)


def _key(payload: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()[:16]


def train_or_load(name: str, cfg: SeqNetConfig, tc: TrainConfig, train: SeqData, val: SeqData | None,
                  data_desc: str, bc: ContinuumBenchConfig) -> Trained:
    """Train (or load from the cache) one network; export to ONNX and check it against torch at batch 1 and 3."""
    key = _key({"net": cfg.to_dict(), "train": tc.to_dict(), "data": data_desc, "v": 1})
    cache = bc.out_dir / "cache"
    onnx_path, meta_path = cache / f"{name}-{key}.onnx", cache / f"{name}-{key}.json"
    if bc.reuse and onnx_path.is_file() and meta_path.is_file():
        meta = json.loads(meta_path.read_text())
        sc = meta["scaling"]
        scaling = Scaling(MinMax(np.asarray(sc["x_low"]), np.asarray(sc["x_high"])),
                          MinMax(np.asarray(sc["y_low"]), np.asarray(sc["y_high"])), tuple(sc["delta_scale"]))
        bc.log(f"{name}: cached ({meta['info']['train']['epochs_run']} epochs)")
        bc.trained.append((name, True, float(meta["info"].get("train_seconds_total", float("nan")))))
        return Trained(name, SeqNetConfig.from_dict(meta["config"]), scaling, onnx_path.read_bytes(), meta["info"])
    t0 = time.perf_counter()

    def progress(epoch: int, total: int, m: dict[str, float]) -> None:
        bc.log(f"{name}: epoch {epoch}/{total} loss {m['train_loss']:.4f} val {m['val_rmse']:.4f} "
               f"(best {m['best_val_rmse']:.4f}) {m['seconds']:.0f} s")

    model = train_seq_model(cfg, train, val, tc, progress)
    onnx = export_onnx(model.net)
    rows = np.linspace(0, len(train) - 1, 3).astype(int)
    windows = model.windows(train, rows)
    diff = {"batch1": onnx_matches_torch(model.net, onnx, windows[:1]),
            "batch3": onnx_matches_torch(model.net, onnx, windows)}
    if max(diff.values()) > MAX_ABS_DIFF:
        raise RuntimeError(f"{name}: ONNX differs from torch by {max(diff.values()):.2e} (> {MAX_ABS_DIFF})")
    assert model.train is not None
    seconds = time.perf_counter() - t0
    info = {"train": model.train.to_dict(), "history": model.train.history, "onnx_vs_torch": diff,
            "n_parameters": n_parameters(model.net), "flops": count_flops(model.config),
            "train_seconds_total": seconds, "onnx_bytes": len(onnx)}
    bc.trained.append((name, False, seconds))
    cache.mkdir(parents=True, exist_ok=True)
    onnx_path.write_bytes(onnx)
    meta_path.write_text(json.dumps({"config": model.config.to_dict(), "scaling": model.scaling.to_dict(),
                                     "info": info}, indent=1))
    return Trained(name, model.config, model.scaling, onnx, info)


# --- evaluation ---------------------------------------------------------------------------------------------------

def sim_inputs(rec: Any, rows: slice | None = None) -> JointInputs:
    """JointInputs of a continuum recording: the tendon channels; q zeroed (the robot does not measure it)."""
    sl = rows or slice(None)
    tp, tt = np.asarray(rec.tendon_pos)[sl], np.asarray(rec.tendon_tension)[sl]
    return JointInputs.build(CONTINUUM_ROBOT, np.zeros((len(tp), 2)), tendon_pos=tp, tendon_tension=tt,  # type: ignore[arg-type]
                             t=np.asarray(rec.t)[sl])


def force_metrics(pred: np.ndarray, y: np.ndarray) -> dict[str, Any]:
    """RMSE and MAE of F_x, F_y and |F_c| (error of the magnitude), and the RMSE of the error vector."""
    err = pred - y
    mag = np.linalg.norm(pred, axis=1) - np.linalg.norm(y, axis=1)
    cols = {"f_x": err[:, 0], "f_y": err[:, 1], "|F|": mag}
    return {"rmse": {k: float(np.sqrt(np.mean(v ** 2))) for k, v in cols.items()},
            "mae": {k: float(np.mean(np.abs(v))) for k, v in cols.items()},
            "rmse_vector": float(np.sqrt(np.mean(np.sum(err ** 2, axis=1)))), "n": int(len(y))}


def stream(est: SequenceEstimator, inputs: JointInputs) -> tuple[np.ndarray, np.ndarray]:
    """A fresh session over `inputs` in order: predictions [N, n_out] and flags [N]."""
    out = est.estimate(inputs)
    return out.wrench[:, est.out_cols], out.flags


def time_streaming(est: SequenceEstimator, inputs: JointInputs, n: int) -> dict[str, float]:
    """Per-prediction time of `session.step` on one sample (inputs pre-sliced) and of the bare ONNX call (ms)."""
    n = min(n, inputs.n_samples)
    rows = [inputs.slice(slice(i, i + 1)) for i in range(n)]
    sess = est.session()
    for r in rows[: min(50, n)]:
        sess.step(r)  # warm the window and ONNX Runtime
    sess.reset()
    times = np.empty(n)
    for i, r in enumerate(rows):
        t0 = time.perf_counter()
        sess.step(r)
        times[i] = time.perf_counter() - t0
    window = np.zeros((1, est.window, len(est.inputs)), dtype=np.float32)
    bare = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter()
        est.run_window(window)
        bare[i] = time.perf_counter() - t0
    return {"median_ms": float(np.median(times) * 1e3), "mean_ms": float(np.mean(times) * 1e3),
            "p99_ms": float(np.percentile(times, 99) * 1e3), "onnx_median_ms": float(np.median(bare) * 1e3),
            "n": n}


def turning_points(s: np.ndarray, threshold: float) -> np.ndarray:
    """Indices of the turning points of `s`: extremes after which it moved back by more than `threshold`."""
    out = []
    hi = lo = ext = float(s[0])
    ext_i, direction = 0, 0
    for i, v in enumerate(np.asarray(s, dtype=float)):
        if direction == 0:
            hi, lo = max(hi, v), min(lo, v)
            if v - lo > threshold:
                direction, ext, ext_i = 1, v, i
            elif hi - v > threshold:
                direction, ext, ext_i = -1, v, i
        elif direction == 1:
            if v > ext:
                ext, ext_i = v, i
            elif ext - v > threshold:
                out.append(ext_i)
                direction, ext, ext_i = -1, v, i
        else:
            if v < ext:
                ext, ext_i = v, i
            elif v - ext > threshold:
                out.append(ext_i)
                direction, ext, ext_i = 1, v, i
    return np.asarray(out, dtype=np.int64)


def samples_since(events: np.ndarray, n: int) -> np.ndarray:
    """Samples since the latest event at or before each index (a large number before the first)."""
    marks = np.zeros(n, dtype=bool)
    marks[np.asarray(events, dtype=np.int64)] = True
    last = np.where(marks, np.arange(n), -10 ** 9)
    last = np.maximum.accumulate(last)
    return np.arange(n) - last


def reversal_mask(tension: np.ndarray, threshold_n: float = 0.3, after: int = 25) -> np.ndarray:
    """True within `after` samples after a turning point (> `threshold_n` back) of any tendon tension.

    The tensions are the loading path of seed 004 Fig. 2: the points where it reverses are where tendon-sheath
    friction leaves the tension inside the hysteresis band (F_f in its Fig. 2b).
    """
    t = np.asarray(tension, dtype=float)
    events = np.concatenate([turning_points(t[:, k], threshold_n) for k in range(t.shape[1])])
    return samples_since(np.unique(events), len(t)) < after


def reversal_split(err: np.ndarray, near: np.ndarray) -> dict[str, float]:
    """RMSE of the error vector near the reversals and elsewhere, their ratio and the share of squared error."""
    e2 = np.sum(err ** 2, axis=1)
    near_rmse = float(np.sqrt(np.mean(e2[near]))) if near.any() else float("nan")
    else_rmse = float(np.sqrt(np.mean(e2[~near]))) if (~near).any() else float("nan")
    return {"near_rmse": near_rmse, "else_rmse": else_rmse, "ratio": near_rmse / else_rmse,
            "near_fraction": float(near.mean()), "near_share_sq_error": float(e2[near].sum() / e2.sum())}


def branch_of(s: np.ndarray, threshold: float) -> np.ndarray:
    """+1 on the rising branch of `s`, -1 on the falling one.

    The branch is the direction of the last move beyond `threshold` (0 before the first such move).
    """
    out = np.zeros(len(s))
    hi = lo = ext = float(s[0])
    d = 0
    for i, v in enumerate(np.asarray(s, dtype=float)):
        if d == 0:
            hi, lo = max(hi, v), min(lo, v)
            d = 1 if v - lo > threshold else -1 if hi - v > threshold else 0
            ext = v
        elif d * (v - ext) > 0:
            ext = v
        elif abs(v - ext) > threshold:
            d, ext = -d, v
        out[i] = d
    return out


#: Unit vectors of the nominal tendon directions x+, x-, y+, y- in the force frame.
TENDON_DIRECTIONS = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])


def branch_split(residual: np.ndarray, tension: np.ndarray, threshold_n: float = 0.3) -> list[float]:
    """Per tendon: the force error along its direction, mean on the falling minus the rising branch of its tension.

    In N. A static map read across a hysteresis loop under-reads one branch and over-reads the other (seed 004
    Fig. 2); a path-independent error gives about 0.
    """
    out = []
    for k in range(tension.shape[1]):
        b = branch_of(tension[:, k], threshold_n)
        along = residual @ TENDON_DIRECTIONS[k]
        out.append(float(along[b < 0].mean() - along[b > 0].mean()))
    return out


def friction_reversals(rec: Any) -> np.ndarray:
    """Samples where the tendon-sheath friction of any tendon changes sign (the tendon's sliding reverses).

    From the twin's ground truth (x_tension_prox_k - x_tension_dist_k, N: what the routing's friction takes off
    the proximal tension); the estimators never see these columns.
    """
    ex = rec.extra
    fr = np.stack([np.asarray(ex[f"x_tension_prox_{k + 1}"]) - np.asarray(ex[f"x_tension_dist_{k + 1}"])
                   for k in range(4)], axis=1)
    return np.unique(np.nonzero(np.any(np.diff(np.sign(fr), axis=0) != 0, axis=1))[0] + 1)


#: Phases of the loading path (twin ground truth) for `path_phases`: (name, description).
PHASES = (("onset", "in contact, < 0.5 s after its onset"), ("contact", "in contact, later"),
          ("release", "free, < 0.5 s after the contact released"), ("free", "free, later"))
#: Bins (samples since the last tendon friction reversal) of `path_phases`' profile.
SINCE_BINS = (0, 10, 25, 50, 100, 10 ** 9)


def path_phases(err: np.ndarray, rec: Any, rows: np.ndarray, after: int = 25) -> dict[str, Any]:
    """RMSE (N) of the force-vector error by phase of the loading path and by time since a friction reversal.

    Phases from the twin's contact flag (x_contact): contact onset (the load rises from zero), contact, release
    (the load has just returned to zero: seed 004's case where static friction keeps the tension up) and free
    motion later; the profile bins the error by samples since the last tendon friction reversal
    (`friction_reversals`). `err` [len(rows), 2] is the error on `rows` of `rec`.
    """
    c = np.asarray(rec.extra["x_contact"]) > 0.5
    n = len(c)
    onsets = np.nonzero(~c[:-1] & c[1:])[0] + 1
    releases = np.nonzero(c[:-1] & ~c[1:])[0] + 1
    s_on, s_rel = samples_since(onsets, n)[rows], samples_since(releases, n)[rows]
    cc = c[rows]
    masks = {"onset": cc & (s_on < after), "contact": cc & (s_on >= after), "release": ~cc & (s_rel < after),
             "free": ~cc & (s_rel >= after)}
    e2 = np.sum(np.asarray(err) ** 2, axis=1)

    def rmse(m: np.ndarray) -> float:
        return float(np.sqrt(np.mean(e2[m]))) if m.any() else float("nan")

    since = samples_since(friction_reversals(rec), n)[rows]
    bins = [(a, b) for a, b in zip(SINCE_BINS[:-1], SINCE_BINS[1:], strict=True)]
    return {"phases": {k: rmse(m) for k, m in masks.items()},
            "phase_fraction": {k: float(m.mean()) for k, m in masks.items()},
            "since_friction_reversal": [rmse((since >= a) & (since < b)) for a, b in bins],
            "since_fraction": [float(np.mean((since >= a) & (since < b))) for a, b in bins]}


def _quadratic(x: np.ndarray) -> np.ndarray:
    cols = [np.ones(len(x)), *x.T] + [x[:, i] * x[:, j] for i in range(x.shape[1]) for j in range(i, x.shape[1])]
    return np.stack(cols, axis=1)


def _history(x: np.ndarray, lags: Sequence[int] = (1, 3, 10)) -> np.ndarray:
    out = []
    for lag in lags:
        past = np.concatenate([np.repeat(x[:1], lag, axis=0), x[:-lag]])
        out.append(np.tanh(20.0 * (x - past)))
    return np.concatenate(out, axis=1)


def stand_in_path_dependence(effects: str, train_s: float = 150.0, test_s: float = 80.0, seed: int = 11
                             ) -> dict[str, Any]:
    """Linear stand-ins (ridge on quadratic features): memoryless vs with a 10-sample history (tests/sim).

    Returns their RMSE of the force vector, the memoryless residual's branch split per tendon, its RMSE near
    tension reversals vs elsewhere, and both residuals by phase of the loading path (`path_phases`), on a
    separate recording.
    """
    tr, te = simulate(train_s, seed, effects), simulate(test_s, seed + 1, effects)

    def feats(rec: Any) -> np.ndarray:
        return np.concatenate([np.asarray(rec.tendon_pos)[:, [0, 2]] * 1e3, np.asarray(rec.tendon_tension)], axis=1)

    xa, xb = feats(tr), feats(te)
    mu, sd = xa.mean(0), xa.std(0)
    xa, xb = (xa - mu) / sd, (xb - mu) / sd
    ya, yb = np.asarray(tr.wrench)[:, :2], np.asarray(te.wrench)[:, :2]
    res = {}
    for name, f in (("memoryless", _quadratic), ("history", lambda x: np.concatenate([_quadratic(x), _history(x)],
                                                                                         axis=1))):
        a, b = f(xa), f(xb)
        w = np.linalg.solve(a.T @ a + 1e-3 * len(a) * np.eye(a.shape[1]), a.T @ ya)
        res[name] = b @ w - yb
    tension = np.asarray(te.tendon_tension)
    return {"rmse_memoryless": float(np.sqrt(np.mean(np.sum(res["memoryless"] ** 2, axis=1)))),
            "rmse_history": float(np.sqrt(np.mean(np.sum(res["history"] ** 2, axis=1)))),
            "branch_split_memoryless": branch_split(res["memoryless"], tension),
            "branch_split_history": branch_split(res["history"], tension),
            "reversal_memoryless": reversal_split(res["memoryless"], reversal_mask(tension)),
            "phases_memoryless": path_phases(res["memoryless"], te, np.arange(te.n_samples)),
            "phases_history": path_phases(res["history"], te, np.arange(te.n_samples))}


# --- the benchmark -------------------------------------------------------------------------------------------------

def _holdout_split(rec: Any, rng: np.random.Generator, window: int) -> tuple[SeqData, int, int]:
    """Training data without a random 10-s interval [a, b) (never a window across it); (data, a, b)."""
    n = rec.n_samples
    length = int(HOLDOUT_S * RATE_HZ)
    a = int(rng.integers(window, n - length - window))
    b = a + length
    full = data_from_recordings([rec])
    keep = np.concatenate([np.arange(0, a), np.arange(b, n)])
    return full.subset(keep), a, b


def _train_config(bc: ContinuumBenchConfig, kind: str, epochs: int | None = None) -> TrainConfig:
    plan = bc.plan
    return TrainConfig(epochs=epochs if epochs is not None else plan.epochs[kind], seed=bc.seed,
                       threads=bc.threads, stride=1 if kind.startswith("mlp") else plan.stride)


def _net_config(bc: ContinuumBenchConfig, kind: str, window: int | None = None, decoupled: bool = False
                ) -> SeqNetConfig:
    w = window or bc.plan.window
    if decoupled:
        return SeqNetConfig(kind, window=w, hidden=(40, 50), deltas=bc.deltas, groups=SEED004_GROUPS,
                            tcn_channels=16)
    return SeqNetConfig(kind, window=w, deltas=bc.deltas)


def run_misalignment(bc: ContinuumBenchConfig) -> list[dict[str, Any]]:
    """Single vs decoupled sub-estimators on twins with growing assembly misalignment (seed 004 eq. 6, Fig. 10)."""
    plan, s = bc.plan, bc.seed
    mis = []
    cases = [(f"{m} deg", f"misalignment(deg={m})") for m in plan.misalignments]
    cases.append(("0 deg, y tendons +5 deg", "misalignment(deg=0,t3=5,t4=5)"))
    base = bc.effects or "@realistic"
    for label, item in cases:
        eff = f"{base},{item}"
        m_train = data_from_recordings([simulate(plan.sweep_train_s, TRAIN_SEED + 30 + s, eff)])
        m_val = data_from_recordings([simulate(plan.val_s, VAL_SEED + 30 + s, eff)])
        m_test_rec = simulate(plan.test_s, TEST_SEED + 30 + s, eff)
        m_test = data_from_recordings([m_test_rec])
        dsc = f"continuum effects={eff!r} train={plan.sweep_train_s}@{TRAIN_SEED + 30 + s}"
        row: dict[str, Any] = {"case": label, "effects": eff}
        for tag, dec in (("single", False), ("decoupled", True)):
            tr = train_or_load(f"mis-{plan.sweep_kind}-{tag}", _net_config(bc, plan.sweep_kind, decoupled=dec),
                               _train_config(bc, plan.sweep_kind, plan.sweep_epochs), m_train, m_val, dsc, bc)
            p, _ = stream(tr.estimator(), sim_inputs(m_test_rec))
            m_rows = np.arange(plan.window - 1, len(m_test))
            row[tag] = force_metrics(p[m_rows], m_test.y[m_rows])
        mis.append(row)
    return mis


def run_continuum_bench(bc: ContinuumBenchConfig) -> dict[str, Any]:
    t_start = time.time()
    plan = bc.plan
    bc.out_dir.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(bc.seed)
    s = bc.seed
    bc.log(f"simulating: train {plan.train_s:g} s, val {plan.val_s:g} s, test {plan.test_s:g} s "
           f"(effects {bc.effects or '@realistic'})")
    train_rec = simulate(plan.train_s, TRAIN_SEED + s, bc.effects)
    val_rec = simulate(plan.val_s, VAL_SEED + s, bc.effects)
    test_rec = simulate(plan.test_s, TEST_SEED + s, bc.effects)
    train, a, b = _holdout_split(train_rec, rng, plan.window)
    val = data_from_recordings([val_rec])
    test = data_from_recordings([test_rec])
    desc = f"continuum effects={bc.effects!r} train={plan.train_s}@{TRAIN_SEED + s} holdout={a}:{b} " \
           f"val={plan.val_s}@{VAL_SEED + s}"
    hold_in = sim_inputs(train_rec, slice(a - plan.window + 1, b))
    hold_y = np.asarray(train_rec.wrench)[a:b, :2]
    test_in = sim_inputs(test_rec)
    scored = np.arange(plan.window - 1, len(test))  # seed 004 starts estimating once 50 samples are in

    def tc(kind: str, epochs: int | None = None) -> TrainConfig:
        return _train_config(bc, kind, epochs)

    def net(kind: str, window: int | None = None, decoupled: bool = False) -> SeqNetConfig:
        return _net_config(bc, kind, window, decoupled)

    # --- Table 1 ------------------------------------------------------------------------------------------------
    models: dict[str, Trained] = {}
    for kind in plan.kinds:
        models[LABELS[kind]] = train_or_load(kind, net(kind), tc(kind), train, val, desc, bc)
    for kind in plan.raw_kinds:
        models[f"{LABELS[kind]} (no increments)"] = train_or_load(f"{kind}-raw", replace(net(kind), deltas=False),
                                                                  tc(kind), train, val, desc, bc)
    for kind in plan.decoupled:
        models[f"{LABELS[kind]} decoupled"] = train_or_load(f"{kind}-decoupled", net(kind, decoupled=True),
                                                            tc(kind), train, val, desc, bc)
    table: dict[str, Any] = {}
    preds_test: dict[str, np.ndarray] = {}
    test_sets: dict[str, dict[str, Any]] = {"test recording": {}}
    calibrated: dict[str, SequenceEstimator] = {}  # with intervals from the validation recording
    val_in, val_rows = sim_inputs(val_rec), np.arange(plan.window - 1, val_rec.n_samples)
    for label, tr in models.items():
        est = tr.estimator()
        p_hold, _ = stream(est, hold_in)
        p_val, _ = stream(est, val_in)
        err_val = p_val[val_rows] - np.asarray(val_rec.wrench)[val_rows, :2]
        calibrated[label] = tr.estimator(intervals=ConformalIntervals.calibrate(err_val, np.ones_like(err_val)))
        out_test = calibrated[label].estimate(test_in)
        p_test, flags = out_test.wrench[:, est.out_cols], out_test.flags
        test_sets["test recording"][label] = scored_set_entry(out_test, est.out_cols, test.y, scored)
        preds_test[label] = p_test
        bc.log(f"{label}: timing {plan.timing_samples} streaming predictions")
        table[label] = {
            "holdout": force_metrics(p_hold[plan.window - 1:], hold_y),
            "test": force_metrics(p_test[scored], test.y[scored]),
            "timing": time_streaming(est, test_in, plan.timing_samples),
            "flops": count_flops(tr.config), "n_parameters": tr.info["n_parameters"],
            "onnx_vs_torch": tr.info["onnx_vs_torch"], "train": tr.info["train"],
            "warming_up_flagged": int(np.sum(flags & 4 > 0)),
        }

    # --- the same networks on further separate recordings -------------------------------------------------------------
    more: dict[str, dict[str, Any]] = {label: {} for label in models}
    for seed in plan.more_test_seeds:
        bc.log(f"further separate recording, seed {seed + s}")
        m_rec = simulate(plan.test_s, seed + s, bc.effects)
        m_y = np.asarray(m_rec.wrench)[:, :2]
        m_rows = np.arange(plan.window - 1, m_rec.n_samples)
        for label, tr in models.items():
            p_m, _ = stream(tr.estimator(), sim_inputs(m_rec))
            more[label][str(seed + s)] = {"test": force_metrics(p_m[m_rows], m_y[m_rows]),
                                          "phases": path_phases(p_m[m_rows] - m_y[m_rows], m_rec, m_rows)}

    # --- the user's continuum-twin recordings (--test), scored like the separate recording -----------------------
    for t in bc.tests:
        if not is_twin_recording(t.recording):
            continue
        rec = t.recording
        y_t = np.asarray(rec.wrench)[:, :2]
        rows_t = np.arange(min(plan.window - 1, rec.n_samples - 1), rec.n_samples)
        test_sets[t.label] = {label: scored_set_entry(est.estimate(sim_inputs(rec)), est.out_cols, y_t, rows_t)
                              for label, est in calibrated.items()}

    # --- reversals of the loading path ----------------------------------------------------------------------------
    near = reversal_mask(test.x[:, 2:6])
    reversal = {label: reversal_split(p[scored] - test.y[scored], near[scored]) for label, p in preds_test.items()}
    phases = {label: path_phases(p[scored] - test.y[scored], test_rec, scored) for label, p in preds_test.items()}
    bc.log("friction-off control: MLP and the sweep GRU on the frictionless twin")
    off_effects = (bc.effects + "," if bc.effects else "@realistic,") + "friction(mu=0)"
    off_train = data_from_recordings([simulate(plan.sweep_train_s, TRAIN_SEED + 10 + s, off_effects)])
    off_val = data_from_recordings([simulate(plan.val_s, VAL_SEED + 10 + s, off_effects)])
    off_test_rec = simulate(plan.test_s, TEST_SEED + 10 + s, off_effects)
    off_desc = f"continuum effects={off_effects!r} train={plan.sweep_train_s}@{TRAIN_SEED + 10 + s}"
    on_desc = f"continuum effects={bc.effects!r} train={plan.sweep_train_s}@{TRAIN_SEED + 20 + s}"
    sweep_train = data_from_recordings([simulate(plan.sweep_train_s, TRAIN_SEED + 20 + s, bc.effects)])
    control: dict[str, Any] = {}
    cases_ctl = {"friction": (sweep_train, val, test_rec, on_desc), "no friction": (off_train, off_val, off_test_rec,
                                                                                    off_desc)}
    for fr_label, (tr_d, va_d, te_rec, dsc) in cases_ctl.items():
        te_d = data_from_recordings([te_rec])
        rows_ctl = np.arange(plan.window - 1, len(te_d))
        near_ctl = reversal_mask(te_d.x[:, 2:6])[rows_ctl]
        row = {}
        for kind in ("mlp", plan.sweep_kind):
            if kind == "mlp":
                tr = train_or_load("ctl-mlp", net(kind), tc(kind), tr_d, va_d, dsc, bc)
            else:  # trained like Table 1's (its epochs), on the control's shorter recordings
                tr = train_or_load(f"ctl-{kind}", net(kind), tc(kind), tr_d, va_d, dsc, bc)
            p, _ = stream(tr.estimator(), sim_inputs(te_rec))
            row[LABELS[kind]] = {"test": force_metrics(p[rows_ctl], te_d.y[rows_ctl]),
                                 "reversal": reversal_split(p[rows_ctl] - te_d.y[rows_ctl], near_ctl),
                                 "branch_split": branch_split(p[rows_ctl] - te_d.y[rows_ctl],
                                                              te_d.x[rows_ctl, 2:6]),
                                 "phases": path_phases(p[rows_ctl] - te_d.y[rows_ctl], te_rec, rows_ctl)}
        control[fr_label] = row

    # --- window-length sweep ----------------------------------------------------------------------------------------
    sweep = []
    for w in plan.sweep_windows:
        tr = train_or_load(f"sweep-{plan.sweep_kind}-w{w}", net(plan.sweep_kind, window=w),
                           tc(plan.sweep_kind, plan.sweep_epochs), sweep_train, val, on_desc, bc)
        p, _ = stream(tr.estimator(), test_in)
        rows = np.arange(max(w, plan.window) - 1, len(test))
        sweep.append({"window": w, "seconds": w / RATE_HZ, "test": force_metrics(p[rows], test.y[rows]),
                      "flops": count_flops(tr.config)})

    # --- decoupled sub-estimators vs misalignment -------------------------------------------------------------------
    mis = run_misalignment(bc)

    bc.log("path dependence: linear stand-ins with and without friction")
    stand_in = {"friction": stand_in_path_dependence(bc.effects), "no friction": stand_in_path_dependence(off_effects)}

    flops = {}
    for kind in ("mlp", "srn", "lstm", "gru", "tcn"):
        single, dec = count_flops(net(kind)), count_flops(net(kind, decoupled=True))
        flops[LABELS[kind]] = {"single": single, "decoupled": dec, "ratio": dec / single}

    plots = [plot_fig7(test_rec, preds_test, bc.out_dir), plot_sweep(sweep, bc.out_dir)]
    real = run_real(bc) if bc.real else None
    if real is not None and real.get("plot"):
        plots.append(real["plot"])
    return {
        "config": {"quick": bc.quick, "seed": bc.seed, "effects": bc.effects or "@realistic",
                   "params_spec": train_rec.effects, "deltas": bc.deltas, "plan": _plan_dict(plan),
                   "holdout_rows": [a, b], "seeds": {"train": TRAIN_SEED + s, "val": VAL_SEED + s,
                                                     "test": TEST_SEED + s},
                   "train_samples": len(train), "test_samples": len(test)},
        "table1": table, "more_tests": more, "test_sets": test_sets,
        "reversal": reversal, "path_phases": phases, "reversal_control": control,
        "stand_in": stand_in,
        "reversal_definition": "within 25 samples (0.5 s) after a turning point (> 0.3 N back) of any of the 4 "
                               "measured tensions",
        "window_sweep": sweep, "misalignment": mis, "flops": flops, "real": real, "plots": plots,
        "seconds": time.time() - t_start,
        "training": {"networks": len(bc.trained), "from_cache": sum(1 for _, c, _ in bc.trained if c),
                     "train_seconds_total": float(sum(s_ for _, _, s_ in bc.trained)),
                     "train_seconds_this_run": float(sum(s_ for _, c, s_ in bc.trained if not c))},
    }


def _plan_dict(plan: Plan) -> dict[str, Any]:
    d = asdict(plan)
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}


# --- real data ------------------------------------------------------------------------------------------------------

def _r2(pred: np.ndarray, y: np.ndarray) -> list[float]:
    ss_res = np.sum((pred - y) ** 2, axis=0)
    ss_tot = np.sum((y - y.mean(axis=0)) ** 2, axis=0)
    return [float(v) for v in 1.0 - ss_res / np.where(ss_tot > 0, ss_tot, np.nan)]


def real_metrics(pred: np.ndarray, y: np.ndarray, span: np.ndarray) -> dict[str, Any]:
    err = pred - y
    rmse = np.sqrt(np.mean(err ** 2, axis=0))
    mae = np.mean(np.abs(err), axis=0)
    return {"rmse": rmse.tolist(), "mae": mae.tolist(), "rmse_fraction_of_range": (rmse / span).tolist(),
            "mae_fraction_of_range": (mae / span).tolist(), "r2": _r2(pred, y), "n": int(len(y))}


def run_real(bc: ContinuumBenchConfig, folds: Sequence[int] | None = None) -> dict[str, Any] | None:
    """Leave-one-trial-out on the real TDCR: train on 15 trials, stream the 16th; pooled held-out metrics.

    `folds`: the held-out trials to run, in this order (default: the plan's).
    """
    from service.datasets import continuum_tdcr as tdcr

    missing = tdcr.missing_files()
    if missing:
        names = ", ".join(p.name for p in missing)
        bc.log(f"real data: {len(missing)} listed files of {tdcr.root()} missing ({names}), skipped")
        return None
    plan = bc.plan
    trials = tdcr.trials()
    user = [t for t in bc.tests if not is_twin_recording(t.recording)]  # the user's real-TDCR recordings
    user_preds: dict[str, dict[str, list[np.ndarray]]] = {t.label: {} for t in user}
    user_flags: dict[str, dict[str, list[Any]]] = {t.label: {} for t in user}
    feature_sets = {"tendons": (tdcr.TDCR_INPUTS, plan.real_kinds),
                    "tendons+angles": (tdcr.TDCR_INPUTS + tuple(("q", k) for k in range(8)), plan.real_angle_kinds)}
    all_y = np.concatenate([t.force for t in trials])
    span = all_y.max(axis=0) - all_y.min(axis=0)
    if folds is None:
        folds = list(range(len(trials)))
        if plan.real_folds is not None:
            folds = [int(i) for i in np.linspace(0, len(trials) - 1, plan.real_folds).round()]
    folds = list(folds)
    kinds = ["mean", "linear", "linear+angles"]
    kinds += [k for fs, (_, ks) in feature_sets.items() for k in (ks if fs == "tendons" else [f"{k}+angles"
                                                                                                for k in ks])]
    preds: dict[str, dict[int, np.ndarray]] = {k: {} for k in kinds}
    #: per network kind and fold: the distance outside the envelope (training spans) of the held-out trial's samples
    dist: dict[str, dict[int, np.ndarray]] = {}
    user_dist: dict[str, dict[str, list[np.ndarray]]] = {t.label: {} for t in user}
    for i in folds:
        trial = trials[i]
        inputs = JointInputs.build(tdcr.TDCR_ROBOT, trial.joint_angle, tendon_pos=trial.wire_length,  # type: ignore[arg-type]
                                   tendon_tension=trial.loadcell, t=trial.t)
        others = [t for j, t in enumerate(trials) if j != i]
        ys = np.concatenate([t.force for t in others])
        preds["mean"][i] = np.broadcast_to(ys.mean(axis=0), trial.force.shape).copy()
        for fs, (feats, ks) in feature_sets.items():
            def x_of(t: Any, feats: Sequence[tuple[str, int]] = feats) -> np.ndarray:
                ch = {"tendon_pos": t.wire_length, "tendon_tension": t.loadcell, "q": t.joint_angle}
                return np.stack([ch[c][:, k] for c, k in feats], axis=1)

            tr = SeqData.from_segments([(x_of(t), t.force) for t in others])
            a = np.concatenate([tr.x, np.ones((len(tr), 1))], axis=1)
            w, *_ = np.linalg.lstsq(a, tr.y, rcond=None)
            lin = "linear" if fs == "tendons" else "linear+angles"
            preds[lin][i] = np.concatenate([x_of(trial), np.ones((trial.n_samples, 1))], axis=1) @ w
            for t in user:
                x_u = np.stack([tdcr_channels(t.recording)[c][:, k] for c, k in feats], axis=1)
                user_preds[t.label].setdefault(lin, []).append(np.concatenate([x_u, np.ones((len(x_u), 1))], axis=1)
                                                               @ w)
            desc = f"tdcr loto fold={i} trials={len(trials)} features={fs}"
            for kind in ks:
                cfg = SeqNetConfig(kind, n_features=len(feats), window=plan.real_window, deltas=bc.deltas)
                tcfg = TrainConfig(epochs=plan.real_epochs[kind], seed=bc.seed, threads=bc.threads,
                                   stride=1 if kind.startswith("mlp") else plan.real_stride)
                tag = kind if fs == "tendons" else f"{kind}+angles"
                model = train_or_load(f"real-{tag}-fold{i}", cfg, tcfg, tr, None, desc, bc)
                est = model.estimator(tdcr.TDCR_ROBOT, feats)
                preds[tag][i], _ = stream(est, inputs)
                dist.setdefault(tag, {})[i] = est.envelope.distance(est.features(inputs))
                for t in user:
                    u_inputs = tdcr_inputs(t.recording)
                    out = est.estimate(u_inputs)
                    user_preds[t.label].setdefault(tag, []).append(out.wrench[:, est.out_cols])
                    user_flags[t.label].setdefault(tag, []).append(out)
                    user_dist[t.label].setdefault(tag, []).append(est.envelope.distance(est.features(u_inputs)))
        bc.log(f"real data: fold {i + 1}/{len(trials)} ({trial.name}) done")
    pooled, per_trial = {}, {}
    for kind in kinds:
        p = np.concatenate([preds[kind][i] for i in folds])
        y = np.concatenate([trials[i].force for i in folds])
        pooled[kind] = real_metrics(p, y, span)
        per_trial[kind] = {trials[i].name: real_metrics(preds[kind][i], trials[i].force, span) for i in folds}
    best = min(plan.real_kinds, key=lambda k: float(np.mean(pooled[k]["rmse_fraction_of_range"])))
    plot = plot_real(trials, folds, preds, best, bc.out_dir)
    # The user's recordings: every fold's model (each trained on the other trials) scored on the whole file, the
    # predictions pooled over the folds (the expected error of one of these models on it).
    # Intervals of the networks: split-conformal on the held-out trials' errors (cross-conformal over the folds):
    # trial i is covered with the quantile of the other folds' held-out |error|, a user's file with all folds'.
    test_sets: dict[str, dict[str, Any]] = {"leave-one-trial-out": {
        k: pooled[k] | {"out_of_range": None, "out_of_range_channels": ""} for k in kinds if k != "mean"}}
    errors = {k: {i: np.abs(preds[k][i] - trials[i].force) for i in folds} for k in dist}
    for k in dist:
        entry = test_sets["leave-one-trial-out"][k]
        entry["out_of_range"] = float(np.mean(np.concatenate([dist[k][i] > 0 for i in folds])))
        if len(folds) > 1:
            hw = {i: _half_width(np.concatenate([errors[k][j] for j in folds if j != i])) for i in folds}
            entry |= _coverage([errors[k][i] for i in folds], [dist[k][i] for i in folds], [hw[i] for i in folds])
    for t in user:
        y_u = tdcr_force(t.recording)
        test_sets[t.label] = {}
        for kind, parts in user_preds[t.label].items():
            outs = user_flags[t.label].get(kind, [])
            m = real_metrics(np.concatenate(parts), np.concatenate([y_u] * len(parts)), span)
            m["out_of_range"] = (float(np.mean([flagged_fraction(o.flags, FLAG_OUT_OF_RANGE) for o in outs]))
                                 if outs else None)
            m["out_of_range_channels"] = (channels_out(np.concatenate([o.out_of_range for o in outs]),
                                                       outs[0].input_channels) if outs else "")
            if kind in errors:
                hw_all = _half_width(np.concatenate(list(errors[kind].values())))
                m |= _coverage([np.abs(p - y_u) for p in parts], user_dist[t.label][kind], [hw_all] * len(parts))
            test_sets[t.label][kind] = m
    return {"trials": [t.name for t in trials], "folds": [trials[i].name for i in folds], "span": span.tolist(),
            "window": plan.real_window, "features": ["wire length #0", "wire length #1", "loadcell #0",
                                                     "loadcell #1"], "angles": "8 camera segment angles (+angles)",
            "targets": ["fx", "fy"], "pooled": pooled, "per_trial": per_trial,
            "median_trial_r2": {k: [float(np.nanmedian([per_trial[k][n]["r2"][c] for n in per_trial[k]]))
                                    for c in range(2)] for k in kinds},
            "plot": plot, "test_sets": test_sets}


def _half_width(abs_errors: np.ndarray, level: float = 0.9) -> np.ndarray:
    """The split-conformal half-width per output (N): the ceil((n + 1) level)-th smallest |error|.

    `ConformalIntervals` with a constant scale (rho = 1).
    """
    return np.asarray(ConformalIntervals.calibrate(abs_errors, np.ones_like(abs_errors), level).scale)


def _coverage(abs_errors: list[np.ndarray], distance: list[np.ndarray], half_width: list[np.ndarray]
              ) -> dict[str, float | None]:
    """Coverage (min over the outputs) of half_width inside the envelope, and outside it without and with widening.

    Widened: sigma = half_width (1 + SIGMA_GROWTH d) (`envelope.widen_sigma`), d = distance outside in spans.
    """
    from service.estimators.envelope import widen_sigma

    e, d = np.concatenate(abs_errors), np.concatenate(distance)
    hw = np.concatenate([np.broadcast_to(h, a.shape) for h, a in zip(half_width, abs_errors, strict=True)])
    wide = widen_sigma(hw, d) if np.any(d > 0) else hw
    out, inside = d > 0, d == 0

    def cover(sigma: np.ndarray, m: np.ndarray) -> float | None:
        return float((e[m] <= sigma[m]).mean(axis=0).min()) if m.any() else None

    return {"coverage_inside": cover(hw, inside), "coverage_outside_calibrated": cover(hw, out),
            "coverage_outside": cover(wide, out)}


# --- the user's recordings (--test) ------------------------------------------------------------------------------

#: Robot id of a real-TDCR recording (service.datasets.continuum_tdcr.TDCR_ROBOT): q = the 8 camera segment angles.
TDCR_ID = "tdcr-bigyuun"


def is_twin_recording(rec: Any) -> bool:
    return rec.robot == CONTINUUM_ROBOT.id


def scored_set_entry(out: Any, out_cols: np.ndarray, y: np.ndarray, rows: np.ndarray) -> dict[str, Any]:
    """Table 1's metrics of an estimate on `rows`, with the share outside the envelope and the channels out.

    Also the coverage of its intervals (min over f_x, f_y) inside and outside the envelope, where it has them.
    """
    pred = out.wrench[:, out_cols]
    entry = force_metrics(pred[rows], y[rows]) | {
        "out_of_range": flagged_fraction(out.flags[rows], FLAG_OUT_OF_RANGE),
        "out_of_range_channels": out_of_range_channels(out)}
    if out.sigma is not None:
        inside = np.abs(pred[rows] - y[rows]) <= out.sigma[rows][:, out_cols]
        outside = (out.flags[rows] & FLAG_OUT_OF_RANGE) > 0
        for key, m in (("coverage_inside", ~outside), ("coverage_outside", outside)):
            entry[key] = float(inside[m].mean(axis=0).min()) if m.any() else None
    return entry


def tdcr_channels(rec: Any) -> dict[str, np.ndarray]:
    """A real-TDCR recording's feature channels as the real-data models read them (wire lengths, load cells, angles)."""
    return {"tendon_pos": np.asarray(rec.tendon_pos), "tendon_tension": np.asarray(rec.tendon_tension),
            "q": np.asarray(rec.q)}


def tdcr_inputs(rec: Any) -> JointInputs:
    from service.datasets import continuum_tdcr as tdcr

    return JointInputs.build(tdcr.TDCR_ROBOT, rec.q, tendon_pos=rec.tendon_pos,  # type: ignore[arg-type]
                             tendon_tension=rec.tendon_tension, t=rec.t)


def tdcr_force(rec: Any) -> np.ndarray:
    """The target force fx, fy [N, 2] (raw F/T units): the x_ft_fx, x_ft_fy columns, else the wrench's f_x, f_y."""
    if "x_ft_fx" in rec.extra and "x_ft_fy" in rec.extra:
        return np.stack([rec.extra["x_ft_fx"], rec.extra["x_ft_fy"]], axis=1)
    return np.asarray(rec.wrench)[:, :2]


def check_test_recording(rec: Any, path: Any, real: bool) -> None:
    """Refuse a --test recording this bench cannot score (TestRecordingError says what to change)."""
    if rec.tendon_pos is None or rec.tendon_tension is None:
        raise TestRecordingError(path, "has no tendon_pos / tendon_tension columns: the models read them")
    if is_twin_recording(rec):
        if rec.wrench is None:
            raise TestRecordingError(path, "has no wrench columns (the true tip force f_x, f_y)")
        if rec.n_tendons < 4:
            raise TestRecordingError(path, f"has {rec.n_tendons} tendons; the twin's networks read 4")
        return
    if rec.robot != TDCR_ID:
        raise TestRecordingError(path, f"records robot {rec.robot!r}; `wrench bench continuum` scores recordings "
                                       f"of the continuum twin ('continuum') or the real TDCR ({TDCR_ID!r})")
    if not real:
        raise TestRecordingError(path, "is a real-TDCR recording: drop --no-real, the real-data models score it")
    from service.datasets import continuum_tdcr as tdcr

    if not tdcr.available():
        raise TestRecordingError(path, "is a real-TDCR recording, and the trials its models train on are not found "
                                       f"under {tdcr.root()} (set WRENCH_DATA_DIR to the shared data directory)")
    if rec.n_tendons < 2 or rec.dof != 8:
        raise TestRecordingError(path, f"has {rec.n_tendons} tendons and {rec.dof} joints; the real TDCR's models "
                                       "read 2 wire lengths, 2 load cells and the 8 camera segment angles (q)")
    if rec.wrench is None and not ("x_ft_fx" in rec.extra and "x_ft_fy" in rec.extra):
        raise TestRecordingError(path, "has neither x_ft_fx, x_ft_fy nor wrench columns (the measured tip force)")


def user_sets_markdown(title: str, sets: dict[str, dict[str, Any]], real: bool) -> str:
    """The built-in test set(s) and the user's recordings in one table."""
    rows = []
    for set_name, models in sets.items():
        for k, m in models.items():
            share = m.get("out_of_range")
            def cover(key: str, m: dict[str, Any] = m) -> str:
                return "" if m.get(key) is None else f"{m[key]:.2f}"

            cells = ([f"{m['rmse_fraction_of_range'][0]:.3f}", f"{m['rmse_fraction_of_range'][1]:.3f}",
                      f"{m['r2'][0]:.2f}", f"{m['r2'][1]:.2f}", cover("coverage_inside"),
                      (f"{cover('coverage_outside_calibrated')} -> {cover('coverage_outside')}"
                       if m.get("coverage_outside") is not None else "")] if real else
                     [_f(m["rmse"]["f_x"]), _f(m["rmse"]["f_y"]), _f(m["rmse"]["|F|"]), cover("coverage_inside"),
                      cover("coverage_outside")])
            rows.append([set_name, label_of(k) if real else k, *cells,
                         "" if share is None else f"{100 * share:.0f}%", m.get("out_of_range_channels", "")])
    cols = (["test set", "estimator", "fx RMSE / range", "fy RMSE / range", "R² fx", "R² fy", "90% cover in",
             "90% cover out (calibrated -> widened)"] if real else
            ["test set", "estimator", "F_x RMSE N", "F_y RMSE N", "abs F RMSE N", "90% cover in",
             "90% cover out"])
    return markdown_test_sets(title, [*cols, "out of range", "channels out"], rows)


# --- plots ----------------------------------------------------------------------------------------------------------

def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_fig7(rec: Any, preds: dict[str, np.ndarray], out_dir: Path, start_s: float = 30.0,
              length_s: float = 30.0) -> str:
    """Seed 004 Fig. 7: the streaming estimators over a 30-s interval of the separate recording."""
    plt = _plt()
    t = np.asarray(rec.t)
    sel = (t >= start_s) & (t < start_s + length_s)
    if not sel.any():
        sel = t < length_s
    y = np.asarray(rec.wrench)[:, :2]
    fig, axes = plt.subplots(2, 1, figsize=(12, 7), sharex=True)
    for c, ax in enumerate(axes):
        ax.plot(t[sel], y[sel, c], color="black", lw=2.0, label="F/T ground truth")
        for label, p in preds.items():
            ax.plot(t[sel], p[sel, c], lw=1.0, label=label)
        ax.set_ylabel(f"F_{'xy'[c]} (N)")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time (s)")
    axes[0].legend(fontsize=7, ncol=4)
    fig.suptitle("continuum twin, separate recording: streaming estimators (seed 004 Fig. 7)")
    fig.tight_layout()
    path = out_dir / "continuum_fig7.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


def plot_sweep(sweep: list[dict[str, Any]], out_dir: Path) -> str:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4))
    w = [r["window"] for r in sweep]
    for key in ("f_x", "f_y", "|F|"):
        ax.plot(w, [r["test"]["rmse"][key] for r in sweep], marker="o", label=key)
    ax.set_xscale("log")
    ax.set_xlabel("window length (samples at 50 Hz)")
    ax.set_ylabel("RMSE (N)")
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title("how much history the hysteresis needs")
    fig.tight_layout()
    path = out_dir / "continuum_window_sweep.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


def plot_real(trials: list[Any], folds: list[int], preds: dict[str, dict[int, np.ndarray]], best: str,
              out_dir: Path) -> str:
    plt = _plt()
    show = folds[: min(4, len(folds))]
    fig, axes = plt.subplots(len(show), 2, figsize=(12, 2.6 * len(show)), squeeze=False)
    for r, i in enumerate(show):
        tr = trials[i]
        for c in range(2):
            ax = axes[r, c]
            ax.plot(tr.t, tr.force[:, c], color="black", lw=1.6, label="F/T")
            ax.plot(tr.t, preds["mlp"][i][:, c] if "mlp" in preds and i in preds["mlp"] else tr.force[:, c] * 0,
                    lw=0.9, label="MLP")
            ax.plot(tr.t, preds[best][i][:, c], lw=0.9, label=label_of(best))
            ax.set_title(f"{tr.name}: {'fx' if c == 0 else 'fy'} (raw), held out", fontsize=8)
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    path = out_dir / "continuum_real_loto.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return str(path)


# --- report ---------------------------------------------------------------------------------------------------------

def label_of(kind: str) -> str:
    base, _, extra = kind.partition("+")
    return LABELS.get(base, base) + (" + angles" if extra else "")


def _f(v: float, digits: int = 3) -> str:
    return f"{v:.{digits}f}"


def render_markdown(res: dict[str, Any]) -> str:
    c = res["config"]
    plan = c["plan"]
    L: list[str] = []
    L.append(f"Continuum twin (`{c['effects']}` = `{c['params_spec']}`), seeds train/val/test {c['seeds']}: "
             f"training {plan['train_s']:g} s ({c['train_samples']} samples at 50 Hz after removing the held-out "
             f"10-s interval, rows {c['holdout_rows'][0]}-{c['holdout_rows'][1]}), validation {plan['val_s']:g} s "
             f"(epoch selection), separate test recording {plan['test_s']:g} s (streamed; scored once the 50-sample "
             f"window is full). Window {plan['window']} samples; features tendon_pos_1, tendon_pos_3, "
             f"tendon_tension_1..4 (q never used){' plus their increments (in-graph)' if c['deltas'] else ''}; "
             f"epochs {plan['epochs']} (seed 004: 100), recurrent/TCN windows at stride {plan['stride']} per epoch. "
             "All numbers from the runtime estimator (numpy + ONNX Runtime, 1 thread).")
    L.append("")
    L.append("**Table 1** — RMSE, MAE (N) of F_x, F_y and |F_c| (magnitude error); held-out 10-s interval | "
             "separate recording; streaming time per prediction (median, p99)")
    L.append("")
    L.append("| estimator | F_x held-out | F_y held-out | abs F held-out | F_x separate | F_y separate | "
             "abs F separate | ms / prediction (p99) | bare ONNX ms | FLOPs | params |")
    L.append("|---|" + "---|" * 10)
    for label, r in res["table1"].items():
        h, s_, tm = r["holdout"], r["test"], r["timing"]

        def pair(m: dict[str, Any], k: str) -> str:
            return f"{_f(m['rmse'][k])}, {_f(m['mae'][k])}"

        L.append(f"| {label} | {pair(h, 'f_x')} | {pair(h, 'f_y')} | {pair(h, '|F|')} | {pair(s_, 'f_x')} | "
                 f"{pair(s_, 'f_y')} | {pair(s_, '|F|')} | {tm['median_ms']:.3f} ({tm['p99_ms']:.3f}) | "
                 f"{tm['onnx_median_ms']:.3f} | {r['flops']:,} | {r['n_parameters']:,} |")
    for label, v in PAPER_TABLE1.items():
        L.append(f"| seed 004 {label} | {v[0]}, {v[1]} | {v[2]}, {v[3]} | {v[4]}, {v[5]} | | | | {v[6]} | | | |")
    L.append("")
    met = [lbl for lbl, r in res["table1"].items() if r["timing"]["median_ms"] < TARGET_MS]
    L.append(f"Target < {TARGET_MS} ms per streaming prediction (median): met by {', '.join(met) or 'none'}. "
             "ONNX vs torch (max |diff|, batch 1 / batch 3): " + "; ".join(
                 f"{lbl} {r['onnx_vs_torch']['batch1']:.1e} / {r['onnx_vs_torch']['batch3']:.1e}"
                 for lbl, r in res["table1"].items()) + ".")
    more = res.get("more_tests") or {}
    if more and any(more.values()):
        seeds = list(next(iter(more.values())))
        L.append("")
        L.append(f"**Further separate recordings** (seeds {', '.join(seeds)}, {plan['test_s']:g} s each, the same "
                 "networks) — force-vector RMSE (N) per recording (in contact / in free motion); last column: the mean "
                 "over these and the first separate recording, and its change vs the MLP")
        L.append("")
        L.append("| estimator | " + " | ".join(f"seed {x}" for x in seeds) + " | mean of all separate recordings |")
        L.append("|---|" + "---|" * (len(seeds) + 1))
        mean_mlp = None
        for label, by_seed in more.items():
            vals = [res["table1"][label]["test"]["rmse_vector"]] + [by_seed[x]["test"]["rmse_vector"] for x in seeds]
            mean = float(np.mean(vals))
            if label == "MLP":
                mean_mlp = mean
            cells = [f"{_f(by_seed[x]['test']['rmse_vector'])} ({_f(by_seed[x]['phases']['phases']['contact'])} / "
                     f"{_f(by_seed[x]['phases']['phases']['free'])})" for x in seeds]
            rel = f" ({100 * (mean / mean_mlp - 1):+.0f} %)" if mean_mlp else ""
            L.append(f"| {label} | " + " | ".join(cells) + f" | {_f(mean)}{rel} |")
    L.append("")
    L.append("**Loading-path reversals** — RMSE of the force-vector error (N) within 0.5 s after a turning point "
             "(> 0.3 N back) of any measured tension vs elsewhere, separate recording")
    L.append("")
    L.append("| estimator | near reversals | elsewhere | ratio | share of time near | share of squared error |")
    L.append("|---|---|---|---|---|---|")
    for label, r in res["reversal"].items():
        L.append(f"| {label} | {_f(r['near_rmse'])} | {_f(r['else_rmse'])} | {r['ratio']:.2f} | "
                 f"{r['near_fraction']:.2f} | {r['near_share_sq_error']:.2f} |")
    L.append("")
    L.append(f"Control: with and without tendon-sheath friction, {plan['sweep_train_s']:g} s training each "
             f"(otherwise Table 1's protocol and epochs: MLP {plan['epochs']['mlp']}, "
             f"{plan['sweep_kind'].upper()} {plan['epochs'][plan['sweep_kind']]})")
    L.append("")
    L.append("| twin | estimator | RMSE vector | abs F RMSE | near reversals | elsewhere | ratio |")
    L.append("|---|---|---|---|---|---|---|")
    for fr, rows in res["reversal_control"].items():
        for label, r in rows.items():
            rv = r["reversal"]
            L.append(f"| {fr} | {label} | {_f(r['test']['rmse_vector'])} | {_f(r['test']['rmse']['|F|'])} | "
                     f"{_f(rv['near_rmse'])} | {_f(rv['else_rmse'])} | {rv['ratio']:.2f} |")
    ctl = res["reversal_control"]
    if "MLP" in ctl.get("friction", {}) and "MLP" in ctl.get("no friction", {}):
        on, off = ctl["friction"]["MLP"]["reversal"]["ratio"], ctl["no friction"]["MLP"]["reversal"]["ratio"]
        verdict = "more" if on > 1.1 * off else "not more"
        L.append("")
        L.append(f"MLP near/elsewhere ratio {on:.2f} with friction vs {off:.2f} without: its error is {verdict} "
                 "concentrated near loading-path reversals than the frictionless twin's.")
    if res.get("path_phases"):
        L.append("")
        L.append("**Where the error is, by phase of the loading path** (twin ground truth: contact flag; tendon "
                 "friction reversals = sign changes of proximal minus distal tension) — RMSE of the force-vector "
                 "error (N), separate recording")
        L.append("")
        ph = next(iter(res["path_phases"].values()))
        head = [desc for _, desc in PHASES]
        bins = [f"{a}-{b}" if b < 10 ** 8 else f">= {a}" for a, b in zip(SINCE_BINS[:-1], SINCE_BINS[1:],
                                                                          strict=True)]
        L.append("| estimator | " + " | ".join(head) + " | " + " | ".join(
            f"{b} samples after a friction reversal" for b in bins) + " |")
        L.append("|---|" + "---|" * (len(head) + len(bins)))
        L.append("| share of samples | " + " | ".join(f"{ph['phase_fraction'][k]:.2f}" for k, _ in PHASES) + " | "
                 + " | ".join(f"{v:.2f}" for v in ph["since_fraction"]) + " |")

        def row(label: str, r: dict[str, Any]) -> str:
            return (f"| {label} | " + " | ".join(_f(r["phases"][k]) for k, _ in PHASES) + " | "
                    + " | ".join(_f(v) for v in r["since_friction_reversal"]) + " |")

        for label, r in res["path_phases"].items():
            L.append(row(label, r))
        for fr, rows in res["reversal_control"].items():
            for label, r in rows.items():
                if "phases" in r:
                    L.append(row(f"control, {fr}: {label}", r["phases"]))
    st = res.get("stand_in")
    if st:
        L.append("")
        L.append("Linear stand-ins (ridge on quadratic features; `stand_in_path_dependence`): memoryless vs with a "
                 "10-sample history, force-vector RMSE (N) and the memoryless error's branch split per tendon "
                 "(mean error along the tendon on its falling minus rising tension branch, N): " + "; ".join(
                     f"{fr}: {_f(v['rmse_memoryless'])} vs {_f(v['rmse_history'])}, split "
                     + ", ".join(f"{x:+.3f}" for x in v["branch_split_memoryless"]) for fr, v in st.items()) + ".")
    L.append("")
    L.append("**FLOPs per prediction** (one window; multiply-add = 2) — single estimator vs the two decoupled "
             "half-width sub-estimators (seed 004 Fig. 10: about 50 % fewer)")
    L.append("")
    L.append("| network | single | decoupled | decoupled / single |")
    L.append("|---|---|---|---|")
    for label, r in res["flops"].items():
        L.append(f"| {label} | {r['single']:,} | {r['decoupled']:,} | {r['ratio']:.2f} |")
    L.append("")
    L.append(f"**Coupling error of the decoupled sub-estimators vs misalignment** ({plan['sweep_kind'].upper()}, "
             f"{plan['sweep_train_s']:g} s training, {plan['sweep_epochs']} epochs) — RMSE (N) on a separate recording")
    L.append("")
    L.append("| misalignment | single F_x | single F_y | decoupled F_x | decoupled F_y | decoupled / single (abs F) |")
    L.append("|---|---|---|---|---|---|")
    for r in res["misalignment"]:
        sg, dc = r["single"]["rmse"], r["decoupled"]["rmse"]
        L.append(f"| {r['case']} | {_f(sg['f_x'])} | {_f(sg['f_y'])} | {_f(dc['f_x'])} | {_f(dc['f_y'])} | "
                 f"{dc['|F|'] / sg['|F|']:.2f} |")
    L.append("")
    L.append(f"**Window-length sweep** ({plan['sweep_kind'].upper()}, {plan['sweep_train_s']:g} s training, "
             f"{plan['sweep_epochs']} epochs) — RMSE (N) on the separate recording")
    L.append("")
    L.append("| window (samples) | seconds | F_x | F_y | abs F | vector | FLOPs |")
    L.append("|---|---|---|---|---|---|---|")
    for r in res["window_sweep"]:
        m = r["test"]["rmse"]
        L.append(f"| {r['window']} | {r['seconds']:.2f} | {_f(m['f_x'])} | {_f(m['f_y'])} | {_f(m['|F|'])} | "
                 f"{_f(r['test']['rmse_vector'])} | {r['flops']:,} |")
    real = res.get("real")
    if real:
        L.append("")
        L.append(f"**Real TDCR** (../shared/data/continuum_tdcr, Bigyuun/LSTM-force-estimation @ 621b92c9), "
                 f"leave-one-trial-out over {len(real['folds'])} of {len(real['trials'])} trials: features "
                 f"{', '.join(real['features'])}; targets fx, fy (raw units, ranges {real['span'][0]:.0f} and "
                 f"{real['span'][1]:.0f}); window {real['window']} samples (~1 s at 20 Hz); held-out predictions "
                 "pooled over folds.")
        L.append("")
        L.append("| estimator | fx RMSE (raw) | fy RMSE (raw) | fx MAE | fy MAE | fx RMSE / range | fy RMSE / range | "
                 "pooled R² fx | pooled R² fy | median trial R² fx, fy |")
        L.append("|---|" + "---|" * 9)
        for k, m in real["pooled"].items():
            med = real["median_trial_r2"][k]
            L.append(f"| {label_of(k)} | {m['rmse'][0]:.1f} | {m['rmse'][1]:.1f} | {m['mae'][0]:.1f} | "
                     f"{m['mae'][1]:.1f} | {m['rmse_fraction_of_range'][0]:.3f} | "
                     f"{m['rmse_fraction_of_range'][1]:.3f} | {m['r2'][0]:.2f} | {m['r2'][1]:.2f} | "
                     f"{med[0]:.2f}, {med[1]:.2f} |")
    if len(res.get("test_sets", {})) > 1:
        L += ["", user_sets_markdown("**Test sets (twin)** — Table 1's networks on the separate test recording and "
                                     "on your recordings (--test), scored once the window is full; coverage "
                                     "(min over f_x, f_y) of the 90 % intervals calibrated on the validation "
                                     "recording, inside and outside the training envelope (widened there); "
                                     "share of samples outside", res["test_sets"], real=False)]
    if real and len(real.get("test_sets", {})) > 1:
        L += ["", user_sets_markdown("**Test sets (real TDCR)** — the pooled leave-one-trial-out predictions and "
                                     "your recordings (--test) scored by every fold's networks, pooled over the "
                                     "folds; 90 % intervals of the networks: the conformal quantile of the other "
                                     "folds' held-out |error| (all folds' for your files), coverage inside and "
                                     "outside the training envelope; share of samples outside",
                                     real["test_sets"], real=True)]
    L.append("")
    tr = res.get("training")
    timing = f"Run time {res['seconds'] / 60:.1f} min"
    if tr:
        timing += (f"; {tr['networks']} networks, {tr['from_cache']} of them from the cache of earlier runs of the "
                   f"same configuration (`runs/bench-continuum/cache`); their training took "
                   f"{tr['train_seconds_total'] / 60:.0f} min in all on this shared 2-core machine "
                   f"({tr['train_seconds_this_run'] / 60:.0f} min of it in this run)")
    L.append("Plots: " + ", ".join(f"`{p}`" for p in res["plots"]) + f". {timing}.")
    return "\n".join(L)


def write_json(res: dict[str, Any], path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(res, indent=2, default=float))


__all__ = ["ContinuumBenchConfig", "run_continuum_bench", "render_markdown", "write_json", "FULL", "QUICK",
           "force_metrics", "reversal_mask", "reversal_split", "turning_points", "RECURRENT"]
