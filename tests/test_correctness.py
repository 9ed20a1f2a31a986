"""Issue 8's defects end to end on the simulator: no alert on a motor that is not faulted, the faulted
motor named first. Seeds here are not the ones anything was tuned on."""

import json

import pytest
from tlogs import sim_tlog

from mavhealth.cli import main


def _alerts(path, tmp_path, *extra):
    mcap = tmp_path / f"{path.stem}.mcap"
    main(["replay", str(path), "--mcap", str(mcap), *extra])
    return json.loads(mcap.with_suffix(".summary.json").read_text())["alerts"]


@pytest.mark.slow
@pytest.mark.parametrize("motor", [1, 3])
def test_a_step_on_one_motor_in_a_still_hover_names_only_that_motor(tmp_path_factory, tmp_path, motor):
    """Every motor sat at the same integer PWM before the fault: that was called OUTPUT FROZEN on a
    healthy motor 0.04 s after the fault, and the run's worst alert named it."""
    path = sim_tlog(tmp_path_factory, f"step{motor}", "--duration", "45", "--fault", f"{motor}:step:0.35@30",
                 "--seed", "31")
    alerts = _alerts(path, tmp_path)
    assert alerts, "the fault was not seen"
    assert {a["motor"] for a in alerts} == {motor}, alerts


def _judge_mid_flight(fast_loe, frac):
    """The judgement of a simulator quad as it stands mid-flight (the parts the output rules read)."""
    import numpy as np

    from mavhealth.config import MonitorConfig
    from mavhealth.judge.judge import HealthJudge
    from mavhealth.vehicle import load_profile

    judge = HealthJudge(MonitorConfig(), load_profile("sitl-quad"), [], identity=lambda: None)
    judge.outputs.take(np.asarray(frac, dtype=float), floor_us=1000.0)
    judge.fast_loe = [float(v) for v in fast_loe]
    return judge


def test_the_opposite_motor_at_its_floor_is_the_controllers_answer_to_a_loss_the_model_sees():
    """Motor 1 loses thrust; the controller asks all of it and drives motor 2 to its floor. The filter
    puts 0.35 on motor 1 so far — below the critical level, but with its output at the top that loss
    is what explains motor 2's floor: motor 2 must not be named."""
    judge = _judge_mid_flight([0.35, 1.0, 0.0, 0.0], [1.0, 0.0, 0.5, 0.5])
    assert list(judge.explained_low(50.0)) == [False, True, True, True]


def test_a_motor_at_its_floor_does_not_explain_another_one_at_its_floor():
    """Motor 1 switched off (output at the floor); the controller drives its opposite, motor 2, down
    too, and the filter reads LOE 1.0 on motor 2, whose thrust is unobservable at the floor. That
    must not excuse motor 1: it is the failure."""
    judge = _judge_mid_flight([1.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.6, 0.6])
    assert not judge.explained_low(50.0)[0]


def test_a_critical_is_confirmed_by_the_output_at_its_top_within_half_a_second():
    """After a loss the demand on the weak motor swings about its top (RflyMAD HIL: 0.17 s at the top,
    0.15 s off it): the confirmation must not lapse on every swing."""
    judge = _judge_mid_flight([0.9, 0.0, 0.0, 0.0], [1.0, 0.1, 0.5, 0.5])
    assert judge.top_recently(50.0)[0]
    judge.outputs.frac = [f * 0.5 for f in judge.outputs.frac]
    assert judge.top_recently(50.4)[0] and not judge.top_recently(50.6)[0]
