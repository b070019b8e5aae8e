"""Robot models: the seven shipped robots and users' own (URDF + sidecar YAML, or a DH YAML).

`get_robot("iiwa7")`, `get_robot("path/to/arm.urdf")` and `get_robot("path/to/arm.yaml")` all return a `Robot`.
A robot is its identity (`Robot.identity`: sha256 of the parsed description plus the URDF's bytes), not a path:
the same files named by a relative path, an absolute path, the URDF or its sidecar give the same object.
"""

from __future__ import annotations

import hashlib
import logging
import threading
from pathlib import Path

from service.errors import RobotDescriptionError, UnknownRobot
from service.robots.build import _read_yaml, build_robot, load_description
from service.robots.robot import Robot, SensingSpec, description_identity
from service.robots.sidecar import fill_sidecar, read_urdf, urdf_path_for

DATA_DIR = Path(__file__).parent / "data"
DESCRIPTION_SUFFIXES = (".urdf", ".yaml", ".yml")

__all__ = ["Robot", "SensingSpec", "get_robot", "list_robot_ids", "same_robot", "sidecar_of", "DATA_DIR",
           "DESCRIPTION_SUFFIXES"]

_lock = threading.Lock()
#: identity -> the one Robot object of that identity.
_by_identity: dict[str, Robot] = {}
#: (file name, sha256 of the YAML bytes, sha256 of the URDF bytes or "") -> identity; skips re-filling defaults.
_by_content: dict[tuple[str, str, str], str] = {}
#: shipped id -> Robot (shipped files do not change while the process runs).
_shipped: dict[str, Robot] = {}
_log = logging.getLogger(__name__)


def list_robot_ids() -> list[str]:
    """Ids of the shipped robots (one YAML each in service/robots/data)."""
    return sorted(p.stem for p in DATA_DIR.glob("*.yaml"))


def sidecar_of(urdf: Path) -> Path | None:
    """The sidecar beside a URDF (arm.urdf -> arm.yaml, else arm.yml), or None."""
    for suffix in (".yaml", ".yml"):
        candidate = urdf.with_suffix(suffix)
        if candidate.exists():
            return candidate
    return None


def _load(path: Path) -> Robot:
    """The robot of a description file, one object per identity; files are re-read (and re-hashed) each call."""
    try:
        yaml_bytes = path.read_bytes()
    except OSError as exc:
        raise RobotDescriptionError(str(path), f"cannot read the file ({exc.strerror})") from None
    raw = _read_yaml(path)
    is_urdf = raw.get("convention") == "urdf" or "urdf" in raw
    urdf_src = None
    if is_urdf and isinstance(raw.get("urdf"), str):
        urdf_src = read_urdf(urdf_path_for(raw["urdf"], path.parent), str(path))
    key = (path.name, hashlib.sha256(yaml_bytes).hexdigest(), urdf_src.sha256 if urdf_src else "")
    with _lock:
        identity = _by_content.get(key)
        if identity is not None and identity in _by_identity:
            return _by_identity[identity]
        if is_urdf:
            sidecar = fill_sidecar(raw, path.parent, path.name)
            if urdf_src is not None and sidecar.urdf.sha256 != urdf_src.sha256:
                raise RobotDescriptionError(sidecar.urdf.path, "the URDF changed while it was being read; retry")
            identity = description_identity(sidecar.description, sidecar.urdf.sha256)
            robot = _by_identity.get(identity) or build_robot(sidecar.description, path.parent, sidecar)
        else:
            desc = load_description(path)
            identity = description_identity(desc, None)
            robot = _by_identity.get(identity) or build_robot(desc, path.parent)
        if identity not in _by_identity:
            _by_identity[identity] = robot
            for warning in robot.warnings:  # once per robot, not per call
                _log.warning("robot %s (%s): %s", robot.id, path, warning)
        _by_content[key] = identity
        return _by_identity[identity]


def get_robot(robot: str | Path) -> Robot:
    """The robot named by a shipped id or a description path (.urdf with its sidecar, a sidecar, a DH .yaml).

    Cached by identity: every name of the same description content returns the same object.
    """
    text = str(robot)
    if text in _shipped:
        return _shipped[text]
    if text in list_robot_ids():
        loaded = _load(DATA_DIR / f"{text}.yaml")
        _shipped[text] = loaded
        return loaded
    path = Path(text)
    suffix = path.suffix.lower()
    if suffix == ".urdf":
        if not path.exists():
            raise RobotDescriptionError(text, "URDF file does not exist")
        sidecar = sidecar_of(path)
        if sidecar is None:
            raise RobotDescriptionError(
                text, f"needs a sidecar {path.with_suffix('.yaml').name} beside it naming at least the flange link "
                      f"and the sensing mode: write one with `wrench robot init {text}`"
            )
        raw = _read_yaml(sidecar)
        if raw.get("convention") not in (None, "urdf"):
            raise RobotDescriptionError(str(sidecar), "sidecar of a URDF must say convention: urdf")
        return _load(sidecar.resolve())
    if suffix in (".yaml", ".yml"):
        if not path.exists():
            raise RobotDescriptionError(text, "file does not exist")
        return _load(path.resolve())
    raise UnknownRobot(text, list_robot_ids())


def same_robot(name: str, robot: Robot, named_in: str | Path | None = None) -> bool:
    """Whether `name` (a robot id or description path, as a file such as a recording names it) is `robot`.

    Paths are resolved against the directory of `named_in` (the file that names them) first, then the working
    directory; both robots are then compared by identity. A bare id that is not a shipped robot can only be
    compared by id (a file naming a user's robot by id carries no description to compare).
    """
    if name == robot.id and name not in list_robot_ids():
        return True
    if name in list_robot_ids():
        return get_robot(name).identity == robot.identity
    path = Path(name)
    if path.suffix.lower() not in DESCRIPTION_SUFFIXES:
        return False
    candidates = [path]
    if named_in is not None and not path.is_absolute():
        candidates.insert(0, Path(named_in).parent / path)
    for candidate in candidates:
        if candidate.exists():
            return get_robot(candidate).identity == robot.identity
    return False
