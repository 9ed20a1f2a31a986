"""Replay cost in instructions: what one in-process replay executes per filter step, counted by valgrind.

    python -m bench.replay_instructions                      # this tree: bench/results/replay_instructions.*
    python -m bench.replay_instructions --tree ../old-checkout   # and another checkout, side by side

Wall times on a shared VM vary by ±30 % from minute to minute (``bench/replay_speed.py`` says how it
copes); the number of instructions a run executes does not (±0.5 % here), so this is how a change to
the per-step code is measured. A 40 s simulator box flight (2,000 filter steps, a 0.3 step fault on
motor 1 at 20 s) is replayed in process, the CLI's outputs (MCAP and summary) included, under
``valgrind --tool=cachegrind --cache-sim=no``: once, and three times, in fresh interpreters; the
difference over two is one replay without the imports and first-call costs (the replays read a clock
of fixed ticks, :data:`CLOCK_TICK_S`, so what a run does on wall time comes at the same steps in every
run and every tree: two runs of this tree's pair of replays came 0.2 % apart per step, where the
checkpoints valgrind's slowdown brought had moved it 1–2 %). Needs valgrind on the
PATH; another ``--tree`` needs its compiled filter core built (``pip install -e`` there, or the .so
copied into its ``mavhealth/filters``), and must have ``bench.replay_speed.in_process``.

The stage table: the compiled modules call one another in C, where no timer can be put, so the stages of
this tree's compiled build are counted by ``valgrind --tool=callgrind``: the inclusive instructions of
each stage's compiled entry points (:data:`STAGES`; health = the monitor's ``feed`` less the aligner and
the filter it calls), (3 replays − 1 replay) / 2 like the totals, and turned into µs at the mean speed of
the same replay timed outside valgrind (an estimate: stages differ in instructions per cycle).
"""

from __future__ import annotations

import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from bench._common import REPO, add_out, parser, start, write_results

FLIGHT = ["--fast", "--mission", "box", "--duration", "40", "--seed", "3", "--fault", "1:step:0.3@20"]
# The driver replaces time.monotonic (before mavhealth is imported) by a clock that advances CLOCK_TICK_S
# at each reading: what a run does on wall time (the summary's checkpoints every 2 s, the MCAP's chunk
# flushes) then comes at the same steps in every run and every tree, as it does outside valgrind (none of
# either in a replay of this flight, which takes well under 2 s), instead of 7–9 times a replay under
# valgrind's slowdown, by its luck (±1–2 % of a step's instructions between runs).
CLOCK_TICK_S = 1e-4
DRIVER = """
import os, sys, tempfile
import functools, itertools, time
time.monotonic = functools.partial(next, itertools.count(0.0, float(sys.argv[3])))  # C calls: cheap
sys.path.insert(0, os.getcwd())
os.environ.setdefault("MAVLINK20", "1")
from pathlib import Path
from threadpoolctl import threadpool_limits
threadpool_limits(1)
from bench.replay_speed import in_process
for _ in range(int(sys.argv[2])):
    wall, steps, _, _ = in_process(Path(sys.argv[1]), Path(tempfile.mkdtemp()))
print("steps", steps)
import mavhealth
if (Path(mavhealth.__file__).parent / "_native.py").exists():
    from mavhealth import _native
    print("native", _native.mode)
else:  # a checkout from before the compiled modules
    print("native none")
"""


def instructions(tree: Path, tlog: Path, replays: int, native: str = "auto") -> tuple[int, int, str]:
    """(instructions, steps, which modules ran: compiled / python / none) of a fresh interpreter in
    ``tree`` running ``replays`` replays of ``tlog`` (``native``: its ``MAVHEALTH_NATIVE``)."""
    cmd = ["valgrind", "--tool=cachegrind", "--cache-sim=no", "--cachegrind-out-file=/dev/null",
           sys.executable, "-c", DRIVER, str(tlog), str(replays), str(CLOCK_TICK_S)]
    out = subprocess.run(cmd, cwd=tree, capture_output=True, text=True,
                         env={**os.environ, "PYTHONPATH": str(tree), "MAVHEALTH_NATIVE": native})
    refs = re.search(r"I\s+refs:\s+([\d,]+)", out.stderr)
    steps = re.search(r"steps (\d+)", out.stdout)
    mode = re.search(r"native (\w+)", out.stdout)
    if out.returncode != 0 or refs is None or steps is None or mode is None:
        raise RuntimeError(f"{tree}: the replay under valgrind failed: {out.stderr[-800:]}")
    return int(refs.group(1).replace(",", "")), int(steps.group(1)), mode.group(1)


# Each stage's compiled entry points (mypyc's C names: CPyDef_<module>___<Class>___<method>), counted
# inclusively; none of them calls another of the same stage, so their sums do not count anything twice.
STAGES = {
    "decode": [r"CPyDef_tlog_____iter__\w*TlogSource_gen_____mypyc_generator_helper__"],
    "monitor": [r"CPyDef_monitor___HealthMonitor___feed"],
    "align": [r"CPyDef_align___Aligner___push"],
    "filter": [r"CPyDef_estimator___Estimator___step"],
    "recording": [r"CPyDef_writer___McapSink___(estimate|alert|notice|message)"],
    "summary": [r"CPyDef_builder___SummaryBuilder___(estimate|alert)",
                r"CPyDef_sink___SummarySink___(estimate|alert|message)"],
    "checkpoints": [r"CPyDef_runner___Session___checkpoint"],
    "close": [r"CPyDef_runner___Session___close"],
    "run": [r"CPyDef_runner___run"],
}
_INCLUSIVE = re.compile(r"^\s*([\d,]+) \([ \d.]+%\)\s+\S*?:(\w+) \[")


def callgrind_stages(tlog: Path, replays: int) -> tuple[dict[str, int], dict[str, int]]:
    """Inclusive instructions of :data:`STAGES`' functions in a fresh interpreter of this tree running
    ``replays`` replays of ``tlog`` under callgrind (compiled modules only), and the checkpoint count
    (``calls``)."""
    with tempfile.TemporaryDirectory() as tmp:
        out_file = Path(tmp) / "callgrind.out"
        cmd = ["valgrind", "--tool=callgrind", f"--callgrind-out-file={out_file}", sys.executable, "-c",
               DRIVER, str(tlog), str(replays), str(CLOCK_TICK_S)]
        run = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True,
                             env={**os.environ, "PYTHONPATH": str(REPO), "MAVHEALTH_NATIVE": "compiled"})
        if run.returncode != 0:
            raise RuntimeError(f"the replay under callgrind failed: {run.stderr[-800:]}")
        annotate = ["callgrind_annotate", "--inclusive=yes", "--auto=no", "--threshold=100"]
        flat = subprocess.run([*annotate, str(out_file)], capture_output=True, text=True, check=True).stdout
        tree = subprocess.run([*annotate, "--tree=calling", str(out_file)], capture_output=True, text=True,
                              check=True).stdout
    cost: dict[str, int] = {}
    for line in flat.splitlines():
        m = _INCLUSIVE.match(line)
        if m is not None:
            cost.setdefault(m.group(2), int(m.group(1).replace(",", "")))
    stages = {}
    for stage, patterns in STAGES.items():
        names = [f for f in cost if any(re.fullmatch(p, f) for p in patterns)]
        if not names:
            raise RuntimeError(f"callgrind: no compiled function of stage {stage!r} ({patterns}); renamed?")
        stages[stage] = sum(cost[f] for f in names)
    calls = re.findall(r"CPyDef_runner___Session___checkpoint \((\d[\d,]*)x\)", tree)
    return stages, {"checkpoints": sum(int(c.replace(",", "")) for c in calls)}


def stage_table(tlog: Path, steps: int) -> dict:
    """Instructions and estimated µs per filter step of each stage of this tree's compiled build."""
    from bench.replay_speed import in_process

    one, calls_one = callgrind_stages(tlog, 1)
    three, calls_three = callgrind_stages(tlog, 3)
    per = {k: (three[k] - one[k]) / 2 / steps for k in three}
    per["health"] = per.pop("monitor") - per["align"] - per["filter"]
    per["session"] = per["run"] - sum(v for k, v in per.items() if k != "run")
    walls = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(5):
            walls.append(in_process(tlog, Path(tmp) / str(i))[0])
    ns_per_instruction = min(walls) / (per["run"] * steps) * 1e9
    order = ["decode", "align", "filter", "health", "recording", "summary", "checkpoints", "session"]
    return {"instructions_per_step": {k: round(per[k]) for k in [*order, "close", "run"]},
            "us_per_step": {k: round(per[k] * ns_per_instruction / 1e3, 1) for k in [*order, "close", "run"]},
            "instructions_per_us": round(1e3 / ns_per_instruction, 1), "wall_s": walls,
            "checkpoints_per_replay": (calls_three["checkpoints"] - calls_one["checkpoints"]) / 2,
            "order": order}


def git_head(tree: Path) -> str:
    out = subprocess.run(["git", "-C", str(tree), "rev-parse", "--short", "HEAD"], capture_output=True,
                         text=True)
    return out.stdout.strip() or "?"


def main(argv: list[str] | None = None) -> int:
    from sitl_stub.__main__ import main as sim_main

    ap = parser(__doc__, quick=False)
    ap.add_argument("--tree", type=Path, action="append", default=[],
                    help="another checkout to measure beside this one (repeatable)")
    add_out(ap)
    args = ap.parse_args(argv)
    if shutil.which("valgrind") is None:
        raise SystemExit("bench.replay_instructions: needs valgrind on the PATH")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tlog = Path(tmp) / "box40.tlog"
        sim_main([*FLIGHT, "--tlog", str(tlog), "-q"])
        # the other trees as they are; this one's Python source, then as it runs (its compiled modules)
        runs = [(tree, "auto") for tree in args.tree] + [(REPO, "python"), (REPO, "auto")]
        for tree, native in runs:
            tree = tree.resolve()
            one, steps, mode = instructions(tree, tlog, 1, native)
            three, _, _ = instructions(tree, tlog, 3, native)
            per_replay = (three - one) // 2
            rows.append({"tree": str(tree), "commit": git_head(tree), "modules": mode, "steps": steps,
                         "instructions_per_replay": per_replay,
                         "instructions_per_step": round(per_replay / steps)})
            print(rows[-1], flush=True)
        stages = stage_table(tlog, rows[-1]["steps"]) if rows[-1]["modules"] == "compiled" else None
    base = rows[0]["instructions_per_replay"]
    for r in rows:
        r["vs_first"] = round(r["instructions_per_replay"] / base - 1.0, 4)
    lines = ["# Replay cost in instructions (valgrind)", "",
             "Produced by `python -m bench.replay_instructions"
             + "".join(" --tree <a checkout of " + r["commit"] + ">" for r in rows[:-2]) + f"` on "
             f"{platform.machine()}, "
             f"Python {platform.python_version()}: one in-process replay (MCAP and summary written) of a "
             "40 s simulator box flight, `valgrind --tool=cachegrind --cache-sim=no`, (3 replays − 1 "
             "replay) / 2 in fresh interpreters. Modules: whether the modules of mavhealth/_native.py ran "
             "compiled (mypyc) or from their Python source (`MAVHEALTH_NATIVE=python`; none: a checkout "
             "from before them).", "",
             "| commit | modules | steps | instructions per replay | per filter step | vs the first row |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['commit']} | {r['modules']} | {r['steps']} | {r['instructions_per_replay']:,} | "
                     f"{r['instructions_per_step']:,} | {100 * r['vs_first']:+.1f} % |")
    if stages is None:
        lines += ["", "No stage table: this tree's compiled modules did not run (not built, or stale)."]
    else:
        order = stages["order"]
        ins, us = stages["instructions_per_step"], stages["us_per_step"]
        lines += ["", "Stages of this tree's compiled build per filter step (`valgrind --tool=callgrind`, "
                  "inclusive instructions of each stage's compiled entry points, bench/replay_instructions."
                  "STAGES; health: the monitor less the aligner and the filter it calls), and µs at the "
                  f"replay's mean speed outside valgrind ({stages['instructions_per_us']} instructions/µs, "
                  f"the best of {len(stages['wall_s'])} in-process replays): an estimate, stages differ in "
                  "instructions per cycle (the wall clock's \"recording alone\" in replay_speed.md is "
                  "the measured one). Checkpoints: the summary so far, rewritten every 1,000 estimates "
                  f"or 2 s of wall time: {stages['checkpoints_per_replay']:g} a replay (the driver's clock "
                  f"advances {CLOCK_TICK_S * 1e3:g} ms at each reading, so that what depends on wall time "
                  "comes at the same steps in every run and tree); close: finishing both files, once per "
                  "replay.", "",
                  "| | " + " | ".join(order) + " | all | close (per replay) |",
                  "|---" * (len(order) + 3) + "|",
                  "| instructions | " + " | ".join(f"{ins[k]:,}" for k in order)
                  + f" | {ins['run']:,} | {ins['close'] * rows[-1]['steps']:,} |",
                  "| µs (estimate) | " + " | ".join(f"{us[k]}" for k in order)
                  + f" | {us['run']} | {round(us['close'] * rows[-1]['steps'] / 1e3, 1)} ms |"]
    write_results(args.out, "replay_instructions", {"flight": FLIGHT, "rows": rows, "stages": stages,
                                                     "machine": platform.machine(),
                                                     "python": platform.python_version()}, lines)
    return 0


if __name__ == "__main__":
    start(main)
