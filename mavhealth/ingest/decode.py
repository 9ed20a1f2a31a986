"""pymavlink messages → the project's records (:mod:`mavhealth.ingest.records`).

:func:`decode` returns a record, ``None`` for a message type we do not use, or raises
:class:`BadMessage` for one we use whose fields are unusable (NaN or infinite values, a time that
cannot be one). The caller counts those under ``input.bad`` and goes on. :func:`raw_of` is the
message itself as a :class:`~mavhealth.ingest.records.Raw`: what the record was made of.
"""

from __future__ import annotations

import math

from ..errors import BadMessage
from .records import (
    Attitude,
    Battery,
    Heartbeat,
    LandedState,
    LocalPosition,
    MessageRaw,
    ParamValue,
    Raw,
    Record,
    ServoOutput,
)

MAV_MODE_FLAG_SAFETY_ARMED = 128
USED = frozenset({"ATTITUDE", "LOCAL_POSITION_NED", "SERVO_OUTPUT_RAW", "HEARTBEAT", "PARAM_VALUE",
                  "EXTENDED_SYS_STATE", "SYS_STATUS"})


def _finite(msg_type: str, **fields: float) -> None:
    for name, v in fields.items():
        if not math.isfinite(v):
            raise BadMessage(f"{msg_type}.{name}: expected a finite number, got {v!r}")


def raw_of(msg) -> Raw:
    """A pymavlink message (MAVLink, or DataFlash from ``DFReader``) as plain values: its type name and
    its fields (``to_dict()`` less ``mavpackettype``, taken when first asked for)."""
    return MessageRaw(msg)


def decode(msg) -> Record | None:
    """One pymavlink message → a record (or None when the type is not used)."""
    t = msg.get_type()
    if t not in USED:
        return None
    src = {"sysid": msg.get_srcSystem(), "compid": msg.get_srcComponent()}
    if t == "ATTITUDE":
        _finite(t, roll=msg.roll, pitch=msg.pitch, yaw=msg.yaw, rollspeed=msg.rollspeed,
                pitchspeed=msg.pitchspeed, yawspeed=msg.yawspeed)
        return Attitude(int(msg.time_boot_ms), float(msg.roll), float(msg.pitch), float(msg.yaw),
                        float(msg.rollspeed), float(msg.pitchspeed), float(msg.yawspeed), **src)
    if t == "LOCAL_POSITION_NED":
        _finite(t, x=msg.x, y=msg.y, z=msg.z, vx=msg.vx, vy=msg.vy, vz=msg.vz)
        return LocalPosition(int(msg.time_boot_ms), float(msg.x), float(msg.y), float(msg.z),
                             float(msg.vx), float(msg.vy), float(msg.vz), **src)
    if t == "SERVO_OUTPUT_RAW":
        n = 16 if hasattr(msg, "servo16_raw") else 8
        pwm = tuple(int(getattr(msg, f"servo{i}_raw", 0) or 0) for i in range(1, n + 1))
        return ServoOutput(int(msg.time_usec), pwm, int(msg.port), **src)
    if t == "HEARTBEAT":
        return Heartbeat(int(msg.type), int(msg.autopilot),
                         bool(msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED), int(msg.system_status), **src)
    if t == "PARAM_VALUE":
        name = msg.param_id
        if isinstance(name, bytes):
            name = name.decode("ascii", "replace")
        name = name.rstrip("\x00")
        if not math.isfinite(msg.param_value):
            raise BadMessage(f"PARAM_VALUE {name}: expected a finite value, got {msg.param_value!r}")
        return ParamValue(name, float(msg.param_value), **src)
    if t == "EXTENDED_SYS_STATE":
        return LandedState(int(msg.landed_state), **src)
    # SYS_STATUS
    mv = int(msg.voltage_battery)
    return Battery(None if mv in (0, 65535) else mv / 1000.0, **src)
