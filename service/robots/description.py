"""Robot description files: the YAML schema for DH robots and for the sidecar of a user's URDF.

A DH robot file (`convention: standard` or `modified`) describes the whole arm: one entry per joint with its DH
row, limits and the inertial parameters of the link that joint moves. A URDF sidecar (`urdf: file.urdf`) only
names the frames, the joints to use and the sensing mode; kinematics and inertias come from the URDF. A sidecar
needs only convention, urdf, flange_parent and sensing.mode: `service.robots.sidecar` fills in the rest before
this schema validates it.

Conventions (used by `service.robots.build`):
- standard DH (Denavit-Hartenberg 1955, as in Spong): ^{i-1}T_i = Rz(theta_i + q_i) Tz(d_i) Tx(a_i) Rx(alpha_i);
  joint i moves about/along z_{i-1}; link i's inertial parameters are given in DH frame {i}.
- modified DH (Craig 1986): ^{i-1}T_i = Rx(alpha_{i-1}) Tx(a_{i-1}) Rz(theta_i + q_i) Tz(d_i), the row of joint i
  holding alpha_{i-1}, a_{i-1}, theta_i, d_i; joint i moves about/along z_i; link i's inertia is given in frame {i}.
  For a prismatic joint q_i adds to d_i instead of theta_i (both conventions).
Units: metres, radians, kilograms, kg·m², N·m (N for prismatic), N·m/A, A.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class LinkInertia(_Strict):
    """Inertial parameters of one link, in the link's DH frame {i} (standard) or joint frame (modified)."""

    mass: float = Field(ge=0.0, description="kg")
    com: tuple[float, float, float] = Field(description="centre of mass in the link frame, m")
    # Inertia tensor about the centre of mass, axes of the link frame: ixx, iyy, izz, ixy, ixz, iyz (kg·m²).
    inertia: tuple[float, float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    source: str = Field(default="", description="where the numbers come from")


class JointEntry(_Strict):
    name: str
    type: Literal["revolute", "prismatic"] = "revolute"
    a: float = 0.0
    alpha: float = 0.0
    d: float = 0.0
    theta: float = 0.0
    lower: float
    upper: float
    velocity: float = Field(gt=0.0, description="rad/s or m/s")
    effort: float = Field(gt=0.0, description="N·m or N")
    # Rotor inertia reflected to the joint side (kg·m²); included in M(q) as pinocchio's armature.
    armature: float = 0.0
    link: LinkInertia

    @model_validator(mode="after")
    def _limits_ordered(self) -> JointEntry:
        if not self.lower < self.upper:
            raise ValueError(f"joint {self.name}: lower limit {self.lower} must be below upper {self.upper}")
        return self


class FrameEntry(_Strict):
    """A fixed frame: translation (m) and roll-pitch-yaw (rad, fixed axes x-y-z) from its parent frame."""

    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    source: str = ""


class TorqueSensors(_Strict):
    """Joint torque sensors, one entry per joint (seed 000 §2.1 for the iiwa)."""

    range: list[float] = Field(description="± measuring range, N·m (N for prismatic)")
    resolution: list[float] = Field(description="N·m (N)")
    relative_error: list[float] = Field(description="datasheet relative measuring error, fraction (0.02 = 2%)")
    source: str = ""


class MotorCurrents(_Strict):
    """Motor current sensing: tau_joint = K_T · gear · I (seed 001 eq. 5-6)."""

    torque_constant: list[float] = Field(description="K_T per motor, N·m/A (N/A for a linear motor)")
    gear_ratio: list[float] = Field(description="motor turns per joint turn (or per metre for a ball screw, 1/m·2π)")
    current_range: list[float] = Field(description="± peak current, A")
    current_resolution: list[float] = Field(description="A per count")
    source: str = ""


class FTSensor(_Strict):
    """A 6-axis force/torque sensor between flange and tool (seed 003)."""

    model: str
    force_range: float = Field(description="N per axis")
    torque_range: float = Field(description="N·m per axis")
    force_resolution: float
    torque_resolution: float
    mount: FrameEntry = FrameEntry()
    source: str = ""


class Sensing(_Strict):
    mode: Literal["joint_torque", "motor_current"]
    torque_sensors: TorqueSensors | None = None
    motor_currents: MotorCurrents | None = None
    ft_sensor: FTSensor | None = None

    @model_validator(mode="after")
    def _mode_has_spec(self) -> Sensing:
        if self.mode == "joint_torque" and self.torque_sensors is None:
            raise ValueError("sensing.mode joint_torque needs sensing.torque_sensors")
        if self.mode == "motor_current" and self.motor_currents is None:
            raise ValueError("sensing.mode motor_current needs sensing.motor_currents")
        return self


class Reach(_Strict):
    """Arm reach as in seed 000 §3.3: distance between two joint origins (1-based joint numbers)."""

    shoulder_joint: int = Field(ge=1)
    wrist_joint: int = Field(ge=1)


class JointLimits(_Strict):
    """Override of one URDF joint's limits (rad or m, rad/s or m/s, N·m or N); unset values keep the URDF's."""

    lower: float | None = None
    upper: float | None = None
    velocity: float | None = Field(default=None, gt=0.0, description="rad/s or m/s")
    effort: float | None = Field(default=None, gt=0.0, description="N·m or N")


class PayloadSpec(_Strict):
    max_mass: float = Field(ge=0.0, description="rated payload, kg")


class RobotDescription(_Strict):
    """A robot description file; exactly one of `joints` (DH) or `urdf` is given."""

    id: str
    name: str
    source: str = Field(description="where the kinematics come from")
    convention: Literal["standard", "modified", "urdf"]
    joints: list[JointEntry] | None = None
    urdf: str | None = Field(default=None, description="URDF path, relative to the YAML file")
    urdf_joints: list[str] | None = Field(default=None, description="joints to keep, in order; others are locked")
    urdf_lock: dict[str, float] | None = Field(default=None, description="joint name -> locked position")
    base: FrameEntry = FrameEntry()
    flange_parent: str | None = Field(default=None, description="URDF only: frame the flange is attached to")
    limits: dict[str, JointLimits] | None = Field(default=None, description="URDF only: joint name -> limit overrides")
    flange: FrameEntry = FrameEntry()
    tool: FrameEntry = FrameEntry()
    sensing: Sensing
    reach: Reach
    payload: PayloadSpec = PayloadSpec(max_mass=0.0)
    notes: str = ""

    @model_validator(mode="after")
    def _one_kind(self) -> RobotDescription:
        if self.convention == "urdf":
            if self.urdf is None:
                raise ValueError("convention urdf needs the 'urdf' path")
        elif self.limits is not None:
            raise ValueError("limits overrides are for URDF sidecars; a DH file gives lower/upper/velocity/effort "
                             "in each joint entry")
        elif not self.joints:
            raise ValueError(f"convention {self.convention} needs a non-empty 'joints' list")
        n = len(self.joints) if self.joints else len(self.urdf_joints or [])
        for what, lst in self._per_joint_lists():
            if n and lst is not None and len(lst) != n:
                raise ValueError(f"{what} has {len(lst)} entries for {n} joints")
        return self

    def _per_joint_lists(self) -> list[tuple[str, list[float] | None]]:
        s = self.sensing
        out: list[tuple[str, list[float] | None]] = []
        if s.torque_sensors is not None:
            ts = s.torque_sensors
            out += [("sensing.torque_sensors.range", ts.range), ("sensing.torque_sensors.resolution", ts.resolution),
                    ("sensing.torque_sensors.relative_error", ts.relative_error)]
        if s.motor_currents is not None:
            mc = s.motor_currents
            out += [("sensing.motor_currents.torque_constant", mc.torque_constant),
                    ("sensing.motor_currents.gear_ratio", mc.gear_ratio),
                    ("sensing.motor_currents.current_range", mc.current_range),
                    ("sensing.motor_currents.current_resolution", mc.current_resolution)]
        return out
