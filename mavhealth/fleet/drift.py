"""Drift: a motor that loses a little more effectiveness from one flight to the next.

A flight's own health is relative to itself: the identified model of a flight is calibrated on its first
seconds, and the steady basis compares the motors of one flight with each other. A motor that wears a
little each flight is therefore healthy in every flight. What does change is the flight's *balance*
(:mod:`mavhealth.estimate.balance`: how hard each motor is driven to hold the vehicle level), which
the history keeps per motor (``motor_results.balance_eff``). So each vehicle is compared with itself:

- **baseline**: its first :attr:`DriftSettings.baseline_flights` flights (in time order, the view
  ``vehicle_flights``) judged healthy with a balance (or *not judged* only because its balance read a
  motor as weak as a warning, ``unclear_only`` in its summary: learning that pattern is what the
  baseline is for): the mean of their balances. A centre of gravity
  off the middle or a spread between motors is in the baseline, and so no longer a loss.
- **drift** of a motor in a flight: its effectiveness against the baseline's, relative to the motor that
  kept most of its own, ``1 − rᵢ / max(r)`` with ``r = eff / eff_baseline`` (a loss shared by every
  motor cannot be told from a heavier payload, as everywhere in mavhealth), with its standard error
  from the flight's and the baseline's.
- **flag** (evaluated at every flight, in order): *rising* — over the last :attr:`DriftSettings.window`
  flights with a drift (at least 3) the least-squares trend climbs (slope above zero by 2 standard
  errors), its value at the flight is at least :attr:`DriftSettings.flag_loe`, and the last two
  flights' own drifts are at least ``flag_loe`` by 2 standard errors (one noisy flight, or one flight
  with a fault in it, is not a trend); or *persistent* — the last three flights' drifts all are (a
  loss that came at once and stayed: a damaged propeller flown on). A drift's standard error holds
  the flight's own (its samples'), the baseline's, and how much the baseline's healthy flights
  differed from each other beyond their own errors (battery, wind, mission: pooled over the motors).
  A flag holds until a flight's drift is back under half of ``flag_loe`` (the motor was repaired or
  replaced); ``flagged_at`` is the flight at which the current flag was first raised.

Everything is computed from the history when asked (no table of its own): a flight replayed with
``--force``, or an older flight added later, changes the answer as it should.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import datetime

import numpy as np

from ..errors import UsageError


@dataclass(frozen=True)
class DriftSettings:
    baseline_flights: int = 3
    window: int = 5
    flag_loe: float = 0.1

    def __post_init__(self) -> None:
        if type(self.baseline_flights) is not int or self.baseline_flights < 1:
            raise UsageError(f"baseline flights: expected a whole number >= 1, got {self.baseline_flights!r}")
        if type(self.window) is not int or self.window < 3:
            raise UsageError(f"drift window: expected a whole number of flights >= 3, got {self.window!r}")
        if not (isinstance(self.flag_loe, float | int) and 0.0 < self.flag_loe < 1.0):
            raise UsageError(f"flag LOE: expected a number between 0 and 1, got {self.flag_loe!r}")


@dataclass(frozen=True)
class FlightPoint:
    """One motor in one flight."""

    flight_no: int
    log_sha256: str
    when: datetime | None
    source_path: str
    verdict: str  # that motor's verdict in that flight
    loe_flight: float | None  # the flight's own LOE of that motor (its summary)
    drift_loe: float | None  # against the vehicle's baseline (None: no baseline yet, or no balance)
    drift_se: float | None
    in_baseline: bool


@dataclass(frozen=True)
class DriftFlag:
    motor: int
    flagged_at: int  # flight_no at which the current flag was first raised
    kind: str  # "rising" or "persistent"
    drift_loe: float  # the motor's drift in the vehicle's latest flight with one
    slope_per_flight: float  # the trend over the last window at the latest flight
    evidence: str  # one line for humans


@dataclass(frozen=True)
class VehicleDrift:
    vehicle_id: str
    vehicle_from: str
    flights: int
    baseline_flight_nos: tuple[int, ...]  # empty: no baseline yet
    baseline_note: str  # which flights, or why there is none yet
    series: dict[int, tuple[FlightPoint, ...]]  # motor -> its points, in flight order
    flags: tuple[DriftFlag, ...]  # worst first


_ROWS = """
    SELECT f.vehicle_id, f.vehicle_from, f.flight_no, f.log_sha256, coalesce(f.start_utc, f.log_time_utc),
           f.source_path, f.verdict, coalesce(json_extract(f.summary, '$.unclear_only')::BOOLEAN, false),
           m.motor, m.verdict, m.loe_flight, m.balance_eff, m.balance_se
    FROM vehicle_flights f LEFT JOIN motor_results m USING (log_sha256)
    ORDER BY f.vehicle_id, f.flight_no, m.motor
"""


def vehicle_drift(history, settings: DriftSettings | None = None) -> list[VehicleDrift]:
    """Every vehicle of ``history`` (a :class:`~mavhealth.fleet.history.History`) with its baseline, the
    drift of each motor in each flight and its flags (see the module doc), ordered as ``fleet status``
    lists them: the vehicles with flags first (the largest drift first), then by id."""
    settings = settings or DriftSettings()
    by_vehicle: dict[str, dict] = {}
    for (vid, vfrom, no, sha, when, path, fverdict, unclear_only, motor, mverdict, loe, eff, se) in \
            history.con.execute(_ROWS).fetchall():
        v = by_vehicle.setdefault(vid, {"from": vfrom, "flights": {}})
        fl = v["flights"].setdefault(no, {"sha": sha, "when": when, "path": path, "verdict": fverdict,
                                          "unclear_only": bool(unclear_only), "motors": {}})
        if motor is not None:
            fl["motors"][motor] = (mverdict, loe, eff, se)
    out = [_one(vid, v["from"], v["flights"], settings) for vid, v in by_vehicle.items()]
    return sorted(out, key=lambda d: (not d.flags, -max((f.drift_loe for f in d.flags), default=0.0),
                                      d.vehicle_id))


def flagged_first(statuses: list, drifts: list[VehicleDrift]) -> list[tuple]:
    """``(status, its VehicleDrift or None)`` of each of ``statuses`` (:meth:`History.status`), as
    ``fleet status`` and ``fleet report`` list vehicles: those with a drift flag first, in
    :func:`vehicle_drift`'s order (the largest drift first), then the rest in ``statuses``' own order."""
    by_id = {d.vehicle_id: d for d in drifts}
    rank = {vid: i for i, vid in enumerate(d.vehicle_id for d in drifts if d.flags)}
    rows = [(st, by_id.get(st.vehicle_id)) for st in statuses]
    return sorted(rows, key=lambda r: rank.get(r[0].vehicle_id, len(rank)))  # stable


def _balance(fl: dict) -> tuple[np.ndarray, np.ndarray] | None:
    """(eff, se) of a flight whose every motor has a balance, else None."""
    ms = fl["motors"]
    if not ms or any(ms[m][2] is None for m in ms):
        return None
    motors = sorted(ms)
    eff = np.array([ms[m][2] for m in motors], dtype=float)
    se = np.array([ms[m][3] if ms[m][3] is not None else np.nan for m in motors], dtype=float)
    return eff, se


def _one(vid: str, vfrom: str, flights: dict, st: DriftSettings) -> VehicleDrift:
    nos = sorted(flights)
    motors = sorted({m for no in nos for m in flights[no]["motors"]})
    # each flight's (eff, se), None where not every motor of the vehicle has a balance
    bal = {no: b if (b := _balance(flights[no])) is not None and len(b[0]) == len(motors) else None
           for no in nos}
    base_nos = [no for no in nos if (flights[no]["verdict"] == "healthy" or flights[no].get("unclear_only"))
                and bal[no] is not None]
    base_nos = base_nos[:st.baseline_flights]
    base = None
    if len(base_nos) == st.baseline_flights:
        effs = np.array([bal[no][0] for no in base_nos])
        ses = np.array([bal[no][1] for no in base_nos])
        base_eff = effs.mean(axis=0)
        k = len(base_nos)
        spread = effs.std(axis=0, ddof=1) if k > 1 else np.zeros(len(motors))
        within = np.sqrt(np.nanmean(ses ** 2, axis=0)) if np.isfinite(ses).any() else np.zeros(len(motors))
        base_se = np.sqrt(np.maximum(spread, within) ** 2 / k)
        # how much a healthy flight's balance differs from the next (battery, wind, payload, mission),
        # beyond what each flight's own samples say: pooled over the motors (k - 1 flights each)
        between = float(np.sqrt(np.mean(np.maximum(spread ** 2 - within ** 2, 0.0) / base_eff ** 2))) \
            if k > 1 else 0.0
        base = (base_eff, np.nan_to_num(base_se), between)
        note = (f"flights {', '.join(map(str, base_nos))}: the first {k} judged healthy (or unclear "
                f"only on the balance) with a balance; "
                f"a healthy flight's balance differs from the next by {between:.3f} (pooled SD)")
    else:
        have = len(base_nos)
        note = (f"no baseline yet: {have} of the {st.baseline_flights} flights judged healthy (or unclear "
                "only on the balance) with a balance "
                "it needs" + ("" if have else " (a flight too slow or too short to balance, or not "
                                             "healthy, is not one)"))
    series: dict[int, list[FlightPoint]] = {m: [] for m in motors}
    for no in nos:
        fl, b = flights[no], bal[no]
        drift = se = None
        if base is not None and b is not None:
            r = b[0] / base[0]
            top = int(np.argmax(r))
            drift = 1.0 - r / r[top]
            rel = np.sqrt(np.nan_to_num(b[1] / b[0]) ** 2 + (base[1] / base[0]) ** 2 + base[2] ** 2)
            se = np.sqrt(rel ** 2 + rel[top] ** 2)  # the ratio to the strongest: both errors
        for i, m in enumerate(motors):
            mverdict, loe = fl["motors"].get(m, ("not judged", None, None, None))[:2]
            series[m].append(FlightPoint(
                no, fl["sha"], fl["when"], fl["path"], mverdict, loe,
                None if drift is None else round(float(drift[i]), 4),
                None if se is None else round(float(se[i]), 4), no in base_nos and base is not None))
    flags = [f for m in motors if (f := _flag(m, series[m], st)) is not None]
    flags.sort(key=lambda f: -f.drift_loe)
    return VehicleDrift(vid, vfrom, len(nos), tuple(base_nos) if base is not None else (), note,
                        {m: tuple(p) for m, p in series.items()}, tuple(flags))


def _trend(points: list[FlightPoint]) -> tuple[float, float, float]:
    """(slope per flight, its standard error, the fitted value at the last point) of a least-squares line."""
    x = np.array([p.flight_no for p in points], dtype=float)
    y = np.array([p.drift_loe for p in points], dtype=float)
    xm = x - x.mean()
    sxx = float((xm ** 2).sum())
    slope = float((xm * (y - y.mean())).sum() / sxx) if sxx > 0 else 0.0
    fit_last = float(y.mean() + slope * xm[-1])
    resid = y - (y.mean() + slope * xm)
    dof = len(x) - 2
    s2 = float((resid ** 2).sum() / dof) if dof > 0 else math.inf
    se_noise = [p.drift_se for p in points if p.drift_se is not None]
    s2 = max(s2, float(np.mean(np.square(se_noise))) if se_noise else 0.0)  # never surer than each point is
    return slope, math.sqrt(s2 / sxx) if sxx > 0 else math.inf, fit_last


def _clear(p: FlightPoint, flag_loe: float) -> bool:
    """The point's drift is at least ``flag_loe`` by 2 standard errors."""
    return p.drift_loe - 2.0 * (p.drift_se or 0.0) >= flag_loe


def _flag(motor: int, points: list[FlightPoint], st: DriftSettings) -> DriftFlag | None:
    with_drift = [p for p in points if p.drift_loe is not None]
    flagged_at, kind = None, ""
    for j in range(len(with_drift)):
        last = with_drift[max(0, j + 1 - st.window): j + 1]
        now = with_drift[j]
        if flagged_at is not None and now.drift_loe < st.flag_loe / 2:
            flagged_at = None  # repaired
        if flagged_at is not None or len(last) < 3:
            continue
        slope, slope_se, fit = _trend(last)
        rising = (slope - 2.0 * slope_se > 0 and fit >= st.flag_loe
                  and all(_clear(p, st.flag_loe) for p in last[-2:]))
        persistent = all(_clear(p, st.flag_loe) for p in last[-3:])
        if rising or persistent:
            flagged_at, kind = now.flight_no, "rising" if rising else "persistent"
    if flagged_at is None:
        return None
    last = with_drift[-st.window:]
    slope, _, _ = _trend(last) if len(last) >= 3 else (0.0, 0.0, 0.0)
    now = with_drift[-1]
    values = " ".join(f"{p.drift_loe:.2f}" for p in last)
    evidence = (f"motor {motor}: drift {now.drift_loe:.2f} ± {2 * (now.drift_se or 0.0):.2f} against the "
                f"baseline at flight {now.flight_no}; {kind} since flight {flagged_at}; last {len(last)} "
                f"flights {values} ({slope:+.3f} per flight)")
    return DriftFlag(motor, flagged_at, kind, now.drift_loe, round(slope, 4), evidence)
