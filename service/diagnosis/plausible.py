"""Physical plausibility of a candidate's coefficients: the same bounds for per-joint and cross-joint effects.

A fit that needs a non-physical value is not that effect: it is something else the candidate's columns happen to
bend to (a joint spring fitted as a mass error with a negative mass, a compliance of the wrong sign). Bounds:

- mass_error: relative link-mass change |dm / m| <= MASS_FRACTION; centre-of-mass shift per axis within the link's
  extent (the distance from the link's joint to the farthest child joint or frame, or to its nominal centre of
  mass, at least MIN_EXTENT_M);
- coefficients that are physically >= 0 (friction levels, play, hysteresis, compliance 1/K: `Candidate.nonneg`)
  not below -NEGATIVE_TOLERANCE of their plausible scale, for every candidate (elasticity included);
- sensor_offset: within the recorded channel's measuring range (a larger offset is no reading at all); above the
  datasheet accuracy (relative_error x range) it is named as a large offset (`large_offsets`) for the user to check;
- everything else: within IMPLAUSIBLE times the coefficient's plausible scale (the effect library's range).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from service.sim.effects.model import joint_ids
from service.sim.effects.sensor import channel_range

if TYPE_CHECKING:
    from service.diagnosis.candidates import Candidate
    from service.diagnosis.data import Prepared

#: Largest relative change of a link's mass taken as a mass error of the description (a link off by more than half
#: its mass is another body, or another effect).
MASS_FRACTION = 0.5
#: Smallest link extent (m) a centre-of-mass shift may reach (small wrist links).
MIN_EXTENT_M = 0.02
IMPLAUSIBLE = 10.0
NEGATIVE_TOLERANCE = 0.02


def link_extent(model: pin.Model) -> np.ndarray:
    """Per joint k [n] (m): how far the link moved by joint k reaches from the joint's origin."""
    jids = joint_ids(model)
    out = []
    for jid in jids:
        reach = [float(np.linalg.norm(model.inertias[jid].lever))]
        reach += [float(np.linalg.norm(model.jointPlacements[c].translation)) for c in range(1, model.njoints)
                  if model.parents[c] == jid]
        reach += [float(np.linalg.norm(f.placement.translation)) for f in model.frames if f.parentJoint == jid]
        out.append(max(max(reach), MIN_EXTENT_M))
    return np.array(out)


def bounds(cand: Candidate, prep: Prepared) -> np.ndarray:
    """Largest plausible |coefficient| per coefficient of the candidate [p] (channel or physical unit)."""
    from service.diagnosis.data import twin_robot

    cap = IMPLAUSIBLE * np.asarray(cand.scales, float)
    n = prep.dof
    if cand.name == "mass_error":
        ext = link_extent(prep.robot.model)
        cap = np.concatenate([np.full(n, MASS_FRACTION), np.tile(ext, 3)])
    elif cand.name == "sensor_offset":
        cap = channel_range(twin_robot(prep.robot, prep.kind)).astype(float)
    return cap


def offset_accuracy(prep: Prepared) -> np.ndarray | None:
    """Datasheet zero accuracy per joint [n] in the channel's unit (relative_error x range), None if not stated."""
    from service.diagnosis.data import twin_robot

    s = prep.robot.sensing
    if prep.kind != "tau" or s.relative_error is None:
        return None
    return np.asarray(s.relative_error, float) * channel_range(twin_robot(prep.robot, prep.kind))


def violation(cand: Candidate, coef: np.ndarray, mask: np.ndarray, prep: Prepared) -> str | None:
    """Why the coefficients `coef` (of `cand`'s coefficients `mask`, in order) are not physical, or None."""
    mask = np.asarray(mask, bool)
    coef = np.asarray(coef, float)
    scales = np.asarray(cand.scales, float)[mask]
    labels = [lab for lab, m in zip(cand.labels, mask, strict=True) if m]
    if cand.nonneg is not None:
        neg = cand.nonneg[mask] & (coef < -NEGATIVE_TOLERANCE * scales)
        if neg.any():
            k = int(np.flatnonzero(neg)[0])
            return f"{labels[k]} = {coef[k]:.3g} is negative (must be >= 0)"
    cap = bounds(cand, prep)[mask]
    over = np.abs(coef) > cap
    if over.any():
        k = int(np.argmax(np.where(over, np.abs(coef) / cap, 0.0)))
        what = {"mass_error": ("of the link mass" if labels[k].startswith("mass_") else "m, the link's extent"),
                "sensor_offset": "the channel's measuring range"}.get(cand.name, "10x its plausible scale")
        return f"{labels[k]} = {coef[k]:.3g} beyond {cap[k]:.3g} ({what})"
    return None


def large_offsets(values: np.ndarray, prep: Prepared) -> list[int]:
    """Joints (0-based) whose fitted sensor offset exceeds the datasheet accuracy."""
    acc = offset_accuracy(prep)
    if acc is None:
        return []
    return [j for j in range(len(values)) if abs(values[j]) > acc[j]]
