"""docs/your-robot.md runs as written: every bash block, in order, in a scratch directory beside ../shared.

The `wrench serve` block is started in the background and waited for on /readyz; the blocks after it talk to it;
it is stopped at the end. The doc's results table must be what `wrench eval` prints. Skips without the hopper data.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

REPO = Path(__file__).resolve().parents[2]
DOC = REPO / "docs" / "your-robot.md"
SHARED = REPO.parent / "shared"
HOPPER = SHARED / "data" / "hopper_teststand"

pytestmark = pytest.mark.skipif(not HOPPER.is_dir(), reason="needs ../shared/data/hopper_teststand")


def blocks(kind: str) -> list[str]:
    return re.findall(rf"```{kind}\n(.*?)```", DOC.read_text(encoding="utf-8"), flags=re.S)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_ready(url: str, server: subprocess.Popen, log: Path, timeout_s: float = 180.0) -> None:
    """Poll /readyz until it answers 200; fail if the server exits first or the deadline passes."""
    deadline = time.monotonic() + timeout_s
    while True:
        if server.poll() is not None:
            tail = log.read_text(errors="replace")[-3000:]
            raise AssertionError(f"wrench serve exited with {server.returncode}:\n{tail}")
        try:
            if httpx.get(f"{url}/readyz", timeout=2.0).status_code == 200:
                return
        except httpx.TransportError:
            pass
        assert time.monotonic() < deadline, "wrench serve did not become ready"
        server_wait = min(0.2, max(deadline - time.monotonic(), 0.0))
        try:
            server.wait(timeout=server_wait)  # returns early only if the server died
        except subprocess.TimeoutExpired:
            pass


def test_the_walkthrough_runs_as_written(tmp_path):
    work = tmp_path / "main"
    work.mkdir()
    (tmp_path / "shared").symlink_to(SHARED, target_is_directory=True)
    shutil.copytree(REPO / "docs", work / "docs")
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env["PYTHONPATH"] = str(REPO)
    env["WRENCH_PORT"], env["WRENCH_GRPC_PORT"] = str(free_port()), str(free_port())
    env.pop("WRENCH_REGISTRY", None)
    url = f"http://127.0.0.1:{env['WRENCH_PORT']}"
    server = None
    outputs = []
    try:
        for block in blocks("bash"):
            if block.strip().startswith("wrench serve"):
                log = tmp_path / "serve.log"
                with open(log, "w") as sink:  # a file, not a pipe: a chatty server never blocks on it
                    server = subprocess.Popen(["bash", "-c", f"exec {block.strip()}"], cwd=work, env=env,
                                              stdout=sink, stderr=subprocess.STDOUT, start_new_session=True)
                wait_ready(url, server, log)
                continue
            r = subprocess.run(["bash", "-euo", "pipefail", "-c", block], cwd=work, env=env, capture_output=True,
                               text=True, timeout=240)  # a hung block fails here, inside the test's own limit
            assert r.returncode == 0, f"block failed:\n{block}\nstdout:\n{r.stdout}\nstderr:\n{r.stderr}"
            outputs.append(r.stdout)
    finally:
        if server is not None and server.poll() is None:
            os.killpg(server.pid, signal.SIGINT)
            try:
                server.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(server.pid, signal.SIGKILL)
                server.wait()
    assert server is not None, "the doc starts no server"
    by_start = dict(zip([b.strip().split()[0] + " " + b.strip().split()[1] for b in blocks("bash")
                         if not b.strip().startswith("wrench serve")], outputs, strict=True))
    answer = json.loads(by_start["curl -s"])
    assert answer["robot"] == "teststand" and answer["components"] == ["f_x", "f_y", "f_z"]
    assert answer["force_base"][1] is None and answer["force_base"][2] is not None
    assert "sample 199 [" in by_start["python -"]
    eval_out = outputs[-1]
    table = [line.rstrip() for line in blocks("text")[0].strip().splitlines()]
    printed = [line.rstrip() for line in eval_out.splitlines()]
    for line in table:
        assert line in printed, f"the doc's table line is not what wrench eval prints: {line!r}"
    for path in ("hopper/teststand.yaml", "hopper/hop.parquet", "my-models/teststand/pfem-1/manifest.json",
                 "hopper/estimate.parquet", "hopper/eval.png"):
        assert (work / path).is_file(), path
