"""Cross-session batching in one process: server CPU per estimated sample, window 0 against the default.

    .venv/bin/python benchmarks/bench_batching.py [--seconds 3] [--rounds 2] [--sessions 8]

No sockets and no deadline: N lossless sessions (`StreamSession.sample_async`, the streaming estimate path:
checks, the batcher, the answer) of iiwa7, each fed 1 kHz of the same sample by a driver on the service's
event loop (uvloop) whose ticks come from the batcher's own microsecond timer. "in phase": the N samples of a
tick together; "staggered": session k's samples at k/N of the period. Four configurations: no batching
(`batch_models: none`), window 0 and the default window batching every stateless model (`stateless`), and the
defaults (`measured`: only models whose batch measurably saves time). Each row: this process's CPU time per
sample (time.process_time: descheduling by other processes on the shared machine adds no CPU time), the
samples' time from the tick to the answer (p50 / p99), the mean batch size and window wait. The transport's
own cost is in bench_streaming.py (`--batching`: the same comparison over WebSockets).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from service.api.session import StreamSession  # noqa: E402
from service.api.settings import Settings  # noqa: E402
from service.api.state import ServiceState  # noqa: E402
from service.api.ticktimer import TickTimer  # noqa: E402
from service.bundles.registry import Registry  # noqa: E402

Q = [0.3, 0.6, -0.4, -1.2, 0.5, 0.8, 0.1]
TAU = [1.0, -20.0, 2.0, 6.0, -5.0, 1.5, 0.2]


async def one_run(version: str, window_us: float, models: str, sessions: int, seconds: float,
                  staggered: bool) -> dict:
    settings = Settings.model_validate({"preload": False, "batch_window_us": window_us, "batch_models": models})
    state = ServiceState(settings, Registry(ROOT / "models", None))
    hello = {"type": "hello", "version": version, "rate_hz": 1000, "deadline_s": 0}
    ss = [StreamSession(state, "iiwa7", hello, "websocket") for _ in range(sessions)]
    for s in ss:  # warm up each session's path (first estimates allocate)
        s.sample({"seq": 0, "q": Q, "tau": TAU}, time.perf_counter())
    loop = asyncio.get_running_loop()
    queues: list[asyncio.Queue] = [asyncio.Queue() for _ in ss]
    latency: list[float] = []

    async def worker(s: StreamSession, q: asyncio.Queue) -> None:
        while True:
            item = await q.get()
            if item is None:
                return
            seq, t_tick = item
            await s.sample_async({"seq": seq, "q": Q, "tau": TAU}, t_tick)
            latency.append(time.perf_counter() - t_tick)

    workers = [asyncio.ensure_future(worker(s, q)) for s, q in zip(ss, queues, strict=True)]
    period = 1e-3
    n_ticks = int(seconds / period)
    offsets = [k * period / sessions if staggered else 0.0 for k in range(sessions)]
    schedule = sorted((i * period + offsets[k], k, i) for i in range(n_ticks) for k in range(sessions))
    fired = asyncio.Event()
    timer = TickTimer(loop, fired.set)
    b = ss[0].batcher
    assert b is not None
    b0, s0, f0 = b.batches, b.batched_samples, b.flushes
    cpu0 = time.process_time()
    t0 = time.perf_counter() + 0.01
    j = 0
    while j < len(schedule):
        due = t0 + schedule[j][0]
        delay = due - time.perf_counter()
        if delay > 0:
            fired.clear()
            timer.arm(delay)
            await fired.wait()
        now = time.perf_counter()
        while j < len(schedule) and t0 + schedule[j][0] <= now:  # every sample due by now, in order
            _, k, i = schedule[j]
            queues[k].put_nowait((i + 1, t0 + schedule[j][0]))
            j += 1
    for q in queues:
        q.put_nowait(None)
    await asyncio.gather(*workers)
    cpu = time.process_time() - cpu0
    timer.close()
    n = len(latency)
    latency.sort()
    flushes = b.flushes - f0
    out = {"model": version, "window_us": window_us, "models": models, "batched": b.active,
           "mode": "staggered" if staggered else "in phase",
           "sessions": sessions, "samples": n, "cpu_us_per_sample": cpu / n * 1e6,
           "latency_p50_us": latency[n // 2] * 1e6, "latency_p99_us": latency[int(n * 0.99)] * 1e6,
           "mean_batch": (n / flushes) if flushes else 1.0, "batches": b.batches - b0,
           "batched_samples": b.batched_samples - s0, "loadavg_1m": os.getloadavg()[0]}
    for s in ss:
        s.close()
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--sessions", type=int, default=8)
    args = ap.parse_args()
    import uvloop

    default_us = Settings().batch_window_us
    rows = []
    for rnd in range(args.rounds):
        for version in ("pfem-1", "static-dnn-1"):
            for staggered in (False, True):
                for window_us, models in ((0.0, "none"), (0.0, "stateless"), (default_us, "stateless"),
                                          (default_us, "measured")):
                    r = uvloop.run(one_run(version, window_us, models, args.sessions, args.seconds, staggered))
                    r["round"] = rnd
                    rows.append(r)
                    print(json.dumps(r), flush=True)
    out = ROOT / "runs" / "bench_batching.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"rows": rows}, indent=1))
    print("\n| window µs, models | model | clients | samples | CPU µs/sample | tick to answer p50 / p99 µs "
          "| mean batch | load |")
    print("|---:|---|---|---:|---:|---:|---:|---:|")
    for r in rows:
        batched = "" if r["batched"] else " (not batched)"
        print(f"| {r['window_us']:g}, {r['models']}{batched} | {r['model']} | {r['mode']} | {r['samples']} | "
              f"{r['cpu_us_per_sample']:.1f} | "
              f"{r['latency_p50_us']:,.0f} / {r['latency_p99_us']:,.0f} | {r['mean_batch']:.2f} | "
              f"{r['loadavg_1m']:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
