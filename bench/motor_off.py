"""A motor switched off in flight, on held-out simulator flights: named, how fast, and nothing else.

    python -m bench.motor_off            # bench/results/motor_off.{json,md}, ~1 minute
    python -m bench.motor_off --quick    # quad motors 1 and 4, one seed

Each flight: ``python -m sitl_stub --fast --tlog`` flying the box (MAVLink at 50/25/25 Hz), motor N
off (LOE 1) at 40 s, then the ``mavhealth replay`` path. The quad uses the simulator's own profile
(fast basis); the hexa has no built-in profile, so it is built from its parameters and identified from
its first settled seconds (fast basis once identified; steady before, or if it cannot be). Per
flight: the delay from the loss to the first alert naming the dead motor, its level, and every alert
naming another motor (after the loss a quad tumbles and its opposite motor is driven to its floor).
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from bench._common import add_out, parser, start
from mavhealth.ingest.sources import TlogSource
from mavhealth.pipeline import HealthMonitor
from mavhealth.runner import run
from sitl_stub.__main__ import main as sim_main

FAULT_T = 40.0


def one(frame: str, motor: int, seed: int, tmp: Path) -> dict:
    tlog = tmp / f"{frame}-{motor}-{seed}.tlog"
    assert sim_main(["--fast", "--tlog", str(tlog), "--mission", "box", "--duration", "55", "--seed",
                     str(seed), "--frame", frame, "--fault", f"{motor}:off@{FAULT_T:g}", "-q"]) == 0
    mon = HealthMonitor()
    s = run(TlogSource(tlog), mon, lambda m: [], str(tlog))
    named = [a for a in s["alerts"] if a["level"] != "ok"]
    mine = [a for a in named if a["motor"] == motor]
    others = [a for a in named if a["motor"] != motor]
    return {"frame": frame, "motor": motor, "seed": seed, "basis": mon.basis,
            "delay_s": round(mine[0]["t_s"] - FAULT_T, 2) if mine else None,
            "level": mine[0]["level"] if mine else None, "first_named": named[0]["motor"] if named else None,
            "other_motor_alerts": len(others), "before_loss": sum(a["t_s"] < FAULT_T for a in named)}


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__)
    add_out(ap)
    args = ap.parse_args(argv)
    threadpool_limits(1)
    cases = ([("quad", m, s) for m in (1, 4) for s in (0,)] if args.quick else
             [("quad", m, s) for m in (1, 2, 3, 4) for s in (0, 1, 2)]
             + [("hexa", m, s) for m in (1, 4) for s in (0, 1)])
    rows = []
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for frame, motor, seed in cases:
            rows.append(one(frame, motor, seed, Path(tmp)))
            print(rows[-1], flush=True)
    elapsed = time.perf_counter() - t0
    stem = "motor_off_quick" if args.quick else "motor_off"
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"{stem}.json").write_text(json.dumps(rows, indent=1) + "\n")
    lines = [f"# A motor switched off in flight ({'quick' if args.quick else 'full'})", "",
             f"Produced by `python -m bench.motor_off{' --quick' if args.quick else ''}` in {elapsed:.0f} s: "
             f"{len(rows)} box flights, motor off at {FAULT_T:g} s.", "",
             "| frame | basis | runs | dead motor named first | delay median / max (s) | level | "
             "alerts on another motor | alerts before the loss |", "|---|---|---|---|---|---|---|---|"]
    for frame in dict.fromkeys(r["frame"] for r in rows):
        sel = [r for r in rows if r["frame"] == frame]
        d = [r["delay_s"] for r in sel if r["delay_s"] is not None]
        lines.append(f"| {frame} | {sel[0]['basis']} | {len(sel)} | "
                     f"{sum(r['first_named'] == r['motor'] for r in sel)}/{len(sel)} | "
                     + (f"{np.median(d):.2f} / {max(d):.2f} | " if d else "— | ")
                     + f"{', '.join(sorted({str(r['level']) for r in sel}))} | "
                     f"{sum(r['other_motor_alerts'] for r in sel)} | {sum(r['before_loss'] for r in sel)} |")
    lines += ["", "| frame | motor | seed | delay (s) | level | first named | alerts on another motor |",
              "|---|---|---|---|---|---|---|"]
    lines += [f"| {r['frame']} | {r['motor']} | {r['seed']} | {r['delay_s']} | {r['level']} | "
              f"{r['first_named']} | {r['other_motor_alerts']} |" for r in rows]
    (args.out / f"{stem}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines[:8]))
    return 0


if __name__ == "__main__":
    start(main)
