"""Latency-bounded streaming: every sample has a deadline, and a session that falls behind answers its newest.

A controller ticking at 1 kHz needs the newest estimate or an honest "none", never one from samples that waited
seconds in a socket buffer. So a session with a deadline (the hello's `deadline_s`, default two periods of its
`rate_hz`) runs two tasks:

- a reader that takes every frame off the transport as soon as it arrives, stamps it with the server's clock
  (`t_read`) and puts it in the session's inbox (controls and bad frames too, in order);
- a worker that takes the inbox in order and, for each sample, decides before estimating it:
  * a newer sample is waiting and this one could not be answered by its deadline (`now + cycle + window >
    t_read + deadline`, `cycle` the session's recent estimate time without batching waits, `window` the
    cross-session batching window when the session's samples are batched, `service.api.batcher`): the sample is
    **skipped**, never estimated;
  * it is the newest and already past its deadline (the loop was held up): it is **late**; a
    `{"type": "skipped", "seq", "count", "age_us"}` frame answers it and the ones skipped before it, no estimate;
  * a sample batched with other sessions' waits at most the batching window and never past its deadline (the
    batcher runs the batch at the earliest deadline of its samples); the answer's `wait_us` includes that wait;
  * otherwise it is estimated and answered; the answer's `skipped` counts the samples skipped since the previous
    answer, `age_us` is the time from `t_read` to the answer being handed to the transport.

  So an estimate starts no later than the sample's deadline, and no answer is sent older than its deadline plus
  one estimate (the worker hands each answer to the transport itself, right after estimating it: answers never
  wait in a queue of ours).
- A stateful model steps through up to `fold_max` of the skipped samples before the newest, in one batched call
  (its state sees every sample, in order, as if none was skipped); skipped samples beyond that are a gap in its
  state, counted in the answer's `state_gap`.
- A slow consumer: while the transport's send blocks, nothing is estimated; the samples that arrive meanwhile
  are superseded by the newest (skipped, counted), so what the client finally reads is the answer to the newest
  sample, at most one answer behind. The inbox holds at most `queue_size` samples (older ones are skipped as they
  come) and `queue_size` controls (more: the session is closed, code 1008).
- A transport whose send never blocks while it has room (`send_now`, the lean port's picows buffer) gets the
  frames of a sample the reader handled itself right from the reader, with no task switch; the sender takes over
  (and sends with the transport's waiting send) as soon as the transport pushes back, after a long estimate (its
  drain), or while more frames wait in the transport (`waiting`: the sender picks among them by the skip rule).

A session with no deadline (no `rate_hz` and no `deadline_s`, or `deadline_s: 0`) keeps the lossless protocol:
every sample is estimated in order and the answers wait in a bounded queue (`service.api.outqueue`).

Metrics: `wrench_samples_skipped_total`, `wrench_samples_late_total`, and `wrench_stream_sample_seconds` (the
answers' age).
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections import deque
from typing import Any

from service.api.errors import reason
from service.errors import WrenchError

log = logging.getLogger("wrench.api")

SAMPLE, CONTROL, ERROR = 0, 1, 2
#: Smoothing of the estimate-cycle time the skip rule predicts with (weight of the newest cycle).
CYCLE_WEIGHT = 0.25
#: After a long estimate the sender yields to the loop until this many turns in a row brought no new frame (at
#: most DRAIN_MAX_TURNS), so that the frames that arrived during it are read and stamped before the next pick:
#: asyncio runs I/O callbacks after the callbacks already ready, the reader wakes a turn after its frame is
#: queued, and some transports take a turn or two per frame.
DRAIN_TURNS = 3
DRAIN_MAX_TURNS = 256


class InboxOverflow(Exception):
    """More controls waiting than `queue_size`: the client floods the session."""


_REASONS: dict[type, str] = {}


def reason_of(exc: BaseException) -> str:
    """`service.api.errors.reason`, remembered per error class (the streams refuse the same few per sample)."""
    if getattr(exc, "reason_name", None) is not None:
        return reason(exc)
    cls = type(exc)
    r = _REASONS.get(cls)
    if r is None:
        r = _REASONS[cls] = reason(exc)
    return r


def error_frame(exc: BaseException, seq: Any = None) -> dict[str, Any]:
    if isinstance(exc, WrenchError):
        return {"type": "error", "seq": seq, "error": reason_of(exc), "detail": str(exc)}
    return {"type": "error", "seq": seq, "error": "internal", "detail": "internal error; the sample was not "
            "estimated and the session stays open (see the server log)"}


class Realtime:
    """The inbox, the skip rule and the sender of one latency-bounded session (transport-independent).

    `offer` is the reader's side (never blocks on the transport), `run` the sender's task: the only caller of
    `send`. A sample is estimated by whichever side finds the session idle: the reader itself when nothing waits
    (its stamp and its deadline check microseconds apart), else the sender between two sends.

    `send_now` (optional): hands one frame to the transport at once and returns True, or returns False (nothing
    sent) when the transport pushes back or is closed; `waiting` (with it): whether frames the reader has not taken
    yet wait in the transport. With both, the reader sends the frames of what it handled itself.
    """

    def __init__(self, session: Any, limit: int, fold_max: int, send: Any, send_now: Any = None,
                 waiting: Any = None):
        self.session = session
        self.send = send  # async callable: hands one frame (a dict) to the transport
        self.send_now: Any = send_now if waiting is not None else None
        self.waiting: Any = waiting
        self.deadline: float = session.deadline_s
        self.limit = limit
        self.stateful = bool(session.estimator.stateful)
        self.fold_max = fold_max if self.stateful else 0
        self.items: deque[tuple[int, Any, float]] = deque()
        self.outbox: deque[tuple[dict[str, Any], float | None]] = deque()
        self.n_samples = 0
        self.n_controls = 0
        self.busy = False  # a sample or control is being handled, or frames are being sent
        self.waiter: asyncio.Future[None] | None = None
        self.closed = False
        self.overflow: str | None = None
        self.cycle = 0.0  # recent estimate time, s
        self.long_cycle = False
        self.skipped = 0  # samples skipped since the last answer or skipped frame
        self.fold: deque[dict[str, Any]] = deque(maxlen=max(self.fold_max, 1))
        self.n_answers = 0
        self.n_pushed = 0

    # --- the reader's side ------------------------------------------------------------------------------------------
    async def offer(self, kind: int, obj: Any, t_read: float) -> None:
        """Hand one frame over; when the session is idle, handle it right here (the sender only sends it)."""
        if self.closed:
            return
        if kind == SAMPLE:
            self.session.metrics.received(t_read)
        if self.busy or self.items:
            self.push(kind, obj, t_read)
            return
        self.busy = True
        try:
            if kind == SAMPLE:
                await self._sample(obj, t_read, False)
            elif kind == CONTROL:
                self._control(obj)
            else:
                self.outbox.append((obj, None))
        finally:
            if self.send_now is None or not self._flush_now():
                self._wake()  # the sender sends the outbox and clears busy

    def push(self, kind: int, obj: Any, t_read: float) -> None:
        if kind == SAMPLE:
            if self.n_samples >= self.limit:
                self._drop_oldest_sample()
            self.n_samples += 1
        elif kind == CONTROL:
            if self.n_controls >= self.limit:
                self.overflow = f"more than {self.limit} control messages waiting: send fewer controls"
                self.close()
                return
            self.n_controls += 1
        self.items.append((kind, obj, t_read))
        self.n_pushed += 1
        self._wake()

    def _drop_oldest_sample(self) -> None:
        for i, item in enumerate(self.items):
            if item[0] == SAMPLE:
                del self.items[i]
                self.n_samples -= 1
                self._skip(item[1])
                return

    def close(self) -> None:
        self.closed = True
        self._wake()

    def _wake(self) -> None:
        w = self.waiter
        if w is not None and not w.done():
            w.set_result(None)

    # --- handling ---------------------------------------------------------------------------------------------------
    def _skip(self, obj: Any) -> None:
        # A skipped sample is still checked: a bad one gets its error frame (nothing bad passes unanswered) and
        # is neither counted as skipped nor folded into a stateful model's state.
        problem = self.session.check(obj)
        if problem is not None:
            self.session.state.metrics.error(reason_of(problem))
            seq = obj.get("seq") if isinstance(obj, dict) else None
            self.outbox.append((error_frame(problem, seq if type(seq) is int else None), None))
            return
        self.skipped += 1
        self.session.metrics.n_skipped += 1
        if self.fold_max:
            self.fold.append(obj)

    def _control(self, obj: dict[str, Any]) -> None:
        session = self.session
        try:
            frame = session.control(obj)
        except WrenchError as exc:
            session.state.metrics.error(reason_of(exc))
            frame = error_frame(exc)
        self.fold.clear()  # a payload change: earlier samples were measured under the old one
        self.outbox.append((frame, None))

    async def _sample(self, obj: dict[str, Any], t_read: float, newer: bool) -> None:
        """Skip, answer as late, or estimate one sample (`newer`: a newer one waits in the inbox)."""
        session = self.session
        now = time.perf_counter
        deadline = self.deadline
        t0 = now()
        batcher = session.batcher
        # a cross-session batch may hold the estimate back by up to its collection window: the skip rule counts it
        window = batcher.window_s if batcher is not None and batcher.active else 0.0
        if newer and t0 + self.cycle + window > t_read + deadline:
            self._skip(obj)  # superseded: a newer sample waits, this one would miss its deadline
            return
        seq = obj.get("seq")
        seq = seq if type(seq) is int else None
        if t0 > t_read + deadline:  # the newest, and already late: an honest "none"
            problem = session.check(obj)
            if problem is not None:  # a bad sample gets its error, late or not
                session.state.metrics.error(reason_of(problem))
                self.outbox.append((error_frame(problem, seq), None))
                return
            session.metrics.n_late += 1
            count = self.skipped + 1
            self.skipped = 0
            self.fold.clear()
            self.outbox.append(({"type": "skipped", "seq": seq, "count": count, "age_us": 0.0}, t_read))
            return
        folded = 0
        try:
            if self.fold:
                earlier = list(self.fold)
                self.fold.clear()
                answer, folded = await session.sample_folded(earlier, obj, t_read)
            else:
                answer = await session.sample_async(obj, t_read)
        except WrenchError as exc:
            session.state.metrics.error(reason_of(exc))
            self.outbox.append((error_frame(exc, seq), None))
            return
        except Exception:
            log.exception("streaming sample failed")
            session.state.metrics.error("internal")
            self.outbox.append((error_frame(RuntimeError(), seq), None))
            return
        answer["skipped"] = self.skipped
        if self.stateful:
            answer["state_gap"] = self.skipped - folded
        self.skipped = 0
        waited = session.batch_wait_s  # in the batching window (0 when the sample was estimated alone)
        answer["wait_us"] = (t0 - t_read + waited) * 1e6
        self.n_answers += 1
        self.outbox.append((answer, t_read))
        cycle = now() - t0 - waited  # the estimate's own time; the window is added by the skip rule
        self.cycle += CYCLE_WEIGHT * (cycle - self.cycle) if self.n_answers > 1 else cycle
        self.long_cycle = cycle > deadline / 4

    async def _flush(self) -> None:
        """Send what waits in the outbox; an answer's age is stamped as it is handed to the transport."""
        outbox = self.outbox
        sm = self.session.metrics
        period = self.session.period
        now = time.perf_counter
        while outbox:
            frame, t_read = outbox.popleft()
            if t_read is None:
                await self.send(frame)
                continue
            age = now() - t_read
            frame["age_us"] = age * 1e6
            await self.send(frame)
            if frame["type"] == "answer":
                sm.sent(age, period)

    def _flush_now(self) -> bool:
        """The reader sends the outbox itself (`_flush` without waiting); True: all sent and the session idle.

        False, the sender's turn: the transport pushed back (the sender waits for it), a long estimate (the sender
        drains what arrived meanwhile), newer frames wait in the transport (the sender picks among them), closed.
        """
        if self.long_cycle or self.closed:
            return False
        outbox = self.outbox
        send_now = self.send_now
        now = time.perf_counter
        while outbox:
            frame, t_read = outbox[0]
            if t_read is None:
                if not send_now(frame):
                    return False
            else:
                age = now() - t_read
                frame["age_us"] = age * 1e6
                if not send_now(frame):
                    return False  # restamped when the sender sends it
                if frame["type"] == "answer":
                    self.session.metrics.sent(age, self.session.period)
            outbox.popleft()
        if self.items or self.waiting():
            return False
        self.busy = False
        return True

    async def _drain(self) -> None:
        """Let the reader take (and stamp) what arrived during a long estimate before the next pick."""
        if not self.long_cycle:
            await asyncio.sleep(0)
            return
        self.long_cycle = False
        quiet = 0
        for _ in range(DRAIN_MAX_TURNS):
            n = self.n_pushed
            await asyncio.sleep(0)
            quiet = quiet + 1 if self.n_pushed == n else 0
            if quiet >= DRAIN_TURNS or self.closed:
                return

    # --- the sender -------------------------------------------------------------------------------------------------
    async def run(self) -> None:
        """The sender's task: sends the frames the reader made, handles what waits, until the reader closes."""
        items = self.items
        loop = asyncio.get_running_loop()
        while True:
            if self.outbox:
                await self._flush()
                await self._drain()
                continue
            if items:
                self.busy = True
                kind, obj, t_read = items.popleft()
                if kind == CONTROL:
                    self.n_controls -= 1
                    self._control(obj)
                elif kind == ERROR:
                    self.outbox.append((obj, None))
                else:
                    self.n_samples -= 1
                    self.long_cycle = False
                    await self._sample(obj, t_read, self.n_samples > 0)
                    await self._flush()
                    await self._drain()
                continue
            if self.closed:
                return
            self.busy = False
            self.waiter = loop.create_future()
            await self.waiter
            self.waiter = None
