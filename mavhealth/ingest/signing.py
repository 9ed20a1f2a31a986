"""MAVLink 2 signing on a pymavlink connection: the key file, what signing did to a link's input
(:class:`SigningCounts`), and the signature check (done before a stream's timestamp is kept).

What signing dropped is not corrupt input: :class:`~mavhealth.ingest.link.LinkSource` skips it
without counting it bad.
"""

from __future__ import annotations

import hashlib
import logging
import re
import stat
import weakref
from pathlib import Path

from ..errors import InputError

log = logging.getLogger("mavhealth.ingest.sources")  # the name it had before the split: kept for -v output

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
    (pymavlink turns it into BAD_DATA "Invalid signature", which :class:`~.link.LinkSource` skips without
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
