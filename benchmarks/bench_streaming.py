"""Streaming at 1 kHz: the service (its HTTP port's stream and its lean stream port) beside a naive FastAPI handler
and a picows echo, driven by the compiled load generator (clients/loadgen/wsload, `make loadgen`), 1 and 8
sessions, the robot's default model and PFEM.

    .venv/bin/python benchmarks/bench_streaming.py [--seconds 5] [--rounds 2] [--picows-path DIR] [--batching]
        [--transport-only]

One service process (`python -m service.api --stream-port P`, WRENCH_NAIVE_STREAM=1 for the naive route: the
"service lean" rows are the same process's service.api.leanws port) and, when picows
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
#: The same sample with a joint missing: every one is refused (an error frame, no estimate), so its rows time the
#: transport, the decode and the checks alone ("refused sample" rows: wsload times error frames too).
REFUSED = '"q":[0.3,0.6,-0.4,-1.2,0.5,0.8],"tau":[1.0,-20.0,2.0,6.0,-5.0,1.5,0.2]'


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_ready(url: str, proc: subprocess.Popen[bytes], timeout_s: float = 300.0) -> None:
    """Until `url` (a server subprocess's /readyz) answers 200, polled since it is another process; or fail."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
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
        version: str = "-", sample: str = SAMPLE) -> dict[str, object]:
    env = dict(os.environ, WSLOAD_PATH=path)
    cpu0 = proc_cpu_s(pid)
    out = subprocess.run([str(WSLOAD), "127.0.0.1", str(port), "iiwa7", str(sessions), "1000", f"{seconds:g}",
                          sample, f"{deadline:g}", version], capture_output=True, text=True, env=env,
                         timeout=seconds + 120)
    cpu1 = proc_cpu_s(pid)
    if out.returncode != 0:
        raise SystemExit(f"wsload failed: {out.stderr}")
    r: dict[str, object] = json.loads(out.stdout)
    sent = int(r["sent"])  # type: ignore[call-overload]
    r["server_cpu_us_per_sample"] = (cpu1 - cpu0) / sent * 1e6 if sent and cpu0 is not None and cpu1 is not None \
        else None
    return r


def metric_sums(port: int, name: str) -> dict[str, float]:
    """`name`_sum and `name`_count of every label set, from the service's /metrics (by the line's labels)."""
    out: dict[str, float] = {}
    for line in httpx.get(f"http://127.0.0.1:{port}/metrics", timeout=10).text.splitlines():
        if line.startswith((f"{name}_sum", f"{name}_count")):
            key, value = line.rsplit(" ", 1)
            out[key] = float(value)
    return out


def batching(args: argparse.Namespace) -> int:
    """Cross-session batching window 0 against the default: 8 sessions x 1 kHz, in phase and staggered.

    Four service processes, identical but for the batching settings: no batching (WRENCH_BATCH_MODELS=none),
    window 0 (only samples of the same loop turn) and the default window, both batching every stateless model
    (WRENCH_BATCH_MODELS=stateless), and the defaults (the window for the models a measurement finds paying).
    "in phase": one wsload with 8 sessions (all 8 samples of a tick sent back to back); "staggered": 8 wsload
    processes of 1 session each, their timers started one after the other (independent phases, like separate
    controllers). Staggered rows' RTT is the median of the 8 p50s / the largest of the 8 p99s and maxima.
    """
    from service.api.settings import Settings

    default_us = Settings().batch_window_us
    configs = {(0.0, "none"): {"WRENCH_BATCH_WINDOW_US": "0", "WRENCH_BATCH_MODELS": "none"},
               (0.0, "stateless"): {"WRENCH_BATCH_WINDOW_US": "0", "WRENCH_BATCH_MODELS": "stateless"},
               (default_us, "stateless"): {"WRENCH_BATCH_MODELS": "stateless"}, (default_us, "measured"): {}}
    servers: dict[tuple[float, str], tuple[subprocess.Popen[bytes], int]] = {}
    rows: list[dict[str, object]] = []
    try:
        for key, extra in configs.items():
            port = free_port()
            env = dict(os.environ, WRENCH_GRPC_PORT="0", **extra)
            proc = subprocess.Popen([sys.executable, "-m", "service.api", "--port", str(port), "--log-level",
                                     "warning"], cwd=ROOT, env=env, stdout=subprocess.DEVNULL)
            servers[key] = (proc, port)
        for proc, port in servers.values():
            wait_ready(f"http://127.0.0.1:{port}/readyz", proc)
        for rnd in range(args.rounds):
            for version in ("pfem-1", "static-dnn-2", "static-dnn-1"):
                for mode in ("in phase", "staggered"):
                    for (window_us, models), (proc, port) in servers.items():
                        before = metric_sums(port, "wrench_batch_size") | metric_sums(port, "wrench_batch_wait_seconds")
                        if mode == "in phase":
                            r = run(port, "/v1/robots/iiwa7/stream", 8, args.seconds, proc.pid, -1.0, version)
                        else:
                            r = run_staggered(port, 8, args.seconds, proc.pid, version)
                        time.sleep(0.5)  # the sessions' close records the batcher's last counts
                        after = metric_sums(port, "wrench_batch_size") | metric_sums(port, "wrench_batch_wait_seconds")
                        delta = {k: after[k] - before.get(k, 0.0) for k in after}
                        size_n = sum(v for k, v in delta.items() if k.startswith("wrench_batch_size_count"))
                        size_s = sum(v for k, v in delta.items() if k.startswith("wrench_batch_size_sum"))
                        wait_n = sum(v for k, v in delta.items() if k.startswith("wrench_batch_wait_seconds_count"))
                        wait_s = sum(v for k, v in delta.items() if k.startswith("wrench_batch_wait_seconds_sum"))
                        r.update(engine=f"service, window {window_us:g} µs, {models}", model=version, mode=mode,
                                 round=rnd, window_us=window_us, models=models,
                                 mean_batch=size_s / size_n if size_n else None,
                                 mean_wait_us=wait_s / wait_n * 1e6 if wait_n else None,
                                 loadavg_1m=os.getloadavg()[0])
                        rows.append(r)
                        print(json.dumps(r), flush=True)
    finally:
        for proc, _ in servers.values():
            proc.terminate()
        for proc, _ in servers.values():
            proc.wait(30)
    out = ROOT / "runs" / "bench_streaming_batching.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"rows": rows}, indent=1))
    print("\n| window µs, models | model | clients | sent | answers | skipped | RTT p50 / p99 / max µs | age p99 µs "
          "| server CPU µs/sample | mean batch, wait µs | generator late p99 µs | load |")
    print("|---:|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        cpu = r["server_cpu_us_per_sample"]
        mb, mw = r["mean_batch"], r["mean_wait_us"]
        batch = "-" if mb is None else f"{float(mb):.2f}, {float(mw or 0):.0f}"  # type: ignore[arg-type]
        print(f"| {float(r['window_us']):g}, {r['models']} | {r['model']} | {r['mode']} | {r['sent']} | "  # type: ignore[arg-type]
              f"{r['answers']} | "
              f"{r['skipped']} | {float(r['rtt_p50_us']):,.0f} / {float(r['rtt_p99_us']):,.0f} / "  # type: ignore[arg-type]
              f"{float(r['rtt_max_us']):,.0f} | {float(r['age_p99_us']):,.0f} | "  # type: ignore[arg-type]
              f"{'-' if cpu is None else f'{float(cpu):.0f}'} | {batch} | "  # type: ignore[arg-type]
              f"{float(r['own_late_p99_us']):.0f} | {float(r['loadavg_1m']):.1f} |")  # type: ignore[arg-type]
    return 0


def run_staggered(port: int, sessions: int, seconds: float, pid: int, version: str) -> dict[str, object]:
    """`sessions` wsload processes of one session each (independent timer phases), their figures combined."""
    env = dict(os.environ, WSLOAD_PATH="/v1/robots/iiwa7/stream")
    cpu0 = proc_cpu_s(pid)
    procs = [subprocess.Popen([str(WSLOAD), "127.0.0.1", str(port), "iiwa7", "1", "1000", f"{seconds:g}", SAMPLE,
                               "-1", version], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
             for _ in range(sessions)]
    outs = [p.communicate(timeout=seconds + 120) for p in procs]
    cpu1 = proc_cpu_s(pid)
    if any(p.returncode for p in procs):
        raise SystemExit(f"wsload failed: {[e for _, e in outs]}")
    parts = [json.loads(o) for o, _ in outs]
    r: dict[str, object] = {k: sum(int(p[k]) for p in parts) for k in ("sent", "answers", "skipped", "errors")}
    r["sessions"] = sessions
    r["rtt_p50_us"] = sorted(float(p["rtt_p50_us"]) for p in parts)[sessions // 2]
    for k in ("rtt_p99_us", "rtt_max_us", "age_p99_us", "own_late_p99_us"):
        r[k] = max(float(p[k]) for p in parts)
    sent = int(r["sent"])  # type: ignore[call-overload]
    r["server_cpu_us_per_sample"] = (cpu1 - cpu0) / sent * 1e6 if sent else None
    return r


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--picows-path", default=None, help="a directory with picows and its dependencies")
    ap.add_argument("--batching", action="store_true",
                    help="only the cross-session batching rows: window 0 against the default, 8 sessions")
    ap.add_argument("--transport-only", action="store_true",
                    help="only the rows without an estimate: refused samples on both ports and the picows echo")
    args = ap.parse_args()
    if not WSLOAD.is_file():
        subprocess.run(["make", "-C", str(ROOT), "loadgen"], check=True)
    if args.batching:
        return batching(args)
    port = free_port()
    lean_port = free_port()
    env = dict(os.environ, WRENCH_GRPC_PORT="0", WRENCH_NAIVE_STREAM="1")
    server = subprocess.Popen([sys.executable, "-m", "service.api", "--port", str(port), "--stream-port",
                               str(lean_port), "--log-level", "warning"], cwd=ROOT, env=env, stdout=subprocess.DEVNULL)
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
                configs.append(("service lean", "/v1/robots/iiwa7/stream", lean_port, version, -1.0, sessions))
                configs.append(("naive FastAPI", "/v1/robots/iiwa7/stream-naive", port, version, -1.0, sessions))
            if echo is not None:
                configs.append(("picows echo", "/", echo_port, "-", -1.0, sessions))
            # the transport's own cost: refused samples (error frames, no estimate) on both ports
            configs.append(("service, refused sample", "/v1/robots/iiwa7/stream", port, default_version, -1.0,
                            sessions))
            configs.append(("service lean, refused sample", "/v1/robots/iiwa7/stream", lean_port, default_version,
                            -1.0, sessions))
        # the lossless protocol under the same load: what the deadline replaces
        configs.append(("service, deadline_s 0", "/v1/robots/iiwa7/stream", port, default_version, 0.0, 1))
        configs.append(("service lean, deadline_s 0", "/v1/robots/iiwa7/stream", lean_port, default_version, 0.0, 1))
        if args.transport_only:
            configs = [c for c in configs if c[0].endswith("refused sample") or c[0] == "picows echo"]
        for rnd in range(args.rounds):
            for name, path, p, version, deadline, sessions in configs:
                pid = echo.pid if p == echo_port and echo is not None else server.pid
                r = run(p, path, sessions, args.seconds, pid, deadline, version,
                        REFUSED if name.endswith("refused sample") else SAMPLE)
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
        answers = f"{r['answers']}" + (f" (+{r['errors']} error frames)" if r.get("errors") else "")
        print(f"| {r['engine']} | {r['model'] or '-'} | {r['sessions']} | {r['sent']} | {answers} | "
              f"{r['skipped']} | {float(r['rtt_p50_us']):,.0f} / {float(r['rtt_p99_us']):,.0f} / "  # type: ignore[arg-type]
              f"{float(r['rtt_max_us']):,.0f} | {'-' if age < 0 else f'{age:,.0f}'} | "  # type: ignore[arg-type]
              f"{'-' if cpu is None else f'{float(cpu):.0f}'} | {float(r['own_late_p99_us']):.0f}, "  # type: ignore[arg-type]
              f"{float(r['own_cpu_us_per_sample']):.1f} | {float(r['loadavg_1m']):.1f} |")  # type: ignore[arg-type]
    return 0


if __name__ == "__main__":
    sys.exit(main())
