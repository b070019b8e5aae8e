"""Controller step time through a service crash and restart (issue 6: "the controller never blocks longer than its
period"): `python benchmarks/bench_restart.py [--seconds 6.5] [--no-record]`.

Two simulated controllers (heavy6 at 50 Hz, iiwa7 at 1 kHz) replay their digital twin through their adapters
against a real service (uvicorn subprocess, the shipped bundles); 0.8 s in, the service is killed (no goodbye) and
a fresh process is started on the same port. Reported per controller: the adapter's step time (wall clock, and the
CPU time of the control thread inside the step: the part the adapter itself costs), steps longer than a period,
the gap the adapter reported and how its answers were marked while the service was gone. The tests check the
behaviour (reconnect, gap, invalid-not-zero); the timing is measured here, where a loaded machine is reported
instead of failing a test.
"""

from __future__ import annotations

import argparse
import os
import shutil
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.results import command_line, write_section  # noqa: E402
from clients.adapters import Heavy6Adapter, IiwaAdapter  # noqa: E402
from clients.server import ServerProcess  # noqa: E402
from clients.sim import SimulatedController, contact_start, twin_recording  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=6.5, help="control-loop duration per controller")
    ap.add_argument("--kill-after", type=float, default=0.8, help="seconds before the service is killed")
    ap.add_argument("--no-record", action="store_true", help="print only; do not write RESULTS.md")
    args = ap.parse_args(argv)

    with tempfile.TemporaryDirectory() as tmp:
        registry = Path(tmp) / "models"
        shutil.copytree(REPO / "models", registry, ignore=shutil.ignore_patterns(".lock"))
        port = _free_port()
        first, second = ServerProcess(registry=registry, port=port), ServerProcess(registry=registry, port=port)
        first.start()
        adapters = {"heavy6": Heavy6Adapter(first.url), "iiwa7": IiwaAdapter(first.url)}
        runs: dict[str, object] = {}
        logs: dict[str, list] = {k: [] for k in adapters}
        try:
            for a in adapters.values():
                a.__enter__()

            def drive(robot: str) -> None:
                rec = twin_recording(robot)
                ctl = SimulatedController(adapters[robot], rec, start_s=contact_start(rec))
                runs[robot] = ctl.run(args.seconds, on_tick=lambda k, row, out, r=robot:
                                      logs[r].append((time.monotonic(), out)))

            threads = [threading.Thread(target=drive, args=(r,), daemon=True) for r in adapters]
            for th in threads:
                th.start()
            time.sleep(args.kill_after)
            t_kill = time.monotonic()
            first.kill()
            time.sleep(0.3)
            second.start()
            t_up = time.monotonic()
            for th in threads:
                th.join(args.seconds + 30)
        finally:
            for a in adapters.values():
                a.__exit__(None, None, None)
            first.kill()
            second.stop()

    rows = []
    for robot, adapter in adapters.items():
        run = runs[robot]
        period = adapter.period
        wall_us, cpu_us = run.step_s * 1e6, run.step_cpu_s * 1e6  # type: ignore[attr-defined]
        down = [o for t, o in logs[robot] if t_kill + adapter.policy.hold_s + 0.1 < t < t_up - 0.1]
        gap = adapter.gaps[0] if adapter.gaps else None
        rows.append([
            robot, f"{adapter.rate:g}", f"{period * 1e6:,.0f}",
            f"{np.median(wall_us):,.0f}", f"{np.percentile(wall_us, 99):,.0f}", f"{np.percentile(wall_us, 99.9):,.0f}",
            f"{wall_us.max():,.0f}", f"{np.median(cpu_us):,.0f}", f"{np.percentile(cpu_us, 99.9):,.0f}",
            f"{int((run.step_s > period).sum())} / {run.n}",  # type: ignore[attr-defined]
            f"{gap.duration_s:.2f} s ({t_up - t_kill:.2f} s down)" if gap else "none",
            f"{sum(o.status == 'invalid' and o.wrench is None for o in down)} / {len(down)}",
        ])
    head = ["controller", "Hz", "period µs", "step median µs", "p99", "p99.9", "max", "CPU median µs", "CPU p99.9",
            "steps > period", "gap reported", "invalid (no value) while down"]
    table = "\n".join(["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
                      + ["| " + " | ".join(r) + " |" for r in rows])
    load = os.getloadavg()[0]
    body = (f"Two simulated controllers against a real service (shipped bundles) that is killed {args.kill_after:g} s "
            f"in and restarted on the same port; {args.seconds:g} s of control loop each. Step: one `adapter.step` "
            "(wall clock includes the OS's preemptions; CPU is the control thread's own time in the step). "
            f"1-min load average {load:.1f} on {os.cpu_count()} cores.\n\n{table}\n")
    print(body)
    if not args.no_record:
        write_section("restart", "Controller step time through a service restart", command_line(), body)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
