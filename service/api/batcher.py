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

Where it pays (`batch_models: measured`, the default): a batch is not cheaper for every model. The single-sample
path of an estimator may share work with the contact stage (one Jacobian and SVD for both) that a row of a batch
cannot, so once per loaded model (at startup for each robot's active model, `ServiceState.measure_batching`;
for another version when its first session opens) `batch_saving` times its estimator plus contact stage for one
sample alone and per sample of a batch of `GAIN_BATCH` (least of `GAIN_REPEATS` interleaved runs each,
after `GAIN_WARMUP` untimed runs, `GAIN_BUDGET_S` at most after three; once per loaded model); only a model
whose batch saves at least `MIN_SAVING_S` per sample is batched: a batched sample also pays for its future, its
wake-up and its answer's checks on a row of the batch (iiwa7 pfem-1, 2026-12-25: a batched sample cost 24-55 µs
more CPU than one alone while its estimate and contact stage measured 6-19 µs cheaper, so about 30-75 µs of other
costs; benchmarks/RESULTS.md "Cross-session batching"). The
others answer every sample alone and their sessions state a window of 0. The saving is the
`wrench_batch_saving_seconds` gauge.

Numbers are unchanged: estimators compute each row of a batch independently (the tests compare streamed
answers with `estimate` on each sample alone, bit for bit). Only samples with the same set of channels are
batched together; a batch whose estimate fails is retried one sample at a time, so one bad sample fails alone.
"""

from __future__ import annotations

import asyncio
import math
import time
import weakref
from typing import Any

import numpy as np

from service.api.metrics import BatchedHistogram
from service.api.ticktimer import TickTimer
from service.estimators.base import JointInputs, WrenchEstimate

_FIELDS = tuple(JointInputs.__dataclass_fields__)
#: Batching observations counted locally before they are added to the Prometheus histograms (or every second).
METRICS_FLUSH_EVERY = 256
#: The measurement of whether batching pays: batch size, repeats (the least time of each counts) and the least
#: saving per sample (s) of the estimate and contact stage in a batch for which a model is batched.
GAIN_BATCH = 8
GAIN_REPEATS = 15
MIN_SAVING_S = 50e-6
GAIN_BUDGET_S = 0.1
GAIN_WARMUP = 3

Result = tuple[WrenchEstimate, int, float]  # (estimate, row of this sample, seconds it waited in the window)


def _signature(inputs: JointInputs) -> tuple[bool, ...]:
    d = inputs.__dict__
    return tuple(d[f] is None for f in _FIELDS)


class Batcher:
    """One per bundle: sessions `submit` 1-sample inputs and await (estimate, row, waited seconds)."""

    def __init__(self, bundle: Any, window_s: float = 0.0, metrics: Any = None, probe: JointInputs | None = None,
                 clock: Any = time.perf_counter, batch: bool = True):
        """A bundle's batcher; `probe`: one sample to measure whether batching pays with (None: it does).

        `batch` False: never batch (the sessions are still counted).
        """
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
        self.stateless = batch and not bundle.estimator.stateful
        self.saving_s: float | None = None  # measured: a sample alone minus a sample of a batch, s
        if probe is not None and self.stateless:
            self.saving_s = measured_saving(bundle, probe, clock)
            if metrics is not None:
                metrics.batch_saving_seconds.labels(robot, kind).set(self.saving_s)
        self.pays = self.stateless and (self.saving_s is None or self.saving_s >= MIN_SAVING_S)

    @property
    def active(self) -> bool:
        """Batch only when more than one session shares this stateless estimator, and batching pays for it."""
        return self.sessions > 1 and self.pays

    @property
    def window_us(self) -> float:
        """The collection window a session of this bundle may wait, µs (0: its samples are never batched)."""
        return self.window_s * 1e6 if self.pays else 0.0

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


_SAVINGS: weakref.WeakKeyDictionary[Any, float] = weakref.WeakKeyDictionary()  # measured once per loaded bundle


def measured_saving(bundle: Any, probe: JointInputs, clock: Any = time.perf_counter) -> float:
    """`batch_saving` of the bundle's estimator with its default contact stage, measured once per loaded bundle.

    The estimator itself is timed (on the event loop's thread, the only one that uses it), not `bundle.estimate`:
    what the streams call may be wrapped, and the wrapper's calls are the sessions' own.
    """
    real = clock is time.perf_counter  # a test's clock measures nothing worth keeping
    if real and bundle in _SAVINGS:
        return _SAVINGS[bundle]
    from service.api.codec import request_contact

    spec = request_contact(bundle, None)
    contact = None if spec is None else bundle.contact.solver(spec)
    saving = batch_saving(bundle.estimator.estimate, contact, probe, clock=clock)
    if real:
        _SAVINGS[bundle] = saving
    return saving


def batch_saving(estimate: Any, contact: Any, one: JointInputs, n: int = GAIN_BATCH, repeats: int = GAIN_REPEATS,
                 clock: Any = time.perf_counter) -> float:
    """Time of `one` alone minus the per-sample time of a batch of `n` copies of it, s (> 0: the batch is cheaper).

    Each side is what a streamed sample costs that differs between the two paths: the estimate and, where the
    model has one, the contact stage's answer (a batch's rows are answered one by one, as sessions do). The least
    time of `repeats` interleaved runs of each (after one untimed run) counts: other processes only make runs
    longer.
    """
    from service.api.session import _row_view

    many = concat_inputs([one] * n)
    q = one.q

    def alone() -> None:
        est = estimate(one)
        if contact is not None:
            contact.answer(est, q)

    def batch() -> None:
        est = estimate(many)
        if contact is not None:
            for i in range(n):
                contact.answer(_row_view(est, i), q)

    for _ in range(GAIN_WARMUP):  # first calls of a batch shape are slow (allocation, an ONNX run's planning)
        alone()
        batch()
    start = clock()
    t_alone = t_batch = math.inf
    for i in range(repeats):  # interleaved: a change of the machine's load meets both sides
        t0 = clock()
        alone()
        t1 = clock()
        batch()
        t2 = clock()
        t_alone, t_batch = min(t_alone, t1 - t0), min(t_batch, t2 - t1)
        if i >= 2 and t2 - start > GAIN_BUDGET_S:  # a slow model: fewer runs, the event loop waits for them
            break
    return t_alone - t_batch / n


def concat_inputs(parts: list[JointInputs]) -> JointInputs:
    """Rows of several JointInputs of the same channels, in order, as one (no per-field checks)."""
    values: dict[str, Any] = {}
    first = parts[0].__dict__
    for f in _FIELDS:
        values[f] = None if first[f] is None else np.concatenate([p.__dict__[f] for p in parts])
    out = object.__new__(JointInputs)
    out.__dict__.update(values)
    return out
