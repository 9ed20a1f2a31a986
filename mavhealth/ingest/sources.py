"""MAVLink sources: a live link (any pymavlink connection string) or a recorded log, and
:func:`open_log`, which picks a log's reader by its content (ULog, DataFlash or tlog).

A source yields ``(record, raw)`` pairs: a record (:mod:`mavhealth.ingest.records`) of any system
(picking the vehicle is the pipeline's job) and the :class:`~mavhealth.ingest.records.Raw` it was made
of. Corrupt frames (bad CRC, garbage bytes) and unusable fields (NaN) are counted in ``stats.bad`` and
skipped; the counts are logged at the end.

Where each part is: :mod:`.link` (a live link, stream and parameter requests), :mod:`.signing`
(MAVLink 2 signing), :mod:`.tlog` (tlog framing), :mod:`.loss` (decoding and counting lost packets),
:mod:`.dataflash` and :mod:`.ulog` (the autopilots' own logs). Their public names are importable from
here as well.
"""

from __future__ import annotations

from pathlib import Path

from ..dialect import mavlink, mavutil
from ..errors import InputError
from .link import (
    PARAMS_WANTED,
    STREAM_RATES_HZ,
    LinkSource,
    StreamRequests,
    open_link,
    request_params,
    request_streams,
)
from .loss import _SeqLoss, decode_stream, flush_loss, loss_counters
from .magic import checked_file
from .signing import (
    INVALID_SIGNATURE,
    NEW_STREAM_LAG,
    SIGNING_EPOCH_S,
    SIGNING_KEY_BYTES,
    SigningCounts,
    _check_key,
    _check_signature,
    _is_text,
    read_signing_key,
    setup_signing,
    signing_counts,
)
from .tlog import MARKER_V1, MARKER_V2, MAX_LOG_BYTES, TlogSource, _messages, _next_marker

__all__ = [
    "INVALID_SIGNATURE", "MARKER_V1", "MARKER_V2", "MAX_LOG_BYTES", "NEW_STREAM_LAG", "PARAMS_WANTED",
    "SIGNING_EPOCH_S", "SIGNING_KEY_BYTES", "STREAM_RATES_HZ", "LinkSource", "SigningCounts",
    "StreamRequests", "TlogSource", "_SeqLoss", "_check_key", "_check_signature", "_is_text", "_messages",
    "_next_marker", "decode_stream", "flush_loss", "loss_counters", "mavlink", "mavutil", "open_link",
    "open_log", "read_signing_key", "request_params", "request_streams", "setup_signing", "signing_counts",
]


# a tlog must have a MAVLink message (CRC checked, of a known id) in this many bytes from its start
SNIFF_BYTES = 1 << 20
LOG_KINDS = "a tlog, an ArduPilot DataFlash .bin or a PX4 .ulg"


def open_log(path: str | Path):
    """The right reader for a log, chosen by its content: ULog, DataFlash (.bin) or tlog; a DataFlash
    text log (lines ``FMT, 128, 89, …``), an empty file and a file with no MAVLink message in its first
    :data:`SNIFF_BYTES` (random bytes, a text file) are refused in one line, as is a path that is a
    directory or not a regular file."""
    p = checked_file(path, f"a log file ({LOG_KINDS})")
    from .dataflash import DataflashSource, looks_like_dataflash
    from .ulog import UlogSource, looks_like_ulog

    if looks_like_ulog(p):
        return UlogSource(p)
    if looks_like_dataflash(p):
        return DataflashSource(p)
    try:
        with p.open("rb") as fh:
            start = fh.read(SNIFF_BYTES)
    except OSError as exc:
        raise InputError(f"{p}: cannot read: {exc.strerror or exc}") from None
    if start.lstrip()[:16].startswith(b"FMT,"):
        raise InputError(f"{p}: a DataFlash text log (.log): not read by mavhealth; use the binary .bin "
                         "log the autopilot wrote")
    if not start:
        raise InputError(f"{p}: the file is empty (0 bytes): expected {LOG_KINDS}")
    source = TlogSource(p)
    if not _has_a_message(source, start):
        within = f"its first {len(start)} bytes" if len(start) == SNIFF_BYTES else f"its {len(start)} bytes"
        raise InputError(f"{p}: not a MAVLink log: no usable MAVLink message found in {within} "
                         f"(expected {LOG_KINDS})")
    return source


def _has_a_message(source: TlogSource, start: bytes) -> bool:
    """Whether the tlog framing finds a message of a known id (its CRC checked) in ``start``: random
    bytes have "packets" of unknown ids, which are not CRC checked (see :mod:`.fastdecode`)."""
    probe = TlogSource(source.path)  # its counts are thrown away
    for msg in probe._packets(start, probe._decoder(None)):
        if not msg.get_type().startswith(("UNKNOWN", "BAD_DATA")):
            return True
    return False
