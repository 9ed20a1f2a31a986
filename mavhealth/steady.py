"""Steady-state health for a vehicle that is modelled only approximately.

On a simulator or a calibrated vehicle the filter's step-by-step LOE and its σ are trustworthy and the
health levels follow them (the *fast* basis). On a real vehicle whose profile was built from its log
(mass, inertia and arm assumed), logged at ~10 Hz, they are not: the model leaves innovations hundreds
of times larger than its noise, and the LOE wanders by ±0.3 on healthy flights. What a real log does
tell reliably is the per-motor balance the controller holds over many seconds — a weak motor is driven
harder than the others for as long as it is weak. So on the *steady* basis:

- the LOE is the median of the filter's raw LOE over the last ``window_s`` (10 s) of continuous flight,
  made relative to the baseline and to the strongest motor (:func:`relative_loe`);
- its σ is not the filter's: with a baseline flight it is how far that healthy flight's own 10 s
  estimates strayed from zero (RMS, per motor, at least ``MIN_SIGMA``); without one it is
  ``AIRFRAME_SIGMA`` = 0.1, the spread of a healthy but uncalibrated airframe (motors' steady thrust
  differ by up to ±0.1 from centre of gravity, motor and propeller spread), so a warning then needs
  LOE ≥ 0.2 + 2 × 0.1;
- the fast estimate still raises a critical when it is confirmed by the outputs: LOE − 2σ above the
  critical level while that motor's output is at the top of its range (the controller asking all it
  has of a motor that does not deliver). A dead motor is named in a fraction of a second that way.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from .errors import InputError

STEADY_WINDOW_S = 10.0
AIRFRAME_SIGMA = 0.1
MIN_SIGMA = 0.02
MIN_BASELINE_S = 5.0  # of steady estimates, i.e. after the first window of each segment


def relative_loe(loe_raw, base_loe=None, to_strongest: bool = True) -> np.ndarray:
    """The LOE to report from the filter's raw LOE (last axis = motors).

    Against a healthy baseline if there is one: effectiveness ratio e = (1 − γ)/(1 − γ_base). Relative
    to the strongest motor if ``to_strongest``: e / max(e). An equal loss on every motor cannot be told
    from an error in mass, K or battery (the collective is not identifiable), so this reports the
    differential health only, under the assumption that at least one motor is healthy.
    """
    eff = 1.0 - np.asarray(loe_raw, dtype=float)
    if base_loe is not None:
        eff = eff / (1.0 - np.asarray(base_loe, dtype=float))
    if to_strongest:
        top = eff.max(axis=-1, keepdims=True)
        eff = np.where(top > 0, eff / np.where(top > 0, top, 1.0), eff)
    return np.clip(1.0 - eff, 0.0, 1.0)


def steady_judgement(t_s: float, steady_loe, steady_std, fast_loe, fast_std, at_top, hold_until,
                     critical: float, sigma_k: float, window_s: float):
    """What the health levels are judged on, per motor, on the steady basis → (loe, std, hold_until).

    The steady LOE and σ (``steady_loe`` None: the window is not full yet → NaN, which holds a level);
    but the fast LOE and σ for a motor confirmed critical — fast LOE − k·σ ≥ ``critical`` while its
    output is at the top. The steady median cannot speak about a change until its window has covered
    it, so a motor confirmed critical is held (NaN) until ``window_s`` after its last confirmation
    instead of being let fall on a median still made of the time before."""
    fast_loe = np.asarray(fast_loe, dtype=float)
    fast_std = np.asarray(fast_std, dtype=float)
    if steady_loe is None:
        loe, std = np.full_like(fast_loe, np.nan), np.full_like(fast_loe, np.nan)
    else:
        loe = np.array(steady_loe, dtype=float)
        std = np.broadcast_to(np.asarray(steady_std, dtype=float), loe.shape).copy()
    confirmed = (fast_loe - sigma_k * fast_std >= critical) & np.asarray(at_top, dtype=bool)
    loe[confirmed], std[confirmed] = fast_loe[confirmed], fast_std[confirmed]
    hold_until = np.where(confirmed, t_s + window_s, hold_until)
    hold = ~confirmed & (t_s < hold_until)
    loe[hold], std[hold] = np.nan, np.nan
    return loe, std, hold_until


class SteadyWindow:
    """Median raw LOE over the last ``window_s`` of one airborne segment; None until the segment has
    lasted that long (the first seconds after take-off are the filter converging and the pilot
    trimming, not the vehicle's steady state)."""

    def __init__(self, window_s: float = STEADY_WINDOW_S):
        self.window_s = window_s
        self._buf: deque = deque()
        self._start_s: float | None = None
        self.value: np.ndarray | None = None

    def reset(self) -> None:
        self._buf.clear()
        self._start_s = None
        self.value = None

    def push(self, t_s: float, loe_raw) -> np.ndarray | None:
        if self._start_s is None:
            self._start_s = t_s
        self._buf.append((t_s, np.array(loe_raw, dtype=float)))
        while self._buf and self._buf[0][0] < t_s - self.window_s:
            self._buf.popleft()
        if t_s - self._start_s < self.window_s - 1e-9:
            self.value = None
        else:
            self.value = np.median(np.array([v for _, v in self._buf]), axis=0)
        return self.value


@dataclass(frozen=True)
class Baseline:
    """A healthy flight of the same vehicle: its steady raw LOE per motor (the reference) and the σ of a
    steady estimate on this vehicle (the RMS of that flight's own window estimates, made relative to
    the reference — the truth there is 0 on every motor)."""

    loe: tuple[float, ...]
    sigma: tuple[float, ...]
    windows: int
    source: str = ""
    vehicle: str = ""  # the profile the baseline flight was modelled with ("" : not checked)
    window_s: float = STEADY_WINDOW_S  # the steady window it was measured with

    FORMAT = 1  # the "mavhealth_baseline" version of to_json

    def to_json(self) -> dict:
        return {"mavhealth_baseline": self.FORMAT, "source": self.source, "vehicle": self.vehicle,
                "window_s": self.window_s, "windows": self.windows, "loe": list(self.loe),
                "sigma": list(self.sigma)}

    @classmethod
    def from_json(cls, d, name: str = "") -> Baseline:
        """A baseline saved by :meth:`to_json`; anything else is refused naming the field."""
        def bad(field: str, expected: str, got) -> InputError:
            return InputError(f"baseline {name}: {field}: expected {expected}, got {got!r}"[:300])

        if not isinstance(d, dict) or d.get("mavhealth_baseline") != cls.FORMAT:
            raise bad("mavhealth_baseline", f"{cls.FORMAT} (a file written by 'mavhealth baseline')",
                      d.get("mavhealth_baseline") if isinstance(d, dict) else type(d).__name__)
        loe, sigma = d.get("loe"), d.get("sigma")
        for field, v in (("loe", loe), ("sigma", sigma)):
            if not (isinstance(v, list) and 1 <= len(v) <= 16 and all(
                    isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) for x in v)):
                raise bad(field, "a list of 1-16 finite numbers", v)
        if len(loe) != len(sigma):
            raise bad("sigma", f"{len(loe)} values, one per motor as in loe", sigma)
        if not all(-1.0 <= x < 1.0 for x in loe):
            raise bad("loe", "values in [-1, 1)", loe)
        if not all(x > 0 for x in sigma):
            raise bad("sigma", "values > 0", sigma)
        window_s, windows = d.get("window_s"), d.get("windows")
        if not (isinstance(window_s, int | float) and math.isfinite(window_s) and window_s > 0):
            raise bad("window_s", "a number of seconds > 0", window_s)
        if not (isinstance(windows, int) and windows > 0):
            raise bad("windows", "a count > 0", windows)
        for field in ("source", "vehicle"):
            if not isinstance(d.get(field, ""), str):
                raise bad(field, "a string", d.get(field))
        return cls(tuple(float(x) for x in loe), tuple(float(x) for x in sigma), windows,
                   d.get("source", "") or name, d.get("vehicle", ""), float(window_s))

    @classmethod
    def from_windows(cls, windows, source: str = "", span_s: float | None = None, spread: str = "rms",
                     window_s: float = STEADY_WINDOW_S, vehicle: str = "") -> Baseline:
        """``windows``: the steady estimates of the healthy flight, ``span_s`` the flight time they cover
        (at least ``MIN_BASELINE_S``; None: not checked). ``spread``: "rms" (the default: the truth is 0,
        so the RMS is the error) or "std" (about the mean, smaller; for the sensitivity rows of
        bench/real_logs.py)."""
        if spread not in ("rms", "std"):
            raise ValueError(f"spread: rms or std, not {spread!r}")
        w = np.asarray(windows, dtype=float)
        if w.ndim != 2 or len(w) < 10 or (span_s is not None and span_s < MIN_BASELINE_S):
            raise InputError(f"baseline {source}: only {0 if w.ndim != 2 else len(w)} steady estimates"
                             + (f" over {span_s:.1f} s" if span_s is not None else "") + "; a baseline needs "
                             f"a healthy flight of at least {window_s + MIN_BASELINE_S:g} s without landing")
        ref = np.median(w, axis=0)
        rel = relative_loe(w, ref)
        err = np.sqrt(np.mean(rel ** 2, axis=0)) if spread == "rms" else np.std(rel, axis=0)
        sigma = np.maximum(err, MIN_SIGMA)
        return cls(tuple(float(v) for v in ref), tuple(float(v) for v in sigma), len(w), source, vehicle,
                   float(window_s))
