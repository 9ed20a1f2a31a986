"""The paper's section 4, reproduced: scenarios, faults, Q^γ matched and mismatched, on two truths.

    python -m bench.paper_scenarios          # everything, ~2 minutes: bench/results/paper_scenarios.*
    python -m bench.paper_scenarios --quick  # a subset on the stub truth, ~10 s

Scenario 1: motor 1 degrades; scenario 2: all motors degrade together (eq. (53)): F1 = 0.02 (t − 30)
(a ramp, reaching 0.6 at 60 s), F2 = 0.4 (a step at 30 s). Q^γ matched 1e-2·I or mismatched 1e-7·I,
Table 2's other values (Q_x, P0, β0 = 0, γ0 = 0, t_s = 0.01 s, M = 150), 60 s runs.

Truths:
``paper``  the paper's own model (eq. (1)–(3)) integrated with Euler at t_s, as the authors did, hovering
           under a PID controller; six outputs [N, E, D, φ, θ, ψ]; Table 2's R = 1e-7 and measurement noise
           of that variance. (The paper says "variance 0.001", which with R = 1e-7 gives a normalised
           innovation of ~1e4: inconsistent; the full run adds a third truth, ``paper-noisy``, with it.)
``stub``   the independent sitl_stub physics (RK4 400 Hz rigid body, 30 ms motor lag, drag, integer PWM
           through ArduCopter's thrust curve, the 400 Hz controller) observed through the twelve outputs a
           MAVLink stream carries, with its sensor noise; R = that noise; the filter maps PWM to thrust with
           the ``sitl-quad`` profile.

Rows: ``aukf``, ``tsukf``, ``atsukf-paper``, ``atsukf``; ablations of ``atsukf`` (one change undone each) and
``tsukf`` with other fixed Q^γ (the "well-tuned tsukf" of the trade-off; its q_gamma column is its own).
Metrics: see ``bench/harness.py``.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from bench._common import add_out, parser, start
from bench.harness import fmt, metrics, run_filter
from bench.paper_truth import run_paper_truth
from bench.stub_truth import run_stub_truth
from mavhealth.filters import FilterConfig
from mavhealth.filters.base import PAPER_R, Q_LOE_MATCHED, Q_LOE_MISMATCHED
from mavhealth.model import MAVLINK12, PAPER6, ModelParams
from mavhealth.vehicle import load_profile

T_FAULT = 30.0
DT = 0.01
FIELDS = ["scenario", "fault", "q_gamma", "filter", "truth", "rmse", "ss_err", "detect_delay_s", "t90_s",
          "false_alarm", "crosstalk", "us_per_step"]

# label -> (filter name, FilterConfig overrides, fixed q or None for the scenario's q)
MAIN = {
    "aukf": ("aukf", {}, None),
    "tsukf": ("tsukf", {}, None),
    "atsukf-paper": ("atsukf-paper", {}, None),
    "atsukf": ("atsukf", {}, None),
}
ABLATIONS = {
    "atsukf/no-bounds": ("atsukf", {"constrain_loe": False}, None),
    "atsukf/no-one-shot": ("atsukf", {"gate_reset": False, "adapt_decay": 0.9}, None),
    "atsukf/gate-p1e-2": ("atsukf", {"p_false": 1e-2}, None),
}
TSUKF_SWEEP = {f"tsukf/q={q:g}": ("tsukf", {}, q) for q in (1e-6, 1e-5, 1e-4, 1e-3)}


def loe_schedule(scenario: str, fault: str):
    motors = [0] if scenario == "s1" else [0, 1, 2, 3]

    def loe(t: float) -> np.ndarray:
        g = np.zeros(4)
        if t >= T_FAULT:
            g[motors] = 0.4 if fault == "F2" else 0.02 * (t - T_FAULT)
        return g

    specs = [f"{m + 1}:step:0.4@{T_FAULT:g}" if fault == "F2" else f"{m + 1}:ramp:0.02@{T_FAULT:g}"
             for m in motors]
    return loe, specs


def make_truth(truth: str, scenario: str, fault: str, duration_s: float, seed: int):
    """(t, u, y, loe, measurement, model, base config) for one truth."""
    loe_of_t, specs = loe_schedule(scenario, fault)
    if truth in ("paper", "paper-noisy"):
        model = ModelParams.from_profile(load_profile("uaf02e"))
        noise = math.sqrt(PAPER_R) if truth == "paper" else math.sqrt(1e-3)
        run = run_paper_truth(model, loe_of_t, duration_s, DT, noise_std=noise, seed=seed)
        cfg = FilterConfig(r=(PAPER_R,) * 6)
        return run.t_s, run.u, run.y, run.loe, PAPER6, model, cfg
    profile = load_profile("sitl-quad")
    model = ModelParams.from_profile(profile)
    run = run_stub_truth(specs, duration_s, out_hz=1.0 / DT, seed=seed)
    cfg = FilterConfig(r=run.r_diag())
    return run.t_s, run.commands(profile, DT), run.y, run.loe, MAVLINK12, model, cfg


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__, quick_help="a subset on the stub truth (< 2 min)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-figures", action="store_true")
    add_out(ap)
    args = ap.parse_args(argv)
    # the filters multiply 4×4 to 33×16 matrices: BLAS threads only spin against each other
    threadpool_limits(1)

    if args.quick:
        truths, duration = ["stub"], 40.0
        combos = [("s1", "F2", Q_LOE_MISMATCHED), ("s1", "F1", Q_LOE_MISMATCHED),
                  ("s2", "F2", Q_LOE_MISMATCHED)]
        variants = {k: MAIN[k] for k in ("tsukf", "atsukf-paper", "atsukf")}
        stem = "paper_scenarios_quick"
    else:
        truths, duration = ["paper", "stub", "paper-noisy"], 60.0
        combos = [(s, f, q) for s in ("s1", "s2") for f in ("F1", "F2")
                  for q in (Q_LOE_MATCHED, Q_LOE_MISMATCHED)]
        variants = {**MAIN, **ABLATIONS, **TSUKF_SWEEP}
        stem = "paper_scenarios"

    rows, extra, traces = [], [], {}
    t_start = time.perf_counter()
    for truth in truths:
        for scenario, fault in sorted({(s, f) for s, f, _ in combos}):
            t_s, u, y, loe, meas, model, base = make_truth(truth, scenario, fault, duration, args.seed)
            for s_, f_, q in combos:
                if (s_, f_) != (scenario, fault):
                    continue
                for label, (name, overrides, fixed_q) in variants.items():
                    if fixed_q is not None and q != Q_LOE_MISMATCHED:
                        continue  # the sweep sets its own Q^γ: run it once per scenario and fault
                    if truth == "paper-noisy" and label not in MAIN:
                        continue
                    q_used = fixed_q if fixed_q is not None else q
                    cfg = replace(base, q_loe=q_used, **overrides)
                    fr = run_filter(name, model, meas, cfg, t_s, u, y)
                    m = metrics(t_s, fr.loe, loe, T_FAULT)
                    row = {"scenario": scenario, "fault": fault, "q_gamma": q_used, "filter": label,
                           "truth": truth, **{k: m[k] for k in FIELDS[5:-1]}, "us_per_step": fr.us_per_step}
                    rows.append({k: _json(row[k]) for k in FIELDS})
                    pre = (t_s >= 5.0) & (t_s < T_FAULT)
                    extra.append({**{k: row[k] for k in FIELDS[:5]}, "diverged_at_s": fr.diverged_at_s,
                                  "startup_max": _json(m["startup_max"]),
                                  "gate_fire_rate_before_fault": float(fr.diverging[pre].mean()),
                                  "adapt_max": float(np.nanmax(fr.adapt))})
                    traces[(truth, scenario, fault, q_used, label)] = (t_s, fr.loe, loe)
                    print(f"{truth:11s} {scenario} {fault} q={q_used:<6g} {label:20s} "
                          f"rmse={fmt(m['rmse'])} det={fmt(m['detect_delay_s'], 2)} t90={fmt(m['t90_s'], 2)} "
                          f"FA={fmt(m['false_alarm'])} CT={fmt(m['crosstalk'])} {fr.us_per_step:.0f}us"
                          + (f"  DIVERGED at {fr.diverged_at_s:.2f}s" if fr.diverged_at_s else ""),
                          flush=True)
    elapsed = time.perf_counter() - t_start
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"{stem}.json").write_text(json.dumps(rows, indent=1) + "\n")
    (args.out / f"{stem}_extra.json").write_text(json.dumps(extra, indent=1) + "\n")
    (args.out / f"{stem}.md").write_text(markdown(rows, extra, args, elapsed))
    if not args.no_figures:
        figures(traces, args.out / "figures", stem)
    print(f"wrote {args.out / stem}.json/.md in {elapsed:.0f} s")
    return 0


def _json(v):
    if isinstance(v, float) and math.isnan(v):
        return None
    return v


def markdown(rows, extra, args, elapsed) -> str:
    cmd = "python -m bench.paper_scenarios" + (" --quick" if args.quick else "") + \
        (f" --seed {args.seed}" if args.seed else "")
    out = [f"# Paper scenarios ({'quick' if args.quick else 'full'})", "",
           f"Produced by `{cmd}` in {elapsed:.0f} s. Metrics are defined in `bench/harness.py`; "
           "— means not applicable or never reached. Times in s.", ""]
    diverged = {(e["truth"], e["scenario"], e["fault"], e["q_gamma"], e["filter"]): e for e in extra}
    head = ("| truth | scen. | fault | Q^γ | filter | rmse | ss_err | detect | t90 | false alarm "
            "| cross-talk | µs/step | note |")
    out += [head, "|" + "---|" * 13]
    for r in rows:
        e = diverged[(r["truth"], r["scenario"], r["fault"], r["q_gamma"], r["filter"])]
        note = f"diverged at {e['diverged_at_s']:.2f} s" if e["diverged_at_s"] else ""
        if e["gate_fire_rate_before_fault"] > 0:
            note += f" gate fired on {100 * e['gate_fire_rate_before_fault']:.1f} % of pre-fault steps"
        out.append("| " + " | ".join([r["truth"], r["scenario"], r["fault"], f"{r['q_gamma']:g}", r["filter"]]
                                     + [fmt(_nan(r[k])) for k in ("rmse", "ss_err")]
                                     + [fmt(_nan(r[k]), 2) for k in ("detect_delay_s", "t90_s")]
                                     + [fmt(_nan(r[k])) for k in ("false_alarm", "crosstalk")]
                                     + [fmt(_nan(r["us_per_step"]), 0), note.strip()]) + " |")
    return "\n".join(out) + "\n"


def _nan(v):
    return math.nan if v is None else v


def figures(traces, folder: Path, stem: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    groups = sorted({k[:4] for k in traces if k[4] in MAIN})
    show = ["tsukf", "atsukf-paper", "atsukf", *TSUKF_SWEEP]
    for truth, scenario, fault, q in groups:
        fig, axes = plt.subplots(2, 2, figsize=(10, 6), sharex=True)
        for m, ax in enumerate(axes.flat):
            t_s, _, loe = next(v for k, v in traces.items() if k[:4] == (truth, scenario, fault, q))
            ax.plot(t_s, loe[:, m], "k-", lw=2, label="true")
            for label in show:
                key = (truth, scenario, fault, q, label)
                if key in traces:
                    ax.plot(t_s, traces[key][1][:, m], lw=1, label=label)
            ax.set_title(f"γ{m + 1}")
            ax.set_ylim(-0.3, 1.0)
            ax.grid(alpha=0.3)
        axes[1, 0].set_xlabel("t (s)")
        axes[1, 1].set_xlabel("t (s)")
        axes[0, 0].legend(fontsize=8)
        fig.suptitle(f"truth {truth}, scenario {scenario}, fault {fault}, Q^γ = {q:g}")
        fig.tight_layout()
        fig.savefig(folder / f"{stem}_{truth}_{scenario}_{fault}_q{q:g}.png", dpi=80)
        plt.close(fig)


if __name__ == "__main__":
    start(main)
