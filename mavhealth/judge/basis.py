"""The basis health is judged on: *fast*, the filter's LOE and σ each step (a vehicle mavhealth knows),
or *steady*, the median raw LOE over the last 10 s of flight (a vehicle built from its log, or measured
against a baseline flight), relative to the baseline and the strongest motor (:mod:`mavhealth.steady`).
"""

from __future__ import annotations

import numpy as np

from ..errors import MismatchError
from ..identity import check_baseline
from ..steady import AIRFRAME_SIGMA, SteadyWindow, relative_loe, steady_judgement
from ..vehicle import VehicleProfile


class HealthBasis:
    """Chosen once the vehicle's profile is known (``identity``: the vehicle's
    :class:`~mavhealth.identity.VehicleIdentity`, for checking a baseline against it)."""

    def __init__(self, cfg, profile: VehicleProfile, notes: list[str], identity):
        self.cfg = cfg
        self.profile = profile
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

    def relative(self, loe: np.ndarray) -> np.ndarray:
        """The LOE to report (:func:`mavhealth.steady.relative_loe`): against the baseline if there is
        one; relative to the strongest motor where the profile is only approximate (built from a log)
        or a baseline is used."""
        base = self.cfg.baseline
        rel = self.cfg.relative_to_strongest
        if rel is None:
            rel = base is not None or (self.profile.source == "log" and not self.identified)
        return relative_loe(loe, None if base is None else base.loe, rel)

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
        judged, judged_std, self.hold_until = steady_judgement(
            t_s, None if med is None else loe, self.sigma, fast_loe, fast_std, at_top, self.hold_until,
            h.critical, h.sigma_k, self.cfg.steady_window_s)
        return loe, std, med is not None, judged, judged_std

    def held(self, t_s: float, judged: np.ndarray) -> np.ndarray:
        """Motors whose level the steady basis holds after a confirmed critical (judged: critical)."""
        if self.basis != "steady":
            return np.zeros(len(judged), dtype=bool)
        return (t_s < self.hold_until) & ~np.isfinite(judged)

    def restart(self) -> None:
        self.steady.reset()

    def landed(self) -> None:
        self.steady.reset()
        self.steady_raw = None
