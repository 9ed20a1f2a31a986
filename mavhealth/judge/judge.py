"""The one owner of the health levels and of the LOE that is reported: each airborne step's estimate
goes in, the reported LOE and σ (NaN with a reason where a motor is not judged) and the alerts come
out; each airborne output frame goes through the output checks.

On the ground the reported LOE is frozen, not reset; since a touchdown is only seen after it happened,
the frozen value is the one from ``rollback_s`` before the gate closed.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Final

from ..events import (
    NOT_JUDGED_BALANCE,
    NOT_JUDGED_FLOOR,
    NOT_JUDGED_LOST,
    NOT_JUDGED_LOST_SHARE,
    NOT_JUDGED_SETTLING,
    NOT_JUDGED_WINDOW,
    Alert,
    Estimate,
)
from ..health import HealthTracker
from ..plain import read_floats, read_list
from ..vehicle import VehicleProfile
from .basis import HealthBasis
from .outputs import OutputChecks
from .policy import LostQuad, TopMemory, explained_low, observable

_NAN: Final = math.nan


class HealthJudge:
    """Made when the vehicle's profile is known. ``loe`` / ``loe_std``: what is reported now;
    ``fast_loe``: the filter's LOE relative to the reference (None before the first airborne step)."""

    def __init__(self, cfg, profile: VehicleProfile, notes: list[str], identity, balance=None):
        n = profile.n_motors
        self.cfg = cfg
        self.n = n
        # what every step reads of the (frozen) configuration, read once
        self._sigma_k: float = cfg.health.sigma_k
        self._warning: float = cfg.health.warning
        self._critical_loe: float = cfg.health.critical
        self._rollback_s: float = cfg.rollback_s
        self.tracker = HealthTracker(n, cfg.health)
        self.basis = HealthBasis(cfg, profile, notes, identity, balance)
        self.outputs = OutputChecks(n)
        self.top = TopMemory()
        self.lost = LostQuad(n, notes)
        # what is reported (plain floats: the Estimate's own tuples)
        self.loe: tuple[float, ...] = (0.0,) * n
        self.loe_std: tuple[float, ...] = (0.0,) * n
        self.fast_loe: list[float] | None = None
        self.fast_std: list[float] | None = None
        self.loe_is_steady = False  # the reported LOE is the steady window's (else the filter's)
        self._history: deque = deque()

    def levels(self) -> list[str]:
        return self.tracker.levels()

    def _critical(self) -> list[bool]:
        return [m.level == 2 for m in self.tracker.motors]

    def top_recently(self, t_s: float) -> list[bool]:
        return self.top.recently(t_s, self.n, self.outputs.top_flags())

    def airborne(self, t_s: float, loe_raw: list[float], fast_std: list[float], settled: bool
                 ) -> tuple[list[Alert], tuple[str, ...]]:
        """One airborne step: ``(alerts, reasons not judged)``; the filter's raw LOE and its σ as plain
        floats (four to eight values, every step: numpy's per-call cost was most of the work)."""
        self.fast_loe = self.basis.relative_list(loe_raw)
        self.fast_std = fast_std
        # what the basis would report is replaced by what the levels judge (_report)
        basis = self.basis
        top_recently = (lambda: self.top_recently(t_s)) if basis.basis == "steady" else None
        _, _, self.loe_is_steady, judged, judged_std = basis.judge_on(
            t_s, loe_raw, self.fast_loe, self.fast_std, top_recently)
        held = basis.held(t_s, judged)
        judged = self.lost.judged(t_s, observable(judged, self.outputs.bottom_flags()), self._critical(),
                                  judged_std, self._sigma_k, self._critical_loe)
        rise_to, vetoed = self.basis.step_rules()
        not_judged = self._report(t_s, judged, judged_std, held, settled, vetoed)
        self._history.append((t_s, self.loe, self.loe_std, self.fast_loe, self.loe_is_steady))
        while self._history and self._history[0][0] < t_s - self._rollback_s:
            self._history.popleft()
        alerts = []
        if settled:
            alerts = [a for a in self.tracker.update(t_s, judged, judged_std, rise_to)
                      if a.level == "critical" or not self.outputs.active(a.motor)]
        return alerts, not_judged

    def _report(self, t_s: float, judged, judged_std, held, settled: bool, vetoed) -> tuple[str, ...]:
        """Sets the reported LOE and σ to what the health levels judge — the fast estimate of a motor
        held critical — and NaN with a reason for every motor not judged at this step (a 0.00 there
        would read as healthy). Returns the reasons ("" where judged; empty when all are).
        (Plain floats, typed: on four to eight motors numpy's per-call cost was most of the work.)"""
        n: int = self.n
        low: list[bool] = self.outputs.bottom_flags()
        held_l: list[bool] = read_list(held)  # read only: lists as they are
        vetoed_l: list[bool] = read_list(vetoed)
        judged_l: list[float] = read_floats(judged)
        std_l: list[float] = read_floats(judged_std)
        fast_l = self.fast_loe
        fast_std_l = self.fast_std
        assert fast_l is not None and fast_std_l is not None  # airborne() set them before asking this
        lost, steady = self.lost.motor, self.basis.basis == "steady"
        reasons: list[str] = []
        loe: list[float] = []
        std: list[float] = []
        nan: float = _NAN
        any_reason = False
        i: int
        for i in range(n):
            r = ""
            g, sd = nan, nan
            if lost is not None and i != lost:
                r = NOT_JUDGED_LOST if n == 4 else NOT_JUDGED_LOST_SHARE
            elif low[i]:
                r = NOT_JUDGED_FLOOR
            elif not settled:
                r = NOT_JUDGED_SETTLING
            elif vetoed_l[i]:
                r = NOT_JUDGED_BALANCE
            elif not held_l[i] and not math.isfinite(judged_l[i]):
                r = NOT_JUDGED_WINDOW if steady else NOT_JUDGED_SETTLING
            elif held_l[i]:
                g, sd = fast_l[i], fast_std_l[i]
            else:
                g, sd = judged_l[i], std_l[i]
            reasons.append(r)
            loe.append(g)
            std.append(sd)
            if r:
                any_reason = True
        self.loe = tuple(loe)
        self.loe_std = tuple(std)
        return tuple(reasons) if any_reason else ()

    def estimate(self, t_s: float, gate: str, state: tuple, filt, degraded: bool,
                 not_judged: tuple[str, ...]) -> Estimate:
        """The step's :class:`Estimate`: what is reported, and the filter's own per-step LOE."""
        step_loe = self.loe if self.fast_loe is None else tuple(self.fast_loe)
        return Estimate(t_s, self.loe, self.loe_std,
                        float(filt.adapt) if filt is not None else 1.0, gate, state,
                        float(filt.nis) if filt is not None else 0.0, degraded,
                        "steady" if self.loe_is_steady else "fast", step_loe, not_judged)

    def landed(self) -> None:
        """The gate closed: the reported LOE rolls back ``rollback_s`` (the last of it may have touched
        the ground), and the flight's rules start again at the next take-off."""
        if self._history:
            _, self.loe, self.loe_std, self.fast_loe, self.loe_is_steady = self._history[0]
            self._history.clear()
        self.basis.landed()
        self.lost.reset()
        self.top.reset()

    def output_frame(self, t_s: float, pwm: list[float], frac: list[float], floor_us: float, settled: bool,
                     last_step_s: float | None) -> list[Alert]:
        """An airborne output frame (its motors' PWM and thrust fractions, plain floats) through the
        anomaly checks (``settled``: the filter's segment is older than ``settle_s``; ``last_step_s``:
        the time of the last filter step)."""
        self.outputs.take(frac, floor_us)
        if not settled:
            return []
        anomalies = self.outputs.anomalies
        assert anomalies is not None  # take() made it
        return anomalies.update(t_s, pwm, frac, self.explained_low(last_step_s))

    def explained_low(self, last_step_s: float | None) -> list[bool] | None:
        if self.fast_loe is None or self.outputs.frac is None:
            return None
        floor = self.outputs.bottom_flags()
        top = self.top_recently(last_step_s) if last_step_s is not None else [False] * self.n
        return explained_low(self.fast_loe, self._critical(), floor, top, self._warning, self._critical_loe)
