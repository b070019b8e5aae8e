"""Streaming at 1 kHz: the service beside a naive FastAPI handler and a picows echo, driven by the compiled
load generator (clients/loadgen/wsload, `make loadgen`), 1 and 8 sessions, the robot's default model and PFEM.

    .venv/bin/python benchmarks/bench_streaming.py [--seconds 5] [--rounds 2] [--picows-path DIR]

One service process (`python -m service.api`, WRENCH_NAIVE_STREAM=1 for the naive route) and, when picows
imports (from --picows-path or the interpreter's own packages), one picows echo process (benchmarks/
picows_echo.py). Configurations alternate within each round (the shared machine's load drifts). Each row: the
generator's round trips (p50/p99/max), the answers' own age (service clock, deadline sessions), samples the
service skipped, the server process's CPU per sample sent, and the generator's own tick lateness and CPU, so a
slow generator can be told from a slow server. Prints a markdown table and writes runs/bench_streaming.json.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from clients.server import proc_cpu_s  # noqa: E402

WSLOAD = ROOT / "clients" / "loadgen" / "wsload"
SAMPLE = '"q":[0.3,0.6,-0.4,-1.2,0.5,0.8,0.1],"tau":[1.0,-20.0,2.0,6.0,-5.0,1.5,0.2]'


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_ready(url: str, proc: subprocess.Popen[bytes]) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < 300:
        if proc.poll() is not None:
            raise SystemExit(f"the process {proc.args} ended")
        try:
            if httpx.get(url, timeout=5).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    raise SystemExit(f"{url} not ready")


def wait_port(port: int, proc: subprocess.Popen[bytes]) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < 60:
        if proc.poll() is not None:
            raise SystemExit("the picows echo ended")
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.1)
    raise SystemExit("the picows echo did not listen")


def run(port: int, path: str, sessions: int, seconds: float, pid: int, deadline: float = -1.0,
        version: str = "-") -> dict[str, object]:
    env = dict(os.environ, WSLOAD_PATH=path)
    cpu0 = proc_cpu_s(pid)
    out = subprocess.run([str(WSLOAD), "127.0.0.1", str(port), "iiwa7", str(sessions), "1000", f"{seconds:g}",
                          SAMPLE, f"{deadline:g}", version], capture_output=True, text=True, env=env,
                         timeout=seconds + 120)
    cpu1 = proc_cpu_s(pid)
    if out.returncode != 0:
        raise SystemExit(f"wsload failed: {out.stderr}")
    r: dict[str, object] = json.loads(out.stdout)
    sent = int(r["sent"])  # type: ignore[call-overload]
    r["server_cpu_us_per_sample"] = (cpu1 - cpu0) / sent * 1e6 if sent and cpu0 is not None and cpu1 is not None \
        else None
    return r


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--picows-path", default=None, help="a directory with picows and its dependencies")
    args = ap.parse_args()
    if not WSLOAD.is_file():
        subprocess.run(["make", "-C", str(ROOT), "loadgen"], check=True)
    port = free_port()
    env = dict(os.environ, WRENCH_GRPC_PORT="0", WRENCH_NAIVE_STREAM="1")
    server = subprocess.Popen([sys.executable, "-m", "service.api", "--port", str(port), "--log-level", "warning"],
                              cwd=ROOT, env=env, stdout=subprocess.DEVNULL)
    echo = None
    echo_port = free_port()
    penv = dict(os.environ)
    if args.picows_path:
        penv["PYTHONPATH"] = args.picows_path
    has_picows = subprocess.run([sys.executable, "-c", "import picows"], env=penv, capture_output=True).returncode == 0
    rows: list[dict[str, object]] = []
    try:
        wait_ready(f"http://127.0.0.1:{port}/readyz", server)
        default = httpx.get(f"http://127.0.0.1:{port}/v1/robots", timeout=10).json()
        default_version = next(r["version"] for r in default["robots"] if r["id"] == "iiwa7")
        if has_picows:
            echo = subprocess.Popen([sys.executable, str(ROOT / "benchmarks" / "picows_echo.py"), str(echo_port)],
                                    env=penv, stdout=subprocess.DEVNULL)
            wait_port(echo_port, echo)
        configs: list[tuple[str, str, int, str, float, int]] = []
        for sessions in (1, 8):
            for version in (default_version, "pfem-1"):
                configs.append(("service", "/v1/robots/iiwa7/stream", port, version, -1.0, sessions))
                configs.append(("naive FastAPI", "/v1/robots/iiwa7/stream-naive", port, version, -1.0, sessions))
            if echo is not None:
                configs.append(("picows echo", "/", echo_port, "-", -1.0, sessions))
        # the lossless protocol under the same load: what the deadline replaces
        configs.append(("service, deadline_s 0", "/v1/robots/iiwa7/stream", port, default_version, 0.0, 1))
        for rnd in range(args.rounds):
            for name, path, p, version, deadline, sessions in configs:
                pid = echo.pid if p == echo_port and echo is not None else server.pid
                r = run(p, path, sessions, args.seconds, pid, deadline, version)
                r.update(engine=name, model=version if version != "-" else "", round=rnd,
                         loadavg_1m=os.getloadavg()[0])
                rows.append(r)
                print(json.dumps(r), flush=True)
    finally:
        server.terminate()
        if echo is not None:
            echo.terminate()
        server.wait(30)
    out = ROOT / "runs" / "bench_streaming.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"picows": has_picows, "rows": rows}, indent=1))
    print("\n| engine | model | sessions | sent | answers | skipped | RTT p50 / p99 / max µs | age p99 µs "
          "| server CPU µs/sample | generator late p99 µs, CPU µs/sample | load |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        cpu = r["server_cpu_us_per_sample"]
        age = float(r["age_p99_us"])  # type: ignore[arg-type]
        print(f"| {r['engine']} | {r['model'] or '-'} | {r['sessions']} | {r['sent']} | {r['answers']} | "
              f"{r['skipped']} | {float(r['rtt_p50_us']):,.0f} / {float(r['rtt_p99_us']):,.0f} / "  # type: ignore[arg-type]
              f"{float(r['rtt_max_us']):,.0f} | {'-' if age < 0 else f'{age:,.0f}'} | "  # type: ignore[arg-type]
              f"{'-' if cpu is None else f'{float(cpu):.0f}'} | {float(r['own_late_p99_us']):.0f}, "  # type: ignore[arg-type]
              f"{float(r['own_cpu_us_per_sample']):.1f} | {float(r['loadavg_1m']):.1f} |")  # type: ignore[arg-type]
    return 0


if __name__ == "__main__":
    sys.exit(main())
