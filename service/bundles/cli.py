"""`wrench bundle inspect|verify|list|activate|rollback`: look at a bundle, check it, list a registry, pin versions.

Imports of the heavy modules (Pinocchio, onnxruntime, estimators) happen inside the commands.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer

app = typer.Typer(no_args_is_help=True, add_completion=False, help="Model bundles: inspect, verify, list.")


def _console() -> Any:
    from rich.console import Console

    return Console()


def _fmt(value: Any, width: int = 80) -> str:
    text = value if isinstance(value, str) else json.dumps(value, sort_keys=True)
    return text if len(text) <= width else text[: width - 3] + "..."


@app.command()
def inspect(
    directory: Annotated[Path, typer.Argument(metavar="DIR", help="bundle directory (holds manifest.json)")],
    as_json: Annotated[bool, typer.Option("--json", help="print the manifest as JSON")] = False,
) -> None:
    """Show a bundle's manifest: robot, kind, version, features, networks with hashes, provenance, benchmarks."""
    from rich.table import Table

    from service.bundles.load import BundleVerificationError, read_manifest

    console = _console()
    try:
        m, digest = read_manifest(directory)
    except BundleVerificationError as exc:
        console.print(f"[red]error:[/red] {exc}")
        raise typer.Exit(code=2) from None
    if as_json:
        typer.echo(json.dumps(m.model_dump(mode="json"), indent=2, sort_keys=True))
        return
    t = Table(title=f"bundle {directory}", show_header=False)
    t.add_column("field", style="bold")
    t.add_column("value")
    t.add_row("name", m.name)
    t.add_row("version", m.version)
    t.add_row("kind", m.kind)
    t.add_row("robot", f"{m.robot.id} (description {m.robot.description_sha256[:12]}...)")
    t.add_row("joints", ", ".join(m.robot.joint_names))
    if m.robot.description_files:
        t.add_row("robot files", ", ".join(m.robot.description_files) + " (embedded)")
    t.add_row("output frame", m.output_frame)
    t.add_row("manifest sha256", digest)
    if m.features is not None:
        f = m.features
        t.add_row("features", f"{f.name} v{f.version}, {f.size}: " + _fmt(
            ", ".join(f"{n} [{u}]" for n, u in zip(f.names, f.units, strict=False))))
    if m.normaliser is not None:
        t.add_row("normaliser", m.normaliser.kind)
    if m.gravity is not None:
        t.add_row("gravity", m.gravity.kind + (f" ({len(m.gravity.weights_kg)} weights)" if m.gravity.weights_kg
                                               else ""))
    if m.kalman is not None:
        t.add_row("kalman", "per-joint random walk")
    if m.intervals is not None:
        t.add_row("intervals", f"{m.intervals.kind} {m.intervals.level:.0%}, scale "
                               f"{', '.join(f'{s:.3g}' for s in m.intervals.scale)}")
    for k, v in m.settings.items():
        t.add_row(f"setting {k}", _fmt(v))
    for ch, rng in m.valid_ranges.items():
        half = len(rng) // 2
        t.add_row(f"valid {ch}", _fmt(", ".join(f"[{lo:.3g}, {hi:.3g}]" for lo, hi in zip(rng[:half], rng[half:],
                                                                                           strict=False))))
    for net in m.networks:
        t.add_row(f"network {net.role}", f"{net.file} sha256 {net.sha256[:16]}... {net.input_name}"
                                         f"{net.input_shape} -> {net.output_name}{net.output_shape}")
    for ef in m.files:
        t.add_row("file", f"{ef.file} sha256 {ef.sha256[:16]}... {ef.purpose}")
    p = m.provenance
    t.add_row("created", p.created)
    t.add_row("git commit", p.git_commit)
    t.add_row("command", p.command)
    t.add_row("seed", str(p.seed))
    for d in p.data:
        t.add_row("data", d)
    if p.notes:
        t.add_row("notes", p.notes)
    for k, v in m.benchmarks.items():
        if isinstance(v, dict):
            for kk, vv in v.items():
                t.add_row(f"bench {k}.{kk}", _fmt(vv, 100))
        else:
            t.add_row(f"bench {k}", _fmt(v, 100))
    console.print(t)


@app.command()
def verify(
    directory: Annotated[Path, typer.Argument(metavar="DIR", help="bundle directory (holds manifest.json)")],
    as_json: Annotated[bool, typer.Option("--json", help="machine-readable output")] = False,
) -> None:
    """Run every load check (hashes, unlisted files, robot, joint order, ONNX shapes, estimator); exit 1 on failure."""
    from service.bundles.load import verify_bundle

    checks = verify_bundle(directory)
    ok = bool(checks) and all(c.ok for c in checks)
    if as_json:
        typer.echo(json.dumps({"ok": ok, "checks": [{"name": c.name, "ok": c.ok, "detail": c.detail}
                                                    for c in checks]}, indent=2))
    else:
        from rich.table import Table

        t = Table(title=f"verify {directory}")
        for col in ("check", "result", "detail"):
            t.add_column(col)
        for c in checks:
            t.add_row(c.name, "[green]ok[/green]" if c.ok else "[red]FAIL[/red]", c.detail)
        console = _console()
        console.print(t)
        console.print("[green]bundle verifies[/green]" if ok else "[red]bundle FAILS verification[/red]")
    if not ok:
        raise typer.Exit(code=1)


@app.command("list")
def list_(
    registry: Annotated[Path | None, typer.Option("--registry", help="registry directory (default: "
                                                                     "$WRENCH_REGISTRY, else the shipped models/)")]
    = None,
    as_json: Annotated[bool, typer.Option("--json", help="machine-readable output")] = False,
) -> None:
    """List the robots and model versions of a registry, which one is active and whether each verifies."""
    from service.bundles.registry import Registry, registry_root
    from service.errors import WrenchError

    try:
        reg = Registry(registry_root(registry))
        rows = [(robot, reg.versions(robot)) for robot in reg.robots()]
    except WrenchError as exc:
        _console().print(f"[red]error:[/red] {exc}")
        raise typer.Exit(code=2) from None
    if as_json:
        typer.echo(json.dumps({"registry": str(reg.root), "robots": {
            robot: [v.__dict__ for v in versions] for robot, versions in rows}}, indent=2))
        return
    from rich.table import Table

    t = Table(title=f"registry {reg.root}")
    for col in ("robot", "version", "kind", "active", "valid", "created"):
        t.add_column(col)
    for robot, versions in rows:
        for v in versions:
            t.add_row(robot, v.version, v.kind or "?", "*" if v.active else "",
                      "[green]ok[/green]" if v.valid else f"[red]FAIL[/red] {v.problem or ''}", v.created or "")
    _console().print(t)


def _local_registry(registry: Path | None) -> tuple[Any, str]:
    """The registry on disk with a one-off token: whoever can write the directory may pin versions in it."""
    import secrets

    from service.bundles.registry import Registry, registry_root

    token = secrets.token_hex(16)
    return Registry(registry_root(registry), token), token


@app.command()
def activate(
    robot: Annotated[str, typer.Argument(help="robot id, e.g. iiwa7")],
    version: Annotated[str, typer.Argument(help="the version to serve by default, e.g. static-dnn-1")],
    registry: Annotated[Path | None, typer.Option("--registry", help="registry directory (default: "
                                                                     "$WRENCH_REGISTRY, else the shipped models/)")]
    = None,
) -> None:
    """Pin VERSION as ROBOT's default (verified first; logged in ACTIVE.history; live: POST /v1/registry/reload)."""
    from service.errors import WrenchError

    try:
        reg, token = _local_registry(registry)
        info = reg.activate(robot, version, token)
    except WrenchError as exc:
        _console().print(f"[red]error:[/red] {exc}")
        raise typer.Exit(code=2) from None
    _console().print(f"{robot}: {info.version} ({info.kind}) is active in {reg.root}")


@app.command()
def rollback(
    robot: Annotated[str, typer.Argument(help="robot id, e.g. iiwa7")],
    registry: Annotated[Path | None, typer.Option("--registry", help="registry directory (default: "
                                                                     "$WRENCH_REGISTRY, else the shipped models/)")]
    = None,
) -> None:
    """Go back to the version ROBOT served before the current one (ACTIVE.history)."""
    from service.errors import WrenchError

    try:
        reg, token = _local_registry(registry)
        info = reg.rollback(robot, token)
    except WrenchError as exc:
        _console().print(f"[red]error:[/red] {exc}")
        raise typer.Exit(code=2) from None
    _console().print(f"{robot}: back to {info.version} ({info.kind}) in {reg.root}")


@app.command()
def create(
    robot: Annotated[Path, typer.Option("--robot", help="the robot: a URDF with its sidecar .yaml beside it, or a "
                                                        "description .yaml")],
    kind: Annotated[str, typer.Option("--kind", help="pfem, dls or identified (fitted to --from)")],
    registry: Annotated[Path | None, typer.Option("--registry", help="registry directory to write into "
                                                                     "(<robot id>/<version>/)")] = None,
    recording: Annotated[Path | None, typer.Option("--from", help="recording (.parquet/.csv) to fit to; needed "
                                                                  "by identified")] = None,
    version: Annotated[str | None, typer.Option("--version", help="version name (default: <kind>-<n>, the next "
                                                                  "free n)")] = None,
    damping: Annotated[float | None, typer.Option("--damping", help="DLS lambda (default 0.05); identified: the "
                                                                    "mapping's damping (default 0)")] = None,
    free_force: Annotated[float, typer.Option("--free-force", help="identified: rows whose recorded |f| is at "
                                                                   "most this (N) count as free motion")] = 0.0,
    contact: Annotated[str | None, typer.Option("--contact", help="default contact model: wrench, force, "
                                                                  "force_on_link or joint_torque")] = None,
    point: Annotated[str | None, typer.Option("--point", help="contact point: flange or tool, or a link name "
                                                              "(force_on_link)")] = None,
    axes: Annotated[str | None, typer.Option("--axes", help="axes of the answer: flange, tool, base or world")]
    = None,
    offset: Annotated[str | None, typer.Option("--offset", help="contact point offset in the point frame, m: "
                                                                "'x,y,z'")] = None,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="replace an existing version")] = False,
) -> None:
    """Make a self-contained bundle for your own robot (its description embedded) in a registry."""
    import shlex
    import sys

    from service.bundles.create import KINDS, create_bundle
    from service.errors import WrenchError

    def bad(message: str) -> None:
        typer.echo(f"error: {message}", err=True)
        raise typer.Exit(code=2)

    if kind not in KINDS:
        bad(f"--kind must be one of {', '.join(KINDS)}, got {kind!r}")
    if registry is None:
        bad("--registry DIR is required: the registry directory to write the bundle into")
    if kind == "identified" and recording is None:
        bad("--kind identified fits its model to a recording: pass --from REC (.parquet or .csv)")
    if recording is not None and not recording.is_file():
        bad(f"--from {recording}: no such file")
    if not robot.is_file():
        bad(f"--robot {robot}: no such file (give the URDF, with its sidecar .yaml beside it)")
    if damping is not None and damping < 0:
        bad("--damping must be >= 0")
    from service.estimators.contact import CONTACT_AXES, CONTACT_MODELS

    if contact is not None and contact not in CONTACT_MODELS:
        bad(f"--contact must be one of {', '.join(CONTACT_MODELS)}, got {contact!r}")
    if axes is not None and axes not in CONTACT_AXES:
        bad(f"--axes must be one of {', '.join(CONTACT_AXES)}, got {axes!r}")
    spec: dict[str, Any] = {k: v for k, v in (("model", contact), ("point", point), ("axes", axes)) if v is not None}
    if offset is not None:
        try:
            values = [float(v) for v in offset.split(",")]
        except ValueError:
            values = []
        if len(values) != 3:
            bad(f"--offset {offset!r}: give three numbers in metres, e.g. 0,0,0.05")
        spec["offset_m"] = values
    assert registry is not None
    try:
        registry.mkdir(parents=True, exist_ok=True)
        made = create_bundle(robot, kind, registry, version=version, recording=recording, damping=damping,
                             free_force_n=free_force, contact=spec or None, overwrite=overwrite,
                             command=shlex.join(["wrench", *sys.argv[1:]]))
    except WrenchError as exc:
        bad(str(exc))
    typer.echo(f"wrote {made.path}: robot {made.robot_id}, version {made.version}, {made.summary}")
