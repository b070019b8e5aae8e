"""A user's own robot (URDF + sidecar, not shipped) served from a bundle that embeds it: HTTP, WebSocket and gRPC
answer the numbers of the estimator called directly, on a real uvicorn server on loopback."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import grpc
import httpx
import numpy as np
import pytest
from api_testlib import serve_in_thread
from fastapi.testclient import TestClient

from service.api.app import create_app
from service.api.proto import wrench_pb2 as pb
from service.api.proto import wrench_pb2_grpc as pb_grpc
from service.api.settings import Settings
from service.bundles.create import create_bundle
from service.bundles.registry import Registry
from service.estimators.base import JointInputs
from service.robots import get_robot

DATA = Path(__file__).resolve().parent.parent / "data" / "user_arm"
ROBOT = "user_arm6"


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    """A registry holding only the user's robot, made from a copy of its files that is deleted before serving."""
    tmp = tmp_path_factory.mktemp("user-robot")
    own = tmp / "own"
    own.mkdir()
    for name in ("arm6.urdf", "arm6.yaml"):
        shutil.copy(DATA / name, own / name)
    root = tmp / "models"
    made = create_bundle(own / "arm6.urdf", "pfem", root)
    shutil.rmtree(own)  # the bundle must not need the user's files any more
    assert made.robot_id == ROBOT and made.version == "pfem-1"
    registry = Registry(root)
    app = create_app(Settings(registry=root, grpc_port=0), registry)
    server, thread, port = serve_in_thread(app)
    channel = grpc.insecure_channel(f"127.0.0.1:{app.state.wrench.grpc_port}")
    yield {"url": f"http://127.0.0.1:{port}", "ws": f"ws://127.0.0.1:{port}", "stub": pb_grpc.WrenchStub(channel),
           "registry": registry}
    channel.close()
    server.should_exit = True
    thread.join(10)


def samples(n: int = 6):
    rng = np.random.default_rng(11)
    q = get_robot(DATA / "arm6.urdf").random_configurations(n, rng, margin=0.1)
    return q, rng.normal(scale=2.0, size=q.shape)


def direct(registry, q, tau):
    b = registry.get(ROBOT)
    return b.estimator.estimate(JointInputs.build(b.robot, q, tau=tau))


def test_the_bundle_carries_its_robot(served):
    b = served["registry"].get(ROBOT)
    assert b.robot.id == ROBOT and b.robot.dof == 6
    assert b.manifest.robot.description_files == ["robot/arm6.yaml", "robot/arm6.urdf"]
    assert httpx.get(f"{served['url']}/readyz").json()["ready"] is True
    listed = httpx.get(f"{served['url']}/v1/robots").json()
    assert ROBOT in json.dumps(listed)


def test_http_websocket_grpc_answer_the_estimators_numbers(served):
    from websockets.sync.client import connect

    q, tau = samples()
    want = direct(served["registry"], q, tau)
    assert np.all(np.isfinite(want.wrench))
    # HTTP: one sample per request and the batch
    http_one = []
    for i in range(q.shape[0]):
        r = httpx.post(f"{served['url']}/v1/robots/{ROBOT}/wrench", json={"q": q[i].tolist(), "tau": tau[i].tolist()})
        assert r.status_code == 200, r.text
        http_one.append(r.json()["wrench"])
    r = httpx.post(f"{served['url']}/v1/robots/{ROBOT}/wrench", json={"q": q.tolist(), "tau": tau.tolist()})
    assert r.status_code == 200, r.text
    http_batch = np.array(r.json()["wrench"])
    # WebSocket stream
    with connect(f"{served['ws']}/v1/robots/{ROBOT}/stream") as ws:
        ws.send(json.dumps({"type": "hello", "rate_hz": 100}))
        hello = json.loads(ws.recv(timeout=10))
        assert hello["type"] == "session" and hello["version"] == "pfem-1"
        for i in range(q.shape[0]):
            ws.send(json.dumps({"seq": i, "q": q[i].tolist(), "tau": tau[i].tolist()}))
        ws_answers = [json.loads(ws.recv(timeout=10)) for _ in range(q.shape[0])]
    # gRPC unary and stream
    unary = served["stub"].Estimate(pb.EstimateRequest(robot=ROBOT, n_samples=q.shape[0], q=q.ravel().tolist(),
                                                       tau=tau.ravel().tolist()))

    def requests():
        yield pb.StreamRequest(hello=pb.Hello(robot=ROBOT, rate_hz=100))
        for i in range(q.shape[0]):
            yield pb.StreamRequest(sample=pb.Sample(seq=i, q=q[i].tolist(), tau=tau[i].tolist()))

    stream = [m.answer for m in served["stub"].Stream(requests(), timeout=20) if m.WhichOneof("msg") == "answer"]
    assert np.array_equal(np.array(http_one), want.wrench)
    assert np.array_equal(http_batch, want.wrench)
    assert np.array_equal(np.array([a["wrench"] for a in ws_answers]), want.wrench)
    assert [a["seq"] for a in ws_answers] == list(range(q.shape[0]))
    assert unary.robot == ROBOT and unary.frame == "flange"
    assert np.array_equal(np.array(unary.wrench).reshape(-1, 6), want.wrench)
    assert np.array_equal(np.array([list(a.wrench) for a in stream]), want.wrench)


def test_a_tampered_embedded_urdf_is_not_served(tmp_path):
    root = tmp_path / "models"
    made = create_bundle(DATA / "arm6.urdf", "pfem", root)
    urdf = made.path / "robot" / "arm6.urdf"
    urdf.write_text(urdf.read_text().replace('<mass value="1.6"/>', '<mass value="2.6"/>'))
    app = create_app(Settings(registry=root, grpc_port=None), Registry(root))
    q, tau = samples(1)
    with TestClient(app, raise_server_exceptions=False) as client:
        r = client.post(f"/v1/robots/{ROBOT}/wrench", json={"q": q[0].tolist(), "tau": tau[0].tolist()})
    assert r.status_code == 503
    assert "sha256 mismatch" in r.json()["detail"] and "robot/arm6.urdf" in r.json()["detail"]


def test_a_user_bundle_uploads_into_a_registry_that_never_saw_the_robot(tmp_path):
    """PUT of the bundle's tar: the registry builds the robot from the embedded description and serves it."""
    import io
    import tarfile

    made = create_bundle(DATA / "arm6.urdf", "pfem", tmp_path / "made")
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        tar.add(made.path, arcname="pfem-1")
    root = tmp_path / "served"
    root.mkdir()
    registry = Registry(root, "tok")
    app = create_app(Settings(registry=root, token="tok", grpc_port=None), registry)
    q, tau = samples(2)
    with TestClient(app, raise_server_exceptions=False) as client:
        r = client.put(f"/v1/robots/{ROBOT}/models/pfem-1", content=buf.getvalue(),
                       headers={"Authorization": "Bearer tok", "content-type": "application/x-tar"})
        assert r.status_code == 201, r.text
        r = client.post(f"/v1/robots/{ROBOT}/wrench", json={"q": q.tolist(), "tau": tau.tolist()})
    assert r.status_code == 200, r.text
    assert np.array_equal(np.array(r.json()["wrench"]), direct(registry, q, tau).wrench)
