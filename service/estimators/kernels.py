"""Compiled per-sample arithmetic of the estimators (numba), with the numpy code it replaces kept as the reference.

What runs here is the small dense arithmetic after each sample's LAPACK SVD: a dozen numpy calls on 6-vectors
cost ~1 µs each in call overhead, one compiled loop over the same formula costs ~1 µs in all. The SVDs themselves
stay numpy's (the same LAPACK call, so the same singular values and vectors, signs included).

- `jacobian_rows`: the SVD-basis solve of J^T F = tau_ext of `jacobian.JacobianSolver` (F, the gains and the
  calibrated half-widths), row by row: one formula for every batch size, so a sample answers the same numbers alone
  or in a batch.
- `contact_one`: `contact.ContactSolver`'s one-sample solve from the SVD of its scaled J_c^T.
- `point_mass_rows`: seed 000 eq. 21, `gravity.PointMassTerms.torque` (the point-mass gravity model), per row.
- `envelope_row`: `envelope.InputEnvelope.check` of one feature row (mask and distance outside).

Compiled once per process when an estimator is built (`get`: numba's on-disk cache makes later starts cheap), never
on a sample. Without numba (not installed, or WRENCH_NUMBA=0), `get` returns None and the numpy code runs: the same
formulas, equal to rounding (tests/estimators/test_kernels.py).
"""

from __future__ import annotations

import math
import os
import tempfile
import threading
from typing import Any

import numpy as np

_lock = threading.Lock()
_compiled: Any = None  # None: not tried yet; False: unavailable


def get() -> Any:
    """The compiled kernels (a namespace with `jacobian_rows`, `contact_one`), or None where numba is unavailable.

    The first call compiles them (or loads them from numba's cache) and runs each once on a tiny problem, so that
    no sample ever pays for compilation.
    """
    global _compiled
    if _compiled is None:
        with _lock:
            if _compiled is None:
                _compiled = _build() if os.environ.get("WRENCH_NUMBA", "1") != "0" else False
    return _compiled or None


def _build() -> Any:
    try:
        import numba
    except ImportError:
        return False
    try:
        return _compile(numba, cache=True)
    except Exception:  # noqa: BLE001 - no writable cache beside the package or in the home directory
        pass
    config = numba.config
    if not getattr(config, "CACHE_DIR", ""):  # a read-only image: the temporary directory (the deployment's /tmp)
        setattr(config, "CACHE_DIR", os.path.join(tempfile.gettempdir(), "wrench-numba"))  # noqa: B010
        try:
            return _compile(numba, cache=True)
        except Exception:  # noqa: BLE001
            pass
    try:
        return _compile(numba, cache=False)  # in memory: a few seconds at every start
    except Exception:  # noqa: BLE001 - a numba that cannot compile these: the numpy reference serves
        return False


def _compile(numba: Any, cache: bool) -> _Kernels:
    # Explicit signatures: compiled here (or loaded from the cache), for arrays of any layout (views, transposes).
    f8_1, f8_2, f8_3 = numba.float64[:], numba.float64[:, :], numba.float64[:, :, :]
    jac = numba.void(f8_3, f8_2, f8_3, f8_2, numba.int64[:], numba.float64, numba.int64, f8_1, f8_1,
                     numba.boolean, numba.boolean, f8_2, f8_2, f8_2)
    con = numba.types.Tuple((numba.int64, numba.boolean, numba.boolean, numba.float64))(
        f8_2, f8_1, f8_2, f8_1, numba.float64, numba.float64, numba.float64, numba.boolean, f8_1, f8_1,
        numba.boolean[:])
    opts = {"cache": cache, "nogil": True, "fastmath": False, "boundscheck": False}
    pm = numba.void(numba.float64[:, :, :, :], f8_2, f8_2, f8_1, numba.boolean[:], f8_2)
    env = numba.float64(f8_1, numba.int64[:], f8_1, f8_1, f8_1, numba.boolean[:])
    ns = _Kernels(numba.njit(jac, **opts)(_jacobian_rows), numba.njit(con, **opts)(_contact_one),
                  numba.njit(pm, **opts)(_point_mass_rows), numba.njit(env, **opts)(_envelope_row))
    ns.warm()
    return ns


def writable(a: np.ndarray) -> np.ndarray:
    """`a`, or a copy where it is read-only (a broadcast view, a frozen constant).

    The kernels' signatures take writable arrays.
    """
    return a if a.flags.writeable else a.copy()


class _Kernels:
    __slots__ = ("jacobian_rows", "contact_one", "point_mass_rows", "envelope_row")

    def __init__(self, jacobian_rows: Any, contact_one: Any, point_mass_rows: Any, envelope_row: Any):
        self.jacobian_rows = jacobian_rows
        self.contact_one = contact_one
        self.point_mass_rows = point_mass_rows
        self.envelope_row = envelope_row

    def warm(self) -> None:
        """One call of each on a tiny problem (a failure here is a broken install, not a bad sample)."""
        U = np.eye(6)[None].copy()
        s = np.ones((1, 6))
        Vt = np.eye(7)[None].copy()
        tau = np.zeros((1, 7))
        flags = np.zeros(1, dtype=np.int64)
        F, sigma, gain = np.empty((1, 6)), np.empty((1, 6)), np.empty((1, 6))
        self.jacobian_rows(U, s, Vt, tau, flags, 0.0, 6, np.ones(6), np.ones(6), True, True, F, sigma, gain)
        self.jacobian_rows(U[:, :, :1].copy(), s[:, :1].copy(), Vt[:, :1, :1].copy(), tau[:, :1].copy(), flags,
                           0.0, 1, np.ones(6), np.ones(6), True, True, F, sigma, gain)
        P, Qt = np.eye(7), np.eye(6)
        self.contact_one(P, s[0], Qt, np.zeros(7), 1.0, 0.02, 0.0, True, np.empty(6), np.empty(6),
                         np.empty(6, dtype=np.bool_))
        frames = np.broadcast_to(np.eye(4), (1, 8, 4, 4)).copy()
        self.point_mass_rows(frames, np.zeros((1, 3)), np.zeros((7, 8)), np.zeros(7), np.zeros(7, dtype=np.bool_),
                             np.empty((1, 7)))
        self.envelope_row(np.zeros(4), np.arange(2), np.zeros(2), np.ones(2), np.ones(2), np.empty(2, dtype=np.bool_))


# --- the kernels (plain Python: numba compiles them; the numpy code they mirror is cited in each) ----------------
def _jacobian_rows(U: np.ndarray, s: np.ndarray, Vt: np.ndarray, tau_ext: np.ndarray, flags: np.ndarray,
                   damping2: float, k: int, scale: np.ndarray, rho_ref: np.ndarray, want_F: bool, want_sigma: bool,
                   F: np.ndarray, sigma: np.ndarray, gain: np.ndarray) -> None:  # pragma: no cover - compiled
    """`JacobianSolver._solve` / `_observe` after the SVD, per row r (writes F, sigma and gain [N, 6]).

    gain_i = s_i / (s_i² + lambda² [row flagged near-singular]) (0 where s_i = 0, and for i >= k);
    F = U diag(gain) V^T tau_ext (first k components); sigma_a = scale_a (0.5 + 0.5 rho_a / rho_ref_a) with
    rho_a = sqrt(sum_i U_ai² gain_i²).
    """
    N = U.shape[0]
    n = Vt.shape[1]
    for r in range(N):
        d2 = damping2 if flags[r] != 0 else 0.0
        for i in range(6):
            g = 0.0
            if i < k:
                si = s[r, i]
                if si > 0.0:
                    g = si / (si * si + d2)
            gain[r, i] = g
        for a in range(6):
            f = 0.0
            rho = 0.0
            for i in range(k):
                g = gain[r, i]
                u = U[r, a, i]
                if want_F:
                    p = 0.0
                    for j in range(n):
                        p += Vt[r, i, j] * tau_ext[r, j]
                    f += u * (g * p)
                rho += (u * u) * (g * g)
            if want_F:
                F[r, a] = f
            if want_sigma:
                sigma[r, a] = scale[a] * (0.5 + 0.5 * math.sqrt(rho) / rho_ref[a])


def _contact_one(P: np.ndarray, s: np.ndarray, Qt: np.ndarray, tau_ext: np.ndarray, length_m: float, weak_m: float,
                 damping2: float, want_values: bool, x: np.ndarray, noise: np.ndarray,
                 observable: np.ndarray) -> tuple[int, bool, bool, float]:  # pragma: no cover - compiled
    """`ContactSolver._from_svd`'s arithmetic for one sample, A = J_c^T = P diag(s) Q^T (s descending, m = 6 or 3).

    Writes x [m] (the components, NaN where unobservable; only computed when `want_values` or some component is
    unobservable), noise [m] (NaN where unobservable) and observable [m]. Returns (rank, any weak direction,
    every component observable, the weakest direction's gain; inf without any).
    """
    k = s.shape[0]
    m = Qt.shape[0]
    n = P.shape[0]
    tol = max(1e-9 * s[0], 1e-12) if k > 0 else 0.0
    rank = 0
    for i in range(k):
        if s[i] > tol:
            rank += 1
    gain = np.zeros(k)
    weak = False
    for i in range(rank):
        si = s[i]
        if si < weak_m:
            weak = True
            gain[i] = si / (si * si + damping2) if damping2 > 0.0 else 1.0 / si
        else:
            gain[i] = 1.0 / si
    full = True
    for a in range(m):
        leak = 0.0
        for i in range(rank, m):
            leak += Qt[i, a] * Qt[i, a]
        observable[a] = leak < 1e-9
        if not observable[a]:
            full = False
    for a in range(m):
        acc = 0.0
        for i in range(k):
            q = Qt[i, a]
            acc += (q * q) * (gain[i] * gain[i])
        noise[a] = math.sqrt(acc)
        if m == 6 and a >= 3:
            noise[a] *= length_m
    wrote = want_values or not full
    if wrote:
        proj = np.zeros(k)
        for i in range(k):
            p = 0.0
            for j in range(n):
                p += P[j, i] * tau_ext[j]
            proj[i] = gain[i] * p
        for a in range(m):
            acc = 0.0
            for i in range(k):
                acc += Qt[i, a] * proj[i]
            x[a] = acc * length_m if (m == 6 and a >= 3) else acc
    if not full:
        for a in range(m):
            if not observable[a]:
                x[a] = np.nan
                noise[a] = np.nan
    last = rank - 1 if rank > 0 else 0
    weakest_gain = 1.0 / s[last] if rank > 0 else np.inf
    return rank, weak, full, weakest_gain


def _point_mass_rows(frames: np.ndarray, gravity_base: np.ndarray, M: np.ndarray, W: np.ndarray,
                     prismatic: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    """`gravity.PointMassTerms.torque` per row r (writes out [N, n], N·m or N).

    lever_j = sum_m M[j, m] x_m over the points x = (o_1..o_n, flange) (frames[r, m, :3, 3]); revolute joint j:
    tau_j = -g · (z_j × lever_j); prismatic: -W_j g · z_j (z_j = frames[r, j, :3, 2]).
    """
    N = frames.shape[0]
    n = M.shape[0]
    npts = M.shape[1]
    for r in range(N):
        g0, g1, g2 = gravity_base[r, 0], gravity_base[r, 1], gravity_base[r, 2]
        for j in range(n):
            z0, z1, z2 = frames[r, j, 0, 2], frames[r, j, 1, 2], frames[r, j, 2, 2]
            if prismatic[j]:
                out[r, j] = -W[j] * (g0 * z0 + g1 * z1 + g2 * z2)
                continue
            l0 = 0.0
            l1 = 0.0
            l2 = 0.0
            for m in range(npts):
                w = M[j, m]
                if w != 0.0:
                    l0 += w * frames[r, m, 0, 3]
                    l1 += w * frames[r, m, 1, 3]
                    l2 += w * frames[r, m, 2, 3]
            c0 = z1 * l2 - z2 * l1
            c1 = z2 * l0 - z0 * l2
            c2 = z0 * l1 - z1 * l0
            out[r, j] = -(g0 * c0 + g1 * c1 + g2 * c2)


def _envelope_row(x: np.ndarray, cols: np.ndarray, lower: np.ndarray, upper: np.ndarray, inv_span: np.ndarray,
                  mask: np.ndarray) -> float:  # pragma: no cover - compiled
    """`InputEnvelope.check` of the channels x[cols] of one sample.

    Writes mask [C]; returns the distance outside (`InputEnvelope.distance`, in training spans), or -1.0 where no
    channel is outside.
    """
    out = False
    d = 0.0
    for c in range(cols.shape[0]):
        v = x[cols[c]]
        bad = v < lower[c] or v > upper[c]
        mask[c] = bad
        if bad:
            out = True
        below = (lower[c] - v) * inv_span[c]
        above = (v - upper[c]) * inv_span[c]
        d = max(d, max(below, above))
    return d if out else -1.0
