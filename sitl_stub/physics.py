"""6-DOF rigid-body multirotor physics of the truth simulator (own code; never imports ``mavhealth``).

State vector ``x`` (a plain list of floats, indices below): NED position (m), NED velocity (m/s), attitude
quaternion ``[w, x, y, z]`` rotating body FRD vectors into NED, body rates ``p, q, r`` (rad/s). The motor
thrusts are kept beside it (one float per motor, N).

Model (all in SI units):

- translational: ``m dv/dt = R(q) [0, 0, -sum(T_i)] + m g e_z - c_d (v - v_wind)``
- rotational (Euler): ``J dw/dt = tau - w x (J w) - c_w w``, J diagonal,
  ``tau = sum_i (-y_i T_i, x_i T_i, s_i k_yaw T_i)`` with s_i = +1 for CCW, -1 for CW rotors and the
  rotor positions x_i, y_i measured from the centre of gravity (offset from the frame's centre by an
  airframe's CG offset, zero by default)
- kinematics: ``dq/dt = 0.5 q (x) [0, w]``; q is normalised after every step
- motors: first-order lag ``dT_i/dt = (Tc_i - T_i) / tau_m`` with the command held over the step. It is
  solved exactly (``T(s) = Tc + (T0 - Tc) exp(-s / tau_m)``), so any ``tau_m`` >= 0 is stable; the
  rigid body is integrated with classical RK4 using the exact thrust at the RK4 stage times.
- ground: the plane z = 0 (NED z >= 0 is below ground). On contact the vehicle cannot sink; while the
  upward thrust is below the weight its velocity and rates are zero and it does not move.

Pure floats are used throughout: on 13 states they are several times faster than small numpy arrays.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from .params import VehicleParams

__all__ = [
    "N_STATE",
    "PD",
    "PE",
    "PN",
    "QW",
    "QX",
    "QY",
    "QZ",
    "VD",
    "VE",
    "VN",
    "WP",
    "WQ",
    "WR",
    "Multirotor",
    "euler_from_quat",
    "initial_state",
    "quat_from_euler",
    "quat_multiply",
    "wrap_pi",
]

# Named state indices.
PN, PE, PD = 0, 1, 2
VN, VE, VD = 3, 4, 5
QW, QX, QY, QZ = 6, 7, 8, 9
WP, WQ, WR = 10, 11, 12
N_STATE = 13

_TWO_PI = 2.0 * math.pi


def wrap_pi(angle_rad: float) -> float:
    """Angle wrapped into (-pi, pi]."""
    a = math.remainder(angle_rad, _TWO_PI)
    return math.pi if a <= -math.pi else a


def quat_multiply(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float, float]:
    """Hamilton product a (x) b of quaternions [w, x, y, z]."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def quat_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> tuple[float, float, float, float]:
    """Quaternion [w, x, y, z] of the aerospace ZYX Euler angles (yaw, then pitch, then roll)."""
    cr, sr = math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad)
    cp, sp = math.cos(0.5 * pitch_rad), math.sin(0.5 * pitch_rad)
    cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def euler_from_quat(qw: float, qx: float, qy: float, qz: float) -> tuple[float, float, float]:
    """ZYX Euler angles (roll, pitch, yaw) in rad of a unit quaternion; yaw in (-pi, pi]."""
    roll = math.atan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
    s = 2.0 * (qw * qy - qx * qz)
    pitch = math.asin(1.0 if s > 1.0 else (-1.0 if s < -1.0 else s))
    yaw = wrap_pi(math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz)))
    return roll, pitch, yaw


def initial_state(pos_ned_m: Sequence[float], yaw_rad: float = 0.0) -> list[float]:
    """State at rest and level at ``pos_ned_m`` with heading ``yaw_rad``."""
    if len(pos_ned_m) != 3:
        raise ValueError(f"initial_state.pos_ned_m: expected 3 values (N, E, D), got {pos_ned_m!r}")
    x = [0.0] * N_STATE
    x[PN], x[PE], x[PD] = (float(v) for v in pos_ned_m)
    x[QW], x[QX], x[QY], x[QZ] = quat_from_euler(0.0, 0.0, yaw_rad)
    return x


class Multirotor:
    """Integrator of the vehicle's rigid body and motors with a fixed step ``dt_s`` (RK4).

    ``cg_offset_m``: the centre of gravity (x forward, y right) relative to the centre the motor
    positions are given from; the torques of the thrusts are taken about it (default: at the centre).
    """

    def __init__(self, params: VehicleParams, dt_s: float,
                 cg_offset_m: tuple[float, float] = (0.0, 0.0)) -> None:
        if not (math.isfinite(dt_s) and 0.0 < dt_s <= 0.01):
            raise ValueError(f"Multirotor.dt_s: expected a step in (0, 0.01] s (>= 100 Hz), got {dt_s!r}")
        if len(cg_offset_m) != 2 or not all(math.isfinite(v) for v in cg_offset_m):
            raise ValueError(f"Multirotor.cg_offset_m: expected 2 finite numbers (x, y), got {cg_offset_m!r}")
        self.params = params
        self.dt_s = float(dt_s)
        self.cg_offset_m = (float(cg_offset_m[0]), float(cg_offset_m[1]))
        self._m = params.mass_kg
        self._g = params.g_m_s2
        self._ixx, self._iyy, self._izz = (float(v) for v in params.inertia_kg_m2)
        self._cd = params.drag_n_per_m_s
        self._cw = params.rot_damping_nm_per_rad_s
        # Moment arms are measured from the centre of gravity (the body frame's origin).
        cx, cy = self.cg_offset_m
        self._mx = tuple(m.x_m - cx if cx else m.x_m for m in params.motors)
        self._my = tuple(m.y_m - cy if cy else m.y_m for m in params.motors)
        self._mz = tuple(m.yaw_sign * params.k_yaw_m for m in params.motors)
        tau = params.motor_time_constant_s
        # Fraction of the initial-minus-command thrust gap left after dt/2 and dt.
        self._decay_half = math.exp(-0.5 * dt_s / tau) if tau > 0.0 else 0.0
        self._decay_full = math.exp(-dt_s / tau) if tau > 0.0 else 0.0
        self._lagged = tau > 0.0

    def wrench(self, thrust_n: Sequence[float]) -> tuple[float, float, float, float]:
        """Total thrust (N, along -z body) and body torques (roll, pitch, yaw; N m) of the motor thrusts."""
        total = roll = pitch = yaw = 0.0
        for t, x, y, z in zip(thrust_n, self._mx, self._my, self._mz, strict=True):
            total += t
            roll -= y * t
            pitch += x * t
            yaw += z * t
        return total, roll, pitch, yaw

    def derivative(self, x: Sequence[float], wrench: Sequence[float],
                   wind_ned_m_s: Sequence[float] = (0.0, 0.0, 0.0)) -> list[float]:
        """Time derivative of the rigid-body state ``x`` under ``wrench`` = (thrust, L, M, N) and wind."""
        thrust, tl, tm, tn = wrench
        qw, qx, qy, qz = x[QW], x[QX], x[QY], x[QZ]
        p, q, r = x[WP], x[WQ], x[WR]
        m = self._m
        cd = self._cd
        cw = self._cw
        ixx, iyy, izz = self._ixx, self._iyy, self._izz
        # Third column of R(q): the body z axis in NED.
        r13 = 2.0 * (qx * qz + qw * qy)
        r23 = 2.0 * (qy * qz - qw * qx)
        r33 = 1.0 - 2.0 * (qx * qx + qy * qy)
        vn, ve, vd = x[VN], x[VE], x[VD]
        return [
            vn,
            ve,
            vd,
            (-thrust * r13 - cd * (vn - wind_ned_m_s[0])) / m,
            (-thrust * r23 - cd * (ve - wind_ned_m_s[1])) / m,
            (-thrust * r33 - cd * (vd - wind_ned_m_s[2])) / m + self._g,
            0.5 * (-qx * p - qy * q - qz * r),
            0.5 * (qw * p + qy * r - qz * q),
            0.5 * (qw * q - qx * r + qz * p),
            0.5 * (qw * r + qx * q - qy * p),
            (tl - (izz - iyy) * q * r - cw * p) / ixx,
            (tm - (ixx - izz) * r * p - cw * q) / iyy,
            (tn - (iyy - ixx) * p * q - cw * r) / izz,
        ]

    def motor_thrust_after(self, thrust_n: Sequence[float], thrust_cmd_n: Sequence[float],
                           decay: float) -> list[float]:
        """Motor thrusts after the lag has left ``decay`` of the gap to the held command."""
        return [c + (t - c) * decay for t, c in zip(thrust_n, thrust_cmd_n, strict=True)]

    def step(self, x: Sequence[float], thrust_n: Sequence[float], thrust_cmd_n: Sequence[float],
             wind_ned_m_s: Sequence[float], on_ground: bool) -> tuple[list[float], list[float], bool]:
        """Advance one step: returns (new state, new motor thrusts, on_ground).

        ``thrust_cmd_n`` is held over the step. ``on_ground`` is the contact flag of the previous step.
        """
        dt = self.dt_s
        w0 = self.wrench(thrust_n)
        wc = self.wrench(thrust_cmd_n)
        if self._lagged:
            dh, df = self._decay_half, self._decay_full
            wh = tuple(c + (a - c) * dh for a, c in zip(w0, wc, strict=True))
            w1 = tuple(c + (a - c) * df for a, c in zip(w0, wc, strict=True))
            new_thrust = self.motor_thrust_after(thrust_n, thrust_cmd_n, df)
        else:
            w0 = wh = w1 = wc
            new_thrust = [float(c) for c in thrust_cmd_n]

        f = self.derivative
        h = 0.5 * dt
        k1 = f(x, w0, wind_ned_m_s)
        k2 = f([a + h * b for a, b in zip(x, k1, strict=True)], wh, wind_ned_m_s)
        k3 = f([a + h * b for a, b in zip(x, k2, strict=True)], wh, wind_ned_m_s)
        k4 = f([a + dt * b for a, b in zip(x, k3, strict=True)], w1, wind_ned_m_s)
        s = dt / 6.0
        xn = [a + s * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
              for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4, strict=True)]

        qn = math.sqrt(xn[QW] ** 2 + xn[QX] ** 2 + xn[QY] ** 2 + xn[QZ] ** 2)
        xn[QW] /= qn
        xn[QX] /= qn
        xn[QY] /= qn
        xn[QZ] /= qn

        grounded = False
        if xn[PD] >= 0.0:
            xn[PD] = 0.0
            r33 = 1.0 - 2.0 * (xn[QX] ** 2 + xn[QY] ** 2)
            lift_n = w1[0] * r33
            if lift_n < self._m * self._g:
                grounded = True
                if on_ground:  # resting: it does not slide or turn on the ground
                    xn[PN], xn[PE] = x[PN], x[PE]
                    xn[QW], xn[QX], xn[QY], xn[QZ] = x[QW], x[QX], x[QY], x[QZ]
                for i in (VN, VE, VD, WP, WQ, WR):
                    xn[i] = 0.0
            elif xn[VD] > 0.0:
                xn[VD] = 0.0
        return xn, new_thrust, grounded
