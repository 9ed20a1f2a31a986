"""Golden tests: each input in tests/golden/ replayed must give exactly its stored summary.

The inputs (a simulator tlog with a motor fault, a slice of a real DataFlash log, a real ULog reduced
to the topics a ULog reader needs) and the expected ``<name>.summary.json`` are written by
``tests/golden/regenerate.py`` (see tests/golden/README.md). A difference is a change of what
mavhealth reports: intended, regenerate and review the diff; not intended, a regression.

Only the fields that differ from run to run are normalised, by the script's own ``normalise`` (the
log path in ``source`` is kept as its file name); everything else — verdicts, per-motor LOE and
intervals, alerts with their times and texts, notes, input counts — is compared exactly.
"""

import hashlib
import importlib.util
import json
from pathlib import Path

import pytest
from conftest import REAL_DATA

from mavhealth.cli import main

GOLDEN = Path(__file__).resolve().parent / "golden"
MANIFEST = json.loads((GOLDEN / "manifest.json").read_text())


def _regenerate_module():
    spec = importlib.util.spec_from_file_location("golden_regenerate", GOLDEN / "regenerate.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)  # no side effect at import: it only defines functions
    return mod


_regen = _regenerate_module()
normalise = _regen.normalise
# inputs derived from the real logs beside the repository at test time (their licences are not ours to
# re-distribute, so only the simulator's tlog is kept in tests/golden)
DERIVED = {"df_hover_25mm_cut.bin": lambda dst: _regen.slice_dataflash(
               REAL_DATA / _regen.DATAFLASH_SOURCE, dst, _regen.DATAFLASH_SECONDS),
           "ulog_rflymad_motor1.ulg": lambda dst: _regen.slim_ulog(
               REAL_DATA / _regen.ULOG_SOURCE, dst, _regen.ULOG_TOPICS)}


def _diff(expected, got, path="") -> list[str]:
    """Every leaf that differs, as ``path: expected … got …`` (lists compared item by item)."""
    if isinstance(expected, dict) and isinstance(got, dict):
        out = []
        for k in list(expected) + [k for k in got if k not in expected]:
            p = f"{path}.{k}" if path else str(k)
            if k not in got:
                out.append(f"{p}: missing (expected {expected[k]!r})")
            elif k not in expected:
                out.append(f"{p}: unexpected {got[k]!r}")
            else:
                out += _diff(expected[k], got[k], p)
        return out
    if isinstance(expected, list) and isinstance(got, list):
        out = []
        for i in range(max(len(expected), len(got))):
            p = f"{path}[{i}]"
            if i >= len(got):
                out.append(f"{p}: missing (expected {expected[i]!r})")
            elif i >= len(expected):
                out.append(f"{p}: unexpected {got[i]!r}")
            else:
                out += _diff(expected[i], got[i], p)
        return out
    if expected != got or type(expected) is not type(got):
        return [f"{path}: expected {expected!r}, got {got!r}"]
    return []


@pytest.mark.parametrize("name", sorted(MANIFEST))
def test_replay_matches_its_golden_summary(name, tmp_path, capsys):
    case = MANIFEST[name]
    inp = GOLDEN / case["input"]
    if case["input"] in DERIVED:
        if not REAL_DATA.is_dir():
            pytest.skip("../shared/data/real is not there")
        inp = tmp_path / case["input"]
        DERIVED[case["input"]](inp)
    assert hashlib.sha256(inp.read_bytes()).hexdigest() == case["sha256"], (
        f"{inp.name} is not the input its golden summary was made from (regenerate.py rebuilds both)")
    out = tmp_path / f"{name}.summary.json"
    rc = main(["replay", str(inp), "--mcap", str(tmp_path / f"{name}.mcap"), "--summary", str(out),
               *case["args"]])
    capsys.readouterr()
    got = normalise(json.loads(out.read_text()))
    expected = json.loads((GOLDEN / f"{name}.summary.json").read_text())
    diff = _diff(expected, got)
    assert not diff, (f"{name}: the summary differs from tests/golden/{name}.summary.json in "
                      f"{len(diff)} field(s):\n  " + "\n  ".join(diff[:60]))
    assert rc == case["exit_code"], f"{name}: exit code {rc}, expected {case['exit_code']}"
