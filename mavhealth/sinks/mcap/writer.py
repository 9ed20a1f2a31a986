"""The MCAP sink's life cycle: open the file and write its header and channels, write estimates, alerts,
notices and input messages as they come, and finish it with the run's summary and counts.

What goes on which topic is in :mod:`~mavhealth.sinks.mcap.schemas`, how mavhealth's own messages are
encoded in :mod:`~mavhealth.sinks.mcap.encode`, how input is made safe in
:mod:`~mavhealth.sinks.mcap.sanitise`, the input channels (``/mavlink``, ``/dataflash``, ``/ulog``) in
:mod:`~mavhealth.sinks.mcap.channels` and when chunks reach the disk in
:mod:`~mavhealth.sinks.mcap._chunks`; the file itself is written by
:class:`~mavhealth.sinks.mcap._file.McapFile`. Chunks are zstd (level 1), at most 256 KiB, indexed, with
a summary section.

Which input messages are recorded is the ``record`` setting (``none``, the default, ``used`` or
``all``: see :mod:`~mavhealth.sinks.mcap.schemas`). Why a step is cheap (issue 13; a 10-minute
simulator flight, 29,951 steps, went from 81 µs a step and 14 MB to a few µs a step and 4.3 MB: the
"recording alone" row of bench/results/replay_speed.md): the ``/mavhealth`` numbers are rounded to 6
decimals as ``%.6f`` prints them (a quarter of the time of ``%r``'s shortest round-trip repr, and on
that flight a quarter fewer bytes raw and 60 % fewer compressed), each message printed by one C call
(:mod:`~mavhealth.sinks.mcap.encode`'s ``C_PRINTER``), the messages are packed by ``McapFile``
(``mcap.writer.Writer`` took about 9 µs a message), and zstd level 1 is as small as level 3 and faster
(lz4: twice the size; none: seven times).

The counts of what was sanitised (:attr:`McapSink.counts`) are logged at close and written as metadata
``mavhealth.counts``. On close the run's summary goes in as metadata ``mavhealth.summary`` (values
JSON-encoded) and as attachment ``summary.json``; a run ended by a signal says which in the
``mavhealth.counts`` metadata (``interrupted``: ``SIGTERM`` / ``SIGINT``, empty otherwise; taken from
the summary's ``interrupted``).
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path
from typing import Any, BinaryIO, ClassVar, cast

from mavhealth import __version__
from mavhealth.errors import ConfigError, OutputError, UsageError
from mavhealth.events import Alert, Estimate, Notice
from mavhealth.sinks.closing import ClosedOnExit
from mavhealth.sinks.mcap._chunks import (
    FLUSH_EVERY_LOG_S,
    FLUSH_EVERY_S,
    FSYNC_EVERY_S,
    FlushClock,
    check_periods,
    seconds,
)
from mavhealth.sinks.mcap._file import COMPRESSIONS, McapFile
from mavhealth.sinks.mcap.channels import MavlinkChannels
from mavhealth.sinks.mcap.encode import EventEncoder, check_n_motors
from mavhealth.sinks.mcap.sanitise import (
    Counts,
    McapLimits,
    clean,
    encode_strict,
    utf8_safe,
)
from mavhealth.sinks.mcap.schemas import (
    ALERT_TOPIC,
    FOXGLOVE_LOG_SCHEMA,
    INPUT_KINDS,
    LOE_TOPIC,
    RECORD_MODES,
    STATE_TOPIC,
    USED_INPUTS,
)

log = logging.getLogger("mavhealth.sinks.mcap_log")  # its name before the split: the CLI prints it


class McapSink(ClosedOnExit):
    """Writes estimates, alerts, state and input messages to an MCAP file (see the module doc).

    ``output`` is a path (its directory is created; an existing file is replaced) or a binary file
    opened for writing (the sink finishes the MCAP in it and flushes, but does not close it). The
    file is opened and the header written here, so that a bad path fails before the run starts; enter
    the sink in a ``with`` block (or an ``ExitStack``) right away so it is finished whatever happens.

    ``record``: which input messages (:meth:`message`) get a channel of their own: ``"none"``
    (the default: the source log has them), ``"used"`` (the types in
    :data:`~mavhealth.sinks.mcap.schemas.USED_INPUTS`) or ``"all"``. ``input_kind``: what the inputs
    are, which names their topics (:data:`~mavhealth.sinks.mcap.schemas.INPUT_KINDS`): ``"mavlink"``
    (the default: a link or a tlog; ``/mavlink/<NAME>``), ``"dataflash"`` (an ArduPilot .bin;
    ``/dataflash/<TYPE>``) or ``"ulog"`` (a PX4 .ulg; ``/ulog/<topic>``). ``compression``: ``"zstd"``
    (the default), ``"lz4"`` or ``""`` (none).

    ``close(summary)`` is idempotent. ``__exit__`` on an exception (KeyboardInterrupt included)
    finishes the file and lets the exception propagate. Writing after close raises ``ValueError``, as
    a closed file does. ``OSError`` while writing is raised as :class:`~mavhealth.errors.OutputError`
    naming the path.
    """

    def __init__(
        self,
        output: str | os.PathLike | BinaryIO,
        n_motors: object,
        *,
        source: object = "",
        vehicle: object = "",
        filter_name: object = "",
        limits: McapLimits | None = None,
        flush_every_s: object = FLUSH_EVERY_S,
        flush_every_log_s: object = FLUSH_EVERY_LOG_S,
        fsync_every_s: object = FSYNC_EVERY_S,
        record: object = "none",
        compression: object = "zstd",
        input_kind: object = "mavlink",
    ):
        # The settings are typed object and checked here: compiled (mypyc), a parameter typed int or str
        # would refuse a wrong value before this with a TypeError that names neither it nor the setting.
        limits = McapLimits() if limits is None else limits
        if record not in RECORD_MODES:
            raise ConfigError("record", " / ".join(RECORD_MODES), record)
        if input_kind not in INPUT_KINDS:
            raise ConfigError("input_kind", " / ".join(INPUT_KINDS), input_kind)
        if compression not in COMPRESSIONS:
            raise ConfigError("compression", "zstd, lz4 or '' (none)", compression)
        check_periods(flush_every_s=flush_every_s, flush_every_log_s=flush_every_log_s,
                      fsync_every_s=fsync_every_s)
        check_n_motors(n_motors)
        for field_name, value in (("source", source), ("vehicle", vehicle), ("filter_name", filter_name)):
            if not isinstance(value, str):
                raise ConfigError(field_name, "a string", value)
        if not isinstance(limits, McapLimits):
            raise ConfigError("limits", "McapLimits", limits)
        # checked above: the types they have
        n_motors, record, input_kind = cast(int, n_motors), cast(str, record), cast(str, input_kind)
        source, vehicle, filter_name = cast(str, source), cast(str, vehicle), cast(str, filter_name)
        compression = cast(str, compression)
        self.n_motors: int = n_motors
        self.record: str = record
        self.input_kind: str = input_kind
        self.wants_messages = record != "none"  # the session makes no input message for this sink then
        # the message types recorded: None all of them, else this set (empty: none)
        self._recorded = None if record == "all" else (USED_INPUTS if record == "used" else frozenset())
        self._limits = limits
        self._counts = Counts()
        self._inputs = MavlinkChannels(self, limits, self._counts, self._register, input_kind)
        self._last_ns = 0
        self._closed = False
        self._clock = FlushClock(seconds(flush_every_s), seconds(flush_every_log_s),
                                 seconds(fsync_every_s))  # see _chunks
        self._encoder = EventEncoder(n_motors, limits, self._counts, self)  # the /mavhealth messages
        self._ns = self._encoder.ns

        self._stream: BinaryIO  # the caller's (anything with write()), or the file opened here
        if hasattr(output, "write"):
            self._stream = cast(BinaryIO, output)
            self._owns_stream = False
            self.name = str(getattr(output, "name", "<stream>"))
        else:
            path = Path(os.fspath(output))
            self.name = str(path)
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise OutputError(path, f"cannot create directory {path.parent}: {exc}") from exc
            try:
                self._stream = open(path, "wb")  # closed in close()
            except OSError as exc:
                raise OutputError(path, f"cannot create file: {exc}") from exc
            self._owns_stream = True
        try:
            self._writer = McapFile(self._stream, chunk_size=limits.chunk_size_bytes, compression=compression)
            self._writer.start(profile="", library=f"mavhealth {__version__}")
            self._writer.add_metadata("mavhealth", {
                "source": utf8_safe(source), "vehicle": utf8_safe(vehicle),
                "filter": utf8_safe(filter_name), "n_motors": str(n_motors), "version": __version__,
                "record": record,
            })
            self._loe_channel = self._register(LOE_TOPIC, self._loe_schema())
            self._state_channel = self._register(STATE_TOPIC, self._state_schema())
            self._alert_channel = self._register(ALERT_TOPIC, FOXGLOVE_LOG_SCHEMA)
        except OSError as exc:
            self._abandon()
            raise OutputError(self.name, str(exc)) from exc
        except BaseException:
            self._abandon()
            raise

    def __repr__(self) -> str:
        return f"McapSink({self.name!r}, n_motors={self.n_motors})"

    close_failed: ClassVar[str] = "could not finish the file"
    exit_log: ClassVar[logging.Logger] = log

    def close_after(self, exc_type) -> None:
        self.close(aborted_by=exc_type.__name__)

    @property
    def counts(self) -> dict[str, int]:
        """What was dropped, truncated or coerced so far (see :mod:`~mavhealth.sinks.mcap.sanitise`)."""
        return dict(self._counts.values)

    @property
    def closed(self) -> bool:
        return self._closed

    # -- the Sink protocol ------------------------------------------------------------------------

    def estimate(self, e: Estimate) -> None:
        """Writes one message on /mavhealth/loe and one on /mavhealth/state."""
        if self._closed:
            self._raise_closed("estimate")
        step = self._encoder.estimate(e)
        if step is not None:
            ns, loe, state = step  # unpacked: a call with *args is a generic Python call, compiled
            self._add_step(ns, loe, state)

    def alert(self, a: Alert) -> None:
        """Writes one foxglove.Log message on /mavhealth/alert."""
        if self._closed:
            self._raise_closed("alert")
        encoded = self._encoder.alert(a)
        if encoded is not None:
            self._add(self._alert_channel, *encoded)

    def notice(self, n: Notice) -> None:
        """A state of the link (events.Notice) as a foxglove.Log WARNING on /mavhealth/alert, named
        ``mavhealth/link``."""
        if self._closed:
            self._raise_closed("notice")
        encoded = self._encoder.notice(n)
        if encoded is not None:
            self._add(self._alert_channel, *encoded)

    def message(self, m: Any) -> None:
        """Writes an input message (an :class:`~mavhealth.events.InputMessage`) on ``/<input_kind>/<name>``
        (``/mavlink/ATTITUDE``, ``/dataflash/ATT``, ``/ulog/vehicle_attitude``), creating the channel on
        first sight, if the ``record`` setting records its type (others are left out, not counted: they
        are in the source). Typed ``Any``: what its fields are is checked here, by ns() and by the
        channels — compiled (mypyc), a parameter typed InputMessage would have its fields checked against
        InputMessage's annotations first, as a bare TypeError."""
        if self._closed:
            self._raise_closed("message")
        recorded = self._recorded
        if recorded is not None and (type(m.name) is not str or m.name not in recorded):
            return
        ns = self._ns(m.t_s)  # first: a message we drop must not define its channel's schema
        if ns is None:
            return
        encoded = self._inputs.encode(m.name, m.fields, ns)
        if encoded is not None:
            self._add(encoded[0], ns, encoded[1])

    def close(self, summary: dict | None = None, *, aborted_by: str = "") -> None:
        """Writes the summary (if given) and the counts, finishes the MCAP; a second call does nothing.

        ``aborted_by`` names the exception that ended the run (``__exit__`` passes it); it is written
        in the ``mavhealth.counts`` metadata as ``aborted_by``, and the summary's ``interrupted``
        (the signal that ended the run) as ``interrupted``.
        """
        if self._closed:
            return
        if summary is not None and not isinstance(summary, dict):
            raise UsageError(f"summary: expected a dict, got {type(summary).__name__}")
        self._closed = True
        try:
            if summary is not None:
                self._write_summary(summary)
            counts = self.counts
            if any(counts.values()):  # NaN is a MAVLink idiom ("unknown") and long text is normal
                routine = {"non_finite_omitted", "values_truncated"}
                level = logging.INFO if all(k in routine for k, v in counts.items() if v) else logging.WARNING
                log.log(level, "%r: input sanitised or dropped: %s", self,
                        ", ".join(f"{k}={v}" for k, v in counts.items() if v))
            meta = {k: str(v) for k, v in counts.items()}
            meta["mavlink_channels"] = str(len(self._inputs))
            meta["aborted_by"] = aborted_by
            interrupted = summary.get("interrupted") if summary is not None else None
            meta["interrupted"] = utf8_safe(str(interrupted)) if interrupted else ""
            self._writer.add_metadata("mavhealth.counts", meta)
            self._writer.finish()
        except OSError as exc:
            raise OutputError(self.name, f"cannot finish the MCAP file: {exc}") from exc
        finally:
            self._release()

    def flush(self) -> None:
        """Writes the chunk in progress and flushes the file now (fsync'd at most every
        ``fsync_every_s``); ``OSError`` is raised as :class:`~mavhealth.errors.OutputError`."""
        if self._closed:
            self._raise_closed("flush")
        try:
            self._flush()
        except OSError as exc:
            raise OutputError(self.name, str(exc)) from exc

    # -- internals --------------------------------------------------------------------------------

    def _raise_closed(self, what: str) -> None:
        raise UsageError(f"{self!r}: {what}() after close()")

    def _add(self, channel_id: int, ns: int, data: bytes) -> None:
        try:
            self._writer.add_message(channel_id, ns, data)
            if self._clock.added(ns):  # the chunk spans enough log or wall time (see _chunks)
                self._flush()
        except OSError as exc:
            raise OutputError(self.name, str(exc)) from exc
        if ns > self._last_ns:
            self._last_ns = ns

    def _add_step(self, ns: int, loe: bytes, state: bytes) -> None:
        """A step's two messages (as :meth:`_add`, the flush clock asked once)."""
        try:
            self._writer.add_message(self._loe_channel, ns, loe)
            self._writer.add_message(self._state_channel, ns, state)
            if self._clock.added(ns):
                self._flush()
        except OSError as exc:
            raise OutputError(self.name, str(exc)) from exc
        if ns > self._last_ns:
            self._last_ns = ns

    def _flush(self) -> None:
        self._writer.flush()  # finishes the chunk (if it holds a message) and flushes the stream
        self._clock.flushed(self._stream)  # fsyncs when that is due

    def _register(self, topic: str, schema: dict) -> int:
        schema_id = self._writer.register_schema(
            name=schema["title"], encoding="jsonschema", data=json.dumps(schema).encode()
        )
        return self._writer.register_channel(topic=topic, message_encoding="json", schema_id=schema_id)

    def _loe_schema(self) -> dict:
        return self._encoder.loe_schema()

    def _state_schema(self) -> dict:
        return self._encoder.state_schema()

    def _write_summary(self, summary: dict) -> None:
        summary_clean = clean(summary, McapLimits(max_fields=10_000, max_array_items=1_000_000,
                                                  max_string_chars=1_000_000))
        assert isinstance(summary_clean, dict)  # clean() keeps a dict a dict (close() checked it is one)
        self._writer.add_metadata("mavhealth.summary",
                                  {utf8_safe(k): encode_strict(v) for k, v in summary_clean.items()})
        self._writer.add_attachment(
            create_time=0, log_time=self._last_ns, name="summary.json", media_type="application/json",
            data=json.dumps(summary_clean, indent=2, allow_nan=False).encode(),
        )

    def _release(self) -> None:
        try:
            if self._owns_stream:
                self._stream.close()
            else:
                self._stream.flush()
        except OSError as exc:
            raise OutputError(self.name, f"cannot close: {exc}") from exc

    def _abandon(self) -> None:
        """The constructor failed after opening: close what we opened (nothing useful was written)."""
        self._closed = True
        if self._owns_stream:
            try:
                self._stream.close()
            except OSError:
                log.debug("%r: close after a failed start also failed", self, exc_info=True)
