"""HTTP API: answers equal the estimator's own numbers, bad input gets the exact error, routes and metrics exist."""

from __future__ import annotations

import json

import numpy as np
import pytest
from api_testlib import TOKEN
from fastapi.testclient import TestClient

from service.api.app import create_app
from service.estimators.base import JointInputs
from service.robots import get_robot

URL = "/v1/robots/iiwa7/wrench"
Q = [0.3, 0.6, -0.4, -1.2, 0.5, 0.8, 0.1]
TAU = [1.0, -20.0, 2.0, 6.0, -5.0, 1.5, 0.2]


def direct(registry, robot="iiwa7", version=None, **kw):
    b = registry.get(robot, version)
    return b.estimator.estimate(JointInputs.build(b.robot, **kw))


def test_single_sample_equals_estimator(client, registry):
    r = client.post(URL, json={"q": Q, "tau": TAU})
    assert r.status_code == 200, r.text
    body = r.json()
    est = direct(registry, q=Q, tau=TAU)
    assert body["robot"] == "iiwa7" and body["version"] == "pfem-1" and body["kind"] == "jacobian"
    assert body["frame"] == "flange" and body["n_samples"] == 1
    assert np.array_equal(np.array(body["wrench"]), est.wrench[0])  # identical, not close
    assert np.array_equal(np.array(body["sigma"]), est.sigma[0])
    assert np.array_equal(np.array(body["singular_values"]), est.singular_values[0])
    s = est.singular_values[0]
    assert body["condition_number"] == pytest.approx(s[0] / s[-1], rel=1e-15)
    assert body["flags"] == est.flag_names(0)
    assert isinstance(body["weak_directions"], list)


@pytest.mark.parametrize("chunk", [2048, 7])
def test_batch_equals_estimator(registry, settings, iiwa_samples, chunk):
    settings = settings.model_copy(update={"batch_chunk": chunk})
    q, tau = iiwa_samples["q"], iiwa_samples["tau"]
    g = np.tile([0.3, -0.2, -9.7], (len(q), 1))
    with TestClient(create_app(settings, registry)) as c:
        r = c.post(URL, json={"q": q.tolist(), "tau": tau.tolist(), "g": g.tolist(), "load_mass": 1.5,
                              "load_com": [0.0, 0.01, 0.05]})
    assert r.status_code == 200, r.text
    body = r.json()
    est = direct(registry, q=q, tau=tau, gravity=g, load_mass=1.5, load_com=[0.0, 0.01, 0.05])
    assert body["n_samples"] == len(q)
    assert np.array_equal(np.array(body["wrench"]), est.wrench)
    assert np.array_equal(np.array(body["sigma"]), est.sigma)
    assert body["flags"] == [est.flag_names(i) for i in range(len(q))]


def test_explicit_version_and_msgpack(client, registry):
    import msgpack

    payload = msgpack.packb({"q": Q, "tau": TAU, "version": "dls-1"})
    r = client.post(URL, content=payload, headers={"content-type": "application/msgpack",
                                                    "accept": "application/msgpack"})
    assert r.status_code == 200, r.text
    body = msgpack.unpackb(r.content)
    assert body["version"] == "dls-1"
    assert "stale_model" in body["flags"]  # not the active version
    assert np.array_equal(np.array(body["wrench"]), direct(registry, version="dls-1", q=Q, tau=TAU).wrench[0])


def test_motor_currents_become_torques(client, registry):
    ur5 = get_robot("ur5")
    q = [0.1, -1.2, 1.3, -0.5, 1.1, 0.2]
    cur = [0.5, -1.0, 0.8, 0.1, -0.2, 0.05]
    r = client.post("/v1/robots/ur5/wrench", json={"q": q, "cur": cur})
    assert r.status_code == 200, r.text
    tau = np.array(cur) * ur5.sensing.current_to_torque
    assert np.array_equal(np.array(r.json()["wrench"]), direct(registry, "ur5", q=q, tau=tau[None]).wrench[0])


def test_joint_outside_limits_is_flagged_by_default(client):
    q = list(Q)
    q[3] = 3.5  # A4 of the iiwa7 stops at ±2.0944 rad
    r = client.post(URL, json={"q": q, "tau": TAU})
    assert r.status_code == 200
    assert "joint_limit" in r.json()["flags"]


def test_joint_outside_limits_refused_when_configured(settings, registry):
    settings = settings.model_copy(update={"joint_limit_policy": "refuse"})
    q = list(Q)
    q[3] = 3.5
    with TestClient(create_app(settings, registry)) as c:
        r = c.post(URL, json={"q": q, "tau": TAU})
    assert r.status_code == 422
    assert r.json() == {"error": "joint_out_of_limits", "detail": (
        "q: joint A4 (index 3) is 3.5, outside its limits [-2.0944, 2.0944]; the service "
        "refuses out-of-limit samples (joint_limit_policy=refuse)")}


NAN_BODY = '{"q": [NaN, 0.6, -0.4, -1.2, 0.5, 0.8, 0.1], "tau": [1, 2, 3, 4, 5, 6, 7]}'
INF_BATCH = json.dumps({"q": [Q, Q], "tau": [TAU, [1, 2, 3, float("inf"), 5, 6, 7]]})  # writes Infinity


@pytest.mark.parametrize(("body", "status", "error", "detail"), [
    ({"q": Q[:6], "tau": TAU}, 422, "joint_count_mismatch",
     "q: expected 7 joint values, got 6; check the robot id and joint order"),
    ({"q": Q, "tau": TAU + [1.0]}, 422, "joint_count_mismatch",
     "tau: expected 7 joint values, got 8; check the robot id and joint order"),
    (NAN_BODY, 422, "non_finite_input",
     "q contains NaN or Inf; drop or repair those samples before estimating"),
    (INF_BATCH, 422, "non_finite_input",
     "tau contains NaN or Inf (first at sample 1); drop or repair those samples before estimating"),
    (json.dumps({"q": Q, "tau": TAU, "g": [0, 0, float("-inf")]}), 422, "non_finite_input",
     "g contains NaN or Inf; drop or repair those samples before estimating"),
    ({"q": Q, "tau": TAU, "g": [0, -9.81]}, 422, "shape_error", "g: expected shape [3] or [N, 3], got (2,)"),
    ({"q": [Q, Q], "tau": [TAU]}, 422, "shape_error", "tau: expected shape [2, 7] (as many samples as q), got (1, 7)"),
    ({"tau": TAU}, 422, "invalid_field", "q: required: joint positions [n] or [N, n]"),
    ({"q": Q}, 422, "invalid_field",
     "tau: required: joint torques tau (or motor currents cur, or the F/T reading ft) [n] or [N, n]"),
    ({"q": ["a"] * 7, "tau": TAU}, 422, "invalid_field", "q: expected numbers (no strings, nulls or booleans)"),
    ({"q": [Q, Q[:3]], "tau": TAU}, 422, "invalid_field", "q: rows of different lengths"),
    ({"q": Q, "tau": TAU, "load_mass": -1}, 422, "invalid_field", "load_mass: must be >= 0"),
    ({"q": Q, "tau": TAU, "gravity": [0, 0, -9.81]}, 422, "invalid_field",
     "gravity: unknown field; known: contact, cur, fap, ft, g, load_com, load_mass, q, qd, qdd, t, tau, tendon_pos, "
     "tendon_tension, version"),
    ([1, 2, 3], 422, "invalid_field", "body: expected an object with q, tau or cur, ...; got list"),
    ("{not json", 400, "invalid_json", (
        "body is not valid JSON: Expecting property name enclosed in double quotes: line 1 column 2 (char 1)")),
    ({"q": Q, "tau": TAU, "version": "nope-9"}, 404, "bundle_not_found",
     "robot 'iiwa7' has no model version 'nope-9'; versions: dls-1, pfem-1 (omit the version for the active one)"),
])
def test_bad_input_exact_errors(client, body, status, error, detail):
    r = (client.post(URL, content=body, headers={"content-type": "application/json"}) if isinstance(body, str)
         else client.post(URL, json=body))
    assert r.status_code == status, r.text
    assert r.json() == {"error": error, "detail": detail}


def test_unknown_robot(client):
    r = client.post("/v1/robots/nope/wrench", json={"q": Q, "tau": TAU})
    assert r.status_code == 404
    assert r.json() == {"error": "bundle_not_found", "detail": (
        "no model bundles for robot 'nope' in the registry; robots with bundles: iiwa7, ur5 (check the robot id "
        "or the --registry / WRENCH_REGISTRY directory)")}


def test_oversize_body(settings, registry):
    settings = settings.model_copy(update={"max_body_bytes": 1000})
    with TestClient(create_app(settings, registry)) as c:
        r = c.post(URL, json={"q": [Q] * 20, "tau": [TAU] * 20})
        assert r.status_code == 413
        assert r.json() == {"error": "body_too_large",
                            "detail": "request body larger than 1000 bytes; send a smaller batch or split it"}
        assert c.post(URL, json={"q": Q, "tau": TAU}).status_code == 200  # the process survives


def test_unexpected_error_is_500_without_traceback(client, registry, monkeypatch):
    b = registry.get("iiwa7")

    def boom(inputs):
        raise RuntimeError("secret internals /etc/passwd")

    monkeypatch.setattr(b.estimator, "estimate", boom)
    r = client.post(URL, json={"q": Q, "tau": TAU})
    assert r.status_code == 500
    assert r.json() == {"error": "internal", "detail": "internal error; it is logged on the server"}
    assert "secret" not in r.text and "Traceback" not in r.text
    monkeypatch.undo()
    assert client.post(URL, json={"q": Q, "tau": TAU}).status_code == 200


def test_unknown_route_and_method_use_the_error_shape(client):
    r = client.get("/v1/nothing")
    assert r.status_code == 404 and r.json() == {"error": "not_found", "detail": "Not Found"}
    r = client.get(URL)
    assert r.status_code == 405 and r.json()["error"] == "method_not_allowed"


def test_robots_and_models(client):
    robots = client.get("/v1/robots").json()["robots"]
    assert [r["id"] for r in robots] == ["iiwa7", "ur5"]
    assert robots[0]["version"] == "pfem-1" and robots[0]["dof"] == 7 and robots[0]["kind"] == "jacobian"
    models = client.get("/v1/robots/iiwa7/models").json()
    assert [(v["version"], v["active"], v["valid"]) for v in models["versions"]] == [
        ("dls-1", False, True), ("pfem-1", True, True)]
    assert client.get("/v1/robots/nope/models").status_code == 404


def test_health_ready_docs(client):
    assert client.get("/healthz").json() == {"status": "ok"}
    r = client.get("/readyz")
    assert r.status_code == 200 and r.json()["ready"] is True
    assert set(r.json()["robots"]) == {"iiwa7", "ur5"}
    assert client.get("/docs").status_code == 200
    spec = client.get("/openapi.json").json()
    assert "/v1/robots/{robot}/wrench" in spec["paths"]


def test_not_ready_when_a_bundle_fails(settings, registry, monkeypatch):
    app = create_app(settings, registry)
    with TestClient(app) as c:
        b = registry.get("ur5")
        monkeypatch.setattr(b.estimator, "estimate", lambda inputs: (_ for _ in ()).throw(RuntimeError("x")))
        app.state.wrench.check_ready()
        r = c.get("/readyz")
        assert r.status_code == 503
        assert r.json()["robots"]["ur5"] == {"ok": False, "problem": "RuntimeError: x"}
        assert r.json()["robots"]["iiwa7"]["ok"] is True


def test_metrics_names(client):
    client.post(URL, json={"q": Q, "tau": TAU})
    client.post(URL, json={"q": Q[:3], "tau": TAU})
    with client.websocket_connect("/v1/robots/iiwa7/stream") as ws:
        ws.send_text(json.dumps({"type": "hello", "rate_hz": 1000}))
        ws.receive_text()
        ws.send_text(json.dumps({"seq": 1, "q": Q, "tau": TAU}))
        ws.receive_text()
    text = client.get("/metrics").text
    for name in ("wrench_request_seconds_bucket", "wrench_stage_seconds_bucket", "wrench_stream_sample_seconds",
                 "wrench_active_sessions", "wrench_samples_in_total", "wrench_samples_out_total",
                 "wrench_samples_dropped_total", "wrench_deadline_misses_total", "wrench_errors_total",
                 "wrench_bundle_loads_total", "wrench_bundle_reloads_total", "wrench_bundle_load_failures_total",
                 "process_cpu_seconds_total"):
        assert name in text, name
    assert 'wrench_stage_seconds_count{kind="jacobian",robot="iiwa7",stage="parse"}' in text
    assert 'wrench_errors_total{reason="joint_count_mismatch"} 1.0' in text
    assert 'wrench_samples_in_total{kind="jacobian",robot="iiwa7"} 1.0' in text
    assert 'wrench_deadline_misses_total{kind="jacobian",rate="1000",robot="iiwa7"}' in text


def test_estimator_reported_stages_reach_the_stage_histogram(client, registry):
    b = registry.get("iiwa7")
    b.estimator.last_stage_seconds = {"dynamics": 2e-5, "network": 3e-5, "bogus": 1.0}
    try:
        client.post(URL, json={"q": Q, "tau": TAU})
        with client.websocket_connect("/v1/robots/iiwa7/stream") as ws:
            ws.send_text(json.dumps({"type": "hello"}))
            ws.receive_text()
            ws.send_text(json.dumps({"seq": 1, "q": Q, "tau": TAU}))
            ws.receive_text()
    finally:
        del b.estimator.last_stage_seconds
    text = client.get("/metrics").text
    assert 'wrench_stage_seconds_count{kind="jacobian",robot="iiwa7",stage="dynamics"} 2.0' in text
    assert 'wrench_stage_seconds_count{kind="jacobian",robot="iiwa7",stage="network"} 2.0' in text
    assert "bogus" not in text


def test_rate_classes():
    from service.api.metrics import rate_class

    assert [rate_class(r) for r in (None, 0, 1000.0, 990, 1100, 500, 333)] == [
        "none", "none", "1000", "1000", "other", "500", "other"]


def test_torch_is_never_imported_by_serving():
    import subprocess
    import sys

    code = ("import sys; import service.api.app, service.api.grpc_server, service.api.cli, service.cli; "
            "from service.bundles.registry import Registry; "
            "assert 'torch' not in sys.modules, 'torch imported'; print('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


def test_cli_module_is_light():
    import subprocess
    import sys

    code = ("import sys; import service.api.cli as c; assert callable(c.serve); "
            "heavy = [m for m in ('fastapi', 'uvicorn', 'grpc', 'pinocchio') if m in sys.modules]; print(heavy)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == "[]", out.stdout + out.stderr


def test_serve_is_registered_as_wrench_serve():
    from typer.testing import CliRunner

    from service.cli import app

    result = CliRunner().invoke(app, ["serve", "--help"])
    assert result.exit_code == 0
    for opt in ("--host", "--port", "--grpc-port", "--registry"):
        assert opt in result.output
    _ = TOKEN
