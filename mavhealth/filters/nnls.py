"""Non-negative least squares for the robust filter's covariance matching, without scipy.

``scipy.optimize`` costs ~0.7 s to import, and the robust ATSUKF needed it only at its first
divergence — a one-off pause in the middle of a live flight, and most of a short replay's time. The
problems here are tiny (one unknown per motor, at most eight), so the textbook active-set method of
Lawson & Hanson (Solving Least Squares Problems, 1974, ch. 23; the algorithm scipy's ``nnls``
implements) in numpy is as good and costs microseconds. ``tests/test_nnls.py`` compares it with scipy.
"""

from __future__ import annotations

import numpy as np


def nnls(a: np.ndarray, b: np.ndarray, max_iter: int | None = None) -> tuple[np.ndarray, float]:
    """``x ≥ 0`` minimising ‖a·x − b‖₂, and that residual norm (as ``scipy.optimize.nnls``)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    scale = np.linalg.norm(a, axis=0)
    scale[scale == 0] = 1.0
    x, _ = _lawson_hanson(a / scale, b, max_iter)  # unit columns: one tolerance fits every column
    x = x / scale
    return x, float(np.linalg.norm(a @ x - b))


def _lawson_hanson(a: np.ndarray, b: np.ndarray, max_iter: int | None) -> tuple[np.ndarray, float]:
    m, n = a.shape
    x = np.zeros(n)
    passive = np.zeros(n, dtype=bool)
    tol = 10.0 * np.finfo(float).eps * max(m, n) * max(float(np.linalg.norm(b)), 1e-300)
    max_iter = 3 * n if max_iter is None else max_iter
    w = a.T @ (b - a @ x)
    it = 0
    while not passive.all() and (w[~passive] > tol).any() and it < max_iter:
        j = int(np.argmax(np.where(passive, -np.inf, w)))
        passive[j] = True
        while True:
            it += 1
            s = np.zeros(n)
            s[passive] = np.linalg.lstsq(a[:, passive], b, rcond=None)[0]
            if (s[passive] > tol).all() or it >= max_iter:
                break
            neg = passive & (s <= tol)
            alpha = np.min(x[neg] / (x[neg] - s[neg]))
            x = x + alpha * (s - x)
            passive &= x > tol
            x[~passive] = 0.0
        x = np.where(passive, s, 0.0)
        w = a.T @ (b - a @ x)
    return x, float(np.linalg.norm(a @ x - b))


def forward_substitution(low: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Solve ``low · x = rhs`` for lower-triangular ``low`` (rows eliminated in order, as BLAS's trsm
    does): the robust filter's G = L_S⁻¹ H at a divergence, without importing scipy.linalg."""
    low = np.asarray(low, dtype=float)
    x = np.array(rhs, dtype=float)
    for k in range(low.shape[0]):
        x[k] /= low[k, k]
        x[k + 1:] -= np.multiply.outer(low[k + 1:, k], x[k])
    return x
