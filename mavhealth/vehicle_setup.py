"""Which vehicle, and what it is: the autopilot the monitor follows, its parameters, which output
drives which motor, its profile (given, the simulator's, or built from its parameters) and thrust curve.

Records of every system arrive; the first autopilot HEARTBEAT (or ``--sysid``/``--compid``) picks the
vehicle and its autopilot component, and only that component's records are used — a companion
computer's 'disarmed' heartbeat hid a real fault, a gimbal's ATTITUDE broke the time line. A parameter
that shapes the model and changes in flight is applied at the next landing.
"""

from __future__ import annotations

import logging
from collections import Counter
from dataclasses import replace
from typing import Any

from .errors import InputError, MismatchError
from .ids import (
    MAV_AUTOPILOT_INVALID,
    MODELLED_TYPES,
    N_SERVO_OUTPUTS,
    NON_VEHICLE_TYPES,
    PORT_OUTPUTS,
    SIM_PARAM,
    TYPE_NAMES,
    type_name,
)
from .ingest.align import PortMerge
from .ingest.records import Heartbeat, ParamValue, ServoOutput
from .log_vehicle import autopilot_of, profile_from_params
from .thrust import Fractions, ThrustCurve
from .vehicle import VehicleProfile, load_profile

log = logging.getLogger(__name__)
# parameters that shape the vehicle model: a change of one of these in flight waits for the landing
MODEL_PARAM_PREFIXES = ("MOT_", "SERVO", "FRAME", "SIM_", "THR_MDL_FAC", "PWM_MAIN", "MPC_THR_HOVER",
                        "CA_", "RC3_", "THR_MID")
PORT_WAIT_FRAMES = 50  # output frames of port 0 without port 1 before a motor above 16 is said unread


class VehicleSetup:
    """The vehicle's identity, parameters, motor outputs and model. ``on_channels(list)`` is told each
    motor's 0-based output whenever that changes; ``notes`` is the run's list of what the user must
    know, appended to."""

    def __init__(self, profile: VehicleProfile | None, cfg, notes: list[str], on_channels):
        self.cfg = cfg
        self._own_compid: int = cfg.own_compid  # read at every record (the configuration is frozen)
        self.notes = notes
        self._on_channels = on_channels
        self.profile = profile
        self.profile_from = "--vehicle" if profile is not None else None
        self.profile_notes: tuple[tuple[str, ...], tuple[str, ...]] | None = None
        self.sysid: int | None = cfg.sysid
        self.compid: int | None = None
        self.vehicle_type: str | None = None
        self.autopilot: int | None = None  # MAV_AUTOPILOT of the vehicle's first autopilot HEARTBEAT
        self.params: dict[str, float] = {}
        self.armed = False
        self.landed_state: int | None = None
        self.battery_v: float | None = None
        self._seen: dict[type, int] = {}  # records of the vehicle, by type (the property: by name)
        self.ignored: Counter = Counter()  # (compid, record type) of the vehicle's other components
        self.vehicles_seen: dict[int, int] = {}  # sysid → MAV_TYPE of every autopilot heartbeat
        self.unsupported: str | None = None  # why this vehicle's outputs cannot be read (no estimation)
        self.n_motors = profile.n_motors if profile is not None else 4
        self.ports: PortMerge | None = None  # a motor above output 16: ports 0 and 1 paired
        self._wide_motors = ""  # which motors are above output 16 (for what is said)
        self._output_function: dict[int, int] = {}  # 0-based output → motor (SERVOn_FUNCTION 33..40)
        self._deferred: dict[str, float] = {}  # model parameters changed in flight: applied on landing
        self._thrust: ThrustCurve | None = None
        self._fractions: Fractions | None = None  # of _thrust
        self._wait_from_s: float | None = None
        self._params_seen_s: float | None = None

    # -- whose records ------------------------------------------------------------------------------
    def _is_autopilot(self, rec) -> bool:
        return isinstance(rec, Heartbeat) and rec.autopilot != MAV_AUTOPILOT_INVALID \
            and rec.mav_type not in NON_VEHICLE_TYPES and rec.compid != self._own_compid \
            and (self.cfg.compid is None or rec.compid == self.cfg.compid)

    def accepts(self, rec) -> bool:
        """Whether a record is from the vehicle's autopilot: the system and component of the first
        autopilot HEARTBEAT (``config.sysid`` / ``config.compid`` pick them). Everything else — other
        vehicles, and a companion computer's heartbeat, a gimbal's attitude or a stray parameter from
        another component of the same system — is counted (:meth:`link_notes`) and not used."""
        if rec.compid == self.compid and rec.sysid == self.sysid and not isinstance(rec, Heartbeat) \
                and rec.compid != self._own_compid:  # the vehicle's streams: the common record
            kind = type(rec)
            self._seen[kind] = self._seen.get(kind, 0) + 1
            return True
        if self._is_autopilot(rec) and rec.sysid not in self.vehicles_seen:
            self.vehicles_seen[rec.sysid] = rec.mav_type
        if self.sysid is None:
            if not self._is_autopilot(rec):
                return False
            self.sysid = rec.sysid
        if rec.sysid != self.sysid or rec.compid == self._own_compid:
            return False
        if self.compid is None:
            if not self._is_autopilot(rec):
                return False  # before the autopilot is known: whose it is cannot be told
            self.compid = rec.compid
        if rec.compid != self.compid:
            self.ignored[(rec.compid, type(rec).__name__)] += 1
            return False
        kind = type(rec)
        self._seen[kind] = self._seen.get(kind, 0) + 1
        return True

    @property
    def seen(self) -> Counter:
        """The vehicle's records used, by type name."""
        out: Counter = Counter()
        for kind, n in self._seen.items():
            out[kind.__name__] += n
        return out

    def link_notes(self) -> list[str]:
        """Other vehicles on the link, and other components' records of this one."""
        out = []
        if len(self.vehicles_seen) > 1:
            names = ", ".join(f"{sid} ({type_name(t)})" for sid, t in sorted(self.vehicles_seen.items()))
            out.append(f"vehicles on the link: {names}; monitored: {self.sysid} "
                       f"({'--sysid' if self.cfg.sysid is not None else 'the first autopilot heartbeat'}; "
                       "--sysid N picks another)")
        if self.ignored:
            by_comp: dict[int, list[str]] = {}
            for (compid, kind), n in sorted(self.ignored.items()):
                by_comp.setdefault(compid, []).append(f"{n} {kind}")
            parts = "; ".join(f"component {c}: {', '.join(v)}" for c, v in by_comp.items())
            out.append(f"records of system {self.sysid} not from its autopilot (component {self.compid}) "
                       f"were not used: {parts}")
        return out

    # -- what it says about itself ----------------------------------------------------------------------
    def heartbeat(self, hb: Heartbeat) -> None:
        if hb.autopilot == MAV_AUTOPILOT_INVALID:
            return
        if self.autopilot is None:
            self.autopilot = hb.autopilot
        if self.vehicle_type is None:
            if hb.mav_type not in MODELLED_TYPES:
                name = TYPE_NAMES.get(hb.mav_type, "UNKNOWN")
                raise InputError(f"vehicle {hb.sysid} is a {name} (MAV_TYPE {hb.mav_type}): mavhealth "
                                 "models multirotors (quadrotor, hexarotor, octorotor)")
            self.vehicle_type = MODELLED_TYPES[hb.mav_type][0]
            n = MODELLED_TYPES[hb.mav_type][1]
            self.n_motors = n
            self.update_channels()
            if self.profile is not None and self.profile.n_motors != n:
                raise self._mismatch(self.profile)
        self.armed = hb.armed

    def param(self, p: ParamValue, airborne: bool, t_s: float | None) -> None:
        """A parameter of the vehicle. One that shapes the model (MOT_*, SERVOn_FUNCTION, FRAME*, …) and
        changes while airborne is applied at the next landing, and said: a single PARAM_VALUE must not
        rewrite the vehicle mid-flight (MOT_PWM_MAX = 1500 raised a critical)."""
        old = self.params.get(p.name)
        if airborne and old is not None and old != p.value and p.name.startswith(MODEL_PARAM_PREFIXES):
            if p.name not in self._deferred:
                self.notes.append(f"t = {t_s or 0.0:.2f} s: {p.name} changed in flight from {old:g} to "
                                  f"{p.value:g}: applied at the next landing")
                log.warning("%s changed in flight (%g → %g): applied at the next landing", p.name, old,
                            p.value)
            self._deferred[p.name] = p.value
            return
        self._apply_param(p.name, p.value)

    def landed(self) -> None:
        """On the ground: the parameters that changed in flight apply now."""
        for name, value in self._deferred.items():
            self._apply_param(name, value)
        self._deferred.clear()

    def _apply_param(self, name: str, value: float) -> None:
        self.params[name] = value
        if name == SIM_PARAM and value > 0 and self.profile is None:
            if self.n_motors == 4:
                self.profile = load_profile("sitl-quad")
                self.profile_from = "simulator (SIM_STUB)"
                log.info("the simulator announced itself: vehicle profile sitl-quad")
            else:  # only the quad has a built-in profile: the others are built from their parameters
                log.info("the simulator announced a %d-motor frame: the vehicle comes from its parameters",
                         self.n_motors)
        if name.startswith("SERVO") and name.endswith("_FUNCTION") and name[5:-9].isdigit():
            out = int(name[5:-9]) - 1
            if 33 <= value <= 40:
                self._output_function[out] = int(value) - 32
            else:
                self._output_function.pop(out, None)
            self.update_channels()
        if name.startswith("MOT_"):
            self._thrust = None  # rebuilt from the parameters at the next step

    # -- which output is which motor -------------------------------------------------------------------
    def update_channels(self) -> None:
        """Each motor's output: the lowest with its SERVOn_FUNCTION (ArduPilot lets several outputs carry
        one motor), else output n for motor n. A motor above output 16 is read from SERVO_OUTPUT_RAW
        port 1 paired with port 0 (:class:`PortMerge`); one on an output mavhealth cannot read (above 32)
        stops estimation, and it is said."""
        chans, beyond, wide = [], [], []
        for m in range(1, self.n_motors + 1):
            outs = sorted(o for o, f in self._output_function.items() if f == m)
            readable = [o for o in outs if o < N_SERVO_OUTPUTS]
            if readable:
                chans.append(readable[0])
                if readable[0] >= PORT_OUTPUTS:
                    wide.append(f"motor {m} on output {readable[0] + 1} (SERVO{readable[0] + 1}_FUNCTION = "
                                f"{m + 32})")
            elif outs:
                chans.append(m - 1)
                beyond.append(f"motor {m} on output {outs[0] + 1} (SERVO{outs[0] + 1}_FUNCTION = {m + 32})")
            else:
                chans.append(m - 1)
        self._wide_motors = "; ".join(wide)
        if wide and self.ports is None:
            self.ports = PortMerge()
        elif not wide:
            self.ports = None
        why = None
        if beyond:
            why = (f"{'; '.join(beyond)}: mavhealth reads the motor outputs 1-{N_SERVO_OUTPUTS} only; no "
                   "health estimate for this vehicle")
        self._set_unsupported(why)
        self._on_channels(chans)

    def _set_unsupported(self, why: str | None) -> None:
        if why != self.unsupported:
            if why is not None:
                log.warning("%s", why)
                self.notes.append(why)
            self.unsupported = why

    def paired(self, s: ServoOutput) -> ServoOutput | None:
        """Ports 0 and 1 of one output cycle as one record (a motor above output 16; ``s`` as it is
        otherwise). While port 1 has never come after ``PORT_WAIT_FRAMES`` frames of port 0, the motor
        cannot be read: said, and nothing estimated, until it comes."""
        ports = self.ports
        if ports is None:
            return s
        out = ports.push(s)
        if not ports.port1_seen and ports.unpaired >= PORT_WAIT_FRAMES and self.unsupported is None:
            self._set_unsupported(f"{self._wide_motors}: SERVO_OUTPUT_RAW port 1 (outputs 17-32) has not "
                                  f"arrived in {PORT_WAIT_FRAMES} frames of port 0; no health estimate "
                                  "until it does")
        elif ports.port1_seen and self.unsupported is not None and "port 1" in self.unsupported:
            self.notes.append("SERVO_OUTPUT_RAW port 1 (outputs 17-32) arrived: health estimated from here")
            self.unsupported = None
        return out

    # -- the model ----------------------------------------------------------------------------------------
    def thrust_curve(self) -> ThrustCurve:
        """The profile's curve with what the vehicle's MOT_* parameters say instead, where they say it."""
        if self._thrust is None:
            profile = self.profile
            assert profile is not None, "thrust_curve() before the vehicle's profile is known"
            base = profile.thrust
            p = self.params
            over: dict[str, Any] = {}  # float fields of ThrustCurve (Any: replace() also has a str one)
            if autopilot_of(p, self.autopilot) != "ardupilot":
                p = {}  # MOT_* of another autopilot (PX4's MOT_ORDERING, …) say nothing of this curve
            for name, key, ok in (("MOT_THST_EXPO", "expo", lambda v: -1 < v <= 1),
                                  ("MOT_SPIN_MIN", "spin_min", lambda v: 0 <= v < 1),
                                  ("MOT_SPIN_MAX", "spin_max", lambda v: 0 < v <= 1),
                                  ("MOT_PWM_MIN", "pwm_min_us", lambda v: v > 0),
                                  ("MOT_PWM_MAX", "pwm_max_us", lambda v: v > 0),
                                  # MOT_PWM_MIN/MAX = 0: ArduPilot uses the throttle channel's range
                                  ("RC3_MIN", "pwm_min_us", lambda v: v > 0 and not p.get("MOT_PWM_MIN")),
                                  ("RC3_MAX", "pwm_max_us", lambda v: v > 0 and not p.get("MOT_PWM_MAX")),
                                  ("MOT_BAT_VOLT_MAX", "batt_volt_max", lambda v: v >= 0),
                                  ("MOT_BAT_VOLT_MIN", "batt_volt_min", lambda v: v >= 0)):
                if name in p and ok(p[name]):
                    over[key] = float(p[name])
            try:
                self._thrust = replace(base, **over) if over else base
            except ValueError as exc:
                log.warning("ignoring the vehicle's MOT_* parameters: %s", exc)
                self._thrust = base
        return self._thrust

    def fractions(self) -> Fractions:
        """:meth:`thrust_curve`'s thrust fraction of one frame in plain floats (every step and frame)."""
        curve = self.thrust_curve()
        f = self._fractions
        if f is None or f.curve is not curve:
            f = self._fractions = Fractions(curve)
        return f

    def waiting_for_params(self, t_s: float) -> bool:
        """On a live link the vehicle may fly before its parameters arrive: drop steps until they have
        (and 1 s more, for the rest of the burst), or until ``param_wait_s`` has passed."""
        if self.profile is not None or self.cfg.param_wait_s <= 0:
            return False
        if self._wait_from_s is None:
            self._wait_from_s = t_s
        if self.params:
            if self._params_seen_s is None:
                self._params_seen_s = t_s
            return t_s - self._params_seen_s < 1.0
        return t_s - self._wait_from_s < self.cfg.param_wait_s

    def ensure_profile(self) -> VehicleProfile:
        """The vehicle's profile, built from its parameters if none was given; an :class:`InputError`
        when it cannot be built or does not fit the vehicle."""
        if self.profile is None:
            if self.params:
                lv = profile_from_params(self.params, n_motors=self.n_motors, autopilot=self.autopilot)
                self.profile, self.profile_from = lv.profile, "the log's parameters"
                self.profile_notes = (lv.taken, lv.assumed)
                log.info("vehicle from the log: %s; assumed: %s", "; ".join(lv.taken), "; ".join(lv.assumed))
            else:
                wait_s = self.cfg.param_wait_s
                waited = f" (none arrived in {wait_s:g} s of flight)" if wait_s else ""
                raise InputError(f"no vehicle profile: the vehicle's parameters are needed to build one"
                                 f"{waited}; or pass --vehicle NAME|PATH (built-in: uaf02e, sitl-quad)")
        if self.profile.n_motors != self.n_motors:
            raise self._mismatch(self.profile)
        return self.profile

    def _mismatch(self, profile: VehicleProfile) -> MismatchError:
        """``profile``: ``self.profile`` (not None)."""
        return MismatchError(f"vehicle profile {profile.name!r} has {profile.n_motors} motors, the "
                             f"vehicle reports a {self.vehicle_type} ({self.n_motors})")

    def why_not(self) -> str | None:
        """Why nothing can be estimated for this vehicle yet (None if nothing here is the reason)."""
        if self.unsupported is not None:
            return self.unsupported
        if self._wait_from_s is not None and self.profile is None:
            return "waiting for the vehicle's parameters (to build its profile)"
        if self.sysid is None:
            return "no HEARTBEAT from an autopilot"
        need = {"Attitude": "ATTITUDE", "ServoOutput": "SERVO_OUTPUT_RAW"}
        missing = [mav for rec, mav in need.items() if not self.seen[rec]]
        if missing:
            return f"no {' and no '.join(missing)} from vehicle {self.sysid}"
        return None
