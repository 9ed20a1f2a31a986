"""A live MAVLink link: opening it (with signing), reading records from it until stopped, and asking
the vehicle for the streams and parameters the monitor needs (ArduPilot streams nothing by default).

pymavlink comes from :mod:`mavhealth.dialect` (MAVLink 2, ardupilotmega), as for every module that uses it.
"""

from __future__ import annotations

import contextlib
import errno
import io
import logging
import socket
import time
from collections.abc import Callable, Iterator
from pathlib import Path

from ..config import MIN_RATE_HZ
from ..dialect import mavlink, mavutil
from ..errors import ConfigError, InputError
from ..events import InputStats
from ..ids import OWN_COMPID
from .loss import decode_stream
from .records import Raw, Record
from .signing import INVALID_SIGNATURE, _check_key, read_signing_key, setup_signing, signing_counts

log = logging.getLogger("mavhealth.ingest.sources")  # the name it had before the split: kept for -v output


def open_link(connection: str, source_system: int = 255, source_component: int = OWN_COMPID,
              signing_key: bytes | str | Path | None = None, require_signing: bool = False):
    """Open a pymavlink connection (``udpin:``, ``udpout:``, ``tcp:``, ``tcpin:``, serial device), with
    errors turned into one clear :class:`InputError` line.

    ``signing_key``: the MAVLink 2 signing secret — 32 bytes, or the path of a key file
    (:func:`read_signing_key`); everything sent on the link is then signed, and with ``require_signing``
    what arrives unsigned or wrongly signed is dropped and counted (:func:`setup_signing`). The key is
    read before the link is opened, so a bad key file fails without touching the port."""
    if require_signing and signing_key is None:
        raise ConfigError("require_signing", "a signing_key to check signatures with", None, connection)
    key = None if signing_key is None else (
        signing_key if isinstance(signing_key, bytes) else read_signing_key(signing_key))
    if key is not None:
        _check_key(key, "signing_key")
    check_connection(connection)
    _refuse_a_taken_udp_port(connection)
    said = io.StringIO()  # pymavlink prints ("[Errno 111] Connection refused sleeping"): kept for -v
    try:
        with contextlib.redirect_stdout(said):
            # one attempt (retries=0): pymavlink's retries print, sleep, then fail with the same error
            conn = mavutil.mavlink_connection(connection, source_system=source_system,
                                              source_component=source_component, dialect="ardupilotmega",
                                              autoreconnect=False, retries=0)
    except ConnectionRefusedError:
        kind, _, rest = connection.partition(":")
        host, _, port = rest.rpartition(":")
        there = f"{host} TCP port {port}" if kind == "tcp" else "there"
        raise InputError(f"cannot open MAVLink connection {connection!r}: nothing listens on {there} "
                         "(connection refused): is the vehicle, the simulator or its MAVLink router running "
                         "and serving it?") from None
    except OSError as exc:
        raise InputError(f"cannot open MAVLink connection {connection!r}: {exc.strerror or exc}") from None
    except Exception as exc:  # pymavlink raises plain Exceptions for bad strings
        raise InputError(f"cannot open MAVLink connection {connection!r}: {exc}") from None
    finally:
        for line in said.getvalue().splitlines():
            log.debug("pymavlink: %s", line)
    _quiet_tcp_end(conn)
    if key is not None:
        setup_signing(conn, key, require_signing)
    return conn


# connection kinds whose rest is HOST:PORT (pymavlink's mavlink_connection)
HOST_PORT_KINDS = ("udpin", "udpout", "udp", "udpbcast", "tcp", "tcpin")
CONNECTION_FORMS = ("udpin:HOST:PORT (e.g. udpin:0.0.0.0:14550), udpout:HOST:PORT, tcp:HOST:PORT (e.g. "
                    "tcp:127.0.0.1:5760), tcpin:HOST:PORT or a serial device (e.g. /dev/ttyACM0)")


def check_connection(connection: str) -> None:
    """A connection string pymavlink can open, or one :class:`InputError` line saying what is wrong with
    it (pymavlink's own errors for a bad string are ``invalid literal for int() with base 10``).
    A string without a known kind that has a colon is taken by pymavlink as ``HOST:PORT`` of UDP; a
    serial device, a file and pymavlink's other kinds (``mcast:``, ``ws:``, ``uds:``…) are left to it."""
    where = f"cannot open MAVLink connection {connection!r}"
    if not connection.strip():
        raise InputError(f"{where}: empty; expected {CONNECTION_FORMS}")
    kind, colon, rest = connection.partition(":")
    if not colon or kind.startswith(("/", ".", "~")) or "/" in kind or "\\" in kind:
        return  # a serial device or a file path
    if kind in HOST_PORT_KINDS:
        host, colon, port = rest.rpartition(":")
        example = "0.0.0.0" if kind in ("udpin", "tcpin") else "127.0.0.1"
        form = f"{kind}:HOST:PORT, e.g. {kind}:{example}:14550"
        if not colon or not host:
            raise InputError(f"{where}: expected {form}")
        _check_port(where, port, form)
        return
    if rest.strip().isdigit():  # "HOST:PORT", pymavlink's legacy UDP form
        _check_port(where, rest, "HOST:PORT")
        return
    if kind in ("mcast", "uds", "unix", "ws", "wss", "wsserver", "csv") or len(kind) == 1:
        return  # pymavlink's other kinds; "C:..." a Windows path
    raise InputError(f"{where}: {kind!r} is not a kind of connection: expected {CONNECTION_FORMS}")


def _check_port(where: str, port: str, form: str) -> None:
    if not port.strip().isdigit():
        raise InputError(f"{where}: the port {port!r} is not a number: expected {form}")
    if not 1 <= int(port) <= 65535:
        raise InputError(f"{where}: port {int(port)} is not a port (1-65535): expected {form}")


def _quiet_tcp_end(conn) -> None:
    """pymavlink's TCP link prints "EOF on TCP socket" on every read after the other end closed (100 000
    lines a second in a receive loop) and never says so otherwise: the close is recorded instead
    (``conn.closed_by_peer``, read by :class:`LinkSource`, which then ends)."""
    if not hasattr(conn, "handle_eof"):
        return
    conn.closed_by_peer = None

    def closed(why: str):
        def handler() -> None:
            if conn.closed_by_peer is None:
                conn.closed_by_peer = why
        return handler

    conn.handle_eof = closed("the other end closed the connection")
    conn.handle_disconnect = closed("the other end reset the connection")


def _refuse_a_taken_udp_port(connection: str) -> None:
    """pymavlink binds ``udpin:`` (and ``udp:``) with SO_REUSEADDR, so a second listener on a port already
    in use binds too and silently takes the stream over from the first (which then jumps in time). A
    bind without it fails on a taken port: that is asked first, and the taken port refused."""
    kind, _, rest = connection.partition(":")
    if kind not in ("udpin", "udp") or ":" not in rest:
        return
    host, _, port = rest.rpartition(":")
    try:
        port_n = int(port)
    except ValueError:
        return  # pymavlink says what is wrong with the string
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.bind((host or "0.0.0.0", port_n))
    except OSError as exc:
        if exc.errno == errno.EADDRINUSE:
            raise InputError(f"cannot open MAVLink connection {connection!r}: UDP port {port_n} is already "
                             "in use (another mavhealth, MAVProxy or ground station listening on it); a "
                             "second listener would take its stream over") from None
        return  # another problem (a bad address): pymavlink's own error says it
    finally:
        probe.close()


class LinkSource:
    """A live link. Iterating yields records as they arrive until ``stop()`` is called or
    ``duration_s`` of host time has passed; host time is only used for that and for timeouts.

    On a link with signing (:func:`setup_signing`), what signing dropped is not corrupt input: it is
    not in ``stats.bad`` and does not keep the link alive (``idle_timeout_s``); ``rejected_unsigned``
    counts it and ``signing`` has the link's :class:`SigningCounts` (None without signing).

    ``packets`` counts every message that arrived (of any sender, corrupt ones too); ``on_wait()``, if
    given, is called at least every 0.05 s of host time while reading, whether or not anything arrives
    (the command line says from it what the link is waiting for). A TCP link the other end closed ends
    the source, said once (``closed``)."""

    def __init__(self, conn, duration_s: float | None = None, idle_timeout_s: float | None = None,
                 on_wait: Callable[[], None] | None = None):
        self.conn = conn
        self.duration_s = duration_s
        self.idle_timeout_s = idle_timeout_s  # stop when nothing arrived for this long (after the first)
        self.on_wait = on_wait
        self.keep_unused = False  # also yield (None, raw) of the types the records do not use (record all)
        self.packets = 0
        self.closed: str | None = None  # why the link ended on its own (the other end closed it)
        self._last_rx: float | None = None
        self.stats = InputStats()
        self.signing = signing_counts(conn)
        self.stats.signing = self.signing  # for the summary
        self._stop = False
        self._t0 = time.monotonic()

    @property
    def rejected_unsigned(self) -> int:
        """Messages dropped because signing is required and they were unsigned or badly signed."""
        return self.signing.rejected if self.signing is not None else 0

    @property
    def last_rx_s(self) -> float | None:
        """Host time (``time.monotonic``) the last message arrived, None before the first."""
        return self._last_rx

    def stop(self) -> None:
        self._stop = True

    def _done(self) -> bool:
        now = time.monotonic()
        peer = getattr(self.conn, "closed_by_peer", None)
        if peer is not None and self.closed is None:
            self.closed = peer
            log.warning("%s: %s; the link ended", getattr(self.conn, "address", "the link"), peer)
        if self.closed is not None:
            return True
        if self.idle_timeout_s is not None and self._last_rx is not None \
                and now - self._last_rx >= self.idle_timeout_s:
            return True
        return self._stop or (self.duration_s is not None and now - self._t0 >= self.duration_s)

    def _recv(self):
        while not self._done():
            if self.on_wait is not None:
                self.on_wait()
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.05)
            except OSError as exc:  # e.g. ICMP port unreachable bounced back on a udpout link
                log.debug("receive: %s", exc)
                if getattr(self.conn, "closed_by_peer", None) is None:
                    continue
                time.sleep(0.01)  # a reset TCP link: _done() ends it
                continue
            if msg is None:
                continue
            self.packets += 1
            if self.signing is not None and msg.get_type() == "BAD_DATA" \
                    and getattr(msg, "reason", "") == INVALID_SIGNATURE:
                continue  # dropped by signing: counted there (rejected_unsigned), not as corrupt
            self._last_rx = time.monotonic()
            yield msg

    def __iter__(self) -> Iterator[tuple[Record, Raw]]:
        self._t0 = time.monotonic()
        try:
            yield from decode_stream(self._recv(), self.stats, keep_unused=self.keep_unused)
        finally:
            if self.rejected_unsigned:  # the caller reports it (rejected_unsigned); here for -v
                log.info("%d messages dropped: unsigned or not signed with the signing key",
                         self.rejected_unsigned)

    def progress(self) -> float:
        return 0.0


# what a live link is asked for (the estimator's inputs and what gates and calibrates it)
STREAM_RATES_HZ = {"ATTITUDE": 50.0, "LOCAL_POSITION_NED": 25.0, "SERVO_OUTPUT_RAW": 50.0,
                   "EXTENDED_SYS_STATE": 1.0, "SYS_STATUS": 1.0}
# the estimator's inputs, whose rate granted is measured and said: record type → message
MEASURED_STREAMS = {"Attitude": "ATTITUDE", "ServoOutput": "SERVO_OUTPUT_RAW",
                    "LocalPosition": "LOCAL_POSITION_NED"}
GRANTED_WINDOW_S = 5.0  # vehicle seconds the rates are counted over after a request
PARAMS_WANTED = ["SIM_STUB", "MOT_THST_EXPO", "MOT_SPIN_MIN", "MOT_SPIN_MAX", "MOT_PWM_MIN", "MOT_PWM_MAX",
                 "MOT_BAT_VOLT_MAX", "MOT_BAT_VOLT_MIN", "FRAME_CLASS", "FRAME_TYPE",
                 *[f"SERVO{i}_FUNCTION" for i in range(1, 9)]]


class StreamRequests:
    """When to ask a live vehicle for its streams and parameters (ArduPilot streams nothing by default):
    once it is known; again every ``retry_s`` until the monitor takes a step; after a reboot the monitor
    saw (its time going back); and after ``heartbeat_gap_s`` without the vehicle's HEARTBEAT (a reboot
    whose new time is already past the old one, or a link that came back: rates set before may be gone).
    ``due(monitor, rec, now_s)`` is asked for every record the monitor accepted; host time only."""

    def __init__(self, retry_s: float = 5.0, heartbeat_gap_s: float = 3.0):
        self.retry_s, self.heartbeat_gap_s = retry_s, heartbeat_gap_s
        self.asked_s: float | None = None
        self._boots = 0
        self._heartbeat_s: float | None = None
        self.granted_hz: dict[str, float] | None = None  # measured after the first request
        self._counts: dict[str, int] = {}
        self._t0: float | None = None  # vehicle time the measurement window starts at

    def measure(self, monitor, rec, now_s: float) -> None:
        """Counts the estimator's inputs over GRANTED_WINDOW_S of the vehicle's own time (its records'
        stamps: a simulator faster than real time, or a link that delivers in bursts, would fool host
        time) after the first request, then says in the monitor's notes what was asked and what the
        vehicle sends (a vehicle or a radio may grant less)."""
        if self.asked_s is None or self.granted_hz is not None:
            return
        kind = type(rec).__name__
        if kind not in MEASURED_STREAMS or getattr(rec, "port", 0) != 0:
            return
        t = rec.t_boot_us / 1e6 if kind == "ServoOutput" else rec.t_boot_ms / 1e3
        if self._t0 is None:
            if kind != "Attitude":
                return
            self._t0 = t  # the window starts at the first ATTITUDE after the request
        if t < self._t0:  # a reboot: start again
            self._t0, self._counts = None, {}
            return
        if t - self._t0 < GRANTED_WINDOW_S:
            self._counts[kind] = self._counts.get(kind, 0) + 1
            return
        self.granted_hz = {MEASURED_STREAMS[k]: self._counts.get(k, 0) / GRANTED_WINDOW_S
                           for k in MEASURED_STREAMS}
        asked = ", ".join(f"{m} {STREAM_RATES_HZ[m]:g} Hz" for m in self.granted_hz)
        got = ", ".join(f"{hz:.1f}" for hz in self.granted_hz.values())
        short = [m for m, hz in self.granted_hz.items() if hz < 0.8 * STREAM_RATES_HZ[m]]
        monitor.notes.append(f"asked the vehicle for {asked}; it sends {got} Hz" + (
            f" — {', '.join(short)} slower than asked: health is judged at the rate that arrives "
            f"(the filter needs ATTITUDE at {MIN_RATE_HZ:g} Hz or more; below that only the flight's steady "
            "balance is judged)" if short else ""))

    def due(self, monitor, rec, now_s: float) -> bool:
        if monitor.sysid is None or monitor.compid is None:
            return False
        gap = False
        if type(rec).__name__ == "Heartbeat":
            gap = self._heartbeat_s is not None and now_s - self._heartbeat_s > self.heartbeat_gap_s
            self._heartbeat_s = now_s
        rebooted = monitor.reboots > self._boots
        if self.asked_s is None or rebooted or gap or \
                (now_s - self.asked_s > self.retry_s and monitor.t_s is None):
            self.asked_s, self._boots = now_s, monitor.reboots
            return True
        return False


def request_streams(conn, target_system: int, target_component: int, rates_hz: dict[str, float]) -> None:
    """Ask the vehicle for the messages we need (MAV_CMD_SET_MESSAGE_INTERVAL); ArduPilot streams
    nothing by default, PX4 sends SERVO_OUTPUT_RAW at 1 Hz in its normal mode."""
    for name, hz in rates_hz.items():
        msg_id = getattr(mavlink, f"MAVLINK_MSG_ID_{name}")
        conn.mav.command_long_send(target_system, target_component,
                                   mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id,
                                   int(round(1e6 / hz)), 0, 0, 0, 0, 0)


def request_params(conn, target_system: int, target_component: int, names: list[str]) -> None:
    for name in names:
        conn.mav.param_request_read_send(target_system, target_component, name.encode("ascii"), -1)
