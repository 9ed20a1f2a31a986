"""A baseline file is untrusted input: what it can make the reader do is bounded (size, nesting), odd but
harmless encodings are read (a byte-order mark), and implausible values are refused naming the field —
always one InputError line, never a traceback."""

import json
from pathlib import Path

import pytest

from mavhealth.cli import main
from mavhealth.errors import InputError
from mavhealth.identity import VehicleIdentity
from mavhealth.runner import read_baseline
from mavhealth.steady import MAX_BASELINE_BYTES, Baseline, parse_baseline_json

BENCH = Path(__file__).resolve().parents[1] / "bench" / "results" / "real_logs.json"
GOOD = Baseline((0.1, -0.2, 0.0, 0.05), (0.03, 0.02, 0.02, 0.04), 400, "healthy.bin", "from-log", 10.0,
                VehicleIdentity(autopilot=3, profile="from-log", motors=4, frame=(("FRAME_CLASS", 1.0),)))


def _never():
    pytest.fail("a baseline file is not measured as a log")


def _read(path):
    return read_baseline(path, _never)


def _refused(path, *words):
    with pytest.raises(InputError) as err:
        _read(path)
    text = str(err.value)
    assert "\n" not in text and str(path) in text, text
    for w in words:
        assert w in text, text
    return text


def test_a_deeply_nested_file_is_refused_in_one_line_before_parsing(tmp_path):
    deep = tmp_path / "deep.json"
    deep.write_text('{"loe": ' + "[" * 100_000 + "]" * 100_000 + "}")
    _refused(deep, "nested", "100001 levels", "16")
    # brackets inside strings are not nesting
    ok = tmp_path / "brackets.json"
    ok.write_text(json.dumps({**GOOD.to_json(), "source": "[" * 5000 + '{"\\"'}))
    assert _read(ok).source.startswith("[[[")
    assert parse_baseline_json(b'{"a": [[{"b": "]]]]"}]]}') == {"a": [[{"b": "]]]]"}]]}


def test_a_file_larger_than_the_limit_is_refused_before_it_is_read(tmp_path):
    big = tmp_path / "big.json"
    big.write_text(json.dumps({**GOOD.to_json(), "source": "x" * (MAX_BASELINE_BYTES + 10)}))
    _refused(big, "bytes, more than the 1048576")
    with pytest.raises(InputError, match="more than the 1048576"):
        parse_baseline_json(b" " * (MAX_BASELINE_BYTES + 1), "b.json")


def test_a_byte_order_mark_and_leading_blanks_are_read(tmp_path):
    bom = tmp_path / "bom.json"
    bom.write_bytes(b"\xef\xbb\xbf" + json.dumps(GOOD.to_json()).encode())
    assert _read(bom) == GOOD
    # recognised by its content too, whatever its name
    blanks = tmp_path / "healthy.baseline"
    blanks.write_bytes(b"\xef\xbb\xbf\r\n  " + json.dumps(GOOD.to_json()).encode())
    assert _read(blanks) == GOOD


def test_an_empty_file_is_named_empty(tmp_path):
    for name, data in (("empty.json", b""), ("empty.tlog", b""), ("blank.json", b"\n \n"),
                       ("blank", b" " * 100), ("bom.json", b"\xef\xbb\xbf")):
        path = tmp_path / name
        path.write_bytes(data)
        _refused(path, "empty")


def test_what_is_not_a_utf8_json_file_is_one_line(tmp_path):
    for name, data, words in (("latin1.json", '{"source": "é"}'.encode("latin-1"), "not UTF-8"),
                              ("utf16.json", "{}".encode("utf-16"), "UTF-16"),
                              ("cut.json", json.dumps(GOOD.to_json()).encode()[:-5], "not a readable"),
                              ("digits.json", b'{"windows": ' + b"9" * 5000 + b"}", "not a readable"),
                              ("list.json", b"[1, 2]", "mavhealth_baseline")):
        path = tmp_path / name
        path.write_bytes(data)
        _refused(path, words)


@pytest.mark.parametrize(("field", "value", "words"), [
    ("loe", [0.999999, 0.0, 0.0, 0.0], "loe[0] (motor 1): expected a healthy flight's steady raw LOE, "
                                       "in [-0.5, 0.5]"),
    ("loe", [0.0, 0.0, 0.51, 0.0], "loe[2] (motor 3)"),
    ("loe", [0.0, -0.7, 0.0, 0.0], "loe[1] (motor 2)"),
    ("sigma", [0.05, 0.05, 0.05, 5.0], "sigma[3] (motor 4): expected at most 0.5"),
])
def test_implausible_values_are_refused_naming_the_field_expected_and_got(tmp_path, field, value, words):
    path = tmp_path / "b.json"
    path.write_text(json.dumps({**GOOD.to_json(), field: value}))
    text = _refused(path, words, "effectiveness" if field == "loe" else "warned")
    assert f"got {value[[i for i, v in enumerate(value) if v not in (0.0, 0.05)][0]]!r}" in text


def test_the_real_healthy_flights_baselines_are_plausible():
    rows = json.loads(BENCH.read_text())["rows"]
    bases = [r["baseline"] for r in rows if r.get("baseline")]
    assert bases
    for base in bases:
        b = Baseline.from_json({"mavhealth_baseline": 2, "window_s": 10.0, **base}, "bench")
        assert b.loe == tuple(base["loe"])
    edge = {**GOOD.to_json(), "loe": [0.5, -0.5, 0.0, 0.3], "sigma": [0.5, 0.02, 0.02, 0.02]}
    assert Baseline.from_json(edge, "edge.json").loe == (0.5, -0.5, 0.0, 0.3)


@pytest.mark.parametrize("kind", ["deep", "empty", "loe"])
def test_the_cli_says_one_line_and_exits_2(tmp_path, capsys, kind):
    path = tmp_path / f"{kind}.json"
    path.write_text({"deep": "[" * 100_000, "empty": "",
                     "loe": json.dumps({**GOOD.to_json(), "loe": [0.999999, 0, 0, 0]})}[kind])
    rc = main(["replay", str(tmp_path / "flight.tlog"), "--baseline", str(path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and str(path) in err[0] and "Traceback" not in err[0]


def test_a_log_with_no_autopilot_is_refused_naming_what_it_lacks(tmp_path, capsys):
    """ATTITUDE only, no HEARTBEAT: the baseline says the log has no autopilot, not how baselines work."""
    import struct

    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    path = tmp_path / "attitude_only.tlog"
    with open(path, "wb") as f:
        for i in range(300):
            pkt = mav.attitude_encode(i * 20, 0.01, 0.02, 0.0, 0.0, 0.0, 0.0).pack(mav)
            f.write(struct.pack(">Q", 1_700_000_000_000_000 + i * 20_000) + pkt)
    assert main(["baseline", str(path), "--logs", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no baseline can be measured" in err
    assert "no HEARTBEAT from an autopilot" in err
    assert "steady basis" not in err
    assert not list(tmp_path.glob("*.baseline.json"))
