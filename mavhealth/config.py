"""What a run of the health monitor is configured with (:class:`MonitorConfig`), checked when made."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from .errors import ConfigError
from .filters import DEFAULT_FILTER
from .health import HealthConfig
from .ids import OWN_COMPID
from .steady import STEADY_WINDOW_S, Baseline

# Slowest ATTITUDE / SERVO_OUTPUT_RAW rate the estimator is used at: bench/rates.py (simulator box flight)
# warns within 0.75 s at 4 Hz, 1.5 s at 2 Hz, and not at all at 1 Hz.
MIN_RATE_HZ = 4.0
# live links: how long (vehicle s) airborne steps wait for the vehicle's parameters (param_wait_s)
LIVE_PARAM_WAIT_S = 30.0


@dataclass(frozen=True)
class MonitorConfig:
    filter_name: str = DEFAULT_FILTER
    q_loe: float = 1e-7
    health: HealthConfig = field(default_factory=HealthConfig)
    sysid: int | None = None  # None: the first autopilot HEARTBEAT
    compid: int | None = None  # None: the component of the vehicle's first autopilot HEARTBEAT
    own_compid: int = OWN_COMPID
    gap_s: float = 0.5
    liftoff_s: float = 1.0
    settle_s: float = 1.0
    ground_margin_m: float = 0.5
    rollback_s: float = 0.5
    baseline: Baseline | None = None  # a healthy flight of this vehicle: report relative to it
    # None: on for a profile built from a log or with a baseline, off for a known vehicle
    relative_to_strongest: bool | None = None
    # "fast": health from the filter's LOE and σ each step; "steady": from the 10 s median
    # (mavhealth.steady); "auto": steady for a profile built from a log or with a baseline, else fast
    health_basis: str = "auto"
    steady_window_s: float = STEADY_WINDOW_S
    # live links: how long (vehicle s) airborne steps wait for the parameters a profile is built from
    # before the monitor gives up on them (0: not at all — a log has them all at the start)
    param_wait_s: float = 0.0
    # the slowest ATTITUDE rate health is judged at (a stream slower at its start is refused, one that
    # slows in flight pauses health); 0: no rate check (bench/rates.py measures the estimator below it)
    min_rate_hz: float = MIN_RATE_HZ
    # "auto": a vehicle whose profile was built from its log (and that has no --baseline) is identified
    # from its first settled seconds of flight and then judged on the fast basis
    # (mavhealth.estimate.identify); "off": never
    identify: str = "auto"

    def __post_init__(self) -> None:
        if self.identify not in ("auto", "off"):
            raise ConfigError("identify", "auto or off", self.identify)
        if self.health_basis not in ("auto", "fast", "steady"):
            raise ConfigError("health_basis", "auto, fast or steady", self.health_basis)
        if not (math.isfinite(self.min_rate_hz) and self.min_rate_hz >= 0):
            raise ConfigError("min_rate_hz", "a rate in Hz >= 0", self.min_rate_hz)
        if not (math.isfinite(self.steady_window_s) and self.steady_window_s > 0):
            raise ConfigError("steady_window_s", "a number of seconds > 0", self.steady_window_s)
