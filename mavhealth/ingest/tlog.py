"""A recorded tlog (8-byte big-endian µs timestamp + MAVLink packet per record), framed here and
read to its end, recovering past corrupt bytes.
"""

from __future__ import annotations

import logging
import mmap
import struct
from collections.abc import Callable, Iterator
from pathlib import Path

from mypy_extensions import mypyc_attr

from ..dialect import mavlink
from ..errors import InputError
from ..events import InputStats
from .fastdecode import USED_IDS, FastDecoder
from .loss import decode_stream
from .magic import checked_log
from .records import Raw, Record

log = logging.getLogger("mavhealth.ingest.sources")  # the name it had before the split: kept for -v output

# bytes we are willing to read from one file: a day of telemetry is ~300 MB
MAX_LOG_BYTES = 4 << 30
# TlogSource(reader=...): fastdecode's decoder, or pymavlink's (the reference)
READERS = ("fast", "pymavlink")


def _messages(conn) -> Iterator:
    """Every message of a log connection, to its end."""
    while (msg := conn.recv_msg()) is not None:
        yield msg


# compiled (mavhealth/_native.py); a subclass may change how packets are decoded (the tests do)
@mypyc_attr(allow_interpreted_subclasses=True)
class TlogSource:
    """A recorded tlog (8-byte big-endian µs timestamp + packet per record), read to its end.

    The records are framed here, not by pymavlink's log readers: those lose the rest of a file to one
    corrupt byte (``mavmmaplog``'s index parses a packet at every offset where a marker byte appears
    and crashes on ``None`` — ``AttributeError: '_instance_field'`` — and ``mavlogfile`` after a bad
    packet scans for a timestamp within 3 days of the last one, which a corrupt stamp of a good record
    makes it never find). Each packet is decoded (CRC checked) by ``reader``: ``"fast"`` (default),
    :class:`~mavhealth.ingest.fastdecode.FastDecoder`, which gives the same messages 3–4× faster and, for
    the records, decodes only the message types mavhealth uses; ``"pymavlink"``, pymavlink's
    ``MAVLink.decode``, the reference the fast one is tested against. Where a record is not a valid
    packet (garbage, a bad CRC, flags MAVLink does not define), the next position followed by a packet
    marker is tried, so reading recovers past corrupt bytes; each such corrupt region counts once in
    ``stats.bad`` (a message id the dialect does not know is not corrupt: pymavlink gives it as
    ``UNKNOWN_<id>``, of system 0, component 0); a truncated last record is not counted. Should reading
    fail all the same, what was read is kept and ``stats.stopped`` says why. ``progress()`` is the
    fraction of the file read; ``stamp_s`` the tlog stamp (host time, s) of the record just yielded (None
    before the first).
    """

    def __init__(self, path: str | Path, reader: str = "fast"):
        if reader not in READERS:
            raise ValueError(f"reader {reader!r}: expected one of {', '.join(READERS)}")
        self.reader = reader
        self.path, self.size = checked_log(path, MAX_LOG_BYTES)
        self.stats = InputStats()
        self.skipped_bytes = 0  # in corrupt regions
        self._pos = 0
        self.stamp_s: float | None = None
        self.keep_unused = False  # also yield (None, raw) of the types the records do not use (record all)

    def __iter__(self) -> Iterator[tuple[Record | None, Raw]]:
        self._pos = 0
        self.stamp_s = None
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
                yield from decode_stream(self._packets(data, self._decoder(USED_IDS)), self.stats,
                                         keep_unused=self.keep_unused)
            except (OSError, ValueError) as exc:  # reading failed mid-file: what was read is kept
                self.stats.stopped = f"reading stopped at byte {self._pos} of {self.size}: {exc}"
                log.warning("%s: %s", self.path.name, self.stats.stopped)
            finally:
                data.close()
                if self.skipped_bytes:
                    log.warning("%s: skipped %d bytes of corrupt data (%d bad)", self.path.name,
                                self.skipped_bytes, self.stats.bad)

    def messages(self) -> Iterator:
        """Every pymavlink message of the tlog, of any sender, in order (``_timestamp``: its tlog stamp),
        past corrupt bytes as the records are — for a reader that needs what the records leave out
        (:mod:`mavhealth.fleet.logmeta`): every message is decoded (the fast reader's
        :class:`~mavhealth.ingest.fastdecode.FastMessage` stands in for pymavlink's). No stats are kept."""
        if not self.size:
            return
        try:
            fh = open(self.path, "rb")
        except OSError as exc:
            raise InputError(f"{self.path}: cannot read: {exc.strerror or exc}") from None
        with fh, mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as data:
            yield from self._packets(data, self._decoder(None))

    def _decoder(self, ids: frozenset | None) -> Callable:
        """``decode(data, start, end)``: the message of the packet ``data[start:end]``, or None where it is
        not a valid one. The fast reader decodes only ``ids`` fully (None: all), the others by their
        header; pymavlink decodes every packet."""
        if self.reader == "fast":
            return FastDecoder(ids).decode
        mav = mavlink.MAVLink(None)
        mav.robust_parsing = True

        def decode(data, start: int, end: int):
            try:
                return mav.decode(bytearray(data[start:end]))
            except Exception:  # noqa: BLE001 - MAVError, or whatever a garbage packet raises
                return None

        return decode

    def _packets(self, data, decode: Callable) -> Iterator:
        """The messages of the records of ``data``, resynchronising after corrupt bytes: the framing
        both readers share, so that they recover the same way."""
        n = len(data)
        pos = 0
        bad_from: int | None = None  # start of the corrupt region we are in
        head = _RECORD_HEAD.unpack_from
        while pos + 8 + 8 <= n:  # stamp + the smallest packet (MAVLink 1, no payload)
            stamp, marker, length, flags = head(data, pos)
            msg = None
            if marker == MARKER_V2:
                total = 12 + length + (13 if flags & SIGNED else 0)
                ok_flags = not flags & ~SIGNED
            elif marker == MARKER_V1:
                total = 8 + length
                ok_flags = True
            else:
                total, ok_flags = 0, False
            end = pos + 8 + total
            if ok_flags and end > n and bad_from is None:
                break  # a truncated last record
            if ok_flags and end <= n:
                msg = decode(data, pos + 8, end)
            if msg is None:
                if bad_from is None:
                    bad_from = pos
                    self.stats.bad += 1
                pos = _next_marker(data, pos + 9, n) - 8
                continue
            if bad_from is not None:
                self.skipped_bytes += pos - bad_from
                bad_from = None
            msg._timestamp = self.stamp_s = stamp * 1e-6
            pos = end
            self._pos = pos
            yield msg
        if bad_from is not None:
            self.skipped_bytes += n - bad_from
        self._pos = n

    def progress(self) -> float:
        return min(1.0, self._pos / self.size) if self.size else 1.0


MARKER_V1, MARKER_V2 = 0xFE, 0xFD
SIGNED = mavlink.MAVLINK_IFLAG_SIGNED
# a record's first bytes: its stamp (µs, big-endian), then the packet's marker, length and (MAVLink 2)
# incompat flags (for MAVLink 1, its sequence number: not read)
_RECORD_HEAD = struct.Struct(">QBBB")


def _next_marker(data, start: int, n: int) -> int:
    """The offset of the first MAVLink packet marker at or after ``start`` (``n`` + 8 when none)."""
    found = [i for i in (data.find(b"\xfd", start), data.find(b"\xfe", start)) if i >= 0]
    return min(found) if found else n + 8
