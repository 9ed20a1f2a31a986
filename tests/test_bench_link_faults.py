"""bench/link_faults.py: every probe's tlog holds what the probe claims (read back from the file), and the
flood sender is paced and bounded. Two simulator flights, no replay: a few seconds."""

from __future__ import annotations

import socket
import time
from itertools import pairwise

import pytest

from bench import link_faults as lf


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("link_faults")
    fpath, hpath = lf.base_tlogs(3, tmp)
    return tmp, lf.read_tlog(fpath), lf.read_tlog(hpath)


def _built(flights, builder, **params):
    tmp, fault, healthy = flights
    recs, info = lf.BUILDERS[builder](fault, healthy, **params)
    path = tmp / f"{builder}-{abs(hash(tuple(sorted(params.items())))) % 10**8}.tlog"
    lf.write_tlog(path, recs)
    back = lf.read_tlog(path)  # what the file holds, decoded again (CRCs checked by pymavlink)
    assert len(back) == len(recs)
    assert [(r.t_us, r.sysid, r.compid, r.seq, r.type) for r in back] == \
        [(r.t_us, r.sysid, r.compid, r.seq, r.type) for r in recs]
    return back, info, fault


def _s(recs, r) -> float:
    return lf.log_s(recs, r.t_us)


def _same(a, b) -> bool:
    return [(r.t_us, r.sysid, r.compid, r.seq, r.raw) for r in a] == \
        [(r.t_us, r.sysid, r.compid, r.seq, r.raw) for r in b]


def _contiguous(recs, sender) -> bool:
    seqs = [r.seq for r in recs if r.sender == sender]
    return all((b - a) % 256 == 1 for a, b in pairwise(seqs))


def test_base_flight_is_what_the_probes_assume(flights):
    _, fault, healthy = flights
    assert {r.sender for r in fault} == {lf.AUTOPILOT} and _contiguous(fault, lf.AUTOPILOT)
    assert abs(lf.log_s(fault, fault[-1].t_us) - lf.DURATION_S) < 1.0
    att = [r for r in fault if r.type == "ATTITUDE"]
    assert all(abs(r.msg.time_boot_ms / 1000 - _s(fault, r)) < 1e-3 for r in att)  # log time = boot time
    params = {r.msg.param_id: r.msg.param_value for r in fault if r.type == "PARAM_VALUE"}
    assert params["SERVO1_FUNCTION"] == 33 and "SERVO17_FUNCTION" not in params
    assert len(healthy) > 5000 and fault != healthy
    back, info, _ = _built(flights, "control")
    assert [r.raw for r in back] == [r.raw for r in fault]
    assert lf.log_s(back, info["fault_t_us"]) == lf.T_FAULT_S


@pytest.mark.parametrize("mav_type,first", [(2, False), (18, False), (18, True)])
def test_companion_heartbeat(flights, mav_type, first):
    back, info, fault = _built(flights, "companion", mav_type=mav_type, first=first)
    hbs = [r for r in back if r.sender == (1, lf.COMPANION_COMPID)]
    assert len(hbs) == info["heartbeats"] >= 59 and all(r.type == "HEARTBEAT" for r in hbs)
    assert all(r.msg.type == mav_type and r.msg.autopilot == 0 and not r.msg.base_mode & 128 for r in hbs)
    assert all(b.t_us - a.t_us == 1_000_000 for a, b in pairwise(hbs))
    assert _contiguous(back, hbs[0].sender)
    first_hb = next(r for r in back if r.type == "HEARTBEAT")
    assert (first_hb.compid == lf.COMPANION_COMPID) is first
    assert _same([r for r in back if r.sender == lf.AUTOPILOT], fault)  # the autopilot's stream untouched


@pytest.mark.parametrize("hz,offset_ms", [(50.0, 7), (10.0, -4000)])
def test_gimbal_attitude(flights, hz, offset_ms):
    back, info, fault = _built(flights, "gimbal", hz=hz, clock_offset_ms=offset_ms)
    g = [r for r in back if r.sender == (1, lf.GIMBAL_COMPID)]
    assert all(r.type == "ATTITUDE" for r in g) and len(g) == info["attitudes"]
    span = lf.DURATION_S - max(0.0, -offset_ms / 1000)
    assert abs(len(g) - span * hz) <= 2
    assert all(abs(r.msg.time_boot_ms - (1000 * _s(back, r) + offset_ms)) <= 1 for r in g)
    yaws = [r.msg.yaw for r in g]
    assert max(yaws) - min(yaws) > 0.9 and all(abs(r.msg.pitch + 0.3) < 1e-6 for r in g)  # a pan, tilted
    own = [r for r in back if r.type == "ATTITUDE" and r.sender == lf.AUTOPILOT]
    assert abs(max(r.msg.yaw for r in own) - min(r.msg.yaw for r in own)) < 0.5  # the vehicle does not pan
    assert _same([r for r in back if r.sender == lf.AUTOPILOT], fault)


@pytest.mark.parametrize("compid", [1, lf.GIMBAL_COMPID])
def test_servo17_param(flights, compid):
    back, info, fault = _built(flights, "param", compid=compid)
    p = [r for r in back if r.type == "PARAM_VALUE" and r.msg.param_id == "SERVO17_FUNCTION"]
    assert len(p) == 1 and p[0].msg.param_value == 33.0 and p[0].compid == compid and p[0].sysid == 1
    assert abs(_s(back, p[0]) - 25.0) < 1e-6 < lf.T_FAULT_S - 25.0
    assert _contiguous(back, lf.AUTOPILOT) and len(back) == len(fault) + 1


def test_uptime_wraps_servo_time_before_the_fault(flights):
    back, info, fault = _built(flights, "uptime")
    off = lf.UPTIME_OFFSET_MS
    boot = [r for r in back if r.type in ("ATTITUDE", "LOCAL_POSITION_NED")]
    assert all(r.msg.time_boot_ms == off + round(1000 * _s(back, r)) for r in boot)
    servo = [r for r in back if r.type == "SERVO_OUTPUT_RAW"]
    wraps = [b for a, b in pairwise(servo) if b.msg.time_usec < a.msg.time_usec]
    assert len(wraps) == 1 and abs(_s(back, wraps[0]) - info["wrap_log_s"]) <= 0.05
    assert 4279.0 < off / 1000 + 10 < 4281.0  # 10 s into the flight (its hover) at ~4,280 s of uptime
    assert info["wrap_log_s"] + 5.0 < lf.log_s(back, info["fault_t_us"]) < lf.DURATION_S - 10.0
    assert all(r.msg.time_usec < 1 << 32 for r in servo) and _contiguous(back, lf.AUTOPILOT)
    assert [r.seq for r in back] == [r.seq for r in fault]


@pytest.mark.parametrize("stop_s", [45.0, 25.0])
def test_attitude_stream_stops(flights, stop_s):
    back, info, fault = _built(flights, "stream_stop", stop_s=stop_s)
    att = [r for r in back if r.type == "ATTITUDE"]
    assert abs(_s(back, att[-1]) - stop_s) <= 0.021 and info["dropped"] > 0
    for t in ("SERVO_OUTPUT_RAW", "LOCAL_POSITION_NED", "HEARTBEAT"):
        assert _s(back, [r for r in back if r.type == t][-1]) > lf.DURATION_S - 1.5
    assert _contiguous(back, lf.AUTOPILOT)  # the vehicle stopped sending: no sequence gap


@pytest.mark.parametrize("first_s,gap_s", [(None, 5.0), (20.0, 3.0)])
def test_reboot(flights, first_s, gap_s):
    back, info, fault = _built(flights, "reboot", first_s=first_s, gap_s=gap_s)
    att = [r for r in back if r.type == "ATTITUDE"]
    backs = [(a, b) for a, b in pairwise(att) if b.msg.time_boot_ms < a.msg.time_boot_ms]
    assert len(backs) == 1 and backs[0][1].msg.time_boot_ms == 0
    hb = [r for r in back if r.type == "HEARTBEAT"]
    assert max(b.t_us - a.t_us for a, b in pairwise(hb)) >= gap_s * 1e6
    j = next(k for k, r in enumerate(back) if r.t_us == info["reboot_t_us"])
    assert back[j].seq == 0 and back[j].type == "HEARTBEAT" and back[j - 1].t_us <= back[j].t_us - gap_s * 1e6
    onset = info["first_s"] + gap_s + lf.T_FAULT_S
    assert lf.log_s(back, info["fault_t_us"]) == pytest.approx(onset, abs=1e-6)
    assert [(r.t_us - info["reboot_t_us"], r.seq, r.raw) for r in back[j:]] == \
        [(r.t_us - fault[0].t_us, r.seq, r.raw) for r in fault]  # the faulted flight, from boot


def test_two_vehicles(flights):
    back, info, fault = _built(flights, "two_vehicles")
    assert back[0].type == "HEARTBEAT" and back[0].sysid == 2
    assert {r.sysid for r in back} == {1, 2}
    assert _same([r for r in back if r.sysid == 1], fault)
    assert _contiguous(back, (2, 1)) and _contiguous(back, (1, 1))


@pytest.mark.parametrize("kind", ["max0.3", "zero", "ffff", "spikes", "time0"])
def test_pwm(flights, kind):
    back, info, fault = _built(flights, "pwm", kind=kind)
    servo = [(a, b) for a, b in zip(fault, back, strict=True) if a.type == "SERVO_OUTPUT_RAW"]
    changed = [(a, b) for a, b in servo if a.raw != b.raw]
    assert len(changed) == info["frames"]
    ch = [f"servo{c}_raw" for c in range(1, 17)]
    if kind == "max0.3":
        assert all(b.msg.servo3_raw == 2000 and 20.0 <= _s(back, b) < 20.3 for _, b in changed)
        assert abs(len(changed) / 25 - 0.3) < 0.05
    elif kind in ("zero", "ffff"):
        v = 0 if kind == "zero" else 65535
        assert len(changed) == 5 and all(all(getattr(b.msg, c) == v for c in ch) for _, b in changed)
        assert any(_s(back, b) > lf.T_FAULT_S for _, b in changed)
    elif kind == "spikes":
        flying = [b for _, b in servo if _s(back, b) >= 5.0]
        assert 0.03 < len(changed) / len(flying) < 0.07
        for a, b in changed:
            diff = [c for c in ch if getattr(a.msg, c) != getattr(b.msg, c)]
            assert len(diff) == 1 and getattr(b.msg, diff[0]) == 2000 and diff[0] in ch[:4]
    else:
        assert len(changed) == len(servo) - 1 and all(b.msg.time_usec == 0 for _, b in servo)
    assert all(a.seq == b.seq for a, b in zip(fault, back, strict=True))


def test_every_case_builds_and_quick_is_a_subset():
    full, quick = lf.all_cases(False), lf.all_cases(True)
    assert all(c["builder"] in lf.BUILDERS or c["builder"] == "flood" for c in full)
    assert {c["probe"][0] for c in quick} == {str(i) for i in range(10)}  # the control and every probe
    assert {(c["id"], c["seed"]) for c in quick} <= {(c["id"], c["seed"]) for c in full}
    assert len({c["run"] for c in full}) == len(full)


def test_flood_sender_is_paced_and_bounded():
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(0.5)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        pkts = [bytes([i % 256]) * 20 for i in range(200)]
        t0 = time.monotonic()
        sent = lf.send_paced(tx, rx.getsockname(), pkts, rate=2000.0, max_s=5.0)
        assert sent["sent"] == 200 and 0.09 <= time.monotonic() - t0 < 1.0
        got = 0
        while got < 200:
            try:
                rx.recv(64)
                got += 1
            except TimeoutError:
                break
        assert got >= 150  # loopback at 2,000/s with an idle reader
        cut = lf.send_paced(tx, rx.getsockname(), pkts * 10, rate=1000.0, max_s=0.2)
        assert 150 <= cut["sent"] <= 260  # stopped by max_s, not by the count
    finally:
        rx.close()
        tx.close()
