"""Live: the simulator on UDP loopback, ``mavhealth listen`` between it and a separate GCS receiver."""

import json
import os
import socket
import subprocess
import sys
import threading
import time

import pytest
from loopback import GcsReceiver, free_port
from pymavlink import mavutil

from mavhealth.cli import main


@pytest.mark.slow
def test_listen_sends_loe_and_a_warning_to_the_gcs(tmp_path):
    sim_port = free_port()
    fault_at = 12.0
    with GcsReceiver(["NAMED_VALUE_FLOAT", "STATUSTEXT"]) as gcs:
        sim = subprocess.Popen([sys.executable, "-m", "sitl_stub", "--out", f"udpout:127.0.0.1:{sim_port}",
                                "--mission", "hover", "--duration", "18", "--speed", "2", "--seed", "21",
                                "--fault", f"1:step:0.4@{fault_at:g}", "-q"])
        try:
            rc = main(["listen", f"udpin:127.0.0.1:{sim_port}", "--gcs", f"udpout:127.0.0.1:{gcs.port}",
                       "--duration", "12", "--mcap", str(tmp_path / "live.mcap")])
        finally:
            sim.terminate()
            sim.wait(timeout=10)
    received = gcs.messages
    assert rc == 0
    nvf = [m for m in received if m.get_type() == "NAMED_VALUE_FLOAT"]
    names = {m.name.rstrip("\x00") if isinstance(m.name, str) else m.name.decode() for m in nvf}
    assert {"LOE1", "LOE2", "LOE3", "LOE4"} <= names
    for name in ("LOE1", "LOE2", "LOE3", "LOE4"):
        ts = sorted(m.time_boot_ms for m in nvf if m.name.rstrip("\x00") == name)
        span_s = (ts[-1] - ts[0]) / 1000.0
        assert span_s > 5 and (len(ts) - 1) / span_s >= 3.8, name  # the default 4 Hz of vehicle time
    # the warning, and the vehicle time of the LOE values sent just before it
    order = list(received)
    idx = next(i for i, m in enumerate(order) if m.get_type() == "STATUSTEXT" and "WARNING" in m.text)
    text = order[idx].text
    assert text.startswith("Motor 1 ") and order[idx].severity == mavutil.mavlink.MAV_SEVERITY_WARNING
    t_before = max(m.time_boot_ms for m in order[:idx] if m.get_type() == "NAMED_VALUE_FLOAT") / 1000.0
    assert t_before - fault_at <= 2.0
    assert not any(m.get_type() == "STATUSTEXT" and "Motor 1 " not in m.text for m in received)
    assert (tmp_path / "live.mcap").stat().st_size > 0


def test_port_in_use_is_one_clear_line(capsys):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        t0 = time.monotonic()
        rc = main(["listen", f"udpin:127.0.0.1:{port}", "--duration", "1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and str(port) in err[0] and time.monotonic() - t0 < 5


def test_a_bad_baseline_is_refused_before_listening(tmp_path, capsys):
    missing = tmp_path / "healthy.bin"
    rc = main(["listen", f"udpin:127.0.0.1:{free_port()}", "--baseline", str(missing), "--duration", "1",
               "--mcap", str(tmp_path / "l.mcap")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and str(missing) in err[0]
    assert not (tmp_path / "l.mcap").exists()


@pytest.mark.slow
def test_listen_with_a_baseline_judges_on_the_steady_basis(tmp_path):
    base = tmp_path / "healthy.tlog"
    assert subprocess.run([sys.executable, "-m", "sitl_stub", "--fast", "--tlog", str(base), "--mission",
                           "hover", "--duration", "25", "--seed", "31", "-q"]).returncode == 0
    sim_port = free_port()
    with GcsReceiver(["STATUSTEXT"]) as gcs:
        sim = subprocess.Popen([sys.executable, "-m", "sitl_stub", "--out", f"udpout:127.0.0.1:{sim_port}",
                                "--mission", "hover", "--duration", "34", "--speed", "3", "--seed", "32",
                                "--fault", "2:step:0.4@18", "-q"])
        try:
            rc = main(["listen", f"udpin:127.0.0.1:{sim_port}", "--gcs", f"udpout:127.0.0.1:{gcs.port}",
                       "--baseline", str(base), "--duration", "11", "--mcap", str(tmp_path / "b.mcap")])
        finally:
            sim.terminate()
            sim.wait(timeout=10)
    texts = [m.text for m in gcs.messages]
    s = json.loads((tmp_path / "b.summary.json").read_text())
    assert rc == 0 and s["health_basis"] == "steady" and s["baseline"]["source"] == str(base)
    assert texts and all(t.startswith("Motor 2 ") for t in texts) and any("WARNING" in t for t in texts)


@pytest.mark.slow
def test_listen_over_tcp(tmp_path):
    port = free_port()
    sim = subprocess.Popen([sys.executable, "-m", "sitl_stub", "--out", f"tcpin:127.0.0.1:{port}",
                            "--mission", "hover", "--duration", "16", "--speed", "2", "--seed", "33",
                            "--fault", "1:step:0.4@10", "-q"])
    try:
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:  # the simulator listens once it has started
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            time.sleep(0.1)
        rc = main(["listen", f"tcp:127.0.0.1:{port}", "--duration", "8", "--mcap", str(tmp_path / "t.mcap")])
    finally:
        sim.terminate()
        sim.wait(timeout=10)
    s = json.loads((tmp_path / "t.summary.json").read_text())
    assert rc == 0 and s["estimates"] > 100 and [a["motor"] for a in s["alerts"]] == [1]


@pytest.mark.slow
def test_listen_on_a_serial_port(tmp_path):
    """A pseudo-terminal stands in for the USB/telemetry radio serial port: a recorded flight is written
    into its master side (20× real time) while mavhealth listens on the device; what mavhealth sends
    back (stream requests, health) is drained."""
    import pty
    import select

    tlog = tmp_path / "fault.tlog"
    assert subprocess.run([sys.executable, "-m", "sitl_stub", "--fast", "--tlog", str(tlog), "--mission",
                           "takeoff-hover-land", "--duration", "40", "--seed", "34", "--fault",
                           "1:step:0.4@30", "-q"]).returncode == 0
    data = tlog.read_bytes()
    master, slave = pty.openpty()
    stop = threading.Event()

    def vehicle():
        time.sleep(0.5)  # mavhealth opens the port (opening may flush what is already there)
        pos, t0_us, start = 0, None, time.monotonic()
        while pos + 8 <= len(data) and not stop.is_set():
            t_us = int.from_bytes(data[pos:pos + 8], "big")
            n = 8 + data[pos + 9] + (12 if data[pos + 8] == 0xFD else 8) + (13 if data[pos + 8] == 0xFD
                                                                          and data[pos + 10] & 1 else 0)
            t0_us = t_us if t0_us is None else t0_us
            while time.monotonic() - start < (t_us - t0_us) / 20e6 and not stop.is_set():
                if select.select([master], [], [], 0.005)[0]:
                    os.read(master, 4096)
            os.write(master, data[pos + 8:pos + n])
            pos += n
        while not stop.is_set():  # keep draining what mavhealth sends
            if select.select([master], [], [], 0.05)[0]:
                os.read(master, 4096)

    tx = threading.Thread(target=vehicle, daemon=True)
    tx.start()
    try:
        # the recorded vehicle does not answer parameter requests: its profile is given
        rc = main(["listen", os.ttyname(slave), "--vehicle", "sitl-quad", "--duration", "5",
                   "--mcap", str(tmp_path / "s.mcap")])
    finally:
        stop.set()
        tx.join(timeout=2)
        os.close(master)
        os.close(slave)
    s = json.loads((tmp_path / "s.summary.json").read_text())
    assert rc == 0 and s["estimates"] > 500 and [a["motor"] for a in s["alerts"]] == [1]
