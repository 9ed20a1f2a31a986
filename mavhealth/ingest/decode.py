"""pymavlink messages → the project's records (:mod:`mavhealth.ingest.records`).

:func:`decode` returns a record, ``None`` for a message type we do not use, or raises
:class:`BadMessage` for one we use whose fields are unusable (NaN or infinite values, a time that
cannot be one). The caller counts those under ``input.bad`` and goes on. :func:`raw_of` is the
message itself as a :class:`~mavhealth.ingest.records.Raw`: what the record was made of.
"""

from __future__ import annotations

import math
from operator import attrgetter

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


_SERVO_8 = attrgetter(*(f"servo{i}_raw" for i in range(1, 9)))
_SERVO_16 = attrgetter(*(f"servo{i}_raw" for i in range(1, 17)))


def _finite(msg_type: str, **fields: float) -> None:
    for name, v in fields.items():
        if not math.isfinite(v):
            raise BadMessage(f"{msg_type}.{name}: expected a finite number, got {v!r}")


def _all_finite(*values: float) -> bool:
    """True when every value is finite (their sum is: NaN or inf gives NaN in ``s - s``); False may also
    mean an overflow of finite values, which :func:`_finite` then tells apart."""
    s = sum(values)
    return s - s == 0.0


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
        roll, pitch, yaw = msg.roll, msg.pitch, msg.yaw
        p, q, r = msg.rollspeed, msg.pitchspeed, msg.yawspeed
        if not _all_finite(roll, pitch, yaw, p, q, r):
            _finite(t, roll=roll, pitch=pitch, yaw=yaw, rollspeed=p, pitchspeed=q, yawspeed=r)
        return Attitude(int(msg.time_boot_ms), float(roll), float(pitch), float(yaw), float(p), float(q),
                        float(r), **src)
    if t == "LOCAL_POSITION_NED":
        x, y, z, vx, vy, vz = msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz
        if not _all_finite(x, y, z, vx, vy, vz):
            _finite(t, x=x, y=y, z=z, vx=vx, vy=vy, vz=vz)
        return LocalPosition(int(msg.time_boot_ms), float(x), float(y), float(z), float(vx), float(vy),
                             float(vz), **src)
    if t == "SERVO_OUTPUT_RAW":
        try:  # the dialect's: 16 outputs (MAVLink 2 extensions), 8 in MAVLink 1's message
            values = _SERVO_16(msg) if hasattr(msg, "servo16_raw") else _SERVO_8(msg)
        except AttributeError:  # a message lacking an output field (a hand-made one): 0
            n = 16 if hasattr(msg, "servo16_raw") else 8
            values = tuple(getattr(msg, f"servo{i}_raw", 0) for i in range(1, n + 1))
        pwm = tuple(map(int, values)) if None not in values else tuple(int(v or 0) for v in values)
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
