"""What a flight's history row needs from its log beyond what the replay reads: the vehicle's GPS/UTC
clock, the firmware and a board id. Best effort: a log that lacks them (or that is too damaged to say)
gives None / "", never an error — the replay already said what is wrong with it.

Read once more, after the replay, each reader asked only for the few messages needed:

- **tlog**: the records of the vehicle's autopilot (its system and component, as the replay picked
  them: a ground station's STATUSTEXT is not the vehicle's firmware), framed by
  :class:`~mavhealth.ingest.tlog.TlogSource` (which recovers past corrupt bytes): SYSTEM_TIME
  (``time_unix_usec`` once the vehicle has GPS time, with ``time_boot_ms``), STATUSTEXT (ArduPilot's
  "ArduCopter V4.3.6 (…)" and its board id line "CubeOrange 0033001F 31385115 36393632"),
  AUTOPILOT_VERSION (``flight_sw_version``; ``uid`` / ``uid2`` when not zero). ``log_time_s``: the stamp
  of the tlog's first record (the ground station's clock, Unix s).
- **DataFlash**: MSG (the same firmware and board id lines), GPS (``GWk``/``GMS``, GPS time: the leap
  seconds are taken off) with ``TimeUS``, through the project's tolerant DFReader.
- **ULog**: the info fields ``ver_sw_release`` (``0xMMmmppTT``) and ``ver_sw`` (git hash) for the
  firmware; ``vehicle_gps_position`` (or ``sensor_gps``) ``time_utc_usec`` with its ``timestamp``.

``utc_at_boot_s``: the vehicle's UTC (Unix s) at its boot time 0, from the first sample that has both
clocks, so that the UTC of any vehicle time ``t_s`` is ``utc_at_boot_s + t_s``; ``first_utc_s``: the UTC
of that sample itself.

Each goes through the ingest reader of its format (``TlogSource.messages``, ``dataflash.reader.
read_messages``, ``UlogSource.parse``): the same framing, recovery and error messages as the replay.
"""

from __future__ import annotations

import contextlib
import logging
import re
from dataclasses import asdict, dataclass
from pathlib import Path

log = logging.getLogger(__name__)

# "ArduCopter V4.1.3 (2fb939a1)", "APM:Copter V3.5.7 (b11c6af3)", "ArduPlane V3.10.0-dev (f2b4e06a)"
FIRMWARE_RE = re.compile(r"^(?:Ardu[A-Za-z]+|APM:[A-Za-z]+|Blimp|AP_Periph)\s+V?\d+\.\d+\S*"
                         r"(?:\s+\([0-9a-f]+\))?")
# the board's MCU unique id as ArduPilot prints it at boot: "CUAVv5Nano 001A002F 30395113 33333539"
BOARD_ID_RE = re.compile(r"^(\S+) ([0-9A-F]{8}) ([0-9A-F]{8}) ([0-9A-F]{8})$")
MIN_UNIX_S = 1e9  # 2001-09-09: a GPS/UTC time before it is a clock that was not set
GPS_EPOCH_UNIX_S = 315964800  # 1980-01-06T00:00:00Z
# (GPS time from which it applies, GPS − UTC in s): the leap seconds since 2006
LEAP_SECONDS = ((1136073613, 14), (1230768014, 15), (1341100815, 16), (1435708816, 17), (1483228817, 18))
FW_TYPES = {0: "dev", 64: "alpha", 128: "beta", 192: "rc", 255: "official"}  # FIRMWARE_VERSION_TYPE


@dataclass(frozen=True)
class LogMeta:
    utc_at_boot_s: float | None = None
    first_utc_s: float | None = None
    log_time_s: float | None = None
    firmware: str = ""
    board_id: str = ""

    def as_dict(self) -> dict:
        return asdict(self)


def _firmware_text(text: str) -> str:
    m = FIRMWARE_RE.match(text.strip())
    return m.group(0) if m else ""


def _board_text(text: str) -> str:
    """The MCU id of ArduPilot's boot line "CUAVv5Nano 001A002F 30395113 33333539" as
    "board 001A002F 30395113 33333539" (the board's name left out: the id is the board's, whatever name
    its firmware gives it), or ""."""
    m = BOARD_ID_RE.match(text.strip())
    return f"board {m.group(2)} {m.group(3)} {m.group(4)}" if m else ""


def _uid2_text(uid2: bytes) -> str:
    """AUTOPILOT_VERSION ``uid2``: ArduPilot's 12-byte MCU id (the rest zero) as its boot line prints it —
    each 32-bit little-endian word most significant byte first — so that a tlog with only one of the two
    gives the same vehicle; any other content as hex."""
    raw = bytes(uid2)
    if len(raw) >= 12 and any(raw[:12]) and not any(raw[12:]):
        return "board " + " ".join(raw[k:k + 4][::-1].hex().upper() for k in (0, 4, 8))
    return "AUTOPILOT_VERSION uid2 " + raw.hex()


def _version_word(v: int) -> str:
    """AUTOPILOT_VERSION.flight_sw_version / ULog ver_sw_release: 0xMMmmppTT → "4.3.6 (official)"."""
    major, minor, patch, kind = (v >> 24) & 0xFF, (v >> 16) & 0xFF, (v >> 8) & 0xFF, v & 0xFF
    return f"{major}.{minor}.{patch}" + (f" ({FW_TYPES[kind]})" if kind in FW_TYPES else "")


def _gps_to_unix_s(week: int, ms_of_week: int) -> float:
    gps_s = week * 604800 + ms_of_week / 1000.0 + GPS_EPOCH_UNIX_S
    leap = next((n for since, n in reversed(LEAP_SECONDS) if gps_s >= since), 13)
    return gps_s - leap


def read_log_meta(path: str | Path, kind: str, sysid: int | None = None,
                  compid: int | None = None) -> LogMeta:
    """The :class:`LogMeta` of the log at ``path`` (``kind``: ``tlog``, ``dataflash`` or ``ulog``);
    ``sysid`` / ``compid``: the vehicle's autopilot in a tlog (None: any sender)."""
    try:
        if kind == "tlog":
            return _tlog_meta(Path(path), sysid, compid)
        if kind == "dataflash":
            return _dataflash_meta(Path(path))
        if kind == "ulog":
            return _ulog_meta(Path(path))
    except Exception as exc:  # noqa: BLE001 - best effort: a damaged log raises whatever its reader hits
        log.info("%s: its time and firmware could not be read: %s: %s", path, type(exc).__name__, exc)
    return LogMeta()


def _tlog_meta(path: Path, sysid: int | None, compid: int | None) -> LogMeta:
    from ..ingest.tlog import TlogSource

    utc = first_utc = first_stamp = None
    firmware = version = board = uid = ""
    with contextlib.closing(TlogSource(path).messages()) as messages:
        for msg in messages:
            if first_stamp is None:
                first_stamp = msg._timestamp
            if sysid is not None and msg.get_srcSystem() != sysid:
                continue
            if compid is not None and msg.get_srcComponent() != compid:
                continue
            t = msg.get_type()
            if t == "SYSTEM_TIME" and utc is None and msg.time_unix_usec / 1e6 > MIN_UNIX_S:
                first_utc = msg.time_unix_usec / 1e6
                utc = first_utc - msg.time_boot_ms / 1e3
            elif t == "STATUSTEXT":
                text = str(msg.text)
                firmware = firmware or _firmware_text(text)
                board = board or _board_text(text)
            elif t == "AUTOPILOT_VERSION":
                if msg.flight_sw_version and not version:
                    version = _version_word(int(msg.flight_sw_version))
                if not uid and any(msg.uid2):
                    uid = _uid2_text(bytes(msg.uid2))
                elif not uid and msg.uid:
                    uid = f"AUTOPILOT_VERSION uid {int(msg.uid):016x}"
            if utc is not None and firmware and (board or uid):
                break
    return LogMeta(utc, first_utc, first_stamp, firmware or version, board or uid)


def _dataflash_meta(path: Path) -> LogMeta:
    from ..ingest.dataflash.reader import read_messages

    utc = first_utc = None
    firmware = board = ""
    messages = read_messages(path, ["MSG", "GPS"])
    try:
        for m in messages:
            if m.get_type() == "MSG":
                text = str(getattr(m, "Message", "") or "")
                firmware = firmware or _firmware_text(text)
                board = board or _board_text(text)
            elif utc is None:
                week, ms, t_us = getattr(m, "GWk", None), getattr(m, "GMS", None), getattr(m, "TimeUS", None)
                if (getattr(m, "Status", 0) or 0) >= 3 and isinstance(week, int) and week > 0 \
                        and isinstance(ms, int) and isinstance(t_us, int):
                    unix_s = _gps_to_unix_s(week, ms)
                    if unix_s > MIN_UNIX_S:
                        first_utc, utc = unix_s, unix_s - t_us / 1e6
            if utc is not None and firmware and board:
                break
    finally:
        messages.close()
    return LogMeta(utc, first_utc, None, firmware, board)


def _ulog_meta(path: Path) -> LogMeta:
    import numpy as np

    from ..ingest.ulog import UlogSource

    ulog, _cut = UlogSource(path).parse(("vehicle_gps_position", "sensor_gps"))
    info = ulog.msg_info_dict
    utc = first_utc = None
    for name in ("vehicle_gps_position", "sensor_gps"):
        for d in ulog.data_list:
            if d.name != name or "time_utc_usec" not in d.data or "timestamp" not in d.data:
                continue
            set_ = np.nonzero(d.data["time_utc_usec"] / 1e6 > MIN_UNIX_S)[0]
            if len(set_):
                i = int(set_[0])
                first_utc = int(d.data["time_utc_usec"][i]) / 1e6
                utc = first_utc - int(d.data["timestamp"][i]) / 1e6
                break
        if utc is not None:
            break
    release = info.get("ver_sw_release")
    git = str(info.get("ver_sw", ""))[:8]
    name = str(info.get("sys_name", "") or "PX4")
    firmware = ""
    if isinstance(release, int) and release:
        firmware = f"{name} v{_version_word(release)}" + (f" {git}" if git else "")
    elif git:
        firmware = f"{name} {git}"
    return LogMeta(utc, first_utc, None, firmware, "")
