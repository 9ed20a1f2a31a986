"""Identifying the vehicle from its own flight (mavhealth.estimate.identify) against the simulator's
truth, which the fit never sees: its own physics, its own numbers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mavhealth.estimate.identify import Calibration, identify
from mavhealth.log_vehicle import profile_from_params
from mavhealth.model import ModelParams, f
from mavhealth.vehicle import VehicleProfile
from sitl_stub.faults import parse_faults
from sitl_stub.missions import make_mission
from sitl_stub.params import ardupilot_params, quad_x
from sitl_stub.sim import Simulator


def _rows(vehicle, mission: str, seed: int, hz: float, t0: float, t1: float, faults=(), velocity=True):
    """(segment, t, dt, [φ θ ψ vN vE vD p q r], thrust fractions) of the simulator's reported values."""
    sim = Simulator(params=vehicle, mission=make_mission(mission), seed=seed,
                    faults=parse_faults(list(faults), vehicle.n_motors))
    tr = sim.run(t1, out_hz=hz)
    c = vehicle.thrust_curve
    rows = []
    for k in np.flatnonzero((tr.t_s >= t0) & ~tr.on_ground):
        v = tr.vel_ned_m_s[k] if velocity else np.full(3, np.nan)
        y = np.concatenate([tr.euler_rad[k], v, tr.rates_rad_s[k]])
        frac = np.array([c.fraction_from_pwm(p) for p in tr.pwm_us[k]])
        rows.append((0, float(tr.t_s[k]), 1.0 / hz, y, frac))
    return rows


def _prior(vehicle) -> VehicleProfile:
    return profile_from_params(ardupilot_params(vehicle)).profile


def _truth_gains(vehicle, prior: VehicleProfile) -> np.ndarray:
    """The true effectiveness in the fit's units: rad/s² per unit of the prior's geometry row × command
    (the prior's arm is assumed, so the truth is scaled by true arm / assumed arm)."""
    arm = vehicle.motors[0].arm_m / math.hypot(prior.motors[0].x_m, prior.motors[0].y_m)
    k, (jx, jy, jz) = vehicle.max_thrust_n, vehicle.inertia_kg_m2
    return np.array([k * arm / jx, k * arm / jy, k * vehicle.k_yaw_m / jz])


@pytest.mark.parametrize("seed", [21, 22])
def test_a_manoeuvring_flight_gives_the_true_effectiveness_hover_thrust_and_rate_noise(seed):
    veh = quad_x(mass_kg=1.8, inertia_kg_m2=(0.016, 0.017, 0.03), max_thrust_n=13.0)
    prior = _prior(veh)
    res = identify(_rows(veh, "box", seed, 50, 10.0, 40.0), prior)
    assert res.ok, res.why
    truth = _truth_gains(veh, prior)
    for axis, fit, g in zip(("roll", "pitch"), res.axes[:2], truth[:2], strict=False):
        assert fit.observable
        assert abs(fit.gain - g) < max(3 * fit.gain_se, 0.05 * g), (axis, fit.gain, g)
    assert res.k_over_m == pytest.approx(veh.max_thrust_n / veh.mass_kg, rel=0.03)
    # the simulator's rate noise is 0.01 rad/s: the residuals' lag-1 autocovariance recovers it
    for fit in res.axes:
        assert math.sqrt(fit.r_rate) == pytest.approx(0.01, rel=0.25)
    # the identified profile reproduces the fitted accelerations
    p = ModelParams.from_profile(res.profile)
    x = np.zeros(12)
    u = np.full(4, 0.4)
    u[0] += 0.05  # motor 1 (front right) harder: roll left (−), pitch up (+)
    acc = f(x, u, np.zeros(4), p)[9:12]
    geo = np.array([[-m.y_m for m in prior.motors], [m.x_m for m in prior.motors]])
    for j in range(2):
        assert acc[j] == pytest.approx(res.axes[j].gain * float(geo[j] @ u) + res.axes[j].trim_rad_s2)


def test_a_calm_hover_measures_the_trim_and_says_the_gains_it_could_not_see_are_assumed():
    veh = quad_x()
    prior = _prior(veh)
    res = identify(_rows(veh, "hover", 3, 50, 10.0, 40.0), prior)
    assert res.ok, res.why
    unseen = [a for a, fit in zip(("roll", "pitch", "yaw"), res.axes, strict=True) if not fit.observable]
    assert unseen and all(any(a in text for text in res.assumed) for a in unseen)
    jx, jy, jz = res.profile.inertia_kg_m2
    k = res.profile.max_thrust_n
    pj = prior.inertia_kg_m2
    assumed_gains = (prior.max_thrust_n / pj[0], prior.max_thrust_n / pj[1])
    for fit, g_assumed in zip(res.axes, assumed_gains, strict=False):
        if not fit.observable:
            assert fit.gain == pytest.approx(g_assumed)
    assert (k / jx, k / jy) == pytest.approx((res.axes[0].gain, res.axes[1].gain))


@pytest.mark.parametrize("fault", ["1:step:0.1@25", "3:step:0.3@25", "2:ramp:0.02@20:0.3"])
def test_a_fault_inside_the_data_is_not_calibrated_on(fault):
    veh = quad_x()
    res = identify(_rows(veh, "box", 4, 50, 10.0, 40.0, faults=[fault]), _prior(veh))
    assert not res.ok  # the controller moved the commands without the accelerations following
    healthy = identify(_rows(veh, "box", 4, 50, 10.0, 40.0), _prior(veh))
    assert healthy.ok, healthy.why


def _synthetic(prior: VehicleProfile, gains, trim_jump: float, n: int = 1500, dt: float = 0.02,
               seed: int = 0):
    """Rows of a vehicle that follows the fit's model exactly (no lag), its roll trim jumping by
    ``trim_jump`` half way: what a loss the commands barely react to looks like."""
    rng = np.random.default_rng(seed)
    geo = np.array([[-m.y_m for m in prior.motors], [m.x_m for m in prior.motors],
                    [float(m.spin) for m in prior.motors]])
    k_m = prior.max_thrust_n / prior.mass_kg
    frac = 0.4 + 0.03 * rng.standard_normal((n, 4))
    rates = np.zeros(3)
    vd = 0.0
    rows = []
    for k in range(n):
        trim = np.array([trim_jump if k >= n // 2 else 0.0, 0.0, 0.0])
        if k:
            rates = rates + dt * (np.asarray(gains) * (geo @ frac[k]) + trim)
            vd = vd + dt * (prior.g_m_s2 - k_m * frac[k].sum())
        y = np.concatenate([np.zeros(3), [0.0, 0.0, vd], rates + 0.002 * rng.standard_normal(3)])
        rows.append((0, k * dt, dt, y, frac[k]))
    return rows


def test_a_trim_that_moves_within_the_data_is_a_change_not_a_calibration():
    prior = _prior(quad_x())
    gains = (400.0, 380.0, 4.0)
    ok = identify(_synthetic(prior, gains, 0.0), prior)
    assert ok.ok, ok.why
    assert [f.gain for f in ok.axes[:2]] == pytest.approx(gains[:2], rel=0.02)
    # 0.1 LOE of one motor at 0.4 thrust makes 400 × 0.177 × 0.4 × 0.1 ≈ 2.8 rad/s²; 5 rad/s² is more
    moved = identify(_synthetic(prior, gains, 5.0), prior)
    assert not moved.ok and "roll trim moved" in moved.why


def test_without_vertical_velocity_the_fit_is_refused():
    veh = quad_x()
    res = identify(_rows(veh, "box", 5, 50, 10.0, 40.0, velocity=False), _prior(veh))
    assert not res.ok
    assert "vertical velocity" in res.why


def test_the_calibration_fits_the_last_window_and_stops_when_told():
    veh = quad_x()
    rows = _rows(veh, "box", 6, 50, 5.0, 50.0)
    cal = Calibration(_prior(veh), min_s=8.0, max_s=20.0)
    mask = np.ones(12, dtype=bool)
    mask[0:3] = False
    got = None
    for _, t, dt, y9, frac in rows:
        y = np.concatenate([np.zeros(3), y9])
        got = cal.add(t, dt, y, mask, frac, 1) or got
        assert not cal.rows or cal.rows[-1][1] - cal.rows[0][1] <= 20.0 + 1e-9
        if got is not None:
            break
    assert got is not None and got.ok
    assert got.to_s - got.from_s <= 20.0 + 1e-9
    assert cal.add(t + dt, dt, y, mask, frac, 1) is None  # done: nothing more is collected
    cal2 = Calibration(_prior(veh))
    cal2.stop("motor 2 was alerted")
    assert cal2.add(10.0, 0.02, y, mask, frac, 1) is None and cal2.why_not() == "motor 2 was alerted"


def test_a_trim_in_a_profile_is_checked_and_used():
    base = dict(name="t", mass_kg=1.0, inertia_kg_m2=[0.01, 0.01, 0.02], max_thrust_n=8.0, yaw_moment_m=0.016,
                frame={"layout": "quad-x", "arm_m": 0.2})
    p = VehicleProfile.from_dict({**base, "trim_rad_s2": [0.5, -0.25, 0.0]})
    acc = f(np.zeros(12), np.full(4, 0.3), np.zeros(4), ModelParams.from_profile(p))[9:12]
    assert acc == pytest.approx([0.5, -0.25, 0.0], abs=1e-12)
    from mavhealth.errors import ConfigError
    with pytest.raises(ConfigError, match="trim_rad_s2"):
        VehicleProfile.from_dict({**base, "trim_rad_s2": [0.5, float("nan"), 0.0]})
    with pytest.raises(ConfigError, match="trim_rad_s2"):
        VehicleProfile.from_dict({**base, "trim_rad_s2": [0.5]})


AIRFRAME = "mass=1.3,inertia=0.7,arm=1.2,thrust=1.25,yaw=1.3,lag=0.04,delay=0.02,cg=10,spread=0.04"


def _anonymous_flight(tmp_path, *extra: str) -> str:
    from sitl_stub.__main__ import main as sim_main

    tlog = str(tmp_path / "anon.tlog")
    assert sim_main(["--fast", "-q", "--anonymous", "--tlog", tlog, "--mission", "box", "--duration", "95",
                     "--seed", "44", "--airframe", AIRFRAME, *extra]) == 0
    return tlog


def test_an_unknown_airframe_is_identified_in_flight_and_its_fault_named_at_once(tmp_path):
    from mavhealth.config import MonitorConfig
    from mavhealth.ingest.sources import open_log
    from mavhealth.monitor import HealthMonitor
    from mavhealth.runner import run

    tlog = _anonymous_flight(tmp_path, "--fault", "2:step:0.3@75")
    s = run(open_log(tlog), HealthMonitor(), lambda m: [], tlog)
    ident = s["identification"]
    assert ident["ok"] and ident["to_s"] < 75.0, ident
    assert s["health_basis"] == "fast"
    alarms = [a for a in s["alerts"] if a["level"] != "ok"]
    assert alarms and {a["motor"] for a in alarms} == {2}
    assert 75.0 <= alarms[0]["t_s"] <= 76.0
    assert s["motors"][1]["loe_final"] == pytest.approx(0.3, abs=0.05)
    assert max(m["loe_final"] for i, m in enumerate(s["motors"]) if i != 1) <= 0.05
    assert any(n.startswith("vehicle identified from") for n in s["notes"])
    # without identification the same flight is judged on the steady basis, as before
    off = run(open_log(tlog), HealthMonitor(None, MonitorConfig(identify="off")), lambda m: [], tlog)
    assert off["health_basis"] == "steady" and "identification" not in off


def test_a_quad_whose_motors_read_critical_together_names_only_the_largest():
    from mavhealth.judge.policy import LostQuad

    notes: list[str] = []
    lost = LostQuad(4, notes)
    loe = np.array([0.95, 0.85, 0.1, 0.0])
    std = np.full(4, 0.05)
    judged = lost.judged(1.0, loe, [False] * 4, std, 2.0, 0.5)
    assert judged[0] == 0.95 and math.isnan(judged[1]) and judged[2] == 0.1
    # one alone above the bar is let through; a hexa too names only the largest of several
    assert not np.isnan(lost.judged(1.0, np.array([0.95, 0.3, 0.1, 0.0]), [False] * 4, std, 2.0, 0.5)).any()
    hexa = LostQuad(6, notes).judged(1.0, np.array([0.9, 0.95, 0, 0, 0, 0]), [False] * 6, np.full(6, 0.05),
                                     2.0, 0.5)
    assert np.isnan(hexa[0]) and hexa[1] == 0.95
    # once motor 1 is critical the others are held for the flight, as before
    held = lost.judged(1.2, loe, [True, False, False, False], std, 2.0, 0.5)
    assert held[0] == 0.95 and np.isnan(held[1:]).all() and notes


@pytest.mark.parametrize("trim", [400.0])
def test_an_identified_model_that_does_not_fit_the_flight_after_it_falls_back_to_the_steady_basis(
        tmp_path, trim):
    """A model identified on the flight, then made grossly wrong (a trim of 400 rad/s²): the filter
    diverges on it, and health goes back to the steady basis, said in the notes."""
    from dataclasses import replace

    from mavhealth.estimate import identify as ident
    from mavhealth.ingest.sources import open_log
    from mavhealth.monitor import HealthMonitor
    from mavhealth.runner import run

    tlog = _anonymous_flight(tmp_path)
    real_identify = ident.identify

    def wrong(rows, prior, ubar=None):
        res = real_identify(rows, prior, ubar)
        if not res.ok:
            return res
        return replace(res, profile=replace(res.profile, trim_rad_s2=(trim, -trim, 0.0)))

    ident.identify = wrong
    try:
        s = run(open_log(tlog), HealthMonitor(), lambda m: [], tlog)
    finally:
        ident.identify = real_identify
    assert s["identification"]["ok"]
    assert s["health_basis"] == "steady"
    assert any("did not fit the flight after it" in n for n in s["notes"]), s["notes"]


def test_taking_on_the_identified_model_carries_the_filters_state_over(tmp_path):
    from bench._common import watched_monitor
    from mavhealth.ingest.sources import open_log
    from mavhealth.runner import run

    tlog = _anonymous_flight(tmp_path)
    seen = []

    def watch(step, st):
        before = mon.estimator.filter
        x_before = None if before is None else np.array(before.x)
        out = step(st)
        after = mon.estimator.filter
        if before is not None and after is not before and mon.judge.basis.identified:
            seen.append((x_before, np.array(after.x), after.steps))
        return out

    mon = watched_monitor(watch)
    run(open_log(tlog), mon, lambda m: [], tlog)
    assert len(seen) == 1
    x0, x1, steps = seen[0]
    assert steps == 0  # a new filter, on the identified model …
    assert np.allclose(x0, x1)  # … starting where the old one was, not from a measurement and P0 = I


def test_degenerate_data_gives_a_reason_not_an_exception():
    prior = _prior(quad_x())
    still = [((0, 0), k * 0.02, 0.02, np.zeros(9), np.full(4, 0.4)) for k in range(800)]
    res = identify(still, prior)  # a vehicle standing still in the air: nothing moves, nothing varies
    assert isinstance(res.ok, bool) and (res.ok or res.why)
    assert identify(still[:10], prior).why.startswith("9 steps")
    assert identify([], prior).ok is False
    lone = [((0, i), r[1], r[2], r[3], r[4]) for i, r in enumerate(still)]
    assert identify(lone, prior).why.startswith("0 steps")  # every row a new segment: no step spans a gap
