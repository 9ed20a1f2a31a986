"""Tests of the simulator's held-out airframes and untidiness: --airframe, --anonymous, --vibration.

``sitl_stub.airframe`` (spec parsing, the random draws, the hover check), the simulator flying such an
airframe on its noisy state estimate (CG offset, thrust spread, delay, LOE truth), the anonymous
parameters and the rotor vibration on the reported rates -- and that without any of them every output
is byte for byte what it was before they existed.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2
from tlogs import read_tlog

from sitl_stub import (
    AIRFRAME_KEYS,
    Airframe,
    AirframeSpec,
    EstimatorModel,
    SensorNoise,
    Simulator,
    Trace,
    VehicleParams,
    Vibration,
    WindModel,
    hexa_x,
    make_mission,
    parse_airframe,
    parse_faults,
    quad_x,
)
from sitl_stub.__main__ import main
from sitl_stub.airframe import HOVER_FRACTION_MAX
from sitl_stub.mavlink_out import MavlinkEmitter, StreamRates

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = "mass=1.3,inertia=0.7,arm=1.2,thrust=0.8,yaw=1.3,lag=0.05,delay=0.02,cg=10,spread=0.04,drag=1.5"
HEAVY = "mass=1.3,inertia=1.3,arm=0.7,thrust=0.7,lag=0.039"  # 30 % away, harder to fly
LIGHT = "mass=0.7,inertia=0.7,arm=1.3,thrust=1.3,lag=0.021"  # 30 % away the other way


def _trace_digest(tr: Trace) -> str:
    h = hashlib.sha256()
    for f in fields(tr):
        h.update(np.ascontiguousarray(getattr(tr, f.name)).tobytes())
    return h.hexdigest()


def _flight_errors(sim: Simulator, tr: Trace, after_s: float) -> tuple[float, float]:
    """(max |roll| or |pitch| in degrees, max distance to the setpoint in m), airborne after ``after_s``."""
    air = tr.armed & ~tr.on_ground & (tr.t_s >= after_s)
    assert air.sum() > 10
    att = float(np.degrees(np.abs(tr.true_euler_rad[air, :2])).max())
    sp = np.array([sim.mission.setpoint(float(t)).pos_ned_m for t in tr.t_s[air]])
    pos = float(np.linalg.norm(tr.true_pos_ned_m[air] - sp, axis=1).max())
    return att, pos


# --- the spec ---------------------------------------------------------------------------------------
def test_parse_good_specs() -> None:
    spec = parse_airframe(EXAMPLE)
    factors = (spec.mass, spec.inertia, spec.arm, spec.thrust, spec.yaw, spec.drag)
    assert factors == (1.3, 0.7, 1.2, 0.8, 1.3, 1.5)
    assert (spec.lag_s, spec.delay_s, spec.cg_mm, spec.spread) == (0.05, 0.02, 10.0, 0.04)
    assert spec.cgx_mm is None and spec.cgy_mm is None
    assert parse_airframe(spec.to_text()) == spec
    assert parse_airframe(" CGX = -12 , cgy=3,,") == AirframeSpec(cgx_mm=-12.0, cgy_mm=3.0)
    assert parse_airframe("").neutral and parse_airframe("mass=1").neutral
    assert parse_airframe("").to_text() == ""
    assert not parse_airframe("lag=0.03").neutral  # explicit lag: not "nominal lag" even if equal
    assert set(AIRFRAME_KEYS) == {"mass", "inertia", "arm", "thrust", "yaw", "drag", "lag", "delay", "cg",
                                  "cgx", "cgy", "spread"}


@pytest.mark.parametrize(("text", "message"), [
    ("foo=1", "key 'foo' is unknown (expected one of mass, inertia"),
    ("mass=heavy", "mass='heavy' is not a number (expected a factor in (0, 10])"),
    ("mass=0", "mass='0' is out of range"),
    ("lag=-0.01", "lag='-0.01' is out of range (expected a motor time constant in s in [0, 0.5])"),
    ("spread=0.7", "spread='0.7' is out of range"),
    ("thrust=nan", "thrust='nan' is out of range"),
    ("lag", "item 'lag': expected KEY=VALUE"),
    ("mass=1,MASS=2", "key 'mass' given twice"),
    ("cg=5,cgx=2", "give either cg"),
])
def test_parse_bad_specs(text: str, message: str) -> None:
    with pytest.raises(ValueError) as e:
        parse_airframe(text)
    assert message in str(e.value)


def test_cannot_hover() -> None:
    quad = quad_x()
    with pytest.raises(ValueError, match=r"cannot hover: the 4 motors give 13.4 N at full thrust"):
        parse_airframe("thrust=0.3").realise(quad, 0)  # less thrust than weight
    with pytest.raises(ValueError, match=r"cannot hover: motor \d would need 9\d.\d % of its maximum thrust"):
        parse_airframe("thrust=0.34").realise(quad, 0)  # above HOVER_FRACTION_MAX
    with pytest.raises(ValueError, match=r"cannot hover: motor \d would need negative thrust"):
        parse_airframe("cgx=200").realise(quad, 0)  # CG outside the rotors
    ok = parse_airframe("thrust=0.4").realise(quad, 0)
    assert ok.hover_fractions().max() < HOVER_FRACTION_MAX


def test_cli_airframe_errors_exit_2_with_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "x.tlog"
    for argv, text in [(["--airframe", "wobble=2"], "--airframe: key 'wobble' is unknown"),
                       (["--airframe", "mass=x"], "--airframe: mass='x' is not a number"),
                       (["--airframe", "thrust=0.3"], "--airframe: cannot hover"),
                       (["--vibration", "-1"], "--vibration: expected an amplitude"),
                       (["--vibration", "nan"], "--vibration: expected an amplitude")]:
        assert main(["--tlog", str(out), "--fast", *argv]) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith(f"python -m sitl_stub: error: {text}") and err.count("\n") == 1, (argv, err)
        assert not out.exists()
    # and the real process
    r = subprocess.run([sys.executable, "-m", "sitl_stub", "--tlog", str(out), "--airframe", "mass=1,foo=2"],
                       capture_output=True, text=True, timeout=60, cwd=REPO,
                       env={**os.environ, "PYTHONPATH": str(REPO)})
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "key 'foo' is unknown" in r.stderr, r.stderr


def test_help_mentions_the_new_options(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    for text in ("--airframe SPEC", "--anonymous", "--vibration RAD_S", "cgx", "spread", "SIM_STUB"):
        assert text in out, text


# --- the random draws -------------------------------------------------------------------------------
def test_airframe_is_deterministic_per_seed_and_spread_in_bounds() -> None:
    quad = quad_x()
    spec = parse_airframe("spread=0.04,cg=10")
    a, b, c = spec.realise(quad, 5), spec.realise(quad, 5), spec.realise(quad, 6)
    assert a == b and a.thrust_factors != c.thrust_factors and a.cg_offset_m != c.cg_offset_m
    for af in (a, c):
        assert all(0.96 <= f <= 1.04 for f in af.thrust_factors) and len(set(af.thrust_factors)) == 4
        assert np.hypot(*af.cg_offset_m) == pytest.approx(0.010)
    # the draws do not depend on which keys are used: the same spread factors without the cg key
    assert parse_airframe("spread=0.04").realise(quad, 5).thrust_factors == a.thrust_factors
    assert parse_airframe("cg=10").realise(quad, 5).cg_offset_m == a.cg_offset_m
    many = np.array([parse_airframe("spread=0.1").realise(hexa_x(), s).thrust_factors for s in range(40)])
    assert many.min() >= 0.9 and many.max() <= 1.1 and many.std() > 0.04  # uniform on [0.9, 1.1]
    assert parse_airframe("cgx=7,cgy=-3").realise(quad, 1).cg_offset_m == (0.007, -0.003)
    # the true body: factors on the nominal frame, lag replaced
    af = parse_airframe(EXAMPLE).realise(quad, 2)
    p, n = af.params, quad
    assert p.mass_kg == pytest.approx(1.3 * n.mass_kg)
    assert p.max_thrust_n == pytest.approx(0.8 * n.max_thrust_n)
    assert p.inertia_kg_m2 == pytest.approx(tuple(0.7 * v for v in n.inertia_kg_m2))
    assert p.motors[0].arm_m == pytest.approx(1.2 * n.motors[0].arm_m)
    assert p.k_yaw_m == pytest.approx(1.3 * n.k_yaw_m)
    assert p.drag_n_per_m_s == pytest.approx(1.5 * n.drag_n_per_m_s)
    assert p.motor_time_constant_s == 0.05 and af.delay_steps(400) == 8 and af.nominal == n


def test_untidiness_never_changes_the_noise_and_gust_streams() -> None:
    """The airframe, estimator and vibration streams are separate: sensor-noise draws and gusts stay."""
    m = make_mission("hover", 3)
    wind = WindModel((1.0, 0.0, 0.0), (0.5, 0.5, 0.1))
    plain = Simulator(mission=m, seed=9, wind=wind).run(3, out_hz=50)
    untidy = Simulator(mission=m, seed=9, wind=wind, airframe=parse_airframe(EXAMPLE)).run(3, out_hz=50)
    assert not np.array_equal(plain.true_pos_ned_m, untidy.true_pos_ned_m)  # a different flight ...
    np.testing.assert_array_equal(plain.wind_ned_m_s, untidy.wind_ned_m_s)  # ... in the same gusts
    np.testing.assert_allclose(plain.pos_ned_m - plain.true_pos_ned_m,
                               untidy.pos_ned_m - untidy.true_pos_ned_m, atol=1e-12)  # same noise draws
    np.testing.assert_allclose(plain.rates_rad_s - plain.true_rates_rad_s,
                               untidy.rates_rad_s - untidy.true_rates_rad_s, atol=1e-12)


# --- flying it --------------------------------------------------------------------------------------
@pytest.mark.parametrize("spec", [HEAVY, LIGHT, EXAMPLE])
def test_airframe_30_percent_away_hovers_stably(spec: str) -> None:
    sim = Simulator(mission=make_mission("hover", 8), seed=4, airframe=parse_airframe(spec))
    tr = sim.run(8, out_hz=50)
    att, pos = _flight_errors(sim, tr, 0.0)
    assert att < 1.0 and pos < 0.1, (att, pos)  # a trimmed start: no transient either
    assert np.abs(tr.true_rates_rad_s).max() < 0.2
    assert not np.array_equal(tr.true_rates_rad_s, 0 * tr.true_rates_rad_s)  # flown on a noisy estimate


def test_airframe_30_percent_away_flies_the_box() -> None:
    ref_sim = Simulator(mission=make_mission("box"), seed=4)
    ref_att, ref_pos = _flight_errors(ref_sim, ref_sim.run(ref_sim.mission.duration_s, out_hz=10), 6.0)
    for frame, spec in ((quad_x(), HEAVY), (hexa_x(), LIGHT + ",cg=10,spread=0.03")):
        sim = Simulator(params=frame, mission=make_mission("box"), seed=4, airframe=parse_airframe(spec))
        tr = sim.run(sim.mission.duration_s, out_hz=10)
        att, pos = _flight_errors(sim, tr, 6.0)
        assert att < ref_att + 3.0 and pos < ref_pos + 0.3, (spec, att, ref_att, pos, ref_pos)
        assert tr.on_ground[-1] and not tr.armed[-1]  # landed and disarmed
        assert np.linalg.norm(tr.true_pos_ned_m[-1, :2]) < 0.5


def test_cg_offset_makes_the_heavy_side_work_harder_and_is_not_loe() -> None:
    # QUAD X: 1 front-right, 2 rear-left, 3 front-left, 4 rear-right
    for spec, heavy, light in (("cgx=20", (1, 3), (2, 4)), ("cgy=-20", (2, 3), (1, 4)),
                               ("cgx=15,cgy=15", (1,), (2,))):
        sim = Simulator(mission=make_mission("hover", 6), seed=1, airframe=parse_airframe(spec))
        tr = sim.run(6, out_hz=50)
        steady = tr.t_s >= 3
        pwm = tr.pwm_us[steady].astype(float).mean(axis=0)
        assert min(pwm[i - 1] for i in heavy) > max(pwm[i - 1] for i in light) + 20, (spec, pwm)
        assert np.abs(np.degrees(tr.true_euler_rad[steady, :2])).max() < 0.5  # held level
        assert not tr.loe.any()
    # a random direction: the motors' extra PWM goes with their position along the CG offset
    sim = Simulator(mission=make_mission("hover", 6), seed=3, airframe=parse_airframe("cg=20"))
    tr = sim.run(6, out_hz=50)
    pwm = tr.pwm_us[tr.t_s >= 3].astype(float).mean(axis=0)
    cx, cy = sim.airframe.cg_offset_m
    along = [m.x_m * cx + m.y_m * cy for m in sim.params.motors]
    assert np.corrcoef(pwm, along)[0, 1] > 0.9


def test_spread_truth_loe_is_relative_to_the_motors_own_thrust() -> None:
    sim = Simulator(mission=make_mission("hover", 4), seed=2, airframe=parse_airframe("spread=0.08"),
                    faults=parse_faults("1:step:0.3@1", 4))
    kmax = sim.motor_max_thrust_n
    assert kmax == sim.airframe.motor_max_thrust_n and len(set(kmax)) == 4
    assert kmax == pytest.approx(tuple(sim.params.max_thrust_n * f for f in sim.airframe.thrust_factors))
    curve = sim.params.thrust_curve
    for s in sim.iter_samples(4, out_hz=20):
        for i in range(4):
            healthy = kmax[i] * curve.fraction_from_pwm(s.pwm_us[i])
            assert s.thrust_cmd_n[i] == pytest.approx((1.0 - s.loe[i]) * healthy, rel=1e-12)
        assert s.loe == ((0.3 if s.t_s >= 1 else 0.0), 0.0, 0.0, 0.0)


def test_delay_is_a_fifo_of_commands_at_physics_rate() -> None:
    sim = Simulator(mission=make_mission("box"), seed=1, airframe=parse_airframe("delay=0.02"))
    curve, kmax = sim.params.thrust_curve, sim.motor_max_thrust_n
    samples = list(sim.iter_samples(5, out_hz=400))  # arming and take-off: the PWM changes
    d = sim.airframe.delay_steps(400)
    assert d == 8
    changed = 0
    for k in range(d, len(samples)):
        past = samples[k - d].pwm_us
        want = [kmax[i] * curve.fraction_from_pwm(past[i]) for i in range(4)]
        assert samples[k].thrust_cmd_n == pytest.approx(want, rel=1e-12, abs=1e-12)
        changed += samples[k].pwm_us != past
    assert changed > 100


# --- anonymous parameters ---------------------------------------------------------------------------
def test_anonymous_parameters_have_the_true_hover_thrust() -> None:
    sim = Simulator(mission=make_mission("hover", 6), seed=5,
                    airframe=parse_airframe("mass=1.25,thrust=0.9,spread=0.05"))
    anon = MavlinkEmitter(sim, anonymous=True).params
    named = MavlinkEmitter(sim).params
    assert "SIM_STUB" not in anon and named["SIM_STUB"] == 1.0
    assert set(named) - set(anon) == {"SIM_STUB"}
    assert {"MOT_THST_HOVER", "MOT_SPIN_MIN", "FRAME_CLASS", "FRAME_TYPE", "SERVO4_FUNCTION"} <= set(anon)
    truth = sim.params.weight_n / sum(sim.motor_max_thrust_n)
    assert anon["MOT_THST_HOVER"] == pytest.approx(truth, rel=1e-12) == sim.hover_thrust_fraction
    assert truth != pytest.approx(VehicleParams().hover_thrust_fraction, rel=0.05)  # not the nominal one
    # ... and it is what the vehicle actually flies at: the mean thrust fraction of its hover
    tr = sim.run(6, out_hz=50)
    frac = np.vectorize(sim.params.thrust_curve.fraction_from_pwm)(tr.pwm_us[tr.t_s >= 2].astype(float))
    assert frac.mean() == pytest.approx(truth, rel=0.01)
    # the default: SIM_STUB and the nominal hover thrust, as before
    plain = MavlinkEmitter(Simulator()).params
    assert plain["SIM_STUB"] == 1.0 and plain["MOT_THST_HOVER"] == VehicleParams().hover_thrust_fraction


def test_cli_anonymous_vibrating_airframe_tlog(tmp_path: Path) -> None:
    common = ["--fast", "-q", "--mission", "hover", "--duration", "12", "--seed", "4",
              "--rates", "att=10,pos=10,servo=10", "--airframe", EXAMPLE]
    quiet, shaky = tmp_path / "quiet.tlog", tmp_path / "shaky.tlog"
    assert main(["--tlog", str(quiet), *common]) == 0
    assert main(["--tlog", str(shaky), *common, "--anonymous", "--vibration", "0.3"]) == 0
    msgs = {p: read_tlog(p) for p in (quiet, shaky)}
    params = {p: {m.param_id: m.param_value for m in ms if m.get_type() == "PARAM_VALUE"}
              for p, ms in msgs.items()}
    assert params[quiet]["SIM_STUB"] == 1.0 and "SIM_STUB" not in params[shaky]
    truth = parse_airframe(EXAMPLE).realise(quad_x(), 4).hover_thrust_fraction
    assert params[shaky]["MOT_THST_HOVER"] == pytest.approx(truth, rel=1e-6)
    for m in msgs[shaky]:
        assert "SIM" not in str(m.to_dict()).upper(), m  # nothing names the simulator
        if m.get_type() == "HEARTBEAT":
            assert m.autopilot == mav2.MAV_AUTOPILOT_ARDUPILOTMEGA and m.type == mav2.MAV_TYPE_QUADROTOR
    att = {p: np.array([[m.rollspeed, m.pitchspeed, m.yawspeed] for m in ms if m.get_type() == "ATTITUDE"])
           for p, ms in msgs.items()}
    assert len(att[shaky]) == len(att[quiet]) == 120  # 10 Hz
    assert (att[shaky].std(axis=0) > 5 * att[quiet].std(axis=0)).all()
    servo = {p: [(m.servo1_raw, m.servo2_raw, m.servo3_raw, m.servo4_raw) for m in ms
                 if m.get_type() == "SERVO_OUTPUT_RAW"] for p, ms in msgs.items()}
    assert servo[shaky] == servo[quiet]  # the same flight


# --- vibration --------------------------------------------------------------------------------------
@pytest.mark.parametrize("out_hz", [10, 50])
def test_vibration_shakes_the_reported_rates_only(out_hz: int) -> None:
    m = make_mission("hover", 10)
    calm = Simulator(mission=m, seed=6).run(10, out_hz=out_hz)
    shaky_sim = Simulator(mission=m, seed=6, vibration=Vibration(0.3))
    shaky = shaky_sim.run(10, out_hz=out_hz)
    for name in ("true_pos_ned_m", "true_euler_rad", "true_rates_rad_s", "pwm_us", "thrust_n", "pos_ned_m"):
        np.testing.assert_array_equal(getattr(calm, name), getattr(shaky, name), err_msg=name)
    assert (shaky.rates_rad_s.std(axis=0) > 10 * calm.rates_rad_s.std(axis=0)).all()
    assert shaky.rates_rad_s.std(axis=0) == pytest.approx([0.3 / np.sqrt(2)] * 3, rel=0.35)
    d_angle = np.abs(shaky.euler_rad - calm.euler_rad).max(axis=0)
    assert (d_angle > 0).all() and (d_angle < 0.3 * 0.005).all()  # amplitude x ~1.5 ms (1 / 2 pi f)


def test_vibration_is_at_the_rotor_frequency() -> None:
    sim = Simulator(mission=make_mission("hover", 2), seed=1, vibration=Vibration(0.3),
                    noise=SensorNoise.none())
    tr = sim.run(2, out_hz=400)  # Nyquist 200 Hz: the ~110 Hz of a hover is resolved
    r = tr.rates_rad_s[:, 0] - tr.true_rates_rad_s[:, 0]
    f = np.fft.rfftfreq(len(r), 1 / 400)
    peak = f[np.argmax(np.abs(np.fft.rfft(r - r.mean())))]
    hover = 200 * np.sqrt(sim.hover_thrust_fraction)
    assert 80 <= peak <= 160 and peak == pytest.approx(hover, rel=0.05)


# --- nothing changes without the options ------------------------------------------------------------
# sha256 of tlogs written by the simulator *before* --airframe / --anonymous / --vibration existed.
REFERENCE_TLOGS = [
    (["--mission", "box", "--duration", "12", "--seed", "3", "--fault", "1:step:0.3@6"],
     "67ed53d390c48ec7ca036bad6c68a776ff3c99d54410f2b44d8f872ee54a36d5"),
    (["--frame", "hexa", "--mission", "hover", "--duration", "6", "--seed", "5",
      "--fault", "2:ramp:0.05@1:0.5", "--rates", "att=10,pos=10,servo=10"],
     "6dc45a765dbece223c1b04cdd4f3c2510105338a83aae1b56f0f1c3014c39c41"),
    (["--frame", "octo", "--mission", "takeoff-hover-land", "--duration", "8", "--seed", "1"],
     "86985f7d82d5d5eb58ef0fdd73640e7dd6f1b1cdcebc0ea83ff26d148e686023"),
]


@pytest.mark.parametrize(("argv", "digest"), REFERENCE_TLOGS)
def test_default_tlog_bytes_unchanged(argv: list[str], digest: str, tmp_path: Path) -> None:
    out = tmp_path / "ref.tlog"
    assert main(["--fast", "-q", "--tlog", str(out), *argv]) == 0
    assert hashlib.sha256(out.read_bytes()).hexdigest() == digest


def test_default_simulator_samples_unchanged() -> None:
    """A gusty hexa box with a fault at 200 Hz control: the sample stream of the pre-airframe simulator."""
    sim = Simulator(params=hexa_x(), faults=parse_faults("3:step:0.2@2", 6), mission=make_mission("box"),
                    seed=11, wind=WindModel((1.0, 0.5, 0.0), (0.5, 0.5, 0.2)), controller_hz=200)
    digest = "a38122e8137b334a1132377dc37e0cc553765718c1aa6396f80f15daad45d562"
    assert _trace_digest(sim.run(8.0, out_hz=50)) == digest


def test_neutral_airframe_on_the_true_state_is_the_default() -> None:
    """The airframe code paths (CG arms, per-motor thrust, command FIFO, gains) are no-ops when neutral."""
    m = make_mission("box")
    kw = {"faults": parse_faults("2:step:0.3@4", 4), "mission": m, "seed": 8,
          "wind": WindModel((0.5, 0.0, 0.0), (0.3, 0.3, 0.1))}
    plain = Simulator(**kw).run(7, out_hz=100)
    neutral = Simulator(**kw, airframe=AirframeSpec(), estimator=EstimatorModel.perfect(),
                        gains=None).run(7, out_hz=100)
    assert _trace_digest(plain) == _trace_digest(neutral)
    hov = make_mission("hover", 2)
    assert _trace_digest(Simulator(mission=hov).run(2)) == _trace_digest(
        Simulator(mission=hov, airframe=AirframeSpec(), estimator=EstimatorModel.perfect()).run(2))
    # an explicit Airframe object works too, and must belong to the frame given
    af = parse_airframe("mass=1.1").realise(quad_x(), 0)
    assert isinstance(af, Airframe) and Simulator(params=quad_x(), airframe=af).params == af.params
    with pytest.raises(ValueError, match="realised on another frame"):
        Simulator(params=hexa_x(), airframe=af)


def test_default_emitter_stream_rates_unchanged() -> None:
    """The emitter's defaults: same parameters (SIM_STUB included) as ever without the new options."""
    em = MavlinkEmitter(Simulator(params=hexa_x()), rates=StreamRates.from_text("att=10"))
    assert em.params["SIM_STUB"] == 1.0 and not em.anonymous
    assert em.params["MOT_THST_HOVER"] == hexa_x().hover_thrust_fraction
