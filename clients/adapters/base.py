"""The adapter core: a controller's own state message in, what that controller would consume out, never blocking.

A controller calls `adapter.step(state)` once per cycle from its control thread. `step` turns the state into a
sample, puts it on a bounded queue (drop-oldest, counted) for the adapter's I/O thread and answers at once with
the latest estimate it has, judged by age:

- fresh: the answer is for a sample at most `policy.fresh_s` old;
- stale: older than that but at most `policy.hold_s`: the last value is held and marked stale;
- invalid: no usable answer (none yet, older than hold_s, the service is gone or cannot serve this robot, a
  non-finite wrench). The wrench is then None (never a silent zero); the contact state is "unknown" and `stop`
  follows `policy.on_invalid` ("stop": ask the controller for a protective stop; "report": only report).

An answer from a pose that barely observes some wrench direction is not used: its Jacobian condition number
(sigma_max / sigma_min, which the service states) above `policy.max_condition` (default 100; 84-94 % of the
twin's excitation poses are below it, and there the pseudo-inverse's errors stay within tens of newtons, while
above it they reach thousands), an unobservable direction, or a flag in `policy.distrust`. The last trusted
answer is held instead (stale, with the reason), then invalid after hold_s.

The contact flag compares |wrench| per axis with a threshold pair, like the vendor stacks' lower (contact,
report) and upper (collision, stop) levels (Franka's lower/upper force thresholds, KUKA's collision detection):
"contact" when any axis reaches `lower`, "collision" (and stop=True) when any reaches `upper`.

The I/O thread runs an asyncio loop with one `AsyncStream` (WebSocket; or one-shot HTTP requests with a bound on
requests in flight). It negotiates the session with the service (the robot's active model kind, the channels the
stream accepts, a fallback version where the adapter has one), reconnects with backoff, resumes, and records the
gaps. `deadline_s` is the hello's: None leaves the service's default (a deadline of two periods: a sample that
cannot be estimated in time is skipped and the newest answered), 0 asks for every sample, in order. Nothing in
`step` waits for the network: a deque append, a wake-up of the I/O loop (a self-pipe write) and
reads of the latest answer. The adapter also lowers the interpreter's thread switch interval to at most a fifth
of the period (opt out with tune_switch_interval=False), so the control thread gets the GIL back from the I/O
thread within a fraction of its period, and freezes the objects that exist when it starts out of the cyclic
garbage collector's reach (gc.freeze; freeze_gc=False to opt out): a full collection over a large heap
(recordings, models) can take tens of milliseconds, and it runs in whichever thread allocates when it is due.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import logging
import math
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar, Generic, Literal, TypeVar

from clients.backoff import Backoff
from clients.errors import ServiceError, ServiceTimeout, ServiceUnavailable, SessionRefused
from clients.http import DEFAULT_URL, AsyncWrenchClient
from clients.loop import LoopThread
from clients.stream import AsyncStream
from clients.types import Estimate, Gap, Rejected, SessionInfo, Wrench

log = logging.getLogger("wrench.clients")

Status = Literal["fresh", "stale", "invalid"]
Contact = Literal["none", "contact", "collision", "unknown"]
StateT = TypeVar("StateT")
OutT = TypeVar("OutT", bound="AdapterOutput")

_RING = 1 << 14  # submit times kept per seq (16 s at 1 kHz; older answers are invalid anyway)


@dataclass(frozen=True)
class SafePolicy:
    """What an adapter does with a late or missing answer (see the module docstring)."""

    fresh_s: float
    hold_s: float
    on_invalid: Literal["stop", "report"] = "report"
    #: answers whose Jacobian condition number exceeds this are not used (the last trusted one is held)
    max_condition: float | None = 100.0
    #: answers carrying one of these flags are not used either
    distrust: frozenset[str] = frozenset()

    def trusted(self, est: Estimate) -> bool:
        if est.flags & self.distrust:
            return False
        cond = est.condition_number
        if cond is None:  # no singular values, or an unobservable direction (then flagged near_singular)
            return "near_singular" not in est.flags
        return self.max_condition is None or cond <= self.max_condition

    def __post_init__(self) -> None:
        if not 0 < self.fresh_s <= self.hold_s:
            raise ValueError("SafePolicy needs 0 < fresh_s <= hold_s")


def _untrusted_why(est: Estimate, policy: SafePolicy) -> str:
    flags = est.flags & policy.distrust
    if flags:
        return "flagged " + ", ".join(sorted(flags))
    if est.condition_number is None:
        return "a wrench direction is unobservable in this pose"
    return f"condition number {est.condition_number:.0f} > {policy.max_condition:g}"


@dataclass(frozen=True)
class ContactThresholds:
    """Lower (report contact) and upper (collision: stop) levels per axis f_x..m_z, N and N·m (absolute values).

    subtract_sigma: compare |w| minus the answer's calibrated interval half-width, where it has one, so that an
    estimate within its own uncertainty of zero is not reported as contact.
    """

    lower: tuple[float, float, float, float, float, float]
    upper: tuple[float, float, float, float, float, float]
    subtract_sigma: bool = False

    @staticmethod
    def of(force: tuple[float, float], moment: tuple[float, float] | None = None,
           subtract_sigma: bool = False) -> ContactThresholds:
        """From (lower, upper) force levels (N) and optional moment levels (N·m; default: no moment check)."""
        m = moment or (math.inf, math.inf)
        return ContactThresholds((force[0],) * 3 + (m[0],) * 3, (force[1],) * 3 + (m[1],) * 3, subtract_sigma)

    def __post_init__(self) -> None:
        if len(self.lower) != 6 or len(self.upper) != 6:
            raise ValueError("ContactThresholds needs 6 lower and 6 upper levels (f_x..m_z)")
        if any(not 0 <= lo <= hi for lo, hi in zip(self.lower, self.upper, strict=True)):
            raise ValueError("ContactThresholds needs 0 <= lower <= upper on every axis")

    def classify(self, w: Wrench, sigma: Wrench | None = None) -> Contact:
        values = [abs(x) for x in w.as_tuple()]
        if self.subtract_sigma and sigma is not None:
            values = [max(0.0, v - abs(s)) for v, s in zip(values, sigma.as_tuple(), strict=True)]
        if any(v >= u for v, u in zip(values, self.upper, strict=True)):
            return "collision"
        if any(v >= lo for v, lo in zip(values, self.lower, strict=True)):
            return "contact"
        return "none"


@dataclass(frozen=True)
class AdapterOutput:
    """What `step` answers: the estimate judged for this cycle.

    wrench: the service's estimate (None when invalid; in `frame`); status: fresh / stale / invalid; age_s: how
    old the sample behind the answer is (inf when there is none); contact: none / contact / collision / unknown;
    stop: the adapter asks for a protective stop (collision, or invalid under on_invalid="stop"); reason: why
    the answer is stale or invalid ("" when fresh); seq: this cycle's sample; answered_seq: the sample the
    answer is for; latency_s: that answer's round trip.
    """

    wrench: Wrench | None
    status: Status
    age_s: float
    contact: Contact
    stop: bool
    reason: str
    seq: int
    answered_seq: int | None = None
    frame: str = ""
    version: str = ""
    flags: frozenset[str] = frozenset()
    sigma: Wrench | None = None
    latency_s: float = math.nan
    degraded: str = ""  # what the adapter had to give up with this service (Plan.notes), "" when nothing

    @property
    def valid(self) -> bool:
        return self.status != "invalid"


@dataclass(frozen=True)
class Plan:
    """How the adapter talks to the service: hello channels, a pinned version, what it had to give up."""

    channels: tuple[str, ...]
    version: str | None = None
    notes: tuple[str, ...] = ()
    unsupported: str | None = None  # set: the service cannot serve this robot's channels; every answer invalid


@dataclass
class AdapterStats:
    steps: int = 0
    submitted: int = 0
    dropped_local: int = 0  # samples dropped from the adapter's full queue or too old to send
    answers: int = 0
    rejected: int = 0
    distrusted: int = 0  # answers flagged with one of policy.distrust (not used)
    step_max_s: float = 0.0
    step_over_period: int = 0
    status_counts: dict[str, int] = field(default_factory=lambda: {"fresh": 0, "stale": 0, "invalid": 0})


class Adapter(Generic[StateT, OutT]):
    """Base of the per-robot adapters: subclasses name the robot, rate, policy, thresholds and the mappings."""

    robot_id: ClassVar[str] = ""
    rate_hz: ClassVar[float] = 1000.0
    default_policy: ClassVar[SafePolicy] = SafePolicy(0.005, 0.02)
    default_thresholds: ClassVar[ContactThresholds] = ContactThresholds.of((10.0, 30.0))
    #: the channels the adapter's samples carry, in preference order of what to keep if the service refuses some
    channels: ClassVar[tuple[str, ...]] = ("q", "qd", "tau")
    #: channels without which nothing can be estimated (a refusal of these: the robot is unsupported)
    required: ClassVar[tuple[str, ...]] = ("q", "tau")
    output_type: ClassVar[type[AdapterOutput]] = AdapterOutput

    def __init__(self, url: str = DEFAULT_URL, *, robot: str | None = None, rate_hz: float | None = None,
                 version: str | None = None, framing: str = "msgpack", transport: Literal["ws", "http"] = "ws",
                 policy: SafePolicy | None = None, thresholds: ContactThresholds | None = None,
                 payload: Mapping[str, Any] | None = None, queue_size: int = 64, max_in_flight: int = 4,
                 reconnect: Backoff | None = None, timeout: float = 2.0, tune_switch_interval: bool = True,
                 freeze_gc: bool = True, on_gap: Callable[[Gap], None] | None = None,
                 deadline_s: float | None = None):
        self.url = url
        self.robot = robot or self.robot_id
        self.rate = float(rate_hz or self.rate_hz)
        self.period = 1.0 / self.rate
        self.version = version
        self.framing = framing
        self.transport = transport
        self.policy = policy or self.default_policy
        self.thresholds = thresholds or self.default_thresholds
        self.payload = dict(payload) if payload else None
        self.queue_size = queue_size
        self.max_in_flight = max_in_flight
        self.reconnect = reconnect or Backoff(initial_s=0.02, factor=2.0, max_s=0.5)
        self.timeout = timeout
        self.tune_switch_interval = tune_switch_interval
        self.freeze_gc = freeze_gc
        self.on_gap = on_gap
        self.deadline_s = deadline_s  # the hello's deadline_s: None the service's default (two periods), 0 none
        self.stats = AdapterStats()
        self.gaps: list[Gap] = []
        self.plan: Plan | None = None
        self.degraded = ""
        self.info: SessionInfo | None = None
        self.reconnects = 0
        self.problem: str = "not connected yet"
        self._seq = 0
        self._t_submit = [0.0] * _RING
        self._outbox: deque[tuple[int, dict[str, Any]]] = deque(maxlen=queue_size)
        self._latest: Estimate | None = None
        self._rejected: Rejected | None = None
        self._distrusted: Estimate | None = None
        self._io: LoopThread | None = None
        self._wake: asyncio.Event | None = None
        self._io_waiting = False
        self._running = False
        self._connected = False
        self._down_since: float | None = time.monotonic()
        self._task: Any = None
        self._stream: AsyncStream | None = None
        self._first_info = threading.Event()

    # --- lifecycle ----------------------------------------------------------------------------------------------------
    def __enter__(self: Any) -> Any:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def start(self, wait_s: float | None = 5.0) -> SessionInfo | None:
        """Start the I/O thread; wait up to wait_s for the first session (the controller may run without it)."""
        if self._running:
            return self.info
        if self.tune_switch_interval:
            target = max(self.period / 5.0, 1e-4)
            if sys.getswitchinterval() > target:
                sys.setswitchinterval(target)
        if self.freeze_gc:
            gc.freeze()  # what exists now (models, recordings) is never scanned again: shorter collector pauses
        self._running = True
        self._io = LoopThread(f"wrench-adapter-{self.robot}")
        self._task = self._io.submit(self._io_main())
        if wait_s:
            self._first_info.wait(wait_s)
        return self.info

    def stop(self) -> None:
        if not self._running:
            return
        self._running = False
        io = self._io
        if io is not None:
            if self._wake is not None:
                with contextlib.suppress(RuntimeError):
                    io.call(self._wake.set)
            with contextlib.suppress(Exception):
                self._task.result(3.0)
            io.stop()

    @property
    def total_reconnects(self) -> int:
        """Sessions resumed after a loss, over the adapter's life."""
        stream = self._stream
        return self.reconnects + (stream.reconnects if stream is not None else 0)

    # --- the control thread ---------------------------------------------------------------------------------------
    def to_sample(self, state: StateT) -> dict[str, Any]:
        """The service sample (channels as lists of floats, `t`) of one controller state message."""
        raise NotImplementedError

    def native(self, out: AdapterOutput, state: StateT) -> OutT:
        """The output in the controller's own terms (subclasses add fields); the base output by default."""
        return out  # type: ignore[return-value]

    def step(self, state: StateT) -> OutT:
        """One control cycle: submit the state, answer the latest estimate judged for now. Never blocks."""
        t0 = time.monotonic()
        seq = self._seq = self._seq + 1
        self._t_submit[seq & (_RING - 1)] = t0
        stats = self.stats
        stats.steps += 1
        try:
            sample = self.to_sample(state)
        except Exception as exc:  # a malformed state message: this cycle's sample is not sent
            sample = None
            self._rejected = Rejected(seq, "adapter", f"state message not convertible: {exc!r}")
        if sample is not None and self._running:
            if len(self._outbox) == self.queue_size:
                stats.dropped_local += 1
            self._outbox.append((seq, sample))
            stats.submitted += 1
            if self._io_waiting and self._io is not None and self._wake is not None:
                try:
                    self._io.call(self._wake.set)
                except RuntimeError:  # the loop is closing
                    pass
        out = self.native(self._judge(seq), state)
        stats.status_counts[out.status] += 1
        dt = time.monotonic() - t0
        if dt > stats.step_max_s:
            stats.step_max_s = dt
        if dt > self.period:
            stats.step_over_period += 1
        return out

    def _judge(self, seq: int, now: float | None = None) -> AdapterOutput:
        """Fresh / stale / invalid from the latest answer's age (see the module docstring)."""
        policy = self.policy
        est = self._latest
        if now is None:
            now = time.monotonic()  # after reading the answer: its age is never understated
        stop_invalid = policy.on_invalid == "stop"
        out_type = self.output_type
        plan = self.plan
        if plan is not None and plan.unsupported:
            return out_type(None, "invalid", math.inf, "unknown", stop_invalid, plan.unsupported, seq)
        if est is None or est.seq is None or seq - est.seq >= _RING:
            reason = self.problem if not self._connected else "no answer yet"
            if self._rejected is not None:
                reason = f"sample {self._rejected.seq} rejected: {self._rejected.error}: {self._rejected.detail}"
            return out_type(None, "invalid", math.inf, "unknown", stop_invalid, reason, seq)
        age = now - self._t_submit[est.seq & (_RING - 1)]
        w = est.wrench
        common: dict[str, Any] = {"answered_seq": est.seq, "frame": est.frame, "version": est.version,
                                  "flags": est.flags, "sigma": est.sigma, "latency_s": est.latency_s,
                                  "degraded": self.degraded}
        if not w.finite:
            return out_type(None, "invalid", age, "unknown", stop_invalid, "the service answered a non-finite "
                            "wrench", seq, **common)
        if age > policy.hold_s:
            down = "" if self._connected else f"; {self.problem}"
            if self._connected and (d := self._distrusted) is not None and d.seq is not None and d.seq > est.seq:
                down = f"; later answers are untrusted ({_untrusted_why(d, policy)})"
            return out_type(None, "invalid", age, "unknown", stop_invalid,
                            f"last answer {age * 1e3:.1f} ms old (> hold {policy.hold_s * 1e3:g} ms){down}", seq,
                            **common)
        contact = self.thresholds.classify(w, est.sigma)
        stop = contact == "collision"
        if age > policy.fresh_s:
            why = f"holding the answer to sample {est.seq}, {age * 1e3:.1f} ms old"
            if not self._connected:
                why += f"; {self.problem}"
            elif self._rejected is not None and self._rejected.seq is not None and self._rejected.seq > est.seq:
                why += f"; sample {self._rejected.seq} rejected: {self._rejected.detail}"
            elif (d := self._distrusted) is not None and d.seq is not None and d.seq > est.seq:
                why += f"; the answer to sample {d.seq} is untrusted ({_untrusted_why(d, policy)})"
            return out_type(w, "stale", age, contact, stop, why, seq, **common)
        return out_type(w, "fresh", age, contact, stop, "", seq, **common)

    # --- negotiation (subclasses refine) ----------------------------------------------------------------------------
    async def negotiate(self, http: AsyncWrenchClient, refusal: SessionRefused | None,
                        previous: Plan | None) -> Plan:
        """The session plan: all the adapter's channels first; after a refusal naming a channel, without it.

        refusal: the service refused the previous plan's hello (None on the first try).
        """
        if previous is None:
            return Plan(self.channels, self.version)
        assert refusal is not None
        detail = refusal.detail
        bad = [c for c in previous.channels if f"'{c}'" in detail or f"{c!r}" in detail]
        if refusal.status == 404:
            return replace(previous, unsupported=f"the service has no model for {self.robot}: {detail}")
        if bad and not (set(bad) & set(self.required)):
            kept = tuple(c for c in previous.channels if c not in bad)
            return Plan(kept, previous.version, previous.notes + (f"the service's stream does not take "
                                                                  f"{', '.join(bad)}: sent without it",))
        return replace(previous, unsupported=f"the service cannot serve {self.robot}'s channels "
                                             f"({', '.join(previous.channels)}): {detail}")

    # --- the I/O thread -----------------------------------------------------------------------------------------------
    async def _io_main(self) -> None:
        self._wake = asyncio.Event()
        http = AsyncWrenchClient(self.url, framing=self.framing, timeout=self.timeout, retries=0,
                                 max_connections=max(2, self.max_in_flight))
        try:
            if self.transport == "http":
                await self._run_http(http)
            else:
                await self._run_ws(http)
        except asyncio.CancelledError:
            pass
        except Exception as exc:  # never let the I/O thread die silently: every answer says why
            log.exception("adapter I/O failed")
            self.problem = f"adapter I/O failed: {exc!r}"
            self._connected = False
        finally:
            self._connected = False
            with contextlib.suppress(Exception):
                await http.aclose()

    def _on_answer(self, ans: Estimate | Rejected) -> None:
        if isinstance(ans, Rejected):
            self.stats.rejected += 1
            self._rejected = ans
            return
        self.stats.answers += 1
        if not self.policy.trusted(ans):
            self.stats.distrusted += 1
            self._distrusted = ans
            return
        self._latest = ans

    def _on_gap(self, gap: Gap) -> None:
        self.gaps.append(gap)
        if self.on_gap is not None:
            try:
                self.on_gap(gap)
            except Exception:
                log.exception("on_gap callback failed")

    def _on_state(self, state: str) -> None:
        if state == "open":
            self._connected = True
            self._down_since = None
            self.problem = ""
            stream = self._stream
            if stream is not None and stream.info is not None:
                self.info = stream.info
                self._first_info.set()
        else:
            self._connected = False
            if self._down_since is None:
                self._down_since = time.monotonic()
            self.problem = "service unavailable: reconnecting" if state == "down" else "session closed"

    async def _next_batch(self) -> list[tuple[int, dict[str, Any]]]:
        """Wait for samples from the control thread; those older than hold_s are dropped (of no use)."""
        assert self._wake is not None
        outbox = self._outbox
        while self._running:
            self._wake.clear()
            if outbox:
                break
            self._io_waiting = True
            if not outbox:
                with contextlib.suppress(asyncio.TimeoutError):
                    await asyncio.wait_for(self._wake.wait(), 0.25)
            self._io_waiting = False
        items: list[tuple[int, dict[str, Any]]] = []
        now = time.monotonic()
        hold = self.policy.hold_s
        while outbox:
            seq, sample = outbox.popleft()
            if now - self._t_submit[seq & (_RING - 1)] > hold:
                self.stats.dropped_local += 1
                continue
            items.append((seq, sample))
        return items

    async def _drain_while_down(self, seconds: float) -> None:
        """Discard what the controller submits while there is no session (counted), for up to `seconds`."""
        end = time.monotonic() + seconds
        while self._running:
            self.stats.dropped_local += len(self._outbox)
            self._outbox.clear()
            left = end - time.monotonic()
            if left <= 0:
                return
            await asyncio.sleep(min(0.02, left))

    async def _run_ws(self, http: AsyncWrenchClient) -> None:
        refusal: SessionRefused | None = None
        plan: Plan | None = None
        delays: Any = None

        async def pause() -> None:
            nonlocal delays
            if delays is None:
                delays = self.reconnect.delays()
            await self._drain_while_down(next(delays, None) or self.reconnect.max_s)

        while self._running:
            try:
                plan = await self.negotiate(http, refusal, plan if refusal is not None else None)
            except (ServiceUnavailable, ServiceTimeout, ServiceError) as exc:
                self.problem = f"service unavailable: {exc}"
                await pause()
                continue
            self.plan = plan
            self.degraded = "; ".join(plan.notes)
            if plan.unsupported:
                self.problem = plan.unsupported
                self._first_info.set()
                log.warning("%s adapter: %s", self.robot, plan.unsupported)
                await self._drain_while_down(5.0)  # retried slowly: the service may gain a model (hot reload)
                refusal, plan = None, None
                continue
            stream = AsyncStream(self.url, self.robot, rate_hz=self.rate, channels=plan.channels,
                                 version=plan.version, payload=self.payload, framing=self.framing,
                                 deadline_s=self.deadline_s, timeout=self.timeout, reconnect=self.reconnect,
                                 on_answer=self._on_answer, on_gap=self._on_gap, on_state=self._on_state)
            self._stream = stream
            try:
                await stream.open()
            except SessionRefused as exc:
                refusal = exc
                self.problem = f"session refused: {exc}"
                self._stream = None
                continue
            except (ServiceUnavailable, ServiceTimeout) as exc:
                refusal, plan = None, None
                self.problem = f"service unavailable: {exc}"
                self._stream = None
                await pause()
                continue
            delays = None
            refusal = None
            channels = set(plan.channels) | {"t"}
            try:
                while self._running and stream.state != "closed":
                    for seq, sample in await self._next_batch():
                        await stream.send({k: v for k, v in sample.items() if k in channels}, seq)
            finally:
                self.reconnects += stream.reconnects
                if stream.error is not None:
                    self.problem = f"session ended: {stream.error}"
                    if isinstance(stream.error, SessionRefused):
                        refusal = stream.error
                await stream.close()
                self._stream = None

    async def _run_http(self, http: AsyncWrenchClient) -> None:
        """One-shot HTTP per sample, at most max_in_flight requests at once (the oldest waiting ones dropped)."""
        plan = await self._negotiate_http(http)
        self.plan = plan
        self.degraded = "; ".join(plan.notes)
        self._first_info.set()
        in_flight: set[asyncio.Task[None]] = set()
        fields = {c for c in plan.channels if c != "q"}

        async def one(seq: int, sample: dict[str, Any]) -> None:
            body = {k: v for k, v in sample.items() if k in fields}
            try:
                est = await http.estimate(self.robot, sample["q"], version=plan.version, **body)
            except ServiceError as exc:
                field = exc.detail.split(":", 1)[0]
                if exc.error == "invalid_field" and field in fields and field not in self.required:
                    fields.discard(field)  # an older service without this field: send without it, and say so
                    self.degraded = "; ".join(filter(None, (self.degraded, f"the service's estimate route does "
                                                                           f"not take {field}: sent without it")))
                self._on_answer(Rejected(seq, exc.error, exc.detail))
                return
            except (ServiceUnavailable, ServiceTimeout) as exc:
                self._on_state("down")
                self.problem = f"service unavailable: {exc}"
                return
            except Exception as exc:  # a bug here must show in the answers, not vanish in a task
                self._on_answer(Rejected(seq, "adapter", f"request failed: {exc!r}"))
                return
            self._on_state_http_ok()
            self._on_answer(replace(est, seq=seq))

        try:
            while self._running:
                batch = await self._next_batch()
                for seq, sample in batch[-self.max_in_flight:]:
                    if len(in_flight) >= self.max_in_flight:
                        self.stats.dropped_local += 1
                        continue
                    task = asyncio.get_running_loop().create_task(one(seq, sample))
                    in_flight.add(task)
                    task.add_done_callback(in_flight.discard)
                self.stats.dropped_local += max(0, len(batch) - self.max_in_flight)
        finally:
            for task in in_flight:
                task.cancel()

    def _on_state_http_ok(self) -> None:
        if not self._connected:
            self._connected = True
            self._down_since = None
            self.problem = ""

    async def _negotiate_http(self, http: AsyncWrenchClient) -> Plan:
        http_fields = ("q", "qd", "tau", "cur", "load_mass", "load_com", "fap", "g", "ft")
        kept = tuple(c for c in self.channels if c in http_fields)
        missing = [c for c in self.required if c not in kept]
        if missing:
            return Plan(kept, self.version, unsupported=f"the HTTP estimate route does not take {', '.join(missing)}")
        return Plan(kept, self.version)

    # --- controls from the control thread -----------------------------------------------------------------------------
    def _control(self, name: str, *args: Any, timeout: float = 2.0, **kw: Any) -> dict[str, Any]:
        """Run a control (payload, tare, drift, reset) on the session; blocks up to `timeout`.

        Not for the control loop's cycle: call it between cycles or from another thread.
        """
        stream, io = self._stream, self._io
        if stream is None or io is None or stream.state != "open":
            raise ServiceUnavailable(f"no open session ({self.problem or 'not connected'})")
        return io.run(getattr(stream, name)(*args, **kw), timeout)  # type: ignore[no-any-return]

    def set_payload(self, load_mass: float | None = None, load_com: Sequence[float] | None = None,
                    fap: Sequence[float] | None = None) -> dict[str, Any]:
        """Declare a new payload mid-session (kept over a resume)."""
        ack = self._control("payload", load_mass=load_mass, load_com=load_com, fap=fap)
        self.payload = {k: v for k, v in (ack.get("payload") or {}).items() if v is not None}
        return ack

    def tare(self, clear: bool = False) -> dict[str, Any]:
        return self._control("tare", clear)

    def drift(self, on: bool, time_constant_s: float | None = None) -> dict[str, Any]:
        return self._control("drift", on, time_constant_s)

    def reset(self) -> dict[str, Any]:
        return self._control("reset")

    # --- simulated controllers ---------------------------------------------------------------------------------------
    @classmethod
    def states_from_recording(cls, rec: Any, rows: Sequence[int] | None = None) -> list[StateT]:
        """The controller's state messages of a recording's rows (simulated controllers)."""
        raise NotImplementedError

    @staticmethod
    def truth_from_recording(rec: Any, rows: Sequence[int] | None = None) -> list[Wrench | None]:
        """The true wrench of each row in the adapter's output frame (None where the recording has none)."""
        if rec.wrench is None:
            return [None] * (rec.n_samples if rows is None else len(rows))
        w = rec.wrench if rows is None else rec.wrench[list(rows)]
        return [Wrench(*r) for r in w.tolist()]
