"""The `wrench` command line (typer). Sub-commands are grouped by what they act on."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from service.errors import WrenchError

app = typer.Typer(no_args_is_help=True, add_completion=False, help="Sensorless contact-wrench estimation.")
import_app = typer.Typer(no_args_is_help=True, help="Turn what users already record into recordings.")
app.add_typer(import_app, name="import")
console = Console()


def _fail(exc: WrenchError) -> None:
    console.print(f"[red]error:[/red] {exc}")
    raise typer.Exit(code=2)


def _usage(message: str) -> None:
    """A bad argument: one line naming the fix, exit code 2 (before any work)."""
    console.print(f"[red]error:[/red] {message}", soft_wrap=True)
    raise typer.Exit(code=2)


def check_output_path(out: Path, option: str = "--out", suffixes: tuple[str, ...] = (".parquet", ".pq", ".csv"),
                      ) -> None:
    """Refuse an output file that cannot be written, before any work: its type by suffix, then its folder."""
    if out.suffix.lower() not in suffixes:
        _usage(f"{option} {out}: use a {' or '.join(dict.fromkeys(s for s in suffixes if s != '.pq'))} file name")
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        _usage(f"{option} {out}: the folder {parent} does not exist; create it first (mkdir -p {parent})")
    if out.is_dir():
        _usage(f"{option} {out} is a folder; name a file inside it")
    import os

    if not os.access(parent, os.W_OK):
        _usage(f"{option} {out}: the folder {parent} is not writable; choose another folder")


@app.command()
def robots(as_json: Annotated[bool, typer.Option("--json", help="machine-readable output")] = False) -> None:
    """List the shipped robots with DoF, joint types and sensing mode."""
    from service.robots import get_robot, list_robot_ids

    rows = [get_robot(rid).summary() for rid in list_robot_ids()]
    if as_json:
        typer.echo(json.dumps(rows, indent=2))
        return
    table = Table(title="robots")
    for col in ("id", "name", "dof", "joints", "sensing", "mass kg", "payload kg"):
        table.add_column(col)
    for r in rows:
        joints = "".join("P" if t == "prismatic" else "R" for t in r["joint_types"])  # type: ignore[union-attr]
        sensing = str(r["sensing"]) + (" + F/T" if r["ft_sensor"] else "")
        table.add_row(str(r["id"]), str(r["name"]), str(r["dof"]), joints, sensing, str(r["mass_kg"]),
                      str(r["max_payload_kg"]))
    console.print(table)


@import_app.command("bag")
def import_bag_cmd(
    path: Annotated[Path, typer.Argument(help="ROS 1 .bag file or ROS 2 bag directory (sqlite3 or MCAP)")],
    robot_id: Annotated[str, typer.Option("--robot", help="robot id or description path")],
    out: Annotated[Path, typer.Option("--out", help="recording to write (.parquet or .csv)")],
    joints: Annotated[str, typer.Option("--joints", help="sensor_msgs/JointState topic")] = "/joint_states",
    wrench: Annotated[str | None, typer.Option("--wrench", help="geometry_msgs/WrenchStamped topic")] = None,
    effort_is_current: Annotated[bool, typer.Option(help="JointState effort carries motor currents (A)")] = False,
    wrench_frame: Annotated[str, typer.Option(help="flange: ground-truth f_*/m_*; sensor: ft_* channels")] = "flange",
    time_source: Annotated[str, typer.Option(help="auto, header or bag")] = "auto",
    max_wrench_gap: Annotated[float | None, typer.Option(help="largest wrench gap to interpolate over, s")] = None,
) -> None:
    """Import a ROS bag's joint states (and optional ground-truth wrench) as a recording."""
    from service.importers.bag import import_bag
    from service.recordings import save_recording

    check_output_path(out)

    try:
        rec = import_bag(path, robot_id, joints_topic=joints, wrench_topic=wrench, wrench_frame=wrench_frame,
                         effort_is_current=effort_is_current, time_source=time_source,
                         max_wrench_gap_s=max_wrench_gap)
        save_recording(rec, out)
    except WrenchError as exc:
        _fail(exc)
    console.print(f"wrote {out}: {rec.n_samples} samples, {rec.dof} joints")


@import_app.command("table")
def import_table_cmd(
    map_path: Annotated[Path, typer.Argument(metavar="MAP.yaml", help="column map (see docs/recordings.md)")],
    robot_id: Annotated[str, typer.Option("--robot", help="robot id or description path")],
    out: Annotated[Path, typer.Option("--out", help="recording to write (.parquet or .csv)")],
    data_dir: Annotated[Path | None, typer.Option("--data-dir", help="folder that ${DATA} in the map's paths "
                                                                     "names")] = None,
) -> None:
    """Import whitespace/CSV/Parquet tables (one or several files, joined) as a recording, by a column map."""
    from service.importers.table import load_map, table_recording

    if out.suffix.lower() not in (".parquet", ".pq", ".csv"):
        console.print(f"[red]error:[/red] --out {out}: use a .parquet or .csv file name")
        raise typer.Exit(code=2)
    if data_dir is not None and not data_dir.is_dir():
        console.print(f"[red]error:[/red] --data-dir {data_dir} is not a directory")
        raise typer.Exit(code=2)
    check_output_path(out)
    try:
        rec, episodes = table_recording(load_map(map_path), map_path, robot_id, out, data_dir=data_dir)
    except WrenchError as exc:
        _fail(exc)
    for episode in episodes:
        lost = [loss.describe() for loss in episode.losses if loss.lost]
        if lost:
            console.print(f"{episode.name}: join kept {episode.n_rows} rows; " + "; ".join(lost))
    console.print(f"wrote {out}: {rec.n_samples} samples, {rec.dof} joints, {len(episodes)} episode(s)"
                  + (f", wrench given in {rec.wrench_source_frame} axes" if rec.wrench is not None else ""))


@app.command()
def sim(
    scenario_name: Annotated[str, typer.Argument(metavar="SCENARIO", help="scenario (see --list)")] = "",
    robot_id: Annotated[str | None, typer.Option("--robot", help="robot id or description path")] = None,
    effects: Annotated[str | None, typer.Option("--effects", help='e.g. "coulomb(j2=1.2),base_tilt(deg=1.5)", '
                                                                  '"@realistic", "@random:7"')] = None,
    n: Annotated[int | None, typer.Option("--n", help="size; its meaning is per scenario (see --list)")] = None,
    seed: Annotated[int, typer.Option("--seed")] = 0,
    out: Annotated[Path | None, typer.Option("--out", help="recording to write (.parquet or .csv)")] = None,
    list_: Annotated[bool, typer.Option("--list", help="list scenarios and effects")] = False,
) -> None:
    """Simulate one paper's data-collection protocol on the digital twin and write a recording."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from service.recordings import save_recording
    from service.robots import get_robot
    from service.sim.effects import EFFECTS, parse_effects
    from service.sim.scenarios import get_scenarios

    scenarios = get_scenarios()
    if list_ or not scenario_name:
        table = Table(title="scenarios")
        for col in ("scenario", "default robot", "--n means (default)", "protocol"):
            table.add_column(col)
        for s in scenarios.values():
            table.add_row(s.name, s.default_robot, f"{s.n_means} ({s.default_n})", s.help)
        console.print(table)
        eff = Table(title="effects")
        for col in ("effect", "stage", "parameters"):
            eff.add_column(col)
        for name, cls in sorted(EFFECTS.items()):
            eff.add_row(name, cls.stage.name.lower(), "; ".join(f"{k}: {v}" for k, v in cls.units.items()))
        console.print(eff)
        return
    if scenario_name not in scenarios:
        console.print(f"[red]error:[/red] unknown scenario {scenario_name!r}; known: {', '.join(scenarios)}")
        raise typer.Exit(code=2)
    if out is None:
        console.print("[red]error:[/red] --out FILE is required (.parquet or .csv)")
        raise typer.Exit(code=2)
    sc = scenarios[scenario_name]
    if n is not None and n < 1:
        _usage(f"--n {n}: use a positive number ({sc.name}: --n is {sc.n_means}, default {sc.default_n})")
    check_output_path(out)
    try:
        robot = get_robot(robot_id or sc.default_robot) if sc.default_robot != "continuum" or robot_id else None
        effect_list = parse_effects(effects, robot) if robot is not None else effects
        with Progress(TextColumn(f"{sc.name}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                      console=console, transient=False) as bar:
            task = bar.add_task(sc.name, total=None)

            def progress(done: int, total: int) -> None:
                bar.update(task, completed=done, total=total)

            rec = sc.generate(robot, sc.default_n if n is None else n, seed, effect_list, progress)  # type: ignore[arg-type]
        save_recording(rec, out)
    except WrenchError as exc:
        _fail(exc)
    console.print(f"wrote {out}: {rec.n_samples:,} samples, robot {rec.robot}, effects {rec.effects or 'none'}")


def _register_subcommands() -> None:
    """Attach the sub-command groups that live beside their code (each imports heavy modules lazily)."""
    import importlib

    groups = [
        ("service.robots.cli", "app", "robot"),  # wrench robot show|init (and `wrench robot ID`)
        ("service.bundles.cli", "app", "bundle"),  # wrench bundle inspect|verify
        ("service.learning.cli", "app", "train"),  # wrench train static-dnn|...
        ("service.bench.cli", "app", "bench"),  # wrench bench static|continuum|...
        ("service.diagnosis.cli", "app", "diagnose"),  # wrench diagnose
        ("service.offline.cli", "estimate", "estimate"),  # wrench estimate --model --in --out
        ("service.offline.cli", "eval_", "eval"),  # wrench eval --model --data
    ]
    for module, attr, name in groups:
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name != module:
                raise
            continue
        sub = getattr(mod, attr)
        if isinstance(sub, typer.Typer):
            app.add_typer(sub, name=name)
        else:
            app.command(name)(sub)
    try:
        clients_cli = importlib.import_module("clients.cli")
    except ModuleNotFoundError as exc:
        if exc.name != "clients.cli":
            raise
    else:
        clients_cli.register(app)  # wrench demo, wrench loadtest
    try:
        serve_mod = importlib.import_module("service.api.cli")
    except ModuleNotFoundError as exc:
        if exc.name != "service.api.cli":
            raise
    else:
        app.command("serve")(serve_mod.serve)


_register_subcommands()


def main() -> None:  # pragma: no cover - console entry
    app()
