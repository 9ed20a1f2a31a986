"""Tests of the truth simulator ``sitl_stub`` (physics, thrust curve, mixer, controller, faults, missions)."""

from __future__ import annotations

import ast
import math
import os
import subprocess
import sys
from dataclasses import fields, replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sitl_stub import (
    FaultSchedule,
    FaultSpec,
    Mission,
    Mixer,
    MotorSpec,
    Multirotor,
    Sample,
    SensorNoise,
    Simulator,
    ThrustCurve,
    VehicleParams,
    WindModel,
    ardupilot_params,
    box,
    hexa_x,
    hover,
    make_mission,
    parse_fault_spec,
    parse_faults,
    takeoff_hover_land,
)
from sitl_stub.physics import PD, VD, WP, WQ, WR, euler_from_quat, initial_state, quat_from_euler, wrap_pi

REPO = Path(__file__).resolve().parents[1]
QUAD = VehicleParams()
HOVER_N = QUAD.weight_n / 4


def _loe_str(loe: np.ndarray) -> str:
    return np.array2string(loe, precision=3)


# --- fault specs ----------------------------------------------------------------------------------
def test_parse_valid_specs() -> None:
    assert parse_fault_spec("1:step:0.4@30", 4) == FaultSpec(1, "step", 30.0, 0.4, 1.0)
    assert parse_fault_spec("2:ramp:0.02@30:0.6", 4) == FaultSpec(2, "ramp", 30.0, 0.02, 0.6)
    assert parse_fault_spec("2:ramp:0.02@30", 4).cap == 1.0
    assert parse_fault_spec(" 3:OFF@40 ", 4) == FaultSpec(3, "off", 40.0)
    assert parse_fault_spec("4:stuck@0", 4).loe(0.0) == 1.0
    sched = parse_faults("1:step:0.4@30, 2:ramp:0.02@30:0.6", 4)
    assert len(sched.specs) == 2
    assert parse_faults(None, 4).specs == ()
    assert parse_faults(["6:step:0.1@1"], 6).specs[0].motor == 6


@pytest.mark.parametrize(
    ("spec", "fragments"),
    [
        ("1:step:0.4", ["missing '@'", "e.g. 1:step:0.4@30"]),
        ("1:step:0.4@30@40", ["more than one '@'"]),
        ("x:step:0.4@30", ["motor 'x' is not an integer", "1..4"]),
        ("5:step:0.4@30", ["motor 5 is outside the frame's 4 motors", "1..4"]),
        ("0:step:0.4@30", ["motor 0 is outside", "1..4"]),
        ("1:bump:0.4@30", ["kind 'bump' is unknown", "step, ramp, off, stuck"]),
        ("1:step:1.5@30", ["magnitude '1.5' is outside [0, 1]"]),
        ("1:step:-0.1@30", ["magnitude '-0.1' is outside [0, 1]"]),
        ("1:step:abc@30", ["magnitude 'abc' is not a number"]),
        ("1:step:0.4@-3", ["time '-3' is negative", ">= 0 s"]),
        ("1:step:0.4@soon", ["time 'soon' is not a number"]),
        ("1:ramp:0.02@30:1.2", ["cap '1.2' is outside [0, 1]"]),
        ("1:ramp:-0.1@30", ["rate '-0.1' is negative"]),
        ("1:step:0.4@30:0.5", ["only a ramp takes a cap"]),
        ("1:step@30", ["kind 'step' needs a value"]),
        ("1:off:0.3@30", ["kind 'off' takes no value", "1:off@TIME"]),
        ("1@30", ["1 ':'-separated fields"]),
    ],
)
def test_parse_errors_name_spec_part_and_expectation(spec: str, fragments: list[str]) -> None:
    with pytest.raises(ValueError) as info:
        parse_fault_spec(spec, 4)
    msg = str(info.value)
    assert repr(spec) in msg
    for frag in fragments:
        assert frag in msg


def test_schedule_rejects_motor_beyond_frame_and_non_strings() -> None:
    with pytest.raises(ValueError, match=r"FaultSchedule.specs\[0\].motor: expected 1..4, got 5"):
        FaultSchedule(4, (FaultSpec(5, "step", 1.0, 0.2),))
    with pytest.raises(ValueError, match="expected a string"):
        parse_faults([3], 4)  # type: ignore[list-item]
    with pytest.raises(ValueError, match="FaultSpec.value"):
        FaultSpec(1, "step", 1.0, 1.5)


def test_step_ramp_cap_and_combination_values() -> None:
    sched = parse_faults(["1:step:0.4@30", "2:ramp:0.02@30:0.6", "2:step:0.5@50", "3:ramp:0.1@10",
                          "4:off@5"], 4)
    np.testing.assert_allclose(sched.loe(0.0), [0, 0, 0, 0])
    np.testing.assert_allclose(sched.loe(4.999), [0, 0, 0, 0])
    np.testing.assert_allclose(sched.loe(5.0), [0, 0, 0, 1.0])
    np.testing.assert_allclose(sched.loe(15.0), [0, 0, 0.5, 1.0])
    np.testing.assert_allclose(sched.loe(29.99), [0, 0, 1.0, 1.0])  # ramp without cap saturates at 1.0
    np.testing.assert_allclose(sched.loe(30.0), [0.4, 0, 1.0, 1.0])
    np.testing.assert_allclose(sched.loe(40.0), [0.4, 0.2, 1.0, 1.0])
    np.testing.assert_allclose(sched.loe(49.0), [0.4, 0.38, 1.0, 1.0])
    np.testing.assert_allclose(sched.loe(200.0), [0.4, 1.0, 1.0, 1.0])  # 0.6 cap + 0.5 step, clipped
    assert parse_faults("2:ramp:0.02@30:0.6", 4).loe(500.0)[1] == pytest.approx(0.6)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(st.integers(1, 4), st.sampled_from(["step", "ramp", "off"]), st.floats(0, 1),
                  st.floats(0, 100), st.floats(0, 1)),
        max_size=6,
    ),
    st.floats(0, 200),
    st.floats(0, 50),
)
def test_loe_stays_in_unit_interval_and_never_decreases(specs, t_s, dt_s) -> None:
    texts = []
    for motor, kind, v, t0, cap in specs:
        texts.append(f"{motor}:off@{t0}" if kind == "off" else
                     f"{motor}:ramp:{v}@{t0}:{cap}" if kind == "ramp" else f"{motor}:step:{v}@{t0}")
    sched = parse_faults(texts, 4)
    a, b = sched.loe(t_s), sched.loe(t_s + dt_s)
    assert np.all((a >= 0) & (a <= 1)), _loe_str(a)
    assert np.all(b >= a - 1e-12), (_loe_str(a), _loe_str(b))


# --- params, thrust curve, mixer ------------------------------------------------------------------
def test_params_validation_names_field_expected_and_got() -> None:
    with pytest.raises(ValueError, match=r"VehicleParams.mass_kg: expected .* got -1"):
        VehicleParams(mass_kg=-1.0)
    with pytest.raises(ValueError, match=r"VehicleParams.inertia_kg_m2: expected 3"):
        VehicleParams(inertia_kg_m2=(0.1, 0.1))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"VehicleParams.max_thrust_n: expected total thrust"):
        VehicleParams(max_thrust_n=3.0)
    with pytest.raises(ValueError, match=r"ThrustCurve.spin_max: expected > spin_min"):
        ThrustCurve(spin_min=0.5, spin_max=0.4)
    with pytest.raises(ValueError, match=r"MotorSpec.spin: expected 'ccw' or 'cw', got 'up'"):
        MotorSpec(45.0, 0.2, "up")


def test_quad_x_geometry_is_ardupilot_numbering() -> None:
    m1, m2, m3, m4 = QUAD.motors
    assert (m1.x_m > 0, m1.y_m > 0, m1.spin) == (True, True, "ccw")  # front-right CCW
    assert (m2.x_m < 0, m2.y_m < 0, m2.spin) == (True, True, "ccw")  # rear-left CCW
    assert (m3.x_m > 0, m3.y_m < 0, m3.spin) == (True, True, "cw")  # front-left CW
    assert (m4.x_m < 0, m4.y_m > 0, m4.spin) == (True, True, "cw")  # rear-right CW
    assert math.hypot(m1.x_m, m1.y_m) == pytest.approx(0.225)


def test_thrust_curve_known_points() -> None:
    c = ThrustCurve()
    assert c.fraction_from_pwm(1000) == 0.0
    assert c.fraction_from_pwm(1150) == 0.0
    assert c.fraction_from_pwm(1950) == 1.0
    assert c.fraction_from_pwm(2000) == 1.0
    y = 0.5  # a = 0.15 + 0.5 * 0.8 = 0.55 -> 1550 us
    assert c.fraction_from_pwm(1550) == pytest.approx(0.35 * y + 0.65 * y * y)
    assert c.pwm_from_fraction(0.0) == pytest.approx(1150)
    assert c.pwm_from_fraction(1.0) == pytest.approx(1950)
    assert round(c.pwm_from_fraction(QUAD.hover_thrust_fraction)) == 1525


@settings(max_examples=200, deadline=None)
@given(st.floats(0, 1), st.floats(0, 1))
def test_thrust_curve_inverse_round_trip(fraction: float, expo: float) -> None:
    c = ThrustCurve(expo=expo)
    pwm = c.pwm_from_fraction(fraction)
    assert 1150 - 1e-9 <= pwm <= 1950 + 1e-9
    assert c.fraction_from_pwm(pwm) == pytest.approx(fraction, abs=1e-9)
    # Integer microseconds: the realised fraction is within half a microsecond's slope of the request.
    slope_per_us = (1 - expo + 2 * expo) / 800.0
    assert abs(c.fraction_from_pwm(round(pwm)) - fraction) <= 0.5 * slope_per_us + 1e-12


def test_ardupilot_params_for_param_value() -> None:
    p = ardupilot_params(QUAD)
    assert p["MOT_THST_EXPO"] == 0.65 and p["MOT_SPIN_MIN"] == 0.15 and p["MOT_SPIN_MAX"] == 0.95
    assert p["MOT_PWM_MIN"] == 1000 and p["MOT_PWM_MAX"] == 2000
    assert p["FRAME_CLASS"] == 1 and p["FRAME_TYPE"] == 1
    assert p["MOT_THST_HOVER"] == pytest.approx(1.4 * 9.80665 / (4 * 11.18))
    assert ardupilot_params(hexa_x())["FRAME_CLASS"] == 2
    assert all(len(k) <= 16 for k in p)  # PARAM_VALUE param_id is 16 chars


def test_mixer_inverts_geometry_and_prioritises_roll_pitch_over_yaw() -> None:
    mixer = Mixer(QUAD)
    identity = mixer.effectiveness @ mixer.allocation * QUAD.max_thrust_n
    np.testing.assert_allclose(identity, np.eye(4), atol=1e-12)
    out = mixer.mix(4 * HOVER_N, 0.1, -0.2, 5.0)  # absurd yaw demand
    u = np.array(out.fractions)
    assert np.all((u >= 0) & (u <= 1))
    assert out.limit_yaw and not out.limit_roll_pitch
    realised = mixer.effectiveness @ (u * QUAD.max_thrust_n)
    np.testing.assert_allclose(realised[:3], [4 * HOVER_N, 0.1, -0.2], rtol=1e-9)
    assert 0 < realised[3] < 5.0
    top = mixer.mix(4 * QUAD.max_thrust_n, 0.3, 0.0, 0.0)  # full collective plus roll: collective yields
    assert top.limit_thrust_high
    assert (mixer.effectiveness @ (np.array(top.fractions) * QUAD.max_thrust_n))[1] == pytest.approx(0.3)


# --- physics --------------------------------------------------------------------------------------
def test_free_fall_accelerates_at_g() -> None:
    body = Multirotor(replace(QUAD, drag_n_per_m_s=0.0), 1 / 400)
    x = initial_state((0.0, 0.0, -100.0))
    d = body.derivative(x, body.wrench([0.0] * 4))
    np.testing.assert_allclose(d[3:6], [0.0, 0.0, 9.80665], atol=1e-15)
    thrust = [0.0] * 4
    for _ in range(400):
        x, thrust, grounded = body.step(x, thrust, [0.0] * 4, (0.0, 0.0, 0.0), False)
    assert not grounded
    assert x[VD] == pytest.approx(9.80665, rel=1e-12)
    assert x[PD] == pytest.approx(-100.0 + 0.5 * 9.80665, rel=1e-12)


def test_hover_thrust_balances_weight_and_drag_opposes_airspeed() -> None:
    body = Multirotor(QUAD, 1 / 400)
    x = initial_state((0.0, 0.0, -10.0))
    d = body.derivative(x, body.wrench([HOVER_N] * 4))
    np.testing.assert_allclose(d, np.zeros(13), atol=1e-12)
    d_wind = body.derivative(x, body.wrench([HOVER_N] * 4), (5.0, 0.0, 0.0))
    assert d_wind[3] == pytest.approx(0.1 * 5.0 / 1.4)


def test_torque_signs_yaw_roll_pitch() -> None:
    body = Multirotor(QUAD, 1 / 400)
    x = initial_state((0.0, 0.0, -10.0))
    h, dT = HOVER_N, 0.3
    ccw_more = body.derivative(x, body.wrench([h + dT, h + dT, h - dT, h - dT]))  # motors 1, 2 are CCW
    assert ccw_more[WR] > 0  # nose right
    assert ccw_more[WP] == pytest.approx(0.0, abs=1e-12) and ccw_more[WQ] == pytest.approx(0.0, abs=1e-12)
    left_more = body.derivative(x, body.wrench([h - dT, h + dT, h + dT, h - dT]))  # 2, 3 are on the left
    assert left_more[WP] > 0  # right wing down
    front_more = body.derivative(x, body.wrench([h + dT, h - dT, h + dT, h - dT]))  # 1, 3 in front
    assert front_more[WQ] > 0  # nose up
    thrust = [h] * 4
    for _ in range(200):
        x, thrust, _ = body.step(x, thrust, [h + dT, h + dT, h - dT, h - dT], (0.0, 0.0, 0.0), False)
    _, _, yaw = euler_from_quat(*x[6:10])
    assert yaw > 0.01


def test_motor_lag_is_first_order_and_zero_lag_is_instant() -> None:
    body = Multirotor(QUAD, 1 / 400)
    x = initial_state((0.0, 0.0, -10.0))
    _, thrust, _ = body.step(x, [0.0] * 4, [4.0] * 4, (0.0, 0.0, 0.0), False)
    assert thrust[0] == pytest.approx(4.0 * (1 - math.exp(-(1 / 400) / 0.03)))
    instant = Multirotor(replace(QUAD, motor_time_constant_s=0.0), 1 / 400)
    _, thrust, _ = instant.step(x, [0.0] * 4, [4.0] * 4, (0.0, 0.0, 0.0), False)
    assert thrust == [4.0] * 4


def test_ground_contact_stops_sinking() -> None:
    body = Multirotor(QUAD, 1 / 400)
    x = initial_state((0.0, 0.0, -0.01))
    x[VD] = 2.0
    thrust = [0.0] * 4
    grounded = False
    for _ in range(100):
        x, thrust, grounded = body.step(x, thrust, [1.0] * 4, (0.0, 0.0, 0.0), grounded)
    assert grounded
    assert x[PD] == 0.0 and x[VD] == 0.0 and x[WR] == 0.0


def test_euler_and_wrap() -> None:
    assert wrap_pi(-math.pi) == math.pi
    assert wrap_pi(3 * math.pi) == pytest.approx(math.pi)
    assert wrap_pi(-0.5) == -0.5
    r, p, y = euler_from_quat(*quat_from_euler(0.1, -0.2, 3.0))
    assert (r, p, y) == pytest.approx((0.1, -0.2, 3.0))


# --- simulator ------------------------------------------------------------------------------------
def _run(seed: int, seconds: float = 2.0, **kw: object) -> list[Sample]:
    sim = Simulator(mission=hover(10), seed=seed, **kw)  # type: ignore[arg-type]
    return list(sim.iter_samples(seconds, 50))


def test_same_seed_same_samples_different_seed_different_noise() -> None:
    a, b, c = _run(7), _run(7), _run(8)
    assert a == b
    assert [s.pos_ned_m for s in a] != [s.pos_ned_m for s in c]
    assert [s.true_pos_ned_m for s in a] == [s.true_pos_ned_m for s in c]  # noise only in the reports
    wind = WindModel(gust_std_ned_m_s=(1.0, 1.0, 0.2))
    assert _run(7, wind=wind) == _run(7, wind=wind)
    assert [s.true_pos_ned_m for s in _run(7, wind=wind)] != [s.true_pos_ned_m for s in _run(8, wind=wind)]


def test_sampling_does_not_change_trajectory() -> None:
    wind = WindModel(gust_std_ned_m_s=(1.0, 1.0, 0.2))
    quiet, busy = Simulator(seed=3, wind=wind), Simulator(seed=3, wind=wind)
    quiet.step(5000)  # more than one block of gust draws
    for _ in range(5000):
        busy.sample()
        busy.step()
    np.testing.assert_array_equal(quiet.true_state, busy.true_state)
    fast = Simulator(seed=3, wind=wind).run(2.0, 100)
    slow = Simulator(seed=3, wind=wind).run(2.0, 50)
    np.testing.assert_array_equal(fast.true_pos_ned_m[::2], slow.true_pos_ned_m)


def test_noise_statistics_and_zero_noise() -> None:
    tr = Simulator(seed=11, noise=SensorNoise(scale=2.0)).run(5.0, 400)
    assert np.std(tr.pos_ned_m - tr.true_pos_ned_m) == pytest.approx(0.04, rel=0.1)
    assert np.std(tr.rates_rad_s - tr.true_rates_rad_s) == pytest.approx(0.02, rel=0.1)
    quiet = Simulator(seed=11, noise=SensorNoise.none()).run(0.5, 100)
    np.testing.assert_array_equal(quiet.pos_ned_m, quiet.true_pos_ned_m)
    np.testing.assert_array_equal(quiet.euler_rad, quiet.true_euler_rad)
    with pytest.raises(ValueError, match=r"SensorNoise.pos_m: expected a finite number >= 0, got -1"):
        SensorNoise(pos_m=-1)


def test_run_rates_record_fields_and_pwm_applied() -> None:
    sim = Simulator(faults=parse_faults("2:step:0.25@0.5", 4), seed=1)
    tr = sim.run(1.0, 50)
    assert len(tr) == 50 and tr.t_s[1] - tr.t_s[0] == pytest.approx(0.02)
    assert tr.pwm_us.dtype == np.uint16 and tr.pwm_us.shape == (50, 4)
    assert sim.t_s == pytest.approx(1.0)
    nxt = next(sim.iter_samples(0.1, 100))
    assert nxt.t_s == pytest.approx(1.0)
    assert sim.advance_to(1.5) == 200 and sim.t_s == 1.5 and sim.advance_to(1.0) == 0
    names = {f.name for f in fields(Sample)}
    assert {"t_s", "pos_ned_m", "vel_ned_m_s", "euler_rad", "rates_rad_s", "pwm_us", "true_pos_ned_m",
            "true_vel_ned_m_s", "true_euler_rad", "true_rates_rad_s", "loe", "thrust_n", "armed",
            "on_ground"} <= names
    c = QUAD.thrust_curve
    for s in (nxt, sim.sample()):
        expected = [(1 - l) * 11.18 * c.fraction_from_pwm(p) for l, p in zip(s.loe, s.pwm_us, strict=True)]
        assert s.thrust_cmd_n == pytest.approx(expected)
    assert nxt.loe == (0.0, 0.25, 0.0, 0.0)
    for bad in (7, 0, 800):
        with pytest.raises(ValueError, match="out_hz"):
            sim.run(1.0, bad)
    with pytest.raises(ValueError, match="Simulator.physics_hz"):
        Simulator(physics_hz=200)
    with pytest.raises(ValueError, match="Simulator.faults: expected a schedule for 4 motors"):
        Simulator(faults=parse_faults("1:step:0.1@1", 6))


def test_reported_yaw_is_wrapped() -> None:
    tr = Simulator(mission=hover(5, yaw_rad=math.pi), seed=5, noise=SensorNoise(euler_rad=0.05)).run(2.0, 100)
    yaw = tr.euler_rad[:, 2]
    assert np.all((yaw > -math.pi) & (yaw <= math.pi))
    assert np.any(yaw < 0) and np.any(yaw > 0)  # noise straddles the wrap
    assert np.all(np.abs(np.abs(tr.true_euler_rad[:, 2]) - math.pi) < 0.01)


@pytest.fixture(scope="module")
def hover_trace():
    return Simulator(mission=hover(10), seed=1).run(10.0, 100)


def test_hover_starts_trimmed_and_holds(hover_trace) -> None:
    tr = hover_trace
    assert tr.armed.all() and not tr.on_ground.any()
    assert np.ptp(tr.pwm_us[0].astype(int)) == 0
    np.testing.assert_allclose(tr.thrust_n[0], HOVER_N, rtol=0.005)
    late = tr.t_s >= 5.0
    err = np.linalg.norm(tr.true_pos_ned_m[late] - [0.0, 0.0, -10.0], axis=1)
    assert err.max() < 0.1
    assert np.degrees(np.abs(tr.true_euler_rad[late]).max()) < 1.0
    pwm = tr.pwm_us[late].astype(int)
    assert np.ptp(pwm, axis=1).max() <= 3
    assert abs(pwm.mean() - 1525) < 3


@pytest.fixture(scope="module")
def motor1_step_trace():
    return Simulator(faults=parse_faults("1:step:0.4@10", 4), mission=hover(20), seed=1).run(20.0, 100)


def test_recovers_after_motor1_loses_40_percent(motor1_step_trace) -> None:
    tr = motor1_step_trace
    assert not tr.on_ground.any()
    assert tr.loe[tr.t_s >= 10.0, 0].min() == pytest.approx(0.4)
    assert tr.loe[tr.t_s < 10.0].max() == 0.0
    after = tr.t_s >= 15.0
    err = np.linalg.norm(tr.true_pos_ned_m[after] - [0.0, 0.0, -10.0], axis=1)
    assert err.max() < 1.0
    assert np.degrees(np.abs(tr.true_euler_rad[after, :2]).max()) < 3.0
    pwm = tr.pwm_us[after].astype(float).mean(axis=0)
    assert pwm[0] > pwm[1:].max() + 100  # motor 1 works harder: 1/(1 - 0.4) of its healthy thrust
    assert np.ptp(pwm[1:]) < 10
    effective = tr.thrust_n[after].mean(axis=0)
    np.testing.assert_allclose(effective, HOVER_N, rtol=0.01)  # delivered thrusts are balanced again


@pytest.mark.parametrize("spec", [
    "1:step:0.4@5,2:step:0.4@5,3:step:0.4@5,4:step:0.4@5",
    "1:ramp:0.02@5:0.6,2:ramp:0.02@5:0.6,3:ramp:0.02@5:0.6,4:ramp:0.02@5:0.6",
])
def test_stays_flying_with_all_motors_degraded(spec: str) -> None:
    seconds = 40.0
    tr = Simulator(faults=parse_faults(spec, 4), mission=hover(seconds), seed=2).run(seconds, 20)
    assert not tr.on_ground.any()
    assert np.abs(tr.true_pos_ned_m - [0.0, 0.0, -10.0]).max() < 1.5
    assert np.degrees(np.abs(tr.true_euler_rad).max()) < 5.0
    assert tr.pwm_us[-1].min() > 1650


def test_wind_is_held_by_leaning_into_it() -> None:
    tr = Simulator(wind=WindModel(mean_ned_m_s=(5.0, 0.0, 0.0)), seed=4).run(15.0, 50)
    late = tr.t_s >= 10.0
    assert np.linalg.norm(tr.true_pos_ned_m[late] - [0, 0, -10], axis=1).max() < 0.2
    assert tr.true_euler_rad[late, 1].mean() > 0.02  # nose up: thrust tilted south against the north wind


def test_takeoff_hover_land_mission() -> None:
    m = takeoff_hover_land(40.0)
    tr = Simulator(mission=m, seed=6).run(40.0, 20)
    assert tr.on_ground[0] and not tr.armed[0] and tr.pwm_us[0].max() == 1000
    assert tr.true_pos_ned_m[0, 2] == 0.0 and np.all(tr.true_pos_ned_m[:, 2] <= 0.0)
    mid = (tr.t_s > m.legs[0].t_end_s + 2) & (tr.t_s < m.legs[-1].t_start_s)
    assert mid.any() and not tr.on_ground[mid].any()
    np.testing.assert_allclose(tr.true_pos_ned_m[mid, 2], -10.0, atol=0.3)
    assert tr.on_ground[-1] and not tr.armed[-1] and tr.pwm_us[-1].max() == 1000
    assert np.linalg.norm(tr.true_pos_ned_m[-1, :2]) < 0.3


def test_missions_adapt_to_duration_and_validate() -> None:
    short, long = box(70.0), box(150.0)
    assert short.disarm_t_s < 70.0 and long.disarm_t_s < 150.0 and long.disarm_t_s > 140.0
    side = [leg for leg in long.legs if leg.start_ned_m[2] == leg.end_ned_m[2]]
    assert len(side) == 4 and all(leg.length_m == pytest.approx(10.0) for leg in side)
    sp = long.setpoint(side[0].t_start_s + 0.5 * side[0].duration_s)
    assert sp.armed and math.hypot(*sp.vel_ned_m_s[:2]) == pytest.approx(2.0)
    assert make_mission("hover", 30).duration_s == 30 and make_mission("box").name == "box"
    with pytest.raises(ValueError, match=r"box.duration_s: expected a time >= 6\d\.\d s, got 60"):
        box(60.0)
    with pytest.raises(ValueError, match="mission: expected one of hover, takeoff-hover-land, box"):
        make_mission("loiter")
    with pytest.raises(ValueError, match="Mission.start_ned_m"):
        Mission("bad", 10.0, (0.0, 0.0, 5.0), True)


# --- independence and speed -----------------------------------------------------------------------
def test_sitl_stub_does_not_import_mavhealth() -> None:
    code = ("import sys, sitl_stub, sitl_stub.sim, sitl_stub.physics, sitl_stub.controller, "
            "sitl_stub.faults, sitl_stub.missions, sitl_stub.params; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] == 'mavhealth'))")
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "[]"
    for path in (REPO / "sitl_stub").glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                assert not any(a.name.split(".")[0] == "mavhealth" for a in node.names), path
            elif isinstance(node, ast.ImportFrom):
                assert (node.module or "").split(".")[0] != "mavhealth", path


@pytest.mark.slow
def test_a_sixty_second_hover_gives_every_sample() -> None:
    # how fast it runs is a bench's to say (bench/fleet.py times every flight it makes), not a test's: a
    # CPU limit here failed on a loaded CI machine with nothing wrong
    sim = Simulator(mission=hover(60), seed=0)
    tr = sim.run(60.0, 100)
    assert len(tr) == 6000


def test_ground_start_stays_put_before_arming() -> None:
    sim = Simulator(mission=takeoff_hover_land(40.0), seed=0)
    sim.step(int(1.9 * 400))
    s = sim.sample()
    assert s.on_ground and not s.armed and s.true_pos_ned_m == (0.0, 0.0, 0.0)
    assert sim.true_state[PD] == 0.0
    assert s.thrust_n == (0.0, 0.0, 0.0, 0.0)


@pytest.mark.slow
def test_box_mission_tracks_and_lands() -> None:
    m = box()
    tr = Simulator(mission=m, seed=9).run(m.duration_s, 20)
    setpoints = np.array([m.setpoint(t).pos_ned_m for t in tr.t_s])
    flying = ~tr.on_ground
    assert flying.sum() > 0.7 * len(tr)
    assert np.linalg.norm(tr.true_pos_ned_m - setpoints, axis=1)[flying].max() < 1.0
    assert tr.true_pos_ned_m[:, 0].max() == pytest.approx(10.0, abs=0.5)
    assert tr.true_pos_ned_m[:, 1].max() == pytest.approx(10.0, abs=0.5)
    assert tr.on_ground[-1] and not tr.armed[-1]
