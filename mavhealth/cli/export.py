"""``mavhealth export RUN.mcap (--csv | --jsonl)``: the time series of a run's MCAP as tables, the way
``mavlogdump.py --format csv`` gives a tlog's; and :class:`McapScan`, the reader that ``export`` and
``plot`` share.

The MCAP is read linearly, record by record (mcap's :class:`~mcap.stream_reader.StreamReader`, chunk
CRCs checked, record sizes bounded), not through its index: a file a killed run left without its summary
section or footer reads the same up to where it ends, and a damaged one up to the damage. Where reading
stopped early, :attr:`McapScan.stopped` says why and where (byte offset, the last message's time), and
``export`` writes what came before, says so in one line on stderr and exits 2.

**One CSV per topic** (``<stem>.mavhealth_loe.csv``, ``<stem>.mavhealth_state.csv``,
``<stem>.mavhealth_alert.csv`` beside the MCAP), not one CSV of every topic: ``pandas.read_csv`` then
gives each topic as the table it is — its columns, its dtypes (booleans stay ``bool`` and integers
``int64``, where a shared table would hold every other topic's empty cells in them, turning them into
``object`` and ``float``) — and ``df.plot(x="timestamp", y=["loe1", "loe2"])`` works as it comes. The
columns: ``timestamp`` (seconds of vehicle boot time: the message's log time; the message's own
``timestamp`` {sec, nsec} is the same instant and is not repeated), then the message's fields in its
schema's order, flattened: a nested object's fields as ``name.field``, an array's items as ``name.0``,
``name.1`` …. A field a message leaves out (a motor not judged, a number that was not finite) is an
empty cell, which pandas reads as NaN. ``-o FILE`` with one topic names that file; with several, FILE
less its ``.csv`` is the stem of the per-topic files; ``-o -`` writes one topic to stdout.

**JSONL**: one object per message, in file order: ``topic``, ``timestamp`` (seconds, as in the CSV)
and the message's fields as they are in the MCAP (not flattened; its own ``timestamp`` replaced).
Default ``<stem>.jsonl`` beside the MCAP; ``-o -`` stdout (``pandas.read_json(path, lines=True)``).

Topics: the run's own ``/mavhealth/*`` by default; ``--topic`` (repeatable, shell-style wildcards:
``'/mavlink/*'``) picks others, such as the input messages a run recorded with ``--record used``.
"""

from __future__ import annotations

import contextlib
import csv
import fnmatch
import io
import json
import math
import struct
import sys
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import InputError, UsageError

MCAP_MAGIC = b"\x89MCAP0\r\n"
HEALTH_PREFIX = "/mavhealth/"
RECORD_SIZE_LIMIT = 256 * 2**20  # a damaged length field must not make us allocate more than this


@dataclass
class ChannelInfo:
    """A channel of the file: its topic, message encoding, schema name and (JSON schema) property order."""

    topic: str
    encoding: str
    schema_name: str = ""
    properties: tuple[str, ...] = ()
    schema: dict | None = None


@dataclass(frozen=True, slots=True)
class Message:
    """One decoded message: its topic, log time (ns of vehicle boot time) and fields (the JSON object)."""

    topic: str
    log_time_ns: int
    data: dict

    @property
    def t_s(self) -> float:
        return self.log_time_ns / 1e9


@dataclass
class McapScan:
    """A run's MCAP, read linearly (see the module doc). Iterate :meth:`messages` (once per pass); after
    a pass, ``channels`` (id → :class:`ChannelInfo`), ``metadata`` (name → dict), ``counts`` (messages
    per topic, of every topic, decoded or not), ``undecoded`` (messages that are not JSON objects, by
    topic) and ``stopped`` ("" when the file was read to its footer) describe what was read."""

    path: Path
    channels: dict[int, ChannelInfo] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)
    undecoded: dict[str, int] = field(default_factory=dict)
    stopped: str = ""
    last_ns: int | None = None

    def __post_init__(self) -> None:
        self.path = check_mcap(self.path)

    @property
    def topics(self) -> list[str]:
        """Every topic of the file, in channel order."""
        return list(dict.fromkeys(c.topic for c in self.channels.values()))

    def summary(self) -> dict | None:
        """The run's summary stored in the file (metadata ``mavhealth.summary``, values JSON), if any."""
        meta = self.metadata.get("mavhealth.summary")
        if not meta:
            return None
        out = {}
        for key, value in meta.items():
            try:
                out[key] = json.loads(value)
            except ValueError:
                out[key] = value
        return out

    def messages(self, wanted=None) -> Iterator[Message]:
        """Every JSON message of the file in file order (the sink never reorders: time order per
        channel), of the topics ``wanted(topic)`` accepts (None: all). Sets ``stopped`` where the file
        ends early or is damaged; an unreadable file raises :class:`~mavhealth.errors.InputError`."""
        import zstandard
        from mcap.exceptions import McapError
        from mcap.records import Channel, Footer, Metadata, Schema
        from mcap.records import Message as McapMessage
        from mcap.stream_reader import StreamReader

        damage = (McapError, EOFError, ValueError, KeyError, struct.error, zstandard.ZstdError,
                  UnicodeDecodeError)
        self.channels, self.metadata, self.counts, self.undecoded = {}, {}, {}, {}
        self.stopped, self.last_ns = "", None
        schemas: dict[int, tuple[str, dict | None]] = {}
        take: dict[int, bool] = {}
        try:
            fh = open(self.path, "rb")
        except OSError as exc:
            raise InputError(f"{self.path}: cannot read: {exc.strerror or exc}") from None
        with fh:
            reader = StreamReader(fh, validate_crcs=True, record_size_limit=RECORD_SIZE_LIMIT)
            try:
                for record in reader.records:
                    if isinstance(record, McapMessage):
                        channel = self.channels.get(record.channel_id)
                        if channel is None:  # its channel was in a damaged part
                            continue
                        topic = channel.topic
                        self.counts[topic] = self.counts.get(topic, 0) + 1
                        self.last_ns = record.log_time
                        if not take.get(record.channel_id):
                            continue
                        data = _decode(record.data) if channel.encoding == "json" else None
                        if data is None:
                            self.undecoded[topic] = self.undecoded.get(topic, 0) + 1
                            continue
                        yield Message(topic, record.log_time, data)
                    elif isinstance(record, Schema):
                        schemas[record.id] = (record.name, _decode(record.data)
                                              if record.encoding == "jsonschema" else None)
                    elif isinstance(record, Channel):
                        if record.id in self.channels:
                            continue
                        name, schema = schemas.get(record.schema_id, ("", None))
                        props = schema.get("properties") if isinstance(schema, dict) else None
                        self.channels[record.id] = ChannelInfo(
                            record.topic, record.message_encoding, name,
                            tuple(props) if isinstance(props, dict) else (), schema)
                        take[record.id] = wanted is None or bool(wanted(record.topic))
                    elif isinstance(record, Metadata):
                        self.metadata[record.name] = dict(record.metadata)
            except damage as exc:
                self.stopped = self._where(fh.tell(), exc)
            except OSError as exc:
                raise InputError(f"{self.path}: cannot read: {exc.strerror or exc}") from None
            if not self.stopped and not isinstance(getattr(reader, "_footer", None), Footer):
                self.stopped = "the file ends without its footer (a run killed before it finished)"
        if not self.channels and not self.metadata:
            raise InputError(f"{self.path}: nothing readable: damaged from its start ({self.stopped})")


    def _where(self, offset: int, exc: Exception) -> str:
        """Where and why reading stopped, in words."""
        from mcap.exceptions import EndOfFile

        at = "" if self.last_ns is None else f", after the message at t = {self.last_ns / 1e9:.3f} s"
        size = self.path.stat().st_size
        if isinstance(exc, EndOfFile) or (isinstance(exc, EOFError) and offset >= size):
            return f"the file is cut short: it ends at byte {size} inside a record{at}"
        why = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
        return f"reading stopped at byte {offset} of {size}{at}: {why}"


def read_head(path: str | Path, what: str) -> tuple[Path, bytes]:
    """``(path, its first bytes)`` — as many as the MCAP magic — of a readable file, else the
    :class:`~mavhealth.errors.InputError` saying it is a directory (not ``what``), missing or unreadable."""
    p = Path(path)
    if p.is_dir():
        raise InputError(f"{p}: is a directory, not {what}")
    if not p.is_file():
        raise InputError(f"{p}: no such file")
    try:
        with open(p, "rb") as fh:
            return p, fh.read(len(MCAP_MAGIC))
    except OSError as exc:
        raise InputError(f"{p}: cannot read: {exc.strerror or exc}") from None


def check_mcap(path: str | Path) -> Path:
    """``path`` as a Path if it is a readable file that starts like an MCAP, else the
    :class:`~mavhealth.errors.InputError` that says which of those it is not."""
    p, head = read_head(path, "an MCAP file")
    if head != MCAP_MAGIC:
        raise InputError(f"{p}: not an MCAP file (it does not start with the MCAP magic bytes)")
    return p


def _decode(data: bytes) -> dict | None:
    try:
        value = json.loads(data)
    except (UnicodeDecodeError, ValueError):
        return None
    return value if isinstance(value, dict) else None


def flatten(data: dict, prefix: str = "") -> dict:
    """A message's fields as flat columns: nested objects ``a.b``, array items ``a.0`` (top-level
    ``timestamp`` left out: the row's time is the log time)."""
    out: dict = {}
    for key, value in data.items():
        if not prefix and key == "timestamp":
            continue
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten(value, name + "."))
        elif isinstance(value, list):
            for i, item in enumerate(value):
                if isinstance(item, dict):
                    out.update(flatten(item, f"{name}.{i}."))
                else:
                    out[f"{name}.{i}"] = item
        else:
            out[name] = value
    return out


def topic_filter(patterns: Iterable[str] | None):
    """A predicate on topics: the ``/mavhealth/*`` ones without patterns, else those matching one."""
    pats = list(patterns or [])
    if not pats:
        return lambda topic: topic.startswith(HEALTH_PREFIX)
    return lambda topic: any(fnmatch.fnmatchcase(topic, p) for p in pats)


def topic_file_part(topic: str) -> str:
    """``/mavhealth/loe`` → ``mavhealth_loe``: a topic as part of a file name."""
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in topic.strip("/")) or "topic"


def run_stem(path: Path) -> Path:
    """A run's outputs' path less their suffix: ``logs/x.mcap``, ``logs/x.summary.json`` → ``logs/x``."""
    name = path.name
    for suffix in (".summary.json", ".mcap", ".json"):
        if name.endswith(suffix) and len(name) > len(suffix):
            return path.with_name(name[: -len(suffix)])
    return path.with_suffix("")


def _cell(value) -> object:
    if value is None:
        return ""
    if isinstance(value, float) and not math.isfinite(value):
        return ""
    return value


@dataclass
class Exported:
    """What :func:`export_csv` / :func:`export_jsonl` wrote: rows per output (a path or ``-``), and
    why reading stopped early ("" if it did not)."""

    rows: dict[str, int] = field(default_factory=dict)
    stopped: str = ""


def _no_topics(scan: McapScan, patterns) -> InputError:
    have = ", ".join(scan.topics) or "none"
    if patterns:
        return InputError(f"{scan.path}: no topic matches {' '.join(patterns)} (its topics: {have})")
    return InputError(f"{scan.path}: no mavhealth health topics ({HEALTH_PREFIX}*) in it (its topics: "
                      f"{have}); --topic picks others")


def csv_columns(scan: McapScan, wanted) -> dict[str, list[str]]:
    """One pass: the columns of each wanted topic that has messages (schema order first, then any other
    field in order of first sight), in channel order."""
    seen: dict[str, dict[str, None]] = {}
    for m in scan.messages(wanted):
        cols = seen.get(m.topic)
        if cols is None:
            cols = seen[m.topic] = {}
        for k in flatten(m.data):
            if k not in cols:
                cols[k] = None
    order = {}
    for ch in scan.channels.values():
        if ch.topic not in seen or ch.topic in order:
            continue
        cols = seen[ch.topic]
        first = []
        for prop in ch.properties:
            if prop == "timestamp":
                continue
            first += [c for c in cols if c == prop or c.startswith(prop + ".")]
        rest = [c for c in cols if c not in set(first)]
        order[ch.topic] = ["timestamp", *dict.fromkeys(first), *rest]
    return order


def export_csv(path: str | Path, output: str | None = None, patterns: list[str] | None = None,
               stdout=None) -> Exported:
    """The wanted topics of the MCAP at ``path`` as CSV (see the module doc); ``output`` a file, a stem
    (several topics), ``-`` (stdout: one topic) or None (beside the MCAP). Raises
    :class:`~mavhealth.errors.InputError` when nothing matches, :class:`~mavhealth.errors.UsageError`
    for ``-`` with several topics."""
    from ..sinks.atomic import atomic_output

    scan = McapScan(Path(path))
    wanted = topic_filter(patterns)
    columns = csv_columns(scan, wanted)
    if not columns:
        raise _no_topics(scan, patterns)
    topics = list(columns)
    if output == "-" and len(topics) > 1:
        raise UsageError(f"--csv to stdout writes one topic; {scan.path} has {len(topics)} to export "
                         f"({', '.join(topics)}): pick one with --topic, or write files with -o")
    targets: dict[str, str | Path] = {}
    if output == "-":
        targets[topics[0]] = "-"
    elif output is not None and len(topics) == 1:
        targets[topics[0]] = Path(output)
    else:
        given = None if output is None else Path(output[:-4] if output.endswith(".csv") else output)
        stem = run_stem(scan.path) if given is None else given
        for t in topics:
            targets[t] = stem.with_name(f"{stem.name}.{topic_file_part(t)}.csv")
    result = Exported()
    with contextlib.ExitStack() as stack:  # every file at once: one pass over the MCAP, not one per topic
        writers: dict[str, tuple] = {}
        for topic, target in targets.items():
            if target == "-":
                out = stdout or sys.stdout
            else:
                fb = stack.enter_context(atomic_output(target, durable=False))
                out = io.TextIOWrapper(fb, encoding="utf-8", errors="backslashreplace", newline="")
                stack.callback(out.detach)  # the file is atomic_output's to close (renamed when whole)
                stack.callback(out.flush)
            w = csv.writer(out, lineterminator="\n")
            w.writerow(columns[topic])
            writers[topic] = (w, columns[topic][1:])
            result.rows[str(target)] = 0
        names = {topic: str(target) for topic, target in targets.items()}
        for m in scan.messages(lambda t: t in writers):
            w, cols = writers[m.topic]
            flat = flatten(m.data)
            w.writerow([repr(m.t_s), *(_cell(flat.get(c)) for c in cols)])
            result.rows[names[m.topic]] += 1
    result.stopped = scan.stopped
    return result


def jsonl_line(m: Message) -> str:
    """One message as a JSONL line: ``topic``, ``timestamp`` (s), then its fields (its own timestamp
    replaced by the log time, the same instant)."""
    obj = {"topic": m.topic, "timestamp": m.t_s}
    obj.update((k, v) for k, v in m.data.items() if k not in ("topic", "timestamp"))
    return json.dumps(obj, separators=(",", ":"))  # ASCII: a lone surrogate of the input survives


def export_jsonl(path: str | Path, output: str | None = None, patterns: list[str] | None = None,
                 stdout=None) -> Exported:
    """The wanted topics of the MCAP at ``path`` as JSON lines (see the module doc), into ``output``
    (a file, ``-`` stdout, None: ``<stem>.jsonl`` beside the MCAP)."""
    from ..sinks.atomic import atomic_output

    scan = McapScan(Path(path))
    wanted = topic_filter(patterns)
    result = Exported()
    if output == "-":
        out = stdout or sys.stdout
        n = 0
        for m in scan.messages(wanted):
            out.write(jsonl_line(m) + "\n")
            n += 1
        if n == 0:
            raise _no_topics(scan, patterns)
        result.rows["-"] = n
    else:
        stem = run_stem(scan.path)
        target = Path(output) if output is not None else stem.with_name(stem.name + ".jsonl")
        n = 0
        with atomic_output(target, durable=False) as fb:
            for m in scan.messages(wanted):
                fb.write((jsonl_line(m) + "\n").encode("utf-8"))
                n += 1
            if n == 0:  # raised inside the block: the file is not left behind
                raise _no_topics(scan, patterns)
        result.rows[str(target)] = n
    result.stopped = scan.stopped
    return result
