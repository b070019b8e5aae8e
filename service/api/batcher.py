"""Cross-session micro-batching of streamed samples on a short tick, for bundles with a stateless estimator.

A batched estimate costs far less per sample than single ones (numpy and Pinocchio per-call overheads are paid
once: benchmarks/RESULTS.md, "Streaming"), but staggered 1 kHz controllers rarely have samples ready in the same
event-loop turn. So the first sample that arrives for a bundle opens a collection window (`batch_window_us`,
default 150 µs, stated in the session info, the `wrench_batch_window_seconds` gauge, and observed by the
`wrench_batch_size` and `wrench_batch_wait_seconds` histograms); the batch is estimated when

- as many samples wait as sessions of the bundle are open (everyone has sent: no reason to wait longer), or
- the window ends (a timer the event loop waits on: `service.api.ticktimer`, a timerfd with microsecond
  resolution, since `loop.call_at` has whole milliseconds under uvloop; no polling), or
- the earliest deadline of a waiting sample comes (the window never makes a sample's estimate start after its
  deadline: `service.api.realtime`'s guarantee holds).

A window of 0 batches only the samples ready in the same loop turn. A lone session never waits (it calls its
estimator directly). Stateful estimators (Kalman filters, sequence windows) keep per-session state and are never
batched across sessions (sessions of those bundles take no batcher).

Numbers are unchanged: estimators compute each row of a batch independently (the tests compare streamed
answers with `estimate` on each sample alone, bit for bit). Only samples with the same set of channels are
batched together; a batch whose estimate fails is retried one sample at a time, so one bad sample fails alone.
"""

from __future__ import annotations

import asyncio
import math
import time
from typing import Any

import numpy as np

from service.api.metrics import BatchedHistogram
from service.api.ticktimer import TickTimer
from service.estimators.base import JointInputs, WrenchEstimate

_FIELDS = tuple(JointInputs.__dataclass_fields__)
#: Batching observations counted locally before they are added to the Prometheus histograms (or every second).
METRICS_FLUSH_EVERY = 256

Result = tuple[WrenchEstimate, int, float]  # (estimate, row of this sample, seconds it waited in the window)


def _signature(inputs: JointInputs) -> tuple[bool, ...]:
    d = inputs.__dict__
    return tuple(d[f] is None for f in _FIELDS)


class Batcher:
    """One per bundle: sessions `submit` 1-sample inputs and await (estimate, row, waited seconds)."""

    def __init__(self, bundle: Any, window_s: float = 0.0, metrics: Any = None):
        self.bundle = bundle
        self.window_s = float(window_s)
        self.sessions = 0  # open sessions of this bundle (ServiceState.acquire_batcher / release_batcher)
        self._pending: list[tuple[JointInputs, asyncio.Future[Result], float]] = []
        self._tick: TickTimer | None = None
        self._soon = False  # a window-0 flush is scheduled for the next loop turn
        self._flush_at = math.inf  # time.perf_counter when the open window's batch runs
        self.batches = 0  # estimates of more than one sample
        self.batched_samples = 0
        self.flushes = 0  # windows closed (any size)
        estimate = getattr(bundle, "estimate", None)
        self._estimate = estimate if estimate is not None else bundle.estimator.estimate
        self._size_h: BatchedHistogram | None = None
        self._wait_h: BatchedHistogram | None = None
        if metrics is not None:
            robot = str(getattr(bundle, "robot_id", None) or bundle.robot.id)
            kind = str(bundle.manifest.kind)
            self._size_h = BatchedHistogram(metrics.batch_size.labels(robot, kind))
            self._wait_h = BatchedHistogram(metrics.batch_wait_seconds.labels(robot, kind))
        self._observed = 0
        self._last_metrics_flush = time.perf_counter()

    @property
    def active(self) -> bool:
        """Batch only when more than one session shares this stateless estimator."""
        return self.sessions > 1 and not self.bundle.estimator.stateful

    def submit(self, inputs: JointInputs, latest_start: float | None = None) -> asyncio.Future[Result]:
        """Queue one sample for the next batch; `latest_start` (time.perf_counter) is when its estimate must start.

        The first sample of a batch opens the window; the batch runs when every session has sent, when the
        window ends or at the earliest `latest_start` of its samples, whichever comes first.
        """
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[Result] = loop.create_future()
        now = time.perf_counter()
        pending = self._pending
        pending.append((inputs, fut, now))
        if len(pending) >= self.sessions:
            self._flush()  # everyone has sent: waiting longer gains nothing
            return fut
        if self.window_s <= 0:
            if not self._soon:
                self._soon = True
                loop.call_soon(self._flush_soon)
            return fut
        flush_at = now + self.window_s if len(pending) == 1 else self._flush_at
        if latest_start is not None:
            flush_at = min(flush_at, latest_start)
        if flush_at < self._flush_at:
            self._flush_at = flush_at
            tick = self._tick
            if tick is None or tick.loop is not loop:
                if tick is not None:
                    tick.close()
                tick = self._tick = TickTimer(loop, self._flush)
            # Re-arming replaces the previous expiry, so the timer only ever fires for the open window (a batch
            # flushed early leaves it armed: its expiry then finds nothing pending, or the next window re-arms).
            tick.arm(flush_at - now)
        return fut

    def _flush_soon(self) -> None:
        self._soon = False
        self._flush()

    def _flush(self) -> None:
        self._flush_at = math.inf
        items, self._pending = self._pending, []
        if not items:
            return
        t_start = time.perf_counter()
        self.flushes += 1
        self._observe(items, t_start)
        groups: dict[tuple[bool, ...], list[tuple[JointInputs, asyncio.Future[Result], float]]] = {}
        for item in items:
            groups.setdefault(_signature(item[0]), []).append(item)
        for group in groups.values():
            if len(group) > 1:
                try:
                    est = self._estimate(concat_inputs([g[0] for g in group]))
                except Exception:  # one bad sample must not fail the others: retry one by one
                    pass
                else:
                    self.batches += 1
                    self.batched_samples += len(group)
                    for i, (_, fut, t_sub) in enumerate(group):
                        if not fut.done():
                            fut.set_result((est, i, t_start - t_sub))
                    continue
            for inputs, fut, t_sub in group:
                try:
                    one = self._estimate(inputs)
                except Exception as exc:  # the waiter turns it into an error frame
                    if not fut.done():
                        fut.set_exception(exc)
                else:
                    if not fut.done():
                        fut.set_result((one, 0, t_start - t_sub))

    def _observe(self, items: list[tuple[JointInputs, asyncio.Future[Result], float]], t_start: float) -> None:
        size_h, wait_h = self._size_h, self._wait_h
        if size_h is None or wait_h is None:
            return
        size_h.observe(len(items))
        for item in items:
            wait_h.observe(t_start - item[2])
        self._observed += 1
        if self._observed >= METRICS_FLUSH_EVERY or t_start - self._last_metrics_flush > 1.0:
            self.flush_metrics()

    def flush_metrics(self) -> None:
        """Add the locally counted batch sizes and waits to the Prometheus histograms."""
        self._observed = 0
        self._last_metrics_flush = time.perf_counter()
        if self._size_h is not None and self._wait_h is not None:
            self._size_h.flush()
            self._wait_h.flush()

    def close(self) -> None:
        """The last session of the bundle has ended: record what the metrics still count locally."""
        self.flush_metrics()
        if self._tick is not None:
            self._tick.close()
            self._tick = None


def concat_inputs(parts: list[JointInputs]) -> JointInputs:
    """Rows of several JointInputs of the same channels, in order, as one (no per-field checks)."""
    values: dict[str, Any] = {}
    first = parts[0].__dict__
    for f in _FIELDS:
        values[f] = None if first[f] is None else np.concatenate([p.__dict__[f] for p in parts])
    out = object.__new__(JointInputs)
    out.__dict__.update(values)
    return out
