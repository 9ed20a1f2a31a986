"""`mavhealth fleet run` / `status` on small simulator flights: the history a batch writes (the same with
1 and 2 workers, each flight's summary equal to a single `mavhealth replay` of its log), skipping and
`--force`, a corrupt file failing alone, a history in use refused, the status order, the README's
queries. Dask runs on loopback only; every cluster is closed (no worker process is left behind)."""

from __future__ import annotations

import contextlib
import json
import random
import re
import shutil
import subprocess
import sys
from pathlib import Path

import psutil
import pytest
from distributed import LocalCluster
from fleetdb import cli as _cli
from fleetdb import query as _query

from mavhealth.cli import main
from mavhealth.fleet.discover import find_logs
from mavhealth.fleet.history import result_rows
from mavhealth.fleet.logmeta import read_log_meta
from mavhealth.fleet.vehicles import vehicle_key
from mavhealth.identity import VehicleIdentity
from sitl_stub.__main__ import main as sim_main

README = Path(__file__).resolve().parents[1] / "README.md"


def _sim(path: Path, seed: int, *extra: str, duration: str = "30") -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert sim_main(["--fast", "-q", "--tlog", str(path), "--mission", "takeoff-hover-land", "--duration",
                     duration, "--seed", str(seed), *extra]) == 0


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    """quad2/: a healthy flight and one too short to judge; quad7/: motor 1 loses 40 % at 18 s, and a
    corrupt file; a text file that is no log."""
    root = tmp_path_factory.mktemp("fleet") / "logs"
    _sim(root / "quad2" / "healthy.tlog", 1)
    _sim(root / "quad2" / "short.tlog", 3, duration="9")
    _sim(root / "quad7" / "faulted.tlog", 2, "--fault", "1:step:0.4@18")
    (root / "quad7" / "broken.tlog").write_bytes(random.Random(7).randbytes(20000))
    (root / "quad2" / "notes.txt").write_text("pilot notes, not a log\n")
    return root



def _children() -> set[int]:
    """This process's children, less multiprocessing's resource tracker (one per process, started by
    the first worker process spawned, ended with the process: not Dask's)."""
    out = set()
    for p in psutil.Process().children(recursive=True):
        with contextlib.suppress(psutil.Error):
            if p.is_running() and not any("resource_tracker" in a for a in p.cmdline()):
                out.add(p.pid)
    return out


@pytest.fixture(scope="module")
def batch(fleet, tmp_path_factory):
    """The batch on the local cluster with 1 worker (the CLI's default path): (db, rc, stdout, stderr)."""
    db = tmp_path_factory.mktemp("db") / "fleet.duckdb"
    before = _children()
    rc, out, err = _cli("fleet", "run", str(fleet), "--db", str(db), "--workers", "1")
    assert not _children() - before, "a Dask process was left running"
    return db, rc, out, err


@pytest.fixture(scope="module")
def scheduler():
    """A running scheduler on loopback with 2 worker processes (for --scheduler)."""
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                           dashboard_address=None)
    try:
        yield cluster.scheduler_address
    finally:
        cluster.close()


def test_batch_stores_every_flight_and_fails_the_corrupt_one_alone(batch):
    db, rc, out, err = batch
    assert rc == 2  # the corrupt file (and the flight too short to judge)
    failed = [line for line in err.splitlines() if "FAILED" in line]
    assert len(failed) == 1 and "broken.tlog" in failed[0] \
        and "no usable MAVLink message found" in failed[0], err
    assert "4 logs found" in err  # notes.txt is no log
    assert "3 flights stored (1 healthy, 1 not judged, 1 warning), 0 skipped, 1 failed" in out
    rows = _query(db, "SELECT vehicle_id, vehicle_from, verdict, log_kind FROM flights ORDER BY source_path")
    assert rows == [("folder:quad2", "folder", "healthy", "tlog"),
                    ("folder:quad2", "folder", "not judged", "tlog"),
                    ("folder:quad7", "folder", "warning", "tlog")]
    assert _query(db, "SELECT count(*) FROM motor_results")[0][0] == 12


def test_two_workers_give_the_same_rows(batch, fleet, tmp_path):
    db1 = batch[0]
    db2 = tmp_path / "two.duckdb"
    before = _children()
    rc, _out, err = _cli("fleet", "run", str(fleet), "--db", str(db2), "--workers", "2")
    assert not _children() - before, "a Dask process was left running"
    assert rc == 2 and "on 2 local worker processes" in err
    assert result_rows(db2) == result_rows(db1)


def test_each_flight_is_what_replay_says(batch, fleet, tmp_path):
    db = batch[0]
    for log in ("quad2/healthy.tlog", "quad2/short.tlog", "quad7/faulted.tlog"):
        path = fleet / log
        summary_path = tmp_path / (path.stem + ".summary.json")
        code = main(["replay", str(path), "--mcap", str(tmp_path / (path.stem + ".mcap")),
                     "--summary", str(summary_path)])
        replayed = json.loads(summary_path.read_text())
        (stored, verdict, judged_s, airborne_s), = _query(
            db, "SELECT summary, verdict, judged_s, airborne_s FROM flights WHERE source_path = ?",
            [str(path.resolve())])
        assert json.loads(stored) == replayed  # every key, every value (same path: same "source")
        assert (verdict, judged_s, airborne_s) == (replayed["verdict"], replayed["judged_s"],
                                                   replayed["airborne_s"])
        motors = _query(db, "SELECT m.motor, m.verdict, m.loe_flight, m.loe_flight_ci_low, "
                        "m.loe_flight_ci_high, m.judged_s FROM motor_results m "
                        "JOIN flights f USING (log_sha256) WHERE f.source_path = ? ORDER BY m.motor",
                        [str(path.resolve())])
        assert motors == [(m["motor"], m["verdict"], m["loe_flight"], *(m["loe_flight_ci"] or [None, None]),
                           m["judged_s"]) for m in replayed["motors"]]
        alerts = _query(db, "SELECT t_s, motor, level, text FROM alerts JOIN flights USING (log_sha256) "
                        "WHERE source_path = ? ORDER BY alert_no", [str(path.resolve())])
        assert alerts == [(a["t_s"], a["motor"], a["level"], a["text"]) for a in replayed["alerts"]]
        assert code == {"healthy": 0, "warning": 1, "not judged": 2}[verdict]
    assert _query(db, "SELECT motor FROM alerts")[0][0] == 1


def test_second_run_skips_and_force_replaces(batch, fleet, scheduler, tmp_path):
    db = tmp_path / "again.duckdb"
    shutil.copy(batch[0], db)
    before = result_rows(db)
    stamps = _query(db, "SELECT log_sha256, stored_utc FROM flights ORDER BY 1")
    rc, out, err = _cli("fleet", "run", str(fleet), "--db", str(db), "--scheduler", scheduler)
    assert rc == 2 and "0 flights stored, 3 skipped, 1 failed" in out, out + err
    assert _query(db, "SELECT log_sha256, stored_utc FROM flights ORDER BY 1") == stamps  # not rewritten
    rc, out, err = _cli("fleet", "run", str(fleet), "--db", str(db), "--scheduler", scheduler, "--force")
    assert rc == 2 and "3 flights stored" in out and "0 skipped" in out, out + err
    assert result_rows(db) == before  # the same rows, none twice
    restamped = _query(db, "SELECT log_sha256, stored_utc FROM flights ORDER BY 1")
    assert all(new > old for (_, new), (_, old) in zip(restamped, stamps, strict=True))


def test_vehicle_id_overrides(fleet, scheduler, tmp_path):
    db = tmp_path / "given.duckdb"
    rc, out, err = _cli("fleet", "run", str(fleet / "quad7" / "faulted.tlog"), "--db", str(db),
                        "--scheduler", scheduler, "--vehicle-id", "QX-7")
    assert rc == 1, out + err
    assert _query(db, "SELECT vehicle_id, vehicle_from FROM flights") == [("QX-7", "given")]
    assert _query(db, "SELECT vehicle_id, vehicle_from FROM vehicles") == [("QX-7", "given")]


def test_a_history_in_use_is_refused(batch, fleet, tmp_path):
    db = tmp_path / "held.duckdb"
    shutil.copy(batch[0], db)
    holder = subprocess.Popen([sys.executable, "-c", "import duckdb, sys, time; c = duckdb.connect("
                               "sys.argv[1]); print('open', flush=True); time.sleep(60)", str(db)],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "open"
        before = _children()
        rc, out, err = _cli("fleet", "run", str(fleet), "--db", str(db))
        assert rc == 2
        assert f"{db} is in use by another mavhealth fleet run (pid {holder.pid})" in err, err
        assert not (_children() - before) - {holder.pid}  # refused before any cluster was started
    finally:
        holder.kill()
        holder.wait()


def test_status_puts_the_faulted_vehicle_and_its_motor_first(batch):
    rc, out, _err = _cli("fleet", "status", "--db", str(batch[0]))
    assert rc == 0
    assert "2 vehicles, 3 flights (2 judged, 1 not judged)" in out
    blocks = [b for b in out.split("\n\n")[1:] if b.strip()]
    assert blocks[0].startswith("folder:quad7 (by folder): 1 flight, 1 judged, 0 not judged; latest WARNING")
    motors = re.findall(r"motor (\d+)\s+loe_flight (\S+)", blocks[0])
    assert motors[0] == ("1", "0.400") and len(motors) == 4
    # quad2's latest flight was too short to judge: its motors are shown from the flight that judged them
    assert blocks[1].startswith("folder:quad2 (by folder): 2 flights, 1 judged, 1 not judged; "
                                "latest NOT JUDGED")
    assert len(re.findall(r"motor \d+ .* healthy .*\(flight 1 of 2: not judged since\)\n", blocks[1])) == 4


def test_the_readme_queries_run(batch):
    text = README.read_text(encoding="utf-8")
    section = text[text.index("\n## Fleets\n"):text.index("\n## How it works\n")]
    queries = re.findall(r"```sql\n(.*?)```", section, re.S)
    assert len(queries) == 3
    motor3, not_judged, worst = (_query(batch[0], q) for q in queries)
    expected = _query(batch[0], "SELECT loe_flight FROM motor_results JOIN flights USING (log_sha256) "
                      "WHERE vehicle_id = 'folder:quad7' AND motor = 3")
    assert [r[2] for r in motor3] == [expected[0][0]]
    assert len(not_judged) == 1 and "short.tlog" in not_judged[0][1] and "less than 5 s" in not_judged[0][2]
    assert [(r[0], r[2]) for r in worst][:1] == [("folder:quad7", 1)] and len(worst) == 2


def test_which_vehicle(tmp_path):
    path = tmp_path / "hangar" / "x.bin"
    frame = (("FRAME_CLASS", 1.0), ("FRAME_TYPE", 1.0))
    assert vehicle_key(VehicleIdentity(uid="BRD_SERIAL_NUM 42", sysid=3, frame=frame), path).vehicle_id \
        == "uid:BRD_SERIAL_NUM 42"
    assert vehicle_key(VehicleIdentity(sysid=3, frame=frame), path, board_id="board CubeOrange 0033001F "
                       "31385115 36393632").vehicle_from == "uid"
    key = vehicle_key(VehicleIdentity(sysid=3, frame=frame), path)
    assert (key.vehicle_id, key.vehicle_from) == ("sysid:3 quad-x (FRAME_CLASS 1, FRAME_TYPE 1)",
                                                  "sysid+frame")
    assert vehicle_key(VehicleIdentity(frame=frame), path).vehicle_id == "folder:hangar"
    assert vehicle_key(VehicleIdentity(uid="u"), path, given="QX-7").vehicle_id == "QX-7"


def test_logs_are_found_by_name_and_by_content(tmp_path):
    (tmp_path / "a" / "b").mkdir(parents=True)
    (tmp_path / "a" / "b" / "f.TLOG").write_bytes(b"x")
    (tmp_path / "a" / "flight.dat").write_bytes(b"\xa3\x95\x80" + bytes(40))  # DataFlash by its content
    (tmp_path / "a" / "notes.txt").write_text("no log")
    found = find_logs([tmp_path, tmp_path / "a" / "flight.dat", tmp_path / "nowhere"])
    assert [p.name for p in found.logs] == ["f.TLOG", "flight.dat"]  # each once
    assert found.missing == ((str(tmp_path / "nowhere"), "no such file or folder"),)


def test_log_time_and_firmware_from_a_tlog(tmp_path):
    """SYSTEM_TIME (once the vehicle has GPS time), the firmware's STATUSTEXT, AUTOPILOT_VERSION's uid2 —
    of the vehicle only: a ground station's STATUSTEXT is not the vehicle's firmware."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    gcs, fc = mavlink.MAVLink(None, srcSystem=255, srcComponent=190), mavlink.MAVLink(None, srcSystem=1,
                                                                                       srcComponent=1)
    msgs = [(gcs, mavlink.MAVLink_statustext_message(6, b"Mission Planner 1.3.80")),
            (fc, mavlink.MAVLink_system_time_message(0, 12000)),  # no GPS time yet
            (fc, mavlink.MAVLink_statustext_message(6, b"ArduCopter V4.3.6 (4c2a8b4f)")),
            (fc, mavlink.MAVLink_autopilot_version_message(0, 0x040306FF, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                                           0, 0, 0, list(range(1, 19)))),
            (fc, mavlink.MAVLink_system_time_message(1_700_000_100_000_000, 20000))]
    path = tmp_path / "t.tlog"
    with path.open("wb") as f:
        for i, (mav, m) in enumerate(msgs):
            f.write((1_700_000_000_000_000 + i * 1000).to_bytes(8, "big") + m.pack(mav))
    meta = read_log_meta(path, "tlog", sysid=1, compid=1)
    assert meta.utc_at_boot_s == pytest.approx(1_700_000_080.0) and meta.first_utc_s == 1_700_000_100.0
    assert meta.log_time_s == 1_700_000_000.0
    assert meta.firmware == "ArduCopter V4.3.6 (4c2a8b4f)"
    assert meta.board_id == "AUTOPILOT_VERSION uid2 " + bytes(range(1, 19)).hex()


def test_a_local_cluster_that_cannot_start_is_a_clear_error_not_a_traceback(monkeypatch):
    import distributed

    from mavhealth.errors import MavhealthError
    from mavhealth.fleet import batch

    def no_cluster(*a, **k):
        raise RuntimeError("Cluster failed to start")

    monkeypatch.setattr(distributed, "LocalCluster", no_cluster)
    with pytest.raises(MavhealthError, match="cannot start the local Dask cluster"), \
            batch.dask_client(None, 2):
        pass


def test_a_board_is_one_vehicle_whether_its_log_has_the_boot_line_or_autopilot_version():
    from mavhealth.fleet.logmeta import _board_text, _uid2_text

    line = _board_text("CUAVv5Nano 001A002F 30395113 33333539")
    raw = b"".join(bytes.fromhex(g)[::-1] for g in ("001A002F", "30395113", "33333539"))  # the MCU's order
    assert line == _uid2_text(raw + bytes(6)) == "board 001A002F 30395113 33333539"
    assert _uid2_text(bytes(range(1, 19))).startswith("AUTOPILOT_VERSION uid2 ")  # not ArduPilot's layout
