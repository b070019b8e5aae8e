"""Forward selection of effects, joint by joint where the effect is per joint, with an exact re-simulation per step.

Step k: the residual is what the recording measured minus the digital twin with the effects selected so far (their
parameters refined by Gauss-Newton on the exact re-simulation, see `Twin`). Options are scored by cross-validation
over time blocks (small corrections of the selected effects are refitted with them):

- own-joint candidates (friction, sensor gain/offset, drift, ...: each coefficient acts on one joint) are scored
  joint by joint. At each joint the winner is the candidate that explains the most of that joint's remaining
  residual, at least MIN_GAIN of it with a paired block t statistic >= MIN_T; among those within one standard error
  of the best, the one with the fewest coefficients (nested effects: coulomb inside stribeck and load_friction).
  A candidate's option is the set of joints it wins;
- cross-joint candidates (mass, payload, kinematics, base tilt, encoder offsets, elasticity, time shift) are scored
  as a whole, against MIN_GAIN of the whole remaining (weighted) residual.

The option that explains the most is added (again the fewest coefficients among those within one standard error).
After the forward pass every selected effect — and every joint of an own-joint effect — must still earn MIN_GAIN
against the others, or it is dropped. Weights: each joint counts by the mean square of its remaining residual
(`fit`), so shares are shares of what is left at each joint.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from service.diagnosis.blocks import significance
from service.diagnosis.candidates import IDENTIFIABLE_FRACTION, PRIOR_WIDTH, Candidate
from service.diagnosis.data import DiagnosisError, Prepared, time_derivative, twin_robot
from service.diagnosis.fit import CVResult, Grams, bootstrap, ridge, solve
from service.diagnosis.plausible import violation
from service.sim.engine import simulate

MIN_GAIN = 0.01
#: The sliding-friction level coefficient of each friction law, per joint (label + joint number).
LEVEL_LABEL = {"coulomb": "j", "stribeck": "fc_j", "load_friction": "tau_c_j"}
MIN_T = 3.0
MAX_STEPS = 10
GN_ITERATIONS = 4
MAX_RELINEARISE = 2
#: Searches again after a withdrawal (non-physical, or by the held-out check), at most.
MAX_RESELECT = 3
#: Cross-joint effects made of per-link parts (`link_groups`): selected link by link, with the link's mass, its
#: centre-of-mass shift, or both, as options of their own (1, 3 or 4 coefficients against k per-joint gains).
LINK_GROUPED = ("mass_error",)
#: Effects that read a joint's channel as a linear map of what it measures (offset, gain, torque constant).
SENSOR = ("sensor_offset", "sensor_gain", "current_constant", "drift")
#: Weight factor of a joint whose reading failed the structure test, in the search (`Selector._weights`).
OPAQUE_WEIGHT = 1e-4
#: Structure test of a sensor effect (`Selector._structure`): the joint's remainder after it must not be explained,
#: beyond this share (cross-validated), by the probes of what a linear reading
#: cannot take (the joint's own reading squared and cubed, the neighbours' readings, the joint's and neighbours'
#: angles, one and two periods of the joint angle).
STRUCTURE_GAIN = 0.05
#: ... and with a block t or Wilcoxon z of at least STRUCTURE_T: the test guards a name already chosen (a miss
#: names a wrong effect, a false alarm leaves a joint unexplained), at two standard errors (95 %, one-sided 98 %)
#: rather than the selection's MIN_T; the remainder of a saturating reading sits in the blocks of largest torque.
STRUCTURE_T = 2.0
#: Cross-joint effects also offered as their physical parts (and, once selected, the rest on top): a payload's
#: relative mass error alone and with the mass it has without a load; the body at the flange without a load (its
#: mass, and with its first moment), as a link is offered with its mass and its centre of mass.
PARTS = {"payload_error": (("rel",), ("rel", "dm"), ("dm",), ("dm", "dm_dx", "dm_dy", "dm_dz"))}
#: Effects that only change what the encoders read (the restart after re-linearising keeps them).
ENCODER = ("elasticity", "zero_offset")
N_BOOT = 200


@dataclass
class Term:
    cand: Candidate
    choice: Any  # grid indices (columns)
    gridvals: Any  # continuous grid parameter values (twin)
    theta: np.ndarray  # [p], zero where inactive
    mask: np.ndarray  # [p] bool: coefficients in the model
    grid_std: Any = None  # relative std of the grid parameter(s) (log scale), or None

    @property
    def cols(self) -> list[int]:
        return [c for c, m in zip(self.cand.columns(self.choice), self.mask, strict=True) if m]

    @property
    def active(self) -> np.ndarray:
        return self.theta[self.mask]

    @property
    def scales(self) -> np.ndarray:
        return self.cand.scales[self.mask]

    def joints(self) -> set[int]:
        if self.cand.coef_joint is None:
            return set()
        return {int(j) for j in self.cand.coef_joint[self.mask]}

    def copy(self) -> Term:
        return Term(self.cand, _copy(self.choice), _copy(self.gridvals), self.theta.copy(), self.mask.copy(),
                    _copy(self.grid_std))


def _copy(x: Any) -> Any:
    return x.copy() if isinstance(x, np.ndarray) else x


def encoder_shift(terms: list[Term], prep: Prepared) -> np.ndarray | None:
    """q_true - q_measured [N, n] implied by the selected encoder effects, or None when there are none."""
    shift = None
    for t in terms:
        if t.cand.q_shift is not None and np.any(t.theta[t.mask] != 0):
            s = t.cand.q_shift(t.theta, t.gridvals)
            shift = s if shift is None else shift + s
    return shift


class Twin:
    """The digital twin with a set of fitted effects, re-simulated on the recording's own rows."""

    def __init__(self, prep: Prepared):
        self.prep = prep
        self.own_nominal = prep.nominal_tau / prep.factor
        self.calls = 0
        # The twin measures in the recording's channel (a torque recording of a motor-current robot is
        # re-simulated in torques), whatever the robot's default sensing.
        self.robot = twin_robot(prep.robot, prep.kind)

    def effects(self, terms: list[Term]) -> list[Any]:
        out = [t.cand.to_effect(t.theta, t.gridvals) for t in terms]
        return [e for e in out if e is not None]

    def predict(self, terms: list[Term], wrench: bool = True) -> np.ndarray:
        """The twin's channel on every row (the --sim baseline plus the effects' change, when --sim was given)."""
        prep = self.prep
        if not terms and wrench:
            return prep.nominal.copy()
        shift = encoder_shift(terms, prep)
        shifted = shift is not None
        q = prep.q if shift is None else prep.q + shift
        qd = prep.qd
        if shift is not None and not prep.static:
            # The recorded velocity carries the rate of the encoder error too (the engine adds it): undo it.
            qd = prep.qd + time_derivative(shift, prep.t, prep.episode_slices())
        effects = self.effects(terms)
        if not effects and not shifted:
            out = self.own_nominal.copy() if wrench else prep.nominal_free_tau / prep.factor
        else:
            self.calls += 1
            F = prep.wrench if wrench else np.zeros_like(prep.wrench)
            rec = simulate(self.robot, q, t=prep.t, episode=prep.episode, qd=None if prep.static else qd,
                           qdd=None if prep.static else prep.qdd, static=prep.static, gravity=prep.gravity,
                           payload_mass=prep.load_mass, payload_com=prep.load_com, wrench=F, effects=effects,
                           workers=None if prep.n >= 50_000 else 1)
            chan = rec.cur if prep.kind == "cur" else rec.tau
            if chan is None:  # a guard: twin_robot makes the twin measure the recording's channel
                raise DiagnosisError(f"the twin of {prep.robot.id} gives no {prep.kind}_* channel")
            out = np.asarray(chan, float)
        for t in terms:
            if t.cand.direct is not None:
                out = out + t.cand.direct(t.theta, t.gridvals)
        if wrench:
            return prep.nominal + (out - self.own_nominal)
        return out


@dataclass
class Score:
    name: str
    cv_gain: float  # share of the remaining weighted residual (of the joint, for a unit) explained on held-out folds
    t: float
    holdout_gain: float
    p: int
    choice: Any = None
    gridvals: Any = None
    grid_std: Any = None
    mask: np.ndarray | None = None
    cv: CVResult | None = None
    joints: tuple[int, ...] = ()
    total_gain: float = 0.0  # share of the whole remaining weighted residual
    part: str = ""  # the coefficients of a cross-joint candidate this option fits ("" = all of them)


@dataclass
class Selection:
    terms: list[Term]
    ranking: list[Score]  # every candidate alone (all its coefficients) against the nominal model
    steps: list[dict[str, Any]]
    dropped: list[dict[str, Any]]
    residual: np.ndarray  # final exact residual, every row (channel)
    prediction: np.ndarray  # final twin prediction, every row
    weights: np.ndarray
    boot: dict[str, np.ndarray] = field(default_factory=dict)  # name -> bootstrap draws of theta [B, p]
    posterior: dict[str, np.ndarray] = field(default_factory=dict)  # name -> Gaussian posterior draws [B, p]
    twin_calls: int = 0


def weights_for(r: np.ndarray, fit_rows: np.ndarray, floor: np.ndarray) -> np.ndarray:
    ms = np.mean(r[fit_rows] ** 2, axis=0)
    return 1.0 / np.maximum(ms, floor**2)


def _stats(base: np.ndarray, new: np.ndarray, denom: float) -> tuple[float, float]:
    """(share of `denom` explained, significance) of the per-block SSE reduction base -> new (`blocks`)."""
    ok = np.isfinite(base) & np.isfinite(new)
    d = base[ok] - new[ok]
    if denom <= 0 or len(d) < 2:
        return 0.0, 0.0
    return float(d.sum() / denom), significance(d)


class Selector:
    def __init__(self, prep: Prepared, cands: list[Candidate], grams: Grams, *, min_gain: float = MIN_GAIN,
                 min_t: float = MIN_T, max_steps: int = MAX_STEPS):
        self.prep = prep
        self.cands = cands
        self.grams = grams
        self.min_gain, self.min_t, self.max_steps = min_gain, min_t, max_steps
        self.relinearised = 0
        self.fitted_before_relinearising = False
        #: The structure test's statistics at each check (joint, share explained, significance).
        self.structure_log: list[dict[str, Any]] = []
        #: Joints whose reading failed the structure test (0-based): muted in the search (`_weights`).
        self.opaque: set[int] = set()
        #: (effect, joint or None) withdrawn as non-physical or by the held-out check: not offered again.
        self.excluded: set[tuple[str, int | None]] = set()
        self.on_step: Callable[[int], None] = lambda k: None  # progress: forward step k is being scored
        self.twin = Twin(prep)
        B = grams.B
        blk = prep.block[prep.rows]
        self.hold_b = np.zeros(B, dtype=bool)
        self.fold_b = np.full(B, -1)
        for b in range(B):
            sel = blk == b
            if sel.any():
                self.hold_b[b] = bool(prep.holdout[prep.rows][sel][0])
                self.fold_b[b] = int(prep.fold[prep.rows][sel][0])
        self.fit_rows = ~prep.holdout[prep.rows]
        scale = np.maximum(np.sqrt(np.mean(prep.measured**2, axis=0)), 1e-12)
        self.floor = 1e-9 * scale

    def _weights(self, r: np.ndarray) -> np.ndarray:
        """Selection weights (`weights_for`), with the joints whose reading failed the structure test muted.

        A joint whose remainder keeps a non-linear reading's structure (`_structure`) gets OPAQUE_WEIGHT of its
        weight in the search and the backward check: an effect acting on other joints as well (a link's mass, a
        tilt) is then chosen and kept by what it explains at those, not by the part of that structure it can bend
        to. An own-joint effect there is still judged on its joint's share (the weight cancels in it).
        """
        w = weights_for(r, self.fit_rows, self.floor)
        if self.opaque:
            w = w.copy()
            w[sorted(self.opaque)] *= OPAQUE_WEIGHT
        return w

    # --- cross-validation ------------------------------------------------------------------------------------
    def _prior(self, terms: list[Term], extra: list[tuple[Candidate, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
        lam = [ridge(t.scales) for t in terms] + [ridge(c.scales[m]) for c, m in extra]
        mean = [-t.active for t in terms] + [np.zeros(int(m.sum())) for _, m in extra]
        if not lam:
            return np.zeros(0), np.zeros(0)
        return np.concatenate(lam), np.concatenate(mean)

    def _cv(self, cols: list[int], lam: np.ndarray, mean: np.ndarray, w: np.ndarray) -> CVResult:
        G, h, e = self.grams.assemble(cols, w)
        hold, fold = self.hold_b, self.fold_b
        B = len(e)
        sse = np.full(B, np.nan)
        fit = ~hold
        out = np.full(B, np.nan)
        if len(cols) == 0:
            sse[fit] = e[fit]
            out[hold] = e[hold]
            return CVResult(sse, out, np.zeros(0))
        for k in np.unique(fold[fit]):
            test = fold == k
            train = fit & ~test
            th = solve(G[train].sum(axis=0), h[train].sum(axis=0), lam, mean)
            sse[test] = _bsse(G[test], h[test], e[test], th)
        theta = solve(G[fit].sum(axis=0), h[fit].sum(axis=0), lam, mean)
        out[hold] = _bsse(G[hold], h[hold], e[hold], theta)
        return CVResult(sse, out, theta)

    def _evaluate(self, terms: list[Term], cand: Candidate, choice: Any, mask: np.ndarray, w: np.ndarray,
                  merge: Term | None) -> CVResult:
        """CV of the selected terms plus `cand`'s coefficients `mask` (merged into its term `merge` if selected)."""
        base = [c for t in terms for c in t.cols]
        new_cols = [c for c, m in zip(cand.columns(choice), mask, strict=True) if m]
        lam, mean = self._prior(terms, [(cand, mask)])
        return self._cv(base + new_cols, lam, mean, w)

    def _choose_grid(self, terms: list[Term], cand: Candidate, mask: np.ndarray, w: np.ndarray,
                     fixed: Term | None = None) -> tuple[Any, Any, Any]:
        """Grid indices by in-sample fit on the fitting blocks (per joint or scalar); refined values, rel. std.

        Joints of `fixed` (the candidate's selected term) keep their grid values; a scalar grid already chosen is
        kept.
        """
        if cand.grid is None:
            return None, None, None
        kind, vals = cand.grid
        if fixed is not None and kind == "scalar":
            return fixed.choice, fixed.gridvals, fixed.grid_std
        base = [c for t in terms for c in t.cols]
        lam, mean = self._prior(terms, [(cand, mask)])
        fit = ~self.hold_b
        G_count = vals.shape[-1]
        per_joint = np.zeros((G_count, self.prep.dof))
        for gi in range(G_count):
            choice = np.full(vals.shape[0], gi) if kind == "joint" else gi
            cols = base + [c for c, m in zip(cand.columns(choice), mask, strict=True) if m]
            G, h, _ = self.grams.assemble(cols, w)
            theta = solve(G[fit].sum(axis=0), h[fit].sum(axis=0), lam, mean)
            per_joint[gi] = self.grams.per_joint(cols, theta, fit) * w
        if kind == "joint":
            choice = np.argmin(per_joint, axis=0)
            refined, std = (np.array(v) for v in zip(*(_parabola(vals[j], per_joint[:, j], choice[j])
                                                      for j in range(vals.shape[0])), strict=True))
            if fixed is not None:
                keep = np.zeros(vals.shape[0], dtype=bool)
                keep[list(fixed.joints())] = True
                choice = np.where(keep, fixed.choice, choice)
                refined = np.where(keep, fixed.gridvals, refined)
                std = np.where(keep, fixed.grid_std, std)
            return choice, refined, std
        total = per_joint.sum(axis=1)
        gi = int(np.argmin(total))
        refined_s, std_s = _parabola(vals, total, gi)
        return gi, refined_s, std_s

    def _cross_masks(self, cand: Candidate, existing: Term | None) -> list[tuple[np.ndarray, str]]:
        """The coefficient sets a cross-joint candidate is offered with at this step, with a label each.

        An effect made of per-link parts (mass_error) is offered whole and link by link: the link's relative mass
        alone, its centre-of-mass shift alone, and both; once selected, further links are offered on top. A mass
        error of one link moves the torque of every joint proximal to it along that link's regressor: one
        coefficient where per-joint gains need one per joint, and the selection's parsimony rule (fewest
        coefficients among options within one standard error) compares them on those terms. Links withdrawn
        (non-physical, held-out check) and massless links are not offered.
        """
        if (cand.name, None) in self.excluded:
            return []
        groups = link_groups(cand)
        if groups is None and cand.name in PARTS:
            taken = existing.mask if existing is not None else np.zeros(cand.p, dtype=bool)
            out = [] if existing is not None else [(np.ones(cand.p, dtype=bool), "")]
            for part in PARTS[cand.name] + (tuple(cand.labels),):
                m = np.isin(cand.labels, part) & ~taken
                if m.any() and not any(np.array_equal(m, o) for o, _ in out):
                    out.append((m, ", ".join(np.asarray(cand.labels)[m])))
            return out
        if groups is None:
            return [] if existing is not None else [(np.ones(cand.p, dtype=bool), "")]
        from service.sim.effects.model import joint_ids

        model = self.prep.robot.model
        massive = np.array([model.inertias[jid].mass > 0.0 for jid in joint_ids(model)])
        free = ~(existing.mask if existing is not None else np.zeros(cand.p, dtype=bool))
        free &= massive[groups] & np.array([(cand.name, int(k)) not in self.excluded for k in groups])
        is_mass = np.array([lab.startswith("mass_") for lab in cand.labels])
        out: list[tuple[np.ndarray, str]] = []
        if existing is None and free.any():
            out.append((free.copy(), ""))
        for k in sorted({int(k) for k in groups[free]}):
            on = free & (groups == k)
            for part, what in ((on & is_mass, "mass"), (on & ~is_mass, "com"), (on, "mass, com")):
                if part.any() and not any(np.array_equal(part, m) for m, _ in out):
                    out.append((part, f"link {k + 1}: {what}"))
        return out

    # --- options of one step ---------------------------------------------------------------------------------
    def _options(self, terms: list[Term], w: np.ndarray, base_cv: CVResult) -> tuple[list[Score], list[dict]]:
        fit = ~self.hold_b
        base_total = float(np.nansum(base_cv.sse[fit]))
        joint_sse = self.grams.e[fit].sum(axis=0) * w  # weighted remaining per joint (fitting blocks)
        by_name = {t.cand.name: t for t in terms}
        options: list[Score] = []
        units: dict[int, list[Score]] = {j: [] for j in range(self.prep.dof)}
        rejected: list[dict[str, str]] = []
        for cand in self.cands:
            existing = by_name.get(cand.name)
            if cand.coef_joint is None:
                for mask, label in self._cross_masks(cand, existing):
                    choice, gv, gs = self._choose_grid(terms, cand, mask, w, existing)
                    cv = self._evaluate(terms, cand, choice, mask, w, existing)
                    why = violation(cand, cv.theta[-int(mask.sum()):], mask, self.prep)
                    if why is not None:  # the same physical bounds as for the per-joint effects
                        rejected.append({"effect": cand.name, "joint": label, "why": f"not physical: {why}"})
                        continue
                    gain, t = _stats(base_cv.sse, cv.sse, base_total)
                    hgain, _ = _stats(base_cv.holdout_sse, cv.holdout_sse, float(np.nansum(base_cv.holdout_sse)))
                    options.append(Score(cand.name, gain, t, hgain, int(mask.sum()), choice, gv, gs, mask, cv, (),
                                         gain, label))
                continue
            taken = existing.joints() if existing is not None else set()
            free = np.array([int(j) not in taken and (cand.name, int(j)) not in self.excluded
                             for j in cand.coef_joint])
            if not free.any():
                continue
            choice, gv, gs = self._choose_grid(terms, cand, free, w, existing)
            for j in sorted({int(j) for j in cand.coef_joint[free]}):
                mask = cand.coef_joint == j
                cv = self._evaluate(terms, cand, choice, mask, w, existing)
                coef = cv.theta[-int(mask.sum()):]
                why = violation(cand, coef, mask, self.prep)
                if why is not None:  # a negative friction level, an offset beyond the range: not this effect
                    rejected.append({"effect": cand.name, "joint": f"j{j + 1}", "why": f"not physical: {why}"})
                    continue
                gain, t = _stats(base_cv.sse, cv.sse, float(joint_sse[j]))
                total, _ = _stats(base_cv.sse, cv.sse, base_total)
                units[j].append(Score(cand.name, gain, t, 0.0, int(mask.sum()), choice, gv, gs, mask, cv, (j,),
                                      total))
        # Own-joint winners, then one option per candidate over the joints it wins.
        won: dict[str, list[Score]] = {}
        table = []
        for j, us in units.items():
            win = self._pick(sorted(us, key=lambda s: -s.cv_gain))
            top = sorted(us, key=lambda s: -s.cv_gain)[:3]
            table.append({"joint": f"j{j + 1}", "winner": win.name if win else None,
                          "best": [{"effect": s.name, "explained": s.cv_gain, "t": s.t} for s in top]})
            if win is not None:
                won.setdefault(win.name, []).append(win)
        for name, us in won.items():
            cand = next(c for c in self.cands if c.name == name)
            existing = by_name.get(name)
            mask = np.zeros(cand.p, dtype=bool)
            for u in us:
                assert u.mask is not None
                mask |= u.mask
            choice, gv, gs = us[0].choice, us[0].gridvals, us[0].grid_std
            if cand.grid is not None and cand.grid[0] == "scalar" and existing is None and len(us) > 1:
                choice, gv, gs = self._choose_grid(terms, cand, mask, w)
            cv = self._evaluate(terms, cand, choice, mask, w, existing)
            gain, t = _stats(base_cv.sse, cv.sse, base_total)
            hgain, _ = _stats(base_cv.holdout_sse, cv.holdout_sse, float(np.nansum(base_cv.holdout_sse)))
            options.append(Score(name, gain, t, hgain, int(mask.sum()), choice, gv, gs, mask, cv,
                                 tuple(sorted(u.joints[0] for u in us)), gain))
        self.last_rejected = rejected
        return options, table

    def _forward(self, terms: list[Term], pred: np.ndarray, steps: list[dict[str, Any]]) -> np.ndarray:
        """Forward steps from `terms` (changed in place) until no option passes; returns the twin's prediction."""
        prep = self.prep
        rows = prep.rows
        first = len(steps)
        for step in range(first, first + self.max_steps):
            self.on_step(step + 1)
            r = prep.measured - pred
            w = self._weights(r[rows])
            self.grams.set_residual(r[rows])
            lam, mean = self._prior(terms, [])
            base_cv = self._cv([c for t in terms for c in t.cols], lam, mean, w)
            options, joint_table = self._options(terms, w, base_cv)
            for o in options:
                o.cv_gain = o.total_gain
            pick = self._pick(options, own_joint_ok=True)
            record: dict[str, Any] = {
                "step": step + 1, "rejected": getattr(self, "last_rejected", []),
                "options": [_score_row(s) for s in sorted(options, key=lambda s: -s.total_gain)[:8]],
                "joints": joint_table}
            if pick is None:
                record["decision"] = (f"stop: no option explains at least {100 * self.min_gain:g} % of what remains "
                                      f"(of the joint, for per-joint effects) on held-out folds with t >= "
                                      f"{self.min_t:g}")
                steps.append(record)
                break
            # A per-joint pick comes with the other joints' winners: they act on other joints.
            picks = [pick] + ([o for o in options if o.joints and o.name != pick.name] if pick.joints else [])
            for i, p in enumerate(picks):
                self._add(terms, p, corrections=i == 0)
            pred = self.refine(terms, w)
            if any(self._cand(p.name).q_shift is not None for p in picks) and self.relinearised < MAX_RELINEARISE:
                self._relinearise(terms)
                pred = self.refine(terms, w)
            parts = []
            for p in picks:
                where = f" at {', '.join(f'j{j + 1}' for j in p.joints)}" if p.joints else ""
                where += f" ({p.part})" if p.part else ""
                parts.append(f"{p.name}{where} ({100 * p.total_gain:.1f} % of the remainder, t = {p.t:.1f})")
            record["decision"] = "add " + "; ".join(parts)
            steps.append(record)
        return pred

    def _pick(self, scores: list[Score], own_joint_ok: bool = False) -> Score | None:
        """Best eligible score by `cv_gain`; among those within one standard error of it, the fewest coefficients.

        Eligible: cv_gain >= MIN_GAIN and t >= MIN_T, or (own_joint_ok) an option built from joint winners, which
        passed that test joint by joint.
        """
        ok = [s for s in scores if (s.cv_gain >= self.min_gain and s.t >= self.min_t)
              or (own_joint_ok and s.joints and s.cv_gain > 0)]
        if not ok:
            return None
        best = max(ok, key=lambda s: s.cv_gain)
        close = []
        for s in ok:
            assert s.cv is not None and best.cv is not None
            d = s.cv.sse - best.cv.sse
            fin = np.isfinite(d)
            se = float(d[fin].std(ddof=1) * np.sqrt(fin.sum())) if fin.sum() > 1 else 0.0
            # Within one standard error, or explaining less by under MIN_GAIN: the extra coefficients of the better
            # one do not earn their place.
            if float(d[fin].sum()) <= se or best.cv_gain - s.cv_gain < self.min_gain:
                close.append(s)
        close.sort(key=lambda s: (self._cost(s), -s.cv_gain))
        return close[0]

    def _cost(self, s: Score) -> float:
        """Coefficients an option spends: one each, more for one far out in its prior.

        A coefficient within PRIOR_WIDTH plausible scales costs 1; beyond, |θ| / (PRIOR_WIDTH scale): a description
        that needs a link 40 % heavier (8 scales of a mass error) to say what a payload error says at its own
        scale spends more than its one coefficient.
        """
        if s.cv is None or s.mask is None or s.p == 0:
            return float(s.p)
        cand = self._cand(s.name)
        theta = np.asarray(s.cv.theta[-s.p:], float)
        scales = np.maximum(np.asarray(cand.scales, float)[s.mask], 1e-300)
        return float(np.sum(np.maximum(1.0, np.abs(theta) / (PRIOR_WIDTH * scales))))

    # --- exact refinement ------------------------------------------------------------------------------------
    def refine(self, terms: list[Term], w: np.ndarray) -> np.ndarray:
        """Gauss-Newton on the exact re-simulation: columns as Jacobian, ridge on the total coefficients."""
        prep = self.prep
        rows = prep.rows
        pred = self.twin.predict(terms)
        if not terms:
            return pred
        fit = ~self.hold_b
        for _ in range(GN_ITERATIONS):
            r = prep.measured - pred
            self.grams.set_residual(r[rows])
            cols = [c for t in terms for c in t.cols]
            lam, mean = self._prior(terms, [])
            G, h, e = self.grams.assemble(cols, w)
            sse = float(e[fit].sum())
            delta = solve(G[fit].sum(axis=0), h[fit].sum(axis=0), lam, mean)
            step = 1.0
            accepted = None
            while step > 0.1:
                trial = self._shifted(terms, step * delta)
                pred_t = self.twin.predict(trial)
                rt = (prep.measured - pred_t)[rows][self.fit_rows]
                sse_t = float(np.sum(rt**2 * w))
                if sse_t <= sse * (1 + 1e-12):
                    accepted = (trial, pred_t, sse_t)
                    break
                step *= 0.5
            if accepted is None:
                break
            terms[:] = accepted[0]
            pred = accepted[1]
            if sse - accepted[2] < 1e-4 * max(sse, 1e-300):
                break
        return pred

    @staticmethod
    def _shifted(terms: list[Term], delta: np.ndarray) -> list[Term]:
        out, k = [], 0
        for t in terms:
            nt = t.copy()
            m = int(t.mask.sum())
            nt.theta[t.mask] = t.theta[t.mask] + delta[k:k + m]
            out.append(nt)
            k += m
        return out

    # --- the search ----------------------------------------------------------------------------------------------
    def ranking(self, w: np.ndarray) -> list[Score]:
        """Every candidate alone, all coefficients, against the nominal model (the report's ranking table)."""
        base_cv = self._cv([], np.zeros(0), np.zeros(0), w)
        fit = ~self.hold_b
        base_total = float(np.nansum(base_cv.sse[fit]))
        out = []
        for cand in self.cands:
            mask = np.ones(cand.p, dtype=bool)
            choice, gv, gs = self._choose_grid([], cand, mask, w)
            cv = self._evaluate([], cand, choice, mask, w, None)
            gain, t = _stats(base_cv.sse, cv.sse, base_total)
            hgain, _ = _stats(base_cv.holdout_sse, cv.holdout_sse, float(np.nansum(base_cv.holdout_sse)))
            out.append(Score(cand.name, gain, t, hgain, cand.p, choice, gv, gs, mask, cv, (), gain))
        out.sort(key=lambda s: -s.cv_gain)
        return out

    def run(self) -> Selection:
        prep = self.prep
        rows = prep.rows
        terms: list[Term] = []
        pred = prep.nominal.copy()
        steps: list[dict[str, Any]] = []
        r = prep.measured - pred
        w = weights_for(r[rows], self.fit_rows, self.floor)
        self.grams.set_residual(r[rows])
        ranking = self.ranking(w)
        pred = self._forward(terms, pred, steps)
        if self.fitted_before_relinearising:
            # Effects chosen before the encoder effect was known were fitted on columns about the recorded
            # (encoder-distorted) motion: start again from the encoder effects, on re-linearised columns.
            terms[:] = [t for t in terms if t.cand.name in ENCODER]
            steps.append({"step": len(steps) + 1, "decision": "restart from the encoder effects ("
                          + ", ".join(t.cand.name for t in terms) + ") with every column re-linearised about "
                          "the encoder-corrected motion"})
            r = prep.measured - self.twin.predict(terms)
            pred = self.refine(terms, weights_for(r[rows], self.fit_rows, self.floor))
            pred = self._forward(terms, pred, steps)
        dropped: list[dict[str, Any]] = []
        pred = self._settle(terms, pred, steps, dropped)
        return self.finish(terms, pred, ranking, steps, dropped)

    def _checks(self, terms: list[Term], pred: np.ndarray, dropped: list[dict[str, Any]]) -> np.ndarray:
        """Backward check, one name per nested friction law, significance pruning, physical bounds."""
        pred = self._backward(terms, pred, dropped)
        pred = self._simplify(terms, pred, dropped)
        pred = self._fold_dahl(terms, pred, dropped)
        pred = self._simplify(terms, pred, dropped)  # a richer law turned coulomb may now sit beside another one
        pred = self._prune(terms, pred, dropped)
        pred = self._physical(terms, pred, dropped)
        return self._structure(terms, pred, dropped)

    def _settle(self, terms: list[Term], pred: np.ndarray, steps: list[dict[str, Any]],
                dropped: list[dict[str, Any]]) -> np.ndarray:
        """The checks, and the search again without what they withdrew as non-physical (until nothing new)."""
        for _ in range(MAX_RESELECT + 1):
            before = len(self.excluded)
            pred = self._checks(terms, pred, dropped)
            if len(self.excluded) == before:
                break
            steps.append({"step": len(steps) + 1, "decision": "search again without what was withdrawn: "
                          + ", ".join(n if j is None else f"{n} at j{j + 1}" for n, j in sorted(
                              self.excluded, key=lambda x: (x[0], -1 if x[1] is None else x[1])))})
            pred = self._forward(terms, pred, steps)
        return pred

    def reselect(self, sel: Selection) -> Selection:
        """After the held-out check withdrew units (in `excluded`): the search continues without them."""
        terms = sel.terms
        steps = sel.steps
        steps.append({"step": len(steps) + 1, "decision": "search again without what the held-out check withdrew"})
        pred = self.refine(terms, sel.weights) if terms else self.prep.nominal.copy()
        pred = self._forward(terms, pred, steps)
        pred = self._settle(terms, pred, steps, sel.dropped)
        return self.finish(terms, pred, sel.ranking, steps, sel.dropped)

    def finish(self, terms: list[Term], pred: np.ndarray, ranking: list[Score], steps: list[dict[str, Any]],
               dropped: list[dict[str, Any]]) -> Selection:
        prep = self.prep
        if terms:
            # Refitted with weights from the final remainder: weights from a remainder that still held an effect
            # are smaller, so the same ridge prior shrank the coefficients further than their noise says.
            pred = self.refine(terms, weights_for((prep.measured - pred)[prep.rows], self.fit_rows, self.floor))
        pred = self._polish(terms, pred)
        r = prep.measured - pred
        w = weights_for(r[prep.rows], self.fit_rows, self.floor)
        boot, post = self._bootstrap(terms, r, w)
        return Selection(terms, ranking, steps, dropped, r, pred, w, boot, post, self.twin.calls)

    def _cand(self, name: str) -> Candidate:
        return next(c for c in self.cands if c.name == name)

    def _relinearise(self, terms: list[Term]) -> None:
        """Rebuild every candidate's columns about the encoder-corrected state (q and qd of the twin).

        Friction, hysteresis and play columns depend on the joint velocity and path; an encoder effect (elasticity,
        zero offset, play) changes the recorded ones, so once one is selected the columns are re-linearised about
        q_true = q_measured + shift, qd_true = qd_measured + d shift/dt.
        """
        import dataclasses

        from service.diagnosis.candidates import Pool, build_candidates, build_context

        prep = self.prep
        shift = encoder_shift(terms, prep)
        if shift is None:
            return
        if self.relinearised == 0:
            self.fitted_before_relinearising = any(t.cand.name not in ENCODER for t in terms)
        qd = prep.qd if prep.static else prep.qd + time_derivative(shift, prep.t, prep.episode_slices())
        moved = dataclasses.replace(prep, q=prep.q + shift, qd=qd)
        ctx = build_context(moved)
        pool = Pool(ctx.R, prep.dof, prep.factor)
        cands, _ = build_candidates(ctx, pool)
        self.grams = Grams(pool, prep.block[prep.rows], prep.n_blocks)
        by_name = {c.name: c for c in cands}
        for t in terms:
            t.cand = by_name[t.cand.name]
        self.cands = cands
        self.relinearised += 1

    def _add(self, terms: list[Term], pick: Score, corrections: bool = True) -> None:
        cand = next(c for c in self.cands if c.name == pick.name)
        assert pick.cv is not None and pick.mask is not None
        theta_new = pick.cv.theta
        k = 0
        for t in terms:  # corrections of the selected effects from the same fit
            m = int(t.mask.sum())
            if corrections:
                t.theta[t.mask] = t.theta[t.mask] + theta_new[k:k + m]
            k += m
        k = len(theta_new) - int(pick.mask.sum())
        existing = next((t for t in terms if t.cand.name == pick.name), None)
        if existing is None:
            theta = np.zeros(cand.p)
            theta[pick.mask] = theta_new[k:]
            terms.append(Term(cand, pick.choice, pick.gridvals, theta, pick.mask.copy(), pick.grid_std))
        else:
            existing.theta[pick.mask] = theta_new[k:]
            existing.mask = existing.mask | pick.mask
            existing.choice, existing.gridvals, existing.grid_std = pick.choice, pick.gridvals, pick.grid_std

    def _units(self, terms: list[Term]) -> list[tuple[int, np.ndarray]]:
        """(term index, coefficient mask) of every droppable unit: whole terms, joints of own-joint terms."""
        out = []
        for i, t in enumerate(terms):
            groups = link_groups(t.cand)
            if groups is not None and len(set(groups[t.mask])) > 1:
                out.extend((i, t.mask & (groups == k)) for k in sorted({int(k) for k in groups[t.mask]}))
            elif t.cand.coef_joint is None or len(t.joints()) == 1:
                out.append((i, t.mask.copy()))
            else:
                for j in sorted(t.joints()):
                    out.append((i, t.mask & (t.cand.coef_joint == j)))
        return out

    def _backward(self, terms: list[Term], pred: np.ndarray, dropped: list[dict[str, Any]]) -> np.ndarray:
        prep = self.prep
        rows = prep.rows
        fit = ~self.hold_b
        for _ in range(3 * self.max_steps):
            if not terms:
                break
            r = prep.measured - pred
            w = self._weights(r[rows])
            worst = None
            for i, unit in self._units(terms):
                t = terms[i]
                rest = [o for o in terms]
                reduced = t.copy()
                reduced.mask = t.mask & ~unit
                reduced.theta = np.where(reduced.mask, t.theta, 0.0)
                rest[i] = reduced
                rest = [o for o in rest if o.mask.any()]
                contrib = self._contribution(t, unit)
                self.grams.set_residual(r[rows] + contrib)
                lam, mean = self._prior(rest, [])
                base = self._cv([c for o in rest for c in o.cols], lam, mean, w)
                unit_cand_mask = unit
                lam2, mean2 = self._prior(rest, [(t.cand, unit_cand_mask)])
                cols = [c for o in rest for c in o.cols] + [c for c, m in zip(t.cand.columns(t.choice), unit,
                                                                              strict=True) if m]
                full = self._cv(cols, lam2, mean2, w)
                if t.cand.coef_joint is not None and len(t.joints()) >= 1:
                    joints = {int(j) for j in t.cand.coef_joint[unit]}
                    denom = float(sum(self.grams.e[fit][:, j].sum() * w[j] for j in joints))
                else:
                    denom = float(np.nansum(base.sse[fit]))
                gain, tt = _stats(base.sse, full.sse, denom)
                if (gain < self.min_gain or tt < self.min_t) and (worst is None or gain < worst[2]):
                    worst = (i, unit, gain, tt)
            if worst is None:
                break
            i, unit, gain, tt = worst
            t = terms[i]
            where = [f"j{j + 1}" for j in sorted({int(j) for j in t.cand.coef_joint[unit]})] \
                if t.cand.coef_joint is not None else []
            dropped.append({"effect": t.cand.name, "joints": where, "gain": gain, "t": tt,
                            "why": "explains too little once the other effects are in"})
            t.mask = t.mask & ~unit
            t.theta = np.where(t.mask, t.theta, 0.0)
            if not t.mask.any():
                del terms[i]
            pred = self.refine(terms, w) if terms else prep.nominal.copy()
        return pred

    def _simplify(self, terms: list[Term], pred: np.ndarray, dropped: list[dict[str, Any]]) -> np.ndarray:
        """Nested friction models (coulomb inside stribeck and load_friction) get one name.

        A joint's extra coefficient (stribeck's fs - fc, load_friction's mu) that is not significant is dropped
        (the joint keeps its level); a richer term left with no significant extra coefficient becomes coulomb; when
        coulomb and a richer term are both selected, coulomb's joints move into the richer one with their extra
        coefficient fixed at 0 (the report marks those parameters not identified).
        """
        nested = {"stribeck": ("fc_", "dfs_"), "load_friction": ("tau_c_", "mu_")}
        coul = next((c for c in self.cands if c.name == "coulomb"), None)
        if coul is None or not any(t.cand.name in nested for t in terms):
            return pred
        prep = self.prep
        r = prep.measured - pred
        w = weights_for(r[prep.rows], self.fit_rows, self.floor)
        boot, post = self._bootstrap(terms, r, w)
        changed = False
        for t in list(terms):
            if t.cand.name not in nested:
                continue
            base, extra = nested[t.cand.name]
            std = np.maximum(boot[t.cand.name].std(axis=0), post[t.cand.name].std(axis=0))
            strong = False
            for j in sorted(t.joints()):
                ie = t.cand.labels.index(f"{extra}j{j + 1}")
                if not t.mask[ie]:
                    continue
                if t.theta[ie] <= max(3.0 * std[ie], 0.02 * t.cand.scales[ie]):  # not clearly > 0
                    t.theta[ie], t.mask[ie] = 0.0, False
                    changed = True
                else:
                    strong = True
            ct = next((o for o in terms if o.cand.name == "coulomb"), None)
            if not strong:
                if ct is None:
                    ct = Term(coul, None, None, np.zeros(coul.p), np.zeros(coul.p, dtype=bool))
                    terms.append(ct)
                for j in sorted(t.joints()):
                    ib = t.cand.labels.index(f"{base}j{j + 1}")
                    ct.theta[j] += t.theta[ib]
                    ct.mask[j] = True
                dropped.append({"effect": t.cand.name, "joints": [f"j{j + 1}" for j in sorted(t.joints())],
                                "why": f"no joint's {extra.rstrip('_')} is significant: the simpler coulomb says "
                                       "the same"})
                t.mask[:] = False
                changed = True
            elif ct is not None:
                moved = [j for j in range(prep.dof) if ct.mask[j]]
                for j in moved:
                    ib = t.cand.labels.index(f"{base}j{j + 1}")
                    t.theta[ib] += ct.theta[j]
                    t.mask[ib] = True
                ct.mask[:] = False
                dropped.append({"effect": "coulomb", "joints": [f"j{j + 1}" for j in moved],
                                "why": f"merged into {t.cand.name}, which contains it (with {extra}j = 0 there)"})
                changed = True
        terms[:] = [t for t in terms if t.mask.any()]
        if not changed:
            return pred
        return self.refine(terms, w)

    def _prune(self, terms: list[Term], pred: np.ndarray, dropped: list[dict[str, Any]]) -> np.ndarray:
        """Drop the joints of own-joint effects with no coefficient significant (3 std) and practically non-zero.

        Practically non-zero: above 2 % of the plausible scale. What is named is what the data supports.
        """
        if not terms:
            return pred
        prep = self.prep
        r = prep.measured - pred
        w = weights_for(r[prep.rows], self.fit_rows, self.floor)
        boot, post = self._bootstrap(terms, r, w)
        changed = False
        for t in terms:
            if t.cand.coef_joint is None:
                continue
            std = np.maximum(boot[t.cand.name].std(axis=0), post[t.cand.name].std(axis=0))
            strong = t.mask & (np.abs(t.theta) > 3.0 * std) & (np.abs(t.theta) > 0.02 * t.cand.scales)
            for j in sorted(t.joints()):
                on = t.mask & (t.cand.coef_joint == j)
                if not (strong & on).any():
                    t.mask &= ~on
                    t.theta[on] = 0.0
                    dropped.append({"effect": t.cand.name, "joints": [f"j{j + 1}"],
                                    "why": "no coefficient is significant (3 std) and practically non-zero"})
                    changed = True
        terms[:] = [t for t in terms if t.mask.any()]
        return self.refine(terms, w) if changed and terms else (pred if not changed else prep.nominal.copy())

    def _fold_dahl(self, terms: list[Term], pred: np.ndarray, dropped: list[dict[str, Any]]) -> np.ndarray:
        """A Dahl torque whose presliding distance is not resolved is Coulomb friction: one name per joint.

        Dahl hysteresis dF/dq = (Fc / x0)(1 - F / Fc sign(dq)) tends to Fc sign(dq) as x0 -> 0. Where the fit puts
        x0 at the smallest grid value (the data cannot bound it from below) and the play is not in the model at
        that joint, backlash and another friction law at the same joint are one sliding level the data cannot
        split: the Dahl level is added to the other law's level (coulomb's j, stribeck's fc, load_friction's tau_c)
        and backlash leaves that joint; against a plain coulomb selected later, backlash keeps the joint and takes
        coulomb's level instead.
        """
        bl = next((t for t in terms if t.cand.name == "backlash"), None)
        if bl is None or self.prep.static or bl.cand.grid is None or bl.choice is None:
            return pred
        labels = bl.cand.labels
        r = self.prep.measured - pred
        w = weights_for(r[self.prep.rows], self.fit_rows, self.floor)
        boot, post = self._bootstrap(terms, r, w)
        std = np.maximum(boot["backlash"].std(axis=0), post["backlash"].std(axis=0))
        play = bl.mask & (np.abs(bl.theta) > 3.0 * std) & (np.abs(bl.theta) > 0.02 * bl.cand.scales)
        changed = False
        for j in sorted(bl.joints()):
            it, iw = labels.index(f"torque_j{j + 1}"), labels.index(f"half_width_j{j + 1}")
            if not bl.mask[it] or play[iw] or int(np.asarray(bl.choice)[j]) != 0:
                continue
            other = None
            for t in terms:
                key = LEVEL_LABEL.get(t.cand.name)
                if t is not bl and key is not None and f"{key}{j + 1}" in t.cand.labels \
                        and t.mask[t.cand.labels.index(f"{key}{j + 1}")]:
                    other = t
                    break
            if other is None:
                continue
            io = other.cand.labels.index(f"{LEVEL_LABEL[other.cand.name]}{j + 1}")
            if other.cand.name == "coulomb" and terms.index(bl) < terms.index(other):
                bl.theta[it] += other.theta[io]
                other.theta[io], other.mask[io] = 0.0, False
                kept, gone = "backlash", "coulomb"
            else:
                other.theta[io] += bl.theta[it]
                bl.theta[[it, iw]], bl.mask[[it, iw]] = 0.0, False
                kept, gone = other.cand.name, "backlash"
            dropped.append({"effect": gone, "joints": [f"j{j + 1}"],
                            "why": f"merged into {kept}: the Dahl presliding distance is not resolved (at the grid's "
                                   "smallest value), so hysteresis and sliding friction are one level here"})
            changed = True
        terms[:] = [t for t in terms if t.mask.any()]
        if not changed:
            return pred
        return self.refine(terms, w) if terms else self.prep.nominal.copy()

    def _physical(self, terms: list[Term], pred: np.ndarray, dropped: list[dict[str, Any]]) -> np.ndarray:
        """Drop what ends up non-physical once refitted with the others, then re-check the rest.

        Every term is checked against `plausible.violation` (the same bounds for per-joint and cross-joint
        effects): per joint for a per-joint effect, as a whole otherwise. A negative friction level after the joint
        refit typically means two friction laws at one joint with large opposite levels that cancel into a shape
        neither law has; a mass error with a negative mass, a spring. Each round drops the first such unit, excludes
        it from the search, refits, and runs the backward check and the significance pruning again.
        """
        prep = self.prep
        for _ in range(2 * self.max_steps):
            bad = next(((i, key, on, why) for i, t in enumerate(terms) for key, on in _checked_units(t)
                        if (why := violation(t.cand, t.theta[on], on, prep)) is not None), None)
            if bad is None:
                return pred
            i, j, on, why = bad
            t = terms[i]
            linked = link_groups(t.cand) is not None
            dropped.append({"effect": t.cand.name, "joints": [] if j is None or linked else [f"j{j + 1}"],
                            **({"link": j + 1} if linked and j is not None else {}),
                            "why": f"non-physical once refitted with the others: {why}"})
            self.excluded.add((t.cand.name, j))
            t.mask = t.mask & ~on
            t.theta = np.where(t.mask, t.theta, 0.0)
            if not t.mask.any():
                del terms[i]
            r = prep.measured - pred
            w = weights_for(r[prep.rows], self.fit_rows, self.floor)
            pred = self.refine(terms, w) if terms else prep.nominal.copy()
            pred = self._backward(terms, pred, dropped)
            pred = self._prune(terms, pred, dropped)
        return pred

    def structure_probes(self, pred: np.ndarray, j: int) -> tuple[np.ndarray, np.ndarray]:
        """(nuisance [R, 2], probes [R, k]) at joint j on the subsample rows, each probe standardised.

        A sensor that reads its joint's torque tau_j as a + (1 + e) tau_j leaves, once a and e are fitted, a
        remainder that is noise. What a wrong linear reading leaves is structured, by the physics of each: a cubic
        non-linearity or a saturation c tau_j³ leaves the part of tau_j³ not along tau_j (40 % of its variance for a
        Gaussian-like tau_j); cross-talk c tau_k from a neighbour leaves tau_k less its mean (the part an offset
        cannot take); a spring k (q_j - q0) or a cable pulled by q_k leaves the part of the angle the torque does not
        follow; a ripple periodic in q_j, sin and cos of q_j. The nuisance columns (1, the joint's modelled reading)
        are what the sensor effects themselves span.
        """
        prep = self.prep
        rows = prep.rows
        y = pred[rows]
        q = prep.q[rows]
        n = prep.dof
        own = y[:, j]
        z = (own - own.mean()) / max(float(own.std()), 1e-300)
        cols = [z**2, z**3]
        for k in (j - 1, j + 1):
            if 0 <= k < n:
                cols += [y[:, k], q[:, k]]
        cols += [q[:, j], np.sin(q[:, j]), np.cos(q[:, j]), np.sin(2 * q[:, j]), np.cos(2 * q[:, j])]
        P = np.column_stack(cols)
        sd = P.std(axis=0)
        keep = sd > 1e-12 * np.maximum(np.abs(P).max(axis=0), 1e-300)
        P = (P[:, keep] - P[:, keep].mean(axis=0)) / sd[keep]
        return np.column_stack([np.ones(len(rows)), own]), P

    def _structure_stats(self, r: np.ndarray, N: np.ndarray, P: np.ndarray) -> tuple[float, float]:
        """(share of the remainder r [R] the probes P explain beyond the nuisance N, significance) on CV folds."""
        blk = self.prep.block[self.prep.rows]
        B = self.grams.B

        def cv(X: np.ndarray) -> np.ndarray:
            G = np.zeros((B, X.shape[1], X.shape[1]))
            h = np.zeros((B, X.shape[1]))
            e = np.zeros(B)
            np.add.at(G, blk, X[:, :, None] * X[:, None, :])
            np.add.at(h, blk, X * r[:, None])
            np.add.at(e, blk, r * r)
            # A 1 % ridge: the angle probes are collinear over a short stretch and must not extrapolate wildly.
            lam = 1e-2 * np.maximum(np.einsum("bii->i", G), 1e-300)
            return self._cv_plain(G, h, e, lam)

        base = cv(N)
        full = cv(np.column_stack([N, P]))
        fit = ~self.hold_b
        return _stats(base, full, float(np.nansum(base[fit])))

    def _cv_plain(self, G: np.ndarray, h: np.ndarray, e: np.ndarray, lam: np.ndarray) -> np.ndarray:
        """Held-out SSE per fitting block of a fold-CV ridge fit (NaN for held-out blocks)."""
        fit = ~self.hold_b
        sse = np.full(len(e), np.nan)
        for k in np.unique(self.fold_b[fit]):
            test = self.fold_b == k
            train = fit & ~test
            th = solve(G[train].sum(axis=0), h[train].sum(axis=0), lam)
            sse[test] = _bsse(G[test], h[test], e[test], th)
        return sse

    def _structure(self, terms: list[Term], pred: np.ndarray, dropped: list[dict[str, Any]]) -> np.ndarray:
        """Withdraw sensor effects, and links' mass errors, where the remainder keeps a structure they cannot leave.

        At every joint where a sensor offset, gain, torque constant or drift is named, and at the joints a link's
        named mass error acts on (its contribution above the noise floor there), the remainder after the final
        model is regressed on `structure_probes` (the nuisance columns in both fits): when the probes explain at
        least STRUCTURE_GAIN of it on held-out folds (block t or z >= STRUCTURE_T), that joint's reading is not the
        rigid-body torque plus noise — a non-linear sensor, cross-talk, a spring or a cable projects onto a gain, an
        offset or a link's regressor without being one. Those effects are withdrawn (and not offered again), the
        joint is muted in the search (`_weights`), and what remains there is reported as unexplained.
        """
        prep = self.prep
        if prep.static or not terms:
            return pred
        noise2 = None if prep.noise is None else np.asarray(prep.noise, float) ** 2
        units: list[tuple[int, np.ndarray, list[int], str]] = []  # (term, mask, joints tested, what)
        for i, t in enumerate(terms):
            if t.cand.name in SENSOR:
                units += [(i, t.mask & (t.cand.coef_joint == j), [j], f"j{j + 1}") for j in sorted(t.joints())]
            groups = link_groups(t.cand)
            if groups is not None and noise2 is not None:
                for k in sorted({int(k) for k in groups[t.mask]}):
                    on = t.mask & (groups == k)
                    ms = np.mean(self._contribution(t, on) ** 2, axis=0)
                    units.append((i, on, [int(j) for j in np.flatnonzero(ms > noise2)], f"link {k + 1}"))
        r = (prep.measured - pred)[prep.rows]
        flagged: dict[int, tuple[float, float]] = {}
        for j in sorted({j for _, _, js, _ in units for j in js} - self.opaque):
            N, P = self.structure_probes(pred, j)
            gain, z = self._structure_stats(r[:, j], N, P)
            self.structure_log.append({"joint": f"j{j + 1}", "explained": gain, "t": z})
            if gain >= STRUCTURE_GAIN and z >= STRUCTURE_T:
                flagged[j] = (gain, z)
        if not flagged:
            return pred
        for j in flagged:
            self.opaque.add(j)
            # No sensor effect is offered there again: the remainder says the reading is not of that kind.
            self.excluded.update((c.name, j) for c in self.cands if c.name in SENSOR)
        for i, on, js, what in units:
            hit = [j for j in js if j in flagged]
            if not hit:
                continue
            t = terms[i]
            t.mask = t.mask & ~on
            t.theta = np.where(t.mask, t.theta, 0.0)
            linked = link_groups(t.cand) is not None
            self.excluded.add((t.cand.name, int(what.split()[-1]) - 1 if linked else hit[0]))
            gain, z = flagged[hit[0]]
            where = ", ".join(f"j{j + 1}" for j in hit)
            dropped.append({"effect": t.cand.name, "joints": [f"j{j + 1}" for j in hit],
                            **({"link": int(what.split()[-1])} if linked else {}),
                            "structure_explained": gain, "t": z,
                            "why": f"withdrawn: what remains at {where} is not noise — its own reading's square and "
                                   "cube, the neighbours' readings and the joint angles explain "
                                   f"{100 * gain:.0f} % of it (>= {100 * STRUCTURE_GAIN:g} %): the reading there is "
                                   "not the rigid-body torque read linearly, and "
                                   + (f"a mass error of {what}" if linked else "a sensor effect")
                                   + " would name a projection of something else"})
        terms[:] = [t for t in terms if t.mask.any()]
        w = self._weights((prep.measured - pred)[prep.rows])
        pred = self.refine(terms, w) if terms else prep.nominal.copy()
        pred = self._backward(terms, pred, dropped)
        return self._prune(terms, pred, dropped)

    def _polish(self, terms: list[Term], pred: np.ndarray, points: int = 9) -> np.ndarray:
        """Refine grid parameters (Stribeck velocity, Dahl presliding distance, drift time constant) between points.

        9 log-spaced values over the neighbouring grid interval, each fitted by least squares to what the term
        explains at that joint; parabolic vertex, and std from the curvature of the weighted SSE (inflated for the
        residual's lag-1 correlation).
        """
        prep = self.prep
        rows = prep.rows
        r = (prep.measured - pred)[rows]
        w = weights_for(r, self.fit_rows, self.floor)
        fit = self.fit_rows
        changed = False
        for t in terms:
            c = t.cand
            if c.fine is None or c.grid is None:
                continue
            kind, vals = c.grid
            joints = sorted(t.joints()) if c.coef_joint is not None else []
            rho = _lag1(r[fit])
            inflate = np.sqrt((1 + rho) / np.maximum(1 - rho, 1e-3))  # effective sample size of a correlated residual
            if kind == "joint":
                gv, gs = np.array(t.gridvals, float), np.array(t.grid_std, float)
                for j in joints:
                    on = np.flatnonzero(c.coef_joint == j)
                    coef = np.where(t.mask[on], t.theta[on], 0.0)
                    # What the term explains at joint j, with its current (continuous) grid value.
                    target = r[:, j] + c.fine(j, np.array([gv[j]]))[0] @ coef
                    gi = int(np.asarray(t.choice)[j])
                    fine = np.geomspace(vals[j][max(gi - 1, 0)], vals[j][min(gi + 1, vals.shape[1] - 1)], points)
                    cols = c.fine(j, fine)
                    sse = np.array([_ls_sse(cols[v][fit], target[fit]) * w[j] for v in range(points)])
                    gv[j], gs[j] = _parabola(fine, sse, int(np.argmin(sse)))
                    gs[j] *= inflate[j]
                t.gridvals, t.grid_std = gv, gs
            else:
                gi = int(t.choice)
                basis_now = c.fine(0, np.array([float(t.gridvals)]))[0]
                target = r + basis_now[:, None] * np.where(t.mask, t.theta, 0.0)[None, :]
                fine = np.geomspace(vals[max(gi - 1, 0)], vals[min(gi + 1, len(vals) - 1)], points)
                basis = c.fine(0, fine)
                sse = np.array([sum(_ls_sse(basis[v][fit][:, None], target[fit, j]) * w[j] for j in joints)
                                for v in range(points)])
                val, std = _parabola(fine, sse, int(np.argmin(sse)))
                t.gridvals, t.grid_std = val, std * float(np.max(inflate[joints])) if joints else std
            changed = True
        return self.refine(terms, w) if changed else pred

    def _contribution(self, t: Term, unit: np.ndarray) -> np.ndarray:
        R, n = len(self.prep.rows), self.prep.dof
        out = np.zeros((R, n))
        for coef, c, m in zip(t.theta, t.cand.columns(t.choice), unit, strict=True):
            if not m:
                continue
            for j in range(n):
                loc = self.grams.local[j][c]
                if loc >= 0:
                    out[:, j] += coef * self.grams.A[j][:, loc]
        return out

    def _bootstrap(self, terms: list[Term], r: np.ndarray, w: np.ndarray
                   ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """Block-bootstrap draws and Gaussian posterior draws of every term's coefficients (full length p).

        The bootstrap carries the residual's time correlation; the posterior N(theta, (X^T W X + Lambda)^-1) (the
        weights make the residual's variance 1) carries what the data cannot identify: there the ridge estimate
        barely moves under resampling, but the posterior is as wide as the prior.
        """
        if not terms:
            return {}, {}
        self.grams.set_residual(r[self.prep.rows])
        cols = [c for t in terms for c in t.cols]
        lam, mean = self._prior(terms, [])
        G, h, _ = self.grams.assemble(cols, w)
        fit = ~self.hold_b
        draws = bootstrap(G, h, lam, fit, mean, N_BOOT, self.prep.seed)
        A = G[fit].sum(axis=0) + np.diag(lam)
        try:
            cov = np.linalg.inv(A)
            cov = 0.5 * (cov + cov.T)
            evals, evecs = np.linalg.eigh(cov)
            root = evecs * np.sqrt(np.maximum(evals, 0.0))
        except np.linalg.LinAlgError:
            root = np.diag(1.0 / np.sqrt(np.maximum(np.diag(A), 1e-300)))
        rng = np.random.default_rng([self.prep.seed, 13])
        gauss = rng.standard_normal((N_BOOT, len(cols))) @ root.T
        boot, post, k = {}, {}, 0
        for t in terms:
            m = int(t.mask.sum())
            b = np.zeros((N_BOOT, t.cand.p))
            b[:, t.mask] = t.active + draws[:, k:k + m]
            g = np.zeros((N_BOOT, t.cand.p))
            g[:, t.mask] = t.active + gauss[:, k:k + m]
            boot[t.cand.name], post[t.cand.name] = b, g
            k += m
        return boot, post


def _checked_units(t: Term) -> list[tuple[int | None, np.ndarray]]:
    """The parts of a term the physical check judges (and withdraws) one by one: (link or joint or None, mask).

    A mass error link by link, a per-joint effect joint by joint, any other effect whole.
    """
    c = t.cand
    groups = link_groups(c)
    if groups is not None:
        return [(k, t.mask & (groups == k)) for k in sorted({int(k) for k in groups[t.mask]})]
    if c.coef_joint is None:
        return [(None, t.mask.copy())]
    return [(j, t.mask & (c.coef_joint == j)) for j in sorted(t.joints())]


def _lag1(r: np.ndarray) -> np.ndarray:
    """Lag-1 autocorrelation per column of a residual [R, n] (consecutive rows), clipped to [0, 0.999]."""
    a, b = r[1:], r[:-1]
    den = np.sqrt(np.sum(a * a, axis=0) * np.sum(b * b, axis=0))
    rho = np.where(den > 0, np.sum(a * b, axis=0) / np.maximum(den, 1e-300), 0.0)
    return np.clip(rho, 0.0, 0.999)


def _ls_sse(X: np.ndarray, y: np.ndarray) -> float:
    """Residual sum of squares of the least-squares fit of y [R] on X [R, k]."""
    X = X.reshape(len(y), -1)
    coef = np.linalg.lstsq(X, y, rcond=None)[0]
    e = y - X @ coef
    return float(e @ e)


def _bsse(G: np.ndarray, h: np.ndarray, e: np.ndarray, theta: np.ndarray) -> np.ndarray:
    return e - 2 * h @ theta + np.einsum("i,bij,j->b", theta, G, theta)


def _parabola(vals: np.ndarray, sse: np.ndarray, i: int) -> tuple[float, float]:
    """Vertex (in log value) of the parabola through the grid minimum and its neighbours; relative std.

    sse is the weighted SSE (≈ chi²): the curvature a of sse ≈ min + a (log v - log v0)² gives std 1/sqrt(a).
    At a grid end the end value is kept and the std is reported as infinite (not bracketed).
    """
    x = np.log(np.asarray(vals, float))
    if i == 0 or i == len(x) - 1:
        return float(vals[i]), float("inf")
    x0, x1, x2 = x[i - 1], x[i], x[i + 1]
    y0, y1, y2 = sse[i - 1], sse[i], sse[i + 1]
    den = (x0 - x1) * (x0 - x2) * (x1 - x2)
    a = (x2 * (y1 - y0) + x1 * (y0 - y2) + x0 * (y2 - y1)) / den
    b = (x2 * x2 * (y0 - y1) + x1 * x1 * (y2 - y0) + x0 * x0 * (y1 - y2)) / den
    if a <= 0:
        return float(vals[i]), float("inf")
    xv = float(np.clip(-b / (2 * a), x0, x2))
    return float(np.exp(xv)), float(1.0 / np.sqrt(a))


def _score_row(s: Score) -> dict[str, Any]:
    return {"effect": s.name, "joints": [f"j{j + 1}" for j in s.joints], "explained": s.total_gain, "t": s.t,
            "holdout_explained": s.holdout_gain, "coefficients": s.p} | ({"part": s.part} if s.part else {})


def link_groups(cand: Candidate) -> np.ndarray | None:
    """Link index (0-based) of each coefficient of a cross-joint effect made of per-link parts, else None.

    A link's inertial change (mass_error's mass_jK, com_*_jK) acts on the torque of every joint proximal to the
    link through that link's regressor alone: the link is the unit a mass error is selected, checked and withdrawn
    by, as a joint is for an own-joint effect.
    """
    if cand.name not in LINK_GROUPED:
        return None
    return np.array([int(lab.rsplit("j", 1)[1]) - 1 for lab in cand.labels])


def identifiable(std: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """Coefficients whose posterior (bootstrap) std is below IDENTIFIABLE_FRACTION of their plausible scale."""
    return np.asarray(std) < IDENTIFIABLE_FRACTION * np.asarray(scales)
