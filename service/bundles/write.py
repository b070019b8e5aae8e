"""Write a model bundle (what trainers call): files copied in, hashes computed, manifest written, then verified.

    from service.bundles.write import NetworkSource, provenance, write_bundle
    write_bundle("models/iiwa7/static-dnn-1", name="iiwa7 static DNN", version="static-dnn-1", robot="iiwa7",
                 kind="static-dnn", features=..., normaliser=..., networks=[NetworkSource("wrench", onnx_bytes)],
                 provenance=provenance("wrench train static-dnn --robot iiwa7", ["sim random-wrench n=100000"], 0))

The bundle is assembled in a temporary sibling directory, verified with `verify_bundle` (every check of
`load_bundle`), and only then renamed into place, so a half-written or invalid bundle never appears under its
version name. An existing version directory is refused unless `overwrite=True`.
"""

from __future__ import annotations

import json
import os
import shlex
import shutil
import subprocess
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

from service.bundles.load import BundleVerificationError, _safe_relpath, verify_bundle
from service.bundles.manifest import (
    MANIFEST,
    ContactSpecModel,
    ExtraFile,
    FeatureSpecModel,
    GravitySpec,
    IntervalsSpec,
    KalmanSpec,
    Manifest,
    NetworkFile,
    Normaliser,
    OutputScale,
    Provenance,
    RobotRef,
    sha256_file,
)

if TYPE_CHECKING:
    from service.robots.robot import Robot


@dataclass(frozen=True)
class NetworkSource:
    """An ONNX network to put in a bundle: a file path or the serialized bytes.

    `file` defaults to `<role>.onnx`. Names and shapes left None are read from the graph with onnxruntime (a
    dynamic axis comes out as its name, or "batch" where the graph leaves it unnamed).
    """

    role: str
    source: Path | str | bytes
    file: str | None = None
    input_name: str | None = None
    input_shape: list[int | str] | None = None
    output_name: str | None = None
    output_shape: list[int | str] | None = None


@dataclass(frozen=True)
class FileSource:
    """Any other file the estimator reads (JSON weights, a tokenizer table): path, bytes or text."""

    file: str
    source: Path | str | bytes
    purpose: str = ""


class BundleExists(BundleVerificationError):
    http_status = 409

    def __init__(self, path: Path):
        super().__init__(path, "already exists; versions are immutable: pick a new version name, or pass "
                               "overwrite=True (wrench: --overwrite) to replace it", "write")


_REPO_ROOT = Path(__file__).resolve().parent.parent.parent


def git_commit(repo: Path | None = None) -> str:
    """`git rev-parse HEAD` of the repository (suffix `+dirty` when tracked files differ from it), or "unknown"."""
    cwd = repo or _REPO_ROOT
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True, text=True, timeout=10,
                              check=True).stdout.strip()
        status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=cwd,
                                capture_output=True, text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    if not head:
        return "unknown"
    return head + ("+dirty" if status else "")


def utc_now() -> str:
    return datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def provenance(command: str | Sequence[str], data: str | Sequence[str], seed: int, notes: str = "",
               created: str | None = None, commit: str | None = None) -> Provenance:
    """Training provenance with the git commit (`git_commit()`) and the ISO 8601 UTC time filled in."""
    cmd = command if isinstance(command, str) else shlex.join(list(command))
    items = [data] if isinstance(data, str) else list(data)
    return Provenance(data=items, seed=int(seed), git_commit=commit or git_commit(), command=cmd,
                      created=created or utc_now(), notes=notes)


def _as_model(value: Any, cls: Any) -> Any:
    if value is None or isinstance(value, cls):
        return value
    if hasattr(value, "to_dict"):  # GravityModel, ConformalIntervals
        value = value.to_dict()
    return cls.model_validate(value)


def _write_source(source: Path | str | bytes, dest: Path, is_path_if_str: bool) -> None:
    dest.parent.mkdir(parents=True, exist_ok=True)
    if isinstance(source, bytes):
        dest.write_bytes(source)
    elif isinstance(source, Path) or is_path_if_str:
        src = Path(source)
        if src.is_symlink() or not src.is_file():
            raise BundleVerificationError(dest.parent, f"source {src} is not a regular file", "write")
        shutil.copyfile(src, dest)
    else:
        dest.write_text(source, encoding="utf-8")


def _graph_io(path: Path) -> tuple[str, list[int | str], str, list[int | str]]:
    import onnxruntime as ort

    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    inp, out = sess.get_inputs()[0], sess.get_outputs()[0]

    def dims(shape: list[Any]) -> list[int | str]:
        return [d if isinstance(d, int) else (d or "batch") for d in shape]

    return inp.name, dims(list(inp.shape)), out.name, dims(list(out.shape))


def manifest_json(manifest: Manifest) -> str:
    """The canonical text of a manifest: sorted keys, indent 2, trailing newline."""
    return json.dumps(manifest.model_dump(mode="json"), sort_keys=True, indent=2, ensure_ascii=False,
                      allow_nan=False) + "\n"


def write_bundle(
    directory: str | Path,
    *,
    name: str,
    version: str,
    robot: Robot | str,
    kind: str,
    provenance: Provenance | Mapping[str, Any],
    output_frame: str = "flange",
    features: FeatureSpecModel | Mapping[str, Any] | None = None,
    normaliser: Normaliser | Mapping[str, Any] | None = None,
    output_scale: OutputScale | Mapping[str, Any] | None = None,
    gravity: Any = None,
    kalman: KalmanSpec | Mapping[str, Any] | None = None,
    intervals: Any = None,
    valid_ranges: Mapping[str, Sequence[float]] | None = None,
    settings: Mapping[str, Any] | None = None,
    benchmarks: Mapping[str, Any] | None = None,
    contact: ContactSpecModel | Mapping[str, Any] | None = None,
    networks: Sequence[NetworkSource] = (),
    files: Sequence[FileSource] = (),
    robot_description: Sequence[str] = (),
    readme: str | None = None,
    overwrite: bool = False,
    verify: bool = True,
) -> Path:
    """Assemble, hash, verify and atomically place a bundle at `directory` (the version directory); its path.

    `robot` is a shipped id or a `Robot` (its id, description fingerprint and joint order go into the manifest).
    `gravity` and `intervals` also accept the runtime objects (`GravityModel`, `ConformalIntervals`). With
    `verify` (default) every `load_bundle` check must pass, including building the estimator, or nothing is
    written and `BundleVerificationError` lists the failed checks (a `Robot` that is not shipped is verified
    against itself; a shipped one against the installed description). `robot_description` names the entries of
    `files` that hold the robot's own description (the YAML first, then the URDF it names): the bundle then
    carries its robot, and is verified by building the robot from those copies. `contact`: the default contact
    model requests and streams get (None: the robot's default, `ContactSpec.default_for`).
    """
    from service.robots import get_robot, list_robot_ids

    target = Path(directory)
    if target.exists() and not overwrite:
        raise BundleExists(target)
    rob = robot if not isinstance(robot, str) else get_robot(robot)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.parent / f".{target.name}.writing-{uuid.uuid4().hex[:8]}"
    tmp.mkdir()
    try:
        net_entries = []
        for net in networks:
            fname = net.file or f"{net.role}.onnx"
            if _safe_relpath(fname) is None:
                raise BundleVerificationError(target, f"network file name {fname!r} must be a plain relative path")
            dest = tmp / fname
            _write_source(net.source, dest, is_path_if_str=True)
            in_name, in_shape, out_name, out_shape = (net.input_name, net.input_shape, net.output_name,
                                                      net.output_shape)
            if None in (in_name, in_shape, out_name, out_shape):
                g_in, g_in_shape, g_out, g_out_shape = _graph_io(dest)
                in_name, in_shape = in_name or g_in, in_shape if in_shape is not None else g_in_shape
                out_name, out_shape = out_name or g_out, out_shape if out_shape is not None else g_out_shape
            assert in_name is not None and in_shape is not None and out_name is not None and out_shape is not None
            net_entries.append(NetworkFile(role=net.role, file=fname, sha256=sha256_file(dest), input_name=in_name,
                                           input_shape=list(in_shape), output_name=out_name,
                                           output_shape=list(out_shape)))
        file_entries = []
        for f in files:
            if _safe_relpath(f.file) is None or f.file in (MANIFEST,):
                raise BundleVerificationError(target, f"extra file name {f.file!r} must be a plain relative path "
                                                      "other than manifest.json")
            dest = tmp / f.file
            _write_source(f.source, dest, is_path_if_str=False)
            file_entries.append(ExtraFile(file=f.file, sha256=sha256_file(dest), purpose=f.purpose))
        prov = provenance if isinstance(provenance, Provenance) else Provenance.model_validate(dict(provenance))
        manifest = Manifest(
            name=name, version=version,
            robot=RobotRef(id=rob.id, description_sha256=rob.fingerprint(), joint_names=list(rob.joint_names),
                           description_files=list(robot_description)),
            kind=kind,  # type: ignore[arg-type]
            output_frame=output_frame,  # type: ignore[arg-type]
            features=_as_model(features, FeatureSpecModel), normaliser=_as_model(normaliser, Normaliser),
            output_scale=_as_model(output_scale, OutputScale), gravity=_as_model(gravity, GravitySpec),
            kalman=_as_model(kalman, KalmanSpec), intervals=_as_model(intervals, IntervalsSpec),
            networks=net_entries, files=file_entries,
            valid_ranges={k: [float(x) for x in v] for k, v in (valid_ranges or {}).items()},
            settings=dict(settings or {}), provenance=prov, benchmarks=dict(benchmarks or {}),
            contact=_as_model(contact, ContactSpecModel),
        )
        (tmp / MANIFEST).write_text(manifest_json(manifest), encoding="utf-8")
        if readme is not None:
            (tmp / "README.md").write_text(readme, encoding="utf-8")
        if verify:
            own = rob if rob.id not in list_robot_ids() and not robot_description else None
            failed = [c for c in verify_bundle(tmp, robot=own) if not c.ok]
            if failed:
                raise BundleVerificationError(target, "not written, verification failed: " +
                                              "; ".join(f"{c.name}: {c.detail}" for c in failed), "write")
        _place(tmp, target, overwrite)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return target


def _place(tmp: Path, target: Path, overwrite: bool) -> None:
    """Rename `tmp` to `target`; an existing target (overwrite) is moved aside first and removed after."""
    if not target.exists():
        os.rename(tmp, target)
        return
    if not overwrite:
        raise BundleExists(target)
    old = target.parent / f".{target.name}.old-{uuid.uuid4().hex[:8]}"
    os.rename(target, old)
    try:
        os.rename(tmp, target)
    except OSError:
        os.rename(old, target)
        raise
    shutil.rmtree(old, ignore_errors=True)
