"""Per-motor loss-of-effectiveness (LOE) schedule of the truth simulator.

Spec strings (motors numbered from 1 as in ArduPilot):

- ``M:step:V@T``        motor M loses the fraction V in [0, 1] from time T (s) on;
- ``M:ramp:R@T[:CAP]``  from T the loss grows by R per second, capped at CAP (default 1.0);
- ``M:off@T`` / ``M:stuck@T``  the motor produces no thrust from T on (LOE 1.0; a stopped, stuck rotor).

Several specs combine: per motor the losses add up and the sum is clipped to [0, 1].
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

__all__ = ["KINDS", "FaultSchedule", "FaultSpec", "parse_fault_spec", "parse_faults"]

KINDS = ("step", "ramp", "off", "stuck")
_EXAMPLE = "expected MOTOR:KIND[:VALUE]@TIME[:CAP], e.g. 1:step:0.4@30, 2:ramp:0.02@30:0.6 or 3:off@40"


@dataclass(frozen=True)
class FaultSpec:
    """One fault: ``motor`` (1-based), ``kind``, start time, value (step: loss; ramp: loss per s), cap."""

    motor: int
    kind: str
    t_start_s: float
    value: float = 1.0
    cap: float = 1.0

    def __post_init__(self) -> None:
        if isinstance(self.motor, bool) or not isinstance(self.motor, int) or self.motor < 1:
            raise ValueError(f"FaultSpec.motor: expected a motor number >= 1, got {self.motor!r}")
        if self.kind not in KINDS:
            raise ValueError(f"FaultSpec.kind: expected one of {', '.join(KINDS)}, got {self.kind!r}")
        if not (math.isfinite(self.t_start_s) and self.t_start_s >= 0):
            raise ValueError(f"FaultSpec.t_start_s: expected a finite time >= 0 s, got {self.t_start_s!r}")
        if self.kind == "ramp":
            if not (math.isfinite(self.value) and self.value >= 0):
                raise ValueError(f"FaultSpec.value: expected a ramp rate >= 0 per s, got {self.value!r}")
        elif not (math.isfinite(self.value) and 0 <= self.value <= 1):
            raise ValueError(f"FaultSpec.value: expected a loss in [0, 1], got {self.value!r}")
        if self.kind in ("off", "stuck") and self.value != 1.0:
            raise ValueError(f"FaultSpec.value: expected 1.0 for kind {self.kind!r}, got {self.value!r}")
        if not (math.isfinite(self.cap) and 0 <= self.cap <= 1):
            raise ValueError(f"FaultSpec.cap: expected a loss in [0, 1], got {self.cap!r}")

    def loe(self, t_s: float) -> float:
        """This fault's loss at ``t_s`` (before combining)."""
        if t_s < self.t_start_s:
            return 0.0
        if self.kind == "ramp":
            return min(self.value * (t_s - self.t_start_s), self.cap)
        return self.value


def _number(spec: str, part: str, text: str, what: str) -> float:
    """Parse a finite float of a spec or raise ValueError naming the spec, the part and what was expected."""
    try:
        v = float(text)
    except ValueError:
        raise ValueError(f"fault spec {spec!r}: {part} {text!r} is not a number (expected {what})") from None
    if not math.isfinite(v):
        raise ValueError(f"fault spec {spec!r}: {part} {text!r} is not finite (expected {what})")
    return v


def parse_fault_spec(spec: str, n_motors: int) -> FaultSpec:
    """Parse one ``MOTOR:KIND[:VALUE]@TIME[:CAP]`` string for a frame with ``n_motors`` motors."""
    text = spec.strip()
    if text.count("@") != 1:
        problem = "missing '@' before the start time" if "@" not in text else "more than one '@'"
        raise ValueError(f"fault spec {spec!r}: {problem} ({_EXAMPLE})")
    head, tail = text.split("@")
    parts = [p.strip() for p in head.split(":")]
    if len(parts) < 2 or len(parts) > 3:
        raise ValueError(f"fault spec {spec!r}: {len(parts)} ':'-separated fields before '@' ({_EXAMPLE})")
    motor_text, kind = parts[0], parts[1].lower()
    try:
        motor = int(motor_text)
    except ValueError:
        raise ValueError(f"fault spec {spec!r}: motor {motor_text!r} is not an integer "
                         f"(expected 1..{n_motors})") from None
    if not 1 <= motor <= n_motors:
        raise ValueError(f"fault spec {spec!r}: motor {motor} is outside the frame's {n_motors} motors "
                         f"(expected 1..{n_motors})")
    if kind not in KINDS:
        raise ValueError(f"fault spec {spec!r}: kind {parts[1]!r} is unknown "
                         f"(expected one of {', '.join(KINDS)})")
    times = [p.strip() for p in tail.split(":")]
    if len(times) > 2 or (len(times) == 2 and kind != "ramp"):
        raise ValueError(f"fault spec {spec!r}: only a ramp takes a cap after the time ({_EXAMPLE})")
    t_start = _number(spec, "time", times[0], "a start time >= 0 s")
    if t_start < 0:
        raise ValueError(f"fault spec {spec!r}: time {times[0]!r} is negative (expected a start time >= 0 s)")
    cap = 1.0
    if len(times) == 2:
        cap = _number(spec, "cap", times[1], "a loss in [0, 1]")
        if not 0 <= cap <= 1:
            raise ValueError(f"fault spec {spec!r}: cap {times[1]!r} is outside [0, 1] "
                             "(expected a loss in [0, 1])")
    if kind in ("off", "stuck"):
        if len(parts) == 3:
            raise ValueError(f"fault spec {spec!r}: kind {kind!r} takes no value "
                             f"(expected {motor}:{kind}@TIME)")
        return FaultSpec(motor, kind, t_start)
    if len(parts) != 3:
        raise ValueError(f"fault spec {spec!r}: kind {kind!r} needs a value ({_EXAMPLE})")
    if kind == "step":
        value = _number(spec, "magnitude", parts[2], "a loss in [0, 1]")
        if not 0 <= value <= 1:
            raise ValueError(f"fault spec {spec!r}: magnitude {parts[2]!r} is outside [0, 1] "
                             "(expected a loss in [0, 1])")
    else:
        value = _number(spec, "rate", parts[2], "a ramp rate >= 0 per second")
        if value < 0:
            raise ValueError(f"fault spec {spec!r}: rate {parts[2]!r} is negative "
                             "(expected a ramp rate >= 0 per second)")
    return FaultSpec(motor, kind, t_start, value, cap)


@dataclass(frozen=True)
class FaultSchedule:
    """All faults of a run on a frame with ``n_motors`` motors; ``loe(t)`` combines them per motor."""

    n_motors: int
    specs: tuple[FaultSpec, ...] = ()

    def __post_init__(self) -> None:
        if isinstance(self.n_motors, bool) or not isinstance(self.n_motors, int) or self.n_motors < 1:
            raise ValueError(f"FaultSchedule.n_motors: expected an int >= 1, got {self.n_motors!r}")
        object.__setattr__(self, "specs", tuple(self.specs))
        for i, s in enumerate(self.specs):
            if not isinstance(s, FaultSpec):
                raise ValueError(f"FaultSchedule.specs[{i}]: expected a FaultSpec, got {s!r}")
            if s.motor > self.n_motors:
                raise ValueError(f"FaultSchedule.specs[{i}].motor: expected 1..{self.n_motors}, "
                                 f"got {s.motor}")

    @classmethod
    def parse(cls, specs: str | Iterable[str], n_motors: int) -> FaultSchedule:
        """Schedule from spec strings (an iterable, or one string with comma-separated specs)."""
        return parse_faults(specs, n_motors)

    def loe_list(self, t_s: float) -> list[float]:
        """LOE per motor at ``t_s`` as a list (sum of the motor's faults clipped to [0, 1])."""
        out = [0.0] * self.n_motors
        for s in self.specs:
            out[s.motor - 1] += s.loe(t_s)
        return [min(max(v, 0.0), 1.0) for v in out]

    def loe(self, t_s: float) -> np.ndarray:
        """LOE per motor at ``t_s`` (index 0 is motor 1)."""
        return np.array(self.loe_list(t_s))


def parse_faults(specs: str | Iterable[str] | None, n_motors: int) -> FaultSchedule:
    """Parse fault spec strings into a schedule; ``None`` or empty gives no faults."""
    if specs is None:
        items: list[str] = []
    elif isinstance(specs, str):
        items = [s for s in (p.strip() for p in specs.split(",")) if s]
    else:
        items = [s for s in specs]
        for s in items:
            if not isinstance(s, str):
                raise ValueError(f"fault spec: expected a string like 1:step:0.4@30, got {s!r}")
    return FaultSchedule(n_motors, tuple(parse_fault_spec(s, n_motors) for s in items))
