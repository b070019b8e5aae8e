"""Each reproduction of the hardening report, now a 4xx, an error frame or a refusal (in-process app)."""

from __future__ import annotations

import json
import logging
from types import SimpleNamespace

import msgpack
import numpy as np
import pytest
from api_testlib import TOKEN
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from service.api.app import create_app
from service.api.codec import ParseLimits, _json_depth, configure_parsing, loads_json, loads_msgpack
from service.api.errors import NestingTooDeep, StringTooLong, TooManyKeys
from service.api.validate import NonFiniteResult, check_estimate, is_loopback, token_transport
from service.bundles.registry import Registry

URL = "/v1/robots/iiwa7/wrench"
STREAM = "/v1/robots/iiwa7/stream"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
Q = [0.3, 0.6, -0.4, -1.2, 0.5, 0.8, 0.1]
TAU = [1.0, -20.0, 2.0, 6.0, -5.0, 1.5, 0.2]
DEEP = "[" * 100_000


@pytest.fixture(autouse=True)
def _default_parse_limits():
    yield
    configure_parsing(ParseLimits())


def no_traceback(caplog) -> None:
    assert not [r for r in caplog.records if r.exc_info or "Traceback" in r.getMessage()], caplog.text


def hello(ws, **kw):
    ws.send_text(json.dumps({"type": "hello", "rate_hz": 100, "deadline_s": 0, **kw}))
    info = json.loads(ws.receive_text())
    assert info["type"] == "session", info
    return info


# --- parsing bounded -----------------------------------------------------------------------------------------------
def test_deeply_nested_body_is_400_without_traceback(client, caplog):
    caplog.set_level(logging.INFO)
    for body in (DEEP, DEEP + "]" * 100_000, '{"q": ' + "[" * 5000 + "1" + "]" * 5000 + "}", "[" * 20 + "NaN"):
        r = client.post(URL, content=body, headers={"content-type": "application/json"})
        assert r.status_code == 400, r.text
        assert r.json()["error"] in ("nesting_too_deep", "invalid_json"), r.text
    no_traceback(caplog)


def test_nesting_is_refused_within_the_depth_the_settings_allow():
    configure_parsing(ParseLimits(max_depth=4))
    assert loads_json(b'{"q": [[1, 2]]}') == {"q": [[1, 2]]}
    with pytest.raises(NestingTooDeep):
        loads_json(b'{"q": [[[[1]]]]}')
    with pytest.raises(NestingTooDeep):
        loads_json(b'{"q": [[[[NaN]]]]}')  # the Python fallback path: measured before it parses
    with pytest.raises(NestingTooDeep):
        loads_msgpack(msgpack.packb({"a": [[[[1]]]]}))
    assert _json_depth(b'{"a": [[1], [2]], "b": {}}') == 3


def test_strings_and_keys_are_capped():
    configure_parsing(ParseLimits(max_string_chars=32, max_keys=16))
    with pytest.raises(StringTooLong):
        loads_json(json.dumps({"version": "v" * 33}))
    with pytest.raises(StringTooLong):
        loads_json(json.dumps({"k" * 40: 1}))
    with pytest.raises(TooManyKeys):
        loads_json(json.dumps({f"k{i}": 1 for i in range(17)}))
    with pytest.raises(Exception, match="within the limits"):
        loads_msgpack(msgpack.packb({"version": "v" * 1000}))


def test_caps_are_settings_with_documented_defaults():
    from service.api.settings import Settings

    fields = Settings.model_fields
    for name, default in (("max_json_depth", 16), ("max_string_chars", 256), ("max_keys", 64),
                          ("max_msgpack_items", 2_000_000), ("max_frame_bytes", 1 << 20)):
        assert fields[name].default == default and fields[name].description


def test_websocket_deep_hello_closes_4400_and_a_deep_frame_gets_an_error_frame(client, caplog):
    caplog.set_level(logging.INFO)
    with client.websocket_connect(STREAM) as ws:
        ws.send_text(DEEP)
        err = json.loads(ws.receive_text())
        assert err["error"] == "nesting_too_deep"
        with pytest.raises(WebSocketDisconnect) as exc:
            ws.receive_text()
        assert exc.value.code == 4400
    with client.websocket_connect(STREAM) as ws:
        hello(ws)
        ws.send_text(DEEP)
        err = json.loads(ws.receive_text())
        assert err["type"] == "error" and err["error"] == "nesting_too_deep"
        ws.send_text(json.dumps({"seq": 2, "q": Q, "tau": TAU}))
        assert json.loads(ws.receive_text())["type"] == "answer"  # the session lives on
    no_traceback(caplog)


def test_errors_echo_a_short_escaped_prefix(client):
    big_key = "x" * 200 + "\x00\n"
    for body in ({"q": Q, "tau": TAU, big_key[:60] + "\x01": 1}, {"q": Q, "tau": TAU, big_key: 1}):
        r = client.post(URL, content=msgpack.packb(body), headers={"content-type": "application/msgpack"})
        assert r.status_code == 422 and len(r.text) < 600, r.text
        assert "\x01" not in r.json()["detail"] and "\x00" not in r.json()["detail"]
    r = client.post("/v1/robots/" + "r" * 60_000 + "/wrench", json={"q": Q, "tau": TAU})
    assert r.status_code in (404, 422) and len(r.text) < 800, len(r.text)
    with client.websocket_connect(STREAM) as ws:
        hello(ws)
        ws.send_text(json.dumps({"seq": 1, "q": Q, "tau": TAU, "k" * 200: 1}))
        err = json.loads(ws.receive_text())
        assert err["type"] == "error" and len(err["detail"]) < 600, err


# --- non-finite answers --------------------------------------------------------------------------------------------
@pytest.mark.parametrize(("field", "value", "channel"), [
    ("tau", [1e308] * 7, "tau"), ("q", [1e300] + Q[1:], "q"), ("load_mass", 1e300, "load_mass"),
    ("fap", [0.0, 0.0, 1e300], "fap"), ("load_com", [1e300, 0.0, 0.0], "load_com")])
def test_huge_inputs_are_422_naming_the_channel(client, field, value, channel):
    r = client.post(URL, json={"q": Q, "tau": TAU, field: value})
    assert r.status_code == 422, r.text
    assert r.json()["error"] == "value_out_of_range" and r.json()["detail"].startswith(channel)


def test_stream_huge_input_is_an_error_frame_and_the_session_lives(client):
    with client.websocket_connect(STREAM) as ws:
        hello(ws, channels=["q", "tau", "fap"])
        ws.send_text(json.dumps({"seq": 1, "q": Q, "tau": [1e308] * 7, "fap": [0, 0, 0.1]}))
        err = json.loads(ws.receive_text())
        assert err["type"] == "error" and err["seq"] == 1 and err["error"] == "value_out_of_range"
        ws.send_text(json.dumps({"seq": 2, "q": Q, "tau": TAU, "fap": [0, 0, 1e300]}))
        err = json.loads(ws.receive_text())
        assert err["error"] == "value_out_of_range" and err["detail"].startswith("fap[2]")
        ws.send_text(json.dumps({"seq": 3, "q": Q, "tau": TAU, "fap": [0, 0, 0.1]}))
        ans = json.loads(ws.receive_text())
        assert ans["type"] == "answer" and all(v is not None for v in ans["wrench"])


def _est(wrench, sigma=None, tau_ext=None):
    return SimpleNamespace(wrench=np.asarray(wrench, float), sigma=sigma, tau_ext=tau_ext, n_samples=len(wrench))


def test_check_estimate_refuses_an_overflowed_solve():
    check_estimate(_est([[1.0] * 6]))
    with pytest.raises(NonFiniteResult, match=r"^wrench of the estimate is not finite \(first at sample 1\)"):
        check_estimate(_est([[1.0] * 6, [np.inf] + [0.0] * 5]))
    with pytest.raises(NonFiniteResult, match=r"^tau_ext of the estimate is not finite:"):
        check_estimate(_est([[1.0] * 6], tau_ext=np.array([[np.nan] * 7])), single=True)


def test_contact_nan_is_legitimate_only_where_unobservable():
    spec = SimpleNamespace(field_name="force_base")
    observable = np.array([[True, True, False]])
    ok = SimpleNamespace(spec=spec, values=np.array([[1.0, 2.0, np.nan]]), observable=observable,
                         noise_gain=np.array([[0.1, 0.1, np.nan]]), sigma=None)
    check_estimate(_est([[1.0] * 6]), ok)
    bad = SimpleNamespace(spec=spec, values=np.array([[np.nan, 2.0, np.nan]]), observable=observable,
                          noise_gain=np.array([[0.1, 0.1, np.nan]]), sigma=None)
    with pytest.raises(NonFiniteResult, match="^force_base of the estimate"):
        check_estimate(_est([[1.0] * 6]), bad)


def test_overflow_in_the_solve_is_422_not_a_null_wrench(client, monkeypatch):
    """An estimator that overflows on in-bounds inputs: the service answers 422 non_finite_result, never 200."""
    bundle = client.app.state.wrench.registry.get("iiwa7")
    real = bundle.estimator.estimate

    def overflowing(inputs):
        est = real(inputs)
        est.wrench[...] = np.inf
        return est

    monkeypatch.setattr(bundle.estimator, "estimate", overflowing)
    r = client.post(URL, json={"q": Q, "tau": TAU})
    assert r.status_code == 422 and r.json()["error"] == "non_finite_result", r.text
    assert r.json()["detail"].startswith("wrench")  # wrench, or wrench_flange where a contact model answers
    with client.websocket_connect(STREAM) as ws:
        hello(ws)
        ws.send_text(json.dumps({"seq": 7, "q": Q, "tau": TAU}))
        err = json.loads(ws.receive_text())
        assert err["type"] == "error" and err["seq"] == 7 and err["error"] == "non_finite_result"
        monkeypatch.setattr(bundle.estimator, "estimate", real)
        ws.send_text(json.dumps({"seq": 8, "q": Q, "tau": TAU}))
        assert json.loads(ws.receive_text())["type"] == "answer"


# --- status codes --------------------------------------------------------------------------------------------------
def test_invalid_version_name_is_422_everywhere(client):
    r = client.post(URL, json={"q": Q, "tau": TAU, "version": "../iiwa14/pfem-1"})
    assert r.status_code == 422 and r.json()["error"] == "invalid_name", r.text
    with client.websocket_connect(STREAM) as ws:
        ws.send_text(json.dumps({"type": "hello", "version": "../iiwa14/pfem-1"}))
        assert json.loads(ws.receive_text())["error"] == "invalid_name"
        with pytest.raises(WebSocketDisconnect) as exc:
            ws.receive_text()
        assert exc.value.code == 4422
    r = client.post("/v1/robots/iiwa7/models/..%2Fx/activate", headers=AUTH)
    assert r.status_code in (404, 422), r.text


def test_rollback_and_activate_of_an_unknown_robot_are_404_and_make_no_directory(client, registry_dir):
    before = sorted(p.name for p in registry_dir.iterdir())
    assert client.post("/v1/robots/ghost/rollback", headers=AUTH).status_code == 404
    assert client.post("/v1/robots/ghost/models/pfem-1/activate", headers=AUTH).status_code == 404
    r = client.put("/v1/robots/ghost/models/v-1", content=b"not a tar", headers=AUTH)
    assert r.status_code == 422, r.text
    assert sorted(p.name for p in registry_dir.iterdir() if p.name != ".lock") == before
    assert not (registry_dir / "ghost").exists()


# --- registry hygiene ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("names", [["a", "a/b"], ["a/b", "a"], ["n" * 300], ["d/" + "n" * 200 + "/x"]])
def test_multipart_names_that_cannot_be_written_are_4xx(client, registry_dir, names):
    files = [("files", (name, b"{}", "application/octet-stream")) for name in names]
    r = client.put("/v1/robots/iiwa7/models/mp-1", files=files, headers=AUTH)
    assert 400 <= r.status_code < 500, r.text
    assert r.json()["error"] == "upload_refused"
    assert not (registry_dir / "iiwa7" / "mp-1").exists()
    assert not list((registry_dir / "iiwa7").glob(".upload-*")), "staging left behind"


def test_staging_and_lone_locks_are_cleaned_at_start_up(registry_dir):
    stale = registry_dir / "iiwa7" / ".upload-pfem-9-deadbeef"
    (stale / "sub").mkdir(parents=True)
    (stale / "sub" / "net.onnx").write_bytes(b"0" * 1000)
    top = registry_dir / ".upload-ghost-v-1-0badf00d"
    top.mkdir()
    lone = registry_dir / "ghost2"
    lone.mkdir()
    (lone / ".lock").write_bytes(b"")
    Registry(registry_dir, None)  # a read-only service cleans nothing
    assert stale.exists()
    Registry(registry_dir, TOKEN)
    assert not stale.exists() and not top.exists() and not lone.exists()
    assert (registry_dir / "iiwa7" / "pfem-1").is_dir()  # the versions are untouched


def test_a_live_writers_staging_is_kept(registry_dir):
    import fcntl

    stale = registry_dir / "iiwa7" / ".upload-pfem-9-cafecafe"
    stale.mkdir()
    with open(registry_dir / "iiwa7" / ".lock", "a+b") as fh:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX)  # another process writing right now
        Registry(registry_dir, TOKEN)
        assert stale.exists()
        fcntl.flock(fh.fileno(), fcntl.LOCK_UN)


# --- transport security --------------------------------------------------------------------------------------------
def test_websocket_origin_allow_list(settings, registry):
    with TestClient(create_app(settings, registry)) as c:
        with c.websocket_connect(STREAM) as ws:  # no Origin: a controller, a script
            hello(ws)
        with c.websocket_connect(STREAM, headers={"origin": "http://testserver"}) as ws:  # same origin
            hello(ws)
        with pytest.raises(WebSocketDisconnect) as exc, c.websocket_connect(
                STREAM, headers={"origin": "https://evil.example"}) as ws:
            ws.receive_text()
        assert exc.value.code == 1008
    allowed = settings.model_copy(update={"allowed_origins": ["https://dash.example.com"]})
    with TestClient(create_app(allowed, registry)) as c:
        with c.websocket_connect(STREAM, headers={"origin": "https://dash.example.com"}) as ws:
            hello(ws)
        with pytest.raises(WebSocketDisconnect), c.websocket_connect(
                STREAM, headers={"origin": "https://dash.example.com.evil.example"}) as ws:
            ws.receive_text()


def test_token_refused_over_plaintext_from_another_machine(settings, registry):
    with TestClient(create_app(settings, registry), client=("10.1.2.3", 5000)) as c:
        r = c.post("/v1/robots/iiwa7/rollback", headers=AUTH)
        assert r.status_code == 403 and r.json()["error"] == "token_over_plaintext", r.text
        assert c.post(URL, json={"q": Q, "tau": TAU}).status_code == 200  # reads need no token
    with TestClient(create_app(settings, registry), client=("10.1.2.3", 5000), base_url="https://testserver") as c:
        assert c.post("/v1/robots/iiwa7/rollback", headers=AUTH).status_code != 403
    allowed = settings.model_copy(update={"allow_plaintext_token": True})
    with TestClient(create_app(allowed, registry), client=("10.1.2.3", 5000)) as c:
        assert c.post("/v1/robots/iiwa7/rollback", headers=AUTH).status_code != 403


def test_loopback_rule():
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("127.9.9.9")
    assert not is_loopback("10.0.0.1") and not is_loopback("2001:db8::1") and not is_loopback("example.com")
    s = SimpleNamespace(allow_plaintext_token=False)
    token_transport(s, "https", "10.0.0.1")
    with pytest.raises(Exception, match="plaintext"):
        token_transport(s, "http", "10.0.0.1")
