"""Numpy arrays inside msgpack, as maps any language can decode (no msgpack ext types).

An array is {"dtype": "<f4", "shape": [17, 3], "data": <bytes, C order>}; docs/protocol.md is the
specification. Used by the recording format and the node's published messages alike.
"""

import math

import numpy as np

# Little-endian (or byte-sized) numeric types only: a reader on any machine knows what it gets.
ALLOWED_DTYPES = frozenset({"<f4", "<f8", "<i2", "<i4", "<i8", "|u1", "|b1"})


class WireError(ValueError):
    """A message that does not follow docs/protocol.md; the text says which field is wrong."""


def encode_array(array):
    array = np.asarray(array)
    dtype = array.dtype.newbyteorder("<") if array.dtype.byteorder == ">" else array.dtype
    if dtype.str not in ALLOWED_DTYPES:
        raise WireError(f"cannot encode dtype {array.dtype}: allowed {sorted(ALLOWED_DTYPES)}")
    array = array.astype(dtype, copy=False)
    return {"dtype": dtype.str, "shape": list(array.shape), "data": array.tobytes(order="C")}


def decode_array(field, name="array"):
    """The numpy array of an encoded map; `name` is the field's name for the error message."""
    if not isinstance(field, dict) or set(field) != {"dtype", "shape", "data"}:
        raise WireError(f"{name}: expected a map with keys dtype, shape, data")
    dtype, shape, data = field["dtype"], field["shape"], field["data"]
    if not isinstance(dtype, str) or dtype not in ALLOWED_DTYPES:
        raise WireError(f"{name}: dtype {dtype!r} not in {sorted(ALLOWED_DTYPES)}")
    if not isinstance(shape, list) or not all(type(n) is int and n >= 0 for n in shape):
        raise WireError(f"{name}: shape must be a list of non-negative ints, got {shape!r}")
    if not isinstance(data, bytes):
        raise WireError(f"{name}: data must be bytes, got {type(data).__name__}")
    expected = math.prod(shape) * np.dtype(dtype).itemsize  # Python ints: no overflow
    if len(data) != expected:
        raise WireError(f"{name}: {len(data)} data bytes for shape {shape} of {dtype} ({expected} expected)")
    return np.frombuffer(data, dtype=dtype).reshape(shape)
