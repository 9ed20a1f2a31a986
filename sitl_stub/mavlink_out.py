"""MAVLink 2 output of the truth simulator: an ArduCopter-like vehicle on UDP/TCP links and in a tlog.

The vehicle is system 1, component 1 (MAV_COMP_ID_AUTOPILOT1), dialect ``ardupilotmega``, MAVLink 2. It
sends HEARTBEAT (1 Hz, fixed), SYS_STATUS and EXTENDED_SYS_STATE (1 Hz), ATTITUDE (50 Hz),
LOCAL_POSITION_NED (25 Hz) and SERVO_OUTPUT_RAW (25 Hz) by default. Every message goes out at a physics
step boundary; a stream's rate must divide the physics rate (400 Hz: 400/k Hz for an integer k).

Time: ``time_boot_ms`` / ``time_usec`` are 0 at the first step and follow simulation time exactly
(``step * 1e6 // physics_hz`` µs), never host time, so a run is a pure function of its configuration and
seed. Tlog records carry ``TLOG_EPOCH_US`` + that time (so they look like Unix µs, 2023-11-14T22:13:20Z
at the start).

Values: at a boundary where ATTITUDE, LOCAL_POSITION_NED or SERVO_OUTPUT_RAW is due, ``Simulator.sample()``
is called once and all of them share that sample (noisy reported Euler angles, body rates, NED position
and velocity; the PWM being applied). With the default rates the samples are the ones
``Simulator.iter_samples(duration, 50)`` yields. Changing rates changes which noise draws are reported,
never the flown trajectory (the simulator's noise and wind streams are separate).

Parameters: :func:`vehicle_parameters` -- ``ardupilot_params(vehicle)`` plus ``SERVOn_FUNCTION`` = 32+n
(ArduPilot's Motor1..MotorN) plus ``SIM_STUB`` = 1.0, by which a ground station or estimator recognises
this simulator (a real ArduPilot has no such parameter). With an airframe MOT_THST_HOVER is the true hover
fraction of the airframe flown. Anonymous (``--anonymous``) there is no ``SIM_STUB``: nothing in the
stream tells the simulator from an ArduCopter (HEARTBEAT says MAV_AUTOPILOT_ARDUPILOTMEGA, the messages
are ArduCopter's). All of them are sent as PARAM_VALUE (REAL32) once at the start, on
PARAM_REQUEST_LIST and on PARAM_REQUEST_READ (by index, or by name when the index is -1). They are
read-only: PARAM_SET is answered with the unchanged value.

Commands: COMMAND_LONG MAV_CMD_SET_MESSAGE_INTERVAL for the five streams (param2: interval µs, 0 = the
rate configured at start, -1 = off). An interval that is not a multiple of the physics step (2500 µs at
400 Hz) is rounded to the nearest one (at least one step, i.e. at most 400 Hz) and ACCEPTED -- as
ArduPilot, which approximates rates, a ground station asking for 3 Hz gets 400/133 Hz, not a refusal.
Unknown message ids (HEARTBEAT included) get MAV_RESULT_UNSUPPORTED, a negative interval other than -1 or
a non-finite one MAV_RESULT_DENIED, any other command MAV_RESULT_UNSUPPORTED. Messages addressed to
another system (or to a component other than 0/1) are ignored.

Board id (``board``, ``--board-uid``; :mod:`sitl_stub.board`): the vehicle announces its flight
controller's unique id as ArduPilot does. Its banner -- the STATUSTEXT (MAV_SEVERITY_INFO) board line
"sitl_stub 001A002F 30395113 33333539" -- and one AUTOPILOT_VERSION go out at boot (step 0, before the
parameters); the banner again on PARAM_REQUEST_LIST (before the parameters, as ArduPilot's
``handle_param_request_list``) and on MAV_CMD_DO_SEND_BANNER; AUTOPILOT_VERSION on MAV_CMD_REQUEST_MESSAGE
(param1 148), on MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES (param1 1; another value is FAILED, as
ArduPilot) and on the legacy AUTOPILOT_VERSION_REQUEST message, each command ACCEPTED (the ack before the
message). AUTOPILOT_VERSION: ``uid2`` the raw 12-byte id (``uid`` 0, as ArduPilot), ``flight_sw_version``
the simulator's own version (``sitl_stub.__version__``, FIRMWARE_VERSION_TYPE_DEV), capabilities
PARAM_FLOAT | MAVLINK2 (what the simulator does), everything else 0. Without a board none of this exists:
those commands stay UNSUPPORTED and the output is what it always was.

Links: everything the vehicle sends goes to every link and to the tlog, as one packet stream with one
sequence counter (replies to one ground station included, so no link sees gaps in the sequence). Incoming
messages are read without blocking from each link between steps; undecodable bytes are counted and
dropped, never fatal. Incoming messages are not written to the tlog, so a tlog without links depends
only on the configuration and the seed.

Importing this module sets ``MAVLINK20=1`` (for pymavlink's mavutil, which the links use) -- that is why
``sitl_stub/__init__.py`` does not import it: ``import sitl_stub`` stays free of pymavlink.
"""

from __future__ import annotations

import logging
import math
import os
import re
import socket
import struct
import time
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from typing import BinaryIO, Protocol

# pymavlink's mavutil picks MAVLink 1 or 2 from this variable when it is imported (and on set_dialect):
# it must be set before the import below. The packets themselves are built with the v20 dialect module
# imported explicitly, so they are MAVLink 2 even if mavutil was imported elsewhere before.
os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink2  # noqa: E402

from . import __version__ as _SIM_VERSION  # noqa: E402
from .board import BoardId  # noqa: E402
from .params import VehicleParams, ardupilot_params  # noqa: E402
from .sim import Sample, Simulator  # noqa: E402

__all__ = [
    "DEFAULT_RATES",
    "STREAMS",
    "TLOG_EPOCH_US",
    "Link",
    "MavlinkEmitter",
    "RunStats",
    "StreamRates",
    "TlogWriter",
    "VehicleStatus",
    "autopilot_version_message",
    "banner_messages",
    "build_messages",
    "due_messages",
    "mav_type_for",
    "open_link",
    "parse_connection",
    "vehicle_parameters",
]

log = logging.getLogger(__name__)

SYSID = 1
COMPID = mavlink2.MAV_COMP_ID_AUTOPILOT1
TLOG_EPOCH_US = 1_700_000_000 * 1_000_000
"""Tlog timestamp of simulation time 0 (2023-11-14T22:13:20Z), fixed so that tlogs are reproducible."""

HEARTBEAT_HZ = 1.0
BATTERY_MV = 16_000
COPTER_MODE_STABILIZE = 0
COPTER_MODE_LOITER = 5
_SENSORS = (mavlink2.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink2.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mavlink2.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink2.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | mavlink2.MAV_SYS_STATUS_SENSOR_GPS | mavlink2.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
            | mavlink2.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
            | mavlink2.MAV_SYS_STATUS_SENSOR_YAW_POSITION | mavlink2.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
            | mavlink2.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
            | mavlink2.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink2.MAV_SYS_STATUS_AHRS
            | mavlink2.MAV_SYS_STATUS_SENSOR_BATTERY)

_MAV_TYPES = {
    3: mavlink2.MAV_TYPE_TRICOPTER,
    4: mavlink2.MAV_TYPE_QUADROTOR,
    6: mavlink2.MAV_TYPE_HEXAROTOR,
    8: mavlink2.MAV_TYPE_OCTOROTOR,
    10: mavlink2.MAV_TYPE_DECAROTOR,
    12: mavlink2.MAV_TYPE_DODECAROTOR,
}
_MAX_SERVOS = 16  # SERVO_OUTPUT_RAW servo1..servo16 (9..16 are MAVLink 2 extensions)
_PARAM_NAME_RE = re.compile(r"[A-Z0-9_]{1,16}")  # MAVLink param_id: at most 16 chars
_MAX_MSGS_PER_POLL = 64  # per link and step: bounds what a flooding peer can make us do
_MAX_PENDING = 4096  # queued replies; beyond this requests are dropped (and counted)
_MAX_LAG_S = 0.5  # pacing: further behind host time than this, stop trying to catch up


# --- streams and rates --------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Stream:
    key: str  # name in --rates / StreamRates field prefix
    msg_name: str
    msg_id: int


STREAMS: tuple[_Stream, ...] = (
    _Stream("sys", "SYS_STATUS", mavlink2.MAVLINK_MSG_ID_SYS_STATUS),
    _Stream("ext", "EXTENDED_SYS_STATE", mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE),
    _Stream("att", "ATTITUDE", mavlink2.MAVLINK_MSG_ID_ATTITUDE),
    _Stream("pos", "LOCAL_POSITION_NED", mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED),
    _Stream("servo", "SERVO_OUTPUT_RAW", mavlink2.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW),
)
"""Streams whose rates are configurable, in the order they are sent within one step (after HEARTBEAT)."""

_SAMPLED = frozenset({"ATTITUDE", "LOCAL_POSITION_NED", "SERVO_OUTPUT_RAW"})
_BY_ID = {s.msg_id: s for s in STREAMS}
_ORDER = ("HEARTBEAT", *(s.msg_name for s in STREAMS))


@dataclass(frozen=True)
class StreamRates:
    """Rates (Hz) of the configurable streams; 0 switches a stream off. Each must be physics_hz / k."""

    att_hz: float = 50.0
    pos_hz: float = 25.0
    servo_hz: float = 25.0
    sys_hz: float = 1.0
    ext_hz: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v < 0:
                raise ValueError(f"StreamRates.{f.name}: expected a finite rate >= 0 Hz, got {v!r}")
            object.__setattr__(self, f.name, float(v))

    @classmethod
    def from_text(cls, text: str) -> StreamRates:
        """Parse ``"att=50,pos=25,servo=25"`` (any subset of att, pos, servo, sys, ext; others default)."""
        keys = [s.key for s in STREAMS]
        values: dict[str, float] = {}
        for item in (p.strip() for p in text.split(",")):
            if not item:
                continue
            name, sep, value = (a.strip() for a in item.partition("="))
            if not sep or name not in keys:
                raise ValueError(f"rates {item!r}: expected STREAM=HZ with STREAM one of {', '.join(keys)}")
            if name in values:
                raise ValueError(f"rates {item!r}: stream {name!r} given twice")
            try:
                hz = float(value)
            except ValueError:
                raise ValueError(f"rates {item!r}: rate {value!r} is not a number (expected Hz)") from None
            values[name] = hz
        try:
            return cls(**{f"{k}_hz": v for k, v in values.items()})
        except ValueError as e:
            raise ValueError(f"rates {text!r}: {e}") from None

    def periods(self, physics_hz: int) -> dict[str, int]:
        """Physics steps between messages per message name (0 = off); ValueError naming a bad rate."""
        out: dict[str, int] = {}
        for s in STREAMS:
            hz = getattr(self, f"{s.key}_hz")
            out[s.msg_name] = 0 if hz == 0 else _steps_for_rate(f"{s.key}={hz:g}", hz, physics_hz)
        return out


DEFAULT_RATES = StreamRates()


def _divisor_rates(physics_hz: int) -> str:
    """The integer rates dividing ``physics_hz``, for error messages."""
    return ", ".join(str(physics_hz // k) for k in range(1, physics_hz + 1)
                     if physics_hz % k == 0 and physics_hz // k >= 1)


def _steps_for_rate(what: str, hz: float, physics_hz: int) -> int:
    """Steps per message for ``hz``, or ValueError unless ``physics_hz / hz`` is an integer."""
    ratio = physics_hz / hz
    k = round(ratio)
    if k < 1 or abs(ratio - k) > 1e-9 * ratio:
        raise ValueError(f"rate {what}: expected a rate dividing the physics rate {physics_hz} Hz "
                         f"({physics_hz}/k Hz for an integer k, e.g. {_divisor_rates(physics_hz)}), "
                         f"got {hz:g}")
    return k


def due_messages(step: int, periods: Mapping[str, int], physics_hz: int = 400) -> tuple[str, ...]:
    """Names of the messages due at physics step ``step``, in sending order (pure).

    HEARTBEAT every ``physics_hz`` steps (1 Hz); a stream with period k (steps) at every multiple of k;
    period 0 means off. All streams are due at step 0.
    """
    due = []
    for name in _ORDER:
        k = int(physics_hz / HEARTBEAT_HZ) if name == "HEARTBEAT" else periods.get(name, 0)
        if k > 0 and step % k == 0:
            due.append(name)
    return tuple(due)


# --- message construction -----------------------------------------------------------------------------
def mav_type_for(n_motors: int) -> int:
    """MAV_TYPE of a multirotor with ``n_motors`` rotors (QUADROTOR, HEXAROTOR, OCTOROTOR, ...)."""
    try:
        return _MAV_TYPES[n_motors]
    except KeyError:
        raise ValueError(f"n_motors: expected one of {', '.join(map(str, _MAV_TYPES))} motors "
                         f"(a MAVLink multirotor type), got {n_motors!r}") from None


@dataclass(frozen=True)
class VehicleStatus:
    """What HEARTBEAT, SYS_STATUS and EXTENDED_SYS_STATE report besides time."""

    armed: bool
    on_ground: bool
    mav_type: int = mavlink2.MAV_TYPE_QUADROTOR


def build_messages(names: Sequence[str], t_boot_us: int, status: VehicleStatus,
                   sample: Sample | None) -> list[mavlink2.MAVLink_message]:
    """The MAVLink messages ``names`` at vehicle time ``t_boot_us`` (pure; nothing is packed or sent).

    ``sample`` is needed for ATTITUDE, LOCAL_POSITION_NED and SERVO_OUTPUT_RAW; SERVO_OUTPUT_RAW carries
    motor i's PWM in servo{i}_raw and 0 on unused channels (as ArduPilot).
    """
    t_ms = t_boot_us // 1000
    out: list[mavlink2.MAVLink_message] = []
    for name in names:
        if name in _SAMPLED and sample is None:
            raise ValueError(f"build_messages.sample: expected a Sample for {name}, got None")
        if name == "HEARTBEAT":
            base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            if status.armed:
                base |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
            out.append(mavlink2.MAVLink_heartbeat_message(
                status.mav_type, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, base,
                COPTER_MODE_LOITER if status.armed else COPTER_MODE_STABILIZE,
                mavlink2.MAV_STATE_ACTIVE if status.armed else mavlink2.MAV_STATE_STANDBY, 3))
        elif name == "SYS_STATUS":
            out.append(mavlink2.MAVLink_sys_status_message(
                _SENSORS, _SENSORS, _SENSORS, 150, BATTERY_MV, -1, -1, 0, 0, 0, 0, 0, 0))
        elif name == "EXTENDED_SYS_STATE":
            in_air = status.armed and not status.on_ground
            out.append(mavlink2.MAVLink_extended_sys_state_message(
                mavlink2.MAV_VTOL_STATE_UNDEFINED,
                mavlink2.MAV_LANDED_STATE_IN_AIR if in_air else mavlink2.MAV_LANDED_STATE_ON_GROUND))
        elif name == "ATTITUDE":
            e, r = sample.euler_rad, sample.rates_rad_s  # type: ignore[union-attr]
            out.append(mavlink2.MAVLink_attitude_message(t_ms, e[0], e[1], e[2], r[0], r[1], r[2]))
        elif name == "LOCAL_POSITION_NED":
            p, v = sample.pos_ned_m, sample.vel_ned_m_s  # type: ignore[union-attr]
            out.append(mavlink2.MAVLink_local_position_ned_message(t_ms, p[0], p[1], p[2], v[0], v[1], v[2]))
        elif name == "SERVO_OUTPUT_RAW":
            pwm = sample.pwm_us  # type: ignore[union-attr]
            if len(pwm) > _MAX_SERVOS:
                raise ValueError(f"build_messages.sample.pwm_us: expected <= {_MAX_SERVOS} motors, "
                                 f"got {len(pwm)}")
            servos = [int(p) for p in pwm] + [0] * (_MAX_SERVOS - len(pwm))
            out.append(mavlink2.MAVLink_servo_output_raw_message(t_boot_us & 0xFFFFFFFF, 0, *servos))
        else:
            raise ValueError(f"build_messages.names: expected message names from {', '.join(_ORDER)}, "
                             f"got {name!r}")
    return out


def vehicle_parameters(vehicle: VehicleParams, *, hover_thrust: float | None = None,
                       anonymous: bool = False) -> dict[str, float]:
    """Parameters the vehicle publishes, sorted by name: ardupilot_params, SERVOn_FUNCTION, SIM_STUB.

    ``SIM_STUB`` = 1.0 marks the simulator: a ground station or estimator recognises it by this parameter.
    ``anonymous``: without it, ordinary ArduCopter parameters only. ``hover_thrust`` replaces
    MOT_THST_HOVER (the true hover fraction of the airframe flown, motor spread included).
    Every name is checked against MAVLink's 16-character param_id limit.
    """
    params = dict(ardupilot_params(vehicle))
    if hover_thrust is not None:
        if not (isinstance(hover_thrust, int | float) and 0 < hover_thrust < 1):
            raise ValueError(f"vehicle_parameters.hover_thrust: expected a fraction in (0, 1), "
                             f"got {hover_thrust!r}")
        params["MOT_THST_HOVER"] = float(hover_thrust)
    for i in range(1, vehicle.n_motors + 1):
        params[f"SERVO{i}_FUNCTION"] = float(32 + i)  # ArduPilot: 33 = Motor1 ... 32+N = MotorN
    if not anonymous:
        params["SIM_STUB"] = 1.0
    for name in params:
        if not _PARAM_NAME_RE.fullmatch(name):
            raise ValueError(f"vehicle_parameters: expected names of 1..16 chars [A-Z0-9_], got {name!r}")
    return dict(sorted(params.items()))


# --- the board's announcements (--board-uid) ----------------------------------------------------------
CAPABILITIES = mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2


def flight_sw_version(version: str = _SIM_VERSION) -> int:
    """``"0.1.0"`` -> AUTOPILOT_VERSION.flight_sw_version 0xMMmmpp00 (FIRMWARE_VERSION_TYPE_DEV)."""
    parts = [int(p) for p in version.split(".")[:3]]
    major, minor, patch = (parts + [0, 0, 0])[:3]
    return (major << 24 | minor << 16 | patch << 8 | mavlink2.FIRMWARE_VERSION_TYPE_DEV) & 0xFFFFFFFF


def autopilot_version_message(board: BoardId) -> mavlink2.MAVLink_message:
    """AUTOPILOT_VERSION as ArduPilot's ``send_autopilot_version`` fills it for this board (pure)."""
    zeros8 = [0] * 8
    return mavlink2.MAVLink_autopilot_version_message(
        CAPABILITIES, flight_sw_version(), 0, 0, 0, zeros8, zeros8, zeros8, 0, 0, 0, list(board.uid2))


def banner_messages(board: BoardId) -> list[mavlink2.MAVLink_message]:
    """The banner's STATUSTEXT: the board id line (pure)."""
    return [mavlink2.MAVLink_statustext_message(mavlink2.MAV_SEVERITY_INFO, board.text.encode("ascii"))]


# --- links and tlog -----------------------------------------------------------------------------------
class Link(Protocol):
    """A bidirectional MAVLink link as pymavlink's mavfile provides it."""

    def write(self, buf: bytes) -> object: ...

    def recv_msg(self) -> mavlink2.MAVLink_message | None: ...

    def close(self) -> object: ...


_LINK_KINDS = ("udpout", "udpin", "tcpin", "tcp")


def parse_connection(spec: str) -> tuple[str, str, int]:
    """``KIND:HOST:PORT`` -> (kind, host, port); KIND one of udpout, udpin, tcpin, tcp (udp = udpin)."""
    parts = spec.strip().split(":")
    expected = ("expected KIND:HOST:PORT with KIND one of udpout, udpin, tcpin, tcp, "
                "e.g. udpout:127.0.0.1:14550")
    if len(parts) != 3:
        raise ValueError(f"connection {spec!r}: {expected}")
    kind, host, port_text = parts[0].lower(), parts[1], parts[2]
    kind = "udpin" if kind == "udp" else kind
    if kind not in _LINK_KINDS or not host:
        raise ValueError(f"connection {spec!r}: {expected}")
    try:
        port = int(port_text)
    except ValueError:
        raise ValueError(f"connection {spec!r}: port {port_text!r} is not an integer ({expected})") from None
    if not 0 < port < 65536:
        raise ValueError(f"connection {spec!r}: port {port} is outside 1..65535")
    return kind, host, port


def _os_error(cause: OSError, message: str) -> OSError:
    """An OSError whose str() is ``message`` alone, keeping the errno of ``cause``."""
    err = OSError(message)
    err.errno = cause.errno
    return err


def open_link(spec: str) -> Link:
    """Open a connection ``KIND:HOST:PORT`` as the vehicle (sysid 1, compid 1).

    The host is resolved here, once (ValueError naming the spec if that fails); a failure to bind or
    connect is an OSError naming the spec. ``tcp`` tries once, without pymavlink's retry sleeps.
    """
    kind, host, port = parse_connection(spec)
    try:
        infos = socket.getaddrinfo(host, port, socket.AF_INET,
                                   socket.SOCK_STREAM if kind.startswith("tcp") else socket.SOCK_DGRAM)
    except (socket.gaierror, UnicodeError) as e:
        raise ValueError(f"connection {spec!r}: cannot resolve host {host!r} ({e})") from None
    ip = infos[0][4][0]
    device = f"{kind}:{ip}:{port}"
    try:
        link = mavutil.mavlink_connection(device, source_system=SYSID, source_component=COMPID,
                                          dialect="ardupilotmega", retries=0)
    except OSError as e:
        raise _os_error(e, f"connection {spec!r}: cannot open ({e.strerror or e})") from None
    log.info("link %s open (%s)", spec, device)
    return link


class TlogWriter:
    """Writes a tlog: per packet an 8-byte big-endian µs timestamp then the packet, one write per record.

    This is the format MAVProxy writes and pymavlink's ``mavlink_connection(path)`` (mavlogfile) reads.
    A context manager: the file is flushed and closed however the block ends. Records are whole: a
    record is one ``write`` call, and a stop requested by a signal takes effect between steps.
    """

    def __init__(self, file: BinaryIO, epoch_us: int = TLOG_EPOCH_US) -> None:
        if isinstance(epoch_us, bool) or not isinstance(epoch_us, int) or not 0 <= epoch_us < 2 ** 63:
            raise ValueError(f"TlogWriter.epoch_us: expected an int in [0, 2**63), got {epoch_us!r}")
        self._file = file
        self.epoch_us = epoch_us
        self.records = 0
        self.bytes = 0
        self._pack = struct.Struct(">Q").pack

    @classmethod
    def create(cls, path: str | os.PathLike[str], epoch_us: int = TLOG_EPOCH_US) -> TlogWriter:
        """Create (truncate) the file at ``path``; OSError naming the path if that fails."""
        try:
            f = open(path, "wb")  # closed by close() / the context manager
        except OSError as e:
            raise _os_error(e, f"tlog {str(path)!r}: cannot create ({e.strerror or e})") from None
        return cls(f, epoch_us)

    def write(self, t_boot_us: int, packet: bytes) -> None:
        """Append one record stamped ``epoch_us + t_boot_us``."""
        rec = self._pack(self.epoch_us + t_boot_us) + packet
        self._file.write(rec)
        self.records += 1
        self.bytes += len(rec)

    def flush(self) -> None:
        """Push the records written so far to the operating system."""
        self._file.flush()

    def close(self) -> None:
        """Flush and close (idempotent)."""
        if not self._file.closed:
            self._file.flush()
            self._file.close()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --- the emitter --------------------------------------------------------------------------------------
class _Collector:
    """File-like target of the packer: keeps the packets of the current step."""

    def __init__(self) -> None:
        self.packets: list[bytes] = []

    def write(self, buf: bytes) -> None:
        self.packets.append(bytes(buf))


@dataclass(frozen=True)
class RunStats:
    """Outcome of ``MavlinkEmitter.run``: steps, simulated and host seconds, traffic, why it stopped."""

    steps: int
    sim_time_s: float
    host_time_s: float
    packets_sent: int
    bytes_sent: int
    messages_received: int
    bad_frames: int
    stopped_by: str | None


class MavlinkEmitter:
    """Plays ``sim`` as an ArduCopter-like MAVLink 2 vehicle on ``links`` and into ``tlog``.

    The emitter owns neither the links nor the tlog (open them with :func:`open_link` and
    :meth:`TlogWriter.create`, close them with ``contextlib.ExitStack``); with neither it can still be
    driven with :meth:`tick`, which returns the packets of the step, for tests. ``anonymous``: the
    parameters leave out ``SIM_STUB`` (see :func:`vehicle_parameters`). MOT_THST_HOVER is the simulator's
    true hover fraction (``Simulator.hover_thrust_fraction``) either way.
    """

    def __init__(self, sim: Simulator, links: Sequence[Link] = (), tlog: TlogWriter | None = None,
                 rates: StreamRates | None = None, *, anonymous: bool = False,
                 board: BoardId | None = None) -> None:
        if not isinstance(sim, Simulator):
            raise ValueError(f"MavlinkEmitter.sim: expected a Simulator, got {sim!r}")
        self.sim = sim
        self.links = tuple(links)
        self.tlog = tlog
        self.rates = rates if rates is not None else DEFAULT_RATES
        if not isinstance(self.rates, StreamRates):
            raise ValueError(f"MavlinkEmitter.rates: expected a StreamRates, got {rates!r}")
        self._hz = sim.physics_hz
        self._default_periods = self.rates.periods(self._hz)
        self.periods = dict(self._default_periods)
        self._mav_type = mav_type_for(sim.n_motors)
        self.anonymous = bool(anonymous)
        hover = sim.hover_thrust_fraction if sim.airframe is not None else None
        self.params = vehicle_parameters(sim.params, anonymous=self.anonymous, hover_thrust=hover)
        self._param_names = tuple(self.params)
        self._out = _Collector()
        self._mav = mavlink2.MAVLink(self._out, srcSystem=SYSID, srcComponent=COMPID)
        if board is not None and not isinstance(board, BoardId):
            raise ValueError(f"MavlinkEmitter.board: expected a BoardId or None, got {board!r}")
        self.board = board
        boot = [] if board is None else [*banner_messages(board), autopilot_version_message(board)]
        self._pending: deque[mavlink2.MAVLink_message] = deque([*boot, *self._param_messages()])
        self._stop_reason: str | None = None
        self.packets_sent = 0
        self.bytes_sent = 0
        self.messages_received = 0
        self.bad_frames = 0
        self.dropped_requests = 0
        self._link_errors = [0] * len(self.links)

    # --- control ----------------------------------------------------------------------------------
    def request_stop(self, reason: str = "request") -> None:
        """Make ``run`` return at the next step boundary (safe from a signal handler or another thread)."""
        self._stop_reason = reason

    @property
    def stop_requested(self) -> str | None:
        """The reason given to ``request_stop``, or None."""
        return self._stop_reason

    @property
    def t_boot_us(self) -> int:
        """Vehicle time of the current step boundary (µs since the start of the simulation)."""
        return self.sim.step_index * 1_000_000 // self._hz

    # --- one step ---------------------------------------------------------------------------------
    def tick(self) -> list[bytes]:
        """One step boundary: send what is due, answer what arrived, advance the simulator one step.

        Returns the packets sent at this boundary (in order).
        """
        sim = self.sim
        step = sim.step_index
        t_us = self.t_boot_us
        due = due_messages(step, self.periods, self._hz)
        msgs: list[mavlink2.MAVLink_message] = []
        if due:
            sample = sim.sample() if not _SAMPLED.isdisjoint(due) else None
            status = VehicleStatus(sim.mission.armed(sim.t_s), sim.on_ground, self._mav_type)
            msgs = build_messages(due, t_us, status, sample)
        if self.links:
            self._poll()
        while self._pending:
            msgs.append(self._pending.popleft())
        packets = self._send(msgs, t_us) if msgs else []
        if self.tlog is not None and due[:1] == ("HEARTBEAT",):
            self.tlog.flush()  # once a simulated second: a killed process loses at most that
        sim.step(1)
        return packets

    def _send(self, msgs: Sequence[mavlink2.MAVLink_message], t_us: int) -> list[bytes]:
        """Pack ``msgs`` (one sequence counter) and send each packet to every link and the tlog."""
        out = self._out
        out.packets = []
        for m in msgs:
            self._mav.send(m)
        packets = out.packets
        for i, link in enumerate(self.links):
            for p in packets:
                try:
                    link.write(p)
                except OSError as e:  # a link going away must not stop the vehicle
                    self._link_error(i, e)
        if self.tlog is not None:
            for p in packets:
                self.tlog.write(t_us, p)
        self.packets_sent += len(packets)
        self.bytes_sent += sum(len(p) for p in packets)
        return packets

    def _link_error(self, i: int, e: Exception) -> None:
        """Log the first error of link ``i`` at warning level, later ones at debug level."""
        self._link_errors[i] += 1
        level = logging.WARNING if self._link_errors[i] == 1 else logging.DEBUG
        log.log(level, "link %d: %s (error %d)", i, e, self._link_errors[i])

    # --- input ------------------------------------------------------------------------------------
    def _poll(self) -> None:
        """Read what arrived on each link, without blocking, and queue the replies."""
        for i, link in enumerate(self.links):
            for _ in range(_MAX_MSGS_PER_POLL):
                try:
                    m = link.recv_msg()
                except OSError as e:
                    self._link_error(i, e)
                    break
                except Exception as e:  # untrusted bytes: pymavlink's decoder may raise anything
                    self.bad_frames += 1
                    log.debug("link %d: undecodable input dropped (%s: %s)", i, type(e).__name__, e)
                    continue
                if m is None:
                    break
                self._handle(m)

    def _handle(self, m: mavlink2.MAVLink_message) -> None:
        """Answer one received message (anything not for us or not understood is dropped)."""
        kind = m.get_type()
        if kind == "BAD_DATA":
            self.bad_frames += 1
            return
        self.messages_received += 1
        handler = {
            "COMMAND_LONG": self._on_command_long,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
            **({"AUTOPILOT_VERSION_REQUEST": self._on_autopilot_version_request} if self.board else {}),
        }.get(kind)
        if handler is None:
            return
        if getattr(m, "target_system", 0) not in (0, SYSID) or getattr(m, "target_component", 0) not in (
                0, COMPID):
            return
        try:
            handler(m)
        except (ValueError, TypeError, OverflowError, struct.error) as e:
            self.bad_frames += 1
            log.debug("%s dropped: %s", kind, e)

    def _queue(self, msgs: Sequence[mavlink2.MAVLink_message]) -> None:
        room = _MAX_PENDING - len(self._pending)
        if len(msgs) > room:
            self.dropped_requests += 1
            log.warning("reply queue full: %d replies dropped", len(msgs) - max(room, 0))
        self._pending.extend(msgs[:max(room, 0)])

    def _param_messages(self, indices: Sequence[int] | None = None) -> list[mavlink2.MAVLink_message]:
        names = self._param_names
        idx = range(len(names)) if indices is None else indices
        return [mavlink2.MAVLink_param_value_message(
            names[i].encode("ascii"), self.params[names[i]], mavlink2.MAV_PARAM_TYPE_REAL32, len(names), i)
            for i in idx]

    def _on_param_request_list(self, m: mavlink2.MAVLink_message) -> None:
        banner = banner_messages(self.board) if self.board is not None else []
        self._queue([*banner, *self._param_messages()])

    def _on_autopilot_version_request(self, m: mavlink2.MAVLink_message) -> None:
        assert self.board is not None
        self._queue([autopilot_version_message(self.board)])

    def _on_board_command(self, m: mavlink2.MAVLink_message) -> bool:
        """The commands a board answers (``--board-uid``); False: not one of them."""
        board = self.board
        assert board is not None
        if (m.command == mavlink2.MAV_CMD_REQUEST_MESSAGE
                and m.param1 == mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION):
            self._ack(m, mavlink2.MAV_RESULT_ACCEPTED)
            self._queue([autopilot_version_message(board)])
        elif m.command == mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            if m.param1 != 1:
                self._ack(m, mavlink2.MAV_RESULT_FAILED)
            else:
                self._ack(m, mavlink2.MAV_RESULT_ACCEPTED)
                self._queue([autopilot_version_message(board)])
        elif m.command == mavlink2.MAV_CMD_DO_SEND_BANNER:
            self._ack(m, mavlink2.MAV_RESULT_ACCEPTED)
            self._queue(banner_messages(board))
        else:
            return False
        return True

    def _param_index(self, param_id: object) -> int | None:
        name = param_id.decode("ascii", "replace") if isinstance(param_id, bytes) else str(param_id)
        name = name.split("\x00", 1)[0]
        try:
            return self._param_names.index(name)
        except ValueError:
            log.debug("parameter %r requested: no such parameter", name)
            return None

    def _on_param_request_read(self, m: mavlink2.MAVLink_message) -> None:
        if m.param_index >= 0:
            i: int | None = m.param_index if m.param_index < len(self._param_names) else None
        else:
            i = self._param_index(m.param_id)
        if i is not None:
            self._queue(self._param_messages([i]))

    def _on_param_set(self, m: mavlink2.MAVLink_message) -> None:
        i = self._param_index(m.param_id)
        if i is not None:
            log.warning("PARAM_SET %s = %r refused: the simulator's parameters are read-only",
                        self._param_names[i], m.param_value)
            self._queue(self._param_messages([i]))

    def _ack(self, m: mavlink2.MAVLink_message, result: int) -> None:
        self._queue([mavlink2.MAVLink_command_ack_message(
            m.command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent())])

    def _on_command_long(self, m: mavlink2.MAVLink_message) -> None:
        if self.board is not None and self._on_board_command(m):
            return
        if m.command != mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL:
            self._ack(m, mavlink2.MAV_RESULT_UNSUPPORTED)
            return
        msg_id, interval_us = m.param1, m.param2
        stream = _BY_ID.get(int(msg_id)) if math.isfinite(msg_id) and msg_id == int(msg_id) else None
        if stream is None:
            log.info("SET_MESSAGE_INTERVAL for message id %r: unsupported", msg_id)
            self._ack(m, mavlink2.MAV_RESULT_UNSUPPORTED)
            return
        if not math.isfinite(interval_us) or (interval_us < 0 and interval_us != -1):
            self._ack(m, mavlink2.MAV_RESULT_DENIED)
            return
        if interval_us == -1:
            period = 0
        elif interval_us == 0:
            period = self._default_periods[stream.msg_name]
        else:
            period = max(1, round(interval_us * self._hz / 1e6))
        self.periods[stream.msg_name] = period
        log.info("%s: %s", stream.msg_name, "off" if period == 0 else f"{self._hz / period:g} Hz")
        self._ack(m, mavlink2.MAV_RESULT_ACCEPTED)

    # --- the loop ---------------------------------------------------------------------------------
    def run(self, duration_s: float, *, speed: float = 1.0, fast: bool = False) -> RunStats:
        """Tick for ``duration_s`` of simulated time (rounded to whole steps) or until ``request_stop``.

        ``fast``: as fast as the CPU allows. Otherwise paced at ``speed`` times real time with
        ``time.monotonic`` (host time only paces; it never enters a message). Falling more than 0.5 s
        behind, the pacing gives up catching up and continues from there.
        """
        if not (isinstance(duration_s, int | float) and math.isfinite(duration_s) and duration_s >= 0):
            raise ValueError(f"run.duration_s: expected a finite time >= 0 s, got {duration_s!r}")
        if not fast and not (isinstance(speed, int | float) and math.isfinite(speed) and speed > 0):
            raise ValueError(f"run.speed: expected a finite real-time factor > 0, got {speed!r}")
        n = round(duration_s * self._hz)
        step_host_s = 0.0 if fast else 1.0 / (self._hz * speed)
        host0 = time.monotonic()
        base, done = host0, 0
        lag_warned = False
        packets0, bytes0 = self.packets_sent, self.bytes_sent
        for i in range(n):
            if self._stop_reason is not None:
                break
            self.tick()
            done = i + 1
            if fast:
                continue
            wait = base + (i + 1) * step_host_s - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            elif wait < -_MAX_LAG_S:
                base = time.monotonic() - (i + 1) * step_host_s
                if not lag_warned:
                    log.warning("cannot keep up with %gx real time; running slower", speed)
                    lag_warned = True
        stats = RunStats(done, done / self._hz, time.monotonic() - host0, self.packets_sent - packets0,
                         self.bytes_sent - bytes0, self.messages_received, self.bad_frames, self._stop_reason)
        if self.bad_frames:
            log.info("%d undecodable incoming frames dropped", self.bad_frames)
        return stats
