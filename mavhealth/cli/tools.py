"""The tools around a run: ``mavhealth plot``, ``mavhealth export`` and ``mavhealth info``
(:func:`add_tool_parsers` registers them on the command line's subparsers).

``plot RUN.mcap|RUN.summary.json``  the run's LOE per motor with σ, levels, alerts, not-judged spans (PNG)
``export RUN.mcap --csv|--jsonl``   the run's time series as CSV (one file per topic) or JSON lines
``info LOG``                        what a tlog / .bin / .ulg is and whether mavhealth can judge it

Errors (a missing file, a directory, a file of the wrong kind, an MCAP without health topics) are one
line on stderr and exit code 2 (:func:`mavhealth.cli.main` prints them).
"""

from __future__ import annotations

import argparse
import sys
import textwrap
from pathlib import Path

TOOLS_EPILOG = """exit codes:
  plot     0 written (a line on stderr when the MCAP was read only in part); 2 on an error
  export   0 written; 2 on an error, or when the MCAP was read only in part (what was readable is
           written, and one line on stderr says where reading stopped)
  info     0 mavhealth can judge the log; 1 it can read it but not judge it (the line 'judged' says
           why); 2 on an error (a log it cannot read)"""


def _level(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number in (0, 1], got {text!r}") from None
    if not 0.0 < v <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a number in (0, 1], got {text!r}")
    return v


def _wrap(text: str) -> str:
    return textwrap.fill(text, width=100)


def add_tool_parsers(sub) -> None:
    """Registers ``plot``, ``export`` and ``info`` on ``sub`` (``ArgumentParser.add_subparsers()``)."""
    fmt = argparse.RawDescriptionHelpFormatter
    plot = sub.add_parser("plot", help="a run's LOE per motor over time, with σ, levels and alerts, as a PNG",
                          description=_wrap("Draws the run of an MCAP (or of a summary JSON, whose MCAP is "
                          "beside it): each motor's LOE with its ±σ band, the warning and critical levels, "
                          "the alerts where they were raised, and the spans where a motor was not judged."),
                          epilog=TOOLS_EPILOG, formatter_class=fmt)
    plot.add_argument("run", metavar="RUN.mcap|RUN.summary.json",
                      help="the MCAP a run wrote, or its summary JSON (its MCAP is found beside it)")
    plot.add_argument("-o", "--output", metavar="FILE.png", help="the PNG (default: beside the input, "
                      "<run>.png)")
    plot.add_argument("--warning", type=_level, help="draw the warning level here (default: the run's, "
                      "else 0.2)")
    plot.add_argument("--critical", type=_level, help="draw the critical level here (default: the run's, "
                      "else 0.5)")
    plot.set_defaults(func=cmd_plot)

    export = sub.add_parser("export", help="a run's MCAP as CSV (one file per topic) or JSON lines",
                            description=_wrap("The time series of a run's MCAP as tables, as mavlogdump "
                            "--format csv gives a tlog's: CSV, one file per topic (<run>.mavhealth_loe.csv, "
                            "... beside the MCAP: each reads into pandas as the table it is), or JSON lines, "
                            "one object per message with its topic and time (s)."),
                            epilog=TOOLS_EPILOG, formatter_class=fmt)
    export.add_argument("mcap", metavar="RUN.mcap", help="the MCAP a run wrote")
    how = export.add_mutually_exclusive_group(required=True)
    how.add_argument("--csv", dest="format", action="store_const", const="csv",
                     help="CSV, one file per topic: timestamp (s), then the message's fields flattened")
    how.add_argument("--jsonl", dest="format", action="store_const", const="jsonl",
                     help="JSON lines: one object per message: topic, timestamp (s), its fields")
    export.add_argument("-o", "--output", metavar="FILE|-",
                        help="the output: '-' for stdout (CSV: one topic); a file (CSV with several topics: "
                        "the stem of one file per topic); default beside the MCAP")
    export.add_argument("--topic", action="append", metavar="TOPIC",
                        help="a topic to export, shell wildcards allowed ('/mavlink/*'); repeatable "
                        "(default: the run's /mavhealth/* topics)")
    export.set_defaults(func=cmd_export)

    info = sub.add_parser("info", help="what a log is, and whether mavhealth can judge it (no replay)",
                          description=_wrap("What a tlog, DataFlash .bin or PX4 .ulg is: autopilot, vehicle, "
                          "frame, motors, duration, time armed and airborne, the rates of the streams "
                          "mavhealth needs, and whether it can be judged, on which basis. Reads the log "
                          "once; runs no filter."), epilog=TOOLS_EPILOG, formatter_class=fmt)
    info.add_argument("log", help="a tlog, ArduPilot DataFlash .bin or PX4 .ulg")
    info.add_argument("--json", action="store_true", help="machine-readable output (one JSON object)")
    info.add_argument("--vehicle", help="check this vehicle profile against the log (a built-in name or a "
                      "TOML path, as for replay)")
    info.add_argument("--sysid", type=int, help="the vehicle's system id (default: the first autopilot "
                      "heartbeat)")
    info.set_defaults(func=cmd_info)


def cmd_plot(args) -> int:
    from .export import run_stem
    from .plot import read_series, resolve_input, save_plot, with_levels

    mcap, summary = resolve_input(args.run)
    if args.output:
        out = Path(args.output)
    else:
        stem = run_stem(Path(args.run))
        out = stem.with_name(stem.name + ".png")
    series = with_levels(read_series(mcap, summary), args.warning, args.critical)
    if series.warning >= series.critical:
        from ..errors import UsageError

        raise UsageError(f"--warning {series.warning:g} must be below --critical {series.critical:g}")
    print(f"wrote {save_plot(series, out)}")
    if series.stopped:
        print(f"mavhealth: {mcap}: {series.stopped}; plotted what came before it", file=sys.stderr)
    return 0


def cmd_export(args) -> int:
    from .export import export_csv, export_jsonl

    to_stdout = args.output == "-"
    export = export_csv if args.format == "csv" else export_jsonl
    try:
        result = export(args.mcap, args.output, args.topic, stdout=sys.stdout)
    except BrokenPipeError:  # `mavhealth export … -o - | head`: the reader has what it wanted
        _quiet_stdout()
        return 141  # as a shell reports a process ended by SIGPIPE
    if not to_stdout:
        for path, rows in result.rows.items():
            print(f"wrote {path} ({rows} row{'' if rows == 1 else 's'})")
    if result.stopped:
        print(f"mavhealth: {args.mcap}: {result.stopped}; exported what came before it", file=sys.stderr)
        return 2
    return 0


def _quiet_stdout() -> None:
    """stdout to /dev/null, so that the interpreter's own flush at exit does not fail again."""
    import os

    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):  # not a file descriptor (a test's capture)
        pass


def cmd_info(args) -> int:
    from .info import format_info, info_json, log_info

    info = log_info(args.log, vehicle=args.vehicle, sysid=args.sysid)
    print(info_json(info) if args.json else format_info(info))
    return 0 if info.can_judge else 1
