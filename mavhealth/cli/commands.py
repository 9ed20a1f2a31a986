"""The commands: ``replay``, ``listen``, ``baseline``, ``recover`` and ``demo``, each taking the parsed
arguments and returning the exit code.

Outputs never overwrite each other silently (:func:`_outputs`): ArduPilot names every vehicle's logs
``1.BIN``, ``2.BIN``…, so ``replay a/1.BIN`` then ``replay b/1.BIN`` would both write ``logs/1.mcap``.
A default name already taken gets the next free number (``logs/1-2.mcap``, ``logs/1-3.mcap``…; the MCAP
and its summary move together), said when the run starts, and held from then (an empty MCAP made at
once, so that runs started together take different numbers; removed if the run writes nothing). A path
given (``--mcap``, ``--summary``, ``-o``) that exists is refused in one line; ``--force`` overwrites.
"""

from __future__ import annotations

import gc
import itertools
import os
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from ..config import LIVE_PARAM_WAIT_S, MonitorConfig
from ..errors import InputError, UsageError
from ..health import HealthConfig
from ..ids import OWN_COMPID
from ..monitor import HealthMonitor
from ..vehicle import load_profile
from .display import Progress, Table, Waiting, _exit_code, _failed_outputs, _finish, _output_failed


@dataclass
class Outputs:
    """A run's MCAP and summary paths; ``taken``: the default MCAP name that was taken (this run got the
    next number), ``held``: the MCAP is an empty file this run made to hold the name (:meth:`release`)."""

    mcap: Path
    summary: Path
    taken: Path | None = None
    held: bool = False

    def say(self, out) -> None:
        if self.taken is not None:
            out.write(f"{self.taken} is taken (an earlier run's): this run writes {self.mcap} and "
                      f"{self.summary} (--force overwrites instead)\n")
            out.flush()

    def release(self) -> None:
        """The held MCAP removed if the run wrote nothing into it (no estimate: no MCAP, as before)."""
        if self.held:
            self.held = False
            try:
                if self.mcap.stat().st_size == 0:
                    self.mcap.unlink()
            except OSError:
                pass


def _refuse_existing(what: str, path: Path) -> None:
    if path.is_dir():
        raise UsageError(f"{what} {path}: is a directory: expected a file to write")
    if path.exists() or path.is_symlink():
        raise UsageError(f"{what} {path}: exists (an earlier run's?): give another path, or --force to "
                         "overwrite it")


def _hold(path: Path) -> bool | None:
    """Makes ``path`` as an empty file, only if it does not exist: True when made, None when it exists
    (another run took it meanwhile), False when it cannot be made here (the sink will say why)."""
    try:
        os.close(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
    except FileExistsError:
        return None
    except OSError:
        return False
    return True


def _outputs(args, stem: str) -> Outputs:
    """The run's outputs, never overwriting silently (see the module doc); ``--force`` overwrites."""
    force = getattr(args, "force", False)
    summary_given = Path(args.summary) if args.summary else None
    if summary_given is not None and not force:
        _refuse_existing("--summary", summary_given)
    if args.mcap:
        mcap = Path(args.mcap)
        summary = summary_given or mcap.with_suffix(".summary.json")
        if not force:
            _refuse_existing("--mcap", mcap)
            if summary_given is None:
                _refuse_existing(f"the summary beside --mcap {mcap},", summary)
        return Outputs(mcap, summary)
    folder = Path(args.logs)
    first = folder / f"{stem}.mcap"
    if force:
        return Outputs(first, summary_given or first.with_suffix(".summary.json"))
    for n in itertools.count(1):
        mcap = first if n == 1 else folder / f"{stem}-{n}.mcap"
        summary = summary_given or mcap.with_suffix(".summary.json")
        if mcap.exists() or mcap.is_symlink() or (summary_given is None and summary.exists()):
            continue
        held = _hold(mcap)
        if held is None:
            continue
        return Outputs(mcap, summary, taken=None if n == 1 else first, held=held)
    raise AssertionError("unreachable")


def _free_name(first: Path, numbered) -> Path:
    """``first`` if it does not exist, else the first ``numbered(n)`` (n = 2, 3, …) that does not."""
    if not first.exists():
        return first
    return next(p for p in map(numbered, itertools.count(2)) if not p.exists())


def _monitor(args, baseline=None, basis: str | None = None, param_wait_s: float = 0.0) -> HealthMonitor:
    profile = load_profile(args.vehicle) if args.vehicle else None
    health = HealthConfig(warning=args.warning, critical=args.critical)
    return HealthMonitor(profile, MonitorConfig(filter_name=args.filter, health=health, sysid=args.sysid,
                                                compid=getattr(args, "compid", None),
                                                baseline=baseline, health_basis=basis or args.basis,
                                                param_wait_s=param_wait_s,
                                                identify=getattr(args, "identify", "auto")))


def _start_up_done() -> None:
    """The run is about to read its input: what the imports and the set-up made (~40,000 objects:
    numpy, pymavlink's message classes, the dialect) is frozen out of the cyclic garbage collector.
    Each of its full collections walked them all — 13-15 ms on the packet thread, the worst live
    latencies (bench/live_latency: ~20 ms, a few times a minute). Objects made from here on are
    collected as before; this is the command line's process (the MAVProxy module leaves its host's
    collector alone). And numpy's first median of a process imports numpy.ma (~20 ms): that is done
    here, not at the first summary checkpoint, on the packet thread."""
    import numpy.ma  # noqa: F401 - imported for what it costs, now rather than mid-flight

    gc.collect()
    gc.freeze()


def _foxglove(args):
    """The --foxglove server, started now (a port in use fails here, before the run), or None."""
    address = getattr(args, "foxglove", None)
    if address is None:
        return None
    try:
        from ..sinks.live_foxglove import FoxgloveServer, parse_address
    except ImportError as exc:  # the SDK is an extra
        raise UsageError(f"--foxglove needs the Foxglove SDK: pip install 'mavhealth[foxglove]' ({exc})"
                         ) from None
    server = FoxgloveServer(*parse_address(address))
    print(f"foxglove: serving {server.url} (Foxglove: Open connection → Foxglove WebSocket; layout: "
          "python -m mavhealth.layouts -o mavhealth-foxglove.json)", file=sys.stderr)
    return server


def _sink_factory(args, mcap_path: Path, summary_path: Path, source_name: str, gcs_links, made: list,
                  live: bool = False):
    """The run's ``make_sinks``; ``made`` gets an entry when it is called (the outputs exist from then).
    ``live``: the summary's checkpoints are written off the packet thread."""
    from ..sinks import run_sinks

    rate_hz = getattr(args, "rate", None)
    if rate_hz is None:
        from ..sinks.gcs import DEFAULT_RATE_HZ  # pymavlink: imported by the sources already

        rate_hz = DEFAULT_RATE_HZ
    make = run_sinks(mcap_path, summary_path, source_name, gcs_links, rate_hz=rate_hz,
                     record=getattr(args, "record", "none"), foxglove=_foxglove(args),
                     background_checkpoints=live)

    def make_sinks(monitor):
        made.append(True)
        return make(monitor)

    return make_sinks


def _what_was_written(made: list, outs: Outputs, packets: int, monitor: HealthMonitor,
                      before: str = "any data arrived") -> str:
    """The end of the "interrupted" line (:func:`mavhealth.cli.main`): what this run wrote, and only that."""
    if made:
        return f"; outputs finished: {outs.mcap} and {outs.summary}"
    if packets == 0:
        return f" before {before}; nothing written"
    why = monitor.why_no_estimate() or "no estimate yet"
    return f" before anything was estimated ({packets} packets; {why}); nothing written"


def _keep_all(args, src) -> None:
    """``--record all``: a MAVLink source (a tlog, a link) also yields the message types mavhealth does
    not read, for the MCAP; a DataFlash or ULog reader yields what it reads (``all`` is ``used`` there)."""
    if getattr(args, "record", "none") == "all" and hasattr(src, "keep_unused"):
        src.keep_unused = True


def _pace(args) -> float | None:
    """The replay's pace in times real time, None for as fast as it decodes: ``--speed``, else real time
    when its health goes to a ground station (``--gcs``), else as fast as it goes; ``--fast`` always."""
    if getattr(args, "fast", False):
        return None
    if getattr(args, "speed", None) is not None:
        return args.speed
    return 1.0 if args.gcs else None


def baseline_of(args, option: str = "--baseline "):
    """The --baseline flight's steady LOE per motor and the σ of a steady estimate on this vehicle
    (:class:`~mavhealth.steady.Baseline`), with the same vehicle and filter. ``option`` starts an error
    about the file ("" for the ``baseline`` command, whose file is its log)."""
    from ..runner import read_baseline

    if Path(args.baseline).is_dir():
        raise InputError(f"{option}{args.baseline}: is a directory: expected the baseline file 'mavhealth "
                         "baseline' wrote or a healthy flight's log")
    try:
        base = read_baseline(args.baseline, lambda: _monitor(args, baseline=None, basis="steady"),
                             allow_outlier=getattr(args, "accept_outlier", False))
    except InputError as exc:  # a log's error names the path alone: say it was the baseline
        if not option or str(exc).startswith("baseline "):
            raise
        raise InputError(f"{option}{exc}") from None
    print(f"baseline from {args.baseline}: steady LOE " + " ".join(f"{v:+.3f}" for v in base.loe)
          + "; σ " + " ".join(f"{v:.3f}" for v in base.sigma))
    return base


def cmd_baseline(args) -> int:
    """Measure a healthy flight once and keep it as a small JSON file for --baseline."""
    from ..runner import write_baseline

    args.baseline = args.log
    if args.output and not args.force:
        _refuse_existing("-o", Path(args.output))
    base = baseline_of(args, option="")
    stem, folder = Path(args.log).stem, Path(args.logs)
    if args.output:
        out = Path(args.output)
    elif args.force:
        out = folder / f"{stem}.baseline.json"
    else:
        first = folder / f"{stem}.baseline.json"
        out = _free_name(first, lambda n: folder / f"{stem}-{n}.baseline.json")
        if out != first:
            print(f"{first} is taken (an earlier baseline): writing {out} (--force overwrites instead)")
    write_baseline(out, base)
    print(f"wrote {out} ({base.windows} steady estimates, vehicle {base.vehicle or '?'}, "
          f"window {base.window_s:g} s)")
    return 0


def cmd_replay(args) -> int:
    from ..ingest.sources import open_log
    from ..pacing import Paced
    from ..runner import Interrupted, run

    base = baseline_of(args) if args.baseline else None
    src = open_log(args.log)
    _keep_all(args, src)
    gcs = [_open(c) for c in args.gcs]
    quiet = getattr(args, "quiet", False)
    outs = _outputs(args, Path(args.log).stem)  # once the inputs are known good: nothing held for nothing
    mcap, summary_path = outs.mcap, outs.summary
    try:
        outs.say(sys.stdout)
        monitor = _monitor(args, baseline=base)
        speed = _pace(args)
        source = src
        if speed is not None:
            source = Paced(src, speed, follows=lambda rec: monitor.sysid is not None
                           and (rec.sysid, rec.compid) == (monitor.sysid, monitor.compid))
            if not quiet:
                print(f"mavhealth: replaying at {speed:g}× the pace it was flown (vehicle time)"
                      + (", as the ground station would have seen it; --fast for as fast as it decodes"
                         if args.gcs else ""), file=sys.stderr)
        progress = Progress(src, enabled=not quiet)
        made: list = []
        finished = False
        _start_up_done()
        try:
            summary = run(source, monitor, _sink_factory(args, mcap, summary_path, str(args.log), gcs, made),
                          str(args.log), on_event=progress)
            finished = True
        except Interrupted as exc:
            exc.outputs = _what_was_written(made, outs, src.stats.messages, monitor,
                                            before="any MAVLink message was read")
            raise
        finally:
            progress.done(finished)
    finally:
        outs.release()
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
    if args.plot and mcap.exists():
        _plot(mcap, summary)
    return 2 if _output_failed(summary) else _exit_code(summary)


def _plot(mcap: Path, summary: dict) -> None:
    """``replay --plot``: the run's picture beside its MCAP; a run with nothing to draw says so and keeps
    its verdict's exit code."""
    from .plot import plot_run

    try:
        print(f"wrote {plot_run(mcap, mcap.with_suffix('.png'), summary)}")
    except InputError as exc:
        print(f"mavhealth: no plot: {exc}", file=sys.stderr)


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
    out = out or sys.stdout  # looked up now, not at import: tests and wrappers replace sys.stdout
    base = baseline_of(args) if getattr(args, "baseline", None) else None  # a bad one fails before the link
    key = getattr(args, "signing_key", None)
    link = _open(connection, source_component=OWN_COMPID, signing_key=key,
                 require_signing=getattr(args, "require_signing", False))
    gcs = ([] if args.no_send else [link]) + [_open(c, signing_key=key) for c in args.gcs]
    stem = args.name or f"live-{time.strftime('%Y%m%d-%H%M%S')}"
    outs = _outputs(args, stem)
    try:
        outs.say(out)
        return _monitor_link(args, connection, link, gcs, outs, idle_timeout_s, out, judge, base)
    finally:
        outs.release()


def _monitor_link(args, connection: str, link, gcs, outs: Outputs, idle_timeout_s, out, judge, base) -> int:
    """:func:`_live` once the link and the outputs are open."""
    from ..ingest.sources import (
        PARAMS_WANTED,
        STREAM_RATES_HZ,
        LinkSource,
        StreamRequests,
        request_params,
        request_streams,
    )
    from ..runner import Interrupted, run

    mcap, summary_path = outs.mcap, outs.summary
    monitor = _monitor(args, baseline=base, param_wait_s=LIVE_PARAM_WAIT_S)
    waiting = None if getattr(args, "quiet", False) else Waiting(connection, monitor)
    src = LinkSource(link, duration_s=args.duration, idle_timeout_s=idle_timeout_s,
                     on_wait=None if waiting is None else lambda: waiting.tick(src))
    _keep_all(args, src)
    asked = StreamRequests()

    def on_record(rec, mon: HealthMonitor) -> None:
        now = time.monotonic()
        if asked.due(mon, rec, now):
            link.mav.srcSystem = mon.sysid
            request_streams(link, mon.sysid, mon.compid, STREAM_RATES_HZ)
            request_params(link, mon.sysid, mon.compid, PARAMS_WANTED)
        asked.measure(mon, rec, now)

    table = Table(out)
    made: list = []
    _start_up_done()
    try:
        summary = run(src, monitor, _sink_factory(args, mcap, summary_path, connection, gcs, made, live=True),
                      connection, on_event=table, on_record=on_record)
    except Interrupted as exc:
        exc.outputs = _what_was_written(made, outs, src.packets, monitor)
        raise
    outs.release()  # before the checks below, which look for the MCAP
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
    from ..recover import default_output, recover

    output = args.output
    if output is not None and not args.force:
        _refuse_existing("-o", Path(output))
    elif output is None and not args.force:
        first = default_output(Path(args.mcap))
        output = _free_name(first, lambda n: first.with_name(f"{first.name[:-len('.mcap')]}-{n}.mcap"))
        if output != first:
            print(f"{first} is taken (an earlier recovery): writing {output} (--force overwrites instead)")
    r = recover(args.mcap, output, args.summary)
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
    for text, spec in zip(args.fault, schedule.specs, strict=True):
        if spec.t_start_s >= args.duration:
            given = " (the default)" if getattr(args, "fault_default", False) else ""
            raise UsageError(f"--fault {text}{given}: starts at {spec.t_start_s:g} s, not before the flight "
                             f"ends (--duration {args.duration:g} s): it would never be injected; give a "
                             "longer --duration or an earlier fault time")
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
