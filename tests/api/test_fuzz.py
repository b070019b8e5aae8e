"""Fuzzing the codec and the session protocol on every transport (hypothesis).

Bodies and frames are drawn from: nested JSON values (to the depth limit and beyond), huge, tiny and non-finite
numbers, booleans and integers beyond 64 bits, unicode names and keys, truncated and random bytes, the wrong
framing (MessagePack where JSON is declared and back), and protobuf messages with any double and any length.
Every answer must be a success or a 4xx / error frame: no 5xx, no `internal` error, no traceback in the log,
no NaN or Inf in a success, and a streaming session that still answers a good sample after every bad frame.
Sizes are chosen for a loaded 2-core machine (the whole module well under 2 minutes).
"""

from __future__ import annotations

import json
import logging
import math

import grpc
import msgpack
import pytest
from fastapi.testclient import TestClient
from hardening_testlib import TAU, Q, start_live, stop_live
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from service.api.app import create_app
from service.api.codec import loads_json, loads_msgpack, parse_request
from service.api.proto import wrench_pb2 as pb
from service.api.settings import Settings
from service.bundles.registry import Registry
from service.errors import WrenchError

FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                       HealthCheck.too_slow])
FEW = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                      HealthCheck.too_slow])
URL = "/v1/robots/iiwa7/wrench"
STREAM = "/v1/robots/iiwa7/stream"
FIELDS = ["q", "qd", "qdd", "tau", "cur", "g", "load_mass", "load_com", "fap", "t", "version", "contact", "ft",
          "seq", "type"]

numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([1e308, -1e308, 1e300, 5e-324, -0.0, 2.2e-308, 1.7976931348623157e308]),
    st.integers(min_value=-(2 ** 70), max_value=2 ** 70),
    st.booleans(),
)
scalars = st.one_of(st.none(), numbers, st.text(max_size=12))
json_values = st.recursive(scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=8), st.dictionaries(st.text(max_size=10), inner, max_size=6)), max_leaves=40)
vectors = st.one_of(st.lists(numbers, min_size=0, max_size=9),
                    st.lists(st.lists(numbers, min_size=6, max_size=8), min_size=1, max_size=3))
good_ish = st.fixed_dictionaries({"q": st.just(Q), "tau": st.just(TAU)},
                                 optional={k: st.one_of(vectors, scalars) for k in FIELDS if k not in ("q", "tau")})
bodies = st.one_of(good_ish, st.dictionaries(st.sampled_from(FIELDS) | st.text(max_size=8), json_values,
                                             max_size=6), json_values)
deep = st.integers(min_value=1, max_value=3000).map(lambda n: "[" * n + "1" + "]" * n)
raw = st.one_of(st.binary(max_size=200), deep.map(str.encode),
                good_ish.map(lambda b: json.dumps(b).encode()).flatmap(
                    lambda data: st.integers(0, len(data)).map(lambda k: data[:k])))


@pytest.fixture(scope="module")
def app_client(template_registry, tmp_path_factory):
    import shutil

    root = tmp_path_factory.mktemp("fuzz") / "models"
    shutil.copytree(template_registry, root)
    with TestClient(create_app(Settings(registry=root, grpc_port=None), Registry(root)),
                    raise_server_exceptions=False) as c:
        yield c


@pytest.fixture
def quiet_log(caplog):
    caplog.set_level(logging.WARNING)
    yield caplog
    bad = [r for r in caplog.records if r.exc_info or "Traceback" in r.getMessage() or r.levelno >= logging.ERROR]
    assert not bad, "\n".join(r.getMessage() for r in bad)


def finite_or_null(value) -> bool:
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, list):
        return all(finite_or_null(v) for v in value)
    return True


# --- codec ---------------------------------------------------------------------------------------------------------
@FUZZ
@given(data=raw)
def test_decoders_raise_only_their_own_errors(data):
    for decode in (loads_json, loads_msgpack):
        try:
            decode(data)
        except WrenchError:
            pass


@FUZZ
@given(body=bodies)
def test_parse_request_raises_only_wrench_errors(app_client, body):
    state = app_client.app.state.wrench
    bundle = state.bundle("iiwa7")
    try:
        text = json.dumps(body)
    except (ValueError, OverflowError):
        return
    try:
        obj = loads_json(text)
        parse_request(obj, state.limits(bundle.robot), "flag", 1000)
    except WrenchError:
        pass


# --- HTTP ----------------------------------------------------------------------------------------------------------
@FUZZ
@given(body=bodies, binary=st.booleans())
def test_http_never_5xx(app_client, quiet_log, body, binary):
    try:
        content = msgpack.packb(body) if binary else json.dumps(body).encode()
    except (ValueError, OverflowError, TypeError):
        return
    r = app_client.post(URL, content=content,
                        headers={"content-type": "application/msgpack" if binary else "application/json"})
    assert r.status_code < 500, r.text
    if r.status_code == 200:
        if not binary:
            assert finite_or_null(r.json()["wrench"])
    else:
        assert r.json()["error"] != "internal" and len(r.text) < 2000, r.text


@FUZZ
@given(data=raw, ctype=st.sampled_from(["application/json", "application/msgpack", "text/plain"]))
def test_http_raw_bytes_never_5xx(app_client, quiet_log, data, ctype):
    r = app_client.post(URL, content=data, headers={"content-type": ctype})
    assert r.status_code < 500, r.text


# --- WebSocket -----------------------------------------------------------------------------------------------------
def _good_sample(seq: int) -> str:
    return json.dumps({"seq": seq, "q": Q, "tau": TAU})


@FEW
@given(frames=st.lists(st.one_of(bodies.map(lambda b: ("text", b)), raw.map(lambda d: ("bytes", d))),
                       min_size=1, max_size=6))
def test_websocket_session_survives_every_bad_frame(app_client, quiet_log, frames):
    with app_client.websocket_connect(STREAM) as ws:
        ws.send_text(json.dumps({"type": "hello", "rate_hz": 100, "deadline_s": 0}))
        assert json.loads(ws.receive_text())["type"] == "session"
        for i, (kind, frame) in enumerate(frames):
            if kind == "text":
                try:
                    ws.send_text(json.dumps(frame))
                except (ValueError, OverflowError):
                    continue
            else:
                ws.send_bytes(frame)  # the wrong framing for a JSON session, or garbage
            out = json.loads(ws.receive_text())
            assert out["type"] in ("answer", "error", "ack"), out
            if out["type"] == "error":
                assert out["error"] != "internal", out
            elif out["type"] == "answer":
                assert finite_or_null(out.get("wrench", []))
            ws.send_text(_good_sample(10_000 + i))
            alive = json.loads(ws.receive_text())
            assert alive["type"] == "answer" and alive["seq"] == 10_000 + i, alive


@FEW
@given(hello=st.one_of(json_values, st.dictionaries(st.sampled_from(
    ["type", "version", "rate_hz", "channels", "payload", "fap", "g", "framing", "contact", "deadline_s",
     "derive", "drift_time_constant_s"]), json_values, max_size=5)))
def test_websocket_bad_hello_closes_with_a_4xxx_code(app_client, quiet_log, hello):
    from starlette.websockets import WebSocketDisconnect

    with app_client.websocket_connect(STREAM) as ws:
        try:
            ws.send_text(json.dumps(hello))
        except (ValueError, OverflowError):
            return
        first = json.loads(ws.receive_text())
        if first["type"] == "session":
            return
        assert first["type"] == "error" and first["error"] != "internal", first
        with pytest.raises(WebSocketDisconnect) as exc:
            ws.receive_text()
        assert 4000 <= exc.value.code < 5000, exc.value.code


# --- gRPC ----------------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def live(template_registry, tmp_path_factory):
    live = start_live(template_registry, tmp_path_factory.mktemp("fuzz-grpc"))
    yield live
    stop_live(live)


doubles = st.floats(allow_nan=True, allow_infinity=True) | st.sampled_from([1e308, 5e-324, -1e300])
pb_samples = st.builds(
    lambda seq, q, tau, fap, mass: pb.Sample(seq=seq, q=q, tau=tau, fap=fap, **({} if mass is None else
                                                                                 {"load_mass": mass})),
    st.integers(-(2 ** 63), 2 ** 63 - 1), st.lists(doubles, max_size=9), st.lists(doubles, max_size=9),
    st.lists(doubles, max_size=4), st.none() | doubles)


@FEW
@given(samples=st.lists(pb_samples | st.binary(max_size=40), min_size=1, max_size=5))
def test_grpc_stream_survives_every_bad_message(live, samples):
    call = live.channel.stream_stream("/wrench.v1.Wrench/Stream", request_serializer=None,
                                      response_deserializer=pb.StreamResponse.FromString)

    def requests():
        yield pb.StreamRequest(hello=pb.Hello(robot="iiwa7", rate_hz=100, channels=["q", "tau", "fap", "load_mass"],
                                              deadline_s=0.0)).SerializeToString()
        for s in samples:
            yield pb.StreamRequest(sample=s).SerializeToString() if isinstance(s, pb.Sample) else s
        good = pb.Sample(seq=424242, q=Q, tau=TAU, fap=[0.0, 0.0, 0.1], load_mass=0.5)
        yield pb.StreamRequest(sample=good).SerializeToString()

    out = list(call(requests(), timeout=120))
    assert out[0].WhichOneof("msg") == "session"
    for m in out[1:]:
        kind = m.WhichOneof("msg")
        if kind == "error":
            assert m.error.error != "internal", m.error
        elif kind == "answer":
            assert all(math.isfinite(v) for v in m.answer.wrench), m.answer
    last = out[-1]
    assert last.WhichOneof("msg") == "answer" and last.answer.seq == 424242  # the stream is alive to the end


@FEW
@given(q=st.lists(doubles, max_size=9), tau=st.lists(doubles, max_size=9), n=st.integers(0, 3),
       garbage=st.none() | st.binary(max_size=30))
def test_grpc_unary_is_ok_or_invalid_argument(live, q, tau, n, garbage):
    if garbage is not None:
        call = live.channel.unary_unary("/wrench.v1.Wrench/Estimate", request_serializer=None,
                                        response_deserializer=pb.EstimateResponse.FromString)
        request = garbage
    else:
        call = live.stub.Estimate
        request = pb.EstimateRequest(robot="iiwa7", q=q, tau=tau, n_samples=n)
    try:
        resp = call(request, timeout=120)
    except grpc.RpcError as exc:
        assert exc.code() in (grpc.StatusCode.INVALID_ARGUMENT, grpc.StatusCode.RESOURCE_EXHAUSTED,
                              grpc.StatusCode.NOT_FOUND), (exc.code(), exc.details())
        return
    assert all(math.isfinite(v) for v in resp.wrench)
