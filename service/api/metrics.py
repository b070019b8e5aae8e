"""Prometheus metrics of one service instance (own registry: two apps in one process do not collide).

Estimators that time their own stages set `last_stage_seconds = {"dynamics": s, "network": s, "filter": s}` after
each call; the API records those under `wrench_stage_seconds{stage=...}` beside its own parse, estimate (the whole
estimator call), filter (tare / drift) and serialise stages.

Labels are few and fixed: `robot` and `kind` (estimator kind) on the latency histograms, sample counters and the
cross-session batching histograms (`wrench_batch_size`, `wrench_batch_wait_seconds`),
`stage` (parse, dynamics, network, filter, serialise, estimate) on the stage histogram, `transport` (http,
websocket, grpc) on sessions and requests, `reason` on errors. Never a session id or a version.
"""

from __future__ import annotations

import time
from bisect import bisect_left
from typing import Any

from prometheus_client import (
    CollectorRegistry,
    Counter,
    Gauge,
    Histogram,
    PlatformCollector,
    ProcessCollector,
    disable_created_metrics,
    generate_latest,
)

disable_created_metrics()  # no *_created series: half the exposition size, nothing a dashboard here uses

#: Seconds; dense below 2 ms where the streaming targets are.
LATENCY_BUCKETS = (25e-6, 50e-6, 100e-6, 200e-6, 350e-6, 500e-6, 750e-6, 1e-3, 1.5e-3, 2e-3, 5e-3, 10e-3, 25e-3,
                   50e-3, 0.1, 0.25, 1.0, 2.5, 10.0)
#: Samples per cross-session batch (service.api.batcher): 1 = a window that ended with no company.
BATCH_SIZE_BUCKETS = (1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 64)
#: Seconds a streamed sample waited in the batching window; dense around the 100-250 µs windows.
BATCH_WAIT_BUCKETS = (5e-6, 10e-6, 25e-6, 50e-6, 75e-6, 100e-6, 125e-6, 150e-6, 200e-6, 250e-6, 350e-6, 500e-6,
                      1e-3, 2.5e-3, 10e-3)
STAGES = ("parse", "dynamics", "network", "filter", "serialise", "estimate")
CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"


class Metrics:
    def __init__(self) -> None:
        r = self.registry = CollectorRegistry(auto_describe=True)
        ProcessCollector(registry=r)
        PlatformCollector(registry=r)
        self.request_seconds = Histogram(
            "wrench_request_seconds", "HTTP estimate request latency, body read to answer written",
            ["robot", "kind"], buckets=LATENCY_BUCKETS, registry=r)
        self.stage_seconds = Histogram(
            "wrench_stage_seconds", "Per-stage latency of an estimate (parse, dynamics, network, filter, serialise; "
            "estimate = the whole estimator call where it reports no finer stages)",
            ["stage", "robot", "kind"], buckets=LATENCY_BUCKETS, registry=r)
        self.sample_seconds = Histogram(
            "wrench_stream_sample_seconds", "Streaming: sample received to answer handed to the transport",
            ["robot", "kind"], buckets=LATENCY_BUCKETS, registry=r)
        self.active_sessions = Gauge("wrench_active_sessions", "Open streaming sessions", ["transport"], registry=r)
        self.samples_in = Counter("wrench_samples_in_total", "Streamed samples received", ["robot", "kind"],
                                  registry=r)
        self.samples_out = Counter("wrench_samples_out_total", "Streamed answers sent", ["robot", "kind"], registry=r)
        self.samples_dropped = Counter("wrench_samples_dropped_total",
                                       "Streamed answers dropped for a slow consumer (drop-oldest)", ["robot", "kind"],
                                       registry=r)
        self.deadline_misses = Counter("wrench_deadline_misses_total",
                                       "Streamed answers sent later than one sample period after the sample arrived, "
                                       "by the session's declared rate (rate class, Hz)",
                                       ["robot", "kind", "rate"], registry=r)
        self.samples_skipped = Counter(
            "wrench_samples_skipped_total", "Streamed samples never estimated: a newer sample of the session "
            "superseded them while the server was behind (answered by the next answer's `skipped` count)",
            ["robot", "kind", "transport"], registry=r)
        self.samples_late = Counter(
            "wrench_samples_late_total", "Streamed samples that waited past their deadline with nothing newer "
            "(answered by a `skipped` frame, no estimate)", ["robot", "kind", "transport"], registry=r)
        self.admission_refused = Counter(
            "wrench_sessions_refused_total", "Streaming connections refused or closed before their session "
            "(max_sessions, per-client cap, hello timeout)", ["transport", "reason"], registry=r)
        self.batch_window_seconds = Gauge(
            "wrench_batch_window_seconds", "Cross-session batching window of streamed samples (0: same "
            "event-loop turn only)", registry=r)
        self.batch_size = Histogram(
            "wrench_batch_size", "Cross-session batching: streamed samples estimated together when a collection "
            "window closed (1: the window ended with no other session's sample)", ["robot", "kind"],
            buckets=BATCH_SIZE_BUCKETS, registry=r)
        self.batch_wait_seconds = Histogram(
            "wrench_batch_wait_seconds", "Cross-session batching: time a streamed sample waited in the collection "
            "window for other sessions' samples before its batch was estimated", ["robot", "kind"],
            buckets=BATCH_WAIT_BUCKETS, registry=r)
        self.batch_saving_seconds = Gauge(
            "wrench_batch_saving_seconds", "Cross-session batching: measured time of a sample's estimate and contact "
            "stage alone minus that of a sample in a batch of 8 (models that save less than 50 µs are not "
            "batched)", ["robot", "kind"], registry=r)
        self.estimates = Counter("wrench_estimates_total", "Samples estimated (HTTP, gRPC unary, streams)",
                                 ["robot", "kind", "transport"], registry=r)
        self.errors = Counter("wrench_errors_total", "Refused requests and samples by reason", ["reason"], registry=r)
        self.bundle_loads = Counter("wrench_bundle_loads_total", "Bundles loaded (first use of a version)",
                                    ["robot"], registry=r)
        self.bundle_reloads = Counter("wrench_bundle_reloads_total", "Registry reloads", registry=r)
        self.bundle_failures = Counter("wrench_bundle_load_failures_total",
                                       "Bundles that failed to load or to dry-run", ["robot"], registry=r)
        for t in ("websocket", "grpc"):
            self.active_sessions.labels(t)
        self._error_children: dict[str, Any] = {}

    def error(self, why: str) -> None:
        """Count one refused request or sample under `reason=why` (its child kept: no label lookup per sample)."""
        child = self._error_children.get(why)
        if child is None:
            child = self._error_children[why] = self.errors.labels(why)
        child.inc()

    def render(self) -> bytes:
        return generate_latest(self.registry)


#: Rate classes of the deadline-miss counter (a declared rate within 5 % of one of these, else "other").
RATE_CLASSES = (50, 100, 125, 200, 250, 500, 1000, 2000, 4000, 8000)


def rate_class(rate_hz: float | None) -> str:
    """A fixed label for a session's sample rate: the nearest standard rate, "other" or "none"."""
    if not rate_hz:
        return "none"
    best = min(RATE_CLASSES, key=lambda r: abs(r - rate_hz))
    return str(best) if abs(best - rate_hz) <= 0.05 * best else "other"


class BatchedHistogram:
    """Observations counted locally, added to a Prometheus histogram child in one go.

    The per-sample path then costs a bisect instead of a locked loop over the buckets.
    """

    __slots__ = ("child", "bounds", "counts", "total")

    def __init__(self, child: Any):
        self.child = child
        self.bounds = list(getattr(child, "_upper_bounds", LATENCY_BUCKETS + (float("inf"),)))
        self.counts = [0] * len(self.bounds)
        self.total = 0.0

    def observe(self, value: float) -> None:
        self.counts[bisect_left(self.bounds, value)] += 1
        self.total += value

    def flush(self) -> None:
        counts, self.counts = self.counts, [0] * len(self.bounds)
        total, self.total = self.total, 0.0
        buckets = getattr(self.child, "_buckets", None)
        total_value = getattr(self.child, "_sum", None)
        if buckets is None or total_value is None or len(buckets) != len(counts):  # pragma: no cover - other client
            for i, c in enumerate(counts):
                for _ in range(c):
                    self.child.observe(self.bounds[i] if self.bounds[i] != float("inf") else total)
            return
        for i, c in enumerate(counts):
            if c:
                buckets[i].inc(c)
        if any(counts):
            total_value.inc(total)


class SessionMetrics:
    """One streaming session's metric children, flushed every `FLUSH_EVERY` samples or second and at close."""

    FLUSH_EVERY = 256

    def __init__(self, m: Metrics, robot: str, kind: str, rate_hz: float | None = None,
                 transport: str = "websocket"):
        self.parse = BatchedHistogram(m.stage_seconds.labels("parse", robot, kind))
        self.estimate = BatchedHistogram(m.stage_seconds.labels("estimate", robot, kind))
        self.filter = BatchedHistogram(m.stage_seconds.labels("filter", robot, kind))
        self.serialise = BatchedHistogram(m.stage_seconds.labels("serialise", robot, kind))
        self.sample = BatchedHistogram(m.sample_seconds.labels(robot, kind))
        self._stage_family = m.stage_seconds
        self._robot, self._kind = robot, kind
        self._stages: dict[str, BatchedHistogram] = {}
        self._in = m.samples_in.labels(robot, kind)
        self._out = m.samples_out.labels(robot, kind)
        self._dropped = m.samples_dropped.labels(robot, kind)
        self._misses = m.deadline_misses.labels(robot, kind, rate_class(rate_hz))
        self._estimates = m.estimates.labels(robot, kind, "stream")
        self._skipped = m.samples_skipped.labels(robot, kind, transport)
        self._late = m.samples_late.labels(robot, kind, transport)
        self.n_in = self.n_out = self.n_dropped = self.n_misses = self.n_skipped = self.n_late = 0
        self.pending = 0
        self.last_flush = time.perf_counter()

    def received(self, now: float) -> None:
        self.n_in += 1
        self.pending += 1
        if self.pending >= self.FLUSH_EVERY or now - self.last_flush > 1.0:
            self.flush()

    def sent(self, latency: float, period: float | None) -> None:
        self.n_out += 1
        self.sample.observe(latency)
        if period is not None and latency > period:
            self.n_misses += 1

    def dropped(self) -> None:
        self.n_dropped += 1

    def stages(self, seconds: dict[str, float]) -> None:
        """Finer stages an estimator reports (its `last_stage_seconds`: dynamics, network, filter)."""
        for stage, value in seconds.items():
            h = self._stages.get(stage)
            if h is None:
                if stage not in STAGES:
                    continue
                h = self._stages[stage] = BatchedHistogram(self._stage_family.labels(stage, self._robot, self._kind))
            h.observe(value)

    def flush(self) -> None:
        self.pending = 0
        self.last_flush = time.perf_counter()
        for h in (self.parse, self.estimate, self.filter, self.serialise, self.sample, *self._stages.values()):
            h.flush()
        if self.n_in:
            self._in.inc(self.n_in)
            self._estimates.inc(max(self.n_in - self.n_skipped - self.n_late, 0))  # skipped: never estimated
        if self.n_out:
            self._out.inc(self.n_out)
        if self.n_dropped:
            self._dropped.inc(self.n_dropped)
        if self.n_misses:
            self._misses.inc(self.n_misses)
        if self.n_skipped:
            self._skipped.inc(self.n_skipped)
        if self.n_late:
            self._late.inc(self.n_late)
        self.n_in = self.n_out = self.n_dropped = self.n_misses = self.n_skipped = self.n_late = 0
