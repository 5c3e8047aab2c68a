"""node/protocol.py and node/messages.py: the published messages, encoded and decoded, against docs/protocol.md."""

import dataclasses
import re
from dataclasses import dataclass
from pathlib import Path

import msgpack
import numpy as np
import pytest

from skelcast.drivers.base import Driver, DriverHealth, SensorTransform
from skelcast.model.runtime.contract import SkeletonFrame
from skelcast.model.runtime.wire import WireError
from skelcast.node.forecaster import PositionsForecaster
from skelcast.node.messages import (
    INPUT_STATES,
    STATUS_TRACK_STATES,
    ExpertsStatus,
    Forecast,
    InputStatus,
    Latency,
    Meta,
    Person,
    RadiusCalibrationStatus,
    Status,
    WholeBodyStatus,
)
from skelcast.node.plausibility import REASONS
from skelcast.node.protocol import SCHEMA, TOPICS, decode, encode, topic_prefix
from skelcast.node.runner import Node


def forecast_body():
    return {"origin_ns": 1_767_225_600_000_000_000, "seq": 4, "people": [
        {"track_id": 2, "forecast": np.arange(10 * 17 * 3, dtype=np.float32).reshape(10, 17, 3),
         "imputed": np.zeros(17, dtype=bool)}]}


def test_round_trip_with_nested_arrays():
    message = encode("forecast", forecast_body())
    assert message.startswith(topic_prefix("forecast")) and message.startswith(b"skelcast/forecast ")
    kind, body = decode(message)
    assert kind == "forecast" and body["schema"] == SCHEMA and body["version"] == 1
    person = body["people"][0]
    np.testing.assert_array_equal(person["forecast"], forecast_body()["people"][0]["forecast"])
    assert person["imputed"].dtype == bool and body["origin_ns"] == 1_767_225_600_000_000_000


def test_payload_is_plain_msgpack_any_language_can_read():
    payload = encode("meta", {"joint_names": ["pelvis"]}).partition(b" ")[2]
    raw = msgpack.unpackb(payload, raw=False)  # no ext types: a plain decoder reads every field
    assert raw["kind"] == "meta" and raw["joint_names"] == ["pelvis"]


@pytest.mark.parametrize("message, match", [
    (b"nonsense", "does not start with a skelcast/<kind> topic"),
    (b"skelcast/weather {}", "unknown message kind 'weather'"),
    (b"skelcast/meta \xc1", "payload is not msgpack"),
    (b"skelcast/meta " + msgpack.packb([1, 2]), "payload must be a map"),
    (b"skelcast/meta " + msgpack.packb({"schema": SCHEMA, "version": 2, "kind": "meta"}), "version 2"),
    (b"skelcast/meta " + msgpack.packb({"schema": SCHEMA, "version": True, "kind": "meta"}), "version True"),
    (b"skelcast/meta " + msgpack.packb({"schema": SCHEMA, "version": 1, "kind": "status"}), "payload says 'status'"),
    (b"skelcast/meta " + msgpack.packb({"schema": SCHEMA, "version": 1, "kind": "meta",
                                       "x": {"dtype": "<f4", "shape": [2], "data": b"abc"}}), "meta.x: 3 data bytes"),
])
def test_malformed_messages_are_wire_errors(message, match):
    with pytest.raises(WireError, match=match):
        decode(message)


def test_unknown_kind_and_unpublishable_values_are_refused():
    with pytest.raises(ValueError, match="unknown message kind"):
        encode("weather", {})
    with pytest.raises(TypeError, match="cannot publish a object"):
        encode("meta", {"x": object()})


# --- docs/protocol.md's forecast stream, read here and held against what the node sends ----------------------

DOC = Path(__file__).resolve().parents[2] / "docs" / "protocol.md"
MODEL = Path(__file__).resolve().parents[2] / "model" / "weights" / "constant_velocity_xyz.onnx"
TYPES = ("int", "str", "float", "map", "[str]", "[map]", "[int]", "[[int, int]]")


@dataclass
class Field:
    """One field as the doc gives it: a type (or None: not given), an array's dtype and shape, the keys of a
    map, the values a string may take, a number it equals."""

    name: str
    type: str = None
    dtype: str = None
    shape: tuple = None  # ints, "H" for the horizon
    keys: tuple = None
    choices: tuple = None
    number: float = None
    optional: bool = False  # "(optional: ...)": sent only when there is a value


def _split(text, separator):
    """`text` split at `separator` outside parentheses and brackets."""
    parts, depth, current = [], 0, ""
    for char in text:
        depth += (char in "([") - (char in ")]")
        if char == separator and depth == 0:
            parts.append(current)
            current = ""
        else:
            current += char
    return [p.strip() for p in parts + [current] if p.strip()]


def _field(name, type_text, description):
    """A Field from a doc entry: `name`, then its type words, then what it means (a parenthetical in prose)."""
    spec = Field(name)
    array = re.search(r"`([<|][a-z]\d)` \[([^\]]*)\]", type_text)
    words = type_text.split("(")[0].strip()
    inner = description.strip()
    inner = inner[1:-1] if inner.startswith("(") and inner.endswith(")") else inner
    if array:
        spec.type, spec.dtype = "array", array[1]
        spec.shape = tuple(int(d) if d.strip().isdigit() else d.strip() for d in array[2].split(","))
    elif words in TYPES:
        spec.type = words
    elif inner.startswith("[[parent, child]]"):
        spec.type = "[[int, int]]"
    elif inner.split(",")[0] in TYPES or inner.startswith("map"):
        spec.type = "map" if inner.startswith("map") else inner.split(",")[0]
    named = re.findall(r"`([^`]+)`", inner.split(";")[0])
    if spec.type == "map" and named:
        spec.keys = tuple(named)
    elif spec.type in ("str", None) and named and not array:
        spec.choices = tuple(named)
    if re.match(r"^\d+\.\d+\b", inner):
        spec.number = float(inner.split()[0])
    spec.optional = inner.startswith("optional")
    return spec


def _prose_fields(text, separator):
    """Fields of a prose list: "`a` int; `b` str (...)" (separator ';') or "`a`, `b` (...)" (',')."""
    fields = {}
    for item in _split(" ".join(text.split()).rstrip("."), separator):
        match = re.match(r"`(\w+)`\s*([^(]*)(\(.*\))?\s*$", item)
        assert match, f"docs/protocol.md: cannot read the entry {item!r}"
        name, type_text, description = match[1], match[2].strip(), match[3] or ""
        if type_text.startswith("array"):
            type_text = type_text[len("array"):].strip()
        fields[name] = _field(name, type_text, description)
    return fields


def documented_stream():
    """{"envelope", "forecast", "person", "meta", "status"} -> {name: Field}, read from docs/protocol.md."""
    text = DOC.read_text()
    start = text.index("## Forecast stream (ZeroMQ), version 1")
    section = text[start:text.index("\n## ", start + 1)]
    envelope = re.search(r"Every map carries (.*?)\.\s", section, re.DOTALL)[1]
    doc = {"envelope": {m[1]: Field(m[1], choices=(m[2],) if m[2] else None)
                        for m in re.finditer(r"`(\w+)`(?: = `([^`]+)`)?", envelope)}}
    forecast = re.search(r"^### `forecast`.*?\n\n(\|.*?)\n\n", section, re.DOTALL | re.MULTILINE)[1]
    rows = [[cell.strip() for cell in line.strip("|").split("|")] for line in forecast.splitlines()[2:]]
    doc["forecast"] = {row[0].strip("`"): _field(row[0].strip("`"), row[1], row[2]) for row in rows}
    person = re.search(r"^Each person: (.*?)\n\n", section, re.DOTALL | re.MULTILINE)[1]
    doc["person"] = _prose_fields(person, ";")
    for kind in ("meta", "status"):
        body = re.search(rf"^### `{kind}`[^\n]*\n(.*?)(?:\n\n|\Z)", section, re.DOTALL | re.MULTILINE)[1]
        doc[kind] = _prose_fields(body, ",")
    for name, spec in doc["meta"].items():  # "as above": a meta field the forecast table has is typed there
        if spec.type is None and name in doc["forecast"]:
            doc["meta"][name] = doc["forecast"][name]
    return doc


def test_the_doc_reader_reads_the_forecast_stream_section():
    doc = documented_stream()
    assert set(doc["envelope"]) == {"schema", "version", "kind"}
    assert doc["envelope"]["schema"].choices == ("skelcast/forecast_stream",)
    assert doc["forecast"]["dt_s"].number == 0.04 and doc["forecast"]["model"].keys == ("name", "sha256")
    assert doc["person"]["forecast"] == Field("forecast", "array", "<f4", ("H", 17, 3))
    assert doc["person"]["imputed"].dtype == "|b1" and doc["person"]["state"].choices == ("tracked", "coasting",
                                                                                          "lost")
    assert doc["meta"]["edges"].type == "[[int, int]]" and doc["meta"]["units"].choices == ("m",)
    assert doc["status"]["latency_ms"].keys == ("p50", "p95", "p99", "max") and doc["status"]["tracks"].keys is None
    assert doc["status"]["driver"].keys == ("connected", "frames", "errors", "lost", "clock_resets", "clock_outliers",
                                            "state", "last_error")
    assert doc["status"]["input"].keys == ("state", "reason")
    assert doc["person"]["history_ticks"].type == "int" and not doc["person"]["history_ticks"].optional
    assert doc["person"]["present"] == Field("present", "array", "<f4", (17, 3), optional=True)
    assert doc["person"]["safety_radius"] == Field("safety_radius", "array", "<f4", ("H", 17), optional=True)
    assert doc["meta"]["miss_rate"].type == "float" and not doc["meta"]["miss_rate"].optional
    assert doc["status"]["radius_calibration"].keys == ("target_coverage", "scale", "coverage", "scored")
    assert doc["status"]["experts"].keys == ("experts", "learning_rate", "weights", "recent_error_m", "published_error_m",
                                             "scored")


def _is(value, type_name):
    checks = {"int": lambda v: type(v) is int, "str": lambda v: isinstance(v, str),
              "float": lambda v: type(v) is float, "map": lambda v: isinstance(v, dict),
              "[str]": lambda v: isinstance(v, list) and all(isinstance(x, str) for x in v),
              "[int]": lambda v: isinstance(v, list) and all(type(x) is int for x in v),
              "[map]": lambda v: isinstance(v, list) and all(isinstance(x, dict) for x in v),
              "[[int, int]]": lambda v: isinstance(v, list) and all(
                  isinstance(x, list) and len(x) == 2 and all(type(i) is int for i in x) for x in v)}
    return checks[type_name](value)


def assert_as_documented(body, documented, where, horizon):
    required = {name for name, spec in documented.items() if not spec.optional}
    assert required <= set(body) <= set(documented), f"{where}: sent {sorted(body)}, documented {sorted(documented)}"
    for name, spec in documented.items():
        if name not in body:
            continue
        value, at = body[name], f"{where}.{name}"
        if spec.type == "array":
            shape = tuple(horizon if d == "H" else d for d in spec.shape)
            assert isinstance(value, np.ndarray) and value.dtype.str == spec.dtype and value.shape == shape, at
        elif spec.type is not None:
            assert _is(value, spec.type), f"{at}: {value!r} is not {spec.type}"
        if spec.keys is not None:
            assert set(value) == set(spec.keys), f"{at}: keys {sorted(value)}, documented {spec.keys}"
        if spec.choices is not None:
            assert str(value) in spec.choices, f"{at}: {value!r} not one of {spec.choices}"
        if spec.number is not None:
            assert value == pytest.approx(spec.number), at


class RawPublisher:
    def __init__(self):
        self.messages = []

    def send(self, message):
        self.messages.append(message)


class QuietDriver(Driver):
    name = "quiet"

    def frames(self):
        return iter(())


def node_messages(model=MODEL):
    """The bytes a node publishes for two walking tracks (one with a hidden wrist), stepped until both are lost."""
    start, out = 1_000_000_000_000, RawPublisher()
    now = iter(range(start, start + 10**12, 1_000_000))
    node = Node(QuietDriver(), PositionsForecaster(model), out, SensorTransform.identity(), max_age_s=10.0,
                status_every_s=0.5, clock=lambda: next(now))
    for k in range(40):
        frames = []
        for track, count in ((1, 40), (2, 35)):
            if k < count:
                pose = np.zeros((17, 3), np.float32)
                pose[:, 0], pose[:, 2] = 0.04 * k * track, np.linspace(0.1, 1.6, 17)
                pose[13] = np.nan if track == 2 and k > 32 else pose[13]
                frames.append(SkeletonFrame(start + k * 40_000_000, pose, np.ones(17, np.float32), track, "t"))
        node.step(frames, start + k * 40_000_000 + 1_000_000)
    for k in range(40, 100):
        node.step([], start + k * 40_000_000)
    node.send_status(start + 100 * 40_000_000)
    return out.messages


def assert_stream_as_documented(messages):
    """Every field of every message kind, by name, type, dtype and shape; decoded as a subscriber does. Returns
    the person fields and the states (person and status) seen."""
    doc = documented_stream()
    seen_kinds, seen_states, seen_fields, status_states = set(), set(), set(), set()
    for message in messages:
        kind, body = decode(message)
        seen_kinds.add(kind)
        envelope = {name: body.pop(name) for name in doc["envelope"]}
        assert_as_documented(envelope, doc["envelope"], kind, None)  # decode() has checked kind against the topic
        assert_as_documented(body, doc[kind], kind, body.get("horizon"))
        for i, person in enumerate(body.get("people", []) if kind == "forecast" else []):
            seen_states.add(person["state"])
            seen_fields |= set(person)
            assert_as_documented(person, doc["person"], f"forecast.people[{i}]", body["horizon"])
        status_states |= set(body["tracks"]) if kind == "status" else set()
    assert seen_kinds == set(TOPICS) and seen_states == {"tracked", "coasting", "lost"}
    return seen_fields, status_states


def test_what_the_node_sends_is_what_docs_protocol_md_says():
    person_fields, status_states = assert_stream_as_documented(node_messages())
    assert "present" not in person_fields  # the baseline model does not estimate it
    assert "safety_radius" in person_fields  # optional for readers of older nodes; this node always sends it
    assert status_states == {"tracked", "coasting"}
    tracks = re.search(r"`tracks` \(map state -> count; (.*?)\), `driver`", " ".join(DOC.read_text().split()))[1]
    assert re.findall(r"`(\w+)`", tracks) == list(STATUS_TRACK_STATES)


def test_a_camera_model_adds_the_present_pose_as_documented(camera_model):
    person_fields, status_states = assert_stream_as_documented(node_messages(camera_model))
    assert "present" in person_fields and status_states == set(STATUS_TRACK_STATES)


def test_the_message_classes_have_the_documented_fields_in_order():
    doc = documented_stream()
    for cls, section in ((Forecast, "forecast"), (Person, "person"), (Meta, "meta"), (Status, "status")):
        assert [f.name for f in dataclasses.fields(cls)] == list(doc[section]), cls.__name__
    assert [f.name for f in dataclasses.fields(Latency)] == list(doc["status"]["latency_ms"].keys)
    calibration = doc["status"]["radius_calibration"]
    assert [f.name for f in dataclasses.fields(RadiusCalibrationStatus)] == list(calibration.keys)
    assert [f.name for f in dataclasses.fields(ExpertsStatus)] == list(doc["status"]["experts"].keys)
    assert [f.name for f in dataclasses.fields(WholeBodyStatus)] == list(doc["status"]["whole_body"].keys)
    assert [f.name for f in dataclasses.fields(DriverHealth)] == list(doc["status"]["driver"].keys)
    assert [f.name for f in dataclasses.fields(InputStatus)] == list(doc["status"]["input"].keys)
    states = re.search(r"`input` \(map .*?: `state` is (.*?); `reason`", " ".join(DOC.read_text().split()))[1]
    assert re.findall(r"`(\w+)`", states) == list(INPUT_STATES)
    assert list(doc["status"]["rejected"].keys) == list(REASONS)  # node/plausibility.py's reasons, in order
