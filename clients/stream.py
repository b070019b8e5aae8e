"""WebSocket streaming sessions, asyncio (`AsyncStream`) and sync (`StreamClient`), with reconnect and resume.

```python
async with AsyncStream("http://127.0.0.1:8000", "iiwa7", rate_hz=1000, framing="msgpack") as s:
    seq = await s.send({"q": q, "tau": tau})       # pipelined: returns once sent, never waits for the answer
    answer = await s.recv(timeout=0.01)            # Estimate (or Rejected for a refused sample), in order
    est = await s.estimate({"q": q, "tau": tau})   # lock-step: send and wait for that sample's answer
    await s.payload(load_mass=1.0, load_com=[0, 0, 0.05]); await s.tare(); await s.drift(True)
```

Protocol (service/api/session.py): a hello (version, rate_hz, channels, payload, fap, g, framing), the
server's session info naming the pinned model version, then one answer per sample in order; controls are
acknowledged in order; a refused sample gets an error frame with its seq and the session stays open.

Reconnect and resume. When the connection drops (the service restarted, the network broke), the session
reconnects with `reconnect` (a `Backoff`) and opens a new session with the same settings: the same robot,
channels, rate, framing, the current payload and tool point, and the version the old session had pinned (if
the service no longer has it, the robot's default, noted in the gap). What a resume cannot carry is stated:
a stateful estimator starts again (its answers say warming_up), drift tracking restarts its reference from
the current residual; a tare is carried over by subtracting the old session's offset on the client (answers
still say tared). The samples that got no answer — sent before the drop and not answered, or sent while the
session was down (they are not queued: a late estimate is of no use to a controller) — are reported as a
`Gap` (seq range, count, duration until the new session's first answer, reason, attempts) in `gaps` and to
`on_gap`. A hello the service refuses for good (unknown robot 4404, bad hello 4422) ends the session with
`SessionRefused`; 1011 and 4503 (too many sessions, not ready) are retried.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections import OrderedDict, deque
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from clients.backoff import Backoff
from clients.errors import ServiceError, ServiceTimeout, ServiceUnavailable, SessionClosed, SessionRefused
from clients.framing import Codec
from clients.loop import LoopThread
from clients.types import Estimate, Gap, Rejected, SessionInfo, estimate_from_answer

log = logging.getLogger("wrench.clients")

#: Close codes after which a retry cannot help (the hello itself is wrong): 4000 + HTTP status.
PERMANENT_CLOSE = frozenset({4400, 4401, 4403, 4404, 4413, 4422})
DEFAULT_RECONNECT = Backoff(initial_s=0.05, factor=2.0, max_s=1.0, total_s=60.0)


def ws_url(url: str, robot: str) -> str:
    """ws://host:port/v1/robots/{robot}/stream from an http(s):// or ws(s):// base URL."""
    base = url.rstrip("/")
    if base.startswith("http://"):
        base = "ws://" + base[len("http://"):]
    elif base.startswith("https://"):
        base = "wss://" + base[len("https://"):]
    elif not base.startswith(("ws://", "wss://")):
        base = "ws://" + base
    return f"{base}/v1/robots/{robot}/stream"


def _close_info(exc: BaseException) -> tuple[int | None, str]:
    rcvd = getattr(exc, "rcvd", None)
    if rcvd is not None:
        return rcvd.code, rcvd.reason
    code = getattr(exc, "code", None)
    return (code if isinstance(code, int) else None), str(getattr(exc, "reason", "") or exc)


class AsyncStream:
    """One streaming session of one robot (asyncio); see the module docstring for the protocol and resume.

    Callbacks run on the session's event loop and must not block: on_answer(Estimate | Rejected) (when set,
    answers are handed to it instead of the `recv` queue, except those `estimate` waits for), on_gap(Gap),
    on_state(str) with "open", "down", "closed".
    """

    def __init__(self, url: str, robot: str, *, rate_hz: float | None = None, channels: Sequence[str] | None = None,
                 version: str | None = None, payload: Mapping[str, Any] | None = None,
                 fap: Sequence[float] | None = None, g: Sequence[float] | None = None, framing: str = "json",
                 drift_time_constant_s: float | None = None, timeout: float = 2.0,
                 reconnect: Backoff | None = DEFAULT_RECONNECT, queue_size: int = 1024,
                 on_answer: Callable[[Estimate | Rejected], None] | None = None,
                 on_gap: Callable[[Gap], None] | None = None, on_state: Callable[[str], None] | None = None,
                 ping_interval: float | None = 5.0, deadline_s: float | None = None):
        self.url = ws_url(url, robot)
        self.robot = robot
        self.codec = Codec(framing)
        self.timeout = timeout
        self.reconnect = reconnect
        self.on_answer = on_answer
        self.on_gap = on_gap
        self.on_state = on_state
        self.ping_interval = ping_interval
        hello: dict[str, Any] = {"type": "hello", "framing": framing}
        if version is not None:
            hello["version"] = version
        if rate_hz is not None:
            hello["rate_hz"] = float(rate_hz)
        if channels is not None:
            hello["channels"] = list(channels)
        if payload is not None:
            hello["payload"] = dict(payload)
        if fap is not None:
            hello["fap"] = list(fap)
        if g is not None:
            hello["g"] = list(g)
        if drift_time_constant_s is not None:
            hello["drift_time_constant_s"] = float(drift_time_constant_s)
        if deadline_s is not None:  # the service's default: two periods of rate_hz (0: every sample, in order)
            hello["deadline_s"] = float(deadline_s)
        self.hello = hello
        self.info: SessionInfo | None = None
        self.state = "new"
        self.error: BaseException | None = None
        self.gaps: list[Gap] = []
        self.reconnects = 0
        self.missing = 0  # samples sent whose answer never came (the service dropped it, or the session was lost)
        self.client_dropped = 0  # answers dropped from a full recv queue (nobody read them)
        self.server_dropped = 0  # the service's drop-oldest count, summed over sessions
        self.server_skipped = 0  # samples the service skipped to answer a newer one in time (deadline sessions)
        self.sent = 0
        self.answered = 0
        self._ws: Any = None
        self._seq = 0
        self._outstanding: OrderedDict[int, float] = OrderedDict()
        self._waiters: dict[int, asyncio.Future[Estimate | Rejected]] = {}
        self._controls: deque[asyncio.Future[dict[str, Any]]] = deque()
        self._queue: deque[Estimate | Rejected] = deque(maxlen=queue_size)
        self._queue_event = asyncio.Event()
        self._reader: asyncio.Task[None] | None = None
        self._resumer: asyncio.Task[None] | None = None
        self._gap: dict[str, Any] | None = None
        self._session_dropped = 0
        self._offset: list[float] | None = None  # a tare carried over a resume (client-side)
        self._tared = False
        self._tare_offset: list[float] | None = None
        self._tare_fetch = False
        self._drift = False

    # --- lifecycle ----------------------------------------------------------------------------------------------------
    async def __aenter__(self) -> AsyncStream:
        await self.open()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    @property
    def connected(self) -> bool:
        return self.state == "open"

    def _set_state(self, state: str) -> None:
        self.state = state
        if self.on_state is not None:
            try:
                self.on_state(state)
            except Exception:  # a callback's bug must not kill the session
                log.exception("on_state callback failed")

    async def open(self) -> SessionInfo:
        """Connect and say hello; raises SessionRefused, ServiceUnavailable or ServiceTimeout."""
        if self.state not in ("new", "closed"):
            raise RuntimeError(f"session already {self.state}")
        ws, info = await self._connect(self.hello)
        self._attach(ws, info)
        return info

    async def _connect(self, hello: Mapping[str, Any]) -> tuple[Any, SessionInfo]:
        from websockets.asyncio.client import connect
        from websockets.exceptions import ConnectionClosed, InvalidHandshake, InvalidURI

        try:
            ws = await asyncio.wait_for(connect(self.url, compression=None, proxy=None, open_timeout=self.timeout,
                                                ping_interval=self.ping_interval, ping_timeout=self.ping_interval,
                                                close_timeout=1.0, max_size=1 << 22, max_queue=None),
                                        self.timeout)
        except (TimeoutError, OSError, InvalidHandshake, InvalidURI, EOFError) as exc:
            raise ServiceUnavailable(f"{self.url}: {exc!r}; is the service running (wrench serve / make run)?") \
                from exc
        try:
            await ws.send(self.codec.dumps(hello).decode() if self.codec.text else self.codec.dumps(hello))
            first = self.codec.loads(await asyncio.wait_for(ws.recv(), self.timeout))
            if not isinstance(first, dict) or first.get("type") != "session":
                err = first if isinstance(first, dict) else {}
                code: int | None = None
                try:
                    await asyncio.wait_for(ws.recv(), self.timeout)
                except ConnectionClosed as exc:
                    code, _ = _close_info(exc)
                except (TimeoutError, OSError):
                    pass
                status = code - 4000 if code is not None and code >= 4000 else 400
                raise SessionRefused(status, str(err.get("error", "refused")), str(err.get("detail", first)))
            return ws, SessionInfo.of(first)
        except TimeoutError as exc:
            await ws.close()
            raise ServiceTimeout(f"{self.url}: no session info within {self.timeout:g} s of the hello") from exc
        except ConnectionClosed as exc:
            code, text = _close_info(exc)
            raise ServiceUnavailable(f"{self.url}: closed during the hello ({code} {text})") from exc
        except BaseException:
            await ws.close()
            raise

    def _attach(self, ws: Any, info: SessionInfo) -> None:
        self._ws = ws
        self.info = info
        self._session_dropped = 0
        self._set_state("open")
        self._reader = asyncio.get_running_loop().create_task(self._read(ws, info))

    async def close(self) -> None:
        if self.state == "closed":
            return
        self._set_state("closed")
        for task in (self._resumer, self._reader):
            if task is not None and task is not asyncio.current_task():
                task.cancel()
        if self._ws is not None:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self._ws.close(), 1.0)
        self._fail_pending(SessionClosed("the session was closed"))
        if self._gap is not None:
            self._finish_gap(None)
        self._queue_event.set()

    # --- samples ------------------------------------------------------------------------------------------------------
    def next_seq(self) -> int:
        self._seq += 1
        return self._seq

    async def send(self, sample: Mapping[str, Any], seq: int | None = None) -> int:
        """Send one sample (its channels as lists of numbers; `t` optional); returns its seq.

        Never waits for the answer. While the session is down and resuming, the sample is not sent and counts
        in the gap.
        """
        if seq is None:
            seq = self.next_seq()
        elif seq > self._seq:
            self._seq = seq
        state = self.state
        if state == "open":
            msg = dict(sample)
            msg["seq"] = seq
            self._outstanding[seq] = time.perf_counter()
            try:
                await self._ws.send(self.codec.frame(msg))
                self.sent += 1
            except Exception as exc:  # ConnectionClosed, OSError: the session is lost
                self._lost(f"send failed: {exc!r}")
        elif state == "down":
            self._gap_add(seq)
        else:
            raise SessionClosed(f"the session is {state}" + (f": {self.error}" if self.error else ""))
        return seq

    async def recv(self, timeout: float | None = None) -> Estimate | Rejected:
        """The next answer in order (not those `estimate` waited for); ServiceTimeout after `timeout` s."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while not self._queue:
            if self.state == "closed":
                raise SessionClosed("the session is closed" + (f": {self.error}" if self.error else ""))
            self._queue_event.clear()
            remaining = None if deadline is None else deadline - time.monotonic()
            if remaining is not None and remaining <= 0:
                raise ServiceTimeout(f"no answer within {timeout:g} s")
            try:
                await asyncio.wait_for(self._queue_event.wait(), remaining)
            except TimeoutError:
                raise ServiceTimeout(f"no answer within {timeout:g} s") from None
        return self._queue.popleft()

    async def estimate(self, sample: Mapping[str, Any], timeout: float | None = None) -> Estimate | Rejected:
        """Send one sample and wait for its answer (lock-step use)."""
        seq = self.next_seq()
        fut: asyncio.Future[Estimate | Rejected] = asyncio.get_running_loop().create_future()
        self._waiters[seq] = fut
        try:
            await self.send(sample, seq)
            if self.state != "open" and not fut.done():
                raise ServiceUnavailable("the session is down (resuming); the sample was not sent")
            return await asyncio.wait_for(fut, timeout if timeout is not None else self.timeout)
        except TimeoutError:
            raise ServiceTimeout(f"no answer to sample {seq} within {timeout or self.timeout:g} s") from None
        finally:
            self._waiters.pop(seq, None)

    # --- controls -----------------------------------------------------------------------------------------------------
    async def _control(self, msg: dict[str, Any], timeout: float | None = None) -> dict[str, Any]:
        if self.state != "open":
            raise ServiceUnavailable(f"the session is {self.state}; control {msg.get('type')!r} not sent")
        fut: asyncio.Future[dict[str, Any]] = asyncio.get_running_loop().create_future()
        self._controls.append(fut)
        try:
            await self._ws.send(self.codec.frame(msg))
        except Exception as exc:
            self._lost(f"send failed: {exc!r}")
        try:
            return await asyncio.wait_for(fut, timeout if timeout is not None else self.timeout)
        except TimeoutError:
            raise ServiceTimeout(f"no acknowledgement of {msg.get('type')!r} within "
                                 f"{timeout or self.timeout:g} s") from None

    async def payload(self, *, load_mass: float | None = None, load_com: Sequence[float] | None = None,
                      fap: Sequence[float] | None = None, timeout: float | None = None) -> dict[str, Any]:
        """Update the declared payload / tool point from the next sample on (kept over a resume)."""
        msg: dict[str, Any] = {"type": "payload"}
        if load_mass is not None:
            msg["load_mass"] = float(load_mass)
        if load_com is not None:
            msg["load_com"] = [float(x) for x in load_com]
        if fap is not None:
            msg["fap"] = [float(x) for x in fap]
        ack = await self._control(msg, timeout)
        self.hello["payload"] = {k: v for k, v in (ack.get("payload") or {}).items() if v is not None}
        self.hello.pop("fap", None)
        return ack

    async def tare(self, clear: bool = False, timeout: float | None = None) -> dict[str, Any]:
        """Declare 'no contact now': the current residual becomes the zero reference (clear=True forgets it)."""
        msg: dict[str, Any] = {"type": "tare"}
        if clear:
            msg["clear"] = True
        ack = await self._control(msg, timeout)
        if clear:
            self._tared, self._tare_offset, self._offset, self._tare_fetch = False, None, None, False
        else:
            self._tared = True
            self._offset = None
            offset = ack.get("offset")
            pending = not any(offset or [])  # tared before the first sample: the offset is set by the next one
            self._tare_offset = None if pending or offset is None else list(offset)
            self._tare_fetch = pending
        return ack

    async def drift(self, on: bool, time_constant_s: float | None = None,
                    timeout: float | None = None) -> dict[str, Any]:
        """Switch slow drift tracking (during free motion) on or off."""
        msg: dict[str, Any] = {"type": "drift", "on": bool(on)}
        if time_constant_s is not None:
            msg["time_constant_s"] = float(time_constant_s)
            self.hello["drift_time_constant_s"] = float(time_constant_s)
        ack = await self._control(msg, timeout)
        self._drift = bool(on)
        return ack

    async def reset(self, timeout: float | None = None) -> dict[str, Any]:
        """Forget the estimator state, tare and drift reference of the session."""
        ack = await self._control({"type": "reset"}, timeout)
        self._tared, self._tare_offset, self._offset, self._drift, self._tare_fetch = False, None, None, False, False
        return ack

    # --- the reader ---------------------------------------------------------------------------------------------------
    async def _read(self, ws: Any, info: SessionInfo) -> None:
        loads = self.codec.loads
        now = time.perf_counter
        outstanding = self._outstanding
        frame, robot, kind, sid = info.frame, info.robot or self.robot, info.kind, info.session_id
        try:
            async for data in ws:
                t = now()
                if self._ws is not ws:  # given up after a failed send: what it still had buffered would
                    return  # be answered without send times and would close the open gap as if resumed
                msg = loads(data)
                typ = msg.get("type") if isinstance(msg, dict) else None
                if typ == "answer":
                    seq = msg.get("seq")
                    t_sent = outstanding.pop(seq, None)
                    while outstanding:  # answers come in order: older outstanding samples were dropped
                        first = next(iter(outstanding))
                        if seq is None or first >= seq:
                            break
                        del outstanding[first]
                        self.missing += 1
                        self._skipped_waiter(first)
                    self.server_skipped += int(msg.get("skipped", 0))
                    dropped = int(msg.get("dropped", 0))
                    if dropped > self._session_dropped:
                        self.server_dropped += dropped - self._session_dropped
                        self._session_dropped = dropped
                    ans: Estimate | Rejected = estimate_from_answer(
                        msg, t - t_sent if t_sent is not None else float("nan"), frame=frame, robot=robot,
                        kind=kind, session_id=sid, offset=self._offset)
                    self.answered += 1
                    if self._gap is not None:
                        self._finish_gap(info)
                    if self._tare_fetch and msg.get("tared"):
                        self._tare_fetch = False
                        asyncio.get_running_loop().create_task(self._fetch_offset())
                    self._deliver(seq, ans)
                elif typ == "skipped":  # no estimate in time for these samples: an honest "none"
                    seq = msg.get("seq")
                    self.server_skipped += int(msg.get("count", 1))
                    while outstanding:  # counted missing, as a dropped answer; a lock-step waiter is told
                        first = next(iter(outstanding))
                        if seq is None or first > seq:
                            break
                        del outstanding[first]
                        self.missing += 1
                        self._skipped_waiter(first)
                elif typ == "error":
                    seq = msg.get("seq")
                    err = Rejected(seq, str(msg.get("error", "")), str(msg.get("detail", "")))
                    if seq is not None and seq in outstanding:
                        t_sent = outstanding.pop(seq)
                        err = Rejected(seq, err.error, err.detail, t - t_sent)
                        self._deliver(seq, err)
                    elif self._controls:
                        fut = self._controls.popleft()
                        if not fut.done():
                            fut.set_exception(ServiceError(400, err.error, err.detail))
                    else:
                        log.warning("error frame from the service: %s: %s", err.error, err.detail)
                elif typ == "ack":
                    if self._controls:
                        fut = self._controls.popleft()
                        if not fut.done():
                            fut.set_result(msg)
                    if msg.get("control") == "payload" and self._tared and msg.get("tared"):
                        offset = msg.get("offset")
                        if any(offset or []):
                            self._tare_offset = list(offset)
            reason = f"closed by the service ({ws.close_code} {ws.close_reason or ''})".strip()
        except asyncio.CancelledError:
            raise
        except Exception as exc:
            reason = f"connection lost: {exc!r}"
        if self._ws is ws:
            self._lost(reason)

    async def _fetch_offset(self) -> None:
        """A tare set before the first sample: learn its offset (an empty payload control acknowledges it)."""
        with contextlib.suppress(Exception):
            await self._control({"type": "payload"})

    def _skipped_waiter(self, seq: int) -> None:
        """A lock-step `estimate` waiting for a sample the service skipped gets a Rejected, not a timeout.

        (Callbacks and `recv` see no frame for it: like a dropped answer it is counted in `missing`, and
        `server_skipped` says the service skipped it to answer a newer sample within its deadline.)
        """
        waiter = self._waiters.pop(seq, None)
        if waiter is not None and not waiter.done():
            waiter.set_result(Rejected(seq, "skipped", "no estimate within the sample's deadline on the service; "
                                                       "send the next sample"))

    def _deliver(self, seq: Any, ans: Estimate | Rejected) -> None:
        waiter = self._waiters.pop(seq, None) if seq is not None else None
        if waiter is not None:
            if not waiter.done():
                waiter.set_result(ans)
            return
        if self.on_answer is not None:
            try:
                self.on_answer(ans)
            except Exception:
                log.exception("on_answer callback failed")
            return
        if len(self._queue) == self._queue.maxlen:
            self.client_dropped += 1
        self._queue.append(ans)
        self._queue_event.set()

    # --- loss, gap, resume --------------------------------------------------------------------------------------------
    def _fail_pending(self, exc: BaseException) -> None:
        for waiter in list(self._waiters.values()):
            if not waiter.done():
                waiter.set_exception(exc)
        self._waiters.clear()
        while self._controls:
            fut = self._controls.popleft()
            if not fut.done():
                fut.set_exception(exc)

    def _lost(self, reason: str) -> None:
        if self.state != "open":
            return
        ws, self._ws = self._ws, None
        if ws is not None:
            asyncio.get_running_loop().create_task(self._quiet_close(ws))
        seqs = list(self._outstanding)
        self._outstanding.clear()
        self.missing += len(seqs)
        info = self.info
        self._gap = {"first": seqs[0] if seqs else None, "last": seqs[-1] if seqs else None, "n": len(seqs),
                     "started": time.monotonic(), "reason": reason, "old_session": info.session_id if info else None,
                     "old_version": info.version if info else None, "attempts": 0, "notes": []}
        self._fail_pending(ServiceUnavailable(f"the session was lost: {reason}"))
        if self.reconnect is None or self.reconnect.attempts == 0:
            self.error = ServiceUnavailable(f"the session was lost ({reason}) and reconnecting is off")
            self._set_state("closed")
            self._finish_gap(None)
            self._queue_event.set()
            return
        self._set_state("down")
        self._resumer = asyncio.get_running_loop().create_task(self._resume())

    @staticmethod
    async def _quiet_close(ws: Any) -> None:
        with contextlib.suppress(Exception):
            await asyncio.wait_for(ws.close(), 1.0)

    def _gap_add(self, seq: int) -> None:
        gap = self._gap
        if gap is None:
            return
        if gap["first"] is None:
            gap["first"] = seq
        gap["last"] = seq
        gap["n"] += 1
        self.missing += 1

    def _finish_gap(self, new: SessionInfo | None) -> None:
        gap, self._gap = self._gap, None
        if gap is None:
            return
        g = Gap(first_seq=gap["first"], last_seq=gap["last"], n_samples=gap["n"], started=gap["started"],
                duration_s=time.monotonic() - gap["started"], reason=gap["reason"],
                old_session=gap["old_session"], new_session=None if new is None else new.session_id,
                old_version=gap["old_version"], new_version=None if new is None else new.version,
                reconnect_attempts=gap["attempts"], tare_restored=self._offset is not None,
                notes=tuple(gap["notes"]))
        self.gaps.append(g)
        if self.on_gap is not None:
            try:
                self.on_gap(g)
            except Exception:
                log.exception("on_gap callback failed")

    def resume_hello(self) -> dict[str, Any]:
        hello = dict(self.hello)
        if self.info is not None and self.info.version:
            hello["version"] = self.info.version  # keep the pinned model
        return hello

    async def _resume(self) -> None:
        assert self.reconnect is not None and self._gap is not None
        gap = self._gap
        hello = self.resume_hello()
        old = self.info
        last_error: BaseException | None = None
        for delay in self.reconnect.delays():
            await asyncio.sleep(delay)
            if self.state != "down":
                return
            gap["attempts"] += 1
            try:
                ws, info = await self._connect(hello)
            except SessionRefused as exc:
                last_error = exc
                if exc.status == 404 and "version" in hello and hello.get("version") != self.hello.get("version"):
                    gap["notes"].append(f"pinned version {hello['version']} is no longer served: {exc.detail}; "
                                        "resumed on the robot's default")
                    hello.pop("version")
                    continue
                if 4000 + exc.status in PERMANENT_CLOSE:
                    break
                continue
            except (ServiceUnavailable, ServiceTimeout) as exc:
                last_error = exc
                continue
            if self.state != "down":
                await self._quiet_close(ws)
                return
            self.reconnects += 1
            if info.stateful:
                gap["notes"].append("stateful estimator: the new session starts again (warming_up)")
            if old is not None and info.version != old.version and not any("no longer" in n for n in gap["notes"]):
                gap["notes"].append(f"version {old.version} -> {info.version}")
            self._attach(ws, info)
            if self._drift:
                gap["notes"].append("drift tracking restarted from the current residual")
                self._offset = None
                with contextlib.suppress(Exception):
                    await self._control({"type": "drift", "on": True})
            elif self._tared:
                if self._tare_offset is not None:
                    self._offset = list(self._tare_offset)
                else:
                    gap["notes"].append("the tare's offset was unknown: re-taring on the new session")
                    with contextlib.suppress(Exception):
                        await self.tare()
            return
        self.error = last_error or ServiceUnavailable("reconnecting gave up")
        log.warning("session of %s not resumed: %s", self.robot, self.error)
        self._set_state("closed")
        self._finish_gap(None)
        self._queue_event.set()


class StreamClient:
    """The synchronous streaming client: an `AsyncStream` run on a private event loop thread.

    Every method blocks at most its timeout. For a control loop use an adapter (`clients.adapters`): it never
    blocks the loop at all.
    """

    def __init__(self, url: str, robot: str, **kw: Any):
        self._loop = LoopThread(f"wrench-stream-{robot}")
        self.timeout = float(kw.get("timeout", 2.0))

        async def make() -> AsyncStream:
            return AsyncStream(url, robot, **kw)

        self.stream: AsyncStream = self._loop.run(make(), 5.0)

    def __enter__(self) -> StreamClient:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _run(self, coro: Any, timeout: float | None = None) -> Any:
        return self._loop.run(coro, (timeout if timeout is not None else self.timeout) + 1.0)

    def open(self) -> SessionInfo:
        return self._run(self.stream.open(), self.timeout * 2)  # type: ignore[no-any-return]

    def close(self) -> None:
        try:
            self._run(self.stream.close(), 2.0)
        finally:
            self._loop.stop()

    @property
    def info(self) -> SessionInfo | None:
        return self.stream.info

    @property
    def gaps(self) -> list[Gap]:
        return self.stream.gaps

    def send(self, sample: Mapping[str, Any]) -> int:
        return self._run(self.stream.send(sample))  # type: ignore[no-any-return]

    def recv(self, timeout: float | None = None) -> Estimate | Rejected:
        t = self.timeout if timeout is None else timeout
        return self._run(self.stream.recv(t), t)  # type: ignore[no-any-return]

    def estimate(self, sample: Mapping[str, Any], timeout: float | None = None) -> Estimate | Rejected:
        t = self.timeout if timeout is None else timeout
        return self._run(self.stream.estimate(sample, t), t)  # type: ignore[no-any-return]

    def payload(self, **kw: Any) -> dict[str, Any]:
        return self._run(self.stream.payload(**kw))  # type: ignore[no-any-return]

    def tare(self, clear: bool = False) -> dict[str, Any]:
        return self._run(self.stream.tare(clear))  # type: ignore[no-any-return]

    def drift(self, on: bool, time_constant_s: float | None = None) -> dict[str, Any]:
        return self._run(self.stream.drift(on, time_constant_s))  # type: ignore[no-any-return]

    def reset(self) -> dict[str, Any]:
        return self._run(self.stream.reset())  # type: ignore[no-any-return]
