"""The per-flight verdict, and "not judged" reading as not judged everywhere: the summary, the MCAP, the
GCS, the CLI's lines and the exit codes. Hand-built estimates and alerts where possible, then a few
short simulator flights end to end."""

from __future__ import annotations

import io
import json
import math
import re
from pathlib import Path

import pytest
from mcap.reader import make_reader
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from test_sinks import foxglove_parse_errors, read_mcap, schema_errors

from mavhealth import cli
from mavhealth.events import (
    NOT_JUDGED_FLOOR,
    NOT_JUDGED_LOST,
    NOT_JUDGED_SETTLING,
    NOT_JUDGED_WINDOW,
    Alert,
    Estimate,
    InputStats,
)
from mavhealth.sinks import McapSink, SummaryBuilder
from mavhealth.sinks.gcs import GcsSink
from mavhealth.sinks.mcap import FOXGLOVE_LOG_SCHEMA, STATE_FIELDS
from mavhealth.sinks.mcap.sanitise import Counts as _Counts
from mavhealth.sinks.summary import builder as summary_mod
from sitl_stub.__main__ import main as sim_main

NAN = math.nan
STATE = (0.0,) * 12
README = Path(__file__).resolve().parents[1] / "README.md"


def est(t_s, loe=(0.0, 0.0, 0.0, 0.0), std=0.02, gate="airborne", not_judged=()):
    """An estimate as the pipeline makes it: NaN LOE and σ where a motor is not judged."""
    loe = tuple(NAN if not_judged and not_judged[i] else v for i, v in enumerate(loe))
    stds = tuple(NAN if not_judged and not_judged[i] else std for i in range(len(loe)))
    return Estimate(t_s, loe, stds, 1.0, gate, STATE, basis="fast", loe_step=(0.01,) * len(loe),
                    not_judged=tuple(not_judged))


def flight(seconds, dt=0.02, t0=10.0, **kw):
    return [est(t0 + dt * k, **kw) for k in range(int(round(seconds / dt)))]


def summarise(estimates, alerts=(), stats=None, n=4) -> dict:
    b = SummaryBuilder("flight.tlog", "sitl-quad", "atsukf", n)
    for e in estimates:
        b.estimate(e)
    for a in alerts:
        b.alert(a)
    return b.result(stats or InputStats(messages=100))


FLOOR4 = ("", "", "", NOT_JUDGED_FLOOR)


# -- the summary: null with a reason, the flight's LOE, durations ------------------------------------

def test_a_motor_not_judged_at_the_end_is_null_with_its_reason_not_zero():
    s = summarise(flight(10.0) + flight(2.0, t0=20.0, not_judged=FLOOR4))
    m4 = s["motors"][3]
    assert m4["loe_final"] is None and m4["loe_last_judged"] == 0.0  # not the 0.00 of a healthy motor
    assert m4["not_judged"] == {NOT_JUDGED_FLOOR: pytest.approx(2.0, abs=0.03)}
    assert m4["judged_s"] == pytest.approx(10.0, abs=0.03)
    assert s["motors"][0]["loe_final"] == 0.0 and s["motors"][0]["not_judged"] == {}
    assert s["judged_s"] == pytest.approx(10.0, abs=0.03) and s["airborne_s"] == pytest.approx(12.0, abs=0.03)
    assert json.loads(json.dumps(s, allow_nan=False)) == s


def test_reasons_are_kept_per_motor_longest_first():
    lost = (NOT_JUDGED_SETTLING,) * 4
    s = summarise(flight(1.0, not_judged=lost) + flight(3.0, t0=11.0, not_judged=FLOOR4)
                  + flight(6.0, t0=14.0, not_judged=("", NOT_JUDGED_LOST, NOT_JUDGED_LOST, NOT_JUDGED_LOST)))
    m2, m4 = s["motors"][1], s["motors"][3]
    assert list(m4["not_judged"]) == [NOT_JUDGED_LOST, NOT_JUDGED_FLOOR, NOT_JUDGED_SETTLING]
    assert list(m2["not_judged"]) == [NOT_JUDGED_LOST, NOT_JUDGED_SETTLING]
    assert m2["judged_s"] == pytest.approx(3.0, abs=0.03) and m2["verdict"] == "not judged"
    assert s["motors"][0]["verdict"] == "healthy"  # judged 9 s


def test_a_nan_loe_without_a_reason_is_not_judged_either():
    e = Estimate(11.0, (0.1, NAN, 0.1, 0.1), (0.02,) * 4, 1.0, "airborne", STATE)
    s = summarise([est(10.98), e])
    assert s["motors"][1]["loe_final"] is None
    assert s["motors"][1]["not_judged"] == {summary_mod.NOT_JUDGED_NO_VALUE: 0.02}


def test_loe_flight_is_the_median_of_the_judged_airborne_estimates_and_its_interval_is_honest():
    # motor 1 steady at 0.3 (σ 0.05) but for the first second at 0.9; motor 2 spread uniformly over 0..1;
    # ground estimates with other values and not-judged steps do not count
    es = [est(5.0 + 0.02 * k, loe=(0.7, 0.7, 0.7, 0.7), gate="ground") for k in range(100)]
    for k in range(1000):
        v1 = 0.9 if k < 50 else 0.3 + (0.01 if k % 2 else -0.01)
        es.append(est(10.0 + 0.02 * k, loe=(v1, (k * 37 % 1000) / 1000, 0.0, 0.0), std=0.05))
    es.append(est(30.0, not_judged=(NOT_JUDGED_FLOOR,) * 4))
    s = summarise(es)
    m1, m2, m3 = s["motors"][:3]
    assert m1["loe_flight"] == pytest.approx(0.3, abs=0.011)
    # ± 2 × the median σ (0.05): wider than the 5-95 % spread of the estimates
    assert m1["loe_flight_ci"] == pytest.approx([m1["loe_flight"] - 0.1, m1["loe_flight"] + 0.1], abs=1e-3)
    assert m2["loe_flight"] == pytest.approx(0.5, abs=0.01)
    assert m2["loe_flight_ci"] == pytest.approx([0.05, 0.95], abs=0.01)  # widened to the spread
    assert m3["loe_flight_ci"] == [0.0, 0.1]  # clipped at 0
    assert m1["loe_max"] == 0.9


def test_steps_longer_than_a_second_and_ground_time_are_not_counted():
    es = flight(4.0) + flight(4.0, t0=20.0) + flight(3.0, t0=30.0, gate="ground")
    s = summarise(es)
    # two 4 s stretches (each 3.98 s of steps) with a 6 s gap, then the ground
    assert s["airborne_s"] == pytest.approx(7.96, abs=1e-6)
    assert s["motors"][0]["judged_s"] == pytest.approx(7.96, abs=1e-6)


def test_the_samples_behind_the_median_stay_bounded(monkeypatch):
    monkeypatch.setattr(summary_mod, "MAX_SAMPLES", 100)
    b = SummaryBuilder("f", "v", "ukf", 1)
    for k in range(1000):
        b.estimate(Estimate(10.0 + 0.02 * k, (k / 1000,), (0.01,), 1.0, "airborne", STATE))
    assert len(b._samples[0].loe) <= 100
    s = b.result(InputStats())
    assert s["motors"][0]["loe_flight"] == pytest.approx(0.5, abs=0.02)
    assert s["motors"][0]["judged_s"] == pytest.approx(19.98)


def test_not_judged_of_the_wrong_shape_is_refused_naming_the_field():
    b = SummaryBuilder("f", "v", "ukf", 4)
    with pytest.raises(ValueError, match=r"Estimate\.not_judged"):
        b.estimate(Estimate(1.0, (0.0,) * 4, (0.0,) * 4, 1.0, "airborne", STATE, not_judged=("",) * 3))
    with pytest.raises(ValueError, match=r"Estimate\.not_judged\[1\]"):
        b.estimate(Estimate(1.0, (0.0,) * 4, (0.0,) * 4, 1.0, "airborne", STATE, not_judged=("", 7, "", "")))


# -- the verdicts --------------------------------------------------------------------------------------

def test_motor_verdicts():
    es = flight(20.0)
    output_failure = Alert(15.0, 2, "critical", NAN, "Motor 2 OUTPUT AT MIN")
    s = summarise(es, [Alert(12.0, 1, "warning", 0.3, "Motor 1 LOE 0.30 WARNING"),
                       Alert(14.0, 1, "ok", 0.1, "Motor 1 LOE 0.10 OK"), output_failure])
    assert [m["verdict"] for m in s["motors"]] == ["warning", "critical", "healthy", "healthy"]
    assert (s["verdict"], s["verdict_reason"]) == ("critical", "motor 2 critical")
    assert s["alerts"][2]["loe"] is None and s["motors"][1]["first_critical_s"] == 15.0


@pytest.mark.parametrize("seconds, verdict", [(4.9, "not judged"), (5.1, "healthy")])
def test_healthy_needs_five_judged_seconds(seconds, verdict):
    # judged_s is the sum of step durations: n estimates 0.02 s apart give (n - 1) × 0.02 s
    s = summarise(flight(seconds + 0.02))
    assert {m["verdict"] for m in s["motors"]} == {verdict} and s["verdict"] == verdict
    assert summary_mod.MIN_JUDGED_S == 5.0


def test_vehicle_verdict_healthy_only_when_every_motor_is():
    es = flight(10.0, not_judged=("", "", "", NOT_JUDGED_WINDOW))
    s = summarise(es)
    assert [m["verdict"] for m in s["motors"]] == ["healthy"] * 3 + ["not judged"]
    assert s["verdict"] == "not judged" and "motor 4" in s["verdict_reason"]
    assert s["judged_s"] == 0.0 and s["airborne_s"] == pytest.approx(9.98)
    s = summarise(es, [Alert(15.0, 1, "warning", 0.3, "Motor 1 LOE 0.30 WARNING")])
    assert s["verdict"] == "warning"  # a warning says more than a motor not judged


def test_reading_stopped_early_is_not_called_healthy():
    stats = InputStats(messages=100)
    stats.stopped = "corrupt data at byte 1234"  # the field another change adds to InputStats
    s = summarise(flight(20.0), stats=stats)
    assert all(m["verdict"] == "healthy" for m in s["motors"])
    assert s["verdict"] == "not judged" and "reading stopped early" in s["verdict_reason"]
    assert s["input"]["stopped"] == "corrupt data at byte 1234"
    s = summarise(flight(20.0), [Alert(12.0, 3, "critical", 0.7, "Motor 3 LOE 0.70 CRITICAL")], stats)
    assert s["verdict"] == "critical"


def test_the_run_summary_carries_input_stopped_and_the_verdict():
    from mavhealth.pipeline import HealthMonitor
    from mavhealth.runner import _summary
    from mavhealth.vehicle import load_profile

    monitor = HealthMonitor(load_profile("sitl-quad"))
    b = SummaryBuilder("f", "sitl-quad", "atsukf", 4)
    for e in flight(20.0):
        b.estimate(e)
    stats = InputStats(messages=5, bad=1)
    assert _summary(b, stats, monitor.run_info(), "f")["verdict"] == "healthy"
    stats.stopped = "truncated record"
    s = _summary(b, stats, monitor.run_info(), "f")
    assert s["input"]["stopped"] == "truncated record" and s["verdict"] == "not judged"
    empty = _summary(None, stats, HealthMonitor().run_info(), "f")  # nothing identified
    assert empty["verdict"] == "not judged" and empty["motors"] == [] and empty["input"]["bad"] == 1


# -- GCS and MCAP ----------------------------------------------------------------------------------------

class _Link:
    """A pymavlink connection's ``mav`` packing into a buffer, as a GCS would receive it."""

    def __init__(self):
        self.buf = io.BytesIO()
        self.mav = mavlink2.MAVLink(self.buf, srcSystem=1, srcComponent=191)

    def received(self, kind: str = "NAMED_VALUE_FLOAT"):
        """The messages of type ``kind`` sent (the sink's HEARTBEATs are the others)."""
        parser = mavlink2.MAVLink(None)
        return [m for m in parser.parse_buffer(self.buf.getvalue()) or [] if m.get_type() == kind]


def test_the_gcs_gets_nan_for_a_motor_not_judged():
    link = _Link()
    gcs = GcsSink([link], 4)
    gcs.estimate(est(10.0, loe=(0.1, 0.2, 0.3, 0.4), not_judged=FLOOR4))
    # a finite LOE with a reason is still not judged
    gcs.estimate(Estimate(11.0, (0.1, 0.2, 0.3, 0.4), (0.02,) * 4, 1.0, "airborne", STATE,
                          not_judged=("", NOT_JUDGED_LOST, "", "")))
    got = [(m.time_boot_ms, m.name, m.value) for m in link.received()]
    assert [n for _, n, _ in got] == ["LOE1", "LOE2", "LOE3", "LOE4"] * 2
    values = [v for _, _, v in got]
    assert values[:3] == pytest.approx([0.1, 0.2, 0.3]) and math.isnan(values[3])
    assert math.isnan(values[5]) and values[4] == pytest.approx(0.1) and values[7] == pytest.approx(0.4)


def test_on_the_ground_before_any_flight_the_initial_loe_is_not_judged_anywhere(tmp_path):
    # the gate is not airborne, not_judged is empty (the LOE is "frozen"), but nothing was judged yet
    before = [est(5.0 + 0.1 * k, gate="ground") for k in range(3)]
    after = [est(10.0, loe=(0.1, 0.1, 0.1, 0.1)), est(10.1, loe=(0.2, 0.2, 0.2, 0.2), gate="ground")]
    link = _Link()
    gcs = GcsSink([link], 4, rate_hz=100.0)
    with McapSink(tmp_path / "g.mcap", 4) as sink:
        for e in before + after:
            gcs.estimate(e)
            sink.estimate(e)
    values = [m.value for m in link.received()]
    assert all(math.isnan(v) for v in values[:12]) and values[12:] == pytest.approx([0.1] * 4 + [0.2] * 4)
    msgs = [m for _, _, m in read_mcap(tmp_path / "g.mcap")["messages"]["/mavhealth/loe"]]
    assert all("loe1" not in m and m["loe1_not_judged"] == summary_mod.NOT_JUDGED_NOT_YET for m in msgs[:3])
    assert msgs[4]["loe1"] == 0.2 and msgs[4]["loe1_judged"]
    s = summarise(before)
    assert (s["motors"][0]["loe_final"], s["motors"][0]["loe_last_judged"]) == (None, None)
    assert summarise(before + after)["motors"][0]["loe_final"] == 0.2
    out = io.StringIO()
    table = cli.Table(out)
    table(before[0], _Monitor())
    assert out.getvalue().splitlines()[-1].split()[2:6] == ["—"] * 4


def test_the_mcap_leaves_a_motor_not_judged_out_and_says_why(tmp_path):
    path = tmp_path / "nj.mcap"
    es = [est(10.0, loe=(0.1, 0.2, 0.3, 0.4)), est(10.02, loe=(0.1, 0.2, 0.3, 0.4), not_judged=FLOOR4),
          est(10.04, gate="ground")]
    with McapSink(path, 4) as sink:
        for e in es:
            sink.estimate(e)
        sink.close(summarise(es))
        counts = sink.counts
    r = read_mcap(path)
    schema = json.loads(r["schemas"]["/mavhealth/loe"].data)
    assert foxglove_parse_errors(schema) == []
    msgs = [m for _, _, m in r["messages"]["/mavhealth/loe"]]
    assert all(schema_errors(m, schema) == [] for m in msgs)
    judged, floor, ground = msgs
    assert [judged[f"loe{i}_judged"] for i in range(1, 5)] == [True] * 4 and judged["loe4"] == 0.4
    assert not any(k.endswith("_not_judged") for k in judged)
    assert [floor[f"loe{i}_judged"] for i in range(1, 5)] == [True, True, True, False]
    assert "loe4" not in floor and "loe4_std" not in floor and floor["loe3"] == 0.3
    assert floor["loe4_not_judged"] == NOT_JUDGED_FLOOR and floor["loe4_step"] == 0.01  # the filter's own
    assert ground["loe4_judged"] is True
    assert counts["non_finite_omitted"] == 0  # not judged is not "sanitised input"
    summary = json.loads(r["attachments"][0][2])
    assert summary["motors"][3]["not_judged"] == {NOT_JUDGED_FLOOR: 0.02}


# -- the CLI ---------------------------------------------------------------------------------------------

class _Monitor:
    vehicle_type, sysid, profile_from, filter_name = "QUADROTOR", 1, "SIM_STUB", "atsukf"
    profile = type("P", (), {"name": "sitl-quad"})()

    def levels(self):
        return ["ok", "ok", "ok", "ok"]


def test_the_live_table_shows_a_dash_and_the_reason_never_zero():
    out = io.StringIO()
    table = cli.Table(out)
    table(est(10.0, loe=(0.01, 0.02, 0.03, 0.0), not_judged=("", "", NOT_JUDGED_FLOOR, NOT_JUDGED_FLOOR)),
          _Monitor())
    line = out.getvalue().splitlines()[-1]
    cells = line.split()
    assert cells[2:6] == ["0.010", "0.020", "—", "—"]
    assert line.endswith(f"(not judged: 3,4 {NOT_JUDGED_FLOOR})")
    table(est(11.5, loe=(0.01, 0.02, 0.03, 0.0)), _Monitor())
    assert "not judged" not in out.getvalue().splitlines()[-1]


def _summary_for_finish(stats=None):
    lost = ("", NOT_JUDGED_LOST, NOT_JUDGED_LOST, NOT_JUDGED_LOST)
    es = flight(2.0) + flight(10.0, t0=12.0, not_judged=FLOOR4) + flight(3.0, t0=22.0, not_judged=lost)
    alerts = [Alert(22.0, 1, "critical", NAN, "Motor 1 OUTPUT AT MIN"),
              Alert(22.5, 1, "critical", 0.9, "Motor 1 LOE 0.90 CRITICAL")]
    s = summarise(es, alerts, stats)
    s["health_basis"], s["notes"] = "fast", []
    return s


def test_the_final_lines_have_every_motor_every_alert_and_how_much_was_judged(tmp_path):
    out = io.StringIO()
    s = _summary_for_finish()
    cli._finish(s, tmp_path / "a.mcap", tmp_path / "a.summary.json", out)
    text = out.getvalue()
    lines = text.splitlines()
    motor_lines = [ln for ln in lines if re.match(r"^  [1-4] ", ln)]
    assert len(motor_lines) == 4
    assert motor_lines[0].split()[1] == "CRITICAL"
    assert motor_lines[3].split()[1:3] == ["not", "judged"] and NOT_JUDGED_FLOOR in motor_lines[3]
    # motor 4 was judged for 2 s only: its LOE is a number, but it is not called healthy
    assert re.search(r" 2\.0 s / 15\.0 s   not judged: output at its floor.* 10\.0 s; "
                     r"another motor .* 3\.0 s$", motor_lines[3])
    assert [ln.split()[1] for ln in motor_lines[1:3]] == ["healthy", "healthy"]
    stripped = [ln.strip() for ln in lines]
    assert "22.00 s  Motor 1 OUTPUT AT MIN" in stripped and "22.50 s  Motor 1 LOE 0.90 CRITICAL" in stripped
    last = lines[-1]
    assert last.startswith("verdict: CRITICAL (motor 1 critical)")
    assert f"every motor judged {s['judged_s']:.1f} s of {s['airborne_s']:.1f} s airborne" in last


def test_the_final_lines_show_a_dash_for_a_motor_never_judged_and_say_reading_stopped(tmp_path):
    stats = InputStats(messages=10)
    stats.stopped = "corrupt data at byte 99"
    s = summarise(flight(8.0, not_judged=("", "", "", NOT_JUDGED_WINDOW)), stats=stats)
    s["health_basis"] = "steady"
    out = io.StringIO()
    cli._finish(s, tmp_path / "a.mcap", tmp_path / "a.summary.json", out)
    lines = out.getvalue().splitlines()
    m4 = next(ln for ln in lines if ln.startswith("  4 "))
    assert m4.split()[1:5] == ["not", "judged", "—", "—"] and NOT_JUDGED_WINDOW in m4
    assert any("reading stopped early: corrupt data at byte 99" in ln for ln in lines)
    assert lines[-1].startswith("verdict: NOT JUDGED")
    assert cli._exit_code(s) == 2


def test_exit_codes_and_help():
    assert [cli._exit_code({"verdict": v}) for v in ("healthy", "warning", "critical", "not judged")] == [
        0, 1, 1, 2]
    assert cli._exit_code({}) == 2
    text = cli.build_parser().format_help()
    assert "exit codes:" in text and "replay   0 judged healthy" in text and "listen" in text.split(
        "exit codes:")[1]


def test_the_demo_exits_0_only_when_it_showed_what_it_injected():
    def with_verdicts(*verdicts):
        motors = [{"motor": i + 1, "verdict": v} for i, v in enumerate(verdicts)]
        return {"verdict": "warning", "motors": motors}

    out = io.StringIO()
    assert cli._demo_result(with_verdicts("warning", "healthy", "healthy", "healthy"), {1}, out) == 0
    assert cli._demo_result(with_verdicts("healthy", "healthy", "healthy", "healthy"), {1}, out) == 1
    assert cli._demo_result(with_verdicts("warning", "critical", "healthy", "healthy"), {1}, out) == 1
    assert cli._demo_result({"verdict": "not judged", "motors": [{"motor": 1, "verdict": "not judged"}]},
                            {1}, out) == 2
    assert "NOT as injected" in out.getvalue()


# -- the README documents every field ---------------------------------------------------------------

def _readme_section() -> str:
    text = README.read_text(encoding="utf-8")
    return text[text.index("**What a run writes**"):text.index("**Health levels.**")]


def _generic(name: str) -> str:
    return re.sub(r"^loe\d+", "loeN", name)


def test_the_readme_documents_every_mcap_field_and_every_summary_key():
    doc = _readme_section()
    sink = McapSink(io.BytesIO(), 4)
    fields = set(sink._loe_schema()["properties"]) | set(sink._state_schema()["properties"])
    fields |= set(FOXGLOVE_LOG_SCHEMA["properties"]) | set(STATE_FIELDS)
    fields |= set(_Counts.NAMES) | {"mavlink_channels", "aborted_by", "source", "vehicle", "filter",
                                    "n_motors", "version", "msg_timestamp", "sec", "nsec"}
    es = flight(6.0)
    s = summarise(es, [Alert(12.0, 1, "warning", 0.3, "Motor 1 LOE 0.30 WARNING")])
    fields |= set(s) | set(s["motors"][0]) | set(s["alerts"][0]) | set(s["input"])
    fields |= {"notes", "health_basis", "baseline", "sigma", "vehicle_from_log", "taken", "assumed"}
    missing = sorted({_generic(f) for f in fields} - set(re.findall(r"`([A-Za-z0-9_]+)`", doc)))
    assert missing == []
    for topic in ("/mavhealth/loe", "/mavhealth/state", "/mavhealth/alert", "/mavlink/<MESSAGE>",
                  "mavhealth.summary", "summary.json", "mavhealth.counts"):
        assert f"`{topic}`" in doc, topic
    assert "**Exit codes**" in README.read_text(encoding="utf-8")


# -- end to end: short simulator flights ------------------------------------------------------------------

@pytest.fixture(scope="module")
def tlogs(tmp_path_factory):
    d = tmp_path_factory.mktemp("verdict")
    paths = {"clean": d / "clean.tlog", "fault": d / "fault.tlog", "short": d / "short.tlog"}
    assert sim_main(["--fast", "--tlog", str(paths["clean"]), "--duration", "40", "-q"]) == 0
    assert sim_main(["--fast", "--tlog", str(paths["fault"]), "--duration", "40", "-q",
                     "--fault", "1:step:0.4@25"]) == 0
    assert sim_main(["--fast", "--tlog", str(paths["short"]), "--duration", "8", "-q"]) == 0
    return paths


def _replay(path, tmp_path):
    mcap = tmp_path / f"{path.stem}.mcap"
    rc = cli.main(["replay", str(path), "--mcap", str(mcap)])
    return rc, mcap, json.loads(mcap.with_suffix(".summary.json").read_text())


def test_replay_of_a_healthy_flight_exits_0(tlogs, tmp_path, capsys):
    rc, mcap, s = _replay(tlogs["clean"], tmp_path)
    out = capsys.readouterr().out
    assert rc == 0 and s["verdict"] == "healthy" and s["alerts"] == []
    assert all(m["verdict"] == "healthy" and m["judged_s"] >= 25 for m in s["motors"])
    assert all(m["loe_flight"] < 0.05 and m["loe_flight_ci"][0] <= m["loe_flight"] <= m["loe_flight_ci"][1]
               for m in s["motors"])
    assert 30 <= s["airborne_s"] <= 40 and s["judged_s"] <= s["airborne_s"]
    assert out.splitlines()[-1].startswith("verdict: HEALTHY")


def test_replay_of_a_faulted_flight_exits_1_and_names_the_motor(tlogs, tmp_path, capsys):
    rc, mcap, s = _replay(tlogs["fault"], tmp_path)
    out = capsys.readouterr().out
    assert rc == 1 and s["verdict"] == "warning"
    assert [m["verdict"] for m in s["motors"]] == ["warning", "healthy", "healthy", "healthy"]
    assert s["motors"][0]["loe_last_judged"] == pytest.approx(0.4, abs=0.05)
    assert s["motors"][0]["loe_flight"] == pytest.approx(0.4, abs=0.05)  # since its first alert
    assert s["motors"][0]["loe_flight_from"] == "first alert"
    assert re.search(r"^ +2\d\.\d\d s  Motor 1 LOE", out, re.M)
    assert out.splitlines()[-1].startswith("verdict: WARNING (motor 1 warning)")
    with mcap.open("rb") as fh:
        loe = [json.loads(m.data) for _, _, m in make_reader(fh).iter_messages(topics=["/mavhealth/loe"])]
    assert all("loe1_judged" in m for m in loe)
    assert all(("loe1" in m) == m["loe1_judged"] for m in loe if m["gate"] == "airborne")


def test_replay_of_a_flight_too_short_to_judge_exits_2(tlogs, tmp_path, capsys):
    rc, _, s = _replay(tlogs["short"], tmp_path)
    out = capsys.readouterr().out
    assert rc == 2 and s["verdict"] == "not judged" and s["alerts"] == []
    assert all(m["verdict"] == "not judged" and m["judged_s"] < 5 for m in s["motors"])
    assert out.splitlines()[-1].startswith("verdict: NOT JUDGED")


def test_loe_flight_of_a_motor_that_failed_mid_flight_is_its_health_since_the_alert():
    """The demo's motor 1 lost 40 % at 30 s of 37 s airborne: the whole-flight median read 0.00."""
    from mavhealth.events import Alert, Estimate, InputStats
    from mavhealth.sinks.summary import SummaryBuilder

    b = SummaryBuilder("x", "sitl-quad", "atsukf", 2)
    for k in range(400):
        t = 0.1 * k
        loe = 0.4 if t >= 30.0 else 0.0
        b.estimate(Estimate(t, (loe, 0.0), (0.01, 0.01), 1.0, "airborne", (0.0,) * 12))
        if k == 303:
            b.alert(Alert(t, 1, "warning", 0.4, "Motor 1 LOE 0.40 WARNING"))
    m1, m2 = b.result(InputStats())["motors"]
    assert m1["loe_flight"] == 0.4 and m1["loe_flight_from"] == "first alert"
    assert m2["loe_flight"] == 0.0 and m2["loe_flight_from"] == "flight"
