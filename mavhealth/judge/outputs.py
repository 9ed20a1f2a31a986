"""The output checks of a flight: the anomaly detector (:class:`~mavhealth.health.OutputAnomalies`:
a motor at the bottom, at the top or frozen) and the motors' latest thrust fractions, which the other
rules read (which motors are at their floor or their top)."""

from __future__ import annotations

import numpy as np

from ..health import OutputAnomalies


class OutputChecks:
    """``frac`` is None while the outputs are not being checked (not airborne, a stale stream)."""

    def __init__(self, n_motors: int):
        self.n_motors = n_motors
        self.anomalies: OutputAnomalies | None = None  # made at the first airborne output frame
        self.frac: np.ndarray | None = None

    def off(self) -> None:
        """Not checking (on the ground, a stale stream): the detector forgets its windows."""
        if self.anomalies is not None:
            self.anomalies.reset()
        self.frac = None

    def take(self, frac: np.ndarray, floor_us: float) -> None:
        """An airborne output frame's thrust fractions (``floor_us``: the output's floor, for the
        detector made at the first one)."""
        if self.anomalies is None:
            self.anomalies = OutputAnomalies(self.n_motors, floor_us=floor_us)
        self.frac = frac

    def at_bottom(self) -> np.ndarray:
        if self.frac is None:
            return np.zeros(self.n_motors, dtype=bool)
        return self.anomalies.at_bottom(self.frac)

    def at_top(self) -> np.ndarray | None:
        return None if self.frac is None else self.anomalies.at_top(self.frac)

    def active(self, motor: int) -> bool:
        """An output failure of ``motor`` (1-based) is announced and holds."""
        return self.anomalies is not None and bool(self.anomalies.active[motor - 1])
