"""What the command line prints: the live per-motor table, what a live link is waiting for, the replay
progress bar, the per-flight verdict table and the lines saying what was written; the exit code a
summary gives."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from ..events import NOT_JUDGED_MARK, Alert, Estimate, Notice
from ..monitor import HealthMonitor
from ..sinks.summary import JudgedTracker


class Table:
    """The live per-motor table: one line per second of vehicle time, alerts as they happen. A motor not
    judged at that step shows "—", and the line ends with why."""

    def __init__(self, out, every_s: float = 1.0):
        self.out = out
        self.every_s = every_s
        self._next = None
        self._header = False
        self._judged: JudgedTracker | None = None

    def __call__(self, ev, monitor: HealthMonitor) -> None:
        if isinstance(ev, Alert | Notice):
            self.out.write(f"  {ev.t_s:7.2f}  STATUSTEXT  {ev.text}\n")
            self.out.flush()
            return
        if not isinstance(ev, Estimate):
            return
        if self._judged is None:
            self._judged = JudgedTracker(len(ev.loe))
        reasons = self._judged.reasons(ev)  # every estimate, not only those printed
        if not self._header:
            self._header = True
            self.out.write(f"vehicle {monitor.vehicle_type} sysid {monitor.sysid}, profile "
                           f"{monitor.profile.name} ({monitor.profile_from}), filter {monitor.filter_name}\n")
            self.out.write("    t (s)  gate      " + " ".join(f"{'LOE' + str(i + 1):>8s}"
                                                         for i in range(len(ev.loe))) + "   health\n")
        if self._next is None or ev.t_s >= self._next or ev.t_s < self._next - 10 * self.every_s:
            self._next = ev.t_s + self.every_s
            levels = monitor.levels()
            cells = " ".join(f"{NOT_JUDGED_MARK:>8s}" if r else f"{v:8.3f}"
                             for v, r in zip(ev.loe, reasons, strict=True))
            self.out.write(f"  {ev.t_s:7.2f}  {ev.gate:8s}  {cells}   " + " ".join(levels)
                           + _why_not_judged(reasons) + "\n")
            self.out.flush()


def _why_not_judged(reasons) -> str:
    """The end of a table line naming the motors not judged and why, or "" if every motor is judged."""
    by: dict[str, list[int]] = {}
    for i, r in enumerate(reasons):
        if r:
            by.setdefault(r, []).append(i + 1)
    if not by:
        return ""
    return "   (not judged: " + "; ".join(",".join(map(str, ms)) + " " + r for r, ms in by.items()) + ")"


class Progress:
    """A one-line progress bar on stderr, only on a terminal (and not with ``enabled=False``: -q)."""

    def __init__(self, source, stream=None, enabled: bool = True):
        self.source = source
        self.stream = stream = stream or sys.stderr
        self.enabled = enabled and stream.isatty()
        self._last = 0.0
        self.estimates = 0

    def __call__(self, ev, monitor) -> None:
        if isinstance(ev, Estimate):
            self.estimates += 1
        now = time.monotonic()
        if self.enabled and now - self._last >= 0.2:
            self._last = now
            frac = self.source.progress()
            bar = "#" * int(30 * frac)
            self.stream.write(f"\rreplay [{bar:30s}] {100 * frac:5.1f} %  {self.estimates} estimates")
            self.stream.flush()

    def done(self, finished: bool = True) -> None:
        """The bar's last state: full when the log was read to its end, else as far as it went."""
        if self.enabled:
            frac = 1.0 if finished else self.source.progress()
            self.stream.write(f"\rreplay [{'#' * int(30 * frac):30s}] {100 * frac:5.1f} %  {self.estimates} "
                              "estimates\n")
            self.stream.flush()


AUTOPILOTS = {3: "ArduPilot", 12: "PX4"}  # MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_AUTOPILOT_PX4
# the estimator's inputs a live vehicle must send: record type → message (asked for by StreamRequests)
NEEDED = {"Attitude": "ATTITUDE", "ServoOutput": "SERVO_OUTPUT_RAW"}


class Waiting:
    """What a live link is waiting for, on stderr (MAVProxy says "Waiting for heartbeat"): at once, then
    every ``every_s`` until the first estimate — no packet yet, packets but no autopilot HEARTBEAT, the
    vehicle heard but a message the estimator needs not yet — and after it, only when the link has been
    silent for ``every_s``. ``tick(source)`` is called by the link's reading loop
    (:class:`~mavhealth.ingest.link.LinkSource` ``on_wait``); host time only."""

    def __init__(self, connection: str, monitor: HealthMonitor, out=None, every_s: float = 5.0,
                 clock=time.monotonic):
        self.connection = connection
        self.monitor = monitor
        self.out = out
        self.every_s = every_s
        self._clock = clock
        self._next: float | None = None
        self.said: list[str] = []

    def tick(self, source) -> None:
        now = self._clock()
        if self._next is not None and now < self._next:
            return
        line = self.line(source.packets, source.last_rx_s, now)
        self._next = now + self.every_s
        if line:
            self.said.append(line)
            out = self.out or sys.stderr
            out.write(f"mavhealth: {line}\n")
            out.flush()

    def line(self, packets: int, last_rx_s: float | None, now_s: float) -> str:
        """What to say now ("" for nothing: estimates flow and the link is not silent)."""
        m = self.monitor
        if m.t_s is not None:  # estimating: only a silent link is worth a line
            if last_rx_s is not None and now_s - last_rx_s >= self.every_s:
                return (f"nothing heard on {self.connection} for {now_s - last_rx_s:.0f} s "
                        f"({packets} packets so far)")
            return ""
        on = f"on {self.connection} ({packets} packet{'s' if packets != 1 else ''} so far"
        if m.sysid is None or m.compid is None:
            return f"waiting for the vehicle's heartbeat {on}" + (
                ", none an autopilot's HEARTBEAT)" if packets else ")")
        kind = (m.vehicle_type or "vehicle").lower()
        who = f"heard system {m.sysid} ({AUTOPILOTS.get(m.autopilot, 'autopilot')} {kind})"
        missing = [msg for rec, msg in NEEDED.items() if not m.seen[rec]]
        if missing:
            return f"{who}; waiting for {' and '.join(missing)} {on})"
        why = m.why_no_estimate()
        return f"{who}; {why or 'waiting for its first estimate'} {on})"


def _finish(summary: dict, mcap: Path, summary_path: Path, out) -> None:
    """The final lines: what was written, what was assumed, the per-motor verdicts, every alert and the
    vehicle's verdict with how much of the flight was judged."""
    out.write(_wrote_line(summary, mcap, summary_path))
    vfl = summary.get("vehicle_from_log")
    if vfl:
        out.write("vehicle from the log: " + "; ".join(vfl["taken"]) + "\n")
        out.write("assumed: " + "; ".join(vfl["assumed"]) + "\n")
    for note in summary.get("notes", []):
        out.write(f"note: {note}\n")
    if not summary.get("estimates") and summary.get("health_basis") != "balance":
        out.write("no health estimate: the vehicle never flew (or never sent ATTITUDE and "
                  "SERVO_OUTPUT_RAW)\n")
    else:
        _verdict_table(summary, out)
    alerts = summary.get("alerts", [])
    if alerts:
        out.write(f"alerts ({len(alerts)}):\n")
        for a in alerts:
            t = f"{a['t_s']:8.2f} s" if a.get("t_s") is not None else "       ? s"
            out.write(f"  {t}  {a.get('text') or a['level']}\n")
    elif summary.get("estimates"):
        out.write("no alert raised\n")
    elif summary.get("health_basis") == "balance":
        out.write("no alert during the flight: judged on its steady balance, a verdict for the flight\n")
    inp = summary.get("input", {})
    if inp.get("bad"):
        out.write(f"input: {inp['bad']} bad messages skipped\n")
    if inp.get("lost"):
        share = inp["lost"] / (inp["lost"] + (inp.get("received") or 0))
        out.write(f"input: {inp['lost']} of the vehicle's packets lost on the link ({100 * share:.1f} %, "
                  "from their sequence numbers)\n")
    if inp.get("stopped"):
        out.write(f"input: reading stopped early: {inp['stopped']}; the rest of the log was not read\n")
    verdict = summary.get("verdict", "not judged")
    airborne, judged = summary.get("airborne_s") or 0.0, summary.get("judged_s") or 0.0
    out.write(f"verdict: {verdict.upper()} ({summary.get('verdict_reason', '')}); every motor judged "
              f"{judged:.1f} s of {airborne:.1f} s airborne"
              + (f" ({100 * judged / airborne:.0f} %)" if airborne > 0 else "") + "\n")


def _failed_outputs(summary: dict) -> dict[str, str]:
    """The outputs that failed (``mcap`` / ``summary`` / ``gcs``) and why (summary ``output_errors``)."""
    return {e.get("output", "?"): e.get("error", "") for e in summary.get("output_errors") or []}


def _wrote_line(summary: dict, mcap: Path, summary_path: Path) -> str:
    """"wrote …" naming only the outputs that were written (:func:`_output_failed` says the others)."""
    failed = _failed_outputs(summary)
    written = [str(p) for kind, p in (("mcap", mcap), ("summary", summary_path)) if kind not in failed]
    return f"wrote {' and '.join(written)}\n" if written else ""


def _output_failed(summary: dict) -> bool:
    """True (said on stderr) if the MCAP or the summary JSON failed: exit 2, whatever the verdict."""
    failed = {k: v for k, v in _failed_outputs(summary).items() if k in ("mcap", "summary")}
    for kind, why in failed.items():
        name = "MCAP" if kind == "mcap" else "summary"
        print(f"mavhealth: the {name} output failed: {why}", file=sys.stderr)
    return bool(failed)


def _verdict_table(summary: dict, out) -> None:
    """One line per motor: verdict, the flight's LOE (median over its judged estimates) and interval, the
    last judged LOE, judged / airborne seconds and, where it was not judged for part of the flight, the
    main reasons with their seconds."""
    motors = summary.get("motors", [])
    airborne = summary.get("airborne_s") or 0.0
    basis = summary.get("health_basis") or "fast"
    out.write(f"motor  verdict     LOE flight [interval]   last   judged / airborne   ({basis} basis)\n")
    for m in motors:
        verdict = m.get("verdict", "not judged")
        verdict = verdict.upper() if verdict in ("warning", "critical") else verdict
        lf, ci, last = m.get("loe_flight"), m.get("loe_flight_ci"), m.get("loe_last_judged")
        loe = f"{lf:4.2f} [{ci[0]:.2f}, {ci[1]:.2f}]" if lf is not None and ci else f"{NOT_JUDGED_MARK:>4s}"
        last = f"{last:4.2f}" if last is not None else f"{NOT_JUDGED_MARK:>4s}"
        judged = m.get("judged_s") or 0.0
        line = f"  {m['motor']:<4d} {verdict:<11s} {loe:<22s}  {last}  {judged:7.1f} s / {airborne:.1f} s"
        reasons = list((m.get("not_judged") or {}).items())
        if reasons:
            line += "   not judged: " + "; ".join(f"{r} {sec:.1f} s" for r, sec in reasons[:2])
            if len(reasons) > 2:
                line += f"; {len(reasons) - 2} more"
        out.write(line + "\n")
        if m.get("unclear"):  # not called healthy: the flight's balance reads it as weak as a warning
            out.write(f"       not healthy: {m['unclear']}\n")


EXIT_CODES = {"healthy": 0, "warning": 1, "critical": 1, "not judged": 2}


def _exit_code(summary: dict) -> int:
    """replay's exit code from the vehicle's verdict: 0 healthy, 1 warning or critical, 2 not judged."""
    return EXIT_CODES.get(summary.get("verdict", "not judged"), 2)
