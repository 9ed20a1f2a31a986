"""The input channels of one MCAP (``/mavlink/<NAME>``, ``/dataflash/<TYPE>`` or ``/ulog/<topic>``, by
what the input is: :data:`~mavhealth.sinks.mcap.schemas.INPUT_TOPIC_PREFIXES`): created on first sight of
a message type, their schema typed from that first message (see "Untrusted values" in
:mod:`~mavhealth.sinks.mcap.sanitise`), each later message encoded by a fast path or the coercing one,
within :class:`~.sanitise.McapLimits`.

Messages shaped like their channel's first one (same keys, same float/int types, all finite: most
telemetry) take a printf fast path that writes exactly what ``json`` would.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable

from mavhealth.errors import OutputError
from mavhealth.sinks.mcap.sanitise import (
    NAME_RE,
    OMIT,
    RENAMED_FIELDS,
    SKIPPED_FIELDS,
    Coercer,
    Counts,
    McapLimits,
    encode,
    encode_strict,
    kind,
    stamp,
)
from mavhealth.sinks.mcap.schemas import INPUT_TOPIC_PREFIXES, TIME_SCHEMA, field_schema, input_schema

log = logging.getLogger("mavhealth.sinks.mcap_log")  # its name before the split: the CLI prints it

MAX_DROPPED_NAMES_TRACKED = 1024
_FAST_KINDS = {float: "number", int: "integer", bool: "boolean", str: "string"}


class MavlinkChannel:
    """An input channel (``/mavlink/<NAME>``, ...): its id and the (input key, output key, coerce) plan
    from its schema.

    The fast path: when a message has exactly the first message's keys, in order, with exactly its
    value types (float, int, bool, str only), its dict is encoded as it is (strings over the limit and
    NaN/inf send it down the coercing path, which gives the same output less the non-finite fields)."""

    __slots__ = ("channel_id", "plan", "known_keys", "fast_keys", "fast_types", "str_keys", "template")

    def __init__(self, channel_id: int, plan: list[tuple[str, str, object]], first: dict, all_planned: bool):
        self.channel_id = channel_id
        self.plan = plan
        self.known_keys = frozenset(key for key, _, _ in plan) | SKIPPED_FIELDS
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


class MavlinkChannels:
    """The input channels of the sink ``owner`` (its ``repr`` and ``name`` go into logs and errors), named
    as ``input_kind`` says (``mavlink``, ``dataflash``, ``ulog``: the topic prefix and the schema name's).

    ``register(topic, schema)`` adds a channel to the file and returns its id; an ``OSError`` from it
    is raised as :class:`~mavhealth.errors.OutputError` naming ``owner.name``."""

    def __init__(self, owner, limits: McapLimits, counts: Counts, register: Callable[[str, dict], int],
                 input_kind: str = "mavlink"):
        self._kind = input_kind
        self._prefix = INPUT_TOPIC_PREFIXES[input_kind]
        self._owner = owner
        self._limits = limits
        self._counts = counts
        self._coercer = Coercer(limits, counts)
        self._register = register
        self._channels: dict[str, MavlinkChannel] = {}
        self._dropped_names: set[str] = set()

    def __len__(self) -> int:
        return len(self._channels)

    def encode(self, name: object, fields: object, ns: int) -> tuple[int, bytes] | None:
        """(channel id, message data) for a message ``name`` with ``fields`` at ``ns``, creating its
        channel on first sight; None if the message is dropped (an unusable name, too many types)."""
        channel = self._channels.get(name) if type(name) is str else None
        if channel is None:
            channel = self._new(name, fields)
            if channel is None:
                return None
        fields = fields if isinstance(fields, dict) else {}
        data = None
        if (channel.fast_keys is not None and tuple(fields) == channel.fast_keys
                and tuple(map(type, fields.values())) == channel.fast_types):
            data = self._encode_fast(channel, ns, fields)
        if data is None:
            data = self._encode_coerced(channel, ns, fields)
        return channel.channel_id, data

    def _encode_fast(self, channel: MavlinkChannel, ns: int, fields: dict) -> bytes | None:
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
            return encode_strict({"timestamp": stamp(ns), **fields}).encode()
        except ValueError:
            return None

    def _encode_coerced(self, channel: MavlinkChannel, ns: int, fields: dict) -> bytes:
        """Every field through its coercer (:class:`~.sanitise.Coercer`); missing ones are left out."""
        out = {"timestamp": stamp(ns)}
        get = fields.get
        for key, out_key, coerce in channel.plan:
            value = coerce(get(key))  # a missing field → None → omitted, counted by the coercer
            if value is not OMIT:
                out[out_key] = value
        if len(fields) > len(channel.plan):
            extra = sum(1 for k in fields if k not in channel.known_keys)
            if extra:
                self._counts.add("fields_dropped", extra)
        return encode(out, self._limits)

    def _new(self, name: object, fields: object) -> MavlinkChannel | None:
        limits = self._limits
        if (type(name) is not str or len(name) > limits.max_field_name_chars
                or NAME_RE.fullmatch(name) is None):
            if self._counts.values["bad_names"] == 0:
                log.warning("%r: dropping input messages with unusable name %r; counting", self._owner, name)
            self._counts.add("bad_names")
            return None
        if len(self._channels) >= limits.max_mavlink_channels:
            if not self._dropped_names:
                log.warning("%r: more than %d input message types; not logging %s nor any further type",
                            self._owner, limits.max_mavlink_channels, name)
            if name not in self._dropped_names and len(self._dropped_names) < MAX_DROPPED_NAMES_TRACKED:
                self._dropped_names.add(name)
                self._counts.add("mavlink_types_dropped")
            self._counts.add("mavlink_messages_dropped")
            return None
        if not isinstance(fields, dict):
            fields = {}
        props: dict = {"timestamp": TIME_SCHEMA}
        plan: list[tuple[str, str, object]] = []
        dropped = 0
        for key, value in fields.items():
            if (type(key) is not str or not key or len(key) > limits.max_field_name_chars
                    or key in SKIPPED_FIELDS or len(plan) >= limits.max_fields):
                dropped += key not in SKIPPED_FIELDS
                continue
            out_key = RENAMED_FIELDS.get(key, key)
            if out_key in props:  # a renamed field colliding with a real one
                dropped += 1
                continue
            value_kind = kind(value)
            props[out_key] = field_schema(value_kind, limits.max_string_chars, limits.max_array_items)
            plan.append((key, out_key, self._coercer.by_kind[value_kind]))
        if dropped:
            self._counts.add("fields_dropped", dropped)
        all_planned = len(plan) == len(fields)
        schema = input_schema(name, props, self._kind)
        try:
            channel_id = self._register(self._prefix + name, schema)
        except OSError as exc:
            raise OutputError(self._owner.name, str(exc)) from exc
        channel = MavlinkChannel(channel_id, plan, fields, all_planned)
        self._channels[name] = channel
        return channel
