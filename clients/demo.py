"""`wrench demo`: controller -> adapter -> service -> adapter, live, against a running service.

A simulated controller (the digital twin's recording of the robot, or a recording file, replayed in real time
at the robot's rate) steps the robot's adapter every cycle; the adapter streams to the service and answers the
judged estimate; the demo shows the estimated and the true wrench side by side (a rich live table, refreshed
a few times a second from the main thread, never from the control loop) and, with --plot, writes the two over
time to a PNG.
"""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console, Group
from rich.live import Live
from rich.table import Table
from rich.text import Text

from clients.adapters import get_adapter
from clients.http import WrenchClient
from clients.sim import (
    DEFAULT_EFFECTS,
    ControllerRun,
    SimulatedController,
    contact_start,
    payload_of,
    twin_recording,
)
from clients.types import AXES

STATUS_STYLE = {"fresh": "green", "stale": "yellow", "invalid": "red"}
CONTACT_STYLE = {"none": "dim", "contact": "yellow", "collision": "bold red", "unknown": "red"}


def _axes_for(robot: str) -> list[int]:
    return [0, 1] if robot == "continuum" else list(range(6))


def _live_view(ctl: SimulatedController, adapter: Any, robot: str, t_start: float, duration: float) -> Group:
    latest = ctl.latest
    table = Table(title=f"{robot}: estimated vs true wrench (flange)", expand=False)
    for col in ("axis", "estimated", "true", "error"):
        table.add_column(col, justify="right")
    status = Text("waiting for the first cycle")
    if latest is not None:
        k, row, out = latest
        truth = ctl.truth[row]
        est = out.wrench.as_tuple() if out.wrench is not None else (math.nan,) * 6
        unit = ("N", "N", "N", "N·m", "N·m", "N·m")
        for i in _axes_for(robot):
            e, t = est[i], truth[i]
            table.add_row(AXES[i], f"{e:9.2f} {unit[i]}" if math.isfinite(e) else "—",
                          f"{t:9.2f} {unit[i]}" if math.isfinite(t) else "—",
                          f"{e - t:+8.2f}" if math.isfinite(e) and math.isfinite(t) else "—")
        elapsed = time.monotonic() - t_start
        status = Text.assemble(
            (f"t {elapsed:5.1f} / {duration:g} s  cycle {k + 1}  ", ""),
            (f"{out.status}", STATUS_STYLE[out.status]), ("  contact: ", ""),
            (out.contact, CONTACT_STYLE[out.contact]), ("  STOP" if out.stop else "", "bold red"),
            (f"  age {out.age_s * 1e3:.1f} ms" if math.isfinite(out.age_s) else "", ""),
            (f"  rtt {out.latency_s * 1e3:.2f} ms" if math.isfinite(out.latency_s) else "", ""),
            (f"  model {out.version}" if out.version else "", "cyan"),
            (f"  reconnects {adapter.total_reconnects}", ""),
            (f"  gaps {len(adapter.gaps)}", ""),
        )
        if out.reason:
            status.append(f"\n{out.reason}", style="dim")
        if out.degraded:
            status.append(f"\ndegraded: {out.degraded}", style="yellow")
    return Group(table, status)


def plot_run(run: ControllerRun, robot: str, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    axes = _axes_for(robot)
    fig, axs = plt.subplots(len(axes), 1, figsize=(9, 1.6 * len(axes) + 1), sharex=True)
    axs = np.atleast_1d(axs)
    invalid = run.status == 2
    stale = run.status == 1
    for ax, i in zip(axs, axes, strict=True):
        ax.plot(run.t, run.truth[:, i], color="k", linewidth=1.2, label="true")
        ax.plot(run.t, run.estimate[:, i], color="tab:blue", linewidth=0.9, label="estimated")
        ax.set_ylabel(AXES[i] + (" (N)" if i < 3 else " (N·m)"), fontsize=8)
        for mask, color in ((stale, "gold"), (invalid, "tab:red")):
            if mask.any():
                ax.fill_between(run.t, 0, 1, where=mask, transform=ax.get_xaxis_transform(), color=color, alpha=0.15,
                                linewidth=0)
        ax.grid(alpha=0.3)
    axs[0].legend(fontsize=8, loc="upper right")
    axs[0].set_title(title + "  (yellow: stale, red: invalid)", fontsize=9)
    axs[-1].set_xlabel("controller time (s)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_demo(robot: str, url: str, duration_s: float, *, plot: Path | None = None, recording: Path | None = None,
             scenario: str | None = None, seed: int = 0, effects: str | None = DEFAULT_EFFECTS, transport: str = "ws",
             framing: str = "msgpack", start: str = "contact", live: bool = True,
             console: Console | None = None) -> dict[str, Any]:
    """Run the loop for duration_s; print live; returns the summary (and writes the plot)."""
    console = console or Console()
    with WrenchClient(url, timeout=2.0, retries=0) as http:
        if not http.healthy():
            raise ConnectionError(f"no wrench service answers at {url}: start one with `make run` (or `wrench serve`)")
    cls = get_adapter(robot)
    if recording is not None:
        from service.recordings import load_recording

        rec = load_recording(recording)
        source = str(recording)
    else:
        with console.status(f"digital twin: generating {robot}'s scenario"):
            rec = twin_recording(robot, scenario=scenario, seed=seed, effects=effects)
        name = rec.scenario.get("name") if isinstance(rec.scenario, dict) else rec.scenario  # continuum: its spec
        source = f"digital twin ({name or scenario}, seed {seed}, effects {effects or 'none'})"
    start_s = contact_start(rec) if start == "contact" else float(rec.t[0]) + float(start)
    adapter = cls(url, framing=framing, transport=transport, payload=payload_of(rec))  # type: ignore[arg-type]
    ctl = SimulatedController(adapter, rec, start_s=start_s)
    console.print(f"[bold]{robot}[/bold] controller at {adapter.rate:g} Hz, replaying {source} from t = "
                  f"{start_s:.1f} s; service {url} ({transport}, {framing})")
    info = adapter.start(wait_s=5.0)
    if info is not None:
        console.print(f"session {info.session_id}: model {info.version} ({info.kind}), frame {info.frame}, channels "
                      f"{', '.join(info.channels)}")
    elif adapter.problem:
        console.print(f"[yellow]no session yet:[/yellow] {adapter.problem}")
    if adapter.degraded:
        console.print(f"[yellow]degraded:[/yellow] {adapter.degraded}")
    result: dict[str, ControllerRun] = {}
    stop = threading.Event()

    def control_loop() -> None:
        result["run"] = ctl.run(duration_s, stop=stop)

    thread = threading.Thread(target=control_loop, name=f"{robot}-controller", daemon=True)
    t_start = time.monotonic()
    thread.start()
    try:
        if live:
            with Live(_live_view(ctl, adapter, robot, t_start, duration_s), console=console,
                      refresh_per_second=4, transient=False) as view:
                while thread.is_alive():
                    thread.join(0.25)
                    view.update(_live_view(ctl, adapter, robot, t_start, duration_s))
            console.print()
        else:
            thread.join(duration_s + 30)
    except KeyboardInterrupt:
        stop.set()
        thread.join(5)
    finally:
        stop.set()
        adapter.stop()
    run = result["run"]
    summary = run.summary()
    summary.update({"robot": robot, "source": source, "reconnects": adapter.total_reconnects, "gaps": len(adapter.gaps),
                    "dropped_local": adapter.stats.dropped_local, "degraded": adapter.degraded,
                    "version": info.version if info else None, "problem": adapter.problem})
    table = Table(title=f"{robot} demo: {summary['cycles']} cycles at {adapter.rate:g} Hz")
    for col in ("fresh", "stale", "invalid", "stop", "step median / max µs", "steps > period", "reconnects",
                "gaps"):
        table.add_column(col, justify="right")
    table.add_row(str(summary["fresh"]), str(summary["stale"]), str(summary["invalid"]), str(summary["stop"]),
                  f"{summary['step_median_us']:.0f} / {summary['step_max_us']:.0f}", str(summary["steps_over_period"]),
                  str(summary["reconnects"]), str(summary["gaps"]))
    console.print(table)
    axes = _axes_for(robot)
    console.print("RMSE estimated - true (fresh and stale answers): " + ", ".join(
        f"{AXES[i]} {summary['rmse'][i]:.2f}" for i in axes))
    for phase, label in (("free", "free motion"), ("contact", "in contact")):
        if summary[f"answered_{phase}"]:
            console.print(f"  {label} ({summary[f'answered_{phase}']} answers): " + ", ".join(
                f"{AXES[i]} {summary[f'rmse_{phase}'][i]:.2f}" for i in axes))
    if plot is not None:
        plot_run(run, robot, plot, f"{robot}: estimated vs true wrench, {source}")
        console.print(f"wrote {plot}")
    return summary
