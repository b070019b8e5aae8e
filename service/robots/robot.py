"""The in-memory robot: a Pinocchio model plus the facts the rest of the project needs about it."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import pinocchio as pin

from service.robots.description import RobotDescription, Sensing


def description_identity(description: RobotDescription, urdf_sha256: str | None) -> str:
    """sha256 of what defines a robot: the description as parsed (defaults filled) plus the URDF's content.

    For a URDF robot the `urdf` path is replaced by the sha256 of the URDF's bytes, so the identity follows the
    content, never where the files lie or how they were named. A DH robot's identity is the sha256 of its parsed
    description alone (canonical JSON, sorted keys).
    """
    payload = description.model_dump(mode="json")
    if payload.get("limits") is None:
        payload.pop("limits", None)  # absent overrides leave the identity of robots described before they existed
    if urdf_sha256 is not None:
        payload["urdf"] = {"sha256": urdf_sha256}
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


@dataclass(frozen=True)
class SensingSpec:
    """How a robot measures its joints' load.

    joint_torque: tau_measured (N·m) from strain-gauge sensors, `torque_range` ±, `torque_resolution` per count,
    `relative_error` fraction. motor_current: tau_joint = K_T · gear · I (seed 001 eq. 5), I in A.
    """

    mode: Literal["joint_torque", "motor_current"]
    torque_range: np.ndarray | None = None
    torque_resolution: np.ndarray | None = None
    relative_error: np.ndarray | None = None
    torque_constant: np.ndarray | None = None
    gear_ratio: np.ndarray | None = None
    current_range: np.ndarray | None = None
    current_resolution: np.ndarray | None = None
    has_ft_sensor: bool = False
    ft_force_resolution: float | None = None
    ft_torque_resolution: float | None = None

    @staticmethod
    def from_description(s: Sensing, dof: int) -> SensingSpec:
        def arr(values: list[float] | None) -> np.ndarray | None:
            return None if values is None else np.asarray(values, dtype=float)

        ts, mc, ft = s.torque_sensors, s.motor_currents, s.ft_sensor
        return SensingSpec(
            mode=s.mode,
            torque_range=arr(ts.range) if ts else None,
            torque_resolution=arr(ts.resolution) if ts else None,
            relative_error=arr(ts.relative_error) if ts else None,
            torque_constant=arr(mc.torque_constant) if mc else None,
            gear_ratio=arr(mc.gear_ratio) if mc else None,
            current_range=arr(mc.current_range) if mc else None,
            current_resolution=arr(mc.current_resolution) if mc else None,
            has_ft_sensor=ft is not None,
            ft_force_resolution=ft.force_resolution if ft else None,
            ft_torque_resolution=ft.torque_resolution if ft else None,
        )

    @property
    def current_to_torque(self) -> np.ndarray:
        """Per-joint factor K_T·gear (N·m/A): tau_joint = factor · I_motor."""
        if self.torque_constant is None or self.gear_ratio is None:
            raise ValueError("this robot has no motor-current sensing")
        return self.torque_constant * self.gear_ratio


@dataclass(frozen=True, eq=False)
class Robot:
    """A serial robot: Pinocchio model (base = world frame), joint facts, sensing, reach definition.

    The Pinocchio model is shared and read-only by convention; every computation makes its own `pin.Data`.
    """

    id: str
    name: str
    model: pin.Model = field(repr=False)
    joint_names: tuple[str, ...]
    joint_types: tuple[str, ...]
    sensing: SensingSpec = field(repr=False)
    reach_joints: tuple[int, int]
    max_payload_kg: float
    source: str = field(repr=False)
    description: RobotDescription = field(repr=False)
    #: `description_identity`: sha256 of the parsed description and the URDF's content (not of any path).
    identity: str = ""
    #: Fields a URDF sidecar left out, with the value they were given (dotted names, e.g. sensing.torque_sensors).
    defaults: dict[str, Any] = field(default_factory=dict, repr=False)
    #: Placeholder-limit warnings (e.g. a URDF's 1000 rad/s), each saying which sidecar override fixes it.
    warnings: tuple[str, ...] = ()

    @property
    def dof(self) -> int:
        return int(self.model.nv)

    @property
    def sensing_mode(self) -> str:
        return self.sensing.mode

    @property
    def has_ft_sensor(self) -> bool:
        return self.sensing.has_ft_sensor

    @property
    def is_prismatic(self) -> np.ndarray:
        return np.array([t == "prismatic" for t in self.joint_types])

    @property
    def lower(self) -> np.ndarray:
        return np.asarray(self.model.lowerPositionLimit, dtype=float).copy()

    @property
    def upper(self) -> np.ndarray:
        return np.asarray(self.model.upperPositionLimit, dtype=float).copy()

    @property
    def velocity_limit(self) -> np.ndarray:
        return np.asarray(self.model.velocityLimit, dtype=float).copy()

    @property
    def effort_limit(self) -> np.ndarray:
        return np.asarray(self.model.effortLimit, dtype=float).copy()

    @property
    def joint_units(self) -> tuple[str, ...]:
        return tuple("m" if t == "prismatic" else "rad" for t in self.joint_types)

    @property
    def torque_units(self) -> tuple[str, ...]:
        return tuple("N" if t == "prismatic" else "N·m" for t in self.joint_types)

    @property
    def total_mass_kg(self) -> float:
        return float(sum(self.model.inertias[j].mass for j in range(1, self.model.njoints)))

    def inertial_parameters(self) -> np.ndarray:
        """Stacked standard inertial parameters (10 per link: m, m·c, I at joint origin), pinocchio order."""
        return np.concatenate([self.model.inertias[j].toDynamicParameters() for j in range(1, self.model.njoints)])

    def random_configurations(self, n: int, rng: np.random.Generator, margin: float = 0.0) -> np.ndarray:
        """Uniform random joint positions within the limits shrunk by `margin` (fraction of the range), [n, dof]."""
        lo, hi = self.lower, self.upper
        span = hi - lo
        return rng.uniform(lo + margin * span, hi - margin * span, size=(n, self.dof))

    def check_within_limits(self, q: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        """Boolean mask [N] of samples whose joint positions lie within the limits."""
        q = np.atleast_2d(q)
        return np.all((q >= self.lower - tol) & (q <= self.upper + tol), axis=1)

    def fingerprint(self) -> str:
        """The robot's identity (sha256, see `description_identity`): bundles record it to refuse another arm."""
        return self.identity or description_identity(self.description, None)

    def limits(self) -> dict[str, dict[str, float]]:
        """Joint limits in force, by joint name: lower/upper (rad or m), velocity (rad/s or m/s), effort (N·m or N)."""
        lo, hi, vel, eff = self.lower, self.upper, self.velocity_limit, self.effort_limit
        return {name: {"lower": float(lo[k]), "upper": float(hi[k]), "velocity": float(vel[k]),
                       "effort": float(eff[k])} for k, name in enumerate(self.joint_names)}

    def summary(self) -> dict[str, object]:
        return {
            "id": self.id,
            "name": self.name,
            "dof": self.dof,
            "joint_names": list(self.joint_names),
            "joint_types": list(self.joint_types),
            "sensing": self.sensing.mode,
            "ft_sensor": self.sensing.has_ft_sensor,
            "mass_kg": round(self.total_mass_kg, 3),
            "max_payload_kg": self.max_payload_kg,
        }
