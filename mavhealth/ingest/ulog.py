"""PX4 ULog (``.ulg``) logs → the project's records (:mod:`mavhealth.ingest.records`), in time order.

This module and :mod:`.sources` are the only ones that import a log parser; it uses pyulog (PX4's own
reference parser), which loads the whole file into memory, so files larger than
:data:`MAX_ULOG_BYTES` are refused. Only the topics in :data:`TOPICS` are parsed (and ``sensor_combined``
in logs without ``vehicle_angular_velocity``): 25–45 % faster than parsing everything, on our logs.

Times are PX4's ``timestamp`` fields: µs since the autopilot booted (``t_boot_ms = timestamp // 1000``,
``ServoOutput.t_boot_us = timestamp``). PX4 SITL of some versions stamps with the host's clock instead,
so a SITL log may start at ~1.7e15 µs; the records keep the log's clock either way, and so do
:attr:`UlogSource.fault_events`. Every record has sysid 1, compid 1.

What each record is made of (instance 0 of every topic):

* ``Heartbeat`` from ``vehicle_status``: ``mav_type`` is its ``system_type`` (a MAV_TYPE), else the
  ``MAV_TYPE`` parameter, else inferred from ``vehicle_type`` (1 = rotary wing) and the rotor count
  (``CA_ROTOR_COUNT``, else the motors ``PWM_MAIN_FUNCn`` assigns, else the enabled ``actuator_motors``
  channels); autopilot 12 (MAV_AUTOPILOT_PX4); armed = ``arming_state == 2`` (ARMING_STATE_ARMED in old
  and new PX4 alike); system_status 4 (ACTIVE) armed, 3 (STANDBY) not. Without ``vehicle_status``,
  ``actuator_armed.armed`` gives the arming state. One is yielded first of all (the state of the first
  sample: PX4's logger writes each topic's current value when it starts, so that sample describes the
  log's start), one at every change of the arming state, and one per second of log time.
* ``ParamValue``: every initial parameter right after that first heartbeat, and each changed parameter
  at the time pyulog gives it (the last data timestamp before it).
* ``Attitude``: one per ``vehicle_attitude`` sample, its quaternion ``q`` = (w, x, y, z), FRD body to
  NED, turned into ZYX Euler angles (roll, pitch, yaw), with the latest measured body rates at or
  before it: ``vehicle_angular_velocity.xyz`` (filtered, bias-corrected gyro), or in logs without that
  topic ``sensor_combined.gyro_rad`` (raw gyro), or in very old logs ``vehicle_attitude``'s own
  ``rollspeed/pitchspeed/yawspeed``. ``vehicle_rates_setpoint`` is a setpoint and never used. Samples
  before the first rate sample, or whose latest rate sample is older than 0.5 s, are skipped.
* ``LocalPosition`` from ``vehicle_local_position`` (x, y, z, vx, vy, vz, NED); samples whose
  ``xy_valid``, ``z_valid``, ``v_xy_valid`` or ``v_z_valid`` is false are skipped.
* ``ServoOutput`` (port 0) from ``actuator_outputs`` instance 0, the main outputs. Its values are PWM µs
  in PX4 up to now (900 disarmed, PWM_MAIN_MIN..MAX armed), and are passed on. Should they be
  normalised (all within [-1, 1]) they are converted ``min + clip(u, 0, 1) * (max - min)`` with
  ``PWM_MAIN_MIN<n>``/``PWM_MAIN_MAX<n>``, else ``PWM_MAIN_MIN``/``PWM_MAIN_MAX``, else 1000/2000 µs, so
  that the pipeline sees µs as in MAVLink's SERVO_OUTPUT_RAW. Where the control-allocation parameters
  ``PWM_MAIN_FUNC<n>`` (101 = motor 1 … 112 = motor 12) put the motors on other channels than 1..n, the
  channels are reordered so that ``pwm_us[i]`` is motor i + 1 in PX4's order (the other channels follow
  in their own order). Without ``actuator_outputs`` (or without a motor on the main outputs),
  ``actuator_motors.control`` (normalised 0..1 in motor order, NaN = disabled → 0 µs) is converted in
  the same way with the limits of each motor's channel. Channels at or past ``noutputs`` are 0 (unused).
  DShot (0, 48..2047) or UAVCAN ESC values in ``actuator_outputs`` are not told apart from PWM µs: they
  are taken as PWM (a warning is logged only for values outside 0..3000).
* ``LandedState`` from ``vehicle_land_detected``: 1 (ON_GROUND) when ``landed``, ``maybe_landed`` or
  ``ground_contact`` is set, else 2 (IN_AIR).
* ``Battery`` from ``battery_status``: ``voltage_filtered_v``, else ``voltage_v``; None when not
  connected, not finite or not positive.

Counted in ``stats.bad`` (and logged once, by reason, when the log is loaded): samples with a value
that is not finite, invalid local positions, dropouts pyulog found (each named in a warning), the file
corruption flag and a file that ends in the middle of a message (truncated). Attitudes skipped for want
of a rate sample are not bad data and are only counted in :attr:`UlogSource.skipped`.
"""

from __future__ import annotations

import contextlib
import io
import logging
import math
import re
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
from pyulog import ULog
from pyulog.core import ULogException

from ..errors import InputError
from ..events import InputStats
from .magic import file_starts_with
from .records import Attitude, Battery, Heartbeat, LandedState, LocalPosition, ParamValue, Record, ServoOutput

log = logging.getLogger(__name__)

ULOG_MAGIC = b"ULog\x01\x12\x35"
# bytes we are willing to load: pyulog keeps the parsed topics in memory
MAX_ULOG_BYTES = 2 << 30
TOPICS = ("vehicle_attitude", "vehicle_angular_velocity", "vehicle_local_position", "actuator_outputs",
          "actuator_motors", "vehicle_status", "actuator_armed", "vehicle_land_detected", "battery_status",
          "rfly_ctrl_lxl", "vehicle_command")
GYRO_FALLBACK = "sensor_combined"  # parsed only when the log has no vehicle_angular_velocity
NEEDED_FIELDS = {  # a topic without these (a corrupt format definition) is not used
    "vehicle_attitude": ("q[0]", "q[1]", "q[2]", "q[3]"),
    "vehicle_angular_velocity": ("xyz[0]", "xyz[1]", "xyz[2]"),
    "sensor_combined": ("gyro_rad[0]", "gyro_rad[1]", "gyro_rad[2]"),
    "vehicle_local_position": ("x", "y", "z", "vx", "vy", "vz"),
    "actuator_outputs": ("output[0]",),
    "actuator_motors": ("control[0]",),
    "actuator_armed": ("armed",),
    "vehicle_command": ("command",),
}
MAV_AUTOPILOT_PX4 = 12
MAV_STATE_STANDBY, MAV_STATE_ACTIVE = 3, 4
MAV_LANDED_STATE_ON_GROUND, MAV_LANDED_STATE_IN_AIR = 1, 2
ARMING_STATE_ARMED = 2
VEHICLE_TYPE_ROTARY_WING = 1
MAV_TYPE_BY_ROTORS = {4: 2, 6: 13, 8: 14}  # QUADROTOR, HEXAROTOR, OCTOROTOR
MAV_CMD_INJECT_FAILURE = 420
RATE_MAX_AGE_US = 500_000
MAX_TIMESTAMP_US = 1 << 62  # ~146 000 years: anything larger is a corrupt value
HEARTBEAT_PERIOD_US = 1_000_000
PWM_DEFAULT_MIN_US, PWM_DEFAULT_MAX_US = 1000, 2000
N_SERVO = 16
FAULT_TEXT = re.compile(r"\bfault|\bfailure", re.IGNORECASE)

# merge order of records with the same timestamp
_P_HB0, _P_PARAM0, _P_HB, _P_PARAM, _P_LANDED, _P_BATT, _P_POS, _P_SERVO, _P_ATT = range(9)


def looks_like_ulog(path: str | Path) -> bool:
    """Whether the file starts with the ULog magic bytes ``ULog\\x01\\x12\\x35``."""
    return file_starts_with(path, ULOG_MAGIC)


@dataclass(frozen=True, slots=True)
class RawMessage:
    """What a record was made of, for the log: ``name`` is the ULog topic (``parameter`` for
    parameters), ``fields`` the values used, with the sample's ``timestamp`` (µs)."""

    name: str
    fields: dict = field(default_factory=dict)

    def get_type(self) -> str:
        return self.name

    def to_dict(self) -> dict:
        return dict(self.fields)


class FaultEvent(NamedTuple):
    """A fault the log itself records: ``t_s`` on the records' clock (``timestamp / 1e6``) and a text
    that starts with where it was found (``rfly_ctrl_lxl:``, ``vehicle_command:``, ``log:``)."""

    t_s: float
    text: str


@dataclass(frozen=True)
class UlogInfo:
    """What a log is, as read: metadata, the topics used and their rates, arming changes, faults."""

    path: str
    sys_name: str
    ver_hw: str
    ver_sw: str
    t_start_us: int
    t_end_us: int
    topics: dict  # topic used → (samples, mean rate in Hz)
    rate_source: str  # where Attitude's body rates come from
    output_source: str  # "actuator_outputs" or "actuator_motors" (or "" when neither)
    output_scale: str  # "pwm" (passed on) or "normalised" (converted to µs)
    mav_type: int
    arming_changes: tuple  # ((t_s, armed), ...) with the log's first state first
    fault_events: tuple  # FaultEvent, by time
    file_corruption: bool
    dropouts: int
    truncated: bool
    sys_uuid: str = ""  # the flight controller's unique id (info field sys_uuid), "" if the log has none

    @property
    def duration_s(self) -> float:
        return (self.t_end_us - self.t_start_us) / 1e6

    @property
    def fault_injection_s(self) -> float | None:
        """The first recorded fault injection (RflyMAD ``rfly_ctrl_lxl`` or PX4 MAV_CMD_INJECT_FAILURE),
        None if the log records none. Log messages that mention a fault are not injections."""
        for ev in self.fault_events:
            if ev.text.startswith(("rfly_ctrl_lxl:", "vehicle_command:")) and "cleared" not in ev.text:
                return ev.t_s
        return None


def ulog_info(path: str | Path) -> UlogInfo:
    """Parse a log and describe it (see :class:`UlogInfo`)."""
    return UlogSource(path).load()


class _TrackedFile(io.BufferedReader):
    """A file that remembers whether its last read returned some, but not all, of what was asked: pyulog
    stops silently at a message cut by the end of the file, and that is how we tell."""

    cut = False

    def read(self, size: int | None = -1) -> bytes:
        data = super().read(size)
        if size is not None and size > 0:
            self.cut = 0 < len(data) < size
        return data


class _Stream(NamedTuple):
    t_us: np.ndarray  # int64, one per item
    prio: int
    make: Callable[[int], tuple[Record, RawMessage]]


class UlogSource:
    """A PX4 ULog file, read to its end; iterating yields ``(record, RawMessage)`` in time order.

    The constructor only checks the file (exists, size, magic bytes); parsing happens at the first
    iteration or :meth:`load`. ``progress()`` is the fraction of records yielded.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.is_file():
            raise InputError(f"{self.path}: no such file")
        self.size = self.path.stat().st_size
        if self.size > MAX_ULOG_BYTES:
            raise InputError(f"{self.path}: {self.size} bytes is larger than the {MAX_ULOG_BYTES} we read")
        if not looks_like_ulog(self.path):
            raise InputError(f"{self.path}: not a ULog file (it does not start with the ULog magic bytes)")
        self.stats = InputStats()
        self.skipped: Counter = Counter()  # by reason, including what is also counted in stats.bad
        self._info: UlogInfo | None = None
        self._used: set[str] = set()  # topics records were made of
        self._streams: list[_Stream] = []
        self._total = 0
        self._done = 0

    @property
    def info(self) -> UlogInfo:
        return self.load()

    @property
    def fault_events(self) -> list[FaultEvent]:
        return list(self.load().fault_events)

    def progress(self) -> float:
        return self._done / self._total if self._total else (1.0 if self._info is not None else 0.0)

    def __iter__(self) -> Iterator[tuple[Record, RawMessage]]:
        self.load()
        streams = self._streams
        if not streams:
            return
        t = np.concatenate([s.t_us for s in streams])
        prio = np.concatenate([np.full(len(s.t_us), s.prio, dtype=np.int64) for s in streams])
        which = np.concatenate([np.full(len(s.t_us), k, dtype=np.int64) for k, s in enumerate(streams)])
        row = np.concatenate([np.arange(len(s.t_us), dtype=np.int64) for s in streams])
        order = np.lexsort((row, which, prio, t))
        makers = [s.make for s in streams]
        self._total = len(order)
        self._done = 0
        for k, i in zip(which[order].tolist(), row[order].tolist(), strict=True):
            self._done += 1
            self.stats.messages += 1
            yield makers[k](i)

    # -- parsing -------------------------------------------------------------------------------------
    def load(self) -> UlogInfo:
        """Parse the file (once) and prepare the records; returns what the log is."""
        if self._info is not None:
            return self._info
        ulog, cut = self._parse(TOPICS)
        topics = self._usable(ulog)
        if not any(name in topics for name in ("vehicle_attitude", "actuator_outputs", "actuator_motors",
                                               "vehicle_local_position", "vehicle_status")):
            raise InputError(f"{self.path}: no data of the topics mavhealth reads "
                             f"({', '.join(TOPICS[:5])}, ...): an empty, truncated or corrupt log")
        if "vehicle_attitude" in topics and "vehicle_angular_velocity" not in topics \
                and "rollspeed" not in topics["vehicle_attitude"]:
            # an older log: the raw gyro is the only measured rate (the biggest topic: parsed only here)
            gyro, _ = self._parse((GYRO_FALLBACK,))
            topics.update(self._usable(gyro))
        self._check_integrity(ulog, cut)
        initial = [(str(k), v) for k, raw in sorted(ulog.initial_parameters.items())
                   if (v := _param_value(raw)) is not None]
        changed = [(int(t), str(k), v) for t, k, raw in ulog.changed_parameters
                   if (v := _param_value(raw)) is not None and 0 <= int(t) < MAX_TIMESTAMP_US]
        self._bad("parameter not a finite number (or at no plausible time)",
                  len(ulog.initial_parameters) + len(ulog.changed_parameters) - len(initial) - len(changed))
        params = dict(initial)

        att, rate_source = self._attitude(topics)
        pos = self._local_position(topics.get("vehicle_local_position"))
        servo, out_source, out_scale = self._servo(topics, params)
        landed = self._landed(topics.get("vehicle_land_detected"))
        batt = self._battery(topics.get("battery_status"))
        data_streams = [s for s in (att, pos, servo, landed, batt) if s is not None]
        t_first = min([int(s.t_us[0]) for s in data_streams if len(s.t_us)] + [int(ulog.start_timestamp)])
        t_end = max([int(s.t_us[-1]) for s in data_streams if len(s.t_us)] + [int(ulog.last_timestamp)])
        mav_type, hb, arming = self._heartbeats(topics, params, t_first, ulog.start_timestamp, t_end,
                                                sum(len(s.t_us) for s in data_streams))
        faults = self._faults(ulog, topics)
        self._streams = [*hb, *self._params(initial, changed, t_first), *data_streams]
        self._total = sum(len(s.t_us) for s in self._streams)

        rates = {}
        for name in sorted(self._used):
            ts = topics[name]["timestamp"].astype(np.int64)
            span_s = (int(ts[-1]) - int(ts[0])) / 1e6 if len(ts) > 1 else 0.0
            rates[name] = (len(ts), round((len(ts) - 1) / span_s, 1) if span_s > 0 else 0.0)
        msg_info = ulog.msg_info_dict
        self._info = UlogInfo(
            path=str(self.path), sys_name=str(msg_info.get("sys_name", "")),
            ver_hw=str(msg_info.get("ver_hw", "")), ver_sw=str(msg_info.get("ver_sw", "")),
            t_start_us=int(ulog.start_timestamp), t_end_us=t_end, topics=rates, rate_source=rate_source,
            output_source=out_source, output_scale=out_scale, mav_type=mav_type,
            arming_changes=tuple(arming), fault_events=tuple(faults),
            file_corruption=bool(ulog.file_corruption), dropouts=len(ulog.dropouts), truncated=cut,
            sys_uuid=str(msg_info.get("sys_uuid", ""))[:64])
        if self.skipped:
            log.info("%s: skipped %s", self.path.name,
                     ", ".join(f"{n} {why}" for why, n in sorted(self.skipped.items())))
        return self._info

    def _parse(self, topics: tuple[str, ...]):
        printed = io.StringIO()  # pyulog reports problems with print(); they go to our log instead
        try:
            raw = open(self.path, "rb", buffering=0)  # pyulog closes it
        except OSError as exc:
            raise InputError(f"{self.path}: cannot read: {exc.strerror or exc}") from None
        f = _TrackedFile(raw, buffer_size=1 << 20)
        try:
            with contextlib.redirect_stdout(printed):
                ulog = ULog(f, message_name_filter_list=list(topics))
        except ULogException as exc:
            raise InputError(f"{self.path}: not a readable ULog file: {exc}") from None
        except (OSError, MemoryError) as exc:
            raise InputError(f"{self.path}: cannot read: {exc}") from None
        except Exception as exc:  # pyulog raises what its parsing hits on damaged data (struct.error, …)
            raise InputError(f"{self.path}: cannot read as a ULog file: {type(exc).__name__}: {exc}"[:300]) \
                from None
        finally:
            f.close()
            for line in printed.getvalue().splitlines():
                if line.strip():
                    log.warning("%s: pyulog: %s", self.path.name, line.strip())
        return ulog, f.cut

    def _usable(self, ulog) -> dict[str, dict[str, np.ndarray]]:
        """Instance 0 of each topic parsed, if it has the fields we need."""
        topics = {}
        for d in ulog.data_list:
            if d.multi_id != 0:
                continue
            missing = [f for f in ("timestamp", *NEEDED_FIELDS.get(d.name, ())) if f not in d.data]
            if missing:
                self._bad(f"{d.name} without {', '.join(missing)}", len(next(iter(d.data.values()), [])))
                log.warning("%s: topic %s has no field %s (a corrupt format?): not used", self.path.name,
                            d.name, ", ".join(missing))
                continue
            data = d.data
            ts = data["timestamp"]
            sane = ts < MAX_TIMESTAMP_US
            if not sane.all():  # a corrupt timestamp: it would wrap around in int64
                self._bad(f"{d.name} timestamp not plausible", int(np.count_nonzero(~sane)))
                data = {k: v[sane] for k, v in data.items()}
                if not len(data["timestamp"]):
                    continue
            topics[d.name] = data
        return topics

    def _check_integrity(self, ulog, cut: bool) -> None:
        if ulog.file_corruption:
            self._bad("file corruption (pyulog)")
            log.warning("%s: pyulog detected file corruption; read what it could", self.path)
        if cut:
            self._bad("truncated (a message cut by the end of the file)")
            log.warning("%s: ends in the middle of a message (truncated?); read what it could", self.path)
        if ulog.dropouts:
            self._bad("logging dropouts", len(ulog.dropouts))
            total_ms = sum(int(d.duration) for d in ulog.dropouts)
            where = ", ".join(f"{d.timestamp / 1e6:.3f} s ({d.duration} ms)" for d in ulog.dropouts[:10])
            more = f" and {len(ulog.dropouts) - 10} more" if len(ulog.dropouts) > 10 else ""
            log.warning("%s: %d logging dropouts, %d ms lost in all: at %s%s", self.path.name,
                        len(ulog.dropouts), total_ms, where, more)

    def _bad(self, why: str, n: int = 1) -> None:
        if n:
            self.stats.bad += n
            self.skipped[why] += n

    # -- topics → streams ------------------------------------------------------------------------------
    def _attitude(self, topics: dict) -> tuple[_Stream | None, str]:
        d = topics.get("vehicle_attitude")
        if d is None:
            log.warning("%s: no vehicle_attitude: no Attitude records", self.path.name)
            return None, ""
        self._used.add("vehicle_attitude")
        t = d["timestamp"].astype(np.int64)
        q = np.column_stack([d[f"q[{i}]"] for i in range(4)]).astype(float)
        if "rollspeed" in d:
            source = "vehicle_attitude.rollspeed/pitchspeed/yawspeed"
            rates = np.column_stack([d["rollspeed"], d["pitchspeed"], d["yawspeed"]]).astype(float)
            rate_t = t
            rate_fields = ("rollspeed", "pitchspeed", "yawspeed")
        else:
            if "vehicle_angular_velocity" in topics:
                r, prefix = topics["vehicle_angular_velocity"], "xyz"
                source = "vehicle_angular_velocity.xyz"
            elif "sensor_combined" in topics:
                r, prefix = topics["sensor_combined"], "gyro_rad"
                source = "sensor_combined.gyro_rad"
            else:
                log.warning("%s: no body rates (vehicle_angular_velocity, sensor_combined): no Attitude "
                            "records", self.path.name)
                return None, ""
            self._used.add(source.split(".")[0])
            rt = r["timestamp"].astype(np.int64)
            k = np.searchsorted(rt, t, side="right") - 1
            ok = k >= 0
            kk = np.clip(k, 0, None)
            ok &= (t - rt[kk]) <= RATE_MAX_AGE_US
            n_wait = int(np.count_nonzero(~ok))
            if n_wait:
                self.skipped["vehicle_attitude without a recent rate sample"] += n_wait
            rates = np.column_stack([r[f"{prefix}[{i}]"][kk] for i in range(3)]).astype(float)
            rate_t = rt[kk]
            rate_fields = tuple(f"{source.split('.')[0]}.{prefix}[{i}]" for i in range(3))
            t, q, rates, rate_t = t[ok], q[ok], rates[ok], rate_t[ok]
        norm = np.linalg.norm(q, axis=1)
        finite = np.isfinite(q).all(axis=1) & np.isfinite(rates).all(axis=1) & (norm > 0.5)
        self._bad("vehicle_attitude not finite", int(np.count_nonzero(~finite)))
        t, q, rates, rate_t, norm = t[finite], q[finite], rates[finite], rate_t[finite], norm[finite]
        euler = quat_to_euler_zyx(q / norm[:, None])
        values = np.column_stack([euler, rates, q])
        t_list = t.tolist()
        rate_t_list = rate_t.tolist()
        q_names = tuple(f"q[{i}]" for i in range(4))

        def make(i: int) -> tuple[Record, RawMessage]:
            v = values[i].tolist()
            ts = t_list[i]
            raw = {"timestamp": ts, **dict(zip(q_names, v[6:10], strict=True)),
                   "rate_timestamp": rate_t_list[i], **dict(zip(rate_fields, v[3:6], strict=True))}
            return Attitude(ts // 1000, *v[:6]), RawMessage("vehicle_attitude", raw)

        return _Stream(t, _P_ATT, make), source

    def _local_position(self, d) -> _Stream | None:
        if d is None:
            log.warning("%s: no vehicle_local_position: no LocalPosition records", self.path.name)
            return None
        self._used.add("vehicle_local_position")
        t = d["timestamp"].astype(np.int64)
        names = ("x", "y", "z", "vx", "vy", "vz")
        values = np.column_stack([d[n] for n in names]).astype(float)
        valid = np.ones(len(t), dtype=bool)
        for flag in ("xy_valid", "z_valid", "v_xy_valid", "v_z_valid"):
            if flag in d:
                valid &= d[flag].astype(bool)
        self._bad("vehicle_local_position not valid (xy/z/v_xy/v_z_valid false)",
                  int(np.count_nonzero(~valid)))
        finite = np.isfinite(values).all(axis=1)
        self._bad("vehicle_local_position not finite", int(np.count_nonzero(valid & ~finite)))
        keep = valid & finite
        t, values = t[keep], values[keep]
        t_list = t.tolist()

        def make(i: int) -> tuple[Record, RawMessage]:
            v = values[i].tolist()
            ts = t_list[i]
            raw = {"timestamp": ts, **dict(zip(names, v, strict=True))}
            return LocalPosition(ts // 1000, *v), RawMessage("vehicle_local_position", raw)

        return _Stream(t, _P_POS, make)

    def _servo(self, topics: dict, params: dict[str, float]) -> tuple[_Stream | None, str, str]:
        motor_chan = _motor_channels(params)  # motor m (1-based) → 0-based main channel
        out = topics.get("actuator_outputs")
        no_main_motor = motor_chan is not None and not motor_chan  # PWM_MAIN_FUNC* assign no motor
        use_motors = "actuator_motors" in topics and (out is None or no_main_motor)
        if not use_motors and out is not None:
            t = out["timestamp"].astype(np.int64)
            n_ch = _array_len(out, "output", N_SERVO)
            vals = np.column_stack([out[f"output[{i}]"] for i in range(n_ch)]).astype(float)
            unused = np.zeros(vals.shape, dtype=bool)
            if "noutputs" in out:
                unused = np.arange(n_ch)[None, :] >= out["noutputs"].astype(np.int64)[:, None]
                vals[unused] = 0.0
            fin = vals[np.isfinite(vals)]
            normalised = fin.size > 0 and fin.max() > 0 and fin.max() <= 1.0 + 1e-6 and fin.min() >= -1 - 1e-6
            if normalised:
                lo, hi = _pwm_limits(params, list(range(n_ch)))
                pwm = np.where(np.isfinite(vals) & ~unused, lo + np.clip(vals, 0.0, 1.0) * (hi - lo), 0.0)
                log.info("%s: actuator_outputs are normalised; converted to µs with PWM_MAIN_MIN/MAX",
                         self.path.name)
            else:
                pwm = np.where(np.isfinite(vals), vals, 0.0)
                bad_range = int(np.count_nonzero((pwm < 0) | (pwm > 3000)))
                if bad_range:
                    log.warning("%s: %d actuator_outputs values outside 0..3000: not PWM µs (DShot, UAVCAN?)",
                                self.path.name, bad_range)
            order = _channel_order(motor_chan, n_ch)
            pwm = pwm[:, order]
            field_names = tuple(f"output[{i}]" for i in range(n_ch))
            raw_vals = vals
            source, scale = "actuator_outputs", "normalised" if normalised else "pwm"
        else:
            mot = topics.get("actuator_motors")
            if mot is None:
                log.warning("%s: neither actuator_outputs nor actuator_motors: no ServoOutput records",
                            self.path.name)
                return None, "", ""
            t = mot["timestamp"].astype(np.int64)
            n_m = _array_len(mot, "control", N_SERVO)
            raw_vals = np.column_stack([mot[f"control[{i}]"] for i in range(n_m)]).astype(float)
            chans = [(motor_chan or {}).get(m + 1, m) for m in range(n_m)]
            lo, hi = _pwm_limits(params, chans)
            pwm = np.where(np.isfinite(raw_vals), lo + np.clip(raw_vals, 0.0, 1.0) * (hi - lo), 0.0)
            field_names = tuple(f"control[{i}]" for i in range(n_m))
            source, scale = "actuator_motors", "normalised"
        self._used.add(source)
        pwm_i = np.zeros((len(t), N_SERVO), dtype=np.int64)
        pwm_i[:, :pwm.shape[1]] = np.rint(np.clip(pwm, 0, 65535)).astype(np.int64)[:, :N_SERVO]
        t_list = t.tolist()

        def make(i: int) -> tuple[Record, RawMessage]:
            ts = t_list[i]
            raw = {"timestamp": ts, **dict(zip(field_names, _json_floats(raw_vals[i]), strict=True))}
            return ServoOutput(ts, tuple(pwm_i[i].tolist())), RawMessage(source, raw)

        return _Stream(t, _P_SERVO, make), source, scale

    def _landed(self, d) -> _Stream | None:
        if d is None:
            return None
        t = d["timestamp"].astype(np.int64)
        flags = [n for n in ("landed", "maybe_landed", "ground_contact") if n in d]
        if not flags:
            return None
        self._used.add("vehicle_land_detected")
        cols = np.column_stack([d[n] for n in flags]).astype(np.int64)
        on_ground = cols.any(axis=1)
        state = np.where(on_ground, MAV_LANDED_STATE_ON_GROUND, MAV_LANDED_STATE_IN_AIR).tolist()
        t_list = t.tolist()

        def make(i: int) -> tuple[Record, RawMessage]:
            raw = {"timestamp": t_list[i], **dict(zip(flags, cols[i].tolist(), strict=True))}
            return LandedState(state[i]), RawMessage("vehicle_land_detected", raw)

        return _Stream(t, _P_LANDED, make)

    def _battery(self, d) -> _Stream | None:
        if d is None:
            return None
        if "voltage_filtered_v" not in d and "voltage_v" not in d:
            return None
        self._used.add("battery_status")
        t = d["timestamp"].astype(np.int64)
        v = d["voltage_filtered_v"] if "voltage_filtered_v" in d else d["voltage_v"]
        v = v.astype(float)
        if "voltage_filtered_v" in d and "voltage_v" in d:
            v = np.where(np.isfinite(v) & (v > 0), v, d["voltage_v"].astype(float))
        ok = np.isfinite(v) & (v > 0)
        if "connected" in d:
            ok &= d["connected"].astype(bool)
        volts = [x if good else None for x, good in zip(v.tolist(), ok.tolist(), strict=True)]
        t_list = t.tolist()

        def make(i: int) -> tuple[Record, RawMessage]:
            raw = {"timestamp": t_list[i], "voltage_v": volts[i]}
            return Battery(volts[i]), RawMessage("battery_status", raw)

        return _Stream(t, _P_BATT, make)

    def _heartbeats(self, topics: dict, params: dict[str, float], t_first: int, t_start: int, t_end: int,
                    n_data: int) -> tuple[int, list[_Stream], list[tuple[float, bool]]]:
        vs = topics.get("vehicle_status")
        if vs is not None and "arming_state" in vs:
            ts = vs["timestamp"].astype(np.int64)
            state = vs["arming_state"].astype(np.int64)
            armed = state == ARMING_STATE_ARMED
            name, state_field = "vehicle_status", "arming_state"
        elif "actuator_armed" in topics:
            aa = topics["actuator_armed"]
            ts = aa["timestamp"].astype(np.int64)
            state = aa["armed"].astype(np.int64)
            armed = state.astype(bool)
            name, state_field = "actuator_armed", "armed"
            log.warning("%s: no vehicle_status.arming_state; arming from actuator_armed", self.path.name)
        else:
            log.warning("%s: neither vehicle_status nor actuator_armed: no Heartbeat records", self.path.name)
            return 0, [], []
        if vs is not None and "system_type" in vs:
            mav_types = vs["system_type"].astype(np.int64)
            if name != "vehicle_status":
                mav_types = np.full(len(ts), int(mav_types[0]), dtype=np.int64)
        else:
            mav_types = np.full(len(ts), self._infer_mav_type(vs, topics, params), dtype=np.int64)
        self._used.add(name)
        changes = (np.flatnonzero(armed[1:] != armed[:-1]) + 1).astype(np.int64)
        t0 = max(t_first, int(t_start))
        n_ticks = max(0, min((t_end - t0) // HEARTBEAT_PERIOD_US, n_data))
        ticks = t0 + HEARTBEAT_PERIOD_US * np.arange(1, n_ticks + 1, dtype=np.int64)
        tick_src = np.clip(np.searchsorted(ts, ticks, side="right") - 1, 0, None)
        at = np.concatenate([[t_first], ts[changes], ticks]).astype(np.int64)
        src = np.concatenate([[0], changes, tick_src]).astype(np.int64)
        armed_l, state_l, type_l, ts_l = armed.tolist(), state.tolist(), mav_types.tolist(), ts.tolist()
        at_l, src_l = at.tolist(), src.tolist()

        def make(i: int) -> tuple[Record, RawMessage]:
            k = src_l[i]
            a = armed_l[k]
            raw = {"timestamp": at_l[i], "sample_timestamp": ts_l[k], state_field: state_l[k],
                   "system_type": type_l[k]}
            return (Heartbeat(type_l[k], MAV_AUTOPILOT_PX4, a, MAV_STATE_ACTIVE if a else MAV_STATE_STANDBY),
                    RawMessage(name, raw))

        first, rest = np.array([0]), np.arange(1, len(at))
        streams = [_Stream(at[first], _P_HB0, lambda i: make(0)),
                   _Stream(at[rest], _P_HB, lambda i: make(i + 1))]
        arming = [(t_first / 1e6, armed_l[0])]
        arming += [(ts_l[k] / 1e6, armed_l[k]) for k in changes.tolist()]
        return int(type_l[0]), streams, arming

    def _infer_mav_type(self, vs, topics: dict, params: dict[str, float]) -> int:
        if "MAV_TYPE" in params:
            return int(params["MAV_TYPE"])
        if vs is None or "vehicle_type" not in vs or int(vs["vehicle_type"][0]) != VEHICLE_TYPE_ROTARY_WING:
            return 0  # MAV_TYPE_GENERIC: the pipeline says it cannot model it
        n = int(params.get("CA_ROTOR_COUNT", 0))
        if not n:
            n = len(_motor_channels(params) or {})
        if not n and "actuator_motors" in topics:
            m = topics["actuator_motors"]
            n = sum(1 for i in range(12) if f"control[{i}]" in m and np.isfinite(m[f"control[{i}]"]).any())
        return MAV_TYPE_BY_ROTORS.get(n, 0)

    def _params(self, initial: list[tuple[str, float]], changed: list[tuple[int, str, float]],
                t_first: int) -> list[_Stream]:
        def make0(i: int) -> tuple[Record, RawMessage]:
            k, v = initial[i]
            return ParamValue(k, v), RawMessage("parameter", {"timestamp": t_first, "name": k, "value": v})

        def make1(i: int) -> tuple[Record, RawMessage]:
            t, k, v = changed[i]
            return ParamValue(k, v), RawMessage("parameter", {"timestamp": t, "name": k, "value": v})

        return [_Stream(np.full(len(initial), t_first, dtype=np.int64), _P_PARAM0, make0),
                _Stream(np.array([c[0] for c in changed], dtype=np.int64), _P_PARAM, make1)]

    def _faults(self, ulog, topics: dict) -> list[FaultEvent]:
        """Faults the log records: RflyMAD's ``rfly_ctrl_lxl``, PX4's MAV_CMD_INJECT_FAILURE, and logged
        messages that mention a fault or failure.

        ``rfly_ctrl_lxl`` (RflySim's fault-injection topic, 10 Hz) is all zeros until the injection; then
        ``index`` is the test case (the log's name: 1000000000), ``id`` the RflySim fault key (123450 =
        motor fault), ``mode`` 1, and ``controls[]`` the fault parameters (for a motor fault, the health
        factor of each motor, 0 = no thrust, 1 = healthy). An event is every change of that row; the
        first one not all zero is the injection.
        """
        events: list[FaultEvent] = []
        d = topics.get("rfly_ctrl_lxl")
        if d is not None:
            self._used.add("rfly_ctrl_lxl")
            names = [n for n in ("index", "id", "mode") if n in d]
            ctrl = sorted((n for n in d if n.startswith("controls[")), key=lambda n: int(n[9:-1]))
            rows = np.column_stack([d[n].astype(float) for n in names + ctrl]) if names + ctrl else None
            if rows is not None and len(rows):
                prev = np.zeros(rows.shape[1])
                for i in range(len(rows)):
                    r = rows[i]
                    if np.array_equal(r, prev, equal_nan=True):
                        continue
                    t_s = int(d["timestamp"][i]) / 1e6
                    if not np.any(r != 0):
                        events.append(FaultEvent(t_s, "rfly_ctrl_lxl: cleared (all zero)"))
                    else:
                        head = " ".join(f"{n}={_num(v)}" for n, v in zip(names, r[:len(names)], strict=True))
                        c = r[len(names):]
                        nz = np.flatnonzero(c)
                        shown = ", ".join(_num(v) for v in c[:nz[-1] + 1]) if nz.size else ""
                        events.append(FaultEvent(t_s, f"rfly_ctrl_lxl: {head} controls=[{shown}]"))
                    prev = r
        vc = topics.get("vehicle_command")
        if vc is not None and "command" in vc:
            for i in np.flatnonzero(vc["command"].astype(np.int64) == MAV_CMD_INJECT_FAILURE).tolist():
                what = " ".join(f"{label}={_num(float(vc[f'param{j}'][i]))}" for j, label in
                                ((1, "unit"), (2, "type"), (3, "instance")) if f"param{j}" in vc)
                events.append(FaultEvent(int(vc["timestamp"][i]) / 1e6,
                                         f"vehicle_command: MAV_CMD_INJECT_FAILURE {what}".rstrip()))
        for m in ulog.logged_messages:
            if FAULT_TEXT.search(m.message):
                events.append(FaultEvent(int(m.timestamp) / 1e6, f"log: {m.message.strip()}"))
        events.sort(key=lambda e: e.t_s)
        return events


def quat_to_euler_zyx(q: np.ndarray) -> np.ndarray:
    """Unit quaternions (n, 4) = (w, x, y, z), body to NED → (n, 3) roll, pitch, yaw (rad), ZYX order
    (as PX4's ``matrix::Eulerf`` of its DCM away from gimbal lock)."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.column_stack([roll, pitch, yaw])


def _motor_channels(params: dict[str, float]) -> dict[int, int] | None:
    """Motor (1-based) → 0-based main output channel from ``PWM_MAIN_FUNC<n>`` (101 = motor 1); None
    when the log has no such parameters (PX4 before control allocation: motors on channels 1..n)."""
    funcs = {int(k[13:]): int(v) for k, v in params.items()
             if k.startswith("PWM_MAIN_FUNC") and k[13:].isdigit()}
    if not funcs:
        return None
    return {f - 100: ch - 1 for ch, f in sorted(funcs.items()) if 101 <= f <= 112}


def _channel_order(motor_chan: dict[int, int] | None, n_ch: int) -> list[int]:
    """Column order that puts motor 1..n first (in PX4's motor order), then the other channels."""
    if not motor_chan:
        return list(range(n_ch))
    motors = [motor_chan[m] for m in sorted(motor_chan) if motor_chan[m] < n_ch]
    return motors + [c for c in range(n_ch) if c not in motors]


def _pwm_limits(params: dict[str, float], channels: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Per 0-based main channel: PWM_MAIN_MIN<n>/MAX<n>, else PWM_MAIN_MIN/MAX, else 1000/2000 µs
    (PX4 uses -1 for "not set")."""
    def one(prefix: str, ch: int, default: int) -> float:
        for name in (f"PWM_MAIN_{prefix}{ch + 1}", f"PWM_MAIN_{prefix}"):
            v = params.get(name)
            if v is not None and v > 0:
                return float(v)
        return float(default)

    lo = np.array([one("MIN", c, PWM_DEFAULT_MIN_US) for c in channels])
    hi = np.array([one("MAX", c, PWM_DEFAULT_MAX_US) for c in channels])
    return lo, hi


def _array_len(d: dict, name: str, limit: int) -> int:
    """How many of ``name[0]``, ``name[1]``, ... (at most ``limit``) the topic has, in a row."""
    n = 0
    while n < limit and f"{name}[{n}]" in d:
        n += 1
    return n


def _param_value(raw: object) -> float | None:
    """A parameter's value as a float; None if it is not a finite number (a corrupt file)."""
    try:
        v = float(raw)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def _json_floats(values: np.ndarray) -> list[float | None]:
    return [v if math.isfinite(v) else None for v in values.tolist()]


def _num(v: float) -> str:
    return str(int(v)) if float(v).is_integer() else f"{v:g}"
