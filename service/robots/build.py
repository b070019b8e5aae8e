"""Turn a robot description (DH YAML or URDF + sidecar) into a Pinocchio model and a `Robot`.

Frames of every built model (names used throughout the project):
- `joint_<k>` (k = 1..n) is Pinocchio's joint frame: its z axis is the joint axis; FK reports these.
- `flange` is the mounting flange (the wrench columns of a recording are expressed here).
- `tool` is the tool point (e.g. seed 000's rod) fixed to the flange.
The base frame is the Pinocchio world frame; gravity is an argument in base coordinates, never baked in.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import yaml
from pydantic import ValidationError

from service.errors import RobotDescriptionError
from service.robots.description import FrameEntry, JointEntry, RobotDescription
from service.robots.robot import Robot, SensingSpec, description_identity
from service.robots.sidecar import (
    JointLimitsInForce,
    LoadedSidecar,
    UrdfSource,
    fill_sidecar,
    limits_in_force,
    overridden_fields,
    parse_urdf,
    placeholder_warnings,
    read_urdf,
    urdf_path_for,
)


def _frame_se3(frame: FrameEntry) -> pin.SE3:
    rotation = pin.rpy.rpyToMatrix(*frame.rpy)
    return pin.SE3(rotation, np.asarray(frame.xyz, dtype=float))


def _rot_z(theta: float) -> pin.SE3:
    return pin.SE3(pin.utils.rotate("z", theta), np.zeros(3))


def _rot_x(alpha: float) -> pin.SE3:
    return pin.SE3(pin.utils.rotate("x", alpha), np.zeros(3))


def _trans(x: float, y: float, z: float) -> pin.SE3:
    return pin.SE3(np.eye(3), np.array([x, y, z], dtype=float))


def _dh_fixed(joint: JointEntry) -> pin.SE3:
    """Fixed part of a standard-DH row, applied after the joint motion: Rz(theta) Tz(d) Tx(a) Rx(alpha)."""
    return _rot_z(joint.theta) * _trans(0, 0, joint.d) * _trans(joint.a, 0, 0) * _rot_x(joint.alpha)


def _mdh_fixed(joint: JointEntry) -> pin.SE3:
    """Fixed part of a modified-DH row, applied before the joint motion: Rx(alpha) Tx(a) Rz(theta) Tz(d)."""
    return _rot_x(joint.alpha) * _trans(joint.a, 0, 0) * _rot_z(joint.theta) * _trans(0, 0, joint.d)


def _inertia(joint: JointEntry) -> pin.Inertia:
    ixx, iyy, izz, ixy, ixz, iyz = joint.link.inertia
    inertia_at_com = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    return pin.Inertia(joint.link.mass, np.asarray(joint.link.com, dtype=float), inertia_at_com)


def build_dh_model(desc: RobotDescription) -> tuple[pin.Model, str]:
    """Pinocchio model from a DH table; returns (model, name of the frame the flange offset is taken from)."""
    assert desc.joints is not None
    model = pin.Model()
    model.name = desc.id
    parent = 0
    placement = _frame_se3(desc.base)
    last_fixed = pin.SE3.Identity()
    for k, joint in enumerate(desc.joints, start=1):
        if desc.convention == "modified":
            placement = placement * _mdh_fixed(joint)
            body_placement = pin.SE3.Identity()
        jmodel = pin.JointModelRZ() if joint.type == "revolute" else pin.JointModelPZ()
        jid = model.addJoint(
            parent, jmodel, placement, f"joint_{k}",
            np.array([joint.effort]), np.array([joint.velocity]),
            np.array([joint.lower]), np.array([joint.upper]),
        )
        if desc.convention == "standard":
            # Link k lives in DH frame {k}, reached from joint k's frame by the row's fixed transform.
            last_fixed = _dh_fixed(joint)
            body_placement = last_fixed
            placement = last_fixed
        else:
            placement = pin.SE3.Identity()
        model.appendBodyToJoint(jid, _inertia(joint), body_placement)
        model.addFrame(pin.Frame(f"link_{k}", jid, body_placement, pin.FrameType.BODY))
        model.armature[model.joints[jid].idx_v] = joint.armature
        parent = jid
    n = len(desc.joints)
    # Standard DH: frame {n} sits at last_fixed from joint n; the flange is given relative to {n}.
    flange_in_joint = (last_fixed if desc.convention == "standard" else pin.SE3.Identity()) * _frame_se3(desc.flange)
    model.addFrame(pin.Frame("flange", n, flange_in_joint, pin.FrameType.OP_FRAME))
    return model, "flange"


def build_urdf_model(desc: RobotDescription, urdf: UrdfSource) -> pin.Model:
    """Pinocchio model from a URDF, keeping `urdf_joints` in that order, locking the rest, applying `limits`."""
    assert desc.urdf is not None
    urdf_path = urdf.path
    full = parse_urdf(urdf)
    names = list(full.names)[1:]
    keep = desc.urdf_joints or names
    missing = [j for j in keep if j not in names]
    if missing:
        raise RobotDescriptionError(urdf_path, f"joints {missing} not in the URDF (it has {names})")
    lock = desc.urdf_lock or {}
    q_ref = pin.neutral(full)
    lock_ids = []
    for name in names:
        if name in keep:
            continue
        jid = full.getJointId(name)
        lock_ids.append(jid)
        if name in lock:
            q_ref[full.joints[jid].idx_q] = lock[name]
    try:
        reduced = pin.buildReducedModel(full, lock_ids, q_ref) if lock_ids else full
    except (ValueError, RuntimeError) as exc:  # Pinocchio's message names the frame or joint it stumbled on
        raise RobotDescriptionError(urdf_path, f"locking the joints not in urdf_joints failed in Pinocchio: {exc}; "
                                               "check the URDF's frame and joint names") from None
    reduced_names = list(reduced.names)[1:]
    if reduced_names != list(keep):
        raise RobotDescriptionError(urdf_path, f"joint order after locking is {reduced_names}, expected {keep}")
    for j in range(1, reduced.njoints):
        if reduced.joints[j].nq != 1:
            raise RobotDescriptionError(urdf_path, f"joint {reduced.names[j]} is not a 1-DoF joint")
    lim = limits_in_force(full, list(keep), desc.limits, urdf_path)
    # Overrides replace the URDF's limits in the model itself, so every user of Robot.lower/upper/... sees them.
    reduced.lowerPositionLimit = lim.lower.copy()
    reduced.upperPositionLimit = lim.upper.copy()
    reduced.velocityLimit = lim.velocity.copy()
    reduced.effortLimit = lim.effort.copy()
    if desc.flange_parent is None or not reduced.existFrame(desc.flange_parent):
        raise RobotDescriptionError(urdf_path, f"flange_parent frame {desc.flange_parent!r} not found in the URDF")
    parent_frame = reduced.frames[reduced.getFrameId(desc.flange_parent)]
    placement = parent_frame.placement * _frame_se3(desc.flange)
    reduced.addFrame(pin.Frame("flange", parent_frame.parentJoint, placement, pin.FrameType.OP_FRAME))
    return reduced


def _joint_types(model: pin.Model) -> tuple[str, ...]:
    types = []
    for j in range(1, model.njoints):
        short = model.joints[j].shortname()
        if "Prismatic" in short or short.startswith("JointModelP"):
            types.append("prismatic")
        elif "Revolute" in short or short.startswith("JointModelR"):
            types.append("revolute")
        else:
            raise RobotDescriptionError(model.name, f"joint {model.names[j]} of type {short} is not supported")
    return tuple(types)


def _read_yaml(path: Path) -> dict:
    try:
        raw = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise RobotDescriptionError(str(path), f"cannot read YAML: {exc}") from exc
    if not isinstance(raw, dict):
        raise RobotDescriptionError(str(path), "top level must be a mapping")
    return raw


def load_sidecar(path: Path) -> LoadedSidecar:
    """A URDF sidecar file with every optional field filled in (see `service.robots.sidecar`)."""
    return fill_sidecar(_read_yaml(path), path.parent, path.name)


def load_description(path: Path) -> RobotDescription:
    """A DH robot file, or a URDF sidecar with its defaults filled in, validated."""
    raw = _read_yaml(path)
    if raw.get("convention") == "urdf" or "urdf" in raw:
        return fill_sidecar(raw, path.parent, path.name).description
    try:
        return RobotDescription.model_validate(raw)
    except ValidationError as exc:
        problems = "; ".join(f"{'.'.join(str(p) for p in e['loc'])}: {e['msg']}" for e in exc.errors())
        raise RobotDescriptionError(str(path), problems) from exc


def build_robot(desc: RobotDescription, yaml_dir: Path, sidecar: LoadedSidecar | None = None) -> Robot:
    """The `Robot` of a description; a URDF is read relative to `yaml_dir` unless `sidecar` holds its bytes."""
    warnings: tuple[str, ...] = ()
    urdf_sha256 = None
    if desc.convention == "urdf":
        assert desc.urdf is not None
        src = sidecar.urdf if sidecar is not None else read_urdf(urdf_path_for(desc.urdf, yaml_dir), desc.id)
        model = build_urdf_model(desc, src)
        original_names = tuple(model.names[1:])
        urdf_sha256 = src.sha256
        in_force = JointLimitsInForce(
            original_names, tuple(t == "prismatic" for t in _joint_types(model)),
            np.asarray(model.lowerPositionLimit, dtype=float), np.asarray(model.upperPositionLimit, dtype=float),
            np.asarray(model.velocityLimit, dtype=float), np.asarray(model.effortLimit, dtype=float),
            overridden_fields(original_names, desc.limits))
        warnings = tuple(placeholder_warnings(in_force))
    else:
        model, _ = build_dh_model(desc)
        assert desc.joints is not None
        original_names = tuple(j.name for j in desc.joints)
    flange_id = model.getFrameId("flange")
    tool_placement = model.frames[flange_id].placement * _frame_se3(desc.tool)
    model.addFrame(pin.Frame("tool", model.frames[flange_id].parentJoint, tool_placement, pin.FrameType.OP_FRAME))
    dof = model.nv
    if not (1 <= desc.reach.shoulder_joint <= dof and 1 <= desc.reach.wrist_joint <= dof):
        raise RobotDescriptionError(desc.id, f"reach joints must be within 1..{dof}")
    return Robot(
        id=desc.id,
        name=desc.name,
        model=model,
        joint_names=original_names,
        joint_types=_joint_types(model),
        sensing=SensingSpec.from_description(desc.sensing, dof),
        reach_joints=(desc.reach.shoulder_joint, desc.reach.wrist_joint),
        max_payload_kg=desc.payload.max_mass,
        source=desc.source,
        description=desc,
        identity=description_identity(desc, urdf_sha256),
        defaults=dict(sidecar.defaults) if sidecar is not None else {},
        warnings=warnings,
    )
