"""``mavhealth fleet run``, ``mavhealth fleet status`` and ``mavhealth fleet report``: the parser
(registered by ``mavhealth.cli``) and the three commands. Dask and DuckDB (and matplotlib, for the report) are
imported only when a fleet command runs."""

from __future__ import annotations

import argparse
import sys

FLEET_EPILOG = """exit codes:
  fleet run     over the batch, as replay per log: 0 every flight replayed (or skipped: in the history)
                healthy; 1 a warning or a critical in any; 2 any file failed or could not be judged, or
                an error (the history in use by another run, a scheduler that does not answer)
  fleet status  0; 2 on an error
  fleet report  0; 2 on an error (the history cannot be read, the report folder cannot be written)
  all           130 interrupted (Ctrl-C), 143 terminated: the flights committed stay committed"""


def add_fleet_parser(sub) -> None:
    """``fleet run`` / ``fleet status`` / ``fleet report`` on the subcommands ``sub`` of the ``mavhealth``
    parser."""
    fmt = argparse.RawDescriptionHelpFormatter
    fleet = sub.add_parser("fleet", help="many logs of many vehicles into one history (a DuckDB file)",
                           epilog=FLEET_EPILOG, formatter_class=fmt)
    cmds = fleet.add_subparsers(dest="fleet_command", required=True, metavar="COMMAND",
                                help="run, status or report; 'mavhealth fleet COMMAND -h' for its options")
    run = cmds.add_parser("run", help="replay every log found into the history, in parallel on Dask",
                          epilog=FLEET_EPILOG, formatter_class=fmt)
    run.add_argument("paths", nargs="+", metavar="LOG_OR_DIR",
                     help="logs (.tlog, .bin, .ulg: read by content) and folders (searched recursively)")
    run.add_argument("--db", required=True, metavar="FILE",
                     help="the history (a DuckDB file; made if missing)")
    run.add_argument("--workers", type=int, metavar="N",
                     help="worker processes of the local cluster (default: one per CPU)")
    run.add_argument("--scheduler", metavar="ADDRESS",
                     help="a running Dask scheduler, e.g. tcp://HOST:8786, instead of a local cluster (its "
                     "workers must have this mavhealth and see the logs at the same paths)")
    run.add_argument("--worker-wait", type=float, default=30.0, metavar="S",
                     help="how long the batch waits while the cluster has no worker (every worker of a "
                     "--scheduler gone) before it fails the logs not yet replayed (default 30)")
    run.add_argument("--force", action="store_true",
                     help="replay logs already in the history too, replacing their rows")
    run.add_argument("--vehicle-id", metavar="ID",
                     help="the vehicle of every log of this run (default: from each log: the flight "
                     "controller's unique id, else SYSID_THISMAV and the frame, else the folder's name)")
    run.set_defaults(func=cmd_fleet_run)
    status = cmds.add_parser("status", help="each vehicle's flights and its worst motors",
                             epilog=FLEET_EPILOG, formatter_class=fmt)
    status.add_argument("--db", required=True, metavar="FILE", help="the history")
    _drift_options(status)
    status.set_defaults(func=cmd_fleet_status)
    report = cmds.add_parser("report", help="a static HTML page of the history: an overview, and each "
                             "vehicle's motors over its flights in a picture", epilog=FLEET_EPILOG,
                             formatter_class=fmt)
    report.add_argument("--db", required=True, metavar="FILE", help="the history (opened read-only)")
    report.add_argument("--out", required=True, metavar="DIR",
                        help="the folder to write index.html and one PNG per vehicle into (made if missing; "
                        "other files in it are left alone)")
    _drift_options(report)
    report.set_defaults(func=cmd_fleet_report)


def _drift_options(p) -> None:
    """The drift's settings (:class:`~mavhealth.fleet.drift.DriftSettings`) on ``status`` and ``report``."""
    p.add_argument("--baseline-flights", type=int, default=3, metavar="N",
                   help="a vehicle's first N flights judged healthy (or unclear only on the balance) with a "
                   "balance are its baseline (default 3)")
    p.add_argument("--drift-window", type=int, default=5, metavar="N",
                   help="the trend of a motor's drift is taken over its last N flights (default 5, at "
                   "least 3)")
    p.add_argument("--flag-loe", type=float, default=0.1, metavar="LOE",
                   help="the drift a motor is flagged at, 2 standard errors above it (default 0.1)")


def _drift_settings(args):
    from .drift import DriftSettings

    d = DriftSettings()  # what a caller's namespace lacks (a script's own, say) keeps its default
    return DriftSettings(baseline_flights=getattr(args, "baseline_flights", d.baseline_flights),
                         window=getattr(args, "drift_window", d.window),
                         flag_loe=getattr(args, "flag_loe", d.flag_loe))


def cmd_fleet_run(args) -> int:
    from .batch import run_batch

    return run_batch(args.paths, args.db, workers=args.workers, scheduler=args.scheduler, force=args.force,
                     vehicle_id=args.vehicle_id, worker_wait_s=args.worker_wait).exit_code


def _n(n: int, what: str) -> str:
    return f"{n} {what}" + ("" if n == 1 else "s")


def _loe(v: float | None) -> str:
    return "   —" if v is None else f"{v:.3f}"


def cmd_fleet_status(args, out=None) -> int:
    """Per vehicle: its flights, its baseline, the motors to inspect (drift flags, worst first, with the
    evidence), then every motor's latest flight LOE and drift against the baseline; the vehicles with a
    flag first."""
    from .batch import _shown
    from .drift import flagged_first, vehicle_drift
    from .history import History

    out = out or sys.stdout
    with History(args.db, read_only=True) as history:
        vehicles = history.status()
        drifts = vehicle_drift(history, _drift_settings(args))
    flights = sum(v.flights for v in vehicles)
    judged = sum(v.judged for v in vehicles)
    n_flags = sum(len(d.flags) for d in drifts)
    out.write(f"{_shown(args.db)}: {_n(len(vehicles), 'vehicle')}, {_n(flights, 'flight')} ({judged} judged, "
              f"{flights - judged} not judged); {_n(n_flags, 'motor')} to inspect\n")
    for v, d in flagged_first(vehicles, drifts):
        when = f"{v.latest_time:%Y-%m-%d %H:%M:%S} UTC, " if v.latest_time is not None else ""
        why = f" ({v.latest_reason})" if v.latest_reason else ""
        out.write(f"\n{v.vehicle_id} (by {v.vehicle_from}): {_n(v.flights, 'flight')}, {v.judged} judged, "
                  f"{v.not_judged} not judged; latest {v.latest_verdict.upper()}{why}, {when}"
                  f"{_shown(v.latest_path)}\n")
        if d is not None:
            out.write(f"  baseline: {d.baseline_note}\n")
            for f in d.flags:
                out.write(f"  INSPECT {f.evidence}\n")
        if not v.motors:
            out.write("  no motor judged in any flight\n")
        for m in v.motors:
            ci = f"[{_loe(m.ci[0])}, {_loe(m.ci[1])}]"
            seen = "" if m.latest else f"   (flight {m.flight_no} of {v.flights}: not judged since)"
            pts = [p for p in (d.series.get(m.motor, ()) if d is not None else ()) if p.drift_loe is not None]
            drifted = f"  drift {pts[-1].drift_loe:.3f} (flight {pts[-1].flight_no})" if pts else ""
            out.write(f"  motor {m.motor:<2d}  loe_flight {_loe(m.loe_flight)} {ci}  {m.verdict}"
                      f"{drifted}{seen}\n")
    return 0


def cmd_fleet_report(args, out=None) -> int:
    from datetime import UTC, datetime

    from .batch import _shown
    from .history import History
    from .report import write_report

    out = out or sys.stdout
    with History(args.db, read_only=True) as history:
        result = write_report(history, args.out, source=_shown(args.db),
                              generated=datetime.now(UTC).replace(tzinfo=None),
                              settings=_drift_settings(args))
    out.write(f"fleet report: {_n(result.vehicles, 'vehicle')}, {_n(result.flagged_motors, 'flagged motor')} "
              f"-> {_shown(result.index)}\n")
    return 0
