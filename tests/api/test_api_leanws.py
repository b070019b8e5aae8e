"""The lean WebSocket port (service.api.leanws): the same stream as the HTTP port's, frame for frame.

Every test runs a real server (uvicorn with the lean port beside it, on loopback) and drives both ports with the
same client, so "the same" is checked against the HTTP port's live behaviour, not against a copy of it.
"""

from __future__ import annotations

import contextlib
import json
from types import SimpleNamespace

import httpx
import msgpack
import numpy as np
import pytest
from api_testlib import serve_in_thread
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from service.api.app import create_app
from service.api.leanws import READ_AHEAD, TRANSPORT, robot_of
from service.estimators.base import JointInputs

Q = [0.3, 0.6, -0.4, -1.2, 0.5, 0.8, 0.1]
TAU = [1.0, -20.0, 2.0, 6.0, -5.0, 1.5, 0.2]
STREAM = "/v1/robots/iiwa7/stream"
#: Bounds a failure only: every wait returns as soon as what it waits for is there.
WAIT_S = 60.0
#: Answer fields that are clocks (they differ between any two runs); everything else must be equal.
TIMING = ("latency_us", "age_us", "wait_us")


def start(settings, registry, **update):
    """The service with its lean port; uvicorn's WebSocket message bound is the settings' (as `wrench serve` runs)."""
    settings = settings.model_copy(update={"stream_port": 0, **update})
    app = create_app(settings, registry)
    server, thread, port = serve_in_thread(app, deadline_s=WAIT_S, ws_max_size=settings.max_frame_bytes)
    state = app.state.wrench
    return SimpleNamespace(app=app, state=state, server=server, thread=thread, url=f"http://127.0.0.1:{port}",
                           ports={"websocket": f"ws://127.0.0.1:{port}",
                                  TRANSPORT: f"ws://127.0.0.1:{state.stream_port}"})


@contextlib.contextmanager
def served(settings, registry, **update):
    live = start(settings, registry, **update)
    try:
        yield live
    finally:
        live.server.should_exit = True
        live.thread.join(10)


@pytest.fixture
def live(settings, registry):
    with served(settings, registry) as live:
        yield live


def wait_sessions(state, condition, what: str) -> None:
    """Wait until condition() holds, woken whenever the server's loop admits or releases a connection."""
    with state.sessions_changed:
        assert state.sessions_changed.wait_for(condition, timeout=WAIT_S), f"timed out waiting for {what}"


def recv(ws, binary: bool = False):
    data = ws.recv(timeout=WAIT_S)
    return msgpack.unpackb(data) if binary else json.loads(data)


def closed(ws) -> tuple[dict, int, str]:
    """The error frame before the server's close, then the close code and reason (waits for the close)."""
    err = recv(ws)
    with pytest.raises(ConnectionClosed):
        ws.recv(timeout=WAIT_S)
    return err, ws.close_code, ws.close_reason


def untimed(frame: dict) -> dict:
    return {k: v for k, v in frame.items() if k not in TIMING and k != "session_id"}


def script(base: str, binary: bool = False, **hello) -> list[dict]:
    """One session through samples, every control, bad samples and bad controls: the frames it got, untimed."""
    pack = msgpack.packb if binary else json.dumps
    msgs = [{"seq": 0, "t": 0.0, "q": Q, "tau": TAU},
            {"type": "payload", "load_mass": 1.5, "load_com": [0.0, 0.01, 0.06]},
            {"seq": 1, "t": 0.001, "q": Q, "tau": TAU},
            {"type": "tare"}, {"seq": 2, "t": 0.002, "q": Q, "tau": [v + 0.5 for v in TAU]},
            {"type": "drift", "on": True, "time_constant_s": 0.01}, {"seq": 3, "t": 0.003, "q": Q, "tau": TAU},
            {"seq": 4, "q": Q[:6], "tau": TAU}, {"seq": 5, "q": Q, "tau": [float("nan")] * 7},
            {"seq": 6, "q": Q, "tau": TAU, "ft": [0.0] * 6}, {"type": "spin"}, {"type": "drift", "on": 1},
            {"type": "reset"}, {"seq": 7, "t": 0.004, "q": Q, "tau": TAU}]
    frames = []
    with connect(base + STREAM) as ws:
        ws.send(pack({"type": "hello", "rate_hz": 1000, "framing": "msgpack" if binary else "json", **hello}))
        frames.append(untimed(recv(ws, binary)))
        for m in msgs:
            ws.send(pack(m))
            frames.append(untimed(recv(ws, binary)))
        ws.send(b"\xc1" if binary else "{not json")  # undecodable: an error frame, the session stays
        frames.append(untimed(recv(ws, binary)))
    return frames


def test_stream_path_is_routed_like_the_http_port():
    assert robot_of(b"/v1/robots/iiwa7/stream") == "iiwa7"
    assert robot_of(b"/v1/robots/my%20arm/stream?x=1") == "my arm"
    assert robot_of(b"/v1/robots//stream") is None
    assert robot_of(b"/v1/robots/a/b/stream") is None
    assert robot_of(b"/v1/robots/iiwa7/stream-naive") is None


def test_lean_answers_equal_the_http_port_stream_and_the_http_batch(live, registry, iiwa_samples):
    q, tau = iiwa_samples["q"], iiwa_samples["tau"]
    answers = {}
    for name, base in live.ports.items():
        with connect(base + STREAM) as ws:
            ws.send(json.dumps({"type": "hello", "rate_hz": 1000, "deadline_s": 0}))
            assert recv(ws)["type"] == "session"
            got = []
            for i in range(len(q)):
                ws.send(json.dumps({"seq": i, "t": i * 1e-3, "q": q[i].tolist(), "tau": tau[i].tolist()}))
                got.append(recv(ws))
            answers[name] = got
    lean, asgi = answers[TRANSPORT], answers["websocket"]
    assert [a["seq"] for a in lean] == list(range(len(q)))
    assert [untimed(a) for a in lean] == [untimed(a) for a in asgi]  # every field but the clocks
    r = httpx.post(f"{live.url}/v1/robots/iiwa7/wrench", json={"q": q.tolist(), "tau": tau.tolist()}, timeout=WAIT_S)
    assert r.status_code == 200, r.text
    batch = r.json()
    assert np.array_equal(np.array([a["wrench"] for a in lean]), np.array(batch["wrench"]))
    assert np.array_equal(np.array([a["sigma"] for a in lean]), np.array(batch["sigma"]))
    b = registry.get("iiwa7")
    est = b.estimator.estimate(JointInputs.build(b.robot, q, tau=tau))
    assert np.array_equal(np.array([a["wrench"] for a in lean]), est.wrench)
    assert [a["flags"] for a in lean] == [est.flag_names(i) for i in range(len(q))]


@pytest.mark.parametrize("binary", [False, True], ids=["json", "msgpack"])
def test_controls_errors_and_framing_frame_for_frame(live, binary):
    """Samples, payload, tare, drift, reset, bad samples, bad controls, an undecodable frame: the same frames."""
    lean = script(live.ports[TRANSPORT], binary, deadline_s=0)
    assert lean == script(live.ports["websocket"], binary, deadline_s=0)
    kinds = [f["type"] for f in lean]
    assert kinds[0] == "session" and kinds.count("ack") == 4 and kinds.count("error") == 6
    assert lean[-2]["type"] == "answer" and not lean[-2]["tared"]  # reset forgot the tare


def test_deadline_session_answers_like_the_http_port(live):
    """A lock-step client with a deadline (Realtime): answered, skipped 0, the same numbers and the same frames."""
    long = {"deadline_s": 30.0}  # a deadline no loaded machine misses: skipping is test_api_realtime's subject
    lean = script(live.ports[TRANSPORT], **long)
    assert lean == script(live.ports["websocket"], **long)
    answers = [f for f in lean if f["type"] == "answer"]
    assert answers and all(a["skipped"] == 0 for a in answers)


def test_a_burst_beyond_the_read_ahead_is_answered_in_order(live):
    """More samples than READ_AHEAD sent before reading any answer: reading pauses and resumes, none is lost."""
    n = 3 * READ_AHEAD
    with connect(live.ports[TRANSPORT] + STREAM) as ws:
        ws.send(json.dumps({"type": "hello", "deadline_s": 0}))
        recv(ws)
        for i in range(n):
            ws.send(json.dumps({"seq": i, "q": Q, "tau": TAU}))
        answers = [recv(ws) for _ in range(n)]
    assert [a["seq"] for a in answers] == list(range(n)) and all(a["type"] == "answer" for a in answers)
    assert len({tuple(a["wrench"]) for a in answers}) == 1


@pytest.mark.parametrize("framing", ["json", "msgpack"])
def test_the_python_client_streams_on_the_lean_port_as_on_the_http_port(live, framing):
    """clients.stream.StreamClient with the lean port as its base URL: the same estimates, the same tare."""
    from clients.stream import StreamClient

    got = {}
    for name, base in live.ports.items():
        with StreamClient(base, "iiwa7", rate_hz=1000, framing=framing) as s:
            first = s.estimate({"q": Q, "tau": TAU}, timeout=WAIT_S)
            s.tare()
            tared = s.estimate({"q": Q, "tau": [v + 1.0 for v in TAU]}, timeout=WAIT_S)
        got[name] = (first.wrench, tared.wrench, tared.tared)
    assert got[TRANSPORT] == got["websocket"] and got[TRANSPORT][2] is True


def test_fragmented_message_is_one_sample(live):
    with connect(live.ports[TRANSPORT] + STREAM) as ws:
        ws.send(json.dumps({"type": "hello", "deadline_s": 0}))
        recv(ws)
        text = json.dumps({"seq": 9, "q": Q, "tau": TAU})
        ws.send([text[:10], text[10:40], text[40:]])  # three frames: text, continuation, continuation
        a = recv(ws)
        ws.send(json.dumps({"seq": 10, "q": Q, "tau": TAU}))
        b = recv(ws)
    assert a["type"] == "answer" and a["seq"] == 9 and b["seq"] == 10 and a["wrench"] == b["wrench"]


def test_message_above_the_frame_limit_closes_with_1009(settings, registry):
    with served(settings, registry, max_frame_bytes=4096) as live:
        for name, base in live.ports.items():
            for fragments in (False, True):
                with connect(base + STREAM, max_size=None) as ws:
                    ws.send(json.dumps({"type": "hello", "deadline_s": 0}))
                    recv(ws)
                    big = json.dumps({"seq": 1, "q": Q, "tau": TAU, "pad": "x" * 6000})  # 6.2 kB
                    ws.send([big[:3000], big[3000:]] if fragments else big)  # fragments each under 4096
                    with pytest.raises(ConnectionClosed):
                        ws.recv(timeout=WAIT_S)
                    assert ws.close_code == 1009, (name, fragments, ws.close_code)


def test_unknown_path_is_404_and_a_foreign_origin_403_on_both_ports(live):
    base = live.ports[TRANSPORT]
    with pytest.raises(InvalidStatus) as exc:
        connect(base + "/v1/robots/iiwa7/other")
    assert exc.value.response.status_code == 404
    for name, url in live.ports.items():
        with pytest.raises(InvalidStatus) as exc:
            connect(url + STREAM, origin="https://elsewhere.example")
        assert exc.value.response.status_code == 403, name
        with connect(url + STREAM, origin=url.replace("ws://", "http://")) as ws:  # the service's own page
            ws.send(json.dumps({"type": "hello"}))
            assert recv(ws)["type"] == "session"
    assert live.state.metrics.errors.labels("origin_refused")._value.get() == 2


def test_max_sessions_is_refused_alike(settings, registry):
    """Connections still in their hello hold their place on either port; the next gets 4503 and the reason."""
    with served(settings, registry, max_sessions=2, hello_timeout_s=WAIT_S) as live:
        state = live.state
        refusals = {}
        for name, base in live.ports.items():
            with connect(base + STREAM) as w1, connect(base + STREAM):
                wait_sessions(state, lambda: state.sessions == 2, "two admitted connections")
                with connect(base + STREAM) as w3:
                    refusals[name] = closed(w3)
                w1.send(json.dumps({"type": "hello"}))  # the admitted ones still open their session
                assert recv(w1)["type"] == "session"
            wait_sessions(state, lambda: state.sessions == 0, "every place given back")
    err, code, why = refusals[TRANSPORT]
    assert err["error"] == "too_many_sessions" and code == 4503 and "2 streaming sessions" in why
    assert refusals[TRANSPORT] == refusals["websocket"]
    assert state.metrics.admission_refused.labels(TRANSPORT, "max_sessions")._value.get() == 1


def test_a_session_on_one_port_holds_a_place_on_the_other(settings, registry):
    """One max_sessions for the service: the lean port's sessions count against the HTTP port's and back."""
    with served(settings, registry, max_sessions=1) as live:
        for first, second in ((TRANSPORT, "websocket"), ("websocket", TRANSPORT)):
            with connect(live.ports[first] + STREAM) as w1:
                w1.send(json.dumps({"type": "hello"}))
                recv(w1)
                with connect(live.ports[second] + STREAM) as w2:
                    err, code, _ = closed(w2)
                assert err["error"] == "too_many_sessions" and code == 4503
            wait_sessions(live.state, lambda: live.state.sessions == 0, "the place given back")


def test_hello_timeout_closes_a_silent_connection_alike(settings, registry):
    with served(settings, registry, hello_timeout_s=0.2) as live:
        results = {}
        for name, base in live.ports.items():
            with connect(base + STREAM) as ws:
                results[name] = closed(ws)  # waits for the server's close, however long the host takes
        wait_sessions(live.state, lambda: live.state.sessions == 0, "every place given back")
    err, code, why = results[TRANSPORT]
    assert err["error"] == "hello_timeout" and code == 4408 and "no hello within 0.2 s" in why
    assert results[TRANSPORT] == results["websocket"]
    assert live.state.metrics.admission_refused.labels(TRANSPORT, "hello_timeout")._value.get() == 1


def test_per_client_cap_alike(settings, registry):
    with served(settings, registry, max_sessions_per_client=1) as live:
        results = {}
        for name, base in live.ports.items():
            with connect(base + STREAM) as w1:
                w1.send(json.dumps({"type": "hello"}))
                recv(w1)
                with connect(base + STREAM) as w2:
                    results[name] = closed(w2)
            wait_sessions(live.state, lambda: live.state.sessions == 0, "the place given back")
    err, code, why = results[TRANSPORT]
    assert err["error"] == "too_many_from_client" and code == 4429 and "127.0.0.1" in why
    assert results[TRANSPORT] == results["websocket"]


def test_bad_hello_closes_alike_and_metrics_name_the_lean_transport(live):
    results = {}
    for name, base in live.ports.items():
        with connect(base + "/v1/robots/nosuch/stream") as ws:
            ws.send(json.dumps({"type": "hello"}))
            results[name] = closed(ws)
    assert results[TRANSPORT] == results["websocket"] and results[TRANSPORT][1] == 4404
    with connect(live.ports[TRANSPORT] + STREAM) as ws:
        ws.send(json.dumps({"type": "hello", "rate_hz": 1000}))
        recv(ws)
        ws.send(json.dumps({"seq": 1, "q": Q, "tau": TAU}))
        recv(ws)
        assert live.state.metrics.active_sessions.labels(TRANSPORT)._value.get() == 1
    # the gauge is lowered before the connection's place is given back
    wait_sessions(live.state, lambda: live.state.sessions == 0, "the session closed")
    assert live.state.metrics.active_sessions.labels(TRANSPORT)._value.get() == 0
    text = httpx.get(f"{live.url}/metrics", timeout=WAIT_S).text
    assert f'wrench_active_sessions{{transport="{TRANSPORT}"}} 0.0' in text


def test_shutdown_closes_open_lean_streams(settings, registry):
    live = start(settings, registry)
    with connect(live.ports[TRANSPORT] + STREAM) as ws:
        ws.send(json.dumps({"type": "hello"}))
        recv(ws)
        live.server.should_exit = True  # the lifespan's end stops the lean server and its streams
        with pytest.raises(ConnectionClosed):
            ws.recv(timeout=WAIT_S)
        assert ws.close_code == 1001
    live.thread.join(WAIT_S)
    assert not live.thread.is_alive() and live.state.sessions == 0
