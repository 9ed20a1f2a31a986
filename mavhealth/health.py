"""LOE → per-motor health levels and alerts.

Levels ok < warning < critical. A motor **rises** to a level when its estimate is confidently above the
threshold — LOE − k·σ ≥ threshold, with σ the filter's standard deviation — continuously for
``persistence_s``; it **falls** back when LOE < threshold − ``hysteresis`` for ``persistence_s``. So noise
cannot flap an alert. Each change is an :class:`~mavhealth.events.Alert`; at most one per motor per
``min_interval_s`` (5 s) unless the level rises (a worsening is never held back; a recovery inside the
interval is announced when the interval has passed, if it still holds).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import ClassVar

from mypy_extensions import mypyc_attr

from .errors import ConfigError, UsageError
from .events import LEVELS, Alert
from .plain import float_list, read_floats

STATUSTEXT_MAX = 50


# mypyc: a plain Python class (built from user input: its own checks, not mypyc's, refuse bad values)
@mypyc_attr(native_class=False)
@dataclass(frozen=True)
class HealthConfig:
    warning: float = 0.2
    critical: float = 0.5
    hysteresis: float = 0.05
    persistence_s: float = 0.2
    min_interval_s: float = 5.0
    sigma_k: float = 2.0

    def __post_init__(self) -> None:
        if not 0.0 < self.warning < self.critical <= 1.0:
            raise ConfigError("warning/critical", "0 < warning < critical <= 1",
                              (self.warning, self.critical))
        if not 0.0 <= self.hysteresis < self.warning:
            raise ConfigError("hysteresis", f"0 <= hysteresis < warning ({self.warning})", self.hysteresis)
        for name in ("persistence_s", "min_interval_s", "sigma_k"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ConfigError(name, "a finite number >= 0", v)

    def threshold(self, level: int) -> float:
        return (0.0, self.warning, self.critical)[level]


def alert_text(motor: int, loe: float, level: str) -> str:
    text = f"Motor {motor} LOE {loe:.2f} {level.upper()}"
    if len(text) > STATUSTEXT_MAX:
        raise UsageError(f"STATUSTEXT longer than {STATUSTEXT_MAX} characters: {text!r}")
    return text


class _MotorHealth:
    def __init__(self) -> None:
        self.level = 0
        self.candidate = 0
        self.since_s = -math.inf
        self.announced = 0  # the level last announced
        self.last_sent_s = -math.inf


class HealthTracker:
    """``update(t_s, loe, loe_std)`` → the alerts this step raises. A NaN LOE or σ holds that motor's
    level (no evidence this step)."""

    def __init__(self, n_motors: int, config: HealthConfig | None = None):
        cfg = self.cfg = config or HealthConfig()
        self.motors = [_MotorHealth() for _ in range(n_motors)]
        # what update() reads of the (frozen) configuration every step, read once
        self._k: float = cfg.sigma_k
        self._warning: float = cfg.warning
        self._persistence: float = cfg.persistence_s - 1e-9
        self._interval: float = cfg.min_interval_s - 1e-9
        self._thresholds: list[float] = [cfg.threshold(level) for level in range(3)]
        self._hysteresis: float = cfg.hysteresis

    def levels(self) -> list[str]:
        return [LEVELS[m.level] for m in self.motors]

    def update(self, t_s: float, loe, loe_std, rise_to=None) -> list[Alert]:
        """``rise_to``: per motor, the highest level this step's evidence may raise it to (None: any);
        a motor already above it is not lowered by that, only by its LOE falling."""
        out: list[Alert] = []
        g_l = read_floats(loe)  # read only: lists of floats as they are
        s_l = read_floats(loe_std)
        k, warning, persistence, interval = self._k, self._warning, self._persistence, self._interval
        motors = self.motors
        if not len(motors) == len(g_l) == len(s_l):
            raise ValueError(f"HealthTracker.update: {len(motors)} motors, {len(g_l)} LOE, {len(s_l)} σ")
        i: int
        for i in range(len(motors)):
            m, g, s = motors[i], g_l[i], s_l[i]
            # _target inlined (every step, every motor): the common step is a healthy motor staying so
            level = m.level
            if not (g - g == 0.0 and s - s == 0.0):  # NaN or inf: no evidence this step, hold
                target = level
            elif level == 0 and g - k * s < warning:  # not confidently above the warning: stays ok
                target = 0
            else:
                target = self._target(level, g, s, 2 if rise_to is None else int(rise_to[i]))
            if target != m.candidate:
                m.candidate, m.since_s = target, t_s
            if m.candidate != m.level and t_s - m.since_s >= persistence:
                m.level = m.candidate
            if m.level != m.announced and (m.level > m.announced or t_s - m.last_sent_s >= interval):
                m.announced, m.last_sent_s = m.level, t_s
                name = LEVELS[m.level]
                out.append(Alert(t_s, i + 1, name, g, alert_text(i + 1, g, name)))
        return out

    def _target(self, level: int, loe: float, std: float, rise_to: int = 2) -> int:
        if not (math.isfinite(loe) and math.isfinite(std)):
            return level  # no evidence this step: hold
        thresholds = self._thresholds  # cfg.threshold(level), read once
        low = loe - self._k * std
        target = level
        while target < min(2, rise_to) and low >= thresholds[target + 1]:  # rise, confidently
            target += 1
        if target == level:
            while target > 0 and loe < thresholds[target] - self._hysteresis:  # fall, with hysteresis
                target -= 1
        return target


class OutputAnomalies:
    """Actuator failures the LOE cannot show: a motor whose output, while airborne, sits at the bottom
    of its range, sticks at the top, or freezes while the others do not. A motor commanded to zero has
    no effectiveness left to lose, so its LOE says nothing; this looks at the outputs themselves.

    - bottom ("OUTPUT AT MIN"), two ways: the PWM at the output's floor (≤ ``floor_us`` + 10 µs: below
      the armed idle, which a flying autopilot never commands to a working motor — a motor switched
      off) for ``bottom_s``; or a thrust fraction ≤ 1 % — the bottom of the controller's own range —
      while every other motor is above it, for ``min_s`` (1 s, as the top). The controller drives a
      working motor to its minimum for a moment to recover from a disturbance (a 2014 Erle flight: 0.3
      s at THR_MIN just before it tipped over), so its own minimum needs as long as its maximum;
    - top: ≥ 98 % for ``top_s`` while every other motor is below it;
    - frozen: exactly the same PWM for ``frozen_s`` (and at least ``frozen_samples`` outputs) while
      the controller's demand kept moving throughout that time: every other motor inside its range
      changed its PWM in at least half of the sample intervals, and one of them spans more than
      ``moving_us``. A working controller's demand carries broadband noise (sensors, vibration, gusts)
      into every motor through the mixer, so a working motor moves with the others; a flat command is
      not a frozen output — in a still hover every motor sits at the same integer PWM for seconds, and
      when the others then jump (a fault on one of them) a demand along the diagonal through this motor
      leaves it still. "The others spanned 20 µs somewhere in the last second" is not enough: that
      named a healthy motor frozen 0.04 s after another motor's fault. Nor is a PWM at the highest
      value any output has reached since the detector was reset: that is an output saturated at a
      ceiling the log does not state (ArduCopter 3.3 caps its outputs at MOT_TCRV_MAXPCT; a 2014 Erle
      flight sat at 1944 µs, below the curve's top).

    ``update(t_s, pwm_us, fraction, explained)`` takes each new SERVO_OUTPUT_RAW while airborne and
    returns the alerts (level critical, LOE NaN), one per motor and kind until the condition clears,
    and not again within ``min_interval_s`` (a motor saturating on and off is one alert, not many).
    ``explained`` marks motors whose low output is the controller's own answer to another motor's loss
    (a motor that lost its thrust makes the vehicle fall towards it; the controller turns the opposite
    motor down to its floor): their bottom rule does not fire while it holds.
    """

    WORDS: ClassVar[dict[str, str]] = {"floor": "OUTPUT AT MIN", "bottom": "OUTPUT AT MIN",
                                       "top": "OUTPUT AT MAX", "frozen": "OUTPUT FROZEN"}

    def __init__(self, n_motors: int, bottom_s: float = 0.3, top_s: float = 1.0, frozen_s: float = 1.0,
                 bottom_fraction: float = 0.01, top_fraction: float = 0.98, moving_us: float = 20.0,
                 floor_us: float | None = None, min_interval_s: float = 5.0, frozen_samples: int = 5,
                 min_s: float = 1.0):
        self.n = n_motors
        self.floor_us = floor_us
        self.min_interval_s = min_interval_s
        self._last_sent = [dict.fromkeys(self.WORDS, -math.inf) for _ in range(n_motors)]
        self.hold = {"floor": bottom_s, "bottom": min_s, "top": top_s, "frozen": frozen_s}
        self.bottom_fraction, self.top_fraction, self.moving_us = bottom_fraction, top_fraction, moving_us
        self.frozen_samples = frozen_samples
        self.reset()

    # floor, bottom, top, frozen: the order each frame's conditions are handled in
    KINDS: ClassVar[tuple[str, ...]] = tuple(WORDS)

    def reset(self) -> None:
        n = self.n
        self._since: list[list[float | None]] = [[None] * 4 for _ in range(n)]  # per motor, per KINDS
        # the last frozen_s of outputs: (t_s, PWM per motor, changed since the previous frame per motor);
        # _changes[i] counts the frames after the first whose motor-i PWM differs from the one before
        self._window: deque = deque()
        self._changes = [0] * n
        self.active: list[set[str]] = [set() for _ in range(n)]
        self._ceiling_us = -math.inf  # the highest PWM any output has reached since the reset

    def ends(self, frac: list[float]) -> tuple[list[bool], list[bool]]:
        """Per motor, of a frame's thrust fractions (plain floats): ``(at the bottom of its range — no
        thrust to speak of —, at its top)``; NaN is neither, as numpy compares it."""
        bottom_f: float = self.bottom_fraction
        top_f: float = self.top_fraction
        return [f <= bottom_f for f in frac], [f >= top_f for f in frac]

    def update(self, t_s: float, pwm_us, fraction, explained=None) -> list[Alert]:
        # plain floats, typed (compiled, mavhealth/_native.py: unboxed): a frame is 4-8 motors, where
        # numpy's per-call cost was most of the work
        n: int = self.n
        pwm = float_list(pwm_us)  # a copy: the window keeps it
        frac = read_floats(fraction)  # read only
        expl: list[bool] = [False] * n if explained is None else [bool(e) for e in explained]
        win, changes = self._window, self._changes
        i: int
        changed: list[bool]
        if win:
            prev: list[float] = win[-1][1]
            changed = [pwm[i] != prev[i] for i in range(n)]
            for i in range(n):
                if changed[i]:
                    changes[i] += 1
        else:
            changed = [False] * n
        win.append((t_s, pwm, changed))
        hold_frozen: float = self.hold["frozen"]
        while win[0][0] < t_s - hold_frozen - 1e-6:  # keeps the samples of the last frozen_s, both ends
            win.popleft()
            head_changed: list[bool] = win[0][2]  # the pair (popped, new head) leaves the window
            for i in range(n):
                if head_changed[i]:
                    changes[i] -= 1
        first_s: float = win[0][0]
        span_s = t_s - first_s
        bottom, top = self.ends(frac)
        top_pwm = pwm[0]  # max(pwm), as the builtin compares: a later value replaces only if greater
        for i in range(1, n):
            if pwm[i] > top_pwm:
                top_pwm = pwm[i]
        ceiling: float = self._ceiling_us
        if top_pwm > ceiling:
            ceiling = self._ceiling_us = top_pwm
        inside: list[bool] = [not top[i] and not bottom[i] and pwm[i] < ceiling for i in range(n)]
        pairs: int = len(win) - 1
        long_enough = span_s >= hold_frozen - 1e-6 and len(win) >= self.frozen_samples
        n_top, n_bottom = 0, 0
        for i in range(n):
            n_top += top[i]
            n_bottom += bottom[i]
        floor_us = self.floor_us
        ranges: list[float] | None = None  # each motor's PWM span over the window (for a frozen candidate)
        out: list[Alert] = []
        for i in range(n):
            c_floor = not expl[i] and floor_us is not None and pwm[i] <= floor_us + 10.0
            c_bottom = not expl[i] and bottom[i] and n_bottom == 1 and "floor" not in self.active[i]
            c_top = top[i] and n_top == 1
            c_frozen = False
            if long_enough and changes[i] == 0 and inside[i]:  # no change in the window: its span is 0
                if ranges is None:
                    ranges = self._ranges(n)
                others_inside = [j for j in range(n) if j != i and inside[j]]
                c_frozen = (max(ranges[j] for j in range(n) if j != i) > self.moving_us
                            and all(changes[j] / pairs >= 0.5 for j in others_inside)
                            and bool(others_inside))  # else: bottom / top
            since = self._since[i]
            if not (c_floor or c_bottom or c_top or c_frozen) and not self.active[i] \
                    and since[0] is None and since[1] is None and since[2] is None and since[3] is None:
                continue  # nothing holds, nothing pending: the common frame
            conds = (c_floor, c_bottom, c_top, c_frozen)
            for k, (kind, on) in enumerate(zip(self.KINDS, conds, strict=True)):
                if kind == "frozen":  # the window already spans the hold time
                    since[k] = t_s - self.hold[kind] if on else None
                else:
                    since[k] = (since[k] if since[k] is not None else t_s) if on else None
                since_k = since[k]
                due = since_k is not None and t_s - since_k >= self.hold[kind] - 1e-9
                if due and kind not in self.active[i]:
                    self.active[i].add(kind)
                    if t_s - self._last_sent[i][kind] >= self.min_interval_s - 1e-9:  # else: said just now
                        self._last_sent[i][kind] = t_s
                        text = f"Motor {i + 1} {self.WORDS[kind]}"
                        out.append(Alert(t_s, i + 1, "critical", math.nan, text))
                elif since[k] is None:
                    self.active[i].discard(kind)
        return out

    def _ranges(self, n: int) -> list[float]:
        """Each motor's PWM span over the window."""
        first: list[float] = self._window[0][1]
        lo, hi = list(first), list(first)  # then as min() and max() compare
        for _, p, _ in self._window:
            pwm: list[float] = p
            for j in range(n):
                v = pwm[j]
                if v < lo[j]:
                    lo[j] = v
                if v > hi[j]:
                    hi[j] = v
        return [hi[j] - lo[j] for j in range(n)]
