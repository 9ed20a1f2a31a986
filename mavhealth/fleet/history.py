"""The fleet's history: one DuckDB file (embedded, no server), written by one ``mavhealth fleet run`` at a
time — DuckDB locks the file, and a second run (or any other process holding it open) is refused with
:class:`HistoryInUse`.

Each flight is committed in its own transaction as its result arrives (:meth:`History.store`), so a
crash or a kill mid-batch loses only the flights still being replayed, never a committed one. Flights
are keyed by the SHA-256 of the log's content: the same log under another name or path is the same
flight; ``replace`` (``--force``) deletes a flight's rows and writes them anew in that one transaction.

The tables (:data:`SCHEMA`; README "Fleets" describes every column): ``vehicles``, ``flights``,
``motor_results`` (a row per motor of a flight), ``alerts`` (a row per alert), ``meta`` (the schema
version) and the view ``vehicle_flights``: every flight with ``flight_no``, its place among its
vehicle's flights in time (by ``start_utc``, else ``log_time_utc``, then by path) — what a drift over a
vehicle's flights will be computed along. No foreign keys are declared: DuckDB refuses to delete a row
that a foreign key referenced earlier in the same transaction, which ``replace`` needs; the one writer
(this module) keeps the references whole.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from .. import __version__
from ..errors import InputError, OutputError

SCHEMA_VERSION = 2
# what a history of an earlier schema lacks, added in place by the next `fleet run` (DuckDB's ALTER TABLE)
MIGRATIONS = {1: ("ALTER TABLE flights ADD COLUMN balance_samples INTEGER",
                  "ALTER TABLE flights ADD COLUMN balance_why VARCHAR",
                  "ALTER TABLE motor_results ADD COLUMN balance_eff DOUBLE",
                  "ALTER TABLE motor_results ADD COLUMN balance_loe DOUBLE",
                  "ALTER TABLE motor_results ADD COLUMN balance_se DOUBLE")}

SCHEMA = """
CREATE TABLE meta (key VARCHAR PRIMARY KEY, value VARCHAR NOT NULL);
CREATE TABLE vehicles (
    vehicle_id VARCHAR PRIMARY KEY,
    vehicle_from VARCHAR NOT NULL,
    uid VARCHAR,
    sysid INTEGER,
    frame VARCHAR,
    folder VARCHAR
);
CREATE TABLE flights (
    log_sha256 VARCHAR PRIMARY KEY,
    vehicle_id VARCHAR NOT NULL,
    vehicle_from VARCHAR NOT NULL,
    source_path VARCHAR NOT NULL,
    log_kind VARCHAR NOT NULL,
    log_bytes BIGINT NOT NULL,
    start_utc TIMESTAMP,
    log_time_utc TIMESTAMP,
    t_start_s DOUBLE,
    t_end_s DOUBLE,
    airborne_s DOUBLE NOT NULL,
    judged_s DOUBLE NOT NULL,
    estimates BIGINT NOT NULL,
    autopilot VARCHAR,
    firmware VARCHAR,
    frame VARCHAR,
    sysid INTEGER,
    board VARCHAR,
    uid VARCHAR,
    profile VARCHAR,
    n_motors INTEGER,
    filter VARCHAR NOT NULL,
    verdict VARCHAR NOT NULL,
    verdict_reason VARCHAR,
    health_basis VARCHAR,
    identified BOOLEAN,
    identification_why VARCHAR,
    alerts INTEGER NOT NULL,
    input_messages BIGINT,
    input_bad BIGINT,
    input_lost BIGINT,
    input_stopped VARCHAR,
    notes VARCHAR[] NOT NULL,
    mavhealth_version VARCHAR NOT NULL,
    settings JSON NOT NULL,
    summary JSON NOT NULL,
    replay_wall_s DOUBLE,
    stored_utc TIMESTAMP NOT NULL,
    balance_samples INTEGER,
    balance_why VARCHAR
);
CREATE TABLE motor_results (
    log_sha256 VARCHAR NOT NULL,
    motor INTEGER NOT NULL,
    verdict VARCHAR NOT NULL,
    loe_flight DOUBLE,
    loe_flight_ci_low DOUBLE,
    loe_flight_ci_high DOUBLE,
    loe_flight_from VARCHAR,
    judged_s DOUBLE NOT NULL,
    not_judged JSON NOT NULL,
    loe_final DOUBLE,
    loe_last_judged DOUBLE,
    loe_max DOUBLE,
    first_warning_s DOUBLE,
    first_critical_s DOUBLE,
    balance_eff DOUBLE,
    balance_loe DOUBLE,
    balance_se DOUBLE,
    PRIMARY KEY (log_sha256, motor)
);
CREATE TABLE alerts (
    log_sha256 VARCHAR NOT NULL,
    alert_no INTEGER NOT NULL,
    t_s DOUBLE,
    motor INTEGER,
    level VARCHAR NOT NULL,
    loe DOUBLE,
    text VARCHAR,
    PRIMARY KEY (log_sha256, alert_no)
);
CREATE VIEW vehicle_flights AS
    SELECT *, row_number() OVER (
                  PARTITION BY vehicle_id
                  ORDER BY coalesce(start_utc, log_time_utc) NULLS LAST, source_path, log_sha256) AS flight_no
    FROM flights;
"""
TABLES = ("meta", "vehicles", "flights", "motor_results", "alerts")
# columns that differ from one run of the same logs to the next (the rest is the result)
RUN_TO_RUN = {"flights": ("replay_wall_s", "stored_utc")}
SEVERITY = {"critical": 0, "warning": 1, "not judged": 2, "healthy": 3}
KEYS = {"vehicles": "vehicle_id", "flights": "log_sha256", "motor_results": "log_sha256, motor",
        "alerts": "log_sha256, alert_no", "meta": "key"}  # each table's primary key


def result_rows(path: str | Path) -> dict[str, list[tuple]]:
    """Every table's rows of the history at ``path`` in key order, less the columns that differ from one
    run of the same logs to the next (:data:`RUN_TO_RUN`): two histories of the same logs compare equal
    whatever the workers, the order of arrival or the machine."""
    import duckdb

    con = duckdb.connect(str(path), read_only=True)
    try:
        out = {}
        for table in TABLES:
            cols = [r[0] for r in con.execute(f"DESCRIBE {table}").fetchall()
                    if r[0] not in RUN_TO_RUN.get(table, ())]
            sql = f"SELECT {', '.join(cols)} FROM {table} ORDER BY {KEYS[table]}"
            out[table] = con.execute(sql).fetchall()
        return out
    finally:
        con.close()


class HistoryInUse(InputError):
    """The history file is locked by another process (another ``mavhealth fleet run``, or a DuckDB session
    that has it open for writing)."""


def _utc(unix_s: float | None) -> datetime | None:
    """A naive UTC datetime (the columns are TIMESTAMP, UTC by convention: no time zone database needed)."""
    if unix_s is None:
        return None
    return datetime.fromtimestamp(unix_s, UTC).replace(tzinfo=None)


def _balance(motor: dict) -> tuple:
    """(eff, loe, se) of a motor's flight balance, or Nones."""
    b = motor.get("balance") or {}
    return b.get("eff"), b.get("loe"), b.get("se")


def _connect(path: Path, read_only: bool):
    import duckdb

    try:
        return duckdb.connect(str(path), read_only=read_only)
    except duckdb.IOException as exc:
        text = str(exc)
        if "lock" in text.lower():
            pid = re.search(r"PID (\d+)", text)
            who = f"pid {pid.group(1)}" if pid else "another process"
            raise HistoryInUse(f"{path} is in use by another mavhealth fleet run ({who}), or another program "
                               "that has it open: DuckDB lets one process write a history at a time; "
                               "try again when it has finished") from None
        if "not a valid" in text.lower():
            raise InputError(f"{path}: not a mavhealth fleet history (not a DuckDB database file)") from None
        raise InputError(f"{path}: cannot open the history: {text}") from None


@dataclass(frozen=True)
class MotorStatus:
    motor: int
    loe_flight: float
    ci: tuple[float | None, float | None]
    verdict: str
    flight_no: int
    latest: bool  # from the vehicle's latest flight (else from the last flight that judged it)


@dataclass(frozen=True)
class VehicleStatus:
    vehicle_id: str
    vehicle_from: str
    flights: int
    judged: int
    latest_verdict: str
    latest_reason: str | None
    latest_time: datetime | None
    latest_path: str
    motors: tuple[MotorStatus, ...]  # worst first: critical, warning, then by latest loe_flight

    @property
    def not_judged(self) -> int:
        return self.flights - self.judged


class History:
    """The history at ``path``: created with its schema if it does not exist (unless ``read_only``)."""

    def __init__(self, path: str | Path, read_only: bool = False):
        self.path = Path(path)
        if read_only and not self.path.is_file():
            raise InputError(f"{self.path}: no such history (a 'mavhealth fleet run … --db {self.path}' "
                             "makes one)")
        if not read_only:
            try:
                self.path.parent.mkdir(parents=True, exist_ok=True)  # as the other outputs' folders are
            except OSError as exc:
                raise OutputError(self.path, f"cannot make its folder: {exc.strerror or exc}") from None
        self.con = _connect(self.path, read_only)
        try:
            self._check_schema(read_only)
        except BaseException:
            self.con.close()
            raise

    def __enter__(self) -> History:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self.con.close()

    def _check_schema(self, read_only: bool) -> None:
        have = {r[0] for r in self.con.execute(
            "SELECT table_name FROM information_schema.tables WHERE table_schema = 'main'").fetchall()}
        if not have and not read_only:
            self.con.execute("BEGIN")
            self.con.execute(SCHEMA)
            self.con.execute("INSERT INTO meta VALUES ('schema_version', ?), ('created_by', ?)",
                             [str(SCHEMA_VERSION), f"mavhealth {__version__}"])
            self.con.execute("COMMIT")
            return
        missing = [t for t in TABLES if t not in have]
        if missing:
            raise InputError(f"{self.path}: not a mavhealth fleet history (no table {', '.join(missing)})")
        row = self.con.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()
        if row is not None and row[0].isdigit() and int(row[0]) in MIGRATIONS and not read_only:
            self._migrate(int(row[0]))
            return
        if row is not None and row[0].isdigit() and int(row[0]) in MIGRATIONS:
            raise InputError(f"{self.path}: a fleet history of schema version {row[0]}: the next "
                             f"'mavhealth fleet run … --db {self.path}' upgrades it to version "
                             f"{SCHEMA_VERSION}")
        if row is None or row[0] != str(SCHEMA_VERSION):
            raise InputError(f"{self.path}: a fleet history of schema version {row[0] if row else '?'}; this "
                             f"mavhealth {__version__} reads version {SCHEMA_VERSION}")

    def _migrate(self, version: int) -> None:
        """An earlier schema upgraded in one transaction: its flights keep their rows, the new columns
        are null for them (``--force`` replays them to fill those)."""
        self.con.execute("BEGIN")
        while version in MIGRATIONS:
            for stmt in MIGRATIONS[version]:
                self.con.execute(stmt)
            version += 1
        self.con.execute("UPDATE meta SET value = ? WHERE key = 'schema_version'", [str(version)])
        self.con.execute("COMMIT")

    def verdicts(self) -> dict[str, str]:
        """The verdict of every flight stored, by the SHA-256 of its log."""
        return dict(self.con.execute("SELECT log_sha256, verdict FROM flights").fetchall())

    def store(self, outcome, key, settings: dict, replace: bool = False) -> bool:
        """One flight (a :class:`~mavhealth.fleet.work.Outcome` that is ``ok``, its
        :class:`~mavhealth.fleet.vehicles.VehicleKey`) in one transaction. False (nothing written) when a
        flight of that log is stored already and not ``replace``."""
        import duckdb

        s, ident, meta = outcome.summary, outcome.identity, outcome.meta
        t_start = s.get("t_start_s")
        at_boot = meta.get("utc_at_boot_s")
        if at_boot is not None and t_start is not None:
            start_utc = at_boot + t_start  # the UTC of the first estimate
        else:
            start_utc = meta.get("first_utc_s")  # nothing estimated: the UTC of the log's first time sample
        ident_info = s.get("identification")
        inp = s.get("input", {})
        reason = s.get("verdict_reason")
        if outcome.cannot_estimate:
            reason = f"cannot estimate: {outcome.cannot_estimate}"
        flight = {
            "log_sha256": outcome.sha256, "vehicle_id": key.vehicle_id, "vehicle_from": key.vehicle_from,
            "source_path": outcome.path, "log_kind": outcome.kind, "log_bytes": outcome.size,
            "start_utc": _utc(start_utc), "log_time_utc": _utc(meta.get("log_time_s")),
            "t_start_s": t_start, "t_end_s": s.get("t_end_s"), "airborne_s": s.get("airborne_s", 0.0),
            "judged_s": s.get("judged_s", 0.0), "estimates": s.get("estimates", 0),
            "autopilot": None if ident.autopilot is None else ident.autopilot_name.split(" (")[0],
            "firmware": meta.get("firmware") or None, "frame": ident.frame_name or None,
            "sysid": ident.sysid, "board": ident.board or None,
            "uid": key.uid or ident.uid or meta.get("board_id") or None,
            "profile": s.get("vehicle") or None, "n_motors": len(s.get("motors", [])) or ident.motors,
            "filter": s.get("filter", ""), "verdict": s.get("verdict", "not judged"),
            "verdict_reason": reason,
            "health_basis": s.get("health_basis"),
            "identified": None if ident_info is None else bool(ident_info.get("ok")),
            "identification_why": None if ident_info is None else ident_info.get("why"),
            "alerts": len(s.get("alerts", [])), "input_messages": inp.get("messages"),
            "input_bad": inp.get("bad"), "input_lost": inp.get("lost"), "input_stopped": inp.get("stopped"),
            "notes": list(s.get("notes", [])), "mavhealth_version": __version__,
            "settings": json.dumps(settings, sort_keys=True), "summary": json.dumps(s),
            "replay_wall_s": round(outcome.wall_s, 3), "stored_utc": _utc(datetime.now(UTC).timestamp()),
            "balance_samples": (s.get("balance") or {}).get("samples"),
            "balance_why": (s.get("balance") or {}).get("why"),
        }
        motors = [(outcome.sha256, m["motor"], m["verdict"], m.get("loe_flight"),
                   *((m.get("loe_flight_ci") or [None, None])[:2]), m.get("loe_flight_from"),
                   m.get("judged_s", 0.0), json.dumps(m.get("not_judged", {})), m.get("loe_final"),
                   m.get("loe_last_judged"), m.get("loe_max"), m.get("first_warning_s"),
                   m.get("first_critical_s"), *_balance(m)) for m in s.get("motors", [])]
        alerts = [(outcome.sha256, i + 1, a.get("t_s"), a.get("motor"), a.get("level"), a.get("loe"),
                   a.get("text")) for i, a in enumerate(s.get("alerts", []))]
        con = self.con
        try:
            con.execute("BEGIN")
            exists = con.execute("SELECT count(*) FROM flights WHERE log_sha256 = ?",
                                 [outcome.sha256]).fetchone()[0]
            if exists and not replace:
                con.execute("ROLLBACK")
                return False
            if exists:
                for table in ("alerts", "motor_results", "flights"):
                    con.execute(f"DELETE FROM {table} WHERE log_sha256 = ?", [outcome.sha256])
            con.execute("INSERT INTO vehicles VALUES (?, ?, ?, ?, ?, ?) ON CONFLICT DO NOTHING",
                        [key.vehicle_id, key.vehicle_from, key.uid or None, key.sysid, key.frame or None,
                         key.folder or None])
            cols = ", ".join(flight)
            con.execute(f"INSERT INTO flights ({cols}) VALUES ({', '.join('?' * len(flight))})",
                        list(flight.values()))
            if motors:
                con.executemany(f"INSERT INTO motor_results VALUES ({', '.join('?' * 17)})", motors)
            if alerts:
                con.executemany("INSERT INTO alerts VALUES (?, ?, ?, ?, ?, ?, ?)", alerts)
            if exists:  # the flight may have moved to another vehicle (--vehicle-id): none left empty
                con.execute("DELETE FROM vehicles WHERE vehicle_id NOT IN (SELECT vehicle_id FROM flights)")
            con.execute("COMMIT")
        except duckdb.Error as exc:
            try:
                con.execute("ROLLBACK")
            except duckdb.Error:
                pass
            raise OutputError(self.path, f"the flight of {outcome.path}: {exc}") from None
        return True

    def status(self) -> list[VehicleStatus]:
        """Every vehicle with its flights, its latest flight and its motors with their latest
        ``loe_flight`` (from the last flight that judged it: a flight too short to judge has a median but
        no verdict), worst first (a motor alerted on in that flight, critical before warning, then by
        ``loe_flight``); the vehicles with the worst latest verdict first."""
        rows = self.con.execute("""
            WITH counts AS (
                SELECT vehicle_id, count(*) AS flights,
                       count(*) FILTER (WHERE verdict <> 'not judged') AS judged,
                       max(flight_no) AS last_no
                FROM vehicle_flights GROUP BY vehicle_id)
            SELECT v.vehicle_id, v.vehicle_from, c.flights, c.judged, f.verdict, f.verdict_reason,
                   coalesce(f.start_utc, f.log_time_utc), f.source_path, c.last_no
            FROM vehicles v JOIN counts c USING (vehicle_id)
                 JOIN vehicle_flights f ON f.vehicle_id = c.vehicle_id AND f.flight_no = c.last_no
        """).fetchall()
        motors: dict[str, list[MotorStatus]] = {}
        for vid, motor, loe, lo, hi, verdict, no, last in self.con.execute("""
            WITH last AS (SELECT vehicle_id, max(flight_no) AS last_no
                          FROM vehicle_flights GROUP BY vehicle_id)
            SELECT f.vehicle_id, m.motor, m.loe_flight, m.loe_flight_ci_low, m.loe_flight_ci_high, m.verdict,
                   f.flight_no, last.last_no
            FROM motor_results m JOIN vehicle_flights f USING (log_sha256) JOIN last USING (vehicle_id)
            WHERE m.loe_flight IS NOT NULL AND m.verdict <> 'not judged'
            QUALIFY row_number() OVER (PARTITION BY f.vehicle_id, m.motor ORDER BY f.flight_no DESC) = 1
        """).fetchall():
            motors.setdefault(vid, []).append(MotorStatus(motor, loe, (lo, hi), verdict, no, no == last))
        for ms in motors.values():  # an alert first (an output failure has no LOE to rank it by), then LOE
            ms.sort(key=lambda m: (SEVERITY.get(m.verdict, 2) if m.verdict in ("critical", "warning") else 2,
                                   -m.loe_flight, m.motor))
        out = [VehicleStatus(vid, vfrom, n, judged, verdict, reason, when, path, tuple(motors.get(vid, ())))
               for vid, vfrom, n, judged, verdict, reason, when, path, _last in rows]
        return sorted(out, key=lambda v: (SEVERITY.get(v.latest_verdict, 9), v.vehicle_id))
