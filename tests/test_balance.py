"""The flight's steady balance (mavhealth.estimate.balance) and the low-rate telemetry logs judged on it."""

import math

import numpy as np
import pytest

from mavhealth.estimate.balance import MIN_SAMPLES, BalanceTracker, judge_balance, null_distribution
from mavhealth.health import HealthConfig
from mavhealth.vehicle import load_profile


def _quad():
    return load_profile("sitl-quad")


def _feed(tracker, eff, n=400, rate_hz=2.0, noise=0.0, seed=0, collective=(0.35, 0.6)):
    """Samples of a vehicle holding its balance with effectiveness ``eff``: thrust eff·f balances the
    torques, so f ∝ w / eff, at a collective that wanders (climbs, descents) and with noise."""
    rng = np.random.default_rng(seed)
    w, _ = null_distribution(_quad())
    for k in range(n):
        c = rng.uniform(*collective)
        f = c * w / np.asarray(eff) * (1.0 + noise * rng.standard_normal(4))
        tracker.add(k / rate_hz, f)


def test_a_quad_balances_with_one_thrust_distribution():
    w, why = null_distribution(_quad())
    assert why is None and w == pytest.approx(np.ones(4), abs=1e-9)  # the symmetric X: equal thrusts


def test_the_balance_recovers_a_weak_motor_relative_to_the_strongest():
    t = BalanceTracker(_quad())
    _feed(t, [1.0, 0.7, 1.0, 1.0], noise=0.02)
    b = t.result()
    assert b.ok and b.samples >= 390
    assert b.loe == pytest.approx([0.0, 0.3, 0.0, 0.0], abs=0.01)
    assert all(0.0 < s < 0.005 for s in b.se)  # from the samples: 2 % noise over 400 of them
    assert b.rate_hz == pytest.approx(2.0)


def test_the_standard_error_shrinks_with_the_samples():
    ses = []
    for n in (60, 960):
        t = BalanceTracker(_quad())
        _feed(t, [1.0, 1.0, 1.0, 1.0], n=n, rate_hz=1.0 if n == 60 else 4.0, noise=0.05, seed=n)
        ses.append(max(t.result().se))
    assert ses[1] < ses[0] / 2


def test_saturated_samples_and_the_lift_off_are_left_out():
    t = BalanceTracker(_quad())
    t.add(0.0, [0.4, 0.4, 0.4, 0.4])  # the first seconds after lift-off settle
    t.add(1.0, [0.4, 0.4, 0.4, 0.4])
    t.add(3.0, [0.99, 0.3, 0.3, 0.3])  # one motor at the top of its range
    t.add(4.0, [0.4, float("nan"), 0.4, 0.4])
    assert t.result().samples == 0


def test_too_few_samples_are_refused_with_the_reason():
    t = BalanceTracker(_quad())
    _feed(t, [1.0] * 4, n=MIN_SAMPLES - 1, rate_hz=0.5)
    b = t.result()
    assert not b.ok and "needs" in b.why and b.loe is None
    assert judge_balance(b, HealthConfig())["motors"] is None


def test_a_hexa_is_not_judged_on_its_balance():
    import dataclasses

    from mavhealth.vehicle import Motor

    hexa = dataclasses.replace(_quad(), motors=tuple(Motor.from_arm(a, 0.25, s) for a, s in
                                                     zip(range(0, 360, 60), (1, -1) * 3, strict=True)))
    b = BalanceTracker(hexa).result()
    assert not b.ok and "6-motor" in b.why


def test_one_flight_warns_only_on_a_loss_beyond_a_healthy_airframes_spread():
    h = HealthConfig()
    for loss, level in ((0.3, "healthy"), (0.6, "warning"), (0.85, "critical")):
        t = BalanceTracker(_quad())
        _feed(t, [1.0, 1.0 - loss, 1.0, 1.0], noise=0.02, collective=(0.05, 0.12))
        j = judge_balance(t.result(), h)
        assert [m["level"] for m in j["motors"]] == ["healthy", level, "healthy", "healthy"], loss
        assert j["motors"][1]["sigma"] >= j["sigma_airframe"] and math.isfinite(j["motors"][1]["se"])


# -- low-rate telemetry, end to end on the simulator ------------------------------------------------------
LOW = "att=1,pos=1,servo=1"


def _flight(tmp_path, name, *extra, rates=LOW, duration="150"):
    from mavhealth.ingest.sources import open_log
    from mavhealth.monitor import HealthMonitor
    from mavhealth.runner import run
    from sitl_stub.__main__ import main as sim_main

    tlog = str(tmp_path / f"{name}.tlog")
    assert sim_main(["--fast", "-q", "--anonymous", "--tlog", tlog, "--mission", "box",
                     "--duration", duration,
                     "--seed", "61", "--airframe", "cg=8,spread=0.03", "--rates", rates, *extra]) == 0
    monitor = HealthMonitor()
    return run(open_log(tlog), monitor, lambda m: [], tlog), monitor


def test_a_one_hz_healthy_flight_is_judged_healthy_on_its_balance(tmp_path):
    s, monitor = _flight(tmp_path, "healthy")
    assert s["health_basis"] == "balance" and s["estimates"] == 0 and not s["alerts"]
    assert s["verdict"] == "healthy", s["verdict_reason"]
    assert monitor.why_no_estimate() is None
    assert s["balance"]["samples"] >= 100 and s["balance"]["rate_hz"] == pytest.approx(1.0, abs=0.05)
    assert max(m["loe_flight"] for m in s["motors"]) < 0.2


def test_a_one_hz_flight_names_the_motor_that_lost_most_of_its_thrust(tmp_path):
    s, _ = _flight(tmp_path, "weak", "--fault", "3:step:0.6@0")
    assert s["verdict"] in ("warning", "critical"), s["verdict_reason"]
    assert [m["motor"] for m in s["motors"] if m["verdict"] != "healthy"] == [3]
    assert s["motors"][2]["loe_flight"] == pytest.approx(0.6, abs=0.1)
    assert s["motors"][2]["loe_flight_from"] == "balance"


def test_a_low_rate_flight_too_short_to_judge_says_why(tmp_path):
    s, monitor = _flight(tmp_path, "short", duration="25")
    assert s["verdict"] == "not judged" and "balance" in s["verdict_reason"]
    assert all(m["verdict"] == "not judged" for m in s["motors"])
    why = monitor.why_no_estimate()
    assert why and "too slow for the filter" in why and "needs" in why


def test_a_fast_stream_keeps_the_filter_and_records_the_balance_beside_it(tmp_path):
    s, _ = _flight(tmp_path, "fast", rates="att=25,pos=25,servo=25", duration="60")
    assert s["health_basis"] != "balance" and s["estimates"] > 1000
    assert s["balance"]["why"] is None
    assert all(m["balance"]["se"] < 0.02 for m in s["motors"])


def test_a_slow_stream_that_lost_most_of_its_packets_is_not_called_healthy_on_its_balance():
    """The link-loss rule (a healthy verdict on a stream with holes is 'not judged') applies to a flight
    judged on its balance too: the balance must not overrule it."""
    from mavhealth.events import InputStats, RunInfo
    from mavhealth.runner import _summary

    t = BalanceTracker(_quad())
    _feed(t, [1.0] * 4, noise=0.02)
    info = RunInfo("sitl-quad", "atsukf", 4, (), "steady", 0, 1, 1,
                   balance=judge_balance(t.result(), HealthConfig()), low_rate=True)
    kept = _summary(None, InputStats(messages=100, seq_received={(1, 1): 100}), info, "x")
    assert kept["verdict"] == "healthy" and kept["health_basis"] == "balance"
    lossy = _summary(None, InputStats(messages=100, seq_received={(1, 1): 100}, seq_lost={(1, 1): 100}),
                     info, "x")
    assert lossy["verdict"] == "not judged" and "lost on the link" in lossy["verdict_reason"]


def test_a_long_flight_s_balance_keeps_a_bounded_number_of_chunks_and_the_same_answer():
    """Two hours at 10 Hz: the chunks are merged in pairs past MAX_CHUNKS (memory and a checkpoint's cost
    stay bounded), every sample still counts, and the balance is what unmerged chunks give."""
    merged, unmerged = BalanceTracker(_quad()), BalanceTracker(_quad())
    unmerged.MAX_CHUNKS = 10**9
    for t in (merged, unmerged):
        _feed(t, [1.0, 0.8, 1.0, 1.0], n=72_000, rate_hz=10.0, noise=0.03, seed=4)
    a, b = merged.result(), unmerged.result()
    assert len(merged._chunks) <= merged.MAX_CHUNKS < len(unmerged._chunks)
    assert a.samples == b.samples == 72_000 - 20  # the first SETTLE_S of frames are not taken
    assert a.loe == pytest.approx(b.loe, abs=2e-3) and a.loe[1] == pytest.approx(0.2, abs=0.01)
    assert a.se == pytest.approx(b.se, rel=0.5)
