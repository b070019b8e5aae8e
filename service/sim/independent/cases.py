"""Test cases of the independent generator: excitation recordings with hidden effects and their truth.

`independent_cases(robot_ids, n, seed)` gives n cases per robot, deterministic in (seed, robot id, case index):
case k of a robot is the same whatever n is. Of every 5 consecutive cases 3 carry one effect and 2 carry two
(on different joints where the effect is placed on joints). The effects cycle through `RECIPES` in a per-robot
shuffled order, so n >= len(RECIPES) covers every recipe once per robot; the size bands cycle through
`SIZE_BANDS`; the default n = 16 is 22 effects, one per recipe. Sizes are set by the effect's signature-to-noise ratio

    snr = max_j rms_t(tau_sensed_with_effect_j - tau_sensed_nominal_j) / sigma_j

(sigma_j the torque noise std of joint j, N·m), solved for a ratio drawn in the band and capped at a physically
plausible size (`Recipe.max_scale` units; a capped effect has a smaller snr than the band, written in the truth).
Recordings are in joint torques (tau_*), except every other ur5 case (a motor-current robot) in currents (cur_*,
tau = K_T gear I).
"""

from __future__ import annotations

import json
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import brentq

from service.recordings import Recording, save_recording
from service.robots import Robot, get_robot
from service.sim.independent import effects as fx
from service.sim.independent.nominal import (
    G_STANDARD,
    Motion,
    NoiseSpec,
    excitation,
    level_model,
    rigid_torque,
    simulate,
)

#: (name, snr range): signature rms over the noise std of the most affected joint.
SIZE_BANDS: tuple[tuple[str, tuple[float, float]], ...] = (
    ("barely", (2.0, 3.0)), ("moderate", (5.0, 15.0)), ("large", (20.0, 60.0)))
#: Gear ratio assumed for the motor-side ripple of robots whose description gives none.
DEFAULT_GEAR_RATIO = 100.0
#: Placements tried per effect until its capped size reaches the lower end of its band.
MAX_PLACEMENTS = 6


@dataclass(frozen=True)
class Context:
    """What a recipe may look at: the robot, the true motion, the nominal torque [N, n] N·m, joints to avoid."""

    robot: Robot
    motion: Motion
    tau_nominal: np.ndarray
    avoid: frozenset[int] = frozenset()

    def pick_joint(self, rng: np.random.Generator, candidates: Sequence[int] | None = None) -> int:
        pool = list(range(self.robot.dof)) if candidates is None else list(candidates)
        free = [j for j in pool if j not in self.avoid] or pool
        return int(rng.choice(free))

    def loaded_joint(self, rng: np.random.Generator) -> int:
        """A joint among the half of the joints with the largest nominal torque rms relative to its limit."""
        rel = np.sqrt(np.mean(self.tau_nominal**2, axis=0)) / np.asarray(self.robot.effort_limit, float)
        order = np.argsort(rel)[::-1]
        return self.pick_joint(rng, [int(j) for j in order[: max(2, self.robot.dof // 2)]])

    def effort(self, joint: int) -> float:
        return float(self.robot.effort_limit[joint])


@dataclass(frozen=True)
class Recipe:
    """An effect at unit size made by `make(context, rng)`; sizes up to max_scale units are plausible."""

    name: str
    make: Callable[[Context, np.random.Generator], fx.Effect]
    max_scale: float


def _sign(rng: np.random.Generator) -> float:
    return float(rng.choice([-1.0, 1.0]))


def _friction(shape: str, transition: float) -> Callable[[Context, np.random.Generator], fx.Effect]:
    def make(c: Context, rng: np.random.Generator) -> fx.Effect:
        j = c.pick_joint(rng)
        unit = 0.01 * c.effort(j)  # unit Coulomb level: 1 % of the effort limit
        return fx.CoulombViscous(joint=j, coulomb_Nm=unit, viscous_Nms=unit * rng.uniform(0.1, 1.0),
                                 transition_rad_s=transition, shape=shape)
    return make


def _stribeck(decay: str) -> Callable[[Context, np.random.Generator], fx.Effect]:
    def make(c: Context, rng: np.random.Generator) -> fx.Effect:
        j = c.pick_joint(rng)
        unit = 0.01 * c.effort(j)
        return fx.Stribeck(joint=j, coulomb_Nm=unit, static_Nm=unit * rng.uniform(1.3, 2.0),
                           stribeck_rad_s=rng.uniform(0.02, 0.1), viscous_Nms=unit * rng.uniform(0.1, 0.5),
                           decay=decay, transition_rad_s=0.002)
    return make


def _lugre(c: Context, rng: np.random.Generator) -> fx.Effect:
    j = c.pick_joint(rng)
    unit = 0.01 * c.effort(j)
    # s0 per N·m of Coulomb level: pre-sliding deflection Fc / s0 ~ 0.5-2 mrad
    return fx.LuGre(joint=j, sigma0_Nm_rad=unit * rng.uniform(500, 2000), sigma1_Nms=unit * rng.uniform(1, 5),
                    sigma2_Nms=unit * rng.uniform(0.1, 0.5), coulomb_Nm=unit, static_Nm=unit * rng.uniform(1.2, 1.8),
                    stribeck_rad_s=rng.uniform(0.01, 0.05))


def _dahl(c: Context, rng: np.random.Generator) -> fx.Effect:
    j = c.pick_joint(rng)
    unit = 0.01 * c.effort(j)
    return fx.Dahl(joint=j, stiffness_Nm_rad=unit * rng.uniform(100, 1000), coulomb_Nm=unit)


def _thermal(c: Context, rng: np.random.Generator) -> fx.Effect:
    j = c.pick_joint(rng)
    unit = 0.01 * c.effort(j)
    duration = float(c.motion.t[-1] - c.motion.t[0])
    return fx.ThermalFriction(joint=j, coulomb_cold_Nm=unit, coulomb_warm_Nm=unit * rng.uniform(0.2, 0.5),
                              time_constant_s=duration * rng.uniform(0.15, 0.5), transition_rad_s=0.01)


def _ripple_joint(c: Context, rng: np.random.Generator) -> fx.Effect:
    j = c.pick_joint(rng)
    return fx.GearRipple(joint=j, amplitude_Nm=0.005 * c.effort(j), cycles_per_rev=float(rng.choice([2, 3, 6])),
                         gear_ratio=1.0, phase_rad=rng.uniform(0, 2 * np.pi))


def _ripple_motor(c: Context, rng: np.random.Generator) -> fx.Effect:
    j = c.pick_joint(rng)
    gears = c.robot.sensing.gear_ratio
    gear = float(gears[j]) if gears is not None else DEFAULT_GEAR_RATIO
    return fx.GearRipple(joint=j, amplitude_Nm=0.005 * c.effort(j), cycles_per_rev=float(rng.choice([1, 2])),
                         gear_ratio=gear, phase_rad=rng.uniform(0, 2 * np.pi))


def _spring(c: Context, rng: np.random.Generator) -> fx.Effect:
    j = c.pick_joint(rng)
    q = c.motion.q[:, j]
    return fx.JointSpring(joint=j, stiffness_Nm_rad=0.01 * c.effort(j),
                          rest_angle_rad=float(np.quantile(q, rng.uniform(0.2, 0.8))))


def _cable(c: Context, rng: np.random.Generator) -> fx.Effect:
    n = c.robot.dof
    i = c.pick_joint(rng, range(n - 1))
    j = i + 1 if (i == 0 or rng.random() < 0.5) else i - 1
    r_i, r_j = rng.uniform(0.04, 0.08), rng.uniform(0.03, 0.06)
    stiffness = 0.01 * c.effort(i) / (r_i * r_j)  # d tau_i / d q_j = 1 % of the effort limit per rad
    q_j = c.motion.q[:, j]
    # the rest angle inside joint j's travel: the cable goes slack over part of the motion
    return fx.CableTension(joint=i, coupled_joint=j, pretension_N=stiffness * r_j * rng.uniform(0.0, 0.2),
                           stiffness_N_m=stiffness * _sign(rng), lever_m=r_i, wrap_radius_m=r_j,
                           rest_angle_rad=float(np.quantile(q_j, rng.uniform(0.3, 0.7))))


def _crosstalk(c: Context, rng: np.random.Generator) -> fx.Effect:
    n = c.robot.dof
    i = c.pick_joint(rng)
    neighbours = [j for j in (i - 1, i + 1) if 0 <= j < n]
    load = np.sqrt(np.mean(c.tau_nominal[:, neighbours] ** 2, axis=0))
    j = neighbours[int(np.argmax(load))]  # the more loaded neighbour: its torque is what leaks in
    return fx.SensorCrossTalk(joint=i, source_joint=j, coefficient=0.005 * _sign(rng))


def _cubic(c: Context, rng: np.random.Generator) -> fx.Effect:
    j = c.loaded_joint(rng)
    rms = float(np.sqrt(np.mean(c.tau_nominal[:, j] ** 2))) or 1.0
    return fx.SensorCubic(joint=j, cubic_per_Nm2=0.005 * _sign(rng) / rms**2)  # 0.5 % at the rms torque


def _saturation(c: Context, rng: np.random.Generator) -> fx.Effect:
    j = c.loaded_joint(rng)
    return fx.SensorSaturation(joint=j, saturation_Nm=float(8.0 * np.max(np.abs(c.tau_nominal[:, j]))))


def _offset(c: Context, rng: np.random.Generator) -> fx.Effect:
    j = c.pick_joint(rng)
    return fx.SensorOffset(joint=j, offset_Nm=0.002 * c.effort(j) * _sign(rng))


def _gain(c: Context, rng: np.random.Generator) -> fx.Effect:
    return fx.SensorGain(joint=c.loaded_joint(rng), gain_error=0.005 * _sign(rng))


def _link_mass(c: Context, rng: np.random.Generator) -> fx.Effect:
    j = c.pick_joint(rng, range(1, c.robot.dof - 1))
    mass = c.robot.model.inertias[j + 1].mass
    return fx.LinkInertialChange(joint=j, mass_delta_kg=0.05 * mass * _sign(rng))


def _link_com(c: Context, rng: np.random.Generator) -> fx.Effect:
    j = c.pick_joint(rng, range(1, c.robot.dof - 1))
    direction = rng.standard_normal(3)
    return fx.LinkInertialChange(joint=j, com_shift_m=tuple(float(x) for x in 0.005 * direction
                                                            / np.linalg.norm(direction)))


def _tilt(c: Context, rng: np.random.Generator) -> fx.Effect:
    return fx.BaseTilt(joint=-1, angle_rad=float(np.deg2rad(0.5)), azimuth_rad=rng.uniform(0, 2 * np.pi))


RECIPES: tuple[Recipe, ...] = (
    Recipe("friction_tanh_v0.002", _friction("tanh", 0.002), 15.0),
    Recipe("friction_tanh_v0.02", _friction("tanh", 0.02), 15.0),
    Recipe("friction_tanh_v0.1", _friction("tanh", 0.1), 15.0),
    Recipe("friction_arctan", _friction("arctan", 0.02), 15.0),
    Recipe("friction_ramp", _friction("ramp", 0.05), 15.0),
    Recipe("stribeck_exponential", _stribeck("exponential"), 10.0),
    Recipe("stribeck_gaussian", _stribeck("gaussian"), 10.0),
    Recipe("lugre", _lugre, 10.0),
    Recipe("dahl", _dahl, 10.0),
    Recipe("thermal_friction", _thermal, 10.0),
    Recipe("gear_ripple_joint", _ripple_joint, 8.0),       # up to 4 % of the effort limit
    Recipe("gear_ripple_motor", _ripple_motor, 8.0),
    Recipe("joint_spring", _spring, 15.0),
    Recipe("cable_tension", _cable, 15.0),
    Recipe("sensor_crosstalk", _crosstalk, 10.0),           # |c| <= 0.05
    Recipe("sensor_cubic", _cubic, 20.0),                   # <= 10 % at the rms torque
    Recipe("sensor_saturation", _saturation, 8.0),           # S >= the largest nominal torque
    Recipe("sensor_offset", _offset, 15.0),                 # <= 3 % of the effort limit
    Recipe("sensor_gain", _gain, 20.0),                     # |e| <= 10 %
    Recipe("link_mass", _link_mass, 10.0),                  # |dm| <= 50 % of the link's mass
    Recipe("link_com", _link_com, 10.0),                    # |dc| <= 5 cm
    Recipe("base_tilt", _tilt, 10.0),                       # <= 5 degrees
)


def signature(effect: fx.Effect, c: Context) -> np.ndarray:
    """Per-joint rms (N·m) of the noise-free torque reading with the effect minus the nominal reading."""
    if effect.stage == "load":
        delta = effect.load_torque(c.motion)
    elif effect.stage == "sensor":
        delta = effect.deviation(c.tau_nominal, c.motion)
    else:
        delta = rigid_torque(effect.apply(level_model(c.robot)), c.motion) - c.tau_nominal
    return np.sqrt(np.mean(delta**2, axis=0))


def size_to_snr(effect: fx.Effect, c: Context, noise: NoiseSpec, snr: float, max_scale: float) -> fx.Effect:
    """The effect scaled so that max_j signature_j / sigma_j = snr, at most max_scale times its unit size."""
    def ratio(s: float) -> float:
        return float(np.max(signature(effect.scaled(s), c) / noise.tau_std))

    unit = ratio(1.0)
    if unit <= 0:
        raise ValueError(f"{effect.name} on joint {effect.joint + 1} leaves the torque unchanged on this motion")
    s = min(snr / unit, max_scale)
    if not effect.linear and ratio(max_scale) > snr:
        # monotone in s: bracket below the cap, then solve (the linear estimate starts the bracket)
        lo = min(s, max_scale) / 2.0
        while ratio(lo) > snr:
            lo /= 4.0
        s = brentq(lambda x: ratio(x) - snr, lo, max_scale, xtol=1e-9 * max_scale, rtol=1e-6)
    elif not effect.linear:
        s = max_scale
    return effect.scaled(s)


@dataclass(frozen=True)
class IndependentCase:
    """One test recording and the truth about it: the effects as dicts ({effect, joints, parameters, ...})."""

    case_id: str
    robot: str
    channel: str
    recording: Recording
    effects: tuple[dict[str, Any], ...]
    noise: dict[str, Any]
    seed: int
    motion_info: dict[str, Any] = field(default_factory=dict)

    @property
    def in_library(self) -> tuple[bool, ...]:
        return tuple(bool(e["in_library"]) for e in self.effects)

    def truth(self) -> dict[str, Any]:
        return {"case_id": self.case_id, "robot": self.robot, "channel": self.channel, "seed": self.seed,
                "noise": self.noise, "motion": self.motion_info, "effects": list(self.effects),
                "n_in_library": sum(self.in_library), "n_out_of_library": len(self.effects) - sum(self.in_library)}


def _rng(seed: int, robot_id: str, index: int) -> np.random.Generator:
    return np.random.default_rng([seed, zlib.crc32(robot_id.encode()), index])


def _schedule(robot_id: str, seed: int, k: int) -> tuple[list[int], int]:
    """Recipe indices of case k (1 or 2) and its size band index, from a per-robot shuffled recipe cycle."""
    order = _rng(seed, robot_id, 10**6).permutation(len(RECIPES))
    # cases 0..k-1 used sum(counts) recipes before case k; 3 singles then 2 doubles in every 5 cases
    counts = [1 if i % 5 < 3 else 2 for i in range(k + 1)]
    start = sum(counts[:-1])
    picks = [int(order[(start + m) % len(RECIPES)]) for m in range(counts[-1])]
    if len(picks) == 2 and picks[0] == picks[1]:
        picks = picks[:1]
    band = (k + zlib.crc32(robot_id.encode())) % len(SIZE_BANDS)
    return picks, band


def make_case(robot_id: str, seed: int, k: int) -> IndependentCase:
    """Case k of `robot_id` for `seed` (see the module docstring)."""
    robot = get_robot(robot_id)
    rng = _rng(seed, robot_id, k)
    picks, band = _schedule(robot_id, seed, k)
    channel = "cur" if robot.sensing_mode == "motor_current" and k % 2 == 1 else "tau"
    rate = float(rng.choice([200.0, 250.0, 500.0]))
    n_episodes = int(rng.integers(2, 5))
    samples = rng.uniform(3000, 6000)
    motion = excitation(robot, rng, rate_hz=rate, n_episodes=n_episodes,
                        episode_s=round(samples / (rate * n_episodes), 2))
    noise = NoiseSpec.for_robot(robot)
    ctx = Context(robot, motion, rigid_torque(level_model(robot), motion))
    effects: list[fx.Effect] = []
    truths: list[dict[str, Any]] = []
    band_name, (lo, hi) = SIZE_BANDS[band]
    for m, pick in enumerate(picks):
        recipe = RECIPES[pick]
        # a second effect in its own band, so doubles mix sizes
        name_m, (lo_m, hi_m) = SIZE_BANDS[(band + m) % len(SIZE_BANDS)]
        target = float(np.exp(rng.uniform(np.log(lo_m), np.log(hi_m))))
        best: tuple[float, fx.Effect, fx.Effect] | None = None
        for _ in range(MAX_PLACEMENTS):
            # a placement where the capped size cannot reach the band (a weakly loaded joint) is drawn again
            unit = recipe.make(ctx, rng)
            effect = size_to_snr(unit, ctx, noise, target, recipe.max_scale)
            snr = float(np.max(signature(effect, ctx) / noise.tau_std))
            if best is None or snr > best[0]:
                best = (snr, unit, effect)
            if snr >= lo_m * (1 - 1e-6):
                break
        _, unit, effect = best
        sig = signature(effect, ctx)
        truth = effect.truth()
        truth.update(recipe=recipe.name, size_band=name_m, target_snr=target,
                     signature_rms_Nm=[float(x) for x in sig],
                     signature_to_noise=float(np.max(sig / noise.tau_std)),
                     size_units=float(_size_units(effect, unit)), capped=bool(_size_units(effect, unit)
                                                                            >= recipe.max_scale * (1 - 1e-9)))
        if channel == "cur" and effect.stage == "sensor":
            truth["note"] = "sensor effects act on the torque K_T gear I; parameters in N·m of joint torque"
        effects.append(effect)
        truths.append(truth)
        ctx = Context(robot, motion, ctx.tau_nominal, ctx.avoid | set(effect.joints()))
    sim = simulate(robot, motion, effects, noise, rng, channel=channel)
    case_id = f"{robot_id}-s{seed}-{k:03d}"
    rec = Recording.from_arrays(
        robot=robot_id, t=motion.t, q=sim.q_logged, qd=sim.qd_logged, qdd=sim.qdd_logged,
        **{channel: sim.effort}, episode=motion.episode, gravity=np.array([0.0, 0.0, -G_STANDARD]),
        source=f"excitation recording {case_id}: sums of sines per joint, {rate:g} Hz, {n_episodes} episodes",
        scenario={"name": "excitation", "case": case_id})
    noise_info = noise.to_dict()
    if channel == "cur":
        noise_info["cur_std_A"] = [float(x) for x in noise.tau_std / robot.sensing.current_to_torque]
    info = {"rate_hz": rate, "n_episodes": n_episodes, "n_samples": motion.n_samples,
            "duration_s": float(motion.t[-1] - motion.t[0])}
    return IndependentCase(case_id=case_id, robot=robot_id, channel=channel, recording=rec, effects=tuple(truths),
                           noise=noise_info, seed=seed, motion_info=info)


def _size_units(effect: fx.Effect, unit: fx.Effect) -> float:
    """How many unit sizes `effect` is (the ratio of its first size parameter to the unit's)."""
    if isinstance(effect, fx.SensorSaturation):
        return unit.saturation_Nm / effect.saturation_Nm
    if isinstance(effect, fx.LinkInertialChange):
        a = np.abs(np.r_[effect.mass_delta_kg, effect.com_shift_m]).sum()
        return float(a / np.abs(np.r_[unit.mass_delta_kg, unit.com_shift_m]).sum())
    name = effect.size_fields[0]
    return float(getattr(effect, name) / getattr(unit, name))


def independent_cases(robot_ids: Sequence[str] = ("panda", "ur5", "iiwa7"), n: int = 16,
                      seed: int = 0) -> list[IndependentCase]:
    """n cases per robot (robots in the given order), deterministic in the seed."""
    if n < 1:
        raise ValueError(f"n={n}: give at least 1 case per robot")
    return [make_case(rid, seed, k) for rid in robot_ids for k in range(n)]


def write_cases(out_dir: str | Path, robot_ids: Sequence[str] = ("panda", "ur5", "iiwa7"), n: int = 16,
                seed: int = 0, suffix: str = ".parquet") -> list[Path]:
    """Save each case as `<case_id><suffix>` (a recording) and `<case_id>.truth.json`; plus `index.json`.

    Returns the recording paths. The index lists every case's id, robot, channel and effect names.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths, index = [], []
    for case in independent_cases(robot_ids, n, seed):
        path = save_recording(case.recording, out / f"{case.case_id}{suffix}")
        (out / f"{case.case_id}.truth.json").write_text(json.dumps(case.truth(), indent=1) + "\n")
        paths.append(path)
        index.append({"case_id": case.case_id, "robot": case.robot, "channel": case.channel,
                      "recording": path.name, "effects": [e["recipe"] for e in case.effects],
                      "in_library": list(case.in_library)})
    (out / "index.json").write_text(json.dumps({"seed": seed, "cases": index}, indent=1) + "\n")
    return paths
