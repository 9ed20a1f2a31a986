"""ArduPilot DataFlash (``.bin``) logs → the project's records, read with pymavlink's ``DFReader``.

A DataFlash log is what the autopilot writes to its SD card: no MAVLink, no HEARTBEAT, its own message
types with ``TimeUS`` (µs since boot). :class:`DataflashSource` turns them into the records of
:mod:`mavhealth.ingest.records`, in vehicle-time order, as ``(record, raw)`` pairs like
:class:`~mavhealth.ingest.sources.TlogSource` (``raw`` has ``get_type()`` and ``to_dict()``):

* ``Attitude`` per ATT (Roll, Pitch, Yaw in degrees → rad, Yaw 0..360 wrapped to (−π, π]), with the
  body rates of the RATE message (R, P, Y: the measured rates in deg/s; RDes… are the desired ones) or,
  in a log without RATE, of IMU instance 0 (GyrX/Y/Z, rad/s). ArduCopter writes RATE right after ATT in
  the same loop (11–160 µs later in the logs we have), so the rate sample used is the one *nearest* in
  time among the latest before the ATT and the first after it (within 20 ms); "the latest" alone would
  be one logging period (100 ms at the 10 Hz these logs have) stale. No rate sample yet: no Attitude.
* ``LocalPosition`` per XKF1 of core 0 (EKF3), or NKF1 (EKF2) in a log without XKF1.
* ``ServoOutput`` per RCOU (C1..C14 or whatever the log has, as 16 channels, missing ones 0).
* ``ParamValue`` per PARM, all of them in log order (mid-flight changes included).
* ``Battery`` per BAT instance 0 (Volt), or CURR in older logs; 0 V means "not reported" (None).
* ``Heartbeat``: synthesised, sysid 1 compid 1, autopilot 3 (ARDUPILOTMEGA); one before every other
  record, one at every arming change, one per second of log time. MAV_TYPE from FRAME_CLASS (1 QUAD →
  QUADROTOR, 2 HEXA → HEXAROTOR, 3 OCTA and 4 OCTAQUAD → OCTOROTOR, 5 Y6 → HEXAROTOR as ArduCopter itself
  reports it, though its coaxial pairs are not the flat hexa the model assumes; any other class →
  GENERIC, so the monitor refuses the vehicle with its clear message). FRAME_CLASS missing or 0: the
  number of motor outputs (SERVOn_FUNCTION 33..40, 4/6/8), else the "Frame: QUAD…" text message that
  ArduCopter 3.x logs (it had no FRAME_CLASS parameter).
* Armed: from the arming events, ARM.ArmState (newer logs) and EV Id 10 ARMED / 11 DISARMED (both kinds
  are in newer logs, at the same time; either changes the state). A log whose first arming event is a
  disarm, or that has none, started armed (ArduPilot opens the log file at arming and the ARM record
  is often lost, as in the rrc_ftc logs): it counts as armed from the first RCOU in which every motor
  output is at or above the spin-when-armed PWM, ``MOT_PWM_MIN + MOT_SPIN_ARM·(MOT_PWM_MAX −
  MOT_PWM_MIN)`` (RC3_MIN/RC3_MAX when MOT_PWM_MIN/MAX are 0, as ArduCopter does; 1 µs rounding
  allowed), until a disarm event.
* No ``LandedState``: DataFlash has no landed state (EV 17/18/28 are land-detector events; not used).

The log is read twice: a first pass over PARM, MSG, ARM and EV only (about 1 % of a log) finds the frame
and the first arming event, so that the Heartbeat comes before the parameters (the monitor ignores
records of a vehicle it has not seen a heartbeat from, and FRAME_CLASS is logged after the MOT_*
parameters). Both passes use ``recv_match`` with a type list, which jumps through DFReader's offset
index (2–3× faster than parsing every message: 0.16 s instead of 0.35 s for a 2 MB log).

Order: DataFlash is written almost in time order (XKF1 arrives up to 2 ms late); records go through a
reorder buffer of 0.1 s and come out sorted by ``TimeUS``; ties: ParamValue/Heartbeat/Battery, then
ServoOutput, LocalPosition, Attitude. A record more than 0.1 s out of order is dropped and counted bad.

Corrupt data: DFReader skips bytes that are not a message; the regions it skipped are counted in
``stats.bad`` (from the gaps in its offset index), as are messages with NaN or infinite fields. A partial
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
N_SERVO = 16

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
    motor_channels: tuple[int, ...]  # 0-based servo channels of the motors, as at the start of the log
    spin_arm_pwm_us: float
    first_arming: bool | None  # the first arming event: True armed, False disarmed, None: none at all
    rate_type: str | None  # "RATE" or "IMU"
    position_type: str | None  # "XKF1" or "NKF1"
    battery_type: str | None  # "BAT" or "CURR"
    servo_fields: tuple[str, ...]  # RCOU's C1..Cn
    types: frozenset[str] = field(default_factory=frozenset)  # what the second pass reads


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
        self._reader = reader = _open(self.path)
        try:
            self.stats.bad += _corrupt_regions(reader, self.path)
            self.facts = facts = _first_pass(reader, self.path)
            log.info("%s: frame %s (from %s) → MAV_TYPE %d; %s; rates from %s, position from %s, "
                     "battery from %s", self.path.name, FRAME_CLASS_NAMES.get(facts.frame_class, "unknown"),
                     facts.frame_from, facts.mav_type, _arming_story(facts), facts.rate_type,
                     facts.position_type, facts.battery_type)
            reader.rewind()
            yield from self._output(_ordered(_read(reader, facts, self.stats), self.stats), facts)
        finally:
            self._done = True
            self._reader = None
            reader.close()
            log.info("%s: %s; %d bad", self.path.name,
                     ", ".join(f"{n} {t}" for t, n in sorted(self.counts.items())) or "no records",
                     self.stats.bad)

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
            yield rec, raw


# -- opening and the first pass --------------------------------------------------------------------


def _open(path: Path):
    """DFReader_binary on ``path``, its indexer's per-byte complaints about corrupt data kept off stderr."""
    try:
        with _quiet_stderr():
            return DFReader.DFReader_binary(str(path), zero_time_base=True)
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
            with contextlib.redirect_stderr(py):
                yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            sink.seek(0)
            lines = sink.read(4096).decode("ascii", "replace").splitlines() + py.getvalue().splitlines()
            for line in lines[:3]:
                log.debug("pymavlink: %s", line)


def _corrupt_regions(reader, path: Path) -> int:
    """The number of byte ranges between messages that DFReader's index skipped (corrupt data)."""
    lengths = {t: reader.formats[t].len for t in range(256) if reader.counts[t] and t in reader.formats}
    covered = sum(reader.counts[t] * n for t, n in lengths.items())
    tail = max((reader.offsets[t][-1] + n for t, n in lengths.items()), default=0) - reader.data_len
    skipped = reader.data_len - (covered - max(tail, 0))
    if skipped <= 0:
        return 0
    regions = 0
    expect = 0
    for ofs, t in heapq.merge(*(_tagged(reader.offsets[t], t) for t in lengths)):
        if ofs > expect:
            regions += 1
        expect = max(expect, ofs + lengths[t])
    log.warning("%s: skipped %d bytes of corrupt data in %d places", path.name, skipped, regions)
    return regions


def _tagged(offsets: list[int], mtype: int):
    for ofs in offsets:
        yield ofs, mtype


def _present(reader) -> set[str]:
    return {name for name, t in reader.name_to_id.items() if reader.counts[t] > 0}


def _first_pass(reader, path: Path) -> LogFacts:
    """Frame, motor channels, spin-arm PWM and the first arming event, from PARM, MSG, ARM and EV."""
    present = _present(reader)
    params: dict[str, float] = {}  # first value of each
    frame_msg: str | None = None
    first_arming: bool | None = None
    for m in _matching(reader, ["PARM", "MSG", "ARM", "EV"]):
        t = m.get_type()
        if t == "PARM":
            v = m.Value
            if isinstance(v, float) and math.isfinite(v):
                params.setdefault(m.Name, v)
        elif t == "MSG":
            text = m.Message
            if frame_msg is None and isinstance(text, str) and text.startswith("Frame: "):
                frame_msg = text[len("Frame: "):].split("/")[0].strip().upper()
        elif first_arming is None:
            first_arming = _arming_of(m)
    channels = sorted((int(v) - 33, int(name[5:-9]) - 1) for name, v in params.items()
                      if name.startswith("SERVO") and name.endswith("_FUNCTION") and name[5:-9].isdigit()
                      and 33 <= v <= 40 and int(name[5:-9]) <= N_SERVO)
    frame_class, frame_from = _frame_class(params, channels, frame_msg)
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
    motor_channels = tuple(c for _, c in channels) if channels else tuple(range(n_motors))
    rate_type = "RATE" if "RATE" in present else ("IMU" if "IMU" in present else None)
    position_type = "XKF1" if "XKF1" in present else ("NKF1" if "NKF1" in present else None)
    battery_type = "BAT" if "BAT" in present else ("CURR" if "CURR" in present else None)
    servo_fields: tuple[str, ...] = ()
    if "RCOU" in present:
        cols = reader.formats[reader.name_to_id["RCOU"]].columns
        servo_fields = tuple(f"C{i}" for i in range(1, N_SERVO + 1) if f"C{i}" in cols)
    types = {"PARM", "ARM", "EV", "ATT", "RCOU"} | {t for t in (rate_type, position_type, battery_type) if t}
    types &= present
    if not types & {"ATT", "RCOU", "PARM"}:
        raise InputError(f"{path}: a DataFlash log without ATT, RCOU or PARM messages")
    return LogFacts(frame_class, frame_from, mav_type, motor_channels, _spin_arm_pwm(params), first_arming,
                    rate_type, position_type, battery_type, servo_fields, frozenset(types))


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


def _spin_arm_pwm(params: dict) -> float:
    """The PWM ArduCopter outputs armed at idle: MOT_PWM_MIN/MAX, or RC3_MIN/MAX when those are 0."""
    lo, hi = params.get("MOT_PWM_MIN", 0.0), params.get("MOT_PWM_MAX", 0.0)
    if not 0 < lo < hi:
        lo, hi = params.get("RC3_MIN", 1000.0), params.get("RC3_MAX", 2000.0)
        if not 0 < lo < hi:
            lo, hi = 1000.0, 2000.0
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


def _matching(reader, types: list[str]):
    while True:
        m = reader.recv_match(type=types, strict=True)
        if m is None:
            return
        yield m


# -- the second pass ---------------------------------------------------------------------------------


def _finite(*values) -> bool:
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in values)


def _wrap_pi(a: float) -> float:
    """An angle in (−π, π]."""
    return math.pi - (math.pi - a) % (2 * math.pi)


def _read(reader, facts: LogFacts, stats: InputStats):
    """Items ``(t_us, prio, record, raw)`` in file order; an ATT waits for its rate sample (≤ PAIR_US)."""
    rate_type, pos_type, bat_type = facts.rate_type, facts.position_type, facts.battery_type
    servo_fields = facts.servo_fields
    pad = (0,) * (N_SERVO - len(servo_fields))
    rate: tuple[int, tuple[float, float, float]] | None = None  # the latest (t_us, p, q, r)
    pending = None  # an ATT (t_us, roll, pitch, yaw, msg) waiting for the rate sample logged with it
    bad_names: Counter = Counter()

    def bad(what: str) -> None:
        stats.bad += 1
        bad_names[what] += 1
        if stats.bad <= 5:
            log.warning("skipped %s with a NaN or infinite field", what)

    def attitude(att, pqr):
        t_us, roll, pitch, yaw, msg = att
        return (t_us, PRIO_ATTITUDE, Attitude(t_us // 1000, roll, pitch, yaw, *pqr), msg)

    for m in _matching(reader, sorted(facts.types)):
        t = m.get_type()
        t_us = int(m.TimeUS)
        if pending is not None and (t_us - pending[0] > PAIR_US or t == "ATT"):
            if rate is not None:
                yield attitude(pending, rate[1])
            pending = None
        if t == "ATT":
            roll, pitch, yaw = m.Roll, m.Pitch, m.Yaw
            if not _finite(roll, pitch, yaw):
                bad("ATT")
                continue
            pending = (t_us, math.radians(roll), math.radians(pitch), _wrap_pi(math.radians(yaw)), m)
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
            if pending is not None:
                before = abs(pending[0] - rate[0]) if rate is not None else math.inf
                yield attitude(pending, pqr if abs(t_us - pending[0]) <= before else rate[1])
                pending = None
            rate = (t_us, pqr)
        elif t == "RCOU":
            pwm = tuple(int(getattr(m, c)) for c in servo_fields) + pad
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
            value = m.Value
            if not _finite(value):
                bad(f"PARM {m.Name}")
                continue
            yield (t_us, PRIO_STATE, ParamValue(m.Name, float(value)), m)
        elif t == bat_type:
            if getattr(m, "Instance", getattr(m, "I", 0)) != 0:
                continue
            volt = m.Volt
            if not _finite(volt):
                bad(t)
                continue
            yield (t_us, PRIO_STATE, Battery(float(volt) if volt > 0 else None), m)
        elif t in ("ARM", "EV"):
            armed = _arming_of(m)
            if armed is not None:
                yield (t_us, PRIO_STATE, _Arming(armed, t), m)
    if pending is not None and rate is not None:
        yield attitude(pending, rate[1])
    if bad_names:
        log.warning("skipped for NaN/infinite fields: %s", dict(bad_names))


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
