"""`wrench demo` and `wrench loadtest` (registered on the `wrench` command line by `register(app)`)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

DEFAULT_URL = "http://127.0.0.1:8000"  # where `make run` serves (clients.http.DEFAULT_URL; not imported: keep it light)


def demo(
    robot: Annotated[str, typer.Option("--robot", help="iiwa7, iiwa14, heavy6, psm, lwr4, continuum, panda, ur5")]
    = "iiwa7",
    url: Annotated[str, typer.Option("--url", help="the running service (make run starts one here)")] = DEFAULT_URL,
    duration: Annotated[float, typer.Option("--duration", help="seconds of control loop")] = 10.0,
    plot: Annotated[Path | None, typer.Option("--plot", help="write estimated vs true over time to this PNG")] = None,
    recording: Annotated[Path | None, typer.Option("--recording", help="replay this recording instead of the "
                                                                       "digital twin")] = None,
    scenario: Annotated[str | None, typer.Option("--scenario", help="twin scenario (default: the robot's)")] = None,
    effects: Annotated[str, typer.Option("--effects", help='effects of the twin that plays the robot '
                                               '("none": the ideal model)')] = "@realistic",
    seed: Annotated[int, typer.Option("--seed")] = 0,
    start: Annotated[str, typer.Option("--start", help="'contact' (where the contact begins) or seconds into the "
                                                       "recording")] = "contact",
    http: Annotated[bool, typer.Option("--http", help="one-shot HTTP per cycle instead of a WebSocket session")]
    = False,
    framing: Annotated[str, typer.Option("--framing", help="msgpack or json")] = "msgpack",
    live: Annotated[bool, typer.Option(help="live table (--no-live: summary only)")] = True,
) -> None:
    """Run controller -> adapter -> service -> adapter against a running service; show estimated vs true wrench."""
    from rich.console import Console

    from clients.demo import run_demo

    console = Console()
    try:
        run_demo(robot, url, duration, plot=plot, recording=recording, scenario=scenario, seed=seed, effects=effects,
                 transport="http" if http else "ws", framing=framing, start=start, live=live, console=console)
    except (ConnectionError, ValueError) as exc:
        console.print(f"[red]error:[/red] {exc}")
        raise typer.Exit(code=2) from None


def loadtest(
    robot: Annotated[str, typer.Option("--robot", help="the robot whose controllers are simulated")] = "iiwa7",
    sessions: Annotated[str, typer.Option("--sessions", help="session counts, comma-separated; 'max' searches the "
                                                             "largest N with p99 under the period")] = "1,8,max",
    rate: Annotated[float | None, typer.Option("--rate", help="samples per second per session (default: the "
                                                              "robot's rate)")] = None,
    duration: Annotated[float, typer.Option("--duration", help="seconds per run")] = 10.0,
    http: Annotated[bool, typer.Option("--http", help="one-shot HTTP requests instead of WebSocket sessions")]
    = False,
    url: Annotated[str | None, typer.Option("--url", help="a service on loopback (default: start one in a "
                                                          "subprocess)")] = None,
    framing: Annotated[str, typer.Option("--framing", help="msgpack or json")] = "msgpack",
    limit: Annotated[int, typer.Option("--limit", help="most sessions the search tries")] = 64,
    probe: Annotated[float, typer.Option("--probe", help="seconds per search probe")] = 2.0,
    delay_ms: Annotated[float, typer.Option("--delay-ms", help="artificial delay of the service it starts (checks "
                                                               "the figures)")] = 0.0,
    registry: Annotated[Path | None, typer.Option("--registry", help="bundle registry of the service it starts")]
    = None,
    json_out: Annotated[Path | None, typer.Option("--json", help="results JSON (default runs/loadtest/"
                                                                 "<robot>-<transport>.json)")] = None,
    png: Annotated[Path | None, typer.Option("--png", help="latency histogram PNG (default beside the JSON)")] = None,
    engine: Annotated[str, typer.Option("--engine", help="auto (the compiled generator when `make loadgen` built "
                                                         "it, for WebSocket runs), c or python")] = "auto",
) -> None:
    """N concurrent simulated controllers against a service on loopback: round trip, misses, drops, server CPU."""
    from rich.console import Console
    from rich.table import Table

    from clients.errors import ClientError
    from clients.loadtest import CONSOLE_COLUMNS, console_rows, load_test, parse_sessions

    console = Console()
    transport = "http" if http else "ws"
    if url is not None and delay_ms:
        console.print("[red]error:[/red] --delay-ms applies to the service the load test starts; drop --url")
        raise typer.Exit(code=2)
    if engine not in ("auto", "c", "python"):
        console.print(f"[red]error:[/red] --engine {engine!r}: use auto, c or python")
        raise typer.Exit(code=2)
    from clients.loadtest import c_loadgen

    if engine == "c" and (http or c_loadgen() is None):
        console.print("[red]error:[/red] --engine c needs WebSocket runs (no --http) and `make loadgen` first")
        raise typer.Exit(code=2)
    if engine == "auto":
        engine = "c" if not http and c_loadgen() is not None else "python"
    if engine == "c":
        framing = "json"  # the compiled generator speaks JSON
    json_path = json_out or Path("runs/loadtest") / f"{robot}-{transport}.json"
    png_path = png or json_path.with_suffix(".png")
    try:
        out = load_test(url, robot, parse_sessions(sessions), rate, duration, transport=transport, framing=framing,
                        limit=limit, probe_s=probe, registry=registry, delay_ms=delay_ms, json_path=json_path,
                        png_path=png_path, log=lambda msg: console.print(msg, highlight=False), engine=engine)
    except (ClientError, ValueError, RuntimeError) as exc:
        console.print(f"[red]error:[/red] {exc}")
        raise typer.Exit(code=2) from None
    meta = out["meta"]
    console.print(f"loadtest {robot} at {meta['rate_hz']:g} Hz per session, {transport} ({framing}), "
                  f"{duration:g} s runs; model {meta['version']} ({meta['kind']})", highlight=False)
    table = Table(box=None, pad_edge=False, header_style="bold")  # fits 100 columns even for 7-digit values
    for col in CONSOLE_COLUMNS:
        table.add_column(col, justify="right", no_wrap=True)
    rows, notes = console_rows(out["results"])
    for row in rows:
        table.add_row(*row)
    console.print(table)
    for note in notes:
        console.print(f"  {note}", highlight=False)
    if meta["verdict"]:
        console.print(f"[bold]{meta['verdict']}[/bold]")
    console.print(f"wrote {json_path} and {png_path}")


def register(app: typer.Typer) -> None:
    """Add `demo` and `loadtest` to the `wrench` command line."""
    app.command("demo")(demo)
    app.command("loadtest")(loadtest)
