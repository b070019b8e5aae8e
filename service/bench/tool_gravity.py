"""`wrench bench tool`: seed 003's comparisons measured on the digital twin and on real F/T data.

Twin data (fixed seeds, never mixed): the `tool-gravity` scenario on lwr4 (seed 003 §4.2-4.3: hand-guided
orientations, then hand pushes), the `realistic` joint effects, and the sensor-side effects of
`service.learning.train_tool.SensorSideEffects` on top of the scenario's own force offsets and mounting angle d
(seed 003 eq. 13): a 2° sensor tilt, an orientation-dependent cable pull and sag, noise and quantisation. A
training recording (seed 9300, n = 55 via orientations: ~75,000 identification samples at 500 Hz, the paper has
42,148 training samples) and a separate test recording (seed 9301, n = 24: ~32,000, the paper's 32,047).

Compared, as in seed 003 §4.2: the curve-fit model of eq. 4 ("CF", forces only), the general physical model
(forces and moments), and the eight networks of Table 2 (M1-M8) each trained `repeats` times (30 in the full run,
as the paper) with different seeds, orientation input `representation` (default the continuous 6-D one), outputs
the three gravity forces and the three moments. Metrics per axis on the training and on the test recording: MSE,
RMSE, Pearson rho; the force "norm" both as seed 003 reports it (its 5.684 N is the sum of the three axis RMSEs,
1.696 + 2.931 + 1.057) and as the RMSE of the force error vector; training time and prediction time (the whole
test set, and one sample through ONNX Runtime). Then the cost of the raw Euler input (one configuration, the
three representations). Calibration (§4.3): the SVD rotation from the compensated reading and the robot's own
wrench estimate (PFEM from joint torques) on the training recording's pushes, its error in degrees against the
twin's true sensor rotation, and the calibrated force error on the test recording's pushes. Real data: the
ft_gravity_calib poses (ATI Axia80 + gripper), the upstream least squares reproduced on the 7 poses and
cross-validation over poses on the 100 (`real_data_bench`). Plots like seed 003 Figs. 10, 12 and 14.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from service.estimators.tool_gravity import (
    Calibration,
    NetworkGravity,
    ToolGravityEstimator,
    euler_zyx,
    fit_curve,
    fit_physical,
    rotation_angle_deg,
    tool_angles,
)

AXES6 = ("f_x", "f_y", "f_z", "m_x", "m_y", "m_z")
LABELS = ("M1", "M2", "M3", "M4", "M5", "M6", "M7", "M8")
TRAIN_SEED = 9300
TEST_SEED = 9301
#: seed 003 §4.2.1: CF test RMSE on x, y, z and its "norm" figure (the sum of the three).
SEED003_CF_TEST_RMSE = (1.696, 2.931, 1.057)
SEED003_CF_TEST_NORM = 5.684
#: seed 003 Tables 3 and 4: training time and testing time (s, mean ± std over 30 runs), M1..M8.
SEED003_TRAIN_TIME = ((53.33, 10.66), (26.52, 5.71), (46.19, 15.67), (20.78, 4.31), (23.62, 5.44), (17.06, 5.37),
                      (25.41, 6.93), (19.49, 7.37))
SEED003_TEST_TIME = ((0.0271, 0.0053), (0.0230, 0.0017), (0.0178, 0.0010), (0.0158, 0.0015), (0.0182, 0.0013),
                     (0.0172, 0.0010), (0.0138, 0.0017), (0.0130, 0.0010))
RESULTS_KEY = "tool-gravity"
RESULTS_TITLE = "Tool gravity identification and F/T sensor calibration (seed 003)"


@dataclass
class ToolBenchConfig:
    quick: bool = False
    repeats: int | None = None  # networks per configuration; None: 30 (full) / 2 (quick)
    robot: str = "lwr4"
    effects: str = "@realistic"
    train_n: int | None = None  # via orientations; None: 55 / 14
    test_n: int | None = None  # None: 24 / 6
    stride: int = 10  # training rows: every 10th identification sample (50 Hz)
    representation: str = "6d"
    rep_config: str = "M2"
    rep_repeats: int | None = None  # None: 10 / 2
    real: bool = True
    real_repeats: int | None = None  # network seeds per fold on the real data; None: 3 / 1
    real_folds: int | None = None  # None: 10 / 5
    out_dir: Path = Path("runs/bench-tool")
    plots: bool = True
    sensor: Any = None  # SensorSideEffects; None: the defaults
    max_iter: int = 1500
    calibration_vias: int = 24  # calibration poses of the training recording (pushes: ~2 min; the test keeps 8)
    tests: list[Any] = field(default_factory=list)  # the user's recordings (--test: TestRecording), checked

    def n(self, full: int, quick: int, value: int | None) -> int:
        return value if value is not None else (quick if self.quick else full)


# --- metrics -------------------------------------------------------------------------------------------------------

def regression_metrics(pred: np.ndarray, meas: np.ndarray, axes: tuple[str, ...] = AXES6) -> dict[str, Any]:
    """Per-axis MSE, RMSE, Pearson rho (seed 003 eq. 11) and the force summaries."""
    P = np.asarray(pred, dtype=float)
    M = np.asarray(meas, dtype=float)
    k = len(axes)
    e = P[:, :k] - M[:, :k]
    mse = np.mean(e ** 2, axis=0)
    rho = np.array([np.corrcoef(P[:, i], M[:, i])[0, 1] if np.std(P[:, i]) > 0 and np.std(M[:, i]) > 0
                    else np.nan for i in range(k)])
    out: dict[str, Any] = {"mse": dict(zip(axes, mse.tolist(), strict=True)),
                           "rmse": dict(zip(axes, np.sqrt(mse).tolist(), strict=True)),
                           "rho": dict(zip(axes, rho.tolist(), strict=True))}
    f = e[:, :3]
    out["force_rmse_sum"] = float(np.sum(np.sqrt(mse[:3])))  # seed 003's "norm" figure
    out["force_rmse_vector"] = float(np.sqrt(np.mean(np.sum(f ** 2, axis=1))))
    out["force_mse_mean"] = float(np.mean(mse[:3]))
    out["force_rho_mean"] = float(np.nanmean(rho[:3]))
    return out


def _aggregate(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Mean and std over repeated runs of every numeric leaf of the metric dicts."""
    def walk(items: list[Any]) -> Any:
        first = items[0]
        if isinstance(first, dict):
            return {key: walk([it[key] for it in items]) for key in first}
        arr = np.asarray(items, dtype=float)
        return {"mean": float(np.nanmean(arr)), "std": float(np.nanstd(arr)), "min": float(np.nanmin(arr)),
                "max": float(np.nanmax(arr))}

    return walk(runs)


# --- the twin part -------------------------------------------------------------------------------------------------

def _timed_predict(fn: Callable[[Any], np.ndarray], X: Any, repeats: int = 3) -> tuple[np.ndarray, float]:
    best = np.inf
    out = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn(X)
        best = min(best, time.perf_counter() - t0)
    assert out is not None
    return out, float(best)


def _onnx_latency_us(trained: Any, X: np.ndarray, repeats: int = 2000) -> float:
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    sess = ort.InferenceSession(trained.onnx_bytes(), sess_options=opts, providers=["CPUExecutionProvider"])
    name = sess.get_inputs()[0].name
    x = ((X[:1] - trained.x_mean) / trained.x_std).astype(np.float32)
    for _ in range(50):
        sess.run(None, {name: x})
    times = np.empty(repeats)
    for i in range(repeats):
        t0 = time.perf_counter()
        sess.run(None, {name: x})
        times[i] = time.perf_counter() - t0
    return float(np.median(times) * 1e6)


def euler_jumps(R: np.ndarray, t: np.ndarray) -> dict[str, float]:
    """How often the Z-Y-X Euler angles of a trajectory jump by more than pi between samples (wrap-around)."""
    E = euler_zyx(R)
    jumps = np.abs(np.diff(E, axis=0)) > np.pi
    minutes = max((t[-1] - t[0]) / 60.0, 1e-9)
    return {"jumps": int(jumps.any(axis=1).sum()), "per_minute": float(jumps.any(axis=1).sum() / minutes)}


def run_tool_bench(cfg: ToolBenchConfig, log: Callable[[str], None] = lambda s: None) -> dict[str, Any]:
    """Everything `wrench bench tool` measures, as one JSON-able dict (plots written to cfg.out_dir)."""
    from service.learning.tool_nets import table2_config
    from service.learning.train_tool import (
        SensorSideEffects,
        TrainSettings,
        block_split,
        calibrate,
        robot_force_estimate,
        sensor_mount,
        set_threads,
        tool_data,
        tool_gravity_recording,
        train_tool_net,
        twin_contact_point,
    )
    from service.robots import get_robot
    from service.sim.effects import parse_effects
    from service.sim.scenarios.moving import ToolGravitySetup

    set_threads()
    t_start = time.perf_counter()
    robot = get_robot(cfg.robot)
    sensor = cfg.sensor or SensorSideEffects()
    effects = parse_effects(cfg.effects, robot) if cfg.effects else []
    n_train, n_test = cfg.n(55, 14, cfg.train_n), cfg.n(24, 6, cfg.test_n)
    repeats = cfg.n(30, 2, cfg.repeats)
    settings = TrainSettings(max_iter=cfg.max_iter)
    log(f"generating the training ({n_train} vias) and test ({n_test} vias) recordings")
    setup_tr = ToolGravitySetup(calibration_vias=cfg.calibration_vias)
    rec_tr, truth = tool_gravity_recording(robot, n_train, TRAIN_SEED, effects, sensor, setup=setup_tr)
    rec_te, _ = tool_gravity_recording(robot, n_test, TEST_SEED, effects, sensor)
    D_tr, D_te = tool_data(robot, rec_tr), tool_data(robot, rec_te)
    # The same commanded motion and sensor reading with ideal joint sensing: isolates the robot estimate's share.
    rec_ideal, _ = tool_gravity_recording(robot, n_train, TRAIN_SEED, [], sensor, setup=setup_tr)
    D_ideal = tool_data(robot, rec_ideal)
    ident_tr = D_tr.subset(np.flatnonzero(D_tr.phase < 0.5))
    ident_te = D_te.subset(np.flatnonzero(D_te.phase < 0.5))
    train = ident_tr.subset(np.arange(0, len(ident_tr), cfg.stride))
    val = block_split(train.t, 0.15, 1.0, 0)
    R_fs, p_fs = sensor_mount(robot)
    results: dict[str, Any] = {
        "quick": cfg.quick, "robot": robot.id, "effects": cfg.effects, "sensor_side_effects": asdict(sensor),
        "representation": cfg.representation, "repeats": repeats,
        "data": {"train_recording": {"seed": TRAIN_SEED, "n_vias": n_train, "samples": rec_tr.n_samples,
                                     "identification": len(ident_tr), "training_rows": len(train),
                                     "validation_rows": int(val.sum()),
                                     "calibration": int((D_tr.phase > 0.5).sum())},
                 "test_recording": {"seed": TEST_SEED, "n_vias": n_test, "samples": rec_te.n_samples,
                                    "identification": len(ident_te), "calibration": int((D_te.phase > 0.5).sum())},
                 "rate_hz": 500.0},
        "truth": {"rotation_flange_reading": truth.rotation.tolist(), "tool": truth.tool.to_dict()},
    }

    # --- model-based: seed 003 eq. 4 and the general physical model ------------------------------------------
    g_tr_nom = train.g_mount() @ R_fs  # gravity in the nominal sensor frame (the robot's idea of the mount)
    t0 = time.perf_counter()
    cf = fit_curve(*tool_angles(g_tr_nom), train.ft[:, :3])
    cf_time = time.perf_counter() - t0

    def cf_predict(d: Any) -> np.ndarray:
        out = np.zeros((len(d), 6))
        out[:, :3] = cf.predict(d.g_mount() @ R_fs)
        return out

    t0 = time.perf_counter()
    phys = fit_physical(train.g_mount(), train.ft).params
    phys_time = time.perf_counter() - t0

    def phys_predict(d: Any) -> np.ndarray:
        return phys.predict(d.R, d.gravity)

    cf_te, cf_pt = _timed_predict(cf_predict, ident_te)
    ph_te, ph_pt = _timed_predict(phys_predict, ident_te)
    results["curve_fit"] = {
        "params": cf.to_dict(), "train": regression_metrics(cf_predict(ident_tr), ident_tr.ft, AXES6[:3]),
        "test": regression_metrics(cf_te, ident_te.ft, AXES6[:3]), "train_time_s": cf_time,
        "predict_time_s": cf_pt,
        "seed003": {"params": {"mass": 0.3434, "d": 1.401, "a": 0.6, "b": 1.1, "c": 2.0},
                    "test_rmse": SEED003_CF_TEST_RMSE, "test_norm": SEED003_CF_TEST_NORM},
    }
    results["physical"] = {
        "params": phys.to_dict(), "train": regression_metrics(phys_predict(ident_tr), ident_tr.ft),
        "test": regression_metrics(ph_te, ident_te.ft), "train_time_s": phys_time, "predict_time_s": ph_pt,
        "rotation_error_deg": rotation_angle_deg(phys.Q, truth.rotation),
        "mass_error_kg": phys.mass - truth.tool.mass,
    }
    log(f"curve fit test force RMSE sum {results['curve_fit']['test']['force_rmse_sum']:.3f} N; physical "
        f"{results['physical']['test']['force_rmse_sum']:.3f} N")

    # --- the eight networks ----------------------------------------------------------------------------------------
    rep = cfg.representation
    X_tr, X_all_tr, X_te = train.features(rep), ident_tr.features(rep), ident_te.features(rep)
    nets: dict[str, Any] = {}
    best_nets: dict[str, Any] = {}
    for k, label in enumerate(LABELS):
        conf = table2_config(label, X_tr.shape[1])
        runs: list[dict[str, Any]] = []
        best = None
        for r in range(repeats):
            trained = train_tool_net(conf, X_tr, train.ft, seed=1000 * (k + 1) + r, val_mask=val,
                                     representation=rep, settings=settings)
            p_te, pt = _timed_predict(trained.predict, X_te)
            runs.append({"train": regression_metrics(trained.predict(X_all_tr), ident_tr.ft),
                         "test": regression_metrics(p_te, ident_te.ft), "train_time_s": trained.train_time_s,
                         "predict_time_s": pt, "iterations": trained.iterations, "val_loss": trained.val_loss})
            if best is None or trained.val_loss < best.val_loss:
                best = trained
        assert best is not None
        best_nets[label] = best
        agg = _aggregate(runs)
        nets[label] = {"label": conf.label, "config": conf.to_dict(), "n_parameters": conf.n_parameters,
                       "mean": agg, "runs": [{"seed": 1000 * (k + 1) + i, "test_rmse": ru["test"]["rmse"],
                                              "train_time_s": ru["train_time_s"], "val_loss": ru["val_loss"]}
                                             for i, ru in enumerate(runs)],
                       "best_by_validation": {"seed": best.seed,
                                              "test": regression_metrics(best.predict(X_te), ident_te.ft)},
                       "onnx_latency_us": _onnx_latency_us(best, X_te, 500 if cfg.quick else 2000),
                       "seed003_train_time_s": SEED003_TRAIN_TIME[k], "seed003_test_time_s": SEED003_TEST_TIME[k]}
        m = agg["test"]["force_rmse_sum"]
        log(f"{label} {conf.label}: test force RMSE sum {m['mean']:.3f} ± {m['std']:.3f} N, train "
            f"{agg['train_time_s']['mean']:.2f} s")
    results["networks"] = nets

    # --- what the raw Euler input costs ----------------------------------------------------------------------------
    rep_repeats = cfg.n(10, 2, cfg.rep_repeats)
    reps: dict[str, Any] = {}
    for rname in ("gravity", "6d", "euler"):
        Xr_tr, Xr_te = train.features(rname), ident_te.features(rname)
        conf = table2_config(cfg.rep_config, Xr_tr.shape[1])
        rruns: list[dict[str, Any]] = []
        for r in range(rep_repeats):
            trained = train_tool_net(conf, Xr_tr, train.ft, seed=77000 + r, val_mask=val, representation=rname,
                                     settings=settings)
            rruns.append({"test": regression_metrics(trained.predict(Xr_te), ident_te.ft),
                          "train_time_s": trained.train_time_s})
        reps[rname] = {"n_inputs": Xr_tr.shape[1], **_aggregate(rruns)}
    reps["euler_wraps_test"] = euler_jumps(ident_te.R, ident_te.t)
    reps["euler_wraps_train"] = euler_jumps(ident_tr.R, ident_tr.t)
    results["representations"] = {"config": cfg.rep_config, "repeats": rep_repeats, "results": reps}
    log("representations: " + ", ".join(f"{k} {v['test']['force_rmse_sum']['mean']:.3f} N" for k, v in reps.items()
                                        if "test" in v))

    # --- calibration (seed 003 §4.3) ------------------------------------------------------------------------------
    best_label = min(LABELS, key=lambda lab: nets[lab]["mean"]["val_loss"]["mean"])
    best_net = best_nets[best_label]
    models: dict[str, Callable[[Any], np.ndarray]] = {
        "curve fit (eq. 4)": cf_predict, "physical": phys_predict,
        f"network {best_label} (best validation)": lambda d: best_net.predict(d.features(rep)),
    }
    cal_te = D_te.subset(np.flatnonzero(D_te.phase > 0.5))
    assert cal_te.wrench is not None
    cp = twin_contact_point(robot)
    cal_out: dict[str, Any] = {}
    cal_runs: dict[str, Any] = {}
    for name, fn in models.items():
        for reference in ("estimate", "truth"):
            run = calibrate(D_tr, fn, p_fs, robot=robot, reference=reference, contact_point=cp)
            cal, res = run.calibration, run.kabsch
            cal_runs[f"{name} | {reference}"] = run
            est = cal.apply(cal_te.ft - fn(cal_te))
            cal_out[f"{name} | reference {reference}"] = {
                "rotation_error_deg": rotation_angle_deg(cal.rotation, truth.rotation),
                "translation_n": cal.force_offset.tolist(), "kabsch_rms_n": res.rms,
                "reflection_corrected": res.reflection_corrected, "pairs": res.n_pairs,
                "test_vs_truth": regression_metrics(est, cal_te.wrench, AXES6[:3])}
    for name, fn in models.items():
        run = calibrate(D_ideal, fn, p_fs, robot=robot, reference="estimate", contact_point=cp)
        est = run.calibration.apply(cal_te.ft - fn(cal_te))
        cal_out[f"{name} | reference estimate, ideal joint sensing"] = {
            "rotation_error_deg": rotation_angle_deg(run.calibration.rotation, truth.rotation),
            "pairs": run.kabsch.n_pairs, "test_vs_truth": regression_metrics(est, cal_te.wrench, AXES6[:3])}
    run = calibrate(D_tr, phys_predict, p_fs, robot=robot, reference="estimate", contact_point=cp, tare=False)
    est = run.calibration.apply(cal_te.ft - phys_predict(cal_te))
    cal_out["physical | reference estimate without the tare"] = {
        "rotation_error_deg": rotation_angle_deg(run.calibration.rotation, truth.rotation),
        "pairs": run.kabsch.n_pairs, "test_vs_truth": regression_metrics(est, cal_te.wrench, AXES6[:3])}
    no_cal = Calibration(rotation=R_fs, sensor_position=p_fs, source="nominal mount")
    est = no_cal.apply(cal_te.ft - phys_predict(cal_te))
    cal_out["physical, nominal mount (no calibration)"] = {
        "rotation_error_deg": rotation_angle_deg(R_fs, truth.rotation),
        "test_vs_truth": regression_metrics(est, cal_te.wrench, AXES6[:3])}
    phys_cal = Calibration(rotation=phys.Q, sensor_position=p_fs, source="physical-model rotation")
    est = phys_cal.apply(cal_te.ft - phys_predict(cal_te))
    cal_out["physical, rotation from the gravity fit (no SVD)"] = {
        "rotation_error_deg": rotation_angle_deg(phys.Q, truth.rotation),
        "test_vs_truth": regression_metrics(est, cal_te.wrench, AXES6[:3])}
    assert cal_te.joints is not None
    comp_te = cal_te.ft - phys_predict(cal_te)
    robot_te = robot_force_estimate(robot, cal_te.joints, cal_te.gravity, cp,
                                    np.linalg.norm(comp_te[:, :3], axis=1) < 1.0)
    robot_raw = robot_force_estimate(robot, cal_te.joints, cal_te.gravity, cp, None)
    cal_out["robot force estimate itself (joint torques, tared)"] = {
        "test_vs_truth": regression_metrics(robot_te, cal_te.wrench[:, :3], AXES6[:3])}
    cal_out["robot force estimate itself (joint torques, no tare)"] = {
        "test_vs_truth": regression_metrics(robot_raw, cal_te.wrench[:, :3], AXES6[:3])}
    results["calibration"] = cal_out
    # The estimator end to end (ONNX network + SVD calibration), as a bundle would serve it.
    cal_best = cal_runs[f"network {best_label} (best validation) | estimate"].calibration
    estimator = _in_memory_estimator(robot, best_net, cal_best)
    from service.estimators.base import JointInputs

    inp = JointInputs.build(robot, rec_te.q[D_te.phase > 0.5], ft=cal_te.ft)
    t0 = time.perf_counter()
    served = estimator.estimate(inp)
    serve_time = time.perf_counter() - t0
    assert rec_te.ft is not None
    one = JointInputs.build(robot, rec_te.q[:1], ft=rec_te.ft[:1])
    lat = []
    for _ in range(300 if cfg.quick else 2000):
        t1 = time.perf_counter()
        estimator.estimate(one)
        lat.append(time.perf_counter() - t1)
    results["estimator"] = {"network": best_label, "test_vs_truth": regression_metrics(served.wrench, cal_te.wrench),
                            "batch_time_s": serve_time, "single_sample_latency_us": float(np.median(lat) * 1e6)}
    log(f"calibration done; best network {best_label}")

    # --- the user's recordings (--test) beside the test recording ------------------------------------------------
    gravity_models: dict[str, Callable[[Any], np.ndarray]] = {"curve fit (eq. 4)": cf_predict,
                                                               "physical": phys_predict}
    for label in LABELS:
        gravity_models[f"network {label}"] = lambda d, net=best_nets[label]: net.predict(d.features(rep))
    built_in = {"curve fit (eq. 4)": results["curve_fit"]["test"], "physical": results["physical"]["test"]}
    built_in |= {f"network {label}": nets[label]["best_by_validation"]["test"] for label in LABELS}
    results["test_sets"] = tool_test_sets(robot, gravity_models, built_in, X_tr, X_te, rep, cfg.tests)

    # --- real data -------------------------------------------------------------------------------------------------
    if cfg.real:
        from service.datasets.ft_gravity import available

        if available(7) and available(100):
            results["real"] = real_data_bench(cfg, settings)
        else:
            results["real"] = {"skipped": "ft_gravity_calib not found (set WRENCH_DATA_DIR)"}

    # --- plots -----------------------------------------------------------------------------------------------------
    if cfg.plots:
        results["plots"] = _plots(cfg.out_dir, ident_tr, ident_te, best_nets, cf_predict, rep, cal_te, robot_te,
                                  served.wrench, best_label)
    results["seconds"] = time.perf_counter() - t_start
    return results


def tool_test_sets(robot: Any, models: dict[str, Callable[[Any], np.ndarray]], built_in: dict[str, Any],
                   X_train: np.ndarray, X_test: np.ndarray, rep: str, tests: list[Any]) -> dict[str, dict[str, Any]]:
    """Gravity-identification error (reading vs predicted tool gravity) on the user's recordings.

    Scored rows: x_phase < 0.5 where the column exists (the identification phase), else the rows whose true
    wrench is zero where one is recorded, else every row: the rows with nothing but the tool on the sensor. The
    networks' training envelope is the min/max of their orientation features in training.
    """
    from service.bench.user_tests import channels_out
    from service.estimators.envelope import InputEnvelope
    from service.estimators.tool_gravity import feature_names
    from service.learning.train_tool import tool_data

    envelope = InputEnvelope(tuple(feature_names(rep)), X_train.min(axis=0), X_train.max(axis=0))
    mask_te = envelope.mask(X_test)  # the built-in test recording's features X_test, same representation
    sets: dict[str, dict[str, Any]] = {"test recording": {
        k: dict(v) | ({"out_of_range": float(mask_te.any(axis=1).mean()),
                       "out_of_range_channels": channels_out(mask_te, envelope.channels)}
                      if k.startswith("network") else {}) for k, v in built_in.items()}}
    for t in tests:
        rec = t.recording
        data = tool_data(robot, rec)
        if "x_phase" in rec.extra:
            rows = np.flatnonzero(np.asarray(rec.extra["x_phase"]) < 0.5)
        elif rec.wrench is not None:
            rows = np.flatnonzero(~np.any(np.asarray(rec.wrench) != 0, axis=1))
        else:
            rows = np.arange(rec.n_samples)
        if rows.size < 2:
            sets[t.label] = {}
            continue
        d = data.subset(rows)
        mask = envelope.mask(d.features(rep))
        share = float(mask.any(axis=1).mean())
        sets[t.label] = {}
        for name, fn in models.items():
            pred = fn(d)
            axes = AXES6[:3] if name.startswith("curve fit") else AXES6
            m = regression_metrics(pred, d.ft, axes) | {"samples": int(rows.size)}
            if name.startswith("network"):
                m |= {"out_of_range": share, "out_of_range_channels": channels_out(mask, envelope.channels)}
            sets[t.label][name] = m
    return sets


def _in_memory_estimator(robot: Any, trained: Any, cal: Calibration) -> ToolGravityEstimator:
    from service.estimators.static_dnn import make_session

    sess = make_session(trained.onnx_bytes())
    grav = NetworkGravity(sess, trained.representation, trained.x_mean, trained.x_std, trained.y_mean,
                          trained.y_std)
    return ToolGravityEstimator(robot, grav, cal, name="bench")


# --- real data --------------------------------------------------------------------------------------------------------

def _folds(n: int, k: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng([seed, 5])
    perm = rng.permutation(n)
    return [perm[i::k] for i in range(k)]


def real_data_bench(cfg: ToolBenchConfig, settings: Any = None) -> dict[str, Any]:
    """ft_gravity_calib: the upstream LSM reproduced, then cross-validation over poses.

    7 poses: leave one out; 100: k folds. Models: the upstream model, the general physical model and the eight
    networks. Residuals in the base frame (the upstream's), per axis, held-out poses only.
    """
    from service.datasets.ft_gravity import UPSTREAM_7, UPSTREAM_100, load_ft_gravity, upstream_lsm
    from service.learning.tool_nets import table2_config
    from service.learning.train_tool import TrainSettings, train_tool_net

    settings = settings or TrainSettings()
    out: dict[str, Any] = {}
    d7, d100 = load_ft_gravity(7), load_ft_gravity(100)
    up7 = upstream_lsm(d7)
    g7 = np.einsum("nji,j->ni", d7.R, np.array([0.0, 0.0, -9.80665]))
    mine7 = fit_physical(g7, d7.wrench_sensor, com="axis", rotation="fixed")
    p = mine7.params
    out["reproduction_7"] = {
        "upstream_published": UPSTREAM_7,
        "upstream_lsm_here": {"force": up7.force.tolist(), "torque": up7.torque.tolist()},
        "physical_model_restricted": {"G": -p.mass * 9.80665, "force_bias": list(p.force_offset),
                                      "centroid_z": p.com[2], "torque_bias": list(p.torque_offset)},
        "max_abs_difference": float(np.max(np.abs(
            np.array([-p.mass * 9.80665, *p.force_offset, p.com[2], *p.torque_offset]) -
            np.array([*UPSTREAM_7["force"], *UPSTREAM_7["torque"]])))),
        "in_sample_rms_base": dict(zip(AXES6, np.sqrt(np.mean(up7.residual ** 2, axis=0)).tolist(), strict=True)),
    }
    up100 = upstream_lsm(d100)
    out["reproduction_100_force"] = {"upstream_published": UPSTREAM_100, "G": float(up100.force[0]),
                                     "force_rms": up100.force_rms}
    k100 = cfg.n(10, 5, cfg.real_folds)
    reps = cfg.n(3, 1, cfg.real_repeats)
    for name, data, folds in (("7", d7, [np.array([i]) for i in range(len(d7))]),
                              ("100", d100, _folds(len(d100), k100, 0))):
        g = np.einsum("nji,j->ni", data.R, np.array([0.0, 0.0, -9.80665]))
        W = data.wrench_sensor
        preds: dict[str, list[np.ndarray]] = {}

        def add(key: str, rows: np.ndarray, value: np.ndarray, run: int = 0,
                preds: dict[str, list[np.ndarray]] = preds, n: int = len(data)) -> None:
            lst = preds.setdefault(key, [])
            while len(lst) <= run:
                lst.append(np.full((n, 6), np.nan))
            lst[run][rows] = value

        for fold in folds:
            tr = np.setdiff1d(np.arange(len(data)), fold)
            add("upstream LSM (G along z, c on the sensor axis)", fold,
                fit_physical(g[tr], W[tr], com="axis", rotation="fixed").params.predict_from_gravity(g[fold]))
            add("physical (m, 3-D c, 6 offsets)", fold,
                fit_physical(g[tr], W[tr], com="full", rotation="fixed").params.predict_from_gravity(g[fold]))
            if len(tr) >= 8:
                add("physical + sensor rotation", fold,
                    fit_physical(g[tr], W[tr], com="full", rotation="fit").params.predict_from_gravity(g[fold]))
            if name == "100":
                for rep in ("gravity", "6d"):
                    X = _real_features(data.R, rep)
                    for label in LABELS:
                        conf = table2_config(label, X.shape[1])
                        for r in range(reps):
                            rng = np.random.default_rng([r, len(tr), int(fold[0])])
                            val = np.zeros(len(tr), dtype=bool)
                            val[rng.choice(len(tr), size=max(1, int(round(0.15 * len(tr)))), replace=False)] = True
                            trained = train_tool_net(conf, X[tr], W[tr], seed=500 + r, val_mask=val,
                                                     representation=rep, settings=settings)
                            add(f"{label} {conf.label} ({rep})", fold, trained.predict(X[fold]), run=r)
        table = {}
        for key, runs_ in preds.items():
            per_run = []
            for pred in runs_:
                ok = np.all(np.isfinite(pred), axis=1)
                res = data.wrench_base[ok] - data.to_base(pred[ok])
                per_run.append({"rms_base": dict(zip(AXES6, np.sqrt(np.mean(res ** 2, axis=0)).tolist(), strict=True)),
                                "force_rms": float(np.sqrt(np.mean(res[:, :3] ** 2))),
                                "torque_rms": float(np.sqrt(np.mean(res[:, 3:] ** 2))), "poses": int(ok.sum())})
            agg = _aggregate(per_run)
            table[key] = {"rms_base": {a: v["mean"] for a, v in agg["rms_base"].items()},
                          "force_rms": agg["force_rms"]["mean"], "force_rms_std": agg["force_rms"]["std"],
                          "torque_rms": agg["torque_rms"]["mean"], "torque_rms_std": agg["torque_rms"]["std"],
                          "poses": per_run[0]["poses"], "runs": len(per_run)}
        out[f"cv_{name}"] = {"folds": len(folds), "network_seeds_per_fold": reps if name == "100" else 0,
                             "held_out": table}
    return out


def _real_features(R: np.ndarray, rep: str) -> np.ndarray:
    from service.estimators.tool_gravity import orientation_features

    return orientation_features(R, None, rep)


# --- plots -------------------------------------------------------------------------------------------------------

def _plots(out_dir: Path, ident_tr: Any, ident_te: Any, nets: dict[str, Any], cf_predict: Any, rep: str,
           cal_te: Any, robot_force: np.ndarray, served: np.ndarray, best_label: str) -> dict[str, str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {}

    def measured_vs_predicted(d: Any, net: Any, title: str, fname: str) -> None:
        step = max(1, len(d) // 6000)
        sub = d.subset(np.arange(0, len(d), step))
        pred = net.predict(sub.features(rep))
        cfp = cf_predict(sub)
        fig, axes = plt.subplots(3, 1, figsize=(10, 7), sharex=True)
        for i, ax in enumerate(axes):
            ax.plot(sub.t - sub.t[0], sub.ft[:, i], lw=0.8, label="measured")
            ax.plot(sub.t - sub.t[0], pred[:, i], lw=0.8, label=f"{net.config.label}")
            ax.plot(sub.t - sub.t[0], cfp[:, i], lw=0.6, ls="--", label="curve fit (eq. 4)")
            ax.set_ylabel(f"F{'xyz'[i]} (N)")
        axes[0].legend(loc="upper right", fontsize=8)
        axes[0].set_title(title)
        axes[-1].set_xlabel("time (s)")
        fig.tight_layout()
        path = out_dir / fname
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths[fname] = str(path)

    measured_vs_predicted(ident_tr, nets["M1"], "M1 on the training recording (cf. seed 003 Fig. 10)",
                          "tool_fig10_M1_train.png")
    measured_vs_predicted(ident_te, nets["M2"], "M2 on the test recording (cf. seed 003 Fig. 12)",
                          "tool_fig12_M2_test.png")
    fig, axes = plt.subplots(3, 1, figsize=(10, 7), sharex=True)
    tt = cal_te.t - cal_te.t[0]
    for i, ax in enumerate(axes):
        ax.plot(tt, cal_te.wrench[:, i], lw=0.8, label="true hand force (flange)")
        ax.plot(tt, robot_force[:, i], lw=0.6, alpha=0.7, label="robot estimate (joint torques, tared)")
        ax.plot(tt, served[:, i], lw=0.8, ls="--", label=f"sensor, {best_label} gravity + SVD calibration")
        ax.set_ylabel(f"F{'xyz'[i]} (N)")
    axes[0].legend(loc="upper right", fontsize=8)
    axes[0].set_title("calibrated force on the test pushes (cf. seed 003 Fig. 14)")
    axes[-1].set_xlabel("time (s)")
    fig.tight_layout()
    path = out_dir / "tool_fig14_calibration_test.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    paths[path.name] = str(path)
    return paths


# --- output ----------------------------------------------------------------------------------------------------------

def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.floating | np.integer):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON-serialisable: {type(o)}")


def write_json(results: dict[str, Any], path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(results, indent=1, default=_json_default, allow_nan=True))


def _ms(d: dict[str, float], digits: int = 3) -> str:
    return f"{d['mean']:.{digits}f} ± {d['std']:.{digits}f}"


def render_markdown(res: dict[str, Any]) -> str:
    """The result tables as markdown (what goes into benchmarks/RESULTS.md)."""
    L: list[str] = []
    d = res["data"]
    s = res["sensor_side_effects"]
    L.append(f"Twin: `tool-gravity` on {res['robot']} with `{res['effects']}` joint effects and the sensor-side "
             f"effects (tilt {s['tilt_deg']}°, cable {s['cable_mass']} kg / tension {s['cable_tension']} N, noise "
             f"{s['force_noise']} N / {s['torque_noise']} N·m, quantised) on top of the scenario's seed 003 eq. 13 "
             f"offsets and d = 1.401 rad. Training recording seed {d['train_recording']['seed']}: "
             f"{d['train_recording']['identification']:,} identification samples (every "
             f"{round(d['train_recording']['identification'] / max(d['train_recording']['training_rows'], 1))}th "
             f"used, {d['train_recording']['training_rows']:,} rows, {d['train_recording']['validation_rows']:,} of "
             f"them early-stopping blocks); test recording seed {d['test_recording']['seed']}: "
             f"{d['test_recording']['identification']:,} samples. Networks: input `{res['representation']}`, "
             f"outputs 3 forces + 3 moments, tanh, L-BFGS, {res['repeats']} seeds each (mean ± std).")
    if len(res.get("test_sets", {})) > 1:  # the user's recordings (--test) beside the test recording
        from service.bench.user_tests import markdown_test_sets

        rows = []
        for set_name, models in res["test_sets"].items():
            for name, m in models.items():
                share = m.get("out_of_range")
                moments = "" if "m_x" not in m["rmse"] else f"{1000 * np.mean([m['rmse'][a] for a in AXES6[3:]]):.1f}"
                rows.append([set_name, name, f"{m['force_rmse_sum']:.3f}", f"{m['force_rmse_vector']:.3f}", moments,
                             "" if share is None else f"{100 * share:.0f}%", m.get("out_of_range_channels", "")])
        L += ["", markdown_test_sets("**Test sets** — gravity identification on the twin's test recording and on "
                                     "your recordings (--test): force RMSE sum and vector (N), mean moment RMSE "
                                     "(mN·m), share of samples outside the networks' training envelope",
                                     ["test set", "model", "force RMSE sum", "vec", "moment RMSE", "out of range",
                                      "channels out"], rows)]
    L.append("")
    L.append("**Gravity identification, test recording** (force RMSE N per axis; 'sum' = seed 003's norm figure, "
             "the sum of the three; 'vec' = RMSE of the force error vector; moments mN·m):")
    L.append("")
    L.append("| model | RMSE f_x | f_y | f_z | sum | vec | rho (mean) | m_x | m_y | m_z | train s | predict s |")
    L.append("|---|---|---|---|---|---|---|---|---|---|---|---|")
    sc = res["curve_fit"]["seed003"]
    L.append(f"| seed 003 CF (published, its real data) | {sc['test_rmse'][0]} | {sc['test_rmse'][1]} | "
             f"{sc['test_rmse'][2]} | {sc['test_norm']} | | | | | | | |")
    for key, name in (("curve_fit", "curve fit, eq. 4"), ("physical", "physical model")):
        t = res[key]["test"]
        r = t["rmse"]
        mom = " | ".join(f"{1e3 * r[a]:.2f}" if a in r else "–" for a in AXES6[3:])
        L.append(f"| {name} | {r['f_x']:.3f} | {r['f_y']:.3f} | {r['f_z']:.3f} | {t['force_rmse_sum']:.3f} | "
                 f"{t['force_rmse_vector']:.3f} | {t['force_rho_mean']:.4f} | {mom} | {res[key]['train_time_s']:.3f} "
                 f"| {res[key]['predict_time_s']:.4f} |")
    for lab, n in res["networks"].items():
        t = n["mean"]["test"]
        r = t["rmse"]
        L.append(f"| {lab} {n['label']} | {_ms(r['f_x'])} | {_ms(r['f_y'])} | {_ms(r['f_z'])} | "
                 f"{_ms(t['force_rmse_sum'])} | {_ms(t['force_rmse_vector'])} | {t['force_rho_mean']['mean']:.4f} | "
                 f"{1e3 * r['m_x']['mean']:.2f} | {1e3 * r['m_y']['mean']:.2f} | {1e3 * r['m_z']['mean']:.2f} | "
                 f"{_ms(n['mean']['train_time_s'], 2)} | {_ms(n['mean']['predict_time_s'], 4)} |")
    L.append("")
    L.append("**Training recording** (reconstruction, seed 003 Fig. 9) and the paper's timings (Tables 3-4, MATLAB, "
             "its machine):")
    L.append("")
    L.append("| model | train RMSE sum N | train MSE mean N² | train rho | test MSE mean N² | ONNX 1 sample µs | "
             "seed 003 train s | seed 003 test s |")
    L.append("|---|---|---|---|---|---|---|---|")
    for key, name in (("curve_fit", "curve fit, eq. 4"), ("physical", "physical model")):
        tr, te = res[key]["train"], res[key]["test"]
        L.append(f"| {name} | {tr['force_rmse_sum']:.3f} | {tr['force_mse_mean']:.4f} | {tr['force_rho_mean']:.4f} |"
                 f" {te['force_mse_mean']:.4f} | | | |")
    for lab, n in res["networks"].items():
        tr, te = n["mean"]["train"], n["mean"]["test"]
        st, sp = n["seed003_train_time_s"], n["seed003_test_time_s"]
        L.append(f"| {lab} {n['label']} | {_ms(tr['force_rmse_sum'])} | {_ms(tr['force_mse_mean'], 4)} | "
                 f"{tr['force_rho_mean']['mean']:.4f} | {_ms(te['force_mse_mean'], 4)} | {n['onnx_latency_us']:.1f} | "
                 f"{st[0]} ± {st[1]} | {sp[0]} ± {sp[1]} |")
    rp = res["representations"]
    L.append("")
    L.append(f"**Orientation input** ({rp['config']}, {rp['repeats']} seeds; test recording):")
    L.append("")
    L.append("| input | n | force RMSE sum N | f_x | f_y | f_z | moments RMSE mN·m (x/y/z) | train s |")
    L.append("|---|---|---|---|---|---|---|---|")
    for k, v in rp["results"].items():
        if "test" not in v:
            continue
        r = v["test"]["rmse"]
        L.append(f"| {k} | {v['n_inputs']} | {_ms(v['test']['force_rmse_sum'])} | {_ms(r['f_x'])} | {_ms(r['f_y'])} | "
                 f"{_ms(r['f_z'])} | {1e3 * r['m_x']['mean']:.2f} / {1e3 * r['m_y']['mean']:.2f} / "
                 f"{1e3 * r['m_z']['mean']:.2f} | {_ms(v['train_time_s'], 2)} |")
    w = rp["results"]["euler_wraps_test"]
    L.append("")
    L.append(f"Euler wrap-around jumps (> pi between samples) in the test recording: {w['jumps']} "
             f"({w['per_minute']:.1f} per minute).")
    L.append("")
    L.append("**Calibration** (SVD on the training recording's pushes; errors on the test recording's pushes "
             "against the true hand force at the flange):")
    L.append("")
    L.append("| gravity model / reference | rotation error ° | force RMSE f_x | f_y | f_z | vec |")
    L.append("|---|---|---|---|---|---|")
    for k, v in res["calibration"].items():
        t = v["test_vs_truth"]
        r = t["rmse"]
        rot = f"{v['rotation_error_deg']:.3f}" if "rotation_error_deg" in v else "–"
        L.append(f"| {k} | {rot} | {r['f_x']:.3f} | {r['f_y']:.3f} | {r['f_z']:.3f} | {t['force_rmse_vector']:.3f} |")
    e = res["estimator"]
    moments = " / ".join(f"{1e3 * e['test_vs_truth']['rmse'][a]:.1f}" for a in AXES6[3:])
    L.append("")
    L.append(f"Estimator end to end ({e['network']} ONNX + SVD calibration, numpy/onnxruntime): test pushes force "
             f"RMSE vec {e['test_vs_truth']['force_rmse_vector']:.3f} N, moments {moments} mN·m; one sample "
             f"{e['single_sample_latency_us']:.0f} µs (forward kinematics included).")
    real = res.get("real")
    if real and "skipped" not in real:
        r7 = real["reproduction_7"]
        pm = r7["physical_model_restricted"]
        L.append("")
        L.append("**Real data** (ft_gravity_calib, ATI Axia80 + gripper; "
                 "leledeyuan00/Gravity-Compensation-F-T-sensor):")
        L.append("")
        L.append(f"7 poses, upstream least squares: published G {r7['upstream_published']['force'][0]} N, bias "
                 f"{list(r7['upstream_published']['force'][1:])} N, torque [c, b_t] "
                 f"{list(r7['upstream_published']['torque'])}; the physical model restricted to the upstream form "
                 f"gives G {pm['G']:.5f} N, bias {[round(x, 5) for x in pm['force_bias']]} N, c "
                 f"{pm['centroid_z']:.5f} m, b_t {[round(x, 5) for x in pm['torque_bias']]} N·m (largest difference "
                 f"{r7['max_abs_difference']:.1e}). 100 poses, force only: G {real['reproduction_100_force']['G']:.3f} "
                 f"N, RMS residual {real['reproduction_100_force']['force_rms']:.3f} N (published about -12.15 N, "
                 "0.287 N).")
        for name in ("7", "100"):
            cv = real[f"cv_{name}"]
            L.append("")
            how = "leave one pose out" if name == "7" else f"{cv['folds']}-fold over poses"
            seeds = (f", networks: mean ± std over {cv['network_seeds_per_fold']} seeds per fold" if name == "100"
                     else "")
            L.append(f"{name} poses, {how}{seeds}: held-out residual RMS, base frame (N; N·m):")
            L.append("")
            L.append("| model | f_x | f_y | f_z | force | m_x | m_y | m_z | torque |")
            L.append("|---|---|---|---|---|---|---|---|---|")
            rows = sorted(cv["held_out"].items(), key=lambda kv: kv[1]["force_rms"])
            for k, v in rows:
                r = v["rms_base"]
                fs = f" ± {v['force_rms_std']:.3f}" if v["runs"] > 1 else ""
                ts = f" ± {v['torque_rms_std']:.4f}" if v["runs"] > 1 else ""
                L.append(f"| {k} | {r['f_x']:.3f} | {r['f_y']:.3f} | {r['f_z']:.3f} | {v['force_rms']:.3f}{fs} | "
                         f"{r['m_x']:.4f} | {r['m_y']:.4f} | {r['m_z']:.4f} | {v['torque_rms']:.4f}{ts} |")
    if res.get("plots"):
        L.append("")
        L.append("Plots: " + ", ".join(f"`{p}`" for p in res["plots"].values()))
    L.append("")
    L.append(f"Total {res['seconds']:.0f} s.")
    return "\n".join(L)


def write_results_section(res: dict[str, Any], command: str) -> None:
    """Write this benchmark's section of benchmarks/RESULTS.md."""
    from service.bench.results import write_results_section as write

    write(RESULTS_KEY, RESULTS_TITLE, render_markdown(res), command)


__all__ = ["ToolBenchConfig", "run_tool_bench", "real_data_bench", "regression_metrics", "render_markdown",
           "write_json", "write_results_section", "euler_jumps"]
