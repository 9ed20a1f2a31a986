"""ArduPilot DataFlash (``.bin``) logs → the project's records, read with pymavlink's ``DFReader``.

A DataFlash log is what the autopilot writes to its SD card: no MAVLink, no HEARTBEAT, its own message
types with ``TimeUS`` (µs since boot), or ``TimeMS`` (ms) in ArduCopter 3.1–3.3 logs, whose PARM and EV
have no time field (they take the time of the message before them). A log whose ATT or RCOU has neither
is refused with an :class:`InputError` naming what is missing, as is pymavlink's text ``.log`` format
(not read). :class:`DataflashSource` turns them into the records of
:mod:`mavhealth.ingest.records`, in vehicle-time order, as ``(record, raw)`` pairs like
:class:`~mavhealth.ingest.sources.TlogSource` (``raw`` has ``get_type()`` and ``to_dict()``):

* ``Attitude`` per ATT (Roll, Pitch, Yaw in degrees → rad — raw integer centidegrees where the format
  has no multiplier —, Yaw 0..360 wrapped to (−π, π]), with the
  body rates of the RATE message (R, P, Y: the measured rates in deg/s; RDes… are the desired ones) or,
  in a log without RATE (3.x logs), of IMU instance 0 (GyrX/Y/Z, rad/s). ArduCopter writes RATE right
  after ATT in the same loop (11–160 µs later in the logs we have), so the rate sample used is the one
  *nearest* in time among the latest before the ATT and the first after it (within 20 ms); "the latest"
  alone would be one logging period (100 ms at the 10 Hz these logs have) stale. No rate sample yet:
  no Attitude.
* ``LocalPosition`` per XKF1 of core 0 (EKF3), or NKF1 (EKF2) in a log without XKF1, or EKF1 (the
  EKF of 3.1–3.3) unless AHRS_EKF_USE is 0 (that EKF then did not fly the vehicle and its estimate may
  have diverged unnoticed, as in the 2014 Erle logs). None of them: no LocalPosition, and the aligner
  makes attitude-only steps.
* ``ServoOutput`` per RCOU (C1..C14, Ch1..Ch12 of 3.2/3.3 or Chan1..Chan8 of 3.0/3.1, as 16 channels,
  missing ones 0; a non-motor channel outside 0..3000 µs — the uninitialised outputs of 3.x logs — is 0).
  A motor on an output above 14 (SERVO15..SERVO32_FUNCTION 33..40) is in RCO2 (C15..C18) or RCO3
  (C19..C32), which ArduPilot writes right after RCOU, each only while one of its outputs is enabled:
  then each RCOU is combined with the RCO2/RCO3 of its output cycle (≤ 2 ms after it) into one
  ServoOutput of 32 channels (outputs 1..32, 0 where not logged) at the RCOU's time; an RCOU without the
  message a motor is read from is dropped and counted bad, and a log without that message at all is
  refused (:class:`InputError` naming the SERVOn_FUNCTION). Logs whose motors are all on outputs 1..14
  give 16-channel outputs from RCOU alone.
* ``ParamValue`` per PARM, all of them in log order (mid-flight changes included).
* ``Battery`` per BAT instance 0 (Volt), or CURR in older logs (int16 centivolts in 3.x); 0 V means
  "not reported" (None).
* ``Heartbeat``: synthesised, sysid 1 compid 1, autopilot 3 (ARDUPILOTMEGA); one before every other
  record, one at every arming change, one per second of log time. MAV_TYPE from FRAME_CLASS (1 QUAD →
  QUADROTOR, 2 HEXA → HEXAROTOR, 3 OCTA and 4 OCTAQUAD → OCTOROTOR, 5 Y6 → HEXAROTOR as ArduCopter itself
  reports it, though its coaxial pairs are not the flat hexa the model assumes; any other class →
  GENERIC, so the monitor refuses the vehicle with its clear message). FRAME_CLASS missing or 0: the
  number of motor outputs (SERVOn_FUNCTION 33..40, 4/6/8), else the "Frame: QUAD…" text message that
  ArduCopter 3.x logs (it had no FRAME_CLASS parameter), else the number of leading RCOU channels at
  exactly the spin-armed PWM (4/6/8) — armed at idle every motor outputs it.
* Armed: from the arming events, ARM.ArmState (newer logs) and EV Id 10 ARMED / 11 DISARMED (both kinds
  are in newer logs, at the same time; either changes the state). A log whose first arming event is a
  disarm, or that has none, started armed (ArduPilot opens the log file at arming and the ARM record
  is often lost, as in the rrc_ftc logs): it counts as armed from the first RCOU in which every motor
  output is at or above the spin-when-armed PWM, ``MOT_PWM_MIN + MOT_SPIN_ARM·(MOT_PWM_MAX −
  MOT_PWM_MIN)`` (RC3_MIN/RC3_MAX when MOT_PWM_MIN/MAX are 0, as ArduCopter does; 3.x: ``RC3_MIN +
  MOT_SPIN_ARMED``; 1 µs rounding allowed), until a disarm event.
* No ``LandedState``: DataFlash has no landed state (EV 17/18/28 are land-detector events; not used).

The log is read twice: a first pass over PARM, MSG, ARM and EV only (about 1 % of a log) finds the frame
and the first arming event, so that the Heartbeat comes before the parameters (the monitor ignores
records of a vehicle it has not seen a heartbeat from, and FRAME_CLASS is logged after the MOT_*
parameters). Both passes use ``recv_match`` with a type list, which jumps through DFReader's offset
index (2–3× faster than parsing every message: 0.16 s instead of 0.35 s for a 2 MB log).

Order: DataFlash is written almost in time order (XKF1 arrives up to 2 ms late); records go through a
reorder buffer of 0.1 s and come out sorted by ``TimeUS``; ties: ParamValue/Heartbeat/Battery, then
ServoOutput, LocalPosition, Attitude. A record more than 0.1 s out of order is dropped and counted bad.

Corrupt data: DFReader skips bytes that are not a message, but its index *stops* at the first header
with a type no FMT defined, and a corrupt FMT replaces a type's format (or makes its constructor raise);
where its index skipped bytes or ends early, the index is rebuilt here (:func:`_index`: unknown types
skipped, the first definition of a type kept). The regions skipped are counted in ``stats.bad``, as are
messages with NaN, infinite or implausible fields (angles beyond ±180°/±90°, rates > 40 rad/s, motor PWM
outside 0..3000 µs) and messages whose time jumps implausibly (:func:`_timed`: more than 1 s ahead and
not confirmed by the next 3, or more than 0.1 s behind). Should pymavlink raise all the same, the
records read are kept and ``stats.stopped`` says where and why; it also says so when the records span
much less vehicle time than the file covers (``span_s`` vs ``file_span_s``). A partial
last message is normal (logs are written in blocks) and not counted. pymavlink's indexer writes a line
per skipped byte to the process's stderr (C ``fprintf``); that is silenced while the index is built.
Memory: DFReader keeps an offset index of every message (≈ 40 bytes each, ~1 MB for a 2 MB log) — files
over :data:`MAX_DATAFLASH_BYTES` are refused; what this module holds beyond that is bounded by the
reorder window.
"""

from __future__ import annotations

import contextlib
import heapq
import io
import logging
import math
import os
import struct
import sys
import tempfile
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import InputError
from ..events import InputStats
from .magic import file_starts_with
from .records import Attitude, Battery, Heartbeat, LocalPosition, ParamValue, Record, ServoOutput

os.environ.setdefault("MAVLINK20", "1")  # as sources.py: must precede the pymavlink import
os.environ.setdefault("MAVLINK_DIALECT", "ardupilotmega")
from pymavlink import DFReader  # noqa: E402

log = logging.getLogger(__name__)

DATAFLASH_MAGIC = b"\xa3\x95\x80"  # message header A3 95, then type 0x80: the FMT message that opens a log
MAX_DATAFLASH_BYTES = 1 << 30  # DFReader's offset index costs ~40 bytes per message: ~0.5 GB at this size
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_TYPE_GENERIC = 0
MAV_STATE_STANDBY = 3
MAV_STATE_ACTIVE = 4
MAV_MODE_FLAG_SAFETY_ARMED = 128
EV_ARMED, EV_DISARMED = 10, 11
HEARTBEAT_PERIOD_US = 1_000_000
REORDER_US = 100_000
PAIR_US = 20_000  # the rate sample logged with an ATT is at most this far from it
JUMP_US = 1_000_000  # a time this far ahead of the messages before it must be confirmed by those after
CONFIRM = 3  # … by this many timed messages near it, else it is a corrupt time and the message is dropped
LOST_MIN_S, LOST_FRACTION = 5.0, 0.05  # time not read beyond max(these) is reported in stats.stopped
TAIL_BYTES = 528  # garbage shorter than this at the end of a log is normal (DFReader's convention)
MAX_PWM_US = 3000
MAX_RATE_RAD_S = 40.0  # gyros of these autopilots saturate at 2000 °/s ≈ 35 rad/s
N_SERVO = 16  # the width of a ServoOutput read from RCOU alone (SERVO_OUTPUT_RAW port 0: outputs 1-16)
N_OUTPUTS = 32  # SERVO1..SERVO32_FUNCTION; the width of a ServoOutput combined from RCOU, RCO2 and RCO3
RCOU_OUTPUTS = 14  # RCOU carries outputs 1-14 (C1..C14)
# the messages ArduPilot logs the outputs above 14 in, right after RCOU (each only while one of its
# outputs is enabled): name, first and last output (1-based)
OUTPUT_GROUPS = (("RCO2", 15, 18), ("RCO3", 19, 32))
GROUP_US = 2_000  # an RCO2/RCO3 at most this long after an RCOU is of the same output cycle

# FRAME_CLASS → MAV_TYPE, as ArduCopter reports it in its HEARTBEAT, for the frames the monitor models
FRAME_MAV_TYPE = {1: 2, 2: 13, 3: 14, 4: 14, 5: 13}
FRAME_CLASS_NAMES = {0: "UNDEFINED", 1: "QUAD", 2: "HEXA", 3: "OCTA", 4: "OCTAQUAD", 5: "Y6", 6: "HELI",
                     7: "TRI", 8: "SINGLE", 9: "COAX", 10: "BICOPTER", 11: "HELI_DUAL", 12: "DODECAHEXA",
                     13: "HELI_QUAD", 14: "DECA", 15: "SCRIPTING_MATRIX", 16: "6DOF_SCRIPTING",
                     17: "DYNAMIC_SCRIPTING_MATRIX"}
FRAME_MSG_CLASS = {"QUAD": 1, "HEXA": 2, "OCTA": 3, "OCTAQUAD": 4, "OCTA_QUAD": 4, "Y6": 5, "HELI": 6,
                   "TRI": 7, "SINGLE": 8, "COAX": 9, "BICOPTER": 10, "DODECA_HEXA": 12, "DECA": 14}
MOTORS_TO_CLASS = {4: 1, 6: 2, 8: 3}
PRIO_STATE, PRIO_SERVO, PRIO_POSITION, PRIO_ATTITUDE = 0, 1, 2, 3


def looks_like_dataflash(path: str | Path) -> bool:
    """Whether a file starts like an ArduPilot DataFlash binary log (the FMT message header A3 95 80)."""
    return file_starts_with(path, DATAFLASH_MAGIC)


class Synthesised:
    """The ``raw`` of a record that no single log message carries (the Heartbeat): a type name and
    fields, with the ``get_type()`` / ``to_dict()`` of a pymavlink message."""

    __slots__ = ("_type", "_fields")

    def __init__(self, type_name: str, fields: dict):
        self._type = type_name
        self._fields = fields

    def get_type(self) -> str:
        return self._type

    def to_dict(self) -> dict:
        return {"mavpackettype": self._type, **self._fields}


@dataclass(frozen=True)
class LogFacts:
    """What the first pass found: the frame (and where from), motor channels, arming, the types to read."""

    frame_class: int | None
    frame_from: str
    mav_type: int
    # 0-based servo channels of the motors, as at the start of the log: every output with a motor's
    # SERVOn_FUNCTION when all are below 15, else the lowest output of each motor (the one read)
    motor_channels: tuple[int, ...]
    spin_arm_pwm_us: float
    first_arming: bool | None  # the first arming event: True armed, False disarmed, None: none at all
    rate_type: str | None  # "RATE" or "IMU"
    position_type: str | None  # "XKF1" or "NKF1"
    battery_type: str | None  # "BAT" or "CURR"
    servo_fields: tuple[str, ...]  # RCOU's C1..Cn (or Ch1..Chn, Chan1..Chann in 3.x logs)
    types: frozenset[str] = field(default_factory=frozenset)  # what the second pass reads
    # per type read: its time field and µs per unit ("TimeUS", 1) or ("TimeMS", 1000); types without
    # one (PARM, EV of 3.x logs) are not in it and take the time of the message before them
    time_fields: dict = field(default_factory=dict)
    angle_scale: float = 1.0  # ATT Roll/Pitch/Yaw → degrees (0.01 where they are raw centidegrees)
    volt_scale: float = 1.0  # battery Volt → V (0.01 for the int16 centivolts of 3.x CURR)
    # a motor on an output above 14: RCOU and the RCO2/RCO3 of the log are combined into 32-channel
    # ServoOutputs; per message, its (field, 0-based output) pairs. Empty: RCOU alone, 16 channels
    output_fields: dict = field(default_factory=dict)
    needed_groups: frozenset[str] = field(default_factory=frozenset)  # RCO2/RCO3 a motor is read from


@dataclass(frozen=True, slots=True)
class _Arming:
    """An arming event of the log (internal: becomes a Heartbeat if it changes the state)."""

    armed: bool
    source: str


class DataflashSource:
    """An ArduPilot DataFlash log (``.bin``), read to its end; see the module docstring for what is made of
    it. ``stats`` counts the messages used and the bad (corrupt regions, NaN fields, out of order);
    ``progress()`` is the fraction of the file read; ``facts`` is what the first pass found."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.is_file():
            raise InputError(f"{self.path}: no such file")
        self.size = self.path.stat().st_size
        if self.size > MAX_DATAFLASH_BYTES:
            raise InputError(f"{self.path}: {self.size} bytes is larger than the {MAX_DATAFLASH_BYTES} "
                             "we read from a DataFlash log")
        if not looks_like_dataflash(self.path):
            raise InputError(f"{self.path}: not an ArduPilot DataFlash log (it does not start with the "
                             "FMT header A3 95 80)")
        self.stats = InputStats()
        self.facts: LogFacts | None = None
        self.counts: Counter = Counter()  # records yielded, by type
        self.span_s: float | None = None  # vehicle time read: first to last data record yielded, s
        self.file_span_s: float | None = None  # vehicle time the file covers (first to last message), s
        self._t_first_us: int | None = None
        self._t_last_us: int | None = None
        self._reader = None
        self._done = False

    def progress(self) -> float:
        if self._done:
            return 1.0
        r = self._reader
        if r is None or not self.size:
            return 0.0
        return min(1.0, r.offset / self.size)

    def __iter__(self) -> Iterator[tuple[Record, object]]:
        self._done = False
        self.stats.stopped = None
        self.span_s = self.file_span_s = None
        self._t_first_us = self._t_last_us = None
        self._reader = reader = _open(self.path)
        try:
            self.stats.bad += _repair_index(reader, self.path)
            self.facts = facts = _first_pass(reader, self.path)
            log.info("%s: frame %s (from %s) → MAV_TYPE %d; %s; rates from %s, position from %s, "
                     "battery from %s", self.path.name, FRAME_CLASS_NAMES.get(facts.frame_class, "unknown"),
                     facts.frame_from, facts.mav_type, _arming_story(facts), facts.rate_type,
                     facts.position_type, facts.battery_type)
            file_span = _file_span_us(reader, facts)
            reader.rewind()
            stopped: list[str] = []
            msgs = _timed(_matching(reader, sorted(facts.types), stopped), facts, self.stats)
            yield from self._output(_ordered(_read(msgs, facts, self.stats), self.stats), facts)
            self._account(file_span, stopped)
        finally:
            self._done = True
            self._reader = None
            reader.close()
            log.info("%s: %s; %d bad", self.path.name,
                     ", ".join(f"{n} {t}" for t, n in sorted(self.counts.items())) or "no records",
                     self.stats.bad)

    def _account(self, file_span: tuple[int, int] | None, stopped: list[str]) -> None:
        """Compare the time span yielded with the one the file covers; set ``stats.stopped`` when reading
        ended early (the reader failed) or much of the log's time could not be read."""
        first, last = self._t_first_us, self._t_last_us
        self.span_s = (last - first) / 1e6 if first is not None else 0.0
        if file_span is not None:
            self.file_span_s = (file_span[1] - file_span[0]) / 1e6
        why = None
        if stopped:
            why = stopped[0]
        lost_s = (self.file_span_s or 0.0) - self.span_s
        if self.file_span_s and lost_s > max(LOST_MIN_S, LOST_FRACTION * self.file_span_s):
            read = f"read {self.span_s:.0f} s of the {self.file_span_s:.0f} s the log covers"
            why = f"{why}: {read}" if why else f"{read} (corrupt data)"
        if why:
            self.stats.stopped = why
            log.warning("%s: %s", self.path.name, why)

    def _output(self, items, facts: LogFacts) -> Iterator[tuple[Record, object]]:
        """Sorted items → records, with the Heartbeats: first, at arming changes, once a second."""
        armed = False
        infer = facts.first_arming is not True  # the log started armed, or has no arming event
        last_hb_us: int | None = None
        n_motors = len(facts.motor_channels)

        def heartbeat(source: str):
            hb = Heartbeat(facts.mav_type, MAV_AUTOPILOT_ARDUPILOTMEGA, armed,
                           MAV_STATE_ACTIVE if armed else MAV_STATE_STANDBY)
            self.counts["Heartbeat"] += 1
            return hb, Synthesised("HEARTBEAT", {
                "type": hb.mav_type, "autopilot": hb.autopilot,
                "base_mode": MAV_MODE_FLAG_SAFETY_ARMED if armed else 0, "system_status": hb.system_status,
                "synthesised_from": source})

        for t_us, _prio, _seq, rec, raw in items:
            if last_hb_us is None:
                last_hb_us = t_us
                yield heartbeat("start")
            if isinstance(rec, _Arming):
                if rec.armed != armed:
                    armed = rec.armed
                    last_hb_us = t_us
                    yield heartbeat(rec.source)
                continue
            if infer and not armed and isinstance(rec, ServoOutput) and n_motors and all(
                    rec.pwm_us[c] >= facts.spin_arm_pwm_us - 1 for c in facts.motor_channels):
                armed, infer = True, False
                last_hb_us = t_us
                log.info("%s: motors above the spin-arm PWM (%.0f µs) at %.3f s: armed from here",
                         self.path.name, facts.spin_arm_pwm_us, t_us / 1e6)
                yield heartbeat("RCOU")
            elif t_us - last_hb_us >= HEARTBEAT_PERIOD_US:
                last_hb_us = t_us
                yield heartbeat("clock")
            self.stats.messages += 1
            self.counts[type(rec).__name__] += 1
            if isinstance(rec, (Attitude, ServoOutput, LocalPosition)):
                if self._t_first_us is None:
                    self._t_first_us = t_us
                self._t_last_us = t_us
            yield rec, raw


# -- opening and the first pass --------------------------------------------------------------------


class _TolerantReader(DFReader.DFReader_binary):
    """DFReader_binary whose indexing may fail on a corrupt FMT (``Exception: Unsupported format char``
    raised from its constructor, which would refuse the whole file): the index is then left empty, and
    :func:`_repair_index` builds it."""

    def init_arrays_fast(self, progress_callback=None):
        try:
            super().init_arrays_fast(progress_callback)
        except Exception as exc:  # noqa: BLE001 - whatever pymavlink raises on a corrupt definition
            self._empty_index(exc)

    def init_arrays(self, progress_callback=None):
        try:
            super().init_arrays(progress_callback)
        except Exception as exc:  # noqa: BLE001
            self._empty_index(exc)

    def _empty_index(self, exc: Exception) -> None:
        log.debug("pymavlink's index failed (%s: %s): rebuilt by mavhealth", type(exc).__name__, exc)
        self.formats = {0x80: self.formats[0x80]}
        self.offsets = [[] for _ in range(256)]
        self.counts = [0] * 256
        self._count = 0
        self.name_to_id, self.id_to_name = {"FMT": 0x80}, {0x80: "FMT"}
        self.offset = 0


def _open(path: Path):
    """DFReader_binary on ``path``, its indexer's per-byte complaints about corrupt data kept off stderr."""
    try:
        with _quiet_stderr():
            return _TolerantReader(str(path), zero_time_base=True)
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except Exception as exc:  # pymavlink raises whatever its parsing hits on a broken file
        raise InputError(f"{path}: cannot read as a DataFlash log: {type(exc).__name__}: {exc}") from None


@contextlib.contextmanager
def _quiet_stderr():
    """Send file descriptor 2 (where pymavlink's C indexer ``fprintf``s one line per corrupt byte) and
    Python's ``sys.stderr`` to a temporary file for the duration; its first lines go to the debug log."""
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError, AttributeError):  # no fd 2 (a daemon), or a stderr without flush
        yield
        return
    with tempfile.TemporaryFile() as sink:
        os.dup2(sink.fileno(), 2)
        py = io.StringIO()
        try:
            with contextlib.redirect_stderr(py), contextlib.redirect_stdout(py):
                yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            sink.seek(0)
            lines = sink.read(4096).decode("ascii", "replace").splitlines() + py.getvalue().splitlines()
            for line in lines[:3]:
                log.debug("pymavlink: %s", line)


def _index_gaps(reader) -> tuple[int, int, int]:
    """(bytes, regions) between the messages of DFReader's offset index, and the end of its last message."""
    lengths = {t: reader.formats[t].len for t in range(256) if reader.counts[t] and t in reader.formats}
    regions = skipped = end = 0
    for ofs, t in heapq.merge(*(_tagged(reader.offsets[t], t) for t in lengths)):
        if ofs > end:
            regions += 1
            skipped += ofs - end
        end = max(end, ofs + lengths[t])
    return skipped, regions, end


def _tagged(offsets: list[int], mtype: int):
    for ofs in offsets:
        yield ofs, mtype


def _repair_index(reader, path: Path) -> int:
    """Check DFReader's offset index and rebuild it where it is wrong; returns the corrupt regions.

    DFReader's indexers (the C one and the Python one alike) *stop* at the first ``A3 95`` followed by a
    type byte no FMT defined — one flipped byte can end the index there, and everything after it is
    silently not read — and a corrupt FMT message for a type already defined replaces its format, so
    that every later message of that type is parsed with the wrong layout. Where the index skipped
    bytes, ends before the file or has more FMT messages than types, it is rebuilt here
    (:func:`_index`): unknown types are skipped like any corrupt byte and the first definition of a
    type is kept."""
    skipped, regions, end = _index_gaps(reader)
    n_types = len({f.type for f in reader.formats.values()})
    cut = reader.data_len - end >= TAIL_BYTES
    if not skipped and not cut and reader.counts[0x80] <= n_types:
        return 0
    skipped, regions, bad_fmt = _index(reader)
    if skipped or bad_fmt:
        log.warning("%s: skipped %d bytes of corrupt data in %d places%s", path.name, skipped, regions,
                    f", and {bad_fmt} corrupt FMT messages" if bad_fmt else "")
    return regions + bad_fmt


def _index(reader) -> tuple[int, int, int]:
    """Rebuild DFReader's offset index (``offsets``, ``counts``, ``formats``, ``name_to_id``) by a scan
    of the whole file that skips what is not a message; returns (bytes skipped, regions, bad FMTs)."""
    data, n = reader.data_map, reader.data_len
    fmt_fmt = reader.formats[0x80]
    old = {t: f for t, f in reader.formats.items()}
    formats = {0x80: fmt_fmt}
    offsets: list[list[int]] = [[] for _ in range(256)]
    skipped = regions = bad_fmt = 0
    ofs = 0
    while ofs + 3 <= n:
        t = data[ofs + 2]
        if data[ofs] == 0xA3 and data[ofs + 1] == 0x95 and t in formats:
            length = formats[t].len
            if ofs + length > n:
                break  # a partial last message
            ok = True
            if t == 0x80:
                f = _fmt_of(data[ofs + 3:ofs + length], fmt_fmt)
                if f is None:
                    ok = False
                elif f.type in formats:
                    if not _same_format(formats[f.type], f):
                        bad_fmt += 1  # a second, different definition: corrupt; the first is kept
                else:
                    prev = old.get(f.type)
                    formats[f.type] = prev if prev is not None and _same_format(prev, f) else f
            if ok:
                offsets[t].append(ofs)
                ofs += length
                continue
        nxt = data.find(b"\xa3\x95", ofs + 1)
        nxt = n if nxt < 0 else nxt
        if nxt < n or n - ofs >= TAIL_BYTES:
            regions += 1
            skipped += nxt - ofs
        ofs = nxt
    reader.formats = formats
    reader.offsets = offsets
    reader.counts = [len(o) for o in offsets]
    reader._count = sum(reader.counts)
    reader.name_to_id = {f.name: t for t, f in formats.items()}
    reader.id_to_name = {t: f.name for t, f in formats.items()}
    reader.unpackers = {}  # built from the formats DFReader had
    return skipped, regions, bad_fmt


def _fmt_of(body, fmt_fmt):
    """The DFFormat a FMT message body defines, or None if it is not a plausible definition."""
    try:
        ftype, flen, name, fmt, cols = struct.unpack(fmt_fmt.msg_struct, body)
        name, fmt, cols = (DFReader.null_term(v) for v in (name, fmt, cols))
        if not (name.isascii() and name.isalnum() and fmt and cols.isascii()
                and all(c in DFReader.FORMAT_TO_STRUCT for c in fmt)
                and len(cols.split(",")) == len(fmt)
                and 3 + struct.calcsize("<" + "".join(DFReader.FORMAT_TO_STRUCT[c][0] for c in fmt)) == flen):
            return None
        with _quiet_stderr():
            return DFReader.DFFormat(ftype, name, flen, fmt, cols)
    except Exception:  # noqa: BLE001 - whatever pymavlink raises on a garbage definition
        return None


def _same_format(a, b) -> bool:
    return (a.name, a.len, a.format, list(a.columns)) == (b.name, b.len, b.format, list(b.columns))


def _file_span_us(reader, facts: LogFacts) -> tuple[int, int] | None:
    """(first, last) vehicle time of the file: the median, over the timed types read, of the time of
    their first and of their last message (one corrupt time does not move it)."""
    firsts, lasts = [], []
    for name, (fname, scale) in facts.time_fields.items():
        t = reader.name_to_id.get(name)
        if t is None or not reader.counts[t]:
            continue
        for ofs, out in ((reader.offsets[t][0], firsts), (reader.offsets[t][-1], lasts)):
            try:
                reader.offset = ofs
                m = reader._parse_next()
                v = getattr(m, fname, None) if m is not None else None
            except Exception:  # noqa: BLE001 - a corrupt message: left out of the median
                v = None
            if isinstance(v, int) and v >= 0:
                out.append(v * scale)
    if not firsts or not lasts:
        return None
    first, last = sorted(firsts)[len(firsts) // 2], sorted(lasts)[len(lasts) // 2]
    return (first, last) if last >= first else None


def _present(reader) -> set[str]:
    return {name for name, t in reader.name_to_id.items() if reader.counts[t] > 0}


def _first_pass(reader, path: Path) -> LogFacts:
    """Frame, motor channels, spin-arm PWM and the first arming event, from PARM, MSG, ARM and EV."""
    present = _present(reader)
    params: dict[str, float] = {}  # first value of each
    frame_msg: str | None = None
    first_arming: bool | None = None
    high_motor_outputs: set[int] = set()  # 0-based outputs above 14 given a motor's function at any time
    for m in _matching(reader, ["PARM", "MSG", "ARM", "EV"], []):
        t = m.get_type()
        if t == "PARM":
            v = getattr(m, "Value", None)
            if not isinstance(getattr(m, "Name", None), str):
                continue
            if isinstance(v, float) and math.isfinite(v):
                params.setdefault(m.Name, v)
                out = _servo_function_output(m.Name)
                if out is not None and out >= RCOU_OUTPUTS and 33 <= v <= 40:
                    high_motor_outputs.add(out)
        elif t == "MSG":
            text = getattr(m, "Message", None)
            if frame_msg is None and isinstance(text, str) and text.startswith("Frame: "):
                frame_msg = text[len("Frame: "):].split("/")[0].strip().upper()
        elif first_arming is None:
            first_arming = _arming_of(m)
    channels = sorted((int(v) - 33, out) for name, v in params.items()
                      if (out := _servo_function_output(name)) is not None and 33 <= v <= 40)
    frame_class, frame_from = _frame_class(params, channels, frame_msg)
    if frame_class is None and "RCOU" in present:
        frame_class, frame_from = _frame_from_idle_outputs(reader, _spin_arm_pwm(params))
    if frame_class in FRAME_MAV_TYPE:
        mav_type = FRAME_MAV_TYPE[frame_class]
        if frame_class == 5:
            log.warning("FRAME_CLASS 5 (Y6) reported as a HEXAROTOR: its coaxial motor pairs are not the "
                        "flat hexa the model assumes")
    else:
        mav_type = MAV_TYPE_GENERIC
        what = (f"FRAME_CLASS {frame_class} ({FRAME_CLASS_NAMES.get(frame_class, 'unknown')})"
                if frame_class is not None else "an unknown frame")
        log.warning("the log is of %s: reported as MAV_TYPE_GENERIC, which mavhealth does not model", what)
    n_motors = {2: 4, 13: 6, 14: 8}.get(mav_type, 4)
    if not channels:
        motor_channels = tuple(range(n_motors))
    elif all(c < RCOU_OUTPUTS for _, c in channels):
        motor_channels = tuple(c for _, c in channels)
    else:  # the lowest output of each motor (ArduPilot drives every output of a motor alike)
        lowest: dict[int, int] = {}
        for motor, c in channels:
            lowest.setdefault(motor, c)
        motor_channels = tuple(lowest[motor] for motor in sorted(lowest))
    rate_type = "RATE" if "RATE" in present else ("IMU" if "IMU" in present else None)
    position_type = "XKF1" if "XKF1" in present else ("NKF1" if "NKF1" in present else None)
    if position_type is None and "EKF1" in present:  # ArduCopter 3.1–3.3: EKF1 is the only EKF
        if params.get("AHRS_EKF_USE", 1.0) != 0:
            position_type = "EKF1"
        else:
            log.info("%s: AHRS_EKF_USE is 0: the EKF of EKF1 did not fly the vehicle (its estimate may "
                     "have diverged unnoticed); no local position: attitude-only steps", path.name)
    battery_type = "BAT" if "BAT" in present else ("CURR" if "CURR" in present else None)
    servo_fields: tuple[str, ...] = ()
    if "RCOU" in present:
        cols = _columns(reader, "RCOU")
        for prefix in ("C", "Ch", "Chan"):  # 3.4+: C1..C14; 3.2/3.3: Ch1..Ch12; 3.0/3.1: Chan1..Chan8
            servo_fields = tuple(f"{prefix}{i}" for i in range(1, N_SERVO + 1) if f"{prefix}{i}" in cols)
            if servo_fields:
                break
    output_fields, needed_groups = _output_groups(reader, path, present, channels, motor_channels,
                                                  high_motor_outputs, servo_fields)
    types = {"PARM", "ARM", "EV", "ATT", "RCOU"} | {t for t in (rate_type, position_type, battery_type) if t}
    types |= set(output_fields) - {"RCOU"}
    types &= present
    if not types & {"ATT", "RCOU", "PARM"}:
        raise InputError(f"{path}: a DataFlash log without ATT, RCOU or PARM messages")
    time_fields = {}
    for t in types:
        cols = _columns(reader, t)
        if "TimeUS" in cols:
            time_fields[t] = ("TimeUS", 1)
        elif "TimeMS" in cols:
            time_fields[t] = ("TimeMS", 1000)
    untimed = sorted(t for t in types & {"ATT", "RCOU"} if t not in time_fields)
    if untimed:
        raise InputError(f"{path}: {', '.join(untimed)} without a TimeUS or TimeMS field (a DataFlash log "
                         "older than ArduCopter 3.1, or a corrupt FMT): no vehicle time to read it by")
    if "RCOU" in types and not servo_fields:
        raise InputError(f"{path}: RCOU without C1.., Ch1.. or Chan1.. fields: no motor outputs to read")
    if "ATT" in types and not {"Roll", "Pitch", "Yaw"} <= set(_columns(reader, "ATT")):
        raise InputError(f"{path}: ATT without Roll, Pitch and Yaw fields: no attitude to read")
    return LogFacts(frame_class, frame_from, mav_type, motor_channels, _spin_arm_pwm(params), first_arming,
                    rate_type, position_type, battery_type, servo_fields, frozenset(types), time_fields,
                    _scale_of(reader, "ATT", "Roll", "hHiI"), _scale_of(reader, battery_type, "Volt", "hH"),
                    output_fields, needed_groups)


def _servo_function_output(name: str) -> int | None:
    """The 0-based output of a SERVOn_FUNCTION parameter name (n 1..32), else None."""
    if name.startswith("SERVO") and name.endswith("_FUNCTION") and name[5:-9].isdigit():
        n = int(name[5:-9])
        if 1 <= n <= N_OUTPUTS:
            return n - 1
    return None


def _group_of(out: int) -> tuple[str, int, int] | None:
    """The message (name, first, last output) that logs 0-based output ``out`` above 14."""
    return next((g for g in OUTPUT_GROUPS if g[1] <= out + 1 <= g[2]), None)


def _output_groups(reader, path: Path, present: set[str], channels: list, motor_channels: tuple[int, ...],
                   high_motor_outputs: set[int], servo_fields: tuple[str, ...]) -> tuple[dict, frozenset]:
    """Whether RCO2/RCO3 are read with RCOU: ``({type: ((field, 0-based output), ...)}, the groups a
    motor is read from)``, or ``({}, ∅)`` (RCOU alone) when no motor is on an output above 14.

    A motor whose lowest output is above 14 needs the message that logs it: without it (or without its
    field) the log is refused with an :class:`InputError` naming the parameter. An output above 14 that
    becomes a motor's only later in the log, or is a motor's second output, is read too where the log
    has its message; a later one the log lacks is warned about (that motor then reads 0)."""
    start_high = {c for c in motor_channels if c >= RCOU_OUTPUTS}
    if not start_high and not high_motor_outputs:
        missing = sorted(c for c in motor_channels if c >= len(servo_fields))
        if missing and "RCOU" in present:
            log.warning("%s: %s not in the log's RCOU (%s): read as 0", path.name,
                        ", ".join(f"output {c + 1}" for c in missing),
                        f"{servo_fields[0]}..{servo_fields[-1]}" if servo_fields else "no output fields")
        return {}, frozenset()
    function_of = {c: motor + 33 for motor, c in channels}
    why, needed, fields = [], set(), {}
    for name, first, last in OUTPUT_GROUPS:
        cols = set(_columns(reader, name)) if name in present else set()
        if "TimeUS" in cols:
            fields[name] = tuple((f"C{n}", n - 1) for n in range(first, last + 1) if f"C{n}" in cols)
    for c in sorted(start_high):
        name, first, last = _group_of(c)
        motor = f"motor {function_of[c] - 32} on output {c + 1} (SERVO{c + 1}_FUNCTION = {function_of[c]})"
        if name not in present:
            why.append(f"{motor} but the log has no {name} (outputs {first}-{last})")
        elif name not in fields:
            why.append(f"{motor} but the log's {name} has no TimeUS field")
        elif (f"C{c + 1}", c) not in fields[name]:
            why.append(f"{motor} but the log's {name} has no C{c + 1} field")
        else:
            needed.add(name)
    if why:
        raise InputError(f"{path}: {'; '.join(why)}: no PWM to read for the motor")
    for c in sorted(high_motor_outputs - start_high):
        name = _group_of(c)[0]
        if c in function_of:
            continue  # a second output of a motor read from a lower one
        if name not in fields or (f"C{c + 1}", c) not in fields[name]:
            log.warning("%s: output %d is given a motor's SERVO%d_FUNCTION during the log, but the log "
                        "has no %s with C%d: that motor's output is read as 0 from then on", path.name,
                        c + 1, c + 1, name, c + 1)
    if not {_group_of(c)[0] for c in start_high | high_motor_outputs} & fields.keys():
        return {}, frozenset()  # no motor output in the RCO2/RCO3 this log has
    rcou = tuple((f, int(f[len(f.rstrip("0123456789")):]) - 1) for f in servo_fields)  # C7 → output 6
    log.info("%s: a motor on an output above 14: RCOU and %s combined into 32-channel outputs (%s needed)",
             path.name, " and ".join(fields), " and ".join(sorted(needed)) or "none")
    return {"RCOU": rcou, **fields}, frozenset(needed)


def _columns(reader, name: str) -> list[str]:
    t = reader.name_to_id.get(name)
    return list(reader.formats[t].columns) if t in reader.formats else []


def _scale_of(reader, name: str | None, column: str, centi_chars: str) -> float:
    """0.01 where ``column`` of ``name`` is a raw integer in hundredths (no multiplier in the format):
    ATT angles in centidegrees, the int16 centivolts of 3.x CURR; else 1."""
    t = reader.name_to_id.get(name) if name else None
    f = reader.formats.get(t) if t is not None else None
    if f is None or column not in f.colhash:
        return 1.0
    i = f.colhash[column]
    return 0.01 if f.format[i] in centi_chars and f.msg_mults[i] is None else 1.0


def _frame_class(params: dict, channels: list, frame_msg: str | None) -> tuple[int | None, str]:
    fc = params.get("FRAME_CLASS")
    if fc is not None and fc > 0:
        return int(fc), "FRAME_CLASS"
    n = len({m for m, _ in channels})
    if n in MOTORS_TO_CLASS:
        log.info("no FRAME_CLASS in the log: %d motor outputs (SERVOn_FUNCTION 33..40) → %s", n,
                 FRAME_CLASS_NAMES[MOTORS_TO_CLASS[n]])
        return MOTORS_TO_CLASS[n], f"{n} SERVOn_FUNCTION motor outputs"
    if frame_msg in FRAME_MSG_CLASS:
        log.info("no FRAME_CLASS and no motor SERVOn_FUNCTION in the log: the text message 'Frame: %s' "
                 "gives the frame", frame_msg)
        return FRAME_MSG_CLASS[frame_msg], f"the text message 'Frame: {frame_msg}'"
    return None, "nothing in the log"


def _frame_from_idle_outputs(reader, spin_pwm: float) -> tuple[int | None, str]:
    """ArduCopter 3.x logs without FRAME_CLASS, motor SERVOn_FUNCTION or "Frame:" message (the frame was
    chosen at build time): armed at idle every motor outputs exactly the spin-armed PWM, so the number
    of leading RCOU channels at that value (±1 µs) in the first RCOU where 4, 6 or 8 are gives the frame."""
    cols = _columns(reader, "RCOU")
    fields = next((f for f in (tuple(f"{p}{i}" for i in range(1, N_SERVO + 1) if f"{p}{i}" in cols)
                               for p in ("C", "Ch", "Chan")) if f), ())
    reader.rewind()
    try:
        for k, m in enumerate(_matching(reader, ["RCOU"], [])):
            if k >= 20_000:
                break
            n = 0
            for f in fields:
                v = getattr(m, f, None)
                if not isinstance(v, int) or abs(v - spin_pwm) > 1:
                    break
                n += 1
            if n in MOTORS_TO_CLASS:
                log.info("no FRAME_CLASS, motor SERVOn_FUNCTION or frame message in the log: %d outputs at "
                         "the spin-armed PWM (%.0f µs) → %s", n, spin_pwm,
                         FRAME_CLASS_NAMES[MOTORS_TO_CLASS[n]])
                return MOTORS_TO_CLASS[n], f"{n} RCOU outputs at the spin-armed PWM"
    finally:
        reader.rewind()
    return None, "nothing in the log"


def _spin_arm_pwm(params: dict) -> float:
    """The PWM ArduCopter outputs armed at idle: MOT_PWM_MIN/MAX, or RC3_MIN/MAX when those are 0;
    plus MOT_SPIN_ARM of the range (3.4+), or the MOT_SPIN_ARMED µs of 3.x above the minimum."""
    lo, hi = params.get("MOT_PWM_MIN", 0.0), params.get("MOT_PWM_MAX", 0.0)
    if not 0 < lo < hi:
        lo, hi = params.get("RC3_MIN", 1000.0), params.get("RC3_MAX", 2000.0)
        if not 0 < lo < hi:
            lo, hi = 1000.0, 2000.0
    if "MOT_SPIN_ARM" not in params and "MOT_SPIN_ARMED" in params:
        return lo + min(max(params["MOT_SPIN_ARMED"], 0.0), hi - lo)
    spin = params.get("MOT_SPIN_ARM", 0.1)
    return lo + min(max(spin, 0.0), 1.0) * (hi - lo)


def _arming_of(m) -> bool | None:
    """True/False for an ARM or EV message that arms/disarms, None for other events."""
    if m.get_type() == "ARM":
        state = getattr(m, "ArmState", None)
        return None if state is None else bool(state)
    ev = getattr(m, "Id", None)
    return True if ev == EV_ARMED else (False if ev == EV_DISARMED else None)


def _arming_story(f: LogFacts) -> str:
    if f.first_arming is True:
        return "armed from the arming events"
    first = "no arming event" if f.first_arming is None else "first arming event a disarm"
    return f"{first}: armed once the motors are at the spin-arm PWM ({f.spin_arm_pwm_us:.0f} µs)"


def _matching(reader, types: list[str], stopped: list[str]):
    """The messages of ``types`` in file order. Should pymavlink raise on damaged data, what was read
    is kept, a one-line reason is appended to ``stopped`` and the messages end there."""
    while True:
        try:
            m = reader.recv_match(type=types, strict=True)
        except Exception as exc:  # noqa: BLE001 - pymavlink raises whatever its parsing hits
            stopped.append(f"reading stopped at byte {reader.offset} of {reader.data_len}: pymavlink "
                           f"{type(exc).__name__}: {exc}")
            return
        if m is None:
            return
        yield m


# -- the second pass ---------------------------------------------------------------------------------


def _finite(*values) -> bool:
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in values)


def _wrap_pi(a: float) -> float:
    """An angle in (−π, π]."""
    return math.pi - (math.pi - a) % (2 * math.pi)


def _timed(msgs, facts: LogFacts, stats: InputStats):
    """``(t_us, message)`` in file order, the message's time checked against its neighbours.

    DataFlash is written in time order, so a time more than :data:`JUMP_US` ahead of the messages
    before it is either a real gap (logging paused) or a corrupt time field: it is held until
    :data:`CONFIRM` timed messages after it agree (real: all are passed on) or one falls back near the
    old time (corrupt: the held messages with a time are dropped and counted bad); at the end of the
    log they are passed on. Messages more than
    ``REORDER_US`` behind are dropped and counted bad too (the reorder stage would drop them anyway).
    A message of a type without a time field (PARM, EV of 3.x logs) gets the time of the last one."""
    time_fields = facts.time_fields
    ref: int | None = None  # the latest accepted time
    held: list[tuple[int | None, object]] = []  # after a jump ahead, waiting for confirmation
    n_held = 0  # timed messages in ``held``
    dropped = 0

    def time_of(m) -> int | None | bool:
        tf = time_fields.get(m.get_type())
        if tf is None:
            return None
        v = getattr(m, tf[0], None)
        return v * tf[1] if isinstance(v, int) and v >= 0 else False

    for m in msgs:
        try:
            t = time_of(m)
        except Exception:  # noqa: BLE001 - a field pymavlink cannot decode
            t = False
        if t is False:
            stats.bad += 1
            continue
        if held:
            if t is None:
                held.append((None, m))
                continue
            if abs(t - held[0][0]) <= JUMP_US:
                held.append((t, m))
                n_held += 1
                if n_held >= CONFIRM:  # a real gap
                    for th, mh in held:
                        ref = th if th is not None and th > ref else ref
                        yield (ref if th is None else th), mh
                    held, n_held = [], 0
                continue
            dropped += n_held  # the times after the jump were corrupt
            stats.bad += n_held
            for th, mh in held:
                if th is None:
                    yield ref, mh
            held, n_held = [], 0
        if t is None:
            yield (ref or 0), m
            continue
        if ref is None:
            ref = t
        elif t > ref + JUMP_US:
            held, n_held = [(t, m)], 1
            continue
        elif t < ref - REORDER_US:
            dropped += 1
            stats.bad += 1
            continue
        ref = max(ref, t)
        yield t, m
    for th, mh in held:  # after a jump at the very end of the log: nothing to tell, passed on
        ref = th if th is not None and th > ref else ref
        yield (ref if th is None else th), mh
    if dropped:
        log.warning("dropped %d messages whose time jumps implausibly (corrupt time fields)", dropped)


def _read(msgs, facts: LogFacts, stats: InputStats):
    """Items ``(t_us, prio, record, raw)`` in file order from ``(t_us, message)``; an ATT waits for its
    rate sample (≤ PAIR_US). A message with a NaN/infinite or implausible value, or a field pymavlink
    cannot decode, is skipped and counted bad.

    With ``facts.output_fields`` (a motor on an output above 14) an RCOU waits for the RCO2/RCO3 of its
    output cycle (written right after it, ≤ GROUP_US): one 32-channel ServoOutput at the RCOU's time,
    yielded once every group read has come, or when the cycle ends (the next RCOU, a message later than
    GROUP_US) with the groups the motors need; without them it is dropped and counted bad."""
    rate_type, pos_type, bat_type = facts.rate_type, facts.position_type, facts.battery_type
    servo_fields = facts.servo_fields
    motors = [c for c in facts.motor_channels if c < len(servo_fields)]
    pad = (0,) * (N_SERVO - len(servo_fields))
    wide = facts.output_fields  # {} unless a motor is on an output above 14
    groups = frozenset(wide) - {"RCOU"}
    needed = facts.needed_groups
    frame = None  # a wide RCOU waiting for its groups: (t_us, pwm list, groups seen, raw fields)
    incomplete: Counter = Counter()  # wide RCOU dropped: the needed group(s) that did not come
    orphans = 0  # RCO2/RCO3 without an RCOU just before them
    angle, volt_scale = facts.angle_scale, facts.volt_scale
    rate: tuple[int, tuple[float, float, float]] | None = None  # the latest (t_us, p, q, r)
    pending = None  # an ATT (t_us, roll, pitch, yaw, msg) waiting for the rate sample logged with it
    bad_names: Counter = Counter()

    def bad(what: str) -> None:
        stats.bad += 1
        bad_names[what] += 1
        if stats.bad <= 5:
            log.warning("skipped %s with a NaN, infinite or implausible field", what)

    def attitude(att, pqr):
        t_us, roll, pitch, yaw, msg = att
        return (t_us, PRIO_ATTITUDE, Attitude(t_us // 1000, roll, pitch, yaw, *pqr), msg)

    def combined(f):
        """The item of a wide RCOU with its groups, or None (counted bad)."""
        t0, pwm, seen, fields = f
        if not needed <= seen:
            stats.bad += 1
            incomplete["+".join(sorted(needed - seen))] += 1
            return None
        if not all(0 <= pwm[c] <= MAX_PWM_US for c in facts.motor_channels):
            bad("RCOU")
            return None
        fields["synthesised_from"] = "+".join(["RCOU", *sorted(seen)])
        return (t0, PRIO_SERVO, ServoOutput(t0, tuple(v if 0 <= v <= MAX_PWM_US else 0 for v in pwm)),
                Synthesised("RCOU", fields))

    for t_us, m in msgs:
        t = m.get_type()
        if frame is not None and (t == "RCOU" or t_us - frame[0] > GROUP_US or t in frame[2]):
            item, frame = combined(frame), None
            if item is not None:
                yield item
        if pending is not None and (t_us - pending[0] > PAIR_US or t == "ATT"):
            if rate is not None:
                yield attitude(pending, rate[1])
            pending = None
        try:
            if t == "ATT":
                roll, pitch, yaw = m.Roll, m.Pitch, m.Yaw
                if not _finite(roll, pitch, yaw) or abs(roll * angle) > 180.5 or abs(pitch * angle) > 90.5 \
                        or abs(yaw * angle) > 360.5:
                    bad("ATT")
                    continue
                pending = (t_us, math.radians(roll * angle), math.radians(pitch * angle),
                           _wrap_pi(math.radians(yaw * angle)), m)
            elif t == rate_type:
                if t == "RATE":
                    pqr = (m.R, m.P, m.Y)
                    if not _finite(*pqr):
                        bad(t)
                        continue
                    pqr = tuple(math.radians(v) for v in pqr)
                else:
                    if getattr(m, "I", 0) != 0:
                        continue
                    pqr = (m.GyrX, m.GyrY, m.GyrZ)
                    if not _finite(*pqr):
                        bad(t)
                        continue
                if max(map(abs, pqr)) > MAX_RATE_RAD_S:
                    bad(t)
                    continue
                if pending is not None:
                    before = abs(pending[0] - rate[0]) if rate is not None else math.inf
                    yield attitude(pending, pqr if abs(t_us - pending[0]) <= before else rate[1])
                    pending = None
                rate = (t_us, pqr)
            elif t == "RCOU" and wide:
                pwm = [0] * N_OUTPUTS
                for f, i in wide["RCOU"]:
                    pwm[i] = int(getattr(m, f))
                fields = m.to_dict()
                fields.pop("mavpackettype", None)
                frame = (t_us, pwm, set(), fields)
            elif t in groups:
                if frame is None or t_us < frame[0]:
                    orphans += 1
                    continue
                values = [(f, i, int(getattr(m, f))) for f, i in wide[t]]
                for f, i, v in values:
                    frame[1][i] = v
                    frame[3][f] = v
                frame[2].add(t)
                if frame[2] == groups:
                    item, frame = combined(frame), None
                    if item is not None:
                        yield item
            elif t == "RCOU":
                pwm = [int(getattr(m, c)) for c in servo_fields]
                if not all(0 <= pwm[c] <= MAX_PWM_US for c in motors):
                    bad(t)
                    continue
                pwm = tuple(v if 0 <= v <= MAX_PWM_US else 0 for v in pwm) + pad
                yield (t_us, PRIO_SERVO, ServoOutput(t_us, pwm), m)
            elif t == pos_type:
                if getattr(m, "C", 0) != 0:
                    continue
                ned = (m.PN, m.PE, m.PD, m.VN, m.VE, m.VD)
                if not _finite(*ned):
                    bad(t)
                    continue
                yield (t_us, PRIO_POSITION, LocalPosition(t_us // 1000, *map(float, ned)), m)
            elif t == "PARM":
                name, value = m.Name, m.Value
                if not _finite(value) or not isinstance(name, str):
                    bad(f"PARM {name}")
                    continue
                yield (t_us, PRIO_STATE, ParamValue(name, float(value)), m)
            elif t == bat_type:
                if getattr(m, "Instance", getattr(m, "I", 0)) != 0:
                    continue
                volt = m.Volt
                if not _finite(volt):
                    bad(t)
                    continue
                volt = float(volt) * volt_scale
                yield (t_us, PRIO_STATE, Battery(volt if volt > 0 else None), m)
            elif t in ("ARM", "EV"):
                armed = _arming_of(m)
                if armed is not None:
                    yield (t_us, PRIO_STATE, _Arming(armed, t), m)
        except (AttributeError, TypeError, ValueError, OverflowError, UnicodeError, struct.error):
            bad(t)  # a field a corrupt format or body left undecodable
    if frame is not None:
        item = combined(frame)
        if item is not None:
            yield item
    if pending is not None and rate is not None:
        yield attitude(pending, rate[1])
    if bad_names:
        log.warning("skipped for NaN/infinite/implausible fields: %s", dict(bad_names))
    if incomplete:
        log.warning("dropped %d RCOU not followed within %.0f ms by the message of a motor's output (%s)",
                    sum(incomplete.values()), GROUP_US / 1000,
                    ", ".join(f"{n} without {g}" for g, n in sorted(incomplete.items())))
    if orphans:
        log.debug("ignored %d RCO2/RCO3 without an RCOU just before them", orphans)


def _ordered(items, stats: InputStats):
    """Items sorted by (t_us, prio, arrival) through a buffer of REORDER_US; later stragglers are dropped."""
    heap: list = []
    seq = 0
    released = -1
    late = 0
    for t_us, prio, rec, raw in items:
        if t_us < released:
            late += 1
            stats.bad += 1
            continue
        heapq.heappush(heap, (t_us, prio, seq, rec, raw))
        seq += 1
        while heap and heap[0][0] < t_us - REORDER_US:
            item = heapq.heappop(heap)
            released = item[0]
            yield item
    while heap:
        yield heapq.heappop(heap)
    if late:
        log.warning("dropped %d records more than %.1f s out of time order", late, REORDER_US / 1e6)
