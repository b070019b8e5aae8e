"""What one service instance holds: settings, the registry, metrics, per-robot wire limits and readiness.

Every estimator object is used from the event loop's thread only (HTTP, WebSocket and gRPC all run on that
loop), so no estimator needs a lock; registry writes and reloads run in a worker thread and swap bundles in.
"""

from __future__ import annotations

import logging
import threading
import weakref
from typing import Any

import numpy as np

from service.api.batcher import Batcher
from service.api.batchpool import BatchPool
from service.api.codec import ParseLimits, RobotLimits, configure_parsing
from service.api.errors import NotReady, TooManyFromClient, TooManySessions
from service.api.metrics import Metrics, SessionMetrics
from service.api.settings import Settings
from service.errors import WrenchError
from service.estimators.base import JointInputs
from service.robots.robot import Robot

log = logging.getLogger("wrench.api")


def estimate_locked(bundle: Any, inputs: JointInputs) -> Any:
    """bundle.estimate (under the bundle's lock) where the bundle has it, else its estimator's."""
    fn = getattr(bundle, "estimate", None)
    return fn(inputs) if fn is not None else bundle.estimator.estimate(inputs)


def dry_run_inputs(robot: Robot, manifest: Any = None) -> JointInputs:
    """A harmless sample for the readiness dry run: mid-range joints (away from the zero pose), zero efforts.

    Also the other sensor channels the bundle reads (`service.bundles.load.dry_run_channels`: F/T, tendons).
    """
    from service.bundles.load import dry_run_channels

    lo, hi = robot.lower, robot.upper
    pattern = np.where(np.arange(robot.dof) % 2 == 0, 0.6, 0.4)
    q = np.where(np.isfinite(lo) & np.isfinite(hi) & (hi - lo < 100), lo + (hi - lo) * pattern, 0.3)
    zeros = np.zeros((1, robot.dof))
    return JointInputs.build(robot, q[None, :], qd=zeros, tau=zeros, cur=zeros, t=[0.0],
                             **dry_run_channels(robot, manifest))


class ServiceState:
    def __init__(self, settings: Settings, registry: Any, metrics: Metrics | None = None):
        self.settings = settings
        self.registry = registry
        self.metrics = metrics or Metrics()
        configure_parsing(ParseLimits(settings.max_json_depth, settings.max_string_chars, settings.max_keys,
                                      settings.max_msgpack_items))
        self.metrics.batch_window_seconds.set(settings.batch_window_us * 1e-6)
        self.generation = 0
        self.sessions = 0  # streaming connections admitted and not yet closed (handshakes included)
        #: Notified whenever `sessions` changes (once per connection): what a drain or a test waits on.
        self.sessions_changed = threading.Condition()
        self._per_client: dict[str, int] = {}
        self._copies: dict[int, tuple[Any, Any]] = {}
        self.batch_pool = BatchPool(settings)
        self._copy_lock = threading.Lock()
        self.ready: dict[str, dict[str, Any]] = {}
        self._robots: list[str] | None = None
        self._limits: weakref.WeakKeyDictionary[Robot, RobotLimits] = weakref.WeakKeyDictionary()
        self._seen: set[tuple[str, str, int]] = set()
        self._active: dict[str, str | None] = {}
        self._batchers: dict[int, Batcher] = {}
        self.grpc_port: int | None = None  # the bound gRPC port, once the server runs
        self.stream_port: int | None = None  # the bound lean WebSocket port (service.api.leanws), once it runs

    # --- lookups on the hot path ----------------------------------------------------------------------------------
    def robots(self) -> list[str]:
        if self._robots is None:
            self._robots = list(self.registry.robots())
        return self._robots

    def bundle(self, robot: str, version: str | None = None) -> Any:
        """The loaded bundle of `robot` (its active version unless one is named)."""
        if robot not in self.robots():
            from service.bundles.load import BundleNotFound

            raise BundleNotFound(robot, None, self.robots(), what="robot")
        b = self.registry.get(robot, version or None)
        key = (robot, b.version, id(b))
        if key not in self._seen:
            self._seen.add(key)
            self.metrics.bundle_loads.labels(robot).inc()
        return b

    def loaded_bundle(self, robot: str, version: str | None = None) -> Any:
        """The bundle `bundle()` returns when it is already loaded (never takes the registry's lock), else None.

        On None the caller looks the bundle up in a worker thread; an unknown robot raises here (no lock).
        """
        snap = getattr(self.registry, "_snapshot", None)
        if snap is None or robot not in self.robots():
            return self.bundle(robot, version)
        entry = snap.active.get(robot) if version is None else snap.loaded.get((robot, version))
        return None if entry is None else self.bundle(robot, version)

    def batch_copy(self, bundle: Any) -> Any:
        """A second, private load of `bundle` for large requests in a worker thread (from any thread).

        Estimators are not thread-safe; the streams on the event loop keep the original. Loaded once per bundle.
        """
        with self._copy_lock:
            copy = self._copies.get(id(bundle))
            if copy is None or copy[0] is not bundle:
                from service.bundles.load import load_bundle

                copy = self._copies[id(bundle)] = (bundle, load_bundle(bundle.path, bundle.robot))
            return copy[1]

    def active_version(self, robot: str) -> str | None:
        if robot not in self._active:
            try:
                self._active[robot] = self.registry.get(robot).version
            except WrenchError:
                self._active[robot] = None
        return self._active[robot]

    def limits(self, robot: Robot) -> RobotLimits:
        lim = self._limits.get(robot)
        if lim is None:
            lim = self._limits[robot] = RobotLimits.of(robot)
        return lim

    def acquire_batcher(self, bundle: Any) -> Batcher:
        """The micro-batcher shared by the streaming sessions of one bundle (counted, see release_batcher)."""
        b = self._batchers.get(id(bundle))
        if b is None:
            probe = dry_run_inputs(bundle.robot, bundle.manifest) if self.settings.batch_models == "measured" else None
            b = self._batchers[id(bundle)] = Batcher(bundle, self.settings.batch_window_us * 1e-6, self.metrics,
                                                     probe, batch=self.settings.batch_models != "none")
        b.sessions += 1
        return b

    def release_batcher(self, bundle: Any) -> None:
        b = self._batchers.get(id(bundle))
        if b is not None:
            b.sessions -= 1
            if b.sessions <= 0:
                del self._batchers[id(bundle)]
                b.close()

    def session_metrics(self, robot: str, kind: str, rate_hz: float | None = None,
                        transport: str = "websocket") -> SessionMetrics:
        return SessionMetrics(self.metrics, robot, kind, rate_hz, transport)

    # --- admission --------------------------------------------------------------------------------------------------
    def admit(self, transport: str, client: str) -> Admitted:
        """Count a new streaming connection from its accept (before its hello), or refuse it.

        Check and count happen with no await between them on the event loop's thread: atomic, so N concurrent
        handshakes cannot all pass a limit of max_sessions. The caller releases the ticket when the connection
        ends, whatever happened.
        """
        s = self.settings
        if self.sessions >= s.max_sessions:
            self.metrics.admission_refused.labels(transport, "max_sessions").inc()
            raise TooManySessions(s.max_sessions)
        held = self._per_client.get(client, 0)
        if held >= s.max_sessions_per_client:
            self.metrics.admission_refused.labels(transport, "per_client").inc()
            raise TooManyFromClient(s.max_sessions_per_client, client)
        self.sessions += 1
        self._per_client[client] = held + 1
        self._notify_sessions()
        return Admitted(self, client)

    def _notify_sessions(self) -> None:
        with self.sessions_changed:
            self.sessions_changed.notify_all()

    def _release(self, client: str) -> None:
        self.sessions -= 1
        left = self._per_client.get(client, 1) - 1
        if left > 0:
            self._per_client[client] = left
        else:
            self._per_client.pop(client, None)
        self._notify_sessions()


    # --- registry changes -------------------------------------------------------------------------------------------
    def changed(self) -> None:
        """After a registry write or reload: new generation (sessions re-check staleness), re-check readiness."""
        self.generation += 1
        self._robots = None
        self._active = {}
        self.check_ready()

    def check_ready(self) -> dict[str, dict[str, Any]]:
        """Load every robot's active bundle and dry-run one estimate on it."""
        status: dict[str, dict[str, Any]] = {}
        try:
            robots = self.robots()
        except Exception as exc:  # an unreadable registry: unready, not dead
            log.exception("registry listing failed")
            self.ready = {"registry": {"ok": False, "problem": str(exc)}}
            return self.ready
        for robot in robots:
            try:
                b = self.bundle(robot)
                est = estimate_locked(b, dry_run_inputs(b.robot, b.manifest))
                if est.wrench.shape != (1, 6) or not np.all(np.isfinite(est.wrench)):
                    raise NotReady(f"dry-run estimate of {robot} {b.version} gave {est.wrench!r}")
                status[robot] = {"ok": True, "version": b.version, "kind": b.manifest.kind}
            except Exception as exc:  # reported by /readyz and a counter
                log.warning("bundle of %s not ready: %s", robot, exc)
                self.metrics.bundle_failures.labels(robot).inc()
                status[robot] = {"ok": False, "problem": str(exc) if isinstance(exc, WrenchError)
                                 else f"{type(exc).__name__}: {exc}"}
        self.ready = status
        return status

    def measure_batching(self) -> None:
        """Measure, before serving, whether cross-session batching pays for each robot's active stateless model.

        With `batch_models: measured`; so that a model's first stream does not hold the loop for the measurement.
        """
        if self.settings.batch_models != "measured":
            return
        from service.api.batcher import measured_saving

        for robot, status in self.ready.items():
            if not status.get("ok"):
                continue
            try:
                b = self.bundle(robot)
                if not b.estimator.stateful:
                    measured_saving(b, dry_run_inputs(b.robot, b.manifest))
            except Exception:  # measured again, and reported, when the first stream opens
                log.warning("could not measure batching for %s", robot, exc_info=True)

    @property
    def is_ready(self) -> bool:
        return bool(self.ready) and all(s.get("ok") for s in self.ready.values())


class Admitted:
    """One admitted streaming connection; `release()` (idempotent) gives its place back."""

    __slots__ = ("state", "client", "released")

    def __init__(self, state: ServiceState, client: str):
        self.state, self.client, self.released = state, client, False

    def release(self) -> None:
        if not self.released:
            self.released = True
            self.state._release(self.client)
