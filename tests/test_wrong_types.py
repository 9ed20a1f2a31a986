"""A wrong value handed to the public constructors and to ``HealthMonitor.feed`` is an error that names
the setting, the same whether the modules run compiled or from their source: compiled (mypyc), a
parameter typed ``int`` or ``str`` refused a wrong value before any check with a bare TypeError ("int
object expected; got str"), and a profile name passed for a profile failed deep inside with an
AttributeError."""

from __future__ import annotations

import json

import pytest

from mavhealth.errors import ConfigError, UsageError
from mavhealth.monitor import HealthMonitor
from mavhealth.sinks.mcap import McapSink
from mavhealth.sinks.summary import SummaryBuilder, SummarySink
from mavhealth.vehicle import load_profile


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"n_motors": "4"}, "n_motors"),
    ({"n_motors": 4.0}, "n_motors"),
    ({"source": 3}, "source"),
    ({"vehicle": None}, "vehicle"),
    ({"filter_name": b"atsukf"}, "filter_name"),
    ({"record": 1}, "record"),
    ({"record": "some"}, "record"),
    ({"compression": None}, "compression"),
    ({"input_kind": 2}, "input_kind"),
    ({"flush_every_s": "1"}, "flush_every_s"),
    ({"fsync_every_s": True}, "fsync_every_s"),
    ({"limits": "big"}, "limits"),
])
def test_mcap_sink_names_the_wrong_setting(tmp_path, kwargs, field):
    args = {"n_motors": 4, **kwargs}
    n_motors = args.pop("n_motors")
    with pytest.raises(ConfigError, match=field):
        McapSink(tmp_path / "x.mcap", n_motors, **args)


def test_mcap_sink_takes_whole_seconds(tmp_path):
    """An int period is a number of seconds like a float (the checks above must not narrow it away)."""
    with McapSink(tmp_path / "x.mcap", 4, flush_every_s=1, flush_every_log_s=2, fsync_every_s=None,
                  source="s", vehicle="v", filter_name="f") as sink:
        assert sink.n_motors == 4 and sink.record == "none"
    assert (tmp_path / "x.mcap").stat().st_size > 0


@pytest.mark.parametrize(("args", "kwargs", "field"), [
    ((None, "s", "v", "f", 4), {}, "path"),
    ((3, "s", "v", "f", 4), {}, "path"),
    (("{tmp}/s.json", "s", "v", "f", "4"), {}, "n_motors"),
    (("{tmp}/s.json", 1, "v", "f", 4), {}, "source"),
    (("{tmp}/s.json", "s", "v", None, 4), {}, "filter_name"),
    (("{tmp}/s.json", "s", "v", "f", 4), {"own_builder": 1}, "own_builder"),
    (("{tmp}/s.json", "s", "v", "f", 4), {"background": "yes"}, "background"),
])
def test_summary_sink_names_the_wrong_setting(tmp_path, args, kwargs, field):
    args = tuple(a.format(tmp=tmp_path) if isinstance(a, str) and a.startswith("{tmp}") else a for a in args)
    with pytest.raises(ConfigError, match=field):
        SummarySink(*args, **kwargs)


def test_summary_sink_with_good_settings_writes(tmp_path):
    sink = SummarySink(tmp_path / "s.json", "s", "v", "f", 4, own_builder=True, background=False)
    sink.close()
    assert json.loads((tmp_path / "s.json").read_text())["complete"] is True


@pytest.mark.parametrize(("args", "field"), [
    (("s", "v", "f", "4"), "n_motors"),
    (("s", "v", "f", True), "n_motors"),
    ((1, "v", "f", 4), "source"),
    (("s", 2, "f", 4), "vehicle"),
])
def test_summary_builder_names_the_wrong_setting(args, field):
    with pytest.raises(ConfigError, match=field):
        SummaryBuilder(*args)


def test_monitor_names_a_profile_that_is_not_one():
    with pytest.raises(ConfigError, match="profile.*load_profile"):
        HealthMonitor("sitl-quad")
    with pytest.raises(ConfigError, match="config"):
        HealthMonitor(load_profile("sitl-quad"), "atsukf")
    assert HealthMonitor(load_profile("sitl-quad")).levels() == []  # the right ones still make one


@pytest.mark.parametrize("rec", ["ATTITUDE", None, 3.0, {"roll": 0.1}])
def test_feed_names_what_is_not_a_record(rec):
    monitor = HealthMonitor(load_profile("sitl-quad"))
    with pytest.raises(UsageError, match=f"expected a record.*got {type(rec).__name__}"):
        monitor.feed(rec)

