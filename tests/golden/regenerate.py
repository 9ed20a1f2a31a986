"""Rebuilds the golden inputs of tests/test_golden.py and writes their expected summaries.

Run it from the root of the checkout whose code is to be the reference (its ``mavhealth/`` and
``sitl_stub/`` are imported from the current directory, not from wherever the venv's editable install
points)::

    python tests/golden/regenerate.py                       # inputs + expected summaries, into tests/golden
    python tests/golden/regenerate.py --summaries-only      # keep the inputs, rewrite the summaries

Only when a change of what mavhealth reports is intended; review the diff of the ``*.summary.json``.

What it does, per golden case (:data:`CASES`):

1. builds the input (unless ``--summaries-only``): the simulator's tlog; a time slice of a real
   DataFlash log (:func:`slice_dataflash`); a real ULog rewritten with pyulog's writer keeping only the
   topics a ULog reader of a motor-health monitor needs (:func:`slim_ulog`). The real logs are read from
   ``--real`` (default ``../shared/data/real`` beside the repository) and checked against the sha256 of
   their line in its PROVENANCE.tsv, which is copied to ``PROVENANCE.tsv`` here;
2. replays it with ``mavhealth.cli.main(["replay", INPUT, "--mcap", …, "--summary", …])`` (default
   vehicle handling: recognised from the stream / built from the log) and writes the summary, with the
   run-to-run fields normalised (:func:`normalise`), as ``<name>.summary.json``;
3. writes ``manifest.json``: each case's input file, its sha256 and size, the replay's extra arguments
   and its exit code, which the test reads.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent


# ---- what the golden cases are ------------------------------------------------------------------------
SIM_ARGS = ["--fast", "-q", "--mission", "takeoff-hover-land", "--duration", "30",
            "--fault", "1:step:0.4@18", "--seed", "7"]
DATAFLASH_SOURCE = "rrc_ftc/prototype/Hover_25_mm_cut_hover_25_mm_cut_hover_1.BIN"
DATAFLASH_SECONDS = 55.0  # log time kept from the log's first timestamp on
ULOG_SOURCE = "rflymad/TestCase_1_1000000000.ulg"
# the topics kept in the ULog: those mavhealth.ingest.ulog reads (TOPICS and GYRO_FALLBACK there, as of
# this writing), fixed here so that the input does not change with the code
ULOG_TOPICS = ("vehicle_attitude", "vehicle_angular_velocity", "vehicle_local_position", "actuator_outputs",
               "actuator_motors", "vehicle_status", "actuator_armed", "vehicle_land_detected",
               "battery_status", "rfly_ctrl_lxl", "vehicle_command", "sensor_combined")

CASES = {  # name -> input file (in this folder), extra replay arguments
    "sim_fault": {"input": "sim_fault.tlog", "args": []},
    "df_hover_25mm_cut": {"input": "df_hover_25mm_cut.bin", "args": []},
    "ulog_rflymad_motor1": {"input": "ulog_rflymad_motor1.ulg", "args": []},
}

# ---- fields that legitimately differ from run to run ----------------------------------------------------
# "source" is the log path as given on the command line (absolute in the test's tmp run, relative
# here): kept as its file name. Output errors name the output paths: also kept as file names. Nothing
# else in the summary depends on the machine, the clock or the version (no wall time, no version field).


def normalise(summary: dict) -> dict:
    """The summary with its run-to-run fields made comparable (a new dict; see above)."""
    s = json.loads(json.dumps(summary))
    if isinstance(s.get("source"), str):
        s["source"] = Path(s["source"]).name
    if isinstance(s.get("baseline"), dict) and isinstance(s["baseline"].get("source"), str):
        s["baseline"]["source"] = Path(s["baseline"]["source"]).name
    for e in s.get("output_errors") or []:
        if isinstance(e, dict) and isinstance(e.get("path"), str):
            e["path"] = Path(e["path"]).name
    return s


def replay(input_path: Path, extra_args: list[str], workdir: Path) -> tuple[int, dict]:
    """``mavhealth replay`` of ``input_path`` into ``workdir``: (exit code, normalised summary)."""
    from mavhealth.cli import main

    mcap, summary = workdir / "out.mcap", workdir / "out.summary.json"
    rc = main(["replay", str(input_path), "--mcap", str(mcap), "--summary", str(summary), *extra_args])
    return rc, normalise(json.loads(summary.read_text()))


# ---- inputs -------------------------------------------------------------------------------------------
FMT_TYPE = 128
FMT_LENGTH = 89  # Type B, Length B, Name 4s, Format 16s, Columns 64s, after the 3-byte header
DEFINITIONS = {"FMT", "FMTU", "UNIT", "MULT"}  # kept wherever they are: they define the rest


def _df_messages(data: bytes):
    """(offset, length, name, time_us or None) of each DataFlash message; bytes that are not a message
    of a known type are skipped (a partial last message is dropped)."""
    fmts: dict[int, tuple[int, str, str, list[str]]] = {FMT_TYPE: (FMT_LENGTH, "FMT", "", [])}
    i, n = 0, len(data)
    while i + 3 <= n:
        if data[i] != 0xA3 or data[i + 1] != 0x95 or data[i + 2] not in fmts:
            i += 1
            continue
        length, name, fmt, cols = fmts[data[i + 2]]
        if i + length > n:
            break
        t_us = None
        if data[i + 2] == FMT_TYPE:
            typ, ln = data[i + 3], data[i + 4]
            nm = data[i + 5:i + 9].rstrip(b"\0").decode("ascii", "replace")
            fm = data[i + 9:i + 25].rstrip(b"\0").decode("ascii", "replace")
            cs = data[i + 25:i + 89].rstrip(b"\0").decode("ascii", "replace").split(",")
            fmts.setdefault(typ, (ln, nm, fm, cs))  # the first definition of a type is kept
        elif cols and cols[0] in ("TimeUS", "TimeMS") and fmt[:1] in ("Q", "I"):
            code = fmt[0]
            size = 8 if code == "Q" else 4
            t = int.from_bytes(data[i + 3:i + 3 + size], "little")
            t_us = t if cols[0] == "TimeUS" else t * 1000
        yield i, length, name, t_us
        i += length


def slice_dataflash(src: Path, dst: Path, seconds: float) -> None:
    """The first ``seconds`` of log time of a DataFlash log: every definition message (FMT, FMTU, UNIT,
    MULT) wherever it is, and every other message, in file order, whose time — its own TimeUS/TimeMS,
    else that of the last timed message before it — is at most ``seconds`` after the log's first time
    (messages before any timed one, the leading PARM/MSG of old logs, are kept)."""
    data = src.read_bytes()
    out = bytearray()
    t0 = None
    now = None
    for off, length, name, t_us in _df_messages(data):
        if t_us is not None:
            now = t_us
            if t0 is None:
                t0 = t_us
        if name in DEFINITIONS or now is None or now - t0 <= seconds * 1e6:
            out += data[off:off + length]
    dst.write_bytes(bytes(out))


def slim_ulog(src: Path, dst: Path, topics: tuple[str, ...]) -> None:
    """``src`` rewritten with pyulog's writer (ULog.write_ulog, pyulog ≥ 1.1) keeping only ``topics``'
    data; every format definition, info message, parameter (initial, default and changed), logged
    text message and dropout is kept."""
    from pyulog import ULog

    ulog = ULog(str(src), message_name_filter_list=list(topics))
    with open(dst, "wb") as f:
        ulog.write_ulog(f)


def build_sim(dst: Path, code_root: Path) -> None:
    """The simulator's tlog, from the reference code's sitl_stub."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(code_root), os.environ.get("PYTHONPATH", "")])}
    subprocess.run([sys.executable, "-m", "sitl_stub", "--tlog", str(dst), *SIM_ARGS],
                   cwd=code_root, env=env, check=True)


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _provenance(real: Path, wanted: list[str]) -> list[dict]:
    """The PROVENANCE.tsv lines of the ``wanted`` files, each file checked against its sha256."""
    with open(real / "PROVENANCE.tsv", newline="") as f:
        rows = {r["local_file"]: r for r in csv.DictReader(f, delimiter="\t")}
    out = []
    for w in wanted:
        row = rows[w]
        got = _sha256(real / w)
        if got != row["sha256"]:
            raise SystemExit(f"{real / w}: sha256 {got}, PROVENANCE.tsv says {row['sha256']}")
        out.append(row)
    return out


DERIVED = ("df_hover_25mm_cut", "ulog_rflymad_motor1")  # made from the real logs, never kept here


def build_inputs(out: Path, derived_dir: Path, real: Path, code_root: Path, sim: bool = True) -> None:
    """The simulator's tlog into ``out`` (kept in the repository; unless ``sim`` is False) and the inputs
    derived from the real logs into ``derived_dir`` (their licences are not ours to re-distribute: the
    test derives them again from ``../shared/data/real``); their provenance into ``out``."""
    rows = _provenance(real, [DATAFLASH_SOURCE, ULOG_SOURCE])
    if sim:
        build_sim(out / CASES["sim_fault"]["input"], code_root)
    slice_dataflash(real / DATAFLASH_SOURCE, derived_dir / CASES["df_hover_25mm_cut"]["input"],
                    DATAFLASH_SECONDS)
    slim_ulog(real / ULOG_SOURCE, derived_dir / CASES["ulog_rflymad_motor1"]["input"], ULOG_TOPICS)
    derived = {DATAFLASH_SOURCE: CASES["df_hover_25mm_cut"]["input"],
               ULOG_SOURCE: CASES["ulog_rflymad_motor1"]["input"]}
    fields = ["golden_file", *rows[0].keys()]
    with open(out / "PROVENANCE.tsv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields, delimiter="\t", lineterminator="\n")
        w.writeheader()
        for r in rows:
            w.writerow({"golden_file": derived[r["local_file"]], **r})


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=HERE, help="the golden folder (default: this script's)")
    ap.add_argument("--real", type=Path, default=HERE.parents[2] / "shared" / "data" / "real",
                    help="the real logs (default ../shared/data/real beside the repository)")
    ap.add_argument("--summaries-only", action="store_true",
                    help="keep the inputs as they are; only replay them and rewrite the summaries")
    args = ap.parse_args(argv)

    # the code under reference: the current directory's when it is a checkout (python puts this
    # script's folder first on sys.path, and the venv may hold an editable install of another checkout)
    cwd = Path.cwd().resolve()
    if (cwd / "mavhealth" / "__init__.py").is_file():
        sys.path.insert(0, str(cwd))
    os.environ.setdefault("MAVLINK20", "1")  # before anything imports pymavlink
    if "mavhealth" in sys.modules:
        raise SystemExit("regenerate: mavhealth was imported before the reference code was chosen")
    import mavhealth

    code_root = Path(mavhealth.__file__).resolve().parents[1]
    print(f"regenerate: mavhealth imported from {mavhealth.__file__}")
    if (cwd / "mavhealth" / "__init__.py").is_file() and code_root != cwd:
        raise SystemExit(f"regenerate: mavhealth came from {code_root}, not from the current directory {cwd}")

    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    derived_dir = Path(tempfile.mkdtemp(prefix="golden-"))
    build_inputs(out, derived_dir, args.real.resolve(), code_root, sim=not args.summaries_only)
    manifest = {}
    for name, case in CASES.items():
        inp = (derived_dir if name in DERIVED else out) / case["input"]
        with tempfile.TemporaryDirectory() as tmp:
            rc, summary = replay(inp, case["args"], Path(tmp))
        (out / f"{name}.summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        manifest[name] = {"input": case["input"], "bytes": inp.stat().st_size, "sha256": _sha256(inp),
                          "args": case["args"], "exit_code": rc}
        first = summary["alerts"][0]["text"] if summary.get("alerts") else "no alert"
        print(f"regenerate: {name}: {inp.name} {inp.stat().st_size} bytes, exit {rc}, verdict "
              f"{summary['verdict']} ({summary['verdict_reason']}), first alert: {first}")
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
