"""A live server (uvicorn + gRPC + the lean WebSocket port on loopback) and one helper per transport that sends
one sample and returns (reason, detail) of the error it got, or ("answer", wrench) for a success: the hardening
tests compare them."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import grpc
import httpx
import msgpack
from api_testlib import TOKEN, serve_in_thread

from service.api.app import create_app
from service.api.proto import wrench_pb2 as pb
from service.api.proto import wrench_pb2_grpc as pb_grpc
from service.api.settings import Settings
from service.bundles.registry import Registry

Q = [0.3, 0.6, -0.4, -1.2, 0.5, 0.8, 0.1]
TAU = [1.0, -20.0, 2.0, 6.0, -5.0, 1.5, 0.2]
#: Bounds a failure only: the waits return as soon as what they wait for is there.
WAIT_S = 120.0
#: Channels a gRPC Sample carries as repeated doubles (load_mass and t are optional scalars).
GRPC_VECTORS = ("q", "qd", "qdd", "tau", "cur", "g", "load_com", "fap", "ft", "tendon_pos", "tendon_tension")


def start_live(template: Path, tmp: Path, **overrides: Any) -> SimpleNamespace:
    root = tmp / "models"
    shutil.copytree(template, root)
    registry = Registry(root, TOKEN)
    settings = Settings(registry=root, token=TOKEN, grpc_port=0, stream_port=0, **overrides)
    app = create_app(settings, registry)
    server, thread, port = serve_in_thread(app, deadline_s=WAIT_S)
    channel = grpc.insecure_channel(f"127.0.0.1:{app.state.wrench.grpc_port}")
    lean = f"ws://127.0.0.1:{app.state.wrench.stream_port}"  # service.api.leanws: the same stream, own port
    return SimpleNamespace(url=f"http://127.0.0.1:{port}", ws=f"ws://127.0.0.1:{port}", lean=lean, app=app,
                           server=server, thread=thread, channel=channel, stub=pb_grpc.WrenchStub(channel),
                           registry=registry, root=root, grpc_port=app.state.wrench.grpc_port)


def stop_live(live: SimpleNamespace) -> None:
    live.channel.close()
    live.server.should_exit = True
    live.thread.join(10)


def grpc_expressible(sample: dict[str, Any]) -> bool:
    """Whether protobuf can carry the sample at all (doubles only: no booleans, strings, nulls, big integers)."""
    for value in sample.values():
        items = value if isinstance(value, list) else [value]
        for v in items:
            if type(v) is not float and not (type(v) is int and abs(v) < 2 ** 53):
                return False
    return True


def http_error(live: SimpleNamespace, sample: dict[str, Any], binary: bool = False) -> tuple[str, Any]:
    if binary:
        r = httpx.post(f"{live.url}/v1/robots/iiwa7/wrench", content=msgpack.packb(sample),
                       headers={"content-type": "application/msgpack"}, timeout=WAIT_S)
    else:
        r = httpx.post(f"{live.url}/v1/robots/iiwa7/wrench", content=json.dumps(sample),
                       headers={"content-type": "application/json"}, timeout=WAIT_S)
    body = r.json()
    if r.status_code == 200:
        return "answer", body["wrench"]
    assert 400 <= r.status_code < 500, (r.status_code, body)
    return body["error"], body["detail"]


def ws_error(live: SimpleNamespace, sample: dict[str, Any], base: str | None = None) -> tuple[str, Any]:
    """Send the sample in a session whose hello declares its channels; after an error frame the same session
    must still answer a good sample. `base`: another WebSocket server (live.lean), default the HTTP port's."""
    from websockets.sync.client import connect

    channels = [c for c in sample if c not in ("t", "seq")]
    with connect(f"{base or live.ws}/v1/robots/iiwa7/stream") as ws:
        ws.send(json.dumps({"type": "hello", "rate_hz": 100, "deadline_s": 0, "channels": channels}))
        info = json.loads(ws.recv(timeout=WAIT_S))
        assert info["type"] == "session", info
        ws.send(json.dumps({"seq": 1, **sample}))
        frame = json.loads(ws.recv(timeout=WAIT_S))
        if frame["type"] == "answer":
            return "answer", frame["wrench"]
        assert frame["type"] == "error" and frame["seq"] == 1, frame
        ws.send(json.dumps({"seq": 2, **GOOD_FOR[tuple(channels)]()}))
        alive = json.loads(ws.recv(timeout=WAIT_S))
        assert alive["type"] == "answer" and alive["seq"] == 2, alive
        return frame["error"], frame["detail"]


def _good(channels: tuple[str, ...]) -> dict[str, Any]:
    good = {"q": Q, "tau": TAU, "qd": [0.0] * 7, "qdd": [0.0] * 7, "g": [0.0, 0.0, -9.81], "load_mass": 0.5,
            "load_com": [0.0, 0.0, 0.05], "fap": [0.0, 0.0, 0.1], "cur": [0.0] * 7}
    return {c: good[c] for c in channels}


class _GoodFor(dict):
    def __missing__(self, key: tuple[str, ...]) -> Any:
        return lambda: _good(key)


GOOD_FOR: dict[tuple[str, ...], Any] = _GoodFor()


def _pb_sample(seq: int, sample: dict[str, Any]) -> pb.Sample:
    kw: dict[str, Any] = {"seq": seq}
    for k, v in sample.items():
        kw[k] = [float(x) for x in v] if k in GRPC_VECTORS else float(v)
    return pb.Sample(**kw)


def grpc_stream_error(live: SimpleNamespace, sample: dict[str, Any]) -> tuple[str, Any]:
    channels = [c for c in sample if c not in ("t", "seq")]

    def requests():
        yield pb.StreamRequest(hello=pb.Hello(robot="iiwa7", rate_hz=100, channels=channels, deadline_s=0.0))
        yield pb.StreamRequest(sample=_pb_sample(1, sample))
        yield pb.StreamRequest(sample=_pb_sample(2, _good(tuple(channels))))

    out = list(live.stub.Stream(requests(), timeout=WAIT_S))
    kinds = [m.WhichOneof("msg") for m in out]
    assert kinds[0] == "session" and kinds[-1] == "answer" and out[-1].answer.seq == 2, kinds  # still alive
    if kinds[1] == "answer":
        return "answer", list(out[1].answer.wrench)
    assert kinds[1] == "error" and out[1].error.seq == 1, out[1]
    return out[1].error.error, out[1].error.detail


def grpc_unary_error(live: SimpleNamespace, sample: dict[str, Any]) -> tuple[str, Any]:
    kw: dict[str, Any] = {"robot": "iiwa7", "n_samples": 1}
    for k, v in sample.items():
        if k == "t":
            continue  # EstimateRequest has no t
        kw[k] = [float(x) for x in v] if isinstance(v, list) else [float(v)]
    try:
        resp = live.stub.Estimate(pb.EstimateRequest(**kw), timeout=WAIT_S)
    except grpc.RpcError as exc:
        assert exc.code() == grpc.StatusCode.INVALID_ARGUMENT, (exc.code(), exc.details())
        meta = dict(exc.trailing_metadata() or ())
        return meta.get("error", "?"), exc.details()
    assert all(math.isfinite(v) for v in resp.wrench), "a non-finite wrench answered with status OK"
    return "answer", list(resp.wrench)
