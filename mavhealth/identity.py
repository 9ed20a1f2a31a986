"""What identifies the vehicle a flight was flown by, so that a baseline is used only on its own vehicle.

A baseline (:class:`mavhealth.steady.Baseline`) cancels one airframe's own asymmetry; applied to another
airframe it cancels the wrong one and can hide a fault or invent one. So the baseline carries the
:class:`VehicleIdentity` of its flight, and a flight that uses it is checked against it
(:func:`check_baseline`): a field that differs refuses the baseline in one line naming the field; a field
missing on either side (an old log, a live link that did not send the parameter, a vehicle with no
serial number) is not compared, and is reported as unchecked.

What the real logs carry (``../shared/data/real``), and what is taken:

- **autopilot**: MAV_AUTOPILOT of the vehicle's HEARTBEAT (3 ArduPilot, 12 PX4; a DataFlash log's is
  synthesised as 3, a ULog's as 12);
- **profile**: the vehicle profile the flight was modelled with (``--vehicle NAME``, ``sitl-quad`` for
  the simulator, ``from-log`` for one built from the parameters);
- **motors**: the motor count of that profile;
- **frame**: ArduPilot FRAME_CLASS / FRAME_TYPE (old ArduCopter: FRAME); PX4 SYS_AUTOSTART,
  CA_ROTOR_COUNT and the CA_ROTORn_PX / _PY / _KM geometry;
- **sysid**: the MAVLink system id the vehicle is configured with, SYSID_THISMAV / MAV_SYS_ID (a
  parameter, not the HEARTBEAT's: DataFlash and ULog sources synthesise that as 1);
- **board**: ``simulator`` when the bundled simulator announces itself (SIM_STUB), else ArduPilot's
  BRD_TYPE (the rrc_ftc prototype: 24; ArduPilot's own SITL logs have none);
- **sensors**: the device ids of the flight controller's first IMU, INS_ACC_ID / INS_GYR_ID (ArduPilot),
  CAL_ACC0_ID / CAL_GYRO0_ID (PX4): bus, address and chip, so the same for two boards of one model and
  different across models (the rrc_ftc prototype's INS_ACC_ID is 2621706, ArduPilot SITL's 2753028);
- **uid**: a unique id where there is one: ArduPilot BRD_SERIAL_NUM when it is set (every ArduPilot
  log here has 0, i.e. unset), or the PX4 ULog ``sys_uuid`` info field (the RflyMAD FMU-v5 flight has
  one, the SITL ones do not), passed in by whoever has the source. The board id ArduPilot writes as a
  DataFlash MSG text line and the uid of MAVLink's AUTOPILOT_VERSION are not read.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from .errors import InputError, MismatchError
from .ids import MOTORS_OF_TYPE, SIM_PARAM
from .log_vehicle import ARDUPILOT_FRAMES

if TYPE_CHECKING:  # only for annotations: steady imports this module
    from .steady import Baseline

AUTOPILOT_NAMES = {0: "generic", 3: "ArduPilot", 4: "OpenPilot", 12: "PX4", 14: "SMACCMPilot",
                   16: "ASLUAV", 18: "INAV"}
FRAME_PARAMS = ("FRAME_CLASS", "FRAME_TYPE", "FRAME", "SYS_AUTOSTART", "CA_ROTOR_COUNT")
ROTOR_FIELDS = ("PX", "PY", "KM")
SYSID_PARAMS = ("SYSID_THISMAV", "MAV_SYS_ID")
SENSOR_PARAMS = ("INS_ACC_ID", "INS_GYR_ID", "CAL_ACC0_ID", "CAL_GYRO0_ID")
# the parameters the identity is made of, beyond the frame's (for a live link to ask for)
IDENTITY_PARAMS = (*FRAME_PARAMS, *SYSID_PARAMS, "BRD_TYPE", "BRD_SERIAL_NUM", *SENSOR_PARAMS)
MAX_ROTORS = 16
PARAM_TOLERANCE = 1e-3  # parameters travel as float32: geometry compared to this, ids exactly after rounding
FIELDS = ("autopilot", "motors", "frame", "profile", "sysid", "board", "sensors", "uid")


def _num(v: float) -> str:
    """A parameter value as written: ids and classes whole, geometry to float32's precision."""
    return str(int(v)) if float(v).is_integer() and abs(v) < 1e15 else f"{v:.6g}"


def _params(values) -> tuple[tuple[str, float], ...]:
    return tuple(sorted((str(k), float(v)) for k, v in values))


@dataclass(frozen=True)
class VehicleIdentity:
    """What identifies a vehicle (see the module docstring). None / "" / () is "not known": such a field
    is not compared. ``frame`` and ``sensors`` are sorted (parameter name, value) pairs."""

    autopilot: int | None = None
    profile: str = ""
    motors: int | None = None
    frame: tuple[tuple[str, float], ...] = ()
    sysid: int | None = None
    board: str = ""
    sensors: tuple[tuple[str, float], ...] = ()
    uid: str = ""

    @property
    def autopilot_name(self) -> str:
        if self.autopilot is None:
            return "?"
        return f"{AUTOPILOT_NAMES.get(self.autopilot, 'MAV_AUTOPILOT')} ({self.autopilot})"

    @property
    def frame_name(self) -> str:
        """"quad-x (FRAME_CLASS 1, FRAME_TYPE 1)", "SYS_AUTOSTART 4001, CA_ROTOR geometry", or ""."""
        f = dict(self.frame)
        parts = [f"{k} {_num(f[k])}" for k in FRAME_PARAMS if k in f]
        if any(k.startswith("CA_ROTOR") and k != "CA_ROTOR_COUNT" for k in f):
            parts.append("CA_ROTOR geometry")
        name = ARDUPILOT_FRAMES.get((int(f["FRAME_CLASS"]), int(f.get("FRAME_TYPE", 1)))) \
            if "FRAME_CLASS" in f else None
        text = ", ".join(parts)
        return f"{name} ({text})" if name else text

    def describe(self) -> str:
        """One line for messages: "autopilot ArduPilot (3), profile 'from-log', 4 motors, frame quad-x
        (FRAME_CLASS 1, FRAME_TYPE 1), sysid 1, board BRD_TYPE 24, ..." (unknown fields left out)."""
        out = [f"autopilot {self.autopilot_name}"] if self.autopilot is not None else []
        if self.profile:
            out.append(f"profile {self.profile!r}")
        if self.motors is not None:
            out.append(f"{self.motors} motors")
        if self.frame:
            out.append(f"frame {self.frame_name}")
        if self.sysid is not None:
            out.append(f"sysid {self.sysid}")
        if self.board:
            out.append(f"board {self.board}")
        if self.sensors:
            out.append("sensors " + " ".join(f"{k} {_num(v)}" for k, v in self.sensors))
        if self.uid:
            out.append(f"uid {self.uid}")
        return ", ".join(out) or "nothing known"

    def to_json(self) -> dict:
        """For the baseline file; ``autopilot_name`` and ``frame_name`` are for people and not read."""
        return {"autopilot": self.autopilot, "autopilot_name": self.autopilot_name if self.autopilot
                is not None else "", "profile": self.profile, "motors": self.motors,
                "frame": dict(self.frame), "frame_name": self.frame_name, "sysid": self.sysid,
                "board": self.board, "sensors": dict(self.sensors), "uid": self.uid}

    @classmethod
    def from_json(cls, d, name: str = "") -> VehicleIdentity:
        """What :meth:`to_json` wrote; anything else is refused naming the field (``identity.FIELD``)."""
        def bad(field: str, expected: str, got) -> InputError:
            return InputError(f"baseline {name}: identity.{field}: expected {expected}, got {got!r}"[:300])

        if not isinstance(d, dict):
            raise bad("", "an object", type(d).__name__)

        def integer(field: str, lo: int, hi: int) -> int | None:
            v = d.get(field)
            if v is not None and not (isinstance(v, int) and not isinstance(v, bool) and lo <= v <= hi):
                raise bad(field, f"null or an integer {lo}-{hi}", v)
            return v

        def text(field: str) -> str:
            v = d.get(field, "")
            if not (isinstance(v, str) and len(v) <= 100):
                raise bad(field, "a string of at most 100 characters", v)
            return v

        def params(field: str) -> tuple[tuple[str, float], ...]:
            v = d.get(field, {})
            if not (isinstance(v, dict) and len(v) <= 4 * MAX_ROTORS + len(FRAME_PARAMS) and all(
                    isinstance(k, str) and len(k) <= 16 and isinstance(x, int | float)
                    and not isinstance(x, bool) and math.isfinite(x) for k, x in v.items())):
                raise bad(field, "an object of parameter names (≤ 16 characters) to finite numbers", v)
            return _params(v.items())

        return cls(autopilot=integer("autopilot", 0, 255), profile=text("profile"),
                   motors=integer("motors", 1, MAX_ROTORS), frame=params("frame"),
                   sysid=integer("sysid", 0, 255), board=text("board"), sensors=params("sensors"),
                   uid=text("uid"))


def vehicle_identity(monitor, uid: str = "") -> VehicleIdentity:
    """The identity of the vehicle a :class:`~mavhealth.pipeline.HealthMonitor` is following, from its
    HEARTBEAT, its parameters and its profile — so call it once the vehicle is known (its profile
    chosen: in ``_choose_basis`` or after a run; before that the profile is unknown and the motor count
    is the HEARTBEAT's MAV_TYPE's). ``uid``: a unique id the source knows and the records
    do not carry (a ULog's ``sys_uuid``, :func:`source_uid`); else BRD_SERIAL_NUM when it is set."""
    p = monitor.params
    profile = monitor.profile
    frame = {k: p[k] for k in FRAME_PARAMS if k in p}
    n_rotors = int(p.get("CA_ROTOR_COUNT", 0))
    if 0 < n_rotors <= MAX_ROTORS:
        for i in range(n_rotors):
            frame.update({f"CA_ROTOR{i}_{f}": p[f"CA_ROTOR{i}_{f}"] for f in ROTOR_FIELDS
                          if f"CA_ROTOR{i}_{f}" in p})
    sysid = next((int(p[k]) for k in SYSID_PARAMS if k in p and 0 < p[k] <= 255), None)
    if p.get(SIM_PARAM, 0) > 0:
        board = "simulator"
    elif "BRD_TYPE" in p:
        board = f"BRD_TYPE {_num(p['BRD_TYPE'])}"
    else:
        board = ""
    sensors = {k: float(round(p[k])) for k in SENSOR_PARAMS if p.get(k)}  # 0: no such sensor
    if not uid and p.get("BRD_SERIAL_NUM"):
        uid = f"BRD_SERIAL_NUM {_num(p['BRD_SERIAL_NUM'])}"
    motors = profile.n_motors if profile is not None else MOTORS_OF_TYPE.get(monitor.vehicle_type)
    return VehicleIdentity(autopilot=monitor.autopilot, profile=profile.name if profile is not None else "",
                           motors=motors,
                           frame=_params(frame.items()), sysid=sysid, board=board,
                           sensors=_params(sensors.items()), uid=uid)


def source_uid(source) -> str:
    """A unique id the source itself knows: the ``sys_uuid`` of a ULog (:class:`~mavhealth.ingest.ulog.
    UlogInfo`), "" for any other source or a ULog without one."""
    info = getattr(source, "info", None)
    return str(getattr(info, "sys_uuid", "") or "")


def _differences(base: VehicleIdentity, flight: VehicleIdentity) -> tuple[list[str], list[str]]:
    """(what differs, one phrase per field; the fields not compared because one side lacks them)."""
    differs, unchecked = [], []
    for field in FIELDS:
        b, f = getattr(base, field), getattr(flight, field)
        if field in ("frame", "sensors"):
            bd, fd = dict(b), dict(f)
            common = sorted(set(bd) & set(fd))
            if not common:
                unchecked.append(field)
                continue
            tol = PARAM_TOLERANCE if field == "frame" else 0.0
            bad = [k for k in common if abs(bd[k] - fd[k]) > tol]
            if bad:
                pairs = ", ".join(f"{k} {_num(bd[k])} there, {_num(fd[k])} here" for k in bad)
                differs.append(f"{field} {pairs}"
                               + (f" ({base.frame_name} vs {flight.frame_name})" if field == "frame" else ""))
            elif set(bd) != set(fd):
                unchecked.append(f"{field} " + "/".join(sorted(set(bd) ^ set(fd))))
            continue
        if b in (None, "") or f in (None, ""):
            unchecked.append(field)
        elif b != f:
            shown = {"autopilot": lambda v: AUTOPILOT_NAMES.get(v, str(v)), "profile": repr}.get(field, str)
            differs.append(f"{field} {shown(b)} there, {shown(f)} here")
    return differs, unchecked


def check_baseline(baseline: Baseline, flight: VehicleIdentity, window_s: float | None = None) -> list[str]:
    """Whether ``baseline`` may be used on the flight whose identity is ``flight`` (and, if given, with a
    steady window of ``window_s``): raises :class:`~mavhealth.errors.InputError` in one line naming
    every field that differs; else returns the notes the user must see — the fields not checked, a
    baseline file too old to carry an identity, an outlier its maker accepted."""
    src = baseline.source or "(unnamed)"
    if window_s is not None and abs(baseline.window_s - window_s) > 1e-9:
        raise MismatchError(f"the baseline {src} was measured with a {baseline.window_s:g} s steady window, "
                         f"this run uses {window_s:g} s")
    notes = []
    base = baseline.identity
    if base is None:
        if baseline.vehicle and flight.profile and baseline.vehicle != flight.profile:
            raise MismatchError(f"the baseline {src} was modelled as {baseline.vehicle!r}, this flight as "
                             f"{flight.profile!r}: a baseline must be a flight of the same vehicle")
        if flight.motors is not None and len(baseline.loe) != flight.motors:
            raise MismatchError(f"the baseline {src} has {len(baseline.loe)} motors, this vehicle "
                             f"{flight.motors}: a baseline must be a flight of the same vehicle")
        notes.append(f"the baseline {src} does not say which vehicle it was made on (an old, format-1 "
                     "file): it could not be checked to be of this one (remake it with 'mavhealth "
                     "baseline')")
    else:
        differs, unchecked = _differences(base, flight)
        if differs:
            raise MismatchError(f"the baseline {src} was made on another vehicle: " + "; ".join(differs)
                             + f" (baseline: {base.describe()}; this flight: {flight.describe()}): a "
                             "baseline must be a flight of the same vehicle")
        if unchecked:
            notes.append(f"the baseline {src} matches this vehicle in what both name, but could not be "
                         f"checked for {', '.join(unchecked)} (missing on the baseline or on this flight)")
    if baseline.outlier:
        notes.append(f"the baseline {src}: {baseline.outlier}")
    return notes
