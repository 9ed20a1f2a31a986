"""End to end on the real logs in ../shared/data/real (skipped where the folder is absent)."""

import json
import re

import pytest
from conftest import REAL_DATA as REAL
from conftest import needs_real_data

from mavhealth.cli import main

pytestmark = needs_real_data


def test_one_hz_telemetry_is_judged_on_its_steady_balance(tmp_path, capsys):
    """A ground station's 1-2 Hz tlog: too slow for the filter, judged as a flight on its balance."""
    rc = main(["replay", str(REAL / "phoenix" / "mission1_2018-09-17_16-44-06.tlog"),
               "--mcap", str(tmp_path / "p.mcap")])
    out = capsys.readouterr().out
    summary = json.loads((tmp_path / "p.summary.json").read_text())
    assert summary["estimates"] == 0 and summary["health_basis"] == "balance"
    assert "Hz" in summary["notes"][0] and "balance" in summary["notes"][0]
    assert summary["balance"]["why"] is None and summary["balance"]["samples"] > 100
    assert 0.5 < summary["balance"]["rate_hz"] < 2.5
    for m in summary["motors"]:  # a healthy airframe's balance, with its uncertainty
        b = m["balance"]
        assert m["loe_flight_from"] == "balance" and m["loe_flight"] == b["loe"] and 0 < b["se"] < 0.05
        assert m["judged_s"] > 200 and b["sigma"] >= 0.15
    assert rc == {"healthy": 0, "warning": 1, "critical": 1}[summary["verdict"]]
    assert "(balance basis)" in out and "judged on its steady balance" in out


def test_the_quadplane_is_refused(tmp_path, capsys):
    rc = main(["replay", str(REAL / "misc" / "UAVLogViewer_vtol.tlog"), "--mcap", str(tmp_path / "v.mcap")])
    assert rc == 2 and "multirotor" in capsys.readouterr().err


@pytest.mark.slow
def test_dataflash_replay_with_a_baseline(tmp_path, capsys):
    proto = REAL / "rrc_ftc" / "prototype"
    rc = main(["replay", str(proto / "Hover_25_mm_cut_hover_25_mm_cut_hover_1.BIN"),
               "--baseline", str(proto / "Hover_good_prop_hover_good_prop_hover_1.BIN"),
               "--mcap", str(tmp_path / "h.mcap")])
    out = capsys.readouterr().out
    assert rc == 1 and "baseline from" in out and "vehicle from the log" in out
    s = json.loads((tmp_path / "h.summary.json").read_text())
    assert s["estimates"] > 500 and s["vehicle_from_log"]["assumed"]
    assert s["health_basis"] == "steady" and s["baseline"]["sigma"]
    # the cut propeller's motor, and no other (see bench/real_logs.md)
    assert {a["motor"] for a in s["alerts"] if a["level"] != "ok"} == {1}


@pytest.mark.slow
@pytest.mark.parametrize("log", ["rrc_ftc/prototype/Hover_good_prop_hover_good_prop_hover_1.BIN",
                                 "rrc_ftc/prototype/Straight_line_good_prop_straight_line_good_prop_straight_line_1.BIN",
                                 "erlerobot/erlebrain_APM_7.BIN"])
def test_healthy_real_flights_raise_no_alert(tmp_path, log):
    rc = main(["replay", str(REAL / log), "--mcap", str(tmp_path / "h.mcap")])
    s = json.loads((tmp_path / "h.summary.json").read_text())
    assert rc == 0 and s["estimates"] > 100 and s["alerts"] == [] and s["verdict"] == "healthy"


@pytest.mark.slow
def test_a_flight_shorter_than_the_steady_window_is_not_judged_not_healthy(tmp_path, capsys):
    """The PX4 sample is airborne 5 s: '0.00 ... no alert raised', exit 0, said it was healthy."""
    rc = main(["replay", str(REAL / "misc" / "pyulog_sample_px4_events.ulg"),
               "--mcap", str(tmp_path / "s.mcap")])
    s = json.loads((tmp_path / "s.summary.json").read_text())
    assert rc == 2 and s["alerts"] == [] and s["verdict"] == "not judged"
    assert all(m["loe_final"] is None and m["verdict"] == "not judged" for m in s["motors"])


@pytest.mark.slow
@pytest.mark.parametrize("log", ["pxf_copter_09-10-2014_25.BIN", "pxf_copter_14-11-2014_118.BIN"])
def test_the_2014_erle_logs_decode_end_to_end(tmp_path, capsys, log):
    """ArduCopter 3.x logs (TimeMS) ended in an AttributeError traceback. Decoded to the end, judged,
    and the exit code is the verdict's (the 14-11 flight's motor 2 reads 0.29 on the balance: not judged,
    exit 2, rather than healthy)."""
    rc = main(["replay", str(REAL / "erlerobot" / log), "--mcap", str(tmp_path / "e.mcap")])
    s = json.loads((tmp_path / "e.summary.json").read_text())
    assert s["estimates"] > 1000 and s["airborne_s"] > 100 and s["input"]["stopped"] is None
    assert rc == {"healthy": 0, "warning": 1, "critical": 1, "not judged": 2}[s["verdict"]]
    assert s["verdict"] != "not judged" or all(m.get("unclear") or m["verdict"] != "not judged"
                                                for m in s["motors"])  # not judged only by the balance rule


@pytest.mark.slow
@pytest.mark.parametrize("log", ["TestCase_1_1000000000.ulg", "TestCase_1_2000000000.ulg"])
def test_rflymad_motor_1_is_named_first_within_a_second_of_the_injection(tmp_path, log):
    from mavhealth.ingest.ulog import UlogSource

    injected = UlogSource(REAL / "rflymad" / log).info.fault_injection_s
    rc = main(["replay", str(REAL / "rflymad" / log), "--mcap", str(tmp_path / "r.mcap")])
    s = json.loads((tmp_path / "r.summary.json").read_text())
    named = [a for a in s["alerts"] if a["level"] != "ok"]
    assert rc == 1 and named and named[0]["motor"] == 1
    assert injected <= named[0]["t_s"] <= injected + 1.0


@pytest.mark.slow
@pytest.mark.parametrize("log, change_s, drop_s",
                         [("quad-x_m1.bin", 70.67, 71.97), ("hexa-x_m1.bin", 79.78, 80.98)])
def test_sitl_motor_off_is_named_after_the_change(tmp_path, capsys, log, change_s, drop_s):
    rc = main(["replay", str(REAL / "rrc_ftc" / "sim" / log), "--mcap", str(tmp_path / "q.mcap")])
    out = capsys.readouterr().out.splitlines()
    rows = [line for line in out if re.match(r"\s+\d\s+(healthy|WARNING|CRITICAL|not judged)\s", line)]
    assert len(rows) >= 4 and re.match(r"\s+1\s+CRITICAL", rows[0])
    assert not any("WARNING" in r or "CRITICAL" in r for r in rows[1:])
    assert sum("OUTPUT" in line for line in out) == 1 and any("Motor 1 OUTPUT AT MIN" in x for x in out)
    s = json.loads((tmp_path / "q.summary.json").read_text())
    alerts = [a for a in s["alerts"] if a["level"] != "ok"]
    assert rc == 1 and alerts and {a["motor"] for a in alerts} == {1}
    # after the SERVOn_FUNCTION change, at most 1 s after the output drops
    assert change_s <= alerts[0]["t_s"] <= drop_s + 1.0


@pytest.mark.slow
def test_a_baseline_of_another_vehicle_model_is_refused(tmp_path, capsys):
    from sitl_stub.__main__ import main as sim_main

    sim = tmp_path / "sim.tlog"  # the simulator's quad (profile sitl-quad), not this ArduCopter
    assert sim_main(["--fast", "--tlog", str(sim), "-q", "--mission", "hover", "--duration", "30"]) == 0
    rc = main(["replay", str(REAL / "rrc_ftc" / "sim" / "quad-x_m1.bin"), "--baseline", str(sim),
               "--mcap", str(tmp_path / "x.mcap")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "'sitl-quad'" in err[0] and "same vehicle" in err[0]
