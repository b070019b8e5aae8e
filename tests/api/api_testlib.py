"""Helpers of the API tests (a uniquely named module: every test folder has its own conftest.py)."""

from __future__ import annotations

import io
import shutil
import tarfile
from pathlib import Path

from service.bundles.write import provenance, write_bundle
from service.estimators.uncertainty import ConformalIntervals

TOKEN = "s3cret-token"
INTERVALS = ConformalIntervals(0.9, (2.0, 2.0, 3.0, 0.2, 0.2, 0.3), (1.0,) * 6)


def make_bundle(root: Path, robot: str, version: str, damping: float) -> Path:
    return write_bundle(root / robot / version, name=f"{robot} test {version}", version=version, robot=robot,
                        kind="jacobian", provenance=provenance("tests/api", "none", 0), gravity={"kind": "nominal"},
                        intervals=INTERVALS, settings={"damping": damping})


def bundle_tar(root: Path, robot: str, version: str, damping: float) -> bytes:
    """A tar of a freshly written bundle directory (what an upload sends)."""
    path = make_bundle(root, robot, version, damping)
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        tar.add(path, arcname=version)
    shutil.rmtree(path)
    return buf.getvalue()


def serve_in_thread(app, deadline_s: float = 120.0, **config):  # type: ignore[no-untyped-def]
    """Run `app` under uvicorn in a daemon thread on a free loopback port; return (server, thread, port).

    Returns once the server has bound its socket: an event set by uvicorn's startup, waited on (not a sleep);
    deadline_s only bounds a failure. Stop it with `server.should_exit = True; thread.join()`.
    """
    import threading
    import time

    import uvicorn

    from service.api.cli import UVICORN

    class _Server(uvicorn.Server):
        ready = threading.Event()

        async def startup(self, sockets=None):  # type: ignore[no-untyped-def]
            await super().startup(sockets=sockets)
            self.ready.set()

    options = {"host": "127.0.0.1", "port": 0, "log_level": "warning", **UVICORN, **config}
    server = _Server(uvicorn.Config(app, **options))
    server.ready = threading.Event()  # one per server
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + deadline_s
    while not server.ready.wait(timeout=1.0):
        assert thread.is_alive(), "the server thread ended without starting"
        assert time.monotonic() < deadline, f"the server did not start within {deadline_s:g} s"
    assert server.started, "the server stopped during its start-up"
    return server, thread, server.servers[0].sockets[0].getsockname()[1]
