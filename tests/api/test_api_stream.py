"""WebSocket sessions: answers equal the batch, payload update, tare, drift tracking, errors, version pinning."""

from __future__ import annotations

import asyncio
import json

import msgpack
import numpy as np
import pytest
from api_testlib import TOKEN, serve_in_thread
from starlette.websockets import WebSocketDisconnect

from service.api.outqueue import OutQueue, SlowConsumer
from service.estimators.base import JointInputs

STREAM = "/v1/robots/iiwa7/stream"
Q = [0.3, 0.6, -0.4, -1.2, 0.5, 0.8, 0.1]
TAU = [1.0, -20.0, 2.0, 6.0, -5.0, 1.5, 0.2]
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def hello(ws, **kw):
    """Open a lossless session (deadline_s 0: every sample answered, in order) unless kw says otherwise: with a
    deadline, whether a 1 kHz sample is answered or skipped is the machine's speed (test_api_realtime.py)."""
    ws.send_text(json.dumps({"type": "hello", "rate_hz": 1000, "deadline_s": 0, **kw}))
    info = json.loads(ws.receive_text())
    assert info["type"] == "session", info
    return info


def ask(ws, msg):
    ws.send_text(json.dumps(msg))
    return json.loads(ws.receive_text())


def test_session_streams_and_equals_batch(client, registry, iiwa_samples):
    q, tau = iiwa_samples["q"], iiwa_samples["tau"]
    with client.websocket_connect(STREAM) as ws:
        info = hello(ws)
        assert info["version"] == "pfem-1" and info["channels"] == ["q", "tau"] and info["dof"] == 7
        assert info["slow_consumer"] == "drop-oldest"
        answers = [ask(ws, {"seq": i, "t": i * 1e-3, "q": q[i].tolist(), "tau": tau[i].tolist()})
                   for i in range(len(q))]
    b = registry.get("iiwa7")
    est = b.estimator.estimate(JointInputs.build(b.robot, q, tau=tau))
    assert [a["seq"] for a in answers] == list(range(len(q)))
    assert np.array_equal(np.array([a["wrench"] for a in answers]), est.wrench)
    assert np.array_equal(np.array([a["sigma"] for a in answers]), est.sigma)
    assert [a["flags"] for a in answers] == [est.flag_names(i) for i in range(len(q))]
    a = answers[0]
    assert a["version"] == "pfem-1" and a["tared"] is False and a["drift_tracking"] is False
    assert a["dropped"] == 0 and a["latency_us"] > 0


def test_msgpack_framing(client, registry):
    with client.websocket_connect(STREAM) as ws:
        ws.send_bytes(msgpack.packb({"type": "hello", "framing": "msgpack"}))
        info = msgpack.unpackb(ws.receive_bytes())
        assert info["framing"] == "msgpack"
        ws.send_bytes(msgpack.packb({"seq": 7, "q": Q, "tau": TAU}))
        a = msgpack.unpackb(ws.receive_bytes())
    b = registry.get("iiwa7")
    assert a["seq"] == 7
    assert np.array_equal(np.array(a["wrench"]), b.estimator.estimate(JointInputs.build(b.robot, Q, tau=TAU)).wrench[0])


def test_payload_update_mid_session_changes_the_answer_by_the_payload(client, registry):
    b = registry.get("iiwa7")
    mass, com = 2.0, [0.0, 0.02, 0.08]
    with client.websocket_connect(STREAM) as ws:
        hello(ws)
        before = ask(ws, {"seq": 1, "q": Q, "tau": TAU})
        ack = ask(ws, {"type": "payload", "load_mass": mass, "load_com": com})
        assert ack["type"] == "ack" and ack["payload"]["load_mass"] == mass
        after = ask(ws, {"seq": 2, "q": Q, "tau": TAU})
    expected = b.estimator.estimate(JointInputs.build(b.robot, Q, tau=TAU, load_mass=mass, load_com=com))
    assert np.array_equal(np.array(after["wrench"]), expected.wrench[0])
    # Physically: the declared payload's weight wrench (flange frame) is no longer counted as contact.
    from service.physics.core import Physics

    R = Physics(b.robot).frame_pose(np.array([Q]), "flange")[0, :3, :3]
    f = mass * R.T @ np.array([0.0, 0.0, -9.80665])
    weight = np.concatenate([f, np.cross(com, f)])
    assert np.allclose(np.array(after["wrench"]) - np.array(before["wrench"]), -weight, atol=1e-8)


def test_tare_zeroes_the_current_residual(client):
    q2 = list(Q)
    q2[0] += 0.2
    with client.websocket_connect(STREAM) as ws:
        hello(ws)
        raw = ask(ws, {"seq": 1, "q": Q, "tau": TAU})
        ack = ask(ws, {"type": "tare"})
        assert ack["tared"] is True and ack["offset"] == raw["wrench"]
        zero = ask(ws, {"seq": 2, "q": Q, "tau": TAU})
        assert zero["wrench"] == [0.0] * 6 and zero["tared"] is True
        other = ask(ws, {"seq": 3, "q": q2, "tau": TAU})
        raw2 = ask(ws, {"type": "tare", "clear": True})
        assert raw2["tared"] is False
        untared = ask(ws, {"seq": 4, "q": q2, "tau": TAU})
    assert np.allclose(np.array(other["wrench"]), np.array(untared["wrench"]) - np.array(raw["wrench"]), atol=1e-12)


def test_tare_before_any_sample_applies_to_the_next(client):
    with client.websocket_connect(STREAM) as ws:
        hello(ws)
        assert ask(ws, {"type": "tare"})["tared"] is True
        assert ask(ws, {"seq": 1, "q": Q, "tau": TAU})["wrench"] == [0.0] * 6


def test_drift_tracking_follows_a_slow_residual(client):
    with client.websocket_connect(STREAM) as ws:
        hello(ws)
        first = ask(ws, {"seq": 0, "t": 0.0, "q": Q, "tau": TAU})
        ack = ask(ws, {"type": "drift", "on": True, "time_constant_s": 0.01})
        assert ack["drift_tracking"] is True
        tau_drifted = list(TAU)
        tau_drifted[1] += 0.5  # a slow offset appears while the client reports free motion
        answers = [ask(ws, {"seq": i, "t": i * 1e-3, "q": Q, "tau": tau_drifted}) for i in range(1, 60)]
        ask(ws, {"type": "drift", "on": False})
        frozen = ask(ws, {"seq": 99, "t": 0.1, "q": Q, "tau": tau_drifted})
    norms = [np.linalg.norm(a["wrench"]) for a in answers]
    assert all(a["drift_tracking"] for a in answers) and frozen["drift_tracking"] is False
    assert norms[0] > 1.0 and norms[-1] < 0.01 * norms[0]  # the reference caught up (tau = 10 ms, 59 ms)
    assert np.linalg.norm(first["wrench"]) > 1.0


@pytest.mark.parametrize(("msg", "error", "detail"), [
    ({"seq": 5, "q": Q[:6], "tau": TAU}, "joint_count_mismatch",
     "q: expected 7 joint values, got 6; check the robot id and joint order"),
    ({"seq": 5, "q": Q, "tau": [float("nan")] * 7}, "non_finite_input",
     "tau contains NaN or Inf; drop or repair those samples before estimating"),
    ({"seq": 5, "q": Q}, "invalid_field", "tau: missing: this session's samples carry q, tau"),
    ({"seq": 5, "q": Q, "tau": TAU, "qd": Q}, "invalid_field",
     "qd: not a channel of this session (q, tau); declare it in the hello"),
    ({"seq": 5, "q": ["x"] * 7, "tau": TAU}, "invalid_field", "q: expected numbers (no strings, nulls or booleans)"),
    ({"seq": "5", "q": Q, "tau": TAU}, "invalid_field", "seq: expected an integer"),
    ({"type": "warp"}, "protocol_error",
     "unknown message type 'warp'; known: sample (no type), payload, tare, drift, reset"),
    ({"type": "payload", "load_mass": -2}, "invalid_field", "load_mass: must be >= 0"),
])
def test_malformed_sample_gets_error_frame_and_session_stays_open(client, msg, error, detail):
    with client.websocket_connect(STREAM) as ws:
        hello(ws)
        text = json.dumps(msg)  # json.dumps writes NaN: the Python-json extension token
        ws.send_text(text)
        err = json.loads(ws.receive_text())
        assert err["type"] == "error" and err["error"] == error and err["detail"] == detail
        assert ask(ws, {"seq": 6, "q": Q, "tau": TAU})["type"] == "answer"


def test_invalid_frame_is_an_error_not_a_disconnect(client):
    with client.websocket_connect(STREAM) as ws:
        hello(ws)
        ws.send_text("{oops")
        err = json.loads(ws.receive_text())
        assert err["error"] == "invalid_json"
        ws.send_text("[1, 2]")
        assert json.loads(ws.receive_text())["error"] == "protocol_error"
        assert ask(ws, {"seq": 1, "q": Q, "tau": TAU})["type"] == "answer"


@pytest.mark.parametrize(("hello_msg", "code", "error"), [
    ({"type": "hello", "version": "nope-3"}, 4404, "bundle_not_found"),
    ({"type": "hello", "channels": ["q", "torque"]}, 4422, "invalid_field"),
    ({"type": "sample", "q": Q}, 4400, "protocol_error"),
    ({"type": "hello", "rate_hz": -5}, 4422, "invalid_field"),
])
def test_bad_hello_closes_with_reason(client, hello_msg, code, error):
    with client.websocket_connect(STREAM) as ws:
        ws.send_text(json.dumps(hello_msg))
        err = json.loads(ws.receive_text())
        assert err["type"] == "error" and err["error"] == error
        with pytest.raises(WebSocketDisconnect) as exc:
            ws.receive_text()
        assert exc.value.code == code


def test_unknown_robot_stream(client):
    with client.websocket_connect("/v1/robots/nope/stream") as ws:
        ws.send_text(json.dumps({"type": "hello"}))
        assert json.loads(ws.receive_text())["error"] == "bundle_not_found"
        with pytest.raises(WebSocketDisconnect) as exc:
            ws.receive_text()
        assert exc.value.code == 4404


def test_live_session_keeps_its_version_across_activate_and_reload(client, registry):
    pfem = registry.get("iiwa7", "pfem-1")
    dls = registry.get("iiwa7", "dls-1")
    x = JointInputs.build(pfem.robot, Q, tau=TAU)
    with client.websocket_connect(STREAM) as ws:
        assert hello(ws)["version"] == "pfem-1"
        a0 = ask(ws, {"seq": 0, "q": Q, "tau": TAU})
        r = client.post("/v1/robots/iiwa7/models/dls-1/activate", headers=AUTH)
        assert r.status_code == 200 and r.json()["active"] == "dls-1"
        a1 = ask(ws, {"seq": 1, "q": Q, "tau": TAU})
        assert client.post("/v1/registry/reload", headers=AUTH).status_code == 200
        a2 = ask(ws, {"seq": 2, "q": Q, "tau": TAU})
        with client.websocket_connect(STREAM) as ws2:
            assert hello(ws2)["version"] == "dls-1"
            b0 = ask(ws2, {"seq": 0, "q": Q, "tau": TAU})
    assert a0["version"] == a1["version"] == a2["version"] == "pfem-1"
    assert "stale_model" not in a0["flags"] and "stale_model" in a1["flags"] and "stale_model" in a2["flags"]
    assert a0["wrench"] == a1["wrench"] == a2["wrench"]
    assert np.array_equal(np.array(a2["wrench"]), pfem.estimator.estimate(x).wrench[0])
    assert np.array_equal(np.array(b0["wrench"]), dls.estimator.estimate(x).wrench[0])
    assert b0["version"] == "dls-1" and "stale_model" not in b0["flags"]


def test_pinned_version_in_hello(client):
    with client.websocket_connect(STREAM) as ws:
        assert hello(ws, version="dls-1")["version"] == "dls-1"
        assert "stale_model" in ask(ws, {"seq": 0, "q": Q, "tau": TAU})["flags"]


def test_joint_limit_flag_in_stream(client):
    q = list(Q)
    q[3] = -3.0
    with client.websocket_connect(STREAM) as ws:
        hello(ws)
        assert "joint_limit" in ask(ws, {"seq": 0, "q": q, "tau": TAU})["flags"]


def test_naive_baseline_route_answers_the_same(client):
    with client.websocket_connect("/v1/robots/iiwa7/stream-naive") as ws:
        ws.send_text(json.dumps({"type": "hello"}))
        json.loads(ws.receive_text())
        naive = ask(ws, {"seq": 0, "q": Q, "tau": TAU})
    with client.websocket_connect(STREAM) as ws:
        hello(ws)
        fast = ask(ws, {"seq": 0, "q": Q, "tau": TAU})
    assert naive["wrench"] == fast["wrench"]


def test_out_queue_drop_oldest_and_close_policies():
    async def run():
        drops = []
        q = OutQueue(3, True, lambda: drops.append(1))
        for i in range(5):
            q.put(i, 0.0, True)
        assert len(drops) == 2 and [(await q.get())[0] for _ in range(3)] == [2, 3, 4]
        q.close()
        assert await q.get() is None
        strict = OutQueue(2, False, lambda: None)
        strict.put(0, 0.0, True)
        strict.put(1, 0.0, True)
        with pytest.raises(SlowConsumer):
            strict.put(2, 0.0, True)

    asyncio.run(run())


def test_batcher_batches_concurrent_samples_with_identical_numbers(registry, iiwa_samples):
    from service.api.batcher import Batcher

    b = registry.get("iiwa7")
    q, tau = iiwa_samples["q"][:6], iiwa_samples["tau"][:6]
    g = np.array([[0.0, 0.0, -9.80665]])
    inputs = [JointInputs(q=q[i:i + 1], tau=tau[i:i + 1], gravity=g) for i in range(6)]
    inputs.append(JointInputs(q=q[:1], tau=tau[:1], gravity=g, load_mass=np.array([1.0])))  # another signature

    async def run():
        batcher = Batcher(b)
        batcher.sessions = len(inputs)  # one sample from each session: the last one completes the batch
        assert batcher.active
        return batcher, await asyncio.gather(*[batcher.submit(x) for x in inputs])

    batcher, results = asyncio.run(run())
    assert batcher.batches == 1 and batcher.batched_samples == 6
    for x, (est, row, _) in zip(inputs, results, strict=True):
        single = b.estimator.estimate(x)
        assert np.array_equal(est.wrench[row], single.wrench[0])
        assert np.array_equal(est.sigma[row], single.sigma[0])
        assert int(est.flags[row]) == int(single.flags[0])


def test_concurrent_sessions_answer_like_single_ones(client, registry, iiwa_samples):
    q, tau = iiwa_samples["q"], iiwa_samples["tau"]
    b = registry.get("iiwa7")
    est = b.estimator.estimate(JointInputs.build(b.robot, q, tau=tau))
    with client.websocket_connect(STREAM) as w1, client.websocket_connect(STREAM) as w2:
        hello(w1)
        hello(w2)
        for i in range(10):
            for ws in (w1, w2):
                ws.send_text(json.dumps({"seq": i, "q": q[i].tolist(), "tau": tau[i].tolist()}))
        got = [[json.loads(ws.receive_text()) for _ in range(10)] for ws in (w1, w2)]
    for answers in got:
        assert np.array_equal(np.array([a["wrench"] for a in answers]), est.wrench[:10])


@pytest.mark.parametrize("policy", ["drop-oldest", "close"])
def test_slow_consumer_policy_on_the_real_endpoint(settings, registry, policy):
    """A client that stops reading: the transport's send blocks (as uvicorn's does when the socket buffer is full)
    while samples keep arriving; the bounded queue drops the oldest answers and counts them, or closes."""
    from service.api.app import create_app
    from service.api.ws import StreamEndpoint

    settings = settings.model_copy(update={"queue_size": 4, "slow_consumer": policy})
    app = create_app(settings, registry)
    endpoint = StreamEndpoint(app.state.wrench)
    n = 30

    async def run():
        incoming: asyncio.Queue = asyncio.Queue()
        await incoming.put({"type": "websocket.connect"})
        await incoming.put({"type": "websocket.receive", "text": json.dumps({"type": "hello"})})
        for i in range(n):
            await incoming.put({"type": "websocket.receive", "text": json.dumps({"seq": i, "q": Q, "tau": TAU})})
        reading = asyncio.Event()
        sent: list[dict] = []

        async def receive():
            if incoming.empty():
                reading.set()  # every sample is in: the client starts reading again
                await asyncio.sleep(0.05)
                return {"type": "websocket.disconnect", "code": 1000}
            return await incoming.get()

        async def send(message):
            if message["type"] == "websocket.send" and '"answer"' in message.get("text", ""):
                await reading.wait()  # a full socket: send blocks until the client reads
            sent.append(message)

        await endpoint({"type": "websocket", "path_params": {"robot": "iiwa7"}}, receive, send)
        return sent

    sent = asyncio.run(run())
    frames = [json.loads(m["text"]) for m in sent if m["type"] == "websocket.send"]
    answers = [f for f in frames if f["type"] == "answer"]
    if policy == "drop-oldest":
        # the answer being sent when the client stalled, then the newest 4; the rest dropped and counted
        assert [a["seq"] for a in answers] == [0, n - 4, n - 3, n - 2, n - 1]
        assert answers[-1]["dropped"] == n - 5 - 1  # counted when answer n-1 was made (its put drops one more)
        assert app.state.wrench.metrics.samples_dropped.labels("iiwa7", "jacobian")._value.get() == n - 5
    else:
        closes = [m for m in sent if m["type"] == "websocket.close"]
        assert closes and closes[0]["code"] == 1008 and closes[0]["reason"].startswith("slow consumer")


# --- sensor channels: the shipped continuum bundle (tendons, no q) and the lwr4 tool-gravity bundle (ft) ------------

@pytest.fixture(scope="module")
def sensor_registry(tmp_path_factory):
    """A registry with the shipped continuum sequence bundle and the shipped lwr4 tool-gravity bundle."""
    import shutil

    from service.bundles.registry import EMBEDDED_ROOT

    root = tmp_path_factory.mktemp("sensor-registry")
    shutil.copytree(EMBEDDED_ROOT / "continuum", root / "continuum")
    (root / "lwr4").mkdir()
    shutil.copytree(EMBEDDED_ROOT / "lwr4" / "tool-gravity-1", root / "lwr4" / "tool-gravity-1")
    (root / "lwr4" / "ACTIVE").write_text("tool-gravity-1\n")
    return root


@pytest.fixture
def sensor_client(sensor_registry):
    from fastapi.testclient import TestClient

    from service.api.app import create_app
    from service.api.settings import Settings
    from service.bundles.registry import Registry

    registry = Registry(sensor_registry, TOKEN)
    settings = Settings(registry=sensor_registry, token=TOKEN, grpc_port=None)
    with TestClient(create_app(settings, registry), raise_server_exceptions=False) as c:
        yield c, registry


@pytest.fixture(scope="module")
def tendon_recording():
    from service.sim.scenarios.continuum import generate

    return generate(None, 8, 21, "")  # 8 s at 50 Hz: 400 samples, the window (50) fills and slides


CONTINUUM_STREAM = "/v1/robots/continuum/stream"


def test_continuum_stream_equals_the_offline_batch_run(sensor_client, tendon_recording):
    """Issue 10 item 5: a WebSocket session of the shipped continuum bundle through the service answers, sample
    by sample, what the offline batch run over the same recording answers (its window kept by the session)."""
    client, registry = sensor_client
    rec = tendon_recording
    pos, ten = np.asarray(rec.tendon_pos), np.asarray(rec.tendon_tension)
    with client.websocket_connect(CONTINUUM_STREAM) as ws:
        info = hello(ws, rate_hz=50)  # no channels named: the bundle's (tendons, no q)
        assert info["kind"] == "sequence" and info["frame"] == "tip" and info["stateful"] is True
        assert info["channels"] == ["tendon_pos", "tendon_tension"]
        answers = [ask(ws, {"seq": i, "t": float(rec.t[i]), "tendon_pos": pos[i].tolist(),
                            "tendon_tension": ten[i].tolist()}) for i in range(rec.n_samples)]
    assert all(a["type"] == "answer" for a in answers), answers[0]
    b = registry.get("continuum")
    offline = b.estimate(JointInputs.build(b.robot, np.zeros((rec.n_samples, 2)), tendon_pos=pos,
                                           tendon_tension=ten))
    streamed = np.array([a["wrench"] for a in answers])
    np.testing.assert_allclose(streamed, offline.wrench, rtol=0, atol=1e-12)
    assert [a["flags"] for a in answers] == [offline.flag_names(i) for i in range(rec.n_samples)]
    window = b.manifest.settings["window"]
    assert all("warming_up" in a["flags"] for a in answers[:window - 1])
    assert not any("warming_up" in a["flags"] for a in answers[window:])
    # The answers are forces (the model is trained), not constants: they follow the applied tip force.
    truth = np.asarray(rec.wrench)[window:, :2]
    assert np.sqrt(np.mean((streamed[window:, :2] - truth) ** 2)) < 0.5 * np.sqrt(np.mean(truth ** 2))
    # The HTTP batch over the same recording: the same numbers again (one fresh session over the batch).
    r = client.post("/v1/robots/continuum/wrench", json={"tendon_pos": pos.tolist(), "tendon_tension": ten.tolist()})
    assert r.status_code == 200, r.text
    np.testing.assert_allclose(np.array(r.json()["wrench"]), offline.wrench, rtol=0, atol=1e-12)


def test_continuum_stream_reset_restarts_the_window(sensor_client, tendon_recording):
    client, _ = sensor_client
    rec = tendon_recording
    msgs = [{"seq": i, "tendon_pos": np.asarray(rec.tendon_pos)[i].tolist(),
             "tendon_tension": np.asarray(rec.tendon_tension)[i].tolist()} for i in range(60)]
    with client.websocket_connect(CONTINUUM_STREAM) as ws:
        hello(ws, channels=["tendon_pos", "tendon_tension"])
        first = [ask(ws, m) for m in msgs]
        assert ask(ws, {"type": "reset"})["type"] == "ack"
        again = [ask(ws, m) for m in msgs]
    assert [a["wrench"] for a in again] == [a["wrench"] for a in first]
    assert "warming_up" in again[0]["flags"] and "warming_up" not in again[-1]["flags"]


@pytest.mark.parametrize("msg, error, detail", [
    ({"tendon_pos": [0.0] * 4}, "invalid_field", "tendon_tension: missing"),
    ({"tendon_pos": [0.0] * 3, "tendon_tension": [6.0] * 4}, "shape_error", "tendon_pos: expected shape [4]"),
    ({"tendon_pos": [0.0] * 4, "tendon_tension": [6.0, 6.0, "x", 6.0]}, "invalid_field", "tendon_tension"),
    ({"tendon_pos": [0.0] * 4, "tendon_tension": [6.0, float("nan"), 6.0, 6.0]}, "non_finite_input",
     "tendon_tension"),
])
def test_continuum_sample_errors_name_the_channel(sensor_client, msg, error, detail):
    client, _ = sensor_client
    with client.websocket_connect(CONTINUUM_STREAM) as ws:
        hello(ws)
        a = ask(ws, {"seq": 3, **msg})
        assert a["type"] == "error" and a["seq"] == 3 and a["error"] == error, a
        assert detail in a["detail"], a
        ok = ask(ws, {"seq": 4, "tendon_pos": [0.0] * 4, "tendon_tension": [6.0] * 4})
        assert ok["type"] == "answer"  # the session stays open


def test_continuum_hello_without_the_tendons_is_refused(sensor_client):
    client, _ = sensor_client
    with client.websocket_connect(CONTINUUM_STREAM) as ws:
        ws.send_text(json.dumps({"type": "hello", "channels": ["q", "tau"]}))
        err = json.loads(ws.receive_text())
        assert err["type"] == "error" and "tendon_pos, tendon_tension" in err["detail"], err
        with pytest.raises(WebSocketDisconnect) as exc:
            ws.receive_text()
        assert exc.value.code == 4422


def test_continuum_http_errors_name_the_channel(sensor_client):
    client, _ = sensor_client
    r = client.post("/v1/robots/continuum/wrench", json={"tendon_pos": [0.0] * 4})
    assert r.status_code == 422 and r.json()["error"] == "invalid_field"
    assert r.json()["detail"].startswith("tendon_tension: required by this model: tendon_pos, tendon_tension")
    r = client.post("/v1/robots/continuum/wrench", json={"tendon_pos": [[0.0] * 4] * 3,
                                                         "tendon_tension": [[6.0] * 4] * 2})
    assert r.status_code == 422 and "tendon_tension" in r.json()["detail"], r.json()
    r = client.post("/v1/robots/continuum/wrench", json={"tendon_pos": [0.0] * 5, "tendon_tension": [6.0] * 4})
    assert r.status_code == 422 and r.json()["detail"].startswith("tendon_pos"), r.json()
    one = client.post("/v1/robots/continuum/wrench", json={"tendon_pos": [0.0] * 4, "tendon_tension": [6.0] * 4})
    assert one.status_code == 200 and one.json()["n_samples"] == 1 and len(one.json()["wrench"]) == 6
    assert "warming_up" in one.json()["flags"]


def test_tool_gravity_stream_with_ft_equals_the_batch(sensor_client):
    """lwr4's tool-gravity bundle (issue 9) reads q and the F/T reading, no joint torques."""
    client, registry = sensor_client
    b = registry.get("lwr4")
    rng = np.random.default_rng(3)
    q = b.robot.random_configurations(20, rng, margin=0.1)
    ft = rng.normal(scale=[5, 5, 5, 0.5, 0.5, 0.5], size=(20, 6))
    with client.websocket_connect("/v1/robots/lwr4/stream") as ws:
        info = hello(ws)
        assert info["channels"] == ["q", "ft"] and info["kind"] == "tool-gravity"
        answers = [ask(ws, {"seq": i, "q": q[i].tolist(), "ft": ft[i].tolist()}) for i in range(len(q))]
        bad = ask(ws, {"seq": 99, "q": q[0].tolist(), "ft": ft[0, :5].tolist()})
    assert bad["type"] == "error" and bad["error"] == "shape_error" and "ft" in bad["detail"], bad
    offline = b.estimate(JointInputs.build(b.robot, q, ft=ft))
    np.testing.assert_allclose(np.array([a["wrench"] for a in answers]), offline.wrench, rtol=0, atol=1e-12)
    r = client.post("/v1/robots/lwr4/wrench", json={"q": q.tolist(), "ft": ft.tolist()})
    assert r.status_code == 200, r.text
    np.testing.assert_allclose(np.array(r.json()["wrench"]), offline.wrench, rtol=0, atol=1e-12)
    r = client.post("/v1/robots/lwr4/wrench", json={"q": q[0].tolist(), "tau": [0.0] * 7})
    assert r.status_code == 422 and r.json()["detail"].startswith("ft: required by this model: q, ft"), r.json()


@pytest.fixture
def sensor_grpc(sensor_registry):
    """The app over the sensor registry with its gRPC server on a free port (uvicorn on loopback)."""

    import grpc

    from service.api.app import create_app
    from service.api.proto import wrench_pb2_grpc as pb_grpc
    from service.api.settings import Settings
    from service.bundles.registry import Registry

    registry = Registry(sensor_registry, TOKEN)
    app = create_app(Settings(registry=sensor_registry, token=TOKEN, grpc_port=0), registry)
    server, thread, _port = serve_in_thread(app)
    channel = grpc.insecure_channel(f"127.0.0.1:{app.state.wrench.grpc_port}")
    yield pb_grpc.WrenchStub(channel), registry
    channel.close()
    server.should_exit = True
    thread.join(10)


def test_grpc_carries_the_sensor_channels(sensor_grpc, tendon_recording):
    """wrench.proto's Sample and EstimateRequest carry ft and the tendons: gRPC answers what the batch run does."""
    import grpc

    from service.api.proto import wrench_pb2 as pb

    stub, registry = sensor_grpc
    rec = tendon_recording
    n = 80
    pos, ten = np.asarray(rec.tendon_pos)[:n], np.asarray(rec.tendon_tension)[:n]
    b = registry.get("continuum")
    offline = b.estimate(JointInputs.build(b.robot, np.zeros((n, 2)), tendon_pos=pos, tendon_tension=ten))

    def continuum_requests():
        yield pb.StreamRequest(hello=pb.Hello(robot="continuum", rate_hz=50, deadline_s=0.0))  # all 80 answered
        for i in range(n):
            yield pb.StreamRequest(sample=pb.Sample(seq=i, tendon_pos=pos[i], tendon_tension=ten[i]))
        yield pb.StreamRequest(sample=pb.Sample(seq=n, tendon_pos=pos[0][:3], tendon_tension=ten[0]))

    out = list(stub.Stream(continuum_requests(), timeout=120))
    assert out[0].session.kind == "sequence" and list(out[0].session.channels) == ["tendon_pos", "tendon_tension"]
    answers = [m.answer for m in out[1:-1]]
    np.testing.assert_allclose(np.array([a.wrench for a in answers]), offline.wrench, rtol=0, atol=1e-12)
    assert out[-1].error.seq == n and "tendon_pos" in out[-1].error.detail, out[-1]
    r = stub.Estimate(pb.EstimateRequest(robot="continuum", n_samples=n, tendon_pos=pos.ravel(),
                                         tendon_tension=ten.ravel()))
    np.testing.assert_allclose(np.array(r.wrench).reshape(n, 6), offline.wrench, rtol=0, atol=1e-12)

    tg = registry.get("lwr4")
    rng = np.random.default_rng(4)
    q = tg.robot.random_configurations(5, rng, margin=0.1)
    ft = rng.normal(scale=[5, 5, 5, 0.5, 0.5, 0.5], size=(5, 6))
    ref = tg.estimate(JointInputs.build(tg.robot, q, ft=ft)).wrench
    r = stub.Estimate(pb.EstimateRequest(robot="lwr4", n_samples=5, q=q.ravel(), ft=ft.ravel()))
    np.testing.assert_allclose(np.array(r.wrench).reshape(5, 6), ref, rtol=0, atol=1e-12)

    def lwr4_requests():
        yield pb.StreamRequest(hello=pb.Hello(robot="lwr4"))
        for i in range(5):
            yield pb.StreamRequest(sample=pb.Sample(seq=i, q=q[i], ft=ft[i]))

    out = list(stub.Stream(lwr4_requests(), timeout=120))
    assert list(out[0].session.channels) == ["q", "ft"]
    np.testing.assert_allclose(np.array([m.answer.wrench for m in out[1:]]), ref, rtol=0, atol=1e-12)
    with pytest.raises(grpc.RpcError) as exc:
        stub.Estimate(pb.EstimateRequest(robot="lwr4", n_samples=2, q=q[:2].ravel(), ft=ft[0, :5]))
    assert exc.value.code() == grpc.StatusCode.INVALID_ARGUMENT and "ft" in exc.value.details()


def test_continuum_bundle_is_ready_and_listed(sensor_client):
    """The readiness dry run feeds the tendon channels (and lwr4's F/T reading): both bundles are ready."""
    client, _ = sensor_client
    r = client.get("/readyz")
    assert r.status_code == 200, r.json()
    from service.bundles.registry import EMBEDDED_ROOT

    shipped = (EMBEDDED_ROOT / "continuum" / "ACTIVE").read_text().strip()
    assert r.json()["robots"]["continuum"] == {"ok": True, "version": shipped, "kind": "sequence"}
    entry = next(e for e in client.get("/v1/robots").json()["robots"] if e["id"] == "continuum")
    assert entry["kind"] == "sequence" and entry["sensing"] == "tendon" and entry["dof"] == 2, entry
    assert entry.get("problem") is None, entry
