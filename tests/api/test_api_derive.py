"""A stream that sends only q and the joint effort: qd and qdd derived causally in the session, as offline."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from service.api.app import create_app
from service.api.settings import Settings
from service.bundles.load import load_bundle
from service.bundles.registry import Registry
from service.estimators.base import FLAG_WARMING_UP, JointInputs
from service.physics.derivatives import derive_causal

MODELS = Path(__file__).resolve().parents[2] / "models"
RATE = 200.0


@pytest.fixture
def heavy6_registry(tmp_path: Path) -> Path:
    root = tmp_path / "models"
    (root / "heavy6").mkdir(parents=True)
    shutil.copytree(MODELS / "heavy6" / "residual-1", root / "heavy6" / "residual-1")
    (root / "heavy6" / "ACTIVE").write_text("residual-1\n")
    return root


def test_stream_derivatives_equal_the_causal_filter_over_the_whole_run(heavy6_registry):
    bundle = load_bundle(heavy6_registry / "heavy6" / "residual-1")
    robot = bundle.robot
    n = 60
    t = np.arange(n) / RATE
    q = 0.2 * np.sin(2 * np.pi * 1.5 * t)[:, None] * np.linspace(0.5, 1.0, robot.dof)[None, :]
    cur = np.full((n, robot.dof), 0.3)
    app = create_app(Settings(registry=heavy6_registry, grpc_port=None), Registry(heavy6_registry))
    answers = []
    with TestClient(app) as c, c.websocket_connect("/v1/robots/heavy6/stream") as ws:
        ws.send_text(json.dumps({"type": "hello", "rate_hz": RATE, "channels": ["q", "cur"], "derive": True}))
        info = json.loads(ws.receive_text())
        assert info["derived"]["channels"] == ["qd", "qdd"] and info["derived"]["cutoff_hz"] > 0
        for i in range(n):
            ws.send_text(json.dumps({"seq": i, "t": float(t[i]), "q": q[i].tolist(), "cur": cur[i].tolist()}))
            answers.append(json.loads(ws.receive_text()))
    assert all(a["type"] == "answer" for a in answers)
    d = derive_causal(t, q, rate_hz=RATE)
    est = bundle.estimate(JointInputs.build(robot, q, qd=d.qd, qdd=d.qdd, cur=cur, t=t))
    expected = bundle.contact.answer(est, q).values  # the answer's contact stage, on the whole run
    streamed = np.array([[np.nan if v is None else v for v in a["wrench"]] for a in answers])
    np.testing.assert_allclose(streamed, expected, rtol=1e-9, atol=1e-9)
    settle = [("warming_up" in a["flags"]) for a in answers]
    assert settle[0] and not settle[-1]
    assert FLAG_WARMING_UP  # the flag the first samples carry while the filter settles


@pytest.mark.parametrize("hello, detail", [
    ({"derive": True}, "derive: deriving qd/qdd causally needs the stream's rate_hz in the hello"),
    ({"derive": ["jerk"], "rate_hz": 100}, "derive: expected true or a list of qd, qdd"),
    ({"derive": ["qd"], "rate_hz": 100, "channels": ["q", "qd", "cur"]},
     "derive: qd is both sent and derived; leave it out of channels or derive"),
])
def test_bad_derive_requests_are_refused_by_name(heavy6_registry, hello, detail):
    app = create_app(Settings(registry=heavy6_registry, grpc_port=None), Registry(heavy6_registry))
    with TestClient(app) as c, c.websocket_connect("/v1/robots/heavy6/stream") as ws:
        ws.send_text(json.dumps({"type": "hello", "channels": ["q", "cur"], **hello}))
        msg = json.loads(ws.receive_text())
    assert msg["type"] == "error" and msg["detail"] == detail
