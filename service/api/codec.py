"""Wire decoding and encoding without pydantic: orjson / msgpack, then numpy checks of lengths and finiteness.

Requests and samples carry the recording format's names: `q`, `qd`, `qdd`, `tau` or `cur` (joint vectors), `g`
(gravity, base frame, m/s²), `load_mass` (kg), `load_com` (m, flange frame), `fap` (force application point, m,
flange frame), `t` (s). A joint vector is `[n]` for one sample or `[N, n]` for a batch; `g`, `load_com` and `fap`
are `[3]` (the same for every sample) or `[N, 3]`; `load_mass` a number or `[N]`.

Strict JSON cannot carry NaN or Infinity. Python's `json.dumps` writes them as the bare tokens `NaN` and
`Infinity` anyway, so a body orjson refuses is parsed again with Python's json: a body that only failed because
of those tokens is then refused with the field that holds them (NonFiniteInput), not as 'invalid JSON'.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import msgpack
import numpy as np
import orjson

from service.api.errors import (
    BatchTooLarge,
    InvalidField,
    InvalidJson,
    JointOutOfLimits,
    NestingTooDeep,
    StringTooLong,
    TooManyKeys,
)
from service.api.validate import (
    Bound,
    ChannelBounds,
    check_list_types,
    check_magnitude,
    check_scalar_type,
    check_vector,
)
from service.errors import JointCountMismatch, NonFiniteInput, ShapeError, short
from service.estimators.base import FLAG_NAMES, FLAG_NEAR_SINGULAR, JointInputs, WrenchEstimate
from service.estimators.contact import ContactAnswer, ContactSpec
from service.physics.core import STANDARD_GRAVITY
from service.robots.robot import Robot

# API-level flag bits, above the estimators' FLAG_* bits.
FLAG_JOINT_LIMIT = 1 << 8  # a joint position lies outside the robot's limits (joint_limit_policy=flag)
FLAG_STALE_MODEL = 1 << 9  # the answer comes from a version that is no longer the robot's active one
ALL_FLAG_NAMES: dict[int, str] = {**FLAG_NAMES, FLAG_JOINT_LIMIT: "joint_limit", FLAG_STALE_MODEL: "stale_model"}

JOINT_FIELDS = ("q", "qd", "qdd", "tau", "cur")
VECTOR3_FIELDS = ("g", "load_com", "fap")
#: Sensor channels that are not joint vectors: the wrist F/T reading [6] and the tendons [K] of a continuum robot.
SENSOR_FIELDS = ("ft", "tendon_pos", "tendon_tension")
REQUEST_FIELDS = frozenset({*JOINT_FIELDS, *VECTOR3_FIELDS, *SENSOR_FIELDS, "load_mass", "t", "version", "contact"})
ORJSON_NUMPY = orjson.OPT_SERIALIZE_NUMPY

_flag_cache: dict[int, list[str]] = {}


def flag_names(bits: int) -> list[str]:
    """Names of the set bits of a flag mask (cached: the same list object for the same mask; do not mutate)."""
    names = _flag_cache.get(bits)
    if names is None:
        names = [name for bit, name in ALL_FLAG_NAMES.items() if bits & bit]
        if len(_flag_cache) < 4096:
            _flag_cache[bits] = names
    return names


# --- bodies ---------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ParseLimits:
    """Caps on a decoded body or frame, applied while or right after decoding (settings max_json_depth, ...).

    `max_depth`: nesting of arrays and objects (a batch is 2 deep inside the body object: 3); `max_string_chars`:
    every key and string value; `max_keys`: keys of any one object; `max_items`: elements of any one MessagePack
    array (JSON arrays are bounded by the body size and by max_batch).
    """

    max_depth: int = 16
    max_string_chars: int = 256
    max_keys: int = 64
    max_items: int = 2_000_000


_parse_limits = ParseLimits()
#: Every byte except the four brackets: deleted to measure nesting at C speed (bytes.translate).
_NOT_BRACKETS = bytes(b for b in range(256) if b not in b"[]{}")


def configure_parsing(limits: ParseLimits) -> None:
    """Set the caps every loads_json / loads_msgpack of this process applies (ServiceState does, from settings)."""
    global _parse_limits
    _parse_limits = limits


def _json_depth(data: bytes) -> int:
    """Deepest bracket nesting of a JSON text (brackets inside strings count too: an over-estimate only)."""
    brackets = data.translate(None, _NOT_BRACKETS)
    if not brackets:
        return 0
    arr = np.frombuffer(brackets, dtype=np.uint8)
    step = np.where((arr == 91) | (arr == 123), 1, -1).astype(np.int32)
    return int(np.cumsum(step).max())


def _check_decoded(obj: Any, limits: ParseLimits) -> Any:
    """The caps of `_walk_decoded`, with a fast path for a streamed sample.

    A sample is one flat object of numbers, short strings and flat lists of numbers: nothing to walk.
    """
    if type(obj) is dict and len(obj) <= limits.max_keys:
        max_s = limits.max_string_chars
        for key, value in obj.items():
            t = type(value)
            if (t is list and value and type(value[0]) in (list, dict, str)) or t is dict or (
                    t is str and len(value) > max_s) or (type(key) is str and len(key) > max_s):
                return _walk_decoded(obj, limits)
        return obj
    return _walk_decoded(obj, limits)


def _walk_decoded(obj: Any, limits: ParseLimits) -> Any:
    """Depth, key count and string length of a decoded body, walked without recursion.

    Numeric arrays are not walked element by element: a list is followed through its first elements only (the
    validators refuse any other element that is not a number), so the cost is O(keys + depth), not O(samples).
    """
    stack: list[tuple[Any, int]] = [(obj, 1)]
    max_s = limits.max_string_chars
    while stack:
        node, depth = stack.pop()
        if depth > limits.max_depth:
            raise NestingTooDeep(limits.max_depth)
        if type(node) is dict:
            if len(node) > limits.max_keys:
                raise TooManyKeys(len(node), limits.max_keys)
            for key, value in node.items():
                if type(key) is str and len(key) > max_s:
                    raise StringTooLong("a key", len(key), max_s)
                if type(value) is str:
                    if len(value) > max_s:
                        raise StringTooLong(short(key) if type(key) is str else "a value", len(value), max_s)
                elif type(value) in (dict, list):
                    stack.append((value, depth + 1))
        elif type(node) is list and node:
            head = node[:8]
            stack.extend((v, depth + 1) for v in head if type(v) in (dict, list))
            for v in node[:limits.max_keys + 1] if type(node[0]) is str else ():
                if type(v) is str and len(v) > max_s:
                    raise StringTooLong("a list item", len(v), max_s)
    return obj


def loads_json(data: bytes | str) -> Any:
    """Parse JSON with orjson; a body that is only invalid for NaN/Infinity tokens parses (checked later).

    Bounded: orjson stops at 1024 levels by itself; the Python fallback runs only after the nesting is measured
    (ParseLimits.max_depth), so no body can exhaust the interpreter's stack; every decoded body is then checked
    against the other caps.
    """
    limits = _parse_limits
    try:
        obj = orjson.loads(data)
    except orjson.JSONDecodeError:
        raw = data.encode("utf-8", "surrogatepass") if isinstance(data, str) else bytes(data)
        if raw.count(b"[") + raw.count(b"{") > limits.max_depth and _json_depth(raw) > limits.max_depth:
            raise NestingTooDeep(limits.max_depth) from None
        try:
            obj = json.loads(data)
        except RecursionError:  # pragma: no cover - prevented by the depth check above
            raise NestingTooDeep(limits.max_depth) from None
        except (ValueError, TypeError) as exc:  # Python's wording: stable across orjson versions
            raise InvalidJson(str(exc)[:160]) from None
    return _check_decoded(obj, limits)


def loads_msgpack(data: bytes) -> Any:
    limits = _parse_limits
    try:
        obj = msgpack.unpackb(data, raw=False, strict_map_key=True, max_str_len=4 * limits.max_string_chars,
                              max_map_len=limits.max_keys, max_array_len=limits.max_items,
                              max_bin_len=4 * limits.max_string_chars, max_ext_len=0)
    except msgpack.exceptions.StackError:
        raise NestingTooDeep(limits.max_depth) from None
    except ValueError as exc:
        text = str(exc)
        if "exceeds max_" in text:
            raise InvalidJson(f"not valid MessagePack within the limits: {text[:120]} (max_string_chars "
                              f"{limits.max_string_chars}, max_keys {limits.max_keys}, max_items "
                              f"{limits.max_items})") from None
        raise InvalidJson(f"not valid MessagePack: {text[:120]}") from None
    except Exception as exc:  # msgpack raises several unrelated types for malformed data
        raise InvalidJson(f"not valid MessagePack: {str(exc)[:120]}") from None
    return _check_decoded(obj, limits)


def dumps_json(obj: Any) -> bytes:
    return orjson.dumps(obj, option=ORJSON_NUMPY)


def dumps_msgpack(obj: Any) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


# --- arrays ---------------------------------------------------------------------------------------------------------
def _numbers(value: Any, what: str) -> np.ndarray:
    """A nested list of numbers as float64; strings, nulls, booleans, big integers, ragged rows refused by name.

    The element checks are service.api.validate's, the same the streams apply to one sample.
    """
    if isinstance(value, np.ndarray):  # gRPC: already doubles
        return value.astype(np.float64, copy=False)
    if isinstance(value, str | bytes | Mapping):
        raise InvalidField(what, f"expected numbers, got {type(value).__name__}")
    if type(value) is list:
        check_list_types(value, what)
    else:
        check_scalar_type(value, what)
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (ValueError, TypeError):
        raise InvalidField(what, "rows of different lengths") from None
    return arr


def _check_finite(arr: np.ndarray, what: str, bound: Bound | None = None) -> None:
    if not np.isfinite(arr).all():
        bad = ~np.isfinite(arr)
        index = int(np.argmax(bad.reshape(bad.shape[0], -1).any(axis=1))) if arr.ndim > 1 else None
        raise NonFiniteInput(what, index)
    if bound is not None:
        check_magnitude(arr, what, bound)


def joint_batch(value: Any, dof: int, what: str, bound: Bound | None = None) -> tuple[np.ndarray, bool]:
    """([N, dof] float64, whether the input was one sample) with the length and finiteness checked."""
    arr = _numbers(value, what)
    single = arr.ndim == 1
    if single:  # one sample: its errors name no sample index (the same text as a stream's)
        if arr.shape[0] != dof:
            raise JointCountMismatch(what, dof, arr.shape[0])
        _check_finite(arr, what, bound)
        return arr[None, :], True
    if arr.ndim != 2:
        raise ShapeError(what, f"[{dof}] or [N, {dof}]", arr.shape)
    if arr.shape[1] != dof:
        raise JointCountMismatch(what, dof, arr.shape[1])
    if arr.shape[0] == 0:
        raise ShapeError(what, f"[N, {dof}] with N >= 1", arr.shape)
    _check_finite(arr, what, bound)
    return arr, single


def vector_batch(value: Any, n: int, width: int, what: str, bound: Bound | None = None) -> np.ndarray:
    """[width] broadcast to [n, width], or [n, width]; finite values within `bound` only."""
    arr = _numbers(value, what)
    if arr.ndim == 1:
        if arr.shape[0] != width:
            raise ShapeError(what, f"[{width}] or [N, {width}]", arr.shape)
        _check_finite(arr, what, bound)
        return np.broadcast_to(arr, (n, width))
    if arr.shape != (n, width):
        raise ShapeError(what, f"[{width}] or [{n}, {width}]", arr.shape)
    _check_finite(arr, what, bound)
    return arr


def scalar_batch(value: Any, n: int, what: str, minimum: float | None = None,
                 bound: Bound | None = None) -> np.ndarray:
    arr = _numbers(value, what)
    if arr.ndim == 0:
        _check_finite(arr[None], what, None)
        if bound is not None:
            check_magnitude(arr, what, bound)
        arr = np.full(n, float(arr))
    elif arr.shape != (n,):
        raise ShapeError(what, f"a number or [{n}]", arr.shape)
    _check_finite(arr, what, bound)
    if minimum is not None and np.any(arr < minimum):
        raise InvalidField(what, f"must be >= {minimum:g}")
    return arr


@dataclass(frozen=True)
class RobotLimits:
    """What the wire checks need of a robot, computed once: joint count, names, limits (± 1e-9), bounds.

    `bounds`: the magnitude bound of every channel (service.api.validate.ChannelBounds).
    """

    dof: int
    lower: np.ndarray
    upper: np.ndarray
    joint_names: tuple[str, ...]
    bounds: ChannelBounds | None = None

    @staticmethod
    def of(robot: Robot) -> RobotLimits:
        return RobotLimits(robot.dof, robot.lower - 1e-9, robot.upper + 1e-9, robot.joint_names,
                           ChannelBounds.of(robot))

    def bound(self, channel: str) -> Bound | None:
        return None if self.bounds is None else self.bounds.bounds.get(channel)

    def outside(self, q: np.ndarray) -> np.ndarray:
        """Boolean mask [N] of samples with a joint outside its limits."""
        return np.asarray(((q < self.lower) | (q > self.upper)).any(axis=1))

    def refuse(self, q: np.ndarray, mask: np.ndarray, single: bool = False) -> JointOutOfLimits:
        """The error of the first sample of `mask` (`single`: one sample, whose message names no index)."""
        i = int(np.argmax(mask))
        row = q[i]
        j = int(np.argmax((row < self.lower) | (row > self.upper)))
        return JointOutOfLimits(self.joint_names[j], j, float(row[j]), float(self.lower[j] + 1e-9),
                                float(self.upper[j] - 1e-9), None if single else i)


@dataclass(frozen=True)
class ChannelSpec:
    """What a bundle's estimator reads from each sample, for the wire checks.

    `required`: channels every sample must carry; `one_of`: at least one of these must be there (the measured
    joint effort: tau or cur); `widths`: the length of each sensor channel's vector (ft 6, tendon_* the robot's
    tendon count); `min_widths`: where only a least length is known (the estimator's highest feature column + 1).
    `needs_q`: whether q is read at all (a continuum robot's sequence model reads only its tendons: a sample may
    then leave q out, and the estimator gets zeros in its place, which it never reads).
    """

    required: tuple[str, ...]
    one_of: tuple[str, ...]
    widths: Mapping[str, int]
    min_widths: Mapping[str, int]
    needs_q: bool

    @property
    def default_channels(self) -> list[str]:
        """A session's channels when its hello names none."""
        return list(dict.fromkeys([*self.required, *self.one_of[:1]]))

    def describe(self) -> str:
        parts = list(self.required)
        if self.one_of:
            parts.append(" or ".join(self.one_of))
        return ", ".join(parts)

    def check_width(self, name: str, width: int) -> None:
        """Refuse a sensor vector of the wrong length, naming the length this bundle needs."""
        want = self.widths.get(name)
        if want is not None and width != want:
            raise ShapeError(name, f"[{want}] or [N, {want}]", (width,))
        least = self.min_widths.get(name)
        if want is None and least is not None and width < least:
            raise ShapeError(name, f"[>= {least}] (the model reads column {least})", (width,))


DEFAULT_SPEC = ChannelSpec(required=("q",), one_of=("tau", "cur"), widths={"ft": 6}, min_widths={}, needs_q=True)


def channel_spec(bundle: Any) -> ChannelSpec:
    """The channels the estimator of `bundle` (a LoadedBundle) reads, by estimator kind.

    sequence: the channels of its features (`estimator.input_channels`); tool-gravity: q and the F/T reading;
    every other kind: q and tau or cur. Tendon widths come from the robot (`n_tendons`), else from the bundle's
    valid_ranges, else only the least width the features need.
    """
    est = bundle.estimator
    robot = bundle.robot
    kind = bundle.manifest.kind
    widths: dict[str, int] = {"ft": 6}
    n_tendons = int(getattr(robot, "n_tendons", 0) or 0)
    for ch in ("tendon_pos", "tendon_tension"):
        ranges = bundle.manifest.valid_ranges.get(ch)
        if n_tendons > 0:
            widths[ch] = n_tendons
        elif ranges and len(ranges) % 2 == 0:
            widths[ch] = len(ranges) // 2
    channels = getattr(est, "input_channels", None)
    if channels is not None:
        min_widths = {ch: int(est.channel_width(ch)) for ch in channels if ch != "q"}
        return ChannelSpec(required=tuple(channels), one_of=(), widths=widths, min_widths=min_widths,
                           needs_q="q" in channels)
    if kind == "tool-gravity":
        return ChannelSpec(required=("q", "ft"), one_of=(), widths=widths, min_widths={}, needs_q=True)
    return ChannelSpec(required=("q",), one_of=("tau", "cur"), widths=widths, min_widths={}, needs_q=True)


def sensor_batch(value: Any, n: int | None, what: str, spec: ChannelSpec, bound: Bound | None = None) -> np.ndarray:
    """A sensor channel ([k] for one sample or [N, k]) as [N, k], its length checked against `spec`.

    `n` None: the channel fixes the number of samples (a request without q); else a [k] vector is broadcast to
    the n samples (one F/T reading for the whole batch) only for ft, and tendons must give one row per sample.
    """
    arr = _numbers(value, what)
    if arr.ndim == 1:
        spec.check_width(what, arr.shape[0])
        if n is not None and n != 1 and what != "ft":
            raise ShapeError(what, f"[{n}, {arr.shape[0]}] (one row per sample)", arr.shape)
        _check_finite(arr, what, bound)
        return np.broadcast_to(arr, (n or 1, arr.shape[0]))
    if arr.ndim != 2 or arr.shape[0] == 0:
        raise ShapeError(what, "[k] or [N, k]", arr.shape)
    spec.check_width(what, arr.shape[1])
    if n is not None and arr.shape[0] != n:
        raise ShapeError(what, f"[{n}, {arr.shape[1]}] (as many samples as q)", arr.shape)
    _check_finite(arr, what, bound)
    return arr


@dataclass(frozen=True)
class ParsedRequest:
    inputs: JointInputs
    single: bool
    version: str | None
    limit_flags: np.ndarray  # [N] FLAG_JOINT_LIMIT where a joint is outside its limits (policy flag)


def parse_request(body: Any, limits: RobotLimits, policy: str, max_batch: int,
                  spec: ChannelSpec | None = None) -> ParsedRequest:
    """One sample or a batch from a decoded JSON/msgpack object -> validated JointInputs.

    `spec` (`channel_spec(bundle)`) says which channels the bundle's estimator needs and their lengths; without
    one, the request needs q and tau, cur or ft (the rigid-arm estimators).
    """
    if not isinstance(body, dict):
        raise InvalidField("body", f"expected an object with q, tau or cur, ...; got {type(body).__name__}")
    unknown = body.keys() - REQUEST_FIELDS
    if unknown:
        raise InvalidField(sorted(unknown)[0], f"unknown field; known: {', '.join(sorted(REQUEST_FIELDS))}")
    legacy = spec is None
    spec = spec or DEFAULT_SPEC
    for name in spec.required:
        if body.get(name) is None:
            if name == "q":
                raise InvalidField("q", "required: joint positions [n] or [N, n]")
            raise InvalidField(name, f"required by this model: {spec.describe()} ([k] or [N, k] per channel)")
    version = body.get("version")
    if version is not None and not isinstance(version, str):
        raise InvalidField("version", "expected a string")
    dof = limits.dof
    sensors: dict[str, np.ndarray | None] = dict.fromkeys(SENSOR_FIELDS)
    if body.get("q") is not None:
        q, single = joint_batch(body["q"], dof, "q", limits.bound("q"))
        n = q.shape[0]
    else:  # a model that does not read q (spec.needs_q false): the samples are counted by its first channel
        first = spec.required[0]
        arr = sensor_batch(body[first], None, first, spec, limits.bound(first))
        sensors[first] = arr
        n = arr.shape[0]
        single = _numbers(body[first], first).ndim == 1
        q = np.zeros((n, dof))
    if n > max_batch:
        raise BatchTooLarge(n, max_batch)
    joints: dict[str, np.ndarray | None] = {}
    for name in ("qd", "qdd", "tau", "cur"):
        value = body.get(name)
        if value is None:
            joints[name] = None
            continue
        arr, _ = joint_batch(value, dof, name, limits.bound(name))
        if arr.shape[0] != n:
            raise ShapeError(name, f"[{n}, {dof}] (as many samples as q)", arr.shape)
        joints[name] = arr
    for name in SENSOR_FIELDS:
        if sensors[name] is None and body.get(name) is not None:
            sensors[name] = sensor_batch(body[name], n, name, spec, limits.bound(name))
    ft = sensors["ft"]
    if legacy or spec.one_of:
        if joints["tau"] is None and joints["cur"] is None and ft is None:
            raise InvalidField("tau", "required: joint torques tau (or motor currents cur, or the F/T reading ft) "
                                      "[n] or [N, n]")
    tau = joints["tau"]  # estimators turn cur into torque themselves (JointInputs.joint_torque)
    g = body.get("g")
    gravity = (np.broadcast_to(STANDARD_GRAVITY, (n, 3)) if g is None
               else vector_batch(g, n, 3, "g", limits.bound("g")))
    lm = body.get("load_mass")
    load_mass = None if lm is None else scalar_batch(lm, n, "load_mass", minimum=0.0, bound=limits.bound("load_mass"))
    lc = body.get("load_com")
    load_com = None if lc is None else vector_batch(lc, n, 3, "load_com", limits.bound("load_com"))
    fp = body.get("fap")
    fap = None if fp is None else vector_batch(fp, n, 3, "fap", limits.bound("fap"))
    tt = body.get("t")
    t = None if tt is None else scalar_batch(tt, n, "t", bound=limits.bound("t"))
    outside = limits.outside(q) if body.get("q") is not None else np.zeros(n, dtype=bool)
    if outside.any() and policy == "refuse":
        raise limits.refuse(q, outside, single)
    inputs = JointInputs(q=q, qd=joints["qd"], qdd=joints["qdd"], tau=tau, cur=joints["cur"], gravity=gravity,
                         load_mass=load_mass, load_com=load_com, fap=fap, t=t, ft=ft,
                         tendon_pos=sensors["tendon_pos"], tendon_tension=sensors["tendon_tension"])
    return ParsedRequest(inputs, single, version, np.where(outside, FLAG_JOINT_LIMIT, 0).astype(np.int64))


# --- answers --------------------------------------------------------------------------------------------------------
def condition_numbers(est: WrenchEstimate) -> np.ndarray | None:
    """sigma_max / sigma_min of J^T per sample (inf where a direction is unobservable, written as null)."""
    s = est.singular_values
    if s is None:
        return None
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(s[:, -1] > 0, s[:, 0] / s[:, -1], np.inf)


def weak_directions(est: WrenchEstimate, ratio: float) -> list[list[list[float]]] | None:
    """Per sample, the unit wrench directions (flange axes) whose singular value is below ratio · the largest."""
    s, U = est.singular_values, est.weak_directions
    if s is None or U is None:
        return None
    rel = s / np.maximum(s[:, :1], 1e-300)
    out: list[list[list[float]]] = []
    for i in range(s.shape[0]):
        cols = np.nonzero(rel[i] < ratio)[0]
        out.append(U[i][:, cols].T.tolist() if cols.size else [])
    return out


def request_contact(bundle: Any, value: Any) -> ContactSpec | None:
    """The contact model of a request or hello: `value` over the bundle's default; None for a model without one."""
    stage = getattr(bundle, "contact", None)
    if stage is None:
        if value is not None:
            raise InvalidField("contact", f"the {bundle.manifest.kind} model of {bundle.robot_id} answers in its own "
                                          "frame only; leave contact out")
        return None
    return ContactSpec.parse(value, stage.default)


def contact_flags(flags: np.ndarray, contact: ContactAnswer | None) -> np.ndarray:
    """The answer's flags with near_singular decided by the contact model's noise gain (N per N·m)."""
    if contact is None:
        return flags
    return (flags & ~FLAG_NEAR_SINGULAR) | np.where(contact.near_singular, FLAG_NEAR_SINGULAR, 0)


def out_of_range_channels(est: WrenchEstimate, i: int) -> list[str] | None:
    """Names of the input channels of sample i outside the model's training envelope (None: no envelope)."""
    mask = est.out_of_range
    if mask is None:
        return None
    return [c for c, bad in zip(est.input_channels, mask[i], strict=False) if bad]


def contact_sample(contact: ContactAnswer, i: int) -> dict[str, Any]:
    """The contact part of one sample's answer: the components under a name that carries the frame."""
    values = contact.row_values(i)
    out: dict[str, Any] = {contact.spec.field_name: values, "observability": contact.observability(i)}
    if contact.spec.model == "wrench":
        out["wrench"] = values
    return out


def estimate_answer(est: WrenchEstimate, flags: np.ndarray, *, robot: str, version: str, kind: str, single: bool,
                    weak_ratio: float, contact: ContactAnswer | None = None) -> dict[str, Any]:
    """The HTTP answer: arrays stay numpy (orjson writes them); one sample drops the batch axis.

    With a contact answer, the components are under its field name (wrench_flange, force_base, tau_ext; the
    `wrench` key too for a wrench), null where the joints cannot observe them, with the observability report.
    """
    cond = condition_numbers(est)
    weak = weak_directions(est, weak_ratio)
    flags = contact_flags(flags, contact)
    names = [flag_names(int(b)) for b in flags]
    pick = (lambda a: None if a is None else a[0]) if single else (lambda a: a)
    answer: dict[str, Any] = {
        "robot": robot, "version": version, "kind": kind, "frame": est.frame, "n_samples": est.n_samples,
        "axes": ["f_x", "f_y", "f_z", "m_x", "m_y", "m_z"],
        "wrench": pick(est.wrench), "sigma": pick(est.sigma),
        "condition_number": pick(cond), "flags": pick(names),
        "singular_values": pick(est.singular_values), "weak_directions": pick(weak),
        "tau_ext": pick(est.tau_ext),
    }
    n = est.n_samples
    if est.dynamics_ignored is not None:
        answer["dynamics_ignored_nm"] = pick(est.dynamics_ignored)
    if est.out_of_range is not None:
        rows = [out_of_range_channels(est, i) for i in range(n)]
        answer["out_of_range_channels"] = rows[0] if single else rows
    if contact is not None:
        spec = contact.spec
        rows_c = [contact_sample(contact, i) for i in range(n)]
        answer["contact"] = spec.to_dict()
        answer["frame"] = spec.axes
        answer["components"] = list(contact.components)
        if spec.model != "wrench":
            del answer["wrench"]
            if spec.model != "joint_torque":
                answer["sigma"] = None
        else:
            answer["sigma"] = pick(contact.sigma)
        for key in rows_c[0]:
            answer[key] = rows_c[0][key] if single else [r[key] for r in rows_c]
    return answer


def finite_list(values: Any, n: int, what: str, bound: Bound | None = None) -> list[float]:
    """A sample's vector as given (a list of n numbers), checked cheaply: types, length, finiteness, magnitude.

    The checks of service.api.validate.check_vector, with the joint-count error of the HTTP path.
    """
    return check_vector(values, n, what, bound, joint_count=n != 3)
