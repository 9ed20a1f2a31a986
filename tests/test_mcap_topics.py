"""Which topics an MCAP has: recorded inputs are filed by what they are (``/mavlink/ATTITUDE`` of a
tlog, ``/dataflash/ATT`` of an ArduPilot .bin, ``/ulog/vehicle_attitude`` of a PX4 .ulg — never a
DataFlash record or a ULog topic under ``/mavlink/``), and the shipped Foxglove layout reads only
topics and fields the MCAP writer writes."""

from __future__ import annotations

import io
import json
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from conftest import REAL_DATA, needs_real_data
from test_sinks import make_estimate, read_mcap

from mavhealth.errors import ConfigError
from mavhealth.events import Alert, InputMessage, Notice
from mavhealth.layouts import SHIPPED_LAYOUT, foxglove_layout, layout_json, message_paths, placed_panels
from mavhealth.sinks import McapSink, input_kind_of, run_sinks
from mavhealth.sinks.mcap import INPUT_KINDS, INPUT_TOPIC_PREFIXES

REPO = Path(__file__).resolve().parents[1]
DATAFLASH = REAL_DATA / "rrc_ftc" / "sim" / "quad-x_m1.bin"  # ArduPilot SITL, 1 MB
ULOG = REAL_DATA / "misc" / "pyulog_sample_px4_events.ulg"  # pyulog's sample, 1.5 MB


class _Capture:
    """The input messages a run hands its sinks."""

    wants_messages = True

    def __init__(self):
        self.messages: list[InputMessage] = []

    def estimate(self, e):
        pass

    def alert(self, a):
        pass

    def message(self, m):
        self.messages.append(m)

    def close(self, summary=None):
        pass


def _replay_recorded(log: Path, tmp_path: Path) -> tuple[dict, list[InputMessage]]:
    """``log`` replayed with ``record="used"`` as ``mavhealth replay`` makes its sinks (the input kind
    found from the file itself); the MCAP read back and the input messages the run handed its sinks."""
    from mavhealth.ingest.sources import open_log
    from mavhealth.pipeline import HealthMonitor
    from mavhealth.runner import run

    mcap = tmp_path / f"{log.stem}.mcap"
    capture = _Capture()
    make = run_sinks(mcap, tmp_path / f"{log.stem}.summary.json", str(log), record="used")
    run(open_log(log), HealthMonitor(), lambda mon: [*make(mon), capture], str(log))
    return read_mcap(mcap), capture.messages


def _inputs(r: dict) -> set[str]:
    return {t for t in r["topics"] if not t.startswith("/mavhealth/")}


@needs_real_data
@pytest.mark.parametrize(("log", "kind", "expected"), [
    (DATAFLASH, "dataflash", {"/dataflash/ATT", "/dataflash/RCOU", "/dataflash/PARM",
                              "/dataflash/HEARTBEAT"}),
    (ULOG, "ulog", {"/ulog/vehicle_attitude", "/ulog/actuator_outputs", "/ulog/parameter"}),
], ids=["dataflash", "ulog"])
def test_recorded_inputs_are_filed_under_what_they_are(log, kind, expected, tmp_path):
    r, handed = _replay_recorded(log, tmp_path)
    prefix = INPUT_TOPIC_PREFIXES[kind]
    assert not [t for t in r["topics"] if t.startswith("/mavlink/")]
    assert expected <= _inputs(r)
    assert _inputs(r) == {prefix + m.name for m in handed}  # every recorded type, under its kind
    for topic in _inputs(r):
        assert r["schemas"][topic].name == f"{kind}.{topic.removeprefix(prefix)}"
        assert r["counts"][topic] == sum(1 for m in handed if prefix + m.name == topic)
    first = next(m for m in handed if prefix + m.name == sorted(expected)[0])
    got = r["messages"][sorted(expected)[0]][0][2]
    assert {k: v for k, v in got.items() if k != "timestamp"} == {
        ("msg_timestamp" if k == "timestamp" else k): v for k, v in first.fields.items()}
    assert r["counts"]["/mavhealth/loe"] > 100


@needs_real_data
def test_the_input_kind_is_read_from_the_file_not_its_name(tmp_path):
    assert input_kind_of(str(DATAFLASH)) == "dataflash"
    assert input_kind_of(ULOG) == "ulog"
    disguised = tmp_path / "flight.bin"  # a ULog named like a DataFlash log: open_log reads it as a ULog
    shutil.copyfile(ULOG, disguised)
    assert input_kind_of(disguised) == "ulog"


def test_a_tlog_a_link_and_anything_else_are_mavlink(tmp_path):
    tlog = tmp_path / "x.tlog"
    tlog.write_bytes(b"\x00" * 8 + b"\xfd\x09")
    for source in (tlog, "udpin:0.0.0.0:14550", "mavproxy", tmp_path / "missing.bin", tmp_path, "/dev/null"):
        assert input_kind_of(source) == "mavlink", source
    assert INPUT_KINDS == ("mavlink", "dataflash", "ulog")


def test_the_sink_names_input_topics_by_its_input_kind():
    def topics(kind: str | None) -> dict:
        buf = io.BytesIO()
        args = {} if kind is None else {"input_kind": kind}
        with McapSink(buf, 4, record="all", **args) as sink:
            sink.message(InputMessage(1.0, "ATT", {"Roll": 0.1}))
        r = read_mcap(buf)
        return {t: r["schemas"][t].name for t in _inputs(r)}

    assert topics(None) == {"/mavlink/ATT": "mavlink.ATT"}  # the default: a link or a tlog
    assert topics("dataflash") == {"/dataflash/ATT": "dataflash.ATT"}
    assert topics("ulog") == {"/ulog/ATT": "ulog.ATT"}
    with pytest.raises(ConfigError, match="input_kind: expected mavlink / dataflash / ulog, got 'px4'"):
        McapSink(io.BytesIO(), 4, input_kind="px4")


# -- the shipped Foxglove layout ----------------------------------------------------------------------

@pytest.fixture(scope="module")
def written_topics() -> dict[str, set[str]]:
    """Every topic an MCAP of mavhealth's own channels has, with the fields its schema declares."""
    buf = io.BytesIO()
    with McapSink(buf, 4) as sink:
        for i in range(60):
            sink.estimate(make_estimate(i))
        sink.alert(Alert(11.0, 2, "warning", 0.3, "M2 WARN"))
        sink.notice(Notice(11.5, "mavhealth: no ATTITUDE, health paused"))
    r = read_mcap(buf)
    assert set(r["counts"]) == set(r["topics"])  # each of them has messages
    return {t: set(json.loads(r["schemas"][t].data)["properties"]) for t in r["topics"]}


def test_the_shipped_layout_is_the_generated_one():
    assert SHIPPED_LAYOUT.read_text(encoding="utf-8") == layout_json(foxglove_layout())


def test_every_topic_and_field_the_layout_reads_is_written(written_topics):
    layout = json.loads(SHIPPED_LAYOUT.read_text(encoding="utf-8"))
    paths = message_paths(layout)
    assert len(paths) > 10
    for path in paths:
        topic, _, field = path.partition(".")
        assert topic in written_topics, path
        assert not field or field in written_topics[topic], path
    config = layout["configById"]
    assert sorted(placed_panels(layout["layout"])) == sorted(config)  # every panel placed, once
    plotted = {panel: {s["value"] for s in config[panel]["paths"]} for panel in ("Plot!loe", "Plot!sigma")}
    assert plotted["Plot!loe"] == {f"/mavhealth/loe.loe{m}" for m in range(1, 5)}
    assert plotted["Plot!sigma"] == {f"/mavhealth/loe.loe{m}_std" for m in range(1, 5)}
    # Foxglove's Log panel ("RosOut" in an exported layout) reads foxglove.Log topics: the alerts are one
    assert config["RosOut!alerts"]["topicToRender"] == "/mavhealth/alert"
    assert written_topics["/mavhealth/alert"] == {"timestamp", "level", "message", "name", "file", "line"}
    assert config["Indicator!motor1"]["rules"][0] == {"operator": ">=", "rawValue": "0.5", "color": "#d64040",
                                                      "label": "motor 1: LOE ≥ 0.5 (critical level)"}


def test_the_layout_is_package_data():
    data = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))
    patterns = data["tool"]["setuptools"]["package-data"]["mavhealth"]
    relative = SHIPPED_LAYOUT.relative_to(REPO / "mavhealth")
    assert any(relative.match(p) for p in patterns), patterns


def test_a_layout_for_another_vehicle_is_one_command(tmp_path):
    out = tmp_path / "hexa.json"
    subprocess.run([sys.executable, "-m", "mavhealth.layouts", "--motors", "6", "--warning", "0.25",
                    "-o", str(out)], cwd=REPO, check=True, timeout=60, capture_output=True)
    layout = json.loads(out.read_text(encoding="utf-8"))
    assert layout == foxglove_layout(6, warning=0.25)
    assert "/mavhealth/loe.loe6_std" in message_paths(layout) and "Indicator!motor6" in layout["configById"]
    assert layout["configById"]["Indicator!motor6"]["rules"][1]["rawValue"] == "0.25"
    with pytest.raises(ConfigError):
        foxglove_layout(4, warning=0.6)  # above the critical level
