"""Replay throughput: a 10-minute simulator tlog through the whole pipeline, against pymavlink
decoding the same file alone, in the same run.

    python -m bench.replay_speed            # 10-minute box flight: bench/results/replay_speed.{json,md}
    python -m bench.replay_speed --quick    # 2 minutes

Rows: ``pymavlink decode`` (mavutil reading every message, nothing else), ``replay, no output``
(decode + align + gate + filter + health), ``replay`` (the same plus the MCAP and summary, as
``mavhealth replay`` runs). Throughput in estimator steps per second and in vehicle seconds per wall
second; ``ratio`` is the wall time relative to decoding alone.
"""

from __future__ import annotations

import json
import os
import platform
import tempfile
import time
from pathlib import Path

from threadpoolctl import threadpool_limits

os.environ.setdefault("MAVLINK20", "1")

from bench._common import add_out, parser, start  # noqa: E402
from mavhealth.events import Estimate  # noqa: E402
from mavhealth.ingest.sources import TlogSource, mavutil  # noqa: E402
from mavhealth.pipeline import HealthMonitor  # noqa: E402
from mavhealth.runner import run  # noqa: E402
from mavhealth.sinks.mcap import McapSink  # noqa: E402
from mavhealth.sinks.summary import SummarySink  # noqa: E402
from sitl_stub.__main__ import main as sim_main  # noqa: E402


def decode_only(path: Path) -> tuple[float, int]:
    t0 = time.perf_counter()
    conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    n = 0
    while conn.recv_msg() is not None:
        n += 1
    conn.close()
    return time.perf_counter() - t0, n


def replay(path: Path, out_dir: Path | None) -> tuple[float, int, float]:
    src = TlogSource(path)
    monitor = HealthMonitor()
    steps = 0
    t_end = 0.0

    def count(ev, mon):
        nonlocal steps, t_end
        if isinstance(ev, Estimate):
            steps += 1
            t_end = ev.t_s

    def sinks(mon):
        if out_dir is None:
            return []
        n = mon.profile.n_motors
        return [McapSink(out_dir / "r.mcap", n), SummarySink(out_dir / "r.json", str(path), mon.profile.name,
                                                             mon.filter_name, n)]

    t0 = time.perf_counter()
    run(src, monitor, sinks, str(path), on_event=count)
    return time.perf_counter() - t0, steps, t_end


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__)
    add_out(ap)
    args = ap.parse_args(argv)
    threadpool_limits(1)
    minutes = 2 if args.quick else 10
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        tlog = tmp / "flight.tlog"
        t0 = time.perf_counter()
        sim_main(["--fast", "--tlog", str(tlog), "--mission", "box", "--duration", str(60 * minutes),
                  "--fault", f"1:step:0.3@{30 * minutes}", "-q"])
        gen_s = time.perf_counter() - t0
        size = tlog.stat().st_size
        dec_s, n_msgs = decode_only(tlog)
        bare_s, steps, t_end = replay(tlog, None)
        full_s, steps_full, _ = replay(tlog, tmp)
    rows = [
        {"what": "pymavlink decode", "wall_s": round(dec_s, 2), "messages": n_msgs, "steps": None,
         "steps_per_s": None, "vehicle_s_per_wall_s": round(t_end / dec_s, 1), "ratio": 1.0},
        {"what": "replay, no output", "wall_s": round(bare_s, 2), "messages": n_msgs, "steps": steps,
         "steps_per_s": round(steps / bare_s), "vehicle_s_per_wall_s": round(t_end / bare_s, 1),
         "ratio": round(bare_s / dec_s, 2)},
        {"what": "replay", "wall_s": round(full_s, 2), "messages": n_msgs, "steps": steps_full,
         "steps_per_s": round(steps_full / full_s), "vehicle_s_per_wall_s": round(t_end / full_s, 1),
         "ratio": round(full_s / dec_s, 2)},
    ]
    for r in rows:
        print(r)
    stem = "replay_speed_quick" if args.quick else "replay_speed"
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"{stem}.json").write_text(json.dumps(rows, indent=1) + "\n")
    lines = [f"# Replay throughput ({minutes}-minute simulator box flight)", "",
             f"Produced by `python -m bench.replay_speed{' --quick' if args.quick else ''}` on "
             f"{platform.machine()} ({os.cpu_count()} cores), Python {platform.python_version()}: a "
             f"{size / 1e6:.1f} MB tlog of {n_msgs} messages (generated in {gen_s:.1f} s), "
             f"{t_end:.0f} s of vehicle time.", "",
             "| what | wall (s) | steps | steps/s | vehicle s per wall s | ratio to decoding |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['what']} | {r['wall_s']} | {r['steps'] or '—'} | {r['steps_per_s'] or '—'} | "
                     f"{r['vehicle_s_per_wall_s']} | {r['ratio']} |")
    (args.out / f"{stem}.md").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    start(main)
