"""A live link says what it asked the vehicle for and what the vehicle sends (issue 10, item 2)."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from mavhealth.ingest.link import GRANTED_WINDOW_S, STREAM_RATES_HZ, StreamRequests
from mavhealth.ingest.records import Attitude, LocalPosition, ServoOutput


def _feed(req: StreamRequests, mon, rates_hz: dict, t0: float, seconds: float,
          host_speed: float = 1.0) -> None:
    """Records at the given rates (per record type, of vehicle time) over ``seconds`` from ``t0``,
    arriving ``host_speed`` times faster than real time."""
    events = []
    for kind, hz in rates_hz.items():
        n = int(seconds * hz)
        events += [(t0 + i / hz, kind) for i in range(n)]
    for t, kind in sorted(events, key=lambda e: e[0]):
        ms, us = int(round(t * 1e3)), int(round(t * 1e6))
        rec = {"att": Attitude(ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
               "servo": ServoOutput(us, (1500,) * 8), "servo1": ServoOutput(us, (1500,) * 8, port=1),
               "pos": LocalPosition(ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)}[kind]
        req.measure(mon, rec, t / host_speed)


def test_the_rates_granted_are_measured_and_said_once():
    mon = SimpleNamespace(notes=[], sysid=1, compid=1, reboots=0, t_s=None)
    req = StreamRequests()
    assert req.due(mon, Attitude(1, 0, 0, 0, 0, 0, 0), 100.0)
    _feed(req, mon, {"att": 50, "servo": 25, "servo1": 25, "pos": 25}, 100.0, GRANTED_WINDOW_S + 0.5)
    assert len(mon.notes) == 1
    note = mon.notes[0]
    assert f"SERVO_OUTPUT_RAW {STREAM_RATES_HZ['SERVO_OUTPUT_RAW']:g} Hz" in note
    assert req.granted_hz["ATTITUDE"] == pytest.approx(50, rel=0.05)
    assert req.granted_hz["SERVO_OUTPUT_RAW"] == pytest.approx(25, rel=0.05)  # port 1 is not counted
    assert "SERVO_OUTPUT_RAW slower than asked" in note and "ATTITUDE slower" not in note
    _feed(req, mon, {"att": 50}, 106.0, 10.0)
    assert len(mon.notes) == 1


def test_the_rates_are_the_vehicles_own_not_the_hosts():
    """A simulator at 3x real time (the demo) sends 50 Hz of its own time, 150 Hz of the host's."""
    mon = SimpleNamespace(notes=[], sysid=1, compid=1, reboots=0, t_s=None)
    req = StreamRequests()
    req.due(mon, Attitude(1, 0, 0, 0, 0, 0, 0), 0.0)
    _feed(req, mon, {"att": 50, "servo": 50, "pos": 25}, 10.0, GRANTED_WINDOW_S + 0.5, host_speed=3.0)
    assert req.granted_hz["ATTITUDE"] == pytest.approx(50, rel=0.05)
    assert "slower than asked" not in mon.notes[0]


def test_nothing_is_said_before_anything_was_asked_or_when_all_is_granted():
    mon = SimpleNamespace(notes=[], sysid=1, compid=1, reboots=0, t_s=None)
    req = StreamRequests()
    _feed(req, mon, {"att": 50}, 0.0, 10.0)
    assert mon.notes == []
    req.due(mon, Attitude(1, 0, 0, 0, 0, 0, 0), 20.0)
    _feed(req, mon, {"att": 50, "servo": 50, "pos": 25}, 20.0, GRANTED_WINDOW_S + 0.5)
    assert len(mon.notes) == 1 and "slower than asked" not in mon.notes[0]

