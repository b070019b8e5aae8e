"""The candidate library: every effect of the digital twin that can explain a residual, as regression columns.

Each candidate turns one effect of `service.sim.effects` into columns X with residual ≈ X·θ (in the recorded
channel's unit), linear in θ given the recorded state; the nonlinear parameters (a Stribeck velocity, a drift time
constant, a Dahl presliding distance) are chosen on a grid. Linearisations are about the nominal model:

| effect | columns (per joint k unless said) | θ |
|---|---|---|
| coulomb | sign(qd_k) (the twin's tanh(qd / 1e-3)) | tau_c |
| viscous | qd_k | b |
| stribeck | sign(qd_k), exp(-(qd_k/vs)²)·sign(qd_k), vs on a grid | fc, fs - fc |
| load_friction | abs(tau_k)·sign(qd_k), sign(qd_k) | mu, tau_c |
| backlash | Dahl torque u(x0) of the joint path (x0 on a grid); -dtau/dq_k · play lead | Fc, b/2 |
| elasticity | -dtau/dq_k · tau_k (tau/K enters q), all joints | 1/K |
| zero_offset | dtau/dq_k (RNEA derivatives), all joints | offset |
| mass_error | Y_k·pi_k, Y_k·d pi_k/d c (joint-torque regressor of link k), all joints | e, d |
| payload_error | payload regressor: unit mass and first moment at the flange, all joints | rel, dm, d, dm·d |
| link_length | finite-difference sensitivity of the rigid-body torque, all joints | delta |
| base_tilt | g(q; e_x × g), g(q; e_y × g) (gravity torque is linear in gravity) | theta·cos az, theta·sin az |
| time_shift | -d(nominal)/dt, all joints | dt |
| sensor_offset | 1 | offset |
| sensor_gain | nominal channel | gain - 1 |
| current_constant | nominal current (motor-current robots) | 1/((1+kt)(1+gear)) - 1 |
| drift | 1 - exp(-(t - t0)/T), T on a grid | A |
| gear_ripple | sin(z q_k), cos(z q_k), z on a grid of the periods the recording shows (`ripple`) | A cos φ, A sin φ |

Every coefficient has a plausible scale (from the ranges the effect library documents for its random draws): it
sets a weak ridge prior (3 scales) and the identifiability test (posterior std below 5 % of the scale).
Noise, quantisation, current ripple and commutation are not candidates: they are the sensor floor (zero-mean,
random) or effects the library does not model (see the report's notes). A gear ripple periodic in the joint angle
is (`gear_ripple`, see `service.diagnosis.ripple`), at the periods the recording resolves.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin

from service.diagnosis.data import Prepared, time_derivative, twin_robot
from service.diagnosis.ripple import gear_ripple
from service.sim.effects.base import Effect
from service.sim.effects.drive import CurrentConstant
from service.sim.effects.encoder import ARCMIN, Backlash, Elasticity, ZeroOffset, play_operator
from service.sim.effects.friction import V_SMOOTH, Coulomb, LoadFriction, Stribeck, Viscous
from service.sim.effects.model import BaseTilt, LinkLength, MassError, PayloadError, joint_ids
from service.sim.effects.presets import spec_float
from service.sim.effects.sensor import Drift, SensorGain, SensorOffset, TimeShift, channel_range
from service.sim.engine import model_with_payload

#: Weak ridge prior: prior std = PRIOR_WIDTH × plausible scale.
PRIOR_WIDTH = 3.0
#: A coefficient is identifiable when its posterior std is below this fraction of its plausible scale.
IDENTIFIABLE_FRACTION = 0.05

STRIBECK_GRID = tuple(float(v) for v in np.geomspace(0.003, 0.15, 11))  # x velocity limit
DAHL_GRID = tuple(float(v) for v in np.geomspace(0.0004, 0.012, 12))  # presliding distance, rad (m)
DRIFT_GRID = (30.0, 60.0, 120.0, 300.0, 600.0, 1200.0, 1800.0, 3600.0, 7200.0, 14400.0)  # s
PLAY_HALF_WIDTH = 1.0 * ARCMIN  # shape of the play column (its coefficient scales it)
#: Candidates selected joint by joint: each coefficient acts on its own joint's channel (backlash's play column,
#: dtau/dq_k times the lead, reaches the other joints too, but belongs to joint k).
OWN_JOINT = ("coulomb", "viscous", "stribeck", "load_friction", "backlash", "sensor_offset", "sensor_gain",
             "current_constant", "drift", "gear_ripple")
#: Coefficient label prefixes that are physically >= 0: friction opposes motion, a stiffness is positive, play and
#: hysteresis have a size (the Stribeck breakaway level is above the sliding one).
NONNEG = {"coulomb": ("j", "held_"), "viscous": ("j",), "stribeck": ("fc_", "dfs_"), "load_friction": ("mu_", "tau_c_"),
          "backlash": ("torque_",), "elasticity": ("inv_k_",)}


@dataclass
class Context:
    """Features of the subsample rows the columns are built on (torque domain unless said)."""

    prep: Prepared
    rows: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    gravity: np.ndarray
    load_mass: np.ndarray
    load_com: np.ndarray
    wrench: np.ndarray
    tau: np.ndarray  # nominal rigid-body torque with the recorded wrench
    tau_meas: np.ndarray  # measured channel in torque units
    chan: np.ndarray  # nominal channel
    sign: np.ndarray  # friction direction tanh(qd / V_SMOOTH)
    dtau_dq: np.ndarray  # [R, n, n]: d tau_j / d q_k
    regressor: np.ndarray  # [R, n, 10 n] bare-robot joint-torque regressor
    full_rows: dict[str, np.ndarray] = field(default_factory=dict)  # cached all-row quantities

    @property
    def R(self) -> int:
        return int(self.rows.shape[0])


class Pool:
    """Regression columns in the channel's unit: cross-joint [R, n] or one joint's [R]."""

    def __init__(self, R: int, n: int, factor: np.ndarray):
        self.R, self.n, self.factor = R, n, factor
        self.cross: dict[int, np.ndarray] = {}
        self.single: dict[int, tuple[int, np.ndarray]] = {}
        self.count = 0

    def add_cross(self, values_tau: np.ndarray, channel: bool = False) -> int:
        v = np.asarray(values_tau, float)
        v = v if channel else v / self.factor
        self.cross[self.count] = v
        self.count += 1
        return self.count - 1

    def add_joint(self, j: int, values_tau: np.ndarray, channel: bool = False) -> int:
        v = np.asarray(values_tau, float)
        v = v if channel else v / self.factor[j]
        self.single[self.count] = (j, v)
        self.count += 1
        return self.count - 1

    def active(self, j: int) -> list[int]:
        """Column ids that are non-zero (may be) at joint j, ascending."""
        ids = [c for c in self.cross]
        ids += [c for c, (jj, _) in self.single.items() if jj == j]
        return sorted(ids)

    def values(self, c: int, j: int) -> np.ndarray:
        if c in self.cross:
            return self.cross[c][:, j]
        jj, v = self.single[c]
        return v if jj == j else np.zeros(self.R)


@dataclass
class Candidate:
    """One effect as regression columns: `columns(choice)` in coefficient order, `labels`, `scales`.

    grid: None, or ("joint", values [n, G]) — one grid index per joint — or ("scalar", values [G]).
    to_effect(coef, gridvals) builds the twin's effect (None: `direct` gives its contribution); q_shift(coef,
    gridvals) gives q_true - q_measured for encoder effects (all rows); params(coef, gridvals) the effect's
    parameters by spec key.
    """

    name: str
    labels: list[str]
    scales: np.ndarray
    columns: Callable[[Any], list[int]]
    to_effect: Callable[[np.ndarray, Any], Effect | None]
    params: Callable[[np.ndarray, Any], dict[str, float]]
    grid: tuple[str, np.ndarray] | None = None
    grid_label: str = ""
    q_shift: Callable[[np.ndarray, Any], np.ndarray] | None = None
    #: A contribution added to the twin's channel on every row, for candidates the simulator cannot express.
    direct: Callable[[np.ndarray, Any], np.ndarray] | None = None
    #: Parameter keys (prefixes) the data never identifies, whatever their interval.
    unidentified: tuple[str, ...] = ()
    #: The text spec of a fit when `to_effect` gives no effect (candidates the twin adds directly).
    spec: Callable[[np.ndarray, Any], str] | None = None
    #: Grid candidates: the columns at joint j (channel unit, fit rows) for arbitrary grid values [V] -> [V, R, k]
    #: (scalar grids: j is ignored, [V, R]); used to refine the grid value between grid points.
    fine: Callable[[int, np.ndarray], np.ndarray] | None = None
    notes: list[str] = field(default_factory=list)
    #: Names of candidates this one cannot be told apart from on this recording (same columns).
    equivalent: list[str] = field(default_factory=list)
    #: For own-joint candidates (every coefficient belongs to one joint): the joint of each coefficient.
    coef_joint: np.ndarray | None = None
    #: Coefficients that are physically >= 0 (friction levels, compliance, play): a joint whose fit makes one of them
    #: clearly negative is not an explanation by this effect.
    nonneg: np.ndarray | None = None

    @property
    def p(self) -> int:
        return len(self.labels)

    def default_choice(self) -> Any:
        if self.grid is None:
            return None
        kind, vals = self.grid
        return np.zeros(vals.shape[0], dtype=int) if kind == "joint" else 0

    def grid_values(self, choice: Any) -> Any:
        if self.grid is None:
            return None
        kind, vals = self.grid
        if kind == "joint":
            return vals[np.arange(vals.shape[0]), np.asarray(choice, int)]
        return float(vals[int(choice)])


@dataclass
class Unavailable:
    name: str
    reason: str


# --- features -----------------------------------------------------------------------------------------------------

def build_context(prep: Prepared) -> Context:
    """Features on the fit subsample: derivatives of the rigid-body torque, the regressor, friction direction."""
    rows = prep.rows
    robot = prep.robot
    q, qd, qdd = prep.q[rows], prep.qd[rows], prep.qdd[rows]
    g, pm, pc, F = prep.gravity[rows], prep.load_mass[rows], prep.load_com[rows], prep.wrench[rows]
    R, n = q.shape
    dtau = np.empty((R, n, n))
    Y = np.empty((R, n, 10 * (robot.model.njoints - 1)))
    keys = np.concatenate([pm[:, None], pc], axis=1)
    uniq, inverse = np.unique(keys, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    bare = robot.model.copy()
    bare_data = bare.createData()
    for gi, key in enumerate(uniq):
        model = model_with_payload(robot, robot.model, float(key[0]), key[1:])
        data = model.createData()
        fr = model.frames[model.getFrameId("flange")]
        fext = pin.StdVec_Force()
        for _ in range(model.njoints):
            fext.append(pin.Force.Zero())
        for i in np.flatnonzero(inverse == gi):
            model.gravity.linear = g[i]
            fext[fr.parentJoint] = fr.placement.act(pin.Force(F[i, :3], F[i, 3:]))
            out = pin.computeRNEADerivatives(model, data, q[i], qd[i], qdd[i], fext)
            dtau[i] = out[0]
    for i in range(R):
        bare.gravity.linear = g[i]
        Y[i] = pin.computeJointTorqueRegressor(bare, bare_data, q[i], qd[i], qdd[i])
    return Context(
        prep=prep, rows=rows, q=q, qd=qd, qdd=qdd, gravity=g, load_mass=pm, load_com=pc, wrench=F,
        tau=prep.nominal_tau[rows], tau_meas=prep.measured[rows] * prep.factor, chan=prep.nominal[rows],
        sign=np.tanh(qd / V_SMOOTH), dtau_dq=dtau, regressor=Y,
    )


def rigid_torque(robot: Any, base_model: pin.Model, ctx: Context, gravity: np.ndarray, *, motion: bool = True,
                 contact: bool = True) -> np.ndarray:
    """RNEA of `base_model` plus the declared payload at the context rows (the engine's rigid_body_torque, leaner).

    gravity [R, 3]; motion=False drops qd and qdd, contact=False the recorded wrench.
    """
    R, n = ctx.q.shape
    out = np.empty((R, n))
    keys = np.concatenate([ctx.load_mass[:, None], ctx.load_com], axis=1)
    uniq, inverse = np.unique(keys, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    zeros = np.zeros(n)
    for gi, key in enumerate(uniq):
        model = model_with_payload(robot, base_model, float(key[0]), key[1:])
        data = model.createData()
        fr = model.frames[model.getFrameId("flange")]
        fext = pin.StdVec_Force()
        for _ in range(model.njoints):
            fext.append(pin.Force.Zero())
        last = None
        for i in np.flatnonzero(inverse == gi):
            if last is None or not (gravity[i] == last).all():
                model.gravity.linear = gravity[i]
                last = gravity[i]
            v, a = (ctx.qd[i], ctx.qdd[i]) if motion else (zeros, zeros)
            if contact:
                fext[fr.parentJoint] = fr.placement.act(pin.Force(ctx.wrench[i, :3], ctx.wrench[i, 3:]))
                out[i] = pin.rnea(model, data, ctx.q[i], v, a, fext)
            else:
                out[i] = pin.rnea(model, data, ctx.q[i], v, a)
    return out


def dahl_shapes(q: np.ndarray, x0: np.ndarray) -> np.ndarray:
    """Unit-level Dahl torques [G, N, n] along the path q [N, n] for presliding distances x0 [G] (from 0).

    `encoder.dahl_torque` with Fc = 1 for every x0 at once: u_k = s + (u_{k-1} - s) exp(-|dq| / x0), s = sign(dq).
    """
    dq = np.diff(q, axis=0)
    decay = np.exp(-np.abs(dq)[None, :, :] / np.asarray(x0, float)[:, None, None])  # [G, N-1, n]
    s = np.sign(dq)
    out = np.zeros((len(x0), q.shape[0], q.shape[1]))
    u = np.zeros((len(x0), q.shape[1]))
    for i in range(dq.shape[0]):
        u = s[i] + (u - s[i]) * decay[:, i]
        out[:, i + 1] = u
    return out


def _prismatic(prep: Prepared) -> np.ndarray:
    return prep.robot.is_prismatic


def _jkeys(prefix: str, n: int) -> list[str]:
    return [f"{prefix}j{k + 1}" for k in range(n)]


def _per_joint_params(key: str, values: np.ndarray, default: float = 0.0) -> dict[str, float]:
    return {f"{key}j{k + 1}": float(v) for k, v in enumerate(values) if v != default}


# --- the candidates ------------------------------------------------------------------------------------------------

def build_candidates(ctx: Context, pool: Pool) -> tuple[list[Candidate], list[Unavailable]]:
    """Every candidate the recording can inform, and those it cannot (with the reason)."""
    prep = ctx.prep
    robot = prep.robot
    n = prep.dof
    eff = robot.effort_limit.astype(float)
    vmax = robot.velocity_limit.astype(float)
    rng_chan = channel_range(twin_robot(robot, prep.kind)).astype(float)  # the recorded channel's range
    cands: list[Candidate] = []
    off: list[Unavailable] = []
    moving = not prep.static
    if not moving:
        off.append(Unavailable("viscous", "static recording: settled poses have no joint velocity"))
        off.append(Unavailable("time_shift", "static recording: settled poses do not change over a few ms"))
        for name in ("stribeck", "backlash"):
            off.append(Unavailable(name, "static recording: only the friction held at rest in the approach "
                                         "direction shows, the same column for every friction and hysteresis "
                                         "effect; it is fitted as 'coulomb' or, load-dependent, 'load_friction'"))
        cands += _held_friction(ctx, pool, eff)
    else:
        s = ctx.sign
        ids = [pool.add_joint(j, s[:, j]) for j in range(n)]
        cands.append(Candidate(
            "coulomb", _jkeys("", n), 0.03 * eff, lambda ch, ids=ids: ids,
            lambda c, g: Coulomb(tau_c=tuple(map(spec_float, c))),
            lambda c, g: _per_joint_params("", c)))
        ids = [pool.add_joint(j, ctx.qd[:, j]) for j in range(n)]
        cands.append(Candidate(
            "viscous", _jkeys("", n), 0.02 * eff / (0.5 * vmax), lambda ch, ids=ids: ids,
            lambda c, g: Viscous(b=tuple(map(spec_float, c))),
            lambda c, g: _per_joint_params("", c)))
        cands.append(_stribeck(ctx, pool, eff, vmax))
        ida = [pool.add_joint(j, np.abs(ctx.tau[:, j]) * s[:, j]) for j in range(n)]
        idc = [pool.add_joint(j, s[:, j]) for j in range(n)]
        cands.append(Candidate(
            "load_friction", _jkeys("mu_", n) + _jkeys("tau_c_", n),
            np.concatenate([np.full(n, 0.1), 0.01 * eff]), lambda ch, ida=ida, idc=idc: ida + idc,
            lambda c, g: LoadFriction(mu=tuple(map(spec_float, c[:n])), tau_c=tuple(map(spec_float, c[n:]))),
            lambda c, g: _per_joint_params("mu_", c[:n]) | _per_joint_params("tau_c_", c[n:])))
        cands.append(_backlash(ctx, pool, eff))
        dcdt = time_derivative(prep.nominal, prep.t, prep.episode_slices())
        ctx.full_rows["dcdt"] = dcdt
        idt = pool.add_cross(-dcdt[ctx.rows], channel=True)
        cands.append(Candidate(
            "time_shift", ["dt"], np.array([0.004]), lambda ch, idt=idt: [idt],
            lambda c, g: TimeShift(dt=spec_float(c[0])), lambda c, g: {"dt": float(c[0])}))
    # Encoder effects: tau(q_true) with q_true = q_measured + shift.
    D = ctx.dtau_dq
    ids = [pool.add_cross(D[:, :, k]) for k in range(n)]
    scale_off = np.where(_prismatic(prep), 1e-4, np.deg2rad(0.05))
    cands.append(Candidate(
        "zero_offset", _jkeys("", n), scale_off, lambda ch, ids=ids: ids,
        lambda c, g: ZeroOffset(offset=tuple(map(spec_float, c))), lambda c, g: _per_joint_params("", c),
        q_shift=lambda c, g: np.broadcast_to(c, prep.q.shape)))
    ids = [pool.add_cross(-D[:, :, k] * ctx.tau_meas[:, k][:, None]) for k in range(n)]

    def elastic_effect(c: np.ndarray, g: Any) -> Effect:
        k = np.where(c > 1e-12, 1.0 / np.maximum(c, 1e-12), np.inf)
        return Elasticity(k=tuple(float("inf") if not np.isfinite(v) else spec_float(v) for v in k))

    def elastic_params(c: np.ndarray, g: Any) -> dict[str, float]:
        return {f"j{k + 1}": (1.0 / v if v > 0 else float("inf")) for k, v in enumerate(c) if v != 0.0}

    cands.append(Candidate(
        "elasticity", _jkeys("inv_k_", n), 0.02 / eff, lambda ch, ids=ids: ids, elastic_effect, elastic_params,
        q_shift=lambda c, g: -(prep.measured * prep.factor) * np.maximum(c, 0.0),
        notes=["fitted as the compliance 1/K (N·m per rad of deflection inverted); K = inf is a rigid joint"]))
    cands.append(_mass_error(ctx, pool))
    cands.append(_payload_error(ctx, pool))
    cands.append(_link_length(ctx, pool))
    cands.append(_base_tilt(ctx, pool))
    # Sensor effects, in the channel's unit.
    ids = [pool.add_joint(j, np.ones(ctx.R), channel=True) for j in range(n)]
    cands.append(Candidate(
        "sensor_offset", _jkeys("", n), 0.003 * rng_chan, lambda ch, ids=ids: ids,
        lambda c, g: SensorOffset(offset=tuple(map(spec_float, c))), lambda c, g: _per_joint_params("", c)))
    ids = [pool.add_joint(j, ctx.chan[:, j], channel=True) for j in range(n)]
    if robot.sensing_mode == "motor_current" and prep.kind == "cur":
        cands.append(Candidate(
            "current_constant", _jkeys("", n), np.full(n, 0.05), lambda ch, ids=ids: ids,
            lambda c, g: CurrentConstant(kt=tuple(spec_float(1.0 / (1.0 + v) - 1.0) for v in c), gear=(0.0,) * n),
            lambda c, g: _per_joint_params("kt_", 1.0 / (1.0 + c) - 1.0),
            equivalent=["sensor_gain"],
            notes=["a torque-constant error scales the current exactly as a sensor gain does (gain = 1 / (1 + kt)): "
                   "one column set, reported once; K_T and gear-ratio errors only as their product (kt)"]))
        off.append(Unavailable("sensor_gain", "on a motor-current recording a sensor gain and a torque-constant "
                                              "error are the same column: fitted once, as current_constant"))
    else:
        cands.append(Candidate(
            "sensor_gain", _jkeys("", n), np.full(n, 0.02), lambda ch, ids=ids: ids,
            lambda c, g: SensorGain(gain=tuple(spec_float(1.0 + v) for v in c)),
            lambda c, g: _per_joint_params("", 1.0 + c, 1.0)))
        off.append(Unavailable("current_constant", f"{robot.id} records joint torques, not motor currents"))
    cands.append(_drift(ctx, pool, rng_chan))
    ripple = gear_ripple(ctx, pool, eff)
    if ripple is not None:
        cands.append(ripple)
    else:
        off.append(Unavailable("gear_ripple", "static recording: a few settled poses sample a torque periodic in "
                                               "the joint angle too sparsely to tell it from the pose-to-pose spread"))
    for c in cands:
        if c.name in OWN_JOINT:
            c.coef_joint = np.array([int(lab.rsplit("j", 1)[1]) - 1 for lab in c.labels])
        if c.name in NONNEG:
            c.nonneg = np.array([any(lab.startswith(p) for p in NONNEG[c.name]) for lab in c.labels])
    return cands, off


def infer_approach(q: np.ndarray) -> np.ndarray:
    """Approach direction of each static pose [N, n]: sign(q_i - q_(i-1)), the previous sign when a pose repeats.

    A static recording lists its poses in the order the robot visited them (t increasing), and each pose was
    reached by moving from the one before: that move's direction is the sign of the friction the drive holds. The
    first pose's approach is unknown (0).
    """
    s = np.sign(np.diff(q, axis=0))
    out = np.zeros_like(q)
    last = np.zeros(q.shape[1])
    for i in range(s.shape[0]):
        last = np.where(s[i] != 0, s[i], last)
        out[i + 1] = last
    return out


def _held_friction(ctx: Context, pool: Pool, eff: np.ndarray) -> list[Candidate]:
    """Static recordings: the friction held at rest in the approach direction (coulomb), optionally load-dependent."""
    prep = ctx.prep
    n = prep.dof
    approach = infer_approach(prep.q)
    ctx.full_rows["approach"] = approach
    ids = [pool.add_joint(j, approach[ctx.rows, j]) for j in range(n)]
    load = np.abs(prep.nominal_tau) * approach
    idl = [pool.add_joint(j, load[ctx.rows, j]) for j in range(n)]
    note = ("static recording: the friction a drive holds at rest is some fraction of its breakaway level, signed "
            "by the approach direction (inferred from the order of the poses); only its mean (held_j) is identified. "
            "Coulomb, Stribeck, load-dependent friction and hysteresis give the same column. The spec doubles the "
            "held values, which assumes a uniformly random settling fraction: the levels themselves are not "
            "identified")

    def coulomb_params(c: np.ndarray, g: Any) -> dict[str, float]:
        return _per_joint_params("held_", c) | _per_joint_params("", 2.0 * c)

    def load_params(c: np.ndarray, g: Any) -> dict[str, float]:
        return (_per_joint_params("held_mu_", c[n:]) | _per_joint_params("held_", c[:n])
                | _per_joint_params("mu_", 2.0 * c[n:]) | _per_joint_params("tau_c_", 2.0 * c[:n]))

    coulomb = Candidate(
        "coulomb", _jkeys("held_", n), 0.015 * eff, lambda ch: ids, lambda c, g: None, coulomb_params,
        direct=lambda c, g: approach * c / prep.factor, unidentified=("j",),
        spec=lambda c, g: Coulomb(tau_c=tuple(map(spec_float, 2.0 * c))).to_spec(),
        equivalent=["stribeck", "load_friction", "backlash"], notes=[note])
    load = Candidate(
        "load_friction", _jkeys("tau_c_", n) + _jkeys("mu_", n), np.concatenate([0.005 * eff, np.full(n, 0.05)]),
        lambda ch: ids + idl, lambda c, g: None, load_params,
        direct=lambda c, g: (c[:n] + c[n:] * np.abs(prep.nominal_tau)) * approach / prep.factor,
        unidentified=("mu_", "tau_c_"),
        spec=lambda c, g: LoadFriction(mu=tuple(map(spec_float, 2.0 * c[n:])),
                                       tau_c=tuple(map(spec_float, 2.0 * c[:n]))).to_spec(),
        equivalent=["coulomb", "stribeck", "backlash"], notes=[note])
    return [coulomb, load]


def _stribeck(ctx: Context, pool: Pool, eff: np.ndarray, vmax: np.ndarray) -> Candidate:
    n = ctx.prep.dof
    s = ctx.sign
    grid = np.outer(vmax, STRIBECK_GRID)  # [n, G]
    idc = [pool.add_joint(j, s[:, j]) for j in range(n)]
    ide = [[pool.add_joint(j, np.exp(-((np.abs(ctx.qd[:, j]) / grid[j, gi]) ** 2)) * s[:, j])
            for gi in range(grid.shape[1])] for j in range(n)]

    def cols(choice: Any) -> list[int]:
        return idc + [ide[j][int(choice[j])] for j in range(n)]

    def effect(c: np.ndarray, vs: np.ndarray) -> Effect:
        return Stribeck(fc=tuple(map(spec_float, c[:n])), fs=tuple(map(spec_float, c[:n] + c[n:])),
                        vs=tuple(map(spec_float, vs)))

    def params(c: np.ndarray, vs: np.ndarray) -> dict[str, float]:
        out = {}
        for k in range(n):
            if c[k] != 0 or c[n + k] != 0:
                out |= {f"fc_j{k + 1}": float(c[k]), f"fs_j{k + 1}": float(c[k] + c[n + k]),
                        f"vs_j{k + 1}": float(vs[k])}
        return out

    f = ctx.prep.factor

    def fine(j: int, values: np.ndarray) -> np.ndarray:
        e = np.exp(-((np.abs(ctx.qd[:, j])[None, :] / np.asarray(values)[:, None]) ** 2)) * s[:, j]
        return np.stack([np.broadcast_to(s[:, j], e.shape), e], axis=2) / f[j]

    return Candidate("stribeck", _jkeys("fc_", n) + _jkeys("dfs_", n),
                     np.concatenate([0.03 * eff, 0.015 * eff]), cols, effect, params, grid=("joint", grid),
                     grid_label="vs", fine=fine)


def _backlash(ctx: Context, pool: Pool, eff: np.ndarray) -> Candidate:
    prep = ctx.prep
    n = prep.dof
    grid = np.tile(np.asarray(DAHL_GRID), (n, 1))
    u = np.zeros((len(DAHL_GRID), prep.n, n))
    lead = np.zeros((prep.n, n))
    for rows in prep.episode_slices():
        qe = prep.q[rows]
        u[:, rows] = dahl_shapes(qe, np.asarray(DAHL_GRID))
        if len(rows) > 1:
            lead[rows] = (qe - play_operator(qe, np.full(n, PLAY_HALF_WIDTH))) / PLAY_HALF_WIDTH
    ctx.full_rows["play_lead"] = lead
    r = ctx.rows
    idd = [[pool.add_joint(j, u[gi, r, j]) for gi in range(len(DAHL_GRID))] for j in range(n)]
    D = ctx.dtau_dq
    idp = [pool.add_cross(-D[:, :, k] * lead[r, k][:, None]) for k in range(n)]

    def cols(choice: Any) -> list[int]:
        return [idd[j][int(choice[j])] for j in range(n)] + idp

    def effect(c: np.ndarray, x0: np.ndarray) -> Effect:
        return Backlash(width=tuple(spec_float(max(2.0 * v, 0.0)) for v in c[n:]),
                        torque=tuple(spec_float(max(v, 0.0)) for v in c[:n]), x0=tuple(map(spec_float, x0)))

    def params(c: np.ndarray, x0: np.ndarray) -> dict[str, float]:
        out = {}
        for k in range(n):
            if c[k] != 0:
                out |= {f"torque_j{k + 1}": float(c[k]), f"x0_j{k + 1}": float(x0[k])}
            if c[n + k] != 0:
                out[f"width_j{k + 1}"] = float(2.0 * c[n + k])
        return out

    def shift(c: np.ndarray, x0: np.ndarray) -> np.ndarray:
        hw = np.maximum(c[n:], 0.0)
        out = np.zeros_like(prep.q)
        if not np.any(hw > 0):
            return out
        for rows in prep.episode_slices():
            qe = prep.q[rows]
            out[rows] = -(qe - play_operator(qe, np.maximum(hw, 1e-12)))
        return out

    f = prep.factor

    def fine(j: int, values: np.ndarray) -> np.ndarray:
        uu = np.zeros((len(values), prep.n))
        for rows in prep.episode_slices():
            uu[:, rows] = dahl_shapes(prep.q[rows][:, [j]], np.asarray(values))[:, :, 0]
        play = np.broadcast_to(-D[:, j, j] * lead[r, j], (len(values), len(r)))
        return np.stack([uu[:, r], play], axis=2) / f[j]

    return Candidate("backlash", _jkeys("torque_", n) + _jkeys("half_width_", n),
                     np.concatenate([0.01 * eff, np.full(n, 0.75 * ARCMIN)]), cols, effect, params,
                     grid=("joint", grid), grid_label="x0", q_shift=shift, fine=fine,
                     notes=["play: linearised lead of the motor over the link (its torque effect is dtau/dq·b/2, "
                            "often below the sensor floor); hysteresis: Dahl torque, presliding x0 on a grid"])


def _mass_error(ctx: Context, pool: Pool) -> Candidate:
    robot = ctx.prep.robot
    model = robot.model
    n = ctx.prep.dof
    Y = ctx.regressor
    jids = joint_ids(model)
    ids_e, ids_d = [], []
    for jid in jids:
        I0 = model.inertias[jid]
        pi0 = I0.toDynamicParameters()
        ids_e.append(pool.add_cross(Y[:, :, 10 * (jid - 1):10 * jid] @ pi0))
        row = []
        for a in range(3):
            d = np.zeros(3)
            d[a] = 1e-4
            plus = pin.Inertia(I0.mass, I0.lever + d, I0.inertia).toDynamicParameters()
            minus = pin.Inertia(I0.mass, I0.lever - d, I0.inertia).toDynamicParameters()
            row.append(pool.add_cross(Y[:, :, 10 * (jid - 1):10 * jid] @ ((plus - minus) / 2e-4)))
        ids_d.append(row)
    labels = _jkeys("mass_", n) + [f"com_{ax}_j{k + 1}" for ax in "xyz" for k in range(n)]
    order = ids_e + [ids_d[k][a] for a in range(3) for k in range(n)]
    scales = np.concatenate([np.full(n, 0.05), np.full(3 * n, 0.005)])

    def effect(c: np.ndarray, g: Any) -> Effect:
        return MassError(mass=tuple(spec_float(max(v, -0.9)) for v in c[:n]),
                         com_x=tuple(map(spec_float, c[n:2 * n])), com_y=tuple(map(spec_float, c[2 * n:3 * n])),
                         com_z=tuple(map(spec_float, c[3 * n:])))

    def params(c: np.ndarray, g: Any) -> dict[str, float]:
        return {lab: float(v) for lab, v in zip(labels, c, strict=True) if v != 0.0}

    massless = [k + 1 for k, jid in enumerate(jids) if model.inertias[jid].mass == 0.0]
    notes = ["only combinations of link masses and first moments that change the joint torques are identifiable "
             "(the base parameters); each coefficient's identifiability is tested on its own"]
    if massless:
        notes.append(f"links {massless} are massless in the description: their relative mass error does nothing")
    return Candidate("mass_error", labels, scales, lambda ch: order, effect, params, notes=notes)


def _point_params(placement: pin.SE3, m: float, h: np.ndarray) -> np.ndarray:
    """Dynamic parameters (joint frame) of a point mass m with first moment h (flange frame)."""
    return placement.act(pin.Inertia(m, h / m, np.zeros((3, 3)))).toDynamicParameters()


def _payload_error(ctx: Context, pool: Pool) -> Candidate:
    robot = ctx.prep.robot
    model = robot.model
    fr = model.frames[model.getFrameId("flange")]
    jid = fr.parentJoint
    Yn = ctx.regressor[:, :, 10 * (jid - 1):10 * jid]
    pm, pc = ctx.load_mass, ctx.load_com
    keys = np.concatenate([pm[:, None], pc], axis=1)
    uniq, inverse = np.unique(keys, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    R, n = ctx.R, ctx.prep.dof
    Tm = np.zeros((R, n))
    Th = np.zeros((R, n, 3))
    for gi, key in enumerate(uniq):
        m0 = max(float(key[0]), 1e-3)
        h0 = m0 * key[1:] if key[0] > 0 else np.zeros(3)
        sel = inverse == gi
        em = 1e-4 * m0
        dpm = (_point_params(fr.placement, m0 + em, h0) - _point_params(fr.placement, m0 - em, h0)) / (2 * em)
        Tm[sel] = Yn[sel] @ dpm
        for a in range(3):
            dh = np.zeros(3)
            dh[a] = 1e-5
            dph = (_point_params(fr.placement, m0, h0 + dh) - _point_params(fr.placement, m0, h0 - dh)) / 2e-5
            Th[sel, :, a] = Yn[sel] @ dph
    Tmc = Tm + np.einsum("rja,ra->rj", Th, pc)
    ids = [pool.add_cross(pm[:, None] * Tmc), pool.add_cross(Tmc)]
    ids += [pool.add_cross(pm[:, None] * Th[:, :, a]) for a in range(3)]
    ids += [pool.add_cross(Th[:, :, a]) for a in range(3)]
    # A description without a rated payload (a URDF sidecar's default 0): a tenth of the arm's own mass, the usual
    # payload-to-weight ratio of serial arms, so the prior stays finite.
    mp = robot.max_payload_kg if robot.max_payload_kg > 0 else 0.1 * robot.total_mass_kg
    scales = np.array([0.02, 0.01 * mp, 0.005, 0.005, 0.005, 0.01 * mp * 0.05, 0.01 * mp * 0.05, 0.01 * mp * 0.05])
    m_bar = float(np.mean(ctx.prep.load_mass))

    def com(c: np.ndarray) -> np.ndarray:
        denom = m_bar * (1.0 + c[0]) + c[1]
        if denom <= 1e-6:
            return np.zeros(3)
        return (m_bar * c[2:5] + c[5:8]) / denom

    def effect(c: np.ndarray, g: Any) -> Effect:
        d = com(c)
        return PayloadError(rel=spec_float(c[0]), dm=spec_float(c[1]), dx=spec_float(d[0]), dy=spec_float(d[1]),
                            dz=spec_float(d[2]))

    def params(c: np.ndarray, g: Any) -> dict[str, float]:
        d = com(c)
        return {"rel": float(c[0]), "dm": float(c[1]), "dx": float(d[0]), "dy": float(d[1]), "dz": float(d[2])}

    notes = []
    masses = np.unique(ctx.prep.load_mass)
    if len(masses) == 1:
        notes.append("the declared payload never changes: rel and dm act only as m·rel + dm (not separable); "
                     + ("with no declared payload an undeclared mass is indistinguishable from a mass error of the "
                        "last link" if masses[0] == 0 else "its CoM error is identified from the whole first moment"))
    return Candidate("payload_error", ["rel", "dm", "m0_dx", "m0_dy", "m0_dz", "dm_dx", "dm_dy", "dm_dz"], scales,
                     lambda ch: ids, effect, params, notes=notes)


def _link_length(ctx: Context, pool: Pool) -> Candidate:
    prep = ctx.prep
    robot = prep.robot
    n = prep.dof
    step = 1e-3
    ids = []
    for k, jid in enumerate(joint_ids(robot.model)):
        model = robot.model.copy()
        old = model.jointPlacements[jid]
        model.jointPlacements[jid] = pin.SE3(old.rotation.copy(), old.translation + step * LinkLength.direction(old))
        tau = rigid_torque(robot, model, ctx, ctx.gravity, motion=not prep.static)
        ids.append(pool.add_cross((tau - ctx.tau) / step))
        del k
    return Candidate("link_length", _jkeys("", n), np.full(n, 5e-4), lambda ch: ids,
                     lambda c, g: LinkLength(delta=tuple(map(spec_float, c))), lambda c, g: _per_joint_params("", c))


def _base_tilt(ctx: Context, pool: Pool) -> Candidate:
    prep = ctx.prep
    robot = prep.robot
    ids = []
    for axis in (np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])):
        dg = np.cross(axis, ctx.gravity)
        tau = rigid_torque(robot, robot.model, ctx, dg, motion=False, contact=False)
        ids.append(pool.add_cross(tau))

    def angles(c: np.ndarray) -> tuple[float, float]:
        deg = float(np.rad2deg(np.hypot(c[0], c[1])))
        az = float(np.rad2deg(np.arctan2(c[1], c[0])) % 360.0)
        return deg, az

    def effect(c: np.ndarray, g: Any) -> Effect:
        deg, az = angles(c)
        return BaseTilt(deg=spec_float(deg), azimuth_deg=spec_float(az))

    def params(c: np.ndarray, g: Any) -> dict[str, float]:
        deg, az = angles(c)
        return {"deg": deg, "azimuth_deg": az}

    scale = np.deg2rad(1.0)
    notes = ["small-angle fit of theta·(cos az, sin az); a rotation about the gravity vector changes nothing"]
    return Candidate("base_tilt", ["tilt_x", "tilt_y"], np.array([scale, scale]), lambda ch: ids, effect, params,
                     notes=notes)


def _drift(ctx: Context, pool: Pool, rng_chan: np.ndarray) -> Candidate:
    prep = ctx.prep
    n = prep.dof
    t = prep.t[ctx.rows] - prep.t.min()
    grid = np.asarray(DRIFT_GRID)
    ids = [[pool.add_joint(j, 1.0 - np.exp(-t / T), channel=True) for j in range(n)] for T in grid]

    def effect(c: np.ndarray, T: float) -> Effect:
        return Drift(amplitude=tuple(map(spec_float, c)), T=spec_float(T))

    span = float(prep.t.max() - prep.t.min())

    def params(c: np.ndarray, T: float) -> dict[str, float]:
        end = c * (1.0 - np.exp(-span / T))
        return _per_joint_params("", c) | {"T": float(T)} | _per_joint_params("end_", end)

    notes = [f"the recording spans {span:.0f} s: for T well above it only the curve over the recording is "
             "identified (end_j: the offset reached at its end; A/T the initial slope), not A and T apart"]
    return Candidate("drift", _jkeys("", n), 0.001 * rng_chan, lambda ch: ids[int(ch)], effect, params,
                     grid=("scalar", grid), grid_label="T", notes=notes,
                     fine=lambda j, values: 1.0 - np.exp(-t[None, :] / np.asarray(values)[:, None]))
