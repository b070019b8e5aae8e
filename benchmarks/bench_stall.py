"""Does a large batch request stall the streams? A 1 kHz WebSocket session's round trips, idle and while 8
concurrent ~8 MB JSON batch requests arrive, and the server's peak RSS.

    .venv/bin/python benchmarks/bench_stall.py [--seconds 3] [--parallel 8] [--robot iiwa7]

The server is `python -m service.api` (wrench serve's stack) in a subprocess; the stream client paces its samples
at 1 kHz (lock-step: send, read the answer, wait for the next tick) in this process, the batch requests come from
curl processes. Prints one JSON line: idle and loaded p50/p99 round trip (µs), their ratio, answers and skipped frames,
the batch requests' statuses and durations, and the server's peak RSS with its batch workers (MiB; the
deployment's limit is 1536Mi).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.bench_streaming import free_port, wait_ready  # noqa: E402


def rss_mib(pid: int) -> float:
    """Resident memory of a process and its descendants (the batch workers), MiB: what a container limit sees."""
    total = 0.0
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                total += int(line.split()[1]) / 1024
        children = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    except OSError:  # the process ended meanwhile
        return total
    return total + sum(rss_mib(int(c)) for c in children)


def batch_body(dof: int, target_bytes: int) -> bytes:
    """A JSON estimate request of about target_bytes: q and tau rows of plausible values (3 decimals)."""
    rng = np.random.default_rng(0)
    n = max(1, target_bytes // (dof * 2 * 8))
    q = np.round(rng.uniform(-1.0, 1.0, (n, dof)), 3)
    tau = np.round(rng.uniform(-5.0, 5.0, (n, dof)), 3)
    body = json.dumps({"q": q.tolist(), "tau": tau.tolist()}).encode()
    while len(body) > target_bytes:  # stay under the server's body limit
        n = int(n * target_bytes / len(body) * 0.99)
        body = json.dumps({"q": q[:n].tolist(), "tau": tau[:n].tolist()}).encode()
    return body


def stream(url: str, robot: str, seconds: float, q: list[float], tau: list[float]) -> dict[str, object]:
    from websockets.sync.client import connect

    rtts: list[float] = []
    skipped = 0
    with connect(f"{url}/v1/robots/{robot}/stream", max_size=None) as ws:
        ws.send(json.dumps({"type": "hello", "rate_hz": 1000}))
        json.loads(ws.recv(timeout=30))
        period = 1e-3
        t_next = time.perf_counter()
        end = t_next + seconds
        i = 0
        while t_next < end:
            ahead = t_next - time.perf_counter() - 3e-4
            if ahead > 0:
                time.sleep(ahead)  # sleep most of the period (the server needs the cores), spin the rest
            while time.perf_counter() < t_next:
                pass
            t0 = time.perf_counter()
            ws.send(json.dumps({"seq": i, "q": q, "tau": tau}))
            frame = json.loads(ws.recv(timeout=30))
            rtts.append(time.perf_counter() - t0)
            skipped += frame.get("type") == "skipped"
            i += 1
            t_next += period
            t_next = max(t_next, time.perf_counter() - period)  # a late tick is not made up in a burst
    a = np.array(rtts) * 1e6
    return {"n": len(rtts), "p50_us": float(np.percentile(a, 50)), "p99_us": float(np.percentile(a, 99)),
            "max_us": float(a.max()), "skipped_frames": skipped}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--parallel", type=int, default=8)
    ap.add_argument("--mb", type=float, default=7.9)
    ap.add_argument("--robot", default="iiwa7")
    args = ap.parse_args()
    port = free_port()
    env = dict(os.environ, WRENCH_GRPC_PORT="0")
    server = subprocess.Popen([sys.executable, "-m", "service.api", "--port", str(port), "--log-level", "warning"],
                              cwd=ROOT, env=env)
    url = f"http://127.0.0.1:{port}"
    try:
        wait_ready(f"{url}/readyz", server)
        info = httpx.get(f"{url}/v1/robots", timeout=10).json()
        dof = next(r["dof"] for r in info["robots"] if r["id"] == args.robot)
        q = [0.3, 0.6, -0.4, -1.2, 0.5, 0.8, 0.1][:dof] + [0.1] * max(0, dof - 7)
        tau = [1.0, -20.0, 2.0, 6.0, -5.0, 1.5, 0.2][:dof] + [0.0] * max(0, dof - 7)
        body = batch_body(dof, int(args.mb * 1e6))
        rss_idle = rss_mib(server.pid)
        idle = stream(url.replace("http", "ws"), args.robot, args.seconds, q, tau)

        peak = [rss_idle]
        stop = threading.Event()
        results: list[tuple[int, float]] = []

        def watch() -> None:
            while not stop.is_set():
                peak[0] = max(peak[0], rss_mib(server.pid))
                time.sleep(0.02)

        # The batch requests come from curl processes: in this process their GIL work would delay the stream
        # client's own reads and be counted as the server's stall.
        body_file = Path(tempfile.mkdtemp()) / "batch.json"
        body_file.write_bytes(body)
        script = (f"while :; do curl -s -o /dev/null -w '%{{http_code}} %{{time_total}}\\n' -X POST "
                  f"-H 'content-type: application/json' --data-binary @{body_file} "
                  f"{url}/v1/robots/{args.robot}/wrench; done")
        posters = [subprocess.Popen(["bash", "-c", script], stdout=subprocess.PIPE, text=True)
                   for _ in range(args.parallel)]

        threads = [threading.Thread(target=watch, daemon=True)]
        for t in threads:
            t.start()
        time.sleep(0.5)  # let the uploads start before the loaded phase is measured
        loaded = stream(url.replace("http", "ws"), args.robot, args.seconds, q, tau)
        stop.set()
        threads[0].join(10)
        for p in posters:  # the requests under way are cut off: their durations are not counted
            p.terminate()
        for p in posters:
            out_text, _ = p.communicate(timeout=60)
            for line in out_text.splitlines():
                code, _, seconds = line.partition(" ")
                if code.isdigit() and seconds:
                    results.append((int(code), float(seconds)))
        load = os.getloadavg()[0]
        out = {"robot": args.robot, "body_mb": len(body) / 1e6, "parallel": args.parallel, "idle": idle,
               "loaded": loaded, "p99_ratio": loaded["p99_us"] / idle["p99_us"],
               "batch_status": sorted({s for s, _ in results}), "batches": len(results),
               "batch_s_median": float(np.median([d for _, d in results])) if results else None,
               "rss_idle_mib": rss_idle, "rss_peak_mib": peak[0], "loadavg_1m": load}
        print(json.dumps(out))
    finally:
        server.terminate()
        server.wait(30)
    return 0


if __name__ == "__main__":
    sys.exit(main())
