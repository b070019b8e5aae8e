"""`wrench bench inverse-dynamics`: the free-motion learners on real robots' recordings (../shared/data).

Datasets and splits (PROVENANCE.md of the data directory):
- sarcos: trained on the IAS training split (13,922 rows); scored (a) on the IAS test rows that do not duplicate a
  training row (2,784 of 5,569: every other test row is a copy of a training row) and (b) on the GPML test split
  (4,449 rows) after dropping any row found in the IAS training split (none is). The GPML training file (44,484
  rows) is not available, so (b) compares with GPML Table 2.1 only approximately: our models saw the 13,922 IAS
  rows, not GPML's 44,484.
- barrett: the 12,000 training rows in time order; the last 20 % held out by time.
- baxter: 12 trajectories; the last 20 % of each held out by time. No accelerations are recorded: qdd is the
  derivative of the measured qd by a Savitzky-Golay filter (cubic, 15 samples = 0.15 s at 100 Hz, non-causal,
  offline). Baxter's joints are series-elastic: the sequence model sees a window of [q, qd] only (no qdd), so what
  it gains over the MLPs on [q, qd] (and whether it matches the MLPs given the filtered qdd) is reported.
Early stopping of the networks uses the last 10 % (by time) of the training part, never the test rows.

Models: linear least squares on [X, 1] (GPML's "linear regression"); a rigid-body-style linear-in-parameters
regressor (no kinematic model of these arms is available: sin/cos of q and their pairwise products for gravity,
qdd and qdd·sin/cos(q) for inertia, qd_i·qd_j for Coriolis, qd and sign(qd) for friction; ridge 1e-6) — not
GPML's rigid-body model, which used the manufacturer's parameters; per-joint MLPs (100 tanh, L2) and the single MLP
of seed 002 (L2 chosen on the early-stopping rows from 1e-4, 1e-5, 1e-6); the GRU of seed 001 over a window of 16
samples (20,000 random training windows per epoch). Metric: normalised MSE per joint on held-out rows, MSE /
variance of the held-out targets (GPML's standardised MSE).

User recordings (`--test REC`, repeatable, with one --dataset): 7-joint recordings with q, qd and tau, scored by the
same models beside the built-in test sets (every row, the sequence models over each episode in order). qdd: the
recorded one, except for Baxter (and any recording without it), where it is the Savitzky-Golay derivative of qd as
above, so the models see what they were trained on.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

#: GPML (Rasmussen & Williams 2006) Table 2.1, SARCOS joint 1, standardised MSE on the GPML split.
PUBLISHED_GPML_J1 = {"linear regression": 0.075, "rigid-body model": 0.104, "LWPR": 0.040, "GPR": 0.011}
#: PROVENANCE.md: linear least squares on the IAS split, per-joint nMSE (a sanity check, not a published figure).
PROVENANCE_LINEAR_IAS = [0.059, 0.086, 0.087, 0.016, 0.074, 0.423, 0.020]
DATASETS = ("sarcos", "barrett", "baxter")
MODELS = ("linear", "rbd-style", "joint-mlp", "single-mlp", "gru")


@dataclass
class IDBenchConfig:
    dataset: str = "sarcos"
    quick: bool = False
    mlp_epochs: int = 0  # 0: 300 full / 30 quick
    gru_epochs: int = 0  # 0: 60 full / 5 quick
    window: int = 16
    l2_grid: tuple[float, ...] = ()  # () = (1e-4, 1e-5, 1e-6) full / (1e-5,) quick, chosen on validation
    seed: int = 0
    threads: int = 1
    out_dir: Path = Path("runs/bench-inverse-dynamics")
    log: Any = None
    tests: list[Any] = field(default_factory=list)  # the user's recordings (--test: TestRecording), checked


def nmse(pred: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.mean((pred - y) ** 2, axis=0) / np.var(y, axis=0)


def linear_features(X: np.ndarray) -> np.ndarray:
    return np.concatenate([X, np.ones((X.shape[0], 1))], axis=1)


def rbd_features(X: np.ndarray, n: int = 7) -> np.ndarray:
    """Rigid-body-style basis of [q, qd, qdd] (see the module docstring); [N, p]."""
    q, qd = X[:, :n], X[:, n : 2 * n]
    qdd = X[:, 2 * n : 3 * n] if X.shape[1] >= 3 * n else np.zeros_like(q)
    sc = np.concatenate([np.sin(q), np.cos(q)], axis=1)
    iu = np.triu_indices(2 * n)
    grav = (sc[:, :, None] * sc[:, None, :])[:, iu[0], iu[1]]
    inert = (qdd[:, :, None] * sc[:, None, :]).reshape(X.shape[0], -1)
    iv = np.triu_indices(n)
    cor = (qd[:, :, None] * qd[:, None, :])[:, iv[0], iv[1]]
    return np.concatenate([np.ones((X.shape[0], 1)), sc, grav, qdd, inert, cor, qd, np.sign(qd)], axis=1)


def ridge_fit(A: np.ndarray, Y: np.ndarray, ridge: float = 1e-6) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least squares on standardised columns with a small ridge; returns (W, mean, scale)."""
    mu = A.mean(axis=0)
    sd = A.std(axis=0)
    const = sd < 1e-12
    mu = np.where(const, 0.0, mu)
    sd = np.where(const, 1.0, sd)
    Z = (A - mu) / sd
    G = Z.T @ Z + ridge * A.shape[0] * np.eye(Z.shape[1])
    W = np.linalg.solve(G, Z.T @ Y)
    return W, mu, sd


def ridge_predict(A: np.ndarray, fit: tuple[np.ndarray, np.ndarray, np.ndarray]) -> np.ndarray:
    W, mu, sd = fit
    return ((A - mu) / sd) @ W


def cv_linear(X: np.ndarray, Y: np.ndarray, folds: int = 5, seed: int = 0) -> np.ndarray:
    """Linear least squares scored by k-fold cross-validation within one set (pooled nMSE per joint)."""
    idx = np.random.default_rng(seed).permutation(X.shape[0])
    pred = np.empty_like(Y)
    for part in np.array_split(idx, folds):
        train = np.setdiff1d(idx, part)
        fit = ridge_fit(linear_features(X[train]), Y[train], ridge=0.0)
        pred[part] = ridge_predict(linear_features(X[part]), fit)
    return nmse(pred, Y)


@dataclass
class Split:
    """Training rows (with episodes for windows) and named test sets (rows to score, full sequences for windows)."""

    name: str
    X_train: np.ndarray
    Y_train: np.ndarray
    ep_train: np.ndarray
    tests: dict[str, dict[str, Any]]  # name -> {X, Y, ep, score (mask), sequential (bool), note}
    X_seq_train: np.ndarray | None = None  # inputs of the sequence model when they differ (Baxter: [q, qd])
    notes: str = ""


def _time_val(ep: np.ndarray, frac: float = 0.1) -> np.ndarray:
    """Validation mask: the last `frac` of each episode's rows."""
    val = np.zeros(ep.shape[0], dtype=bool)
    for e in np.unique(ep):
        idx = np.flatnonzero(ep == e)
        k = max(1, int(round(frac * idx.size)))
        val[idx[-k:]] = True
    return val


def load_split(dataset: str) -> Split:
    from service import datasets as ds

    if dataset == "sarcos":
        ias = ds.sarcos_ias()
        gp = ds.sarcos_gpml_test(ias)
        keep = ~gp.in_ias_train
        lo, hi = ias.X_train.min(axis=0), ias.X_train.max(axis=0)
        outside = np.any((gp.X < lo) | (gp.X > hi), axis=1)
        ratio = np.std(gp.Y, axis=0) / np.std(ias.Y_train, axis=0)
        step_ratio = float(np.abs(np.diff(ias.X_test[:, :7], axis=0)).mean()
                           / np.abs(np.diff(ias.X_train[:, :7], axis=0)).mean())
        tests = {
            "IAS test, non-duplicate rows": {
                "X": ias.X_test, "Y": ias.Y_test, "ep": np.zeros(len(ias.X_test), dtype=np.int64),
                "score": ~ias.test_duplicate, "sequential": True,
                "note": f"{int((~ias.test_duplicate).sum())} of {len(ias.X_test)} rows (the other "
                        f"{int(ias.test_duplicate.sum())} duplicate training rows; the GRU's windows run over the "
                        "whole test sequence, inputs only. Consecutive test rows are "
                        f"{step_ratio:.1f}x farther apart in q than consecutive training rows, so a 16-row test "
                        "window spans that much more time than the windows the GRU learnt on: its score here "
                        "measures that mismatch more than the model)"},
            "GPML test minus IAS-train rows": {
                "X": gp.X[keep], "Y": gp.Y[keep], "ep": np.zeros(int(keep.sum()), dtype=np.int64),
                "score": np.ones(int(keep.sum()), dtype=bool), "sequential": False,
                "note": f"{int(keep.sum())} rows ({int(gp.in_ias_train.sum())} dropped). Not the distribution "
                        f"of the IAS file: {100 * outside.mean():.0f} % of these rows have an input outside the IAS "
                        f"training range and their torques spread {ratio.min():.1f}-{ratio.max():.1f}x wider, so "
                        "models trained on the IAS rows extrapolate here. The rows are not a contiguous time series "
                        "(consecutive rows ~24x farther apart than in the IAS file): no sequence model is scored",
                "cv_linear": True},
        }
        return Split("sarcos", ias.X_train, ias.Y_train, np.zeros(len(ias.X_train), dtype=np.int64), tests,
                     notes="SARCOS, IAS training split")
    if dataset == "barrett":
        b = ds.barrett_wam()
        n = b.X.shape[0]
        cut = int(round(0.8 * n))
        tests = {"last 20 % by time": {"X": b.X[cut:], "Y": b.Y[cut:], "ep": np.zeros(n - cut, dtype=np.int64),
                                       "score": np.ones(n - cut, dtype=bool), "sequential": True,
                                       "note": f"rows {cut}-{n - 1} of 12,000"}}
        return Split("barrett", b.X[:cut], b.Y[:cut], np.zeros(cut, dtype=np.int64), tests,
                     notes="Barrett WAM, first 80 % of the training file by time")
    if dataset == "baxter":
        trajs = ds.baxter()
        Xtr, Ytr, Etr, Xte, Yte, Ete = [], [], [], [], [], []
        for e, tr in enumerate(trajs):
            qdd = ds.savgol_derivative(tr.qd, tr.rate_hz)
            X = np.concatenate([tr.q, tr.qd, qdd], axis=1)
            cut = int(round(0.8 * X.shape[0]))
            Xtr.append(X[:cut])
            Ytr.append(tr.tau[:cut])
            Etr.append(np.full(cut, e))
            Xte.append(X[cut:])
            Yte.append(tr.tau[cut:])
            Ete.append(np.full(X.shape[0] - cut, e))
        X_te = np.concatenate(Xte)
        tests = {"last 20 % of each trajectory": {
            "X": X_te, "Y": np.concatenate(Yte), "ep": np.concatenate(Ete), "score": np.ones(len(X_te), dtype=bool),
            "sequential": True, "note": f"{len(X_te)} rows of 12 trajectories"}}
        return Split("baxter", np.concatenate(Xtr), np.concatenate(Ytr), np.concatenate(Etr), tests,
                     notes="Baxter left arm, first 80 % of each trajectory; qdd by Savitzky-Golay (15, cubic)")
    raise ValueError(f"unknown dataset {dataset!r}; known: {', '.join(DATASETS)}")


#: Joints of every dataset's arm (SARCOS, Barrett WAM, Baxter's left arm): what a --test recording must have.
DATASET_JOINTS = 7
#: Savitzky-Golay window of the qdd derivative (samples): an episode needs at least this many rows.
SAVGOL_WINDOW = 15


def user_test_set(rec: Any, dataset: str, path: Any = "") -> dict[str, Any]:
    """A user recording as a test set of `dataset`'s split: X = [q, qd, qdd], Y = tau, every row scored.

    Raises TestRecordingError when it cannot be one (no tau, wrong joint count, an episode too short for the qdd
    derivative), so the command can refuse it before training.
    """
    from service import datasets as ds
    from service.bench.user_tests import TestRecordingError

    if rec.tau is None:
        raise TestRecordingError(path, "has no tau columns (measured joint torques): the models predict them")
    if rec.dof != DATASET_JOINTS:
        raise TestRecordingError(path, f"has {rec.dof} joints; the {dataset} models take {DATASET_JOINTS}")
    q, qd, ep = np.asarray(rec.q), np.asarray(rec.qd), np.asarray(rec.episode)
    derive = dataset == "baxter" or rec.qdd is None
    if derive:
        qdd = np.empty_like(qd)
        for e in np.unique(ep):
            rows = np.flatnonzero(ep == e)
            if rows.size < SAVGOL_WINDOW:
                raise TestRecordingError(path, f"episode {int(e)} has {rows.size} samples; the qdd derivative needs "
                                               f"at least {SAVGOL_WINDOW} (record qdd, or longer episodes)")
            dt = np.diff(np.asarray(rec.t)[rows])
            qdd[rows] = ds.savgol_derivative(qd[rows], 1.0 / float(np.median(dt)))
    else:
        qdd = np.asarray(rec.qdd)
    n = rec.n_samples
    how = "qdd by Savitzky-Golay from qd" if derive else "recorded qdd"
    return {"X": np.concatenate([q, qd, qdd], axis=1), "Y": np.asarray(rec.tau), "ep": ep,
            "score": np.ones(n, dtype=bool), "sequential": True,
            "note": f"your recording {path}: {n} rows, {len(np.unique(ep))} episodes, {how}"}


def run_inverse_dynamics_bench(cfg: IDBenchConfig) -> dict[str, Any]:
    from service.learning.train_residual import TrainConfig, train_network, train_network_l2

    log = cfg.log or (lambda s: None)
    t0 = time.time()
    split = load_split(cfg.dataset)
    for t in cfg.tests:  # the user's recordings: further test sets, scored like the built-in ones
        split.tests[t.label] = user_test_set(t.recording, split.name, t.path)
    mlp_epochs = cfg.mlp_epochs or (30 if cfg.quick else 300)
    gru_epochs = cfg.gru_epochs or (5 if cfg.quick else 60)
    n = split.Y_train.shape[1]
    val = _time_val(split.ep_train)
    tr = ~val
    Xtr, Ytr, Etr = split.X_train[tr], split.Y_train[tr], split.ep_train[tr]
    Xva, Yva, Eva = split.X_train[val], split.Y_train[val], split.ep_train[val]
    results: dict[str, dict[str, list[float]]] = {t: {} for t in split.tests}
    timings: dict[str, float] = {}

    def score(name: str, predict: Any, sequential_only: bool = False, cols: slice | None = None) -> None:
        for tname, t in split.tests.items():
            if sequential_only and not t["sequential"]:
                continue
            X = t["X"] if cols is None else t["X"][:, cols]
            pred = predict(X, t["ep"])
            m = t["score"]
            results[tname][name] = nmse(pred[m], t["Y"][m]).tolist()

    # linear and rigid-body-style baselines (fitted on all training rows)
    t1 = time.time()
    lin = ridge_fit(linear_features(split.X_train), split.Y_train, ridge=0.0)
    score("linear", lambda X, ep: ridge_predict(linear_features(X), lin))
    rbd = ridge_fit(rbd_features(split.X_train, n), split.Y_train, ridge=1e-6)
    score("rbd-style", lambda X, ep: ridge_predict(rbd_features(X, n), rbd))
    timings["baselines"] = time.time() - t1
    for tname, t in split.tests.items():
        if t.get("cv_linear"):
            results[tname]["linear, 5-fold CV within these rows"] = cv_linear(t["X"], t["Y"]).tolist()
    nets_info: dict[str, Any] = {}
    variants: list[tuple[str, str, slice | None, int]] = [("joint-mlp", "joint-mlp", None, mlp_epochs),
                                                          ("single-mlp", "single-mlp", None, mlp_epochs)]
    if split.name == "baxter":
        variants.append(("joint-mlp [q, qd]", "joint-mlp", slice(0, 2 * n), mlp_epochs))
        variants.append(("gru [q, qd]", "gru", slice(0, 2 * n), gru_epochs))
        variants.append(("gru", "gru", None, gru_epochs))
    else:
        variants.append(("gru", "gru", None, gru_epochs))
    for label, kind, cols, epochs in variants:
        log(f"{split.name}: training {label} ({epochs} epochs)")
        c = cols or slice(None)
        tcfg = TrainConfig(epochs=epochs, seed=cfg.seed, threads=cfg.threads, patience=30 if kind != "gru" else 15,
                           samples_per_epoch=20_000 if kind == "gru" else None)
        kw = {"channels": ["x"], "target": "tau", "cfg": tcfg, "window": cfg.window, "x_val": Xva[:, c],
              "y_val": Yva, "episodes_val": Eva,
              "log": (lambda s: log("  " + s)) if cfg.log and kind == "gru" else None}
        if kind == "gru":
            net = train_network(kind, Xtr[:, c], Ytr, Etr, **kw)
        else:
            net = train_network_l2(kind, Xtr[:, c], Ytr, Etr, l2_grid=cfg.l2_grid or ((1e-5,) if cfg.quick else
                                                                                      (1e-4, 1e-5, 1e-6)), **kw)
        diff = net.verify_onnx(Xtr[:, c], Etr)
        score(label, lambda X, ep, net=net: net.predict(X, ep), sequential_only=kind == "gru", cols=c)
        nets_info[label] = {k: v for k, v in net.history.items() if k != "curve"} | {"onnx_max_abs_diff": diff}
    plot = plot_nmse(split, results, cfg.out_dir)
    return {"dataset": split.name, "notes": split.notes, "quick": cfg.quick,
            "train_rows": int(tr.sum()), "val_rows": int(val.sum()),
            "tests": {k: {"note": v["note"], "scored_rows": int(v["score"].sum())} for k, v in split.tests.items()},
            "nmse": results, "networks": nets_info, "epochs": {"mlp": mlp_epochs, "gru": gru_epochs},
            "published": {"gpml_table_2_1_joint1": PUBLISHED_GPML_J1, "provenance_linear_ias": PROVENANCE_LINEAR_IAS},
            "plot": plot, "seconds": time.time() - t0}


def plot_nmse(split: Split, results: dict[str, dict[str, list[float]]], out_dir: Path) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, len(results), figsize=(7 * len(results), 4), squeeze=False)
    for ax, (tname, res) in zip(axes[0], results.items(), strict=True):
        names = list(res)
        n = len(next(iter(res.values())))
        width = 0.8 / len(names)
        for i, name in enumerate(names):
            ax.bar(np.arange(n) + i * width, res[name], width, label=name)
        ax.set_yscale("log")
        ax.set_xticks(np.arange(n) + 0.4 - width / 2)
        ax.set_xticklabels([f"j{k + 1}" for k in range(n)])
        ax.set_ylabel("normalised MSE")
        ax.set_title(f"{split.name}: {tname}")
        ax.grid(alpha=0.3, axis="y")
        ax.legend(fontsize=7)
    fig.tight_layout()
    path = out_dir / f"inverse_dynamics_{split.name}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


def render_markdown(res: dict[str, Any]) -> str:
    l2 = ", ".join(f"{k} {v['l2']:g}" for k, v in res["networks"].items() if "l2" in v)
    lines = [f"**{res['dataset']}** — {res['notes']}; {res['train_rows']} training rows, {res['val_rows']} for early "
             f"stopping and the choice of L2 (chosen: {l2}); epochs MLP {res['epochs']['mlp']}, GRU "
             f"{res['epochs']['gru']}. Normalised MSE per joint (MSE / variance of the held-out torques).", ""]
    for tname, table in res["nmse"].items():
        lines.append(f"*{tname}* ({res['tests'][tname]['note']})")
        lines.append("")
        n = len(next(iter(table.values())))
        lines.append("| model | " + " | ".join(f"j{k + 1}" for k in range(n)) + " | mean |")
        lines.append("|---|" + "---|" * (n + 1))
        for name, vals in table.items():
            lines.append(f"| {name} | " + " | ".join(f"{v:.4f}" for v in vals) + f" | {np.mean(vals):.4f} |")
        if res["dataset"] == "sarcos" and tname.startswith("GPML"):
            pub = ", ".join(f"{k} {v}" for k, v in PUBLISHED_GPML_J1.items())
            lines.append(f"| published, joint 1 only (GPML Table 2.1, trained on GPML's 44,484 rows) | {pub} | | | | "
                         "| | | |")
        if res["dataset"] == "sarcos" and tname.startswith("IAS"):
            lines.append("| linear, PROVENANCE.md sanity check | " +
                         " | ".join(f"{v:.3f}" for v in PROVENANCE_LINEAR_IAS) + " | |")
        lines.append("")
    if res["dataset"] == "baxter":
        t = next(iter(res["nmse"].values()))

        def mean(name: str) -> float:
            return float(np.mean(t[name])) if name in t else float("nan")

        lines.append("Baxter: qdd is not recorded; it is the Savitzky-Golay derivative (cubic, 15 samples = 0.15 s, "
                     "non-causal) of the recorded qd. Series-elastic joints make the torque depend on the spring "
                     "state, i.e. on the history, not only on (q, qd, qdd). Mean nMSE: per-joint MLPs on [q, qd] "
                     f"{mean('joint-mlp [q, qd]'):.4f}, the GRU on windows of [q, qd] {mean('gru [q, qd]'):.4f}, "
                     f"per-joint MLPs given the filtered qdd {mean('joint-mlp'):.4f}, the GRU on windows of "
                     f"[q, qd, qdd] {mean('gru'):.4f}.")
        lines.append("")
    lines.append(f"Plot: `{res['plot']}`")
    return "\n".join(lines)


def write_json(res: dict[str, Any], path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(res, indent=2, default=float))
