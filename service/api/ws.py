"""WebSocket streaming: `WS /v1/robots/{robot}/stream` (protocol in `service.api.session`).

The endpoint is a plain ASGI callable (no per-message Starlette or pydantic work): a receive loop decodes each
frame with orjson or msgpack, checks it with plain Python and numpy, runs the session's estimator step and puts
the encoded answer on the session's bounded `OutQueue`; a sender task writes the queue to the socket. Hello
errors close the socket with code 4000 + the HTTP status of the error (4404 unknown robot or version, 4422 bad
hello); a bad sample gets an error frame and the session stays open. The lean stream port (service.api.leanws)
runs this same endpoint behind picows, with its own transport label.
"""

from __future__ import annotations

import asyncio
import logging
import time
from typing import Any

from pydantic import ValidationError

from service.api.codec import dumps_json, dumps_msgpack, loads_json, loads_msgpack
from service.api.errors import HelloTimeout, ProtocolError, reason
from service.api.outqueue import OutQueue, SlowConsumer
from service.api.realtime import CONTROL, ERROR, SAMPLE, Realtime, error_frame, reason_of
from service.api.schemas import Answer, Hello, Sample
from service.api.session import StreamSession
from service.errors import WrenchError
from service.estimators.base import JointInputs

log = logging.getLogger("wrench.api")


def origin_allowed(scope: dict[str, Any], allowed: list[str]) -> bool:
    """Whether a WebSocket handshake may proceed, by its Origin header (a browser always sends one).

    No Origin: a controller, a script, a non-browser client: allowed. Otherwise the Origin's host[:port] must be
    the one the client connected to (the Host header: a page the service itself serves), or one of `allowed`
    (full origins such as https://dashboard.example.com, or '*' for any): a page on another site cannot open a
    session with the visitor's network position.
    """
    headers = dict(scope.get("headers") or [])
    origin = headers.get(b"origin")
    if origin is None:
        return True
    text = origin.decode("latin-1").strip().rstrip("/").lower()
    if "*" in allowed or text in {a.strip().rstrip("/").lower() for a in allowed}:
        return True
    host = headers.get(b"host", b"").decode("latin-1").strip().lower()
    netloc = text.split("://", 1)[1] if "://" in text else ""
    return bool(host) and netloc == host


def origin_checked(state: Any, scope: dict[str, Any]) -> bool:
    """`origin_allowed` under the service's allow-list; a refusal is counted (errors{reason="origin_refused"})."""
    if origin_allowed(scope, state.settings.allowed_origins):
        return True
    state.metrics.errors.labels("origin_refused").inc()
    return False


def _close_reason(text: str) -> str:
    data = text.encode()[:120]
    return data.decode(errors="ignore")


class StreamEndpoint:
    """ASGI app of one WebSocket streaming session."""

    def __init__(self, state: Any, transport: str = "websocket"):
        self.state = state
        self.transport = transport  # the metrics' transport label (service.api.leanws serves "websocket-lean")

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        state = self.state
        msg = await receive()
        if msg["type"] != "websocket.connect":
            return
        if not origin_checked(state, scope):
            await send({"type": "websocket.close", "code": 1008})  # before the accept: an HTTP 403
            return
        await send({"type": "websocket.accept"})
        robot = scope.get("path_params", {}).get("robot", "")
        client = scope.get("client")
        ticket = None
        session = None
        try:
            # Admission counts this connection from now on: a handshake still waiting for its hello holds a place.
            ticket = state.admit(self.transport, str(client[0]) if client else "unknown")
            timeout = state.settings.hello_timeout_s
            try:
                msg = await asyncio.wait_for(receive(), timeout)
            except TimeoutError:
                state.metrics.admission_refused.labels(self.transport, "hello_timeout").inc()
                raise HelloTimeout(timeout) from None
            if msg["type"] != "websocket.receive":
                return
            text = msg.get("text")
            hello = loads_json(text) if text is not None else loads_msgpack(msg.get("bytes") or b"")
            session = StreamSession(state, robot, hello, self.transport)
        except WrenchError as exc:
            state.metrics.errors.labels(reason(exc)).inc()
            await send({"type": "websocket.send", "text": dumps_json(error_frame(exc)).decode()})
            await send({"type": "websocket.close", "code": 4000 + exc.http_status, "reason": _close_reason(str(exc))})
            return
        except Exception:
            log.exception("opening a streaming session failed")
            state.metrics.errors.labels("internal").inc()
            await send({"type": "websocket.send", "text": dumps_json(error_frame(RuntimeError())).decode()})
            await send({"type": "websocket.close", "code": 1011, "reason": "internal error"})
            return
        finally:
            if session is None and ticket is not None:
                ticket.release()
        gauge = state.metrics.active_sessions.labels(self.transport)
        gauge.inc()
        try:
            if session.deadline_s is None:
                await self._run(session, receive, send)
            else:
                await self._run_realtime(session, receive, send, scope.get("extensions") or {})
        finally:
            gauge.dec()
            ticket.release()
            session.close()

    async def _run_realtime(self, session: StreamSession, receive: Any, send: Any,
                            extensions: dict[str, Any]) -> None:
        """A session with a deadline (service.api.realtime): this task reads eagerly, a sender task sends.

        A transport whose send does not block while it has room (the lean port) offers `wrench.send_now`: a pair
        `(send_now(text, data) -> bool, waiting() -> bool)`; the reader then sends the frames it made itself.
        """
        settings = self.state.settings
        binary = session.framing == "msgpack"
        encode = dumps_msgpack if binary else dumps_json
        key = "bytes" if binary else "text"
        now = time.perf_counter
        errors = self.state.metrics.errors

        async def send_frame(frame: dict[str, Any]) -> None:
            out = encode(frame)
            await send({"type": "websocket.send", key: out if binary else out.decode()})

        send_now = waiting = None
        direct = extensions.get("wrench.send_now")
        if direct is not None:
            raw_send_now, waiting = direct
            text = not binary

            def send_now(frame: dict[str, Any]) -> bool:
                return bool(raw_send_now(text, encode(frame)))

        rt = Realtime(session, settings.queue_size, settings.fold_max, send_frame, send_now, waiting)
        await send_frame(session.info())
        sender = asyncio.create_task(rt.run())
        offer = rt.offer
        try:
            while not rt.closed:
                msg = await receive()
                t_read = now()
                if msg["type"] != "websocket.receive":
                    break
                try:
                    text = msg.get("text")
                    obj = loads_json(text) if text is not None else loads_msgpack(msg["bytes"])
                    if type(obj) is not dict:
                        raise ProtocolError("expected an object: a sample {\"seq\", \"q\", \"tau\"} or a control")
                except WrenchError as exc:
                    self.state.metrics.error(reason_of(exc))
                    await offer(ERROR, error_frame(exc), t_read)
                    continue
                await offer(SAMPLE if obj.get("type", "sample") == "sample" else CONTROL, obj, t_read)
                if sender.done():  # the client went away mid-send
                    break
        finally:
            rt.close()
            try:
                await asyncio.wait_for(sender, timeout=2.0)
            except (asyncio.CancelledError, Exception):  # noqa: S110 - whatever the last send raised
                pass
        if rt.overflow is not None:
            errors.labels("slow_consumer").inc()
            try:
                await send({"type": "websocket.close", "code": 1008, "reason": _close_reason(rt.overflow)})
            except Exception:  # noqa: S110 - the client may be gone already
                pass

    async def _run(self, session: StreamSession, receive: Any, send: Any) -> None:
        state = self.state
        settings = state.settings
        sm = session.metrics
        binary = session.framing == "msgpack"
        encode = dumps_msgpack if binary else dumps_json
        key = "bytes" if binary else "text"
        period = session.period
        now = time.perf_counter

        def dropped() -> None:
            session.dropped += 1
            sm.dropped()

        queue = OutQueue(settings.queue_size, settings.slow_consumer == "drop-oldest", dropped)
        info = encode(session.info())
        await send({"type": "websocket.send", key: info if binary else info.decode()})

        async def sender() -> None:
            get = queue.get
            while True:
                item = await get()
                if item is None:
                    return
                frame, t_recv, is_answer = item
                queue.busy = True
                await send({"type": "websocket.send", key: frame})
                queue.busy = False
                if is_answer:
                    sm.sent(now() - t_recv, period)

        task = asyncio.create_task(sender())
        close: tuple[int, str] | None = None
        try:
            while True:
                msg = await receive()
                t_recv = now()
                if msg["type"] != "websocket.receive":
                    break
                seq = None
                is_answer = False
                try:
                    text = msg.get("text")
                    obj = loads_json(text) if text is not None else loads_msgpack(msg["bytes"])
                    if type(obj) is not dict:
                        raise ProtocolError("expected an object: a sample {\"seq\", \"q\", \"tau\"} or a control")
                    seq = obj.get("seq")
                    if obj.get("type", "sample") == "sample":
                        sm.received(t_recv)
                        answer = await session.sample_async(obj, t_recv)
                        t3 = now()
                        out = encode(answer)
                        sm.serialise.observe(now() - t3)
                        is_answer = True
                    else:
                        out = encode(session.control(obj))
                except WrenchError as exc:
                    state.metrics.errors.labels(reason(exc)).inc()
                    out = encode(error_frame(exc, seq if isinstance(seq, int) else None))
                except Exception:
                    log.exception("streaming sample failed")
                    state.metrics.errors.labels("internal").inc()
                    out = encode(error_frame(RuntimeError(), seq if isinstance(seq, int) else None))
                if task.done():  # the sender stopped: the client went away
                    break
                try:
                    queue.put(out if binary else out.decode(), t_recv, is_answer)
                except SlowConsumer as exc:
                    state.metrics.errors.labels("slow_consumer").inc()
                    close = (1008, _close_reason(f"slow consumer: {exc}"))
                    break
                if queue.should_yield:  # let the sender write it before the next sample
                    await asyncio.sleep(0)
        finally:
            queue.close()
            if close is not None:
                task.cancel()
            try:
                await asyncio.wait_for(task, timeout=2.0)
            except (asyncio.CancelledError, Exception):  # whatever the last send raised
                pass
            if close is not None:
                try:
                    await send({"type": "websocket.close", "code": close[0], "reason": close[1]})
                except Exception:  # the client may be gone already
                    pass


def naive_endpoint(state: Any) -> Any:
    """The baseline of the benchmark: pydantic-validated messages, JointInputs.build, model_dump_json per sample."""
    from starlette.websockets import WebSocket, WebSocketDisconnect

    async def naive(websocket: WebSocket) -> None:
        robot = websocket.path_params["robot"]
        await websocket.accept()
        try:
            hello = Hello.model_validate_json(await websocket.receive_text())
            bundle = state.bundle(robot, hello.version)
        except (ValidationError, WrenchError) as exc:
            await websocket.send_text(dumps_json({"type": "error", "detail": str(exc)}).decode())
            await websocket.close(code=4422)
            return
        await websocket.send_text(dumps_json({"type": "session", "version": bundle.version}).decode())
        while True:
            try:
                text = await websocket.receive_text()
            except WebSocketDisconnect:
                return
            t0 = time.perf_counter()
            try:
                s = Sample.model_validate_json(text)
                q = s.q if s.q is not None else [0.0] * bundle.robot.dof  # a model without q never reads it
                inputs = JointInputs.build(bundle.robot, q, qd=s.qd, tau=s.tau, cur=s.cur, gravity=s.g,
                                           load_mass=s.load_mass, load_com=s.load_com, fap=s.fap, ft=s.ft,
                                           tendon_pos=s.tendon_pos, tendon_tension=s.tendon_tension)
                est = bundle.estimate(inputs)
                answer = Answer(seq=s.seq, t=s.t, wrench=est.wrench[0].tolist(),
                                sigma=None if est.sigma is None else est.sigma[0].tolist(), flags=est.flag_names(0),
                                condition_number=None, version=bundle.version, tared=False, drift_tracking=False,
                                dropped=0, latency_us=(time.perf_counter() - t0) * 1e6)
                await websocket.send_text(answer.model_dump_json())
            except (ValidationError, WrenchError) as exc:
                await websocket.send_text(dumps_json({"type": "error", "detail": str(exc)}).decode())
            except WebSocketDisconnect:
                return

    return naive
