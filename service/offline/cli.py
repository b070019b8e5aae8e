"""`wrench estimate` and `wrench eval`: a bundle over a recording, offline, through the service's estimator interface.

Kept light to import: numpy, Pinocchio, pyarrow and matplotlib load only when a command runs.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer

MODEL_HELP = "ROBOT/VERSION (ROBOT: its active version) in the registry, or a bundle directory"
REGISTRY_HELP = "registry directory (default: $WRENCH_REGISTRY, else the shipped models/)"
CONTACT_HELP = "contact model: wrench, force, force_on_link or joint_torque (default: the bundle's)"
POINT_HELP = "contact point: flange or tool (wrench, force), or a link name (force_on_link)"
AXES_HELP = "axes of the answer: flange, tool, base or world"
OFFSET_HELP = "contact point offset in the point frame, m: 'x,y,z'"


def _bad(message: str) -> None:
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code=2)


def _offset(text: str | None) -> tuple[float, float, float] | None:
    if text is None:
        return None
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3:
        _bad(f"--offset {text!r}: give three numbers in metres, e.g. 0,0,0.05")
    return values  # type: ignore[return-value]


def _check_choices(contact: str | None, axes: str | None) -> None:
    from service.estimators.contact import CONTACT_AXES, CONTACT_MODELS

    if contact is not None and contact not in CONTACT_MODELS:
        _bad(f"--contact must be one of {', '.join(CONTACT_MODELS)}, got {contact!r}")
    if axes is not None and axes not in CONTACT_AXES:
        _bad(f"--axes must be one of {', '.join(CONTACT_AXES)}, got {axes!r}")


def _prepare(model: str, registry: Path | None, data: Path, contact: str | None, point: str | None,
             axes: str | None, offset: str | None) -> Any:
    """(bundle, recording, spec) or exit 2 with the reason."""
    from service.errors import WrenchError
    from service.offline.run import contact_spec, load_model, recording_for

    try:
        bundle = load_model(model, registry)
        rec = recording_for(bundle, data)
        spec = contact_spec(bundle, contact, point, axes, _offset(offset))
    except WrenchError as exc:
        _bad(str(exc))
    return bundle, rec, spec


def estimate(
    model: Annotated[str, typer.Option("--model", help=MODEL_HELP)],
    recording: Annotated[Path, typer.Option("--in", help="recording (.parquet or .csv) to estimate")],
    out: Annotated[Path, typer.Option("--out", help="estimates to write (.parquet or .csv)")],
    registry: Annotated[Path | None, typer.Option("--registry", help=REGISTRY_HELP)] = None,
    contact: Annotated[str | None, typer.Option("--contact", help=CONTACT_HELP)] = None,
    point: Annotated[str | None, typer.Option("--point", help=POINT_HELP)] = None,
    axes: Annotated[str | None, typer.Option("--axes", help=AXES_HELP)] = None,
    offset: Annotated[str | None, typer.Option("--offset", help=OFFSET_HELP)] = None,
) -> None:
    """Estimate every sample of a recording offline; write the estimates, flags and observability."""
    from service.errors import WrenchError
    from service.offline.run import run_offline, write_estimate

    if not recording.is_file():
        _bad(f"--in {recording}: no such file")
    if out.suffix.lower() not in (".parquet", ".csv"):
        _bad(f"--out {out}: name a .parquet or .csv file")
    _check_choices(contact, axes)
    bundle, rec, spec = _prepare(model, registry, recording, contact, point, axes, offset)
    try:
        result = run_offline(bundle, rec, spec, str(recording))
        write_estimate(result, out)
    except WrenchError as exc:
        _bad(str(exc))
    seen = [n for j, n in enumerate(result.names) if result.observable[:, j].any()]
    unseen = [n for n in result.names if n not in seen]
    typer.echo(f"wrote {out}: {result.values.shape[0]} samples, {bundle.robot_id}/{bundle.version}, columns "
               f"{', '.join(result.names)}" + (f"; not observable: {', '.join(unseen)}" if unseen else ""))


def eval_(
    model: Annotated[str, typer.Option("--model", help=MODEL_HELP)],
    data: Annotated[Path, typer.Option("--data", help="recording with the ground-truth wrench (f_x .. m_z)")],
    registry: Annotated[Path | None, typer.Option("--registry", help=REGISTRY_HELP)] = None,
    contact: Annotated[str | None, typer.Option("--contact", help=CONTACT_HELP)] = None,
    point: Annotated[str | None, typer.Option("--point", help=POINT_HELP)] = None,
    axes: Annotated[str | None, typer.Option("--axes", help=AXES_HELP)] = None,
    offset: Annotated[str | None, typer.Option("--offset", help=OFFSET_HELP)] = None,
    plot: Annotated[Path | None, typer.Option("--plot", help="write estimate vs recorded over time (PNG)")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="machine-readable output")] = False,
) -> None:
    """Score a model against a recording's ground-truth wrench: RMSE, bias, correlation, slope per component."""
    from service.errors import WrenchError
    from service.offline.run import run_offline
    from service.offline.score import flag_counts, plot_scores, score, score_table, truth_in_answer_terms

    if not data.is_file():
        _bad(f"--data {data}: no such file")
    if plot is not None and plot.suffix.lower() != ".png":
        _bad(f"--plot {plot}: name a .png file")
    _check_choices(contact, axes)
    bundle, rec, spec = _prepare(model, registry, data, contact, point, axes, offset)
    if rec.wrench is None:
        _bad(f"--data {data} has no ground-truth wrench (f_x .. m_z columns) to score against")
    try:
        result = run_offline(bundle, rec, spec, str(data))
        truth = truth_in_answer_terms(result, rec)
        scores = score(result, truth)
        quantity = result.meta.get("contact", {}).get("model", "wrench")
        what = ("external joint torque" if quantity == "joint_torque"
                else f"{quantity} in {result.meta['frame']} axes")
        title = f"{bundle.robot_id}/{bundle.version} on {data.name}: {what}, {rec.n_samples} samples"
        if plot is not None:
            plot_scores(result, truth, scores, plot, title)
    except WrenchError as exc:
        _bad(str(exc))
    if as_json:
        typer.echo(json.dumps({"model": f"{bundle.robot_id}/{bundle.version}", "data": str(data),
                               "contact": result.meta.get("contact"), "frame": result.meta["frame"],
                               "scores": [s.to_dict() for s in scores], "flags": flag_counts(result),
                               "derived": result.meta.get("derived", []),
                               "plot": None if plot is None else str(plot)}, indent=2))
        return
    typer.echo(score_table(scores, title))
    flags = flag_counts(result)
    n = result.values.shape[0]
    typer.echo("flagged: " + (", ".join(f"{k} {v} of {n}" for k, v in flags.items()) if flags else "none"))
    derivation = result.meta.get("derivation")
    if derivation:
        typer.echo(f"derived from q: {', '.join(derivation.get('channels', []))} ({derivation.get('method')}, "
                   f"cut-off {derivation.get('cutoff_hz')} Hz)")
    if plot is not None:
        typer.echo(f"plot: {plot}")
