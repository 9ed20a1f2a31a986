"""Held-out validation: the estimator on sitl_stub flights it was never tuned on.

    python -m bench.robustness           # 5 seeds per case, ~3 minutes: bench/results/robustness.{json,md}
    python -m bench.robustness --quick   # 2 seeds, fewer cases, ~30 s

The robust filter's settings were chosen on seeds 101–103 of motor-1 steps and ramps
(``python -m bench.paper_scenarios`` runs seed 0); here every case uses seeds 0, 1, … and varies what those
runs did not: the faulted motor, the fault size and shape, sensor noise, wind, and a true vehicle that
differs from the profile the filter believes (motor lag, mass). Q^γ is the mismatched 1e-7 throughout.

Per case and filter, over the seeds: the worst detection delay, whether the largest LOE 2 s after the
fault is on the faulted motor in every seed (``named_ok``), the worst cross-talk and pre-fault false
alarm, and the mean steady-state error over the last 5 s.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np
from threadpoolctl import threadpool_limits

from bench._common import add_out, parser, start, write_results
from bench.harness import fmt, metrics, run_filter
from bench.stub_truth import run_stub_truth
from mavhealth.filters import FilterConfig
from mavhealth.model import MAVLINK12, ModelParams
from mavhealth.vehicle import load_profile
from sitl_stub import SensorNoise, VehicleParams, WindModel

T_FAULT = 20.0
DURATION = 35.0


@dataclass(frozen=True)
class Case:
    name: str
    faults: tuple[str, ...]
    noise_scale: float = 1.0
    wind: WindModel | None = None
    params: VehicleParams | None = None
    quick: bool = False


CASES = [
    Case("no fault", (), quick=True),
    Case("m1 step 0.4", ("1:step:0.4@20",)),
    Case("m2 step 0.4", ("2:step:0.4@20",), quick=True),
    Case("m3 step 0.25", ("3:step:0.25@20",), quick=True),
    Case("m4 step 0.15", ("4:step:0.15@20",)),
    Case("m2 ramp 0.03/s", ("2:ramp:0.03@20",), quick=True),
    Case("m3 step 0.4, noise x2", ("3:step:0.4@20",), noise_scale=2.0, quick=True),
    Case("m1 step 0.4, noise x0.5", ("1:step:0.4@20",), noise_scale=0.5),
    Case("m4 step 0.4, wind 3 m/s + gusts 1 m/s", ("4:step:0.4@20",),
         wind=WindModel(mean_ned_m_s=(3.0, 0.0, 0.0), gust_std_ned_m_s=(1.0, 1.0, 0.3))),
    Case("no fault, wind 3 m/s + gusts 1 m/s", (),
         wind=WindModel(mean_ned_m_s=(3.0, 0.0, 0.0), gust_std_ned_m_s=(1.0, 1.0, 0.3))),
    Case("m2 step 0.4, true motor lag 0.05 s", ("2:step:0.4@20",),
         params=VehicleParams(motor_time_constant_s=0.05)),
    Case("no fault, true mass +5 %", (), params=VehicleParams(mass_kg=1.47), quick=True),
    Case("m1 step 0.4, two motors: m3 ramp 0.02/s", ("1:step:0.4@20", "3:ramp:0.02@20")),
]
FILTERS = ("tsukf", "atsukf")


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__)
    ap.add_argument("--seeds", type=int, default=None, help="seeds per case (default 5, quick 2)")
    add_out(ap)
    args = ap.parse_args(argv)
    threadpool_limits(1)
    n_seeds = args.seeds or (2 if args.quick else 5)
    cases = [c for c in CASES if c.quick or not args.quick]
    profile = load_profile("sitl-quad")
    model = ModelParams.from_profile(profile)
    rows = []
    t0 = time.perf_counter()
    for case in cases:
        per_filter: dict[str, list[dict]] = {f: [] for f in FILTERS}
        for seed in range(n_seeds):
            run = run_stub_truth(list(case.faults), DURATION, seed=seed, wind=case.wind,
                                 noise=SensorNoise(scale=case.noise_scale), params=case.params)
            u = run.commands(profile, 0.01)
            cfg = FilterConfig(r=run.r_diag(), q_loe=1e-7)
            for name in FILTERS:
                fr = run_filter(name, model, MAVLINK12, replace(cfg), run.t_s, u, run.y)
                m = metrics(run.t_s, fr.loe, run.loe, T_FAULT)
                faulted = np.flatnonzero(run.loe.max(axis=0) > 0)
                i2 = np.searchsorted(run.t_s, T_FAULT + 2.0)
                m["named_ok"] = bool(len(faulted) == 0 or np.argmax(fr.loe[i2]) in faulted)
                m["mean_final"] = float(np.mean(fr.loe[-1]))
                m["max_any"] = float(np.max(np.abs(fr.loe[run.t_s >= 5.0])))
                per_filter[name].append(m)
        for name, ms in per_filter.items():
            row = {"case": case.name, "filter": name, "seeds": n_seeds,
                   "detect_delay_s_max": _max(m["detect_delay_s"] for m in ms),
                   "t90_s_max": _max(m["t90_s"] for m in ms),
                   "named_ok": all(m["named_ok"] for m in ms),
                   "crosstalk_max": _max(m["crosstalk"] for m in ms),
                   "false_alarm_max": _max(m["false_alarm"] for m in ms),
                   "max_abs_loe_no_fault": _max(m["max_any"] for m in ms) if not case.faults else None,
                   "ss_err_mean": float(np.mean([m["ss_err"] for m in ms])),
                   "mean_final_loe": float(np.mean([m["mean_final"] for m in ms]))}
            rows.append(row)
            print(f"{case.name:42s} {name:7s} det={fmt(row['detect_delay_s_max'], 2)} "
                  f"named={row['named_ok']} CT={fmt(row['crosstalk_max'])} FA={fmt(row['false_alarm_max'])} "
                  f"ss={row['ss_err_mean']:.3f} meanLOE={row['mean_final_loe']:.3f}", flush=True)
    elapsed = time.perf_counter() - t0
    stem = "robustness_quick" if args.quick else "robustness"
    lines = [f"# Robustness on held-out simulator flights ({'quick' if args.quick else 'full'})", "",
             f"Produced by `python -m bench.robustness{' --quick' if args.quick else ''}` "
             f"in {elapsed:.0f} s; "
             f"{n_seeds} seeds per case (0…{n_seeds - 1}), fault at {T_FAULT:g} s of a {DURATION:g} s hover, "
             "Q^γ = 1e-7. Worst over seeds except ss_err (mean). — : not applicable.", "",
             "| case | filter | detect (s) | t90 (s) | right motor named | cross-talk | false alarm "
             "| max LOE, no fault | ss_err | mean final LOE |", "|" + "---|" * 10]
    for r in rows:
        lines.append(f"| {r['case']} | {r['filter']} | {fmt(_nan(r['detect_delay_s_max']), 2)} | "
                     f"{fmt(_nan(r['t90_s_max']), 2)} | {'yes' if r['named_ok'] else 'NO'} | "
                     f"{fmt(_nan(r['crosstalk_max']))} | {fmt(_nan(r['false_alarm_max']))} | "
                     f"{fmt(_nan(r['max_abs_loe_no_fault']))} | {r['ss_err_mean']:.3f} | "
                     f"{r['mean_final_loe']:.3f} |")
    write_results(args.out, stem, rows, lines)
    print(f"wrote {args.out / stem}.json/.md in {elapsed:.0f} s")
    return 0


def _max(values) -> float | None:
    vals = list(values)
    if any(v is None or (isinstance(v, float) and math.isnan(v)) for v in vals):
        return None  # NaN in any seed (never detected, or not applicable) poisons the worst case
    return float(max(vals)) if vals else None


def _nan(v):
    return math.nan if v is None else v


if __name__ == "__main__":
    start(main)
