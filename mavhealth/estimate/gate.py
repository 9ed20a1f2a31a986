"""The flight gate: disarmed / ground / airborne, from the armed bit, EXTENDED_SYS_STATE, the thrust
command and the height above the ground the vehicle stood on.

The filter runs only while the vehicle is armed and airborne — EXTENDED_SYS_STATE says IN_AIR, or, where
the vehicle does not send it, the mean thrust command has been above 70 % of the hover thrust for
``liftoff_s`` while armed (a log that starts mid-flight qualifies) — and more than ``ground_margin_m``
above the altitude it stood at before take-off (ground contact and ground effect are not in the model).
"""

from __future__ import annotations

import math
from typing import Final

MAV_LANDED_STATE_IN_AIR: Final = 2
MAV_LANDED_STATE_LANDING: Final = 4


class FlightGate:
    """disarmed / ground / airborne. ``current`` is the gate now; ``state`` what the flags and thrust
    alone say. The gate owns the ground's height: :meth:`position` takes every local position (a
    disarmed vehicle stands on the ground), :meth:`update` each step's. Until :meth:`configure` gives it
    the hover thrust (when the vehicle's model is known) it stays disarmed."""

    def __init__(self, hover_fraction: float | None = None, liftoff_s: float = 1.0,
                 ground_margin_m: float = 0.5):
        self.hover_fraction = hover_fraction
        self.liftoff_s = liftoff_s
        self.ground_margin_m = ground_margin_m
        self.state = "disarmed"
        self.current = "disarmed"
        self.ground_d_m: float | None = None  # NED down of the ground, seen before take-off
        self._high_since: float | None = None
        self._low_since: float | None = None

    def configure(self, hover_fraction: float) -> None:
        self.hover_fraction = hover_fraction

    def position(self, d_m: float, armed: bool) -> None:
        """A local position between steps: while disarmed, it is the ground's height."""
        if not armed and math.isfinite(d_m):
            self.ground_d_m = d_m

    def update(self, t_s: float, armed: bool, landed_state: int | None, u_mean: float,
               d_m: float | None = None) -> str:
        """The gate now (also kept as ``current``)."""
        self.current = self._update(t_s, armed, landed_state, u_mean, d_m)
        return self.current

    def _update(self, t_s, armed, landed_state, u_mean, d_m) -> str:
        self.state = self._flight_state(t_s, armed, landed_state, u_mean)
        if d_m is None or not math.isfinite(d_m):
            return self.state
        if self.state == "disarmed":
            self.ground_d_m = d_m  # a disarmed vehicle stands on the ground
        if self.ground_d_m is None:  # armed from the start (a log begun mid-flight): flags only
            return self.state
        above_m = self.ground_d_m - d_m
        if self.state == "airborne" and above_m < self.ground_margin_m:
            return "ground"  # airborne by the flags, but still (or again) at the ground
        if self.state == "ground" and above_m > 2.0 * self.ground_margin_m + 0.5:
            return "airborne"  # well clear of the ground whatever the thrust model says
        return self.state

    def _flight_state(self, t_s: float, armed: bool, landed_state: int | None, u_mean: float) -> str:
        if not armed:
            self._high_since = self._low_since = None
            return "disarmed"
        if landed_state is not None and landed_state != 0:
            air = landed_state in (MAV_LANDED_STATE_IN_AIR, MAV_LANDED_STATE_LANDING)
            return "airborne" if air else "ground"
        hover = self.hover_fraction
        assert hover is not None, "FlightGate.update() before configure()"  # the callers configure first
        high = u_mean >= 0.7 * hover
        low = u_mean < 0.4 * hover
        self._high_since = (self._high_since if self._high_since is not None else t_s) if high else None
        self._low_since = (self._low_since if self._low_since is not None else t_s) if low else None
        if self.state != "airborne" and self._high_since is not None \
                and t_s - self._high_since >= self.liftoff_s:
            return "airborne"
        if self.state == "airborne" and self._low_since is not None \
                and t_s - self._low_since >= self.liftoff_s:
            return "ground"
        return "ground" if self.state == "disarmed" else self.state
