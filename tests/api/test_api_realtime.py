"""Latency-bounded streams and admission (service.api.realtime, ServiceState.admit).

The overload tests make the server slow on purpose (an estimator that takes a settable time per call and lets
the client's next samples arrive meanwhile), so that the outcome does not depend on the machine's speed: a
slower machine only makes each estimate longer, which the skip rule answers with more skipping.
"""

from __future__ import annotations

import asyncio
import json
import threading
import time
from types import SimpleNamespace

import grpc
import httpx
import numpy as np
import pytest
from api_testlib import serve_in_thread
from starlette.websockets import WebSocketDisconnect

from service.api.app import create_app
from service.api.proto import wrench_pb2 as pb
from service.api.proto import wrench_pb2_grpc as pb_grpc
from service.api.ws import StreamEndpoint

Q = [0.3, 0.6, -0.4, -1.2, 0.5, 0.8, 0.1]
TAU = [1.0, -20.0, 2.0, 6.0, -5.0, 1.5, 0.2]
STREAM = "/v1/robots/iiwa7/stream"
WAIT_S = 60.0


class SlowEstimates:
    """The bundle's estimate, made to take `delay_s` per call; `on_call` runs inside each call (new arrivals)."""

    def __init__(self, bundle, delay_s: float, on_call=None):
        self.inner = type(bundle).estimate.__get__(bundle)
        self.delay_s = delay_s
        self.on_call = on_call
        self.calls: list[tuple[float, float]] = []  # (start, end), perf_counter: the server's own clock
        self.started = threading.Event()
        object.__setattr__(bundle, "estimate", self)  # the sessions opened from now on call this

    def __call__(self, inputs):
        t0 = time.perf_counter()
        self.started.set()
        if self.on_call is not None:
            self.on_call()
        time.sleep(self.delay_s)  # a slow model: the event loop is held for delay_s
        out = self.inner(inputs)
        self.calls.append((t0, time.perf_counter()))
        return out


def run_endpoint(app, hello: dict, per_call: int, rounds: int, delay_s: float, bad_every: int = 0):
    """A client that sends `per_call` new samples during every estimate (faster than the server), `rounds` times.

    Drives the real endpoint over an in-process ASGI connection; returns the frames sent and the slow wrapper.
    """
    state = app.state.wrench
    bundle = state.bundle("iiwa7")
    endpoint = StreamEndpoint(state)
    sent_samples = [0]
    arrived: dict[int, float] = {}  # seq -> when the client's sample reached the server's transport
    answered: dict[int, float] = {}  # seq -> when its answer was handed to the transport

    async def run():
        incoming: asyncio.Queue = asyncio.Queue()
        done = asyncio.Event()
        frames: list[dict] = []

        def sample():
            seq = sent_samples[0]
            arrived[seq] = time.perf_counter()
            bad = bad_every and seq % bad_every == bad_every - 1
            q = [True, *Q[1:]] if bad else Q  # a boolean joint position: refused on every transport
            incoming.put_nowait({"type": "websocket.receive", "text": json.dumps({"seq": seq, "q": q, "tau": TAU})})
            sent_samples[0] += 1

        def arrivals():
            if len(slow.calls) < rounds:
                for _ in range(per_call):
                    sample()

        slow = SlowEstimates(bundle, delay_s, arrivals)
        incoming.put_nowait({"type": "websocket.connect"})
        incoming.put_nowait({"type": "websocket.receive", "text": json.dumps({"type": "hello", **hello})})
        sample()

        def accounted() -> int:
            n = 0
            for f in frames:
                if f["type"] == "answer":
                    n += 1 + f.get("skipped", 0)
                elif f["type"] == "skipped":
                    n += f["count"]
                elif f["type"] == "error":
                    n += 1
            return n

        async def receive():
            get = asyncio.ensure_future(incoming.get())
            finished = asyncio.ensure_future(done.wait())
            await asyncio.wait({get, finished}, return_when=asyncio.FIRST_COMPLETED)
            if get.done():
                finished.cancel()
                return get.result()
            get.cancel()  # every sample answered or accounted for: the client leaves
            return {"type": "websocket.disconnect", "code": 1000}

        async def send(message):
            if message["type"] == "websocket.send":
                frames.append(json.loads(message["text"]))
                if frames[-1]["type"] == "answer":
                    answered[frames[-1]["seq"]] = time.perf_counter()
                if len(slow.calls) >= rounds and accounted() == sent_samples[0]:
                    done.set()

        await asyncio.wait_for(endpoint({"type": "websocket", "path_params": {"robot": "iiwa7"},
                                         "client": ("127.0.0.1", 1)}, receive, send), WAIT_S)
        return frames, slow

    frames, slow = asyncio.run(run())
    return frames, slow, sent_samples[0], {seq: answered[seq] - arrived[seq] for seq in answered}


def test_overload_answers_are_never_older_than_the_deadline_plus_one_estimate(settings, registry):
    """A client sends 4 samples per estimate: the server skips to the newest; no estimate starts past a sample's
    deadline (the answer's wait_us, server clock), so no answer is older than the deadline plus one estimate."""
    app = create_app(settings, registry)
    deadline_s, delay_s = 0.02, 0.1
    frames, slow, n_sent, _ = run_endpoint(app, {"rate_hz": 1000, "deadline_s": deadline_s}, per_call=4,
                                           rounds=6, delay_s=delay_s)
    info, rest = frames[0], frames[1:]
    assert info["type"] == "session" and info["deadline_s"] == deadline_s
    answers = [f for f in rest if f["type"] == "answer"]
    skipped_frames = [f for f in rest if f["type"] == "skipped"]
    assert {f["type"] for f in rest} <= {"answer", "skipped"}
    # every sample is answered once: by its own answer, or counted in the next answer's or skipped frame's count
    assert sum(1 + a["skipped"] for a in answers) + sum(f["count"] for f in skipped_frames) == n_sent
    assert sum(a["skipped"] for a in answers) > 0  # it was behind, and skipped rather than queued
    seqs = [a["seq"] for a in answers]
    assert seqs == sorted(seqs)
    one_estimate_us = max(end - start for start, end in slow.calls) * 1e6
    for a in answers:
        assert a["wait_us"] <= deadline_s * 1e6, a  # no estimate started past the sample's deadline
        # age = wait + this answer's own estimate; bounded by the deadline plus one (slow) estimate, with the
        # answer's own encoding and one loop turn as the only extra (a whole delay_s of margin for a loaded host)
        assert a["age_us"] >= a["wait_us"] + delay_s * 1e6
        assert a["age_us"] <= deadline_s * 1e6 + one_estimate_us + delay_s * 1e6, a
    metrics = app.state.wrench.metrics
    skipped_total = sum(a["skipped"] for a in answers) + sum(f["count"] - 1 for f in skipped_frames)
    assert metrics.samples_skipped.labels("iiwa7", "jacobian", "websocket")._value.get() == skipped_total
    assert metrics.samples_late.labels("iiwa7", "jacobian", "websocket")._value.get() == len(skipped_frames)


def test_a_bad_sample_gets_its_error_even_when_a_newer_one_supersedes_it(settings, registry):
    """Skipping is for good samples only: every bad sample is checked and answered with its error frame."""
    app = create_app(settings, registry)
    # 4 samples arrive per estimate (seq 4k+1 .. 4k+4, the newest 4k+4 is estimated): seq 4k+3 is bad, so every
    # bad sample is one a newer sample supersedes
    frames, _slow, n_sent, _ = run_endpoint(app, {"rate_hz": 1000, "deadline_s": 0.02}, per_call=4, rounds=6,
                                            delay_s=0.1, bad_every=4)
    rest = frames[1:]
    errors = [f for f in rest if f["type"] == "error"]
    bad_seqs = [s for s in range(n_sent) if s % 4 == 3]
    assert sorted(f["seq"] for f in errors) == bad_seqs
    assert all(f["error"] == "invalid_field" for f in errors)
    answers = [f for f in rest if f["type"] == "answer"]
    skipped = sum(a["skipped"] for a in answers) + sum(f["count"] for f in rest if f["type"] == "skipped")
    assert len(answers) + skipped + len(errors) == n_sent and skipped > 0


def test_without_a_deadline_every_sample_is_answered_and_the_age_grows(settings, registry):
    """The contrast: deadline_s 0 keeps the lossless protocol, whose answers age by one estimate per sample."""
    app = create_app(settings, registry)
    delay_s = 0.05
    frames, slow, n_sent, ages = run_endpoint(app, {"rate_hz": 1000, "deadline_s": 0}, per_call=2, rounds=3,
                                              delay_s=delay_s)
    answers = [f for f in frames[1:] if f["type"] == "answer"]
    assert frames[0]["deadline_s"] is None
    assert [a["seq"] for a in answers] == list(range(n_sent))
    # the last sample waited in the transport behind every earlier one: its answer is at least (n - 3)
    # estimates older than its arrival (the server's own latency_us starts at its read and cannot see it)
    assert ages[n_sent - 1] >= (n_sent - 3) * delay_s


def test_deadline_defaults_to_two_sample_periods_and_none_without_a_rate(client):
    with client.websocket_connect(STREAM) as ws:
        ws.send_text(json.dumps({"type": "hello", "rate_hz": 500}))
        assert json.loads(ws.receive_text())["deadline_s"] == pytest.approx(2 / 500)
    with client.websocket_connect(STREAM) as ws:
        ws.send_text(json.dumps({"type": "hello"}))
        assert json.loads(ws.receive_text())["deadline_s"] is None
    with client.websocket_connect(STREAM) as ws:
        ws.send_text(json.dumps({"type": "hello", "rate_hz": 500, "deadline_s": -1}))
        err = json.loads(ws.receive_text())
        assert err["error"] == "invalid_field" and "deadline_s" in err["detail"]


def test_lock_step_session_with_a_deadline_answers_every_sample(client):
    """A client that waits for each answer is never behind: every sample gets its answer, skipped 0."""
    with client.websocket_connect(STREAM) as ws:
        ws.send_text(json.dumps({"type": "hello", "rate_hz": 1000, "deadline_s": 1.0}))
        json.loads(ws.receive_text())
        for i in range(20):
            ws.send_text(json.dumps({"seq": i, "q": Q, "tau": TAU}))
            a = json.loads(ws.receive_text())
            assert a["type"] == "answer" and a["seq"] == i and a["skipped"] == 0 and a["age_us"] >= a["wait_us"]
        ws.send_text(json.dumps({"type": "tare"}))
        assert json.loads(ws.receive_text())["type"] == "ack"


# --- admission ----------------------------------------------------------------------------------------------------

def closed_with(ws) -> tuple[dict, int, str]:
    err = json.loads(ws.receive_text())
    with pytest.raises(WebSocketDisconnect) as exc:
        ws.receive_text()
    return err, exc.value.code, exc.value.reason


def test_max_sessions_counts_connections_still_in_their_hello(settings, registry):
    from fastapi.testclient import TestClient

    app = create_app(settings.model_copy(update={"max_sessions": 2, "hello_timeout_s": 30.0}), registry)
    with TestClient(app) as c, c.websocket_connect(STREAM) as w1, c.websocket_connect(STREAM):
        # two accepted connections, neither has sent its hello: both hold a place
        with c.websocket_connect(STREAM) as w3:
            err, code, why = closed_with(w3)
        assert err["error"] == "too_many_sessions" and code == 4503 and "2 streaming sessions" in why
        assert app.state.wrench.metrics.admission_refused.labels("websocket", "max_sessions")._value.get() == 1
        w1.send_text(json.dumps({"type": "hello"}))
        assert json.loads(w1.receive_text())["type"] == "session"
        w1.close()
    assert app.state.wrench.sessions == 0  # every place given back


def test_a_freed_place_admits_the_next_session(settings, registry):
    from fastapi.testclient import TestClient

    app = create_app(settings.model_copy(update={"max_sessions": 1}), registry)
    with TestClient(app) as c:
        for _ in range(3):  # one after the other: each close gives the place back
            with c.websocket_connect(STREAM) as ws:
                ws.send_text(json.dumps({"type": "hello"}))
                assert json.loads(ws.receive_text())["type"] == "session"


def test_hello_timeout_closes_a_silent_connection(settings, registry):
    from fastapi.testclient import TestClient

    app = create_app(settings.model_copy(update={"hello_timeout_s": 0.2}), registry)
    with TestClient(app) as c, c.websocket_connect(STREAM) as ws:
        err, code, why = closed_with(ws)  # waits for the server's close, however long the host takes
    assert err["error"] == "hello_timeout" and code == 4408 and "no hello within 0.2 s" in why
    assert app.state.wrench.sessions == 0
    assert app.state.wrench.metrics.admission_refused.labels("websocket", "hello_timeout")._value.get() == 1


def test_per_client_cap(settings, registry):
    from fastapi.testclient import TestClient

    app = create_app(settings.model_copy(update={"max_sessions_per_client": 1}), registry)
    with TestClient(app) as c, c.websocket_connect(STREAM) as w1:
        w1.send_text(json.dumps({"type": "hello"}))
        json.loads(w1.receive_text())
        with c.websocket_connect(STREAM) as w2:
            err, code, why = closed_with(w2)
        assert err["error"] == "too_many_from_client" and code == 4429 and "testclient" in why


# --- gRPC: the same admission and deadline semantics ---------------------------------------------------------------

@pytest.fixture
def live_grpc(settings, registry):
    settings = settings.model_copy(update={"grpc_port": 0, "max_sessions": 1, "hello_timeout_s": 0.3})
    app = create_app(settings, registry)
    server, thread, port = serve_in_thread(app)
    channel = grpc.insecure_channel(f"127.0.0.1:{app.state.wrench.grpc_port}")
    yield SimpleNamespace(app=app, stub=pb_grpc.WrenchStub(channel), url=f"http://127.0.0.1:{port}")
    channel.close()
    server.should_exit = True
    thread.join(10)


def test_grpc_hello_timeout_and_max_sessions(live_grpc):
    stub = live_grpc.stub
    holding = threading.Event()
    release = threading.Event()

    def silent():
        holding.set()
        release.wait(WAIT_S)
        return
        yield  # pragma: no cover - a generator that sends nothing

    # a stream that never sends its hello is closed by the server
    with pytest.raises(grpc.RpcError) as exc:
        list(stub.Stream(silent(), timeout=WAIT_S))
    assert exc.value.code() == grpc.StatusCode.DEADLINE_EXCEEDED or "no hello within" in exc.value.details()
    release.set()

    # one stream in its session holds the only place: a second is refused with the reason
    go = threading.Event()

    def first():
        yield pb.StreamRequest(hello=pb.Hello(robot="iiwa7"))
        go.wait(WAIT_S)

    it = stub.Stream(first(), timeout=WAIT_S)
    assert next(it).HasField("session")
    with pytest.raises(grpc.RpcError) as exc:
        list(stub.Stream(iter([pb.StreamRequest(hello=pb.Hello(robot="iiwa7"))]), timeout=WAIT_S))
    assert exc.value.code() == grpc.StatusCode.UNAVAILABLE and "1 streaming sessions" in exc.value.details()
    go.set()
    list(it)
    text = httpx.get(f"{live_grpc.url}/metrics", timeout=WAIT_S).text
    assert 'wrench_sessions_refused_total{reason="hello_timeout",transport="grpc"} 1.0' in text
    assert 'wrench_sessions_refused_total{reason="max_sessions",transport="grpc"} 1.0' in text


def test_grpc_overload_skips_to_the_newest(live_grpc):
    """Samples sent while a slow estimate runs: answers carry skipped counts and no estimate starts late."""
    state = live_grpc.app.state.wrench
    delay_s, deadline_s, n = 0.1, 0.02, 12
    slow = SlowEstimates(state.bundle("iiwa7"), delay_s)

    def requests():
        yield pb.StreamRequest(hello=pb.Hello(robot="iiwa7", rate_hz=1000, deadline_s=deadline_s))
        yield pb.StreamRequest(sample=pb.Sample(seq=0, q=Q, tau=TAU))
        slow.started.wait(WAIT_S)  # the first estimate is under way: the rest arrive while it runs
        for i in range(1, n):
            yield pb.StreamRequest(sample=pb.Sample(seq=i, q=Q, tau=TAU))

    out = list(live_grpc.stub.Stream(requests(), timeout=WAIT_S))
    assert out[0].session.deadline_s == pytest.approx(deadline_s)
    answers = [m.answer for m in out if m.HasField("answer")]
    skipped = [m.skipped for m in out if m.HasField("skipped")]
    assert sum(1 + a.skipped for a in answers) + sum(s.count for s in skipped) == n
    assert all(a.age_us >= delay_s * 1e6 for a in answers)
    assert len(slow.calls) == len(answers) < n  # skipped samples were never estimated


# --- cross-session batching window --------------------------------------------------------------------------------

@pytest.mark.parametrize(("window_s", "batches"), [(0.0, 0), (1.0, 1)])
def test_batch_window_collects_samples_of_later_loop_turns(registry, window_s, batches):
    """With a window, a sample submitted a few loop turns after another joins its batch; without, it does not."""
    from service.api.batcher import Batcher
    from service.estimators.base import JointInputs

    bundle = registry.get("iiwa7")
    one = JointInputs.build(bundle.robot, [Q], tau=[TAU])

    async def run():
        b = Batcher(bundle, window_s)
        b.sessions = 2  # the second session's sample completes the batch (with a window still open)
        first = b.submit(one)
        for _ in range(3):  # later event-loop turns, well inside the window
            await asyncio.sleep(0)
        second = b.submit(one)
        (est1, row1, _), (est2, row2, _) = await asyncio.gather(first, second)
        return b, est1 is est2, (row1, row2)

    b, shared, rows = asyncio.run(run())
    assert b.batches == batches and shared == bool(batches)
    assert rows == ((0, 1) if batches else (0, 0))


# --- a stateful model steps through the samples it skipped ---------------------------------------------------------

def test_stateful_model_folds_skipped_samples_into_its_state(tmp_path):
    """The newest answer after skipping equals the lossless session's answer to the same sample (its state saw
    every sample); beyond fold_max the skipped samples are a gap, counted in state_gap."""
    from pathlib import Path

    from service.api.realtime import SAMPLE, Realtime
    from service.api.session import StreamSession
    from service.api.settings import Settings
    from service.api.state import ServiceState
    from service.bundles.registry import Registry

    models = Path(__file__).resolve().parents[2] / "models"
    state = ServiceState(Settings(preload=False), Registry(models, None))
    version = "static-dnn-2"
    if not state.bundle("iiwa7", version).estimator.stateful:
        pytest.skip("the shipped static-dnn-2 bundle is not stateful any more")
    rng = np.random.default_rng(5)
    samples = [{"seq": i, "t": i * 1e-3, "q": (np.array(Q) + 0.01 * rng.standard_normal(7)).tolist(),
                "qd": (0.2 * np.sin(0.3 * i + np.arange(7))).tolist(),
                "tau": (np.array(TAU) + 0.5 * rng.standard_normal(7)).tolist()} for i in range(12)]
    # qd: the inertia-compensated model's state is its filtered acceleration from successive velocities
    hello = {"type": "hello", "version": version, "rate_hz": 1000, "deadline_s": 1.0,
             "channels": ["q", "qd", "tau"]}
    lossless = StreamSession(state, "iiwa7", {**hello, "deadline_s": 0}, "websocket")
    reference = [lossless.sample(s, time.perf_counter()) for s in samples]

    def skipping(fold_max: int) -> list[dict]:
        session = StreamSession(state, "iiwa7", hello, "websocket")
        frames: list[dict] = []

        async def send(frame):
            frames.append(frame)

        async def run():
            rt = Realtime(session, 256, fold_max, send)
            rt.cycle = 10.0  # every estimate takes longer than the deadline: all but the newest are skipped
            now = time.perf_counter()
            for s in samples[1:]:
                rt.push(SAMPLE, s, now)
            rt.close()
            await rt.run()

        session.sample(samples[0], time.perf_counter())  # sample 0 answered normally
        asyncio.run(run())
        return frames

    (folded,) = skipping(fold_max=16)
    assert folded["seq"] == 11 and folded["skipped"] == 10 and folded["state_gap"] == 0
    assert folded["wrench"] == reference[11]["wrench"]  # bit for bit: the same sequence of steps
    (unfolded,) = skipping(fold_max=0)
    assert unfolded["wrench"] != reference[11]["wrench"]  # the state matters: without the fold it differs
    (gapped,) = skipping(fold_max=4)
    assert gapped["seq"] == 11 and gapped["skipped"] == 10 and gapped["state_gap"] == 6
