"""The checks every transport applies to a sample's numbers, and to an answer before it leaves the service.

HTTP (JSON and MessagePack bodies), the WebSocket stream and gRPC (unary and stream, whose protobuf messages are
turned into the same dicts) all pass each channel through these functions, so one bad value gets the same error
class, reason and message whichever way it came in. In order:

1. types: numbers only. Booleans are refused everywhere (JSON `true` is not 1.0); integers must fit in a signed
   64-bit integer (a bigger one is a client bug, not a joint value); strings, nulls, objects and nested lists
   where a number belongs are refused.
2. length: the robot's joint count, 3 for vectors, the bundle's width for sensor channels (codec.ChannelSpec).
3. finiteness: NaN and ±Inf are refused (`non_finite_input`).
4. magnitude (`value_out_of_range`): every component must satisfy |x| <= its channel's bound. The bounds come
   from the robot (ChannelBounds.of) with a factor of BOUND_FACTOR = 10 over the rating, so a real reading, even
   a saturated or badly scaled one, passes, and only values no robot of that kind can produce are refused:

   | channel          | bound per component                                                              |
   |------------------|----------------------------------------------------------------------------------|
   | q                | max(|lower|, |upper|) + 2π rad (revolute) or + 1 m (prismatic); 1e4 for an      |
   |                  | unlimited joint                                                                  |
   | qd               | 10 × the joint's velocity limit (1e3 rad/s where the model has none)             |
   | qdd              | 1e3 s⁻¹ × the joint's velocity limit (10× the limit reached in 10 ms)           |
   | tau              | 10 × max(effort limit, torque-sensor range) N·m (1e5 without either)             |
   | cur              | 10 × the current range A, else 10 × effort / (K_T·gear), else 1e4 A              |
   | g                | 10 × standard gravity per component, m/s²                                        |
   | load_mass        | 10 × max(payload rating, 1 kg)                                                   |
   | load_com, fap    | 10 m (flange frame)                                                              |
   | ft               | 1e5 N for forces, 1e4 N·m for moments                                            |
   | tendon_*         | 1e6 (model units)                                                                |
   | t                | 1e10 s (Unix time fits)                                                          |

   Joint limits proper are not a magnitude check: a q inside the bound but outside the joint's limits follows
   `joint_limit_policy` (flag the answer `joint_limit`, or refuse it with `joint_out_of_limits`).

A finite 1e308 is therefore refused alike on every transport (by its bound), never half-accepted.

Answers (check_estimate): a non-finite wrench, tau_ext or sigma is `non_finite_result` (422, the channel named)
instead of a success; in a contact answer NaN is legitimate only where the component is unobservable (written
as null there).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass
from itertools import chain
from typing import Any

import numpy as np

from service.api.errors import InvalidField
from service.errors import JointCountMismatch, NonFiniteInput, ShapeError, WrenchError

INT64_MIN, INT64_MAX = -(1 << 63), (1 << 63) - 1
_FLOATS = frozenset({float})
BOUND_FACTOR = 10.0
STANDARD_G = 9.80665
_NOT_NUMBERS = "expected numbers (no strings, nulls or booleans)"
_BOOLEAN = "expected numbers, got a boolean (true/false is not a number here)"
_BIG_INT = "integer outside the signed 64-bit range; send the value as a float"


class ValueOutOfRange(WrenchError):
    """A finite value no robot of this kind can produce: beyond its channel's bound (see the module doc)."""

    def __init__(self, what: str, component: int | None, value: float, bound: float, unit: str,
                 sample: int | None = None):
        self.what = what
        self.component = component
        where = f" (first at sample {sample})" if sample is not None else ""
        name = what if component is None else f"{what}[{component}]"
        super().__init__(f"{name} is {value:.6g} {unit}, beyond the bound ±{bound:.6g} {unit} of this channel"
                         f"{where}; check the units and the channel order")


class NonFiniteResult(WrenchError):
    """The estimate came out NaN or Inf although every input was finite and within its bounds."""

    def __init__(self, what: str, sample: int | None = None):
        self.what = what
        where = f" (first at sample {sample})" if sample is not None else ""
        super().__init__(f"{what} of the estimate is not finite{where}: the solve overflowed for these inputs; "
                         "check the units of tau (N·m) and q (rad), and the payload")


# --- bounds ---------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Bound:
    """Per-component bounds of one channel (|x_k| <= per[k]; `low` = min(per) for a quick first test)."""

    per: tuple[float, ...]
    unit: str

    @functools.cached_property
    def low(self) -> float:
        return min(self.per)

    def of(self, width: int) -> tuple[float, ...]:
        """The bounds of a vector of `width` components (a one-value bound repeats)."""
        if len(self.per) == width:
            return self.per
        if len(self.per) == 1:
            return self.per * width
        return (max(self.per),) * width


def _finite_or(values: np.ndarray, fallback: float, ceiling: float = 1e12) -> np.ndarray:
    v = np.asarray(values, dtype=float)
    return np.where(np.isfinite(v) & (v > 0) & (v < ceiling), v, fallback)


@dataclass(frozen=True)
class ChannelBounds:
    """The magnitude bound of every channel for one robot (the table of the module docstring)."""

    bounds: Mapping[str, Bound]

    def __getitem__(self, channel: str) -> Bound:
        return self.bounds[channel]

    @staticmethod
    def of(robot: Any, factor: float = BOUND_FACTOR) -> ChannelBounds:
        dof = int(robot.dof)
        lower = np.asarray(robot.lower, dtype=float)
        upper = np.asarray(robot.upper, dtype=float)
        prismatic = np.asarray(getattr(robot, "is_prismatic", np.zeros(dof, dtype=bool)), dtype=bool)
        reach = np.maximum(np.abs(lower), np.abs(upper))
        q = np.where(np.isfinite(reach) & (reach < 1e4), reach + np.where(prismatic, 1.0, 2 * math.pi), 1e4)
        vel = _finite_or(getattr(robot, "velocity_limit", np.zeros(dof)), 0.0)
        qd = np.where(vel > 0, factor * vel, 1e3)
        qdd = np.where(vel > 0, 1e3 * vel, 1e5)
        sensing = getattr(robot, "sensing", None)
        effort = _finite_or(getattr(robot, "effort_limit", np.zeros(dof)), 0.0)
        t_range = getattr(sensing, "torque_range", None)
        if t_range is not None and np.size(t_range) == dof:
            effort = np.maximum(effort, _finite_or(np.abs(t_range), 0.0))
        tau = np.where(effort > 0, factor * effort, 1e5)
        cur = np.full(dof, 1e4)
        c_range = getattr(sensing, "current_range", None)
        k = getattr(sensing, "torque_constant", None)
        gear = getattr(sensing, "gear_ratio", None)
        if c_range is not None and np.size(c_range) == dof:
            cur = np.where(_finite_or(np.abs(c_range), 0.0) > 0, factor * np.abs(np.asarray(c_range, float)), cur)
        elif k is not None and gear is not None and np.size(k) == dof and np.size(gear) == dof:
            kg = np.abs(np.asarray(k, float) * np.asarray(gear, float))
            with np.errstate(divide="ignore", invalid="ignore"):
                cur = np.where((kg > 0) & (effort > 0), factor * effort / kg, cur)
        payload = float(getattr(robot, "max_payload_kg", 0.0) or 0.0)
        payload = payload if math.isfinite(payload) else 0.0

        def b(values: Any, unit: str) -> Bound:
            return Bound(tuple(float(v) for v in np.atleast_1d(values)), unit)

        units = tuple(getattr(robot, "joint_units", ()) or ())
        q_unit = "rad" if not units or set(units) == {"rad"} else "(rad or m)"
        torque_units = tuple(getattr(robot, "torque_units", ()) or ())
        t_unit = "N·m" if not torque_units or set(torque_units) == {"N·m"} else "(N·m or N)"
        return ChannelBounds({
            "q": b(q, q_unit), "qd": b(qd, q_unit + "/s"), "qdd": b(qdd, q_unit + "/s²"), "tau": b(tau, t_unit),
            "cur": b(cur, "A"), "g": b(factor * STANDARD_G, "m/s²"),
            "load_mass": b(factor * max(payload, 1.0), "kg"), "load_com": b(10.0, "m"), "fap": b(10.0, "m"),
            "ft": b([1e5, 1e5, 1e5, 1e4, 1e4, 1e4], "(N or N·m)"), "tendon_pos": b(1e6, "(model units)"),
            "tendon_tension": b(1e6, "(model units)"), "t": b(1e10, "s"),
        })


# --- numbers --------------------------------------------------------------------------------------------------------
def _check_ints(flat: Any, what: str) -> None:
    for v in flat:
        if type(v) is int and not INT64_MIN <= v <= INT64_MAX:
            raise InvalidField(what, _BIG_INT)


def check_scalar_type(value: Any, what: str) -> None:
    """A single number: not a boolean, not a string/null, an integer within int64."""
    t = type(value)
    if t is float:
        return
    if t is bool or isinstance(value, np.bool_):
        raise InvalidField(what, _BOOLEAN)
    if t is int:
        if not INT64_MIN <= value <= INT64_MAX:
            raise InvalidField(what, _BIG_INT)
        return
    if isinstance(value, np.floating | np.integer):
        return
    raise InvalidField(what, _NOT_NUMBERS)


def check_list_types(value: list[Any], what: str) -> None:
    """The elements of a decoded list (one level, or rows of a batch): numbers only."""
    try:
        rows = bool(value) and type(value[0]) is list
        types = set(map(type, chain.from_iterable(value) if rows else value))
    except TypeError:  # a batch whose rows are not all lists
        raise InvalidField(what, "rows of different lengths") from None
    if types <= {float}:
        return
    if bool in types:
        raise InvalidField(what, _BOOLEAN)
    if not types <= {float, int}:
        raise InvalidField(what, _NOT_NUMBERS)
    _check_ints(chain.from_iterable(value) if rows else value, what)


def check_magnitude(arr: np.ndarray, what: str, bound: Bound) -> None:
    """Refuse the first component beyond its bound (arr [k], [N, k] or [N] / a scalar); arr is finite."""
    mags = np.abs(arr)
    if arr.ndim == 0 or (arr.ndim == 1 and len(bound.per) == 1 and what in ("load_mass", "t")):
        limit = bound.per[0]
        if not (mags <= limit).all():
            flat = np.atleast_1d(arr)
            i = int(np.argmax(np.abs(flat) > limit))
            raise ValueOutOfRange(what, None, float(flat[i]), limit, bound.unit, i if arr.ndim == 1 else None)
        return
    per = np.asarray(bound.of(arr.shape[-1]))
    over = mags > per
    if not over.any():
        return
    if arr.ndim == 1:
        j = int(np.argmax(over))
        raise ValueOutOfRange(what, j, float(arr[j]), float(per[j]), bound.unit)
    i = int(np.argmax(over.any(axis=1)))
    j = int(np.argmax(over[i]))
    raise ValueOutOfRange(what, j, float(arr[i, j]), float(per[j]), bound.unit, i)


def check_vector(values: Any, n: int, what: str, bound: Bound | None, joint_count: bool = False) -> list[float]:
    """One sample's vector (a decoded list of n numbers), checked in plain Python: the streams' hot path.

    Types, length (`joint_count`: a wrong length is the HTTP path's JointCountMismatch), finiteness, magnitude,
    with the same errors as the HTTP path's on the same values. The usual good sample takes a fast path: all
    floats, and a Euclidean norm (math.hypot: NaN or Inf for any non-finite element, no overflow) within the
    smallest component bound; anything else is checked element by element for the precise error.
    """
    if (type(values) is list and len(values) == n and _FLOATS.issuperset(map(type, values))
            and math.hypot(*values) <= (bound.low if bound is not None else math.inf) and values):
        return values
    if type(values) is not list:
        if isinstance(values, str | bytes | Mapping) or values is None or not hasattr(values, "__len__"):
            raise InvalidField(what, f"expected a list of {n} numbers, got {type(values).__name__}")
        values = list(values)
    types = set(map(type, values))
    if not types <= {float}:
        if bool in types:
            raise InvalidField(what, _BOOLEAN)
        if not types <= {float, int}:
            raise InvalidField(what, _NOT_NUMBERS)
        _check_ints(values, what)
    if len(values) != n:
        if joint_count:
            raise JointCountMismatch(what, n, len(values))
        raise ShapeError(what, f"[{n}]", (len(values),))
    if not all(map(math.isfinite, values)):
        raise NonFiniteInput(what)
    if bound is not None and values and max(map(abs, values)) > bound.low:
        per = bound.of(n)
        for j, (v, lim) in enumerate(zip(values, per, strict=True)):
            if abs(v) > lim:
                raise ValueOutOfRange(what, j, float(v), lim, bound.unit)
    return values


def check_number(value: Any, what: str, bound: Bound | None) -> float:
    """One number (a stream's t, load_mass): type, finiteness, magnitude, with check_array's errors."""
    check_scalar_type(value, what)
    v = float(value)
    if not math.isfinite(v):
        raise NonFiniteInput(what)
    if bound is not None and abs(v) > bound.per[0]:
        raise ValueOutOfRange(what, None, v, bound.per[0], bound.unit)
    return v


# --- answers --------------------------------------------------------------------------------------------------------
def _first_bad(arr: np.ndarray, allowed: np.ndarray | None = None) -> int | None:
    bad = ~np.isfinite(arr)
    if allowed is not None:
        bad &= ~allowed
    if not bad.any():
        return None
    rows = bad.reshape(bad.shape[0], -1).any(axis=1) if bad.ndim > 1 else bad
    return int(np.argmax(rows))


def check_estimate(est: Any, contact: Any = None, single: bool = False) -> None:
    """Refuse an estimate that would leave the service with a NaN or Inf (module docstring, answers).

    Without a contact answer the wrench must be finite; tau_ext and sigma too when present. With one, its values
    (and noise gains) may be NaN only where `observable` is false, and the answer's sigma only where a sample is
    not fully observable.
    """
    if single and _finite_sum(est, contact):  # the usual answer: every number finite, one cheap test
        return
    if contact is None:
        checks: list[tuple[str, Any, Any]] = [("wrench", est.wrench, None)]
    else:
        unobservable: np.ndarray = ~np.asarray(contact.observable, dtype=bool)
        checks = [(contact.spec.field_name, contact.values, unobservable),
                  ("noise_gain", contact.noise_gain, unobservable)]
        if contact.sigma is not None:
            partial = np.asarray(unobservable.any(axis=1))[:, None]
            checks.append(("sigma", contact.sigma, np.broadcast_to(partial, np.shape(contact.sigma))))
    if contact is None and getattr(est, "sigma", None) is not None:
        checks.append(("sigma", est.sigma, None))
    if getattr(est, "tau_ext", None) is not None:
        checks.append(("tau_ext", est.tau_ext, None))
    for name, arr, allowed in checks:
        if arr is None:
            continue
        i = _first_bad(np.asarray(arr, dtype=float), allowed)
        if i is not None:
            raise NonFiniteResult(name, None if single else i)


def _finite_sum(est: Any, contact: Any) -> bool:
    """Whether every number `check_estimate` looks at is finite, by one sum of squares per array.

    NaN or Inf anywhere (an unobservable component's legitimate NaN too) or an overflow of the squares gives a
    non-finite sum: False, and the element-wise checks decide.
    """
    arrays: tuple[Any, ...]
    if contact is None:
        arrays = (est.wrench, est.sigma, est.tau_ext)
    else:
        arrays = (contact.values, contact.noise_gain, contact.sigma, est.tau_ext)
    total = 0.0
    for arr in arrays:
        if arr is not None:
            if type(arr) is not np.ndarray or arr.dtype != np.float64:
                return False
            total += float(np.vdot(arr, arr))
    return math.isfinite(total)


def check_estimate_row(est: Any, row: int, contact: Any = None) -> None:
    """check_estimate for row `row` of a (possibly cross-session batched) estimate: one streamed sample.

    `contact` is that sample's own one-row contact answer.
    """
    check_estimate(est if est.n_samples == 1 else _Row(est, row), contact, single=True)


class _Row:
    __slots__ = ("wrench", "sigma", "tau_ext")

    def __init__(self, est: Any, row: int):
        self.wrench = est.wrench[row:row + 1]
        self.sigma = None if est.sigma is None else est.sigma[row:row + 1]
        self.tau_ext = None if est.tau_ext is None else est.tau_ext[row:row + 1]


def is_loopback(host: str | None) -> bool:
    """Whether a client address is this machine (127.0.0.0/8, ::1, a Unix socket, the test client)."""
    import ipaddress

    if not host or host in ("localhost", "testclient", "unix"):
        return True
    try:
        return ipaddress.ip_address(host.split("%")[0]).is_loopback
    except ValueError:
        return False


def token_transport(settings: Any, scheme: str, client: str | None) -> None:
    """Refuse a registry token sent over plaintext (http, ws) from another machine unless allowed in settings."""
    from service.api.errors import TokenOverPlaintext

    if scheme in ("https", "wss") or settings.allow_plaintext_token or is_loopback(client):
        return
    raise TokenOverPlaintext(str(client))
