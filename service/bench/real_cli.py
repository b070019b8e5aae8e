"""`wrench bench real`: estimates from real recordings against their real force sensor (service.bench.real)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

DATASETS = ("hopper",)
#: Where `--record` keeps the plot that RESULTS.md shows.
IMAGE = Path(__file__).resolve().parents[2] / "docs" / "images" / "bench_real_hopper.png"


def register(app: typer.Typer) -> None:
    """Add the `real` command to the bench app."""

    @app.command("real")
    def real(
        dataset: Annotated[str, typer.Option("--dataset", help="hopper: a 2-joint leg with an ATI under the foot")],
        data_dir: Annotated[Path | None, typer.Option("--data-dir", help="the dataset's folder (default: "
                                                                         "../shared/data/hopper_teststand)")] = None,
        out_dir: Annotated[Path, typer.Option(help="recording, bundle and plot go here")] = Path("runs/bench-real"),
        record: Annotated[bool, typer.Option("--record", help="write the section of benchmarks/RESULTS.md")] = False,
        test: Annotated[list[Path] | None, typer.Option("--test", help="your own recording of the leg (q, tau, the "
                                                                       "ATI force as the wrench), scored beside the "
                                                                       "log; repeatable")] = None,
    ) -> None:
        """The force at a real robot's contact through the project's own path, against its force sensor."""
        from rich.console import Console
        from rich.markdown import Markdown

        from service.bench.real import TARGET_RMSE_Z_N, TARGET_WITHIN, default_data_dir, run_hopper
        from service.bench.user_tests import cli_test_recordings
        from service.errors import WrenchError

        console = Console()
        if dataset not in DATASETS:
            console.print(f"[red]error:[/red] unknown dataset {dataset!r}; known: {', '.join(DATASETS)}")
            raise typer.Exit(code=2)
        # The leg's description is built by the run; here: readable, 2 joints, torques and the true force.
        tests = cli_test_recordings(test, bench="real", dof=2, needs=("tau", "wrench"), validate_robot=False)
        folder = data_dir or default_data_dir()
        if not folder.is_dir():
            console.print(f"[red]error:[/red] {folder} is not a folder: pass --data-dir with the hopper_teststand "
                          "files")
            raise typer.Exit(code=2)
        try:
            res = run_hopper(folder, out_dir, progress=lambda s: console.print(f"[dim]{s}[/dim]"), tests=tests)
        except WrenchError as exc:
            console.print(f"[red]error:[/red] {exc}")
            raise typer.Exit(code=2) from None
        body = render(res)
        console.print(Markdown(body))
        met = res["project_rmse_z"] < TARGET_RMSE_Z_N and res["within"] <= TARGET_WITHIN
        console.print("targets " + ("met" if met else "[red]missed[/red]"))
        if record:
            import shutil

            from service.bench.results import write_results_section

            if res["plot"] is not None:
                IMAGE.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy(res["plot"], IMAGE)
                body = body.replace(f"`{res['plot']}` (written by the command)",
                                    f"![hopper f_z](../{IMAGE.relative_to(IMAGE.parents[2]).as_posix()})")
            write_results_section("bench-real", "bench real: a real leg's foot force vs its ATI sensor", body)
            console.print("wrote the bench-real section of benchmarks/RESULTS.md")


def render(res: dict) -> str:  # type: ignore[type-arg]
    """The RESULTS.md body of a hopper run."""
    from service.bench.real import TARGET_RMSE_Z_N, TARGET_WITHIN, format_table

    z, zr = res["project_rmse_z"], res["reference_rmse_z"]
    verdict = "met" if z < TARGET_RMSE_Z_N and res["within"] <= TARGET_WITHIN else "missed"
    plot = res["plot"]
    return "\n".join([
        f"Hopper leg on its test stand, {res['n']} samples at 1 kHz (ATI force, world axes, the force on the foot). "
        f"The project's path: recording from `wrench import table`, bundle `{res['bundle']}` from `wrench bundle "
        "create --kind pfem`, the leg's default contact model (a force at the foot, base axes). f_y is along both "
        f"joint axes: null on {res['unobserved_fy']} of {res['n']} samples with the reason "
        f"\"{next(iter(res['reasons'].values()), '')}\"; near_singular on {res['near_singular']} samples.",
        "",
        format_table(res["rows"]),
        "",
        f"- Target (f_z RMSE < {TARGET_RMSE_Z_N} N on the whole log, within {TARGET_WITHIN:.0%} of (a)): "
        f"**{verdict}**: {z:.3f} N against {zr:.3f} N for (a) ({res['within']:.1e} relative).",
        "- (a) + dynamic terms: the slider acceleration assumed from the foot staying on the ground; the log has "
        "no rail height. It does not beat (a): the hip angle rings at 40-70 Hz in flight with far less torque "
        "than the URDF inertias would need (an encoder behind a compliant gear, not link motion).",
        "- Friction/offset per joint (c_v qd + c_c tanh(qd/0.05) + b), fitted on the first half by time against "
        "the ATI's J^T F, scored on the second: worse than (a) on the later half. The first half is mostly "
        "standing and slow loading; its fit does not carry to the hops. Neither attempt beats (a).",
        "- (c) the 6-D minimum-norm wrench at the foot puts part of the knee torque into moments the point "
        "contact cannot carry: slope 0.72 instead of 1.18 on f_z.",
        f"- Plot: `{plot}` (written by the command)." if plot else "- No plot: matplotlib is not installed.",
    ])
