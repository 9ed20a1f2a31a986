"""``replay --gcs`` goes at the pace the flight was flown (vehicle time), as pymavlink's mavplayback
does: ``--speed X`` changes it, ``--fast`` drops it; without --gcs a replay stays as fast as it decodes."""

import math
import time

import pytest
from loopback import GcsReceiver
from tlogs import read_tlog

from mavhealth.cli import main
from mavhealth.ingest.records import Attitude, Heartbeat
from mavhealth.pacing import Paced
from sitl_stub.__main__ import main as sim_main


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    """A simulator hover of about 10 s, and its span of vehicle time (ATTITUDE time_boot_ms) in s."""
    path = tmp_path_factory.mktemp("pacing") / "hover.tlog"
    assert sim_main(["--fast", "--tlog", str(path), "-q", "--mission", "hover", "--duration", "10",
                     "--seed", "5"]) == 0
    t_ms = [m.time_boot_ms for m in read_tlog(path) if m.get_type() == "ATTITUDE"]
    span_s = (max(t_ms) - min(t_ms)) / 1000.0
    assert 9.0 <= span_s <= 10.5
    return path, span_s


def _replay_to_a_gcs(path, tmp_path, *extra):
    """Replays ``path`` with --gcs to a receiver; (exit code, wall seconds, {name: [values]})."""
    with GcsReceiver(["NAMED_VALUE_FLOAT"]) as gcs:
        t0 = time.monotonic()
        rc = main(["replay", str(path), "--gcs", f"udpout:127.0.0.1:{gcs.port}", "--logs", str(tmp_path),
                   "-q", *extra])
        wall_s = time.monotonic() - t0
        time.sleep(0.3)  # the last datagrams
    values: dict[str, list] = {}
    for m in gcs.messages:
        values.setdefault(m.name, []).append((m.time_boot_ms, m.value))
    return rc, wall_s, values


def _check_values(values, span_s):
    assert sorted(values) == ["LOE1", "LOE2", "LOE3", "LOE4"]
    for name, got in values.items():
        t_ms = [t for t, _ in got]
        # at the default rate, 4 Hz of vehicle time, over the part of the flight with estimates
        assert 3.5 <= (len(t_ms) - 1) / ((t_ms[-1] - t_ms[0]) / 1000.0) <= 4.05, name
        assert len(got) >= 3.0 * span_s, name
        finite = [v for _, v in got if math.isfinite(v)]
        assert len(finite) >= 2.0 * span_s and max(abs(v) for v in finite) < 0.1, name  # a healthy hover


def test_replay_to_a_gcs_goes_at_the_flights_own_pace(flight, tmp_path):
    path, span_s = flight
    rc, wall_s, values = _replay_to_a_gcs(path, tmp_path, "--speed", "1")
    assert rc == 0
    assert abs(wall_s - span_s) <= 0.25 * span_s, (wall_s, span_s)
    _check_values(values, span_s)


def test_fast_replays_to_a_gcs_as_fast_as_it_decodes(flight, tmp_path):
    path, span_s = flight
    rc, wall_s, values = _replay_to_a_gcs(path, tmp_path, "--fast")
    assert rc == 0 and wall_s < 0.3 * span_s, wall_s
    _check_values(values, span_s)  # the same values, at the same vehicle-time rate


def test_without_a_gcs_a_replay_is_not_paced(flight, tmp_path):
    path, span_s = flight
    t0 = time.monotonic()
    assert main(["replay", str(path), "--logs", str(tmp_path), "-q"]) == 0
    assert time.monotonic() - t0 < 0.3 * span_s


def test_speed_and_fast_together_are_refused(flight, capsys):
    with pytest.raises(SystemExit):
        main(["replay", str(flight[0]), "--speed", "2", "--fast"])
    assert "not allowed with argument" in capsys.readouterr().err


class _Clock:
    """A host clock that only moves when slept on."""

    def __init__(self):
        self.t = 100.0
        self.slept = 0.0

    def __call__(self):
        return self.t

    def sleep(self, s):
        self.t += s
        self.slept += s


def _att(t_ms, sysid=1):
    return Attitude(t_ms, 0, 0, 0, 0, 0, 0, sysid=sysid), None


def _paced(records, speed=1.0, **kw):
    clock = _Clock()
    paced = Paced(records, speed, clock=clock, sleep=clock.sleep, **kw)
    when = [clock.t for _ in paced]
    return clock, when


def test_records_wait_for_their_vehicle_time():
    clock, when = _paced([_att(1000), (Heartbeat(2, 3, True, 4), None), _att(1500), _att(3000)], speed=2.0)
    assert when[0] == when[1] == 100.0  # the first sets the pace; a record without time passes at once
    assert when[2] == pytest.approx(100.25) and when[3] == pytest.approx(101.0)
    assert clock.slept == pytest.approx(1.0)


def test_a_reboot_or_a_hole_in_the_log_is_not_waited_for():
    clock, when = _paced([_att(1000), _att(2000), _att(500), _att(1500), _att(60_000), _att(61_000)])
    assert [round(w - 100.0, 6) for w in when] == [0.0, 1.0, 1.0, 2.0, 2.0, 3.0]


def test_only_the_followed_vehicles_clock_paces():
    clock, when = _paced([_att(1000), _att(900_000, sysid=2), _att(2000)])
    assert clock.slept == pytest.approx(1.0) and when[1] == 100.0


def test_stop_ends_a_wait_at_once():
    clock = _Clock()
    paced = Paced([_att(0), _att(3_600_000 - 1), _att(3_600_000)], 1.0, max_gap_s=1e9, clock=clock,
                  sleep=lambda s: (clock.sleep(s), paced.stop()))
    got = list(paced)
    assert len(got) == 3 and clock.slept < 0.1  # stopped in the first step of the hour's wait


def test_a_speed_must_be_positive():
    with pytest.raises(ValueError, match="speed"):
        Paced([], 0.0)
