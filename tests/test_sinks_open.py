"""Opening a run's sinks (``run_sinks``) is all or nothing: when a sink fails to open after the MCAP did,
the MCAP is finished — indexed, readable, ``aborted_by`` naming the exception — and the failure goes on
as it did (the exception itself; for an OSError the CLI says it in one line and exits 2)."""

from __future__ import annotations

import socket
from types import SimpleNamespace

import pytest
from mcap.reader import make_reader

from mavhealth.cli import main
from mavhealth.sinks import FailedOutput, SummarySink, run_sinks
from sitl_stub.__main__ import main as sim_main

MONITOR = SimpleNamespace(profile=SimpleNamespace(n_motors=4, name="sitl-quad"), filter_name="atsukf",
                          sysid=1)


class _Mav:
    """What GcsSink sets on a pymavlink connection's ``mav``."""

    srcComponent = 0
    srcSystem = 0


class _GoneMav(_Mav):
    """A connection that fails as the GCS sink takes it: setting its source system raises OSError."""

    def __setattr__(self, name, value):
        if name == "srcSystem":
            raise OSError(101, "Network is unreachable")
        super().__setattr__(name, value)


def _finished(path) -> dict:
    """The metadata of a finished MCAP at ``path``: the indexed reader reads its summary section."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary() is not None  # footer and summary section written
        assert {ch.topic for ch in reader.get_summary().channels.values()} == {
            "/mavhealth/loe", "/mavhealth/state", "/mavhealth/alert"}
        assert list(reader.iter_messages()) == []
        return {m.name: m.metadata for m in reader.iter_metadata()}


def test_a_gcs_sink_that_cannot_open_finishes_the_mcap_and_raises_as_before(tmp_path):
    mcap, summary = tmp_path / "run.mcap", tmp_path / "run.summary.json"
    make = run_sinks(mcap, summary, "flight.tlog", [SimpleNamespace(mav=_Mav())], rate_hz=0.0)
    with pytest.raises(ValueError, match=r"^rate_hz: expected > 0, got 0\.0$"):
        make(MONITOR)
    meta = _finished(mcap)
    assert meta["mavhealth.counts"]["aborted_by"] == "ConfigError"
    assert meta["mavhealth"]["source"] == "flight.tlog" and meta["mavhealth"]["n_motors"] == "4"
    assert "mavhealth.summary" not in meta
    assert not summary.exists()  # the summary sink held nothing open and writes nothing of its own


def test_an_oserror_while_the_gcs_sink_takes_its_link_finishes_the_mcap(tmp_path):
    mcap = tmp_path / "run.mcap"
    make = run_sinks(mcap, tmp_path / "s.json", "live", [SimpleNamespace(mav=_GoneMav())])
    with pytest.raises(OSError, match="Network is unreachable") as raised:
        make(MONITOR)
    assert type(raised.value) is OSError  # as it is, not wrapped
    assert _finished(mcap)["mavhealth.counts"]["aborted_by"] == "OSError"


def test_the_sinks_that_open_are_handed_over_open(tmp_path):
    make = run_sinks(tmp_path / "run.mcap", tmp_path / "s.json", "live", [SimpleNamespace(mav=_Mav())])
    sinks = make(MONITOR)
    assert [type(s).__name__ for s in sinks] == ["McapSink", "SummarySink", "GcsSink"]
    assert not sinks[0].closed and not sinks[1].closed and sinks[2].source_system == 1
    for s in sinks:
        s.close({})
    assert _finished(tmp_path / "run.mcap")["mavhealth.counts"]["aborted_by"] == ""


def test_an_mcap_that_cannot_open_is_still_a_failed_output(tmp_path):
    (tmp_path / "file").write_text("not a directory")
    sinks = run_sinks(tmp_path / "file" / "x.mcap", tmp_path / "s.json", "f")(MONITOR)
    assert isinstance(sinks[0], FailedOutput) and sinks[0].kind == "mcap"
    assert isinstance(sinks[1], SummarySink) and len(sinks) == 2
    with pytest.raises(ValueError, match="rate_hz"):  # and a failing GCS after it has nothing to undo
        run_sinks(tmp_path / "file" / "x.mcap", tmp_path / "s.json", "f", [SimpleNamespace(mav=_Mav())],
                  rate_hz=-1.0)(MONITOR)


def test_replay_with_a_gcs_that_cannot_open_leaves_a_finished_mcap(tmp_path, capsys, monkeypatch):
    from mavhealth.sinks.gcs import GcsSink

    def unreachable(self, sysid):
        raise OSError(101, "Network is unreachable")

    monkeypatch.setattr(GcsSink, "set_source_system", unreachable)  # the GCS fails as the sinks open
    tlog = tmp_path / "short.tlog"
    assert sim_main(["--fast", "--tlog", str(tlog), "-q", "--mission", "hover", "--duration", "8",
                     "--seed", "2"]) == 0
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:  # a port nobody listens on: udpout is fine
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    mcap = tmp_path / "out.mcap"
    assert main(["replay", str(tlog), "--mcap", str(mcap), "--gcs", f"udpout:127.0.0.1:{port}"]) == 2
    assert "mavhealth: [Errno 101] Network is unreachable" in capsys.readouterr().err
    assert _finished(mcap)["mavhealth.counts"]["aborted_by"] == "OSError"


def test_named_values_carry_the_steps_own_millisecond():
    """The GCS sink's time_boot_ms is the ATTITUDE's: t_s = ms / 1000 times 1000, rounded (int() gave the
    millisecond before for 18 of 2,951 steps of a live flight)."""
    from mavhealth.events import Estimate
    from mavhealth.sinks.gcs import GcsSink

    class Recording(_Mav):
        def __init__(self):
            self.sent = []

        def named_value_float_send(self, t_ms, name, value):
            self.sent.append(t_ms)

        def heartbeat_send(self, *args):
            pass

    mav = Recording()
    sink = GcsSink([SimpleNamespace(mav=mav)], 1, rate_hz=1000.0)
    stamps = list(range(980, 60_000, 20))
    for ms in stamps:
        sink.estimate(Estimate(ms / 1000.0, (0.0,), (0.01,), 1.0, "airborne", (0.0,) * 12, 1.0, False, "fast",
                               (0.0,), ()))
    assert mav.sent == stamps


def test_the_gcs_sink_sends_a_heartbeat_once_a_second_of_vehicle_time():
    """As every MAVLink component: MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, from the vehicle's
    system and component 191; again at once after a reboot's earlier times."""
    from mavhealth.dialect import mavlink
    from mavhealth.events import Estimate
    from mavhealth.sinks.gcs import GcsSink

    class Recording(_Mav):
        def __init__(self):
            self.beats = []

        def named_value_float_send(self, *args):
            pass

        def heartbeat_send(self, *args):
            self.beats.append((self.srcSystem, self.srcComponent, *args))

    mav = Recording()
    sink = GcsSink([SimpleNamespace(mav=mav)], 1)
    sink.set_source_system(7)
    times = [k / 50.0 for k in range(500)] + [k / 50.0 for k in range(100)]  # 10 s, then a reboot
    for t_s in times:
        sink.estimate(Estimate(t_s, (0.0,), (0.01,), 1.0, "airborne", (0.0,) * 12, 1.0, False, "fast",
                               (0.0,), ()))
    assert len(mav.beats) == 10 + 2
    beat = (7, 191, mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
            mavlink.MAV_STATE_ACTIVE)
    assert set(mav.beats) == {beat}
