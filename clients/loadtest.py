"""`wrench loadtest`: N concurrent simulated controllers against a service on loopback, bounded in count and time.

Each session is one robot's controller: its adapter's samples, built from a digital-twin recording (each
session starts at another point of it), sent at the robot's rate over a WebSocket session (pipelined, as a
controller does: the next sample does not wait for the last answer) or, with --http, as one-shot HTTP requests
(at most `max_in_flight` per session; a sample that finds them all busy is dropped and counted). All sessions
start together and run for `duration_s`; then answers still on their way get one period plus 0.5 s.

Per run: the per-sample round trip (sample sent -> its answer decoded, client clock) median, p99, p99.9 and
max over all sessions' samples (a sample never answered counts as infinitely late), deadline misses (answered
later than one sample period, or never), drops (the service's drop-oldest count plus samples the client could
not send), reconnects, late sends (the client itself sent a sample more than one period after it was due: the
client, not the service, was overloaded), and the server's CPU (utime + stime from /proc/<pid>/stat of the
server process) as a share of one core and per answered sample.

`find_max_sessions` doubles N from 1 while p99 stays under the sample period, then bisects between the last N
that passed and the first that failed: the largest N at which p99 < period in short probes. `load_test` then
confirms it with a full-length run and, if that run's p99 is over the period, bisects between the largest N a
full run held and the smallest that failed (at most `confirm_tries` full runs): the N it reports held p99
under the period over a full run. Every run is bounded (`duration_s`, `limit` sessions, the search's probe
count, the confirmation tries) and stops by itself. Targets must be on loopback.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import os
import subprocess
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

import numpy as np

from clients.adapters import get_adapter
from clients.backoff import Backoff
from clients.errors import ClientError, SessionRefused
from clients.http import AsyncWrenchClient
from clients.server import proc_cpu_s

LOOPBACK_HOSTS = frozenset({"127.0.0.1", "localhost", "::1", "[::1]"})


def check_loopback(url: str) -> None:
    host = urlparse(url if "://" in url else f"http://{url}").hostname or ""
    if host not in LOOPBACK_HOSTS:
        raise ValueError(f"the load test only targets a service on loopback (127.0.0.1), not {host!r}")


def find_listener_pid(port: int) -> int | None:
    """The pid of the process listening on 127.0.0.1:port (from /proc/net/tcp and /proc/*/fd), if visible."""
    inodes: set[str] = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        with contextlib.suppress(OSError):
            for line in Path(table).read_text().splitlines()[1:]:
                parts = line.split()
                if len(parts) > 9 and parts[3] == "0A" and int(parts[1].rsplit(":", 1)[1], 16) == port:
                    inodes.add(parts[9])
    if not inodes:
        return None
    targets = {f"socket:[{i}]" for i in inodes}
    for pid_dir in Path("/proc").iterdir():
        if not pid_dir.name.isdigit():
            continue
        with contextlib.suppress(OSError):
            for fd in (pid_dir / "fd").iterdir():
                with contextlib.suppress(OSError):
                    if os.readlink(fd) in targets:
                        return int(pid_dir.name)
    return None


@dataclass(frozen=True)
class LoadSpec:
    url: str
    robot: str
    sessions: int
    rate_hz: float
    duration_s: float
    transport: str = "ws"  # ws | http
    framing: str = "msgpack"
    max_in_flight: int = 4
    seed: int = 0


@dataclass
class RunResult:
    sessions: int
    rate_hz: float
    duration_s: float
    transport: str
    framing: str
    expected: int
    sent: int
    answered: int
    missing: int
    rejected: int
    median_us: float
    p99_us: float
    p999_us: float
    max_us: float
    deadline_misses: int
    drops: int
    reconnects: int
    late_sends: int
    server_cpu_pct: float | None
    server_cpu_us_per_sample: float | None
    period_us: float
    p99_under_period: bool
    version: str = ""
    kind: str = ""
    notes: list[str] = field(default_factory=list)
    rtt_us: np.ndarray | None = field(default=None, repr=False)

    def row(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("rtt_us")
        return d


def _pct(x: np.ndarray, q: float) -> float:
    if x.size == 0:
        return math.nan
    return float(np.percentile(x, q, method="higher"))


class _Prepared:
    """The samples of one robot's controller, computed once (shared read-only by the sessions)."""

    def __init__(self, robot: str, rate_hz: float, seconds: float, seed: int):
        from clients.sim import twin_recording

        self.cls = get_adapter(robot)
        rec = twin_recording(robot, seed=seed)
        from clients.sim import payload_of

        self.payload = payload_of(rec)
        adapter = self.cls("http://127.0.0.1:1", rate_hz=rate_hz, payload=self.payload)
        self.adapter = adapter
        states = self.cls.states_from_recording(rec)
        t = np.asarray(rec.t) - rec.t[0]
        count = max(1, int(min(seconds, float(t[-1])) * rate_hz))
        rows = np.searchsorted(t, np.arange(count) / rate_hz, side="right") - 1
        self.samples = [adapter.to_sample(states[max(0, int(r))]) for r in rows]


async def _plan(url: str, robot: str, prepared: _Prepared, framing: str) -> Any:
    """The adapter's negotiated session plan (channels, version) for this service."""
    from clients.stream import AsyncStream

    http = AsyncWrenchClient(url, framing=framing, retries=2)
    try:
        refusal: SessionRefused | None = None
        plan = None
        for _ in range(4):
            plan = await prepared.adapter.negotiate(http, refusal, plan if refusal else None)
            if plan.unsupported:
                return plan
            probe = AsyncStream(url, robot, channels=plan.channels, version=plan.version, framing=framing,
                                reconnect=None)
            try:
                await probe.open()
                await probe.close()
                return plan
            except SessionRefused as exc:
                refusal = exc
        return plan
    finally:
        await http.aclose()


async def _ws_session(spec: LoadSpec, plan: Any, samples: Sequence[dict[str, Any]], offset: int,
                      start_at: float, rtt: np.ndarray, late: np.ndarray, info: dict[str, Any]) -> dict[str, Any]:
    from clients.stream import AsyncStream

    n = rtt.shape[0]
    period = 1.0 / spec.rate_hz
    channels = set(plan.channels) | {"t"}
    msgs = [{k: v for k, v in samples[(offset + k) % len(samples)].items() if k in channels} for k in
            range(min(n, len(samples)))]
    rejected = 0

    def on_answer(ans: Any) -> None:
        nonlocal rejected
        seq = ans.seq
        if seq is None or not 0 < seq <= n:
            return
        if hasattr(ans, "wrench"):
            rtt[seq - 1] = ans.latency_s
        else:
            rejected += 1

    stream = AsyncStream(spec.url, spec.robot, rate_hz=spec.rate_hz, channels=plan.channels, version=plan.version,
                         framing=spec.framing, payload=None, on_answer=on_answer, timeout=5.0,
                         reconnect=Backoff(initial_s=0.02, max_s=0.25, total_s=spec.duration_s + 1.0))
    await stream.open()
    if stream.info is not None:
        info.setdefault("version", stream.info.version)
        info.setdefault("kind", stream.info.kind)
    loop = asyncio.get_running_loop()
    delay = start_at - loop.time()
    if delay > 0:
        await asyncio.sleep(delay)
    send = stream.send
    for k in range(n):
        due = start_at + k * period
        wait = due - loop.time()
        if wait > 0:
            await asyncio.sleep(wait)
        late[k] = loop.time() - due
        if stream.state == "closed":
            break
        await send(msgs[k % len(msgs)], k + 1)
    end = loop.time() + period + 0.5
    while loop.time() < end and stream.answered + rejected < stream.sent and stream.state == "open":
        await asyncio.sleep(0.01)
    await stream.close()
    return {"sent": stream.sent, "drops": stream.server_dropped, "reconnects": stream.reconnects,
            "rejected": rejected}


async def _http_session(spec: LoadSpec, plan: Any, samples: Sequence[dict[str, Any]], offset: int,
                        start_at: float, rtt: np.ndarray, late: np.ndarray, info: dict[str, Any]) -> dict[str, Any]:
    n = rtt.shape[0]
    period = 1.0 / spec.rate_hz
    fields = set(plan.channels) - {"q"}
    http = AsyncWrenchClient(spec.url, framing=spec.framing, timeout=5.0, retries=0,
                             max_connections=spec.max_in_flight)
    loop = asyncio.get_running_loop()
    in_flight: set[asyncio.Task[None]] = set()
    counts = {"sent": 0, "drops": 0, "rejected": 0, "reconnects": 0}

    async def one(k: int, sample: dict[str, Any]) -> None:
        t0 = time.perf_counter()
        try:
            est = await http.estimate(spec.robot, sample["q"], version=plan.version,
                                      **{c: v for c, v in sample.items() if c in fields})
        except ClientError:
            counts["rejected"] += 1
            return
        rtt[k] = time.perf_counter() - t0
        info.setdefault("version", est.version)
        info.setdefault("kind", est.kind or "")

    try:
        await asyncio.sleep(max(0.0, start_at - loop.time()))
        for k in range(n):
            due = start_at + k * period
            wait = due - loop.time()
            if wait > 0:
                await asyncio.sleep(wait)
            late[k] = loop.time() - due
            if len(in_flight) >= spec.max_in_flight:
                counts["drops"] += 1
                continue
            task = loop.create_task(one(k, samples[(offset + k) % len(samples)]))
            in_flight.add(task)
            task.add_done_callback(in_flight.discard)
            counts["sent"] += 1
        if in_flight:
            await asyncio.wait(list(in_flight), timeout=period + 0.5)
    finally:
        for task in in_flight:
            task.cancel()
        await http.aclose()
    return counts


async def run_async(spec: LoadSpec, prepared: _Prepared, plan: Any, server_pid: int | None) -> RunResult:
    n = max(1, int(round(spec.duration_s * spec.rate_hz)))
    period = 1.0 / spec.rate_hz
    rtts = [np.full(n, np.nan) for _ in range(spec.sessions)]
    lates = [np.zeros(n) for _ in range(spec.sessions)]
    info: dict[str, Any] = {}
    loop = asyncio.get_running_loop()
    start_at = loop.time() + 0.3 + 0.01 * spec.sessions
    body = _ws_session if spec.transport == "ws" else _http_session
    stride = max(1, len(prepared.samples) // max(1, spec.sessions))
    cpu0 = proc_cpu_s(server_pid) if server_pid else None
    t0 = time.monotonic()
    results = await asyncio.gather(*(body(spec, plan, prepared.samples, i * stride, start_at, rtts[i], lates[i],
                                          info) for i in range(spec.sessions)), return_exceptions=True)
    wall = time.monotonic() - t0 - max(0.0, start_at - loop.time())
    cpu1 = proc_cpu_s(server_pid) if server_pid else None
    notes = [f"session failed: {r!r}" for r in results if isinstance(r, BaseException)]
    ok = [r for r in results if isinstance(r, dict)]
    rtt = np.concatenate(rtts)
    answered = int(np.isfinite(rtt).sum())
    expected = n * spec.sessions
    sent = sum(r["sent"] for r in ok)
    finite_us = rtt[np.isfinite(rtt)] * 1e6
    all_us = np.where(np.isfinite(rtt), rtt * 1e6, np.inf)
    cpu_s = None if cpu0 is None or cpu1 is None else cpu1 - cpu0
    run_wall = max(spec.duration_s, 1e-9)
    p99 = _pct(all_us, 99)
    return RunResult(
        sessions=spec.sessions, rate_hz=spec.rate_hz, duration_s=spec.duration_s, transport=spec.transport,
        framing=spec.framing, expected=expected, sent=sent, answered=answered, missing=expected - answered,
        rejected=sum(r["rejected"] for r in ok), median_us=_pct(all_us, 50), p99_us=p99, p999_us=_pct(all_us, 99.9),
        max_us=float(all_us.max()) if all_us.size else math.nan,
        deadline_misses=int((all_us > period * 1e6).sum()), drops=sum(r["drops"] for r in ok),
        reconnects=sum(r["reconnects"] for r in ok), late_sends=int(sum((lt > period).sum() for lt in lates)),
        server_cpu_pct=None if cpu_s is None else 100.0 * cpu_s / run_wall,
        server_cpu_us_per_sample=None if cpu_s is None or not answered else cpu_s / answered * 1e6,
        period_us=period * 1e6, p99_under_period=bool(p99 < period * 1e6), version=str(info.get("version", "")),
        kind=str(info.get("kind", "")), notes=notes + ([] if wall else []), rtt_us=finite_us)


def _new_loop() -> asyncio.AbstractEventLoop:
    try:
        import uvloop

        return uvloop.new_event_loop()  # type: ignore[no-any-return]
    except ImportError:  # pragma: no cover - uvloop comes with uvicorn[standard]
        return asyncio.new_event_loop()


#: The compiled WebSocket load generator (`make loadgen`): epoll + timerfd, one thread, JSON framing.
WSLOAD = Path(__file__).resolve().parent / "loadgen" / "wsload"


def c_loadgen() -> Path | None:
    """The compiled load generator when it is built, else None."""
    return WSLOAD if WSLOAD.is_file() and os.access(WSLOAD, os.X_OK) else None


def run_c(spec: LoadSpec, sample: dict[str, Any], server_pid: int | None) -> RunResult:
    """One run with the compiled generator: every session sends `sample` (its q and tau or cur) each tick."""
    exe = c_loadgen()
    if exe is None:
        raise ClientError("the compiled load generator is not built: run `make loadgen`")
    u = urlparse(spec.url)
    channels = {k: sample[k] for k in ("q", "tau", "cur") if k in sample}
    body = json.dumps(channels, separators=(",", ":"))[1:-1]
    cmd = [str(exe), u.hostname or "127.0.0.1", str(u.port or 80), spec.robot, str(spec.sessions),
           f"{spec.rate_hz:g}", f"{spec.duration_s:g}", body]
    cpu0 = proc_cpu_s(server_pid) if server_pid else None
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=spec.duration_s + 120)
    cpu1 = proc_cpu_s(server_pid) if server_pid else None
    if out.returncode != 0:
        raise ClientError(f"the compiled load generator failed: {out.stderr.strip() or out.returncode}")
    r = json.loads(out.stdout)
    expected = int(round(spec.duration_s * spec.rate_hz)) * spec.sessions
    period = 1.0 / spec.rate_hz
    cpu_s = None if cpu0 is None or cpu1 is None else cpu1 - cpu0
    answered = int(r["answers"])
    p99 = float(r["rtt_p99_us"])
    return RunResult(
        sessions=spec.sessions, rate_hz=spec.rate_hz, duration_s=spec.duration_s, transport="ws", framing="json",
        expected=expected, sent=int(r["sent"]), answered=answered, missing=max(expected - answered, 0),
        rejected=int(r["errors"]), median_us=float(r["rtt_p50_us"]), p99_us=p99, p999_us=float(r["rtt_max_us"]),
        max_us=float(r["rtt_max_us"]), deadline_misses=int(r["over_period"]), drops=0, reconnects=0,
        late_sends=int(r["own_missed_ticks"]),
        server_cpu_pct=None if cpu_s is None else 100.0 * cpu_s / spec.duration_s,
        server_cpu_us_per_sample=None if cpu_s is None or not answered else cpu_s / answered * 1e6,
        period_us=period * 1e6, p99_under_period=bool(p99 < period * 1e6),
        notes=[f"compiled generator: own tick lateness p99 {r['own_late_p99_us']:.0f} µs, "
               f"{r['own_missed_ticks']} missed ticks, {r['own_cpu_us_per_sample']:.1f} µs CPU per sample; "
               f"service skipped {r['skipped']} samples ({r['skipped_frames']} late)"])


class LoadTester:
    """Runs load-test runs against one service (one client process, one event loop per run).

    engine "c" runs each WebSocket run with the compiled generator (`make loadgen`), "python" with asyncio.
    """

    def __init__(self, url: str, robot: str, rate_hz: float | None = None, *, transport: str = "ws",
                 framing: str = "msgpack", server_pid: int | None = None, seed: int = 0, max_in_flight: int = 4,
                 log: Callable[[str], None] | None = None, engine: str = "python"):
        if engine not in ("python", "c"):
            raise ValueError(f"engine {engine!r}: expected python or c")
        if engine == "c" and transport != "ws":
            raise ValueError("the compiled load generator speaks WebSocket only: drop --http or use --engine python")
        self.engine = engine
        check_loopback(url)
        self.url = url.rstrip("/")
        self.robot = robot
        cls = get_adapter(robot)
        self.rate_hz = float(rate_hz or cls.rate_hz)
        self.transport = transport
        self.framing = framing
        self.server_pid = server_pid if server_pid is not None else find_listener_pid(urlparse(self.url).port or 80)
        self.seed = seed
        self.max_in_flight = max_in_flight
        self.log = log or (lambda msg: None)
        self.prepared = _Prepared(robot, self.rate_hz, 30.0, seed)
        self.plan = self._run(_plan(self.url, robot, self.prepared, framing))
        if self.plan is not None and self.plan.unsupported:
            raise ClientError(f"{robot}: {self.plan.unsupported}")

    @staticmethod
    def _run(coro: Any) -> Any:
        with asyncio.Runner(loop_factory=_new_loop) as runner:  # cancels what is left (keepalive tasks) at the end
            return runner.run(coro)

    def run(self, sessions: int, duration_s: float) -> RunResult:
        spec = LoadSpec(self.url, self.robot, int(sessions), self.rate_hz, float(duration_s), self.transport,
                        self.framing, self.max_in_flight, self.seed)
        if self.engine == "c":
            res = run_c(spec, self.prepared.samples[0], self.server_pid)
            res.version, res.kind = self._model()
        else:
            res = self._run(run_async(spec, self.prepared, self.plan, self.server_pid))
        self.log(f"  {sessions:>3} sessions x {self.rate_hz:g} Hz, {duration_s:g} s: median {res.median_us:,.0f} µs, "
                 f"p99 {res.p99_us:,.0f} µs ({'under' if res.p99_under_period else 'over'} the period)")
        return res

    def _model(self) -> tuple[str, str]:
        """(version, kind) the compiled generator's sessions get: the plan's pin, else the robot's active one."""
        import httpx

        pinned = getattr(self.plan, "version", None)
        try:
            robots = httpx.get(f"{self.url}/v1/robots", timeout=10).json()["robots"]
            entry = next(r for r in robots if r["id"] == self.robot)
        except (httpx.HTTPError, KeyError, StopIteration, ValueError):
            return str(pinned or ""), ""
        if pinned and pinned != entry.get("version"):
            return str(pinned), ""
        return str(entry.get("version", "")), str(entry.get("kind", ""))

    def find_max_sessions(self, limit: int = 64, probe_s: float = 2.0,
                          max_probes: int = 12) -> tuple[int, list[RunResult]]:
        """The largest N (<= limit) whose p99 round trip stays under the sample period; 0 if not even 1."""
        probes: list[RunResult] = []
        cache: dict[int, bool] = {}

        def passes(n: int) -> bool:
            if n not in cache:
                res = self.run(n, probe_s)
                probes.append(res)
                cache[n] = res.p99_under_period and res.missing == 0
            return cache[n]

        good, bad = 0, None
        n = 1
        while len(probes) < max_probes:
            if not passes(n):
                bad = n
                break
            good = n
            if n >= limit:
                break
            n = min(n * 2, limit)
        while bad is not None and bad - good > 1 and len(probes) < max_probes:
            mid = (good + bad) // 2
            if passes(mid):
                good = mid
            else:
                bad = mid
        return good, probes


# --- reports ----------------------------------------------------------------------------------------------------------
def fmt_us(x: float | None) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "n/a"
    if math.isinf(x):
        return "inf"
    return f"{x:,.0f}"


TABLE_COLUMNS = ("sessions", "median µs", "p99 µs", "p99.9 µs", "max µs", "answered / expected", "deadline misses",
                 "drops", "reconnects", "late sends", "server CPU", "CPU µs / sample", "p99 < period")


def table_rows(results: Sequence[RunResult]) -> list[list[str]]:
    rows = []
    for r in sorted(results, key=lambda r: r.sessions):
        cpu = "n/a" if r.server_cpu_pct is None else f"{r.server_cpu_pct:.0f} %"
        rows.append([str(r.sessions), fmt_us(r.median_us), fmt_us(r.p99_us), fmt_us(r.p999_us), fmt_us(r.max_us),
                     f"{r.answered:,} / {r.expected:,}", f"{r.deadline_misses:,}", f"{r.drops:,}", str(r.reconnects),
                     f"{r.late_sends:,}", cpu, fmt_us(r.server_cpu_us_per_sample),
                     "yes" if r.p99_under_period else "**no**"])
    return rows


#: The console table: what fits 100 columns (the JSON and the markdown table keep every column).
CONSOLE_COLUMNS = ("sessions", "p50 µs", "p99 µs", "max µs", "answered", "misses", "drops", "CPU µs/sample",
                   "p99<T")


def console_rows(results: Sequence[RunResult]) -> tuple[list[list[str]], list[str]]:
    """Rows of CONSOLE_COLUMNS, and one note per run for what the table leaves out when it is not zero."""
    rows, notes = [], []
    for r in sorted(results, key=lambda r: r.sessions):
        share = "n/a" if not r.expected else f"{100 * r.answered / r.expected:.1f} %"
        rows.append([str(r.sessions), fmt_us(r.median_us), fmt_us(r.p99_us), fmt_us(r.max_us),
                     share, f"{r.deadline_misses:,}", f"{r.drops:,}", fmt_us(r.server_cpu_us_per_sample),
                     "yes" if r.p99_under_period else "no"])
        extra = [f"p99.9 {fmt_us(r.p999_us)} µs", f"{r.answered:,} / {r.expected:,} answered"]
        if r.reconnects:
            extra.append(f"{r.reconnects} reconnects")
        if r.late_sends:
            extra.append(f"{r.late_sends:,} late sends")
        if r.server_cpu_pct is not None:
            extra.append(f"server CPU {r.server_cpu_pct:.0f} %")
        notes.append(f"{r.sessions} session{'s' if r.sessions != 1 else ''}: " + ", ".join(extra))
    return rows, notes


def markdown_table(results: Sequence[RunResult]) -> str:
    head = "| " + " | ".join(TABLE_COLUMNS) + " |\n|" + "---|" * len(TABLE_COLUMNS) + "\n"
    return head + "".join("| " + " | ".join(r) + " |\n" for r in table_rows(results))


def write_json(path: Path, meta: dict[str, Any], results: Sequence[RunResult], probes: Sequence[RunResult]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    out = dict(meta)
    out["runs"] = [r.row() for r in results]
    out["search"] = [r.row() for r in probes]

    def clean(o: Any) -> Any:
        if isinstance(o, float) and not math.isfinite(o):
            return None if math.isnan(o) else "inf"
        if isinstance(o, dict):
            return {k: clean(v) for k, v in o.items()}
        if isinstance(o, list):
            return [clean(v) for v in o]
        return o

    path.write_text(json.dumps(clean(out), indent=2) + "\n")


def write_histogram(path: Path, results: Sequence[RunResult], title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(8, 4.5))
    finite = [r.rtt_us for r in results if r.rtt_us is not None and r.rtt_us.size]
    if finite:
        lo = max(10.0, float(min(np.min(x) for x in finite)) * 0.8)
        hi = max(float(max(np.max(x) for x in finite)) * 1.2, lo * 10)
        bins = np.geomspace(lo, hi, 80).tolist()
        for r in sorted(results, key=lambda r: r.sessions):
            if r.rtt_us is not None and r.rtt_us.size:
                ax.hist(r.rtt_us, bins=bins, histtype="step", linewidth=1.4,
                        label=f"{r.sessions} session{'s' if r.sessions > 1 else ''} (p99 {fmt_us(r.p99_us)} µs)")
    if results:
        ax.axvline(results[0].period_us, color="k", linestyle="--", linewidth=1, label="sample period")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("round trip per sample (µs)")
    ax.set_ylabel("samples")
    ax.set_title(title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def parse_sessions(text: str) -> list[int | str]:
    """'1,8,max' -> [1, 8, 'max']."""
    out: list[int | str] = []
    for part in text.split(","):
        part = part.strip().lower()
        if not part:
            continue
        if part == "max":
            out.append("max")
        else:
            n = int(part)
            if n < 1:
                raise ValueError("session counts must be >= 1")
            out.append(n)
    if not out:
        raise ValueError("no session counts given")
    return out


def load_test(url: str | None, robot: str, sessions: Sequence[int | str], rate_hz: float | None, duration_s: float, *,
              transport: str = "ws", framing: str = "msgpack", limit: int = 64, probe_s: float = 2.0,
              registry: Path | None = None, delay_ms: float = 0.0, json_path: Path | None = None,
              png_path: Path | None = None, log: Callable[[str], None] | None = None,
              max_in_flight: int = 4, confirm_tries: int = 3, engine: str = "python") -> dict[str, Any]:
    """The whole load test: a loopback service (started in a subprocess unless url is given), the runs, the files."""
    from clients.server import ServerProcess

    log = log or (lambda msg: None)
    server = None
    if url is None:
        server = ServerProcess(registry=registry, delay_ms=delay_ms, max_sessions=max(limit, 64) + 8)
        log(f"starting a service on loopback (delay {delay_ms:g} ms)" if delay_ms else "starting a service on "
            "loopback")
        url = server.start()
    try:
        check_loopback(url)
        tester = LoadTester(url, robot, rate_hz, transport=transport, framing=framing,
                            server_pid=server.pid if server else None, log=log, max_in_flight=max_in_flight,
                            engine=engine)
        log(f"service {url}, robot {robot}, {tester.rate_hz:g} Hz, {transport} ({framing}); server pid "
            f"{tester.server_pid or 'unknown'}")
        results: list[RunResult] = []
        probes: list[RunResult] = []
        max_n: int | None = None
        found = 0
        bracket: tuple[int, int] | None = None
        for entry in sessions:
            if entry == "max":
                log(f"searching the largest N <= {limit} with p99 < {1e6 / tester.rate_hz:,.0f} µs ({probe_s:g} s "
                    "probes)")
                found, probes = tester.find_max_sessions(limit, probe_s)
                # Confirm with full-length runs; if the probes' N does not hold, bisect (bounded) between the
                # largest N a full run held (one of the listed counts, or 0) and the smallest that failed.
                lo = max((r.sessions for r in results if r.p99_under_period), default=0)
                failed = [r.sessions for r in results if not r.p99_under_period]
                failed += [p.sessions for p in probes
                           if p.sessions > found and not (p.p99_under_period and p.missing == 0)]
                hi = min(failed, default=limit + 1)
                n = found if lo < found < hi else ((lo + hi) // 2 if found >= hi and hi - lo > 1 else 0)
                tries = 0
                while n > lo and tries < confirm_tries:
                    res = tester.run(n, duration_s)
                    results.append(res)
                    tries += 1
                    if res.p99_under_period:
                        lo = n
                    else:
                        hi = n
                    n = (lo + hi) // 2 if hi - lo > 1 else 0
                max_n = lo
                bracket = (lo, hi)
            else:
                results.append(tester.run(int(entry), duration_s))
        period_us = 1e6 / tester.rate_hz
        if max_n is None:
            verdict = ""
        elif max_n == 0:
            verdict = (f"no N keeps p99 under the {period_us:,.0f} µs sample period over a {duration_s:g} s run"
                       + (f" (the {probe_s:g} s probes reached {found})" if found else ""))
        else:
            hi = bracket[1] if bracket else max_n + 1
            verdict = (f"largest N with p99 under the {period_us:,.0f} µs sample period: {max_n} sessions over "
                       f"{duration_s:g} s runs" + (f" ({hi} did not hold" if hi <= limit else " (the limit")
                       + (f"; the {probe_s:g} s probes reached {found})" if found != max_n else ")"))
        meta = {"robot": robot, "rate_hz": tester.rate_hz, "transport": transport, "framing": framing,
                "duration_s": duration_s, "url": url, "server_started_here": server is not None,
                "artificial_delay_ms": delay_ms, "version": results[0].version if results else "",
                "kind": results[0].kind if results else "", "max_sessions": max_n, "search_found": found,
                "verdict": verdict,
                "limit": limit, "probe_s": probe_s, "plan_notes": list(tester.plan.notes) if tester.plan else [],
                "machine": f"{os.cpu_count()} cores", "load_average": list(os.getloadavg())}
        if json_path is not None:
            write_json(json_path, meta, results, probes)
        if png_path is not None and results:
            write_histogram(png_path, results, f"{robot} at {tester.rate_hz:g} Hz, {transport}: round trip per "
                                               "sample")
        return {"meta": meta, "results": results, "probes": probes}
    finally:
        if server is not None:
            server.stop()
