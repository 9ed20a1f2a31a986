"""The command line's wiring of the outputs: ``--record all`` through ``replay``, and ``--foxglove`` through
``listen`` (via ``demo``, which is ``listen`` on the bundled simulator): a port in use is one line before
anything runs, and a WebSocket client subscribed during the flight gets the LOE of every step it saw.
Loopback only, every wait bounded."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_foxglove_live import WAIT_S, FoxgloveClient
from test_sinks import read_mcap

from mavhealth.cli import main
from sitl_stub.__main__ import main as sim_main

REPO = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(REPO), "MAVLINK20": "1"}


@pytest.fixture(scope="module")
def hover_tlog(tmp_path_factory):
    path = tmp_path_factory.mktemp("wiring") / "hover.tlog"
    # --board-uid: the banner STATUSTEXT and AUTOPILOT_VERSION, types the records do not use
    assert sim_main(["--fast", "--tlog", str(path), "--mission", "hover", "--duration", "20",
                     "--board-uid", "001A002F3039511333333539", "-q"]) == 0
    return path


def _topics(mcap: Path) -> dict[str, int]:
    return read_mcap(mcap)["counts"]


def test_record_all_keeps_every_input_type_and_used_only_what_is_read(hover_tlog, tmp_path, capsys):
    runs = {}
    for record in ("none", "used", "all"):
        mcap = tmp_path / f"{record}.mcap"
        assert main(["replay", str(hover_tlog), "--mcap", str(mcap), "--record", record, "-q"]) in (0, 1)
        runs[record] = {t: n for t, n in _topics(mcap).items() if t.startswith("/mavlink/")}
    capsys.readouterr()
    assert runs["none"] == {}
    assert "/mavlink/ATTITUDE" in runs["used"] and "/mavlink/SERVO_OUTPUT_RAW" in runs["used"]
    assert set(runs["used"]) < set(runs["all"])  # all: the types mavhealth does not read too
    assert {"/mavlink/STATUSTEXT", "/mavlink/AUTOPILOT_VERSION"} <= set(runs["all"]) - set(runs["used"])
    for topic, n in runs["used"].items():  # and every message of the types it does
        assert runs["all"][topic] == n, topic


def _taken_port() -> socket.socket:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen()
    return s


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_listen_foxglove_on_a_port_in_use_is_one_line_before_the_link_is_read(tmp_path, capsys):
    pytest.importorskip("foxglove")
    with _taken_port() as taken:
        port = taken.getsockname()[1]
        t0 = time.monotonic()
        rc = main(["listen", f"udpin:127.0.0.1:{_free_port()}", "--duration", "30", "--logs", str(tmp_path),
                   "--foxglove", f"127.0.0.1:{port}"])
        took = time.monotonic() - t0
    err = capsys.readouterr().err
    assert rc == 2
    assert f"port {port} is already in use" in err and "--foxglove" in err
    assert "Traceback" not in err
    assert took < 10  # refused before the 30 s of listening
    assert not list(tmp_path.glob("*.mcap"))


def test_demo_serves_the_flight_live_to_a_foxglove_client(tmp_path):
    """``demo --foxglove``: the simulator flies, ``listen`` serves; a client connected during the flight
    subscribes to /mavhealth/loe and receives steps whose LOE are finite numbers for motors judged."""
    pytest.importorskip("websockets")
    pytest.importorskip("foxglove")
    port = _free_port()
    proc = subprocess.Popen([sys.executable, "-m", "mavhealth", "demo", "--duration", "16", "--speed", "4",
                             "--fault", "1:step:0.4@10", "--logs", str(tmp_path), "-q",
                             "--foxglove", f"127.0.0.1:{port}"],
                            cwd=REPO, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + WAIT_S
        client = None
        while client is None:
            try:
                client = FoxgloveClient(port)
            except OSError:
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise
                time.sleep(0.1)
        try:
            client.subscribe("/mavhealth/loe")
            got = client.messages(until_closed=True, count=40)
        finally:
            client.close()
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err[-2000:]
    assert len(got) == 40
    steps = [json.loads(payload) for topic, _, payload in got if topic == "/mavhealth/loe"]
    assert len(steps) == 40
    times = [s["timestamp"]["sec"] + s["timestamp"]["nsec"] / 1e9 for s in steps]
    assert times == sorted(times)
    judged = [s for s in steps if s["loe1_judged"]]
    assert all(isinstance(s["loe1"], float) and 0.0 <= s["loe1"] <= 1.0 for s in judged)


def test_a_replay_freezes_its_start_up_objects_out_of_the_garbage_collector(hover_tlog, tmp_path):
    """The command line freezes what imports and set-up made before it reads the input: a full cyclic
    collection then no longer walks them (13-15 ms each on the packet thread, the worst live
    latencies). Checked in a process of its own: the freeze is the whole process's."""
    code = ("import gc, sys\nfrom mavhealth.cli import main\n"
            f"rc = main(['replay', {str(hover_tlog)!r}, '--logs', {str(tmp_path)!r}, '-q'])\n"
            "print(rc, gc.get_freeze_count())\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    rc, frozen = out.stdout.split()[-2:]  # the last line: after what the replay prints
    assert rc in ("0", "1") and int(frozen) > 10_000, out.stderr[-500:]
