"""Issue 8's defects end to end on the simulator: no alert on a motor that is not faulted, the faulted
motor named first. Seeds here are not the ones anything was tuned on."""

import json

import pytest

from mavhealth.cli import main
from sitl_stub.__main__ import main as sim_main


def _tlog(tmp_path_factory, name, *args):
    path = tmp_path_factory.mktemp("tlogs") / f"{name}.tlog"
    assert sim_main(["--fast", "--tlog", str(path), "-q", *args]) == 0
    return path


def _alerts(path, tmp_path, *extra):
    mcap = tmp_path / f"{path.stem}.mcap"
    main(["replay", str(path), "--mcap", str(mcap), *extra])
    return json.loads(mcap.with_suffix(".summary.json").read_text())["alerts"]


@pytest.mark.slow
@pytest.mark.parametrize("motor", [1, 3])
def test_a_step_on_one_motor_in_a_still_hover_names_only_that_motor(tmp_path_factory, tmp_path, motor):
    """Every motor sat at the same integer PWM before the fault: that was called OUTPUT FROZEN on a
    healthy motor 0.04 s after the fault, and the run's worst alert named it."""
    path = _tlog(tmp_path_factory, f"step{motor}", "--duration", "45", "--fault", f"{motor}:step:0.35@30",
                 "--seed", "31")
    alerts = _alerts(path, tmp_path)
    assert alerts, "the fault was not seen"
    assert {a["motor"] for a in alerts} == {motor}, alerts
