"""The steady basis asks the model-free balance before it warns, and rises to critical only with the
output at its top (mavhealth.judge.basis, mavhealth.steady)."""

import json

import numpy as np
import pytest

from mavhealth.config import MonitorConfig
from mavhealth.estimate.balance import BalanceTracker, null_distribution
from mavhealth.events import NOT_JUDGED_BALANCE
from mavhealth.health import HealthConfig, HealthTracker
from mavhealth.judge.judge import HealthJudge
from mavhealth.vehicle import load_profile

RATE_HZ = 25.0


def _quad():
    return load_profile("sitl-quad")


def _frac(eff, c=0.45):
    """The thrust fractions that hold a quad level with effectiveness ``eff`` at collective ``c``."""
    w, _ = null_distribution(_quad())
    return c * w / np.asarray(eff, dtype=float)


def test_the_recent_balance_names_the_weak_motor_of_the_last_seconds():
    t = BalanceTracker(_quad())
    for k in range(int(40 * RATE_HZ)):  # healthy for 20 s, then motor 2 at 0.6 of its thrust
        s = k / RATE_HZ
        t.add(s, _frac([1.0, 1.0 if s < 20.0 else 0.6, 1.0, 1.0]))
    assert t.recent_loe(10.0) == pytest.approx([0.0, 0.4, 0.0, 0.0], abs=1e-9)


def test_the_recent_balance_cannot_speak_when_most_of_its_frames_are_saturated():
    """A weak motor near its top makes its frames unusable: the few usable ones left would be those from
    before the loss, so the balance says nothing instead of 'healthy'."""
    t = BalanceTracker(_quad())
    for k in range(int(30 * RATE_HZ)):
        s = k / RATE_HZ
        f = _frac([1.0] * 4) if s < 22.0 else np.array([0.4, 0.99, 0.4, 0.4])
        t.add(s, f)
    assert t.recent_loe(10.0) is None
    t.off()  # landed: nothing recent
    assert t.recent_loe(10.0) is None


def test_a_level_may_be_capped_on_its_way_up_but_not_pulled_down_by_the_cap():
    h = HealthConfig()
    tr = HealthTracker(2, h)
    for k in range(10):
        tr.update(0.1 * k, [0.9, 0.9], [0.05, 0.05], rise_to=[1, 2])
    assert tr.levels() == ["warning", "critical"]
    for k in range(10, 20):  # the cap tightens: a motor already critical stays while its LOE holds
        tr.update(0.1 * k, [0.9, 0.9], [0.05, 0.05], rise_to=[1, 1])
    assert tr.levels() == ["warning", "critical"]


def _steady_judge(baseline=None):
    from mavhealth.identity import VehicleIdentity

    cfg = MonitorConfig(health_basis="steady", baseline=baseline)
    balance = BalanceTracker(_quad())
    judge = HealthJudge(cfg, _quad(), [], identity=lambda: VehicleIdentity(motors=4), balance=balance)
    return judge, balance


def _fly(judge, balance, loe_raw, eff, seconds=20.0):
    """``seconds`` of steady flight: the filter reads ``loe_raw`` every step, the outputs hold the
    balance of effectiveness ``eff`` (never at their top). Returns the alerts and the last reasons."""
    alerts, reasons = [], ()
    f = _frac(eff)
    for k in range(int(seconds * RATE_HZ)):
        s = k / RATE_HZ
        judge.outputs.take(f, floor_us=1000.0)
        balance.add(s, f)
        a, reasons = judge.airborne(s, [float(v) for v in loe_raw], [0.05] * 4, settled=True)
        alerts += a
    return alerts, reasons


def test_a_loss_the_assumed_model_puts_on_the_wrong_motors_is_not_alerted():
    """The raw LOE of a flight whose motor 2 was 0.39 weak from take-off, on an airframe unlike the
    assumed one (bench/fleet's degrading vehicle): motors 3 and 4 read 0.78 and 0.83 against the
    strongest, where the balance says motor 2. That raised a warning on 3 and a critical on 4."""
    judge, balance = _steady_judge()
    alerts, reasons = _fly(judge, balance, [-0.40, 0.19, 0.70, 0.76], [1.0, 0.61, 1.0, 1.0])
    assert [a for a in alerts if a.motor in (3, 4)] == []
    assert reasons[2] == reasons[3] == NOT_JUDGED_BALANCE
    assert np.isnan(judge.loe[2:]).all()  # not judged: not shown as a value


def test_a_steady_loss_the_balance_agrees_on_warns_but_is_critical_only_at_the_top():
    judge, balance = _steady_judge()
    alerts, _ = _fly(judge, balance, [0.0, 0.0, 0.85, 0.0], [1.0, 1.0, 0.5, 1.0])  # its output 0.9
    assert [(a.motor, a.level) for a in alerts] == [(3, "warning")]
    assert judge.levels()[2] == "warning"


def test_with_a_baseline_the_balance_does_not_veto():
    """A baseline compares the vehicle with itself; the balance compares a motor with the strongest of
    an airframe whose own pattern it does not know, so it would veto a baseline's smaller losses."""
    from mavhealth.steady import Baseline

    base = Baseline((0.0, 0.0, 0.0, 0.0), (0.05, 0.05, 0.05, 0.05), 400, "healthy.bin")
    judge, balance = _steady_judge(base)
    alerts, _ = _fly(judge, balance, [0.0, 0.0, 0.45, 0.0], [1.0, 1.0, 1.0, 1.0])
    assert [(a.motor, a.level) for a in alerts] == [(3, "warning")]


@pytest.mark.slow
def test_the_fleets_degrading_vehicle_is_warned_on_its_weak_motor_not_its_neighbours(tmp_path):
    """End to end, the flight that raised the false critical: motor 2 0.39 weak from take-off on an
    anonymous airframe the assumed model does not fit."""
    from mavhealth.cli import main
    from sitl_stub.__main__ import main as sim_main

    tlog = tmp_path / "weak2.tlog"
    assert sim_main(["--fast", "--anonymous", "--mission", "box", "--duration", "60", "--seed", "71720",
                     "--airframe", "mass=1.21,inertia=0.41,arm=1.22,thrust=1.20,yaw=1.33,lag=0.024,"
                     "delay=0.032,cg=6,spread=0.048,drag=1.05", "--airframe-seed", "7107",
                     "--fault", "2:step:0.39@0", "--tlog", str(tlog)]) == 0
    assert main(["replay", str(tlog), "--logs", str(tmp_path)]) in (0, 1)  # 1: a warning was raised
    summary = json.loads((tmp_path / "weak2.summary.json").read_text())
    levels = {m["motor"]: m["verdict"] for m in summary["motors"]}
    assert all(levels[m] in ("healthy", "not judged") for m in (1, 3, 4)), levels
    assert levels[2] in ("healthy", "warning")  # 0.39 weak: above the warning level, not critical
    assert summary["motors"][1]["balance"]["loe"] == pytest.approx(0.39, abs=0.05)


def test_the_recent_balance_keeps_as_long_a_window_as_the_run_asks_for():
    """A 20 s steady window asks the balance for 20 s: the tracker must keep that much, not 10 s (a
    loss of the last 8 s is then the minority of the window, and the median still reads healthy)."""
    t = BalanceTracker(_quad(), recent_s=20.0)
    for k in range(int(40 * RATE_HZ)):
        s = k / RATE_HZ
        t.add(s, _frac([1.0, 1.0 if s < 32.0 else 0.6, 1.0, 1.0]))
    assert t.recent_loe(20.0) == pytest.approx([0.0] * 4, abs=1e-9)
    assert t.recent_loe(10.0) == pytest.approx([0.0, 0.4, 0.0, 0.0], abs=1e-9)
