"""A streaming session, independent of the transport (WebSocket and gRPC share it).

Protocol (one JSON or MessagePack object per frame):
- The client opens with a hello: `{"type": "hello", "version": null, "rate_hz": 1000, "channels": ["q", "tau"],
  "payload": {"load_mass": 0.5, "load_com": [0, 0, 0.05]}, "fap": [0, 0, 0.1], "g": [0, 0, -9.81],
  "framing": "json"}` (all optional). The server answers `{"type": "session", ...}` naming the pinned model
  version: the session keeps that bundle (its estimator objects) until it ends, whatever is activated meanwhile;
  answers then carry the `stale_model` flag.
- Samples: `{"seq": 17, "t": 0.017, "q": [...], "tau": [...]}` with the channels of the hello: what the bundle's
  estimator reads (rigid arms: q and tau or cur; tool-gravity: q and ft, the F/T reading [6]; a continuum robot's
  sequence model: tendon_pos and tendon_tension [n_tendons], no q), and optionally qd, qdd, g, load_mass,
  load_com, fap, ft. A hello without `channels` gets the bundle's. A sample whose channel is missing or has the
  wrong length gets an error frame naming the channel and the length. One answer per sample, in order:
  `{"type": "answer", "seq", "t", "wrench", "sigma", "flags", "condition_number", "version", "tared",
  "drift_tracking", "dropped", "latency_us"}`.
- Controls: `{"type": "payload", "load_mass": m, "load_com": [...], "fap": [...]}` (takes effect from the next
  sample), `{"type": "tare"}` (the last answer's raw residual becomes the zero reference; before any sample, the
  next sample's), `{"type": "tare", "clear": true}`, `{"type": "drift", "on": true, "time_constant_s": 30}`
  (while the client reports free motion, the zero reference follows the raw residual through a first-order
  low-pass with that time constant; switching it off keeps the reference where it is), `{"type": "reset"}`
  (estimator state, tare and drift reference forgotten). Each is acknowledged with `{"type": "ack", ...}`.
- A malformed message gets `{"type": "error", "seq", "error", "detail"}` and the session stays open.
- Deadline (`service.api.realtime`): a hello with `rate_hz` gives every sample a deadline of two periods (or the
  hello's `deadline_s`; 0: none). A session that falls behind answers its newest sample; the answer's `skipped`
  counts the samples skipped since the previous answer (`state_gap`: those a stateful model never stepped
  through), `age_us` is the answer's age and `wait_us` how long its sample waited for the estimate to start; a
  newest sample already past its deadline gets `{"type": "skipped", "seq", "count", "age_us"}`. Without a
  deadline every sample is answered in order (the lossless protocol of the bounded OutQueue).
- Cross-session batching (`service.api.batcher`): samples of concurrent sessions on one stateless model are
  estimated together, each waiting at most the hello answer's `batch_window_us` (0 for a stateful model: never
  batched) and never past its deadline; the numbers are those of the sample estimated alone.
Tare and drift act on the wrench (the estimator's output), so they work the same for every estimator kind.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from service.api.codec import (
    FLAG_JOINT_LIMIT,
    FLAG_STALE_MODEL,
    channel_spec,
    finite_list,
    flag_names,
    out_of_range_channels,
    request_contact,
)
from service.api.errors import InvalidField, ProtocolError
from service.api.validate import Bound, check_estimate_row, check_list_types, check_number
from service.errors import WrenchError, short
from service.estimators.base import FLAG_NEAR_SINGULAR, FLAG_WARMING_UP, JointInputs
from service.physics.core import STANDARD_GRAVITY

SAMPLE_CHANNELS = frozenset({"q", "qd", "qdd", "tau", "cur", "g", "load_mass", "load_com", "fap", "ft",
                             "tendon_pos", "tendon_tension"})
HELLO_FIELDS = frozenset({"type", "version", "rate_hz", "channels", "payload", "fap", "g", "framing",
                          "drift_time_constant_s", "contact", "deadline_s", "derive"})
#: Channels a session may derive from q (causally, service.physics.derivatives.CausalDifferentiator).
DERIVABLE = ("qd", "qdd")
_session_ids = itertools.count(1)
_INPUT_FIELDS = tuple(JointInputs.__dataclass_fields__)


class _StepBy:
    """A stateless estimator's session: each step is one estimate (the interface's definition).

    Under the bundle's lock when it has one.
    """

    __slots__ = ("step",)

    def __init__(self, bundle: Any):
        estimate = getattr(bundle, "estimate", None)
        self.step = estimate if estimate is not None else bundle.estimator.estimate

    def reset(self) -> None:
        pass


def _inputs(fields: dict[str, Any]) -> JointInputs:
    """JointInputs from already-checked arrays, without the frozen dataclass's per-field __init__ (~3 µs)."""
    try:
        inputs = object.__new__(JointInputs)
        inputs.__dict__.update(fields)
        return inputs
    except AttributeError:  # pragma: no cover - a slotted JointInputs
        return JointInputs(**fields)


class _RowView:
    """One row of a (possibly cross-session batched) estimate, as the contact stage reads it."""

    __slots__ = ("frame", "wrench", "tau_ext", "sigma")

    def __init__(self, est: Any, row: int):
        self.frame = est.frame
        self.wrench = est.wrench[row:row + 1]
        self.tau_ext = None if est.tau_ext is None else est.tau_ext[row:row + 1]
        self.sigma = None if est.sigma is None else est.sigma[row:row + 1]


def _row_view(est: Any, row: int) -> Any:
    return est if est.n_samples == 1 else _RowView(est, row)


def _vec3(value: Any, what: str, bound: Bound | None = None) -> np.ndarray:
    return np.array([finite_list(value, 3, what, bound)], dtype=np.float64)


def _mass(value: Any, what: str = "load_mass", bound: Bound | None = None) -> np.ndarray:
    """A load mass (kg): the number checks of every transport (service.api.validate), then >= 0."""
    mass = check_number(value, what, None)
    if mass < 0:
        raise InvalidField(what, "must be >= 0")
    if bound is not None:
        check_number(mass, what, bound)
    return np.array([mass])


class StreamSession:
    """Per-session state: the pinned bundle, the estimator session, payload, tare offset and drift filter."""

    def __init__(self, state: Any, robot_id: str, hello: Any, transport: str):
        if not isinstance(hello, dict):
            raise ProtocolError("the first message must be a hello object: {\"type\": \"hello\", ...}")
        kind_field = hello.get("type", "hello")
        if kind_field != "hello":
            raise ProtocolError(f"the first message must be a hello, got type {short(kind_field)}")
        unknown = hello.keys() - HELLO_FIELDS
        if unknown:
            raise InvalidField(sorted(unknown)[0], f"unknown hello field; known: {', '.join(sorted(HELLO_FIELDS))}")
        version = hello.get("version")
        if version is not None and not isinstance(version, str):
            raise InvalidField("version", "expected a string or null")
        self.state = state
        self.id = next(_session_ids)
        self.transport = transport
        self.bundle = state.bundle(robot_id, version)
        self.robot_id = robot_id
        self.version: str = self.bundle.version
        self.estimator = self.bundle.estimator
        self.kind: str = self.bundle.manifest.kind
        self.contact_spec = request_contact(self.bundle, hello.get("contact"))
        self.contact = None if self.contact_spec is None else self.bundle.contact.solver(self.contact_spec)
        self.limits = state.limits(self.bundle.robot)
        self.dof = self.limits.dof
        self.policy = state.settings.joint_limit_policy
        rate = hello.get("rate_hz")
        if rate is not None:
            limit = state.settings.max_rate_hz
            if isinstance(rate, bool) or not isinstance(rate, int | float) or not 0 < rate <= limit:
                raise InvalidField("rate_hz", f"expected a number in (0, {state.settings.max_rate_hz:g}]")
            rate = float(rate)
        self.rate_hz: float | None = rate
        self.period = 1.0 / rate if rate else None
        # Latency bound (service.api.realtime): seconds a sample may wait before its estimate starts. Default two
        # sample periods; no rate and no deadline_s, or deadline_s 0: none (every sample answered, in order).
        deadline = hello.get("deadline_s", None if self.period is None
                             else state.settings.deadline_periods * self.period)
        if deadline is not None:
            if isinstance(deadline, bool) or not isinstance(deadline, int | float) or not (
                    0 <= deadline <= 60 and math.isfinite(deadline)):
                raise InvalidField("deadline_s", "expected seconds in [0, 60] (0: no deadline) or null")
            deadline = float(deadline) or None
        self.deadline_s: float | None = deadline
        self.framing = hello.get("framing", "json")
        if self.framing not in ("json", "msgpack"):
            raise InvalidField("framing", "expected 'json' or 'msgpack'")
        self.spec = spec = channel_spec(self.bundle)
        if spec.one_of:
            default_channels = ["q", "cur"] if self.bundle.robot.sensing_mode == "motor_current" else ["q", "tau"]
            default_channels = list(dict.fromkeys([*spec.required, *default_channels]))
        else:
            default_channels = spec.default_channels
        channels = hello.get("channels", default_channels)
        if not isinstance(channels, list) or not all(isinstance(c, str) for c in channels):
            raise InvalidField("channels", "expected a list of channel names")
        bad = [c for c in channels if c not in SAMPLE_CHANNELS]
        if bad:
            raise InvalidField("channels", f"unknown channel {short(bad[0])}; known: "
                                           f"{', '.join(sorted(SAMPLE_CHANNELS))}")
        robot = self.bundle.robot
        has = {"ft": bool(getattr(robot, "has_ft_sensor", False)) or "ft" in spec.required,
               "tendon_pos": bool(getattr(robot, "n_tendons", 0)) or "tendon_pos" in spec.required,
               "tendon_tension": bool(getattr(robot, "n_tendons", 0)) or "tendon_tension" in spec.required}
        absent = [c for c in channels if not has.get(c, True)]
        if absent:
            raise InvalidField("channels", f"robot {robot_id} does not measure {absent[0]!r} (no "
                                           f"{'F/T sensor' if absent[0] == 'ft' else 'tendons'}) and its "
                                           f"{self.bundle.manifest.kind} model does not read it")
        self.derived, self.differentiator = self._derivation(hello.get("derive"), channels)
        missing = [c for c in spec.required if c not in channels and c not in self.derived]
        if missing or (spec.one_of and not (set(spec.one_of) & set(channels))):
            what = "q and tau or cur" if spec.one_of and spec.required == ("q",) else spec.describe()
            raise InvalidField("channels", f"must include {what} (the {self.bundle.manifest.kind} model of "
                                           f"{robot_id} reads them)")
        self.channels = tuple(dict.fromkeys(channels))
        self.has_q = "q" in self.channels
        self.allowed = frozenset({"type", "seq", "t", *self.channels})
        self.gravity = (np.array([STANDARD_GRAVITY]) if hello.get("g") is None
                        else _vec3(hello["g"], "g", self.limits.bound("g")))
        self.load_mass: np.ndarray | None = None
        self.load_com: np.ndarray | None = None
        self.fap: np.ndarray | None = None if hello.get("fap") is None else _vec3(hello["fap"], "fap",
                                                                                       self.limits.bound("fap"))
        payload = hello.get("payload")
        if payload is not None:
            self._set_payload(payload, "payload.")
        tc = hello.get("drift_time_constant_s", state.settings.drift_time_constant_s)
        if isinstance(tc, bool) or not isinstance(tc, int | float) or not tc > 0 or not math.isfinite(tc):
            raise InvalidField("drift_time_constant_s", "expected a positive number of seconds")
        self.drift_tc = float(tc)
        self.est_session = _StepBy(self.bundle) if not self.estimator.stateful else (
            self.bundle.session() if hasattr(self.bundle, "session") else self.estimator.session())
        self.offset = np.zeros(6)
        self.tared = False
        self.tare_pending = False
        self.drift = False
        self.last_raw: np.ndarray | None = None
        self.last_t: float | None = None
        self.dropped = 0
        self.last_flags = 0
        self.n_in = 0
        self.n_derived = 0
        self.derive_warm = 0
        # samples until the causal filter has settled: its delay plus the two-sample difference stencil
        self.derive_settle = (0 if self.differentiator is None
                              else int(math.ceil(self.differentiator.info.delay_s * (self.rate_hz or 0.0))) + 2)
        self.generation = -1
        self.stale = False
        self.metrics = state.session_metrics(robot_id, self.kind, self.rate_hz, transport)
        self._lower = self.limits.lower.tolist()
        self._upper = self.limits.upper.tolist()
        # 0: a joint vector, 1: a 3-vector, 2: a mass, 3: a joint vector checked only (JointInputs has no qdd),
        # 4: a sensor vector (ft, tendon_pos, tendon_tension) of the length the bundle needs
        kinds = {"q": 0, "qd": 0, "tau": 0, "cur": 0, "qdd": 3, "load_mass": 2, "ft": 4, "tendon_pos": 4,
                 "tendon_tension": 4}
        self._channel_kinds = tuple((c, kinds.get(c, 1), self.limits.bound(c)) for c in self.channels)
        self._t_bound = self.limits.bound("t")
        self._zero_q = None if self.has_q else np.zeros((1, self.dof))  # never read by a model without q
        self._refresh_fields()
        # Stateless estimators: samples of concurrent sessions on this bundle may be estimated together.
        self.batcher = None if self.estimator.stateful else state.acquire_batcher(self.bundle)
        self.batch_wait_s = 0.0  # how long the last sample waited in the batching window

    def _derivation(self, derive: Any, channels: list[str]) -> tuple[tuple[str, ...], Any]:
        """The channels derived from q in this session (`"derive": true` or ["qd", "qdd"]) and their filter."""
        if derive is None or derive is False:
            return (), None
        if derive is True:
            derive = [c for c in DERIVABLE if c not in channels]
        if not isinstance(derive, list) or not all(isinstance(c, str) and c in DERIVABLE for c in derive):
            raise InvalidField("derive", "expected true or a list of qd, qdd")
        both = [c for c in derive if c in channels]
        if both:
            raise InvalidField("derive", f"{both[0]} is both sent and derived; leave it out of channels or derive")
        if "q" not in channels:
            raise InvalidField("derive", "derivatives come from q: include q in channels")
        if not self.rate_hz:
            raise InvalidField("derive", "deriving qd/qdd causally needs the stream's rate_hz in the hello")
        from service.physics.derivatives import CausalDifferentiator

        return tuple(dict.fromkeys(derive)), CausalDifferentiator(self.dof, self.rate_hz)

    # --- session info and controls ----------------------------------------------------------------------------------
    def info(self) -> dict[str, Any]:
        s = self.state.settings
        return {
            "type": "session", "session_id": self.id, "robot": self.robot_id, "version": self.version,
            "kind": self.kind, "frame": self._frame(), "dof": self.dof,
            "joint_names": list(self.limits.joint_names), "channels": list(self.channels), "rate_hz": self.rate_hz,
            "framing": self.framing, "stateful": bool(self.estimator.stateful),
            "payload": self._payload_dict(), "drift_time_constant_s": self.drift_tc,
            "queue_size": s.queue_size, "slow_consumer": s.slow_consumer, "joint_limit_policy": self.policy,
            "deadline_s": self.deadline_s,
            "batch_window_us": 0.0 if self.batcher is None else self.batcher.window_us,
        } | self._contact_info() | self._derived_info()

    def _derived_info(self) -> dict[str, Any]:
        if self.differentiator is None:
            return {}
        return {"derived": {"channels": list(self.derived), **self.differentiator.info.to_dict()}}

    def _frame(self) -> str:
        return self.bundle.manifest.output_frame if self.contact_spec is None else self.contact_spec.axes

    def _contact_info(self) -> dict[str, Any]:
        if self.contact is None or self.contact_spec is None:
            return {}
        return {"contact": self.contact_spec.to_dict(), "components": list(self.contact.components),
                "field": self.contact_spec.field_name}

    def _payload_dict(self) -> dict[str, Any]:
        return {
            "load_mass": None if self.load_mass is None else float(self.load_mass[0]),
            "load_com": None if self.load_com is None else self.load_com[0].tolist(),
            "fap": None if self.fap is None else self.fap[0].tolist(),
        }

    def _refresh_fields(self) -> None:
        """The JointInputs fields every sample starts from (session gravity, payload, tool point)."""
        self._fields = dict.fromkeys(_INPUT_FIELDS)
        self._fields.update(gravity=self.gravity, load_mass=self.load_mass, load_com=self.load_com, fap=self.fap)

    def _set_payload(self, msg: Mapping[str, Any], prefix: str = "") -> None:
        if not isinstance(msg, dict):
            raise InvalidField(prefix.rstrip(".") or "payload", "expected an object with load_mass, load_com, fap")
        unknown = msg.keys() - {"type", "load_mass", "load_com", "fap"}
        if unknown:
            raise InvalidField(prefix + sorted(unknown)[0], "unknown payload field; known: load_mass, load_com, fap")
        bound = self.limits.bound
        mass = (None if msg.get("load_mass") is None
                else _mass(msg["load_mass"], prefix + "load_mass", bound("load_mass")))
        com = None if msg.get("load_com") is None else _vec3(msg["load_com"], prefix + "load_com", bound("load_com"))
        fap = None if msg.get("fap") is None else _vec3(msg["fap"], prefix + "fap", bound("fap"))
        if "load_mass" in msg:
            self.load_mass = mass
        if "load_com" in msg:
            self.load_com = com
        if "fap" in msg:
            self.fap = fap
        if hasattr(self, "_fields"):
            self._refresh_fields()

    def control(self, msg: dict[str, Any]) -> dict[str, Any]:
        """Apply a control message; the acknowledgement states the session's resulting state."""
        kind = msg.get("type")
        if kind == "payload":
            self._set_payload(msg)
        elif kind == "tare":
            if msg.get("clear"):
                self.tared, self.tare_pending = False, False
                if not self.drift:
                    self.offset = np.zeros(6)
            elif self.last_raw is None:
                self.tare_pending = True
            else:
                self.offset = np.nan_to_num(self.last_raw)
                self.tared = True
        elif kind == "drift":
            on = msg.get("on")
            if not isinstance(on, bool):
                raise InvalidField("on", "expected true or false")
            tc = msg.get("time_constant_s")
            if tc is not None:
                if isinstance(tc, bool) or not isinstance(tc, int | float) or not tc > 0 or not math.isfinite(tc):
                    raise InvalidField("time_constant_s", "expected a positive number of seconds")
                self.drift_tc = float(tc)
            if on and not self.drift and not self.tared and self.last_raw is not None:
                self.offset = np.nan_to_num(self.last_raw)  # start the reference at the current residual
            self.drift = on
        elif kind == "reset":
            self.est_session.reset()
            if self.differentiator is not None:
                self.differentiator.reset()
                self.derive_warm = 0
            self.offset = np.zeros(6)
            self.tared = self.tare_pending = self.drift = False
            self.last_raw = None
            self.last_t = None
        else:
            raise ProtocolError(f"unknown message type {short(kind)}; known: sample (no type), payload, tare, drift, "
                                "reset")
        return {"type": "ack", "control": kind, "tared": self.tared or self.tare_pending,
                "drift_tracking": self.drift, "offset": self.offset.tolist(), "payload": self._payload_dict(),
                "drift_time_constant_s": self.drift_tc}

    # --- samples ----------------------------------------------------------------------------------------------------
    async def sample_async(self, msg: dict[str, Any], t_recv: float) -> dict[str, Any]:
        """Estimate one sample, batched with other sessions' samples of the same bundle when there are some."""
        prepared = self.prepare(msg)
        t1 = time.perf_counter()
        batcher = self.batcher
        if batcher is not None and batcher.active:
            # the collection window never delays the estimate past the sample's deadline
            deadline = self.deadline_s
            est, row, self.batch_wait_s = await batcher.submit(
                prepared[0], None if deadline is None else t_recv + deadline)
        else:
            est, row = self.est_session.step(prepared[0]), 0
            self.batch_wait_s = 0.0
        return self.finish(prepared, est, row, t_recv, t1, time.perf_counter())

    def check(self, msg: Any) -> WrenchError | None:
        """The checks of `prepare` alone (a skipped sample): the error a bad sample gets, None for a good one.

        The causal differentiator is not stepped (the sample is not estimated).
        """
        diff, self.differentiator = self.differentiator, None
        try:
            self.prepare(msg)
        except WrenchError as exc:
            return exc
        finally:
            self.differentiator = diff
        return None

    async def sample_folded(self, earlier: list[dict[str, Any]], msg: dict[str, Any],
                            t_recv: float) -> tuple[dict[str, Any], int]:
        """A stateful model's answer to `msg` after stepping through the skipped samples `earlier` first.

        One batched step over earlier + [msg] (the state sees every sample, in order, as if none was skipped);
        the answer is the last row's. Earlier samples that fail their checks are left out. Returns the answer
        and the number of earlier samples the state saw.
        """
        prepared = self.prepare(msg)
        rows = []
        for m in earlier:
            try:
                rows.append(self.prepare(m)[0])
            except WrenchError:
                continue
        t1 = time.perf_counter()
        if not rows:
            est = self.est_session.step(prepared[0])
            return self.finish(prepared, est, 0, t_recv, t1, time.perf_counter()), 0
        from service.api.batcher import concat_inputs

        est = self.est_session.step(concat_inputs([*rows, prepared[0]]))
        return self.finish(prepared, est, len(rows), t_recv, t1, time.perf_counter()), len(rows)

    def sample(self, msg: dict[str, Any], t_recv: float) -> dict[str, Any]:
        """Estimate one sample (synchronously, no batching): the answer dict."""
        prepared = self.prepare(msg)
        t1 = time.perf_counter()
        est = self.est_session.step(prepared[0])
        return self.finish(prepared, est, 0, t_recv, t1, time.perf_counter())

    def prepare(self, msg: dict[str, Any]) -> tuple[JointInputs, int, Any, Any]:
        """Check a decoded sample and build its 1-sample JointInputs: (inputs, flags, seq, t).

        The hot path of streaming: plain-Python checks on the decoded lists (length, numbers, finiteness by
        fsum, limits by zip), one small array per channel, a JointInputs built without the dataclass __init__.
        """
        allowed = self.allowed
        for key in msg:
            if key not in allowed:
                raise InvalidField(key, f"not a channel of this session ({', '.join(self.channels)}); declare it in "
                                        "the hello")
        seq = msg.get("seq")
        if seq is not None and type(seq) is not int:
            raise InvalidField("seq", "expected an integer")
        t = msg.get("t")
        if t is not None:
            check_number(t, "t", self._t_bound)
        dof = self.dof
        fields = self._fields.copy()
        for name, kind, bound in self._channel_kinds:
            value = msg.get(name)
            if value is None:
                raise InvalidField(name, f"missing: this session's samples carry {', '.join(self.channels)}")
            if kind == 0:
                fields[name] = np.array([finite_list(value, dof, name, bound)])
            elif kind == 1:
                fields[name if name != "g" else "gravity"] = _vec3(value, name, bound)
            elif kind == 2:
                fields[name] = _mass(value, name, bound)
            elif kind == 4:
                fields[name] = self._sensor(value, name, bound)
            else:
                finite_list(value, dof, name, bound)
        flags = 0
        if self._zero_q is not None:
            fields["q"] = self._zero_q
        else:
            qv = msg["q"]
            for v, lo, hi in zip(qv, self._lower, self._upper, strict=True):
                if v < lo or v > hi:
                    if self.policy == "refuse":
                        q = fields["q"]
                        raise self.limits.refuse(q, np.ones(1, dtype=bool), single=True)
                    flags = FLAG_JOINT_LIMIT
                    break
        if t is not None:
            fields["t"] = np.array([float(t)])
        if self.differentiator is not None:
            flags |= self._derive(fields, t)
        return _inputs(fields), flags, seq, t

    def _derive(self, fields: dict[str, Any], t: Any) -> int:
        """Fill the derived channels of one sample; a gap in time restarts the filter (warming_up meanwhile)."""
        from service.physics.derivatives import DerivativeError

        diff = self.differentiator
        self.n_derived += 1
        t_s = float(t) if t is not None else self.n_derived * (self.period or 0.0)
        q_row = fields["q"][0]
        try:
            qd, qdd = diff.step(q_row, t_s)
        except DerivativeError:
            diff.reset()
            self.derive_warm = 0
            qd, qdd = diff.step(q_row, t_s)
        if "qd" in self.derived:
            fields["qd"] = qd[None]
        if "qdd" in self.derived:
            fields["qdd"] = qdd[None]
        self.derive_warm += 1
        return FLAG_WARMING_UP if self.derive_warm <= self.derive_settle else 0

    def _sensor(self, value: Any, name: str, bound: Bound | None = None) -> np.ndarray:
        """A sensor vector of one sample ([k] numbers, finite, of the length the bundle needs) as [1, k]."""
        if not isinstance(value, list):
            raise InvalidField(name, f"expected a list of numbers, got {type(value).__name__}")
        check_list_types(value, name)
        self.spec.check_width(name, len(value))
        return np.array([finite_list(value, len(value), name, bound)], dtype=np.float64)

    def finish(self, prepared: tuple[JointInputs, int, Any, Any], est: Any, row: int, t_recv: float, t1: float,
               t2: float) -> dict[str, Any]:
        """The answer to a prepared sample from row `row` of an estimate (tare, drift, flags, metrics)."""
        inputs, flags, seq, t = prepared
        stages = getattr(self.estimator, "last_stage_seconds", None)
        if stages:
            self.metrics.stages(stages)
        contact = None
        if self.contact is not None:
            contact = self.contact.answer(_row_view(est, row), inputs.q)
            raw = contact.values[0]
        else:
            raw = est.wrench[row]
        check_estimate_row(est, row, contact)  # a NaN/Inf answer is this sample's error frame, not a success
        if self.offset.shape != raw.shape:
            self.offset = np.zeros(raw.shape)
        # Tare / drift reference (the API's own filter stage); a component without a value keeps its reference.
        if self.tare_pending:
            self.offset = np.where(np.isfinite(raw), raw, self.offset)
            self.tared, self.tare_pending = True, False
        if self.drift:
            dt = (t - self.last_t) if (t is not None and self.last_t is not None) else (self.period or 1e-3)
            alpha = 1.0 - math.exp(-max(dt, 0.0) / self.drift_tc)
            self.offset = np.where(np.isfinite(raw), self.offset + alpha * (raw - self.offset), self.offset)
        self.last_raw = raw
        self.last_t = t
        value = raw - self.offset if (self.tared or self.drift) else raw
        wrench = [v if v == v else None for v in value.tolist()]  # NaN (unobservable) -> null
        if self.state.generation != self.generation:
            self.generation = self.state.generation
            self.stale = self.state.active_version(self.robot_id) != self.version
        if self.stale:
            flags |= FLAG_STALE_MODEL
        est_flags = int(est.flags[row])
        if contact is not None:  # codec.contact_flags for one row: near_singular decided by the contact model
            est_flags = (est_flags & ~FLAG_NEAR_SINGULAR) | (FLAG_NEAR_SINGULAR if contact.near_singular[0] else 0)
        flags |= est_flags
        self.last_flags = flags
        s = est.singular_values
        cond = None
        if s is not None:
            sv = s[row].tolist()
            cond = sv[0] / sv[-1] if sv[-1] > 0 else None
        sigma = est.sigma
        t3 = time.perf_counter()
        answer = {
            "type": "answer", "seq": seq, "t": t, "wrench": wrench,
            "sigma": None if sigma is None else sigma[row].tolist(), "flags": flag_names(flags),
            "condition_number": cond, "version": self.version, "tared": self.tared, "drift_tracking": self.drift,
            "dropped": self.dropped, "latency_us": (t3 - t_recv) * 1e6,
        }
        if contact is not None:
            # codec.contact_sample with this answer's (tared) components under the contact field's name
            spec = contact.spec
            if spec.model != "wrench":
                del answer["wrench"]
            answer[spec.field_name] = wrench
            answer["observability"] = contact.observability(0)
            if contact.sigma is None:
                answer["sigma"] = None
        if est.dynamics_ignored is not None:
            answer["dynamics_ignored_nm"] = float(est.dynamics_ignored[row])
        if est.out_of_range is not None:
            answer["out_of_range_channels"] = out_of_range_channels(est, row)
        metrics = self.metrics
        metrics.parse.observe(t1 - t_recv)
        metrics.estimate.observe(t2 - t1)
        metrics.filter.observe(t3 - t2)
        return answer

    def close(self) -> None:
        self.metrics.flush()
        if self.batcher is not None:
            self.state.release_batcher(self.bundle)
            self.batcher = None
