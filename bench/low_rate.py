"""Low-rate telemetry: what a ground station's 1, 2 and 4 Hz tlog tells about each motor, judged on the
flight's steady balance (``mavhealth.estimate.balance``) — alone, and against the same vehicle's own
healthy flight (a fleet's baseline, ``mavhealth.fleet.drift``).

    python -m bench.low_rate            # 6 airframes x 8 flights x 3 rates = 144 flights, ~10 min on 2 cores
    python -m bench.low_rate --quick    # 2 airframes at 2 Hz, < 1 min

Each flight: ``python -m sitl_stub --fast --anonymous --airframe SPEC --rates att=R,pos=R,servo=R
--mission box`` (150 s: take-off, legs and turns, landing) → the ``mavhealth replay`` path. Airframes are
drawn per index from seeds 7000… (mass 0.75–1.3, arm 0.75–1.35, thrust 0.8–1.3, centre of gravity 5–15 mm
off, motor spread 3–5 %, its CG direction and spread drawn from ``--airframe-seed``: one vehicle over all
its flights); each airframe flies two healthy flights and one flight for each loss (a motor
weaker from take-off, ``--fault M:step:L@0``, the motor cycling with the airframe), seeds 7100….

Reported per rate:
- *alone* (a single flight, no baseline: the balance's own judgement, each motor's ``balance.level`` in
  the summary — the flight's verdict at 1 and 2 Hz; at 4 Hz the filter runs and judges the flight, and a
  loss there from take-off is calibrated in by the identification, so only the balance shows it): the
  healthy airframes' balance spread (the largest LOE of a healthy flight), false flags (a healthy
  flight's balance warning on a motor), and per loss how many flights name the weak motor (and no
  other); the smallest loss told apart = the smallest loss from which on every flight names its motor
  while no healthy flight is flagged.
- *against the vehicle's own healthy flight* (the fleet's drift: ``1 − rᵢ/max r``, r = eff / eff of the
  airframe's first healthy flight): the drift of the second healthy flight (the false drift), the drift's
  error against the true loss, and the smallest loss whose drift stands 2 standard errors above the
  fleet's flag level (``DriftSettings.flag_loe``) on every flight while no healthy flight's does.
"""

from __future__ import annotations

import json
import time

import numpy as np

from bench._common import add_out, fly_and_replay, parser, run_pool, start, write_results

RATES = (1, 2, 4)
LOSSES = (0.1, 0.15, 0.2, 0.3, 0.45, 0.6)
N_AIRFRAMES = 6
DURATION_S = 150
AIRFRAME_SEED, FLIGHT_SEED = 7000, 7100


def airframe(k: int) -> str:
    rng = np.random.default_rng(AIRFRAME_SEED + k)
    return (
        f"mass={rng.uniform(0.75, 1.3):.2f},arm={rng.uniform(0.75, 1.35):.2f},"
        f"thrust={rng.uniform(0.8, 1.3):.2f},cg={rng.uniform(5, 15):.0f},spread={rng.uniform(0.03, 0.05):.3f}"
    )


def cases(quick: bool) -> list[dict]:
    out = []
    rates = (2,) if quick else RATES
    n_air = 2 if quick else N_AIRFRAMES
    losses = (0.2, 0.45) if quick else LOSSES
    for rate in rates:
        for k in range(n_air):
            flights = [("healthy-a", None, 0.0), ("healthy-b", None, 0.0)]
            flights += [(f"loss-{loss:g}", 1 + (k + i) % 4, loss) for i, loss in enumerate(losses)]
            for j, (kind, motor, loss) in enumerate(flights):
                seed = FLIGHT_SEED + 100 * k + 10 * j + rate
                out.append(
                    {
                        "run": f"{rate}hz-a{k}-{kind}",
                        "rate": rate,
                        "airframe": k,
                        "kind": kind,
                        "motor": motor,
                        "loss": loss,
                        "seed": seed,
                        "spec": airframe(k),
                    }
                )
    return out


def one(case: dict, tmp: str) -> dict:
    r = case["rate"]
    tlog = f"{tmp}/{case['run']}.tlog"
    args = [
        "--fast",
        "--anonymous",
        "--mission",
        "box",
        "--duration",
        str(DURATION_S),
        "--seed",
        str(case["seed"]),
        "--airframe",
        case["spec"],
        "--airframe-seed",
        str(AIRFRAME_SEED + case["airframe"]),
        "--rates",
        f"att={r},pos={r},servo={r}",
        "--tlog",
        tlog,
    ]
    if case["motor"] is not None:
        args += ["--fault", f"{case['motor']}:step:{case['loss']}@0"]
    s, sim_s, replay_s = fly_and_replay(args, tlog)
    motors = s["motors"]
    return {
        **case,
        "verdict": s["verdict"],
        "basis": s.get("health_basis"),
        "balance": s.get("balance"),
        "eff": [m["balance"]["eff"] if m.get("balance") else None for m in motors],
        "se": [m["balance"]["se"] if m.get("balance") else None for m in motors],
        "loe": [m["loe_flight"] for m in motors],
        "flagged": [m["motor"] for m in motors if m["verdict"] in ("warning", "critical")],
        "sim_s": sim_s,
        "replay_s": replay_s,
        "command": "python -m sitl_stub " + " ".join(args[:-2]),
    }


def drift(row: dict, base: dict) -> tuple[list[float], list[float]] | None:
    if None in row["eff"] or None in base["eff"]:
        return None
    eff, b = np.array(row["eff"]), np.array(base["eff"])
    se = np.array([x or 0.0 for x in row["se"]]) / eff
    bse = np.array([x or 0.0 for x in base["se"]]) / b
    r = eff / b
    top = int(np.argmax(r))
    d = 1.0 - r / r[top]
    rel = np.hypot(se, bse)
    return list(map(float, d)), list(map(float, np.hypot(rel, rel[top])))


def smallest(losses, told: dict, false_flags: int) -> float | None:
    """The smallest loss from which on every loss is told (None: not even the largest, or false flags)."""
    if false_flags:
        return None
    best = None
    for loss in sorted(losses, reverse=True):
        if told[loss][0] == told[loss][1]:
            best = loss
        else:
            break
    return best


def balance_loe(row: dict) -> list[float]:
    eff = np.array(row["eff"], dtype=float)
    return list(map(float, 1.0 - eff / eff.max()))


def balance_flagged(row: dict) -> list[int]:
    """The motors one flight's balance alone warns on (the summary's rule: LOE − 2σ ≥ the warning level,
    σ = √(0.15² + SE²)), whatever basis judged the flight (at 4 Hz the filter runs)."""
    from mavhealth.health import HealthConfig
    from mavhealth.steady import AIRFRAME_SIGMA

    if None in row["eff"]:
        return []
    h = HealthConfig()
    loe = balance_loe(row)
    return [i + 1 for i, (v, se) in enumerate(zip(loe, row["se"], strict=True))
            if v - h.sigma_k * float(np.hypot(AIRFRAME_SIGMA, se or 0.0)) >= h.warning]


def fmt(x: float | None) -> str:
    return "—" if x is None else f"{x:.3f}"


def report(rows: list[dict], elapsed: float, quick: bool) -> tuple[list[str], dict]:
    from mavhealth.fleet.drift import DriftSettings

    flag = DriftSettings().flag_loe
    lines = [
        "# Low-rate telemetry: judged on the flight's steady balance",
        "",
        f"`python -m bench.low_rate{' --quick' if quick else ''}` — {len(rows)} simulator flights of "
        f"{DURATION_S} s (box mission, anonymous airframes), {elapsed:.0f} s wall on 2 cores.",
        "",
        "| rate | flights judged on | healthy flights | healthy balance spread (max LOE) | false flags "
        "| per loss: right motor named / flights "
        "| smallest loss told, one flight | false drift (max) | drift error (median, max) "
        f"| smallest loss whose drift − 2 SE ≥ {flag:g} |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    crit = {}
    for rate in sorted({r["rate"] for r in rows}):
        rr = [r for r in rows if r["rate"] == rate]
        for r in rr:
            r["balance_flagged"] = balance_flagged(r)
        healthy = [r for r in rr if r["motor"] is None]
        judged = [r for r in healthy if None not in r["eff"]]
        spread = max((max(balance_loe(r)) for r in judged), default=None)
        false_flags = sum(bool(r["balance_flagged"]) or None in r["eff"] for r in healthy)
        losses = sorted({r["loss"] for r in rr if r["motor"] is not None})
        told = {}
        for loss in losses:
            lr = [r for r in rr if r["loss"] == loss and r["motor"] is not None]
            told[loss] = (sum(r["balance_flagged"] == [r["motor"]] for r in lr), len(lr))
        verdict_bases = sorted({str(r["basis"]) for r in rr})
        # against the airframe's own first healthy flight
        base = {r["airframe"]: r for r in rr if r["kind"] == "healthy-a"}
        false_drift, errs, dtold = [], [], {loss: [0, 0] for loss in losses}
        false_drift_flags = 0
        for r in rr:
            if r["kind"] == "healthy-a":
                continue
            d = drift(r, base[r["airframe"]])
            if d is None:
                continue
            vals, ses = d
            if r["motor"] is None:
                false_drift.append(max(vals))
                false_drift_flags += any(v - 2 * s >= flag for v, s in zip(vals, ses, strict=True))
                continue
            i = r["motor"] - 1
            errs.append(abs(vals[i] - r["loss"]))
            dtold[r["loss"]][1] += 1
            others = [v - 2 * s for j, (v, s) in enumerate(zip(vals, ses, strict=True)) if j != i]
            dtold[r["loss"]][0] += vals[i] - 2 * ses[i] >= flag and max(others) < flag
        per = ", ".join(f"{loss:g}: {a}/{b}" for loss, (a, b) in told.items())
        small1 = smallest(losses, told, false_flags)
        small2 = smallest(losses, {k: tuple(v) for k, v in dtold.items()}, false_drift_flags)
        crit[f"{rate} Hz"] = {
            "healthy_spread": spread,
            "false_flags": false_flags,
            "told": told,
            "smallest_alone": small1,
            "false_drift_max": max(false_drift, default=None),
            "false_drift_flags": false_drift_flags,
            "drift_error_median": float(np.median(errs)) if errs else None,
            "drift_error_max": max(errs, default=None),
            "drift_told": dtold,
            "smallest_with_baseline": small2,
        }
        lines.append(
            f"| {rate} Hz | {', '.join(verdict_bases)} | {len(healthy)} ({len(judged)} with a balance) | "
            f"{fmt(spread)} | {false_flags} | {per} | "
            f"{'none' if small1 is None else f'{small1:g}'} | {fmt(max(false_drift, default=None))} "
            f"({false_drift_flags} over the flag) | {fmt(float(np.median(errs)) if errs else None)}, "
            f"{fmt(max(errs, default=None))} | {'none' if small2 is None else f'{small2:g}'} |"
        )
    lines += [
        "",
        "## Per flight",
        "",
        "| run | verdict | basis | samples | LOE per motor | flagged | command |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        loe = " ".join("—" if x is None else f"{x:.2f}" for x in r["loe"])
        n = (r["balance"] or {}).get("samples")
        fault = "" if r["motor"] is None else f" --fault {r['motor']}:step:{r['loss']}@0"
        lines.append(
            f"| {r['run']} | {r['verdict']} | {r['basis']} | {n} | {loe} | {r['flagged']} | "
            f"`{r['command']}{fault}` |"
        )
    return lines, crit


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__, quick_help="2 airframes at 2 Hz")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    ap.add_argument("--from-results", action="store_true",
                    help="no flights: the tables again from the runs of the results file (same --quick)")
    add_out(ap)
    args = ap.parse_args(argv)
    stem = "low_rate_quick" if args.quick else "low_rate"
    if args.from_results:
        saved = json.loads((args.out / f"{stem}.json").read_text())
        rows, elapsed = saved["runs"], saved["elapsed_s"]
    else:
        t0 = time.perf_counter()
        rows = run_pool(cases(args.quick), one, args.jobs, "low_rate-",
                        lambda r: f"{r['run']}: {r['verdict']} {r['loe']}")
        elapsed = time.perf_counter() - t0
    lines, crit = report(rows, elapsed, args.quick)
    write_results(args.out, stem, {"elapsed_s": round(elapsed, 1), "criteria": crit, "runs": rows}, lines)
    print("\n".join(lines[: lines.index("## Per flight")]))
    print(f"\nwrote {args.out / stem}.md and .json")
    return 0


if __name__ == "__main__":
    start(main)
