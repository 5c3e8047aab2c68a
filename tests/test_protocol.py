"""node/protocol.py: the published messages, encoded and decoded (both ends of docs/protocol.md)."""

import msgpack
import numpy as np
import pytest
from skelcast.model.wire import WireError
from skelcast.node.protocol import SCHEMA, decode, encode, topic_prefix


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
