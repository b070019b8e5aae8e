"""`wrench bench inverse-dynamics`: registered on the bench app by service/bench/cli.py."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    @app.command("inverse-dynamics")
    def inverse_dynamics(
        dataset: Annotated[list[str] | None, typer.Option("--dataset", help="sarcos, barrett or baxter; repeatable "
                                                                            "(default: all three)")] = None,
        quick: Annotated[bool, typer.Option("--quick", help="minutes-long run: fewer epochs")] = False,
        json_out: Annotated[Path | None, typer.Option("--json", help="write the results as JSON")] = None,
        mlp_epochs: Annotated[int, typer.Option(help="MLP epochs (0: 300 full, 30 quick)")] = 0,
        gru_epochs: Annotated[int, typer.Option(help="GRU epochs (0: 60 full, 5 quick)")] = 0,
        threads: Annotated[int, typer.Option(help="torch threads (<= 2)")] = 1,
        out_dir: Annotated[Path, typer.Option(help="where the PNGs go")] = Path("runs/bench-inverse-dynamics"),
        write_results: Annotated[bool, typer.Option(help="record a full run in benchmarks/RESULTS.md")] = True,
        test: Annotated[list[Path] | None, typer.Option("--test", help="your own 7-joint recording (q, qd, tau) of "
                                                                       "the --dataset's arm, scored beside its test "
                                                                       "sets; repeatable")] = None,
    ) -> None:
        """Real robots (../shared/data): per-joint / single MLPs, GRU, linear and rigid-body-style baselines."""
        import json

        from rich.console import Console
        from rich.markdown import Markdown

        from service.bench.inverse_dynamics import (
            DATASET_JOINTS,
            DATASETS,
            IDBenchConfig,
            render_markdown,
            run_inverse_dynamics_bench,
            user_test_set,
        )
        from service.bench.results import write_results_section
        from service.bench.user_tests import TestRecordingError, cli_test_recordings

        console = Console()
        names = dataset or list(DATASETS)
        bad = [d for d in names if d not in DATASETS]
        if bad:
            console.print(f"[red]error:[/red] unknown dataset {', '.join(bad)}; known: {', '.join(DATASETS)}")
            raise typer.Exit(code=2)
        if test and len(names) != 1:
            typer.echo("error: --test scores a recording with one arm's models: give exactly one --dataset "
                       f"({', '.join(DATASETS)})", err=True)
            raise typer.Exit(code=2)
        # The real arms have no shipped description: the joint count is the robot check.
        tests = cli_test_recordings(test, bench="inverse-dynamics", dof=DATASET_JOINTS, needs=("tau",),
                                    validate_robot=False)
        for t in tests:  # qdd derivable, episodes long enough: refused now, not after the training
            try:
                user_test_set(t.recording, names[0], t.path)
            except TestRecordingError as err:
                typer.echo(f"error: {err}", err=True)
                raise typer.Exit(code=2) from None
        results = {}
        for name in names:
            cfg = IDBenchConfig(dataset=name, quick=quick, mlp_epochs=mlp_epochs, gru_epochs=gru_epochs,
                                threads=min(2, threads), out_dir=out_dir, log=lambda s: console.log(s), tests=tests)
            res = run_inverse_dynamics_bench(cfg)
            results[name] = res
            body = render_markdown(res)
            console.print(Markdown(body))
            if write_results and not quick:
                write_results_section(f"bench-inverse-dynamics-{name}",
                                      f"wrench bench inverse-dynamics --dataset {name} (real data)", body)
        if json_out is not None:
            json_out.parent.mkdir(parents=True, exist_ok=True)
            json_out.write_text(json.dumps(results, indent=2, default=float))
            console.print(f"json: {json_out}")
