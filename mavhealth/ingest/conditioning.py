"""The vehicle's SERVO_OUTPUT_RAW made fit to align: its wrapping time unwrapped, an output the
vehicle cannot have sent dropped, an output that jumps alone held. Each is counted for the summary.

What the outputs' range is comes from the vehicle (``vehicle.profile``, ``vehicle.thrust_curve()``,
``vehicle.armed``), asked at the moment a check needs it.
"""

from __future__ import annotations

import logging
from dataclasses import replace
from typing import TYPE_CHECKING, Final

from .records import ServoOutput

if TYPE_CHECKING:  # typed for the compiled build's direct calls (the vehicle is the monitor's layer)
    from .align import Aligner

log = logging.getLogger(__name__)
UINT32_US: Final = 1 << 32  # SERVO_OUTPUT_RAW.time_usec is a uint32: it wraps after 4,294.97 s of uptime
# one output jumping alone (see OutputConditioner.deglitched): by more than this, and this many times
# any other output's change in the same frame, held for at most this long
GLITCH_US: Final = 200.0
GLITCH_RATIO: Final = 3.0
GLITCH_HOLD_S: Final = 0.5
PWM_MARGIN_US: Final = 150.0  # a PWM further than this outside the output's range is not one the vehicle sent


class OutputConditioner:
    """``unwrapped``, ``plausible``, ``deglitched`` in that order on each output frame of the vehicle.
    ``motor_pwm(s)`` / ``motor_channels`` come from the aligner (each motor's PWM in a frame)."""

    def __init__(self, aligner: Aligner, vehicle, gap_s: float):
        self._aligner = aligner
        self._vehicle = vehicle
        self.gap_s = gap_s
        self.bad_pwm = 0  # frames dropped as impossible
        self.glitches = 0  # outputs that jumped alone and were held
        self.restamped = 0  # frames whose own time stood still, timed by arrival
        self._raw_us: int | None = None
        self._glitch: dict | None = None

    def unwrapped(self, s: ServoOutput, last_att_ms: int | None) -> ServoOutput:
        """SERVO_OUTPUT_RAW.time_usec is a uint32 and wraps after 71.6 minutes of uptime: unwrapped
        against the latest ATTITUDE time (a uint32 of ms), to the nearest multiple of 2³² µs. Times
        past 2³² µs (a DataFlash TimeUS) are not wrapped and stay as they are."""
        if last_att_ms is None:
            return s
        raw, last_raw = s.t_boot_us, self._raw_us
        self._raw_us = raw
        att_us = last_att_ms * 1000
        if last_raw is not None and raw <= last_raw and att_us - raw > self.gap_s * 1e6:
            # its time stopped advancing (stuck at 0 on a broken link) while ATTITUDE goes on: timed by
            # arrival, the latest ATTITUDE's time, instead of being dropped as old (a stale PWM held)
            self.restamped += 1
            if self.restamped == 1:
                log.warning("SERVO_OUTPUT_RAW time does not advance (%d us): timed by arrival", raw)
            return replace(s, t_boot_us=att_us)
        if raw >= UINT32_US:
            return s
        wraps = round((att_us - raw) / UINT32_US)
        return replace(s, t_boot_us=raw + wraps * UINT32_US) if wraps > 0 else s

    def plausible(self, s: ServoOutput) -> bool:
        """While armed, a motor PWM of 0 or 65535, or further than PWM_MARGIN_US outside the output's
        range, is not one the vehicle sent (a corrupt or spoofed frame): dropped and counted, never
        taken for a motor failure (all-0 frames raised four criticals)."""
        v = self._vehicle
        if s.port != 0 or not v.armed:
            return True
        values = self._aligner.motor_pwm_list(s)
        if values is None:
            return True
        lo: float
        hi: float
        if v.profile is not None:
            curve = v.thrust_curve()
            lo, hi = curve.pwm_min_us - PWM_MARGIN_US, curve.pwm_max_us + PWM_MARGIN_US
        else:
            lo, hi = 800.0, 2200.0
        x: float
        for x in values:  # typed (compiled: unboxed floats)
            if not (lo <= x <= hi and x != 0.0 and x != 65535.0):
                break
        else:
            return True
        self.bad_pwm += 1
        if self.bad_pwm == 1:
            log.warning("SERVO_OUTPUT_RAW with motor PWM %s outside %.0f-%.0f us: dropped as bad input",
                        [int(p) for p in values], lo, hi)
        return False

    def deglitched(self, s: ServoOutput) -> ServoOutput:
        """An output that jumps alone is held at its last value for up to ``GLITCH_HOLD_S``.

        A controller moves its motors together: a torque or thrust demand reaches every motor through
        the mixer, and a motor that loses thrust is answered by its opposite going down as it goes up.
        One motor jumping by more than ``GLITCH_US`` and ``GLITCH_RATIO`` times the largest change of
        any other in the same frame is not a command the mixer produced (a corrupt or spoofed frame,
        or a spike in the log): taken at face value, 5 % of single-frame spikes gave 7-11 warnings on
        all four motors, and 0.3 s of one motor at 2000 µs a critical. A new level that stays longer
        than the hold is taken, so a real change is only delayed; a motor sent to the output's floor
        (switched off) is taken at once. Counted in ``glitches``."""
        v = self._vehicle
        if s.port != 0 or not v.armed:
            self._glitch = None
            return s
        frame = self._aligner.motor_pwm_list(s)
        if frame is None:
            return s
        t_s = s.t_boot_us / 1e6
        # plain floats, typed (numpy's per-call cost on a frame of four was most of the work)
        pwm: list[float] = list(frame)
        g = self._glitch
        if g is None or len(g["pwm"]) != len(pwm):
            self._glitch = {"pwm": pwm, "since": None}
            return s
        held: list[float] = g["pwm"]
        i: int
        for i in range(len(pwm)):  # the change against the last accepted (PWMs: integers, never NaN)
            if abs(pwm[i] - held[i]) > GLITCH_US:
                break
        else:  # none jumped alone (that needs more than GLITCH_US): the common frame
            g["pwm"], g["since"] = pwm, None
            return s
        jump = [abs(a - b) for a, b in zip(pwm, held, strict=True)]
        out = list(pwm)
        # the largest change of the others: the largest of all, or the second largest for the largest
        order = sorted(range(len(jump)), key=jump.__getitem__, reverse=True)
        first, second = jump[order[0]], (jump[order[1]] if len(jump) > 1 else 0.0)
        floor_us = v.thrust_curve().pwm_min_us if v.profile is not None else None
        for i in range(len(pwm)):
            if floor_us is not None and pwm[i] <= floor_us + 10.0:
                continue  # to the output's floor: how an autopilot switches a motor off, taken at once
            others_max = max(second if i == order[0] else first, 0.0)
            alone = jump[i] > max(GLITCH_US, GLITCH_RATIO * others_max)
            if alone and (g["since"] is None or t_s - g["since"] <= GLITCH_HOLD_S):
                if g["since"] is None:
                    g["since"] = t_s
                    self.glitches += 1
                out[i] = held[i]
        g["pwm"] = out
        if out == pwm:
            g["since"] = None
            return s
        values = list(s.pwm_us)
        for i, c in enumerate(self._aligner.motor_channels):
            values[c] = int(out[i])
        return replace(s, pwm_us=tuple(values))

    def notes(self) -> list[str]:
        """What was done to the outputs, for the summary."""
        out = []
        if self.glitches:
            out.append(f"{self.glitches} times one motor's PWM jumped alone by more than {GLITCH_US:g} µs "
                       "(not a command the mixer produces): held at its last value for up to "
                       f"{GLITCH_HOLD_S:g} s")
        if self.restamped:
            out.append(f"{self.restamped} SERVO_OUTPUT_RAW whose time_usec did not advance were "
                       "timed by their arrival (the latest ATTITUDE's time)")
        return out

    def bad_note(self) -> list[str]:
        if not self.bad_pwm:
            return []
        return [f"{self.bad_pwm} SERVO_OUTPUT_RAW frames with a motor PWM the vehicle cannot have "
                f"sent (outside its range by more than {PWM_MARGIN_US:g} µs, 0 or 65535) were dropped"]
