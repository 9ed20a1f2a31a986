"""The MCAP sink's life cycle: open the file and write its header and channels, write estimates, alerts,
notices and input messages as they come, and finish it with the run's summary and counts.

What goes on which topic is in :mod:`~mavhealth.sinks.mcap.schemas`, how input is made safe in
:mod:`~mavhealth.sinks.mcap.sanitise`, the ``/mavlink`` channels in :mod:`~mavhealth.sinks.mcap.channels`
and when chunks reach the disk in :mod:`~mavhealth.sinks.mcap._chunks`; the file itself is written by
:class:`~mavhealth.sinks.mcap._file.McapFile`. Chunks are zstd (level 1), at most 256 KiB, indexed, with
a summary section.

Which input messages are recorded is the ``record`` setting (``none``, the default, ``used`` or
``all``: see :mod:`~mavhealth.sinks.mcap.schemas`). Why a step is cheap (issue 13; a 10-minute
simulator flight, 29,951 steps, went from 81 µs and 14 MB to about 15 µs and 4.3 MB): the ``/mavhealth``
numbers are printf'd rounded to 6 decimals (``%.6f`` is a quarter of the time of ``%r``'s shortest
round-trip repr, and on that flight a quarter fewer bytes raw and 60 % fewer compressed), the messages
are packed by ``McapFile`` (``mcap.writer.Writer`` took about 9 µs a message), and zstd level 1 is as
small as level 3 and faster (lz4: twice the size; none: seven times).

The counts of what was sanitised (:attr:`McapSink.counts`) are logged at close and written as metadata
``mavhealth.counts``. On close the run's summary goes in as metadata ``mavhealth.summary`` (values
JSON-encoded) and as attachment ``summary.json``; a run ended by a signal says which in the
``mavhealth.counts`` metadata (``interrupted``: ``SIGTERM`` / ``SIGINT``, empty otherwise; taken from
the summary's ``interrupted``).
"""

from __future__ import annotations

import json
import logging
import math
import os
from pathlib import Path
from typing import BinaryIO

from mavhealth import __version__
from mavhealth.errors import ConfigError, OutputError, UsageError
from mavhealth.events import GATE_STATES, Alert, Estimate, InputMessage
from mavhealth.ids import MAX_MOTORS
from mavhealth.sinks.closing import ClosedOnExit
from mavhealth.sinks.mcap._chunks import (
    FLUSH_EVERY_LOG_S,
    FLUSH_EVERY_S,
    FSYNC_EVERY_S,
    FlushClock,
    check_periods,
)
from mavhealth.sinks.mcap._file import COMPRESSIONS, McapFile
from mavhealth.sinks.mcap.channels import MavlinkChannels
from mavhealth.sinks.mcap.sanitise import (
    Counts,
    McapLimits,
    clean,
    encode,
    encode_strict,
    printf_template,
    stamp,
    time_ns,
    utf8_safe,
)
from mavhealth.sinks.mcap.schemas import (
    ALERT_TOPIC,
    BASES,
    DISPLAY_DECIMALS,
    FOXGLOVE_LOG_LEVELS,
    FOXGLOVE_LOG_SCHEMA,
    GATE_CODES,
    LOE_TOPIC,
    RECORD_MODES,
    STATE_FIELDS,
    STATE_TOPIC,
    USED_INPUTS,
    LoeKeys,
    loe_schema,
    state_schema,
)
from mavhealth.sinks.summary import JudgedTracker

log = logging.getLogger("mavhealth.sinks.mcap_log")  # its name before the split: the CLI prints it


class McapSink(ClosedOnExit):
    """Writes estimates, alerts, state and input messages to an MCAP file (see the module doc).

    ``output`` is a path (its directory is created; an existing file is replaced) or a binary file
    opened for writing (the sink finishes the MCAP in it and flushes, but does not close it). The
    file is opened and the header written here, so that a bad path fails before the run starts; enter
    the sink in a ``with`` block (or an ``ExitStack``) right away so it is finished whatever happens.

    ``record``: which input messages (:meth:`message`) get a ``/mavlink/<NAME>`` channel: ``"none"``
    (the default: the source log has them), ``"used"`` (the types in
    :data:`~mavhealth.sinks.mcap.schemas.USED_INPUTS`) or ``"all"``. ``compression``: ``"zstd"``
    (the default), ``"lz4"`` or ``""`` (none).

    ``close(summary)`` is idempotent. ``__exit__`` on an exception (KeyboardInterrupt included)
    finishes the file and lets the exception propagate. Writing after close raises ``ValueError``, as
    a closed file does. ``OSError`` while writing is raised as :class:`~mavhealth.errors.OutputError`
    naming the path.
    """

    def __init__(
        self,
        output: str | os.PathLike | BinaryIO,
        n_motors: int,
        *,
        source: str = "",
        vehicle: str = "",
        filter_name: str = "",
        limits: McapLimits | None = None,
        flush_every_s: float | None = FLUSH_EVERY_S,
        flush_every_log_s: float | None = FLUSH_EVERY_LOG_S,
        fsync_every_s: float | None = FSYNC_EVERY_S,
        record: str = "none",
        compression: str = "zstd",
    ):
        limits = McapLimits() if limits is None else limits
        if record not in RECORD_MODES:
            raise ConfigError("record", " / ".join(RECORD_MODES), record)
        if compression not in COMPRESSIONS:
            raise ConfigError("compression", "zstd, lz4 or '' (none)", compression)
        check_periods(flush_every_s=flush_every_s, flush_every_log_s=flush_every_log_s,
                      fsync_every_s=fsync_every_s)
        if type(n_motors) is not int or not 1 <= n_motors <= MAX_MOTORS:
            raise ConfigError("n_motors", f"an integer in 1..{MAX_MOTORS}", n_motors)
        for field_name, value in (("source", source), ("vehicle", vehicle), ("filter_name", filter_name)):
            if not isinstance(value, str):
                raise ConfigError(field_name, "a string", value)
        if not isinstance(limits, McapLimits):
            raise ConfigError("limits", "McapLimits", limits)
        self.n_motors = n_motors
        self.record = record
        self.wants_messages = record != "none"  # the session makes no input message for this sink then
        # the message types recorded: None all of them, else this set (empty: none)
        self._recorded = None if record == "all" else (USED_INPUTS if record == "used" else frozenset())
        self._limits = limits
        self._counts = Counts()
        self._mavlink = MavlinkChannels(self, limits, self._counts, self._register)
        self._last_ns = 0
        self._closed = False
        self._clock = FlushClock(flush_every_s, flush_every_log_s, fsync_every_s)  # see _chunks
        self._keys = keys = LoeKeys(n_motors)
        # Fixed-layout messages are printf'd, their display values rounded: '%.6f' of a finite float is
        # the JSON number of round(value, 6). Non-finite values take the json path (left out).
        self._loe_value_keys = (*keys.loe, *keys.std, *keys.step, "adapt", "nis")
        self._judged = JudgedTracker(n_motors)
        self._all_flown = False  # every motor judged in flight once: see estimate()
        display = f"%.{DISPLAY_DECIMALS}f"
        self._loe_template = printf_template(self._loe_value_keys,
                                             '"gate":"%s","gate_code":%d,"degraded":%s,"basis":"%s",'
                                             + ",".join(f'"{k}":true' for k in keys.judged), display)
        self._state_template = printf_template(STATE_FIELDS, float_format=display)

        if hasattr(output, "write"):
            self._stream = output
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

    close_failed = "could not finish the file"
    exit_log = log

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
        n = self.n_motors
        step = e.loe if e.loe_step is None else e.loe_step
        if len(e.loe) != n or len(e.loe_std) != n or len(step) != n:
            raise UsageError(f"Estimate.loe/loe_std/loe_step: expected {n} values each, got "
                             f"{len(e.loe)}/{len(e.loe_std)}/{len(step)}")
        if e.basis not in BASES:
            raise UsageError(f"Estimate.basis: expected one of {BASES}, got {e.basis!r}")
        if len(e.state) != len(STATE_FIELDS):
            raise UsageError(f"Estimate.state: expected {len(STATE_FIELDS)} values, got {len(e.state)}")
        gate_code = GATE_CODES.get(e.gate)
        if gate_code is None:
            raise UsageError(f"Estimate.gate: expected one of {GATE_STATES}, got {e.gate!r}")
        # Not converted to float here (that was a sixth of the step): '%.6f' takes any real number
        # (numpy scalars, ints) as float() does, sum() refuses what is not a number, and the json path
        # converts what it keeps.
        loe_values = (*e.loe, *e.loe_std, *step, e.adapt, e.nis)
        state_values = e.state
        try:
            total = sum(loe_values)
            finite = total - total == 0.0  # all finite (an overflow to inf only costs the slow path)
            total = sum(state_values)
            state_finite = total - total == 0.0
        except (TypeError, ValueError, OverflowError) as exc:
            raise self._not_numbers(exc) from None
        # Once every motor has been judged in flight, the tracker's state no longer changes and a finite
        # estimate without reasons of its own has every motor judged: the common step skips it.
        if finite and self._all_flown and not e.not_judged:
            reasons = None
        else:
            reasons = self._judged.reasons(e)
            if e.gate == "airborne" and not any(reasons):
                self._all_flown = True
        ns = self._ns(e.t_s)
        if ns is None:
            return
        sec, nsec = divmod(ns, 1_000_000_000)
        degraded = "true" if e.degraded else "false"
        if reasons is None or (finite and not any(reasons)):
            try:
                loe = self._loe_template % (sec, nsec, *loe_values, e.gate, gate_code, degraded, e.basis)
            except (TypeError, ValueError, OverflowError) as exc:  # a complex number, an int too large
                raise self._not_numbers(exc) from None
        else:
            loe_values = self._floats(loe_values)
            # a motor not judged: its loeN and loeN_std are left out (null), loeN_judged is false and
            # loeN_not_judged says why; its loeN_step (the filter's own estimate) stays
            keep = [not reasons[i % n] if i < 2 * n else True for i in range(len(loe_values))]
            values = {k: v for k, v, kept in zip(self._loe_value_keys, loe_values, keep, strict=True) if kept}
            finite = {k: round(v, DISPLAY_DECIMALS) for k, v in values.items() if math.isfinite(v)}
            self._counts.add("non_finite_omitted", len(values) - len(finite))
            loe = encode_strict({
                "timestamp": {"sec": sec, "nsec": nsec}, **finite,
                "gate": e.gate, "gate_code": gate_code, "degraded": bool(e.degraded), "basis": e.basis,
                **{k: not r for k, r in zip(self._keys.judged, reasons, strict=True)},
                **{k: utf8_safe(r[: self._limits.max_string_chars])
                   for k, r in zip(self._keys.reason, reasons, strict=True) if r},
            })
        if state_finite:
            try:
                state = self._state_template % (sec, nsec, *state_values)
            except (TypeError, ValueError, OverflowError) as exc:
                raise self._not_numbers(exc) from None
        else:
            state = encode_strict({"timestamp": {"sec": sec, "nsec": nsec},
                                   **self._finite_only(STATE_FIELDS, self._floats(state_values))})
        self._add_step(ns, loe.encode(), state.encode())

    def alert(self, a: Alert) -> None:
        """Writes one foxglove.Log message on /mavhealth/alert."""
        if self._closed:
            self._raise_closed("alert")
        level = FOXGLOVE_LOG_LEVELS.get(a.level)
        if level is None:
            raise UsageError(f"Alert.level: expected one of {tuple(FOXGLOVE_LOG_LEVELS)}, got {a.level!r}")
        if type(a.motor) is not int or not 1 <= a.motor <= self.n_motors:
            raise UsageError(f"Alert.motor: expected an integer in 1..{self.n_motors}, got {a.motor!r}")
        ns = self._ns(a.t_s)
        if ns is None:
            return
        msg = {
            "timestamp": stamp(ns), "level": level, "message": str(a.text)[: self._limits.max_string_chars],
            "name": f"mavhealth/motor{a.motor}", "file": "", "line": 0,
        }
        self._add(self._alert_channel, ns, encode(msg, self._limits))

    def notice(self, n) -> None:
        """A state of the link (events.Notice) as a foxglove.Log WARNING on /mavhealth/alert, named
        ``mavhealth/link``."""
        if self._closed:
            self._raise_closed("notice")
        ns = self._ns(n.t_s)
        if ns is None:
            return
        msg = {"timestamp": stamp(ns), "level": FOXGLOVE_LOG_LEVELS["warning"],
               "message": str(n.text)[: self._limits.max_string_chars], "name": "mavhealth/link", "file": "",
               "line": 0}
        self._add(self._alert_channel, ns, encode(msg, self._limits))

    def message(self, m: InputMessage) -> None:
        """Writes an input message on /mavlink/<name>, creating the channel on first sight, if the
        ``record`` setting records its type (others are left out, not counted: they are in the source)."""
        if self._closed:
            self._raise_closed("message")
        recorded = self._recorded
        if recorded is not None and (type(m.name) is not str or m.name not in recorded):
            return
        ns = self._ns(m.t_s)  # first: a message we drop must not define its channel's schema
        if ns is None:
            return
        encoded = self._mavlink.encode(m.name, m.fields, ns)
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
            meta["mavlink_channels"] = str(len(self._mavlink))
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

    @staticmethod
    def _not_numbers(exc: Exception) -> UsageError:
        return UsageError(f"Estimate: loe, loe_std, adapt, nis, state: expected numbers ({exc})")

    def _floats(self, values) -> tuple[float, ...]:
        """``values`` as Python floats (numpy scalars too), for the json path."""
        try:
            return tuple(map(float, values))
        except (TypeError, ValueError, OverflowError) as exc:
            raise self._not_numbers(exc) from None

    def _finite_only(self, keys: tuple[str, ...], values: tuple[float, ...]) -> dict:
        """The finite ones of ``values`` by key, rounded to display decimals; the others counted."""
        out = {k: round(v, DISPLAY_DECIMALS) for k, v in zip(keys, values, strict=True) if math.isfinite(v)}
        self._counts.add("non_finite_omitted", len(values) - len(out))
        return out

    def _ns(self, t_s: float) -> int | None:
        if type(t_s) is float and 0.0 <= t_s < 1.8e10:  # the common case, without a call
            return round(t_s * 1e9)
        ns = time_ns(t_s)
        if ns is None:
            if self._counts.values["bad_times"] == 0:
                log.warning("%r: dropping an event with time %r (not a finite number); counting", self, t_s)
            self._counts.add("bad_times")
        return ns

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
        return loe_schema(self._keys, self._limits.max_string_chars)

    def _state_schema(self) -> dict:
        return state_schema()

    def _write_summary(self, summary: dict) -> None:
        summary_clean = clean(summary, McapLimits(max_fields=10_000, max_array_items=1_000_000,
                                                  max_string_chars=1_000_000))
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
