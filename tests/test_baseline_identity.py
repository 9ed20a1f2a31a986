"""A baseline knows the vehicle it was made on and refuses another; a faulted flight is no baseline."""

import json
import logging

import numpy as np
import pytest
from conftest import REAL_DATA as REAL
from conftest import needs_real_data

from mavhealth.errors import InputError, MismatchError
from mavhealth.identity import VehicleIdentity, check_baseline, vehicle_identity
from mavhealth.ingest.records import Heartbeat, ParamValue
from mavhealth.ingest.sources import open_log
from mavhealth.pipeline import HealthMonitor, MonitorConfig
from mavhealth.runner import baseline_from_log, read_baseline, write_baseline
from mavhealth.steady import Baseline, baseline_outlier
from sitl_stub.__main__ import main as sim_main

PROTO = REAL / "rrc_ftc" / "prototype"
RATES_10HZ = "att=10,pos=10,servo=10,sys=1,ext=1"  # what an SD-card log has
QUAD_X = VehicleIdentity(autopilot=3, profile="from-log", motors=4,
                         frame=(("FRAME_CLASS", 1.0), ("FRAME_TYPE", 1.0)), sysid=1, board="BRD_TYPE 24",
                         sensors=(("INS_ACC_ID", 2621706.0), ("INS_GYR_ID", 2621706.0)))


def _baseline(identity, n=4, **kw):
    return Baseline((0.0,) * n, (0.05,) * n, 100, "base.json", identity.profile if identity else "", 10.0,
                    identity, **kw)


def test_a_baseline_json_keeps_the_vehicle_identity_and_the_accepted_outlier():
    b = _baseline(QUAD_X, outlier="motor 2 stands out, accepted on purpose")
    d = json.loads(json.dumps(b.to_json()))
    assert d["mavhealth_baseline"] == 2 and d["identity"]["frame_name"].startswith("quad-x")
    assert Baseline.from_json(d, "base.json") == b
    for field, value in (("autopilot", "3"), ("motors", 0), ("frame", {"FRAME_CLASS": "one"}), ("uid", 7)):
        with pytest.raises(InputError, match=f"identity.{field}"):
            Baseline.from_json({**d, "identity": {**d["identity"], field: value}}, "base.json")
    with pytest.raises(InputError, match="identity.motors: expected 4"):
        Baseline.from_json({**d, "identity": {**d["identity"], "motors": 6}}, "base.json")
    with pytest.raises(InputError, match="identity: expected an object"):
        Baseline.from_json({**d, "identity": [3, 4]}, "base.json")


def test_a_format_1_file_still_loads_but_is_said_to_be_unchecked(tmp_path, caplog):
    old = {"mavhealth_baseline": 1, "source": "good.bin", "vehicle": "from-log", "window_s": 10.0,
           "windows": 400, "loe": [0.1, -0.2, 0.0, 0.05], "sigma": [0.03, 0.02, 0.02, 0.04]}
    path = tmp_path / "old.json"
    path.write_text(json.dumps(old))
    with caplog.at_level(logging.WARNING):
        b = read_baseline(path, lambda: pytest.fail("a file is not measured again"))
    assert b.identity is None and b.loe == (0.1, -0.2, 0.0, 0.05)
    assert "format-1" in caplog.text and "cannot be checked" in caplog.text
    notes = check_baseline(b, QUAD_X, 10.0)
    assert len(notes) == 1 and "format-1" in notes[0] and "could not be checked" in notes[0]
    with pytest.raises(MismatchError, match="6 motors"):  # what format 1 did say is still checked
        check_baseline(Baseline.from_json({**old, "loe": [0.0] * 6, "sigma": [0.1] * 6}), QUAD_X)


def test_a_baseline_of_another_frame_is_refused_naming_the_field():
    hexa = VehicleIdentity(**{**QUAD_X.__dict__, "motors": 6,
                              "frame": (("FRAME_CLASS", 2.0), ("FRAME_TYPE", 1.0))})
    with pytest.raises(MismatchError) as err:
        check_baseline(_baseline(hexa, n=6), QUAD_X)
    msg = str(err.value)
    assert "\n" not in msg and "base.json" in msg and "same vehicle" in msg
    assert "motors 6 there, 4 here" in msg and "FRAME_CLASS 2 there, 1 here" in msg
    assert "hexa-x" in msg and "quad-x" in msg
    px4 = VehicleIdentity(autopilot=12, profile="from-log", motors=4, frame=(("SYS_AUTOSTART", 4001.0),))
    with pytest.raises(MismatchError, match="autopilot PX4 there, ArduPilot here"):
        check_baseline(_baseline(px4), QUAD_X)
    other_board = VehicleIdentity(**{**QUAD_X.__dict__, "sensors": (("INS_ACC_ID", 2753028.0),)})
    with pytest.raises(MismatchError, match="sensors INS_ACC_ID 2753028 there, 2621706 here"):
        check_baseline(_baseline(other_board), QUAD_X)
    with pytest.raises(MismatchError, match="10 s steady window, this run uses 5 s"):
        check_baseline(_baseline(QUAD_X), QUAD_X, window_s=5.0)


def test_what_one_side_does_not_know_is_not_compared_but_reported():
    assert check_baseline(_baseline(QUAD_X), QUAD_X) == [
        "the baseline base.json matches this vehicle in what both name, but could not be checked for uid "
        "(missing on the baseline or on this flight)"]
    sparse = VehicleIdentity(autopilot=3, motors=4, frame=(("FRAME_CLASS", 1.0),))
    notes = check_baseline(_baseline(sparse), QUAD_X)
    assert len(notes) == 1 and all(f in notes[0] for f in ("profile", "sysid", "board", "sensors", "uid",
                                                           "frame FRAME_TYPE"))
    flagged = check_baseline(_baseline(QUAD_X, outlier="motor 1 stands out, accepted on purpose"), QUAD_X)
    assert any("motor 1 stands out" in n for n in flagged)


def test_the_identity_comes_from_the_heartbeat_and_the_parameters():
    mon = HealthMonitor(None, MonitorConfig(health_basis="steady"))
    mon.feed(Heartbeat(mav_type=2, autopilot=3, armed=False, system_status=3))
    for name, value in (("FRAME_CLASS", 1), ("FRAME_TYPE", 1), ("SYSID_THISMAV", 7), ("BRD_TYPE", 24),
                        ("BRD_SERIAL_NUM", 0), ("INS_ACC_ID", 2621706), ("INS_GYR_ID", 0),
                        ("MOT_SPIN_MIN", 0.15)):
        mon.feed(ParamValue(name, float(value)))
    ident = vehicle_identity(mon)
    assert ident == VehicleIdentity(autopilot=3, profile="", motors=4, frame=(("FRAME_CLASS", 1.0),
                                    ("FRAME_TYPE", 1.0)), sysid=7, board="BRD_TYPE 24",
                                    sensors=(("INS_ACC_ID", 2621706.0),), uid="")
    mon.feed(ParamValue("BRD_SERIAL_NUM", 1234.0))
    assert vehicle_identity(mon).uid == "BRD_SERIAL_NUM 1234"
    assert vehicle_identity(mon, uid="0002abcd").uid == "0002abcd"


def test_a_motor_that_stands_out_refuses_the_baseline_unless_accepted(caplog):
    rng = np.random.default_rng(3)
    healthy = np.column_stack([0.02 * rng.standard_normal(200) + m for m in (-0.1, 0.0, 0.05, -0.05)])
    assert Baseline.from_windows(healthy, "good.bin").outlier == ""  # 0.14 below the strongest: kept
    faulted = healthy + np.array([0.0, 0.0, 0.3, 0.0])  # motor 3: 0.35 in effectiveness below motor 1
    with pytest.raises(InputError) as err:
        Baseline.from_windows(faulted, "cut.bin")
    assert "cut.bin" in str(err.value) and "motor 3 stands out" in str(err.value)
    assert "--accept-outlier" in str(err.value)
    with caplog.at_level(logging.WARNING):
        b = Baseline.from_windows(faulted, "cut.bin", allow_outlier=True)
    assert "motor 3 stands out" in b.outlier and "accepted on purpose" in caplog.text
    assert baseline_outlier([0.0, 0.0, 0.2, 0.0]) == ""  # at the warning level: not more than it
    assert baseline_outlier([0.0, 0.0, 0.3, 0.0], outlier_loe=0.35) == ""


def _sim(tmp_path, name, *args):
    path = tmp_path / f"{name}.tlog"
    assert sim_main(["--fast", "--tlog", str(path), "-q", "--rates", RATES_10HZ, *args]) == 0
    return path


def _steady():
    return HealthMonitor(None, MonitorConfig(health_basis="steady"))


@pytest.mark.slow
def test_a_simulated_flight_with_motor_3_at_0_35_is_no_baseline_a_healthy_one_is(tmp_path):
    faulted = _sim(tmp_path, "m3", "--duration", "60", "--fault", "3:step:0.35@5")
    with pytest.raises(InputError, match=r"motor 3 stands out: its steady LOE is 0\.3[45]"):
        baseline_from_log(open_log(faulted), _steady(), faulted.name)
    kept = baseline_from_log(open_log(faulted), _steady(), faulted.name, allow_outlier=True)
    assert "motor 3" in kept.outlier
    healthy = _sim(tmp_path, "ok", "--mission", "hover", "--duration", "30", "--seed", "4")
    b = baseline_from_log(open_log(healthy), _steady(), healthy.name)
    assert b.outlier == "" and b.identity.profile == "sitl-quad" and b.identity.board == "simulator"
    assert b.identity.frame == (("FRAME_CLASS", 1.0), ("FRAME_TYPE", 1.0)) and b.identity.autopilot == 3
    write_baseline(tmp_path / "ok.json", b)
    assert read_baseline(tmp_path / "ok.json", _steady) == b


def _known(path, max_records=200_000) -> HealthMonitor:
    """A monitor fed a log until its vehicle is known (its profile chosen at the first airborne step)."""
    mon = _steady()
    for k, (rec, _) in enumerate(open_log(path)):
        mon.feed(rec)
        if mon.profile is not None or k > max_records:
            break
    assert mon.profile is not None
    return mon


@pytest.mark.slow
@needs_real_data
def test_a_simulator_baseline_is_refused_on_a_real_airframe_and_one_real_airframe_on_another(tmp_path):
    sim = _sim(tmp_path, "sim", "--mission", "hover", "--duration", "30")
    base = baseline_from_log(open_log(sim), _steady(), sim.name)
    proto = _known(PROTO / "Hover_25_mm_cut_hover_25_mm_cut_hover_1.BIN")
    with pytest.raises(MismatchError, match="profile 'sitl-quad' there, 'from-log' here") as err:
        check_baseline(base, vehicle_identity(proto), proto.cfg.steady_window_s)
    assert "same vehicle" in str(err.value) and "board simulator" in str(err.value)
    # the prototype quad's identity against ArduPilot SITL's quad (both from-log, quad-x, sysid 1)
    proto_base = Baseline((0.0,) * 4, (0.05,) * 4, 100, "good_prop.BIN", "from-log", 10.0,
                          vehicle_identity(proto))
    sitl = _known(REAL / "rrc_ftc" / "sim" / "quad-x_m1.bin")
    with pytest.raises(MismatchError, match="sensors INS_ACC_ID 2621706 there, 2753028 here"):
        check_baseline(proto_base, vehicle_identity(sitl))
    # the same airframe on another flight: accepted, with what could not be checked said
    good = _known(PROTO / "Straight_line_good_prop_straight_line_good_prop_straight_line_1.BIN")
    assert check_baseline(proto_base, vehicle_identity(good)) == [
        "the baseline good_prop.BIN matches this vehicle in what both name, but could not be checked for uid "
        "(missing on the baseline or on this flight)"]


@pytest.mark.slow
@needs_real_data
@pytest.mark.parametrize("log, refused", [("Hover_25_mm_cut_hover_25_mm_cut_hover_1.BIN", "motor 1"),
                                          ("Hover_good_prop_hover_good_prop_hover_1.BIN", None)])
def test_the_real_25_mm_cut_is_no_baseline_the_good_propeller_is(log, refused):
    if refused:
        with pytest.raises(InputError, match=f"{refused} stands out"):
            baseline_from_log(open_log(PROTO / log), _steady(), log)
    else:
        b = baseline_from_log(open_log(PROTO / log), _steady(), log)
        assert b.outlier == "" and b.identity.board == "BRD_TYPE 24" and b.identity.sysid == 1
