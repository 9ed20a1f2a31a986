"""What the benches share: running a filter over a recorded truth, and the accuracy metrics.

Metric definitions (times in seconds of the run; the fault starts at ``t_fault``):

``rmse``            RMS of γ̂ − γ over all motors, t ∈ [t_fault, end]
``ss_err``          mean |γ̂ − γ| over all motors in the last 5 s
``detect_delay_s``  per faulted motor: from the first time the true γ reaches 0.1 until γ̂ of that motor
                    reaches 0.1 and stays there to the end; the worst faulted motor; NaN if it never stays
``t90_s``           step faults: from the step until γ̂ first reaches 90 % of the step; worst motor with a
                    step (ramps are left out)
``false_alarm``     max |γ̂| over every motor before the fault, after the first ``settle_s`` (5 s) in which
                    the filter converges from x0 = first measurement and P0 = I (reported apart as
                    ``startup_max``)
``crosstalk``       max |γ̂| over the unfaulted motors after the fault (NaN if every motor is faulted)
``us_per_step``     median wall time of one ``step`` call
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from mavhealth.errors import FilterDivergence
from mavhealth.filters import FilterConfig, make_filter
from mavhealth.model import Measurement, ModelParams


@dataclass
class FilterRun:
    loe: np.ndarray  # (N, n) estimate after each sample (row 0: the initial value)
    adapt: np.ndarray  # (N,) adaptive factor
    us_per_step: float
    diverged_at_s: float | None
    diverging: np.ndarray  # (N,) bool: the adaptive filter's divergence test fired at that step


def run_filter(name: str, model: ModelParams, meas: Measurement, cfg: FilterConfig, t_s: np.ndarray,
               u: np.ndarray, y: np.ndarray) -> FilterRun:
    """Row k of ``u`` is the command applied from t[k] to t[k+1]; y[k] is measured at t[k]."""
    f = make_filter(name, model, meas, cfg, meas.state_from(y[0]))
    n = len(t_s)
    loe = np.full((n, model.n_motors), np.nan)
    adapt = np.ones(n)
    diverging = np.zeros(n, dtype=bool)
    loe[0] = f.loe
    times = np.empty(n - 1)
    diverged = None
    clock = time.perf_counter
    for k in range(1, n):
        t0 = clock()
        try:
            f.step(u[k - 1], t_s[k] - t_s[k - 1], y[k])
        except FilterDivergence:
            diverged = float(t_s[k])
            times = times[:k - 1]
            break
        times[k - 1] = clock() - t0
        loe[k] = f.loe
        adapt[k] = f.adapt
        diverging[k] = getattr(f, "diverging", False)
    us = float(np.median(times) * 1e6) if len(times) else math.nan
    return FilterRun(loe, adapt, us, diverged, diverging)


def metrics(t_s: np.ndarray, est: np.ndarray, truth: np.ndarray, t_fault: float,
            settle_s: float = 5.0) -> dict[str, float]:
    faulted = truth.max(axis=0) > 0
    after = t_s >= t_fault
    err = est - truth
    out: dict[str, float] = {}
    out["rmse"] = float(np.sqrt(np.mean(err[after] ** 2)))
    out["ss_err"] = float(np.mean(np.abs(err[t_s >= t_s[-1] - 5.0])))
    delays, t90s = [], []
    for m in np.flatnonzero(faulted):
        reach = np.flatnonzero(truth[:, m] >= 0.1)
        t_true = t_s[reach[0]]
        below = np.flatnonzero(~(est[:, m] >= 0.1))  # NaN (diverged) counts as below
        stays_from = below[-1] + 1 if len(below) else 0
        delays.append(t_s[stays_from] - t_true if stays_from < len(t_s) else math.nan)
        if truth[reach[0], m] >= truth[-1, m] - 1e-12:  # a step: its first faulty value is its last
            level = 0.9 * truth[-1, m]
            hit = np.flatnonzero(after & (est[:, m] >= level))
            t90s.append(t_s[hit[0]] - t_fault if len(hit) else math.nan)
    out["detect_delay_s"] = _worst(delays)
    out["t90_s"] = _worst(t90s)
    pre = (t_s >= settle_s) & (t_s < t_fault)
    out["false_alarm"] = float(np.max(np.abs(est[pre])))
    out["crosstalk"] = float(np.max(np.abs(est[after][:, ~faulted]))) if (~faulted).any() else math.nan
    out["startup_max"] = float(np.max(np.abs(est[t_s < settle_s])))
    return out


def _worst(values: list[float]) -> float:
    if not values:
        return math.nan
    if any(math.isnan(v) for v in values):
        return math.nan
    return float(max(values))


def fmt(v: float, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "—"
    return f"{v:.{digits}f}"
