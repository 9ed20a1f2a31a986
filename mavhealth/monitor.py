"""The health monitor: records in, estimates and alerts out, push-driven and without I/O.

``HealthMonitor.feed(record)`` composes the parts, one way: the vehicle's records
(:mod:`mavhealth.vehicle_setup`) → outputs conditioned (:mod:`mavhealth.ingest.conditioning`) and the
attitude stream watched (:mod:`mavhealth.stream`) → aligned into steps (:mod:`mavhealth.ingest.align`)
→ the flight gate (:mod:`mavhealth.estimate.gate`) → the filter (:mod:`mavhealth.estimate.estimator`)
→ the judgement (:mod:`mavhealth.judge`) → events. The live loop, the replay loop and the MAVProxy
module are thin shells over it (:mod:`mavhealth.runner`).
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from collections.abc import Callable
from typing import Any, Final

import numpy as np
from mypy_extensions import mypyc_attr

from .config import MonitorConfig
from .errors import ConfigError, UsageError
from .estimate.balance import BalanceTracker, judge_balance
from .estimate.estimator import Estimator
from .estimate.gate import FlightGate
from .estimate.identify import Calibration, Identification
from .events import Alert, Estimate, Notice, RunInfo
from .filters.base import RunningFilter
from .identity import vehicle_identity
from .ingest.align import Aligner, Step
from .ingest.conditioning import OutputConditioner
from .ingest.records import Attitude, Battery, Heartbeat, LandedState, LocalPosition, ParamValue, ServoOutput
from .judge.judge import HealthJudge
from .model import MAVLINK12
from .stream import RateCheck, StreamWatch, reboot_note
from .thrust import ThrustCurve
from .vehicle import VehicleProfile
from .vehicle_setup import VehicleSetup

log = logging.getLogger(__name__)
# median NIS per output over the first seconds after the identification above which the identified
# model does not describe the vehicle: a consistent filter gives 1, the identified real flights 1.1-2.4
# over the flight and up to ~17 in those first seconds (R still adapting); the ArduPilot SITL logs gave
# 120-600 when, in development, fits were taken after 8 s of their calm hover
NIS_LIMIT: Final = 50.0
VALIDATE_S: Final = 5.0  # of flight after the identification the model is checked on


def mean_of(values: list[float]) -> float:
    """``float(np.array(values).sum()) / len(values)`` of a frame's values: in plain floats below 8
    values, where numpy adds them one by one too (the same value, without its per-call cost); numpy's
    own sum from 8 on (it adds pairwise there)."""
    n = len(values)
    if n >= 8:
        return float(np.array(values).sum()) / n
    total = 0.0  # sum() from its start value 0: the same additions in the same order
    for v in values:
        total += v
    return total / n


def landed_state(y: list[float], mask: list[bool]) -> tuple[float, ...]:
    """``MAVLINK12.state_from(np.where(mask, y, 0.0))`` as a tuple, in plain floats (every step on the
    ground; the same operations in the same order, so the same values — tests/test_monitor_lean.py):
    the state reported while the filter does not run."""
    v: list[float] = [y[i] if mask[i] else 0.0 for i in range(12)]
    if not all(math.isfinite(x) for x in v):  # math.tan(inf) raises where numpy gives NaN
        return tuple(MAVLINK12.state_from(np.array(v)).tolist())
    phi, th = v[3], v[4]
    p_, q, r = v[9], v[10], v[11]
    sphi, cphi, tth, cth = math.sin(phi), math.cos(phi), math.tan(th), math.cos(th)
    return (v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7], v[8],
            p_ + sphi * tth * q + cphi * tth * r, cphi * q - sphi * r, (sphi * q + cphi * r) / cth)


# compiled (mavhealth/_native.py); a subclass may watch its steps (tests, bench/real_logs.py)
@mypyc_attr(allow_interpreted_subclasses=True)
class HealthMonitor:
    """Feed records of every system; the first autopilot HEARTBEAT (or ``config.sysid``) picks the
    vehicle, the rest is ignored. ``profile`` None: the simulator's own when it announces itself
    (parameter SIM_STUB), else one built from the vehicle's parameters at the first airborne step."""

    def __init__(self, profile: VehicleProfile | None = None, config: MonitorConfig | None = None):
        if profile is not None and not isinstance(profile, VehicleProfile):  # a name, say: the profile
            raise ConfigError("profile", "a VehicleProfile (mavhealth.vehicle.load_profile(name)) or None",
                              profile)
        if config is not None and not isinstance(config, MonitorConfig):
            raise ConfigError("config", "a MonitorConfig or None", config)
        cfg = self.cfg = config or MonitorConfig()
        self.notes: list[str] = []  # what the user must know about this run (also in the summary)
        self.aligner = Aligner(list(range(8)), gap_s=cfg.gap_s)
        self.vehicle = VehicleSetup(profile, cfg, self.notes, self.aligner.set_motor_channels)
        self.conditioner = OutputConditioner(self.aligner, self.vehicle, cfg.gap_s)
        self.rate = RateCheck(cfg.min_rate_hz, self.notes)
        self.watch = StreamWatch(cfg.min_rate_hz, cfg.gap_s, self.notes)  # ATTITUDE stopped or slow: paused
        self.gate = FlightGate(None, cfg.liftoff_s, cfg.ground_margin_m)
        self.estimator = Estimator(cfg.filter_name, cfg.q_loe)
        self.judge: HealthJudge | None = None  # once the vehicle's profile is known
        self.calibration: Calibration | None = None  # identifying the vehicle from this flight
        self.identification: Identification | None = None  # its outcome
        self.balance: BalanceTracker | None = None  # the flight's steady balance (once the profile is known)
        self._validated = False  # the identified model was checked on the flight after it
        self._divergences_at_id = 0  # the filter's divergences when the identified model was taken on
        self.filter_name = cfg.filter_name
        self.t_s: float | None = None  # the last step's time
        self.loe_raw: list[float] | None = None  # the filter's LOE at the last airborne step
        self.last_accepted = False  # the last record fed was the vehicle's
        self._last_att_ms: int | None = None
        self._notices: list[Notice] = []  # for the next events returned
        self._reboots_said = 0
        self._d_m: float | None = None
        self._low_rate_said = False

    def levels(self) -> list[str]:
        return self.judge.levels() if self.judge is not None else []  # empty until flying

    def run_info(self) -> RunInfo:
        """What the run's summary says of the monitor's side, now."""
        p, b, pn = self.vehicle.profile, self.cfg.baseline, self.vehicle.profile_notes
        unidentified = () if self.calibration is None else (
            f"vehicle not identified from this flight ({self.calibration.why_not()}): health from the "
            "steady basis",)
        return RunInfo(p.name if p else None, self.filter_name, p.n_motors if p else None,
                       (*self.notes, *unidentified, *self.link_notes()), self.basis, self.input_gaps,
                       self.sysid, self.compid,
                       None if b is None else {"source": b.source, "loe": list(b.loe),
                                               "sigma": list(b.sigma)},
                       pn and {"taken": list(pn[0]), "assumed": list(pn[1])}, self._identification_info(),
                       self._balance_info(), self.low_rate)

    def _balance_info(self) -> dict | None:
        """The balance's summary, per motor judged (:func:`mavhealth.estimate.balance.judge_balance`)."""
        if self.balance is None:
            return None
        return judge_balance(self.balance.result(), self.cfg.health)

    @property
    def low_rate(self) -> bool:
        """The stream is too slow for the filter (:class:`~mavhealth.stream.RateCheck`): the flight is
        judged on its steady balance alone (:mod:`mavhealth.estimate.balance`)."""
        return self.rate.too_slow_hz is not None

    def _identification_info(self) -> dict | None:
        """The identification's summary; while (or when) the flight never identified the vehicle, why."""
        if self.identification is not None:
            return self.identification.summary()
        c = self.calibration
        if c is None:
            return None
        out = c.last.summary() if c.last is not None else {"ok": False}
        out["why"] = c.why_not()
        return out

    def why_no_estimate(self) -> str | None:  # naming what was missing (None: that is not the reason)
        if self.low_rate:
            b = self.balance.result() if self.balance is not None else None
            if b is not None and b.ok:
                return None  # judged on the balance
            rate = f"ATTITUDE arrives at {self.rate.too_slow_hz:.1f} Hz, too slow for the filter"
            why = self.vehicle.why_not() or (b.why if b is not None else "the vehicle was never modelled")
            return f"{rate}, and its steady balance cannot be judged: {why}"
        return self.rate.refusal or self.vehicle.why_not()

    def link_notes(self) -> list[str]:
        """What else was on the link and what was done to the input (for the summary)."""
        return [*self.vehicle.link_notes(), *self.watch.summary_notes(), *self.conditioner.notes(),
                *self.aligner.notes(), *self.conditioner.bad_note()]

    def feed(self, rec) -> list[Estimate | Alert | Notice]:
        """One record → its events (Estimates, Alerts, Notices); ``last_accepted``: was it the vehicle's."""
        v = self.vehicle
        try:
            self.last_accepted = v.accepts(rec)
        except AttributeError:  # not a record: it has no sysid/compid (the first thing accepts reads)
            raise UsageError(f"HealthMonitor.feed: expected a record of mavhealth.ingest.records "
                             f"(Attitude, ServoOutput, LocalPosition, Heartbeat, ...), got "
                             f"{type(rec).__name__}") from None
        if not self.last_accepted:
            return []
        if isinstance(rec, Attitude):  # the streams first, by how often they come
            return self._calibration_watch(self._attitude(rec))
        if isinstance(rec, ServoOutput):
            return self._calibration_watch(self._outputs(rec))
        if isinstance(rec, LocalPosition):
            self.gate.position(rec.d_m, v.armed)
            if self.low_rate:  # no steps carry it
                self._d_m = rec.d_m
            self.aligner.push(rec)
        elif isinstance(rec, Heartbeat):
            v.heartbeat(rec)
        elif isinstance(rec, ParamValue):
            v.param(rec, self.gate.current == "airborne", self.t_s)
        elif isinstance(rec, LandedState):
            v.landed_state = rec.landed_state
        elif isinstance(rec, Battery):
            v.battery_v = rec.voltage_v
        return []

    # what the monitor's parts know, read through it (the summary, the CLI, the MAVProxy module)
    @property
    def sysid(self) -> int | None:
        """``vehicle.sysid``"""
        return self.vehicle.sysid

    @property
    def compid(self) -> int | None:
        """``vehicle.compid``"""
        return self.vehicle.compid

    @property
    def vehicle_type(self) -> str | None:
        """``vehicle.vehicle_type``"""
        return self.vehicle.vehicle_type

    @property
    def autopilot(self) -> int | None:
        """``vehicle.autopilot``"""
        return self.vehicle.autopilot

    @property
    def params(self) -> dict[str, float]:
        """``vehicle.params``"""
        return self.vehicle.params

    @property
    def armed(self) -> bool:
        """``vehicle.armed``"""
        return self.vehicle.armed

    @property
    def landed_state(self) -> int | None:
        """``vehicle.landed_state``"""
        return self.vehicle.landed_state

    @property
    def battery_v(self) -> float | None:
        """``vehicle.battery_v``"""
        return self.vehicle.battery_v

    @property
    def profile(self) -> VehicleProfile | None:
        """``vehicle.profile``"""
        return self.vehicle.profile

    @property
    def profile_from(self) -> str | None:
        """``vehicle.profile_from``"""
        return self.vehicle.profile_from

    @property
    def profile_notes(self) -> tuple[tuple[str, ...], tuple[str, ...]] | None:
        """``vehicle.profile_notes``"""
        return self.vehicle.profile_notes

    @property
    def seen(self) -> Counter:
        """``vehicle.seen``"""
        return self.vehicle.seen

    @property
    def ignored(self) -> Counter:
        """``vehicle.ignored``"""
        return self.vehicle.ignored

    @property
    def vehicles_seen(self) -> dict[int, int]:
        """``vehicle.vehicles_seen``"""
        return self.vehicle.vehicles_seen

    @property
    def unsupported(self) -> str | None:
        """``vehicle.unsupported``"""
        return self.vehicle.unsupported

    @property
    def thrust_curve(self) -> Callable[[], ThrustCurve]:
        """``vehicle.thrust_curve``"""
        return self.vehicle.thrust_curve

    @property
    def accepts(self) -> Callable[[Any], bool]:
        """``vehicle.accepts``"""
        return self.vehicle.accepts

    @property
    def filter(self) -> RunningFilter | None:
        """``estimator.filter``"""
        return self.estimator.filter

    @property
    def restarts(self) -> int:
        """``estimator.restarts``"""
        return self.estimator.restarts

    @property
    def divergences(self) -> int:
        """``estimator.divergences``"""
        return self.estimator.divergences

    @property
    def too_slow_hz(self) -> float | None:
        """``rate.too_slow_hz``"""
        return self.rate.too_slow_hz

    @property
    def bad_pwm(self) -> int:
        """``conditioner.bad_pwm``"""
        return self.conditioner.bad_pwm

    @property
    def glitches(self) -> int:
        """``conditioner.glitches``"""
        return self.conditioner.glitches

    @property
    def restamped_servo(self) -> int:
        """``conditioner.restamped``"""
        return self.conditioner.restamped

    @property
    def reboots(self) -> int:
        """reboots seen (time going back)"""
        return len(self.aligner.reboots)

    @property
    def input_gaps(self) -> int:
        return self.aligner.gaps

    @property
    def gate_state(self) -> str:
        return self.gate.current

    @property
    def basis(self) -> str | None:  # fast / steady
        return self.judge.basis.basis if self.judge else None

    @property
    def steady_raw(self) -> np.ndarray | None:
        return self.judge.basis.steady_raw if self.judge else None

    @property
    def reported_loe(self) -> np.ndarray | None:
        return np.array(self.judge.loe) if self.judge else None

    def _calibration_watch(self, events: list) -> list:
        """What the vehicle is identified from must be healthy: an alert before it ends the calibration."""
        if self.calibration is not None and not self.calibration.stopped:
            alert = next((e for e in events if isinstance(e, Alert) and e.level != "ok"), None)
            if alert is not None:
                self.calibration.stop(f"motor {alert.motor} was alerted at {alert.t_s:.1f} s before the "
                                      "vehicle was identified")
        return events

    def _outputs(self, s: ServoOutput) -> list[Alert] | list[Notice] | list[Alert | Notice]:
        paired = self.vehicle.paired(self.conditioner.unwrapped(s, self._last_att_ms))
        if paired is None or not self.conditioner.plausible(paired):
            return []
        s = self.conditioner.deglitched(paired)
        self.aligner.push(s)
        if self.low_rate:
            return self._low_rate_frame(s)
        alerts: list[Alert] | list[Alert | Notice] = self._output_checks(s)
        if self._notices:
            alerts, self._notices = [*self._notices, *alerts], []
        return alerts

    def _output_checks(self, s: ServoOutput) -> list[Alert]:
        """Output anomalies while airborne and the ATTITUDE stream is fit (else the gate is stale)."""
        t_s = s.t_boot_us / 1e6
        checked = self.gate.current == "airborne" and self.vehicle.profile is not None and s.port == 0
        if checked:  # the stream watch sees only the frames checked: it says when ATTITUDE lags them
            self._notices.extend(self.watch.output(t_s))
        if not checked or self.watch.paused:
            if self.judge is not None:
                self.judge.outputs.off()
            return []
        pwm = self.aligner.motor_pwm_list(s)  # plain floats through the output checks
        if pwm is None:
            return []
        fractions = self.vehicle.fractions()
        frac = fractions.of(pwm, self.vehicle.battery_v)
        if self.balance is not None and len(frac) == self.balance.n:
            self.balance.add(t_s, frac)
        settled = t_s - self.estimator.segment_start_s >= self.cfg.settle_s
        j = self.judge
        assert j is not None  # made by the time the gate can be airborne
        return j.output_frame(t_s, pwm, frac, fractions.curve.pwm_min_us, settled, self.t_s)

    def _low_rate_frame(self, s: ServoOutput) -> list[Notice]:
        """An output frame of a stream too slow for the filter: the flight gate and the balance only
        (no alert: a per-flight verdict, at the end). The first one, once the vehicle is modelled, says
        so (and so opens the run's outputs)."""
        t_s = s.t_boot_us / 1e6
        v = self.vehicle
        if s.port != 0 or (self.judge is None and not v.armed):
            return []  # modelled once armed: a ground station downloads the parameters before
        profile = self._ready(t_s)  # v.profile
        if profile is None:
            return []
        pwm = self.aligner.motor_pwm_list(s)
        if pwm is None or len(pwm) != profile.n_motors:
            return []
        frac = v.fractions().of(pwm, v.battery_v)  # as a step's (_step): the same values as the array's
        gate = self.gate.update(t_s, v.armed, v.landed_state, mean_of(frac), self._d_m)
        self.t_s = t_s
        balance = self.balance
        assert balance is not None  # made with the judge, by _ready
        if gate == "airborne":
            balance.add(t_s, frac)
        else:
            balance.off()
            v.landed()
        if self._low_rate_said:
            return []
        self._low_rate_said = True
        note = (f"the stream is too slow for the filter ({self.rate.too_slow_hz:.1f} Hz): the flight is "
                "judged on its steady balance (how hard each motor was driven over the flight): a verdict "
                "for the flight, no alert during it")
        self.notes.append(note)
        return [Notice(t_s, "mavhealth: " + note[:120])]

    def _ready(self, t_s: float) -> VehicleProfile | None:
        """The vehicle's profile once it can be modelled (the judge and the balance made then), else None."""
        v = self.vehicle
        if v.vehicle_type is None or v.waiting_for_params(t_s) or v.unsupported is not None:
            return None
        profile = v.ensure_profile()
        if self.judge is None:
            v.update_channels()
            self.gate.configure(profile.hover_fraction)
            notes = [] if self.low_rate else self.notes  # its basis notes: not this run's
            self.balance = BalanceTracker(profile, recent_s=self.cfg.steady_window_s)
            self.judge = HealthJudge(self.cfg, profile, notes, lambda: vehicle_identity(self), self.balance)
            cfg = self.cfg
            if cfg.identify == "auto" and profile.source == "log" and cfg.baseline is None \
                    and cfg.health_basis == "auto" and not self.low_rate:
                self.calibration = Calibration(profile)
        return profile

    def _attitude(self, a: Attitude) -> list[Notice] | list[Estimate | Alert | Notice]:
        self._last_att_ms = a.t_boot_ms
        if self.rate.take(a.t_boot_ms):
            return []  # refused, or the first samples that judge the rate
        notices = self.watch.attitude(a.t_boot_ms)
        if self.watch.paused:
            return notices  # stopped or slow: nothing judged until it is back
        step = self.aligner.push(a)
        if len(self.aligner.reboots) > self._reboots_said:
            self._reboots_said = len(self.aligner.reboots)
            self.notes.append(reboot_note(*self.aligner.reboots[-1]))
        if step is None or self.vehicle.vehicle_type is None:
            return notices
        return notices + self._step(step)

    def _step(self, step: Step) -> list[Estimate | Alert]:
        v = self.vehicle
        profile = self._ready(step.t_s)
        if profile is None:
            return []
        if len(step.pwm_us) != profile.n_motors:
            return []
        self.t_s = step.t_s
        # plain floats from here to the judge (numpy's per-call cost is most of the work on so few)
        frac = v.fractions().of(step.pwm_us, v.battery_v)
        if step.measured == 12:  # the position is measured: D is
            self._d_m = float(step.y[2])
        gate = self.gate.update(step.t_s, v.armed, v.landed_state, mean_of(frac), self._d_m)
        j, est = self.judge, self.estimator
        assert j is not None  # made by _ready
        if step.restart:
            est.restart()
            j.basis.restart()
        alerts: list[Alert]
        not_judged: tuple[str, ...]
        alerts, not_judged, degraded = [], (), False
        if gate == "airborne":
            degraded = est.step(profile, step.t_s, step.dt_s, step.y, step.mask, frac, None, step.measured)
            filt = est.filter
            assert filt is not None  # a step leaves one
            self.loe_raw = filt.loe.tolist()
            k = est.consistency(step.t_s, step.measured)
            fast_std = [s * k for s in filt.loe_std_list()]
            settled = step.t_s - est.segment_start_s >= self.cfg.settle_s
            alerts, not_judged = j.airborne(step.t_s, self.loe_raw, fast_std, settled)
            if j.basis.identified:
                self._still_fits(step.t_s)
            if self.calibration is not None and settled and not degraded \
                    and not (any(j.outputs.bottom_flags()) or any(j.top_recently(step.t_s))):
                self._calibrate(step, np.array(frac))  # not where an output is at an end of its range
            state = tuple(filt.x.tolist())
        else:
            j.landed()
            est.stop()
            v.landed()
            balance = self.balance
            assert balance is not None  # made with the judge
            balance.off()
            state = landed_state(step.y.tolist(), step.mask.tolist())
        return [j.estimate(step.t_s, gate, state, est.filter, degraded, not_judged), *alerts]

    def _still_fits(self, t_s: float) -> None:
        """The identified model is checked on the flight that follows it, data it was not fitted to: a
        median NIS per output above NIS_LIMIT over its first VALIDATE_S (from 1.5 s after the filter's
        start, which converges from the measurement) while every motor is healthy (a fault explains its
        own innovations), or the filter diverging twice on it, means it does not describe the vehicle —
        barely excited while identified, or a log whose states disagree with each other — and health
        goes back to the steady basis for the rest of the flight. Later a model that fits less well
        only widens the σ (the consistency). This catches gross mismatches only: at 50 Hz the filter
        follows the measured rates whatever the gains."""
        est = self.estimator
        if est.divergences - self._divergences_at_id >= 2:
            self._drop_identified(t_s, f"the filter diverged {est.divergences - self._divergences_at_id} "
                                       "times on it")
            return
        if self._validated or t_s - est.segment_start_s < 1.5 + VALIDATE_S:
            return
        self._validated = True
        nis = est.median_nis(t_s)
        j = self.judge
        assert j is not None  # checked from _step
        if nis is None or nis < NIS_LIMIT or any(lv != "ok" for lv in j.levels()):
            return
        self._drop_identified(t_s, f"median NIS per output {nis:.3g} over the {VALIDATE_S:g} s after it, "
                                   f"limit {NIS_LIMIT:g}")

    def _drop_identified(self, t_s: float, why: str) -> None:
        self.notes.append(f"the identified model did not fit the flight after it ({why}; t = {t_s:.1f} s): "
                          "health from the steady basis for the rest of the flight")
        self.estimator.drop_model()
        j = self.judge
        assert j is not None  # checked from _step
        j.basis.drop_identified()

    def _calibrate(self, step: Step, frac) -> None:
        c = self.calibration
        assert c is not None  # _step calls it only then
        result = c.add(step.t_s, step.dt_s, step.y, step.mask, frac, self.estimator.segments)
        if result is None:
            return
        self.identification, self.calibration = result, None
        self.notes.append(result.note())
        if result.ok:
            identified, j = result.profile, self.judge
            assert identified is not None and j is not None  # an ok identification has its profile
            self.estimator.use(identified, result.q_rates)
            j.basis.use_identified()
            self._divergences_at_id = self.estimator.divergences
        log.info("%s", result.note())

