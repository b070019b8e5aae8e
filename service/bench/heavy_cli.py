"""`wrench bench heavy`: registered on the bench app by service/bench/cli.py."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from service.bench.results import write_results_section


def register(app: typer.Typer) -> None:
    @app.command("heavy")
    def heavy(
        quick: Annotated[bool, typer.Option("--quick", help="minutes-long run: fewer repetitions and epochs")] = False,
        json_out: Annotated[Path | None, typer.Option("--json", help="write the results as JSON")] = None,
        effects: Annotated[str, typer.Option(help="effect set of the 'real' heavy6")] = "@realistic",
        epochs: Annotated[int, typer.Option(help="training epochs (0: 40 full, 6 quick)")] = 0,
        seed: Annotated[int, typer.Option(help="offset added to the train/val/test seeds")] = 0,
        threads: Annotated[int, typer.Option(help="torch threads for training (<= 2)")] = 1,
        out_dir: Annotated[Path, typer.Option(help="where the PNGs and the trained models go")] = Path(
            "runs/bench-heavy"),
        reuse: Annotated[bool, typer.Option(help="reuse the models of an earlier run with the same settings "
                                                 "(OUT_DIR/models)")] = False,
        write_results: Annotated[bool, typer.Option(help="record a full run in benchmarks/RESULTS.md")] = True,
        test: Annotated[list[Path] | None, typer.Option("--test", help="your own heavy6 recording (q, qd, motor "
                                                                       "currents, the true wrench) to score beside "
                                                                       "the built-in test; repeatable")] = None,
    ) -> None:
        """Seed 001 Tables 8-12: identified model vs GRU vs CNN-GRU, with and without Kalman, on heavy6."""
        from rich.console import Console
        from rich.markdown import Markdown

        from service.bench.heavy import HeavyBenchConfig, render_markdown, run_heavy_bench, write_json
        from service.bench.user_tests import cli_test_recordings

        tests = cli_test_recordings(test, bench="heavy", robots=("heavy6",), needs=("cur", "wrench"))
        console = Console()
        cfg = HeavyBenchConfig(quick=quick, effects=effects, epochs=epochs, seed=seed, threads=min(2, threads),
                               out_dir=out_dir, reuse=reuse, log=lambda s: console.log(s), tests=tests)
        res = run_heavy_bench(cfg)
        body = render_markdown(res)
        console.print(Markdown(body))
        if json_out is not None:
            write_json(res, json_out)
            console.print(f"json: {json_out}")
        if write_results and not quick:
            write_results_section("bench-heavy", "wrench bench heavy (seed 001 Tables 8-12, heavy6 twin)", body)
            console.print("recorded in benchmarks/RESULTS.md")
