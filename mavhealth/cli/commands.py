"""The commands: ``replay``, ``listen``, ``baseline``, ``recover`` and ``demo``, each taking the parsed
arguments and returning the exit code."""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from pathlib import Path

from ..config import LIVE_PARAM_WAIT_S, MonitorConfig
from ..errors import UsageError
from ..health import HealthConfig
from ..ids import OWN_COMPID
from ..monitor import HealthMonitor
from ..vehicle import load_profile
from .display import Progress, Table, _exit_code, _failed_outputs, _finish, _output_failed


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
                                                param_wait_s=param_wait_s,
                                                identify=getattr(args, "identify", "auto")))


def _sink_factory(args, mcap_path: Path, summary_path: Path, source_name: str, gcs_links):
    from ..sinks import run_sinks

    return run_sinks(mcap_path, summary_path, source_name, gcs_links, rate_hz=args.rate,
                     record=getattr(args, "record", "none"))


def baseline_of(args):
    """The --baseline flight's steady LOE per motor and the σ of a steady estimate on this vehicle
    (:class:`~mavhealth.steady.Baseline`), with the same vehicle and filter."""
    from ..runner import read_baseline

    base = read_baseline(args.baseline, lambda: _monitor(args, baseline=None, basis="steady"),
                         allow_outlier=getattr(args, "accept_outlier", False))
    print(f"baseline from {args.baseline}: steady LOE " + " ".join(f"{v:+.3f}" for v in base.loe)
          + "; σ " + " ".join(f"{v:.3f}" for v in base.sigma))
    return base


def cmd_baseline(args) -> int:
    """Measure a healthy flight once and keep it as a small JSON file for --baseline."""
    from ..runner import write_baseline

    args.baseline = args.log
    base = baseline_of(args)
    out = Path(args.output) if args.output else Path(args.logs) / f"{Path(args.log).stem}.baseline.json"
    write_baseline(out, base)
    print(f"wrote {out} ({base.windows} steady estimates, vehicle {base.vehicle or '?'}, "
          f"window {base.window_s:g} s)")
    return 0


def cmd_replay(args) -> int:
    from ..ingest.sources import open_log
    from ..runner import run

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
    from ..sinks.summary import write_summary

    if not path.exists():
        write_summary(path, summary)


def _open(connection: str, **kw):
    from ..ingest.sources import open_link

    return open_link(connection, **kw)


def _live(args, connection: str, idle_timeout_s=None, out=None, judge=None) -> int:
    """Listen on ``connection`` until it ends; the exit code is 0 once the run was monitored to its end
    (the verdict is in the final lines and the summary), or ``judge(summary)`` if given (the demo)."""
    from ..ingest.sources import (
        PARAMS_WANTED,
        STREAM_RATES_HZ,
        LinkSource,
        StreamRequests,
        request_params,
        request_streams,
    )
    from ..runner import run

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
        now = time.monotonic()
        if asked.due(mon, rec, now):
            link.mav.srcSystem = mon.sysid
            request_streams(link, mon.sysid, mon.compid, STREAM_RATES_HZ)
            request_params(link, mon.sysid, mon.compid, PARAMS_WANTED)
        asked.measure(mon, rec, now)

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
    from ..recover import recover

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

    try:
        schedule = parse_faults(args.fault, 4)
    except ValueError as exc:  # the simulator's own error, naming what was wrong
        raise UsageError(f"--fault: {exc}") from None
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
