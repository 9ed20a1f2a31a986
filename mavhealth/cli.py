"""Command line: ``mavhealth listen``, ``mavhealth replay``, ``mavhealth demo``.

``listen CONNECTION``  a live MAVLink link (udpin:/udpout:/tcp:/tcpin:/serial); health goes back over it
                       and to every ``--gcs`` connection as NAMED_VALUE_FLOAT LOE1…n and STATUSTEXT.
``replay LOG``         a recorded tlog, as fast as it decodes, with a progress bar on a terminal.
``demo``               starts the bundled simulator with a motor fault, listens to it over UDP loopback,
                       shows the per-motor table as it flies and ends with the alert it raised.

Every run writes an MCAP (Foxglove opens it) and a summary JSON, by default under ``logs/``, and ends
with the per-flight verdict (:func:`_finish`). Exit codes (:data:`EPILOG`): ``replay`` 0 healthy, 1 a
warning or critical, 2 not judged or an error; ``listen`` 0 once monitored to its end; ``demo`` 0 when it
showed the fault it injected.
"""

from __future__ import annotations

import argparse
import logging
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from .errors import MavhealthError
from .events import NOT_JUDGED_MARK, Alert, Estimate, Notice
from .filters import DEFAULT_FILTER, FILTERS
from .health import HealthConfig
from .ids import OWN_COMPID
from .pipeline import LIVE_PARAM_WAIT_S, HealthMonitor, MonitorConfig
from .sinks.summary import JudgedTracker
from .vehicle import load_profile

log = logging.getLogger("mavhealth")


# a live vehicle's parameters are asked for (again every 5 s) when it is seen; a vehicle already flying
# sends steps before they arrive, and those wait for them this long


class _Terminate(KeyboardInterrupt):
    """SIGTERM outside a run, raised where the main thread is, so that every sink is finished on the way
    out."""


def _on_signal(signum, frame):
    """SIGTERM / SIGINT. During a run only a request that it end between records (a write in progress
    finishes; :data:`mavhealth.runner.STOP`): the run finishes its outputs, marked interrupted, and
    raises :class:`mavhealth.runner.Interrupted`. Outside a run raised at once."""
    runner = sys.modules.get("mavhealth.runner")  # not imported: no run is going
    if runner is not None and runner.STOP.request(signal.Signals(signum).name):
        return
    raise _Terminate() if signum == signal.SIGTERM else KeyboardInterrupt()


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
    """A one-line progress bar on stderr, only on a terminal."""

    def __init__(self, source, stream=None):
        self.source = source
        self.stream = stream = stream or sys.stderr
        self.enabled = stream.isatty()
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

    def done(self) -> None:
        if self.enabled:
            self.stream.write(f"\rreplay [{'#' * 30}] 100.0 %  {self.estimates} estimates\n")


def _outputs(args, stem: str) -> tuple[Path, Path]:
    mcap = Path(args.mcap) if args.mcap else Path(args.logs) / f"{stem}.mcap"
    summary = Path(args.summary) if args.summary else mcap.with_suffix(".summary.json")
    return mcap, summary


def _monitor(args, baseline=None, basis: str | None = None, param_wait_s: float = 0.0) -> HealthMonitor:
    profile = load_profile(args.vehicle) if args.vehicle else None
    health = HealthConfig(warning=args.warning, critical=args.critical)
    return HealthMonitor(profile, MonitorConfig(filter_name=args.filter, health=health, sysid=args.sysid,
                                                compid=getattr(args, "compid", None),
                                                baseline=baseline, health_basis=basis or args.basis,
                                                param_wait_s=param_wait_s))


def _sink_factory(args, mcap_path: Path, summary_path: Path, source_name: str, gcs_links):
    from .sinks import run_sinks

    return run_sinks(mcap_path, summary_path, source_name, gcs_links, rate_hz=args.rate)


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
    if not summary.get("estimates"):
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


EXIT_CODES = {"healthy": 0, "warning": 1, "critical": 1, "not judged": 2}


def _exit_code(summary: dict) -> int:
    """replay's exit code from the vehicle's verdict: 0 healthy, 1 warning or critical, 2 not judged."""
    return EXIT_CODES.get(summary.get("verdict", "not judged"), 2)


def baseline_of(args):
    """The --baseline flight's steady LOE per motor and the σ of a steady estimate on this vehicle
    (:class:`~mavhealth.steady.Baseline`), with the same vehicle and filter."""
    from .runner import read_baseline

    base = read_baseline(args.baseline, lambda: _monitor(args, baseline=None, basis="steady"),
                         allow_outlier=getattr(args, "accept_outlier", False))
    print(f"baseline from {args.baseline}: steady LOE " + " ".join(f"{v:+.3f}" for v in base.loe)
          + "; σ " + " ".join(f"{v:.3f}" for v in base.sigma))
    return base


def cmd_baseline(args) -> int:
    """Measure a healthy flight once and keep it as a small JSON file for --baseline."""
    from .runner import write_baseline

    args.baseline = args.log
    base = baseline_of(args)
    out = Path(args.output) if args.output else Path(args.logs) / f"{Path(args.log).stem}.baseline.json"
    write_baseline(out, base)
    print(f"wrote {out} ({base.windows} steady estimates, vehicle {base.vehicle or '?'}, "
          f"window {base.window_s:g} s)")
    return 0


def cmd_replay(args) -> int:
    from .ingest.sources import open_log
    from .runner import run

    base = baseline_of(args) if args.baseline else None
    src = open_log(args.log)
    mcap, summary_path = _outputs(args, Path(args.log).stem)
    gcs = [_open(c) for c in args.gcs]
    monitor = _monitor(args, baseline=base)
    progress = Progress(src)
    try:
        summary = run(src, monitor, _sink_factory(args, mcap, summary_path, str(args.log), gcs),
                      str(args.log), on_event=progress)
    finally:
        progress.done()
    if src.stats.messages == 0:
        print(f"mavhealth: {args.log}: no usable MAVLink message found "
              f"({src.stats.bad} bad)", file=sys.stderr)
        return 2
    if not summary.get("estimates") and monitor.why_no_estimate():
        _write_missing_summary(summary_path, summary)
        print(f"mavhealth: {args.log}: cannot estimate: {monitor.why_no_estimate()}", file=sys.stderr)
        return 2
    if not summary.get("estimates") and not mcap.exists() and "summary" not in _failed_outputs(summary):
        _write_missing_summary(summary_path, summary)
    _finish(summary, mcap, summary_path, sys.stdout)
    return 2 if _output_failed(summary) else _exit_code(summary)


def _write_missing_summary(path: Path, summary: dict) -> None:
    """No sink was made (nothing to estimate): the summary still says why."""
    from .sinks.summary import write_summary

    if not path.exists():
        write_summary(path, summary)


def _open(connection: str, **kw):
    from .ingest.sources import open_link

    return open_link(connection, **kw)


def _live(args, connection: str, idle_timeout_s=None, out=None, judge=None) -> int:
    """Listen on ``connection`` until it ends; the exit code is 0 once the run was monitored to its end
    (the verdict is in the final lines and the summary), or ``judge(summary)`` if given (the demo)."""
    from .ingest.sources import (
        PARAMS_WANTED,
        STREAM_RATES_HZ,
        LinkSource,
        StreamRequests,
        request_params,
        request_streams,
    )
    from .runner import run

    out = out or sys.stdout  # looked up now, not at import: tests and wrappers replace sys.stdout
    base = baseline_of(args) if getattr(args, "baseline", None) else None  # a bad one fails before the link
    key = getattr(args, "signing_key", None)
    link = _open(connection, source_component=OWN_COMPID, signing_key=key,
                 require_signing=getattr(args, "require_signing", False))
    gcs = ([] if args.no_send else [link]) + [_open(c, signing_key=key) for c in args.gcs]
    stem = args.name or f"live-{time.strftime('%Y%m%d-%H%M%S')}"
    mcap, summary_path = _outputs(args, stem)
    monitor = _monitor(args, baseline=base, param_wait_s=LIVE_PARAM_WAIT_S)
    src = LinkSource(link, duration_s=args.duration, idle_timeout_s=idle_timeout_s)
    asked = StreamRequests()

    def on_record(rec, mon: HealthMonitor) -> None:
        if asked.due(mon, rec, time.monotonic()):
            link.mav.srcSystem = mon.sysid
            request_streams(link, mon.sysid, mon.compid, STREAM_RATES_HZ)
            request_params(link, mon.sysid, mon.compid, PARAMS_WANTED)

    table = Table(out)
    summary = run(src, monitor, _sink_factory(args, mcap, summary_path, connection, gcs), connection,
                  on_event=table, on_record=on_record)
    if src.stats.messages == 0:
        dropped = (f" ({src.rejected_unsigned} messages dropped: unsigned or not signed with "
                   f"{args.signing_key})" if src.rejected_unsigned else "")
        print(f"mavhealth: nothing usable arrived on {connection}{dropped}", file=sys.stderr)
        return 2
    if src.signing is not None:
        sig = src.signing
        out.write(f"signing: {sig.good} messages signed with the key; "
                  + (f"{sig.rejected} unsigned or wrongly signed dropped\n" if sig.require
                     else f"{sig.unsigned_accepted} unsigned accepted (no --require-signing)\n"))
    if not summary.get("estimates") and monitor.why_no_estimate():
        _write_missing_summary(summary_path, summary)
        print(f"mavhealth: {connection}: cannot estimate: {monitor.why_no_estimate()}", file=sys.stderr)
        return 2
    _finish(summary, mcap, summary_path, out)
    if _output_failed(summary):  # monitored to the end, but the recording or the summary is missing
        return 2
    return 0 if judge is None else judge(summary, out)


def cmd_listen(args) -> int:
    return _live(args, args.connection)


def cmd_recover(args) -> int:
    """``recover FILE.mcap``: the readable part of a damaged MCAP, indexed, in a new file
    (:func:`mavhealth.recover.recover`); 0 when something was recovered, 2 when nothing was readable."""
    from .recover import recover

    r = recover(args.mcap, args.output, args.summary)
    span = ("" if r.start_ns is None else f", t {r.start_ns / 1e9:.2f}–{r.end_ns / 1e9:.2f} s")
    print(f"recovered {r.messages} messages{span} from {args.mcap} into {r.output}")
    if r.stopped:
        print(f"reading stopped: {r.stopped}")
    print(("wrote " if r.summary_rebuilt else "kept ") + f"{r.summary_path}"
          + (" (rebuilt from the MCAP)" if r.summary_rebuilt else " (the run's own summary)"))
    return 0


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cmd_demo(args) -> int:
    from sitl_stub import parse_faults  # the demo's vehicle; checked here for a clear error

    schedule = parse_faults(args.fault, 4)
    port = args.port or _free_udp_port()
    cmd = [sys.executable, "-m", "sitl_stub", "--out", f"udpout:127.0.0.1:{port}", "--mission", args.mission,
           "--duration", str(args.duration), "--seed", str(args.seed), "--speed", str(args.speed), "-q"]
    for f in args.fault:
        cmd += ["--fault", f]
    print(f"mavhealth demo: simulator ({args.mission}, {args.duration:g} s at {args.speed:g}x, fault "
          f"{', '.join(args.fault) or 'none'}) on udp 127.0.0.1:{port}")
    proc = subprocess.Popen(cmd)
    try:
        time.sleep(0.2)
        if proc.poll() is not None:
            print("mavhealth: the simulator did not start", file=sys.stderr)
            return 2
        args.name = args.name or "demo"
        faulted = {f.motor for f in schedule.specs if f.t_start_s < args.duration}
        return _live(args, f"udpin:127.0.0.1:{port}", idle_timeout_s=3.0,
                     judge=lambda summary, out: _demo_result(summary, faulted, out))
    finally:
        if proc.poll() is None:
            proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()


def _demo_result(summary: dict, faulted: set[int], out) -> int:
    """The demo's exit code: 0 when it showed what it injected — every motor with a fault in the flight
    warned or critical and no other motor (none at all without a fault); 1 when it did not (a fault
    missed or another motor named); 2 when nothing could be judged."""
    named = {m["motor"] for m in summary.get("motors", []) if m.get("verdict") in ("warning", "critical")}
    if not named and summary.get("verdict") == "not judged":
        return 2
    if named == faulted:
        what = f"motor {', '.join(map(str, sorted(faulted)))} named" if faulted else "no motor named"
        out.write(f"demo: as injected ({what})\n")
        return 0
    out.write(f"demo: NOT as injected: faults on motors {sorted(faulted)}, named {sorted(named)}\n")
    return 1


EPILOG = """exit codes:
  replay   0 judged healthy (every motor judged at least 5 s of flight, no alert); 1 a warning or a
           critical was raised; 2 the log could not be judged (unreadable, too slow, not a multirotor,
           a motor not judged long enough, reading stopped early) or an argument or input error
  listen   0 when the link was monitored to its end, whatever the verdict (read it in the summary
           JSON's "verdict"); 2 on an error (port in use, nothing usable arrived, cannot estimate) or
           when the recording or the summary could not be written (monitoring went on)
  demo     0 when the injected fault was found on its motor and no other; 1 when not; 2 on an error
  baseline 0 written; 2 on an error
  all      130 interrupted (Ctrl-C), 143 terminated (SIGTERM): the outputs are finished either way"""


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--vehicle", help="vehicle profile: a built-in name (uaf02e, sitl-quad) or a TOML path; "
                   "default: recognised from the stream (the simulator announces itself)")
    p.add_argument("--filter", choices=sorted(FILTERS), default=DEFAULT_FILTER)
    p.add_argument("--mcap", help="MCAP output (default logs/<name>.mcap)")
    p.add_argument("--summary", help="summary JSON (default next to the MCAP)")
    p.add_argument("--logs", default="logs", help="folder for the default outputs (default logs/)")
    p.add_argument("--gcs", action="append", default=[], metavar="CONNECTION",
                   help="also send health to this MAVLink connection (repeatable)")
    p.add_argument("--sysid", type=int, help="the vehicle's system id (default: first autopilot heartbeat)")
    p.add_argument("--compid", type=int, help="its autopilot's component id (default: that of the first "
                   "autopilot heartbeat); records of other components are not used")
    p.add_argument("--rate", type=float, default=5.0, help="NAMED_VALUE_FLOAT rate in Hz (default 5)")
    p.add_argument("--warning", type=float, default=0.2, help="LOE of a warning (default 0.2)")
    p.add_argument("--critical", type=float, default=0.5, help="LOE of a critical alert (default 0.5)")
    p.add_argument("--basis", choices=["auto", "fast", "steady"], default="auto",
                   help="what health levels are judged on: the filter's LOE each step (fast) or its 10 s "
                   "median (steady); auto: steady for a vehicle built from its log or with --baseline")


def _accept_outlier(p: argparse.ArgumentParser) -> None:
    p.add_argument("--accept-outlier", action="store_true",
                   help="keep a baseline flight in which one motor stands out (a fault there is then hidden)")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="mavhealth", description="Per-motor health of multirotors.",
                                 epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-v", "--verbose", action="store_true")
    sub = ap.add_subparsers(dest="command", required=True)
    listen = sub.add_parser("listen", help="a live MAVLink link",
                            epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    listen.add_argument("connection", help="pymavlink connection string, e.g. udpin:0.0.0.0:14550")
    _common(listen)
    listen.add_argument("--duration", type=float, help="stop after this many seconds")
    listen.add_argument("--no-send", action="store_true", help="do not send health back over the link")
    listen.add_argument("--name", help="name of the default outputs (default live-<time>)")
    listen.add_argument("--baseline", metavar="LOG|JSON",
                        help="a healthy flight of the same vehicle (its log, or the file 'mavhealth "
                        "baseline' wrote): LOE is reported against its steady state")
    _accept_outlier(listen)
    listen.add_argument("--signing-key", metavar="FILE",
                        help="MAVLink 2 signing: a file of the 32-byte secret (raw, or 64 hex characters; "
                        "MAVProxy's key is the SHA-256 of its passphrase); what mavhealth sends, on the link "
                        "and to --gcs, is signed")
    listen.add_argument("--require-signing", action="store_true",
                        help="with --signing-key: drop (and count) input unsigned or not signed with the key")
    listen.set_defaults(func=cmd_listen)
    replay = sub.add_parser("replay", help="a recorded log: tlog, ArduPilot DataFlash .bin or PX4 .ulg",
                            epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    replay.add_argument("log")
    _common(replay)
    replay.add_argument("--baseline", metavar="LOG|JSON",
                        help="a healthy flight of the same vehicle (its log, or the file 'mavhealth "
                        "baseline' wrote): LOE is reported against its steady state")
    _accept_outlier(replay)
    replay.set_defaults(func=cmd_replay)
    baseline = sub.add_parser("baseline", help="measure a healthy flight once, for --baseline (a JSON file)")
    baseline.add_argument("log", help="a healthy flight of the vehicle: tlog, DataFlash .bin or .ulg")
    _accept_outlier(baseline)
    baseline.add_argument("-o", "--output", help="the baseline file (default logs/<log name>.baseline.json)")
    baseline.add_argument("--vehicle", help="vehicle profile, as for replay (default: from the log)")
    baseline.add_argument("--filter", choices=sorted(FILTERS), default=DEFAULT_FILTER)
    baseline.add_argument("--logs", default="logs", help="folder for the default output (default logs/)")
    baseline.set_defaults(func=cmd_baseline, sysid=None, warning=0.2, critical=0.5, basis="steady")
    recover = sub.add_parser("recover", help="rebuild an indexed MCAP (and its summary) from a run killed "
                             "hard (SIGKILL, power loss); the input is left as it is")
    recover.add_argument("mcap", metavar="FILE.mcap")
    recover.add_argument("-o", "--output", help="the rebuilt file (default FILE.recovered.mcap)")
    recover.add_argument("--summary", help="the run's summary JSON, written if missing (default "
                         "FILE.summary.json)")
    recover.set_defaults(func=cmd_recover)
    demo = sub.add_parser("demo", help="the bundled simulator with a motor fault, over UDP loopback",
                          epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    _common(demo)
    demo.add_argument("--fault", action="append", default=None,
                      help="fault spec such as 1:step:0.4@30 or 2:ramp:0.02@30:0.6 (repeatable; "
                      "default 1:step:0.4@30)")
    demo.add_argument("--mission", default="takeoff-hover-land",
                      choices=["hover", "takeoff-hover-land", "box"])
    demo.add_argument("--duration", type=float, default=45.0, help="simulated seconds (default 45)")
    demo.add_argument("--speed", type=float, default=3.0, help="times real time (default 3)")
    demo.add_argument("--seed", type=int, default=1)
    demo.add_argument("--port", type=int, help="UDP port on 127.0.0.1 (default: a free one)")
    demo.set_defaults(func=cmd_demo, no_send=False, name=None, signing_key=None, require_signing=False)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if getattr(args, "fault", False) is None:
        args.fault = ["1:step:0.4@30"]
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                        format="mavhealth: %(levelname)s %(name)s: %(message)s")
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)  # tiny matrices: BLAS threads only contend
    previous = {sig: signal.signal(sig, _on_signal) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        return args.func(args)
    except KeyboardInterrupt as exc:  # _Terminate, runner.Interrupted or a plain Ctrl-C
        if isinstance(exc, _Terminate) or getattr(exc, "signal_name", None) == "SIGTERM":
            print("mavhealth: terminated; outputs finished", file=sys.stderr)
            return 143
        print("mavhealth: interrupted; outputs finished", file=sys.stderr)
        return 130
    except (MavhealthError, ValueError, OSError) as exc:
        print(f"mavhealth: {exc}", file=sys.stderr)
        return 2
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


if __name__ == "__main__":
    raise SystemExit(main())
