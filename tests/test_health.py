import numpy as np
import pytest

from mavhealth.errors import ConfigError
from mavhealth.health import STATUSTEXT_MAX, HealthConfig, HealthTracker, alert_text


def _run(tracker, loe_of_t, std=0.01, dt=0.02, t_end=20.0, n=4):
    alerts = []
    for k in range(int(t_end / dt)):
        t = k * dt
        alerts += tracker.update(t, loe_of_t(t), np.full(n, std))
    return alerts


def test_warning_then_critical_then_clear():
    def loe(t):
        g = np.zeros(4)
        g[0] = 0.3 if 2 <= t < 6 else 0.7 if 6 <= t < 8 else 0.0
        return g

    alerts = _run(HealthTracker(4), loe)
    assert [(a.motor, a.level) for a in alerts] == [(1, "warning"), (1, "critical"), (1, "ok")]
    t_warn, t_crit, t_ok = (a.t_s for a in alerts)
    assert 2.2 - 1e-9 <= t_warn <= 2.25  # persistence 0.2 s
    assert 6.2 - 1e-9 <= t_crit <= 6.25  # rising is never held back by the 5 s interval
    assert t_ok >= t_warn + 5.0  # falling waits for the interval
    assert alerts[0].text == "Motor 1 LOE 0.30 WARNING"


def test_noise_around_the_threshold_cannot_flap():
    rng = np.random.default_rng(0)

    def loe(t):
        g = np.zeros(4)
        g[2] = 0.2 + rng.normal(0, 0.03)
        return g

    alerts = _run(HealthTracker(4), loe, std=0.01, t_end=60)
    assert len(alerts) <= 3  # 60 s of noise straddling the warning line: not a flood


def test_uncertain_estimates_do_not_alert():
    alerts = _run(HealthTracker(4), lambda t: np.array([0.3, 0, 0, 0]), std=0.1)
    assert alerts == []  # 0.3 − 2·0.1 < 0.2


def test_short_spike_is_ignored():
    alerts = _run(HealthTracker(4), lambda t: np.array([0.9 if 5 <= t < 5.1 else 0.0, 0, 0, 0]))
    assert alerts == []


def test_config_checks_and_text_length():
    with pytest.raises(ConfigError, match="warning/critical"):
        HealthConfig(warning=0.6, critical=0.5)
    with pytest.raises(ConfigError, match="hysteresis"):
        HealthConfig(hysteresis=0.3)
    assert len(alert_text(12, 0.999, "critical")) <= STATUSTEXT_MAX


def _feed_outputs(det, pwm_of_t, t_end=6.0, dt=0.1):
    from mavhealth.thrust import ThrustCurve

    curve = ThrustCurve.ardupilot()
    alerts = []
    for k in range(int(t_end / dt)):
        t = k * dt
        pwm = np.asarray(pwm_of_t(t), dtype=float)
        alerts += det.update(t, pwm, curve.fraction(pwm))
    return alerts


def test_output_frozen_then_at_minimum():
    from mavhealth.health import OutputAnomalies

    def pwm(t):
        wobble = 1500 + 40 * np.sin(3 * t + np.arange(4))
        if t >= 2.0:
            wobble[2] = 1523 if t < 3.5 else 1000  # frozen, then dropped to the bottom
        return np.round(wobble)

    alerts = _feed_outputs(OutputAnomalies(4, floor_us=1000.0), pwm)
    kinds = [(a.motor, a.text) for a in alerts]
    assert kinds == [(3, "Motor 3 OUTPUT FROZEN"), (3, "Motor 3 OUTPUT AT MIN")]
    assert 3.0 - 1e-9 <= alerts[0].t_s <= 3.1 and 3.8 - 1e-9 <= alerts[1].t_s <= 3.9


def test_a_quiet_hover_is_not_a_frozen_output():
    from mavhealth.health import OutputAnomalies

    rng = np.random.default_rng(3)
    alerts = _feed_outputs(OutputAnomalies(4), lambda t: 1525 + rng.integers(-2, 3, 4), t_end=20)
    assert alerts == []


def test_an_output_at_its_floor_is_a_motor_off_even_when_another_motor_idles():
    from mavhealth.health import OutputAnomalies

    def pwm(t):
        p = np.round(1600 + 30 * np.sin(2 * t + np.arange(6)))
        if t >= 1.5:
            p[0], p[3] = 1000, 1150  # motor 1 off, its opposite at the armed idle
        return p

    alerts = _feed_outputs(OutputAnomalies(6, floor_us=1000), pwm, t_end=4.0)
    assert [(a.motor, a.text) for a in alerts] == [(1, "Motor 1 OUTPUT AT MIN")]


def test_an_output_at_its_floor_explained_by_another_motors_loss_is_not_a_motor_off():
    from mavhealth.health import OutputAnomalies

    def pwm(t):
        p = np.round(1500 + 30 * np.sin(2 * t + np.arange(4)))
        if t >= 1.0:
            p[0], p[1] = 2000, 1000  # motor 1 lost: driven to its top; its opposite turned to the floor
        return p

    an = OutputAnomalies(4, floor_us=1000)
    explained = np.array([False, True, False, False])
    alerts = []
    for k in range(int(4.0 / 0.1)):
        t = k * 0.1
        p = pwm(t)
        alerts += an.update(t, p, (p - 1000) / 1000, explained if t < 3.0 else None)
    # held back while motor 1's loss explains it; named once the explanation no longer holds
    assert [(a.motor, a.text) for a in alerts] == [(1, "Motor 1 OUTPUT AT MAX"), (2, "Motor 2 OUTPUT AT MIN")]
    assert alerts[1].t_s >= 3.3 - 1e-9


def test_a_nan_estimate_holds_the_level():
    tr = HealthTracker(2)
    alerts = _run(tr, lambda t: np.array([0.6, 0.0]) if t < 5 else np.array([np.nan, np.nan]), n=2)
    assert [(a.motor, a.level) for a in alerts] == [(1, "critical")]
    assert tr.levels() == ["critical", "ok"]


def test_an_output_saturating_on_and_off_is_one_alert_not_many():
    from mavhealth.health import OutputAnomalies

    def pwm(t):
        p = np.round(1500 + 30 * np.sin(2 * t + np.arange(4)))
        if t >= 2.0 and (t % 2.0) < 1.5:  # at the top for 1.5 s of every 2 s from t = 2 s
            p[0] = 2000
        return p

    alerts = _feed_outputs(OutputAnomalies(4, floor_us=1000), pwm, t_end=12.0)
    # due at 3, 5, 7, 9, 11 s (after the 1 s hold); said at 3 s and again only 5 s later
    assert [(round(a.t_s, 1), a.text) for a in alerts] == [(3.0, "Motor 1 OUTPUT AT MAX"),
                                                            (9.0, "Motor 1 OUTPUT AT MAX")]


def test_a_still_hover_then_a_jump_of_other_motors_is_not_a_frozen_output():
    """Every motor at the same integer PWM for seconds, then another motor's fault: the controller's
    answer along the diagonal through motor 1 leaves it still for a moment. Not a frozen output."""
    from mavhealth.health import OutputAnomalies

    def pwm(t):
        if t < 3.0:
            return np.array([1525.0, 1525.0, 1525.0, 1525.0])
        k = min(t - 3.0, 0.3) / 0.3
        return np.round(np.array([1525.0, 1525.0, 1525 + 70 * k, 1525 - 50 * k]))

    assert _feed_outputs(OutputAnomalies(4), pwm, t_end=6.0) == []


def test_a_motor_frozen_while_the_others_keep_moving_is_named_once_the_window_has_seen_it():
    from mavhealth.health import OutputAnomalies

    rng = np.random.default_rng(4)

    def pwm(t):
        p = np.round(1500 + 25 * rng.standard_normal(4))
        if t >= 2.0:
            p[1] = 1512.0
        return p

    alerts = _feed_outputs(OutputAnomalies(4), pwm, t_end=5.0)
    assert [(a.motor, a.text) for a in alerts] == [(2, "Motor 2 OUTPUT FROZEN")]
    assert 3.0 - 1e-9 <= alerts[0].t_s <= 3.1


def test_the_controllers_own_minimum_for_a_moment_is_not_a_motor_off():
    """At the bottom of its range (spin-min, THR_MIN: above the output's floor) for 0.3 s is the
    controller recovering; for more than a second it is an output at its minimum."""
    from mavhealth.health import OutputAnomalies

    def pwm(brief):
        def at(t):
            p = np.round(1600 + 30 * np.sin(2 * t + np.arange(4)))
            if 2.0 <= t < (2.3 if brief else 9.0):
                p[1] = 1150.0  # ArduPilot's spin-min PWM: thrust fraction 0
            return p
        return at

    assert _feed_outputs(OutputAnomalies(4, floor_us=1000.0), pwm(True), t_end=5.0) == []
    alerts = _feed_outputs(OutputAnomalies(4, floor_us=1000.0), pwm(False), t_end=5.0)
    assert [(a.motor, a.text) for a in alerts] == [(2, "Motor 2 OUTPUT AT MIN")]
    assert 3.0 - 1e-9 <= alerts[0].t_s <= 3.1


def test_an_output_held_at_the_flights_ceiling_is_saturated_not_frozen():
    """ArduCopter 3.3 caps outputs below the curve's top (MOT_TCRV_MAXPCT): a motor sitting at that
    cap while the others work is saturated, not frozen."""
    from mavhealth.health import OutputAnomalies

    rng = np.random.default_rng(5)

    def pwm(t):
        p = np.round(1750 + 40 * rng.standard_normal(4)).clip(0, 1900)
        if 2.0 <= t < 4.0:
            p[1] = 1900.0
        return p

    assert _feed_outputs(OutputAnomalies(4, floor_us=1000.0), pwm, t_end=5.0) == []
