"""The robust ATSUKF against the independent simulator: the right motor, in time, and quiet without a fault.

Seeds 7–9 are not the ones the filter's settings were chosen on (101–103)."""

import json

import numpy as np
import pytest

from bench.harness import metrics, run_filter
from bench.stub_truth import run_stub_truth
from mavhealth.filters import FilterConfig
from mavhealth.model import MAVLINK12, ModelParams
from mavhealth.thrust import MotorLag
from mavhealth.vehicle import load_profile

PROFILE = load_profile("sitl-quad")
MODEL = ModelParams.from_profile(PROFILE)


def _estimate(faults, seed, duration=16.0):
    run = run_stub_truth(faults, duration, seed=seed)
    cfg = FilterConfig(r=run.r_diag(), q_loe=1e-7)
    fr = run_filter("atsukf", MODEL, MAVLINK12, cfg, run.t_s, run.commands(PROFILE, 0.01), run.y)
    assert fr.diverged_at_s is None
    return run, fr


@pytest.mark.slow
@pytest.mark.parametrize("motor, size, seed", [(2, 0.4, 7), (3, 0.3, 8)])
def test_atsukf_finds_a_step_fault_on_the_right_motor(motor, size, seed):
    run, fr = _estimate([f"{motor}:step:{size}@10"], seed)
    m = metrics(run.t_s, fr.loe, run.loe, 10.0)
    assert m["detect_delay_s"] <= 0.3
    assert m["crosstalk"] <= 0.10
    assert m["false_alarm"] <= 0.03
    i = np.searchsorted(run.t_s, 12.0)
    assert int(np.argmax(fr.loe[i])) == motor - 1
    assert abs(fr.loe[-1, motor - 1] - size) <= 0.03


@pytest.mark.slow
def test_atsukf_is_quiet_without_a_fault():
    run, fr = _estimate([], 9, duration=12.0)
    assert np.abs(fr.loe[run.t_s >= 5.0]).max() < 0.03


def test_motor_lag_mean_thrust_over_a_step():
    lag = MotorLag(0.03, [0.3, 0.3])
    mean = lag.advance([0.5, 0.3], 0.01)
    # exact: the mean of 0.5 − 0.2·e^(−t/τ) over [0, dt]
    expected = 0.5 - 0.2 * 0.03 / 0.01 * (1 - np.exp(-0.01 / 0.03))
    assert mean[0] == pytest.approx(expected, rel=1e-12)
    assert mean[1] == 0.3
    assert lag.state[0] == pytest.approx(0.5 - 0.2 * np.exp(-0.01 / 0.03), rel=1e-12)
    assert np.all(MotorLag(0.0, [0.1]).advance([0.7], 0.01) == [0.7])


@pytest.mark.slow
def test_quick_paper_bench_writes_the_agreed_rows(tmp_path):
    from bench import paper_scenarios

    assert paper_scenarios.main(["--quick", "--no-figures", "--out", str(tmp_path)]) == 0
    rows = json.loads((tmp_path / "paper_scenarios_quick.json").read_text())
    assert rows and all(list(r) == paper_scenarios.FIELDS for r in rows)
    assert {r["filter"] for r in rows} == {"tsukf", "atsukf-paper", "atsukf"}
    assert (tmp_path / "paper_scenarios_quick.md").read_text().count("| stub |") == len(rows)


@pytest.mark.slow
def test_demo_raises_the_warning_on_motor_1(tmp_path, capsys):
    from mavhealth.cli import main

    rc = main(["demo", "--duration", "36", "--speed", "4", "--seed", "3", "--fault", "1:step:0.4@15",
               "--logs", str(tmp_path)])
    assert rc == 0
    out = capsys.readouterr().out
    alerts = [line for line in out.splitlines() if "STATUSTEXT" in line]
    assert len(alerts) == 1 and "Motor 1 LOE" in alerts[0] and "WARNING" in alerts[0]
    assert 15.0 <= float(alerts[0].split()[0]) <= 16.0
    summary = json.loads((tmp_path / "demo.summary.json").read_text())
    assert summary["motors"][0]["first_warning_s"] is not None
    assert (tmp_path / "demo.mcap").stat().st_size > 0


def test_cli_refuses_a_bad_fault_spec(capsys):
    from mavhealth.cli import main

    assert main(["demo", "--fault", "9:step:0.4@30", "--duration", "1"]) == 2
    err = capsys.readouterr().err
    assert "9:step:0.4@30" in err or "motor" in err
