"""The raw ASGI estimate path (service.api.fastpath) against FastAPI's route: the same status, headers and bytes.

Over one registry: the reference app with `http_fast_path` off (every request through FastAPI), the app with the
fast path (large requests fall through to the route, their body replayed), and the middleware alone in front of
an app that answers nothing (so an answer there can only have come from the middleware). Requests are driven as raw ASGI
messages so that headers (a non-integer Content-Length, none at all) and body chunks are exactly what is sent.
"""

from __future__ import annotations

import asyncio
import json

import msgpack
import pytest
from api_testlib import TOKEN
from test_hardening_transports import TABLE

from service.api.app import create_app
from service.api.fastpath import EstimateFastPath
from service.bundles.registry import Registry

Q = [0.3, 0.6, -0.4, -1.2, 0.5, 0.8, 0.1]
TAU = [1.0, -20.0, 2.0, 6.0, -5.0, 1.5, 0.2]
LIMITS = {"large_body_bytes": 2048, "large_batch_samples": 4, "batch_process": False, "max_body_bytes": 64 << 10}


def call(app, path: str, chunks: list[bytes], headers: list[tuple[bytes, bytes]], method: str = "POST"):
    """One HTTP request as ASGI messages: (status, headers, body bytes) of the answer."""
    async def run():
        msgs = [{"type": "http.request", "body": c, "more_body": i < len(chunks) - 1} for i, c in enumerate(chunks)]
        out = []
        never = asyncio.get_running_loop().create_future()

        async def receive():
            if msgs:
                return msgs.pop(0)
            await never  # the client stays connected

        async def send(message):
            out.append(message)

        scope = {"type": "http", "asgi": {"version": "3.0"}, "http_version": "1.1", "method": method,
                 "scheme": "http", "path": path, "raw_path": path.encode(), "query_string": b"", "root_path": "",
                 "headers": headers, "client": ("127.0.0.1", 50000), "server": ("127.0.0.1", 8000)}
        await app(scope, receive, send)
        start = next(m for m in out if m["type"] == "http.response.start")
        return start["status"], list(start["headers"]), b"".join(m.get("body", b"") for m in out[1:])

    return asyncio.run(run())


def json_request(obj, accept: str | None = None, chunked: bool = False):
    body = json.dumps(obj).encode()
    headers = [(b"content-type", b"application/json")]
    if accept:
        headers.append((b"accept", accept.encode()))
    if chunked:  # no Content-Length: the body arrives in pieces
        return [body[:7], body[7:20], body[20:]], headers
    return [body], [*headers, (b"content-length", str(len(body)).encode())]


@pytest.fixture
def apps(settings, registry_dir):
    def app(**update):
        return create_app(settings.model_copy(update={**LIMITS, **update}), Registry(registry_dir, TOKEN))

    ref, fast = app(http_fast_path=False), app()
    return ref, fast, EstimateFastPath(nothing, app().state.wrench)


async def nothing(scope, receive, send):
    """The app behind the bare middleware: a request that reaches it gets 599."""
    await send({"type": "http.response.start", "status": 599, "headers": []})
    await send({"type": "http.response.body", "body": b""})


def small_requests():
    """(id, path, chunks, headers): answers, errors of every kind the route makes, JSON and MessagePack."""
    path = "/v1/robots/iiwa7/wrench"
    rows = [("one-sample", path, *json_request({"q": Q, "tau": TAU})),
            ("one-sample-chunked", path, *json_request({"q": Q, "tau": TAU}, chunked=True)),
            ("msgpack-out", path, *json_request({"q": Q, "tau": TAU}, accept="application/msgpack")),
            ("batch-of-3", path, *json_request({"q": [Q] * 3, "tau": [TAU, TAU[::-1], TAU]})),
            ("pinned-version", path, *json_request({"q": Q, "tau": TAU, "version": "dls-1"})),
            ("unknown-version", path, *json_request({"q": Q, "tau": TAU, "version": "nope-9"})),
            ("unknown-robot", "/v1/robots/nosuch/wrench", *json_request({"q": Q, "tau": TAU})),
            ("ur5-joint-count", "/v1/robots/ur5/wrench", *json_request({"q": Q, "tau": TAU})),
            ("not-an-object", path, *json_request([1, 2, 3])),
            ("unknown-field", path, *json_request({"q": Q, "tau": TAU, "qq": 1})),
            ("invalid-json", path, [b"{\"q\": [1,"], [(b"content-type", b"application/json")]),
            ("empty-body", path, [b""], [(b"content-type", b"application/json")]),
            ("content-length-not-integer", path, [b"{}"], [(b"content-length", b"twelve")]),
            ("content-length-too-large", path, [b"{}"], [(b"content-length", str(1 << 20).encode())]),
            ("body-too-large-streamed", path, [b" " * 40000, b" " * 40000], [])]
    body = msgpack.packb({"q": Q, "tau": TAU})
    rows.append(("msgpack-in", path, [body], [(b"content-type", b"application/msgpack")]))
    rows.append(("msgpack-in-out", path, [body], [(b"content-type", b"application/msgpack"),
                                                   (b"accept", b"application/msgpack")]))
    rows.append(("msgpack-garbage", path, [b"\xc1\x00"], [(b"content-type", b"application/msgpack")]))
    for name, sample, _, _ in TABLE:  # the cross-transport table of bad samples (NaN/Infinity as JSON tokens)
        rows.append((f"table-{name}", path, [json.dumps(sample).encode()], [(b"content-type", b"application/json")]))
    return rows


SMALL = small_requests()


@pytest.mark.parametrize(("name", "path", "chunks", "headers"), SMALL, ids=[r[0] for r in SMALL])
def test_small_request_is_answered_by_the_fast_path_exactly_as_by_the_route(apps, name, path, chunks, headers):
    ref, fast, fast_only = apps
    expected = call(ref, path, chunks, headers)
    assert call(fast_only, path, chunks, headers) == expected  # answered by the middleware alone
    assert call(fast, path, chunks, headers) == expected
    status, _, body = expected
    if name.startswith("table-"):
        reason = next(r for n, _, r, _ in TABLE if f"table-{n}" == name)
        assert status >= 400 and json.loads(body)["error"] == reason


def test_errors_count_alike(apps):
    ref, fast, _ = apps
    for _, path, chunks, headers in SMALL:
        call(ref, path, chunks, headers)
        call(fast, path, chunks, headers)

    def counts(app):
        m = app.state.wrench.metrics.errors
        return {s.labels["reason"]: s.value for f in m.collect() for s in f.samples if s.name.endswith("_total")}

    assert counts(fast) == counts(ref) and sum(counts(ref).values()) >= len(TABLE)


def test_large_request_falls_through_to_the_route_with_its_body(apps):
    """Above large_body_bytes / large_batch_samples the route's worker path answers, from the replayed body."""
    ref, fast, fast_only = apps
    big = {"q": [Q] * 30, "tau": [TAU] * 30}  # > 2048 bytes
    rows = {"q": [Q] * 6, "tau": [TAU] * 6}  # < 2048 bytes, > 4 samples
    for obj in (big, rows):
        chunks, headers = json_request(obj)
        expected = call(ref, "/v1/robots/iiwa7/wrench", chunks, headers)
        assert expected[0] == 200 and len(json.loads(expected[2])["wrench"]) == len(obj["q"])
        assert call(fast, "/v1/robots/iiwa7/wrench", chunks, headers) == expected
        assert call(fast_only, "/v1/robots/iiwa7/wrench", chunks, headers)[0] == 599  # not the middleware's


def test_other_requests_pass_through(apps):
    ref, fast, fast_only = apps
    for method, path in (("GET", "/v1/robots/iiwa7/wrench"), ("POST", "/v1/robots/iiwa7/wrench/"),
                         ("POST", "/v1/robots/a/b/wrench"), ("POST", "/v1/robots//wrench"), ("GET", "/healthz"),
                         ("POST", "/v1/robots/iiwa7/models")):
        assert call(fast, path, [b""], [], method) == call(ref, path, [b""], [], method)
        assert call(fast_only, path, [b""], [], method)[0] == 599
