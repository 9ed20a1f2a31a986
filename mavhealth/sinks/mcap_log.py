"""The MCAP log sink under its former module name: the names of :mod:`mavhealth.sinks.mcap`, re-exported
for the code that still imports them from here (a bench, tests, code outside the package)."""

from mavhealth.sinks.mcap import (
    ALERT_TOPIC,
    BASES,
    FLUSH_EVERY_LOG_S,
    FLUSH_EVERY_S,
    FOXGLOVE_LOG_LEVELS,
    FOXGLOVE_LOG_SCHEMA,
    FSYNC_EVERY_S,
    GATE_CODES,
    LOE_TOPIC,
    MAVLINK_TOPIC_PREFIX,
    STATE_FIELDS,
    STATE_TOPIC,
    McapLimits,
    McapSink,
    time_ns,
)

__all__ = ["ALERT_TOPIC", "BASES", "FLUSH_EVERY_LOG_S", "FLUSH_EVERY_S", "FOXGLOVE_LOG_LEVELS",
           "FOXGLOVE_LOG_SCHEMA", "FSYNC_EVERY_S", "GATE_CODES", "LOE_TOPIC", "MAVLINK_TOPIC_PREFIX",
           "STATE_FIELDS", "STATE_TOPIC", "McapLimits", "McapSink", "time_ns"]
