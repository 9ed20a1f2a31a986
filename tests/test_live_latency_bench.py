"""bench/live_latency.py: one 8 s real-time flight through the relay to ``mavhealth listen`` — the bench
measures what it says (most steps matched to their ATTITUDE, numbers positive and finite). No timing
target here: how fast is the bench's result, not a test's."""

from __future__ import annotations

import math

import pytest

from bench import live_latency as ll


@pytest.mark.slow
def test_measures_latency_of_most_steps():
    r = ll.measure(duration_s=8.0, fault_at_s=None, log=lambda line: None)
    steps, attitude = r["steps_sent_loe1"], r["attitude_forwarded"]
    assert attitude > 0 and steps > 0
    assert r["steps_matched"] >= 0.5 * steps and r["steps_matched"] >= 0.5 * attitude
    assert r["loe1_unmatched"] == 0
    for key in ("latency_loe1", "latency_last_motor"):
        s = r[key]
        assert s["n"] == r["steps_matched"]
        for q in ("p50_ms", "p90_ms", "p99_ms", "max_ms", "mean_ms"):
            assert math.isfinite(s[q]) and s[q] > 0, (key, q, s[q])
        assert s["p50_ms"] <= s["p90_ms"] <= s["p99_ms"] <= s["max_ms"]
    cpu = r["cpu_listen_steady"]
    assert cpu is not None and math.isfinite(cpu["share"]) and cpu["share"] > 0
    assert r["listen_exit"] in (0, 143)  # SIGTERM after the flight: outputs finished
