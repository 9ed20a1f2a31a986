"""Fleet acceptance: many simulator vehicles' logs replayed on Dask into one history, and their drift.

    python -m bench.fleet                       # 10 vehicles x 20 flights (200 tlogs), 1 and 2 workers
    python -m bench.fleet --quick               # 3 vehicles x 4-8 flights, 1 worker (< 3 min on 2 cores)
    python -m bench.fleet --workers-list 1,2 --work /tmp/fleet --keep

1. **Logs.** Each vehicle is anonymous (``--anonymous``: ordinary ArduCopter parameters only, so
   mavhealth builds the profile from the log and identifies the vehicle from its own flight), flies its
   own airframe (``--airframe``, drawn from the vehicle's seed as ``bench.unknown_airframe``'s are
   chosen: mass, arm, thrust and lag 20–40 % and inertia 25–65 % away from the nominal quad, a CG offset,
   a motor-to-motor spread; one airframe per vehicle over its flights: ``--airframe-seed``) and announces
   its own board id (``--board-uid``, so the fleet keys it ``uid:…``). Every flight has its own seed, a
   mission (hover or box, 60 s) and the stream rates a GCS link records by default; flight k of a vehicle
   is stamped a day after flight k−1 (``--tlog-epoch``), and its log is ``logs/<vehicle>/<k, 8 digits>.tlog``
   (as ArduPilot numbers its logs) under a work folder outside the repository (a temporary one unless
   ``--work``). Vehicles: *healthy* (every flight healthy), *one-fault* (one flight has a 0.4 step on one
   motor 40 s in, ``M:step:0.4@40``; the others are healthy) and *degrading* (one motor loses a little
   more every flight: flight k flies ``M:step:L_k@0`` with ``L_k = 0.03 (k − k0)`` after the onset k0, so
   its LOE reaches 0.15 at flight k0 + 5). ``manifest.json`` in the work folder has every flight's truth.
2. **Batches.** ``mavhealth.fleet.batch.run_batch([logs], db, workers=N)`` for each N of
   ``--workers-list``, each into a fresh DuckDB file, timed (logs per minute, the speed-up). The
   histories must be identical (every table, less the run-to-run columns ``history.RUN_TO_RUN``), and the
   stored summary of a sample of flights (all in ``--quick``) equal to ``mavhealth.fleet.work.replay_log``
   of that file called in this process. In the full run those single replays run after the batches; in
   ``--quick`` they run in this process *beside* the one-worker batch (on the core it leaves idle), so
   the quick throughput is indicative only.
3. **Drift** (``mavhealth.fleet.drift.vehicle_drift`` on the history): every degrading motor flagged on
   the right vehicle and motor, after its onset and within 5 flights of its LOE reaching 0.15; no flag
   on any other motor of any vehicle (a one-fault vehicle's fault is a per-flight verdict, not a drift:
   what the drift says about it is reported).

Writes ``bench/results/fleet.json`` and ``fleet.md`` (``fleet_quick.*`` with ``--quick``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import io
import json
import math
import os
import platform
import shlex
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path

from bench._common import add_out, parser, run_pool, start, write_results

NOMINAL_LAG_S = 0.03
DURATION_S = 60.0
FAULT_AT_S = 40.0
FAULT_LOE = 0.4
DEGRADE_PER_FLIGHT = 0.03
DRIFT_TRUE_LOE = 0.15  # the true LOE a degrading motor must be flagged soon after reaching
FLAG_WITHIN = 5  # flights after the true LOE reaches DRIFT_TRUE_LOE
DAY_S = 86400
EPOCH0_S = 1_700_000_000  # the simulator's default tlog epoch: 2023-11-14T22:13:20Z
MIN_SPEEDUP = 1.5  # 2 workers on 2 cores
SAMPLE_FULL = 24  # flights replayed once more in this process (full run)
VEHICLE_SEED0 = 7100
FLIGHT_SEED0 = 71000

# (name, kind, motor, onset k0 or the faulty flight, flights)
FULL_PLAN = [
    ("healthy-a", "healthy", None, None, 20),
    ("healthy-b", "healthy", None, None, 20),
    ("healthy-c", "healthy", None, None, 20),
    ("healthy-d", "healthy", None, None, 20),
    ("onefault-m2", "one-fault", 2, 9, 20),
    ("onefault-m3", "one-fault", 3, 14, 20),
    ("degrading-m1", "degrading", 1, 5, 20),
    ("degrading-m2", "degrading", 2, 7, 20),
    ("degrading-m3", "degrading", 3, 6, 20),
    ("degrading-m4", "degrading", 4, 8, 20),
]
QUICK_PLAN = [  # the drift's baseline is a vehicle's first 3 healthy flights: onsets and faults after them
    ("healthy-a", "healthy", None, None, 4),
    ("onefault-m3", "one-fault", 3, 4, 4),
    ("degrading-m2", "degrading", 2, 3, 8),  # its LOE reaches 0.15 in its last flight
]


# --- the vehicles and their flights ---------------------------------------------------------------------
def _signed(rng, lo: float, hi: float) -> float:
    """A relative offset of size in [lo, hi] with a random sign."""
    return float(rng.choice((-1.0, 1.0)) * rng.uniform(lo, hi))


def draw_airframe(seed: int) -> str:
    """An ``--airframe`` spec drawn from ``seed``: the ranges of ``bench.unknown_airframe``'s airframes
    (mass, arm, thrust, yaw and lag 20–40 % off the nominal quad, inertia 25–65 %, a CG offset of
    5–15 mm, a 3–5 % motor spread, a command delay, a drag factor), thrust following mass so that it
    hovers; redrawn until the simulator accepts it."""
    import numpy as np

    from sitl_stub import parse_airframe, quad_x

    rng = np.random.default_rng(seed)
    while True:
        mass = 1.0 + _signed(rng, 0.2, 0.4)
        inertia = 1.0 + _signed(rng, 0.25, 0.65)
        arm = 1.0 + _signed(rng, 0.2, 0.35)
        thrust = 1.0 + (mass - 1.0) * float(rng.uniform(0.7, 1.1))  # heavier vehicles carry bigger motors
        if abs(thrust - 1.0) < 0.2:
            thrust = 1.0 + math.copysign(0.2, mass - 1.0)
        yaw = 1.0 + _signed(rng, 0.2, 0.35)
        lag = NOMINAL_LAG_S * (1.0 + _signed(rng, 0.2, 0.4))
        spec = (f"mass={mass:.2f},inertia={inertia:.2f},arm={arm:.2f},thrust={thrust:.2f},yaw={yaw:.2f},"
                f"lag={lag:.3f},delay={rng.uniform(0.02, 0.04):.3f},cg={rng.uniform(5, 15):.0f},"
                f"spread={rng.uniform(0.03, 0.05):.3f},drag={rng.uniform(0.7, 1.5):.2f}")
        try:
            parse_airframe(spec).realise(quad_x(), seed)
        except ValueError:
            continue
        return spec


def board_uid(name: str) -> str:
    """The vehicle's board id: 24 hex digits from its name (as the banner prints an MCU id)."""
    return hashlib.sha256(f"mavhealth fleet bench {name}".encode()).hexdigest()[:24].upper()


def truth_loe(kind: str, motor: int | None, k0: int | None, k: int) -> float:
    """The true LOE of the vehicle's faulted motor in flight ``k`` (at its end)."""
    if kind == "degrading":
        return round(max(0.0, DEGRADE_PER_FLIGHT * (k - k0)), 6)
    if kind == "one-fault":
        return FAULT_LOE if k == k0 else 0.0
    return 0.0


def plan(quick: bool, work: Path) -> tuple[list[dict], list[dict]]:
    """(vehicles, flights) of the bench; every flight a case of :func:`bench._common.run_pool`."""
    vehicles, flights = [], []
    for i, (name, kind, motor, k0, n) in enumerate(QUICK_PLAN if quick else FULL_PLAN):
        seed = VEHICLE_SEED0 + i
        uid = board_uid(name)
        v = {"vehicle": name, "kind": kind, "motor": motor, "onset_or_fault_flight": k0, "flights": n,
             "seed": seed, "airframe": draw_airframe(seed), "board_uid": uid,
             "board_line": f"sitl_stub {uid[:8]} {uid[8:16]} {uid[16:]}"}
        if kind == "degrading":
            v["true_crossing_flight"] = next(k for k in range(1, 1000)
                                             if truth_loe(kind, motor, k0, k) >= DRIFT_TRUE_LOE - 1e-9)
        vehicles.append(v)
        for k in range(1, n + 1):
            fseed = FLIGHT_SEED0 + 100 * i + k
            loe = truth_loe(kind, motor, k0, k)
            fault = None
            if kind == "degrading" and loe > 0:
                fault = f"{motor}:step:{loe:g}@0"
            elif kind == "one-fault" and k == k0:
                fault = f"{motor}:step:{FAULT_LOE:g}@{FAULT_AT_S:g}"
            truth = [0.0] * 4
            if motor is not None:
                truth[motor - 1] = loe
            tlog = work / "logs" / name / f"{k:08d}.tlog"
            flights.append({"run": f"{name}/{k}", "vehicle": name, "kind": kind, "flight": k, "seed": fseed,
                            "mission": ("box", "hover")[fseed % 2], "duration_s": DURATION_S, "fault": fault,
                            "truth_motor": motor if loe > 0 else None, "truth_loe": truth,
                            "epoch_s": EPOCH0_S + k * DAY_S + i * 3600, "tlog": str(tlog),
                            "airframe": v["airframe"], "airframe_seed": seed, "board_uid": uid})
    return vehicles, flights


def sim_args(f: dict) -> list[str]:
    args = ["--fast", "--anonymous", "--tlog", f["tlog"], "--mission", f["mission"], "--duration",
            f"{f['duration_s']:g}", "--seed", str(f["seed"]), "--airframe", f["airframe"],
            "--airframe-seed", str(f["airframe_seed"]), "--board-uid", f["board_uid"],
            "--tlog-epoch", str(f["epoch_s"])]
    return args + (["--fault", f["fault"]] if f["fault"] else [])


def fly(f: dict, _tmp: str) -> dict:
    from sitl_stub.__main__ import main as sim_main

    Path(f["tlog"]).parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    rc = sim_main([*sim_args(f), "-q"])
    if rc != 0:
        raise RuntimeError(f"{f['run']}: the simulator exited with {rc}: python -m sitl_stub "
                           + shlex.join(sim_args(f)))
    return {**f, "sim_s": round(time.perf_counter() - t0, 2), "bytes": Path(f["tlog"]).stat().st_size}


# --- the histories ---------------------------------------------------------------------------------------
def _differences(a: dict, b: dict) -> list[str]:
    out = []
    for table in a:
        ra, rb = a[table], b.get(table)
        if ra != rb:
            n = 0 if rb is None else sum(x != y for x, y in zip(ra, rb, strict=False))
            out.append(f"{table}: {len(ra)} vs {len(rb or [])} rows, {n} differ")
    return out


class _Tee(io.StringIO):
    """run_batch's stderr (its progress, a line per file): kept, and shown as it comes."""

    def write(self, text: str) -> int:
        sys.stdout.write(text)
        sys.stdout.flush()
        return super().write(text)


def run_batches(logs: Path, work: Path, workers_list: list[int], singles_beside) -> list[dict]:
    from mavhealth.fleet.batch import run_batch

    runs = []
    for n in workers_list:
        db = work / f"fleet-{n}w.duckdb"
        for p in (db, Path(str(db) + ".wal")):
            p.unlink(missing_ok=True)
        out, err = io.StringIO(), _Tee()
        beside = singles_beside if (n == 1 and singles_beside is not None) else None
        thread = None
        if beside is not None:
            thread = threading.Thread(target=beside, name="single replays", daemon=True)
        print(f"fleet: run_batch with {n} worker{'s' if n > 1 else ''} ..."
              + (" (single replays beside it, in this process)" if thread else ""), flush=True)
        t0 = time.perf_counter()
        if thread is not None:
            thread.start()
        result = run_batch([logs], db, workers=n, out=out, err=err)
        wall = time.perf_counter() - t0
        if thread is not None:
            thread.join()
        (work / f"fleet-{n}w.log").write_text(err.getvalue() + out.getvalue())
        stored = sum(result.stored.values())
        print(f"fleet: {n} worker(s): {stored} stored, {result.failed} failed in {wall:.1f} s "
              f"({60 * stored / wall:.1f} logs/min); {out.getvalue().strip()}", flush=True)
        runs.append({"workers": n, "db": str(db), "wall_s": round(wall, 1), "stored": stored,
                     "verdicts": dict(result.stored), "failed": result.failed, "skipped": result.skipped,
                     "exit_code": result.exit_code, "logs_per_min": round(60 * stored / wall, 2),
                     "singles_beside": thread is not None})
    return runs


def sample_flights(flights: list[dict], quick: bool) -> list[dict]:
    """The flights replayed once more in this process: all in --quick; else each one-fault vehicle's
    faulty flight, each vehicle's last flight, and evenly spaced others up to SAMPLE_FULL."""
    if quick:
        return list(flights)
    chosen = {f["run"] for f in flights if f["kind"] == "one-fault" and f["fault"]}
    last: dict[str, dict] = {}
    for f in flights:
        last[f["vehicle"]] = f
    chosen |= {f["run"] for f in last.values()}
    step = max(1, len(flights) // SAMPLE_FULL)
    for f in flights[::step]:
        if len(chosen) >= SAMPLE_FULL:
            break
        chosen.add(f["run"])
    return [f for f in flights if f["run"] in chosen]


def single_replays(sample: list[dict], into: dict) -> None:
    """``replay_log`` of each sampled flight, in this process: ``into[tlog] = (summary json, key, s)``."""
    from mavhealth.fleet.vehicles import vehicle_key
    from mavhealth.fleet.work import ReplaySettings, replay_log

    for f in sample:
        t0 = time.perf_counter()
        o = replay_log(str(Path(f["tlog"]).resolve()), ReplaySettings())
        key = vehicle_key(o.identity, o.path, o.meta.get("board_id", "")) if o.ok else None
        into[f["tlog"]] = (json.dumps(o.summary, sort_keys=True) if o.ok else None,
                           key.vehicle_id if key else o.reason, round(time.perf_counter() - t0, 2))


def compare_singles(db: Path, singles: dict) -> dict:
    import duckdb

    con = duckdb.connect(str(db), read_only=True)
    try:
        rows = {p: (s, v) for p, s, v in con.execute(
            "SELECT source_path, summary, vehicle_id FROM flights").fetchall()}
    finally:
        con.close()
    bad = []
    for tlog, (summary, key, _s) in singles.items():
        stored = rows.get(str(Path(tlog).resolve()))
        if stored is None or summary is None:
            bad.append(f"{tlog}: {'not in the history' if stored is None else key}")
            continue
        if json.dumps(json.loads(stored[0]), sort_keys=True) != summary:
            bad.append(f"{tlog}: the stored summary differs from replay_log's")
        if stored[1] != key:
            bad.append(f"{tlog}: vehicle {stored[1]} stored, {key} from replay_log")
    return {"compared": len(singles), "differ": bad,
            "replay_s_median": _median([s for _, _, s in singles.values()])}


def _median(v: list[float]) -> float | None:
    v, h = sorted(v), len(v) // 2
    return None if not v else v[h] if len(v) % 2 else round((v[h - 1] + v[h]) / 2, 3)


# --- drift ----------------------------------------------------------------------------------------------
def _jsonable(obj):
    if dataclasses.is_dataclass(obj):
        return {f.name: _jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj if isinstance(obj, str | int | float | bool | type(None)) else str(obj)


def drift_of(db: Path):
    from mavhealth.fleet.drift import vehicle_drift
    from mavhealth.fleet.history import History

    with History(db, read_only=True) as h:
        return vehicle_drift(h)


def drift_as_of(db: Path, max_flight: int) -> dict[tuple[str, int], dict[int, dict]]:
    """The flags the drift shows after each flight: for k = 1 … ``max_flight``, ``vehicle_drift`` of the
    history holding only each vehicle's first k flights (what ``fleet status`` would have said then).
    ``{(vehicle_id, motor): {k: {flagged_at, kind, drift_loe}}}``: a flag raised and cleared again before
    the last flight shows here and not in the final history's flags."""
    from mavhealth.fleet.drift import vehicle_drift
    from mavhealth.fleet.history import History

    out: dict[tuple[str, int], dict[int, dict]] = {}
    h = History(":memory:")
    try:
        con = h.con
        con.execute(f"ATTACH '{str(db).replace(chr(39), chr(39) * 2)}' AS src (READ_ONLY)")
        for table in ("vehicles", "flights", "motor_results", "alerts"):
            con.execute(f"INSERT INTO {table} BY NAME SELECT * FROM src.{table}")
        con.execute("DETACH src")
        for k in range(max_flight, 0, -1):
            later = "SELECT log_sha256 FROM vehicle_flights WHERE flight_no > ?"
            for table in ("alerts", "motor_results", "flights"):
                con.execute(f"DELETE FROM {table} WHERE log_sha256 IN ({later})", [k])
            for d in vehicle_drift(h):
                for fl in d.flags:
                    out.setdefault((d.vehicle_id, fl.motor), {})[k] = {
                        "flagged_at": fl.flagged_at, "kind": getattr(fl, "kind", None),
                        "drift_loe": fl.drift_loe}
    finally:
        h.close()
    return out


def flight_alerts(db: Path, flights: list[dict]) -> list[dict]:
    """The flights the history does not call healthy, with their alerts and their truth."""
    import duckdb

    truth = {str(Path(f["tlog"]).resolve()): f for f in flights}
    con = duckdb.connect(str(db), read_only=True)
    try:
        rows = con.execute("""
            SELECT f.source_path, f.verdict, f.verdict_reason, f.identified, f.identification_why,
                   list(a.text ORDER BY a.alert_no) FILTER (WHERE a.text IS NOT NULL)
            FROM flights f LEFT JOIN alerts a USING (log_sha256)
            WHERE f.verdict <> 'healthy'
            GROUP BY ALL ORDER BY f.source_path""").fetchall()
    finally:
        con.close()
    out = []
    for path, verdict, reason, identified, why, texts in rows:
        f = truth.get(path, {})
        expected = f.get("kind") == "one-fault" and bool(f.get("fault"))
        out.append({"run": f.get("run", path), "fault": f.get("fault"), "verdict": verdict, "reason": reason,
                    "identified": identified, "identification_why": why, "alerts": texts or [],
                    "expected": expected})
    return out


def flight_numbers(db: Path) -> dict[str, tuple[str, int]]:
    """source_path -> (vehicle_id, flight_no) from the view ``vehicle_flights``."""
    import duckdb

    con = duckdb.connect(str(db), read_only=True)
    try:
        return {p: (v, n) for p, v, n in con.execute(
            "SELECT source_path, vehicle_id, flight_no FROM vehicle_flights").fetchall()}
    finally:
        con.close()


def judge_drift(vehicles: list[dict], flights: list[dict], drifts, numbers: dict,
                as_of: dict) -> tuple[list[dict], list[str]]:
    """Per vehicle: which VehicleDrift is it (by its board id), is flight_no our flight k, its flags (in
    the final history, and after each flight: ``as_of``) and whether they are the right ones. Returns
    (rows, problems)."""
    problems = []
    by_id = {d.vehicle_id: d for d in drifts}
    rows = []
    for v in vehicles:
        groups = v["board_line"].split(" ", 1)[1]
        matches = [d for d in drifts if groups in d.vehicle_id]
        mine = [(f, numbers.get(str(Path(f["tlog"]).resolve()), (None, None)))
                for f in flights if f["vehicle"] == v["vehicle"]]
        order_ok = all(no == f["flight"] for f, (_, no) in mine)
        ids = {vid for _, (vid, _) in mine}
        row = {"vehicle": v["vehicle"], "kind": v["kind"], "motor": v["motor"],
               "onset_or_fault_flight": v["onset_or_fault_flight"], "flights": v["flights"],
               "vehicle_ids": sorted(i for i in ids if i), "flight_order_ok": order_ok,
               "true_crossing_flight": v.get("true_crossing_flight")}
        if len(matches) != 1 or len(ids) != 1:
            problems.append(f"{v['vehicle']}: {len(matches)} drift vehicles with its board id, its flights "
                            f"under {sorted(map(str, ids))}")
        if not order_ok:
            problems.append(f"{v['vehicle']}: flight_no is not the flight's place in time")
        d = matches[0] if matches else by_id.get(next(iter(ids), ""))
        row["vehicle_id"] = d.vehicle_id if d else None
        row["baseline_flight_nos"] = list(d.baseline_flight_nos) if d else []
        row["baseline_note"] = d.baseline_note if d else None
        row["flags"] = [{"motor": fl.motor, "flagged_at": fl.flagged_at, "kind": getattr(fl, "kind", None),
                         "drift_loe": fl.drift_loe, "slope_per_flight": fl.slope_per_flight,
                         "evidence": fl.evidence} for fl in (d.flags if d else ())]
        right = [fl for fl in row["flags"] if v["kind"] == "degrading" and fl["motor"] == v["motor"]]
        row["false_flags"] = [fl for fl in row["flags"] if fl not in right]
        # after each flight: the first flight after which each motor showed a flag, and since when
        row["first_flag_after_flight"] = {}
        for (vid, motor), ks in as_of.items():
            if d is None or vid != d.vehicle_id:
                continue
            k = min(ks)
            row["first_flag_after_flight"][motor] = {"after_flight": k, **ks[k]}
            if not (v["kind"] == "degrading" and motor == v["motor"]) and all(
                    fl["motor"] != motor for fl in row["false_flags"]):
                row["false_flags"].append({"motor": motor, "flagged_at": ks[k]["flagged_at"],
                                           "kind": ks[k]["kind"], "drift_loe": ks[k]["drift_loe"],
                                           "slope_per_flight": None,
                                           "evidence": f"raised after flight {k}, cleared before the last"})
        if v["kind"] == "degrading":
            c = v["true_crossing_flight"]
            fl = right[0] if right else None
            row["flagged_at"] = fl["flagged_at"] if fl else None
            row["lag_flights"] = None if fl is None else fl["flagged_at"] - c
            row["detected"] = bool(fl and v["onset_or_fault_flight"] < fl["flagged_at"] <= c + FLAG_WITHIN)
        row["series"] = {}
        if d is not None:
            for m, points in d.series.items():
                row["series"][m] = [{"flight_no": p.flight_no, "verdict": p.verdict,
                                     "loe_flight": p.loe_flight, "drift_loe": p.drift_loe,
                                     "drift_se": p.drift_se, "in_baseline": p.in_baseline} for p in points]
        rows.append(row)
    return rows, problems


# --- the report -----------------------------------------------------------------------------------------
def _machine() -> dict:
    model = ""
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count()
    return {"machine": platform.machine(), "cpu": model, "cores": cores, "python": platform.python_version(),
            "platform": platform.platform()}


def _fmt(v, nd: int = 3) -> str:
    return "—" if v is None else f"{v:.{nd}f}" if isinstance(v, float) else str(v)


def report(res: dict) -> tuple[list[str], list[dict]]:
    crit = res["criteria"]
    m = res["machine"]
    lines = [f"# Fleet acceptance: {res['n_logs']} simulator logs of {len(res['vehicles'])} vehicles "
             f"({'quick' if res['quick'] else 'full'})", "",
             f"Produced by `{res['command']}` in {res['wall_s']:.0f} s on {m['machine']} ({m['cores']} cores"
             + (f", {m['cpu']}" if m["cpu"] else "") + f"), Python {m['python']}; load average "
             f"{res['load_before']} before, {res['load_after']} after (the machine is shared). Logs made in "
             f"{res['sim_wall_s']:.0f} s ({res['jobs']} processes; one {DURATION_S:g} s flight "
             f"{res['sim_s_median']} s median); work folder {res['work']}"
             + (" (removed)" if not res["kept"] else "") + "."
             + (f" Drift judged again at {res['rejudged_utc']} from the histories it kept (`--rejudge`)."
                if res.get("rejudged_utc") else ""), "",
             "## Criteria", "", "| criterion | result | measured |", "|---|---|---|"]
    for c in crit:
        lines.append(f"| {c['what']} | {c['result']} | {c['numbers']} |")
    lines += ["", "## Batches", "",
              "| workers | wall (s) | logs | logs/min | speed-up | failed | verdicts | notes |",
              "|---|---|---|---|---|---|---|---|"]
    base = res["batches"][0]["wall_s"] if res["batches"] else None
    for b in res["batches"]:
        verdicts = ", ".join(f"{n} {v}" for v, n in sorted(b["verdicts"].items()))
        lines.append(f"| {b['workers']} | {b['wall_s']:.1f} | {b['stored']} | {b['logs_per_min']:.1f} | "
                     f"{base / b['wall_s']:.2f} | {b['failed']} | {verdicts} | "
                     + ("single replays ran beside it" if b["singles_beside"] else "—") + " |")
    lines += ["", f"Wall times include the local cluster's start and close; a worker's own replay of one log "
              f"takes {res['replay_s_median']} s median (`replay_wall_s`). Single in-process replays: "
              f"{res['singles']['compared']} flights, {res['singles']['replay_s_median']} s median.", "",
              "## Vehicles", "",
              "| vehicle | kind | motor | onset / faulty flight | flights | history vehicle | baseline | "
              "LOE 0.15 at flight | flags (motor@flight kind drift) | lag (flights) | "
              "first shown after flight (motor: k) |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in res["drift"]:
        flags = "; ".join(f"m{f['motor']}@{f['flagged_at']} {f['kind']} {f['drift_loe']:.2f}"
                          for f in r["flags"])
        baseline = ", ".join(map(str, r["baseline_flight_nos"])) or "—"
        first = ", ".join(f"m{m}: {x['after_flight']}" for m, x in sorted(
            r.get("first_flag_after_flight", {}).items(), key=lambda kv: int(kv[0])))
        lines.append(f"| {r['vehicle']} | {r['kind']} | {_fmt(r['motor'])} | "
                     f"{_fmt(r['onset_or_fault_flight'])} | {r['flights']} | `{r['vehicle_id']}` | "
                     f"{baseline} | {_fmt(r['true_crossing_flight'])} | {flags or 'none'} | "
                     f"{_fmt(r.get('lag_flights'))} | {first or '—'} |")
    lines += ["", "Airframes (`--airframe`, one per vehicle):", ""]
    lines += [f"- {v['vehicle']}: `{v['airframe']}`, board `{v['board_line']}`" for v in res["vehicles"]]
    shown = [r for r in res["drift"] if r["kind"] != "healthy" or r["flags"] or r["false_flags"]]
    for r in shown:
        truth = {f["flight"]: f["truth_loe"] for f in res["flights"] if f["vehicle"] == r["vehicle"]}
        motors = sorted(r["series"], key=int)
        failing = (r["kind"] == "degrading" and not r.get("detected")) or bool(r["false_flags"])
        if not failing and r["motor"] is not None:
            motors = [m for m in motors if int(m) == r["motor"]]
        which = " (all motors: a criterion missed)" if failing else f" of motor {r['motor']}"
        lines += ["", f"### {r['vehicle']}: drift per flight{which}", "",
                  "| flight | " + " | ".join(f"m{m} truth / loe_flight / drift ± 2se / verdict"
                                            for m in motors) + " |", "|---|" + "---|" * len(motors)]
        by_no = {m: {p["flight_no"]: p for p in r["series"][m]} for m in motors}
        for k in sorted(truth):
            cells = []
            for m in motors:
                p = by_no[m].get(k, {})
                drift = "—" if p.get("drift_loe") is None else (
                    f"{p['drift_loe']:.3f} ± {2 * (p.get('drift_se') or 0):.3f}")
                cells.append(f"{truth[k][int(m) - 1]:.2f} / {_fmt(p.get('loe_flight'))} / {drift} / "
                             f"{p.get('verdict', '—')}" + (" (baseline)" if p.get("in_baseline") else ""))
            lines.append(f"| {k} | " + " | ".join(cells) + " |")
    if res["problems"]:
        lines += ["", "## Problems", ""] + [f"- {p}" for p in res["problems"]]
    lines += ["", "## To reproduce one flight", "",
              f"`python -m sitl_stub {shlex.join(sim_args(res['flights'][-1]))}` then "
              "`mavhealth fleet run LOGS --db fleet.duckdb --workers N`."]
    return lines, crit


def criteria(res: dict) -> list[dict]:
    out = []

    def row(what: str, ok: bool | None, numbers: str) -> None:
        result = "INFO" if ok is None else "PASS" if ok else "FAIL"
        out.append({"what": what, "result": result, "numbers": numbers})

    n_logs = res["n_logs"]
    row("≥ 200 logs of ≥ 10 vehicles (full run)", None if res["quick"] else
        (n_logs >= 200 and len(res["vehicles"]) >= 10), f"{n_logs} logs, {len(res['vehicles'])} vehicles")
    for b in res["batches"]:
        row(f"{b['workers']} worker{'s' if b['workers'] > 1 else ''}: every log stored, none failed",
            b["failed"] == 0 and b["stored"] == n_logs,
            f"{b['stored']} stored, {b['failed']} failed; {b['logs_per_min']:.1f} logs/min "
            f"({b['wall_s']:.0f} s)")
    if len(res["batches"]) > 1:
        one = res["batches"][0]
        for b in res["batches"][1:]:
            sp = one["wall_s"] / b["wall_s"]
            row(f"{b['workers']} workers faster than {one['workers']} (speed-up ≥ {MIN_SPEEDUP:g})",
                sp >= MIN_SPEEDUP,
                f"speed-up {sp:.2f}: {one['logs_per_min']:.1f} → {b['logs_per_min']:.1f} logs/min")
        diffs = res["history_differences"] + res.get("drift_differences", [])
        row("histories identical whatever the workers (every table less the run-to-run columns; drift)",
            not diffs, "; ".join(diffs) or "identical")
    s = res["singles"]
    row("stored summary = a single in-process replay_log of the file (and the same vehicle)",
        s["compared"] > 0 and not s["differ"], f"{s['compared']} flights compared, {len(s['differ'])} differ")
    row("each vehicle one history vehicle by its board id, flight_no its flights' order in time",
        not res["problems"], "; ".join(res["problems"]) or "all")
    drift = res["drift"]
    if not drift:
        row("drift", False, res.get("drift_error") or "no drift computed")
        return out
    for r in drift:
        if r["kind"] != "degrading":
            continue
        row(f"{r['vehicle']}: motor {r['motor']} flagged after its onset (flight "
            f"{r['onset_or_fault_flight']}) and within {FLAG_WITHIN} flights of LOE 0.15 (flight "
            f"{r['true_crossing_flight']})", r["detected"],
            "not flagged" if r["flagged_at"] is None else
            f"flagged at flight {r['flagged_at']} ({r['flags'][0]['kind'] if r['flags'] else ''}), lag "
            f"{r['lag_flights']:+d}")
    unexpected = [a for a in res.get("flight_alerts", []) if not a["expected"]]
    faulty = [a for a in res.get("flight_alerts", []) if a["expected"]]
    row("per flight (not a drift criterion): verdicts other than healthy outside the one-fault flights", None,
        f"{len(unexpected)} such flights" + (": " + "; ".join(
            f"{a['run']} (fault {a['fault'] or 'none'}): {a['verdict']}, "
            f"{' / '.join(a['alerts']) or a['reason'] or 'no reason given'}"
            + ("" if a["identified"] else f" (not identified: {a['identification_why']})")
            for a in unexpected) if unexpected else "") + "; the one-fault flights: "
        + ("; ".join(f"{a['run']} {a['verdict']} ({' / '.join(a['alerts'])})" for a in faulty) or "none"))
    false = [(r["vehicle"], f) for r in drift for f in r["false_flags"]]
    n_healthy_motors = sum(4 - (1 if r["kind"] == "degrading" else 0) for r in drift)
    row(f"no flag on any healthy motor ({n_healthy_motors} motors of {len(drift)} vehicles)", not false,
        "; ".join(f"{v} m{f['motor']}@{f['flagged_at']} {f['kind']} drift {f['drift_loe']:.2f}"
                  for v, f in false) or "none")
    for r in drift:
        if r["kind"] != "one-fault":
            continue
        k = r["onset_or_fault_flight"]
        pts = {p["flight_no"]: p for p in r["series"].get(r["motor"], r["series"].get(str(r["motor"]), []))}
        p = pts.get(k, {})
        row(f"{r['vehicle']}: its faulty flight {k} (motor {r['motor']}, 0.4 at 40 s) a per-flight alert, "
            "not a drift", None,
            f"that motor's verdict in flight {k}: {p.get('verdict', '?')}, loe_flight "
            f"{_fmt(p.get('loe_flight'))}, drift {_fmt(p.get('drift_loe'))}; in baseline: "
            f"{p.get('in_baseline')}; drift flags "
            + (", ".join(f"m{f['motor']}@{f['flagged_at']}" for f in r["flags"]) or "none"))
    return out


# --- main -----------------------------------------------------------------------------------------------
def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__, quick_help="3 vehicles x 4-8 flights, one worker count (< 3 min on 2 cores)")
    ap.add_argument("--workers-list", default=None,
                    help="the worker counts of the batches, comma-separated (default: 1,2; --quick: 1)")
    ap.add_argument("--jobs", type=int, default=2, help="processes making the logs (default 2)")
    ap.add_argument("--work", type=Path, default=None,
                    help="the work folder (logs, histories, manifest); default: a temporary folder, removed")
    ap.add_argument("--keep", action="store_true", help="keep the temporary work folder")
    ap.add_argument("--rejudge", type=Path, metavar="RESULTS_JSON",
                    help="judge the drift again from the histories a kept run left (its fleet.json or "
                         "fleet_quick.json): no log is flown or replayed")
    add_out(ap)
    args = ap.parse_args(argv)
    if args.rejudge is not None:
        return _rejudge(args.rejudge, args.out)
    workers_list = [int(w) for w in (args.workers_list or ("1" if args.quick else "1,2")).split(",") if w]
    t_start = time.perf_counter()
    load_before = [round(x, 2) for x in os.getloadavg()]
    work = args.work.resolve() if args.work else Path(tempfile.mkdtemp(prefix="mavhealth-fleet-bench-"))
    keep = args.keep or args.work is not None
    if args.work and (work / "logs").exists():
        shutil.rmtree(work / "logs")
    work.mkdir(parents=True, exist_ok=True)
    try:
        res = _run(args, workers_list, work, keep)
    finally:
        if not keep:
            shutil.rmtree(work, ignore_errors=True)
    res["wall_s"] = round(time.perf_counter() - t_start, 1)
    res["load_before"], res["load_after"] = load_before, [round(x, 2) for x in os.getloadavg()]
    res["criteria"] = criteria(res)
    lines, crit = report(res)
    stem = "fleet_quick" if args.quick else "fleet"
    write_results(args.out, stem, res, lines)
    _print(crit)
    print(f"\nwrote {args.out / stem}.md and .json in {res['wall_s']:.0f} s")
    return 0 if all(c["result"] != "FAIL" for c in crit) else 1


def _print(crit: list[dict]) -> None:
    print()
    for c in crit:
        print(f"{c['result']:4s}  {c['what']}: {c['numbers']}")


def _rejudge(path: Path, out: Path) -> int:
    res = json.loads(path.read_text())
    missing = [b["db"] for b in res["batches"] if not Path(b["db"]).is_file()]
    if missing:
        print(f"bench.fleet: --rejudge: the histories of that run are gone ({', '.join(missing)}): run it "
              "again with --work DIR", file=sys.stderr)
        return 2
    judge(res)
    res["rejudged_utc"] = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())
    res["criteria"] = criteria(res)
    lines, crit = report(res)
    stem = "fleet_quick" if res["quick"] else "fleet"
    write_results(out, stem, res, lines)
    _print(crit)
    print(f"\nwrote {out / stem}.md and .json (drift judged again from {res['work']})")
    return 0 if all(c["result"] != "FAIL" for c in crit) else 1


def _run(args, workers_list: list[int], work: Path, keep: bool) -> dict:
    command = "python -m bench.fleet" + (" --quick" if args.quick else "") + (
        f" --workers-list {args.workers_list}" if args.workers_list else "") + (
        f" --work {args.work}" if args.work else "") + (" --keep" if args.keep else "")
    vehicles, flights = plan(args.quick, work)
    (work / "manifest.json").write_text(json.dumps({"vehicles": vehicles, "flights": flights}, indent=1))
    print(f"fleet: {len(flights)} flights of {len(vehicles)} vehicles into {work / 'logs'} "
          f"({args.jobs} processes)", flush=True)
    t0 = time.perf_counter()
    flown = run_pool(flights, fly, args.jobs, "fleet-", lambda r: (
        f"{r['run']:<18s} {r['mission']:<5s} {r['fault'] or 'healthy':<14s} {r['sim_s']} s"))
    sim_wall = time.perf_counter() - t0
    sample = sample_flights(flown, args.quick)
    singles: dict = {}
    beside = (lambda: single_replays(sample, singles)) if args.quick and 1 in workers_list else None
    batches = run_batches(work / "logs", work, workers_list, beside)
    missing = [f for f in sample if f["tlog"] not in singles]
    if missing:
        print(f"fleet: {len(missing)} single replays in this process ...", flush=True)
        single_replays(missing, singles)
    from mavhealth.fleet.history import result_rows

    dbs = [Path(b["db"]) for b in batches]
    dumps = [result_rows(db) for db in dbs]
    differences = [f"{b['workers']} vs {batches[0]['workers']} workers: {d}"
                   for b, dd in zip(batches[1:], dumps[1:], strict=True) for d in _differences(dumps[0], dd)]
    singles_cmp = compare_singles(dbs[0], singles)
    import duckdb

    con = duckdb.connect(str(dbs[0]), read_only=True)
    try:
        replay_s = [r[0] for r in con.execute("SELECT replay_wall_s FROM flights").fetchall()]
    finally:
        con.close()
    res = {"quick": args.quick, "command": command, "machine": _machine(), "jobs": args.jobs,
           "work": str(work), "kept": keep, "n_logs": len(flown), "vehicles": vehicles,
           "flights": flown,
           "sim_wall_s": round(sim_wall, 1), "sim_s_median": _median([f["sim_s"] for f in flown]),
           "replay_s_median": _median(replay_s), "batches": batches, "history_differences": differences,
           "singles": singles_cmp}
    judge(res)
    return res


def judge(res: dict) -> None:
    """The drift part of ``res``, from its histories (``res["batches"][i]["db"]``): the drift of each (the
    same, or a difference), and of the first after each flight; every vehicle judged."""
    dbs = [Path(b["db"]) for b in res["batches"]]
    res["drift"], res["problems"], res["drift_differences"] = [], [], []
    res.pop("drift_error", None)
    try:
        drifts = [drift_of(db) for db in dbs]
    except ImportError as exc:
        res["drift_error"] = f"mavhealth.fleet.drift: {exc}"
        return
    for b, d in zip(res["batches"][1:], drifts[1:], strict=True):
        if _jsonable(d) != _jsonable(drifts[0]):
            res["drift_differences"].append(f"the drift of the {b['workers']}-worker history differs")
    res["flight_alerts"] = flight_alerts(dbs[0], res["flights"])
    as_of = drift_as_of(dbs[0], max(v["flights"] for v in res["vehicles"]))
    res["drift"], res["problems"] = judge_drift(res["vehicles"], res["flights"], drifts[0],
                                                flight_numbers(dbs[0]), as_of)


if __name__ == "__main__":
    start(main)
