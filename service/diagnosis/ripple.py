"""Gear ripple: a drive torque periodic in the joint angle, tau_k += A_k sin(z_k q_k + phi_k), as a candidate.

A gear train does not transmit torque uniformly over a turn: tooth meshing, the flexspline and wave generator of a
harmonic drive and the eccentricity of the output bearing add a torque periodic in the angle, z cycles per joint
revolution. Joint-side ripple has a few cycles per joint turn (RIPPLE_JOINT_CYCLES); motor-side ripple (the wave
generator's two flexings per motor turn, motor cogging) has the gear ratio times one or two (RIPPLE_MOTOR_MULTIPLES)
cycles per joint turn: with the gear ratio the robot's description states (`sensing.gear_ratio`), else with each
standard strain-wave gear ratio (HD_CATALOGUE_RATIOS; the fitted period then names the ratio).
The plausible scale of each coefficient is RIPPLE_SCALE of the joint's effort limit, the order of the ripple commonly
quoted for harmonic drives (0.5-3 % of the rated torque; no datasheet value of the robot is read): it sets the weak
prior and the bound of 10 scales beyond which a fit is not physical (`plausible`).

Columns, per joint k and cycles z (on a grid, one z per joint): sin(z q_k), cos(z q_k) in N·m (the joint's channel
unit after the sensing factor), coefficients (a_k, b_k) with a sin + b cos = A sin(z q + phi), A = hypot(a, b)
(N·m), phi = atan2(b, a) (rad).

Which periods are offered, per joint (a pair (k, z) that fails gets zero columns and never wins):

- the travel resolves the period: a sinusoid over a small part of a period is nearly a straight line in q_k, as a
  spring's torque is. At least MIN_PERIODIC of the columns' energy must lie outside the span of the polynomials of
  degree SMOOTH_DEGREE in q_k over the joint's recorded travel;
- the sample rate resolves it: the ripple frequency z |qd_k| / 2 pi stays below half the Nyquist frequency on
  RATE_QUANTILE of the moving rows (closer to Nyquist a sensor's anti-alias filter attenuates it, above it the
  samples alias);
- the recording shows it: the nominal residual of joint k, once the smooth torques that are not a ripple are
  removed (`nuisance`: a straight line in q_k — a spring, tau = -k (q - q0), or an offset; a cubic in the nominal
  torque tau_k — a sensor's gain, saturation or nonlinearity; sign(qd_k) and qd_k — friction), holds a component at
  that period: F statistic of (sin, cos) >= SCREEN_F, and the period accounts for at least MIN_SHARE of what
  remains. A sinusoid of few periods bends to any smooth curve; what is left after those curves is what only a
  ripple explains. The forward selection then weighs the offered periods against every other candidate.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from service.diagnosis.candidates import Candidate, Context, Pool

#: Joint-side cycles per joint revolution offered.
RIPPLE_JOINT_CYCLES = (1, 2, 3, 4, 5, 6, 7, 8)
#: Motor-side cycles per motor revolution (times the gear ratio: cycles per joint revolution).
RIPPLE_MOTOR_MULTIPLES = (1, 2)
#: Standard strain-wave (harmonic drive) gear ratios, tried where a joint's ratio is not stated: the ratio options
#: 30, 50, 80, 100, 120, 160 of Harmonic Drive Systems' cup-type gear units (CSF/CSG), the drives of most
#: torque-sensing arms.
HD_CATALOGUE_RATIOS = (30.0, 50.0, 80.0, 100.0, 120.0, 160.0)
#: Plausible size of each coefficient: this fraction of the joint's effort limit (0.5-3 % of rated is typical).
RIPPLE_SCALE = 0.01
#: Degree of the polynomial in q_k whose span counts as "smooth over the travel".
SMOOTH_DEGREE = 1
#: Least share of a column's energy outside the smooth span for the period to count as resolved.
MIN_PERIODIC = 0.05
#: Least F statistic (2 and R - 2 - nuisance columns degrees of freedom) of the period in the detrended residual.
SCREEN_F = 30.0
#: Least share of the detrended residual of the joint the period must explain (a ripple dominates what is left).
MIN_SHARE = 0.5
#: Share of the moving rows on which the ripple frequency must stay below half the Nyquist frequency.
RATE_QUANTILE = 0.95
#: Joint speed (rad/s) below which a row counts as at rest for the rate check.
MOVING_RAD_S = 1e-3


def cycle_grid(gear_ratio: np.ndarray | None, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Cycles per joint revolution [n, G] (the same G for every joint) and which of them are real [n, G].

    Motor side: a stated gear ratio above the joint-side grid gives ratio x RIPPLE_MOTOR_MULTIPLES; a joint whose
    ratio is not stated (no ratios, or a value that is not a finite ratio above 1) gets every catalogue ratio x the
    multiples. A stated ratio inside the joint-side grid would duplicate a joint-side period: none is added; the
    rows are padded with placeholder values above the grid that are never offered.
    """
    joint_side = np.asarray(RIPPLE_JOINT_CYCLES, float)
    mult = np.asarray(RIPPLE_MOTOR_MULTIPLES, float)
    catalogue = np.unique(np.outer(np.asarray(HD_CATALOGUE_RATIOS, float), mult))  # sorted, 100 = 100 x 1 = 50 x 2
    stated = np.full(n, np.nan)
    if gear_ratio is not None and len(gear_ratio) == n:
        stated = np.abs(np.asarray(gear_ratio, float))
    rows: list[np.ndarray] = []
    for k in range(n):
        g = stated[k]
        if not np.isfinite(g) or g <= 1.0:
            rows.append(catalogue)
        elif g > joint_side.max():
            rows.append(g * mult)
        else:
            rows.append(np.empty(0))
    width = max(len(r) for r in rows)
    # placeholders continue each row upwards: the grid stays ascending per joint (its refinement needs it)
    motor = (np.stack([np.concatenate([r, (r[-1] if len(r) else joint_side.max()) + np.arange(1, width - len(r) + 1)])
                       for r in rows]) if width else np.empty((n, 0)))
    real_motor = np.stack([np.arange(width) < len(r) for r in rows]) if width else np.empty((n, 0), bool)
    grid = np.concatenate([np.tile(joint_side, (n, 1)), motor], axis=1)
    real = np.concatenate([np.ones((n, len(joint_side)), bool), real_motor], axis=1)
    return grid, real


def smooth_basis(q: np.ndarray) -> np.ndarray:
    """Orthonormal basis [R, SMOOTH_DEGREE + 1] of the polynomials of degree <= SMOOTH_DEGREE in q over its travel."""
    lo, hi = float(np.min(q)), float(np.max(q))
    x = (2.0 * q - (lo + hi)) / max(hi - lo, 1e-12)
    V = np.polynomial.legendre.legvander(x, SMOOTH_DEGREE)
    Q, _ = np.linalg.qr(V)
    return Q


def periodic_part(values: np.ndarray, basis: np.ndarray) -> np.ndarray:
    """values [R, m] with their projection on the smooth basis removed."""
    return values - basis @ (basis.T @ values)


def nuisance(q: np.ndarray, tau: np.ndarray, qd: np.ndarray) -> np.ndarray:
    """Orthonormal basis [R, m] of the smooth torques that are not a ripple, at one joint.

    Polynomials of degree SMOOTH_DEGREE in q (rad) over its travel, a cubic in the nominal torque tau (N·m),
    tanh(qd / V_SMOOTH) and qd (rad/s). Columns that vanish (a joint at rest, a torque that never changes) drop out.
    """
    from service.sim.effects.friction import V_SMOOTH

    cols = [smooth_basis(q)]
    if np.ptp(tau) > 0:
        t = (tau - np.mean(tau)) / np.std(tau)
        cols.append(np.stack([t, t**2, t**3], axis=1))
    if np.ptp(qd) > 0:
        cols.append(np.stack([np.tanh(qd / V_SMOOTH), qd / max(float(np.std(qd)), 1e-12)], axis=1))
    V = np.concatenate(cols, axis=1)
    U, sv, _ = np.linalg.svd(V, full_matrices=False)
    return U[:, sv > 1e-9 * sv[0]]


def screen(residual: np.ndarray, sc: np.ndarray, basis: np.ndarray) -> tuple[float, float]:
    """(F statistic, share of the residual explained) of the columns sc [R, 2] in the residual [R].

    Both with their projection on `basis` removed.
    """
    r = periodic_part(residual[:, None], basis)[:, 0]
    X = periodic_part(sc, basis)
    if not np.any(X) or not np.any(r):
        return 0.0, 0.0
    beta = np.linalg.lstsq(X, r, rcond=None)[0]
    fit = X @ beta
    dof = max(len(r) - basis.shape[1] - X.shape[1], 1)
    ess = float(np.sum(fit**2))
    rss = float(np.sum((r - fit) ** 2))
    return ess / X.shape[1] / max(rss / dof, 1e-300), ess / max(float(np.sum(r**2)), 1e-300)


def rate_ok(z: float, qd: np.ndarray, rate_hz: float) -> bool:
    """Whether z |qd| / 2 pi (Hz) stays below half the Nyquist frequency on RATE_QUANTILE of the moving rows."""
    speed = np.abs(qd[np.abs(qd) > MOVING_RAD_S])
    if len(speed) == 0 or rate_hz <= 0:
        return False
    f = z * float(np.quantile(speed, RATE_QUANTILE)) / (2.0 * np.pi)
    return f <= 0.25 * rate_hz


def sample_rate(t: np.ndarray) -> float:
    dt = np.diff(np.asarray(t, float))
    dt = dt[dt > 0]
    return float(1.0 / np.median(dt)) if len(dt) else 0.0


def _snap(values: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """The grid value of each joint nearest (in log) to `values` [n].

    The selection refines grid values between points; cycles per revolution are discrete.
    """
    v = np.asarray(values, float).reshape(-1)
    logs = np.log(grid)
    return np.array([grid[k, int(np.argmin(np.abs(logs[k] - np.log(max(v[k], 1e-12)))))] for k in range(len(v))])


def ripple_params(coef: np.ndarray, cycles: np.ndarray) -> dict[str, float]:
    """amplitude_jK (N·m), cycles_per_rev_jK, phase_deg_jK (deg in [0, 360)) of the joints with a coefficient."""
    n = len(cycles)
    a, b = np.asarray(coef[:n], float), np.asarray(coef[n:], float)
    out: dict[str, float] = {}
    for k in range(n):
        if a[k] == 0.0 and b[k] == 0.0:
            continue
        out[f"amplitude_j{k + 1}"] = float(np.hypot(a[k], b[k]))
        out[f"cycles_per_rev_j{k + 1}"] = float(cycles[k])
        out[f"phase_deg_j{k + 1}"] = float(np.rad2deg(np.arctan2(b[k], a[k])) % 360.0)
    return out


def gear_ripple(ctx: Context, pool: Pool, eff: np.ndarray) -> Candidate | None:
    """The gear_ripple candidate (None when the recording is static: no travel, no ripple to tell)."""
    from service.diagnosis.candidates import Candidate

    prep = ctx.prep
    if prep.static:
        return None
    n = prep.dof
    grid, real = cycle_grid(prep.robot.sensing.gear_ratio, n)
    G = grid.shape[1]
    rate = sample_rate(prep.t)
    resolved = np.zeros((n, G), dtype=bool)
    ids_a = np.zeros((n, G), dtype=int)
    ids_b = np.zeros((n, G), dtype=int)
    prismatic = np.asarray(prep.robot.is_prismatic, bool)
    # The screen reads the nominal residual (torque units) of the fitting blocks only: the held-out part takes no part
    # in choosing what is offered.
    fit = ~np.asarray(prep.holdout, bool)[ctx.rows]
    residual = (ctx.tau_meas - ctx.tau)[fit]
    for k in range(n):
        qk = ctx.q[:, k]
        basis = smooth_basis(qk)
        smooth = nuisance(qk[fit], ctx.tau[fit, k], ctx.qd[fit, k])
        for gi in range(G):
            z = float(grid[k, gi])
            sc = np.stack([np.sin(z * qk), np.cos(z * qk)], axis=1)
            per = periodic_part(sc, basis)
            energy = np.sum(sc**2, axis=0)
            share = np.sum(per**2, axis=0) / np.maximum(energy, 1e-300)
            ok = (bool(real[k, gi]) and not prismatic[k] and bool(np.all(share >= MIN_PERIODIC))
                  and rate_ok(z, prep.qd[:, k], rate))
            if ok:
                f_stat, explained = screen(residual[:, k], sc[fit], smooth)
                ok = f_stat >= SCREEN_F and explained >= MIN_SHARE
            resolved[k, gi] = ok
            cols = sc if ok else np.zeros_like(sc)
            ids_a[k, gi] = pool.add_joint(k, cols[:, 0])
            ids_b[k, gi] = pool.add_joint(k, cols[:, 1])
    ctx.full_rows["ripple_resolved"] = resolved

    def columns(choice: Any) -> list[int]:
        ch = np.asarray(choice, int)
        return [int(ids_a[k, ch[k]]) for k in range(n)] + [int(ids_b[k, ch[k]]) for k in range(n)]

    factor = np.asarray(prep.factor, float)

    def direct(coef: np.ndarray, gridvals: Any) -> np.ndarray:
        z = _snap(gridvals, grid)
        a, b = coef[:n], coef[n:]
        ang = prep.q * z[None, :]
        return (a[None, :] * np.sin(ang) + b[None, :] * np.cos(ang)) / factor[None, :]

    def params(coef: np.ndarray, gridvals: Any) -> dict[str, float]:
        return ripple_params(coef, _snap(gridvals, grid))

    def spec(coef: np.ndarray, gridvals: Any) -> str:
        p = params(coef, gridvals)
        return "gear_ripple(" + ",".join(f"{k}={v:.4g}" for k, v in p.items()) + ")"

    offered = {f"j{k + 1}": [float(z) for z, ok in zip(grid[k], resolved[k], strict=True) if ok] for k in range(n)}
    notes = ["tau_k += A sin(z q_k + phi): z cycles per joint revolution on a discrete grid (joint side "
             f"{', '.join(str(c) for c in RIPPLE_JOINT_CYCLES)}"
             + ", motor side the gear ratio x " + "/".join(str(m) for m in RIPPLE_MOTOR_MULTIPLES)
             + " (the stated ratio, else each standard strain-wave ratio "
             + "/".join(f"{r:g}" for r in HD_CATALOGUE_RATIOS) + ")"
             + "). Periods offered (resolved by the travel and the sample rate, and present in the residual beside "
               "the smooth torques that are not a ripple), per joint: "
             + "; ".join(f"{j}: {', '.join(f'{z:g}' for z in zs) or 'none'}" for j, zs in offered.items())]
    labels = [f"a_j{k + 1}" for k in range(n)] + [f"b_j{k + 1}" for k in range(n)]
    return Candidate("gear_ripple", labels, np.concatenate([RIPPLE_SCALE * eff, RIPPLE_SCALE * eff]), columns,
                     lambda c, g: None, params, grid=("joint", grid), grid_label="", direct=direct, spec=spec,
                     notes=notes)


def period_alternatives(prep: Any, term: Any, residual: np.ndarray) -> dict[int, list[dict[str, float]]]:
    """Per joint (0-based) with a named ripple: the other offered periods that fit what it explains as well.

    What the ripple explains at joint k plus what remains, on the fitting blocks, is refitted with
    [sin(z q_k), cos(z q_k), 1] for the named z and for every other period of the joint's grid that the sample rate
    resolves, offered or not (the constant: over a short travel a ripple of one period looks like one of another
    plus an offset, which another effect may have taken). A period whose SSE is within DELTA_CHI2 (residual
    variance inflated for its lag-1 correlation) of the named one's, or whose excess over it is not significant
    block by block (`blocks`, below T_BLOCK), fits as well: the period is not resolved, and neither are the
    amplitude and the phase. Returns, per joint with such periods, each one's z and fitted amplitude (N·m).
    """
    from service.diagnosis.blocks import significance
    from service.diagnosis.shape import DELTA_CHI2, T_BLOCK, _lag1

    n = prep.dof
    grid, real = cycle_grid(prep.robot.sensing.gear_ratio, n)
    rows = prep.rows
    fit = ~np.asarray(prep.holdout, bool)[rows]
    rate = sample_rate(prep.t)
    theta = np.where(term.mask, term.theta, 0.0)
    named = _snap(term.gridvals, grid)
    pred = term.cand.direct(theta, term.gridvals)
    _, block_of = np.unique(np.asarray(prep.block)[rows][fit], return_inverse=True)
    factor = np.asarray(prep.factor, float)
    out: dict[int, list[dict[str, float]]] = {}
    for k in range(n):
        if theta[k] == 0.0 and theta[n + k] == 0.0:
            continue
        q = prep.q[rows, k][fit]
        y = (residual[rows, k] + pred[rows, k])[fit]

        def refit(z: float, q: np.ndarray = q, y: np.ndarray = y, k: int = k) -> tuple[np.ndarray, float]:
            """(residual, amplitude N·m) of y fitted by a sin(z q) + b cos(z q) + c."""
            X = np.stack([np.sin(z * q), np.cos(z * q), np.ones_like(q)], axis=1) / factor[k]
            c = np.linalg.lstsq(X, y, rcond=None)[0]
            return y - X @ c, float(np.hypot(c[0], c[1]))

        e0, _ = refit(float(named[k]))
        sse0, blocks0 = float(e0 @ e0), np.bincount(block_of, weights=e0 * e0)
        rho = _lag1(e0)
        var = sse0 / max(len(y) - 3, 1) * (1.0 + rho) / max(1.0 - rho, 1e-3)
        alts = []
        for z in grid[k][real[k]]:
            if z == named[k]:
                continue
            if not rate_ok(float(z), prep.qd[:, k], rate):
                continue
            e, amp = refit(float(z))
            if (float(e @ e) <= sse0 + DELTA_CHI2 * var
                    or significance(np.bincount(block_of, weights=e * e) - blocks0) < T_BLOCK):
                alts.append({"cycles_per_rev": float(z), "amplitude": amp})
        if alts:
            out[k] = alts
    return out
