"""Do large bundle uploads hold memory or the event loop? N concurrent uploads of M MB each (multipart and raw
tar), the server's peak RSS, and `/healthz` round trips meanwhile.

    .venv/bin/python benchmarks/bench_upload.py [--parallel 10] [--mb 60] [--form multipart|raw]

The server is `python -m service.api` (wrench serve's stack) in a subprocess, serving a copy of the shipped
registry in a temporary directory; the uploads come from curl processes. Each upload is M MB of random bytes in a
tar member, so the registry refuses it (422: not a bundle) after receiving, spooling and unpacking it: the part
of an upload that costs memory. Prints one JSON line: statuses, durations, idle and peak RSS (MiB; the
deployment's limit is 1536Mi), `/healthz` p50/p99/max (ms) during the uploads.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import shutil
import subprocess
import sys
import tarfile
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_stall import rss_mib  # noqa: E402
from bench_streaming import free_port, wait_ready  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TOKEN = "bench-upload-token"


def junk_tar(mb: float) -> bytes:
    payload = np.random.default_rng(0).bytes(int(mb * 1e6))
    out = io.BytesIO()
    with tarfile.open(fileobj=out, mode="w") as tar:
        info = tarfile.TarInfo("bundle/weights.bin")
        info.size = len(payload)
        tar.addfile(info, io.BytesIO(payload))
    return out.getvalue()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--parallel", type=int, default=10)
    ap.add_argument("--mb", type=float, default=60.0)
    ap.add_argument("--form", choices=("multipart", "raw"), default="multipart")
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="bench-upload-"))
    shutil.copytree(ROOT / "models", work / "models")
    body = work / "upload.tar"
    body.write_bytes(junk_tar(args.mb))
    port = free_port()
    env = dict(os.environ, WRENCH_GRPC_PORT="0", WRENCH_TOKEN=TOKEN, WRENCH_REGISTRY=str(work / "models"),
               WRENCH_MAX_UPLOAD_BYTES=str(int(args.mb * 1e6) + (1 << 20)))
    server = subprocess.Popen([sys.executable, "-m", "service.api", "--port", str(port), "--log-level", "warning"],
                              cwd=ROOT, env=env)
    url = f"http://127.0.0.1:{port}"
    try:
        wait_ready(f"{url}/readyz", server)
        rss_idle = rss_mib(server.pid)
        peak = [rss_idle]
        health_ms: list[float] = []
        stop = threading.Event()

        def watch() -> None:
            with httpx.Client() as c:
                while not stop.is_set():
                    peak[0] = max(peak[0], rss_mib(server.pid))
                    t0 = time.perf_counter()
                    c.get(f"{url}/healthz", timeout=30)
                    health_ms.append((time.perf_counter() - t0) * 1e3)
                    time.sleep(0.02)

        data = (["-F", f"bundle=@{body};type=application/x-tar"] if args.form == "multipart"
                else ["-H", "content-type: application/x-tar", "--data-binary", f"@{body}"])
        watcher = threading.Thread(target=watch, daemon=True)
        watcher.start()
        t0 = time.monotonic()
        uploads = [subprocess.Popen(["curl", "-s", "-o", "/dev/null", "-w", "%{http_code} %{time_total}", "-X", "PUT",
                                     "-H", f"Authorization: Bearer {TOKEN}", *data,
                                     f"{url}/v1/robots/iiwa7/models/big-{i}"], stdout=subprocess.PIPE, text=True)
                   for i in range(args.parallel)]
        results = [p.communicate(timeout=600)[0].split() for p in uploads]
        wall = time.monotonic() - t0
        stop.set()
        watcher.join(30)
        h = np.array(health_ms) if health_ms else np.array([np.nan])
        out = {"form": args.form, "parallel": args.parallel, "mb": args.mb,
               "statuses": sorted({r[0] for r in results if r}),
               "upload_s_median": float(np.median([float(r[1]) for r in results if len(r) == 2])),
               "wall_s": wall, "rss_idle_mib": rss_idle, "rss_peak_mib": peak[0],
               "healthz_ms_p50_p99_max": [float(np.percentile(h, 50)), float(np.percentile(h, 99)), float(h.max())],
               "loadavg_1m": os.getloadavg()[0]}
        print(json.dumps(out))
    finally:
        server.terminate()
        server.wait(30)
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
