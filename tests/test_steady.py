"""The steady-state health basis: window median, relative LOE, baselines, and the pipeline using it."""

import numpy as np
import pytest

from mavhealth.errors import ConfigError, InputError
from mavhealth.identity import VehicleIdentity
from mavhealth.pipeline import MonitorConfig
from mavhealth.steady import MIN_SIGMA, Baseline, SteadyWindow, relative_loe


def test_relative_loe_against_the_strongest_motor_and_a_baseline():
    assert np.allclose(relative_loe([0.0, 0.5]), [0.0, 0.5])
    assert np.allclose(relative_loe([-0.2, 0.4]), [0.0, 0.5])  # effectiveness 1.2 vs 0.6
    assert np.allclose(relative_loe([-0.2, 0.4], to_strongest=False), [0.0, 0.4])  # clipped at 0
    # a motor that was 10 % weaker on the healthy flight too is healthy now
    assert np.allclose(relative_loe([0.0, 0.1], base_loe=[0.0, 0.1]), [0.0, 0.0])
    rows = relative_loe(np.array([[0.0, 0.5], [0.5, 0.0]]))
    assert np.allclose(rows, [[0.0, 0.5], [0.5, 0.0]])  # row-wise on a stack of estimates


def test_the_window_reports_nothing_until_it_is_full_then_the_median():
    w = SteadyWindow(window_s=2.0)
    vals = [w.push(0.125 * k, [0.125 * k, 0.0]) for k in range(40)]  # times exact in binary
    assert all(v is None for v in vals[:16]) and vals[16] is not None
    assert np.allclose(vals[-1], [0.125 * np.median(np.arange(23, 40)), 0.0])  # the last 2 s, ends included
    w.reset()
    assert w.push(10.0, [0.3, 0.3]) is None


def test_a_baseline_sigma_is_the_rms_of_its_own_estimates_with_a_floor():
    rng = np.random.default_rng(0)
    w = np.column_stack([0.1 + 0.05 * rng.standard_normal(400), np.full(400, -0.05)])
    b = Baseline.from_windows(w, "healthy.bin")
    assert b.loe[0] == pytest.approx(0.1, abs=0.01) and b.loe[1] == pytest.approx(-0.05)
    # motor 1 wanders by 0.05 (in effectiveness relative to motor 2 about 0.05/1.05, half of it above
    # zero after clipping); motor 2 never wanders except when motor 1 is the stronger one
    assert 0.02 < b.sigma[0] < 0.05 and b.sigma[1] >= MIN_SIGMA
    with pytest.raises(InputError, match="at least 15 s"):
        Baseline.from_windows(w[:10], "short.bin", span_s=1.0)
    # a motor 0.25 below the strongest is no healthy flight's (mavhealth.steady.baseline_outlier)
    with pytest.raises(InputError, match="motor 1 stands out"):
        Baseline.from_windows(np.column_stack([w[:, 0], np.full(400, -0.2)]), "cut.bin")


def test_an_unknown_basis_is_refused():
    with pytest.raises(ConfigError, match="health_basis"):
        MonitorConfig(health_basis="slow")


def test_the_judgement_uses_the_fast_estimate_only_when_the_output_confirms_it_then_holds():
    from mavhealth.steady import steady_judgement

    fast, fast_std = np.array([0.9, 0.9, 0.1]), np.full(3, 0.05)
    top = np.array([True, False, True])
    hold = np.full(3, -np.inf)
    # window not full: nothing judged except motor 1 (high and at its top); motor 2 is high, not at top
    loe, std, hold, _ = steady_judgement(5.0, None, 0.1, fast, fast_std, top, hold, 0.5, 2.0, 10.0)
    assert loe[0] == 0.9 and std[0] == 0.05 and np.isnan(loe[1:]).all()
    assert hold[0] == 15.0 and np.isinf(hold[1:]).all()
    steady = np.array([0.05, 0.3, 0.0])
    # confirmation gone at 8 s: motor 1 held (NaN) while its window still predates the loss
    loe, std, hold, _ = steady_judgement(8.0, steady, 0.1, np.zeros(3), fast_std, top, hold, 0.5, 2.0, 10.0)
    assert np.isnan(loe[0]) and np.allclose(loe[1:], [0.3, 0.0]) and np.allclose(std[1:], 0.1)
    # once the window has covered it, the steady median decides
    loe, _, _, _ = steady_judgement(15.5, steady, 0.1, np.zeros(3), fast_std, top, hold, 0.5, 2.0, 10.0)
    assert np.allclose(loe, steady)


def test_a_baseline_survives_its_json_and_a_bad_one_is_refused_naming_the_field():
    b = Baseline((0.1, -0.2, 0.0, 0.05), (0.03, 0.02, 0.02, 0.04), 400, "healthy.bin", "from-log", 10.0,
                 VehicleIdentity(autopilot=3, profile="from-log", motors=4, frame=(("FRAME_CLASS", 1.0),)))
    assert Baseline.from_json(b.to_json(), "b.json") == b
    unknown = Baseline(b.loe, b.sigma, 400, "healthy.bin")  # made without an identity: read back as such
    assert Baseline.from_json(unknown.to_json(), "b.json") == unknown
    good = b.to_json()
    for field, value, words in (("mavhealth_baseline", 3, "written by"),
                                ("mavhealth_baseline", True, "1 or 2"),
                                ("loe", [0.1, float("nan")], "finite"), ("sigma", [0.1], "one per motor"),
                                ("sigma", [0.1, 0.0, 0.1, 0.1], "> 0"),
                                ("loe", [1.5, 0, 0, 0], "[-1, 1)"), ("window_s", "10", "seconds"),
                                ("windows", 0, "count"), ("vehicle", 3, "string"),
                                ("accepted_outlier", 1, "string"), ("identity", "quad", "an object")):
        with pytest.raises(InputError, match=field) as err:
            Baseline.from_json({**good, field: value}, "b.json")
        assert words in str(err.value) and "b.json" in str(err.value)
    with pytest.raises(InputError, match="mavhealth_baseline"):
        Baseline.from_json([1, 2], "b.json")


def test_without_a_baseline_a_healthy_airframes_spread_is_not_a_warning():
    """A healthy flight of the prop-cut quad we do not have reached a steady LOE of 0.42 on one motor
    (relative to the strongest): with σ 0.1 (bar 0.4) that raised warnings. It must not; a clear loss
    must still be warned."""
    from mavhealth.health import HealthConfig, HealthTracker
    from mavhealth.steady import AIRFRAME_SIGMA

    def levels(loe):
        tracker = HealthTracker(4, HealthConfig())
        for k in range(30):
            tracker.update(0.1 * k, loe, [AIRFRAME_SIGMA] * 4)
        return tracker.levels()

    assert levels([0.42, 0.0, 0.1, 0.2]) == ["ok"] * 4
    assert levels([0.55, 0.0, 0.1, 0.2])[0] == "warning"


def test_one_steps_relative_loe_in_plain_floats_is_the_array_formula_exactly():
    """The judge's every-step form (relative_loe_list): plain floats for the fast basis on a known vehicle,
    the array formula otherwise; either way the values of relative_loe bit for bit, NaN included."""
    from mavhealth.steady import relative_loe_list

    rng = np.random.default_rng(4)
    for k in range(300):
        loe = rng.uniform(-0.6, 1.2, 4)
        loe[rng.random(4) < 0.05] = np.nan
        base = None if k % 3 else rng.uniform(-0.2, 0.3, 4)
        for to_strongest in (False, True):
            got = relative_loe_list(loe.tolist(), base, to_strongest)
            assert all(type(v) is float for v in got)
            np.testing.assert_array_equal(np.array(got), relative_loe(loe, base, to_strongest))
