"""Replaying a log at the pace it was flown: :class:`Paced` wraps any source and holds each record back
until its vehicle time is due on the host clock, ``speed`` times real time (as pymavlink's
``mavplayback`` does with a tlog's stamps).

The clock is the vehicle's own: the ``t_boot_ms`` of its ATTITUDE records (the estimator's clock), of
the system and component ``follows(rec)`` accepts (default: those of the first ATTITUDE). Records
without a time, and those of other components, pass at once. The vehicle time going back (a reboot) or
jumping ahead by more than ``max_gap_s`` (a hole in the log) re-anchors the pace there, so a log with
a gap is not replayed as dead air. A consumer slower than the pace is not made to catch up by bursts
larger than it already is: a record already due passes at once.

Host time is only used here (``time.monotonic``); the records and their vehicle times are untouched.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator

from .errors import ConfigError
from .ingest.records import Attitude

MAX_GAP_S = 5.0  # vehicle seconds; a longer jump is not waited for
WAIT_STEP_S = 0.05  # longest single sleep: a stop() is seen within this


def _attitude_ms(rec) -> int | None:
    return rec.t_boot_ms if isinstance(rec, Attitude) else None


class Paced:
    """``source`` (an iterable of ``(record, raw)``), paced at ``speed`` times its vehicle time.

    Everything else of the source (``stats``, ``progress()``, ``path``, …) is read through; ``stop()``
    ends a wait at once and is passed on to the source if it has one. ``clock`` and ``sleep`` are for
    tests."""

    def __init__(self, source, speed: float = 1.0, follows: Callable[[object], bool] | None = None,
                 max_gap_s: float = MAX_GAP_S, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep):
        if not (math.isfinite(speed) and speed > 0):
            raise ConfigError("speed", "a factor of real time > 0", speed)
        self.source = source
        self.speed = speed
        self.follows = follows
        self.max_gap_s = max_gap_s
        self._clock, self._sleep = clock, sleep
        self._stopped = False
        self._anchor: tuple[float, float] | None = None  # (vehicle s, host s) the pace is measured from
        self._last_s: float | None = None
        self._who: tuple[int, int] | None = None  # the followed (sysid, compid), by default
        self.waited_s = 0.0  # host seconds spent holding records back

    def __getattr__(self, name):  # stats, progress, path, stamp_s, ... of the source
        if name == "source":  # not set yet (during unpickling, say): no recursion
            raise AttributeError(name)
        return getattr(self.source, name)

    def stop(self) -> None:
        self._stopped = True
        stop = getattr(self.source, "stop", None)
        if callable(stop):
            stop()

    def _followed(self, rec) -> bool:
        if self.follows is not None:
            return self.follows(rec)
        who = (getattr(rec, "sysid", None), getattr(rec, "compid", None))
        if self._who is None:
            self._who = who
        return who == self._who

    def _wait_until(self, due_s: float) -> None:
        while not self._stopped:
            left = due_s - self._clock()
            if left <= 0:
                return
            step = min(left, WAIT_STEP_S)
            self._sleep(step)
            self.waited_s += step

    def __iter__(self) -> Iterator:
        for rec, raw in self.source:
            t_ms = _attitude_ms(rec)
            if t_ms is not None and not self._stopped and self._followed(rec):
                t_s = t_ms / 1000.0
                last = self._last_s
                if self._anchor is None or t_s < last - 1.0 or t_s - last > self.max_gap_s:
                    self._anchor = (t_s, self._clock())  # first, after a reboot or over a hole
                else:
                    t0_s, host0_s = self._anchor
                    self._wait_until(host0_s + (t_s - t0_s) / self.speed)
                self._last_s = t_s
            yield rec, raw
