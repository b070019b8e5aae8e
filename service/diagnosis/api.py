"""`diagnose(real, robot, ...)`: where the sim-to-real gap lies, which effect causes it, how far it shrinks.

The input is a recording in the documented format (and optionally the matching simulated recording, a bundle whose
estimator is scored). Steps: nominal prediction and split (`data`), breakdown of the gap (`breakdown`), candidate
columns (`candidates`), forward selection with exact re-simulation and cross-validation (`selection`, `fit`),
before/after on the held-out rows (`shrink`). `DiagnosisReport.write(out_dir)` writes report.json, report.html
and the PNG plots (`report`).
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from service.diagnosis.blas import single_threaded_blas
from service.diagnosis.breakdown import Regions, breakdown, top_cells, velocity_reference
from service.diagnosis.candidates import IDENTIFIABLE_FRACTION, Pool, build_candidates, build_context
from service.diagnosis.data import DiagnosisError, Prepared, prepare
from service.diagnosis.fit import Grams
from service.diagnosis.levelchange import level_changes
from service.diagnosis.plausible import offset_accuracy
from service.diagnosis.ripple import period_alternatives
from service.diagnosis.selection import MIN_GAIN, MIN_T, Selection, Selector, Term, Twin
from service.diagnosis.shape import joint_shapes, widen
from service.diagnosis.shrink import WrenchCheck, residual_rms, sensing_gain
from service.diagnosis.verdict import (
    SETTLING_TOLERANCE,
    UNEXPLAINED_FRACTION,
    UNEXPLAINED_NOISE_FACTOR,
    friction_joints,
    say_structure,
    settling_variance,
)
from service.diagnosis.verdict import verdict as judge
from service.recordings import Recording
from service.robots.robot import Robot

#: A coefficient is part of the named effect when it is both significant and practically non-zero.
SIGNIFICANCE = 3.0
PRACTICAL_FRACTION = 0.02
PLOT_POINTS = 20_000
#: Confirmation on the held-out part (its blocks took no part in the choice): where the remainder is still
#: unexplained, a named effect (an own-joint effect: each of its joints) must explain at least this share of the
#: held-out gap above the noise floor at the joints it acts on. Less is what an effect outside the library projects
#: onto a candidate's columns — significant with enough samples, but not an explanation; it is withdrawn.
WITHDRAW_FRACTION = 0.2
#: A joint counts as acted on by a cross-joint effect when the effect moves its held-out prediction by this share of
#: the joint's gap above the noise floor (mean square).
TOUCH_FRACTION = 0.01
#: Effects whose parameters are physically non-negative (friction levels, play, hysteresis, stiffness).
NONNEG_PARAMS = ("coulomb", "viscous", "stribeck", "load_friction", "backlash", "elasticity")


@dataclass
class DiagnosisReport:
    """The diagnosis as JSON-ready data plus the held-out arrays the plots need."""

    data: dict[str, Any]
    arrays: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    #: The named effects as fitted (for `predict_other`); not written to the report files.
    terms: list[Term] = field(default_factory=list, repr=False)

    @property
    def named(self) -> list[str]:
        """Names of the effects the diagnosis names, in the order they were selected."""
        return [e["name"] for e in self.data["effects"]]

    @property
    def verdict(self) -> str:
        return str(self.data["verdict"]["status"])

    def effect(self, name: str) -> dict[str, Any]:
        for e in self.data["effects"]:
            if e["name"] == name:
                return e
        raise KeyError(name)

    def write(self, out_dir: str | Path) -> dict[str, Path]:
        from service.diagnosis.report import write_report

        return write_report(self, Path(out_dir))


def _load_bundle(bundle: Any, robot: Robot) -> Any:
    if bundle is None or not isinstance(bundle, str | Path):
        return bundle
    from service.bundles.load import load_bundle

    loaded = load_bundle(bundle)
    if loaded.robot.id != robot.id:
        raise DiagnosisError(f"bundle {bundle} is for robot {loaded.robot.id}, the recording for {robot.id}")
    return loaded


def diagnose(real: Recording, robot: Robot | str, sim: Recording | None = None, bundle: Any = None,
             holdout: float = 0.3, seed: int = 0, *, max_rows: int = 20_000, static: bool | None = None,
             min_gain: float = MIN_GAIN, min_t: float = MIN_T,
             progress: Callable[[str, float], None] | None = None) -> DiagnosisReport:
    """Diagnose the gap between a real recording and the nominal model of `robot` (see the module docstring).

    real: the measured recording; sim: the matching simulated recording (row by row), otherwise the nominal model is
    simulated on the real recording's poses, motion, gravity and payload; bundle: a bundle directory or loaded
    bundle whose estimator's wrench error is broken down and compared (default: the model-based PFEM); holdout:
    fraction of the time blocks kept for the before/after numbers; static: force the static/moving reading (auto by
    default: static when every recorded joint velocity is zero); progress(stage, fraction done) is called as the
    stages (prepare, fit, selection, held-out check, report) go.
    """
    with single_threaded_blas():
        return _diagnose(real, robot, sim, bundle, holdout, seed, max_rows=max_rows, static=static,
                         min_gain=min_gain, min_t=min_t, progress=progress or (lambda stage, done: None))


def _diagnose(real: Recording, robot: Robot | str, sim: Recording | None, bundle: Any, holdout: float, seed: int, *,
              max_rows: int, static: bool | None, min_gain: float, min_t: float,
              progress: Callable[[str, float], None]) -> DiagnosisReport:
    t_start = time.perf_counter()
    timings: dict[str, float] = {}

    def lap(name: str, t0: float) -> float:
        now = time.perf_counter()
        timings[name] = round(now - t0, 3)
        return now

    if isinstance(robot, str):
        from service.robots import get_robot

        robot = get_robot(robot)
    loaded = _load_bundle(bundle, robot)
    t0 = time.perf_counter()
    progress("prepare: nominal model on the recording", 0.0)
    prep = prepare(real, robot, sim=sim, holdout=holdout, seed=seed, max_rows=max_rows, static=static)
    t0 = lap("prepare", t0)
    progress("breakdown of the gap", 0.05)
    regions = Regions(prep)
    wcheck = WrenchCheck(prep, loaded)
    werr = wcheck.nominal_error()
    werr[~wcheck.ok] = 0.0  # near-singular poses: the pseudo-inverse's error there would drown everything else
    all_rows = np.arange(prep.n)
    bd_before = breakdown(regions, prep.residual, all_rows, prep.unit, werr)
    bd_before["wrench_estimator"] = wcheck.name
    bd_before["wrench_excluded_near_singular"] = int((~wcheck.ok).sum())
    t0 = lap("breakdown", t0)
    progress("fit: candidate columns", 0.1)
    ctx = build_context(prep)
    pool = Pool(ctx.R, prep.dof, prep.factor)
    cands, unavailable = build_candidates(ctx, pool)
    grams = Grams(pool, prep.block[prep.rows], prep.n_blocks)
    del pool
    t0 = lap("candidates", t0)
    selector = Selector(prep, cands, grams, min_gain=min_gain, min_t=min_t)
    selector.on_step = lambda k: progress(f"selection: step {k}", 0.2 + 0.6 * (1 - 0.7 ** k))
    sel = selector.run()
    t0 = lap("selection", t0)
    progress("held-out check", 0.85)
    sel = _confirm(selector, sel, prep)
    t0 = lap("held-out check", t0)
    progress("report: shrink, wrench check, intervals", 0.9)
    named_effects = [_describe(t, sel, prep) for t in sel.terms]
    _flag_large_offsets(named_effects, prep)
    _flag_unresolved_periods(named_effects, sel, prep)
    shapes = joint_shapes(prep, sel.terms, sel.residual)
    widen(named_effects, shapes)
    after = sel.residual
    shrink = residual_rms(prep, prep.residual, after)
    effects = selector.twin.effects(sel.terms)
    free_twin = (selector.twin.predict(sel.terms, wrench=False) if sel.terms
                 else prep.nominal_free_tau / prep.factor)
    wrench = wcheck.compare(free_twin, sensing_gain(effects, prep.dof))
    hold_rows = np.flatnonzero(prep.holdout)
    bd_after = breakdown(regions, after[hold_rows], hold_rows, prep.unit)
    t0 = lap("shrink", t0)
    progress("report", 0.97)
    settling = settling_variance(prep, sel.terms)
    level = level_changes(prep, after, shapes, friction_joints(sel.terms))
    verdict = judge(prep, shrink, bd_after, named_effects, settling, level)
    say_structure(verdict, sel.dropped)
    other_shape = [sh for sh in shapes.values() if not sh["twin_shape_accepted"] and sh["joint"] in verdict["joints"]]
    if other_shape:
        verdict["text"] += ". At " + ", ".join(
            f"{sh['joint']} the friction's sign transition is not the twin's tanh(qd / 0.001): best "
            f"{sh['best_shape']}(qd / {sh['best_transition']:g})" for sh in other_shape) + \
            "; the remainder there is largely that shape (the named levels and their intervals are fitted with it)"
    ranking = [_rank_row(s, cands, prep) for s in sel.ranking]
    data: dict[str, Any] = {
        "robot": robot.id,
        "recording": _recording_info(prep),
        "nominal": prep.nominal_source,
        "split": {"holdout_fraction": holdout, "blocks": prep.n_blocks, "holdout_rows": int(prep.holdout.sum()),
                  "fitting_rows": int((~prep.holdout).sum()), "cv_folds": prep.folds, "fit_subsample": len(prep.rows),
                  "seed": seed},
        "noise_floor": {"per_joint": None if prep.noise is None else [float(v) for v in prep.noise],
                        "unit": list(prep.unit), "method": prep.noise_method},
        "gap": {"rms_per_joint": np.sqrt(np.mean(prep.residual**2, axis=0)).tolist(), "unit": list(prep.unit)},
        "breakdown": bd_before,
        "effects": named_effects,
        "spec": ",".join(e["spec"] for e in named_effects),
        "spec_fitted": ",".join(e["spec_fitted"] for e in named_effects),
        "ranking": ranking,
        "friction_shape": list(shapes.values()),
        "selection": {"rule": f"per-joint effects are scored joint by joint, the others as a whole: an option must "
                              f"explain >= {100 * min_gain:g} % of what remains (of the joint, for per-joint "
                              f"effects) on cross-validated held-out blocks, with a block t or Wilcoxon z >= "
                              f"{min_t:g}; among options within one standard error (or {100 * min_gain:g} %) of the "
                              "best, the fewest coefficients; the twin is re-simulated after each step; a backward "
                              "check drops what no longer earns its place, nested friction models get one name, "
                              "joints without a significant coefficient are dropped, and so are joints where an "
                              "effect's physically non-negative parameter (friction level, play, compliance) comes "
                              f"out negative; last, on the held-out part, where the gap stays unexplained an effect "
                              f"(each joint of a per-joint effect, and the per-joint effects at one joint together) "
                              f"must explain >= {100 * WITHDRAW_FRACTION:g} % of the gap above the noise floor where "
                              "it acts, or it is withdrawn",
                      "steps": sel.steps, "dropped": sel.dropped,
                      "twin_simulations": selector.twin.calls},
        "not_applicable": [{"effect": u.name, "reason": u.reason} for u in unavailable],
        "not_identifiable": [] if settling is None else [{
            "what": "the settling fraction of the friction held at rest",
            "joints": [f"j{j + 1}" for j in np.flatnonzero(settling > 0)],
            "expected_rms": np.sqrt(settling).tolist(), "unit": list(prep.unit),
            "reason": "a drive that stops keeps some fraction of its friction level; that fraction changes from "
                      "pose to pose and is in no recorded channel, so only its mean (held_j) is fitted. With a "
                      "fraction uniform in [0, 1] what remains has the RMS |held| / sqrt(3) per joint "
                      "(expected_rms); the shrink of a static recording with friction cannot exceed about 50 % "
                      "at those joints. The approach direction itself is inferred from the order of the poses: for "
                      "a pose the robot reached from one that is not recorded (the first of a group) it is a guess"}],
        "candidate_notes": {c.name: c.notes for c in cands if c.notes},
        "shrink": shrink,
        "wrench": wrench,
        "remainder": {"breakdown": bd_after, "top_cells": top_cells(bd_after)},
        "verdict": verdict,
        "notes": prep.notes + [
            "noise, quantisation, current ripple and commutation are not candidates: the first two are the sensor "
            "floor (zero-mean, random); the last two are periodic in the motor's electrical angle, which the "
            "diagnosis has no model of: where they matter they stay in the remainder, reported as unexplained. A "
            "gear ripple periodic in the joint angle (joint side, or motor side where the description states the "
            "gear ratios) is a candidate (gear_ripple)",
        ],
        "timing_s": timings | {"total": round(time.perf_counter() - t_start, 3)},
    }
    arrays = _plot_arrays(prep, after) | {"holdout": prep.holdout, "nominal": prep.nominal,
                                          "prediction": sel.prediction}
    return DiagnosisReport(data, arrays, list(sel.terms))


def _flag_unresolved_periods(named: list[dict[str, Any]], sel: Selection, prep: Prepared) -> None:
    """A ripple whose period other periods fit as well: its period, amplitude and phase are not identified."""
    term = next((t for t in sel.terms if t.cand.name == "gear_ripple"), None)
    effect = next((e for e in named if e["name"] == "gear_ripple"), None)
    if term is None or effect is None:
        return
    for k, alts in period_alternatives(prep, term, sel.residual).items():
        zs = ", ".join(f"{a['cycles_per_rev']:g}" for a in alts)
        for p in effect["params"]:
            if p["key"].rsplit("_j", 1)[-1] != str(k + 1):
                continue
            p["identified"] = False
            p["note"] = (f"the period is not resolved over this motion: {zs} cycles per revolution (with an "
                         "offset) fit what the ripple explains as well")
            if p["key"].startswith("amplitude_j"):
                amps = [a["amplitude"] for a in alts]
                p["ci95"] = [float(min([p["ci95"][0], *amps])), float(max([p["ci95"][1], *amps]))]


def _flag_large_offsets(named: list[dict[str, Any]], prep: Prepared) -> None:
    """A sensor offset above the datasheet accuracy is named, with a note saying so (check the sensor's zero)."""
    acc = offset_accuracy(prep)
    for e in named:
        if e["name"] != "sensor_offset" or acc is None:
            continue
        big = [(p["key"], p["value"], acc[int(p["key"][1:]) - 1]) for p in e["params"]
               if p["key"][1:].isdigit() and abs(p["value"]) > acc[int(p["key"][1:]) - 1]]
        if big:
            e["notes"].append("large offset: " + ", ".join(f"{k} = {v:.4g} beyond the sensor's stated accuracy "
                                                           f"{a:.3g}" for k, v, a in big)
                              + " (relative error x range); check the sensor's zero and calibration")


def predict_other(report: DiagnosisReport, rec: Recording, robot: Robot) -> dict[str, Any]:
    """The named effects, as fitted, on another recording of the same robot (whole trajectories not fitted).

    The twin with the fitted effects is re-simulated on `rec`'s own motion; every row of `rec` counts. Returns the
    residual RMS per joint of the nominal model and of the twin with the effects, and the shrink (1 - after/before),
    per joint and over all joints.
    """
    with single_threaded_blas():
        prep = prepare(rec, robot, holdout=0.3, seed=0, max_rows=20_000)
        before = prep.residual
        if report.terms:
            ctx = build_context(prep)
            cands, _ = build_candidates(ctx, Pool(ctx.R, prep.dof, prep.factor))
            by_name = {c.name: c for c in cands}
            terms = [Term(by_name[t.cand.name], t.choice, t.gridvals, t.theta.copy(), t.mask.copy(), t.grid_std)
                     for t in report.terms if t.cand.name in by_name]
            after = prep.measured - Twin(prep).predict(terms)
        else:
            after = before
    b = np.sqrt(np.mean(before**2, axis=0))
    a = np.sqrt(np.mean(after**2, axis=0))
    tb, ta = float(np.sqrt(np.mean(before**2))), float(np.sqrt(np.mean(after**2)))
    with np.errstate(divide="ignore", invalid="ignore"):
        shrink = np.where(b > 0, 1.0 - a / b, 0.0)
    return {"rows": prep.n, "unit": list(prep.unit), "before_rms": b.tolist(), "after_rms": a.tolist(),
            "shrink": shrink.tolist(), "total_before_rms": tb, "total_after_rms": ta,
            "total_shrink": 1.0 - ta / tb if tb > 0 else 0.0,
            "noise_floor": None if prep.noise is None else [float(v) for v in prep.noise]}


def _spread(draws: np.ndarray | None, p: int) -> np.ndarray:
    return draws.std(axis=0) if draws is not None else np.zeros(p)


def _coef_std(t: Term, sel: Selection) -> np.ndarray:
    """Per coefficient: the larger of the block-bootstrap and the posterior std."""
    return np.maximum(_spread(sel.boot.get(t.cand.name), t.cand.p), _spread(sel.posterior.get(t.cand.name), t.cand.p))


def _active(t: Term, sel: Selection) -> np.ndarray:
    """Coefficients named: significant and practically non-zero.

    Vector-valued effects (base tilt, payload) keep all their coefficients: zeroing one would turn the vector.
    """
    if not all(re.search(r"j\d+$", lab) for lab in t.cand.labels):
        return t.mask.copy()
    std = _coef_std(t, sel)
    return t.mask & (np.abs(t.theta) > SIGNIFICANCE * std) & (np.abs(t.theta) > PRACTICAL_FRACTION * t.cand.scales)


def _param_draws(t: Term, draws: np.ndarray | None, mask: np.ndarray) -> list[dict[str, float]]:
    if draws is None:
        return []
    return [t.cand.params(np.where(mask, d, 0.0), t.gridvals) for d in draws]


def _describe(t: Term, sel: Selection, prep: Prepared) -> dict[str, Any]:
    mask = _active(t, sel)
    notes = list(t.cand.notes)
    if not mask.any():
        mask = t.mask.copy()
        notes.append("no single coefficient is separately significant (they are correlated); their combination "
                     "is what the cross-validation selected")
    theta = np.where(mask, t.theta, 0.0)
    point = t.cand.params(theta, t.gridvals)
    boot = _param_draws(t, sel.boot.get(t.cand.name), mask)
    post = _param_draws(t, sel.posterior.get(t.cand.name), mask)
    params = []
    for key, value in point.items():
        spreads = []
        for samples in (boot, post):
            vals = np.array([s.get(key, 0.0) for s in samples], dtype=float)
            vals = vals[np.isfinite(vals)]
            if key == "azimuth_deg" or key.startswith("phase_deg_j"):  # an angle: spread about the estimate, wrapped
                vals = value + (vals - value + 180.0) % 360.0 - 180.0
            if len(vals) > 1:
                spreads.append((float(vals.std()), vals))
        if spreads:
            sd, vals = max(spreads, key=lambda x: x[0])
            lo, hi = np.percentile(vals, [2.5, 97.5])
        else:
            sd, lo, hi = float("nan"), float("nan"), float("nan")
        rel = sd / abs(value) if value != 0.0 and np.isfinite(value) and np.isfinite(sd) else float("inf")
        ident = bool(rel <= 0.05) and not any(key.startswith(u) for u in t.cand.unidentified)
        params.append({"key": key, "value": float(value), "ci95": [float(lo), float(hi)], "std": sd,
                       "identified": ident})
    if t.gridvals is not None and t.cand.grid_label:
        gv = np.atleast_1d(t.gridvals)
        gs = np.atleast_1d(t.grid_std) if t.grid_std is not None else np.full(len(gv), np.inf)
        for p in params:
            if p["key"].startswith(t.cand.grid_label + "_j") or p["key"] == t.cand.grid_label:
                k = 0 if p["key"] == t.cand.grid_label else int(p["key"].split("_j")[1]) - 1
                rel = float(gs[min(k, len(gs) - 1)])
                p["std"] = p["value"] * rel if np.isfinite(rel) else float("inf")
                p["ci95"] = [p["value"] * float(np.exp(-2 * rel)), p["value"] * float(np.exp(2 * rel))] \
                    if np.isfinite(rel) else [float("nan"), float("nan")]
                p["identified"] = bool(np.isfinite(rel) and rel <= 0.05)
                p["note"] = "grid search with parabolic refinement; std from the fit's curvature"
    if t.cand.name == "gear_ripple":
        for p in params:
            if p["key"].startswith("cycles_per_rev_j"):
                p["note"] = ("the best-fitting value of a discrete grid of periods (see the candidate's notes): "
                             "its interval is that grid value")
            elif p["key"].startswith("phase_deg_j"):
                p["note"] = "phase of A sin(z q + phi), degrees; interval about the estimate, wrapped"
    if t.cand.name == "base_tilt":
        deg = next(p for p in params if p["key"] == "deg")
        az = next(p for p in params if p["key"] == "azimuth_deg")
        az["identified"] = bool(deg["identified"] and np.isfinite(az["std"]) and az["std"] <= np.rad2deg(0.05))
        az["note"] = "identified when the tilt is and its std is below 0.05 rad (2.9°)"
    for p in params:
        fixed = _fixed_by(t, p["key"])
        if fixed:
            p["identified"], p["note"] = False, fixed
        if t.cand.name in NONNEG_PARAMS and p["value"] < 0 and not p["key"].startswith(("vs_", "x0_")):
            p["identified"], p["note"] = False, "negative: not physical (the twin uses 0 where it must)"
    if t.cand.name == "drift" and not next((p["identified"] for p in params if p["key"] == "T"), False):
        for p in params:
            if p["key"].startswith("j"):
                p["identified"] = False
                p["note"] = "A and T are not separable over this recording (see end_j)"
    coef_std = _coef_std(t, sel)
    coefs = [{"label": lab, "value": float(v), "std": float(s), "scale": float(sc),
              "identifiable": bool(s < IDENTIFIABLE_FRACTION * sc), "active": bool(m)}
             for lab, v, s, sc, m, on in zip(t.cand.labels, t.theta, coef_std, t.cand.scales, mask, t.mask,
                                             strict=True) if on]
    return {"name": t.cand.name, "spec": _spec(t, theta),
            "spec_fitted": _spec(t, t.theta), "equivalent": list(t.cand.equivalent),
            "params": params, "coefficients": coefs, "notes": notes}


def _fixed_by(t: Term, key: str) -> str:
    """Why a parameter is not identified when the fit fixed one of its coefficients (nested friction models)."""
    if t.cand.name == "stribeck" and (key.startswith("fs_j") or key.startswith("vs_j")):
        j = key.split("_j")[1]
        if not t.mask[t.cand.labels.index(f"dfs_j{j}")]:
            return "fs - fc is not distinguishable from 0 at this joint (fixed at 0: Coulomb friction there)"
    return ""


def _spec(t: Term, theta: np.ndarray) -> str:
    effect = t.cand.to_effect(theta, t.gridvals)
    if effect is not None:
        return effect.to_spec()
    assert t.cand.spec is not None, t.cand.name
    return t.cand.spec(theta, t.gridvals)


def _rank_row(s: Any, cands: list[Any], prep: Prepared) -> dict[str, Any]:
    cand = next(c for c in cands if c.name == s.name)
    row = {"effect": s.name, "cv_explained": s.cv_gain, "t": s.t, "holdout_explained": s.holdout_gain,
           "coefficients": s.p, "equivalent": list(cand.equivalent)}
    if s.cv is not None and len(s.cv.theta) == cand.p:
        try:
            row["params_alone"] = cand.params(s.cv.theta, s.gridvals)
        except Exception:  # noqa: BLE001 - a ranking row never fails the report
            row["params_alone"] = {}
    return row


def _confirm(selector: Selector, sel: Selection, prep: Prepared, rounds: int = 2) -> Selection:
    """Withdraw named effects that explain too little of the held-out gap where it stays unexplained.

    Per unit (an own-joint effect at one joint, or a whole cross-joint effect): its held-out gain is the drop in
    mean square residual at its joints when it is added to the others (exact re-simulation, parameters as fitted
    on the fitting part), as a share of the nominal gap above the noise floor there. A unit with a gain below
    WITHDRAW_FRACTION at joints whose remainder is still above the unexplained threshold (the settling fraction of
    static friction subtracted) is withdrawn, the worst first, and the rest refitted. Returns `sel` updated.
    """
    from service.diagnosis.selection import weights_for

    hold = prep.holdout
    noise2 = np.zeros(prep.dof) if prep.noise is None else np.asarray(prep.noise, float) ** 2
    scale = np.maximum(np.sqrt(np.mean(prep.measured**2, axis=0)), 1e-300)
    ms_before = np.mean(prep.residual[hold] ** 2, axis=0)
    excess_before = np.maximum(ms_before - noise2, 1e-18 * scale**2)
    terms = sel.terms
    pred = sel.prediction
    withdrawn = False
    for _ in range(4 * max(1, len(terms))):
        if not terms:
            break
        ms_after = np.mean((prep.measured - pred)[hold] ** 2, axis=0)
        settle = settling_variance(prep, terms)
        settle = np.zeros(prep.dof) if settle is None else settle
        open_j = ((ms_after - noise2 - SETTLING_TOLERANCE * settle > UNEXPLAINED_FRACTION * ms_before)
                  & (ms_after > UNEXPLAINED_NOISE_FACTOR**2 * noise2) & (ms_before > (1e-9 * scale) ** 2))
        if not open_j.any():
            break
        units = [[u] for u in selector._units(terms)]
        # Own-joint effects at one joint together too: two that cancel each other each look indispensable.
        for j in range(prep.dof):
            at_j = [(i, m & (terms[i].cand.coef_joint == j)) for i, m in selector._units(terms)
                    if terms[i].cand.coef_joint is not None and np.any(m & (terms[i].cand.coef_joint == j))]
            if len(at_j) > 1:
                units.append(at_j)
        worst = None
        for group in units:
            rest = [o.copy() for o in terms]
            for i, unit in group:
                rest[i].mask = rest[i].mask & ~unit
                rest[i].theta = np.where(rest[i].mask, rest[i].theta, 0.0)
            rest = [o for o in rest if o.mask.any()]
            p_without = selector.twin.predict(rest) if rest else prep.nominal
            ms_without = np.mean((prep.measured - p_without)[hold] ** 2, axis=0)
            own = [terms[i].cand.coef_joint for i, _ in group]
            if all(c is not None for c in own):
                J = np.array(sorted({int(j) for (i, unit), c in zip(group, own, strict=True) for j in c[unit]}))
            else:
                moved = np.mean((p_without - pred)[hold] ** 2, axis=0)
                J = np.flatnonzero(moved > TOUCH_FRACTION * excess_before)
            if len(J) == 0 or not open_j[J].any():
                continue
            gain = float(np.mean((ms_without[J] - ms_after[J]) / excess_before[J]))
            if gain < WITHDRAW_FRACTION and (worst is None or gain < worst[0]):
                worst = (gain, group, J)
        if worst is None:
            break
        gain, group, J = worst
        names = sorted({terms[i].cand.name for i, _ in group})
        they = len(names) > 1
        sel.dropped.append({"effect": ", ".join(names), "joints": [f"j{j + 1}" for j in J], "holdout_gain": gain,
                            "why": f"withdrawn: on the held-out part {'they explain' if they else 'it explains'} "
                                   f"{100 * gain:.1f} % of the gap above the noise floor where "
                                   f"{'they act' if they else 'it acts'} (< {100 * WITHDRAW_FRACTION:g} %) while most "
                                   "of that gap stays unexplained: a projection of something outside the library"})
        for i, unit in group:
            t = terms[i]
            joints = [None] if t.cand.coef_joint is None else sorted({int(j) for j in t.cand.coef_joint[unit]})
            selector.excluded.update((t.cand.name, j) for j in joints)
            t.mask = t.mask & ~unit
            t.theta = np.where(t.mask, t.theta, 0.0)
        terms[:] = [t for t in terms if t.mask.any()]
        r = prep.measured - pred
        w = weights_for(r[prep.rows], selector.fit_rows, selector.floor)
        pred = selector.refine(terms, w) if terms else prep.nominal.copy()
        withdrawn = True
    if not withdrawn:
        return sel
    r = prep.measured - pred
    w = weights_for(r[prep.rows], selector.fit_rows, selector.floor)
    sel = Selection(terms, sel.ranking, sel.steps, sel.dropped, r, pred, w, {}, {}, selector.twin.calls)
    if rounds <= 0:
        boot, post = selector._bootstrap(terms, r, w)
        return Selection(terms, sel.ranking, sel.steps, sel.dropped, r, pred, w, boot, post, selector.twin.calls)
    # The search continues without the withdrawn units (another effect may now explain that gap), then the
    # held-out check runs again on what it selects.
    return _confirm(selector, selector.reselect(sel), prep, rounds - 1)


def _recording_info(prep: Prepared) -> dict[str, Any]:
    rec = prep.rec
    dt = np.diff(prep.t)
    dt = dt[dt > 0]
    return {"samples": prep.n, "dof": prep.dof, "episodes": int(len(np.unique(prep.episode))),
            "duration_s": float(prep.t.max() - prep.t.min()), "rate_hz": float(1.0 / np.median(dt)) if len(dt) else 0,
            "static": prep.static, "channel": prep.kind, "unit": list(prep.unit), "has_wrench": prep.has_wrench,
            "payload_levels_kg": sorted({float(m) for m in np.unique(prep.load_mass)})[:12],
            "qdd": "derived" if prep.qdd_derived else ("zero (static)" if prep.static else "recorded"),
            "derived": sorted(c for c in ("qd", "qdd") if c in rec.derived and not (prep.static and c == "qdd")),
            "derivation": None if rec.derivation is None else dict(rec.derivation),
            "source": rec.source}


def _plot_arrays(prep: Prepared, after: np.ndarray) -> dict[str, np.ndarray]:
    hold = np.flatnonzero(prep.holdout)
    step = max(1, int(np.ceil(len(hold) / PLOT_POINTS)))
    idx = hold[::step]
    return {"t": prep.t[idx], "qd": prep.qd[idx], "before": prep.residual[idx], "after": after[idx],
            "vlimit": velocity_reference(prep)[0], "unit": np.array(prep.unit),
            "static": np.array(prep.static)}
