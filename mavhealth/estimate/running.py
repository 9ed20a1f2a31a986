"""The median of a sliding window (of time, or of the last N values), kept sorted as values come and go,
instead of a list rebuilt and ``np.median`` taken at every step (44 µs a step over the NIS window of 5 s
at 50 Hz; this is ~2 µs).

The value is exactly ``np.median`` of the window's values: the middle one, or the mean of the two middle
ones, ``(a + b) / 2``, which is what numpy computes for two values; NaN while any value in the window is
NaN, as numpy gives.
"""

from __future__ import annotations

import math
from collections import deque


class WindowMedian:
    """Values stamped with a time; :meth:`push` keeps those of the last ``window_s`` (a value exactly
    ``window_s`` old stays, as ``t >= now - window_s`` does). Typed lists (compiled: unboxed floats;
    every step, and on the steady basis once per motor too): the times and values in arrival order from
    ``_head`` on (the values before it have left the window; dropped in bulk now and then)."""

    def __init__(self, window_s: float):
        self.window_s = window_s
        self._t: list[float] = []
        self._v: list[float] = []
        self._head = 0
        self._sorted: list[float] = []
        self._nan = 0

    def __len__(self) -> int:
        return len(self._t) - self._head

    def clear(self) -> None:
        self._t.clear()
        self._v.clear()
        self._head = 0
        self._sorted.clear()
        self._nan = 0

    def push(self, t_s: float, value: float) -> None:
        value = float(value)
        self._t.append(t_s)
        self._v.append(value)
        if value != value:  # NaN
            self._nan += 1
        else:
            insort_right(self._sorted, value)
        self.expire(t_s - self.window_s)

    def expire(self, before_s: float) -> None:
        """Drop the values stamped before ``before_s``."""
        t, v, s = self._t, self._v, self._sorted
        head, n = self._head, len(t)
        while head < n and t[head] < before_s:
            x = v[head]
            head += 1
            if x != x:
                self._nan -= 1
            else:
                del s[bisect_left(s, x)]
        if head > 256 and 2 * head > n:
            del t[:head]
            del v[:head]
            head = 0
        self._head = head

    def values_since(self, t_s: float) -> list[float]:
        """The window's values stamped at or after ``t_s``, oldest first."""
        t, v = self._t, self._v
        return [v[i] for i in range(self._head, len(t)) if t[i] >= t_s]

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
            old: float = self._q.popleft()
            del self._sorted[bisect_left(self._sorted, old)]
        self._q.append(value)
        insort_right(self._sorted, value)

    def median(self) -> float:
        return _median_of_sorted(self._sorted)


def bisect_left(a: list[float], x: float) -> int:
    """:func:`bisect.bisect_left` on a sorted list of floats, typed (compiled: a C loop, not a call)."""
    lo, hi = 0, len(a)
    while lo < hi:
        mid = (lo + hi) // 2
        if a[mid] < x:
            lo = mid + 1
        else:
            hi = mid
    return lo


def insort_right(a: list[float], x: float) -> None:
    """:func:`bisect.insort_right` (``insort``) on a sorted list of floats, typed."""
    lo, hi = 0, len(a)
    while lo < hi:
        mid = (lo + hi) // 2
        if x < a[mid]:
            hi = mid
        else:
            lo = mid + 1
    a.insert(lo, x)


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
