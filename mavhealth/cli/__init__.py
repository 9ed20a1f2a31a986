"""Command line: ``mavhealth listen``, ``mavhealth replay``, ``mavhealth demo``.

``listen CONNECTION``  a live MAVLink link (udpin:/udpout:/tcp:/tcpin:/serial); health goes back over it
                       and to every ``--gcs`` connection as NAMED_VALUE_FLOAT LOE1…n and STATUSTEXT.
``replay LOG``         a recorded log, as fast as it decodes (paced at the flight's own time when its health
                       goes to a ``--gcs``), with a progress bar on a terminal.
``demo``               starts the bundled simulator with a motor fault, listens to it over UDP loopback,
                       shows the per-motor table as it flies and ends with the alert it raised.

Every run writes an MCAP (Foxglove opens it) and a summary JSON, by default under ``logs/``, and ends
with the per-flight verdict (:func:`_finish`). No output overwrites another silently: a default name
already taken gets the next free number (``logs/1.mcap`` → ``logs/1-2.mcap``, said when the run starts),
a path given (``--mcap``, ``--summary``, ``-o``) that exists is refused unless ``--force``. Exit codes
(:data:`EPILOG`): ``replay`` 0 healthy, 1 a warning or critical, 2 not judged or an error; ``listen`` 0
once monitored to its end; ``demo`` 0 when it showed the fault it injected.

``-v`` / ``-q`` go before or after the subcommand (``mavhealth replay x.tlog -v``).
"""
from __future__ import annotations

import argparse
import logging
import math
import signal
import sys

from ..errors import MavhealthError
from ..filters import DEFAULT_FILTER, FILTERS
from ..fleet.command import add_fleet_parser
from .commands import _demo_result, cmd_baseline, cmd_demo, cmd_listen, cmd_recover, cmd_replay
from .display import Table, _exit_code, _finish
from .tools import add_tool_parsers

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
  all      130 interrupted (Ctrl-C), 143 terminated (SIGTERM): the outputs are finished either way

outputs: an MCAP and a summary JSON under --logs, named after the log (replay) or the time (listen). A
default name already taken gets the next free number (logs/1.mcap exists: logs/1-2.mcap), said when the
run starts; a --mcap, --summary or -o that exists is refused unless --force. Nothing is overwritten
silently."""

# NAMED_VALUE_FLOAT rate by default (mavhealth.sinks.gcs.DEFAULT_RATE_HZ); the issue's ~4 Hz: an
# autopilot that logs what it receives (ArduPilot's NVF records) is not flooded
RATE_HELP = ("NAMED_VALUE_FLOAT LOE1..n rate in Hz of vehicle time (default 4; an autopilot that logs the "
             "values it receives, as ArduPilot does in NVF records, is not flooded; more may be asked)")
FORCE_HELP = ("overwrite outputs that exist: a --mcap / --summary path given, or the default names (without "
              "it a path given that exists is refused, and a default name taken gets the next number)")


def _positive(what: str):
    """An argparse type: a finite number > 0, or the parser's one-line error naming what was expected."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what} > 0, got {text!r}") from None
        if not (math.isfinite(value) and value > 0):
            raise argparse.ArgumentTypeError(f"expected {what} > 0, got {text!r}")
        return value
    parse.__name__ = what  # argparse names the type in some errors
    return parse


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--vehicle", help="vehicle profile: a built-in name (uaf02e, sitl-quad) or a TOML path; "
                   "default: recognised from the stream (the simulator announces itself)")
    _filter(p)
    p.add_argument("--mcap", help="MCAP output (default logs/<name>.mcap, or logs/<name>-2.mcap … when that "
                   "exists); refused if it exists, unless --force")
    p.add_argument("--summary", help="summary JSON (default next to the MCAP); refused if it exists, unless "
                   "--force")
    p.add_argument("--record", choices=["none", "used", "all"], default="none",
                   help="input messages copied into the MCAP, as /mavlink/<NAME>, /dataflash/<TYPE> or "
                   "/ulog/<topic> by what the input is: none (default; the log or the link's tlog has "
                   "them: ~4.3 MB of MCAP per 10 min of 50 Hz flight), used (the messages mavhealth "
                   "read: attitude, position, outputs, heartbeats, parameters, ...) or all (every message "
                   "of a tlog or a link, of any type and sender, unrounded: several times the size of the "
                   "log; for a .bin or a .ulg the same as used)")
    p.add_argument("--logs", default="logs", help="folder for the default outputs (default logs/)")
    p.add_argument("--gcs", action="append", default=[], metavar="CONNECTION",
                   help="also send health to this MAVLink connection (repeatable)")
    p.add_argument("--sysid", type=int, help="the vehicle's system id (default: first autopilot heartbeat)")
    p.add_argument("--compid", type=int, help="its autopilot's component id (default: that of the first "
                   "autopilot heartbeat); records of other components are not used")
    p.add_argument("--rate", type=_positive("a rate in Hz"), default=None, metavar="HZ", help=RATE_HELP)
    p.add_argument("--force", action="store_true", help=FORCE_HELP)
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


def _filter(p: argparse.ArgumentParser) -> None:
    p.add_argument("--filter", choices=sorted(FILTERS), default=DEFAULT_FILTER,
                   help=f"the estimator of each motor's LOE (default {DEFAULT_FILTER}: the paper's adaptive "
                   "two-stage UKF made robust; atsukf-paper: its equations read literally; tsukf: two-stage "
                   "UKF; aukf: augmented-state UKF, the paper's baseline)")


def _say_options(p: argparse.ArgumentParser, top: bool) -> None:
    """``-v`` / ``-q`` on the main parser and on every subcommand's (after the subcommand they must not
    reset what was given before it: SUPPRESS leaves the main parser's value alone)."""
    default = False if top else argparse.SUPPRESS
    p.add_argument("-v", "--verbose", action="store_true", default=default,
                   help="debug logging on stderr (what was read, asked and decided)")
    p.add_argument("-q", "--quiet", action="store_true", default=default,
                   help="say less on stderr: no progress bar, no waiting messages, no warnings (errors and "
                   "the results on stdout stay)")


def _subparsers(parser: argparse.ArgumentParser):
    """Every subcommand's parser under ``parser``, at any depth (``fleet run``), each once."""
    seen: set[int] = set()
    todo = [parser]
    while todo:
        p = todo.pop()
        for action in p._actions:
            if isinstance(action, argparse._SubParsersAction):
                for child in action.choices.values():
                    if id(child) not in seen:
                        seen.add(id(child))
                        todo.append(child)
                        yield child


def _foxglove_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--foxglove", nargs="?", const="127.0.0.1:8765", metavar="HOST:PORT",
                   help="also serve the run live to Foxglove over a WebSocket (default 127.0.0.1:8765, this "
                   "machine only; 0.0.0.0:PORT serves the network): the MCAP's /mavhealth channels; needs "
                   "pip install 'mavhealth[foxglove]'")


def _accept_outlier(p: argparse.ArgumentParser) -> None:
    p.add_argument("--accept-outlier", action="store_true",
                   help="keep a baseline flight in which one motor stands out (a fault there is then hidden)")


def _version() -> str:
    from .. import __version__, _native
    from ..filters.compiled import available

    core = "compiled filter core" if available() else "numpy filter core (the extension is not built)"
    from ..sinks.mcap.encode import C_PRINTER  # imported by the CLI already (its display)

    printer = ("C MCAP printer" if C_PRINTER is not None
               else "Python MCAP printer (the extension is not built)")
    modules = "compiled modules" if _native.mode == "compiled" else f"Python modules: {_native.reason}"
    return f"mavhealth {__version__} ({core}; {printer}; {modules})"


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="mavhealth", description="Per-motor health of multirotors.",
                                 epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    _say_options(ap, top=True)
    ap.add_argument("--version", action="version", version=_version(),
                    help="the version, which filter core runs (compiled, or the numpy reference), whether "
                    "the MCAP's numbers are printed in C, and whether the per-step modules run compiled")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND",
                            help="one of these; 'mavhealth COMMAND -h' for its options")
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
    _foxglove_option(listen)
    listen.set_defaults(func=cmd_listen)
    replay = sub.add_parser("replay", help="a recorded log: tlog, ArduPilot DataFlash .bin or PX4 .ulg",
                            epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    replay.add_argument("log", help="the flight's log: a tlog, an ArduPilot DataFlash .bin or a PX4 .ulg")
    _common(replay)
    pace = replay.add_mutually_exclusive_group()
    pace.add_argument("--speed", type=_positive("a factor of real time"), metavar="X",
                      help="replay at X times the pace it was flown (vehicle time), as a ground station saw "
                      "it; with --gcs the default is 1 (real time), without it a replay runs as fast as it "
                      "decodes")
    pace.add_argument("--fast", action="store_true",
                      help="as fast as it decodes, also with --gcs (a 60 s flight in about a second)")
    replay.add_argument("--baseline", metavar="LOG|JSON",
                        help="a healthy flight of the same vehicle (its log, or the file 'mavhealth "
                        "baseline' wrote): LOE is reported against its steady state")
    _accept_outlier(replay)
    replay.add_argument("--plot", action="store_true",
                        help="also draw the run as a PNG beside the MCAP (what 'mavhealth plot' draws)")
    replay.set_defaults(func=cmd_replay)
    baseline = sub.add_parser("baseline", help="measure a healthy flight once, for --baseline (a JSON file)")
    baseline.add_argument("log", help="a healthy flight of the vehicle: tlog, DataFlash .bin or .ulg")
    _accept_outlier(baseline)
    baseline.add_argument("-o", "--output", help="the baseline file (default logs/<log name>.baseline.json, "
                          "or logs/<log name>-2.baseline.json … when that exists); refused if it exists, "
                          "unless --force")
    baseline.add_argument("--vehicle", help="vehicle profile, as for replay (default: from the log)")
    _filter(baseline)
    baseline.add_argument("--logs", default="logs", help="folder for the default output (default logs/)")
    baseline.add_argument("--force", action="store_true", help="overwrite the baseline file if it exists")
    baseline.set_defaults(func=cmd_baseline, sysid=None, warning=0.2, critical=0.5, basis="steady")
    recover = sub.add_parser("recover", help="rebuild an indexed MCAP (and its summary) from a run killed "
                             "hard (SIGKILL, power loss); the input is left as it is")
    recover.add_argument("mcap", metavar="FILE.mcap", help="the MCAP of the run that was killed")
    recover.add_argument("-o", "--output", help="the rebuilt file (default FILE.recovered.mcap, or "
                         "FILE.recovered-2.mcap … when that exists); refused if it exists, unless --force")
    recover.add_argument("--force", action="store_true", help="overwrite the rebuilt file if it exists")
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
                      choices=["hover", "takeoff-hover-land", "box"],
                      help="the simulator's flight plan (default takeoff-hover-land)")
    demo.add_argument("--duration", type=_positive("simulated seconds"), default=45.0,
                      help="simulated seconds (default 45); a --fault must start before the end")
    demo.add_argument("--speed", type=_positive("a factor of real time"), default=3.0,
                      help="times real time (default 3)")
    demo.add_argument("--seed", type=int, default=1,
                      help="the simulator's random seed: noise, gusts (default 1)")
    demo.add_argument("--port", type=int, help="UDP port on 127.0.0.1 (default: a free one)")
    _foxglove_option(demo)
    demo.set_defaults(func=cmd_demo, no_send=False, name=None, signing_key=None, require_signing=False)
    add_fleet_parser(sub)  # `mavhealth fleet run|status` (mavhealth/fleet/)
    add_tool_parsers(sub)  # `mavhealth plot|export|info` (mavhealth/cli/tools.py)
    for p in _subparsers(ap):  # every subcommand, those added above by other modules too
        if "-v" not in p._option_string_actions and "-q" not in p._option_string_actions:
            _say_options(p, top=False)
    return ap


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.verbose and args.quiet:
        parser.error("-v and -q: one or the other")
    if getattr(args, "fault", False) is None:
        args.fault, args.fault_default = ["1:step:0.4@30"], True
    level = logging.DEBUG if args.verbose else logging.ERROR if args.quiet else logging.WARNING
    logging.basicConfig(level=level, format="mavhealth: %(levelname)s %(name)s: %(message)s")
    # basicConfig does nothing where logging was set up before (a program calling main, a test
    # runner): -v / -q then still set what mavhealth's own loggers pass on, for this call only
    own = logging.getLogger("mavhealth")
    own_level = own.level
    own.setLevel(level)
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)  # tiny matrices: BLAS threads only contend
    previous = {sig: signal.signal(sig, _on_signal) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        return args.func(args)
    except KeyboardInterrupt as exc:  # _Terminate, runner.Interrupted or a plain Ctrl-C
        terminated = isinstance(exc, _Terminate) or getattr(exc, "signal_name", None) == "SIGTERM"
        print(f"mavhealth: {'terminated' if terminated else 'interrupted'}{_what_was_written(exc)}",
              file=sys.stderr)
        return 143 if terminated else 130
    except (MavhealthError, OSError) as exc:  # a bug (any other exception) shows its traceback
        print(f"mavhealth: {exc}", file=sys.stderr)
        return 2
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        own.setLevel(own_level)


def _what_was_written(exc: KeyboardInterrupt) -> str:
    """The end of the interrupted line: what the run says it wrote (``exc.outputs``, set by the
    commands), else "outputs finished" for a run that ended (its outputs are finished), else nothing: a
    Ctrl-C outside a run (opening the link, starting the simulator) had nothing open."""
    said = getattr(exc, "outputs", None)
    if said is not None:
        return said
    runner = sys.modules.get("mavhealth.runner")
    return "; outputs finished" if runner is not None and isinstance(exc, runner.Interrupted) else ""


if __name__ == "__main__":
    raise SystemExit(main())
