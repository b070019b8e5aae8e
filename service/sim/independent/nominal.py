"""Nominal rigid-robot simulator of the independent generator: excitation motion, rigid torque, sensing.

The robot is the rigid Pinocchio model of `service.robots.get_robot(id).model` (base = world frame). The drive
torque of joint i (N·m, or N for a prismatic joint) is

    tau_drive = M(q) qdd + C(q, qd) qd + g(q) + sum_k tau_load_k(q, qd, t)

with `pinocchio.rnea` on the (possibly altered) model and the load torques of the effects in
`service.sim.independent.effects`. The measured torque is tau_drive plus the sensor effects' deviations plus
white Gaussian noise of stated std, then quantised to the sensor's resolution; a current-sensed recording logs
I = tau_measured / (K_T gear) (A) instead, quantised to the current resolution.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from service.robots import Robot

#: Standard gravity (m/s^2); the level base of the recordings is g = (0, 0, -G_STANDARD) in the base frame.
G_STANDARD = 9.80665
#: Angular frequencies above this many times the fundamental are not used by the excitation.
N_HARMONICS = 5


@dataclass(frozen=True)
class Motion:
    """The true joint motion: t [N] s (continuous over episodes), q [N, n] rad, qd rad/s, qdd rad/s^2."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    episode: np.ndarray

    @property
    def n_samples(self) -> int:
        return int(self.t.shape[0])

    def episode_slices(self) -> list[slice]:
        """Row ranges of the episodes, in order (each a contiguous block)."""
        starts = np.flatnonzero(np.diff(self.episode, prepend=self.episode[0] - 1))
        ends = np.append(starts[1:], self.episode.shape[0])
        return [slice(int(a), int(b)) for a, b in zip(starts, ends, strict=True)]


@dataclass(frozen=True)
class NoiseSpec:
    """Measurement noise: white Gaussian stds per channel and whether values are quantised.

    tau_std: [n] N·m on the measured torque (for a current recording the same N·m, i.e. tau_std / (K_T gear) A);
    q_std rad, qd_std rad/s, qdd_std rad/s^2 on the logged kinematics (the effects act on the true motion).
    """

    tau_std: np.ndarray
    q_std: float = 2e-5
    qd_std: float = 2e-3
    qdd_std: float = 2e-2
    quantize: bool = True

    @staticmethod
    def for_robot(robot: Robot, relative_tau_std: float = 0.0015) -> NoiseSpec:
        """Torque noise std = relative_tau_std x the joint's effort limit (iiwa7 joint 1: 0.26 N·m)."""
        return NoiseSpec(tau_std=relative_tau_std * np.asarray(robot.effort_limit, dtype=float))

    @staticmethod
    def none(dof: int) -> NoiseSpec:
        return NoiseSpec(tau_std=np.zeros(dof), q_std=0.0, qd_std=0.0, qdd_std=0.0, quantize=False)

    def to_dict(self) -> dict[str, object]:
        return {"tau_std_Nm": [float(x) for x in self.tau_std], "q_std_rad": self.q_std,
                "qd_std_rad_s": self.qd_std, "qdd_std_rad_s2": self.qdd_std, "quantized": self.quantize}


def excitation(robot: Robot, rng: np.random.Generator, *, rate_hz: float = 250.0, n_episodes: int = 3,
               episode_s: float = 6.0, pause_s: float = 2.0, base_hz: float = 0.2,
               max_speed_fraction: float = 0.6, max_acc: float = 6.0, max_amplitude: float = 1.2) -> Motion:
    """Sum-of-sines excitation per joint and episode, inside the joint limits.

    q_i(t) = c_i + sum_{k=1..5} a_ik sin(2 pi k f0 t + phi_ik) (rad), f0 = base_hz. Per episode the centre c_i
    is drawn in the middle 40 % of the joint range, the weights a_ik ~ U(-1, 1) / k are scaled by one factor
    per joint so that |q - c| <= min(distance to the nearer limit - 5 % of the range, max_amplitude),
    |qd| <= max_speed_fraction x the velocity limit and |qdd| <= max_acc (rad/s^2), each bound by the sum of
    absolute harmonic amplitudes. qd and qdd are the exact derivatives. Episodes are separated by pause_s of
    rest (t keeps counting, so slow effects such as heating see the elapsed time).
    """
    lower, upper = np.asarray(robot.lower, float), np.asarray(robot.upper, float)
    vmax = max_speed_fraction * np.asarray(robot.velocity_limit, float)
    span = upper - lower
    n = robot.dof
    n_ep = int(round(episode_s * rate_hz))
    omega = 2 * np.pi * base_hz * np.arange(1, N_HARMONICS + 1)
    ts, qs, qds, qdds, eps = [], [], [], [], []
    t_start = 0.0
    for e in range(n_episodes):
        t = t_start + np.arange(n_ep) / rate_hz
        centre = lower + span * rng.uniform(0.3, 0.7, n)
        weights = rng.uniform(-1, 1, (n, N_HARMONICS)) / np.arange(1, N_HARMONICS + 1)
        phase = rng.uniform(0, 2 * np.pi, (n, N_HARMONICS))
        reach = np.minimum(np.minimum(centre - lower, upper - centre) - 0.05 * span, max_amplitude)
        abs_w = np.abs(weights)
        scale = np.minimum.reduce([reach / abs_w.sum(1), vmax / (abs_w @ omega), max_acc / (abs_w @ omega**2)])
        amp = weights * scale[:, None]
        arg = omega[None, None, :] * t[:, None, None] + phase[None]  # [N, n, K]
        qs.append(centre + np.einsum("nik,ik->ni", np.sin(arg), amp))
        qds.append(np.einsum("nik,ik->ni", np.cos(arg), amp * omega))
        qdds.append(-np.einsum("nik,ik->ni", np.sin(arg), amp * omega**2))
        ts.append(t)
        eps.append(np.full(n_ep, e, dtype=np.int64))
        t_start = t[-1] + 1.0 / rate_hz + pause_s
    return Motion(t=np.concatenate(ts), q=np.vstack(qs), qd=np.vstack(qds), qdd=np.vstack(qdds),
                  episode=np.concatenate(eps))


def level_model(robot: Robot) -> pin.Model:
    """A copy of the robot's model with the level-base gravity (0, 0, -G_STANDARD) m/s^2."""
    model = robot.model.copy()
    model.gravity.linear = np.array([0.0, 0.0, -G_STANDARD])
    return model


def rigid_torque(model: pin.Model, motion: Motion) -> np.ndarray:
    """tau = M(q) qdd + C(q, qd) qd + g(q) per sample (`pinocchio.rnea`), [N, n] N·m."""
    data = model.createData()
    out = np.empty_like(motion.q)
    for k in range(motion.n_samples):
        out[k] = pin.rnea(model, data, motion.q[k], motion.qd[k], motion.qdd[k])
    return out


@dataclass(frozen=True)
class Simulated:
    """One simulated recording: true and measured torques and the logged channels.

    tau_drive [N, n] N·m: what the drives exert; tau_sensed: the torque sensors' noise-free reading (tau_drive
    plus sensor deviations); effort: the logged effort channel with noise (N·m for "tau", A for "cur");
    q/qd/qdd_logged: the logged kinematics with noise.
    """

    motion: Motion
    tau_rigid: np.ndarray
    tau_drive: np.ndarray
    tau_sensed: np.ndarray
    effort: np.ndarray
    channel: str
    q_logged: np.ndarray
    qd_logged: np.ndarray
    qdd_logged: np.ndarray


def sensed_torque(robot: Robot, motion: Motion, effects: Sequence[object]) -> tuple[np.ndarray, ...]:
    """(tau_rigid, tau_drive, tau_sensed), noise-free, for the effects (see the module docstring).

    Model effects alter a copy of the level model in the given order; load effects add their drive torques;
    sensor effects each add their deviation computed from the true drive torque (so two sensor effects on one
    joint superpose instead of compounding).
    """
    model = level_model(robot)
    for effect in effects:
        if effect.stage == "model":
            model = effect.apply(model)
    tau_rigid = rigid_torque(model, motion)
    tau_drive = tau_rigid.copy()
    for effect in effects:
        if effect.stage == "load":
            tau_drive += effect.load_torque(motion)
    tau_sensed = tau_drive.copy()
    for effect in effects:
        if effect.stage == "sensor":
            tau_sensed += effect.deviation(tau_drive, motion)
    return tau_rigid, tau_drive, tau_sensed


def simulate(robot: Robot, motion: Motion, effects: Sequence[object], noise: NoiseSpec,
             rng: np.random.Generator, channel: str = "tau") -> Simulated:
    """Drive and measured torques of `motion` with `effects`, logged with `noise` on the `channel`.

    channel "tau": tau_logged = round((tau_sensed + n) / r) r, n ~ N(0, tau_std^2), r the torque resolution;
    channel "cur" (motor-current robots): I_logged = round(((tau_sensed + n) / (K_T gear)) / r_I) r_I (A).
    Without quantisation the rounding is left out; a zero noise spec gives tau_logged = tau_sensed exactly.
    """
    if channel not in ("tau", "cur"):
        raise ValueError(f"channel {channel!r}: use 'tau' or 'cur'")
    tau_rigid, tau_drive, tau_sensed = sensed_torque(robot, motion, effects)
    shape = tau_sensed.shape
    tau_noisy = tau_sensed + rng.standard_normal(shape) * noise.tau_std if np.any(noise.tau_std) else tau_sensed
    sensing = robot.sensing
    if channel == "cur":
        effort = tau_noisy / sensing.current_to_torque
        resolution = sensing.current_resolution
    else:
        effort = tau_noisy
        resolution = sensing.torque_resolution
    if noise.quantize and resolution is not None:
        effort = np.round(effort / resolution) * resolution

    def noisy(x: np.ndarray, std: float) -> np.ndarray:
        return x + rng.standard_normal(x.shape) * std if std > 0 else x.copy()

    return Simulated(motion=motion, tau_rigid=tau_rigid, tau_drive=tau_drive, tau_sensed=tau_sensed,
                     effort=effort, channel=channel, q_logged=noisy(motion.q, noise.q_std),
                     qd_logged=noisy(motion.qd, noise.qd_std), qdd_logged=noisy(motion.qdd, noise.qdd_std))
