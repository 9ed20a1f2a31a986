"""A flight's steady balance: how hard each motor was driven, on average, to hold the vehicle level.

A weak motor is driven harder than the others for as long as it is weak. While the vehicle flies, the
torques its motors make average to zero (the angular accelerations do: it neither spins up nor tips
over), so with thrust Tᵢ = eᵢ · fᵢ (effectiveness × the commanded thrust fraction of
:meth:`mavhealth.thrust.ThrustCurve.fraction`) the roll, pitch and yaw rows of the mixer
(:meth:`mavhealth.vehicle.VehicleProfile.mixer_unit`) give ``B · (e ∘ f̄) = 0``. On a quad these three
equations leave one thrust distribution ``w`` (its null space: equal thrusts for a symmetric X), so
``eᵢ ∝ wᵢ / f̄ᵢ`` — no dynamics, no filter, no rate needed: it holds for a 1 Hz telemetry log as well as
for a 50 Hz one. Each sample's fractions are divided by their mean first (a climb and a hover weigh the
same). What it cannot tell: a loss shared by every motor (the collective is not identifiable; the LOE
is relative to the strongest motor, as on the steady basis), and one motor from another on a frame of
more than four (six motors, three torques: a family of distributions balances).

A centre of gravity off the middle, motors and propellers that differ a little, a frame not quite
square, all shift the balance of a healthy airframe (``AIRFRAME_SIGMA`` of :mod:`mavhealth.steady`,
0.15): one flight alone tells only a clear loss, and a fleet's history tells much smaller ones by
comparing a vehicle's flights with its own first healthy ones (:mod:`mavhealth.fleet.drift`).

The balance of the last seconds (:meth:`BalanceTracker.recent_loe`, the median of each sample's own
balance over the steady window) is the model-free witness the steady basis asks before it warns: see
:mod:`mavhealth.judge.basis`.

Its uncertainty comes from the samples: the flight's samples in ``BLOCKS`` consecutive blocks, each
block's balance, their spread / √blocks (batch means: successive samples are far from independent).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import ClassVar, Final

import numpy as np

from ..plain import float_list
from ..vehicle import VehicleProfile

BLOCKS: Final = 8  # batch means for the standard error
MIN_SAMPLES: Final = 24  # airborne samples, 3 per block
MIN_SPAN_S: Final = 30.0  # airborne seconds spanned
# a sample with a motor's fraction within this of 0 or 1 is saturated: the balance is not held
EDGE: Final = 0.02
SETTLE_S: Final = 2.0  # after the gate turns airborne (lift-off transients)
RECENT_MIN_SAMPLES: Final = 10  # a recent balance needs this many usable frames in its window
# and this share of the window's airborne frames usable (not at an end of range)
RECENT_MIN_SHARE: Final = 0.5


def null_distribution(profile: VehicleProfile) -> tuple[np.ndarray | None, str | None]:
    """The thrust distribution (mean 1) that makes no roll, pitch or yaw torque, or (None, why)."""
    b = profile.mixer_unit()[1:4]
    n = b.shape[1]
    if n != 4:
        return None, (f"a {n}-motor frame's balance does not tell its motors apart (3 torques, {n} motors): "
                      "only a quad's does")
    scale = np.abs(b).max(axis=1, keepdims=True)  # rows in their own units: N·m per N of arm and of drag
    _, sv, vt = np.linalg.svd(b / np.where(scale > 0, scale, 1.0))
    w = vt[-1]
    if sv.size < 3 or sv[-1] < 1e-6 * sv[0]:
        return None, "the frame's geometry leaves more than one balanced thrust distribution"
    w = w if w.sum() > 0 else -w
    if (w <= 0).any():
        return None, "the frame's geometry balances only with a motor pulling down"
    return w / w.mean(), None


@dataclass(frozen=True)
class Balance:
    """The flight's balance. ``eff``: each motor's effectiveness, mean 1 (an airframe's own pattern plus
    any loss); ``loe``: 1 − eff / max(eff) (relative to the strongest); ``se``: the standard error of
    ``eff`` (batch means); ``samples`` used, spanning ``span_s`` airborne seconds at ``rate_hz``;
    ``why``: why there is none (None when there is)."""

    eff: tuple[float, ...] | None
    loe: tuple[float, ...] | None
    se: tuple[float, ...] | None
    samples: int
    span_s: float
    rate_hz: float | None
    why: str | None = None

    @property
    def ok(self) -> bool:
        return self.why is None

    def summary(self) -> dict:
        return {"samples": self.samples, "span_s": round(self.span_s, 2),
                "rate_hz": None if self.rate_hz is None else round(self.rate_hz, 2), "why": self.why}

    def motor(self, i: int) -> dict | None:
        if not self.ok:
            return None
        eff, loe, ses = self.eff, self.loe, self.se
        assert eff is not None and loe is not None and ses is not None  # a balance (ok) has all three
        se = ses[i]
        return {"eff": round(eff[i], 4), "loe": round(loe[i], 4),
                "se": round(se, 4) if math.isfinite(se) else None}


def balance_of(eff_blocks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(eff, se) from per-block effectiveness rows (each of mean 1)."""
    eff = eff_blocks.mean(axis=0)
    eff = eff / eff.mean()
    k = eff_blocks.shape[0]
    se = eff_blocks.std(axis=0, ddof=1) / math.sqrt(k) if k > 1 else np.full(eff.shape, np.nan)
    return eff, se


class BalanceTracker:
    """Fed the thrust fractions of every airborne output frame (:meth:`add`); :meth:`result` at any time.
    Samples are kept as the running sum of each motor's share (the fractions over their mean) in chunks
    of time, so memory stays bounded (a few hundred floats) however long the flight: past MAX_CHUNKS
    chunks (~17 minutes of steady flight) neighbours are merged in pairs and new chunks are twice as
    long, which also bounds what :meth:`result` costs at a checkpoint of a long flight (a 1-hour flight's
    1,800 chunks took ~5 ms)."""

    CHUNK_S: ClassVar[float] = 2.0
    # not a ClassVar: an instance may set its own (tests/test_balance.py); compiled, an instance attribute's
    # default (self.MAX_CHUNKS reads it, BalanceTracker.MAX_CHUNKS does not)
    MAX_CHUNKS = 512  # 64 per block at least: a block's boundaries stay within 1/64 of its span

    def __init__(self, profile: VehicleProfile, recent_s: float = 10.0):
        """``recent_s``: how many seconds of frames :meth:`recent_loe` may look back over (the steady
        window of the run: it is what the steady basis asks)."""
        self.n = profile.n_motors
        self.w, self.why_not = null_distribution(profile)
        self._chunks: list[tuple[float, int, list]] = []  # (airborne time at start, samples, sums)
        self._chunk_s = self.CHUNK_S
        self._airborne_since: float | None = None
        self._last_t: float | None = None
        self._span_s = 0.0
        self._samples = 0
        self._intervals: list[float] = []
        self._recent: deque = deque()  # (t_s, share or None: not usable) of the airborne frames, bounded
        self.recent_s = recent_s

    def off(self) -> None:
        """Not airborne (or not fit to judge): the next airborne sample starts a new settling."""
        self._airborne_since = None
        self._last_t = None
        self._recent.clear()

    def _keep_recent(self, t_s: float, share) -> None:
        self._recent.append((t_s, share))
        while self._recent[0][0] < t_s - self.recent_s - 1e-9:
            self._recent.popleft()

    def recent_loe(self, window_s: float | None = None) -> np.ndarray | None:
        """Each motor's balance over the last ``window_s`` (default, and at most: ``recent_s``) of this
        airborne segment, relative to the strongest: the median over the window's usable frames of each
        frame's own balance ``w / share``. None where it cannot speak: not a quad, fewer than
        ``RECENT_MIN_SAMPLES`` usable frames, or fewer than ``RECENT_MIN_SHARE`` of the window's frames
        usable — a weak motor near the top of its range makes its frames unusable, and the few left would
        be the ones from before the loss."""
        if self.w is None or not self._recent:
            return None
        t_end = self._recent[-1][0]
        span = self.recent_s if window_s is None else window_s
        frames = [s for t, s in self._recent if t >= t_end - span - 1e-9]
        usable = [s for s in frames if s is not None]
        if len(usable) < RECENT_MIN_SAMPLES or len(usable) < RECENT_MIN_SHARE * len(frames):
            return None
        eff = np.median(self.w / np.array(usable), axis=0)
        top = eff.max()
        return 1.0 - eff / top if top > 0 else None

    def add(self, t_s: float, frac) -> None:
        if self._airborne_since is None:
            self._airborne_since = t_s
        if t_s - self._airborne_since < SETTLE_S:
            self._last_t = None
            return
        # plain floats: this runs on every output frame, where numpy's per-call cost was most of the work
        f = float_list(frac)
        hi = 1.0 - EDGE
        if len(f) != self.n or not all(EDGE < v < hi for v in f):  # NaN fails both comparisons
            self._keep_recent(t_s, None)
            return
        if self._last_t is not None and 0.0 < t_s - self._last_t <= 5.0:
            dt = t_s - self._last_t
            self._span_s += dt
            if len(self._intervals) < 1000:
                self._intervals.append(dt)
        self._last_t = t_s
        mean = sum(f) / len(f)
        share = [v / mean for v in f]
        self._keep_recent(t_s, share)
        if not self._chunks or self._span_s - self._chunks[-1][0] >= self._chunk_s:
            self._chunks.append((self._span_s, 0, [0.0] * self.n))
            if len(self._chunks) > self.MAX_CHUNKS:
                self._merge_chunks()
        start, count, total = self._chunks[-1]
        for i, v in enumerate(share):
            total[i] += v
        self._chunks[-1] = (start, count + 1, total)
        self._samples += 1

    def _merge_chunks(self) -> None:
        """Neighbouring chunks summed in pairs (in time order), and new chunks made twice as long."""
        c = self._chunks
        merged = [(c[k][0], c[k][1] + c[k + 1][1], [a + b for a, b in zip(c[k][2], c[k + 1][2], strict=True)])
                  for k in range(0, len(c) - 1, 2)]
        if len(c) % 2:
            merged.append(c[-1])
        self._chunks = merged
        self._chunk_s *= 2.0

    def result(self) -> Balance:
        rate = 1.0 / float(np.median(self._intervals)) if self._intervals else None
        none = Balance(None, None, None, self._samples, self._span_s, rate)
        if self.w is None:
            return _why(none, self.why_not)
        if self._samples < MIN_SAMPLES or self._span_s < MIN_SPAN_S:
            return _why(none, f"{self._samples} steady airborne samples over {self._span_s:.0f} s: the "
                              "balance "
                              f"needs {MIN_SAMPLES} over {MIN_SPAN_S:g} s")
        # chunks into BLOCKS blocks of about equal samples, in time order
        blocks: list[np.ndarray] = []
        per = self._samples / BLOCKS
        # plain floats over the chunks (one per 2 s: 1,800 in an hour, summed at every checkpoint)
        acc, cnt = [0.0] * self.n, 0
        for _, count, total in self._chunks:
            acc, cnt = [a + t for a, t in zip(acc, total, strict=True)], cnt + count
            if cnt >= per * 0.999 and len(blocks) < BLOCKS - 1:
                blocks.append(np.array(acc) / cnt)
                acc, cnt = [0.0] * self.n, 0
        if cnt:
            blocks.append(np.array(acc) / cnt)
        eff_blocks = np.array([self.w / b for b in blocks])
        eff_blocks /= eff_blocks.mean(axis=1, keepdims=True)
        eff, se = balance_of(eff_blocks)
        if len(blocks) < 3:  # a few long chunks (a slow stream): the spread of the samples instead
            se = np.full(self.n, np.nan)
        loe = 1.0 - eff / eff.max()
        return Balance(tuple(map(float, eff)), tuple(map(float, loe)), tuple(map(float, se)),
                       self._samples, self._span_s, rate)


def _why(b: Balance, why: str | None) -> Balance:
    return Balance(None, None, None, b.samples, b.span_s, b.rate_hz, why)


def judge_balance(b: Balance, health, airframe_sigma: float | None = None) -> dict:
    """The balance as the summary gives it: ``{"samples", "span_s", "rate_hz", "why", "sigma_airframe",
    "motors": [{"eff", "loe", "se", "sigma", "level", "unclear"}, …] | null}``. A motor's level is the
    health levels' rule (LOE − k·σ at or above a threshold, :class:`mavhealth.health.HealthConfig`) with
    σ the spread of a healthy uncalibrated airframe's balance and the flight's own standard error
    together: one flight tells a motor apart from a healthy airframe only when its loss stands out of
    that. ``unclear``: its level is healthy but its balance LOE itself is at the warning level or above
    — as weak as a warned motor, within what an asymmetric healthy airframe may show: one flight cannot
    say which, so it must not be called healthy (:func:`mavhealth.sinks.summary.verdict.add_balance`)."""
    from ..steady import AIRFRAME_SIGMA

    sig_air = AIRFRAME_SIGMA if airframe_sigma is None else airframe_sigma
    out = b.summary()
    out["sigma_airframe"] = sig_air
    if not b.ok:
        out["motors"] = None
        return out
    motors = []
    eff, loe, ses = b.eff, b.loe, b.se
    assert eff is not None and loe is not None and ses is not None  # a balance (ok) has all three
    for i in range(len(eff)):
        se = ses[i] if math.isfinite(ses[i]) else 0.0
        sigma = math.hypot(sig_air, se)
        low = loe[i] - health.sigma_k * sigma
        level = "critical" if low >= health.critical else "warning" if low >= health.warning else "healthy"
        motor = b.motor(i)
        assert motor is not None  # ok
        motors.append({**motor, "sigma": round(sigma, 4), "level": level,
                       "unclear": level == "healthy" and loe[i] >= health.warning})
    out["motors"] = motors
    return out
