"""`wrench bench psm`: registered on the bench app by service/bench/cli.py."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    @app.command("psm")
    def psm(
        quick: Annotated[bool, typer.Option("--quick", help="minutes-long run: fewer episodes and epochs")] = False,
        json_out: Annotated[Path | None, typer.Option("--json", help="write the results as JSON")] = None,
        effects: Annotated[str, typer.Option(help="effect set of the 'real' PSM")] = "@realistic",
        epochs: Annotated[int, typer.Option(help="training epochs (0: 40 full, 8 quick)")] = 0,
        sequence: Annotated[bool, typer.Option(help="also train and score the GRU and CNN-GRU")] = False,
        seed: Annotated[int, typer.Option(help="offset added to every seed")] = 0,
        threads: Annotated[int, typer.Option(help="torch threads for training (<= 2)")] = 1,
        out_dir: Annotated[Path, typer.Option(help="where the PNGs go")] = Path("runs/bench-psm"),
        write_results: Annotated[bool, typer.Option(help="record a full run in benchmarks/RESULTS.md")] = True,
        test: Annotated[list[Path] | None, typer.Option("--test", help="your own PSM recording (q, qd, tau or cur; "
                                                                       "the true wrench for the force metric) to score "
                                                                       "beside the built-in sets; repeatable")] = None,
    ) -> None:
        """Seed 002 Tables I-III: per-joint vs single network vs identified model on the dVRK PSM twin."""
        from rich.console import Console
        from rich.markdown import Markdown

        from service.bench.psm import PSMBenchConfig, render_markdown, run_psm_bench, write_json
        from service.bench.results import write_results_section
        from service.bench.user_tests import cli_test_recordings

        tests = cli_test_recordings(test, bench="psm", robots=("psm",), needs_any=(("tau", "cur"),))
        console = Console()
        cfg = PSMBenchConfig(quick=quick, effects=effects, epochs=epochs, sequence=sequence, seed=seed,
                             threads=min(2, threads), out_dir=out_dir, log=lambda s: console.log(s), tests=tests)
        res = run_psm_bench(cfg)
        body = render_markdown(res)
        console.print(Markdown(body))
        if json_out is not None:
            write_json(res, json_out)
            console.print(f"json: {json_out}")
        if write_results and not quick:
            write_results_section("bench-psm", "wrench bench psm (seed 002 Tables I-III, PSM twin)", body)
            console.print("recorded in benchmarks/RESULTS.md")
