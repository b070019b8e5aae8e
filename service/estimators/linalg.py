"""Small dense linear algebra on the per-sample hot path: numpy's LAPACK gufuncs without their Python checks."""

from __future__ import annotations

from typing import Any

import numpy as np

try:  # the gufunc np.linalg.svd(full_matrices=True) runs, without its ~5 µs of Python checks per call
    from numpy.linalg import _umath_linalg as _umath_linalg

    _SVD_FULL: Any = _umath_linalg.svd_f
except (ImportError, AttributeError):  # pragma: no cover - another numpy layout: the public function
    _SVD_FULL = None


def _svd_nonconvergence(err: Any, flag: Any) -> None:
    raise np.linalg.LinAlgError("SVD did not converge")


def svd_full(J: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """np.linalg.svd(J, full_matrices=True) for a float64 stack J [N, m, n]: the same LAPACK gufunc, same numbers.

    Raises numpy's LinAlgError when LAPACK does not converge (a non-finite J), as np.linalg.svd does.
    """
    if _SVD_FULL is None or J.dtype != np.float64 or J.ndim < 2:  # pragma: no cover - fallback
        return np.linalg.svd(J, full_matrices=True)
    with np.errstate(call=_svd_nonconvergence, invalid="call", over="ignore", divide="ignore", under="ignore"):
        return _SVD_FULL(J, signature="d->ddd")


def svd_full_pair(A: np.ndarray, B: np.ndarray,
                  ) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(svd_full(A), svd_full(B)) under one floating-point error state (the same gufunc calls, same numbers)."""
    if _SVD_FULL is None or A.dtype != np.float64 or B.dtype != np.float64:  # pragma: no cover - fallback
        return svd_full(A), svd_full(B)
    with np.errstate(call=_svd_nonconvergence, invalid="call", over="ignore", divide="ignore", under="ignore"):
        return _SVD_FULL(A, signature="d->ddd"), _SVD_FULL(B, signature="d->ddd")
