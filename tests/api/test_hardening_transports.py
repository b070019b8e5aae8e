"""One table of bad samples through every transport: HTTP JSON, HTTP MessagePack, WebSocket (the HTTP port's and
the lean port's), gRPC stream and gRPC unary answer each with the same reason and the same message (protobuf
cannot carry some of them: booleans, strings, nulls, big integers, which are then checked on the other transports
only)."""

from __future__ import annotations

import math

import grpc
import pytest
from hardening_testlib import (
    TAU,
    Q,
    grpc_expressible,
    grpc_stream_error,
    grpc_unary_error,
    http_error,
    start_live,
    stop_live,
    ws_error,
)

from service.api.proto import wrench_pb2 as pb


def with_(i: int, value, base=Q):
    out = list(base)
    out[i] = value
    return out


#: (id, sample, reason, start of the message)
TABLE = [
    ("q-boolean", {"q": with_(0, True), "tau": TAU}, "invalid_field", "q: expected numbers, got a boolean"),
    ("tau-boolean", {"q": Q, "tau": [True] * 7}, "invalid_field", "tau: expected numbers, got a boolean"),
    ("tau-int-beyond-int64", {"q": Q, "tau": with_(2, 2 ** 63, TAU)}, "invalid_field",
     "tau: integer outside the signed 64-bit range"),
    # a JSON integer beyond 64 bits is read as a float by the parser (orjson), then refused by its bound
    ("tau-int-beyond-uint64", {"q": Q, "tau": with_(2, 2 ** 70, TAU)}, "value_out_of_range",
     "tau[2] is 1.18059e+21 N·m"),
    ("q-uint64", {"q": with_(1, 2 ** 64 - 1), "tau": TAU}, "invalid_field", "q: integer outside the signed 64-bit"),
    ("q-string", {"q": with_(3, "0.1"), "tau": TAU}, "invalid_field", "q: expected numbers (no strings"),
    ("q-null", {"q": with_(3, None), "tau": TAU}, "invalid_field", "q: expected numbers (no strings"),
    ("tau-finite-1e308", {"q": Q, "tau": with_(0, 1e308, TAU)}, "value_out_of_range",
     "tau[0] is 1e+308 N·m, beyond the bound ±1760 N·m"),
    ("tau-all-1e308", {"q": Q, "tau": [1e308] * 7}, "value_out_of_range", "tau[0] is 1e+308 N·m"),
    ("q-1e300", {"q": with_(4, 1e300), "tau": TAU}, "value_out_of_range", "q[4] is 1e+300 rad"),
    ("q-tiny-fine-tau-huge", {"q": with_(0, 5e-324), "tau": with_(6, -1e300, TAU)}, "value_out_of_range",
     "tau[6] is -1e+300 N·m"),
    ("tau-nan", {"q": Q, "tau": with_(1, math.nan, TAU)}, "non_finite_input", "tau contains NaN or Inf"),
    ("q-inf", {"q": with_(1, math.inf), "tau": TAU}, "non_finite_input", "q contains NaN or Inf"),
    ("q-short", {"q": Q[:6], "tau": TAU}, "joint_count_mismatch", "q: expected 7 joint values, got 6"),
    ("tau-long", {"q": Q, "tau": TAU + [0.0]}, "joint_count_mismatch", "tau: expected 7 joint values, got 8"),
    ("qd-huge", {"q": Q, "tau": TAU, "qd": with_(0, 1e6, [0.0] * 7)}, "value_out_of_range", "qd[0] is 1e+06"),
    ("fap-1e300", {"q": Q, "tau": TAU, "fap": [0.0, 0.0, 1e300]}, "value_out_of_range",
     "fap[2] is 1e+300 m, beyond the bound ±10 m"),
    ("g-huge", {"q": Q, "tau": TAU, "g": [0.0, 0.0, -1e5]}, "value_out_of_range", "g[2] is -100000 m/s²"),
    ("load-mass-negative", {"q": Q, "tau": TAU, "load_mass": -1.0}, "invalid_field", "load_mass: must be >= 0"),
    ("load-mass-1e300", {"q": Q, "tau": TAU, "load_mass": 1e300}, "value_out_of_range",
     "load_mass is 1e+300 kg, beyond the bound ±70 kg"),
    ("load-mass-boolean", {"q": Q, "tau": TAU, "load_mass": True}, "invalid_field",
     "load_mass: expected numbers, got a boolean"),
    ("load-com-nan", {"q": Q, "tau": TAU, "load_com": [0.0, math.nan, 0.0]}, "non_finite_input",
     "load_com contains NaN or Inf"),
]
IDS = [row[0] for row in TABLE]


@pytest.fixture(scope="module")
def live(template_registry, tmp_path_factory):
    live = start_live(template_registry, tmp_path_factory.mktemp("hardening"))
    yield live
    stop_live(live)


@pytest.mark.parametrize(("name", "sample", "reason", "detail"), TABLE, ids=IDS)
def test_every_transport_refuses_alike(live, name, sample, reason, detail):
    results = {"http-json": http_error(live, sample), "websocket": ws_error(live, sample),
               "websocket-lean": ws_error(live, sample, live.lean)}
    if all(type(v) is not int or -(2 ** 63) <= v < 2 ** 64 for v in _flat(sample)):  # what msgpack can carry
        results["http-msgpack"] = http_error(live, sample, binary=True)
    if grpc_expressible(sample):
        results["grpc-stream"] = grpc_stream_error(live, sample)
        if "t" not in sample:
            results["grpc-unary"] = grpc_unary_error(live, sample)
    for transport, (got_reason, got_detail) in results.items():
        assert got_reason == reason, (transport, got_reason, got_detail)
        assert isinstance(got_detail, str) and got_detail.startswith(detail), (transport, got_detail)
    details = {d for _, d in results.values()}
    assert len(details) == 1, results  # the very same message everywhere


def _flat(sample):
    for v in sample.values():
        yield from (v if isinstance(v, list) else [v])


def test_good_sample_answers_alike(live):
    """The control row: a good sample gets the same finite wrench on every transport."""
    sample = {"q": Q, "tau": TAU}
    answers = [http_error(live, sample), http_error(live, sample, binary=True), ws_error(live, sample),
               ws_error(live, sample, live.lean), grpc_stream_error(live, sample), grpc_unary_error(live, sample)]
    assert all(kind == "answer" for kind, _ in answers)
    first = answers[0][1]
    assert all(math.isfinite(v) for v in first)
    for _, wrench in answers[1:]:
        assert wrench == pytest.approx(first, rel=1e-12, abs=1e-12)


def test_grpc_malformed_protobuf_is_invalid_argument(live):
    """Raw bytes that are not an EstimateRequest: INVALID_ARGUMENT (was UNKNOWN)."""
    call = live.channel.unary_unary("/wrench.v1.Wrench/Estimate", request_serializer=None,
                                    response_deserializer=pb.EstimateResponse.FromString)
    for raw in (b"\xff\xff\xff\xff", b"\x0a\x80", b"\x1a\x05\x00\x00"):
        with pytest.raises(grpc.RpcError) as exc:
            call(raw, timeout=60)
        assert exc.value.code() == grpc.StatusCode.INVALID_ARGUMENT, raw
        assert "not a valid EstimateRequest" in exc.value.details()


def test_grpc_malformed_stream_message_keeps_the_stream(live):
    call = live.channel.stream_stream("/wrench.v1.Wrench/Stream", request_serializer=None,
                                      response_deserializer=pb.StreamResponse.FromString)

    def requests():
        yield pb.StreamRequest(hello=pb.Hello(robot="iiwa7", rate_hz=100, deadline_s=0.0)).SerializeToString()
        yield b"\xff\xff\xff"
        yield pb.StreamRequest(sample=pb.Sample(seq=3, q=Q, tau=TAU)).SerializeToString()

    out = list(call(requests(), timeout=60))
    kinds = [m.WhichOneof("msg") for m in out]
    assert kinds == ["session", "error", "answer"]
    assert out[1].error.error == "protocol_error" and "malformed protobuf" in out[1].error.detail


def test_grpc_invalid_version_name_is_invalid_argument(live):
    with pytest.raises(grpc.RpcError) as exc:
        live.stub.Estimate(pb.EstimateRequest(robot="iiwa7", version="../iiwa14/pfem-1", q=Q, tau=TAU), timeout=60)
    assert exc.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert dict(exc.value.trailing_metadata())["error"] == "invalid_name"

    def requests():
        yield pb.StreamRequest(hello=pb.Hello(robot="iiwa7", version="../iiwa14/pfem-1"))

    with pytest.raises(grpc.RpcError) as exc:
        list(live.stub.Stream(requests(), timeout=60))
    assert exc.value.code() == grpc.StatusCode.INVALID_ARGUMENT


def test_grpc_status_map_covers_every_error_status():
    from service.api.grpc_server import STATUS

    assert STATUS[401] == grpc.StatusCode.UNAUTHENTICATED and STATUS[404] == grpc.StatusCode.NOT_FOUND
    assert STATUS[413] == STATUS[429] == grpc.StatusCode.RESOURCE_EXHAUSTED
    assert STATUS[400] == STATUS[422] == grpc.StatusCode.INVALID_ARGUMENT
    assert STATUS[409] == grpc.StatusCode.FAILED_PRECONDITION and STATUS[503] == grpc.StatusCode.UNAVAILABLE
