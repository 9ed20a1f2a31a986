"""Whether the vehicle's ATTITUDE stream is fit to estimate from, as a flight goes on.

The estimator needs ATTITUDE at ``min_hz`` or more (``bench/rates.py``). A stream that *stops* while the
outputs go on, or *slows* below that rate, pauses health: nothing is judged on stale or too sparse data,
and the user is told once as it happens and once when it is back (a :class:`~mavhealth.events.Notice`
for the GCS and the console, a note for the summary). The rate at the start of a stream is judged by the
monitor before this watch takes over; this is what happens afterwards.
"""

from __future__ import annotations

import logging
from collections import deque
from statistics import median
from typing import Final

from mavhealth.events import Notice

log = logging.getLogger(__name__)

WINDOW_S: Final = 2.0  # the rate is the number of samples in the last WINDOW_S of vehicle time
# health resumes when the last RESUME_N samples came at RESUME_FACTOR × min_hz or more on average
# (above the pausing rate, so a stream near it does not flap)
RESUME_N: Final = 5
# ... and pauses it when also the median of the last SLOW_N intervals is longer than 1/min_hz
SLOW_N: Final = 4
RESUME_FACTOR: Final = 1.25
# a stream that pauses again and again (a flooded link) is said as it happens at most every QUIET_S,
# and in the summary in full for the first SAID pauses, then as a count
QUIET_S: Final = 30.0
SAID: Final = 2


class StreamWatch:
    """Pauses health while ATTITUDE is stopped or slow; says each pause and resume once.

    *Stopped*: an output frame arrives more than ``gap_s`` after the latest ATTITUDE (see
    :meth:`output`). *Slow*: over the last ``WINDOW_S`` of vehicle time fewer than ``min_hz`` samples a
    second arrived and the median of the last ``SLOW_N`` intervals is longer than ``1/min_hz`` — a
    single dropout in a 10 Hz log is a gap the filter restarts after, not a slow stream; a stream
    delivered in bursts errs on the side of not pausing. Resumes when the last ``RESUME_N`` samples came at
    ``RESUME_FACTOR × min_hz`` or more."""

    def __init__(self, min_hz: float, gap_s: float, notes: list[str] | None = None):
        self.min_hz = min_hz
        self.gap_s = gap_s
        self.notes: list[str] = [] if notes is None else notes  # what it said (for the summary)
        self.last_ms: int | None = None  # the latest ATTITUDE time
        self._times: deque[int] = deque()  # ATTITUDE times (ms) of the last WINDOW_S (and RESUME_N)
        self._gaps: deque[int] = deque(maxlen=SLOW_N)  # the intervals between the last SLOW_N + 1 times
        self._first_ms: int | None = None  # this stream's (this boot's) first ATTITUDE time
        self._paused_s: float | None = None  # paused since (the last good sample's time)
        self._why: str | None = None  # "stopped" or "slow"
        self.pauses = 0
        self.paused_total_s = 0.0  # time paused, over the pauses that ended
        self._announced_s: float | None = None  # when a pause was last said to the GCS / console
        self._announced = False  # the current pause was said (so its end is said too)

    @property
    def paused(self) -> bool:
        return self._paused_s is not None

    def attitude(self, t_ms: int) -> list[Notice]:
        """Take one ATTITUDE time; returns the notices it causes (slowed, or back)."""
        times = self._times
        if times and t_ms < times[-1]:
            times.clear()  # a reboot: its times start again (the monitor says the reboot)
            self._gaps.clear()
            self._first_ms = None
        if self._first_ms is None:
            self._first_ms = t_ms
        self.last_ms = t_ms
        if times:
            self._gaps.append(t_ms - times[-1])
        times.append(t_ms)
        while len(times) > RESUME_N and times[0] < t_ms - WINDOW_S * 1000:
            times.popleft()
        t_s = t_ms / 1000
        paused_s = self._paused_s
        if paused_s is not None:
            return self._maybe_resume(t_s, paused_s)
        if t_ms - self._first_ms < WINDOW_S * 1000:
            return []  # less than a window of this stream yet
        n = len(times)
        if n < SLOW_N + 1:
            return []
        # the median of the last SLOW_N intervals first: a fast stream stops here (no window walk); times
        # only leave the window from its old end, so these are the intervals of its last SLOW_N + 1
        gaps = self._gaps
        if self.min_hz <= 0 or max(gaps) / 1000 <= 1.0 / self.min_hz:
            return []  # no interval long: nor is their median (the common case, without sorting)
        median_s = median(gaps) / 1000
        if median_s <= 1.0 / self.min_hz:
            return []
        first = next(t for t in times if t >= t_ms - WINDOW_S * 1000)  # the oldest in the window
        in_window = sum(1 for t in times if t >= first)
        span_s = (t_ms - first) / 1000
        rate_hz = (in_window - 1) / span_s if span_s > 0 else 0.0
        if rate_hz >= self.min_hz or median_s <= 1.0 / self.min_hz:
            return []
        return self._pause(t_s, "slow", f"ATTITUDE slowed to {rate_hz:.1f} Hz at t = {t_s:.2f} s (the "
                           f"estimator needs {self.min_hz:g} Hz): nothing judged until "
                           "it is back", f"mavhealth: ATTITUDE {rate_hz:.1f} Hz, health paused")

    def output(self, t_s: float) -> list[Notice]:
        """Take one output frame's time; returns the notices it causes (ATTITUDE stopped)."""
        if self.last_ms is None or self._paused_s is not None or t_s - self.last_ms / 1000 <= self.gap_s:
            return []
        last_s = self.last_ms / 1000
        return self._pause(last_s, "stopped", f"ATTITUDE stopped at t = {last_s:.2f} s while "
                           "SERVO_OUTPUT_RAW went on: nothing judged until it comes back",
                           "mavhealth: no ATTITUDE, health paused", notice_s=t_s)

    def _pause(self, since_s: float, why: str, note: str, text: str, notice_s: float | None = None
               ) -> list[Notice]:
        self._paused_s, self._why = since_s, why
        self.pauses += 1
        if self.pauses <= SAID:
            self.notes.append(note)
        at_s = since_s if notice_s is None else notice_s
        last = self._announced_s
        self._announced = last is None or not (0 <= at_s - last < QUIET_S)
        if not self._announced:
            return []
        self._announced_s = at_s
        log.warning("%s", note)
        return [Notice(at_s, text)]

    def summary_notes(self) -> list[str]:
        """For the end of a run: how often ATTITUDE paused beyond the pauses said one by one."""
        if self.pauses <= SAID:
            return []
        return [f"ATTITUDE stopped or slowed {self.pauses} times in all ({self.paused_total_s:.1f} s of the "
                f"pauses that ended); the first {SAID} are said above"]

    def _maybe_resume(self, t_s: float, paused_s: float) -> list[Notice]:
        """``paused_s``: ``self._paused_s`` (not None: paused)."""
        times = self._times
        recent = [t for t in times if t / 1000 > paused_s]
        if len(recent) < RESUME_N:
            return []
        span_s = (recent[-1] - recent[-RESUME_N]) / 1000
        if self.min_hz > 0 and span_s > (RESUME_N - 1) / (RESUME_FACTOR * self.min_hz):
            return []
        what = "without it" if self._why == "stopped" else "slow"
        if self.pauses <= SAID:
            self.notes.append(f"ATTITUDE came back at t = {t_s:.2f} s after {t_s - paused_s:.1f} s "
                              f"{what}")
        self.paused_total_s += t_s - paused_s
        self._paused_s = self._why = None
        return [Notice(t_s, "mavhealth: ATTITUDE back, health resumed")] if self._announced else []


def reboot_note(old_s: float, new_s: float) -> str:
    """What is said when the vehicle's time went back (it rebooted)."""
    log.warning("the vehicle rebooted (time %.2f s -> %.2f s)", old_s, new_s)
    return (f"the vehicle rebooted (its time went back from {old_s:.2f} s to {new_s:.2f} s): the boots' "
            "times are kept apart; on a live link its streams are asked for again")


class RateCheck:
    """The rate at the start of the stream, judged once: the mean ATTITUDE rate over the first 50
    samples or 5 s of vehicle time, whichever comes first (a median would be fooled by the bursts a
    ground station's stream requests cause). A stream slower than ``min_hz`` is refused for the run,
    with a note. ``take(t_ms)``: True while the sample is not to be used (judging, or refused)."""

    def __init__(self, min_hz: float, notes: list[str]):
        self.min_hz = min_hz
        self.notes = notes
        self.too_slow_hz: float | None = None
        self.refusal: str | None = None  # the note that refused the stream, if it was
        self._times: list[int] | None = []  # None: judged

    def take(self, t_ms: int) -> bool:
        if self.min_hz <= 0:
            return False  # no rate check
        if self.too_slow_hz is not None:
            return True
        if self._times is None:
            return False
        times = self._times
        if times and t_ms < times[-1]:
            times.clear()  # a reboot while judging: start again
        times.append(t_ms)
        span_ms = times[-1] - times[0]
        if len(times) < 50 and span_ms < 5000:
            return True  # still judging: these samples are not used
        rate = 1000.0 * (len(times) - 1) / span_ms if span_ms > 0 else 0.0
        self._times = None  # judged once
        if rate < self.min_hz:
            self.too_slow_hz = rate
            self.refusal = (f"ATTITUDE arrives at {rate:.1f} Hz; the filter needs at least {self.min_hz:g} "
                            "Hz: no estimate during the flight, the flight judged on its steady balance only")
            self.notes.append(self.refusal)
            return True
        return False  # the sample that completed the judgement is used
