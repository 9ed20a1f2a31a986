"""Vehicle profiles: mass, inertia, motor geometry, thrust curve.

A :class:`VehicleProfile` is frozen and validated when built; every bad value is refused with a
:class:`~mavhealth.errors.ConfigError` naming the field. Profiles come from TOML files: the built-ins in
``mavhealth/profiles/`` by name (``uaf02e``, ``sitl-quad``) or any path.

Frames follow ArduPilot's AP_MotorsMatrix: a motor's arm angle is measured from the nose, positive to
the right (clockwise seen from above); body axes are FRD, so a motor at angle a and arm length l sits at
``x = l·cos a`` (forward), ``y = l·sin a`` (right). A CCW propeller (seen from above) puts a +yaw
(nose-right) reaction torque on the airframe: ArduPilot's ``AP_MOTORS_MATRIX_YAW_FACTOR_CCW = 1``.

Limit worth knowing: an equal LOE on every motor is indistinguishable from an error in K, in the mass or
in the battery voltage: all three scale the collective thrust the same way, so a model error of x % in
``max_thrust_n / mass_kg`` becomes an equal LOE of about x % on all motors, one for one. Calibration from
the vehicle's own hover (a later step) is what removes it.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from .errors import ConfigError
from .thrust import ThrustCurve

# ArduPilot AP_MotorsMatrix::setup_motors: (angle_deg, spin) per motor, spin +1 = CCW, -1 = CW.
FRAME_LAYOUTS: dict[str, tuple[tuple[float, int], ...]] = {
    "quad-x": ((45.0, 1), (-135.0, 1), (-45.0, -1), (135.0, -1)),
    "quad-plus": ((90.0, 1), (-90.0, 1), (0.0, -1), (180.0, -1)),
    "hexa-x": ((90.0, -1), (-90.0, 1), (-30.0, -1), (150.0, 1), (30.0, 1), (-150.0, -1)),
    "hexa-plus": ((0.0, -1), (180.0, 1), (-120.0, -1), (60.0, 1), (-60.0, 1), (120.0, -1)),
    # "clockwise X": motors numbered clockwise from the front right (FRAME_TYPE 14)
    "quad-cwx": ((45.0, 1), (135.0, -1), (-135.0, 1), (-45.0, -1)),
    "hexa-cwx": ((30.0, 1), (90.0, -1), (150.0, 1), (-150.0, -1), (-90.0, 1), (-30.0, -1)),
    "octo-x": ((22.5, -1), (-157.5, -1), (67.5, 1), (157.5, 1), (-22.5, 1), (-112.5, 1), (-67.5, -1),
               (112.5, -1)),
    "octo-plus": ((0.0, -1), (180.0, -1), (45.0, 1), (135.0, 1), (-45.0, 1), (-135.0, 1), (-90.0, -1),
                  (90.0, -1)),
}


@dataclass(frozen=True)
class Motor:
    """One motor: position in the body FRD frame (m) and spin (+1 CCW, -1 CW, seen from above)."""

    x_m: float
    y_m: float
    spin: int

    @classmethod
    def from_arm(cls, angle_deg: float, arm_m: float, spin: int) -> Motor:
        a = math.radians(angle_deg)
        return cls(arm_m * math.cos(a), arm_m * math.sin(a), spin)


def _positive(name: str, value: object, source: str | None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or value <= 0:
        raise ConfigError(name, "a finite number > 0", value, source)
    return float(value)


@dataclass(frozen=True)
class SensorNoise:
    """Standard deviation of what the vehicle reports (the filter's R): position (m), velocity (m/s),
    Euler angles (rad), body rates (rad/s). Defaults are typical of an autopilot EKF's outputs."""

    pos_m: float = 0.05
    vel_m_s: float = 0.05
    angle_rad: float = 0.005
    rate_rad_s: float = 0.02

    def __post_init__(self) -> None:
        for name in ("pos_m", "vel_m_s", "angle_rad", "rate_rad_s"):
            _positive(f"sensor_noise.{name}", getattr(self, name), None)

    def r_diag(self) -> tuple[float, ...]:
        """Variances of the twelve MAVLink outputs [N, E, D, φ, θ, ψ, vN, vE, vD, p, q, r]."""
        return ((self.pos_m ** 2,) * 3 + (self.angle_rad ** 2,) * 3 + (self.vel_m_s ** 2,) * 3
                + (self.rate_rad_s ** 2,) * 3)


@dataclass(frozen=True)
class VehicleProfile:
    """A multirotor as the estimator models it (paper eq. (1)–(2), generalised to n motors).

    ``max_thrust_n`` is the paper's K (thrust of one motor at full command), ``yaw_moment_m`` its Kψ
    (yaw reaction torque per newton of thrust), ``motor_tau_s`` the first-order lag between command and
    thrust (0: none, the paper's assumption).
    """

    name: str
    mass_kg: float
    inertia_kg_m2: tuple[float, float, float]
    max_thrust_n: float
    yaw_moment_m: float
    motors: tuple[Motor, ...]
    g_m_s2: float = 9.80665
    thrust: ThrustCurve = field(default_factory=ThrustCurve)
    motor_tau_s: float = 0.0
    sensor_noise: SensorNoise = field(default_factory=SensorNoise)
    description: str = ""
    source: str | None = None
    trim_rad_s2: tuple[float, float, float] = (0.0, 0.0, 0.0)  # see ModelParams.trim_rad_s2

    def __post_init__(self) -> None:
        src = self.source
        if not isinstance(self.name, str) or not self.name:
            raise ConfigError("name", "a non-empty string", self.name, src)
        _positive("mass_kg", self.mass_kg, src)
        _positive("g_m_s2", self.g_m_s2, src)
        _positive("max_thrust_n", self.max_thrust_n, src)
        _positive("yaw_moment_m", self.yaw_moment_m, src)
        if len(self.inertia_kg_m2) != 3:
            raise ConfigError("inertia_kg_m2", "three values [Jxx, Jyy, Jzz]", self.inertia_kg_m2, src)
        for axis, j in zip(("Jxx", "Jyy", "Jzz"), self.inertia_kg_m2, strict=True):
            _positive(f"inertia_kg_m2.{axis}", j, src)
        if isinstance(self.motor_tau_s, bool) or not isinstance(self.motor_tau_s, (int, float)) \
                or not math.isfinite(self.motor_tau_s) or self.motor_tau_s < 0:
            raise ConfigError("motor_tau_s", "a finite number >= 0", self.motor_tau_s, src)
        if len(self.trim_rad_s2) != 3 or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                for v in self.trim_rad_s2):
            raise ConfigError("trim_rad_s2", "three finite values [roll, pitch, yaw]", self.trim_rad_s2, src)
        if len(self.motors) < 4:
            raise ConfigError("motors", "at least 4 motors", len(self.motors), src)
        for i, m in enumerate(self.motors, start=1):
            if m.spin not in (1, -1):
                raise ConfigError(f"motors[{i}].spin", "'ccw' (+1) or 'cw' (-1)", m.spin, src)
        rank = np.linalg.matrix_rank(self.mixer_unit())
        if rank < 4:
            raise ConfigError("motors", "a geometry whose mixer has rank 4 (thrust, roll, pitch, yaw)",
                              f"rank {rank}", src)
        if self.hover_fraction >= 1.0:
            need = self.mass_kg * self.g_m_s2 / self.n_motors
            raise ConfigError("max_thrust_n", f"> mass·g / n_motors = {need:.3g} N (else it cannot hover)",
                              self.max_thrust_n, src)

    @property
    def n_motors(self) -> int:
        return len(self.motors)

    @property
    def hover_fraction(self) -> float:
        """Thrust fraction of each motor at hover with the thrust shared equally."""
        return self.mass_kg * self.g_m_s2 / (self.n_motors * self.max_thrust_n)

    def mixer_unit(self) -> np.ndarray:
        """4×n map from per-motor thrust (N) to [collective thrust (N), roll, pitch, yaw torque (N m)].

        Thrust acts along −z (FRD), so a motor at (x, y) makes roll torque −y·T and pitch torque x·T;
        its yaw torque is spin·Kψ·T.
        """
        b = np.empty((4, self.n_motors))
        for i, m in enumerate(self.motors):
            b[:, i] = (1.0, -m.y_m, m.x_m, m.spin * self.yaw_moment_m)
        return b

    def mixer(self) -> np.ndarray:
        """The paper's eq. (2) matrix: K · :meth:`mixer_unit`, mapping commands u ∈ [0, 1] to forces."""
        return self.max_thrust_n * self.mixer_unit()

    # -- loading ------------------------------------------------------------------------------------
    @classmethod
    def from_dict(cls, data: dict, source: str | None = None) -> VehicleProfile:
        def need(key: str):
            if key not in data:
                raise ConfigError(key, "a value (the field is missing)", None, source)
            return data[key]

        known = {"name", "description", "mass_kg", "g_m_s2", "inertia_kg_m2", "max_thrust_n",
                 "yaw_moment_m", "motor_tau_s", "frame", "motors", "thrust", "sensor_noise", "trim_rad_s2"}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(unknown[0], f"one of {sorted(known)}", "an unknown field", source)
        motors = _motors_from(data, source)
        thrust = _thrust_from(data.get("thrust", {}), source)
        inertia = need("inertia_kg_m2")
        if not isinstance(inertia, (list, tuple)):
            raise ConfigError("inertia_kg_m2", "a list [Jxx, Jyy, Jzz]", inertia, source)
        return cls(
            name=need("name"), mass_kg=need("mass_kg"), inertia_kg_m2=tuple(inertia),
            max_thrust_n=need("max_thrust_n"), yaw_moment_m=need("yaw_moment_m"), motors=motors,
            g_m_s2=data.get("g_m_s2", 9.80665), thrust=thrust, motor_tau_s=data.get("motor_tau_s", 0.0),
            sensor_noise=_noise_from(data.get("sensor_noise", {}), source),
            description=data.get("description", ""), source=source,
            trim_rad_s2=tuple(data.get("trim_rad_s2", (0.0, 0.0, 0.0))),
        )

    @classmethod
    def from_toml(cls, path: str | Path) -> VehicleProfile:
        path = Path(path)
        try:
            with path.open("rb") as fh:
                data = tomllib.load(fh)
        except FileNotFoundError:
            raise ConfigError("vehicle", "an existing TOML file or a built-in name "
                              f"({', '.join(builtin_names())})", str(path)) from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError("vehicle", "valid TOML", f"{path}: {exc}") from None
        return cls.from_dict(data, source=str(path))


def _motors_from(data: dict, source: str | None) -> tuple[Motor, ...]:
    if "frame" in data and "motors" in data:
        raise ConfigError("frame/motors", "either a [frame] layout or a [[motors]] list, not both",
                          "both", source)
    if "frame" in data:
        frame = data["frame"]
        layout = frame.get("layout")
        if layout not in FRAME_LAYOUTS:
            raise ConfigError("frame.layout", f"one of {sorted(FRAME_LAYOUTS)}", layout, source)
        arm = _positive("frame.arm_m", frame.get("arm_m"), source)
        return tuple(Motor.from_arm(a, arm, s) for a, s in FRAME_LAYOUTS[layout])
    if "motors" in data:
        out = []
        for i, m in enumerate(data["motors"], start=1):
            spin_name = m.get("spin")
            spins = {"ccw": 1, "cw": -1}
            if spin_name not in spins:
                raise ConfigError(f"motors[{i}].spin", "'ccw' or 'cw'", spin_name, source)
            if "angle_deg" in m:
                arm = _positive(f"motors[{i}].arm_m", m.get("arm_m"), source)
                out.append(Motor.from_arm(float(m["angle_deg"]), arm, spins[spin_name]))
            elif "x_m" in m and "y_m" in m:
                out.append(Motor(float(m["x_m"]), float(m["y_m"]), spins[spin_name]))
            else:
                raise ConfigError(f"motors[{i}]", "angle_deg + arm_m, or x_m + y_m", m, source)
        return tuple(out)
    raise ConfigError("frame", "a [frame] table (layout, arm_m) or a [[motors]] list", None, source)


def _noise_from(t: dict, source: str | None) -> SensorNoise:
    fields = {"pos_m", "vel_m_s", "angle_rad", "rate_rad_s"}
    unknown = sorted(set(t) - fields)
    if unknown:
        raise ConfigError(f"sensor_noise.{unknown[0]}", f"one of {sorted(fields)}", "an unknown field",
                          source)
    try:
        return SensorNoise(**t)
    except ConfigError as exc:
        raise ConfigError(exc.field, exc.expected, exc.got, source) from None


def _thrust_from(t: dict, source: str | None) -> ThrustCurve:
    kind = t.get("kind", "linear")
    fields = {"kind", "pwm_min_us", "pwm_max_us", "spin_min", "spin_max", "expo",
              "batt_volt_max", "batt_volt_min"}
    unknown = sorted(set(t) - fields)
    if unknown:
        raise ConfigError(f"thrust.{unknown[0]}", f"one of {sorted(fields)}", "an unknown field", source)
    if kind == "ardupilot":
        base = ThrustCurve.ardupilot()
    elif kind == "px4":
        base = ThrustCurve.px4()
    elif kind == "linear":
        base = ThrustCurve.linear()
    else:
        raise ConfigError("thrust.kind", "'linear', 'ardupilot' or 'px4'", kind, source)
    values = {k: getattr(base, k) for k in fields}
    values.update(t)
    try:
        return ThrustCurve(**values)
    except ConfigError as exc:
        raise ConfigError(exc.field, exc.expected, exc.got, source) from None


def builtin_names() -> list[str]:
    root = resources.files("mavhealth") / "profiles"
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def load_profile(name_or_path: str | Path) -> VehicleProfile:
    """A built-in profile by name (``uaf02e``, ``sitl-quad``) or a TOML file by path."""
    text = str(name_or_path)
    if text in builtin_names():
        ref = resources.files("mavhealth") / "profiles" / f"{text}.toml"
        with resources.as_file(ref) as path:
            return VehicleProfile.from_toml(path)
    return VehicleProfile.from_toml(Path(text))
