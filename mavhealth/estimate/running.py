"""The median of a sliding window (of time, or of the last N values), kept sorted as values come and go,
instead of a list rebuilt and ``np.median`` taken at every step (44 µs a step over the NIS window of 5 s
at 50 Hz; this is ~2 µs).

The value is exactly ``np.median`` of the window's values: the middle one, or the mean of the two middle
ones, ``(a + b) / 2``, which is what numpy computes for two values; NaN while any value in the window is
NaN, as numpy gives.
"""

from __future__ import annotations

import math
from bisect import bisect_left, insort
from collections import deque


class WindowMedian:
    """Values stamped with a time; :meth:`push` keeps those of the last ``window_s`` (a value exactly
    ``window_s`` old stays, as ``t >= now - window_s`` does)."""

    def __init__(self, window_s: float):
        self.window_s = window_s
        self._by_time: deque = deque()
        self._sorted: list[float] = []
        self._nan = 0

    def __len__(self) -> int:
        return len(self._by_time)

    def clear(self) -> None:
        self._by_time.clear()
        self._sorted.clear()
        self._nan = 0

    def push(self, t_s: float, value: float) -> None:
        value = float(value)
        self._by_time.append((t_s, value))
        if math.isnan(value):
            self._nan += 1
        else:
            insort(self._sorted, value)
        self.expire(t_s - self.window_s)

    def expire(self, before_s: float) -> None:
        """Drop the values stamped before ``before_s``."""
        q, s = self._by_time, self._sorted
        while q and q[0][0] < before_s:
            _, v = q.popleft()
            if math.isnan(v):
                self._nan -= 1
            else:
                del s[bisect_left(s, v)]

    def values_since(self, t_s: float) -> list[float]:
        """The window's values stamped at or after ``t_s``, oldest first."""
        return [v for t, v in self._by_time if t >= t_s]

    def median(self) -> float:
        """``np.median`` of the window's values (NaN when empty or when any is NaN)."""
        return math.nan if self._nan else _median_of_sorted(self._sorted)


class CountMedian:
    """The median of the last ``maxlen`` values (:meth:`append`), exactly ``np.median`` of them; the
    values must not be NaN."""

    def __init__(self, maxlen: int):
        self._q: deque = deque()
        self._sorted: list[float] = []
        self.maxlen = maxlen

    def __len__(self) -> int:
        return len(self._q)

    def append(self, value: float) -> None:
        value = float(value)
        if len(self._q) == self.maxlen:
            del self._sorted[bisect_left(self._sorted, self._q.popleft())]
        self._q.append(value)
        insort(self._sorted, value)

    def median(self) -> float:
        return _median_of_sorted(self._sorted)


def median_of(values) -> float:
    """``np.median`` of ``values`` (NaN when empty or when any is NaN), without numpy."""
    s = sorted(values)
    return math.nan if any(v != v for v in s) else _median_of_sorted(s)


def _median_of_sorted(s: list[float]) -> float:
    """``np.median`` of sorted values: the middle one, or ``(a + b) / 2`` of the two middle (NaN: none)."""
    n = len(s)
    if n == 0:
        return math.nan
    mid = n // 2
    return s[mid] if n % 2 else (s[mid - 1] + s[mid]) / 2.0
