"""`wrench bench continuum`: registered on the bench app by service/bench/cli.py."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from service.bench.results import write_results_section


def register(app: typer.Typer) -> None:
    @app.command("continuum")
    def continuum(
        quick: Annotated[bool, typer.Option("--quick", help="minutes-long run: short recordings, few epochs, "
                                                           "3 real-data folds")] = False,
        json_out: Annotated[Path | None, typer.Option("--json", help="write the results as JSON")] = None,
        effects: Annotated[str, typer.Option(help="continuum effects spec of the twin ('' = realistic, e.g. "
                                                  "'@realistic,friction(mu=0.1)')")] = "",
        epochs: Annotated[int, typer.Option(help="override the recurrent/TCN epochs (0: the plan's)")] = 0,
        deltas: Annotated[bool, typer.Option(help="window networks also see the per-step increments")] = True,
        real: Annotated[bool, typer.Option(help="leave-one-trial-out on ../shared/data/continuum_tdcr")] = True,
        reuse: Annotated[bool, typer.Option(help="reuse networks cached under OUT_DIR/cache")] = True,
        seed: Annotated[int, typer.Option(help="offset added to the data seeds; initialisation seed")] = 0,
        threads: Annotated[int, typer.Option(help="torch threads for training (<= 2)")] = 1,
        out_dir: Annotated[Path, typer.Option(help="where the PNGs and the cache go")] = Path("runs/bench-continuum"),
        write_results: Annotated[bool, typer.Option(help="record a full run in benchmarks/RESULTS.md")] = True,
        test: Annotated[list[Path] | None, typer.Option("--test", help="your own recording of the continuum twin "
                                                                       "(tendons, true tip force) or of the real "
                                                                       "TDCR (tdcr-bigyuun: wire lengths, load "
                                                                       "cells, 8 camera angles as q, x_ft_fx/fy), "
                                                                       "scored beside the built-in sets; "
                                                                       "repeatable")] = None,
    ) -> None:
        """Seed 004 Table 1 and Figs. 6-10 on the continuum twin: MLP vs SRN/LSTM/GRU/TCN, decoupled, real TDCR."""
        from rich.console import Console
        from rich.markdown import Markdown

        from service.bench.continuum import (
            ContinuumBenchConfig,
            check_test_recording,
            render_markdown,
            run_continuum_bench,
            write_json,
        )
        from service.bench.user_tests import TestRecordingError, cli_test_recordings

        # The real TDCR has no shipped description: its recordings are read without resolving the robot.
        tests = cli_test_recordings(test, bench="continuum", validate_robot=False)
        for t in tests:
            try:
                check_test_recording(t.recording, t.path, real)
            except TestRecordingError as err:
                typer.echo(f"error: {err}", err=True)
                raise typer.Exit(code=2) from None
        console = Console()
        cfg = ContinuumBenchConfig(quick=quick, seed=seed, effects=effects, deltas=deltas, epochs=epochs,
                                   threads=min(2, max(1, threads)), real=real, reuse=reuse, out_dir=out_dir,
                                   log=lambda s: console.log(s), tests=tests)
        res = run_continuum_bench(cfg)
        body = render_markdown(res)
        console.print(Markdown(body))
        if json_out is not None:
            write_json(res, json_out)
            console.print(f"json: {json_out}")
        if write_results and not quick:
            write_results_section("bench-continuum", "wrench bench continuum (seed 004 Table 1, Figs. 6-10; "
                                                     "continuum twin and real TDCR)", body)
            console.print("recorded in benchmarks/RESULTS.md")
