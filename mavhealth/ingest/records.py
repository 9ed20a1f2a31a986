"""The project's own small typed records, built from MAVLink messages at the boundary, and
:class:`Raw`, the message each was made of, as plain values.

Times are the vehicle's: ``t_boot_ms`` / ``t_boot_us`` since its boot. ``sysid``/``compid`` name the
sender. Tests build these by hand, without sockets or files.
"""

from __future__ import annotations

from dataclasses import dataclass

# what each record was made of (its own module: compiled with the per-step ones, one made per message)
from .raw import MessageRaw, Raw  # noqa: F401 - re-exported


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

