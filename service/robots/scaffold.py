"""`wrench robot init`: the smallest sidecar that makes a user's URDF a working robot.

The sidecar holds only what a URDF cannot say: the flange link and the sensing mode (plus the joints to keep and
the positions of the locked ones when asked). Everything else is defaulted when the robot loads
(`service.robots.sidecar`), and the written file is loaded before it is kept, so a sidecar that would not load
is never written.
"""

from __future__ import annotations

import os
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import pinocchio as pin
import yaml

from service.errors import RobotDescriptionError
from service.robots.sidecar import is_one_dof, parse_urdf, read_urdf


@dataclass(frozen=True)
class FlangeGuess:
    """The link a flange is guessed on, and the other links that follow the last joint (candidates to pick)."""

    link: str
    alternatives: tuple[str, ...]


def _child_body(model: pin.Model, joint_frame: int) -> int | None:
    for i, f in enumerate(model.frames):
        if f.type == pin.FrameType.BODY and f.parentFrame == joint_frame and i != joint_frame:
            return i
    return None


def _joint_frames_below(model: pin.Model, body: int) -> list[int]:
    kinds = (pin.FrameType.FIXED_JOINT, pin.FrameType.JOINT)
    return [i for i, f in enumerate(model.frames) if f.type in kinds and f.parentFrame == body and i != body]


def guess_flange(full: pin.Model, last_joint: str) -> FlangeGuess:
    """The last link of the chain: from the link `last_joint` moves, follow fixed joints while there is one.

    Stops at a leaf or where the tree branches (e.g. a hand carrying two fingers and a TCP frame). The links
    further down are returned as alternatives.
    """
    start = _child_body(full, full.getFrameId(last_joint, pin.FrameType.JOINT))
    if start is None:  # pragma: no cover - pinocchio always adds the child link of a joint
        raise RobotDescriptionError(last_joint, "the URDF gives no link after this joint; pass --flange LINK")
    body = start
    while True:
        below = _joint_frames_below(full, body)
        if len(below) != 1 or full.frames[below[0]].type != pin.FrameType.FIXED_JOINT:
            break
        nxt = _child_body(full, below[0])
        if nxt is None:
            break
        body = nxt
    seen, stack = [], [start]
    while stack:  # every link after the last joint, for the user to choose from
        b = stack.pop()
        seen.append(full.frames[b].name)
        stack.extend(c for j in _joint_frames_below(full, b) if (c := _child_body(full, j)) is not None)
    link = full.frames[body].name
    return FlangeGuess(link=link, alternatives=tuple(n for n in seen if n != link))


@dataclass(frozen=True)
class SidecarPlan:
    """What `wrench robot init` writes: the YAML text, the chosen flange and joints, and where."""

    path: Path
    text: str
    raw: dict[str, Any]
    flange: FlangeGuess | None  # None: the flange link was given
    joints: tuple[str, ...]


def plan_sidecar(urdf: Path, out: Path, *, flange: str | None = None, joints: list[str] | None = None,
                 lock: dict[str, float] | None = None,
                 sensing: Literal["joint_torque", "motor_current"] = "joint_torque",
                 torque_constant: list[float] | None = None, gear_ratio: list[float] | None = None) -> SidecarPlan:
    """The smallest sidecar for `urdf`, to be written at `out` (its `urdf` entry is relative to `out`)."""
    src = read_urdf(urdf.resolve(), str(urdf))
    full = parse_urdf(src)
    names = list(full.names)[1:]
    movable = [n for n in names if is_one_dof(full, full.getJointId(n))]
    keep = list(joints) if joints else movable
    unknown = [j for j in keep + list(lock or {}) if j not in names]
    if unknown:
        raise RobotDescriptionError(str(urdf), f"joints {unknown} are not in the URDF; its joints are {names}")
    kept_locked = [j for j in (lock or {}) if j in keep]
    if kept_locked:
        raise RobotDescriptionError(str(urdf), f"joints {kept_locked} are both kept and locked: leave them out of "
                                               "--joints or of --lock")
    not_1dof = [j for j in keep if j not in movable]
    if not_1dof:
        raise RobotDescriptionError(str(urdf), f"joints {not_1dof} are not 1-DoF revolute/prismatic joints; leave "
                                               "them out with --joints")
    if not keep:
        raise RobotDescriptionError(str(urdf), "the URDF has no revolute or prismatic joint to estimate with")
    ids = [full.getJointId(j) for j in keep]
    for parent_id, child_id in zip(ids, ids[1:], strict=False):
        if full.parents[child_id] != parent_id:
            raise RobotDescriptionError(str(urdf), f"joint {full.names[child_id]} does not follow "
                                                   f"{full.names[parent_id]} in the URDF's tree: the joints must "
                                                   "form one serial chain (pick them with --joints J1,J2,...)")
    if sensing == "motor_current":
        for what, values in (("--torque-constant", torque_constant), ("--gear-ratio", gear_ratio)):
            if values is None or len(values) not in (1, len(keep)):
                raise RobotDescriptionError(str(urdf), f"sensing motor_current needs {what} with 1 or {len(keep)} "
                                                       "values (N·m/A; motor turns per joint turn)")
    guess = None if flange is not None else guess_flange(full, keep[-1])
    raw: dict[str, Any] = {"convention": "urdf", "urdf": os.path.relpath(urdf.resolve(), out.resolve().parent),
                           "flange_parent": flange if flange is not None else guess.link}  # type: ignore[union-attr]
    if joints:
        raw["urdf_joints"] = keep
    if lock:
        raw["urdf_lock"] = {k: float(v) for k, v in lock.items()}
    sensing_block: dict[str, Any] = {"mode": sensing}
    if sensing == "motor_current":
        assert torque_constant is not None and gear_ratio is not None
        sensing_block["motor_currents"] = {
            "torque_constant": [float(x) for x in (torque_constant * len(keep) if len(torque_constant) == 1
                                                   else torque_constant)],
            "gear_ratio": [float(x) for x in (gear_ratio * len(keep) if len(gear_ratio) == 1 else gear_ratio)],
        }
    raw["sensing"] = sensing_block
    header = (f"# Robot sidecar of {urdf.name} for wrench (written by `wrench robot init`). Only these fields are\n"
              f"# required; every other one is defaulted: `wrench robot show {out.name}` lists them. Override the\n"
              "# URDF's joint limits with  limits: {JOINT: {lower: .., upper: .., velocity: .., effort: ..}}\n")
    text = header + yaml.safe_dump(raw, sort_keys=False, default_flow_style=None, allow_unicode=True)
    return SidecarPlan(path=out, text=text, raw=raw, flange=guess, joints=tuple(keep))


def write_sidecar(plan: SidecarPlan, force: bool = False) -> None:
    """Write the planned sidecar after checking it loads; refuses to replace an existing file unless `force`."""
    from service.robots.build import build_robot
    from service.robots.sidecar import fill_sidecar

    if plan.path.exists() and not force:
        raise RobotDescriptionError(str(plan.path), "exists already; pass --force to replace it")
    loaded = fill_sidecar(yaml.safe_load(plan.text), plan.path.resolve().parent, plan.path.name)
    build_robot(loaded.description, plan.path.resolve().parent, loaded)  # raises if the robot would not build
    tmp = plan.path.with_name(f".{plan.path.name}.{uuid.uuid4().hex[:8]}")
    tmp.write_text(plan.text, encoding="utf-8")
    os.replace(tmp, plan.path)
