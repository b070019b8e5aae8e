"""Load and verify a model bundle: every check before anything runs, and nothing is ever unpickled.

`load_bundle(dir)` parses `manifest.json` strictly, verifies the sha256 of every listed file, refuses files the
manifest does not list, checks the robot (id, description fingerprint, joint order), the internal consistency of
the manifest (lengths of normaliser, intervals, ranges) and each ONNX network's input/output names and shapes
against the manifest (through onnxruntime, which only parses the graph), then builds the estimator through
`service.estimators.factory.estimator_from_manifest` and runs one dry estimate. Any failure raises
`BundleVerificationError` naming the bundle, the check and what to look at.

`verify_bundle(dir)` runs the same checks without stopping at the first failure and returns one `Check` per step
(what `wrench bundle verify` prints).

Heavy modules (Pinocchio, onnxruntime, the estimators) are imported inside the functions that need them.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import TYPE_CHECKING, Any

from pydantic import ValidationError

from service.bundles.manifest import MANIFEST, Manifest, sha256_file
from service.errors import WrenchError, short

if TYPE_CHECKING:
    from service.estimators.base import Estimator, EstimatorSession, JointInputs, WrenchEstimate
    from service.estimators.contact import ContactStage
    from service.robots.robot import Robot

#: Files a bundle directory may hold without the manifest listing them.
ALLOWED_UNLISTED = frozenset({MANIFEST, "README", "README.md", "README.txt"})
#: Largest manifest.json accepted (bytes): a manifest is a few KB; anything huge is not one.
MAX_MANIFEST_BYTES = 8 << 20
_SHA256 = re.compile(r"^[0-9a-f]{64}$")


class BundleVerificationError(WrenchError):
    """A bundle failed a check: names the bundle, the check and what to look at."""

    http_status = 422

    def __init__(self, path: str | Path, problem: str, check: str = ""):
        self.path = str(path)
        self.problem = problem
        self.check = check
        super().__init__(f"bundle {self.path}: {problem}")


class BundleNotFound(WrenchError):
    """No bundle for this robot/version in the registry: lists what exists."""

    http_status = 404

    def __init__(self, robot: str, version: str | None, available: list[str], what: str = "version"):
        self.robot = robot
        self.version = version
        self.available = list(available)
        if what == "robot":
            msg = (f"no model bundles for robot {short(robot)} in the registry; robots with bundles: "
                   f"{', '.join(self.available) or 'none'} (check the robot id or the --registry / WRENCH_REGISTRY "
                   "directory)")
        else:
            msg = (f"robot {short(robot)} has no model version {short(version)}; versions: "
                   f"{', '.join(self.available) or 'none'}"
                   " (omit the version for the active one)")
        super().__init__(msg)


@dataclass(frozen=True)
class Check:
    """One verification step: `name` (e.g. `sha256 net.onnx`), whether it passed, and the detail."""

    name: str
    ok: bool
    detail: str = ""


@dataclass(frozen=True, eq=False)
class LoadedBundle:
    """A verified bundle ready to serve. Immutable: a reload builds new objects instead of changing this one.

    `sha256` is the sha256 of `manifest.json` as loaded (with the file hashes it lists it pins the whole bundle);
    `version` the manifest's version. The estimator is built once; whoever holds this object keeps using it.

    Estimators are not thread-safe (their `Physics` sets the gravity vector on a shared Pinocchio model per call):
    from several threads, call `bundle.estimate(inputs)` and `bundle.session()`, which serialise on `lock`.
    """

    path: Path
    manifest: Manifest
    robot: Robot
    estimator: Estimator
    version: str
    sha256: str
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def estimate(self, inputs: JointInputs) -> WrenchEstimate:
        """`estimator.estimate` under the bundle's lock (safe from any thread)."""
        with self.lock:
            return self.estimator.estimate(inputs)

    def session(self) -> _LockedSession:
        """A streaming session whose steps run under the bundle's lock (its state is its own)."""
        with self.lock:
            inner = self.estimator.session()
        return _LockedSession(inner, self.lock)

    @property
    def robot_id(self) -> str:
        return self.manifest.robot.id

    @property
    def contact(self) -> ContactStage | None:
        """The contact-model stage of this bundle (None for a model without joints, e.g. a continuum robot)."""
        stage = self.__dict__.get("_contact", False)
        if stage is False:
            stage = _contact_stage(self.manifest, self.robot)
            object.__setattr__(self, "_contact", stage)
        return stage  # type: ignore[return-value]

    @property
    def kind(self) -> str:
        return self.manifest.kind

    def describe(self) -> dict[str, Any]:
        m = self.manifest
        return {"robot": m.robot.id, "version": m.version, "name": m.name, "kind": m.kind,
                "output_frame": m.output_frame, "manifest_sha256": self.sha256, "created": m.provenance.created}


def _contact_stage(manifest: Manifest, robot: Any) -> ContactStage | None:
    from service.estimators.contact import (  # Pinocchio: loaded with the estimator
        DEFAULT_MAX_NOISE_GAIN,
        ContactSpec,
        ContactStage,
    )

    if not hasattr(robot, "model") or getattr(robot, "dof", 0) < 1 or manifest.output_frame not in ("flange", "tool"):
        return None
    c = manifest.contact
    if c is None:
        # An undamped PFEM bundle answers the plain least squares; every other kind bounds its near-singular
        # directions, so its contact stage damps them too (lambda = the weak-direction lever arm, m).
        plain = manifest.kind == "jacobian" and not float(manifest.settings.get("damping", 0.0))
        return ContactStage(robot, damping_m=0.0 if plain else 1.0 / DEFAULT_MAX_NOISE_GAIN)
    spec = ContactSpec(model=c.model, point=c.point, offset_m=c.offset_m, axes=c.axes)
    return ContactStage(robot, spec, max_noise_gain=c.max_noise_gain, damping_m=c.damping_m)


class _LockedSession:
    """An estimator session whose `step`/`reset` hold the bundle's lock (the estimator is shared)."""

    def __init__(self, inner: EstimatorSession, lock: threading.Lock):
        self.inner = inner
        self.lock = lock

    def step(self, inputs: JointInputs) -> WrenchEstimate:
        with self.lock:
            return self.inner.step(inputs)

    def reset(self) -> None:
        with self.lock:
            self.inner.reset()


class _Stop(Exception):
    """Internal: a failed check after which later checks cannot run."""


# --- manifest parsing -------------------------------------------------------------------------------------------
def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise ValueError(f"duplicate key {key!r}")
        out[key] = value
    return out


def _no_constants(name: str) -> float:
    raise ValueError(f"non-finite number {name} (JSON has no NaN/Infinity)")


def format_validation_error(exc: ValidationError) -> str:
    """Pydantic errors as `field a.b.0: message; ...` (the first five)."""
    parts = []
    for err in exc.errors()[:5]:
        loc = ".".join(str(p) for p in err.get("loc", ())) or "(top level)"
        msg = err.get("msg", "invalid")
        if err.get("type") == "extra_forbidden":
            msg = "unknown field (not in schema version 1; check the spelling or the trainer's version)"
        parts.append(f"field {loc}: {msg}")
    more = len(exc.errors()) - 5
    return "; ".join(parts) + (f"; and {more} more" if more > 0 else "")


def read_manifest(bundle_dir: Path) -> tuple[Manifest, str]:
    """Parse `manifest.json` strictly (no duplicate keys, no NaN, schema with extra="forbid"): (manifest, sha256)."""
    path = bundle_dir / MANIFEST
    if path.is_symlink() or not path.is_file():
        raise BundleVerificationError(bundle_dir, f"no {MANIFEST} (a bundle directory holds manifest.json and the "
                                                  "files it lists)", "manifest")
    size = path.stat().st_size
    if size > MAX_MANIFEST_BYTES:
        raise BundleVerificationError(bundle_dir, f"{MANIFEST} is {size} bytes, over the {MAX_MANIFEST_BYTES} limit",
                                      "manifest")
    raw = path.read_bytes()
    digest = hashlib.sha256(raw).hexdigest()
    try:
        data = json.loads(raw.decode("utf-8"), object_pairs_hook=_no_duplicates, parse_constant=_no_constants)
    except (UnicodeDecodeError, ValueError) as exc:
        raise BundleVerificationError(bundle_dir, f"{MANIFEST} is not valid JSON: {exc}", "manifest") from exc
    if not isinstance(data, dict):
        raise BundleVerificationError(bundle_dir, f"{MANIFEST} must hold a JSON object", "manifest")
    try:
        manifest = Manifest.model_validate(data)
    except ValidationError as exc:
        raise BundleVerificationError(bundle_dir, f"{MANIFEST}: {format_validation_error(exc)}", "manifest") from exc
    return manifest, digest


# --- individual checks ------------------------------------------------------------------------------------------
def _safe_relpath(name: str) -> PurePosixPath | None:
    """The listed path if it stays inside the bundle (relative, no `..`, no backslash, no empty part)."""
    if not name or "\\" in name or "\x00" in name:
        return None
    p = PurePosixPath(name)
    if p.is_absolute() or any(part in ("..", "", ".") for part in p.parts) or name.endswith("/"):
        return None
    return p


def _listed_files(manifest: Manifest) -> list[tuple[str, str]]:
    return [(n.file, n.sha256) for n in manifest.networks] + [(f.file, f.sha256) for f in manifest.files]


def _walk(bundle_dir: Path) -> Iterator[Path]:
    """Every non-directory entry under `bundle_dir` (symbolic links included, never followed)."""
    for top, dirs, files in os.walk(bundle_dir, followlinks=False):
        base = Path(top)
        for d in sorted(dirs):
            if (base / d).is_symlink():
                yield base / d
        for f in sorted(files):
            yield base / f


def _check_files(bundle_dir: Path, manifest: Manifest) -> list[Check]:
    checks: list[Check] = []
    seen: set[str] = set()
    root = bundle_dir.resolve()
    for name, digest in _listed_files(manifest):
        label = f"sha256 {name}"
        rel = _safe_relpath(name)
        if rel is None:
            checks.append(Check(label, False, f"listed path {name!r} leaves the bundle directory (use a plain "
                                              "relative path, no '..' or leading '/')"))
            continue
        if name in seen:
            checks.append(Check(label, False, f"{name} is listed twice"))
            continue
        seen.add(name)
        path = bundle_dir / rel
        if path.is_symlink():
            checks.append(Check(label, False, f"{name} is a symbolic link; bundles hold plain files only"))
            continue
        if not path.is_file():
            checks.append(Check(label, False, f"{name} is listed in the manifest but missing from the bundle"))
            continue
        if root not in path.resolve().parents:
            checks.append(Check(label, False, f"{name} resolves outside the bundle directory"))
            continue
        if not _SHA256.match(digest):
            checks.append(Check(label, False, f"manifest sha256 for {name} is not 64 lowercase hex digits"))
            continue
        actual = sha256_file(path)
        if actual != digest:
            checks.append(Check(label, False, f"{name}: sha256 mismatch (manifest {digest[:12]}..., file "
                                              f"{actual[:12]}...): the file was modified or corrupted; re-export "
                                              "the bundle or restore the file"))
        else:
            checks.append(Check(label, True, digest[:12]))
    listed = {str(_safe_relpath(n)) for n, _ in _listed_files(manifest) if _safe_relpath(n) is not None}
    extra = []
    for p in _walk(bundle_dir):
        relname = p.relative_to(bundle_dir).as_posix()
        if relname in listed or relname in ALLOWED_UNLISTED:
            continue
        extra.append(relname + ("@" if p.is_symlink() else ""))
    if extra:
        checks.append(Check("no unlisted files", False, f"files not listed in the manifest: {', '.join(extra[:10])}"
                                                        f"{' ...' if len(extra) > 10 else ''} (remove them, or list "
                                                        "them under files with their sha256)"))
    else:
        checks.append(Check("no unlisted files", True))
    return checks


def _check_robot(bundle_dir: Path, manifest: Manifest, robot: Robot | None) -> tuple[list[Check], Robot | None]:
    from service.robots import get_robot, list_robot_ids

    ref = manifest.robot
    if robot is None and ref.description_files:  # the bundle carries its robot (service/bundles/embedded.py)
        from service.bundles.embedded import robot_from_bundle

        try:
            robot = robot_from_bundle(bundle_dir, manifest)
        except WrenchError as exc:
            return [Check("robot", False, f"embedded robot description: {exc}")], None
    if robot is None:
        from service.estimators.sequence import tendon_robot

        robot = tendon_robot(ref.id)  # type: ignore[assignment]  # a robot without a rigid-body description
    if robot is None:
        if ref.id not in list_robot_ids():
            return [Check("robot", False, f"robot {ref.id!r} is not a shipped robot ({', '.join(list_robot_ids())});"
                                          " a bundle for your own robot embeds its description (wrench bundle "
                                          "create --robot arm.urdf), or load it with load_bundle(dir, robot=...)")
                    ], None
        robot = get_robot(ref.id)
    elif robot.id != ref.id:
        return [Check("robot", False, f"bundle is for robot {ref.id!r}, loaded for {robot.id!r}")], None
    checks = [Check("robot", True, ref.id)]
    fp = robot.fingerprint()
    if fp != ref.description_sha256:
        checks.append(Check("robot fingerprint", False, f"bundle was trained for a different description of "
                                                        f"{ref.id} (manifest {ref.description_sha256[:12]}..., this "
                                                        f"installation {fp[:12]}...): retrain or re-export the bundle "
                                                        "for this robot description"))
    else:
        checks.append(Check("robot fingerprint", True, fp[:12]))
    if list(ref.joint_names) != list(robot.joint_names):
        checks.append(Check("joint order", False, f"manifest joints {list(ref.joint_names)} != robot joints "
                                                  f"{list(robot.joint_names)}: the bundle expects another joint order"))
    else:
        checks.append(Check("joint order", True, f"{robot.dof} joints"))
    return checks, robot


def _consistency_problems(manifest: Manifest, dof: int | None) -> list[str]:
    """Lengths and values that must agree inside the manifest."""
    problems = []
    f = manifest.features
    if f is not None:
        if f.size <= 0:
            problems.append(f"features.size is {f.size}")
        if len(f.names) != f.size or len(f.units) != f.size:
            problems.append(f"features: size {f.size} but {len(f.names)} names and {len(f.units)} units")
    nm = manifest.normaliser
    if nm is not None:
        size = f.size if f is not None else None
        pairs = (("mean", nm.mean), ("std", nm.std)) if nm.kind == "standard" else (("low", nm.low),
                                                                                    ("high", nm.high))
        for label, values in pairs:
            if size is not None and len(values) != size:
                problems.append(f"normaliser.{label} has {len(values)} values, features.size is {size}")
        if nm.kind == "standard" and any(not (s > 0) for s in nm.std):
            problems.append("normaliser.std has a zero or negative entry")
        if nm.kind == "minmax" and any(not (h > lo) for lo, h in zip(nm.low, nm.high, strict=False)):
            problems.append("normaliser: high must exceed low for every feature")
        if manifest.features is None:
            problems.append("normaliser given without a features spec")
    os_ = manifest.output_scale
    if os_ is not None:
        if len(os_.mean) != len(os_.std):
            problems.append(f"output_scale: {len(os_.mean)} means, {len(os_.std)} stds")
        if any(not (s > 0) for s in os_.std):
            problems.append("output_scale.std has a zero or negative entry")
    iv = manifest.intervals
    if iv is not None:
        if not 0 < iv.level < 1:
            problems.append(f"intervals.level {iv.level} must lie in (0, 1)")
        if len(iv.scale) != 6 or len(iv.rho_ref) != 6:
            problems.append(f"intervals: need 6 scale and 6 rho_ref values (one per wrench axis), got "
                            f"{len(iv.scale)} and {len(iv.rho_ref)}")
        if any(not (s >= 0) for s in iv.scale) or any(not (r > 0) for r in iv.rho_ref):
            problems.append("intervals: scale must be >= 0 and rho_ref > 0")
    g = manifest.gravity
    if g is not None:
        if g.kind == "point_masses" and (g.weights_kg is None or (dof is not None and len(g.weights_kg) != dof)):
            problems.append(f"gravity point_masses needs weights_kg with one value per joint ({dof})")
        if g.kind == "regressor" and (g.parameters is None or (dof is not None and len(g.parameters) != 10 * dof)):
            problems.append(f"gravity regressor needs parameters with 10 values per link "
                            f"({None if dof is None else 10 * dof})")
    k = manifest.kalman
    if k is not None and dof is not None:
        for label in ("q_min", "q_max", "beta", "gamma", "r", "p0"):
            if len(getattr(k, label)) != dof:
                problems.append(f"kalman.{label} has {len(getattr(k, label))} values, the robot has {dof} joints")
    for channel, values in manifest.valid_ranges.items():
        if len(values) % 2 or not values:
            problems.append(f"valid_ranges.{channel}: needs [min per element..., max per element...], got "
                            f"{len(values)} values")
            continue
        half = len(values) // 2
        if any(lo > hi for lo, hi in zip(values[:half], values[half:], strict=True)):
            problems.append(f"valid_ranges.{channel}: a minimum exceeds its maximum")
        if channel in ("q", "qd", "qdd", "tau", "cur") and dof is not None and half != dof:
            problems.append(f"valid_ranges.{channel} covers {half} joints, the robot has {dof}")
    if not _all_finite(manifest.model_dump(mode="python")):
        problems.append("a number in the manifest is NaN or infinite")
    return problems


def _all_finite(value: Any) -> bool:
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, dict):
        return all(_all_finite(v) for v in value.values())
    if isinstance(value, list | tuple):
        return all(_all_finite(v) for v in value)
    return True


def _dims_match(declared: list[int | str], actual: list[Any]) -> bool:
    if len(declared) != len(actual):
        return False
    for d, a in zip(declared, actual, strict=True):
        if isinstance(d, int):
            if not (isinstance(a, int) and a == d):
                return False
        elif isinstance(a, int):  # manifest says dynamic, the graph fixes the size
            return False
    return True


def _check_networks(bundle_dir: Path, manifest: Manifest) -> list[Check]:
    if not manifest.networks:
        return []
    try:
        from service.estimators.onnx import make_session
    except ModuleNotFoundError:
        return [Check("networks", False, "onnxruntime is not installed: pip install 'wrench[serve]'")]
    checks = []
    for net in manifest.networks:
        label = f"network {net.role}"
        rel = _safe_relpath(net.file)
        if rel is None or not (bundle_dir / rel).is_file():
            checks.append(Check(label, False, f"{net.file} missing"))
            continue
        try:
            sess = make_session(bundle_dir / rel)
        except Exception as exc:  # onnxruntime raises its own exception types for malformed graphs
            checks.append(Check(label, False, f"{net.file} is not a loadable ONNX model: {str(exc)[:200]}"))
            continue
        problems = []
        inputs = {i.name: list(i.shape) for i in sess.get_inputs()}
        outputs = {o.name: list(o.shape) for o in sess.get_outputs()}
        if net.input_name not in inputs:
            problems.append(f"input {net.input_name!r} not in the graph (inputs: {', '.join(inputs)})")
        elif len(inputs) != 1:
            problems.append(f"the graph has {len(inputs)} inputs ({', '.join(inputs)}); a bundle network takes one")
        elif not _dims_match(net.input_shape, inputs[net.input_name]):
            problems.append(f"input {net.input_name!r}: manifest shape {net.input_shape}, graph "
                            f"{inputs[net.input_name]}")
        if net.output_name not in outputs:
            problems.append(f"output {net.output_name!r} not in the graph (outputs: {', '.join(outputs)})")
        elif not _dims_match(net.output_shape, outputs[net.output_name]):
            problems.append(f"output {net.output_name!r}: manifest shape {net.output_shape}, graph "
                            f"{outputs[net.output_name]}")
        if problems:
            checks.append(Check(label, False, f"{net.file}: " + "; ".join(problems) +
                                " (re-export the network or fix the manifest's shapes)"))
        else:
            checks.append(Check(label, True, f"{net.input_name}{net.input_shape} -> {net.output_name}"
                                             f"{net.output_shape}"))
        if manifest.features is not None and net.input_shape and isinstance(net.input_shape[-1], int):
            if net.input_shape[-1] != manifest.features.size:
                checks.append(Check(f"feature size {net.role}", False,
                                    f"features.size is {manifest.features.size} but network {net.role} takes "
                                    f"{net.input_shape[-1]} inputs"))
            else:
                checks.append(Check(f"feature size {net.role}", True, str(manifest.features.size)))
        if manifest.output_scale is not None and net.role == "wrench" and net.output_shape and isinstance(
                net.output_shape[-1], int) and net.output_shape[-1] != len(manifest.output_scale.mean):
            checks.append(Check(f"output scale {net.role}", False,
                                f"output_scale has {len(manifest.output_scale.mean)} values, network {net.role} "
                                f"outputs {net.output_shape[-1]}"))
    return checks


def dry_run_channels(robot: Any, manifest: Manifest | None = None) -> dict[str, Any]:
    """The sensor channels a one-sample dry run feeds besides q/qd/tau/cur, as [1, k] arrays.

    `ft`: an all-zero F/T reading where the robot has a wrist sensor or the bundle is a tool-gravity one.
    `tendon_pos` / `tendon_tension` for a tendon-driven robot (`robot.n_tendons` > 0) or a bundle whose estimator
    reads tendons: the middle of the bundle's `valid_ranges` for that channel when it has them, else zeros.
    """
    import numpy as np

    out: dict[str, Any] = {}
    kind = manifest.kind if manifest is not None else ""
    if kind == "tool-gravity" or getattr(robot, "has_ft_sensor", False):
        out["ft"] = np.zeros((1, 6))
    ranges = manifest.valid_ranges if manifest is not None else {}
    n_tendons = int(getattr(robot, "n_tendons", 0) or 0)
    for channel in ("tendon_pos", "tendon_tension"):
        values = ranges.get(channel)
        if values and len(values) % 2 == 0:
            half = len(values) // 2
            out[channel] = 0.5 * (np.asarray(values[:half], dtype=float) + np.asarray(values[half:], dtype=float)
                                  )[None, :]
        elif n_tendons > 0 or kind == "sequence":
            out[channel] = np.zeros((1, max(n_tendons, 4)))
    return out


def _dry_run(estimator: Estimator, robot: Robot, manifest: Manifest) -> Check:
    """One estimate at a mid-range pose with zero torque/current: it must answer [1, 6] (finite unless warming up).

    Estimators reading other sensors get them too (`dry_run_channels`: F/T reading, tendon channels).
    """
    import numpy as np

    from service.estimators.base import FLAG_WARMING_UP, JointInputs

    q_range = manifest.valid_ranges.get("q")
    if q_range and len(q_range) == 2 * robot.dof:
        q = 0.5 * (np.asarray(q_range[:robot.dof]) + np.asarray(q_range[robot.dof:]))
    else:
        lo, hi = robot.lower, robot.upper
        q = np.where(np.isfinite(lo) & np.isfinite(hi), 0.5 * (lo + hi), 0.0)
    z = np.zeros(robot.dof)
    inputs = JointInputs.build(robot, q, qd=z, tau=z, cur=z, t=[0.0], load_mass=0.0, load_com=np.zeros(3),
                               fap=np.zeros(3), **dry_run_channels(robot, manifest))
    try:
        est = estimator.estimate(inputs)
    except WrenchError as exc:
        return Check("dry run", False, f"estimate failed: {exc}")
    if est.wrench.shape != (1, 6):
        return Check("dry run", False, f"estimate answered shape {est.wrench.shape}, expected (1, 6)")
    if not (int(est.flags[0]) & FLAG_WARMING_UP) and not np.all(np.isfinite(est.wrench)):
        return Check("dry run", False, "estimate at a mid-range pose is not finite")
    return Check("dry run", True, "finite")


def _run_checks(bundle_dir: Path, robot: Robot | None, stop: bool,
                on_check: Callable[[Check], None]) -> tuple[Manifest, str, Robot, Estimator] | None:
    """Run every check, reporting each; with `stop`, raise at the first failure. None when a check failed."""
    failed = False

    def report(check: Check, fatal: bool = False) -> None:
        nonlocal failed
        on_check(check)
        if not check.ok:
            failed = True
            if stop:
                raise BundleVerificationError(bundle_dir, f"{check.name}: {check.detail}", check.name)
            if fatal:
                raise _Stop

    try:
        if not bundle_dir.is_dir():
            report(Check("directory", False, "does not exist or is not a directory"), fatal=True)
        try:
            manifest, digest = read_manifest(bundle_dir)
        except BundleVerificationError as exc:
            if stop:
                raise
            report(Check("manifest", False, exc.problem), fatal=True)
        report(Check("manifest", True, f"schema {manifest.schema_version}, {manifest.kind} {manifest.version}"))
        for c in _check_files(bundle_dir, manifest):
            report(c)
        robot_checks, resolved = _check_robot(bundle_dir, manifest, robot)
        for c in robot_checks:
            report(c)
        problems = _consistency_problems(manifest, resolved.dof if resolved is not None else None)
        report(Check("manifest consistency", not problems, "; ".join(problems)))
        for c in _check_networks(bundle_dir, manifest):
            report(c)
        if failed or resolved is None:
            raise _Stop
        from service.estimators.factory import estimator_from_manifest

        try:
            estimator = estimator_from_manifest(resolved, manifest, bundle_dir)
        except (WrenchError, ValueError, KeyError, TypeError) as exc:
            report(Check("estimator", False, f"building the {manifest.kind} estimator failed: {exc}"), fatal=True)
        report(Check("estimator", True, f"{manifest.kind}: {type(estimator).__name__}"))
        report(_dry_run(estimator, resolved, manifest))
    except _Stop:
        return None
    if failed:
        return None
    return manifest, digest, resolved, estimator


def load_bundle(bundle_dir: str | Path, robot: Robot | None = None) -> LoadedBundle:
    """Verify the bundle at `bundle_dir` and build its estimator; raise `BundleVerificationError` on any problem.

    `robot` overrides the robot lookup (a user's own robot description); by default the robot is built from the
    description the bundle embeds (`manifest.robot.description_files`), else the manifest's robot id must be a
    shipped robot.
    """
    path = Path(bundle_dir)
    result = _run_checks(path, robot, stop=True, on_check=lambda c: None)
    assert result is not None
    manifest, digest, resolved, estimator = result
    return LoadedBundle(path=path, manifest=manifest, robot=resolved, estimator=estimator,
                        version=manifest.version, sha256=digest)


def verify_bundle(bundle_dir: str | Path, robot: Robot | None = None) -> list[Check]:
    """Every check of `load_bundle`, not stopping at the first failure.

    Later checks that need an earlier one's result are skipped. All `ok` means `load_bundle` succeeds.
    """
    checks: list[Check] = []
    _run_checks(Path(bundle_dir), robot, stop=False, on_check=checks.append)
    return checks
