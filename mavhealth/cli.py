"""Command line: ``mavhealth listen``, ``mavhealth replay``, ``mavhealth demo``.

``listen CONNECTION``  a live MAVLink link (udpin:/udpout:/tcp:/tcpin:/serial); health goes back over it
                       and to every ``--gcs`` connection as NAMED_VALUE_FLOAT LOE1…n and STATUSTEXT.
``replay LOG``         a recorded tlog, as fast as it decodes, with a progress bar on a terminal.
``demo``               starts the bundled simulator with a motor fault, listens to it over UDP loopback,
                       shows the per-motor table as it flies and ends with the alert it raised.

Every run writes an MCAP (Foxglove opens it) and a summary JSON, by default under ``logs/``.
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
from .events import Alert, Estimate
from .filters import DEFAULT_FILTER, FILTERS
from .health import HealthConfig
from .pipeline import HealthMonitor, MonitorConfig
from .vehicle import load_profile

log = logging.getLogger("mavhealth")


# a live vehicle's parameters are asked for (again every 5 s) when it is seen; a vehicle already flying
# sends steps before they arrive, and those wait for them this long
LIVE_PARAM_WAIT_S = 30.0


class _Terminate(KeyboardInterrupt):
    """SIGTERM, raised where the main thread is, so that every sink is finished on the way out."""


def _on_sigterm(signum, frame):
    raise _Terminate()


class Table:
    """The live per-motor table: one line per second of vehicle time, alerts as they happen."""

    def __init__(self, out, every_s: float = 1.0):
        self.out = out
        self.every_s = every_s
        self._next = None
        self._header = False

    def __call__(self, ev, monitor: HealthMonitor) -> None:
        if isinstance(ev, Alert):
            self.out.write(f"  {ev.t_s:7.2f}  STATUSTEXT  {ev.text}\n")
            self.out.flush()
            return
        if not isinstance(ev, Estimate):
            return
        if not self._header:
            self._header = True
            self.out.write(f"vehicle {monitor.vehicle_type} sysid {monitor.sysid}, profile "
                           f"{monitor.profile.name} ({monitor.profile_from}), filter {monitor.filter_name}\n")
            self.out.write("    t (s)  gate      " + " ".join(f"{'LOE' + str(i + 1):>8s}"
                                                         for i in range(len(ev.loe))) + "   health\n")
        if self._next is None or ev.t_s >= self._next or ev.t_s < self._next - 10 * self.every_s:
            self._next = ev.t_s + self.every_s
            levels = monitor.levels()
            self.out.write(f"  {ev.t_s:7.2f}  {ev.gate:8s}  " + " ".join(f"{v:8.3f}" for v in ev.loe)
                           + "   " + " ".join(levels) + "\n")
            self.out.flush()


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
                                                baseline=baseline, health_basis=basis or args.basis,
                                                param_wait_s=param_wait_s))


def _sink_factory(args, mcap_path: Path, summary_path: Path, source_name: str, gcs_links):
    from .sinks import run_sinks

    return run_sinks(mcap_path, summary_path, source_name, gcs_links, rate_hz=args.rate)


def _finish(summary: dict, mcap: Path, summary_path: Path, out) -> None:
    alerts = summary.get("alerts", [])
    out.write(f"wrote {mcap} and {summary_path}\n")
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
        _final_loe(summary, out)
    if not summary.get("estimates"):
        pass
    elif alerts:
        worst = max(alerts, key=lambda a: ("ok", "warning", "critical").index(a["level"]))
        loe = f" (LOE {worst['loe']:.2f})" if worst["loe"] is not None else ""
        out.write(f"alerts: {len(alerts)}; worst: motor {worst['motor']} {worst['level'].upper()} "
                  f"at t = {worst['t_s']:.2f} s{loe}\n")
    else:
        out.write("no alert raised\n")
    inp = summary.get("input", {})
    if inp.get("bad"):
        out.write(f"input: {inp['bad']} bad messages skipped\n")


def _final_loe(summary: dict, out) -> None:
    finals = [m.get("loe_final") for m in summary.get("motors", [])]
    if not finals or any(v is None for v in finals):
        return
    failed = {}  # output failures: the LOE of a motor commanded to its floor says nothing
    for a in summary.get("alerts", []):
        if a.get("loe") is None and a.get("text"):
            failed.setdefault(a["motor"], a["text"].split(" ", 2)[-1])
    basis = summary.get("health_basis") or "fast"
    out.write(f"final LOE ({basis} basis): " + "  ".join(
        f"motor {i + 1} {v:.2f}" + (f" ({failed[i + 1]})" if i + 1 in failed else "")
        for i, v in enumerate(finals)) + "\n")


def baseline_of(args):
    """The --baseline flight's steady LOE per motor and the σ of a steady estimate on this vehicle
    (:class:`~mavhealth.steady.Baseline`), with the same vehicle and filter."""
    from .runner import read_baseline

    base = read_baseline(args.baseline, lambda: _monitor(args, baseline=None, basis="steady"))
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
    if not summary.get("estimates") and not mcap.exists():
        _write_missing_summary(summary_path, summary)
    _finish(summary, mcap, summary_path, sys.stdout)
    return 0


def _write_missing_summary(path: Path, summary: dict) -> None:
    """No sink was made (nothing to estimate): the summary still says why."""
    from .sinks.summary import write_summary

    if not path.exists():
        write_summary(path, summary)


def _open(connection: str, **kw):
    from .ingest.sources import open_link

    return open_link(connection, **kw)


def _live(args, connection: str, idle_timeout_s=None, out=None) -> int:
    from .ingest.sources import PARAMS_WANTED, STREAM_RATES_HZ, LinkSource, request_params, request_streams
    from .runner import run

    out = out or sys.stdout  # looked up now, not at import: tests and wrappers replace sys.stdout
    base = baseline_of(args) if getattr(args, "baseline", None) else None  # a bad one fails before the link
    link = _open(connection, source_component=191)
    gcs = ([] if args.no_send else [link]) + [_open(c) for c in args.gcs]
    stem = args.name or f"live-{time.strftime('%Y%m%d-%H%M%S')}"
    mcap, summary_path = _outputs(args, stem)
    monitor = _monitor(args, baseline=base, param_wait_s=LIVE_PARAM_WAIT_S)
    src = LinkSource(link, duration_s=args.duration, idle_timeout_s=idle_timeout_s)
    asked = {"t": None}

    def on_record(rec, mon: HealthMonitor) -> None:
        # once the vehicle is known: ask for the streams and parameters we need, again every 5 s until
        # SERVO_OUTPUT_RAW flows (ArduPilot streams nothing by default)
        if mon.sysid is None or mon.compid is None:
            return
        now = time.monotonic()
        if asked["t"] is None or (now - asked["t"] > 5.0 and mon.t_s is None):
            asked["t"] = now
            link.mav.srcSystem = mon.sysid
            request_streams(link, mon.sysid, mon.compid, STREAM_RATES_HZ)
            request_params(link, mon.sysid, mon.compid, PARAMS_WANTED)

    table = Table(out)
    summary = run(src, monitor, _sink_factory(args, mcap, summary_path, connection, gcs), connection,
                  on_event=table, on_record=on_record)
    if src.stats.messages == 0:
        print(f"mavhealth: nothing usable arrived on {connection}", file=sys.stderr)
        return 2
    if not summary.get("estimates") and monitor.why_no_estimate():
        _write_missing_summary(summary_path, summary)
        print(f"mavhealth: {connection}: cannot estimate: {monitor.why_no_estimate()}", file=sys.stderr)
        return 2
    _finish(summary, mcap, summary_path, out)
    return 0


def cmd_listen(args) -> int:
    return _live(args, args.connection)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cmd_demo(args) -> int:
    from sitl_stub import parse_faults  # the demo's vehicle; checked here for a clear error

    parse_faults(args.fault, 4)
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
        return _live(args, f"udpin:127.0.0.1:{port}", idle_timeout_s=3.0)
    finally:
        if proc.poll() is None:
            proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()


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
    p.add_argument("--rate", type=float, default=5.0, help="NAMED_VALUE_FLOAT rate in Hz (default 5)")
    p.add_argument("--warning", type=float, default=0.2, help="LOE of a warning (default 0.2)")
    p.add_argument("--critical", type=float, default=0.5, help="LOE of a critical alert (default 0.5)")
    p.add_argument("--basis", choices=["auto", "fast", "steady"], default="auto",
                   help="what health levels are judged on: the filter's LOE each step (fast) or its 10 s "
                   "median (steady); auto: steady for a vehicle built from its log or with --baseline")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="mavhealth", description="Per-motor health of multirotors.")
    ap.add_argument("-v", "--verbose", action="store_true")
    sub = ap.add_subparsers(dest="command", required=True)
    listen = sub.add_parser("listen", help="a live MAVLink link")
    listen.add_argument("connection", help="pymavlink connection string, e.g. udpin:0.0.0.0:14550")
    _common(listen)
    listen.add_argument("--duration", type=float, help="stop after this many seconds")
    listen.add_argument("--no-send", action="store_true", help="do not send health back over the link")
    listen.add_argument("--name", help="name of the default outputs (default live-<time>)")
    listen.add_argument("--baseline", metavar="LOG|JSON",
                        help="a healthy flight of the same vehicle (its log, or the file 'mavhealth "
                        "baseline' wrote): LOE is reported against its steady state")
    listen.set_defaults(func=cmd_listen)
    replay = sub.add_parser("replay", help="a recorded log: tlog, ArduPilot DataFlash .bin or PX4 .ulg")
    replay.add_argument("log")
    _common(replay)
    replay.add_argument("--baseline", metavar="LOG|JSON",
                        help="a healthy flight of the same vehicle (its log, or the file 'mavhealth "
                        "baseline' wrote): LOE is reported against its steady state")
    replay.set_defaults(func=cmd_replay)
    baseline = sub.add_parser("baseline", help="measure a healthy flight once, for --baseline (a JSON file)")
    baseline.add_argument("log", help="a healthy flight of the vehicle: tlog, DataFlash .bin or .ulg")
    baseline.add_argument("-o", "--output", help="the baseline file (default logs/<log name>.baseline.json)")
    baseline.add_argument("--vehicle", help="vehicle profile, as for replay (default: from the log)")
    baseline.add_argument("--filter", choices=sorted(FILTERS), default=DEFAULT_FILTER)
    baseline.add_argument("--logs", default="logs", help="folder for the default output (default logs/)")
    baseline.set_defaults(func=cmd_baseline, sysid=None, warning=0.2, critical=0.5, basis="steady")
    demo = sub.add_parser("demo", help="the bundled simulator with a motor fault, over UDP loopback")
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
    demo.set_defaults(func=cmd_demo, no_send=False, name=None)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if getattr(args, "fault", False) is None:
        args.fault = ["1:step:0.4@30"]
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                        format="mavhealth: %(levelname)s %(name)s: %(message)s")
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)  # tiny matrices: BLAS threads only contend
    previous = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        return args.func(args)
    except _Terminate:
        print("mavhealth: terminated; outputs finished", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print("mavhealth: interrupted; outputs finished", file=sys.stderr)
        return 130
    except (MavhealthError, ValueError, OSError) as exc:
        print(f"mavhealth: {exc}", file=sys.stderr)
        return 2
    finally:
        signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    raise SystemExit(main())
