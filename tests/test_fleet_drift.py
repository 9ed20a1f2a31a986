"""Drift over a vehicle's flights (mavhealth.fleet.drift) on hand-built flights stored in a real history."""

import numpy as np
import pytest

from mavhealth.errors import UsageError
from mavhealth.fleet.drift import DriftSettings, vehicle_drift
from mavhealth.fleet.history import History
from mavhealth.fleet.vehicles import VehicleKey
from mavhealth.fleet.work import Outcome
from mavhealth.identity import VehicleIdentity

AIRFRAME = np.array([1.04, 0.97, 1.01, 0.98])  # a healthy airframe's own balance (CG, spread)
T0 = 1.7e9  # Unix s of the first flight


def _flight(n: int, loss=(0.0, 0.0, 0.0, 0.0), verdict="healthy", noise=0.005, seed=0, balance=True):
    rng = np.random.default_rng(seed * 1000 + n)
    eff = AIRFRAME * (1.0 - np.asarray(loss)) * (1.0 + noise * rng.standard_normal(4))
    eff = eff / eff.mean()
    motors = [{"motor": i + 1, "verdict": verdict if i == 0 else "healthy", "loe_flight": 0.01,
               "loe_flight_ci": [0.0, 0.05], "judged_s": 60.0, "not_judged": {},
               "balance": {"eff": float(eff[i]), "loe": 0.0, "se": noise, "sigma": 0.15, "level": "healthy"}
               if balance else None} for i in range(4)]
    summary = {"verdict": verdict, "t_start_s": 10.0, "t_end_s": 70.0, "airborne_s": 60.0, "judged_s": 60.0,
               "estimates": 3000, "motors": motors, "alerts": [], "notes": [], "filter": "atsukf",
               "balance": {"samples": 1500, "why": None if balance else "too short"}}
    sha = f"{seed:04d}{n:060d}"
    return Outcome(f"/logs/v{seed}/{n}.tlog", sha, 1000, True, 0, kind="tlog", summary=summary,
                   identity=VehicleIdentity(), meta={"log_time_s": T0 + 3600 * n})


def _history(tmp_path, flights, vehicle="uid:V1"):
    h = History(tmp_path / "fleet.duckdb")
    for fl in flights:
        h.store(fl, VehicleKey(vehicle, "uid", uid=vehicle[4:]), {})
    return h


def _drift(tmp_path, flights, settings=None):
    with _history(tmp_path, flights) as h:
        (d,) = vehicle_drift(h, settings)
    return d


def test_a_motor_that_wears_each_flight_is_flagged_near_where_it_passes_0_15(tmp_path):
    # healthy for 5 flights, then motor 3 loses 0.03 more each flight (0.15 at flight 10)
    loss = [0.0 if n <= 5 else 0.03 * (n - 5) for n in range(1, 21)]
    d = _drift(tmp_path, [_flight(n, (0, 0, loss[n - 1], 0)) for n in range(1, 21)])
    assert d.baseline_flight_nos == (1, 2, 3)
    assert [f.motor for f in d.flags] == [3]
    f = d.flags[0]
    assert f.kind == "rising" and 9 <= f.flagged_at <= 15
    assert f.slope_per_flight == pytest.approx(0.03, abs=0.01)
    assert f.drift_loe == pytest.approx(0.45, abs=0.03) and "motor 3" in f.evidence
    m3 = d.series[3]
    assert m3[-1].drift_loe == pytest.approx(0.45, abs=0.03) and all(abs(p.drift_loe) < 0.03 for p in m3[:5])
    # the airframe's own offsets are gone
    assert all(abs(p.drift_loe) < 0.03 for m in (1, 2, 4) for p in d.series[m])


def test_healthy_flights_are_never_flagged(tmp_path):
    d = _drift(tmp_path, [_flight(n, noise=0.02, seed=3) for n in range(1, 31)])
    assert d.flags == () and len(d.baseline_flight_nos) == 3


def test_one_flight_with_a_fault_is_not_a_drift(tmp_path):
    flights = [_flight(n) for n in range(1, 13)]
    flights[8] = _flight(9, (0.3, 0, 0, 0), verdict="critical")  # a fault in flight 9 alone
    d = _drift(tmp_path, flights)
    assert d.flags == ()
    assert d.series[1][8].drift_loe == pytest.approx(0.3, abs=0.03) and d.series[1][8].verdict == "critical"


def test_a_loss_that_came_at_once_and_stays_is_flagged_until_repaired(tmp_path):
    flights = [_flight(n, (0, 0.25, 0, 0) if 7 <= n <= 12 else (0, 0, 0, 0)) for n in range(1, 13)]
    d = _drift(tmp_path, flights)
    # flagged at the 2nd flight with the loss (rising), held while it stays (persistent)
    assert [(f.motor, f.flagged_at) for f in d.flags] == [(2, 8)]
    flights += [_flight(n) for n in (13, 14)]  # the propeller replaced
    assert _drift(tmp_path / "b", flights).flags == ()


def test_no_baseline_until_enough_healthy_flights_with_a_balance(tmp_path):
    flights = [_flight(1, verdict="warning"), _flight(2, balance=False), _flight(3), _flight(4)]
    d = _drift(tmp_path, flights)
    assert d.baseline_flight_nos == () and "2 of the 3" in d.baseline_note
    assert all(p.drift_loe is None for p in d.series[1])
    d = _drift(tmp_path / "b", [*flights, _flight(5)])
    assert d.baseline_flight_nos == (3, 4, 5)
    assert d.series[1][1].drift_loe is None  # the flight without a balance
    assert d.series[1][0].drift_loe is not None  # a flight before the baseline is measured against it too


def test_settings_are_checked():
    for bad in ({"baseline_flights": 0}, {"window": 2}, {"flag_loe": 1.5}):
        with pytest.raises(UsageError):
            DriftSettings(**bad)


def test_fleet_status_lists_the_worn_motor_first_with_its_evidence(tmp_path):
    import io
    from argparse import Namespace

    from mavhealth.fleet.command import cmd_fleet_status

    h = History(tmp_path / "fleet.duckdb")
    for n in range(1, 9):  # a healthy vehicle
        h.store(_flight(n, seed=1), VehicleKey("uid:AAA", "uid", uid="AAA"), {})
    for n in range(1, 13):  # motor 4 of another wears from flight 4 on
        worn = (0, 0, 0, max(0.0, 0.04 * (n - 3)))
        h.store(_flight(n, worn, seed=2), VehicleKey("uid:ZZZ", "uid", uid="ZZZ"), {})
    h.close()
    out = io.StringIO()
    assert cmd_fleet_status(Namespace(db=str(tmp_path / "fleet.duckdb")), out) == 0
    text = out.getvalue()
    assert "1 motor to inspect" in text.splitlines()[0]
    assert text.index("uid:ZZZ") < text.index("uid:AAA")  # the vehicle with a flag first
    inspect = [ln for ln in text.splitlines() if "INSPECT" in ln]
    assert len(inspect) == 1 and "motor 4" in inspect[0] and "baseline" in inspect[0]
    assert "baseline: flights 1, 2, 3" in text


def test_a_history_of_the_first_schema_is_upgraded_in_place_keeping_its_flights(tmp_path):
    import duckdb

    from mavhealth.errors import InputError
    from mavhealth.fleet.history import SCHEMA_VERSION

    db = tmp_path / "fleet.duckdb"
    _history(tmp_path, [_flight(1), _flight(2)]).close()
    con = duckdb.connect(str(db))  # as the first schema had it: no balance columns
    for table, col in (("flights", "balance_samples"), ("flights", "balance_why"),
                       ("motor_results", "balance_eff"), ("motor_results", "balance_loe"),
                       ("motor_results", "balance_se")):
        con.execute(f"ALTER TABLE {table} DROP COLUMN {col}")
    con.execute("UPDATE meta SET value = '1' WHERE key = 'schema_version'")
    con.close()
    with pytest.raises(InputError, match="upgrades it"):
        History(db, read_only=True)
    with History(db) as h:
        assert h.con.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()[0] == str(
            SCHEMA_VERSION)
        assert h.con.execute("SELECT count(*), count(balance_eff) FROM motor_results").fetchone() == (8, 0)
        h.store(_flight(3), VehicleKey("uid:V1", "uid", uid="V1"), {})
        assert h.con.execute("SELECT count(balance_eff) FROM motor_results").fetchone() == (4,)
        (d,) = vehicle_drift(h)  # the view over the upgraded tables
        assert d.flights == 3 and "1 of the 3" in d.baseline_note


def test_the_drift_settings_are_options_of_status(tmp_path):
    from fleetdb import cli

    h = History(tmp_path / "fleet.duckdb")
    for n in range(1, 13):
        worn = (0, 0, 0, max(0.0, 0.04 * (n - 3)))
        h.store(_flight(n, worn, seed=2), VehicleKey("uid:Z", "uid", uid="Z"), {})
    h.close()
    db = str(tmp_path / "fleet.duckdb")
    rc, out, _ = cli("fleet", "status", "--db", db)
    assert rc == 0 and "baseline: flights 1, 2, 3:" in out and "INSPECT motor 4" in out
    rc, out, _ = cli("fleet", "status", "--db", db, "--baseline-flights", "2", "--flag-loe", "0.5")
    assert rc == 0 and "baseline: flights 1, 2:" in out and "INSPECT" not in out
    rc, _, err = cli("fleet", "status", "--db", db, "--drift-window", "2")
    assert rc == 2 and "drift window" in err


def _unclear(outcome: Outcome, only: bool = True) -> Outcome:
    """The flight as the verdict's balance rule leaves an asymmetric airframe without a baseline: motor 1
    read as weak as a warning on the balance, so not judged; ``unclear_only`` when that is all."""
    s = outcome.summary
    s["verdict"], s["motors"][0]["verdict"] = "not judged", "not judged"
    s["motors"][0]["unclear"] = "its steady balance reads LOE 0.24, as weak as a warning"
    s["unclear_only"] = only
    return outcome


def test_flights_not_judged_only_by_the_balance_rule_still_make_the_baseline(tmp_path):
    """The baseline is there to learn the airframe's own pattern: a flight that is not called healthy only
    because its balance reads a motor as weak as a warning (no alert, every motor judged) is one; a
    flight not judged for another reason (here: link loss as well, unclear_only false) is not."""
    flights = [_unclear(_flight(1)), _unclear(_flight(2), only=False), _unclear(_flight(3)), _flight(4),
               _flight(5)]
    d = _drift(tmp_path, flights)
    assert d.baseline_flight_nos == (1, 3, 4)
