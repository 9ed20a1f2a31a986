"""The summary dict of a run, built estimate by estimate and alert by alert (:class:`SummaryBuilder`), and
why a motor is not judged at an estimate (:class:`JudgedTracker`).

The summary::

    {"source": str, "vehicle": str, "filter": str, "t_start_s": float|null, "t_end_s": float|null,
     "estimates": int,
     "verdict": "healthy"|"warning"|"critical"|"not judged", "verdict_reason": str,
     "airborne_s": float, "judged_s": float,
     "motors": [{"motor": 1, "verdict": ..., "loe_flight": float|null,
                 "loe_flight_ci": [float, float]|null, "judged_s": float,
                 "not_judged": {reason: seconds, ...},
                 "loe_final": float|null, "loe_last_judged": float|null, "loe_max": float|null,
                 "first_warning_s": float|null, "first_critical_s": float|null}, ...],
     "alerts": [{"t_s": float|null, "motor": int, "level": "warning"|"critical"|"ok",
                 "loe": float|null, "text": str}, ...],
     "input": {"messages": int, "bad": int, "gaps": int, "stopped": str|null,
               "received": int, "lost": int,     (the vehicle's packets, from sequence numbers)
               "signing": {"require": bool, "good": int, "bad_signature": int, "rejected": int,
                           "unsigned_accepted": int}}}   (live links with --signing-key only)

The run adds (:mod:`mavhealth.runner`): ``notes``, ``health_basis``, ``identification``, and the flight's
steady balance (:mod:`mavhealth.estimate.balance`): ``balance`` {"samples", "span_s", "rate_hz", "why",
"sigma_airframe"} and each motor's ``balance`` {"eff", "loe", "se", "sigma", "level"} (null without one);
a stream too slow for the filter is judged on it (``health_basis`` "balance",
:func:`mavhealth.sinks.summary.verdict.add_balance`).

Times are seconds of vehicle boot time; floats are rounded to 4 decimals; NaN/inf become null.

*Judged*: a motor is judged at an estimate when the estimate gives no reason for it in
:attr:`Estimate.not_judged` and its LOE is finite (a NaN LOE without a reason counts as not judged,
reason :data:`NOT_JUDGED_NO_VALUE`); on the ground its frozen LOE counts as judged only once it was
judged in flight (:class:`JudgedTracker`; before that the reason is :data:`NOT_JUDGED_NOT_YET`).
Durations are sums of step durations (the time since the previous estimate) over the estimates whose
gate is ``airborne``; a step longer than :data:`MAX_STEP_S` (a gap, a reboot) is not counted.

- ``airborne_s``: seconds airborne; ``judged_s`` (top level): seconds in which *every* motor was judged.
- per motor ``judged_s``: airborne seconds in which that motor was judged; ``not_judged``: the airborne
  seconds it was not, by reason (an object ``{reason: seconds}``, longest first; empty if always judged).
- ``loe_flight``: the flight's health of that motor, the median LOE over its judged airborne estimates
  (null if none) — from its first warning or critical on, for a motor that had one
  (``loe_flight_from``: ``"first alert"``, else ``"flight"``): a motor that lost 40 % at 30 s of a
  45 s flight is 0.4 now, and the median over the whole flight would read 0.00.
  ``loe_flight_ci``: ``loe_flight`` ± 2 × the median ``loe_std`` of those estimates,
  widened to cover their 5–95 % spread where that is wider, clipped to [0, 1]. Not a bootstrap over
  steps: successive estimates are strongly autocorrelated (on the steady basis each is a 10 s median),
  so the steps are far fewer independent samples than they look.
- ``verdict``, ``verdict_reason``: see :mod:`mavhealth.sinks.summary.verdict`.
- ``t_start_s`` / ``t_end_s``: time of the first / last estimate; null when there was none
  (``estimates`` is then 0 and every LOE is null).
- ``loe_final``: the motor's LOE in the last estimate, null if it was not judged there;
  ``loe_last_judged``: its LOE in the last estimate where it was judged (null if never).
- ``loe_max``: the maximum over the judged estimates taken while the gate was ``airborne`` (while not
  airborne the LOE is frozen at the last airborne value, so nothing is lost); null if there was none.
- ``first_warning_s``: the first alert of level ``warning`` *or* ``critical`` (reaching critical
  implies having reached the warning level); ``first_critical_s``: the first ``critical`` alert.
- ``alerts``: in arrival order, at most :data:`MAX_ALERTS` (the first ones: the onset is what matters;
  the verdicts and first-warning/critical times still see every alert). Dropping is logged once.

Memory is bounded: the LOE samples behind the medians are thinned to every 2nd, 4th … estimate once
more than :data:`MAX_SAMPLES` are kept per motor (a uniform subsample in time), and at most
:data:`MAX_REASONS` distinct reasons are kept per motor (the rest are counted as ``other``). So is the
cost of a summary taken during the run (``result(stats, sample_limit=…)``, the session's checkpoints):
its medians are taken over an evenly spaced subsample of at most about that many samples per motor.
"""

from __future__ import annotations

import logging
import math
from array import array
from typing import cast

import numpy as np

from mavhealth.errors import ConfigError, UsageError
from mavhealth.events import LEVELS, Alert, Estimate, InputStats
from mavhealth.ids import MAX_MOTORS
from mavhealth.sinks.summary.verdict import MIN_JUDGED_S, vehicle_verdict

log = logging.getLogger("mavhealth.sinks.summary")  # its name before the split: the CLI prints it

MAX_ALERTS = 1000
MAX_STEP_S = 1.0  # a longer step between estimates is a gap: its time is not counted
MAX_SAMPLES = 100_000  # LOE samples kept per motor before thinning
MAX_REASONS = 16
MAX_REASON_CHARS = 200
NOT_JUDGED_NO_VALUE = "no finite estimate"
NOT_JUDGED_NOT_YET = "not judged in flight yet"


def _r4(x: object) -> float | None:
    """A float rounded to 4 decimals, or None for NaN/inf/None."""
    if x is None:
        return None
    x = float(x)  # type: ignore[arg-type]
    return round(x, 4) if math.isfinite(x) else None


def not_judged_reasons(e: Estimate, n_motors: int) -> tuple[str, ...]:
    """Per motor why it is not judged in ``e`` ("" where it is): the estimate's own reason, or
    :data:`NOT_JUDGED_NO_VALUE` where its LOE is not finite. Raises ``ValueError`` naming
    ``Estimate.not_judged`` if that has the wrong length or holds something other than strings."""
    given: tuple[object, ...] = e.not_judged  # its items are checked here: not read as str
    if given and len(given) != n_motors:
        raise UsageError(f"Estimate.not_judged: expected {n_motors} reasons (or none), got {len(given)}")
    out = []
    for i in range(n_motors):
        reason = given[i] if given else ""
        if type(reason) is not str:
            raise UsageError(f"Estimate.not_judged[{i}]: expected a string, got {reason!r}")
        if not reason:
            try:
                finite = math.isfinite(e.loe[i])
            except (TypeError, IndexError):
                finite = False
            if not finite:
                reason = NOT_JUDGED_NO_VALUE
        out.append(reason)
    return tuple(out)


class JudgedTracker:
    """Per motor why it is not judged, estimate after estimate (feed every one, in order): the reasons of
    :func:`not_judged_reasons`, and, while the gate is not ``airborne``, :data:`NOT_JUDGED_NOT_YET` for a
    motor never judged in flight so far — its frozen LOE is then the filter's initial value, which
    would read as healthy. After a flight the frozen value is the last one judged and counts as judged."""

    def __init__(self, n_motors: int):
        self.n_motors = n_motors
        self._flown = [False] * n_motors
        self._all_flown = False
        self._none = ("",) * n_motors

    @property
    def all_flown(self) -> bool:
        """Every motor has been judged in flight once: from now on only an estimate's own reasons or a
        NaN make a motor not judged."""
        return self._all_flown

    def reasons(self, e: Estimate) -> tuple[str, ...]:
        if self._all_flown and not e.not_judged:  # the common estimate: nothing but a NaN can make one
            try:
                total = sum(e.loe)
            except TypeError:
                total = math.nan
            if total - total == 0.0 and len(e.loe) == self.n_motors:  # every LOE finite
                return self._none
        reasons = list(not_judged_reasons(e, self.n_motors))
        airborne = e.gate == "airborne"
        for i, r in enumerate(reasons):
            if r:
                continue
            if airborne:
                self._flown[i] = True
            elif not self._flown[i]:
                reasons[i] = NOT_JUDGED_NOT_YET
        self._all_flown = all(self._flown)
        return tuple(reasons)


class _Samples:
    """LOE and σ of one motor's judged airborne estimates, thinned to stay under MAX_SAMPLES."""

    __slots__ = ("loe", "std", "stride", "seen")

    def __init__(self) -> None:
        self.loe = array("d")
        self.std = array("d")
        self.stride = 1
        self.seen = 0

    def add(self, loe: float, std: float) -> None:
        if self.seen % self.stride == 0:
            self.loe.append(loe)
            self.std.append(std)
            if len(self.loe) > MAX_SAMPLES:
                self.loe = self.loe[::2]
                self.std = self.std[::2]
                self.stride *= 2
        self.seen += 1

    def flight(self, limit: int | None = None) -> tuple[float | None, list[float] | None]:
        """(median LOE, [low, high]) as in the module doc; (None, None) without samples. ``limit``: over
        at most about that many of the samples, evenly spaced (a checkpoint's bounded cost)."""
        if not self.loe:
            return None, None
        every = 1 if limit is None else max(1, -(-len(self.loe) // limit))
        loe = np.frombuffer(self.loe, dtype=float)[::every]
        mid = float(np.median(loe))
        std = np.frombuffer(self.std, dtype=float)[::every]
        std = std[np.isfinite(std)]
        half = 2.0 * float(np.median(std)) if std.size else 0.0
        q05, q95 = (float(q) for q in np.quantile(loe, [0.05, 0.95]))
        low, high = min(mid - half, q05), max(mid + half, q95)
        return mid, [min(max(low, 0.0), 1.0), min(max(high, 0.0), 1.0)]


class SummaryBuilder:
    """Accumulates estimates and alerts into the summary dict of the module doc (bounded memory)."""

    def __init__(self, source: object, vehicle: object, filter_name: object, n_motors: object):
        # typed object and checked here: compiled (mypyc), a parameter typed str or int would refuse a
        # wrong value first with a TypeError that names neither it nor the setting
        if type(n_motors) is not int or not 1 <= n_motors <= MAX_MOTORS:
            raise ConfigError("n_motors", f"an integer in 1..{MAX_MOTORS}", n_motors)
        for field_name, value in (("source", source), ("vehicle", vehicle), ("filter_name", filter_name)):
            if not isinstance(value, str):
                raise ConfigError(field_name, "a string", value)
        self.source: str = cast(str, source)
        self.vehicle: str = cast(str, vehicle)
        self.filter_name: str = cast(str, filter_name)
        self.n_motors: int = n_motors
        self._estimates = 0
        self._t_start_s: float | None = None
        self._t_end_s: float | None = None
        self._loe_final: list[float | None] | None = None
        self._loe_last_judged: list[float | None] = [None] * n_motors
        self._loe_max: list[float | None] = [None] * n_motors
        self._first_warning_s: list[float | None] = [None] * n_motors
        self._first_critical_s: list[float | None] = [None] * n_motors
        self._alerts: list[dict] = []
        self._alerts_dropped = 0
        self._airborne_s = 0.0
        self._all_judged_s = 0.0
        self._judged_s = [0.0] * n_motors
        self._not_judged_s: list[dict[str, float]] = [{} for _ in range(n_motors)]
        self._samples = [_Samples() for _ in range(n_motors)]
        self._since_alert: list[_Samples | None] = [None] * n_motors  # from the motor's first alert on
        self._judged = JudgedTracker(n_motors)

    def estimate(self, e: Estimate) -> None:
        n = self.n_motors
        if len(e.loe) != n:
            raise UsageError(f"Estimate.loe: expected {n} values, got {len(e.loe)}")
        if len(e.loe_std) != n:
            raise UsageError(f"Estimate.loe_std: expected {n} values, got {len(e.loe_std)}")
        reasons = self._judged.reasons(e)
        t_s = float(e.t_s)
        if self._estimates == 0:
            self._t_start_s = e.t_s
        t_end_s = self._t_end_s  # None only before the first estimate (self._estimates == 0)
        dt = t_s - float(t_end_s) if self._estimates and t_end_s is not None else 0.0
        self._estimates += 1
        self._t_end_s = e.t_s
        self._loe_final = [None if r else float(v) for r, v in zip(reasons, e.loe, strict=True)]
        for i, r in enumerate(reasons):
            if not r:
                self._loe_last_judged[i] = float(e.loe[i])
        if e.gate != "airborne":
            return
        counted = 0.0 < dt <= MAX_STEP_S  # NaN fails both
        if counted:
            self._airborne_s += dt
            if not any(reasons):
                self._all_judged_s += dt
        loe_max = self._loe_max
        for i, r in enumerate(reasons):
            if r:
                if counted:
                    self._add_reason(i, r, dt)
                continue
            v = float(e.loe[i])
            if counted:
                self._judged_s[i] += dt
            self._samples[i].add(v, float(e.loe_std[i]))
            since = self._since_alert[i]
            if since is not None:
                since.add(v, float(e.loe_std[i]))
            v_max = loe_max[i]
            if v_max is None or v > v_max:
                loe_max[i] = v

    def _add_reason(self, i: int, reason: str, dt: float) -> None:
        table = self._not_judged_s[i]
        reason = reason[:MAX_REASON_CHARS]
        if reason not in table and len(table) >= MAX_REASONS:
            reason = "other"
        table[reason] = table.get(reason, 0.0) + dt

    def alert(self, a: Alert) -> None:
        if a.level not in LEVELS:
            raise UsageError(f"Alert.level: expected one of {LEVELS}, got {a.level!r}")
        if type(a.motor) is not int or not 1 <= a.motor <= self.n_motors:
            raise UsageError(f"Alert.motor: expected an integer in 1..{self.n_motors}, got {a.motor!r}")
        i = a.motor - 1
        if a.level in ("warning", "critical") and self._first_warning_s[i] is None:
            self._first_warning_s[i] = a.t_s
            self._since_alert[i] = _Samples()
        if a.level == "critical" and self._first_critical_s[i] is None:
            self._first_critical_s[i] = a.t_s
        if len(self._alerts) < MAX_ALERTS:
            self._alerts.append({"t_s": _r4(a.t_s), "motor": a.motor, "level": a.level, "loe": _r4(a.loe),
                                 "text": a.text})
        else:
            if self._alerts_dropped == 0:
                log.warning("summary: more than %d alerts; keeping the first %d in the list",
                            MAX_ALERTS, MAX_ALERTS)
            self._alerts_dropped += 1

    def _motor_verdict(self, i: int) -> str:
        """The per-motor rule of :mod:`mavhealth.sinks.summary.verdict`."""
        if self._first_critical_s[i] is not None:
            return "critical"
        if self._first_warning_s[i] is not None:
            return "warning"
        return "healthy" if self._judged_s[i] >= MIN_JUDGED_S else "not judged"

    def result(self, stats: InputStats, sample_limit: int | None = None) -> dict:
        """The summary dict (a new one each call; the builder can go on). ``sample_limit``: each motor's
        ``loe_flight`` and its interval over at most about that many of its samples, evenly spaced in
        time (a checkpoint during a long flight: the cost of the medians stays bounded; None: all)."""
        final = self._loe_final
        motors = []
        for i in range(self.n_motors):
            since = self._since_alert[i]
            from_alert = since is not None and len(since.loe) > 0
            samples = since if from_alert and since is not None else self._samples[i]
            loe_flight, ci = samples.flight(sample_limit)
            reasons = sorted(self._not_judged_s[i].items(), key=lambda kv: -kv[1])
            motors.append({
                "motor": i + 1,
                "verdict": self._motor_verdict(i),
                "loe_flight": _r4(loe_flight),
                "loe_flight_ci": None if ci is None else [_r4(ci[0]), _r4(ci[1])],
                "loe_flight_from": "first alert" if from_alert else "flight",
                "judged_s": _r4(self._judged_s[i]),
                "not_judged": {r: _r4(s) for r, s in reasons},
                "loe_final": _r4(final[i]) if final is not None else None,
                "loe_last_judged": _r4(self._loe_last_judged[i]),
                "loe_max": _r4(self._loe_max[i]),
                "first_warning_s": _r4(self._first_warning_s[i]),
                "first_critical_s": _r4(self._first_critical_s[i]),
            })
        stopped = getattr(stats, "stopped", None)
        verdict, why = vehicle_verdict(motors, stopped)
        return {
            "source": self.source,
            "vehicle": self.vehicle,
            "filter": self.filter_name,
            "t_start_s": _r4(self._t_start_s),
            "t_end_s": _r4(self._t_end_s),
            "estimates": self._estimates,
            "verdict": verdict,
            "verdict_reason": why,
            "airborne_s": _r4(self._airborne_s),
            "judged_s": _r4(self._all_judged_s),
            "motors": motors,
            "alerts": [dict(a) for a in self._alerts],
            "input": input_dict(stats),
        }


def input_dict(stats: InputStats) -> dict:
    """The summary's ``input``: counts, and why reading stopped early (``stopped``, null if it did not)."""
    stopped = getattr(stats, "stopped", None)
    return {"messages": int(stats.messages), "bad": int(stats.bad), "gaps": int(stats.gaps),
            "stopped": None if stopped is None else str(stopped)}


def empty_result(source: str, filter_name: str, stats: InputStats) -> dict:
    """The summary of a run in which no vehicle was identified (no motors, nothing judged)."""
    verdict, why = vehicle_verdict([], getattr(stats, "stopped", None))
    return {"source": source, "vehicle": "", "filter": filter_name, "t_start_s": None, "t_end_s": None,
            "estimates": 0, "verdict": verdict, "verdict_reason": why, "airborne_s": 0.0, "judged_s": 0.0,
            "motors": [], "alerts": [], "input": input_dict(stats)}
