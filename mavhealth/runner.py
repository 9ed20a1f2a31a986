"""The loop that drives a :class:`~mavhealth.pipeline.HealthMonitor` from a source into sinks.

Sinks are made once the vehicle is known (its motor count shapes the MCAP schema): the first estimate
calls ``make_sinks(monitor)``. Input messages that arrive before that are kept (at most
``buffer_limit``) and handed over then. Whatever happens — the end of the log, an error, Ctrl-C,
SIGTERM — every sink is closed with the summary, so the MCAP and the summary JSON written so far stay
complete and readable.

Signals: the CLI's SIGTERM / SIGINT handler calls :meth:`StopRequest.request` on :data:`STOP`; while a
:func:`run` is going that only sets a flag (and stops a live source's wait for input), which the loop
checks between records, so a write in progress (a chunk being flushed) finishes. The run then closes
its outputs with the summary marked ``"interrupted": "SIGTERM"`` (or ``"SIGINT"``) and raises
:class:`Interrupted` (a ``KeyboardInterrupt``).

Crash safety: when the sinks are made, and then every :data:`CHECKPOINT_EVERY_S` of wall time, the
summary so far (also every :data:`CHECKPOINT_EVERY_ESTIMATES` estimates) is handed to every sink that
has a ``checkpoint(summary)`` method (the summary JSON,
rewritten marked ``"complete": false``); the final summary is marked ``"complete": true``. A checkpoint's
cost stays bounded however long the flight: its flight medians are taken over at most
:data:`CHECKPOINT_SAMPLES` samples per motor (the final summary's over all), and on a live link the file
is written by the summary sink's own thread (``run_sinks(background_checkpoints=True)``).

Output failures: a sink whose write raises ``OSError`` (a full disk, an unwritable path: an
:class:`~mavhealth.errors.OutputError`), or that could not be opened
(:class:`~mavhealth.sinks.FailedOutput`), is dropped: said once (a log warning), noted in the
summary (``notes`` and ``output_errors``), and the run goes on with the others — the link and the
ground station are still served. A sink that fails to close is added to the returned summary's
``output_errors`` after the others closed.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputError, Interrupted, UsageError  # Interrupted: raised here, defined there
from .events import Alert, Estimate, InputMessage, InputStats, Notice, RunInfo
from .identity import source_uid, vehicle_identity
from .ingest.records import Raw
from .ingest.sources import open_log
from .pipeline import HealthMonitor
from .sinks import FailedOutput
from .sinks.summary import SummaryBuilder, write_summary
from .sinks.summary.verdict import add_balance
from .steady import Baseline

log = logging.getLogger(__name__)

CHECKPOINT_EVERY_S = 2.0  # wall time between rewrites of the summary so far, at most
CHECKPOINT_EVERY_ESTIMATES = 1000  # estimates between them, at most (a replay runs faster than the flight)
# a checkpoint's flight medians over at most ~this many samples per motor, evenly spaced: its cost on the
# packet thread stays bounded over a long flight (over all of them, a 1-hour flight's took ~10 ms); the
# final summary takes every sample
CHECKPOINT_SAMPLES = 2_000


class StopRequest:
    """A signal's request that the running :func:`run` end (one per process, as signals are: :data:`STOP`).

    ``request(name)`` records it and returns True while a run is going (it ends at its next record; a
    source with a ``stop()`` method, such as a live link, stops waiting for input), False when none is
    (the caller ends the process its own way)."""

    def __init__(self) -> None:
        self.signal_name: str | None = None
        self._sources: list = []

    def request(self, signal_name: str) -> bool:
        if not self._sources:
            return False
        if self.signal_name is None:
            self.signal_name = signal_name
        for source in self._sources:
            stop = getattr(source, "stop", None)
            if callable(stop):
                stop()
        return True

    def enter(self, source) -> None:
        self._sources.append(source)

    def leave(self, source) -> str | None:
        """Unregisters ``source``; the request's signal name (cleared once no run is left), or None."""
        self._sources.remove(source)
        name = self.signal_name
        if not self._sources:
            self.signal_name = None
        return name


STOP = StopRequest()


def _output_kind(sink) -> str:
    kind = getattr(sink, "kind", None)
    if isinstance(kind, str):
        return kind
    return {"McapSink": "mcap", "SummarySink": "summary", "GcsSink": "gcs"}.get(type(sink).__name__,
                                                                              type(sink).__name__)


def _output_path(sink) -> str:
    path = getattr(sink, "path", None)
    if path is None and _output_kind(sink) == "mcap":
        path = getattr(sink, "name", None)
    return "" if path is None else str(path)


def _t_of(rec, monitor: HealthMonitor) -> float:
    for attr, scale in (("t_boot_ms", 1e-3), ("t_boot_us", 1e-6)):
        v = getattr(rec, attr, None)
        if v is not None:
            return v * scale
    return monitor.t_s or 0.0


class Session:
    """One run, push-driven: ``push(rec, raw)`` each decoded record (and the
    :class:`~mavhealth.ingest.records.Raw` it was made of),
    ``close(stats)`` once at the end, whatever ended it. Used by :func:`run` and by the MAVProxy module,
    which is handed packets one at a time."""

    def __init__(self, monitor: HealthMonitor, make_sinks: Callable[[HealthMonitor], list],
                 source_name: str, on_event: Callable | None = None, on_record: Callable | None = None,
                 buffer_limit: int = 5000, stats: InputStats | None = None,
                 checkpoint_every_s: float = CHECKPOINT_EVERY_S):
        """``stats``: the source's live counts, for the summaries written during the run (default: the
        records pushed so far); ``checkpoint_every_s``: wall time between those summaries."""
        self.monitor = monitor
        self.make_sinks = make_sinks
        self.source_name = source_name
        self.on_event, self.on_record = on_event, on_record
        self.buffer_limit = buffer_limit
        self.sinks: list | None = None
        self.builder: SummaryBuilder | None = None
        self._pending: list[tuple[float, Raw]] = []  # (t_s, raw) until the sinks are open
        self._dropped = 0
        self.summary: dict | None = None
        self.stats = stats
        self.checkpoint_every_s = checkpoint_every_s
        self._pushed = 0
        self._next_checkpoint = 0.0
        self._estimates_since_checkpoint = 0
        self.output_errors: list[dict] = []
        self._output_notes: list[str] = []
        self._want_messages = True  # some sink takes input messages (known once the sinks are open)

    def push(self, rec, raw) -> list:
        """Feed one record; returns the events it caused (already handed to the sinks). ``rec`` None: a
        message of a type the records do not use (a source asked to keep them, for ``--record all``):
        only recorded, at the time of the vehicle's last step, by the sinks that take input messages."""
        monitor = self.monitor
        if rec is None:
            self._message(None, raw)
            return []
        events = monitor.feed(rec)
        if not monitor.last_accepted:
            return []
        self._pushed += 1
        if self.on_record is not None:
            self.on_record(rec, monitor)
        self._message(rec, raw)
        for ev in events:
            if self.sinks is None and monitor.profile is None:  # a notice before the vehicle is modelled
                if self.on_event is not None:
                    self.on_event(ev, monitor)
                continue
            if self.sinks is None:
                self._open_sinks()
            if isinstance(ev, Estimate):
                builder = self.builder
                assert builder is not None  # made with the sinks
                builder.estimate(ev)
                self._each("estimate", ev)
                self._estimates_since_checkpoint += 1
            elif isinstance(ev, Alert):
                builder = self.builder
                assert builder is not None  # made with the sinks
                builder.alert(ev)
                self._each("alert", ev)
            elif isinstance(ev, Notice):
                self._each("notice", ev)
            if self.on_event is not None:
                self.on_event(ev, monitor)
        if self.sinks is not None and (time.monotonic() >= self._next_checkpoint
                                       or self._estimates_since_checkpoint >= CHECKPOINT_EVERY_ESTIMATES):
            self.checkpoint()
        return events

    def _message(self, rec, raw) -> None:
        """The input message to the sinks that record them, or to the buffer while none is open."""
        if self.sinks is None:
            if len(self._pending) < self.buffer_limit:  # its fields taken only if a sink wants them
                self._pending.append((_t_of(rec, self.monitor), raw))
            else:
                self._dropped += 1
        elif self._want_messages:  # an input message only for sinks that record them (its fields cost)
            self._each("message", InputMessage(_t_of(rec, self.monitor), raw.type, raw.fields))

    def _each(self, method: str, item) -> None:
        """``sink.<method>(item)`` on every sink; one that raises OSError is dropped (see the module doc)."""
        failed: list[tuple[Any, OSError]] | None = None
        sinks = self.sinks
        assert sinks is not None  # called once the sinks are open
        for s in sinks:
            if not hasattr(s, method):  # an optional event (a Notice) for a sink that takes none
                continue
            try:
                getattr(s, method)(item)
            except OSError as exc:
                failed = (failed or []) + [(s, exc)]
        for s, err in failed or ():
            self._drop(s, err)

    def _drop(self, sink, exc: BaseException) -> None:
        """An output that failed: said once, noted in the summary, closed as far as it goes, dropped."""
        sinks = self.sinks
        assert sinks is not None  # called once the sinks are open
        if sink in sinks:
            sinks.remove(sink)
        kind, t_s = _output_kind(sink), self.monitor.t_s
        self.output_errors.append({"output": kind, "path": _output_path(sink), "error": str(exc),
                                   "t_s": None if t_s is None else round(float(t_s), 4)})
        what = "recording" if kind == "mcap" else f"the {kind} output"
        at = "" if t_s is None else f" at t = {float(t_s):.2f} s"
        note = f"{what} stopped{at}: {exc}"
        self._output_notes.append(note)
        log.warning("%s; monitoring goes on", note)
        if not isinstance(sink, FailedOutput):
            try:
                sink.close(None)  # finishes what it can (an MCAP on a full disk may not finish)
            except Exception as close_exc:
                log.debug("closing the failed %s output: %s", kind, close_exc)

    def _open_sinks(self) -> None:
        monitor = self.monitor
        profile = monitor.profile
        assert profile is not None  # the sinks are made once the vehicle is modelled (push)
        # the builder first: if it refuses the run's settings, no output has been opened to be left open
        self.builder = SummaryBuilder(self.source_name, profile.name, monitor.filter_name,
                                      profile.n_motors)
        self.sinks = list(self.make_sinks(monitor))
        for s in [s for s in self.sinks if isinstance(s, FailedOutput)]:
            self._drop(s, s.error)
        # a sink says it has no use for input messages with wants_messages = False (the MCAP with
        # record="none", the GCS); then no InputMessage is made for it at all
        self._want_messages = any(hasattr(s, "message") and getattr(s, "wants_messages", True)
                                  for s in self.sinks)
        if self._want_messages:
            for t_s, raw in self._pending:
                self._each("message", InputMessage(t_s, raw.type, raw.fields))
        self._pending.clear()
        self.checkpoint()  # at once: a previous run's summary must not stay beside the new MCAP

    def _stats_now(self) -> InputStats:
        return self.stats if self.stats is not None else InputStats(messages=self._pushed)

    def checkpoint(self) -> None:
        """The summary so far to every sink with a ``checkpoint`` (the summary JSON, marked incomplete)."""
        self._next_checkpoint = time.monotonic() + self.checkpoint_every_s
        self._estimates_since_checkpoint = 0
        if self.sinks is None or not any(hasattr(s, "checkpoint") for s in self.sinks):
            return
        summary = self._summary(self._stats_now(), interrupted=None, sample_limit=CHECKPOINT_SAMPLES)
        for s in self.sinks:
            if hasattr(s, "checkpoint"):
                s.checkpoint(summary)

    def _summary(self, stats: InputStats, interrupted: str | None, sample_limit: int | None = None) -> dict:
        summary = _summary(self.builder, stats, self.monitor.run_info(), self.source_name, sample_limit)
        summary["notes"] = summary.get("notes", []) + self._output_notes
        summary["output_errors"] = [dict(e) for e in self.output_errors]
        summary["interrupted"] = interrupted
        health = self.monitor.cfg.health  # the levels the run judged on (a plot draws them)
        summary["levels"] = {"warning": health.warning, "critical": health.critical}
        summary["complete"] = True
        return summary

    def close(self, stats: InputStats | None = None, interrupted: str | None = None) -> dict:
        """The summary, handed to every sink's close (once; later calls return the same summary).
        ``interrupted`` names the signal that ended the run (None: it was not). A sink that fails to
        close is logged and added to the returned summary's ``output_errors``."""
        if self.summary is not None:
            return self.summary
        if self._dropped:
            log.warning("%d input messages before the vehicle was identified were not logged", self._dropped)
        self.summary = self._summary(stats if stats is not None else self._stats_now(), interrupted)
        for s in self.sinks or []:
            try:
                s.close(self.summary)
            except Exception as exc:  # one sink failing to close must not keep the others open
                log.error("closing the %s output failed: %s", _output_kind(s), exc)
                self.output_errors.append({"output": _output_kind(s), "path": _output_path(s),
                                           "error": str(exc), "t_s": None})
                self.summary["output_errors"] = [dict(e) for e in self.output_errors]
        return self.summary


def run(source, monitor: HealthMonitor, make_sinks: Callable[[HealthMonitor], list],
        source_name: str, on_event: Callable | None = None, on_record: Callable | None = None,
        buffer_limit: int = 5000) -> dict:
    """Run to the end of ``source``; returns the summary dict (also handed to every sink's close).
    A signal (:data:`STOP`) ends the run between records: the outputs are finished, marked
    interrupted, and :class:`Interrupted` is raised."""
    stats = getattr(source, "stats", None)
    session = Session(monitor, make_sinks, source_name, on_event, on_record, buffer_limit, stats=stats)
    STOP.enter(source)
    try:
        try:
            for rec, raw in source:
                session.push(rec, raw)
                if STOP.signal_name is not None:
                    break
        finally:
            summary = session.close(stats, interrupted=STOP.signal_name)
    finally:
        signal_name = STOP.leave(source)
    if signal_name is not None:
        raise Interrupted(signal_name)
    return summary


def _summary(builder, stats: InputStats, info: RunInfo, source_name: str,
             sample_limit: int | None = None) -> dict:
    total = InputStats(messages=stats.messages, bad=stats.bad, gaps=info.gaps)
    stopped = getattr(stats, "stopped", None)  # why reading ended early (an InputStats field being added)
    if stopped is not None:
        total.stopped = stopped
    summary = _result(builder, total, info, source_name, sample_limit)
    summary["notes"] = list(info.notes)
    summary["health_basis"] = info.basis
    if info.baseline is not None:
        summary["baseline"] = info.baseline
    if info.vehicle_from_log:
        summary["vehicle_from_log"] = info.vehicle_from_log
    if info.identification is not None:
        summary["identification"] = info.identification
    if info.balance is not None:
        add_balance(summary, info.balance, info.low_rate, baseline=info.baseline is not None)
    _link_loss(summary, stats, info)  # last: it may overrule a verdict, the balance's of a slow stream too
    return summary


# more of the vehicle's packets lost than this and a "healthy" verdict cannot stand: steps miss inputs
UNRELIABLE_LOSS = 0.2


def _link_loss(summary: dict, stats: InputStats, info: RunInfo) -> None:
    """The vehicle's autopilot's packets received and lost on the link (from MAVLink sequence numbers)
    into ``input``; a note when more than 2 % were lost, and above ``UNRELIABLE_LOSS`` a healthy verdict
    becomes 'not judged': what was judged rests on a stream with holes in it."""
    key = (info.sysid, info.compid)
    received = int(getattr(stats, "seq_received", {}).get(key, 0))
    lost = int(getattr(stats, "seq_lost", {}).get(key, 0))
    summary["input"]["received"], summary["input"]["lost"] = received, lost
    signing = getattr(stats, "signing", None)
    if signing is not None:
        summary["input"]["signing"] = signing.as_dict()
    share = lost / (received + lost) if received + lost else 0.0
    if share > 0.02:
        summary["notes"].append(f"{100 * share:.1f} % of the vehicle's MAVLink packets were lost on the "
                                f"link ({lost} of {received + lost}, from their sequence numbers): the "
                                "estimate is "
                                + ("unreliable" if share > UNRELIABLE_LOSS else "less reliable"))
    if share > UNRELIABLE_LOSS and summary.get("verdict") == "healthy":
        summary["verdict"] = "not judged"
        summary["verdict_reason"] = f"{100 * share:.0f} % of the vehicle's packets lost on the link"
    elif share > UNRELIABLE_LOSS and summary.get("unclear_only"):  # not healthy but for the balance either
        summary["unclear_only"] = False
        summary["verdict_reason"] += f"; {100 * share:.0f} % of the vehicle's packets lost on the link"


def _result(builder, total: InputStats, info: RunInfo, source_name: str, sample_limit: int | None = None
            ) -> dict:
    if builder is None:
        if info.vehicle is None:  # nothing was identified: no sink exists either
            from .sinks.summary import empty_result

            return empty_result(source_name, info.filter_name, total)
        n_motors = info.n_motors
        assert n_motors is not None  # given with the vehicle (HealthMonitor.run_info)
        builder = SummaryBuilder(source_name, info.vehicle, info.filter_name, n_motors)
    return builder.result(total, sample_limit)


def read_baseline(path, make_monitor: Callable[[], HealthMonitor], allow_outlier: bool = False) -> Baseline:
    """A baseline from ``path``: a JSON file written by ``mavhealth baseline`` (recognised by its first
    character, after a byte-order mark and blanks, or by the name ``*.json``; bounded in size and depth:
    :func:`mavhealth.steady.parse_baseline_json`), or a healthy flight's log, measured with
    ``make_monitor()`` (no baseline, steady basis) — refused if one motor stands out in it, unless
    ``allow_outlier`` (see :func:`baseline_from_log`). A file's outlier was judged when it was made. An
    empty file is refused as such, in one line."""
    from .steady import MAX_BASELINE_BYTES

    p = Path(path)
    if p.is_file():
        try:
            size = p.stat().st_size
            with p.open("rb") as fh:
                head = fh.read(64)
        except OSError as exc:
            raise InputError(f"baseline {p}: cannot read: {exc.strerror or exc}") from None
        if size == 0:
            raise InputError(f"baseline {p}: the file is empty (0 bytes): expected a baseline written by "
                             "'mavhealth baseline' or a healthy flight's log")
        first = head.removeprefix(b"\xef\xbb\xbf").lstrip()[:1]  # b"": 64 blanks, no log starts so
        if p.suffix.lower() == ".json" or first in (b"{", b"[", b""):
            if size > MAX_BASELINE_BYTES:  # before reading it
                raise InputError(f"baseline {p}: {size} bytes, more than the {MAX_BASELINE_BYTES} a baseline "
                                 "file may have (one written by 'mavhealth baseline' is about 1 kB)")
            try:
                data = p.read_bytes()
            except OSError as exc:
                raise InputError(f"baseline {p}: cannot read: {exc.strerror or exc}") from None
            return Baseline.from_bytes(data, str(p))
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
        raise UsageError("a baseline is measured by a monitor with no baseline, on the steady basis")
    windows, times = [], []

    def collect(ev, mon: HealthMonitor) -> None:
        if isinstance(ev, Estimate) and ev.gate == "airborne" and mon.steady_raw is not None:
            windows.append(mon.steady_raw)
            times.append(ev.t_s)

    run(source, monitor, lambda mon: [], source_name, on_event=collect)
    if monitor.basis is None:  # no vehicle was modelled: say what the log lacks, not how baselines work
        why = monitor.why_no_estimate() or "no flight of a vehicle mavhealth can model"
        raise InputError(f"{source_name}: no baseline can be measured from it: {why}")
    if monitor.basis != "steady":
        raise UsageError("a baseline is measured on the steady basis (health_basis 'steady' or 'auto' "
                         "with a profile from the log)")
    dt = np.diff(times)
    span_s = float(dt[(dt > 0) & (dt < 1.0)].sum()) if len(times) > 1 else 0.0
    return Baseline.from_windows(windows, source_name, span_s=span_s, spread=spread,
                                 window_s=monitor.cfg.steady_window_s,
                                 vehicle=monitor.profile.name if monitor.profile is not None else "",
                                 identity=vehicle_identity(monitor, source_uid(source)),
                                 allow_outlier=allow_outlier, outlier_loe=monitor.cfg.health.warning)
