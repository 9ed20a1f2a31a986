"""The fast tlog reader (:mod:`mavhealth.ingest.fastdecode`, ``TlogSource``'s default) against the
reference, pymavlink's ``MAVLink.decode`` (``TlogSource(reader="pymavlink")``): on simulator flights,
on every real tlog in ../shared/data/real, on hand-made packets of every message id of the dialect
(MAVLink 1 and 2, trimmed and over-long payloads, signed, unknown ids) and on damaged copies, both must
give the same records, ``Raw`` fields, stamps, stats and — through ``TlogSource.messages()`` — the same
messages: type, header and every field, floats bit for bit (a NaN equal to the same NaN)."""

from __future__ import annotations

import dataclasses
import math
import mmap
import random
import struct
from pathlib import Path

import numpy as np
import pytest
from conftest import REAL_DATA, needs_real_data

from mavhealth.dialect import mavlink
from mavhealth.ingest.fastdecode import USED_IDS, FastDecoder, FastMessage, Undecoded
from mavhealth.ingest.records import Attitude, Raw
from mavhealth.ingest.tlog import TlogSource
from sitl_stub.__main__ import main as sim_main

T0_US = 1_700_000_000_000_000
REAL_TLOGS = sorted(REAL_DATA.rglob("*.tlog")) if REAL_DATA.is_dir() else []


# -- comparing ---------------------------------------------------------------------------------------------


def same(a, b) -> bool:
    """Equal and of the same type, recursively; floats bit for bit (so NaN == the same NaN, 0.0 != -0.0)."""
    if type(a) is not type(b):
        return False
    if isinstance(a, float):
        return struct.pack("<d", a) == struct.pack("<d", b)
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, dict):
        return list(a) == list(b) and all(same(a[k], b[k]) for k in a)
    if isinstance(a, Raw):  # not a dataclass (mavhealth.ingest.raw): its type and fields
        return same(a.type, b.type) and same(a.fields, b.fields)
    if dataclasses.is_dataclass(a):
        return all(same(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a))
    return a == b


def assert_same_message(ref, fast) -> None:
    """A pymavlink message and the fast reader's of the same packet: same type, header, fields."""
    what = f"{ref.get_type()} seq {ref.get_seq()}"
    assert fast.get_type() == ref.get_type(), what
    for get in ("get_srcSystem", "get_srcComponent", "get_seq", "get_msgId", "get_crc", "get_signed",
                "get_fieldnames"):
        assert same(getattr(fast, get)(), getattr(ref, get)()), f"{what}: {get}"
    assert bytes(fast.get_msgbuf()) == bytes(ref.get_msgbuf()), what
    for name in ("msgId", "mlen", "seq", "srcSystem", "srcComponent", "incompat_flags", "compat_flags"):
        assert getattr(fast.get_header(), name) == getattr(ref.get_header(), name), f"{what}: header {name}"
    assert same(fast.to_dict(), ref.to_dict()), f"{what}: {fast.to_dict()} != {ref.to_dict()}"
    for name in ref.get_fieldnames():
        assert same(getattr(fast, name), getattr(ref, name)), f"{what}: {name}"
    if hasattr(ref, "_timestamp"):
        assert same(fast._timestamp, ref._timestamp), what


def read(path: Path, reader: str) -> dict:
    """Everything a reader makes of a tlog: the records and Raws, the stamp after each, the stats."""
    src = TlogSource(path, reader=reader)
    out, stamps = [], []
    for rec, raw in src:
        out.append((rec, raw))
        stamps.append(src.stamp_s)
    return {"records": out, "stamps": stamps, "stats": src.stats, "skipped": src.skipped_bytes,
            "progress": src.progress()}


def assert_same_reading(path: Path) -> dict:
    """Both readers on ``path``: the same records, stats and messages; returns the reference's reading."""
    ref, fast = read(path, "pymavlink"), read(path, "fast")
    assert len(fast["records"]) == len(ref["records"])
    for i, (a, b) in enumerate(zip(fast["records"], ref["records"], strict=True)):
        assert same(a, b), f"record {i}: {a} != {b}"
    for key in ("stamps", "stats", "skipped", "progress"):
        assert same(fast[key], ref[key]), f"{key}: {fast[key]} != {ref[key]}"
    ref_msgs = list(TlogSource(path, reader="pymavlink").messages())
    fast_msgs = list(TlogSource(path).messages())
    assert [m.get_type() for m in fast_msgs] == [m.get_type() for m in ref_msgs]
    for a, b in zip(ref_msgs, fast_msgs, strict=True):
        assert isinstance(b, FastMessage)  # not pymavlink's object compared with itself
        assert_same_message(a, b)
    return ref


# -- simulator flights -------------------------------------------------------------------------------------

SIM_VARIANTS = {
    "hover": ["--mission", "hover"],
    "fault": ["--fault", "1:step:0.5@8"],
    "hexa-uid-vibration": ["--frame", "hexa", "--board-uid", "001A002F3039511333333539", "--vibration",
                           "0.3", "--seed", "3"],
    "anonymous-slow-rates": ["--anonymous", "--rates", "att=10,pos=10,servo=10,sys=2,ext=2"],
}


@pytest.fixture(scope="module")
def sim_tlogs(tmp_path_factory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("fast_tlog")
    out = {}
    for name, args in SIM_VARIANTS.items():
        path = folder / f"{name}.tlog"
        assert sim_main(["--fast", "-q", "--duration", "20", "--tlog", str(path), *args]) == 0
        out[name] = path
    return out


@pytest.mark.parametrize("variant", list(SIM_VARIANTS))
def test_a_simulator_flight_reads_the_same_with_both_readers(sim_tlogs, variant):
    ref = assert_same_reading(sim_tlogs[variant])
    assert len(ref["records"]) > 200 and ref["stats"].bad == 0


def test_the_fast_reader_is_the_default_and_the_reference_is_pymavlinks(sim_tlogs):
    path = sim_tlogs["hover"]
    assert TlogSource(path).reader == "fast"
    assert all(isinstance(m, FastMessage) for m in TlogSource(path).messages())
    ref = TlogSource(path, reader="pymavlink")
    assert all(isinstance(m, mavlink.MAVLink_message) for m in ref.messages())
    with pytest.raises(ValueError, match="reader 'mavutil'"):
        TlogSource(path, reader="mavutil")


# -- real tlogs --------------------------------------------------------------------------------------------


@needs_real_data
def test_there_are_real_tlogs_to_compare_on():
    assert REAL_TLOGS, f"no .tlog under {REAL_DATA}"


@needs_real_data
@pytest.mark.parametrize("path", REAL_TLOGS, ids=[p.name for p in REAL_TLOGS])
def test_a_real_tlog_reads_the_same_with_both_readers(path):
    ref = assert_same_reading(path)
    # and packets of types the records do not use: framed and counted, not decoded, by the fast reader
    assert ref["records"] and sum(ref["stats"].seq_received.values()) > len(ref["records"])


# -- hand-made packets -------------------------------------------------------------------------------------


def _packet(msgid: int, payload: bytes, *, v1: bool = False, seq: int = 7, sysid: int = 3, compid: int = 1,
            signature: bytes = b"", crc_extra: int | None = None) -> bytes:
    """A MAVLink packet with the right CRC (``crc_extra``: the dialect's unless given)."""
    if crc_extra is None:
        crc_extra = mavlink.mavlink_map[msgid].crc_extra
    if v1:
        header = struct.pack("<BBBBBB", 0xFE, len(payload), seq, sysid, compid, msgid)
    else:
        flags = mavlink.MAVLINK_IFLAG_SIGNED if signature else 0
        header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), flags, 0, seq, sysid, compid, msgid & 0xFFFF,
                             msgid >> 16)
    crc = mavlink.x25crc(header[1:] + payload + bytes((crc_extra,))).crc
    return header + payload + struct.pack("<H", crc) + signature


def _sent(msg, mav) -> bytes:
    """``msg`` packed as ``mav`` sends it: ``pack`` alone does not advance the sequence number."""
    packet = msg.pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return packet


def _tlog(path: Path, packets: list[bytes]) -> Path:
    path.write_bytes(b"".join(struct.pack(">Q", T0_US + 20_000 * i) + p for i, p in enumerate(packets)))
    return path


def _decode_both(packet: bytes):
    ref = mavlink.MAVLink(None)
    try:
        a = ref.decode(bytearray(packet))
    except mavlink.MAVError:
        a = None
    b = FastDecoder().decode(packet, 0, len(packet))
    return a, b


def test_every_message_id_of_the_dialect_decodes_as_pymavlink_decodes_it():
    """Random payloads (so: NaNs, bytes past a char array's NUL, non-ASCII text) of every length from
    empty to longer than the message, MAVLink 2 and 1."""
    rng = random.Random(13)
    decoded = 0
    for msgid, cls in sorted(mavlink.mavlink_map.items()):
        size = cls.unpacker.size
        for length in sorted({0, 1, size // 2, size - 1, size, size + 3, rng.randrange(size + 1)}):
            if not 0 <= length <= 255:
                continue
            payload = rng.randbytes(length)
            for v1 in (False, True) if msgid < 256 else (False,):
                a, b = _decode_both(_packet(msgid, payload, v1=v1, seq=rng.randrange(256)))
                assert a is not None and b is not None, (cls.msgname, length, v1)
                assert_same_message(a, b)
                decoded += 1
    assert decoded > 5 * len(mavlink.mavlink_map)


def test_char_arrays_and_number_arrays_come_out_as_pymavlinks():
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    msgs = [
        mavlink.MAVLink_param_value_message(b"MOT_\xffSPIN\x00junk", 0.15, 9, 600, 12),
        mavlink.MAVLink_statustext_message(6, b"ArduCopter V4.5.1 (ab12cd34)", 0, 0),
        mavlink.MAVLink_statustext_message(6, b"x" * 50, 0, 0),  # no NUL at all
        mavlink.MAVLink_autopilot_version_message(0xFFFF, 0x04050100, 0, 0, 0, b"\x01" * 8, b"\x00" * 8,
                                                  b"\xfe" * 8, 0x1209, 0x5741, 0x123456789, list(range(18))),
        mavlink.MAVLink_att_pos_mocap_message(1, [1.0, math.nan, -0.0, math.inf], 1, 2, 3),
    ]
    for m in msgs:
        for v1 in (False, True):
            a, b = _decode_both(m.pack(mav, force_mavlink1=v1))
            assert_same_message(a, b)
    _, b = _decode_both(msgs[0].pack(mav))
    assert b.param_id == "MOT_\ufffdSPIN" and isinstance(msgs[3].uid2, list)


def test_a_bad_crc_is_refused_by_the_fast_decoder_as_by_pymavlink():
    """One bit flipped in each byte past the framing ones (marker, length, incompat flags: TlogSource
    frames on those): refused by both, or — a flip of the id's high byte — an unknown id for both."""
    good = mavlink.MAVLink_attitude_message(5, 0.1, 0.2, 0.3, 0, 0, 0).pack(mavlink.MAVLink(None))
    refused = 0
    for i in range(3, len(good)):
        bad = bytearray(good)
        bad[i] ^= 0x01
        a, b = _decode_both(bytes(bad))
        if a is None:
            assert b is None, i
            refused += 1
        else:
            assert a.get_type().startswith("UNKNOWN_"), i
            assert_same_message(a, b)
    assert refused == len(good) - 3 - 1
    assert _decode_both(_packet(30, bytes(28), crc_extra=0)) == (None, None)


def test_signed_packets_decode_as_pymavlink_decodes_them_without_a_key(tmp_path):
    """A tlog of a signed link: pymavlink, with no key set up (as TlogSource uses it), frames the
    13-byte signature and checks nothing — a good signature, another key's and garbage alike."""
    signer = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    signer.signing.secret_key = bytes(range(32))
    signer.signing.sign_outgoing = True
    signer.signing.timestamp = 10**12
    packets = []
    for k in range(60):
        packets.append(mavlink.MAVLink_attitude_message(20 * k, 0.1, 0.2, 0.3, 0, 0, 0).pack(signer))
        packets.append(mavlink.MAVLink_servo_output_raw_message(20_000 * k, 0, *[1500] * 4, *[0] * 12)
                       .pack(signer))
    packets.append(_packet(1, bytes(43), signature=b"\x01" * 13))  # SYS_STATUS signed with garbage
    packets.append(_packet(0, bytes(9), v1=True, sysid=1, seq=121))  # and a MAVLink 1 heartbeat
    path = _tlog(tmp_path / "signed.tlog", packets)
    ref = assert_same_reading(path)
    assert len(ref["records"]) == len(packets) and ref["stats"].bad == 0
    assert not any(m.get_signed() for m in TlogSource(path).messages())  # as pymavlink: not checked


def test_an_unknown_message_id_is_a_message_of_sender_0_0_for_both(tmp_path):
    """pymavlink gives an id it does not know as UNKNOWN_<id> with an all-zero header (not as bad data),
    and the loss counter counts it under sender (0, 0): the fast reader does the same."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    unknown = 0xABCDE
    assert unknown not in mavlink.mavlink_map
    packets = []
    for k in range(30):
        packets.append(mavlink.MAVLink_attitude_message(20 * k, 0.1, 0.2, 0.3, 0, 0, 0).pack(mav))
        if k % 3 == 0:
            packets.append(_packet(unknown, bytes([k, 1, 2]), crc_extra=0, seq=k))
    path = _tlog(tmp_path / "unknown.tlog", packets)
    ref = assert_same_reading(path)
    assert ref["stats"].bad == 0 and ref["stats"].seq_received[(0, 0)] == 10
    types = {m.get_type() for m in TlogSource(path).messages()}
    assert f"UNKNOWN_{unknown}" in types


def test_unusable_fields_and_other_senders_count_alike(tmp_path):
    """A NaN attitude and a NaN parameter are bad for both readers (BadMessage in decode), and each
    sender's sequence numbers give the same loss (the vehicle's with gaps, a GCS's without)."""
    vehicle = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    packets = []
    for k in range(300):
        roll = math.nan if k == 40 else 0.1
        if k % 50 == 7:
            vehicle.seq = (vehicle.seq + 5) % 256  # 5 lost
        packets.append(_sent(mavlink.MAVLink_attitude_message(20 * k, roll, 0.2, 0.3, 0, 0, 0), vehicle))
        if k % 10 == 0:
            packets.append(_sent(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3), gcs))
            packets.append(_sent(mavlink.MAVLink_param_value_message(
                b"ATC_RAT_RLL_P", math.nan if k == 100 else 0.135, 9, 600, k), vehicle))
            packets.append(_sent(mavlink.MAVLink_gps_raw_int_message(k, 3, 1, 2, 3, 4, 5, 6, 7, 8), vehicle))
    ref = assert_same_reading(_tlog(tmp_path / "senders.tlog", packets))
    stats = ref["stats"]
    assert stats.bad == 2 and set(stats.seq_received) == {(1, 1), (255, 190)}
    assert stats.seq_lost[(1, 1)] == 6 * 5 and not stats.seq_lost.get((255, 190))


def test_undecoded_messages_are_decoded_when_asked_as_pymavlink_decodes_them(sim_tlogs):
    """Types the records do not use are not decoded up front; a field or to_dict() asked of one all the
    same (by a recorder of every input, say) is what pymavlink gives."""
    path = sim_tlogs["hover"]
    with open(path, "rb") as fh, mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as data:
        lazy = list(TlogSource(path)._packets(data, FastDecoder(USED_IDS - {30, 22}).decode))
    ref = list(TlogSource(path, reader="pymavlink").messages())
    undecoded = [(a, b) for a, b in zip(ref, lazy, strict=True) if isinstance(b, Undecoded)]
    assert {a.get_type() for a, _ in undecoded} == {"ATTITUDE", "PARAM_VALUE"}
    for a, b in undecoded:
        assert b._full is None and b.get_srcSystem() == a.get_srcSystem() and b.get_seq() == a.get_seq()
        assert_same_message(a, b)
        assert b._full is not None


# -- damaged input -----------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def clean(sim_tlogs) -> bytes:
    return sim_tlogs["fault"].read_bytes()[:60_000]


def test_a_truncated_tlog_reads_the_same_with_both_readers(tmp_path, clean):
    rng = np.random.default_rng(1)
    for i, cut in enumerate([9, 15, 16, 17, 30, *rng.integers(100, len(clean), 12).tolist()]):
        path = tmp_path / f"cut{i}.tlog"
        path.write_bytes(clean[:cut])
        assert_same_reading(path)
    assert read(path, "fast")["stats"].bad == 0  # a cut last record is not corrupt


def test_flipped_bytes_read_the_same_with_both_readers(tmp_path, clean):
    bads = []
    for seed in range(8):
        data = bytearray(clean)
        rng = np.random.default_rng(seed)
        for i in rng.integers(0, len(data), 40):
            data[i] ^= int(rng.integers(1, 256))
        path = tmp_path / f"flip{seed}.tlog"
        path.write_bytes(bytes(data))
        bads.append(assert_same_reading(path)["stats"].bad)
    assert min(bads) > 0


def test_garbage_inserted_reads_the_same_with_both_readers(tmp_path, clean):
    """Random bytes, and bytes rich in packet markers (0xFD, 0xFE) and valid-looking flags, between
    records and inside them."""
    rng = np.random.default_rng(7)
    data = bytearray(clean)
    for k in range(25):
        at = int(rng.integers(0, len(data)))
        if k % 2:
            junk = rng.integers(0, 256, int(rng.integers(1, 60))).astype(np.uint8).tobytes()
        else:
            junk = bytes(rng.choice([0xFD, 0xFE, 0x00, 0x01, 0x1C, 0x1E], int(rng.integers(1, 40))).tolist())
        data[at:at] = junk
    path = tmp_path / "garbage.tlog"
    path.write_bytes(bytes(data))
    ref = assert_same_reading(path)
    assert ref["stats"].bad > 0 and ref["skipped"] > 0
    assert sum(isinstance(r, Attitude) for r, _ in ref["records"]) > 100


def test_a_bad_crc_and_bad_flags_read_the_same_with_both_readers(tmp_path):
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    packets = [mavlink.MAVLink_attitude_message(20 * k, 0.1, 0.2, 0.3, 0, 0, 0).pack(mav) for k in range(40)]
    packets[10] = packets[10][:-1] + bytes([packets[10][-1] ^ 0x55])  # its CRC
    packets[20] = packets[20][:2] + b"\x02" + packets[20][3:]  # an incompat flag MAVLink does not define
    packets[30] = packets[30][:12] + bytes([packets[30][12] ^ 0x80]) + packets[30][13:]  # a payload byte
    ref = assert_same_reading(_tlog(tmp_path / "crc.tlog", packets))
    assert ref["stats"].bad == 3 and len(ref["records"]) == 37


@pytest.mark.parametrize("reader", ["fast", "pymavlink"])
def test_a_read_that_fails_mid_file_keeps_what_was_read_and_says_why(sim_tlogs, reader, monkeypatch):
    """An I/O error part-way (a file on a dying disk, a share that went away): the records before it are
    yielded, the iteration ends normally and ``stats.stopped`` names where and why."""
    path = next(iter(sim_tlogs.values()))
    whole = list(TlogSource(path, reader=reader))
    calls = 0

    class Failing(TlogSource):  # a subclass: TlogSource is compiled, its methods cannot be set on an instance
        def _decoder(self, ids):
            decode = super()._decoder(ids)

            def wrapped(data, start, end):
                nonlocal calls
                calls += 1
                if calls > 500:
                    raise OSError(5, "Input/output error")
                return decode(data, start, end)

            return wrapped

    src = Failing(path, reader=reader)
    got = list(src)
    assert 0 < len(got) < len(whole) and [r for r, _ in got] == [r for r, _ in whole[:len(got)]]
    stopped = src.stats.stopped
    assert stopped.startswith("reading stopped at byte ") and "Input/output error" in stopped
