"""The model registry: per-robot bundle versions on disk, a pinned default, safe uploads and hot reload.

Layout:

    <root>/<robot>/<version>/manifest.json ...   one bundle per version directory (immutable once written)
    <root>/<robot>/ACTIVE                        the pinned default version (one line); absent: the highest
                                                 version (natural sort) that verifies
    <root>/<robot>/ACTIVE.history                activate/rollback events, one per line (for rollback)

Entries whose name starts with "." are the registry's own (upload staging, lock file) and never listed.

Serving: `get(robot, version=None)` answers a `LoadedBundle` from an immutable snapshot that is replaced as a
whole (copy on write) under a lock, so readers never block and never see a half-built state. A request or a
streaming session that holds a `LoadedBundle` keeps using it after any activate/rollback/reload: nothing in it is
ever changed. `reload()` rescans the disk, builds the new bundles first and swaps them in; a version that fails
verification is reported and the one already serving stays.

Writes (`upload`, `activate`, `rollback`) need the registry token (constant-time comparison); without a
configured token every write is refused. Uploads are unpacked with strict rules (regular files only, no
absolute paths, no `..`, no links, bounded size and count) into a staging directory beside the versions,
verified with `load_bundle`, and only then renamed into place.
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import hmac
import io
import os
import re
import shutil
import tarfile
import threading
import uuid
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import IO

from service.bundles.load import BundleNotFound, BundleVerificationError, LoadedBundle, load_bundle, read_manifest
from service.bundles.manifest import MANIFEST
from service.errors import WrenchError, short

ACTIVE = "ACTIVE"
HISTORY = "ACTIVE.history"
TOKEN_ENV = "WRENCH_REGISTRY_TOKEN"
ROOT_ENV = "WRENCH_REGISTRY"
#: The embedded default registry: the repository's models/ directory.
EMBEDDED_ROOT = Path(__file__).resolve().parent.parent.parent / "models"
#: Robot and version names: what a path component may safely be.
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")
DEFAULT_MAX_UPLOAD_BYTES = 64 << 20
DEFAULT_MAX_MEMBERS = 256
#: Longest file name (bytes, one path component) and path (characters) an upload may hold.
MAX_MEMBER_NAME = 128
MAX_MEMBER_PATH = 512


# --- errors ---------------------------------------------------------------------------------------------------
class RegistryError(WrenchError):
    """A registry operation was refused: the message says why and what to do."""

    http_status = 409


class InvalidName(RegistryError):
    """A robot or version name that cannot name anything in the registry (a path, a too-long name)."""

    http_status = 422


class RegistryWritesDisabled(RegistryError):
    http_status = 403

    def __init__(self) -> None:
        super().__init__(f"registry writes are disabled: no registry token is configured; set {TOKEN_ENV} on the "
                         "server to enable upload, activate and rollback")


class RegistryTokenMissing(RegistryError):
    http_status = 401

    def __init__(self) -> None:
        super().__init__("this registry write needs the registry token (HTTP: Authorization: Bearer <token>)")


class RegistryTokenInvalid(RegistryError):
    http_status = 403

    def __init__(self) -> None:
        super().__init__("the registry token is wrong; check the token the server was started with "
                         f"({TOKEN_ENV})")


class UploadRefused(RegistryError):
    """An upload is unsafe, too large, corrupt or does not verify; the registry is unchanged."""

    http_status = 422

    def __init__(self, robot: str, version: str, problem: str, status: int | None = None):
        self.robot = robot
        self.version = version
        self.problem = problem
        if status is not None:
            self.http_status = status
        super().__init__(f"upload {robot}/{version} refused: {problem}; the registry is unchanged and the "
                         "active version keeps serving")


class BundleUnavailable(RegistryError):
    """A version exists on disk but cannot be served (fails verification, or ACTIVE names a missing one)."""

    http_status = 503

    def __init__(self, robot: str, version: str | None, problem: str):
        self.robot = robot
        self.version = version
        self.problem = problem
        super().__init__(f"model {robot}/{version or '(default)'} cannot be served: {problem}")


# --- small helpers --------------------------------------------------------------------------------------------
def registry_root(cli_value: str | Path | None = None) -> Path:
    """The registry directory: `--registry DIR` > $WRENCH_REGISTRY > the embedded models/ directory."""
    if cli_value:
        return Path(cli_value)
    env = os.environ.get(ROOT_ENV)
    if env:
        return Path(env)
    return EMBEDDED_ROOT


def natural_key(name: str) -> tuple[object, ...]:
    """Sort key under which pfem-2 < pfem-10 (digit runs compare as numbers)."""
    parts = re.split(r"(\d+)", name)
    return tuple(int(p) if i % 2 else p.lower() for i, p in enumerate(parts)) + (name,)


def check_name(what: str, name: str) -> str:
    if not isinstance(name, str) or not _NAME.match(name) or ".." in name:
        raise InvalidName(f"{what} name {short(name)} is not allowed: use letters, digits, '.', '_' or '-' "
                            "(at most 64, starting with a letter or digit, no '..')")
    return name


def _stamp(path: Path) -> tuple[tuple[str, int, int, int], ...]:
    """What identifies a directory's content cheaply: (relative path, size, mtime, inode) of every entry."""
    out = []
    for top, dirs, files in os.walk(path):
        for name in sorted(files) + sorted(d for d in dirs if os.path.islink(os.path.join(top, d))):
            full = os.path.join(top, name)
            try:
                st = os.lstat(full)
            except OSError:
                continue
            out.append((os.path.relpath(full, path), st.st_size, st.st_mtime_ns, st.st_ino))
    return tuple(sorted(out))


@dataclass(frozen=True)
class VersionInfo:
    """One version of a robot's models as the registry sees it."""

    version: str
    kind: str | None
    created: str | None
    active: bool
    valid: bool
    problem: str | None = None
    name: str | None = None
    sha256: str | None = None


@dataclass(frozen=True)
class HistoryEvent:
    time: str
    action: str  # "activate" or "rollback" (the version is the one active after the event)
    version: str


@dataclass(frozen=True)
class ReloadReport:
    """What a reload changed.

    `changed`: lines like 'iiwa7: pfem-1 -> dls-1'; `failed` maps robot/version to the problem (the version
    serving before keeps serving).
    """

    changed: list[str] = field(default_factory=list)
    added: list[str] = field(default_factory=list)
    removed: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.failed


@dataclass(frozen=True)
class _Entry:
    bundle: LoadedBundle
    stamp: tuple[tuple[str, int, int, int], ...]


@dataclass(frozen=True)
class _Snapshot:
    """Immutable serving state: the default bundle per robot and every loaded version."""

    active: Mapping[str, _Entry]
    loaded: Mapping[tuple[str, str], _Entry]


class Registry:
    """Bundles under `root`; writes need `token` (None: writes disabled)."""

    def __init__(self, root: str | Path, token: str | None = None, *,
                 max_upload_bytes: int = DEFAULT_MAX_UPLOAD_BYTES, max_members: int = DEFAULT_MAX_MEMBERS):
        self.root = Path(root)
        if not self.root.is_dir():
            raise RegistryError(f"registry directory {self.root} does not exist; pass --registry DIR or set "
                                f"{ROOT_ENV} to a directory of <robot>/<version>/ bundles")
        self._token = token or None
        self.max_upload_bytes = int(max_upload_bytes)
        self.max_members = int(max_members)
        self._snapshot = _Snapshot({}, {})
        self._lock = threading.RLock()  # serialises loads, swaps and writes; readers never take it
        self._validity: dict[str, tuple[object, VersionInfo]] = {}
        if self._token is not None:
            self.clean_staging()

    def clean_staging(self) -> list[Path]:
        """Remove what interrupted writes left (at start-up); returns what was removed.

        `.upload-*` staging directories, and robot directories left with nothing but a `.lock`. Each is removed
        under the lock its writer would hold, taken without waiting: a write in progress in another process keeps
        its staging.
        """
        removed: list[Path] = []
        dirs = [self.root] + [p for p in self.root.iterdir() if p.is_dir() and not p.is_symlink()
                              and not p.name.startswith(".")]
        for d in dirs:
            stale = [p for p in d.glob(".upload-*") if p.is_dir() and not p.is_symlink()]
            leftover = {p.name for p in d.iterdir()} - {p.name for p in stale}
            only_lock = d != self.root and leftover <= {".lock"}
            if not stale and not (only_lock and leftover):
                continue
            try:
                with open(d / ".lock", "a+b") as fh:
                    try:
                        fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
                    except OSError:
                        continue  # a writer holds it: its staging is live
                    for p in stale:
                        shutil.rmtree(p, ignore_errors=True)
                        removed.append(p)
                    if only_lock:
                        (d / ".lock").unlink(missing_ok=True)
                        with contextlib.suppress(OSError):
                            d.rmdir()
                            removed.append(d)
            except OSError:  # a read-only registry: nothing to clean there
                continue
        return removed

    @classmethod
    def from_env(cls, cli_value: str | Path | None = None, token: str | None = None, **kwargs: int) -> Registry:
        """The registry of `registry_root(cli_value)` with the token from `token` or $WRENCH_REGISTRY_TOKEN."""
        return cls(registry_root(cli_value), token or os.environ.get(TOKEN_ENV) or None, **kwargs)

    @property
    def writable(self) -> bool:
        return self._token is not None

    # --- listing ----------------------------------------------------------------------------------------------
    def robots(self) -> list[str]:
        """Robots that have at least one version directory."""
        out = []
        for p in sorted(self.root.iterdir()):
            if p.name.startswith(".") or p.is_symlink() or not p.is_dir() or not _NAME.match(p.name):
                continue
            if self._version_names(p.name):
                out.append(p.name)
        return out

    def _version_names(self, robot: str) -> list[str]:
        d = self.root / robot
        if not d.is_dir():
            return []
        names = [p.name for p in d.iterdir()
                 if not p.name.startswith(".") and p.is_dir() and not p.is_symlink() and _NAME.match(p.name)]
        return sorted(names, key=natural_key)

    def _robot_dir(self, robot: str) -> Path:
        check_name("robot", robot)
        d = self.root / robot
        if not d.is_dir() or not self._version_names(robot):
            raise BundleNotFound(robot, None, self.robots(), what="robot")
        return d

    def versions(self, robot: str) -> list[VersionInfo]:
        """Every version of `robot` (natural order) with its kind, creation time and whether it verifies."""
        self._robot_dir(robot)
        try:
            active = self.active_version(robot)
        except WrenchError:
            active = None
        return [self._info(robot, v, active) for v in self._version_names(robot)]

    def _info(self, robot: str, version: str, active: str | None) -> VersionInfo:
        path = self.root / robot / version
        stamp = _stamp(path)
        key = str(path)
        cached = self._validity.get(key)
        if cached is not None and cached[0] == stamp:
            return dataclasses.replace(cached[1], active=version == active)
        entry = self._snapshot.loaded.get((robot, version))
        problem = None
        kind = created = name = sha = None
        try:
            manifest, sha = read_manifest(path)
            kind, created, name = manifest.kind, manifest.provenance.created, manifest.name
        except BundleVerificationError as exc:
            problem = exc.problem
        if problem is None and not (entry is not None and entry.stamp == stamp):
            try:
                self._load(robot, version)
            except WrenchError as exc:
                problem = str(exc)
        info = VersionInfo(version=version, kind=kind, created=created, active=version == active,
                           valid=problem is None, problem=problem, name=name, sha256=sha)
        self._validity[key] = (stamp, info)
        return info

    def _load(self, robot: str, version: str) -> _Entry:
        """Verify and build one version from disk (no caching)."""
        path = self.root / robot / version
        stamp = _stamp(path)
        try:
            bundle = load_bundle(path)
        except BundleVerificationError as exc:
            raise BundleUnavailable(robot, version, exc.problem) from exc
        m = bundle.manifest
        if m.robot.id != robot:
            raise BundleUnavailable(robot, version, f"its manifest is for robot {m.robot.id!r}; move it under "
                                                    f"{m.robot.id}/")
        if m.version != version:
            raise BundleUnavailable(robot, version, f"its manifest says version {m.version!r}; the directory name "
                                                    "must equal the manifest version")
        return _Entry(bundle, stamp)

    # --- the default version ----------------------------------------------------------------------------------
    def pinned_version(self, robot: str) -> str | None:
        """The version named by <robot>/ACTIVE, or None when there is no ACTIVE file."""
        path = self.root / robot / ACTIVE
        if not path.is_file():
            return None
        text = path.read_text(encoding="utf-8").strip().splitlines()
        name = text[0].strip() if text else ""
        if not name:
            return None
        return name

    def _resolve_default(self, robot: str, load: Callable[[str, str], _Entry] | None = None) -> _Entry:
        """Load the version ACTIVE pins, else the highest one that verifies (`load` defaults to `_cached`)."""
        load = load or self._cached
        versions = self._version_names(robot)
        pinned = self.pinned_version(robot)
        if pinned is not None:
            if pinned not in versions:
                raise BundleUnavailable(robot, pinned, f"{robot}/{ACTIVE} names version {pinned!r}, which does not "
                                                       f"exist (versions: {', '.join(versions)}); fix {ACTIVE} or "
                                                       "activate an existing version")
            return load(robot, pinned)
        problems = []
        for v in reversed(versions):
            try:
                return load(robot, v)
            except WrenchError as exc:
                problems.append(str(exc))
        raise BundleUnavailable(robot, None, "no version verifies: " + "; ".join(problems))

    def _cached(self, robot: str, version: str) -> _Entry:
        """The snapshot's entry when its files are unchanged on disk, else a fresh load."""
        entry = self._snapshot.loaded.get((robot, version))
        if entry is not None and _stamp(self.root / robot / version) == entry.stamp:
            return entry
        return self._load(robot, version)

    def active_version(self, robot: str) -> str:
        """The version `get(robot)` serves (loading it if nothing is loaded yet)."""
        return self.get(robot).version

    # --- serving ----------------------------------------------------------------------------------------------
    def get(self, robot: str, version: str | None = None) -> LoadedBundle:
        """The bundle for `robot` (the active version when `version` is None). Lock-free when already loaded."""
        snap = self._snapshot
        entry = snap.active.get(robot) if version is None else snap.loaded.get((robot, version))
        if entry is not None:
            return entry.bundle
        with self._lock:
            snap = self._snapshot
            entry = snap.active.get(robot) if version is None else snap.loaded.get((robot, version))
            if entry is not None:
                return entry.bundle
            self._robot_dir(robot)
            if version is None:
                entry = self._resolve_default(robot)
            else:
                check_name("version", version)
                if version not in self._version_names(robot):
                    raise BundleNotFound(robot, version, self._version_names(robot))
                entry = self._load(robot, version)
            self._swap(active={robot: entry} if version is None else None,
                       loaded={(robot, entry.bundle.version): entry})
            return entry.bundle

    def _swap(self, active: Mapping[str, _Entry] | None = None, loaded: Mapping[tuple[str, str], _Entry] | None
              = None, replace_all: _Snapshot | None = None) -> None:
        """Publish a new snapshot (caller holds the lock)."""
        if replace_all is not None:
            self._snapshot = replace_all
            return
        snap = self._snapshot
        new_loaded = dict(snap.loaded)
        new_loaded.update(loaded or {})
        new_active = dict(snap.active)
        for robot, entry in (active or {}).items():
            new_active[robot] = entry
            new_loaded[(robot, entry.bundle.version)] = entry
        self._snapshot = _Snapshot(new_active, new_loaded)

    def load_all(self) -> ReloadReport:
        """Load the default version of every robot (at start-up); same as `reload()`."""
        return self.reload()

    def loaded(self) -> dict[str, LoadedBundle]:
        """The bundle each robot serves by default right now (only robots loaded so far)."""
        return {r: e.bundle for r, e in self._snapshot.active.items()}

    def reload(self) -> ReloadReport:
        """Rescan the disk: load what changed, swap it in; failures leave the previous bundle serving."""
        with self._lock:
            old = self._snapshot
            report = ReloadReport()
            loaded: dict[tuple[str, str], _Entry] = {}
            for (robot, version), entry in old.loaded.items():
                path = self.root / robot / version
                if not path.is_dir():
                    report.removed.append(f"{robot}/{version}")
                    continue
                if _stamp(path) == entry.stamp:
                    loaded[(robot, version)] = entry
                    continue
                try:
                    loaded[(robot, version)] = self._load(robot, version)
                except WrenchError as exc:
                    report.failed[f"{robot}/{version}"] = getattr(exc, "problem", str(exc))
                    loaded[(robot, version)] = entry  # keep serving what was verified
            active: dict[str, _Entry] = {}
            on_disk = self.robots()

            def load(robot: str, version: str) -> _Entry:
                key = f"{robot}/{version}"
                if key in report.failed:
                    raise BundleUnavailable(robot, version, report.failed[key])
                if (robot, version) in loaded:
                    return loaded[(robot, version)]
                entry = self._load(robot, version)
                loaded[(robot, version)] = entry
                return entry

            for robot in on_disk:
                before = old.active.get(robot)
                try:
                    entry = self._resolve_default(robot, load)
                except WrenchError as exc:
                    problem = exc.problem if isinstance(exc, BundleUnavailable) else str(exc)
                    report.failed.setdefault(f"{robot}/{self.pinned_version(robot) or '(default)'}", problem)
                    if before is not None:
                        active[robot] = before
                        loaded.setdefault((robot, before.bundle.version), before)
                    continue
                active[robot] = entry
                if before is None:
                    report.added.append(f"{robot}: {entry.bundle.version}")
                elif before.bundle is not entry.bundle:
                    what = (f"{before.bundle.version} -> {entry.bundle.version}"
                            if before.bundle.version != entry.bundle.version
                            else f"{entry.bundle.version} reloaded (files changed)")
                    report.changed.append(f"{robot}: {what}")
            for robot in old.active:
                if robot not in on_disk:
                    report.removed.append(robot)
            self._swap(replace_all=_Snapshot(active, loaded))
            return report

    # --- writes -----------------------------------------------------------------------------------------------
    def _authorize(self, token: str | None) -> None:
        if self._token is None:
            raise RegistryWritesDisabled()
        if not token:
            raise RegistryTokenMissing()
        if not hmac.compare_digest(token.encode("utf-8"), self._token.encode("utf-8")):
            raise RegistryTokenInvalid()

    @contextlib.contextmanager
    def _write_lock(self, robot: str | None) -> Iterator[None]:
        """Serialise writes in this process (RLock) and across processes (flock on <robot>/.lock).

        `robot` None: the registry's own <root>/.lock, for a robot without a directory yet (none is made for a
        write that may fail).
        """
        with self._lock:
            d = self.root / robot if robot is not None else self.root
            try:
                fh = open(d / ".lock", "a+b")  # noqa: SIM115 - closed below
            except OSError as exc:
                raise RegistryError(f"registry directory {d} is not writable ({exc.strerror}); a read-only "
                                    "registry (mounted volume) takes no uploads: write to the volume's source") from exc
            try:
                fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
                yield
            finally:
                fcntl.flock(fh.fileno(), fcntl.LOCK_UN)
                fh.close()

    def history(self, robot: str) -> list[HistoryEvent]:
        path = self.root / robot / HISTORY
        if not path.is_file():
            return []
        events = []
        for line in path.read_text(encoding="utf-8").splitlines():
            parts = line.split()
            if len(parts) == 3 and parts[1] in ("activate", "rollback"):
                events.append(HistoryEvent(*parts))
        return events

    def _stack(self, robot: str, current: str) -> list[str]:
        """The versions active before, oldest first, ending with `current` (replayed from ACTIVE.history)."""
        stack: list[str] = []
        for ev in self.history(robot):
            if ev.action == "activate":
                stack.append(ev.version)
            elif stack:
                stack.pop()
                if not stack or stack[-1] != ev.version:
                    stack.append(ev.version)
        if not stack or stack[-1] != current:
            stack.append(current)
        return stack

    def _pin(self, robot: str, version: str, action: str, current: str) -> None:
        """Write ACTIVE atomically and append the event (caller holds the write lock)."""
        from service.bundles.write import utc_now

        d = self.root / robot
        tmp = d / f".{ACTIVE}.{uuid.uuid4().hex[:8]}"
        tmp.write_text(version + "\n", encoding="utf-8")
        os.replace(tmp, d / ACTIVE)
        with open(d / HISTORY, "a", encoding="utf-8") as fh:
            if action == "activate" and not self.history(robot):
                fh.write(f"{utc_now()} activate {current}\n")  # the version serving before history began
            fh.write(f"{utc_now()} {action} {version}\n")

    def activate(self, robot: str, version: str, token: str | None) -> VersionInfo:
        """Pin `version` as the default of `robot` (verified first) and serve it from now on."""
        self._authorize(token)
        check_name("robot", robot)
        check_name("version", version)
        self._robot_dir(robot)  # an unknown robot: 404, and no directory made for it
        with self._write_lock(robot):
            current = self._current_or_none(robot)
            bundle_entry = self._entry(robot, version)
            if current != version or self.pinned_version(robot) != version:
                self._pin(robot, version, "activate", current or version)
            self._swap(active={robot: bundle_entry})
            self._validity.clear()
        return self._info(robot, version, version)

    def rollback(self, robot: str, token: str | None) -> VersionInfo:
        """Go back to the version that was active before the current one (ACTIVE.history)."""
        self._authorize(token)
        check_name("robot", robot)
        self._robot_dir(robot)  # an unknown robot: 404, and no directory made for it
        with self._write_lock(robot):
            current = self._current_or_none(robot)
            if current is None:
                raise RegistryError(f"{robot} has no active version to roll back from")
            stack = self._stack(robot, current)
            if len(stack) < 2:
                raise RegistryError(f"nothing to roll back to: {robot} has no earlier active version in "
                                    f"{robot}/{HISTORY}; activate a version explicitly")
            previous = stack[-2]
            entry = self._entry(robot, previous)
            self._pin(robot, previous, "rollback", current)
            self._swap(active={robot: entry})
            self._validity.clear()
        return self._info(robot, previous, previous)

    def _current_or_none(self, robot: str) -> str | None:
        entry = self._snapshot.active.get(robot)
        if entry is not None:
            return entry.bundle.version
        try:
            return self.get(robot).version
        except WrenchError:
            return self.pinned_version(robot)

    def _entry(self, robot: str, version: str) -> _Entry:
        """The loaded entry of a version, loading (and verifying) it from disk when needed."""
        if version not in self._version_names(robot):
            raise BundleNotFound(robot, version, self._version_names(robot))
        entry = self._snapshot.loaded.get((robot, version))
        path = self.root / robot / version
        if entry is None or _stamp(path) != entry.stamp:
            entry = self._load(robot, version)
            self._swap(loaded={(robot, version): entry})
        return entry

    def upload(self, robot: str, version: str,
               data: bytes | Path | str | IO[bytes] | Mapping[str, bytes | IO[bytes]],
               token: str | None, activate: bool = False) -> VersionInfo:
        """Add a new version, verified before it appears; never overwrites.

        `data`: a tar (bytes, file object or .tar path; gzip/xz/bz2 fine), a bundle directory, or a mapping
        {relative path: bytes or a binary file object} (a multipart upload, its parts spooled to disk).
        """
        self._authorize(token)
        check_name("robot", robot)
        check_name("version", version)
        if (self.root / robot / version).exists():
            raise UploadRefused(robot, version, f"version {version} already exists (versions are immutable; "
                                                "upload under a new version name)", status=409)
        robot_dir = self.root / robot
        # A robot's first version is staged at the registry's top level: its directory appears only with it.
        new_robot = not robot_dir.is_dir()
        with self._write_lock(None if new_robot else robot):
            parent = self.root if new_robot else robot_dir
            label = f"{robot}-{version}" if new_robot else version
            staging = parent / f".upload-{label}-{uuid.uuid4().hex[:8]}"
            try:
                staging.mkdir()
                self._unpack(robot, version, data, staging)
                bundle_dir = self._bundle_root(robot, version, staging)
                try:
                    bundle = load_bundle(bundle_dir)
                except BundleVerificationError as exc:
                    raise UploadRefused(robot, version, f"it does not verify: {exc.problem}") from exc
                m = bundle.manifest
                if m.robot.id != robot:
                    raise UploadRefused(robot, version, f"its manifest is for robot {m.robot.id!r}")
                if m.version != version:
                    raise UploadRefused(robot, version, f"its manifest says version {m.version!r}; upload it under "
                                                        "that name or fix the manifest")
                target = robot_dir / version
                if target.exists():
                    raise UploadRefused(robot, version, f"version {version} already exists", status=409)
                if new_robot:
                    robot_dir.mkdir(exist_ok=True)
                os.rename(bundle_dir, target)
            finally:
                shutil.rmtree(staging, ignore_errors=True)
            entry = _Entry(dataclasses.replace(bundle, path=target), _stamp(target))
            self._swap(loaded={(robot, version): entry})
            self._validity.clear()
        if activate:
            return self.activate(robot, version, token)
        return self._info(robot, version, self._current_or_none(robot))

    # --- safe unpacking ---------------------------------------------------------------------------------------
    def _member_path(self, robot: str, version: str, name: str) -> PurePosixPath:
        clean = name[2:] if name.startswith("./") else name
        clean = clean.rstrip("/")
        p = PurePosixPath(clean)
        if (not clean or "\\" in clean or "\x00" in clean or p.is_absolute()
                or any(part in ("..", "") for part in p.parts)):
            raise UploadRefused(robot, version, f"unsafe path {short(name)} in the archive (absolute paths, '..' "
                                                "and backslashes are not allowed)")
        if len(clean) > MAX_MEMBER_PATH or any(len(part.encode()) > MAX_MEMBER_NAME for part in p.parts):
            raise UploadRefused(robot, version, f"file name {short(name)} is too long (at most {MAX_MEMBER_NAME} "
                                                f"bytes a name, {MAX_MEMBER_PATH} characters a path)")
        return PurePosixPath(*[part for part in p.parts if part != "."])

    def _unpack(self, robot: str, version: str, data: object, dest: Path) -> None:
        budget = [self.max_upload_bytes, self.max_members]

        def take(nbytes: int, what: str) -> None:
            budget[0] -= nbytes
            budget[1] -= 1
            if budget[0] < 0:
                raise UploadRefused(robot, version, f"larger than the {self.max_upload_bytes} byte limit ({what})",
                                    status=413)
            if budget[1] < 0:
                raise UploadRefused(robot, version, f"more than {self.max_members} files", status=413)

        def write(rel: PurePosixPath, chunks: Iterator[bytes]) -> None:
            out = dest.joinpath(*rel.parts)
            if out.exists():
                raise UploadRefused(robot, version, f"{short(str(rel))} appears twice in the upload")
            try:
                out.parent.mkdir(parents=True, exist_ok=True)
                fh = open(out, "xb")  # noqa: SIM115 - closed below
            except OSError as exc:  # `a` and `a/b` (a file where a folder is needed), a name the disk refuses
                raise UploadRefused(robot, version, f"cannot write {short(str(rel))}: {exc.strerror or exc} "
                                                    "(one name used as a file and as a folder?)") from None
            with fh:
                for chunk in chunks:
                    budget[0] -= len(chunk)
                    if budget[0] < 0:
                        raise UploadRefused(robot, version, f"larger than the {self.max_upload_bytes} byte limit",
                                            status=413)
                    fh.write(chunk)

        if isinstance(data, Mapping):
            for name, content in data.items():
                rel = self._member_path(robot, version, str(name))
                take(0, str(rel))
                write(rel, iter([bytes(content)]) if isinstance(content, bytes | bytearray | memoryview)
                      else _file_chunks(content))
            return
        if isinstance(data, str | Path) and Path(data).is_dir():
            src = Path(data)
            for top, dirs, files in os.walk(src):
                for name in dirs + files:
                    full = Path(top) / name
                    if full.is_symlink():
                        raise UploadRefused(robot, version, f"{full.relative_to(src)} is a symbolic link")
                for name in files:
                    full = Path(top) / name
                    rel = PurePosixPath(full.relative_to(src).as_posix())
                    if not full.is_file():
                        raise UploadRefused(robot, version, f"{rel} is not a regular file")
                    take(0, str(rel))
                    write(rel, _chunks(full))
            return
        if isinstance(data, str | Path):
            path = Path(data)
            if not path.is_file():
                raise UploadRefused(robot, version, f"{path} is neither a bundle directory nor a tar file")
            if path.stat().st_size > self.max_upload_bytes:
                raise UploadRefused(robot, version, f"{path} is larger than the {self.max_upload_bytes} byte limit",
                                    status=413)
            fileobj: IO[bytes] = open(path, "rb")  # noqa: SIM115 - closed below
        elif isinstance(data, bytes | bytearray | memoryview):
            if len(data) > self.max_upload_bytes:
                raise UploadRefused(robot, version, f"larger than the {self.max_upload_bytes} byte limit",
                                    status=413)
            fileobj = io.BytesIO(bytes(data))
        elif hasattr(data, "read"):
            fileobj = data  # type: ignore[assignment]
        else:
            raise UploadRefused(robot, version, f"unsupported upload type {type(data).__name__}")
        try:
            with tarfile.open(fileobj=fileobj, mode="r:*") as tf:
                while True:
                    member = tf.next()
                    if member is None:
                        break
                    rel = self._member_path(robot, version, member.name)
                    if member.isdir():
                        continue
                    if not member.isreg():
                        kind = ("symbolic link" if member.issym() else "hard link" if member.islnk()
                                else "device or fifo")
                        raise UploadRefused(robot, version, f"{member.name!r} is a {kind}; bundles hold regular "
                                                            "files only")
                    take(member.size, member.name)
                    budget[0] += member.size  # counted again, exactly, while writing
                    fh = tf.extractfile(member)
                    assert fh is not None
                    write(rel, _read_chunks(fh))
        except (tarfile.TarError, EOFError, OSError, ValueError) as exc:
            raise UploadRefused(robot, version, f"not a readable tar archive ({exc})") from exc
        finally:
            if isinstance(data, str | Path):
                fileobj.close()

    def _bundle_root(self, robot: str, version: str, staging: Path) -> Path:
        """The unpacked bundle: the staging directory itself, or its single top-level directory."""
        if (staging / MANIFEST).is_file():
            return staging
        entries = [p for p in staging.iterdir()]
        if len(entries) == 1 and entries[0].is_dir() and (entries[0] / MANIFEST).is_file():
            return entries[0]
        raise UploadRefused(robot, version, f"no {MANIFEST} at the top of the archive (or inside its single "
                                            "top-level directory)")


def _read_chunks(fh: IO[bytes]) -> Iterator[bytes]:
    while chunk := fh.read(1 << 16):
        yield chunk


def _chunks(path: Path) -> Iterator[bytes]:
    with open(path, "rb") as fh:
        yield from _file_chunks(fh)


def _file_chunks(fh: IO[bytes]) -> Iterator[bytes]:
    fh.seek(0)
    yield from iter(lambda: fh.read(1 << 16), b"")
