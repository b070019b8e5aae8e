"""The diagnosis scored on recordings of an independent generator (`service.sim.independent`), apart from the twin's.

Only the generator's public API is used: `independent_cases` gives recordings with the true effects, each a dict
with the effect's class (`library_class`), the joints it acts on (1-based), its parameters and whether it belongs
to the diagnosis' vocabulary (`in_library`). Nothing here reads how the effects are made.

Scoring (effect@joint units):

- a unit of a per-joint effect is (name, joint); a cross-joint effect (mass, base tilt, kinematics, payload, time
  shift) is one unit, matched by name. A named unit is right when a true effect of a class the name belongs to
  (`CLASS_NAMES`) acts there — an effect of the friction class named as any friction law at its joint is right;
- top effect: the first named unit is right (cases with an in-library effect);
- precision: right named units / named units (cases with an in-library effect);
- recall: true in-library units found / true in-library units (all of them, and those above the "barely" size band);
- coverage: share of the parameters the diagnosis marks identified, on right units whose law has the same
  parameter as the truth (`_pairs`), whose 95 % interval contains the true value;
- out-of-library cases (every effect out of the vocabulary): the verdict is 'unexplained', and no false name (every
  named unit is of the true effect's class at its joint, or nothing is named).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from service.diagnosis.api import diagnose
from service.robots import get_robot

#: Diagnosis effect names that describe each class of the generator's effects.
CLASS_NAMES: dict[str, frozenset[str]] = {
    "friction": frozenset({"coulomb", "viscous", "stribeck", "load_friction", "backlash", "friction_sum"}),
    "base_tilt": frozenset({"base_tilt"}),
    "link_inertial": frozenset({"mass_error"}),
    "sensor_gain": frozenset({"sensor_gain", "current_constant"}),
    "sensor_offset": frozenset({"sensor_offset"}),
    "gear_ripple": frozenset({"gear_ripple"}),
}
#: Effects that act on the whole arm: one unit, matched by name.
CROSS_JOINT = frozenset({"mass_error", "payload_error", "link_length", "base_tilt", "time_shift"})

TARGETS = {"top": 0.90, "precision": 0.90, "recall": 0.85, "coverage": 0.90, "unexplained": 0.95,
           "no_false_name": 0.90}


@dataclass
class CaseScore:
    case_id: str
    robot: str
    channel: str
    recipes: list[str]
    in_library: list[bool]
    classes: list[str]  # the generator's class of each effect
    named: list[str]  # "name@jK" or "name"
    right: list[bool]  # per named unit
    true_units: list[tuple[str, bool, bool, str]]  # (unit, found, above the 'barely' band, recipe)
    top_right: bool | None
    params: list[dict[str, Any]] = field(default_factory=list)
    verdict: str = ""
    shrink_median: float = float("nan")
    seconds: float = 0.0
    error: str = ""

    @property
    def out_of_library(self) -> bool:
        return bool(self.in_library) and not any(self.in_library)


def _named_units(report: Any) -> list[tuple[str, int | None]]:
    """(name, joint 0-based or None) of every named unit, in the order the effects were selected."""
    out: list[tuple[str, int | None]] = []
    for e in report.data["effects"]:
        name = e["name"]
        if name in CROSS_JOINT:
            out.append((name, None))
            continue
        joints = sorted({int(p["key"].rsplit("j", 1)[1]) - 1 for p in e["params"]
                         if p["key"].rsplit("j", 1)[-1].isdigit()})
        out.extend((name, j) for j in joints) if joints else out.append((name, None))
    return out


def _right(unit: tuple[str, int | None], effects: Sequence[dict[str, Any]]) -> bool:
    name, j = unit
    for e in effects:
        if name not in CLASS_NAMES.get(e["library_class"], frozenset()):
            continue
        if j is None or name in CROSS_JOINT or (j + 1) in e["joints"]:
            return True
    return False


def _true_units(effect: dict[str, Any]) -> list[tuple[str, int | None]]:
    cls = effect["library_class"]
    if cls in ("base_tilt", "link_inertial"):
        return [(cls, None)]
    return [(cls, j - 1) for j in effect["joints"]]


def _found(tu: tuple[str, int | None], named: list[tuple[str, int | None]]) -> bool:
    cls, j = tu
    names = CLASS_NAMES.get(cls, frozenset())
    return any(n in names and (j is None or n in CROSS_JOINT or jj == j) for n, jj in named)


def _param(report: Any, name: str, key: str) -> dict[str, Any] | None:
    for e in report.data["effects"]:
        if e["name"] == name:
            return next((p for p in e["params"] if p["key"] == key), None)
    return None


def _pairs(effect: dict[str, Any], robot: Any, factor: np.ndarray) -> list[tuple[str, str, float, Callable]]:
    """(diagnosis effect, parameter key, true value, map of the reported value to the truth's unit)."""
    pr = effect["parameters"]
    cls = effect["library_class"]
    out: list[tuple[str, str, float, Callable]] = []
    same = (lambda v: v)  # noqa: E731
    if cls == "friction" and effect["in_library"]:
        for j in effect["joints"]:
            if "coulomb_Nm" in pr:
                out += [("coulomb", f"j{j}", pr["coulomb_Nm"], same), ("stribeck", f"fc_j{j}", pr["coulomb_Nm"], same)]
            if "static_Nm" in pr:
                out.append(("stribeck", f"fs_j{j}", pr["static_Nm"], same))
            if "viscous_Nms" in pr:
                out.append(("viscous", f"j{j}", pr["viscous_Nms"], same))
    elif cls == "sensor_offset":
        for j in effect["joints"]:
            f = float(factor[j - 1])
            out.append(("sensor_offset", f"j{j}", pr["offset_Nm"], lambda v, f=f: v * f))
    elif cls == "sensor_gain":
        for j in effect["joints"]:
            out += [("sensor_gain", f"j{j}", pr["gain_error"], lambda v: v - 1.0),
                    ("current_constant", f"kt_j{j}", pr["gain_error"], lambda v: 1.0 / (1.0 + v) - 1.0)]
    elif cls == "gear_ripple":
        for j in effect["joints"]:
            out.append(("gear_ripple", f"amplitude_j{j}", pr["amplitude_Nm"], same))
    elif cls == "base_tilt":
        out.append(("base_tilt", "deg", pr["angle_rad"], np.deg2rad))
    elif cls == "link_inertial":
        for j in effect["joints"]:
            m0 = float(robot.model.inertias[j].mass)
            if m0 > 0:
                out.append(("mass_error", f"mass_j{j}", pr["mass_delta_kg"] / m0, same))
            for a, ax in enumerate("xyz"):
                out.append(("mass_error", f"com_{ax}_j{j}", float(pr["com_shift_m"][a]), same))
    return out


def score_case(case: Any, seed: int) -> CaseScore:
    robot = get_robot(case.robot)
    effects = list(case.effects)
    cs = CaseScore(case.case_id, case.robot, case.channel, [e["recipe"] for e in effects],
                   [bool(e["in_library"]) for e in effects], [e["library_class"] for e in effects], [], [], [], None)
    t0 = time.perf_counter()
    try:
        report = diagnose(case.recording, robot, seed=seed)
    except Exception as exc:  # scored as a failure of the diagnosis, not of the selftest
        cs.error = f"{type(exc).__name__}: {exc}"
        cs.seconds = time.perf_counter() - t0
        return cs
    cs.seconds = time.perf_counter() - t0
    named = _named_units(report)
    cs.named = [n if j is None else f"{n}@j{j + 1}" for n, j in named]
    cs.right = [_right(u, effects) for u in named]
    for e in effects:
        if not e["in_library"]:
            continue
        for tu in _true_units(e):
            label = tu[0] if tu[1] is None else f"{tu[0]}@j{tu[1] + 1}"
            cs.true_units.append((label, _found(tu, named), e.get("size_band") != "barely", e["recipe"]))
    if any(cs.in_library):
        cs.top_right = bool(cs.right[0]) if named else False
    cs.verdict = report.verdict
    sh = np.asarray(report.data["shrink"]["shrink"], float)
    cs.shrink_median = float(np.nanmedian(sh)) if np.isfinite(sh).any() else float("nan")
    factor = robot.sensing.current_to_torque if report.data["recording"]["channel"] == "cur" else np.ones(robot.dof)
    for e in effects:
        for name, key, truth, conv in _pairs(e, robot, factor):
            p = _param(report, name, key)
            if p is None or not p["identified"]:
                continue
            lo, hi = sorted(conv(float(v)) for v in p["ci95"])
            cs.params.append({"effect": name, "key": key, "truth": float(truth), "value": float(conv(p["value"])),
                              "ci95": [lo, hi], "covered": bool(lo <= truth <= hi)})
    return cs


def run_independent(robots: Sequence[str] = ("panda", "ur5", "iiwa7"), n: int = 16, seed: int = 0,
                    progress: Callable[[int, int, CaseScore], None] | None = None) -> dict[str, Any]:
    from service.sim.independent import independent_cases

    cases = independent_cases(tuple(robots), n=n, seed=seed)
    scores = []
    for i, case in enumerate(cases):
        cs = score_case(case, seed)
        scores.append(cs)
        if progress is not None:
            progress(i + 1, len(cases), cs)
    return {"seed": seed, "robots": list(robots), "per_robot": n, "summary": summarise(scores),
            "cases": [cs.__dict__ | {"out_of_library": cs.out_of_library} for cs in scores]}


def _rate(k: int, m: int) -> float:
    return k / m if m else float("nan")


def summarise(scores: list[CaseScore], vocabulary: bool = False) -> dict[str, Any]:
    """The measures of a list of scored cases.

    vocabulary=True counts as in-library only the classes the diagnosis has a name for (`CLASS_NAMES`): today every
    class the generator counts in, so both give the same figures unless the generator adds a class.
    """

    def inlib(c: CaseScore) -> list[bool]:
        return [i and (not vocabulary or k in CLASS_NAMES) for i, k in zip(c.in_library, c.classes, strict=True)]

    lib = [c for c in scores if any(inlib(c))]
    top = [c.top_right for c in lib if c.top_right is not None]
    named = [r for c in lib for r in c.right]
    units = [u for c in lib for u in c.true_units if not vocabulary or u[0].split("@")[0] in CLASS_NAMES]
    above = [u for u in units if u[2]]
    params = [p for c in scores for p in c.params]
    ool = [c for c in scores if c.in_library and not any(inlib(c))]
    by_recipe: dict[str, dict[str, int]] = {}
    for c in scores:
        for r, inl in zip(c.recipes, c.in_library, strict=True):
            d = by_recipe.setdefault(r, {"cases": 0, "found": 0, "units": 0, "in_library": int(inl)})
            d["cases"] += 1
        for _, found, _, r in c.true_units:
            by_recipe[r]["units"] += 1
            by_recipe[r]["found"] += int(found)
    return {
        "cases": len(scores), "errors": sum(bool(c.error) for c in scores),
        "top": _rate(sum(top), len(top)), "top_cases": len(top),
        "precision": _rate(sum(named), len(named)), "named_units": len(named),
        "recall": _rate(sum(u[1] for u in units), len(units)), "true_units": len(units),
        "recall_above_barely": _rate(sum(u[1] for u in above), len(above)), "units_above_barely": len(above),
        "coverage": _rate(sum(p["covered"] for p in params), len(params)), "identified_params": len(params),
        "unexplained": _rate(sum(c.verdict == "unexplained" for c in ool if not c.error), len(ool)),
        "no_false_name": _rate(sum(all(c.right) and not c.error for c in ool), len(ool)),
        "out_of_library_cases": len(ool),
        "by_recipe": by_recipe,
        "mean_seconds": float(np.mean([c.seconds for c in scores])) if scores else 0.0,
    } | ({} if vocabulary else {"by_vocabulary": {k: v for k, v in summarise(scores, True).items()
                                                   if k not in ("by_recipe", "mean_seconds", "cases", "errors")}})


def markdown(result: dict[str, Any], command: str) -> str:
    s = result["summary"]

    def pct(v: float) -> str:
        return "n/a" if not np.isfinite(v) else f"{100 * v:.1f} %"

    rows = [("top-ranked effect right", s["top"], TARGETS["top"], f"{s['top_cases']} cases"),
            ("precision (effect@joint)", s["precision"], TARGETS["precision"], f"{s['named_units']} named units"),
            ("recall (in-library effect@joint)", s["recall"], TARGETS["recall"], f"{s['true_units']} units"),
            ("recall above the 'barely' size band", s["recall_above_barely"], None,
             f"{s['units_above_barely']} units"),
            ("95 % intervals cover the truth (identified)", s["coverage"], TARGETS["coverage"],
             f"{s['identified_params']} params"),
            ("out-of-library: 'unexplained'", s["unexplained"], TARGETS["unexplained"],
             f"{s['out_of_library_cases']} cases"),
            ("out-of-library: no false name", s["no_false_name"], TARGETS["no_false_name"],
             f"{s['out_of_library_cases']} cases")]
    out = [f"Command: `{command}`  ", f"{s['cases']} cases ({', '.join(result['robots'])}, {result['per_robot']} "
           f"each, generator seed {result['seed']}), {s['errors']} failed, mean {s['mean_seconds']:.1f} s per case.",
           "", "| measure | value | target | met |", "|---|---|---|---|"]
    for name, v, target, extra in rows:
        met = "–" if target is None else ("yes" if np.isfinite(v) and v >= target else "no")
        out.append(f"| {name} | {pct(v)} ({extra}) | {'' if target is None else '>= ' + pct(target)} | {met} |")
    v = s["by_vocabulary"]
    uncounted = sorted({k for c in result["cases"] for k, i in zip(c["classes"], c["in_library"], strict=True)
                        if i and k not in CLASS_NAMES})
    if uncounted:  # the generator counts in a class the diagnosis has no name for
        out += ["", f"Counting as in-library only the classes the diagnosis has a name for ({', '.join(uncounted)} "
                "out): "
                f"top {pct(v['top'])} ({v['top_cases']} cases), precision {pct(v['precision'])}, recall "
                f"{pct(v['recall'])} ({v['true_units']} units), 'unexplained' {pct(v['unexplained'])} and no false "
                f"name {pct(v['no_false_name'])} ({v['out_of_library_cases']} out-of-library cases)."]
    out += ["", "| recipe | in vocabulary | cases | units found |", "|---|---|---|---|"]
    for r, d in sorted(s["by_recipe"].items()):
        found = f"{d['found']}/{d['units']}" if d["in_library"] else "–"
        out.append(f"| {r} | {'yes' if d['in_library'] else 'no'} | {d['cases']} | {found} |")
    out += ["", "| case | hidden | named | right | verdict |", "|---|---|---|---|---|"]
    for c in result["cases"]:
        hidden = ", ".join(r + ("" if inl else " (out)") for r, inl in zip(c["recipes"], c["in_library"],
                                                                             strict=True))
        named = ", ".join(c["named"]) or "none"
        right = f"{sum(c['right'])}/{len(c['right'])}"
        out.append(f"| {c['case_id']} | {hidden} | {named} | {right} | {c['error'] or c['verdict']} |")
    return "\n".join(out) + "\n"


def write(result: dict[str, Any], json_path: Path | None, md_path: Path | None, command: str) -> None:
    if json_path is not None:
        json_path.write_text(json.dumps(result, indent=1, default=float) + "\n")
    if md_path is not None:
        md_path.write_text(markdown(result, command))
