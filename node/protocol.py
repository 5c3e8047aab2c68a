"""The node's published messages, schema v1 (docs/protocol.md, "Forecast stream"), both ends.

Each ZeroMQ message is one frame: a topic, a space, then a msgpack map. A planner subscribes to the
topic prefix it wants; single-frame messages keep ZMQ_CONFLATE usable (it drops multipart messages).
"""

import msgpack

from skelcast.model.runtime.wire import WireError, decode_array, encode_array

SCHEMA = "skelcast/forecast_stream"
VERSION = 1
TOPICS = ("forecast", "meta", "status")
_PREFIX = "skelcast/"


def topic_prefix(kind):
    """The bytes a subscriber subscribes to for one message kind."""
    if kind not in TOPICS:
        raise ValueError(f"unknown message kind {kind!r}: one of {TOPICS}")
    return f"{_PREFIX}{kind} ".encode()


def encode(kind, body):
    """Topic + msgpack of `body` (a dict; numpy arrays anywhere inside become array maps)."""
    payload = {"schema": SCHEMA, "version": VERSION, "kind": kind} | body
    return topic_prefix(kind) + msgpack.packb(payload, default=_encode_extra)


def _encode_extra(value):
    try:
        return encode_array(value)
    except (WireError, AttributeError, TypeError):
        raise TypeError(f"cannot publish a {type(value).__name__}") from None


_ARRAY_KEYS = {"dtype", "shape", "data"}


def _decode_arrays(value, name):
    if isinstance(value, dict):
        if set(value) == _ARRAY_KEYS:
            return decode_array(value, name)
        return {k: _decode_arrays(v, f"{name}.{k}") for k, v in value.items()}
    if isinstance(value, list):
        return [_decode_arrays(v, f"{name}[{i}]") for i, v in enumerate(value)]
    return value


def decode(message):
    """(kind, body) of a received message, arrays as numpy; WireError says what is wrong."""
    topic, sep, payload = message.partition(b" ")
    if not sep or not topic.startswith(_PREFIX.encode()):
        raise WireError(f"message does not start with a {_PREFIX}<kind> topic: {message[:40]!r}")
    kind = topic[len(_PREFIX):].decode(errors="replace")
    if kind not in TOPICS:
        raise WireError(f"unknown message kind {kind!r}")
    try:
        body = msgpack.unpackb(payload, raw=False)
    except (ValueError, msgpack.UnpackException) as exc:
        raise WireError(f"{kind}: payload is not msgpack ({exc})") from None
    if not isinstance(body, dict):
        raise WireError(f"{kind}: payload must be a map")
    if body.get("schema") != SCHEMA or type(body.get("version")) is not int or body["version"] != VERSION:
        raise WireError(f"{kind}: schema {body.get('schema')!r} version {body.get('version')!r}; "
                        f"this reader knows {SCHEMA!r} version {VERSION}")
    if body.get("kind") != kind:
        raise WireError(f"topic says {kind!r} but the payload says {body.get('kind')!r}")
    return kind, _decode_arrays(body, kind)
