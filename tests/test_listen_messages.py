"""``listen`` says what it waits for (as MAVProxy says "Waiting for heartbeat"), quiet with -q, and a
Ctrl-C before anything was estimated says that nothing was written — and nothing is."""

import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

from loopback import free_port
from pymavlink import mavutil  # MAVLink 2: MAVLINK20=1, set by conftest.py before this import

from mavhealth.cli.display import Waiting

REPO = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(REPO)}


class Listen:
    """``mavhealth listen`` in a subprocess, its stderr read line by line in a thread."""

    def __init__(self, tmp_path, connection, *extra):
        self.logs = tmp_path / "logs"
        self.proc = subprocess.Popen([sys.executable, "-m", "mavhealth", "listen", connection, "--logs",
                                      str(self.logs), *extra], stdin=subprocess.DEVNULL,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path,
                                     env=ENV)
        self.lines: queue.Queue = queue.Queue()
        self.err: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.proc.stderr:
            self.lines.put(line.rstrip("\n"))

    def wait_for(self, text: str, timeout_s: float) -> str | None:
        """The first stderr line containing ``text`` within ``timeout_s``, None if none came."""
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            try:
                line = self.lines.get(timeout=left)
            except queue.Empty:
                return None
            self.err.append(line)
            if text in line:
                return line
        return None

    def interrupt(self) -> tuple[int, list[str]]:
        self.proc.send_signal(signal.SIGINT)
        try:
            rc = self.proc.wait(timeout=10)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
        self.proc.stdout.close()
        time.sleep(0.1)
        while not self.lines.empty():
            self.err.append(self.lines.get())
        return rc, self.err


def test_waiting_for_the_heartbeat_is_said_and_a_ctrl_c_writes_nothing(tmp_path):
    port = free_port()
    listen = Listen(tmp_path, f"udpin:127.0.0.1:{port}")
    line = listen.wait_for("waiting for the vehicle's heartbeat", 8.0)  # said at once
    assert line == (f"mavhealth: waiting for the vehicle's heartbeat on udpin:127.0.0.1:{port} "
                    "(0 packets so far)")
    rc, err = listen.interrupt()
    assert rc == 130
    assert err[-1] == "mavhealth: interrupted before any data arrived; nothing written", err
    assert not any("outputs finished" in e or "Traceback" in e for e in err)
    assert not listen.logs.exists() or list(listen.logs.iterdir()) == []


def test_q_keeps_listen_quiet_while_it_waits(tmp_path):
    listen = Listen(tmp_path, f"udpin:127.0.0.1:{free_port()}", "-q")
    assert listen.wait_for("waiting", 2.0) is None
    rc, err = listen.interrupt()
    assert rc == 130 and err == ["mavhealth: interrupted before any data arrived; nothing written"]


def _vehicle(port: int, stop: threading.Event) -> None:
    """A quadrotor that sends HEARTBEAT and ATTITUDE and never SERVO_OUTPUT_RAW, whatever it is asked."""
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
    ml = mavutil.mavlink
    t0 = time.monotonic()
    k = 0
    try:
        while not stop.is_set():
            t_ms = int((time.monotonic() - t0) * 1000)
            if k % 20 == 0:
                conn.mav.heartbeat_send(ml.MAV_TYPE_QUADROTOR, ml.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0,
                                        ml.MAV_STATE_STANDBY)
            conn.mav.attitude_send(t_ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            k += 1
            time.sleep(0.05)
    finally:
        conn.close()


def test_what_a_heard_vehicle_has_not_sent_yet_is_said(tmp_path):
    port = free_port()
    listen = Listen(tmp_path, f"udpin:127.0.0.1:{port}")
    assert listen.wait_for("waiting for the vehicle's heartbeat", 8.0) is not None
    stop = threading.Event()
    sender = threading.Thread(target=_vehicle, args=(port, stop), daemon=True)
    sender.start()
    try:
        line = listen.wait_for("heard system 1", 9.0)  # the next line, ~5 s after the first
    finally:
        stop.set()
        sender.join(timeout=2)
    assert line is not None, listen.err
    assert line.startswith("mavhealth: heard system 1 (ArduPilot quadrotor); waiting for SERVO_OUTPUT_RAW "
                           f"on udpin:127.0.0.1:{port} (")
    assert int(line.rsplit("(", 1)[1].split()[0]) > 10  # the packets so far
    rc, err = listen.interrupt()
    assert rc == 130
    assert err[-1].startswith("mavhealth: interrupted before anything was estimated (") \
        and err[-1].endswith("no SERVO_OUTPUT_RAW from vehicle 1); nothing written"), err
    assert not listen.logs.exists() or list(listen.logs.iterdir()) == []


def _monitor(**kw):
    fields = dict(t_s=None, sysid=None, compid=None, vehicle_type=None, autopilot=None,
                  seen={"Attitude": 0, "ServoOutput": 0}, why_no_estimate=lambda: None)
    return SimpleNamespace(**{**fields, **kw})


def test_the_lines_say_what_is_missing_and_a_silent_link():
    w = Waiting("udpin:0.0.0.0:14550", _monitor())
    assert w.line(0, None, 0.0) == ("waiting for the vehicle's heartbeat on udpin:0.0.0.0:14550 (0 packets "
                                    "so far)")
    assert w.line(1, 0.0, 0.0) == ("waiting for the vehicle's heartbeat on udpin:0.0.0.0:14550 (1 packet so "
                                   "far, none an autopilot's HEARTBEAT)")
    w.monitor = _monitor(sysid=3, compid=1, vehicle_type="HEXAROTOR", autopilot=12,
                         seen={"Attitude": 0, "ServoOutput": 0})
    assert w.line(9, 0.0, 0.0).startswith("heard system 3 (PX4 hexarotor); waiting for ATTITUDE and "
                                          "SERVO_OUTPUT_RAW on")
    w.monitor = _monitor(sysid=3, compid=1, vehicle_type="QUADROTOR", autopilot=3,
                         seen={"Attitude": 5, "ServoOutput": 5},
                         why_no_estimate=lambda: "waiting for the vehicle's parameters (to build it)")
    assert w.line(9, 0.0, 0.0).startswith("heard system 3 (ArduPilot quadrotor); waiting for the vehicle's "
                                          "parameters")
    w.monitor = _monitor(t_s=12.0, sysid=3, compid=1)  # estimating: nothing to say while packets arrive
    assert w.line(500, 10.0, 12.0) == ""
    assert w.line(500, 10.0, 16.0) == "nothing heard on udpin:0.0.0.0:14550 for 6 s (500 packets so far)"


def test_a_line_every_few_seconds_not_on_every_call():
    clock = [0.0]
    out = SimpleNamespace(text=[], write=lambda s: out.text.append(s), flush=lambda: None)
    w = Waiting("udpin:0.0.0.0:14550", _monitor(), out=out, every_s=5.0, clock=lambda: clock[0])
    src = SimpleNamespace(packets=0, last_rx_s=None)
    for k in range(300):  # 15 s of ticks, one every 0.05 s
        clock[0] = k * 0.05
        w.tick(src)
    assert len(out.text) == 3 and all(t.startswith("mavhealth: waiting for the vehicle's heartbeat")
                                      for t in out.text)
