"""The basis health is judged on: *fast*, the filter's LOE and σ each step (a vehicle mavhealth knows),
or *steady*, the median raw LOE over the last 10 s of flight (a vehicle built from its log, or measured
against a baseline flight), relative to the baseline and the strongest motor (:mod:`mavhealth.steady`).
On the steady basis the steady LOE raises a warning at most (a critical needs the output at its top),
and on a quad without a baseline only where the balance of the same window agrees the motor is weak.
"""

from __future__ import annotations

import numpy as np

from ..errors import MismatchError
from ..identity import check_baseline
from ..steady import AIRFRAME_SIGMA, SteadyWindow, relative_loe, relative_loe_list, steady_judgement
from ..vehicle import VehicleProfile


class HealthBasis:
    """Chosen once the vehicle's profile is known (``identity``: the vehicle's
    :class:`~mavhealth.identity.VehicleIdentity`, for checking a baseline against it)."""

    def __init__(self, cfg, profile: VehicleProfile, notes: list[str], identity, balance=None):
        self.cfg = cfg
        self.profile = profile
        self.balance = balance  # the flight's BalanceTracker (None: no model-free witness)
        n = profile.n_motors
        self.rise_to: np.ndarray | None = None  # the highest level each motor may rise to this step
        self.vetoed = np.zeros(n, dtype=bool)  # not judged this step: the balance disagrees
        self._none: list[bool] = [False] * n  # no motor (handed out every step: not to be changed)
        self.steady = SteadyWindow(cfg.steady_window_s)
        self.steady_raw: np.ndarray | None = None  # the steady window's median raw LOE (None: not yet)
        basis = cfg.health_basis
        if basis == "auto":
            basis = "steady" if cfg.baseline is not None or profile.source == "log" else "fast"
        self.basis = basis
        self.identified = False  # the model was identified from this flight: the fast basis applies
        if basis == "steady":
            self._steady_setup(notes, identity)

    def use_identified(self) -> None:
        """The filter now runs on a model identified from this flight: its LOE is relative to that
        motor's own thrust during the calibration, and judged each step (the fast basis)."""
        self.identified = True
        self.basis = "fast"
        self.steady.reset()
        self.steady_raw = None

    def _steady_setup(self, notes: list[str], identity) -> None:
        cfg, b, n = self.cfg, self.cfg.baseline, self.profile.n_motors
        if b is not None:
            notes.extend(check_baseline(b, identity(), cfg.steady_window_s))
        if b is not None and len(b.loe) != n:
            raise MismatchError(f"the baseline {b.source} has {len(b.loe)} motors, this vehicle "
                             f"{n}: a baseline must be a flight of the same vehicle")
        if b is not None and abs(b.window_s - cfg.steady_window_s) > 1e-9:
            raise MismatchError(f"the baseline {b.source} was measured with a {b.window_s:g} s steady "
                             f"window, this run uses {cfg.steady_window_s:g} s")
        if b is not None and b.vehicle and b.vehicle != self.profile.name:
            raise MismatchError(f"the baseline {b.source} was modelled as {b.vehicle!r}, this flight as "
                             f"{self.profile.name!r}: a baseline must be a flight of the same vehicle")
        self.hold_until = np.full(n, -np.inf)
        self.sigma = np.full(n, AIRFRAME_SIGMA) if b is None else np.asarray(b.sigma, dtype=float)
        ref = f"relative to the baseline {b.source}" if b is not None else \
            f"uncalibrated airframe, σ {AIRFRAME_SIGMA:g}; a --baseline flight narrows it"
        notes.append(f"health from the steady-state LOE (median over {cfg.steady_window_s:g} s of "
                     f"flight; {ref}): the vehicle model is approximate, so per-step LOE "
                     "swings are not alerted on; a critical needs the output at its maximum too")

    def drop_identified(self) -> None:
        """The identified model stopped fitting: back to the steady basis on the vehicle's profile."""
        self.identified = False
        self.basis = "steady"
        self.steady.reset()
        self.steady_raw = None

    def _to_strongest(self) -> bool:
        """The LOE is reported relative to the strongest motor: where the profile is only approximate
        (built from a log) or a baseline is used, unless the configuration says."""
        rel = self.cfg.relative_to_strongest
        if rel is None:
            rel = self.cfg.baseline is not None or (self.profile.source == "log" and not self.identified)
        return bool(rel)

    def relative(self, loe: np.ndarray) -> np.ndarray:
        """The LOE to report (:func:`mavhealth.steady.relative_loe`): against the baseline if there is
        one; relative to the strongest motor where :meth:`_to_strongest`."""
        base = self.cfg.baseline
        return relative_loe(loe, None if base is None else base.loe, self._to_strongest())

    def relative_list(self, loe: list[float]) -> list[float]:
        """:meth:`relative` of one step's LOE as plain floats (every step: four to eight values)."""
        base = self.cfg.baseline
        return relative_loe_list(loe, None if base is None else base.loe, self._to_strongest())

    def judge_on(self, t_s: float, loe_raw, fast_loe, fast_std, top_recently):
        """``(reported LOE, its σ, reported is steady, LOE judged on, its σ)`` at an airborne step
        (judged NaN: hold the level). ``top_recently()``: the motors at their top within the memory
        (asked only on the steady basis)."""
        if self.basis != "steady":
            return fast_loe, fast_std, False, fast_loe, fast_std
        med = self.steady.push(t_s, loe_raw)
        self.steady_raw = None if med is None else med.copy()
        if med is None:  # not yet 10 s into the flight: report the fast value, judge nothing on it
            loe, std = fast_loe, fast_std
        else:
            loe, std = self.relative(med), self.sigma
        at_top = top_recently()
        h = self.cfg.health
        judged, judged_std, self.hold_until, confirmed = steady_judgement(
            t_s, None if med is None else loe, self.sigma, fast_loe, fast_std, at_top, self.hold_until,
            h.critical, h.sigma_k, self.cfg.steady_window_s)
        self.rise_to = np.where(confirmed, 2, 1)  # the steady LOE alone warns at most
        self.vetoed = self._balance_disagrees(judged, judged_std, confirmed)
        if self.vetoed.any():
            judged, judged_std = judged.copy(), judged_std.copy()
            judged[self.vetoed] = judged_std[self.vetoed] = np.nan
        return loe, std, med is not None, judged, judged_std

    def _balance_disagrees(self, judged, judged_std, confirmed) -> np.ndarray:
        """Motors the steady LOE would warn on (LOE − k·σ ≥ warning, not confirmed at the top) that the
        balance of the same window does not see weak (its LOE below the warning level). Only on a quad
        and without a baseline: a baseline compares the vehicle with itself, the balance with the
        strongest motor of an airframe whose own pattern it does not know, so a baseline's smaller
        losses would be vetoed by the airframe's pattern."""
        none = np.zeros(len(judged), dtype=bool)
        if self.balance is None or self.cfg.baseline is not None:
            return none
        h = self.cfg.health
        with np.errstate(invalid="ignore"):
            warn = ~confirmed & np.isfinite(judged) & (judged - h.sigma_k * judged_std >= h.warning)
        if not warn.any():
            return none
        recent = self.balance.recent_loe(self.cfg.steady_window_s)
        if recent is None:
            return none  # the balance cannot speak (a motor near an end of its range, too few frames)
        return warn & (recent < h.warning)

    def held(self, t_s: float, judged) -> list[bool] | np.ndarray:
        """Motors whose level the steady basis holds after a confirmed critical (judged: critical)."""
        if self.basis != "steady":
            return self._none if len(judged) == len(self._none) else [False] * len(judged)
        return (t_s < self.hold_until) & ~np.isfinite(judged) & ~self.vetoed

    def step_rules(self) -> tuple[np.ndarray | None, list[bool] | np.ndarray]:
        """``(rise_to, vetoed)`` of the last :meth:`judge_on`: the highest level each motor may rise to
        (None: any) and the motors not judged because the balance disagrees."""
        if self.basis != "steady":
            return None, self._none
        return self.rise_to, self.vetoed

    def restart(self) -> None:
        self.steady.reset()

    def landed(self) -> None:
        self.steady.reset()
        self.steady_raw = None
