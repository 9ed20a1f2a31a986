"""Logs with flipped bytes: how much of the flight is still read, and nothing ends in a traceback.

    python -m bench.damaged_logs [--quick]    # bench/results/damaged_logs{,_quick}.{md,json}

Each input log gets N random bytes XOR-ed with random values (the first 64 bytes, the magic, are kept;
``numpy.random.default_rng(seed)``), for several N and seeds, and is read through ``open_log`` as a
replay reads it. Per damaged file: the seconds of flight covered by ATTITUDE records (intervals up to
0.5 s) against the undamaged file's, whether reading raised (an InputError is a refusal in one line;
anything else is a traceback, a defect), and ``stats.stopped`` (the reader had to stop early). Inputs:
a simulator tlog made here (no real data needed), and where ``../shared/data/real`` exists a DataFlash
log of the rrc_ftc prototype, a ULog of RflyMAD and the 1 Hz Mission Planner tlog.
"""

from __future__ import annotations

import json
import logging
import tempfile
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from bench._common import REAL_DATA as REAL
from bench._common import RESULTS, parser, start
from mavhealth.errors import InputError
from mavhealth.ingest.records import Attitude
from mavhealth.ingest.sources import open_log
from sitl_stub.__main__ import main as sim_main

REAL_INPUTS = ["rrc_ftc/prototype/Hover_good_prop_hover_good_prop_hover_1.BIN",
               "rflymad/TestCase_1_1000000000.ulg", "phoenix/mission1_2018-09-17_16-44-06.tlog"]


def mutate(src: Path, out: Path, n_bytes: int, seed: int) -> Path:
    data = bytearray(src.read_bytes())
    rng = np.random.default_rng(seed)
    for pos in rng.integers(64, len(data), n_bytes):
        data[pos] ^= int(rng.integers(1, 256))
    out.write_bytes(bytes(data))
    return out


def flight_read_s(path: Path) -> tuple[float, str | None]:
    """Seconds of flight covered by ATTITUDE (steps up to 0.5 s) and the reader's ``stopped``."""
    src = open_log(path)
    times = [rec.t_boot_ms for rec, _ in src if isinstance(rec, Attitude)]
    dt = np.diff(np.asarray(times, dtype=float))
    return float(dt[(dt > 0) & (dt <= 500)].sum() / 1e3), getattr(src.stats, "stopped", None)


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__, quick_help="3 seeds, one damage size")
    args = ap.parse_args(argv)
    threadpool_limits(1)
    logging.disable(logging.WARNING)  # each damaged file logs its skipped bytes; counted here instead
    seeds = range(3) if args.quick else range(20)
    sizes = {".bin": [300], ".ulg": [100], ".tlog": [200, 2000]}
    if args.quick:
        sizes = {k: v[:1] for k, v in sizes.items()}
    t0 = time.perf_counter()
    rows = []
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        sim = tmp / "sim.tlog"
        assert sim_main(["--fast", "--tlog", str(sim), "-q", "--duration", "60", "--seed", "7"]) == 0
        inputs = [("simulator tlog (60 s, seed 7)", sim)]
        inputs += [(name, REAL / name) for name in REAL_INPUTS if (REAL / name).is_file()]
        for label, path in inputs:
            clean_s, _ = flight_read_s(path)
            for n_bytes in sizes[path.suffix.lower()]:
                fractions, refused, tracebacks, stopped = [], 0, [], 0
                for seed in seeds:
                    bad = mutate(path, tmp / f"m{seed}{path.suffix}", n_bytes, seed)
                    try:
                        read_s, why = flight_read_s(bad)
                        fractions.append(read_s / clean_s if clean_s else 0.0)
                        stopped += why is not None
                    except InputError:
                        refused += 1
                        fractions.append(0.0)
                    except Exception as exc:  # a defect: reported, not hidden
                        tracebacks.append(f"seed {seed}: {type(exc).__name__}: {exc}"[:200])
                        fractions.append(0.0)
                rows.append({"log": label, "bytes_flipped": n_bytes, "seeds": len(seeds),
                             "clean_flight_s": round(clean_s, 1),
                             "read_mean": round(float(np.mean(fractions)), 3),
                             "read_min": round(float(np.min(fractions)), 3), "refused": refused,
                             "stopped_early": stopped, "tracebacks": tracebacks})
                print(rows[-1], flush=True)
    wall_s = round(time.perf_counter() - t0, 1)
    name = "damaged_logs_quick" if args.quick else "damaged_logs"
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"{name}.json").write_text(json.dumps({"wall_s": wall_s, "rows": rows}, indent=1) + "\n")
    lines = [f"# Logs with flipped bytes{' (quick)' if args.quick else ''}", "",
             f"Produced by `python -m bench.damaged_logs{' --quick' if args.quick else ''}` in {wall_s} s. "
             "Fraction of the undamaged file's flight time (ATTITUDE) still read; refused = one-line "
             "InputError; stopped = the reader kept what it had read and said why; tracebacks are defects.",
             "", "| log | bytes flipped | seeds | clean flight (s) | read: mean | read: min | refused "
             "| stopped early | tracebacks |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['log']} | {r['bytes_flipped']} | {r['seeds']} | {r['clean_flight_s']} | "
                     f"{r['read_mean']:.3f} | {r['read_min']:.3f} | {r['refused']} | {r['stopped_early']} | "
                     f"{len(r['tracebacks'])} |")
    (RESULTS / f"{name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 1 if any(r["tracebacks"] for r in rows) else 0


if __name__ == "__main__":
    start(main)
