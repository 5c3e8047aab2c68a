"""model/runtime/wire.py: numpy arrays as plain msgpack maps {"dtype", "shape", "data"}."""

import msgpack
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import array_shapes, arrays

from skelcast.model.runtime.wire import WireError, decode_array, encode_array

LITTLE_ENDIAN = ["<f4", "<f8", "<i2", "<i4", "<i8", "|u1", "|b1"]
BIG_ENDIAN = [">f4", ">f8", ">i2", ">i4", ">i8"]
# Empty shapes included; 0-d arrays are tested apart (test_zero_dimensional_round_trip).
SHAPES = array_shapes(min_dims=1, max_dims=3, min_side=0, max_side=4)


def through_msgpack(field):
    """The map as a reader on the other end of a msgpack link gets it."""
    return msgpack.unpackb(msgpack.packb(field), raw=False)


@given(arrays(st.sampled_from(LITTLE_ENDIAN), SHAPES))
def test_round_trip_is_bit_exact(array):
    encoded = encode_array(array)
    assert encoded["dtype"] == array.dtype.str
    assert encoded["shape"] == list(array.shape)
    decoded = decode_array(through_msgpack(encoded))
    assert decoded.dtype == array.dtype
    assert decoded.shape == array.shape
    assert decoded.tobytes() == array.tobytes()  # NaN payloads and -0.0 included


@given(arrays(st.sampled_from(BIG_ENDIAN), SHAPES))
def test_big_endian_input_is_sent_little_endian(array):
    little = array.astype(array.dtype.newbyteorder("<"))
    encoded = encode_array(array)
    assert encoded["dtype"] == little.dtype.str
    assert encoded["shape"] == list(array.shape)
    assert encoded["data"] == little.tobytes()
    decoded = decode_array(through_msgpack(encoded))
    assert decoded.dtype == little.dtype
    np.testing.assert_array_equal(decoded, array)


@pytest.mark.parametrize("array", [
    np.zeros((0,), dtype=np.int64),
    np.zeros((17, 0, 3), dtype=np.float32),
    np.array([True, False]),
    np.arange(5, dtype=int),
], ids=["empty", "empty-middle-axis", "bool", "python-int"])
def test_round_trip_of_edge_shapes(array):
    decoded = decode_array(through_msgpack(encode_array(array)))
    assert decoded.shape == array.shape
    assert decoded.dtype == array.dtype
    np.testing.assert_array_equal(decoded, array)


def test_zero_dimensional_map_decodes_to_a_scalar_array():
    decoded = decode_array({"dtype": "<f8", "shape": [], "data": np.float64(2.5).tobytes()})
    assert decoded.shape == ()
    assert decoded == 2.5


@pytest.mark.parametrize("array", [np.array(2.5), np.array(7, dtype=">i4"), np.bool_(True)],
                         ids=["float", "big-endian-int", "numpy-scalar"])
def test_zero_dimensional_round_trip(array):
    encoded = encode_array(array)
    assert encoded["shape"] == []
    decoded = decode_array(encoded)
    assert decoded.shape == ()
    assert decoded == array


@pytest.mark.parametrize("view", ["transposed", "strided"])
def test_non_contiguous_input_is_encoded_in_c_order(view):
    base = np.arange(12, dtype=np.float32).reshape(3, 4)
    array = base.T if view == "transposed" else base[:, ::2]
    decoded = decode_array(encode_array(array))
    np.testing.assert_array_equal(decoded, array)


@pytest.mark.parametrize("array", [
    np.array([1 + 2j]),
    np.array([None, 1], dtype=object),
    np.array(["joint"]),
    np.zeros(3, dtype=np.float16),
    np.zeros(3, dtype=np.uint32),
    np.zeros(3, dtype=np.int8),
], ids=["complex", "object", "unicode", "float16", "uint32", "int8"])
def test_disallowed_dtype_is_refused(array):
    with pytest.raises(WireError, match="cannot encode dtype"):
        encode_array(array)


def valid_map():
    return encode_array(np.arange(6, dtype="<f4").reshape(2, 3))


def changed(**fields):
    return {**valid_map(), **fields}


@pytest.mark.parametrize("field, fragment", [
    ([1, 2, 3], "keys dtype, shape, data"),
    ({"dtype": "<f4", "shape": [2, 3]}, "keys dtype, shape, data"),
    ({**valid_map(), "order": "C"}, "keys dtype, shape, data"),
    (changed(dtype="float32"), "dtype 'float32'"),
    (changed(dtype=">f4"), "dtype '>f4'"),
    (changed(dtype="<c8"), "dtype '<c8'"),
    (changed(dtype=4), "dtype 4"),
    (changed(shape="2,3"), "shape must be a list"),
    (changed(shape=6), "shape must be a list"),
    (changed(shape=[2, -3]), "shape must be a list of non-negative ints"),
    (changed(shape=[2.0, 3]), "shape must be a list of non-negative ints"),
    (changed(data="abc"), "data must be bytes, got str"),
    (changed(data=list(range(24))), "data must be bytes, got list"),
    (changed(data=bytes(23)), "23 data bytes for shape [2, 3] of <f4 (24 expected)"),
    (changed(data=bytes(25)), "25 data bytes"),
    (changed(shape=[], data=b""), "0 data bytes for shape []"),
    (changed(shape=[0, 3], data=bytes(4)), "4 data bytes for shape [0, 3]"),
])
def test_malformed_map_names_the_field(field, fragment):
    with pytest.raises(WireError) as caught:
        decode_array(field, "positions")
    message = str(caught.value)
    assert message.startswith("positions: ")
    assert fragment in message


@pytest.mark.parametrize("field", [
    pytest.param(changed(dtype=["<f4"]), id="dtype-is-a-list"),
    pytest.param(changed(dtype={"kind": "f"}), id="dtype-is-a-map"),
    pytest.param(changed(shape=[True, 6], data=bytes(24)), id="shape-of-bools"),
    pytest.param(changed(shape=[2**32, 2**32], data=b""), id="shape-product-overflows-int64"),
])
def test_malformed_map_crashing_the_checks_is_a_wire_error(field):
    with pytest.raises(WireError):
        decode_array(field, "positions")
