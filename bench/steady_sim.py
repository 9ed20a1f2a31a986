"""The steady-state health basis on held-out simulator flights logged like a real vehicle.

    python -m bench.steady_sim            # bench/results/steady_sim.{json,md}, ~2.5 minutes
    python -m bench.steady_sim --quick    # quad only, 2 seeds

Each flight: ``python -m sitl_stub --fast --tlog`` flying the 90 s box at 10 Hz ATTITUDE /
LOCAL_POSITION_NED / SERVO_OUTPUT_RAW (what an SD-card log has), replayed on the steady basis
(mavhealth.steady) with

- ``log`` profile: the simulator's announcement (SIM_STUB) is dropped, so the vehicle is built from its
  parameters the way a real log's is (mass, inertia and arm assumed, not the simulator's);
- ``known`` profile: the simulator's own profile (the quad only: the hexa has no built-in profile);

and a baseline: a fault-free box flight of the same frame with a seed no test flight uses (100). Test
flights: seeds 0…4, no fault, and 0.25 and 0.4 LOE steps at 40 s on different motors. Per flight: the
delay from the fault to the first warning on the faulted motor, warnings on other motors, any alert on
a fault-free flight, and the faulted motor's steady LOE at the end (true: the step). The same faulted
flights are also replayed without a baseline (uncalibrated: σ 0.15, a warning needs LOE ≥ 0.5).
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from bench._common import add_out, parser, start
from mavhealth.ingest.records import ParamValue
from mavhealth.ingest.sources import TlogSource
from mavhealth.pipeline import HealthMonitor, MonitorConfig
from mavhealth.runner import baseline_from_log, run
from sitl_stub.__main__ import main as sim_main

FAULT_T = 40.0
RATES = "att=10,pos=10,servo=10,sys=1,ext=1"
BASELINE_SEED = 100
N_MOTORS = {"quad": 4, "hexa": 6}


class WithoutAnnouncement:
    """A tlog source minus the simulator's SIM_STUB parameter: the monitor must build the vehicle from
    the log's parameters as it does for a real vehicle."""

    def __init__(self, src):
        self._src = src
        self.stats = src.stats

    def __iter__(self):
        for rec, msg in self._src:
            if isinstance(rec, ParamValue) and rec.name == "SIM_STUB":
                continue
            yield rec, msg


def fly(tmp: Path, frame: str, seed: int, fault: str | None) -> Path:
    tlog = tmp / f"{frame}-{seed}-{(fault or 'none').replace(':', '_').replace('@', '_')}.tlog"
    if not tlog.exists():
        args = ["--fast", "--tlog", str(tlog), "--mission", "box", "--duration", "90", "--seed", str(seed),
                "--frame", frame, "--rates", RATES, "-q"]
        if fault:
            args += ["--fault", fault]
        assert sim_main(args) == 0
    return tlog


def source(tlog: Path, profile: str):
    src = TlogSource(tlog)
    return WithoutAnnouncement(src) if profile == "log" else src


def replay(tlog: Path, profile: str, baseline) -> dict:
    mon = HealthMonitor(None, MonitorConfig(baseline=baseline, health_basis="steady"))
    summary = run(source(tlog, profile), mon, lambda m: [], str(tlog))
    return summary


def one(tlog: Path, profile: str, baseline, motor: int | None, size: float | None) -> dict:
    s = replay(tlog, profile, baseline)
    warn = [a for a in s["alerts"] if a["level"] in ("warning", "critical")]
    on_motor = [a for a in warn if a["motor"] == motor]
    others = [a for a in warn if a["motor"] != motor]
    early = [a for a in warn if a["t_s"] < FAULT_T]
    m = s["motors"][motor - 1] if motor else None
    return {"faulted_motor": motor, "step": size,
            "warning_delay_s": round(on_motor[0]["t_s"] - FAULT_T, 2) if on_motor else None,
            "other_motor_warnings": len(others), "warnings_before_fault": len(early),
            "critical": any(a["level"] == "critical" for a in warn),
            "loe_final": round(m["loe_last_judged"], 3) if m and m["loe_last_judged"] is not None else None}


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__)
    add_out(ap)
    args = ap.parse_args(argv)
    threadpool_limits(1)
    frames = ["quad"] if args.quick else ["quad", "hexa"]
    seeds = range(2) if args.quick else range(5)
    cases = [(None, None), (1, 0.25), (3, 0.25), (2, 0.4)]
    rows = []
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        for frame in frames:
            for profile in ("log", "known") if frame == "quad" else ("log",):  # only the quad has a profile
                base_log = fly(tmp, frame, BASELINE_SEED, None)
                base = baseline_from_log(source(base_log, profile), HealthMonitor(
                    None, MonitorConfig(health_basis="steady")), base_log.name)
                for seed in seeds:
                    for motor, size in cases:
                        fault = f"{motor}:step:{size}@{FAULT_T:g}" if motor else None
                        tlog = fly(tmp, frame, seed, fault)
                        for with_base in (True, False):
                            r = one(tlog, profile, base if with_base else None, motor, size)
                            r.update({"frame": frame, "profile": profile, "seed": seed,
                                      "baseline": with_base,
                                      "baseline_sigma_max": round(max(base.sigma), 3) if with_base else None})
                            rows.append(r)
                            print(r, flush=True)
    elapsed = time.perf_counter() - t0
    stem = "steady_sim_quick" if args.quick else "steady_sim"
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"{stem}.json").write_text(json.dumps(rows, indent=1) + "\n")
    kind = "quick" if args.quick else "full"
    lines = [f"# Steady-state basis on held-out simulator flights, 10 Hz ({kind})",
             "", f"Produced by `python -m bench.steady_sim{' --quick' if args.quick else ''}` in "
             f"{elapsed:.0f} s: "
             f"{len(rows)} replays; box flights of 90 s, LOE steps at {FAULT_T:g} s, seeds {seeds.start}…"
             f"{seeds.stop - 1}, baseline: a fault-free flight with seed {BASELINE_SEED}.", "",
             "| frame | profile | baseline | step | runs | warned on the faulted motor "
             "| delay median / max (s) "
             "| warnings on another motor | alerts on fault-free flights | warnings before the fault "
             "| final LOE of the faulted motor |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for frame in frames:
        for profile in ("log", "known"):
            for with_base in (True, False):
                for size in (None, 0.25, 0.4):
                    sel = [r for r in rows if r["frame"] == frame and r["profile"] == profile
                           and r["baseline"] == with_base and r["step"] == size]
                    if not sel:
                        continue
                    d = [r["warning_delay_s"] for r in sel if r["warning_delay_s"] is not None]
                    fin = [r["loe_final"] for r in sel if r["loe_final"] is not None]
                    lines.append(
                        f"| {frame} | {profile} | {'yes' if with_base else 'no'} | {size or 'none'} "
                        f"| {len(sel)} | "
                        + (f"{len(d)}/{len(sel)} | " if size else "— | ")
                        + (f"{np.median(d):.1f} / {max(d):.1f} | " if d else "— | ")
                        + f"{sum(r['other_motor_warnings'] for r in sel) if size else '—'} | "
                        + (f"{sum(r['other_motor_warnings'] for r in sel)} |" if not size else "— |")
                        + f" {sum(r['warnings_before_fault'] for r in sel)} | "
                        + (f"{min(fin):.3f} … {max(fin):.3f} |" if fin else "— |"))
    (args.out / f"{stem}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    start(main)
