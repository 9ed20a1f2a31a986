"""pymavlink's ``DFReader`` on a DataFlash log: opening it (its indexer's complaints kept off stderr),
checking its offset index and rebuilding it where corrupt data broke it, and reading the messages of
given types without losing what was read when pymavlink raises.
"""

from __future__ import annotations

import contextlib
import heapq
import io
import logging
import os
import struct
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

from ...dialect import DFReader
from ...errors import InputError

log = logging.getLogger("mavhealth.ingest.dataflash")  # one logger for the package, as before its split

TAIL_BYTES = 528  # garbage shorter than this at the end of a log is normal (DFReader's convention)


class _TolerantReader(DFReader.DFReader_binary):
    """DFReader_binary whose indexing may fail on a corrupt FMT (``Exception: Unsupported format char``
    raised from its constructor, which would refuse the whole file): the index is then left empty, and
    :func:`_repair_index` builds it."""

    def init_arrays_fast(self, progress_callback=None):
        try:
            super().init_arrays_fast(progress_callback)
        except Exception as exc:  # noqa: BLE001 - whatever pymavlink raises on a corrupt definition
            self._empty_index(exc)

    def init_arrays(self, progress_callback=None):
        try:
            super().init_arrays(progress_callback)
        except Exception as exc:  # noqa: BLE001
            self._empty_index(exc)

    def _empty_index(self, exc: Exception) -> None:
        log.debug("pymavlink's index failed (%s: %s): rebuilt by mavhealth", type(exc).__name__, exc)
        self.formats = {0x80: self.formats[0x80]}
        self.offsets = [[] for _ in range(256)]
        self.counts = [0] * 256
        self._count = 0
        self.name_to_id, self.id_to_name = {"FMT": 0x80}, {0x80: "FMT"}
        self.offset = 0


def _open(path: Path):
    """DFReader_binary on ``path``, its indexer's per-byte complaints about corrupt data kept off stderr."""
    try:
        with _quiet_stderr():
            return _TolerantReader(str(path), zero_time_base=True)
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except Exception as exc:  # pymavlink raises whatever its parsing hits on a broken file
        raise InputError(f"{path}: cannot read as a DataFlash log: {type(exc).__name__}: {exc}") from None


@contextlib.contextmanager
def _quiet_stderr():
    """Send file descriptor 2 (where pymavlink's C indexer ``fprintf``s one line per corrupt byte) and
    Python's ``sys.stderr`` to a temporary file for the duration; its first lines go to the debug log."""
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError, AttributeError):  # no fd 2 (a daemon), or a stderr without flush
        yield
        return
    with tempfile.TemporaryFile() as sink:
        os.dup2(sink.fileno(), 2)
        py = io.StringIO()
        try:
            with contextlib.redirect_stderr(py), contextlib.redirect_stdout(py):
                yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            sink.seek(0)
            lines = sink.read(4096).decode("ascii", "replace").splitlines() + py.getvalue().splitlines()
            for line in lines[:3]:
                log.debug("pymavlink: %s", line)


def _index_gaps(reader) -> tuple[int, int, int]:
    """(bytes, regions) between the messages of DFReader's offset index, and the end of its last message."""
    lengths = {t: reader.formats[t].len for t in range(256) if reader.counts[t] and t in reader.formats}
    regions = skipped = end = 0
    for ofs, t in heapq.merge(*(_tagged(reader.offsets[t], t) for t in lengths)):
        if ofs > end:
            regions += 1
            skipped += ofs - end
        end = max(end, ofs + lengths[t])
    return skipped, regions, end


def _tagged(offsets: list[int], mtype: int):
    for ofs in offsets:
        yield ofs, mtype


def _repair_index(reader, path: Path) -> int:
    """Check DFReader's offset index and rebuild it where it is wrong; returns the corrupt regions.

    DFReader's indexers (the C one and the Python one alike) *stop* at the first ``A3 95`` followed by a
    type byte no FMT defined — one flipped byte can end the index there, and everything after it is
    silently not read — and a corrupt FMT message for a type already defined replaces its format, so
    that every later message of that type is parsed with the wrong layout. Where the index skipped
    bytes, ends before the file or has more FMT messages than types, it is rebuilt here
    (:func:`_index`): unknown types are skipped like any corrupt byte and the first definition of a
    type is kept."""
    skipped, regions, end = _index_gaps(reader)
    n_types = len({f.type for f in reader.formats.values()})
    cut = reader.data_len - end >= TAIL_BYTES
    if not skipped and not cut and reader.counts[0x80] <= n_types:
        return 0
    skipped, regions, bad_fmt = _index(reader)
    if skipped or bad_fmt:
        log.warning("%s: skipped %d bytes of corrupt data in %d places%s", path.name, skipped, regions,
                    f", and {bad_fmt} corrupt FMT messages" if bad_fmt else "")
    return regions + bad_fmt


def _index(reader) -> tuple[int, int, int]:
    """Rebuild DFReader's offset index (``offsets``, ``counts``, ``formats``, ``name_to_id``) by a scan
    of the whole file that skips what is not a message; returns (bytes skipped, regions, bad FMTs)."""
    data, n = reader.data_map, reader.data_len
    fmt_fmt = reader.formats[0x80]
    old = {t: f for t, f in reader.formats.items()}
    formats = {0x80: fmt_fmt}
    offsets: list[list[int]] = [[] for _ in range(256)]
    skipped = regions = bad_fmt = 0
    ofs = 0
    while ofs + 3 <= n:
        t = data[ofs + 2]
        if data[ofs] == 0xA3 and data[ofs + 1] == 0x95 and t in formats:
            length = formats[t].len
            if ofs + length > n:
                break  # a partial last message
            ok = True
            if t == 0x80:
                f = _fmt_of(data[ofs + 3:ofs + length], fmt_fmt)
                if f is None:
                    ok = False
                elif f.type in formats:
                    if not _same_format(formats[f.type], f):
                        bad_fmt += 1  # a second, different definition: corrupt; the first is kept
                else:
                    prev = old.get(f.type)
                    formats[f.type] = prev if prev is not None and _same_format(prev, f) else f
            if ok:
                offsets[t].append(ofs)
                ofs += length
                continue
        nxt = data.find(b"\xa3\x95", ofs + 1)
        nxt = n if nxt < 0 else nxt
        if nxt < n or n - ofs >= TAIL_BYTES:
            regions += 1
            skipped += nxt - ofs
        ofs = nxt
    reader.formats = formats
    reader.offsets = offsets
    reader.counts = [len(o) for o in offsets]
    reader._count = sum(reader.counts)
    reader.name_to_id = {f.name: t for t, f in formats.items()}
    reader.id_to_name = {t: f.name for t, f in formats.items()}
    reader.unpackers = {}  # built from the formats DFReader had
    return skipped, regions, bad_fmt


def _fmt_of(body, fmt_fmt):
    """The DFFormat a FMT message body defines, or None if it is not a plausible definition."""
    try:
        ftype, flen, name, fmt, cols = struct.unpack(fmt_fmt.msg_struct, body)
        name, fmt, cols = (DFReader.null_term(v) for v in (name, fmt, cols))
        if not (name.isascii() and name.isalnum() and fmt and cols.isascii()
                and all(c in DFReader.FORMAT_TO_STRUCT for c in fmt)
                and len(cols.split(",")) == len(fmt)
                and 3 + struct.calcsize("<" + "".join(DFReader.FORMAT_TO_STRUCT[c][0] for c in fmt)) == flen):
            return None
        with _quiet_stderr():
            return DFReader.DFFormat(ftype, name, flen, fmt, cols)
    except Exception:  # noqa: BLE001 - whatever pymavlink raises on a garbage definition
        return None


def _same_format(a, b) -> bool:
    return (a.name, a.len, a.format, list(a.columns)) == (b.name, b.len, b.format, list(b.columns))


def _present(reader) -> set[str]:
    return {name for name, t in reader.name_to_id.items() if reader.counts[t] > 0}


def _columns(reader, name: str) -> list[str]:
    t = reader.name_to_id.get(name)
    return list(reader.formats[t].columns) if t in reader.formats else []


def _scale_of(reader, name: str | None, column: str, centi_chars: str) -> float:
    """0.01 where ``column`` of ``name`` is a raw integer in hundredths (no multiplier in the format):
    ATT angles in centidegrees, the int16 centivolts of 3.x CURR; else 1."""
    t = reader.name_to_id.get(name) if name else None
    f = reader.formats.get(t) if t is not None else None
    if f is None or column not in f.colhash:
        return 1.0
    i = f.colhash[column]
    return 0.01 if f.format[i] in centi_chars and f.msg_mults[i] is None else 1.0


def read_messages(path: str | Path, types: list[str]) -> Iterator:
    """The DataFlash messages of ``types`` in the log at ``path``, in order, through the tolerant reader
    (corrupt regions passed over) — for a reader that needs what the records leave out
    (:mod:`mavhealth.fleet.logmeta`). The file is closed when the iteration ends or is dropped."""
    reader = _open(Path(path))
    try:
        yield from _matching(reader, list(types), [])
    finally:
        reader.close()


def _matching(reader, types: list[str], stopped: list[str]):
    """The messages of ``types`` in file order. Should pymavlink raise on damaged data, what was read
    is kept, a one-line reason is appended to ``stopped`` and the messages end there."""
    while True:
        try:
            m = reader.recv_match(type=types, strict=True)
        except Exception as exc:  # noqa: BLE001 - pymavlink raises whatever its parsing hits
            stopped.append(f"reading stopped at byte {reader.offset} of {reader.data_len}: pymavlink "
                           f"{type(exc).__name__}: {exc}")
            return
        if m is None:
            return
        yield m
