"""The column map of `wrench import table` (YAML), validated by pydantic models that forbid unknown keys.

See service.importers.table for what the map does and docs/recordings.md ("Importing tables") for its keys.
Errors are `ImportError_` whose message starts with the key (`sources.pos.format: ...`).
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from service.errors import ImportError_

DATA_PLACEHOLDER = "${DATA}"

#: Named unit conversions: file unit -> (format unit, factor). A value in the file's unit times the factor is the
#: value in the format's unit. The format's own units convert with factor 1.
UNIT_CONVERSIONS: dict[str, tuple[str, float]] = {
    "rad": ("rad", 1.0), "deg": ("rad", math.pi / 180.0), "mrad": ("rad", 1e-3),
    "rad/s": ("rad/s", 1.0), "deg/s": ("rad/s", math.pi / 180.0), "rpm": ("rad/s", 2.0 * math.pi / 60.0),
    "rad/s^2": ("rad/s^2", 1.0), "deg/s^2": ("rad/s^2", math.pi / 180.0),
    "m": ("m", 1.0), "cm": ("m", 1e-2), "mm": ("m", 1e-3), "um": ("m", 1e-6),
    "m/s": ("m/s", 1.0), "mm/s": ("m/s", 1e-3), "m/s^2": ("m/s^2", 1.0), "mm/s^2": ("m/s^2", 1e-3),
    "N": ("N", 1.0), "kN": ("N", 1e3), "mN": ("N", 1e-3),
    "N·m": ("N·m", 1.0), "N*m": ("N·m", 1.0), "Nm": ("N·m", 1.0), "N·mm": ("N·m", 1e-3), "Nmm": ("N·m", 1e-3),
    "mNm": ("N·m", 1e-3), "kNm": ("N·m", 1e3),
    "A": ("A", 1.0), "mA": ("A", 1e-3),
    "kg": ("kg", 1.0), "g": ("kg", 1e-3),
    "s": ("s", 1.0), "ms": ("s", 1e-3), "us": ("s", 1e-6), "ns": ("s", 1e-9),
}
#: Format unit of each recording column whose unit is fixed (a prismatic joint's q etc. are checked by the loader).
FORMAT_UNITS = {"q": ("rad", "m"), "qd": ("rad/s", "m/s"), "qdd": ("rad/s^2", "m/s^2"), "tau": ("N·m", "N"),
                 "cur": ("A",), "g": ("m/s^2",), "load_mass": ("kg",), "load_com": ("m",),
                 "ft_f": ("N",), "ft_m": ("N·m",)}
COLUMN_UNIT_GROUP = re.compile(r"^(q|qd|qdd|tau|cur)_\d+$|^(g)_[xyz]$|^(load_mass)$|^(load_com)_[xyz]$|"
                                r"^(ft_f)[xyz]$|^(ft_m)[xyz]$")
FREE_UNIT = re.compile(r"^x_.+$|^tendon_(pos|tension)_\d+$")
_RECORDING_COLUMN = re.compile(r"^(q|qd|qdd|tau|cur|tendon_pos|tendon_tension)_[1-9]\d*$|^g_[xyz]$|^load_mass$|"
                               r"^load_com_[xyz]$|^ft_[fm][xyz]$|^x_.+$")
WRENCH_NAMES = ("f_x", "f_y", "f_z", "m_x", "m_y", "m_z")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)


class SourceSpec(_Strict):
    """One file: `whitespace` (columns separated by spaces or tabs), `csv`, or `parquet`."""

    path: str | None = Field(default=None, description="relative to the map file, or ${DATA}/...; absent: per "
                                                       "episode (see `episodes`)")
    format: Literal["whitespace", "csv", "parquet"]
    header: bool = Field(default=True, description="the first line names the columns (whitespace, csv)")
    names: list[str] | None = Field(default=None, description="column names of a headerless file, in order")
    delimiter: str = Field(default=",", min_length=1, max_length=1, description="csv only")

    @model_validator(mode="after")
    def _names_for_headerless(self) -> SourceSpec:
        if self.format == "parquet":
            if self.names is not None or not self.header:
                raise ValueError("a parquet file names its own columns: drop 'names' and 'header'")
        elif not self.header and not self.names:
            raise ValueError("a file without a header needs 'names' (one per column)")
        elif self.header and self.names is not None:
            raise ValueError("'names' is for files without a header (header: false)")
        if self.names is not None and len(set(self.names)) != len(self.names):
            dup = next(n for n in self.names if self.names.count(n) > 1)
            raise ValueError(f"column name {dup!r} appears twice in 'names'")
        return self


class JoinSpec(_Strict):
    """How the rows of several sources line up: on a `key` column every source has, or `row` (row number)."""

    key: str = Field(min_length=1)


class TimeSpec(_Strict):
    """Where `t` comes from: one of four kinds.

    `column` + `unit`; or `tick` + `rate_hz`; or `rate_hz` alone (the row number is the tick); or `columns`, a
    sum of columns with one unit each (seconds and nanoseconds split over two columns).
    """

    column: str | None = None
    unit: Literal["s", "ms", "us", "ns"] = "s"
    tick: str | None = None
    rate_hz: float | None = Field(default=None, gt=0.0)
    columns: dict[str, Literal["s", "ms", "us", "ns"]] | None = None

    @model_validator(mode="after")
    def _one_kind(self) -> TimeSpec:
        kinds = [self.column is not None, self.tick is not None, self.columns is not None]
        if sum(kinds) > 1:
            raise ValueError("give one of 'column' (with 'unit'), 'tick' (with 'rate_hz') or 'columns'")
        if self.tick is not None and self.rate_hz is None:
            raise ValueError("'tick' needs 'rate_hz' (ticks per second)")
        if (self.column is not None or self.columns is not None) and self.rate_hz is not None:
            raise ValueError("'rate_hz' goes with 'tick' or alone, not with a time column")
        if not any(kinds) and self.rate_hz is None:
            raise ValueError("give 'column' (with 'unit'), 'tick' with 'rate_hz', 'rate_hz' alone, or 'columns'")
        return self


class ColumnSpec(_Strict):
    """Recording value = unit_factor(unit) * (scale * raw + offset)."""

    from_: str = Field(alias="from", min_length=1, description="source.column (or column with one source)")
    scale: float = 1.0
    offset: float = 0.0
    unit: str | None = Field(default=None, description="the file's unit, converted to the format's (deg, mm...)")

    @field_validator("scale", "offset")
    @classmethod
    def _finite(cls, v: float) -> float:
        if not math.isfinite(v):
            raise ValueError("must be finite")
        return v


ColumnRef = str | ColumnSpec


class WrenchSpec(_Strict):
    """The ground-truth wrench: force and moment columns (x, y, z), their frame and what force they are.

    `frame`: flange, tool, base, world or a frame (link) of the robot's model. `sign`: `on_robot` (the force the
    environment exerts on the robot, the format's convention) or `by_robot` (the force the robot exerts on its
    environment: negated). `moment`: three columns, or `point_contact` (a point force at the frame's origin:
    no moment there).
    """

    frame: str = Field(min_length=1)
    sign: Literal["on_robot", "by_robot"]
    force: list[ColumnRef] = Field(min_length=3, max_length=3, description="x, y, z (N)")
    moment: list[ColumnRef] | Literal["point_contact"] = Field(description="x, y, z (N·m), or point_contact")

    @field_validator("moment")
    @classmethod
    def _three_moments(cls, v: list[ColumnRef] | str) -> list[ColumnRef] | str:
        if isinstance(v, list) and len(v) != 3:
            raise ValueError(f"give three moment columns (x, y, z) or point_contact, got {len(v)}")
        return v


class TableMap(_Strict):
    """A column map (YAML); see the module docstring and docs/recordings.md."""

    description: str = ""
    sources: dict[str, SourceSpec] = Field(min_length=1)
    join: JoinSpec | None = None
    time: TimeSpec | None = Field(default=None, description="needed for a recording; a table of static poses "
                                                             "read with read_episodes may have none")
    columns: dict[str, ColumnRef] = Field(min_length=1)
    wrench: WrenchSpec | None = None
    episodes: list[dict[str, str]] | None = Field(default=None, min_length=1,
                                                  description="one entry per episode: source -> path")

    @field_validator("columns")
    @classmethod
    def _recording_columns(cls, cols: dict[str, ColumnRef]) -> dict[str, ColumnRef]:
        for name in cols:
            if name in ("t", "episode"):
                raise ValueError(f"{name!r}: time comes from the 'time' section and episodes from 'episodes'")
            if name in WRENCH_NAMES:
                raise ValueError(f"{name!r}: the ground-truth wrench goes in the 'wrench' section, with its frame")
            if not _RECORDING_COLUMN.match(name):
                raise ValueError(f"{name!r} is not a recording column (q_i, qd_i, qdd_i, tau_i, cur_i, g_x/y/z, "
                                 "load_mass, load_com_x/y/z, ft_fx..ft_mz, tendon_pos_k, tendon_tension_k, or "
                                 "x_* for a free column)")
        return cols

    @model_validator(mode="after")
    def _sources_consistent(self) -> TableMap:
        if len(self.sources) > 1 and self.join is None:
            raise ValueError("join: several sources need it (key: a column every source has, or row)")
        if self.episodes is None:
            missing = [name for name, src in self.sources.items() if src.path is None]
            if missing:
                raise ValueError(f"sources.{missing[0]}.path is missing (or give 'episodes')")
        else:
            for k, entry in enumerate(self.episodes):
                unknown = sorted(set(entry) - set(self.sources))
                if unknown:
                    raise ValueError(f"episodes.{k}: {unknown[0]!r} is not a source ({', '.join(self.sources)})")
                lacking = [n for n, src in self.sources.items() if src.path is None and n not in entry]
                if lacking:
                    raise ValueError(f"episodes.{k}: no path for source {lacking[0]!r}")
        return self


# -----------------------------------------------------------------------------------------------------------
# Reading a map


def load_map(path: str | Path) -> TableMap:
    """Read and validate a column map; `ImportError_` names the key and the problem."""
    path = Path(path)
    where = str(path)
    try:
        raw = yaml.safe_load(path.read_text())
    except OSError as err:
        raise ImportError_(where, f"cannot read the column map: {err}") from None
    except yaml.YAMLError as err:
        raise ImportError_(where, f"the column map is not valid YAML: {err}") from None
    return parse_map(raw, where)


def parse_map(raw: Any, where: str = "<map>") -> TableMap:
    """Validate a column map given as a mapping (e.g. parsed YAML)."""
    if not isinstance(raw, dict):
        raise ImportError_(where, "the column map must be a mapping with sources, time and columns")
    if isinstance(raw.get("join"), dict) and True in raw["join"]:
        raise ImportError_(where, "join: YAML reads the word 'on' as true; write join: {key: COLUMN}")
    try:
        return TableMap.model_validate(raw)
    except ValidationError as exc:
        problems = []
        for e in exc.errors():
            loc = ".".join(str(p) for p in e["loc"] if not str(p).startswith("function-after"))
            loc = re.sub(r"\.(str|ColumnSpec|list\[.*?\]|literal\[.*?\])(?=\.|$)", "", loc)
            msg = e["msg"].removeprefix("Value error, ")
            problems.append(f"{loc}: {msg}" if loc else msg)
        raise ImportError_(where, "; ".join(dict.fromkeys(problems))) from None
