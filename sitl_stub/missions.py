"""Setpoint generators of the truth simulator: position NED, velocity feed-forward, yaw and arming vs time.

A mission is a sequence of straight legs flown with a trapezoidal speed profile; between legs the
position is held. Missions:

- ``hover``: starts airborne, trimmed and armed at 10 m altitude and holds position (estimator benchmarks).
- ``takeoff-hover-land``: starts disarmed on the ground, arms at 2 s, climbs to 10 m, hovers, lands
  near the end and disarms.
- ``box``: ground start, arm, take off, hover, a 10 m square at ~2 m/s, hover, land, disarm.

Durations adapt to the requested total: the hover phases absorb the spare time.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

__all__ = ["MISSIONS", "Leg", "Mission", "Setpoint", "box", "hover", "make_mission", "takeoff_hover_land"]

_ARM_T_S = 2.0
_SPOOL_S = 1.0
_LAND_BELOW_M = 0.5  # the landing leg aims this far below ground so the vehicle settles firmly
_DISARM_AFTER_S = 1.5
_END_MARGIN_S = 1.0


@dataclass(frozen=True)
class Setpoint:
    """What the mission asks of the controller at one instant."""

    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]
    yaw_rad: float
    armed: bool


def _vec3(owner: str, name: str, v: Sequence[float]) -> tuple[float, float, float]:
    """Validate a finite 3-vector and return it as a tuple of floats."""
    try:
        t = tuple(float(a) for a in v)
    except (TypeError, ValueError):
        raise ValueError(f"{owner}.{name}: expected 3 finite numbers, got {v!r}") from None
    if len(t) != 3 or not all(math.isfinite(a) for a in t):
        raise ValueError(f"{owner}.{name}: expected 3 finite numbers, got {v!r}")
    return t  # type: ignore[return-value]


@dataclass(frozen=True)
class Leg:
    """Straight move from ``start_ned_m`` to ``end_ned_m`` beginning at ``t_start_s``, trapezoidal speed."""

    t_start_s: float
    start_ned_m: tuple[float, float, float]
    end_ned_m: tuple[float, float, float]
    speed_m_s: float
    accel_m_s2: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "start_ned_m", _vec3("Leg", "start_ned_m", self.start_ned_m))
        object.__setattr__(self, "end_ned_m", _vec3("Leg", "end_ned_m", self.end_ned_m))
        for name in ("speed_m_s", "accel_m_s2"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"Leg.{name}: expected a finite number > 0, got {v!r}")
        if not (isinstance(self.t_start_s, int | float) and math.isfinite(self.t_start_s)
                and self.t_start_s >= 0):
            raise ValueError(f"Leg.t_start_s: expected a finite time >= 0 s, got {self.t_start_s!r}")

    @property
    def length_m(self) -> float:
        """Straight-line length of the leg."""
        return math.dist(self.start_ned_m, self.end_ned_m)

    def _profile(self) -> tuple[float, float, float]:
        """(peak speed, acceleration time, cruise time) of the trapezoid (triangle if the leg is short)."""
        length, v, a = self.length_m, self.speed_m_s, self.accel_m_s2
        if length >= v * v / a:
            return v, v / a, (length - v * v / a) / v
        v_peak = math.sqrt(length * a)
        return v_peak, v_peak / a, 0.0

    @property
    def duration_s(self) -> float:
        """Time the leg takes."""
        _, t_acc, t_cruise = self._profile()
        return 2.0 * t_acc + t_cruise

    @property
    def t_end_s(self) -> float:
        """Time the leg ends."""
        return self.t_start_s + self.duration_s

    def evaluate(self, t_s: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """(position, velocity) along the leg at absolute time ``t_s`` (clamped to the leg's span)."""
        length = self.length_m
        if length == 0.0:
            return self.start_ned_m, (0.0, 0.0, 0.0)
        v_peak, t_acc, t_cruise = self._profile()
        a = self.accel_m_s2
        tau = min(max(t_s - self.t_start_s, 0.0), 2.0 * t_acc + t_cruise)
        if tau < t_acc:
            s, v = 0.5 * a * tau * tau, a * tau
        elif tau < t_acc + t_cruise:
            s, v = 0.5 * a * t_acc * t_acc + v_peak * (tau - t_acc), v_peak
        else:
            td = 2.0 * t_acc + t_cruise - tau
            s, v = length - 0.5 * a * td * td, a * td
        u = tuple((e - b) / length for b, e in zip(self.start_ned_m, self.end_ned_m, strict=True))
        pos = tuple(b + s * c for b, c in zip(self.start_ned_m, u, strict=True))
        vel = tuple(v * c for c in u)
        return pos, vel  # type: ignore[return-value]


@dataclass(frozen=True)
class Mission:
    """A flight plan: start condition, arm/disarm times, legs (sorted, non-overlapping) and a fixed yaw.

    ``start_airborne`` missions start armed and trimmed in hover at ``start_ned_m``; ground missions start
    disarmed at rest. Armed for ``arm_t_s <= t < disarm_t_s``.
    """

    name: str
    duration_s: float
    start_ned_m: tuple[float, float, float]
    start_airborne: bool
    arm_t_s: float = 0.0
    disarm_t_s: float = math.inf
    legs: tuple[Leg, ...] = ()
    yaw_rad: float = 0.0
    _leg_starts: tuple[float, ...] = field(init=False, repr=False, compare=False, default=())

    def __post_init__(self) -> None:
        object.__setattr__(self, "start_ned_m", _vec3("Mission", "start_ned_m", self.start_ned_m))
        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ValueError(f"Mission.duration_s: expected a finite time > 0 s, got {self.duration_s!r}")
        if self.start_airborne and self.start_ned_m[2] >= 0.0:
            raise ValueError(
                f"Mission.start_ned_m: expected D < 0 (above ground) for an airborne start, got "
                f"{self.start_ned_m!r}"
            )
        if not self.start_airborne and self.start_ned_m[2] != 0.0:
            raise ValueError(f"Mission.start_ned_m: expected D = 0 for a ground start, "
                             f"got {self.start_ned_m!r}")
        if self.start_airborne and self.arm_t_s != 0.0:
            raise ValueError(f"Mission.arm_t_s: expected 0 for an airborne start, got {self.arm_t_s!r}")
        if not (self.arm_t_s >= 0 and self.disarm_t_s > self.arm_t_s):
            raise ValueError(
                f"Mission.disarm_t_s: expected > arm_t_s ({self.arm_t_s}) >= 0, got {self.disarm_t_s!r}"
            )
        for i in range(1, len(self.legs)):
            if self.legs[i].t_start_s < self.legs[i - 1].t_end_s - 1e-9:
                raise ValueError(
                    f"Mission.legs[{i}].t_start_s: expected >= end of leg {i - 1} "
                    f"({self.legs[i - 1].t_end_s:.3f} s), got {self.legs[i].t_start_s!r}"
                )
        if not math.isfinite(self.yaw_rad):
            raise ValueError(f"Mission.yaw_rad: expected a finite angle, got {self.yaw_rad!r}")
        object.__setattr__(self, "_leg_starts", tuple(leg.t_start_s for leg in self.legs))

    def armed(self, t_s: float) -> bool:
        """Whether the vehicle is armed at ``t_s``."""
        return self.arm_t_s <= t_s < self.disarm_t_s

    def setpoint(self, t_s: float) -> Setpoint:
        """Position, velocity feed-forward, yaw and arming at ``t_s``."""
        i = bisect.bisect_right(self._leg_starts, t_s) - 1
        if i < 0:
            pos, vel = self.start_ned_m, (0.0, 0.0, 0.0)
        else:
            pos, vel = self.legs[i].evaluate(t_s)
        return Setpoint(pos, vel, self.yaw_rad, self.armed(t_s))


def _check_duration(name: str, duration_s: float, minimum_s: float) -> float:
    """Raise ValueError unless ``duration_s`` is a finite time >= ``minimum_s``."""
    if not (isinstance(duration_s, int | float) and math.isfinite(duration_s) and duration_s >= minimum_s):
        raise ValueError(f"{name}.duration_s: expected a time >= {minimum_s:.1f} s, got {duration_s!r}")
    return float(duration_s)


def hover(duration_s: float = 60.0, altitude_m: float = 10.0, yaw_rad: float = 0.0) -> Mission:
    """Airborne, trimmed, armed hover at ``altitude_m`` above the origin for the whole duration."""
    duration_s = _check_duration("hover", duration_s, 0.0)
    if not (math.isfinite(altitude_m) and altitude_m > 0):
        raise ValueError(f"hover.altitude_m: expected a finite height > 0 m, got {altitude_m!r}")
    return Mission("hover", duration_s, (0.0, 0.0, -float(altitude_m)), True, yaw_rad=yaw_rad)


def _ground_mission(name: str, duration_s: float, altitude_m: float, route: Sequence[tuple[float, float]],
                    cruise_m_s: float, pause_s: float, yaw_rad: float) -> Mission:
    """Arm, climb, hover, fly ``route`` (N, E) with pauses, hover, land and disarm in ``duration_s``."""
    if not (math.isfinite(altitude_m) and altitude_m > 0):
        raise ValueError(f"{name}.altitude_m: expected a finite height > 0 m, got {altitude_m!r}")
    up, down = 1.5, 1.0  # m/s, like WPNAV_SPEED_UP / LAND_SPEED-ish
    a_z, a_xy = 1.0, 1.0
    top = (0.0, 0.0, -float(altitude_m))
    climb = Leg(_ARM_T_S + _SPOOL_S, (0.0, 0.0, 0.0), top, up, a_z)
    route_legs_rel: list[tuple[tuple[float, float, float], tuple[float, float, float]]] = []
    here = top
    for n, e in route:
        there = (float(n), float(e), top[2])
        route_legs_rel.append((here, there))
        here = there
    route_time = sum(Leg(0.0, s, e, cruise_m_s, a_xy).duration_s + pause_s for s, e in route_legs_rel)
    land_proto = Leg(0.0, here, (here[0], here[1], _LAND_BELOW_M), down, a_z)
    min_hover = 2.0
    fixed = climb.t_end_s + route_time + land_proto.duration_s + _DISARM_AFTER_S + _END_MARGIN_S
    duration_s = _check_duration(name, duration_s, fixed + 2 * min_hover)
    spare = duration_s - fixed
    hover_before = spare / 2.0 if route else spare
    t = climb.t_end_s + hover_before
    legs = [climb]
    for s, e in route_legs_rel:
        leg = Leg(t, s, e, cruise_m_s, a_xy)
        legs.append(leg)
        t = leg.t_end_s + pause_s
    if route:
        t += spare - hover_before
    land = Leg(t, land_proto.start_ned_m, land_proto.end_ned_m, down, a_z)
    legs.append(land)
    return Mission(name, duration_s, (0.0, 0.0, 0.0), False, arm_t_s=_ARM_T_S,
                   disarm_t_s=land.t_end_s + _DISARM_AFTER_S, legs=tuple(legs), yaw_rad=yaw_rad)


def takeoff_hover_land(duration_s: float = 60.0, altitude_m: float = 10.0, yaw_rad: float = 0.0) -> Mission:
    """Ground start; arm at 2 s, climb to ``altitude_m``, hover, land near the end and disarm."""
    return _ground_mission("takeoff-hover-land", duration_s, altitude_m, (), 2.0, 0.0, yaw_rad)


def box(duration_s: float = 90.0, altitude_m: float = 10.0, side_m: float = 10.0, speed_m_s: float = 2.0,
        yaw_rad: float = 0.0) -> Mission:
    """Ground start; take off, hover, fly a ``side_m`` square (N, E, S, W) at ``speed_m_s``, hover, land."""
    if not (math.isfinite(side_m) and side_m > 0):
        raise ValueError(f"box.side_m: expected a finite length > 0 m, got {side_m!r}")
    if not (math.isfinite(speed_m_s) and 0 < speed_m_s <= 5.0):
        raise ValueError(f"box.speed_m_s: expected a speed in (0, 5] m/s, got {speed_m_s!r}")
    route = ((side_m, 0.0), (side_m, side_m), (0.0, side_m), (0.0, 0.0))
    return _ground_mission("box", duration_s, altitude_m, route, speed_m_s, 2.0, yaw_rad)


MISSIONS: dict[str, Callable[..., Mission]] = {
    "hover": hover,
    "takeoff-hover-land": takeoff_hover_land,
    "box": box,
}
"""Mission factories by name; each takes ``duration_s`` first."""


def make_mission(name: str, duration_s: float | None = None) -> Mission:
    """The named mission, with its default duration unless ``duration_s`` is given."""
    try:
        factory = MISSIONS[name]
    except KeyError:
        raise ValueError(f"mission: expected one of {', '.join(MISSIONS)}, got {name!r}") from None
    return factory() if duration_s is None else factory(duration_s)
