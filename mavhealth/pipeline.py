"""The health monitor: records in, estimates and alerts out.

``HealthMonitor.feed(record)`` is push-driven and does no I/O, so the live loop, the replay loop and a
GCS-plugin adapter are thin shells over it (:func:`run`). Data flow, one direction:
source → decode → vehicle selection → align (:mod:`mavhealth.ingest.align`) → flight gate →
thrust mapping and motor lag → filter → health → sinks.

Gating: the filter runs only while the vehicle is armed and airborne — EXTENDED_SYS_STATE says IN_AIR,
or, where the vehicle does not send it, the mean thrust command has been above 70 % of the hover
thrust for ``liftoff_s`` while armed (a log that starts mid-flight qualifies) — and more than
``ground_margin_m`` above the altitude it stood at before take-off (ground contact and ground effect
are not in the model). On the ground or disarmed the LOE is frozen, not reset; since a touchdown is
only seen after it happened, the frozen value is the one from ``rollback_s`` before the gate closed.
When flight resumes the state is restarted from the measurement and the LOE carries on. Health alerts
wait ``settle_s`` after each (re)start of the state.
"""

from __future__ import annotations

import logging
import math
from collections import Counter, deque
from dataclasses import dataclass, field, replace

import numpy as np

from .errors import ConfigError, FilterDivergence, InputError
from .events import (
    NOT_JUDGED_FLOOR,
    NOT_JUDGED_LOST,
    NOT_JUDGED_SETTLING,
    NOT_JUDGED_WINDOW,
    Alert,
    Estimate,
    Notice,
)
from .filters import DEFAULT_FILTER, FilterConfig, make_filter
from .health import HealthConfig, HealthTracker, OutputAnomalies
from .identity import check_baseline, vehicle_identity
from .ids import (
    MAV_AUTOPILOT_INVALID,
    MODELLED_TYPES,
    N_SERVO_OUTPUTS,
    NON_VEHICLE_TYPES,
    OWN_COMPID,
    PORT_OUTPUTS,
    SIM_PARAM,
    TYPE_NAMES,
    type_name,
)
from .ingest.align import Aligner, PortMerge, Step
from .ingest.records import Attitude, Battery, Heartbeat, LandedState, LocalPosition, ParamValue, ServoOutput
from .log_vehicle import autopilot_of, profile_from_params
from .model import MAVLINK12, ModelParams
from .steady import AIRFRAME_SIGMA, STEADY_WINDOW_S, Baseline, SteadyWindow, relative_loe, steady_judgement
from .stream import StreamWatch
from .thrust import MotorLag, ThrustCurve
from .vehicle import VehicleProfile, load_profile

log = logging.getLogger(__name__)

MAV_LANDED_STATE_IN_AIR = 2
MAV_LANDED_STATE_LANDING = 4
# parameters that shape the vehicle model: a change of one of these in flight waits for the landing
MODEL_PARAM_PREFIXES = ("MOT_", "SERVO", "FRAME", "SIM_", "THR_MDL_FAC", "PWM_MAIN", "MPC_THR_HOVER",
                        "CA_", "RC3_", "THR_MID")
PORT_WAIT_FRAMES = 50  # output frames of port 0 without port 1 before a motor above 16 is said unread
UINT32_US = 1 << 32  # SERVO_OUTPUT_RAW.time_usec is a uint32: it wraps after 4,294.97 s of uptime
# one output jumping alone (see HealthMonitor._deglitched): by more than this, and this many times
# any other output's change in the same frame, held for at most this long
GLITCH_US = 200.0
GLITCH_RATIO = 3.0
GLITCH_HOLD_S = 0.5
PWM_MARGIN_US = 150.0  # a PWM further than this outside the output's range is not one the vehicle sent
# Slowest ATTITUDE / SERVO_OUTPUT_RAW rate the estimator is used at: bench/rates.py (simulator box flight)
# warns within 0.75 s at 4 Hz, 1.5 s at 2 Hz, and not at all at 1 Hz.
MIN_RATE_HZ = 4.0
# live links: how long (vehicle s) airborne steps wait for the vehicle's parameters (param_wait_s)
LIVE_PARAM_WAIT_S = 30.0
# a critical on the steady basis is confirmed by the output at its top within this long (see
# HealthMonitor._at_top_recently)
TOP_MEMORY_S = 0.5


@dataclass(frozen=True)
class MonitorConfig:
    filter_name: str = DEFAULT_FILTER
    q_loe: float = 1e-7
    health: HealthConfig = field(default_factory=HealthConfig)
    sysid: int | None = None  # None: the first autopilot HEARTBEAT
    compid: int | None = None  # None: the component of the vehicle's first autopilot HEARTBEAT
    own_compid: int = OWN_COMPID
    gap_s: float = 0.5
    liftoff_s: float = 1.0
    settle_s: float = 1.0
    ground_margin_m: float = 0.5
    rollback_s: float = 0.5
    baseline: Baseline | None = None  # a healthy flight of this vehicle: report relative to it
    # None: on for a profile built from a log or with a baseline, off for a known vehicle
    relative_to_strongest: bool | None = None
    # "fast": health from the filter's LOE and σ each step; "steady": from the 10 s median
    # (mavhealth.steady); "auto": steady for a profile built from a log or with a baseline, else fast
    health_basis: str = "auto"
    steady_window_s: float = STEADY_WINDOW_S
    # live links: how long (vehicle s) airborne steps wait for the parameters a profile is built from
    # before the monitor gives up on them (0: not at all — a log has them all at the start)
    param_wait_s: float = 0.0

    def __post_init__(self) -> None:
        if self.health_basis not in ("auto", "fast", "steady"):
            raise ConfigError("health_basis", "auto, fast or steady", self.health_basis)
        if not (math.isfinite(self.steady_window_s) and self.steady_window_s > 0):
            raise ConfigError("steady_window_s", "a number of seconds > 0", self.steady_window_s)


class FlightGate:
    """disarmed / ground / airborne, from the armed bit, EXTENDED_SYS_STATE and the thrust command."""

    def __init__(self, hover_fraction: float, liftoff_s: float, ground_margin_m: float = 0.5):
        self.hover_fraction = hover_fraction
        self.liftoff_s = liftoff_s
        self.ground_margin_m = ground_margin_m
        self.state = "disarmed"
        self.current = "disarmed"
        self.ground_d_m: float | None = None  # NED down of the ground, seen before take-off
        self._high_since: float | None = None
        self._low_since: float | None = None

    def update(self, t_s: float, armed: bool, landed_state: int | None, u_mean: float,
               d_m: float | None = None) -> str:
        """The gate now (also kept as ``current``); ``state`` is what the flags and thrust alone say."""
        self.current = self._update(t_s, armed, landed_state, u_mean, d_m)
        return self.current

    def _update(self, t_s, armed, landed_state, u_mean, d_m) -> str:
        self.state = self._flight_state(t_s, armed, landed_state, u_mean)
        if d_m is None or not math.isfinite(d_m):
            return self.state
        if self.state == "disarmed":
            self.ground_d_m = d_m  # a disarmed vehicle stands on the ground
        if self.ground_d_m is None:  # armed from the start (a log begun mid-flight): flags only
            return self.state
        above_m = self.ground_d_m - d_m
        if self.state == "airborne" and above_m < self.ground_margin_m:
            return "ground"  # airborne by the flags, but still (or again) at the ground
        if self.state == "ground" and above_m > 2.0 * self.ground_margin_m + 0.5:
            return "airborne"  # well clear of the ground whatever the thrust model says
        return self.state

    def _flight_state(self, t_s: float, armed: bool, landed_state: int | None, u_mean: float) -> str:
        if not armed:
            self._high_since = self._low_since = None
            return "disarmed"
        if landed_state is not None and landed_state != 0:
            air = landed_state in (MAV_LANDED_STATE_IN_AIR, MAV_LANDED_STATE_LANDING)
            return "airborne" if air else "ground"
        high = u_mean >= 0.7 * self.hover_fraction
        low = u_mean < 0.4 * self.hover_fraction
        self._high_since = (self._high_since if self._high_since is not None else t_s) if high else None
        self._low_since = (self._low_since if self._low_since is not None else t_s) if low else None
        if self.state != "airborne" and self._high_since is not None \
                and t_s - self._high_since >= self.liftoff_s:
            return "airborne"
        if self.state == "airborne" and self._low_since is not None \
                and t_s - self._low_since >= self.liftoff_s:
            return "ground"
        return "ground" if self.state == "disarmed" else self.state


class HealthMonitor:
    """Feed records of every system; the first autopilot HEARTBEAT (or ``config.sysid``) picks the
    vehicle, the rest is ignored. ``profile`` None: the simulator's own when it announces itself
    (parameter SIM_STUB), else an error at the first airborne step."""

    def __init__(self, profile: VehicleProfile | None = None, config: MonitorConfig | None = None):
        self.cfg = config or MonitorConfig()
        self.profile = profile
        self.profile_from = "--vehicle" if profile is not None else None
        self.sysid: int | None = self.cfg.sysid
        self.compid: int | None = None
        self.vehicle_type: str | None = None
        self.autopilot: int | None = None  # MAV_AUTOPILOT of the vehicle's first autopilot HEARTBEAT
        self.params: dict[str, float] = {}
        self.armed = False
        self.landed_state: int | None = None
        self.battery_v: float | None = None
        self.t_s: float | None = None
        self.filter = None
        self.filter_name = self.cfg.filter_name
        self.restarts = 0
        self.divergences = 0
        self._aligner = Aligner(list(range(8)), gap_s=self.cfg.gap_s)
        self._thrust: ThrustCurve | None = None
        self._lag: MotorLag | None = None
        self._gate: FlightGate | None = None
        self._health: HealthTracker | None = None
        self._loe = None
        self._loe_std = None
        self._segment_start_s = -math.inf
        self._need_reset = True
        self._history: deque = deque()
        self._nis_hist: deque = deque()
        self.profile_notes: tuple[tuple[str, ...], tuple[str, ...]] | None = None
        self.notes: list[str] = []  # what the user must know about this run (also in the summary)
        self._anomalies: OutputAnomalies | None = None
        self._ground_d_m: float | None = None
        self.too_slow_hz: float | None = None
        self._att_times: list[int] | None = []
        self.loe_raw: np.ndarray | None = None
        self.seen: Counter = Counter()  # records of the vehicle, by type
        self.last_accepted = False  # the last record fed was the vehicle's
        self.ignored: Counter = Counter()  # (compid, record type) of the vehicle's other components
        self.vehicles_seen: dict[int, int] = {}  # sysid → MAV_TYPE of every autopilot heartbeat
        self.bad_pwm = 0  # SERVO_OUTPUT_RAW frames dropped as impossible
        self.glitches = 0  # outputs that jumped alone and were held (HealthMonitor._deglitched)
        self.restamped_servo = 0  # SERVO_OUTPUT_RAW whose own time stood still, timed by arrival
        self._servo_raw_us: int | None = None
        self._glitch: dict | None = None
        self.unsupported: str | None = None  # why this vehicle's outputs cannot be read (no estimation)
        self._ports: PortMerge | None = None  # a motor above output 16: ports 0 and 1 paired
        self._wide_motors = ""  # which motors are above output 16 (for what is said)
        self._deferred: dict[str, float] = {}  # model parameters changed in flight: applied on landing
        self._last_att_ms: int | None = None  # the latest ATTITUDE time of the vehicle
        self._reboots_said = 0
        self._notices: list[Notice] = []  # for the next events returned
        self._watch = StreamWatch(MIN_RATE_HZ, self.cfg.gap_s, self.notes)  # ATTITUDE stopped or slow: paused
        self._output_function: dict[int, int] = {}  # 0-based output → motor (SERVOn_FUNCTION 33..40)
        self._n_motors = profile.n_motors if profile is not None else 4
        self._d_m: float | None = None
        self.basis: str | None = None  # "fast" or "steady", fixed when the vehicle is known
        self._steady = SteadyWindow(self.cfg.steady_window_s)
        self.steady_raw: np.ndarray | None = None  # the steady window's median raw LOE (None: not yet)
        self._fast_loe: np.ndarray | None = None
        self._fast_std: np.ndarray | None = None
        self._last_frac: np.ndarray | None = None
        self._wait_from_s: float | None = None
        self._loe_is_steady = False  # the reported LOE is the steady window's (else the filter's)
        self._lost_motor: int | None = None  # a quad's motor found critical this flight (0-based)
        self._top_seen_s: np.ndarray | None = None  # per motor, when its output was last at its top
        self._params_seen_s: float | None = None

    # -- vehicle identity ---------------------------------------------------------------------------
    def _is_autopilot(self, rec) -> bool:
        return isinstance(rec, Heartbeat) and rec.autopilot != MAV_AUTOPILOT_INVALID \
            and rec.mav_type not in NON_VEHICLE_TYPES and rec.compid != self.cfg.own_compid \
            and (self.cfg.compid is None or rec.compid == self.cfg.compid)

    def accepts(self, rec) -> bool:
        """Whether a record is from the vehicle's autopilot: the system and component of the first
        autopilot HEARTBEAT (``config.sysid`` / ``config.compid`` pick them). Everything else — other
        vehicles, and a companion computer's heartbeat, a gimbal's attitude or a stray parameter from
        another component of the same system — is counted (:meth:`link_notes`) and not used: a
        companion's 'disarmed' heartbeat hid a real fault, a gimbal's ATTITUDE broke the time line."""
        if self._is_autopilot(rec) and rec.sysid not in self.vehicles_seen:
            self.vehicles_seen[rec.sysid] = rec.mav_type
        if self.sysid is None:
            if not self._is_autopilot(rec):
                return False
            self.sysid = rec.sysid
        if rec.sysid != self.sysid or rec.compid == self.cfg.own_compid:
            return False
        if self.compid is None:
            if not self._is_autopilot(rec):
                return False  # before the autopilot is known: whose it is cannot be told
            self.compid = rec.compid
        if rec.compid != self.compid:
            self.ignored[(rec.compid, type(rec).__name__)] += 1
            return False
        self.seen[type(rec).__name__] += 1
        return True

    def link_notes(self) -> list[str]:
        """What else was on the link (for the summary): other vehicles, other components' records."""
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
        out += self._watch.summary_notes()
        if self.glitches:
            out.append(f"{self.glitches} times one motor's PWM jumped alone by more than {GLITCH_US:g} µs "
                       "(not a command the mixer produces): held at its last value for up to "
                       f"{GLITCH_HOLD_S:g} s")
        if self.restamped_servo:
            out.append(f"{self.restamped_servo} SERVO_OUTPUT_RAW whose time_usec did not advance were "
                       "timed by their arrival (the latest ATTITUDE's time)")
        if self._aligner.stale_pwm:
            out.append(f"{self._aligner.stale_pwm} ATTITUDE samples had no SERVO_OUTPUT_RAW in the "
                       f"{self.cfg.gap_s:g} s before them (outputs stopped, or their time did): not judged")
        if self.bad_pwm:
            out.append(f"{self.bad_pwm} SERVO_OUTPUT_RAW frames with a motor PWM the vehicle cannot have "
                       f"sent (outside its range by more than {PWM_MARGIN_US:g} µs, 0 or 65535) were dropped")
        return out

    def _heartbeat(self, hb: Heartbeat) -> None:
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
            self._n_motors = n
            self._update_channels()
            if self.profile is not None and self.profile.n_motors != n:
                raise InputError(f"vehicle profile {self.profile.name!r} has {self.profile.n_motors} motors,"
                                 f" the vehicle reports a {self.vehicle_type} ({n})")
        self.armed = hb.armed

    def _param(self, p: ParamValue) -> None:
        """A parameter of the vehicle. One that shapes the model (MOT_*, SERVOn_FUNCTION, FRAME*, …) and
        changes while airborne is applied at the next landing, and said: a single PARAM_VALUE must not
        rewrite the vehicle mid-flight (MOT_PWM_MAX = 1500 raised a critical)."""
        old = self.params.get(p.name)
        airborne = self._gate is not None and self._gate.current == "airborne"
        if airborne and old is not None and old != p.value and p.name.startswith(MODEL_PARAM_PREFIXES):
            if p.name not in self._deferred:
                self.notes.append(f"t = {self.t_s or 0.0:.2f} s: {p.name} changed in flight from {old:g} to "
                                  f"{p.value:g}: applied at the next landing")
                log.warning("%s changed in flight (%g → %g): applied at the next landing", p.name, old,
                            p.value)
            self._deferred[p.name] = p.value
            return
        self._apply_param(p.name, p.value)

    def _apply_deferred(self) -> None:
        for name, value in self._deferred.items():
            self._apply_param(name, value)
        self._deferred.clear()

    def _apply_param(self, name: str, value: float) -> None:
        self.params[name] = value
        if name == SIM_PARAM and value > 0 and self.profile is None:
            if self._n_motors == 4:
                self.profile = load_profile("sitl-quad")
                self.profile_from = "simulator (SIM_STUB)"
                log.info("the simulator announced itself: vehicle profile sitl-quad")
            else:  # only the quad has a built-in profile: the others are built from their parameters
                log.info("the simulator announced a %d-motor frame: the vehicle comes from its parameters",
                         self._n_motors)
        if name.startswith("SERVO") and name.endswith("_FUNCTION") and name[5:-9].isdigit():
            out = int(name[5:-9]) - 1
            if 33 <= value <= 40:
                self._output_function[out] = int(value) - 32
            else:
                self._output_function.pop(out, None)
            self._update_channels()
        if name.startswith("MOT_"):
            self._thrust = None  # rebuilt from the parameters at the next step

    def _update_channels(self) -> None:
        """Each motor's output: the lowest with its SERVOn_FUNCTION (ArduPilot lets several outputs carry
        one motor), else output n for motor n. A motor above output 16 is read from SERVO_OUTPUT_RAW
        port 1 paired with port 0 (:class:`PortMerge`); one on an output mavhealth cannot read (above 32)
        stops estimation, and it is said."""
        n = self._n_motors
        chans, beyond, wide = [], [], []
        for m in range(1, n + 1):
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
        if wide and self._ports is None:
            self._ports = PortMerge()
        elif not wide:
            self._ports = None
        why = None
        if beyond:
            why = (f"{'; '.join(beyond)}: mavhealth reads the motor outputs 1-{N_SERVO_OUTPUTS} only; no "
                   "health estimate for this vehicle")
        self._set_unsupported(why)
        self._aligner.set_motor_channels(chans)

    def _set_unsupported(self, why: str | None) -> None:
        if why != self.unsupported:
            if why is not None:
                log.warning("%s", why)
                self.notes.append(why)
            self.unsupported = why

    def _paired(self, s: ServoOutput) -> ServoOutput | None:
        """Ports 0 and 1 of one output cycle as one record (a motor above output 16). While port 1 has
        never come after ``PORT_WAIT_FRAMES`` frames of port 0, the motor cannot be read: said, and
        nothing estimated, until it comes."""
        ports = self._ports
        out = ports.push(s)
        if not ports.port1_seen and ports.unpaired >= PORT_WAIT_FRAMES and self.unsupported is None:
            self._set_unsupported(f"{self._wide_motors}: SERVO_OUTPUT_RAW port 1 (outputs 17-32) has not "
                                  f"arrived in {PORT_WAIT_FRAMES} frames of port 0; no health estimate "
                                  "until it does")
        elif ports.port1_seen and self.unsupported is not None and "port 1" in self.unsupported:
            self.notes.append("SERVO_OUTPUT_RAW port 1 (outputs 17-32) arrived: health estimated from here")
            self.unsupported = None
        return out

    def thrust_curve(self) -> ThrustCurve:
        """The profile's curve with what the vehicle's MOT_* parameters say instead, where they say it."""
        if self._thrust is None:
            base = self.profile.thrust
            p = self.params
            over = {}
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

    # -- the step -------------------------------------------------------------------------------
    def feed(self, rec) -> list[Estimate | Alert]:
        """One record → the events it causes (an Estimate per filter step, Alerts on level changes).
        ``last_accepted`` says whether it was the vehicle's (:meth:`accepts`)."""
        self.last_accepted = self.accepts(rec)
        if not self.last_accepted:
            return []
        if isinstance(rec, Heartbeat):
            self._heartbeat(rec)
            return []
        if isinstance(rec, ParamValue):
            self._param(rec)
            return []
        if isinstance(rec, LandedState):
            self.landed_state = rec.landed_state
            return []
        if isinstance(rec, Battery):
            self.battery_v = rec.voltage_v
            return []
        if isinstance(rec, LocalPosition):
            if not self.armed and math.isfinite(rec.d_m):
                self._ground_d_m = rec.d_m  # a disarmed vehicle stands on the ground
                if self._gate is not None:
                    self._gate.ground_d_m = rec.d_m
            self._aligner.push(rec)
            return []
        if isinstance(rec, ServoOutput):
            rec = self._servo_time(rec)
            if self._ports is not None:
                rec = self._paired(rec)
                if rec is None:
                    return []
            if not self._plausible(rec):
                return []
            rec = self._deglitched(rec)
            self._aligner.push(rec)
            alerts = self._outputs(rec)
            if self._notices:
                alerts, self._notices = [*self._notices, *alerts], []
            return alerts
        if not isinstance(rec, Attitude):
            return []
        self._last_att_ms = rec.t_boot_ms
        if self._too_slow(rec) or self._att_times is not None:
            return []  # refused, or the first samples that judge the rate
        notices = self._watch.attitude(rec.t_boot_ms)
        if self._watch.paused:
            return notices  # stopped or slow: nothing judged until it is back
        step = self._aligner.push(rec)
        if len(self._aligner.reboots) > self._reboots_said:
            self._reboots_said = len(self._aligner.reboots)
            old_s, new_s = self._aligner.reboots[-1]
            self.notes.append(f"the vehicle rebooted (its time went back from {old_s:.2f} s to "
                              f"{new_s:.2f} s): the boots' times are kept apart; on a live link its streams "
                              "are asked for again")
            log.warning("the vehicle rebooted (time %.2f s -> %.2f s)", old_s, new_s)
        if step is None or self.vehicle_type is None:
            return notices
        return notices + self._step(step)

    @property
    def reboots(self) -> int:
        """Reboots of the vehicle seen so far (its ATTITUDE time going back by more than 1 s)."""
        return len(self._aligner.reboots)

    def _servo_time(self, s: ServoOutput) -> ServoOutput:
        """SERVO_OUTPUT_RAW.time_usec is a uint32 and wraps after 71.6 minutes of uptime: unwrapped
        against the latest ATTITUDE time (a uint32 of ms), to the nearest multiple of 2³² µs. Times
        past 2³² µs (a DataFlash TimeUS) are not wrapped and stay as they are."""
        if self._last_att_ms is None:
            return s
        raw, last_raw = s.t_boot_us, self._servo_raw_us
        self._servo_raw_us = raw
        att_us = self._last_att_ms * 1000
        if last_raw is not None and raw <= last_raw and att_us - raw > self.cfg.gap_s * 1e6:
            # its time stopped advancing (stuck at 0 on a broken link) while ATTITUDE goes on: timed by
            # arrival, the latest ATTITUDE's time, instead of being dropped as old (a stale PWM held)
            self.restamped_servo += 1
            if self.restamped_servo == 1:
                log.warning("SERVO_OUTPUT_RAW time does not advance (%d us): timed by arrival", raw)
            return replace(s, t_boot_us=att_us)
        if raw >= UINT32_US:
            return s
        wraps = round((att_us - raw) / UINT32_US)
        return replace(s, t_boot_us=raw + wraps * UINT32_US) if wraps > 0 else s

    def _deglitched(self, s: ServoOutput) -> ServoOutput:
        """An output that jumps alone is held at its last value for up to ``GLITCH_HOLD_S``.

        A controller moves its motors together: a torque or thrust demand reaches every motor through
        the mixer, and a motor that loses thrust is answered by its opposite going down as it goes up.
        One motor jumping by more than ``GLITCH_US`` and ``GLITCH_RATIO`` times the largest change of
        any other in the same frame is not a command the mixer produced (a corrupt or spoofed frame,
        or a spike in the log): taken at face value, 5 % of single-frame spikes gave 7-11 warnings on
        all four motors, and 0.3 s of one motor at 2000 µs a critical. A new level that stays longer
        than the hold is taken, so a real change is only delayed; a motor sent to the output's floor
        (switched off) is taken at once. Counted in ``glitches``."""
        if s.port != 0 or not self.armed:
            self._glitch = None
            return s
        pwm = self._aligner.motor_pwm(s)
        if pwm is None:
            return s
        t_s = s.t_boot_us / 1e6
        g = self._glitch
        if g is None or len(g["pwm"]) != len(pwm):
            self._glitch = {"pwm": pwm, "since": None}
            return s
        held = g["pwm"].copy()
        out = pwm.copy()
        jump = np.abs(pwm - held)  # each output's change against its last accepted value
        floor_us = self.thrust_curve().pwm_min_us if self.profile is not None else None
        for i in range(len(pwm)):
            if floor_us is not None and pwm[i] <= floor_us + 10.0:
                continue  # to the output's floor: how an autopilot switches a motor off, taken at once
            others = np.delete(jump, i)
            alone = jump[i] > max(GLITCH_US, GLITCH_RATIO * float(others.max(initial=0.0)))
            if alone and (g["since"] is None or t_s - g["since"] <= GLITCH_HOLD_S):
                if g["since"] is None:
                    g["since"] = t_s
                    self.glitches += 1
                out[i] = held[i]
        g["pwm"] = out
        if np.array_equal(out, pwm):
            g["since"] = None
            return s
        values = list(s.pwm_us)
        for i, c in enumerate(self._aligner.motor_channels):
            values[c] = int(out[i])
        return replace(s, pwm_us=tuple(values))

    def _plausible(self, s: ServoOutput) -> bool:
        """While armed, a motor PWM of 0 or 65535, or further than PWM_MARGIN_US outside the output's
        range, is not one the vehicle sent (a corrupt or spoofed frame): dropped and counted, never
        taken for a motor failure (all-0 frames raised four criticals)."""
        if s.port != 0 or not self.armed:
            return True
        pwm = self._aligner.motor_pwm(s)
        if pwm is None:
            return True
        if self.profile is not None:
            curve = self.thrust_curve()
            lo, hi = curve.pwm_min_us - PWM_MARGIN_US, curve.pwm_max_us + PWM_MARGIN_US
        else:
            lo, hi = 800.0, 2200.0
        if all(lo <= v <= hi and v not in (0, 65535) for v in pwm):
            return True
        self.bad_pwm += 1
        if self.bad_pwm == 1:
            log.warning("SERVO_OUTPUT_RAW with motor PWM %s outside %.0f-%.0f us: dropped as bad input",
                        pwm.astype(int).tolist(), lo, hi)
        return False

    def _attitude_stale(self, t_s: float) -> bool:
        """ATTITUDE stopped (or lags by more than ``gap_s``) while the outputs go on, or is too slow:
        the gate and the estimates are stale, so nothing is judged on them (the landing raised four
        false OUTPUT AT MIN while the gate still said airborne). Said once per pause (StreamWatch)."""
        self._notices.extend(self._watch.output(t_s))
        return self._watch.paused

    def _outputs(self, s: ServoOutput) -> list[Alert]:
        """Output anomalies (a motor at the bottom, at the top or frozen) while airborne."""
        if self._gate is None or self._gate.current != "airborne" or self.profile is None or s.port != 0 \
                or self._attitude_stale(s.t_boot_us / 1e6):
            if self._anomalies is not None:
                self._anomalies.reset()
            self._last_frac = None
            return []
        pwm = self._aligner.motor_pwm(s)
        if pwm is None:
            return []
        if self._anomalies is None:
            self._anomalies = OutputAnomalies(self.profile.n_motors, floor_us=self.thrust_curve().pwm_min_us)
        t_s = s.t_boot_us / 1e6
        frac = self.thrust_curve().fraction(pwm, self.battery_v)
        self._last_frac = frac
        if t_s - self._segment_start_s < self.cfg.settle_s:
            return []
        return self._anomalies.update(t_s, pwm, frac, self._explained_low())

    def _explained_low(self) -> np.ndarray | None:
        """Motors whose output at the floor is the controller's answer to another motor's loss, as the
        model sees it: another motor, itself not at its floor, whose loss the filter estimates at the
        critical level, or at the warning level while the controller asks all it has of it (its output
        at the top within TOP_MEMORY_S), or whose level is critical. A motor at its floor cannot explain
        another one: its own LOE is unobservable there (the filter often reads 1.0 on it), and a
        motor switched off drives its opposite to the floor too."""
        if self._fast_loe is None or self._health is None or self._last_frac is None:
            return None
        h = self.cfg.health
        floor = self._anomalies.at_bottom(self._last_frac)
        top = self._at_top_recently(self.t_s) if self.t_s is not None else np.zeros(len(floor), dtype=bool)
        loss = (self._fast_loe >= h.critical) | ((self._fast_loe >= h.warning) & top)
        weak = (loss & ~floor) | np.array([m.level == 2 for m in self._health.motors])
        return weak.sum() - weak > 0  # another motor than this one is weak

    def _too_slow(self, a: Attitude) -> bool:
        """Refuse streams too slow to estimate from (once, with a note): the mean ATTITUDE rate over the
        first 50 samples or 5 s of vehicle time, whichever comes first (a median would be fooled by the
        bursts a ground station's stream requests cause)."""
        if self.too_slow_hz is not None:
            return True
        if self._att_times is None:
            return False
        times = self._att_times
        if times and a.t_boot_ms < times[-1]:
            times.clear()  # a reboot while judging: start again
        times.append(a.t_boot_ms)
        span_ms = times[-1] - times[0]
        if len(times) < 50 and span_ms < 5000:
            return False  # still judging (the caller skips these samples)
        rate = 1000.0 * (len(times) - 1) / span_ms if span_ms > 0 else 0.0
        self._att_times = None  # judged once
        if rate < MIN_RATE_HZ:
            self.too_slow_hz = rate
            self.notes.append(f"ATTITUDE arrives at {rate:.1f} Hz; the estimator needs at least "
                              f"{MIN_RATE_HZ:g} Hz (bench/rates.py): no health estimate from this stream")
            return True
        return False

    def _ensure_ready(self) -> None:
        if self.profile is None:
            if self.params:
                lv = profile_from_params(self.params, n_motors=self._n_motors, autopilot=self.autopilot)
                self.profile, self.profile_from = lv.profile, "the log's parameters"
                self.profile_notes = (lv.taken, lv.assumed)
                log.info("vehicle from the log: %s; assumed: %s", "; ".join(lv.taken), "; ".join(lv.assumed))
            else:
                wait_s = self.cfg.param_wait_s
                waited = f" (none arrived in {wait_s:g} s of flight)" if wait_s else ""
                raise InputError(f"no vehicle profile: the vehicle's parameters are needed to build one"
                                 f"{waited}; or pass --vehicle NAME|PATH (built-in: uaf02e, sitl-quad)")
        if self.profile.n_motors != self._n_motors:
            raise InputError(f"vehicle profile {self.profile.name!r} has {self.profile.n_motors} motors, the "
                             f"vehicle reports a {self.vehicle_type} ({self._n_motors})")
        if self._gate is None:
            self._update_channels()
            self._gate = FlightGate(self.profile.hover_fraction, self.cfg.liftoff_s, self.cfg.ground_margin_m)
            self._gate.ground_d_m = self._ground_d_m
            self._health = HealthTracker(self.profile.n_motors, self.cfg.health)
            self._choose_basis()
            self._loe = np.zeros(self.profile.n_motors)
            self._loe_std = np.zeros(self.profile.n_motors)

    def _waiting_for_params(self, t_s: float) -> bool:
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

    def _step(self, step: Step) -> list[Estimate | Alert]:
        if self._waiting_for_params(step.t_s) or self.unsupported is not None:
            return []
        self._ensure_ready()
        if len(step.pwm_us) != self.profile.n_motors:
            return []
        self.t_s = step.t_s
        curve = self.thrust_curve()
        frac = curve.fraction(step.pwm_us, self.battery_v)
        if step.mask[2]:
            self._d_m = float(step.y[2])
        gate = self._gate.update(step.t_s, self.armed, self.landed_state, float(np.mean(frac)), self._d_m)
        if step.restart:
            self.restarts += 1
            self._need_reset = True
            self._steady.reset()
        out: list[Estimate | Alert] = []
        degraded = False
        not_judged: tuple[str, ...] = ()
        y0 = np.where(step.mask, step.y, 0.0)
        if gate == "airborne":
            if self.filter is None or self._need_reset:
                self._start_segment(step, frac, y0)
            else:
                u = self._lag.advance(frac, step.dt_s)
                try:
                    self.filter.step(u, step.dt_s, step.y, None if step.mask.all() else step.mask)
                except FilterDivergence as exc:
                    log.warning("t=%.2f s: %s; restarting the filter", step.t_s, exc)
                    self.divergences += 1
                    self.filter = None
                    self._start_segment(step, frac, y0)
                    degraded = True
            self.loe_raw = self.filter.loe.copy()
            self._fast_loe = self._relative(self.loe_raw)
            self._fast_std = self.filter.loe_std * self._consistency(step)
            health_loe, health_std = self._health_input(step.t_s)
            held = self._held(step.t_s, health_loe)
            health_loe = self._judged_motors(step.t_s, self._observable(health_loe))
            not_judged = self._report(step.t_s, health_loe, health_std, held)
            self._history.append((step.t_s, self._loe, self._loe_std, self._fast_loe, self._loe_is_steady))
            while self._history and self._history[0][0] < step.t_s - self.cfg.rollback_s:
                self._history.popleft()
            if step.t_s - self._segment_start_s >= self.cfg.settle_s:
                out.extend(self._announced(self._health.update(step.t_s, health_loe, health_std)))
            state = tuple(float(v) for v in self.filter.x)
        else:
            if self._history:  # the gate just closed: the last rollback_s may have touched the ground
                _, self._loe, self._loe_std, self._fast_loe, self._loe_is_steady = self._history[0]
                self._history.clear()
            self._need_reset = True
            self._steady.reset()
            self.steady_raw = None
            self._lost_motor = None
            if self._deferred:
                self._apply_deferred()
            self._top_seen_s = None
            state = tuple(float(v) for v in MAVLINK12.state_from(y0))
        step_loe = self._loe if self._fast_loe is None else self._fast_loe
        est = Estimate(step.t_s, tuple(float(v) for v in self._loe), tuple(float(v) for v in self._loe_std),
                       float(self.filter.adapt) if self.filter is not None else 1.0, gate, state,
                       float(self.filter.nis) if self.filter is not None else 0.0, degraded,
                       "steady" if self._loe_is_steady else "fast", tuple(float(v) for v in step_loe),
                       not_judged)
        return [est, *out]

    def _held(self, t_s: float, health_loe: np.ndarray) -> np.ndarray:
        """Motors whose level the steady basis holds after a confirmed critical (judged: critical)."""
        if self.basis != "steady":
            return np.zeros(len(health_loe), dtype=bool)
        return (t_s < self._hold_until) & ~np.isfinite(health_loe)

    def _report(self, t_s: float, health_loe, health_std, held) -> tuple[str, ...]:
        """Sets the reported LOE and σ to what the health levels judge — the fast estimate of a motor
        held critical — and NaN with a reason for every motor not judged at this step (a 0.00 there
        would read as healthy). Returns the reasons ("" where judged; empty when all are)."""
        n = len(health_loe)
        reasons = [""] * n
        low = self._anomalies.at_bottom(self._last_frac) if self._last_frac is not None \
            else np.zeros(n, dtype=bool)
        for i in range(n):
            if self._lost_motor is not None and n == 4 and i != self._lost_motor:
                reasons[i] = NOT_JUDGED_LOST
            elif low[i]:
                reasons[i] = NOT_JUDGED_FLOOR
            elif t_s - self._segment_start_s < self.cfg.settle_s:
                reasons[i] = NOT_JUDGED_SETTLING
            elif not held[i] and not math.isfinite(float(health_loe[i])):
                reasons[i] = NOT_JUDGED_WINDOW if self.basis == "steady" else NOT_JUDGED_SETTLING
        judged = np.array([r == "" for r in reasons])
        loe = np.where(held, self._fast_loe, health_loe)
        std = np.where(held, self._fast_std, health_std)
        self._loe = np.where(judged, loe, np.nan)
        self._loe_std = np.where(judged, std, np.nan)
        return () if judged.all() else tuple(reasons)

    def _choose_basis(self) -> None:
        basis = self.cfg.health_basis
        if basis == "auto":
            basis = "steady" if self.cfg.baseline is not None or self.profile.source == "log" else "fast"
        self.basis = basis
        if basis == "steady":
            b = self.cfg.baseline
            if b is not None:
                self.notes.extend(check_baseline(b, vehicle_identity(self), self.cfg.steady_window_s))
            if b is not None and len(b.loe) != self.profile.n_motors:
                raise InputError(f"the baseline {b.source} has {len(b.loe)} motors, this vehicle "
                                 f"{self.profile.n_motors}: a baseline must be a flight of the same vehicle")
            if b is not None and abs(b.window_s - self.cfg.steady_window_s) > 1e-9:
                raise InputError(f"the baseline {b.source} was measured with a {b.window_s:g} s steady "
                                 f"window, this run uses {self.cfg.steady_window_s:g} s")
            if b is not None and b.vehicle and b.vehicle != self.profile.name:
                raise InputError(f"the baseline {b.source} was modelled as {b.vehicle!r}, this flight as "
                                 f"{self.profile.name!r}: a baseline must be a flight of the same vehicle")
            self._hold_until = np.full(self.profile.n_motors, -np.inf)
            self._steady_sigma = np.full(self.profile.n_motors, AIRFRAME_SIGMA) if b is None \
                else np.asarray(b.sigma, dtype=float)
            ref = f"relative to the baseline {b.source}" if b is not None else \
                f"uncalibrated airframe, σ {AIRFRAME_SIGMA:g}; a --baseline flight narrows it"
            window = self.cfg.steady_window_s
            self.notes.append(f"health from the steady-state LOE (median over {window:g} s of "
                              f"flight; {ref}): the vehicle model is approximate, so per-step LOE "
                              "swings are not alerted on; a critical needs the output at its maximum too")

    def _health_input(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Sets the reported LOE/σ and returns what the health levels are judged on (NaN: hold)."""
        if self.basis != "steady":
            self._loe, self._loe_std = self._fast_loe, self._fast_std
            return self._loe, self._loe_std
        med = self._steady.push(t_s, self.loe_raw)
        self.steady_raw = None if med is None else med.copy()
        self._loe_is_steady = med is not None
        if med is None:  # not yet 10 s into the flight: report the fast value, judge nothing on it
            self._loe, self._loe_std = self._fast_loe, self._fast_std
        else:
            self._loe, self._loe_std = self._relative(med), self._steady_sigma
        # _last_frac is only set once the output detector exists (see _outputs)
        at_top = self._at_top_recently(t_s)
        h = self.cfg.health
        loe, std, self._hold_until = steady_judgement(
            t_s, None if med is None else self._loe, self._steady_sigma, self._fast_loe, self._fast_std,
            at_top, self._hold_until, h.critical, h.sigma_k, self.cfg.steady_window_s)
        return loe, std

    def _at_top_recently(self, t_s: float) -> np.ndarray:
        """Per motor: its output was at the top of its range within the last ``TOP_MEMORY_S``. After a
        loss the controller's demand on the weak motor oscillates about its top (RflyMAD HIL: at the
        top for 0.17 s, off it for 0.15 s, back), so "at the top at this very step" would let the
        confirmation of a critical lapse on every swing."""
        n = self.profile.n_motors
        if self._top_seen_s is None or len(self._top_seen_s) != n:
            self._top_seen_s = np.full(n, -np.inf)
        if self._last_frac is not None:
            self._top_seen_s[self._anomalies.at_top(self._last_frac)] = t_s
        return t_s - self._top_seen_s <= TOP_MEMORY_S + 1e-9

    def _judged_motors(self, t_s: float, loe: np.ndarray) -> np.ndarray:
        """A quad needs all four motors for attitude control: once one is critical on its LOE, the vehicle
        tumbles out of what the model describes, and the others' LOE follows the tumble (on the simulator
        the two motors beside a dead one read 0.3-1.0 within a second). So for a quad the other motors
        are held (NaN) for the rest of the flight, and the summary says so. Hexa- and octocopters keep
        control after one loss and keep being judged."""
        if self.profile.n_motors != 4 or self._health is None:
            return loe
        if self._lost_motor is None:
            crit = [i for i, m in enumerate(self._health.motors) if m.level == 2]
            if not crit:
                return loe
            self._lost_motor = crit[0]
            self.notes.append(f"motor {crit[0] + 1} critical at t = {t_s:.2f} s: a quad that lost a motor "
                              "is outside the model, so the other motors were not judged for the rest of "
                              "that flight")
        loe = np.array(loe, dtype=float)
        loe[np.arange(len(loe)) != self._lost_motor] = np.nan
        return loe

    def _observable(self, loe: np.ndarray) -> np.ndarray:
        """NaN (hold the level) for motors commanded to the bottom of their thrust range: thrust × (1 − γ)
        with no thrust says nothing about γ, so the filter's LOE of such a motor is unobservable (a quad
        losing motor 1 drives the opposite motor to its floor, and the filter then puts LOE 1 on it
        too)."""
        if self._last_frac is None:
            return loe
        low = self._anomalies.at_bottom(self._last_frac)
        if not low.any():
            return loe
        loe = np.array(loe, dtype=float)
        loe[low] = np.nan
        return loe

    def _announced(self, alerts: list[Alert]) -> list[Alert]:
        """LOE alerts, less those that would understate an output failure already announced for that
        motor (a motor switched off is critical; its LOE warning would read as an improvement)."""
        if self._anomalies is None:
            return alerts
        return [a for a in alerts if a.level == "critical" or not self._anomalies.active[a.motor - 1]]

    def _consistency(self, step: Step) -> float:
        """√(median NIS / outputs) over the last 5 s, at least 1: how much the filter's own σ understates
        its error when the model does not fit (a real vehicle at 10 Hz gives NIS of hundreds). The
        health test uses σ times this, so an inconsistent filter cannot alert on confident-looking
        noise."""
        self._nis_hist.append((step.t_s, self.filter.nis / max(int(step.mask.sum()), 1)))
        while self._nis_hist and self._nis_hist[0][0] < step.t_s - 5.0:
            self._nis_hist.popleft()
        return max(1.0, float(np.median([v for _, v in self._nis_hist])) ** 0.5)

    def _relative(self, loe: np.ndarray) -> np.ndarray:
        """The LOE to report (:func:`mavhealth.steady.relative_loe`): against the baseline if there is
        one; relative to the strongest motor where the profile is only approximate (built from a log)
        or a baseline is used."""
        base = self.cfg.baseline
        rel = self.cfg.relative_to_strongest
        if rel is None:
            rel = base is not None or (self.profile is not None and self.profile.source == "log")
        return relative_loe(loe, None if base is None else base.loe, rel)

    def _start_segment(self, step: Step, frac: np.ndarray, y0: np.ndarray) -> None:
        x0 = MAVLINK12.state_from(y0)
        self._lag = MotorLag(self.profile.motor_tau_s, frac)
        if self.filter is None:
            model = ModelParams.from_profile(self.profile)
            # a profile built from a log is approximate: let the LOE go below 0 (a motor stronger than
            # the model) instead of forcing the imbalance onto the other motors
            lower = -0.5 if self.profile.source == "log" else 0.0
            cfg = FilterConfig(r=self.profile.sensor_noise.r_diag(), q_loe=self.cfg.q_loe, loe_lower=lower)
            self.filter = make_filter(self.filter_name, model, MAVLINK12, cfg, x0)
        else:
            self.filter.reset_state(x0)
        self._need_reset = False
        self._segment_start_s = step.t_s

    def why_no_estimate(self) -> str | None:
        """Why no estimate came out, naming what was missing (None if that is not the reason)."""
        if self.too_slow_hz is not None:
            return next(n for n in self.notes if n.startswith("ATTITUDE arrives at"))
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

    @property
    def input_gaps(self) -> int:
        return self._aligner.gaps

    def levels(self) -> list[str]:
        """Each motor's health level now (empty until the vehicle is known and flying)."""
        return self._health.levels() if self._health is not None else []

    @property
    def gate_state(self) -> str:
        return self._gate.current if self._gate else "disarmed"
