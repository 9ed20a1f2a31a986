"""The project's own small typed records, built from MAVLink messages at the boundary, and
:class:`Raw`, the message each was made of, as plain values.

Times are the vehicle's: ``t_boot_ms`` / ``t_boot_us`` since its boot. ``sysid``/``compid`` name the
sender. Tests build these by hand, without sockets or files.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Attitude:
    """ATTITUDE: Euler angles (rad) and body rates p, q, r (rad/s)."""

    t_boot_ms: int
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    rollspeed_rad_s: float
    pitchspeed_rad_s: float
    yawspeed_rad_s: float
    sysid: int = 1
    compid: int = 1


@dataclass(frozen=True, slots=True)
class LocalPosition:
    """LOCAL_POSITION_NED: position (m) and velocity (m/s), NED."""

    t_boot_ms: int
    n_m: float
    e_m: float
    d_m: float
    vn_m_s: float
    ve_m_s: float
    vd_m_s: float
    sysid: int = 1
    compid: int = 1


@dataclass(frozen=True, slots=True)
class ServoOutput:
    """SERVO_OUTPUT_RAW (port 0: channels 1–16): PWM in µs, 0 = not used."""

    t_boot_us: int
    pwm_us: tuple[int, ...]
    port: int = 0
    sysid: int = 1
    compid: int = 1


@dataclass(frozen=True, slots=True)
class Heartbeat:
    mav_type: int
    autopilot: int
    armed: bool
    system_status: int
    sysid: int = 1
    compid: int = 1


@dataclass(frozen=True, slots=True)
class ParamValue:
    name: str
    value: float
    sysid: int = 1
    compid: int = 1


@dataclass(frozen=True, slots=True)
class LandedState:
    """EXTENDED_SYS_STATE.landed_state (MAV_LANDED_STATE: 1 on ground, 2 in air, 3 takeoff, 4 landing)."""

    landed_state: int
    sysid: int = 1
    compid: int = 1


@dataclass(frozen=True, slots=True)
class Battery:
    """SYS_STATUS.voltage_battery in volts (None when the vehicle does not report it)."""

    voltage_v: float | None
    sysid: int = 1
    compid: int = 1


Record = Attitude | LocalPosition | ServoOutput | Heartbeat | ParamValue | LandedState | Battery


@dataclass(frozen=True, slots=True)
class Raw:
    """What a record was made of, for the log: every source yields ``(record, Raw)``. ``type`` is the
    message's type name (a MAVLink message, a DataFlash message type, a ULog topic or ``parameter``;
    ``HEARTBEAT`` for the heartbeats a log reader makes), ``fields`` its fields as plain Python values,
    in the message's order (a MAVLink message's ``to_dict()`` less ``mavpackettype``)."""

    type: str
    fields: dict


class MessageRaw(Raw):
    """A :class:`Raw` of a decoded message whose fields are taken (``to_dict()`` less ``mavpackettype``)
    only when asked for: a run that records no inputs never asks, and that was a dict per message."""

    __slots__ = ("_msg", "_fields")

    def __init__(self, msg):  # noqa: D107 — Raw is frozen: its attributes are set through object
        object.__setattr__(self, "type", msg.get_type())
        object.__setattr__(self, "_msg", msg)
        object.__setattr__(self, "_fields", None)

    @property
    def fields(self) -> dict:
        fields = self._fields
        if fields is None:
            fields = self._msg.to_dict()
            fields.pop("mavpackettype", None)
            object.__setattr__(self, "_fields", fields)
        return fields

    def __repr__(self) -> str:
        return f"Raw(type={self.type!r}, fields={self.fields!r})"
