"""The MCAP file the sink writes: the records ``mcap.writer.Writer`` writes, in the same order and with
the same indexes, but with messages packed straight into the chunk in progress.

Why not ``mcap.writer.Writer``: its ``add_message`` builds a ``Message`` object, updates statistics and
writes the record through a seek-back ``RecordBuilder`` — about 9 µs of CPU per message, more than
encoding our messages costs, for two or three messages per filter step. Here a message is one
``struct.pack`` of its 31-byte record header onto a ``bytearray`` and two appends to its channel's
message index (about 1 µs). Everything else (header, schemas, channels, chunks, message indexes,
metadata, attachments, the summary section with statistics, chunk / attachment / metadata indexes and
summary offsets, the footer and its CRC) is written with ``mcap.records``, so a file from here reads as
one from ``Writer``: indexed (``mcap.reader.make_reader``, Foxglove) and linearly (``mavhealth recover``).

Crash safety is the caller's (:mod:`~mavhealth.sinks.mcap._chunks`): a chunk reaches the stream, with
its message indexes, in one ``write`` when it is finished — at ``flush()``, or when it holds
``chunk_size`` bytes. Schemas and channels go into the chunk in progress, as ``Writer`` puts them, so a
file cut after any finished chunk still says what its messages are.
"""

from __future__ import annotations

import struct
import sys
import zlib
from array import array
from collections.abc import Callable, Sequence
from typing import BinaryIO, Final

import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

MAGIC = b"\x89MCAP0\r\n"
COMPRESSIONS = ("zstd", "lz4", "")  # "" is none, as MCAP spells it
ZSTD_LEVEL = 1  # on a 10-minute flight's chunks: 3.20 MB at 1.6 µs a step; level 3 3.27 MB at 2.0 µs,
# level -1 4.1 MB at 1.4 µs, lz4 6.7 MB at 1.0 µs (measured for issue 13)

_MESSAGE_HEAD: Final = struct.Struct("<BQHIQQ").pack  # opcode, record length, channel, sequence, log, publish
_MESSAGE_HEAD_LEN: Final = struct.calcsize("<BQHIQQ")
_MESSAGE_FIXED: Final = 2 + 4 + 8 + 8  # the record body before the data
_OP_MESSAGE: Final = int(Opcode.MESSAGE)  # a plain int: the enum's attribute lookup costs on the hot path
_CHUNK_HEAD = struct.Struct("<BQQQQI").pack  # opcode, length, start, end, uncompressed size, crc
_INDEX_HEAD = struct.Struct("<BQHI").pack  # opcode, length, channel, length of its entries
_U32 = struct.Struct("<I").pack
_U64 = struct.Struct("<Q").pack
_LITTLE = sys.byteorder == "little"


def _record(*records: McapRecord) -> bytes:
    builder = RecordBuilder()
    for r in records:
        r.write(builder)
    return builder.end()


class McapFile:
    """Writes one MCAP to ``stream`` (binary, written sequentially; never seeked, never closed here).

    The subset of ``mcap.writer.Writer``'s API the sink uses: :meth:`start`, :meth:`register_schema`,
    :meth:`register_channel`, :meth:`add_message`, :meth:`add_metadata`, :meth:`add_attachment`,
    :meth:`flush`, :meth:`finish`. Messages have sequence 0 and ``publish_time = log_time``.
    """

    def __init__(self, stream: BinaryIO, *, chunk_size: int, compression: str = "zstd",
                 zstd_level: int = ZSTD_LEVEL):
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression: expected one of {COMPRESSIONS}, got {compression!r}")
        self._stream = stream
        tell = getattr(stream, "tell", None)
        self._pos: int
        try:
            self._pos = tell() if tell is not None else 0
        except OSError:  # a pipe
            self._pos = 0
        self._chunk_size = chunk_size
        self._compression = compression
        self._compress: Callable[[bytes], bytes] | None
        if compression == "lz4":
            import lz4.frame  # only when asked: mcap's reader needs it for such files, the default does not

            self._compress = lz4.frame.compress
        elif compression == "zstd":
            self._compress = zstandard.ZstdCompressor(level=zstd_level).compress
        else:
            self._compress = None
        # the records of the chunk in progress, in pieces joined when it is finished (appending to a list
        # is a C call compiled; a bytearray's += a generic one), and their length
        self._chunk: list[bytes] = []
        self._chunk_len = 0
        self._index: dict[int, list[int]] = {}  # channel → [log time, offset in the chunk, …] of that chunk
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._message_counts: dict[int, int] = {}
        self._start_ns: int | None = None
        self._end_ns = 0

    @property
    def message_count(self) -> int:
        """Messages in the chunks finished so far (written to the stream; not those in progress)."""
        return sum(self._message_counts.values())

    # -- the data section --------------------------------------------------------------------------

    def start(self, profile: str = "", library: str = "") -> None:
        self._write(MAGIC + _record(Header(profile=profile, library=library)))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas.append(schema)
        self._add_record(_record(schema))
        return schema.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: dict[str, str] | None = None) -> int:
        channel = Channel(id=len(self._channels) + 1, topic=topic, message_encoding=message_encoding,
                          schema_id=schema_id, metadata=dict(metadata or {}))
        self._channels.append(channel)
        self._add_record(_record(channel))
        return channel.id

    def _add_record(self, record: bytes) -> None:
        self._chunk.append(record)
        self._chunk_len += len(record)

    def add_message(self, channel_id: int, log_time: int, data: bytes) -> None:
        """One message into the chunk in progress; the chunk is finished once it holds ``chunk_size``
        bytes."""
        index = self._index.get(channel_id)
        if index is None:
            index = self._index[channel_id] = []
        at = self._chunk_len
        index.append(log_time)
        index.append(at)
        n = len(data)
        chunk = self._chunk
        chunk.append(_MESSAGE_HEAD(_OP_MESSAGE, _MESSAGE_FIXED + n, channel_id, 0, log_time, log_time))
        chunk.append(data)
        at += _MESSAGE_HEAD_LEN + n
        self._chunk_len = at
        if at >= self._chunk_size:
            self._finish_chunk()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        record = _record(Metadata(name=name, metadata=data))
        self._metadata_indexes.append(MetadataIndex(offset=self._pos, length=len(record), name=name))
        self._write(record)

    def add_attachment(self, create_time: int, log_time: int, name: str, media_type: str,
                       data: bytes) -> None:
        record = _record(Attachment(create_time=create_time, log_time=log_time, name=name,
                                    media_type=media_type, data=data))
        self._attachment_indexes.append(AttachmentIndex(
            offset=self._pos, length=len(record), create_time=create_time, log_time=log_time,
            data_size=len(data), name=name, media_type=media_type))
        self._write(record)

    def flush(self) -> None:
        """Finishes the chunk in progress (if it holds a message) and flushes the stream."""
        self._finish_chunk()
        self._stream.flush()

    def _write(self, data: bytes) -> None:
        self._stream.write(data)
        self._pos += len(data)

    def _finish_chunk(self) -> None:
        """The chunk in progress and its message indexes to the stream, in one write; a chunk without
        messages waits (its schemas and channels go into the next one, as ``Writer`` does)."""
        if not self._index:
            return
        raw = b"".join(self._chunk)
        data = raw if self._compress is None else self._compress(raw)
        start: int | None = None
        end: int | None = None
        counts = self._message_counts
        for channel_id, index in self._index.items():
            times = index[::2]
            lo, hi = min(times), max(times)
            start = lo if start is None or lo < start else start
            end = hi if end is None or hi > end else end
            counts[channel_id] = counts.get(channel_id, 0) + len(times)
        assert start is not None and end is not None  # self._index holds a message
        compression = self._compression.encode()
        body_len = 8 + 8 + 8 + 4 + 4 + len(compression) + 8 + len(data)
        chunk_record = b"".join((_CHUNK_HEAD(Opcode.CHUNK, body_len, start, end, len(raw), zlib.crc32(raw)),
                                 _U32(len(compression)), compression, _U64(len(data)), data))
        chunk_offset = self._pos
        parts = [chunk_record]
        offsets = {}
        at = chunk_offset + len(chunk_record)
        for channel_id, index_list in self._index.items():
            packed = array("Q", index_list)
            if not _LITTLE:
                packed.byteswap()
            entries = packed.tobytes()
            offsets[channel_id] = at
            n = len(entries)
            record = _INDEX_HEAD(Opcode.MESSAGE_INDEX, 2 + 4 + n, channel_id, n) + entries
            parts.append(record)
            at += len(record)
        self._write(b"".join(parts))
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=start, message_end_time=end, chunk_start_offset=chunk_offset,
            chunk_length=len(chunk_record), message_index_offsets=offsets,
            message_index_length=at - chunk_offset - len(chunk_record), compression=self._compression,
            compressed_size=len(data), uncompressed_size=len(raw)))
        self._start_ns = start if self._start_ns is None else min(self._start_ns, start)
        self._end_ns = max(self._end_ns, end)
        self._chunk = []
        self._chunk_len = 0
        self._index = {}

    # -- the summary section -----------------------------------------------------------------------

    def finish(self) -> None:
        """The chunk in progress, the end of the data section, the summary section and the footer.
        The stream is flushed, not closed."""
        self._finish_chunk()
        self._write(_record(DataEnd(data_section_crc=0)))
        summary_start = self._pos
        groups: list[tuple[Opcode, Sequence[McapRecord]]] = [
            (Opcode.SCHEMA, self._schemas),
            (Opcode.CHANNEL, self._channels),
            (Opcode.STATISTICS, [Statistics(
                message_count=sum(self._message_counts.values()), schema_count=len(self._schemas),
                channel_count=len(self._channels), attachment_count=len(self._attachment_indexes),
                metadata_count=len(self._metadata_indexes), chunk_count=len(self._chunk_indexes),
                message_start_time=self._start_ns or 0, message_end_time=self._end_ns,
                channel_message_counts=dict(self._message_counts))]),
            (Opcode.CHUNK_INDEX, self._chunk_indexes),
            (Opcode.ATTACHMENT_INDEX, self._attachment_indexes),
            (Opcode.METADATA_INDEX, self._metadata_indexes),
        ]
        summary = bytearray()
        offsets = []
        for opcode, records in groups:
            data = _record(*records)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + len(summary),
                                         group_length=len(data)))
            summary += data
        summary_offset_start = summary_start + len(summary)
        summary += _record(*offsets)
        # the footer's CRC covers the summary section and the footer up to the CRC itself
        footer_head = struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, summary_offset_start)
        crc = zlib.crc32(footer_head, zlib.crc32(summary))
        footer = _record(Footer(summary_start=summary_start, summary_offset_start=summary_offset_start,
                                summary_crc=crc))
        self._write(bytes(summary) + footer + MAGIC)
        self._stream.flush()
