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
import sys

from ..errors import MavhealthError
from ..filters import DEFAULT_FILTER, FILTERS
from ..fleet.command import add_fleet_parser
from .commands import _demo_result, cmd_baseline, cmd_demo, cmd_listen, cmd_recover, cmd_replay
from .display import Table, _exit_code, _finish

__all__ = ["Table", "_demo_result", "_exit_code", "_finish", "build_parser", "main"]
log = logging.getLogger("mavhealth")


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
    p.add_argument("--record", choices=["none", "used"], default="none",
                   help="input messages copied into the MCAP as /mavlink/<NAME> (or the log's own topic "
                   "names): none (default; the log or the link's tlog has them) or used (the messages "
                   "mavhealth read: attitude, position, outputs, heartbeats, parameters, ...)")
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
                   "median (steady); auto: steady with --baseline, and for a vehicle built from its log "
                   "until it is identified from its own flight (--identify)")
    p.add_argument("--identify", choices=["auto", "off"], default="auto",
                   help="auto (default): a vehicle built from its log is identified from its first settled "
                   "seconds of flight (self-calibration: what changes after them is detected), then "
                   "judged each step; off: never")


def _accept_outlier(p: argparse.ArgumentParser) -> None:
    p.add_argument("--accept-outlier", action="store_true",
                   help="keep a baseline flight in which one motor stands out (a fault there is then hidden)")


def _version() -> str:
    from .. import __version__
    from ..filters.compiled import available

    core = "compiled filter core" if available() else "numpy filter core (the extension is not built)"
    return f"mavhealth {__version__} ({core})"


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="mavhealth", description="Per-motor health of multirotors.",
                                 epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-v", "--verbose", action="store_true")
    ap.add_argument("--version", action="version", version=_version(),
                    help="the version, and which filter core runs (compiled, or the numpy reference)")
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
    add_fleet_parser(sub)  # `mavhealth fleet run|status` (mavhealth/fleet/)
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
    except (MavhealthError, OSError) as exc:  # a bug (any other exception) shows its traceback
        print(f"mavhealth: {exc}", file=sys.stderr)
        return 2
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


if __name__ == "__main__":
    raise SystemExit(main())
