"""The ArduPilot DataFlash log as a source: :class:`DataflashSource` reads a ``.bin`` twice (the first
pass finds what the log is, the second makes the records) and yields ``(record, raw)`` in time order,
with the Heartbeats a DataFlash log has none of: first, at every arming change, once a second.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

from ...errors import InputError
from ...events import InputStats
from ...ids import DATAFLASH_MAGIC
from ..decode import raw_of
from ..magic import checked_log, file_starts_with
from ..records import Attitude, Heartbeat, LocalPosition, Raw, Record, ServoOutput
from .facts import LogFacts, _arming_story, _file_span_us, _first_pass
from .frame import FRAME_CLASS_NAMES
from .read import _Arming, _ordered, _read, _timed
from .reader import _matching, _open, _repair_index

log = logging.getLogger("mavhealth.ingest.dataflash")  # one logger for the package, as before its split

MAX_DATAFLASH_BYTES = 1 << 30  # DFReader's offset index costs ~40 bytes per message: ~0.5 GB at this size
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_STATE_STANDBY = 3
MAV_STATE_ACTIVE = 4
MAV_MODE_FLAG_SAFETY_ARMED = 128
HEARTBEAT_PERIOD_US = 1_000_000
LOST_MIN_S, LOST_FRACTION = 5.0, 0.05  # time not read beyond max(these) is reported in stats.stopped


def looks_like_dataflash(path: str | Path) -> bool:
    """Whether a file starts like an ArduPilot DataFlash binary log (the FMT message header A3 95 80)."""
    return file_starts_with(path, DATAFLASH_MAGIC)


class DataflashSource:
    """An ArduPilot DataFlash log (``.bin``), read to its end; see the package docstring for what is made of
    it. ``stats`` counts the messages used and the bad (corrupt regions, NaN fields, out of order);
    ``progress()`` is the fraction of the file read; ``facts`` is what the first pass found."""

    def __init__(self, path: str | Path):
        self.path, self.size = checked_log(path, MAX_DATAFLASH_BYTES, " from a DataFlash log")
        if not looks_like_dataflash(self.path):
            raise InputError(f"{self.path}: not an ArduPilot DataFlash log (it does not start with the "
                             "FMT header A3 95 80)")
        self.stats = InputStats()
        self.facts: LogFacts | None = None
        self.counts: Counter = Counter()  # records yielded, by type
        self.span_s: float | None = None  # vehicle time read: first to last data record yielded, s
        self.file_span_s: float | None = None  # vehicle time the file covers (first to last message), s
        self._t_first_us: int | None = None
        self._t_last_us: int | None = None
        self._reader = None
        self._done = False

    def progress(self) -> float:
        if self._done:
            return 1.0
        r = self._reader
        if r is None or not self.size:
            return 0.0
        return min(1.0, r.offset / self.size)

    def __iter__(self) -> Iterator[tuple[Record, Raw]]:
        self._done = False
        self.stats.stopped = None
        self.span_s = self.file_span_s = None
        self._t_first_us = self._t_last_us = None
        self._reader = reader = _open(self.path)
        try:
            self.stats.bad += _repair_index(reader, self.path)
            self.facts = facts = _first_pass(reader, self.path)
            log.info("%s: frame %s (from %s) → MAV_TYPE %d; %s; rates from %s, position from %s, "
                     "battery from %s", self.path.name, FRAME_CLASS_NAMES.get(facts.frame_class, "unknown"),
                     facts.frame_from, facts.mav_type, _arming_story(facts), facts.rate_type,
                     facts.position_type, facts.battery_type)
            file_span = _file_span_us(reader, facts)
            reader.rewind()
            stopped: list[str] = []
            msgs = _timed(_matching(reader, sorted(facts.types), stopped), facts, self.stats)
            yield from self._output(_ordered(_read(msgs, facts, self.stats), self.stats), facts)
            self._account(file_span, stopped)
        finally:
            self._done = True
            self._reader = None
            reader.close()
            log.info("%s: %s; %d bad", self.path.name,
                     ", ".join(f"{n} {t}" for t, n in sorted(self.counts.items())) or "no records",
                     self.stats.bad)

    def _account(self, file_span: tuple[int, int] | None, stopped: list[str]) -> None:
        """Compare the time span yielded with the one the file covers; set ``stats.stopped`` when reading
        ended early (the reader failed) or much of the log's time could not be read."""
        first, last = self._t_first_us, self._t_last_us
        self.span_s = (last - first) / 1e6 if first is not None else 0.0
        if file_span is not None:
            self.file_span_s = (file_span[1] - file_span[0]) / 1e6
        why = None
        if stopped:
            why = stopped[0]
        lost_s = (self.file_span_s or 0.0) - self.span_s
        if self.file_span_s and lost_s > max(LOST_MIN_S, LOST_FRACTION * self.file_span_s):
            read = f"read {self.span_s:.0f} s of the {self.file_span_s:.0f} s the log covers"
            why = f"{why}: {read}" if why else f"{read} (corrupt data)"
        if why:
            self.stats.stopped = why
            log.warning("%s: %s", self.path.name, why)

    def _output(self, items, facts: LogFacts) -> Iterator[tuple[Record, Raw]]:
        """Sorted items → records, with the Heartbeats: first, at arming changes, once a second; the
        message a record was made of becomes a :class:`~mavhealth.ingest.records.Raw` here."""
        armed = False
        infer = facts.first_arming is not True  # the log started armed, or has no arming event
        last_hb_us: int | None = None
        n_motors = len(facts.motor_channels)

        def heartbeat(source: str):
            hb = Heartbeat(facts.mav_type, MAV_AUTOPILOT_ARDUPILOTMEGA, armed,
                           MAV_STATE_ACTIVE if armed else MAV_STATE_STANDBY)
            self.counts["Heartbeat"] += 1
            return hb, Raw("HEARTBEAT", {
                "type": hb.mav_type, "autopilot": hb.autopilot,
                "base_mode": MAV_MODE_FLAG_SAFETY_ARMED if armed else 0, "system_status": hb.system_status,
                "synthesised_from": source})

        for t_us, _prio, _seq, rec, raw in items:
            if last_hb_us is None:
                last_hb_us = t_us
                yield heartbeat("start")
            if isinstance(rec, _Arming):
                if rec.armed != armed:
                    armed = rec.armed
                    last_hb_us = t_us
                    yield heartbeat(rec.source)
                continue
            if infer and not armed and isinstance(rec, ServoOutput) and n_motors and all(
                    rec.pwm_us[c] >= facts.spin_arm_pwm_us - 1 for c in facts.motor_channels):
                armed, infer = True, False
                last_hb_us = t_us
                log.info("%s: motors above the spin-arm PWM (%.0f µs) at %.3f s: armed from here",
                         self.path.name, facts.spin_arm_pwm_us, t_us / 1e6)
                yield heartbeat("RCOU")
            elif t_us - last_hb_us >= HEARTBEAT_PERIOD_US:
                last_hb_us = t_us
                yield heartbeat("clock")
            self.stats.messages += 1
            self.counts[type(rec).__name__] += 1
            if isinstance(rec, (Attitude, ServoOutput, LocalPosition)):
                if self._t_first_us is None:
                    self._t_first_us = t_us
                self._t_last_us = t_us
            yield rec, raw if type(raw) is Raw else raw_of(raw)
