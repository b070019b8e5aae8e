"""Optional TLS from settings: HTTP/WebSocket (uvicorn ssl options), the lean stream port and gRPC (server
credentials) on one pair."""

from __future__ import annotations

import shutil
import ssl
import subprocess

import grpc
import httpx
import pytest
from api_testlib import TOKEN, serve_in_thread

from service.api.app import create_app
from service.api.cli import tls_options
from service.api.proto import wrench_pb2 as pb
from service.api.proto import wrench_pb2_grpc as pb_grpc
from service.api.settings import Settings
from service.bundles.registry import Registry

Q = [0.3, 0.6, -0.4, -1.2, 0.5, 0.8, 0.1]
TAU = [1.0, -20.0, 2.0, 6.0, -5.0, 1.5, 0.2]
pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl command")


@pytest.fixture
def cert_pair(tmp_path):
    cert, key = tmp_path / "cert.pem", tmp_path / "key.pem"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", str(key), "-out",
                    str(cert), "-days", "1", "-subj", "/CN=localhost", "-addext",
                    "subjectAltName=DNS:localhost,IP:127.0.0.1"], check=True, capture_output=True, timeout=120)
    return cert, key


def test_https_wss_and_grpc_tls_serve_with_one_pair(registry_dir, cert_pair):
    cert, key = cert_pair
    settings = Settings(registry=registry_dir, token=TOKEN, grpc_port=0, stream_port=0, tls_certfile=cert,
                        tls_keyfile=key)
    app = create_app(settings, Registry(registry_dir, TOKEN))
    server, thread, port = serve_in_thread(app, **tls_options(settings))
    try:
        ctx = ssl.create_default_context(cafile=str(cert))
        r = httpx.post(f"https://127.0.0.1:{port}/v1/robots/iiwa7/wrench", json={"q": Q, "tau": TAU}, verify=ctx)
        assert r.status_code == 200 and len(r.json()["wrench"]) == 6
        with pytest.raises(httpx.HTTPError):  # plaintext to a TLS port gets nothing
            httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=5)
        from websockets.sync.client import connect

        for stream_port in (port, app.state.wrench.stream_port):  # the HTTP port's stream, the lean port's
            with connect(f"wss://127.0.0.1:{stream_port}/v1/robots/iiwa7/stream", ssl=ctx) as ws:
                ws.send('{"type": "hello", "rate_hz": 100, "deadline_s": 0}')
                assert '"session"' in ws.recv(timeout=60)
        with pytest.raises(Exception):  # noqa: B017, PT011 - plaintext to the lean TLS port: no handshake
            connect(f"ws://127.0.0.1:{app.state.wrench.stream_port}/v1/robots/iiwa7/stream", open_timeout=30)
        creds = grpc.ssl_channel_credentials(root_certificates=cert.read_bytes())
        with grpc.secure_channel(f"127.0.0.1:{app.state.wrench.grpc_port}", creds) as channel:
            resp = pb_grpc.WrenchStub(channel).Estimate(pb.EstimateRequest(robot="iiwa7", q=Q, tau=TAU), timeout=60)
        assert len(resp.wrench) == 6
    finally:
        server.should_exit = True
        thread.join(10)
