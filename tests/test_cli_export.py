"""``mavhealth export``: a run's MCAP as CSV (one file per topic) or JSON lines. Round trips: every row
equals the message the MCAP holds (read back with mcap's own indexed reader), the counts match; a cut
MCAP exports what is readable, says where it stopped, exits 2."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader

from mavhealth.cli import main
from mavhealth.cli.export import export_csv, flatten

REPO = Path(__file__).resolve().parents[1]
HEALTH = ("/mavhealth/loe", "/mavhealth/state", "/mavhealth/alert")


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> dict:
    """A 40 s simulator flight with a fault, replayed with the input messages recorded (--record used)."""
    d = tmp_path_factory.mktemp("export")
    tlog = d / "flight.tlog"
    subprocess.run([sys.executable, "-m", "sitl_stub", "--fast", "--tlog", str(tlog), "--mission",
                    "takeoff-hover-land", "--duration", "40", "--fault", "2:step:0.5@25", "--seed", "4",
                    "-q"],
                   cwd=REPO, check=True, timeout=60)
    assert main(["replay", str(tlog), "--logs", str(d), "--record", "used"]) in (0, 1)
    return {"dir": d, "mcap": d / "flight.mcap"}


def _mcap_messages(mcap: Path) -> dict[str, list[tuple[int, dict]]]:
    """Every message by topic, through mcap's indexed reader (not the linear one export uses)."""
    out: dict[str, list] = {}
    with open(mcap, "rb") as f:
        for _, ch, m in make_reader(f).iter_messages(log_time_order=False):
            out.setdefault(ch.topic, []).append((m.log_time, json.loads(m.data)))
    return out


def _same(cell: str, value) -> bool:
    if value is None:
        return cell == ""
    if isinstance(value, bool):
        return cell == str(value)
    if isinstance(value, (int, float)):
        return float(cell) == value
    return cell == value


def test_csv_round_trip_one_file_per_health_topic(run, tmp_path, capsys):
    held = _mcap_messages(run["mcap"])
    assert main(["export", str(run["mcap"]), "--csv", "-o", str(tmp_path / "x.csv")]) == 0
    out = capsys.readouterr().out
    for topic in HEALTH:
        path = tmp_path / f"x.{topic.strip('/').replace('/', '_')}.csv"
        assert f"wrote {path} ({len(held[topic])} row" in out
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
        assert len(rows) == len(held[topic]) > 0
        for row, (ns, data) in zip(rows, held[topic], strict=True):
            assert float(row["timestamp"]) == ns / 1e9
            flat = flatten(data)
            assert set(flat) <= set(row), f"{topic}: fields missing from the CSV header"
            for key, cell in row.items():
                if key != "timestamp":
                    assert _same(cell, flat.get(key)), (topic, key, cell, flat.get(key))
    # by default only the health topics: the recorded inputs are there, but not exported
    assert any(t.startswith("/mavlink/") for t in held)
    assert not list(tmp_path.glob("x.mavlink_*.csv"))


def test_csv_header_follows_the_schema_and_a_motor_not_judged_is_an_empty_cell(run, tmp_path):
    export_csv(run["mcap"], str(tmp_path / "loe.csv"), ["/mavhealth/loe"])
    with open(tmp_path / "loe.csv", newline="") as f:
        reader = csv.reader(f)
        header = next(reader)
        first = next(reader)
    assert header[:5] == ["timestamp", "loe1", "loe2", "loe3", "loe4"]
    row = dict(zip(header, first, strict=True))
    assert row["gate"] == "disarmed" and row["loe1"] == "" and row["loe1_judged"] == "False"
    assert row["loe1_not_judged"]


def test_jsonl_round_trip_to_stdout(run, capsys):
    held = _mcap_messages(run["mcap"])
    assert main(["export", str(run["mcap"]), "--jsonl", "-o", "-"]) == 0
    lines = capsys.readouterr().out.splitlines()
    got: dict[str, list] = {}
    for line in lines:
        obj = json.loads(line)
        got.setdefault(obj.pop("topic"), []).append(obj)
    assert sorted(got) == sorted(HEALTH)
    for topic in HEALTH:
        assert len(got[topic]) == len(held[topic])
        for obj, (ns, data) in zip(got[topic], held[topic], strict=True):
            assert obj.pop("timestamp") == ns / 1e9
            assert obj == {k: v for k, v in data.items() if k != "timestamp"}


def test_topic_wildcards_export_the_recorded_inputs(run, tmp_path, capsys):
    held = _mcap_messages(run["mcap"])
    out = tmp_path / "in.jsonl"
    assert main(["export", str(run["mcap"]), "--jsonl", "-o", str(out), "--topic", "/mavlink/*"]) == 0
    topics = [json.loads(line)["topic"] for line in out.read_text().splitlines()]
    mavlink = {t: len(v) for t, v in held.items() if t.startswith("/mavlink/")}
    assert "/mavlink/ATTITUDE" in mavlink
    assert {t: topics.count(t) for t in set(topics)} == mavlink


def test_csv_of_one_topic_to_stdout_and_of_several_refused(run, capsys):
    assert main(["export", str(run["mcap"]), "--csv", "-o", "-", "--topic", "/mavhealth/alert"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "timestamp,level,message,name,file,line"
    assert len(out) - 1 == len(_mcap_messages(run["mcap"])["/mavhealth/alert"])
    assert main(["export", str(run["mcap"]), "--csv", "-o", "-"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "one topic" in err and "--topic" in err


def test_default_outputs_are_beside_the_mcap(run, capsys):
    assert main(["export", str(run["mcap"]), "--jsonl"]) == 0
    assert (run["dir"] / "flight.jsonl").is_file()
    assert main(["export", str(run["mcap"]), "--csv"]) == 0
    assert (run["dir"] / "flight.mavhealth_loe.csv").is_file()


def test_a_cut_mcap_exports_what_is_readable_and_exits_2(run, tmp_path, capsys):
    full = tmp_path / "full.jsonl"
    assert main(["export", str(run["mcap"]), "--jsonl", "-o", str(full)]) == 0
    cut = tmp_path / "cut.mcap"
    data = run["mcap"].read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    part = tmp_path / "part.jsonl"
    assert main(["export", str(cut), "--jsonl", "-o", str(part)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cut short" in err and "t = " in err
    got, want = part.read_text().splitlines(), full.read_text().splitlines()
    assert 0 < len(got) < len(want)
    assert got == want[: len(got)], "what is exported of a cut file is the start of the whole export"


def test_a_corrupt_chunk_stops_the_export_there(run, tmp_path, capsys):
    with open(run["mcap"], "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    chunk = chunks[len(chunks) // 2]  # bytes in the middle of a chunk's data: its CRC no longer matches
    middle = chunk.chunk_start_offset + chunk.chunk_length // 2
    data = bytearray(run["mcap"].read_bytes())
    data[middle: middle + 16] = bytes(b ^ 0xFF for b in data[middle: middle + 16])
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    out = tmp_path / "l.csv"
    assert main(["export", str(bad), "--csv", "--topic", "/mavhealth/loe", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "reading stopped at byte" in err
    rows = (tmp_path / "l.csv").read_text().splitlines()
    assert 1 < len(rows) < len(_mcap_messages(run["mcap"])["/mavhealth/loe"])


def _other_mcap(path: Path) -> Path:
    from mcap.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        schema = w.register_schema("x", "jsonschema", b'{"type":"object"}')
        channel = w.register_channel("/other", "json", schema)
        w.add_message(channel, 1, b'{"a":1}', 1)
        w.finish()
    return path


@pytest.mark.parametrize("make, expected", [
    (lambda d: d / "missing.mcap", "no such file"),
    (lambda d: d, "is a directory"),
    (lambda d: (d / "x.tlog").write_bytes(b"\xfe\x09" * 50) and d / "x.tlog", "not an MCAP file"),
    (lambda d: _other_mcap(d / "other.mcap"), "no mavhealth health topics"),
])
@pytest.mark.parametrize("fmt", ["--csv", "--jsonl"])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, make, expected, fmt):
    path = make(tmp_path)
    assert main(["export", str(path), fmt, "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("mavhealth: ") and err.count("\n") == 1 and expected in err
    assert not (tmp_path / "out").exists() and not list(tmp_path.glob("out.*"))
