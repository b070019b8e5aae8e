"""A user's robot carried inside its bundle: the description YAML (and the URDF it names) copied in and hashed.

A bundle for a robot that is not shipped lists its description under `manifest.robot.description_files` (the YAML
first, then the URDF), each also listed under `files` with its sha256 like any other bundle file. Loading builds
the robot from those copies, so the bundle serves on a machine that has nothing else of the robot; the
fingerprint check of `load.py` then pins the description the model was made for (`Robot.identity`: the parsed
description and the URDF's bytes, not where the files lie).

Layout inside the bundle: `robot/<name>.yaml` and `robot/<name>.urdf`. A sidecar whose `urdf:` points anywhere
but a file beside it is embedded with that field set to the copied URDF's name (nothing else changes).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import yaml

from service.bundles.manifest import Manifest, sha256_file
from service.errors import RobotDescriptionError

if TYPE_CHECKING:
    from service.bundles.write import FileSource
    from service.robots.robot import Robot

#: Folder of the embedded description inside a bundle.
ROBOT_DIR = "robot"


def description_paths(robot: str | Path) -> tuple[Path, Path | None]:
    """(description YAML, URDF or None) of a robot given by a URDF (with its sidecar) or a YAML path.

    Raises `RobotDescriptionError` naming what is missing.
    """
    from service.robots.build import load_description

    path = Path(robot)
    if path.suffix.lower() == ".urdf":
        sidecar = next((p for p in (path.with_suffix(".yaml"), path.with_suffix(".yml")) if p.is_file()), None)
        if not path.is_file():
            raise RobotDescriptionError(str(path), "URDF file does not exist")
        if sidecar is None:
            raise RobotDescriptionError(str(path), f"needs a sidecar {path.with_suffix('.yaml').name} beside it "
                                                   "(wrench robot init writes one)")
    elif path.suffix.lower() in (".yaml", ".yml"):
        if not path.is_file():
            raise RobotDescriptionError(str(path), "file does not exist")
        sidecar = path
    else:
        raise RobotDescriptionError(str(path), "give a .urdf (with its sidecar .yaml) or a description .yaml")
    desc = load_description(sidecar)
    if desc.convention != "urdf":
        return sidecar, None
    assert desc.urdf is not None
    if desc.urdf.startswith("example-robot-data:"):  # installed with the robot package, not a user file
        return sidecar, None
    urdf = (sidecar.parent / desc.urdf).resolve()
    if not urdf.is_file():
        raise RobotDescriptionError(str(sidecar), f"names URDF {desc.urdf}, which does not exist ({urdf})")
    return sidecar, urdf


def embedded_sources(robot: str | Path) -> tuple[list[FileSource], list[str]]:
    """The bundle files that carry the robot (`FileSource`s) and their names, the YAML first."""
    from service.bundles.write import FileSource

    sidecar, urdf = description_paths(robot)
    yaml_name = f"{ROBOT_DIR}/{sidecar.name}"
    if urdf is None:
        return [FileSource(yaml_name, sidecar, "robot description")], [yaml_name]
    urdf_name = f"{ROBOT_DIR}/{urdf.name}"
    raw = yaml.safe_load(sidecar.read_text(encoding="utf-8"))
    if raw.get("urdf") == urdf.name:
        yaml_source: Path | str = sidecar  # byte-identical copy
    else:
        raw["urdf"] = urdf.name
        yaml_source = yaml.safe_dump(raw, sort_keys=False, allow_unicode=True)
    files = [FileSource(yaml_name, yaml_source, "robot description (sidecar of the URDF)"),
             FileSource(urdf_name, urdf, "robot description (URDF)")]
    return files, [yaml_name, urdf_name]


def robot_from_bundle(bundle_dir: Path, manifest: Manifest) -> Robot:
    """Build the robot from the bundle's embedded description; each file is re-hashed against the manifest first.

    Raises `RobotDescriptionError` when a file is missing, altered, or does not describe a robot.
    """
    from service.bundles.load import _safe_relpath
    from service.robots import get_robot
    from service.robots.build import load_description

    names = manifest.robot.description_files
    listed = {f.file: f.sha256 for f in manifest.files}
    for name in names:
        rel = _safe_relpath(name)
        if rel is None or name not in listed:
            raise RobotDescriptionError(f"{bundle_dir}/{name}", "an embedded robot description file must be a "
                                                                "plain relative path listed under files")
        path = bundle_dir / rel
        if path.is_symlink() or not path.is_file():
            raise RobotDescriptionError(str(path), "embedded robot description file is missing")
        if sha256_file(path) != listed[name]:
            raise RobotDescriptionError(str(path), "embedded robot description does not match its sha256 in the "
                                                   "manifest: it was modified after the bundle was made; restore it "
                                                   "or create the bundle again from the robot's files")
    yaml_path = bundle_dir / names[0]
    desc = load_description(yaml_path)
    if desc.convention == "urdf" and desc.urdf is not None and not desc.urdf.startswith("example-robot-data:"):
        urdf_rel = f"{Path(names[0]).parent.as_posix()}/{desc.urdf}"
        if urdf_rel not in names:
            raise RobotDescriptionError(str(yaml_path), f"names URDF {desc.urdf}, which the bundle does not embed "
                                                        f"(embedded: {', '.join(names)})")
    return get_robot(yaml_path)  # one Robot per identity: the same object as the user's own files give
