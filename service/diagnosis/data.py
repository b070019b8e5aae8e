"""What the diagnosis knows about one recording: the measured channel, the nominal model's prediction, the split.

Everything here comes from the documented recording format (`service.recordings`) and the robot description;
nothing reads the x_* columns or the effects metadata, so recordings that this project's simulator did not make
are diagnosed the same way.

The nominal prediction is the rigid-body model of the robot description evaluated on what the recording reports:
the measured joint positions, velocities and accelerations (qd, qdd derived from q per episode when the recording
has none: `service.recordings.derive_missing`, a zero-phase low-pass and central differences),
the gravity vector of the base (level when absent), the declared payload, and the recorded ground-truth contact
wrench at the flange when the recording has one (none otherwise). It is in the recorded channel's unit: N·m (N)
for joint-torque robots, A for motor-current robots (tau / (K_T·gear)).

The split: rows are cut into `n_blocks` contiguous time blocks; a seeded random `holdout` fraction of the blocks is
kept aside for the before/after numbers, the other blocks form `folds` contiguous cross-validation folds (runs of
consecutive blocks) for the candidate selection. Fits use a strided subsample of the rows (at most `max_rows`);
path- and time-dependent quantities (derivatives, play and hysteresis paths, drift) are computed on every row first.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from service.errors import WrenchError
from service.recordings import Recording, derive_missing
from service.robots.robot import Robot
from service.sim.engine import rigid_body_torque

#: Velocity (rad/s, m/s) below which a recording with no larger velocity anywhere counts as static.
STATIC_VELOCITY = 1e-9
#: Counts of the datasheet resolution taken as the sensor floor of a static recording (no temporal structure to
#: estimate it from): strain-gauge and current sensors show noise of a few counts rms.
STATIC_FLOOR_COUNTS = 10.0


class DiagnosisError(WrenchError):
    """The diagnosis cannot run on this input (and says why)."""


@dataclass
class Prepared:
    """The measured channel, the nominal prediction and the split of one recording, arrays [N, n] per joint."""

    robot: Robot
    rec: Recording
    kind: str  # "tau" or "cur"
    unit: tuple[str, ...]  # channel unit per joint
    factor: np.ndarray  # [n] channel -> joint torque (1, or K_T·gear for motor currents)
    static: bool
    t: np.ndarray
    episode: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    qdd_derived: bool
    gravity: np.ndarray
    load_mass: np.ndarray
    load_com: np.ndarray
    wrench: np.ndarray
    has_wrench: bool
    measured: np.ndarray  # channel
    nominal: np.ndarray  # channel, nominal model with the recorded wrench
    nominal_tau: np.ndarray  # joint torque, nominal model with the recorded wrench
    nominal_free_tau: np.ndarray  # joint torque, nominal model without contact
    nominal_source: str
    block: np.ndarray  # [N] block id
    holdout: np.ndarray  # [N] bool
    fold: np.ndarray  # [N] fold id, -1 on held-out rows
    rows: np.ndarray  # subsample used by the fits (sorted row indices)
    noise: np.ndarray | None  # [n] channel noise floor estimate, or None
    noise_method: str
    n_blocks: int
    folds: int
    seed: int
    notes: list[str] = field(default_factory=list)

    @property
    def n(self) -> int:
        return int(self.q.shape[0])

    @property
    def dof(self) -> int:
        return int(self.q.shape[1])

    @property
    def residual(self) -> np.ndarray:
        return self.measured - self.nominal

    def to_channel(self, tau: np.ndarray) -> np.ndarray:
        """Joint torque [.., n] in the recorded channel's unit."""
        return tau / self.factor

    def episode_slices(self) -> list[np.ndarray]:
        """Row indices of each episode (contiguous, in time order)."""
        cuts = np.flatnonzero(np.diff(self.episode) != 0) + 1
        return np.split(np.arange(self.n), cuts)


def time_derivative(x: np.ndarray, t: np.ndarray, episode_rows: list[np.ndarray]) -> np.ndarray:
    """d x / d t per episode (numpy.gradient, second order inside, first order at the ends); 0 for 1-row episodes."""
    out = np.zeros_like(x)
    for rows in episode_rows:
        if len(rows) > 1:
            out[rows] = np.gradient(x[rows], t[rows], axis=0)
    return out


def channel_of(rec: Recording, robot: Robot) -> tuple[str, np.ndarray, np.ndarray, tuple[str, ...]]:
    """(kind, measured channel, channel -> torque factor, units) of a recording."""
    if robot.sensing_mode == "motor_current" and rec.cur is not None:
        return "cur", np.asarray(rec.cur, float), robot.sensing.current_to_torque.astype(float), ("A",) * robot.dof
    if rec.tau is not None:
        return "tau", np.asarray(rec.tau, float), np.ones(robot.dof), robot.torque_units
    if rec.cur is not None:
        raise DiagnosisError(f"the recording has motor currents but {robot.id} senses by {robot.sensing_mode}; "
                             "give tau_* columns or the robot that records currents")
    raise DiagnosisError("the recording has neither tau_* nor cur_* columns: nothing to compare the model with")


def twin_robot(robot: Robot, kind: str) -> Robot:
    """The robot as the twin must simulate it to measure `kind` ("tau" or "cur").

    A motor-current robot whose recording has joint torques (a torque sensor or a drive that reports torque) is
    simulated with joint-torque sensing, so the twin's channel is N·m like the recording's; the rigid-body model is
    the same object.
    """
    want = "motor_current" if kind == "cur" else "joint_torque"
    if robot.sensing_mode == want:
        return robot
    if want == "motor_current":
        raise DiagnosisError(f"{robot.id} has no motor-current constants (torque constant, gear ratio) to simulate "
                             "currents with; give tau_* columns")
    return dataclasses.replace(robot, sensing=dataclasses.replace(robot.sensing, mode=want))


def estimate_noise(residual: np.ndarray, episode_rows: list[np.ndarray]) -> np.ndarray:
    """White-noise std per joint from second differences inside episodes: 1.4826 MAD(d2) / sqrt(6).

    Smooth structure (model errors, drift, slow ripple) cancels in second differences at control-loop rates;
    sparse jumps (friction reversals) do not move the median.
    """
    parts = [np.diff(residual[rows], n=2, axis=0) for rows in episode_rows if len(rows) > 3]
    if not parts:
        return np.zeros(residual.shape[1])
    d2 = np.concatenate(parts)
    mad = np.median(np.abs(d2 - np.median(d2, axis=0)), axis=0)
    est = 1.4826 * mad / np.sqrt(6.0)
    # A quantised channel at a high rate has most second differences exactly 0 (MAD 0): the RMS of the second
    # differences without their largest 1 % (sparse jumps: friction reversals) is then the estimate.
    a = np.abs(d2)
    keep = a <= np.percentile(a, 99, axis=0)
    rms = np.sqrt(np.sum(np.where(keep, d2**2, 0.0), axis=0) / np.maximum(keep.sum(axis=0), 1)) / np.sqrt(6.0)
    return np.where(mad > 0, est, rms)


def sensor_floor(robot: Robot, kind: str) -> np.ndarray | None:
    """STATIC_FLOOR_COUNTS counts of the robot's stated channel resolution, or None if it states none."""
    s = robot.sensing
    res = s.torque_resolution if kind == "tau" else s.current_resolution
    return None if res is None else STATIC_FLOOR_COUNTS * np.asarray(res, float)


def prepare(rec: Recording, robot: Robot, *, sim: Recording | None = None, holdout: float = 0.3, seed: int = 0,
            n_blocks: int = 40, folds: int = 5, max_rows: int = 30_000, static: bool | None = None,
            workers: int | None = None) -> Prepared:
    """Check the recording against the robot, predict it with the nominal model, and split it."""
    if rec.dof != robot.dof:
        raise DiagnosisError(f"the recording has {rec.dof} joints, robot {robot.id} has {robot.dof}")
    if not 0.0 < holdout < 0.9:
        raise DiagnosisError(f"--holdout must be in (0, 0.9), got {holdout}")
    kind, measured, factor, unit = channel_of(rec, robot)
    N, n = rec.q.shape
    q = np.asarray(rec.q, float)
    qd = np.asarray(rec.qd, float)
    ep_rows = _episode_rows(rec.episode)
    notes: list[str] = []
    is_static = bool(np.all(np.abs(qd) <= STATIC_VELOCITY)) if static is None else bool(static)
    qdd_derived = False
    if is_static:
        qd = np.zeros_like(q)
        qdd = np.zeros_like(q)
    else:
        if rec.qdd is None:
            rec = derive_missing(rec, ("qdd",))
        qd = np.asarray(rec.qd, float)
        qdd = np.asarray(rec.qdd, float)
        qdd_derived = "qdd" in rec.derived
    derived = sorted(c for c in ("qd", "qdd") if c in rec.derived and not (is_static and c == "qdd"))
    if derived and rec.derivation is not None:
        notes.append(f"the recording has no {', '.join(derived)}: derived from the joint positions "
                     f"({derivation_text(rec.derivation)})")
    gravity = np.asarray(rec.gravity, float)
    load_mass = np.zeros(N) if rec.load_mass is None else np.asarray(rec.load_mass, float)
    load_com = np.zeros((N, 3)) if rec.load_com is None else np.asarray(rec.load_com, float)
    has_wrench = rec.wrench is not None
    wrench = np.zeros((N, 6)) if rec.wrench is None else np.asarray(rec.wrench, float)
    if not has_wrench:
        notes.append("the recording has no ground-truth wrench (f_*, m_*): the nominal model assumes no contact")
    w = workers if workers is not None else (None if N >= 50_000 else 1)
    tau_nom = rigid_body_torque(robot, robot.model, q, qd, qdd, gravity, load_mass, load_com, wrench, is_static, w)
    if has_wrench and np.any(wrench):
        free = rigid_body_torque(robot, robot.model, q, qd, qdd, gravity, load_mass, load_com, np.zeros((N, 6)),
                                 is_static, w)
    else:
        free = tau_nom
    nominal = tau_nom / factor
    source = "nominal rigid-body model of the robot description on the recording's own poses and motion"
    if sim is not None:
        skind, smeas, _, _ = channel_of(sim, robot)
        if sim.n_samples != N or skind != kind:
            raise DiagnosisError(f"--sim has {sim.n_samples} samples of {skind}, --real {N} of {kind}: the "
                                 "simulated recording must match the real one row by row")
        if not np.allclose(sim.t, rec.t, atol=1e-9, rtol=0):
            raise DiagnosisError("--sim and --real differ in their time stamps: they must match row by row")
        nominal = np.asarray(smeas, float)
        source = "the given simulated recording (--sim), row by row"
    block, hold, fold = split_blocks(N, n_blocks, holdout, folds, seed)
    stride = max(1, int(np.ceil(N / max_rows)))
    rows = np.arange(0, N, stride)
    resid = measured - nominal
    if is_static:
        noise = sensor_floor(robot, kind)
        method = (f"{STATIC_FLOOR_COUNTS:g} counts of the datasheet resolution (static recording: no temporal "
                  "structure to estimate the noise from)" if noise is not None else
                  "unknown (static recording and no datasheet resolution)")
    else:
        noise = estimate_noise(resid, ep_rows)
        method = "second differences of the residual inside episodes (1.4826 MAD / sqrt 6)"
    return Prepared(
        robot=robot, rec=rec, kind=kind, unit=unit, factor=factor, static=is_static, t=np.asarray(rec.t, float),
        episode=np.asarray(rec.episode), q=q, qd=qd, qdd=qdd, qdd_derived=qdd_derived, gravity=gravity,
        load_mass=load_mass, load_com=load_com, wrench=wrench, has_wrench=has_wrench, measured=measured,
        nominal=nominal, nominal_tau=tau_nom, nominal_free_tau=free, nominal_source=source, block=block,
        holdout=hold, fold=fold, rows=rows, noise=noise, noise_method=method, n_blocks=int(block.max()) + 1,
        folds=folds, seed=seed, notes=notes,
    )


def derivation_text(derivation: Any) -> str:
    """One line saying how a recording's qd/qdd were derived (its `derivation` record)."""
    from service.physics.derivatives import DerivationInfo

    parts = derivation.get("parts") if isinstance(derivation, Mapping) else None
    records = parts if isinstance(parts, list) else [derivation]
    try:
        return "; ".join("recorded" if r is None else DerivationInfo.from_dict(r).describe() for r in records)
    except (WrenchError, TypeError, AttributeError):
        return f"derivation record {derivation!r}"


def _episode_rows(episode: np.ndarray) -> list[np.ndarray]:
    cuts = np.flatnonzero(np.diff(np.asarray(episode)) != 0) + 1
    return np.split(np.arange(len(episode)), cuts)


def split_blocks(N: int, n_blocks: int, holdout: float, folds: int, seed: int
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Block id [N], held-out mask [N] and CV fold [N] (-1 held out) of contiguous time blocks."""
    B = int(max(2 * folds, min(n_blocks, N // 20 if N >= 40 * folds else 2 * folds)))
    B = max(2, min(B, N))
    block = np.minimum((np.arange(N) * B) // N, B - 1)
    rng = np.random.default_rng([seed, 7])
    n_hold = int(np.clip(round(holdout * B), 1, B - folds))
    hold_blocks = np.sort(rng.choice(B, size=n_hold, replace=False))
    is_hold = np.isin(np.arange(B), hold_blocks)
    fit_blocks = np.flatnonzero(~is_hold)
    fold_of_block = np.full(B, -1)
    # Contiguous folds (each a run of consecutive fitting blocks): a candidate must predict a stretch of the
    # recording it has not seen, not interpolate between neighbouring blocks (which would reward any smooth-in-time
    # curve, e.g. a drift fitted to slow structure of another cause).
    fold_of_block[fit_blocks] = (np.arange(len(fit_blocks)) * folds) // len(fit_blocks)
    return block, is_hold[block], fold_of_block[block]
