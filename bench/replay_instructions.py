"""Replay cost in instructions: what one in-process replay executes per filter step, counted by valgrind.

    python -m bench.replay_instructions                      # this tree: bench/results/replay_instructions.*
    python -m bench.replay_instructions --tree ../old-checkout   # and another checkout, side by side

Wall times on a shared VM vary by ±30 % from minute to minute (``bench/replay_speed.py`` says how it
copes); the number of instructions a run executes does not (±0.5 % here), so this is how a change to
the per-step code is measured. A 40 s simulator box flight (2,000 filter steps, a 0.3 step fault on
motor 1 at 20 s) is replayed in process, the CLI's outputs (MCAP and summary) included, under
``valgrind --tool=cachegrind --cache-sim=no``: once, and three times, in fresh interpreters; the
difference over two is one replay without the imports and first-call costs. Needs valgrind on the
PATH; another ``--tree`` needs its compiled filter core built (``pip install -e`` there, or the .so
copied into its ``mavhealth/filters``), and must have ``bench.replay_speed.in_process``.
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
DRIVER = """
import os, sys, tempfile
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
           sys.executable, "-c", DRIVER, str(tlog), str(replays)]
    out = subprocess.run(cmd, cwd=tree, capture_output=True, text=True,
                         env={**os.environ, "PYTHONPATH": str(tree), "MAVHEALTH_NATIVE": native})
    refs = re.search(r"I\s+refs:\s+([\d,]+)", out.stderr)
    steps = re.search(r"steps (\d+)", out.stdout)
    mode = re.search(r"native (\w+)", out.stdout)
    if out.returncode != 0 or refs is None or steps is None or mode is None:
        raise RuntimeError(f"{tree}: the replay under valgrind failed: {out.stderr[-800:]}")
    return int(refs.group(1).replace(",", "")), int(steps.group(1)), mode.group(1)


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
    write_results(args.out, "replay_instructions", {"flight": FLIGHT, "rows": rows,
                                                     "machine": platform.machine(),
                                                     "python": platform.python_version()}, lines)
    return 0


if __name__ == "__main__":
    start(main)
