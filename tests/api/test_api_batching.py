"""Cross-session batching on a short tick (service.api.batcher): one estimate for the samples of several sessions.

Every test waits on answers (or futures) only. Where a test needs the collection window never to end by itself,
it sets a window no machine's delay reaches (an hour), so that only the rule under test (every session has sent,
a sample's deadline) can close the batch.
"""

from __future__ import annotations

import asyncio
import json
import re
import time
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from service.api.app import create_app
from service.api.batcher import Batcher
from service.api.realtime import SAMPLE, Realtime
from service.api.session import StreamSession
from service.api.settings import Settings
from service.api.state import ServiceState
from service.bundles.registry import Registry
from service.estimators.base import JointInputs

STREAM = "/v1/robots/iiwa7/stream"
HOUR_US = 3600e6
MODELS = Path(__file__).resolve().parents[2] / "models"


class CountingEstimates:
    """The bundle's estimate, counting the samples of every call (installed before the sessions open)."""

    def __init__(self, bundle):
        self.inner = type(bundle).estimate.__get__(bundle)
        self.sizes: list[int] = []
        object.__setattr__(bundle, "estimate", self)

    def __call__(self, inputs):
        self.sizes.append(inputs.n_samples)
        return self.inner(inputs)


def open_session(ws, **kw) -> dict:
    ws.send_text(json.dumps({"type": "hello", "rate_hz": 1000, "deadline_s": 0, **kw}))
    info = json.loads(ws.receive_text())
    assert info["type"] == "session", info
    return info


def sample(q, tau, seq: int) -> str:
    return json.dumps({"seq": seq, "q": q.tolist(), "tau": tau.tolist()})


def numbers(answer: dict) -> tuple:
    return (answer["wrench"], answer["sigma"], answer["flags"], answer["condition_number"])


def window_client(settings: Settings, registry: Registry, window_us: float | None = None) -> TestClient:
    """An app that batches every stateless model (whether it pays is measured in its own test) with this window.

    model_copy: the hour-long window of these tests is beyond the setting's bound (not validated here).
    """
    update: dict = {"batch_models": "stateless"}
    if window_us is not None:
        update["batch_window_us"] = window_us
    return TestClient(create_app(settings.model_copy(update=update), registry), raise_server_exceptions=False)


@pytest.mark.parametrize("deadline_s", [0, 60])
def test_one_sample_from_each_session_is_one_batched_estimate_equal_to_single_ones(
        settings, registry, iiwa_samples, deadline_s):
    """N sessions of a stateless bundle send one sample each: one estimate of N samples, and every answer's
    numbers equal what a lone session answers for the same sample, bit for bit. Lossless sessions and
    sessions with a deadline (the latency-bounded path) alike; the hello and the metrics state the window."""
    n = 4
    q, tau = iiwa_samples["q"][:n], iiwa_samples["tau"][:n]
    with window_client(settings, registry, HOUR_US) as client:
        bundle = client.app.state.wrench.bundle("iiwa7")
        assert not bundle.estimator.stateful
        counting = CountingEstimates(bundle)
        with client.websocket_connect(STREAM) as ws:  # alone: estimated one by one, never batched
            open_session(ws, deadline_s=deadline_s)
            alone = []
            for i in range(n):
                ws.send_text(sample(q[i], tau[i], i))
                alone.append(json.loads(ws.receive_text()))
        assert counting.sizes == [1] * n
        counting.sizes.clear()
        sockets = [client.websocket_connect(STREAM) for _ in range(n)]
        for ws in sockets:
            ws.__enter__()
        try:
            infos = [open_session(ws, deadline_s=deadline_s) for ws in sockets]
            assert {info["batch_window_us"] for info in infos} == {HOUR_US}
            for i, ws in enumerate(sockets):
                ws.send_text(sample(q[i], tau[i], i))
            batched = [json.loads(ws.receive_text()) for ws in sockets]
        finally:
            for ws in sockets:
                ws.__exit__(None, None, None)
        assert counting.sizes == [n]  # the last session's sample completed the batch: no waiting for the window
        assert [a["type"] for a in batched] == ["answer"] * n
        assert [a["seq"] for a in batched] == list(range(n))
        assert [numbers(a) for a in batched] == [numbers(a) for a in alone]
        metrics = client.get("/metrics").text  # every session closed: the batcher's counts are recorded
    labels = '{kind="jacobian",robot="iiwa7"}'
    assert f"wrench_batch_size_count{labels} 1.0" in metrics
    assert f"wrench_batch_size_sum{labels} {float(n)}" in metrics
    assert f"wrench_batch_wait_seconds_count{labels} {float(n)}" in metrics
    assert re.search(r"^wrench_batch_window_seconds 3600\.0$", metrics, re.M)


def test_the_window_ends_without_the_other_sessions(settings, registry, iiwa_samples):
    """Two sessions open, one sends: its sample is answered when the (default) window ends, estimated alone."""
    q, tau = iiwa_samples["q"], iiwa_samples["tau"]
    with window_client(settings, registry) as client:
        counting = CountingEstimates(client.app.state.wrench.bundle("iiwa7"))
        with client.websocket_connect(STREAM) as w1, client.websocket_connect(STREAM) as w2:
            info = open_session(w1)
            open_session(w2)
            assert info["batch_window_us"] == Settings().batch_window_us == 150.0
            for i in range(3):
                w1.send_text(sample(q[i], tau[i], i))
                answer = json.loads(w1.receive_text())
                assert answer["type"] == "answer" and answer["seq"] == i
        assert counting.sizes == [1, 1, 1]


def test_a_lone_session_never_waits_for_a_window(settings, registry, iiwa_samples):
    """One session of the bundle: its samples go straight to the estimator (an hour-long window is never used)."""
    q, tau = iiwa_samples["q"], iiwa_samples["tau"]
    with window_client(settings, registry, HOUR_US) as client:
        state = client.app.state.wrench
        counting = CountingEstimates(state.bundle("iiwa7"))
        with client.websocket_connect(STREAM) as ws:
            open_session(ws, deadline_s=60)
            for i in range(3):
                ws.send_text(sample(q[i], tau[i], i))
                assert json.loads(ws.receive_text())["seq"] == i
        assert counting.sizes == [1, 1, 1]


def test_the_window_never_holds_a_sample_past_its_deadline(registry):
    """An hour-long window, another session that never sends: the batch runs at the sample's deadline."""
    bundle = registry.get("iiwa7")
    one = JointInputs.build(bundle.robot, [[0.3, 0.6, -0.4, -1.2, 0.5, 0.8, 0.1]],
                            tau=[[1.0, -20.0, 2.0, 6.0, -5.0, 1.5, 0.2]])

    async def run():
        b = Batcher(bundle, 3600.0)
        b.sessions = 2
        est, row, waited = await asyncio.wait_for(b.submit(one, time.perf_counter() + 0.01), 60)
        return b, est, row, waited

    b, est, row, waited = asyncio.run(run())
    assert (b.flushes, b.batches, row, est.n_samples) == (1, 0, 0, 1)
    assert 0 <= waited < 3600.0


def state_over_models(window_us: float) -> ServiceState:
    settings = Settings(preload=False).model_copy(update={"batch_window_us": window_us,  # no bound check
                                                          "batch_models": "stateless"})
    return ServiceState(settings, Registry(MODELS, None))


@pytest.mark.parametrize(("robot", "version", "channels"), [("heavy6", "residual-1", ["q", "qd", "tau"]),
                                                         ("continuum", "sequence-2", None)])
def test_stateful_bundles_are_never_batched_across_sessions(robot, version, channels):
    """Sessions of a stateful model (a Kalman residual observer, a sequence window) each step their own state:
    N concurrent samples are N one-sample steps, and the hello states no batching window."""
    state = state_over_models(250.0)
    bundle = state.bundle(robot, version)
    assert bundle.estimator.stateful
    steps: list[int] = []
    make_session = bundle.session

    class Counted:
        def __init__(self):
            self.inner = make_session()

        def step(self, inputs):
            steps.append(inputs.n_samples)
            return self.inner.step(inputs)

        def reset(self):
            self.inner.reset()

    object.__setattr__(bundle, "session", Counted)
    n = 4
    hello = {"type": "hello", "version": version, "rate_hz": 1000, "deadline_s": 0}
    if channels is not None:
        hello["channels"] = channels
    sessions = [StreamSession(state, robot, hello, "websocket") for _ in range(n)]
    assert all(s.batcher is None and s.info()["batch_window_us"] == 0.0 for s in sessions)
    r = bundle.robot
    rng = np.random.default_rng(3)
    msgs = []
    for i, s in enumerate(sessions):
        msg = {"seq": i}
        for c in s.channels:
            width = r.dof if c in ("q", "qd", "tau", "cur") else getattr(r, "n_tendons", 0)
            if c == "q":
                msg[c] = r.random_configurations(1, rng, margin=0.05)[0].tolist()
            else:
                msg[c] = rng.uniform(0.1, 1.0, width).tolist()
        msgs.append(msg)

    async def run():
        return await asyncio.gather(*[s.sample_async(m, time.perf_counter()) for s, m in zip(sessions, msgs,
                                                                                           strict=True)])

    answers = asyncio.run(run())
    assert [a["seq"] for a in answers] == list(range(n))
    assert steps == [1] * n
    assert state._batchers == {}


@pytest.mark.parametrize(("window_us", "skipped"), [(0.0, 0), (20e6, 1)])
def test_the_skip_rule_counts_the_batching_window(window_us, skipped):
    """A sample with a newer one waiting is skipped when its estimate could wait out the window past its deadline
    (10 s deadline, 20 s window); without a window the same sample is estimated. The other session's sample
    completes each batch, so nothing waits for the window here."""
    state = state_over_models(window_us)
    hello = {"type": "hello", "version": "pfem-1", "rate_hz": 1000, "deadline_s": 10.0}
    a = StreamSession(state, "iiwa7", hello, "websocket")
    b = StreamSession(state, "iiwa7", hello, "websocket")
    assert a.batcher is b.batcher and a.batcher.active
    q, tau = [0.3, 0.6, -0.4, -1.2, 0.5, 0.8, 0.1], [1.0, -20.0, 2.0, 6.0, -5.0, 1.5, 0.2]
    frames: list[dict] = []

    async def send(frame):
        frames.append(frame)

    async def run():
        rt = Realtime(a, 256, 0, send)
        now = time.perf_counter()
        rt.push(SAMPLE, {"seq": 0, "q": q, "tau": tau}, now)
        rt.push(SAMPLE, {"seq": 1, "q": q, "tau": tau}, now)
        rt.close()
        other = [b.sample_async({"seq": k, "q": q, "tau": tau}, time.perf_counter()) for k in range(2 - skipped)]
        await asyncio.gather(rt.run(), *other)

    asyncio.run(run())
    answers = [f for f in frames if f["type"] == "answer"]
    assert [f["seq"] for f in answers] == list(range(skipped, 2))
    assert answers[-1]["skipped"] == skipped


@pytest.mark.parametrize("loop_kind", ["asyncio", "uvloop"])
def test_a_sub_millisecond_window_is_kept_on_either_loop(registry, loop_kind):
    """uvloop runs a call_at under 0.5 ms at once and asyncio rounds it up to 1 ms; the window's timer does
    neither: a sample whose batch no other session completes waits at least the window (never less: the
    timer cannot expire early), then is answered."""
    bundle = registry.get("iiwa7")
    one = JointInputs.build(bundle.robot, [[0.3, 0.6, -0.4, -1.2, 0.5, 0.8, 0.1]],
                            tau=[[1.0, -20.0, 2.0, 6.0, -5.0, 1.5, 0.2]])
    window_s = 300e-6

    async def run():
        b = Batcher(bundle, window_s)
        b.sessions = 2
        waits = [(await asyncio.wait_for(b.submit(one), 60))[2] for _ in range(20)]
        b.close()
        return waits

    if loop_kind == "uvloop":
        uvloop = pytest.importorskip("uvloop")
        waits = uvloop.run(run())
    else:
        waits = asyncio.run(run())
    assert min(waits) >= window_s


def test_the_tick_timer_fires_and_rearming_replaces_its_time():
    from service.api.ticktimer import TickTimer

    async def run():
        loop = asyncio.get_running_loop()
        fired = asyncio.Event()
        timer = TickTimer(loop, fired.set)
        timer.arm(3600.0)
        timer.arm(1e-4)  # replaces the hour
        await asyncio.wait_for(fired.wait(), 60)
        precise = timer.precise
        timer.close()
        return precise

    import sys

    assert asyncio.run(run()) is sys.platform.startswith("linux")


class FakeClock:
    """A clock that only the fake estimator below advances: what the measurement sees is its cost model."""

    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


@pytest.mark.parametrize(("fixed_s", "per_sample_s", "pays"), [(100e-6, 1e-6, True), (0.0, 50e-6, False)])
def test_only_models_whose_batch_saves_time_are_batched(registry, fixed_s, per_sample_s, pays):
    """A model with a large per-call cost saves most of it in a batch: batched, with its window. A model whose
    cost is all per sample saves nothing: never batched, however many sessions share it, and a window of 0."""
    from service.api.state import dry_run_inputs

    bundle = registry.get("iiwa7")
    estimator = bundle.estimator
    inner = estimator.estimate
    clock = FakeClock()

    def estimate(inputs):
        clock.t += fixed_s + per_sample_s * inputs.n_samples
        return inner(inputs)

    estimator.estimate = estimate  # what the measurement times
    b = Batcher(bundle, 150e-6, probe=dry_run_inputs(bundle.robot, bundle.manifest), clock=clock)
    assert b.saving_s == pytest.approx((fixed_s + per_sample_s) - (fixed_s / 8 + per_sample_s))
    b.sessions = 5
    assert (b.active, b.pays) == (pays, pays)
    assert b.window_us == (150.0 if pays else 0.0)


def test_the_measured_decision_is_what_the_hello_states(settings, registry, iiwa_samples):
    """With the default (measured) choice, the hello's window and the estimates agree: a window > 0 and one
    estimate for the sessions' samples, or 0 and one estimate per sample."""
    n = 3
    q, tau = iiwa_samples["q"], iiwa_samples["tau"]
    assert settings.batch_models == "measured"
    app_settings = settings.model_copy(update={"batch_window_us": HOUR_US})
    with TestClient(create_app(app_settings, registry), raise_server_exceptions=False) as client:
        counting = CountingEstimates(client.app.state.wrench.bundle("iiwa7"))
        sockets = [client.websocket_connect(STREAM) for _ in range(n)]
        for ws in sockets:
            ws.__enter__()
        try:
            windows = {open_session(ws)["batch_window_us"] for ws in sockets}
            for i, ws in enumerate(sockets):
                ws.send_text(sample(q[i], tau[i], i))
            answers = [json.loads(ws.receive_text()) for ws in sockets]
        finally:
            for ws in sockets:
                ws.__exit__(None, None, None)
        metrics = client.get("/metrics").text
    assert [a["type"] for a in answers] == ["answer"] * n
    assert windows in ({HOUR_US}, {0.0})
    assert counting.sizes == ([n] if windows == {HOUR_US} else [1] * n)
    assert 'wrench_batch_saving_seconds{kind="jacobian",robot="iiwa7"}' in metrics


def test_batch_models_none_batches_no_model():
    state = ServiceState(Settings(preload=False, batch_models="none"), Registry(MODELS, None))
    hello = {"type": "hello", "version": "static-dnn-1", "rate_hz": 1000}
    a, b = (StreamSession(state, "iiwa7", hello, "websocket") for _ in range(2))
    assert not a.estimator.stateful and a.batcher is b.batcher
    assert not a.batcher.active and a.info()["batch_window_us"] == b.info()["batch_window_us"] == 0.0


def test_startup_measures_batching_so_a_first_stream_does_not(settings, registry, monkeypatch):
    """With preload, whether batching pays is measured for each active stateless model before serving; the first
    stream of that model reuses the measurement instead of timing the model on the event loop."""
    import service.api.batcher as batcher

    calls = []
    real = batcher.batch_saving

    def counting(*args, **kwargs):
        calls.append(args)
        return real(*args, **kwargs)

    monkeypatch.setattr(batcher, "batch_saving", counting)
    monkeypatch.setattr(batcher, "_SAVINGS", batcher.weakref.WeakKeyDictionary())
    settings = settings.model_copy(update={"batch_models": "measured", "preload": True})
    with TestClient(create_app(settings, registry)) as c:
        n_startup = len(calls)
        bundle = c.app.state.wrench.bundle("iiwa7")
        assert not bundle.estimator.stateful and bundle in batcher._SAVINGS and n_startup >= 1
        with c.websocket_connect("/v1/robots/iiwa7/stream") as ws:
            ws.send_text(json.dumps({"type": "hello", "rate_hz": 1000}))
            hello = ws.receive_json()
            assert "batch_window_us" in hello
        assert len(calls) == n_startup  # the stream's batcher took the startup measurement
