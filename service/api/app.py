"""The FastAPI app factory: `create_app(settings)` builds one service instance (tests pass their own settings).

Routes are under /v1 (OpenAPI at /docs); `/healthz`, `/readyz` and `/metrics` beside them; the WebSocket
stream at /v1/robots/{robot}/stream; gRPC (when `settings.grpc_port` is set) and the lean WebSocket stream
(`settings.stream_port`, service.api.leanws) each on its own port, started in the app's lifespan on the same
event loop. Small estimate requests are answered before the routing (service.api.fastpath: the same answers
and errors). One exception handler turns every `WrenchError` into
`{"error": reason, "detail": message}` with the error's HTTP status; anything unexpected becomes a 500 with no
traceback in the answer (it goes to the server log).
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import AsyncIterator
from http import HTTPStatus
from typing import Any

from fastapi import FastAPI, Request, Response
from fastapi.exceptions import RequestValidationError
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import WebSocketRoute

from service.api.codec import dumps_json
from service.api.errors import reason
from service.api.routes import JSON, build_router
from service.api.settings import Settings
from service.api.state import ServiceState
from service.api.ws import StreamEndpoint, naive_endpoint
from service.errors import WrenchError

log = logging.getLogger("wrench.api")

DESCRIPTION = """\
Sensorless contact-wrench estimation for robot controllers.

* `POST /v1/robots/{robot}/wrench`: one sample (`q`: [n]) or a batch (`q`: [N, n]); names follow the recording
  format (`q`, `qd`, `qdd`, `tau` or `cur`, `g`, `load_mass`, `load_com`, `fap`). JSON or MessagePack.
* `WS /v1/robots/{robot}/stream`: a hello (`version`, `rate_hz`, `channels`, `payload`, `framing` json|msgpack),
  then samples `{seq, t, q, tau}`; one answer per sample with `wrench`, `sigma`, `flags`, `version`, `tared`,
  `drift_tracking`, `dropped`, `latency_us`. Controls: `payload`, `tare`, `drift`, `reset`. A bad sample gets an
  error frame and the session stays open. With a `rate_hz` every sample has a deadline (two periods, or the
  hello's `deadline_s`): a session that falls behind answers its newest sample (`skipped` counts the others,
  `age_us` is the answer's age; a late newest sample gets a `skipped` frame). Without one (`deadline_s: 0`, or no
  rate) every sample is answered in order and a slow reader loses the oldest queued answers (`dropped`).
  Admission: `max_sessions` counts connections from their accept, a hello must come within `hello_timeout_s`,
  `max_sessions_per_client` per address; refusals close with 4503 / 4408 / 4429 and the reason.
* The same stream on the lean WebSocket port (`wrench serve --stream-port`, off by default): same protocol,
  admission and close codes at a lower cost per sample.
* gRPC: `service/api/proto/wrench.proto` (`Estimate`, `Stream`) on the gRPC port.
* Joints outside their limits are flagged (`joint_limit`) or refused (422) by `WRENCH_JOINT_LIMIT_POLICY`.
* Registry writes need `Authorization: Bearer <WRENCH_TOKEN>`.
"""


def make_registry(settings: Settings) -> Any:
    from service.bundles.registry import Registry, registry_root

    return Registry(registry_root(settings.registry), settings.token, max_upload_bytes=settings.max_upload_bytes)


def _error(status: int, error: str, detail: str, headers: dict[str, str] | None = None) -> Response:
    return Response(dumps_json({"error": error, "detail": detail}), status_code=status, media_type=JSON,
                    headers=headers)


def create_app(settings: Settings | None = None, registry: Any = None) -> FastAPI:
    """A service instance over `registry` (default: the one `settings.registry` names)."""
    settings = settings or Settings()
    state = ServiceState(settings, registry if registry is not None else make_registry(settings))

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        if settings.preload:
            state.check_ready()
            state.measure_batching()
        server = None
        if settings.grpc_port is not None:
            from service.api.grpc_server import start_grpc

            server, state.grpc_port = await start_grpc(state, settings.grpc_host, settings.grpc_port)
            log.info("gRPC on %s:%d", settings.grpc_host, state.grpc_port)
        lean = None
        if settings.stream_port is not None:
            from service.api.leanws import start_lean

            lean, state.stream_port = await start_lean(state, settings.stream_host, settings.stream_port)
            log.info("lean WebSocket stream on %s:%d", settings.stream_host, state.stream_port)
        try:
            yield
        finally:
            state.batch_pool.close()
            if lean is not None:
                await lean.stop()
            if server is not None:
                await server.stop(grace=1.0)

    app = FastAPI(title="wrench", version="1", description=DESCRIPTION, docs_url="/docs", redoc_url=None,
                  openapi_url="/openapi.json", lifespan=lifespan)
    app.state.wrench = state

    @app.exception_handler(WrenchError)
    async def wrench_error(request: Request, exc: WrenchError) -> Response:
        state.metrics.errors.labels(reason(exc)).inc()
        headers = {"WWW-Authenticate": "Bearer"} if exc.http_status == 401 else None
        return _error(exc.http_status, reason(exc), str(exc), headers)

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, exc: StarletteHTTPException) -> Response:
        try:
            phrase = HTTPStatus(exc.status_code).phrase.lower().replace(" ", "_")
        except ValueError:
            phrase = "http_error"
        state.metrics.errors.labels(phrase).inc()
        return _error(exc.status_code, phrase, str(exc.detail), getattr(exc, "headers", None))

    @app.exception_handler(RequestValidationError)
    async def validation_error(request: Request, exc: RequestValidationError) -> Response:
        state.metrics.errors.labels("invalid_request").inc()
        detail = "; ".join(f"{'.'.join(str(p) for p in e.get('loc', ()))}: {e.get('msg', '')}" for e in exc.errors())
        return _error(422, "invalid_request", detail or "invalid request")

    @app.exception_handler(Exception)
    async def unexpected(request: Request, exc: Exception) -> Response:
        log.error("unhandled error on %s %s", request.method, request.url.path, exc_info=exc)
        state.metrics.errors.labels("internal").inc()
        return _error(500, "internal", "internal error; it is logged on the server")

    app.include_router(build_router(state))
    from service.api.fastpath import EstimateFastPath  # small estimate requests before the routing

    app.add_middleware(EstimateFastPath, state=state)
    from service.api.console import build_console_router  # the /ui commissioning console (docs/console.md)
    app.include_router(build_console_router(state))
    app.router.routes.append(WebSocketRoute("/v1/robots/{robot}/stream", StreamEndpoint(state)))
    if settings.naive_stream:
        app.router.routes.append(WebSocketRoute("/v1/robots/{robot}/stream-naive", naive_endpoint(state)))
    return app
