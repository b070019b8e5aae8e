"""The recording format: one row per sample of a robot arm's joints, efforts and (optionally) the true wrench.

Simulators write recordings, importers convert logs into them, estimators and the diagnosis read them. The
format is a table (Parquet, or CSV with the same header) whose columns are fixed by name:

- `t` (s, strictly increasing within an episode), `episode` (integer, optional: defaults to 0),
- `q_1..q_n` joint positions (rad, or m for a prismatic joint), `qd_1..qd_n` (rad/s or m/s, optional: derived
  from q per episode when absent, `service.physics.derivatives`), `qdd_1..qdd_n` (rad/s² or m/s², optional:
  `derive_missing` derives it from q on request),
- `tau_1..tau_n` measured joint torques (N·m, or N for a prismatic joint), what the actuators exert, and/or
  `cur_1..cur_n` motor currents (A); at least one of the two unless `tendon_tension_k` columns are present,
- `g_x, g_y, g_z` gravity acceleration in the base frame (m/s², optional: level base (0, 0, -9.80665)),
- `load_mass` (kg), `load_com_x/y/z` (m, flange frame) of the payload (optional),
- `f_x, f_y, f_z, m_x, m_y, m_z` ground-truth wrench (N, N·m) the environment exerts on the robot, at the
  flange origin in flange axes (optional); a file may give it in other axes (metadata `wrench_frame`, or the
  columns `f_x_world` .. `m_z_world`, likewise `_base`, `_tool`, `_flange`): the loader converts it into the
  flange frame by forward kinematics and keeps the original frame as `Recording.wrench_source_frame`,
- `ft_fx .. ft_mz` a wrist F/T sensor's reading (N, N·m) in the sensor frame, as the sensor reports it,
- `tendon_pos_k`, `tendon_tension_k` (k = 1..K) for tendon-driven robots (default units m and N; any unit the
  file declares is kept, since tendon channels are often raw counts),
- `x_*` free extra columns. Any other column is an error that names it: nothing is silently dropped.

File metadata (Parquet schema metadata key b"wrench", or `# key: value` comment lines leading a CSV) is JSON
with `format_version` (1), `robot`, `units` (column -> unit), `source`, and optionally `effects`, `scenario`,
`derived` (channels the writer derived or defaulted), `derivation` (how qd/qdd were derived),
`wrench_frame` (axes of the f_*/m_* columns in the file) and `wrench_source_frame` (the frame the ground truth
was given in before conversion). See docs/recordings.md.
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import re
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Protocol

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pa_csv
import pyarrow.parquet as pq

from service.errors import JointCountMismatch, RecordingError, WrenchError

FORMAT_VERSION = 1
METADATA_KEY = b"wrench"
#: Gravity of a level base with z up, m/s², base frame: the default when a recording has no g_* columns.
LEVEL_BASE_GRAVITY = (0.0, 0.0, -9.80665)

#: Channels the loader may derive or default; `Recording.derived` holds a subset of these.
DERIVABLE_CHANNELS = frozenset({"qd", "qdd", "gravity", "episode"})

_META_KEYS = ("format_version", "robot", "source", "units", "effects", "scenario", "derived", "wrench_frame",
              "wrench_source_frame", "derivation")
#: Frames the ground-truth wrench may be given in besides a named frame of the robot's model (see
#: `_wrench_to_flange`); the column suffixes f_x_<frame> .. m_z_<frame> name one of these.
WRENCH_FRAMES = ("flange", "tool", "base", "world")
_SUFFIXED_WRENCH = re.compile(r"^([fm]_[xyz])_(flange|tool|base|world)$")

# Per-joint channels, indexed 1..n; per-tendon channels, indexed 1..K.
_JOINT_GROUPS = ("q", "qd", "qdd", "tau", "cur")
_TENDON_GROUPS = ("tendon_pos", "tendon_tension")
_INDEXED = re.compile(r"^(q|qd|qdd|tau|cur|tendon_pos|tendon_tension)_(\d+)$")
# Fixed-width channels: all columns of a group are present or none is.
_FIXED_GROUPS: dict[str, tuple[str, ...]] = {
    "gravity": ("g_x", "g_y", "g_z"),
    "load_com": ("load_com_x", "load_com_y", "load_com_z"),
    "wrench": ("f_x", "f_y", "f_z", "m_x", "m_y", "m_z"),
    "ft": ("ft_fx", "ft_fy", "ft_fz", "ft_mx", "ft_my", "ft_mz"),
}
_FIXED_COLUMN_GROUP = {col: grp for grp, cols in _FIXED_GROUPS.items() for col in cols}
_SCALARS = ("t", "episode", "load_mass")
_EXTRA_PREFIX = "x_"

_NM = "N·m"
# Spellings of a unit accepted in metadata, mapped to the canonical one stored in `Recording.units`.
_UNIT_ALIASES = {
    "N*m": _NM, "N.m": _NM, "Nm": _NM, "N m": _NM, "N⋅m": _NM,
    "rad/s²": "rad/s^2", "rad/s2": "rad/s^2", "m/s²": "m/s^2", "m/s2": "m/s^2",
    "sec": "s", "1": "",
}
_FIXED_UNITS = {
    "t": ("s",), "episode": ("",), "load_mass": ("kg",),
    "g_x": ("m/s^2",), "g_y": ("m/s^2",), "g_z": ("m/s^2",),
    "load_com_x": ("m",), "load_com_y": ("m",), "load_com_z": ("m",),
    "f_x": ("N",), "f_y": ("N",), "f_z": ("N",), "m_x": (_NM,), "m_y": (_NM,), "m_z": (_NM,),
    "ft_fx": ("N",), "ft_fy": ("N",), "ft_fz": ("N",), "ft_mx": (_NM,), "ft_my": (_NM,), "ft_mz": (_NM,),
}
# Unit per joint type (revolute, prismatic) for each per-joint group.
_JOINT_UNITS = {
    "q": ("rad", "m"), "qd": ("rad/s", "m/s"), "qdd": ("rad/s^2", "m/s^2"),
    "tau": (_NM, "N"), "cur": ("A", "A"),
}
_TENDON_DEFAULT_UNITS = {"tendon_pos": "m", "tendon_tension": "N"}


class RobotLike(Protocol):
    """What this module needs of `service.robots.Robot`."""

    @property
    def id(self) -> str: ...

    @property
    def dof(self) -> int: ...

    @property
    def joint_types(self) -> tuple[str, ...]: ...


def _resolve_robot(robot: str, named_in: str | None = None) -> RobotLike:
    # Imported here, not at module level: reading a recording with validate_robot=False must not need
    # Pinocchio and the robot descriptions.
    if robot == "continuum":  # the tendon-driven segment of seed 004 has no rigid-body description
        from service.sim.continuum import CONTINUUM_ROBOT

        return CONTINUUM_ROBOT
    from service.robots import get_robot

    # A relative description path resolves against the recording that names it, then the working directory.
    if named_in is not None and not Path(robot).is_absolute() and Path(robot).suffix.lower() in (".urdf", ".yaml",
                                                                                                   ".yml"):
        beside = Path(named_in).parent / robot
        if beside.exists():
            return get_robot(beside)
    return get_robot(robot)


def _same_robot(named: str, given: str | RobotLike, where: str) -> bool:
    """Whether the robot a recording names is the one given: equal names, or one identity (service.robots)."""
    given_name = given if isinstance(given, str) else given.id
    if named == given_name:
        return True
    if named == "continuum" or given_name == "continuum":
        return False
    from service.robots import Robot, get_robot, same_robot

    try:
        robot = given if isinstance(given, Robot) else get_robot(given_name)
        return same_robot(named, robot, named_in=where)
    except WrenchError:
        return False


def _frozen(arr: np.ndarray | None) -> np.ndarray | None:
    if arr is None:
        return None
    view = arr.view()
    view.flags.writeable = False
    return view


@dataclass(frozen=True, eq=False, repr=False)
class Recording:
    """A validated recording: float64 arrays, one row per sample, read-only.

    Shapes and units (prismatic joints in brackets): t [N] s; episode [N] int64; q [N, n] rad (m);
    qd [N, n] rad/s (m/s); qdd [N, n] rad/s² (m/s²); tau [N, n] N·m (N), what the actuators exert;
    cur [N, n] A; gravity [N, 3] m/s² in the base frame; load_mass [N] kg; load_com [N, 3] m, flange frame;
    wrench [N, 6] (f, m) in N, N·m, exerted by the environment on the robot at the flange, flange axes;
    ft [N, 6] F/T sensor reading, sensor frame; tendon_pos, tendon_tension [N, K]; extra: x_* columns [N].
    `derived` names the channels the loader derived or defaulted (subset of {"qd", "qdd", "gravity", "episode"});
    `derivation` describes how qd/qdd were derived from q (`DerivationInfo.to_dict()`), None if neither was.
    `wrench_source_frame` is the frame the ground-truth wrench was given in ("flange", "tool", "base", "world" or
    a frame of the robot's model); `wrench` itself is always at the flange, flange axes.
    Build one with `Recording.from_arrays` or `load_recording`, which validate; the constructor checks
    shapes and dtypes only.
    """

    robot: str
    t: np.ndarray
    episode: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    gravity: np.ndarray
    qdd: np.ndarray | None = None
    tau: np.ndarray | None = None
    cur: np.ndarray | None = None
    load_mass: np.ndarray | None = None
    load_com: np.ndarray | None = None
    wrench: np.ndarray | None = None
    ft: np.ndarray | None = None
    tendon_pos: np.ndarray | None = None
    tendon_tension: np.ndarray | None = None
    extra: Mapping[str, np.ndarray] = field(default_factory=dict)
    source: str = ""
    units: Mapping[str, str] = field(default_factory=dict)
    effects: str | None = None
    scenario: Any = None
    derived: frozenset[str] = frozenset()
    wrench_source_frame: str = "flange"
    derivation: Mapping[str, Any] | None = None

    def __post_init__(self) -> None:
        n = self.t.shape[0] if self.t.ndim == 1 else -1
        dof = self.q.shape[1] if self.q.ndim == 2 else -1
        k = None
        for tendon in (self.tendon_pos, self.tendon_tension):
            if tendon is not None and tendon.ndim == 2:
                k = tendon.shape[1] if k is None else k
        shapes: dict[str, tuple[int, ...] | None] = {
            "t": (n,), "episode": (n,), "q": (n, dof), "qd": (n, dof), "gravity": (n, 3),
            "qdd": (n, dof), "tau": (n, dof), "cur": (n, dof), "load_mass": (n,), "load_com": (n, 3),
            "wrench": (n, 6), "ft": (n, 6), "tendon_pos": (n, k or 0), "tendon_tension": (n, k or 0),
        }
        if n < 1 or dof < 1:
            raise RecordingError("<recording>", "t" if n < 1 else "q", "needs t [N>=1] and q [N, n>=1]")
        for name, shape in shapes.items():
            arr = getattr(self, name)
            if arr is None:
                continue
            want = np.int64 if name == "episode" else np.float64
            if arr.shape != shape or arr.dtype != want:
                raise RecordingError("<recording>", name, f"expected {want.__name__} array of shape {shape}, "
                                                          f"got {arr.dtype} {arr.shape}")
            object.__setattr__(self, name, _frozen(arr))
        extra = {}
        for name, arr in self.extra.items():
            if not name.startswith(_EXTRA_PREFIX) or arr.shape != (n,) or arr.dtype != np.float64:
                problem = f"extra columns are named x_* with float64 shape ({n},)"
                raise RecordingError("<recording>", name, problem)
            extra[name] = _frozen(arr)
        object.__setattr__(self, "extra", MappingProxyType(extra))
        object.__setattr__(self, "units", MappingProxyType(dict(self.units)))
        object.__setattr__(self, "derived", frozenset(self.derived))
        if self.derivation is not None:
            object.__setattr__(self, "derivation", MappingProxyType(dict(self.derivation)))
        if not self.derived <= DERIVABLE_CHANNELS:
            raise RecordingError("<recording>", None, f"derived {sorted(self.derived)} not within "
                                                      f"{sorted(DERIVABLE_CHANNELS)}")

    def __repr__(self) -> str:
        channels = [c for c in ("qdd", "tau", "cur", "load_mass", "load_com", "wrench", "ft", "tendon_pos",
                                "tendon_tension") if getattr(self, c) is not None]
        return (f"Recording(robot={self.robot!r}, n_samples={self.n_samples}, dof={self.dof}, "
                f"episodes={len(np.unique(self.episode))}, channels={channels + sorted(self.extra)}, "
                f"derived={sorted(self.derived)})")

    @property
    def n_samples(self) -> int:
        return int(self.t.shape[0])

    @property
    def dof(self) -> int:
        return int(self.q.shape[1])

    @property
    def n_tendons(self) -> int:
        arr = self.tendon_pos if self.tendon_pos is not None else self.tendon_tension
        return 0 if arr is None else int(arr.shape[1])

    @classmethod
    def from_arrays(
        cls,
        *,
        robot: str | RobotLike,
        t: Any,
        q: Any,
        qd: Any = None,
        qdd: Any = None,
        tau: Any = None,
        cur: Any = None,
        episode: Any = None,
        gravity: Any = None,
        load_mass: Any = None,
        load_com: Any = None,
        wrench: Any = None,
        ft: Any = None,
        tendon_pos: Any = None,
        tendon_tension: Any = None,
        extra: Mapping[str, Any] | None = None,
        source: str = "",
        units: Mapping[str, str] | None = None,
        effects: str | None = None,
        scenario: Any = None,
        derived: Iterable[str] = (),
        validate_robot: bool = True,
        path: str = "<arrays>",
        wrench_frame: str = "flange",
        derivation: Mapping[str, Any] | None = None,
    ) -> Recording:
        """Build a recording from arrays, validated exactly as `load_recording` validates a file.

        Arrays as in `Recording` (t [N] s, q [N, n] rad or m, ...); gravity may be [3] and load_com [3]
        (one value for every row, m/s² base frame and m flange frame), load_mass a scalar (kg). Absent qd is
        derived per episode, absent gravity defaults to a level base, absent episode to 0, each then listed
        in `derived`.
        `robot` is an id (resolved with `service.robots.get_robot` when `validate_robot`) or a Robot object.
        `derived` lists channels the caller itself derived (`derivation` says how, as `DerivationInfo.to_dict()`).
        `path` names the origin in error messages.
        `wrench_frame` says in which frame `wrench` is given (see `load_recording`); it is converted to the flange.
        """
        columns: dict[str, np.ndarray] = {"t": _as_1d(path, "t", t)}
        n = columns["t"].shape[0]
        if episode is not None:
            columns["episode"] = _as_1d(path, "episode", episode)
        for group, value in (("q", q), ("qd", qd), ("qdd", qdd), ("tau", tau), ("cur", cur),
                             ("tendon_pos", tendon_pos), ("tendon_tension", tendon_tension)):
            if value is not None:
                arr = _as_2d(path, group, value)
                for i in range(arr.shape[1]):
                    columns[f"{group}_{i + 1}"] = arr[:, i]
        if load_mass is not None:
            mass = np.asarray(load_mass)
            if mass.ndim == 0:
                mass = np.broadcast_to(mass, (n,))
            columns["load_mass"] = _as_1d(path, "load_mass", mass)
        for group, value in (("gravity", gravity), ("load_com", load_com), ("wrench", wrench), ("ft", ft)):
            if value is None:
                continue
            names = _FIXED_GROUPS[group]
            arr = np.asarray(value)
            if arr.ndim == 1 and group in ("gravity", "load_com") and arr.shape == (len(names),):
                arr = np.broadcast_to(arr, (n, len(names)))
            arr = _as_2d(path, group, arr)
            if arr.shape[1] != len(names):
                raise RecordingError(path, group, f"expected {len(names)} columns ({', '.join(names)}), "
                                                  f"got shape {arr.shape}")
            for i, name in enumerate(names):
                columns[name] = arr[:, i]
        for name, value in (extra or {}).items():
            columns[name] = _as_1d(path, name, value)
        robot_id = robot if isinstance(robot, str) else robot.id
        resolved = None if isinstance(robot, str) else robot
        meta = _Meta(robot=robot_id, source=source, units=dict(units or {}), effects=effects,
                     scenario=scenario, derived=frozenset(derived), wrench_frame=wrench_frame,
                     derivation=None if derivation is None else dict(derivation))
        return _build(columns, meta, path=path, robot=resolved, validate_robot=validate_robot)

    def to_columns(self) -> dict[str, np.ndarray]:
        """The recording as named columns, in file order (t, episode, q_*, qd_*, ..., x_*)."""
        cols: dict[str, np.ndarray] = {"t": self.t, "episode": self.episode}
        for group in _JOINT_GROUPS:
            arr = getattr(self, group)
            if arr is not None:
                cols.update({f"{group}_{i + 1}": arr[:, i] for i in range(arr.shape[1])})
        cols.update({name: self.gravity[:, i] for i, name in enumerate(_FIXED_GROUPS["gravity"])})
        if self.load_mass is not None:
            cols["load_mass"] = self.load_mass
        for group in ("load_com", "wrench", "ft"):
            arr = getattr(self, group)
            if arr is not None:
                cols.update({name: arr[:, i] for i, name in enumerate(_FIXED_GROUPS[group])})
        for group in _TENDON_GROUPS:
            arr = getattr(self, group)
            if arr is not None:
                cols.update({f"{group}_{i + 1}": arr[:, i] for i in range(arr.shape[1])})
        cols.update(self.extra)
        return cols

    def slice(self, rows: Any) -> Recording:
        """The rows selected by a boolean mask [N] or integer indices, in that order.

        The result must still be a valid recording (t strictly increasing within each episode, episodes
        contiguous, at least one row). Derived channels keep the values computed on the full recording.
        """
        sel = np.asarray(rows)
        where = f"<slice of {self.robot} recording>"
        if sel.dtype == bool:
            if sel.shape != (self.n_samples,):
                problem = f"boolean mask has shape {sel.shape}, expected ({self.n_samples},)"
                raise RecordingError(where, None, problem)
            sel = np.flatnonzero(sel)
        elif sel.size == 0:
            sel = sel.astype(np.int64)
        elif sel.ndim != 1 or sel.dtype.kind not in "iu":
            raise RecordingError(where, None, f"select rows with a boolean mask or 1-D integer indices, "
                                              f"got {sel.dtype} {sel.shape}")
        if sel.size == 0:
            raise RecordingError(where, None, "the selection is empty; a recording has at least one sample")
        if sel.min() < -self.n_samples or sel.max() >= self.n_samples:
            raise RecordingError(where, None, f"row index out of range for {self.n_samples} samples")
        _check_time_and_episodes(where, self.t[sel], self.episode[sel])
        changes: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, np.ndarray):
                changes[f.name] = value[sel]
        changes["extra"] = {name: arr[sel] for name, arr in self.extra.items()}
        return dataclasses.replace(self, **changes)

    def episodes(self) -> Iterator[tuple[int, Recording]]:
        """(episode id, recording of that episode's rows) in row order."""
        for start, stop in _episode_blocks(self.episode):
            yield int(self.episode[start]), self.slice(np.arange(start, stop))


def concat(
    recordings: Sequence[Recording],
    *,
    source: str | None = None,
    effects: str | None = None,
    scenario: Any = None,
) -> Recording:
    """Stack recordings of the same robot row-wise; episodes are renumbered so they stay distinct.

    The first recording keeps its episode ids; each next one is shifted to start after the largest id so far.
    All must have the same robot, joint count, channels (same optional arrays present, same x_* columns) and
    units. `source` defaults to the distinct sources joined by newlines; `effects` and `scenario` must agree
    across the inputs unless given here. `derived` is the union (a channel derived in any input).
    """
    if not recordings:
        raise RecordingError("<concat>", None, "nothing to concatenate")
    first = recordings[0]
    where = "<concat>"
    optional = ("qdd", "tau", "cur", "load_mass", "load_com", "wrench", "ft", "tendon_pos", "tendon_tension")
    for k, rec in enumerate(recordings[1:], start=1):
        if rec.robot != first.robot:
            raise RecordingError(where, None, f"recording {k} is for robot {rec.robot!r}, recording 0 for "
                                              f"{first.robot!r}")
        if rec.dof != first.dof:
            raise JointCountMismatch(f"concat: recording {k} vs recording 0", first.dof, rec.dof)
        for name in optional:
            a, b = getattr(first, name), getattr(rec, name)
            if (a is None) != (b is None) or (a is not None and b is not None and a.shape[1:] != b.shape[1:]):
                raise RecordingError(where, name, f"recording {k} and recording 0 differ in this channel "
                                                  f"({'absent' if b is None else b.shape[1:]} vs "
                                                  f"{'absent' if a is None else a.shape[1:]})")
        if set(rec.extra) != set(first.extra):
            raise RecordingError(where, None, f"recording {k} has extra columns {sorted(rec.extra)}, "
                                              f"recording 0 has {sorted(first.extra)}")
        if rec.wrench_source_frame != first.wrench_source_frame:
            raise RecordingError(where, "f_x", f"recording {k} had its wrench given in the "
                                               f"{rec.wrench_source_frame} frame, recording 0 in the "
                                               f"{first.wrench_source_frame} frame")
        if dict(rec.units) != dict(first.units):
            both = set(rec.units) | set(first.units)
            diff = sorted(c for c in both if rec.units.get(c) != first.units.get(c))
            raise RecordingError(where, diff[0], f"units differ between recording {k} and recording 0")
    if effects is None:
        effects_set = {rec.effects for rec in recordings}
        if len(effects_set) > 1:
            problem = (f"the recordings have different effects {sorted(map(str, effects_set))}; "
                       "pass effects=... to say what the concatenation has")
            raise RecordingError(where, None, problem)
        effects = first.effects
    if scenario is None:
        scenarios = [json.dumps(rec.scenario, sort_keys=True, default=str) for rec in recordings]
        if len(set(scenarios)) > 1:
            raise RecordingError(where, None, "the recordings have different scenarios; pass scenario=...")
        scenario = first.scenario
    if source is None:
        source = "\n".join(dict.fromkeys(rec.source for rec in recordings if rec.source))

    episodes = []
    next_id = None
    for rec in recordings:
        ep = rec.episode.astype(np.int64)
        if next_id is not None:
            ep = ep - ep.min() + next_id
        episodes.append(ep)
        next_id = int(ep.max()) + 1
    changes: dict[str, Any] = {"episode": np.concatenate(episodes)}
    for f in dataclasses.fields(first):
        if f.name != "episode" and isinstance(getattr(first, f.name), np.ndarray):
            changes[f.name] = np.concatenate([getattr(rec, f.name) for rec in recordings])
    changes["extra"] = {name: np.concatenate([rec.extra[name] for rec in recordings]) for name in first.extra}
    changes["derived"] = frozenset().union(*(rec.derived for rec in recordings))
    derivations = [None if rec.derivation is None else dict(rec.derivation) for rec in recordings]
    if any(d != derivations[0] for d in derivations):  # one entry per input, in order, when they differ
        changes["derivation"] = {"parts": derivations}
    _check_time_and_episodes(where, changes["t"], changes["episode"])
    return dataclasses.replace(first, source=source, effects=effects, scenario=scenario, **changes)


def derive_missing(rec: Recording, channels: Iterable[str] = ("qd", "qdd"), *,
                   cutoff_hz: float | None = None) -> Recording:
    """The recording with the joint velocities qd (rad/s) / accelerations qdd (rad/s²) it lacks, derived from q.

    `service.physics.derivatives.derive_offline` (zero-phase Butterworth low-pass of q per episode, central
    differences; cut-off `cutoff_hz`, default min(0.1 × sample rate, 50 Hz)). Recorded channels are never
    replaced: a channel is derived when the recording has no column for it. Channels derived before (listed in
    `derived`, e.g. qd filled by the loader) are derived again in the same pass, so that one `derivation` record
    (method, cut-off, order, delay) describes every derived channel; `save_recording` writes it into the file's
    metadata. Returns `rec` itself when nothing is missing and no cut-off is asked for. Raises RecordingError
    naming the column and the problem (a single-sample episode, a gap in t).
    """
    from service.physics.derivatives import CHANNELS, DerivativeError, derive_offline

    wanted = set(channels)
    if not wanted <= set(CHANNELS):
        raise RecordingError("<recording>", None, f"derive_missing channels {sorted(wanted)}: choose among "
                                                  f"{', '.join(CHANNELS)}")
    missing = {c for c in wanted if getattr(rec, c) is None}
    before = {c for c in CHANNELS if c in rec.derived}
    if not missing and (cutoff_hz is None or not wanted & before):
        return rec
    todo = missing | before
    try:
        result = derive_offline(rec.t, rec.q, episode=rec.episode, cutoff_hz=cutoff_hz, channels=todo)
    except DerivativeError as err:
        column = "t" if err.channel == "t" else f"{sorted(todo)[-1]}_1"
        raise RecordingError(f"<{rec.robot} recording>", column, err.problem) from None
    changes: dict[str, Any] = {c: getattr(result, c) for c in todo}
    return dataclasses.replace(rec, derived=rec.derived | todo, derivation=result.info.to_dict(), **changes)


# -----------------------------------------------------------------------------------------------------------
# Files


def save_recording(rec: Recording, path: str | Path) -> Path:
    """Write a recording to .parquet or .csv, chosen by the suffix; float64 values, units as in `Recording`.

    Parquet keeps the metadata as JSON under schema metadata key b"wrench", CSV as leading `# key: value`
    lines.
    Every channel is written, including derived and defaulted ones (listed in the `derived` metadata, so
    loading the file gives back the same `Recording.derived`). Returns the path written.
    """
    path = Path(path)
    kind = _file_kind(path)
    columns = rec.to_columns()
    meta = {
        "format_version": FORMAT_VERSION,
        "robot": rec.robot,
        "units": {name: rec.units[name] for name in columns if name in rec.units},
        "source": rec.source,
        "derived": sorted(rec.derived),
    }
    if rec.effects is not None:
        meta["effects"] = rec.effects
    if rec.scenario is not None:
        meta["scenario"] = rec.scenario
    if rec.wrench_source_frame != "flange":
        meta["wrench_source_frame"] = rec.wrench_source_frame  # history only: the columns are in flange axes
    if rec.derivation is not None:
        meta["derivation"] = dict(rec.derivation)
    try:
        meta_json = json.dumps(meta, ensure_ascii=False)
    except TypeError as err:
        raise RecordingError(str(path), None, f"metadata is not JSON-serialisable: {err}") from None
    arrays = {name: pa.array(np.asarray(arr), type=pa.int64() if name == "episode" else pa.float64())
              for name, arr in columns.items()}
    table = pa.table(arrays)
    if kind == "parquet":
        table = table.replace_schema_metadata({METADATA_KEY: meta_json.encode("utf-8")})
        pq.write_table(table, path)
        return path
    lines = [f"# format_version: {FORMAT_VERSION}", f"# robot: {rec.robot}"]
    lines += [f"# source: {line}" for line in rec.source.split("\n")] if rec.source else []
    if rec.effects is not None:
        lines += [f"# effects: {line}" for line in rec.effects.split("\n")]
    if rec.scenario is not None:
        lines.append(f"# scenario: {json.dumps(rec.scenario, ensure_ascii=False)}")
    lines.append(f"# units: {json.dumps(meta['units'], ensure_ascii=False)}")
    lines.append(f"# derived: {', '.join(sorted(rec.derived))}")
    if rec.wrench_source_frame != "flange":
        lines.append(f"# wrench_source_frame: {rec.wrench_source_frame}")
    if rec.derivation is not None:
        lines.append(f"# derivation: {json.dumps(dict(rec.derivation), ensure_ascii=False)}")
    lines.append(",".join(columns))
    body = io.BytesIO()
    # Arrow writes the shortest decimal that reads back as the same float64: CSV round-trips exactly too.
    pa_csv.write_csv(table, body, pa_csv.WriteOptions(include_header=False))
    with open(path, "wb") as fh:
        fh.write(("\n".join(lines) + "\n").encode("utf-8"))
        fh.write(body.getvalue())
    return path


def load_recording(path: str | Path, robot: str | RobotLike | None = None, validate_robot: bool = True) -> Recording:
    """Read and validate a .parquet or .csv recording.

    `robot` (an id, a description path or a Robot) is needed when the file's metadata names none, and must be
    the same robot when both are given: equal names, or the same identity (`Robot.identity`), so a URDF named by
    another path, or by its sidecar, matches. With `validate_robot` the robot is resolved (`UnknownRobot` if it
    does not exist) and
    the joint count and per-joint units are checked against it. Raises `RecordingError` naming the column and
    the problem (rows are counted from 0, header and comment lines excluded).
    """
    path = Path(path)
    where = str(path)
    kind = _file_kind(path)
    if not path.exists():
        raise RecordingError(where, None, "file does not exist")
    if kind == "parquet":
        try:
            table = pq.read_table(path)
        except (pa.ArrowException, OSError) as err:
            raise RecordingError(where, None, f"cannot read as Parquet: {err}") from None
        raw_meta = (table.schema.metadata or {}).get(METADATA_KEY)
        if raw_meta is None:
            meta_dict: dict[str, Any] = {}
        else:
            try:
                meta_dict = json.loads(raw_meta.decode("utf-8"))
            except (UnicodeDecodeError, json.JSONDecodeError) as err:
                raise RecordingError(where, None, f"metadata b'wrench' is not valid JSON: {err}") from None
            if not isinstance(meta_dict, dict):
                raise RecordingError(where, None, "metadata b'wrench' must be a JSON object")
    else:
        table, meta_dict = _read_csv(path)
    meta = _parse_meta(where, meta_dict)
    resolved = None
    if robot is not None:
        given_name = robot if isinstance(robot, str) else robot.id
        if meta.robot is not None and not _same_robot(meta.robot, robot, where):
            problem = (f"the file says robot {meta.robot!r} but robot={given_name!r} was given, and they are not the "
                       "same robot description (compared by identity: URDF content and sidecar)")
            raise RecordingError(where, None, problem)
        meta = dataclasses.replace(meta, robot=given_name)
        resolved = None if isinstance(robot, str) else robot
    columns = _columns_from_table(where, table)
    return _build(columns, meta, path=where, robot=resolved, validate_robot=validate_robot)


def _file_kind(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix in (".parquet", ".pq"):
        return "parquet"
    if suffix == ".csv":
        return "csv"
    raise RecordingError(str(path), None, f"unknown file type {suffix!r}: use .parquet or .csv")


def _read_csv(path: Path) -> tuple[pa.Table, dict[str, Any]]:
    where = str(path)
    data = path.read_bytes()
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]  # a UTF-8 byte-order mark, as spreadsheet programs write it
    meta: dict[str, Any] = {}
    offset = 0
    line_no = 0
    # Metadata lives in comment lines before the header; pyarrow.csv has no comment support: cut them off.
    while offset < len(data) and data[offset:offset + 1] == b"#":
        end = data.find(b"\n", offset)
        end = len(data) if end < 0 else end + 1
        line_no += 1
        text = data[offset:end].decode("utf-8", errors="replace").strip()[1:].strip()
        offset = end
        if not text:
            continue
        key, sep, value = text.partition(":")
        key, value = key.strip(), value.strip()
        if not sep or key not in _META_KEYS:
            keys = ", ".join(_META_KEYS)
            problem = f"comment line {line_no} {text!r}: expected '# key: value', key one of {keys}"
            raise RecordingError(where, None, problem)
        if key in ("source", "effects") and key in meta:
            meta[key] += "\n" + value  # repeated lines carry a multi-line value
            continue
        if key in meta:
            raise RecordingError(where, None, f"comment line {line_no}: metadata key {key!r} given twice")
        if key == "format_version":
            try:
                meta[key] = int(value)
            except ValueError:
                raise RecordingError(where, None, f"format_version {value!r} is not an integer") from None
        elif key == "units":
            try:
                meta[key] = json.loads(value)
            except json.JSONDecodeError as err:
                raise RecordingError(where, None, f"units must be a JSON object: {err}") from None
        elif key == "scenario":
            try:
                meta[key] = json.loads(value)
            except json.JSONDecodeError:
                meta[key] = value  # a bare word is a scenario name
        elif key == "derived":
            meta[key] = [name.strip() for name in value.split(",") if name.strip()]
        elif key == "derivation":
            try:
                meta[key] = json.loads(value)
            except json.JSONDecodeError as err:
                raise RecordingError(where, None, f"derivation must be a JSON object: {err}") from None
        else:
            meta[key] = value
    try:
        table = pa_csv.read_csv(
            io.BytesIO(data[offset:]),
            convert_options=pa_csv.ConvertOptions(null_values=[""], strings_can_be_null=True),
        )
    except pa.ArrowInvalid as err:
        raise RecordingError(where, None, f"CSV parse error: {err}") from None
    return table, meta


@dataclass(frozen=True)
class _Meta:
    robot: str | None = None
    source: str = ""
    units: dict[str, str] = field(default_factory=dict)
    effects: str | None = None
    scenario: Any = None
    derived: frozenset[str] = frozenset()
    wrench_frame: str | None = None
    wrench_source_frame: str | None = None
    derivation: dict[str, Any] | None = None


def _parse_meta(where: str, meta: Mapping[str, Any]) -> _Meta:
    unknown = sorted(set(meta) - set(_META_KEYS))
    if unknown:
        raise RecordingError(where, None, f"metadata key {unknown[0]!r} is not part of format version "
                                          f"{FORMAT_VERSION} (keys: {', '.join(_META_KEYS)}); put free-form "
                                          "information in 'source' or 'scenario'")
    version = meta.get("format_version", FORMAT_VERSION)
    if version != FORMAT_VERSION:
        raise RecordingError(where, None, f"format_version {version!r} is not supported (this reader reads "
                                          f"{FORMAT_VERSION})")
    for key in ("robot", "source", "effects", "wrench_frame", "wrench_source_frame"):
        if meta.get(key) is not None and not isinstance(meta[key], str):
            raise RecordingError(where, None, f"metadata {key!r} must be a string, got {meta[key]!r}")
    units = meta.get("units", {})
    if not isinstance(units, dict) or not all(isinstance(k, str) and isinstance(v, str)
                                              for k, v in units.items()):
        raise RecordingError(where, None, "metadata 'units' must map column names to unit strings")
    derived = meta.get("derived", [])
    if not isinstance(derived, list) or not set(derived) <= DERIVABLE_CHANNELS:
        raise RecordingError(where, None, f"metadata 'derived' {derived!r} must list channels among "
                                          f"{sorted(DERIVABLE_CHANNELS)}")
    derivation = meta.get("derivation")
    if derivation is not None and not isinstance(derivation, dict):
        raise RecordingError(where, None, f"metadata 'derivation' must be a JSON object, got {derivation!r}")
    return _Meta(robot=meta.get("robot"), source=meta.get("source") or "", units=dict(units),
                 effects=meta.get("effects"), scenario=meta.get("scenario"), derived=frozenset(derived),
                 wrench_frame=meta.get("wrench_frame"), wrench_source_frame=meta.get("wrench_source_frame"),
                 derivation=derivation)


def _columns_from_table(where: str, table: pa.Table) -> dict[str, np.ndarray]:
    if table.num_rows == 0:
        raise RecordingError(where, "t", "the recording has no samples")
    names = table.column_names
    seen: set[str] = set()
    for name in names:
        if name in seen:
            raise RecordingError(where, name, "column appears twice")
        seen.add(name)
    columns: dict[str, np.ndarray] = {}
    for name in names:
        col = table.column(name)
        typ = col.type
        if pa.types.is_null(typ):
            raise RecordingError(where, name, "column has no values (every cell is empty)")
        if not (pa.types.is_integer(typ) or pa.types.is_floating(typ)):
            detail = ""
            if pa.types.is_string(typ) or pa.types.is_large_string(typ):
                for row, value in enumerate(col.to_pylist()):
                    if value is not None and not _parses_as_float(value):
                        detail = f"; first non-numeric value {value!r} at row {row}"
                        break
            raise RecordingError(where, name, f"non-numeric column (type {typ}){detail}")
        if col.null_count:
            row = int(np.argmax(pc.is_null(col).to_numpy(zero_copy_only=False)))
            raise RecordingError(where, name, f"missing value (empty or null) at row {row}")
        columns[name] = col.to_numpy()
    return columns


def _parses_as_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


# -----------------------------------------------------------------------------------------------------------
# Validation shared by files and arrays


def _as_1d(where: str, name: str, value: Any) -> np.ndarray:
    arr = np.asarray(value)
    if arr.ndim != 1:
        raise RecordingError(where, name, f"expected a 1-D array [N], got shape {arr.shape}")
    return arr


def _as_2d(where: str, name: str, value: Any) -> np.ndarray:
    arr = np.asarray(value)
    if arr.ndim != 2:
        raise RecordingError(where, name, f"expected a 2-D array [N, width], got shape {arr.shape}")
    return arr


def _numeric(where: str, name: str, arr: np.ndarray) -> np.ndarray:
    if arr.dtype.kind not in "iuf":
        raise RecordingError(where, name, f"non-numeric column (dtype {arr.dtype})")
    out = np.array(arr, dtype=np.float64)  # a copy: the recording never aliases the caller's memory
    bad = ~np.isfinite(out)
    if bad.any():
        row = int(np.argmax(bad))
        what = "NaN" if math.isnan(out[row]) else "Inf"
        raise RecordingError(where, name, f"{what} at row {row}")
    return out


def _episode_blocks(episode: np.ndarray) -> list[tuple[int, int]]:
    starts = np.concatenate(([0], np.flatnonzero(np.diff(episode) != 0) + 1))
    stops = np.concatenate((starts[1:], [episode.shape[0]]))
    return list(zip(starts.tolist(), stops.tolist(), strict=True))


def _check_time_and_episodes(where: str, t: np.ndarray, episode: np.ndarray) -> None:
    seen: set[int] = set()
    for start, stop in _episode_blocks(episode):
        ep = int(episode[start])
        if ep in seen:
            problem = (f"episode {ep} starts again at row {start} after other episodes; "
                       "each episode must be one contiguous block of rows")
            raise RecordingError(where, "episode", problem)
        seen.add(ep)
        dt = np.diff(t[start:stop])
        bad = np.flatnonzero(dt <= 0)
        if bad.size:
            row = start + int(bad[0]) + 1
            raise RecordingError(where, "t", f"not strictly increasing within episode {ep} at row {row} "
                                             f"(t={float(t[row])!r} s after {float(t[row - 1])!r} s)")


def _indexed_set(where: str, columns: Mapping[str, np.ndarray], group: str) -> list[str]:
    """Column names of an indexed group in index order, checked to be exactly {group}_1..{group}_K."""
    indices = []
    for name in columns:
        m = _INDEXED.match(name)
        if m and m.group(1) == group:
            indices.append(int(m.group(2)))
    if not indices:
        return []
    top = max(indices)
    missing = sorted(set(range(1, top + 1)) - set(indices))
    if missing:
        problem = f"missing: {group}_ columns must form a complete set {group}_1..{group}_{top}"
        raise RecordingError(where, f"{group}_{missing[0]}", problem)
    return [f"{group}_{i}" for i in range(1, top + 1)]


def _classify(where: str, columns: Mapping[str, np.ndarray]) -> None:
    for name in columns:
        if name in _SCALARS or name in _FIXED_COLUMN_GROUP or name.startswith(_EXTRA_PREFIX):
            continue
        m = _INDEXED.match(name)
        if m:
            index = m.group(2)
            if index.startswith("0"):
                raise RecordingError(where, name, f"bad index {index!r}: channels are numbered from 1 "
                                                  "without leading zeros")
            continue
        problem = ("unknown column; the format has t, episode, q_i, qd_i, qdd_i, tau_i, cur_i, g_x/y/z, "
                   "load_mass, load_com_x/y/z, f_x..m_z, ft_fx..ft_mz, tendon_pos_k, tendon_tension_k; "
                   "prefix other columns with x_")
        raise RecordingError(where, name, problem)


def _expected_units(name: str, joint_types: Sequence[str] | None) -> tuple[str, ...] | None:
    """Allowed canonical units of a column, the default first; None: any unit (x_*, tendons)."""
    if name in _FIXED_UNITS:
        return _FIXED_UNITS[name]
    m = _INDEXED.match(name)
    if m and m.group(1) in _JOINT_UNITS:
        revolute, prismatic = _JOINT_UNITS[m.group(1)]
        if joint_types is None:
            return (revolute, prismatic) if revolute != prismatic else (revolute,)
        return (prismatic,) if joint_types[int(m.group(2)) - 1] == "prismatic" else (revolute,)
    return None


def _check_units(where: str, given: Mapping[str, str], columns: Iterable[str],
                 joint_types: Sequence[str] | None) -> dict[str, str]:
    present = list(columns)
    stale = sorted(set(given) - set(present))
    if stale:
        problem = "listed in the units metadata but not a column of the recording"
        raise RecordingError(where, stale[0], problem)
    units: dict[str, str] = {}
    for name in present:
        allowed = _expected_units(name, joint_types)
        unit = given.get(name)
        if unit is not None:
            unit = _UNIT_ALIASES.get(unit.strip(), unit.strip())
        if allowed is None:
            m = _INDEXED.match(name)
            default = _TENDON_DEFAULT_UNITS.get(m.group(1)) if m else None
            if unit is not None:
                units[name] = unit
            elif default is not None:
                units[name] = default
            continue
        if unit is None:
            units[name] = allowed[0]
        elif unit in allowed:
            units[name] = unit
        else:
            raise RecordingError(where, name, f"unit {given[name]!r} but the format requires "
                                              f"{' or '.join(repr(u) for u in allowed)}; convert the values")
    return units


def _derive_velocity(where: str, t: np.ndarray, q: np.ndarray, episode: np.ndarray
                     ) -> tuple[np.ndarray, dict[str, Any]]:
    """Joint velocity qd = dq/dt (rad/s or m/s) per episode and its derivation record.

    `service.physics.derivatives.derive_offline`: zero-phase Butterworth low-pass of q, central differences.
    """
    from service.physics.derivatives import DerivativeError, derive_offline

    try:
        result = derive_offline(t, q, episode=episode, channels=("qd",))
    except DerivativeError as err:
        raise RecordingError(where, "t" if err.channel == "t" else "qd_1", err.problem) from None
    assert result.qd is not None
    return result.qd, result.info.to_dict()


def _build(columns: Mapping[str, np.ndarray], meta: _Meta, *, path: str, robot: RobotLike | None,
           validate_robot: bool) -> Recording:
    where = path
    if "t" not in columns:
        raise RecordingError(where, "t", "required column missing (time, s)")
    n = int(np.asarray(columns["t"]).shape[0])
    if n == 0:
        raise RecordingError(where, "t", "the recording has no samples")
    for name, arr in columns.items():
        if arr.shape[0] != n:
            raise RecordingError(where, name, f"length {arr.shape[0]}, expected {n} (the length of t)")
    columns, meta = _suffixed_wrench(where, columns, meta)
    _classify(where, columns)

    # Robot first: the per-joint checks below need its joint count and types.
    if meta.robot is None:
        raise RecordingError(where, None, "no robot id: the metadata names none; pass robot=...")
    if robot is None and validate_robot:
        robot = _resolve_robot(meta.robot, named_in=where)
    joint_types = tuple(robot.joint_types) if robot is not None else None

    q_names = _indexed_set(where, columns, "q")
    if not q_names:
        raise RecordingError(where, "q_1", "required columns q_1..q_n missing (joint positions, rad or m)")
    dof = len(q_names)
    if robot is not None and dof != robot.dof:
        what = f"recording {where}: columns q_1..q_{dof} for robot {robot.id!r}"
        raise JointCountMismatch(what, robot.dof, dof)
    groups: dict[str, list[str]] = {"q": q_names}
    for group in _JOINT_GROUPS[1:]:
        names = _indexed_set(where, columns, group)
        if names and len(names) != dof:
            bad = f"{group}_{dof + 1}" if len(names) > dof else f"{group}_{len(names) + 1}"
            problem = (f"{group}_ columns are {group}_1..{group}_{len(names)} but the recording has {dof} "
                       f"joints (q_1..q_{dof}); need {group}_1..{group}_{dof}")
            raise RecordingError(where, bad, problem)
        groups[group] = names
    tendon_k = None
    for group in _TENDON_GROUPS:
        names = _indexed_set(where, columns, group)
        if names and tendon_k is not None and len(names) != tendon_k:
            problem = (f"{len(names)} {group}_ columns but {tendon_k} tendon_pos_ columns; "
                       "both must cover the same tendons")
            raise RecordingError(where, group + "_1", problem)
        tendon_k = len(names) if names else tendon_k
        groups[group] = names
    if not (groups["tau"] or groups["cur"] or groups["tendon_tension"]):
        problem = ("missing: no joint effort; give tau_1..tau_n (measured joint torques, N·m) and/or "
                   "cur_1..cur_n (motor currents, A), or tendon_tension_k for a tendon-driven robot")
        raise RecordingError(where, "tau_1", problem)
    for fixed_names in _FIXED_GROUPS.values():
        present = [c for c in fixed_names if c in columns]
        if present and len(present) != len(fixed_names):
            missing = next(c for c in fixed_names if c not in columns)
            problem = f"missing: {', '.join(fixed_names)} must all be present or all absent"
            raise RecordingError(where, missing, problem)
    if "load_com_x" in columns and "load_mass" not in columns:
        raise RecordingError(where, "load_mass", "missing: load_com_x/y/z given without the load mass")

    values = {name: _numeric(where, name, arr) for name, arr in columns.items() if name != "episode"}
    derived = set(meta.derived)
    if "episode" in columns:
        raw = np.asarray(columns["episode"])
        as_float = _numeric(where, "episode", raw)
        fractional = np.flatnonzero(as_float != np.round(as_float))
        if fractional.size:
            row = int(fractional[0])
            raise RecordingError(where, "episode", f"non-integer value {float(as_float[row])!r} at row {row}")
        episode = raw.astype(np.int64) if raw.dtype.kind in "iu" else as_float.astype(np.int64)
    else:
        episode = np.zeros(n, dtype=np.int64)
        derived.add("episode")
    t = values["t"]
    _check_time_and_episodes(where, t, episode)

    def stack(names: list[str]) -> np.ndarray | None:
        return np.column_stack([values[c] for c in names]) if names else None

    q = stack(groups["q"])
    assert q is not None
    qd = stack(groups["qd"])
    derivation = meta.derivation
    if qd is None:
        qd, derivation = _derive_velocity(where, t, q, episode)
        derived.add("qd")
    gravity = stack(list(_FIXED_GROUPS["gravity"])) if "g_x" in columns else None
    if gravity is None:
        gravity = np.tile(np.asarray(LEVEL_BASE_GRAVITY, dtype=np.float64), (n, 1))
        derived.add("gravity")

    column_names = list(columns)
    if "episode" not in columns:
        column_names.append("episode")
    if "g_x" not in columns:
        column_names += list(_FIXED_GROUPS["gravity"])
    if not groups["qd"]:
        column_names += [f"qd_{i}" for i in range(1, dof + 1)]
    units = _check_units(where, meta.units, column_names, joint_types)

    def fixed(group: str) -> np.ndarray | None:
        names = list(_FIXED_GROUPS[group])
        return stack(names) if names[0] in columns else None

    wrench = fixed("wrench")
    frame = meta.wrench_frame or "flange"
    source_frame = meta.wrench_source_frame or "flange"
    if frame != "flange":
        if wrench is None:
            raise RecordingError(where, "f_x", f"wrench_frame {frame!r} is given but the recording has no "
                                               "wrench columns f_x .. m_z")
        if meta.wrench_source_frame not in (None, frame):
            problem = (f"wrench_frame {frame!r} disagrees with wrench_source_frame "
                       f"{meta.wrench_source_frame!r}; give one of them")
            raise RecordingError(where, "f_x", problem)
        wrench = _wrench_to_flange(where, robot, frame, q, gravity, wrench)
        source_frame = frame

    return Recording(
        robot=meta.robot,
        t=t,
        episode=episode,
        q=q,
        qd=qd,
        gravity=gravity,
        qdd=stack(groups["qdd"]),
        tau=stack(groups["tau"]),
        cur=stack(groups["cur"]),
        load_mass=values.get("load_mass"),
        load_com=fixed("load_com"),
        wrench=wrench,
        ft=fixed("ft"),
        tendon_pos=stack(groups["tendon_pos"]),
        tendon_tension=stack(groups["tendon_tension"]),
        extra={name: values[name] for name in columns if name.startswith(_EXTRA_PREFIX)},
        source=meta.source,
        units=units,
        effects=meta.effects,
        scenario=meta.scenario,
        derived=frozenset(derived),
        wrench_source_frame=source_frame,
        derivation=derivation,
    )


# -----------------------------------------------------------------------------------------------------------
# Ground-truth wrench given in other frames


def _suffixed_wrench(where: str, columns: Mapping[str, np.ndarray], meta: _Meta) -> tuple[dict[str, np.ndarray],
                                                                                            _Meta]:
    """Rename the columns f_x_<frame> .. m_z_<frame> to f_x .. m_z; the frame goes to `meta.wrench_frame`."""
    frames: dict[str, list[str]] = {}
    for name in columns:
        m = _SUFFIXED_WRENCH.match(name)
        if m:
            frames.setdefault(m.group(2), []).append(name)
    if not frames:
        return dict(columns), meta
    if len(frames) > 1:
        names = sorted(n for group in frames.values() for n in group)
        raise RecordingError(where, names[0], f"wrench columns in several frames ({', '.join(names)}); a "
                                              "recording gives its ground-truth wrench in one frame")
    frame, present = next(iter(frames.items()))
    plain = [c for c in _FIXED_GROUPS["wrench"] if c in columns]
    if plain:
        raise RecordingError(where, plain[0], f"both {plain[0]} and {present[0]} are columns; give the wrench "
                                              "once, in one frame")
    missing = [f"{c}_{frame}" for c in _FIXED_GROUPS["wrench"] if f"{c}_{frame}" not in columns]
    if missing:
        expected = ", ".join(f"{c}_{frame}" for c in _FIXED_GROUPS["wrench"])
        raise RecordingError(where, missing[0], f"missing: {expected} must all be present or all absent")
    if meta.wrench_frame not in (None, frame):
        raise RecordingError(where, present[0], f"the column names say frame {frame!r} but the metadata "
                                                f"wrench_frame says {meta.wrench_frame!r}")

    def plain_name(name: str) -> str:
        m = _SUFFIXED_WRENCH.match(name)
        return m.group(1) if m else name

    renamed = {plain_name(name): arr for name, arr in columns.items()}
    units = {plain_name(name): unit for name, unit in meta.units.items()}
    return renamed, dataclasses.replace(meta, wrench_frame=frame, units=units)


def _wrench_to_flange(where: str, robot: RobotLike | None, frame: str, q: np.ndarray, gravity: np.ndarray,
                      wrench: np.ndarray) -> np.ndarray:
    """The ground-truth wrench [N, 6] (N, N·m) given in `frame`, at the flange origin in flange axes.

    `service.physics.frames.wrench_to_flange` states the equations (a rotation for base and world axes; rotation
    and moment transport m_F = R m_X + p x f_F for the tool or a named frame). `world` axes are the base's: they
    are accepted only where gravity points along the base's -z on every row (a level base; the turn about the
    vertical between base and world is not observable and taken as none).
    """
    if frame == "flange":
        return wrench
    if robot is None or not hasattr(robot, "model"):
        problem = (f"wrench_frame {frame!r}: converting the wrench into the flange frame needs the robot's "
                   "kinematics; load with validate_robot=True and a robot with a rigid-body description")
        raise RecordingError(where, "f_x", problem)
    from service.physics.core import Physics
    from service.physics.frames import wrench_to_flange

    physics = Physics(robot)  # type: ignore[arg-type]
    if frame not in WRENCH_FRAMES and not physics.model.existFrame(frame):
        names = [f.name for f in physics.model.frames if f.name != "universe"]
        problem = (f"wrench_frame {frame!r} is neither one of {', '.join(WRENCH_FRAMES)} nor a frame of robot "
                   f"{robot.id!r} (frames: {', '.join(names)})")
        raise RecordingError(where, "f_x", problem)
    if frame == "world":
        g_norm = np.linalg.norm(gravity, axis=1)
        tilted = (np.linalg.norm(gravity[:, :2], axis=1) > 1e-9 * g_norm) | (gravity[:, 2] >= 0)
        if tilted.any():
            row = int(np.argmax(tilted))
            problem = (f"wrench_frame 'world' needs a level base (gravity along the base's -z), but row {row} "
                       f"has gravity {gravity[row].tolist()} m/s^2 in the base frame; give the wrench in base axes")
            raise RecordingError(where, "f_x", problem)
    return wrench_to_flange(physics, "base" if frame == "world" else frame, q, wrench)
