"""Upper quantiles of the χ² distribution, for the divergence gate of the robust ATSUKF.

``scipy.stats`` would give them (``chi2.isf``) but importing it costs ~0.9 s, twice the import budget of
a whole replay, for a handful of numbers per filter. The quantile is the root of Q(k/2, x/2) = p, with Q
the regularised upper incomplete gamma function (series below a + 1, Lentz's continued fraction above,
as in Numerical Recipes §6.2), found by Newton's method on log Q, which is concave for k ≥ 2 so that the
iteration converges monotonically after its first step. ``tests/test_compiled_core.py`` checks it
against scipy to 1e-12 (relative) for k = 1 … 300.
"""

from __future__ import annotations

import math
from functools import lru_cache

_TINY = 1e-300


def _log_upper_gamma(a: float, x: float) -> float:
    """log Q(a, x), the regularised upper incomplete gamma function, for a > 0, x > 0."""
    log_front = -x + a * math.log(x) - math.lgamma(a)
    if x < a + 1.0:  # the series of P(a, x) = 1 − Q converges fast here
        ap, term, total = a, 1.0 / a, 1.0 / a
        for _ in range(100000):
            ap += 1.0
            term *= x / ap
            total += term
            if abs(term) < abs(total) * 1e-17:
                break
        return math.log1p(-total * math.exp(log_front))
    b = x + 1.0 - a  # continued fraction of Q (modified Lentz)
    c = 1.0 / _TINY
    d = 1.0 / b
    h = d
    for i in range(1, 100000):
        an = -i * (i - a)
        b += 2.0
        d = an * d + b
        if abs(d) < _TINY:
            d = _TINY
        c = b + an / c
        if abs(c) < _TINY:
            c = _TINY
        d = 1.0 / d
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < 1e-16:
            break
    return log_front + math.log(h)


def _normal_isf(p: float) -> float:
    """z with P(N(0, 1) > z) = p, by bisection (only a starting point is needed of it)."""
    lo, hi = -40.0, 40.0
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if 0.5 * math.erfc(mid / math.sqrt(2.0)) > p:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


@lru_cache(maxsize=4096)
def chi2_isf(p: float, k: int) -> float:
    """x with P(χ²(k) > x) = p, i.e. ``scipy.stats.chi2.isf(p, k)`` (= ``chi2.ppf(1 − p, k)``)."""
    if not 0.0 < p < 1.0 or k <= 0:
        raise ValueError(f"chi2_isf: need 0 < p < 1 and k > 0, got p={p!r}, k={k!r}")
    a = 0.5 * k
    target = math.log(p)
    hw = 2.0 / (9.0 * k)  # Wilson–Hilferty start
    x = 0.5 * k * max(1.0 - hw + _normal_isf(p) * math.sqrt(hw), 0.05) ** 3
    lg = math.lgamma(a)
    for _ in range(200):
        lq = _log_upper_gamma(a, x)
        slope = -math.exp((a - 1.0) * math.log(x) - x - lg - lq)  # d log Q / dx
        new = x - (lq - target) / slope
        if not new > 0.0:
            new = 0.5 * x
        done = abs(new - x) <= 1e-15 * x
        x = new
        if done:
            break
    return 2.0 * x
