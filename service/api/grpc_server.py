"""gRPC beside HTTP: unary `Estimate` and bidirectional `Stream` (service/api/proto/wrench.proto).

The servicer runs on grpc.aio inside the same event loop as the HTTP app, so it uses the same `ServiceState`
(registry, estimator objects, metrics) without locks, and streams reuse `StreamSession` and `OutQueue`: the
same hello, samples, controls, answers, errors and slow-consumer policy as the WebSocket. Errors of the unary
call and of a bad hello abort with the gRPC status matching the HTTP one and the same text; a bad sample gets an
`Error` message and the stream stays open.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import AsyncIterator
from typing import Any

import grpc
import numpy as np

from service.api.codec import (
    FLAG_STALE_MODEL,
    SENSOR_FIELDS,
    channel_spec,
    condition_numbers,
    contact_flags,
    flag_names,
    out_of_range_channels,
    parse_request,
    request_contact,
)
from service.api.errors import HelloTimeout, ProtocolError, reason
from service.api.outqueue import OutQueue, SlowConsumer
from service.api.proto import wrench_pb2 as pb
from service.api.proto import wrench_pb2_grpc as pb_grpc
from service.api.realtime import CONTROL, ERROR, SAMPLE, Realtime, error_frame
from service.api.routes import contact_batch, estimate_batch
from service.api.session import StreamSession
from service.api.state import estimate_locked
from service.api.validate import check_estimate
from service.errors import JointCountMismatch, ShapeError, WrenchError

log = logging.getLogger("wrench.api")

#: The gRPC status of every HTTP status a WrenchError carries (the reason string travels as the `error` trailer).
STATUS = {
    400: grpc.StatusCode.INVALID_ARGUMENT, 401: grpc.StatusCode.UNAUTHENTICATED,
    403: grpc.StatusCode.PERMISSION_DENIED, 404: grpc.StatusCode.NOT_FOUND, 408: grpc.StatusCode.DEADLINE_EXCEEDED,
    409: grpc.StatusCode.FAILED_PRECONDITION, 429: grpc.StatusCode.RESOURCE_EXHAUSTED,
    413: grpc.StatusCode.RESOURCE_EXHAUSTED, 422: grpc.StatusCode.INVALID_ARGUMENT,
    500: grpc.StatusCode.INTERNAL, 503: grpc.StatusCode.UNAVAILABLE,
}


def status_of(exc: WrenchError) -> grpc.StatusCode:
    return STATUS.get(exc.http_status, grpc.StatusCode.INVALID_ARGUMENT)


class _Malformed:
    """What a request that is not valid protobuf decodes to: answered INVALID_ARGUMENT, never UNKNOWN."""

    __slots__ = ("problem",)

    def __init__(self, problem: str):
        self.problem = problem

    def WhichOneof(self, name: str) -> None:  # noqa: N802 - the protobuf method's name
        return None


def _lenient(message_type: Any) -> Any:
    def parse(data: bytes) -> Any:
        try:
            return message_type.FromString(data)
        except Exception as exc:  # DecodeError, and whatever a truncated varint raises
            return _Malformed(f"not a valid {message_type.DESCRIPTOR.name} protobuf message ({str(exc)[:80]})")

    return parse


def _unexpected(which: str | None) -> ProtocolError:
    if which is None:
        return ProtocolError("a message that is not a valid StreamRequest (malformed protobuf, or none of its "
                             "fields set); the stream stays open")
    return ProtocolError(f"unexpected message {which!r} in a running stream (one hello per stream)")


def _rows(values: Any, n: int, width: int, what: str, allow_one: bool) -> np.ndarray | None:
    """Flat repeated doubles -> [n, width] (or [width] when one row is given for every sample)."""
    if not len(values):
        return None
    arr = np.array(values, dtype=np.float64)
    if allow_one and arr.size == width:
        return arr
    if arr.size != n * width:
        if n == 1 and not allow_one:
            raise JointCountMismatch(what, width, arr.size)
        raise ShapeError(what, f"{n}*{width} values" + (f" or {width}" if allow_one else ""), (arr.size,))
    return arr if n == 1 else arr.reshape(n, width)  # one sample: checked (and named) as HTTP checks one


class WrenchServicer(pb_grpc.WrenchServicer):
    def __init__(self, state: Any):
        self.state = state

    async def Estimate(self, request: pb.EstimateRequest, context: grpc.aio.ServicerContext) -> pb.EstimateResponse:
        state = self.state
        t0 = time.perf_counter()
        if isinstance(request, _Malformed):
            state.metrics.errors.labels("protocol_error").inc()
            await context.abort(grpc.StatusCode.INVALID_ARGUMENT, request.problem,
                                trailing_metadata=(("error", "protocol_error"),))
        try:
            bundle = state.bundle(request.robot, request.version or None)
            dof = bundle.robot.dof
            n = request.n_samples or 1
            body: dict[str, Any] = {}
            for name in ("q", "qd", "qdd", "tau", "cur"):
                arr = _rows(getattr(request, name), n, dof, name, allow_one=False)
                if arr is not None:
                    body[name] = arr
            for name in ("g", "load_com", "fap"):
                arr = _rows(getattr(request, name), n, 3, name, allow_one=True)
                if arr is not None:
                    body[name] = arr
            for name in SENSOR_FIELDS:  # ft [6], tendon_* [k]: the model checks the width and names it
                values = getattr(request, name)
                if len(values):
                    arr = np.array(values, dtype=np.float64)
                    if arr.size % n:
                        raise ShapeError(name, f"n_samples ({n}) rows of equal length", (arr.size,))
                    body[name] = arr.reshape(n, -1) if n > 1 else arr
            if len(request.load_mass):
                lm = np.array(request.load_mass, dtype=np.float64)
                body["load_mass"] = float(lm[0]) if lm.size == 1 else lm
            parsed = parse_request(body, state.limits(bundle.robot), state.settings.joint_limit_policy,
                                   state.settings.max_batch, channel_spec(bundle))
            spec = request_contact(bundle, _contact(request.contact) if request.HasField("contact") else None)
            if parsed.inputs.n_samples > state.settings.large_batch_samples:
                # off the loop, on the bundle's private batch copy (estimators are not thread-safe)
                est, contact = await asyncio.to_thread(_estimate_on_copy, state, bundle, parsed.inputs, spec)
            else:
                est = await estimate_batch(bundle, parsed.inputs, state.settings.batch_chunk)
                contact = None
                if spec is not None:
                    contact = await contact_batch(bundle, est, parsed.inputs.q, spec, state.settings.batch_chunk)
            check_estimate(est, contact, parsed.single)
        except WrenchError as exc:
            state.metrics.errors.labels(reason(exc)).inc()
            await context.abort(status_of(exc), str(exc), trailing_metadata=(("error", reason(exc)),))
            raise  # unreachable: abort raises
        flags = contact_flags(est.flags | parsed.limit_flags, contact)
        if state.active_version(request.robot) != bundle.version:
            flags = flags | FLAG_STALE_MODEL
        cond = condition_numbers(est)
        kind = bundle.manifest.kind
        resp = pb.EstimateResponse(
            robot=request.robot, version=bundle.version, kind=kind, frame=est.frame, n_samples=est.n_samples,
            wrench=est.wrench.ravel().tolist(), sigma=[] if est.sigma is None else est.sigma.ravel().tolist(),
            flags=flags.tolist(), flag_names=[pb.FlagNames(names=flag_names(int(b))) for b in flags],
            condition_number=[] if cond is None else cond.tolist(),
            singular_values=[] if est.singular_values is None else est.singular_values.ravel().tolist(),
            tau_ext=[] if est.tau_ext is None else est.tau_ext.ravel().tolist(),
        )
        if contact is not None:
            resp.frame = contact.spec.axes
            resp.contact.CopyFrom(_contact_pb(contact.spec))
            resp.components.extend(contact.components)
            resp.contact_values.extend(_contact_values(contact, i) for i in range(contact.n_samples))
            if contact.spec.model == "wrench":
                del resp.wrench[:]
                resp.wrench.extend(contact.values.ravel().tolist())
            else:
                del resp.wrench[:]
            if contact.sigma is None:
                del resp.sigma[:]
        if est.dynamics_ignored is not None:
            resp.dynamics_ignored_nm.extend(est.dynamics_ignored.tolist())
        if est.out_of_range is not None:
            resp.out_of_range_channels.extend(pb.FlagNames(names=out_of_range_channels(est, i) or [])
                                              for i in range(est.n_samples))
        m = state.metrics
        m.request_seconds.labels(request.robot, kind).observe(time.perf_counter() - t0)
        m.estimates.labels(request.robot, kind, "grpc").inc(est.n_samples)
        return resp

    async def Stream(self, request_iterator: AsyncIterator[pb.StreamRequest],
                     context: grpc.aio.ServicerContext) -> None:
        state = self.state
        settings = state.settings
        it = request_iterator.__aiter__()
        ticket = None
        session = None
        try:
            # Counted from the call's start: a stream still waiting for its hello holds a place.
            ticket = state.admit("grpc", _peer_host(context.peer()))
            try:
                first = await asyncio.wait_for(it.__anext__(), settings.hello_timeout_s)
            except StopAsyncIteration:
                return
            except TimeoutError:
                state.metrics.admission_refused.labels("grpc", "hello_timeout").inc()
                raise HelloTimeout(settings.hello_timeout_s) from None
            if first.WhichOneof("msg") != "hello":
                raise ProtocolError("the first message of a stream must be a hello")
            h = first.hello
            hello: dict[str, Any] = {"type": "hello", "version": h.version or None}
            if h.rate_hz:
                hello["rate_hz"] = h.rate_hz
            if len(h.channels):
                hello["channels"] = list(h.channels)
            if len(h.g):
                hello["g"] = list(h.g)
            if h.drift_time_constant_s:
                hello["drift_time_constant_s"] = h.drift_time_constant_s
            if h.HasField("payload"):
                hello["payload"] = _payload(h.payload)
            if h.HasField("contact"):
                hello["contact"] = _contact(h.contact)
            if h.HasField("deadline_s"):
                hello["deadline_s"] = h.deadline_s
            session = StreamSession(state, h.robot, hello, "grpc")
        except WrenchError as exc:
            state.metrics.errors.labels(reason(exc)).inc()
            await context.abort(status_of(exc), str(exc), trailing_metadata=(("error", reason(exc)),))
            return
        except Exception:
            log.exception("opening a gRPC streaming session failed")
            state.metrics.errors.labels("internal").inc()
            await context.abort(grpc.StatusCode.INTERNAL, "internal error; it is logged on the server")
            return
        finally:
            if session is None and ticket is not None:
                ticket.release()
        gauge = state.metrics.active_sessions.labels("grpc")
        gauge.inc()
        overflow: list[str] = []
        try:
            await context.write(self._info(session))
            if session.deadline_s is None:
                async for out in self._serve(session, it, overflow):
                    await context.write(out)
            else:
                await self._serve_realtime(session, it, context, overflow)
        finally:
            gauge.dec()
            ticket.release()
            session.close()
        if overflow:
            await context.abort(grpc.StatusCode.RESOURCE_EXHAUSTED, overflow[0])

    @staticmethod
    def _info(session: StreamSession) -> pb.StreamResponse:
        info = session.info()
        return pb.StreamResponse(session=pb.SessionInfo(
            session_id=info["session_id"], robot=info["robot"], version=info["version"], kind=info["kind"],
            frame=info["frame"], dof=info["dof"], joint_names=info["joint_names"], channels=info["channels"],
            rate_hz=info["rate_hz"] or 0.0, queue_size=info["queue_size"], slow_consumer=info["slow_consumer"],
            joint_limit_policy=info["joint_limit_policy"],
            contact=_contact_pb(session.contact_spec) if session.contact_spec is not None else None,
            components=info.get("components", []), deadline_s=info["deadline_s"] or 0.0,
            batch_window_us=info["batch_window_us"]))

    async def _serve_realtime(self, session: StreamSession, it: AsyncIterator[pb.StreamRequest],
                              context: grpc.aio.ServicerContext, overflow: list[str]) -> None:
        """A stream with a deadline (service.api.realtime): this task reads eagerly, a sender task writes."""
        settings = self.state.settings
        now = time.perf_counter

        async def send(frame: dict[str, Any]) -> None:
            await context.write(_frame_pb(session, frame))

        rt = Realtime(session, settings.queue_size, settings.fold_max, send)
        sender = asyncio.create_task(rt.run())
        try:
            async for req in it:
                t_read = now()
                which = req.WhichOneof("msg")
                if which == "sample":
                    await rt.offer(SAMPLE, _sample_dict(session, req.sample), t_read)
                elif which in ("payload", "tare", "drift", "reset"):
                    await rt.offer(CONTROL, _control_dict(req, which), t_read)
                else:
                    exc = _unexpected(which)
                    await rt.offer(ERROR, error_frame(exc), t_read)
                if rt.closed or sender.done():
                    break
        finally:
            rt.close()
            try:
                await asyncio.wait_for(sender, timeout=2.0)
            except (asyncio.CancelledError, Exception):  # noqa: S110 - whatever the last write raised
                pass
        if rt.overflow is not None:
            self.state.metrics.errors.labels("slow_consumer").inc()
            overflow.append(rt.overflow)

    async def _serve(self, session: StreamSession, it: AsyncIterator[pb.StreamRequest],
                     overflow: list[str]) -> AsyncIterator[pb.StreamResponse]:
        """A stream without a deadline: every sample answered in order through the bounded OutQueue."""
        settings = self.state.settings
        state = self.state
        sm = session.metrics
        period = session.period
        now = time.perf_counter

        def dropped() -> None:
            session.dropped += 1
            sm.dropped()

        queue = OutQueue(settings.queue_size, settings.slow_consumer == "drop-oldest", dropped)

        async def reader() -> None:
            try:
                async for req in it:
                    t_recv = now()
                    out, is_answer = await self._handle(session, req, t_recv)
                    queue.put(out, t_recv, is_answer)
                    if queue.should_yield:
                        await asyncio.sleep(0)
            except SlowConsumer as exc:
                state.metrics.errors.labels("slow_consumer").inc()
                overflow.append(f"slow consumer: {exc}")
            finally:
                queue.close()

        task = asyncio.create_task(reader())
        try:
            while True:
                item = await queue.get()
                if item is None:
                    break
                queue.busy = True
                yield item[0]
                queue.busy = False
                if item[2]:
                    sm.sent(now() - item[1], period)
        finally:
            task.cancel()

    @staticmethod
    async def _handle(session: StreamSession, req: pb.StreamRequest, t_recv: float) -> tuple[pb.StreamResponse, bool]:
        which = req.WhichOneof("msg")
        seq = None
        try:
            if which == "sample":
                s = req.sample
                seq = s.seq
                d = _sample_dict(session, s)
                session.metrics.received(t_recv)
                a = await session.sample_async(d, t_recv)
                return pb.StreamResponse(answer=_answer_pb(session, a)), True
            if which not in ("payload", "tare", "drift", "reset"):
                raise _unexpected(which)
            ack = session.control(_control_dict(req, which))
            return pb.StreamResponse(ack=pb.Ack(control=ack["control"], tared=ack["tared"],
                                                drift_tracking=ack["drift_tracking"], offset=ack["offset"])), False
        except WrenchError as exc:
            session.state.metrics.errors.labels(reason(exc)).inc()
            err = pb.Error(seq=seq or 0, has_seq=seq is not None, error=reason(exc), detail=str(exc))
            return pb.StreamResponse(error=err), False
        except Exception:
            log.exception("gRPC streaming sample failed")
            session.state.metrics.errors.labels("internal").inc()
            err = pb.Error(seq=seq or 0, has_seq=seq is not None, error="internal",
                           detail="internal error; the sample was not estimated and the stream stays open")
            return pb.StreamResponse(error=err), False


def _estimate_on_copy(state: Any, bundle: Any, inputs: Any, spec: Any) -> tuple[Any, Any]:
    """A large unary request's estimate and contact answer, in a worker thread, on the bundle's batch copy."""
    copy = state.batch_copy(bundle)
    est = estimate_locked(copy, inputs)
    return est, None if spec is None else copy.contact.answer(est, inputs.q, spec)


def _peer_host(peer: str) -> str:
    """The client's address of a gRPC peer string (ipv4:1.2.3.4:5678, ipv6:[::1]:5678, unix:...), port dropped."""
    kind, _, rest = peer.partition(":")
    if kind == "ipv6" and rest.startswith("["):
        return rest[1:rest.find("]")]
    if kind == "ipv4":
        return rest.rpartition(":")[0] or rest
    return peer or "unknown"


def _sample_dict(session: StreamSession, s: pb.Sample) -> dict[str, Any]:
    """A Sample message as the wire object StreamSession.prepare checks (only the session's channels)."""
    d: dict[str, Any] = {"seq": s.seq}
    if s.HasField("t"):
        d["t"] = s.t
    for ch in session.channels:
        if ch == "load_mass":
            if s.HasField("load_mass"):
                d[ch] = s.load_mass
        else:
            v = getattr(s, ch)
            if len(v):
                d[ch] = list(v)
    return d


def _control_dict(req: pb.StreamRequest, which: str) -> dict[str, Any]:
    if which == "payload":
        return {"type": "payload", **_payload(req.payload)}
    if which == "tare":
        return {"type": "tare", "clear": req.tare.clear}
    if which == "drift":
        msg: dict[str, Any] = {"type": "drift", "on": req.drift.on}
        if req.drift.time_constant_s:
            msg["time_constant_s"] = req.drift.time_constant_s
        return msg
    return {"type": "reset"}


def _frame_pb(session: StreamSession, frame: dict[str, Any]) -> pb.StreamResponse:
    """A realtime frame (answer, skipped, ack, error) as its StreamResponse."""
    kind = frame["type"]
    if kind == "answer":
        return pb.StreamResponse(answer=_answer_pb(session, frame))
    if kind == "skipped":
        return pb.StreamResponse(skipped=pb.Skipped(seq=frame["seq"] or 0, count=frame["count"],
                                                    age_us=frame["age_us"]))
    if kind == "ack":
        return pb.StreamResponse(ack=pb.Ack(control=frame["control"], tared=frame["tared"],
                                            drift_tracking=frame["drift_tracking"], offset=frame["offset"]))
    seq = frame.get("seq")
    return pb.StreamResponse(error=pb.Error(seq=seq or 0, has_seq=seq is not None, error=frame["error"],
                                            detail=frame["detail"]))


def _answer_pb(session: StreamSession, a: dict[str, Any]) -> pb.Answer:
    """An answer dict (StreamSession.finish) as its Answer message."""
    nan = math.nan
    ans = pb.Answer(seq=a["seq"] or 0, flags=session.last_flags, flag_names=a["flags"],
                    version=a["version"], tared=a["tared"], drift_tracking=a["drift_tracking"],
                    dropped=a["dropped"], latency_us=a["latency_us"])
    if "wrench" in a:
        ans.wrench.extend(nan if v is None else v for v in a["wrench"])
    if session.contact_spec is not None:
        obs = a["observability"]
        cv = ans.contact
        cv.values.extend(nan if v is None else v for v in a[session.contact_spec.field_name])
        cv.observable.extend(v is not None for v in a[session.contact_spec.field_name])
        cv.rank = obs["rank"]
        cv.noise_gain.extend(nan if v is None else v for v in obs["noise_gain"])
        cv.weakest_direction.extend(obs["weakest_direction"])
        cv.weakest_noise_gain = nan if obs["weakest_noise_gain"] is None else obs["weakest_noise_gain"]
        cv.unobservable.update(obs["unobservable"])
    if a.get("dynamics_ignored_nm") is not None:
        ans.dynamics_ignored_nm = a["dynamics_ignored_nm"]
    if a.get("out_of_range_channels"):
        ans.out_of_range_channels.extend(a["out_of_range_channels"])
    if a["sigma"] is not None:
        ans.sigma.extend(a["sigma"])
    if a["t"] is not None:
        ans.t = a["t"]
    if a["condition_number"] is not None:
        ans.condition_number = a["condition_number"]
    if "skipped" in a:
        ans.skipped = a["skipped"]
        ans.state_gap = a.get("state_gap", 0)
    if "age_us" in a:
        ans.age_us = a["age_us"]
    return ans


def _contact(c: pb.Contact) -> dict[str, Any]:
    """A Contact message as the wire object ContactSpec.parse reads (empty fields: the defaults)."""
    out: dict[str, Any] = {}
    for name in ("model", "point", "axes"):
        if getattr(c, name):
            out[name] = getattr(c, name)
    if len(c.offset_m):
        out["offset_m"] = list(c.offset_m)
    return out


def _contact_pb(spec: Any) -> pb.Contact:
    return pb.Contact(model=spec.model, point=spec.point, offset_m=list(spec.offset_m), axes=spec.axes)


def _contact_values(contact: Any, i: int) -> pb.ContactValues:
    obs = contact.observability(i)
    nan = math.nan
    return pb.ContactValues(
        values=contact.values[i].tolist(), observable=contact.observable[i].tolist(), rank=obs["rank"],
        noise_gain=[nan if v is None else v for v in obs["noise_gain"]], weakest_direction=obs["weakest_direction"],
        weakest_noise_gain=nan if obs["weakest_noise_gain"] is None else obs["weakest_noise_gain"],
        unobservable=obs["unobservable"])


def _payload(p: pb.Payload) -> dict[str, Any]:
    out: dict[str, Any] = {}
    if p.HasField("load_mass"):
        out["load_mass"] = p.load_mass
    if len(p.load_com):
        out["load_com"] = list(p.load_com)
    if len(p.fap):
        out["fap"] = list(p.fap)
    return out


def add_servicer(servicer: WrenchServicer, server: Any) -> None:
    """pb_grpc.add_WrenchServicer_to_server with deserializers that turn malformed bytes into INVALID_ARGUMENT."""
    handlers = {
        "Estimate": grpc.unary_unary_rpc_method_handler(
            servicer.Estimate, request_deserializer=_lenient(pb.EstimateRequest),
            response_serializer=pb.EstimateResponse.SerializeToString),
        "Stream": grpc.stream_stream_rpc_method_handler(
            servicer.Stream, request_deserializer=_lenient(pb.StreamRequest),
            response_serializer=pb.StreamResponse.SerializeToString),
    }
    server.add_generic_rpc_handlers((grpc.method_handlers_generic_handler("wrench.v1.Wrench", handlers),))
    with contextlib.suppress(AttributeError):  # grpcio >= 1.62
        server.add_registered_method_handlers("wrench.v1.Wrench", handlers)


def server_credentials(settings: Any) -> grpc.ServerCredentials | None:
    """TLS credentials of the gRPC port from the same PEM files as HTTP (None: plaintext); client CA: mTLS."""
    cert, key, ca = (getattr(settings, n, None) for n in ("tls_certfile", "tls_keyfile", "tls_client_ca"))
    if cert is None or key is None:
        return None
    root = open(ca, "rb").read() if ca is not None else None  # noqa: SIM115 - small PEM files, read once
    pair = (open(key, "rb").read(), open(cert, "rb").read())  # noqa: SIM115
    return grpc.ssl_server_credentials([pair], root_certificates=root, require_client_auth=root is not None)


async def start_grpc(state: Any, host: str, port: int) -> tuple[grpc.aio.Server, int]:
    """Start the gRPC server on the running loop; returns it and the bound port (port 0 picks a free one)."""
    server = grpc.aio.server(options=[("grpc.so_reuseport", 0)])
    add_servicer(WrenchServicer(state), server)
    problem = (f"gRPC could not bind {host}:{port}: is another service (an earlier `wrench serve`) using the port? "
               "Choose another with --grpc-port (or WRENCH_GRPC_PORT), or 0 for no gRPC server")
    credentials = server_credentials(state.settings)
    try:
        bound = (server.add_insecure_port(f"{host}:{port}") if credentials is None
                 else server.add_secure_port(f"{host}:{port}", credentials))
    except RuntimeError as exc:  # grpcio raises a RuntimeError that names neither the cause nor the fix
        raise OSError(problem) from exc
    if bound == 0:
        raise OSError(problem)
    await server.start()
    return server, bound
