"""The verdict of a diagnosis: no gap, explained or unexplained, where, and why.

`verdict` reads the held-out remainder against the noise floor per joint: `unexplained` where some joint's remainder
is above UNEXPLAINED_NOISE_FACTOR x its floor and above UNEXPLAINED_FRACTION of its gap (with nothing named the gap
is its own remainder and every row is read); a friction level that changes over the recording (`levelchange`) is
unexplained too; in a static recording the settling fraction of friction held at rest (`settling_variance`) is not
counted against the named effects. `say_structure` adds where the structure test of the remainder withdrew names.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from service.diagnosis.breakdown import top_cells
from service.diagnosis.data import Prepared
from service.diagnosis.selection import Term

#: The library's friction laws (a level that changes over the recording is checked where one is named).
FRICTION_LAWS = frozenset({"coulomb", "viscous", "stribeck", "load_friction", "backlash", "dahl"})
#: Unexplained: some joint's held-out remainder is this many times its noise floor and holds this fraction of its
#: initial gap.
UNEXPLAINED_NOISE_FACTOR = 1.5
UNEXPLAINED_FRACTION = 0.01
#: Static recordings: the friction held at rest is level · approach · U with a settling fraction U recorded nowhere.
#: If U is uniform in [0, 1] (the twin's model), its held mean is level / 2 and what no model of the recorded
#: channels can predict has the variance held² / 3 per pose. A remainder whose excess over the noise floor stays
#: within this factor of that variance is read as the settling fraction, not as an unexplained effect.
SETTLING_TOLERANCE = 1.5
#: Candidates of the friction held at rest (static recordings).
HELD = ("coulomb", "load_friction")


def settling_variance(prep: Prepared, terms: list[Term]) -> np.ndarray | None:
    """Static recordings: the expected held-out variance per joint [n] the settling fraction leaves (see HELD).

    held(row) is the named held friction's own contribution (channel unit); the variance held² / 3 assumes a
    settling fraction uniform in [0, 1]. None when the recording moves or no held friction is named.
    """
    if not prep.static:
        return None
    held = [t for t in terms if t.cand.name in HELD and t.cand.direct is not None]
    if not held:
        return None
    total = sum(t.cand.direct(np.where(t.mask, t.theta, 0.0), t.gridvals) for t in held)
    return np.mean(np.asarray(total)[prep.holdout] ** 2, axis=0) / 3.0


def verdict(prep: Prepared, shrink: dict[str, Any], bd_after: dict[str, Any],
             named: list[dict[str, Any]], settling: np.ndarray | None = None,
             level: list[dict[str, Any]] | None = None) -> dict[str, Any]:
    before = np.asarray(shrink["before_rms"])
    after = np.asarray(shrink["after_rms"])
    if not named:
        # Nothing fitted: the gap is its own remainder on every row, and the held-out part alone would leave out
        # most of the evidence (a sensor nonlinearity shows where the torque is large, perhaps in fitting blocks).
        before = after = np.sqrt(np.mean(np.asarray(prep.residual) ** 2, axis=0))
    scale = np.maximum(np.sqrt(np.mean(prep.measured**2, axis=0)), 1e-300)
    noise = None if prep.noise is None else np.asarray(prep.noise)
    tiny = before <= 1e-9 * scale
    if noise is not None:
        above = after > UNEXPLAINED_NOISE_FACTOR * np.maximum(noise, 1e-9 * scale)
    else:
        above = np.ones_like(after, dtype=bool)
    excess = after**2 - (0.0 if noise is None else noise**2)
    big = excess > UNEXPLAINED_FRACTION * np.maximum(before**2, 1e-300)
    settled = np.zeros(len(before), dtype=bool)
    if settling is not None:
        within = excess - SETTLING_TOLERANCE * settling <= UNEXPLAINED_FRACTION * np.maximum(before**2, 1e-300)
        settled = above & big & ~tiny & within & (settling > 0)
        big = big & ~settled
    flagged = np.flatnonzero(above & big & ~tiny)
    level = level or []
    # a friction level that changes over the recording is systematic even below the noise-floor test
    flagged = np.union1d(flagged, [c["index"] for c in level]).astype(int)
    where = top_cells(bd_after)
    if np.all(tiny) or (noise is not None and np.all(before <= UNEXPLAINED_NOISE_FACTOR * noise) and not named):
        status = "no gap"
        text = ("the recording agrees with the nominal model to within the sensor floor: nothing to explain"
                if not np.all(tiny) else "the recording agrees with the nominal model exactly")
    elif flagged.size and (noise is not None or not named):
        status = "unexplained"
        joints = ", ".join(f"j{j + 1}" for j in flagged)
        frac = float(np.sum(np.maximum(excess[flagged], 0)) / max(np.sum(before[flagged] ** 2), 1e-300))
        text = (f"no candidate of the effect library explains what remains on {joints} "
                f"({100 * frac:.0f} % of their squared gap " + ("on the held-out blocks" if named else
                                                                 "over the whole recording, where nothing is fitted")
                + (", above the sensor floor" if noise is not None else "") + ")")
        if level:
            text += "; the friction level changes over the recording at " + ", ".join(
                f"{c['joint']} (by {c['change']:+.3g} {c['unit']} from start to end; a constant-level law leaves "
                f"{100 * c['share']:.0f} % of the held-out remainder there): a warm-up or wear effect, which no "
                "library friction law (constant coefficients) models" for c in level)
        if prep.static:
            text += ("; in a static recording friction held at rest looks like this: the fraction of its level a "
                     "drive keeps after settling varies from pose to pose, a bounded, random-looking spread")
    else:
        status = "explained" if named else "no gap"
        text = ("the named effects account for the gap down to the sensor floor" if named else
                "the remaining gap is at the sensor floor")
        if settled.any():
            joints = ", ".join(f"j{j + 1}" for j in np.flatnonzero(settled))
            text += (f" and, on {joints}, the settling fraction of the friction held at rest: what remains there is "
                     f"within {SETTLING_TOLERANCE:g}x the variance a fraction uniform in [0, 1] leaves (not "
                     "identifiable from the recorded channels, see not_identifiable)")
    if noise is None and status != "no gap":
        text += ". The noise floor is unknown (static recording, no datasheet resolution): compare the remainder " \
                "with the sensor's noise"
    return {"status": status, "text": text, "joints": [f"j{j + 1}" for j in flagged],
            "friction_level_changes": [{k: v for k, v in c.items() if k != "index"} for c in level],
            "settling_joints": [f"j{j + 1}" for j in np.flatnonzero(settled)], "where": where}


def friction_joints(terms: list[Term]) -> set[int]:
    """Joints (0-based) where a named friction law of any kind has an active coefficient."""
    out: set[int] = set()
    for t in terms:
        if t.cand.name in FRICTION_LAWS and t.cand.coef_joint is not None:
            out.update(int(j) for j in np.asarray(t.cand.coef_joint)[t.mask & (t.theta != 0)] if j >= 0)
    return out


def say_structure(verdict: dict[str, Any], dropped: list[dict[str, Any]]) -> None:
    """The verdict says where the structure test of the remainder withdrew names, and what that means."""
    hit: dict[str, float] = {}
    for d in dropped:
        if "structure_explained" in d:
            for j in d.get("joints", []):
                if j in verdict["joints"]:
                    hit[j] = max(hit.get(j, 0.0), float(d["structure_explained"]))
    if not hit:
        return
    joints = sorted(hit, key=lambda j: int(j[1:]))
    verdict["text"] += (
        ". At " + ", ".join(f"{j} ({100 * hit[j]:.0f} %)" for j in joints) + " what remains depends on the joint "
        "angles, the joint's own reading squared or cubed, or the neighbours' readings (the share in brackets): a "
        "spring, a cable, cross-talk or a nonlinear sensor, none of which the library models; the offsets, gains or "
        "mass errors that would take a projection of it there are not named (see selection.dropped)")
