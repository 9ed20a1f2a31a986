"""One log replayed in a worker: the same path as ``mavhealth replay`` (:func:`mavhealth.ingest.sources.
open_log` → :class:`~mavhealth.monitor.HealthMonitor` → :func:`mavhealth.runner.run`), so the summary is
the one ``replay`` writes for that file, bit for bit; only no MCAP and no summary file are written
(the history keeps the summary) and nothing is sent to a ground station.

:func:`replay_log` is what a Dask worker runs: it takes and returns plain picklable values and never
raises for a bad log — an error becomes an :class:`Outcome` with ``ok`` False and the reason, as
``replay`` would print it.
"""

from __future__ import annotations

import hashlib
import logging
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from ..errors import MavhealthError
from ..filters import DEFAULT_FILTER
from ..identity import VehicleIdentity, source_uid, vehicle_identity

log = logging.getLogger(__name__)

KINDS = {"TlogSource": "tlog", "DataflashSource": "dataflash", "UlogSource": "ulog"}
HASH_BLOCK = 1 << 20


@dataclass(frozen=True)
class ReplaySettings:
    """What a fleet replay is run with: ``replay``'s defaults (no ``--vehicle``: the profile comes from
    the log or the simulator's announcement; no baseline). Stored with each flight."""

    filter_name: str = DEFAULT_FILTER
    warning: float = 0.2
    critical: float = 0.5
    basis: str = "auto"
    identify: str = "auto"

    def monitor(self):
        """A monitor configured as ``mavhealth replay LOG`` configures its own (``cli.commands._monitor``)."""
        from ..config import MonitorConfig
        from ..health import HealthConfig
        from ..monitor import HealthMonitor

        health = HealthConfig(warning=self.warning, critical=self.critical)
        return HealthMonitor(None, MonitorConfig(filter_name=self.filter_name, health=health, sysid=None,
                                                 compid=None, baseline=None, health_basis=self.basis,
                                                 param_wait_s=0.0, identify=self.identify))

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class Outcome:
    """What a worker sends back for one log. ``ok`` False: nothing to store, ``reason`` says why (one
    line). ``exit_code``: what ``mavhealth replay`` would exit with for this log. ``cannot_estimate``:
    why nothing was estimated (the vehicle is not a multirotor, its stream is too slow …), None when
    that is not what happened. ``wall_s``: the worker's wall time for it (run to run, not a result)."""

    path: str
    sha256: str
    size: int
    ok: bool
    exit_code: int
    reason: str | None = None
    kind: str = ""
    summary: dict | None = None
    identity: VehicleIdentity | None = None
    meta: dict = field(default_factory=dict)
    cannot_estimate: str | None = None
    wall_s: float = 0.0


def file_sha256(path: str | Path) -> tuple[str, int]:
    """(hex SHA-256 of the file's content, its size in bytes)."""
    h = hashlib.sha256()
    size = 0
    with open(path, "rb") as fh:
        while block := fh.read(HASH_BLOCK):
            h.update(block)
            size += len(block)
    return h.hexdigest(), size


def _quiet_logs() -> None:
    """In a worker process with no logging set up, the warnings of the replay (corrupt bytes skipped …)
    would go to its stderr, unformatted, between the client's progress lines; the summary (and so the
    history) already says what they say. A process that set up logging (the CLI's own) is left alone."""
    pkg = logging.getLogger("mavhealth")
    if not logging.getLogger().handlers and not pkg.handlers:
        pkg.addHandler(logging.NullHandler())


def _no_sinks(monitor) -> list:
    return []


def replay_log(path: str, settings: ReplaySettings, sha256: str | None = None) -> Outcome:
    """Replay the log at ``path`` (see the module docstring). ``sha256``: its hash when it was queued;
    a file whose content changed since is not replayed (the history would say it was another)."""
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)  # as the CLI: tiny matrices, BLAS threads only contend (and the worker has one)
    _quiet_logs()
    t0 = time.monotonic()

    def failed(reason: str, digest: str = sha256 or "", size: int = 0) -> Outcome:
        return Outcome(path, digest, size, False, 2, reason=reason, wall_s=time.monotonic() - t0)

    try:
        digest, size = file_sha256(path)
    except OSError as exc:
        return failed(f"cannot read: {exc.strerror or exc}")
    if sha256 is not None and digest != sha256:
        return failed("the file changed after it was queued: replay it again", digest, size)
    try:
        return _replay(path, settings, digest, size, t0)
    except (MavhealthError, OSError) as exc:  # what `replay` reports as "mavhealth: ..." and exit 2
        return failed(str(exc), digest, size)
    except Exception as exc:  # a bug: this log fails, the batch goes on (the traceback is in the worker log)
        log.exception("%s: replay failed", path)
        return failed(f"internal error: {type(exc).__name__}: {exc}"[:500], digest, size)


def _replay(path: str, settings: ReplaySettings, digest: str, size: int, t0: float) -> Outcome:
    from ..cli.display import EXIT_CODES
    from ..ingest.sources import open_log
    from ..runner import run
    from .logmeta import read_log_meta

    src = open_log(path)
    monitor = settings.monitor()
    summary = run(src, monitor, _no_sinks, str(path))
    if src.stats.messages == 0:
        return Outcome(path, digest, size, False, 2, reason=f"no usable MAVLink message found "
                       f"({src.stats.bad} bad)", wall_s=time.monotonic() - t0)
    why = monitor.why_no_estimate() if not summary.get("estimates") else None
    code = 2 if why else EXIT_CODES.get(summary.get("verdict", "not judged"), 2)
    kind = KINDS.get(type(src).__name__, type(src).__name__)
    identity = vehicle_identity(monitor, source_uid(src))
    meta = read_log_meta(path, kind, monitor.sysid, monitor.compid)
    return Outcome(path, digest, size, True, code, kind=kind, summary=summary, identity=identity,
                   meta=meta.as_dict(), cannot_estimate=why, wall_s=time.monotonic() - t0)
