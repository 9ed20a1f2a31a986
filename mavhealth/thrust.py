"""PWM (µs) → normalised command → thrust fraction → thrust (N), and the inverse.

Three curves share one form, an expo curve over a spin range:

* ``a = (pwm − pwm_min) / (pwm_max − pwm_min)``  (the normalised actuator output)
* ``y = (a − spin_min) / (spin_max − spin_min)`` clipped to [0, 1]
* ``fraction = (1 − e)·y + e·y²``  and  ``thrust_n = K · fraction``

``linear``      the paper's ``T = K·u`` with ``u = (pwm − pwm_min)/(pwm_max − pwm_min)`` (e = 0, spin 0..1).
``ardupilot``   ArduCopter's MOT_THST_EXPO / MOT_SPIN_MIN / MOT_SPIN_MAX / MOT_PWM_MIN / MOT_PWM_MAX
                (AP_MotorsMulticopter::thrust_to_actuator and its inverse). With battery compensation
                (MOT_BAT_VOLT_MAX > 0 and a voltage given) ArduPilot divides the demanded thrust by
                ``lift_max = v·(1 − e) + e·v²``, ``v = volts / MOT_BAT_VOLT_MAX`` clipped to
                [MOT_BAT_VOLT_MIN, MOT_BAT_VOLT_MAX] / MOT_BAT_VOLT_MAX; the thrust the motor really makes,
                as a fraction of what it makes at full voltage, is therefore ``curve(y) · lift_max``.
``px4``         PX4's THR_MDL_FAC (thrust = f·u² + (1 − f)·u) with PWM_MAIN_MIN / PWM_MAIN_MAX and no
                spin range.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from mypy_extensions import mypyc_attr

from .errors import ConfigError
from .plain import floats_as_they_are

KINDS = ("linear", "ardupilot", "px4")


# mypyc: a plain Python class (built from user input: its own checks, not mypyc's, refuse bad values)
@mypyc_attr(native_class=False)
@dataclass(frozen=True)
class ThrustCurve:
    """An expo thrust curve over a spin range; see the module docstring for the formulas."""

    kind: str = "linear"
    pwm_min_us: float = 1000.0
    pwm_max_us: float = 2000.0
    spin_min: float = 0.0
    spin_max: float = 1.0
    expo: float = 0.0
    batt_volt_max: float = 0.0  # 0: no battery compensation
    batt_volt_min: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ConfigError("thrust.kind", f"one of {KINDS}", self.kind)
        for name in ("pwm_min_us", "pwm_max_us", "spin_min", "spin_max", "expo",
                     "batt_volt_max", "batt_volt_min"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ConfigError(f"thrust.{name}", "a finite number", value)
        if not self.pwm_max_us > self.pwm_min_us:
            raise ConfigError("thrust.pwm_max_us", f"> pwm_min_us ({self.pwm_min_us})", self.pwm_max_us)
        if not 0.0 <= self.spin_min < self.spin_max <= 1.0:
            raise ConfigError("thrust.spin_min/spin_max", "0 <= spin_min < spin_max <= 1",
                              (self.spin_min, self.spin_max))
        if not -1.0 < self.expo <= 1.0:
            raise ConfigError("thrust.expo", "a value in (-1, 1]", self.expo)
        if self.batt_volt_max < 0 or self.batt_volt_min < 0:
            raise ConfigError("thrust.batt_volt_max/min", "non-negative volts",
                              (self.batt_volt_max, self.batt_volt_min))

    # -- constructors -------------------------------------------------------------------------------
    @classmethod
    def linear(cls, pwm_min_us: float = 1000.0, pwm_max_us: float = 2000.0) -> ThrustCurve:
        return cls("linear", pwm_min_us, pwm_max_us, 0.0, 1.0, 0.0)

    @classmethod
    def ardupilot(cls, expo: float = 0.65, spin_min: float = 0.15, spin_max: float = 0.95,
                  pwm_min_us: float = 1000.0, pwm_max_us: float = 2000.0,
                  batt_volt_max: float = 0.0, batt_volt_min: float = 0.0) -> ThrustCurve:
        return cls("ardupilot", pwm_min_us, pwm_max_us, spin_min, spin_max, expo,
                   batt_volt_max, batt_volt_min)

    @classmethod
    def px4(cls, thr_mdl_fac: float = 0.0, pwm_min_us: float = 1000.0,
            pwm_max_us: float = 2000.0) -> ThrustCurve:
        return cls("px4", pwm_min_us, pwm_max_us, 0.0, 1.0, thr_mdl_fac)

    # -- forward ------------------------------------------------------------------------------------
    def command(self, pwm_us):
        """PWM → normalised command y in [0, 1] (after the spin range); arrays welcome."""
        a = (np.asarray(pwm_us, dtype=float) - self.pwm_min_us) / (self.pwm_max_us - self.pwm_min_us)
        return np.clip((a - self.spin_min) / (self.spin_max - self.spin_min), 0.0, 1.0)

    def lift_max(self, batt_volts: float | None) -> float:
        """ArduPilot's battery-sag factor (1.0 without compensation or without a voltage)."""
        return Fractions(self).lift_max(batt_volts)

    def fraction(self, pwm_us, batt_volts: float | None = None):
        """PWM → thrust as a fraction of the motor's maximum thrust K."""
        if isinstance(pwm_us, np.ndarray) and pwm_us.ndim == 1 and len(pwm_us) <= 16:
            return np.array(Fractions(self).of(pwm_us.tolist(), batt_volts))
        y = self.command(pwm_us)
        return ((1.0 - self.expo) * y + self.expo * y * y) * self.lift_max(batt_volts)

    def thrust_n(self, pwm_us, max_thrust_n: float, batt_volts: float | None = None):
        return max_thrust_n * self.fraction(pwm_us, batt_volts)

    # -- inverse ------------------------------------------------------------------------------------
    def pwm_us(self, fraction, batt_volts: float | None = None):
        """Thrust fraction → PWM (µs, float); the inverse of :meth:`fraction` on [0, 1]."""
        f = np.clip(np.asarray(fraction, dtype=float) / self.lift_max(batt_volts), 0.0, 1.0)
        e = self.expo
        if abs(e) < 1e-12:
            y = f
        else:
            # e·y² + (1 − e)·y − f = 0, the root in [0, 1]; written to avoid cancellation near y = 0
            den = (1.0 - e) + np.sqrt((1.0 - e) ** 2 + 4.0 * e * f)
            y = np.divide(2.0 * f, den, out=np.zeros_like(den), where=den > 0)  # den = 0: e = 1, f = 0
        a = self.spin_min + y * (self.spin_max - self.spin_min)
        return self.pwm_min_us + a * (self.pwm_max_us - self.pwm_min_us)


class Fractions:
    """:meth:`ThrustCurve.fraction` of one output frame in plain floats (the same operations in the same
    order, so the same values), the curve's numbers read once: every step and output frame, four to eight
    motors, where numpy's per-call cost was most of the work (compiled: a native class, unboxed floats;
    the curve stays a plain class, built from user input with its own checks)."""

    def __init__(self, curve: ThrustCurve):
        self.curve = curve
        self.lo: float = curve.pwm_min_us
        self.span: float = curve.pwm_max_us - curve.pwm_min_us
        self.s_lo: float = curve.spin_min
        self.s_span: float = curve.spin_max - curve.spin_min
        self.e: float = curve.expo
        self.v_max: float = curve.batt_volt_max
        self.v_min: float = curve.batt_volt_min

    def lift_max(self, batt_volts: float | None) -> float:
        """:meth:`ThrustCurve.lift_max`: ArduPilot's battery-sag factor (1.0 without compensation or
        without a voltage)."""
        v_max = self.v_max
        if batt_volts is None or v_max <= 0 or not math.isfinite(batt_volts):
            return 1.0
        lo = self.v_min if self.v_min > 0 else 0.0
        v = min(max(batt_volts, lo), v_max) / v_max
        return v * (1.0 - self.e) + self.e * v * v

    def of(self, pwm_us: list[float], batt_volts: float | None) -> list[float]:
        """Each PWM's thrust fraction."""
        lo, span, s_lo, s_span, e = self.lo, self.span, self.s_lo, self.s_span, self.e
        lin: float = 1.0 - e
        lift: float = self.lift_max(batt_volts)
        out: list[float] = []
        p: float
        y: float
        for p in pwm_us:
            y = ((p - lo) / span - s_lo) / s_span
            y = 0.0 if y < 0.0 else 1.0 if y > 1.0 else y  # NaN passes through, as np.clip
            out.append((lin * y + e * y * y) * lift)
        return out


class MotorLag:
    """First-order lag between a motor's command and its thrust (time constant ``tau_s``).

    :meth:`advance` holds the command over one step (zero-order hold, as the autopilot does between
    outputs) and returns the *mean* thrust fraction over that step, the quantity an Euler step of the
    dynamics integrates, then moves the lag state to the end of the step. With ``tau_s = 0`` it returns
    the command unchanged (the paper's T = K·u).
    """

    # the lag state: one of the two is set (the setter sets the array, a frame-by-frame step the list)
    _state: np.ndarray | None
    _state_list: list[float] | None

    def __init__(self, tau_s: float, initial):
        if not (math.isfinite(tau_s) and tau_s >= 0):
            raise ConfigError("motor_tau_s", "a finite number >= 0", tau_s)
        self.tau_s = tau_s
        self.state = np.array(initial, dtype=float)

    # the lag state: an array, or (stepped frame by frame) the list of floats it was computed as
    @property
    def state(self) -> np.ndarray:
        if self._state is None:
            self._state = np.array(self._state_list)
        return self._state

    @state.setter
    def state(self, value) -> None:
        self._state, self._state_list = value, None

    def advance(self, command, dt_s: float) -> np.ndarray:
        """``command``: an array, or one frame as a list of floats (the monitor's)."""
        c = floats_as_they_are(command)  # one frame in plain floats: no array made of it
        if c is None:
            command = np.asarray(command, dtype=float)
        if self.tau_s <= 0.0:
            command = np.asarray(command, dtype=float)  # a frame's list too
            self.state = command.copy()
            return command
        decay: float = math.exp(-dt_s / self.tau_s)
        mean_gain: float = 1.0 - self.tau_s / dt_s * (1.0 - decay)  # ∫ of (1 − e^{−t/τ}) over the step / dt
        s: list[float] | None = self._state_list
        if s is None:
            state = self._state
            assert state is not None  # the setter sets the array whenever it drops the list
            if state.ndim == 1:
                s = state.tolist()
        if c is None and command.ndim == 1:
            c = command.tolist()
        if c is not None and s is not None and len(s) == len(c):  # one frame: plain floats
            mean_l: list[float] = []
            after: list[float] = []
            i: int
            for i in range(len(c)):  # typed (compiled: unboxed), the same operations in the same order
                ci, si = c[i], s[i]
                mean_l.append(si + (ci - si) * mean_gain)
                after.append(ci + (si - ci) * decay)
            self._state_list = after
            self._state = None
            return np.array(mean_l)
        command = np.asarray(command, dtype=float)  # a frame's list of another length than the state
        mean = self.state + (command - self.state) * mean_gain
        self.state = command + (self.state - command) * decay
        return mean
