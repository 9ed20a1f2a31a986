"""What the MCAP holds: its topics, their JSON schemas (``jsonschema`` encoding, compact JSON messages)
and the constants other modules read them by.

Which topics a file has depends on the sink's ``record`` setting (:data:`RECORD_MODES`): ``none``
(the default) writes only mavhealth's own ``/mavhealth/*`` channels — the inputs are in the source log
already and were a third of the file; ``used`` adds a channel for each input type mavhealth makes its
records from (:data:`USED_INPUTS`); ``all`` one for every input message type the sink is handed. The
setting is in the ``mavhealth`` metadata as ``record``. An input channel is named by what the input is
(:data:`INPUT_TOPIC_PREFIXES`; the sink's ``input_kind``): ``/mavlink/<NAME>`` for a link or a tlog,
``/dataflash/<TYPE>`` for an ArduPilot DataFlash log, ``/ulog/<topic>`` for a PX4 ULog — a DataFlash
record is not a MAVLink message and is not filed as one.

``/mavhealth/loe`` (schema ``mavhealth.Loe``)
    Flat numeric fields so Foxglove's Plot panel finds them by path (``/mavhealth/loe.loe1``):
    ``loe1 … loeN``, ``loe1_std … loeN_std``, ``loe1_step … loeN_step`` (the filter's estimate at this
    step: equal to ``loeN`` on the fast basis, the unsmoothed value beside the 10 s median on the
    steady one), ``adapt``, ``gate`` (string), ``gate_code`` (0 disarmed, 1 ground, 2 airborne: the
    plottable form of ``gate``), ``nis``, ``degraded``, ``basis`` (``fast`` / ``steady``),
    ``loe1_judged … loeN_judged`` (booleans), ``loe1_not_judged … loeN_not_judged`` (the reason, only
    where that motor is not judged) and ``timestamp``. The numbers are display values rounded to
    :data:`DISPLAY_DECIMALS` (6) decimals: 1e-6 of LOE, σ, adaptive factor and NIS, far below what the
    filter resolves. Where a motor is not judged
    (:attr:`Estimate.not_judged`, its LOE is not finite, or on the ground before it was ever judged in
    flight: :class:`~mavhealth.sinks.summary.JudgedTracker`) its ``loeN`` and ``loeN_std`` are left out
    — the null of the summary, see "Non-finite numbers" below — and ``loeN_judged`` is false.
``/mavhealth/state`` (schema ``mavhealth.State``)
    The 12 values of :attr:`Estimate.state` by name (``n_m`` … ``yaw_rate_rad_s``) + ``timestamp``,
    rounded to 6 decimals as on ``/mavhealth/loe`` (1 µm, 1 µrad, 1 µm/s, 1 µrad/s: the filter's
    estimate of the state, for display).
``/mavhealth/alert`` (schema ``foxglove.Log``, so Foxglove's Log panel shows it)
    Our levels map to foxglove's: ``ok`` → 2 INFO, ``warning`` → 3 WARNING, ``critical`` → 4 ERROR.
    foxglove.Log has no CRITICAL; ERROR is the closest. FATAL would suggest that the logger itself
    died, which it did not. ``name`` is ``mavhealth/motor<N>``, ``message`` the alert's text, ``file``
    is empty and ``line`` 0 (they name source code in foxglove's sense; we have none to name).
``/mavlink/<MESSAGE>`` (schema ``mavlink.<MESSAGE>``)
    One channel per MAVLink message type, created on first sight, its schema typed from that first
    message's fields (:mod:`~mavhealth.sinks.mcap.channels`); only with ``record`` ``used`` or ``all``.
    The values are the input's, never rounded.
``/dataflash/<TYPE>`` (schema ``dataflash.<TYPE>``), ``/ulog/<topic>`` (schema ``ulog.<topic>``)
    The same for a DataFlash log's message types (``/dataflash/ATT``, ``/dataflash/RCOU``) and a ULog's
    topics (``/ulog/vehicle_attitude``, ``/ulog/actuator_outputs``, ``/ulog/parameter``: the parameters,
    initial and changed). The heartbeats the DataFlash reader makes from the log's arming state (there
    is no HEARTBEAT record in a DataFlash log) are ``/dataflash/HEARTBEAT``, each with
    ``synthesised_from`` saying what it was made of.

Times: ``log_time`` = ``publish_time`` = the event's vehicle boot time in ns,
``int(round(t_s * 1e9))`` clipped to ``[0, 2**64 - 1]``; ``timestamp`` is the same instant as
``{sec, nsec}``. We never reorder, so a channel is monotone wherever its input is.

Non-finite numbers: NaN/inf are not JSON. Foxglove's JSON-Schema reader accepts only a single
string ``type`` per field (``["number", "null"]`` makes it reject the whole channel: "Unsupported
type"), so a nullable number cannot be declared. Instead a number that is not finite is *left out*
of its message (such fields are not ``required``), which the schema allows and which the Plot panel
shows as a gap, as it would a null. An array with a non-finite element is left out whole (its
positions matter).
"""

from __future__ import annotations

from mavhealth.events import GATE_STATES

LOE_TOPIC = "/mavhealth/loe"
STATE_TOPIC = "/mavhealth/state"
ALERT_TOPIC = "/mavhealth/alert"
MAVLINK_TOPIC_PREFIX = "/mavlink/"
# what the inputs are (the sink's input_kind) → the prefix of their topics; the kind is also the schema
# name's prefix (mavlink.ATTITUDE, dataflash.ATT, ulog.vehicle_attitude)
INPUT_TOPIC_PREFIXES = {"mavlink": MAVLINK_TOPIC_PREFIX, "dataflash": "/dataflash/", "ulog": "/ulog/"}
INPUT_KINDS = tuple(INPUT_TOPIC_PREFIXES)
_INPUT_WHAT = {"mavlink": "MAVLink {} as received", "dataflash": "DataFlash {} record as read from the log",
               "ulog": "ULog topic {} as read from the log"}

STATE_FIELDS = (
    "n_m", "e_m", "d_m",
    "roll_rad", "pitch_rad", "yaw_rad",
    "vn_m_s", "ve_m_s", "vd_m_s",
    "roll_rate_rad_s", "pitch_rate_rad_s", "yaw_rate_rad_s",
)
GATE_CODES = {gate: code for code, gate in enumerate(GATE_STATES)}  # disarmed 0, ground 1, airborne 2
BASES = ("fast", "steady")
FOXGLOVE_LOG_LEVELS = {"ok": 2, "warning": 3, "critical": 4}  # INFO, WARNING, ERROR (see module doc)
DISPLAY_DECIMALS = 6  # /mavhealth/loe and /mavhealth/state numbers are rounded to this (see module doc)

RECORD_MODES = ("none", "used", "all")  # which input messages get a /mavlink channel (see module doc)
# The input types mavhealth makes records from, by the name the sources give them (events.InputMessage
# .name): MAVLink (mavhealth.ingest.decode.USED; tests/test_mcap_record.py checks this covers it),
# DataFlash (mavhealth.ingest.dataflash: ATT with RATE or IMU, RCOU, XKF1/NKF1/EKF1, BAT/CURR, PARM,
# ARM, EV, and the HEARTBEAT it makes) and ULog (mavhealth.ingest.ulog topics). The session hands the
# sink only messages the monitor made a record of, so with today's sources ``used`` and ``all`` record
# the same types; ``all`` also keeps a type that is not listed here.
USED_INPUTS = frozenset({
    "ATTITUDE", "LOCAL_POSITION_NED", "SERVO_OUTPUT_RAW", "HEARTBEAT", "PARAM_VALUE", "EXTENDED_SYS_STATE",
    "SYS_STATUS",
    "ATT", "RATE", "IMU", "RCOU", "XKF1", "NKF1", "EKF1", "BAT", "CURR", "PARM", "ARM", "EV",
    "vehicle_attitude", "vehicle_local_position", "actuator_outputs", "actuator_motors",
    "vehicle_land_detected", "battery_status", "parameter", "vehicle_status", "actuator_armed",
})

TIME_SCHEMA = {
    "type": "object",
    "title": "time",
    "description": "Vehicle boot time of the event (also the message's log time)",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
    },
    "required": ["sec", "nsec"],
}
NUMBER = {"type": "number"}

# foxglove.Log as foxglove publishes it (schemas/jsonschema/Log.json), without the newer optional
# message_id / lineage fields, which we do not fill.
FOXGLOVE_LOG_SCHEMA = {
    "title": "foxglove.Log",
    "description": "A log message",
    "type": "object",
    "properties": {
        "timestamp": {**TIME_SCHEMA, "description": "Timestamp of log message"},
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


class LoeKeys:
    """The per-motor field names of ``/mavhealth/loe`` for ``n_motors`` motors, in schema order."""

    __slots__ = ("loe", "std", "step", "judged", "reason")

    def __init__(self, n_motors: int):
        motors = range(1, n_motors + 1)
        self.loe = tuple(f"loe{i}" for i in motors)
        self.std = tuple(f"loe{i}_std" for i in motors)
        self.step = tuple(f"loe{i}_step" for i in motors)
        self.judged = tuple(f"loe{i}_judged" for i in motors)
        self.reason = tuple(f"loe{i}_not_judged" for i in motors)


def loe_schema(keys: LoeKeys, max_string_chars: int) -> dict:
    """``mavhealth.Loe`` (see the module doc); a reason is at most ``max_string_chars`` long."""
    props: dict = {"timestamp": TIME_SCHEMA}
    for i, key in enumerate(keys.loe, 1):
        props[key] = {**NUMBER, "description": f"loss of effectiveness of motor {i} (0 healthy, 1 dead)"}
    for i, key in enumerate(keys.std, 1):
        props[key] = {**NUMBER, "description": f"standard deviation of loe{i}"}
    for i, key in enumerate(keys.step, 1):
        props[key] = {**NUMBER, "description": f"the filter's estimate of motor {i} at this step "
                      f"(= loe{i} on the fast basis; loe{i} is the 10 s median on the steady basis)"}
    props["adapt"] = {**NUMBER, "description": "adaptive factor of the filter"}
    props["gate"] = {"type": "string", "enum": list(GATE_STATES)}
    props["gate_code"] = {"type": "integer", "enum": list(GATE_CODES.values()),
                          "description": "0 disarmed, 1 ground, 2 airborne"}
    props["nis"] = {**NUMBER, "description": "normalised innovation squared"}
    props["degraded"] = {"type": "boolean", "description": "the filter diverged and was restarted"}
    props["basis"] = {"type": "string", "enum": list(BASES), "description":
                      "what loeN is: the filter's estimate (fast) or its 10 s median (steady)"}
    for i, key in enumerate(keys.judged, 1):
        props[key] = {"type": "boolean", "description": f"motor {i} is judged at this step; where "
                      f"false, loe{i} and loe{i}_std are left out and loe{i}_not_judged says why"}
    for i, key in enumerate(keys.reason, 1):
        props[key] = {"type": "string", "maxLength": max_string_chars,
                      "description": f"why motor {i} is not judged (only where loe{i}_judged is false)"}
    return {"title": "mavhealth.Loe", "description": "Per-motor loss of effectiveness estimate; "
            "numbers rounded to 6 decimals; a number that is not finite, or the LOE of a motor not judged, "
            "is left out of its message",
            "type": "object", "properties": props,
            "required": ["timestamp", "gate", "gate_code", "degraded", "basis", *keys.judged]}


def state_schema() -> dict:
    """``mavhealth.State``: the 12 state values by name."""
    props: dict = {"timestamp": TIME_SCHEMA}
    props.update((name, NUMBER) for name in STATE_FIELDS)
    return {"title": "mavhealth.State", "description": "Estimated vehicle state (NED, Euler, rates); "
            "numbers rounded to 6 decimals; a number that is not finite is left out of its message",
            "type": "object", "properties": props, "required": ["timestamp"]}


def field_schema(kind: str, max_string_chars: int, max_array_items: int) -> dict:
    """The schema of a ``/mavlink`` field of ``kind`` (``number``, ``integer``, ``boolean``, ``string``,
    ``array``: :func:`~mavhealth.sinks.mcap.sanitise.kind`)."""
    if kind == "string":
        return {"type": "string", "maxLength": max_string_chars}
    if kind == "array":
        return {"type": "array", "items": NUMBER, "maxItems": max_array_items}
    return {"type": kind}


def input_schema(name: str, props: dict, input_kind: str = "mavlink") -> dict:
    """``<input_kind>.<name>`` (``mavlink.ATTITUDE``, ``dataflash.ATT``, ``ulog.vehicle_attitude``) with
    the field schemas ``props`` (``timestamp`` first)."""
    return {"title": f"{input_kind}.{name}",
            "description": _INPUT_WHAT[input_kind].format(name) + ", typed from its first message; a value "
            "that is not finite or not of its field's type is left out of its message",
            "type": "object", "properties": props, "required": ["timestamp"]}


mavlink_schema = input_schema  # its name before DataFlash and ULog inputs had channels of their own
