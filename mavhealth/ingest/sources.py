"""MAVLink sources: a live link (any pymavlink connection string) or a recorded tlog.

This module and ``sinks/gcs.py`` are the only ones that import pymavlink (it sets MAVLINK20 and a dialect
in the environment when imported; we choose MAVLink 2 and ardupilotmega explicitly, before the import).

A source yields decoded records (:mod:`mavhealth.ingest.records`) of every system; picking the vehicle
is the pipeline's job. Corrupt frames (bad CRC, garbage bytes) and unusable fields (NaN) are counted in
``stats.bad`` and skipped; the counts are logged at the end.
"""

from __future__ import annotations

import logging
import mmap
import os
import time
from collections.abc import Iterator
from pathlib import Path

from ..errors import InputError
from ..events import InputStats
from .decode import USED, BadMessage, decode
from .records import Record

os.environ.setdefault("MAVLINK20", "1")  # must precede the pymavlink import
os.environ.setdefault("MAVLINK_DIALECT", "ardupilotmega")
from pymavlink import mavutil  # noqa: E402

log = logging.getLogger(__name__)
mavlink = mavutil.mavlink

# bytes we are willing to read from one file: a day of telemetry is ~300 MB
MAX_LOG_BYTES = 4 << 30


def open_link(connection: str, source_system: int = 255, source_component: int = 191):
    """Open a pymavlink connection (``udpin:``, ``udpout:``, ``tcp:``, ``tcpin:``, serial device), with
    errors turned into one clear :class:`InputError` line."""
    try:
        return mavutil.mavlink_connection(connection, source_system=source_system,
                                          source_component=source_component, dialect="ardupilotmega",
                                          autoreconnect=False)
    except OSError as exc:
        raise InputError(f"cannot open MAVLink connection {connection!r}: {exc.strerror or exc}") from None
    except Exception as exc:  # pymavlink raises plain Exceptions for bad strings
        raise InputError(f"cannot open MAVLink connection {connection!r}: {exc}") from None


def _messages(conn) -> Iterator:
    """Every message of a log connection, to its end."""
    while (msg := conn.recv_msg()) is not None:
        yield msg


def decode_stream(msgs, stats: InputStats) -> Iterator[tuple[Record, object]]:
    """Decode pymavlink messages, counting the bad; yields (record, message)."""
    for msg in msgs:
        t = msg.get_type()
        if t == "BAD_DATA":
            stats.bad += 1
            continue
        if t not in USED:
            continue
        try:
            rec = decode(msg)
        except BadMessage as exc:
            stats.bad += 1
            if stats.bad <= 5:
                log.warning("skipped: %s", exc)
            continue
        stats.messages += 1
        yield rec, msg


class TlogSource:
    """A recorded tlog (8-byte big-endian µs timestamp + packet per record), read to its end.

    The records are framed here, not by pymavlink's log readers: those lose the rest of a file to one
    corrupt byte (``mavmmaplog``'s index parses a packet at every offset where a marker byte appears
    and crashes on ``None`` — ``AttributeError: '_instance_field'`` — and ``mavlogfile`` after a bad
    packet scans for a timestamp within 3 days of the last one, which a corrupt stamp of a good record
    makes it never find). Each packet is decoded (CRC checked) by pymavlink's ``MAVLink.decode``; where a
    record is not a valid packet, the next position followed by a packet marker is tried, so reading
    recovers past corrupt bytes. Each corrupt region (garbage, bad CRC, unknown message id) counts once
    in ``stats.bad``; a truncated last record is not counted. Should reading fail all the same, what was
    read is kept and ``stats.stopped`` says why. ``progress()`` is the fraction of the file read.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.is_file():
            raise InputError(f"{self.path}: no such file")
        self.size = self.path.stat().st_size
        if self.size > MAX_LOG_BYTES:
            raise InputError(f"{self.path}: {self.size} bytes is larger than the {MAX_LOG_BYTES} we read")
        self.stats = InputStats()
        self.skipped_bytes = 0  # in corrupt regions
        self._pos = 0

    def __iter__(self) -> Iterator[tuple[Record, object]]:
        self._pos = 0
        self.stats.stopped = None
        try:
            fh = open(self.path, "rb")
        except OSError as exc:
            raise InputError(f"{self.path}: cannot read: {exc.strerror or exc}") from None
        with fh:
            if self.size == 0:
                return
            try:
                data = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
            except (OSError, ValueError) as exc:
                raise InputError(f"{self.path}: cannot read: {exc}") from None
            try:
                yield from decode_stream(self._packets(data), self.stats)
            finally:
                data.close()
                if self.skipped_bytes:
                    log.warning("%s: skipped %d bytes of corrupt data (%d bad)", self.path.name,
                                self.skipped_bytes, self.stats.bad)

    def _packets(self, data) -> Iterator:
        """pymavlink messages of the records of ``data``, resynchronising after corrupt bytes."""
        mav = mavlink.MAVLink(None)
        mav.robust_parsing = True
        n = len(data)
        pos = 0
        bad_from: int | None = None  # start of the corrupt region we are in
        while pos + 8 + 8 <= n:  # stamp + the smallest packet (MAVLink 1, no payload)
            marker = data[pos + 8]
            msg = None
            if marker == MARKER_V2:
                flags = data[pos + 10] if pos + 10 < n else 0
                total = 12 + data[pos + 9] + (13 if flags & mavlink.MAVLINK_IFLAG_SIGNED else 0)
                ok_flags = not flags & ~mavlink.MAVLINK_IFLAG_SIGNED
            elif marker == MARKER_V1:
                total = 8 + data[pos + 9]
                ok_flags = True
            else:
                total, ok_flags = 0, False
            end = pos + 8 + total
            if ok_flags and end > n and bad_from is None:
                break  # a truncated last record
            if ok_flags and end <= n:
                try:
                    msg = mav.decode(bytearray(data[pos + 8:end]))
                except Exception:  # noqa: BLE001 - MAVError, or whatever a garbage packet raises
                    msg = None
            if msg is None:
                if bad_from is None:
                    bad_from = pos
                    self.stats.bad += 1
                pos = _next_marker(data, pos + 9, n) - 8
                continue
            if bad_from is not None:
                self.skipped_bytes += pos - bad_from
                bad_from = None
            msg._timestamp = int.from_bytes(data[pos:pos + 8], "big") * 1e-6
            pos = end
            self._pos = pos
            yield msg
        if bad_from is not None:
            self.skipped_bytes += n - bad_from
        self._pos = n

    def progress(self) -> float:
        return min(1.0, self._pos / self.size) if self.size else 1.0


MARKER_V1, MARKER_V2 = 0xFE, 0xFD


def _next_marker(data, start: int, n: int) -> int:
    """The offset of the first MAVLink packet marker at or after ``start`` (``n`` + 8 when none)."""
    found = [i for i in (data.find(b"\xfd", start), data.find(b"\xfe", start)) if i >= 0]
    return min(found) if found else n + 8


class LinkSource:
    """A live link. Iterating yields records as they arrive until ``stop()`` is called or
    ``duration_s`` of host time has passed; host time is only used for that and for timeouts."""

    def __init__(self, conn, duration_s: float | None = None, idle_timeout_s: float | None = None):
        self.conn = conn
        self.duration_s = duration_s
        self.idle_timeout_s = idle_timeout_s  # stop when nothing arrived for this long (after the first)
        self._last_rx: float | None = None
        self.stats = InputStats()
        self._stop = False
        self._t0 = time.monotonic()

    def stop(self) -> None:
        self._stop = True

    def _done(self) -> bool:
        now = time.monotonic()
        if self.idle_timeout_s is not None and self._last_rx is not None \
                and now - self._last_rx >= self.idle_timeout_s:
            return True
        return self._stop or (self.duration_s is not None and now - self._t0 >= self.duration_s)

    def _recv(self):
        while not self._done():
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.05)
            except OSError as exc:  # e.g. ICMP port unreachable bounced back on a udpout link
                log.debug("receive: %s", exc)
                continue
            if msg is not None:
                self._last_rx = time.monotonic()
                yield msg

    def __iter__(self) -> Iterator[tuple[Record, object]]:
        self._t0 = time.monotonic()
        yield from decode_stream(self._recv(), self.stats)

    def progress(self) -> float:
        return 0.0


# what a live link is asked for (the estimator's inputs and what gates and calibrates it)
STREAM_RATES_HZ = {"ATTITUDE": 50.0, "LOCAL_POSITION_NED": 25.0, "SERVO_OUTPUT_RAW": 25.0,
                   "EXTENDED_SYS_STATE": 1.0, "SYS_STATUS": 1.0}
PARAMS_WANTED = ["SIM_STUB", "MOT_THST_EXPO", "MOT_SPIN_MIN", "MOT_SPIN_MAX", "MOT_PWM_MIN", "MOT_PWM_MAX",
                 "MOT_BAT_VOLT_MAX", "MOT_BAT_VOLT_MIN", "FRAME_CLASS", "FRAME_TYPE",
                 *[f"SERVO{i}_FUNCTION" for i in range(1, 9)]]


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


def message_fields(msg) -> dict:
    """A message's fields as a plain dict (for the log)."""
    d = msg.to_dict()
    d.pop("mavpackettype", None)
    return d


def open_log(path: str | Path):
    """The right reader for a log, chosen by its content: ULog, DataFlash (.bin) or tlog; a DataFlash
    text log (lines ``FMT, 128, 89, …``) is refused in one line."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such file")
    from .dataflash import DataflashSource, looks_like_dataflash
    from .ulog import UlogSource, looks_like_ulog

    if looks_like_ulog(p):
        return UlogSource(p)
    if looks_like_dataflash(p):
        return DataflashSource(p)
    try:
        with p.open("rb") as fh:
            head = fh.read(16).lstrip()
    except OSError as exc:
        raise InputError(f"{p}: cannot read: {exc.strerror or exc}") from None
    if head.startswith(b"FMT,"):
        raise InputError(f"{p}: a DataFlash text log (.log): not read by mavhealth; use the binary .bin "
                         "log the autopilot wrote")
    return TlogSource(p)
