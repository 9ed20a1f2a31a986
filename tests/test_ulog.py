"""The PX4 ULog reader on real logs (RflyMAD SIL/HIL motor-fault cases, pyulog's PX4 SITL sample), and
what truncated or foreign files do to it."""

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import REAL_DATA as REAL
from pyulog import ULog

from mavhealth.errors import InputError
from mavhealth.events import Estimate
from mavhealth.ingest.records import Attitude, Heartbeat, LandedState, LocalPosition, ParamValue, ServoOutput
from mavhealth.ingest.ulog import (
    FaultEvent,
    UlogSource,
    _channel_order,
    _motor_channels,
    _pwm_limits,
    _servo,
    looks_like_ulog,
    quat_to_euler_zyx,
)
from mavhealth.pipeline import HealthMonitor
from mavhealth.vehicle import load_profile

SIL = REAL / "rflymad" / "TestCase_1_1000000000.ulg"
HIL = REAL / "rflymad" / "TestCase_1_2000000000.ulg"
SAMPLE = REAL / "misc" / "pyulog_sample_px4_events.ulg"
TLOG = REAL / "misc" / "UAVLogViewer_vtol.tlog"
LOGS = {"rflymad-sil": SIL, "rflymad-hil": HIL, "px4-sitl-sample": SAMPLE}


def _need(path: Path) -> Path:
    if not path.is_file():
        pytest.skip(f"real log {path} not found (the shared/ data directory beside the repo is missing)")
    return path


class Read:
    """A log read once: the source and its (record, raw) pairs."""

    def __init__(self, path: Path):
        self.path = path
        self.source = UlogSource(path)
        self.pairs = list(self.source)
        self.records = [r for r, _ in self.pairs]

    def of(self, kind):
        return [r for r in self.records if isinstance(r, kind)]

    def armed_windows(self):
        """(start_s, end_s) of each armed stretch, from the arming changes (log clock)."""
        ch = list(self.source.info.arming_changes)
        end = self.source.info.t_end_us / 1e6
        out = []
        for (t, armed), nxt in zip(ch, ch[1:] + [(end, None)], strict=True):
            if armed:
                out.append((t, nxt[0]))
        return out


@pytest.fixture(scope="module", params=list(LOGS), ids=list(LOGS))
def read(request):
    return Read(_need(LOGS[request.param]))


@pytest.fixture(scope="module")
def rflymad():
    return [Read(_need(p)) for p in (SIL, HIL)]


@pytest.fixture(scope="module")
def sample():
    return Read(_need(SAMPLE))


def _armed_at(windows, t_s):
    return any(a <= t_s < b for a, b in windows)


# -- every real log ---------------------------------------------------------------------------------
def test_a_px4_quad_heartbeat_comes_first(read):
    first = read.records[0]
    assert isinstance(first, Heartbeat)
    assert first.mav_type == 2 and first.autopilot == 12
    assert (first.sysid, first.compid) == (1, 1)
    hbs = read.of(Heartbeat)
    assert all(h.mav_type == 2 and h.autopilot == 12 for h in hbs)
    assert all(h.system_status == (4 if h.armed else 3) for h in hbs)
    # about one per second of log time, plus the arming changes
    assert read.source.info.duration_s - 2 <= len(hbs) <= read.source.info.duration_s + 5


def test_parameters_follow_the_first_heartbeat(read):
    params = read.of(ParamValue)
    ulog = ULog(str(read.path), message_name_filter_list=[])
    assert len(params) == len(ulog.initial_parameters) + len(ulog.changed_parameters)
    assert all(isinstance(read.records[i], ParamValue) for i in range(1, 1 + len(ulog.initial_parameters)))
    by_name = {p.name: p.value for p in params[: len(ulog.initial_parameters)]}
    assert by_name["MAV_TYPE"] == 2.0


def test_one_attitude_per_vehicle_attitude_sample_in_radians(read):
    att = read.of(Attitude)
    ulog = ULog(str(read.path), message_name_filter_list=["vehicle_attitude"])
    n = len(ulog.data_list[0].data["timestamp"])
    assert 0.98 * n <= len(att) <= n
    windows = read.armed_windows()
    fault = read.source.info.fault_injection_s
    hover = [a for a in att if _armed_at(windows, a.t_boot_ms / 1e3)
             and (fault is None or a.t_boot_ms / 1e3 < fault)]
    assert len(hover) > 100
    assert max(abs(a.roll_rad) for a in hover) < 0.5 and max(abs(a.pitch_rad) for a in hover) < 0.5
    assert all(-math.pi <= a.yaw_rad <= math.pi for a in att)
    assert max(abs(a.rollspeed_rad_s) for a in hover) < 3.0  # rad/s, not deg/s
    assert read.source.info.rate_source == "vehicle_angular_velocity.xyz"


def test_yaw_agrees_with_px4s_own_heading(read):
    """vehicle_local_position.heading is PX4's yaw: checks the quaternion → Euler conversion."""
    lp = ULog(str(read.path), message_name_filter_list=["vehicle_local_position"]).data_list[0].data
    att = read.of(Attitude)
    t_us = np.array([a.t_boot_ms * 1000 for a in att])
    yaw = np.array([a.yaw_rad for a in att])
    k = np.searchsorted(t_us, lp["timestamp"].astype(np.int64))
    ok = k < len(att)
    err = np.angle(np.exp(1j * (yaw[k[ok]] - lp["heading"][ok])))
    assert np.median(np.abs(err)) < 0.01


def test_local_positions_are_the_valid_ones(read):
    pos = read.of(LocalPosition)
    lp = ULog(str(read.path), message_name_filter_list=["vehicle_local_position"]).data_list[0].data
    valid = lp["xy_valid"].astype(bool) & lp["z_valid"].astype(bool) & lp["v_xy_valid"].astype(bool) \
        & lp["v_z_valid"].astype(bool)
    assert len(pos) == int(valid.sum()) > 100
    assert read.source.stats.bad >= len(lp["timestamp"]) - len(pos)
    assert all(math.isfinite(p.d_m) and abs(p.d_m) < 100 for p in pos)


def test_servo_outputs_are_pwm_us_for_the_motors_while_armed(read):
    windows = read.armed_windows()
    servo = [s for s in read.of(ServoOutput) if _armed_at(windows, s.t_boot_us / 1e6)]
    assert len(servo) > 50
    assert all(len(s.pwm_us) == 16 and s.port == 0 for s in servo)
    assert all(900 <= v <= 2100 for s in servo for v in s.pwm_us[:4])
    assert np.mean([s.pwm_us[:4] for s in servo]) > 1150  # flying, not idling at the minimum
    assert read.source.info.output_scale == "pwm"
    assert read.source.info.output_source == "actuator_outputs"


def test_arming_changes_are_found(read):
    changes = read.source.info.arming_changes
    states = [a for _, a in changes]
    assert True in states and states[-1] is False  # every one of these logs ends disarmed
    assert all(a != b for a, b in zip(states, states[1:], strict=False))  # changes, not repeats
    hb_states = [h.armed for h in read.of(Heartbeat)]
    assert hb_states[-1] is False and True in hb_states


def test_time_order_is_monotonic(read):
    stamps = [raw.fields["timestamp"] for _, raw in read.pairs]
    assert all(a <= b for a, b in zip(stamps, stamps[1:], strict=False))
    t_us = [r.t_boot_ms * 1000 if hasattr(r, "t_boot_ms") else r.t_boot_us
            for r in read.records if isinstance(r, (Attitude, LocalPosition, ServoOutput))]
    assert all(a <= b + 999 for a, b in zip(t_us, t_us[1:], strict=False))  # ms floor vs µs
    assert read.source.progress() == 1.0


def test_raw_messages_are_plain_and_named_by_topic(read):
    for _, raw in read.pairs[:50] + read.pairs[-50:]:
        d = dict(raw.fields)
        assert raw.type in {"vehicle_status", "parameter", "vehicle_attitude", "vehicle_local_position",
                                  "actuator_outputs", "vehicle_land_detected", "battery_status"}
        assert all(type(v) in (int, float, str, bool, type(None)) for v in d.values())
        d["timestamp"] = -1  # a copy
        assert raw.fields["timestamp"] != -1


def test_landed_state_says_in_air_while_flying(read):
    landed = read.of(LandedState)
    assert {ls.landed_state for ls in landed} == {1, 2}
    assert landed[0].landed_state == 1


# -- fault ground truth --------------------------------------------------------------------------------
def test_rflymad_fault_injection_is_found_after_arming(rflymad):
    for r in rflymad:
        info = r.source.info
        t = info.fault_injection_s
        assert t is not None, r.path.name
        windows = r.armed_windows()
        assert _armed_at(windows, t), (r.path.name, t, windows)
        assert info.t_start_us / 1e6 < t < info.t_end_us / 1e6
        (ev,) = [e for e in r.source.fault_events if e.t_s == t]
        # motor fault (RflySim key 123450), motor 1 at health 0, the others healthy; case id = file name
        assert "id=123450" in ev.text and "controls=[0, 1, 1, 1]" in ev.text
        assert f"index={r.path.stem.rsplit('_', 1)[1]}" in ev.text
    sil, hil = rflymad
    assert abs(sil.source.info.fault_injection_s - sil.source.info.t_start_us / 1e6 - 33.064) < 0.01
    assert abs(hil.source.info.fault_injection_s - hil.source.info.t_start_us / 1e6 - 19.144) < 0.01


def test_log_messages_about_faults_are_events_but_not_injections(rflymad):
    info = rflymad[0].source.info
    texts = [e.text for e in info.fault_events]
    assert "log: [ekf2] primary EKF changed 3 (filter fault) -> 0" in texts
    early = replace(info, fault_events=(FaultEvent(1.0, "log: [x] motor failure"),
                                        FaultEvent(2.0, "rfly_ctrl_lxl: cleared (all zero)"),
                                        FaultEvent(3.0, "vehicle_command: MAV_CMD_INJECT_FAILURE unit=101")))
    assert early.fault_injection_s == 3.0


def test_a_healthy_log_has_no_fault_injection(sample):
    assert sample.source.info.fault_injection_s is None
    assert sample.source.fault_events == []


# -- the pipeline on a PX4 log -------------------------------------------------------------------------
def test_the_px4_sample_log_drives_the_health_monitor(sample):
    monitor = HealthMonitor(load_profile("sitl-quad"))
    estimates = []
    for rec in sample.records:
        estimates += [e for e in monitor.feed(rec) if isinstance(e, Estimate)]
    assert monitor.vehicle_type == "QUADROTOR" and monitor.params["MAV_TYPE"] == 2.0
    airborne = [e for e in estimates if e.gate == "airborne"]
    assert len(airborne) > 50
    (armed_from, armed_to), = sample.armed_windows()
    assert all(armed_from <= e.t_s <= armed_to for e in airborne)
    # each motor finite where judged, NaN with its reason where not (the first second: settling)
    assert all(len(e.loe) == 4 and all(math.isfinite(v) == (not e.not_judged or e.not_judged[i] == "")
                                       for i, v in enumerate(e.loe)) for e in airborne)
    assert sum(all(math.isfinite(v) for v in e.loe) for e in airborne) > len(airborne) // 2


# -- bad input -----------------------------------------------------------------------------------------
def test_a_truncated_log_yields_what_it_can_and_counts_the_cut(tmp_path):
    data = _need(HIL).read_bytes()
    cut = tmp_path / "cut.ulg"
    cut.write_bytes(data[: len(data) * 2 // 5 + 3])  # mid-message
    src = UlogSource(cut)
    recs = [r for r, _ in src]
    assert isinstance(recs[0], Heartbeat)
    assert len([r for r in recs if isinstance(r, Attitude)]) > 1000
    assert src.info.truncated and src.stats.bad >= 1 + src.skipped["vehicle_local_position not valid "
                                                                   "(xy/z/v_xy/v_z_valid false)"]
    assert not UlogSource(_need(HIL)).info.truncated


def test_a_log_cut_before_its_data_is_an_input_error(tmp_path):
    data = _need(HIL).read_bytes()
    for n in (16, 3000):
        cut = tmp_path / f"cut{n}.ulg"
        cut.write_bytes(data[:n])
        with pytest.raises(InputError, match=rf"cut{n}\.ulg: .*(truncated|ULog)"):
            list(UlogSource(cut))


def test_random_bytes_are_an_input_error_naming_the_file(tmp_path):
    junk = tmp_path / "junk.ulg"
    junk.write_bytes(np.random.default_rng(3).bytes(20000))
    assert not looks_like_ulog(junk)
    with pytest.raises(InputError, match=r"junk\.ulg: not a ULog file") as exc:
        UlogSource(junk)
    assert "\n" not in str(exc.value)
    with pytest.raises(InputError, match="no such file"):
        UlogSource(tmp_path / "missing.ulg")


def test_a_tlog_is_not_a_ulog():
    assert not looks_like_ulog(_need(TLOG))
    assert looks_like_ulog(_need(SAMPLE))
    with pytest.raises(InputError, match="not a ULog file"):
        UlogSource(TLOG)


def test_a_log_larger_than_the_limit_is_refused(tmp_path, monkeypatch):
    from mavhealth.ingest.ulog import source as ulog

    monkeypatch.setattr(ulog, "MAX_ULOG_BYTES", 1000)
    with pytest.raises(InputError, match="larger than"):
        UlogSource(_need(SAMPLE))


# -- the conversions, on made-up values ----------------------------------------------------------------
def test_quaternion_to_zyx_euler():
    rng = np.random.default_rng(5)
    eul = np.column_stack([rng.uniform(-3, 3, 200), rng.uniform(-1.5, 1.5, 200), rng.uniform(-3, 3, 200)])
    cr, sr = np.cos(eul[:, 0] / 2), np.sin(eul[:, 0] / 2)
    cp, sp = np.cos(eul[:, 1] / 2), np.sin(eul[:, 1] / 2)
    cy, sy = np.cos(eul[:, 2] / 2), np.sin(eul[:, 2] / 2)
    q = np.column_stack([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                         cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])
    np.testing.assert_allclose(quat_to_euler_zyx(q), eul, atol=1e-9)
    np.testing.assert_allclose(quat_to_euler_zyx(np.array([[math.cos(0.5), 0, 0, math.sin(0.5)]])),
                               [[0, 0, 1.0]], atol=1e-12)


def test_pwm_limits_and_motor_order_from_px4_parameters():
    lo, hi = _pwm_limits({"PWM_MAIN_MIN": 1075, "PWM_MAIN_MAX": 1950, "PWM_MAIN_MIN2": 1100,
                          "PWM_MAIN_MAX3": -1}, [0, 1, 2])
    assert lo.tolist() == [1075, 1100, 1075] and hi.tolist() == [1950, 1950, 1950]
    lo, hi = _pwm_limits({}, [0])
    assert (lo[0], hi[0]) == (1000, 2000)
    assert _motor_channels({"MAV_TYPE": 2}) is None
    funcs = {"PWM_MAIN_FUNC1": 103, "PWM_MAIN_FUNC2": 101, "PWM_MAIN_FUNC3": 0, "PWM_MAIN_FUNC4": 102,
             "PWM_MAIN_FUNC5": 104}
    chans = _motor_channels(funcs)
    assert chans == {3: 0, 1: 1, 2: 3, 4: 4}
    assert _channel_order(chans, 6) == [1, 3, 0, 4, 2, 5]
    assert _channel_order(None, 4) == [0, 1, 2, 3]


def test_normalised_outputs_become_pwm_in_motor_order():
    src = UlogSource(_need(SAMPLE))
    t = np.array([1000, 2000], dtype=np.uint64)
    topics = {"actuator_motors": {"timestamp": t, **{f"control[{i}]": np.array([0.0, 0.5]) for i in range(4)},
                                  **{f"control[{i}]": np.array([np.nan, np.nan]) for i in range(4, 12)}}}
    stream, source, scale = _servo(src, topics, {"PWM_MAIN_MIN": 1100, "PWM_MAIN_MAX": 1900})
    assert (source, scale) == ("actuator_motors", "normalised")
    rec, _ = stream.make(1)
    assert rec.pwm_us[:4] == (1500,) * 4 and rec.pwm_us[4:] == (0,) * 12
    outs = {"timestamp": t, "noutputs": np.array([4, 4]),
            **{f"output[{i}]": np.array([0.0, 0.25 * i]) for i in range(16)}}
    stream, source, scale = _servo(src, {"actuator_outputs": outs},
                                   {"PWM_MAIN_FUNC1": 102, "PWM_MAIN_FUNC2": 101})
    assert (source, scale) == ("actuator_outputs", "normalised")
    rec, _ = stream.make(1)
    assert rec.pwm_us[:4] == (1250, 1000, 1500, 1750) and set(rec.pwm_us[4:]) == {0}
