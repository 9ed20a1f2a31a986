"""Damaged logs: every reader keeps what it read, recovers past corrupt bytes where the data after them is
intact, says when it could not (``stats.stopped``), and never ends in a traceback. Damaged copies are
made in tmp_path from a small generated tlog or from the real logs in ../shared/data/real."""

from __future__ import annotations

import logging
import struct
from pathlib import Path

import numpy as np
import pytest
from conftest import REAL_DATA as DATA
from pymavlink import DFReader
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from mavhealth.errors import InputError
from mavhealth.ingest.dataflash import DataflashSource
from mavhealth.ingest.records import Attitude, ServoOutput
from mavhealth.ingest.sources import TlogSource, open_log

HOVER = "rrc_ftc/prototype/Hover_good_prop_hover_good_prop_hover_1.BIN"
ULOG = "misc/pyulog_sample_px4_events.ulg"


def real(name: str) -> Path:
    path = DATA / name
    if not path.is_file():
        pytest.skip(f"real log {name} not found under {DATA}")
    return path


# -- tlogs ------------------------------------------------------------------------------------------------

T0_US = 1_700_000_000_000_000


def _records(n: int) -> list[bytes]:
    """n attitude + servo pairs at 50 Hz, each an 8-byte big-endian stamp + packet."""
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    out = []
    for k in range(n):
        for m in (mavlink2.MAVLink_attitude_message(k * 20, 0.01, 0.02, 0.03, 0, 0, 0),
                  mavlink2.MAVLink_servo_output_raw_message(k * 20000, 0, *([1500] * 4), *([0] * 12))):
            out.append(struct.pack(">Q", T0_US + k * 20000) + m.pack(mav))
    return out


def _attitude_times(src) -> list[int]:
    return [r.t_boot_ms for r, _ in src if isinstance(r, Attitude)]


def test_a_corrupt_stamp_then_a_bad_packet_does_not_lose_the_rest_of_a_tlog(tmp_path):
    """pymavlink's mavlogfile, after a bad packet, scans for a stamp within 3 days of the last one: a
    corrupt stamp on the good record before makes it read to the end of the file and find none."""
    recs = _records(200)
    good = bytearray(recs[100])
    good[0] ^= 0x40  # the stamp of a valid record: ~146 years off
    bad = bytearray(recs[101])
    bad[-1] ^= 0xFF  # its CRC
    recs[100], recs[101] = bytes(good), bytes(bad)
    path = tmp_path / "stamp.tlog"
    path.write_bytes(b"".join(recs))
    src = open_log(path)
    got = [r for r, _ in src]
    times = [r.t_boot_ms for r in got if isinstance(r, Attitude)]
    assert len(times) == 200 and times[-1] == 199 * 20
    assert sum(isinstance(r, ServoOutput) for r in got) == 200 - 1  # only the one with the bad CRC lost
    assert src.stats.bad == 1 and src.stats.stopped is None and src.progress() == 1.0


def test_a_tlog_cut_in_the_first_record_of_a_message_type_is_read_to_the_cut(tmp_path):
    """pymavlink's mavmmaplog indexes the first packet of each type with recv_msg, which returns None for
    a packet cut by the end of the file: ``AttributeError: 'NoneType' object has no attribute
    '_instance_field'`` from mavutil.add_message, before a single record was read."""
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    tail = struct.pack(">Q", T0_US + 10**7) + mavlink2.MAVLink_global_position_int_message(
        1, 2, 3, 4, 5, 6, 7, 8, 9).pack(mav)
    path = tmp_path / "cut.tlog"
    path.write_bytes(b"".join(_records(50)) + tail[:20])
    src = TlogSource(path)
    assert len(_attitude_times(src)) == 50 and src.stats.bad == 0


def _flipped(clean: bytes, n_bytes: int, seed: int, start: int = 0) -> bytes:
    """``clean`` with ``n_bytes`` random bytes from ``start`` on XOR-ed with random values (seeded)."""
    data = bytearray(clean)
    rng = np.random.default_rng(seed)
    for i in rng.integers(start, len(data), n_bytes):
        data[i] ^= int(rng.integers(1, 256))
    return bytes(data)


def test_flipped_bytes_in_a_tlog_lose_only_the_records_they_hit(tmp_path):
    clean = b"".join(_records(500))
    for seed in range(20):
        path = tmp_path / f"flip{seed}.tlog"
        path.write_bytes(_flipped(clean, 30, seed))
        src = open_log(path)
        times = _attitude_times(src)
        assert len(times) >= 500 - 30 and times[-1] >= 497 * 20, seed
        assert src.stats.bad > 0 and src.stats.stopped is None


# -- DataFlash ---------------------------------------------------------------------------------------------


def _offsets(path: Path, name: str) -> list[int]:
    r = DFReader.DFReader_binary(str(path))
    try:
        return list(r.offsets[r.name_to_id[name]])
    finally:
        r.close()


@pytest.fixture(scope="module")
def hover():
    path = real(HOVER)
    src = DataflashSource(path)
    recs = [r for r, _ in src]
    return path, recs, src


def _servo_times(recs) -> list[int]:
    return [r.t_boot_us for r in recs if isinstance(r, ServoOutput)]


def test_an_unknown_type_byte_does_not_end_the_dataflash_log(tmp_path, hover):
    """DFReader's index stops at the first A3 95 <type no FMT defined>: the rest of the log was lost."""
    path, full, _ = hover
    data = bytearray(path.read_bytes())
    ofs = _offsets(path, "ATT")[400]  # ~40 % into the flight
    data[ofs + 2] = 0xFE  # no FMT defines type 254 in this log
    copy = tmp_path / "unknown_type.bin"
    copy.write_bytes(bytes(data))
    src = DataflashSource(copy)
    got = [r for r, _ in src]
    n_full = sum(isinstance(r, Attitude) for r in full)
    assert sum(isinstance(r, Attitude) for r in got) == n_full - 1
    assert _servo_times(got)[-1] == _servo_times(full)[-1]
    assert src.stats.bad >= 1 and src.stats.stopped is None
    assert src.span_s == pytest.approx(src.file_span_s, abs=0.5)


def test_a_corrupt_time_far_ahead_is_dropped_not_sorted_to_the_end(tmp_path, hover):
    path, full, _ = hover
    data = bytearray(path.read_bytes())
    ofs = _offsets(path, "RCOU")[300]
    t_us = struct.unpack_from("<Q", data, ofs + 3)[0]
    struct.pack_into("<Q", data, ofs + 3, t_us + 500_000_000)  # 500 s ahead
    copy = tmp_path / "time_jump.bin"
    copy.write_bytes(bytes(data))
    src = DataflashSource(copy)
    times = _servo_times(r for r, _ in src)
    assert times == sorted(times) and times[-1] == _servo_times(full)[-1]
    assert len(times) == len(_servo_times(full)) - 1 and src.stats.bad == 1


def test_an_error_raised_by_pymavlink_mid_log_keeps_what_was_read_and_says_why(tmp_path, hover, monkeypatch,
                                                                              caplog):
    path, full, _ = hover
    real_recv = DFReader.DFReader.recv_match
    calls = {"n": 0}

    def failing(self, *args, **kw):
        if kw.get("type") and "ATT" in kw["type"]:
            calls["n"] += 1
            if calls["n"] > 5000:
                raise struct.error("unpack requires a buffer of 47 bytes")
        return real_recv(self, *args, **kw)

    monkeypatch.setattr(DFReader.DFReader, "recv_match", failing)
    src = DataflashSource(path)
    with caplog.at_level(logging.WARNING, logger="mavhealth.ingest.dataflash"):
        got = [r for r, _ in src]
    assert 0 < len(got) < len(full)
    assert "reading stopped at byte" in src.stats.stopped and "unpack requires" in src.stats.stopped
    assert "s the log covers" in src.stats.stopped and src.span_s < src.file_span_s
    assert sum("reading stopped" in r.message for r in caplog.records) == 1


def test_300_flipped_bytes_in_a_dataflash_log_lose_little_of_the_flight(tmp_path, hover):
    """The defect: ~60 of 96 s of flight (ATT) read silently, some files refused or a traceback."""
    path, full, _ = hover
    att_full = [r.t_boot_ms for r in full if isinstance(r, Attitude)]
    clean = path.read_bytes()
    for seed in range(6):
        copy = tmp_path / f"flip{seed}.bin"
        copy.write_bytes(_flipped(clean, 300, seed, start=64))
        src = DataflashSource(copy)
        att = [r.t_boot_ms for r, _ in src if isinstance(r, Attitude)]
        assert len(att) >= 0.95 * len(att_full), seed
        assert att[-1] == att_full[-1] and att == sorted(att), seed
        assert src.stats.bad > 0 and src.stats.stopped is None


# -- ULog ----------------------------------------------------------------------------------------------------


def test_flipped_bytes_in_a_ulog_end_in_records_or_one_input_error(tmp_path):
    clean = real(ULOG).read_bytes()
    for seed in range(4):
        copy = tmp_path / f"flip{seed}.ulg"
        copy.write_bytes(_flipped(clean, 100, seed, start=64))
        try:
            n = sum(1 for _ in open_log(copy))
        except InputError:
            continue
        assert n > 0


def test_whatever_pyulog_raises_on_damage_is_one_line_not_a_traceback(tmp_path, monkeypatch):
    """pyulog parses the whole file at once and raises struct.error, IndexError, … on some damage."""
    from mavhealth.ingest.ulog import source as ulog_module

    path = tmp_path / "x.ulg"
    path.write_bytes(b"ULog\x01\x12\x35" + b"\x00" * 64)

    def broken(*args, **kwargs):
        raise struct.error("unpack requires a buffer of 8 bytes")

    monkeypatch.setattr(ulog_module, "ULog", broken)
    with pytest.raises(InputError, match="x.ulg: cannot read as a ULog file: error: unpack"):
        list(ulog_module.UlogSource(path))
