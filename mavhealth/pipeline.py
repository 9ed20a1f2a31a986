"""The health monitor's old import path: :mod:`mavhealth.monitor` (and :mod:`mavhealth.config`)."""

from .config import LIVE_PARAM_WAIT_S, MIN_RATE_HZ, MonitorConfig
from .estimate.gate import FlightGate
from .monitor import HealthMonitor

__all__ = ["LIVE_PARAM_WAIT_S", "MIN_RATE_HZ", "FlightGate", "HealthMonitor", "MonitorConfig"]
