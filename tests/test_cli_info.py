"""``mavhealth info LOG``: what a log is and whether mavhealth can judge it, without a replay — on simulator
tlogs (a known profile, one built from the parameters, a stream too slow for the filter) and on real
ArduPilot .bin, PX4 .ulg and ArduPilot tlogs."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import REAL_DATA, needs_real_data

from mavhealth.cli import main
from mavhealth.cli.info import format_info, log_info

REPO = Path(__file__).resolve().parents[1]
FAST_S = 5.0  # info reads a 2 MB real log in about a second; no filter runs


def _sim(d: Path, name: str, *args: str) -> Path:
    tlog = d / f"{name}.tlog"
    subprocess.run([sys.executable, "-m", "sitl_stub", "--fast", "--tlog", str(tlog), "--mission",
                    "takeoff-hover-land", "--seed", "2", "-q", *args], cwd=REPO, check=True, timeout=60)
    return tlog


@pytest.fixture(scope="module")
def sims(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("info")
    return {"quad": _sim(d, "quad", "--duration", "30"),
            "hexa": _sim(d, "hexa", "--duration", "30", "--frame", "hexa"),
            "slow": _sim(d, "slow", "--duration", "30", "--rates", "att=2,pos=2,servo=2")}


def test_a_simulator_quad_is_judged_with_its_known_profile(sims, capsys):
    t0 = time.monotonic()
    assert main(["info", str(sims["quad"])]) == 0
    assert time.monotonic() - t0 < FAST_S
    out = capsys.readouterr().out
    assert "judged      yes, with the known profile sitl-quad" in out
    info = log_info(sims["quad"])
    assert (info.kind, info.autopilot, info.vehicle_type) == ("tlog", "ArduPilot", "QUADROTOR")
    assert info.n_motors == 4
    assert info.frame.startswith("quad-x")
    assert (info.can_judge, info.basis, info.profile) == (True, "profile", "sitl-quad")
    assert info.rates_hz == {"attitude": 50.0, "local_position": 25.0, "servo_outputs": 25.0}
    assert info.duration_s == pytest.approx(30.0, abs=0.1)
    # the flight gate of a replay: takeoff after a few seconds on the ground, landing before the end
    assert info.airborne_from == "flight gate" and 15.0 < info.airborne_s < info.armed_s < info.duration_s


def test_airborne_time_is_the_replays(sims, tmp_path):
    assert main(["replay", str(sims["quad"]), "--logs", str(tmp_path)]) in (0, 1)
    summary = json.loads((tmp_path / "quad.summary.json").read_text())
    assert log_info(sims["quad"]).airborne_s == pytest.approx(summary["airborne_s"], abs=0.5)


def test_a_hexa_is_judged_with_a_vehicle_built_from_its_parameters(sims, capsys):
    assert main(["info", str(sims["hexa"]), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert (info["vehicle_type"], info["n_motors"], info["basis"]) == ("HEXAROTOR", 6, "log parameters")
    assert info["can_judge"] is True and info["why"] == ""
    assert any("FRAME_CLASS 2" in t for t in info["taken"])
    assert any("MOT_THST_HOVER" in t for t in info["taken"])
    assert any(a.startswith("mass") for a in info["assumed"])


def test_a_stream_too_slow_for_the_filter_is_judged_on_its_balance(sims):
    info = log_info(sims["slow"])
    assert info.rates_hz["attitude"] == pytest.approx(2.0)
    assert (info.can_judge, info.basis) == (True, "balance")
    assert "steady balance only" in format_info(info)


def test_a_profile_of_another_motor_count_cannot_judge_it_exit_1(sims, capsys):
    assert main(["info", str(sims["hexa"]), "--vehicle", "sitl-quad"]) == 1
    out = capsys.readouterr().out
    assert "judged" in out and "no: cannot be modelled" in out and "4 motors" in out


@pytest.mark.parametrize("make, expected", [
    (lambda d: d / "missing.tlog", "no such file"),
    (lambda d: d, "is a directory"),
    (lambda d: (d / "noise.tlog").write_bytes(bytes(range(256)) * 20) and d / "noise.tlog", "no usable"),
    (lambda d: (d / "text.log").write_text("FMT, 128, 89, FMT, BBnNZ\n") and d / "text.log", "text log"),
])
def test_a_log_that_cannot_be_read_is_one_line_and_exit_2(tmp_path, capsys, make, expected):
    assert main(["info", str(make(tmp_path))]) == 2
    captured = capsys.readouterr()
    assert captured.err.startswith("mavhealth: ") and captured.err.count("\n") == 1
    assert expected in captured.err and captured.out == ""


def _real(rel: str) -> Path:
    path = REAL_DATA / rel
    if not path.is_file():
        pytest.skip(f"{rel} is not in {REAL_DATA}")
    return path


@needs_real_data
def test_a_real_dataflash_bin():
    t0 = time.monotonic()
    info = log_info(_real("rrc_ftc/prototype/Hover_good_prop_hover_good_prop_hover_1.BIN"))
    assert time.monotonic() - t0 < FAST_S
    assert (info.kind, info.autopilot, info.vehicle_type, info.n_motors) == ("dataflash", "ArduPilot",
                                                                            "QUADROTOR", 4)
    assert info.firmware.startswith("ArduCopter V4.1.3") and info.board.startswith("board ")
    assert info.frame.startswith("quad-x")
    assert (info.can_judge, info.basis) == (True, "log parameters")
    assert info.rates_hz["attitude"] == pytest.approx(10.0, rel=0.05)
    assert 50.0 < info.airborne_s < info.armed_s < info.duration_s < 100.0


@needs_real_data
def test_a_real_ulog():
    t0 = time.monotonic()
    info = log_info(_real("rflymad/TestCase_1_1000000000.ulg"))
    assert time.monotonic() - t0 < FAST_S
    assert (info.kind, info.autopilot, info.n_motors) == ("ulog", "PX4", 4)
    assert info.firmware.startswith("PX4 v1.12")
    assert (info.can_judge, info.basis) == (True, "log parameters")
    assert any("MPC_THR_HOVER" in t for t in info.taken)
    assert info.rates_hz["attitude"] > 10.0 and info.airborne_s > 10.0


@needs_real_data
def test_a_real_tlog_with_a_slow_stream(capsys):
    path = _real("phoenix/mission1_2018-09-17_16-44-06.tlog")
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "APM:Copter V3.5.7" in out and "steady balance only" in out
    info = log_info(path)
    assert info.boots == 2 and info.rates_hz["attitude"] < 4.0 and info.basis == "balance"


@needs_real_data
def test_a_real_tlog_of_a_plane_cannot_be_judged(capsys):
    path = _real("misc/UAVLogViewer_vtol.tlog")
    assert main(["info", str(path), "--json"]) == 1
    info = json.loads(capsys.readouterr().out)
    assert info["can_judge"] is False and "FIXED_WING" in info["why"] and "multirotors" in info["why"]
    assert info["firmware"].startswith("ArduPlane")


def test_every_tools_option_has_help():
    import argparse

    from mavhealth.cli.tools import add_tool_parsers

    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers()
    add_tool_parsers(sub)
    for name, parser in sub.choices.items():
        for action in parser._actions:
            assert action.help, f"{name}: {action.dest} has no help"
