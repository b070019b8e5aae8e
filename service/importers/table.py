"""Import tables (multi-file logs, CSV and Parquet exports) into a recording, driven by a small YAML column map.

A map names the files (`sources`), how their rows line up (`join`), where time comes from (`time`), which source
column fills which recording column (`columns`, with `scale`, `offset` and a named `unit` conversion), and the
ground-truth wrench with its frame and sign (`wrench`). See docs/recordings.md, "Importing tables", and
docs/examples/hopper/import.yaml.

Decisions, each written into the recording's `source`:
- paths are relative to the map file; a path that starts with `${DATA}` is relative to the data directory the
  caller names (`--data-dir`), so a map can ship without the data;
- several sources are joined on a shared key column (a tick counter or a time stamp, exact equality) or on the
  row number: an inner join, with the rows each source lost counted (and their first and last keys); a key that
  appears twice in one source is an error;
- `t` starts at 0 at the first joined row; the absolute start is written into `source`;
- a value is `unit_factor * (scale * raw + offset)`: scale and offset act in the file's unit, then `unit` names the
  file's unit and converts it into the format's (deg -> rad, mm -> m, ...);
- the wrench is negated when the file gives the force the robot exerts on its environment, then converted into
  the flange frame by the recording loader (`service.recordings`, forward kinematics of the robot).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.csv as pa_csv
import pyarrow.parquet as pq

from service.errors import ImportError_
from service.importers.table_map import (
    COLUMN_UNIT_GROUP,
    DATA_PLACEHOLDER,
    FORMAT_UNITS,
    FREE_UNIT,
    UNIT_CONVERSIONS,
    WRENCH_NAMES,
    ColumnRef,
    ColumnSpec,
    JoinSpec,
    SourceSpec,
    TableMap,
    TimeSpec,
    WrenchSpec,
    load_map,
    parse_map,
)
from service.recordings import WRENCH_FRAMES, Recording, save_recording


@dataclass(frozen=True)
class SourceLoss:
    """Rows of one source that the inner join dropped (no partner in some other source)."""

    source: str
    rows: int
    lost: int
    first_lost_key: float | None
    last_lost_key: float | None

    def describe(self) -> str:
        if not self.lost:
            return f"{self.source} {self.rows} rows, none lost"
        keys = f"{_fmt(self.first_lost_key)}" if self.lost == 1 else \
            f"{_fmt(self.first_lost_key)} .. {_fmt(self.last_lost_key)}"
        return f"{self.source} {self.rows} rows, lost {self.lost} (keys {keys})"


def _fmt(x: float | None) -> str:
    if x is None:
        return "?"
    return str(int(x)) if float(x).is_integer() else repr(float(x))


@dataclass(frozen=True)
class TableEpisode:
    """One episode's joined rows: the columns each source named (float64 [N]) and the join's losses."""

    name: str
    columns: Mapping[tuple[str, str], np.ndarray]
    n_rows: int
    losses: tuple[SourceLoss, ...]
    paths: Mapping[str, Path]


def episode_paths(table_map: TableMap, map_dir: Path, data_dir: Path | None = None, *,
                  where: str = "<map>") -> list[dict[str, Path]]:
    """The file of every source, one mapping per episode (`${DATA}` resolved; existence not checked)."""
    out = []
    for k, entry in enumerate(table_map.episodes or [{}]):
        paths = {}
        for name, src in table_map.sources.items():
            text = entry.get(name, src.path)
            assert text is not None  # checked by the model
            key = f"episodes.{k}.{name}" if name in entry else f"sources.{name}.path"
            paths[name] = _resolve_path(text, map_dir, data_dir, where, key, must_exist=False)
        out.append(paths)
    return out


def missing_files(table_map: TableMap, map_dir: Path, data_dir: Path | None = None) -> list[Path]:
    """The files the map names that do not exist, in map order (each once)."""
    files = [p for paths in episode_paths(table_map, map_dir, data_dir) for p in paths.values()]
    return [p for p in dict.fromkeys(files) if not p.is_file()]


def read_episodes(table_map: TableMap, map_dir: Path, data_dir: Path | None = None, *,
                  where: str = "<map>") -> list[TableEpisode]:
    """Read and join the map's sources, one `TableEpisode` per episode (one without `episodes`).

    Only the columns the map uses are converted to numbers (other columns may hold text).
    """
    needed = _needed_columns(table_map, where)
    entries = table_map.episodes or [{}]
    out = []
    for k, entry in enumerate(entries):
        paths = {}
        for name, src in table_map.sources.items():
            text = entry.get(name, src.path)
            assert text is not None  # checked by the model
            paths[name] = _resolve_path(text, map_dir, data_dir, where, f"sources.{name}.path" if name not in entry
                                        else f"episodes.{k}.{name}")
        tables = {name: _read_source(where, name, src, paths[name], needed.get(name, set()),
                                     table_map.join.key if table_map.join else None)
                  for name, src in table_map.sources.items()}
        columns, n_rows, losses = _join(where, tables, table_map.join, paths)
        label = next(iter(paths.values())).name if table_map.episodes else where
        out.append(TableEpisode(name=label, columns=columns, n_rows=n_rows, losses=losses, paths=paths))
    return out


def _resolve_path(text: str, map_dir: Path, data_dir: Path | None, where: str, key: str, *,
                  must_exist: bool = True) -> Path:
    if text.startswith(DATA_PLACEHOLDER):
        if data_dir is None:
            raise ImportError_(where, f"{key}: {text!r} is relative to the data directory; pass --data-dir DIR "
                                      "(data_dir=...) naming the folder that holds the files")
        rest = text[len(DATA_PLACEHOLDER):].lstrip("/")
        path = Path(data_dir) / rest
    elif DATA_PLACEHOLDER in text:
        raise ImportError_(where, f"{key}: {DATA_PLACEHOLDER} may only start a path, got {text!r}")
    else:
        path = Path(text) if Path(text).is_absolute() else map_dir / text
    if must_exist and not path.is_file():
        raise ImportError_(where, f"{key}: file {path} does not exist")
    return path


def _split_ref(table_map: TableMap, ref: str, where: str, key: str) -> tuple[str, str]:
    """(source, column) of a column reference `source.column`, or `column` when the map has one source."""
    head, dot, tail = ref.partition(".")
    if dot and head in table_map.sources:
        return head, tail
    if len(table_map.sources) == 1:
        return next(iter(table_map.sources)), ref
    raise ImportError_(where, f"{key}: {ref!r} must name its source as source.column (sources: "
                              f"{', '.join(table_map.sources)})")


def _refs(table_map: TableMap) -> list[tuple[str, str]]:
    """(map key, column reference) for every column the map reads."""
    out: list[tuple[str, str]] = []
    tm = table_map.time or TimeSpec(rate_hz=1.0)
    if tm.column is not None:
        out.append(("time.column", tm.column))
    if tm.tick is not None:
        out.append(("time.tick", tm.tick))
    for ref in tm.columns or {}:
        out.append((f"time.columns.{ref}", ref))
    for name, spec in table_map.columns.items():
        out.append((f"columns.{name}", spec if isinstance(spec, str) else spec.from_))
    if table_map.wrench is not None:
        for part in ("force", "moment"):
            specs = getattr(table_map.wrench, part)
            if specs == "point_contact":
                continue
            for i, spec in enumerate(specs):
                out.append((f"wrench.{part}.{i}", spec if isinstance(spec, str) else spec.from_))
    return out


def _needed_columns(table_map: TableMap, where: str) -> dict[str, set[str]]:
    needed: dict[str, set[str]] = {}
    for key, ref in _refs(table_map):
        source, column = _split_ref(table_map, ref, where, key)
        needed.setdefault(source, set()).add(column)
    return needed


def _read_source(where: str, name: str, src: SourceSpec, path: Path, needed: set[str],
                 join_on: str | None) -> dict[str, np.ndarray]:
    """The needed columns of one file (and its join key), float64 [rows]; errors name the source and column."""
    want = set(needed) | ({join_on} if join_on not in (None, "row") else set())
    label = f"source {name} ({path})"
    if src.format == "whitespace":
        try:
            text = path.read_text()
        except (OSError, UnicodeDecodeError) as err:
            raise ImportError_(where, f"{label}: cannot read: {err}") from None
        lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
        names = lines[0].split() if src.header else list(src.names or [])
        body = lines[1:] if src.header else lines
        _check_present(where, label, names, want)
        index = {n: i for i, n in enumerate(names)}
        rows = [line.split() for line in body]
        short = next((k for k, fields in enumerate(rows) if len(fields) != len(names)), None)
        if short is not None:
            raise ImportError_(where, f"{label}: data row {short} has {len(rows[short])} fields, expected "
                                      f"{len(names)} ({', '.join(names)})")
        out = {}
        for col in want:
            texts = np.array([fields[index[col]] for fields in rows], dtype=str)
            try:
                out[col] = texts.astype(np.float64)
            except ValueError:
                row = next(k for k, v in enumerate(texts) if not _parses(v))
                raise ImportError_(where, f"{label}: column {col!r}: non-numeric value {str(texts[row])!r} in data "
                                          f"row {row}") from None
        return out
    if src.format == "csv":
        read = pa_csv.ReadOptions(autogenerate_column_names=False,
                                  column_names=None if src.header else list(src.names or []))
        parse = pa_csv.ParseOptions(delimiter=src.delimiter)
        try:
            table = pa_csv.read_csv(path, read_options=read, parse_options=parse,
                                    convert_options=pa_csv.ConvertOptions(strings_can_be_null=True))
        except (pa.ArrowInvalid, OSError) as err:
            raise ImportError_(where, f"{label}: cannot read as CSV: {err}") from None
    else:
        try:
            table = pq.read_table(path)
        except (pa.ArrowException, OSError) as err:
            raise ImportError_(where, f"{label}: cannot read as Parquet: {err}") from None
    _check_present(where, label, table.column_names, want)
    out = {}
    for col in want:
        arr = table.column(col)
        if pa.types.is_string(arr.type) or pa.types.is_large_string(arr.type):
            try:
                arr = arr.cast(pa.float64())  # numbers with padding (", -0.11") read as text
            except pa.ArrowInvalid:
                bad = next((v for v in arr.to_pylist() if v is not None and not _parses(v)), None)
                raise ImportError_(where, f"{label}: column {col!r} is not numeric (first bad value {bad!r})") \
                    from None
        if not (pa.types.is_integer(arr.type) or pa.types.is_floating(arr.type)):
            raise ImportError_(where, f"{label}: column {col!r} is not numeric (type {arr.type})")
        if arr.null_count:
            row = int(np.argmax(np.asarray(arr.is_null())))
            raise ImportError_(where, f"{label}: column {col!r} has an empty value in data row {row}")
        out[col] = np.asarray(arr.to_numpy(zero_copy_only=False), dtype=np.float64)
    return out


def _parses(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _check_present(where: str, label: str, names: list[str], want: set[str]) -> None:
    missing = sorted(want - set(names))
    if missing:
        raise ImportError_(where, f"{label}: no column {missing[0]!r} (columns: {', '.join(map(str, names))})")
    dup = sorted({n for n in names if names.count(n) > 1} & want)
    if dup:
        raise ImportError_(where, f"{label}: column {dup[0]!r} appears twice in the header")


def _join(where: str, tables: dict[str, dict[str, np.ndarray]], join: JoinSpec | None, paths: Mapping[str, Path]
          ) -> tuple[dict[tuple[str, str], np.ndarray], int, tuple[SourceLoss, ...]]:
    """Inner join of the sources on `join.key` (exact key equality) or on the row number."""
    for name, cols in tables.items():
        if not cols:
            raise ImportError_(where, f"sources.{name}: no column of {paths[name]} is used; remove the source")
    lengths = {name: len(next(iter(cols.values()))) for name, cols in tables.items()}
    if join is None or len(tables) == 1:
        (name, cols), = tables.items()
        n = lengths[name]
        return ({(name, c): v for c, v in cols.items()}, n, (SourceLoss(name, n, 0, None, None),))
    if join.key == "row":
        n = min(lengths.values())
        losses = tuple(SourceLoss(name, lengths[name], lengths[name] - n,
                                  float(n) if lengths[name] > n else None,
                                  float(lengths[name] - 1) if lengths[name] > n else None) for name in tables)
        return {(name, c): v[:n] for name, cols in tables.items() for c, v in cols.items()}, n, losses
    keys = {}
    for name, cols in tables.items():
        key = cols[join.key]
        uniq, counts = np.unique(key, return_counts=True)
        if (counts > 1).any():
            value = uniq[np.argmax(counts > 1)]
            rows = np.flatnonzero(key == value)[:2].tolist()
            raise ImportError_(where, f"join.key: source {name}: key {join.key} = {_fmt(value)} appears "
                                      f"{int(counts.max())} times (data rows {rows[0]} and {rows[1]}); a join "
                                      "key must be unique in each source")
        keys[name] = key
    common = None
    for key in keys.values():
        common = key if common is None else np.intersect1d(common, key, assume_unique=True)
    assert common is not None
    if common.size == 0:
        raise ImportError_(where, f"join.key: the sources share no {join.key} value; check the key column")
    # Rows come in the first source's order (a log's row order is its time order).
    first = keys[next(iter(keys))]
    common_in_order = first[np.isin(first, common)]
    joined: dict[tuple[str, str], np.ndarray] = {}
    lost_rows: list[SourceLoss] = []
    for name, cols in tables.items():
        key = keys[name]
        sorter = np.argsort(key, kind="stable")
        rows = sorter[np.searchsorted(key, common_in_order, sorter=sorter)]
        lost_keys = key[~np.isin(key, common)]
        lost_rows.append(SourceLoss(name, len(key), int(lost_keys.size),
                                    float(lost_keys.min()) if lost_keys.size else None,
                                    float(lost_keys.max()) if lost_keys.size else None))
        for c, v in cols.items():
            joined[(name, c)] = v[rows]
    return joined, int(common_in_order.size), tuple(lost_rows)


# -----------------------------------------------------------------------------------------------------------
# Building the recording


def _format_unit(name: str, unit: str | None, joint_types: tuple[str, ...] | None, where: str,
                 key: str) -> tuple[float, str | None]:
    """(factor into the format's unit, unit to declare in the metadata or None for the format's default)."""
    if FREE_UNIT.match(name):
        return 1.0, unit  # free columns keep whatever unit the map declares
    if unit is None:
        return 1.0, None
    if unit not in UNIT_CONVERSIONS:
        raise ImportError_(where, f"{key}.unit: unknown unit {unit!r}; known: {', '.join(UNIT_CONVERSIONS)}")
    target, factor = UNIT_CONVERSIONS[unit]
    m = COLUMN_UNIT_GROUP.match(name)
    group = next(g for g in m.groups() if g) if m else None
    allowed = FORMAT_UNITS.get(group or "", ())
    if group in ("q", "qd", "qdd", "tau") and joint_types is not None:
        index = int(name.rsplit("_", 1)[1]) - 1
        if index < len(joint_types):
            allowed = (allowed[1],) if joint_types[index] == "prismatic" else (allowed[0],)
    if target not in allowed:
        raise ImportError_(where, f"{key}.unit: {unit!r} converts to {target!r} but {name} is in "
                                  f"{' or '.join(repr(a) for a in allowed)}")
    return factor, None


def _value(episode: TableEpisode, table_map: TableMap, spec: ColumnRef, where: str, key: str, factor: float = 1.0
           ) -> np.ndarray:
    ref = spec if isinstance(spec, str) else spec.from_
    raw = episode.columns[_split_ref(table_map, ref, where, key)]
    if isinstance(spec, str):
        return raw * factor if factor != 1.0 else raw.copy()
    return factor * (spec.scale * raw + spec.offset)


def _time(episode: TableEpisode, table_map: TableMap, where: str) -> tuple[np.ndarray, str]:
    """t [N] s from 0 at the first row, and a note for `source`."""
    tm = table_map.time
    assert tm is not None
    scale = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}
    if tm.tick is not None:
        assert tm.rate_hz is not None
        tick = episode.columns[_split_ref(table_map, tm.tick, where, "time.tick")]
        return (tick - tick[0]) / tm.rate_hz, f"t = ({tm.tick} - {_fmt(tick[0])}) / {tm.rate_hz:g} Hz"
    if tm.column is not None:
        col = episode.columns[_split_ref(table_map, tm.column, where, "time.column")]
        return (col - col[0]) * scale[tm.unit], f"t = {tm.column} ({tm.unit}) - {_fmt(col[0])} {tm.unit}"
    if tm.columns is not None:
        parts = [(episode.columns[_split_ref(table_map, ref, where, f"time.columns.{ref}")], scale[u])
                 for ref, u in tm.columns.items()]
        # Subtract each column's start first: an absolute stamp in seconds would lose the nanoseconds in float64.
        t = sum(((col - col[0]) * f for col, f in parts), start=np.zeros(episode.n_rows))
        start = " + ".join(f"{_fmt(col[0])} {u}" for (col, _), u in zip(parts, tm.columns.values(), strict=True))
        return t, f"t = {' + '.join(tm.columns)} from {start}"
    assert tm.rate_hz is not None
    return np.arange(episode.n_rows) / tm.rate_hz, f"t = row / {tm.rate_hz:g} Hz"


def episode_arrays(episode: TableEpisode, table_map: TableMap, *, joint_types: tuple[str, ...] | None = None,
                   where: str = "<map>") -> tuple[dict[str, np.ndarray], dict[str, str], list[str]]:
    """The recording columns of one episode (t, mapped columns, f_x..m_z), declared units and notes.

    Values are converted (scale, offset, unit) and the wrench sign applied; the wrench stays in the map's frame.
    A map without `time` gives no `t` (a table of static poses).
    """
    cols: dict[str, np.ndarray] = {}
    notes = []
    if table_map.time is not None:
        cols["t"], time_note = _time(episode, table_map, where)
        notes.append(time_note)
    units: dict[str, str] = {}
    mapped = []
    for name, spec in table_map.columns.items():
        unit = None if isinstance(spec, str) else spec.unit
        factor, declared = _format_unit(name, unit, joint_types, where, f"columns.{name}")
        cols[name] = _value(episode, table_map, spec, where, f"columns.{name}", factor)
        if declared is not None:
            units[name] = declared
        ref = spec if isinstance(spec, str) else spec.from_
        extra = "" if isinstance(spec, str) else "".join(
            ([f" x {spec.scale:g}"] if spec.scale != 1.0 else []) + ([f" + {spec.offset:g}"] if spec.offset else [])
            + ([f" ({spec.unit} -> {UNIT_CONVERSIONS[spec.unit][0]})"] if spec.unit and declared is None else []))
        mapped.append(f"{name} <- {ref}{extra}")
    notes.append("columns: " + ", ".join(mapped))
    wrench = table_map.wrench
    if wrench is not None:
        sign = 1.0 if wrench.sign == "on_robot" else -1.0
        parts = []
        for part, names, unit in (("force", WRENCH_NAMES[:3], "N"), ("moment", WRENCH_NAMES[3:], "N·m")):
            specs = getattr(wrench, part)
            for i, name in enumerate(names):
                if specs == "point_contact":
                    cols[name] = np.zeros(episode.n_rows)
                    continue
                spec = specs[i]
                factor = 1.0
                if not isinstance(spec, str) and spec.unit is not None:
                    if spec.unit not in UNIT_CONVERSIONS or UNIT_CONVERSIONS[spec.unit][0] != unit:
                        raise ImportError_(where, f"wrench.{part}.{i}.unit: {spec.unit!r} is not a unit of "
                                                  f"{'force' if unit == 'N' else 'moment'} convertible to {unit}")
                    factor = UNIT_CONVERSIONS[spec.unit][1]
                cols[name] = sign * _value(episode, table_map, spec, where, f"wrench.{part}.{i}", factor)
            refs = ("none at the contact point (point_contact)" if specs == "point_contact" else
                    ", ".join(s if isinstance(s, str) else s.from_ for s in specs))
            parts.append(f"{part} {refs}")
        what = ("the force on the robot" if wrench.sign == "on_robot"
                else "the force the robot exerts, negated to the force on the robot")
        notes.append(f"wrench in the {wrench.frame} frame, {what}: {'; '.join(parts)}")
    return cols, units, notes


def import_table(map_path: str | Path, robot: str, out: str | Path | None = None, *,
                 data_dir: str | Path | None = None) -> Recording:
    """Read the files a column map names into a validated `Recording` (and write it to `out`).

    `robot`: id or description path (its joint count and types check the q_/tau_ columns; its kinematics
    convert a wrench given outside the flange frame). `data_dir` replaces `${DATA}` at the start of the map's
    paths. Raises `ImportError_` naming the map key for a bad map, file or join, `RecordingError` for data the
    recording format refuses (a NaN, time that does not increase).
    """
    return table_recording(load_map(map_path), Path(map_path), robot, out, data_dir=data_dir)[0]


def table_recording(table_map: TableMap, map_path: Path, robot: str, out: str | Path | None = None, *,
                    data_dir: str | Path | None = None) -> tuple[Recording, list[TableEpisode]]:
    """`import_table` for a parsed map; also returns the joined episodes (their `losses` for a report)."""
    from service.recordings import concat
    from service.robots import get_robot

    where = str(map_path)
    if table_map.time is None:
        raise ImportError_(where, "time: missing; a recording needs a time column, a tick with rate_hz, or rate_hz")
    robot_model = get_robot(robot)
    frame = table_map.wrench.frame if table_map.wrench is not None else "flange"
    if frame not in WRENCH_FRAMES and not robot_model.model.existFrame(frame):
        names = [f.name for f in robot_model.model.frames if f.name != "universe"]
        raise ImportError_(where, f"wrench.frame: {frame!r} is neither one of {', '.join(WRENCH_FRAMES)} nor a "
                                  f"frame of robot {robot_model.id} ({', '.join(names)})")
    episodes = read_episodes(table_map, map_path.parent, Path(data_dir) if data_dir is not None else None,
                             where=where)
    recordings = []
    for k, episode in enumerate(episodes):
        cols, units, notes = episode_arrays(episode, table_map, joint_types=tuple(robot_model.joint_types),
                                            where=where)
        files = ", ".join(f"{name} {path}" for name, path in episode.paths.items())
        join = table_map.join.key if table_map.join is not None and len(episode.paths) > 1 else None
        losses = "; ".join(loss.describe() for loss in episode.losses)
        head = [f"table map {map_path}" + (f", episode {k} ({episode.name})" if table_map.episodes else ""),
                f"files: {files}"]
        if join is not None:
            head.append(f"inner join on {join}: {episode.n_rows} rows kept; {losses}")
        source = "; ".join(head + notes + ([table_map.description.strip()] if table_map.description else []))
        arrays: dict[str, Any] = {"extra": {}}
        grouped: dict[str, dict[int, np.ndarray]] = {}
        for name, values in cols.items():
            if name == "t":
                continue
            if name.startswith("x_"):
                arrays["extra"][name] = values
                continue
            group, _, index = name.rpartition("_")
            if name in WRENCH_NAMES or name.startswith(("g_", "load_com_", "ft_")) or name == "load_mass":
                continue
            grouped.setdefault(group, {})[int(index)] = values
        for group, by_index in grouped.items():
            top = max(by_index)
            missing = [i for i in range(1, top + 1) if i not in by_index]
            if missing:
                raise ImportError_(where, f"columns.{group}_{missing[0]}: missing; {group}_ columns must be "
                                          f"{group}_1..{group}_{top}")
            arrays[group] = np.column_stack([by_index[i] for i in range(1, top + 1)])
        fixed_groups: tuple[tuple[str, tuple[str, ...]], ...] = (
            ("gravity", ("g_x", "g_y", "g_z")), ("load_com", ("load_com_x", "load_com_y", "load_com_z")),
            ("ft", ("ft_fx", "ft_fy", "ft_fz", "ft_mx", "ft_my", "ft_mz")), ("wrench", WRENCH_NAMES))
        for group, members in fixed_groups:
            present = [n for n in members if n in cols]
            if present and len(present) != len(members):
                missing_name = next(n for n in members if n not in cols)
                raise ImportError_(where, f"columns.{missing_name}: missing; {', '.join(members)} go together")
            if present:
                arrays[group] = np.column_stack([cols[n] for n in members])
        if "load_mass" in cols:
            arrays["load_mass"] = cols["load_mass"]
        recordings.append(Recording.from_arrays(robot=robot, t=cols["t"], source=source, units=units, path=where,
                                                wrench_frame=frame, **arrays))
    rec = recordings[0] if len(recordings) == 1 else concat(recordings)
    if out is not None:
        save_recording(rec, out)
    return rec, episodes


__all__ = ["TableMap", "SourceSpec", "JoinSpec", "TimeSpec", "ColumnSpec", "WrenchSpec", "SourceLoss",
           "TableEpisode", "UNIT_CONVERSIONS", "load_map", "parse_map", "read_episodes", "episode_paths",
           "missing_files", "episode_arrays",
           "import_table", "table_recording"]
