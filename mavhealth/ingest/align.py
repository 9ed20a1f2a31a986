"""Time alignment: records in arrival order → filter steps on vehicle time, at the attitude rate.

The filter steps once per ATTITUDE (the fastest stream, 50 Hz by default), with

* **the latest PWM, held** (zero-order hold): the autopilot itself holds each output until the next,
  and the sample strictly before the step's end is the best estimate of what was applied during it
  that needs no future sample; interpolation would need the next SERVO_OUTPUT_RAW, i.e. 40 ms of
  latency at 25 Hz, for a signal that is piecewise constant anyway;
* **the latest local position only when it is new** (the filter's measurement mask leaves position and
  velocity out of the other steps), moved to the attitude's time with its own velocity
  (p + v·(t_att − t_pos)): holding a sample and feeding it twice would count its information twice.

Duplicates (same ``time_boot_ms``) and samples older than the last step are dropped. A jump forward by
more than ``gap_s`` (0.5 s) or back by more than ``reboot_s`` (1 s: a reboot) restarts the stream: the
next step carries ``restart=True`` and its predecessors' timing is forgotten.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from .records import Attitude, LocalPosition, ServoOutput

POS_MASK = np.array([True] * 3 + [False] * 3 + [True] * 3 + [False] * 3)
_ATTITUDE_ONLY = ~POS_MASK  # the outputs an ATTITUDE alone measures
_ALL_MEASURED = np.ones(12, dtype=bool)


class Step:
    """One filter step (read-only by convention: the aligner makes it, the monitor reads it). A native
    class, not a frozen dataclass: a frozen dataclass's generated ``__init__`` stays interpreted in a
    compiled module, one ``object.__setattr__`` per field (~10k instructions every step)."""

    def __init__(self, t_s: float, dt_s: float, y: np.ndarray, mask: np.ndarray, pwm_us: list[float],
                 restart: bool, measured: int) -> None:
        self.t_s = t_s
        self.dt_s = dt_s  # since the previous step (0 on a restart)
        self.y = y  # 12 outputs [N, E, D, φ, θ, ψ, vN, vE, vD, p, q, r]; NaN where not measured
        self.mask = mask  # which of the 12 are measured at this step
        self.pwm_us = pwm_us  # per motor, applied over the step (held; the frame's list: not to be changed)
        self.restart = restart
        self.measured = measured  # how many of the 12 are measured (mask's True count: 12, or 6: no position)

    def __repr__(self) -> str:
        return (f"Step(t_s={self.t_s!r}, dt_s={self.dt_s!r}, y={self.y!r}, mask={self.mask!r}, "
                f"pwm_us={self.pwm_us!r}, restart={self.restart!r}, measured={self.measured!r})")


class Aligner:
    """``push(record)`` → a :class:`Step` or None. ``motor_channels[i]`` is the 0-based servo channel of
    motor i + 1."""

    def __init__(self, motor_channels: list[int], gap_s: float = 0.5, reboot_s: float = 1.0):
        self.motor_channels = list(motor_channels)
        self.gap_s = gap_s
        self.reboot_s = reboot_s
        self.gaps = 0
        self.dropped = 0
        self.stale_pwm = 0  # attitude steps without an output sample in the gap_s before them
        self.reboots: list[tuple[float, float]] = []  # (last time of the old boot, first of the new), s
        self._t_last_ms: int | None = None
        self._pos: LocalPosition | None = None
        self._pos_new = False
        self._servo: list[ServoOutput] = []  # the last two, by time
        self._restart = True
        # (record, channels, its PWM as a list, as an array or None until asked): asked 2-3 times a frame
        self._pwm_of: tuple | None = None

    def set_motor_channels(self, channels: list[int]) -> None:
        self.motor_channels = list(channels)

    def push(self, rec) -> Step | None:
        if isinstance(rec, Attitude):
            return self._attitude(rec)
        if isinstance(rec, LocalPosition):
            if self._pos is None or rec.t_boot_ms > self._pos.t_boot_ms or \
                    rec.t_boot_ms < self._pos.t_boot_ms - self.reboot_s * 1000:
                self._pos = rec
                self._pos_new = True
            else:
                self.dropped += 1
        elif isinstance(rec, ServoOutput):
            if rec.port != 0:
                return None
            if self._servo and rec.t_boot_us < self._servo[-1].t_boot_us - self.reboot_s * 1e6:
                self._servo = []  # reboot
            if self._servo and rec.t_boot_us <= self._servo[-1].t_boot_us:
                self.dropped += 1
                return None
            self._servo = (self._servo + [rec])[-2:]
        return None

    def _attitude(self, a: Attitude) -> Step | None:
        t_ms = a.t_boot_ms
        restart = self._restart
        if self._t_last_ms is not None:
            if t_ms == self._t_last_ms or (t_ms < self._t_last_ms and
                                           self._t_last_ms - t_ms <= self.reboot_s * 1000):
                self.dropped += 1
                return None
            if t_ms < self._t_last_ms or t_ms - self._t_last_ms > self.gap_s * 1000:
                self.gaps += 1
                restart = True
                if t_ms < self._t_last_ms:  # reboot: older position and outputs belong to the last boot
                    self._pos, self._servo = None, []
                    self.reboots.append((self._t_last_ms / 1000.0, t_ms / 1000.0))
        pwm = self._pwm_before(t_ms * 1000)
        dt_s = 0.0 if restart or self._t_last_ms is None else (t_ms - self._t_last_ms) / 1000.0
        self._t_last_ms = t_ms
        if pwm is None:
            self._restart = True
            return None
        nan = math.nan
        p = self._pos
        if p is not None and self._pos_new and abs(t_ms - p.t_boot_ms) <= self.gap_s * 1000:
            lead_s = (t_ms - p.t_boot_ms) / 1000.0
            y = np.array((p.n_m + p.vn_m_s * lead_s, p.e_m + p.ve_m_s * lead_s, p.d_m + p.vd_m_s * lead_s,
                          a.roll_rad, a.pitch_rad, a.yaw_rad, p.vn_m_s, p.ve_m_s, p.vd_m_s,
                          a.rollspeed_rad_s, a.pitchspeed_rad_s, a.yawspeed_rad_s), dtype=float)
            mask = _ALL_MEASURED.copy()
            measured = 12
            self._pos_new = False
        else:
            y = np.array((nan, nan, nan, a.roll_rad, a.pitch_rad, a.yaw_rad, nan, nan, nan,
                          a.rollspeed_rad_s, a.pitchspeed_rad_s, a.yawspeed_rad_s), dtype=float)
            mask = _ATTITUDE_ONLY.copy()
            measured = 6
        self._restart = False
        return Step(t_ms / 1000.0, dt_s, y, mask, pwm, restart, measured)

    def _pwm_before(self, t_us: int) -> list[float] | None:
        """PWM of the latest servo sample strictly before t (else the oldest kept, if any); None when
        that sample is more than ``gap_s`` older than t — outputs that stopped (or whose time stopped
        advancing) are not held as if still applied: a SERVO time stuck at 0 held one PWM for the rest
        of a flight and hid a fault. Counted in ``stale_pwm``."""
        for s in reversed(self._servo):
            if s.t_boot_us < t_us:
                if t_us - s.t_boot_us > self.gap_s * 1e6:
                    self.stale_pwm += 1
                    return None
                return self.motor_pwm_list(s)
        return self.motor_pwm_list(self._servo[0]) if self._servo else None

    def motor_pwm(self, s: ServoOutput) -> np.ndarray | None:
        """Each motor's PWM in ``s`` (µs, float), by ``motor_channels``; None when ``s`` lacks a channel.
        The same record gives the same array (read-only: it is shared by the checks of a frame)."""
        cached = self._pwm_of
        if cached is None or cached[0] is not s or cached[1] is not self.motor_channels:
            self.motor_pwm_list(s)
            cached = self._pwm_of
            assert cached is not None  # motor_pwm_list sets it
        if cached[3] is None and cached[2] is not None:
            pwm = np.array(cached[2])
            pwm.setflags(write=False)
            self._pwm_of = cached = (cached[0], cached[1], cached[2], pwm)
        return cached[3]

    def motor_pwm_list(self, s: ServoOutput) -> list[float] | None:
        """:meth:`motor_pwm` as a list of floats (the same list for the same record: not to be changed)."""
        cached = self._pwm_of
        if cached is not None and cached[0] is s and cached[1] is self.motor_channels:
            return cached[2]
        pwm: list[float] | None
        pwm_us = s.pwm_us
        n = len(pwm_us)
        pwm = []
        for c in self.motor_channels:
            if not -n <= c < n:
                pwm = None
                break
            pwm.append(float(pwm_us[c]))
        self._pwm_of = (s, self.motor_channels, pwm, None)
        return pwm

    def notes(self) -> list[str]:
        """What alignment could not use, for the summary."""
        if not self.stale_pwm:
            return []
        return [f"{self.stale_pwm} ATTITUDE samples had no SERVO_OUTPUT_RAW in the {self.gap_s:g} s before "
                "them (outputs stopped, or their time did): not judged"]

    @property
    def has_position(self) -> bool:
        return self._pos is not None


class PortMerge:
    """SERVO_OUTPUT_RAW carries 16 outputs per ``port`` (0: outputs 1-16, 1: 17-32; ArduPilot sends
    port 1 right after port 0 when one of 17-32 is enabled). For a vehicle with a motor above output
    16, ``push`` pairs the two ports of one output cycle (times within ``match_us``) into one record
    of 32 outputs, port 0, at port 0's time; an unpaired frame waits for its partner and is replaced
    by the next of its port. ``unpaired`` counts port-0 frames that found no partner."""

    def __init__(self, match_us: int = 10_000):
        self.match_us = match_us
        self.unpaired = 0
        self.port1_seen = False
        self._last: dict[int, ServoOutput] = {}

    def push(self, s: ServoOutput) -> ServoOutput | None:
        if s.port not in (0, 1):
            return None
        if s.port == 0 and len(s.pwm_us) > 16:
            self.port1_seen = True  # a log's record that already holds outputs 17-32 (DataFlash RCO2/RCO3)
            return s
        self.port1_seen |= s.port == 1
        other = self._last.pop(1 - s.port, None)
        if other is not None and abs(other.t_boot_us - s.t_boot_us) <= self.match_us:
            p0, p1 = (s, other) if s.port == 0 else (other, s)
            return replace(p0, pwm_us=tuple(p0.pwm_us[:16]) + tuple(p1.pwm_us[:16]))
        if other is not None:
            self._last[other.port] = other  # too far apart: not of one cycle; it may still pair
        if s.port == 0 and 0 in self._last:
            self.unpaired += 1  # the previous port-0 frame found no partner
        self._last[s.port] = s
        return None
