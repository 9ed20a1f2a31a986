"""The run's summary: what each motor ended at, its worst, when it first warned, and the alerts.

Flow: the pipeline owns one :class:`SummaryBuilder`, feeds it every estimate and alert (as it feeds
the sinks), and at the end, also after an exception or a signal, calls
``sink.close(builder.result(stats))`` on every sink. :class:`McapSink` stores that dict in the MCAP;
:class:`SummarySink` writes it as JSON with :func:`write_summary`. The summary is::

    {"source": str, "vehicle": str, "filter": str, "t_start_s": float|null, "t_end_s": float|null,
     "estimates": int,
     "motors": [{"motor": 1, "loe_final": float|null, "loe_max": float|null,
                 "first_warning_s": float|null, "first_critical_s": float|null}, ...],
     "alerts": [{"t_s": float|null, "motor": int, "level": "warning"|"critical"|"ok",
                 "loe": float|null}, ...],
     "input": {"messages": int, "bad": int, "gaps": int}}

Times are seconds of vehicle boot time; floats are rounded to 4 decimals; NaN/inf become null.

- ``t_start_s`` / ``t_end_s``: time of the first / last estimate; null when there was none
  (``estimates`` is then 0 and every ``loe_final`` / ``loe_max`` is null).
- ``loe_final``: the motor's LOE in the last estimate.
- ``loe_max``: the maximum over the estimates taken while the gate was ``airborne`` (while not
  airborne the LOE is frozen at the last airborne value, so nothing is lost); NaN values are skipped;
  null when no airborne estimate had a finite value.
- ``first_warning_s``: the first alert of level ``warning`` *or* ``critical`` (reaching critical
  implies having reached the warning level); ``first_critical_s``: the first ``critical`` alert.
- ``alerts``: in arrival order, at most :data:`MAX_ALERTS` (the first ones: the onset is what matters;
  the first-warning/critical times still see every alert). Dropping is logged once.
"""

from __future__ import annotations

import json
import logging
import math
import os
from pathlib import Path

from mavhealth.errors import ConfigError, OutputError
from mavhealth.events import LEVELS, Alert, Estimate, InputMessage, InputStats

log = logging.getLogger(__name__)

MAX_ALERTS = 1000
MAX_MOTORS = 32


def _r4(x: object) -> float | None:
    """A float rounded to 4 decimals, or None for NaN/inf/None."""
    if x is None:
        return None
    x = float(x)  # type: ignore[arg-type]
    return round(x, 4) if math.isfinite(x) else None


class SummaryBuilder:
    """Accumulates estimates and alerts into the summary dict of the module doc (bounded memory)."""

    def __init__(self, source: str, vehicle: str, filter_name: str, n_motors: int):
        if type(n_motors) is not int or not 1 <= n_motors <= MAX_MOTORS:
            raise ConfigError("n_motors", f"an integer in 1..{MAX_MOTORS}", n_motors)
        for field_name, value in (("source", source), ("vehicle", vehicle), ("filter_name", filter_name)):
            if not isinstance(value, str):
                raise ConfigError(field_name, "a string", value)
        self.source = source
        self.vehicle = vehicle
        self.filter_name = filter_name
        self.n_motors = n_motors
        self._estimates = 0
        self._t_start_s: float | None = None
        self._t_end_s: float | None = None
        self._loe_final: tuple[float, ...] | None = None
        self._loe_max: list[float | None] = [None] * n_motors
        self._first_warning_s: list[float | None] = [None] * n_motors
        self._first_critical_s: list[float | None] = [None] * n_motors
        self._alerts: list[dict] = []
        self._alerts_dropped = 0

    def estimate(self, e: Estimate) -> None:
        if len(e.loe) != self.n_motors:
            raise ValueError(f"Estimate.loe: expected {self.n_motors} values, got {len(e.loe)}")
        if self._estimates == 0:
            self._t_start_s = e.t_s
        self._estimates += 1
        self._t_end_s = e.t_s
        self._loe_final = tuple(e.loe)
        if e.gate == "airborne":
            loe_max = self._loe_max
            for i, v in enumerate(e.loe):
                if math.isfinite(v) and (loe_max[i] is None or v > loe_max[i]):
                    loe_max[i] = v

    def alert(self, a: Alert) -> None:
        if a.level not in LEVELS:
            raise ValueError(f"Alert.level: expected one of {LEVELS}, got {a.level!r}")
        if type(a.motor) is not int or not 1 <= a.motor <= self.n_motors:
            raise ValueError(f"Alert.motor: expected an integer in 1..{self.n_motors}, got {a.motor!r}")
        i = a.motor - 1
        if a.level in ("warning", "critical") and self._first_warning_s[i] is None:
            self._first_warning_s[i] = a.t_s
        if a.level == "critical" and self._first_critical_s[i] is None:
            self._first_critical_s[i] = a.t_s
        if len(self._alerts) < MAX_ALERTS:
            self._alerts.append({"t_s": _r4(a.t_s), "motor": a.motor, "level": a.level, "loe": _r4(a.loe),
                                 "text": a.text})
        else:
            if self._alerts_dropped == 0:
                log.warning("summary: more than %d alerts; keeping the first %d in the list",
                            MAX_ALERTS, MAX_ALERTS)
            self._alerts_dropped += 1

    def result(self, stats: InputStats) -> dict:
        """The summary dict (a new one each call; the builder can go on)."""
        final = self._loe_final
        motors = [
            {
                "motor": i + 1,
                "loe_final": _r4(final[i]) if final is not None else None,
                "loe_max": _r4(self._loe_max[i]),
                "first_warning_s": _r4(self._first_warning_s[i]),
                "first_critical_s": _r4(self._first_critical_s[i]),
            }
            for i in range(self.n_motors)
        ]
        return {
            "source": self.source,
            "vehicle": self.vehicle,
            "filter": self.filter_name,
            "t_start_s": _r4(self._t_start_s),
            "t_end_s": _r4(self._t_end_s),
            "estimates": self._estimates,
            "motors": motors,
            "alerts": [dict(a) for a in self._alerts],
            "input": {"messages": int(stats.messages), "bad": int(stats.bad), "gaps": int(stats.gaps)},
        }


def write_summary(path: str | os.PathLike, summary: dict) -> None:
    """Writes ``summary`` as JSON at ``path`` atomically: serialise, write a temporary file in the same
    directory, fsync, ``os.replace``. The directory is created. A summary that does not serialise
    (NaN, an unknown object) raises ``ValueError`` / ``TypeError`` and leaves ``path`` untouched;
    a path that cannot be written raises :class:`~mavhealth.errors.OutputError` naming it."""
    path = Path(os.fspath(path))
    try:
        text = json.dumps(summary, indent=2, allow_nan=False) + "\n"  # ASCII: lone surrogates survive
    except (TypeError, ValueError) as exc:
        exc.add_note(f"while writing the summary {path}")
        raise
    data = text.encode()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(path, f"cannot create directory {path.parent}: {exc}") from exc
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{os.urandom(4).hex()}.tmp")
    try:
        # 0o666 under the umask, as a plain open() would give (mkstemp would make it 0o600).
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    except OSError as exc:
        raise OutputError(path, f"cannot create a file in {path.parent}: {exc}") from exc
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        if isinstance(exc, OSError):
            raise OutputError(path, str(exc)) from exc
        raise
    _fsync_dir(path.parent)


def _fsync_dir(directory: Path) -> None:
    """Makes the rename durable where the OS allows it (POSIX); elsewhere nothing to do."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


class SummarySink:
    """Writes the run's summary JSON at ``path`` when closed (see the module doc for the flow).

    ``close(summary)`` writes the dict the pipeline hands over. The sink also feeds a builder of its
    own, so that used alone (or when ``__exit__`` runs on an exception before ``close``) it still
    writes a summary; that one's ``input.messages`` counts the messages the sink saw, and ``bad`` /
    ``gaps`` are 0 since the sink does not see them. ``close`` is idempotent; writing after it
    raises ``ValueError``. Nothing is opened before close, so constructing the sink does no I/O.
    """

    def __init__(self, path: str | os.PathLike, source: str, vehicle: str, filter_name: str, n_motors: int):
        self.path = Path(os.fspath(path))
        self.builder = SummaryBuilder(source, vehicle, filter_name, n_motors)
        self._messages = 0
        self._closed = False

    def __repr__(self) -> str:
        return f"SummarySink({str(self.path)!r})"

    def __enter__(self) -> SummarySink:
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is None:
            self.close()
            return False
        try:
            self.close()
        except Exception:  # the run's own exception is the one to see; this one is logged
            log.exception("%r: could not write the summary after %s", self, exc_type.__name__)
        return False

    @property
    def closed(self) -> bool:
        return self._closed

    def estimate(self, e: Estimate) -> None:
        self._check_open("estimate")
        self.builder.estimate(e)

    def alert(self, a: Alert) -> None:
        self._check_open("alert")
        self.builder.alert(a)

    def message(self, m: InputMessage) -> None:
        self._check_open("message")
        self._messages += 1

    def close(self, summary: dict | None = None) -> None:
        """Writes ``summary`` (or, if None, this sink's own builder's result); a second call does nothing."""
        if self._closed:
            return
        if summary is None:
            summary = self.builder.result(InputStats(messages=self._messages))
        self._closed = True
        write_summary(self.path, summary)

    def _check_open(self, what: str) -> None:
        if self._closed:
            raise ValueError(f"{self!r}: {what}() after close()")
