"""Where the gap lies: shares of the squared residual (and of the squared wrench error) by joint, axis and region.

Every dimension partitions the squared gap: by joint (sum over samples of r_j²), by wrench axis (forces and
moments each partition their own squared error, N² and N²·m²), and by region — reach bins (shoulder-to-wrist
distance over the largest reach), Jacobian condition-number bins, joint-velocity bands (|qd| over the velocity
limit, or over the recorded motion's 99th-percentile speed where the limit is a placeholder: `velocity_reference`; the
first band the near-zero one), direction of motion, payload level, base orientation group (gravity
vectors clustered within 2°), and time (episodes, or ten time bins). Velocity and direction are per joint: each
(sample, joint) residual falls in the band of that joint's own velocity. Shares within a dimension sum to 1; cells
are sorted largest first, with their share of the samples beside them.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from service.estimators.base import WRENCH_AXES
from service.physics.core import Physics

REACH_EDGES = (0.0, 0.5, 0.6, 0.7, 0.8, 0.9, np.inf)
COND_EDGES = (1.0, 5.0, 10.0, 20.0, 50.0, 100.0, np.inf)
VELOCITY_EDGES = (0.0, 0.01, 0.05, 0.2, 0.5, np.inf)  # fraction of the velocity limit
ORIENTATION_TOLERANCE_DEG = 2.0


class Regions:
    """Per-sample region labels of one recording (computed once, used for the gap before and after)."""

    def __init__(self, prep: Any, max_rows: int = 200_000):
        robot = prep.robot
        phys = Physics(robot)
        self.n = prep.n
        q = prep.q
        self.reach = phys.reach(q) / max(phys.max_reach(), 1e-9)
        self.cond = phys.condition_number(q)
        self.vref, self.vref_source = velocity_reference(prep)
        self.vrel = np.abs(prep.qd) / self.vref
        self.qd = prep.qd
        self.static = prep.static
        self.load = prep.load_mass
        self.orient, self.orient_dirs = cluster_gravity(prep.gravity)
        eps = np.unique(prep.episode)
        if 1 < len(eps) <= 20:
            self.time = np.searchsorted(eps, prep.episode)
            self.time_labels = [f"episode {int(e)}" for e in eps]
        else:
            t = prep.t
            edges = np.linspace(t.min(), t.max(), 11)
            self.time = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, 9)
            self.time_labels = [f"t {edges[k]:.0f}-{edges[k + 1]:.0f} s" for k in range(10)]
        self.dof = prep.dof


def velocity_reference(prep: Any) -> tuple[np.ndarray, list[str]]:
    """Per joint: the speed the velocity bands are fractions of (rad/s or m/s), and where it comes from.

    The velocity limit, unless it is a placeholder (>= PLACEHOLDER_VELOCITY, a URDF's 1000 rad/s, or none): then the
    99th percentile of the recorded |qd|, so the bands describe the motion actually recorded.
    """
    from service.robots.sidecar import PLACEHOLDER_VELOCITY

    limit = np.asarray(prep.robot.velocity_limit, float)
    recorded = np.percentile(np.abs(prep.qd), 99, axis=0) if prep.n else np.zeros(prep.dof)
    ref, src = limit.copy(), []
    for j in range(prep.dof):
        if not (0.0 < limit[j] < PLACEHOLDER_VELOCITY) and recorded[j] > 0:
            ref[j] = recorded[j]
            src.append(f"recorded 99th percentile {recorded[j]:.3g} (the limit {limit[j]:g} is a placeholder)")
        else:
            src.append("velocity limit")
    return np.maximum(ref, 1e-12), src


def cluster_gravity(g: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
    """Greedy clustering of gravity directions within ORIENTATION_TOLERANCE_DEG: group id [N], unit centres."""
    u = g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-12)
    uniq, inverse = np.unique(np.round(u, 6), axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    centres: list[np.ndarray] = []
    label_of = np.empty(len(uniq), dtype=int)
    cos_tol = np.cos(np.deg2rad(ORIENTATION_TOLERANCE_DEG))
    for i, v in enumerate(uniq):
        for k, c in enumerate(centres):
            if float(v @ c) >= cos_tol:
                label_of[i] = k
                break
        else:
            centres.append(v / np.linalg.norm(v))
            label_of[i] = len(centres) - 1
    return label_of[inverse], centres


def _cells(labels: np.ndarray, names: list[str], weight: np.ndarray, extra: dict[str, np.ndarray],
           sample_weight: np.ndarray | None = None) -> list[dict[str, Any]]:
    total = float(weight.sum())
    tot_extra = {k: float(v.sum()) for k, v in extra.items()}
    count = np.ones_like(weight) if sample_weight is None else sample_weight
    n_all = float(count.sum())
    out = []
    for k, name in enumerate(names):
        sel = labels == k
        if not sel.any():
            continue
        row = {"cell": name, "samples": int(sel.sum()), "sample_share": float(count[sel].sum() / n_all),
               "share": float(weight[sel].sum() / total) if total > 0 else 0.0,
               "rms": float(np.sqrt(weight[sel].sum() / max(count[sel].sum(), 1)))}
        for key, v in extra.items():
            row[key] = float(v[sel].sum() / tot_extra[key]) if tot_extra[key] > 0 else 0.0
        out.append(row)
    out.sort(key=lambda c: -c["share"])
    return out


def _bins(x: np.ndarray, edges: tuple[float, ...], fmt: str) -> tuple[np.ndarray, list[str]]:
    lab = np.clip(np.searchsorted(np.asarray(edges), x, side="right") - 1, 0, len(edges) - 2)
    names = []
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        names.append(fmt.format(a=a, b=b) if np.isfinite(b) else fmt.split("-")[0].format(a=a) + "+")
    return lab, names


def breakdown(regions: Regions, resid: np.ndarray, rows: np.ndarray, unit: tuple[str, ...],
              wrench_err: np.ndarray | None = None) -> dict[str, Any]:
    """Shares of the squared gap of `resid` [len(rows), n] (the rows `rows` of the recording) in every dimension."""
    r2 = resid**2
    per_sample = r2.sum(axis=1)
    n = resid.shape[1]
    extra: dict[str, np.ndarray] = {}
    if wrench_err is not None:
        extra["force_share"] = np.sum(wrench_err[:, :3] ** 2, axis=1)
        extra["moment_share"] = np.sum(wrench_err[:, 3:] ** 2, axis=1)
    out: dict[str, Any] = {"total_ms": float(per_sample.mean()), "unit": sorted(set(unit))}
    total = float(r2.sum())
    joints = []
    for j in range(n):
        joints.append({"cell": f"j{j + 1}", "samples": len(rows), "sample_share": 1.0 / n,
                       "share": float(r2[:, j].sum() / total) if total > 0 else 0.0,
                       "rms": float(np.sqrt(r2[:, j].mean())), "unit": unit[j]})
    joints.sort(key=lambda c: -c["share"])
    out["joint"] = joints
    if wrench_err is not None:
        axes = []
        e2 = wrench_err**2
        for a, name in enumerate(WRENCH_AXES):
            grp = e2[:, :3] if a < 3 else e2[:, 3:]
            tot = float(grp.sum())
            axes.append({"cell": name, "samples": len(rows), "group": "force" if a < 3 else "moment",
                         "share": float(e2[:, a].sum() / tot) if tot > 0 else 0.0,
                         "rms": float(np.sqrt(e2[:, a].mean())), "unit": "N" if a < 3 else "N·m"})
        axes.sort(key=lambda c: (c["group"], -c["share"]))
        out["wrench_axis"] = axes
    lab, names = _bins(regions.reach[rows], REACH_EDGES, "reach {a:.0%}-{b:.0%}")
    out["reach"] = _cells(lab, names, per_sample, {k: v for k, v in extra.items()})
    cond = np.where(np.isfinite(regions.cond[rows]), regions.cond[rows], 1e12)
    lab, names = _bins(cond, COND_EDGES, "cond {a:g}-{b:g}")
    out["condition_number"] = _cells(lab, names, per_sample, extra)
    # Per-joint dimensions: each (sample, joint) residual by that joint's velocity band / direction.
    vrel = regions.vrel[rows]
    of = "limit" if all(s == "velocity limit" for s in regions.vref_source) else "reference"
    vlab, vnames = _bins(vrel.reshape(-1), VELOCITY_EDGES, "|qd| {a:.0%}-{b:.0%} of " + of)
    vnames[0] = f"|qd| < 1% of {of} (near zero)"
    out["velocity_reference"] = [{"joint": f"j{j + 1}", "speed": float(regions.vref[j]), "source": src}
                                 for j, src in enumerate(regions.vref_source)]
    out["velocity"] = _cells(vlab, vnames, r2.reshape(-1), {}, np.ones(r2.size))
    qd = regions.qd[rows]
    still = vrel < VELOCITY_EDGES[1]
    dlab = np.where(still, 2, np.where(qd > 0, 0, 1)).reshape(-1)
    out["direction"] = _cells(dlab, ["moving +", "moving -", "at rest"], r2.reshape(-1), {}, np.ones(r2.size))
    jv = np.repeat(np.arange(n)[None, :], len(rows), axis=0).reshape(-1) * len(vnames) + vlab
    jnames = [f"j{j + 1} {v}" for j in range(n) for v in vnames]
    out["joint_velocity"] = _cells(jv, jnames, r2.reshape(-1), {}, np.ones(r2.size))
    loads = regions.load[rows]
    levels = np.unique(regions.load)
    if len(levels) <= 12:
        lab = np.searchsorted(levels, loads)
        names = [f"payload {m:g} kg" for m in levels]
    else:
        edges = np.quantile(regions.load, np.linspace(0, 1, 6))
        lab = np.clip(np.searchsorted(edges, loads, side="right") - 1, 0, 4)
        names = [f"payload {edges[k]:.3g}-{edges[k + 1]:.3g} kg" for k in range(5)]
    out["payload"] = _cells(lab, names, per_sample, extra)
    names = ["gravity dir (" + ", ".join(f"{v:+.2f}" for v in c) + ")" for c in regions.orient_dirs]
    out["base_orientation"] = _cells(regions.orient[rows], names, per_sample, extra)
    out["time"] = _cells(regions.time[rows], regions.time_labels, per_sample, extra)
    return out


def top_cells(bd: dict[str, Any], k: int = 6, min_ratio: float = 1.2) -> list[dict[str, Any]]:
    """The regional cells whose share of the gap most exceeds their share of the samples (concentrations)."""
    out = []
    for dim in ("reach", "condition_number", "velocity", "direction", "payload", "base_orientation", "time",
                "joint_velocity"):
        for c in bd.get(dim, []):
            if c["sample_share"] > 0 and c["share"] >= 0.05:
                ratio = c["share"] / c["sample_share"]
                if ratio >= min_ratio:
                    out.append({"dimension": dim, **c, "concentration": ratio})
    out.sort(key=lambda c: -c["share"] * np.log(c["concentration"]))
    return out[:k]
