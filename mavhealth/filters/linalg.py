"""Small dense linear algebra for the filters, with failures reported, never hidden.

The filters factorise 4×4 to 16×16 matrices every step, where the argument checking of
``scipy.linalg.cho_factor`` / ``cho_solve`` costs more than the factorisation itself. These helpers call
the same LAPACK routines (``potrf``, ``potrs``, ``trtrs``) through ``scipy.linalg.lapack`` directly,
and turn a failed factorisation into :class:`~mavhealth.errors.FilterDivergence` instead of adding
jitter.

``scipy.linalg`` is imported at the first call, not with this module: importing it costs ~0.35 s, and a
filter running the compiled core (:mod:`mavhealth.filters.compiled`) never needs it on its hot path.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import FilterDivergence

_potrf = _potrs = _trtrs = None  # LAPACK's dpotrf, dpotrs, dtrtrs, bound by _load_lapack


def _load_lapack() -> None:
    global _potrf, _potrs, _trtrs
    from scipy.linalg import lapack

    _potrf, _potrs, _trtrs = lapack.dpotrf, lapack.dpotrs, lapack.dtrtrs


def chol_lower(a: np.ndarray, what: str) -> np.ndarray:
    """Lower Cholesky factor L (a = L Lᵀ); FilterDivergence naming ``what`` if a is not SPD."""
    if _potrf is None:
        _load_lapack()
    c, info = _potrf(a, lower=1, clean=1, overwrite_a=0)
    # potrf passes NaN through with info = 0; any NaN in the lower triangle reaches the last pivot
    if info != 0 or not math.isfinite(c[-1, -1]):
        if not np.all(np.isfinite(a)):
            raise FilterDivergence(f"{what} is not finite")
        raise FilterDivergence(f"{what} is not positive definite (Cholesky failed at column {info})")
    return c


def chol_solve(c: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve a·x = b given the lower factor ``c`` of a."""
    if _potrs is None:
        _load_lapack()
    x, info = _potrs(c, b, lower=1)
    if info != 0:  # only on a bad argument, which is a programming error
        raise ValueError(f"potrs failed: info={info}")
    return x


def tri_solve_lower(c: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve L·x = b for lower-triangular L."""
    if _trtrs is None:
        _load_lapack()
    x, info = _trtrs(c, b, lower=1)
    if info != 0:
        raise FilterDivergence(f"triangular factor is singular (info={info})")
    return x


def symmetrise(a: np.ndarray) -> np.ndarray:
    return 0.5 * (a + a.T)
