"""MAVLink sources: a live link (any pymavlink connection string) or a recorded tlog.

pymavlink comes from :mod:`mavhealth.dialect` (MAVLink 2, ardupilotmega), as for every module that uses it.

A source yields decoded records (:mod:`mavhealth.ingest.records`) of every system; picking the vehicle
is the pipeline's job. Corrupt frames (bad CRC, garbage bytes) and unusable fields (NaN) are counted in
``stats.bad`` and skipped; the counts are logged at the end.
"""

from __future__ import annotations

import hashlib
import logging
import math
import mmap
import re
import stat
import time
import weakref
from collections.abc import Iterator
from pathlib import Path

from ..dialect import mavlink, mavutil
from ..errors import ConfigError, InputError
from ..events import InputStats
from ..ids import OWN_COMPID
from .decode import USED, BadMessage, decode
from .records import Record

log = logging.getLogger(__name__)

# bytes we are willing to read from one file: a day of telemetry is ~300 MB
MAX_LOG_BYTES = 4 << 30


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
    try:
        conn = mavutil.mavlink_connection(connection, source_system=source_system,
                                          source_component=source_component, dialect="ardupilotmega",
                                          autoreconnect=False)
    except OSError as exc:
        raise InputError(f"cannot open MAVLink connection {connection!r}: {exc.strerror or exc}") from None
    except Exception as exc:  # pymavlink raises plain Exceptions for bad strings
        raise InputError(f"cannot open MAVLink connection {connection!r}: {exc}") from None
    if key is not None:
        setup_signing(conn, key, require_signing)
    return conn


SIGNING_KEY_BYTES = 32
_MAX_KEY_FILE_BYTES = 256  # 64 hex characters and blanks; a larger file is not a key file
_HEX_KEY = re.compile(rb"[0-9A-Fa-f]{64}")
INVALID_SIGNATURE = "Invalid signature"  # the reason of pymavlink's BAD_DATA for a message it dropped


def read_signing_key(path: str | Path) -> bytes:
    """The 32-byte MAVLink 2 signing secret in the key file ``path``, which holds either

    - the raw 32 bytes (exactly 32 bytes; not all printable text — that is a passphrase, not a key), or
    - 64 hexadecimal characters, blanks and a final newline allowed around them.

    MAVProxy's ``signing setup PASSPHRASE`` (and Mission Planner's) key is the SHA-256 of the passphrase;
    its file for mavhealth is made with
    ``python -c "import hashlib; print(hashlib.sha256(b'PASSPHRASE').hexdigest())" > vehicle.key``.
    Anything else is refused naming the file; a key file that others may read is warned about."""
    p = Path(path)
    try:
        st = p.stat()
        if not stat.S_ISREG(st.st_mode):
            raise InputError(f"signing key {p}: not a file")
        if st.st_size > _MAX_KEY_FILE_BYTES:
            raise InputError(f"signing key {p}: {st.st_size} bytes: expected 32 raw bytes or 64 hexadecimal "
                             "characters")
        with p.open("rb") as fh:
            data = fh.read(_MAX_KEY_FILE_BYTES + 1)
    except FileNotFoundError:
        raise InputError(f"signing key {p}: no such file") from None
    except OSError as exc:
        raise InputError(f"signing key {p}: cannot read: {exc.strerror or exc}") from None
    if st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        log.warning("signing key %s: readable by others (mode %o); chmod 600 it", p, st.st_mode & 0o777)
    if _HEX_KEY.fullmatch(data.strip()):
        key = bytes.fromhex(data.strip().decode("ascii"))
    elif len(data) == SIGNING_KEY_BYTES and not _is_text(data):
        key = data  # a random key is all text with a chance of (98 / 256) ** 32 ≈ 5e-14
    else:
        what = "characters of text (a passphrase?)" if _is_text(data) else "bytes"
        raise InputError(f"signing key {p}: {len(data)} {what}: expected the 32 raw bytes of the key or 64 "
                         "hexadecimal characters (a passphrase's key: its SHA-256, in hex)")
    _check_key(key, str(p))
    return key


def _is_text(data: bytes) -> bool:
    return bool(data) and all(0x20 <= b < 0x7F or b in b"\t\r\n" for b in data)


def _check_key(key: bytes, where: str) -> None:
    if len(key) != SIGNING_KEY_BYTES:
        raise InputError(f"signing key {where}: {len(key)} bytes: expected {SIGNING_KEY_BYTES}")
    if not any(key):
        raise InputError(f"signing key {where}: all zero: expected a secret (an all-zero key disables "
                         "signing in MAVLink)")


class SigningCounts:
    """What MAVLink 2 signing did to one link's input, read from pymavlink's counters
    (``conn.mav.signing``): ``good``, messages signed with the key; ``bad_signature``, signed with
    another key or replayed (a timestamp not newer than the last of its stream); ``rejected``, dropped
    — unsigned or badly signed while signing is required; ``unsigned_accepted``, unsigned or badly
    signed but let in because it is not."""

    def __init__(self, signing, require: bool):
        self._signing = signing
        self.require = require

    def allow_unsigned(self, mav, msg_id: int) -> bool:
        """pymavlink's ``allow_unsigned_callback``: asked for every message without a good signature."""
        return not self.require

    @property
    def good(self) -> int:
        return self._signing.goodsig_count

    @property
    def bad_signature(self) -> int:
        return self._signing.badsig_count

    @property
    def rejected(self) -> int:
        return self._signing.reject_count

    @property
    def unsigned_accepted(self) -> int:
        return self._signing.unsigned_count

    def as_dict(self) -> dict:
        return {"require": self.require, "good": self.good, "bad_signature": self.bad_signature,
                "rejected": self.rejected, "unsigned_accepted": self.unsigned_accepted}


_SIGNING: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # connection -> its SigningCounts


def setup_signing(conn, key: bytes, require: bool) -> SigningCounts:
    """MAVLink 2 signing on a pymavlink connection: everything sent is signed with ``key`` (32 bytes;
    the timestamp starts at the host clock, as pymavlink and MAVProxy do); what arrives is checked, and
    when ``require`` a message that is unsigned, signed with another key or replayed is dropped
    (pymavlink turns it into BAD_DATA "Invalid signature", which :class:`LinkSource` skips without
    counting it corrupt) and counted in the returned :class:`SigningCounts` (``rejected``). Without
    ``require`` such messages are accepted and counted (``unsigned_accepted``). MAVLink 1 messages
    carry no signature: with ``require`` they are dropped too."""
    _check_key(key, "setup_signing")
    counts = SigningCounts(conn.mav.signing, require)
    conn.setup_signing(bytes(key), sign_outgoing=True, allow_unsigned_callback=counts.allow_unsigned)
    mav = conn.mav
    mav.check_signature = lambda msgbuf, src_system, src_component: _check_signature(
        mav.signing, msgbuf, src_system, src_component)
    _SIGNING[conn] = counts
    return counts


SIGNING_EPOCH_S = 1420070400  # MAVLink 2 signing timestamps: 10 µs units since 2015-01-01 00:00 UTC
NEW_STREAM_LAG = 6000 * 1000  # a new stream's timestamp may be at most 1 min behind ours (as pymavlink)


def _check_signature(signing, msgbuf, src_system: int, src_component: int) -> bool:
    """pymavlink's ``MAVLink.check_signature``, but the signature is checked before the timestamp is
    kept. pymavlink keeps a stream's timestamp first: one forged packet with a future timestamp (any
    key) then made every later packet of the real sender on that link id, system and component "old"
    and dropped — and forged packets grew the table of streams without bound. Here only a packet
    signed with the key moves a stream's timestamp or adds a stream."""
    h = hashlib.sha256()
    h.update(signing.secret_key)
    h.update(msgbuf[:-6])  # header, payload, CRC, link id and timestamp: what the signature covers
    if h.digest()[:6] != bytes(msgbuf[-6:]):
        return False
    link_id = msgbuf[-13]
    timestamp = int.from_bytes(msgbuf[-12:-6], "little")
    stream = (link_id, src_system, src_component)
    last = signing.stream_timestamps.get(stream)
    if last is not None and timestamp <= last:
        return False  # a replay, or out of order
    if last is None and timestamp + NEW_STREAM_LAG < signing.timestamp:
        return False  # a new stream far in the past: a recording played back
    signing.stream_timestamps[stream] = timestamp
    signing.timestamp = max(signing.timestamp, timestamp)
    return True


def signing_counts(conn) -> SigningCounts | None:
    """The :class:`SigningCounts` of a connection :func:`setup_signing` set up (None: not signed)."""
    try:
        return _SIGNING.get(conn)
    except TypeError:  # not weak-referenceable: never set up
        return None


def _messages(conn) -> Iterator:
    """Every message of a log connection, to its end."""
    while (msg := conn.recv_msg()) is not None:
        yield msg


class _SeqLoss:
    """Packets a sender's link lost, from its uint8 sequence number and the time its ATTITUDE carries.

    A jump of the sequence number by k means k − 1 lost, modulo 256: a burst of 300 lost looks like 44.
    Between two of the sender's ATTITUDE messages the sum of the jumps is the loss modulo 256 whatever
    the order (a swapped pair adds 1 + 254 + 1 ≡ 0); the number of packets the sender sends per second
    of its own time (learnt from stretches whose loss is unambiguous) says how many should have come,
    which picks the multiple of 256. Without a rate (the first second, a time going back) the loss is
    the residue, taken in −``REORDER``…255 − ``REORDER`` (a packet overtaken across the boundary of a
    stretch gives −1 there and +1 in the next)."""

    TAU_S = 10.0  # the rate is learnt over about this much of the sender's time
    REORDER = 8

    def __init__(self):
        self.seq: int | None = None
        self.modsum = 0  # Σ jumps since the last ATTITUDE (the loss modulo 256)
        self.received = 0  # packets since the last ATTITUDE
        self.t_ms: int | None = None
        self.pkts = 0.0  # decayed packets and seconds of unambiguous stretches: the rate
        self.secs = 0.0
        self.total = 0  # the loss counted so far (signed: see the class docstring)

    def packet(self, seq: int) -> None:
        if self.seq is not None:
            self.modsum += (seq - self.seq - 1) & 0xFF
        self.seq = seq
        self.received += 1

    def _residue(self) -> int:
        r = self.modsum % 256
        return r - 256 if r >= 256 - self.REORDER else r

    def attitude(self, t_ms: int) -> int:
        """Close the stretch since the sender's last ATTITUDE; returns the packets it lost."""
        lost = self._residue()
        dt_s = (t_ms - self.t_ms) / 1000 if self.t_ms is not None else 0.0
        if 0 < dt_s <= 60.0 and self.secs >= 1.0:
            expected = self.pkts / self.secs * dt_s - self.received
            k = round((expected - self.modsum) / 256)
            if self.modsum + 256 * k >= -self.REORDER:
                lost = self.modsum + 256 * k
        if dt_s > 0 and abs(lost) < 64:  # unambiguous: learn the rate from it
            decay = math.exp(-dt_s / self.TAU_S)
            self.pkts = self.pkts * decay + self.received + lost
            self.secs = self.secs * decay + dt_s
        self.t_ms = t_ms
        self.modsum = self.received = 0
        return lost

    def flush(self) -> int:
        """The loss of the stretch after the last ATTITUDE (no time to check it by)."""
        lost, self.modsum, self.received = self._residue(), 0, 0
        return lost


def decode_stream(msgs, stats: InputStats, senders: dict | None = None) -> Iterator[tuple[Record, object]]:
    """Decode pymavlink messages, counting the bad and the lost; yields (record, message).

    Loss is counted per sender (system and component) from its MAVLink sequence number
    (:class:`_SeqLoss`). Without this, 15 % of packets lost on a flooded link showed as 'gaps 0, bad 0'.
    A caller that decodes one message at a time keeps ``senders`` (from :func:`loss_counters`) across
    calls and calls :func:`flush_loss` at the end."""
    own = senders is None
    senders = {} if own else senders
    received, lost = stats.seq_received, stats.seq_lost

    def add_lost(key, n):
        if n:
            sender = senders[key]
            sender.total += n  # a reordering can give −1 here and +1 in the next stretch
            lost[key] = max(0, sender.total)

    try:
        for msg in msgs:
            t = msg.get_type()
            if t == "BAD_DATA":
                stats.bad += 1
                continue
            key = (msg.get_srcSystem(), msg.get_srcComponent())
            sender = senders.get(key)
            if sender is None:
                sender = senders[key] = _SeqLoss()
            sender.packet(msg.get_seq())
            received[key] = received.get(key, 0) + 1
            if t == "ATTITUDE":
                t_ms = getattr(msg, "time_boot_ms", None)
                if isinstance(t_ms, int):
                    add_lost(key, sender.attitude(t_ms))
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
    finally:
        if own:
            flush_loss(senders, stats)


def loss_counters() -> dict:
    """Per-sender loss state for :func:`decode_stream` fed one message at a time."""
    return {}


def flush_loss(senders: dict, stats: InputStats) -> None:
    """Count the loss after each sender's last ATTITUDE (no later time to check it by)."""
    for key, sender in senders.items():
        n = sender.flush()
        if n:
            sender.total += n
            stats.seq_lost[key] = max(0, sender.total)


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
    ``duration_s`` of host time has passed; host time is only used for that and for timeouts.

    On a link with signing (:func:`setup_signing`), what signing dropped is not corrupt input: it is
    not in ``stats.bad`` and does not keep the link alive (``idle_timeout_s``); ``rejected_unsigned``
    counts it and ``signing`` has the link's :class:`SigningCounts` (None without signing)."""

    def __init__(self, conn, duration_s: float | None = None, idle_timeout_s: float | None = None):
        self.conn = conn
        self.duration_s = duration_s
        self.idle_timeout_s = idle_timeout_s  # stop when nothing arrived for this long (after the first)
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
            if msg is None:
                continue
            if self.signing is not None and msg.get_type() == "BAD_DATA" \
                    and getattr(msg, "reason", "") == INVALID_SIGNATURE:
                continue  # dropped by signing: counted there (rejected_unsigned), not as corrupt
            self._last_rx = time.monotonic()
            yield msg

    def __iter__(self) -> Iterator[tuple[Record, object]]:
        self._t0 = time.monotonic()
        try:
            yield from decode_stream(self._recv(), self.stats)
        finally:
            if self.rejected_unsigned:  # the caller reports it (rejected_unsigned); here for -v
                log.info("%d messages dropped: unsigned or not signed with the signing key",
                         self.rejected_unsigned)

    def progress(self) -> float:
        return 0.0


# what a live link is asked for (the estimator's inputs and what gates and calibrates it)
STREAM_RATES_HZ = {"ATTITUDE": 50.0, "LOCAL_POSITION_NED": 25.0, "SERVO_OUTPUT_RAW": 25.0,
                   "EXTENDED_SYS_STATE": 1.0, "SYS_STATUS": 1.0}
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
