"""What the bench scripts share: where their results and the real logs are, their command line, and how
``python -m bench.NAME`` starts them."""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import NoReturn

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "bench" / "results"
REAL_DATA = REPO.parent / "shared" / "data" / "real"  # the real logs, beside the repository


def parser(doc: str, *, quick: bool = True, quick_help: str | None = None) -> argparse.ArgumentParser:
    """The bench's arguments: described by the first line of its docstring, with ``--quick`` (a subset)
    unless ``quick`` is False; add its own with ``add_argument`` and ``--out`` with :func:`add_out`."""
    spec = getattr(sys.modules.get("__main__"), "__spec__", None)  # python -m bench.NAME: its usage line
    prog = f"python -m {spec.name}" if spec is not None and spec.name.startswith("bench.") else None
    ap = argparse.ArgumentParser(prog=prog, description=doc.split("\n")[0])
    if quick:
        ap.add_argument("--quick", action="store_true", help=quick_help)
    return ap


def add_out(ap: argparse.ArgumentParser) -> None:
    """``--out``: the folder the bench writes its tables to (default ``bench/results``)."""
    ap.add_argument("--out", type=Path, default=RESULTS)


def start(main: Callable[[list[str]], int]) -> NoReturn:
    """``python -m bench.NAME``: ``main`` with the command line's arguments, its return value the exit code.

    MAVLINK20=1 for the processes the bench starts (the simulator, ``mavhealth``), as
    ``mavhealth.ingest.sources`` sets it on import; a bench that imports pymavlink itself sets it before."""
    os.environ.setdefault("MAVLINK20", "1")
    raise SystemExit(main(sys.argv[1:]))


def fly_and_replay(args: list[str], tlog: str) -> tuple[dict, float, float]:
    """``python -m sitl_stub ARGS`` (which must write ``tlog``) in-process, then the ``mavhealth replay``
    path over the tlog, which is removed after: ``(summary, simulator s, replay s)``."""
    from mavhealth.ingest.sources import open_log
    from mavhealth.monitor import HealthMonitor
    from mavhealth.runner import run
    from sitl_stub.__main__ import main as sim_main

    t0 = time.perf_counter()
    rc = sim_main([*args, "-q"])
    if rc != 0:
        raise RuntimeError(f"{Path(tlog).stem}: the simulator exited with {rc}")
    t1 = time.perf_counter()
    summary = run(open_log(tlog), HealthMonitor(), lambda mon: [], tlog)
    t2 = time.perf_counter()
    os.remove(tlog)
    return summary, round(t1 - t0, 2), round(t2 - t1, 2)


def _init_worker() -> None:
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)


def run_pool(cases: list[dict], one: Callable[[dict, str], dict], jobs: int, prefix: str,
             line: Callable[[dict], str] | None = None) -> list[dict]:
    """``one(case, tmp_dir)`` for every case in a pool of ``jobs`` processes (the simulator installs
    signal handlers, which only a process's main thread may do); rows in the order of ``cases``, keyed
    by ``case["run"]``. ``line(row)``: what to print as each finishes (None: nothing)."""
    from concurrent.futures import ProcessPoolExecutor, as_completed

    rows: dict[str, dict] = {}
    with tempfile.TemporaryDirectory(prefix=prefix) as tmp, \
            ProcessPoolExecutor(max_workers=jobs, initializer=_init_worker) as pool:
        futures = {pool.submit(one, c, tmp): c["run"] for c in cases}
        for fut in as_completed(futures):
            r = fut.result()
            rows[r["run"]] = r
            if line is not None:
                print(f"[{len(rows):3d}/{len(cases)}] {line(r)}", flush=True)
    return [rows[c["run"]] for c in cases]


def write_results(out: Path, stem: str, payload, lines: list[str]) -> None:
    """``out/stem.json`` (the payload) and ``out/stem.md`` (the lines)."""
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{stem}.json").write_text(json.dumps(payload, indent=1, default=str) + "\n")
    (out / f"{stem}.md").write_text("\n".join(lines) + "\n")


def comparable_summary(summary: dict) -> dict:
    """A summary without what differs between two runs of the same input (times, paths)."""
    drop = {"wall_s", "written", "generated", "mcap", "summary", "outputs", "elapsed_s", "created"}

    def clean(v):
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items() if k not in drop}
        if isinstance(v, list):
            return [clean(x) for x in v]
        return v

    return clean(summary)


def watched_monitor(watch: Callable, *args, **kwargs):
    """A :class:`~mavhealth.pipeline.HealthMonitor` (made with ``args``/``kwargs``) whose every filter step
    goes through ``watch(step, st)``, ``step`` being the monitor's own: for a bench or a test that looks at
    the filter around each step. A subclass, because the monitor is compiled (mavhealth/_native.py): its
    methods cannot be replaced on an instance."""
    from mavhealth.pipeline import HealthMonitor

    class Watched(HealthMonitor):
        def _step(self, st):
            return watch(super()._step, st)

    return Watched(*args, **kwargs)
