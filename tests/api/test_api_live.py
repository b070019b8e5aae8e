"""Against a real uvicorn server on loopback: gRPC (unary and stream), hot reload under load, real WebSockets."""

from __future__ import annotations

import threading
import time
from types import SimpleNamespace

import grpc
import httpx
import numpy as np
import pytest
import uvicorn
from api_testlib import TOKEN, bundle_tar

from service.api.app import create_app
from service.api.cli import UVICORN
from service.api.proto import wrench_pb2 as pb
from service.api.proto import wrench_pb2_grpc as pb_grpc
from service.estimators.base import JointInputs

Q = [0.3, 0.6, -0.4, -1.2, 0.5, 0.8, 0.1]
TAU = [1.0, -20.0, 2.0, 6.0, -5.0, 1.5, 0.2]
AUTH = {"Authorization": f"Bearer {TOKEN}"}
#: Bounds a failure only: the waits below return as soon as what they wait for is there.
WAIT_S = 120.0


def wait_for(what: str, condition, timeout_s: float = WAIT_S) -> None:
    """Poll `condition` until it holds; fail after timeout_s."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"not within {timeout_s:g} s: {what}"
        time.sleep(0.02)


@pytest.fixture
def live(settings, registry):
    settings = settings.model_copy(update={"grpc_port": 0})
    app = create_app(settings, registry)
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=0, **UVICORN, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    wait_for("the server started", lambda: server.started or not thread.is_alive())
    assert server.started, "the server thread ended without starting"
    port = server.servers[0].sockets[0].getsockname()[1]
    channel = grpc.insecure_channel(f"127.0.0.1:{app.state.wrench.grpc_port}")
    yield SimpleNamespace(url=f"http://127.0.0.1:{port}", ws=f"ws://127.0.0.1:{port}", app=app,
                          stub=pb_grpc.WrenchStub(channel), registry=registry)
    channel.close()
    server.should_exit = True
    thread.join(10)


def direct(registry, version=None, **kw):
    b = registry.get("iiwa7", version)
    return b.estimator.estimate(JointInputs.build(b.robot, **kw))


def test_grpc_unary_equals_estimator(live, iiwa_samples):
    q, tau = iiwa_samples["q"][:5], iiwa_samples["tau"][:5]
    r = live.stub.Estimate(pb.EstimateRequest(robot="iiwa7", n_samples=5, q=q.ravel().tolist(),
                                              tau=tau.ravel().tolist(), g=[0.0, 0.0, -9.80665]))
    est = direct(live.registry, q=q, tau=tau)
    assert r.version == "pfem-1" and r.kind == "jacobian" and r.frame == "flange" and r.n_samples == 5
    assert np.array_equal(np.array(r.wrench).reshape(5, 6), est.wrench)
    assert np.array_equal(np.array(r.sigma).reshape(5, 6), est.sigma)
    assert [list(f.names) for f in r.flag_names] == [est.flag_names(i) for i in range(5)]


@pytest.mark.parametrize(("request_kw", "code", "detail"), [
    ({"robot": "iiwa7", "q": Q[:6], "tau": TAU}, grpc.StatusCode.INVALID_ARGUMENT,
     "q: expected 7 joint values, got 6; check the robot id and joint order"),
    ({"robot": "iiwa7", "q": Q, "tau": [float("nan")] * 7}, grpc.StatusCode.INVALID_ARGUMENT,
     "tau contains NaN or Inf; drop or repair those samples before estimating"),
    ({"robot": "nope", "q": Q, "tau": TAU}, grpc.StatusCode.NOT_FOUND, None),
    ({"robot": "iiwa7", "version": "zz-1", "q": Q, "tau": TAU}, grpc.StatusCode.NOT_FOUND, None),
])
def test_grpc_unary_errors(live, request_kw, code, detail):
    with pytest.raises(grpc.RpcError) as exc:
        live.stub.Estimate(pb.EstimateRequest(**request_kw))
    assert exc.value.code() == code
    if detail is not None:
        assert exc.value.details() == detail


def test_grpc_stream_session(live):
    mass, com = 1.0, [0.0, 0.0, 0.05]

    def requests():
        yield pb.StreamRequest(hello=pb.Hello(robot="iiwa7", rate_hz=1000, deadline_s=0.0))  # lossless: every answer
        yield pb.StreamRequest(sample=pb.Sample(seq=1, q=Q, tau=TAU))
        yield pb.StreamRequest(sample=pb.Sample(seq=2, q=Q[:6], tau=TAU))
        yield pb.StreamRequest(payload=pb.Payload(load_mass=mass, load_com=com))
        yield pb.StreamRequest(sample=pb.Sample(seq=3, q=Q, tau=TAU))
        yield pb.StreamRequest(tare=pb.Tare())
        yield pb.StreamRequest(sample=pb.Sample(seq=4, q=Q, tau=TAU))

    out = list(live.stub.Stream(requests(), timeout=WAIT_S))
    kinds = [m.WhichOneof("msg") for m in out]
    assert kinds == ["session", "answer", "error", "ack", "answer", "ack", "answer"]
    assert out[0].session.version == "pfem-1" and out[0].session.dof == 7
    assert np.array_equal(out[1].answer.wrench, direct(live.registry, q=Q, tau=TAU).wrench[0])
    assert out[2].error.seq == 2 and out[2].error.error == "joint_count_mismatch"
    loaded = direct(live.registry, q=Q, tau=TAU, load_mass=mass, load_com=com).wrench[0]
    assert np.array_equal(out[4].answer.wrench, loaded)
    assert list(out[6].answer.wrench) == [0.0] * 6 and out[6].answer.tared


def test_grpc_bad_hello(live):
    def requests():
        yield pb.StreamRequest(hello=pb.Hello(robot="iiwa7", version="nope-1"))

    with pytest.raises(grpc.RpcError) as exc:
        list(live.stub.Stream(requests(), timeout=WAIT_S))
    assert exc.value.code() == grpc.StatusCode.NOT_FOUND


def test_hot_reload_under_load_fails_no_request(live, tmp_path):
    """Clients keep estimating while versions are uploaded, activated, rolled back and the registry reloaded.

    After each change the test waits until a client's answer comes from the newly active version (so every
    version serves some requests, however slow the machine), never for a fixed time.
    """
    stop = threading.Event()
    results: list[tuple[int, str]] = []
    lock = threading.Lock()

    def hammer():
        with httpx.Client(base_url=live.url, timeout=WAIT_S) as c:
            while not stop.is_set():
                r = c.post("/v1/robots/iiwa7/wrench", json={"q": [Q] * 20, "tau": [TAU] * 20})
                with lock:
                    results.append((r.status_code, r.json().get("version", r.text)))

    threads = [threading.Thread(target=hammer) for _ in range(3)]
    for t in threads:
        t.start()
    def served_after(version: str, start: int) -> bool:
        with lock:
            return any(v == version for _, v in results[start:]) or any(code != 200 for code, _ in results)

    try:
        with httpx.Client(base_url=live.url, headers=AUTH, timeout=WAIT_S) as admin:
            wait_for("an answer of pfem-1", lambda: served_after("pfem-1", 0))
            for i in range(3):
                version = f"dls-{10 + i}"
                tar = bundle_tar(tmp_path / f"s{i}", "iiwa7", version, 0.1 * (i + 1))
                assert admin.put(f"/v1/robots/iiwa7/models/{version}", content=tar).status_code == 201
                assert admin.post(f"/v1/robots/iiwa7/models/{version}/activate").status_code == 200
                assert admin.post("/v1/registry/reload").status_code == 200
                start = len(results)
                wait_for(f"an answer of {version}", lambda v=version, n=start: served_after(v, n))
            r = admin.post("/v1/robots/iiwa7/rollback")
            assert r.status_code == 200 and r.json()["active"] == "dls-11", r.text
            start = len(results)
            wait_for("an answer of dls-11 after the rollback", lambda: served_after("dls-11", start))
    finally:
        stop.set()
        for t in threads:
            t.join(WAIT_S)
    failed = [r for r in results if r[0] != 200]
    assert not failed, failed[:3]
    assert {v for _, v in results} == {"pfem-1", "dls-10", "dls-11", "dls-12"}


def test_real_websocket_session(live):
    import json

    from websockets.sync.client import connect

    with connect(f"{live.ws}/v1/robots/iiwa7/stream") as ws:
        ws.send(json.dumps({"type": "hello", "rate_hz": 1000, "deadline_s": 0}))  # lossless: all 200 answered
        assert json.loads(ws.recv(timeout=WAIT_S))["type"] == "session"
        for i in range(200):  # pipelined: send all, then read all
            ws.send(json.dumps({"seq": i, "q": Q, "tau": TAU}))
        answers = [json.loads(ws.recv(timeout=WAIT_S)) for _ in range(200)]
    assert [a["seq"] for a in answers] == list(range(200))
    assert all(a["dropped"] == 0 for a in answers)
    wait_for("the session closed", lambda: 'wrench_active_sessions{transport="websocket"} 0.0' in httpx.get(
        f"{live.url}/metrics", timeout=WAIT_S).text)
