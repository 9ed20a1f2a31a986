"""The MCAP log sink and the summary: round trips through mcap's reader, robustness, schemas."""

from __future__ import annotations

import io
import json
import logging
import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from mavhealth import __version__
from mavhealth.errors import ConfigError, OutputError
from mavhealth.events import Alert, Estimate, InputMessage, InputStats
from mavhealth.sinks import McapLimits, McapSink, SummaryBuilder, SummarySink, write_summary
from mavhealth.sinks.mcap import STATE_FIELDS, time_ns

N_MOTORS = 4

# -- a small JSON-Schema checker (the subset our schemas use; jsonschema is not a dependency) --------

_JSON_TYPES = {
    "object": lambda v: isinstance(v, dict),
    "array": lambda v: isinstance(v, list),
    "string": lambda v: isinstance(v, str),
    "boolean": lambda v: isinstance(v, bool),
    "integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
    "number": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v),
    "null": lambda v: v is None,
}


def schema_errors(value, schema: dict, path: str = "$") -> list[str]:
    """Where ``value`` breaks ``schema`` (type, properties, required, items, maxItems, maxLength,
    minimum, maximum, enum, const, oneOf); empty if it conforms."""
    errors = []
    if "type" in schema:
        types = schema["type"] if isinstance(schema["type"], list) else [schema["type"]]
        if not any(_JSON_TYPES[t](value) for t in types):
            return [f"{path}: expected {types}, got {value!r}"]
    if "const" in schema and not (value == schema["const"] and type(value) is type(schema["const"])):
        errors.append(f"{path}: expected const {schema['const']!r}, got {value!r}")
    if "enum" in schema and value not in schema["enum"]:
        errors.append(f"{path}: {value!r} not in {schema['enum']}")
    if "oneOf" in schema:
        matches = sum(not schema_errors(value, alt, path) for alt in schema["oneOf"])
        if matches != 1:
            errors.append(f"{path}: {value!r} matches {matches} of oneOf")
    if "minimum" in schema and isinstance(value, (int, float)) and value < schema["minimum"]:
        errors.append(f"{path}: {value} < {schema['minimum']}")
    if "maximum" in schema and isinstance(value, (int, float)) and value > schema["maximum"]:
        errors.append(f"{path}: {value} > {schema['maximum']}")
    if "maxLength" in schema and isinstance(value, str) and len(value) > schema["maxLength"]:
        errors.append(f"{path}: string longer than {schema['maxLength']}")
    if isinstance(value, list):
        if "maxItems" in schema and len(value) > schema["maxItems"]:
            errors.append(f"{path}: more than {schema['maxItems']} items")
        for i, item in enumerate(value):
            errors += schema_errors(item, schema.get("items", {}), f"{path}[{i}]")
    if isinstance(value, dict):
        errors += [f"{path}: missing {key!r}" for key in schema.get("required", []) if key not in value]
        for key, sub in schema.get("properties", {}).items():
            if key in value:
                errors += schema_errors(value[key], sub, f"{path}.{key}")
    return errors


def foxglove_parse_errors(schema: dict, path: str = "$") -> list[str]:
    """The rule Foxglove's JSON-Schema reader (mcap-support parseJsonSchema) enforces: every property
    has one string ``type`` it knows, or a ``oneOf`` of numeric consts; arrays have a typed ``items``."""
    if schema.get("type") != "object":
        return [f"{path}: object schema needs type 'object'"]
    errors = []
    for key, sub in schema["properties"].items():
        where = f"{path}.{key}"
        if "oneOf" in sub:
            if not all(isinstance(alt.get("const"), int) for alt in sub["oneOf"]):
                errors.append(f"{where}: oneOf alternatives must be numeric consts")
        elif sub.get("type") == "object":
            errors += foxglove_parse_errors(sub, where)
        elif sub.get("type") == "array":
            if sub.get("items", {}).get("type") not in ("boolean", "string", "number", "integer"):
                errors.append(f"{where}: array items need one scalar type, got {sub.get('items')}")
        elif sub.get("type") not in ("boolean", "string", "number", "integer"):
            errors.append(f"{where}: unsupported type {sub.get('type')!r}")
    return errors


def test_the_schema_checkers_can_fail():
    schema = {"type": "object", "properties": {"a": {"type": "number"}, "s": {"type": "string",
              "maxLength": 2}, "l": {"oneOf": [{"const": 0}, {"const": 1}]}}, "required": ["a"]}
    assert schema_errors({"a": 1.5, "s": "ok", "l": 1}, schema) == []
    assert schema_errors({"s": "ok"}, schema) == ["$: missing 'a'"]
    assert schema_errors({"a": None}, schema)
    assert schema_errors({"a": 1, "s": "too long"}, schema)
    assert schema_errors({"a": 1, "l": 7}, schema)
    assert foxglove_parse_errors(schema) == []
    assert foxglove_parse_errors({"type": "object", "properties": {"x": {"type": ["number", "null"]}}})
    assert foxglove_parse_errors({"type": "object", "properties": {"x": {}}})


# -- helpers -------------------------------------------------------------------------------------------

def make_estimate(i: int) -> Estimate:
    t_s = 10.0 + 0.02 * i
    gate = "ground" if i < 50 else ("airborne" if i < 280 else "disarmed")
    loe = (min(0.6, 0.003 * i), 0.01, 0.02 + 1e-4 * i, 0.0)
    if i == 100:
        loe = (loe[0], loe[1], math.nan, loe[3])
    return Estimate(
        t_s=t_s, loe=loe, loe_std=(0.05, 0.04, 0.03, 0.02), adapt=1.0 + 0.001 * i, gate=gate,
        state=tuple(0.1 * k + 1e-3 * i for k in range(12)), nis=2.5 + 0.01 * i, degraded=(i == 200),
    )


def input_messages() -> list[InputMessage]:
    msgs = []
    for i in range(120):
        t_s = 10.0 + 0.025 * i
        att = {"time_boot_ms": int(t_s * 1000), "roll": 0.01 * i, "pitch": -0.02, "yaw": 1.5,
               "rollspeed": 0.001, "pitchspeed": 0.002, "yawspeed": 0.003}
        if i == 7:
            att["roll"] = math.nan
        msgs.append(InputMessage(t_s, "ATTITUDE", att))
        if i % 2 == 0:
            servo = {"time_usec": int(t_s * 1e6), "port": 0,
                     **{f"servo{j}_raw": 1500 + j + i for j in range(1, 9)}}
            msgs.append(InputMessage(t_s, "SERVO_OUTPUT_RAW", servo))
        if i % 40 == 0:
            text = "PreArm: all good" if i else "x" * 300  # the first is over the 256-char limit
            status = {"severity": 6, "text": text, "id": 0, "chunk_seq": 0}
            msgs.append(InputMessage(t_s, "STATUSTEXT", status))
        if i % 30 == 0:
            data = [0.5 * k for k in range(100 if i == 30 else 58)]
            debug = {"time_usec": int(t_s * 1e6), "name": "dbg", "array_id": 1, "data": data}
            msgs.append(InputMessage(t_s, "DEBUG_FLOAT_ARRAY", debug))
    return msgs


def summary_for(estimates, alerts, stats=None) -> dict:
    builder = SummaryBuilder("flight.tlog", "sitl-quad", "atsukf", N_MOTORS)
    for e in estimates:
        builder.estimate(e)
    for a in alerts:
        builder.alert(a)
    return builder.result(stats or InputStats(messages=500, bad=2, gaps=1))


def read_mcap(source) -> dict:
    """Everything we check, read back through mcap's own reader."""
    f = open(source, "rb") if not isinstance(source, io.BytesIO) else source  # noqa: SIM115
    f.seek(0)
    try:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
        assert summary is not None, "no summary section: the file was not finished"
        topics = {ch.topic: ch for ch in summary.channels.values()}
        schemas = {ch.topic: summary.schemas[ch.schema_id] for ch in summary.channels.values()}
        counts = {summary.channels[cid].topic: n
                  for cid, n in summary.statistics.channel_message_counts.items()}
        messages: dict[str, list] = {}
        for _, channel, message in reader.iter_messages():
            messages.setdefault(channel.topic, []).append((message.log_time, message.publish_time,
                                                           json.loads(message.data)))
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        attachments = [(a.name, a.media_type, a.data) for a in reader.iter_attachments()]
    finally:
        if f is not source:
            f.close()
    return {"header": header, "topics": topics, "schemas": schemas, "counts": counts,
            "messages": messages, "metadata": metadata, "attachments": attachments}


# -- McapSink --------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def written(tmp_path_factory):
    """A small run written once: 300 estimates, 2 alerts, 4 message types."""
    path = tmp_path_factory.mktemp("mcap") / "not" / "yet" / "run.mcap"  # directories created by the sink
    estimates = [make_estimate(i) for i in range(300)]
    alerts = [Alert(13.0, 1, "warning", 0.31, "M1 LOE 31% WARNING"),
              Alert(15.5, 1, "critical", 0.52, "M1 LOE 52% CRITICAL")]
    msgs = input_messages()
    summary = summary_for(estimates, alerts)
    with McapSink(path, N_MOTORS, source="flight.tlog", vehicle="sitl-quad", filter_name="atsukf",
                  record="all") as sink:
        for e in estimates:
            sink.estimate(e)
        for a in alerts:
            sink.alert(a)
        for m in msgs:
            sink.message(m)
        sink.close(summary)
        counts = sink.counts
    return {"path": path, "estimates": estimates, "alerts": alerts, "msgs": msgs, "summary": summary,
            "counts": counts, "read": read_mcap(path)}


def test_channels_schemas_and_counts(written):
    r = written["read"]
    assert set(r["topics"]) == {
        "/mavhealth/loe", "/mavhealth/alert", "/mavhealth/state", "/mavlink/ATTITUDE",
        "/mavlink/SERVO_OUTPUT_RAW", "/mavlink/STATUSTEXT", "/mavlink/DEBUG_FLOAT_ARRAY"}
    names = {topic: s.name for topic, s in r["schemas"].items()}
    assert names == {"/mavhealth/loe": "mavhealth.Loe", "/mavhealth/alert": "foxglove.Log",
                     "/mavhealth/state": "mavhealth.State", "/mavlink/ATTITUDE": "mavlink.ATTITUDE",
                     "/mavlink/SERVO_OUTPUT_RAW": "mavlink.SERVO_OUTPUT_RAW",
                     "/mavlink/STATUSTEXT": "mavlink.STATUSTEXT",
                     "/mavlink/DEBUG_FLOAT_ARRAY": "mavlink.DEBUG_FLOAT_ARRAY"}
    assert {s.encoding for s in r["schemas"].values()} == {"jsonschema"}
    assert {ch.message_encoding for ch in r["topics"].values()} == {"json"}
    expected = {"/mavhealth/loe": 300, "/mavhealth/state": 300, "/mavhealth/alert": 2}
    for m in written["msgs"]:
        expected["/mavlink/" + m.name] = expected.get("/mavlink/" + m.name, 0) + 1
    assert r["counts"] == expected
    assert {topic: len(msgs) for topic, msgs in r["messages"].items()} == expected
    assert r["header"].library == f"mavhealth {__version__}"
    assert r["header"].profile == ""


def test_every_message_validates_and_foxglove_can_parse_every_schema(written):
    r = written["read"]
    checked = 0
    for topic, msgs in r["messages"].items():
        schema = json.loads(r["schemas"][topic].data)
        assert foxglove_parse_errors(schema) == [], topic
        for _, _, msg in msgs:
            assert schema_errors(msg, schema) == [], (topic, msg)
            assert set(msg) <= set(schema["properties"]), topic
            checked += 1
    assert checked == sum(r["counts"].values())


def test_loe_values_times_and_nan(written):
    msgs = written["read"]["messages"]["/mavhealth/loe"]
    estimates = written["estimates"]
    for k, ((log_time, publish_time, msg), e) in enumerate(zip(msgs, estimates, strict=True)):
        assert log_time == publish_time == int(round(e.t_s * 1e9))
        assert msg["timestamp"] == {"sec": log_time // 10**9, "nsec": log_time % 10**9}
        # on the ground before the first flight the LOE is the filter's initial value: not judged
        judged = [] if k < 50 else [i for i in range(1, 5) if math.isfinite(e.loe[i - 1])]
        # display values: rounded to 6 decimals (schemas.DISPLAY_DECIMALS)
        assert [msg[f"loe{i}"] for i in judged] == [round(e.loe[i - 1], 6) for i in judged]
        assert [msg[f"loe{i}_std"] for i in judged] == [round(e.loe_std[i - 1], 6) for i in judged]
        assert all(f"loe{i}" not in msg for i in range(1, 5) if i not in judged)
        assert [msg[f"loe{i}_judged"] for i in range(1, 5)] == [i in judged for i in range(1, 5)]
        assert msg["adapt"] == round(e.adapt, 6) and msg["nis"] == round(e.nis, 6)
        assert msg["gate"] == e.gate
        assert msg["gate_code"] == {"disarmed": 0, "ground": 1, "airborne": 2}[e.gate]
        assert msg["degraded"] is e.degraded
    assert "loe3" not in msgs[100][2] and msgs[100][2]["loe4"] == 0.0  # NaN is left out, the rest stays
    # a NaN LOE is a motor not judged: its σ goes too, and the message says why
    assert "loe3_std" not in msgs[100][2] and msgs[100][2]["loe3_not_judged"] == "no finite estimate"
    assert not any(k.endswith("_not_judged") for k in msgs[101][2])
    assert msgs[0][2]["loe1_not_judged"] == "not judged in flight yet" and msgs[299][2]["loe1_judged"]
    assert msgs[101][2]["loe3"] == round(estimates[101].loe[2], 6)
    times = [t for t, _, _ in msgs]
    assert times == sorted(times)


def test_state_and_alerts(written):
    state = written["read"]["messages"]["/mavhealth/state"]
    for (_, _, msg), e in zip(state, written["estimates"], strict=True):
        assert [msg[name] for name in STATE_FIELDS] == [round(v, 6) for v in e.state]
    assert list(state[0][2]) == ["timestamp", *STATE_FIELDS]
    alerts = [m for _, _, m in written["read"]["messages"]["/mavhealth/alert"]]
    assert [(a["level"], a["name"], a["message"]) for a in alerts] == [
        (3, "mavhealth/motor1", "M1 LOE 31% WARNING"), (4, "mavhealth/motor1", "M1 LOE 52% CRITICAL")]
    assert alerts[0]["timestamp"] == {"sec": 13, "nsec": 0}
    assert (alerts[0]["file"], alerts[0]["line"]) == ("", 0)


def test_mavlink_values_truncation_and_nan(written):
    msgs = written["read"]["messages"]
    att = [m for _, _, m in msgs["/mavlink/ATTITUDE"]]
    sent = [m for m in written["msgs"] if m.name == "ATTITUDE"]
    assert att[3]["roll"] == sent[3].fields["roll"]
    assert att[3]["time_boot_ms"] == sent[3].fields["time_boot_ms"]
    assert "roll" not in att[7] and att[7]["pitch"] == -0.02
    servo = [m for _, _, m in msgs["/mavlink/SERVO_OUTPUT_RAW"]]
    assert servo[1]["servo3_raw"] == 1500 + 3 + 2 and isinstance(servo[1]["servo3_raw"], int)
    texts = [m["text"] for _, _, m in msgs["/mavlink/STATUSTEXT"]]
    assert texts[0] == "x" * 256 and texts[1] == "PreArm: all good"
    arrays = [m["data"] for _, _, m in msgs["/mavlink/DEBUG_FLOAT_ARRAY"]]
    assert [len(a) for a in arrays] == [58, 64, 58, 58]
    assert arrays[1] == [0.5 * k for k in range(64)]
    schema = json.loads(written["read"]["schemas"]["/mavlink/SERVO_OUTPUT_RAW"].data)
    assert schema["properties"]["servo1_raw"] == {"type": "integer"}
    assert json.loads(written["read"]["schemas"]["/mavlink/ATTITUDE"].data)["properties"]["roll"] == {
        "type": "number"}
    assert written["counts"]["values_truncated"] == 2
    # the estimate's loe3_step (= loe3 when the estimate gives none) and one ATTITUDE roll; the NaN loe3
    # is a motor not judged, said by loe3_judged, not a number sanitised away
    assert written["counts"]["non_finite_omitted"] == 2
    assert written["counts"]["fields_omitted"] == 0


def test_metadata_and_summary_round_trip(written):
    r = written["read"]
    assert r["metadata"]["mavhealth"] == {"source": "flight.tlog", "vehicle": "sitl-quad", "filter": "atsukf",
                                          "n_motors": "4", "version": __version__, "record": "all"}
    summary = written["summary"]
    assert {k: json.loads(v) for k, v in r["metadata"]["mavhealth.summary"].items()} == summary
    assert [(name, media) for name, media, _ in r["attachments"]] == [("summary.json", "application/json")]
    assert json.loads(r["attachments"][0][2]) == summary
    assert r["metadata"]["mavhealth.counts"]["aborted_by"] == ""


@pytest.mark.parametrize("exc_type", [RuntimeError, KeyboardInterrupt])
def test_exception_inside_with_finishes_the_file_and_propagates(tmp_path, exc_type):
    path = tmp_path / "crash.mcap"
    with pytest.raises(exc_type, match="boom"):
        with McapSink(path, N_MOTORS, record="all") as sink:
            for i in range(60):
                sink.estimate(make_estimate(i))
            sink.message(InputMessage(10.0, "ATTITUDE", {"roll": 0.1}))
            raise exc_type("boom")
    assert sink.closed
    r = read_mcap(path)
    assert r["counts"] == {"/mavhealth/loe": 60, "/mavhealth/state": 60, "/mavlink/ATTITUDE": 1}
    assert r["metadata"]["mavhealth.counts"]["aborted_by"] == exc_type.__name__
    assert "mavhealth.summary" not in r["metadata"]


def test_close_is_idempotent_and_writes_after_close_raise(tmp_path):
    path = tmp_path / "twice.mcap"
    sink = McapSink(path, N_MOTORS)
    sink.estimate(make_estimate(0))
    sink.close({"first": 1})
    sink.close({"second": 2})
    with sink:  # __exit__ after close does nothing either
        pass
    for call, arg in ((sink.estimate, make_estimate(1)), (sink.alert, Alert(1.0, 1, "ok", 0.0, "ok")),
                      (sink.message, InputMessage(1.0, "ATTITUDE", {}))):
        with pytest.raises(ValueError, match="after close"):
            call(arg)
    r = read_mcap(path)
    assert len(r["attachments"]) == 1 and json.loads(r["attachments"][0][2]) == {"first": 1}


def test_binary_stream_output_is_finished_but_left_open():
    buf = io.BytesIO()
    with McapSink(buf, 2, source="s") as sink:
        sink.alert(Alert(2.0, 2, "ok", 0.0, "M2 OK"))
    assert not buf.closed
    r = read_mcap(buf)
    assert r["counts"] == {"/mavhealth/alert": 1}
    assert r["messages"]["/mavhealth/alert"][0][2]["level"] == 2


def test_unwritable_path_raises_output_error_naming_it(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    target = blocker / "sub" / "run.mcap"
    with pytest.raises(OutputError, match="a_file") as info:
        McapSink(target, N_MOTORS)
    assert isinstance(info.value, OSError)
    assert str(target) in str(info.value)
    with pytest.raises(OutputError, match="cannot create file"):
        McapSink(tmp_path, N_MOTORS)  # a directory, not a file


def test_arguments_are_checked():
    with pytest.raises(ConfigError, match="n_motors"):
        McapSink(io.BytesIO(), 0)
    with pytest.raises(ConfigError, match="max_array_items"):
        McapLimits(max_array_items=0)
    with McapSink(io.BytesIO(), N_MOTORS) as sink:
        with pytest.raises(ValueError, match=r"Estimate\.loe"):
            sink.estimate(Estimate(1.0, (0.0,) * 3, (0.0,) * 3, 1.0, "airborne", (0.0,) * 12))
        with pytest.raises(ValueError, match=r"Estimate\.gate"):
            sink.estimate(Estimate(1.0, (0.0,) * 4, (0.0,) * 4, 1.0, "flying", (0.0,) * 12))
        with pytest.raises(ValueError, match=r"Alert\.motor"):
            sink.alert(Alert(1.0, 5, "warning", 0.3, "x"))
        with pytest.raises(ValueError, match=r"Alert\.level"):
            sink.alert(Alert(1.0, 1, "severe", 0.3, "x"))


def test_more_than_64_message_types_are_dropped_and_counted(caplog):
    buf = io.BytesIO()
    with caplog.at_level(logging.WARNING, logger="mavhealth.sinks.mcap_log"):
        with McapSink(buf, N_MOTORS, record="all") as sink:
            for rep in range(2):
                for k in range(70):
                    sink.message(InputMessage(1.0 + rep, f"TYPE_{k:02d}", {"value": float(k)}))
            counts = sink.counts
    assert counts["mavlink_types_dropped"] == 6
    assert counts["mavlink_messages_dropped"] == 12
    assert sum("more than 64" in rec.getMessage() for rec in caplog.records) == 1
    r = read_mcap(buf)
    mavlink = sorted(t for t in r["topics"] if t.startswith("/mavlink/"))
    assert mavlink == [f"/mavlink/TYPE_{k:02d}" for k in range(64)]
    assert r["metadata"]["mavhealth.counts"]["mavlink_types_dropped"] == "6"


def test_changed_field_types_missing_and_extra_fields_do_not_crash():
    buf = io.BytesIO()
    first = {"roll": 0.1, "count": 3, "flag": True, "label": "a", "arr": [1.0, 2.0]}
    later = [
        {"roll": "not a number", "count": 4.0, "flag": 1, "label": 7, "arr": [1.0, math.inf]},
        {"roll": 2, "count": 4.5, "flag": "yes", "label": None, "arr": "nope", "extra": 1},
        {"count": 5},
    ]
    with McapSink(buf, N_MOTORS, record="all") as sink:
        sink.message(InputMessage(1.0, "MIXED", first))
        for i, fields in enumerate(later):
            sink.message(InputMessage(2.0 + i, "MIXED", fields))
        counts = sink.counts
    r = read_mcap(buf)
    schema = json.loads(r["schemas"]["/mavlink/MIXED"].data)
    out = [m for _, _, m in r["messages"]["/mavlink/MIXED"]]
    for msg in out:
        assert schema_errors(msg, schema) == [], msg
    strip = [{k: v for k, v in m.items() if k != "timestamp"} for m in out]
    assert strip[0] == first
    assert strip[1] == {"count": 4, "flag": True, "label": "7"}  # roll and the inf array left out
    assert strip[2] == {"roll": 2}  # an int is a number; 4.5, "yes", None and "nope" do not fit
    assert strip[3] == {"count": 5}  # missing fields are left out
    assert counts["fields_dropped"] == 1  # "extra"
    assert counts["fields_coerced"] == 3  # 4.0 → 4, 1 → true, 7 → "7"
    assert counts["fields_omitted"] == 1 + 4 + 4
    assert counts["non_finite_omitted"] == 1


def test_bad_names_bad_times_and_renamed_fields():
    buf = io.BytesIO()
    with McapSink(buf, 1, record="all") as sink:
        sink.message(InputMessage(1.0, "bad name!", {"x": 1.0}))
        sink.message(InputMessage(1.0, "", {"x": 1.0}))
        sink.message(InputMessage(math.nan, "GOOD", {"x": 1.0}))
        sink.message(InputMessage(-5.0, "GOOD", {"x": 2.0, "timestamp": 7, "mavpackettype": "GOOD"}))
        sink.message(InputMessage(1e30, "GOOD", {"x": 3.0}))
        counts = sink.counts
    r = read_mcap(buf)
    assert set(r["topics"]) == {"/mavhealth/loe", "/mavhealth/state", "/mavhealth/alert", "/mavlink/GOOD"}
    good = r["messages"]["/mavlink/GOOD"]
    assert [t for t, _, _ in good] == [0, 2**64 - 1]
    assert good[0][2] == {"timestamp": {"sec": 0, "nsec": 0}, "x": 2.0, "msg_timestamp": 7}
    assert (counts["bad_names"], counts["bad_times"]) == (2, 1)


def test_awkward_keys_survive_the_fast_path():
    fields = {"a%d": 1.5, '"q"': 2, "\u00e9\\": 3.25, "%(x)s": -4}
    buf = io.BytesIO()
    with McapSink(buf, 1, record="all") as sink:
        for t_s in (1.0, 2.0):  # the second one takes the printf path
            sink.message(InputMessage(t_s, "KEYS", fields))
    out = read_mcap(buf)["messages"]["/mavlink/KEYS"]
    assert [{k: v for k, v in m.items() if k != "timestamp"} for _, _, m in out] == [fields, fields]


def test_time_ns():
    assert time_ns(1.5) == 1_500_000_000
    assert time_ns(0.1234567891) == 123456789
    assert time_ns(-1.0) == 0
    assert time_ns(math.inf) is None and time_ns(math.nan) is None and time_ns("1") is None


_values = st.one_of(
    st.none(), st.booleans(), st.integers(-(2**70), 2**70), st.floats(), st.text(max_size=300),
    st.lists(st.one_of(st.floats(), st.integers(-100, 100), st.booleans()), max_size=80),
    st.binary(max_size=80),
)
_fields = st.dictionaries(st.text(max_size=70), _values, max_size=12)


@st.composite
def _message_fields(draw) -> list[dict]:
    """Random dicts, and dicts sharing one key set with values of (often) the same types, so that both
    the coercing and the fast paths (json and printf) are exercised."""
    if draw(st.booleans()):
        return draw(st.lists(_fields, min_size=1, max_size=4))
    keys = draw(st.lists(st.text(max_size=12), min_size=1, max_size=6, unique=True))
    scalar = st.one_of(st.floats(), st.integers(-(2**66), 2**66), st.text(max_size=300), st.booleans())
    first = [draw(scalar) for _ in keys]
    out = [dict(zip(keys, first, strict=True))]
    for _ in range(draw(st.integers(1, 4))):
        same_types = [draw(st.from_type(type(v))) if draw(st.booleans()) else v for v in first]
        out.append(dict(zip(keys, same_types, strict=True)))
    return out


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(messages=_message_fields())
def test_untrusted_fields_always_give_valid_messages(messages):
    buf = io.BytesIO()
    with McapSink(buf, 1, record="all") as sink:
        for i, fields in enumerate(messages):
            sink.message(InputMessage(1.0 + i, "FUZZ", fields))
    r = read_mcap(buf)
    schema = json.loads(r["schemas"]["/mavlink/FUZZ"].data)
    assert foxglove_parse_errors(schema) == []
    out = r["messages"]["/mavlink/FUZZ"]
    assert len(out) == len(messages)
    for (_, _, msg), fields in zip(out, messages, strict=True):
        assert schema_errors(msg, schema) == [], msg
        for key, value in fields.items():  # a finite float sent to a number field comes back exactly
            if (key not in ("timestamp", "msg_timestamp") and type(value) is float and math.isfinite(value)
                    and schema["properties"].get(key, {}).get("type") == "number"):
                assert msg[key] == value


def test_many_estimates_and_messages_all_land_in_one_file():
    """5000 estimates and thousands of input messages through one sink: every one is in the file, on as many
    channels as there are topics (not one channel or encoder per message). How fast: bench/replay_speed.py
    (its recording stage), not a timing assertion here."""
    estimates = [make_estimate(i % 300) for i in range(5000)]
    msgs = input_messages() * 40
    buf = io.BytesIO()
    with McapSink(buf, N_MOTORS, record="all") as sink:
        for e in estimates:
            sink.estimate(e)
        for m in msgs:
            sink.message(m)
    buf.seek(0)
    summary = make_reader(buf).get_summary()
    counts = summary.statistics.channel_message_counts
    topics = {c.id: c.topic for c in summary.channels.values()}
    by_topic = {topics[i]: n for i, n in counts.items()}
    assert by_topic["/mavhealth/loe"] == 5000
    inputs = {t: n for t, n in by_topic.items() if t.startswith("/mavlink/")}
    assert sum(inputs.values()) == len(msgs) > 5000
    assert len(inputs) == len({m.name for m in msgs})


# -- summary -----------------------------------------------------------------------------------------------

def test_summary_schema_exact():
    estimates = [make_estimate(i) for i in range(300)]
    alerts = [Alert(12.0, 2, "critical", 0.61, "M2 CRIT"), Alert(14.0, 2, "warning", 0.35, "M2 WARN"),
              Alert(16.0, 1, "warning", 0.3012345, "M1 WARN"), Alert(17.0, 1, "ok", 0.1, "M1 OK"),
              Alert(18.0, 1, "critical", 0.55, "M1 CRIT")]
    s = summary_for(estimates, alerts, InputStats(messages=1234, bad=5, gaps=2))
    assert list(s) == ["source", "vehicle", "filter", "t_start_s", "t_end_s", "estimates", "verdict",
                       "verdict_reason", "airborne_s", "judged_s", "motors", "alerts", "input"]
    assert (s["source"], s["vehicle"], s["filter"]) == ("flight.tlog", "sitl-quad", "atsukf")
    assert (s["t_start_s"], s["t_end_s"], s["estimates"]) == (10.0, round(10.0 + 0.02 * 299, 4), 300)
    assert type(s["estimates"]) is int and type(s["t_start_s"]) is float
    assert [list(m) for m in s["motors"]] == [["motor", "verdict", "loe_flight", "loe_flight_ci",
                                                 "loe_flight_from", "judged_s",
                                                "not_judged", "loe_final", "loe_last_judged", "loe_max",
                                                "first_warning_s", "first_critical_s"]] * 4
    m1, m2, m3, m4 = s["motors"]
    assert [m["motor"] for m in s["motors"]] == [1, 2, 3, 4]
    assert m1["loe_final"] == 0.6 and m1["loe_max"] == 0.6
    assert (m1["first_warning_s"], m1["first_critical_s"]) == (16.0, 18.0)
    assert (m2["first_warning_s"], m2["first_critical_s"]) == (12.0, 12.0)  # critical implies warning
    assert (m3["first_warning_s"], m4["first_critical_s"]) == (None, None)
    # airborne for 50 <= i < 280: the larger disarmed values after it do not count; the NaN is skipped
    assert m3["loe_max"] == round(0.02 + 1e-4 * 279, 4) and m3["loe_final"] == round(0.02 + 1e-4 * 299, 4)
    assert s["alerts"][2] == {"t_s": 16.0, "motor": 1, "level": "warning", "loe": 0.3012, "text": "M1 WARN"}
    assert [list(a) for a in s["alerts"]] == [["t_s", "motor", "level", "loe", "text"]] * 5
    assert s["input"] == {"messages": 1234, "bad": 5, "gaps": 2, "stopped": None}
    assert json.loads(json.dumps(s, allow_nan=False)) == s


def test_summary_nan_becomes_null_and_empty_run():
    builder = SummaryBuilder("src", "veh", "ukf", 2)
    assert builder.result(InputStats())["t_start_s"] is None
    empty = builder.result(InputStats())
    assert empty["estimates"] == 0 and empty["motors"][0] == {
        "motor": 1, "verdict": "not judged", "loe_flight": None, "loe_flight_ci": None,
        "loe_flight_from": "flight", "judged_s": 0.0,
        "not_judged": {}, "loe_final": None, "loe_last_judged": None, "loe_max": None,
        "first_warning_s": None, "first_critical_s": None}
    assert (empty["verdict"], empty["airborne_s"], empty["judged_s"]) == ("not judged", 0.0, 0.0)
    builder.estimate(Estimate(1.0, (math.nan, 0.2), (0.1, 0.1), 1.0, "airborne", (0.0,) * 12))
    builder.alert(Alert(1.0, 1, "warning", math.nan, "M1 ?"))
    s = builder.result(InputStats())
    assert s["motors"][0]["loe_final"] is None and s["motors"][0]["loe_max"] is None
    assert s["motors"][1]["loe_max"] == 0.2
    assert s["alerts"][0]["loe"] is None
    with pytest.raises(ValueError, match=r"Alert\.motor"):
        builder.alert(Alert(1.0, 3, "warning", 0.3, "x"))
    with pytest.raises(ValueError, match=r"Estimate\.loe"):
        builder.estimate(Estimate(1.0, (0.0,), (0.0,), 1.0, "airborne", (0.0,) * 12))


def test_write_summary_is_atomic(tmp_path):
    path = tmp_path / "deep" / "dir" / "summary.json"
    good = summary_for([make_estimate(i) for i in range(10)], [])
    write_summary(path, good)
    assert json.loads(path.read_text()) == good
    with pytest.raises(TypeError):
        write_summary(path, {**good, "bad": object()})
    with pytest.raises(ValueError):
        write_summary(path, {**good, "nan": math.nan})
    assert json.loads(path.read_text()) == good  # untouched
    assert sorted(p.name for p in path.parent.iterdir()) == ["summary.json"]  # no temp file left


def test_write_summary_refuses_unwritable_path(tmp_path):
    blocker = tmp_path / "plain_file"
    blocker.write_text("x")
    target = blocker / "summary.json"
    with pytest.raises(OutputError) as info:
        write_summary(target, {"a": 1})
    assert str(target) in str(info.value) and isinstance(info.value, OSError)
    with pytest.raises(OutputError, match="summary_dir"):
        (tmp_path / "summary_dir").mkdir()
        write_summary(tmp_path / "summary_dir", {"a": 1})  # a directory: os.replace fails
    assert [p.name for p in (tmp_path / "summary_dir").iterdir()] == []


def test_summary_sink_writes_the_given_summary_once(tmp_path):
    path = tmp_path / "out" / "summary.json"
    given_summary = summary_for([make_estimate(i) for i in range(5)], [])
    with SummarySink(path, "flight.tlog", "sitl-quad", "atsukf", N_MOTORS) as sink:
        sink.estimate(make_estimate(0))
        sink.message(InputMessage(1.0, "ATTITUDE", {}))
        assert not path.exists()
        sink.close(given_summary)
        sink.close({"other": 1})
    assert json.loads(path.read_text()) == given_summary
    with pytest.raises(ValueError, match="after close"):
        sink.estimate(make_estimate(1))


def test_summary_sink_alone_writes_its_own_summary_even_on_an_exception(tmp_path):
    path = tmp_path / "summary.json"
    with pytest.raises(KeyboardInterrupt):
        with SummarySink(path, "src", "veh", "ukf", N_MOTORS) as sink:
            for i in range(60):
                sink.estimate(make_estimate(i))
            sink.alert(Alert(10.5, 2, "warning", 0.3, "M2 WARN"))
            sink.message(InputMessage(10.5, "ATTITUDE", {}))
            raise KeyboardInterrupt
    s = json.loads(path.read_text())
    assert s["estimates"] == 60 and s["motors"][1]["first_warning_s"] == 10.5
    assert s["input"] == {"messages": 1, "bad": 0, "gaps": 0, "stopped": None}


def test_summary_sink_checkpoint_marks_the_summary_incomplete_and_survives_a_bad_path(tmp_path, caplog):
    path = tmp_path / "summary.json"
    path.write_text('{"stale": true}')
    sink = SummarySink(path, "src", "veh", "ukf", N_MOTORS)
    assert sink.checkpoint({"estimates": 3}) is True
    assert json.loads(path.read_text()) == {"estimates": 3, "complete": False}
    sink.close()
    assert json.loads(path.read_text())["complete"] is True
    (tmp_path / "file").write_text("x")
    bad = SummarySink(tmp_path / "file" / "s.json", "src", "veh", "ukf", N_MOTORS)
    with caplog.at_level(logging.WARNING):
        assert bad.checkpoint({}) is False and bad.checkpoint({}) is False
    assert sum("s.json" in r.getMessage() for r in caplog.records) == 1  # said once
    with pytest.raises(OutputError):
        bad.close()


def test_mcap_flush_settings_are_checked(tmp_path):
    with pytest.raises(ConfigError, match="flush_every_s"):
        McapSink(tmp_path / "x.mcap", N_MOTORS, flush_every_s=0)
    with McapSink(io.BytesIO(), N_MOTORS, flush_every_s=None, flush_every_log_s=None) as sink:
        sink.estimate(make_estimate(0))
        sink.flush()


def test_a_notice_goes_to_the_gcs_as_a_warning_and_to_the_mcap_alert_log(tmp_path):
    """events.Notice: a state of the link the user must see now (ATTITUDE stopped)."""
    from mcap.reader import make_reader

    from mavhealth.events import Notice
    from mavhealth.sinks import McapSink

    path = tmp_path / "n.mcap"
    with McapSink(path, 4) as sink:
        sink.notice(Notice(12.5, "mavhealth: no ATTITUDE, health paused"))
    with open(path, "rb") as f:
        logs = [json.loads(m.data) for _, c, m in make_reader(f).iter_messages()
                if c.topic == "/mavhealth/alert"]
    assert logs == [{"timestamp": {"sec": 12, "nsec": 500000000}, "level": 3,
                     "message": "mavhealth: no ATTITUDE, health paused", "name": "mavhealth/link", "file": "",
                     "line": 0}]


def _wait_for(predicate, timeout_s: float = 10.0) -> bool:
    import time

    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


def test_summary_sink_background_checkpoints_are_written_by_its_thread_and_the_final_wins(tmp_path, caplog):
    """A live run's summary sink writes its checkpoints off the packet thread: the newest one lands, a
    summary that does not serialise still raises at the call, and close writes the final summary after
    any checkpoint in flight (never a checkpoint after it)."""
    path = tmp_path / "summary.json"
    sink = SummarySink(path, "src", "veh", "ukf", N_MOTORS, own_builder=False, background=True)
    for i in range(50):
        assert sink.checkpoint({"estimates": i}) is True
    assert _wait_for(lambda: path.exists() and json.loads(path.read_text()) == {"estimates": 49,
                                                                                  "complete": False})
    with pytest.raises(ValueError):
        sink.checkpoint({"loe": math.nan})
    sink.checkpoint({"estimates": 50})
    sink.close({"estimates": 51, "complete": True})
    assert not sink._writer.is_alive()
    assert json.loads(path.read_text()) == {"estimates": 51, "complete": True}
    (tmp_path / "file").write_text("x")
    bad = SummarySink(tmp_path / "file" / "s.json", "src", "veh", "ukf", N_MOTORS, own_builder=False,
                      background=True)
    with caplog.at_level(logging.WARNING):
        bad.checkpoint({})
        assert _wait_for(lambda: bad._checkpoint_failed)
        assert bad.checkpoint({}) is False
    with pytest.raises(OutputError):
        bad.close({"complete": True})


def test_summary_builder_bounds_a_checkpoint_s_medians_to_an_even_subsample():
    """``result(sample_limit=N)`` takes each motor's flight median over every k-th sample (at most ~N of
    them); without a limit over all of them. A drift makes the two differ, so the test can tell."""
    import numpy as np

    b = SummaryBuilder("src", "veh", "ukf", 1)
    loe = [0.5 * (i / 9_999) ** 3 for i in range(10_000)]
    for i, g in enumerate(loe):
        b.estimate(Estimate(0.02 * i, (g,), (0.01,), 1.0, "airborne", (0.0,) * 12, 1.0))
    every = -(-10_000 // 7)
    exact = b.result(InputStats())["motors"][0]["loe_flight"]
    bounded = b.result(InputStats(), sample_limit=7)["motors"][0]["loe_flight"]
    assert exact == round(float(np.median(loe)), 4)
    assert bounded == round(float(np.median(loe[::every])), 4) and bounded != exact


def test_a_live_run_s_summary_checkpoints_are_written_in_the_background(tmp_path):
    from mavhealth.sinks import run_sinks

    class _Monitor:
        class profile:  # noqa: N801 - what run_sinks reads of a monitor
            n_motors, name = N_MOTORS, "quad"
        filter_name = "atsukf"

    for background in (False, True):
        sinks = run_sinks(tmp_path / f"{background}.mcap", tmp_path / f"{background}.json", "x.tlog",
                          background_checkpoints=background)(_Monitor())
        summary = [s for s in sinks if isinstance(s, SummarySink)][0]
        assert summary._background is background
        for s in sinks:
            s.close({"complete": True}) if isinstance(s, SummarySink) else s.close(None)
