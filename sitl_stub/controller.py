"""ArduCopter-like cascaded flight controller and mixer of the truth simulator (own code).

Loops, outer to inner (all on the true state; the simulator's sensor noise is only in what it reports):

1. position P (plus the mission's velocity feed-forward) -> velocity setpoint, limited;
2. velocity PI -> acceleration setpoint. The horizontal acceleration is limited to a maximum lean angle.
   The vertical integrator acts as a thrust-scale correction: it absorbs any loss of effectiveness, mass
   or thrust-model error; the lean angles are computed from the P part only, so the horizontal loop keeps
   its gain when that integrator is large;
3. acceleration -> desired roll/pitch (ZYX) with the mission yaw, and collective thrust with angle boost;
4. attitude P on the quaternion error -> body-rate setpoint, limited;
5. body-rate PID (D on the filtered measurement) -> angular acceleration -> torque through the nominal
   inertia, plus the gyroscopic feed-forward w x (J w);
6. mixer (pseudo-inverse of the geometry): roll/pitch first, then collective, then yaw (scaled down to fit),
   outputs clipped to [0, 1]; integrators do not wind up in the saturated direction;
7. thrust fraction -> PWM through the inverse ArduPilot thrust curve, rounded to integer microseconds.

The controller knows the nominal vehicle (mass, inertia, geometry, max thrust, thrust curve), never the
loss of effectiveness. Flying an airframe (``sitl_stub.airframe``) it is given the true body as its
"nominal" one -- a tuned vehicle -- but neither the CG offset nor the motor-to-motor spread: the rate
integrators (roll, pitch and yaw) absorb the torques they cause. Its rate and attitude gains are then
those of :meth:`ControllerGains.for_actuator_lag` for the airframe's motor lag, command delay and
estimate filter. Disarmed it outputs MOT_PWM_MIN; armed on the ground with the setpoint not clearly
above the vehicle it idles at MOT_SPIN_ARM with its integrators reset (ArduCopter's ground idle).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields, replace
from typing import NamedTuple

import numpy as np

from .missions import Setpoint
from .params import VehicleParams
from .physics import PD, PE, PN, QW, QX, QY, QZ, VD, VE, VN, WP, WQ, WR, quat_from_euler

__all__ = ["TUNED_LAG_S", "Controller", "ControllerGains", "Mixer", "MixerOutput"]


@dataclass(frozen=True)
class ControllerGains:
    """Gains and limits of the cascade. Units: P gains 1/s, I gains 1/s^2, D gains s, limits as named."""

    pos_xy_p: float = 1.0
    pos_z_p: float = 1.0
    vel_xy_max_m_s: float = 5.0
    vel_up_max_m_s: float = 2.5
    vel_down_max_m_s: float = 1.5
    vel_xy_p: float = 2.0
    vel_xy_i: float = 1.0
    vel_xy_i_max_m_s2: float = 3.0
    vel_z_p: float = 4.0
    vel_z_i: float = 4.0
    vel_z_i_max_m_s2: float = 25.0
    lean_max_deg: float = 30.0
    att_rp_p: float = 8.0
    att_yaw_p: float = 3.0
    rate_rp_max_rad_s: float = 3.5
    rate_yaw_max_rad_s: float = 1.5
    rate_rp_p: float = 25.0
    rate_rp_i: float = 60.0
    rate_rp_d: float = 0.15
    rate_rp_i_max_rad_s2: float = 40.0
    rate_yaw_p: float = 5.0
    rate_yaw_i: float = 5.0
    rate_yaw_i_max_rad_s2: float = 10.0
    rate_d_filter_hz: float = 20.0
    takeoff_threshold_m: float = 0.2

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"ControllerGains.{f.name}: expected a finite number >= 0, got {v!r}")
        if not 0 < self.lean_max_deg < 80:
            raise ValueError(f"ControllerGains.lean_max_deg: expected an angle in (0, 80) deg, "
                             f"got {self.lean_max_deg!r}")

    def for_actuator_lag(self, lag_s: float) -> ControllerGains:
        """These gains re-tuned for an effective actuator lag ``lag_s`` (motor time constant + delays), s.

        The defaults are tuned for up to :data:`TUNED_LAG_S`; beyond it the attitude and rate gains
        (P and D by ``s``, the rate I by ``s**2``) are scaled down by ``s = (TUNED_LAG_S / lag_s)**0.75``,
        keeping the phase margin of the rate loops (the velocity and position loops are unchanged).
        """
        if not (isinstance(lag_s, int | float) and math.isfinite(lag_s) and lag_s >= 0):
            raise ValueError(f"ControllerGains.for_actuator_lag.lag_s: expected a finite time >= 0 s, "
                             f"got {lag_s!r}")
        if lag_s <= TUNED_LAG_S:
            return self
        s = (TUNED_LAG_S / lag_s) ** 0.75
        return replace(self, att_rp_p=self.att_rp_p * s, att_yaw_p=self.att_yaw_p * s,
                       rate_rp_p=self.rate_rp_p * s, rate_rp_i=self.rate_rp_i * s * s,
                       rate_rp_d=self.rate_rp_d * s, rate_yaw_p=self.rate_yaw_p * s,
                       rate_yaw_i=self.rate_yaw_i * s * s)


TUNED_LAG_S = 0.035
"""Effective actuator lag (s) the default gains are tuned for (the nominal 0.03 s motors plus margin)."""


class MixerOutput(NamedTuple):
    """Mixer result: thrust fraction per motor and which demands had to be limited."""

    fractions: list[float]
    limit_thrust_high: bool
    limit_thrust_low: bool
    limit_roll_pitch: bool
    limit_yaw: bool


class Mixer:
    """Thrust/torque demand -> per-motor fraction of max thrust, from the pseudo-inverse of the geometry.

    Effectiveness matrix B (4 x n): rows total thrust, roll, pitch, yaw torque; column i is
    ``[1, -y_i, x_i, s_i k_yaw]``. The fractions are ``pinv(B) [T, L, M, N] / T_max``. Saturation: roll/pitch
    keep their shape (scaled down only if their spread alone exceeds the output range); the collective is
    moved within what roll/pitch leave; yaw is scaled down to fit; finally everything is clipped to [0, 1].
    """

    def __init__(self, params: VehicleParams) -> None:
        b = np.array([[1.0 for _ in params.motors],
                      [-m.y_m for m in params.motors],
                      [m.x_m for m in params.motors],
                      [m.yaw_sign * params.k_yaw_m for m in params.motors]])
        self.effectiveness = b
        self.allocation = np.linalg.pinv(b) / params.max_thrust_n  # n x 4, fraction per (N, N m)
        if np.linalg.matrix_rank(b) < 4:
            raise ValueError("VehicleParams.motors: expected a geometry that controls thrust, roll, pitch "
                             "and yaw independently (rank 4), got a rank-deficient one")
        n = params.n_motors
        alloc = self.allocation
        self._mt = [float(v) for v in alloc[:, 0]]
        self._mr = [float(v) for v in alloc[:, 1]]
        self._mp = [float(v) for v in alloc[:, 2]]
        self._my = [float(v) for v in alloc[:, 3]]
        self._inv_n_tmax = 1.0 / (n * params.max_thrust_n)
        self._w = [v * n * params.max_thrust_n for v in self._mt]  # collective shape, 1.0 on balanced frames
        if min(self._w) <= 1e-6:
            raise ValueError("VehicleParams.motors: expected every rotor to contribute to total thrust, "
                             f"got collective weights {self._w!r}")

    def mix(self, thrust_n: float, torque_x_nm: float, torque_y_nm: float, torque_z_nm: float) -> MixerOutput:
        """Allocate the demand to motors with roll/pitch > collective > yaw priority."""
        w = self._w
        rp = [r * torque_x_nm + p * torque_y_nm for r, p in zip(self._mr, self._mp, strict=True)]
        yw = [y * torque_z_nm for y in self._my]
        c_des = thrust_n * self._inv_n_tmax
        limit_rp = False
        lo = max(-a / b for a, b in zip(rp, w, strict=True))
        hi = min((1.0 - a) / b for a, b in zip(rp, w, strict=True))
        if lo > hi:
            spread = max(rp) - min(rp)
            scale = 1.0 / spread if spread > 1.0 else 1.0
            rp = [a * scale for a in rp]
            limit_rp = True
            lo = max(-a / b for a, b in zip(rp, w, strict=True))
            hi = min((1.0 - a) / b for a, b in zip(rp, w, strict=True))
            if lo > hi:
                lo = hi = 0.5 * (lo + hi)
        c = min(max(c_des, lo), hi)
        base = [c * b + a for a, b in zip(rp, w, strict=True)]
        s = 1.0
        for u, y in zip(base, yw, strict=True):
            if y > 0.0:
                s = min(s, (1.0 - u) / y)
            elif y < 0.0:
                s = min(s, -u / y)
        s = max(s, 0.0)
        out = [min(max(u + s * y, 0.0), 1.0) for u, y in zip(base, yw, strict=True)]
        return MixerOutput(out, c < c_des - 1e-9, c > c_des + 1e-9, limit_rp, s < 1.0)


class Controller:
    """Cascaded position/velocity/attitude/rate controller producing integer PWM per motor."""

    def __init__(self, params: VehicleParams, gains: ControllerGains | None = None,
                 dt_s: float = 1.0 / 400.0) -> None:
        if not (math.isfinite(dt_s) and 0.0 < dt_s <= 0.02):
            raise ValueError(f"Controller.dt_s: expected a period in (0, 0.02] s, got {dt_s!r}")
        self.params = params
        self.gains = gains if gains is not None else ControllerGains()
        self.dt_s = float(dt_s)
        self.mixer = Mixer(params)
        curve = params.thrust_curve
        self._curve = curve
        n = params.n_motors
        self.pwm_disarmed: tuple[int, ...] = (curve.pwm_min_us,) * n
        self.pwm_idle: tuple[int, ...] = (int(round(curve.pwm_at_spin(curve.spin_arm))),) * n
        self._ixx, self._iyy, self._izz = (float(v) for v in params.inertia_kg_m2)
        self._tan_lean = math.tan(math.radians(self.gains.lean_max_deg))
        self._cos_boost_min = math.cos(math.radians(min(self.gains.lean_max_deg + 15.0, 75.0)))
        fc = self.gains.rate_d_filter_hz
        self._d_alpha = 1.0 - math.exp(-2.0 * math.pi * fc * self.dt_s) if fc > 0 else 1.0
        self.last_mix: MixerOutput | None = None
        self.reset()

    def reset(self) -> None:
        """Zero all integrators and filter states (done while disarmed or idling on the ground)."""
        self._ivn = self._ive = self._ivd = 0.0
        self._irp = self._irq = self._irr = 0.0
        self._wf: list[float] | None = None
        self._lim_hi = self._lim_lo = self._lim_rp = self._lim_yaw = False

    def set_trim(self, rate_i_rad_s2: Sequence[float], vel_z_i_m_s2: float) -> None:
        """Preload the integrators (roll/pitch/yaw rate, vertical velocity) with a trim, within their limits.

        For a start already in flight: the state the integrators of a vehicle that has been flying for a
        while hold. ``rate_i_rad_s2``: angular accelerations (p, q, r); ``vel_z_i_m_s2``: the vertical
        integrator (subtracted from the upward specific force).
        """
        k = self.gains
        p, q, r = (float(v) for v in rate_i_rad_s2)
        lim, ylim, zlim = k.rate_rp_i_max_rad_s2, k.rate_yaw_i_max_rad_s2, k.vel_z_i_max_m_s2
        self._irp = min(max(p, -lim), lim)
        self._irq = min(max(q, -lim), lim)
        self._irr = min(max(r, -ylim), ylim)
        self._ivd = min(max(float(vel_z_i_m_s2), -zlim), zlim)

    def update(self, x: Sequence[float], sp: Setpoint, on_ground: bool) -> tuple[int, ...]:
        """One control period: true state ``x`` and setpoint -> PWM (µs) per motor."""
        if not sp.armed:
            self.reset()
            self.last_mix = None
            return self.pwm_disarmed
        spn, spe, spd = sp.pos_ned_m
        if on_ground and spd > x[PD] - self.gains.takeoff_threshold_m:
            self.reset()
            self.last_mix = None
            return self.pwm_idle
        fractions = self._fractions(x, sp)
        pwm = self._curve.pwm_from_fraction
        return tuple(int(round(pwm(u))) for u in fractions)

    def _fractions(self, x: Sequence[float], sp: Setpoint) -> list[float]:
        """The cascade down to the mixer; returns thrust fractions of the nominal max thrust."""
        k = self.gains
        dt = self.dt_s
        g = self.params.g_m_s2
        spn, spe, spd = sp.pos_ned_m
        ffn, ffe, ffd = sp.vel_ned_m_s

        # Position P -> velocity setpoint.
        vsn = ffn + k.pos_xy_p * (spn - x[PN])
        vse = ffe + k.pos_xy_p * (spe - x[PE])
        vh = math.hypot(vsn, vse)
        if vh > k.vel_xy_max_m_s:
            vsn *= k.vel_xy_max_m_s / vh
            vse *= k.vel_xy_max_m_s / vh
        vsd = min(max(ffd + k.pos_z_p * (spd - x[PD]), -k.vel_up_max_m_s), k.vel_down_max_m_s)

        # Velocity PI -> acceleration. Vertical first: it sets the allowed lean.
        en, ee, ed = vsn - x[VN], vse - x[VE], vsd - x[VD]
        up_p = min(max(g - k.vel_z_p * ed, 0.2 * g), 3.0 * g)  # upward specific force, P part
        dz = k.vel_z_i * ed * dt
        if not ((dz < 0.0 and self._lim_hi) or (dz > 0.0 and self._lim_lo)):
            lim = k.vel_z_i_max_m_s2
            self._ivd = min(max(self._ivd + dz, -lim), lim)
        up_total = max(up_p - self._ivd, 0.0)

        an = k.vel_xy_p * en + self._ivn
        ae = k.vel_xy_p * ee + self._ive
        a_max = up_p * self._tan_lean
        ah = math.hypot(an, ae)
        if ah > a_max:
            an *= a_max / ah
            ae *= a_max / ah
        elif not self._lim_rp:
            lim = k.vel_xy_i_max_m_s2
            self._ivn = min(max(self._ivn + k.vel_xy_i * en * dt, -lim), lim)
            self._ive = min(max(self._ive + k.vel_xy_i * ee * dt, -lim), lim)

        # Acceleration -> desired attitude (ZYX) and collective.
        yaw_d = sp.yaw_rad
        cy, sy = math.cos(yaw_d), math.sin(yaw_d)
        a_fwd = an * cy + ae * sy
        a_rgt = -an * sy + ae * cy
        pitch_d = math.atan2(-a_fwd, up_p)
        roll_d = math.atan2(a_rgt, math.hypot(a_fwd, up_p))
        dw, dx, dy, dzq = quat_from_euler(roll_d, pitch_d, yaw_d)
        qw, qx, qy, qz = x[QW], x[QX], x[QY], x[QZ]
        r33 = 1.0 - 2.0 * (qx * qx + qy * qy)
        thrust_n = self.params.mass_kg * up_total / max(r33, self._cos_boost_min)

        # Attitude error q_e = conj(q) (x) q_d, in body axes.
        ew = qw * dw + qx * dx + qy * dy + qz * dzq
        ex = qw * dx - qx * dw - qy * dzq + qz * dy
        ey = qw * dy + qx * dzq - qy * dw - qz * dx
        ez = qw * dzq - qx * dy + qy * dx - qz * dw
        sgn = 2.0 if ew >= 0.0 else -2.0
        rmax, ymax = k.rate_rp_max_rad_s, k.rate_yaw_max_rad_s
        psp = min(max(k.att_rp_p * sgn * ex, -rmax), rmax)
        qsp = min(max(k.att_rp_p * sgn * ey, -rmax), rmax)
        rsp = min(max(k.att_yaw_p * sgn * ez, -ymax), ymax)

        # Body-rate PID -> angular acceleration -> torque.
        p, q, r = x[WP], x[WQ], x[WR]
        wf = self._wf
        if wf is None:
            wf = [p, q, r]
        a = self._d_alpha
        wf_new = [wf[0] + a * (p - wf[0]), wf[1] + a * (q - wf[1]), wf[2] + a * (r - wf[2])]
        dp, dq = (wf_new[0] - wf[0]) / dt, (wf_new[1] - wf[1]) / dt
        self._wf = wf_new
        e_p, e_q, e_r = psp - p, qsp - q, rsp - r
        if not self._lim_rp:
            lim = k.rate_rp_i_max_rad_s2
            self._irp = min(max(self._irp + k.rate_rp_i * e_p * dt, -lim), lim)
            self._irq = min(max(self._irq + k.rate_rp_i * e_q * dt, -lim), lim)
        if not self._lim_yaw:
            lim = k.rate_yaw_i_max_rad_s2
            self._irr = min(max(self._irr + k.rate_yaw_i * e_r * dt, -lim), lim)
        alpha_p = k.rate_rp_p * e_p + self._irp - k.rate_rp_d * dp
        alpha_q = k.rate_rp_p * e_q + self._irq - k.rate_rp_d * dq
        alpha_r = k.rate_yaw_p * e_r + self._irr
        ixx, iyy, izz = self._ixx, self._iyy, self._izz
        tx = ixx * alpha_p + (izz - iyy) * q * r
        ty = iyy * alpha_q + (ixx - izz) * r * p
        tz = izz * alpha_r + (iyy - ixx) * p * q

        mix = self.mixer.mix(thrust_n, tx, ty, tz)
        self.last_mix = mix
        self._lim_hi, self._lim_lo = mix.limit_thrust_high, mix.limit_thrust_low
        self._lim_rp, self._lim_yaw = mix.limit_roll_pitch, mix.limit_yaw
        return mix.fractions
