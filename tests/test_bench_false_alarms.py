"""bench/false_alarms.py: its judgement of alerts on the truth, and two short flights end to end."""

from __future__ import annotations

import json
import shlex
import subprocess
import sys

from bench import false_alarms as fa


def _alert(t, motor, level="warning", loe=0.3, text=None):
    return {"t_s": t, "motor": motor, "level": level, "loe": loe,
            "text": text or f"Motor {motor} LOE {loe:.2f} {level.upper()}"}


def test_cases_use_held_out_seeds_and_quick_is_a_subset():
    full, quick = fa.all_cases(False), fa.all_cases(True)
    free = [c for c in full if c["motor"] is None]
    faulted = [c for c in full if c["motor"] is not None]
    assert all(c["seed"] >= 1000 for c in free) and all(c["seed"] >= 2000 for c in faulted)
    assert {c["mission"] for c in free} == set(fa.DURATION)
    assert all(sum(c["mission"] == m for c in free) >= 30 for m in fa.DURATION)
    assert {(c["motor"], c["case"]) for c in faulted} == {(m, k) for m in (1, 2, 3, 4) for k in fa.FAULTS}
    assert len({c["run"] for c in full}) == len(full)
    assert all(len({c["t_fault_s"] for c in faulted if c["mission"] == m}) == 3 for m in fa.DURATION)
    landing = {"hover": 60.0, "takeoff-hover-land": 46.0, "box": 76.0}  # the ramp is capped before it
    assert all(c["t_fault_s"] + 10.0 <= landing[c["mission"]] for c in faulted)
    assert all(c in full for c in quick) and len(quick) == 10
    ramp = next(c for c in faulted if c["case"].startswith("ramp"))
    assert ramp["t_warning_true_s"] == ramp["t_fault_s"] + 4.0


def test_evaluate_flags_every_alert_that_the_truth_does_not_explain():
    case = fa.make_case("takeoff-hover-land", 2000, "step 0.4", 2, t_fault_s=25.0)
    alerts = [_alert(10.0, 1, "critical", None, "Motor 1 OUTPUT FROZEN"), _alert(24.0, 2),
              _alert(25.3, 2), _alert(40.0, 3), _alert(45.0, 3, "ok", 0.1)]
    r = fa.evaluate(case, alerts)
    assert [a["why"] for a in r["offending"]] == ["unfaulted motor", "faulted motor before onset",
                                                  "unfaulted motor"]
    assert r["first_named"] == 1 and r["first_right"] is False
    assert r["warned"] and r["delay_s"] == 0.3 and r["first_alert"] == "Motor 2 LOE 0.30 WARNING"
    clean = fa.evaluate(case, [_alert(25.4, 2), _alert(26.0, 2, "critical", 0.6)])
    assert clean["offending"] == [] and clean["first_right"] and clean["loe_critical_on_faulted"]
    missed = fa.evaluate(case, [])
    assert missed["warned"] is False and missed["first_right"] is False and missed["delay_s"] is None
    free = fa.evaluate(fa.make_case("box", 1000), [_alert(50.0, 4)])
    assert [a["why"] for a in free["offending"]] == ["fault-free flight"]
    rows = [{**case, **r, "alerts": alerts},
            {**fa.make_case("box", 1000), **free, "alerts": [_alert(50.0, 4)]}]
    lines, crit = fa.report(rows, 1.0, True, 2)
    assert [c["met"] for c in crit] == [False, False, False, True]
    text = "\n".join(lines)
    assert "NOT MET" in text and "Motor 1 OUTPUT FROZEN" in text
    assert "python -m sitl_stub --fast --tlog takeoff-hover-land-step0.4-m2-t25-s2000.tlog" in text
    assert "mavhealth replay takeoff-hover-land-step0.4-m2-t25-s2000.tlog" in text


def test_two_short_flights_and_the_printed_commands_reproduce_them(tmp_path):
    cases = [fa.make_case("hover", 1000, duration_s=20.0),
             fa.make_case("hover", 2000, "step 0.4", 2, duration_s=20.0, t_fault_s=10.0)]
    rows = fa.run_cases(cases, jobs=2, verbose=False)
    free, faulted = rows
    assert free["alerts"] == [] and free["offending"] == []
    assert faulted["warned"] and faulted["first_named"] == 2 and 0 <= faulted["delay_s"] < 2.0
    # the commands the bench prints give the same alerts (mavhealth replay via the CLI)
    sim, rep = fa.commands(faulted)
    sim_argv = shlex.split(sim)
    subprocess.run([sys.executable, *sim_argv[1:], "-q"], cwd=tmp_path, check=True)
    rep_argv = shlex.split(rep)
    summary = tmp_path / "s.json"
    done = subprocess.run([sys.executable, "-m", "mavhealth", *rep_argv[1:], "--logs", str(tmp_path),
                           "--summary", str(summary)], cwd=tmp_path, capture_output=True, text=True)
    assert done.returncode in (0, 1), done.stderr  # replay exits 1 on a warning verdict (older trees: 0)
    cli = [{k: a[k] for k in ("t_s", "motor", "level", "loe", "text")}
           for a in json.loads(summary.read_text())["alerts"]]
    assert cli == faulted["alerts"]
