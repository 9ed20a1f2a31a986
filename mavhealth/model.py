"""The paper's quadrotor model as pure functions: eq. (1)–(3), (8), (10) and the measurement h(x).

State (12, named indices in :class:`S`), NED world frame, z down, as eq. (1) implies
(``z̈ = g − cosφ cosθ · u_z/m``):

    x = [N, E, D, φ, θ, ψ, Ṅ, Ė, Ḋ, φ̇, θ̇, ψ̇]

φ is roll and θ pitch (the paper's text swaps the two words, its equations do not: ẍ depends on sin θ).
Angular states are Euler-angle rates, as in eq. (1); MAVLink reports body rates, which
:func:`h_mavlink` computes from them.

Inputs u ∈ [0, 1]^n are thrust commands (thrust fraction of K), LOE γ ∈ [0, 1]^n; the thrust of motor i
is ``K·(1 − γ_i)·u_i`` (eq. (3)), mapped to [u_z, u_φ, u_θ, u_ψ] by the mixer of eq. (2)
(:meth:`mavhealth.vehicle.VehicleProfile.mixer`). Every function takes arrays with any leading batch
shape (sigma points), so one call propagates all of them.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .vehicle import VehicleProfile

N_STATE = 12


class S:
    """Named state indices."""

    N, E, D = 0, 1, 2
    ROLL, PITCH, YAW = 3, 4, 5
    VN, VE, VD = 6, 7, 8
    ROLL_RATE, PITCH_RATE, YAW_RATE = 9, 10, 11  # Euler-angle rates φ̇, θ̇, ψ̇
    POS = slice(0, 3)
    ANG = slice(3, 6)
    VEL = slice(6, 9)
    ANG_RATE = slice(9, 12)
    ANGLES = slice(3, 6)  # the Euler angles, wrapped in means and residuals


def wrap_angle(a):
    """Wrap to [−π, π) (floats and arrays; the filters call it on slices every step)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True, eq=False)
class ModelParams:
    """What the dynamics need of a vehicle; built from a :class:`VehicleProfile`."""

    mass_kg: float
    g_m_s2: float
    inertia_kg_m2: tuple[float, float, float]
    mixer: np.ndarray  # 4×n, eq. (2): commands u → [u_z (N), u_φ, u_θ, u_ψ (N m)]
    motor_tau_s: float = 0.0
    # angular acceleration (rad/s², roll, pitch, yaw) the airframe has at equal commands: a centre of
    # gravity off the motors' centre, motor-to-motor spread. 0 in the paper; identified from a flight
    # (mavhealth.estimate.identify), so that a trim is not reported as a loss.
    trim_rad_s2: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        # derived once: per-unit-command acceleration of each motor (m/s² and rad/s²)
        lin = self.mixer[0] / self.mass_kg
        ang = self.mixer[1:4] / np.reshape(self.inertia_kg_m2, (3, 1))
        lin.setflags(write=False)
        ang.setflags(write=False)
        object.__setattr__(self, "_lin_acc", lin)
        object.__setattr__(self, "_ang_acc", ang)

    @classmethod
    def from_profile(cls, profile: VehicleProfile) -> ModelParams:
        m = profile.mixer()
        m.setflags(write=False)
        return cls(profile.mass_kg, profile.g_m_s2, tuple(profile.inertia_kg_m2), m, profile.motor_tau_s,
                   tuple(profile.trim_rad_s2))

    @property
    def n_motors(self) -> int:
        return self.mixer.shape[1]


def forces(u, loe, p: ModelParams):
    """[u_z, u_φ, u_θ, u_ψ] (eq. (2)) for commands u and LOE γ (eq. (3)); shape (..., 4)."""
    return p.mixer @ (u * (1.0 - loe)) if np.ndim(loe) == 1 else (u * (1.0 - loe)) @ p.mixer.T


def _accel_dir(x):
    """Unit vector (in NED) along which −u_z/m accelerates: the third column of R(φ, θ, ψ)."""
    sphi, cphi = np.sin(x[..., 3]), np.cos(x[..., 3])
    sth, cth = np.sin(x[..., 4]), np.cos(x[..., 4])
    spsi, cpsi = np.sin(x[..., 5]), np.cos(x[..., 5])
    sth_cphi = sth * cphi
    return (cpsi * sth_cphi + spsi * sphi, spsi * sth_cphi - cpsi * sphi, cphi * cth)


def f(x, u, loe, p: ModelParams):
    """Continuous dynamics ẋ = f(x, u, γ) of eq. (1) with eq. (2)–(3); shape of x."""
    x = np.asarray(x, dtype=float)
    fz = forces(u, loe, p)
    jxx, jyy, jzz = p.inertia_kg_m2
    ax, ay, az = _accel_dir(x)
    uz_m = fz[..., 0] * (1.0 / p.mass_kg)
    dphi, dth, dpsi = x[..., 9], x[..., 10], x[..., 11]
    out = np.empty(x.shape if fz.ndim == 1 else np.broadcast_shapes(x.shape, fz.shape[:-1] + (N_STATE,)))
    out[..., 0:6] = x[..., 6:12]
    out[..., 6] = -ax * uz_m
    out[..., 7] = -ay * uz_m
    out[..., 8] = p.g_m_s2 - az * uz_m
    tx, ty, tz = p.trim_rad_s2
    out[..., 9] = ((jyy - jzz) / jxx) * (dth * dpsi) + fz[..., 1] * (1.0 / jxx) + tx
    out[..., 10] = ((jzz - jxx) / jyy) * (dphi * dpsi) + fz[..., 2] * (1.0 / jyy) + ty
    out[..., 11] = ((jxx - jyy) / jzz) * (dphi * dth) + fz[..., 3] * (1.0 / jzz) + tz
    return out


def loe_jacobian(x, u, p: ModelParams):
    """F = ∂f/∂γ of eq. (8), in closed form (f is affine in γ); shape (..., 12, n).

    ``f(x, u, γ) = f(x, u, 0) + F(x, u)·γ`` holds exactly.
    """
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    lin = p._lin_acc * u  # thrust acceleration of each motor at its command
    if x.ndim == 1:  # one state: scalar trigonometry is several times cheaper than numpy's
        out = np.zeros((N_STATE, p.n_motors))
        sphi, cphi = math.sin(x[3]), math.cos(x[3])
        sth, cth = math.sin(x[4]), math.cos(x[4])
        spsi, cpsi = math.sin(x[5]), math.cos(x[5])
        out[6] = (cpsi * sth * cphi + spsi * sphi) * lin
        out[7] = (spsi * sth * cphi - cpsi * sphi) * lin
        out[8] = (cphi * cth) * lin
        out[9:12] = -(p._ang_acc * u)
        return out
    ax, ay, az = _accel_dir(x)
    out = np.zeros(x.shape[:-1] + (N_STATE, p.n_motors))
    out[..., 6, :] = np.multiply.outer(ax, lin)
    out[..., 7, :] = np.multiply.outer(ay, lin)
    out[..., 8, :] = np.multiply.outer(az, lin)
    out[..., 9:12, :] = -(p._ang_acc * u)
    return out


def f_d(x, u, loe, dt_s: float, p: ModelParams, wrap_yaw: bool = True):
    """Euler discretisation, eq. (10): x_{k+1} = x_k + dt · f(x_k, u_k, γ_k).

    Yaw is wrapped unless ``wrap_yaw`` is False: the filters propagate sigma points unwrapped so that
    their spread stays continuous, and wrap the mean.
    """
    x = np.asarray(x, dtype=float)
    out = f(x, u, loe, p)
    out *= dt_s
    out += x
    if wrap_yaw:
        out[..., 5] = wrap_angle(out[..., 5])
    return out


def hover_command(p: ModelParams) -> np.ndarray:
    """The least-norm command that holds hover with no LOE: mixer · u = [m g, 0, 0, 0]."""
    target = np.array([p.mass_kg * p.g_m_s2, 0.0, 0.0, 0.0])
    return np.linalg.lstsq(p.mixer, target, rcond=None)[0]


def motor_lag_alpha(dt_s: float, tau_s: float) -> float:
    """Discrete gain of a first-order lag over dt (zero-order hold): thrust += α·(command − thrust)."""
    if tau_s <= 0.0:
        return 1.0
    return 1.0 - math.exp(-dt_s / tau_s)


# -- measurements -------------------------------------------------------------------------------------
def euler_rates_to_body(x, out=None):
    """Body rates (p, q, r) from Euler angles and Euler-angle rates; shape (..., 3)."""
    x = np.asarray(x)
    sphi, cphi = np.sin(x[..., 3]), np.cos(x[..., 3])
    sth, cth = np.sin(x[..., 4]), np.cos(x[..., 4])
    dphi, dth, dpsi = x[..., 9], x[..., 10], x[..., 11]
    if out is None:
        out = np.empty(x.shape[:-1] + (3,))
    out[..., 0] = dphi - sth * dpsi
    cth_dpsi = cth * dpsi
    out[..., 1] = cphi * dth + sphi * cth_dpsi
    out[..., 2] = cphi * cth_dpsi - sphi * dth
    return out


def body_rates_to_euler(euler, rates):
    """Inverse of :func:`euler_rates_to_body` (singular at θ = ±90°)."""
    phi, th = euler[..., 0], euler[..., 1]
    p_, q, r = rates[..., 0], rates[..., 1], rates[..., 2]
    sphi, cphi, tth, cth = np.sin(phi), np.cos(phi), np.tan(th), np.cos(th)
    return np.stack((p_ + sphi * tth * q + cphi * tth * r,
                     cphi * q - sphi * r,
                     (sphi * q + cphi * r) / cth), axis=-1)


def h_paper(x):
    """The paper's six outputs: y = [N, E, D, φ, θ, ψ] (eq. (5))."""
    return np.asarray(x)[..., 0:6]


def h_mavlink(x):
    """The twelve outputs MAVLink provides: position and velocity (LOCAL_POSITION_NED),
    Euler angles and body rates p, q, r (ATTITUDE): y = [N, E, D, φ, θ, ψ, Ṅ, Ė, Ḋ, p, q, r]."""
    x = np.asarray(x)
    out = np.empty(x.shape[:-1] + (12,))
    out[..., 0:6] = x[..., 0:6]
    out[..., 6:9] = x[..., 6:9]
    euler_rates_to_body(x, out[..., 9:12])
    return out


@dataclass(frozen=True)
class Measurement:
    """A measurement model: its function, dimension and which outputs are angles (wrapped)."""

    name: str
    dim: int
    angles: slice  # outputs that are angles
    h: Callable[[np.ndarray], np.ndarray]

    def state_from(self, y) -> np.ndarray:
        """A state consistent with one measurement (unmeasured components 0): the filter's x0."""
        y = np.asarray(y, dtype=float)
        x = np.zeros(N_STATE)
        x[0:6] = y[0:6]
        if self.dim == 12:
            x[6:9] = y[6:9]
            x[9:12] = body_rates_to_euler(y[3:6], y[9:12])
        return x


PAPER6 = Measurement("paper6", 6, slice(3, 6), h_paper)
MAVLINK12 = Measurement("mavlink12", 12, slice(3, 6), h_mavlink)
MEASUREMENTS = {m.name: m for m in (PAPER6, MAVLINK12)}
