"""Untrusted values made JSON-safe for the MCAP: times to ns, names checked, field values coerced to
their channel's schema, everything bounded (:class:`McapLimits`) and what had to change counted.

Untrusted values (``InputMessage``): a later value of another type than the first message's is
coerced where that is exact (an int for a number field, a whole float for an integer field, 0/1 for a
boolean, anything for a string field via ``str``) and counted as ``fields_coerced``; otherwise it is
left out and counted as ``fields_omitted`` (so are fields missing from a message). A number that is
not finite is left out (``non_finite_omitted``; see "Non-finite numbers" in
:mod:`~mavhealth.sinks.mcap.schemas`). A first value of ``None`` types its field as a number. A field
named ``timestamp`` (OPEN_DRONE_ID_*) is renamed ``msg_timestamp``; ``mavpackettype`` (pymavlink's
``to_dict`` adds it) is dropped, the topic already says it. An event whose time is NaN/inf/not a
number is dropped and counted (``bad_times``).
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass

from mavhealth.errors import ConfigError

MAX_NS = 2**64 - 1
NAME_RE = re.compile(r"[A-Za-z0-9_]+")  # a MAVLink message name we make a topic of
RENAMED_FIELDS = {"timestamp": "msg_timestamp"}
SKIPPED_FIELDS = frozenset({"mavpackettype"})

# One encoder for the whole package: json.dumps(obj, separators=...) builds a new encoder per call.
# ASCII output: a lone surrogate (undecodable bytes decoded with surrogateescape) stays encodable.
encode_strict = json.JSONEncoder(separators=(",", ":"), allow_nan=False).encode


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
    return 0 if ns < 0 else (MAX_NS if ns > MAX_NS else ns)


def utf8_safe(text: str) -> str:
    """``text`` that encodes as UTF-8 (MCAP strings are UTF-8): lone surrogates become escapes."""
    return text.encode("utf-8", "backslashreplace").decode("utf-8")


def stamp(ns: int) -> dict:
    sec, nsec = divmod(ns, 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def clean(value: object, limits: McapLimits, depth: int = 0) -> object:
    """Any value → something JSON can encode: NaN/inf → None, numpy scalars → Python, containers
    truncated, unknown objects → their (truncated) str."""
    if value is None or type(value) in (bool, int, str):
        return value[: limits.max_string_chars] if type(value) is str else value
    if isinstance(value, float):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, (bytes, bytearray)):
        return list(value[: limits.max_array_items])
    if depth < 4 and isinstance(value, (list, tuple)):
        return [clean(v, limits, depth + 1) for v in value[: limits.max_array_items]]
    if depth < 4 and isinstance(value, dict):
        items = list(value.items())[: limits.max_fields]
        return {str(k)[: limits.max_field_name_chars]: clean(v, limits, depth + 1) for k, v in items}
    item = getattr(value, "item", None)  # numpy scalar
    if callable(item) and depth < 4:
        try:
            return clean(item(), limits, depth + 1)
        except (TypeError, ValueError):
            pass
    return str(value)[: limits.max_string_chars]


def encode(obj: dict, limits: McapLimits) -> bytes:
    """Compact JSON; the common case is one C-speed call, a NaN or a numpy value takes a cleaning pass."""
    try:
        return encode_strict(obj).encode()
    except (ValueError, TypeError):
        return encode_strict(clean(obj, limits)).encode()


def kind(value: object) -> str:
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
            return kind(item())
        except (TypeError, ValueError):
            return "string"
    return "string"


class Counts:
    """What the sink had to drop, truncate, omit or coerce; all start at 0."""

    NAMES = (
        "bad_times", "bad_names", "mavlink_types_dropped", "mavlink_messages_dropped",
        "fields_dropped", "fields_coerced", "fields_omitted", "non_finite_omitted", "values_truncated",
    )

    def __init__(self) -> None:
        self.values = dict.fromkeys(self.NAMES, 0)

    def add(self, name: str, n: int = 1) -> None:
        self.values[name] += n


OMIT = object()  # a coercer's answer for "leave this field out of the message"


def _scalar(v: object) -> object:
    """A numpy scalar as the Python value it holds; anything else as it is."""
    item = getattr(v, "item", None)
    if callable(item):
        try:
            return item()
        except (TypeError, ValueError):
            return v
    return v


class Coercer:
    """Turns an untrusted field value into one of its channel's schema kind, or :data:`OMIT`
    (see the module doc); counts what it had to do."""

    def __init__(self, limits: McapLimits, counts: Counts):
        self._limits = limits
        self._counts = counts
        self.by_kind = {
            "number": self.number, "integer": self.integer, "boolean": self.boolean,
            "string": self.string, "array": self.array,
        }

    def _omit(self, why: str = "fields_omitted") -> object:
        self._counts.add(why)
        return OMIT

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
