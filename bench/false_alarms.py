"""False alarms and the right motor, on held-out simulator flights replayed like ``mavhealth replay``.

    python -m bench.false_alarms            # 198 flights, ~5-10 min on 2 cores: bench/results/false_alarms.*
    python -m bench.false_alarms --quick    # 2 fault-free flights per mission + 4 faulted, < 1 minute

Each flight: ``python -m sitl_stub --fast --tlog`` (MAVLink at the default 50/25/25 Hz), then the same
path as ``mavhealth replay`` (``mavhealth.runner.run`` with a default ``HealthMonitor`` over ``open_log``).
Every alert the replay raises is kept — LOE levels and output anomalies (``OUTPUT FROZEN``,
``OUTPUT AT MIN/MAX``) alike — and judged against the simulator's truth:

- fault-free: 30 flights of each mission (hover and takeoff-hover-land 60 s, box 90 s), seeds 1000…;
- faulted: steps of 0.25 and 0.4 and a ramp of 0.05/s capped at 0.5 on each motor 1-4, 3 seeds each,
  on each mission, seeds 2000…; the 3 flights of a case start the fault at 3 different times (hover
  20/30/40 s, takeoff-hover-land 20/30/35 s in its hover, box 20 s in its hover and 30/40 s in cruise
  on the square's first and second legs): a fault in a still hover and one in steady forward flight
  disturb the other motors' outputs differently (the OUTPUT FROZEN false alarm fixed in cde6575 was
  raised on box faults at 30 s and on none at 35 s).

The estimator was tuned on seeds 0-5 and 101-103; none of these seeds was used for tuning.

Criteria: (a) no alert on a fault-free flight; (b) no alert on a motor that is not faulted, in any run,
and none on the faulted motor before its onset; (c) in every faulted run the first motor named is the
faulted one; (d) every faulted run warns on the faulted motor after the onset — the delay from the
onset (and, for ramps, from the time the true LOE crossed the 0.2 warning level) is reported.
An ``ok`` alert (a recovery) only ever follows a warning or critical, so the criteria count the
warnings and criticals; every alert, recoveries included, is in the JSON.

Every offending alert is listed with the two command lines that reproduce it. The flights run in a pool
of ``--jobs`` worker processes (2): the simulator installs signal handlers, which only a process's main
thread may do, and the replay is pure Python, so threads would share one core.
"""

from __future__ import annotations

import os
import shlex
import statistics
import time
from pathlib import Path

from bench._common import add_out, fly_and_replay, parser, run_pool, start, write_results
from mavhealth.health import HealthConfig

DURATION = {"hover": 60.0, "takeoff-hover-land": 60.0, "box": 90.0}
# fault onsets, one per seed of a case: hover phases; the box's hover (20 s), then cruise on legs 1 and 2
FAULT_T = {"hover": (20.0, 30.0, 40.0), "takeoff-hover-land": (20.0, 30.0, 35.0), "box": (20.0, 30.0, 40.0)}
# label → (kind, value, cap): a step's loss, or a ramp's loss per second and its cap
FAULTS = {"step 0.25": ("step", 0.25, None), "step 0.4": ("step", 0.4, None),
          "ramp 0.05/s to 0.5": ("ramp", 0.05, 0.5)}
FREE_SEED, FAULT_SEED = 1000, 2000  # the estimator was tuned on seeds 0-5 and 101-103
N_FREE, N_FAULT_SEEDS = 30, 3
WARNING = HealthConfig().warning  # the LOE of a warning (0.2)
RAMP_RATE = FAULTS["ramp 0.05/s to 0.5"][1]
QUICK_FAULTED = [("takeoff-hover-land", "step 0.25", 1, 20.0),  # (mission, case, motor, onset)
                 ("takeoff-hover-land", "ramp 0.05/s to 0.5", 3, 30.0),
                 ("box", "step 0.4", 2, 30.0), ("box", "ramp 0.05/s to 0.5", 4, 40.0)]


def make_case(mission: str, seed: int, label: str = "fault-free", motor: int | None = None,
              duration_s: float | None = None, t_fault_s: float | None = None) -> dict:
    """One flight: its simulator arguments, its fault and the time the true LOE reached the warning."""
    duration_s = DURATION[mission] if duration_s is None else duration_s
    case = {"mission": mission, "duration_s": duration_s, "seed": seed, "case": label,
            "motor": motor, "fault": None, "t_fault_s": None, "t_warning_true_s": None}
    if motor is not None:
        kind, value, cap = FAULTS[label]
        t_f = FAULT_T[mission][0] if t_fault_s is None else t_fault_s
        case["fault"] = (f"{motor}:step:{value:g}@{t_f:g}" if kind == "step"
                         else f"{motor}:ramp:{value:g}@{t_f:g}:{cap:g}")
        case["t_fault_s"] = t_f
        if kind == "step":
            case["t_warning_true_s"] = t_f if value >= WARNING else None
        else:
            case["t_warning_true_s"] = round(t_f + WARNING / value, 6) if cap >= WARNING else None
    tag = ("free" if motor is None
           else f"{label.split()[0]}{label.split()[1].split('/')[0]}-m{motor}-t{case['t_fault_s']:g}")
    case["run"] = f"{mission}-{tag}-s{seed}"
    return case


def all_cases(quick: bool) -> list[dict]:
    free = [make_case(m, FREE_SEED + i) for m in DURATION for i in range(N_FREE)]
    faulted, seed = [], FAULT_SEED
    for mission in ("takeoff-hover-land", "box", "hover"):
        for label in FAULTS:
            for motor in (1, 2, 3, 4):
                for i in range(N_FAULT_SEEDS):
                    t_f = FAULT_T[mission][i % len(FAULT_T[mission])]
                    faulted.append(make_case(mission, seed, label, motor, t_fault_s=t_f))
                    seed += 1
    if quick:  # a subset of the full run, with the same seeds
        free = [c for c in free if c["seed"] < FREE_SEED + 2]
        faulted = [next(c for c in faulted if (c["mission"], c["case"], c["motor"], c["t_fault_s"]) == q)
                   for q in QUICK_FAULTED]
    return free + faulted


def sim_args(case: dict, tlog: str) -> list[str]:
    args = ["--fast", "--tlog", tlog, "--mission", case["mission"], "--duration", f"{case['duration_s']:g}",
            "--seed", str(case["seed"])]
    return args + (["--fault", case["fault"]] if case["fault"] else [])


def commands(case: dict) -> tuple[str, str]:
    """The command lines that reproduce a run (from the repository, in its venv)."""
    tlog = f"{case['run']}.tlog"
    return ("python -m sitl_stub " + shlex.join(sim_args(case, tlog)), f"mavhealth replay {tlog}")


def evaluate(case: dict, alerts: list[dict]) -> dict:
    """Judge one run's alerts (dicts with t_s, motor, level, loe, text) on the case's truth."""
    f, t_f = case["motor"], case["t_fault_s"]
    alarms = [a for a in alerts if a["level"] != "ok"]
    offending = []
    for a in alarms:
        if f is None:
            why = "fault-free flight"
        elif a["motor"] != f:
            why = "unfaulted motor"
        elif a["t_s"] < t_f:
            why = "faulted motor before onset"
        else:
            continue
        offending.append({**a, "why": why})
    mine = [a for a in alarms if f is not None and a["motor"] == f and a["t_s"] >= t_f]
    first = mine[0] if mine else None
    t_w = case["t_warning_true_s"]
    return {
        "alarms": len(alarms),
        "first_named": alarms[0]["motor"] if alarms else None,
        "first_right": (alarms[0]["motor"] == f) if (f is not None and alarms) else (False if f else None),
        "warned": first is not None if f is not None else None,
        "first_alert": first["text"] if first else None,
        "delay_s": round(first["t_s"] - t_f, 3) if first else None,
        "delay_from_true_warning_s": round(first["t_s"] - t_w, 3) if first and t_w is not None else None,
        "loe_critical_on_faulted": any(a["level"] == "critical" and a["loe"] is not None for a in mine),
        "recovered_while_faulted": any(a["level"] == "ok" and a["motor"] == f and t_f is not None
                                       and a["t_s"] >= t_f for a in alerts),
        "offending": offending,
    }


def one(case: dict, tmp: str) -> dict:
    tlog = str(Path(tmp) / f"{case['run']}.tlog")
    summary, sim_s, replay_s = fly_and_replay(sim_args(case, tlog), tlog)
    alerts = [{k: a[k] for k in ("t_s", "motor", "level", "loe", "text")} for a in summary["alerts"]]
    return {**case, "alerts": alerts, **evaluate(case, alerts),
            "loe_final": [m["loe_final"] for m in summary["motors"]],
            "sim_s": sim_s, "replay_s": replay_s}


def _line(r: dict) -> str:
    alerts = "; ".join(f"{a['t_s']:.2f} {a['text']}" for a in r["alerts"]) or "no alert"
    return f"{r['run']:<40s} {alerts}"


def run_cases(cases: list[dict], jobs: int = 2, verbose: bool = True) -> list[dict]:
    """Every case in a pool of ``jobs`` processes; rows in the order of ``cases``."""
    return run_pool(cases, one, jobs, "false_alarms-", _line if verbose else None)


def _median_max(v: list[float]) -> str:
    return f"{statistics.median(v):.2f} / {max(v):.2f}" if v else "—"


def criteria(rows: list[dict]) -> list[dict]:
    free = [r for r in rows if r["motor"] is None]
    faulted = [r for r in rows if r["motor"] is not None]
    out = []
    bad_free = [r for r in free if r["alarms"]]
    out.append({"id": "a", "what": "no alert on a fault-free flight", "met": not bad_free,
                "numbers": f"{len(bad_free)} of {len(free)} fault-free flights raised an alert "
                           f"({sum(r['alarms'] for r in free)} alerts)"})
    other = [(r, a) for r in rows for a in r["offending"] if a["why"] != "faulted motor before onset"]
    early = [(r, a) for r in faulted for a in r["offending"] if a["why"] == "faulted motor before onset"]
    other_f = [(r, a) for r, a in other if r["motor"] is not None]
    n_other_runs, n_other_f_runs = len({r["run"] for r, _ in other}), len({r["run"] for r, _ in other_f})
    before = sum(a["t_s"] < r["t_fault_s"] for r, a in other_f)
    out.append({"id": "b", "what": "no alert on a motor that is not faulted, in any run (and none on the "
                                   "faulted motor before the onset)", "met": not other and not early,
                "numbers": f"{len(other)} alerts on an unfaulted motor in {n_other_runs} of {len(rows)} runs "
                           f"({len(other) - len(other_f)} on fault-free flights, {len(other_f)} in "
                           f"{n_other_f_runs} of {len(faulted)} faulted runs: {before} before the onset, "
                           f"{len(other_f) - before} after); {len(early)} on the faulted motor before its "
                           "onset"})
    right = [r for r in faulted if r["first_right"]]
    wrong = {}
    for r in faulted:
        if not r["first_right"]:
            key = "none" if r["first_named"] is None else "another motor"
            wrong[key] = wrong.get(key, 0) + 1
    out.append({"id": "c", "what": "in every faulted run the first motor named is the faulted one",
                "met": len(right) == len(faulted),
                "numbers": f"{len(right)} of {len(faulted)} faulted runs"
                           + (" (" + ", ".join(f"{v} named {k} first" if k != "none" else f"{v} named none"
                                               for k, v in wrong.items()) + ")" if wrong else "")})
    warned = [r for r in faulted if r["warned"]]
    d = [r["delay_s"] for r in warned]
    ramps = [r for r in warned if r["case"].startswith("ramp")]
    steps = [r for r in warned if not r["case"].startswith("ramp")]
    rd = [r["delay_from_true_warning_s"] for r in ramps if r["delay_from_true_warning_s"] is not None]
    ramp_d, step_d = [r["delay_s"] for r in ramps], [r["delay_s"] for r in steps]
    out.append({"id": "d", "what": "every faulted run warns on the faulted motor after the onset (delays "
                                   "reported, no bound set)", "met": len(warned) == len(faulted),
                "numbers": f"{len(warned)} of {len(faulted)} warned; delay from the onset median / worst "
                           f"{_median_max(d)} s (steps {_median_max(step_d)} s, ramps {_median_max(ramp_d)} "
                           f"s); ramps from the true LOE crossing {WARNING:g} ({WARNING / RAMP_RATE:g} s "
                           f"after the onset): {_median_max(rd)} s"})
    return out


def report(rows: list[dict], elapsed_s: float, quick: bool, jobs: int) -> tuple[list[str], list[dict]]:
    crit = criteria(rows)
    free = [r for r in rows if r["motor"] is None]
    faulted = [r for r in rows if r["motor"] is not None]
    seeds_free = sorted({r["seed"] for r in free})
    seeds_fault = sorted({r["seed"] for r in faulted})
    cmd = f"python -m bench.false_alarms{' --quick' if quick else ''}"
    span_free = f"{seeds_free[0]}…{seeds_free[-1]}" if seeds_free else "—"
    span_fault = f"{seeds_fault[0]}…{seeds_fault[-1]}" if seeds_fault else "—"
    title = "False alarms and the right motor, replayed simulator flights"
    lines = [f"# {title} ({'quick' if quick else 'full'})",
             "", f"Produced by `{cmd}` in {elapsed_s:.0f} s ({jobs} worker processes, "
             f"{os.cpu_count()} cores): {len(rows)} flights, `python -m sitl_stub --fast --tlog` then the "
             "`mavhealth replay` path (default monitor: atsukf filter, warning 0.2, critical 0.5).", "",
             f"Held-out seeds: fault-free {span_free}, faulted {span_fault} (one seed per faulted flight); "
             "the estimator was tuned on seeds 0-5 and 101-103, none of which is used here. Durations: "
             + ", ".join(f"{m} {d:g} s" for m, d in DURATION.items()) + "; fault onset "
             + ", ".join(f"{m} " + "/".join(f"{t:g}" for t in ts) + " s" for m, ts in FAULT_T.items())
             + " (one per seed of a case). Alerts counted are warnings and "
             "criticals (LOE and output anomalies); an `ok` alert only follows one of them.", "",
             "## Criteria", ""]
    lines += [f"- ({c['id']}) {c['what']}: **{'met' if c['met'] else 'NOT MET'}** — {c['numbers']}"
              for c in crit]
    lines += ["", "## Per mission and case", "",
              "| mission | case | runs | warned on the faulted motor | first named = faulted | "
              "delay from onset median / max (s) | delay from true LOE 0.2 median / max (s) | "
              "alerts on other motors (runs) | alerts on faulted motor before onset | "
              "alerts on fault-free flights (runs) |", "|---|---|---|---|---|---|---|---|---|---|"]
    for mission in DURATION:
        for label in ["fault-free", *FAULTS]:
            sel = [r for r in rows if r["mission"] == mission and r["case"] == label]
            if not sel:
                continue
            lines.append(_row(mission, label, sel))
    for label in ["fault-free", *FAULTS]:
        sel = [r for r in rows if r["case"] == label]
        if sel:
            lines.append(_row("**all**", label, sel))
    off = [(r, a) for r in rows for a in r["offending"]]
    kinds: dict[str, int] = {}
    for _, a in off:
        k = a["text"].split(" ", 2)[-1] if a["loe"] is None else f"LOE {a['level'].upper()}"
        kinds[k] = kinds.get(k, 0) + 1
    lines += ["", f"## Offending alerts ({len(off)} in {len({r['run'] for r, _ in off})} runs)", ""]
    if kinds:
        lines += ["By kind: " + ", ".join(f"{k} {v}" for k, v in sorted(kinds.items(), key=lambda kv: -kv[1]))
                  + ".", ""]
    lines += ["| run | mission | seed | fault | t (s) | motor | level | text | why |",
              "|---|---|---|---|---|---|---|---|---|"]
    lines += [f"| {r['run']} | {r['mission']} | {r['seed']} | {r['fault'] or '—'} | {a['t_s']:.2f} | "
              f"{a['motor']} | {a['level']} | {a['text']} | {a['why']} |" for r, a in off]
    if off:
        lines += ["", "To reproduce a run (from the repository root, in its venv):", ""]
        for r in dict.fromkeys(r["run"] for r, _ in off):
            row = next(x for x in rows if x["run"] == r)
            sim, rep = commands(row)
            lines += [f"- {r}: `{sim} && {rep}`"]
    missed = [r for r in faulted if not r["warned"]]
    if missed:
        lines += ["", f"## Faulted runs with no alert on the faulted motor after the onset ({len(missed)})",
                  ""]
        for r in missed:
            sim, rep = commands(r)
            lines += [f"- {r['run']} (fault {r['fault']}): `{sim} && {rep}`"]
    return lines, crit


def _row(mission: str, label: str, sel: list[dict]) -> str:
    n = len(sel)
    other = [(r, a) for r in sel for a in r["offending"] if a["why"] == "unfaulted motor"]
    early = sum(a["why"] == "faulted motor before onset" for r in sel for a in r["offending"])
    if label == "fault-free":
        bad = [r for r in sel if r["alarms"]]
        return (f"| {mission} | {label} | {n} | — | — | — | — | — | — | "
                f"{sum(r['alarms'] for r in bad)} ({len(bad)}) |")
    d = [r["delay_s"] for r in sel if r["warned"]]
    dw = [r["delay_from_true_warning_s"] for r in sel if r["delay_from_true_warning_s"] is not None]
    return (f"| {mission} | {label} | {n} | {sum(bool(r['warned']) for r in sel)}/{n} | "
            f"{sum(bool(r['first_right']) for r in sel)}/{n} | {_median_max(d)} | "
            f"{_median_max(dw) if label.startswith('ramp') else '(= onset)'} | "
            f"{len(other)} ({len({r['run'] for r, _ in other})}) | {early} | — |")


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__, quick_help="2 fault-free flights per mission + 4 faulted")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    add_out(ap)
    args = ap.parse_args(argv)
    cases = all_cases(args.quick)
    t0 = time.perf_counter()
    rows = run_cases(cases, args.jobs)
    elapsed = time.perf_counter() - t0
    lines, crit = report(rows, elapsed, args.quick, args.jobs)
    stem = "false_alarms_quick" if args.quick else "false_alarms"
    write_results(args.out, stem, {"elapsed_s": round(elapsed, 1), "jobs": args.jobs,
                                   "tuned_on_seeds": "0-5, 101-103", "criteria": crit, "runs": rows}, lines)
    print()
    print("\n".join(lines))
    print(f"\nwrote {args.out / stem}.md and .json; {len(rows)} flights in {elapsed:.0f} s")
    return 0


if __name__ == "__main__":
    start(main)
