"""Write a diagnosis: report.json, PNG plots and a self-contained report.html (plots embedded as base64 PNGs).

Plots (matplotlib, Agg backend; without matplotlib the HTML says so and the JSON is complete anyway):
- rms_per_joint.png: held-out residual RMS per joint before and after the fitted effects, with the noise floor;
- residual_time.png: held-out residual against time for the joints with the largest gap, before and after;
- residual_velocity.png: binned mean and RMS of the held-out residual against joint velocity, before and after;
- breakdown.png: the largest regional cells of the gap against their share of the samples;
- ranking.png: each candidate's cross-validated held-out share of the gap when fitted alone;
- wrench.png: the estimator's held-out wrench RMS per axis before and after.
"""

from __future__ import annotations

import base64
import html
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

PLOTS = ("rms_per_joint", "residual_time", "residual_velocity", "breakdown", "ranking", "wrench")


def _json_default(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, Path):
        return str(x)
    return str(x)


def _clean(x: Any) -> Any:
    """Replace non-finite floats by None (strict JSON)."""
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_clean(v) for v in x]
    if isinstance(x, float | np.floating):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def write_report(report: Any, out: Path) -> dict[str, Path]:
    """Write report.json, the PNGs and report.html into `out`; returns their paths by name."""
    out.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}
    data = _clean(report.data)
    p = out / "report.json"
    p.write_text(json.dumps(data, indent=2, default=_json_default, ensure_ascii=False))
    paths["json"] = p
    pngs: dict[str, bytes] = {}
    plot_error = ""
    try:
        pngs = _plots(report)
    except ImportError as exc:  # matplotlib is an optional dependency
        plot_error = f"plots not drawn: {exc}"
    for name, blob in pngs.items():
        p = out / f"{name}.png"
        p.write_bytes(blob)
        paths[name] = p
    p = out / "report.html"
    p.write_text(_html(data, pngs, plot_error), encoding="utf-8")
    paths["html"] = p
    return paths


# --- plots -------------------------------------------------------------------------------------------------------

def _plots(report: Any) -> dict[str, bytes]:
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = report.data
    a = report.arrays
    out: dict[str, bytes] = {}

    def save(fig: Any, name: str) -> None:
        buf = io.BytesIO()
        fig.tight_layout()
        fig.savefig(buf, format="png", dpi=90)
        plt.close(fig)
        out[name] = buf.getvalue()

    unit = d["shrink"]["unit"]
    n = len(d["shrink"]["before_rms"])
    x = np.arange(n)
    fig, ax = plt.subplots(figsize=(7, 3.2))
    ax.bar(x - 0.2, d["shrink"]["before_rms"], 0.4, label="nominal model")
    ax.bar(x + 0.2, d["shrink"]["after_rms"], 0.4, label="with fitted effects")
    if d["shrink"].get("noise_floor") is not None:
        # A dashed step per joint, drawn over the bars (a marker alone vanished where the floor is small).
        nf = np.asarray(d["shrink"]["noise_floor"], float)
        ax.hlines(nf, x - 0.45, x + 0.45, colors="crimson", linestyles="--", linewidth=1.6, zorder=3,
                  label="noise floor")
        if np.all(nf > 0) and np.max(d["shrink"]["before_rms"]) > 30 * np.min(nf):
            ax.set_yscale("log")
    ax.set_xticks(x, [f"j{k + 1}" for k in range(n)])
    ax.set_ylabel(f"held-out residual RMS ({'/'.join(sorted(set(unit)))})")
    ax.legend(fontsize=8)
    ax.set_title("residual per joint, held-out rows")
    save(fig, "rms_per_joint")

    before, after = a["before"], a["after"]
    order = np.argsort(-np.mean(before**2, axis=0))[:3]
    fig, axes = plt.subplots(len(order), 1, figsize=(8, 2.0 * len(order)), sharex=True, squeeze=False)
    for ax, j in zip(axes[:, 0], order, strict=True):
        ax.plot(a["t"], before[:, j], ".", ms=1.5, label="nominal", alpha=0.6)
        ax.plot(a["t"], after[:, j], ".", ms=1.5, label="with effects", alpha=0.6)
        ax.set_ylabel(f"j{j + 1} ({unit[j]})")
    axes[0, 0].legend(fontsize=8, markerscale=6)
    axes[-1, 0].set_xlabel("t (s)")
    axes[0, 0].set_title("held-out residual against time (joints with the largest gap)")
    save(fig, "residual_time")

    fig, axes = plt.subplots(1, len(order), figsize=(3.2 * len(order), 2.8), squeeze=False)
    vlim = a["vlimit"]
    refs = d["breakdown"].get("velocity_reference") or [{"source": "velocity limit"}] * len(vlim)
    ref_label = ["velocity limit" if r["source"] == "velocity limit" else "recorded speed (p99)" for r in refs]
    for ax, j in zip(axes[0], order, strict=True):
        v = a["qd"][:, j] / vlim[j]
        edges = np.linspace(-1, 1, 41) if np.ptp(v) > 0 else np.array([-1e-9, 1e-9])
        idx = np.clip(np.digitize(v, edges) - 1, 0, len(edges) - 2)
        mid = 0.5 * (edges[:-1] + edges[1:])
        for arr, lab in ((before, "nominal"), (after, "with effects")):
            m = np.array([arr[idx == k, j].mean() if np.any(idx == k) else np.nan for k in range(len(mid))])
            ax.plot(mid, m, "-", label=lab)
        ax.set_xlabel(f"qd_{j + 1} / {ref_label[j]}")
        ax.set_ylabel(f"mean residual ({unit[j]})")
        ax.set_title(f"j{j + 1}", fontsize=9)
    axes[0, 0].legend(fontsize=8)
    save(fig, "residual_velocity")

    cells = []
    for dim in ("reach", "condition_number", "velocity", "direction", "payload", "base_orientation", "time"):
        if len(d["breakdown"].get(dim, [])) < 2:  # a single cell holds everything: nothing to compare
            continue
        for c in d["breakdown"].get(dim, [])[:3]:
            cells.append((f"{dim}: {c['cell']}", c["share"], c["sample_share"]))
    cells.sort(key=lambda c: -c[1])
    cells = cells[:14][::-1]
    fig, ax = plt.subplots(figsize=(9, 0.35 * len(cells) + 1.2))
    y = np.arange(len(cells))
    ax.barh(y + 0.2, [c[1] for c in cells], 0.4, label="share of the squared gap")
    ax.barh(y - 0.2, [c[2] for c in cells], 0.4, label="share of the samples")
    ax.set_yticks(y, [c[0] for c in cells], fontsize=7)
    ax.legend(fontsize=8)
    ax.set_title("where the gap lies (largest cells)")
    save(fig, "breakdown")

    rk = d["ranking"][:12][::-1]
    fig, ax = plt.subplots(figsize=(7, 0.3 * len(rk) + 1))
    ax.barh(np.arange(len(rk)), [max(r["cv_explained"], 0.0) for r in rk])
    ax.set_yticks(np.arange(len(rk)), [r["effect"] for r in rk], fontsize=8)
    ax.set_xlabel("cross-validated held-out share of the gap explained (alone)")
    save(fig, "ranking")

    w = d["wrench"]
    fig, ax = plt.subplots(figsize=(6, 3))
    x = np.arange(6)
    ax.bar(x - 0.2, w["before_rms"], 0.4, label="nominal model")
    ax.bar(x + 0.2, w["after_rms"], 0.4, label="with fitted effects")
    ax.set_xticks(x, w["axes"])
    ax.set_ylabel("held-out wrench error RMS (N, N·m)")
    ax.legend(fontsize=8)
    ax.set_title("downstream wrench error")
    save(fig, "wrench")
    return out


# --- html --------------------------------------------------------------------------------------------------------

def _fmt(v: Any, digits: int = 4) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return f"{v:,}"
    if isinstance(v, float):
        if not math.isfinite(v):
            return "–"
        return f"{v:.{digits}g}"
    if isinstance(v, list):
        return "[" + ", ".join(_fmt(x, digits) for x in v) + "]"
    return html.escape(str(v))


def _table(rows: list[dict[str, Any]], cols: list[tuple[str, str]], pct: tuple[str, ...] = ()) -> str:
    head = "".join(f"<th>{html.escape(label)}</th>" for _, label in cols)
    body = []
    for r in rows:
        cells = []
        for key, _ in cols:
            v = r.get(key)
            cells.append(f"<td>{100 * v:.1f} %</td>" if key in pct and isinstance(v, float) else f"<td>{_fmt(v)}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    return f"<table><tr>{head}</tr>{''.join(body)}</table>"


def _html(d: dict[str, Any], pngs: dict[str, bytes], plot_error: str) -> str:
    def img(name: str) -> str:
        if name not in pngs:
            return ""
        return f'<img alt="{name}" src="data:image/png;base64,{base64.b64encode(pngs[name]).decode()}">'

    rec = d["recording"]
    parts = [f"<h1>Sim-to-real gap diagnosis — {html.escape(d['robot'])}</h1>"]
    v = d["verdict"]
    parts.append(f"<p class='verdict {html.escape(v['status'].replace(' ', '-'))}'><b>{html.escape(v['status'])}"
                 f"</b>: {html.escape(v['text'])}</p>")
    if d["effects"]:
        parts.append("<p>Named effects: <code>" + html.escape(d["spec"]) + "</code></p>")
    parts.append(
        f"<p>{rec['samples']:,} samples, {rec['dof']} joints, {rec['episodes']} episode(s), {rec['duration_s']:.1f} s"
        f" at {rec['rate_hz']:.0f} Hz, {'static poses' if rec['static'] else 'moving'}; channel {rec['channel']} "
        f"({'/'.join(sorted(set(rec['unit'])))}); ground-truth wrench: {_fmt(rec['has_wrench'])}. Nominal "
        f"prediction: {html.escape(d['nominal'])}. Held out: {d['split']['holdout_rows']:,} rows in "
        f"{d['split']['blocks']} time blocks ({100 * d['split']['holdout_fraction']:.0f} %), "
        f"{d['split']['cv_folds']}-fold time-blocked cross-validation on the rest.</p>")
    parts.append("<h2>1. Where the gap lies</h2>")
    parts.append(_table(d["breakdown"]["joint"], [("cell", "joint"), ("share", "share of squared gap"),
                                                  ("rms", "RMS"), ("unit", "unit")], pct=("share",)))
    if "wrench_axis" in d["breakdown"]:
        parts.append(f"<p>Wrench error of the {html.escape(d['breakdown'].get('wrench_estimator', 'estimator'))} by "
                     f"axis (forces and moments each sum to 100 %; "
                     f"{d['breakdown'].get('wrench_excluded_near_singular', 0):,} near-singular poses left out):</p>")
        parts.append(_table(d["breakdown"]["wrench_axis"], [("cell", "axis"), ("group", "group"),
                                                            ("share", "share"), ("rms", "RMS"), ("unit", "unit")],
                            pct=("share",)))
    parts.append(img("breakdown"))
    odd = [r for r in d["breakdown"].get("velocity_reference", []) if r["source"] != "velocity limit"]
    if odd:
        parts.append("<p class='note'>Velocity bands relative to the motion recorded at "
                     + "; ".join(f"{r['joint']}: {html.escape(r['source'])}" for r in odd) + ".</p>")
    for dim in ("reach", "condition_number", "velocity", "direction", "payload", "base_orientation", "time"):
        cells = d["breakdown"].get(dim, [])
        if not cells:
            continue
        cols = [("cell", dim.replace("_", " ")), ("share", "share of squared gap"),
                ("sample_share", "share of samples"), ("rms", "RMS")]
        if cells and "force_share" in cells[0]:
            cols += [("force_share", "share of force error²"), ("moment_share", "share of moment error²")]
        parts.append(f"<h3>{html.escape(dim.replace('_', ' '))}</h3>")
        parts.append(_table(cells, cols, pct=("share", "sample_share", "force_share", "moment_share")))
    parts.append("<h2>2. Which effect causes it</h2>")
    parts.append("<p>Every candidate fitted alone to the nominal residual, ranked by the share of the (per-joint "
                 "normalised) squared residual it explains on held-out data: cross-validated over time blocks of "
                 "the fitting part, and on the held-out part after a fit on the whole fitting part.</p>")
    parts.append(_table(d["ranking"], [("effect", "candidate"), ("cv_explained", "CV held-out explained"),
                                       ("t", "t (blocks)"), ("holdout_explained", "held-out explained"),
                                       ("coefficients", "coefficients")],
                        pct=("cv_explained", "holdout_explained")))
    parts.append(img("ranking"))
    parts.append("<p>Forward selection: " + html.escape(d["selection"]["rule"]) + ".</p><ul>")
    for s in d["selection"]["steps"]:
        parts.append(f"<li>step {s['step']}: {html.escape(s['decision'])}</li>")
    for s in d["selection"]["dropped"]:
        parts.append(f"<li>dropped {html.escape(s['effect'])}: {html.escape(s['why'])}</li>")
    parts.append("</ul>")
    for e in d["effects"]:
        eq = f" (indistinguishable here from {', '.join(e['equivalent'])})" if e["equivalent"] else ""
        parts.append(f"<h3><code>{html.escape(e['spec'])}</code>{html.escape(eq)}</h3>")
        parts.append(_table(e["params"], [("key", "parameter"), ("value", "value"), ("ci95", "95 % interval"),
                                          ("std", "std"), ("identified", "identified (CI within ±10 %)")]))
        for note in e["notes"]:
            parts.append(f"<p class='note'>{html.escape(note)}</p>")
    if d["not_applicable"]:
        parts.append("<p>Not identifiable from this recording:</p><ul>")
        for u in d["not_applicable"]:
            parts.append(f"<li><b>{html.escape(u['effect'])}</b>: {html.escape(u['reason'])}</li>")
        parts.append("</ul>")
    for u in d.get("not_identifiable", []):
        parts.append(f"<p><b>Not identifiable: {html.escape(u['what'])}</b> ({', '.join(u['joints'])}): "
                     f"{html.escape(u['reason'])}. Expected remainder RMS per joint: {_fmt(u['expected_rms'])} "
                     f"{html.escape(u['unit'][0])}.</p>")
    parts.append("<h2>3. How far it shrinks</h2>")
    sh = d["shrink"]
    rows = [{"joint": f"j{k + 1}", "before": b, "after": a, "shrink": s, "unit": u}
            for k, (b, a, s, u) in enumerate(zip(sh["before_rms"], sh["after_rms"], sh["shrink"], sh["unit"],
                                                  strict=True))]
    parts.append(f"<p>Held-out residual RMS: {sh['total_before_rms']:.4g} → {sh['total_after_rms']:.4g} "
                 f"(shrink {100 * sh['total_shrink']:.1f} %"
                 + (f"; above the noise floor {100 * sh['total_excess_shrink']:.1f} %" if "total_excess_shrink" in sh
                    else "") + ").</p>")
    parts.append(_table(rows, [("joint", "joint"), ("before", "before RMS"), ("after", "after RMS"),
                               ("shrink", "shrink"), ("unit", "unit")], pct=("shrink",)))
    parts.append(img("rms_per_joint"))
    parts.append(img("residual_time"))
    parts.append(img("residual_velocity"))
    w = d["wrench"]
    if w.get("available", True):
        parts.append(f"<p>Downstream: {html.escape(w['estimator'])}, against {html.escape(w['truth'])}, "
                     f"{w['rows']:,} held-out rows ({w['excluded_near_singular']:,} near-singular left out). Force "
                     f"error RMS {w['force_before_rms']:.4g} → {w['force_after_rms']:.4g} N, moment "
                     f"{w['moment_before_rms']:.4g} → {w['moment_after_rms']:.4g} N·m.</p>")
        parts.append(img("wrench"))
    else:
        parts.append(f"<p>Downstream wrench check ({html.escape(w['estimator'])}): not available: "
                     f"{html.escape(w['reason'])}.</p>")
    parts.append("<h2>What remains</h2>")
    parts.append(f"<p>{html.escape(v['text'])}.</p>")
    if d["remainder"]["top_cells"]:
        parts.append(_table(d["remainder"]["top_cells"], [("dimension", "dimension"), ("cell", "cell"),
                                                          ("share", "share of remainder"),
                                                          ("sample_share", "share of samples")],
                            pct=("share", "sample_share")))
    parts.append(_table(d["remainder"]["breakdown"]["joint"], [("cell", "joint"), ("share", "share"),
                                                               ("rms", "RMS"), ("unit", "unit")], pct=("share",)))
    nf = d["noise_floor"]
    if nf["per_joint"] is None:
        parts.append(f"<p>Noise floor: unknown ({html.escape(nf['method'])}).</p>")
    else:
        parts.append(f"<p>Noise floor per joint ({html.escape(nf['method'])}):</p>")
        parts.append(_table([{"joint": f"j{k + 1}", "floor": v, "unit": u} for k, (v, u) in
                             enumerate(zip(nf["per_joint"], nf["unit"], strict=True))],
                            [("joint", "joint"), ("floor", "noise std"), ("unit", "unit")]))
    if plot_error:
        parts.append(f"<p class='note'>{html.escape(plot_error)}</p>")
    for note in d["notes"]:
        parts.append(f"<p class='note'>{html.escape(note)}</p>")
    parts.append("<p class='note'>Time per stage:</p>")
    parts.append(_table([{"stage": k, "seconds": f"{v:.2f}"} for k, v in d["timing_s"].items()],
                        [("stage", "stage"), ("seconds", "s")]))
    style = ("body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}"
             "table{border-collapse:collapse;margin:.5em 0;font-size:90%}td,th{border:1px solid #ccc;"
             "padding:2px 6px;text-align:right}th{background:#eee}td:first-child{text-align:left}"
             "img{max-width:100%;display:block;margin:.5em 0}.note{color:#666;font-size:85%}"
             ".verdict{padding:.5em;border-radius:4px;background:#eef}.unexplained{background:#fee}"
             ".explained{background:#efe}")
    return (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>wrench diagnose — {html.escape(d['robot'])}"
            f"</title><style>{style}</style></head><body>{''.join(parts)}</body></html>")
