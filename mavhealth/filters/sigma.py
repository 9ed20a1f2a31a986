"""Sigma points, their weights (paper eq. (43)–(44)) and the unscented transform.

Modelled on filterpy's ``MerweScaledSigmaPoints``: an object holding n, α, β, κ and the weights, which
draws 2n + 1 points from a mean and a lower Cholesky factor. The same factor is used by the filters for
the statistical Jacobians of eq. (41)–(42), which is only correct if it is the factor that drew the
points.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import ConfigError
from ..model import wrap_angle as wrap


@dataclass(frozen=True, eq=False)
class SigmaPoints:
    """Scaled symmetric sigma points.

    eq. (43): χ⁰ = x, χⁱ = x ± (√((n + λ) P))ᵢ; eq. (44): w₀ᵐ = λ/(n + λ),
    w₀ᶜ = λ/(n + λ) + (1 − α² + β), wᵢ = 1/(2(n + λ)); λ = α²(n + κ) − n.
    The paper's κ is 3 − n (pass ``kappa=None`` for that).
    """

    n: int
    alpha: float = 1.0
    beta: float = 2.0
    kappa: float | None = None
    lam: float = field(init=False)
    c: float = field(init=False)  # √(n + λ), the spread of the points in units of L's columns
    wm: np.ndarray = field(init=False, repr=False)
    wc: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not 1e-4 <= self.alpha <= 1.0:
            raise ConfigError("alpha", "1e-4 <= alpha <= 1 (paper, after eq. (44))", self.alpha)
        kappa = 3.0 - self.n if self.kappa is None else self.kappa
        lam = self.alpha**2 * (self.n + kappa) - self.n
        if self.n + lam <= 0:
            raise ConfigError("kappa", f"n + λ > 0 (n = {self.n})", kappa)
        wm = np.full(2 * self.n + 1, 0.5 / (self.n + lam))
        wc = wm.copy()
        wm[0] = lam / (self.n + lam)
        wc[0] = wm[0] + (1.0 - self.alpha**2 + self.beta)
        wm.setflags(write=False)
        wc.setflags(write=False)
        # point i = x + (c·[0; I; −I] Lᵀ)ᵢ: one product instead of three slice assignments
        unit = np.concatenate([np.zeros((1, self.n)), np.eye(self.n), -np.eye(self.n)])
        unit *= math.sqrt(self.n + lam)
        unit.setflags(write=False)
        object.__setattr__(self, "_unit", unit)
        object.__setattr__(self, "lam", lam)
        object.__setattr__(self, "c", math.sqrt(self.n + lam))
        object.__setattr__(self, "wm", wm)
        object.__setattr__(self, "wc", wc)

    @property
    def num_points(self) -> int:
        return 2 * self.n + 1

    def points(self, x: np.ndarray, chol: np.ndarray) -> np.ndarray:
        """(2n+1)×n points from mean x and lower factor L of P (P = L Lᵀ)."""
        out = self._unit @ chol.T
        out += x
        return out

    def mean(self, pts: np.ndarray, wrapped: slice | None = None) -> np.ndarray:
        """Weighted mean; see :meth:`transform`."""
        return self.transform(pts, wrapped)[0]

    def transform(self, pts: np.ndarray, wrapped: slice | None = None):
        """Mean and deviations of points.

        Points from a continuous function of the drawn points need no wrapping: their angles are
        continuous and the mean is wrapped by the caller when it stores it. ``wrapped`` names components
        that the function itself wrapped (they may jump by 2π between points); those are taken as
        wrapped offsets from the central point, so a spread across ±π averages correctly.
        """
        ref = pts[0]
        d0 = pts - ref
        if wrapped is not None:
            d0[:, wrapped] = wrap(d0[:, wrapped])
        off = self.wm @ d0
        d0 -= off
        return ref + off, d0

    def central_diff(self, dev: np.ndarray) -> np.ndarray:
        """Columns (χ'ⁱ − χ'ⁱ⁺ⁿ)/(2√(n+λ)), i = 1..n: eq. (41)–(42) before the (√P)⁻¹ factor."""
        n = self.n
        return (dev[1:n + 1] - dev[n + 1:]).T / (2.0 * self.c)


def unscented_transform(sp: SigmaPoints, pts: np.ndarray, wrapped: slice | None = None):
    """Mean, covariance and deviations of transformed points (no noise added); see
    :meth:`SigmaPoints.transform` for ``wrapped``."""
    m, dev = sp.transform(pts, wrapped)
    cov = (dev.T * sp.wc) @ dev
    return m, cov, dev
