"""The shell's habits: -v / -q on either side of the subcommand, help on every option, a progress bar
only on a terminal, outputs that never overwrite each other silently, and one clear line (exit 2, no
traceback, no pymavlink noise) for the mistakes a user makes."""

import argparse
import ast
import json
import os
import pty
import select
import socket
import subprocess
import sys
import threading
import time
from argparse import Namespace
from pathlib import Path

import numpy as np
import pytest

from mavhealth.cli import build_parser, main
from mavhealth.cli.commands import _outputs
from sitl_stub.__main__ import main as sim_main

REPO = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(REPO)}


@pytest.fixture(scope="module")
def tlog(tmp_path_factory):
    """A short simulator flight (about 12 s, a takeoff and a hover)."""
    path = tmp_path_factory.mktemp("habits") / "flight.tlog"
    assert sim_main(["--fast", "--tlog", str(path), "-q", "--mission", "takeoff-hover-land",
                     "--duration", "12", "--seed", "3"]) == 0
    return path


def _parsers(parser):
    """The main parser and every subcommand's, at any depth, with their command path."""
    todo = [((), parser)]
    while todo:
        path, p = todo.pop()
        yield path, p
        for action in p._actions:
            if isinstance(action, argparse._SubParsersAction):
                todo.extend(((*path, name), child) for name, child in action.choices.items())


# --- -v / -q and help --------------------------------------------------------------------------------

@pytest.mark.parametrize("argv, verbose, quiet", [
    (["replay", "x.tlog"], False, False),
    (["-v", "replay", "x.tlog"], True, False),
    (["replay", "x.tlog", "-v"], True, False),
    (["replay", "-q", "x.tlog"], False, True),
    (["-q", "listen", "udpin:0.0.0.0:14550"], False, True),
    (["listen", "udpin:0.0.0.0:14550", "--quiet"], False, True),
    (["demo", "-v"], True, False),
    (["baseline", "x.tlog", "-q"], False, True),
    (["recover", "x.mcap", "-v"], True, False),
])
def test_v_and_q_go_before_or_after_the_subcommand(argv, verbose, quiet):
    args = build_parser().parse_args(argv)
    assert (args.verbose, args.quiet) == (verbose, quiet)


def test_every_subcommand_takes_v_and_q():
    missing = [" ".join(path) for path, p in _parsers(build_parser())
               if not {"-v", "-q"} <= set(p._option_string_actions)]
    assert missing == []


def test_v_and_q_together_are_refused(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["replay", "x.tlog", "-v", "-q"])
    assert exc.value.code == 2 and "-v and -q" in capsys.readouterr().err


def test_every_option_of_every_subcommand_has_help():
    bare = [f"mavhealth {' '.join(path)}: {a.option_strings or a.dest}"
            for path, p in _parsers(build_parser()) for a in p._actions if not (a.help or "").strip()]
    assert bare == []


def test_the_rate_is_4_hz_by_default_and_more_may_be_asked(capsys):
    from mavhealth.sinks.gcs import DEFAULT_RATE_HZ, GcsSink

    assert DEFAULT_RATE_HZ == 4.0 and GcsSink([], 1).period_s == pytest.approx(0.25)
    assert build_parser().parse_args(["replay", "x.tlog"]).rate is None  # the sink's 4 Hz
    assert "default 4" in build_parser()._subparsers._group_actions[0].choices["replay"].format_help()
    assert build_parser().parse_args(["replay", "x.tlog", "--rate", "10"]).rate == 10.0
    for bad in ("0", "-1", "nan", "fast"):
        with pytest.raises(SystemExit):
            build_parser().parse_args(["replay", "x.tlog", "--rate", bad])
        assert "--rate: expected a rate in Hz > 0" in capsys.readouterr().err


# --- the progress bar -------------------------------------------------------------------------------

def _replay_on_a_pty(tlog, tmp_path, *extra) -> tuple[int, str]:
    """``mavhealth replay`` with its stderr on a pseudo-terminal; its exit code and what the terminal got."""
    master, slave = pty.openpty()
    proc = subprocess.Popen([sys.executable, "-m", "mavhealth", "replay", str(tlog), "--logs",
                             str(tmp_path / "logs"), *extra], stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=slave, cwd=tmp_path, env=ENV)
    os.close(slave)
    got = b""
    deadline = time.monotonic() + 20
    try:
        while time.monotonic() < deadline:
            if select.select([master], [], [], 0.1)[0]:
                try:
                    data = os.read(master, 4096)
                except OSError:  # EIO: the child closed the terminal
                    break
                if not data:
                    break
                got += data
            elif proc.poll() is not None:
                break
        rc = proc.wait(timeout=10)
    finally:
        os.close(master)
    return rc, got.decode("utf-8", "replace")


def test_a_replay_shows_a_progress_bar_on_a_terminal(tlog, tmp_path):
    rc, term = _replay_on_a_pty(tlog, tmp_path)
    assert rc == 0, term
    assert "\rreplay [" in term and "100.0 %" in term and " estimates" in term
    assert term.rstrip().endswith("estimates")  # the bar's last state, ended by a newline


def test_no_progress_bar_with_q_even_on_a_terminal(tlog, tmp_path):
    rc, term = _replay_on_a_pty(tlog, tmp_path, "-q")
    assert rc == 0 and "replay [" not in term and term.strip() == "", term


def test_no_progress_bar_when_stderr_is_not_a_terminal(tlog, tmp_path):
    proc = subprocess.run([sys.executable, "-m", "mavhealth", "replay", str(tlog), "--logs", str(tmp_path)],
                          capture_output=True, text=True, timeout=30, cwd=tmp_path, env=ENV)
    assert proc.returncode == 0 and "replay [" not in proc.stderr and "\r" not in proc.stderr
    assert "verdict: HEALTHY" in proc.stdout


# --- outputs never overwrite each other silently ---------------------------------------------------------

def test_two_logs_of_the_same_name_get_two_sets_of_outputs(tlog, tmp_path, capsys):
    """ArduPilot names every vehicle's logs 1.BIN, 2.BIN...: the second 1 gets logs/1-2.*, said."""
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir(), b.mkdir()
    (a / "1.tlog").write_bytes(tlog.read_bytes())
    (b / "1.tlog").write_bytes(tlog.read_bytes())
    logs = tmp_path / "logs"
    assert main(["replay", str(a / "1.tlog"), "--logs", str(logs)]) == 0
    first = capsys.readouterr().out
    assert "taken" not in first and f"wrote {logs / '1.mcap'} and {logs / '1.summary.json'}" in first
    before = (logs / "1.mcap").read_bytes()
    assert main(["replay", str(b / "1.tlog"), "--logs", str(logs)]) == 0
    second = capsys.readouterr().out
    assert f"{logs / '1.mcap'} is taken" in second and f"this run writes {logs / '1-2.mcap'}" in second
    assert f"wrote {logs / '1-2.mcap'} and {logs / '1-2.summary.json'}" in second
    assert (logs / "1.mcap").read_bytes() == before  # the first run's outputs are as they were
    assert json.loads((logs / "1.summary.json").read_text())["source"] == str(a / "1.tlog")
    assert json.loads((logs / "1-2.summary.json").read_text())["source"] == str(b / "1.tlog")
    assert main(["replay", str(b / "1.tlog"), "--logs", str(logs), "-q"]) == 0
    assert (logs / "1-3.mcap").stat().st_size > 0
    assert main(["replay", str(b / "1.tlog"), "--logs", str(logs), "--force"]) == 0  # overwrites 1.*
    assert json.loads((logs / "1.summary.json").read_text())["source"] == str(b / "1.tlog")
    assert sorted(p.name for p in logs.iterdir()) == sorted(
        f"1{n}.{kind}" for n in ("", "-2", "-3") for kind in ("mcap", "summary.json"))


def test_a_summary_alone_takes_its_name_too(tmp_path):
    """A run that estimated nothing leaves a summary and no MCAP: its name is taken all the same."""
    (tmp_path / "1.summary.json").write_text("{}")
    outs = _outputs(Namespace(mcap=None, summary=None, logs=str(tmp_path), force=False), "1")
    try:
        assert outs.mcap == tmp_path / "1-2.mcap" and outs.summary == tmp_path / "1-2.summary.json"
    finally:
        outs.release()


def test_runs_started_together_take_different_names_and_leave_nothing_unused(tmp_path):
    args = Namespace(mcap=None, summary=None, logs=str(tmp_path), force=False)
    one, two = _outputs(args, "1"), _outputs(args, "1")  # the first holds its name until it ends
    assert (one.mcap.name, two.mcap.name) == ("1.mcap", "1-2.mcap")
    one.release(), two.release()
    assert list(tmp_path.iterdir()) == []  # neither wrote anything: no empty MCAP is left


def test_an_existing_mcap_or_summary_given_is_refused_unless_force(tlog, tmp_path, capsys):
    mcap = tmp_path / "out.mcap"
    mcap.write_bytes(b"an earlier run's")
    assert main(["replay", str(tlog), "--mcap", str(mcap)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"mavhealth: --mcap {mcap}: exists") and "--force" in err[0]
    assert mcap.read_bytes() == b"an earlier run's" and not mcap.with_suffix(".summary.json").exists()
    summary = tmp_path / "s.json"
    summary.write_text("{}")
    assert main(["replay", str(tlog), "--mcap", str(tmp_path / "new.mcap"), "--summary", str(summary)]) == 2
    assert f"--summary {summary}: exists" in capsys.readouterr().err and summary.read_text() == "{}"
    assert not (tmp_path / "new.mcap").exists()
    assert main(["replay", str(tlog), "--mcap", str(mcap), "--force"]) == 0
    assert mcap.read_bytes()[:8] == b"\x89MCAP0\r\n"


def test_the_summary_beside_a_new_mcap_given_is_not_overwritten_either(tlog, tmp_path, capsys):
    (tmp_path / "out.summary.json").write_text("{}")
    assert main(["replay", str(tlog), "--mcap", str(tmp_path / "out.mcap")]) == 2
    assert "out.summary.json: exists" in capsys.readouterr().err
    assert (tmp_path / "out.summary.json").read_text() == "{}"


def test_an_existing_baseline_file_given_is_refused_before_measuring(tlog, tmp_path, capsys):
    out = tmp_path / "b.baseline.json"
    out.write_text("{}")
    t0 = time.monotonic()
    assert main(["baseline", str(tlog), "-o", str(out)]) == 2
    assert f"-o {out}: exists" in _one_line(capsys) and out.read_text() == "{}"
    assert time.monotonic() - t0 < 0.5  # the flight was not replayed first


def test_a_second_recovery_does_not_replace_the_first(tlog, tmp_path, capsys):
    mcap = tmp_path / "run.mcap"
    assert main(["replay", str(tlog), "--mcap", str(mcap), "-q"]) == 0
    assert main(["recover", str(mcap)]) == 0
    assert main(["recover", str(mcap)]) == 0
    out = capsys.readouterr().out
    assert "run.recovered.mcap is taken" in out and (tmp_path / "run.recovered-2.mcap").stat().st_size > 0
    assert main(["recover", str(mcap), "-o", str(tmp_path / "run.recovered.mcap")]) == 2
    assert "-o " in capsys.readouterr().err


# --- one clear line for a user's mistakes ------------------------------------------------------------

def _one_line(capsys) -> str:
    cap = capsys.readouterr()
    err = cap.err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in cap.err and "sleeping" not in cap.out + cap.err, (cap.out,
                                                                                                 cap.err)
    assert err[0].startswith("mavhealth: ")
    return err[0]


def test_a_directory_given_as_the_log_is_said(tmp_path, capsys):
    assert main(["replay", str(tmp_path)]) == 2
    line = _one_line(capsys)
    assert f"{tmp_path}: is a directory" in line and "no such file" not in line


def test_random_bytes_are_not_a_mavlink_log(tmp_path, capsys):
    junk = tmp_path / "junk.tlog"
    junk.write_bytes(np.random.default_rng(7).bytes(300_000))
    assert main(["replay", str(junk), "--logs", str(tmp_path / "logs")]) == 2
    assert "junk.tlog: not a MAVLink log" in _one_line(capsys)
    assert not (tmp_path / "logs").exists()
    text = tmp_path / "notes.txt"
    text.write_text("takeoff at 10:02, landed 10:07\n")
    assert main(["replay", str(text)]) == 2
    assert "not a MAVLink log" in _one_line(capsys)


def test_an_empty_log_is_said_to_be_empty(tmp_path, capsys):
    (tmp_path / "e.tlog").write_bytes(b"")
    assert main(["replay", str(tmp_path / "e.tlog")]) == 2
    assert "the file is empty" in _one_line(capsys)


@pytest.mark.parametrize("connection, said", [
    ("foo:bar", "'foo' is not a kind of connection"),
    ("udpout:127.0.0.1:abc", "the port 'abc' is not a number"),
    ("udpin:14550", "expected udpin:HOST:PORT"),
    ("tcp:127.0.0.1:99999", "port 99999 is not a port"),
])
def test_a_bad_connection_string_is_said_plainly(connection, said, capsys):
    assert main(["listen", connection, "--duration", "1"]) == 2
    line = _one_line(capsys)
    assert said in line and "invalid literal" not in line


def test_a_refused_tcp_connection_is_said_once(capsys):
    with socket.socket() as s:  # a port nothing listens on: bound, never listening
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        t0 = time.monotonic()
        assert main(["listen", f"tcp:127.0.0.1:{port}", "--duration", "1"]) == 2
    line = _one_line(capsys)
    assert f"nothing listens on 127.0.0.1 TCP port {port}" in line and time.monotonic() - t0 < 1.0


def test_a_tcp_link_the_other_end_closes_ends_quietly(tmp_path, capsys):
    """pymavlink prints "EOF on TCP socket" on every read after a close: 100 000 lines a second."""
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(1)

    def accept_and_close():
        conn, _ = server.accept()
        conn.close()

    threading.Thread(target=accept_and_close, daemon=True).start()
    t0 = time.monotonic()
    try:
        rc = main(["listen", f"tcp:127.0.0.1:{server.getsockname()[1]}", "--duration", "5", "-q",
                   "--logs", str(tmp_path)])
    finally:
        server.close()
    cap = capsys.readouterr()
    assert rc == 2 and time.monotonic() - t0 < 3.0  # ended by the close, not by --duration
    assert "EOF on TCP socket" not in cap.out + cap.err and len(cap.out.splitlines()) < 5
    assert "mavhealth: nothing usable arrived on tcp:127.0.0.1:" in cap.err


@pytest.mark.parametrize("content, said", [
    (b"not json {", "not a readable baseline file"),
    (b"flight notes: hover was fine\n", "not a MAVLink log"),
])
def test_a_baseline_that_is_neither_json_nor_a_log_is_said(tlog, tmp_path, content, said, capsys):
    name = "b.json" if content.startswith(b"not json") else "notes.txt"
    (tmp_path / name).write_bytes(content)
    assert main(["replay", str(tlog), "--baseline", str(tmp_path / name), "--logs", str(tmp_path)]) == 2
    line = _one_line(capsys)
    assert said in line and name in line and "steady basis" not in line
    assert list(tmp_path.glob("*.mcap")) == []


def test_a_directory_as_the_baseline_is_said(tlog, tmp_path, capsys):
    assert main(["replay", str(tlog), "--baseline", str(tmp_path)]) == 2
    assert f"--baseline {tmp_path}: is a directory" in _one_line(capsys)


@pytest.mark.parametrize("argv, said", [
    (["--fault", "1:step:0.4@60", "--duration", "20"], "--fault 1:step:0.4@60: starts at 60 s"),
    (["--duration", "20"], "--fault 1:step:0.4@30 (the default): starts at 30 s"),
])
def test_a_demo_fault_after_the_flight_ends_is_refused(argv, said, capsys):
    t0 = time.monotonic()
    assert main(["demo", *argv]) == 2
    line = _one_line(capsys)
    assert said in line and "--duration 20 s" in line and time.monotonic() - t0 < 2  # no simulator started


def _user_strings(path: Path):
    """The string constants of a module that are not docstrings (what it can print or raise)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    kinds = ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef
    docs = {id(node.body[0].value) for node in ast.walk(tree)
            if isinstance(node, kinds) and node.body and isinstance(node.body[0], ast.Expr)
            and isinstance(node.body[0].value, ast.Constant)}
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docs:
            yield node.lineno, node.value


def test_no_message_points_at_the_bench_folder():
    """bench/ is not installed with the package: a message must not send a user there."""
    found = [f"{p.relative_to(REPO)}:{line}: {text[:60]!r}"
             for p in sorted((REPO / "mavhealth").rglob("*.py"))
             for line, text in _user_strings(p) if "bench/" in text or "bench\\" in text]
    assert found == []



def test_quiet_and_verbose_apply_where_logging_was_set_up_before_main(tlog, tmp_path):
    """A program (or a test runner) that set up logging before calling main: basicConfig does nothing
    then, so -q / -v set what mavhealth's loggers pass on — during the call only."""
    import logging

    damaged = tmp_path / "damaged.tlog"
    data = tlog.read_bytes()
    damaged.write_bytes(data[:len(data) // 2] + os.urandom(4000) + data[len(data) // 2:])

    class Keep(logging.Handler):
        def __init__(self):
            super().__init__(logging.DEBUG)
            self.records = []

        def emit(self, record):
            self.records.append(record)

    root, keep = logging.getLogger(), Keep()
    before = (root.level, logging.getLogger("mavhealth").level)
    root.addHandler(keep)
    root.setLevel(logging.INFO)
    try:
        levels = {}
        for flag in ("-q", None, "-v"):
            keep.records.clear()
            main(["replay", str(damaged), "--logs", str(tmp_path / str(flag)), *([flag] if flag else [])])
            levels[flag] = {r.levelno for r in keep.records if r.name.startswith("mavhealth")}
    finally:
        root.removeHandler(keep)
        root.setLevel(before[0])
    assert logging.WARNING in levels[None] and logging.INFO not in levels[None]  # skipped corrupt bytes
    assert not levels["-q"] - {logging.ERROR, logging.CRITICAL}
    assert logging.DEBUG in levels["-v"] or logging.INFO in levels["-v"]
    assert logging.getLogger("mavhealth").level == before[1]  # as it was before the call
