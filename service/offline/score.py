"""Score an offline estimate against the recording's ground-truth wrench: per component RMSE, bias, r, slope.

The truth is the recorded wrench (f, m) the environment exerts on the robot, at the flange origin in flange axes
(N, N·m; the recording format). It is expressed in the answer's own terms before scoring:
- wrench at a point P (the contact point of the model) in axes A: f_A = R_A^T R_F f, m_A = R_A^T R_F (m - r × f)
  with R_F, R_A the flange and axes orientations in the world and r = p_P - o_F in flange axes (m);
- force (at a point, or on a link): f_A = R_A^T R_F f (the point does not change a force);
- joint torque: tau_ext = J_F^T (f, m) with the flange Jacobian in flange axes (N·m).

Per component, over the samples where the joints observe it and the truth is finite:
RMSE = sqrt(mean(e²)), bias = mean(e), e = estimate - truth; r = Pearson correlation of estimate and truth;
slope = the least-squares b of estimate ≈ a + b · truth (1 for an unbiased gain). A component the joints observe at
no sample is reported as not observable, never as a number.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from service.offline.run import OfflineError

if TYPE_CHECKING:
    from service.offline.run import OfflineEstimate
    from service.recordings import Recording


def truth_in_answer_terms(out: OfflineEstimate, rec: Recording) -> np.ndarray:
    """The recorded wrench [N, m] expressed as the answer's components (see the module docstring)."""
    if rec.wrench is None:
        raise OfflineError("the recording has no ground-truth wrench (f_x .. m_z columns); eval scores against it")
    truth = np.asarray(rec.wrench, dtype=float)
    robot = out.bundle.robot
    contact = out.contact
    if contact is None:
        if out.estimate.frame != "flange":
            raise OfflineError(f"this model answers in frame {out.estimate.frame!r} without a contact model; eval "
                               "scores against the recorded flange wrench")
        return truth
    spec = contact.spec
    stage = out.bundle.contact
    assert stage is not None
    solver = stage.solver(spec)
    model = solver.model
    data = model.createData()
    fl = model.getFrameId("flange")
    q = np.asarray(rec.q, dtype=float)
    N = q.shape[0]
    if spec.model == "joint_torque":
        J = np.empty((N, 6, robot.dof))
        for i in range(N):
            J[i] = pin.computeFrameJacobian(model, data, q[i], fl, pin.ReferenceFrame.LOCAL)
        return np.einsum("nij,ni->nj", J, truth)
    m = len(contact.components)
    out_truth = np.empty((N, m))
    for i in range(N):
        pin.framesForwardKinematics(model, data, q[i])
        M_f = data.oMf[fl]
        if solver.axes_id is not None:
            R_a = data.oMf[solver.axes_id].rotation
        else:
            R_a = solver.R_world_base
        f_world = M_f.rotation @ truth[i, :3]
        out_truth[i, :3] = R_a.T @ f_world
        if m == 6:
            r_world = data.oMf[solver.point_id].translation - M_f.translation
            m_world = M_f.rotation @ truth[i, 3:] - np.cross(r_world, f_world)
            out_truth[i, 3:] = R_a.T @ m_world
    return out_truth


@dataclass(frozen=True)
class ComponentScore:
    """One component's score; `n` samples scored (0: the joints never observe it)."""

    name: str
    unit: str
    n: int
    rmse: float = math.nan
    bias: float = math.nan
    r: float = math.nan
    slope: float = math.nan
    truth_std: float = math.nan

    @property
    def observable(self) -> bool:
        return self.n > 0

    def to_dict(self) -> dict[str, Any]:
        if not self.observable:
            return {"component": self.name, "unit": self.unit, "observable": False, "n": 0}
        return {"component": self.name, "unit": self.unit, "observable": True, "n": self.n, "rmse": self.rmse,
                "bias": self.bias, "r": None if math.isnan(self.r) else self.r,
                "slope": None if math.isnan(self.slope) else self.slope, "truth_std": self.truth_std}


def _unit(name: str, robot: Any) -> str:
    if name.startswith("f_"):
        return "N"
    if name.startswith("m_"):
        return "N·m"
    if name.startswith("tau_"):
        k = int(name.rsplit("_", 1)[1]) - 1
        return robot.torque_units[k] if 0 <= k < robot.dof else ""
    return ""


def score(out: OfflineEstimate, truth: np.ndarray) -> list[ComponentScore]:
    """Per-component scores of `out` against `truth` [N, m] (see the module docstring)."""
    robot = out.bundle.robot
    scores = []
    for j, name in enumerate(out.names):
        est, tru = out.values[:, j], truth[:, j]
        ok = out.observable[:, j] & np.isfinite(est) & np.isfinite(tru)
        unit = _unit(name, robot)
        n = int(ok.sum())
        if n == 0:
            scores.append(ComponentScore(name, unit, 0))
            continue
        e, x, y = est[ok] - tru[ok], tru[ok], est[ok]
        rmse = float(np.sqrt(np.mean(e**2)))
        bias = float(np.mean(e))
        sx, sy = float(np.std(x)), float(np.std(y))
        r = float(np.corrcoef(x, y)[0, 1]) if n > 1 and sx > 0 and sy > 0 else math.nan
        slope = float(np.polyfit(x, y, 1)[0]) if n > 1 and sx > 0 else math.nan
        scores.append(ComponentScore(name, unit, n, rmse, bias, r, slope, sx))
    return scores


def _num(v: float, width: int) -> str:
    if math.isnan(v):
        return "-".rjust(width)
    return f"{v:>{width}.4g}"


def score_table(scores: list[ComponentScore], title: str = "") -> str:
    """A plain-text table (at most 100 columns) of the scores."""
    head = f"{'component':<16} {'unit':<5} {'n':>7} {'RMSE':>10} {'bias':>10} {'r':>7} {'slope':>8} {'truth std':>10}"
    lines = ([title] if title else []) + [head, "-" * len(head)]
    for s in scores:
        left = f"{s.name[:16]:<16} {s.unit:<5} "
        if not s.observable:
            lines.append(left + f"{'-':>7} {'not observable (the joints do not determine it)':<49}")
            continue
        lines.append(left + f"{s.n:>7} {_num(s.rmse, 10)} {_num(s.bias, 10)} {_num(s.r, 7)} {_num(s.slope, 8)} "
                            f"{_num(s.truth_std, 10)}")
    return "\n".join(lines)


def flag_counts(out: OfflineEstimate) -> dict[str, int]:
    """How many samples carry each flag (flags no sample carries are left out)."""
    from service.estimators.base import FLAG_NAMES

    counts = {name: int(np.count_nonzero(out.flags & bit)) for bit, name in FLAG_NAMES.items()}
    return {k: v for k, v in counts.items() if v}


def plot_scores(out: OfflineEstimate, truth: np.ndarray, scores: list[ComponentScore], path: str | Path,
                title: str = "") -> Path:
    """Estimate vs truth over time for each observable component, one panel each (PNG)."""
    try:
        import matplotlib
    except ImportError as exc:
        raise OfflineError("--plot needs matplotlib: pip install 'wrench[train]'") from exc
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shown = [j for j, s in enumerate(scores) if s.observable]
    if not shown:
        raise OfflineError("no component is observable at any sample: nothing to plot")
    fig, axes = plt.subplots(len(shown), 1, figsize=(9, 2.2 * len(shown) + 0.6), sharex=True, squeeze=False)
    t = out.t
    for ax, j in zip(axes[:, 0], shown, strict=True):
        s = scores[j]
        ax.plot(t, truth[:, j], color="black", lw=1.0, label="recorded")
        ax.plot(t, out.values[:, j], color="tab:red", lw=0.8, label="estimate")
        ax.set_ylabel(f"{s.name} [{s.unit}]")
        ax.set_title(f"RMSE {s.rmse:.3g} {s.unit}, bias {s.bias:.3g}, r {s.r:.3f}, slope {s.slope:.3f}",
                     fontsize=8, loc="right")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper left", fontsize=8)
    axes[-1, 0].set_xlabel("t [s]")
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
