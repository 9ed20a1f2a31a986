"""Alerts from replayed simulator tlogs, over missions, seeds and faulted motors (held-out runs).

    python -m bench.replay_alerts            # 2 missions × 5 seeds × 3 cases: bench/results/replay_alerts.*
    python -m bench.replay_alerts --quick    # 1 mission × 2 seeds

Each run: ``python -m sitl_stub --fast --tlog`` (MAVLink at the default 50/25/25 Hz), then the same
path as ``mavhealth replay``. Per run: the delay from the fault to the first warning on the faulted
motor, any warning on another motor (a false alarm), whether a critical was raised (the true LOE is
0.4 < 0.5, so it should not be), and the final LOE of the faulted motor.
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

from threadpoolctl import threadpool_limits

from bench._common import add_out, parser, start
from mavhealth.ingest.sources import TlogSource
from mavhealth.pipeline import HealthMonitor
from mavhealth.runner import run
from sitl_stub.__main__ import main as sim_main

FAULT_T = {"box": 40.0, "takeoff-hover-land": 30.0}
DURATION = {"box": 90.0, "takeoff-hover-land": 45.0}


def one(mission: str, seed: int, motor: int | None, tmp: Path) -> dict:
    tlog = tmp / f"{mission}-{seed}-{motor}.tlog"
    t_f = FAULT_T[mission]
    args = ["--fast", "--tlog", str(tlog), "--mission", mission, "--duration", str(DURATION[mission]),
            "--seed", str(seed), "-q"]
    if motor:
        args += ["--fault", f"{motor}:step:0.4@{t_f:g}"]
    sim_main(args)
    summary = run(TlogSource(tlog), HealthMonitor(), lambda mon: [], str(tlog))
    warn = [a for a in summary["alerts"] if a["level"] in ("warning", "critical")]
    on_motor = [a for a in warn if a["motor"] == motor]
    others = [a for a in warn if a["motor"] != motor]
    m = summary["motors"][motor - 1] if motor else None
    return {"mission": mission, "seed": seed, "faulted_motor": motor,
            "warning_delay_s": round(on_motor[0]["t_s"] - t_f, 2) if on_motor else None,
            "false_warnings": len(others), "critical": any(a["level"] == "critical" for a in warn),
            "loe_final": m["loe_last_judged"] if m else None}


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__)
    add_out(ap)
    args = ap.parse_args(argv)
    threadpool_limits(1)
    missions = ["takeoff-hover-land"] if args.quick else ["takeoff-hover-land", "box"]
    seeds = range(2) if args.quick else range(5)
    rows = []
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for mission in missions:
            for seed in seeds:
                for motor in (1, 3, None):
                    r = one(mission, seed, motor, Path(tmp))
                    rows.append(r)
                    print(r, flush=True)
    elapsed = time.perf_counter() - t0
    stem = "replay_alerts_quick" if args.quick else "replay_alerts"
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"{stem}.json").write_text(json.dumps(rows, indent=1) + "\n")
    faulted = [r for r in rows if r["faulted_motor"]]
    delays = [r["warning_delay_s"] for r in faulted if r["warning_delay_s"] is not None]
    lines = [f"# Alerts from replayed simulator tlogs ({'quick' if args.quick else 'full'})", "",
             f"Produced by `python -m bench.replay_alerts{' --quick' if args.quick else ''}` in "
             f"{elapsed:.0f} s: {len(rows)} runs, faults 0.4 steps (at {FAULT_T['takeoff-hover-land']:g} s "
             f"of the 45 s takeoff-hover-land, at {FAULT_T['box']:g} s of the 90 s box), seeds "
             f"{seeds.start}…{seeds.stop - 1}.", "",
             f"- faulted runs warned on the right motor: {len(delays)} of {len(faulted)}; delay "
             f"max {max(delays) if delays else float('nan'):.2f} s, median "
             f"{sorted(delays)[len(delays) // 2] if delays else float('nan'):.2f} s",
             f"- warnings on a healthy motor, all runs: {sum(r['false_warnings'] for r in rows)}",
             f"- criticals (none is true): {sum(r['critical'] for r in rows)}",
             f"- faulted motor's final LOE: {min(r['loe_final'] for r in faulted):.3f} … "
             f"{max(r['loe_final'] for r in faulted):.3f} (true 0.4)", "",
             "| mission | seed | faulted motor | warning delay (s) | false warnings | critical | final LOE |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['mission']} | {r['seed']} | {r['faulted_motor'] or 'none'} | "
                     f"{r['warning_delay_s'] if r['warning_delay_s'] is not None else '—'} | "
                     f"{r['false_warnings']} | {'yes' if r['critical'] else 'no'} | "
                     f"{r['loe_final'] if r['loe_final'] is not None else '—'} |")
    (args.out / f"{stem}.md").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    start(main)
