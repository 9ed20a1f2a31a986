"""The sliding-window median is numpy's median of the same window, to the bit."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavhealth.estimate.running import WindowMedian, median_of


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(0.0, 0.5), st.one_of(st.floats(-1e3, 1e3), st.just(math.nan))),
                min_size=1, max_size=200),
       st.floats(0.1, 5.0))
def test_the_window_median_is_numpys_median_of_the_window(steps, window_s):
    m = WindowMedian(window_s)
    t, kept = 0.0, []
    for dt, v in steps:
        t += dt
        kept = _push_and_check(m, kept, t, v, window_s)


def _push_and_check(m, kept: list, t: float, v: float, window_s: float) -> list:
    """Pushes (t, v) and checks the window against np.median of what it should hold; returns that."""
    m.push(t, v)
    kept = [(s, x) for s, x in kept + [(t, v)] if s >= t - window_s]
    want = float(np.median([x for _, x in kept]))
    got = m.median()
    assert (math.isnan(want) and math.isnan(got)) or got == want
    assert len(m) == len(kept)
    return kept


def test_an_empty_window_has_no_median():
    m = WindowMedian(1.0)
    assert math.isnan(m.median())
    m.push(0.0, 2.0)
    m.clear()
    assert math.isnan(m.median()) and len(m) == 0


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(-1e6, 1e6), min_size=1, max_size=300), st.integers(1, 50))
def test_the_count_median_is_numpys_median_of_the_last_values(values, maxlen):
    from mavhealth.estimate.running import CountMedian

    m = CountMedian(maxlen)
    for k, v in enumerate(values):
        m.append(v)
        assert m.median() == float(np.median(values[max(0, k + 1 - maxlen):k + 1]))
    assert len(m) == min(len(values), maxlen)


def test_median_of_is_numpys_median_without_numpy():
    """The robust filter's R adaptation takes its median in plain floats (numpy's first median of a
    process imports numpy.ma: ~20 ms of one step mid-flight); the value must be np.median's."""
    rng = np.random.default_rng(7)
    for n in range(1, 120):
        values = (rng.lognormal(0.0, 3.0, n) * rng.choice([-1.0, 1.0], n)).tolist()
        assert median_of(values) == float(np.median(values))
    assert math.isnan(median_of([1.0, math.nan, 2.0])) and math.isnan(median_of([]))


@pytest.mark.parametrize("seed", range(6))
def test_a_long_window_drops_old_values_in_bulk_and_keeps_the_median_and_the_values_since(seed):
    """Past a few hundred values the window drops the ones that left it in bulk: the median, the count
    and values_since stay those of the window (NaN, repeats and both zeros among the values)."""
    rng = np.random.default_rng(seed)
    pool = np.array([0.0, -0.0, 1.0])
    values = np.where(rng.random(2000) < 0.2, pool[rng.integers(0, 3, 2000)], rng.normal(0, 2, 2000))
    values[rng.random(2000) < 0.002] = math.nan  # rare: a NaN in the window makes its median NaN
    values = values.tolist()
    window_s = float(rng.uniform(0.2, 3.0))
    m = WindowMedian(window_s)
    kept: list[tuple[float, float]] = []
    for k, v in enumerate(values):
        kept = _push_and_check(m, kept, k * 0.02, v, window_s)
    since = kept[len(kept) // 2][0]
    assert str(m.values_since(since)) == str([x for s, x in kept if s >= since])


@given(st.lists(st.one_of(st.floats(-3.0, 3.0), st.just(0.0), st.just(-0.0), st.just(1.0)), max_size=60),
       st.one_of(st.floats(-3.0, 3.0), st.just(0.0), st.just(-0.0), st.just(1.0)))
def test_the_typed_bisect_is_the_standard_librarys(values, x):
    import bisect

    from mavhealth.estimate.running import bisect_left, insort_right

    a = sorted(values)
    assert bisect_left(a, x) == bisect.bisect_left(a, x)
    b, c = list(a), list(a)
    insort_right(b, x)
    bisect.insort_right(c, x)
    assert str(b) == str(c)  # the same place among equal values (-0.0 and 0.0 included)
