"""`wrench bench tool`: seed 003's tool-gravity and calibration comparisons (see service.bench.tool_gravity)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    """Add the `tool` command to the bench app."""

    @app.command("tool")
    def tool(
        quick: Annotated[bool, typer.Option("--quick", help="a minutes-long run: small recordings, 2 seeds")] = False,
        json_out: Annotated[Path | None, typer.Option("--json", help="write every result as JSON")] = None,
        repeats: Annotated[int | None, typer.Option(help="seeds per network configuration (30 full, 2 quick)")] = None,
        representation: Annotated[str, typer.Option(help="network input: 6d, gravity or euler")] = "6d",
        real: Annotated[bool, typer.Option(help="include the ft_gravity_calib real data")] = True,
        results: Annotated[bool | None, typer.Option(help="write the benchmarks/RESULTS.md section (default: "
                                                          "full runs only)")] = None,
        out_dir: Annotated[Path, typer.Option(help="where the plots go")] = Path("runs/bench-tool"),
        test: Annotated[list[Path] | None, typer.Option("--test", help="your own lwr4 recording with the F/T "
                                                                       "reading (ft_*), scored beside the test "
                                                                       "recording; repeatable")] = None,
    ) -> None:
        """Seed 003: eq. 4 curve fit vs the physical model vs the eight networks of Table 2; SVD calibration."""
        import sys

        from rich.console import Console
        from rich.markdown import Markdown

        from service.bench.user_tests import cli_test_recordings

        tests = cli_test_recordings(test, bench="tool", robots=("lwr4",), needs=("ft",))

        from service.bench.tool_gravity import (
            ToolBenchConfig,
            render_markdown,
            run_tool_bench,
            write_json,
            write_results_section,
        )

        console = Console()
        cfg = ToolBenchConfig(quick=quick, repeats=repeats, representation=representation, real=real,
                              out_dir=out_dir, tests=tests)
        res = run_tool_bench(cfg, log=lambda s: console.print(f"[dim]{s}[/dim]"))
        body = render_markdown(res)
        console.print(Markdown(body))
        if json_out is not None:
            write_json(res, json_out)
            console.print(f"json: {json_out}")
        if results if results is not None else not quick:
            command = "wrench bench tool " + " ".join(sys.argv[sys.argv.index("tool") + 1:] if "tool" in sys.argv
                                                      else [])
            write_results_section(res, command.strip())
            console.print("wrote the tool-gravity section of benchmarks/RESULTS.md")


__all__ = ["register"]
