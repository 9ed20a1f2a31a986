"""Crash safety of the MCAP: when the chunk in progress is finished and handed to the OS, and when the
file is fsync'd.

A hard kill (SIGKILL, power loss) leaves a file without its summary section, which mcap's indexed
reader refuses; what reached the disk is read linearly and rebuilt by ``mavhealth recover``
(:mod:`mavhealth.recover`). To bound what a kill loses, the chunk in progress is finished and handed
to the OS at least every ``flush_every_s`` (:data:`FLUSH_EVERY_S`) of wall time and every
``flush_every_log_s`` (:data:`FLUSH_EVERY_LOG_S`) of log time (whichever comes first; a replay runs
many times faster than the flight), and the file is fsync'd at such a flush at most once per
``fsync_every_s`` (:data:`FSYNC_EVERY_S`) of wall time (power loss). A kill then loses the chunk in
progress: at most ~1 s of the flight.
"""

from __future__ import annotations

import os
import time

from mavhealth.errors import ConfigError

FLUSH_EVERY_S = 0.5  # wall time between chunk flushes at most
FLUSH_EVERY_LOG_S = 1.0  # log (vehicle) time a chunk spans at most
FSYNC_EVERY_S = 1.0  # wall time between fsyncs at most (at a flush)


def check_periods(**periods: object) -> None:
    """Each period (by its keyword name) is a number of seconds > 0, or None (never)."""
    for field_name, value in periods.items():
        if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float))
                                  or not value > 0):
            raise ConfigError(field_name, "a number of seconds > 0, or None", value)


def seconds(period: object) -> float | None:
    """A period check_periods accepted, as a float (None stays None)."""
    if period is None:
        return None
    assert isinstance(period, (int, float))  # check_periods said so
    return float(period)


class FlushClock:
    """Says when the chunk in progress is due to be flushed and fsyncs after a flush when that is due
    (see the module doc); ``None`` for a period turns that trigger off."""

    __slots__ = ("_flush_wall_s", "_flush_log_ns", "_fsync_wall_s", "_pending", "_chunk_first_ns",
                 "_flushed_at", "_fsynced_at")

    def __init__(self, flush_every_s: float | None, flush_every_log_s: float | None,
                 fsync_every_s: float | None):
        self._flush_wall_s = flush_every_s
        self._flush_log_ns = None if flush_every_log_s is None else round(flush_every_log_s * 1e9)
        self._fsync_wall_s = fsync_every_s
        self._pending = 0  # messages in the chunk in progress
        self._chunk_first_ns = 0
        self._flushed_at = self._fsynced_at = time.monotonic()

    def added(self, ns: int) -> bool:
        """A message at ``ns`` went into the chunk in progress; True when the chunk is due to be flushed:
        it spans ``flush_every_log_s`` of log time or the last flush is ``flush_every_s`` old."""
        if self._pending == 0:
            self._chunk_first_ns = ns
        self._pending += 1
        log_ns = self._flush_log_ns
        due = log_ns is not None and ns - self._chunk_first_ns >= log_ns
        if not due and self._flush_wall_s is not None:
            now = time.monotonic()
            due = now - self._flushed_at >= self._flush_wall_s
        return due

    def flushed(self, stream) -> None:
        """The chunk in progress was written and ``stream`` flushed: a new chunk starts; ``stream`` is
        fsync'd if the last fsync is ``fsync_every_s`` old (streams without a descriptor are not)."""
        self._pending = 0
        now = self._flushed_at = time.monotonic()
        if self._fsync_wall_s is not None and now - self._fsynced_at >= self._fsync_wall_s:
            self._fsynced_at = now
            fileno = getattr(stream, "fileno", None)
            try:
                fd = fileno() if fileno is not None else None
            except (OSError, ValueError):  # BytesIO and other streams without a descriptor
                fd = None
            if fd is not None:
                os.fsync(fd)
