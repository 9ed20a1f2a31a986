"""Tests of the simulator's MAVLink 2 output (``sitl_stub.mavlink_out``, ``python -m sitl_stub``)."""

from __future__ import annotations

import ast
import os
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav2
from tlogs import read_tlog

from sitl_stub import Simulator, hexa_x, make_mission, parse_faults, quad_x
from sitl_stub.__main__ import main
from sitl_stub.mavlink_out import (
    DEFAULT_RATES,
    TLOG_EPOCH_US,
    MavlinkEmitter,
    StreamRates,
    VehicleStatus,
    build_messages,
    due_messages,
    mav_type_for,
    open_link,
    parse_connection,
    vehicle_parameters,
)

REPO = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(REPO)}
F32 = np.float32

# The tlog fixture: a ground-start mission (disarmed, arming, flight, landing) with a fault.
MISSION, DURATION_S, SEED, FAULT = "takeoff-hover-land", 30.0, 3, "1:step:0.3@12"


def _tlog_records(path: Path) -> list[tuple[int, bytes]]:
    """Split a tlog into (µs stamp, packet) records; fails on anything but whole MAVLink 2 records."""
    data = path.read_bytes()
    out, i = [], 0
    while i < len(data):
        assert len(data) - i >= 8 + 12, f"truncated record at byte {i}"
        (t_us,) = struct.unpack_from(">Q", data, i)
        pkt_start = i + 8
        assert data[pkt_start] == 0xFD, f"not a MAVLink 2 packet at byte {pkt_start}"
        n = 12 + data[pkt_start + 1] + (13 if data[pkt_start + 2] & 1 else 0)
        assert pkt_start + n <= len(data), f"truncated packet at byte {pkt_start}"
        out.append((t_us, data[pkt_start:pkt_start + n]))
        i = pkt_start + n
    return out


def _make_tlog(path: Path, seed: int = SEED) -> Path:
    rc = main(["--tlog", str(path), "--fast", "--mission", MISSION, "--duration", str(DURATION_S),
               "--fault", FAULT, "--seed", str(seed), "-q"])
    assert rc == 0
    return path


@pytest.fixture(scope="module")
def tlog(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _make_tlog(tmp_path_factory.mktemp("tlog") / "run.tlog")


@pytest.fixture(scope="module")
def tlog_msgs(tlog: Path) -> list[mav2.MAVLink_message]:
    return read_tlog(tlog, strict=True)


def _of(msgs: list[mav2.MAVLink_message], kind: str) -> list[mav2.MAVLink_message]:
    return [m for m in msgs if m.get_type() == kind]


# --- the tlog ---------------------------------------------------------------------------------------
def test_tlog_message_counts_match_rates(tlog_msgs: list[mav2.MAVLink_message]) -> None:
    counts = Counter(m.get_type() for m in tlog_msgs)
    expected = {"ATTITUDE": 50, "LOCAL_POSITION_NED": 25, "SERVO_OUTPUT_RAW": 25, "HEARTBEAT": 1,
                "SYS_STATUS": 1, "EXTENDED_SYS_STATE": 1}
    for kind, hz in expected.items():
        assert abs(counts[kind] - hz * DURATION_S) <= 1, (kind, counts[kind])
    assert counts["PARAM_VALUE"] == len(vehicle_parameters(quad_x()))
    assert set(counts) == {*expected, "PARAM_VALUE"}


def test_tlog_records_time_and_ids(tlog: Path, tlog_msgs: list[mav2.MAVLink_message]) -> None:
    records = _tlog_records(tlog)
    assert len(records) == len(tlog_msgs)
    stamps = [t for t, _ in records]
    assert stamps[0] == TLOG_EPOCH_US and all(b >= a for a, b in zip(stamps, stamps[1:], strict=False))
    assert stamps[-1] < TLOG_EPOCH_US + DURATION_S * 1e6
    assert all(m.get_srcSystem() == 1 and m.get_srcComponent() == 1 for m in tlog_msgs)
    boot_ms = [m.time_boot_ms for m in tlog_msgs if hasattr(m, "time_boot_ms")]
    assert boot_ms[0] == 0 and all(b >= a for a, b in zip(boot_ms, boot_ms[1:], strict=False))
    att = _of(tlog_msgs, "ATTITUDE")
    assert [m.time_boot_ms for m in att] == [20 * i for i in range(len(att))]
    # the record stamp is the vehicle time of the message
    for (t_us, _), m in zip(records, tlog_msgs, strict=True):
        if m.get_type() == "ATTITUDE":
            assert t_us - TLOG_EPOCH_US == m.time_boot_ms * 1000
    seqs = [pkt[4] for _, pkt in records]
    assert all(b == (a + 1) % 256 for a, b in zip(seqs, seqs[1:], strict=False))


def test_tlog_heartbeat_and_landed_state(tlog_msgs: list[mav2.MAVLink_message]) -> None:
    hb = _of(tlog_msgs, "HEARTBEAT")
    mission = make_mission(MISSION, DURATION_S)
    assert all(m.type == mav2.MAV_TYPE_QUADROTOR and m.autopilot == mav2.MAV_AUTOPILOT_ARDUPILOTMEGA
               for m in hb)
    for i, m in enumerate(hb):  # one per second, at t = i s
        armed = mission.armed(float(i))
        assert bool(m.base_mode & mav2.MAV_MODE_FLAG_SAFETY_ARMED) == armed, i
        assert m.base_mode & mav2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert m.system_status == (mav2.MAV_STATE_ACTIVE if armed else mav2.MAV_STATE_STANDBY), i
    assert not hb[0].base_mode & mav2.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb[15].base_mode & mav2.MAV_MODE_FLAG_SAFETY_ARMED
    landed = [m.landed_state for m in _of(tlog_msgs, "EXTENDED_SYS_STATE")]
    assert landed[0] == mav2.MAV_LANDED_STATE_ON_GROUND and landed[15] == mav2.MAV_LANDED_STATE_IN_AIR
    assert landed[-1] == mav2.MAV_LANDED_STATE_ON_GROUND
    sys_status = _of(tlog_msgs, "SYS_STATUS")
    assert all(m.voltage_battery == 16000 for m in sys_status)


def test_tlog_parameters(tlog_msgs: list[mav2.MAVLink_message]) -> None:
    pv = _of(tlog_msgs, "PARAM_VALUE")
    values = {m.param_id: m.param_value for m in pv}
    assert values["MOT_THST_EXPO"] == F32(0.65)
    assert values["MOT_SPIN_MIN"] == F32(0.15) and values["MOT_PWM_MAX"] == 2000.0
    assert values["FRAME_CLASS"] == 1.0
    assert [values[f"SERVO{i}_FUNCTION"] for i in range(1, 5)] == [33.0, 34.0, 35.0, 36.0]
    assert "SERVO5_FUNCTION" not in values
    assert values["SIM_STUB"] == 1.0
    assert sorted(m.param_index for m in pv) == list(range(len(pv)))
    assert {m.param_count for m in pv} == {len(pv)}
    assert all(m.param_type == mav2.MAV_PARAM_TYPE_REAL32 for m in pv)


def test_tlog_values_equal_the_simulator(tlog_msgs: list[mav2.MAVLink_message]) -> None:
    sim = Simulator(params=quad_x(), faults=parse_faults([FAULT], 4),
                    mission=make_mission(MISSION, DURATION_S), seed=SEED)
    samples = list(sim.iter_samples(DURATION_S, 50))  # the default rates sample at 50 Hz
    att, pos = _of(tlog_msgs, "ATTITUDE"), _of(tlog_msgs, "LOCAL_POSITION_NED")
    servo = _of(tlog_msgs, "SERVO_OUTPUT_RAW")
    assert len(att) == len(samples)
    for m, s in zip(att, samples, strict=True):
        assert (m.roll, m.pitch, m.yaw) == tuple(F32(v) for v in s.euler_rad)
        assert (m.rollspeed, m.pitchspeed, m.yawspeed) == tuple(F32(v) for v in s.rates_rad_s)
    for m, s in zip(pos, samples[::2], strict=True):
        assert m.time_boot_ms == round(s.t_s * 1000)
        assert (m.x, m.y, m.z) == tuple(F32(v) for v in s.pos_ned_m)
        assert (m.vx, m.vy, m.vz) == tuple(F32(v) for v in s.vel_ned_m_s)
    for m, s in zip(servo, samples[::2], strict=True):
        assert m.time_usec == s.step * 2500 and m.port == 0
        assert (m.servo1_raw, m.servo2_raw, m.servo3_raw, m.servo4_raw) == s.pwm_us
        assert (m.servo5_raw, m.servo6_raw, m.servo7_raw, m.servo8_raw) == (0, 0, 0, 0)
    # the run really flew and the fault really acted: motor 1 works harder after it
    pwm = np.array([[m.servo1_raw, m.servo2_raw] for m in servo], dtype=float)
    flying = pwm[:, 0] > 1200
    assert flying.sum() > 0.5 * len(servo)
    t = np.arange(len(servo)) / 25.0
    before, after = flying & (t > 8) & (t < 12), flying & (t > 14) & (t < 18)
    assert (pwm[after, 0] - pwm[after, 1]).mean() > (pwm[before, 0] - pwm[before, 1]).mean() + 30


def test_tlog_is_deterministic(tlog: Path, tmp_path: Path) -> None:
    again = _make_tlog(tmp_path / "again.tlog")
    other = _make_tlog(tmp_path / "other.tlog", seed=SEED + 1)
    assert again.read_bytes() == tlog.read_bytes()
    assert other.read_bytes() != tlog.read_bytes()
    assert other.stat().st_size > 0


# --- pure parts --------------------------------------------------------------------------------------
def test_due_messages() -> None:
    periods = DEFAULT_RATES.periods(400)
    assert periods == {"SYS_STATUS": 400, "EXTENDED_SYS_STATE": 400, "ATTITUDE": 8,
                       "LOCAL_POSITION_NED": 16, "SERVO_OUTPUT_RAW": 16}
    assert due_messages(0, periods) == ("HEARTBEAT", "SYS_STATUS", "EXTENDED_SYS_STATE", "ATTITUDE",
                                        "LOCAL_POSITION_NED", "SERVO_OUTPUT_RAW")
    assert due_messages(8, periods) == ("ATTITUDE",)
    assert due_messages(16, periods) == ("ATTITUDE", "LOCAL_POSITION_NED", "SERVO_OUTPUT_RAW")
    assert due_messages(3, periods) == ()
    assert due_messages(400, {**periods, "ATTITUDE": 0}) == ("HEARTBEAT", "SYS_STATUS", "EXTENDED_SYS_STATE",
                                                            "LOCAL_POSITION_NED", "SERVO_OUTPUT_RAW")
    n = sum(len(due_messages(k, periods)) for k in range(4000))
    assert n == 10 * (50 + 25 + 25 + 3)


def test_rates_parse_and_refuse_non_divisors() -> None:
    r = StreamRates.from_text("att=100, servo=0.5,pos=0")
    assert (r.att_hz, r.servo_hz, r.pos_hz, r.sys_hz) == (100.0, 0.5, 0.0, 1.0)
    assert r.periods(400)["SERVO_OUTPUT_RAW"] == 800 and r.periods(400)["LOCAL_POSITION_NED"] == 0
    with pytest.raises(ValueError, match=r"att=30: expected a rate dividing the physics rate 400 Hz"):
        StreamRates.from_text("att=30").periods(400)
    with pytest.raises(ValueError, match=r"servo=1000"):
        StreamRates(servo_hz=1000).periods(400)
    with pytest.raises(ValueError, match=r"'gyro=5': expected STREAM=HZ"):
        StreamRates.from_text("gyro=5")
    with pytest.raises(ValueError, match=r"rate 'fast' is not a number"):
        StreamRates.from_text("att=fast")
    with pytest.raises(ValueError, match=r"StreamRates.att_hz: expected a finite rate >= 0 Hz"):
        StreamRates.from_text("att=-5")


def test_build_messages_frames_and_servo_channels() -> None:
    assert mav_type_for(4) == mav2.MAV_TYPE_QUADROTOR
    assert mav_type_for(6) == mav2.MAV_TYPE_HEXAROTOR and mav_type_for(8) == mav2.MAV_TYPE_OCTOROTOR
    with pytest.raises(ValueError, match="n_motors: expected one of"):
        mav_type_for(5)
    sim = Simulator(params=hexa_x(), faults=None, mission=make_mission("hover", 5), seed=0)
    s = sim.sample()
    status = VehicleStatus(armed=True, on_ground=False, mav_type=mav_type_for(6))
    hb, servo = build_messages(["HEARTBEAT", "SERVO_OUTPUT_RAW"], 1_234_567, status, s)
    assert hb.type == mav2.MAV_TYPE_HEXAROTOR and hb.custom_mode == 5 and hb.system_status == 4
    assert servo.time_usec == 1_234_567
    assert [getattr(servo, f"servo{i}_raw") for i in range(1, 9)] == [*s.pwm_us, 0, 0]
    (att,) = build_messages(["ATTITUDE"], 1_234_567, status, s)
    assert att.time_boot_ms == 1234 and att.roll == s.euler_rad[0]
    with pytest.raises(ValueError, match="expected a Sample for ATTITUDE"):
        build_messages(["ATTITUDE"], 0, status, None)
    params = vehicle_parameters(hexa_x())
    assert params["SERVO6_FUNCTION"] == 38.0 and "SERVO7_FUNCTION" not in params
    assert all(len(n) <= 16 for n in params) and list(params) == sorted(params)


def test_parse_connection() -> None:
    assert parse_connection("udpout:127.0.0.1:14550") == ("udpout", "127.0.0.1", 14550)
    assert parse_connection("udp:0.0.0.0:14550") == ("udpin", "0.0.0.0", 14550)
    for bad in ("serial:/dev/ttyS0", "udpout:127.0.0.1", "udpout:127.0.0.1:0", "udpout:127.0.0.1:x"):
        with pytest.raises(ValueError, match="connection"):
            parse_connection(bad)


# --- input, with a fake link (no sockets) ---------------------------------------------------------------
class FakeLink:
    """A link whose incoming messages are queued by the test; records what the vehicle writes."""

    def __init__(self) -> None:
        self.inbox: list[object] = []
        self.written: list[bytes] = []

    def write(self, buf: bytes) -> None:
        self.written.append(buf)

    def recv_msg(self) -> mav2.MAVLink_message | None:
        if not self.inbox:
            return None
        m = self.inbox.pop(0)
        if isinstance(m, Exception):
            raise m
        return m  # type: ignore[return-value]

    def close(self) -> None:
        pass


def _from_gcs(msg: mav2.MAVLink_message) -> mav2.MAVLink_message:
    """``msg`` as it arrives from a ground station (sysid 255, compid 190): packed and parsed back."""
    buf = msg.pack(mav2.MAVLink(None, srcSystem=255, srcComponent=190))
    parsed = mav2.MAVLink(None).parse_char(buf)
    assert parsed is not None
    return parsed


def _set_interval(msg_id: float, interval_us: float, target: int = 1) -> mav2.MAVLink_message:
    return _from_gcs(mav2.MAVLink_command_long_message(
        target, 1, mav2.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, interval_us, 0, 0, 0, 0, 0))


def _decode(packets: list[bytes]) -> list[mav2.MAVLink_message]:
    parser = mav2.MAVLink(None)
    return [parser.parse_char(p) for p in packets]


def test_emitter_commands_params_and_bad_input() -> None:
    link = FakeLink()
    em = MavlinkEmitter(Simulator(mission=make_mission("hover", 20), seed=0), [link])
    first = _decode(em.tick())
    assert [m.get_type() for m in first[:6]] == ["HEARTBEAT", "SYS_STATUS", "EXTENDED_SYS_STATE",
                                                 "ATTITUDE", "LOCAL_POSITION_NED", "SERVO_OUTPUT_RAW"]
    assert [m.get_type() for m in first[6:]] == ["PARAM_VALUE"] * len(em.params)
    assert link.written == [m.get_msgbuf() for m in first]

    def answers(*incoming: object) -> list[mav2.MAVLink_message]:
        link.inbox.extend(incoming)
        return [m for m in _decode(em.tick()) if m.get_type() in ("COMMAND_ACK", "PARAM_VALUE")]

    (ack,) = answers(_set_interval(mav2.MAVLINK_MSG_ID_ATTITUDE, 100_000))
    assert (ack.command, ack.result) == (mav2.MAV_CMD_SET_MESSAGE_INTERVAL, mav2.MAV_RESULT_ACCEPTED)
    assert (ack.target_system, ack.target_component) == (255, 190)
    assert em.periods["ATTITUDE"] == 40
    (ack,) = answers(_set_interval(mav2.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, 30_000))  # 33.3 Hz: rounded
    assert ack.result == mav2.MAV_RESULT_ACCEPTED and em.periods["SERVO_OUTPUT_RAW"] == 12
    (ack,) = answers(_set_interval(mav2.MAVLINK_MSG_ID_SYS_STATUS, -1))
    assert ack.result == mav2.MAV_RESULT_ACCEPTED and em.periods["SYS_STATUS"] == 0
    (ack,) = answers(_set_interval(mav2.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, 0))
    assert ack.result == mav2.MAV_RESULT_ACCEPTED and em.periods["SERVO_OUTPUT_RAW"] == 16
    (ack,) = answers(_set_interval(mav2.MAVLINK_MSG_ID_GPS_RAW_INT, 100_000))
    assert ack.result == mav2.MAV_RESULT_UNSUPPORTED
    (ack,) = answers(_set_interval(mav2.MAVLINK_MSG_ID_ATTITUDE, -7))
    assert ack.result == mav2.MAV_RESULT_DENIED and em.periods["ATTITUDE"] == 40
    assert answers(_set_interval(mav2.MAVLINK_MSG_ID_ATTITUDE, 20_000, target=2)) == []  # not for us
    assert em.periods["ATTITUDE"] == 40
    (ack,) = answers(_from_gcs(mav2.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)))
    assert (ack.command, ack.result) == (400, mav2.MAV_RESULT_UNSUPPORTED)

    (pv,) = answers(_from_gcs(mav2.MAVLink_param_request_read_message(1, 1, b"MOT_SPIN_MIN", -1)))
    assert pv.param_id == "MOT_SPIN_MIN" and pv.param_value == F32(0.15)
    (pv,) = answers(_from_gcs(mav2.MAVLink_param_request_read_message(1, 1, b"", 0)))
    assert pv.param_index == 0 and pv.param_id == next(iter(em.params))
    assert answers(_from_gcs(mav2.MAVLink_param_request_read_message(1, 1, b"NO_SUCH", -1))) == []
    assert len(answers(_from_gcs(mav2.MAVLink_param_request_list_message(1, 1)))) == len(em.params)
    (pv,) = answers(_from_gcs(mav2.MAVLink_param_set_message(1, 1, b"MOT_THST_EXPO", 0.2,
                                                             mav2.MAV_PARAM_TYPE_REAL32)))
    assert pv.param_value == F32(0.65)  # read-only: the unchanged value comes back

    # garbage and a misbehaving decoder are counted and dropped, never fatal
    bad = mav2.MAVLink(None)
    bad.robust_parsing = True
    junk = bad.parse_char(b"\xfd\x09\x00\x00\x00\x01\x01\x1e\x00\x00" + b"\x00" * 11)
    assert junk is not None and junk.get_type() == "BAD_DATA"
    assert answers(junk, ValueError("mangled"), struct.error("short")) == []
    assert em.bad_frames == 3
    (pv,) = answers(_from_gcs(mav2.MAVLink_param_request_read_message(1, 1, b"SIM_STUB", -1)))
    assert pv.param_value == 1.0

    # the new ATTITUDE rate: every 40 steps (10 Hz) from here on
    steps = []
    for _ in range(200):
        k = em.sim.step_index
        if any(m.get_type() == "ATTITUDE" for m in _decode(em.tick())):
            steps.append(k)
    assert len(steps) == 5 and all(s % 40 == 0 for s in steps)


# --- live on loopback -----------------------------------------------------------------------------------
def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for(conn: mavutil.mavfile, deadline: float, cond: object) -> mav2.MAVLink_message | None:
    """First message satisfying ``cond`` (a callable) before host time ``deadline``, else None."""
    while time.monotonic() < deadline:
        m = conn.recv_match(blocking=True, timeout=0.05)
        if m is not None and cond(m):  # type: ignore[operator]
            return m
    return None


def test_live_udp_loopback() -> None:
    port = _free_udp_port()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", dialect="ardupilotmega",
                                     source_system=255, source_component=190)
    link = open_link(f"udpout:127.0.0.1:{port}")
    em = MavlinkEmitter(Simulator(mission=make_mission("hover", 30), seed=1), [link])
    worker = threading.Thread(target=em.run, args=(20.0,), kwargs={"speed": 1.0}, daemon=True)
    worker.start()
    try:
        t0 = time.monotonic()
        assert _wait_for(gcs, t0 + 3, lambda m: m.get_type() == "HEARTBEAT") is not None
        assert _wait_for(gcs, t0 + 3, lambda m: m.get_type() == "ATTITUDE") is not None
        gcs.write(b"\xfd\x05garbage that is no MAVLink\x00\xff" * 3)  # must not hurt
        gcs.mav.command_long_send(1, 1, mav2.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                  mav2.MAVLINK_MSG_ID_ATTITUDE, 100_000, 0, 0, 0, 0, 0)
        ack = _wait_for(gcs, time.monotonic() + 2, lambda m: m.get_type() == "COMMAND_ACK")
        assert ack is not None and ack.command == mav2.MAV_CMD_SET_MESSAGE_INTERVAL
        assert ack.result == mav2.MAV_RESULT_ACCEPTED
        att = []
        end = time.monotonic() + 1.05
        while (m := _wait_for(gcs, end, lambda m: m.get_type() == "ATTITUDE")) is not None:
            att.append(m.time_boot_ms)
        assert 8 <= len(att) <= 13, att
        assert all(b - a == 100 for a, b in zip(att[1:], att[2:], strict=False)), att  # 10 Hz vehicle time
        gcs.mav.param_request_read_send(1, 1, b"MOT_SPIN_MIN", -1)
        pv = _wait_for(gcs, time.monotonic() + 2, lambda m: m.get_type() == "PARAM_VALUE"
                       and m.param_id == "MOT_SPIN_MIN")
        assert pv is not None and pv.param_value == F32(0.15)
    finally:
        em.request_stop("test")
        worker.join(5)
        link.close()
        gcs.close()
    assert not worker.is_alive()
    assert em.messages_received >= 2 and em.bad_frames >= 1


# --- the command line ------------------------------------------------------------------------------
def test_cli_bad_fault_spec(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "x.tlog"
    assert main(["--tlog", str(out), "--fault", "7:step:0.4@3"]) == 2
    err = capsys.readouterr().err
    assert "'7:step:0.4@3'" in err and "outside the frame's 4 motors" in err
    assert err.count("\n") == 1 and not out.exists()
    assert main(["--tlog", str(out), "--fault", "1:wobble@3"]) == 2
    assert "'1:wobble@3'" in capsys.readouterr().err


def test_cli_bad_rates_and_other_arguments(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "x.tlog"
    assert main(["--tlog", str(out), "--rates", "att=30"]) == 2
    err = capsys.readouterr().err
    assert "att=30" in err and "dividing the physics rate 400 Hz" in err and err.count("\n") == 1
    assert not out.exists()
    for argv, text in ((["--rates", "pos=7"], "pos=7"), (["--speed", "0"], "--speed"),
                       (["--duration", "-1"], "--duration"), (["--out", "udpout:127.0.0.1:99999"], "99999"),
                       (["--out", "serial:/dev/ttyS0"], "serial:/dev/ttyS0"),
                       (["--mission", "loop"], "invalid choice")):
        assert main(["--tlog", str(out), *argv]) == 2, argv
        assert text in capsys.readouterr().err, argv
    assert main([]) == 2 and "nothing to do" in capsys.readouterr().err


def test_cli_port_in_use(capsys: pytest.CaptureFixture[str]) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", 0))
        spec = f"udpin:127.0.0.1:{busy.getsockname()[1]}"
        assert main(["--out", spec, "--duration", "1", "--fast"]) == 2
    err = capsys.readouterr().err
    assert spec in err and "Address already in use" in err and "Traceback" not in err


def test_sigterm_leaves_a_readable_tlog(tmp_path: Path) -> None:
    out = tmp_path / "term.tlog"
    proc = subprocess.Popen([sys.executable, "-m", "sitl_stub", "--tlog", str(out), "--speed", "1",
                             "--duration", "30"], cwd=REPO, env=ENV, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 10
        started = False
        while not started and time.monotonic() < deadline:  # the start line comes after the handlers
            line = proc.stderr.readline()  # type: ignore[union-attr]
            started = "box mission" in line
            assert line or proc.poll() is None, "sitl_stub exited early"
        assert started
        time.sleep(1.5)
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(timeout=5)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stderr.close()  # type: ignore[union-attr]
    assert rc == 128 + signal.SIGTERM
    records = _tlog_records(out)  # whole records only
    msgs = read_tlog(out, strict=True)
    assert len(msgs) == len(records)
    n_att = sum(m.get_type() == "ATTITUDE" for m in msgs)
    assert 25 < n_att < 500  # ~1.5 s of a 30 s run at 50 Hz


@pytest.mark.slow
def test_cli_fast_box_tlog(tmp_path: Path) -> None:
    # its speed is a bench's to say (bench/fleet.py times every flight it makes), not a test's
    out = tmp_path / "box.tlog"
    r = subprocess.run([sys.executable, "-m", "sitl_stub", "--tlog", str(out), "--fast", "--duration", "120",
                        "-q"], cwd=REPO, env=ENV, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stderr == ""
    assert Counter(m.get_type() for m in read_tlog(out, strict=True))["ATTITUDE"] == 6000


# --- independence -------------------------------------------------------------------------------------
def test_mavlink_output_does_not_import_mavhealth() -> None:
    code = ("import sys, sitl_stub\n"
            "assert 'pymavlink' not in sys.modules, 'import sitl_stub pulled in pymavlink'\n"
            "import sitl_stub.mavlink_out, sitl_stub.__main__\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] == 'mavhealth'))")
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=ENV, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"
    for name in ("mavlink_out.py", "__main__.py"):
        tree = ast.parse((REPO / "sitl_stub" / name).read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                assert not any(a.name.split(".")[0] == "mavhealth" for a in node.names), name
            elif isinstance(node, ast.ImportFrom):
                assert (node.module or "").split(".")[0] != "mavhealth", name
