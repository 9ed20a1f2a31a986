"""The real logs of ``../shared/data/real`` as one fleet: ``mavhealth fleet run`` over the whole folder
into a fresh history, then what the history says of every file and every vehicle.

    python -m bench.real_fleet [--workers N] [--report DIR]

Reported: each file with its vehicle (and by what it was recognised), its verdict or why it could not be
judged, its basis and its balance; each vehicle with its flights, its baseline and its drift flags
(``mavhealth.fleet.drift``) and each motor's drift per flight. Criteria: every file judged or refused
with its reason (none lost, none counted twice); the rrc_ftc prototype's ten flights (one airframe, its
propeller cut by 0–25 mm between flights) on one vehicle. ``--report DIR`` also writes the HTML report.
"""

from __future__ import annotations

import io
import json
import time
from pathlib import Path

from bench._common import add_out, parser, start, write_results

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"


def main(argv: list[str] | None = None) -> int:
    import tempfile

    from mavhealth.fleet.batch import run_batch
    from mavhealth.fleet.discover import find_logs
    from mavhealth.fleet.drift import vehicle_drift
    from mavhealth.fleet.history import History

    ap = parser(__doc__, quick=False)
    ap.add_argument("--workers", type=int, default=2, help="local worker processes (default 2)")
    ap.add_argument("--report", type=Path, help="also write the HTML report into this folder")
    add_out(ap)
    args = ap.parse_args(argv)
    files = sorted(str(p) for p in find_logs([REAL]).logs)
    with tempfile.TemporaryDirectory(prefix="real_fleet-") as tmp:
        db = Path(tmp) / "real.duckdb"
        err = io.StringIO()
        t0 = time.perf_counter()
        result = run_batch([REAL], db, workers=args.workers, out=io.StringIO(), err=err)
        wall = time.perf_counter() - t0
        failed = [ln.split("FAILED ", 1)[1] for ln in err.getvalue().splitlines() if "FAILED" in ln]
        with History(db, read_only=True) as h:
            flights = h.con.execute("""
                SELECT source_path, vehicle_id, vehicle_from, flight_no, verdict, verdict_reason,
                       health_basis,
                       balance_samples, balance_why, airborne_s
                FROM vehicle_flights ORDER BY vehicle_id, flight_no""").fetchall()
            drift = vehicle_drift(h)
            if args.report:
                from mavhealth.fleet.report import write_report

                write_report(h, args.report, source="../shared/data/real")
    rel = {str(p): str(Path(p).relative_to(REAL)) for p in files}
    stored = {rel.get(f[0], f[0]) for f in flights}
    failed_names = {f.split(":", 1)[0].strip() for f in failed}
    proto = {f[1] for f in flights if "rrc_ftc/prototype/" in f[0]}
    n_proto = sum("rrc_ftc/prototype/" in f[0] for f in flights)
    accounted = len(stored) + len(failed) == len(files)
    lines = [
        "# The real logs as one fleet",
        "",
        f"`python -m bench.real_fleet` — `mavhealth fleet run ../shared/data/real --workers {args.workers}`: "
        f"{len(files)} logs, {len(flights)} flights stored, {len(failed)} failed, {wall:.0f} s wall; exit "
        f"code {result.exit_code}.",
        "",
        "| criterion | result |",
        "|---|---|",
        f"| every file judged or refused with its reason | {'PASS' if accounted else 'FAIL'} "
        f"({len(stored)} stored + {len(failed)} failed = {len(stored) + len(failed)} of {len(files)}) |",
        "| the rrc_ftc prototype's flights on one vehicle | "
        f"{'PASS' if len(proto) == 1 and n_proto == 10 else 'FAIL'}"
        f" ({n_proto} flights on {', '.join(sorted(proto)) or 'none'}) |",
        "",
        "## Flights",
        "",
        "| log | vehicle (by) | flight | verdict | basis | balance | airborne s |",
        "|---|---|---|---|---|---|---|",
    ]
    for path, vid, vfrom, no, verdict, reason, basis, bal_n, bal_why, air in flights:
        bal = f"{bal_n} samples" if bal_why is None and bal_n else (bal_why or "—")
        lines.append(
            f"| {rel.get(path, path)} | {vid} ({vfrom}) | {no} | {verdict}: {reason} | {basis} | {bal} | "
            f"{air:.1f} |"
        )
    for f in failed:
        lines.append(
            f"| {f.split(':', 1)[0]} | — | — | FAILED:{f.split(':', 1)[1] if ':' in f else ''} | — | — | — |"
        )
    lines += ["", "## Vehicles and drift", ""]
    for d in drift:
        lines.append(
            f"- **{d.vehicle_id}** ({d.vehicle_from}), {d.flights} flights; baseline: {d.baseline_note}; "
            f"flags: {'; '.join(f.evidence for f in d.flags) or 'none'}"
        )
        for m, pts in d.series.items():
            vals = " ".join("—" if p.drift_loe is None else f"{p.drift_loe:.2f}" for p in pts)
            lines.append(f"  - motor {m} drift per flight: {vals}")
    payload = {
        "wall_s": round(wall, 1),
        "exit_code": result.exit_code,
        "files": len(files),
        "stored": len(flights),
        "failed": failed,
        "failed_files": sorted(failed_names),
        "flights": [
            dict(
                zip(
                    (
                        "path",
                        "vehicle_id",
                        "vehicle_from",
                        "flight_no",
                        "verdict",
                        "reason",
                        "basis",
                        "balance_samples",
                        "balance_why",
                        "airborne_s",
                    ),
                    (rel.get(f[0], f[0]), *f[1:]),
                    strict=True,
                )
            )
            for f in flights
        ],
        "vehicles": [
            {
                "vehicle_id": d.vehicle_id,
                "flights": d.flights,
                "baseline": d.baseline_note,
                "flags": [f.evidence for f in d.flags],
                "drift": {m: [p.drift_loe for p in pts] for m, pts in d.series.items()},
            }
            for d in drift
        ],
    }
    write_results(args.out, "real_fleet", json.loads(json.dumps(payload, default=str)), lines)
    print("\n".join(lines))
    return 0 if accounted else 1


if __name__ == "__main__":
    start(main)
