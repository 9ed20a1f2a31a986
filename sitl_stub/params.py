"""Vehicle parameters of the truth simulator and the ArduPilot thrust curve.

Everything here is the simulator's own: it never imports ``mavhealth``. Frames are body FRD (x forward,
y right, z down) and world NED. Motor angles are measured from the nose, positive to the right (towards
+y), as ArduPilot's ``AP_MotorsMatrix`` does; motor numbers are ArduPilot's (1-based, in list order).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field

__all__ = [
    "CCW",
    "CW",
    "MotorSpec",
    "ThrustCurve",
    "VehicleParams",
    "ardupilot_params",
    "hexa_x",
    "octo_x",
    "quad_x",
    "vehicle_from_geometry",
]

CCW = "ccw"
"""Propeller spinning counter-clockwise seen from above: reaction torque on the body is +yaw (nose right)."""
CW = "cw"
"""Propeller spinning clockwise seen from above: reaction torque on the body is -yaw (nose left)."""


def _check_finite(owner: str, name: str, value: float, *, low: float | None = None,
                  high: float | None = None, low_open: bool = False) -> float:
    """Return ``value`` as float or raise ValueError naming ``owner.name``, the expected range and value."""
    lo_sym = "(" if low_open else "["
    lo_txt = "-inf" if low is None else str(low)
    hi_txt = "inf" if high is None else str(high)
    expected = f"a finite number in {lo_sym}{lo_txt}, {hi_txt}]"
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{owner}.{name}: expected {expected}, got {value!r}") from None
    if not math.isfinite(x) or (low is not None and (x <= low if low_open else x < low)) or (
        high is not None and x > high
    ):
        raise ValueError(f"{owner}.{name}: expected {expected}, got {value!r}")
    return x


@dataclass(frozen=True)
class MotorSpec:
    """One rotor: arm angle from the nose (degrees, positive to the right), arm length and spin direction."""

    angle_deg: float
    arm_m: float
    spin: str

    def __post_init__(self) -> None:
        _check_finite("MotorSpec", "angle_deg", self.angle_deg, low=-360.0, high=360.0)
        _check_finite("MotorSpec", "arm_m", self.arm_m, low=0.0, low_open=True)
        if self.spin not in (CCW, CW):
            raise ValueError(f"MotorSpec.spin: expected {CCW!r} or {CW!r}, got {self.spin!r}")

    @property
    def x_m(self) -> float:
        """Forward position of the rotor in the body frame."""
        return self.arm_m * math.cos(math.radians(self.angle_deg))

    @property
    def y_m(self) -> float:
        """Rightward position of the rotor in the body frame."""
        return self.arm_m * math.sin(math.radians(self.angle_deg))

    @property
    def yaw_sign(self) -> float:
        """+1 for CCW (reaction torque nose right), -1 for CW."""
        return 1.0 if self.spin == CCW else -1.0


@dataclass(frozen=True)
class ThrustCurve:
    """ArduPilot ``MOT_*`` thrust curve: PWM -> normalised thrust fraction of the motor's maximum thrust.

    ``a = (pwm - pwm_min) / (pwm_max - pwm_min)``, ``y = clip((a - spin_min) / (spin_max - spin_min), 0, 1)``,
    ``fraction = (1 - expo) * y + expo * y**2``. ``spin_arm`` is the idle output when armed on the ground.
    """

    expo: float = 0.65
    spin_min: float = 0.15
    spin_max: float = 0.95
    spin_arm: float = 0.10
    pwm_min_us: int = 1000
    pwm_max_us: int = 2000

    def __post_init__(self) -> None:
        _check_finite("ThrustCurve", "expo", self.expo, low=0.0, high=1.0)
        _check_finite("ThrustCurve", "spin_min", self.spin_min, low=0.0, high=1.0)
        _check_finite("ThrustCurve", "spin_max", self.spin_max, low=0.0, high=1.0)
        _check_finite("ThrustCurve", "spin_arm", self.spin_arm, low=0.0, high=1.0)
        if self.spin_max <= self.spin_min:
            raise ValueError(
                f"ThrustCurve.spin_max: expected > spin_min ({self.spin_min}), got {self.spin_max!r}"
            )
        if self.spin_arm > self.spin_min:
            raise ValueError(
                f"ThrustCurve.spin_arm: expected <= spin_min ({self.spin_min}), got {self.spin_arm!r}"
            )
        for name in ("pwm_min_us", "pwm_max_us"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 65535:
                raise ValueError(f"ThrustCurve.{name}: expected an int in [0, 65535], got {v!r}")
        if self.pwm_max_us <= self.pwm_min_us:
            raise ValueError(
                f"ThrustCurve.pwm_max_us: expected > pwm_min_us ({self.pwm_min_us}), got {self.pwm_max_us!r}"
            )

    def fraction_from_pwm(self, pwm_us: float) -> float:
        """Thrust fraction in [0, 1] produced by a PWM pulse width (the forward ArduPilot curve)."""
        a = (pwm_us - self.pwm_min_us) / (self.pwm_max_us - self.pwm_min_us)
        y = (a - self.spin_min) / (self.spin_max - self.spin_min)
        if y <= 0.0:
            return 0.0
        if y >= 1.0:
            return 1.0
        return (1.0 - self.expo) * y + self.expo * y * y

    def pwm_from_fraction(self, fraction: float) -> float:
        """PWM (µs, not rounded) that produces ``fraction`` (clipped to [0, 1]): inverse of the curve.

        Solves ``expo*y**2 + (1-expo)*y - fraction = 0`` for its root in [0, 1], written in the
        cancellation-free form ``y = 2f / ((1-e) + sqrt((1-e)**2 + 4 e f))`` (valid also for e = 0).
        """
        f = min(max(fraction, 0.0), 1.0)
        e = self.expo
        b = 1.0 - e
        den = b + math.sqrt(b * b + 4.0 * e * f)
        y = 2.0 * f / den if den > 0.0 else 0.0  # den = 0 only for e = 1 and f = 0
        a = self.spin_min + y * (self.spin_max - self.spin_min)
        return self.pwm_min_us + a * (self.pwm_max_us - self.pwm_min_us)

    def pwm_at_spin(self, spin: float) -> float:
        """PWM (µs, not rounded) for a normalised actuator output ``spin`` in [0, 1]."""
        return self.pwm_min_us + spin * (self.pwm_max_us - self.pwm_min_us)


def _quad_x_motors(arm_m: float) -> tuple[MotorSpec, ...]:
    """ArduPilot QUAD X: 1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW."""
    return (
        MotorSpec(45.0, arm_m, CCW),
        MotorSpec(-135.0, arm_m, CCW),
        MotorSpec(-45.0, arm_m, CW),
        MotorSpec(135.0, arm_m, CW),
    )


@dataclass(frozen=True)
class VehicleParams:
    """Rigid body, rotors and motor model of the simulated multirotor (defaults: the 1.4 kg quad X).

    ``max_thrust_n`` is the thrust of one healthy motor at full output; ``k_yaw_m`` the yaw reaction torque
    per newton of thrust (CCW: +k_yaw*T, CW: -k_yaw*T). ``motor_time_constant_s`` is the first-order lag of
    actual thrust towards the command (0: no lag). ``drag_n_per_m_s`` is the linear translational drag per
    axis against the airspeed, ``rot_damping_nm_per_rad_s`` the linear damping of the body rates.
    ``frame_class``/``frame_type`` are ArduPilot's FRAME_CLASS/FRAME_TYPE values (1/1 = quad X).
    """

    mass_kg: float = 1.4
    g_m_s2: float = 9.80665
    inertia_kg_m2: tuple[float, float, float] = (0.0211, 0.0219, 0.0366)
    motors: tuple[MotorSpec, ...] = field(default_factory=lambda: _quad_x_motors(0.225))
    max_thrust_n: float = 11.18
    k_yaw_m: float = 0.0161
    motor_time_constant_s: float = 0.03
    drag_n_per_m_s: float = 0.1
    rot_damping_nm_per_rad_s: float = 0.002
    thrust_curve: ThrustCurve = field(default_factory=ThrustCurve)
    frame_class: int = 1
    frame_type: int = 1

    def __post_init__(self) -> None:
        own = "VehicleParams"
        _check_finite(own, "mass_kg", self.mass_kg, low=0.0, low_open=True)
        _check_finite(own, "g_m_s2", self.g_m_s2, low=0.0)
        if len(self.inertia_kg_m2) != 3:
            raise ValueError(
                f"{own}.inertia_kg_m2: expected 3 diagonal values (Ixx, Iyy, Izz), got {self.inertia_kg_m2!r}"
            )
        for i, v in enumerate(self.inertia_kg_m2):
            _check_finite(own, f"inertia_kg_m2[{i}]", v, low=0.0, low_open=True)
        if not isinstance(self.motors, tuple) or len(self.motors) < 3:
            raise ValueError(f"{own}.motors: expected a tuple of >= 3 MotorSpec, got {self.motors!r}")
        for i, m in enumerate(self.motors):
            if not isinstance(m, MotorSpec):
                raise ValueError(f"{own}.motors[{i}]: expected a MotorSpec, got {m!r}")
        _check_finite(own, "max_thrust_n", self.max_thrust_n, low=0.0, low_open=True)
        _check_finite(own, "k_yaw_m", self.k_yaw_m, low=0.0, low_open=True)
        _check_finite(own, "motor_time_constant_s", self.motor_time_constant_s, low=0.0)
        _check_finite(own, "drag_n_per_m_s", self.drag_n_per_m_s, low=0.0)
        _check_finite(own, "rot_damping_nm_per_rad_s", self.rot_damping_nm_per_rad_s, low=0.0)
        if not isinstance(self.thrust_curve, ThrustCurve):
            raise ValueError(f"{own}.thrust_curve: expected a ThrustCurve, got {self.thrust_curve!r}")
        for name in ("frame_class", "frame_type"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"{own}.{name}: expected a non-negative int, got {v!r}")
        max_total = self.max_thrust_n * len(self.motors)
        weight = self.mass_kg * self.g_m_s2
        if weight >= max_total:
            raise ValueError(
                f"{own}.max_thrust_n: expected total thrust ({max_total:.3f} N) > weight ({weight:.3f} N), "
                f"got {self.max_thrust_n!r} per motor"
            )

    @property
    def n_motors(self) -> int:
        """Number of rotors."""
        return len(self.motors)

    @property
    def weight_n(self) -> float:
        """Weight m*g."""
        return self.mass_kg * self.g_m_s2

    @property
    def hover_thrust_fraction(self) -> float:
        """Thrust fraction per healthy motor that balances the weight (ArduPilot MOT_THST_HOVER)."""
        return self.weight_n / (self.n_motors * self.max_thrust_n)


def quad_x(**overrides: object) -> VehicleParams:
    """The nominal simulator quad X (1.4 kg, 0.225 m arms); keyword overrides replace any field."""
    return VehicleParams(**overrides)  # type: ignore[arg-type]


def vehicle_from_geometry(geometry: Iterable[tuple[float, float, str]], *, frame_class: int = 0,
                          frame_type: int = 1, **overrides: object) -> VehicleParams:
    """Vehicle with the rotors given as ``(angle_deg, arm_m, spin)`` in ArduPilot motor order."""
    motors = tuple(MotorSpec(float(a), float(r), s) for a, r, s in geometry)
    return VehicleParams(motors=motors, frame_class=frame_class, frame_type=frame_type,
                         **overrides)  # type: ignore[arg-type]


def hexa_x(arm_m: float = 0.225, **overrides: object) -> VehicleParams:
    """ArduPilot HEXA X (FRAME_CLASS 2, FRAME_TYPE 1) with the quad's body unless overridden."""
    geometry = [(90.0, arm_m, CW), (-90.0, arm_m, CCW), (-30.0, arm_m, CW),
                (150.0, arm_m, CCW), (30.0, arm_m, CCW), (-150.0, arm_m, CW)]
    return vehicle_from_geometry(geometry, frame_class=2, frame_type=1, **overrides)


def octo_x(arm_m: float = 0.225, **overrides: object) -> VehicleParams:
    """ArduPilot OCTA X (FRAME_CLASS 3, FRAME_TYPE 1) with the quad's body unless overridden."""
    geometry = [(22.5, arm_m, CW), (-157.5, arm_m, CW), (67.5, arm_m, CCW), (157.5, arm_m, CCW),
                (-22.5, arm_m, CCW), (-112.5, arm_m, CCW), (-67.5, arm_m, CW), (112.5, arm_m, CW)]
    return vehicle_from_geometry(geometry, frame_class=3, frame_type=1, **overrides)


def ardupilot_params(vehicle: VehicleParams) -> dict[str, float]:
    """ArduPilot parameter values describing the vehicle's motors (for PARAM_VALUE), name -> value."""
    c = vehicle.thrust_curve
    return {
        "MOT_THST_EXPO": c.expo,
        "MOT_SPIN_ARM": c.spin_arm,
        "MOT_SPIN_MIN": c.spin_min,
        "MOT_SPIN_MAX": c.spin_max,
        "MOT_PWM_MIN": float(c.pwm_min_us),
        "MOT_PWM_MAX": float(c.pwm_max_us),
        "MOT_THST_HOVER": vehicle.hover_thrust_fraction,
        "FRAME_CLASS": float(vehicle.frame_class),
        "FRAME_TYPE": float(vehicle.frame_type),
    }
