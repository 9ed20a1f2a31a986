"""SIGKILL mid-replay and mid-listen: what a kill loses, and whether ``mavhealth recover`` rebuilds it.

    python -m bench.crash_trials [--quick]    # bench/results/crash_trials{,_quick}.{md,json}

Each trial runs ``mavhealth`` in a real process wrapped so that it prints the vehicle time of every
record it has pushed, SIGKILLs it at a seeded random point, then runs ``mavhealth recover`` on the MCAP
it left. Per trial: the vehicle time of the last record pushed (``t_kill``), the newest message of the
recovered MCAP, and whether every message that a complete run writes with a time older than
``t_kill − 1.5 s`` is in the recovered file (replay: against a complete replay of the same tlog; listen:
the /mavlink streams that carry their own time — ATTITUDE, LOCAL_POSITION_NED, SERVO_OUTPUT_RAW — against
the tlog the simulator wrote while it streamed); whether the periodic
summary exists (marked ``complete: false``) and the recovered file reads with ``make_reader``.
Replay trials replay a 60 s simulator tlog slowed by a sleep per record; listen trials listen on UDP
loopback (127.0.0.1) to the simulator at 2× real time. Bounded: each trial ends within 60 s.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from bench._common import REPO, RESULTS, parser, start

ENV = {**os.environ, "PYTHONPATH": str(REPO), "MAVLINK20": "1"}
LOSS_BOUND_S = 1.5
TIMED_TOPICS = ("/mavlink/ATTITUDE", "/mavlink/LOCAL_POSITION_NED", "/mavlink/SERVO_OUTPUT_RAW")
# `mavhealth ARGS` slowed down: after the run takes each record, its log time is printed and the process
# sleeps argv[1] s. It wraps the source that `run` is given (the runner itself is compiled: its methods
# cannot be replaced; `run` is looked up in mavhealth.runner by the commands at each call)
PACED = """
import sys, time
import mavhealth.runner as runner

class Paced:
    def __init__(self, source, monitor):
        self._source, self._monitor = source, monitor
    def __getattr__(self, name):
        return getattr(self._source, name)
    def __iter__(self):
        for rec, msg in self._source:
            yield rec, msg  # back here once the run has pushed it
            sys.stdout.write(f"{runner._t_of(rec, self._monitor)!r}\\n")
            sys.stdout.flush()
            time.sleep(float(sys.argv[1]))

run = runner.run
runner.run = lambda source, monitor, *args, **kwargs: run(Paced(source, monitor), monitor, *args, **kwargs)
from mavhealth.cli import main
raise SystemExit(main(sys.argv[2:]))
"""


def _messages(path: Path) -> dict:
    by_topic: dict[str, set] = {}
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
            by_topic.setdefault(channel.topic, set()).add((message.log_time, bytes(message.data)))
    return by_topic


def _kill(cmd: list[str], kill_at_s: float, deadline_s: float = 60.0) -> float | None:
    """Runs ``cmd`` (the paced wrapper), SIGKILLs it once it pushed a record of vehicle time >=
    ``kill_at_s``; the vehicle time of the last record it pushed (None: it never got there)."""
    proc = subprocess.Popen(cmd, cwd=REPO, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                            text=True)
    last = None
    try:
        end = time.monotonic() + deadline_s
        for line in proc.stdout:  # type: ignore[union-attr]
            t = _time_of(line)
            last = t if t is not None else last
            if (last is not None and last >= kill_at_s) or time.monotonic() > end:
                break
        proc.send_signal(signal.SIGKILL)
        rest = [t for t in map(_time_of, proc.stdout.read().splitlines()) if t is not None]  # type: ignore
        proc.wait(timeout=10)
        if rest:
            last = rest[-1]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()  # type: ignore[union-attr]
    return last


def _time_of(line: str) -> float | None:
    """A line the paced wrapper printed (a vehicle time), or None for the run's own output (the table)."""
    try:
        return float(line)
    except ValueError:
        return None


def _judge(kind: str, trial: int, kill_at: float, t_kill: float | None, mcap: Path, reference: dict,
           topics: tuple[str, ...] | None) -> dict:
    row = {"kind": kind, "trial": trial, "kill_at_s": round(kill_at, 2),
           "t_kill_s": None if t_kill is None else round(t_kill, 2)}
    summary = mcap.with_suffix(".summary.json")
    row["periodic_summary"] = summary.exists() and json.loads(summary.read_text()).get("complete") is False
    r = subprocess.run([sys.executable, "-m", "mavhealth", "recover", str(mcap)], cwd=REPO, env=ENV,
                       capture_output=True, text=True, timeout=60)
    recovered = mcap.with_name(mcap.stem + ".recovered.mcap")
    row["recover_rc"] = r.returncode
    try:
        got = _messages(recovered)
        row["reads"] = True
    except Exception as exc:  # a defect: reported
        row["reads"], row["error"] = False, f"{type(exc).__name__}: {exc}"[:200]
        return row
    newest = max((t for msgs in got.values() for t, _ in msgs), default=0) / 1e9
    row["newest_s"] = round(newest, 2)
    row["lost_s"] = None if t_kill is None else round(t_kill - newest, 2)
    missing = 0
    if t_kill is not None:
        limit_ns = round((t_kill - LOSS_BOUND_S) * 1e9)
        for topic, msgs in reference.items():
            if topics is not None and topic not in topics:
                continue
            missing += sum(1 for m in msgs if m[0] < limit_ns and m not in got.get(topic, set()))
    row["missing_older_than_1_5_s"] = missing
    row["ok"] = bool(t_kill is not None and row["reads"] and row["periodic_summary"] and missing == 0
                     and r.returncode == 0)
    return row


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__, quick_help="2 trials of each kind")
    args = ap.parse_args(argv)
    n = 2 if args.quick else 10
    rng = np.random.default_rng(2026)
    rows = []
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        tlog = tmp / "sim60.tlog"
        subprocess.run([sys.executable, "-m", "sitl_stub", "--fast", "--tlog", str(tlog), "--duration", "60",
                        "--seed", "5", "-q"], cwd=REPO, env=ENV, check=True, timeout=120)
        ref_mcap = tmp / "ref.mcap"
        subprocess.run([sys.executable, "-m", "mavhealth", "replay", str(tlog), "--mcap", str(ref_mcap),
                        "--record", "used"],
                       cwd=REPO, env=ENV, capture_output=True, timeout=120)
        reference = _messages(ref_mcap)
        for k in range(n):  # replay
            kill_at = float(rng.uniform(5.0, 55.0))
            mcap = tmp / f"replay{k}.mcap"
            t_kill = _kill([sys.executable, "-c", PACED, "0.001", "replay", str(tlog), "--mcap", str(mcap),
                            "--record", "used"],
                           kill_at)
            rows.append(_judge("replay", k, kill_at, t_kill, mcap, reference, None))
            print(rows[-1], flush=True)
        for k in range(n):  # listen: the simulator streams at 2x, its own tlog is the reference
            kill_at = float(rng.uniform(8.0, 35.0))
            port = _free_port()
            sim_tlog = tmp / f"live{k}.tlog"
            sim = subprocess.Popen([sys.executable, "-m", "sitl_stub", "--out", f"udpout:127.0.0.1:{port}",
                                    "--tlog", str(sim_tlog), "--duration", "45", "--speed", "2", "--seed",
                                    str(10 + k), "-q"], cwd=REPO, env=ENV)
            mcap = tmp / f"listen{k}.mcap"
            try:
                t_kill = _kill([sys.executable, "-c", PACED, "0", "listen", f"udpin:127.0.0.1:{port}",
                                "--mcap", str(mcap), "--duration", "40", "--no-send", "--record", "used"],
                               kill_at)
            finally:
                sim.terminate()
                sim.wait(timeout=10)
            ref_live = tmp / f"listen{k}_ref.mcap"
            subprocess.run([sys.executable, "-m", "mavhealth", "replay", str(sim_tlog), "--mcap",
                            str(ref_live), "--record", "used"], cwd=REPO, env=ENV, capture_output=True,
                           timeout=120)
            # the streams that carry their own vehicle time: HEARTBEAT, SYS_STATUS, PARAM_VALUE … are
            # stamped with the time of the step they arrive after, which differs between a live run and
            # a replay of the same messages (and parameters arrive live only when asked for)
            live_ref = {t: m for t, m in _messages(ref_live).items() if t in TIMED_TOPICS}
            # what the listener received of these streams can differ from the tlog only by UDP loss:
            # compare message times, not bytes (the live run's fields are the same messages)
            rows.append(_judge_listen(k, kill_at, t_kill, mcap, live_ref))
            print(rows[-1], flush=True)
    wall_s = round(time.perf_counter() - t0, 1)
    name = "crash_trials_quick" if args.quick else "crash_trials"
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"{name}.json").write_text(json.dumps({"wall_s": wall_s, "rows": rows}, indent=1) + "\n")
    lines = [f"# SIGKILL mid-run{' (quick)' if args.quick else ''}", "",
             f"Produced by `python -m bench.crash_trials{' --quick' if args.quick else ''}` in {wall_s} s. "
             "t_kill: vehicle time of the last record the killed process pushed; lost: t_kill − the newest "
             "message of the recovered MCAP; missing: messages older than t_kill − 1.5 s that a complete run "
             "writes and the recovered file lacks.", "",
             "| kind | trials | all ok | lost (s) median / max | missing (max) | periodic summary "
             "| recovered reads |",
             "|---|---|---|---|---|---|---|"]
    for kind in ("replay", "listen"):
        sel = [r for r in rows if r["kind"] == kind]
        lost = [r["lost_s"] for r in sel if r.get("lost_s") is not None]
        med, worst = (float(np.median(lost)), max(lost)) if lost else (float("nan"), float("nan"))
        lines.append(f"| {kind} | {len(sel)} | {sum(r['ok'] for r in sel)}/{len(sel)} | "
                     f"{med:.2f} / {worst:.2f} | "
                     f"{max((r.get('missing_older_than_1_5_s', 0) for r in sel), default=0)} | "
                     f"{sum(bool(r['periodic_summary']) for r in sel)}/{len(sel)} | "
                     f"{sum(bool(r['reads']) for r in sel)}/{len(sel)} |")
    (RESULTS / f"{name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0 if all(r["ok"] for r in rows) else 1


def _judge_listen(k: int, kill_at: float, t_kill: float | None, mcap: Path, live_ref: dict) -> dict:
    """As :func:`_judge`, comparing the /mavlink streams by message time (UDP may drop a packet the
    simulator's own tlog has: a message the listener never received is not the kill's loss)."""
    row = _judge("listen", k, kill_at, t_kill, mcap, {}, ())
    if not row.get("reads") or t_kill is None:
        return row
    got = _messages(mcap.with_name(mcap.stem + ".recovered.mcap"))
    limit_ns = round((t_kill - LOSS_BOUND_S) * 1e9)
    missing = 0
    for topic, msgs in live_ref.items():
        have = {t for t, _ in got.get(topic, set())}
        want = sorted(t for t, _ in msgs if t < limit_ns)
        # received before the kill: the listener's own first message time of this topic bounds the start
        first = min(have, default=None)
        missing += sum(1 for t in want if first is not None and t >= first and t not in have)
    row["missing_older_than_1_5_s"] = missing
    row["ok"] = bool(row["reads"] and row["periodic_summary"] and row["recover_rc"] == 0 and missing <= 0.02 *
                     max(1, sum(len(v) for v in live_ref.values())))
    row["note"] = "listen: missing counts UDP loss too; ok allows 2 % of the streams' messages"
    return row


if __name__ == "__main__":
    start(main)
