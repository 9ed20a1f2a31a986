"""A PX4 ULog file as a source: :class:`UlogSource` parses it with pyulog (only the topics it reads),
checks what it parsed (corrupt formats and timestamps, dropouts, a truncated end), builds a stream of
records per topic (:mod:`.topics`, :mod:`.facts`) and merges them in time order, yielding
``(record, raw)``.
"""

from __future__ import annotations

import contextlib
import io
import logging
import math
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from pyulog import ULog
from pyulog.core import ULogException

from ...errors import InputError
from ...events import InputStats
from ...ids import ULOG_MAGIC
from ..magic import checked_log, file_starts_with
from ..records import Raw, Record
from .facts import FaultEvent, UlogInfo, _faults, _heartbeats
from .topics import _attitude, _battery, _landed, _local_position, _params, _servo, _Stream

log = logging.getLogger("mavhealth.ingest.ulog")  # one logger for the package, as before its split

# bytes we are willing to load: pyulog keeps the parsed topics in memory
MAX_ULOG_BYTES = 2 << 30
TOPICS = ("vehicle_attitude", "vehicle_angular_velocity", "vehicle_local_position", "actuator_outputs",
          "actuator_motors", "vehicle_status", "actuator_armed", "vehicle_land_detected", "battery_status",
          "rfly_ctrl_lxl", "vehicle_command")
GYRO_FALLBACK = "sensor_combined"  # parsed only when the log has no vehicle_angular_velocity
NEEDED_FIELDS = {  # a topic without these (a corrupt format definition) is not used
    "vehicle_attitude": ("q[0]", "q[1]", "q[2]", "q[3]"),
    "vehicle_angular_velocity": ("xyz[0]", "xyz[1]", "xyz[2]"),
    "sensor_combined": ("gyro_rad[0]", "gyro_rad[1]", "gyro_rad[2]"),
    "vehicle_local_position": ("x", "y", "z", "vx", "vy", "vz"),
    "actuator_outputs": ("output[0]",),
    "actuator_motors": ("control[0]",),
    "actuator_armed": ("armed",),
    "vehicle_command": ("command",),
}
MAX_TIMESTAMP_US = 1 << 62  # ~146 000 years: anything larger is a corrupt value


def looks_like_ulog(path: str | Path) -> bool:
    """Whether the file starts with the ULog magic bytes ``ULog\\x01\\x12\\x35``."""
    return file_starts_with(path, ULOG_MAGIC)


def ulog_info(path: str | Path) -> UlogInfo:
    """Parse a log and describe it (see :class:`UlogInfo`)."""
    return UlogSource(path).load()


class _TrackedFile(io.BufferedReader):
    """A file that remembers whether its last read returned some, but not all, of what was asked: pyulog
    stops silently at a message cut by the end of the file, and that is how we tell."""

    cut = False

    def read(self, size: int | None = -1) -> bytes:
        data = super().read(size)
        if size is not None and size > 0:
            self.cut = 0 < len(data) < size
        return data


class UlogSource:
    """A PX4 ULog file, read to its end; iterating yields ``(record, raw)`` in time order.

    The constructor only checks the file (exists, size, magic bytes); parsing happens at the first
    iteration or :meth:`load`. ``progress()`` is the fraction of records yielded.
    """

    def __init__(self, path: str | Path):
        self.path, self.size = checked_log(path, MAX_ULOG_BYTES)
        if not looks_like_ulog(self.path):
            raise InputError(f"{self.path}: not a ULog file (it does not start with the ULog magic bytes)")
        self.stats = InputStats()
        self.skipped: Counter = Counter()  # by reason, including what is also counted in stats.bad
        self._info: UlogInfo | None = None
        self._used: set[str] = set()  # topics records were made of
        self._streams: list[_Stream] = []
        self._total = 0
        self._done = 0

    @property
    def info(self) -> UlogInfo:
        return self.load()

    @property
    def fault_events(self) -> list[FaultEvent]:
        return list(self.load().fault_events)

    def progress(self) -> float:
        return self._done / self._total if self._total else (1.0 if self._info is not None else 0.0)

    def __iter__(self) -> Iterator[tuple[Record, Raw]]:
        self.load()
        streams = self._streams
        if not streams:
            return
        t = np.concatenate([s.t_us for s in streams])
        prio = np.concatenate([np.full(len(s.t_us), s.prio, dtype=np.int64) for s in streams])
        which = np.concatenate([np.full(len(s.t_us), k, dtype=np.int64) for k, s in enumerate(streams)])
        row = np.concatenate([np.arange(len(s.t_us), dtype=np.int64) for s in streams])
        order = np.lexsort((row, which, prio, t))
        makers = [s.make for s in streams]
        self._total = len(order)
        self._done = 0
        for k, i in zip(which[order].tolist(), row[order].tolist(), strict=True):
            self._done += 1
            self.stats.messages += 1
            yield makers[k](i)

    # -- parsing -------------------------------------------------------------------------------------
    def load(self) -> UlogInfo:
        """Parse the file (once) and prepare the records; returns what the log is."""
        if self._info is not None:
            return self._info
        ulog, cut = self._parse(TOPICS)
        topics = self._usable(ulog)
        if not any(name in topics for name in ("vehicle_attitude", "actuator_outputs", "actuator_motors",
                                               "vehicle_local_position", "vehicle_status")):
            raise InputError(f"{self.path}: no data of the topics mavhealth reads "
                             f"({', '.join(TOPICS[:5])}, ...): an empty, truncated or corrupt log")
        if "vehicle_attitude" in topics and "vehicle_angular_velocity" not in topics \
                and "rollspeed" not in topics["vehicle_attitude"]:
            # an older log: the raw gyro is the only measured rate (the biggest topic: parsed only here)
            gyro, _ = self._parse((GYRO_FALLBACK,))
            topics.update(self._usable(gyro))
        self._check_integrity(ulog, cut)
        initial = [(str(k), v) for k, raw in sorted(ulog.initial_parameters.items())
                   if (v := _param_value(raw)) is not None]
        changed = [(int(t), str(k), v) for t, k, raw in ulog.changed_parameters
                   if (v := _param_value(raw)) is not None and 0 <= int(t) < MAX_TIMESTAMP_US]
        self._bad("parameter not a finite number (or at no plausible time)",
                  len(ulog.initial_parameters) + len(ulog.changed_parameters) - len(initial) - len(changed))
        params = dict(initial)

        att, rate_source = _attitude(self, topics)
        pos = _local_position(self, topics.get("vehicle_local_position"))
        servo, out_source, out_scale = _servo(self, topics, params)
        landed = _landed(self, topics.get("vehicle_land_detected"))
        batt = _battery(self, topics.get("battery_status"))
        data_streams = [s for s in (att, pos, servo, landed, batt) if s is not None]
        t_first = min([int(s.t_us[0]) for s in data_streams if len(s.t_us)] + [int(ulog.start_timestamp)])
        t_end = max([int(s.t_us[-1]) for s in data_streams if len(s.t_us)] + [int(ulog.last_timestamp)])
        mav_type, hb, arming = _heartbeats(self, topics, params, t_first, ulog.start_timestamp, t_end,
                                                sum(len(s.t_us) for s in data_streams))
        faults = _faults(self, ulog, topics)
        self._streams = [*hb, *_params(initial, changed, t_first), *data_streams]
        self._total = sum(len(s.t_us) for s in self._streams)

        rates = {}
        for name in sorted(self._used):
            ts = topics[name]["timestamp"].astype(np.int64)
            span_s = (int(ts[-1]) - int(ts[0])) / 1e6 if len(ts) > 1 else 0.0
            rates[name] = (len(ts), round((len(ts) - 1) / span_s, 1) if span_s > 0 else 0.0)
        msg_info = ulog.msg_info_dict
        self._info = UlogInfo(
            path=str(self.path), sys_name=str(msg_info.get("sys_name", "")),
            ver_hw=str(msg_info.get("ver_hw", "")), ver_sw=str(msg_info.get("ver_sw", "")),
            t_start_us=int(ulog.start_timestamp), t_end_us=t_end, topics=rates, rate_source=rate_source,
            output_source=out_source, output_scale=out_scale, mav_type=mav_type,
            arming_changes=tuple(arming), fault_events=tuple(faults),
            file_corruption=bool(ulog.file_corruption), dropouts=len(ulog.dropouts), truncated=cut,
            sys_uuid=str(msg_info.get("sys_uuid", ""))[:64])
        if self.skipped:
            log.info("%s: skipped %s", self.path.name,
                     ", ".join(f"{n} {why}" for why, n in sorted(self.skipped.items())))
        return self._info

    def parse(self, topics: tuple[str, ...]):
        """The pyulog ``ULog`` of the file with only ``topics`` (its info fields always), and what was
        cut — for a reader that needs what the records leave out (:mod:`mavhealth.fleet.logmeta`)."""
        return self._parse(tuple(topics))

    def _parse(self, topics: tuple[str, ...]):
        printed = io.StringIO()  # pyulog reports problems with print(); they go to our log instead
        try:
            raw = open(self.path, "rb", buffering=0)  # pyulog closes it
        except OSError as exc:
            raise InputError(f"{self.path}: cannot read: {exc.strerror or exc}") from None
        f = _TrackedFile(raw, buffer_size=1 << 20)
        try:
            with contextlib.redirect_stdout(printed):
                ulog = ULog(f, message_name_filter_list=list(topics))
        except ULogException as exc:
            raise InputError(f"{self.path}: not a readable ULog file: {exc}") from None
        except (OSError, MemoryError) as exc:
            raise InputError(f"{self.path}: cannot read: {exc}") from None
        except Exception as exc:  # pyulog raises what its parsing hits on damaged data (struct.error, …)
            raise InputError(f"{self.path}: cannot read as a ULog file: {type(exc).__name__}: {exc}"[:300]) \
                from None
        finally:
            f.close()
            for line in printed.getvalue().splitlines():
                if line.strip():
                    log.warning("%s: pyulog: %s", self.path.name, line.strip())
        return ulog, f.cut

    def _usable(self, ulog) -> dict[str, dict[str, np.ndarray]]:
        """Instance 0 of each topic parsed, if it has the fields we need."""
        topics = {}
        for d in ulog.data_list:
            if d.multi_id != 0:
                continue
            missing = [f for f in ("timestamp", *NEEDED_FIELDS.get(d.name, ())) if f not in d.data]
            if missing:
                self._bad(f"{d.name} without {', '.join(missing)}", len(next(iter(d.data.values()), [])))
                log.warning("%s: topic %s has no field %s (a corrupt format?): not used", self.path.name,
                            d.name, ", ".join(missing))
                continue
            data = d.data
            ts = data["timestamp"]
            sane = ts < MAX_TIMESTAMP_US
            if not sane.all():  # a corrupt timestamp: it would wrap around in int64
                self._bad(f"{d.name} timestamp not plausible", int(np.count_nonzero(~sane)))
                data = {k: v[sane] for k, v in data.items()}
                if not len(data["timestamp"]):
                    continue
            topics[d.name] = data
        return topics

    def _check_integrity(self, ulog, cut: bool) -> None:
        if ulog.file_corruption:
            self._bad("file corruption (pyulog)")
            log.warning("%s: pyulog detected file corruption; read what it could", self.path)
        if cut:
            self._bad("truncated (a message cut by the end of the file)")
            log.warning("%s: ends in the middle of a message (truncated?); read what it could", self.path)
        if ulog.dropouts:
            self._bad("logging dropouts", len(ulog.dropouts))
            total_ms = sum(int(d.duration) for d in ulog.dropouts)
            where = ", ".join(f"{d.timestamp / 1e6:.3f} s ({d.duration} ms)" for d in ulog.dropouts[:10])
            more = f" and {len(ulog.dropouts) - 10} more" if len(ulog.dropouts) > 10 else ""
            log.warning("%s: %d logging dropouts, %d ms lost in all: at %s%s", self.path.name,
                        len(ulog.dropouts), total_ms, where, more)

    def _bad(self, why: str, n: int = 1) -> None:
        if n:
            self.stats.bad += n
            self.skipped[why] += n


def _param_value(raw: object) -> float | None:
    """A parameter's value as a float; None if it is not a finite number (a corrupt file)."""
    try:
        v = float(raw)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None
