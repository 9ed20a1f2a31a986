"""Median time of one filter step, every filter side by side with filterpy's UKF, on the same data.

    python -m bench.speed            # writes bench/results/speed.json and speed.md
    python -m bench.speed --quick    # fewer steps

The data: a 20 s ``sitl_stub`` hover with a step fault on motor 1 at 10 s (100 Hz), observed through the
twelve MAVLink outputs and, for the ``outputs = 6`` rows, through the paper's six. ``filterpy-aukf`` is
filterpy's ``UnscentedKalmanFilter`` with ``MerweScaledSigmaPoints`` set up as the same augmented filter
(16 states, α = 1, β = 2, κ = 3 − n, same f, h, Q, R, x0, P0), stepping through the same samples. Each
filter's estimate at the end is printed, so a row that was fast because it did something else shows.
"""

from __future__ import annotations

import json
import os
import platform
import time
from dataclasses import replace

import numpy as np
from threadpoolctl import threadpool_limits

from bench._common import add_out, parser, start
from bench.harness import run_filter
from bench.stub_truth import run_stub_truth
from mavhealth.filters import FILTERS, FilterConfig
from mavhealth.model import MAVLINK12, PAPER6, ModelParams, f_d
from mavhealth.vehicle import load_profile


def filterpy_aukf(model: ModelParams, meas, cfg: FilterConfig, t_s, u, y):
    from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

    n_m = model.n_motors
    n = 12 + n_m
    points = MerweScaledSigmaPoints(n, alpha=cfg.alpha, beta=cfg.beta, kappa=3.0 - n)

    def fx(z, dt, u_k):
        out = z.copy()
        out[:12] = f_d(z[:12], u_k, z[12:], dt, model, wrap_yaw=False)
        return out

    def hx(z):
        return meas.h(z[:12])

    ukf = UnscentedKalmanFilter(n, meas.dim, 0.01, hx, fx, points)
    ukf.x = np.concatenate([meas.state_from(y[0]), np.zeros(n_m)])
    ukf.P = np.diag(np.concatenate([cfg.p0_x, np.full(n_m, cfg.p0_loe)]))
    ukf.Q = np.diag(np.concatenate([cfg.q_x, np.full(n_m, cfg.q_loe)]))
    ukf.R = np.diag(cfg.r)
    times = []
    for k in range(1, len(t_s)):
        t0 = time.perf_counter()
        ukf.predict(dt=t_s[k] - t_s[k - 1], u_k=u[k - 1])
        ukf.update(y[k])
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e6), ukf.x[12:]


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__)
    add_out(ap)
    args = ap.parse_args(argv)
    # the filters multiply 4×4 to 33×16 matrices: BLAS threads only spin against each other
    threadpool_limits(1)
    duration = 8.0 if args.quick else 20.0
    t_fault = duration / 2
    profile = load_profile("sitl-quad")
    model = ModelParams.from_profile(profile)
    run = run_stub_truth([f"1:step:0.4@{t_fault:g}"], duration, seed=0)
    u = run.commands(profile, 0.01)
    base = FilterConfig(r=run.r_diag(), q_loe=1e-7)
    rows = []
    for meas in (MAVLINK12, PAPER6):
        y = run.y[:, :meas.dim]
        cfg = replace(base, r=base.r[:meas.dim])
        for name in FILTERS:
            fr = run_filter(name, model, meas, cfg, run.t_s, u, y)
            rows.append({"filter": name, "outputs": meas.dim, "us_per_step": round(fr.us_per_step, 1)})
            print(f"{name:14s} outputs={meas.dim:2d} {fr.us_per_step:8.1f} µs  "
                  f"final LOE {fr.loe[-1].round(3)}", flush=True)
        us, loe = filterpy_aukf(model, meas, cfg, run.t_s, u, y)
        rows.append({"filter": "filterpy-aukf", "outputs": meas.dim, "us_per_step": round(us, 1)})
        print(f"{'filterpy-aukf':14s} outputs={meas.dim:2d} {us:8.1f} µs  final LOE {loe.round(3)}",
              flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    stem = "speed_quick" if args.quick else "speed"
    (args.out / f"{stem}.json").write_text(json.dumps(rows, indent=1) + "\n")
    import filterpy

    lines = [f"# Filter step time ({'quick' if args.quick else 'full'})", "",
             f"Produced by `python -m bench.speed{' --quick' if args.quick else ''}` on "
             f"{platform.machine()} ({os.cpu_count()} cores), "
             f"Python {platform.python_version()}, numpy {np.__version__}, filterpy {filterpy.__version__}; "
             f"{len(run.t_s) - 1} steps of a sitl_stub hover with a step fault; median µs per step.", "",
             "| filter | outputs | µs/step |", "|---|---|---|"]
    lines += [f"| {r['filter']} | {r['outputs']} | {r['us_per_step']:.1f} |" for r in rows]
    (args.out / f"{stem}.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out / stem}.json/.md")
    return 0


if __name__ == "__main__":
    start(main)
