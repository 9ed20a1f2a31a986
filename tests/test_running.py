"""The sliding-window median is numpy's median of the same window, to the bit."""

import math

import numpy as np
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
        m.push(t, v)
        kept = [(s, x) for s, x in kept + [(t, v)] if s >= t - window_s]
        want = float(np.median([x for _, x in kept]))
        got = m.median()
        assert (math.isnan(want) and math.isnan(got)) or got == want
    assert len(m) == len(kept)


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
