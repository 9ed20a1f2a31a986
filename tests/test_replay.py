"""Replay of simulator tlogs through the CLI, and what bad input does to it."""

import json
import re
import struct

import numpy as np
import pytest
from mcap.reader import make_reader
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from tlogs import sim_tlog

from mavhealth.cli import main


@pytest.fixture(scope="module")
def fault_tlog(tmp_path_factory):
    return sim_tlog(tmp_path_factory, "fault", "--mission", "takeoff-hover-land", "--duration", "45",
                 "--fault", "1:step:0.4@30", "--seed", "11")


@pytest.fixture(scope="module")
def clean_tlog(tmp_path_factory):
    return sim_tlog(tmp_path_factory, "clean", "--mission", "takeoff-hover-land", "--duration", "40",
                 "--seed", "12")


@pytest.fixture(scope="module")
def clean_tlog_2(tmp_path_factory):
    return sim_tlog(tmp_path_factory, "clean2", "--mission", "takeoff-hover-land", "--duration", "45",
                 "--seed", "13")


def _replay(path, tmp_path, *extra):
    mcap = tmp_path / "out.mcap"
    rc = main(["replay", str(path), "--mcap", str(mcap), "--force", *extra])  # some tests replay twice
    summary_path = mcap.with_suffix(".summary.json")
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else None
    return rc, mcap, summary


@pytest.mark.slow
def test_replay_finds_the_fault_in_time_on_the_right_motor(fault_tlog, tmp_path, capsys):
    rc, mcap, s = _replay(fault_tlog, tmp_path)
    assert rc == 1  # a warning was raised
    m1, *others = s["motors"]
    assert m1["first_warning_s"] is not None and 30.0 <= m1["first_warning_s"] <= 31.0
    assert m1["first_critical_s"] is None
    assert abs(m1["loe_final"] - 0.4) <= 0.05
    assert all(m["first_warning_s"] is None for m in others)
    assert [a["motor"] for a in s["alerts"]] == [1]
    assert s["vehicle"] == "sitl-quad" and s["filter"] == "atsukf" and s["input"]["bad"] == 0
    assert (s["verdict"], m1["verdict"]) == ("warning", "warning")
    assert all(m["verdict"] == "healthy" for m in others)
    out = capsys.readouterr().out
    assert "verdict: WARNING (motor 1 warning)" in out
    assert re.search(r"^ +3\d\.\d\d s  Motor 1 LOE .* WARNING$", out, re.M)  # the alert, time and text


@pytest.mark.slow
def test_a_fault_free_replay_raises_no_alert(clean_tlog, tmp_path):
    rc, _, s = _replay(clean_tlog, tmp_path)
    assert rc == 0 and s["alerts"] == [] and s["estimates"] > 1000 and s["verdict"] == "healthy"
    assert max(m["loe_max"] for m in s["motors"]) < 0.1


@pytest.mark.slow
def test_mcap_has_every_channel_with_schemas(fault_tlog, tmp_path):
    rc, mcap, _ = _replay(fault_tlog, tmp_path)
    with mcap.open("rb") as fh:
        reader = make_reader(fh)
        summ = reader.get_summary()
        topics = {c.topic: summ.schemas[c.schema_id] for c in summ.channels.values()}
        counts = summ.statistics.channel_message_counts
        by_topic = {c.topic: counts.get(cid, 0) for cid, c in summ.channels.items()}
    for t in ("/mavhealth/loe", "/mavhealth/alert", "/mavhealth/state"):
        assert t in topics, t
        assert topics[t].encoding == "jsonschema" and json.loads(topics[t].data)
    assert not [t for t in topics if t.startswith("/mavlink/")]  # inputs are recorded only when asked
    assert topics["/mavhealth/alert"].name == "foxglove.Log"
    assert by_topic["/mavhealth/loe"] > 1000 and by_topic["/mavhealth/alert"] == 1
    loe = _loe_messages(mcap)
    assert all(m["basis"] == "fast" for m in loe)  # the simulator: fast
    judged = [m for m in loe if m["loe1_judged"]]
    assert judged and all(m["loe1_step"] == m["loe1"] for m in judged)
    # not judged (settling after take-off): no loe1 at all, never a 0.0 that reads as healthy
    settling = [m for m in loe if not m["loe1_judged"]]
    assert settling and all("loe1" not in m and m["loe1_not_judged"] for m in settling)


def _loe_messages(mcap):
    with mcap.open("rb") as fh:
        reader = make_reader(fh)
        return [json.loads(msg.data) for _, _, msg in reader.iter_messages(topics=["/mavhealth/loe"])]


def test_on_the_steady_basis_the_mcap_has_the_median_and_the_step_estimate(fault_tlog, clean_tlog, tmp_path):
    rc, mcap, _ = _replay(fault_tlog, tmp_path, "--baseline", str(clean_tlog))
    loe = [m for m in _loe_messages(mcap) if m["gate"] == "airborne"]
    steady = [m for m in loe if m["basis"] == "steady"]
    assert rc == 1 and steady and loe[0]["basis"] == "fast"  # the first 10 s of flight: the step value
    # right after the step at 30 s the median still lags the filter's own estimate
    lag = [m for m in steady if 30.5 <= m["timestamp"]["sec"] + 1e-9 * m["timestamp"]["nsec"] <= 33.0]
    assert lag and all(m["loe1_step"] > m["loe1"] + 0.1 for m in lag)


def test_truncated_tlog_still_replays(fault_tlog, tmp_path):
    data = fault_tlog.read_bytes()
    cut = tmp_path / "cut.tlog"
    cut.write_bytes(data[: int(len(data) * 0.8) + 3])  # mid-record
    rc, mcap, s = _replay(cut, tmp_path)
    assert rc == 1 and s["estimates"] > 0 and s["motors"][0]["first_warning_s"] is not None
    with mcap.open("rb") as fh:
        assert make_reader(fh).get_summary() is not None


def test_corrupt_bytes_are_counted_and_skipped(fault_tlog, tmp_path):
    data = bytearray(fault_tlog.read_bytes())
    rng = np.random.default_rng(5)
    for i in rng.integers(1000, len(data), 300):
        data[i] ^= 0x5A
    bad = tmp_path / "corrupt.tlog"
    bad.write_bytes(bytes(data))
    rc, _, s = _replay(bad, tmp_path)
    assert rc == 1 and s["input"]["bad"] > 0 and s["estimates"] > 1000
    assert s["motors"][0]["first_warning_s"] is not None
    assert all(m["first_warning_s"] is None for m in s["motors"][1:])


def test_random_bytes_are_refused_in_one_line(tmp_path, capsys):
    junk = tmp_path / "junk.tlog"
    junk.write_bytes(np.random.default_rng(1).bytes(200_000))
    rc, _, _ = _replay(junk, tmp_path)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "junk.tlog" in err[0]


def test_missing_file_is_refused(tmp_path, capsys):
    assert main(["replay", str(tmp_path / "nope.tlog")]) == 2
    assert "no such file" in capsys.readouterr().err


def _write_tlog(path, msgs):
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    with path.open("wb") as fh:
        for t_us, m in msgs:
            fh.write(struct.pack(">Q", 1_700_000_000_000_000 + t_us) + m.pack(mav))


def _attitudes(n):
    return [(k * 20000, mavlink2.MAVLink_attitude_message(k * 20, 0, 0, 0, 0, 0, 0)) for k in range(n)]


def _hb(mav_type=mavlink2.MAV_TYPE_QUADROTOR, armed=True):
    return mavlink2.MAVLink_heartbeat_message(mav_type, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                              128 if armed else 0, 0, mavlink2.MAV_STATE_ACTIVE, 3)


def test_a_plane_is_refused_clearly(tmp_path, capsys):
    p = tmp_path / "plane.tlog"
    _write_tlog(p, [(0, _hb(mavlink2.MAV_TYPE_FIXED_WING)), *_attitudes(50)])
    rc, _, _ = _replay(p, tmp_path)
    err = capsys.readouterr().err
    assert rc == 2 and "FIXED_WING" in err and "multirotor" in err


def test_missing_servo_output_is_named(tmp_path, capsys):
    p = tmp_path / "noservo.tlog"
    _write_tlog(p, [(0, _hb()), *_attitudes(100)])
    rc, _, _ = _replay(p, tmp_path, "--vehicle", "sitl-quad")
    assert rc == 2 and "SERVO_OUTPUT_RAW" in capsys.readouterr().err


def test_nan_fields_are_counted_bad(tmp_path):
    p = tmp_path / "nan.tlog"
    msgs = [(0, _hb())]
    for k in range(200):
        roll = float("nan") if k % 10 == 0 else 0.0
        msgs.append((k * 20000, mavlink2.MAVLink_attitude_message(k * 20, roll, 0, 0, 0, 0, 0)))
        msgs.append((k * 20000 + 1, mavlink2.MAVLink_servo_output_raw_message(
            k * 20000, 0, *([1525] * 4), *([0] * 12))))
    _write_tlog(p, msgs)
    rc, _, s = _replay(p, tmp_path, "--vehicle", "sitl-quad")
    # 4 s of log: too short to judge a motor healthy (exit 2), the NaNs counted all the same
    assert rc == 2 and s["input"]["bad"] == 20 and s["verdict"] == "not judged"


@pytest.mark.slow
def test_with_a_baseline_flight_the_steady_basis_finds_the_fault_and_only_it(fault_tlog, clean_tlog,
                                                                              clean_tlog_2, tmp_path, capsys):
    # the baseline (seed 12) is neither the faulted flight (seed 11) nor the held-out clean one (seed 13)
    rc, _, s = _replay(fault_tlog, tmp_path, "--baseline", str(clean_tlog))
    out = capsys.readouterr().out
    assert rc == 1 and "baseline from" in out and any("steady-state" in n for n in s["notes"])
    warned = [a for a in s["alerts"] if a["level"] != "ok"]
    assert warned and {a["motor"] for a in warned} == {1}
    assert 30.0 <= warned[0]["t_s"] <= 30.0 + 10.0  # within one steady window of the fault
    rc, _, s = _replay(clean_tlog_2, tmp_path, "--baseline", str(clean_tlog))
    assert rc == 0 and s["alerts"] == [] and s["verdict"] == "healthy"


@pytest.mark.slow
def test_a_simulated_hexa_is_built_from_its_parameters_not_given_the_quad_profile(tmp_path_factory, tmp_path):
    tlog = sim_tlog(tmp_path_factory, "hexa", "--mission", "takeoff-hover-land", "--duration", "20",
                 "--frame", "hexa", "--seed", "5")
    rc, _, s = _replay(tlog, tmp_path)
    assert rc == 0 and s["vehicle"] == "from-log" and len(s["motors"]) == 6 and s["estimates"] > 100


@pytest.mark.slow
def test_a_baseline_too_short_or_of_another_frame_is_refused_in_one_line(tmp_path_factory, tmp_path, capsys,
                                                                           fault_tlog):
    short = sim_tlog(tmp_path_factory, "short", "--mission", "takeoff-hover-land", "--duration", "14",
                  "--seed", "6")
    rc, _, _ = _replay(fault_tlog, tmp_path, "--baseline", str(short))
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "baseline" in err[0] and "at least 15 s" in err[0]
    hexa = sim_tlog(tmp_path_factory, "hexa-base", "--mission", "takeoff-hover-land", "--duration", "30",
                 "--frame", "hexa", "--seed", "7")
    rc, _, _ = _replay(fault_tlog, tmp_path, "--baseline", str(hexa))
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "6 motors" in err[0] and "same vehicle" in err[0]


@pytest.mark.slow
@pytest.mark.parametrize("motor, seed", [(1, 51), (4, 52)])
def test_a_quad_that_loses_a_motor_names_that_motor_and_no_other(tmp_path_factory, tmp_path, motor, seed):
    # the opposite motor is driven to its floor (its LOE unobservable) and the vehicle tumbles: neither
    # may be taken for a second failure
    tlog = sim_tlog(tmp_path_factory, f"off{motor}", "--mission", "box", "--duration", "50", "--seed",
                    str(seed), "--fault", f"{motor}:off@40")
    rc, _, s = _replay(tlog, tmp_path)
    named = [a for a in s["alerts"] if a["level"] != "ok"]
    assert rc == 1 and named and {a["motor"] for a in named} == {motor}
    assert s["verdict"] == "critical" and s["motors"][motor - 1]["verdict"] == "critical"
    assert named[0]["level"] == "critical" and 40.0 <= named[0]["t_s"] <= 40.5
    assert any("outside the model" in n for n in s["notes"])


@pytest.mark.slow
def test_a_baseline_kept_as_json_judges_as_the_flight_it_came_from(fault_tlog, clean_tlog, tmp_path,
                                                                    capsys):
    base = tmp_path / "quad.baseline.json"
    assert main(["baseline", str(clean_tlog), "-o", str(base)]) == 0
    assert f"wrote {base}" in capsys.readouterr().out
    _, _, from_log = _replay(fault_tlog, tmp_path / "a", "--baseline", str(clean_tlog))
    _, _, from_json = _replay(fault_tlog, tmp_path / "b", "--baseline", str(base))
    assert from_json["alerts"] and from_json["alerts"] == from_log["alerts"]
    assert from_json["baseline"]["sigma"] == from_log["baseline"]["sigma"]
    broken = tmp_path / "broken.json"
    broken.write_text(base.read_text()[:-20])
    rc, _, _ = _replay(fault_tlog, tmp_path / "c", "--baseline", str(broken))
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "broken.json" in err[0] and "baseline" in err[0]
