"""Airframes the estimator does not know: a frame's nominal body scaled, mis-balanced and spread.

An airframe spec (``--airframe``) is comma-separated ``KEY=VALUE`` items, every key optional:

- ``mass``, ``inertia``, ``arm``, ``thrust``, ``yaw``, ``drag``: factors (1.0 = nominal) on the frame's
  mass, all three inertia axes, arm length, maximum thrust per motor, yaw moment coefficient ``k_yaw``
  and translational drag;
- ``lag``: motor time constant in s (replaces the nominal one, 0.03 s); ``delay``: pure transport delay
  in s between the PWM command and the motor starting to respond (rounded to whole physics steps);
- ``cg``: horizontal centre-of-gravity offset in mm, its direction drawn from the airframe's random
  stream; or ``cgx`` / ``cgy`` in mm explicitly (body x forward, y right). The moment arms are measured
  from the CG, so the motors on the heavy side run harder for as long as the vehicle flies;
- ``spread``: motor-to-motor thrust spread: each motor's healthy maximum thrust is multiplied by a
  factor drawn uniformly from [1 - spread, 1 + spread].

The airframe's random stream is the SeedSequence child :data:`STREAM_AIRFRAME` of the run's seed (the
sensor noise and gusts use children 0 and 1), so adding an airframe never changes the other streams
and one seed always gives one airframe. The controller of the simulator may know the true mass,
inertia, arm, thrust and lag (a tuned vehicle) -- :attr:`Airframe.params` -- but never the CG offset or
the spread, which its integrators absorb. A motor's loss of effectiveness stays relative to that
motor's own healthy thrust (its spread factor included): neither the CG offset nor the spread is LOE.

Own code: never imports ``mavhealth``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np

from .params import MotorSpec, VehicleParams

__all__ = [
    "AIRFRAME_KEYS",
    "HOVER_FRACTION_MAX",
    "STREAM_AIRFRAME",
    "STREAM_ESTIMATOR",
    "STREAM_VIBRATION",
    "Airframe",
    "AirframeSpec",
    "parse_airframe",
    "seed_stream",
]

STREAM_AIRFRAME = 2
"""SeedSequence child of the seed drawing the airframe (CG direction, then the spread factors)."""
STREAM_ESTIMATOR = 3
"""SeedSequence child of the seed drawing the noise of the controller's state estimate."""
STREAM_VIBRATION = 4
"""SeedSequence child of the seed drawing the vibration's per-motor frequency, phase and axis mix."""

HOVER_FRACTION_MAX = 0.9
"""Largest fraction of its maximum thrust any motor may need in a steady hover (else: cannot hover)."""

_FACTOR_MAX = 10.0
_LAG_MAX_S = 0.5
_DELAY_MAX_S = 0.2
_CG_MAX_MM = 500.0
_SPREAD_MAX = 0.5

# key -> (field, low, high, low_open, what): the range and wording of each key's value.
_KEYS: dict[str, tuple[str, float, float, bool, str]] = {
    "mass": ("mass", 0.0, _FACTOR_MAX, True, "a factor"),
    "inertia": ("inertia", 0.0, _FACTOR_MAX, True, "a factor"),
    "arm": ("arm", 0.0, _FACTOR_MAX, True, "a factor"),
    "thrust": ("thrust", 0.0, _FACTOR_MAX, True, "a factor"),
    "yaw": ("yaw", 0.0, _FACTOR_MAX, True, "a factor"),
    "drag": ("drag", 0.0, 100.0, False, "a factor"),
    "lag": ("lag_s", 0.0, _LAG_MAX_S, False, "a motor time constant in s"),
    "delay": ("delay_s", 0.0, _DELAY_MAX_S, False, "a transport delay in s"),
    "cg": ("cg_mm", 0.0, _CG_MAX_MM, False, "a CG offset in mm"),
    "cgx": ("cgx_mm", -_CG_MAX_MM, _CG_MAX_MM, False, "a forward CG offset in mm"),
    "cgy": ("cgy_mm", -_CG_MAX_MM, _CG_MAX_MM, False, "a rightward CG offset in mm"),
    "spread": ("spread", 0.0, _SPREAD_MAX, False, "a thrust spread"),
}
AIRFRAME_KEYS: tuple[str, ...] = tuple(_KEYS)
"""The keys of an airframe spec, in the order of the help text."""

_EXAMPLE = "e.g. mass=1.3,inertia=0.7,arm=1.2,thrust=0.8,yaw=1.3,lag=0.05,delay=0.02,cg=10,spread=0.04"


def seed_stream(seed: int, index: int) -> np.random.SeedSequence:
    """Child ``index`` of ``SeedSequence(seed)`` (what ``SeedSequence(seed).spawn(index + 1)[index]`` is)."""
    return np.random.SeedSequence(seed, spawn_key=(index,))


def _range_text(low: float, high: float, low_open: bool) -> str:
    return f"{'(' if low_open else '['}{low:g}, {high:g}]"


def _in_range(key: str, v: object) -> bool:
    """Whether ``v`` is a valid value of the spec key ``key``."""
    _f, lo, hi, lo_open, _what = _KEYS[key]
    return (not isinstance(v, bool) and isinstance(v, int | float) and math.isfinite(v)
            and (v > lo if lo_open else v >= lo) and v <= hi)


def _expected(key: str) -> str:
    """``what in [low, high]`` of the spec key ``key``, for error messages."""
    _f, lo, hi, lo_open, what = _KEYS[key]
    return f"{what} in {_range_text(lo, hi, lo_open)}"


@dataclass(frozen=True)
class AirframeSpec:
    """What an airframe spec asks for, before the random draws (the defaults are the nominal frame).

    ``lag_s`` None keeps the frame's motor time constant. ``cg_mm`` is a magnitude whose direction is
    drawn at :meth:`realise`; ``cgx_mm`` / ``cgy_mm`` give the offset explicitly (not with ``cg_mm``).
    """

    mass: float = 1.0
    inertia: float = 1.0
    arm: float = 1.0
    thrust: float = 1.0
    yaw: float = 1.0
    drag: float = 1.0
    lag_s: float | None = None
    delay_s: float = 0.0
    cg_mm: float | None = None
    cgx_mm: float | None = None
    cgy_mm: float | None = None
    spread: float = 0.0

    def __post_init__(self) -> None:
        key_of = {f: k for k, (f, *_rest) in _KEYS.items()}
        for f in fields(self):
            v = getattr(self, f.name)
            if v is None and f.name in ("lag_s", "cg_mm", "cgx_mm", "cgy_mm"):
                continue
            key = key_of[f.name]
            if not _in_range(key, v):
                raise ValueError(f"AirframeSpec.{f.name} (key {key}): expected {_expected(key)}, got {v!r}")
            object.__setattr__(self, f.name, float(v))
        if self.cg_mm is not None and (self.cgx_mm is not None or self.cgy_mm is not None):
            raise ValueError("AirframeSpec.cg_mm: expected either cg (magnitude, random direction) or "
                             "cgx/cgy, got both")

    @property
    def neutral(self) -> bool:
        """Whether the spec is the nominal frame (every factor 1, nominal lag, no delay, CG or spread)."""
        return self == AirframeSpec()

    def to_text(self) -> str:
        """The spec as ``KEY=VALUE,...`` (the keys that differ from the default; "" for the nominal)."""
        default = AirframeSpec()
        items = []
        for key, (f, *_rest) in _KEYS.items():
            v = getattr(self, f)
            if v != getattr(default, f):
                items.append(f"{key}={v:g}")
        return ",".join(items)

    def realise(self, base: VehicleParams, seed: int) -> Airframe:
        """The airframe flown on the frame ``base`` with the random draws of ``seed``.

        ValueError ("cannot hover: ...") when the result cannot hold a steady hover with every motor
        below :data:`HOVER_FRACTION_MAX` of its maximum thrust.
        """
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ValueError(f"AirframeSpec.realise.seed: expected an int >= 0, got {seed!r}")
        rng = np.random.default_rng(seed_stream(int(seed), STREAM_AIRFRAME))
        # Fixed draw order, whatever the spec uses: the CG direction, then one spread draw per motor.
        cg_angle = float(rng.uniform(-math.pi, math.pi))
        u = rng.uniform(-1.0, 1.0, base.n_motors)
        factors = (tuple(1.0 + self.spread * float(a) for a in u) if self.spread > 0
                   else (1.0,) * base.n_motors)
        if self.cg_mm is not None:
            cg = (1e-3 * self.cg_mm * math.cos(cg_angle), 1e-3 * self.cg_mm * math.sin(cg_angle))
        else:
            cg = (1e-3 * (self.cgx_mm or 0.0), 1e-3 * (self.cgy_mm or 0.0))
        mass_kg = base.mass_kg * self.mass
        max_thrust_n = base.max_thrust_n * self.thrust
        total_n = math.fsum(max_thrust_n * f for f in factors)
        if total_n <= mass_kg * base.g_m_s2:
            raise ValueError(f"cannot hover: the {base.n_motors} motors give {total_n:.3g} N at full thrust, "
                             f"the {mass_kg:.3g} kg vehicle weighs {mass_kg * base.g_m_s2:.3g} N")
        params = replace(
            base,
            mass_kg=mass_kg,
            inertia_kg_m2=tuple(v * self.inertia for v in base.inertia_kg_m2),  # type: ignore[arg-type]
            motors=tuple(MotorSpec(m.angle_deg, m.arm_m * self.arm, m.spin) for m in base.motors),
            max_thrust_n=max_thrust_n,
            k_yaw_m=base.k_yaw_m * self.yaw,
            drag_n_per_m_s=base.drag_n_per_m_s * self.drag,
            motor_time_constant_s=base.motor_time_constant_s if self.lag_s is None else self.lag_s,
        )
        return Airframe(self, base, params, cg, factors, self.delay_s)


def parse_airframe(text: str) -> AirframeSpec:
    """Parse ``KEY=VALUE,...`` (keys :data:`AIRFRAME_KEYS`, case-insensitive) into a spec.

    ValueError naming the bad item and what was expected. An empty text is the nominal airframe.
    """
    if not isinstance(text, str):
        raise ValueError(f"airframe spec: expected a string KEY=VALUE,..., got {text!r}")
    values: dict[str, float] = {}
    for item in (p.strip() for p in text.split(",")):
        if not item:
            continue
        key, sep, value = (a.strip() for a in item.partition("="))
        key = key.lower()
        if not sep or not key:
            raise ValueError(f"item {item!r}: expected KEY=VALUE ({_EXAMPLE})")
        if key not in _KEYS:
            raise ValueError(f"key {key!r} is unknown (expected one of {', '.join(AIRFRAME_KEYS)})")
        if key in values:
            raise ValueError(f"key {key!r} given twice")
        try:
            v = float(value)
        except ValueError:
            raise ValueError(f"{key}={value!r} is not a number (expected {_expected(key)})") from None
        if not _in_range(key, v):
            raise ValueError(f"{key}={value!r} is out of range (expected {_expected(key)})")
        values[key] = v
    if "cg" in values and ("cgx" in values or "cgy" in values):
        raise ValueError("cg with cgx/cgy: give either cg (magnitude mm, random direction) or cgx/cgy")
    return AirframeSpec(**{_KEYS[k][0]: v for k, v in values.items()})


@dataclass(frozen=True)
class Airframe:
    """A realised airframe: the true body, its CG offset, per-motor thrust factors and command delay.

    ``params`` is the true vehicle without the CG offset and the spread (mass, inertia, arms, thrust,
    ``k_yaw``, drag and lag as flown): what the vehicle's own controller is tuned with. ``nominal`` is
    the frame before the factors. ``cg_offset_m`` is the CG (x forward, y right) relative to the frame's
    centre, ``thrust_factors`` multiply each motor's healthy maximum thrust.
    """

    spec: AirframeSpec
    nominal: VehicleParams
    params: VehicleParams
    cg_offset_m: tuple[float, float]
    thrust_factors: tuple[float, ...]
    delay_s: float

    def __post_init__(self) -> None:
        n = self.params.n_motors
        if len(self.thrust_factors) != n or not all(math.isfinite(f) and f > 0 for f in self.thrust_factors):
            raise ValueError(f"Airframe.thrust_factors: expected {n} finite factors > 0, "
                             f"got {self.thrust_factors!r}")
        if len(self.cg_offset_m) != 2 or not all(math.isfinite(v) for v in self.cg_offset_m):
            raise ValueError(f"Airframe.cg_offset_m: expected 2 finite numbers (x, y), "
                             f"got {self.cg_offset_m!r}")
        if not (math.isfinite(self.delay_s) and 0 <= self.delay_s <= _DELAY_MAX_S):
            raise ValueError(f"Airframe.delay_s: expected a delay in [0, {_DELAY_MAX_S:g}] s, "
                             f"got {self.delay_s!r}")
        fr = self.hover_fractions()
        worst = int(np.argmax(fr))
        if fr[worst] > HOVER_FRACTION_MAX:
            raise ValueError(
                f"cannot hover: motor {worst + 1} would need {100 * fr[worst]:.1f} % of its maximum thrust "
                f"(at most {100 * HOVER_FRACTION_MAX:.0f} %) to hold a {self.params.mass_kg:.3g} kg vehicle "
                f"level")
        least = int(np.argmin(fr))
        if fr[least] < 0.0:
            cx, cy = self.cg_offset_m
            raise ValueError(f"cannot hover: motor {least + 1} would need negative thrust to balance the CG "
                             f"offset ({1e3 * cx:.0f}, {1e3 * cy:.0f}) mm")

    @property
    def n_motors(self) -> int:
        """Number of rotors."""
        return self.params.n_motors

    @property
    def motor_max_thrust_n(self) -> tuple[float, ...]:
        """Each motor's healthy maximum thrust (N): the true ``max_thrust_n`` times its spread factor."""
        t = self.params.max_thrust_n
        return tuple(t * f for f in self.thrust_factors)

    def delay_steps(self, physics_hz: int) -> int:
        """The transport delay in whole physics steps at ``physics_hz``."""
        return int(round(self.delay_s * physics_hz))

    @property
    def hover_thrust_fraction(self) -> float:
        """The collective thrust fraction balancing the weight, ``m g / sum(T_max_i)`` (MOT_THST_HOVER)."""
        return self.params.weight_n / math.fsum(self.motor_max_thrust_n)

    def hover_fractions(self) -> np.ndarray:
        """Per motor, the fraction of its own maximum thrust in a steady level hover (no wind, no LOE).

        Least-norm solution of: total thrust = weight, zero roll/pitch torque about the CG, zero yaw torque.
        """
        cx, cy = self.cg_offset_m
        p = self.params
        tmax = self.motor_max_thrust_n
        b = np.array([[t for t in tmax],
                      [-(m.y_m - cy) * t for m, t in zip(p.motors, tmax, strict=True)],
                      [(m.x_m - cx) * t for m, t in zip(p.motors, tmax, strict=True)],
                      [m.yaw_sign * p.k_yaw_m * t for m, t in zip(p.motors, tmax, strict=True)]])
        return np.linalg.pinv(b) @ np.array([p.weight_n, 0.0, 0.0, 0.0])
