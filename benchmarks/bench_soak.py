"""Bounded soak of the service: one 500 Hz WebSocket session for 10 minutes, and a burst of bad requests on every
transport once a minute: `.venv/bin/python benchmarks/bench_soak.py [--minutes 10] [--rate 500] [--no-record]`.

The service runs as `wrench serve` in a subprocess (HTTP, WebSocket and gRPC on free loopback ports, a copy of the
shipped registry). Recorded per minute: the server's resident memory (VmRSS, max of samples every 2 s), the
round trip p50/p99 of the answered samples, answers, skipped samples (the session's deadline: two periods),
error frames, and the burst's outcomes by class (4xx, 5xx, gRPC status, WebSocket close code). The burst: deep
nesting, 1e308 and boolean samples, a 60k-character robot name, truncated MessagePack, an invalid version name,
bad frames inside the soaking session itself and in a second session, bad hellos, malformed protobuf (unary and
stream). Pass: no 5xx, no `internal` error, no traceback in the server's log, the session alive to the end, and
RSS growth from the first to the last minute under 5 %.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.results import command_line, write_section  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
Q = [0.3, 0.6, -0.4, -1.2, 0.5, 0.8, 0.1]
TAU = [1.0, -20.0, 2.0, 6.0, -5.0, 1.5, 0.2]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


class Server:
    def __init__(self, registry: Path):
        self.port, self.grpc_port = _free_port(), _free_port()
        self.log = tempfile.NamedTemporaryFile(mode="w+", suffix=".log", delete=False)  # noqa: SIM115
        wrench = Path(sys.executable).parent / "wrench"
        env = {**os.environ, "WRENCH_REGISTRY": str(registry)}
        env.pop("WRENCH_TOKEN", None)
        self.proc = subprocess.Popen([str(wrench), "serve", "--port", str(self.port), "--grpc-port",
                                      str(self.grpc_port), "--log-level", "warning"], stdout=self.log,
                                     stderr=subprocess.STDOUT, env=env, cwd=REPO)
        self.url = f"http://127.0.0.1:{self.port}"

    def wait_ready(self, timeout_s: float = 180.0) -> None:
        import httpx

        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"wrench serve exited: {self.log_text()[-2000:]}")
            try:
                if httpx.get(f"{self.url}/readyz", timeout=2.0).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        raise RuntimeError("wrench serve did not become ready")

    def log_text(self) -> str:
        self.log.flush()
        return Path(self.log.name).read_text(errors="replace")

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)


class Soak:
    """The 500 Hz session: a sender thread paced on the clock, a receiver thread matching answers to sends."""

    def __init__(self, server: Server, rate_hz: float):
        import warnings

        from websockets.sync.client import connect

        with warnings.catch_warnings():  # held open across threads, closed at the end
            warnings.simplefilter("ignore", DeprecationWarning)
            self.ws = connect(f"ws://127.0.0.1:{server.port}/v1/robots/iiwa7/stream", max_size=1 << 22)
        self.ws.send(json.dumps({"type": "hello", "rate_hz": rate_hz}))
        info = json.loads(self.ws.recv(timeout=60))
        assert info["type"] == "session", info
        self.period = 1.0 / rate_hz
        self.sent: dict[int, float] = {}
        self.lock = threading.Lock()
        self.rtt: list[tuple[float, float]] = []  # (t_answer, round trip s)
        self.counts: Counter[str] = Counter()
        self.bad_queue: list[str] = []
        self.stop = threading.Event()
        self.error: str | None = None

    def sender(self, t_end: float) -> None:
        seq = 0
        t_next = time.perf_counter()
        rng = np.random.default_rng(0)
        while not self.stop.is_set() and time.perf_counter() < t_end:
            with self.lock:
                bad = self.bad_queue.pop() if self.bad_queue else None
            try:
                if bad is not None:
                    self.ws.send(bad)
                    self.counts["bad_frames_sent"] += 1
                seq += 1
                q = (np.array(Q) + 0.01 * np.sin(seq * self.period + np.arange(7))).tolist()
                tau = (np.array(TAU) + rng.normal(0.0, 0.05, 7)).tolist()
                with self.lock:
                    self.sent[seq] = time.perf_counter()
                self.ws.send(json.dumps({"seq": seq, "t": seq * self.period, "q": q, "tau": tau}))
                self.counts["sent"] += 1
            except Exception as exc:  # the session died: that is the failure this soak looks for
                self.error = f"send failed: {exc!r}"
                self.stop.set()
                return
            t_next += self.period
            delay = t_next - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            elif delay < -0.1:  # far behind (a loaded machine): restart the clock, count it
                self.counts["sender_resync"] += 1
                t_next = time.perf_counter()

    def receiver(self) -> None:
        while not self.stop.is_set():
            try:
                frame = json.loads(self.ws.recv(timeout=1.0))
            except TimeoutError:
                continue
            except Exception as exc:
                if not self.stop.is_set():
                    self.error = f"receive failed: {exc!r}"
                    self.stop.set()
                return
            kind = frame.get("type")
            now = time.perf_counter()
            if kind == "answer":
                with self.lock:
                    t0 = self.sent.pop(frame.get("seq"), None)
                if t0 is not None:
                    self.rtt.append((now, now - t0))
                self.counts["answers"] += 1
                self.counts["skipped"] += int(frame.get("skipped", 0) or 0)
                if any(v is None for v in frame.get("wrench", [])):
                    self.counts["null_wrench"] += 1
            elif kind == "skipped":
                self.counts["skipped"] += int(frame.get("count", 1))
            elif kind == "error":
                self.counts["error_frames"] += 1
                if frame.get("error") == "internal":
                    self.counts["internal_errors"] += 1
            with self.lock:  # forget sends that will never be answered (skipped), bounded memory
                if len(self.sent) > 20_000:
                    for k in sorted(self.sent)[:10_000]:
                        del self.sent[k]


def burst(server: Server, soak: Soak, outcomes: Counter[str]) -> None:
    """One minute's bad requests on every transport; outcomes counted by class."""
    import grpc
    import httpx
    import msgpack
    from websockets.sync.client import connect

    from service.api.proto import wrench_pb2 as pb
    from service.api.proto import wrench_pb2_grpc as pb_grpc

    url = f"{server.url}/v1/robots/iiwa7/wrench"
    bodies: list[tuple[bytes, str]] = [
        (b"[" * 100_000, "application/json"),
        (json.dumps({"q": Q, "tau": [1e308] * 7}).encode(), "application/json"),
        (json.dumps({"q": [True] * 7, "tau": TAU}).encode(), "application/json"),
        (json.dumps({"q": Q, "tau": TAU, "version": "../iiwa14/pfem-1"}).encode(), "application/json"),
        (json.dumps({"q": Q, "tau": TAU, "k" * 100_000: 1}).encode(), "application/json"),
        (msgpack.packb({"q": Q, "tau": TAU})[:-5], "application/msgpack"),
        (os.urandom(512), "application/msgpack"),
    ]
    with httpx.Client(timeout=60) as c:
        for _ in range(3):
            for body, ctype in bodies:
                r = c.post(url, content=body, headers={"content-type": ctype})
                outcomes[f"http {r.status_code // 100}xx"] += 1
                if r.status_code >= 500 or r.json().get("error") == "internal":
                    outcomes["http_server_error"] += 1
        r = c.post(f"{server.url}/v1/robots/{'r' * 60_000}/wrench", json={"q": Q, "tau": TAU})
        outcomes[f"http {r.status_code // 100}xx"] += 1
    with soak.lock:  # bad frames inside the soaking session: error frames, the session goes on
        soak.bad_queue += ["[" * 50_000, json.dumps({"seq": -1, "q": Q, "tau": [1e308] * 7}), "{not json",
                           json.dumps({"seq": -2, "q": [True] * 7, "tau": TAU})]
    for hello in ("[" * 100_000, json.dumps({"type": "hello", "version": "../x"}), "\x00\x01"):
        try:
            with connect(f"ws://127.0.0.1:{server.port}/v1/robots/iiwa7/stream") as ws:
                ws.send(hello)
                ws.recv(timeout=30)
                ws.recv(timeout=30)
        except Exception as exc:  # the expected close with a 4xxx code
            code = getattr(getattr(exc, "rcvd", None), "code", None)
            outcomes[f"ws close {code}"] += 1
            if code is not None and not 4000 <= code < 5000:
                outcomes["ws_server_error"] += 1
    channel = grpc.insecure_channel(f"127.0.0.1:{server.grpc_port}")
    try:
        raw = channel.unary_unary("/wrench.v1.Wrench/Estimate", request_serializer=None,
                                  response_deserializer=pb.EstimateResponse.FromString)
        stub = pb_grpc.WrenchStub(channel)
        for req in (b"\xff\xff\xff", b"\x0a\x80"):
            try:
                raw(req, timeout=30)
            except grpc.RpcError as exc:
                outcomes[f"grpc {exc.code().name}"] += 1
        for tau in ([1e308] * 7, [float("nan")] * 7):
            try:
                stub.Estimate(pb.EstimateRequest(robot="iiwa7", q=Q, tau=tau), timeout=30)
                outcomes["grpc OK (should not be)"] += 1
            except grpc.RpcError as exc:
                outcomes[f"grpc {exc.code().name}"] += 1
    finally:
        channel.close()
    for key in list(outcomes):
        if key.startswith("grpc") and any(s in key for s in ("INTERNAL", "UNKNOWN")):
            outcomes["grpc_server_error"] += outcomes[key]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="soak duration (a burst at the start of each minute)")
    ap.add_argument("--rate", type=float, default=500.0, help="sample rate of the soaking session, Hz")
    ap.add_argument("--no-record", action="store_true", help="print only; do not write RESULTS.md")
    args = ap.parse_args(argv)
    if args.minutes <= 0 or args.rate <= 0:
        ap.error("--minutes and --rate must be positive")

    with tempfile.TemporaryDirectory() as tmp:
        registry = Path(tmp) / "models"
        shutil.copytree(REPO / "models", registry, ignore=shutil.ignore_patterns(".lock", ".upload-*"))
        server = Server(registry)
        try:
            server.wait_ready()
            soak = Soak(server, args.rate)
            t_start = time.perf_counter()
            t_end = t_start + 60.0 * args.minutes
            threads = [threading.Thread(target=soak.sender, args=(t_end,), daemon=True),
                       threading.Thread(target=soak.receiver, daemon=True)]
            for t in threads:
                t.start()
            rss: list[tuple[float, float]] = []
            outcomes: Counter[str] = Counter()
            next_burst = t_start
            while time.perf_counter() < t_end and not soak.stop.is_set():
                now = time.perf_counter()
                if now >= next_burst:
                    burst(server, soak, outcomes)
                    next_burst += 60.0
                rss.append((time.perf_counter(), rss_mib(server.proc.pid)))
                time.sleep(2.0)
            time.sleep(1.0)  # the last answers
            alive = soak.error is None
            if alive:  # the session must still answer
                soak.stop.set()
                threads[0].join(5)
                threads[1].join(5)
                soak.ws.send(json.dumps({"seq": 10 ** 9, "q": Q, "tau": TAU}))
                last = None
                deadline = time.monotonic() + 30
                while time.monotonic() < deadline:
                    frame = json.loads(soak.ws.recv(timeout=30))
                    if frame.get("seq") == 10 ** 9:
                        last = frame
                        break
                alive = last is not None and last.get("type") == "answer"
            soak.ws.close()
            log = server.log_text()
        finally:
            server.stop()

    minutes = int(np.ceil(args.minutes))
    rows = []
    rtt = np.array(soak.rtt) if soak.rtt else np.zeros((0, 2))
    rss_arr = np.array(rss)
    for m in range(minutes):
        lo, hi = t_start + 60 * m, t_start + 60 * (m + 1)
        sel = rtt[(rtt[:, 0] >= lo) & (rtt[:, 0] < hi), 1] * 1e6 if rtt.size else np.zeros(0)
        rs = rss_arr[(rss_arr[:, 0] >= lo) & (rss_arr[:, 0] < hi), 1] if rss_arr.size else np.zeros(0)
        rows.append((m + 1, float(rs.max()) if rs.size else float("nan"),
                     float(np.percentile(sel, 50)) if sel.size else float("nan"),
                     float(np.percentile(sel, 99)) if sel.size else float("nan"), int(sel.size)))
    per_minute = [r[1] for r in rows if np.isfinite(r[1])]
    growth = 100.0 * (per_minute[-1] - per_minute[0]) / per_minute[0] if len(per_minute) >= 2 else float("nan")
    tracebacks = log.count("Traceback")
    server_errors = (outcomes["http_server_error"] + outcomes["ws_server_error"] + outcomes["grpc_server_error"]
                     + soak.counts["internal_errors"] + outcomes["grpc OK (should not be)"])
    passed = alive and server_errors == 0 and tracebacks == 0 and not growth >= 5.0  # NaN: under two minutes
    table = ["| minute | RSS max MiB | p50 µs | p99 µs | answers |", "|---|---|---|---|---|"]
    table += [f"| {m} | {r:.1f} | {p50:,.0f} | {p99:,.0f} | {n:,} |" for m, r, p50, p99, n in rows]
    counts = ", ".join(f"{k} {v:,}" for k, v in sorted(soak.counts.items()))
    burst_text = ", ".join(f"{k}: {v}" for k, v in sorted(outcomes.items()) if not k.endswith("_server_error"))
    body = "\n".join([
        f"{args.minutes:g} minutes, one WebSocket session at {args.rate:g} Hz (iiwa7, shipped active model, "
        "deadline two periods), a burst of bad requests on every transport at the start of each minute.",
        "",
        *table,
        "",
        (f"RSS growth first to last minute: {growth:+.2f} % (target < 5 %). " if np.isfinite(growth) else
         "RSS growth: n/a (one minute only). ") + f"Session: {counts}.",
        f"Bursts ({minutes} of them): {burst_text}.",
        f"Server errors (5xx, `internal`, INTERNAL/UNKNOWN, non-finite OK): {server_errors}; tracebacks in the "
        f"server log: {tracebacks}; session alive at the end: {'yes' if alive else 'no'}"
        + (f" ({soak.error})" if soak.error else "") + f". Verdict: {'pass' if passed else 'FAIL'}.",
        "",
        "The round trip includes the client's own Python threads on the same (shared, loaded) machine; skipped "
        "samples are the session's deadline at work (a late sample is skipped, not queued), not errors.",
    ])
    print(body)
    if not args.no_record:
        write_section("soak", "Soak: 500 Hz session with bad-request bursts", command_line(), body)
    return 0 if passed else 1


if __name__ == "__main__":
    raise SystemExit(main())
