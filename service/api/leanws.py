"""The lean WebSocket stream: `WS /v1/robots/{robot}/stream` on its own port (`stream_port`), served by picows.

The protocol, the session and every check are the HTTP port's: this module runs the very same
`service.api.ws.StreamEndpoint` (hello and its timeout, max_sessions and per-client admission, StreamSession,
the Realtime deadline and skip rule, error frames, close codes 4000 + status, 1008 for a slow consumer), handing
it each frame as an ASGI message. What it leaves out is uvicorn's and the websockets library's per-frame work:
picows (Cython) parses and writes the frames on the same event loop as uvicorn, started and stopped in the app's
lifespan like the gRPC server. Metrics carry `transport="websocket-lean"`.

The handshake answers the stream path only (404 elsewhere) and refuses a browser page of another origin with 403
before the upgrade (the Origin rule of `service.api.ws.origin_allowed`). Messages may be fragmented; a message
above `max_frame_bytes` closes the connection with 1009, a text frame that is not UTF-8 with 1007 (the HTTP
port's limits). With `tls_certfile` set the port serves TLS (and asks for client certificates with
`tls_client_ca`), like the HTTP port.
"""

from __future__ import annotations

import asyncio
import logging
import ssl
from collections import deque
from http import HTTPStatus
from typing import Any
from urllib.parse import unquote

from picows import (
    WSCloseCode,
    WSFrame,
    WSListener,
    WSMsgType,
    WSTransport,
    WSUpgradeRequest,
    WSUpgradeResponse,
    WSUpgradeResponseWithListener,
    ws_create_server,
)

from service.api.ws import StreamEndpoint, origin_checked

log = logging.getLogger("wrench.api")

TRANSPORT = "websocket-lean"
#: Messages read ahead of the session before the socket stops being read (TCP pushes back on the client), until
#: the session has taken them all: the inbox stays bounded whatever the client sends (uvicorn pauses likewise).
READ_AHEAD = 32
#: Seconds a closing connection waits for the client's close frame before its socket is closed anyway (closing it
#: at once could reset the connection before the client has read the close frame and its reason).
CLOSE_TIMEOUT_S = 5.0
_PREFIX, _SUFFIX = b"/v1/robots/", b"/stream"
_TEXT, _BINARY, _CONTINUATION, _CLOSE = WSMsgType.TEXT, WSMsgType.BINARY, WSMsgType.CONTINUATION, WSMsgType.CLOSE


class ClientGone(ConnectionError):
    """A frame sent after the connection closed (the client went away or the session closed it)."""


def robot_of(path: bytes) -> str | None:
    """The robot id of a stream path `/v1/robots/{robot}/stream` (query string ignored, %-escapes decoded)."""
    path = path.split(b"?", 1)[0]
    if not (path.startswith(_PREFIX) and path.endswith(_SUFFIX)):
        return None
    robot = path[len(_PREFIX):-len(_SUFFIX)]
    if not robot or b"/" in robot:
        return None
    return unquote(robot.decode("latin-1"))


def ssl_context(settings: Any) -> ssl.SSLContext | None:
    """The TLS context of the HTTP port's settings (None without a certificate): same pair, same client CA."""
    if settings.tls_certfile is None:
        return None
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    ctx.load_cert_chain(str(settings.tls_certfile), str(settings.tls_keyfile))
    if settings.tls_client_ca is not None:
        ctx.load_verify_locations(str(settings.tls_client_ca))
        ctx.verify_mode = ssl.CERT_REQUIRED
    return ctx


class _Connection(WSListener):  # type: ignore[misc]
    """One WebSocket connection, seen by StreamEndpoint as an ASGI `receive` / `send` pair."""

    def __init__(self, server: LeanServer, scope: dict[str, Any]):
        self.server = server
        self.scope = scope
        # the endpoint's reader hands frames straight to picows' buffer while it has room (service.api.realtime)
        scope["extensions"] = {"wrench.send_now": (self.send_now, self.waiting)}
        self.loop = server.loop
        self.inbox: deque[dict[str, Any]] = deque([{"type": "websocket.connect"}])
        self.waiter: asyncio.Future[None] | None = None
        self.writable: asyncio.Future[None] | None = None  # set while the socket's buffer is above its high mark
        self.transport: WSTransport | None = None
        self.ended: dict[str, Any] | None = None  # the disconnect message, once the connection is over for us
        self.close_sent = False
        self.gone = False  # the socket is closed
        self.read_paused = False
        self.close_timer: asyncio.TimerHandle | None = None
        self.parts: list[bytes] | None = None  # a fragmented message being gathered
        self.parts_text = False
        self.parts_size = 0
        self.task: asyncio.Task[None] | None = None

    # --- picows' callbacks (the event loop's thread) ----------------------------------------------------------------
    def on_ws_connected(self, transport: WSTransport) -> None:
        self.transport = transport
        peer = transport.underlying_transport.get_extra_info("peername")
        self.scope["client"] = (str(peer[0]), int(peer[1])) if peer else None
        self.server.connections.add(self)
        self.task = self.loop.create_task(self._serve())

    def on_ws_frame(self, transport: WSTransport, frame: WSFrame) -> None:
        kind = frame.msg_type
        if kind == _TEXT or kind == _BINARY:
            if self.parts is not None:
                self._fail(WSCloseCode.PROTOCOL_ERROR, "a new message began before the fragmented one ended")
            elif frame.fin:
                if frame.payload_size > self.server.max_message_bytes:
                    self._fail(WSCloseCode.MESSAGE_TOO_BIG, f"message above {self.server.max_message_bytes} bytes")
                else:
                    self._message(kind == _TEXT, frame.get_payload_as_bytes())
            else:
                self.parts, self.parts_text, self.parts_size = [frame.get_payload_as_bytes()], kind == _TEXT, 0
                self._grow(frame.payload_size)
        elif kind == _CONTINUATION:
            if self.parts is None:
                self._fail(WSCloseCode.PROTOCOL_ERROR, "a continuation frame without a message")
                return
            self.parts.append(frame.get_payload_as_bytes())
            if self._grow(frame.payload_size) and frame.fin:
                data = b"".join(self.parts)
                self.parts = None
                self._message(self.parts_text, data)
        elif kind == _CLOSE:
            code = int(frame.get_close_code().value) or 1005  # no code in the frame: 1005 (RFC 6455 7.1.5)
            if not self.close_sent:
                self.close_sent = True
                transport.send_close(frame.get_close_code(), frame.get_close_message())
            transport.disconnect()
            self._end(code)
        # PING is answered by picows (enable_auto_pong); PONG needs nothing

    def on_ws_disconnected(self, transport: WSTransport) -> None:
        self.gone = True
        if self.close_timer is not None:
            self.close_timer.cancel()
        self._end(1006)
        w = self.writable
        if w is not None and not w.done():
            w.set_result(None)  # a send waiting for room finds the connection gone

    def pause_writing(self) -> None:
        if self.writable is None:
            self.writable = self.loop.create_future()

    def resume_writing(self) -> None:
        w, self.writable = self.writable, None
        if w is not None and not w.done():
            w.set_result(None)

    # --- frames to messages -----------------------------------------------------------------------------------------
    def _grow(self, n: int) -> bool:
        self.parts_size += n
        if self.parts_size > self.server.max_message_bytes:
            self.parts = None
            self._fail(WSCloseCode.MESSAGE_TOO_BIG, f"message above {self.server.max_message_bytes} bytes")
            return False
        return True

    def _message(self, text: bool, data: bytes) -> None:
        if text:
            try:
                self._push({"type": "websocket.receive", "text": data.decode()})
            except UnicodeDecodeError:
                self._fail(WSCloseCode.INVALID_TEXT, "a text frame that is not UTF-8")
        else:
            self._push({"type": "websocket.receive", "bytes": data})

    def _push(self, msg: dict[str, Any]) -> None:
        if self.ended is not None:
            return
        inbox = self.inbox
        inbox.append(msg)
        if len(inbox) >= READ_AHEAD and not self.read_paused and not self.gone and self.transport is not None:
            self.read_paused = True
            self.transport.underlying_transport.pause_reading()
        w = self.waiter
        if w is not None and not w.done():
            w.set_result(None)

    def _end(self, code: int) -> None:
        if self.ended is None:
            self._push({"type": "websocket.disconnect", "code": code})
            self.ended = self.inbox[-1]

    def _fail(self, code: WSCloseCode, why: str) -> None:
        self._close(int(code.value), why)
        self._end(int(code.value))

    # --- the ASGI side ------------------------------------------------------------------------------------------------
    async def receive(self) -> dict[str, Any]:
        inbox = self.inbox
        if not inbox:
            if self.ended is not None:
                return self.ended
            w = self.waiter = self.loop.create_future()
            try:
                await w
            finally:
                self.waiter = None
        msg = inbox.popleft()
        if self.read_paused and not inbox and not self.gone:
            self.read_paused = False
            self.transport.underlying_transport.resume_reading()  # type: ignore[union-attr]
        return msg

    async def send(self, msg: dict[str, Any]) -> None:
        kind = msg["type"]
        if kind == "websocket.send":
            if self.writable is not None:
                await self.writable  # the socket's buffer is full: wait like any transport's send
            if self.close_sent or self.gone:
                raise ClientGone("the stream's connection is closed")
            text = msg.get("text")
            t = self.transport
            if text is not None:
                t.send(_TEXT, text.encode())  # type: ignore[union-attr]
            else:
                t.send(_BINARY, msg["bytes"])  # type: ignore[union-attr]
        elif kind == "websocket.close":
            self._close(int(msg.get("code") or 1000), msg.get("reason") or "")
        # websocket.accept: the upgrade has been answered already

    def send_now(self, text: bool, data: bytes) -> bool:
        """Hand one message to picows at once (it buffers); False, nothing sent: the buffer is full or closed."""
        if self.writable is not None or self.close_sent or self.gone:
            return False
        self.transport.send(_TEXT if text else _BINARY, data)  # type: ignore[union-attr]
        return True

    def waiting(self) -> bool:
        """Whether messages wait that `receive` has not handed over yet."""
        return bool(self.inbox)

    def _close(self, code: int, why: str) -> None:
        """Send a close frame; the socket closes on the client's close frame (on_ws_frame) or after a timeout."""
        t = self.transport
        if t is not None and not self.close_sent and not self.gone:
            self.close_sent = True
            t.send_close(code, why.encode())  # type: ignore[arg-type] # any RFC 6455 code, 4000-4999 included
            if self.read_paused:  # the client's close frame must be read
                self.read_paused = False
                t.underlying_transport.resume_reading()
            self.close_timer = self.loop.call_later(CLOSE_TIMEOUT_S, t.disconnect)

    async def _serve(self) -> None:
        try:
            await self.server.endpoint(self.scope, self.receive, self.send)
            self._close(1000, "")  # an endpoint that returns closes normally (as uvicorn does)
        except asyncio.CancelledError:
            self._close(1001, "the service is shutting down")
            raise
        except Exception:
            log.exception("lean WebSocket stream failed")
            self._close(1011, "internal error")
        finally:
            self.server.connections.discard(self)


class LeanServer:
    """The picows server of one service instance: the stream endpoint on `stream_port`."""

    def __init__(self, state: Any):
        self.state = state
        self.endpoint = StreamEndpoint(state, TRANSPORT)
        self.connections: set[_Connection] = set()
        self.max_message_bytes = int(state.settings.max_frame_bytes)
        self.loop = asyncio.get_running_loop()
        self.server: asyncio.base_events.Server | None = None
        self.port: int | None = None

    def _route(self, request: WSUpgradeRequest) -> Any:
        robot = robot_of(request.path)
        if robot is None:
            return None  # picows answers 404
        scope: dict[str, Any] = {
            "type": "websocket", "path": request.path.split(b"?", 1)[0].decode("latin-1"),
            "path_params": {"robot": robot},
            "headers": [(k.lower().encode("latin-1"), v.encode("latin-1")) for k, v in request.headers.items()],
        }
        if not origin_checked(self.state, scope):
            return WSUpgradeResponseWithListener(WSUpgradeResponse.create_error_response(HTTPStatus.FORBIDDEN), None)
        return _Connection(self, scope)

    async def start(self, host: str, port: int) -> int:
        settings = self.state.settings
        try:
            self.server = await ws_create_server(
                # frames up to twice the message bound are read whole and refused here with a close handshake
                # (1009); beyond, picows refuses them as it parses the header
                self._route, host, port, ssl=ssl_context(settings), max_frame_size=2 * self.max_message_bytes,
                websocket_handshake_timeout=settings.hello_timeout_s, logger_name="wrench.stream",
                enable_auto_pong=True, reuse_address=True)
        except OSError as exc:
            raise OSError(f"the lean stream could not listen on {host}:{port} ({exc.strerror or exc}): is another "
                          "service (an earlier `wrench serve`) using the port? Choose another with --stream-port "
                          "(or WRENCH_STREAM_PORT), or 0 for none") from exc
        self.port = int(self.server.sockets[0].getsockname()[1])
        return self.port

    async def stop(self, grace_s: float = 2.0) -> None:
        """Stop listening, end every open stream (close 1001) and wait for them to finish."""
        if self.server is not None:
            self.server.close()
        tasks = [c.task for c in list(self.connections) if c.task is not None and not c.task.done()]
        for task in tasks:
            task.cancel()
        if tasks:
            await asyncio.wait(tasks, timeout=grace_s)
        if self.server is not None:
            try:
                await asyncio.wait_for(self.server.wait_closed(), grace_s)
            except TimeoutError:
                pass


async def start_lean(state: Any, host: str, port: int) -> tuple[LeanServer, int]:
    """Start the lean stream server on the running loop; returns it and the bound port (0 picks a free one)."""
    server = LeanServer(state)
    bound = await server.start(host, port)
    return server, bound
