"""MCAP log sink: estimates, alerts, state and the raw input messages, in a file Foxglove opens.

Layout (JSON messages, ``jsonschema`` schemas, zstd chunks of 256 KiB, indexed, with a summary):

``/mavhealth/loe`` (schema ``mavhealth.Loe``)
    Flat numeric fields so Foxglove's Plot panel finds them by path (``/mavhealth/loe.loe1``):
    ``loe1 … loeN``, ``loe1_std … loeN_std``, ``loe1_step … loeN_step`` (the filter's estimate at this
    step: equal to ``loeN`` on the fast basis, the unsmoothed value beside the 10 s median on the
    steady one), ``adapt``, ``gate`` (string), ``gate_code`` (0 disarmed, 1 ground, 2 airborne: the
    plottable form of ``gate``), ``nis``, ``degraded``, ``basis`` (``fast`` / ``steady``),
    ``loe1_judged … loeN_judged`` (booleans), ``loe1_not_judged … loeN_not_judged`` (the reason, only
    where that motor is not judged) and ``timestamp``. Where a motor is not judged
    (:attr:`Estimate.not_judged`, its LOE is not finite, or on the ground before it was ever judged in
    flight: :class:`~mavhealth.sinks.summary.JudgedTracker`) its ``loeN`` and ``loeN_std`` are left out
    — the null of the summary, see "Non-finite numbers" below — and ``loeN_judged`` is false.
``/mavhealth/state`` (schema ``mavhealth.State``)
    The 12 values of :attr:`Estimate.state` by name (``n_m`` … ``yaw_rate_rad_s``) + ``timestamp``.
``/mavhealth/alert`` (schema ``foxglove.Log``, so Foxglove's Log panel shows it)
    Our levels map to foxglove's: ``ok`` → 2 INFO, ``warning`` → 3 WARNING, ``critical`` → 4 ERROR.
    foxglove.Log has no CRITICAL; ERROR is the closest. FATAL would suggest that the logger itself
    died, which it did not. ``name`` is ``mavhealth/motor<N>``, ``message`` the alert's text, ``file``
    is empty and ``line`` 0 (they name source code in foxglove's sense; we have none to name).
``/mavlink/<MESSAGE>`` (schema ``mavlink.<MESSAGE>``)
    One channel per MAVLink message type, created on first sight, its schema typed from that first
    message's fields. See :class:`McapLimits` for what untrusted input can make us allocate.

Times: ``log_time`` = ``publish_time`` = the event's vehicle boot time in ns,
``int(round(t_s * 1e9))`` clipped to ``[0, 2**64 - 1]``; ``timestamp`` is the same instant as
``{sec, nsec}``. We never reorder, so a channel is monotone wherever its input is. An event whose
time is NaN/inf/not a number is dropped and counted (``bad_times``).

Non-finite numbers: NaN/inf are not JSON. Foxglove's JSON-Schema reader accepts only a single
string ``type`` per field (``["number", "null"]`` makes it reject the whole channel: "Unsupported
type"), so a nullable number cannot be declared. Instead a number that is not finite is *left out*
of its message (such fields are not ``required``), which the schema allows and which the Plot panel
shows as a gap, as it would a null. An array with a non-finite element is left out whole (its
positions matter). Counted as ``non_finite_omitted``.

Untrusted values (``InputMessage``): a later value of another type than the first message's is
coerced where that is exact (an int for a number field, a whole float for an integer field, 0/1 for a
boolean, anything for a string field via ``str``) and counted as ``fields_coerced``; otherwise it is
left out and counted as ``fields_omitted`` (so are fields missing from a message). Fields absent from
the first message are dropped (``fields_dropped``). A first value of ``None`` types its field as a
number. A field named ``timestamp`` (OPEN_DRONE_ID_*) is renamed ``msg_timestamp``; ``mavpackettype``
(pymavlink's ``to_dict`` adds it) is dropped, the topic already says it. Messages shaped like their
channel's first one (same keys, same float/int types, all finite: most telemetry) take a printf fast
path that writes exactly what ``json`` would.

The counts are :attr:`McapSink.counts`, logged at close and written as metadata ``mavhealth.counts``.
On close the run's summary goes in as metadata ``mavhealth.summary`` (values JSON-encoded) and as
attachment ``summary.json``; a run ended by a signal says which in the ``mavhealth.counts`` metadata
(``interrupted``: ``SIGTERM`` / ``SIGINT``, empty otherwise; taken from the summary's ``interrupted``).

Crash safety: a hard kill (SIGKILL, power loss) leaves a file without its summary section, which
mcap's indexed reader refuses; what reached the disk is read linearly and rebuilt by ``mavhealth
recover`` (:mod:`mavhealth.recover`). To bound what a kill loses, the chunk in progress is finished
and handed to the OS at least every ``flush_every_s`` (0.5) s of wall time and every
``flush_every_log_s`` (1.0) s of log time (whichever comes first; a replay runs many times faster
than the flight), and the file is fsync'd at such a flush at most once per ``fsync_every_s`` (1.0)
s of wall time (power loss). A kill then loses the chunk in progress: at most ~1 s of the flight.
"""

from __future__ import annotations

import json
import logging
import math
import os
import re
import time
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from mcap.writer import CompressionType, Writer

from mavhealth import __version__
from mavhealth.errors import ConfigError, OutputError
from mavhealth.events import GATE_STATES, Alert, Estimate, InputMessage
from mavhealth.ids import MAX_MOTORS
from mavhealth.sinks.summary import JudgedTracker

log = logging.getLogger(__name__)

LOE_TOPIC = "/mavhealth/loe"
STATE_TOPIC = "/mavhealth/state"
ALERT_TOPIC = "/mavhealth/alert"
MAVLINK_TOPIC_PREFIX = "/mavlink/"

STATE_FIELDS = (
    "n_m", "e_m", "d_m",
    "roll_rad", "pitch_rad", "yaw_rad",
    "vn_m_s", "ve_m_s", "vd_m_s",
    "roll_rate_rad_s", "pitch_rate_rad_s", "yaw_rate_rad_s",
)
GATE_CODES = {gate: code for code, gate in enumerate(GATE_STATES)}  # disarmed 0, ground 1, airborne 2
BASES = ("fast", "steady")
FOXGLOVE_LOG_LEVELS = {"ok": 2, "warning": 3, "critical": 4}  # INFO, WARNING, ERROR (see module doc)
FLUSH_EVERY_S = 0.5  # wall time between chunk flushes at most (see "Crash safety" in the module doc)
FLUSH_EVERY_LOG_S = 1.0  # log (vehicle) time a chunk spans at most
FSYNC_EVERY_S = 1.0  # wall time between fsyncs at most (at a flush)

_MAX_NS = 2**64 - 1
_NAME_RE = re.compile(r"[A-Za-z0-9_]+")
_MAX_DROPPED_NAMES_TRACKED = 1024
_RENAMED_FIELDS = {"timestamp": "msg_timestamp"}
_SKIPPED_FIELDS = frozenset({"mavpackettype"})

# One encoder for the whole module: json.dumps(obj, separators=...) builds a new encoder per call.
# ASCII output: a lone surrogate (undecodable bytes decoded with surrogateescape) stays encodable.
_encode_strict = json.JSONEncoder(separators=(",", ":"), allow_nan=False).encode

_TIME_SCHEMA = {
    "type": "object",
    "title": "time",
    "description": "Vehicle boot time of the event (also the message's log time)",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
    },
    "required": ["sec", "nsec"],
}
_NUMBER = {"type": "number"}

# foxglove.Log as foxglove publishes it (schemas/jsonschema/Log.json), without the newer optional
# message_id / lineage fields, which we do not fill.
FOXGLOVE_LOG_SCHEMA = {
    "title": "foxglove.Log",
    "description": "A log message",
    "type": "object",
    "properties": {
        "timestamp": {**_TIME_SCHEMA, "description": "Timestamp of log message"},
        "level": {
            "title": "foxglove.LogLevel",
            "description": "Log level",
            "oneOf": [
                {"title": title, "const": code, "description": f"{title.capitalize()} log level"}
                for code, title in enumerate(("UNKNOWN", "DEBUG", "INFO", "WARNING", "ERROR", "FATAL"))
            ],
        },
        "message": {"type": "string", "description": "Log message"},
        "name": {"type": "string", "description": "Process or node name"},
        "file": {"type": "string", "description": "Filename"},
        "line": {"type": "integer", "minimum": 0, "description": "Line number in the file"},
    },
    "required": ["timestamp", "level", "message", "name", "file", "line"],
}


@dataclass(frozen=True, slots=True)
class McapLimits:
    """What untrusted input can make the sink allocate, and the chunk size.

    ``max_mavlink_channels`` distinct ``/mavlink`` topics (further types are dropped and counted);
    per message type at most ``max_fields`` fields whose names are ≤ ``max_field_name_chars``; string
    values ≤ ``max_string_chars``; arrays ≤ ``max_array_items`` (longer ones are truncated and counted).
    MAVLink message names must match ``[A-Za-z0-9_]+`` and be ≤ ``max_field_name_chars`` long.
    """

    max_mavlink_channels: int = 64
    max_fields: int = 128
    max_field_name_chars: int = 64
    max_string_chars: int = 256
    max_array_items: int = 64
    chunk_size_bytes: int = 256 * 1024

    def __post_init__(self) -> None:
        for name in self.__dataclass_fields__:
            value = getattr(self, name)
            if type(value) is not int or value < 1:
                raise ConfigError(f"McapLimits.{name}", "an integer >= 1", value)


def time_ns(t_s: object) -> int | None:
    """Vehicle time in s → MCAP time in ns, clipped to [0, 2**64 - 1]; None if not a finite number."""
    try:
        ns = round(t_s * 1e9)  # type: ignore[operator]
    except (TypeError, ValueError, OverflowError):
        return None
    if type(ns) is not int:  # e.g. a numpy scalar or Decimal: go through float
        try:
            ns = round(float(t_s) * 1e9)  # type: ignore[arg-type]
        except (TypeError, ValueError, OverflowError):
            return None
    return 0 if ns < 0 else (_MAX_NS if ns > _MAX_NS else ns)


def _template(float_keys: tuple[str, ...], tail: str = "") -> str:
    """A printf template for {"timestamp":{"sec":%d,"nsec":%d},"<key>":%r,…<tail>}."""
    body = ",".join(json.dumps(key).replace("%", "%%") + ":%r" for key in float_keys)
    return '{"timestamp":{"sec":%d,"nsec":%d},' + body + ("," + tail if tail else "") + "}"


def _utf8_safe(text: str) -> str:
    """``text`` that encodes as UTF-8 (MCAP strings are UTF-8): lone surrogates become escapes."""
    return text.encode("utf-8", "backslashreplace").decode("utf-8")


def _stamp(ns: int) -> dict:
    sec, nsec = divmod(ns, 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def _clean(value: object, limits: McapLimits, depth: int = 0) -> object:
    """Any value → something JSON can encode: NaN/inf → None, numpy scalars → Python, containers
    truncated, unknown objects → their (truncated) str."""
    if value is None or type(value) in (bool, int, str):
        return value[: limits.max_string_chars] if type(value) is str else value
    if isinstance(value, float):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, (bytes, bytearray)):
        return list(value[: limits.max_array_items])
    if depth < 4 and isinstance(value, (list, tuple)):
        return [_clean(v, limits, depth + 1) for v in value[: limits.max_array_items]]
    if depth < 4 and isinstance(value, dict):
        items = list(value.items())[: limits.max_fields]
        return {str(k)[: limits.max_field_name_chars]: _clean(v, limits, depth + 1) for k, v in items}
    item = getattr(value, "item", None)  # numpy scalar
    if callable(item) and depth < 4:
        try:
            return _clean(item(), limits, depth + 1)
        except (TypeError, ValueError):
            pass
    return str(value)[: limits.max_string_chars]


def _encode(obj: dict, limits: McapLimits) -> bytes:
    """Compact JSON; the common case is one C-speed call, a NaN or a numpy value takes a cleaning pass."""
    try:
        return _encode_strict(obj).encode()
    except (ValueError, TypeError):
        return _encode_strict(_clean(obj, limits)).encode()


def _kind(value: object) -> str:
    """The schema kind a first-seen value gets (None, of unknown type, is taken for a number)."""
    if type(value) is bool:
        return "boolean"
    if type(value) is int:
        return "integer"
    if isinstance(value, float) or value is None:
        return "number"
    if type(value) is str:
        return "string"
    if isinstance(value, (list, tuple, bytes, bytearray)):
        return "array"
    item = getattr(value, "item", None)  # numpy scalar
    if callable(item):
        try:
            return _kind(item())
        except (TypeError, ValueError):
            return "string"
    return "string"


def _field_schema(kind: str, limits: McapLimits) -> dict:
    if kind == "string":
        return {"type": "string", "maxLength": limits.max_string_chars}
    if kind == "array":
        return {"type": "array", "items": _NUMBER, "maxItems": limits.max_array_items}
    return {"type": kind}


class _Counts:
    """What the sink had to drop, truncate, omit or coerce; all start at 0."""

    NAMES = (
        "bad_times", "bad_names", "mavlink_types_dropped", "mavlink_messages_dropped",
        "fields_dropped", "fields_coerced", "fields_omitted", "non_finite_omitted", "values_truncated",
    )

    def __init__(self) -> None:
        self.values = dict.fromkeys(self.NAMES, 0)

    def add(self, name: str, n: int = 1) -> None:
        self.values[name] += n


_OMIT = object()  # a coercer's answer for "leave this field out of the message"


def _scalar(v: object) -> object:
    """A numpy scalar as the Python value it holds; anything else as it is."""
    item = getattr(v, "item", None)
    if callable(item):
        try:
            return item()
        except (TypeError, ValueError):
            return v
    return v


class _Coercer:
    """Turns an untrusted field value into one of its channel's schema kind, or ``_OMIT``
    (see the module doc); counts what it had to do."""

    def __init__(self, limits: McapLimits, counts: _Counts):
        self._limits = limits
        self._counts = counts
        self.by_kind = {
            "number": self.number, "integer": self.integer, "boolean": self.boolean,
            "string": self.string, "array": self.array,
        }

    def _omit(self, why: str = "fields_omitted") -> object:
        self._counts.add(why)
        return _OMIT

    def number(self, v: object) -> object:
        t = type(v)
        if t is float:
            return v if math.isfinite(v) else self._omit("non_finite_omitted")
        if t is int:
            return v
        v = _scalar(v)
        if type(v) is int:
            return v
        if isinstance(v, float):
            return float(v) if math.isfinite(v) else self._omit("non_finite_omitted")
        if v is not None and not isinstance(v, (str, bytes, bytearray)):
            try:
                f = float(v)  # bool, Decimal, Fraction …
            except (TypeError, ValueError, OverflowError):
                pass
            else:
                if math.isfinite(f):
                    self._counts.add("fields_coerced")
                    return f
        return self._omit()

    def integer(self, v: object) -> object:
        if type(v) is int:
            return v
        v = _scalar(v)
        if type(v) is int:
            return v
        if type(v) is bool or (isinstance(v, float) and math.isfinite(v) and v.is_integer()):
            self._counts.add("fields_coerced")
            return int(v)
        return self._omit()

    def boolean(self, v: object) -> object:
        if type(v) is bool:
            return v
        v = _scalar(v)
        if type(v) is bool:
            return v
        if type(v) is int and v in (0, 1):
            self._counts.add("fields_coerced")
            return bool(v)
        return self._omit()

    def string(self, v: object) -> object:
        limit = self._limits.max_string_chars
        if type(v) is str:
            if len(v) > limit:
                self._counts.add("values_truncated")
                return v[:limit]
            return v
        if v is None:
            return self._omit()
        self._counts.add("fields_coerced")
        if isinstance(v, (bytes, bytearray)):
            return bytes(v[: 4 * limit]).decode("utf-8", "replace")[:limit]
        return str(v)[:limit]

    def array(self, v: object) -> object:
        limit = self._limits.max_array_items
        if isinstance(v, (bytes, bytearray)):
            if len(v) > limit:
                self._counts.add("values_truncated")
            return list(v[:limit])
        if not isinstance(v, (list, tuple)):
            return self._omit()
        if len(v) > limit:
            self._counts.add("values_truncated")
            v = v[:limit]
        out = []
        for x in v:
            if type(x) is not float and type(x) is not int:
                x = _scalar(x)
                if type(x) is bool:
                    x = int(x)
                elif not isinstance(x, (int, float)):
                    return self._omit()
            if not math.isfinite(x):  # an array keeps its positions: null is not a number, so omit it all
                return self._omit("non_finite_omitted")
            out.append(x)
        return out


_FAST_KINDS = {float: "number", int: "integer", bool: "boolean", str: "string"}


class _MavlinkChannel:
    """A /mavlink/<NAME> channel: its id and the (input key, output key, coerce) plan from its schema.

    The fast path: when a message has exactly the first message's keys, in order, with exactly its
    value types (float, int, bool, str only), its dict is encoded as it is (strings over the limit and
    NaN/inf send it down the coercing path, which gives the same output less the non-finite fields)."""

    __slots__ = ("channel_id", "plan", "known_keys", "fast_keys", "fast_types", "str_keys", "template")

    def __init__(self, channel_id: int, plan: list[tuple[str, str, object]], first: dict, all_planned: bool):
        self.channel_id = channel_id
        self.plan = plan
        self.known_keys = frozenset(key for key, _, _ in plan) | _SKIPPED_FIELDS
        types = tuple(map(type, first.values()))
        eligible = (all_planned and all(key == out_key for key, out_key, _ in plan)
                    and all(t in _FAST_KINDS for t in types))
        self.fast_keys = tuple(first) if eligible else None
        self.fast_types = types
        self.str_keys = tuple(k for k, t in zip(first, types, strict=True) if t is str)
        # All-numeric messages (most telemetry) are printf'd: %r for floats, %d for ints.
        self.template = None
        if eligible and all(t is float or t is int for t in types):
            self.template = '{"timestamp":{"sec":%d,"nsec":%d}' + "".join(
                "," + json.dumps(k).replace("%", "%%") + (":%r" if t is float else ":%d")
                for k, t in zip(first, types, strict=True)
            ) + "}"


class McapSink:
    """Writes estimates, alerts, state and input messages to an MCAP file (see the module doc).

    ``output`` is a path (its directory is created; an existing file is replaced) or a binary file
    opened for writing (the sink finishes the MCAP in it and flushes, but does not close it). The
    file is opened and the header written here, so that a bad path fails before the run starts; enter
    the sink in a ``with`` block (or an ``ExitStack``) right away so it is finished whatever happens.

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
    ):
        limits = McapLimits() if limits is None else limits
        for field_name, value in (("flush_every_s", flush_every_s), ("flush_every_log_s", flush_every_log_s),
                                  ("fsync_every_s", fsync_every_s)):
            if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float))
                                      or not value > 0):
                raise ConfigError(field_name, "a number of seconds > 0, or None", value)
        if type(n_motors) is not int or not 1 <= n_motors <= MAX_MOTORS:
            raise ConfigError("n_motors", f"an integer in 1..{MAX_MOTORS}", n_motors)
        for field_name, value in (("source", source), ("vehicle", vehicle), ("filter_name", filter_name)):
            if not isinstance(value, str):
                raise ConfigError(field_name, "a string", value)
        if not isinstance(limits, McapLimits):
            raise ConfigError("limits", "McapLimits", limits)
        self.n_motors = n_motors
        self._limits = limits
        self._counts = _Counts()
        self._coercer = _Coercer(limits, self._counts)
        self._mavlink: dict[str, _MavlinkChannel] = {}
        self._dropped_names: set[str] = set()
        self._last_ns = 0
        self._closed = False
        # crash safety: when the chunk in progress is finished and written (see the module doc)
        self._flush_wall_s = flush_every_s
        self._flush_log_ns = None if flush_every_log_s is None else round(flush_every_log_s * 1e9)
        self._fsync_wall_s = fsync_every_s
        self._pending = 0  # messages in the chunk in progress
        self._chunk_first_ns = 0
        self._flushed_at = self._fsynced_at = time.monotonic()
        self._loe_keys = tuple(f"loe{i}" for i in range(1, n_motors + 1))
        self._std_keys = tuple(f"loe{i}_std" for i in range(1, n_motors + 1))
        # Fixed-layout messages are printf'd: '%r' of a finite float is exactly what json writes, at
        # half the cost of the encoder walking a dict. Non-finite values take the json path (null).
        self._step_keys = tuple(f"loe{i}_step" for i in range(1, n_motors + 1))
        self._loe_value_keys = (*self._loe_keys, *self._std_keys, *self._step_keys, "adapt", "nis")
        self._judged = JudgedTracker(n_motors)
        self._judged_keys = tuple(f"loe{i}_judged" for i in range(1, n_motors + 1))
        self._reason_keys = tuple(f"loe{i}_not_judged" for i in range(1, n_motors + 1))
        self._loe_template = _template(self._loe_value_keys,
                                       '"gate":"%s","gate_code":%d,"degraded":%s,"basis":"%s",'
                                       + ",".join(f'"{k}":true' for k in self._judged_keys))
        self._state_template = _template(STATE_FIELDS)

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
            self._writer = Writer(
                self._stream, chunk_size=limits.chunk_size_bytes, compression=CompressionType.ZSTD
            )
            self._writer.start(profile="", library=f"mavhealth {__version__}")
            self._writer.add_metadata("mavhealth", {
                "source": _utf8_safe(source), "vehicle": _utf8_safe(vehicle),
                "filter": _utf8_safe(filter_name), "n_motors": str(n_motors), "version": __version__,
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

    def __enter__(self) -> McapSink:
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is None:
            self.close()
            return False
        try:
            self.close(aborted_by=exc_type.__name__)
        except Exception:  # the run's own exception is the one to see; this one is logged
            log.exception("%r: could not finish the file after %s", self, exc_type.__name__)
        return False

    @property
    def counts(self) -> dict[str, int]:
        """What was dropped, truncated or coerced so far (see the module doc)."""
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
            raise ValueError(f"Estimate.loe/loe_std/loe_step: expected {n} values each, got "
                             f"{len(e.loe)}/{len(e.loe_std)}/{len(step)}")
        if e.basis not in BASES:
            raise ValueError(f"Estimate.basis: expected one of {BASES}, got {e.basis!r}")
        if len(e.state) != len(STATE_FIELDS):
            raise ValueError(f"Estimate.state: expected {len(STATE_FIELDS)} values, got {len(e.state)}")
        gate_code = GATE_CODES.get(e.gate)
        if gate_code is None:
            raise ValueError(f"Estimate.gate: expected one of {GATE_STATES}, got {e.gate!r}")
        try:  # float() also turns numpy scalars into what '%r' prints as JSON
            loe_values = (*map(float, e.loe), *map(float, e.loe_std), *map(float, step), float(e.adapt),
                          float(e.nis))
            state_values = tuple(map(float, e.state))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"Estimate: loe, loe_std, adapt, nis, state: expected numbers ({exc})") from None
        reasons = self._judged.reasons(e)
        ns = self._ns(e.t_s)
        if ns is None:
            return
        sec, nsec = divmod(ns, 1_000_000_000)
        degraded = "true" if e.degraded else "false"
        total = sum(loe_values)
        if total - total == 0.0 and not any(reasons):  # all finite and judged (an overflow to inf only
            # costs the slow path)
            loe = self._loe_template % (sec, nsec, *loe_values, e.gate, gate_code, degraded, e.basis)
        else:
            # a motor not judged: its loeN and loeN_std are left out (null), loeN_judged is false and
            # loeN_not_judged says why; its loeN_step (the filter's own estimate) stays
            keep = [not reasons[i % n] if i < 2 * n else True for i in range(len(loe_values))]
            values = {k: v for k, v, kept in zip(self._loe_value_keys, loe_values, keep, strict=True) if kept}
            finite = {k: v for k, v in values.items() if math.isfinite(v)}
            self._counts.add("non_finite_omitted", len(values) - len(finite))
            loe = _encode_strict({
                "timestamp": {"sec": sec, "nsec": nsec}, **finite,
                "gate": e.gate, "gate_code": gate_code, "degraded": bool(e.degraded), "basis": e.basis,
                **{k: not r for k, r in zip(self._judged_keys, reasons, strict=True)},
                **{k: _utf8_safe(r[: self._limits.max_string_chars])
                   for k, r in zip(self._reason_keys, reasons, strict=True) if r},
            })
        total = sum(state_values)
        if total - total == 0.0:
            state = self._state_template % (sec, nsec, *state_values)
        else:
            state = _encode_strict({
                "timestamp": {"sec": sec, "nsec": nsec}, **self._finite_only(STATE_FIELDS, state_values),
            })
        self._add(self._loe_channel, ns, loe.encode())
        self._add(self._state_channel, ns, state.encode())

    def alert(self, a: Alert) -> None:
        """Writes one foxglove.Log message on /mavhealth/alert."""
        if self._closed:
            self._raise_closed("alert")
        level = FOXGLOVE_LOG_LEVELS.get(a.level)
        if level is None:
            raise ValueError(f"Alert.level: expected one of {tuple(FOXGLOVE_LOG_LEVELS)}, got {a.level!r}")
        if type(a.motor) is not int or not 1 <= a.motor <= self.n_motors:
            raise ValueError(f"Alert.motor: expected an integer in 1..{self.n_motors}, got {a.motor!r}")
        ns = self._ns(a.t_s)
        if ns is None:
            return
        msg = {
            "timestamp": _stamp(ns), "level": level, "message": str(a.text)[: self._limits.max_string_chars],
            "name": f"mavhealth/motor{a.motor}", "file": "", "line": 0,
        }
        self._add(self._alert_channel, ns, _encode(msg, self._limits))

    def notice(self, n) -> None:
        """A state of the link (events.Notice) as a foxglove.Log WARNING on /mavhealth/alert, named
        ``mavhealth/link``."""
        if self._closed:
            self._raise_closed("notice")
        ns = self._ns(n.t_s)
        if ns is None:
            return
        msg = {"timestamp": _stamp(ns), "level": FOXGLOVE_LOG_LEVELS["warning"],
               "message": str(n.text)[: self._limits.max_string_chars], "name": "mavhealth/link", "file": "",
               "line": 0}
        self._add(self._alert_channel, ns, _encode(msg, self._limits))

    def message(self, m: InputMessage) -> None:
        """Writes an input message on /mavlink/<name>, creating the channel on first sight."""
        if self._closed:
            self._raise_closed("message")
        ns = self._ns(m.t_s)  # first: a message we drop must not define its channel's schema
        if ns is None:
            return
        channel = self._mavlink.get(m.name) if type(m.name) is str else None
        if channel is None:
            channel = self._new_mavlink_channel(m.name, m.fields)
            if channel is None:
                return
        fields = m.fields if isinstance(m.fields, dict) else {}
        data = None
        if (channel.fast_keys is not None and tuple(fields) == channel.fast_keys
                and tuple(map(type, fields.values())) == channel.fast_types):
            data = self._encode_fast(channel, ns, fields)
        if data is None:
            data = self._encode_coerced(channel, ns, fields)
        self._add(channel.channel_id, ns, data)

    def close(self, summary: dict | None = None, *, aborted_by: str = "") -> None:
        """Writes the summary (if given) and the counts, finishes the MCAP; a second call does nothing.

        ``aborted_by`` names the exception that ended the run (``__exit__`` passes it); it is written
        in the ``mavhealth.counts`` metadata as ``aborted_by``, and the summary's ``interrupted``
        (the signal that ended the run) as ``interrupted``.
        """
        if self._closed:
            return
        if summary is not None and not isinstance(summary, dict):
            raise ValueError(f"summary: expected a dict, got {type(summary).__name__}")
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
            meta["interrupted"] = _utf8_safe(str(interrupted)) if interrupted else ""
            self._writer.add_metadata("mavhealth.counts", meta)
            self._writer.finish()
        except OSError as exc:
            raise OutputError(self.name, f"cannot finish the MCAP file: {exc}") from exc
        finally:
            self._release()

    # -- internals --------------------------------------------------------------------------------

    def _raise_closed(self, what: str) -> None:
        raise ValueError(f"{self!r}: {what}() after close()")

    def _encode_fast(self, channel: _MavlinkChannel, ns: int, fields: dict) -> bytes | None:
        """A message shaped like its channel's first one, or None if it needs the coercing path
        (NaN/inf, an over-long string)."""
        if channel.template is not None:
            total = sum(fields.values())
            if total - total != 0:  # NaN/inf somewhere (or an overflow to inf)
                return None
            sec, nsec = divmod(ns, 1_000_000_000)
            return (channel.template % (sec, nsec, *fields.values())).encode()
        limit = self._limits.max_string_chars
        for key in channel.str_keys:
            if len(fields[key]) > limit:
                return None
        try:
            return _encode_strict({"timestamp": _stamp(ns), **fields}).encode()
        except ValueError:
            return None

    def _encode_coerced(self, channel: _MavlinkChannel, ns: int, fields: dict) -> bytes:
        """Every field through its coercer (see the module doc); missing ones are left out."""
        out = {"timestamp": _stamp(ns)}
        get = fields.get
        for key, out_key, coerce in channel.plan:
            value = coerce(get(key))  # a missing field → None → omitted, counted by the coercer
            if value is not _OMIT:
                out[out_key] = value
        if len(fields) > len(channel.plan):
            extra = sum(1 for k in fields if k not in channel.known_keys)
            if extra:
                self._counts.add("fields_dropped", extra)
        return _encode(out, self._limits)

    def _finite_only(self, keys: tuple[str, ...], values: tuple[float, ...]) -> dict:
        out = {k: v for k, v in zip(keys, values, strict=True) if math.isfinite(v)}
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
            self._writer.add_message(channel_id, ns, data, ns)
            if self._pending == 0:
                self._chunk_first_ns = ns
            self._pending += 1
            self._maybe_flush(ns)
        except OSError as exc:
            raise OutputError(self.name, str(exc)) from exc
        if ns > self._last_ns:
            self._last_ns = ns

    def _maybe_flush(self, ns: int) -> None:
        """Finishes the chunk in progress and hands it to the OS when it spans ``flush_every_log_s`` of
        log time or the last flush is ``flush_every_s`` of wall time old; fsyncs at most every
        ``fsync_every_s`` (see "Crash safety" in the module doc)."""
        log_ns = self._flush_log_ns
        due = log_ns is not None and ns - self._chunk_first_ns >= log_ns
        if not due and self._flush_wall_s is not None:
            now = time.monotonic()
            due = now - self._flushed_at >= self._flush_wall_s
        if due:
            self._flush()

    def flush(self) -> None:
        """Writes the chunk in progress and flushes the file now (fsync'd at most every
        ``fsync_every_s``); ``OSError`` is raised as :class:`~mavhealth.errors.OutputError`."""
        if self._closed:
            self._raise_closed("flush")
        try:
            self._flush()
        except OSError as exc:
            raise OutputError(self.name, str(exc)) from exc

    def _flush(self) -> None:
        self._writer.flush()  # finishes the chunk (if it holds a message) and flushes the stream
        self._pending = 0
        now = self._flushed_at = time.monotonic()
        if self._fsync_wall_s is not None and now - self._fsynced_at >= self._fsync_wall_s:
            self._fsynced_at = now
            fileno = getattr(self._stream, "fileno", None)
            try:
                fd = fileno() if fileno is not None else None
            except (OSError, ValueError):  # BytesIO and other streams without a descriptor
                fd = None
            if fd is not None:
                os.fsync(fd)

    def _register(self, topic: str, schema: dict) -> int:
        schema_id = self._writer.register_schema(
            name=schema["title"], encoding="jsonschema", data=json.dumps(schema).encode()
        )
        return self._writer.register_channel(topic=topic, message_encoding="json", schema_id=schema_id)

    def _loe_schema(self) -> dict:
        props: dict = {"timestamp": _TIME_SCHEMA}
        for i, key in enumerate(self._loe_keys, 1):
            props[key] = {**_NUMBER, "description": f"loss of effectiveness of motor {i} (0 healthy, 1 dead)"}
        for i, key in enumerate(self._std_keys, 1):
            props[key] = {**_NUMBER, "description": f"standard deviation of loe{i}"}
        for i, key in enumerate(self._step_keys, 1):
            props[key] = {**_NUMBER, "description": f"the filter's estimate of motor {i} at this step "
                          f"(= loe{i} on the fast basis; loe{i} is the 10 s median on the steady basis)"}
        props["adapt"] = {**_NUMBER, "description": "adaptive factor of the filter"}
        props["gate"] = {"type": "string", "enum": list(GATE_STATES)}
        props["gate_code"] = {"type": "integer", "enum": list(GATE_CODES.values()),
                              "description": "0 disarmed, 1 ground, 2 airborne"}
        props["nis"] = {**_NUMBER, "description": "normalised innovation squared"}
        props["degraded"] = {"type": "boolean", "description": "the filter diverged and was restarted"}
        props["basis"] = {"type": "string", "enum": list(BASES), "description":
                          "what loeN is: the filter's estimate (fast) or its 10 s median (steady)"}
        for i, key in enumerate(self._judged_keys, 1):
            props[key] = {"type": "boolean", "description": f"motor {i} is judged at this step; where "
                          f"false, loe{i} and loe{i}_std are left out and loe{i}_not_judged says why"}
        for i, key in enumerate(self._reason_keys, 1):
            props[key] = {"type": "string", "maxLength": self._limits.max_string_chars,
                          "description": f"why motor {i} is not judged (only where loe{i}_judged is false)"}
        return {"title": "mavhealth.Loe", "description": "Per-motor loss of effectiveness estimate; "
                "a number that is not finite, or the LOE of a motor not judged, is left out of its message",
                "type": "object", "properties": props,
                "required": ["timestamp", "gate", "gate_code", "degraded", "basis", *self._judged_keys]}

    def _state_schema(self) -> dict:
        props: dict = {"timestamp": _TIME_SCHEMA}
        props.update((name, _NUMBER) for name in STATE_FIELDS)
        return {"title": "mavhealth.State", "description": "Estimated vehicle state (NED, Euler, rates); "
                "a number that is not finite is left out of its message",
                "type": "object", "properties": props, "required": ["timestamp"]}

    def _new_mavlink_channel(self, name: object, fields: object) -> _MavlinkChannel | None:
        limits = self._limits
        if (type(name) is not str or len(name) > limits.max_field_name_chars
                or _NAME_RE.fullmatch(name) is None):
            if self._counts.values["bad_names"] == 0:
                log.warning("%r: dropping input messages with unusable name %r; counting", self, name)
            self._counts.add("bad_names")
            return None
        if len(self._mavlink) >= limits.max_mavlink_channels:
            if not self._dropped_names:
                log.warning("%r: more than %d MAVLink message types; not logging %s nor any further type",
                            self, limits.max_mavlink_channels, name)
            if name not in self._dropped_names and len(self._dropped_names) < _MAX_DROPPED_NAMES_TRACKED:
                self._dropped_names.add(name)
                self._counts.add("mavlink_types_dropped")
            self._counts.add("mavlink_messages_dropped")
            return None
        if not isinstance(fields, dict):
            fields = {}
        props: dict = {"timestamp": _TIME_SCHEMA}
        plan: list[tuple[str, str, object]] = []
        dropped = 0
        for key, value in fields.items():
            if (type(key) is not str or not key or len(key) > limits.max_field_name_chars
                    or key in _SKIPPED_FIELDS or len(plan) >= limits.max_fields):
                dropped += key not in _SKIPPED_FIELDS
                continue
            out_key = _RENAMED_FIELDS.get(key, key)
            if out_key in props:  # a renamed field colliding with a real one
                dropped += 1
                continue
            kind = _kind(value)
            props[out_key] = _field_schema(kind, limits)
            plan.append((key, out_key, self._coercer.by_kind[kind]))
        if dropped:
            self._counts.add("fields_dropped", dropped)
        all_planned = len(plan) == len(fields)
        schema = {"title": f"mavlink.{name}",
                  "description": f"MAVLink {name} as received, typed from its first message; a value "
                  "that is not finite or not of its field's type is left out of its message",
                  "type": "object", "properties": props, "required": ["timestamp"]}
        try:
            channel_id = self._register(MAVLINK_TOPIC_PREFIX + name, schema)
        except OSError as exc:
            raise OutputError(self.name, str(exc)) from exc
        channel = _MavlinkChannel(channel_id, plan, fields, all_planned)
        self._mavlink[name] = channel
        return channel

    def _write_summary(self, summary: dict) -> None:
        clean = _clean(summary, McapLimits(max_fields=10_000, max_array_items=1_000_000,
                                           max_string_chars=1_000_000))
        self._writer.add_metadata("mavhealth.summary",
                                  {_utf8_safe(k): _encode_strict(v) for k, v in clean.items()})
        self._writer.add_attachment(
            create_time=0, log_time=self._last_ns, name="summary.json", media_type="application/json",
            data=json.dumps(clean, indent=2, allow_nan=False).encode(),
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
