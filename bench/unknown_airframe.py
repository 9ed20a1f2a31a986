"""Unknown airframes: anonymous simulator flights of vehicles mavhealth has no profile for, replayed
without ``--vehicle`` and without a baseline, so the vehicle must be identified from its own flight.

    python -m bench.unknown_airframe            # 84 quad flights + 9 of a hexa, ~5 min on 2 cores
    python -m bench.unknown_airframe --quick    # 9 of them, < 1 min

Each flight: ``python -m sitl_stub --fast --anonymous --airframe SPEC --tlog`` (no ``SIM_STUB``
parameter: ordinary ArduCopter parameters with the airframe's true ``MOT_THST_HOVER``), then the
``mavhealth replay`` path (``mavhealth.runner.run`` with a default ``HealthMonitor``). The simulator's
airframes are 20–40 % away from the nominal quad (the ``sitl-quad`` profile) in mass, arm, thrust and
motor lag and 25–65 % in inertia, and at least 20 % from the log-built profile's assumptions (mass, arm,
inertia), with a centre-of-gravity offset, motor-to-motor thrust spread, a command-to-thrust
delay and a controller flying on its own noisy estimate; the table below says how far each is from every
profile. Rates: 50 Hz (ATTITUDE 50, LOCAL_POSITION_NED and SERVO_OUTPUT_RAW 25), 25 Hz, and 10 Hz with
vibration aliased onto the rates (SD-card-like logging).

Faults after at least 60 s of healthy flight: a 0.3 LOE step, and a 0.02/s ramp capped at 0.4 (it
crosses the 0.2 warning level 10 s after its start), on every motor in turn. Missions alternate between
``box`` (cruise legs and turns) and ``hover`` by seed. Seeds 5000… (faulted) and 6000… (fault-free);
identification was developed on seeds 31–45 and the simulator's default seeds, none of which is used.

Criteria (the issue's): a step warned on the right motor within 1.0 s at 50/25 Hz and 3.0 s at 10 Hz;
a ramp warned within 2.0 s of crossing 0.2 (4.0 s at 10 Hz); no alert on another motor; final LOE
within ±0.05 of truth (±0.1 at 10 Hz) on every motor; fault-free flights: no alert at all. Each is
reported per rate and mission, with the runs that miss it and the commands that reproduce them.
"""

from __future__ import annotations

import math
import shlex
import statistics
import time
from pathlib import Path

from bench._common import add_out, fly_and_replay, parser, run_pool, start, write_results
from bench.false_alarms import evaluate

# factors on the simulator's nominal quad (mass 1.4 kg, arm 0.225 m, K 11.18 N, inertia
# 0.0211/0.0219/0.0366 kg m², lag 30 ms) except lag and delay (s), cg (mm) and spread (fraction)
AIRFRAMES = {
    "heavy-long": "mass=1.3,inertia=1.6,arm=1.4,thrust=1.25,yaw=1.3,lag=0.042,delay=0.02,cg=10,spread=0.04",
    "light-short": "mass=0.7,inertia=0.7,arm=0.75,thrust=0.75,yaw=0.75,lag=0.021,delay=0.03,cg=8,spread=0.03",
    "heavy-stiff": "mass=1.35,inertia=0.75,arm=0.78,thrust=1.3,yaw=1.25,lag=0.04,delay=0.025,cg=15,"
                   "spread=0.05,drag=1.5",
    "light-dense": "mass=0.75,inertia=1.65,arm=0.72,thrust=0.8,yaw=0.7,lag=0.022,delay=0.04,cg=5,spread=0.04,"
                   "drag=0.7",
}
# a hexa (frame hexa: 6 motors on the arms of the nominal quad's body), reported apart: with more motors
# than the four moments they balance, how a loss is shared is not unique, and the criteria are
# for quads
HEXA_AIRFRAMES = {
    "hexa-heavy": "mass=1.3,inertia=1.6,arm=1.3,thrust=1.25,yaw=1.3,lag=0.04,delay=0.02,cg=8,spread=0.04",
}
HEXA_FAULT_SEED, HEXA_FREE_SEED = 5500, 6500
# what mavhealth has: its two built-in profiles and the one it builds from a log's parameters
PROFILES = {"sitl-quad": {"mass": 1.4, "inertia": 0.0211, "arm": 0.225, "thrust": 11.18, "lag": 0.03},
            "uaf02e": {"mass": 1.4, "inertia": 0.0211, "arm": 0.225, "thrust": 11.18, "lag": 0.0},
            "from a log (assumed)": {"mass": 1.5, "inertia": 1.5 * 0.25 ** 2 * 0.298, "arm": 0.25,
                                     "thrust": None, "lag": 0.03}}
NOMINAL = PROFILES["sitl-quad"]
RATES = {"50 Hz": ("att=50,pos=25,servo=25", 0.0), "25 Hz": ("att=25,pos=25,servo=25", 0.0),
         "10 Hz + vibration": ("att=10,pos=10,servo=10", 0.1)}
LIMITS = {"50 Hz": (1.0, 2.0, 0.05), "25 Hz": (1.0, 2.0, 0.05), "10 Hz + vibration": (3.0, 4.0, 0.1)}
STEP, RAMP, RAMP_CAP, WARNING = 0.3, 0.02, 0.4, 0.2
ONSETS = (70.0, 80.0, 90.0)
AFTER_S = 30.0  # flown after the onset (a ramp reaches its cap 20 s after it)
FAULT_SEED, FREE_SEED = 5000, 6000
N_FREE = 3  # per airframe and rate


def airframe_values(spec: str) -> dict:
    kv = dict(item.split("=") for item in spec.split(","))
    return {"mass": NOMINAL["mass"] * float(kv.get("mass", 1)),
            "inertia": NOMINAL["inertia"] * float(kv.get("inertia", 1)),
            "arm": NOMINAL["arm"] * float(kv.get("arm", 1)),
            "thrust": NOMINAL["thrust"] * float(kv.get("thrust", 1)),
            "lag": float(kv.get("lag", NOMINAL["lag"]))}


def distances(spec: str) -> dict:
    """Per profile, how far the airframe is in each quantity (relative; the delay comes on top of the lag)."""
    a = airframe_values(spec)
    out = {}
    for name, p in PROFILES.items():
        out[name] = {k: (None if p[k] is None else (a[k] - p[k]) / p[k] if p[k] else math.inf) for k in a}
    return out


def make_case(airframe: str, rate: str, seed: int, kind: str | None = None, motor: int | None = None,
              onset: float | None = None, frame: str = "quad") -> dict:
    mission = ("box", "hover")[seed % 2]
    case = {"airframe": airframe, "frame": frame, "rate": rate, "mission": mission, "seed": seed,
            "motor": motor,
            "kind": kind, "fault": None, "t_fault_s": None, "t_warning_true_s": None, "truth_final": None}
    if kind is None:
        case["duration_s"] = 120.0
        case["run"] = f"{airframe}-{rate.split()[0]}hz-{mission}-free-s{seed}"
        return case
    case["duration_s"] = onset + AFTER_S
    case["t_fault_s"] = onset
    truth = [0.0] * (6 if frame == "hexa" else 4)
    if kind == "step":
        case["fault"] = f"{motor}:step:{STEP:g}@{onset:g}"
        case["t_warning_true_s"] = onset
        truth[motor - 1] = STEP
    else:
        case["fault"] = f"{motor}:ramp:{RAMP:g}@{onset:g}:{RAMP_CAP:g}"
        case["t_warning_true_s"] = round(onset + WARNING / RAMP, 6)
        truth[motor - 1] = min(RAMP * AFTER_S, RAMP_CAP)
    case["truth_final"] = truth
    case["run"] = f"{airframe}-{rate.split()[0]}hz-{mission}-{kind}-m{motor}-t{onset:g}-s{seed}"
    return case


def all_cases(quick: bool) -> list[dict]:
    faulted, free = [], []
    seed = FAULT_SEED
    for a_i, airframe in enumerate(AIRFRAMES):
        for r_i, rate in enumerate(RATES):
            for kind in ("step", "ramp"):
                for rep in range(2):
                    motor = 1 + (a_i + r_i + 2 * rep + (kind == "ramp")) % 4
                    faulted.append(make_case(airframe, rate, seed, kind, motor, ONSETS[seed % 3]))
                    seed += 1
    seed = FREE_SEED
    for airframe in AIRFRAMES:
        for rate in RATES:
            for _ in range(N_FREE):
                free.append(make_case(airframe, rate, seed))
                seed += 1
    if quick:  # one faulted flight per rate and fault, each of another airframe; one fault-free per rate
        names = list(AIRFRAMES)
        pairs = [(rate, kind) for rate in RATES for kind in ("step", "ramp")]
        faulted = [next(c for c in faulted
                        if (c["rate"], c["kind"], c["airframe"]) == (rate, kind, names[i % len(names)]))
                   for i, (rate, kind) in enumerate(pairs)]
        free = [next(c for c in free if (c["rate"], c["airframe"]) == (rate, names[i]))
                for i, rate in enumerate(RATES)]
        return faulted + free
    hexa = []
    seed = HEXA_FAULT_SEED
    for name in HEXA_AIRFRAMES:
        for r_i, rate in enumerate(RATES):
            for k_i, kind in enumerate(("step", "ramp")):
                motor = 1 + (2 * r_i + k_i) % 6
                hexa.append(make_case(name, rate, seed, kind, motor, ONSETS[seed % 3], frame="hexa"))
                seed += 1
        for i, rate in enumerate(RATES):
            hexa.append(make_case(name, rate, HEXA_FREE_SEED + i, frame="hexa"))
    return faulted + free + hexa


def sim_args(case: dict, tlog: str) -> list[str]:
    rates, vibration = RATES[case["rate"]]
    spec = {**AIRFRAMES, **HEXA_AIRFRAMES}[case["airframe"]]
    args = ["--fast", "--anonymous", "--tlog", tlog, "--mission", case["mission"], "--duration",
            f"{case['duration_s']:g}", "--seed", str(case["seed"]), "--airframe", spec, "--rates", rates]
    if case.get("frame", "quad") != "quad":
        args += ["--frame", case["frame"]]
    if vibration:
        args += ["--vibration", f"{vibration:g}"]
    return args + (["--fault", case["fault"]] if case["fault"] else [])


def commands(case: dict) -> tuple[str, str]:
    tlog = f"{case['run']}.tlog"
    return "python -m sitl_stub " + shlex.join(sim_args(case, tlog)), f"mavhealth replay {tlog}"


def one(case: dict, tmp: str) -> dict:
    tlog = str(Path(tmp) / f"{case['run']}.tlog")
    summary, sim_s, replay_s = fly_and_replay(sim_args(case, tlog), tlog)
    alerts = [{k: a[k] for k in ("t_s", "motor", "level", "loe", "text")} for a in summary["alerts"]]
    ident = summary.get("identification") or {}
    final = [m["loe_final"] for m in summary["motors"]]
    row = {**case, "alerts": alerts, **evaluate(case, alerts), "loe_final": final,
           "identified": bool(ident.get("ok")),
           "identified_at_s": ident.get("to_s") if ident.get("ok") else None,
           "identification_why": ident.get("why"), "basis": summary.get("health_basis"),
           "sim_s": sim_s, "replay_s": replay_s}
    if case["truth_final"] is not None:
        errs = [abs(f - t) if f is not None else math.inf
                for f, t in zip(final, case["truth_final"], strict=True)]
        row["final_err_max"] = max(errs)
    else:
        row["final_err_max"] = max((f for f in final if f is not None), default=None)
    row["identified_before_fault"] = (row["identified"] and case["t_fault_s"] is not None
                                      and row["identified_at_s"] < case["t_fault_s"])
    return row


def _line(r: dict) -> str:
    alerts = "; ".join(f"{a['t_s']:.2f} {a['text']}" for a in r["alerts"]) or "no alert"
    ident = f"identified at {r['identified_at_s']:.1f} s" if r["identified"] else \
        f"not identified ({r['identification_why']})"
    return f"{r['run']:<52s} {ident}; {alerts}"


def judge(r: dict) -> dict:
    """Which of the issue's criteria this run meets (None: not applicable)."""
    step_lim, ramp_lim, err_lim = LIMITS[r["rate"]]
    out = {"no_other_motor": not any(a["why"] in ("unfaulted motor", "fault-free flight")
                                     for a in r["offending"])}
    if r["kind"] is None:
        out["no_alert"] = r["alarms"] == 0
        # None: no motor judged at the end (e.g. the flight ended in its landing), nothing to compare
        out["final"] = None if r["final_err_max"] is None else r["final_err_max"] <= err_lim
        return out
    if r["kind"] == "step":
        out["in_time"] = bool(r["warned"]) and r["first_right"] and r["delay_s"] <= step_lim
    else:
        d = r["delay_from_true_warning_s"]
        out["in_time"] = bool(r["warned"]) and r["first_right"] and d is not None and d <= ramp_lim
    out["final"] = r["final_err_max"] <= err_lim
    return out


def _or_dash(v) -> str:
    return "—" if v is None else str(v)


def _med(v: list[float]) -> str:
    return f"{statistics.median(v):.2f} / {max(v):.2f}" if v else "—"


def report(rows: list[dict], elapsed_s: float, quick: bool, jobs: int) -> tuple[list[str], list[dict]]:
    for r in rows:
        r["criteria"] = judge(r)
    hexa = [r for r in rows if r.get("frame") == "hexa"]
    rows = [r for r in rows if r.get("frame", "quad") == "quad"]  # the criteria: the quads
    faulted = [r for r in rows if r["kind"] is not None]
    free = [r for r in rows if r["kind"] is None]
    cmd = f"python -m bench.unknown_airframe{' --quick' if quick else ''}"
    lines = [f"# Unknown airframes, identified from their own flight ({'quick' if quick else 'full'})", "",
             f"Produced by `{cmd}` in {elapsed_s:.0f} s ({jobs} worker processes): {len(rows)} anonymous "
             "simulator flights replayed without `--vehicle` or a baseline. Seeds: faulted "
             f"{FAULT_SEED}…, fault-free {FREE_SEED}… (identification was developed on seeds 31–45).", "",
             "## Airframes and how far each is from what mavhealth has", "",
             "| airframe | spec | " + " | ".join(f"vs {p}: mass / inertia / arm / thrust / lag"
                                                for p in PROFILES) + " |",
             "|---|---|" + "---|" * len(PROFILES)]
    for name, spec in {**AIRFRAMES, **(HEXA_AIRFRAMES if hexa else {})}.items():
        d = distances(spec)
        cells = [" / ".join("—" if v is None else f"{v:+.0%}" for v in d[p].values()) for p in PROFILES]
        lines.append(f"| {name} | `{spec}` | " + " | ".join(cells) + " |")
    crit = []

    def add(what: str, sel: list[dict], key: str, numbers: str) -> None:
        ok = [r for r in sel if r["criteria"].get(key)]
        crit.append({"what": what, "met": len(ok) == len(sel) if sel else None, "n": len(sel), "ok": len(ok),
                     "numbers": numbers})

    for rate in RATES:
        step_lim, ramp_lim, err_lim = LIMITS[rate]
        steps = [r for r in faulted if r["rate"] == rate and r["kind"] == "step"]
        ramps = [r for r in faulted if r["rate"] == rate and r["kind"] == "ramp"]
        add(f"{rate}: 0.3 step warned on the right motor within {step_lim:g} s", steps, "in_time",
            "delay median / max " + _med([r["delay_s"] for r in steps if r["warned"]]))
        add(f"{rate}: 0.02/s ramp warned within {ramp_lim:g} s of crossing 0.2", ramps, "in_time",
            "delay from crossing median / max " + _med([r["delay_from_true_warning_s"] for r in ramps
                                                        if r["delay_from_true_warning_s"] is not None]))
        sel = steps + ramps
        add(f"{rate}: final LOE within ±{err_lim:g} of truth on every motor", sel, "final",
            "worst error median / max "
            + _med([r["final_err_max"] for r in sel if math.isfinite(r["final_err_max"])]))
    add("no alert on another motor (every faulted run)", faulted, "no_other_motor",
        f"{sum(not r['criteria']['no_other_motor'] for r in faulted)} runs with one")
    add(f"fault-free flights ({len(free)}): no alert at all", free, "no_alert",
        f"{sum(r['alarms'] for r in free)} alerts in {sum(bool(r['alarms']) for r in free)} flights")
    lines += ["", "## Criteria", "", "| criterion | met | runs meeting it | measured |", "|---|---|---|---|"]
    lines += [f"| {c['what']} | {'—' if c['met'] is None else 'yes' if c['met'] else '**no**'} | "
              f"{c['ok']}/{c['n']} | {c['numbers']} |"
              for c in crit]
    lines += ["", "## Identification", "",
              "| rate | mission | flights | identified | before the fault | identified at (s) median / max |",
              "|---|---|---|---|---|---|"]
    for rate in RATES:
        for mission in ("box", "hover"):
            sel = [r for r in rows if r["rate"] == rate and r["mission"] == mission]
            if not sel:
                continue
            fs = [r for r in sel if r["kind"] is not None]
            lines.append(f"| {rate} | {mission} | {len(sel)} | {sum(r['identified'] for r in sel)} | "
                         f"{sum(r['identified_before_fault'] for r in fs)}/{len(fs)} | "
                         f"{_med([r['identified_at_s'] for r in sel if r['identified']])} |")
    whys: dict[str, int] = {}
    for r in rows:
        if not r["identified"]:
            w = (r["identification_why"] or "?").split(" (")[0]
            whys[w] = whys.get(w, 0) + 1
    if whys:
        lines += ["", "Not identified, why: " + "; ".join(f"{k} ({v})" for k, v in whys.items()) + "."]
    lines += ["", "## Per run", "",
              "| run | fault | identified at (s) | first alert | delay (s) | from crossing 0.2 (s) | "
              "final LOE | criteria missed |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        missed = [k for k, v in r["criteria"].items() if v is False]
        first = r["first_alert"] or (r["alerts"][0]["text"] if r["alerts"] else "—")
        lines.append(f"| {r['run']} | {r['fault'] or '—'} | "
                     f"{r['identified_at_s'] if r['identified'] else 'no'} | {first} | "
                     f"{_or_dash(r['delay_s'])} | "
                     f"{_or_dash(r['delay_from_true_warning_s'])} | "
                     f"{r['loe_final']} | {', '.join(missed) or '—'} |")
    if hexa:
        lines += ["", "## A hexa (reported, not in the criteria)", "",
                  f"{len(hexa)} flights of `{', '.join(HEXA_AIRFRAMES)}` (`--frame hexa`), seeds "
                  f"{HEXA_FAULT_SEED}… and {HEXA_FREE_SEED}…: six motors balance four moments, so how a loss "
                  "is shared among them is not unique and the LOE of the faulted motor may read high or "
                  "low; the quads' limits are shown as 'missed' for comparison only.", "",
                  "| run | fault | identified at (s) | alerts | delay (s) | from crossing 0.2 (s) | "
                  "final LOE | worst error | would miss |", "|---|---|---|---|---|---|---|---|---|"]
        for r in hexa:
            missed = [k for k, v in r["criteria"].items() if v is False]
            alerts = "; ".join(f"{a['t_s']:.2f} {a['text']}" for a in r["alerts"]) or "none"
            lines.append(f"| {r['run']} | {r['fault'] or '—'} | "
                         f"{r['identified_at_s'] if r['identified'] else 'no'} | {alerts} | "
                         f"{_or_dash(r['delay_s'])} | {_or_dash(r['delay_from_true_warning_s'])} | "
                         f"{r['loe_final']} | {round(r['final_err_max'], 3)} | "
                         f"{', '.join(missed) or '—'} |")
    bad = [r for r in rows if any(v is False for v in r["criteria"].values())]
    if bad:
        lines += ["", f"## To reproduce the {len(bad)} runs that miss a criterion", ""]
        for r in bad:
            sim, rep = commands(r)
            lines.append(f"- {r['run']}: `{sim} && {rep}`")
    return lines, crit


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__, quick_help="9 of the flights")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    add_out(ap)
    args = ap.parse_args(argv)
    cases = all_cases(args.quick)
    t0 = time.perf_counter()
    rows = run_pool(cases, one, args.jobs, "unknown_airframe-", _line)
    elapsed = time.perf_counter() - t0
    lines, crit = report(rows, elapsed, args.quick, args.jobs)
    stem = "unknown_airframe_quick" if args.quick else "unknown_airframe"
    write_results(args.out, stem, {"elapsed_s": round(elapsed, 1), "jobs": args.jobs, "airframes": AIRFRAMES,
                                   "criteria": crit, "runs": rows}, lines)
    print()
    print("\n".join(lines[: lines.index("## Per run")] if "## Per run" in lines else lines))
    print(f"\nwrote {args.out / stem}.md and .json; {len(rows)} flights in {elapsed:.0f} s")
    return 0


if __name__ == "__main__":
    start(main)
