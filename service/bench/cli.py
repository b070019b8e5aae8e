"""`wrench bench ...`: the papers' result tables measured on the digital twin."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

app = typer.Typer(no_args_is_help=True, help="Reproduce the papers' comparison tables on the digital twin.")

#: Other bench commands live beside their estimators: each module exposes `register(app)`.
BENCH_MODULES = ("heavy_cli", "psm_cli", "inverse_dynamics_cli", "continuum_cli", "tool_gravity_cli", "real_cli")


def _load_estimator(bundle_dir: Path):  # type: ignore[no-untyped-def]
    """The estimator of a bundle directory (verified when the bundle loader is available)."""
    try:
        from service.bundles.load import load_bundle
    except ModuleNotFoundError:
        from service.bundles.manifest import MANIFEST, Manifest
        from service.estimators.factory import estimator_from_manifest
        from service.robots import get_robot

        manifest = Manifest.model_validate_json((bundle_dir / MANIFEST).read_text())
        return estimator_from_manifest(get_robot(manifest.robot.id), manifest, bundle_dir)
    return load_bundle(bundle_dir).estimator


@app.command("static")
def static(
    quick: Annotated[bool, typer.Option("--quick", help="minutes-long run on smaller sets")] = False,
    json_out: Annotated[Path | None, typer.Option("--json", help="write the result tables as JSON")] = None,
    nn: Annotated[list[str] | None, typer.Option("--nn", help="NAME=BUNDLE_DIR of a static-dnn bundle; "
                                                               "repeatable (default: the shipped ones)")] = None,
    effects: Annotated[str, typer.Option(help="effect set of the 'real' robot")] = "@realistic",
    out_dir: Annotated[Path, typer.Option(help="where the PNG goes")] = Path("runs/bench-static"),
    record: Annotated[bool, typer.Option("--record", help="write the tables to benchmarks/RESULTS.md")] = False,
    test: Annotated[list[Path] | None, typer.Option("--test", help="your own iiwa7 recording (tau and the true "
                                                                   "wrench) to score beside the built-in set; "
                                                                   "repeatable")] = None,
) -> None:
    """Seed 000's tables: PFEM vs NN_sim vs NN_retrain on unlevelled-base, iiwa14 transfer, reach, gravity."""
    from rich.console import Console

    from service.bench.static import StaticBenchConfig, render_tables, run_static_bench, write_json
    from service.bench.user_tests import cli_test_recordings

    tests = cli_test_recordings(test, bench="static", robots=("iiwa7",), needs=("wrench",),
                                needs_any=(("tau", "cur"),))
    console = Console()
    estimators = {}
    specs = nn if nn is not None else _default_nn_bundles()
    for spec in specs:
        name, _, path = spec.partition("=")
        estimators[name] = _load_estimator(Path(path))
    cfg = StaticBenchConfig(quick=quick, effects=effects, out_dir=out_dir, nn=estimators, tests=tests)
    with console.status("running the static benchmark (generating evaluation sets, estimating)..."):
        results = run_static_bench(cfg)
    for table in render_tables(results):
        console.print(table)
    console.print(f"plot: {results['plot']}")
    if json_out is not None:
        write_json(results, json_out)
        console.print(f"json: {json_out}")
    if record:
        from service.bench.results import write_results_section
        from service.bench.static import results_markdown

        write_results_section("static", "Static wrench estimation (seed 000)", results_markdown(results))
        console.print("recorded in benchmarks/RESULTS.md")


def _default_nn_bundles() -> list[str]:
    models = Path(__file__).resolve().parent.parent.parent / "models" / "iiwa7"
    found = []
    for name, sub in (("NN_sim", "static-dnn-sim-1"), ("NN_retrain", "static-dnn-1")):
        if (models / sub / "manifest.json").exists():
            found.append(f"{name}={models / sub}")
    return found


def _register_others() -> None:
    import importlib

    for name in BENCH_MODULES:
        module = f"service.bench.{name}"
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name != module:
                raise
            continue
        mod.register(app)


_register_others()
