"""The MAVProxy module: handed packets one at a time, health out to MAVProxy's outputs and console."""

import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("MAVProxy")
from loopback import GcsReceiver, free_port  # noqa: E402
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink2  # noqa: E402

from mavhealth import mavproxy  # noqa: E402
from sitl_stub.__main__ import main as sim_main  # noqa: E402


class _Capture:
    def __init__(self):
        self.buf = bytearray()

    def write(self, b):
        self.buf += b


class _Console:
    """MAVProxy's console: lines written, and the status fields of the graphical one."""

    def __init__(self):
        self.lines = []
        self.status = {}  # name -> (text, colour, row)
        self.status_calls = 0

    def writeln(self, text):
        self.lines.append(text)

    def set_status(self, name, text="", row=0, fg="black", bg="white"):
        self.status[name] = (text, fg, row)
        self.status_calls += 1


class _Functions:
    """MAVProxy's mpstate.functions: ``say`` writes to the console (and would speak), as MAVProxy's."""

    def __init__(self, console):
        self.console = console
        self.said = []

    def say(self, text, priority="important"):
        self.said.append(text)
        self.console.writeln(text)


class _Status:
    def __init__(self, logdir):
        self.logdir = str(logdir)


class _State:
    """What the module uses of MAVProxy's mpstate."""

    def __init__(self, logdir):
        self.command_map, self.completions, self.completion_functions = {}, {}, {}
        self.public_modules, self.multi_instance, self.instance_count = {}, {}, {}
        self.out = _Capture()
        self.mav_outputs = [self.out]
        self.sysid_outputs = {}
        self.console = _Console()
        self.functions = _Functions(self.console)
        self.status = _Status(logdir)
        self.to_vehicle = _Capture()  # what MAVProxy's own encoder and the module write to the vehicle
        self._master = type("M", (), {"mav": mavlink2.MAVLink(self.to_vehicle, srcSystem=255),
                                      "write": lambda _, b: self.to_vehicle.write(b)})()

    def master(self, target_sysid=-1):
        return self._master


class _Clock:
    """Host time for the module: the tlog's receive stamps of the packets fed so far."""

    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def _module(state):
    clock = _Clock()
    return mavproxy.HealthModule(state, clock=clock), clock


def _feed(module, log, until_ms=None, clock=None):
    """The tlog's packets to the module as MAVProxy hands them over, its idle task run between them."""
    while (m := log.recv_match()) is not None:
        if clock is not None:
            clock.t = m._timestamp
        module.mavlink_packet(m)
        module.idle_task()
        if until_ms is not None and m.get_type() == "ATTITUDE" and m.time_boot_ms > until_ms:
            return


def _packets(buf: bytes):
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    return [m for m in parser.parse_buffer(bytes(buf)) or [] if m.get_type() != "BAD_DATA"]


@pytest.fixture(scope="module")
def fault_tlog(tmp_path_factory):
    path = tmp_path_factory.mktemp("mp") / "fault.tlog"
    assert sim_main(["--fast", "--tlog", str(path), "-q", "--mission", "takeoff-hover-land", "--duration",
                     "40", "--fault", "1:step:0.4@30", "--seed", "41"]) == 0
    return path


def test_the_module_turns_packets_into_health_on_every_output(fault_tlog, tmp_path):
    state = _State(tmp_path)
    module, clock = _module(state)
    assert "mavhealth" in state.command_map and "set (MAVHEALTHSETTING)" in state.completions["mavhealth"]
    module.cmd_mavhealth([])
    assert "no estimate yet" in state.console.lines[-1]
    log = mavutil.mavlink_connection(str(fault_tlog))
    first_s = None
    while (m := log.recv_match()) is not None:
        clock.t = m._timestamp
        if first_s is None and m.get_type() == "HEARTBEAT":
            first_s = m._timestamp  # the vehicle is known from its first HEARTBEAT
        module.mavlink_packet(m)
        module.idle_task()
    last_s = clock.t
    module.cmd_mavhealth(["status"])
    assert state.console.lines[-1].startswith("mavhealth t=") and "M1 0.4" in state.console.lines[-1]
    module.unload()
    sent = _packets(state.out.buf)
    nvf = [m for m in sent if m.get_type() == "NAMED_VALUE_FLOAT"]
    text = [m.text for m in sent if m.get_type() == "STATUSTEXT"]
    assert {m.name for m in nvf} == {"LOE1", "LOE2", "LOE3", "LOE4"}
    assert all(m.get_srcSystem() == 1 and m.get_srcComponent() == 191 for m in nvf)
    assert text and text[0].startswith("Motor 1 LOE") and "WARNING" in text[0]
    assert all(t.startswith("Motor 1 ") for t in text)
    assert any(line.startswith("Motor 1 LOE") for line in state.console.lines)
    # its own HEARTBEAT once a second of host time from the moment the vehicle is known (the GCS sink's,
    # with the estimates, is not sent besides it: that would be two a second)
    beats = [m for m in sent if m.get_type() == "HEARTBEAT"]
    ml = mavutil.mavlink
    assert beats and all(m.get_srcSystem() == 1 and m.get_srcComponent() == 191
                         and m.type == ml.MAV_TYPE_ONBOARD_CONTROLLER
                         and m.autopilot == ml.MAV_AUTOPILOT_INVALID for m in beats)
    assert abs(len(beats) - (last_s - first_s)) <= 1.5, (len(beats), last_s - first_s)
    seqs = [m.get_seq() for m in sent]  # one encoder: its sequence runs on without a gap
    assert all((b - a) % 256 == 1 for a, b in zip(seqs, seqs[1:], strict=False))
    summary = json.loads(next(tmp_path.glob("mavhealth-*.summary.json")).read_text())
    assert summary["motors"][0]["first_warning_s"] is not None and 30.0 <= summary["motors"][0][
        "first_warning_s"] <= 31.0
    assert next(tmp_path.glob("mavhealth-*.mcap")).stat().st_size > 0
    # it asked the vehicle for its streams and parameters
    to_vehicle = _packets(state.to_vehicle.buf)
    asked = {m.get_type() for m in to_vehicle}
    assert {"COMMAND_LONG", "PARAM_REQUEST_READ"} <= asked
    # and the health went to the vehicle too (ArduPilot logs NAMED_VALUE_FLOAT it receives), as the module
    ours = [m for m in to_vehicle if m.get_srcComponent() == 191]
    assert {m.name for m in ours if m.get_type() == "NAMED_VALUE_FLOAT"} == {"LOE1", "LOE2", "LOE3", "LOE4"}
    assert any(m.get_type() == "STATUSTEXT" and "WARNING" in m.text for m in ours)


def test_a_bad_baseline_is_refused_on_the_console(tmp_path):
    state = _State(tmp_path)
    module = mavproxy.init(state)
    module.cmd_mavhealth(["baseline", str(tmp_path / "missing.bin")])
    assert "baseline not taken" in state.console.lines[-1] and "missing.bin" in state.console.lines[-1]
    module.cmd_mavhealth(["frobnicate"])
    assert state.console.lines[-1].startswith("usage:")
    module.unload()


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("mavproxy.py", path=str(Path(sys.executable).parent)) is None,
                    reason="mavproxy.py is not installed beside this Python")
def test_in_a_real_mavproxy_between_the_simulator_and_a_gcs(tmp_path):
    """The module loaded and set as users type it; the critical level lowered to 0.3 before the vehicle
    is there (applied at once), so that the 0.4 loss on motor 1, a warning at the default levels, is
    critical."""
    sim_port = free_port()
    with GcsReceiver(["NAMED_VALUE_FLOAT", "STATUSTEXT", "HEARTBEAT"]) as gcs:
        proxy = subprocess.Popen([str(Path(sys.executable).parent / "mavproxy.py"),
                                  f"--master=udpin:127.0.0.1:{sim_port}",
                                  f"--out=udpout:127.0.0.1:{gcs.port}",
                                  "--daemon", "--non-interactive", "--default-modules=",
                                  "--cmd=module load mavhealth;mavhealth set critical 0.3;help"],
                                 cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        time.sleep(1.0)  # MAVProxy up and listening before the vehicle talks
        sim = subprocess.run([sys.executable, "-m", "sitl_stub", "--out", f"udpout:127.0.0.1:{sim_port}",
                              "--mission", "takeoff-hover-land", "--duration", "36", "--speed", "4",
                              "--fault", "1:step:0.4@30", "--seed", "42", "-q"], timeout=60)
        proxy.terminate()
        out, _ = proxy.communicate(timeout=20)
    assert sim.returncode == 0
    assert "mavhealth: critical 0.3: applies now" in out, out[-2000:]
    assert "per-motor health (LOE)" in out  # listed by help
    ours = [m for m in gcs.messages if m.get_srcComponent() == 191]
    names = {m.name for m in ours if m.get_type() == "NAMED_VALUE_FLOAT"}
    beats = [m for m in ours if m.get_type() == "HEARTBEAT"]
    ml = mavutil.mavlink
    assert beats and all(m.type == ml.MAV_TYPE_ONBOARD_CONTROLLER and m.autopilot == ml.MAV_AUTOPILOT_INVALID
                         and m.get_srcSystem() == 1 for m in beats)
    # 1 Hz of host time (the simulator flies at 4 times real time: 1 Hz of its time would be 4 a second)
    gaps_s = np.diff([m._timestamp for m in beats])
    assert len(beats) >= 6 and 0.8 <= float(np.median(gaps_s)) <= 1.25, gaps_s
    texts = [m.text for m in ours if m.get_type() == "STATUSTEXT"]
    assert {"LOE1", "LOE2", "LOE3", "LOE4"} <= names, out[-2000:]
    assert texts and all(t.startswith("Motor 1 ") for t in texts), texts
    assert any("CRITICAL" in t for t in texts), texts
    assert "Motor 1 LOE" in out and "mavhealth: wrote" in out
    assert list(tmp_path.glob("mavhealth-*.mcap"))


def test_a_vehicle_already_flying_when_its_parameters_arrive_is_still_modelled(fault_tlog, tmp_path):
    # MAVProxy attached to a vehicle in the air: the parameters come a moment after the first steps
    state = _State(tmp_path)
    module = mavproxy.init(state)
    log = mavutil.mavlink_connection(str(fault_tlog))
    held, released = [], False
    while (m := log.recv_match()) is not None:
        if m.get_type() == "PARAM_VALUE" and not released:
            held.append(m)
            continue
        module.mavlink_packet(m)
        if not released and m.get_type() == "ATTITUDE" and m.time_boot_ms > 15000:
            released = True
            for p in held:
                module.mavlink_packet(p)
    module.unload()
    assert held and released
    summary = json.loads(next(tmp_path.glob("mavhealth-*.summary.json")).read_text())
    assert summary["vehicle"] == "sitl-quad" and summary["estimates"] > 500
    assert [a["motor"] for a in summary["alerts"]] == [1]


def _baseline_file(path, motors, profile):
    from mavhealth.identity import VehicleIdentity
    from mavhealth.runner import write_baseline
    from mavhealth.steady import Baseline

    frame = (("FRAME_CLASS", 1.0 if motors == 4 else 2.0), ("FRAME_TYPE", 1.0))
    write_baseline(path, Baseline((0.0,) * motors, (0.05,) * motors, 100, path.name, profile, 10.0,
                                  VehicleIdentity(autopilot=3, profile=profile, motors=motors, frame=frame)))
    return path


def test_a_baseline_of_another_vehicle_leaves_the_running_session_and_its_output_alone(fault_tlog, tmp_path):
    state = _State(tmp_path)
    module, clock = _module(state)
    log = mavutil.mavlink_connection(str(fault_tlog))
    _feed(module, log, until_ms=15000, clock=clock)  # flying, vehicle known (the simulator's quad)
    session, sent_before = module.session, len(state.out.buf)
    assert session is not None and len(_packets(state.out.buf)) > 0
    module.cmd_mavhealth(["baseline", str(_baseline_file(tmp_path / "hexa.json", 6, "from-log"))])
    said = state.console.lines[-1]
    assert "baseline not taken" in said and "hexa.json" in said and "motors 6 there, 4 here" in said
    module.cmd_mavhealth(["baseline", str(tmp_path / "missing.json")])  # and one that is not there
    assert "baseline not taken" in state.console.lines[-1]
    assert module.session is session and module.monitor.cfg.baseline is None
    _feed(module, log, clock=clock)
    module.unload()
    after = _packets(state.out.buf[sent_before:])
    assert {m.name for m in after if m.get_type() == "NAMED_VALUE_FLOAT"} == {"LOE1", "LOE2", "LOE3", "LOE4"}
    assert any(m.text.startswith("Motor 1 LOE") for m in after if m.get_type() == "STATUSTEXT")
    summaries = list(tmp_path.glob("mavhealth-*.summary.json"))
    assert len(summaries) == 1 and json.loads(summaries[0].read_text())["estimates"] > 1000


def test_a_baseline_found_wrong_once_the_vehicle_is_known_is_dropped_and_health_goes_on(fault_tlog, tmp_path):
    state = _State(tmp_path)
    module = mavproxy.init(state)
    # before the vehicle has said what it is, the baseline cannot be checked: it is taken for now
    module.cmd_mavhealth(["baseline", str(_baseline_file(tmp_path / "other.json", 4, "from-log"))])
    assert "baseline" in state.console.lines[-1] and "not taken" not in state.console.lines[-1]
    _feed(module, mavutil.mavlink_connection(str(fault_tlog)))
    module.unload()
    dropped = [line for line in state.console.lines if "dropped" in line]
    assert len(dropped) == 1 and "other.json" in dropped[0] and "sitl-quad" in dropped[0]
    assert "without a baseline" in dropped[0]
    sent = _packets(state.out.buf)
    assert {m.name for m in sent if m.get_type() == "NAMED_VALUE_FLOAT"} == {"LOE1", "LOE2", "LOE3", "LOE4"}
    assert any(m.text.startswith("Motor 1 LOE") for m in sent if m.get_type() == "STATUSTEXT")
    # the session that went on knew the vehicle from what it had said before (its parameters)
    summary = json.loads(max(tmp_path.glob("mavhealth-*.summary.json"), key=lambda p: p.stat().st_mtime)
                         .read_text())
    assert summary["vehicle"] == "sitl-quad" and summary["estimates"] > 1000 and "baseline" not in summary


def test_the_console_status_says_not_judged_not_a_number(fault_tlog, tmp_path):
    """Right after take-off (the filter settling) no motor is judged: 'nan' or 0.00 there would read
    as a value."""
    state = _State(tmp_path)
    module = mavproxy.init(state)
    log = mavutil.mavlink_connection(str(fault_tlog))
    while (m := log.recv_match()) is not None:
        module.mavlink_packet(m)
        mon = module.monitor
        loe = mon.reported_loe
        if mon.gate_state == "airborne" and loe is not None and not np.isfinite(loe).any():
            break
    module.cmd_mavhealth(["status"])
    line = state.console.lines[-1]
    module.unload()
    assert "nan" not in line and line.count("not judged") == 4, line
