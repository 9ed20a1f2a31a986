"""Checkpoint cost: what writing the summary so far costs the packet thread, over a long flight.

    python -m bench.checkpoint_cost            # a 60-minute box flight: bench/results/checkpoint_cost.*
    python -m bench.checkpoint_cost --quick    # a 10-minute one

The session hands the summary so far to the summary sink every 2 s of wall time and every 1,000
estimates (:mod:`mavhealth.runner`); on a live link that happens on the thread that reads the packets,
so whatever it costs is latency for the packets behind it. The flight is replayed in this process twice,
with a timer around ``Session.checkpoint`` (the time the calling thread spends in it):

- ``bounded, background``: as a live run does it now — the flight medians over at most
  ``CHECKPOINT_SAMPLES`` samples per motor, the file written by the sink's own thread;
- ``all samples, on the thread``: every sample in the medians and the file written (fsync'd) by the
  calling thread, as every checkpoint was before.

Rows: the checkpoints in each sixth of the flight (by vehicle time), their median and largest cost.
"""

from __future__ import annotations

import os
import platform
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

from bench._common import add_out, parser, start, write_results  # noqa: E402


def replay(tlog: Path, out: Path, bounded: bool) -> list[tuple[float, float]]:
    """(vehicle s, ms on the calling thread) of every checkpoint of one in-process replay."""
    import mavhealth.runner as runner
    from mavhealth.ingest.sources import open_log
    from mavhealth.monitor import HealthMonitor
    from mavhealth.sinks import run_sinks

    costs: list[tuple[float, float]] = []
    checkpoint, limit = runner.Session.checkpoint, runner.CHECKPOINT_SAMPLES

    def timed(session):
        t0 = time.perf_counter()
        try:
            return checkpoint(session)
        finally:
            costs.append((session.monitor.t_s or 0.0, (time.perf_counter() - t0) * 1e3))

    runner.Session.checkpoint = timed
    runner.CHECKPOINT_SAMPLES = limit if bounded else None
    try:
        sinks = run_sinks(out / f"{tlog.stem}.mcap", out / f"{tlog.stem}.json", str(tlog),
                          background_checkpoints=bounded)
        runner.run(open_log(tlog), HealthMonitor(), sinks, str(tlog))
    finally:
        runner.Session.checkpoint, runner.CHECKPOINT_SAMPLES = checkpoint, limit
    return costs


def sixths(costs: list[tuple[float, float]], minutes: int) -> list[dict]:
    import numpy as np

    rows = []
    span = 60.0 * minutes / 6
    for k in range(6):
        ms = [c for t, c in costs if k * span <= t < (k + 1) * span or (k == 5 and t >= 6 * span)]
        rows.append({"from_min": round(k * span / 60, 1), "to_min": round((k + 1) * span / 60, 1),
                     "checkpoints": len(ms), "median_ms": round(float(np.median(ms)), 2) if ms else None,
                     "max_ms": round(max(ms), 2) if ms else None})
    return rows


def main(argv: list[str] | None = None) -> int:
    from threadpoolctl import threadpool_limits

    from mavhealth.runner import CHECKPOINT_SAMPLES
    from sitl_stub.__main__ import main as sim_main

    threadpool_limits(1)
    import numpy.ma  # noqa: F401 - as the command line does before a run (numpy's first median imports it)

    ap = parser(__doc__)
    add_out(ap)
    args = ap.parse_args(argv)
    minutes = 10 if args.quick else 60
    result = {"minutes": minutes, "checkpoint_samples": CHECKPOINT_SAMPLES, "machine": platform.machine(),
              "cores": os.cpu_count(), "python": platform.python_version(), "modes": {}}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        tlog = tmp / f"box{minutes}.tlog"
        sim_main(["--fast", "--tlog", str(tlog), "--mission", "box", "--duration", str(60 * minutes),
                  "--fault", f"1:step:0.3@{30 * minutes}", "-q"])
        for name, bounded in (("bounded, background", True), ("all samples, on the thread", False)):
            costs = replay(tlog, tmp, bounded)
            result["modes"][name] = sixths(costs, minutes)
            print(name, result["modes"][name], flush=True)
    stem = "checkpoint_cost_quick" if args.quick else "checkpoint_cost"
    lines = [f"# Checkpoint cost on the packet thread ({minutes}-minute simulator box flight)", "",
             f"Produced by `python -m bench.checkpoint_cost{' --quick' if args.quick else ''}` on "
             f"{platform.machine()} ({os.cpu_count()} cores), Python {platform.python_version()}: ms the "
             "thread that reads the input spends in each checkpoint of the summary, by sixth of the "
             f"flight. Bounded: medians over at most {CHECKPOINT_SAMPLES} samples per motor, the file "
             "written by the summary sink's thread (a live run now); all samples: every sample, written on "
             "the "
             "thread (before).", "",
             "| mode | flight min | checkpoints | median ms | max ms |", "|---|---|---|---|---|"]
    for name, rows in result["modes"].items():
        for r in rows:
            lines.append(f"| {name} | {r['from_min']}–{r['to_min']} | {r['checkpoints']} | "
                         f"{r['median_ms']} | {r['max_ms']} |")
    write_results(args.out, stem, result, lines)
    return 0


if __name__ == "__main__":
    start(main)
