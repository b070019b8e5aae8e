"""The client library against the real service: HTTP one-shot and batch, streaming sessions, framings, errors."""

from __future__ import annotations

import asyncio
import json
import time

import numpy as np
import pytest
from clienttestlib import LOSSLESS, WAIT_S

from clients.backoff import Backoff
from clients.errors import ServiceError, ServiceTimeout, ServiceUnavailable, SessionRefused
from clients.http import AsyncWrenchClient, WrenchClient
from clients.stream import AsyncStream, StreamClient, ws_url
from clients.types import BatchEstimate, Estimate, Rejected, SessionInfo

Q = [0.3, 0.6, -0.4, -1.2, 0.5, 0.8, 0.1]
TAU = [1.0, -20.0, 2.0, 6.0, -5.0, 1.5, 0.2]
rng = np.random.default_rng(3)
QB = (np.array(Q) + rng.normal(scale=0.1, size=(5, 7))).tolist()
TB = (np.array(TAU) + rng.normal(scale=1.0, size=(5, 7))).tolist()


@pytest.mark.parametrize("framing", ["json", "msgpack"])
def test_http_one_shot_and_batch(service, framing):
    with WrenchClient(service.url, framing=framing, timeout=WAIT_S) as c:
        est = c.estimate("iiwa7", Q, tau=TAU)
        assert isinstance(est, Estimate) and est.robot == "iiwa7" and est.version == "pfem-1"
        assert est.frame == "flange" and est.kind == "jacobian" and est.latency_s > 0 and est.wrench.finite
        assert isinstance(est.flags, frozenset) and est.sigma is not None and est.condition_number > 1
        batch = c.estimate_batch("iiwa7", QB, tau=TB)
        assert isinstance(batch, BatchEstimate) and batch.n_samples == 5 and batch.wrench.shape == (5, 6)
        one = c.estimate("iiwa7", QB[2], tau=TB[2])
        np.testing.assert_allclose(batch[2].wrench.as_array(), one.wrench.as_array(), rtol=1e-12)
        assert batch[2].flags == one.flags
        loaded = c.estimate("iiwa7", Q, tau=TAU, load_mass=1.0, load_com=[0, 0, 0.05])
        assert loaded.wrench != est.wrench
        with pytest.raises(ServiceError) as exc:
            c.estimate("iiwa7", Q[:6], tau=TAU)
        assert exc.value.status == 422 and exc.value.error == "joint_count_mismatch" and "7" in exc.value.detail
        with pytest.raises(ServiceError) as exc:
            c.estimate("nope", Q, tau=TAU)
        assert exc.value.status == 404
        assert {r["id"] for r in c.robots()} >= {"iiwa7", "heavy6", "psm"}
        assert any(m["version"] == "pfem-1" and m["active"] for m in c.models("iiwa7"))
        assert c.healthy() and c.ready()["ready"]


def test_async_http_matches_sync(service):
    async def main() -> tuple[Estimate, BatchEstimate]:
        async with AsyncWrenchClient(service.url, framing="msgpack", timeout=WAIT_S) as c:
            return await c.estimate("iiwa7", Q, tau=TAU), await c.estimate_batch("iiwa7", QB, tau=TB)

    est, batch = asyncio.run(main())
    with WrenchClient(service.url, timeout=WAIT_S) as c:
        assert c.estimate("iiwa7", Q, tau=TAU).wrench == est.wrench
        np.testing.assert_array_equal(c.estimate_batch("iiwa7", QB, tau=TB).wrench, batch.wrench)


def test_http_unavailable_and_timeout(slow_service):
    with WrenchClient("http://127.0.0.1:9", retries=1, backoff=Backoff(initial_s=0.01)) as c:
        with pytest.raises(ServiceUnavailable, match="make run"):
            c.estimate("iiwa7", Q, tau=TAU)
        assert not c.healthy()
    with WrenchClient(slow_service.url, timeout=0.01) as c:
        with pytest.raises(ServiceTimeout):
            c.estimate("iiwa7", Q, tau=TAU)


def test_stream_session_sync(service):
    with WrenchClient(service.url, timeout=WAIT_S) as http:
        ref = http.estimate("iiwa7", Q, tau=TAU)
        ref_loaded = http.estimate("iiwa7", Q, tau=TAU, load_mass=1.0, load_com=[0.0, 0.0, 0.05])
    with StreamClient(service.url, "iiwa7", rate_hz=1000, framing="json", timeout=WAIT_S,
                      deadline_s=LOSSLESS) as s:
        assert s.info.version == "pfem-1" and s.info.channels == ("q", "tau") and s.info.dof == 7
        est = s.estimate({"q": Q, "tau": TAU})
        assert isinstance(est, Estimate) and est.wrench == ref.wrench and est.seq == 1
        assert est.frame == "flange" and est.server_latency_s > 0 and est.session_id == s.info.session_id
        seqs = [s.send({"q": Q, "tau": TAU, "t": 0.001 * i}) for i in range(50)]  # pipelined
        answers = [s.recv(WAIT_S) for _ in seqs]
        assert [a.seq for a in answers] == seqs and all(a.wrench == ref.wrench for a in answers)
        bad = s.estimate({"q": Q[:6], "tau": TAU})
        assert isinstance(bad, Rejected) and bad.error == "joint_count_mismatch"
        ack = s.payload(load_mass=1.0, load_com=[0.0, 0.0, 0.05])
        assert ack["type"] == "ack" and ack["payload"]["load_mass"] == 1.0
        assert s.estimate({"q": Q, "tau": TAU}).wrench == ref_loaded.wrench
        s.tare()
        tared = s.estimate({"q": Q, "tau": TAU})
        assert tared.tared and np.allclose(tared.wrench.as_array(), 0.0, atol=1e-12)
        assert s.drift(True, 10.0)["drift_tracking"] is True
        assert s.reset()["tared"] is False
        assert s.gaps == [] and s.stream.missing == 0


def test_stream_msgpack_async_equals_json(service):
    async def main(framing: str) -> list[Estimate]:
        async with AsyncStream(service.url, "iiwa7", framing=framing, rate_hz=500, timeout=WAIT_S,
                               deadline_s=LOSSLESS) as s:
            for q, t in zip(QB, TB, strict=True):
                await s.send({"q": q, "tau": t})
            return [await s.recv(WAIT_S) for _ in QB]  # type: ignore[misc]

    j, m = asyncio.run(main("json")), asyncio.run(main("msgpack"))
    assert [a.wrench for a in j] == [a.wrench for a in m]


def test_stream_refusals(service):
    with pytest.raises(SessionRefused) as exc:
        StreamClient(service.url, "nope", timeout=WAIT_S).open()
    assert exc.value.status == 404
    with pytest.raises(SessionRefused) as exc:
        StreamClient(service.url, "iiwa7", channels=["q", "tau", "tendon_pos"], timeout=WAIT_S).open()
    assert exc.value.status == 422 and "tendon_pos" in exc.value.detail


def test_urls_and_backoff():
    assert ws_url("http://127.0.0.1:8000/", "iiwa7") == "ws://127.0.0.1:8000/v1/robots/iiwa7/stream"
    assert ws_url("127.0.0.1:8000", "ur5") == "ws://127.0.0.1:8000/v1/robots/ur5/stream"
    delays = list(Backoff(initial_s=0.1, factor=2.0, max_s=0.4, jitter=0.0, attempts=5).delays())
    assert delays == [0.1, 0.2, 0.4, 0.4, 0.4]
    assert sum(Backoff(initial_s=0.1, jitter=0.5, total_s=1.0).delays()) <= 1.0
    assert list(Backoff(attempts=0).delays()) == []


def test_frames_of_a_given_up_connection_are_not_answers():
    """A failed send gives the connection up (the session is down, a gap open); what that connection still had
    buffered is not delivered: it would be an answer without a send time (latency NaN) and would close the gap
    as if the session had resumed."""

    class Buffered:  # a connection whose last answer frame is still in its receive buffer
        close_code, close_reason = 1006, ""

        def __init__(self, frames: list[str]):
            self.frames = frames

        def __aiter__(self) -> Buffered:
            return self

        async def __anext__(self) -> str:
            if not self.frames:
                raise StopAsyncIteration
            return self.frames.pop(0)

        async def close(self) -> None:
            return None

    async def main() -> tuple[list, AsyncStream, dict | None]:
        got: list = []
        s = AsyncStream("http://127.0.0.1:9", "iiwa7", on_answer=got.append,
                        reconnect=Backoff(initial_s=WAIT_S, jitter=0.0, attempts=1))  # no resume during the test
        old = Buffered([json.dumps({"type": "answer", "seq": 1, "wrench": [1.0] * 6, "version": "pfem-1"})])
        info = SessionInfo.of({"session_id": 7, "robot": "iiwa7", "version": "pfem-1"})
        s._ws, s.info, s.state = old, info, "open"
        s._outstanding[1] = time.perf_counter()
        s._lost("send failed: test")
        await s._read(old, info)
        gap = s._gap
        await s.close()
        return got, s, gap

    got, s, gap = asyncio.run(main())
    assert got == [] and s.answered == 0
    assert gap is not None and gap["first"] == gap["last"] == 1  # still open when the old frames were read
    assert len(s.gaps) == 1 and s.gaps[0].new_session is None  # closed by close(), not by a stale answer
