"""The modules compiled with mypyc (mavhealth/_native.py) against their own Python source.

The compiled modules are the same source as the Python ones, compiled; what can differ is what mypyc
does differently from the interpreter (an annotation it enforces, an integer it boxes, a float it keeps
unboxed): so flights are replayed both ways, in fresh interpreters (``MAVHEALTH_NATIVE=python`` and
``=compiled``), and every event, the summary and every MCAP message must be the same. The build must
have compiled them (``pip install -e .`` does: ``make``); these tests fail, not skip, if it did not, so
that a broken build cannot pass unnoticed. Nothing here asserts on time.
"""

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import REAL_DATA
from tlogs import sim_tlog

import mavhealth
from mavhealth import _native

ROOT = Path(mavhealth.__file__).resolve().parent

# one replay in a fresh interpreter: a digest of what it gave, as JSON on stdout
DRIVER = r"""
import hashlib, json, os, sys, tempfile
from pathlib import Path
os.environ.setdefault("MAVLINK20", "1")
from threadpoolctl import threadpool_limits
threadpool_limits(1)
from mcap.reader import make_reader
from mavhealth import _native
from bench._common import comparable_summary
from mavhealth.ingest.sources import open_log
from mavhealth.monitor import HealthMonitor
from mavhealth.runner import run
from mavhealth.sinks import run_sinks

out = {}
for path in sys.argv[1:]:
    d = Path(tempfile.mkdtemp())
    events = []
    summary = run(open_log(path), HealthMonitor(), run_sinks(d / "x.mcap", d / "x.json", path), path,
                  on_event=lambda ev, m: events.append(repr(ev)))
    mcap = hashlib.sha256()
    n = 0
    with open(d / "x.mcap", "rb") as fh:
        for _schema, channel, msg in make_reader(fh).iter_messages():
            mcap.update(f"{channel.topic} {msg.log_time} ".encode() + msg.data)
            n += 1
    out[path] = {"events": events, "summary": repr(comparable_summary(summary)),
                 "mcap": [n, mcap.hexdigest()]}
out["_status"] = sorted(set(_native.status().values()))
print(json.dumps(out))
"""


def _replay(mode: str, paths: list[Path]) -> dict:
    env = {**os.environ, _native.ENV: mode}
    proc = subprocess.run([sys.executable, "-c", DRIVER, *map(str, paths)], capture_output=True, text=True,
                          env=env, cwd=ROOT.parent, timeout=600)  # cwd: the repository (bench)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout)


@pytest.fixture(scope="module")
def flights(tmp_path_factory) -> list[Path]:
    """Simulated flights unlike one another (a fault mid-flight, an anonymous airframe identified from
    its flight with a loss from take-off, a hexa losing a motor, a slow 10 Hz stream) and real logs of
    each reader (a Phoenix tlog, an ArduPilot DataFlash log of a motor cut, a PX4 ULog of a fault)."""
    paths = [
        sim_tlog(tmp_path_factory, "box_fault", "--mission", "box", "--duration", "40", "--seed", "21",
             "--fault", "2:step:0.3@20"),
        sim_tlog(tmp_path_factory, "anonymous", "--mission", "takeoff-hover-land", "--duration", "40",
             "--seed", "22", "--anonymous", "--airframe", "mass=1.2,arm=0.9", "--fault", "3:step:0.25@0"),
        sim_tlog(tmp_path_factory, "hexa", "--mission", "takeoff-hover-land", "--duration", "30", "--frame",
             "hexa", "--seed", "23", "--fault", "4:off@18"),
        sim_tlog(tmp_path_factory, "slow", "--mission", "takeoff-hover-land", "--duration", "30", "--seed",
                 "24", "--rates", "att=10,pos=10,servo=10", "--fault", "1:ramp:0.04@12:0.4"),
    ]
    real = [REAL_DATA / "phoenix" / "mission1_2018-09-17_16-44-06.tlog",
            REAL_DATA / "rrc_ftc" / "prototype" / "Hover_25_mm_cut_hover_25_mm_cut_hover_1.BIN",
            REAL_DATA / "rflymad" / "TestCase_1_1000000000.ulg"]
    return paths + [p for p in real if p.exists()]


def test_the_build_compiled_every_module_from_these_sources():
    built = ROOT / _native.BUILD_FILE
    assert built.exists(), "the compiled modules are not built: run `pip install -e .` (make)"
    recorded = json.loads(built.read_text())["modules"]
    assert set(recorded) == set(_native.MODULES)
    assert recorded == _native.source_hashes(), "compiled from other sources: rebuild (`pip install -e .`)"
    proc = subprocess.run([sys.executable, "-c", "import importlib, json\nfrom mavhealth import _native\n"
                           "for m in _native.MODULES: importlib.import_module(m)\n"
                           "print(json.dumps([_native.mode, _native.status()]))"],
                          capture_output=True, text=True, env={**os.environ, _native.ENV: "auto"},
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    mode, status = json.loads(proc.stdout)
    assert mode == "compiled"
    assert status == dict.fromkeys(_native.MODULES, "compiled")


def test_compiled_and_python_replays_give_the_same_events_summaries_and_mcap(flights):
    compiled = _replay("compiled", flights)
    python = _replay("python", flights)
    assert compiled.pop("_status") == ["compiled"]
    assert python.pop("_status") == ["python"]
    assert set(compiled) == set(python) == set(map(str, flights))
    for path in compiled:
        name = Path(path).name
        assert compiled[path]["events"], f"{name}: no events (the comparison would prove nothing)"
        assert compiled[path]["events"] == python[path]["events"], f"{name}: events differ"
        assert compiled[path]["summary"] == python[path]["summary"], f"{name}: summaries differ"
        assert compiled[path]["mcap"] == python[path]["mcap"], f"{name}: MCAP messages differ"


# ---- choosing ----------------------------------------------------------------------------------------
@pytest.fixture
def package(tmp_path, monkeypatch):
    """A copy of the modules' sources, to which _native looks for its build file."""
    for m in _native.MODULES:
        dst = _native.source_path(m, tmp_path)
        dst.parent.mkdir(parents=True, exist_ok=True)
        dst.write_bytes(_native.source_path(m).read_bytes())
    monkeypatch.setattr(_native, "_PACKAGE_DIR", tmp_path)
    return tmp_path


def _record(root: Path, hashes: dict) -> None:
    (root / _native.BUILD_FILE).write_text(json.dumps({"modules": hashes}))


def test_no_build_runs_the_source(package):
    assert _native._decide("auto", _native._built()) == ("python", "this install has no compiled modules")


def test_a_build_of_these_sources_runs_compiled(package):
    _record(package, _native.source_hashes(package))
    assert _native._decide("auto", _native._built())[0] == "compiled"
    assert _native._decide("python", _native._built()) == ("python", f"{_native.ENV}=python")


def test_a_source_edited_after_the_build_runs_every_module_from_source(package):
    _record(package, _native.source_hashes(package))
    edited = _native.source_path("mavhealth.judge.policy", package)
    edited.write_text(edited.read_text() + "\n# edited\n")
    mode, reason = _native._decide("auto", _native._built())
    assert mode == "python"
    assert "judge.policy changed" in reason and "pip install -e ." in reason


def test_an_unreadable_build_file_runs_the_source_and_says_so_once(package, caplog, monkeypatch):
    (package / _native.BUILD_FILE).write_text("{not json")
    monkeypatch.setattr(sys, "meta_path", list(sys.meta_path))  # select() adds its finder
    monkeypatch.setattr(_native, "mode", _native.mode)
    monkeypatch.setattr(_native, "reason", _native.reason)
    monkeypatch.setenv(_native.ENV, "auto")
    _native.select()
    assert (_native.mode, _native.reason) == ("python", "this install has no compiled modules")
    assert [r.getMessage() for r in caplog.records if _native.BUILD_FILE in r.getMessage()] == \
        [f"{_native.BUILD_FILE}: unreadable (Expecting property name enclosed in double quotes: line 1 "
         "column 2 (char 1)): running the Python source"]


def test_bad_or_unmet_choices_are_errors_naming_the_variable(monkeypatch, package):
    monkeypatch.setattr(sys, "meta_path", list(sys.meta_path))  # select() may add its finder
    monkeypatch.setattr(_native, "mode", _native.mode)
    monkeypatch.setattr(_native, "reason", _native.reason)
    monkeypatch.setenv(_native.ENV, "fast")
    with pytest.raises(ValueError, match=r"MAVHEALTH_NATIVE='fast': expected one of auto, compiled, python"):
        _native.select()
    monkeypatch.setenv(_native.ENV, "compiled")  # the copy has no build file
    with pytest.raises(ImportError, match="MAVHEALTH_NATIVE=compiled: cannot run the compiled modules: this "
                                          "install has no compiled modules"):
        _native.select()


def test_setup_reads_the_module_list_and_hashes_as_the_package_has_them():
    setup = (ROOT.parent / "setup.py").read_text()
    namespace: dict = {"__file__": str(ROOT.parent / "setup.py")}
    tree = ast.parse(setup)  # its definitions, without the call to setup()
    names = ("HERE", "NATIVE", "SHARED_LIB")
    keep = [n for n in tree.body if isinstance(n, ast.Import | ast.ImportFrom)
            or (isinstance(n, ast.Assign) and any(getattr(t, "id", "") in names for t in n.targets))
            or (isinstance(n, ast.FunctionDef) and n.name == "_native")]
    exec(compile(ast.Module(keep, []), "setup.py", "exec"), namespace)  # noqa: S102 - the project's own file
    native = namespace["NATIVE"]
    assert (native.MODULES, native.GROUP, native.BUILD_FILE) == (_native.MODULES, _native.GROUP,
                                                                 _native.BUILD_FILE)
    assert native.source_hashes() == _native.source_hashes()  # what the build records, the import checks
    assert namespace["SHARED_LIB"] == "mavhealth._compiled__mypyc"
    assert all(_native.source_path(m).is_file() for m in _native.MODULES)
