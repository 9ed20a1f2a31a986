"""`mavhealth fleet run --scheduler` on a Dask cluster of separate processes, as on a cluster's machines:
a `dask scheduler` and two `dask worker` processes (no nanny: a worker killed stays dead) on loopback.
A batch stores every flight once, each with the summary a single replay of its log gives; a worker
SIGKILLed mid-batch loses nothing (the other one takes its tasks over; nothing is stored twice, the exit
code is the normal batch's); a task Dask gives up on when its worker dies (KilledWorker) is that file's
failure, with its reason, and the batch goes on. The first two tests share one cluster (a worker killed
is started anew for the next test that uses it); the last has its own scheduler (allowed-failures 0).
Every process started here is ended in the teardown (terminate, then kill) and none is left running."""

from __future__ import annotations

import contextlib
import json
import os
import queue
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import psutil
import pytest
from distributed import Client
from fleetdb import cli as _cli
from fleetdb import query as _query

from mavhealth.fleet.work import ReplaySettings, replay_log
from sitl_stub.__main__ import main as sim_main

DASK = Path(sys.executable).with_name("dask")
if not DASK.is_file():
    pytest.skip(f"no dask command line beside {sys.executable}", allow_module_level=True)

N_LOGS = 8
START_TIMEOUT_S = 30  # the scheduler up and both workers registered
BATCH_TIMEOUT_S = 40
STOP_TIMEOUT_S = 5  # after SIGTERM, before SIGKILL
# --no-dashboard leaves each process's HTTP server (health, metrics) up, on all interfaces by default (the
# scheduler's on 8787): on loopback, on a free port
LOOPBACK_HTTP = ("--dashboard-address", "127.0.0.1:0")


def _sim(path: Path, seed: int, *extra: str) -> None:
    assert sim_main(["--fast", "-q", "--tlog", str(path), "--mission", "takeoff-hover-land", "--duration",
                     "13", "--seed", str(seed), *extra]) == 0


@pytest.fixture(scope="module")
def logs(tmp_path_factory) -> Path:
    """N_LOGS short flights of one folder; every other one with a motor that loses 40 % at 7 s (an alert)."""
    root = tmp_path_factory.mktemp("cluster") / "logs"
    root.mkdir()
    for i in range(N_LOGS):
        _sim(root / f"flight{i}.tlog", 11 + i, *(["--fault", f"{i % 4 + 1}:step:0.4@7"] if i % 2 else []))
    return root


@pytest.fixture(scope="module")
def single(logs) -> dict:
    """Each log replayed alone in this process (what a worker runs, `replay`'s path): path -> Outcome."""
    out = {}
    for path in sorted(logs.iterdir()):
        outcome = replay_log(str(path.resolve()), ReplaySettings())
        assert outcome.ok, outcome.reason
        out[outcome.path] = outcome
    assert {o.summary["verdict"] for o in out.values()} == {"healthy", "warning"}
    assert sum(len(o.summary["alerts"]) for o in out.values()) >= N_LOGS // 2
    return out


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ours(tag: str) -> list[psutil.Process]:
    """The `dask scheduler` / `dask worker` processes running with ``tag`` (this test's folder) in their
    command line: the ones this test started, not another run's."""
    found = []
    for p in psutil.process_iter(["cmdline", "status"]):
        cmd = " ".join(p.info["cmdline"] or ())
        if re.search(r"dask (scheduler|worker)", cmd) and tag in cmd \
                and p.info["status"] != psutil.STATUS_ZOMBIE:
            found.append(p)
    return found


class Cluster:
    """A `dask scheduler` and ``n`` `dask worker` processes on 127.0.0.1 (:meth:`start`), their output in
    ``folder``; :meth:`ready` waits (bounded) for every worker to be registered, :meth:`stop` ends them."""

    def __init__(self, folder: Path):
        self.folder = folder
        self.procs: list[subprocess.Popen] = []  # every process started, the dead ones too
        self.workers: dict[str, subprocess.Popen] = {}  # name -> its latest process
        self._client: Client | None = None
        self.address = f"tcp://127.0.0.1:{_free_port()}"

    def start(self, n: int, scheduler_env: dict | None = None) -> None:
        self.scheduler = self._start("scheduler", [
            "scheduler", "--host", "127.0.0.1", "--port", self.address.rsplit(":", 1)[1], "--no-dashboard",
            *LOOPBACK_HTTP, "--pid-file", str(self.folder / "scheduler.pid"),
            "--idle-timeout", "300s"], scheduler_env or {})  # if the teardown never runs
        for i in range(n):
            self._start_worker(f"w{i}")

    def _start(self, name: str, args: list[str], env: dict) -> subprocess.Popen:
        env = {**os.environ, "DASK_TEMPORARY_DIRECTORY": str(self.folder), **env}  # its scratch space here
        with open(self.folder / f"{name}.{len(self.procs)}.log", "wb") as out:
            proc = subprocess.Popen([str(DASK), *args], stdout=out, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL, cwd=self.folder, env=env)
        self.procs.append(proc)
        return proc

    def _start_worker(self, name: str) -> None:
        self.workers[name] = self._start(name, [
            "worker", self.address, "--nthreads", "1", "--no-dashboard", "--host", "127.0.0.1",
            *LOOPBACK_HTTP, "--no-nanny", "--name", name, "--local-directory", str(self.folder / name),
            "--death-timeout", "30s"], {})  # the scheduler gone: the worker goes too

    def revive(self) -> None:
        """A worker started anew in place of each that died (a test killed it)."""
        for name, proc in list(self.workers.items()):
            if proc.poll() is not None:
                self._start_worker(name)

    def logs(self) -> str:
        return "\n".join(f"--- {p.name}\n" + p.read_text(errors="replace")[-3000:]
                         for p in sorted(self.folder.glob("*.log")))

    def client(self) -> Client:
        """A client of the scheduler (connected once: bounded by START_TIMEOUT_S)."""
        deadline = time.monotonic() + START_TIMEOUT_S
        while self._client is None:
            assert self.scheduler.poll() is None, f"the scheduler exited at start:\n{self.logs()}"
            try:
                self._client = Client(self.address, timeout="2s")
            except (OSError, TimeoutError):
                assert time.monotonic() < deadline, f"no scheduler at {self.address}:\n{self.logs()}"
                time.sleep(0.2)
        return self._client

    def ready(self) -> Client:
        """The client, once every worker is registered (bounded by START_TIMEOUT_S)."""
        client = self.client()
        try:
            client.wait_for_workers(len(self.workers), timeout=START_TIMEOUT_S)
        except TimeoutError:
            raise AssertionError(f"{len(self.workers)} workers not registered in {START_TIMEOUT_S} s:\n"
                                 f"{self.logs()}") from None
        assert sorted(self.worker_names().values()) == sorted(self.workers)
        return client

    def worker_names(self) -> dict[str, str]:
        """Worker address -> name, of the workers the scheduler has."""
        return {addr: w["name"] for addr, w in self.client().scheduler_info()["workers"].items()}

    def stop(self) -> None:
        """Every process ended: the client closed, SIGTERM (the workers first, then the scheduler), SIGKILL
        after a timeout."""
        if self._client is not None:
            with contextlib.suppress(Exception):
                self._client.close(timeout=STOP_TIMEOUT_S)
        children = []
        for p in self.procs:  # any process a dask process started (none expected with --no-nanny)
            with contextlib.suppress(psutil.Error):
                children += psutil.Process(p.pid).children(recursive=True)
        for group in (self.procs[1:], self.procs[:1]):  # the workers first, then the scheduler
            for p in group:
                if p.poll() is None:
                    p.terminate()
            for p in group:
                try:
                    p.wait(STOP_TIMEOUT_S)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait(STOP_TIMEOUT_S)
        for c in children:
            with contextlib.suppress(psutil.Error):
                c.kill()


@contextlib.contextmanager
def _cluster(folder: Path, scheduler_env: dict | None = None):
    """A :class:`Cluster` of 2 workers in ``folder``, ended on the way out, which checks that none of its
    processes is left running."""
    folder.mkdir(parents=True, exist_ok=True)
    c = Cluster(folder)
    try:
        c.start(2, scheduler_env)
        yield c
    finally:
        c.stop()
        left = [p.pid for p in c.procs if p.poll() is None]
        assert not left, f"processes left running: {left}"
        assert not _ours(str(folder)), "a dask process of this cluster is left running"


@pytest.fixture(scope="module")
def shared(tmp_path_factory):
    with _cluster(tmp_path_factory.mktemp("dask")) as c:
        yield c


@pytest.fixture
def cluster(shared):
    """The module's cluster (one start for the tests that need no scheduler setting of their own), with
    both workers running and registered (one a test killed is started anew)."""
    shared.revive()
    shared.ready()
    return shared


@pytest.fixture
def spawned():
    """The subprocesses a test starts (a `fleet run`): killed, if still running, in its teardown."""
    procs: list[subprocess.Popen] = []
    try:
        yield procs
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
            p.wait(STOP_TIMEOUT_S)
            p.stdout.close()  # its stderr: closed by the thread that reads it, at its end




def _check_history(db: Path, expected: dict) -> None:
    """The history has the flights of ``expected`` (path -> Outcome), each once, each as replayed alone:
    its summary, its motors' rows, its alerts' rows; no other row in any table."""
    n_motors = sum(len(o.summary["motors"]) for o in expected.values())
    n_alerts = sum(len(o.summary["alerts"]) for o in expected.values())
    counts = _query(db, "SELECT (SELECT count(*) FROM flights), (SELECT count(DISTINCT log_sha256) FROM "
                    "flights), (SELECT count(DISTINCT source_path) FROM flights), (SELECT count(*) FROM "
                    "motor_results), (SELECT count(*) FROM alerts), (SELECT count(*) FROM vehicles), "
                    "(SELECT count(*) FROM meta)")
    assert counts == [(len(expected),) * 3 + (n_motors, n_alerts, 1, 2)]
    assert sorted(r[0] for r in _query(db, "SELECT source_path FROM flights")) == sorted(expected)
    for path, outcome in expected.items():
        s = outcome.summary
        (sha, stored, verdict, n), = _query(db, "SELECT log_sha256, summary, verdict, alerts FROM flights "
                                            "WHERE source_path = ?", [path])
        assert sha == outcome.sha256
        assert json.loads(stored) == s, path  # every key, every value
        assert (verdict, n) == (s["verdict"], len(s["alerts"]))
        alerts = _query(db, "SELECT alert_no, t_s, motor, level, text FROM alerts WHERE log_sha256 = ? "
                        "ORDER BY alert_no", [sha])
        assert alerts == [(i, a["t_s"], a["motor"], a["level"], a["text"])
                          for i, a in enumerate(s["alerts"], 1)], path
        motors = _query(db, "SELECT motor, verdict, loe_flight, judged_s FROM motor_results "
                        "WHERE log_sha256 = ? ORDER BY motor", [sha])
        assert motors == [(m["motor"], m["verdict"], m["loe_flight"], m["judged_s"])
                          for m in s["motors"]], path


def _exit_code(outcomes) -> int:
    return max(o.exit_code for o in outcomes)


def test_a_batch_on_a_scheduler_and_two_worker_processes(shared, logs, single, cluster, tmp_path):
    # `shared` first: the cluster starts while the logs are made and replayed here
    client = cluster.client()
    db = tmp_path / "fleet.duckdb"
    rc, out, err = _cli("fleet", "run", str(logs), "--db", str(db), "--scheduler", cluster.address)
    assert rc == _exit_code(single.values()) == 1, out + err
    assert f"replaying {N_LOGS} on {cluster.address}" in err
    assert f"{N_LOGS} flights stored (4 healthy, 4 warning), 0 skipped, 0 failed" in out, out + err
    assert "FAILED" not in err
    _check_history(db, single)
    assert len(client.scheduler_info()["workers"]) == 2
    assert not client.who_has()  # every result released: nothing of the batch held on the cluster


def _run_async(argv: list[str], cwd: Path, spawned: list) -> tuple[subprocess.Popen, queue.Queue]:
    """`python -m mavhealth ARGV` in a subprocess; its stderr lines (None at its end) on a queue."""
    proc = subprocess.Popen([sys.executable, "-m", "mavhealth", *argv], cwd=cwd, stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    spawned.append(proc)
    lines: queue.Queue = queue.Queue()

    def pump():
        with proc.stderr:
            for line in proc.stderr:
                lines.put(line)
        lines.put(None)

    threading.Thread(target=pump, daemon=True).start()
    return proc, lines


def _kill_a_busy_worker_after_the_first_flight(c: Cluster, lines: queue.Queue) -> tuple[list[str], int]:
    """Waits for the batch's first flight committed (its progress line), then SIGKILLs a worker that is
    running a task of the batch: (the stderr lines so far, the number of tasks that worker had)."""
    seen: list[str] = []
    deadline = time.monotonic() + BATCH_TIMEOUT_S
    while not any(line.startswith(f"fleet: 1/{N_LOGS} files") for line in seen):
        line = lines.get(timeout=max(0.1, deadline - time.monotonic()))
        assert line is not None, "the batch ended before its first flight:\n" + "".join(seen)
        seen.append(line)
    busy = {addr: keys for addr, keys in c.client().processing().items() if keys}
    assert busy, "no task running after the first flight: the batch was over before the kill"
    addr, keys = sorted(busy.items())[0]
    worker = c.workers[c.worker_names()[addr]]
    os.kill(worker.pid, signal.SIGKILL)
    worker.wait(STOP_TIMEOUT_S)
    return seen, len(keys)


def _finish(proc: subprocess.Popen, lines: queue.Queue, seen: list[str]) -> tuple[int, str, str]:
    """(exit code, stdout, stderr) of the batch, bounded in time."""
    try:
        proc.wait(BATCH_TIMEOUT_S)  # stdout: a line, it cannot fill the pipe; stderr: _run_async's thread
    except subprocess.TimeoutExpired:
        raise AssertionError("the batch did not finish after the kill:\n" + "".join(seen)) from None
    while (line := lines.get(timeout=5)) is not None:
        seen.append(line)
    return proc.returncode, proc.stdout.read(), "".join(seen)


def _progress(err: str) -> list[int]:
    return [int(n) for n in re.findall(rf"^fleet: (\d+)/{N_LOGS} files", err, re.M)]


def test_a_worker_killed_mid_batch_loses_nothing(logs, single, cluster, spawned, tmp_path):
    db = tmp_path / "fleet.duckdb"
    proc, lines = _run_async(["fleet", "run", str(logs), "--db", str(db), "--scheduler", cluster.address],
                             tmp_path, spawned)
    seen, n_lost = _kill_a_busy_worker_after_the_first_flight(cluster, lines)
    assert n_lost >= 1
    rc, out, err = _finish(proc, lines, seen)
    assert rc == _exit_code(single.values()) == 1, out + err  # as if no worker had died
    assert f"{N_LOGS} flights stored (4 healthy, 4 warning), 0 skipped, 0 failed" in out, out + err
    assert "FAILED" not in err and "Traceback" not in err, err
    assert _progress(err) == list(range(1, N_LOGS + 1)), err  # each flight done once
    _check_history(db, single)
    assert len(cluster.worker_names()) == 1  # the scheduler has let the killed one go


def test_a_task_dask_gives_up_on_is_that_files_failure(logs, single, spawned, tmp_path):
    """With allowed-failures 0 the tasks of the killed worker are not tried again but fail (KilledWorker):
    the batch reports each such file FAILED with its reason, stores the others, exits 2; the next run
    replays only the failed ones."""
    with _cluster(tmp_path / "dask", {"DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "0"}) as c:
        c.ready()
        db = tmp_path / "fleet.duckdb"
        proc, lines = _run_async(["fleet", "run", str(logs), "--db", str(db), "--scheduler", c.address],
                                 tmp_path, spawned)
        seen, n_lost = _kill_a_busy_worker_after_the_first_flight(c, lines)
        rc, out, err = _finish(proc, lines, seen)
        assert rc == 2, out + err
        assert "Traceback" not in err, err
        failed = re.findall(r"^fleet: FAILED (\S+): (.*)$", err, re.M)
        assert 1 <= len(failed) <= n_lost, err
        for _name, reason in failed:
            assert reason.startswith("the worker replaying it died (") \
                and "died while running it; Dask gave up on it" in reason and len(reason) < 150, reason
        n_failed = len(failed)
        done = _progress(err)  # k/N at each flight stored (a failed file has its FAILED line instead)
        assert len(done) + n_failed == N_LOGS and done == sorted(set(done)), err
        assert f"{N_LOGS - n_failed} flights stored" in out and f"0 skipped, {n_failed} failed" in out, \
            out + err
        failed_paths = {str((tmp_path / name).resolve()) for name, _ in failed}
        assert failed_paths <= set(single)
        _check_history(db, {p: o for p, o in single.items() if p not in failed_paths})
        # the next run (on the worker left) replays only the files that failed
        rc, out, err = _cli("fleet", "run", str(logs), "--db", str(db), "--scheduler", c.address)
        assert rc == 1, out + err
        assert f"{n_failed} flight{'' if n_failed == 1 else 's'} stored" in out \
            and f"{N_LOGS - n_failed} skipped, 0 failed" in out, out + err
        _check_history(db, single)


def test_a_batch_whose_every_worker_died_ends_failing_the_rest(logs, single, spawned, tmp_path):
    """Nothing restarts a --scheduler's workers: with none left the batch does not wait for ever but,
    after --worker-wait, fails the files not replayed (exit 2), keeping the flights committed."""
    with _cluster(tmp_path / "dask") as c:
        c.ready()
        db = tmp_path / "fleet.duckdb"
        proc, lines = _run_async(["fleet", "run", str(logs), "--db", str(db), "--scheduler", c.address,
                                  "--worker-wait", "2"], tmp_path, spawned)
        seen, _ = _kill_a_busy_worker_after_the_first_flight(c, lines)
        for w in c.workers.values():  # and the other one
            if w.poll() is None:
                os.kill(w.pid, signal.SIGKILL)
                w.wait(STOP_TIMEOUT_S)
        rc, out, err = _finish(proc, lines, seen)
    assert rc == 2, out + err
    failed = re.findall(r"^fleet: FAILED (\S+): (.*)$", err, re.M)
    assert failed and all("no Dask worker left on the cluster for 2 s" in r for _n, r in failed), err
    n_stored = len(_query(db, "SELECT log_sha256 FROM flights"))
    assert n_stored >= 1 and n_stored + len(failed) == N_LOGS, err
    assert f"{n_stored} flight{'' if n_stored == 1 else 's'} stored" in out, out
