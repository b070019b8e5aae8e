"""`wrench bench real --dataset hopper`: the foot force of a real leg from its joint torques, against an ATI sensor.

The data (`../shared/data/hopper_teststand/`, see its PROVENANCE entry): a 2-joint hopper leg (HFE, KFE, both about
the y axis) on a test stand, joint torques at 1 kHz and an ATI force sensor under the foot, world axes, the force on
the foot. The project's own path, as a user runs it:

    sidecar (URDF + the four required fields) -> `wrench import table` (docs/examples/hopper/import.yaml)
    -> `wrench bundle create --kind pfem` -> the bundle's estimator + its contact stage -> force at the foot

The leg has two joints, so its default contact model is a point force at the tool point (the foot) in base axes:
tau_ext = g(q) - tau_measured = J_v^T f, least squares on the linear rows; f_y (along both joint axes) is not
observable and comes back null. Beside it, on the same rows:
- (a) an independent forces-only computation written directly with Pinocchio (`hopper_reference`, its own loader
  and model; it shares no code with the estimators), and the same with the dynamic terms;
- (b) the upstream method (mim_estimation: F = -(J_v^T)^+ tau, no gravity term);
- (c) the 6-D minimum-norm PFEM wrench at the flange (what the service answered before contact models), its force
  rotated into world axes;
- a fitted friction/offset model on the project's external torque: per joint r = c_v qd + c_c tanh(qd / 0.05
  rad/s) + b, fitted on the first half of the log (by time) against the ATI's J^T F, scored on the second half.
Scores (N): RMSE, bias, slope of estimate on truth, correlation, on the vertical (z) and horizontal (x) axes.
The user's own recordings of the leg (`--test REC`: q, tau and the ATI force as the wrench) go through the same
bundle and contact model; their rows (named by the file) sit in the same table, scored against their own wrench.
"""

from __future__ import annotations

import math
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from service.errors import WrenchError

MAP = Path(__file__).resolve().parents[2] / "docs" / "examples" / "hopper" / "import.yaml"
#: The sidecar a user writes for the leg: the slider of the stand is passive and locked; the foot is the flange.
SIDECAR = """convention: urdf
urdf: teststand.urdf
urdf_joints: [HFE, KFE]
urdf_lock: {joint_z: 0.0}
flange_parent: contact
sensing: {mode: joint_torque}
"""
TARGET_RMSE_Z_N = 1.5
TARGET_WITHIN = 0.05
#: Sign-transition velocity of the fitted Coulomb term, rad/s.
FRICTION_VELOCITY = 0.05


class RealBenchError(WrenchError):
    def __init__(self, problem: str):
        super().__init__(problem)


@dataclass(frozen=True)
class Row:
    method: str
    rows: str
    z: Any
    x: Any


def default_data_dir() -> Path:
    return Path(__file__).resolve().parents[3] / "shared" / "data" / "hopper_teststand"


def _rotate_to_world(rotation_world_flange: np.ndarray, f_flange: np.ndarray) -> np.ndarray:
    return np.einsum("nij,nj->ni", rotation_world_flange, f_flange)


def friction_offset_features(qd: np.ndarray) -> np.ndarray:
    """[N, n, 3]: per joint the regressors of r = c_v qd + c_c tanh(qd / v0) + b (v0 = FRICTION_VELOCITY)."""
    return np.stack([qd, np.tanh(qd / FRICTION_VELOCITY), np.ones_like(qd)], axis=2)


def run_hopper(data_dir: Path, out_dir: Path, progress: Any = None, tests: Any = ()) -> dict[str, Any]:
    """Every row of the bench on the hopper log; writes the recording, bundle and plot under out_dir.

    `tests`: the user's recordings of the leg (`user_tests.TestRecording`, read and checked by the command),
    scored through the same bundle and contact model against their wrench (rows named by the file).
    """
    from service.bench import hopper_reference as ref
    from service.bundles.create import create_bundle
    from service.bundles.load import load_bundle
    from service.estimators.base import JointInputs
    from service.estimators.jacobian import JacobianEstimator
    from service.importers.table import import_table
    from service.physics.core import Physics
    from service.robots import get_robot

    def stage(name: str) -> None:
        if progress is not None:
            progress(name)

    urdf = data_dir / "teststand.urdf"
    if not urdf.exists():
        raise RealBenchError(f"{urdf} does not exist: pass --data-dir with the hopper_teststand folder")
    out_dir.mkdir(parents=True, exist_ok=True)
    stage("robot and import")
    robot_dir = out_dir / "robot"
    robot_dir.mkdir(exist_ok=True)
    shutil.copy(urdf, robot_dir / "teststand.urdf")
    (robot_dir / "teststand.yaml").write_text(SIDECAR)
    robot_path = robot_dir / "teststand.urdf"
    rec_path = out_dir / "hopper.parquet"
    rec = import_table(MAP, str(robot_path), rec_path, data_dir=data_dir)
    robot = get_robot(robot_path)
    stage("bundle")
    registry = out_dir / "registry"
    if registry.exists():
        shutil.rmtree(registry)
    created = create_bundle(robot_path, "pfem", registry, command="wrench bench real --dataset hopper")
    bundle = load_bundle(Path(created.path) if hasattr(created, "path") else registry / robot.id / created.version)
    stage("estimate")
    inputs = JointInputs.from_recording(rec, robot)
    est = bundle.estimate(inputs)
    contact = bundle.contact.answer(est, inputs.q)
    if contact.spec.model != "force" or contact.spec.axes not in ("base", "world"):
        raise RealBenchError(f"the leg's bundle answers {contact.spec.field_name}, expected a force in base axes")
    project = contact.values
    T_flange = Physics(robot).frame_pose(rec.q, "flange")
    ati_world = _rotate_to_world(T_flange[:, :3, :3], rec.wrench[:, :3])  # the recording holds flange axes

    stage("references")
    raw = ref.load_hopper_raw(data_dir)
    if len(raw) != rec.n_samples or not np.allclose(raw.joint_positions_rad, rec.q, atol=1e-12):
        raise RealBenchError("the imported recording and the reference loader joined different ticks")
    if not np.allclose(raw.ati_force_n, ati_world, atol=1e-9):
        raise RealBenchError("the imported ATI force does not round-trip to world axes")
    ref_a = ref.forces_only_reference(raw)
    ref_a_dyn = ref.forces_only_reference(raw, dynamics=True, slider="stance")
    ref_b = ref.upstream_reference(raw)
    pfem6 = JacobianEstimator(robot).estimate(inputs)
    old_6d = _rotate_to_world(T_flange[:, :3, :3], pfem6.wrench[:, :3])

    stage("friction/offset fit")
    n = rec.n_samples
    first, second = np.arange(n) < n // 2, np.arange(n) >= n // 2
    J_world = bundle.contact.solver().jacobian(rec.q)  # [N, 3, n] in the answer's axes (base = world here)
    tau_ext_ati = np.einsum("nij,ni->nj", J_world, ati_world)
    residual = est.tau_ext - tau_ext_ati
    X = friction_offset_features(rec.qd)
    coef = np.stack([np.linalg.lstsq(X[first, j], residual[first, j], rcond=None)[0] for j in range(robot.dof)])
    corrected_tau_ext = est.tau_ext - np.einsum("njk,jk->nj", X, coef)
    fitted = bundle.contact.solver().solve(rec.q, corrected_tau_ext).values

    stage("scores")
    methods = [("project (force, tool, base)", project), ("(a) forces-only, Pinocchio", ref_a),
               ("(a) + dynamic terms", ref_a_dyn), ("(b) upstream, no gravity", ref_b),
               ("(c) 6-D PFEM, min-norm", old_6d)]
    rows: list[Row] = []
    for label, mask in (("all", None), ("2nd half", second)):
        for name, values in methods:
            s = ref.score(values, raw.ati_force_n, mask)
            rows.append(Row(name, label, s["z"], s["x"]))
    s = ref.score(fitted, raw.ati_force_n, second)
    rows.append(Row("project + friction/offset", "2nd half", s["z"], s["x"]))
    for t in tests:  # the user's recordings of the leg: the same bundle and contact model
        from service.recordings import load_recording

        try:
            user = load_recording(t.path, robot=robot)  # the leg's description: refused if the file names another
        except WrenchError as err:
            raise RealBenchError(f"--test {t.path}: {err}") from None
        u_inputs = JointInputs.from_recording(user, robot)
        u_force = bundle.contact.answer(bundle.estimate(u_inputs), u_inputs.q).values
        u_truth = _rotate_to_world(Physics(robot).frame_pose(user.q, "flange")[:, :3, :3], user.wrench[:, :3])
        s = ref.score(u_force, u_truth)
        rows.append(Row("project (force, tool, base)", t.label, s["z"], s["x"]))
    whole = {r.method: r for r in rows if r.rows == "all"}
    project_z = whole["project (force, tool, base)"].z.rmse
    ref_z = whole["(a) forces-only, Pinocchio"].z.rmse
    unobserved = int((~contact.observable[:, 1]).sum())
    plot = _plot(out_dir / "hopper_fz.png", raw.time_s, raw.ati_force_n, project, ref_a, ref_b, old_6d)
    return {
        "rows": rows, "project_rmse_z": project_z, "reference_rmse_z": ref_z,
        "within": abs(project_z - ref_z) / ref_z, "unobserved_fy": unobserved, "n": n, "plot": plot,
        "friction_coef": coef, "near_singular": int(contact.near_singular.sum()),
        "reasons": contact.unobservable_reasons(0), "bundle": created.version, "recording": rec_path,
    }


def _plot(path: Path, t: np.ndarray, ati: np.ndarray, project: np.ndarray, ref_a: np.ndarray, ref_b: np.ndarray,
          old_6d: np.ndarray) -> Path | None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:  # the train extra brings matplotlib; the scores do not need it
        return None
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(10, 6), sharex=True, gridspec_kw={"height_ratios": [3, 1.4]})
    ax.plot(t, ati[:, 2], color="black", lw=1.6, label="ATI sensor")
    ax.plot(t, project[:, 2], lw=1.0, label="project: force at the foot (tool), base axes")
    ax.plot(t, ref_a[:, 2], lw=0.8, ls="--", label="(a) independent forces-only")
    ax.plot(t, ref_b[:, 2], lw=0.8, alpha=0.7, label="(b) upstream, no gravity term")
    ax.plot(t, old_6d[:, 2], lw=0.8, alpha=0.7, label="(c) 6-D min-norm PFEM")
    ax.set_ylabel("f_z, world axes (N)")
    ax.set_title("Hopper leg: vertical foot force (world frame) from the joint torques vs the ATI")
    ax.legend(fontsize=8, loc="upper right")
    ax.grid(alpha=0.3)
    ax2.plot(t, project[:, 2] - ati[:, 2], lw=0.8, label="project - ATI")
    ax2.plot(t, old_6d[:, 2] - ati[:, 2], lw=0.8, alpha=0.7, label="(c) - ATI")
    ax2.axhline(0, color="black", lw=0.6)
    ax2.set_xlabel("time (s)")
    ax2.set_ylabel("error (N)")
    ax2.legend(fontsize=8, loc="upper right")
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def format_table(rows: list[Row]) -> str:
    """A Markdown table of the rows (fits 100 columns)."""
    def cell(v: float, fmt: str) -> str:
        return "–" if not math.isfinite(v) else format(v, fmt)

    lines = ["| method | rows | f_z RMSE | bias | slope | corr | f_x RMSE | slope |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r.method} | {r.rows} | {cell(r.z.rmse, '.2f')} | {cell(r.z.bias, '+.2f')} | "
                     f"{cell(r.z.slope, '.2f')} | {cell(r.z.corr, '.3f')} | {cell(r.x.rmse, '.2f')} | "
                     f"{cell(r.x.slope, '.2f')} |")
    return "\n".join(lines)
