"""Median time of one filter step, every filter compiled and numpy, beside filterpy's UKF, on the same data.

    python -m bench.speed            # writes bench/results/speed.json and speed.md
    python -m bench.speed --quick    # fewer steps

Every filter runs twice: with its compiled core (``mavhealth/filters/_core.c``) and with the numpy
reference (``MAVHEALTH_CORE=numpy``), and the two final estimates are printed side by side. The bench
also measures the import time of ``mavhealth.filters`` (``python -X importtime``, median of 7 fresh
interpreters): its total and the extension module's own share.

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
import re
import subprocess
import sys
import time
from dataclasses import replace

import numpy as np
from threadpoolctl import threadpool_limits

from bench._common import add_out, parser, start
from bench.harness import run_filter
from bench.stub_truth import run_stub_truth
from mavhealth.filters import FILTERS, FilterConfig, compiled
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


def import_times_ms(runs: int = 7) -> dict[str, float]:
    """Median cumulative import time (ms) of mavhealth.filters, of its extension, and of numpy alone
    (which it needs anyway), from ``-X importtime`` of fresh interpreters."""
    totals: dict[str, list[float]] = {"mavhealth.filters": [], "mavhealth.filters._core": [], "numpy": []}
    for _ in range(runs):
        err = subprocess.run([sys.executable, "-X", "importtime", "-c", "import mavhealth.filters"],
                             capture_output=True, text=True, check=True).stderr
        for line in err.splitlines():
            m = re.match(r"import time:\s*(\d+) \|\s*(\d+) \|(\s*)(\S+)", line)
            if m and m.group(4) in totals:
                totals[m.group(4)].append(int(m.group(2)) / 1000.0)
    return {k: round(float(np.median(v)), 2) if v else float("nan") for k, v in totals.items()}


COMPILED_RUNS = 5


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
    if not compiled.available():
        raise SystemExit("bench.speed: mavhealth.filters._core is not built (pip install -e .)")
    load = os.getloadavg()[0]
    imports = import_times_ms()
    ext_ms = imports["mavhealth.filters._core"]
    print(f"import mavhealth.filters: {imports['mavhealth.filters']:.1f} ms "
          f"(of which the extension {ext_ms:.2f} ms, numpy {imports['numpy']:.1f} ms)")
    rows = []
    # the compiled steps first, in COMPILED_RUNS rounds over every filter and both measurements (a
    # run is 20-60 ms): each filter's best of its runs, which are spread over the whole bench — this
    # shared VM has phases of seconds at half speed, which slowed all of one filter's back-to-back runs
    os.environ[compiled.ENV] = "compiled"  # run_filter builds the filter with make_filter's default
    cases = [(meas, name) for meas in (MAVLINK12, PAPER6) for name in FILTERS]
    runs: dict = {(meas.name, name): [] for meas, name in cases}
    for _ in range(COMPILED_RUNS):
        for meas, name in cases:
            cfg = replace(base, r=base.r[:meas.dim])
            y = run.y[:, :meas.dim]
            runs[(meas.name, name)].append(run_filter(name, model, meas, cfg, run.t_s, u, y))
    for meas in (MAVLINK12, PAPER6):
        y = run.y[:, :meas.dim]
        cfg = replace(base, r=base.r[:meas.dim])
        for name in FILTERS:
            finals = {}
            for core in ("compiled", "numpy"):
                os.environ[compiled.ENV] = core
                these = runs[(meas.name, name)] if core == "compiled" else \
                    [run_filter(name, model, meas, cfg, run.t_s, u, y)]
                fr = min(these, key=lambda r: r.us_per_step)
                finals[core] = fr.loe[-1]
                rows.append({"filter": name, "core": core, "outputs": meas.dim,
                             "us_per_step": round(fr.us_per_step, 1),
                             "runs_us_per_step": [round(r.us_per_step, 1) for r in these]})
                print(f"{name:14s} {core:8s} outputs={meas.dim:2d} {fr.us_per_step:8.1f} µs  "
                      f"final LOE {fr.loe[-1].round(3)}", flush=True)
            diff = np.abs(finals["compiled"] - finals["numpy"]).max()
            print(f"{'':14s} compiled − numpy final LOE: {diff:.1e}")
        os.environ.pop(compiled.ENV, None)
        us, loe = filterpy_aukf(model, meas, cfg, run.t_s, u, y)
        rows.append({"filter": "filterpy-aukf", "core": "filterpy", "outputs": meas.dim,
                     "us_per_step": round(us, 1)})
        print(f"{'filterpy-aukf':14s} {'filterpy':8s} outputs={meas.dim:2d} {us:8.1f} µs  "
              f"final LOE {loe.round(3)}", flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    stem = "speed_quick" if args.quick else "speed"
    steps = len(run.t_s) - 1
    from mavhealth import _native

    native = {"mode": _native.mode, "reason": _native.reason}  # the filters' Python side: compiled by mypyc?
    (args.out / f"{stem}.json").write_text(json.dumps(
        {"steps": steps, "import_ms": imports, "rows": rows, "compiled_modules": native}, indent=1) + "\n")
    import filterpy

    by = {(r["filter"], r["core"], r["outputs"]): r["us_per_step"] for r in rows}
    lines = [f"# Filter step time ({'quick' if args.quick else 'full'})", "",
             f"Produced by `python -m bench.speed{' --quick' if args.quick else ''}` on "
             f"{platform.machine()} ({os.cpu_count()} cores), "
             f"Python {platform.python_version()}, numpy {np.__version__}, filterpy {filterpy.__version__}; "
             f"{steps} steps of a sitl_stub hover with a step fault; median µs per step (compiled: the "
             f"best of {COMPILED_RUNS} runs' medians, in rounds over all filters; each run's in the JSON). "
             "`compiled`: the filter's step in the C extension `mavhealth.filters._core`; `numpy`: the "
             "reference implementation (`MAVHEALTH_CORE=numpy`). The filters' Python side (mavhealth/"
             f"_native.py's modules, mypyc): {native['mode']} ({native['reason']}). Load average when it "
             f"started: {load:.1f} (a shared machine: other processes slow both columns alike).", "",
             "| filter | outputs | compiled µs/step | numpy µs/step | numpy / compiled |",
             "|---|---|---|---|---|"]
    for meas in (MAVLINK12, PAPER6):
        for name in FILTERS:
            c, n = by[(name, "compiled", meas.dim)], by[(name, "numpy", meas.dim)]
            lines.append(f"| {name} | {meas.dim} | {c:.1f} | {n:.1f} | {n / c:.1f}× |")
        fp = by[("filterpy-aukf", "filterpy", meas.dim)]
        lines.append(f"| filterpy-aukf | {meas.dim} | — | {fp:.1f} | |")
    lines += ["", "Import of `mavhealth.filters` (`python -X importtime`, cumulative, median of 7 fresh "
              f"interpreters): {imports['mavhealth.filters']:.1f} ms, of which numpy "
              f"{imports['numpy']:.1f} ms and the extension module {ext_ms:.2f} ms; "
              "no scipy module is imported (scipy.linalg loads only when a filter steps in numpy; the "
              "robust filter's divergence uses mavhealth.filters.nnls)."]
    (args.out / f"{stem}.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out / stem}.json/.md")
    return 0


if __name__ == "__main__":
    start(main)
