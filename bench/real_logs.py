"""Every real log in ../shared/data/real through the replay path, reported as it comes out.

    python -m bench.real_logs      # bench/results/real_logs.{json,md} + figures/real_*.png, ~1 minute

Per log: whether it was refused (and why), the health basis used, the per-motor LOE as reported
(median over airborne estimates after the first 5 s, and the maximum) and the filter's raw LOE, the
alerts, and where the log has ground truth the timing: ArduPilot SITL motor-off (the SERVOn_FUNCTION
change and the first RCOU at the bottom of its range) and RflyMAD (the fault-injection time in
rfly_ctrl_lxl). Propeller-cut flights are also run with the good-propeller flight of the same manoeuvre
as ``--baseline`` (no self-calibration then: the steady basis). Per log also the self-calibration's
outcome (``summary["identification"]``: identified or why not, when, the roll/pitch/yaw effectiveness
with its standard error, R² and observability) and the filter's consistency: the median over airborne
filter updates of NIS / (outputs measured at that step), separately for the steps on the fast basis and
on the steady one (a consistent filter gives about 1). The health basis at each alert is recorded. The
issue's acceptance criteria are then evaluated from these rows and listed as met or not. Nothing here is
tuned to these logs.
"""

from __future__ import annotations

import json
import re
import time
import warnings
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from bench._common import REAL_DATA as REAL
from bench._common import RESULTS, parser, start, watched_monitor
from mavhealth.errors import MavhealthError
from mavhealth.events import Alert, Estimate
from mavhealth.ingest.records import ParamValue, ServoOutput
from mavhealth.ingest.sources import open_log
from mavhealth.pipeline import HealthMonitor, MonitorConfig
from mavhealth.runner import baseline_from_log, run
from mavhealth.steady import AIRFRAME_SIGMA, STEADY_WINDOW_S


def replay(path: Path, baseline=None, window_s: float = STEADY_WINDOW_S) -> dict:
    src = open_log(path)
    raw, rep, t_air = [], [], {"t": None}
    trace = []  # t, reported LOE, raw LOE (airborne)
    steady = []  # reported LOE once the steady window is full
    truth = {"function_change_s": None, "drop_s": None}

    nis = []  # (t, NIS / outputs measured, basis) per airborne filter update
    alert_basis = {}  # id(Alert) -> the basis before the step that raised it
    alerts_seen = []  # (t, motor, level, basis) of every alert handed out

    def observed_step(step, st):
        f0 = mon.estimator.filter
        n0, b0 = (f0.steps if f0 is not None else None), mon.basis
        events = step(st)
        f1 = mon.estimator.filter
        # a filter update happened (not a (re)start, a divergence or a new filter on the identified model)
        if mon.gate_state == "airborne" and f1 is not None and f1 is f0 and f1.steps == n0 + 1:
            nis.append((st.t_s, float(f1.nis) / max(int(st.mask.sum()), 1), mon.basis))
        for ev in events:
            if isinstance(ev, Alert):
                alert_basis[id(ev)] = b0  # the identification comes after the step's judgement
        return events

    mon = watched_monitor(observed_step, None, MonitorConfig(baseline=baseline, steady_window_s=window_s))

    def on_event(ev, m):
        if isinstance(ev, Alert):
            alerts_seen.append((ev.t_s, ev.motor, ev.level, alert_basis.pop(id(ev), m.basis)))
        if isinstance(ev, Estimate) and ev.gate == "airborne" and m.loe_raw is not None:
            trace.append((ev.t_s, np.asarray(ev.loe), np.array(m.loe_raw)))
            if m.steady_raw is not None:
                steady.append(np.asarray(ev.loe))
            t_air["t"] = t_air["t"] if t_air["t"] is not None else ev.t_s
            if ev.t_s - t_air["t"] >= 5.0:
                raw.append(np.array(m.loe_raw))
                rep.append(np.asarray(ev.loe))

    def on_record(rec, m):
        if isinstance(rec, ParamValue) and rec.name == "SERVO1_FUNCTION" and rec.value != 33 \
                and truth["function_change_s"] is None and m.t_s is not None:
            truth["function_change_s"] = m.t_s
        changed = truth["function_change_s"] is not None
        if isinstance(rec, ServoOutput) and changed and truth["drop_s"] is None and rec.pwm_us[0] <= 1000:
            truth["drop_s"] = rec.t_boot_us / 1e6

    t0 = time.perf_counter()
    summary = run(src, mon, lambda m: [], str(path), on_event=on_event, on_record=on_record)
    out = {"wall_s": round(time.perf_counter() - t0, 2), "size_mb": round(path.stat().st_size / 1e6, 2),
           "estimates": summary["estimates"], "basis": mon.basis, "notes": summary.get("notes", []),
           "alerts": summary["alerts"], "vehicle": summary["vehicle"], "why_none": mon.why_no_estimate(),
           "health_basis": summary.get("health_basis"), "flight_verdict": summary.get("verdict"),
           "balance": summary.get("balance"),
           "balance_loe": [(m.get("balance") or {}).get("loe") for m in summary.get("motors", [])]}
    with warnings.catch_warnings():  # a motor never judged has an all-NaN column: NaN, said as null
        warnings.simplefilter("ignore", RuntimeWarning)
        if raw:
            out["loe_raw_median"] = _list(np.median(raw, axis=0))
            out["loe_median"] = _list(np.nanmedian(rep, axis=0))
            out["loe_max"] = _list(np.nanmax(rep, axis=0))
        if steady:
            out["steady_min"] = _list(np.nanmin(steady, axis=0))
            out["steady_max"] = _list(np.nanmax(steady, axis=0))
    out["verdict"] = summary.get("verdict")
    out["judged_s"], out["airborne_s"] = summary.get("judged_s"), summary.get("airborne_s")
    out["loe_flight"] = [m.get("loe_flight") for m in summary["motors"]]
    out["motor_verdicts"] = [m.get("verdict") for m in summary["motors"]]
    if mon.basis == "steady":
        sigma = np.asarray(baseline.sigma) if baseline is not None else np.full(len(summary["motors"]),
                                                                                 AIRFRAME_SIGMA)
        out["warning_bar"] = np.round(mon.cfg.health.warning + mon.cfg.health.sigma_k * sigma, 3).tolist()
    for a in out["alerts"]:  # the health basis when it was raised
        a["basis"] = next((b for t, mo, lv, b in alerts_seen
                           if mo == a["motor"] and lv == a["level"] and abs(t - a["t_s"]) < 1e-3), None)
    out["health_basis"] = summary.get("health_basis")
    out["identification"] = summary.get("identification")
    if out["identification"] is None:
        profile = mon.vehicle.profile
        out["identification_not_tried"] = (
            "a baseline is given: steady basis" if baseline is not None
            else "never airborne with a profile" if profile is None
            else "the stream is too slow for the filter: judged on the balance" if mon.low_rate
            else f"the profile is not from the log ({profile.source}): nothing to identify")
    for basis in ("fast", "steady"):
        v = [x for _, x, b in nis if b == basis]
        out[f"nis_m_{basis}"] = round(float(np.median(v)), 3) if v else None
        out[f"nis_m_{basis}_steps"] = len(v)
    inj = getattr(getattr(src, "info", None), "fault_injection_s", None)
    if inj is not None:
        out["fault_injection_s"] = inj
    out.update({k: v for k, v in truth.items() if v is not None})
    out["_trace"] = trace
    return out


def _list(a) -> list:
    """Rounded to 3 decimals, NaN (a motor never judged) as None."""
    return [None if not np.isfinite(v) else round(float(v), 3) for v in a]


def figure(r: dict, folder: Path) -> str | None:
    """LOE over time (reported: solid; the filter's raw step-by-step LOE: faint), alerts and truth."""
    trace = r.get("_trace")
    if not trace:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.array([x[0] for x in trace])
    rep = np.array([x[1] for x in trace])
    raw = np.array([x[2] for x in trace])
    fig, ax = plt.subplots(figsize=(10, 4))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for m in range(rep.shape[1]):
        c = colours[m % len(colours)]
        ax.plot(t, raw[:, m], color=c, lw=0.6, alpha=0.35)
        ax.plot(t, rep[:, m], color=c, lw=1.5, label=f"motor {m + 1}")
    for a in r["alerts"]:
        if a["level"] != "ok":
            ax.axvline(a["t_s"], color="red" if a["level"] == "critical" else "orange", lw=0.8)
            ax.text(a["t_s"], 1.02, str(a["motor"]), fontsize=7, ha="center")
    for k in ("function_change_s", "drop_s", "fault_injection_s"):
        if k in r:
            ax.axvline(r[k], color="k", ls="--", lw=0.8)
    ax.set_ylim(-0.55, 1.08)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("LOE")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=3)
    ax.set_title(f"{r['log']} ({r['basis']} basis)", fontsize=9)
    fig.tight_layout()
    folder.mkdir(parents=True, exist_ok=True)
    stem = re.sub(r"[^A-Za-z0-9]+", "_", r["log"].split(" (")[0]).strip("_")[:70]
    name = f"real_{stem}{'_vs_baseline' if r['log'].endswith('(baseline: good propeller)') else ''}.png"
    fig.savefig(folder / name, dpi=70)
    plt.close(fig)
    return name


def _named(r: dict) -> list[dict]:
    return [a for a in r.get("alerts", []) if a["level"] != "ok"]


def _firsts(r: dict) -> list[dict]:
    """The first warning or critical of each motor, in time order."""
    seen = {}
    for a in _named(r):
        seen.setdefault(a["motor"], a)
    return list(seen.values())


def _warned(r: dict) -> tuple[list[int], str]:
    """The motors warned or worse in a row, and that in words with each motor's first alert."""
    motors = sorted({a["motor"] for a in _named(r)})
    at = ", ".join(f"m{a['motor']} {a['level']} {a['t_s']:.1f} s on {a.get('basis')}" for a in _firsts(r))
    return motors, f"motors warned {motors}{f' (first: {at})' if at else ''}"


def _identified(r: dict) -> bool:
    return bool((r.get("identification") or {}).get("ok"))


def _ident(r: dict, short: bool = False) -> str:
    """The self-calibration's outcome in words: when and from how long, or why not."""
    i = r.get("identification")
    if i is None:
        return f"not tried ({r.get('identification_not_tried', r.get('refused', '?'))})"
    if i.get("ok"):
        span = i["to_s"] - i["from_s"]
        at = f"identified at {i['to_s']:.1f} s"
        return at if short else f"{at} from {span:.1f} s ({i['from_s']:.1f}–{i['to_s']:.1f} s)"
    return f"not identified ({_why_not(i, short)})"


def _why_not(i: dict, short: bool = False) -> str:
    """Why the vehicle was not identified; unless ``short``, what the last attempt found observable."""
    axes = i.get("axes") or {}
    weak = [a for a, f in axes.items() if not f["observable"]]
    last = f"; the last fit ({i['from_s']:.1f}–{i['to_s']:.1f} s): " + (
        f"{', '.join(weak)} not observable" if weak else "every axis observable") \
        if axes and not short and "observable" not in (i.get("why") or "") else ""
    return f"{i.get('why')}{last}"


def _basis(r: dict) -> str:
    """The basis the flight ended on, and since when."""
    b = r.get("health_basis") or r.get("basis") or "—"
    return f"fast from {r['identification']['to_s']:.1f} s" if b == "fast" and _identified(r) else b


def _nis(v) -> str:
    return "—" if v is None else f"{v:.3g}"


def criteria(rows: list[dict]) -> list[tuple[str, bool, str]]:
    """The issue's acceptance criteria, from the rows: (criterion, met, what was measured)."""
    by = {r["log"]: r for r in rows}
    out = []

    def find(pattern: str, base: bool = False) -> dict | None:
        for name, r in by.items():
            if pattern in name and (name.endswith("(baseline: good propeller)") == base):
                return r
        return None

    healthy = ["Hover_good_prop", "Straight_line_good_prop", "erlebrain", "pxf_copter_09-10-2014",
               "pxf_copter_14-11-2014", "pyulog_sample"]
    counts = {h: len(_named(find(h))) if "refused" not in find(h) else "refused" for h in healthy if find(h)}
    out.append(("healthy flights (incl. the 2014 Erle logs): they decode and raise no alert at all",
                all(v == 0 for v in counts.values()) and len(counts) == len(healthy),
                ", ".join(f"{k} {v} ({find(k).get('verdict')}, judged {find(k).get('judged_s')} s of "
                          f"{find(k).get('airborne_s')} s, {_basis(find(k))})" for k, v in counts.items())))
    cells, good = [], len(counts) == len(healthy)
    for h in healthy:
        r = find(h)
        if r is None or "refused" in r:
            cells.append(f"{h} {'absent' if r is None else 'refused'}")
            good = False
        elif not _identified(r):
            cells.append(f"{h} {_ident(r)}")
            good = False
        else:
            v = r.get("nis_m_fast")
            good = good and v is not None and 0.5 <= v <= 2.0
            cells.append(f"{h} {_nis(v)} ({r.get('nis_m_fast_steps')} steps; {_ident(r, short=True)}; "
                         f"steady before: {_nis(r.get('nis_m_steady'))})")
    out.append(("healthy flights: median NIS/m on the fast basis after identification (the filter "
                "consistent), target 0.5–2", good, "; ".join(cells)))
    for man in ("Hover", "Straight_line"):
        med = {c: find(f"{man}_{c}") for c in ("good_prop", "20_mm", "25_mm")}
        if not all(med.values()):
            continue
        if any("loe_median" not in med[c] for c in med):
            out.append((f"{man}: the good, 20 and 25 mm flights give estimates", False,
                        ", ".join(f"{c} {med[c].get('refused') or med[c].get('why_none')}" for c in med)))
            continue
        # without a baseline each flight is judged on its own: on the fast basis once the vehicle is
        # identified from it (a cut present from take-off is then calibrated in), else the steady one
        bases = "bases: " + ", ".join(f"{c} {_basis(med[c])}" for c in med)
        m1 = [med[c]["loe_median"][0] for c in ("good_prop", "20_mm", "25_mm")]
        highest = all(int(np.nanargmax(np.array(med[c]["loe_median"], dtype=float))) == 0
                      for c in ("20_mm", "25_mm"))
        out.append((f"{man}: motor 1 highest reported LOE on the 20 and 25 mm flights (no baseline: fast "
                    "basis once self-calibrated, a cut present from take-off calibrated in)", highest,
                    "; ".join(f"{c} {med[c]['loe_median']}" for c in ("20_mm", "25_mm")) + f"; {bases}"))
        raw1 = " < ".join(f"{med[c]['loe_raw_median'][0]:.3f}" for c in ("good_prop", "20_mm", "25_mm"))
        out.append((f"{man}: motor 1 reported LOE good < 20 mm < 25 mm (no baseline)",
                    m1[0] < m1[1] < m1[2], f"{m1[0]:.3f} < {m1[1]:.3f} < {m1[2]:.3f} (raw {raw1})"))
        f1 = [med[c]["loe_flight"][0] for c in ("good_prop", "20_mm", "25_mm")]
        ordered = None not in f1 and f1[0] < f1[1] < f1[2]
        out.append((f"{man}: motor 1 loe_flight (the summary's per-flight health) good < 20 mm < 25 mm "
                    "(no baseline)", ordered, " < ".join("—" if v is None else f"{v:.3f}" for v in f1)))
        r = med["25_mm"]
        motors, text = _warned(r)
        out.append((f"{man} 25 mm without a baseline (self-calibrated): a warning on motor 1 and on no "
                    "other motor", motors == [1], f"{text}; {_ident(r)}"))
        b = find(f"{man}_25_mm", base=True)
        if b:
            motors, text = _warned(b)
            out.append((f"{man} 25 mm with --baseline (steady basis, no self-calibration): a warning on "
                        "motor 1 and on no other motor", motors == [1], text))
    for log in ("quad-x_m1", "hexa-x_m1"):
        r = find(log)
        if r and "drop_s" in r:
            named = _named(r)
            first = named[0] if named else None
            ok = bool(first) and first["motor"] == 1 \
                and r["function_change_s"] <= first["t_s"] <= r["drop_s"] + 1.0
            seen = f"first {first['motor']} at {first['t_s']:.2f}" if first else "none named"
            out.append((f"SITL {log}: motor 1 named after the change, within 1.0 s of the drop, none before",
                        ok, f"{seen}; change {r['function_change_s']:.2f}, drop {r['drop_s']:.2f}"))
    for log in ("TestCase_1_1000000000", "TestCase_1_2000000000"):
        r = find(log)
        if r and "fault_injection_s" in r:
            named = _named(r)
            first = named[0] if named else None
            inj = r["fault_injection_s"]
            ok = bool(first) and first["motor"] == 1 and inj <= first["t_s"] <= inj + 1.0
            seen = (f"first motor {first['motor'] if first else None}, "
                    f"{(first['t_s'] - inj) if first else float('nan'):+.2f} s")
            out.append((f"RflyMAD {log}: motor 1 named within 1.0 s of the injection, none before", ok,
                        seen + (f" on the {first.get('basis')} basis" if first else "")))
            right = next((a for a in named if a["motor"] == 1), None)
            i = r.get("identification") or {}
            before = bool(i.get("ok")) and i["to_s"] <= inj
            fast = ok and right is first and right.get("basis") == "fast"
            if not before:
                when = f"identified at {i['to_s']:.1f} s, after it" if i.get("ok") else _why_not(i)
                why = f"not met: not identified before the injection at {inj:.1f} s ({when})" if i \
                    else f"not met: {_ident(r)}"
            else:
                why = f"{_ident(r, short=True)}, injection at {inj:.1f} s"
            on = f"motor 1 first at {right['t_s'] - inj:+.2f} s on the {right.get('basis')} basis" if right \
                else "motor 1 never named"
            out.append((f"RflyMAD {log}: motor 1 named within 1.0 s of the injection on the fast basis "
                        "(self-calibrated before it), none before", fast and before,
                        f"{why}; {on}" + ("" if right is first else f"; {seen}")))
    r = find("mission1")
    if r:  # a ground station's 1-2 Hz telemetry: too slow for the filter, judged on its balance
        b = r.get("balance") or {}
        ok = r.get("health_basis") == "balance" and r.get("flight_verdict") != "not judged" and not _named(r)
        out.append(("mission1 (1-2 Hz telemetry): judged on the flight's steady balance, a verdict, "
                    "no alert", ok,
                    f"{r.get('flight_verdict')}; {b.get('samples')} samples at {b.get('rate_hz')} Hz over "
                    f"{b.get('span_s')} s; balance LOE per motor {r.get('balance_loe')}"))
    r = find("UAVLogViewer_vtol")
    if r:
        msg = r.get("refused") or "; ".join(r.get("notes", []))
        out.append(("UAVLogViewer_vtol: a clear message, no numbers",
                    ("refused" in r or r.get("estimates") == 0) and bool(msg), msg[:90]))
    bins = [r for r in rows if r["log"].lower().endswith(".bin") and "wall_s" in r
            and not r["log"].endswith(")")]
    if bins:
        big = max(bins, key=lambda r: r["size_mb"])
        slow = max(bins, key=lambda r: r["wall_s"])
        out.append(("replay of a 2 MB .bin under 10 s", slow["wall_s"] < 10.0,
                    f"largest .bin {big['size_mb']} MB in {big['wall_s']} s; slowest {slow['log']} "
                    f"({slow['size_mb']} MB) in {slow['wall_s']} s"))
    return out


def sensitivity(logs: list[Path]) -> list[dict]:
    """The prop-cut flights against their baselines with other windows and the other σ rule: which
    motors are warned (the criterion: motor 1 alone on the 25 mm flights)."""
    out = []
    for window_s in (10.0, 15.0, 20.0):
        for spread in ("rms", "std"):
            out += _sensitivity_run(logs, window_s, spread)
    return out


def _sensitivity_run(logs: list[Path], window_s: float, spread: str) -> list[dict]:
    out, bases = [], {}
    for p in logs:
        if "good_prop" in p.name:
            mon = HealthMonitor(None, MonitorConfig(health_basis="steady", steady_window_s=window_s))
            bases["Hover" if "Hover" in p.name else "Straight"] = baseline_from_log(
                open_log(p), mon, p.name, spread=spread)
    for p in logs:
        if "_20_mm" in p.name or "_25_mm" in p.name:
            r = replay(p, bases["Hover" if "Hover" in p.name else "Straight"], window_s)
            out.append({"window_s": window_s, "sigma": spread, "log": p.name,
                        "motors_warned": sorted({a["motor"] for a in _named(r)})})
            print(out[-1], flush=True)
    return out


def main(argv: list[str] | None = None) -> int:
    parser(__doc__, quick=False).parse_args(argv)  # no options: --help
    threadpool_limits(1)
    logs = sorted(p for p in REAL.rglob("*") if p.suffix.lower() in (".bin", ".ulg", ".tlog"))
    rows, base = [], {}
    for p in logs:
        name = str(p.relative_to(REAL))
        try:
            r = replay(p)
        except MavhealthError as exc:
            r = {"refused": str(exc)}
        r["log"] = name
        rows.append(r)
        print(name, {k: v for k, v in r.items() if k not in ("alerts", "_trace", "notes")},
              "alerts", len(r.get("alerts", [])), flush=True)
        if "good_prop" in name and "loe_raw_median" in r:
            steady = HealthMonitor(None, MonitorConfig(health_basis="steady"))
            b = baseline_from_log(open_log(p), steady, name)
            base["Hover" if "Hover" in name else "Straight"] = b
            r["baseline"] = {"loe": b.loe, "sigma": b.sigma, "windows": b.windows}
    for p in logs:
        name = str(p.relative_to(REAL))
        if "mm_cut" in name:
            b = base.get("Hover" if "Hover" in name else "Straight")
            if b is not None:
                r = replay(p, baseline=b)
                r["log"] = name + " (baseline: good propeller)"
                rows.append(r)
                print(r["log"], r.get("loe_median"), [(a["motor"], a["level"]) for a in r["alerts"]][:6])
    sens = sensitivity(logs)
    figs = RESULTS / "figures"
    for r in rows:
        f = figure(r, figs)
        if f:
            r["figure"] = f"figures/{f}"
        r.pop("_trace", None)
    checks = criteria(rows)
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "real_logs.json").write_text(json.dumps({"rows": rows, "criteria": [
        {"criterion": c, "met": m, "measured": v} for c, m, v in checks], "sensitivity": sens},
        indent=1, default=float) + "\n")
    lines = ["# Real logs through the replay path", "",
             "Produced by `python -m bench.real_logs`. LOE: median over airborne estimates after the "
             "first 5 s, as reported (fast basis: the filter's estimate, once the vehicle is identified "
             "from its own flight; steady basis: the 10 s median made relative to the baseline "
             "and the strongest motor), the filter's raw step-by-step value after it, and the "
             "maximum reported. First warning or critical per motor, with the health basis it was "
             "raised on. Without `--baseline` a flight is self-calibrated: what changes after the "
             "identification is what is detected, so a cut present from take-off is calibrated in; with "
             "`--baseline` the steady basis is used. Figures: LOE over time per log "
             "in `figures/real_*.png`.", "",
             "## The issue's criteria", "", "| criterion | met | measured |", "|---|---|---|"]
    for c, m, v in checks:
        lines.append(f"| {c} | {'yes' if m else '**no**'} | {v} |")
    lines += ["", "## Sensitivity: the prop-cut flights against their baselines with other settings", "",
              "Default: 10 s window, σ the RMS of the baseline's own estimates (first row). Motors warned:",
              "",
              "| window (s) | σ rule | " + " | ".join(sorted({x["log"][:24] for x in sens})) + " |",
              "|---|---|" + "---|" * len({x["log"] for x in sens})]
    for key in dict.fromkeys((x["window_s"], x["sigma"]) for x in sens):
        cells = {x["log"][:24]: x["motors_warned"] for x in sens if (x["window_s"], x["sigma"]) == key}
        lines.append(f"| {key[0]:g} | {key[1]} | " + " | ".join(str(cells[k]) for k in sorted(cells)) + " |")
    lines += ["", "## Self-calibration and the filter's consistency", "",
              "The vehicle identified from its own flight (`summary[\"identification\"]`): when (the end of "
              "the data fitted) and from how long, or why not (with the last attempt's data); per axis the "
              "effectiveness (rad/s² per unit) "
              "± its standard error, the fit's R², and whether it is observable (else the log's assumed "
              "value is kept). NIS/m: the median over airborne filter updates of NIS / outputs measured at "
              "the step (a consistent filter: about 1), on the fast basis (after identification, or a "
              "known profile) and on the steady one (before it, or without it); steps in brackets.", "",
              "| log | outcome | data fitted (s) | steps @ Hz | τ (ms) | K/m | roll | pitch | yaw "
              "| NIS/m fast | NIS/m steady |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if "refused" in r:
            continue
        i = r.get("identification") or {}
        axes = i.get("axes") or {}

        def axis(a, axes=axes):
            f = axes.get(a)
            if not f:
                return "—"
            return (f"{f['gain']:.4g} ± {f['gain_se']:.2g} (R² {f['r2']:.2f}"
                    f"{'' if f['observable'] else ', not observable'})")

        span = f"{i['from_s']:.1f}–{i['to_s']:.1f}" if i.get("from_s") is not None \
            and i.get("to_s") is not None else "—"
        tau = "—" if i.get("tau_s") is None else f"{1000 * i['tau_s']:.0f}"
        lines.append(f"| {r['log']} | {_ident(r)} | {span} | {i.get('samples', '—')} @ "
                     f"{i.get('rate_hz', '—')} | "
                     f"{tau} | {_nis(i.get('k_over_m'))} | {axis('roll')} | {axis('pitch')} | "
                     f"{axis('yaw')} | "
                     f"{_nis(r.get('nis_m_fast'))} ({r.get('nis_m_fast_steps', 0)}) | "
                     f"{_nis(r.get('nis_m_steady'))} ({r.get('nis_m_steady_steps', 0)}) |")
    lines += ["", "## Per log", "",
              "| log | wall (s) | result | verdict (judged / airborne s) | loe_flight | basis "
              "| identified (s) / NIS/m fast / NIS/m steady "
              "| LOE median reported / raw | LOE max | steady min … max | warning bar | first alerts (basis) "
              "| truth |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if "refused" in r:
            lines.append(f"| {r['log']} | — | refused: {r['refused']} | | | | | | | | | | |")
            continue
        first = {}
        for a in _named(r):
            if a["motor"] not in first:
                first[a["motor"]] = f"m{a['motor']} {a['level']} {a['t_s']:.2f}s ({a.get('basis')})"
        i = r.get("identification") or {}
        ident = f"{i['to_s']:.1f}" if i.get("ok") else ("no" if i else "not tried")
        truth = ", ".join(f"{k} {v:.2f}" for k, v in r.items() if k in ("function_change_s", "drop_s",
                                                                           "fault_injection_s"))
        slow = [n for n in r["notes"] if "Hz" in n and not n.startswith(("vehicle identified",
                                                                           "vehicle not identified"))]
        result = slow[0] if slow else (r["why_none"] or f"{r['estimates']} estimates")
        lines.append(f"| {r['log']} | {r['wall_s']} | {result} | {r.get('verdict')} ({r.get('judged_s')} / "
                     f"{r.get('airborne_s')}) | {r.get('loe_flight')} | {r['basis'] or '—'} | "
                     f"{ident} / {_nis(r.get('nis_m_fast'))} / {_nis(r.get('nis_m_steady'))} | "
                     f"{r.get('loe_median', '—')} / {r.get('loe_raw_median', '—')} | "
                     f"{r.get('loe_max', '—')} | {r.get('steady_min', '—')} … {r.get('steady_max', '—')} | "
                     f"{r.get('warning_bar', '—')} | "
                     f"{'; '.join(first.values()) or 'none'} | {truth} |")
    (RESULTS / "real_logs.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines[:lines.index("## Per log")]))
    return 0


if __name__ == "__main__":
    start(main)
