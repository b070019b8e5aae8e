"""`wrench bench psm`: seed 002 (Tables I-III) on the dVRK PSM twin.

Data (the `@realistic` psm effects, 1 kHz as seed 002 §IV, fixed seeds; nothing used for fitting is scored):
- training: free-motion `excitation` episodes (full: 42 x 10 s = 420,000 samples, seed 002 §III.A has about
  415,000), the last 20 % of the episodes for early stopping;
- Table I: a separate free-motion excitation recording (seed 002 §IV.A: "a test data set was collected separately
  from the training set"): NRMSE (RMSE / range of the measured torque, %) and relative error (||e|| / ||y||, %) of
  the joint torque (K_T·gear·I) per joint, per-joint networks (PM) vs the single network (SNN) vs the identified
  rigid-body + friction model;
- Table II: an excitation recording whose every episode carries pushes at the tool (up to 3 N, with free gaps):
  NRMSE of the Cartesian force (base axes; RMSE / range of the true force) over whole episodes, F = J^-T tau_ext;
- Table III: the `palpation` scenario (three phantoms, 241 / 493 / 824 N/m, 7 points each): per point, the slope of
  the estimated normal force against the tool height from forward kinematics, over the samples in contact (those
  where the phantom pushes, which a force sensor would also tell), beside the same slope of the true force (FT) and
  the true stiffness; target: within 10 %.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from service.physics.core import STANDARD_GRAVITY, Physics
from service.recordings import Recording
from service.robots import get_robot
from service.robots.robot import Robot
from service.sim.effects import parse_effects
from service.sim.scenarios import get_scenarios, no_progress

TRAIN_SEED, FREE_TEST_SEED, CONTACT_TEST_SEED, PALPATION_SEED = 0, 9101, 9102, 9103
#: Seed 002 Table I (NRMSE* and RelE+ in %, joints 1-6).
PAPER_TABLE_I = {
    "PM* (seed 002)": [4.37, 3.51, 4.99, 4.70, 6.28, 6.80],
    "[18]* (seed 002's ref.)": [5.92, 5.78, 18.84, 10.41, 16.84, 22.96],
    "SNN* (seed 002)": [13.88, 10.87, 14.64, 13.57, 19.92, 20.50],
    "PM+ (seed 002)": [18.40, 11.19, 13.95, 12.10, 21.23, 22.39],
    "[17]+": [22.07, 31.55, 29.55, 11.93, 35.10, 45.30],
    "[19]+": [9.30, 17.80, 19.10, 13.40, 23.90, 21.30],
}
#: Seed 002 Table II (NRMSE of Cartesian force, %, x y z).
PAPER_TABLE_II = {"PM* (seed 002)": [6.80, 9.86, 4.45], "[18]*": [8.26, 5.96, 6.10]}
#: Seed 002 Table III averages (N/m): PM, FT per phantom.
PAPER_TABLE_III = {"phantom-1": (246.68, 241.55), "phantom-2": (497.50, 497.58), "phantom-3": (745.67, 821.65)}
MODELS = ("joint-mlp", "single-mlp", "identified")
LABELS = {"joint-mlp": "PM (per-joint MLPs)", "single-mlp": "SNN (single MLP)", "identified": "identified RBD+friction",
          "gru": "GRU", "cnn-gru": "CNN-GRU"}


@dataclass
class PSMBenchConfig:
    quick: bool = False
    effects: str = "@realistic"
    train_episodes: int = 0  # 0: 42 full / 4 quick
    test_episodes: int = 0  # 0: 6 full / 2 quick (free and contact each)
    palpation_points: int = 0  # 0: 7 full (seed 002) / 3 quick
    epochs: int = 0  # 0: 40 full / 8 quick
    samples_per_epoch: int | None = None  # 0: all
    sequence: bool = False  # also train the GRU and CNN-GRU
    l2_grid: tuple[float, ...] = ()  # () = (1e-3, ..., 1e-7) full / (1e-5,) quick, chosen on validation
    seed: int = 0
    threads: int = 1
    out_dir: Path = Path("runs/bench-psm")
    log: Any = None
    tests: list[Any] = field(default_factory=list)  # the user's PSM recordings (--test: TestRecording), checked


def nrmse_pct(pred: np.ndarray, y: np.ndarray) -> np.ndarray:
    return 100.0 * np.sqrt(np.mean((pred - y) ** 2, axis=0)) / np.ptp(y, axis=0)


def rel_err_pct(pred: np.ndarray, y: np.ndarray) -> np.ndarray:
    return 100.0 * np.linalg.norm(pred - y, axis=0) / np.linalg.norm(y, axis=0)


def _excitation(robot: Robot, effects: str | list[Any], n: int, seed: int, contact: float,
                force_max: float | None = None) -> Recording:
    sc = get_scenarios()["excitation"]
    fx = parse_effects(effects, robot) if isinstance(effects, str) else list(effects)
    return sc.generate(robot, n, seed, fx, no_progress, contact_fraction=contact, force_max=force_max)


def force_base(robot: Robot, q: np.ndarray, wrench_flange: np.ndarray) -> np.ndarray:
    """Flange force in base axes (N): R_flange f (forces are the same at every point of the tool)."""
    R = Physics(robot).frame_pose(q, "flange")[:, :3, :3]
    return np.einsum("nij,nj->ni", R, wrench_flange[:, :3])


def tool_point_force(robot: Robot, q: np.ndarray, tau_ext: np.ndarray) -> np.ndarray:
    """Force [N, 3] (N, base axes) at the `tool` point that best explains tau_ext [N, n] (N·m; N for the insertion).

    Seed 002 eq. 5 estimates "the external force acting on the tool-tip": a point force f with no moment, so
    tau_ext = J_p^T f with J_p [3, n] the tool point's position Jacobian (base axes); least squares over the n
    joints, f = (J_p J_p^T)^-1 J_p tau_ext (3 unknowns from 6 equations, no damping). Unlike the 6-D wrench
    inverse, it does not divide by the wrist's small lever arms.
    """
    Jp = Physics(robot).jacobian(q, "tool", "base")[:, :3]
    A = np.einsum("nik,njk->nij", Jp, Jp)
    b = np.einsum("nik,nk->ni", Jp, tau_ext)
    return np.linalg.solve(A, b[..., None])[..., 0]


def stiffness_fits(robot: Robot, rec: Recording, force_est: np.ndarray) -> dict[str, Any]:
    """Per phantom and point: slope (N/m) of the normal force against indentation, estimated and true."""
    up = -STANDARD_GRAVITY / np.linalg.norm(STANDARD_GRAVITY)
    height = Physics(robot).frame_pose(rec.q, "tool")[:, :3, 3] @ up
    f_est = force_est @ up
    f_true = np.asarray(rec.extra["x_force"])
    contact = np.asarray(rec.extra["x_force"]) > 0
    phantom = np.asarray(rec.extra["x_phantom"])
    point = np.asarray(rec.extra["x_point"])
    stiff = np.asarray(rec.extra["x_stiffness"])
    out: dict[str, Any] = {}
    for ph in np.unique(phantom[phantom > 0]):
        rows_ph = phantom == ph
        k_true = float(stiff[rows_ph][0])
        pts = []
        for p in np.unique(point[rows_ph & (point > 0)]):
            sel = rows_ph & (point == p) & contact
            if sel.sum() < 10:
                continue
            A = np.stack([-height[sel], np.ones(int(sel.sum()))], axis=1)
            k_pm = float(np.linalg.lstsq(A, f_est[sel], rcond=None)[0][0])
            k_ft = float(np.linalg.lstsq(A, f_true[sel], rcond=None)[0][0])
            pts.append({"point": int(p), "pm": k_pm, "ft": k_ft, "samples": int(sel.sum())})
        pm = [x["pm"] for x in pts]
        out[f"phantom-{int(ph)}"] = {"true": k_true, "points": pts, "avg_pm": float(np.mean(pm)),
                                     "avg_ft": float(np.mean([x["ft"] for x in pts])),
                                     "avg_rel_err_pct": 100.0 * abs(np.mean(pm) - k_true) / k_true,
                                     "max_point_rel_err_pct": float(np.max(np.abs(np.array(pm) - k_true)) / k_true
                                                                    * 100.0)}
    return out


#: Effects whose torque a memoryless model of the measured q, qd can at best predict on average: the cable
#: backlash / Dahl hysteresis of the instrument (its torque depends on the path history since the last reversal).
HISTORY_EFFECTS = ("backlash",)


def _zero_phantoms() -> Any:
    """The palpation setup with the phantoms made of air (stiffness 0): the same geometry and random draws."""
    from dataclasses import replace

    from service.sim.scenarios.moving import PalpationSetup, Phantom

    setup = PalpationSetup()
    return replace(setup, phantoms=tuple(Phantom(p.name, 0.0) for p in setup.phantoms))


def psm_recording(robot: Robot, kind: str, effects: str | list[Any], n: int, seed: int,
                  contact: bool = True) -> Recording:
    """One of the bench's recordings: kind "free" / "contact" (excitation, pushes in every episode) / "palpation".

    contact=False re-runs the same protocol (same motion, same random draws) with the contact force made zero:
    the pushes at 0 N, the phantoms at 0 N/m.
    """
    fx = parse_effects(effects, robot) if isinstance(effects, str) else list(effects)
    if kind == "free":
        return _excitation(robot, fx, n, seed, 0.0)
    if kind == "contact":
        return _excitation(robot, fx, n, seed, 1.0, force_max=None if contact else 0.0)
    if kind == "palpation":
        kw = {} if contact else {"setup": _zero_phantoms()}
        return get_scenarios()["palpation"].generate(robot, n, seed, fx, no_progress, **kw)
    raise ValueError(f"psm_recording: kind must be free, contact or palpation, got {kind!r}")


def _regenerate(robot: Robot, rec: Recording, kind: str, effects: list[Any], n: int, seed: int,
                contact: bool) -> Recording:
    out = psm_recording(robot, kind, effects, n, seed, contact)
    if out.n_samples != rec.n_samples or not np.allclose(out.t, rec.t):
        raise RuntimeError(f"psm diagnosis: the re-run {kind} recording does not match the original")
    return out


def psm_diagnosis(robot: Robot, effects: str, free_pred: dict[str, np.ndarray], recs: dict[str, Recording],
                  args: dict[str, tuple[int, int]], mapping: Any) -> dict[str, Any]:
    """Where the PSM bench's error comes from (issue 8), measured by re-running the twin without what q, qd miss.

    recs: the bench's "free", "contact" and "palpation" recordings; args[kind] = (n, seed) that made them.
    free_pred: each model's predicted joint torque [N, n] on recs["free"] (N·m; N for the insertion).
    Variants (the same motion and noise samples, `split_effects`):
    - "smooth": without the unpredictable effects (ripple, commutation, noise, quantisation: `UNPREDICTABLE_EFFECTS`)
      and without the contact force: the torque a perfect memoryless model of the measured q, qd could predict;
    - "smooth-no-backlash": also without the cable backlash / hysteresis (`HISTORY_EFFECTS`);
    - "ideal": every effect (the same noise samples) without the contact force.
    Table I (free test recording), per joint, as % of the measured torque's range (NRMSE* of Table I):
    floor = RMS(measured - smooth) / range, the same with the backlash removed too, the inertial torque
    RMS(M(q) q̈) / range (what q, qd alone do not fix; an upper bound: a net may learn its mean given q, qd), and each
    model's NRMSE against the measured (Table I) and against the smooth torque.
    Table II / III: tau_ext through the bench's mapping (`mapping`: the estimators' damped J^-T at the measured q,
    F = J^-T tau_ext, base axes): "mapping" = the true J^T F (the mapping alone); tau_variant - tau_measured:
    "ideal" = the mapping and what the contact load changes beyond J^T F
    (tendon stretch, backlash under load), "smooth" = a perfect free-motion model of q, qd (mapping + floor);
    Table II also through `tool_point_force` (the 3-D tool-tip force by least squares, rows "..., tool-point force").
    Diagnosis only: nothing here is fitted.
    """
    from service.bench.heavy import UNPREDICTABLE_EFFECTS, split_effects
    from service.estimators.residual import damped_wrench
    from service.learning.train_residual import measured

    every, smooth_fx, removed = split_effects(robot, effects)
    _, smooth_nb, removed_nb = split_effects(robot, effects, UNPREDICTABLE_EFFECTS + HISTORY_EFFECTS)
    variants = {"ideal": every, "smooth": smooth_fx, "smooth-no-backlash": smooth_nb}
    free = recs["free"]
    y = measured(robot, free, "tau")
    rng_y = np.ptp(y, axis=0)

    def pct(e: np.ndarray) -> list[float]:
        return (100.0 * np.sqrt(np.mean(e**2, axis=0)) / rng_y).tolist()

    ys = measured(robot, _regenerate(robot, free, "free", smooth_fx, *args["free"], True), "tau")
    ysn = measured(robot, _regenerate(robot, free, "free", smooth_nb, *args["free"], True), "tau")
    phys = Physics(robot)
    inertial = (phys.rnea(free.q, free.qd, free.qdd, free.gravity)
                - phys.rnea(free.q, free.qd, np.zeros_like(free.qdd), free.gravity))
    table1 = {"floor_nrmse_pct": pct(y - ys), "floor_with_backlash_nrmse_pct": pct(y - ysn),
              "inertial_nrmse_pct": pct(inertial),
              "models": {name: {"vs_measured": pct(p - y), "vs_smooth": pct(p - ys)} for name, p in free_pred.items()}}

    def forces(kind: str) -> tuple[Recording, dict[str, np.ndarray]]:
        rec = recs[kind]
        tau_meas = measured(robot, rec, "tau")
        J = mapping.jacobian(rec.q)
        from service.learning.train_residual import true_tau_ext

        tau = {"mapping": true_tau_ext(robot, rec)}
        for label in ("ideal", "smooth"):
            alt = _regenerate(robot, rec, kind, variants[label], *args[kind], False)
            tau[label] = measured(robot, alt, "tau") - tau_meas
        out = {}
        for label, t in tau.items():
            F, _, _, _ = damped_wrench(J, t, mapping.damping, mapping.singular_ratio, mapping.length_m)
            out[label] = force_base(robot, rec.q, F)
            if kind == "contact":
                out[f"{label}, tool-point force"] = tool_point_force(robot, rec.q, t)
        return rec, out

    contact, f_var = forces("contact")
    assert contact.wrench is not None
    f_true = force_base(robot, contact.q, contact.wrench)
    table2 = {label: {"nrmse_pct": nrmse_pct(f, f_true).tolist(),
                      "rmse_n": np.sqrt(np.mean((f - f_true) ** 2, axis=0)).tolist()} for label, f in f_var.items()}
    palp, f_palp = forces("palpation")
    up = -STANDARD_GRAVITY / np.linalg.norm(STANDARD_GRAVITY)
    f_normal = np.asarray(palp.extra["x_force"])
    phantom = np.asarray(palp.extra["x_phantom"])
    touching = f_normal > 0
    table3: dict[str, Any] = {}
    for label, f in f_palp.items():
        fits = stiffness_fits(robot, palp, f)
        for ph, d in fits.items():
            sel = touching & (phantom == int(ph.split("-")[1]))
            err = f[sel] @ up - f_normal[sel]
            table3.setdefault(ph, {})[label] = {
                "avg_k": d["avg_pm"], "avg_rel_err_pct": d["avg_rel_err_pct"],
                "max_point_rel_err_pct": d["max_point_rel_err_pct"],
                "normal_force_rmse_n": float(np.sqrt(np.mean(err**2))), "normal_force_bias_n": float(np.mean(err)),
                "mean_true_force_n": float(np.mean(f_normal[sel]))}
    return {"removed_effects": removed, "removed_with_backlash": removed_nb, "table_I": table1, "table_II": table2,
            "table_III": table3}


def run_psm_bench(cfg: PSMBenchConfig) -> dict[str, Any]:
    from service.estimators.residual import ResidualEstimator, build_features
    from service.learning.train_residual import (
        TrainConfig,
        fit_identified,
        identified_estimator,
        measured,
        run_by_episode,
        train_free_motion,
    )

    log = cfg.log or (lambda s: None)
    q = cfg.quick
    n_train = cfg.train_episodes or (4 if q else 42)
    n_test = cfg.test_episodes or (2 if q else 6)
    n_points = cfg.palpation_points or (3 if q else 7)
    epochs = cfg.epochs or (8 if q else 40)
    t0 = time.time()
    robot = get_robot("psm")
    log(f"simulating {n_train} training episodes and the test recordings")
    train = _excitation(robot, cfg.effects, n_train, cfg.seed + TRAIN_SEED, 0.0)
    args = {"free": (n_test, cfg.seed + FREE_TEST_SEED), "contact": (n_test, cfg.seed + CONTACT_TEST_SEED),
            "palpation": (n_points, cfg.seed + PALPATION_SEED)}
    recs = {kind: psm_recording(robot, kind, cfg.effects, *a) for kind, a in args.items()}
    free, contact, palp = recs["free"], recs["contact"], recs["palpation"]
    l2_grid = cfg.l2_grid or ((1e-5,) if q else (1e-3, 1e-4, 1e-5, 1e-6, 1e-7))
    tcfg = TrainConfig(epochs=epochs, seed=cfg.seed, threads=cfg.threads, samples_per_epoch=cfg.samples_per_epoch)
    kinds = list(MODELS[:2]) + (["gru", "cnn-gru"] if cfg.sequence else [])
    ests: dict[str, ResidualEstimator] = {}
    info: dict[str, Any] = {}
    for kind in kinds:
        log(f"training {kind} ({epochs} epochs)")
        kcfg = tcfg if kind in ("joint-mlp", "single-mlp") else TrainConfig(
            epochs=epochs, seed=cfg.seed, threads=cfg.threads, samples_per_epoch=cfg.samples_per_epoch or 50_000)
        net = train_free_motion(robot, train, kind, target="tau", channels=["q", "qd"], cfg=kcfg, l2_grid=l2_grid,
                                log=(lambda s: log("  " + s)) if cfg.log else None)
        diff = net.verify_onnx(build_features(net.channels, train.q, train.qd, None), train.episode)
        info[kind] = {k: v for k, v in net.history.items() if k != "curve"} | {"onnx_max_abs_diff": diff}
        ests[kind] = ResidualEstimator(robot, net.predictor(), target="tau", name=kind)
    log("identifying the rigid-body + friction model")
    ident = fit_identified(robot, train)
    ests["identified"] = identified_estimator(robot, ident, train)
    names = list(ests)

    log("Table I: free-motion joint torques")
    y_free = measured(robot, free, "tau")
    table1: dict[str, dict[str, list[float]]] = {}
    pred_free = {}
    for name, est in ests.items():
        out = run_by_episode(est, free, robot)
        assert out.tau_ext is not None
        pred = y_free + out.tau_ext  # tau_ext = tau_pred - tau_meas
        pred_free[name] = pred
        table1[name] = {"nrmse_pct": nrmse_pct(pred, y_free).tolist(),
                        "rel_err_pct": rel_err_pct(pred, y_free).tolist()}

    log("Table II: Cartesian force in contact")
    assert contact.wrench is not None
    f_true = force_base(robot, contact.q, contact.wrench)
    table2, f_est_contact = {}, {}
    for name, est in ests.items():
        out = run_by_episode(est, contact, robot)
        f_est = force_base(robot, contact.q, out.wrench)
        f_est_contact[name] = f_est
        assert out.tau_ext is not None
        f_tip = tool_point_force(robot, contact.q, out.tau_ext)
        table2[name] = {"nrmse_pct": nrmse_pct(f_est, f_true).tolist(),
                        "rmse_n": np.sqrt(np.mean((f_est - f_true) ** 2, axis=0)).tolist(),
                        "near_singular_samples": int(np.sum(out.flags & 1)),
                        "tool_point_nrmse_pct": nrmse_pct(f_tip, f_true).tolist(),
                        "tool_point_rmse_n": np.sqrt(np.mean((f_tip - f_true) ** 2, axis=0)).tolist()}

    test_sets = psm_test_sets(robot, ests, table1, table2, cfg.tests)
    log("Table III: palpation stiffness")
    table3 = {}
    f_est_palp = {}
    for name, est in ests.items():
        out = run_by_episode(est, palp, robot)
        f_est_palp[name] = force_base(robot, palp.q, out.wrench)
        table3[name] = stiffness_fits(robot, palp, f_est_palp[name])
    log("diagnosis: the twin re-run without what q, qd cannot predict")
    diagnosis = psm_diagnosis(robot, cfg.effects, pred_free, recs, args, ests["identified"])
    cfg.out_dir.mkdir(parents=True, exist_ok=True)
    plots = plot_psm(robot, free, y_free, pred_free, contact, f_true, f_est_contact, palp, f_est_palp, cfg.out_dir)
    return {
        "config": {"quick": q, "effects": cfg.effects, "train_episodes": n_train, "train_samples": train.n_samples,
                   "test_episodes": n_test, "free_test_samples": free.n_samples,
                   "contact_test_samples": contact.n_samples, "palpation_points_per_phantom": n_points,
                   "palpation_samples": palp.n_samples, "epochs": epochs, "l2_grid": list(l2_grid),
                   "seeds": {"train": cfg.seed + TRAIN_SEED, "free": cfg.seed + FREE_TEST_SEED,
                             "contact": cfg.seed + CONTACT_TEST_SEED, "palpation": cfg.seed + PALPATION_SEED}},
        "models": names, "table_I": table1, "table_II": table2, "table_III": table3, "diagnosis": diagnosis,
        "training": info,
        "identified": {"fc": ident.fc.tolist(), "fv": ident.fv.tolist()},
        "paper": {"table_I": PAPER_TABLE_I, "table_II": PAPER_TABLE_II, "table_III": PAPER_TABLE_III},
        "plots": plots, "seconds": time.time() - t0, "test_sets": test_sets,
    }


PSM_TEST_SET_COLUMNS = ("test set", "model", "samples", "torque NRMSE %", "force NRMSE %", "out of range",
                        "channels out")


def psm_test_sets(robot: Robot, ests: dict[str, Any], table1: dict[str, Any], table2: dict[str, Any],
                  tests: list[Any]) -> dict[str, dict[str, dict[str, Any]]]:
    """The built-in free / contact sets (Tables I, II) and the user's recordings with the same two metrics.

    A user recording: joint-torque NRMSE* on its rows without contact (no wrench column, or a zero wrench) and the
    base-axes force NRMSE over every row where the true wrench is recorded (Table II scores its contact episodes
    with their free gaps the same way).
    """
    from service.bench.user_tests import out_of_range_channels, out_of_range_share
    from service.learning.train_residual import measured, run_by_episode

    sets: dict[str, dict[str, dict[str, Any]]] = {"free (Table I)": {}, "contact (Table II)": {}}
    for name in ests:
        sets["free (Table I)"][name] = {"torque_nrmse_pct": float(np.mean(table1[name]["nrmse_pct"]))}
        sets["contact (Table II)"][name] = {"force_nrmse_pct": float(np.mean(table2[name]["nrmse_pct"]))}
    for t in tests:
        rec = t.recording
        y = measured(robot, rec, "tau")
        free = (np.ones(rec.n_samples, dtype=bool) if rec.wrench is None
                else ~np.any(np.asarray(rec.wrench) != 0, axis=1))
        sets[t.label] = {}
        for name, est in ests.items():
            out = run_by_episode(est, rec, robot)
            assert out.tau_ext is not None
            e: dict[str, Any] = {"samples": int(rec.n_samples),
                                 "out_of_range": out_of_range_share(out),
                                 "out_of_range_channels": out_of_range_channels(out)}
            if free.sum() > 1:
                e["torque_nrmse_pct"] = float(np.mean(nrmse_pct((y + out.tau_ext)[free], y[free])))
            if rec.wrench is not None and not free.all():
                f_true = force_base(robot, rec.q, rec.wrench)
                e["force_nrmse_pct"] = float(np.mean(nrmse_pct(force_base(robot, rec.q, out.wrench), f_true)))
            sets[t.label][name] = e
    return sets


def psm_test_set_rows(sets: dict[str, dict[str, dict[str, Any]]]) -> list[list[str]]:
    from service.bench.user_tests import share_cell

    def cell(e: dict[str, Any], key: str, fmt: str = "{:.2f}") -> str:
        return fmt.format(e[key]) if key in e else ""

    return [[set_name, LABELS.get(name, name), cell(e, "samples", "{}"), cell(e, "torque_nrmse_pct"),
             cell(e, "force_nrmse_pct"), share_cell(e.get("out_of_range")), e.get("out_of_range_channels", "")]
            for set_name, models in sets.items() for name, e in models.items()]


def plot_psm(robot: Robot, free: Recording, y_free: np.ndarray, pred_free: dict[str, np.ndarray],
             contact: Recording, f_true: np.ndarray, f_est: dict[str, np.ndarray], palp: Recording,
             f_palp: dict[str, np.ndarray], out_dir: Path) -> list[str]:
    """Seed 002 Fig. 7 (joint torque identification), Fig. 9 (force estimation) and Fig. 11 (stiffness)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    ep0 = free.episode == free.episode[0]
    t = free.t[ep0] - free.t[ep0][0]
    fig, axes = plt.subplots(3, 2, figsize=(12, 9), sharex=True)
    for j, ax in enumerate(axes.T.reshape(-1)):
        ax.plot(t, y_free[ep0, j], color="tab:red", lw=1.2, label="measured")
        for name, p in pred_free.items():
            ax.plot(t, p[ep0, j], lw=0.8, label=LABELS.get(name, name))
        ax.set_title(f"joint {j + 1} ({robot.torque_units[j]})")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("PSM twin: free-motion joint torque, measured vs predicted (seed 002 Fig. 7)")
    fig.tight_layout()
    p = out_dir / "psm_fig7_joint_torques.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(str(p))

    ep0 = contact.episode == contact.episode[0]
    t = contact.t[ep0] - contact.t[ep0][0]
    fig, axes = plt.subplots(3, 1, figsize=(11, 8), sharex=True)
    for a, ax in enumerate(axes):
        ax.plot(t, f_true[ep0, a], color="tab:red", lw=1.5, label="true (F/T)")
        for name, f in f_est.items():
            ax.plot(t, f[ep0, a], lw=0.8, label=LABELS.get(name, name))
        ax.set_ylabel(f"F_{'xyz'[a]} (N)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle("PSM twin: Cartesian force in contact, base axes (seed 002 Fig. 9)")
    fig.tight_layout()
    p = out_dir / "psm_fig9_force.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(str(p))

    up = -STANDARD_GRAVITY / np.linalg.norm(STANDARD_GRAVITY)
    height = Physics(robot).frame_pose(palp.q, "tool")[:, :3, 3] @ up
    phantom = np.asarray(palp.extra["x_phantom"])
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    pm = f_palp.get("joint-mlp", next(iter(f_palp.values())))
    for k, ax in enumerate(axes):
        sel = (phantom == k + 1) & (np.asarray(palp.extra["x_force"]) > 0)
        ax.plot(-height[sel] * 1e3, pm[sel] @ up, ".", ms=1, label="PM estimate")
        ax.plot(-height[sel] * 1e3, np.asarray(palp.extra["x_force"])[sel], ".", ms=1, label="true (F/T)")
        ax.set_xlabel("tool position below the RCM along the surface normal (mm, encoders)")
        ax.set_ylabel("normal force (N)")
        ax.set_title(f"phantom {k + 1}, {palp.extra['x_stiffness'][phantom == k + 1][0]:g} N/m")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, markerscale=8)
    fig.suptitle("PSM twin: palpation force vs position (seed 002 Fig. 11)")
    fig.tight_layout()
    p = out_dir / "psm_fig11_stiffness.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(str(p))
    return paths


def render_markdown(res: dict[str, Any]) -> str:
    c = res["config"]
    L = [f"PSM twin (`{c['effects']}`), 1 kHz; training {c['train_episodes']} free excitation episodes "
         f"({c['train_samples']} samples; seed 002: ~415,000), {c['epochs']} epochs, L2 chosen on validation "
         f"from {c['l2_grid']} (chosen: " + ", ".join(f"{k} {v.get('l2_per_joint', v.get('l2', '-'))}"
                                 for k, v in res['training'].items())
         + "); test "
         f"recordings: free {c['free_test_samples']}, contact {c['contact_test_samples']}, palpation "
         f"{c['palpation_samples']} samples ({c['palpation_points_per_phantom']} points per phantom). Seeds "
         f"{c['seeds']}.", ""]
    L += ["**Table I** — free-motion joint torque error per joint (%): NRMSE* = RMSE / range, RelE+ = ||e|| / ||y||",
          "", "| method | τ1 | τ2 | f3 | τ4 | τ5 | τ6 | mean |", "|---|---|---|---|---|---|---|---|"]
    for name, v in res["table_I"].items():
        row = v["nrmse_pct"]
        L.append(f"| {LABELS.get(name, name)} NRMSE* (ours) | " + " | ".join(f"{x:.2f}" for x in row) +
                 f" | {np.mean(row):.2f} |")
    for name, v in res["table_I"].items():
        row = v["rel_err_pct"]
        L.append(f"| {LABELS.get(name, name)} RelE+ (ours) | " + " | ".join(f"{x:.2f}" for x in row) +
                 f" | {np.mean(row):.2f} |")
    for name, row in PAPER_TABLE_I.items():
        L.append(f"| {name} | " + " | ".join(f"{x:.2f}" for x in row) + f" | {np.mean(row):.2f} |")
    pm, snn = res["table_I"].get("joint-mlp"), res["table_I"].get("single-mlp")
    if pm and snn:
        gap = np.mean(snn["nrmse_pct"]) - np.mean(pm["nrmse_pct"])
        L += ["", f"Per-joint vs single network gap (mean NRMSE*, SNN - PM): ours {gap:.2f} points, seed 002 "
                  f"{np.mean(PAPER_TABLE_I['SNN* (seed 002)']) - np.mean(PAPER_TABLE_I['PM* (seed 002)']):.2f} "
                  "points."]
    L += ["", "**Table II** — Cartesian force NRMSE (%) over the contact episodes (pushes and free gaps), base axes: "
              "the estimators' damped 6-D J^-T (flange wrench) and, below, the 3-D force at the tool point by least "
              "squares on the same tau_ext (`tool_point_force`, seed 002 eq. 5's tool-tip force)",
          "", "| method | F_x | F_y | F_z | RMSE (N) |", "|---|---|---|---|---|"]
    for name, v in res["table_II"].items():
        L.append(f"| {LABELS.get(name, name)} (ours) | " + " | ".join(f"{x:.2f}" for x in v["nrmse_pct"]) +
                 " | " + ", ".join(f"{x:.3f}" for x in v["rmse_n"]) + " |")
    for name, v in res["table_II"].items():
        if "tool_point_nrmse_pct" in v:
            L.append(f"| {LABELS.get(name, name)}, tool-point force (ours) | " +
                     " | ".join(f"{x:.2f}" for x in v["tool_point_nrmse_pct"]) + " | " +
                     ", ".join(f"{x:.3f}" for x in v["tool_point_rmse_n"]) + " |")
    for name, row in PAPER_TABLE_II.items():
        L.append(f"| {name} | " + " | ".join(f"{x:.2f}" for x in row) + " | |")
    L += ["", "**Table III** — palpation stiffness (N/m): average over the points, estimated (per method) and from "
              "the true force (FT), against the phantom's stiffness; seed 002's PM / FT averages beside", "",
          "| phantom | true k | FT (ours) | " + " | ".join(LABELS.get(n, n) for n in res["table_III"]) +
          " | seed 002 PM / FT |", "|---|---|---|" + "---|" * len(res["table_III"]) + "---|"]
    first = next(iter(res["table_III"].values()))
    for ph in first:
        cells = []
        for name in res["table_III"]:
            d = res["table_III"][name][ph]
            cells.append(f"{d['avg_pm']:.1f} ({d['avg_rel_err_pct']:.1f} %; worst point "
                         f"{d['max_point_rel_err_pct']:.0f} %)")
        pp = PAPER_TABLE_III.get(ph, ("", ""))
        L.append(f"| {ph} | {first[ph]['true']:g} | {first[ph]['avg_ft']:.1f} | " + " | ".join(cells) +
                 f" | {pp[0]} / {pp[1]} |")
    if "diagnosis" in res:
        L += _diagnosis_markdown(res)
    if len(res.get("test_sets", {})) > 2:  # the user's recordings (--test) beside the free and contact sets
        from service.bench.user_tests import markdown_test_sets

        L += ["", markdown_test_sets(
            "**Test sets** — mean over the joints of the joint-torque NRMSE* (%, Table I's metric, on the rows "
            "without contact) and mean over x, y, z of the base-axes force NRMSE (%, Table II's, where the true "
            "wrench is recorded); share of samples outside the networks' training envelope",
            PSM_TEST_SET_COLUMNS, psm_test_set_rows(res["test_sets"]))]
    L += ["", "Plots (seed 002 Figs. 7, 9, 11): " + ", ".join(f"`{p}`" for p in res["plots"])]
    return "\n".join(L)


def _diagnosis_markdown(res: dict[str, Any]) -> list[str]:
    d = res["diagnosis"]
    t1 = d["table_I"]
    L = ["", "**Diagnosis** (`psm_diagnosis`: the twin re-run on the same protocols and seeds; removed for the "
         f"\"smooth\" torque: {', '.join(d['removed_effects'])}; nothing here is fitted). Table I per joint, % of the "
         "measured torque's range:", "", "| | τ1 | τ2 | f3 | τ4 | τ5 | τ6 | mean |",
         "|---|---|---|---|---|---|---|---|"]

    def row(label: str, v: list[float]) -> str:
        return f"| {label} | " + " | ".join(f"{x:.2f}" for x in v) + f" | {np.mean(v):.2f} |"

    L.append(row("floor: measured vs smooth (what no q, qd model predicts)", t1["floor_nrmse_pct"]))
    L.append(row("the same with the cable backlash / hysteresis removed too", t1["floor_with_backlash_nrmse_pct"]))
    L.append(row("inertial torque M(q)q̈ (q, qd only: not an input; upper bound)", t1["inertial_nrmse_pct"]))
    for name, v in t1["models"].items():
        L.append(row(f"{LABELS.get(name, name)} vs measured (Table I)", v["vs_measured"]))
        L.append(row(f"{LABELS.get(name, name)} vs smooth (its own error)", v["vs_smooth"]))
    L += ["", "Force a perfect free-motion model would give through the same damped J^-T: \"mapping\" = the true "
              "J^T F (the mapping alone); tau_ext = tau_variant - tau_measured: \"ideal\" = the twin's own "
              "free-motion torque with the same noise samples (mapping + "
              "what the contact load changes beyond J^T F), \"smooth\" = a perfect model of q, qd (mapping + floor).",
          "", "| Table II | F_x | F_y | F_z | RMSE (N) |", "|---|---|---|---|---|"]
    for label, v in d["table_II"].items():
        L.append(f"| {label} | " + " | ".join(f"{x:.2f}" for x in v["nrmse_pct"]) + " | " +
                 ", ".join(f"{x:.3f}" for x in v["rmse_n"]) + " |")
    L += ["", "| Table III | mapping: k (error) | ideal: k (error) | smooth: k (error) | smooth: normal-force "
              "RMSE / bias / mean true force in contact (N) |", "|---|---|---|---|---|"]
    for ph, v in d["table_III"].items():
        mp, i, sm = v["mapping"], v["ideal"], v["smooth"]
        L.append(f"| {ph} | {mp['avg_k']:.1f} ({mp['avg_rel_err_pct']:.1f} %) | {i['avg_k']:.1f} "
                 f"({i['avg_rel_err_pct']:.1f} %) | {sm['avg_k']:.1f} "
                 f"({sm['avg_rel_err_pct']:.1f} %) | {sm['normal_force_rmse_n']:.3f} / "
                 f"{sm['normal_force_bias_n']:+.3f} / {sm['mean_true_force_n']:.3f} |")
    return L


def write_json(res: dict[str, Any], path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(res, indent=2, default=float))
