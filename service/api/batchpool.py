"""Large estimate requests in a separate process, so that the event loop's process never holds them.

A thread is not enough: decoding an 8 MB JSON body, building its arrays and encoding the answer hold the GIL
for tens to hundreds of milliseconds at a time, and every stream on the loop waits that long (measured with
`benchmarks/bench_stall.py`). So the body (bytes) goes to a worker process (`batch_workers` of them, spawned on
the first large request) that has its own registry over the same directory: it decodes, estimates on its own
estimator objects and encodes; the answer (bytes) comes back. The parent names the version to serve (the body's,
else the robot's active one as the parent sees it), so both processes answer with the same model.

Errors keep their status and reason: the worker sends (status, reason, message) and the parent raises a
`RemoteError` that the API's handler answers exactly as the original.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import multiprocessing
import time
from typing import Any

from service.errors import WrenchError

_state: Any = None  # the worker process's ServiceState


class RemoteError(WrenchError):
    """An error raised in the batch worker: same HTTP status, reason and message as the original."""

    def __init__(self, status: int, reason_name: str, message: str):
        super().__init__(message)
        self.http_status = status
        self.reason_name = reason_name


def _init(settings_json: str) -> None:
    global _state
    from service.api.app import make_registry
    from service.api.settings import Settings
    from service.api.state import ServiceState

    settings = Settings.model_validate_json(settings_json)
    _state = ServiceState(settings, make_registry(settings))


def _estimate(robot: str, active: str | None, body: bytes, ctype: str,
              binary_out: bool) -> tuple[str, Any]:
    """In the worker: ("ok", (answer bytes, media type, kind, samples, seconds)) or ("error", (status, ...))."""
    from service.api.codec import loads_json, loads_msgpack
    from service.api.errors import reason
    from service.api.routes import _estimate_now

    t0 = time.perf_counter()
    state = _state
    try:
        obj = loads_msgpack(body) if "msgpack" in ctype else loads_json(body)
        del body
        version = obj.get("version") if isinstance(obj, dict) else None
        version = version if isinstance(version, str) else active
        bundle = state.bundle(robot, version)
        state._active[robot] = active  # staleness as the parent sees the registry
        out, media, kind, n = _estimate_now(state, robot, bundle, bundle, obj, binary_out, t0)
        return "ok", (out, media, kind, n, time.perf_counter() - t0)
    except WrenchError as exc:
        status = getattr(exc, "http_status", 422)
        name = exc.reason_name if isinstance(exc, RemoteError) else reason(exc)
        return "error", (status, name, str(exc))


class BatchPool:
    """`batch_workers` spawned processes, started on first use."""

    def __init__(self, settings: Any):
        self.settings = settings
        self._pool: concurrent.futures.ProcessPoolExecutor | None = None

    def _executor(self) -> concurrent.futures.ProcessPoolExecutor:
        if self._pool is None:
            # spawn: the parent runs an event loop and threads, which a fork would copy half-way
            self._pool = concurrent.futures.ProcessPoolExecutor(
                self.settings.batch_workers, mp_context=multiprocessing.get_context("spawn"), initializer=_init,
                initargs=(self.settings.model_dump_json(),))
        return self._pool

    async def estimate(self, robot: str, active: str | None, body: bytes, ctype: str,
                       binary_out: bool) -> tuple[bytes, str, str, int, float]:
        loop = asyncio.get_running_loop()
        kind, result = await loop.run_in_executor(self._executor(), _estimate, robot, active, body, ctype,
                                                  binary_out)
        if kind == "error":
            raise RemoteError(*result)
        return result  # type: ignore[no-any-return]

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None
