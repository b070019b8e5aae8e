"""Service latency and throughput on loopback (issue 5, item 10), clients in other processes.

    python benchmarks/bench_service.py [--robot iiwa7] [--version V] [--seconds 5] [--no-write]

Measures, in one run on this machine:
- in-process: one estimator step on a 1-sample JointInputs, and the whole streaming per-sample path (decode,
  checks, estimator step, tare filter, encode) - median and p99; batch throughput of `estimate` on one core;
- HTTP: one-sample POST /v1/robots/{robot}/wrench round trips on a keep-alive connection (median, p99);
- WebSocket (this service's fast path) and gRPC streams: 1 session at 1 kHz and 8 concurrent sessions at 1 kHz
  each; per-sample round trip median / p99 / p99.9, drops, deadline misses (answer later than the 1 ms period)
  and the server's CPU time per streamed sample (from /proc of the server process);
- the naive baseline (a FastAPI WebSocket handler validating every message with pydantic, JointInputs.build,
  model_dump_json: /stream-naive) in the same run, and the ratios.
The server is `wrench serve`'s stack (uvicorn, one worker, uvloop, httptools, websockets-sansio) in a
subprocess; each client is another subprocess.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_streaming import free_port, wait_ready  # noqa: E402

RATE = 1000.0


# --- helpers ------------------------------------------------------------------------------------------------------
def proc_cpu(pid: int) -> float:
    """utime + stime of a process, s."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def stats_us(lat_s: list[float] | np.ndarray) -> dict[str, float]:
    a = np.asarray(lat_s, dtype=float) * 1e6
    if a.size == 0:
        return {"n": 0, "median": float("nan"), "p99": float("nan"), "p999": float("nan"), "max": float("nan")}
    return {"n": int(a.size), "median": float(np.median(a)), "p99": float(np.percentile(a, 99)),
            "p999": float(np.percentile(a, 99.9)), "max": float(a.max())}


def samples(robot: Any, n: int, seed: int = 3) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    q = robot.random_configurations(n, rng, margin=0.1)
    tau = rng.normal(scale=2.0, size=q.shape)
    return q, tau


def ensure_registry(robot_id: str, registry: str | None) -> tuple[Path, Path | None]:
    """The registry to serve: --registry, WRENCH_REGISTRY or models/; a temporary PFEM one when that is empty."""
    from service.bundles.registry import Registry, registry_root

    root = registry_root(registry)
    if root.is_dir():
        try:
            if robot_id in Registry(root).robots():
                return root, None
        except Exception:  # an unusable registry: fall back below
            pass
    tmp = Path(tempfile.mkdtemp(prefix="wrench-bench-registry-"))
    from service.bundles.write import provenance, write_bundle

    write_bundle(tmp / robot_id / "pfem-1", name=f"{robot_id} PFEM (benchmark)", version="pfem-1", robot=robot_id,
                 kind="jacobian", provenance=provenance("benchmarks/bench_service.py", "none", 0),
                 gravity={"kind": "nominal"}, settings={"damping": 0.0})
    return tmp, tmp


# --- server -------------------------------------------------------------------------------------------------------
def run_server(args: argparse.Namespace) -> None:
    import uvicorn

    from service.api.app import create_app
    from service.api.settings import Settings

    settings = Settings(registry=Path(args.registry), naive_stream=True, grpc_port=args.grpc_port,
                        grpc_host="127.0.0.1", max_sessions=64)
    app = create_app(settings)
    from service.api.cli import UVICORN

    uvicorn.run(app, host="127.0.0.1", port=args.port, workers=1, **UVICORN, log_level="warning",  # type: ignore[arg-type]
                access_log=False)


# --- clients ------------------------------------------------------------------------------------------------------
def sample_texts(robot_id: str, n: int = 200) -> list[tuple[list[float], list[float]]]:
    from service.robots import get_robot

    q, tau = samples(get_robot(robot_id), n)
    return list(zip(q.tolist(), tau.tolist(), strict=True))


async def ws_session(url: str, version: str | None, data: list[tuple[list[float], list[float]]], seconds: float,
                     rate: float, phase: float, out: dict[str, Any]) -> None:
    import orjson
    from websockets.asyncio.client import connect

    n = int(seconds * rate)
    sent = np.zeros(n)
    recv = np.full(n, np.nan)
    async with connect(url, compression=None, max_queue=None, ping_interval=None) as ws:
        await ws.send(orjson.dumps({"type": "hello", "version": version, "rate_hz": rate}).decode())
        json.loads(await ws.recv())
        dropped = [0]

        async def reader() -> None:
            got = 0
            while got < n:
                msg = orjson.loads(await ws.recv())
                t = time.perf_counter()
                seq = msg.get("seq")
                if msg.get("type") == "error" or seq is None:
                    out.setdefault("errors", []).append(msg)
                    continue
                recv[seq] = t
                dropped[0] = max(dropped[0], int(msg.get("dropped", 0)))
                got += 1

        task = asyncio.create_task(reader())
        frames = [orjson.dumps({"seq": 0, "q": q, "tau": tau}).decode()[len('{"seq":0'):] for q, tau in data]
        t0 = time.perf_counter() + 0.05 + phase
        for i in range(n):
            delay = t0 + i / rate - time.perf_counter()
            if delay > 0:
                await asyncio.sleep(delay)
            sent[i] = time.perf_counter()
            await ws.send('{"seq":' + str(i) + frames[i % len(frames)])
        try:
            await asyncio.wait_for(task, timeout=5.0)
        except TimeoutError:
            task.cancel()
    out.setdefault("lat", []).extend((recv - sent)[np.isfinite(recv)].tolist())
    out["missing"] = out.get("missing", 0) + int(np.sum(~np.isfinite(recv)))
    out["dropped"] = out.get("dropped", 0) + dropped[0]
    out["sent"] = out.get("sent", 0) + n


async def grpc_session(target: str, robot: str, version: str | None, data: list[tuple[list[float], list[float]]],
                       seconds: float, rate: float, phase: float, out: dict[str, Any]) -> None:
    import grpc

    from service.api.proto import wrench_pb2 as pb
    from service.api.proto import wrench_pb2_grpc as pb_grpc

    n = int(seconds * rate)
    sent = np.zeros(n)
    recv = np.full(n, np.nan)
    dropped = 0
    async with grpc.aio.insecure_channel(target) as channel:
        stub = pb_grpc.WrenchStub(channel)
        msgs = [pb.StreamRequest(sample=pb.Sample(q=q, tau=tau)) for q, tau in data]

        async def requests():  # noqa: ANN202
            yield pb.StreamRequest(hello=pb.Hello(robot=robot, version=version or "", rate_hz=rate))
            t0 = time.perf_counter() + 0.05 + phase
            for i in range(n):
                delay = t0 + i / rate - time.perf_counter()
                if delay > 0:
                    await asyncio.sleep(delay)
                m = msgs[i % len(msgs)]
                m.sample.seq = i
                sent[i] = time.perf_counter()
                yield m

        call = stub.Stream(requests())
        async for resp in call:
            if resp.WhichOneof("msg") == "answer":
                recv[resp.answer.seq] = time.perf_counter()
                dropped = max(dropped, resp.answer.dropped)
    out.setdefault("lat", []).extend((recv - sent)[np.isfinite(recv)].tolist())
    out["missing"] = out.get("missing", 0) + int(np.sum(~np.isfinite(recv)))
    out["dropped"] = out.get("dropped", 0) + dropped
    out["sent"] = out.get("sent", 0) + n


def http_client(base: str, robot: str, version: str | None, data: list[tuple[list[float], list[float]]],
                n: int) -> dict[str, Any]:
    import http.client

    import orjson

    host, port = base.split("//")[1].split(":")
    conn = http.client.HTTPConnection(host, int(port))
    bodies = [orjson.dumps({"q": q, "tau": tau, **({"version": version} if version else {})}) for q, tau in data]
    headers = {"content-type": "application/json"}
    lat = []
    for i in range(n + 100):
        t = time.perf_counter()
        conn.request("POST", f"/v1/robots/{robot}/wrench", body=bodies[i % len(bodies)], headers=headers)
        resp = conn.getresponse()
        resp.read()
        if resp.status != 200:
            raise RuntimeError(f"HTTP {resp.status}")
        if i >= 100:  # warm-up
            lat.append(time.perf_counter() - t)
    return {"lat": lat}


def run_client(args: argparse.Namespace) -> None:
    data = sample_texts(args.robot)
    out: dict[str, Any] = {}
    if args.mode == "http":
        out = http_client(args.url, args.robot, args.version, data, args.n)
    else:
        try:
            import uvloop

            uvloop.install()
        except ImportError:
            pass

        async def main() -> None:
            if args.mode in ("ws", "naive"):
                path = "stream" if args.mode == "ws" else "stream-naive"
                url = f"{args.url.replace('http', 'ws')}/v1/robots/{args.robot}/{path}"
                await asyncio.gather(*[ws_session(url, args.version, data, args.seconds, args.rate,
                                                  k / (args.sessions * args.rate), out)
                                       for k in range(args.sessions)])
            else:
                await asyncio.gather(*[grpc_session(args.url, args.robot, args.version, data, args.seconds,
                                                    args.rate, k / (args.sessions * args.rate), out)
                                       for k in range(args.sessions)])

        asyncio.run(main())
    Path(args.out).write_text(json.dumps(out))


# --- orchestration ------------------------------------------------------------------------------------------------
def client(mode: str, url: str, robot: str, version: str | None, **kw: Any) -> dict[str, Any]:
    with tempfile.NamedTemporaryFile(suffix=".json") as tmp:
        cmd = [sys.executable, __file__, "_client", mode, "--url", url, "--robot", robot, "--out", tmp.name]
        if version:
            cmd += ["--version", version]
        for k, v in kw.items():
            cmd += [f"--{k}", str(v)]
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        if out.returncode != 0:
            raise RuntimeError(f"client {mode} failed: {out.stderr[-2000:]}")
        return json.loads(Path(tmp.name).read_text())


def stream_run(mode: str, url: str, server_pid: int, robot: str, version: str | None, sessions: int,
               seconds: float) -> dict[str, Any]:
    c0 = proc_cpu(server_pid)
    t0 = time.perf_counter()
    res = client(mode, url, robot, version, sessions=sessions, seconds=seconds, rate=RATE)
    wall = time.perf_counter() - t0
    cpu = proc_cpu(server_pid) - c0
    lat = np.asarray(res.get("lat", []))
    s = stats_us(lat)
    n = res.get("sent", 0)
    return {**s, "sent": n, "missing": res.get("missing", 0), "dropped": res.get("dropped", 0),
            "misses": int(np.sum(lat > 1.0 / RATE)), "cpu_per_sample_us": cpu / max(n, 1) * 1e6,
            "server_cpu_s": cpu, "wall_s": wall, "errors": len(res.get("errors", []))}


def in_process(robot_id: str, registry: Path, version: str | None, n_batch: int) -> dict[str, Any]:
    import orjson

    from service.api.app import create_app
    from service.api.session import StreamSession
    from service.api.settings import Settings
    from service.estimators.base import JointInputs

    app = create_app(Settings(registry=registry, preload=False))
    state = app.state.wrench
    bundle = state.bundle(robot_id, version)
    robot = bundle.robot
    q, tau = samples(robot, 2000)
    g = np.array([[0.0, 0.0, -9.80665]])
    inputs = [JointInputs(q=q[i:i + 1], tau=tau[i:i + 1], gravity=g) for i in range(len(q))]
    est = bundle.estimator
    sess = est.session() if est.stateful else type("Stateless", (), {"step": staticmethod(est.estimate)})()
    for x in inputs[:200]:
        sess.step(x)
    step = []
    for _ in range(3):
        for x in inputs:
            t = time.perf_counter()
            sess.step(x)
            step.append(time.perf_counter() - t)
    stream = StreamSession(state, robot_id, {"type": "hello", "version": version, "rate_hz": RATE}, "bench")
    msgs = [orjson.dumps({"seq": i, "q": q[i].tolist(), "tau": tau[i].tolist()}) for i in range(len(q))]
    for m in msgs[:200]:
        stream.sample(orjson.loads(m), time.perf_counter())
    path = []
    for _ in range(3):
        for m in msgs:
            t = time.perf_counter()
            orjson.dumps(stream.sample(orjson.loads(m), t))
            path.append(time.perf_counter() - t)
    stream.close()
    qb, taub = samples(robot, n_batch, seed=11)
    batch = JointInputs.build(robot, qb, tau=taub)
    est.estimate(batch.slice(slice(0, 1000)))
    t, c = time.perf_counter(), time.thread_time()
    est.estimate(batch)
    dt, dc = time.perf_counter() - t, time.thread_time() - c
    return {"step": stats_us(step), "path": stats_us(path), "batch_per_s": n_batch / dt, "batch_s": dt,
            "batch_per_cpu_s": n_batch / dc,
            "kind": bundle.manifest.kind, "version": bundle.version}


def cpu_per_call(fn: Any, n: int = 2000, repeats: int = 5) -> float:
    """Least CPU time (this thread, µs) per call over `repeats` runs of `n` calls: the cost without preemptions."""
    best = float("inf")
    for _ in range(repeats):
        t = time.thread_time()
        for i in range(n):
            fn(i)
        best = min(best, (time.thread_time() - t) / n * 1e6)
    return best


def uvicorn_ws_cost(n: int = 5000) -> float:
    """CPU µs per WebSocket message round in uvicorn's websockets-sansio protocol (frame in, ASGI receive, ASGI
    send, frame out) over a fake transport: the server's WebSocket cost without sockets."""
    import uvloop
    from uvicorn.config import Config
    from uvicorn.protocols.websockets.websockets_sansio_impl import WebSocketsSansIOProtocol
    from uvicorn.server import ServerState
    from websockets.client import ClientProtocol
    from websockets.frames import Frame, Opcode
    from websockets.uri import parse_uri

    text = b'{"seq":1,"q":[0.3,0.6,-0.4,-1.2,0.5,0.8,0.1],"tau":[1.0,-20.0,2.0,6.0,-5.0,1.5,0.2]}'
    answer = text.decode() * 3
    result: dict[str, float] = {}

    async def app(scope: Any, receive: Any, send: Any) -> None:
        await receive()
        await send({"type": "websocket.accept"})
        while True:
            m = await receive()
            if m["type"] != "websocket.receive":
                return
            await send({"type": "websocket.send", "text": answer})

    class Transport(asyncio.Transport):
        def write(self, data: Any) -> None:
            pass

        def get_extra_info(self, name: str, default: Any = None) -> Any:
            return ("127.0.0.1", 1) if name in ("peername", "sockname") else default

        def is_closing(self) -> bool:
            return False

        def close(self) -> None:
            pass

        def pause_reading(self) -> None:
            pass

        def resume_reading(self) -> None:
            pass

    async def main() -> None:
        config = Config(app, ws="websockets-sansio", ws_per_message_deflate=False, log_level="warning")
        config.load()
        proto = WebSocketsSansIOProtocol(config, ServerState(), {}, asyncio.get_running_loop())
        proto.connection_made(Transport())
        client = ClientProtocol(parse_uri("ws://127.0.0.1:1/ws"))
        client.send_request(client.connect())
        proto.data_received(b"".join(client.data_to_send()))
        await asyncio.sleep(0.01)
        frame = Frame(Opcode.TEXT, text).serialize(mask=True, extensions=[])
        best = float("inf")
        for _ in range(5):
            t = time.thread_time()
            for _ in range(n // 5):
                proto.data_received(frame)
                await asyncio.sleep(0)
            best = min(best, (time.thread_time() - t) / (n // 5) * 1e6)
        result["us"] = best
        proto.connection_lost(None)  # the app sees a disconnect and returns
        await asyncio.sleep(0.01)

    uvloop.run(main())
    return result["us"]


def components(robot_id: str, registry: Path, version: str | None) -> dict[str, float]:
    """Where a streamed sample's server CPU goes, each part measured alone (least CPU time, µs)."""
    import orjson

    from service.api.app import create_app
    from service.api.session import StreamSession
    from service.api.settings import Settings
    from service.estimators.base import JointInputs

    state = create_app(Settings(registry=registry, preload=False)).state.wrench
    bundle = state.bundle(robot_id, version)
    q, tau = samples(bundle.robot, 500)
    g = np.array([[0.0, 0.0, -9.80665]])
    inputs = [JointInputs(q=q[i:i + 1], tau=tau[i:i + 1], gravity=g) for i in range(len(q))]
    est = bundle.estimator
    step = cpu_per_call(lambda i: est.estimate(inputs[i % 500]))
    batch8 = JointInputs.build(bundle.robot, q[:8], tau=tau[:8])
    step8 = cpu_per_call(lambda i: est.estimate(batch8), n=500) / 8
    stream = StreamSession(state, robot_id, {"type": "hello", "version": version, "rate_hz": RATE}, "bench")
    one = est.estimate(inputs[0])

    class Stub:
        def step(self, x: Any) -> Any:
            return one

    stream.est_session = Stub()  # type: ignore[assignment]
    msgs = [orjson.dumps({"seq": i, "q": q[i].tolist(), "tau": tau[i].tolist()}) for i in range(500)]
    layer = cpu_per_call(lambda i: orjson.dumps(stream.sample(orjson.loads(msgs[i % 500]), 0.0)))
    stream.close()
    return {"step": step, "step_in_batch_of_8": step8, "layer": layer, "uvicorn_ws": uvicorn_ws_cost()}


NOTES = (
    "Deadline miss: an answer later than one sample period (1 ms) after its sample was sent (client clock). "
    "Dropped: answers the server dropped for a slow reader (drop-oldest, the `dropped` counter); missing: answers "
    "not received within 5 s of the last sample (a server that fell behind). Server CPU per sample: the server "
    "process's CPU time during the run over the samples streamed (all its threads: event loop and gRPC's)."
)


def run_suite(args: argparse.Namespace, registry: Path, version: str | None) -> tuple[dict, dict, tuple]:
    """In-process figures, then a server subprocess and every client run, for one bundle version."""
    load_before = os.getloadavg()[0]
    print(f"[{version}] in-process ...", flush=True)
    inproc = in_process(args.robot, registry, version, args.batch)
    version = version or inproc["version"]
    inproc["components"] = components(args.robot, registry, version)
    port, grpc_port = free_port(), free_port()
    server = subprocess.Popen([sys.executable, __file__, "_server", "--port", str(port), "--grpc-port",
                               str(grpc_port), "--registry", str(registry)])
    url = f"http://127.0.0.1:{port}"
    results: dict[str, Any] = {}
    try:

        wait_ready(f"{url}/readyz", server, timeout_s=60)
        print(f"[{version}] http ...", flush=True)
        c0 = proc_cpu(server.pid)
        h = client("http", url, args.robot, version, n=args.http_n)
        results["http"] = {**stats_us(h["lat"]), "cpu_per_request_us": (proc_cpu(server.pid) - c0)
                           / (args.http_n + 100) * 1e6}
        runs = [("ws", 1), ("ws", 8), ("grpc", 1), ("grpc", 8)]
        if not args.skip_naive:
            runs += [("naive", 1), ("naive", 8)]
        if args.only:
            runs = [(m, n) for m, n in runs if f"{m}{n}" in args.only.split(",")]
        for mode, sessions in runs:
            print(f"[{version}] {mode} x{sessions} ...", flush=True)
            target = f"127.0.0.1:{grpc_port}" if mode == "grpc" else url
            results[f"{mode}{sessions}"] = stream_run(mode, target, server.pid, args.robot, version, sessions,
                                                      args.seconds)
    finally:
        server.terminate()
        try:
            server.wait(20)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait(10)
    return inproc, results, (load_before, os.getloadavg()[0])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", default="iiwa7")
    parser.add_argument("--versions", default="static-dnn-1,pfem-1",
                        help="bundle versions to serve, one full run each (those the registry has; default "
                             "static-dnn-1,pfem-1; none there: the active one)")
    parser.add_argument("--registry", default=None)
    parser.add_argument("--seconds", type=float, default=5.0, help="length of each streaming run")
    parser.add_argument("--http-n", type=int, default=3000)
    parser.add_argument("--batch", type=int, default=100_000)
    parser.add_argument("--skip-naive", action="store_true")
    parser.add_argument("--only", default=None, help="comma-separated runs, e.g. ws1,ws8 (default: all)")
    parser.add_argument("--no-write", action="store_true", help="print, do not write benchmarks/RESULTS.md")
    args = parser.parse_args()

    registry, tmp = ensure_registry(args.robot, args.registry)
    versions: list[str | None] = [v for v in args.versions.split(",") if (registry / args.robot / v).is_dir()]
    bodies = []
    try:
        for version in versions or [None]:
            inproc, results, load = run_suite(args, registry, version)
            bodies.append(report(args, inproc, results, tmp is not None, load))
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    body = "\n\n".join(bodies) + "\n\n" + NOTES
    print(body)
    if not args.no_write:
        from results import command_line, write_section

        write_section("service", "Estimation service latency (HTTP, WebSocket, gRPC)", command_line(), body)


def report(args: argparse.Namespace, inproc: dict[str, Any], r: dict[str, Any], temp_registry: bool,
           load: tuple[float, float]) -> str:
    def f(x: float) -> str:
        return "n/a" if x != x else (f"{x:,.0f}" if x >= 100 else f"{x:.1f}")

    def met(ok: bool) -> str:
        return "yes" if ok else "**no**"

    lines = [
        f"Robot `{args.robot}`, bundle `{inproc['version']}` (kind `{inproc['kind']}`"
        + (", a temporary PFEM bundle: the registry had none" if temp_registry else "") + "). Server: one uvicorn "
        "worker (uvloop, httptools, websockets-sansio) in its own process; every client in another process; "
        f"streams at {RATE:.0f} Hz per session for {args.seconds:g} s. Latencies in µs. Machine load average "
        f"(1 min) {load[0]:.1f} at the start, {load[1]:.1f} at the end, on {os.cpu_count()} cores: "
        + ("other jobs shared the machine, so tails include their preemptions." if max(load) > 1.5 else
           "the machine was otherwise idle."),
        "",
        "| measure | median | p99 | p99.9 | dropped / missing | deadline misses | server CPU / sample | target | met |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    st, pa = inproc["step"], inproc["path"]
    lines.append(f"| in-process estimator step (1 sample) | {f(st['median'])} | {f(st['p99'])} | {f(st['p999'])} "
                 f"| | | | p99 < 100 | {met(st['p99'] < 100)} |")
    lines.append(f"| in-process streaming path (decode, checks, step, encode) | {f(pa['median'])} | {f(pa['p99'])} "
                 f"| {f(pa['p999'])} | | | | | |")
    h = r["http"]
    lines.append(f"| HTTP one-sample round trip | {f(h['median'])} | {f(h['p99'])} | {f(h['p999'])} | | | "
                 f"{f(h['cpu_per_request_us'])} | p99 < 2,000 | {met(h['p99'] < 2000)} |")
    targets = {("ws", 1): 1000, ("ws", 8): 2000}
    names = {"ws": "WebSocket (fast path)", "grpc": "gRPC stream", "naive": "naive baseline WebSocket"}
    for key, res in r.items():
        if key == "http":
            continue
        mode, sessions = key.rstrip("0123456789"), int(key[len(key.rstrip("0123456789")):])
        lost = res["dropped"] + res["missing"]
        tgt = targets.get((mode, sessions))
        cpu_ok = res["cpu_per_sample_us"] < 100
        ok = (res["p99"] < tgt and lost == 0 and cpu_ok) if tgt else None
        lost_text = f"{res['dropped']} / {res['missing']}"
        target = f"p99 < {tgt:,}, 0 drops, CPU < 100" if tgt else ""
        lines.append(f"| {names[mode]}, {sessions} × 1 kHz | {f(res['median'])} | {f(res['p99'])} | "
                     f"{f(res['p999'])} | {lost_text} | {res['misses']} | {f(res['cpu_per_sample_us'])} | {target} | "
                     f"{'' if ok is None else met(ok)} |")
    lines.append(f"| batch `estimate`, {args.batch:,} samples, one core (wall clock; per CPU-second of the thread: "
                 f"{inproc['batch_per_cpu_s']:,.0f}) | {inproc['batch_per_s']:,.0f} samples/s "
                 f"| | | | | | > 100,000/s | {met(inproc['batch_per_s'] > 100_000)} |")
    c = inproc.get("components")
    if c:
        lines += ["", f"Server CPU of one streamed sample, part by part (each measured alone, least CPU time over "
                  f"repeats, µs): estimator step {c['step']:.1f} (in a batch of 8: {c['step_in_batch_of_8']:.1f} per "
                  f"sample); this service's per-sample layer without the estimator (decode, checks, JointInputs, "
                  f"tare/flags, encode, metrics) {c['layer']:.1f}; uvicorn's WebSocket protocol per message in + "
                  f"out {c['uvicorn_ws']:.1f}; the rest of a socket run is the kernel (loopback TCP, epoll, "
                  "wake-ups) and cache misses after other processes ran."]
    ratios = []
    for n in (1, 8):
        naive, fast = r.get(f"naive{n}"), r.get(f"ws{n}")
        if naive and fast:
            ratios.append(f"{n} session{'s' if n > 1 else ''}: p99 × {naive['p99'] / fast['p99']:.1f}, server CPU per "
                          f"sample × {naive['cpu_per_sample_us'] / fast['cpu_per_sample_us']:.1f}")
    if ratios:
        lines += ["", "Naive baseline / fast path, same run: " + "; ".join(ratios) + "."]
    return "\n".join(lines)


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "_server":
        p = argparse.ArgumentParser()
        p.add_argument("_server")
        p.add_argument("--port", type=int)
        p.add_argument("--grpc-port", type=int)
        p.add_argument("--registry")
        run_server(p.parse_args())
    elif len(sys.argv) > 1 and sys.argv[1] == "_client":
        p = argparse.ArgumentParser()
        p.add_argument("_client")
        p.add_argument("mode", choices=["ws", "naive", "grpc", "http"])
        p.add_argument("--url")
        p.add_argument("--robot")
        p.add_argument("--version", default=None)
        p.add_argument("--sessions", type=int, default=1)
        p.add_argument("--seconds", type=float, default=5.0)
        p.add_argument("--rate", type=float, default=RATE)
        p.add_argument("--n", type=int, default=3000)
        p.add_argument("--out", required=True)
        run_client(p.parse_args())
    else:
        main()
