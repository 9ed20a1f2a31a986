"""The MCAP sink's ``record`` setting (which inputs get a channel of their own: ``/mavlink/<NAME>`` here;
DataFlash and ULog inputs, named by what they are: test_mcap_topics.py), its compact per-step channels
(values rounded to 6 decimals, read back against the estimates and the summary), and the file its own
writer (``mavhealth.sinks.mcap._file``) makes: valid indexed MCAP in every compression, message indexes
that point at their messages, and a cut file that keeps its finished chunks."""

from __future__ import annotations

import io
import json
import math
import os
import random
import struct
import subprocess
import sys
from pathlib import Path

import lz4.frame
import pytest
import zstandard
from mcap.reader import make_reader
from test_sinks import foxglove_parse_errors, make_estimate, read_mcap, schema_errors

from mavhealth.errors import ConfigError
from mavhealth.events import Alert, Estimate, InputMessage
from mavhealth.ingest.decode import USED
from mavhealth.recover import recover
from mavhealth.sinks import McapSink
from mavhealth.sinks.mcap import STATE_FIELDS
from mavhealth.sinks.mcap.schemas import RECORD_MODES, USED_INPUTS

REPO = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(REPO), "MAVLINK20": "1"}

# used inputs (MAVLink) and types mavhealth makes no record of
MIXED_INPUTS = [
    InputMessage(1.0, "ATTITUDE", {"time_boot_ms": 1000, "roll": 0.01, "pitch": -0.02, "yaw": 1.5}),
    InputMessage(1.0, "SERVO_OUTPUT_RAW", {"time_usec": 1_000_000, "servo1_raw": 1500}),
    InputMessage(1.0, "HEARTBEAT", {"type": 2, "autopilot": 3, "base_mode": 129}),
    InputMessage(1.1, "STATUSTEXT", {"severity": 6, "text": "hello"}),
    InputMessage(1.1, "DEBUG_FLOAT_ARRAY", {"array_id": 1, "data": [0.5, 1.5]}),
    InputMessage(1.2, "ATTITUDE", {"time_boot_ms": 1200, "roll": 0.011, "pitch": -0.021, "yaw": 1.51}),
]


def _mavlink_topics(r: dict) -> set[str]:
    return {t for t in r["topics"] if t.startswith("/mavlink/")}


def _write(record: str | None, items, **kw) -> io.BytesIO:
    buf = io.BytesIO()
    args = {} if record is None else {"record": record}
    with McapSink(buf, 4, **args, **kw) as sink:
        for item in items:
            if isinstance(item, Estimate):
                sink.estimate(item)
            else:
                sink.message(item)
    return buf


# -- the record setting ---------------------------------------------------------------------------------

def test_the_default_records_no_input_and_says_so():
    r = read_mcap(_write(None, [make_estimate(i) for i in range(60)] + MIXED_INPUTS))
    assert _mavlink_topics(r) == set()
    assert set(r["topics"]) == {"/mavhealth/loe", "/mavhealth/state", "/mavhealth/alert"}
    assert r["counts"] == {"/mavhealth/loe": 60, "/mavhealth/state": 60}
    assert r["metadata"]["mavhealth"]["record"] == "none"
    assert r["metadata"]["mavhealth.counts"]["mavlink_channels"] == "0"


def test_used_records_exactly_the_inputs_mavhealth_uses():
    r = read_mcap(_write("used", MIXED_INPUTS))
    assert _mavlink_topics(r) == {"/mavlink/ATTITUDE", "/mavlink/SERVO_OUTPUT_RAW", "/mavlink/HEARTBEAT"}
    assert r["counts"]["/mavlink/ATTITUDE"] == 2
    assert [m["roll"] for _, _, m in r["messages"]["/mavlink/ATTITUDE"]] == [0.01, 0.011]
    assert r["metadata"]["mavhealth"]["record"] == "used"


def test_all_records_every_message_type_unrounded():
    r = read_mcap(_write("all", MIXED_INPUTS))
    assert _mavlink_topics(r) == {"/mavlink/" + m.name for m in MIXED_INPUTS}
    assert sum(n for t, n in r["counts"].items() if t.startswith("/mavlink/")) == len(MIXED_INPUTS)
    att = [m for m in MIXED_INPUTS if m.name == "ATTITUDE"]
    got = [m for _, _, m in r["messages"]["/mavlink/ATTITUDE"]]
    assert [{k: v for k, v in g.items() if k != "timestamp"} for g in got] == [m.fields for m in att]
    raw = 0.1234567891234  # an input is never rounded
    r = read_mcap(_write("all", [InputMessage(1.0, "X", {"v": raw})]))
    assert r["messages"]["/mavlink/X"][0][2]["v"] == raw


def test_used_inputs_cover_every_mavlink_type_the_decoder_makes_records_of():
    assert USED <= USED_INPUTS


def test_the_record_setting_is_checked():
    assert RECORD_MODES == ("none", "used", "all")
    with pytest.raises(ConfigError, match="record"):
        McapSink(io.BytesIO(), 4, record="everything")
    with pytest.raises(ConfigError, match="compression"):
        McapSink(io.BytesIO(), 4, compression="gzip")


def test_a_message_name_that_is_not_a_string_is_left_out_under_used_and_none():
    for record in ("none", "used"):
        r = read_mcap(_write(record, [InputMessage(1.0, ["ATTITUDE"], {"roll": 0.1})]))  # unhashable
        assert _mavlink_topics(r) == set()


# -- compact per-step channels ------------------------------------------------------------------------

def test_the_fast_and_the_json_paths_round_alike():
    """'%.6f' (the printf path: every motor judged, all finite) and round(v, 6) (the json path: a motor
    not judged) give the same numbers, for values of every scale."""
    rng = random.Random(7)
    values = [rng.uniform(-1, 1) * 10.0 ** rng.randint(-9, 4) for _ in range(400)] + [0.0, -0.0, 5e-7, -5e-7]
    items = []
    for k in range(0, len(values) - 4, 4):
        v = tuple(values[k:k + 4])
        for nan_motor in (False, True):
            loe = (math.nan, *v[1:]) if nan_motor else v
            items.append(Estimate(1.0 + len(items) * 0.01, loe, v, v[0], "airborne", v * 3, v[1]))
    r = read_mcap(_write(None, items))
    loe = [m for _, _, m in r["messages"]["/mavhealth/loe"]]
    state = [m for _, _, m in r["messages"]["/mavhealth/state"]]
    assert len(loe) == len(items)
    for msg, st, e in zip(loe, state, items, strict=True):
        judged = [i for i in range(4) if math.isfinite(e.loe[i])]
        assert [msg[f"loe{i + 1}"] for i in judged] == [round(e.loe[i], 6) for i in judged]
        assert [msg[f"loe{i + 1}_std"] for i in judged] == [round(e.loe_std[i], 6) for i in judged]
        assert msg["adapt"] == round(e.adapt, 6) and msg["nis"] == round(e.nis, 6)
        assert [st[f] for f in STATE_FIELDS] == [round(x, 6) for x in e.state]


def test_messages_are_compact_json():
    buf = _write(None, [make_estimate(60)])
    buf.seek(0)
    for _, _, m in make_reader(buf).iter_messages():
        assert b": " not in m.data and b", " not in m.data and b"\n" not in m.data
        assert len(m.data) < 800


# -- a short simulated flight -----------------------------------------------------------------------------

class _Capture:
    """Everything a run hands its sinks, in order."""

    def __init__(self):
        self.items: list = []

    def estimate(self, e):
        self.items.append(("estimate", e))

    def alert(self, a):
        self.items.append(("alert", a))

    def notice(self, n):
        self.items.append(("notice", n))

    def message(self, m):
        self.items.append(("message", m))

    def close(self, summary=None):
        self.summary = summary


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    """A 30 s simulator flight replayed once; what it handed its sinks and its summary."""
    from mavhealth.ingest.sources import TlogSource
    from mavhealth.pipeline import HealthMonitor
    from mavhealth.runner import run

    tlog = tmp_path_factory.mktemp("rec") / "sim30.tlog"
    subprocess.run([sys.executable, "-m", "sitl_stub", "--fast", "--tlog", str(tlog), "--duration", "30",
                    "--fault", "2:step:0.3@15", "-q"], cwd=REPO, env=ENV, check=True, timeout=120)
    capture = _Capture()
    summary = run(TlogSource(tlog), HealthMonitor(), lambda mon: [capture], str(tlog))
    return capture.items, summary


def _replay_into(path: Path, items, summary, **kw) -> Path:
    with McapSink(path, 4, **kw) as sink:
        for method, item in items:
            getattr(sink, method)(item)
        sink.close(summary)
    return path


def test_a_flight_reads_back_as_its_estimates_and_summary(flight, tmp_path):
    items, summary = flight
    r = read_mcap(_replay_into(tmp_path / "none.mcap", items, summary))
    estimates = [x for k, x in items if k == "estimate"]
    loe = [m for _, _, m in r["messages"]["/mavhealth/loe"]]
    state = [m for _, _, m in r["messages"]["/mavhealth/state"]]
    assert len(loe) == len(state) == len(estimates) == summary["estimates"] > 500
    judged_airborne = 0
    for msg, st, e in zip(loe, state, estimates, strict=True):
        assert msg["gate"] == e.gate and msg["basis"] == e.basis
        for i in range(4):
            if msg[f"loe{i + 1}_judged"]:
                assert msg[f"loe{i + 1}"] == round(e.loe[i], 6)
                assert msg[f"loe{i + 1}_std"] == round(e.loe_std[i], 6)
                judged_airborne += e.gate == "airborne"
            assert msg[f"loe{i + 1}_step"] == round((e.loe_step or e.loe)[i], 6)
        assert [st[f] for f in STATE_FIELDS] == [round(x, 6) for x in e.state]
    assert judged_airborne > 1000
    t = [m["timestamp"]["sec"] + 1e-9 * m["timestamp"]["nsec"] for m in loe]
    assert round(t[0], 4) == summary["t_start_s"] and round(t[-1], 4) == summary["t_end_s"]
    for i, motor in enumerate(summary["motors"], 1):  # the summary's 4 decimals, from the same estimates
        judged = [m[f"loe{i}"] for m in loe if m["gate"] == "airborne" and m[f"loe{i}_judged"]]
        assert abs(max(judged) - motor["loe_max"]) <= 5e-5 + 1e-6
        if motor["loe_final"] is not None:
            assert abs(loe[-1][f"loe{i}"] - motor["loe_final"]) <= 5e-5 + 1e-6
    assert summary["motors"][1]["loe_max"] > 0.15  # the fault on motor 2 shows in what was read back
    for topic, msgs in r["messages"].items():
        schema = json.loads(r["schemas"][topic].data)
        assert foxglove_parse_errors(schema) == [], topic
        assert all(schema_errors(m, schema) == [] for _, _, m in msgs), topic


def test_a_flight_without_its_inputs_is_smaller(flight, tmp_path):
    items, summary = flight
    paths = {record: _replay_into(tmp_path / f"{record}.mcap", items, summary, record=record)
             for record in RECORD_MODES}
    sizes = {record: p.stat().st_size for record, p in paths.items()}
    assert sizes["none"] < 0.7 * sizes["used"] and sizes["none"] < 0.7 * sizes["all"]
    inputs = {m.name for k, m in items if k == "message"}
    assert inputs and inputs <= USED_INPUTS  # the session hands the sink only what it made records of
    assert _mavlink_topics(read_mcap(paths["all"])) == {"/mavlink/" + n for n in inputs}
    assert _mavlink_topics(read_mcap(paths["used"])) == {"/mavlink/" + n for n in inputs}
    assert _mavlink_topics(read_mcap(paths["none"])) == set()


# -- the file -----------------------------------------------------------------------------------------

def _records(data: bytes, start: int = 8):
    """(opcode, offset, body) of every record of an MCAP data section from ``start``."""
    pos = start
    while pos + 9 <= len(data):
        opcode, length = struct.unpack_from("<BQ", data, pos)
        yield opcode, pos, data[pos + 9:pos + 9 + length]
        pos += 9 + length


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "zstd":
        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        return lz4.frame.decompress(data)
    return data


@pytest.mark.parametrize("compression", ["zstd", "lz4", ""])
def test_every_compression_reads_back_with_message_indexes_that_point_at_their_messages(compression):
    items = [make_estimate(i % 300) for i in range(700)] + MIXED_INPUTS
    buf = _write("all", items, compression=compression, flush_every_s=None, flush_every_log_s=2.0)
    r = read_mcap(buf)
    assert r["counts"]["/mavhealth/loe"] == 700 and len(r["messages"]["/mavhealth/loe"]) == 700
    data = buf.getvalue()
    buf.seek(0)
    summary = make_reader(buf).get_summary()
    assert len(summary.chunk_indexes) > 3 and {c.compression for c in summary.chunk_indexes} == {compression}
    assert summary.statistics.chunk_count == len(summary.chunk_indexes)
    assert summary.statistics.message_count == sum(r["counts"].values())
    indexed = 0
    for ci in summary.chunk_indexes:
        opcode, pos, body = next(_records(data, ci.chunk_start_offset))
        assert opcode == 0x06 and 9 + len(body) == ci.chunk_length
        start, end, size, crc, clen = struct.unpack_from("<QQQII", body)
        assert (start, end) == (ci.message_start_time, ci.message_end_time)
        records = _decompress(compression, body[40 + clen:], size)
        assert len(records) == size == ci.uncompressed_size
        for channel_id, offset in ci.message_index_offsets.items():
            opcode, _, index = next(_records(data, offset))
            assert opcode == 0x07
            ch, n = struct.unpack_from("<HI", index)
            assert ch == channel_id and n % 16 == 0
            for k in range(n // 16):
                log_time, at = struct.unpack_from("<QQ", index, 6 + 16 * k)
                op, _, msg = next(_records(records, at))
                assert op == 0x05 and struct.unpack_from("<HIQ", msg) == (channel_id, 0, log_time)
                assert start <= log_time <= end
                indexed += 1
    assert indexed == summary.statistics.message_count


def test_a_cut_file_keeps_its_finished_chunks(tmp_path):
    """A kill leaves what was flushed: ``mavhealth recover`` gets every message of the finished chunks."""
    path = tmp_path / "live.mcap"
    sink = McapSink(path, 4, flush_every_s=None, flush_every_log_s=None)
    for i in range(120):
        sink.estimate(make_estimate(i))
    sink.alert(Alert(12.0, 1, "warning", 0.3, "M1 WARN"))
    sink.flush()
    cut = path.read_bytes()
    for i in range(120, 200):  # in the chunk in progress: lost to the kill
        sink.estimate(make_estimate(i))
    sink.close()
    (tmp_path / "cut.mcap").write_bytes(cut)
    out = recover(tmp_path / "cut.mcap", tmp_path / "rec.mcap", tmp_path / "rec.summary.json")
    assert out.messages == 2 * 120 + 1
    r = read_mcap(tmp_path / "rec.mcap")
    assert r["counts"] == {"/mavhealth/loe": 120, "/mavhealth/state": 120, "/mavhealth/alert": 1}
    assert read_mcap(path)["counts"]["/mavhealth/loe"] == 200


def test_replay_records_its_inputs_only_when_asked(tmp_path):
    """`mavhealth replay --record used` copies the inputs into the MCAP; by default the session makes no
    input message at all (the tlog has them)."""
    from mavhealth.cli import main

    tlog = tmp_path / "sim25.tlog"
    subprocess.run([sys.executable, "-m", "sitl_stub", "--fast", "--tlog", str(tlog), "--duration", "25",
                    "-q"], cwd=REPO, env=ENV, check=True, timeout=120)
    assert main(["replay", str(tlog), "--mcap", str(tmp_path / "none.mcap")]) == 0
    assert main(["replay", str(tlog), "--mcap", str(tmp_path / "used.mcap"), "--record", "used"]) == 0
    none, used = read_mcap(tmp_path / "none.mcap"), read_mcap(tmp_path / "used.mcap")
    assert _mavlink_topics(none) == set()
    assert {"/mavlink/ATTITUDE", "/mavlink/SERVO_OUTPUT_RAW", "/mavlink/HEARTBEAT"} <= _mavlink_topics(used)
    assert none["messages"]["/mavhealth/loe"] == used["messages"]["/mavhealth/loe"]
