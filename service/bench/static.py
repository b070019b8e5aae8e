"""`wrench bench static`: seed 000's result tables, measured on the digital twin.

Data (all generated here with fixed seeds, never used in training):
- evaluation: `unlevelled-base` on iiwa7 (seed 000 Table 2 orientations) with the `realistic` effect set;
- transfer: `calibration-weights` on iiwa14, level base only (g -> z-), seed 000 §2.3.4, gravity refitted on its
  unloaded rows, the networks not retrained.
Estimators: PFEM (pinv(J^T), seed 000 eq. 4), DLS, NN_sim and NN_retrain (static-dnn bundles).
Tables: median absolute error per axis and % reduction vs PFEM; force RMSE by reach bin and > 10 N outliers (seed
000 Fig. 6B); gravity-model error per joint (Fig. 4); interval coverage per axis; single-sample ONNX latency.
User recordings (`--test REC`, iiwa7 with tau and the true wrench) are scored by the same estimators on their loaded
rows (x_loaded = 1 where the column exists, else every row) and listed beside the unlevelled-base set, with the
share of samples outside the networks' training envelope and the channels that leave it.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from service.bench.user_tests import (
    TEST_SET_COLUMN,
    TestRecording,
    out_of_range_channels,
    out_of_range_share,
    share_cell,
)
from service.estimators.base import Estimator, JointInputs
from service.estimators.gravity import NominalGravity, PointMassGravity, RegressorGravity
from service.estimators.jacobian import JacobianEstimator
from service.physics.core import Physics
from service.recordings import Recording
from service.robots import get_robot
from service.robots.robot import Robot
from service.sim.effects import parse_effects
from service.sim.scenarios import get_scenarios, no_progress

AXES = ("f_x", "f_y", "f_z", "m_x", "m_y", "m_z")
REACH_BINS_MM = (0, 300, 400, 500, 600, 700, 760, 800)
OUTLIER_N = 10.0
EVAL_SEED = 9000  # generation seeds of the evaluation sets: distinct from every training seed
TRANSFER_SEED = 9100


@dataclass
class StaticBenchConfig:
    quick: bool = False
    effects: str = "@realistic"
    eval_poses_per_orientation: int = 0  # 0 = Table 2 counts (full) / 150 (quick)
    transfer_poses_per_mass: int = 500  # seed 000 §2.3.4: 500 per calibration weight
    gravity_fit_poses: int = 500  # seed 000 §2.4: N = 500 from the six base orientations
    out_dir: Path = Path("runs/bench-static")
    nn: dict[str, Estimator] = field(default_factory=dict)
    tests: list[TestRecording] = field(default_factory=list)  # the user's recordings (--test), checked already


def _loaded(rec: Recording) -> np.ndarray:
    return rec.extra["x_loaded"] == 1


def fit_point_mass_gravity(robot: Robot, effects: str, n_poses: int, seed: int) -> PointMassGravity:
    """Seed 000 §2.4: fit w on n unloaded poses taken equally from the six base orientations (Table 1)."""
    sc = get_scenarios()["calibration-weights"]
    per = max(1, int(np.ceil(n_poses / (6 * 11))))
    rec = sc.generate(robot, per, seed, parse_effects(effects, robot), no_progress)
    unloaded = ~_loaded(rec)
    model = PointMassGravity(robot)
    model.fit(rec.q[unloaded], rec.tau[unloaded], rec.gravity[unloaded])  # type: ignore[index]
    return model


def fit_regressor_gravity(robot: Robot, effects: str, n_poses: int, seed: int) -> RegressorGravity:
    sc = get_scenarios()["calibration-weights"]
    per = max(1, int(np.ceil(n_poses / (6 * 11))))
    rec = sc.generate(robot, per, seed, parse_effects(effects, robot), no_progress)
    unloaded = ~_loaded(rec)
    model = RegressorGravity(robot)
    model.fit(rec.q[unloaded], rec.tau[unloaded], rec.gravity[unloaded])  # type: ignore[index]
    return model


def median_abs_error(err: np.ndarray) -> np.ndarray:
    return np.median(np.abs(err), axis=0)


def reach_table(reach_mm: np.ndarray, force_err: np.ndarray) -> list[dict[str, Any]]:
    """Force-error RMSE (N) and > 10 N outliers per reach bin (seed 000 Fig. 6B)."""
    norm = np.linalg.norm(force_err, axis=1)
    rows = []
    for lo, hi in zip(REACH_BINS_MM[:-1], REACH_BINS_MM[1:], strict=True):
        m = (reach_mm >= lo) & (reach_mm < hi)
        if not m.any():
            continue
        rows.append({"bin_mm": [lo, hi], "n": int(m.sum()), "rmse_N": float(np.sqrt(np.mean(norm[m] ** 2))),
                     "outliers": int(np.sum(norm[m] > OUTLIER_N)),
                     "max_N": float(norm[m].max())})
    return rows


def _estimate_all(estimators: dict[str, Estimator], inputs: JointInputs) -> dict[str, Any]:
    return {name: est.estimate(inputs) for name, est in estimators.items()}


def onnx_latency_us(model_path: Path | None, n_inputs: int, hidden: list[int], repeats: int = 2000) -> float:
    """Median single-sample ONNX Runtime latency (1 thread) of a ReLU MLP: a bundle's file or a random one."""
    import onnxruntime as ort

    if model_path is None:
        model_bytes = random_mlp_onnx(n_inputs, hidden, 6)
    else:
        model_bytes = Path(model_path).read_bytes()
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    sess = ort.InferenceSession(model_bytes, opts, providers=["CPUExecutionProvider"])
    name = sess.get_inputs()[0].name
    x = np.random.default_rng(0).normal(size=(1, n_inputs)).astype(np.float32)
    for _ in range(50):
        sess.run(None, {name: x})
    times = np.empty(repeats)
    for i in range(repeats):
        t0 = time.perf_counter()
        sess.run(None, {name: x})
        times[i] = time.perf_counter() - t0
    return float(np.median(times) * 1e6)


def random_mlp_onnx(n_in: int, hidden: list[int], n_out: int) -> bytes:
    """A ReLU MLP with random weights as ONNX bytes (built with onnx.helper: timing only, no training)."""
    from onnx import TensorProto, helper, numpy_helper

    rng = np.random.default_rng(0)
    nodes, inits = [], []
    prev, width = "x", n_in
    for k, h in enumerate([*hidden, n_out]):
        w = numpy_helper.from_array((rng.normal(size=(width, h)) / np.sqrt(width)).astype(np.float32), f"W{k}")
        b = numpy_helper.from_array(np.zeros(h, dtype=np.float32), f"b{k}")
        inits += [w, b]
        nodes.append(helper.make_node("Gemm", [prev, f"W{k}", f"b{k}"], [f"h{k}"]))
        prev = f"h{k}"
        if k < len(hidden):
            nodes.append(helper.make_node("Relu", [prev], [f"r{k}"]))
            prev = f"r{k}"
        width = h
    graph = helper.make_graph(nodes, "mlp", [helper.make_tensor_value_info("x", TensorProto.FLOAT, [None, n_in])],
                              [helper.make_tensor_value_info(prev, TensorProto.FLOAT, [None, n_out])], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    return bytes(model.SerializeToString())


def run_static_bench(cfg: StaticBenchConfig) -> dict[str, Any]:
    """Generate the evaluation sets, run every estimator, return the result tables (JSON-serialisable)."""
    iiwa7, iiwa14 = get_robot("iiwa7"), get_robot("iiwa14")
    sc = get_scenarios()
    n_eval = cfg.eval_poses_per_orientation or (150 if cfg.quick else 0)
    eval_rec = sc["unlevelled-base"].generate(iiwa7, n_eval, EVAL_SEED, parse_effects(cfg.effects, iiwa7),
                                             no_progress)
    loaded = _loaded(eval_rec)
    results: dict[str, Any] = {"config": {"quick": cfg.quick, "effects": cfg.effects, "eval_seed": EVAL_SEED,
                                          "eval_samples": int(loaded.sum())}}

    # --- gravity models (seed 000 Fig. 4) on the unloaded rows of the unlevelled set ---------------------------
    fit_n = 200 if cfg.quick else cfg.gravity_fit_poses
    point = fit_point_mass_gravity(iiwa7, cfg.effects, fit_n, seed=EVAL_SEED + 1)
    regressor = fit_regressor_gravity(iiwa7, cfg.effects, fit_n, seed=EVAL_SEED + 2)
    gravity_models = {"nominal": NominalGravity(iiwa7), "point_masses": point, "regressor": regressor}
    un = ~loaded
    tau_un = eval_rec.tau[un]  # type: ignore[index]
    grav_rows = {}
    for name, model in gravity_models.items():
        err = np.abs(model.predict(eval_rec.q[un], eval_rec.gravity[un]) - tau_un)
        grav_rows[name] = {"median_Nm": np.median(err, axis=0).tolist(),
                           "iqr_Nm": (np.percentile(err, 75, axis=0) - np.percentile(err, 25, axis=0)).tolist()}
    results["gravity"] = {"weights_kg": point.weights_kg.tolist(),
                          "identifiable": point.fit_info.identifiable.tolist() if point.fit_info else None,
                          "per_joint": grav_rows}

    # --- wrench estimators on the loaded rows --------------------------------------------------------------------
    estimators: dict[str, Estimator] = {
        "PFEM": JacobianEstimator(iiwa7, point),
        "DLS": JacobianEstimator(iiwa7, point, damping=0.05),
        **cfg.nn,
    }
    inputs = JointInputs.from_recording(eval_rec.slice(loaded), iiwa7)
    truth = eval_rec.wrench[loaded]  # type: ignore[index]
    outs = _estimate_all(estimators, inputs)
    reach_mm = Physics(iiwa7).reach(eval_rec.q[loaded]) * 1000
    table = {}
    for name, out in outs.items():
        err = out.wrench - truth
        entry: dict[str, Any] = {"median_abs": median_abs_error(err).tolist(),
                                 "reach": reach_table(reach_mm, err[:, :3])}
        if out.sigma is not None:
            entry["coverage"] = np.mean(np.abs(err) <= out.sigma, axis=0).tolist()
        table[name] = entry
    pf = np.asarray(table["PFEM"]["median_abs"])
    for entry in table.values():
        med = np.asarray(entry["median_abs"])
        entry["reduction_vs_pfem"] = (1 - med / pf).tolist()
        entry["force_reduction"] = float(1 - med[:3].mean() / pf[:3].mean())
        entry["moment_reduction"] = float(1 - med[3:].mean() / pf[3:].mean())
    results["unlevelled"] = table
    test_sets = {"unlevelled-base": _test_set_entry(outs, truth)}
    for t in cfg.tests:
        rec = t.recording
        rows = _loaded(rec) if "x_loaded" in rec.extra else np.ones(rec.n_samples, dtype=bool)
        assert rec.wrench is not None  # checked when the file was read
        t_outs = _estimate_all(estimators, JointInputs.from_recording(rec.slice(rows), iiwa7))
        test_sets[t.label] = {"path": str(t.path)} | _test_set_entry(t_outs, rec.wrench[rows])
    results["test_sets"] = test_sets

    # --- transfer to iiwa14 ------------------------------------------------------------------------------------
    n_tr = 40 if cfg.quick else cfg.transfer_poses_per_mass
    tr = transfer_recording(iiwa14, n_tr, cfg.effects)
    t_loaded = _loaded(tr)
    point14 = PointMassGravity(iiwa14)
    point14.fit(tr.q[~t_loaded], tr.tau[~t_loaded], tr.gravity[~t_loaded])  # type: ignore[index]
    tr_estimators: dict[str, Estimator] = {"PFEM": JacobianEstimator(iiwa14, point14)}
    for name, est in cfg.nn.items():
        retarget = getattr(est, "for_robot", None)
        if retarget is not None:
            tr_estimators[name] = retarget(iiwa14, point14)
    tr_inputs = JointInputs.from_recording(tr.slice(t_loaded), iiwa14)
    tr_truth = tr.wrench[t_loaded]  # type: ignore[index]
    tr_table = {}
    for name, est in tr_estimators.items():
        err = est.estimate(tr_inputs).wrench - tr_truth
        tr_table[name] = {"median_abs": median_abs_error(err).tolist()}
    pf14 = np.asarray(tr_table["PFEM"]["median_abs"])
    for entry in tr_table.values():
        med = np.asarray(entry["median_abs"])
        entry["force_reduction"] = float(1 - med[:3].mean() / pf14[:3].mean())
        entry["reduction_vs_pfem"] = (1 - med / pf14).tolist()
    results["transfer_iiwa14"] = tr_table

    # --- latency ----------------------------------------------------------------------------------------------
    lat: dict[str, float] = {"seed000_14x681_us": onnx_latency_us(None, 14 * 7 + 3, [681] * 14,
                                                                   300 if cfg.quick else 2000)}
    for name, est in cfg.nn.items():
        path = getattr(est, "onnx_path", None)
        if path is not None:
            lat[f"{name}_onnx_us"] = onnx_latency_us(Path(path), 14 * 7 + 3, [])
        q1 = inputs.slice(slice(0, 1))
        est.estimate(q1)
        times = []
        for _ in range(300 if cfg.quick else 2000):
            t0 = time.perf_counter()
            est.estimate(q1)
            times.append(time.perf_counter() - t0)
        lat[f"{name}_estimate_us"] = float(np.median(times) * 1e6)
    results["latency"] = lat
    results["plot"] = str(plot_reach(outs, truth, reach_mm, cfg.out_dir / "error_vs_reach.png"))
    return results


def _test_set_entry(outs: dict[str, Any], truth: np.ndarray) -> dict[str, Any]:
    """Per estimator: median |error| per axis, reductions vs PFEM, coverage, share out of the training envelope."""
    entry: dict[str, Any] = {"samples": int(truth.shape[0]), "estimators": {}}
    pf = median_abs_error(outs["PFEM"].wrench - truth)
    for name, out in outs.items():
        err = out.wrench - truth
        med = median_abs_error(err)
        e: dict[str, Any] = {"median_abs": med.tolist(), "force_reduction": float(1 - med[:3].mean() / pf[:3].mean()),
                             "moment_reduction": float(1 - med[3:].mean() / pf[3:].mean()),
                             "out_of_range": out_of_range_share(out),
                             "out_of_range_channels": out_of_range_channels(out)}
        if out.sigma is not None:
            e["coverage"] = np.mean(np.abs(err) <= out.sigma, axis=0).tolist()
        entry["estimators"][name] = e
    return entry


def _test_set_rows(results: dict[str, Any]) -> list[list[str]]:
    rows = []
    for set_name, entry in results.get("test_sets", {}).items():
        for name, e in entry["estimators"].items():
            cov = e.get("coverage")
            med = e["median_abs"]
            rows.append([set_name, name, f"{np.mean(med[:3]):.3f}", f"{np.mean(med[3:]):.3f}",
                         f"{100 * e['force_reduction']:.0f}%", "" if cov is None else f"{min(cov):.2f}-{max(cov):.2f}",
                         share_cell(e["out_of_range"]), e["out_of_range_channels"]])
    return rows


TEST_SET_COLUMNS = (TEST_SET_COLUMN, "estimator", "force N", "moment N·m", "force red.", "90% cover", "out of range",
                    "channels out")
TEST_SET_TITLE = ("test sets: mean over axes of the median absolute error, force reduction vs PFEM, coverage of the "
                  "90 % intervals, share of samples outside the training envelope")


def transfer_recording(robot: Robot, poses_per_mass: int, effects: str) -> Recording:
    """Seed 000 §2.3.4: calibration weights on the level base only (g -> z-), poses_per_mass per weight."""
    from service.sim.scenarios.static_seed000 import (
        CALIBRATION_COM_Z_M,
        CALIBRATION_MASSES_KG,
        _loaded_unloaded,
        gravity_in_base,
    )

    groups = [(poses_per_mass, gravity_in_base(0, 0, 0), m, c, 1)
              for m, c in zip(CALIBRATION_MASSES_KG[1:], CALIBRATION_COM_Z_M[1:], strict=True)]
    return _loaded_unloaded(robot, groups, TRANSFER_SEED, parse_effects(effects, robot), no_progress,
                            "calibration-weights", "wrench twin: seed 000 §2.3.4 transfer set (level base)")


def plot_reach(outs: dict[str, Any], truth: np.ndarray, reach_mm: np.ndarray, path: Path) -> Path:
    """Force-error norm vs reach per estimator, with the binned RMSE (seed 000 Fig. 6B)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(8, 4.5))
    centres = [(a + b) / 2 for a, b in zip(REACH_BINS_MM[:-1], REACH_BINS_MM[1:], strict=True)]
    for name, out in outs.items():
        err = np.linalg.norm(out.wrench[:, :3] - truth[:, :3], axis=1)
        ax.scatter(reach_mm, err, s=3, alpha=0.25)
        rows = reach_table(reach_mm, out.wrench[:, :3] - truth[:, :3])
        ax.plot([centres[REACH_BINS_MM.index(r["bin_mm"][0])] for r in rows], [r["rmse_N"] for r in rows],
                marker="o", label=f"{name} RMSE")
    ax.axhline(OUTLIER_N, color="grey", ls="--", lw=0.8, label="outlier threshold 10 N")
    ax.set_xlabel("reach, shoulder to wrist (mm)")
    ax.set_ylabel("force error |f_est - f_true| (N)")
    ax.set_yscale("log")
    ax.set_title("iiwa7, unlevelled-base set: force error vs reach")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def render_tables(results: dict[str, Any]) -> list[Any]:
    """Rich tables of the results, for the terminal."""
    from rich.table import Table

    tables = []
    t = Table(title="unlevelled-base (iiwa7): median absolute error per axis (N, N·m) and reduction vs PFEM")
    for col in ("estimator", *AXES, "force red.", "moment red.", "90% cover"):
        t.add_column(col)
    for name, e in results["unlevelled"].items():
        cov = e.get("coverage")
        t.add_row(name, *[f"{v:.3f}" for v in e["median_abs"]], f"{100 * e['force_reduction']:.0f}%",
                  f"{100 * e['moment_reduction']:.0f}%", "" if cov is None else f"{min(cov):.2f}-{max(cov):.2f}")
    tables.append(t)
    t = Table(title="transfer to iiwa14 (gravity refitted, network not retrained)")
    for col in ("estimator", *AXES, "force red."):
        t.add_column(col)
    for name, e in results["transfer_iiwa14"].items():
        t.add_row(name, *[f"{v:.3f}" for v in e["median_abs"]], f"{100 * e['force_reduction']:.0f}%")
    tables.append(t)
    t = Table(title="force RMSE (N) / outliers > 10 N by reach")
    names = list(results["unlevelled"])
    t.add_column("reach mm")
    for name in names:
        t.add_column(name)
    bins = [tuple(r["bin_mm"]) for r in results["unlevelled"]["PFEM"]["reach"]]
    for b in bins:
        cells = []
        for name in names:
            row = next((r for r in results["unlevelled"][name]["reach"] if tuple(r["bin_mm"]) == b), None)
            cells.append("" if row is None else f"{row['rmse_N']:.2f} / {row['outliers']}")
        t.add_row(f"{b[0]}-{b[1]}", *cells)
    tables.append(t)
    t = Table(title="gravity model |tau_0 error| per joint: median (IQR), N·m")
    t.add_column("model")
    for k in range(7):
        t.add_column(f"A{k + 1}")
    for name, g in results["gravity"]["per_joint"].items():
        t.add_row(name, *[f"{m:.3f} ({i:.3f})" for m, i in zip(g["median_Nm"], g["iqr_Nm"], strict=True)])
    tables.append(t)
    if len(results.get("test_sets", {})) > 1:  # user recordings were given
        t = Table(title=TEST_SET_TITLE)
        for col in TEST_SET_COLUMNS:
            t.add_column(col)
        for row in _test_set_rows(results):
            t.add_row(*row)
        tables.append(t)
    t = Table(title="single-sample latency (µs)")
    t.add_column("what")
    t.add_column("µs")
    for k, v in results["latency"].items():
        t.add_row(k, f"{v:.1f}")
    tables.append(t)
    return tables


def write_json(results: dict[str, Any], path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(results, indent=2))


def results_markdown(results: dict[str, Any]) -> str:
    """The result tables as markdown, with the targets of issue 4 checked."""
    lines = [f"Evaluation: unlevelled-base (seed 000 Table 2), iiwa7, effects `{results['config']['effects']}`, "
             f"{results['config']['eval_samples']} loaded samples; quick={results['config']['quick']}.", "",
             "| estimator | " + " | ".join(AXES) + " | force red. | moment red. | 90% coverage |",
             "|---|" + "---|" * 9]
    for name, e in results["unlevelled"].items():
        cov = e.get("coverage")
        lines.append(f"| {name} | " + " | ".join(f"{v:.3f}" for v in e["median_abs"])
                     + f" | {100 * e['force_reduction']:.0f}% | {100 * e['moment_reduction']:.0f}% | "
                     + ("" if cov is None else f"{min(cov):.2f}-{max(cov):.2f}") + " |")
    lines += ["", "Transfer to iiwa14 (gravity refitted on the target, network not retrained):", "",
              "| estimator | " + " | ".join(AXES) + " | force red. |", "|---|" + "---|" * 7]
    for name, e in results["transfer_iiwa14"].items():
        lines.append(f"| {name} | " + " | ".join(f"{v:.3f}" for v in e["median_abs"])
                     + f" | {100 * e['force_reduction']:.0f}% |")
    names = list(results["unlevelled"])
    lines += ["", "Force RMSE (N) / outliers > 10 N by reach (shoulder-wrist, mm):", "",
              "| reach | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for row in results["unlevelled"]["PFEM"]["reach"]:
        b = tuple(row["bin_mm"])
        cells = []
        for name in names:
            r = next((x for x in results["unlevelled"][name]["reach"] if tuple(x["bin_mm"]) == b), None)
            cells.append("" if r is None else f"{r['rmse_N']:.2f} / {r['outliers']}")
        lines.append(f"| {b[0]}-{b[1]} | " + " | ".join(cells) + " |")
    lines += ["", "Gravity model |tau_0 error| per joint on the unloaded rows, median (IQR), N·m:", "",
              "| model | " + " | ".join(f"A{k + 1}" for k in range(7)) + " |", "|---|" + "---|" * 7]
    for name, g in results["gravity"]["per_joint"].items():
        lines.append(f"| {name} | " + " | ".join(f"{m:.3f} ({i:.3f})" for m, i in
                                                  zip(g["median_Nm"], g["iqr_Nm"], strict=True)) + " |")
    if len(results.get("test_sets", {})) > 1:
        from service.bench.user_tests import markdown_test_sets

        lines += ["", markdown_test_sets(TEST_SET_TITLE[0].upper() + TEST_SET_TITLE[1:] + ":", TEST_SET_COLUMNS,
                                         _test_set_rows(results))]
    lines += ["", f"Fitted point masses w (kg): {', '.join(f'{w:.3f}' for w in results['gravity']['weights_kg'])}",
              "", "| latency | µs |", "|---|---|"]
    lines += [f"| {k} | {v:.1f} |" for k, v in results["latency"].items()]
    return "\n".join(lines)
