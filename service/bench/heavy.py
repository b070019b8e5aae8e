"""`wrench bench heavy`: seed 001 §5.4-5.5 (Tables 7-12) on the heavy6 twin.

Data (heavy-payload scenario, `@realistic` heavy6 effects, all generated here with fixed seeds):
- training: the free-motion repetitions (100 / 300 / 500 kg) of a recording with seed TRAIN_SEED, the networks'
  early-stopping split = its last 20 % of repetitions (by time; seed 001 §5.2: 80 / 20 %);
- validation: a recording with seed VAL_SEED whose contact repetitions fit each method's Kalman settings
  (`fit_kalman`: Q_min, Q_max, beta, gamma per joint);
- test: a recording with seed TEST_SEED, 5 contact repetitions per payload (15,000 samples at 50 Hz as in §5.4),
  the extra 100 kg as the contact; never used for fitting anything.
Methods (Table 7): 1 identified rigid-body + Coulomb/viscous model (least squares on the regressor) without Kalman,
2 the same with Kalman, 3 GRU, 4 CNN-GRU, 5 CNN-GRU + Kalman; each then J^-T (damped) to the flange wrench.
Tables: mean absolute error per DoF per load (Tables 8-10), the average over the 6 DoF (Table 11: the paper's
"root mean square average" numbers are the plain mean of Tables 8-10's six values; the RMS is given too), and the
time per estimate streamed one sample at a time over 5,000 test samples (Table 12). The errors are in the flange
frame (N, N·m); the paper's frame is its end effector's.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from service.bench.user_tests import WRENCH_MAE_COLUMNS, markdown_test_sets, wrench_mae_entry, wrench_mae_rows
from service.estimators.base import JointInputs
from service.estimators.kalman import KalmanParams, episode_slices
from service.estimators.residual import ResidualEstimator
from service.recordings import Recording
from service.robots import get_robot
from service.robots.robot import Robot
from service.sim.effects import parse_effects
from service.sim.scenarios import get_scenarios, no_progress

AXES = ("f_x", "f_y", "f_z", "m_x", "m_y", "m_z")
AXIS_LABELS = ("X translation (N)", "Y translation (N)", "Z translation (N)", "X rotation (N·m)",
               "Y rotation (N·m)", "Z rotation (N·m)")
METHODS = ("method 1", "method 2", "method 3", "method 4", "method 5")
METHOD_DESCRIPTION = {
    "method 1": "identified rigid-body + Coulomb/viscous model, no Kalman",
    "method 2": "identified model + Kalman",
    "method 3": "GRU, no Kalman",
    "method 4": "CNN-GRU, no Kalman",
    "method 5": "CNN-GRU + Kalman",
}
PAYLOADS = (100.0, 300.0, 500.0)
TRAIN_SEED, VAL_SEED, TEST_SEED = 0, 1, 9001
#: Twin effects whose current no free-motion model can predict from the measured q, qd at 50 Hz (the diagnosis
#: removes them to get the "smooth" current a perfect model could reach): torque ripple (24 periods per motor
#: revolution, its phase the true motor angle: 7680 periods per rad at J1, several rad of phase between two 50 Hz
#: samples), the low-speed commutation disturbance, white noise and the ADC quantisation.
UNPREDICTABLE_EFFECTS = ("current_ripple", "commutation", "noise", "quantisation")

#: Seed 001 Tables 8-10: mean absolute error per DoF (rows X, Y, Z translation N, X, Y, Z rotation N·m), methods 1-5.
PAPER_MAE: dict[float, list[list[float]]] = {
    100.0: [[5139, 1824, 4163, 4183, 2182], [3378, 578, 1142, 1181, 339], [7463, 4148, 2684, 2579, 1034],
            [4695, 2612, 2304, 2260, 1901], [13732, 7342, 2411, 2421, 1409], [3580, 1354, 1963, 1989, 1011]],
    300.0: [[4496, 1599, 3657, 3645, 1917], [2957, 506, 1034, 1001, 297], [7463, 4148, 2579, 2584, 1023],
            [4109, 2491, 1980, 2016, 1765], [12038, 6241, 2127, 2111, 1233], [3138, 1187, 1745, 1722, 887]],
    500.0: [[3986, 1618, 3225, 3249, 1692], [2618, 549, 890, 917, 268], [7463, 4348, 2684, 2579, 1034],
            [3646, 2272, 1784, 1752, 1475], [10661, 5896, 1872, 1872, 1074], [2776, 1071, 1522, 1540, 784]],
}
#: Seed 001 Table 11 (the mean of the six Table 8-10 values per method).
PAPER_AVG: dict[float, list[float]] = {100.0: [6331, 2976, 2445, 2435, 1312], 300.0: [5700, 2695, 2187, 2179, 1187],
                                       500.0: [5190, 2625, 1996, 1985, 1057]}
#: Seed 001 Table 12: total time (s), min / max / average time per estimate (ms), methods 1-5.
PAPER_TIME = {"total_s": [5.201, 5.284, 1.015, 1.047, 1.208], "min_ms": [0.85, 0.93, 0.17, 0.18, 0.19],
              "max_ms": [1.41, 1.55, 0.39, 0.41, 0.47], "avg_ms": [1.36, 1.39, 0.27, 0.28, 0.32]}


@dataclass
class HeavyBenchConfig:
    quick: bool = False
    effects: str = "@realistic"
    free_repetitions: int = 0  # per payload; 0 = 20 (full, seed 001 §5.2) / 4 (quick)
    contact_repetitions: int = 0  # per payload in the test; 0 = 5 (full, §5.4) / 2 (quick)
    epochs: int = 0  # 0 = 100 (full, seed 001 Table 6) / 6 (quick)
    samples_per_epoch: int | None = None
    window: int = 16
    timing_samples: int = 0  # 0 = 5000 (full, §5.5) / 1000 (quick)
    seed: int = 0
    timing_repeats: int = 3
    reuse: bool = False  # reuse the models an earlier run with the same settings saved under out_dir/models
    out_dir: Path = Path("runs/bench-heavy")
    threads: int = 1
    log: Any = None
    extra: dict[str, Any] = field(default_factory=dict)
    tests: list[Any] = field(default_factory=list)  # the user's heavy6 recordings (--test: TestRecording), checked

    def resolved(self) -> HeavyBenchConfig:
        q = self.quick
        return HeavyBenchConfig(
            quick=q, effects=self.effects, free_repetitions=self.free_repetitions or (4 if q else 20),
            contact_repetitions=self.contact_repetitions or (2 if q else 5), epochs=self.epochs or (6 if q else 100),
            samples_per_epoch=self.samples_per_epoch, window=self.window,
            timing_samples=self.timing_samples or (1000 if q else 5000), seed=self.seed,
            timing_repeats=self.timing_repeats, reuse=self.reuse, out_dir=self.out_dir,
            threads=self.threads, log=self.log, extra=self.extra, tests=self.tests)


def heavy_recording(robot: Robot, effects: str | list[Any], free: int, contact: int, seed: int,
                    contact_mass_kg: float = 100.0) -> Recording:
    """The heavy-payload scenario (effects: a spec or a list of effects; contact_mass_kg 0: no contact load)."""
    sc = get_scenarios()["heavy-payload"]
    eff = parse_effects(effects, robot) if isinstance(effects, str) else effects
    return sc.generate(robot, free, seed, eff, no_progress, contact_repetitions=contact,
                       contact_mass_kg=contact_mass_kg)


def contact_rows(rec: Recording) -> np.ndarray:
    return np.asarray(rec.extra["x_phase"]) == 1


def mae_by_payload(pred: np.ndarray, truth: np.ndarray, payload: np.ndarray) -> dict[float, list[float]]:
    return {float(m): np.mean(np.abs(pred[payload == m] - truth[payload == m]), axis=0).tolist()
            for m in np.unique(payload)}


def time_streaming(est: ResidualEstimator, inputs: JointInputs, episodes: np.ndarray, n: int,
                   repeats: int = 3) -> dict[str, float]:
    """Per-sample streaming time (ms): a fresh session per episode, one `step` per sample, over the first n.

    The pass is repeated `repeats` times and each sample keeps its fastest time (as `timeit` does), so that other
    processes' preemption on a shared machine does not count; `mean_single_pass_ms` is the plain first-pass mean.
    """
    rows = [inputs.slice(slice(i, i + 1)) for i in range(min(n, inputs.n_samples))]
    all_times = np.empty((max(1, repeats), len(rows)))
    for r in range(all_times.shape[0]):
        session = est.session()
        last = None
        for i, row in enumerate(rows):
            if last is not None and episodes[i] != last:
                session = est.session()
            last = episodes[i]
            t0 = time.perf_counter()
            session.step(row)
            all_times[r, i] = time.perf_counter() - t0
    times = all_times.min(axis=0)
    return {"samples": len(rows), "repeats": int(all_times.shape[0]),
            "mean_single_pass_ms": float(all_times[0].mean() * 1e3),
            "total_s": float(times.sum()), "min_ms": float(times.min() * 1e3),
            "max_ms": float(times.max() * 1e3), "avg_ms": float(times.mean() * 1e3),
            "median_ms": float(np.median(times) * 1e3), "p99_ms": float(np.percentile(times, 99) * 1e3)}


def _save_cached(model_dir: Path, key: dict[str, Any], robot: Robot, ident: Any, nets: dict[str, Any],
                 dt: float) -> None:
    """The trained models as residual bundles under model_dir (what `reuse` loads back)."""
    from service.bundles.write import provenance
    from service.learning.train_residual import write_residual_bundle

    prov = provenance("wrench bench heavy", [f"heavy-payload, settings {key}"], int(key["seed"]),
                      notes="models of a bench run, kept for --reuse")
    bench = {"bench_key": key}
    write_residual_bundle(model_dir / "identified", robot, ident, version="identified", name="bench identified",
                          provenance=prov, dt=dt, benchmarks=bench, overwrite=True)
    for kind, net in nets.items():
        history = {k: v for k, v in net.history.items() if k != "curve"}
        write_residual_bundle(model_dir / kind, robot, net, version=kind, name=f"bench {kind}", provenance=prov,
                              benchmarks=bench | {"training": history}, overwrite=True)


def _load_cached(model_dir: Path, key: dict[str, Any]) -> tuple[Any, dict[str, Any], dict[str, Any]] | None:
    """(identified model, predictors, training histories where the cache kept them) or None."""
    from service.bundles.load import load_bundle
    from service.bundles.manifest import MANIFEST

    names = ("identified", "gru", "cnn-gru")
    if not all((model_dir / n / MANIFEST).is_file() for n in names):
        return None
    loaded = {n: load_bundle(model_dir / n) for n in names}
    if any(b.manifest.benchmarks.get("bench_key") != key for b in loaded.values()):
        return None
    ident = loaded["identified"].estimator.predictor.model  # type: ignore[attr-defined]
    training = {n: loaded[n].manifest.benchmarks["training"] for n in ("gru", "cnn-gru")
                if "training" in loaded[n].manifest.benchmarks}
    return ident, {n: loaded[n].estimator.predictor for n in ("gru", "cnn-gru")}, training  # type: ignore[attr-defined]


def run_heavy_bench(cfg: HeavyBenchConfig) -> dict[str, Any]:
    from service.learning.train_residual import (
        TrainConfig,
        fit_identified,
        fit_residual_kalman,
        identified_estimator,
        run_by_episode,
        train_free_motion,
    )

    cfg = cfg.resolved()
    log = cfg.log or (lambda s: None)
    robot = get_robot("heavy6")
    t_start = time.time()
    log("simulating training, validation and test recordings")
    train = heavy_recording(robot, cfg.effects, cfg.free_repetitions, 0, cfg.seed + TRAIN_SEED)
    val_contact = max(2, cfg.contact_repetitions // 2)
    val = heavy_recording(robot, cfg.effects, 1, val_contact, cfg.seed + VAL_SEED)
    test = heavy_recording(robot, cfg.effects, 1, cfg.contact_repetitions, cfg.seed + TEST_SEED)
    val_rows, test_rows = contact_rows(val), contact_rows(test)

    model_dir = cfg.out_dir / "models"
    key = {"effects": cfg.effects, "free_repetitions": cfg.free_repetitions, "epochs": cfg.epochs,
           "samples_per_epoch": cfg.samples_per_epoch, "window": cfg.window, "seed": cfg.seed}
    cached = _load_cached(model_dir, key) if cfg.reuse else None
    training: dict[str, Any] = {}
    onnx_diff: dict[str, float] = {}
    if cached is not None:
        log(f"reusing the models trained by an earlier run with the same settings ({model_dir})")
        ident, predictors, kept = cached
        training = {"reused": str(model_dir)} | kept
    else:
        log("identifying the rigid-body + friction model")
        ident = fit_identified(robot, train)
        tcfg = TrainConfig(epochs=cfg.epochs, samples_per_epoch=cfg.samples_per_epoch, seed=cfg.seed,
                           threads=cfg.threads)
        nets = {}
        for kind in ("gru", "cnn-gru"):
            log(f"training {kind} ({cfg.epochs} epochs)")
            nets[kind] = train_free_motion(robot, train, kind, cfg=tcfg, window=cfg.window,
                                           log=(lambda s: log("  " + s)) if cfg.log else None)
        from service.estimators.residual import build_features

        onnx_diff = {k: n.verify_onnx(build_features(n.channels, train.q, train.qd, train.load_mass),
                                      train.episode) for k, n in nets.items()}
        training = {k: {kk: vv for kk, vv in n.history.items() if kk != "curve"} for k, n in nets.items()}
        predictors = {k: n.predictor() for k, n in nets.items()}
        _save_cached(model_dir, key, robot, ident, nets, float(np.median(np.diff(train.t))))
    est1 = identified_estimator(robot, ident, train, name="method 1")
    est3 = ResidualEstimator(robot, predictors["gru"], target="cur", name="method 3")
    est4 = ResidualEstimator(robot, predictors["cnn-gru"], target="cur", name="method 4")

    log("fitting the Kalman filters on the validation recording")
    kal2 = fit_residual_kalman(est1, robot, val, val_rows, seed=cfg.seed)
    kal5 = fit_residual_kalman(est4, robot, val, val_rows, seed=cfg.seed)
    est2 = identified_estimator(robot, ident, train, kalman=kal2.params, name="method 2")
    est5 = ResidualEstimator(robot, predictors["cnn-gru"], target="cur", kalman=kal5.params, name="method 5")
    ests = {"method 1": est1, "method 2": est2, "method 3": est3, "method 4": est4, "method 5": est5}

    log("estimating on the test recording")
    truth = np.asarray(test.wrench)[test_rows]
    payload = np.asarray(test.extra["x_payload_kg"])[test_rows]
    preds, mae, flags = {}, {}, {}
    test_sets: dict[str, dict[str, Any]] = {"test recording": {}}
    for name, est in ests.items():
        out = run_by_episode(est, test, robot, test_rows)
        test_sets["test recording"][name] = wrench_mae_entry(out, truth)
        preds[name] = out.wrench
        mae[name] = mae_by_payload(out.wrench, truth, payload)
        flags[name] = {"near_singular": int(np.sum(out.flags & 1)), "out_of_range": int(np.sum((out.flags & 2) > 0)),
                       "warming_up": int(np.sum((out.flags & 4) > 0))}
    for t in cfg.tests:  # the user's recordings: contact rows (x_phase = 1) where marked, else every row
        rec = t.recording
        rows = contact_rows(rec) if "x_phase" in rec.extra else np.ones(rec.n_samples, dtype=bool)
        assert rec.wrench is not None  # checked when the file was read
        test_sets[t.label] = {name: wrench_mae_entry(run_by_episode(est, rec, robot, rows), rec.wrench[rows])
                              for name, est in ests.items()}
    # The mapping alone: the true external torque through the same damped J^-T (the trajectory runs near the wrist
    # singularity q5 = 0, where the damping attenuates the weak wrench direction): a floor no method can beat.
    from service.estimators.residual import damped_wrench
    from service.learning.train_residual import true_tau_ext
    from service.physics.core import Physics

    tt = true_tau_ext(robot, test, test_rows)
    F_floor, s_floor, _, _ = damped_wrench(Physics(robot).jacobian(test.q[test_rows]), tt)
    floor = mae_by_payload(F_floor, truth, payload)
    ratio_s = s_floor[:, -1] / s_floor[:, 0]
    log("diagnosing the free-motion models against the twin's smooth current and an ideal model")
    diagnosis = free_motion_diagnosis(
        robot, cfg.effects, {"identified": est1.predictor, "gru": predictors["gru"], "cnn-gru": predictors["cnn-gru"]},
        test, (1, cfg.contact_repetitions, cfg.seed + TEST_SEED), val, (1, val_contact, cfg.seed + VAL_SEED),
        seed=cfg.seed)
    log("timing the streaming estimates")
    inputs = JointInputs.from_recording(test, robot).slice(np.flatnonzero(test_rows))
    ep = np.asarray(test.episode)[test_rows]
    timing = {name: time_streaming(est, inputs, ep, cfg.timing_samples, repeats=cfg.timing_repeats)
              for name, est in ests.items()}
    load_avg = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")

    tables = {}
    for m in PAYLOADS:
        rows = [[mae[name][m][a] for name in METHODS] for a in range(6)]
        avg = [float(np.mean([mae[name][m][a] for a in range(6)])) for name in METHODS]
        rms = [float(np.sqrt(np.mean(np.square([mae[name][m][a] for a in range(6)])))) for name in METHODS]
        tables[m] = {"mae": rows, "avg": avg, "rms": rms}
    ratio = {m: tables[m]["avg"][4] / tables[m]["avg"][1] for m in PAYLOADS}
    cfg.out_dir.mkdir(parents=True, exist_ok=True)
    plots = plot_heavy(test, test_rows, truth, preds, cfg.out_dir)
    return {
        "config": {"quick": cfg.quick, "effects": cfg.effects, "free_repetitions_per_payload": cfg.free_repetitions,
                   "contact_repetitions_per_payload": cfg.contact_repetitions, "epochs": cfg.epochs,
                   "window": cfg.window, "seeds": {"train": cfg.seed + TRAIN_SEED, "val": cfg.seed + VAL_SEED,
                                                   "test": cfg.seed + TEST_SEED},
                   "train_samples": int(train.n_samples), "test_samples": int(test_rows.sum()),
                   "timing_samples": cfg.timing_samples, "timing_repeats": cfg.timing_repeats,
                   "load_average_1min_after_timing": load_avg, "threads": cfg.threads},
        "methods": METHOD_DESCRIPTION,
        "tables": {str(int(m)): v for m, v in tables.items()},
        "method5_over_method2": {str(int(m)): v for m, v in ratio.items()},
        "timing": timing,
        "flags": flags,
        "test_sets": test_sets,
        "mapping_floor": {"mae": {str(int(m)): v for m, v in floor.items()},
                          "avg": {str(int(m)): float(np.mean(v)) for m, v in floor.items()},
                          "singular_ratio_min": float(ratio_s.min()), "singular_ratio_max": float(ratio_s.max())},
        "kalman": {"method 2": kal2.to_dict(), "method 5": kal5.to_dict()},
        "diagnosis": diagnosis,
        "identified": {"fc": ident.fc.tolist(), "fv": ident.fv.tolist(), "offset": ident.offset.tolist()},
        "training": training,
        "onnx_max_abs_diff": onnx_diff,
        "paper": {"mae": {str(int(k)): v for k, v in PAPER_MAE.items()},
                  "avg": {str(int(k)): v for k, v in PAPER_AVG.items()}, "time": PAPER_TIME},
        "plots": plots,
        "seconds": time.time() - t_start,
    }


def split_effects(robot: Robot, effects: str, drop: tuple[str, ...] = UNPREDICTABLE_EFFECTS,
                  ) -> tuple[list[Any], list[Any], list[str]]:
    """(every effect of the spec, those not named in `drop`, the sorted names removed): the diagnoses' variants.

    The twin draws its random streams only where an effect applies (white noise), so a re-run with fewer effects
    keeps the same motion and the same noise samples of the effects left in.
    """
    every = parse_effects(effects, robot)
    kept = [e for e in every if e.name not in drop]
    return every, kept, sorted({e.name for e in every if e.name in drop})


def _predict_free_motion(predictor: Any, rec: Recording, robot: Robot, rows: np.ndarray) -> np.ndarray:
    """A free-motion predictor's answer [N, n] over `rows` of `rec`, a fresh state per episode."""
    idx = np.flatnonzero(rows)
    inputs = JointInputs.from_recording(rec, robot).slice(idx)
    ep = np.asarray(rec.episode)[idx]
    return np.concatenate([predictor.predict(predictor.new_state(), inputs.slice(sl))[0]
                           for sl in episode_slices(ep, idx.size)])


def free_motion_diagnosis(robot: Robot, effects: str, predictors: dict[str, Any], test: Recording,
                          test_args: tuple[int, int, int], val: Recording, val_args: tuple[int, int, int],
                          seed: int = 0) -> dict[str, Any]:
    """Where the error comes from (issue 8): free-motion prediction vs the twin's unpredictable current, ideal models.

    The twin is re-run on the test and validation protocols (test_args / val_args = free repetitions, contact
    repetitions, seed: the same motion, the same random streams) in two variants:
    - "smooth": without UNPREDICTABLE_EFFECTS and without the contact load: the current a perfect free-motion model
      of the measured q, qd could at best predict;
    - "ideal": all effects (the same noise samples) without the contact load: the free-motion current at exactly
      the motion of the contact repetitions.
    Free-motion table (the test recording's free repetitions, never trained on): per-joint RMSE (A) of each
    predictor's motor current against the measured current and against the smooth current, and the floor
    RMS(measured - smooth), and each predictor's friction-direction bias mean((predicted - smooth)·sign(qd)) (N·m)
    per payload. Ideal models on the contact rows: tau_ext = K_T·gear·(I_ideal - I_measured) through
    the same damped J^-T: "ideal" (no Kalman: what the contact load changes beyond J^T F: the load-dependent
    friction of the extra mass, elastic deflection) and "smooth + Kalman" (the Kalman filter fitted on the
    validation recording's smooth variant as for methods 2 and 5): the error a perfect smooth free-motion model
    would reach with this filter and mapping, i.e. the lower bound of method 5 on this twin. Diagnosis only:
    nothing here is used to fit a method.
    """
    from service.estimators.kalman import fit_kalman, kalman_filter
    from service.estimators.residual import damped_wrench
    from service.learning.train_residual import true_tau_ext
    from service.physics.core import Physics

    fac = np.asarray(robot.sensing.current_to_torque, dtype=float)
    every, smooth_fx, removed = split_effects(robot, effects)
    runs = {}
    for label, rec, (free, contact, s) in (("test", test, test_args), ("val", val, val_args)):
        runs[label] = {"smooth": heavy_recording(robot, smooth_fx, free, contact, s, contact_mass_kg=0.0),
                       "ideal": heavy_recording(robot, every, free, contact, s, contact_mass_kg=0.0)}
        for variant in runs[label].values():
            if variant.n_samples != rec.n_samples:
                raise RuntimeError("free_motion_diagnosis: the re-run twin recording does not match the original")
    cur = np.asarray(test.cur)
    free = np.asarray(test.extra["x_phase"]) == 0
    smooth_cur = np.asarray(runs["test"]["smooth"].cur)

    def rmse(a: np.ndarray, b: np.ndarray) -> list[float]:
        return np.sqrt(np.mean((a - b) ** 2, axis=0)).tolist()

    table: dict[str, Any] = {}
    bias: dict[str, Any] = {}
    free_payload = np.asarray(test.extra["x_payload_kg"])[free]
    sign_qd = np.sign(np.asarray(test.qd)[free])
    for name, pred in predictors.items():
        p = _predict_free_motion(pred, test, robot, free)
        if getattr(pred, "kind", "") == "identified":
            p = p / fac  # the identified model answers joint torque
        table[name] = {"vs_measured": rmse(p, cur[free]), "vs_smooth": rmse(p, smooth_cur[free])}
        # Friction-direction bias: mean of (predicted - smooth) · sign(qd), N·m, per payload: > 0 where a model
        # predicts more friction than the twin has at that load.
        e = fac * (p - smooth_cur[free]) * sign_qd
        bias[name] = {str(int(m)): np.mean(e[free_payload == m], axis=0).tolist() for m in np.unique(free_payload)}
    floor = np.asarray(rmse(cur[free], smooth_cur[free]))
    floor_norm = {name: float(np.sum((floor / np.asarray(pred.out_std)) ** 2))
                  for name, pred in predictors.items() if hasattr(pred, "out_std")}

    def tau_from(label: str, variant: str) -> tuple[np.ndarray, np.ndarray]:
        rec = test if label == "test" else val
        rows = contact_rows(rec)
        ideal = np.asarray(runs[label][variant].cur)[rows]
        return fac * (ideal - np.asarray(rec.cur)[rows]), true_tau_ext(robot, rec, rows)

    rows = contact_rows(test)
    J = Physics(robot).jacobian(test.q[rows])
    truth = np.asarray(test.wrench)[rows]
    payload = np.asarray(test.extra["x_payload_kg"])[rows]
    ep = np.asarray(test.episode)[rows]

    def wrench_mae(tau: np.ndarray) -> dict[str, float]:
        F, _, _, _ = damped_wrench(J, tau)
        return {str(int(m)): float(np.mean(v)) for m, v in mae_by_payload(F, truth, payload).items()}

    tau_ideal, tt = tau_from("test", "ideal")
    tau_smooth, _ = tau_from("test", "smooth")
    z_val, t_val = tau_from("val", "smooth")
    vrows = contact_rows(val)
    fit = fit_kalman(z_val, t_val, val.qd[vrows], np.asarray(val.episode)[vrows], seed=seed)
    tau_smooth_k = kalman_filter(tau_smooth, test.qd[rows], fit.params, ep)
    return {
        "removed_effects": removed,
        "free_motion_rmse_A": table,
        "floor_rmse_A": floor.tolist(),
        "floor_val_mse_normalised": floor_norm,
        "friction_direction_bias_Nm": bias,
        "ideal": {"tau_mae": np.mean(np.abs(tau_ideal - tt), axis=0).tolist(), "wrench_avg": wrench_mae(tau_ideal)},
        "smooth_kalman": {"tau_mae": np.mean(np.abs(tau_smooth_k - tt), axis=0).tolist(),
                          "wrench_avg": wrench_mae(tau_smooth_k), "kalman": fit.to_dict()},
    }


def plot_heavy(test: Recording, rows: np.ndarray, truth: np.ndarray, preds: dict[str, np.ndarray],
               out_dir: Path) -> list[str]:
    """Seed 001 Figs. 5-7: one movement per load, the six wrench components, truth and methods 1-5."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    payload = np.asarray(test.extra["x_payload_kg"])[rows]
    ep = np.asarray(test.episode)[rows]
    t = np.asarray(test.t)[rows]
    paths = []
    colours = {"method 1": "tab:orange", "method 2": "tab:green", "method 3": "tab:purple", "method 4": "tab:cyan",
               "method 5": "black"}
    for m in PAYLOADS:
        sel = np.flatnonzero(payload == m)
        if sel.size == 0:
            continue
        first = sel[ep[sel] == ep[sel[0]]]
        fig, axes = plt.subplots(3, 2, figsize=(12, 9), sharex=True)
        tt = t[first] - t[first[0]]
        for a, ax in enumerate(axes.T.reshape(-1)):
            for name, p in preds.items():
                ax.plot(tt, p[first, a], color=colours[name], lw=0.7 if name != "method 5" else 1.4, label=name,
                        alpha=0.6 if name in ("method 1", "method 3", "method 4") else 1.0)
            ax.plot(tt, truth[first, a], color="tab:red", lw=1.6, ls="--", label="ground truth", zorder=5)
            ax.set_title(AXIS_LABELS[a])
            ax.grid(alpha=0.3)
        for ax in axes[-1]:
            ax.set_xlabel("time in the movement (s)")
        axes[0, 0].legend(fontsize=7, ncol=2)
        fig.suptitle(f"heavy6 twin, {m:g} kg payload + 100 kg contact load (seed 001 Fig. {5 + PAYLOADS.index(m)})")
        fig.tight_layout()
        path = out_dir / f"heavy_{int(m)}kg.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(str(path))
    return paths


def render_markdown(res: dict[str, Any]) -> str:
    """The RESULTS.md body: Tables 8-12 with the paper's figures beside ours."""
    lines = []
    c = res["config"]
    lines.append(f"heavy6 twin (`{c['effects']}`), {c['free_repetitions_per_payload']} free repetitions per payload "
                 "for "
                 f"training ({c['train_samples']} samples at 50 Hz), {c['contact_repetitions_per_payload']} contact "
                 f"repetitions per payload in the test ({c['test_samples']} samples), {c['epochs']} epochs "
                 f"(paper: 100), window {c['window']}. Seeds train/val/test {c['seeds']}. Errors: mean absolute "
                 "error of the flange wrench (N, N·m); ours / paper.")
    lines.append("")
    for m, key in ((100.0, "100"), (300.0, "300"), (500.0, "500")):
        tab = res["tables"][key]
        table_no = 8 + PAYLOADS.index(m)
        lines.append(f"**Table {table_no} ({m:g} kg)** — MAE per DoF, ours / seed 001")
        lines.append("")
        lines.append("| DoF | " + " | ".join(METHODS) + " |")
        lines.append("|---|" + "---|" * len(METHODS))
        for a in range(6):
            cells = [f"{tab['mae'][a][i]:.1f} / {PAPER_MAE[m][a][i]:g}" for i in range(5)]
            lines.append(f"| {AXIS_LABELS[a]} | " + " | ".join(cells) + " |")
        lines.append("")
    lines.append("**Table 11** — mean over the 6 DoF of the MAE (the paper's 'root mean square average' values are "
                 "this mean); RMS over the 6 DoF in brackets; ours / seed 001")
    lines.append("")
    lines.append("| load | " + " | ".join(METHODS) + " | method 5 / method 2 |")
    lines.append("|---|" + "---|" * (len(METHODS) + 1))
    for m, key in ((100.0, "100"), (300.0, "300"), (500.0, "500")):
        tab = res["tables"][key]
        cells = [f"{tab['avg'][i]:.1f} ({tab['rms'][i]:.1f}) / {PAPER_AVG[m][i]:g}" for i in range(5)]
        paper_ratio = PAPER_AVG[m][4] / PAPER_AVG[m][1]
        lines.append(f"| {m:g} kg | " + " | ".join(cells) +
                     f" | {res['method5_over_method2'][key]:.2f} / {paper_ratio:.2f} |")
    lines.append("")
    fl = res["mapping_floor"]
    lines.append("Mapping floor: the true external joint torque through the same damped J^-T gives a mean MAE of "
                 + ", ".join(f"{fl['avg'][k]:.1f}" for k in ("100", "300", "500")) + " (100 / 300 / 500 kg): the "
                 f"working trajectory passes near the wrist singularity (s_min / s_max of J^T between "
                 f"{fl['singular_ratio_min']:.1e} and {fl['singular_ratio_max']:.3f}, so every test sample carries "
                 "FLAG_NEAR_SINGULAR and the damping attenuates the weak wrench direction; undamped, the noise there "
                 "is amplified ~10^4 times).")
    lines.append("")
    if "diagnosis" in res:
        lines += _diagnosis_markdown(res)
    t = res["timing"]
    lines.append(f"**Table 12** — streaming time per estimate over {c['timing_samples']} test samples (one "
                 f"`session.step` per sample: free-motion model, residual, Kalman, Jacobian + SVD, damped solve; "
                 f"Python + ONNX Runtime, 1 thread; each sample's fastest of {c.get('timing_repeats', 1)} passes, "
                 f"1-min load average {c.get('load_average_1min_after_timing', float('nan')):.1f} on the 2 cores); "
                 "ours / seed 001 (Intel i7-13700H)")
    lines.append("")
    lines.append("| metric | " + " | ".join(METHODS) + " |")
    lines.append("|---|" + "---|" * len(METHODS))
    for key, label in (("total_s", "total (s)"), ("min_ms", "min (ms)"), ("max_ms", "max (ms)"),
                       ("avg_ms", "average (ms)"), ("median_ms", "median (ms)"),
                       ("mean_single_pass_ms", "average, one pass, preemption included (ms)")):
        cells = []
        for i, name in enumerate(METHODS):
            paper = PAPER_TIME.get(key)
            value = t[name].get(key, float("nan"))
            cells.append(f"{value:.3f}" + (f" / {paper[i]:g}" if paper else ""))
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    lines.append("")
    if len(res.get("test_sets", {})) > 1:  # the user's recordings (--test) beside the built-in test recording
        lines.append(markdown_test_sets("**Test sets** — mean absolute error of the flange wrench, mean over the "
                                        "force and the moment axes, and the share of samples outside the "
                                        "networks' training envelope", WRENCH_MAE_COLUMNS,
                                        wrench_mae_rows(res["test_sets"])))
        lines.append("")
    lines.append("Methods: " + "; ".join(f"{k}: {v}" for k, v in METHOD_DESCRIPTION.items()) + ".")
    lines.append("")
    lines.append("Plots (seed 001 Figs. 5-7): " + ", ".join(f"`{p}`" for p in res["plots"]))
    return "\n".join(lines)


def _diagnosis_markdown(res: dict[str, Any]) -> list[str]:
    """The free-motion table and the ideal-model bounds (`free_motion_diagnosis`), with the reading they give."""
    d = res["diagnosis"]
    n = len(d["floor_rmse_A"])
    lines = [f"**Free-motion prediction** — per-joint RMSE of the predicted motor current (A) on the test recording's "
             f"free repetitions (never trained on), against the measured current and against the twin's smooth "
             f"current (the same run without {', '.join(d['removed_effects'])}); floor = RMS(measured - smooth), "
             "the part of the measured current no model of the measured q, qd can predict at 50 Hz", ""]
    lines.append("| model | " + " | ".join(f"J{k + 1}" for k in range(n)) + " |")
    lines.append("|---|" + "---|" * n)
    labels = {"identified": "identified (methods 1, 2)", "gru": "GRU (method 3)", "cnn-gru": "CNN-GRU (methods 4, 5)"}
    for ref, ref_label in (("vs_measured", "vs measured"), ("vs_smooth", "vs smooth")):
        for name, row in d["free_motion_rmse_A"].items():
            cells = " | ".join(f"{v:.3f}" for v in row[ref])
            lines.append(f"| {labels.get(name, name)}, {ref_label} | {cells} |")
    lines.append("| floor: measured - smooth | " + " | ".join(f"{v:.3f}" for v in d["floor_rmse_A"]) + " |")
    lines.append("")
    tr = res.get("training", {})
    fl = d.get("floor_val_mse_normalised", {})
    parts = []
    for kind in ("gru", "cnn-gru"):
        h = tr.get(kind) if isinstance(tr, dict) else None
        if isinstance(h, dict) and "best_val_mse_normalised" in h and kind in fl:
            v = h["best_val_mse_normalised"]
            verdict = ("at the floor (within 5 %): not underfitting, what is left is current no model of q, qd can "
                       "predict" if v <= 1.05 * fl[kind] else f"{100 * (v / fl[kind] - 1):.0f} % above the floor")
            parts.append(f"{kind}: best validation MSE (normalised, summed over the joints) {v:.4f} at epoch "
                         f"{h['best_epoch'] + 1} of {h['epochs_run']}, the floor in the same units {fl[kind]:.4f} "
                         f"(measured on the test's free repetitions): {verdict}")
    if parts:
        lines.append("Training: " + "; ".join(parts) + ".")
        lines.append("")
    fb = d.get("friction_direction_bias_Nm")
    if fb:
        lines.append("Friction-direction bias of the free-motion prediction, mean((predicted - smooth)·sign(qd)) in "
                     "N·m per joint on the test's free repetitions (> 0: more friction predicted than the twin has "
                     "at that load)")
        lines.append("")
        lines.append("| model | load | " + " | ".join(f"J{k + 1}" for k in range(n)) + " |")
        lines.append("|---|---|" + "---|" * n)
        for name, per in fb.items():
            for m, row in per.items():
                lines.append(f"| {labels.get(name, name)} | {m} kg | " + " | ".join(f"{v:.1f}" for v in row) + " |")
        lines.append("")
    ideal, sk = d["ideal"]["wrench_avg"], d["smooth_kalman"]["wrench_avg"]
    keys = ("100", "300", "500")
    m2 = {k: res["tables"][k]["avg"][1] for k in keys}
    m5 = {k: res["tables"][k]["avg"][4] for k in keys}
    lines.append("Ideal free-motion models on the test contact rows (mean over the 6 DoF of the MAE, 100 / 300 / "
                 "500 kg): the twin's own free-motion current at the same motion, its noise samples included, no "
                 "Kalman: " + " / ".join(f"{ideal[k]:.1f}" for k in keys) + " (what the contact load changes "
                 "besides J^T F: the load-dependent friction of the extra 100 kg, elastic deflection; per-joint "
                 "MAE of tau_ext " + ", ".join(f"{v:.1f}" for v in d["ideal"]["tau_mae"]) + " N·m); the smooth "
                 "current + a Kalman filter fitted on the validation recording as for methods 2 and 5: "
                 + " / ".join(f"{sk[k]:.1f}" for k in keys) + ". The latter is what a perfect free-motion model "
                 "would reach with this filter and mapping: method 5 / method 2 = "
                 + " / ".join(f"{sk[k] / m2[k]:.2f}" for k in keys) + " against the measured method 2 (measured "
                 "method 5: " + " / ".join(f"{m5[k] / m2[k]:.2f}" for k in keys) + "). It is not a strict bound: a "
                 "model's own bias in the friction direction can cancel part of the contact's extra friction, as "
                 "the identified model's load-independent Coulomb term does at the lightest load (table above).")
    lines.append("")
    return lines


def write_json(res: dict[str, Any], path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(res, indent=2, default=float))


__all__ = ["HeavyBenchConfig", "run_heavy_bench", "render_markdown", "write_json", "KalmanParams",
           "episode_slices"]
