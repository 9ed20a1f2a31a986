"""A motor the flight's steady balance reads as weak as a warned one is not called healthy without a
baseline (:func:`mavhealth.sinks.summary.verdict.add_balance`): hand-built summaries for the rule, and
the simulated flight that showed the silent miss — an anonymous quad whose motor 2 is 35 % weak from
take-off, identified from that same flight (the identification takes the weakness in as the airframe's),
which the filter and the balance's own level both called healthy."""

from __future__ import annotations

import copy
import json

import pytest

from mavhealth.cli import main
from mavhealth.estimate.balance import Balance, judge_balance
from mavhealth.health import HealthConfig
from mavhealth.sinks.summary.verdict import add_balance
from sitl_stub.__main__ import main as sim_main


def _summary(verdicts=("healthy",) * 4) -> dict:
    return {"verdict": "healthy", "verdict_reason": "every motor judged healthy", "input": {"stopped": None},
            "motors": [{"motor": i + 1, "verdict": v, "judged_s": 60.0, "not_judged": {}}
                       for i, v in enumerate(verdicts)]}


def _balance(loes, sigma=0.15, unclear=None, level="healthy") -> dict:
    unclear = [loe >= 0.2 for loe in loes] if unclear is None else unclear
    return {"samples": 3000, "span_s": 100.0, "rate_hz": 25.0, "why": None, "sigma_airframe": sigma,
            "motors": [{"eff": 1.0 - loe, "loe": loe, "se": 0.0, "sigma": sigma, "level": level,
                        "unclear": u} for loe, u in zip(loes, unclear, strict=True)]}


def test_judge_balance_marks_a_motor_as_weak_as_a_warning_but_inside_the_airframe_spread():
    b = Balance(eff=(1.0, 0.65, 1.0, 1.0), loe=(0.0, 0.35, 0.0, 0.0), se=(0.0,) * 4, samples=3000,
                span_s=100.0, rate_hz=25.0)
    out = judge_balance(b, HealthConfig())
    assert [m["level"] for m in out["motors"]] == ["healthy"] * 4  # 0.35 - 2 x 0.15 < 0.2
    assert [m["unclear"] for m in out["motors"]] == [False, True, False, False]
    out = judge_balance(b, HealthConfig(warning=0.4, critical=0.6))  # the run's own level counts
    assert not any(m["unclear"] for m in out["motors"])
    strong = Balance(eff=(1.0, 0.4, 1.0, 1.0), loe=(0.0, 0.6, 0.0, 0.0), se=(0.0,) * 4, samples=3000,
                     span_s=100.0, rate_hz=25.0)
    m2 = judge_balance(strong, HealthConfig())["motors"][1]
    assert m2["level"] == "warning" and not m2["unclear"]  # warned by the balance itself: not "unclear"


def test_an_unclear_motor_is_not_healthy_and_the_vehicle_not_judged():
    s = _summary()
    add_balance(s, _balance([0.0, 0.35, 0.05, 0.1]), low_rate=False)
    assert [m["verdict"] for m in s["motors"]] == ["healthy", "not judged", "healthy", "healthy"]
    assert "0.35" in s["motors"][1]["unclear"] and "--baseline" in s["motors"][1]["unclear"]
    assert s["verdict"] == "not judged"
    assert s["verdict_reason"].startswith("motor 2 as weak as a warning on the flight's balance")


def test_below_the_warning_level_healthy_stays_healthy():
    s = _summary()
    add_balance(s, _balance([0.0, 0.19, 0.05, 0.1]), low_rate=False)
    assert s["verdict"] == "healthy" and all(m["verdict"] == "healthy" for m in s["motors"])
    assert not any("unclear" in m for m in s["motors"])


def test_a_baseline_or_an_alert_keeps_its_verdict():
    s = _summary()
    add_balance(s, _balance([0.0, 0.35, 0.0, 0.0]), low_rate=False, baseline=True)
    assert s["verdict"] == "healthy"  # against a baseline the airframe's own pattern is known
    s = _summary(("healthy", "warning", "healthy", "healthy"))
    s["verdict"], s["verdict_reason"] = "warning", "motor 2 warning"
    add_balance(s, _balance([0.0, 0.35, 0.0, 0.0]), low_rate=False)
    assert s["verdict"] == "warning" and s["motors"][1]["verdict"] == "warning"


def test_a_short_judged_motor_and_an_unclear_one_are_both_named():
    s = _summary(("not judged", "healthy", "healthy", "healthy"))
    add_balance(s, _balance([0.0, 0.3, 0.0, 0.0]), low_rate=False)
    assert s["verdict"] == "not judged"
    assert "motor 1 judged for less than 5 s" in s["verdict_reason"]
    assert "motor 2 as weak as a warning" in s["verdict_reason"]


def test_a_slow_stream_judged_on_its_balance_follows_the_same_rule():
    s = _summary()
    add_balance(s, _balance([0.39, 0.0, 0.06, 0.13]), low_rate=True)
    assert s["health_basis"] == "balance"
    assert [m["verdict"] for m in s["motors"]] == ["not judged", "healthy", "healthy", "healthy"]
    assert s["verdict"] == "not judged"
    s = _summary()
    add_balance(s, _balance([0.1, 0.0, 0.06, 0.13]), low_rate=True)
    assert s["verdict"] == "healthy"


def test_the_input_is_not_changed_for_the_next_reader():
    b = _balance([0.0, 0.35, 0.0, 0.0])
    before = copy.deepcopy(b)
    add_balance(_summary(), b, low_rate=False)
    assert b == before


@pytest.mark.parametrize("fault, verdict, named", [("2:step:0.35@0", "not judged", [2]),
                                                   (None, "healthy", [])])
def test_a_motor_weak_from_take_off_on_an_identified_quad_is_not_called_healthy(tmp_path, capsys, fault,
                                                                                 verdict, named):
    """The silent miss: before the rule the weak flight's verdict was healthy (exit 0); the same airframe
    without the fault stays healthy (the rule does not cost a healthy flight its verdict)."""
    tlog = tmp_path / "anon.tlog"
    args = ["--fast", "--anonymous", "--tlog", str(tlog), "--mission", "box", "--duration", "120",
            "--seed", "21", "-q"]
    assert sim_main(args + (["--fault", fault] if fault else [])) == 0
    rc = main(["replay", str(tlog), "--logs", str(tmp_path), "-q"])
    out = capsys.readouterr().out
    assert rc == (2 if verdict == "not judged" else 0), out[-1500:]
    s = json.loads((tmp_path / "anon.summary.json").read_text())
    assert s["verdict"] == verdict
    assert [m["motor"] for m in s["motors"] if m.get("unclear")] == named
    assert s["alerts"] == []  # no alert either way: the rule changes the verdict, not the alerts


def test_healthy_but_for_the_rule_is_marked_for_the_fleet_on_both_bases():
    """``unclear_only``: the flight would be healthy but for the balance rule — the drift's baseline takes
    it — whether the filter judged it or, on a slow stream, the balance alone."""
    for low_rate in (False, True):
        s = _summary()
        add_balance(s, _balance([0.0, 0.35, 0.0, 0.0]), low_rate=low_rate)
        assert s["verdict"] == "not judged" and s["unclear_only"] is True, low_rate
        s = _summary(("not judged", "healthy", "healthy", "healthy"))  # motor 1 too short as well
        add_balance(s, _balance([0.0, 0.35, 0.0, 0.0], level="healthy") if not low_rate
                    else {**_balance([0.0, 0.35, 0.0, 0.0]), "motors": None}, low_rate=low_rate)
        assert s.get("unclear_only") in (False, None), low_rate
    s = _summary()
    add_balance(s, _balance([0.0, 0.1, 0.0, 0.0]), low_rate=True)
    assert "unclear_only" not in s  # nothing unclear: the key is left out
