"""How slow a stream the estimator can use: the simulator's box flight replayed at lower rates.

    python -m bench.rates     # bench/results/rates.{json,md}, ~2 minutes

ATTITUDE, LOCAL_POSITION_NED and SERVO_OUTPUT_RAW all at R Hz (R = 50, 10, 5, 4, 2, 1), seeds 101–102,
fault-free and with a 0.4 step on motor 2 at 40 s, through the replay path. The threshold the plugin
uses (``MIN_RATE_HZ`` in mavhealth.config) is read off this table: the slowest rate at which every
faulted run still warns within 1.0 s and no fault-free run warns. The monitor runs without its own rate
check (``min_rate_hz=0``), which refuses or pauses slower streams.
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

from threadpoolctl import threadpool_limits

from bench._common import RESULTS, parser, start
from mavhealth.ingest.sources import TlogSource
from mavhealth.pipeline import HealthMonitor, MonitorConfig
from mavhealth.runner import run
from sitl_stub.__main__ import main as sim_main

RATES = (50, 10, 5, 4, 2, 1)


def main(argv: list[str] | None = None) -> int:
    parser(__doc__, quick=False).parse_args(argv)  # no options: --help
    threadpool_limits(1)
    rows = []
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for hz in RATES:
            for fault in (None, 2):
                for seed in (101, 102):
                    p = str(Path(tmp) / f"r{hz}-{seed}-{fault}.tlog")
                    extra = ["--fault", f"{fault}:step:0.4@40"] if fault else []
                    sim_main(["--fast", "--tlog", p, "--mission", "box", "--seed", str(seed), "-q",
                              "--rates", f"att={hz},pos={hz},servo={hz}", *extra])
                    # no rate check: what the estimator itself does at this rate
                    s = run(TlogSource(p), HealthMonitor(None, MonitorConfig(min_rate_hz=0)), lambda m: [], p)
                    warn = [a for a in s["alerts"] if a["level"] != "ok"]
                    right = [a for a in warn if a["motor"] == fault]
                    rows.append({"rate_hz": hz, "faulted_motor": fault, "seed": seed,
                                 "estimates": s["estimates"],
                                 "warning_delay_s": round(right[0]["t_s"] - 40.0, 2) if right else None,
                                 "false_warnings": len([a for a in warn if a["motor"] != fault])})
                    print(rows[-1], flush=True)
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "rates.json").write_text(json.dumps(rows, indent=1) + "\n")
    lines = ["# Stream rate the estimator can use", "",
             f"Produced by `python -m bench.rates` in {time.perf_counter() - t0:.0f} s "
             "(simulator box flight, "
             "all three streams at the rate; 0.4 step on motor 2 at 40 s or no fault; seeds 101–102).", "",
             "| rate (Hz) | estimates (fault-free runs) | warning delay (s), faulted runs | false warnings |",
             "|---|---|---|---|"]
    for hz in RATES:
        rs = [r for r in rows if r["rate_hz"] == hz]
        est = [r["estimates"] for r in rs if r["faulted_motor"] is None]
        delays = [r["warning_delay_s"] for r in rs if r["faulted_motor"]]
        lines.append(f"| {hz} | {', '.join(map(str, est))} | "
                     f"{', '.join('none' if d is None else f'{d:.2f}' for d in delays)} | "
                     f"{sum(r['false_warnings'] for r in rs)} |")
    (RESULTS / "rates.md").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    start(main)
