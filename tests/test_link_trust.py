"""What arrives on a real link besides the vehicle's autopilot, and what it must not do to the health.

Each test takes a simulator flight with a real fault (motor 1 loses 40 % at 25 s), rewrites its records
as a hostile link would carry them, and checks that the fault is still named, nothing else is, and
what happened is said. The cases are the probes of the reliability issue."""

from dataclasses import replace

import pytest

from mavhealth.events import Alert
from mavhealth.ingest.records import Attitude, Heartbeat, ParamValue, ServoOutput
from mavhealth.ingest.sources import TlogSource
from mavhealth.pipeline import HealthMonitor
from sitl_stub.__main__ import main as sim_main

FAULT_S = 25.0


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    path = tmp_path_factory.mktemp("trust") / "fault.tlog"
    assert sim_main(["--fast", "--tlog", str(path), "-q", "--mission", "takeoff-hover-land", "--duration",
                     "40", "--fault", f"1:step:0.4@{FAULT_S:g}", "--seed", "51"]) == 0
    return [rec for rec, _ in TlogSource(path)]


def _t_s(rec) -> float | None:
    if isinstance(rec, Attitude):
        return rec.t_boot_ms / 1e3
    if isinstance(rec, ServoOutput):
        return rec.t_boot_us / 1e6
    return None


def _run(records, monitor=None):
    mon = monitor or HealthMonitor()
    alerts = []
    for rec in records:
        alerts += [e for e in mon.feed(rec) if isinstance(e, Alert) and e.level != "ok"]
    return mon, alerts


def _named_only_motor_1(alerts):
    assert alerts, "the fault was missed"
    assert {a.motor for a in alerts} == {1}, [(a.t_s, a.text) for a in alerts]
    assert FAULT_S <= alerts[0].t_s <= FAULT_S + 1.0


def test_the_unaltered_flight_names_motor_1(flight):
    _named_only_motor_1(_run(flight)[1])


def test_a_companion_computers_disarmed_heartbeat_does_not_hide_the_fault(flight):
    """Same system, component 196, autopilot GENERIC, disarmed, 1 Hz: the monitor took it for the
    vehicle's arming state and the fault went unseen (LOE max 0.00)."""
    out, next_s = [], 0.0
    for rec in flight:
        t = _t_s(rec)
        if t is not None and t >= next_s:
            next_s = t + 1.0
            out.append(Heartbeat(2, 0, False, 3, sysid=1, compid=196))  # QUADROTOR type, GENERIC
            out.append(Heartbeat(18, 0, False, 3, sysid=1, compid=197))  # an onboard controller
        out.append(rec)
    mon, alerts = _run(out)
    _named_only_motor_1(alerts)
    assert any("component 196" in n and "Heartbeat" in n for n in mon.link_notes())


def test_a_gimbals_attitude_is_not_the_vehicles(flight):
    out = []
    for rec in flight:
        out.append(rec)
        if isinstance(rec, Attitude):
            out.append(replace(rec, t_boot_ms=rec.t_boot_ms + 7, yaw_rad=0.3, roll_rad=0.0, compid=154))
    mon, alerts = _run(out)
    _named_only_motor_1(alerts)
    assert mon.input_gaps <= 2
    assert any("component 154" in n and "Attitude" in n for n in mon.link_notes())


def test_a_parameter_from_another_component_changes_nothing(flight):
    """SIM_STUB = 1 from component 99 switched a real vehicle to the simulator's profile."""
    spoof = [ParamValue("SIM_STUB", 1.0, sysid=1, compid=99), ParamValue("MOT_PWM_MAX", 1500.0, compid=99)]
    mon, alerts = _run(flight[:50] + spoof + flight[50:])
    _named_only_motor_1(alerts)
    assert mon.params.get("MOT_PWM_MAX") != 1500.0


def test_a_model_parameter_changed_in_flight_waits_for_the_landing(flight):
    """MOT_PWM_MAX = 1500 mid-flight from the autopilot itself raised a critical."""
    i = next(k for k, r in enumerate(flight) if _t_s(r) is not None and _t_s(r) >= 15.0)
    mon, alerts = _run(flight[:i] + [ParamValue("MOT_PWM_MAX", 1500.0)] + flight[i:])
    _named_only_motor_1(alerts)
    assert any("MOT_PWM_MAX changed in flight" in n for n in mon.notes)
    assert mon.params["MOT_PWM_MAX"] == 1500.0  # applied once landed


def test_a_motor_on_an_output_above_16_is_said_not_a_silent_stop(flight):
    """SERVO17_FUNCTION = 33 (motor 1 on output 17) ended estimation silently."""
    i = next(k for k, r in enumerate(flight) if isinstance(r, Heartbeat)) + 1
    only_17 = [r for r in flight if not (isinstance(r, ParamValue) and r.name == "SERVO1_FUNCTION")]
    mon, alerts = _run(only_17[:i] + [ParamValue("SERVO17_FUNCTION", 33.0)] + only_17[i:])
    assert alerts == [] and "output 17" in (mon.why_no_estimate() or "")
    assert any("output 17" in n for n in mon.notes)
    # the same motor also on output 1 (ArduPilot allows it): read there
    both = [ParamValue("SERVO1_FUNCTION", 33.0), ParamValue("SERVO17_FUNCTION", 33.0)]
    mon, alerts = _run(flight[:i] + both + flight[i:])
    _named_only_motor_1(alerts)


def test_a_motor_on_output_17_is_read_from_port_1(flight):
    """Motors on outputs 17-32 (SERVO_OUTPUT_RAW port 1, as ArduPilot sends it after port 0) were
    refused: a frame with motor 1 on output 17 gave no estimate at all."""
    i = next(k for k, r in enumerate(flight) if isinstance(r, Heartbeat)) + 1
    out = [r for r in flight[:i]] + [ParamValue("SERVO17_FUNCTION", 33.0), ParamValue("SERVO1_FUNCTION", 0.0)]
    for r in flight[i:]:
        if isinstance(r, ParamValue) and r.name == "SERVO1_FUNCTION":
            continue
        if isinstance(r, ServoOutput):
            out.append(replace(r, pwm_us=(1500,) + r.pwm_us[1:]))  # output 1 is something else now
            out.append(replace(r, port=1, t_boot_us=r.t_boot_us + 40, pwm_us=(r.pwm_us[0],) + (0,) * 15))
            continue
        out.append(r)
    mon, alerts = _run(out)
    assert mon.unsupported is None and mon.why_no_estimate() is None
    _named_only_motor_1(alerts)


def test_after_71_minutes_of_uptime_the_output_checks_still_work(flight):
    """SERVO_OUTPUT_RAW.time_usec is a uint32: at 4,280 s of uptime it wraps, and the output checks
    compared it with the attitude time and never fired again."""
    shift_ms = 4_280_000

    def shifted(rec):
        if isinstance(rec, Attitude):
            return replace(rec, t_boot_ms=rec.t_boot_ms + shift_ms)
        if isinstance(rec, ServoOutput):
            return replace(rec, t_boot_us=(rec.t_boot_us + shift_ms * 1000) % (1 << 32))
        return rec

    mon, alerts, checked_s = HealthMonitor(), [], 0.0
    for rec in map(shifted, flight):
        alerts += [e for e in mon.feed(rec) if isinstance(e, Alert) and e.level != "ok"]
        checks = mon.judge.outputs.anomalies if mon.judge is not None else None
        if checks is not None and checks._window:
            checked_s = max(checked_s, checks._window[-1][0])
    _named_only_motor_1([replace(a, t_s=a.t_s - shift_ms / 1e3) for a in alerts])
    # the output checks kept looking at the outputs after the wrap (at 4,294.97 s)
    assert checked_s > (1 << 32) / 1e6 + 5.0


def test_attitude_that_stops_mid_flight_is_said_and_the_landing_raises_nothing(flight):
    """Said once, as it happens (a STATUSTEXT to the GCS, a line on the console), and when it is back."""
    from mavhealth.events import Notice

    out = [r for r in flight if not (isinstance(r, Attitude) and 20_000 <= r.t_boot_ms < 30_000)]
    mon, events = HealthMonitor(), []
    for rec in out:
        events += mon.feed(rec)
    alerts = [e for e in events if isinstance(e, Alert) and e.level != "ok" and e.t_s < 30.0]
    notices = [(round(e.t_s, 1), e.text) for e in events if isinstance(e, Notice)]
    assert [n[1] for n in notices] == ["mavhealth: no ATTITUDE, health paused",
                                       "mavhealth: ATTITUDE back, health resumed"], notices
    assert 20.4 <= notices[0][0] <= 20.6 and all(len(t) <= 50 for _, t in notices)
    out = [r for r in flight if not (isinstance(r, Attitude) and r.t_boot_ms >= 20_000)]
    mon, alerts = _run(out)
    assert alerts == [], [(a.t_s, a.text) for a in alerts]
    assert any("ATTITUDE stopped at t = 19.9" in n or "ATTITUDE stopped at t = 20.0" in n for n in mon.notes)


@pytest.mark.parametrize("hz", [3.0, 1.0])
def test_attitude_that_slows_mid_flight_pauses_health_once_and_the_fault_is_named_after(flight, hz):
    """ATTITUDE slowed to 3 Hz (every interval still under the gap) went on being estimated from without
    a word; at 1 Hz 'no ATTITUDE' / 'back' alternated every second, ten times each."""
    from mavhealth.events import Notice

    out, next_ms = [], 20_000.0
    for r in flight:
        if isinstance(r, Attitude) and 20_000 <= r.t_boot_ms < 30_000:
            if r.t_boot_ms < next_ms:
                continue
            next_ms += 1000.0 / hz
        out.append(r)
    mon, events = HealthMonitor(), []
    for rec in out:
        events += mon.feed(rec)
    notices = [e.text for e in events if isinstance(e, Notice)]
    assert len(notices) == 2 and notices[0].endswith("health paused") and "ATTITUDE" in notices[0], notices
    assert notices[1] == "mavhealth: ATTITUDE back, health resumed"
    alerts = [e for e in events if isinstance(e, Alert) and e.level != "ok"]
    # nothing judged while slow; the fault (at 25 s, inside the slow part) is named once it is back
    assert alerts and {a.motor for a in alerts} == {1} and 30.0 <= alerts[0].t_s <= 32.0, \
        [(a.t_s, a.text) for a in alerts]
    assert any("ATTITUDE slowed to" in n or "ATTITUDE stopped" in n for n in mon.notes)
    assert any("ATTITUDE came back" in n for n in mon.notes)


@pytest.mark.parametrize("bad", [(0, 0, 0, 0), (65535,) * 4, (2600, 1500, 1500, 1500)])
def test_pwm_the_vehicle_cannot_have_sent_is_bad_input_not_a_failure(flight, bad):
    """All-0 or all-65535 frames raised four criticals."""
    out, k = [], 0
    for r in flight:
        if isinstance(r, ServoOutput) and 12.0 <= r.t_boot_us / 1e6 < 14.0:
            k += 1
            if k % 3 == 0:
                r = replace(r, pwm_us=bad + r.pwm_us[4:])
        out.append(r)
    mon, alerts = _run(out)
    _named_only_motor_1(alerts)
    assert mon.bad_pwm > 0 and any("PWM the vehicle cannot have sent" in n for n in mon.link_notes())


def test_two_vehicles_on_the_link_are_named_and_sysid_picks(flight):
    """A second vehicle whose heartbeat came first hid the one meant, silently."""
    other = [replace(r, sysid=2) for r in flight if isinstance(r, Heartbeat | Attitude | ServoOutput
                                                                  | ParamValue)]
    mixed = [other[0]] + [x for pair in zip(flight, other[1:], strict=False) for x in pair]
    mon, _ = _run(mixed)
    assert mon.sysid == 2 and any("vehicles on the link: 1 (QUADROTOR), 2 (QUADROTOR)" in n
                                  for n in mon.link_notes())
    from mavhealth.pipeline import MonitorConfig

    mon, alerts = _run(mixed, HealthMonitor(None, MonitorConfig(sysid=1)))
    _named_only_motor_1(alerts)


def _frames(path):
    data, records, i = path.read_bytes(), [], 0
    while i + 8 + 12 <= len(data):  # 8-byte time, then a MAVLink 2 frame: 10 header + payload + 2 crc
        assert data[i + 8] == 0xFD
        n = 8 + 10 + data[i + 9] + 2 + (13 if data[i + 10] & 1 else 0)
        records.append(data[i:i + n])
        i += n
    return records


def test_packets_lost_on_the_link_are_counted_from_sequence_numbers(tmp_path_factory):
    """At 2,500 msg/s 14.8 % of packets were lost with 'gaps 0, bad 0'."""
    path = tmp_path_factory.mktemp("loss") / "sim.tlog"
    assert sim_main(["--fast", "--tlog", str(path), "-q", "--mission", "hover", "--duration", "10"]) == 0
    records = _frames(path)
    kept = [r for k, r in enumerate(records) if k % 7 != 3]
    lossy = path.with_name("lossy.tlog")
    lossy.write_bytes(b"".join(kept))
    src = TlogSource(lossy)
    assert sum(1 for _ in src) > 0
    lost, received = src.stats.seq_lost.get((1, 1), 0), src.stats.seq_received[(1, 1)]
    assert received == len(kept) and lost == len(records) - len(kept)
    # and the replay says so
    import json

    from mavhealth.cli import main

    main(["replay", str(lossy), "--mcap", str(lossy.with_suffix(".mcap"))])
    summary = json.loads(lossy.with_suffix(".summary.json").read_text())
    assert summary["input"]["lost"] == lost and summary["input"]["received"] == received
    assert any("14.3 % of the vehicle's MAVLink packets were lost" in n for n in summary["notes"])


@pytest.mark.parametrize("burst", [200, 300, 700])
def test_a_burst_of_lost_packets_longer_than_the_sequence_counter_is_counted(tmp_path_factory, burst):
    """The sequence number is a uint8: a burst of 300 lost looked like 44, one of 200 like a
    reordering (0 counted); a flood at 10,000 msg/s counted 3,102 of ~3,570. A swapped pair of
    packets is not loss."""
    path = tmp_path_factory.mktemp("burst") / "sim.tlog"
    assert sim_main(["--fast", "--tlog", str(path), "-q", "--mission", "hover", "--duration", "30"]) == 0
    records = _frames(path)
    start = len(records) // 2
    kept = records[:start] + records[start + burst:]
    kept[100], kept[101] = kept[101], kept[100]  # reordered, not lost
    lossy = path.with_name("burst.tlog")
    lossy.write_bytes(b"".join(kept))
    src = TlogSource(lossy)
    for _ in src:
        pass
    assert src.stats.seq_lost.get((1, 1), 0) == burst, src.stats.seq_lost


def test_a_reboot_is_said_and_the_second_boots_fault_is_named(flight):
    """After a reboot the vehicle flies again from time 0: its times are kept apart, the reboot is
    said (a live link asks for the streams again: ArduPilot streams nothing after a boot)."""
    first = [r for r in flight if _t_s(r) is None or _t_s(r) < 20.0]
    mon, alerts = _run(first + flight)
    assert mon.reboots == 1 and any("rebooted" in n for n in mon.notes)
    _named_only_motor_1(alerts)


@pytest.mark.parametrize("kind", ["spikes", "burst"])
def test_an_output_jumping_alone_is_a_glitch_not_a_motor_failure(flight, kind):
    """5 % of frames with one motor spiked to 2000 µs gave warnings on all four motors; 0.3 s of a
    healthy motor at 2000 µs gave a critical, after which the real motor-1 fault was not named."""
    import numpy as np

    rng = np.random.default_rng(7)
    out = []
    for r in flight:
        if isinstance(r, ServoOutput):
            t = r.t_boot_us / 1e6
            if (kind == "spikes" and t > 8.0 and rng.random() < 0.05) or \
                    (kind == "burst" and 15.0 <= t < 15.3):
                m = int(rng.integers(0, 4)) if kind == "spikes" else 2
                pwm = list(r.pwm_us)
                pwm[m] = 2000
                r = replace(r, pwm_us=tuple(pwm))
        out.append(r)
    mon, alerts = _run(out)
    _named_only_motor_1(alerts)
    assert mon.glitches > 0 and any("jumped alone" in n for n in mon.link_notes())


def test_outputs_whose_time_is_stuck_are_timed_by_arrival(flight):
    """SERVO_OUTPUT_RAW.time_usec stuck at 0: the first PWM was held (or, refused as stale, nothing
    was judged) and the fault was missed."""
    mon, alerts = _run([replace(r, t_boot_us=0) if isinstance(r, ServoOutput) else r for r in flight])
    _named_only_motor_1(alerts)
    assert mon.restamped_servo > 100 and any("timed by their arrival" in n for n in mon.link_notes())


def test_streams_are_asked_for_again_after_a_reboot_or_a_heartbeat_gap(flight):
    """ArduPilot streams nothing after a boot: no stream was asked for again after a reboot."""
    from mavhealth.ingest.sources import StreamRequests

    mon, asks = HealthMonitor(), StreamRequests()
    due = []
    host_s = 0.0
    first = [r for r in flight if _t_s(r) is None or _t_s(r) < 20.0]
    for k, rec in enumerate(first + flight):
        host_s += 0.004
        if k == len(first) + 10:
            host_s += 4.0  # the link went quiet for 4 s
        if mon.accepts(rec) and (mon.feed(rec) or True):
            if asks.due(mon, rec, host_s):
                due.append((k, mon.reboots))
    assert due[0][0] < 20  # once the vehicle is known
    assert any(k >= len(first) for k, _ in due)  # after the gap and the reboot
    assert mon.reboots == 1


def test_a_session_counts_each_record_of_the_vehicle_once(flight):
    """Session.push and HealthMonitor.feed both asked ``accepts``, so ``seen`` counted every record
    twice."""
    from collections import Counter

    from mavhealth.ingest.records import Raw
    from mavhealth.runner import Session

    mon = HealthMonitor()
    session = Session(mon, lambda m: [], "test")
    for rec in flight[:500]:
        session.push(rec, Raw("X", {}))
    expected = Counter(type(r).__name__ for r in flight[:500] if r.sysid == 1 and r.compid == 1)
    assert mon.seen == expected


def test_a_reboot_restarting_the_sequence_counter_is_not_loss(flight, tmp_path_factory):
    """After the reboot the sender's sequence starts at 0 again: a jump from 49 to 0 counted 206 lost."""
    path = tmp_path_factory.mktemp("reboot") / "sim.tlog"
    assert sim_main(["--fast", "--tlog", str(path), "-q", "--mission", "hover", "--duration", "10"]) == 0
    frames = _frames(path)
    half = frames[:len(frames) // 2]
    twice = path.with_name("twice.tlog")
    twice.write_bytes(b"".join(half + frames))  # the second boot: time and sequence from 0 again
    src = TlogSource(twice)
    for _ in src:
        pass
    assert src.stats.seq_lost.get((1, 1), 0) == 0, src.stats.seq_lost
