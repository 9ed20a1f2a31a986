"""Identify the vehicle from its own flight: what the model needs and no log says.

A profile built from a log's parameters has the right frame, thrust curve and hover thrust, but its
mass, inertia, arm, yaw moment and motor lag are assumed. The filter then predicts angular
accelerations that are wrong by the ratio of the true to the assumed effectiveness, its innovations are
hundreds of times what its noise says, and its per-step LOE cannot be judged (the *steady* basis).
Self-calibration fixes that from the first airborne seconds judged healthy: what changes after them is
what is detected.

The fit matches what the filter does with it, one step at a time (:mod:`mavhealth.estimate.estimator`):
the Euler-rate change over a step against the lagged motor command of that step,

    (η̇_k − η̇_{k−1}) / dt_k = g_a · (M_a · ū_k) + d_a + e_k        for each axis a = roll, pitch, yaw,

with M_a the frame's geometry row (roll −y_i, pitch x_i, yaw the spin; the log's frame, arm assumed),
ū_k the command through a first-order lag of time constant τ (:class:`~mavhealth.thrust.MotorLag`),
g_a the axis' control effectiveness (rad/s² per unit of M_a·u: it holds K, the arm and the inertia the
log does not give) and d_a its trim (the angular acceleration at equal commands: a centre of gravity
off the motors' centre and the motors' spread — one side runs harder for ever, which is not a loss).
Because d_a is fitted, g_a is learnt from the *changes* of the commands around their mean: the
incremental form of Smeur, Chu & de Croon (JGCD 2016), which cancels unknown offsets. τ is chosen on a
grid by the least residual; the collective K/m from the vertical acceleration (thrust along the body
z axis balancing gravity), without an intercept, so that hover alone determines it.

Each gain gets its standard error (the equations are means over short windows — 0.1 to 0.5 s, the one
giving the most precise gains — since a rate differenced at 50 Hz is mostly noise). An axis whose
commands barely moved (a calm hover; the yaw axis, typically) is *not observable*: it keeps the prior's
gain, which is said. That costs little: what a loss changes is the steady balance — the trim, which is
measured either way — and in steady flight the LOE read from it does not depend on the gain; the gain
only shapes transients, and there were none to speak of. The residuals give the noise the filter
should use: white measurement noise of variance R on the rates makes the differenced residual's lag-1
autocovariance −R/dt², the rest of its variance is process noise Q.

What the model is fitted to must be healthy, and the fit must not absorb a change: the data start at
the flight's first settled seconds and only grow (:class:`Calibration`), a trim that moved within them
(the last 1, 2, 4 s against the rest, and the halves) by what 0.1 LOE of one motor makes is a change
and refuses the fit, as does an alert on the fallback basis before it. The monitor then checks the
model on the 5 s after it (data it was not fitted to) and falls back to the steady basis when the
filter's innovations there are far beyond its noise (:mod:`mavhealth.monitor`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from ..model import body_rates_to_euler
from ..vehicle import VehicleProfile

TAU_GRID_S = (0.0, 0.01, 0.02, 0.03, 0.04, 0.05, 0.06, 0.08, 0.1, 0.13, 0.16)
MIN_FIT_S = 15.0  # of settled airborne steps before a fit is tried
MAX_FIT_S = 120.0  # of settled flight collected at most: not identified by then, it is given up
TRY_EVERY_S = 2.0  # between fits while the data do not suffice yet
# the fit's equations are means over windows this long, the one giving the most precise gains: the rates'
# noise differenced at 50 Hz is ~10× the angular acceleration the commands make in a calm hover, and a
# 10 Hz log's vibration aliases onto its rates
WINDOWS_S = (0.1, 0.2, 0.3, 0.5)
CHANGE_SPLITS_S = (1.0, 2.0, 4.0)  # the data's last seconds against the rest, and its halves
# a gain whose standard error is above this fraction of it is not observable: a gain 20 % off reads a
# torque deficit as 20 % more or less LOE (0.3 as 0.25–0.36), which the health levels still place
MAX_REL_SE = 0.2
# a fitted effectiveness this far from the assumed airframe's (1.5 kg, 0.25 m arms) is not believed: a
# 0.2 kg racer or a 25 kg lifter is within it
GAIN_RANGE = (0.05, 20.0)
RATE_NOISE_FLOOR = 0.002  # rad/s: the filter's rate noise is never set below this
AXES = ("roll", "pitch", "yaw")
CHANGE_LOE = 0.1  # a trim moving by this motor loss within the data: the vehicle changed
CHANGE_K = 3.0  # … if the move is also this many standard errors (else it is the noise of a short split)


@dataclass(frozen=True)
class AxisFit:
    gain: float  # rad/s² per unit of the geometry row times the command
    gain_se: float
    trim_rad_s2: float
    r2: float
    observable: bool
    r_rate: float  # measurement noise variance of the rate (rad/s)²
    q_rate: float  # process noise variance of the rate over one step (rad/s)²


@dataclass(frozen=True)
class Identification:
    """The outcome of a fit: ``ok`` with the identified profile and filter noise, or ``why`` not."""

    ok: bool
    why: str | None
    profile: VehicleProfile | None = None
    q_rates: tuple[float, float, float] | None = None  # per second, (rad/s)²/s
    from_s: float = math.nan
    to_s: float = math.nan
    samples: int = 0
    rate_hz: float = math.nan
    tau_s: float = math.nan
    k_over_m: float = math.nan
    axes: tuple[AxisFit, ...] = ()
    assumed: tuple[str, ...] = field(default=())

    def summary(self) -> dict:
        """What the run's summary says of it."""
        out = {"ok": self.ok, "why": self.why, "from_s": _r(self.from_s), "to_s": _r(self.to_s),
               "samples": self.samples, "rate_hz": _r(self.rate_hz, 1)}
        if self.axes:
            out.update(tau_s=_r(self.tau_s), k_over_m=_r(self.k_over_m), assumed=list(self.assumed),
                       axes={a: {"gain": _r(f.gain), "gain_se": _r(f.gain_se),
                                 "trim_rad_s2": _r(f.trim_rad_s2), "r2": _r(f.r2), "observable": f.observable,
                                 "rate_noise_rad_s": _r(math.sqrt(f.r_rate), 4)}
                             for a, f in zip(AXES, self.axes, strict=True)})
        return out

    def note(self) -> str:
        if not self.ok:
            return f"vehicle not identified from this flight ({self.why}): health from the steady basis"
        fits = ", ".join(f"{a} {f.gain:.3g}±{f.gain_se:.2g}"
                         + ("" if f.observable else " (not observable: assumed)")
                         for a, f in zip(AXES, self.axes, strict=True))
        return (f"vehicle identified from {self.to_s - self.from_s:.1f} s of this flight "
                f"({self.from_s:.1f}–{self.to_s:.1f} s, {self.samples} steps at {self.rate_hz:.0f} Hz; "
                f"self-calibration: what changes after it is what is detected): effectiveness {fits} "
                f"rad/s² per unit; trim {', '.join(f'{f.trim_rad_s2:.2f}' for f in self.axes)} rad/s²; "
                f"motor lag {self.tau_s * 1000:.0f} ms; fit R² {', '.join(f'{f.r2:.2f}' for f in self.axes)}"
                + (f"; assumed: {'; '.join(self.assumed)}" if self.assumed else ""))


def _r(v: float, nd: int = 4):
    return None if v is None or not math.isfinite(v) else round(float(v), nd)


class Calibration:
    """Collects the settled airborne steps of a flight from its first one on, and fits all of them every
    ``TRY_EVERY_S`` once there are ``min_s``, until a fit succeeds or ``max_s`` of flight have been
    collected. The data always start at the flight's first settled seconds — a window sliding over
    the flight would, after a fault, calibrate on the faulted vehicle alone —, so a vehicle that changes
    after them is seen as a trim that moved within the data and is not calibrated on.
    ``stop(why)`` ends it (a motor was alerted on the fallback basis: what the model is fitted to
    must be healthy).

    ``add(t_s, dt_s, y, mask, frac, segment)`` per step (``segment``: a number that changes when the
    filter restarts, so that differences never span a gap); returns the :class:`Identification` when
    a fit succeeded, else None. ``last``: the latest attempt."""

    def __init__(self, prior: VehicleProfile, min_s: float = MIN_FIT_S, max_s: float = MAX_FIT_S):
        self.prior = prior
        self.min_s = min_s
        self.max_s = max_s
        self.rows: list[tuple] = []
        self.span_s = 0.0  # of consecutive steps in rows
        self.last: Identification | None = None
        self.stopped: str | None = None
        self._next_try_s = -math.inf
        self._last: tuple | None = None
        self._breaks = 0
        self._lags = LagBank(TAU_GRID_S)
        self._ubar: list[np.ndarray] = []  # per step after a segment's first row: (taus, motors)

    def stop(self, why: str) -> None:
        self.stopped = why
        self.rows = []
        self._ubar = []

    def why_not(self) -> str:
        if self.stopped:
            last = self.last.why if self.last is not None and self.last.why else None
            if last is None or last in self.stopped:
                return self.stopped
            return f"{self.stopped}; the last fit: {last}"
        if self.last is None:
            return f"{self.span_s:.1f} s of settled flight, a fit needs {self.min_s:g}"
        return self.last.why or ""

    def add(self, t_s: float, dt_s: float, y, mask, frac, segment: int) -> Identification | None:
        if self.stopped:
            return None
        if not (mask[3:6].all() and mask[9:12].all()) or not np.all(np.isfinite(y[[3, 4, 5, 9, 10, 11]])):
            self._breaks += 1  # a step without attitude or rates: differences must not span it
            self._last = None
            return None
        key = (segment, self._breaks)
        v = np.where(mask[6:9], y[6:9], np.nan)
        frac = np.array(frac, dtype=float)
        row = (key, t_s, dt_s, np.concatenate([y[3:6], v, y[9:12]]).astype(float), frac)
        if self._last is not None and self._last[0] == key:
            self.span_s += t_s - self._last[1]
            self._ubar.append(self._lags.advance(frac, dt_s))
        else:
            self._lags.reset(frac)
        self._last = row
        self.rows.append(row)
        if self.span_s < self.min_s or t_s < self._next_try_s:
            return None
        self._next_try_s = t_s + TRY_EVERY_S
        self.last = identify(self.rows, self.prior, np.array(self._ubar))
        if self.last.ok:
            self.stopped = "identified"
            self.rows, self._ubar = [], []
            return self.last
        if self.span_s >= self.max_s:
            self.stop(f"not identified in the first {self.max_s:g} s of settled flight ({self.last.why})")
        return None


class LagBank:
    """:class:`~mavhealth.thrust.MotorLag` for every τ of a grid at once: ``advance`` returns the mean
    lagged command over the step for each τ (rows)."""

    def __init__(self, taus):
        self.taus = np.asarray(taus, dtype=float)
        self.state: np.ndarray | None = None

    def reset(self, frac) -> None:
        self.state = np.tile(np.asarray(frac, dtype=float), (len(self.taus), 1))

    def advance(self, frac, dt_s: float) -> np.ndarray:
        frac = np.asarray(frac, dtype=float)
        pos = self.taus > 0
        decay = np.zeros_like(self.taus)
        decay[pos] = np.exp(-dt_s / self.taus[pos])
        mean_gain = np.ones_like(self.taus)
        mean_gain[pos] = 1.0 - self.taus[pos] / dt_s * (1.0 - decay[pos])
        mean = self.state + (frac - self.state) * mean_gain[:, None]
        self.state = frac + (self.state - frac) * decay[:, None]
        return mean


def _segments(rows):
    """The rows split where their segment key changes (each segment's steps are its rows after the first)."""
    seg, cur = [], []
    for r in rows:
        if cur and r[0] != cur[-1][0]:
            seg.append(cur)
            cur = []
        cur.append(r)
    if cur:
        seg.append(cur)
    return seg


def _geometry(profile: VehicleProfile) -> np.ndarray:
    """3×n rows M_a: roll −y_i, pitch x_i, yaw spin_i."""
    return np.array([[-m.y_m for m in profile.motors], [m.x_m for m in profile.motors],
                     [float(m.spin) for m in profile.motors]])


def _prior_gains(profile: VehicleProfile) -> np.ndarray:
    k = profile.max_thrust_n
    jxx, jyy, jzz = profile.inertia_kg_m2
    return np.array([k / jxx, k / jyy, k * profile.yaw_moment_m / jzz])


def identify(rows, prior: VehicleProfile, ubar=None) -> Identification:
    """Fit the model to the steps in ``rows`` (see :class:`Calibration`); :class:`Identification`.
    ``ubar``: the lagged commands of every step for every τ of the grid (steps, τ, motors), as
    :class:`Calibration` keeps them; computed here when None."""
    segs = _segments(rows)
    n_steps = sum(len(s) - 1 for s in segs)
    t0 = rows[0][1] if rows else math.nan
    t1 = rows[-1][1] if rows else math.nan
    base = dict(from_s=t0, to_s=t1, samples=n_steps)
    if n_steps < 50:
        return Identification(False, f"{n_steps} steps of steady flight, a fit needs 50", **base)
    dts = np.concatenate([[r[2] for r in s[1:]] for s in segs if len(s) > 1])
    rate_hz = 1.0 / float(np.median(dts))
    base["rate_hz"] = rate_hz
    geo = _geometry(prior)
    g_prior = _prior_gains(prior)
    # per segment: accelerations (Euler-rate change per step), the attitude, the raw commands
    acc, att, fr, dtl, vert = [], [], [], [], []
    for s in segs:
        y = np.array([r[3] for r in s])  # [φ, θ, ψ, vN, vE, vD, p, q, r]
        eta_dot = body_rates_to_euler(y[:, 0:3], y[:, 6:9])
        dt = np.array([r[2] for r in s[1:]])
        a = np.empty((len(s) - 1, 4))
        a[:, 0:3] = np.diff(eta_dot, axis=0) / dt[:, None]
        a[:, 3] = np.diff(y[:, 5]) / dt
        acc.append(a)
        measured = np.flatnonzero(np.isfinite(y[:, 5]))
        vert.append((measured[0], measured[-1], y[:, 5]) if len(measured) >= 2 else None)
        att.append(y[1:, 0:2])
        fr.append(np.array([r[4] for r in s]))
        dtl.append(dt)
    A = np.concatenate(acc)[:, 0:3]
    keep = np.all(np.isfinite(A), axis=1)
    if ubar is None:
        ubar = np.concatenate([_lagged(f, dt) for f, dt in zip(fr, dtl, strict=True)])
    lagged = {tau: ubar[:, i, :] for i, tau in enumerate(TAU_GRID_S)}
    best = None
    for m in sorted({max(1, int(round(w * rate_hz))) for w in WINDOWS_S}):  # steps per window
        by_tau = None
        for tau, ubar in lagged.items():
            fits = [_fit_axis(*_windows(A[keep, j], (ubar @ geo[j])[keep], m), g_prior[j], m / rate_hz)
                    for j in range(3)]
            # roll and pitch decide τ: the yaw axis is often barely excited and its drag torque lags
            score = sum(f["rss"] / f["tss"] for f in fits[:2])
            if by_tau is None or score < by_tau[0]:
                by_tau = (score, tau, fits, ubar)
        # the window whose roll and pitch gains are the most precise (noise against excitation)
        precision = min(f["raw_gain"] / f["se"] if f["se"] > 0 else 0.0 for f in by_tau[2][:2])
        if best is None or precision > best[0]:
            best = (precision, *by_tau[1:])
    _, tau, fits, ubar = best
    # collective, over each segment's span between its first and last vertical velocity:
    # ∫ (g − a_D) dt = (K/m) ∫ cosφ cosθ · Σ ū dt  (drag and gusts average out)
    num = den = 0.0
    start = 0
    for dt, at, vz in zip(dtl, att, vert, strict=True):
        ub = ubar[start:start + len(dt)]
        start += len(dt)
        if vz is None or vz[1] <= vz[0]:
            continue
        i0, i1, v = vz  # rows i0..i1: steps i0+1..i1 (step k ends at row k+1)
        sl = slice(i0, i1)
        tilt = np.cos(at[sl, 0]) * np.cos(at[sl, 1])
        num += prior.g_m_s2 * float(dt[sl].sum()) - (v[i1] - v[i0])
        den += float((dt[sl] * tilt * ub[sl].sum(axis=1)).sum())
    k_over_m = num / den if den > 0 else math.nan
    assumed = []
    dt2 = (1.0 / rate_hz) ** 2  # (rad/s²)² of a differenced rate → (rad/s)² of the rate
    axes = []
    for j, f in enumerate(fits):  # the noise from the one-step residuals, as the filter steps
        white, process = _noise(A[keep, j] - f["gain"] * (ubar @ geo[j])[keep] - f["trim"])
        axes.append(AxisFit(f["gain"], f["se"], f["trim"], f["r2"], f["observable"], white * dt2,
                            process * dt2))
    base.update(tau_s=tau, k_over_m=k_over_m, axes=tuple(axes))
    if not math.isfinite(k_over_m):
        return Identification(False, "no vertical velocity (LOCAL_POSITION_NED): the torques alone cannot "
                              "tell which motor lost thrust", **base)
    if not (0.3 * _k_over_m(prior) < k_over_m < 3.0 * _k_over_m(prior)):
        return Identification(False, f"the collective K/m {k_over_m:.3g} is implausible "
                              f"(the log's hover thrust gives {_k_over_m(prior):.3g})", **base)
    for j, f in enumerate(axes):
        if f.observable and not (GAIN_RANGE[0] * g_prior[j] < f.gain < GAIN_RANGE[1] * g_prior[j]):
            return Identification(False, f"the {AXES[j]} effectiveness {f.gain:.3g} is implausible (the "
                                  f"log's assumed airframe gives {g_prior[j]:.3g})", **base)
    # a gain that was not observable keeps the prior's: the motion did not excite that axis, so its
    # transients are small; the trim (the steady balance, which is what a loss changes) is still measured
    u_mean = float(np.mean(ubar))
    for j, f in enumerate(fits):
        scale = f["gain"] * float(np.max(np.abs(geo[j]))) * u_mean * CHANGE_LOE
        if f["trim_se"] > scale / CHANGE_K:
            return Identification(False, f"the {AXES[j]} trim is not known well enough yet "
                                  f"(±{f['trim_se']:.2f} rad/s²; {CHANGE_LOE:g} LOE of one motor makes "
                                  f"{scale:.2f})", **base)
    # the vehicle must not have changed while it was measured: a trim that moved within the data by what
    # a tenth of one motor's thrust makes is a change (a fault) — not calibrated on
    for j, f in enumerate(fits):
        scale = f["gain"] * float(np.max(np.abs(geo[j]))) * u_mean * CHANGE_LOE
        moved = [d for d, se in f["shifts"] if abs(d) > scale and abs(d) > CHANGE_K * se]
        if moved:
            return Identification(False, f"the {AXES[j]} trim moved by {moved[0]:.2f} rad/s² within the "
                                  f"data (what {CHANGE_LOE:g} LOE of one motor makes: {scale:.2f})", **base)
    for j, f in enumerate(axes):
        if not f.observable:
            assumed.append(f"{AXES[j]} effectiveness {g_prior[j]:.3g} (barely excited; the log's assumed "
                           "airframe)")
    profile = _identified_profile(prior, k_over_m, tau, axes, g_prior)
    dt_mean = 1.0 / rate_hz
    q_rates = tuple(f.q_rate / dt_mean for f in axes)
    return Identification(True, None, profile, q_rates, assumed=tuple(assumed), **base)


def _k_over_m(p: VehicleProfile) -> float:
    return p.max_thrust_n / p.mass_kg


def _lagged(frac: np.ndarray, dt: np.ndarray) -> np.ndarray:
    """The mean lagged command over each step 1..N−1 (what the estimator feeds the filter), for every
    τ of the grid: (steps, τ, motors)."""
    bank = LagBank(TAU_GRID_S)
    bank.reset(frac[0])
    return np.array([bank.advance(frac[k + 1], dt[k]) for k in range(len(dt))])


def _windows(a: np.ndarray, x: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
    """Means over consecutive non-overlapping windows of ``m`` steps (the last partial one dropped)."""
    if m <= 1:
        return a, x
    n = len(a) // m * m
    return a[:n].reshape(-1, m).mean(axis=1), x[:n].reshape(-1, m).mean(axis=1)


def _fit_axis(a: np.ndarray, x: np.ndarray, g0: float, window_s: float) -> dict:
    """a = g·x + d by least squares: gain g (the prior's ``g0`` where not observable), its standard
    error, trim d, R², and the residual's means before and after splits (the last seconds of
    :data:`CHANGE_SPLITS_S`, the halves) with their standard errors — a trim that moved is a change."""
    n = len(a)
    X = np.column_stack([x, np.ones(n)])
    coef, *_ = np.linalg.lstsq(X, a, rcond=None)
    res = a - X @ coef
    sigma2 = float(res @ res) / max(n - 2, 1)
    xc = x - x.mean()
    sxx = float(xc @ xc)
    se = math.sqrt(sigma2 / sxx) if sxx > 0 else math.inf
    raw_gain = gain = float(coef[0])
    trim = float(coef[1])
    observable = gain > 0 and se < MAX_REL_SE * gain
    if not observable:  # keep the prior's gain; the trim is what is left at it
        gain = g0
        trim = float(np.mean(a - g0 * x))
        res = a - g0 * x - trim
    v = float(np.var(res))
    var_a = float(np.var(a))
    trim_se = math.sqrt(v / max(n - 2, 1)) if n > 2 else math.inf  # of a mean of n windows
    shifts = []
    sd = math.sqrt(v)
    for k in sorted({max(1, int(round(t / window_s))) for t in CHANGE_SPLITS_S} | {n // 2}):
        if 0 < k < n:
            d = float(np.mean(res[n - k:]) - np.mean(res[:n - k]))
            shifts.append((d, sd * math.sqrt(1.0 / k + 1.0 / (n - k))))
    return {"gain": gain, "raw_gain": raw_gain, "se": se, "trim": trim, "trim_se": trim_se,
            "r2": 1.0 - v / var_a if var_a > 0 else 0.0, "rss": float(res @ res), "tss": var_a * n or 1e-12,
            "observable": observable, "shifts": shifts}


def _noise(res: np.ndarray) -> tuple[float, float]:
    """(white, process) variance of one-step residuals in (rad/s²)²: white measurement noise on a
    differenced rate makes the lag-1 autocovariance −white (see the module docstring)."""
    v = float(np.var(res))
    c = res - res.mean()
    c1 = float(np.mean(c[1:] * c[:-1])) if len(res) > 2 else 0.0
    white = min(max(-c1, 0.0), v / 2.0)
    return white, v - 2.0 * white




def _identified_profile(prior: VehicleProfile, k_over_m: float, tau: float, axes, g_prior) -> VehicleProfile:
    k = k_over_m * prior.mass_kg
    gains = [f.gain for f in axes]
    inertia = (k / gains[0], k / gains[1], k * prior.yaw_moment_m / gains[2])
    return replace(prior, name=f"{prior.name}-identified", max_thrust_n=k, inertia_kg_m2=inertia,
                   motor_tau_s=tau, trim_rad_s2=tuple(f.trim_rad_s2 for f in axes),
                   description="identified from this flight", source="identified",
                   sensor_noise=replace(prior.sensor_noise, rate_rad_s=max(
                       math.sqrt(float(np.mean([f.r_rate for f in axes]))), RATE_NOISE_FLOOR)))


