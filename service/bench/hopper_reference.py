"""Independent reference for the foot force of the hopper test stand, from its joint torques (numpy, scipy, pinocchio).

This module stands on its own (it reads the `.dat` files and the URDF itself and builds its own Pinocchio models)
so that it can check the project's estimation path on the same log.

Robot and data
--------------
`teststand.urdf` (robot_properties_teststand, pre_generated_urdf/teststand.urdf): `joint_z`, a passive prismatic
joint along world z (the stand's vertical rail, 0.485 kg base), then HFE and KFE, two revolute joints about y, and
the fixed joint `END` to the link/frame `contact` (the foot point). World axes = the URDF root axes: x forward, y the
joint axis, z up. The log (`dg_hopper_teststand-*.dat`, mim_estimation config/demos_and_tests/hopper_data): one file
per signal, first column a tick counter (1 kHz), joined here on the tick.

Sign conventions, with their sources
------------------------------------
- Joint torques (N·m): the torque the motor applies to the joint about +y, from the motor current (blmc_robots
  `Teststand::acquire_sensors`: `joints_.get_measured_torques()`, open-dynamic-robot-initiative/solo
  src/teststand.cpp; open-dynamic-robot-initiative/teststand src/teststand.cpp). Rigid-body equation:
  tau = M(q) qdd + C(q, qd) qd + g(q) - J(q)^T F_ext, F_ext the force the ground exerts on the foot.
- ATI force (N): the driver negates the sensor's x and z "such that pressing on the force sensor creates a
  positive force" (same two files: `ati_force_(0) *= -1; ati_force_(2) *= -1`), and zeroes the sensor at start-up
  (`ati_sensor_.setBias()` in `Teststand::initialize`). Found from the data (the sources do not name the frame):
  the three columns are in world axes and are the force on the foot, F_ext: in stance column 2 is positive (the
  ground pushes the foot up; 3 to 17 N on this log), it tracks +F_z of the torque solve (correlation 0.96 on contact
  samples, slope +1.3; the opposite sign would give a negative slope), column 0 tracks +F_x (correlation 0.77), and
  column 1 is the lateral force, along the joint axes, which the leg cannot observe. Vertical = column 2 (z).
  During the only flight phase (joined rows ~1,510-1,655, 1.5 s into the 3 s log; the foot is already on the
  sensor at the first tick, so no earlier no-contact window exists) the three columns read +0.02 / +0.00 / +0.03 N
  (std 0.1-0.2 N): the start-up zeroing left no offset worth removing.
- `slider_positions` (2 columns, 0..1, nearly constant on this log: std < 0.001): NOT the rail. They are the two
  analog sliders (user knobs) of the control board, `sliders_[0..1]` on can1 in the same driver; the rail is
  `height_sensors` (can0, analog 1), which this log does not contain. The slider joint's motion is therefore not
  measured here; (a)+dynamics gets its acceleration from a model assumption (below).
- `contact_sensors` (1 column, 0..1): the foot switch, analog; LOW in contact (~0.03-0.3), ~0.96 in flight. It
  disagrees with the ATI between ticks ~1,700 and ~1,850 (it reads 0.6-0.9 while the ATI reads 1-3 N with the
  moment-to-force ratio of stance), so contact is defined here from the ATI: |F_ati| > CONTACT_FORCE_N.
- Upstream estimate (machines-in-motion/mim_estimation src/end_effector_force_estimator.cpp,
  `EndEffectorForceEstimator::run`; demo demos/demo_end_effector_force_estimator.py on the no-prismatic URDF):
  F_lin = -(J_lin^T)^+ tau with J_lin the top 3 rows of the `contact` frame Jacobian in LOCAL_WORLD_ALIGNED, the
  actuated columns, solved by Eigen's ColPivHouseholderQR (a basic solution: the zero y column gets 0), with no
  gravity and no dynamics term; the demo plots it against the ATI columns unchanged. Header comment: "Forces
  applied by the environment at the end-effector [N]".

Methods (forces in world axes at the foot point, N; y is unobservable and returned as NaN except by (b))
------------------------------------------------------------------------------------------------------------
(a) forces only: tau_ext = tau_measured - g_leg(q), J_lin^T F = -tau_ext solved by least squares (minimum norm);
    g_leg is the static gravity torque of the leg with joint_z locked (translation does not change it).
(a)+dynamics: tau_ext = tau_measured - RNEA_full(q, qd, qdd)[HFE, KFE] with qd, qdd from a zero-phase
    Savitzky-Golay filter of the joint positions (cubic, SAVGOL_WINDOW samples = 31 ms, scipy.signal.savgol_filter)
    and the slider's acceleration zdd from one of two assumptions, since the log has no rail measurement:
    - "stance": the foot stays on the ground, so z_base + p_foot_z(q) = const and zdd = -d²/dt² p_foot_z(q) (same
      filter); wrong in flight.
    - "passive": the rail is frictionless and unactuated, so the slider's row of the full model holds with zero
      torque; zdd becomes a third unknown: M[:, z] zdd - J^T F = [0, tau] - RNEA_full(q, qd, [0, qdd]).
(b) upstream: F = -(J_lin^T)^+ tau (no gravity), y = 0 as upstream's basic QR solution gives.

What limits the dynamics terms on this log: in flight the HFE angle rings at ~40-70 Hz (velocity -12 -> +2 ->
-8 rad/s within 20 ms) while the measured torque swings about 1 N·m; the URDF inertias would need several N·m
for that acceleration, so the high-frequency part of q is most likely not rigid-link motion (the joint angle is
the motor encoder's divided by the 9:1 gear ratio, so transmission compliance shows in it). Inertial terms
from a 31 ms filter therefore add about as much error as they remove; they do not change the gain error of the
push-off (estimate/ATI slope ~1.3 on contact samples).

Run `python -m service.bench.hopper_reference [--data-dir DIR]` for the comparison table.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin
import scipy.linalg
from scipy.signal import savgol_filter

from service.errors import WrenchError

SIGNALS = (
    "joint_positions",
    "joint_velocities",
    "joint_torques",
    "slider_positions",
    "ati_force",
    "ati_torque",
    "contact_sensors",
)
FILE_PREFIX = "dg_hopper_teststand-"
URDF_NAME = "teststand.urdf"
FOOT_FRAME = "contact"
SLIDER_JOINT = "joint_z"
TICK_PERIOD_S = 1e-3
#: |F_ati| (N) above which a sample counts as foot contact; flight noise is 0.1-0.2 N per axis.
CONTACT_FORCE_N = 1.0
#: Savitzky-Golay window (samples at 1 kHz) and polynomial order for qd, qdd: zero phase, ~30 Hz bandwidth.
SAVGOL_WINDOW = 31
SAVGOL_ORDER = 3
#: Shortest no-contact run (samples) accepted as the ATI offset window, and the guard dropped at each end.
BIAS_WINDOW_MIN = 100
BIAS_GUARD = 20
#: Singular values below this fraction of the largest count as zero (an unobservable direction).
RANK_RTOL = 1e-9
AXES = ("x", "y", "z")


class HopperDataError(WrenchError):
    """The hopper log or its URDF cannot be read as described in the module docstring."""

    def __init__(self, path: Path | str, problem: str):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"hopper data {self.path}: {problem}")


def default_data_dir() -> Path:
    """$WRENCH_DATA_DIR/hopper_teststand, else <repository>/../shared/data/hopper_teststand."""
    env = os.environ.get("WRENCH_DATA_DIR")
    base = Path(env) if env else Path(__file__).resolve().parents[3] / "shared" / "data"
    return base / "hopper_teststand"


@dataclass(frozen=True)
class HopperRaw:
    """The log joined on the tick: every array has one row per tick present in all seven files.

    tick [N] (int), time_s [N] (from the first joined tick), joint_positions_rad / joint_velocities_rad_s /
    joint_torques_nm [N, 2] (HFE, KFE), slider_positions [N, 2] (board knobs, 0..1, not the rail),
    ati_force_n / ati_torque_nm [N, 3] (world axes, the force on the foot), contact_sensor [N] (low = contact).
    unmatched_ticks: per file, the ticks it has that some other file lacks (left out of the join);
    duplicated_ticks: per file, ticks that appear twice with identical rows (kept once);
    missing_ticks: per file, ticks absent inside its own first..last range.
    """

    tick: np.ndarray
    time_s: np.ndarray
    joint_positions_rad: np.ndarray
    joint_velocities_rad_s: np.ndarray
    joint_torques_nm: np.ndarray
    slider_positions: np.ndarray
    ati_force_n: np.ndarray
    ati_torque_nm: np.ndarray
    contact_sensor: np.ndarray
    urdf_path: Path
    unmatched_ticks: dict[str, tuple[int, ...]] = field(default_factory=dict)
    duplicated_ticks: dict[str, tuple[int, ...]] = field(default_factory=dict)
    missing_ticks: dict[str, tuple[int, ...]] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.tick.shape[0])

    def report(self) -> str:
        """One line per file with unmatched, duplicated or missing ticks ('' when the files agree)."""
        lines = []
        for name in SIGNALS:
            parts = []
            for label, table in (("unmatched", self.unmatched_ticks), ("duplicated", self.duplicated_ticks),
                                 ("missing", self.missing_ticks)):
                ticks = table.get(name, ())
                if ticks:
                    shown = ", ".join(str(t) for t in ticks[:5]) + (", ..." if len(ticks) > 5 else "")
                    parts.append(f"{len(ticks)} {label} ({shown})")
            if parts:
                lines.append(f"{name}: " + "; ".join(parts))
        return "\n".join(lines)


_WIDTHS = {"joint_positions": 2, "joint_velocities": 2, "joint_torques": 2, "slider_positions": 2,
           "ati_force": 3, "ati_torque": 3, "contact_sensors": 1}


def _read_signal(path: Path, width: int) -> tuple[np.ndarray, np.ndarray, tuple[int, ...], tuple[int, ...]]:
    """(ticks, values, duplicated ticks, missing ticks) of one .dat file; conflicting duplicates raise."""
    if not path.is_file():
        raise HopperDataError(path, "file not found; check the data folder")
    try:
        table = np.loadtxt(path, ndmin=2)
    except ValueError as exc:
        raise HopperDataError(path, f"not a whitespace-separated numeric table ({exc})") from exc
    if table.shape[1] != width + 1:
        raise HopperDataError(path, f"expected a tick column and {width} values, got {table.shape[1]} columns")
    ticks = table[:, 0]
    if not np.all(ticks == np.round(ticks)):
        raise HopperDataError(path, "the first column is not an integer tick counter")
    ticks = ticks.astype(np.int64)
    values = table[:, 1:]
    order = np.argsort(ticks, kind="stable")
    ticks, values = ticks[order], values[order]
    unique, first, counts = np.unique(ticks, return_index=True, return_counts=True)
    duplicated = tuple(int(t) for t in unique[counts > 1])
    for t in duplicated:
        rows = values[ticks == t]
        if not np.all(rows == rows[0]):
            raise HopperDataError(path, f"tick {t} appears {len(rows)} times with different values")
    missing = tuple(int(t) for t in np.setdiff1d(np.arange(unique[0], unique[-1] + 1), unique))
    return unique, values[first], duplicated, missing


def load_hopper_raw(data_dir: Path | str | None = None) -> HopperRaw:
    """Read the seven signals and join them on the tick (intersection); nothing is dropped without a report."""
    root = Path(data_dir) if data_dir is not None else default_data_dir()
    urdf = root / URDF_NAME
    if not urdf.is_file():
        raise HopperDataError(urdf, "URDF not found; check the data folder")
    read = {name: _read_signal(root / f"{FILE_PREFIX}{name}.dat", _WIDTHS[name]) for name in SIGNALS}
    common = read[SIGNALS[0]][0]
    for name in SIGNALS[1:]:
        common = np.intersect1d(common, read[name][0])
    if common.size == 0:
        raise HopperDataError(root, "the files share no tick; check that they come from one recording")
    joined = {}
    unmatched, duplicated, missing = {}, {}, {}
    for name, (ticks, values, dup, miss) in read.items():
        keep = np.isin(ticks, common)
        joined[name] = values[keep]
        if (~keep).any():
            unmatched[name] = tuple(int(t) for t in ticks[~keep])
        if dup:
            duplicated[name] = dup
        if miss:
            missing[name] = miss
    return HopperRaw(
        tick=common,
        time_s=(common - common[0]) * TICK_PERIOD_S,
        joint_positions_rad=joined["joint_positions"],
        joint_velocities_rad_s=joined["joint_velocities"],
        joint_torques_nm=joined["joint_torques"],
        slider_positions=joined["slider_positions"],
        ati_force_n=joined["ati_force"],
        ati_torque_nm=joined["ati_torque"],
        contact_sensor=joined["contact_sensors"][:, 0],
        urdf_path=urdf,
        unmatched_ticks=unmatched,
        duplicated_ticks=duplicated,
        missing_ticks=missing,
    )


@dataclass(frozen=True)
class HopperModels:
    """Pinocchio models of the stand and the foot frame id in each.

    `full`: joint_z, HFE, KFE, q = [z_m, hfe_rad, kfe_rad]; `leg`: joint_z locked at 0, q = [hfe_rad, kfe_rad].
    """

    full: pin.Model
    leg: pin.Model
    foot_full: int
    foot_leg: int


def build_models(urdf_path: Path | str) -> HopperModels:
    """Both models straight from the URDF (pin.buildModelFromUrdf, no free flyer), armature zero."""
    full = pin.buildModelFromUrdf(str(urdf_path))
    names = list(full.names)
    if names[1:] != [SLIDER_JOINT, "HFE", "KFE"] or not full.existFrame(FOOT_FRAME):
        raise HopperDataError(urdf_path, f"expected joints joint_z, HFE, KFE and frame {FOOT_FRAME!r}, got {names}")
    leg = pin.buildReducedModel(full, [full.getJointId(SLIDER_JOINT)], pin.neutral(full))
    return HopperModels(full, leg, full.getFrameId(FOOT_FRAME), leg.getFrameId(FOOT_FRAME))


def foot_kinematics(model: pin.Model, frame_id: int, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Foot position p_foot (m, world) [N, 3] and linear Jacobian d p_foot / d q [N, 3, nv] for q [N, nq].

    The Jacobian is the top three rows of the frame Jacobian in LOCAL_WORLD_ALIGNED: world axes, m/rad (m/m for
    joint_z).
    """
    q = np.atleast_2d(np.asarray(q, dtype=float))
    data = model.createData()
    position = np.empty((q.shape[0], 3))
    jacobian = np.empty((q.shape[0], 3, model.nv))
    for k, qk in enumerate(q):
        pin.computeJointJacobians(model, data, qk)
        pin.updateFramePlacements(model, data)
        position[k] = data.oMf[frame_id].translation
        jacobian[k] = pin.getFrameJacobian(model, data, frame_id, pin.LOCAL_WORLD_ALIGNED)[:3]
    return position, jacobian


def leg_gravity_torque(models: HopperModels, q_leg: np.ndarray) -> np.ndarray:
    """g(q) of the leg with joint_z locked, N·m [N, 2]: the torque that holds the leg still against gravity."""
    data = models.leg.createData()
    return np.array([pin.computeGeneralizedGravity(models.leg, data, qk) for qk in np.atleast_2d(q_leg)])


def solve_observable(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Minimum-norm least squares x of A x = b per sample (A [N, m, n], b [N, m]), undetermined parts NaN.

    A component is undetermined when its unit vector has weight on the null space of A (singular values below
    RANK_RTOL times the largest); it is returned as NaN, never guessed.
    """
    A = np.asarray(A, dtype=float)
    b = np.asarray(b, dtype=float)
    U, s, Vt = np.linalg.svd(A, full_matrices=True)
    n = A.shape[2]
    s_full = np.zeros((A.shape[0], n))
    s_full[:, : s.shape[1]] = s
    keep = s_full > RANK_RTOL * s_full.max(axis=1, keepdims=True)
    inv = np.where(keep, 1.0 / np.where(keep, s_full, 1.0), 0.0)
    Utb = np.einsum("nji,nj->ni", U, b)
    coef = np.zeros((A.shape[0], n))
    m = min(A.shape[1], n)
    coef[:, :m] = Utb[:, :m]
    x = np.einsum("nji,nj->ni", Vt, inv * coef)
    # a unit axis e_i is determined iff it is orthogonal to every null-space direction (rows of Vt with s = 0)
    null_weight = np.einsum("nji,nj->ni", Vt**2, (~keep).astype(float))
    x[null_weight > 1e-12] = np.nan
    return x


def force_from_external_torque(J_lin: np.ndarray, tau_ext: np.ndarray) -> np.ndarray:
    """Foot force F (N, world axes) [N, 3] from J_lin^T F = -tau_ext by least squares.

    J_lin [N, 3, 2]: the actuated columns; tau_ext [N, 2] (N·m). The unobservable component (y, along both joint
    axes) is NaN.
    """
    return solve_observable(np.swapaxes(J_lin, 1, 2), -np.asarray(tau_ext, dtype=float))


def savgol_derivatives(signal: np.ndarray, window: int = SAVGOL_WINDOW, order: int = SAVGOL_ORDER,
                       dt_s: float = TICK_PERIOD_S) -> tuple[np.ndarray, np.ndarray]:
    """First and second time derivatives along axis 0 by a zero-phase (centred) Savitzky-Golay filter."""
    d1 = savgol_filter(signal, window, order, deriv=1, delta=dt_s, axis=0, mode="interp")
    d2 = savgol_filter(signal, window, order, deriv=2, delta=dt_s, axis=0, mode="interp")
    return d1, d2


def forces_only_from_torques(models: HopperModels, q_leg: np.ndarray, tau_nm: np.ndarray,
                             gravity: bool = True) -> np.ndarray:
    """(a): F [N, 3] = -(J_lin^T)^+ (tau - g_leg(q)) (gravity=False drops g), y NaN."""
    _, J = foot_kinematics(models.leg, models.foot_leg, q_leg)
    tau_ext = np.asarray(tau_nm, dtype=float) - (leg_gravity_torque(models, q_leg) if gravity else 0.0)
    return force_from_external_torque(J, tau_ext)


def dynamic_force_from_torques(models: HopperModels, q_leg: np.ndarray, tau_nm: np.ndarray,
                               slider: str = "stance", window: int = SAVGOL_WINDOW,
                               armature_kgm2: float = 0.0) -> np.ndarray:
    """(a)+dynamics: F [N, 3] from the actuated rows of the full model, y NaN (see the module docstring).

    "stance": tau_ext = tau - RNEA_full([0, q], [zd, qd], [zdd, qdd])[1:], zdd = -d²/dt² p_foot_z(q);
    "passive": [zdd, F] from M[:, 0] zdd - J_full^T F = [0, tau] - RNEA_full([0, q], [0, qd], [0, qdd]).
    armature_kgm2 adds a reflected rotor inertia on HFE and KFE (robot_properties_teststand config.py gives
    motor_inertia 4.5e-6 kg·m² × gear 9² = 3.6e-4 kg·m²); 0 = the URDF alone.
    """
    if slider not in ("stance", "passive"):
        raise ValueError(f"slider must be 'stance' or 'passive', got {slider!r}")
    q_leg = np.atleast_2d(np.asarray(q_leg, dtype=float))
    tau_nm = np.atleast_2d(np.asarray(tau_nm, dtype=float))
    full = models.full.copy()
    full.armature[1:] = armature_kgm2
    data = full.createData()
    qd, qdd = savgol_derivatives(q_leg, window)
    q_full = np.column_stack([np.zeros(len(q_leg)), q_leg])
    p_foot, J_full = foot_kinematics(full, models.foot_full, q_full)
    if slider == "stance":
        zd, zdd = savgol_derivatives(-p_foot[:, 2], window)
        rnea = np.array([pin.rnea(full, data, q_full[k], np.r_[zd[k], qd[k]], np.r_[zdd[k], qdd[k]])
                         for k in range(len(q_leg))])
        return force_from_external_torque(J_full[:, :, 1:], tau_nm - rnea[:, 1:])
    rnea0 = np.array([pin.rnea(full, data, q_full[k], np.r_[0.0, qd[k]], np.r_[0.0, qdd[k]])
                      for k in range(len(q_leg))])
    M_z = np.array([pin.crba(full, data, qk)[0, :] for qk in q_full])  # row 0 = column 0: crba fills the upper half
    A = np.concatenate([M_z[:, :, None], -np.swapaxes(J_full, 1, 2)], axis=2)  # [N, 3, 4]: zdd, Fx, Fy, Fz
    b = np.column_stack([np.zeros(len(q_leg)), tau_nm]) - rnea0
    return solve_observable(A, b)[:, 1:]


def forces_only_reference(raw: HopperRaw, dynamics: bool = False, slider: str = "stance",
                          models: HopperModels | None = None, armature_kgm2: float = 0.0) -> np.ndarray:
    """(a) or (a)+dynamics on the log: foot force in world axes (N) [N, 3], y NaN."""
    models = models or build_models(raw.urdf_path)
    if dynamics:
        return dynamic_force_from_torques(models, raw.joint_positions_rad, raw.joint_torques_nm, slider,
                                          armature_kgm2=armature_kgm2)
    return forces_only_from_torques(models, raw.joint_positions_rad, raw.joint_torques_nm)


def colpiv_qr_solve(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Basic least-squares solution of A x = b as Eigen's ColPivHouseholderQR::solve gives it.

    Rank from |R_ii| > eps · max(m, n) · |R_00|; components outside the first `rank` pivots are exactly 0.
    """
    Q, R, piv = scipy.linalg.qr(A, pivoting=True)
    diag = np.abs(np.diag(R))
    threshold = np.finfo(float).eps * max(A.shape) * (diag[0] if diag.size else 0.0)
    rank = int(np.sum(diag > threshold))
    x = np.zeros(A.shape[1])
    if rank:
        x[piv[:rank]] = scipy.linalg.solve_triangular(R[:rank, :rank], (Q.T @ b)[:rank])
    return x


def upstream_from_torques(models: HopperModels, q_leg: np.ndarray, tau_nm: np.ndarray) -> np.ndarray:
    """(b) mim_estimation's EndEffectorForceEstimator: F = -(J_lin^T)^+ tau (ColPivHouseholderQR), no gravity."""
    _, J = foot_kinematics(models.leg, models.foot_leg, q_leg)
    tau_nm = np.atleast_2d(np.asarray(tau_nm, dtype=float))
    return np.array([-colpiv_qr_solve(J[k].T, tau_nm[k]) for k in range(len(tau_nm))])


def upstream_reference(raw: HopperRaw, models: HopperModels | None = None) -> np.ndarray:
    """(b) on the log: foot force (N) [N, 3], y = 0 as upstream reports it."""
    models = models or build_models(raw.urdf_path)
    return upstream_from_torques(models, raw.joint_positions_rad, raw.joint_torques_nm)


@dataclass(frozen=True)
class AxisScore:
    """Estimate vs truth on one axis; NaN where the estimate is NaN.

    n samples, RMSE and bias (mean of estimate - truth) in N, slope of the least squares fit estimate = slope ·
    truth + c (1 = right gain), Pearson correlation.
    """

    n: int
    rmse: float
    bias: float
    slope: float
    corr: float


def score(estimate: np.ndarray, ati: np.ndarray, mask: np.ndarray | None = None) -> dict[str, AxisScore]:
    """Per-axis scores of estimate [N, 3] against the ATI [N, 3] on the rows where mask [N] is true."""
    estimate = np.asarray(estimate, dtype=float)
    ati = np.asarray(ati, dtype=float)
    rows = np.ones(len(ati), bool) if mask is None else np.asarray(mask, bool)
    out = {}
    for i, axis in enumerate(AXES):
        e, t = estimate[rows, i], ati[rows, i]
        ok = np.isfinite(e) & np.isfinite(t)
        if ok.sum() < 2 or not np.all(np.isfinite(e)):
            out[axis] = AxisScore(int(ok.sum()), math.nan, math.nan, math.nan, math.nan)
            continue
        r = e - t
        t_centred = t - t.mean()
        var_t = float(t_centred @ t_centred)
        slope = float(t_centred @ (e - e.mean()) / var_t) if var_t > 0 else math.nan
        denom = math.sqrt(var_t * float((e - e.mean()) @ (e - e.mean())))
        corr = float(t_centred @ (e - e.mean()) / denom) if denom > 0 else math.nan
        out[axis] = AxisScore(int(e.size), float(np.sqrt(np.mean(r**2))), float(r.mean()), slope, corr)
    return out


def contact_mask(raw: HopperRaw, threshold_n: float = CONTACT_FORCE_N) -> np.ndarray:
    """Foot contact from the ATI: |F_ati| > threshold_n (the foot switch disagrees with it, see the docstring)."""
    return np.linalg.norm(raw.ati_force_n, axis=1) > threshold_n


def first_no_contact_window(contact: np.ndarray, min_len: int = BIAS_WINDOW_MIN,
                            guard: int = BIAS_GUARD) -> slice | None:
    """The earliest run of >= min_len no-contact samples, less `guard` samples at each end (None if none)."""
    start = None
    for k, c in enumerate(np.r_[contact, True]):
        if not c and start is None:
            start = k
        elif c and start is not None:
            if k - start >= min_len + 2 * guard:
                return slice(start + guard, k - guard)
            start = None
    return None


def _row(method: str, rows: str, ati: str, s: dict[str, AxisScore]) -> str:
    def cells(a: AxisScore) -> str:
        return f"{a.rmse:7.2f}{a.bias:+7.2f}{a.slope:7.2f}{a.corr:7.3f}"

    return f"{method:<15}{rows:<9}{ati:<5}{s['z'].n:>6}  {cells(s['z'])}  {cells(s['x'])}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Hopper foot force from joint torques vs the ATI sensor.")
    parser.add_argument("--data-dir", type=Path, default=None, help="folder with the .dat files and teststand.urdf")
    args = parser.parse_args(argv)
    raw = load_hopper_raw(args.data_dir)
    models = build_models(raw.urdf_path)
    print(f"{len(raw)} joined ticks {raw.tick[0]}..{raw.tick[-1]}")
    if raw.report():
        print(raw.report())
    estimates = {
        "(a) static": forces_only_reference(raw, models=models),
        "(a)+dyn stance": forces_only_reference(raw, dynamics=True, slider="stance", models=models),
        "(a)+dyn passiv": forces_only_reference(raw, dynamics=True, slider="passive", models=models),
        "(b) upstream": upstream_reference(raw, models=models),
    }
    contact = contact_mask(raw)
    window = first_no_contact_window(contact)
    later = np.zeros(len(raw), bool)
    ati_offset = np.zeros(3)
    if window is not None:
        ati_offset = raw.ati_force_n[window].mean(axis=0)
        later[window.stop + BIAS_GUARD:] = True
        print(f"ATI offset, no-contact ticks {raw.tick[window.start]}..{raw.tick[window.stop - 1]}: "
              f"{ati_offset[0]:+.3f} {ati_offset[1]:+.3f} {ati_offset[2]:+.3f} N")
        print(f"'later' rows: ticks from {raw.tick[window.stop + BIAS_GUARD]} on; '-off': ATI less that offset")
    else:
        print("no no-contact window of the required length: no ATI offset fitted")
    print(f"contact: |F_ati| > {CONTACT_FORCE_N} N on {int(contact.sum())} of {len(raw)} ticks")
    later_sets = [("later", later)]
    if not np.array_equal(later, later & contact):
        later_sets.append(("lat+cont", later & contact))
    elif window is not None:
        print("every 'later' tick is a contact tick")
    head = "   RMSE   bias  slope   corr"  # 4 cells of 7 characters, as _row prints them
    print(f"{'method':<15}{'rows':<9}{'ATI':<5}{'n':>6}  {'-- z (vertical), N':<30}  -- x, N")
    print(f"{'':<35}  {head}  {head}")
    for name, est in estimates.items():
        subsets = [("all", np.ones(len(raw), bool)), ("contact", contact)]
        for rows, mask in subsets:
            print(_row(name, rows, "raw", score(est, raw.ati_force_n, mask)))
        if window is not None:
            for rows, mask in later_sets:
                print(_row(name, rows, "raw", score(est, raw.ati_force_n, mask)))
                print(_row(name, rows, "-off", score(est, raw.ati_force_n - ati_offset, mask)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
