import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from mavhealth.errors import ConfigError
from mavhealth.thrust import Fractions, ThrustCurve

CURVES = [
    ThrustCurve.linear(),
    ThrustCurve.ardupilot(),
    ThrustCurve.ardupilot(expo=0.3, spin_min=0.1, spin_max=0.9, pwm_min_us=1100, pwm_max_us=1900),
    ThrustCurve.px4(thr_mdl_fac=0.4),
    ThrustCurve.ardupilot(expo=-0.2),
    ThrustCurve.ardupilot(expo=1.0),
]


@pytest.mark.parametrize("curve", CURVES, ids=lambda c: f"{c.kind}-{c.expo}")
@given(frac=st.floats(0.0, 1.0))
def test_fraction_pwm_round_trip(curve, frac):
    pwm = curve.pwm_us(frac)
    assert curve.pwm_min_us <= pwm <= curve.pwm_max_us
    assert curve.fraction(pwm) == pytest.approx(frac, abs=1e-9)


@pytest.mark.parametrize("curve", CURVES, ids=lambda c: f"{c.kind}-{c.expo}")
def test_pwm_fraction_round_trip_inside_spin_range(curve):
    lo = curve.pwm_min_us + curve.spin_min * (curve.pwm_max_us - curve.pwm_min_us)
    hi = curve.pwm_min_us + curve.spin_max * (curve.pwm_max_us - curve.pwm_min_us)
    pwm = np.linspace(lo, hi, 101)
    np.testing.assert_allclose(curve.pwm_us(curve.fraction(pwm)), pwm, atol=1e-6)


def test_ardupilot_curve_values():
    c = ThrustCurve.ardupilot()  # e 0.65, spin 0.15..0.95, PWM 1000..2000
    assert c.fraction(1150) == 0.0  # bottom of the spin range
    assert c.fraction(1000) == 0.0  # below it: clipped
    assert c.fraction(1950) == pytest.approx(1.0)
    # a = 0.55 → y = 0.5 → 0.35·0.5 + 0.65·0.25
    assert c.fraction(1550) == pytest.approx(0.35 * 0.5 + 0.65 * 0.25)
    assert c.thrust_n(1550, 10.0) == pytest.approx(10.0 * (0.35 * 0.5 + 0.65 * 0.25))


def test_linear_is_the_paper_model():
    c = ThrustCurve.linear()
    assert c.fraction(1300) == pytest.approx(0.3)
    assert c.thrust_n(1300, 11.18) == pytest.approx(0.3 * 11.18)


def test_battery_compensation_scales_thrust():
    c = ThrustCurve.ardupilot(batt_volt_max=16.8, batt_volt_min=13.2)
    full = c.fraction(1600, batt_volts=16.8)
    sag = c.fraction(1600, batt_volts=14.8)
    v = 14.8 / 16.8
    assert sag == pytest.approx(full * (v * 0.35 + 0.65 * v * v))
    assert c.pwm_us(sag, batt_volts=14.8) == pytest.approx(1600)
    assert c.fraction(1600) == full  # no voltage known: no scaling


@pytest.mark.parametrize("kwargs, field", [
    ({"kind": "magic"}, "thrust.kind"),
    ({"pwm_min_us": 2000, "pwm_max_us": 1000}, "thrust.pwm_max_us"),
    ({"spin_min": 0.9, "spin_max": 0.5}, "thrust.spin_min/spin_max"),
    ({"expo": 1.5}, "thrust.expo"),
    ({"expo": float("nan")}, "thrust.expo"),
])
def test_bad_curves_name_the_field(kwargs, field):
    with pytest.raises(ConfigError) as err:
        ThrustCurve(**kwargs)
    assert err.value.field == field
    assert field in str(err.value)


@given(expo=st.floats(0.0, 1.0), spin_min=st.floats(0.0, 0.3), spin_span=st.floats(0.3, 0.7),
       pwm_min=st.floats(900.0, 1200.0), pwm_span=st.floats(500.0, 1100.0),
       batt=st.one_of(st.none(), st.floats(9.0, 17.0)),
       pwm=st.lists(st.one_of(st.floats(0.0, 2600.0), st.just(float("nan"))), min_size=1, max_size=16))
def test_one_frame_in_plain_floats_is_the_array_formula_exactly(expo, spin_min, spin_span, pwm_min, pwm_span,
                                                                 batt, pwm):
    """An output frame (a 1-D array of up to 16 PWMs) takes the plain-float path of ``fraction``; any
    other shape the array formula. Both must give the same values bit for bit, NaN and the clip to the
    spin range included, with and without battery compensation."""
    curve = ThrustCurve(pwm_min_us=pwm_min, pwm_max_us=pwm_min + pwm_span, spin_min=spin_min,
                        spin_max=spin_min + spin_span, expo=expo, batt_volt_max=16.8, batt_volt_min=13.2)
    frame = np.array(pwm)
    fast = curve.fraction(frame, batt)
    reference = curve.fraction(frame[None, :], batt)[0]  # 2-D: the array formula
    np.testing.assert_array_equal(fast, reference)
    assert fast.shape == frame.shape
    np.testing.assert_array_equal(np.array(Fractions(curve).of(list(pwm), batt)), reference)
