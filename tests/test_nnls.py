"""The filters' own NNLS and triangular solve agree with scipy's."""

import numpy as np
import pytest
from scipy.linalg import solve_triangular
from scipy.optimize import nnls as scipy_nnls

from mavhealth.filters.nnls import forward_substitution, nnls


@pytest.mark.parametrize("seed", range(300))
def test_nnls_matches_scipy_on_gram_problems_like_the_filters(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 9))
    g = rng.standard_normal((12, n)) * 10.0 ** rng.uniform(-3, 3, n)
    gram = (g.T @ g) ** 2 * 10.0 ** rng.uniform(-7, -1)
    b = rng.standard_normal(n) * 10.0 ** rng.uniform(-3, 3)
    x, r = nnls(gram, b)
    want, r_want = scipy_nnls(gram, b)
    assert (x >= 0).all()
    # the same optimum: the residuals agree; where the problem is well conditioned, so do the solutions
    assert r == pytest.approx(r_want, rel=1e-7, abs=1e-12 * np.abs(b).max())
    if np.linalg.cond(gram) < 1e8:
        assert x == pytest.approx(want, rel=1e-6, abs=1e-9 * max(np.abs(want).max(), 1e-300))


def test_nnls_of_a_problem_with_a_negative_unconstrained_solution():
    a = np.array([[1.0, 0.0], [0.0, 1.0]])
    x, r = nnls(a, np.array([2.0, -3.0]))
    assert x.tolist() == [2.0, 0.0] and r == pytest.approx(3.0)


@pytest.mark.parametrize("seed", range(20))
def test_forward_substitution_solves_a_lower_triangular_system(seed):
    rng = np.random.default_rng(seed)
    m = int(rng.integers(1, 13))
    low = np.tril(rng.standard_normal((m, m))) + np.eye(m) * (1.0 + m)
    rhs = rng.standard_normal((m, 4))
    assert forward_substitution(low, rhs) == pytest.approx(solve_triangular(low, rhs, lower=True), rel=1e-12,
                                                           abs=1e-12)
