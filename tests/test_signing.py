"""MAVLink 2 signing on live links: the key file, what a link that requires signing lets in (on UDP
loopback), and that what mavhealth sends is signed with the key."""

import hashlib
import os
import socket
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from loopback import free_port  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from mavhealth.errors import ConfigError, InputError  # noqa: E402
from mavhealth.events import Alert, Estimate  # noqa: E402
from mavhealth.ingest.sources import (  # noqa: E402
    SIGNING_EPOCH_S,
    LinkSource,
    open_link,
    read_signing_key,
    setup_signing,
)
from mavhealth.sinks.gcs import GcsSink  # noqa: E402

KEY = hashlib.sha256(b"mavhealth test passphrase").digest()  # as MAVProxy's 'signing setup' derives it
OTHER = hashlib.sha256(b"another vehicle").digest()
mavlink = mavutil.mavlink


def _sender(port: int, key: bytes | None, sysid: int = 1):
    """A vehicle stand-in sending to ``port``, signing with ``key`` (None: unsigned)."""
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=sysid, source_component=1,
                                      dialect="ardupilotmega")
    if key is not None:
        conn.setup_signing(key, sign_outgoing=True)
    return conn


def _attitude(conn, k: int) -> None:
    conn.mav.attitude_send(k * 20, 0.01, -0.02, 0.5, 0.0, 0.0, 0.0)


def _receive(link, seconds: float = 3.0) -> tuple[LinkSource, list]:
    """What a LinkSource on ``link`` yields until the link has been idle 0.5 s (at most ``seconds``)."""
    src = LinkSource(link, duration_s=seconds, idle_timeout_s=0.5)
    got = [rec for rec, _ in src]
    return src, got


@pytest.fixture
def port():
    return free_port()


def test_a_key_file_is_32_raw_bytes_or_64_hex_characters(tmp_path):
    raw = tmp_path / "raw.key"
    raw.write_bytes(KEY)
    hexa = tmp_path / "hex.key"
    hexa.write_text(KEY.hex().upper() + "\n")
    assert read_signing_key(raw) == KEY and read_signing_key(hexa) == KEY
    for name, data, words in (("short.key", KEY[:31], "31 bytes"),
                              ("hex63.key", KEY.hex()[:63].encode(), "63 characters of text"),
                              ("pass.key", b"correct horse battery staple\n", "a passphrase?"),
                              ("pass32.key", b"0123456789abcdef0123456789abcdx\n", "a passphrase?"),
                              ("zero.key", bytes(32), "all zero"),
                              ("zerohex.key", b"0" * 64, "all zero"),
                              ("empty.key", b"", "0 bytes"),
                              ("big.key", os.urandom(4096), "4096 bytes")):
        path = tmp_path / name
        path.write_bytes(data)
        with pytest.raises(InputError) as err:
            read_signing_key(path)
        text = str(err.value)
        assert str(path) in text and words in text and "\n" not in text, text
    with pytest.raises(InputError, match="no such file"):
        read_signing_key(tmp_path / "missing.key")
    with pytest.raises(InputError, match="not a file"):
        read_signing_key(tmp_path)


def test_a_bad_key_fails_before_the_port_is_opened(tmp_path, port):
    bad = tmp_path / "bad.key"
    bad.write_bytes(b"secret\n")
    with pytest.raises(InputError, match="bad.key"):
        open_link(f"udpin:127.0.0.1:{port}", signing_key=bad, require_signing=True)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", port))  # still free
    with pytest.raises(ConfigError, match="require_signing"):
        open_link(f"udpin:127.0.0.1:{port}", require_signing=True)


def test_without_a_key_anything_is_accepted_as_before(port):
    link = open_link(f"udpin:127.0.0.1:{port}")
    other, unsigned = _sender(port, OTHER), _sender(port, None)
    try:
        for k in range(10):
            _attitude(other, k)
            _attitude(unsigned, k)
        src, got = _receive(link)
    finally:
        for c in (link, other, unsigned):
            c.close()
    assert len(got) == 20 and src.signing is None and src.rejected_unsigned == 0


def test_require_signing_accepts_the_key_and_drops_and_counts_the_rest(port, tmp_path):
    key_file = tmp_path / "vehicle.key"
    key_file.write_text(KEY.hex() + "\n")
    t0 = time.monotonic()
    link = open_link(f"udpin:127.0.0.1:{port}", signing_key=key_file, require_signing=True)
    good, other, spoof = _sender(port, KEY), _sender(port, OTHER), _sender(port, None)
    try:
        for k in range(20):  # unsigned spoofed messages, and another key's, inside the signed traffic
            _attitude(good, k)
            if k % 4 == 0:
                _attitude(spoof, 1000 + k)
                _attitude(other, 2000 + k)
        src, got = _receive(link)
    finally:
        for c in (link, good, other, spoof):
            c.close()
    assert [r.t_boot_ms for r in got] == [k * 20 for k in range(20)]
    assert src.rejected_unsigned == 10 and src.signing.rejected == 10
    assert src.signing.good == 20 and src.signing.bad_signature == 5
    assert src.stats.bad == 0 and src.stats.messages == 20  # dropped by signing is not corrupt input
    assert time.monotonic() - t0 < 10


def test_a_stream_signed_with_another_key_is_dropped_and_a_replay_too(port):
    link = open_link(f"udpin:127.0.0.1:{port}", signing_key=KEY, require_signing=True)
    other = _sender(port, OTHER)
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for k in range(10):
            _attitude(other, k)
        # a signed message captured and sent again: its timestamp is not newer, so it is refused
        mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        mav.signing.secret_key, mav.signing.sign_outgoing = KEY, True
        mav.signing.timestamp = int((time.time() - SIGNING_EPOCH_S) * 1e5)
        packet = mav.attitude_encode(7, 0, 0, 0, 0, 0, 0).pack(mav)
        for _ in range(3):
            raw.sendto(packet, ("127.0.0.1", port))
        src, got = _receive(link)
    finally:
        raw.close()
        link.close()
        other.close()
    assert [r.t_boot_ms for r in got] == [7]
    assert src.rejected_unsigned == 12 and src.stats.bad == 0


def test_a_forged_packet_with_a_future_timestamp_does_not_lock_the_vehicle_out(port):
    """pymavlink keeps a stream's timestamp before it checks the signature: one packet signed with any
    key, on the vehicle's link id, with a timestamp a day ahead, made every real packet after it "old"."""
    link = open_link(f"udpin:127.0.0.1:{port}", signing_key=KEY, require_signing=True)
    good = _sender(port, KEY)
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        forger = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        forger.signing.secret_key, forger.signing.sign_outgoing = OTHER, True
        forger.signing.link_id = good.mav.signing.link_id
        forger.signing.timestamp = int((time.time() - SIGNING_EPOCH_S + 86400) * 1e5)
        raw.sendto(forger.attitude_encode(999, 0, 0, 0, 0, 0, 0).pack(forger), ("127.0.0.1", port))
        time.sleep(0.05)
        for k in range(10):
            _attitude(good, k)
        src, got = _receive(link)
        streams = len(link.mav.signing.stream_timestamps)
    finally:
        for c in (raw, link, good):
            c.close()
    assert [r.t_boot_ms for r in got] == [k * 20 for k in range(10)]
    assert src.rejected_unsigned == 1 and streams == 1  # the forged stream is not kept


def test_signing_not_required_accepts_unsigned_input_and_counts_it(port):
    link = open_link(f"udpin:127.0.0.1:{port}", signing_key=KEY)
    good, unsigned = _sender(port, KEY), _sender(port, None)
    try:
        for k in range(5):
            _attitude(good, k)
            _attitude(unsigned, k)
        src, got = _receive(link)
    finally:
        for c in (link, good, unsigned):
            c.close()
    assert len(got) == 10 and src.rejected_unsigned == 0
    assert src.signing.good == 5 and src.signing.unsigned_accepted == 5


def _signed_packets(sock: socket.socket, key: bytes | None, seconds: float = 2.0) -> list:
    """Every packet that arrives on ``sock`` for up to ``seconds`` (0.3 s after the last), decoded by a
    parser that checks signatures with ``key`` (None: any) and accepts nothing unsigned."""
    mav = mavlink.MAVLink(None)
    mav.robust_parsing = True
    if key is not None:
        mav.signing.secret_key = key
    sock.settimeout(0.3)
    out, deadline = [], time.monotonic() + seconds
    while time.monotonic() < deadline:
        try:
            data = sock.recv(4096)
        except TimeoutError:
            break
        out += mav.parse_buffer(data) or []
    return out


def test_what_mavhealth_sends_is_signed_with_the_key(port):
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", port))
    try:
        link = open_link(f"udpout:127.0.0.1:{port}", signing_key=KEY)
        sink = GcsSink([link], n_motors=4, rate_hz=5.0, source_system=1)
        for k in range(3):
            sink.estimate(Estimate(t_s=1.0 + k, loe=(0.0, 0.1, 0.2, 0.3), loe_std=(0.05,) * 4, adapt=1.0,
                                   gate="airborne", state=(0.0,) * 12))
        sink.alert(Alert(t_s=3.0, motor=1, level="warning", loe=0.3, text="Motor 1 WARNING test"))
        link.mav.command_long_send(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 30, 20000, 0, 0, 0, 0, 0)
        packets = _signed_packets(gcs, KEY)
        link.close()
    finally:
        gcs.close()
    kinds = [m.get_type() for m in packets]
    assert kinds.count("NAMED_VALUE_FLOAT") == 12 and "STATUSTEXT" in kinds and "COMMAND_LONG" in kinds
    assert "BAD_DATA" not in kinds and all(m.get_signed() for m in packets)
    names = {m.name for m in packets if m.get_type() == "NAMED_VALUE_FLOAT"}
    assert names == {"LOE1", "LOE2", "LOE3", "LOE4"}


def test_a_receiver_with_another_key_refuses_what_mavhealth_sends(port):
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", port))
    try:
        link = open_link(f"udpout:127.0.0.1:{port}", signing_key=KEY)
        for k in range(3):
            link.mav.named_value_float_send(k, b"LOE1", 0.1)
        packets = _signed_packets(gcs, OTHER)
        link.close()
    finally:
        gcs.close()
    assert [m.get_type() for m in packets] == ["BAD_DATA"] * 3
    assert all(m.reason == "Invalid signature" for m in packets)


def test_setup_signing_refuses_a_key_that_is_not_32_bytes(port):
    link = open_link(f"udpin:127.0.0.1:{port}")
    try:
        with pytest.raises(InputError, match="expected 32"):
            setup_signing(link, KEY[:16], require=True)
    finally:
        link.close()


def test_the_summary_says_what_signing_let_in_and_dropped(port):
    """The counts were printed at the end of a listen but not kept in the summary JSON."""
    from mavhealth.pipeline import HealthMonitor
    from mavhealth.runner import run

    link = open_link(f"udpin:127.0.0.1:{port}", signing_key=None)
    setup_signing(link, KEY, require=True)
    good, spoof = _sender(port, KEY), _sender(port, None)
    try:
        for k in range(10):
            _attitude(good, k)
            if k % 2 == 0:
                _attitude(spoof, 1000 + k)
        src = LinkSource(link, duration_s=3.0, idle_timeout_s=0.5)
        summary = run(src, HealthMonitor(), lambda mon: [], "udp")
    finally:
        for c in (link, good, spoof):
            c.close()
    assert summary["input"]["signing"] == {"require": True, "good": 10, "bad_signature": 0, "rejected": 5,
                                           "unsigned_accepted": 0}
