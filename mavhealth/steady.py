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
  ``AIRFRAME_SIGMA`` = 0.15, the spread of a healthy but uncalibrated airframe, so a warning then
  needs LOE ≥ 0.2 + 2 × 0.15 = 0.5. Motors' steady thrust differ by up to ±0.1 from centre of
  gravity, motor and propeller spread, and the LOE relative to the strongest of four such motors
  spreads further: healthy flights of the rrc_ftc prototype reached 0.368 (good-propeller hover,
  motor 4, bench/real_logs.py) and, on a good-propeller straight-line flight we do not have, 0.42 —
  so the 0.4 bar that σ 0.1 gave raised false warnings on a healthy airframe. Without a baseline the
  steady basis therefore warns only on a clear loss (≥ 0.5 vs the strongest motor); a baseline is
  what makes smaller losses visible;
- the fast estimate still raises a critical when it is confirmed by the outputs: LOE − 2σ above the
  critical level while that motor's output is at the top of its range (the controller asking all it
  has of a motor that does not deliver). A dead motor is named in a fraction of a second that way.
  That is the only way to critical on this basis: the steady LOE alone rises to a warning at most;
- on a quad without a baseline, a warning from the steady LOE needs the model-free balance of the same
  window to see that motor weak too (:meth:`mavhealth.estimate.balance.BalanceTracker.recent_loe` at
  or above the warning level). An assumed model that fits an airframe badly can put a loss on the
  wrong motors: a motor 0.39 weak from take-off read [-0.40, 0.19, 0.70, 0.76] raw on an airframe
  unlike the assumed one, i.e. motors 3 and 4 at 0.78 and 0.83 against the strongest, while the
  balance said motor 2, 0.41 (tests/test_steady_balance.py). Where the two disagree the motor is not
  judged that step, and says why.
"""

from __future__ import annotations

import json
import logging
import math
import re
from dataclasses import dataclass
from typing import Any

import numpy as np
from mypy_extensions import mypyc_attr

from .errors import InputError, UsageError
from .estimate.running import WindowMedian
from .identity import VehicleIdentity

log = logging.getLogger(__name__)

STEADY_WINDOW_S = 10.0
AIRFRAME_SIGMA = 0.15
MIN_SIGMA = 0.02
MIN_BASELINE_S = 5.0  # of steady estimates, i.e. after the first window of each segment
OUTLIER_LOE = 0.2  # a baseline flight's motor this far below the strongest is a fault (baseline_outlier)
# what a baseline file may hold (Baseline.from_json, parse_baseline_json): a file is ~1 kB, 3 levels deep
MAX_BASELINE_BYTES = 1 << 20
MAX_BASELINE_DEPTH = 16
# plausible per-motor values: a healthy flight's steady raw LOE is within ±0.3 on the real logs
# (bench/results/real_logs.json, the rows' "baseline"), so its effectiveness 1 − loe is 0.5-1.5 at
# most; a baseline outside it would turn every flight's other motors into losses (loe 0.999999 on one
# motor: three criticals). A σ above 0.5 would keep every motor from ever being warned (0.2 + 2σ > 1);
# a healthy flight's is ≤ 0.16.
BASELINE_LOE_RANGE = (-0.5, 0.5)
MAX_BASELINE_SIGMA = 0.5
# the "mavhealth_baseline" version Baseline.to_json writes (1: without identity and outlier), and those
# Baseline.from_json reads
BASELINE_FORMAT = 2
BASELINE_FORMATS_READ = (1, 2)
_JSON_STRING = re.compile(rb'"(?:[^"\\]|\\.)*"?', re.DOTALL)  # to the end if unterminated: linear


def relative_floats(loe_raw: list[float]) -> list[float]:
    """The fast basis' relative LOE in plain floats, typed: ``clip(1 − (1 − γ), 0, 1)`` as numpy does it
    (NaN stays NaN: ``max``/``min`` keep their first argument when a comparison is false)."""
    out: list[float] = []
    g: float
    for g in loe_raw:
        out.append(min(max(1.0 - (1.0 - g), 0.0), 1.0))
    return out


def relative_loe_list(loe_raw: list[float], base_loe=None, to_strongest: bool = True) -> list[float]:
    """:func:`relative_loe` of one step's LOE as plain floats: the fast basis on a known vehicle (no
    baseline, not to the strongest), every step, in plain floats (:func:`relative_floats`, the same two
    operations); the others through the array formula."""
    if base_loe is None and not to_strongest:
        return relative_floats(loe_raw)
    return relative_loe(np.array(loe_raw), base_loe, to_strongest).tolist()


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


def confirmed_critical(fast_loe, fast_std, at_top, critical: float, sigma_k: float) -> np.ndarray:
    """Per motor: the fast estimate is confidently critical (LOE − k·σ ≥ ``critical``) while the output
    is at its top — the controller asks all it has of a motor that does not deliver."""
    fast_loe = np.asarray(fast_loe, dtype=float)
    low = fast_loe - sigma_k * np.asarray(fast_std, dtype=float)
    return (low >= critical) & np.asarray(at_top, dtype=bool)


def steady_judgement(t_s: float, steady_loe, steady_std, fast_loe, fast_std, at_top, hold_until,
                     critical: float, sigma_k: float, window_s: float):
    """What the health levels are judged on, per motor, on the steady basis → (loe, std, hold_until,
    confirmed).

    The steady LOE and σ (``steady_loe`` None: the window is not full yet → NaN, which holds a level);
    but the fast LOE and σ for a motor confirmed critical — fast LOE − k·σ ≥ ``critical`` while its
    output is at the top. The steady median cannot speak about a change until its window has covered
    it, so a motor confirmed critical is held (NaN) until ``window_s`` after its last confirmation
    instead of being let fall on a median still made of the time before. ``confirmed``: the motors
    confirmed critical at this step (:func:`confirmed_critical`)."""
    fast_loe = np.asarray(fast_loe, dtype=float)
    fast_std = np.asarray(fast_std, dtype=float)
    if steady_loe is None:
        loe, std = np.full_like(fast_loe, np.nan), np.full_like(fast_loe, np.nan)
    else:
        loe = np.array(steady_loe, dtype=float)
        std = np.broadcast_to(np.asarray(steady_std, dtype=float), loe.shape).copy()
    confirmed = confirmed_critical(fast_loe, fast_std, at_top, critical, sigma_k)
    loe[confirmed], std[confirmed] = fast_loe[confirmed], fast_std[confirmed]
    hold_until = np.where(confirmed, t_s + window_s, hold_until)
    hold = ~confirmed & (t_s < hold_until)
    loe[hold], std[hold] = np.nan, np.nan
    return loe, std, hold_until, confirmed


class SteadyWindow:
    """Median raw LOE over the last ``window_s`` of one airborne segment; None until the segment has
    lasted that long (the first seconds after take-off are the filter converging and the pilot
    trimming, not the vehicle's steady state)."""

    def __init__(self, window_s: float = STEADY_WINDOW_S):
        self.window_s = window_s
        self._medians: list[WindowMedian] = []  # one per motor, made at the first push
        self._start_s: float | None = None
        self.value: np.ndarray | None = None

    def reset(self) -> None:
        for m in self._medians:
            m.clear()
        self._start_s = None
        self.value = None

    def push(self, t_s: float, loe_raw) -> np.ndarray | None:
        if self._start_s is None:
            self._start_s = t_s
        if len(self._medians) != len(loe_raw):
            self._medians = [WindowMedian(self.window_s) for _ in range(len(loe_raw))]
        for m, v in zip(self._medians, loe_raw, strict=True):
            m.push(t_s, v)
        if t_s - self._start_s < self.window_s - 1e-9:
            self.value = None
        else:
            self.value = np.array([m.median() for m in self._medians])
        return self.value


# mypyc: a plain Python class (read from a file: its own checks, not mypyc's, refuse bad values)
@mypyc_attr(native_class=False)
@dataclass(frozen=True)
class Baseline:
    """A healthy flight of the same vehicle: its steady raw LOE per motor (the reference) and the σ of a
    steady estimate on this vehicle (the RMS of that flight's own window estimates, made relative to
    the reference — the truth there is 0 on every motor); ``identity``, what identifies the vehicle it
    was flown by (:mod:`mavhealth.identity`; None: a format-1 file, which did not store it, so a flight
    cannot be checked against it); ``outlier``, what its maker accepted with ``allow_outlier`` ("" if
    nothing stood out)."""

    loe: tuple[float, ...]
    sigma: tuple[float, ...]
    windows: int
    source: str = ""
    vehicle: str = ""  # the profile the baseline flight was modelled with ("" : not checked)
    window_s: float = STEADY_WINDOW_S  # the steady window it was measured with
    identity: VehicleIdentity | None = None
    outlier: str = ""

    def to_json(self) -> dict:
        return {"mavhealth_baseline": BASELINE_FORMAT, "source": self.source, "vehicle": self.vehicle,
                "window_s": self.window_s, "windows": self.windows, "loe": list(self.loe),
                "sigma": list(self.sigma),
                "identity": self.identity.to_json() if self.identity is not None else None,
                "accepted_outlier": self.outlier}

    @classmethod
    def from_json(cls, d, name: str = "") -> Baseline:
        """A baseline saved by :meth:`to_json`; anything else is refused naming the field. A format-1 file
        (no identity), or one whose identity is null, is read with a warning that it cannot be checked to
        be of the flight's vehicle."""
        def bad(field: str, expected: str, got) -> InputError:
            return InputError(f"baseline {name}: {field}: expected {expected}, got {got!r}"[:300])

        version = d.get("mavhealth_baseline") if isinstance(d, dict) else None
        if not isinstance(d, dict) or isinstance(version, bool) or version not in BASELINE_FORMATS_READ:
            raise bad("mavhealth_baseline", f"{' or '.join(map(str, BASELINE_FORMATS_READ))} (a file "
                      "written by 'mavhealth baseline')",
                      version if isinstance(d, dict) else type(d).__name__)
        loe: Any  # the file's values: lists of numbers once checked below
        sigma: Any
        loe, sigma = d.get("loe"), d.get("sigma")
        for field, v in (("loe", loe), ("sigma", sigma)):
            if not (isinstance(v, list) and 1 <= len(v) <= 16 and all(
                    isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) for x in v)):
                raise bad(field, "a list of 1-16 finite numbers", v)
        if len(loe) != len(sigma):
            raise bad("sigma", f"{len(loe)} values, one per motor as in loe", sigma)
        if not all(-1.0 <= x < 1.0 for x in loe):
            raise bad("loe", "values in [-1, 1)", loe)
        lo, hi = BASELINE_LOE_RANGE
        for i, x in enumerate(loe):
            if not lo <= x <= hi:
                raise bad(f"loe[{i}] (motor {i + 1})", f"a healthy flight's steady raw LOE, in "
                          f"[{lo:g}, {hi:g}] (effectiveness 1 − loe of {1 - hi:g}-{1 - lo:g}; healthy "
                          "flights are within ±0.3)", x)
        if not all(x > 0 for x in sigma):
            raise bad("sigma", "values > 0", sigma)
        for i, x in enumerate(sigma):
            if x > MAX_BASELINE_SIGMA:
                raise bad(f"sigma[{i}] (motor {i + 1})", f"at most {MAX_BASELINE_SIGMA:g} (a healthy "
                          "flight's is ≤ 0.16; a larger σ keeps that motor from ever being warned)", x)
        window_s, windows = d.get("window_s"), d.get("windows")
        if not (isinstance(window_s, int | float) and math.isfinite(window_s) and window_s > 0):
            raise bad("window_s", "a number of seconds > 0", window_s)
        if not (isinstance(windows, int) and windows > 0):
            raise bad("windows", "a count > 0", windows)
        for field in ("source", "vehicle", "accepted_outlier"):
            if not isinstance(d.get(field, ""), str):
                raise bad(field, "a string", d.get(field))
        identity = None
        if version > 1 and d.get("identity") is not None:
            if not isinstance(d.get("identity"), dict):
                raise bad("identity", "an object (what identifies the vehicle) or null", d.get("identity"))
            identity = VehicleIdentity.from_json(d["identity"], name)
            if identity.motors is not None and identity.motors != len(loe):
                raise bad("identity.motors", f"{len(loe)}, one per value of loe", identity.motors)
        else:
            log.warning("baseline %s: a %s which does not say which vehicle it was made on: a flight "
                        "cannot be checked against it (remake it with 'mavhealth baseline')", name,
                        "format-1 file," if version == 1 else "file")
        return cls(tuple(float(x) for x in loe), tuple(float(x) for x in sigma), windows,
                   d.get("source", "") or name, d.get("vehicle", ""), float(window_s), identity,
                   d.get("accepted_outlier", "") if version > 1 else "")

    @classmethod
    def from_bytes(cls, data: bytes, name: str = "") -> Baseline:
        """A baseline from the bytes of its file (:func:`parse_baseline_json`, then :meth:`from_json`)."""
        return cls.from_json(parse_baseline_json(data, name), name)

    @classmethod
    def from_windows(cls, windows, source: str = "", span_s: float | None = None, spread: str = "rms",
                     window_s: float = STEADY_WINDOW_S, vehicle: str = "",
                     identity: VehicleIdentity | None = None, allow_outlier: bool = False,
                     outlier_loe: float = OUTLIER_LOE) -> Baseline:
        """``windows``: the steady estimates of the healthy flight, ``span_s`` the flight time they cover
        (at least ``MIN_BASELINE_S``; None: not checked). ``spread``: "rms" (the default: the truth is 0,
        so the RMS is the error) or "std" (about the mean, smaller; for the sensitivity rows of
        bench/real_logs.py). A flight in which one motor stands out is refused (:func:`baseline_outlier`)
        unless ``allow_outlier``, which keeps it with a warning and says so in ``outlier``."""
        if spread not in ("rms", "std"):
            raise UsageError(f"spread: rms or std, not {spread!r}")
        w = np.asarray(windows, dtype=float)
        if w.ndim != 2 or len(w) < 10 or (span_s is not None and span_s < MIN_BASELINE_S):
            raise InputError(f"baseline {source}: only {0 if w.ndim != 2 else len(w)} steady estimates"
                             + (f" over {span_s:.1f} s" if span_s is not None else "") + "; a baseline needs "
                             f"a healthy flight of at least {window_s + MIN_BASELINE_S:g} s without landing")
        ref = np.median(w, axis=0)
        outlier = baseline_outlier(ref, outlier_loe)
        if outlier and not allow_outlier:
            raise InputError(f"baseline {source}: {outlier}; a baseline must be a healthy flight (a fault "
                             "in it would be taken as normal and hidden) — use a flight without the fault, "
                             "or accept it on purpose (allow_outlier, --accept-outlier)")
        if outlier:
            outlier = f"{outlier}, accepted on purpose (--accept-outlier): a loss there is hidden"
            log.warning("baseline %s: %s", source, outlier)
        rel = relative_loe(w, ref)
        err = np.sqrt(np.mean(rel ** 2, axis=0)) if spread == "rms" else np.std(rel, axis=0)
        sigma = np.maximum(err, MIN_SIGMA)
        return cls(tuple(float(v) for v in ref), tuple(float(v) for v in sigma), len(w), source, vehicle,
                   float(window_s), identity, outlier)


def parse_baseline_json(data: bytes, name: str = "") -> object:
    """The JSON value of a baseline file's bytes, bounded: at most ``MAX_BASELINE_BYTES`` and
    ``MAX_BASELINE_DEPTH`` levels of nesting (checked on the bytes before parsing: a deeply nested file
    would otherwise exhaust the parser's recursion), UTF-8 with or without a byte-order mark. Anything
    else — empty, not UTF-8, not JSON — is one :class:`InputError` line naming the file."""
    where = f"baseline {name}"
    if len(data) > MAX_BASELINE_BYTES:
        raise InputError(f"{where}: {len(data)} bytes, more than the {MAX_BASELINE_BYTES} a baseline file "
                         "may have (one written by 'mavhealth baseline' is about 1 kB)")
    if not data.strip():
        raise InputError(f"{where}: the file is empty{' (only whitespace)' if data else ''}: expected a "
                         "baseline written by 'mavhealth baseline'")
    if data[:2] in (b"\xff\xfe", b"\xfe\xff"):
        raise InputError(f"{where}: UTF-16 text: expected UTF-8 (as 'mavhealth baseline' writes)")
    depth = _json_depth(data)
    if depth > MAX_BASELINE_DEPTH:
        raise InputError(f"{where}: nested {depth} levels deep, more than the {MAX_BASELINE_DEPTH} a "
                         "baseline file may have (one written by 'mavhealth baseline' has 3)")
    try:
        text = data.decode("utf-8-sig")  # a byte-order mark (an editor's) is allowed and dropped
    except UnicodeDecodeError as exc:
        raise InputError(f"{where}: not UTF-8 text (byte {exc.start}): not a baseline file") from None
    try:
        return json.loads(text)
    except RecursionError:  # the depth check should have caught it; never a traceback all the same
        raise InputError(f"{where}: nested too deeply to be a baseline file") from None
    except ValueError as exc:  # JSONDecodeError, or an integer of more digits than Python converts
        raise InputError(f"{where}: not a readable baseline file: {str(exc)[:200]}") from None


def _json_depth(data: bytes) -> int:
    """The deepest nesting of ``[`` / ``{`` in JSON bytes, brackets inside strings not counted (an
    unterminated string runs to the end: the file is refused by the parser then)."""
    stripped = _JSON_STRING.sub(b"", data)
    b = np.frombuffer(stripped, dtype=np.uint8)
    step = (np.isin(b, (0x5B, 0x7B)).astype(np.int64) - np.isin(b, (0x5D, 0x7D)).astype(np.int64))
    return int(np.cumsum(step).max(initial=0))


def baseline_outlier(ref_loe, outlier_loe: float = OUTLIER_LOE) -> str:
    """Why a baseline flight's steady raw LOE ``ref_loe`` (per motor) is not a healthy flight's, or "".

    The rule: a motor whose steady LOE relative to the strongest motor (:func:`relative_loe`, what the
    steady basis reports for that flight without a baseline) exceeds ``outlier_loe``, the warning level
    (0.2 by default: the level a calibrated vehicle, σ → 0, is warned at). Not the uncalibrated
    warning bar 0.2 + 2 × ``AIRFRAME_SIGMA`` = 0.5: that bar allows for the airframe spread the baseline
    is there to measure, and the 25 mm cut never reaches it. Measured (the median of each flight's 10 s
    window estimates, ``python -m sitl_stub --fast`` flights replayed with their own profile and with
    the one built from their parameters, and the real logs in ../shared/data/real):

    ====================================================  =========================  ==========
    flight                                                largest LOE vs strongest   rule
    ====================================================  =========================  ==========
    simulator, fault-free (13 flights, 18 replays: box     0.000-0.001                kept
    10/50 Hz, hover, take-off-hover-land; quad and hexa)
    rrc_ftc good prop, hover / straight line               0.147 (motor 3) / 0.063    kept
    erlerobot erlebrain APM 7 (healthy)                    0.061                      kept
    rrc_ftc 20 mm cut, hover / straight line               0.150 / 0.247 (motor 1)    kept / refused
    rrc_ftc 25 mm cut, hover / straight line               0.238 / 0.314 (motor 1)    refused
    rrc_ftc 5 mm / 10 mm cut, hover                        0.239 / 0.281 (motor 4)    refused
    rrc_ftc 5 mm / 10 mm cut, straight line                0.137 / 0.272 (motor 4)    kept / refused
    simulator, one motor stepped to LOE s at 5 s           s (0.15, 0.2 = the bar:    from 0.25
      (quad 10/50 Hz; s = 0.15, 0.2, 0.25, 0.35)           kept; 0.25, 0.35: refused)
    simulator hexa, motor 4 at 0.35                        0.35                       refused
    ArduPilot SITL quad-x_m1, RflyMAD TestCase_1_1         0.000 / 0.002              kept
      (a motor lost late in the flight; see the limits)
    ====================================================  =========================  ==========

    So the healthy flights pass with a margin of 0.05 (the hover, whose motor 4 and 3 wander most) to
    0.14, and a loss of more than the warning level is caught on the simulator exactly and on the real
    quad from the 25 mm cut (and the 20 mm one on the straight line). Its limits: a loss below the
    warning level passes (the 20 mm hover, 0.15); only the flight's median is judged, so a fault over
    less than half of the baseline flight passes too (it inflates that motor's σ instead); the 5 and
    10 mm hovers are refused on motor 4, not on the cut motor 1."""
    rel = relative_loe(np.asarray(ref_loe, dtype=float))
    worst = int(np.argmax(rel))
    if rel[worst] <= outlier_loe:
        return ""
    others = ", ".join(f"{v:.2f}" for i, v in enumerate(rel) if i != worst)
    return (f"motor {worst + 1} stands out: its steady LOE is {rel[worst]:.2f} relative to the strongest "
            f"motor (the others {others}), more than the warning level {outlier_loe:g}")
