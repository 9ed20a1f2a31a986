"""The MAVProxy module's settings, speech, console status field and HEARTBEAT, with the fake mpstate of
test_mavproxy.py: what a change applies to (now when disarmed, else from the next arming), a critical
said once per alert, the status field's text, and no HEARTBEAT once the monitor has stopped."""

import json
import re

import pytest

pytest.importorskip("MAVProxy")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink2  # noqa: E402
from test_mavproxy import _baseline_file, _Capture, _feed, _module, _packets, _State  # noqa: E402

from sitl_stub.__main__ import main as sim_main  # noqa: E402


@pytest.fixture(scope="module")
def fault_tlog(tmp_path_factory):
    """Arms at 2 s, motor 1 loses 0.4 of its effectiveness at 30 s, disarms at 39 s."""
    path = tmp_path_factory.mktemp("mps") / "fault.tlog"
    assert sim_main(["--fast", "--tlog", str(path), "-q", "--mission", "takeoff-hover-land", "--duration",
                     "40", "--fault", "1:step:0.4@30", "--seed", "41"]) == 0
    return path


def _heartbeats(*armed, mav_type=mavlink2.MAV_TYPE_QUADROTOR):
    """The vehicle's (system 1, component 1) HEARTBEATs, armed or not, as MAVProxy hands them over."""
    cap = _Capture()
    mav = mavlink2.MAVLink(cap, srcSystem=1, srcComponent=1)
    for a in armed:
        mav.heartbeat_send(mav_type, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA,
                           (mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if a else 0)
                           | mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0, mavlink2.MAV_STATE_STANDBY)
    return _packets(cap.buf)


def _hand(module, clock, msgs, dt_s=0.1):
    for m in msgs:
        clock.t += dt_s
        module.mavlink_packet(m)
        module.idle_task()


def _sent(state, kind):
    return [m for m in _packets(state.out.buf) if m.get_type() == kind and m.get_srcComponent() == 191]


def test_the_settings_are_listed_checked_and_applied_at_once_while_disarmed(tmp_path):
    state = _State(tmp_path)
    module, clock = _module(state)
    assert "(MAVHEALTHSETTING)" in state.completion_functions
    assert state.completion_functions["(MAVHEALTHSETTING)"]("") == ["warning", "critical", "basis", "filter",
                                                                      "rate"]
    module.cmd_mavhealth(["set"])
    listed = "\n".join(state.console.lines[-5:])
    for name, value in (("warning", "0.2"), ("critical", "0.5"), ("basis", "auto"), ("filter", "atsukf"),
                        ("rate", "4")):
        assert re.search(rf"mavhealth: +{name} {re.escape(value)} ", listed), listed
    _hand(module, clock, _heartbeats(False))  # the vehicle is known, on the ground
    first = module.session
    module.cmd_mavhealth(["set", "warning", "0.25"])
    assert state.console.lines[-1] == "mavhealth: warning 0.25: applies now (the vehicle is not armed)"
    assert module.session is not first and module.monitor.cfg.health.warning == 0.25
    assert module.monitor.sysid == 1  # the new session was told what the vehicle said before
    module.cmd_mavhealth(["set", "basis", "FAST"])
    module.cmd_mavhealth(["set", "filter", "tsukf"])
    module.cmd_mavhealth(["set", "rate", "10"])
    cfg = module.monitor.cfg
    assert (cfg.health_basis, cfg.filter_name, module.mh_settings.rate) == ("fast", "tsukf", 10.0)
    module.cmd_mavhealth(["status"])
    assert "warning 0.25, critical 0.5" in state.console.lines[-1]
    assert "next flight" not in state.console.lines[-1]
    # bad input: one line naming the setting, nothing changed
    refused = [(["set", "warning", "abc"], "warning not set: warning: expected a number, got 'abc'"),
               (["set", "warning", "0.6"], "warning not set: warning/critical: expected 0 < warning < "
                                           "critical <= 1, got (0.6, 0.5)"),
               (["set", "critical", "nan"], "critical not set: critical: expected a finite number"),
               (["set", "basis", "sideways"], "basis not set: basis: expected one of auto, fast, steady"),
               (["set", "filter", "kalman"], "filter not set: filter: expected one of"),
               (["set", "rate", "0"], "rate not set: rate: expected a rate in Hz > 0 and <= 50, got 0.0"),
               (["set", "speed", "3"], "no setting 'speed': the settings are warning, critical, basis")]
    session = module.session
    for args, said in refused:
        module.cmd_mavhealth(args)
        assert said in state.console.lines[-1] and "\n" not in state.console.lines[-1], (args,
                                                                                      state.console.lines[-1])
    assert module.session is session and module.pending() == []
    settings = module.mh_settings
    assert (settings.warning, settings.basis, settings.rate) == (0.25, "fast", 10.0)
    module.cmd_mavhealth(["set", "warning", "0.25"])
    assert "nothing waits for the next flight" in state.console.lines[-1] and module.session is session
    module.unload()


def test_a_level_set_in_flight_applies_from_the_next_arming(fault_tlog, tmp_path):
    state = _State(tmp_path)
    module, clock = _module(state)
    log = mavutil.mavlink_connection(str(fault_tlog))
    _feed(module, log, until_ms=15000, clock=clock)  # armed, flying
    session = module.session
    module.cmd_mavhealth(["set", "critical", "0.3"])
    said = state.console.lines[-1]
    assert said == ("mavhealth: critical 0.3: applies from the next flight (at the next arming); this flight "
                    "goes on with critical 0.5")
    assert module.session is session and module.monitor.cfg.health.critical == 0.5
    module.cmd_mavhealth(["status"])
    assert "critical 0.5; from the next flight: critical 0.3" in state.console.lines[-1]
    _feed(module, log, clock=clock)  # the fault at 30 s: a warning at this flight's levels; disarmed at 39 s
    assert module.session is session and module.pending() == ["critical"]
    texts = [m.text for m in _sent(state, "STATUSTEXT")]
    assert texts and all("CRITICAL" not in t for t in texts) and any("WARNING" in t for t in texts), texts
    assert state.functions.said == []  # a warning is written on the console, not spoken
    _hand(module, clock, _heartbeats(False, False))  # still on the ground
    assert module.session is session
    _hand(module, clock, _heartbeats(True))  # the next flight
    assert module.session is not session and module.monitor.cfg.health.critical == 0.3
    assert module.pending() == [] and module.monitor.armed
    assert any(line == "mavhealth: armed: this flight runs with critical 0.3" for line in state.console.lines)
    assert any(line.startswith("mavhealth: wrote ") for line in state.console.lines)  # the first flight's
    module.unload()
    summaries = sorted(tmp_path.glob("mavhealth-*.summary.json"))
    assert len(summaries) == 1  # the second session never estimated: it wrote nothing
    assert json.loads(summaries[0].read_text())["estimates"] > 1000  # the first flight, whole


def test_a_baseline_taken_in_flight_waits_for_the_next_arming(fault_tlog, tmp_path):
    state = _State(tmp_path)
    module, clock = _module(state)
    log = mavutil.mavlink_connection(str(fault_tlog))
    _feed(module, log, until_ms=15000, clock=clock)
    session = module.session
    module.cmd_mavhealth(["baseline", str(_baseline_file(tmp_path / "quad.json", 4, "sitl-quad"))])
    said = state.console.lines[-1]
    assert "not taken" not in said and "quad.json" in said, said
    assert said.endswith("applies from the next flight (at the next arming); this flight goes on with no "
                         "baseline")
    assert module.session is session and module.monitor.cfg.baseline is None
    module.cmd_mavhealth(["status"])
    status = state.console.lines[-1]
    assert "from the next flight: baseline " in status and "quad.json" in status, status
    _feed(module, log, clock=clock)
    assert module.session is session and module.monitor.cfg.baseline is None  # the MCAP is not split
    _hand(module, clock, _heartbeats(False, True))
    assert module.session is not session and module.monitor.cfg.baseline is not None
    assert module.monitor.cfg.baseline.source.endswith("quad.json")
    module.unload()


def test_a_baseline_taken_on_the_ground_applies_at_once(fault_tlog, tmp_path):
    state = _State(tmp_path)
    module, clock = _module(state)
    _hand(module, clock, _heartbeats(False))
    module.cmd_mavhealth(["baseline", str(_baseline_file(tmp_path / "quad.json", 4, "sitl-quad"))])
    assert state.console.lines[-1].endswith("applies now (the vehicle is not armed)")
    assert module.monitor.cfg.baseline is not None and module.pending() == []
    module.unload()


def test_a_critical_is_said_once_per_alert_not_per_step(fault_tlog, tmp_path):
    state = _State(tmp_path)
    module, clock = _module(state)
    module.cmd_mavhealth(["set", "critical", "0.3"])  # no vehicle yet: at once
    assert module.monitor.cfg.health.critical == 0.3
    _feed(module, mavutil.mavlink_connection(str(fault_tlog)), clock=clock)
    module.unload()
    critical = [m.text for m in _sent(state, "STATUSTEXT") if "CRITICAL" in m.text]
    assert critical and all(t.startswith("Motor 1 LOE") for t in critical)
    assert state.functions.said == critical  # said (on the console, and spoken) once per alert
    assert len(critical) <= 3  # the motor stays critical for 9 s: not one each step (50 a second)


def test_the_console_status_field(fault_tlog, tmp_path):
    state = _State(tmp_path)
    module, clock = _module(state)
    module.idle_task()
    assert state.console.status["LOE"] == ("LOE --", "grey", 5)
    log = mavutil.mavlink_connection(str(fault_tlog))
    _feed(module, log, until_ms=1500, clock=clock)  # modelled, stepping, on the ground: not flown yet
    assert module.monitor.t_s is not None and state.console.status["LOE"] == ("LOE --", "grey", 5)
    module.cmd_mavhealth(["status"])
    assert "not flown yet" in state.console.lines[-1] and "0.00" not in state.console.lines[-1]
    _feed(module, log, until_ms=25000, clock=clock)
    text, colour, row = state.console.status["LOE"]
    assert re.fullmatch(r"LOE( (-?\d\.\d\d|—)){4}", text) and colour == "green" and row == 5, text
    _feed(module, log, until_ms=34000, clock=clock)  # motor 1 warned
    text, colour, _ = state.console.status["LOE"]
    cells = text.split()[1:]
    assert colour == "orange" and 0.3 <= float(cells[0]) <= 0.5, text
    assert all(abs(float(c)) < 0.15 for c in cells[1:]), text
    assert module.status_field() == (text, colour)
    # refreshed twice a second of host time at most, and only when it changed
    assert state.console.status_calls <= 2 * 34 + 2
    module.unload()
    assert state.console.status["LOE"][0] == ""  # cleared when the module goes, and its command
    assert "mavhealth" not in state.command_map


def test_a_text_console_without_status_fields_is_left_alone(fault_tlog, tmp_path, capsys):
    from MAVProxy.modules.lib.textconsole import SimpleConsole

    state = _State(tmp_path)
    state.console = SimpleConsole()  # MAVProxy's own text console: set_status does nothing
    state.functions.console = state.console
    module, clock = _module(state)
    _feed(module, mavutil.mavlink_connection(str(fault_tlog)), until_ms=34000, clock=clock)
    module.unload()
    out = capsys.readouterr().out
    assert "Motor 1 LOE" in out and not any(line.startswith("LOE ") for line in out.splitlines())


def test_no_heartbeat_once_the_monitor_has_stopped_or_the_vehicle_is_silent(tmp_path):
    state = _State(tmp_path)
    module, clock = _module(state)
    for _ in range(30):  # the vehicle's heartbeats, 0.1 s apart: 3 s
        _hand(module, clock, _heartbeats(False))
    beats = len(_sent(state, "HEARTBEAT"))
    assert 3 <= beats <= 4
    for _ in range(60):  # 6 s with nothing from the vehicle: ours stop after 3 s
        clock.t += 0.1
        module.idle_task()
    assert len(_sent(state, "HEARTBEAT")) <= beats + 4
    silent = len(_sent(state, "HEARTBEAT"))
    for _ in range(20):
        clock.t += 0.1
        module.idle_task()
    assert len(_sent(state, "HEARTBEAT")) == silent

    state = _State(tmp_path / "fixed")
    (tmp_path / "fixed").mkdir()
    module, clock = _module(state)
    _hand(module, clock, _heartbeats(False, mav_type=mavlink2.MAV_TYPE_FIXED_WING))  # cannot be modelled
    assert module.session is None and "FIXED_WING" in state.console.lines[-1]
    for _ in range(50):
        _hand(module, clock, _heartbeats(False, mav_type=mavlink2.MAV_TYPE_FIXED_WING))
    assert _sent(state, "HEARTBEAT") == []
    module.idle_task()
    assert state.console.status["LOE"][:2] == ("LOE stopped", "red")
    module.cmd_mavhealth(["status"])
    assert state.console.lines[-1].startswith("mavhealth: stopped")
    module.unload()
