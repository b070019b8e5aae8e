"""A service on loopback for the load test and the tests: in a subprocess, optionally with an artificial delay.

`python -m clients.server --port 0 --registry DIR [--delay-ms D]` runs `wrench serve`'s app (one uvicorn worker,
the same uvicorn settings) on 127.0.0.1 and prints `PORT <n>` once it listens. `--delay-ms` wraps the app in
`DelayedApp`: every HTTP request waits D ms before it is handled and every WebSocket frame the service sends
leaves D ms after it was written, in order and without limiting throughput (a delay line, not a queue), so
a client's round trip grows by exactly D. That is a known delay to check a load test's figures against; the
service code is not touched.

`ServerProcess` starts and stops such a subprocess (bounded waits) and reads its CPU time from /proc.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

LOOPBACK = "127.0.0.1"


async def _sleep_until(due: float) -> None:
    """Sleep until time.monotonic() reaches `due`.

    Not the loop's clock: uvloop's is libuv's millisecond clock, up to 1 ms behind time.monotonic(), so a delay
    measured on it leaves up to 1 ms early and a client's round trip could come out below the delay. Timers of
    millisecond resolution may also fire a little early: hence the loop.
    """
    while True:
        wait = due - time.monotonic()
        if wait <= 0:
            return
        await asyncio.sleep(wait + 0.0002)


class DelayedApp:
    """ASGI wrapper adding a fixed delay to HTTP requests and to the WebSocket frames the app sends.

    control=True also answers `POST /_test/delay?ms=D`, which sets the delay of what comes next (connections
    already open keep theirs): one test service can then be slow for some tests only.
    """

    def __init__(self, app: Any, delay_s: float, control: bool = False):
        self.app = app
        self.delay_s = float(delay_s)
        self.control = control

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        if self.control and scope["type"] == "http" and scope.get("path") == "/_test/delay":
            await self._set_delay(scope, send)
            return
        if self.delay_s <= 0 or scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        if scope["type"] == "http":
            if not scope.get("path", "").startswith(("/healthz", "/readyz")):
                await _sleep_until(time.monotonic() + self.delay_s)
            await self.app(scope, receive, send)
            return
        line: asyncio.Queue[tuple[float, dict[str, Any]] | None] = asyncio.Queue()
        loop = asyncio.get_running_loop()

        async def pump() -> None:
            while True:
                item = await line.get()
                if item is None:
                    return
                due, msg = item
                await _sleep_until(due)
                await send(msg)

        async def delayed_send(msg: dict[str, Any]) -> None:
            if msg["type"] in ("websocket.send", "websocket.close"):
                await line.put((time.monotonic() + self.delay_s, msg))
            else:
                await send(msg)

        task = loop.create_task(pump())
        try:
            await self.app(scope, receive, delayed_send)
        finally:
            await line.put(None)
            with contextlib.suppress(Exception):
                await asyncio.wait_for(task, self.delay_s + 2.0)
            task.cancel()

    async def _set_delay(self, scope: dict[str, Any], send: Any) -> None:
        from urllib.parse import parse_qs

        query = parse_qs(scope.get("query_string", b"").decode())
        try:
            self.delay_s = max(0.0, float(query.get("ms", ["0"])[0]) / 1000.0)
            status, body = 200, f'{{"delay_ms": {self.delay_s * 1000:g}}}'.encode()
        except ValueError:
            status, body = 422, b'{"error": "invalid_field", "detail": "ms: expected a number"}'
        await send({"type": "http.response.start", "status": status,
                    "headers": [(b"content-type", b"application/json")]})
        await send({"type": "http.response.body", "body": body})


def build_app(registry: Path | None, delay_ms: float = 0.0, max_sessions: int | None = None,
              delay_control: bool = False) -> Any:
    from service.api.app import create_app
    from service.api.settings import Settings

    overrides: dict[str, Any] = {"grpc_port": None}
    if registry is not None:
        overrides["registry"] = registry
    if max_sessions is not None:
        overrides["max_sessions"] = max_sessions
    app = create_app(Settings(**overrides))
    return DelayedApp(app, delay_ms / 1000.0, delay_control) if delay_ms > 0 or delay_control else app


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--port", type=int, default=0)
    ap.add_argument("--registry", type=Path, default=None)
    ap.add_argument("--delay-ms", type=float, default=0.0)
    ap.add_argument("--max-sessions", type=int, default=None)
    ap.add_argument("--delay-control", action="store_true", help="answer POST /_test/delay?ms=D (tests)")
    args = ap.parse_args(argv)
    import socket

    import uvicorn

    from service.api.cli import UVICORN

    app = build_app(args.registry, args.delay_ms, args.max_sessions, args.delay_control)
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind((LOOPBACK, args.port))
    print(f"PORT {sock.getsockname()[1]}", flush=True)
    config = uvicorn.Config(app, **UVICORN, log_level="warning")
    server = uvicorn.Server(config)
    server.run(sockets=[sock])


def proc_cpu_s(pid: int) -> float:
    """utime + stime of a process (s), from /proc/<pid>/stat (no psutil)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class ServerProcess:
    """`python -m clients.server` in a subprocess on loopback; `url` once started; stop() ends it (bounded)."""

    def __init__(self, *, registry: Path | None = None, port: int = 0, delay_ms: float = 0.0,
                 max_sessions: int | None = None, startup_timeout_s: float = 60.0, env: dict[str, str] | None = None,
                 delay_control: bool = False):
        self.registry = registry
        self.port = port
        self.delay_ms = delay_ms
        self.max_sessions = max_sessions
        self.startup_timeout_s = startup_timeout_s
        self.env = env
        self.delay_control = delay_control
        self.proc: subprocess.Popen[str] | None = None
        self.url = ""

    def __enter__(self) -> ServerProcess:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def pid(self) -> int:
        assert self.proc is not None
        return self.proc.pid

    def start(self) -> str:
        """Launch and wait until it answers /readyz; returns its URL."""
        self.launch()
        return self.wait()

    def launch(self) -> None:
        """Start the subprocess without waiting (start several, then `wait` for each)."""
        cmd = [sys.executable, "-m", "clients.server", "--port", str(self.port)]
        if self.registry is not None:
            cmd += ["--registry", str(self.registry)]
        if self.delay_ms:
            cmd += ["--delay-ms", str(self.delay_ms)]
        if self.max_sessions is not None:
            cmd += ["--max-sessions", str(self.max_sessions)]
        if self.delay_control:
            cmd += ["--delay-control"]
        env = {**os.environ, **(self.env or {})}
        root = str(Path(__file__).resolve().parent.parent)
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        import tempfile

        self._log = tempfile.TemporaryFile(mode="w+")  # the server's stderr (never a pipe nobody reads)
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=self._log, text=True, env=env, cwd=root)

    def wait(self) -> str:
        """Wait for the subprocess's port line and /readyz (bounded by startup_timeout_s)."""
        import select

        assert self.proc is not None and self.proc.stdout is not None
        ready, _, _ = select.select([self.proc.stdout], [], [], self.startup_timeout_s)
        line = self.proc.stdout.readline() if ready else ""
        if not line.startswith("PORT "):
            err = self._stderr()
            self.stop()
            raise RuntimeError(f"the service subprocess did not start: {line!r} {err}")
        self.port = int(line.split()[1])
        self.url = f"http://{LOOPBACK}:{self.port}"
        self._wait_ready()
        return self.url

    def _stderr(self) -> str:
        log = getattr(self, "_log", None)
        if log is None:
            return ""
        log.seek(0)
        return str(log.read())[-2000:]

    def _wait_ready(self) -> None:
        import http.client

        deadline = time.monotonic() + self.startup_timeout_s
        while time.monotonic() < deadline:
            if self.proc is not None and self.proc.poll() is not None:
                raise RuntimeError(f"the service subprocess exited ({self.proc.returncode}): {self._stderr()}")
            conn = http.client.HTTPConnection(LOOPBACK, self.port, timeout=1.0)  # light: no TLS context to build
            try:
                conn.request("GET", "/readyz")
                if conn.getresponse().status in (200, 503):
                    return
            except OSError:
                pass
            finally:
                conn.close()
            time.sleep(0.05)
        self.stop()
        raise RuntimeError(f"the service subprocess did not answer /readyz within {self.startup_timeout_s:g} s")

    def set_delay(self, ms: float) -> None:
        """Set the artificial delay of what comes next (a server started with delay_control=True)."""
        import http.client

        conn = http.client.HTTPConnection(LOOPBACK, self.port, timeout=5.0)
        try:
            conn.request("POST", f"/_test/delay?ms={float(ms)}")
            if conn.getresponse().status != 200:
                raise RuntimeError("the server does not take delay controls (start it with delay_control=True)")
        finally:
            conn.close()

    def cpu_s(self) -> float:
        return proc_cpu_s(self.pid)

    def stop(self, timeout_s: float = 10.0) -> None:
        proc, self.proc = self.proc, None
        if proc is None or proc.poll() is not None:
            return
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
        finally:
            if proc.stdout is not None:
                proc.stdout.close()

    def kill(self) -> None:
        """End it abruptly (a crash, for the restart tests)."""
        proc, self.proc = self.proc, None
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait(5)
            if proc.stdout is not None:
                proc.stdout.close()


if __name__ == "__main__":  # pragma: no cover - subprocess entry
    main()
