"""URDF sidecars: four required fields, every other one defaulted from the URDF, limit overrides, placeholder limits.

A sidecar names what a URDF does not say: which frame is the flange and how the joints are sensed. Required:
`convention: urdf`, `urdf` (path relative to the sidecar), `flange_parent` (a URDF link or frame) and
`sensing.mode`. Everything else is filled in here, and the filled-in fields are reported (`Robot.defaults`):

- `id`: the sidecar's file name (arm.yaml -> arm), lower-cased, characters other than a-z 0-9 _ - replaced by _;
- `name`: the URDF's `<robot name=...>`; `source`: the URDF's file name and sha256;
- `urdf_joints`: every joint of the URDF, in the URDF's tree order;
- `sensing.torque_sensors` (mode joint_torque): range = the joints' effort limits (after `limits` overrides),
  resolution = range x 7.6e-6 (the resolution/range ratio of the iiwa 7 sensors, 1.344e-3 / 176 N·m, seed 000
  §2.1), relative_error = 0.02 (the iiwa figure);
- `sensing.motor_currents.current_range` / `current_resolution` (mode motor_current, where `torque_constant`
  and `gear_ratio` stay required): range = effort / (K_T · gear), resolution = range / 4096 (a 12-bit reading);
- `reach`: shoulder = joint 1, wrist = the last joint; `base`, `flange`, `tool`: identity; `payload.max_mass`: 0.

`limits: {JOINT: {lower, upper, velocity, effort}}` overrides the URDF's limits joint by joint (unset values keep
the URDF's). Placeholder limits, the values URDF generators write when nobody measured (the hopper teststand URDF
says 1000 rad/s, 1000 N·m and ±10 rad for every joint), are detected on the URDF values still in force and
reported as warnings: velocity >= 100 rad/s (m/s), effort >= 1000 N·m (N), |lower| or |upper| >= 10 rad (m),
and a zero velocity or effort (a URDF that gave none). The shipped arms stay inside the velocity and range
rules (fastest joint 18.8 rad/s on the psm, widest range ±2π rad on the ur5); a heavy arm's real effort can
pass 1000 N·m (heavy6: 30 kN·m), which is why a value set under `limits` is never flagged.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
from pydantic import ValidationError

from service.errors import RobotDescriptionError
from service.robots.description import JointLimits, RobotDescription

#: Default torque-sensor resolution as a fraction of the range: the iiwa 7 ratio 1.344e-3 / 176 (seed 000 §2.1).
DEFAULT_TORQUE_RESOLUTION_PER_RANGE = 7.6e-6
#: Default relative measuring error of a joint torque sensor (the iiwa's 2 %, seed 000 §2.1).
DEFAULT_TORQUE_RELATIVE_ERROR = 0.02
#: Default current-reading counts over the ± range (12 bit), as in the ur5 sidecar's estimate.
DEFAULT_CURRENT_COUNTS = 4096
#: Placeholder thresholds (rad/s or m/s, N·m or N, rad or m): at or beyond these a limit is taken as unmeasured.
PLACEHOLDER_VELOCITY = 100.0
PLACEHOLDER_EFFORT = 1000.0
PLACEHOLDER_POSITION = 10.0

#: The required fields and what to put there (the text of the error naming a missing one).
REQUIRED_FIELDS: dict[str, str] = {
    "convention": "add `convention: urdf`",
    "urdf": "add `urdf: FILE.urdf` (the URDF path, relative to this sidecar)",
    "flange_parent": "add `flange_parent: LINK`, the URDF link the tool flange is bolted to (usually the last "
                     "link of the arm)",
    "sensing.mode": "add `sensing: {mode: joint_torque}` (joint torque sensors) or `sensing: {mode: motor_current}`"
                    " with sensing.motor_currents.torque_constant and gear_ratio",
}


@dataclass(frozen=True)
class UrdfSource:
    """The URDF bytes a robot was built from: where they were read, their sha256 and the text itself."""

    path: str
    sha256: str
    xml: str = field(repr=False)


@dataclass(frozen=True)
class LoadedSidecar:
    """A URDF sidecar with its defaults filled in; `defaults` maps each filled field (dotted name) to its value."""

    description: RobotDescription
    urdf: UrdfSource
    defaults: dict[str, Any]
    warnings: tuple[str, ...]


def _example_robot_data_urdf(name: str) -> str:
    """Path of a URDF shipped by the example-robot-data package (`urdf: example-robot-data:panda`)."""
    try:
        from example_robot_data.utils import getModelPath  # type: ignore[import-not-found]
    except ImportError as exc:  # pragma: no cover - dependency of the package
        raise RobotDescriptionError(name, "example-robot-data-loaders is not installed") from exc
    table = {
        "panda": ("panda_description", "/urdf/panda.urdf"),
        "ur5": ("ur_description", "/urdf/ur5_robot.urdf"),
    }
    if name not in table:
        raise RobotDescriptionError(name, f"example-robot-data robot must be one of {sorted(table)}")
    pkg, sub = table[name]
    return f"{getModelPath(pkg + sub)}/{pkg}{sub}"


def urdf_path_for(urdf: str, sidecar_dir: Path) -> Path:
    """The URDF file a sidecar's `urdf` entry names: relative paths resolve against the sidecar's directory."""
    if urdf.startswith("example-robot-data:"):
        return Path(_example_robot_data_urdf(urdf.split(":", 1)[1]))
    return (sidecar_dir / urdf).resolve()


def read_urdf(path: Path, named_by: str) -> UrdfSource:
    """Read a URDF once: the bytes hashed are the bytes parsed."""
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise RobotDescriptionError(named_by, f"URDF file {path} cannot be read ({exc.strerror}); check the `urdf` "
                                              "path (relative to the sidecar)") from None
    try:
        xml = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise RobotDescriptionError(str(path), f"URDF is not UTF-8 text: {exc}") from None
    return UrdfSource(path=str(path), sha256=hashlib.sha256(data).hexdigest(), xml=xml)


def distinct_frame_names(xml: str) -> str:
    """The URDF with every fixed joint that shares its name with a link renamed `<name>_joint`.

    Vendor URDFs (Baxter's `left_hand`, ...) name a fixed joint like its child link; Pinocchio makes a frame of
    each, and locking joints then fails on the two frames of one name. Only such fixed joints change (they move
    nothing and no sidecar names them); the identity still hashes the original bytes.
    """
    import xml.etree.ElementTree as ET

    try:
        root = ET.fromstring(xml)
    except ET.ParseError:
        return xml  # Pinocchio's parser names the problem
    links = {link.get("name") for link in root.iter("link")}
    taken = links | {j.get("name") for j in root.iter("joint")}
    changed = False
    for joint in root.iter("joint"):
        name = joint.get("name")
        if joint.get("type") == "fixed" and name in links:
            new = f"{name}_joint"
            while new in taken:
                new += "_"
            joint.set("name", new)
            taken.add(new)
            changed = True
    return ET.tostring(root, encoding="unicode") if changed else xml


def parse_urdf(src: UrdfSource) -> pin.Model:
    """The full Pinocchio model of a URDF (every joint movable; meshes are not needed for dynamics)."""
    try:
        return pin.buildModelFromXML(distinct_frame_names(src.xml))
    except Exception as exc:  # pinocchio raises plain RuntimeError/ValueError on a bad URDF
        raise RobotDescriptionError(src.path, f"pinocchio could not parse the URDF: {exc}") from exc


def default_robot_id(sidecar_name: str) -> str:
    """Robot id from the sidecar's file name: lower case, anything but a-z 0-9 _ - replaced by _."""
    stem = Path(sidecar_name).stem.lower()
    return re.sub(r"[^a-z0-9_-]", "_", stem).strip("_") or "robot"


def _missing_required(raw: dict[str, Any]) -> list[str]:
    missing = [key for key in ("convention", "urdf", "flange_parent") if raw.get(key) in (None, "")]
    sensing = raw.get("sensing")
    if not isinstance(sensing, dict) or sensing.get("mode") in (None, ""):
        missing.append("sensing.mode")
    return missing


def check_required(raw: dict[str, Any], where: str) -> None:
    """Refuse a sidecar lacking a required field, naming each missing field and what to put there."""
    missing = _missing_required(raw)
    if missing:
        hints = "; ".join(f"{key}: {REQUIRED_FIELDS[key]}" for key in missing)
        noun = "field" if len(missing) == 1 else "fields"
        raise RobotDescriptionError(where, f"missing required {noun} {', '.join(missing)} ({hints})")
    if raw["convention"] != "urdf":
        raise RobotDescriptionError(where, f"convention is {raw['convention']!r}: a URDF sidecar says convention: urdf")


def is_one_dof(model: pin.Model, joint_id: int) -> bool:
    return model.joints[joint_id].nq == 1 and model.joints[joint_id].nv == 1


@dataclass(frozen=True)
class JointLimitsInForce:
    """Limits of the kept joints, URDF values with the sidecar's overrides applied (rad|m, rad/s|m/s, N·m|N)."""

    names: tuple[str, ...]
    prismatic: tuple[bool, ...]
    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray
    #: Per joint, the limit names (lower, upper, velocity, effort) the sidecar set: these are never placeholders.
    overridden: tuple[frozenset[str], ...] = ()

    def is_overridden(self, k: int, what: str) -> bool:
        return bool(self.overridden) and what in self.overridden[k]


def overridden_fields(names: tuple[str, ...] | list[str],
                      overrides: dict[str, JointLimits] | None) -> tuple[frozenset[str], ...]:
    """Per joint, which limits the sidecar's `limits` section sets."""
    overrides = overrides or {}
    return tuple(frozenset(k for k, v in overrides[n].model_dump().items() if v is not None) if n in overrides
                 else frozenset() for n in names)


def limits_in_force(full: pin.Model, keep: list[str], overrides: dict[str, JointLimits] | None,
                    where: str) -> JointLimitsInForce:
    """URDF limits of the joints in `keep` with `overrides` applied; unknown or locked joints are refused."""
    overrides = overrides or {}
    unknown = [name for name in overrides if name not in keep]
    if unknown:
        raise RobotDescriptionError(where, f"limits name joints {unknown} that are not among the robot's joints "
                                           f"{keep}; override only joints listed in urdf_joints")
    lower, upper, velocity, effort, prismatic = [], [], [], [], []
    for name in keep:
        jid = full.getJointId(name)
        iq, iv = full.joints[jid].idx_q, full.joints[jid].idx_v
        o = overrides.get(name, JointLimits())
        lo = float(full.lowerPositionLimit[iq]) if o.lower is None else o.lower
        hi = float(full.upperPositionLimit[iq]) if o.upper is None else o.upper
        if not lo < hi:
            raise RobotDescriptionError(where, f"joint {name}: lower limit {lo} must be below upper {hi}; set "
                                               f"limits.{name}.lower and .upper")
        lower.append(lo)
        upper.append(hi)
        velocity.append(float(full.velocityLimit[iv]) if o.velocity is None else o.velocity)
        effort.append(float(full.effortLimit[iv]) if o.effort is None else o.effort)
        short = full.joints[jid].shortname()
        prismatic.append("Prismatic" in short or short.startswith("JointModelP"))
    return JointLimitsInForce(tuple(keep), tuple(prismatic), np.array(lower), np.array(upper), np.array(velocity),
                              np.array(effort), overridden_fields(keep, overrides))


def placeholder_warnings(lim: JointLimitsInForce) -> list[str]:
    """One line per joint whose limits look like placeholders (rule in the module docstring), with the fix."""
    out = []
    for k, name in enumerate(lim.names):
        pos_u, vel_u, eff_u = ("m", "m/s", "N") if lim.prismatic[k] else ("rad", "rad/s", "N·m")
        found = []
        v, e, lo, hi = lim.velocity[k], lim.effort[k], lim.lower[k], lim.upper[k]
        if (v >= PLACEHOLDER_VELOCITY or v <= 0.0) and not lim.is_overridden(k, "velocity"):
            found.append(f"velocity {v:g} {vel_u}")
        if (e >= PLACEHOLDER_EFFORT or e <= 0.0) and not lim.is_overridden(k, "effort"):
            found.append(f"effort {e:g} {eff_u}")
        wide = [x for x, what in ((lo, "lower"), (hi, "upper"))
                if abs(x) >= PLACEHOLDER_POSITION and not lim.is_overridden(k, what)]
        if wide:
            found.append(f"range [{lo:g}, {hi:g}] {pos_u}")
        if found:
            out.append(f"joint {name}: {', '.join(found)} look like placeholder limits; set the real values in the "
                       f"sidecar: limits: {{{name}: {{lower: .., upper: .., velocity: .., effort: ..}}}}")
    return out


def _fill_sensing(sensing: dict[str, Any], lim: JointLimitsInForce, where: str,
                  defaults: dict[str, Any]) -> dict[str, Any]:
    sensing = dict(sensing)
    n = len(lim.names)
    effort = [float(x) for x in lim.effort]
    if sensing["mode"] == "joint_torque":
        ts = dict(sensing.get("torque_sensors") or {})
        filled = {
            "range": effort,
            "resolution": [float(r) * DEFAULT_TORQUE_RESOLUTION_PER_RANGE for r in ts.get("range", effort)],
            "relative_error": [DEFAULT_TORQUE_RELATIVE_ERROR] * n,
            "source": (f"defaulted: range = the joints' effort limits, resolution = range x "
                       f"{DEFAULT_TORQUE_RESOLUTION_PER_RANGE:g} (iiwa 7 ratio, seed 000 §2.1), relative error "
                       f"{DEFAULT_TORQUE_RELATIVE_ERROR:g} (iiwa figure)"),
        }
        for key, value in filled.items():
            if key not in ts:
                ts[key] = value
                defaults[f"sensing.torque_sensors.{key}"] = value
        sensing["torque_sensors"] = ts
    elif sensing["mode"] == "motor_current":
        mc = dict(sensing.get("motor_currents") or {})
        lacking = [k for k in ("torque_constant", "gear_ratio") if k not in mc]
        if lacking:
            fields = ", ".join(f"sensing.motor_currents.{k}" for k in lacking)
            raise RobotDescriptionError(where, f"sensing mode motor_current needs {fields}: the motor torque "
                                               "constant K_T (N·m/A) and the gear ratio per joint, one value each "
                                               "(they cannot be read from a URDF)")
        try:
            kt_gear = np.asarray(mc["torque_constant"], dtype=float) * np.asarray(mc["gear_ratio"], dtype=float)
        except (TypeError, ValueError) as exc:
            raise RobotDescriptionError(where, f"sensing.motor_currents torque_constant/gear_ratio: {exc}") from None
        if kt_gear.shape != (n,) or np.any(kt_gear <= 0):
            raise RobotDescriptionError(where, f"sensing.motor_currents.torque_constant and gear_ratio need {n} "
                                               "positive values, one per joint")
        current_range = [float(x) for x in np.asarray(effort) / kt_gear]
        filled = {
            "current_range": current_range,
            "current_resolution": [float(r) / DEFAULT_CURRENT_COUNTS for r in mc.get("current_range", current_range)],
        }
        for key, value in filled.items():
            if key not in mc:
                mc[key] = value
                defaults[f"sensing.motor_currents.{key}"] = value
        if "source" not in mc:
            mc["source"] = (f"defaulted: current range = effort limit / (K_T x gear), resolution = range / "
                            f"{DEFAULT_CURRENT_COUNTS}")
        sensing["motor_currents"] = mc
    return sensing


def fill_sidecar(raw: dict[str, Any], sidecar_dir: Path, sidecar_name: str) -> LoadedSidecar:
    """The complete description of a URDF sidecar (`raw`, as parsed from YAML), defaults filled and reported.

    `sidecar_dir` anchors the relative `urdf` path; `sidecar_name` (the file name) gives the default id.
    """
    where = str(sidecar_dir / sidecar_name)
    check_required(raw, where)
    if not isinstance(raw["urdf"], str):
        raise RobotDescriptionError(where, "urdf must be a path (a string)")
    src = read_urdf(urdf_path_for(raw["urdf"], sidecar_dir), where)
    full = parse_urdf(src)
    names = list(full.names)[1:]
    keep = raw.get("urdf_joints") or names
    if not isinstance(keep, list) or not all(isinstance(j, str) for j in keep):
        raise RobotDescriptionError(where, "urdf_joints must be a list of URDF joint names")
    missing = [j for j in keep if j not in names]
    if missing:
        raise RobotDescriptionError(where, f"urdf_joints {missing} not in the URDF (it has {names})")
    not_1dof = [j for j in keep if not is_one_dof(full, full.getJointId(j))]
    if not_1dof:
        raise RobotDescriptionError(where, f"joints {not_1dof} are not 1-DoF revolute/prismatic joints (continuous "
                                           "or floating); leave them out of urdf_joints and lock them")
    try:
        overrides = {str(k): JointLimits.model_validate(v) for k, v in (raw.get("limits") or {}).items()}
    except (ValidationError, AttributeError) as exc:
        raise RobotDescriptionError(where, f"limits: {exc}; write limits: {{JOINT: {{lower: .., upper: .., "
                                           "velocity: .., effort: ..}}}}") from None
    lim = limits_in_force(full, keep, overrides, where)

    defaults: dict[str, Any] = {}
    filled = dict(raw)

    def default(key: str, value: Any) -> None:
        if key not in raw:
            filled[key] = value
            defaults[key] = value

    default("id", default_robot_id(sidecar_name))
    default("name", full.name or Path(src.path).stem)
    default("source", f"URDF {Path(raw['urdf']).name} (sha256 {src.sha256})")
    default("urdf_joints", list(keep))
    filled["sensing"] = _fill_sensing(raw["sensing"], lim, where, defaults)
    default("reach", {"shoulder_joint": 1, "wrist_joint": len(keep)})
    for key in ("base", "flange", "tool"):
        default(key, {"xyz": [0.0, 0.0, 0.0], "rpy": [0.0, 0.0, 0.0]})
    default("payload", {"max_mass": 0.0})
    try:
        desc = RobotDescription.model_validate(filled)
    except ValidationError as exc:
        problems = "; ".join(f"{'.'.join(str(p) for p in e['loc'])}: {e['msg']}" for e in exc.errors())
        raise RobotDescriptionError(where, problems) from exc
    return LoadedSidecar(description=desc, urdf=src, defaults=defaults, warnings=tuple(placeholder_warnings(lim)))
