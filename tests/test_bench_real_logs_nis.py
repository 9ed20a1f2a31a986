"""bench/real_logs.py's self-calibration rows, from synthetic rows (no real logs needed)."""

from bench.real_logs import criteria


def _row(log, **kw):
    return {"log": log, "alerts": [], "estimates": 100, "notes": [], **kw}


def _ident(ok, to_s=20.0, why=None):
    return {"ok": ok, "why": why, "from_s": to_s - 8.0, "to_s": to_s, "samples": 80, "rate_hz": 10.0,
            "axes": {a: {"gain": 50.0, "gain_se": 5.0, "trim_rad_s2": 0.0, "r2": 0.5, "observable": ok,
                         "rate_noise_rad_s": 0.01} for a in ("roll", "pitch", "yaw")}}


def _by_start(checks, start):
    return [c for c in checks if c[0].startswith(start)]


def test_the_nis_row_needs_every_healthy_flight_identified_and_consistent():
    healthy = ["Hover_good_prop", "Straight_line_good_prop", "erlebrain", "pxf_copter_09-10-2014",
               "pxf_copter_14-11-2014", "pyulog_sample"]
    rows = [_row(h, identification=_ident(True), health_basis="fast", nis_m_fast=1.2, nis_m_fast_steps=400,
                 nis_m_steady=50.0) for h in healthy]
    (row,) = _by_start(criteria(rows), "healthy flights: median NIS/m")
    assert row[1] and "1.2 (400 steps; identified at 20.0 s" in row[2]
    rows[-1] = _row(healthy[-1], identification=_ident(False, why="4.0 s of settled flight, a fit needs 8"),
                    health_basis="steady", nis_m_fast=None, nis_m_steady=0.5)
    (row,) = _by_start(criteria(rows), "healthy flights: median NIS/m")
    assert not row[1] and "pyulog_sample not identified (4.0 s of settled flight" in row[2]
    rows[-1] = _row(healthy[-1], identification=_ident(True), nis_m_fast=2.5, nis_m_fast_steps=10)
    assert not _by_start(criteria(rows), "healthy flights: median NIS/m")[0][1]


def test_rflymad_on_the_fast_basis_only_when_identified_before_the_injection():
    alert = {"t_s": 30.5, "motor": 1, "level": "critical", "loe": 0.9, "text": "", "basis": "fast"}
    r = _row("TestCase_1_1000000000", fault_injection_s=30.0, alerts=[alert], identification=_ident(True))
    plain, fast = _by_start(criteria([r]), "RflyMAD")
    assert plain[1] and fast[1] and "on the fast basis" in fast[2]
    r["alerts"] = [{**alert, "basis": "steady"}]
    r["identification"] = _ident(False, why="motor 1 was alerted at 30.5 s before the vehicle was identified")
    plain, fast = _by_start(criteria([r]), "RflyMAD")
    assert plain[1] and not fast[1]
    assert fast[2].startswith("not met: not identified before the injection at 30.0 s (motor 1 was alerted")
