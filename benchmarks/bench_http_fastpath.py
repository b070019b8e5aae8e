"""One-sample HTTP estimates: the raw ASGI fast path (service.api.fastpath) against FastAPI's route.

    .venv/bin/python benchmarks/bench_http_fastpath.py [--requests 2000] [--rounds 3]

Two service processes (`python -m service.api`), identical but for WRENCH_HTTP_FAST_PATH; one keep-alive client
(httpx, this process) posts one iiwa7 sample at a time, alternating between the two within each round: a good
sample on pfem-1 and a refused one (a joint missing: a 422, no estimate: the request's own cost). Each row: the
client's round trip p50 / p99 and the server process's CPU per request (from /proc), which the client's own
cost does not enter.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.bench_streaming import free_port, wait_ready  # noqa: E402
from clients.server import proc_cpu_s  # noqa: E402

Q = [0.3, 0.6, -0.4, -1.2, 0.5, 0.8, 0.1]
TAU = [1.0, -20.0, 2.0, 6.0, -5.0, 1.5, 0.2]
BODIES = {"sample": json.dumps({"q": Q, "tau": TAU, "version": "pfem-1"}).encode(),
          "refused": json.dumps({"q": Q[:6], "tau": TAU, "version": "pfem-1"}).encode()}


def measure(client: httpx.Client, url: str, body: bytes, n: int, pid: int) -> dict[str, float]:
    headers = {"content-type": "application/json"}
    for _ in range(50):  # warm: connection, bundle, caches
        client.post(url, content=body, headers=headers)
    rtt = []
    cpu0 = proc_cpu_s(pid)
    for _ in range(n):
        t0 = time.perf_counter()
        client.post(url, content=body, headers=headers)
        rtt.append(time.perf_counter() - t0)
    cpu1 = proc_cpu_s(pid)
    rtt.sort()
    return {"rtt_p50_us": rtt[n // 2] * 1e6, "rtt_p99_us": rtt[int(n * 0.99)] * 1e6,
            "server_cpu_us": (cpu1 - cpu0) / n * 1e6 if cpu0 is not None and cpu1 is not None else float("nan")}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--requests", type=int, default=2000)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    servers = {}
    try:
        for name, flag in (("FastAPI route", "0"), ("fast path", "1")):
            port = free_port()
            env = dict(os.environ, WRENCH_HTTP_FAST_PATH=flag)
            proc = subprocess.Popen([sys.executable, "-m", "service.api", "--port", str(port), "--grpc-port", "0",
                                     "--log-level", "warning"], cwd=ROOT, env=env, stdout=subprocess.DEVNULL)
            servers[name] = (proc, port)
        for proc, port in servers.values():
            wait_ready(f"http://127.0.0.1:{port}/readyz", proc)
        rows = []
        with httpx.Client(timeout=30) as client:
            for rnd in range(args.rounds):
                for what, body in BODIES.items():
                    for name, (proc, port) in servers.items():
                        r = measure(client, f"http://127.0.0.1:{port}/v1/robots/iiwa7/wrench", body,
                                    args.requests, proc.pid)
                        r.update(engine=name, request=what, round=rnd, loadavg_1m=os.getloadavg()[0])
                        rows.append(r)
                        print(json.dumps(r), flush=True)
    finally:
        for proc, _ in servers.values():
            proc.terminate()
        for proc, _ in servers.values():
            proc.wait(30)
    print("\n| round | request | engine | RTT p50 / p99 µs | server CPU µs/request | load |")
    print("|---:|---|---|---:|---:|---:|")
    for r in rows:
        print(f"| {r['round']} | {r['request']} | {r['engine']} | {r['rtt_p50_us']:,.0f} / {r['rtt_p99_us']:,.0f} | "
              f"{r['server_cpu_us']:.0f} | {r['loadavg_1m']:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
