"""The command line checks its arguments and output paths before any work: one line naming the fix, exit 2."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from service.cli import app

runner = CliRunner()
REPO = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize(("args", "fix"), [
    (["--n", "0"], "--n 0: use a positive number"),
    (["--n", "-1"], "--n -1: use a positive number"),
    (["--out", "{tmp}/missing/dir/x.parquet"], "does not exist; create it first"),
    (["--out", "{tmp}/bad.txt"], "use a .parquet or .csv file name"),
    (["--out", "{tmp}"], "use a .parquet or .csv file name"),
])
def test_sim_refuses_bad_arguments_before_simulating(tmp_path, args, fix):
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    if "--out" not in args:
        args += ["--out", str(tmp_path / "x.parquet")]
    result = runner.invoke(app, ["sim", "excitation", "--robot", "iiwa7", *args])
    assert result.exit_code == 2, result.output
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and fix in lines[0], result.output
    assert "Traceback" not in result.output
    assert not list(tmp_path.rglob("*.parquet"))


def _taken_port() -> tuple[socket.socket, int]:
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    sock.listen()
    return sock, sock.getsockname()[1]


@pytest.mark.parametrize("which", ["http", "grpc", "stream"])
def test_serve_on_a_taken_port_is_one_line_before_any_banner(which):
    sock, port = _taken_port()
    with socket.socket() as free:
        free.bind(("127.0.0.1", 0))
        other = free.getsockname()[1]
    http, grpc_port, stream_port = {"http": (port, 0, 0), "grpc": (other, port, 0), "stream": (other, 0, port)}[which]
    try:
        proc = subprocess.run([str(Path(sys.executable).parent / "wrench"), "serve", "--port", str(http),
                               "--grpc-port", str(grpc_port), "--stream-port", str(stream_port)],
                              capture_output=True, text=True, timeout=120, cwd=REPO)
    finally:
        sock.close()
    out = (proc.stdout + proc.stderr).strip()
    assert proc.returncode == 2, out
    assert "wrench service on" not in out and "Traceback" not in out and "startup" not in out.lower()
    lines = [line for line in out.splitlines() if line.strip()]
    assert len(lines) == 1 and f"127.0.0.1:{port}" in lines[0]
    assert {"http": "--port", "grpc": "--grpc-port", "stream": "--stream-port"}[which] in lines[0]


def test_serve_refuses_the_stream_port_on_the_http_port():
    proc = subprocess.run([str(Path(sys.executable).parent / "wrench"), "serve", "--port", "8123", "--grpc-port",
                           "0", "--stream-port", "8123"], capture_output=True, text=True, timeout=120, cwd=REPO)
    out = (proc.stdout + proc.stderr).strip()
    assert proc.returncode == 2 and "wrench service on" not in out, out
    assert out.splitlines() == ["--stream-port 8123 is also the HTTP port: give the lean stream a port of its own "
                                "(or 0 for none)"]


def test_serve_refuses_half_a_tls_pair(tmp_path):
    from service.api.cli import tls_options
    from service.api.settings import Settings

    with pytest.raises(typer.Exit):
        tls_options(Settings(tls_certfile=tmp_path / "cert.pem"))
    with pytest.raises(typer.Exit):
        tls_options(Settings(tls_certfile=tmp_path / "cert.pem", tls_keyfile=tmp_path / "key.pem"))
    (tmp_path / "cert.pem").write_text("x")
    (tmp_path / "key.pem").write_text("x")
    opts = tls_options(Settings(tls_certfile=tmp_path / "cert.pem", tls_keyfile=tmp_path / "key.pem"))
    assert opts == {"ssl_certfile": str(tmp_path / "cert.pem"), "ssl_keyfile": str(tmp_path / "key.pem")}
