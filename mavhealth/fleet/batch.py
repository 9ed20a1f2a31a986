"""A batch of logs replayed on a Dask cluster into the history, each flight committed as it arrives.

The cluster: by default a local one started for the batch and closed after it (worker processes with
one thread each — the replay is pure Python, so threads would share one interpreter lock — on the
loopback interface, no dashboard); or any running Dask scheduler (``--scheduler tcp://HOST:8786``),
whose workers must see the logs at the same paths (a shared file system). The client (this process)
finds the logs, hashes them, skips those already in the history, submits the rest, and is the one
writer of the history. A log's failure (unreadable, not a log, a worker that died on it) is one line
and a failed file; the batch goes on.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import InputError, MavhealthError, UsageError
from .discover import find_logs
from .history import History
from .vehicles import vehicle_key
from .work import ReplaySettings, file_sha256, replay_log

log = logging.getLogger(__name__)

CONNECT_TIMEOUT_S = 10  # a --scheduler that does not answer
WORKERS_TIMEOUT_S = 30  # a scheduler with no worker (at the start, or every worker gone mid-batch)
POLL_S = 1.0  # how often a batch waiting for its flights looks whether the cluster still has a worker


def default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


@contextlib.contextmanager
def _workers_ignore_sigint():
    """SIGINT ignored while the local cluster's worker processes are spawned: they inherit it, so a
    Ctrl-C on the terminal (which signals the whole process group) reaches only this process, which
    stops the batch and closes the cluster, instead of every worker dying with a traceback."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


@contextlib.contextmanager
def dask_client(scheduler: str | None, workers: int):
    """A Dask ``Client``: of the scheduler at ``scheduler``, or of a local cluster of ``workers`` worker
    processes (closed, with its processes, on the way out, whatever ends the batch)."""
    from distributed import Client, LocalCluster

    logging.getLogger("distributed").setLevel(logging.ERROR)  # its closing chatter is not ours to show
    cluster = client = None
    try:
        if scheduler:
            try:
                client = Client(scheduler, timeout=f"{CONNECT_TIMEOUT_S}s")
            except (OSError, TimeoutError) as exc:
                raise InputError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None
            try:
                client.wait_for_workers(1, timeout=WORKERS_TIMEOUT_S)
            except TimeoutError:
                raise InputError(f"the Dask scheduler at {scheduler} has no worker (waited "
                                 f"{WORKERS_TIMEOUT_S} s)") from None
        else:
            try:
                with _workers_ignore_sigint():
                    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                           host="127.0.0.1", dashboard_address=None,
                                           silence_logs=logging.ERROR)
            except (RuntimeError, OSError, TimeoutError) as exc:  # a worker process that would not start
                raise MavhealthError(f"cannot start the local Dask cluster ({workers} worker processes): "
                                     f"{exc}") from None
            client = Client(cluster)
        yield client
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()


def _shown(path: str | Path) -> str:
    """A path as the user will recognise it: relative to the working folder when it is under it."""
    p = Path(path)
    try:
        return str(p.relative_to(Path.cwd()))
    except ValueError:
        return str(p)


def _duration(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"


class Progress:
    """Files done / failed / ETA on ``stream`` (stderr): refreshed in place on a terminal, else a line
    per file; a failed file is always a line of its own, with its reason. The ETA is from the bytes
    replayed since the first file was done (logs differ in length more than in number; the workers'
    start is not a rate)."""

    def __init__(self, total: int, total_bytes: int, stream=None):
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty()
        self.total, self.total_bytes = total, total_bytes
        self.done = self.failed = self.bytes_done = 0
        self._first: tuple[float, int] | None = None  # (time, bytes done) when the first file was done
        self._drawn = False

    def _counts(self) -> str:
        eta = "?"
        if self.done + self.failed == self.total:
            eta = "0:00"
        elif self._first is not None and self.bytes_done > self._first[1]:
            t_first, bytes_first = self._first  # the rate since the first file: the workers' start excluded
            rate = (self.bytes_done - bytes_first) / max(time.monotonic() - t_first, 1e-3)
            eta = _duration((self.total_bytes - self.bytes_done) / rate)
        return f"{self.done + self.failed}/{self.total} files, {self.failed} failed, ETA {eta}"

    def _count(self, size: int) -> None:
        self.bytes_done += size
        if self._first is None:
            self._first = (time.monotonic(), self.bytes_done)

    def _write(self, text: str) -> None:
        if self.tty and self._drawn:
            self.stream.write("\r\033[K")
        self.stream.write(text)
        self.stream.flush()

    def file_done(self, path: str, size: int, verdict: str) -> None:
        self.done += 1
        self._count(size)
        if self.tty:
            self._write(f"fleet: {self._counts()}")
            self._drawn = True
        else:
            self._write(f"fleet: {self._counts()}  {_shown(path)}: {verdict}\n")

    def file_failed(self, path: str, size: int, reason: str) -> None:
        self.failed += 1
        self._count(size)
        self._write(f"fleet: FAILED {_shown(path)}: {reason}\n")
        if self.tty:
            self.stream.write(f"fleet: {self._counts()}")
            self.stream.flush()
        self._drawn = self.tty

    def end(self) -> None:
        if self.tty and self._drawn:
            self.stream.write("\n")
            self.stream.flush()
            self._drawn = False


@dataclass
class BatchResult:
    exit_code: int = 0
    stored: dict = field(default_factory=dict)  # verdict -> flights stored in this batch
    skipped: int = 0
    failed: int = 0

    def saw(self, code: int) -> None:
        self.exit_code = max(self.exit_code, code)


def run_batch(targets, db: str | Path, *, workers: int | None = None, scheduler: str | None = None,
              force: bool = False, vehicle_id: str | None = None, settings: ReplaySettings | None = None,
              out=None, err=None, worker_wait_s: float = WORKERS_TIMEOUT_S) -> BatchResult:
    """Replay every log of ``targets`` (files and folders) into the history ``db``. The exit code is
    ``replay``'s over the batch: 2 if any file failed (or could not be judged), else 1 if any flight had a
    warning or a critical, else 0; a log skipped because it is in the history counts with its stored
    verdict."""
    from ..cli.display import EXIT_CODES

    out, err = out or sys.stdout, err or sys.stderr
    settings = settings or ReplaySettings()
    if workers is not None and workers < 1:
        raise UsageError(f"--workers: expected a number of worker processes >= 1, got {workers}")
    if workers is not None and scheduler:
        raise UsageError("--workers is for the local cluster; a --scheduler's workers are its own")
    if not worker_wait_s > 0:
        raise UsageError(f"--worker-wait: expected seconds > 0, got {worker_wait_s}")
    found = find_logs(targets)
    result = BatchResult()
    for path, why in found.missing:
        err.write(f"fleet: FAILED {path}: {why}\n")
        result.failed += 1
        result.saw(2)
    if not found.logs:
        if not found.missing:
            raise InputError("no log found in " + ", ".join(map(str, targets)) + " (.tlog, .bin, .ulg)")
        out.write(f"fleet: no log to replay, {result.failed} failed\n")
        return result
    with History(db) as history:  # before any cluster: a history in use is refused at once
        stored = history.verdicts()
        todo: list[tuple[Path, str, int]] = []
        queued: dict[str, Path] = {}
        copies = 0
        for p in found.logs:
            try:
                digest, size = file_sha256(p)
            except OSError as exc:
                err.write(f"fleet: FAILED {_shown(p)}: cannot read: {exc.strerror or exc}\n")
                result.failed += 1
                result.saw(2)
                continue
            if digest in queued:  # a copy of a log of this batch: one flight
                log.info("%s: the same log as %s: skipped", p, queued[digest])
                copies += 1
                continue
            queued[digest] = p
            if digest in stored and not force:
                result.skipped += 1
                result.saw(EXIT_CODES.get(stored[digest], 2))
                continue
            todo.append((p, digest, size))
        n_workers = min(workers or default_workers(), max(1, len(todo)))
        n_logs = len(found.logs)
        err.write(f"fleet: {n_logs} log{'' if n_logs == 1 else 's'} found, {result.skipped} skipped (already "
                  "in the history" + ("" if force or not result.skipped else "; --force replays them") + "), "
                  + (f"{copies} the same as another found, " if copies else "")
                  + (f"replaying {len(todo)} on " + (scheduler or f"{n_workers} local worker process"
                                                       + ("" if n_workers == 1 else "es"))
                     if todo else "nothing to replay") + "\n")
        if todo:
            _replay_all(todo, history, result, n_workers, scheduler, force, vehicle_id, settings, err,
                        worker_wait_s)
        result.skipped += copies
    counts = ", ".join(f"{n} {v}" for v, n in sorted(result.stored.items(), key=lambda kv: kv[0]))
    n_stored = sum(result.stored.values())
    out.write(f"fleet: {n_stored} flight{'' if n_stored == 1 else 's'} stored"
              + (f" ({counts})" if counts else "")
              + f", {result.skipped} skipped, {result.failed} failed; history {_shown(db)}\n")
    return result


class NoWorkerLeft(Exception):
    """Every worker of the cluster is gone and none came back in time: the futures left cannot finish."""


def _as_done(client, futures: dict, worker_wait_s: float):
    """``(future, None)`` as each finishes (as ``distributed.as_completed``), while the cluster has a
    worker; with none for ``worker_wait_s`` (every worker of a ``--scheduler`` died, and nothing restarts
    them) every future left is cancelled and given as ``(future, NoWorkerLeft)``, instead of the batch
    waiting for ever."""
    from distributed import wait

    pending = set(futures)
    alone_since: float | None = None
    while pending:
        try:
            done = wait(list(pending), timeout=POLL_S, return_when="FIRST_COMPLETED").done
        except TimeoutError:
            done = set()
        for fut in done:
            pending.discard(fut)
            yield fut, None
        if done:
            alone_since = None
            continue
        if client.scheduler_info().get("workers"):
            alone_since = None
        elif alone_since is None:
            alone_since = time.monotonic()
        elif time.monotonic() - alone_since >= worker_wait_s:
            for fut in list(pending):
                pending.discard(fut)
                fut.cancel()
                yield fut, _no_worker_left(worker_wait_s)


def _no_worker_left(worker_wait_s: float) -> NoWorkerLeft:
    return NoWorkerLeft(f"no Dask worker left on the cluster for {worker_wait_s:g} s: not replayed (run the "
                        "batch again when workers are back)")


def _result(client, fut, worker_wait_s: float):
    """A finished future's result. Its data lives on the worker that ran it: if that worker died before
    the result was fetched, Dask runs the task again — for ever when no worker is left. So the fetch is
    bounded too: with no worker for ``worker_wait_s`` the file is given up (:class:`NoWorkerLeft`)."""
    alone_since: float | None = None
    while True:
        try:
            return fut.result(timeout=POLL_S)
        except TimeoutError:
            if client.scheduler_info().get("workers"):
                alone_since = None
            elif alone_since is None:
                alone_since = time.monotonic()
            elif time.monotonic() - alone_since >= worker_wait_s:
                fut.cancel()
                raise _no_worker_left(worker_wait_s) from None


def _failure(exc: Exception) -> str:
    """A file's failure from the exception its future raised, in one short line."""
    name = type(exc).__name__
    if name == "KilledWorker":  # Dask's message is a paragraph with the task key and the worker address
        n = re.search(r"on (\d+) different workers", str(exc))
        died = f"{n.group(1)} workers" if n and n.group(1) != "1" else "its worker"
        return (f"the worker replaying it died ({died} died while running it; Dask gave up on it: the "
                "workers' logs say why)")
    if isinstance(exc, NoWorkerLeft):
        return str(exc)
    return f"{name}: {exc}"[:300]


def _replay_all(todo, history: History, result: BatchResult, n_workers: int, scheduler: str | None,
                force: bool, vehicle_id: str | None, settings: ReplaySettings, err,
                worker_wait_s: float = WORKERS_TIMEOUT_S) -> None:
    progress = Progress(len(todo), sum(size for _, _, size in todo), err)
    settings_json = settings.as_dict()
    with dask_client(scheduler, n_workers) as client:
        futures = {}
        try:
            for p, digest, size in todo:
                fut = client.submit(replay_log, str(p), settings, digest, pure=False)
                futures[fut] = (p, size)
            for fut, gave_up in _as_done(client, futures, worker_wait_s):
                p, size = futures.pop(fut)
                try:
                    if gave_up is not None:
                        raise gave_up
                    outcome = _result(client, fut, worker_wait_s)
                except Exception as exc:  # noqa: BLE001 - the worker died on it (KilledWorker), cancelled …
                    reason = _failure(exc)
                    outcome = None
                finally:
                    fut.release()
                if outcome is None or not outcome.ok:
                    progress.file_failed(str(p), size, reason if outcome is None else outcome.reason)
                    result.failed += 1
                    result.saw(2)
                    continue
                key = vehicle_key(outcome.identity, outcome.path, outcome.meta.get("board_id", ""),
                                  vehicle_id)
                history.store(outcome, key, settings_json, replace=force)
                verdict = outcome.summary.get("verdict", "not judged")
                result.stored[verdict] = result.stored.get(verdict, 0) + 1
                result.saw(outcome.exit_code)
                progress.file_done(outcome.path, size, verdict + (f" ({outcome.cannot_estimate})"
                                                                 if outcome.cannot_estimate else ""))
        except BaseException:
            progress.end()
            if futures:
                n = sum(result.stored.values())
                err.write(f"fleet: stopped; {n} flight{'' if n == 1 else 's'} committed, the "
                          f"{len(futures)} not finished are not stored\n")
                client.cancel(list(futures))
            raise
        progress.end()
