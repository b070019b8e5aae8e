"""The blind check: random robot, scenario and hidden effects; the diagnosis runs without being told; scores.

Each library case draws a robot, a scenario that suits it, and a hidden set of 0-3 effects from the candidate
library with `Effect.random` parameters; the 'real' recording is simulated with them plus the sensor floor every
real recording has (`noise` and `quantisation` at datasheet level, not scored). Each out-of-library case hides only
a disturbance periodic in time, implemented here, outside the effect library: channel_k += A_k sin(2 pi f t + phi_k)
(a nearby machine's vibration or electrical pick-up at one frequency f of 3-12 Hz), A_k 0.2-1 % of the channel
range. Every candidate of the library is a function of the recorded state or a monotone drift; none is periodic in
time (a gear ripple is periodic in the joint angle, and is a candidate).

The diagnosis sees only the recording (its `effects` metadata is blanked). Scores, per case and pooled:
- precision / recall of the effect names; matching is by equivalence class where the data cannot tell the names
  apart (sensor_gain ≡ current_constant on motor-current robots, identical columns), and 'lenient' also accepts
  mass_error for a hidden payload_error when the declared payload never changes (and vice versa);
- recall counts only hidden effects that are identifiable in the scenario and detectable: friction, backlash and
  time_shift are not identifiable from static poses (no velocity), friction and hysteresis only as the friction
  held at rest in the approach direction (one class), and an effect whose own signature (nominal residual with
  minus without it, no noise) stays below the noise std on every joint is below the sensor floor. Both are
  reported, not hidden;
- top-ranked right: the first named effect is hidden (cases with a detectable hidden effect);
- parameter error: every parameter the diagnosis marks identified (its 95 % interval within about ±10 %) against
  the hidden value; azimuths by angular error in rad;
- gap shrink: 1 - RMS(after)/RMS(before) of the systematic held-out gap (the noise-free 'real' channel minus the
  nominal model, resp. minus the twin with the fitted effects);
- out-of-library cases: 'unexplained' and no effect named.
"""

from __future__ import annotations

import dataclasses
import json
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from service.diagnosis.api import diagnose
from service.recordings import Recording
from service.robots import get_robot, list_robot_ids
from service.robots.robot import Robot
from service.sim.effects.base import EFFECTS, Effect
from service.sim.effects.presets import application_order
from service.sim.effects.sensor import Noise, Quantisation, channel_range, channel_resolution

LIBRARY = ("coulomb", "viscous", "stribeck", "load_friction", "backlash", "elasticity", "zero_offset", "mass_error",
           "payload_error", "link_length", "base_tilt", "time_shift", "sensor_offset", "sensor_gain",
           "current_constant", "drift")
#: An effect is detectable when its own signature's RMS reaches this multiple of the noise std on some joint.
DETECTABLE_SNR = 1.0
PARAM_TOLERANCE = 0.10

#: Scenario sizes of the selftest (kept small: tens of thousands of samples at most) and the robots each suits.
SCENARIO_SIZES: dict[str, tuple[int, tuple[str, ...] | None]] = {
    "excitation": (3, None),
    "tool-gravity": (2, None),
    "palpation": (2, ("psm",)),
    "heavy-payload": (2, ("heavy6",)),
    "calibration-weights": (10, None),
    "unlevelled-base": (100, None),
    "random-wrench": (3000, None),
}
#: Per-robot sizes: heavy6 records excitation at 50 Hz (more episodes for a similar amount of information) and its
#: slow tool-gravity protocol runs long (one repetition).
ROBOT_SIZES = {("heavy6", "excitation"): 20, ("heavy6", "tool-gravity"): 1}


@dataclass(frozen=True)
class PeriodicDisturbance:
    """Out-of-library perturbation: channel_k += amp_k sin(2 pi freq_hz t + phase_k) (not an `Effect`: no twin has it).

    amp [n] in the channel's unit, freq_hz (Hz) the same on every joint, phase [n] (rad); t the recording's time (s).
    Periodic in time, not in the joint angle: no candidate's columns follow it. An out-of-library perturbation is
    anything with `signal(recording) -> [N, n]` added to the recorded channel.
    """

    amp: np.ndarray
    freq_hz: float
    phase: np.ndarray

    name = "periodic_disturbance"

    @staticmethod
    def random(robot: Robot, rng: np.random.Generator) -> PeriodicDisturbance:
        return PeriodicDisturbance(amp=rng.uniform(0.002, 0.01, robot.dof) * channel_range(robot),
                                   freq_hz=float(rng.uniform(3.0, 12.0)), phase=rng.uniform(0, 2 * np.pi, robot.dof))

    def signal(self, rec: Recording) -> np.ndarray:
        """The disturbance [N, n] at the recording's times t [N] (s)."""
        return self.amp * np.sin(2 * np.pi * self.freq_hz * np.asarray(rec.t, float)[:, None] + self.phase)

    def to_spec(self) -> str:
        return (f"periodic_disturbance(freq_hz={self.freq_hz:.3g},"
                + ",".join(f"amp_j{k + 1}={a:.3g}" for k, a in enumerate(self.amp)) + ")")


@dataclass
class Case:
    index: int
    robot: str
    scenario: str
    hidden: list[Any]
    out_of_library: bool
    samples: int = 0
    static: bool = False
    found: list[str] = field(default_factory=list)
    spec_found: str = ""
    verdict: str = ""
    tp: int = 0
    fp: int = 0
    fn: int = 0
    fn_all: int = 0
    tp_lenient: int = 0
    fp_lenient: int = 0
    fn_lenient: int = 0
    top_right: bool | None = None
    status: dict[str, str] = field(default_factory=dict)  # hidden name -> detectable / static / below floor
    params: list[dict[str, Any]] = field(default_factory=list)
    not_identified: list[str] = field(default_factory=list)
    shrink: float | None = None
    #: Static friction: the shrink of the gap without its not-identifiable part (the random settling fraction).
    shrink_identifiable: float | None = None
    not_identifiable_share: float | None = None  # that part's share of the held-out squared gap
    seconds: float = 0.0
    error: str = ""

    def row(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["hidden"] = [h.to_spec() for h in self.hidden]
        return d


def _sensor_floor(robot: Robot, rng: np.random.Generator) -> list[Effect]:
    floor: list[Effect] = [Noise.random(robot, rng)]
    if channel_resolution(robot) is not None:
        floor.append(Quantisation(step=(0.0,) * robot.dof, datasheet=1.0))
    return floor


def noise_std(robot: Robot, floor: list[Effect]) -> np.ndarray:
    s2 = np.zeros(robot.dof)
    for e in floor:
        if isinstance(e, Noise):
            s2 += e.joint("std") ** 2
        elif isinstance(e, Quantisation):
            s2 += e.steps(robot) ** 2 / 12.0
    return np.sqrt(s2)


def _generate(robot: Robot, scenario: str, effects: list[Effect], seed: int, n: int) -> Recording:
    from service.sim.scenarios import get_scenarios, no_progress

    return get_scenarios()[scenario].generate(robot, n, seed, application_order(effects), no_progress)


def _with_channel(rec: Recording, channel: np.ndarray) -> Recording:
    field_name = "cur" if rec.cur is not None else "tau"
    return dataclasses.replace(rec, **{field_name: np.ascontiguousarray(channel)}, effects=None, source="selftest")


def _channel(rec: Recording) -> np.ndarray:
    return np.asarray(rec.cur if rec.cur is not None else rec.tau, float)


def _resim(real: Recording, robot: Robot, effects: list[Effect], seed: int, n: int) -> np.ndarray:
    """The channel of `real`'s scenario re-simulated with `effects` (same trajectory, wrench, payload, seed)."""
    return _channel(_generate(robot, str(real.scenario), effects, seed, n))


def true_params(effect: Effect, robot: Robot, span: float = 0.0) -> dict[str, float]:
    """The hidden effect's parameters under the keys the diagnosis reports them by (span: recording length, s)."""
    name = effect.name
    out: dict[str, float] = {}
    n = robot.dof
    if name == "drift":
        amp = effect.joint("amplitude")
        T = float(effect.T)  # type: ignore[attr-defined]
        out = {f"j{k + 1}": float(a) for k, a in enumerate(amp)} | {"T": T}
        return out | {f"end_j{k + 1}": float(a * (1 - np.exp(-span / T))) for k, a in enumerate(amp)}
    if name == "current_constant":
        f = effect.factor()  # type: ignore[attr-defined]
        return {f"kt_j{k + 1}": float(f[k] - 1.0) for k in range(n)}
    if name == "elasticity":
        return {f"j{k + 1}": float(v) for k, v in enumerate(effect.joint("k"))}
    pj = effect.per_joint_names()
    for fname in pj:
        vals = effect.joint(fname)
        for k, v in enumerate(vals):
            key = f"j{k + 1}" if len(pj) == 1 else f"{fname}_j{k + 1}"
            out[key] = float(v)
    for sname in effect.scalar_names():
        out[sname] = float(getattr(effect, sname))
    return out


def _neutral(name: str, key: str) -> float:
    if name == "sensor_gain":
        return 1.0
    if name == "elasticity":
        return float("inf")
    return 0.0


def _classes(robot: Robot, rec: Recording) -> dict[str, set[str]]:
    """Equivalence classes (strict) of effect names the data cannot tell apart (identical columns)."""
    cls = {name: {name} for name in LIBRARY}
    if robot.sensing_mode == "motor_current":
        cls["sensor_gain"] = cls["current_constant"] = {"sensor_gain", "current_constant"}
    if bool(np.all(np.asarray(rec.qd) == 0.0)):
        held = {"coulomb", "stribeck", "load_friction", "backlash"}
        for name in held:
            cls[name] = held
    return cls


def _lenient(robot: Robot, rec: Recording) -> dict[str, set[str]]:
    cls = _classes(robot, rec)
    mass = np.unique(rec.load_mass) if rec.load_mass is not None else np.zeros(1)
    if len(mass) == 1:
        cls["payload_error"] = cls["payload_error"] | {"mass_error"}
        cls["mass_error"] = cls["mass_error"] | {"payload_error"}
    return cls


def _match(hidden: list[str], found: list[str], cls: dict[str, set[str]]
           ) -> tuple[int, int, set[str], list[list[str]]]:
    """(true positives, false positives, hidden names matched, hidden groups).

    Hidden effects of one class (names the data cannot tell apart) form one group and count once: two friction
    laws in a static recording, or a sensor gain and a torque-constant error on a motor-current robot, are one
    finding. Found names of a matched class are one finding too (not false positives).
    """
    groups: list[list[str]] = []
    for h in hidden:
        c = cls.get(h, {h})
        for g in groups:
            if len(c) > 1 and cls.get(g[0], {g[0]}) == c:
                g.append(h)
                break
        else:
            groups.append([h])
    used: set[str] = set()
    matched: set[str] = set()
    classes: set[str] = set()
    tp = 0
    for g in groups:
        c = cls.get(g[0], {g[0]})
        f = next((f for f in found if f not in used and f in c), None)
        if f is not None:
            used.add(f)
            matched.update(g)
            classes |= c
            tp += 1
    fp = len([f for f in found if f not in used and f not in classes])
    return tp, fp, matched, groups


@dataclass
class Draw:
    robot: Robot
    scenario: str
    n: int
    seed: int
    floor: list[Effect]
    hidden: list[Any]


def draw_case(rng: np.random.Generator, out_of_library: bool,
              sizes: dict[str, tuple[int, tuple[str, ...] | None]] | None = None) -> Draw:
    """The random part of a case: robot, scenario and size, seed, sensor floor and hidden effects.

    sizes: scenario -> (size, robots it suits or None); default SCENARIO_SIZES with the ROBOT_SIZES exceptions.
    """
    robots = list_robot_ids()
    robot = get_robot(str(rng.choice(robots)))
    table = SCENARIO_SIZES if sizes is None else sizes
    scenarios = [s for s, (_, ok) in table.items() if ok is None or robot.id in ok]
    scenario = str(rng.choice(scenarios))
    n = table[scenario][0] if sizes is not None else ROBOT_SIZES.get((robot.id, scenario), table[scenario][0])
    seed = int(rng.integers(0, 2**31 - 1))
    floor = _sensor_floor(robot, rng)
    if out_of_library:
        hidden: list[Any] = [PeriodicDisturbance.random(robot, rng)]
    else:
        pool = [nm for nm in LIBRARY if EFFECTS[nm].sensing is None or robot.sensing_mode in EFFECTS[nm].sensing]
        k = int(rng.integers(0, 4))
        names = sorted(rng.choice(pool, size=k, replace=False).tolist())
        hidden = [EFFECTS[nm].random(robot, rng) for nm in names]
    return Draw(robot, scenario, n, seed, floor, hidden)


def case_recording(draw: Draw) -> tuple[Recording, np.ndarray | None]:
    """The 'real' recording of a case (effects metadata blanked) and its noise-free channel (None: no effect)."""
    robot, scenario, seed = draw.robot, draw.scenario, draw.seed
    lib = [h for h in draw.hidden if isinstance(h, Effect)]
    real = _generate(robot, scenario, lib + draw.floor, seed, draw.n)
    clean = _resim(real, robot, lib, seed, draw.n) if lib else None
    measured = _channel(real)
    if len(lib) != len(draw.hidden):
        extra = sum(h.signal(real) for h in draw.hidden if not isinstance(h, Effect))
        measured = measured + extra
        clean = (clean if clean is not None else _resim(real, robot, [], seed, draw.n)) + extra
    return _with_channel(real, measured), clean


def run_case(index: int, rng: np.random.Generator, *, out_of_library: bool, holdout: float = 0.3,
             verbose: bool = False, sizes: dict[str, tuple[int, tuple[str, ...] | None]] | None = None) -> Case:
    draw = draw_case(rng, out_of_library, sizes)
    robot, scenario, seed, floor, hidden = draw.robot, draw.scenario, draw.seed, draw.floor, draw.hidden
    case = Case(index, robot.id, scenario, hidden, out_of_library)
    t0 = time.perf_counter()
    lib = [h for h in hidden if isinstance(h, Effect)]
    real, clean = case_recording(draw)
    case.samples = real.n_samples
    try:
        report = diagnose(real, robot, holdout=holdout, seed=index)
    except Exception as exc:  # noqa: BLE001 - a failed case is scored as such, the run goes on
        case.error = f"{type(exc).__name__}: {exc}"
        case.seconds = time.perf_counter() - t0
        return case
    d = report.data
    case.static = bool(d["recording"]["static"])
    case.found = report.named
    case.spec_found = d["spec"]
    case.verdict = report.verdict
    case.seconds = time.perf_counter() - t0
    # Systematic held-out gap before/after.
    hold = report.arrays["holdout"]
    nominal = report.arrays["nominal"]
    pred = report.arrays["prediction"]
    if clean is not None:
        before = clean[hold] - nominal[hold]
        after = clean[hold] - pred[hold]
        b = float(np.sqrt(np.mean(before**2)))
        case.shrink = 1.0 - float(np.sqrt(np.mean(after**2))) / b if b > 0 else None
    if out_of_library:
        return case
    # Detectability of each hidden effect (truth-aware, for scoring only): its signature in the nominal residual.
    case.status, random_part = _detectability(real, robot, lib, floor, seed, case.static, draw.n)
    if random_part is not None and clean is not None:
        u = random_part[hold]
        before = clean[hold] - nominal[hold] - u
        after = clean[hold] - pred[hold] - u
        b = float(np.sqrt(np.mean(before**2)))
        case.shrink_identifiable = 1.0 - float(np.sqrt(np.mean(after**2))) / b if b > 0 else None
        case.not_identifiable_share = float(np.sum(u**2) / max(np.sum((clean[hold] - nominal[hold]) ** 2), 1e-300))
    detectable = [h.name for h in lib if case.status[h.name] == "detectable"]
    names = [h.name for h in lib]
    tp, fp, matched, groups = _match(names, case.found, _classes(robot, real))
    case.tp, case.fp = tp, fp
    case.fn = len([g for g in groups if not set(g) & matched and set(g) & set(detectable)])
    case.fn_all = len(groups) - tp
    tpl, fpl, matched_l, groups_l = _match(names, case.found, _lenient(robot, real))
    case.tp_lenient, case.fp_lenient = tpl, fpl
    case.fn_lenient = len([g for g in groups_l if not set(g) & matched_l and set(g) & set(detectable)])
    if detectable:
        cls = _classes(robot, real)
        case.top_right = bool(case.found) and any(case.found[0] in cls.get(nm, {nm}) for nm in names)
    # Parameter errors of matched effects. Two or more friction laws on the same joints add their sliding levels
    # (coulomb's tau_c, stribeck's fc, load_friction's tau_c act on the same sign(qd) column): only the sum is
    # identifiable, and it is scored as such.
    summed = not case.static and sum(h.name in LEVEL_KEY for h in lib) >= 2
    if summed:
        _score_friction_sum(case, lib, report, robot)
    for h in lib:
        if h.name not in matched:
            continue
        found_name = next(f for f in case.found if f in _classes(robot, real).get(h.name, {h.name}))
        span = float(np.ptp(np.asarray(real.t)))
        truth = true_params(h, robot, span) if found_name == h.name else {}
        if found_name != h.name and {found_name, h.name} == {"sensor_gain", "current_constant"}:
            truth = _gain_truth(h, robot, found_name)
        e = report.effect(found_name)
        for p in e["params"]:
            key = p["key"]
            if key not in truth:
                continue
            if summed and h.name in LEVEL_KEY and (key.startswith(LEVEL_KEY[h.name]) or key.startswith("fs_j")):
                continue
            tv, ev = truth[key], p["value"]
            if not p["identified"]:
                if tv != _neutral(h.name, key):
                    case.not_identified.append(f"{h.name}.{key}")
                continue
            if key == "azimuth_deg":
                err = float(abs((ev - tv + 180.0) % 360.0 - 180.0) * np.pi / 180.0)
            elif tv == _neutral(h.name, key) or not np.isfinite(tv):
                err = float("inf")
            else:
                err = abs(ev - tv) / abs(tv)
            case.params.append({"effect": h.name, "key": key, "true": tv, "fitted": ev, "rel_error": err})
        listed = {p["key"] for p in e["params"]}
        for key, tv in truth.items():
            if key not in listed and tv != _neutral(h.name, key) and np.isfinite(tv):
                case.not_identified.append(f"{h.name}.{key}")
    if verbose:
        print(case.row())
    return case


def _gap(rec: Recording, robot: Robot, channel: np.ndarray | None = None) -> np.ndarray:
    """The nominal residual of a recording (what the diagnosis sees), optionally with another channel."""
    from service.diagnosis.data import prepare

    if channel is not None:
        rec = _with_channel(rec, channel)
    return prepare(rec, robot).residual


def detectability(real: Recording, robot: Robot, lib: list[Effect], floor: list[Effect], seed: int,
                  static: bool, n: int) -> dict[str, str]:
    """Each hidden effect: detectable, below the floor, or not identifiable in the scenario (scoring only).

    The signature of h is the nominal residual of the noise-free recording with every hidden effect minus that
    of the recording without h (encoder effects show only through the recorded positions, so the residual, not
    the channel, is compared). The floor is the sensor noise std; in a static recording the part of the friction
    held at rest that its approach column cannot express (the random settling fraction) adds to it.
    """
    return _detectability(real, robot, lib, floor, seed, static, n)[0]


#: Friction laws whose static torque is the approach sign times a stiction fraction drawn per pose (the simulator's
#: `friction_direction`): that fraction is in no recorded channel.
SETTLING = ("coulomb", "stribeck", "load_friction")


def _detectability(real: Recording, robot: Robot, lib: list[Effect], floor: list[Effect], seed: int,
                   static: bool, n: int) -> tuple[dict[str, str], np.ndarray | None]:
    """`detectability` and the not-identifiable part of the gap [N, n] (None when there is none).

    Not identifiable: in a static recording, the friction held at rest is L_j(pose) · approach · U with the
    settling fraction U random per pose and recorded nowhere; the best any model of the recorded channels can do
    is its conditional mean. And the approach direction is only known where the pose the robot came from is
    recorded: the static scenarios start every group of poses (calibration mass, base orientation) from a pose
    they do not record, so there the approach inferred from the pose order is a guess (this touches the Dahl
    torque a backlash holds at rest too). The part is the sum of the signatures of the SETTLING laws and backlash
    minus their least-squares projection, per joint, onto [approach, approach · |tau_nominal|, play signature]
    with the approach inferred from the recording (the level L = tau_c + mu |tau| of every such law is in that
    span, and so is the deterministic encoder shift of the play).
    """
    from service.diagnosis.candidates import infer_approach
    from service.diagnosis.data import prepare

    sigma2 = noise_std(robot, floor) ** 2
    full = _gap(_generate(robot, str(real.scenario), lib, seed, n), robot)
    sigs = {}
    for h in lib:
        others = [o for o in lib if o is not h]
        sigs[h.name] = full - _gap(_generate(robot, str(real.scenario), others, seed, n), robot)
    out: dict[str, str] = {}
    explained = {}
    if static:
        approach = infer_approach(np.asarray(real.q))
        for h in lib:
            if h.name in ("coulomb", "stribeck", "load_friction", "backlash"):
                s = sigs[h.name]
                fit = np.zeros_like(s)
                for j in range(robot.dof):
                    a = approach[:, j]
                    den = float(a @ a)
                    fit[:, j] = a * (float(a @ s[:, j]) / den if den > 0 else 0.0)
                explained[h.name] = fit
                sigma2 = sigma2 + np.mean((s - fit) ** 2, axis=0)
    random_part = None
    settling = [sigs[h.name] for h in lib if h.name in SETTLING or h.name == "backlash"]
    if static and settling:
        S = np.sum(settling, axis=0)
        approach = infer_approach(np.asarray(real.q))
        tau = np.abs(prepare(real, robot).nominal_tau)
        play = np.zeros_like(S)
        for h in lib:
            if h.name == "backlash":  # the play's own signature (a deterministic encoder shift) stays identifiable
                only = dataclasses.replace(h, torque=(0.0,) * robot.dof)
                others = [only if o is h else o for o in lib]
                play = _gap(_generate(robot, str(real.scenario), others, seed, n), robot) - (full - sigs[h.name])
        random_part = np.zeros_like(S)
        for j in range(robot.dof):
            X = np.column_stack([approach[:, j], approach[:, j] * tau[:, j], play[:, j]])
            if not np.any(X):
                random_part[:, j] = S[:, j]
                continue
            coef = np.linalg.lstsq(X, S[:, j], rcond=None)[0]
            random_part[:, j] = S[:, j] - X @ coef
    sigma = np.sqrt(sigma2)
    for h in lib:
        if static and h.name in ("viscous", "time_shift"):
            out[h.name] = "not identifiable (static)"
            continue
        sig = explained.get(h.name, sigs[h.name])
        snr = np.sqrt(np.mean(sig**2, axis=0)) / np.maximum(sigma, 1e-12)
        out[h.name] = "detectable" if float(snr.max()) >= DETECTABLE_SNR else "below sensor floor"
    return out, random_part


#: The sliding-friction level parameter of each friction law (per joint: key + "k").
LEVEL_KEY = {"coulomb": "j", "stribeck": "fc_j", "load_friction": "tau_c_j"}


def _score_friction_sum(case: Case, lib: list[Effect], report: Any, robot: Robot) -> None:
    """Score the per-joint sum of the sliding-friction levels of every hidden vs every named friction law."""
    true_sum = np.zeros(robot.dof)
    for h in lib:
        if h.name in LEVEL_KEY:
            tp = true_params(h, robot)
            true_sum += np.array([tp.get(f"{LEVEL_KEY[h.name]}{k + 1}", 0.0) for k in range(robot.dof)])
    found_sum = np.zeros(robot.dof)
    ident = np.ones(robot.dof, dtype=bool)
    present = np.zeros(robot.dof, dtype=bool)
    for e in report.data["effects"]:
        if e["name"] not in LEVEL_KEY:
            continue
        for p in e["params"]:
            key = p["key"]
            if key.startswith(LEVEL_KEY[e["name"]]) and key[len(LEVEL_KEY[e["name"]]):].isdigit():
                k = int(key[len(LEVEL_KEY[e["name"]]):]) - 1
                found_sum[k] += p["value"]
                present[k] = True
                ident[k] &= bool(p["identified"])
    for k in range(robot.dof):
        if true_sum[k] == 0.0:
            continue
        if not (present[k] and ident[k]):
            case.not_identified.append(f"friction_sum.j{k + 1}")
            continue
        case.params.append({"effect": "friction_sum", "key": f"level_j{k + 1}", "true": float(true_sum[k]),
                            "fitted": float(found_sum[k]), "rel_error": abs(found_sum[k] - true_sum[k]) / abs(
                                true_sum[k])})


def _gain_truth(h: Effect, robot: Robot, found: str) -> dict[str, float]:
    """A hidden sensor gain read as a torque-constant error or the other way round (gain = 1 / factor)."""
    if h.name == "sensor_gain":
        g = h.joint("gain")
        return {f"kt_j{k + 1}": float(1.0 / g[k] - 1.0) for k in range(robot.dof)}
    f = h.factor()  # type: ignore[attr-defined]
    return {f"j{k + 1}": float(1.0 / f[k]) for k in range(robot.dof)}


def run_selftest(cases: int, seed: int, out_of_library: int | None = None, holdout: float = 0.3,
                 progress: Any = None, sizes: dict[str, tuple[int, tuple[str, ...] | None]] | None = None
                 ) -> dict[str, Any]:
    """`cases` library cases and `out_of_library` (default cases // 5, at least 2) periodic-disturbance cases.

    sizes: scenarios and their sizes to draw from (default SCENARIO_SIZES, see `draw_case`).
    """
    ool = max(2, cases // 5) if out_of_library is None else out_of_library
    rng = np.random.default_rng([seed, 2024])
    results: list[Case] = []
    total = cases + ool
    for i in range(total):
        c = run_case(i, rng, out_of_library=i >= cases, holdout=holdout, sizes=sizes)
        results.append(c)
        if progress:
            progress(i + 1, total, c)
    return {"summary": summarise(results), "cases": [c.row() for c in results], "seed": seed, "cases_n": cases,
            "out_of_library_n": ool}


def summarise(results: list[Case]) -> dict[str, Any]:
    lib = [c for c in results if not c.out_of_library and not c.error]
    ool = [c for c in results if c.out_of_library and not c.error]
    tp = sum(c.tp for c in lib)
    fp = sum(c.fp for c in lib)
    fn = sum(c.fn for c in lib)
    fn_all = sum(c.fn_all for c in lib)
    tpl, fpl, fnl = (sum(c.tp_lenient for c in lib), sum(c.fp_lenient for c in lib),
                     sum(c.fn_lenient for c in lib))
    tops = [c.top_right for c in lib if c.top_right is not None]
    params = [p for c in lib for p in c.params]
    within = [p["rel_error"] <= PARAM_TOLERANCE for p in params]
    scored = [c for c in lib if c.shrink is not None and c.top_right is not None]
    raw = [c.shrink for c in scored]
    # Static recordings with friction: the settling fraction of the friction held at rest is random per pose and
    # recorded nowhere, a part of the gap no model of the recorded channels predicts. Those cases are scored on the
    # gap without that part (`shrink_identifiable`); the raw shrink is reported beside it.
    shrinks = [c.shrink if c.shrink_identifiable is None else c.shrink_identifiable for c in scored]
    det = [c.shrink for c in scored if c.shrink_identifiable is None]
    settling = [c for c in scored if c.shrink_identifiable is not None]
    zero = [c for c in lib if not c.hidden]
    hidden_all = sum(len(c.hidden) for c in lib)
    status: dict[str, int] = {}
    for c in lib:
        for s in c.status.values():
            status[s] = status.get(s, 0) + 1
    not_id: dict[str, int] = {}
    for c in lib:
        for k in c.not_identified:
            name = re.sub(r"\d+$", "*", k)  # coulomb.j3 -> coulomb.j*
            not_id[name] = not_id.get(name, 0) + 1

    def ratio(a: float, b: float) -> float | None:
        return a / b if b else None

    return {
        "library_cases": len(lib), "out_of_library_cases": len(ool),
        "errors": [c.error for c in results if c.error],
        "top_ranked_right": ratio(sum(tops), len(tops)), "top_ranked_cases": len(tops),
        "precision": ratio(tp, tp + fp), "recall_detectable": ratio(tp, tp + fn),
        "recall_all_hidden": ratio(tp, tp + fn_all),
        "precision_lenient": ratio(tpl, tpl + fpl), "recall_detectable_lenient": ratio(tpl, tpl + fnl),
        "hidden_effects": hidden_all, "hidden_status": status,
        "zero_effect_cases": len(zero), "zero_effect_clean": sum(1 for c in zero if not c.found),
        "params_scored": len(params), "params_within_10pct": ratio(sum(within), len(within)),
        "params_not_identified": not_id,
        "shrink_median": float(np.median(shrinks)) if shrinks else None,
        "shrink_mean": float(np.mean(shrinks)) if shrinks else None,
        "shrink_ge_80pct": ratio(sum(s >= 0.8 for s in shrinks), len(shrinks)), "shrink_cases": len(shrinks),
        "shrink_ge_80pct_raw": ratio(sum(s >= 0.8 for s in raw), len(raw)),
        "shrink_median_raw": float(np.median(raw)) if raw else None,
        "settling_cases": len(settling),
        "settling_share_median": float(np.median([c.not_identifiable_share for c in settling])) if settling else None,
        "shrink_ge_80pct_deterministic": ratio(sum(s >= 0.8 for s in det), len(det)),
        "shrink_median_deterministic": float(np.median(det)) if det else None, "shrink_cases_deterministic": len(det),
        "unexplained_ool": ratio(sum(c.verdict == "unexplained" for c in ool), len(ool)),
        "ool_no_false_effect": ratio(sum(not c.found for c in ool), len(ool)),
        "seconds_per_case": float(np.mean([c.seconds for c in results])) if results else None,
    }


def table_markdown(result: dict[str, Any]) -> str:
    """The per-case table and the summary against the targets, as markdown."""
    s = result["summary"]

    def pct(v: float | None) -> str:
        return "–" if v is None else f"{100 * v:.1f} %"

    lines = ["| measure | value | target | met |", "|---|---|---|---|"]

    def add(name: str, v: float | None, target: float | None, detail: str = "") -> None:
        met = "–" if v is None or target is None else ("yes" if v >= target else "no")
        lines.append(f"| {name} | {pct(v)}{detail} | {'' if target is None else '>= ' + pct(target)} | {met} |")

    add("top-ranked effect right", s["top_ranked_right"], 0.9, f" ({s['top_ranked_cases']} cases)")
    add("precision (effect names)", s["precision"], 0.85)
    add("recall (identifiable, above the sensor floor)", s["recall_detectable"], 0.85)
    add("recall (all hidden effects)", s["recall_all_hidden"], None)
    add("precision / recall, lenient payload ≈ mass", s["precision_lenient"], None,
        f" / {pct(s['recall_detectable_lenient'])}")
    add("parameters within 10 % (where identified)", s["params_within_10pct"], 0.9, f" ({s['params_scored']} params)")
    add("held-out gap shrink >= 80 % (cases; identifiable part of the gap)", s["shrink_ge_80pct"], 0.9,
        f" (median {pct(s['shrink_median'])}, {s['shrink_cases']} cases)")
    add("  ... raw, with the settling fraction of static friction", s["shrink_ge_80pct_raw"], None,
        f" (median {pct(s['shrink_median_raw'])}; {s['settling_cases']} static cases with friction, where the "
        f"not-identifiable settling fraction is a median {pct(s['settling_share_median'])} of the squared gap)")
    add("  ... cases without static friction", s["shrink_ge_80pct_deterministic"], 0.9,
        f" (median {pct(s['shrink_median_deterministic'])}, {s['shrink_cases_deterministic']} cases)")
    add("zero-effect cases with nothing named", None if not s["zero_effect_cases"] else
        s["zero_effect_clean"] / s["zero_effect_cases"], 1.0, f" ({s['zero_effect_cases']} cases)")
    add("out-of-library: 'unexplained'", s["unexplained_ool"], 0.9, f" ({s['out_of_library_cases']} cases)")
    add("out-of-library: no false effect named", s["ool_no_false_effect"], 1.0)
    out = ["\n".join(lines), ""]
    out.append(f"Hidden effects: {s['hidden_effects']}, status {json.dumps(s['hidden_status'])}. "
               f"Parameters not identified (count): {json.dumps(s['params_not_identified'])}. "
               f"Mean time per case {s['seconds_per_case']:.1f} s." if s["seconds_per_case"] else "")
    if s["errors"]:
        out.append(f"Errors: {s['errors']}")
    out.append("")
    out.append("| # | robot | scenario | hidden | named | TP/FP/FN | top | params ok | shrink | verdict |")
    out.append("|---|---|---|---|---|---|---|---|---|---|")
    for c in result["cases"]:
        hidden = ", ".join(h.split("(")[0] + ("*" if c["status"].get(h.split("(")[0], "detectable") != "detectable"
                                              else "") for h in c["hidden"]) or "none"
        named = ", ".join(c["found"]) or "none"
        ok = sum(p["rel_error"] <= PARAM_TOLERANCE for p in c["params"])
        top = "–" if c["top_right"] is None else ("yes" if c["top_right"] else "no")
        shrink = "–" if c["shrink"] is None else f"{100 * c['shrink']:.0f} %"
        if c.get("shrink_identifiable") is not None:
            shrink += f" (identifiable part {100 * c['shrink_identifiable']:.0f} %)"
        lines_c = (f"| {c['index']} | {c['robot']} | {c['scenario']} | {hidden} | {named} | "
                   f"{c['tp']}/{c['fp']}/{c['fn']} | {top} | {ok}/{len(c['params'])} | {shrink} | "
                   f"{c['verdict'] or c['error'][:40]} |")
        out.append(lines_c)
    out.append("")
    out.append("`*`: hidden effect not identifiable in that scenario (static poses) or below the sensor floor.")
    return "\n".join(out)


def write_json(result: dict[str, Any], path: str | Path) -> None:
    Path(path).write_text(json.dumps(result, indent=2, default=lambda x: x.tolist() if hasattr(x, "tolist")
                                     else str(x)))
