"""The per-step path in plain floats gives what its numpy formulas give, bit for bit: the state reported
on the ground, a frame's motor PWM, the motor lag stepped on a list."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from mavhealth.ingest.align import Aligner
from mavhealth.ingest.records import ServoOutput
from mavhealth.model import MAVLINK12
from mavhealth.monitor import landed_state, mean_of
from mavhealth.plain import float_list
from mavhealth.thrust import MotorLag

_value = st.floats(-1e4, 1e4, allow_nan=False)
_angle = st.floats(-math.pi, math.pi, allow_nan=False)


_three = {"min_size": 3, "max_size": 3}


@given(pos=st.lists(_value, **_three), att=st.lists(_angle, **_three), vel=st.lists(_value, **_three),
       rates=st.lists(st.floats(-50, 50), **_three), mask=st.lists(st.booleans(), min_size=12, max_size=12))
def test_the_state_reported_on_the_ground_is_state_from_the_measured_outputs(pos, att, vel, rates, mask):
    y = np.array(pos + att + vel + rates, dtype=float)
    y[~np.array(mask)] = np.nan  # not measured: NaN, as the aligner leaves it
    got = landed_state(y.tolist(), mask)
    want = MAVLINK12.state_from(np.where(mask, y, 0.0))
    assert isinstance(got, tuple) and all(type(v) is float for v in got)
    np.testing.assert_array_equal(np.array(got), want)


def test_a_non_finite_measured_output_on_the_ground_gives_what_numpy_gives():
    y = [0.0] * 12
    y[4] = math.inf  # θ: math.tan(inf) raises, numpy gives NaN
    with np.errstate(invalid="ignore"):
        want = MAVLINK12.state_from(np.array(y))
        got = landed_state(y, [True] * 12)
    np.testing.assert_array_equal(np.array(got), want)


def test_a_frames_motor_pwm_list_is_the_arrays_values_and_the_same_list_for_the_same_record():
    al = Aligner([3, 2, 1, 0])
    s = ServoOutput(1_000, (1100, 1200, 1300, 1400, 0, 0, 0, 0))
    pwm = al.motor_pwm_list(s)
    assert pwm == [1400.0, 1300.0, 1200.0, 1100.0] and all(type(v) is float for v in pwm)
    assert al.motor_pwm_list(s) is pwm
    assert al.motor_pwm(s).tolist() == pwm and al.motor_pwm(s) is al.motor_pwm(s)
    assert Aligner([0, 1, 2, 9]).motor_pwm_list(s) is None  # lacks a motor's channel
    assert Aligner([0, 1, 2, 9]).motor_pwm(s) is None
    assert Aligner([-1, 0, 1, 2]).motor_pwm_list(s) == [0.0, 1100.0, 1200.0, 1300.0]  # as indexing does


@given(tau=st.floats(0.0, 0.2), dts=st.lists(st.floats(0.001, 0.1), min_size=1, max_size=20),
       frames=st.lists(st.lists(st.floats(0.0, 1.0), min_size=4, max_size=4), min_size=20, max_size=20))
def test_the_motor_lag_on_a_frame_list_is_the_lag_on_its_array(tau, dts, frames):
    a, b = MotorLag(tau, frames[0]), MotorLag(tau, np.array(frames[0]))
    for dt, f in zip(dts, frames, strict=False):
        np.testing.assert_array_equal(a.advance(list(f), dt), b.advance(np.array(f), dt))
    np.testing.assert_array_equal(a.state, b.state)


def test_plain_helpers():
    assert float_list(np.array([1, 2])) == [1.0, 2.0] and all(type(v) is float for v in float_list((1, True)))
    assert mean_of([0.1, 0.2, 0.3]) == float(np.array([0.1, 0.2, 0.3]).sum()) / 3
    eight = [0.1 * i for i in range(1, 9)]
    assert mean_of(eight) == float(np.array(eight).sum()) / 8  # numpy's pairwise sum from 8 on
