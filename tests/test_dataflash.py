"""The ArduPilot DataFlash reader (``mavhealth.ingest.dataflash``) on the real logs in ../shared/data/real
(rrc_ftc: ArduCopter 4.1 quad prototype, official SITL quad/hexa with a motor switched off; erlerobot:
ArduCopter 3.4), and on broken copies of them made in tmp_path."""

from __future__ import annotations

import logging
import math
import struct
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from pymavlink import DFReader

from mavhealth.errors import InputError
from mavhealth.events import Estimate
from mavhealth.ingest.dataflash import DataflashSource, looks_like_dataflash
from mavhealth.ingest.records import Attitude, Heartbeat, LocalPosition, ParamValue, ServoOutput
from mavhealth.pipeline import HealthMonitor
from mavhealth.vehicle import load_profile

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"
HOVER = "rrc_ftc/prototype/Hover_good_prop_hover_good_prop_hover_1.BIN"
HOVER_5MM = "rrc_ftc/prototype/Hover_5_mm_cut_hover_5_mm_cut_hover_1.BIN"
LINE_10MM = "rrc_ftc/prototype/Straight_line_10_mm_cut_straight_line_10_mm_cut_straight_line_1.BIN"
SIM_QUAD = "rrc_ftc/sim/quad-x_m1.bin"
SIM_HEXA = "rrc_ftc/sim/hexa-x_m1.bin"
ERLE = "erlerobot/erlebrain_APM_7.BIN"
TLOGS = ["phoenix/mission1_2018-09-17_16-44-06.tlog", "misc/UAVLogViewer_vtol.tlog"]
# log → (MAV_TYPE, motors)
FRAMES = {HOVER: (2, 4), HOVER_5MM: (2, 4), LINE_10MM: (2, 4), SIM_QUAD: (2, 4), SIM_HEXA: (13, 6),
          ERLE: (2, 4)}


def real(name: str) -> Path:
    path = DATA / name
    if not path.is_file():
        pytest.skip(f"real log {name} not found under {DATA} (CI puts a copy of shared/ beside the repo)")
    return path


_cache: dict[str, list] = {}


def records(name: str) -> list:
    """All (record, raw) of a real log, read once per test session."""
    if name not in _cache:
        _cache[name] = list(DataflashSource(real(name)))
    return _cache[name]


def _t_ms(rec) -> int | None:
    if isinstance(rec, ServoOutput):
        return rec.t_boot_us // 1000
    return getattr(rec, "t_boot_ms", None)


def timeline(name: str) -> list[tuple[float | None, object]]:
    """(time of the last timed record at or before it, record) for every record of a log."""
    t = None
    out = []
    for rec, _ in records(name):
        t = _t_ms(rec) if _t_ms(rec) is not None else t
        out.append((None if t is None else t / 1000.0, rec))
    return out


def arming_changes(name: str) -> list[tuple[float | None, bool, str]]:
    changes = []
    armed = None
    for (rec, raw), (t, _) in zip(records(name), timeline(name), strict=True):
        if isinstance(rec, Heartbeat) and rec.armed != armed:
            armed = rec.armed
            changes.append((t, armed, raw.fields["synthesised_from"]))
    return changes


def count_messages(path: Path, mtype: str) -> int:
    r = DFReader.DFReader_binary(str(path))
    try:
        return r.counts[r.name_to_id[mtype]]
    finally:
        r.close()


def message_offsets(path: Path, mtype: str) -> tuple[list[int], object]:
    r = DFReader.DFReader_binary(str(path))
    try:
        return list(r.offsets[r.name_to_id[mtype]]), r.formats[r.name_to_id[mtype]]
    finally:
        r.close()


def parm_offsets(path: Path, name: str) -> list[int]:
    """File offsets of the PARM messages for ``name`` (PARM: header 3, TimeUS Q, Name N (16), Value f)."""
    data = path.read_bytes()
    offs, _ = message_offsets(path, "PARM")
    key = name.encode().ljust(16, b"\0")
    return [o for o in offs if data[o + 11:o + 27] == key]


def parm_offset(path: Path, name: str) -> int:
    return parm_offsets(path, name)[0]


# -- detection and errors -------------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(FRAMES))
def test_dataflash_logs_are_detected(name):
    assert looks_like_dataflash(real(name))


@pytest.mark.parametrize("name", TLOGS)
def test_a_tlog_is_not_detected_as_dataflash_and_is_refused(name):
    path = real(name)
    assert not looks_like_dataflash(path)
    with pytest.raises(InputError, match="not an ArduPilot DataFlash log"):
        DataflashSource(path)


def test_random_bytes_and_an_empty_file_are_input_errors(tmp_path):
    rng = np.random.default_rng(3)
    noise = tmp_path / "noise.bin"
    noise.write_bytes(rng.integers(0, 256, 100_000, dtype=np.uint8).tobytes())
    empty = tmp_path / "empty.bin"
    empty.write_bytes(b"")
    for path in (noise, empty):
        assert not looks_like_dataflash(path)
        with pytest.raises(InputError) as err:
            list(DataflashSource(path))
        assert str(path) in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(InputError, match="no such file"):
        DataflashSource(tmp_path / "missing.bin")


def test_the_magic_followed_by_noise_is_an_input_error(tmp_path):
    rng = np.random.default_rng(4)
    path = tmp_path / "magic.bin"
    path.write_bytes(b"\xa3\x95\x80" + rng.integers(0, 256, 50_000, dtype=np.uint8).tobytes())
    assert looks_like_dataflash(path)
    with pytest.raises(InputError, match=str(path)):
        list(DataflashSource(path))


# -- what comes out of the real logs --------------------------------------------------------------------


@pytest.mark.parametrize("name", list(FRAMES))
def test_the_first_record_is_a_heartbeat_of_the_right_frame(name):
    first, raw = records(name)[0]
    mav_type, _ = FRAMES[name]
    assert isinstance(first, Heartbeat)
    assert (first.mav_type, first.autopilot, first.sysid, first.compid) == (mav_type, 3, 1, 1)
    assert raw.type == "HEARTBEAT" and raw.fields["type"] == mav_type
    assert {r.mav_type for r, _ in records(name) if isinstance(r, Heartbeat)} == {mav_type}


@pytest.mark.parametrize("name", list(FRAMES))
def test_times_are_monotonic_and_heartbeats_come_every_second(name):
    t_prev = -1
    since_hb_ms = []
    t_hb = None
    for rec, raw in records(name):
        t = _t_ms(rec)
        if isinstance(rec, Heartbeat):
            t_hb = None
            continue
        assert raw.type and isinstance(raw.fields, dict)
        if t is None:
            continue
        assert t >= t_prev, f"{type(rec).__name__} at {t} ms after {t_prev} ms"
        t_prev = t
        t_hb = t if t_hb is None else t_hb
        since_hb_ms.append(t - t_hb)
    assert max(since_hb_ms) <= 1000


@pytest.mark.parametrize("name", [HOVER, HOVER_5MM, LINE_10MM, SIM_QUAD, SIM_HEXA])
def test_parameters_include_the_hover_thrust(name):
    params = [r for r, _ in records(name) if isinstance(r, ParamValue)]
    assert len(params) == count_messages(real(name), "PARM")
    names = {p.name for p in params}
    assert {"MOT_THST_HOVER", "FRAME_CLASS", "MOT_SPIN_ARM"} <= names
    hover = [p.value for p in params if p.name == "MOT_THST_HOVER"]
    assert all(0.1 < v < 0.9 for v in hover)


@pytest.mark.parametrize("name", list(FRAMES))
def test_one_attitude_per_att_in_radians(name):
    att = [r for r, _ in records(name) if isinstance(r, Attitude)]
    assert abs(len(att) - count_messages(real(name), "ATT")) <= 1
    assert all(-math.pi < a.yaw_rad <= math.pi for a in att)
    assert all(abs(a.roll_rad) <= math.pi and abs(a.pitch_rad) <= math.pi / 2 for a in att)  # SITL tumbles
    assert max(abs(a.rollspeed_rad_s) for a in att) < 20  # rad/s; deg/s would reach hundreds
    assert max(abs(a.pitchspeed_rad_s) + abs(a.rollspeed_rad_s) for a in att) > 0.05  # rates are there


def test_a_hover_flight_stays_level():
    att = [r for r, _ in records(HOVER) if isinstance(r, Attitude)]
    assert max(abs(a.roll_rad) for a in att) < 1 and max(abs(a.pitch_rad) for a in att) < 1
    assert max(abs(a.roll_rad) for a in att) > 0.005  # not all zeros


def test_yaw_near_north_wraps_to_negative_angles():
    # the SITL hexa flies at yaw ≈ 359.7° (DataFlash 0..360): that is −0.3°, not +6.28 rad
    yaws = [r.yaw_rad for r, _ in records(SIM_HEXA) if isinstance(r, Attitude)]
    assert min(yaws) < -0.001 and max(yaws) <= math.pi


def test_attitude_rates_are_the_rate_message_of_the_same_loop():
    path = real(HOVER)
    r = DFReader.DFReader_binary(str(path))
    rates = []
    while (m := r.recv_match(type=["RATE"], strict=True)) is not None:
        rates.append((m.R, m.P, m.Y))
    r.close()
    att = [a for a, _ in records(HOVER) if isinstance(a, Attitude)]
    got = np.array([(a.rollspeed_rad_s, a.pitchspeed_rad_s, a.yawspeed_rad_s) for a in att])
    np.testing.assert_allclose(got, np.radians(rates[:len(att)]), rtol=1e-6, atol=1e-9)


def test_without_rate_the_gyro_of_imu_0_gives_the_rates(tmp_path):
    """A copy whose RATE format is renamed: the rates come from IMU (rad/s) and track RATE (deg/s).
    (The SITL log: in the prototype's, the roll and pitch rates are mostly vibration, and IMU samples
    10 ms from the RATE one are uncorrelated with it.)"""
    path = real(SIM_QUAD)
    data = bytearray(path.read_bytes())
    offs, _ = message_offsets(path, "FMT")
    fmt = next(o for o in offs if data[o + 5:o + 9] == b"RATE")
    data[fmt + 5:fmt + 9] = b"RATX"
    copy = tmp_path / "no_rate.bin"
    copy.write_bytes(bytes(data))
    src = DataflashSource(copy)
    imu = np.array([(a.rollspeed_rad_s, a.pitchspeed_rad_s, a.yawspeed_rad_s)
                    for a, _ in src if isinstance(a, Attitude)])
    assert src.facts.rate_type == "IMU"
    rate = np.array([(a.rollspeed_rad_s, a.pitchspeed_rad_s, a.yawspeed_rad_s)
                     for a, _ in records(SIM_QUAD) if isinstance(a, Attitude)])
    assert imu.shape == rate.shape
    for axis in range(3):
        assert np.corrcoef(imu[:, axis], rate[:, axis])[0, 1] > 0.95
        assert 0.8 < np.std(imu[:, axis]) / np.std(rate[:, axis]) < 1.25  # both rad/s


@pytest.mark.parametrize("name", list(FRAMES))
def test_local_position_from_ekf_core_0(name):
    pos = [r for r, _ in records(name) if isinstance(r, LocalPosition)]
    src_type = "NKF1" if name == ERLE else "XKF1"
    n_msgs = count_messages(real(name), src_type)
    # XKF1 is logged for two cores (C 0 and 1): half of them are core 0; NKF1 (EKF2, 3.4) is core 0 only
    assert len(pos) == (n_msgs if name == ERLE else pytest.approx(n_msgs / 2, abs=2))
    assert all(abs(p.d_m) < 200 and abs(p.vd_m_s) < 30 for p in pos)
    assert max(abs(p.d_m) for p in pos) > 1.0  # it flew


@pytest.mark.parametrize("name", list(FRAMES))
def test_servo_outputs_of_the_motors_while_armed(name):
    _, motors = FRAMES[name]
    armed = False
    seen = 0
    n_servo = 0
    for rec, _ in records(name):
        if isinstance(rec, Heartbeat):
            armed = rec.armed
        elif isinstance(rec, ServoOutput):
            n_servo += 1
            assert len(rec.pwm_us) == 16 and rec.port == 0
            if armed:
                seen += 1
                assert all(900 <= v <= 2100 for v in rec.pwm_us[:motors])
                if name != ERLE:  # Erle-Brain drives channels 5 and 6 too (camera gimbal, not motors)
                    assert sum(v > 0 for v in rec.pwm_us) == motors
    assert n_servo == count_messages(real(name), "RCOU")
    assert seen > 100


def test_arming_events_of_an_old_log_ev_10_and_11():
    assert [(a, s) for _, a, s in arming_changes(ERLE)] == [(False, "start"), (True, "EV"), (False, "EV")]
    t_disarm = arming_changes(ERLE)[2][0]
    assert 126.8 < t_disarm <= 126.98  # EV 11 at 126.972 s


def test_arming_events_of_a_new_log_arm_message():
    # this hover log has ARM (ArmState 1) and EV 10 at 55.22 s, and the disarm at 131.53 s
    changes = arming_changes(HOVER_5MM)
    assert [(a, s) for _, a, s in changes] == [(False, "start"), (True, "ARM"), (False, "ARM")]
    assert 55.0 < changes[1][0] <= 55.23 and 131.3 < changes[2][0] <= 131.53


@pytest.mark.parametrize("name, t_armed, t_disarmed", [(HOVER, (65.0, 66.0), (147.3, 147.55)),
                                                       (SIM_QUAD, (55.0, 57.0), None)])
def test_a_log_that_starts_armed_is_armed_once_the_motors_spin(name, t_armed, t_disarmed):
    """No arming event (SITL) or a disarm first (prototype): armed from the first RCOU at spin-arm PWM."""
    changes = arming_changes(name)
    assert changes[1][1] is True and changes[1][2] == "RCOU"
    assert t_armed[0] < changes[1][0] < t_armed[1]
    if t_disarmed is None:
        assert len(changes) == 2
    else:
        assert changes[2][1] is False and t_disarmed[0] < changes[2][0] <= t_disarmed[1]
    spin = DataflashSource(real(name))
    recs = list(spin)
    hb = next(i for i, (r, _) in enumerate(recs) if isinstance(r, Heartbeat) and r.armed)
    after = recs[hb + 1][0]
    assert isinstance(after, ServoOutput)
    motors = spin.facts.motor_channels
    assert min(after.pwm_us[c] for c in motors) >= spin.facts.spin_arm_pwm_us - 1
    before = [r for r, _ in recs[:hb] if isinstance(r, ServoOutput)]
    assert before and all(min(r.pwm_us[c] for c in motors) < spin.facts.spin_arm_pwm_us - 1 for r in before)


@pytest.mark.parametrize("name, t_change, motors", [(SIM_QUAD, 70.77, 4), (SIM_HEXA, 79.85, 6)])
def test_the_sitl_motor_off_log_changes_servo1_function_mid_flight(name, t_change, motors):
    tl = timeline(name)
    fn = [(t, r.value) for t, r in tl if isinstance(r, ParamValue) and r.name == "SERVO1_FUNCTION"]
    assert fn[0][1] == 33  # motor 1 at the start
    change = next(t for t, v in fn if v != 33)
    assert abs(change - t_change) < 0.15
    assert [v for _, v in fn][1:] == [1.0] * (len(fn) - 1)
    airborne = [r.d_m for t, r in tl if isinstance(r, LocalPosition) and abs(t - change) < 0.2]
    assert airborne and max(airborne) < -5  # more than 5 m up
    # ~1 s later the output drops to the bottom of its range (it first reads the 1500 of RC pass-through)
    c1 = [(t, r.pwm_us[0]) for t, r in tl if isinstance(r, ServoOutput) and t > change]
    t_off = next(t for t, v in c1 if v <= 1000)
    assert 0.8 < t_off - change < 1.5
    assert all(v == 1500 for t, v in c1[1:] if t < t_off)  # c1[0]: the RCOU of the same loop, before
    assert all(r.pwm_us[1:motors] != (0,) * (motors - 1) for t, r in tl if isinstance(r, ServoOutput)
               and t > t_off)


# -- broken copies ---------------------------------------------------------------------------------------


def test_a_truncated_log_yields_what_is_before_the_cut(tmp_path):
    path = real(HOVER)
    data = path.read_bytes()
    cut = tmp_path / "cut.bin"
    cut.write_bytes(data[:len(data) * 3 // 5 + 7])  # mid-message
    src = DataflashSource(cut)
    got = list(src)
    full = records(HOVER)
    n = len(got) - 20  # the last few may pair or interleave differently at the end
    assert n > 1000
    assert [r for r, _ in got[:n]] == [r for r, _ in full[:n]]
    last_t = max(_t_ms(r) or 0 for r, _ in got)
    assert 100_000 < last_t < max(_t_ms(r) or 0 for r, _ in full) - 20_000
    assert src.progress() == 1.0 and src.stats.bad == 0


def test_corrupt_bytes_are_skipped_counted_and_kept_off_stderr(tmp_path, capfd):
    path = real(HOVER)
    data = bytearray(path.read_bytes())
    rng = np.random.default_rng(5)
    data[1_000_000:1_003_000] = rng.integers(0, 256, 3000, dtype=np.uint8).tobytes()
    bad = tmp_path / "corrupt.bin"
    bad.write_bytes(bytes(data))
    capfd.readouterr()
    src = DataflashSource(bad)
    got = list(src)
    assert capfd.readouterr().err == ""  # pymavlink's indexer prints a line per bad byte otherwise
    assert src.stats.bad >= 1
    full = Counter(type(r).__name__ for r, _ in records(HOVER))
    part = Counter(type(r).__name__ for r, _ in got)
    assert 0 < full["Attitude"] - part["Attitude"] <= 5  # ~3 kB at ~20 kB/s of log: a few lost
    assert max(_t_ms(r) or 0 for r, _ in got) == max(_t_ms(r) or 0 for r, _ in records(HOVER))


def test_a_nan_value_is_skipped_and_counted(tmp_path):
    path = real(HOVER)
    data = bytearray(path.read_bytes())
    ofs = parm_offset(path, "MOT_SPIN_MAX")
    data[ofs + 27:ofs + 31] = struct.pack("<f", float("nan"))
    copy = tmp_path / "nan.bin"
    copy.write_bytes(bytes(data))
    src = DataflashSource(copy)
    names = [r.name for r, _ in src if isinstance(r, ParamValue)]
    assert src.stats.bad == 1
    assert names.count("MOT_SPIN_MAX") == [r.name for r, _ in records(HOVER)
                                           if isinstance(r, ParamValue)].count("MOT_SPIN_MAX") - 1


@pytest.mark.parametrize("frame_class, mav_type", [(3.0, 14), (4.0, 14), (5.0, 13), (7.0, 0), (6.0, 0)])
def test_frame_class_to_mav_type(tmp_path, frame_class, mav_type):
    path = real(HOVER)
    data = bytearray(path.read_bytes())
    ofs = parm_offset(path, "FRAME_CLASS")
    data[ofs + 27:ofs + 31] = struct.pack("<f", frame_class)
    copy = tmp_path / "frame.bin"
    copy.write_bytes(bytes(data))
    first = next(iter(DataflashSource(copy)))[0]
    assert isinstance(first, Heartbeat) and first.mav_type == mav_type
    if mav_type == 0:  # not a frame the monitor models: it says so
        with pytest.raises(InputError, match="GENERIC"):
            HealthMonitor().feed(first)


@pytest.mark.parametrize("name", [HOVER, SIM_HEXA])
def test_without_frame_class_the_motor_outputs_give_the_frame(tmp_path, caplog, name):
    path = real(name)
    data = bytearray(path.read_bytes())
    offsets = parm_offsets(path, "FRAME_CLASS")
    assert offsets
    for ofs in offsets:
        data[ofs + 11:ofs + 27] = b"FRAME_CLASX".ljust(16, b"\0")
    copy = tmp_path / "no_frame_class.bin"
    copy.write_bytes(bytes(data))
    with caplog.at_level(logging.INFO, logger="mavhealth.ingest.dataflash"):
        first = next(iter(DataflashSource(copy)))[0]
    assert first.mav_type == FRAMES[name][0]
    assert "SERVOn_FUNCTION" in caplog.text


def test_progress_goes_from_0_to_1():
    src = DataflashSource(real(SIM_QUAD))
    assert src.progress() == 0.0
    seen = []
    for i, _ in enumerate(src):
        if i % 100 == 0:
            seen.append(src.progress())
    assert seen == sorted(seen) and 0.0 <= seen[0] < 0.2 and seen[-1] > 0.9
    assert src.progress() == 1.0


# -- end to end -------------------------------------------------------------------------------------------


def test_a_prototype_hover_log_drives_the_health_monitor():
    """Smoke test: the records are enough for the monitor to identify the vehicle and estimate while
    airborne (the sitl-quad profile is not this vehicle: the LOE values mean nothing here)."""
    monitor = HealthMonitor(load_profile("sitl-quad"))
    gates = Counter()
    for rec, _ in records(HOVER):
        for ev in monitor.feed(rec):
            if isinstance(ev, Estimate):
                gates[ev.gate] += 1
                assert len(ev.loe) == 4
    assert monitor.vehicle_type == "QUADROTOR"
    assert monitor.params["FRAME_CLASS"] == 1 and "MOT_THST_HOVER" in monitor.params
    assert gates["airborne"] > 300  # ~75 s at 10 Hz between take-off and landing
    assert gates["disarmed"] > 0 and not monitor.armed  # disarmed at the end


# -- ArduCopter 3.x logs: TimeMS, Ch1.., IMU rates, no FRAME_CLASS, EKF1 ---------------------------------

OLD_ERLE = ["erlerobot/pxf_copter_09-10-2014_25.BIN", "erlerobot/pxf_copter_14-11-2014_118.BIN"]


@pytest.mark.parametrize("name", OLD_ERLE)
def test_an_arducopter_3_3_dev_log_with_timems_is_read(name):
    """These logs have TimeMS (not TimeUS), RCOU Ch1..Ch12, no RATE, PARM and EV without a time field, no
    FRAME_CLASS, and an EKF1 that did not fly the vehicle (AHRS_EKF_USE 0): this used to end in
    ``AttributeError: TimeUS``."""
    src = DataflashSource(real(name))
    got = [r for r, _ in src]
    assert isinstance(got[0], Heartbeat) and got[0].mav_type == 2  # QUAD
    assert src.facts.rate_type == "IMU" and src.facts.position_type is None
    atts = [r for r in got if isinstance(r, Attitude)]
    assert len(atts) == count_messages(real(name), "ATT")
    times = [a.t_boot_ms for a in atts]
    assert times == sorted(times) and 60_000 < times[0] < times[-1] < 700_000  # ms, not µs or s
    angles = np.array([(a.roll_rad, a.pitch_rad, a.yaw_rad) for a in atts])
    rates = np.array([(a.rollspeed_rad_s, a.pitchspeed_rad_s, a.yawspeed_rad_s) for a in atts])
    assert np.all(np.abs(angles) <= math.pi + 1e-9) and np.median(np.abs(angles[:, :2])) < 0.2  # rad
    assert 0.01 < np.median(np.abs(rates)) < 1.0  # rad/s
    motors = np.array([r.pwm_us[:4] for r in got if isinstance(r, ServoOutput)])
    assert motors.min() >= 1000 and motors.max() <= 2000 and motors.max() > 1500  # µs, it flew
    assert sum(isinstance(r, ParamValue) for r in got) == count_messages(real(name), "PARM")
    assert [h.armed for h in got if isinstance(h, Heartbeat)].count(True) > 10
    assert src.stats.bad == 0 and src.stats.stopped is None


def test_a_log_whose_att_has_no_time_field_is_refused_in_one_line(tmp_path):
    path = real(OLD_ERLE[0])
    data = bytearray(path.read_bytes())
    offs, _ = message_offsets(path, "FMT")
    att = next(o for o in offs if data[o + 5:o + 9] == b"ATT\0")
    assert bytes(data[att + 25:att + 31]) == b"TimeMS"
    data[att + 25:att + 31] = b"TimeXX"
    copy = tmp_path / "untimed.bin"
    copy.write_bytes(bytes(data))
    with pytest.raises(InputError, match="ATT without a TimeUS or TimeMS field"):
        list(DataflashSource(copy))
