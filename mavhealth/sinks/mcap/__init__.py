"""The MCAP log sink: estimates, alerts, state and, when asked (``record``), the raw input messages, in a
file Foxglove opens.

- :mod:`~mavhealth.sinks.mcap.writer`: :class:`McapSink`, the sink's life cycle (open, write, close);
- :mod:`~mavhealth.sinks.mcap.schemas`: the topics and their JSON schemas (the file's layout), the
  ``record`` settings (:data:`RECORD_MODES`, :data:`USED_INPUTS`), the input kinds
  (:data:`INPUT_TOPIC_PREFIXES`);
- :mod:`~mavhealth.sinks.mcap.encode`: the ``/mavhealth`` messages as JSON bytes (:class:`EventEncoder`,
  shared with the live Foxglove server);
- :mod:`~mavhealth.sinks.mcap.sanitise`: untrusted values made JSON-safe, :class:`McapLimits`;
- :mod:`~mavhealth.sinks.mcap.channels`: the input channels (``/mavlink/<NAME>``, ``/dataflash/<TYPE>``,
  ``/ulog/<topic>``);
- :mod:`~mavhealth.sinks.mcap._chunks`: when chunks are flushed and fsync'd (crash safety);
- :mod:`~mavhealth.sinks.mcap._file`: the MCAP records themselves (a lean writer: why, there).
"""

from mavhealth.sinks.mcap._chunks import FLUSH_EVERY_LOG_S, FLUSH_EVERY_S, FSYNC_EVERY_S
from mavhealth.sinks.mcap.encode import EventEncoder
from mavhealth.sinks.mcap.sanitise import McapLimits, time_ns
from mavhealth.sinks.mcap.schemas import (
    ALERT_TOPIC,
    BASES,
    FOXGLOVE_LOG_LEVELS,
    FOXGLOVE_LOG_SCHEMA,
    GATE_CODES,
    INPUT_KINDS,
    INPUT_TOPIC_PREFIXES,
    LOE_TOPIC,
    MAVLINK_TOPIC_PREFIX,
    RECORD_MODES,
    STATE_FIELDS,
    STATE_TOPIC,
    USED_INPUTS,
)
from mavhealth.sinks.mcap.writer import McapSink

__all__ = ["ALERT_TOPIC", "BASES", "FLUSH_EVERY_LOG_S", "FLUSH_EVERY_S", "FOXGLOVE_LOG_LEVELS",
           "FOXGLOVE_LOG_SCHEMA", "FSYNC_EVERY_S", "GATE_CODES", "INPUT_KINDS", "INPUT_TOPIC_PREFIXES",
           "LOE_TOPIC", "MAVLINK_TOPIC_PREFIX", "RECORD_MODES", "STATE_FIELDS", "STATE_TOPIC", "USED_INPUTS",
           "EventEncoder", "McapLimits", "McapSink", "time_ns"]
