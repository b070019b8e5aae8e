"""Hidden effects of the independent "real robot" generator, each with its equation, units and placement.

Joints are 0-based here (`joint`), 1-based in `truth()` (as in the recordings' q_1..q_n columns). Each effect is
a frozen dataclass with a `stage`:

- "load": a torque the drive must supply on top of the rigid-body torque, `load_torque(motion) -> [N, n]` N·m
  (friction opposes the motion, so the drive supplies +F(qd); a spring pulling the link with -k (q - q0) makes
  the drive supply +k (q - q0));
- "model": a change of the rigid-body model (`apply(model) -> model`, a copy): link mass / centre of mass, base
  tilt (gravity direction);
- "sensor": a deviation of the torque reading from the drive torque, `deviation(tau_drive, motion) -> [N, n]` N·m.

`scaled(s)` returns the effect with its size multiplied by s (every effect's signature grows monotonically with
s; for `LINEAR` effects the signature is exactly s times the unit one). `in_library` says whether a complete
sim-to-real diagnosis is expected to have the effect in its vocabulary (`library_class` names the class).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import pinocchio as pin

from service.errors import EffectSpecError
from service.sim.independent.nominal import Motion


def _check(name: str, ok: bool, problem: str) -> None:
    if not ok:
        raise EffectSpecError(name, problem)


@dataclass(frozen=True)
class Effect:
    """Base: placement on `joint` (0-based), size scaling, truth record."""

    joint: int
    name: ClassVar[str] = ""
    stage: ClassVar[str] = "load"
    in_library: ClassVar[bool] = True
    library_class: ClassVar[str] = ""
    #: Fields multiplied by s in `scaled(s)`.
    size_fields: ClassVar[tuple[str, ...]] = ()
    #: True when the effect's torque is exactly proportional to s.
    linear: ClassVar[bool] = True

    def joints(self) -> tuple[int, ...]:
        return (self.joint,)

    def scaled(self, s: float) -> Effect:
        return dataclasses.replace(self, **{f: float(getattr(self, f)) * s for f in self.size_fields})

    def parameters(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            if f.name in ("joint", "coupled_joint", "source_joint"):
                continue
            value = getattr(self, f.name)
            out[f.name] = value.tolist() if isinstance(value, np.ndarray) else value
        return out

    def truth(self) -> dict[str, Any]:
        return {"effect": self.name, "joints": [j + 1 for j in self.joints()], "stage": self.stage,
                "in_library": self.in_library, "library_class": self.library_class,
                "parameters": self.parameters(), "equation": (type(self).__doc__ or "").split("\n")[0]}


def _column(motion: Motion, joint: int, values: np.ndarray) -> np.ndarray:
    out = np.zeros_like(motion.q)
    out[:, joint] = values
    return out


# ---------------------------------------------------------------------------------------------- friction shapes

_SIGN_SHAPES = ("tanh", "arctan", "ramp")


def _smooth_sign(x: np.ndarray, shape: str) -> np.ndarray:
    if shape == "tanh":
        return np.tanh(x)
    if shape == "arctan":
        return (2.0 / np.pi) * np.arctan(x)
    return np.clip(x, -1.0, 1.0)


@dataclass(frozen=True)
class CoulombViscous(Effect):
    """tau_f = Fc s(qd / v) + Fv qd, s = tanh, (2/pi) arctan or clip(., -1, 1) (ramp saturating at |qd| = v).

    coulomb_Nm Fc (N·m), viscous_Nms Fv (N·m·s/rad), transition_rad_s v (rad/s).
    """

    coulomb_Nm: float = 0.0
    viscous_Nms: float = 0.0
    transition_rad_s: float = 0.02
    shape: str = "tanh"
    name: ClassVar[str] = "coulomb_viscous"
    library_class: ClassVar[str] = "friction"
    size_fields: ClassVar[tuple[str, ...]] = ("coulomb_Nm", "viscous_Nms")

    def __post_init__(self) -> None:
        _check(self.name, self.shape in _SIGN_SHAPES, f"shape {self.shape!r}: use one of {_SIGN_SHAPES}")
        _check(self.name, self.transition_rad_s > 0, "transition_rad_s must be > 0")

    def load_torque(self, motion: Motion) -> np.ndarray:
        qd = motion.qd[:, self.joint]
        return _column(motion, self.joint, self.coulomb_Nm * _smooth_sign(qd / self.transition_rad_s, self.shape)
                       + self.viscous_Nms * qd)


@dataclass(frozen=True)
class Stribeck(Effect):
    """tau_f = [Fc + (Fs - Fc) exp(-(|qd| / vs)^d)] tanh(qd / eps) + Fv qd, d = 1 (exponential) or 2 (gaussian).

    coulomb_Nm Fc, static_Nm Fs (breakaway, N·m), stribeck_rad_s vs, viscous_Nms Fv (N·m·s/rad),
    transition_rad_s eps (rad/s): the sign's width.
    """

    coulomb_Nm: float = 0.0
    static_Nm: float = 0.0
    stribeck_rad_s: float = 0.05
    viscous_Nms: float = 0.0
    decay: str = "exponential"
    transition_rad_s: float = 0.002
    name: ClassVar[str] = "stribeck"
    library_class: ClassVar[str] = "friction"
    size_fields: ClassVar[tuple[str, ...]] = ("coulomb_Nm", "static_Nm", "viscous_Nms")

    def __post_init__(self) -> None:
        _check(self.name, self.decay in ("exponential", "gaussian"), "decay: use 'exponential' or 'gaussian'")
        _check(self.name, self.stribeck_rad_s > 0 and self.transition_rad_s > 0, "velocities must be > 0")

    def load_torque(self, motion: Motion) -> np.ndarray:
        qd = motion.qd[:, self.joint]
        power = 1.0 if self.decay == "exponential" else 2.0
        level = self.coulomb_Nm + (self.static_Nm - self.coulomb_Nm) * np.exp(-(np.abs(qd) / self.stribeck_rad_s)
                                                                                ** power)
        return _column(motion, self.joint, level * np.tanh(qd / self.transition_rad_s) + self.viscous_Nms * qd)


def _relax(state0: float, v: np.ndarray, rate_per_speed: np.ndarray, target_per_speed: np.ndarray,
           dt: np.ndarray) -> np.ndarray:
    """Integrate dx/dt = v b - |v| a x over substeps of constant v (exact: x -> x e^{-|v| a h} + ...).

    v [M] rad/s, a = rate_per_speed [M] 1/rad, b = target_per_speed [M], dt [M] s. Exact for piecewise-constant
    v, hence stable for any stiffness (the bristle models are stiff: |v| a h reaches 10 at 1 rad/s).
    Returns x after each substep [M].
    """
    x = state0
    out = np.empty_like(v)
    decay = np.abs(v) * rate_per_speed * dt
    gain = np.exp(-decay)
    # x_ss = v b / (|v| a) = sign(v) b / a; where a|v| = 0 the state moves by v b dt (= 0 at v = 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_ss = np.where(decay > 0, np.sign(v) * target_per_speed / rate_per_speed, 0.0)
    for k in range(v.shape[0]):
        x = x_ss[k] + (x - x_ss[k]) * gain[k] if decay[k] > 0 else x + v[k] * target_per_speed[k] * dt[k]
        out[k] = x
    return out


def _substep(motion: Motion, joint: int, substeps: int) -> list[tuple[slice, np.ndarray, np.ndarray]]:
    """Per episode: (rows, midpoint velocities of `substeps` substeps per sample interval, substep lengths)."""
    pieces = []
    for rows in motion.episode_slices():
        t, qd = motion.t[rows], motion.qd[rows, joint]
        fine_t = np.linspace(t[0], t[-1], (t.shape[0] - 1) * substeps + 1)
        fine_v = np.interp(fine_t, t, qd)
        pieces.append((rows, 0.5 * (fine_v[1:] + fine_v[:-1]), np.diff(fine_t)))
    return pieces


@dataclass(frozen=True)
class LuGre(Effect):
    """tau_f = s0 z + s1 dz/dt + s2 qd, dz/dt = qd - s0 |qd| z / g(qd), g = Fc + (Fs - Fc) exp(-(qd/vs)^2).

    Bristle deflection z (rad) integrated along the trajectory (8 substeps per sample, velocity linear between
    samples), starting each episode at its steady state z = sign(qd) g / s0. sigma0_Nm_rad s0 (N·m/rad),
    sigma1_Nms s1 and sigma2_Nms s2 (N·m·s/rad), coulomb_Nm Fc, static_Nm Fs (N·m), stribeck_rad_s vs (rad/s).
    Scaling s0, s1, s2, Fc, Fs together leaves z's dynamics unchanged: the torque is linear in the size.
    """

    sigma0_Nm_rad: float = 1500.0
    sigma1_Nms: float = 0.0
    sigma2_Nms: float = 0.0
    coulomb_Nm: float = 0.0
    static_Nm: float = 0.0
    stribeck_rad_s: float = 0.02
    substeps: int = 8
    name: ClassVar[str] = "lugre"
    library_class: ClassVar[str] = "friction"
    size_fields: ClassVar[tuple[str, ...]] = ("sigma0_Nm_rad", "sigma1_Nms", "sigma2_Nms", "coulomb_Nm",
                                              "static_Nm")

    def _g(self, v: np.ndarray) -> np.ndarray:
        return self.coulomb_Nm + (self.static_Nm - self.coulomb_Nm) * np.exp(-(v / self.stribeck_rad_s) ** 2)

    def load_torque(self, motion: Motion) -> np.ndarray:
        out = np.zeros(motion.n_samples)
        if self.coulomb_Nm == 0 and self.static_Nm == 0 and self.sigma2_Nms == 0:
            return _column(motion, self.joint, out)
        _check(self.name, self.sigma0_Nm_rad > 0 and self.coulomb_Nm > 0, "sigma0 and coulomb must be > 0")
        for rows, v, dt in _substep(motion, self.joint, self.substeps):
            qd = motion.qd[rows, self.joint]
            z0 = np.sign(qd[0]) * self._g(qd[0]) / self.sigma0_Nm_rad
            # dz/dt = v - |v| (s0 / g) z: rate_per_speed = s0 / g, target_per_speed = 1
            z_fine = _relax(z0, v, self.sigma0_Nm_rad / self._g(v), np.ones_like(v), dt)
            z = np.concatenate([[z0], z_fine[self.substeps - 1::self.substeps]])
            dz = qd - self.sigma0_Nm_rad * np.abs(qd) * z / self._g(qd)
            out[rows] = self.sigma0_Nm_rad * z + self.sigma1_Nms * dz + self.sigma2_Nms * qd
        return _column(motion, self.joint, out)


@dataclass(frozen=True)
class Dahl(Effect):
    """dF/dt = sigma qd (1 - sign(qd) F / Fc): tau_f = F, a hysteretic friction without a Stribeck dip.

    stiffness_Nm_rad sigma (N·m/rad, the rest stiffness), coulomb_Nm Fc (N·m); F integrated along the trajectory
    as in `LuGre`, from F = sign(qd) Fc at each episode start.
    """

    stiffness_Nm_rad: float = 800.0
    coulomb_Nm: float = 0.0
    substeps: int = 8
    name: ClassVar[str] = "dahl"
    library_class: ClassVar[str] = "friction"
    size_fields: ClassVar[tuple[str, ...]] = ("stiffness_Nm_rad", "coulomb_Nm")

    def load_torque(self, motion: Motion) -> np.ndarray:
        out = np.zeros(motion.n_samples)
        if self.coulomb_Nm == 0:
            return _column(motion, self.joint, out)
        for rows, v, dt in _substep(motion, self.joint, self.substeps):
            qd = motion.qd[rows, self.joint]
            f0 = float(np.sign(qd[0]) * self.coulomb_Nm)
            rate = np.full_like(v, self.stiffness_Nm_rad / self.coulomb_Nm)
            f_fine = _relax(f0, v, rate, np.full_like(v, self.stiffness_Nm_rad), dt)
            out[rows] = np.concatenate([[f0], f_fine[self.substeps - 1::self.substeps]])
        return _column(motion, self.joint, out)


@dataclass(frozen=True)
class ThermalFriction(Effect):
    """tau_f = Fc(t) tanh(qd / v), Fc(t) = Fw + (Fcold - Fw) exp(-(t - t0) / T): grease warming up.

    coulomb_cold_Nm Fcold at the first sample t0, coulomb_warm_Nm Fw (N·m), time_constant_s T (s),
    transition_rad_s v (rad/s). t counts through the pauses between episodes.
    """

    coulomb_cold_Nm: float = 0.0
    coulomb_warm_Nm: float = 0.0
    time_constant_s: float = 10.0
    transition_rad_s: float = 0.01
    name: ClassVar[str] = "thermal_friction"
    in_library: ClassVar[bool] = False
    library_class: ClassVar[str] = "friction"
    size_fields: ClassVar[tuple[str, ...]] = ("coulomb_cold_Nm", "coulomb_warm_Nm")

    def load_torque(self, motion: Motion) -> np.ndarray:
        _check(self.name, self.time_constant_s > 0, "time_constant_s must be > 0")
        level = self.coulomb_warm_Nm + (self.coulomb_cold_Nm - self.coulomb_warm_Nm) * np.exp(
            -(motion.t - motion.t[0]) / self.time_constant_s)
        return _column(motion, self.joint, level * np.tanh(motion.qd[:, self.joint] / self.transition_rad_s))


# ------------------------------------------------------------------------------------ position-dependent loads

@dataclass(frozen=True)
class GearRipple(Effect):
    """tau_r = A sin(n G q + phi): n cycles per revolution of the side whose angle is G q.

    amplitude_Nm A (N·m), cycles_per_rev n, gear_ratio G (1: joint side, e.g. n = 2, 3, 6 per joint revolution;
    G = the gear ratio: n per motor revolution), phase_rad phi.
    """

    amplitude_Nm: float = 0.0
    cycles_per_rev: float = 2.0
    gear_ratio: float = 1.0
    phase_rad: float = 0.0
    name: ClassVar[str] = "gear_ripple"
    library_class: ClassVar[str] = "gear_ripple"
    size_fields: ClassVar[tuple[str, ...]] = ("amplitude_Nm",)

    def load_torque(self, motion: Motion) -> np.ndarray:
        angle = self.cycles_per_rev * self.gear_ratio * motion.q[:, self.joint] + self.phase_rad
        return _column(motion, self.joint, self.amplitude_Nm * np.sin(angle))


@dataclass(frozen=True)
class JointSpring(Effect):
    """Spring in parallel with the drive, torque on the link -k (q - q0): the drive supplies +k (q - q0).

    stiffness_Nm_rad k (N·m/rad), rest_angle_rad q0 (rad).
    """

    stiffness_Nm_rad: float = 0.0
    rest_angle_rad: float = 0.0
    name: ClassVar[str] = "joint_spring"
    in_library: ClassVar[bool] = False
    library_class: ClassVar[str] = "joint_spring"
    size_fields: ClassVar[tuple[str, ...]] = ("stiffness_Nm_rad",)

    def load_torque(self, motion: Motion) -> np.ndarray:
        return _column(motion, self.joint, self.stiffness_Nm_rad * (motion.q[:, self.joint] - self.rest_angle_rad))


@dataclass(frozen=True)
class CableTension(Effect):
    """Dress-pack cable on joint i tensioned by joint j's bend: T = max(0, T0 + k r_j (q_j - q_j0)) (N).

    The cable pulls joint i with torque -r_i T, so its drive supplies +r_i T; it runs through joint j's hollow
    shaft and loads joint j with nothing. pretension_N T0 (N), stiffness_N_m k (N/m), lever_m r_i (m) at
    joint i, wrap_radius_m r_j (m) at joint j (its length grows r_j per rad), rest_angle_rad q_j0 (rad).
    A slack cable carries no tension (the max).
    """

    coupled_joint: int = 0
    pretension_N: float = 0.0
    stiffness_N_m: float = 0.0
    lever_m: float = 0.05
    wrap_radius_m: float = 0.05
    rest_angle_rad: float = 0.0
    name: ClassVar[str] = "cable_tension"
    in_library: ClassVar[bool] = False
    library_class: ClassVar[str] = "cable"
    size_fields: ClassVar[tuple[str, ...]] = ("pretension_N", "stiffness_N_m")

    def joints(self) -> tuple[int, ...]:
        return (self.joint, self.coupled_joint)

    def tension_N(self, q: np.ndarray) -> np.ndarray:
        stretch = self.wrap_radius_m * (q[:, self.coupled_joint] - self.rest_angle_rad)
        return np.maximum(0.0, self.pretension_N + self.stiffness_N_m * stretch)

    def load_torque(self, motion: Motion) -> np.ndarray:
        return _column(motion, self.joint, self.lever_m * self.tension_N(motion.q))


# ---------------------------------------------------------------------------------------------- model changes

@dataclass(frozen=True)
class LinkInertialChange(Effect):
    """Link of joint i (its child body): mass m -> m + dm, centre of mass c -> c + dc (link frame, m).

    mass_delta_kg dm (kg), com_shift_m dc [3] (m, the link's own frame); the rotational inertia about the
    centre of mass is scaled by (m + dm) / m (same shape, more material).
    """

    mass_delta_kg: float = 0.0
    com_shift_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    name: ClassVar[str] = "link_inertial"
    stage: ClassVar[str] = "model"
    library_class: ClassVar[str] = "link_inertial"
    linear: ClassVar[bool] = False

    def scaled(self, s: float) -> Effect:
        return dataclasses.replace(self, mass_delta_kg=self.mass_delta_kg * s,
                                   com_shift_m=tuple(float(c) * s for c in self.com_shift_m))

    def parameters(self) -> dict[str, Any]:
        return {"mass_delta_kg": self.mass_delta_kg, "com_shift_m": [float(c) for c in self.com_shift_m]}

    def apply(self, model: pin.Model) -> pin.Model:
        out = model.copy()
        body = self.joint + 1  # pinocchio joint 0 is the universe
        old = out.inertias[body]
        mass = old.mass + self.mass_delta_kg
        _check(self.name, mass > 0, f"link {self.joint + 1}: mass {old.mass} + {self.mass_delta_kg} kg is not > 0")
        inertia_c = old.inertia * (mass / old.mass)
        out.inertias[body] = pin.Inertia(mass, old.lever + np.asarray(self.com_shift_m, float), inertia_c)
        return out


@dataclass(frozen=True)
class BaseTilt(Effect):
    """True gravity g = R(a, theta) (0, 0, -9.80665) m/s^2, a = (cos psi, sin psi, 0); the log says level.

    angle_rad theta (rad), azimuth_rad psi (rad): the horizontal tilt axis in the base frame. Not placed on a
    joint (`joint` is unused, -1).
    """

    angle_rad: float = 0.0
    azimuth_rad: float = 0.0
    name: ClassVar[str] = "base_tilt"
    stage: ClassVar[str] = "model"
    library_class: ClassVar[str] = "base_tilt"
    size_fields: ClassVar[tuple[str, ...]] = ("angle_rad",)
    linear: ClassVar[bool] = False

    def joints(self) -> tuple[int, ...]:
        return ()

    def gravity(self, g_level: np.ndarray) -> np.ndarray:
        axis = np.array([np.cos(self.azimuth_rad), np.sin(self.azimuth_rad), 0.0])
        return pin.AngleAxis(self.angle_rad, axis).matrix() @ g_level

    def apply(self, model: pin.Model) -> pin.Model:
        out = model.copy()
        out.gravity.linear = self.gravity(np.array(model.gravity.linear))
        return out


# -------------------------------------------------------------------------------------------- sensor effects

@dataclass(frozen=True)
class SensorOffset(Effect):
    """tau_measured = tau + b: constant offset b = offset_Nm (N·m)."""

    offset_Nm: float = 0.0
    name: ClassVar[str] = "sensor_offset"
    stage: ClassVar[str] = "sensor"
    library_class: ClassVar[str] = "sensor_offset"
    size_fields: ClassVar[tuple[str, ...]] = ("offset_Nm",)

    def deviation(self, tau: np.ndarray, motion: Motion) -> np.ndarray:
        return _column(motion, self.joint, np.full(tau.shape[0], self.offset_Nm))


@dataclass(frozen=True)
class SensorGain(Effect):
    """tau_measured = (1 + e) tau: gain error e = gain_error (dimensionless; 0.02 = reads 2 % high)."""

    gain_error: float = 0.0
    name: ClassVar[str] = "sensor_gain"
    stage: ClassVar[str] = "sensor"
    library_class: ClassVar[str] = "sensor_gain"
    size_fields: ClassVar[tuple[str, ...]] = ("gain_error",)

    def deviation(self, tau: np.ndarray, motion: Motion) -> np.ndarray:
        return _column(motion, self.joint, self.gain_error * tau[:, self.joint])


@dataclass(frozen=True)
class SensorCrossTalk(Effect):
    """tau_measured_i = tau_i + c tau_j: joint i's sensor picks up joint j's torque, c = coefficient (-)."""

    source_joint: int = 0
    coefficient: float = 0.0
    name: ClassVar[str] = "sensor_crosstalk"
    stage: ClassVar[str] = "sensor"
    in_library: ClassVar[bool] = False
    library_class: ClassVar[str] = "crosstalk"
    size_fields: ClassVar[tuple[str, ...]] = ("coefficient",)

    def joints(self) -> tuple[int, ...]:
        return (self.joint, self.source_joint)

    def deviation(self, tau: np.ndarray, motion: Motion) -> np.ndarray:
        return _column(motion, self.joint, self.coefficient * tau[:, self.source_joint])


@dataclass(frozen=True)
class SensorCubic(Effect):
    """tau_measured = tau + a tau^3: cubic strain-gauge nonlinearity, a = cubic_per_Nm2 (1/(N·m)^2)."""

    cubic_per_Nm2: float = 0.0
    name: ClassVar[str] = "sensor_cubic"
    stage: ClassVar[str] = "sensor"
    in_library: ClassVar[bool] = False
    library_class: ClassVar[str] = "sensor_nonlinearity"
    size_fields: ClassVar[tuple[str, ...]] = ("cubic_per_Nm2",)

    def deviation(self, tau: np.ndarray, motion: Motion) -> np.ndarray:
        return _column(motion, self.joint, self.cubic_per_Nm2 * tau[:, self.joint] ** 3)


@dataclass(frozen=True)
class SensorSaturation(Effect):
    """tau_measured = S tanh(tau / S): a gain that saturates towards S = saturation_Nm (N·m); S = inf: none.

    `scaled(s)` divides S by s (a larger size is an earlier saturation).
    """

    saturation_Nm: float = float("inf")
    name: ClassVar[str] = "sensor_saturation"
    stage: ClassVar[str] = "sensor"
    in_library: ClassVar[bool] = False
    library_class: ClassVar[str] = "sensor_nonlinearity"
    linear: ClassVar[bool] = False

    def scaled(self, s: float) -> Effect:
        return dataclasses.replace(self, saturation_Nm=self.saturation_Nm / s if s > 0 else float("inf"))

    def deviation(self, tau: np.ndarray, motion: Motion) -> np.ndarray:
        x = tau[:, self.joint]
        if not np.isfinite(self.saturation_Nm):
            return _column(motion, self.joint, np.zeros_like(x))
        _check(self.name, self.saturation_Nm > 0, "saturation_Nm must be > 0")
        return _column(motion, self.joint, self.saturation_Nm * np.tanh(x / self.saturation_Nm) - x)


ALL_EFFECTS: tuple[type[Effect], ...] = (CoulombViscous, Stribeck, LuGre, Dahl, ThermalFriction, GearRipple,
                                          JointSpring, CableTension, LinkInertialChange, BaseTilt, SensorOffset,
                                          SensorGain, SensorCrossTalk, SensorCubic, SensorSaturation)
