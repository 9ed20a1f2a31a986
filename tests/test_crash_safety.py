"""Crash safety: a SIGKILL mid-run loses at most ~1 s, ``mavhealth recover`` rebuilds the MCAP, the summary
is written periodically; SIGTERM/SIGINT finish the outputs marked interrupted; write failures are said and
do not end monitoring. Real subprocesses and UDP loopback only."""

from __future__ import annotations

import errno
import json
import logging
import os
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zstandard
from mcap.reader import make_reader

# PACED_REPLAY: `mavhealth replay` in a real process, slowed down (a sleep per record) and printing the
# vehicle time of every record it has pushed, so that the test knows how far it got when it was killed (the
# wrapper the bench kills, too)
from bench.crash_trials import PACED as PACED_REPLAY
from mavhealth.cli import main
from mavhealth.errors import OutputError
from mavhealth.recover import recover
from mavhealth.sinks import McapSink

REPO = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(REPO), "MAVLINK20": "1"}
LOSS_BOUND_S = 1.5


@pytest.fixture(scope="module")
def sim_tlog(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("crash") / "sim60.tlog"
    subprocess.run([sys.executable, "-m", "sitl_stub", "--fast", "--tlog", str(path), "--duration", "60",
                    "--seed", "5", "-q"], cwd=REPO, env=ENV, check=True, timeout=60)
    return path


@pytest.fixture(scope="module")
def reference(sim_tlog, tmp_path_factory) -> dict:
    """Every message a complete replay of ``sim_tlog`` writes, by topic: [(log_time, data)]."""
    out = tmp_path_factory.mktemp("ref") / "ref.mcap"
    r = subprocess.run([sys.executable, "-m", "mavhealth", "replay", str(sim_tlog), "--mcap", str(out)],
                       cwd=REPO, env=ENV, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    return _messages(out)


def _messages(path: Path) -> dict:
    by_topic: dict[str, list] = {}
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
            by_topic.setdefault(channel.topic, []).append((message.log_time, bytes(message.data)))
    return by_topic


def _killed_replay(tlog: Path, mcap: Path, kill_at_s: float, sleep_s: float = 0.001) -> float:
    """Runs the paced replay, SIGKILLs it once it pushed a record of vehicle time >= ``kill_at_s``; the
    vehicle time of the last record it pushed."""
    proc = subprocess.Popen([sys.executable, "-c", PACED_REPLAY, str(sleep_s), "replay", str(tlog),
                             "--mcap", str(mcap), "--force"], cwd=REPO, env=ENV, stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)
    try:
        deadline = time.monotonic() + 30
        for line in proc.stdout:  # type: ignore[union-attr]
            if float(line) >= kill_at_s or time.monotonic() > deadline:
                break
        proc.send_signal(signal.SIGKILL)
        rest = proc.stdout.read().split()  # type: ignore[union-attr]  # what it printed before dying
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()  # type: ignore[union-attr]
    assert proc.returncode == -signal.SIGKILL
    return float(rest[-1]) if rest else float(line)


@pytest.mark.parametrize("kill_at_s", [9.0, 23.5])
def test_sigkill_mid_replay_loses_at_most_1_5_s_and_recover_rebuilds_it(sim_tlog, reference, tmp_path,
                                                                          kill_at_s):
    mcap = tmp_path / "killed.mcap"
    summary_path = tmp_path / "killed.summary.json"
    summary_path.write_text('{"stale": "a previous run"}')
    t_kill = _killed_replay(sim_tlog, mcap, kill_at_s)
    assert t_kill >= kill_at_s
    # the killed run's periodic summary replaced the previous run's at once, and says it is not the end
    summary = json.loads(summary_path.read_text())
    assert "stale" not in summary and summary["source"] == str(sim_tlog)
    assert summary["complete"] is False
    if t_kill > 22.0:  # a checkpoint every 1000 estimates (50 Hz) at least, besides every 2 s of wall time
        assert summary["estimates"] > 0
    before = mcap.read_bytes()
    assert main(["recover", str(mcap)]) == 0
    assert mcap.read_bytes() == before  # the input is never changed
    recovered = tmp_path / "killed.recovered.mcap"
    got = _messages(recovered)  # the indexed reader reads it
    limit_ns = round((t_kill - LOSS_BOUND_S) * 1e9)
    for topic, msgs in reference.items():
        want = [m for m in msgs if m[0] < limit_ns]
        have = set(got.get(topic, []))
        missing = [m for m in want if m not in have]
        assert not missing, f"{topic}: {len(missing)} of {len(want)} messages older than " \
                            f"{LOSS_BOUND_S} s before the kill are lost"
    newest = max(t for msgs in got.values() for t, _ in msgs) / 1e9
    assert t_kill - newest <= LOSS_BOUND_S
    with open(recovered, "rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert meta["mavhealth.recovered"]["from"] == str(mcap)
    assert summary_path.exists() and json.loads(summary_path.read_text())["complete"] is False  # kept


def test_recover_rebuilds_a_missing_summary_and_refuses_to_overwrite_its_input(sim_tlog, tmp_path):
    mcap = tmp_path / "k.mcap"
    t_kill = _killed_replay(sim_tlog, mcap, 12.0)
    (tmp_path / "k.summary.json").unlink()
    with pytest.raises(OutputError, match="must not replace"):
        recover(mcap, mcap)
    r = recover(mcap, tmp_path / "out" / "r.mcap")
    assert r.summary_rebuilt and r.messages > 0 and r.stopped
    s = json.loads((tmp_path / "k.summary.json").read_text())
    assert s["complete"] is False and s["recovered_from"] == str(mcap) and s["vehicle"] == "sitl-quad"
    assert s["estimates"] > 0 and abs(s["t_end_s"] - t_kill) <= LOSS_BOUND_S
    with open(tmp_path / "out" / "r.mcap", "rb") as f:
        reader = make_reader(f)
        assert json.loads(reader.get_summary().attachment_indexes and next(reader.iter_attachments()).data)[
            "recovered_from"] == str(mcap)
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["r.mcap"]  # no temporary file left


def test_recover_says_when_nothing_is_readable(tmp_path, capsys):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    assert main(["recover", str(bad)]) == 2
    assert str(bad) in capsys.readouterr().err
    assert not (tmp_path / "bad.recovered.mcap").exists()


def test_a_kill_loses_at_most_the_last_second_of_a_live_sink(tmp_path):
    """The sink on its own: after ~1 s of log time (or 0.5 s of wall time) the chunk is on the disk."""
    path = tmp_path / "live.mcap"
    sink = McapSink(path, 4, record="all")
    from mavhealth.events import InputMessage

    for i in range(300):  # 3 s of log time at 100 Hz
        sink.message(InputMessage(i / 100, "ATTITUDE", {"roll": 0.1 * i}))
    # no close: the process "dies" here; what is on the disk is read linearly
    r = recover(path, tmp_path / "r.mcap", tmp_path / "r.summary.json")
    assert r.messages >= 200 and r.end_ns / 1e9 >= 2.99 - 1.0
    sink.message(InputMessage(3.0, "ATTITUDE", {"roll": 0.0}))
    time.sleep(0.55)
    sink.message(InputMessage(3.001, "ATTITUDE", {"roll": 0.0}))  # wall time: flushed now
    assert recover(path, tmp_path / "r2.mcap", tmp_path / "r.summary.json").messages == 302
    sink.close()


# -- signals ------------------------------------------------------------------------------------------

@pytest.mark.parametrize(("sig", "rc", "name"), [(signal.SIGTERM, 143, "SIGTERM"),
                                                 (signal.SIGINT, 130, "SIGINT")])
def test_a_signal_finishes_the_outputs_marked_interrupted(sim_tlog, tmp_path, sig, rc, name):
    mcap = tmp_path / "sig.mcap"
    proc = subprocess.Popen([sys.executable, "-c", PACED_REPLAY, "0.001", "replay", str(sim_tlog),
                             "--mcap", str(mcap)], cwd=REPO, env=ENV, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        for line in proc.stdout:  # type: ignore[union-attr]
            if float(line) >= 8.0:
                break
        proc.send_signal(sig)
        proc.stdout.read()  # type: ignore[union-attr]
        err = proc.stderr.read()  # type: ignore[union-attr]
        proc.wait(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == rc, err
    summary = json.loads(mcap.with_suffix(".summary.json").read_text())
    assert summary["interrupted"] == name and summary["complete"] is True
    assert 8.0 <= summary["t_end_s"] < 50.0
    with open(mcap, "rb") as f:
        reader = make_reader(f)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        n = sum(1 for _ in reader.iter_messages())
    assert meta["mavhealth.counts"]["interrupted"] == name
    assert json.loads(meta["mavhealth.summary"]["interrupted"]) == name
    assert n > 0


def test_sigterm_during_a_chunk_flush_lets_the_flush_finish(sim_tlog, tmp_path, monkeypatch):
    """The handler only sets a flag during a run: the chunk being written when SIGTERM arrives is in the
    file, and the run ends at the next record with its outputs finished."""
    real = zstandard.ZstdCompressor
    state = {"chunks": 0}

    class SignallingCompressor:  # the MCAP's chunk compressor: the signal arrives while the 5th is written
        def __init__(self, **kwargs):
            self._real = real(**kwargs)

        def compress(self, data: bytes) -> bytes:
            state["chunks"] += 1
            if state["chunks"] == 5:
                os.kill(os.getpid(), signal.SIGTERM)  # delivered in the middle of this chunk's write
            return self._real.compress(data)

    # the compressor's module, not the sink: the sink is compiled (mavhealth/_native.py), its methods
    # cannot be replaced
    monkeypatch.setattr(zstandard, "ZstdCompressor", SignallingCompressor)
    mcap = tmp_path / "t.mcap"
    assert main(["replay", str(sim_tlog), "--mcap", str(mcap)]) == 143
    with open(mcap, "rb") as f:
        reader = make_reader(f)
        chunks = len(reader.get_summary().chunk_indexes)
        n = sum(1 for _ in reader.iter_messages())
    assert state["chunks"] >= 5 and chunks >= 5 and n > 0  # the 5th chunk, and any after it, are in
    assert json.loads(mcap.with_suffix(".summary.json").read_text())["interrupted"] == "SIGTERM"


# -- write failures ---------------------------------------------------------------------------------------

def test_an_unwritable_mcap_still_writes_the_summary_and_exits_2(sim_tlog, tmp_path, capsys):
    (tmp_path / "file").write_text("a regular file, not a directory")
    mcap = tmp_path / "file" / "x.mcap"
    summary_path = tmp_path / "s.json"
    assert main(["replay", str(sim_tlog), "--mcap", str(mcap), "--summary", str(summary_path)]) == 2
    cap = capsys.readouterr()
    s = json.loads(summary_path.read_text())
    assert s["complete"] is True and s["estimates"] > 0 and s["verdict"] == "healthy"
    assert [e["output"] for e in s["output_errors"]] == ["mcap"]
    assert str(mcap) in s["output_errors"][0]["error"]
    assert any("recording stopped" in n for n in s["notes"])
    assert f"wrote {summary_path}" in cap.out and str(mcap) not in cap.out.split("wrote")[1].splitlines()[0]
    assert "MCAP output failed" in cap.err and str(mcap) in cap.err


def test_an_unwritable_summary_is_said_and_exits_2(sim_tlog, tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    summary_path = tmp_path / "file" / "s.json"
    mcap = tmp_path / "ok.mcap"
    assert main(["replay", str(sim_tlog), "--mcap", str(mcap), "--summary", str(summary_path)]) == 2
    cap = capsys.readouterr()
    assert f"wrote {mcap}\n" in cap.out and str(summary_path) not in cap.out
    assert "summary output failed" in cap.err and str(summary_path) in cap.err
    with open(mcap, "rb") as f:
        assert sum(1 for _ in make_reader(f).iter_messages()) > 0


def test_a_full_disk_mid_flight_stops_only_the_recording_on_listen(tmp_path, caplog):
    """A file that can no longer grow mid-flight — a full disk; here the process's file-size limit, a real
    write error from the kernel (EFBIG; Python ignores SIGXFSZ) — stops the recording only."""
    from loopback import GcsReceiver, free_port

    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    limit = 16_000  # bytes: the MCAP outgrows it ~2 s into the flight; the 3 kB summary does not
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, hard))  # this process's files, from here
    sim_port = free_port()
    mcap = tmp_path / "live.mcap"
    with GcsReceiver(["NAMED_VALUE_FLOAT"]) as gcs:
        sim = subprocess.Popen([sys.executable, "-m", "sitl_stub", "--out", f"udpout:127.0.0.1:{sim_port}",
                                "--mission", "hover", "--duration", "30", "--speed", "3", "--seed", "3",
                                "-q"],
                               cwd=REPO, env=ENV)
        try:
            with caplog.at_level(logging.WARNING):
                rc = main(["listen", f"udpin:127.0.0.1:{sim_port}", "--gcs", f"udpout:127.0.0.1:{gcs.port}",
                           "--duration", "6", "--mcap", str(mcap)])
        finally:
            resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
            sim.terminate()
            sim.wait(timeout=10)
        received = list(gcs.messages)
    assert rc == 2  # monitored to the end; the recording is incomplete
    s = json.loads(mcap.with_suffix(".summary.json").read_text())
    assert s["complete"] is True and s["estimates"] > 0
    assert [e["output"] for e in s["output_errors"]] == ["mcap"]
    assert os.strerror(errno.EFBIG) in s["output_errors"][0]["error"]
    assert sum("recording stopped" in n for n in s["notes"]) == 1
    assert sum("recording stopped" in r.getMessage() for r in caplog.records) == 1  # said once
    # monitoring went on: the estimates kept coming after the failure, and the GCS kept getting LOE
    failed_t_s = s["output_errors"][0]["t_s"]
    assert s["t_end_s"] - failed_t_s > 2.0
    assert any(m.time_boot_ms / 1000 > failed_t_s + 2.0 for m in received)
    with open(mcap, "rb") as f:  # what was recorded before the disk filled is readable (finished or not)
        data = f.read()
    assert len(data) > 0
