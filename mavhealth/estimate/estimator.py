"""The filter's life cycle over a flight: made when the vehicle first gets airborne, (re)started from
the measurement at each airborne segment, stepped with the motor commands through the motor lag,
restarted when it diverges; and how far its own σ can be trusted (the NIS consistency)."""

from __future__ import annotations

import logging
import math
from typing import Final, cast

import numpy as np

from ..errors import FilterDivergence
from ..filters import FilterConfig, make_filter
from ..filters.base import PAPER_Q_X, RunningFilter
from ..model import MAVLINK12, ModelParams
from ..thrust import MotorLag
from ..vehicle import VehicleProfile
from .running import WindowMedian

log = logging.getLogger(__name__)
NIS_WINDOW_S: Final = 5.0


def _y0(y, mask, y0):
    return np.where(mask, y, 0.0) if y0 is None else y0


class Estimator:
    """``step(t_s, dt_s, y, mask, frac, y0)`` while airborne; ``stop()`` when the gate closes (the next
    airborne step starts a new segment); ``restart()`` after a gap in the input. ``segment_start_s`` is
    when the current segment started (health waits ``settle_s`` after it)."""

    def __init__(self, filter_name: str, q_loe: float):
        self.filter_name = filter_name
        self.q_loe = q_loe
        self.filter: RunningFilter | None = None
        self.restarts = 0  # input gaps and reboots
        self.divergences = 0
        self.segment_start_s = -math.inf
        self._need_reset = True
        self._lag: MotorLag | None = None
        self._nis = WindowMedian(NIS_WINDOW_S)  # NIS per output of the last NIS_WINDOW_S
        self.segments = 0  # filter (re)starts: the segment a step belongs to
        self.model: VehicleProfile | None = None  # identified from the flight: used instead of the profile
        self._q_rates: tuple[float, ...] | None = None
        self._swap = False  # the next step makes a new filter on ``model``
        self._need_gap = True  # the next start is after a gap (the state is not carried over)

    def use(self, profile: VehicleProfile, q_rates_per_s) -> None:
        """Run on an identified model from the next step on: the filter restarts from the measurement
        with the identified noise (``q_rates_per_s``: the rates' process noise, (rad/s)² per s)."""
        self.model = profile
        self._q_rates = tuple(float(q) for q in q_rates_per_s)
        self._swap = True
        self._nis.clear()

    def restart(self) -> None:
        """The input restarted (a gap, a reboot): the next step starts a new segment."""
        self.restarts += 1
        self._need_reset = True
        self._need_gap = True

    def stop(self) -> None:
        self._need_reset = True
        self._need_gap = True

    def step(self, profile: VehicleProfile, t_s: float, dt_s: float, y, mask, frac, y0=None,
             measured: int | None = None) -> bool:
        """One airborne step; returns True when the filter diverged and was restarted (degraded).
        ``y0``: ``y`` with 0 where not measured (None: made here when a start needs it); ``measured``:
        how many outputs ``mask`` measures (None: counted)."""
        if self._swap:  # the new model takes over the state where the old filter had it: no transient
            old: RunningFilter | None
            old, self.filter, self._swap = self.filter, None, False
            if old is not None and not self._need_gap:
                self._start(profile, t_s, frac, _y0(y, mask, y0),
                            carry=(np.array(old.x), np.diag(old.P_x).copy()))
                return False
        if self.filter is None or self._need_reset:
            self._start(profile, t_s, frac, _y0(y, mask, y0))
            return False
        lag = self._lag
        assert lag is not None  # made with the filter (_start)
        u = lag.advance(frac, dt_s)
        full = mask.all() if measured is None else measured == len(mask)
        try:
            self.filter.step(u, dt_s, y, None if full else mask)
        except FilterDivergence as exc:
            log.warning("t=%.2f s: %s; restarting the filter", t_s, exc)
            self.divergences += 1
            self.filter = None
            self._start(profile, t_s, frac, _y0(y, mask, y0))
            return True
        return False

    def drop_model(self) -> None:
        """Back to the vehicle's profile (the identified model stopped fitting) from the next step on."""
        self.model, self._q_rates = None, None
        self._swap = True
        self._nis.clear()

    def median_nis(self, t_s: float, converge_s: float = 1.5, min_s: float = 1.5) -> float | None:
        """The median NIS per output over the last NIS_WINDOW_S, leaving out the first ``converge_s``
        after the filter (re)started (it converges from the measurement); None until ``min_s`` of it."""
        since = self.segment_start_s + converge_s
        if t_s - since < min_s - 1e-9:
            return None
        vals = self._nis.values_since(since)
        return float(np.median(vals)) if vals else None

    def consistency(self, t_s: float, n_measured: int) -> float:
        """√(median NIS / outputs) over the last 5 s, at least 1: how much the filter's own σ understates
        its error when the model does not fit (a real vehicle at 10 Hz gives NIS of hundreds). The
        health test uses σ times this, so an inconsistent filter cannot alert on confident-looking
        noise."""
        filt = self.filter
        assert filt is not None  # asked after a step, which leaves a filter
        self._nis.push(t_s, filt.nis / max(n_measured, 1))
        return max(1.0, self._nis.median() ** 0.5)

    def _start(self, profile: VehicleProfile, t_s: float, frac, y0, carry=None) -> None:
        """A filter from the measurement ``y0``, or (``carry``: (x, diag P_x)) from another filter's state."""
        x0 = MAVLINK12.state_from(y0) if carry is None else carry[0]
        profile = self.model or profile
        self._lag = MotorLag(profile.motor_tau_s, frac)
        self._need_gap = False
        self.segments += 1
        if self.filter is None:
            model = ModelParams.from_profile(profile)
            # a profile built from a log, or identified from a flight, is approximate: let the LOE go
            # below 0 (a motor stronger than the model) instead of forcing the imbalance onto the others
            lower = -0.5 if profile.source in ("log", "identified") else 0.0
            q_x: tuple[float, ...] = PAPER_Q_X
            if self._q_rates is not None:  # per dt_ref_s of the filter
                ref = FilterConfig().dt_ref_s
                q_x = PAPER_Q_X[:9] + tuple(max(q * ref, PAPER_Q_X[9]) for q in self._q_rates)
            p0_x = (1.0,) * 12 if carry is None else tuple(float(v) for v in np.clip(carry[1], 1e-9, 1.0))
            cfg = FilterConfig(q_x=q_x, r=profile.sensor_noise.r_diag(), q_loe=self.q_loe, loe_lower=lower,
                               p0_x=p0_x)
            self.filter = cast(RunningFilter, make_filter(self.filter_name, model, MAVLINK12, cfg, x0))
        else:
            self.filter.reset_state(x0)
        self._need_reset = False
        self.segment_start_s = t_s
