"""`wrench diagnose`: the sim-to-real gap diagnosis and its blind selftest.

Usage: `wrench diagnose --robot ID --real REC [--sim REC] [--bundle DIR] [--holdout FRACTION] --out DIR` and
`wrench diagnose selftest --cases N --seed S [--out-of-library M] [--json PATH] [--markdown PATH]`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from service.errors import WrenchError

app = typer.Typer(add_completion=False, invoke_without_command=True,
                  help="Sim-to-real gap diagnosis: where the gap lies, which unmodelled effect causes it, how far "
                       "it shrinks once added.")
console = Console()


@app.callback()
def diagnose_cmd(
    ctx: typer.Context,
    robot_id: Annotated[str | None, typer.Option("--robot", help="robot id or description path")] = None,
    real: Annotated[Path | None, typer.Option("--real", "--recording",
                                              help="the measured recording (.parquet or .csv)")] = None,
    sim: Annotated[Path | None, typer.Option("--sim", help="the matching simulated recording (optional)")] = None,
    bundle: Annotated[Path | None, typer.Option("--bundle", help="bundle whose estimator is scored")] = None,
    holdout: Annotated[float, typer.Option("--holdout", help="fraction of time blocks held out")] = 0.3,
    out: Annotated[Path | None, typer.Option("--out", help="directory for report.json, report.html, PNGs")] = None,
    seed: Annotated[int, typer.Option("--seed", help="seed of the held-out split and the bootstrap")] = 0,
    static: Annotated[bool | None, typer.Option("--static/--moving", help="override the static/moving reading "
                                                                          "(default: from the velocities)")] = None,
) -> None:
    """Diagnose a real recording against the nominal model; `selftest` runs the blind check."""
    if ctx.invoked_subcommand is not None:
        return
    if real is None or robot_id is None or out is None:
        console.print(ctx.get_help())
        console.print("[red]error:[/red] --robot, --real and --out are required (or use `wrench diagnose selftest`)")
        raise typer.Exit(code=2)
    from service.diagnosis.api import diagnose
    from service.recordings import load_recording
    from service.robots import get_robot

    try:
        robot = get_robot(robot_id)
        # The Robot itself: a recording without robot metadata takes it, one that names a robot must be it.
        rec = load_recording(real, robot=robot)
        sim_rec = load_recording(sim, robot=robot) if sim is not None else None
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        with Progress(TextColumn("diagnose"), BarColumn(), TextColumn("{task.percentage:>3.0f} %"),
                      TimeElapsedColumn(), TextColumn("{task.description}"), console=console) as bar:
            task = bar.add_task("", total=1.0)

            def progress(stage: str, done: float) -> None:
                bar.update(task, completed=done, description=stage)

            report = diagnose(rec, robot, sim=sim_rec, bundle=bundle, holdout=holdout, seed=seed, static=static,
                              progress=progress)
            bar.update(task, completed=1.0, description="done")
        paths = report.write(out)
    except WrenchError as exc:
        console.print(f"[red]error:[/red] {exc}")
        raise typer.Exit(code=2) from None
    _print_summary(report.data)
    console.print(f"wrote {', '.join(str(p) for p in paths.values())}")


def _print_summary(d: dict) -> None:
    from service.diagnosis.data import derivation_text

    rec = d["recording"]
    if rec.get("derived"):
        how = derivation_text(rec["derivation"]) if rec.get("derivation") is not None else "numerically"
        console.print(f"derived from the joint positions: {', '.join(rec['derived'])} ({how})")
    else:
        console.print("qd and qdd: as recorded" if not rec.get("static") else "static recording: qd = qdd = 0")
    v = d["verdict"]
    console.print(f"[bold]{v['status']}[/bold]: {v['text']}")
    if d["effects"]:
        t = Table(title="named effects (in selection order)")
        for col in ("effect", "spec", "identified parameters (95 % interval)"):
            t.add_column(col)
        for e in d["effects"]:
            params = "; ".join(f"{p['key']}={p['value']:.4g} [{p['ci95'][0]:.4g}, {p['ci95'][1]:.4g}]"
                               for p in e["params"] if p["identified"])
            eq = f" ≡ {', '.join(e['equivalent'])}" if e["equivalent"] else ""
            t.add_row(e["name"] + eq, e["spec"], params or "–")
        console.print(t)
    r = Table(title="candidates alone (held-out share of the gap explained)")
    for col in ("candidate", "CV held-out", "t", "held-out part"):
        r.add_column(col)
    for row in d["ranking"][:8]:
        r.add_row(row["effect"], f"{100 * row['cv_explained']:.1f} %", f"{row['t']:.1f}",
                  f"{100 * row['holdout_explained']:.1f} %")
    console.print(r)
    sh = d["shrink"]
    s = Table(title="held-out residual RMS per joint")
    for col in ("joint", "before", "after", "shrink", "unit"):
        s.add_column(col)
    for k, (b, a, f, u) in enumerate(zip(sh["before_rms"], sh["after_rms"], sh["shrink"], sh["unit"], strict=True)):
        s.add_row(f"j{k + 1}", f"{b:.4g}", f"{a:.4g}", f"{100 * f:.1f} %", u)
    console.print(s)
    w = d["wrench"]
    if w.get("available", True):
        from service.numbers import number, quantity

        console.print(f"wrench error ({w['estimator']}): force {number(w['force_before_rms'])} -> "
                      f"{quantity(w['force_after_rms'], 'N')}, moment {number(w['moment_before_rms'])} -> "
                      f"{quantity(w['moment_after_rms'], 'N·m')}")
    else:
        console.print(f"wrench error ({w['estimator']}): not available: {w['reason']}")
    nf = d["noise_floor"]
    if nf["per_joint"] is not None:
        console.print("noise floor: " + ", ".join(f"j{k + 1} {v:.3g} {u}" for k, (v, u) in
                                                  enumerate(zip(nf["per_joint"], nf["unit"], strict=True))))
    tt = Table(title="time per stage")
    tt.add_column("stage")
    tt.add_column("s", justify="right")
    for k, v in d["timing_s"].items():
        tt.add_row(k, f"{v:.2f}")
    console.print(tt)


@app.command("selftest")
def selftest_cmd(
    cases: Annotated[int, typer.Option("--cases", help="library cases (random robot, scenario, 0-3 effects)")] = 50,
    seed: Annotated[int, typer.Option("--seed")] = 0,
    out_of_library: Annotated[int | None, typer.Option("--out-of-library", help="cases with a disturbance "
                                                                                "periodic in time, outside the "
                                                                                "effect library (default cases // 5, "
                                                                                ">= 2)")] = None,
    json_path: Annotated[Path | None, typer.Option("--json", help="write every case and the summary as JSON")] = None,
    markdown: Annotated[Path | None, typer.Option("--markdown", help="write the tables as markdown")] = None,
    independent: Annotated[bool, typer.Option("--independent", help="score on the independent generator's cases "
                                                                    "instead (--cases per robot)")] = False,
    robots: Annotated[str, typer.Option("--robots", help="with --independent: comma-separated robots")] =
        "panda,ur5,iiwa7",
) -> None:
    """The blind check: hidden random effects, diagnosis without being told, precision/recall/params/shrink."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    if independent:
        if cases < 1:
            console.print("--cases must be >= 1 (cases per robot with --independent)")
            raise typer.Exit(2)
        _independent(cases, seed, robots, json_path, markdown)
        return
    from service.diagnosis.selftest import run_selftest, table_markdown, write_json

    with Progress(TextColumn("selftest"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  console=console) as bar:
        task = bar.add_task("cases", total=None)

        def progress(done: int, total: int, case: object) -> None:
            bar.update(task, completed=done, total=total)

        result = run_selftest(cases, seed, out_of_library, progress=progress)
    _print_selftest(result)
    if json_path is not None:
        write_json(result, json_path)
        console.print(f"wrote {json_path}")
    if markdown is not None:
        markdown.write_text(table_markdown(result))
        console.print(f"wrote {markdown}")


def _independent(per_robot: int, seed: int, robots: str, json_path: Path | None, markdown: Path | None) -> None:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from service.diagnosis.independent import TARGETS, run_independent, write
    from service.robots import list_robot_ids

    ids = [r.strip() for r in robots.split(",") if r.strip()]
    known = set(list_robot_ids())
    bad = [r for r in ids if r not in known]
    if not ids or bad:
        console.print(f"--robots: unknown {', '.join(bad) or '(none given)'}; choose from {', '.join(sorted(known))}")
        raise typer.Exit(2)
    with Progress(TextColumn("independent selftest"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  TextColumn("{task.description}"), console=console) as bar:
        task = bar.add_task("", total=per_robot * len(ids))

        def progress(done: int, total: int, case: object) -> None:
            bar.update(task, completed=done, total=total, description=getattr(case, "case_id", ""))

        result = run_independent(ids, per_robot, seed, progress=progress)
    s = result["summary"]
    t = Table(title=f"independent selftest: {s['cases']} cases, seed {seed}")
    for col in ("measure", "value", "target"):
        t.add_column(col)
    for key, label in (("top", "top effect"), ("precision", "precision (effect@joint)"), ("recall", "recall"),
                       ("recall_above_barely", "recall above 'barely'"), ("coverage", "95 % interval coverage"),
                       ("unexplained", "out-of-library 'unexplained'"), ("no_false_name", "no false name")):
        v = s[key]
        t.add_row(label, "n/a" if v != v else f"{100 * v:.1f} %",
                  f">= {100 * TARGETS[key]:.0f} %" if key in TARGETS else "")
    console.print(t)
    command = f"wrench diagnose selftest --independent --cases {per_robot} --seed {seed} --robots {','.join(ids)}"
    write(result, json_path, markdown, command)
    for p in (json_path, markdown):
        if p is not None:
            console.print(f"wrote {p}")


def _print_selftest(result: dict) -> None:
    t = Table(title=f"selftest: {result['cases_n']} library + {result['out_of_library_n']} out-of-library cases, "
                    f"seed {result['seed']}")
    for col in ("#", "robot", "scenario", "hidden", "named", "TP/FP/FN", "top", "params ok", "shrink", "verdict"):
        t.add_column(col)
    for c in result["cases"]:
        hidden = ", ".join(h.split("(")[0] for h in c["hidden"]) or "none"
        ok = sum(p["rel_error"] <= 0.1 for p in c["params"])
        t.add_row(str(c["index"]), c["robot"], c["scenario"], hidden, ", ".join(c["found"]) or "none",
                  f"{c['tp']}/{c['fp']}/{c['fn']}", "–" if c["top_right"] is None else ("yes" if c["top_right"] else
                                                                                        "no"),
                  f"{ok}/{len(c['params'])}", "–" if c["shrink"] is None else f"{100 * c['shrink']:.0f} %",
                  c["verdict"] or c["error"][:30])
    console.print(t)
    s = result["summary"]
    summary = Table(title="summary")
    summary.add_column("measure")
    summary.add_column("value")

    def pct(v: float | None) -> str:
        return "–" if v is None else f"{100 * v:.1f} %"

    for key in ("top_ranked_right", "precision", "recall_detectable", "recall_all_hidden", "precision_lenient",
                "recall_detectable_lenient", "params_within_10pct", "shrink_median", "shrink_ge_80pct",
                "shrink_ge_80pct_raw", "shrink_ge_80pct_deterministic",
                "unexplained_ool", "ool_no_false_effect"):
        summary.add_row(key, pct(s[key]))
    summary.add_row("hidden effects by status", str(s["hidden_status"]))
    summary.add_row("zero-effect cases clean", f"{s['zero_effect_clean']}/{s['zero_effect_cases']}")
    console.print(summary)
