"""Replay throughput: simulator tlogs through `mavhealth replay`, against pymavlink decoding the same file
alone, measured in the same run, with the time of each stage.

    python -m bench.replay_speed            # 1-, 5- and 10-minute box flights: bench/results/replay_speed.*
    python -m bench.replay_speed --quick    # a 2-minute flight only

Rows per flight:
- ``pymavlink decode``: mavutil reading every message of the file, nothing else (the reference);
- ``mavhealth replay``: the command as a user runs it (a new process: imports, the default outputs —
  MCAP and summary), wall time;
- ``in-process replay``: the same pipeline in this process (no imports), MCAP and summary;
- ``recording alone`` (the last flight): its estimates written again by an MCAP sink of their own, by the
  wall clock (the compiled build's stages run in C, where a timer cannot split them; the instruction
  counts of bench/replay_instructions.py rate zstd's compression at the average speed, which it beats).
Each of the three is the best of ``RUNS`` runs, taken in turn; ``ratio`` is each run's wall time over
pymavlink's decode measured just before it, the median over the runs. The stage table splits the
in-process replay of the Python source (``MAVHEALTH_NATIVE=python``: between the compiled modules of
mavhealth/_native.py, which call one another in C, no timer can be put; the compiled build's stages, in
instructions, are ``bench.replay_instructions``' table) by timers around the stages' entry
points (decode: the source's iteration; align;
filter: the estimator's step; health: the rest of the monitor's work per record; recording: the MCAP
sink; summary: the summary builder and sink; session: what is left of the run loop). Timers cost
~0.2 µs a call.

Imports: the wall time of ``python -c "import mavhealth.cli"`` plus what a replay imports on its way,
minus that of a bare ``python -c pass``, best of 15, with the bytecode cache an installed package has
(and, for comparison, without it). Numpy reference: the 10-minute replay with
``MAVHEALTH_CORE=numpy`` (the filters' numpy implementation) must give the same summary.
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

from bench._common import REPO, add_out, comparable_summary, parser, start  # noqa: E402

RUNS = 3  # each timing row: the best of this many runs, taken in turn
IMPORTS = ("import mavhealth.cli, mavhealth.cli.commands, mavhealth.runner, mavhealth.monitor, "
           "mavhealth.ingest.sources, mavhealth.sinks.mcap, mavhealth.sinks.summary, mavhealth.filters")


def decode_only(path: Path) -> tuple[float, int]:
    from pymavlink import mavutil

    t0 = time.perf_counter()
    conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    n = 0
    while conn.recv_msg() is not None:
        n += 1
    conn.close()
    return time.perf_counter() - t0, n


class Stages:
    """Timers around the stages' entry points, patched in for one run and removed after."""

    def __init__(self):
        self.s = defaultdict(float)
        self.calls = defaultdict(int)
        self._undo = []

    def wrap(self, owner, name: str, stage: str) -> None:
        fn = getattr(owner, name)
        acc, calls = self.s, self.calls
        clock = time.perf_counter

        def timed(*a, **k):
            t0 = clock()
            try:
                return fn(*a, **k)
            finally:
                acc[stage] += clock() - t0
                calls[stage] += 1

        setattr(owner, name, timed)
        self._undo.append((owner, name, fn))

    def undo(self) -> None:
        for owner, name, fn in reversed(self._undo):
            setattr(owner, name, fn)
        self._undo.clear()


def _timed_source(src, stages: Stages):
    it = iter(src)
    clock = time.perf_counter
    while True:
        t0 = clock()
        try:
            item = next(it)
        except StopIteration:
            stages.s["decode"] += clock() - t0
            return
        stages.s["decode"] += clock() - t0
        yield item


def in_process(path: Path, out_dir: Path, stages: Stages | None = None) -> tuple[float, int, float, dict]:
    """The replay pipeline in this process with the CLI's default outputs: (wall s, steps, vehicle s,
    summary)."""
    from mavhealth.events import Estimate
    from mavhealth.ingest.sources import open_log
    from mavhealth.monitor import HealthMonitor
    from mavhealth.runner import run
    from mavhealth.sinks import run_sinks

    src = open_log(str(path))
    monitor = HealthMonitor()
    steps = 0
    t_end = 0.0

    def count(ev, mon):
        nonlocal steps, t_end
        if isinstance(ev, Estimate):
            steps += 1
            t_end = ev.t_s

    # the CLI's own sinks (mavhealth.sinks.run_sinks): the MCAP with its default record setting and
    # the summary written from the one the session builds
    sinks = run_sinks(out_dir / f"{path.stem}.mcap", out_dir / f"{path.stem}.json", str(path))

    source = src if stages is None else _timed_source(src, stages)
    t0 = time.perf_counter()
    summary = run(source, monitor, sinks, str(path), on_event=count)
    return time.perf_counter() - t0, steps, t_end, summary


def recording_alone(path: Path, out_dir: Path, passes: int = 3) -> dict:
    """The recording stage by the wall clock, in the build that runs (compiled or not): the estimates of
    one replay (made with the summary only) written again by an :class:`McapSink` of their own, every
    pass into a new file; µs per estimate of each pass (MCAP's per-step messages, its chunks compressed
    and flushed as in a replay) and of the sink's close."""
    from mavhealth.events import Estimate
    from mavhealth.ingest.sources import open_log
    from mavhealth.monitor import HealthMonitor
    from mavhealth.runner import run
    from mavhealth.sinks.mcap import McapSink
    from mavhealth.sinks.summary import SummarySink

    monitor = HealthMonitor()
    estimates: list = []

    def summary_only(m):
        return [SummarySink(out_dir / "alone.json", str(path), m.profile.name, m.filter_name,
                            m.profile.n_motors, own_builder=False)]

    run(open_log(str(path)), monitor, summary_only, str(path),
        on_event=lambda ev, m: estimates.append(ev) if isinstance(ev, Estimate) else None)
    profile = monitor.profile
    assert profile is not None and estimates  # a simulator flight: modelled and estimated
    per_pass, close_ms = [], []
    for k in range(passes):
        sink = McapSink(out_dir / f"alone{k}.mcap", profile.n_motors, source=str(path), vehicle=profile.name,
                        filter_name=monitor.filter_name)
        t0 = time.perf_counter()
        for e in estimates:
            sink.estimate(e)
        t1 = time.perf_counter()
        sink.close({})
        per_pass.append(round((t1 - t0) / len(estimates) * 1e6, 1))
        close_ms.append(round((time.perf_counter() - t1) * 1e3, 1))
    return {"estimates": len(estimates), "us_per_estimate": per_pass, "best_us": min(per_pass),
            "close_ms": close_ms}


def stage_table(path: Path, out_dir: Path) -> tuple[dict, float, int]:
    """µs per filter step of each stage, from one timed in-process replay."""
    from mavhealth.estimate.estimator import Estimator
    from mavhealth.ingest.align import Aligner
    from mavhealth.monitor import HealthMonitor
    from mavhealth.runner import Session
    from mavhealth.sinks.mcap import McapSink
    from mavhealth.sinks.summary import SummarySink
    from mavhealth.sinks.summary.builder import SummaryBuilder

    st = Stages()
    st.wrap(Estimator, "step", "filter")
    st.wrap(Aligner, "push", "align")
    st.wrap(HealthMonitor, "feed", "monitor")
    st.wrap(Session, "push", "session")
    for name in ("message", "estimate", "alert", "notice", "close"):
        if hasattr(McapSink, name):
            st.wrap(McapSink, name, "recording")
        if hasattr(SummarySink, name):
            st.wrap(SummarySink, name, "summary")
    for name in ("estimate", "alert"):
        st.wrap(SummaryBuilder, name, "summary")
    try:
        wall, steps, _, _ = in_process(path, out_dir, st)
    finally:
        st.undo()
    s = dict(st.s)
    health = s["monitor"] - s.get("align", 0.0) - s.get("filter", 0.0)
    session = s["session"] - s["monitor"] - s.get("recording", 0.0) - s.get("summary", 0.0)
    rows = {"decode": s.get("decode", 0.0), "align": s.get("align", 0.0), "filter": s.get("filter", 0.0),
            "health": health, "recording": s.get("recording", 0.0), "summary": s.get("summary", 0.0),
            "session": session}
    rows["other"] = wall - sum(rows.values())
    return {k: v / steps * 1e6 for k, v in rows.items()}, wall, steps


def stage_table_of_source(path: Path, out_dir: Path) -> dict:
    """:func:`stage_table` of the Python source (``MAVHEALTH_NATIVE=python``), in a new process: timers
    cannot be put between the compiled modules (mavhealth/_native.py), whose calls to one another are C
    calls that a patched class attribute does not see."""
    code = ("import json, sys\nfrom pathlib import Path\nfrom threadpoolctl import threadpool_limits\n"
            "threadpool_limits(1)\nfrom bench.replay_speed import stage_table\n"
            "print(json.dumps(stage_table(Path(sys.argv[1]), Path(sys.argv[2]))[0]))")
    proc = subprocess.run([sys.executable, "-c", code, str(path), str(out_dir)], capture_output=True,
                          text=True, env={**os.environ, "MAVHEALTH_NATIVE": "python"}, cwd=REPO, check=True)
    return json.loads(proc.stdout.splitlines()[-1])


def _median_ratio(runs: list[tuple], decodes: list[tuple]) -> float:
    """The median over the runs of each run's time over the decode measured just before it."""
    return round(statistics.median(r[0] / d[0] for r, d in zip(runs, decodes, strict=True)), 2)


def cli_replay(path: Path, out_dir: Path, env: dict | None = None) -> tuple[float, dict]:
    """`mavhealth replay PATH --logs OUT` in a new process: (wall s, summary)."""
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "mavhealth", "replay", str(path), "--logs", str(out_dir)],
                          capture_output=True, text=True, env={**os.environ, **(env or {})})
    wall = time.perf_counter() - t0
    if proc.returncode not in (0, 1):
        raise RuntimeError(f"mavhealth replay {path.name} exited {proc.returncode}: {proc.stderr[-500:]}")
    return wall, json.loads((out_dir / f"{path.stem}.summary.json").read_text())


def import_s(repeat: int = 15, cached: bool = True) -> float:
    """The imports' wall time, best of ``repeat``. ``cached``: with Python's bytecode cache, as an installed
    package has it (written by a first run here: an environment's ``PYTHONDONTWRITEBYTECODE`` is left
    out of the subprocesses' environment); else compiling every module's source at each start."""
    env = dict(os.environ)
    if cached:
        env.pop("PYTHONDONTWRITEBYTECODE", None)
    else:
        env["PYTHONDONTWRITEBYTECODE"] = "1"

    def best(code: str) -> float:
        times = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-c", code], check=True, env=env)
            times.append(time.perf_counter() - t0)
        return min(times)

    if cached:  # a first run writes the caches (an installed package has them from its install)
        subprocess.run([sys.executable, "-c", IMPORTS], check=True, env=env)
    return best(IMPORTS) - best("pass")


def main(argv: list[str] | None = None) -> int:
    from threadpoolctl import threadpool_limits

    from sitl_stub.__main__ import main as sim_main

    threadpool_limits(1)  # as the CLI does: tiny matrices, BLAS threads only contend

    ap = parser(__doc__)
    add_out(ap)
    args = ap.parse_args(argv)
    minutes_list = (2,) if args.quick else (1, 5, 10)
    rows, stages = [], {}
    alone: dict = {}
    same = same_py = None
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for minutes in minutes_list:
            tlog = tmp / f"box{minutes}.tlog"
            t0 = time.perf_counter()
            sim_main(["--fast", "--tlog", str(tlog), "--mission", "box", "--duration", str(60 * minutes),
                      "--fault", f"1:step:0.3@{30 * minutes}", "-q"])
            gen_s = time.perf_counter() - t0
            # each the best of RUNS, taken in turn (this shared VM's speed varies ±30 % over seconds)
            decs, clis, walls = [], [], []
            for k in range(RUNS):
                decs.append(decode_only(tlog))
                clis.append(cli_replay(tlog, tmp / f"cli{minutes}-{k}"))
                walls.append(in_process(tlog, tmp))
            dec_s, n_msgs = min(decs)
            cli_s, cli_summary = min(clis, key=lambda c: c[0])
            wall, steps, t_end, _ = min(walls, key=lambda w: w[0])
            cli_dir = tmp / f"cli{minutes}-{clis.index((cli_s, cli_summary))}"
            row = {"minutes": minutes, "tlog_mb": round(tlog.stat().st_size / 1e6, 2), "messages": n_msgs,
                   "steps": steps, "generated_s": round(gen_s, 1), "pymavlink_decode_s": round(dec_s, 3),
                   "mavhealth_replay_s": round(cli_s, 3), "in_process_s": round(wall, 3),
                   # each run's replay over the decode measured just before it (the same moment of
                   # the machine's speed), the median over the runs
                   "ratio_cli": _median_ratio(clis, decs), "ratio_in_process": _median_ratio(walls, decs),
                   "us_per_step": round(wall / steps * 1e6, 1),
                   "vehicle_s_per_wall_s": round(t_end / wall, 1),
                   "mcap_mb": round((cli_dir / f"{tlog.stem}.mcap").stat().st_size / 1e6, 2),
                   "runs": {"pymavlink_decode_s": [round(d[0], 3) for d in decs],
                            "mavhealth_replay_s": [round(c[0], 3) for c in clis],
                            "in_process_s": [round(w[0], 3) for w in walls]}}
            rows.append(row)
            print(row, flush=True)
            if minutes == minutes_list[-1]:
                stages = {k: round(v, 1) for k, v in stage_table_of_source(tlog, tmp).items()}
                print("stages µs/step (Python source):", stages, flush=True)
                alone = recording_alone(tlog, tmp)
                print("recording alone:", alone, flush=True)
                np_s, np_summary = cli_replay(tlog, tmp / "numpy", {"MAVHEALTH_CORE": "numpy"})
                same = comparable_summary(np_summary) == comparable_summary(cli_summary)
                rows[-1]["numpy_reference_replay_s"] = round(np_s, 3)
                py_s, py_summary = cli_replay(tlog, tmp / "python", {"MAVHEALTH_NATIVE": "python"})
                same_py = comparable_summary(py_summary) == comparable_summary(cli_summary)
                rows[-1]["python_source_replay_s"] = round(py_s, 3)
    imp, imp_uncached = import_s(), import_s(cached=False)
    from mavhealth import _native

    native = {"mode": _native.mode, "reason": _native.reason}  # this process's; the CLI runs take the same
    print(f"imports {imp:.3f} s ({imp_uncached:.3f} s without the bytecode cache); numpy reference gives the "
          f"same summary: {same}; the Python source: {same_py}; compiled modules: {native}")
    result = {"rows": rows, "stages_us_per_step": stages, "stages_of": "python source",
              "recording_alone": alone,
              "imports_s": round(imp, 3), "imports_uncached_s": round(imp_uncached, 3),
              "numpy_reference_same_summary": same, "python_source_same_summary": same_py,
              "compiled_modules": native, "machine": platform.machine(), "cores": os.cpu_count(),
              "python": platform.python_version()}
    stem = "replay_speed_quick" if args.quick else "replay_speed"
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"{stem}.json").write_text(json.dumps(result, indent=1) + "\n")
    flights = ", ".join(f"{m} min" for m in minutes_list)
    lines = [f"# Replay throughput (simulator box flights, {flights})", "",
             f"Produced by `python -m bench.replay_speed{' --quick' if args.quick else ''}` on "
             f"{platform.machine()} ({os.cpu_count()} cores), Python {platform.python_version()}. Each "
             "flight: a step fault of 0.3 on motor 1 half-way. Wall times, each the best of "
             f"{RUNS} runs taken in turn (every run in the JSON); ratio: each run's wall time over "
             "pymavlink decoding the same file just before it, the median over the runs (pymavlink's "
             "decode of one file varied 1.9-3.1 s on this VM within minutes).", "",
             "| flight | tlog MB | messages | steps | pymavlink decode s | `mavhealth replay` s | ratio | "
             "in-process s | ratio | µs/step | vehicle s per wall s | MCAP MB |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['minutes']} min | {r['tlog_mb']} | {r['messages']} | {r['steps']} | "
                     f"{r['pymavlink_decode_s']} | {r['mavhealth_replay_s']} | {r['ratio_cli']} | "
                     f"{r['in_process_s']} | {r['ratio_in_process']} | {r['us_per_step']} | "
                     f"{r['vehicle_s_per_wall_s']} | {r['mcap_mb']} |")
    lines[2] += (f" The compiled modules (mavhealth/_native.py): {native['mode']} ({native['reason']}).")
    lines += ["", f"Stages of the {minutes_list[-1]}-minute in-process replay of the **Python source** "
              "(`MAVHEALTH_NATIVE=python`: the compiled modules call one another in C, where no timer can be "
              "put; the compiled build's stages: `bench/results/replay_instructions.md`), µs per filter "
              "step (timers around each stage's entry points, which add their own):", "",
              "| " + " | ".join(stages) + " |", "|" + "---|" * len(stages),
              "| " + " | ".join(str(v) for v in stages.values()) + " |", "",
              f"Recording alone, by the wall clock in the modules that ran ({native['mode']}): the "
              f"{alone['estimates']:,} estimates of the {minutes_list[-1]}-minute flight written again by an "
              f"MCAP sink of their own, {len(alone['us_per_estimate'])} passes: "
              + ", ".join(f"{v}" for v in alone["us_per_estimate"])
              + f" µs per estimate (best **{alone['best_us']}**; the sink's close "
              + ", ".join(f"{v}" for v in alone["close_ms"]) + " ms).", "",
              f"Imports (`{IMPORTS}` minus a bare interpreter, best of 15): **{imp:.3f} s** with Python's "
              f"bytecode cache (as an installed package has it), {imp_uncached:.3f} s compiling every module "
              "at each start (PYTHONDONTWRITEBYTECODE=1).", "",
              f"Numpy reference (`MAVHEALTH_CORE=numpy`, {rows[-1].get('numpy_reference_replay_s')} s): "
              f"same summary as the compiled core: **{same}**. Python source of the compiled modules "
              f"(`MAVHEALTH_NATIVE=python`, {rows[-1].get('python_source_replay_s')} s): same summary: "
              f"**{same_py}**."]
    (args.out / f"{stem}.md").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    start(main)
