"""The friction law's shape as a parameter: the sign transition and the Stribeck decay, fitted and marginalised.

The twin's friction laws use one shape, sign(qd) ≈ tanh(qd / V_SMOOTH) with V_SMOOTH = 1 mm/s (rad/s), and a
Gaussian Stribeck decay exp(-(|qd| / vs)²). A real drive's transition may be smoother or shaped otherwise, and then
levels fitted with the twin's shape are biased by more than their noise intervals say. Per joint with a named
friction law (coulomb, viscous, stribeck; moving recordings), the named laws are refitted at that joint by least
squares for every shape of the family

    s(qd) = tanh(qd / v), (2 / pi) arctan(qd / v), clip(qd / v, -1, 1), erf(qd / v) (the sign seen through
    Gaussian velocity noise) or tanh(qd / v) seen through Gaussian velocity noise of std 0.5 v or v ("tanh~0.5",
    "tanh~1": a logged velocity is noisy, the friction acts on the true one), v profiled (TRANSITIONS, then a fine
    grid about each shape's own optimum, `_search`),
    Stribeck decay exp(-(|qd| / vs)^d), d in (1, 2) (Tustin's exponential, Gaussian), vs profiled (a grid from a
    quarter to four times the selection's vs, then a fine grid: under another decay law the best vs moves, and a
    fixed vs would bias the levels),
    and as structures: a viscous term the selection did not name, a Stribeck dip beside a named Coulomb level
    (its vs profiled in the same way),

on the fitting part of the recording, the target being what the named friction laws explain there plus what is
left. Fits that need a negative level or dip are not physical and are left out. Shapes whose weighted SSE is
within DELTA_CHI2 (chi² with the residual's own variance, inflated for its lag-1 correlation) of the best, or that
are no worse than the best block by block (significance over the time blocks below T_BLOCK: where no shape of the
family is the truth's, the SSE differences grow with the recording's length though no stretch of motion prefers
one), are equally supported by the data: each parameter's 95 % interval becomes the union of its intervals under
those shapes (model-shape uncertainty beside the noise, from the fit's covariance and a block bootstrap), and where
the twin's own shape is not among them the reported value is the best shape's. The best shape, its Stribeck
velocity and the accepted transition widths are reported as fitted parameters.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.special import erf

from service.diagnosis.blocks import significance
from service.diagnosis.data import Prepared
from service.sim.effects.friction import V_SMOOTH

#: Sign-transition velocities tried (rad/s or m/s): from sharper than the twin's to a tenth of a typical speed.
TRANSITIONS = (2.5e-4, 5e-4, 1e-3, 2e-3, 5e-3, 1e-2, 2e-2, 5e-2, 1e-1, 2e-1)
SHAPES = ("tanh", "arctan", "ramp", "erf", "tanh~0.5", "tanh~1")
#: Gauss-Hermite nodes of the noise-smoothed tanh.
HERMITE_NODES = 10
#: Stribeck velocity multipliers of the coarse grid about the selection's vs (geometric, ratio 1.41, 1.0 on it).
VS_FACTORS = tuple(2.0 ** (k / 2) for k in range(-4, 5))
#: The fine grids about a family's coarse optimum (ratios of v and of vs), and how often the fine grid may move.
V_FINE = tuple(2.0 ** (k / 6) for k in range(-4, 5))
VS_FINE = tuple(2.0 ** (k / 12) for k in range(-4, 5))
FINE_MOVES = 3
#: Centre (rad/s or m/s) of the Stribeck-velocity grid of a dip tried beside a named Coulomb level.
DIP_VS = 0.05
DECAYS = (1.0, 2.0)
#: Shapes within this chi² of the best are kept (two standard errors on one shape parameter).
DELTA_CHI2 = 4.0
#: A shape is also accepted where its excess over the best is not significant block by block (`blocks`): below this.
T_BLOCK = 2.0
#: Block-bootstrap draws per accepted shape (`_block_bootstrap`).
BOOTSTRAP_DRAWS = 200
Z95 = 1.959964


def sign_shape(qd: np.ndarray, shape: str, v: float) -> np.ndarray:
    """The smoothed sign s(qd) of one shape family member (dimensionless, in [-1, 1])."""
    x = qd / v
    if shape == "tanh":
        return np.tanh(x)
    if shape == "arctan":
        return (2.0 / np.pi) * np.arctan(x)
    if shape == "erf":
        return erf(x)
    if shape.startswith("tanh~"):  # tanh(qd / v) seen through Gaussian velocity noise of std rho v
        rho = float(shape[5:])
        nodes, weights = np.polynomial.hermite.hermgauss(HERMITE_NODES)
        return sum(w * np.tanh(x + np.sqrt(2.0) * rho * z)
                   for z, w in zip(nodes, weights, strict=True)) / np.sqrt(np.pi)
    return np.clip(x, -1.0, 1.0)


@dataclass(frozen=True)
class Fit:
    shape: str
    v: float
    decay: float
    vs: float
    sse: float
    coef: dict[str, float]  # parameter key -> value (N·m, N·m·s/rad)
    se: dict[str, float]  # per unit residual std
    extra_viscous: bool = False  # a viscous term the selection did not name, added here
    dip: tuple[float, float] | None = None  # (decay, vs) of a Stribeck dip beside a named Coulomb level
    block_sse: np.ndarray | None = None  # [blocks] the SSE per time block of the fitting part


def _fit(X: np.ndarray, y: np.ndarray) -> tuple[float, np.ndarray, np.ndarray] | None:
    """Least squares by one thin SVD: (SSE, coefficients, their standard errors per unit residual std).

    None where the columns are dependent (a shape that makes two laws alike here).
    """
    U, sv, Vt = np.linalg.svd(X, full_matrices=False)
    if sv[-1] <= sv[0] * max(X.shape) * np.finfo(float).eps:
        return None
    uy = U.T @ y
    coef = Vt.T @ (uy / sv)
    sse = max(float(y @ y - uy @ uy), 0.0)
    return sse, coef, np.sqrt(((Vt / sv[:, None]) ** 2).sum(axis=0))


def _block_t(x: Fit, best: Fit) -> float:
    """Significance (`blocks`) of the per-block SSE excess of fit x over the best fit (inf where it cannot be told)."""
    if x.block_sse is None or best.block_sse is None:
        return float("inf")
    return significance(x.block_sse - best.block_sse) if len(x.block_sse) >= 4 else float("inf")


def _lag1(e: np.ndarray) -> float:
    a, b = e[1:], e[:-1]
    den = float(np.sqrt((a @ a) * (b @ b)))
    return float(np.clip((a @ b) / den, 0.0, 0.999)) if den > 0 else 0.0


def joint_shapes(prep: Prepared, terms: list[Any], residual: np.ndarray) -> dict[int, dict[str, Any]]:
    """Per joint (0-based) with a named friction law: the shape fits, the accepted set, the widened parameters."""
    if prep.static:
        return {}
    rows = prep.rows
    fit = ~prep.holdout[rows]
    qd_all = prep.qd[rows]
    by_name = {t.cand.name: t for t in terms}
    out: dict[int, dict[str, Any]] = {}
    for j in range(prep.dof):
        laws = {}
        for name in ("coulomb", "viscous", "stribeck"):
            t = by_name.get(name)
            if t is None or t.cand.coef_joint is None:
                continue
            on = t.mask & (t.cand.coef_joint == j)
            if on.any():
                laws[name] = t
        if not laws or set(laws) == {"viscous"}:
            continue
        f = float(prep.factor[j])
        qd = qd_all[:, j]
        s0 = np.tanh(qd / V_SMOOTH)
        # What the named laws explain at joint j now (channel unit), with the twin's shape.
        now = np.zeros(len(rows))
        vs0 = None
        for name, t in laws.items():
            lab = t.cand.labels
            if name == "coulomb":
                now += t.theta[lab.index(f"j{j + 1}")] * s0
            elif name == "viscous":
                now += t.theta[lab.index(f"j{j + 1}")] * qd
            else:
                vs0 = float(np.atleast_1d(t.gridvals)[j])
                fc, dfs = t.theta[lab.index(f"fc_j{j + 1}")], t.theta[lab.index(f"dfs_j{j + 1}")]
                now += (fc + dfs * np.exp(-((np.abs(qd) / vs0) ** 2))) * s0
        y = (residual[rows, j] + now / f)[fit]
        q = qd[fit]
        _, block_of = np.unique(prep.block[rows][fit], return_inverse=True)
        n_blocks = int(block_of.max()) + 1
        # Structure too: a viscous term not named may still be there beside a shape change (left out, the levels
        # absorb it).
        # And a Coulomb level may be the sliding level of a Stribeck curve whose dip the selection did not name.
        structures = [(False, False)] + ([(True, False)] if "viscous" not in laws else [])
        if "coulomb" in laws and "stribeck" not in laws:
            structures += [(visc, True) for visc, _ in list(structures)]

        def one(shape: str, v: float, d: float, vs: float, add_visc: bool, with_dip: bool,
                q: np.ndarray = q, y: np.ndarray = y, laws: dict[str, Any] = laws, j: int = j,
                f: float = f, block_of: np.ndarray = block_of, n_blocks: int = n_blocks) -> Fit | None:
            # Without a named Stribeck law, (d, vs) are the dip's; the fit's own decay and vs stay unset (2, 0).
            dip = (d, vs) if with_dip else None
            if "stribeck" not in laws:
                d, vs = 2.0, 0.0
            X, keys = _design(q, laws, j, f, shape, v, d, vs, add_visc, dip)
            solved = _fit(X, y)
            if solved is None:
                return None
            sse, coef, se_unit = solved
            e = y - X @ coef
            block_sse = np.bincount(block_of, weights=e * e, minlength=n_blocks)
            c = dict(zip(keys, coef.tolist(), strict=True))
            u = dict(zip(keys, se_unit.tolist(), strict=True))
            if "stribeck" in laws:  # report the breakaway level fs = fc + dfs and the Stribeck velocity
                c[f"stribeck.fs_j{j + 1}"] = c[f"stribeck.fc_j{j + 1}"] + c[f"stribeck.dfs_j{j + 1}"]
                u[f"stribeck.fs_j{j + 1}"] = float(np.hypot(u[f"stribeck.fc_j{j + 1}"], u[f"stribeck.dfs_j{j + 1}"]))
            return Fit(shape, v, d, vs, sse, c, u, add_visc, dip, block_sse)

        # Friction levels are not negative: a shape that needs a negative level or dip (fs < fc) is not physical.
        fits = [x for x in _search(one, vs0, structures)
                if all(v >= 0 for key, v in x.coef.items() if not key.startswith("stribeck.fs_"))]
        if not fits:
            continue
        best = min(fits, key=lambda x: x.sse)
        m = int(fit.sum())
        k = len(best.coef)
        sigma2 = best.sse / max(m - k, 1)
        s_best = sign_shape(q, best.shape, best.v)
        e_best = y - _predict(best, q, s_best, f)
        rho = _lag1(e_best)
        inflate = (1.0 + rho) / max(1.0 - rho, 1e-3)
        var = sigma2 * inflate
        # A fit with a structure term the selection did not name counts only where that term is itself
        # supported (it lowers the SSE by DELTA_CHI2 against the same shape without it): an extra column always
        # lowers the SSE a little, and would otherwise widen every interval by collinearity alone.
        # Compared with the same sign shape and decay law at its own best width and vs (the profile).
        plain: dict[tuple[str, float], float] = {}
        for x in fits:
            if not x.extra_viscous and x.dip is None:
                plain[(x.shape, x.decay)] = min(plain.get((x.shape, x.decay), np.inf), x.sse)
        eligible = [x for x in fits if (not x.extra_viscous and x.dip is None)
                    or plain.get((x.shape, x.decay), np.inf) - x.sse > DELTA_CHI2 * var]
        if not eligible:
            continue
        best = min(eligible, key=lambda x: x.sse)
        limit = best.sse + DELTA_CHI2 * var
        # Accepted: within DELTA_CHI2 of the best, or not worse than it block by block (its excess not significant
        # over the time blocks, below T_BLOCK). Where neither law is the truth's, the SSE difference between two
        # shapes grows with the recording's length although no stretch of motion prefers either.
        accepted = [x for x in eligible if x.sse <= limit or _block_t(x, best) < T_BLOCK]
        twin = [x for x in accepted if _is_twin(x, vs0)]
        scale = np.sqrt(sigma2 * inflate)
        # The block bootstrap of the best fit and of the fits at each parameter's extremes over the accepted set.
        ends = {id(best): best}
        for key in best.coef:
            having = [x for x in accepted if key in x.coef]
            ends |= {id(x): x for x in (min(having, key=lambda x: x.coef[key]), max(having, key=lambda x: x.coef[key]))}
        boot = {i: _block_bootstrap(_design(q, laws, j, f, x.shape, x.v, x.decay, x.vs, x.extra_viscous, x.dip), y,
                                    prep.block[rows][fit], prep.seed + j) for i, x in ends.items()}
        params: dict[str, dict[str, float]] = {}
        for key in best.coef:
            having = [x for x in accepted if key in x.coef]
            lo = min(min(x.coef[key] - Z95 * x.se[key] * scale, boot.get(id(x), {}).get(key, (np.inf, 0))[0])
                     for x in having)
            hi = max(max(x.coef[key] + Z95 * x.se[key] * scale, boot.get(id(x), {}).get(key, (0, -np.inf))[1])
                     for x in having)
            params[key] = {"lo": float(lo), "hi": float(hi), "best": float(best.coef[key])}
        if vs0 is not None:  # the Stribeck velocity of the best decay law: its profile's accepted range
            vss = [x.vs for x in accepted if x.decay == best.decay]
            params[f"stribeck.vs_j{j + 1}"] = {"lo": float(min(vss)), "hi": float(max(vss)), "best": float(best.vs)}
        widths = sorted({x.v for x in accepted})
        out[j] = {"joint": f"j{j + 1}", "best_shape": best.shape, "best_transition": best.v,
                  "best_decay": best.decay if vs0 is not None else None,
                  "best_vs": best.vs if vs0 is not None else None,
                  "accepted_shapes": sorted({x.shape for x in accepted}),
                  "accepted_transitions": [min(widths), max(widths)], "twin_shape_accepted": bool(twin),
                  "delta_chi2_twin": _twin_delta(fits, vs0, best, sigma2 * inflate), "params": params}
    return out


def _search(fit_at: Any, vs0: float | None, structures: list[tuple[bool, bool]]) -> list[Fit]:
    """Every fit tried at one joint: the coarse grid, then a fine grid about each family's own optimum.

    fit_at(shape, v, decay, vs, add_visc, with_dip) -> Fit or None; (decay, vs) are the named Stribeck law's or, for
    a dip beside a named Coulomb level, the dip's. The coarse grid is SHAPES x TRANSITIONS x (DECAYS x VS_FACTORS x
    vs0 where a Stribeck law or a dip is fitted; DIP_VS stands for vs0 beside a Coulomb level) x structures. A family
    (shape, decay, structure) then gets a fine grid about its best coarse point, V_FINE x v and VS_FINE x vs, moved
    while its best lies on the fine grid's edge (at most FINE_MOVES times): the truth's width or Stribeck velocity
    rarely sits on a coarse point, and the levels follow both. Every fit is returned, so that the accepted set
    (within DELTA_CHI2 of the best) spans the profile in v and vs and the levels' intervals follow it.
    """
    fits: list[Fit] = []
    for add_visc, with_dip in structures:
        profiled = vs0 is not None or with_dip
        centre = vs0 if vs0 is not None else DIP_VS
        decays = DECAYS if profiled else (2.0,)
        vss = [centre * k for k in VS_FACTORS] if profiled else [0.0]
        for shape in SHAPES:
            for d in decays:
                group: dict[tuple[float, float], Fit] = {}
                for v, vs in ((v, vs) for v in TRANSITIONS for vs in vss):
                    x = fit_at(shape, v, d, vs, add_visc, with_dip)
                    if x is not None:
                        group[(v, vs)] = x
                tried = set(group)
                for _ in range(FINE_MOVES):
                    if not group:
                        break
                    cv, cvs = min(group, key=lambda key: group[key].sse)
                    grid = [(cv * a, cvs * b) for a in V_FINE for b in (VS_FINE if profiled else (1.0,))]
                    for v, vs in grid:
                        if (v, vs) not in tried:
                            x = fit_at(shape, v, d, vs, add_visc, with_dip)
                            if x is not None:
                                group[(v, vs)] = x
                    tried.update(grid)
                    bv, bvs = min(group, key=lambda key: group[key].sse)
                    if bv not in (cv * V_FINE[0], cv * V_FINE[-1]) and (
                            not profiled or bvs not in (cvs * VS_FINE[0], cvs * VS_FINE[-1])):
                        break
                fits += group.values()
    return fits


def _design(q: np.ndarray, laws: dict[str, Any], j: int, f: float, shape: str, v: float, d: float, vs: float,
            add_visc: bool, dip: tuple[float, float] | None) -> tuple[np.ndarray, list[str]]:
    """Columns [m, k] (channel unit per N·m, N·m·s/rad) and parameter keys of the named laws under one shape."""
    s = sign_shape(q, shape, v)
    cols, keys = [], []
    if "coulomb" in laws:
        cols.append(s)
        keys.append(f"coulomb.j{j + 1}")
        if dip is not None:
            cols.append(s * np.exp(-((np.abs(q) / dip[1]) ** dip[0])))
            keys.append(f"dip.j{j + 1}")
    if "stribeck" in laws:
        cols += [s, s * np.exp(-((np.abs(q) / vs) ** d))]
        keys += [f"stribeck.fc_j{j + 1}", f"stribeck.dfs_j{j + 1}"]
    if "viscous" in laws or add_visc:
        cols.append(q)
        keys.append(f"viscous.j{j + 1}")
    return np.stack(cols, axis=1) / f, keys


def _block_bootstrap(design: tuple[np.ndarray, list[str]], y: np.ndarray, block: np.ndarray, seed: int,
                     n_boot: int = BOOTSTRAP_DRAWS) -> dict[str, tuple[float, float]]:
    """95 % percentile interval per parameter key of the shape's least-squares fit, time blocks resampled.

    What a shape leaves of a friction law it does not have (a hysteresis loop, a LuGre transient, a thermal
    drift of the level) is not noise: it changes from one stretch of motion to the next and biases the levels by
    more than the residual's variance says. Refitting on the fitting blocks drawn with replacement carries that
    block-to-block change into the interval.
    """
    X, keys = design
    ids, inv = np.unique(block, return_inverse=True)
    if len(ids) < 4:
        return {}
    k = X.shape[1]
    G = np.zeros((len(ids), k, k))
    h = np.zeros((len(ids), k))
    np.add.at(G, inv, X[:, :, None] * X[:, None, :])
    np.add.at(h, inv, X * y[:, None])
    rng = np.random.default_rng([seed, 17])
    counts = np.stack([np.bincount(rng.integers(0, len(ids), len(ids)), minlength=len(ids)) for _ in range(n_boot)])
    Gs = np.einsum("db,bij->dij", counts, G)
    hs = np.einsum("db,bi->di", counts, h)
    ok = np.linalg.cond(Gs) < 1e12
    if ok.sum() < n_boot // 2:
        return {}
    D = np.linalg.solve(Gs[ok], hs[ok][:, :, None])[:, :, 0]
    out = {key: (float(np.percentile(D[:, i], 2.5)), float(np.percentile(D[:, i], 97.5)))
           for i, key in enumerate(keys)}
    fc, dfs = (f"stribeck.fc_j{keys[0].rsplit('j', 1)[1]}", f"stribeck.dfs_j{keys[0].rsplit('j', 1)[1]}")
    if fc in keys and dfs in keys:  # the breakaway level fs = fc + dfs
        fs = D[:, keys.index(fc)] + D[:, keys.index(dfs)]
        out[fc.replace("fc_", "fs_")] = (float(np.percentile(fs, 2.5)), float(np.percentile(fs, 97.5)))
    return out


def _predict(fit: Fit, q: np.ndarray, s: np.ndarray, f: float) -> np.ndarray:
    out = np.zeros_like(q)
    for key, v in fit.coef.items():
        name, lab = key.split(".", 1)
        if name == "coulomb":
            out += v * s
        elif name == "viscous":
            out += v * q
        elif name == "dip":
            assert fit.dip is not None
            out += v * s * np.exp(-((np.abs(q) / fit.dip[1]) ** fit.dip[0]))
        elif lab.startswith("fc_"):
            out += v * s
        elif lab.startswith("dfs_"):
            out += v * s * np.exp(-((np.abs(q) / fit.vs) ** fit.decay))
    return out / f


def _is_twin(x: Fit, vs0: float | None) -> bool:
    """The twin's own shape: tanh(qd / V_SMOOTH), Gaussian decay at the fitted vs, the named laws only."""
    return (x.shape == "tanh" and x.v == V_SMOOTH and not x.extra_viscous and x.dip is None
            and (vs0 is None or (x.decay == 2.0 and x.vs == vs0)))


def _twin_delta(fits: list[Fit], vs0: float | None, best: Fit, var: float) -> float:
    own = [x for x in fits if _is_twin(x, vs0)]
    return float((own[0].sse - best.sse) / var) if own and var > 0 else float("nan")


def widen(named_effects: list[dict[str, Any]], shapes: dict[int, dict[str, Any]]) -> None:
    """Intervals of the named friction parameters include the shape uncertainty (`joint_shapes`), in place."""
    for e in named_effects:
        for p in e["params"]:
            key = f"{e['name']}.{p['key']}"
            for sh in shapes.values():
                w = sh["params"].get(key)
                if w is None:
                    continue
                lo, hi = w["lo"], w["hi"]
                if sh["twin_shape_accepted"] and np.all(np.isfinite(p["ci95"])):
                    lo, hi = min(lo, p["ci95"][0]), max(hi, p["ci95"][1])
                else:
                    p["value_twin_shape"] = p["value"]
                    p["value"] = w["best"]
                p["ci95"] = [float(lo), float(hi)]
                half = (hi - lo) / (2 * Z95)
                p["std"] = float(max(p["std"], half)) if np.isfinite(p["std"]) else float(half)
                p["identified"] = bool(p["identified"] and p["value"] != 0 and half / abs(p["value"]) <= 0.05)
                p["note"] = (f"95 % interval over the friction shapes the data cannot tell apart "
                             f"({', '.join(sh['accepted_shapes'])}, transition {sh['accepted_transitions'][0]:g}-"
                             f"{sh['accepted_transitions'][1]:g}); best {sh['best_shape']}(qd / "
                             f"{sh['best_transition']:g})" + (
                                 "" if sh["best_decay"] is None else
                                 f", Stribeck decay exp(-(|qd| / {sh['best_vs']:.3g})^{sh['best_decay']:g})"))
