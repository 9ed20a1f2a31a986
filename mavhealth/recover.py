"""``mavhealth recover FILE.mcap``: an indexed MCAP rebuilt from what a killed run left on the disk.

A run killed hard (SIGKILL, power loss) leaves an MCAP without its summary section and footer; mcap's
indexed reader (``make_reader(...).iter_messages()``) then reads nothing. The records that reached the
disk are read linearly (mcap's :class:`~mcap.stream_reader.StreamReader`, chunk CRCs checked) up to
the first damage — usually the chunk the kill cut short — and written again, indexed and finished,
to a new file (default ``FILE.recovered.mcap``, written beside it under a temporary name and renamed
when finished: :func:`~mavhealth.sinks.atomic.atomic_output`). The input is only read, never changed.

Every schema, channel, message, metadata record and attachment read is kept (ids renumbered in order
of first sight). The new file gets metadata ``mavhealth.recovered`` (``from``, ``messages``,
``stopped``: why reading ended, empty if at the footer). When the run's summary JSON (the one its
periodic write keeps beside the MCAP, ``"complete": false`` until the run's end) is missing or
unreadable, a summary is rebuilt from the recovered ``/mavhealth/loe`` and ``/mavhealth/alert``
messages (:class:`~mavhealth.sinks.summary.SummaryBuilder`; ``"complete": false``,
``"recovered_from"`` the input, ``input.stopped`` saying the run ended early), written there and
stored in the new file as the run would have (metadata ``mavhealth.summary``, attachment
``summary.json``).
"""

from __future__ import annotations

import json
import logging
import math
import os
import re
import struct
from dataclasses import dataclass, field
from pathlib import Path

import zstandard
from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from .errors import InputError, OutputError
from .events import GATE_STATES, Alert, Estimate, InputStats
from .ids import MAX_MOTORS
from .sinks.atomic import atomic_output
from .sinks.mcap.schemas import ALERT_TOPIC, INPUT_TOPIC_PREFIXES, LOE_TOPIC
from .sinks.summary import SummaryBuilder, empty_result, write_summary

log = logging.getLogger(__name__)

RECORD_SIZE_LIMIT = 256 * 2**20  # a damaged length field must not make us allocate more than this
_LEVELS = {2: "ok", 3: "warning", 4: "critical"}  # foxglove.Log level -> ours (the sink's map, reversed)
_MOTOR_RE = re.compile(r"mavhealth/motor(\d+)")
# what a damaged or cut file raises while being read linearly
_DAMAGE = (McapError, EOFError, ValueError, KeyError, struct.error, zstandard.ZstdError, UnicodeDecodeError)


@dataclass
class Recovered:
    """What :func:`recover` did: the new file, how many messages it holds and their log-time span (ns),
    why reading stopped ("" at the footer), the summary path and whether it was rebuilt here."""

    output: Path
    messages: int = 0
    start_ns: int | None = None
    end_ns: int | None = None
    stopped: str = ""
    summary_path: Path | None = None
    summary_rebuilt: bool = False
    topics: dict[str, int] = field(default_factory=dict)


def default_output(path: Path) -> Path:
    return path.with_name(path.stem + ".recovered.mcap")


def recover(path: str | os.PathLike, output: str | os.PathLike | None = None,
            summary_path: str | os.PathLike | None = None) -> Recovered:
    """Rebuilds ``path`` into ``output`` (default ``<stem>.recovered.mcap``) and makes sure a summary
    exists at ``summary_path`` (default ``<stem>.summary.json``, the run's own default); see the
    module doc. Raises :class:`~mavhealth.errors.InputError` if ``path`` cannot be read or is not an
    MCAP at all, :class:`~mavhealth.errors.OutputError` naming the output that cannot be written."""
    src = Path(os.fspath(path))
    out = Path(os.fspath(output)) if output is not None else default_output(src)
    summary_at = (Path(os.fspath(summary_path)) if summary_path is not None
                  else src.with_suffix(".summary.json"))
    if out.resolve() == src.resolve():
        raise OutputError(out, "the recovered file must not replace its input")
    try:
        fh = open(src, "rb")
    except OSError as exc:
        raise InputError(f"{src}: cannot read: {exc.strerror or exc}") from None
    result = Recovered(out, summary_path=summary_at)
    # as before the helper: not fsync'd (a recovery can be run again), errors as the OSError says them,
    # the temporary file named by the pid alone
    with fh, atomic_output(out, durable=False, step_errors=False, unique_tmp=False) as stream:
        copier = _Copier(Writer(stream, compression=CompressionType.ZSTD), result)
        copier.copy(StreamReader(fh, validate_crcs=True, record_size_limit=RECORD_SIZE_LIMIT), src)
        summary = _read_summary(summary_at)
        if summary is None:
            summary = copier.rebuilt_summary(src)
            write_summary(summary_at, summary)
            result.summary_rebuilt = True
            copier.add_summary(summary)
        copier.finish(src)
    return result


def _read_summary(path: Path) -> dict | None:
    """The summary JSON at ``path`` if it is one (a dict), else None."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        return None
    return data if isinstance(data, dict) else None


class _Copier:
    """Copies records into ``writer``, keeps what the rebuilt summary needs."""

    def __init__(self, writer: Writer, result: Recovered):
        self.writer = writer
        self.result = result
        self.schemas: dict[int, int] = {}
        self.channels: dict[int, tuple[int, str]] = {}  # old id -> (new id, topic)
        self.meta: dict[str, dict[str, str]] = {}
        self.loe: list[tuple[int, dict]] = []
        self.alerts: list[tuple[int, dict]] = []
        self.mavlink_messages = 0
        self.has_summary = False
        self.last_ns = 0

    def copy(self, reader: StreamReader, src: Path) -> None:
        self.writer.start(profile="", library="mavhealth recover")
        records = reader.records
        try:
            for record in records:
                self._one(record)
        except _DAMAGE as exc:
            self.result.stopped = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
            log.info("%s: reading stopped at the damage: %s", src, self.result.stopped)
        except OSError as exc:
            raise InputError(f"{src}: cannot read: {exc.strerror or exc}") from None
        if not self.result.stopped and not isinstance(getattr(reader, "_footer", None), Footer):
            self.result.stopped = "the file ends without a footer"
        if self.result.messages == 0 and not self.channels and not self.meta:
            raise InputError(f"{src}: nothing readable: not an MCAP file, or damaged from its start "
                             f"({self.result.stopped})")

    def _one(self, record) -> None:
        w = self.writer
        if isinstance(record, Schema):
            if record.id not in self.schemas:
                self.schemas[record.id] = w.register_schema(record.name, record.encoding, record.data)
        elif isinstance(record, Channel):
            if record.id not in self.channels:
                schema_id = self.schemas.get(record.schema_id, 0)
                new = w.register_channel(record.topic, record.message_encoding, schema_id, record.metadata)
                self.channels[record.id] = (new, record.topic)
        elif isinstance(record, Message):
            channel = self.channels.get(record.channel_id)
            if channel is None:  # its channel was in the damaged part: cannot be read back
                return
            new_id, topic = channel
            w.add_message(new_id, record.log_time, record.data, record.publish_time, record.sequence)
            r = self.result
            r.messages += 1
            r.topics[topic] = r.topics.get(topic, 0) + 1
            r.start_ns = record.log_time if r.start_ns is None else min(r.start_ns, record.log_time)
            r.end_ns = record.log_time if r.end_ns is None else max(r.end_ns, record.log_time)
            self.last_ns = max(self.last_ns, record.log_time)
            if topic == LOE_TOPIC:
                self.loe.append((record.log_time, _json(record.data)))
            elif topic == ALERT_TOPIC:
                self.alerts.append((record.log_time, _json(record.data)))
            elif topic.startswith(tuple(INPUT_TOPIC_PREFIXES.values())):
                self.mavlink_messages += 1
        elif isinstance(record, Metadata):
            self.meta[record.name] = dict(record.metadata)
            self.has_summary |= record.name == "mavhealth.summary"
            w.add_metadata(record.name, dict(record.metadata))
        elif isinstance(record, Attachment):
            w.add_attachment(record.create_time, record.log_time, record.name, record.media_type, record.data)

    def rebuilt_summary(self, src: Path) -> dict:
        """A summary from the recovered estimates and alerts (see the module doc)."""
        info = self.meta.get("mavhealth", {})
        n = _n_motors(info, self.loe)
        stopped = "the run ended without finishing its outputs (killed); recovered from its MCAP"
        stats = InputStats(messages=self.mavlink_messages, stopped=stopped)
        if n is None:
            summary = empty_result(str(info.get("source", "")), str(info.get("filter", "")), stats)
        else:
            builder = SummaryBuilder(str(info.get("source", "")), str(info.get("vehicle", "")),
                                     str(info.get("filter", "")), n)
            events = [(ns, 0, d) for ns, d in self.loe] + [(ns, 1, d) for ns, d in self.alerts]
            for ns, kind, d in sorted(events, key=lambda x: (x[0], x[1])):
                ev = _estimate(ns, d, n) if kind == 0 else _alert(ns, d, n)
                if ev is None:
                    continue
                (builder.estimate if kind == 0 else builder.alert)(ev)
            summary = builder.result(stats)
        summary["notes"] = [f"rebuilt by 'mavhealth recover' from {src}: the run's own summary was missing"]
        summary["output_errors"] = []
        summary["interrupted"] = None
        summary["complete"] = False
        summary["recovered_from"] = str(src)
        return summary

    def add_summary(self, summary: dict) -> None:
        if self.has_summary:
            return
        self.writer.add_metadata("mavhealth.summary",
                                 {k: json.dumps(v, separators=(",", ":")) for k, v in summary.items()})
        self.writer.add_attachment(create_time=0, log_time=self.last_ns, name="summary.json",
                                   media_type="application/json",
                                   data=json.dumps(summary, indent=2).encode())

    def finish(self, src: Path) -> None:
        r = self.result
        self.writer.add_metadata("mavhealth.recovered", {"from": str(src), "messages": str(r.messages),
                                                         "stopped": r.stopped})
        self.writer.finish()


def _json(data: bytes) -> dict:
    try:
        d = json.loads(data)
    except (UnicodeDecodeError, ValueError):
        return {}
    return d if isinstance(d, dict) else {}


def _n_motors(info: dict, loe: list) -> int | None:
    try:
        n = int(info.get("n_motors", ""))
    except ValueError:
        n = None
    if n is None and loe:
        n = sum(1 for k in loe[0][1] if re.fullmatch(r"loe\d+_judged", k))
    return n if n is not None and 1 <= n <= MAX_MOTORS else None


def _num(d: dict, key: str) -> float:
    v = d.get(key)
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else math.nan


def _estimate(ns: int, d: dict, n: int) -> Estimate | None:
    gate = d.get("gate")
    if gate not in GATE_STATES:
        return None
    reasons = []
    for i in range(1, n + 1):
        reason = d.get(f"loe{i}_not_judged")
        reasons.append(reason if isinstance(reason, str) else "")
    return Estimate(ns / 1e9, tuple(_num(d, f"loe{i}") for i in range(1, n + 1)),
                    tuple(_num(d, f"loe{i}_std") for i in range(1, n + 1)), _num(d, "adapt"), gate,
                    (0.0,) * 12, nis=_num(d, "nis"), degraded=bool(d.get("degraded")),
                    basis=d.get("basis") if d.get("basis") in ("fast", "steady") else "fast",
                    not_judged=tuple(reasons) if any(reasons) else ())


def _alert(ns: int, d: dict, n: int) -> Alert | None:
    m = _MOTOR_RE.fullmatch(str(d.get("name", "")))
    level = _LEVELS.get(d.get("level"))
    if m is None or level is None or not 1 <= int(m.group(1)) <= n:
        return None
    return Alert(ns / 1e9, int(m.group(1)), level, math.nan, str(d.get("message", "")))
