"""The summary as a JSON file: :func:`write_summary` (atomic) and :class:`SummarySink`, the sink that
writes it at the end of a run and checkpoints it during the run."""

from __future__ import annotations

import json
import logging
import os
import threading
from pathlib import Path
from typing import ClassVar

from mavhealth.errors import ConfigError, OutputError, UsageError
from mavhealth.events import Alert, Estimate, InputMessage, InputStats
from mavhealth.sinks.atomic import write_atomic
from mavhealth.sinks.closing import ClosedOnExit
from mavhealth.sinks.summary.builder import SummaryBuilder

log = logging.getLogger("mavhealth.sinks.summary")  # its name before the split: the CLI prints it


def write_summary(path: str | os.PathLike, summary: dict) -> None:
    """Writes ``summary`` as JSON at ``path`` atomically: serialise, write a temporary file in the same
    directory, fsync, ``os.replace`` (:func:`~mavhealth.sinks.atomic.write_atomic`). The directory is
    created. A summary that does not serialise (NaN, an unknown object) raises ``ValueError`` /
    ``TypeError`` and leaves ``path`` untouched; a path that cannot be written raises
    :class:`~mavhealth.errors.OutputError` naming it."""
    path = Path(os.fspath(path))
    write_atomic(path, summary_bytes(path, summary))


def summary_bytes(path: Path, summary: dict) -> bytes:
    """The summary file's bytes (ValueError / TypeError, naming ``path``, if it does not serialise)."""
    try:
        text = json.dumps(summary, indent=2, allow_nan=False) + "\n"  # ASCII: lone surrogates survive
    except (TypeError, ValueError) as exc:
        exc.add_note(f"while writing the summary {path}")
        raise
    return text.encode()


class SummarySink(ClosedOnExit):
    """Writes the run's summary JSON at ``path`` when closed (see :mod:`mavhealth.sinks.summary` for the
    flow), and the summary so far whenever :meth:`checkpoint` is called.

    ``checkpoint(summary)`` rewrites ``path`` (atomically) with ``summary`` marked ``"complete":
    false``; :class:`mavhealth.runner.Session` calls it when the MCAP is created (so a previous run's
    summary never stays beside a new MCAP) and then every few seconds, so that a hard kill still leaves
    a summary of the run up to then. A checkpoint that cannot be written is logged (once) and the run
    goes on; ``close`` tries again and raises. ``close(summary)`` writes the dict the pipeline hands
    over (the pipeline marks it ``"complete": true``). Used alone (``own_builder``, the default) the
    sink also feeds a builder of its own, so that it still writes a summary when closed without one
    (or when ``__exit__`` runs on an exception before ``close``); that one's ``input.messages``
    counts the messages the sink saw, and ``bad`` / ``gaps`` are 0 since the sink does not see them.
    A session that builds the summary itself (``own_builder=False``) is not built twice. ``close`` is
    idempotent; writing after it raises ``ValueError``. Nothing is opened before close, so
    constructing the sink does no I/O.

    ``background``: a checkpoint is serialised at once (a summary that does not serialise still raises
    there) but written — the temporary file, its fsync, the rename: milliseconds, tens of them on an SD
    card — by a thread of the sink's, so that a live link's packets do not wait for the disk. A newer
    checkpoint replaces one not yet written; ``checkpoint`` then returns False only once a write has
    failed. ``close`` waits for a write in progress, drops one not started (the final summary replaces
    it) and writes the final summary itself.
    """

    def __init__(self, path: str | os.PathLike, source: object, vehicle: object, filter_name: object,
                 n_motors: object, own_builder: object = True, background: object = False):
        # typed object: the builder checks them and names the wrong one (compiled, a parameter typed str
        # or int would refuse it first with a TypeError that names neither it nor the setting)
        try:
            self.path = Path(os.fspath(path))
        except TypeError:
            raise ConfigError("path", "a path (str or os.PathLike)", path) from None
        for field_name, value in (("own_builder", own_builder), ("background", background)):
            if type(value) is not bool:
                raise ConfigError(field_name, "True or False", value)
        self.builder = SummaryBuilder(source, vehicle, filter_name, n_motors) if own_builder else None
        self.wants_messages = bool(own_builder)  # counted for its own summary only
        self._messages = 0
        self._closed = False
        self._checkpoint_failed = False
        self._background = bool(background)
        self._pending: bytes | None = None  # a checkpoint's bytes the writer has not taken yet
        self._wake = threading.Condition()
        self._writer: threading.Thread | None = None
        self._stopping = False

    def __repr__(self) -> str:
        return f"SummarySink({str(self.path)!r})"

    close_failed: ClassVar[str] = "could not write the summary"
    exit_log: ClassVar[logging.Logger] = log

    @property
    def closed(self) -> bool:
        return self._closed

    def estimate(self, e: Estimate) -> None:
        self._check_open("estimate")
        if self.builder is not None:
            self.builder.estimate(e)

    def alert(self, a: Alert) -> None:
        self._check_open("alert")
        if self.builder is not None:
            self.builder.alert(a)

    def message(self, m: InputMessage) -> None:
        self._check_open("message")
        self._messages += 1

    def close(self, summary: dict | None = None) -> None:
        """Writes ``summary`` (or, if None, this sink's own builder's result); a second call does nothing."""
        if self._closed:
            return
        if summary is None:
            if self.builder is None:
                raise UsageError(f"{self!r}: made without a builder of its own, closed without a summary")
            summary = {**self.builder.result(InputStats(messages=self._messages)), "complete": True}
        self._closed = True
        self._stop_writer()
        write_summary(self.path, summary)

    def checkpoint(self, summary: dict) -> bool:
        """Writes ``summary`` marked ``"complete": false`` (the run goes on); False if it could not be
        written (logged the first time: an unwritable path is said again, and raised, at close). With
        ``background``, handed to the sink's writer thread (see the class doc)."""
        self._check_open("checkpoint")
        data = summary_bytes(self.path, {**summary, "complete": False})
        if not self._background:
            return self._write_checkpoint(data)
        with self._wake:
            self._pending = data
            if self._writer is None:
                self._writer = threading.Thread(target=self._write_pending, name="mavhealth-summary",
                                                daemon=True)
                self._writer.start()
            self._wake.notify()
        return not self._checkpoint_failed

    def _write_checkpoint(self, data: bytes) -> bool:
        try:
            write_atomic(self.path, data)
        except OutputError as exc:
            if not self._checkpoint_failed:
                log.warning("%s; the summary is tried again at the end of the run", exc)
            self._checkpoint_failed = True
            return False
        return True

    def _write_pending(self) -> None:
        """The writer thread: the latest checkpoint handed over, until the sink closes."""
        while True:
            with self._wake:
                while self._pending is None and not self._stopping:
                    self._wake.wait()
                if self._stopping:
                    return
                data, self._pending = self._pending, None
            assert data is not None  # the wait above ends on a pending checkpoint when not stopping
            self._write_checkpoint(data)

    def _stop_writer(self) -> None:
        if self._writer is None:
            return
        with self._wake:
            self._stopping, self._pending = True, None  # the final summary replaces a pending one
            self._wake.notify()
        self._writer.join()

    def _check_open(self, what: str) -> None:
        if self._closed:
            raise UsageError(f"{self!r}: {what}() after close()")
