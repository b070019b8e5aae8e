"""`wrench robot`: show a robot, or write the sidecar that makes a URDF one.

Usage: `wrench robot show ROBOT` (also `wrench robot ROBOT`), with ROBOT a shipped id, a URDF with its sidecar, a
sidecar or a DH YAML; `wrench robot init arm.urdf [--flange LINK] [--joints J1,J2] [--lock J=V] [--sensing MODE]
[--out arm.yaml] [--force]`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from typer.core import TyperGroup

from service.errors import WrenchError

console = Console()


class _ShowByDefault(TyperGroup):
    """`wrench robot ID` is `wrench robot show ID`: the form that existed before the sub-commands."""

    def parse_args(self, ctx: Any, args: list[str]) -> list[str]:  # typer's own click Context type
        if args and args[0] not in self.commands and not args[0].startswith("-"):
            args = ["show", *args]
        return super().parse_args(ctx, args)


app = typer.Typer(cls=_ShowByDefault, no_args_is_help=True, add_completion=False,
                  help="Show a robot, or write the sidecar that makes a URDF one (`wrench robot ID` = show).")


def _bad(message: str) -> None:
    console.print(f"[red]error:[/red] {message}")
    raise typer.Exit(code=2)


def file_defaults(robot_id: str, robot: Any) -> dict[str, Any]:
    """The fields this sidecar file leaves to their defaults, read from the file itself.

    Two files may describe one robot (one identity), one spelling out what the other leaves to its default.
    """
    from service.robots import list_robot_ids, sidecar_of
    from service.robots.build import load_sidecar

    if robot_id in list_robot_ids() or robot.description.convention != "urdf":
        return dict(robot.defaults)
    path = Path(robot_id)
    sidecar = sidecar_of(path) if path.suffix.lower() == ".urdf" else path
    return dict(robot.defaults) if sidecar is None else load_sidecar(sidecar).defaults


def robot_json(robot: Any, defaults: dict[str, Any] | None = None) -> dict[str, Any]:
    """What `wrench robot show` prints: the summary, identity, limits in force, defaults and warnings."""
    defaults = dict(robot.defaults) if defaults is None else defaults
    return robot.summary() | {
        "identity": robot.identity,
        "fingerprint": robot.fingerprint(),
        "limits": robot.limits(),
        "defaulted": sorted(defaults),
        "defaults": defaults,
        "warnings": list(robot.warnings),
    }


@app.command("show")
def show(robot_id: Annotated[str, typer.Argument(help="robot id or description path")]) -> None:
    """Show one robot (shipped id, URDF with sidecar YAML, or DH YAML) as JSON, defaulted fields included."""
    from service.robots import get_robot

    try:
        r = get_robot(robot_id)
        defaults = file_defaults(robot_id, r)
    except WrenchError as exc:
        _bad(str(exc))
    typer.echo(json.dumps(robot_json(r, defaults), indent=2, ensure_ascii=False))


def _floats(option: str, text: str | None) -> list[float] | None:
    if text is None:
        return None
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        _bad(f"{option} takes comma-separated numbers, e.g. {option} 0.1,0.1,0.08")
    return None


@app.command("init")
def init(
    urdf: Annotated[Path, typer.Argument(help="the robot's URDF")],
    flange: Annotated[str | None, typer.Option("--flange", help="link the flange is bolted to "
                                                                 "(default: the last link of the chain)")] = None,
    joints: Annotated[str | None, typer.Option("--joints", help="joints to keep, in order, comma-separated "
                                                                 "(default: every movable joint)")] = None,
    lock: Annotated[list[str] | None, typer.Option("--lock", help="J=V: lock joint J at V rad (m); repeatable")] = None,
    sensing: Annotated[str, typer.Option("--sensing", help="joint_torque or motor_current")] = "joint_torque",
    torque_constant: Annotated[str | None, typer.Option("--torque-constant", help="motor_current: K_T per joint, "
                                                                                  "N·m/A (one value for all)")] = None,
    gear_ratio: Annotated[str | None, typer.Option("--gear-ratio", help="motor_current: gear ratio per joint "
                                                                        "(one value for all)")] = None,
    out: Annotated[Path | None, typer.Option("--out", help="sidecar to write (default: the URDF's name, "
                                                           ".yaml)")] = None,
    force: Annotated[bool, typer.Option("--force", help="replace an existing sidecar")] = False,
) -> None:
    """Write the smallest sidecar that makes URDF a robot, and print every defaulted field and limit warning."""
    from service.robots.scaffold import plan_sidecar, write_sidecar

    target = out if out is not None else urdf.with_suffix(".yaml")
    if not urdf.is_file():
        _bad(f"{urdf} does not exist: give the path of the robot's URDF")
    if target.suffix.lower() not in (".yaml", ".yml"):
        _bad(f"--out {target}: a sidecar ends in .yaml or .yml")
    if target.exists() and not force:
        _bad(f"{target} exists already: pass --force to replace it, or --out another.yaml")
    if sensing not in ("joint_torque", "motor_current"):
        _bad(f"--sensing {sensing}: use joint_torque or motor_current")
    locks: dict[str, float] = {}
    for item in lock or []:
        name, sep, value = item.partition("=")
        try:
            locks[name.strip()] = float(value)
        except ValueError:
            sep = ""
        if not sep or not name.strip():
            _bad(f"--lock {item}: write JOINT=VALUE, e.g. --lock joint_z=0")
    kt, gear = _floats("--torque-constant", torque_constant), _floats("--gear-ratio", gear_ratio)
    if sensing == "motor_current" and (kt is None or gear is None):
        _bad("--sensing motor_current needs --torque-constant K1,K2,.. (N·m/A) and --gear-ratio G1,G2,..")
    joint_list = [j.strip() for j in joints.split(",") if j.strip()] if joints else None
    try:
        plan = plan_sidecar(urdf, target, flange=flange, joints=joint_list, lock=locks, sensing=sensing,  # type: ignore[arg-type]
                            torque_constant=kt, gear_ratio=gear)
        write_sidecar(plan, force=force)
        from service.robots import get_robot

        robot = get_robot(target)
        defaults = file_defaults(str(target), robot)
    except WrenchError as exc:
        _bad(str(exc))
    console.print(f"wrote {target} (robot {robot.id!r}, {robot.dof} joints: {', '.join(robot.joint_names)})")
    if plan.flange is not None:
        others = f"; other links after the last joint: {', '.join(plan.flange.alternatives)}" \
            if plan.flange.alternatives else ""
        console.print(f"flange_parent: {plan.flange.link} (guessed: the last link of the chain{others}; "
                      "pass --flange LINK to choose)", highlight=False)
    console.print("defaulted fields (add them to the sidecar to change them):")
    for key in sorted(defaults):
        value = json.dumps(defaults[key], ensure_ascii=False)
        console.print(f"  {key}: {value}", highlight=False, soft_wrap=True)
    for warning in robot.warnings:
        console.print(f"[yellow]warning:[/yellow] {warning}", highlight=False)
