"""The loop that drives a :class:`~mavhealth.pipeline.HealthMonitor` from a source into sinks.

Sinks are made once the vehicle is known (its motor count shapes the MCAP schema): the first estimate
calls ``make_sinks(monitor)``. Input messages that arrive before that are kept (at most
``buffer_limit``) and handed over then. Whatever happens — the end of the log, an error, Ctrl-C,
SIGTERM (the CLI turns it into KeyboardInterrupt) — every sink is closed with the summary, so the
MCAP and the summary JSON written so far stay complete and readable.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .errors import InputError
from .events import Alert, Estimate, InputMessage, InputStats
from .identity import source_uid, vehicle_identity
from .ingest.magic import file_starts_with
from .ingest.sources import message_fields, open_log
from .pipeline import HealthMonitor
from .sinks.summary import SummaryBuilder, write_summary
from .steady import Baseline

log = logging.getLogger(__name__)


def _t_of(rec, monitor: HealthMonitor) -> float:
    for attr, scale in (("t_boot_ms", 1e-3), ("t_boot_us", 1e-6)):
        v = getattr(rec, attr, None)
        if v is not None:
            return v * scale
    return monitor.t_s or 0.0


class Session:
    """One run, push-driven: ``push(rec, msg)`` each decoded record (and the message it came from),
    ``close(stats)`` once at the end, whatever ended it. Used by :func:`run` and by the MAVProxy module,
    which is handed packets one at a time."""

    def __init__(self, monitor: HealthMonitor, make_sinks: Callable[[HealthMonitor], list],
                 source_name: str, on_event: Callable | None = None, on_record: Callable | None = None,
                 buffer_limit: int = 5000):
        self.monitor = monitor
        self.make_sinks = make_sinks
        self.source_name = source_name
        self.on_event, self.on_record = on_event, on_record
        self.buffer_limit = buffer_limit
        self.sinks: list | None = None
        self.builder: SummaryBuilder | None = None
        self._pending: list[InputMessage] = []
        self._dropped = 0
        self.summary: dict | None = None

    def push(self, rec, msg) -> list:
        """Feed one record; returns the events it caused (already handed to the sinks)."""
        monitor = self.monitor
        if not monitor.accepts(rec):
            return []
        events = monitor.feed(rec)
        if self.on_record is not None:
            self.on_record(rec, monitor)
        m = InputMessage(_t_of(rec, monitor), msg.get_type(), message_fields(msg))
        if self.sinks is None:
            if len(self._pending) < self.buffer_limit:
                self._pending.append(m)
            else:
                self._dropped += 1
        else:
            for s in self.sinks:
                s.message(m)
        for ev in events:
            if self.sinks is None:
                self._open_sinks()
            if isinstance(ev, Estimate):
                self.builder.estimate(ev)
                for s in self.sinks:
                    s.estimate(ev)
            elif isinstance(ev, Alert):
                self.builder.alert(ev)
                for s in self.sinks:
                    s.alert(ev)
            if self.on_event is not None:
                self.on_event(ev, monitor)
        return events

    def _open_sinks(self) -> None:
        monitor = self.monitor
        self.sinks = self.make_sinks(monitor)
        self.builder = SummaryBuilder(self.source_name, monitor.profile.name, monitor.filter_name,
                                      monitor.profile.n_motors)
        for p in self._pending:
            for s in self.sinks:
                s.message(p)
        self._pending.clear()

    def close(self, stats: InputStats) -> dict:
        """The summary, handed to every sink's close (once; later calls return the same summary)."""
        if self.summary is not None:
            return self.summary
        if self._dropped:
            log.warning("%d input messages before the vehicle was identified were not logged", self._dropped)
        self.summary = _summary(self.builder, stats, self.monitor, self.source_name)
        for s in self.sinks or []:
            try:
                s.close(self.summary)
            except Exception as exc:  # one sink failing to close must not keep the others open
                log.error("closing %s failed: %s", type(s).__name__, exc)
        return self.summary


def run(source, monitor: HealthMonitor, make_sinks: Callable[[HealthMonitor], list],
        source_name: str, on_event: Callable | None = None, on_record: Callable | None = None,
        buffer_limit: int = 5000) -> dict:
    """Run to the end of ``source``; returns the summary dict (also handed to every sink's close)."""
    session = Session(monitor, make_sinks, source_name, on_event, on_record, buffer_limit)
    try:
        for rec, msg in source:
            session.push(rec, msg)
    finally:
        summary = session.close(source.stats)
    return summary


def _summary(builder, stats: InputStats, monitor: HealthMonitor, source_name: str) -> dict:
    total = InputStats(messages=stats.messages, bad=stats.bad, gaps=monitor.input_gaps)
    stopped = getattr(stats, "stopped", None)  # why reading ended early (an InputStats field being added)
    if stopped is not None:
        total.stopped = stopped
    summary = _result(builder, total, monitor, source_name)
    summary["notes"] = list(monitor.notes)
    summary["health_basis"] = monitor.basis
    if monitor.cfg.baseline is not None:
        b = monitor.cfg.baseline
        summary["baseline"] = {"source": b.source, "loe": list(b.loe), "sigma": list(b.sigma)}
    if monitor.profile_notes:
        summary["vehicle_from_log"] = {"taken": list(monitor.profile_notes[0]),
                                       "assumed": list(monitor.profile_notes[1])}
    return summary


def _result(builder, total: InputStats, monitor: HealthMonitor, source_name: str) -> dict:
    if builder is None:
        if monitor.profile is None:  # nothing was identified: no sink exists either
            from .sinks.summary import empty_result

            return empty_result(source_name, monitor.filter_name, total)
        builder = SummaryBuilder(source_name, monitor.profile.name, monitor.filter_name,
                                 monitor.profile.n_motors)
    return builder.result(total)


def read_baseline(path, make_monitor: Callable[[], HealthMonitor], allow_outlier: bool = False) -> Baseline:
    """A baseline from ``path``: a JSON file written by ``mavhealth baseline`` (recognised by its first
    byte), or a healthy flight's log, measured with ``make_monitor()`` (no baseline, steady basis) —
    refused if one motor stands out in it, unless ``allow_outlier`` (see :func:`baseline_from_log`).
    A file's outlier was judged when it was made."""
    p = Path(path)
    if p.is_file() and file_starts_with(p, b"{"):
        try:
            d = json.loads(p.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise InputError(f"baseline {p}: not a readable baseline file: {exc}") from None
        return Baseline.from_json(d, str(p))
    return baseline_from_log(open_log(p), make_monitor(), str(p), allow_outlier=allow_outlier)


def write_baseline(path, baseline: Baseline) -> None:
    """The baseline as JSON at ``path``, written atomically (as the summary is)."""
    write_summary(path, baseline.to_json())


def baseline_from_log(source, monitor: HealthMonitor, source_name: str, spread: str = "rms",
                      allow_outlier: bool = False) -> Baseline:
    """A healthy flight's :class:`~mavhealth.steady.Baseline`: ``monitor`` (same vehicle and filter, no
    baseline) is run on the steady basis over ``source`` and every steady window estimate is kept, with
    the vehicle's identity (:func:`mavhealth.identity.vehicle_identity`). A flight in which one motor's
    steady LOE is more than the monitor's warning level below the strongest is refused
    (:func:`mavhealth.steady.baseline_outlier`), unless ``allow_outlier`` (then kept and flagged)."""
    if monitor.cfg.baseline is not None or monitor.cfg.health_basis == "fast":
        raise ValueError("a baseline is measured by a monitor with no baseline, on the steady basis")
    windows, times = [], []

    def collect(ev, mon: HealthMonitor) -> None:
        if isinstance(ev, Estimate) and ev.gate == "airborne" and mon.steady_raw is not None:
            windows.append(mon.steady_raw)
            times.append(ev.t_s)

    run(source, monitor, lambda mon: [], source_name, on_event=collect)
    if monitor.basis != "steady":
        raise ValueError("a baseline is measured on the steady basis (health_basis 'steady' or 'auto' "
                         "with a profile from the log)")
    dt = np.diff(times)
    span_s = float(dt[(dt > 0) & (dt < 1.0)].sum()) if len(times) > 1 else 0.0
    return Baseline.from_windows(windows, source_name, span_s=span_s, spread=spread,
                                 window_s=monitor.cfg.steady_window_s,
                                 vehicle=monitor.profile.name if monitor.profile is not None else "",
                                 identity=vehicle_identity(monitor, source_uid(source)),
                                 allow_outlier=allow_outlier, outlier_loe=monitor.cfg.health.warning)
