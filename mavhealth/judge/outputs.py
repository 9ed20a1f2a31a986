"""The output checks of a flight: the anomaly detector (:class:`~mavhealth.health.OutputAnomalies`:
a motor at the bottom, at the top or frozen) and the motors' latest thrust fractions, which the other
rules read (which motors are at their floor or their top)."""

from __future__ import annotations

import numpy as np

from ..health import OutputAnomalies
from ..plain import float_list


class OutputChecks:
    """``frac`` is None while the outputs are not being checked (not airborne, a stale stream). Which
    motors are at their bottom or their top is worked out once per frame (the rules ask it several
    times a step), as plain lists (:meth:`bottom_flags`, :meth:`top_flags`) and as arrays."""

    # set by the ``frac`` setter (None: not worked out yet for this frame, or not checking)
    _frac: list[float] | None
    _bottom: list[bool] | None
    _top: list[bool] | None
    _bottom_array: np.ndarray | None

    def __init__(self, n_motors: int):
        self.n_motors = n_motors
        self.anomalies: OutputAnomalies | None = None  # made at the first airborne output frame
        self.frac = None

    @property
    def frac(self) -> list[float] | None:
        """The frame's thrust fractions (plain floats; the list is the checks' own: not to be changed)."""
        return self._frac

    @frac.setter
    def frac(self, value) -> None:  # a sequence or an array of floats, or None
        self._frac = None if value is None else float_list(value)
        self._bottom = self._top = self._bottom_array = None

    def off(self) -> None:
        """Not checking (on the ground, a stale stream): the detector forgets its windows."""
        if self.anomalies is not None:
            self.anomalies.reset()
        self.frac = None

    def take(self, frac, floor_us: float) -> None:
        """An airborne output frame's thrust fractions (``floor_us``: the output's floor, for the
        detector made at the first one)."""
        if self.anomalies is None:
            self.anomalies = OutputAnomalies(self.n_motors, floor_us=floor_us)
        self.frac = frac

    def _flags(self) -> tuple[list[bool], list[bool]]:
        """Works out (and keeps) the frame's ``(bottom, top)`` flags; only while checking (a frame taken)."""
        frac, anomalies = self._frac, self.anomalies
        assert frac is not None and anomalies is not None  # take() makes the detector before its frame
        flags = anomalies.ends(frac)
        self._bottom, self._top = flags
        return flags

    def bottom_flags(self) -> list[bool]:
        """Per motor: at the bottom of its range (all False while not checking)."""
        if self._frac is None:
            return [False] * self.n_motors
        if self._bottom is None:
            return self._flags()[0]
        return self._bottom

    def top_flags(self) -> list[bool] | None:
        """Per motor: at the top of its range (None while not checking)."""
        if self._frac is None:
            return None
        if self._top is None:
            return self._flags()[1]
        return self._top

    def at_bottom(self) -> np.ndarray:
        if self._frac is None:
            return np.zeros(self.n_motors, dtype=bool)
        if self._bottom_array is None:
            self._bottom_array = np.array(self.bottom_flags(), dtype=bool)
        return self._bottom_array

    def at_top(self) -> np.ndarray | None:
        top = self.top_flags()
        return None if top is None else np.array(top, dtype=bool)

    def active(self, motor: int) -> bool:
        """An output failure of ``motor`` (1-based) is announced and holds."""
        return self.anomalies is not None and bool(self.anomalies.active[motor - 1])
