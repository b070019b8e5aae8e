"""Large estimate requests leave the event loop (service.api.batchpool, worker thread fallback): same answers."""

from __future__ import annotations

import numpy as np
import pytest
from fastapi.testclient import TestClient

from service.api.app import create_app

URL = "/v1/robots/iiwa7/wrench"


@pytest.fixture(scope="module")
def batch():
    rng = np.random.default_rng(3)
    q = rng.uniform(-1.0, 1.0, (300, 7)).round(4)
    tau = rng.uniform(-5.0, 5.0, (300, 7)).round(4)
    return {"q": q.tolist(), "tau": tau.tolist()}


@pytest.mark.parametrize("process", [True, False])
def test_a_large_request_answers_what_the_loop_answers(settings, registry, batch, process):
    small = create_app(settings, registry)
    large = create_app(settings.model_copy(update={"large_batch_samples": 50, "large_body_bytes": 1000,
                                                   "batch_process": process}), registry)
    with TestClient(small) as a, TestClient(large) as b:
        ref = a.post(URL, json=batch)
        got = b.post(URL, json=batch)
        assert ref.status_code == got.status_code == 200
        assert got.json() == ref.json()  # every field: wrench, sigma, flags, contact, observability
        assert np.array_equal(np.array(got.json()["wrench"]), np.array(ref.json()["wrench"]))
        assert got.json()["version"] == ref.json()["version"] == "pfem-1"
        # errors keep their status, reason and message
        bad = {"q": [row[:6] for row in batch["q"]], "tau": batch["tau"]}
        e_ref, e_got = a.post(URL, json=bad), b.post(URL, json=bad)
        assert e_got.status_code == e_ref.status_code == 422 and e_got.json() == e_ref.json()
        missing = b.post(URL, json=batch | {"version": "nope-9"})
        assert missing.status_code == 404 and missing.json()["error"] == "bundle_not_found"
        unknown = b.post("/v1/robots/nope/wrench", json=batch)
        assert unknown.status_code == 404


def test_a_large_grpc_request_answers_what_a_small_one_answers(settings, registry, batch):
    """gRPC Estimate above large_batch_samples runs in a worker thread on the batch copy: the same numbers."""
    import asyncio

    from service.api.grpc_server import WrenchServicer
    from service.api.proto import wrench_pb2 as pb

    q, tau = np.array(batch["q"]), np.array(batch["tau"])
    request = pb.EstimateRequest(robot="iiwa7", n_samples=len(q), q=q.ravel().tolist(), tau=tau.ravel().tolist())

    def answer(large_batch_samples: int):
        app = create_app(settings.model_copy(update={"large_batch_samples": large_batch_samples}), registry)
        return asyncio.run(WrenchServicer(app.state.wrench).Estimate(request, None))

    small, large = answer(100_000), answer(50)
    assert list(large.wrench) == list(small.wrench) and list(large.flags) == list(small.flags)
    assert large.version == small.version == "pfem-1" and len(large.contact_values) == len(q)
