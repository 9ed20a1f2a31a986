"""The first pass over a DataFlash log: what the log is (:class:`LogFacts`) — the frame, the motors'
channels, the spin-arm PWM, the first arming event, which message types carry the rates, position and
battery, and the time field and scale of each — read from PARM, MSG, ARM and EV (about 1 % of a log).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

from ...errors import InputError
from .frame import FRAME_CLASS_NAMES, FRAME_MAV_TYPE, _frame_class, _frame_from_idle_outputs, _spin_arm_pwm
from .outputs import N_SERVO, RCOU_OUTPUTS, _output_groups, _servo_function_output
from .reader import _columns, _matching, _present, _scale_of

log = logging.getLogger("mavhealth.ingest.dataflash")  # one logger for the package, as before its split

MAV_TYPE_GENERIC = 0
EV_ARMED, EV_DISARMED = 10, 11


@dataclass(frozen=True)
class LogFacts:
    """What the first pass found: the frame (and where from), motor channels, arming, the types to read."""

    frame_class: int | None
    frame_from: str
    mav_type: int
    # 0-based servo channels of the motors, as at the start of the log: every output with a motor's
    # SERVOn_FUNCTION when all are below 15, else the lowest output of each motor (the one read)
    motor_channels: tuple[int, ...]
    spin_arm_pwm_us: float
    first_arming: bool | None  # the first arming event: True armed, False disarmed, None: none at all
    rate_type: str | None  # "RATE" or "IMU"
    position_type: str | None  # "XKF1" or "NKF1"
    battery_type: str | None  # "BAT" or "CURR"
    servo_fields: tuple[str, ...]  # RCOU's C1..Cn (or Ch1..Chn, Chan1..Chann in 3.x logs)
    types: frozenset[str] = field(default_factory=frozenset)  # what the second pass reads
    # per type read: its time field and µs per unit ("TimeUS", 1) or ("TimeMS", 1000); types without
    # one (PARM, EV of 3.x logs) are not in it and take the time of the message before them
    time_fields: dict = field(default_factory=dict)
    angle_scale: float = 1.0  # ATT Roll/Pitch/Yaw → degrees (0.01 where they are raw centidegrees)
    volt_scale: float = 1.0  # battery Volt → V (0.01 for the int16 centivolts of 3.x CURR)
    # a motor on an output above 14: RCOU and the RCO2/RCO3 of the log are combined into 32-channel
    # ServoOutputs; per message, its (field, 0-based output) pairs. Empty: RCOU alone, 16 channels
    output_fields: dict = field(default_factory=dict)
    needed_groups: frozenset[str] = field(default_factory=frozenset)  # RCO2/RCO3 a motor is read from


def _file_span_us(reader, facts: LogFacts) -> tuple[int, int] | None:
    """(first, last) vehicle time of the file: the median, over the timed types read, of the time of
    their first and of their last message (one corrupt time does not move it)."""
    firsts, lasts = [], []
    for name, (fname, scale) in facts.time_fields.items():
        t = reader.name_to_id.get(name)
        if t is None or not reader.counts[t]:
            continue
        for ofs, out in ((reader.offsets[t][0], firsts), (reader.offsets[t][-1], lasts)):
            try:
                reader.offset = ofs
                m = reader._parse_next()
                v = getattr(m, fname, None) if m is not None else None
            except Exception:  # noqa: BLE001 - a corrupt message: left out of the median
                v = None
            if isinstance(v, int) and v >= 0:
                out.append(v * scale)
    if not firsts or not lasts:
        return None
    first, last = sorted(firsts)[len(firsts) // 2], sorted(lasts)[len(lasts) // 2]
    return (first, last) if last >= first else None


def _first_pass(reader, path: Path) -> LogFacts:
    """Frame, motor channels, spin-arm PWM and the first arming event, from PARM, MSG, ARM and EV."""
    present = _present(reader)
    params: dict[str, float] = {}  # first value of each
    frame_msg: str | None = None
    first_arming: bool | None = None
    high_motor_outputs: set[int] = set()  # 0-based outputs above 14 given a motor's function at any time
    for m in _matching(reader, ["PARM", "MSG", "ARM", "EV"], []):
        t = m.get_type()
        if t == "PARM":
            v = getattr(m, "Value", None)
            if not isinstance(getattr(m, "Name", None), str):
                continue
            if isinstance(v, float) and math.isfinite(v):
                params.setdefault(m.Name, v)
                out = _servo_function_output(m.Name)
                if out is not None and out >= RCOU_OUTPUTS and 33 <= v <= 40:
                    high_motor_outputs.add(out)
        elif t == "MSG":
            text = getattr(m, "Message", None)
            if frame_msg is None and isinstance(text, str) and text.startswith("Frame: "):
                frame_msg = text[len("Frame: "):].split("/")[0].strip().upper()
        elif first_arming is None:
            first_arming = _arming_of(m)
    channels = sorted((int(v) - 33, out) for name, v in params.items()
                      if (out := _servo_function_output(name)) is not None and 33 <= v <= 40)
    frame_class, frame_from = _frame_class(params, channels, frame_msg)
    if frame_class is None and "RCOU" in present:
        frame_class, frame_from = _frame_from_idle_outputs(reader, _spin_arm_pwm(params))
    if frame_class in FRAME_MAV_TYPE:
        mav_type = FRAME_MAV_TYPE[frame_class]
        if frame_class == 5:
            log.warning("FRAME_CLASS 5 (Y6) reported as a HEXAROTOR: its coaxial motor pairs are not the "
                        "flat hexa the model assumes")
    else:
        mav_type = MAV_TYPE_GENERIC
        what = (f"FRAME_CLASS {frame_class} ({FRAME_CLASS_NAMES.get(frame_class, 'unknown')})"
                if frame_class is not None else "an unknown frame")
        log.warning("the log is of %s: reported as MAV_TYPE_GENERIC, which mavhealth does not model", what)
    n_motors = {2: 4, 13: 6, 14: 8}.get(mav_type, 4)
    if not channels:
        motor_channels = tuple(range(n_motors))
    elif all(c < RCOU_OUTPUTS for _, c in channels):
        motor_channels = tuple(c for _, c in channels)
    else:  # the lowest output of each motor (ArduPilot drives every output of a motor alike)
        lowest: dict[int, int] = {}
        for motor, c in channels:
            lowest.setdefault(motor, c)
        motor_channels = tuple(lowest[motor] for motor in sorted(lowest))
    rate_type = "RATE" if "RATE" in present else ("IMU" if "IMU" in present else None)
    position_type = "XKF1" if "XKF1" in present else ("NKF1" if "NKF1" in present else None)
    if position_type is None and "EKF1" in present:  # ArduCopter 3.1–3.3: EKF1 is the only EKF
        if params.get("AHRS_EKF_USE", 1.0) != 0:
            position_type = "EKF1"
        else:
            log.info("%s: AHRS_EKF_USE is 0: the EKF of EKF1 did not fly the vehicle (its estimate may "
                     "have diverged unnoticed); no local position: attitude-only steps", path.name)
    battery_type = "BAT" if "BAT" in present else ("CURR" if "CURR" in present else None)
    servo_fields: tuple[str, ...] = ()
    if "RCOU" in present:
        cols = _columns(reader, "RCOU")
        for prefix in ("C", "Ch", "Chan"):  # 3.4+: C1..C14; 3.2/3.3: Ch1..Ch12; 3.0/3.1: Chan1..Chan8
            servo_fields = tuple(f"{prefix}{i}" for i in range(1, N_SERVO + 1) if f"{prefix}{i}" in cols)
            if servo_fields:
                break
    output_fields, needed_groups = _output_groups(reader, path, present, channels, motor_channels,
                                                  high_motor_outputs, servo_fields)
    types = {"PARM", "ARM", "EV", "ATT", "RCOU"} | {t for t in (rate_type, position_type, battery_type) if t}
    types |= set(output_fields) - {"RCOU"}
    types &= present
    if not types & {"ATT", "RCOU", "PARM"}:
        raise InputError(f"{path}: a DataFlash log without ATT, RCOU or PARM messages")
    time_fields = {}
    for t in types:
        cols = _columns(reader, t)
        if "TimeUS" in cols:
            time_fields[t] = ("TimeUS", 1)
        elif "TimeMS" in cols:
            time_fields[t] = ("TimeMS", 1000)
    untimed = sorted(t for t in types & {"ATT", "RCOU"} if t not in time_fields)
    if untimed:
        raise InputError(f"{path}: {', '.join(untimed)} without a TimeUS or TimeMS field (a DataFlash log "
                         "older than ArduCopter 3.1, or a corrupt FMT): no vehicle time to read it by")
    if "RCOU" in types and not servo_fields:
        raise InputError(f"{path}: RCOU without C1.., Ch1.. or Chan1.. fields: no motor outputs to read")
    if "ATT" in types and not {"Roll", "Pitch", "Yaw"} <= set(_columns(reader, "ATT")):
        raise InputError(f"{path}: ATT without Roll, Pitch and Yaw fields: no attitude to read")
    return LogFacts(frame_class, frame_from, mav_type, motor_channels, _spin_arm_pwm(params), first_arming,
                    rate_type, position_type, battery_type, servo_fields, frozenset(types), time_fields,
                    _scale_of(reader, "ATT", "Roll", "hHiI"), _scale_of(reader, battery_type, "Volt", "hH"),
                    output_fields, needed_groups)


def _arming_of(m) -> bool | None:
    """True/False for an ARM or EV message that arms/disarms, None for other events."""
    if m.get_type() == "ARM":
        state = getattr(m, "ArmState", None)
        return None if state is None else bool(state)
    ev = getattr(m, "Id", None)
    return True if ev == EV_ARMED else (False if ev == EV_DISARMED else None)


def _arming_story(f: LogFacts) -> str:
    if f.first_arming is True:
        return "armed from the arming events"
    first = "no arming event" if f.first_arming is None else "first arming event a disarm"
    return f"{first}: armed once the motors are at the spin-arm PWM ({f.spin_arm_pwm_us:.0f} µs)"
