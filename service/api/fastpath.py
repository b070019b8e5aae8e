"""The small estimate request outside FastAPI's routing: `POST /v1/robots/{robot}/wrench` as raw ASGI.

A controller that asks for one sample at a time pays FastAPI's routing, its Request and Response objects and its
exception middleware on every request. This middleware, the first thing a request meets inside the app, answers a
small estimate request itself with the route's own code (`service.api.routes`): the same body limit (413 from
Content-Length or while the body arrives), the same decoding, bundle lookup and `_estimate_now`, and an error as
the app's WrenchError handler writes it (status, `{"error", "detail"}`, the errors counter). Every other request
goes to the app unchanged, and so does an estimate request it does not take after reading its body (larger than
`large_body_bytes` or `large_batch_samples`: the worker-process path), with that body replayed. `http_fast_path`
off: every request goes through FastAPI (the reference the tests compare it with).
"""

from __future__ import annotations

import logging
import time
from typing import Any

from service.api.codec import dumps_json
from service.api.errors import BodyTooLarge, reason
from service.api.routes import JSON, _estimate_now, _n_rows, check_declared_length, decode_with_bundle
from service.errors import WrenchError

log = logging.getLogger("wrench.api")

_PREFIX, _SUFFIX = "/v1/robots/", "/wrench"
_INTERNAL = {"error": "internal", "detail": "internal error; it is logged on the server"}


def _header(headers: list[tuple[bytes, bytes]], name: bytes) -> str | None:
    """The first value of a header (as Starlette's `request.headers.get` reads it), latin-1 decoded."""
    for k, v in headers:
        if k == name:
            return v.decode("latin-1")
    return None


async def _respond(send: Any, status: int, body: bytes, media: str,
                   extra: tuple[tuple[bytes, bytes], ...] = ()) -> None:
    # Starlette Response's header order: the given ones, content-length, content-type
    headers = [*extra, (b"content-length", str(len(body)).encode()), (b"content-type", media.encode())]
    await send({"type": "http.response.start", "status": status, "headers": headers})
    await send({"type": "http.response.body", "body": body})


class EstimateFastPath:
    """ASGI middleware: small `POST /v1/robots/{robot}/wrench` requests answered here, the rest by `app`."""

    def __init__(self, app: Any, state: Any):
        self.app = app
        self.state = state

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        if scope["type"] != "http" or scope["method"] != "POST" or not self.state.settings.http_fast_path:
            await self.app(scope, receive, send)
            return
        path: str = scope["path"]
        robot = path[len(_PREFIX):-len(_SUFFIX)]
        if (not path.startswith(_PREFIX) or not path.endswith(_SUFFIX) or not robot or "/" in robot
                or scope.get("root_path")):
            await self.app(scope, receive, send)
            return
        state = self.state
        t0 = time.perf_counter()
        try:
            body = await self._body(scope, receive)
            if body is None:
                return  # the client went away
            answer = await self._estimate(robot, scope, body, t0)
        except WrenchError as exc:
            state.metrics.errors.labels(reason(exc)).inc()
            extra = ((b"www-authenticate", b"Bearer"),) if exc.http_status == 401 else ()
            await _respond(send, exc.http_status, dumps_json({"error": reason(exc), "detail": str(exc)}), JSON, extra)
            return
        except Exception as exc:
            log.error("unhandled error on %s %s", scope["method"], path, exc_info=exc)
            state.metrics.errors.labels("internal").inc()
            await _respond(send, 500, dumps_json(_INTERNAL), JSON)
            return
        if answer is None:  # a large request: the route's worker path, the body replayed
            await self.app(scope, _replay(body, receive), send)
            return
        await _respond(send, 200, *answer)

    async def _body(self, scope: dict[str, Any], receive: Any) -> bytes | None:
        """`routes.read_body`: refused with 413 from Content-Length, or as soon as the body passes the limit."""
        limit = self.state.settings.max_body_bytes
        check_declared_length(_header(scope["headers"], b"content-length"), limit)
        chunks = []
        total = 0
        while True:
            msg = await receive()
            if msg["type"] != "http.request":
                return None
            chunk = msg.get("body", b"")
            if chunk:
                total += len(chunk)
                if total > limit:
                    raise BodyTooLarge(limit)
                chunks.append(chunk)
            if not msg.get("more_body", False):
                return b"".join(chunks)

    async def _estimate(self, robot: str, scope: dict[str, Any], body: bytes,
                        t0: float) -> tuple[bytes, str] | None:
        """The route's small-request branch: (answer, media type), or None for one the route's worker path takes."""
        state = self.state
        settings = state.settings
        if len(body) > settings.large_body_bytes:
            return None
        headers = scope["headers"]
        ctype = _header(headers, b"content-type") or ""
        binary_out = "msgpack" in (_header(headers, b"accept") or "")
        obj, bundle = await decode_with_bundle(state, robot, body, ctype)
        if _n_rows(obj) > settings.large_batch_samples:
            return None
        out, media, _, _ = _estimate_now(state, robot, bundle, bundle, obj, binary_out, t0)
        return out, media


def _replay(body: bytes, receive: Any) -> Any:
    """An ASGI receive that gives `body` once, then whatever the connection sends next (a disconnect)."""
    sent = False

    async def replayed() -> dict[str, Any]:
        nonlocal sent
        if not sent:
            sent = True
            return {"type": "http.request", "body": body, "more_body": False}
        return await receive()  # type: ignore[no-any-return]

    return replayed
