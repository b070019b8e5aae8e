"""Dynamic micro-batching of streamed samples across sessions that share a stateless estimator.

When several sessions' samples are ready in the same event-loop turn (8 controllers at 1 kHz send at nearly the
same instants, and a busy server sees its sockets pile up), they are estimated as one batch: a batched
estimate costs far less per sample than single ones (numpy and Pinocchio per-call overheads are paid once). A
sample waits at most one loop turn for company, or, with a collection window (`batch_window_us`, stated in the
session info and the `wrench_batch_window_seconds` gauge), at most that long: staggered clients then share a
batch too. A lone session never waits (it calls its estimator directly).
Stateful estimators (Kalman filters, windows) keep per-session state and are never batched across sessions.

Numbers are unchanged: estimators compute each row of a batch independently (the tests compare streamed
answers with `estimate` on the whole batch, bit for bit). Only samples with the same set of channels are
batched together.
"""

from __future__ import annotations

import asyncio
from typing import Any

import numpy as np

from service.estimators.base import JointInputs, WrenchEstimate

_FIELDS = tuple(JointInputs.__dataclass_fields__)


def _signature(inputs: JointInputs) -> tuple[bool, ...]:
    d = inputs.__dict__
    return tuple(d[f] is None for f in _FIELDS)


class Batcher:
    """One per bundle: sessions `submit` 1-sample inputs and await (estimate, row)."""

    def __init__(self, bundle: Any, window_s: float = 0.0):
        self.bundle = bundle
        self.window_s = window_s
        self.sessions = 0
        self._pending: list[tuple[JointInputs, asyncio.Future[tuple[WrenchEstimate, int]]]] = []
        self._scheduled = False
        self.batches = 0
        self.batched_samples = 0
        estimate = getattr(bundle, "estimate", None)
        self._estimate = estimate if estimate is not None else bundle.estimator.estimate

    @property
    def active(self) -> bool:
        """Batch only when more than one session shares this stateless estimator."""
        return self.sessions > 1 and not self.bundle.estimator.stateful

    def submit(self, inputs: JointInputs) -> asyncio.Future[tuple[WrenchEstimate, int]]:
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[tuple[WrenchEstimate, int]] = loop.create_future()
        self._pending.append((inputs, fut))
        if not self._scheduled:
            self._scheduled = True
            if self.window_s > 0:
                loop.call_later(self.window_s, self._run)
            else:
                loop.call_soon(self._run)
        return fut

    def _run(self) -> None:
        self._scheduled = False
        items, self._pending = self._pending, []
        groups: dict[tuple[bool, ...], list[tuple[JointInputs, asyncio.Future[tuple[WrenchEstimate, int]]]]] = {}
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
                    for i, (_, fut) in enumerate(group):
                        if not fut.done():
                            fut.set_result((est, i))
                    continue
            for inputs, fut in group:
                try:
                    one = self._estimate(inputs)
                except Exception as exc:  # the waiter turns it into an error frame
                    if not fut.done():
                        fut.set_exception(exc)
                else:
                    if not fut.done():
                        fut.set_result((one, 0))


def concat_inputs(parts: list[JointInputs]) -> JointInputs:
    """Rows of several JointInputs of the same channels, in order, as one (no per-field checks)."""
    values: dict[str, Any] = {}
    first = parts[0].__dict__
    for f in _FIELDS:
        values[f] = None if first[f] is None else np.concatenate([p.__dict__[f] for p in parts])
    out = object.__new__(JointInputs)
    out.__dict__.update(values)
    return out
