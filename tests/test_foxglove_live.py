"""The live Foxglove view (``mavhealth.sinks.live_foxglove``): a simulated flight replayed through
``runner.run`` with the Foxglove server among its sinks, watched by a WebSocket client speaking the
Foxglove WebSocket protocol (subprotocol ``foxglove.sdk.v1``: serverInfo, advertise, subscribe, binary
message data opcode 1); what it receives is what the run produced and what the MCAP kept. Loopback only,
every wait bounded."""

from __future__ import annotations

import gc
import json
import os
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from test_sinks import make_estimate, read_mcap

from mavhealth.errors import OutputError, UsageError
from mavhealth.events import Alert, Estimate, Notice
from mavhealth.sinks.live_foxglove import DEFAULT_ADDRESS, SUBPROTOCOL, parse_address

REPO = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(REPO), "MAVLINK20": "1"}
WAIT_S = 10.0  # the longest any single wait of these tests may take


@pytest.fixture(scope="module")
def sdk():
    pytest.importorskip("websockets")
    return pytest.importorskip("foxglove")


class FoxgloveClient:
    """A minimal Foxglove WebSocket client: the server's info, the channels it advertised (by topic),
    subscriptions, and the binary messages received (subscription id, log time in ns, payload)."""

    def __init__(self, port: int):
        from websockets.sync.client import connect

        self._connection = connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], open_timeout=WAIT_S)
        self.ws = self._connection.__enter__()  # `with connect(...)`, across the client's methods
        self.server_info = json.loads(self.ws.recv(timeout=WAIT_S))
        self.channels: dict[str, dict] = {}
        self.subscriptions: dict[int, str] = {}
        self._sent: dict[int, dict] = {}  # subscription id → the subscription sent (to send again)

    def wait_for_channel(self, topic: str) -> dict:
        deadline = time.monotonic() + WAIT_S
        while topic not in self.channels:
            self._handle(self.ws.recv(timeout=max(0.01, deadline - time.monotonic())))
        return self.channels[topic]

    def subscribe(self, topic: str) -> int:
        sub_id = len(self.subscriptions) + 1
        channel = self.wait_for_channel(topic)
        time.sleep(0.05)  # the advertisement recorded by the server too (see _handle's status)
        subscription = {"id": sub_id, "channelId": channel["id"]}
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [subscription]}))
        self.subscriptions[sub_id] = topic
        self._sent[sub_id] = subscription
        return sub_id

    def messages(self, until_closed: bool = True, count: int | None = None) -> list[tuple[str, int, bytes]]:
        """(topic, log time ns, payload) of the messages received until the server closes the connection
        (or ``count`` arrived); bounded by WAIT_S of silence."""
        from websockets.exceptions import ConnectionClosed

        out = []
        try:
            while count is None or len(out) < count:
                got = self._handle(self.ws.recv(timeout=WAIT_S))
                if got is not None:
                    out.append(got)
        except ConnectionClosed:
            if not until_closed and count is not None:
                raise
        return out

    def _handle(self, frame):
        if isinstance(frame, str):
            msg = json.loads(frame)
            if msg["op"] == "advertise":  # a topic advertised again (a newer channel): the newer one
                self.channels.update((ch["topic"], ch) for ch in msg["channels"])
            elif msg["op"] == "unadvertise":  # a channel gone (an earlier run's, in this process)
                gone = set(msg["channelIds"])
                self.channels = {t: ch for t, ch in self.channels.items() if ch["id"] not in gone}
            elif msg["op"] == "status" and "unknown channel" in str(msg.get("message", "")).lower():
                # the SDK's server can refuse a subscription sent just after the advertisement, before
                # it has recorded the channel as advertised to this client: sent again, as a client
                # that retries does (the refused subscription holds no id on the server)
                time.sleep(0.05)
                for subscription in self._sent.values():
                    self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [subscription]}))
            return None
        opcode, sub_id, log_ns = struct.unpack_from("<BIQ", frame)
        assert opcode == 1  # message data
        return self.subscriptions[sub_id], log_ns, bytes(frame[13:])

    def close(self):
        self._connection.__exit__(None, None, None)


def _port_is_free(port: int) -> bool:
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _freed(port: int) -> bool:
    """Whether the server's port is free again within WAIT_S (a stopped server lets it go at once, or
    nearly: its listener closes on its own thread)."""
    deadline = time.monotonic() + WAIT_S
    while not _port_is_free(port):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


# -- the address -------------------------------------------------------------------------------------------

def test_the_address_is_host_and_port_loopback_by_default():
    assert DEFAULT_ADDRESS == "127.0.0.1:8765"
    assert parse_address("127.0.0.1:8765") == ("127.0.0.1", 8765)
    assert parse_address("0.0.0.0:9000") == ("0.0.0.0", 9000)
    assert parse_address(":9001") == ("127.0.0.1", 9001)
    assert parse_address("9002") == ("127.0.0.1", 9002)
    assert parse_address("[::1]:8765") == ("::1", 8765)
    for bad in ("", "localhost", "host:", "host:99999", "host:-1", "::1:8765", "h:80x"):
        with pytest.raises(UsageError, match="--foxglove: expected HOST:PORT"):
            parse_address(bad)


def test_a_run_without_foxglove_does_not_import_the_sdk(tmp_path):
    """The SDK is imported only by a run that asks for a server."""
    code = ("import sys\n"
            "import mavhealth.cli, mavhealth.runner, mavhealth.sinks.live_foxglove\n"
            "from mavhealth.sinks import run_sinks\n"
            f"run_sinks({str(tmp_path / 'x.mcap')!r}, {str(tmp_path / 'x.json')!r}, 'udpin:0.0.0.0:14550')\n"
            "assert 'foxglove' not in sys.modules, sorted(m for m in sys.modules if 'foxglove' in m)\n")
    subprocess.run([sys.executable, "-c", code], cwd=REPO, env=ENV, check=True, timeout=60)


# -- a simulated flight, watched live -------------------------------------------------------------------

@pytest.fixture(scope="module")
def sim_tlog(tmp_path_factory) -> Path:
    tlog = tmp_path_factory.mktemp("live") / "sim20.tlog"
    subprocess.run([sys.executable, "-m", "sitl_stub", "--fast", "--tlog", str(tlog), "--duration", "20",
                    "--fault", "2:step:0.3@10", "-q"], cwd=REPO, env=ENV, check=True, timeout=120)
    return tlog


def test_a_flight_is_served_live_as_the_run_produced_it(sdk, sim_tlog, tmp_path):
    from mavhealth.ingest.sources import TlogSource
    from mavhealth.pipeline import HealthMonitor
    from mavhealth.runner import run
    from mavhealth.sinks import run_sinks
    from mavhealth.sinks.live_foxglove import FoxgloveServer

    server = FoxgloveServer("127.0.0.1", 0)  # a free loopback port
    port = server.port
    assert server.url == f"ws://127.0.0.1:{port}" and server.running
    subscribed = threading.Event()
    received: list = []
    failed: list = []

    def watch():
        try:
            client = FoxgloveClient(port)
            assert client.server_info["op"] == "serverInfo" and client.server_info["name"] == "mavhealth"
            client.subscribe("/mavhealth/loe")
            time.sleep(0.3)  # the server takes the subscription before the run goes on
            subscribed.set()
            received.extend(client.messages())  # until the run's end stops the server
        except BaseException as exc:  # seen by the main thread
            failed.append(exc)
            subscribed.set()

    estimates: dict[int, Estimate] = {}

    def on_event(ev, mon):
        if isinstance(ev, Estimate):
            estimates[round(ev.t_s * 1e9)] = ev
            if len(estimates) == 1:
                assert subscribed.wait(WAIT_S), "the client did not subscribe"
            time.sleep(0.0005)  # a flight's pace, roughly: the client's backlog is not overrun

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    mcap = tmp_path / "live.mcap"
    make = run_sinks(mcap, tmp_path / "live.summary.json", str(sim_tlog), foxglove=server)
    summary = run(TlogSource(sim_tlog), HealthMonitor(), make, str(sim_tlog), on_event=on_event)
    watcher.join(WAIT_S)
    assert not watcher.is_alive(), "the connection stayed open after the run ended"
    assert not failed, failed
    assert not server.running and _freed(port)  # the run's end stopped the server

    assert summary["estimates"] == len(estimates) > 500 and summary["output_errors"] == []
    assert {topic for topic, _, _ in received} == {"/mavhealth/loe"}
    assert len(received) > 0.9 * len(estimates)  # all but those before the subscription
    in_file = {log_ns: data for log_ns, _, data in read_mcap(mcap)["messages"]["/mavhealth/loe"]}
    airborne_judged = 0
    for _, log_ns, payload in received:
        msg = json.loads(payload)
        e = estimates[log_ns]  # the estimate of that time
        assert msg["timestamp"] == {"sec": log_ns // 10**9, "nsec": log_ns % 10**9}
        assert msg == in_file[log_ns]  # what the MCAP kept of that step
        assert msg["gate"] == e.gate
        for i in range(4):
            if msg[f"loe{i + 1}_judged"]:
                assert msg[f"loe{i + 1}"] == round(e.loe[i], 6)
                assert msg[f"loe{i + 1}_std"] == round(e.loe_std[i], 6)
                airborne_judged += e.gate == "airborne"
            else:
                assert f"loe{i + 1}" not in msg and msg[f"loe{i + 1}_not_judged"]
    assert airborne_judged > 1000
    late = [json.loads(p) for _, ns, p in received if ns > 16e9 and estimates[ns].gate == "airborne"]
    assert late and max(m.get("loe2", 0.0) for m in late) > 0.15  # the fault on motor 2, seen live


def test_alerts_and_notices_are_served_as_foxglove_log_and_close_stops_the_server(sdk):
    from mavhealth.sinks.live_foxglove import FoxgloveServer

    server = FoxgloveServer("127.0.0.1", 0)
    sink = server.sink(4)
    client = FoxgloveClient(server.port)
    try:
        channels = {t: client.wait_for_channel(t) for t in ("/mavhealth/loe", "/mavhealth/state",
                                                             "/mavhealth/alert")}
        assert {t: c["schemaName"] for t, c in channels.items()} == {
            "/mavhealth/loe": "mavhealth.Loe", "/mavhealth/state": "mavhealth.State",
            "/mavhealth/alert": "foxglove.Log"}
        assert all(c["encoding"] == "json" and c["schemaEncoding"] == "jsonschema" for c in channels.values())
        assert "loe4_std" in json.loads(channels["/mavhealth/loe"]["schema"])["properties"]
        client.subscribe("/mavhealth/alert")
        client.subscribe("/mavhealth/state")
        time.sleep(0.3)
        sink.alert(Alert(12.5, 3, "critical", 0.62, "Motor 3 LOE 0.62 CRITICAL"))
        sink.notice(Notice(13.0, "mavhealth: no ATTITUDE, health paused"))
        sink.estimate(make_estimate(60))
        got = client.messages(until_closed=False, count=3)
    finally:
        client.close()
    alert, notice, state = got
    assert alert[:2] == ("/mavhealth/alert", 12_500_000_000)
    assert json.loads(alert[2]) == {"timestamp": {"sec": 12, "nsec": 500_000_000}, "level": 4,
                                    "message": "Motor 3 LOE 0.62 CRITICAL", "name": "mavhealth/motor3",
                                    "file": "", "line": 0}
    assert json.loads(notice[2])["level"] == 3 and json.loads(notice[2])["name"] == "mavhealth/link"
    assert state[0] == "/mavhealth/state"
    assert json.loads(state[2])["n_m"] == round(make_estimate(60).state[0], 6)
    port = server.port
    sink.close({"verdict": "critical"})
    assert sink.closed and not server.running and _freed(port)
    sink.close()  # a second close does nothing
    with pytest.raises(UsageError, match="after close"):
        sink.estimate(make_estimate(61))
    with pytest.raises(UsageError, match="after stop"):
        server.sink(4)


def test_a_port_in_use_is_one_clear_line_before_the_run(sdk, tmp_path):
    from mavhealth.sinks import run_sinks

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with pytest.raises(OutputError) as err:
            run_sinks(tmp_path / "x.mcap", tmp_path / "x.json", "udpin:0.0.0.0:14550",
                      foxglove=f"127.0.0.1:{port}")
    text = str(err.value)
    assert "\n" not in text and f"ws://127.0.0.1:{port}" in text and "already in use" in text
    assert "--foxglove HOST:PORT" in text
    assert not (tmp_path / "x.mcap").exists()  # nothing was opened


def test_a_server_whose_run_made_no_sink_stops_when_dropped(sdk):
    from mavhealth.sinks.live_foxglove import FoxgloveServer

    server = FoxgloveServer("127.0.0.1", 0)
    port = server.port
    assert not _port_is_free(port)
    del server
    gc.collect()
    assert _freed(port)
