"""``mavhealth info LOG``: what a tlog, DataFlash ``.bin`` or ULog is — autopilot, vehicle, frame, motors,
duration, time armed and airborne, the rates of the streams mavhealth needs — and whether mavhealth can
judge it, on which basis, before a replay (as PX4's ``ulog_info`` describes a ULog).

Fast: the log is read once through its ingest reader (:func:`mavhealth.ingest.sources.open_log`: the
same records a replay gets) and the vehicle is worked out by the replay's own
:class:`~mavhealth.vehicle_setup.VehicleSetup` (which autopilot is the vehicle, its MAV_TYPE, parameters,
motor outputs, its profile: a known one, or built from the log's parameters, or the error that says why
it cannot be) and :class:`~mavhealth.stream.RateCheck` (whether the attitude stream is fast enough for
the filter); no filter runs. Firmware, board and UTC come from
:func:`mavhealth.fleet.logmeta.read_log_meta` (a second, short read).

Airborne time: once the vehicle is modelled, the replay's own flight gate
(:class:`~mavhealth.estimate.gate.FlightGate`: armed, EXTENDED_SYS_STATE or the thrust command against
the hover thrust, and the height above where the vehicle stood) run over the log's output frames; the
replay counts only the steps it estimates, so its ``airborne_s`` can be a little shorter. A vehicle that
cannot be modelled has no thrust curve: its airborne time is from the flags and position alone (armed,
and in the air by EXTENDED_SYS_STATE, else more than 0.5 m above where it stood disarmed).
Rates are the median interval between the vehicle's samples of each stream (robust to gaps and bursts).
"""

from __future__ import annotations

import json
import math
import statistics
from dataclasses import asdict, dataclass, field
from pathlib import Path

from ..errors import InputError, MismatchError

STREAMS = ("attitude", "local_position", "servo_outputs")
STREAM_MESSAGES = {"attitude": "ATTITUDE", "local_position": "LOCAL_POSITION_NED",
                   "servo_outputs": "SERVO_OUTPUT_RAW"}
KINDS = {"TlogSource": "tlog", "DataflashSource": "dataflash", "UlogSource": "ulog"}  # fleet/work.py's
PROFILE_FROM = {"--vehicle": "given with --vehicle",
                "simulator (SIM_STUB)": "the simulator announced itself: parameter SIM_STUB"}
MAX_STEP_S = 1.0  # a longer step between samples is a gap: not counted as armed or airborne time
REBOOT_S = 1.0  # vehicle time going back more than this: a new boot (its span is added to the duration)
GROUND_MARGIN_M = 0.5  # as the flight gate's (mavhealth.config.MonitorConfig.ground_margin_m)
LANDED_AIRBORNE = (2, 4)  # MAV_LANDED_STATE in air, landing: as the flight gate reads them


@dataclass
class LogInfo:
    """What ``mavhealth info`` says of a log (its ``--json`` form is :meth:`as_dict`)."""

    path: str
    kind: str
    size_bytes: int
    messages: int = 0
    bad: int = 0
    sysid: int | None = None
    compid: int | None = None
    autopilot: str = ""
    autopilot_id: int | None = None
    firmware: str = ""
    board: str = ""
    utc_at_boot_s: float | None = None
    vehicle_type: str = ""
    mav_type: int | None = None
    frame: str = ""
    n_motors: int | None = None
    t_start_s: float | None = None
    t_end_s: float | None = None
    duration_s: float = 0.0
    boots: int = 0
    armed_s: float = 0.0
    airborne_s: float = 0.0
    airborne_from: str = "flags"  # "flight gate" (the replay's, on the thrust) or "flags" (flags, position)
    rates_hz: dict = field(default_factory=lambda: {s: None for s in STREAMS})
    samples: dict = field(default_factory=lambda: {s: 0 for s in STREAMS})
    parameters: int = 0
    can_judge: bool = False
    basis: str = ""  # "profile" (a known one), "log parameters", "balance" (slow stream), "" (cannot)
    profile: str = ""
    profile_from: str = ""
    why: str = ""  # why it cannot be judged ("" if it can)
    taken: list = field(default_factory=list)
    assumed: list = field(default_factory=list)
    notes: list = field(default_factory=list)

    def as_dict(self) -> dict:
        return asdict(self)


def _median_rate(times: list[float]) -> float | None:
    steps = [b - a for a, b in zip(times, times[1:], strict=False) if b > a]
    if not steps:
        return None
    return 1.0 / statistics.median(steps)


def _frame_of(params: dict[str, float]) -> str:
    from ..log_vehicle import ARDUPILOT_FRAMES

    if "FRAME_CLASS" in params:
        fc, ft = int(params["FRAME_CLASS"]), int(params.get("FRAME_TYPE", 1))
        name = ARDUPILOT_FRAMES.get((fc, ft))
        return f"{name} (FRAME_CLASS {fc}, FRAME_TYPE {ft})" if name else f"FRAME_CLASS {fc}, FRAME_TYPE {ft}"
    if "FRAME" in params:  # ArduCopter 3.x
        return f"FRAME {int(params['FRAME'])}"
    if params.get("CA_ROTOR_COUNT"):
        out = f"{int(params['CA_ROTOR_COUNT'])} rotors (CA_ROTOR_COUNT)"
        if "SYS_AUTOSTART" in params:
            out += f", airframe SYS_AUTOSTART {int(params['SYS_AUTOSTART'])}"
        return out
    if "SYS_AUTOSTART" in params:
        return f"airframe SYS_AUTOSTART {int(params['SYS_AUTOSTART'])}"
    return ""


class _Flight:
    """Duration, armed and airborne time from the vehicle's timed records, in order."""

    def __init__(self) -> None:
        self.t_first: float | None = None
        self.t_last: float | None = None
        self.seg_start: float | None = None
        self.duration_s = 0.0
        self.boots = 0
        self.armed_s = 0.0
        self.airborne_s = 0.0
        self.armed = False
        self.landed: int | None = None
        self.ground_d_m: float | None = None
        self.d_m: float | None = None

    def at(self, t_s: float) -> None:
        if not math.isfinite(t_s):
            return
        if self.t_last is None:
            self.t_first = self.seg_start = self.t_last = t_s
            self.boots = 1
            return
        if t_s < self.t_last - REBOOT_S:  # a reboot: a new time line
            self.duration_s += self.t_last - self.seg_start
            self.seg_start = self.t_last = t_s
            self.boots += 1
            return
        dt = t_s - self.t_last
        if dt <= 0:
            return
        if dt <= MAX_STEP_S and self.armed:
            self.armed_s += dt
            if self._airborne():
                self.airborne_s += dt
        self.t_last = t_s

    def position(self, d_m: float) -> None:
        if math.isfinite(d_m):
            self.d_m = d_m
            if not self.armed:
                self.ground_d_m = d_m

    def _airborne(self) -> bool:
        if self.landed:
            return self.landed in LANDED_AIRBORNE
        if self.ground_d_m is not None and self.d_m is not None:
            return self.ground_d_m - self.d_m > GROUND_MARGIN_M
        return False

    def total_s(self) -> float:
        if self.t_last is None:
            return 0.0
        return self.duration_s + (self.t_last - self.seg_start)


class _Timeline:
    """The output frames and positions of the vehicle, kept to run the replay's flight gate over them once
    the vehicle's thrust curve is known (at the end of the read)."""

    def __init__(self) -> None:
        self.events: list[tuple] = []

    def frame(self, t_s: float, flight: _Flight, battery_v, pwm_us, channels: list[int]) -> None:
        try:
            pwm = tuple(float(pwm_us[c]) for c in channels)
        except IndexError:
            return
        self.events.append((t_s, flight.armed, flight.landed, flight.d_m, battery_v, pwm))

    def position(self, d_m: float, armed: bool) -> None:
        self.events.append((None, armed, d_m))

    def gate(self, profile, curve, cfg) -> tuple[float, float] | None:
        """(armed s, airborne s) by the flight gate of a replay (:class:`~mavhealth.estimate.gate.
        FlightGate` on the mean thrust fraction), or None without output frames of the vehicle's motors."""
        import numpy as np

        from ..estimate.gate import FlightGate

        gate = FlightGate(profile.hover_fraction, cfg.liftoff_s, cfg.ground_margin_m)
        armed_s = airborne_s = 0.0
        last_t = None
        frames = 0
        for ev in self.events:
            if ev[0] is None:
                gate.position(ev[2], ev[1])
                continue
            t_s, armed, landed, d_m, battery_v, pwm = ev
            if len(pwm) != profile.n_motors:
                continue
            frames += 1
            frac = curve.fraction(np.asarray(pwm), battery_v)
            state = gate.update(t_s, armed, landed, float(np.sum(frac)) / len(frac), d_m)
            if last_t is not None and 0.0 < t_s - last_t <= MAX_STEP_S:
                if armed:
                    armed_s += t_s - last_t
                if state == "airborne":
                    airborne_s += t_s - last_t
            last_t = t_s
        return (armed_s, airborne_s) if frames else None


def log_info(path: str | Path, vehicle: str | None = None, sysid: int | None = None) -> LogInfo:
    """What the log at ``path`` is and whether mavhealth can judge it (see the module doc); ``vehicle``:
    a profile as for ``replay --vehicle``; ``sysid``: the vehicle's system id (default: the first
    autopilot heartbeat). Raises :class:`~mavhealth.errors.InputError` for a log that cannot be read."""
    from ..config import MIN_RATE_HZ, MonitorConfig
    from ..fleet.logmeta import read_log_meta
    from ..identity import AUTOPILOT_NAMES
    from ..ids import type_name
    from ..ingest.records import (
        Attitude,
        Battery,
        Heartbeat,
        LandedState,
        LocalPosition,
        ParamValue,
        ServoOutput,
    )
    from ..ingest.sources import open_log
    from ..sinks.summary import MIN_JUDGED_S
    from ..stream import RateCheck
    from ..vehicle import load_profile
    from ..vehicle_setup import VehicleSetup

    p = Path(path)
    if p.is_dir():
        raise InputError(f"{p}: is a directory, not a log")
    src = open_log(p)
    kind = KINDS.get(type(src).__name__, type(src).__name__)
    info = LogInfo(str(p), kind, p.stat().st_size)
    profile = load_profile(vehicle) if vehicle else None
    notes: list[str] = []
    cfg = MonitorConfig(sysid=sysid)
    channels: list[list[int]] = [list(range(8))]
    setup = VehicleSetup(profile, cfg, notes, lambda chans: channels.__setitem__(0, list(chans)))
    rate = RateCheck(MIN_RATE_HZ, [])
    flight = _Flight()
    times: dict[str, list[float]] = {s: [] for s in STREAMS}
    timeline = _Timeline()
    model_error = ""
    for rec, _raw in src:
        if not setup.accepts(rec):
            continue
        if isinstance(rec, Attitude):
            t = rec.t_boot_ms / 1e3
            times["attitude"].append(t)
            rate.take(rec.t_boot_ms)
            flight.at(t)
        elif isinstance(rec, ServoOutput):
            t = rec.t_boot_us / 1e6
            if rec.port == 0:
                times["servo_outputs"].append(t)
            merged = setup.paired(rec)
            if merged is not None and merged.port == 0:
                timeline.frame(t, flight, setup.battery_v, merged.pwm_us, channels[0])
            flight.at(t)
        elif isinstance(rec, LocalPosition):
            t = rec.t_boot_ms / 1e3
            times["local_position"].append(t)
            flight.position(rec.d_m)
            timeline.position(rec.d_m, flight.armed)
            flight.at(t)
        elif isinstance(rec, Battery):
            setup.battery_v = rec.voltage_v
        elif isinstance(rec, Heartbeat):
            flight.armed = bool(rec.armed)
            if info.mav_type is None:
                info.mav_type = rec.mav_type
            if not model_error:
                try:
                    setup.heartbeat(rec)
                except (InputError, MismatchError) as exc:
                    model_error = str(exc)
        elif isinstance(rec, ParamValue):
            setup.param(rec, False, flight.t_last)
        elif isinstance(rec, LandedState):
            flight.landed = rec.landed_state
    stats = src.stats
    info.messages, info.bad = int(stats.messages), int(stats.bad)
    if stats.messages == 0:
        raise InputError(f"{p}: no usable message found ({stats.bad} bad): not a log mavhealth reads")
    if getattr(stats, "stopped", None):
        notes.append(f"reading stopped early: {stats.stopped}")
    info.sysid, info.compid = setup.sysid, setup.compid
    if setup.autopilot is not None:
        info.autopilot_id = setup.autopilot
        info.autopilot = AUTOPILOT_NAMES.get(setup.autopilot, f"MAV_AUTOPILOT {setup.autopilot}")
    if info.mav_type is not None:
        info.vehicle_type = type_name(info.mav_type)
    info.parameters = len(setup.params)
    info.frame = _frame_of(setup.params)
    info.t_start_s, info.t_end_s = flight.t_first, flight.t_last
    info.duration_s, info.boots = round(flight.total_s(), 3), flight.boots
    for s in STREAMS:
        info.samples[s] = len(times[s])
        r = _median_rate(times[s])
        info.rates_hz[s] = None if r is None else round(r, 2)
    if setup.vehicle_type is not None:
        info.n_motors = setup.n_motors

    why = model_error or setup.why_not() or ""
    if not why:
        try:
            prof = setup.ensure_profile()
        except (InputError, MismatchError) as exc:
            why = f"cannot be modelled: {exc}"
        else:
            info.profile, info.n_motors = prof.name, prof.n_motors
            info.profile_from = setup.profile_from or ""
            if setup.profile_notes is not None:
                info.taken, info.assumed = list(setup.profile_notes[0]), list(setup.profile_notes[1])
            info.basis = "log parameters" if prof.source == "log" else "profile"
            gated = timeline.gate(prof, setup.thrust_curve(), cfg)
            if gated is not None:
                flight.armed_s, flight.airborne_s = gated
                info.airborne_from = "flight gate"
    elif model_error:
        why = f"cannot be modelled: {model_error}"
    if not why and flight.armed_s == 0.0 and flight.t_last is not None:
        why = "it never flew: the vehicle is not armed in this log"
    if not why and rate.too_slow_hz is not None:
        info.basis = "balance"
        notes.append(rate.refusal or f"ATTITUDE at {rate.too_slow_hz:.1f} Hz")
    if not why and 0 < flight.airborne_s < MIN_JUDGED_S:
        notes.append(f"only about {flight.airborne_s:.1f} s airborne: a motor needs {MIN_JUDGED_S:g} s "
                     "judged in flight for a healthy verdict")
    if not why and flight.airborne_s == 0.0 and flight.armed_s > 0:
        notes.append("no airborne time found: the vehicle may not have flown")
    info.armed_s, info.airborne_s = round(flight.armed_s, 3), round(flight.airborne_s, 3)
    info.why = why
    info.can_judge = not why
    info.notes = list(dict.fromkeys(notes))
    meta = read_log_meta(p, kind, setup.sysid, setup.compid)
    info.firmware, info.board, info.utc_at_boot_s = meta.firmware, meta.board_id, meta.utc_at_boot_s
    return info


def _fmt_s(s: float | None) -> str:
    if s is None:
        return "?"
    m, sec = divmod(s, 60.0)
    return f"{s:.1f} s" if s < 60 else f"{s:.1f} s ({int(m)} min {sec:02.0f} s)"


def format_info(info: LogInfo) -> str:
    """The text form of ``mavhealth info``: one aligned line per fact."""
    import time

    rows: list[tuple[str, str]] = []
    kinds = {"tlog": "MAVLink tlog", "dataflash": "ArduPilot DataFlash log", "ulog": "PX4 ULog"}
    rows.append(("log", f"{kinds.get(info.kind, info.kind)}, {info.size_bytes / 1e6:.2f} MB, "
                 f"{info.messages} messages used ({info.bad} bad)"))
    ap = info.autopilot or "? (no autopilot heartbeat)"
    if info.firmware:
        ap += f", firmware {info.firmware}"
    if info.board:
        ap += f", {info.board}"
    rows.append(("autopilot", ap))
    veh = info.vehicle_type or "?"
    if info.sysid is not None:
        veh = f"system {info.sysid} component {info.compid}: {veh}"
    if info.frame:
        veh += f", frame {info.frame}"
    if info.n_motors:
        veh += f", {info.n_motors} motors"
    rows.append(("vehicle", veh))
    when = ""
    if info.utc_at_boot_s is not None and info.t_start_s is not None:
        when = time.strftime("%Y-%m-%d %H:%M:%S UTC, ", time.gmtime(info.utc_at_boot_s + info.t_start_s))
    span = ("" if info.t_start_s is None else
            f" (vehicle time {info.t_start_s:.1f}–{info.t_end_s:.1f} s"
            + (f", {info.boots} boots" if info.boots > 1 else "") + ")")
    how = "" if info.airborne_from == "flight gate" else " (from the flags and position)"
    rows.append(("duration", f"{when}{_fmt_s(info.duration_s)}{span}; armed {_fmt_s(info.armed_s)}, "
                 f"airborne {_fmt_s(info.airborne_s)}{how}"))
    rates = []
    for s in STREAMS:
        r = info.rates_hz[s]
        rates.append(f"{s.replace('_', ' ')} " + ("none" if r is None else f"{r:.3g} Hz")
                     + f" ({info.samples[s]})")
    rows.append(("streams", ", ".join(rates)))
    rows.append(("parameters", str(info.parameters)))
    if info.can_judge:
        built = info.profile_from == "the log's parameters"
        whence = PROFILE_FROM.get(info.profile_from, info.profile_from)
        model = ("a vehicle built from the log's parameters" if built
                 else f"the known profile {info.profile} ({whence})")
        if info.basis == "balance":
            verdict = ("yes, on the flight's steady balance only: the attitude stream is too slow for the "
                       f"filter; with {model}")
        elif built:
            verdict = (f"yes, with {model}, identified from its first settled seconds of flight "
                       "(replay --identify auto)")
        else:
            verdict = f"yes, with {model}"
    else:
        verdict = f"no: {info.why}"
    rows.append(("judged", verdict))
    if info.taken:
        rows.append(("from the log", "; ".join(info.taken)))
    if info.assumed:
        rows.append(("assumed", "; ".join(info.assumed)))
    for note in info.notes:
        rows.append(("note", note))
    width = max(len(k) for k, _ in rows)
    return f"{info.path}\n" + "\n".join(f"  {k:<{width}}  {v}" for k, v in rows)


def info_json(info: LogInfo) -> str:
    return json.dumps(info.as_dict(), indent=2)
