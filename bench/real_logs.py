"""Every real log in ../shared/data/real through the replay path, reported as it comes out.

    python bench/real_logs.py      # bench/results/real_logs.{json,md}, ~1 minute

Per log: whether it was refused (and why), the per-motor LOE (median over airborne estimates after
the first 5 s, and the maximum), the alerts, and where the log has ground truth the timing:
ArduPilot SITL motor-off (the SERVOn_FUNCTION change and the first RCOU at the bottom of its range)
and RflyMAD (the fault-injection time in rfly_ctrl_lxl). Propeller-cut flights are also run with the
good-propeller flight of the same manoeuvre as ``--baseline``. Nothing here is tuned to these logs.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from mavhealth.errors import MavhealthError
from mavhealth.events import Estimate
from mavhealth.ingest.records import ParamValue, ServoOutput
from mavhealth.ingest.sources import open_log
from mavhealth.pipeline import HealthMonitor, MonitorConfig
from mavhealth.runner import run

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"
RESULTS = Path(__file__).resolve().parent / "results"


def replay(path: Path, baseline=None) -> dict:
    mon = HealthMonitor(None, MonitorConfig(baseline_loe=baseline))
    src = open_log(path)
    raw, rep, t_air = [], [], {"t": None}
    truth = {"function_change_s": None, "drop_s": None, "first_pwm": None}

    def on_event(ev, m):
        if isinstance(ev, Estimate) and ev.gate == "airborne":
            t_air["t"] = t_air["t"] if t_air["t"] is not None else ev.t_s
            if ev.t_s - t_air["t"] >= 5.0 and m.loe_raw is not None:
                raw.append(m.loe_raw.copy())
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
    out = {"wall_s": round(time.perf_counter() - t0, 2), "estimates": summary["estimates"],
           "notes": summary.get("notes", []), "alerts": summary["alerts"], "vehicle": summary["vehicle"],
           "why_none": mon.why_no_estimate()}
    if raw:
        out["loe_raw_median"] = np.round(np.median(raw, axis=0), 3).tolist()
        out["loe_median"] = np.round(np.median(rep, axis=0), 3).tolist()
        out["loe_max"] = np.round(np.max(rep, axis=0), 3).tolist()
    inj = getattr(getattr(src, "info", None), "fault_injection_s", None)
    if inj is not None:
        out["fault_injection_s"] = inj
    out.update({k: v for k, v in truth.items() if v is not None and k != "first_pwm"})
    return out


def main() -> int:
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
        print(name, {k: v for k, v in r.items() if k not in ("alerts",)}, "alerts", len(r.get("alerts", [])),
              flush=True)
        if "good_prop" in name and "loe_raw_median" in r:
            base["Hover" if "Hover" in name else "Straight"] = r["loe_raw_median"]
    for p in logs:
        name = str(p.relative_to(REAL))
        if "mm_cut" in name:
            b = base.get("Hover" if "Hover" in name else "Straight")
            if b is not None:
                r = replay(p, baseline=tuple(b))
                r["log"] = name + " (baseline: good propeller)"
                rows.append(r)
                print(r["log"], r.get("loe_median"), [(a["motor"], a["level"]) for a in r["alerts"]][:6])
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "real_logs.json").write_text(json.dumps(rows, indent=1, default=float) + "\n")
    lines = ["# Real logs through the replay path", "",
             "Produced by `python bench/real_logs.py`. LOE: median over airborne estimates after 5 s "
             "(raw filter value; reported value in brackets), max of the "
             "reported value. First alert per motor.", "",
             "| log | wall (s) | result | LOE median raw [reported] | LOE max | first alerts | truth |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        if "refused" in r:
            lines.append(f"| {r['log']} | — | refused: {r['refused']} | | | | |")
            continue
        first = {}
        for a in r["alerts"]:
            if a["level"] != "ok" and a["motor"] not in first:
                first[a["motor"]] = f"m{a['motor']} {a['level']} {a['t_s']:.1f}s"
        truth = ", ".join(f"{k} {v:.2f}" for k, v in r.items() if k in ("function_change_s", "drop_s",
                                                                           "fault_injection_s"))
        result = "; ".join(r["notes"]) if r["notes"] else (r["why_none"] or f"{r['estimates']} estimates")
        lines.append(f"| {r['log']} | {r['wall_s']} | {result} | {r.get('loe_raw_median', '—')} "
                     f"[{r.get('loe_median', '—')}] | {r.get('loe_max', '—')} | "
                     f"{'; '.join(first.values()) or 'none'} | {truth} |")
    (RESULTS / "real_logs.md").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
