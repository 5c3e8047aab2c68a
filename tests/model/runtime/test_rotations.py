import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from skelcast.model.runtime.rotations import (
    expmap_to_euler_h36m,
    expmap_to_matrix,
    expmap_to_quat,
    matrix_to_euler_h36m,
    matrix_to_expmap,
    matrix_to_quat,
    quat_to_expmap,
    quat_to_matrix,
    twist_angle,
)

finite = st.floats(-10.0, 10.0, allow_nan=False, width=64)
rotvecs = arrays(np.float64, (5, 3), elements=finite)


def canonical_rotvec(r):
    """The exp-map of the same rotation with angle in [0, pi]."""
    return Rotation.from_rotvec(r).as_rotvec()


def near_pi_rotvecs():
    unit = arrays(np.float64, 3, elements=st.floats(-1, 1)).filter(lambda v: np.linalg.norm(v) > 0.1)
    angle = st.floats(np.pi - 1e-6, np.pi)
    return st.tuples(unit, angle).map(lambda t: t[0] / np.linalg.norm(t[0]) * t[1])


@given(rotvecs)
def test_expmap_matrix_round_trip(r):
    m = expmap_to_matrix(r)
    np.testing.assert_allclose(m @ np.swapaxes(m, -1, -2), np.broadcast_to(np.eye(3), m.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(m), 1.0, atol=1e-12)
    np.testing.assert_allclose(expmap_to_matrix(matrix_to_expmap(m)), m, atol=1e-10)
    angle = np.linalg.norm(matrix_to_expmap(m), axis=-1)
    assert np.all(angle <= np.pi + 1e-12)


@given(rotvecs)
def test_expmap_quat_matrix_agree(r):
    q = expmap_to_quat(r)
    assert np.all(q[..., 3] >= 0)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(quat_to_matrix(q), expmap_to_matrix(r), atol=1e-10)
    np.testing.assert_allclose(matrix_to_quat(expmap_to_matrix(r)), q, atol=1e-9)
    np.testing.assert_allclose(expmap_to_matrix(quat_to_expmap(q)), expmap_to_matrix(r), atol=1e-10)


@given(near_pi_rotvecs())
@settings(max_examples=200)
def test_round_trip_near_pi(r):
    m = expmap_to_matrix(r)
    back = matrix_to_expmap(m)
    np.testing.assert_allclose(np.linalg.norm(back), np.linalg.norm(r), atol=1e-6)
    np.testing.assert_allclose(expmap_to_matrix(back), m, atol=1e-9)
    # Near pi, r and -r are the same rotation: the axis may flip, nothing else.
    assert min(np.abs(back - r).max(), np.abs(back + r).max()) < 1e-5


def test_zero_rotation():
    np.testing.assert_array_equal(expmap_to_matrix(np.zeros(3)), np.eye(3))
    np.testing.assert_array_equal(matrix_to_expmap(np.eye(3)), np.zeros(3))
    np.testing.assert_array_equal(expmap_to_quat(np.zeros(3)), [0, 0, 0, 1])
    np.testing.assert_array_equal(expmap_to_euler_h36m(np.zeros(3)), np.zeros(3))


def test_matrix_is_rodrigues_column_convention():
    # 90 degrees about z turns x into y for column vectors.
    m = expmap_to_matrix([0.0, 0.0, np.pi / 2])
    np.testing.assert_allclose(m @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-15)


def test_shapes_follow_leading_dimensions():
    r = np.zeros((4, 7, 3))
    assert expmap_to_matrix(r).shape == (4, 7, 3, 3)
    assert expmap_to_quat(r).shape == (4, 7, 4)
    assert matrix_to_euler_h36m(expmap_to_matrix(r)).shape == (4, 7, 3)


@given(arrays(np.float64, (20, 3), elements=st.floats(-3.0, 3.0)))
def test_euler_is_minus_scipy_xyz_away_from_gimbal_lock(r):
    m = expmap_to_matrix(r)
    keep = np.abs(m[:, 0, 2]) < 0.999
    expected = -Rotation.from_matrix(m[keep]).as_euler("XYZ")
    # Angles of +-pi are the same angle: compare on the circle.
    difference = np.angle(np.exp(1j * (matrix_to_euler_h36m(m[keep]) - expected)))
    np.testing.assert_allclose(difference, 0.0, atol=1e-9)


def test_euler_gimbal_lock_follows_the_protocol():
    # R[0,2] = +1 exactly: E3 = 0, E2 = -pi/2, E1 = atan2(R[0,1], R[0,2]).
    m = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    np.testing.assert_allclose(matrix_to_euler_h36m(m), [0.0, -np.pi / 2, 0.0])
    m = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    np.testing.assert_allclose(matrix_to_euler_h36m(m), [np.pi, np.pi / 2, 0.0])


def test_twist_angle_extracts_heading_under_tilt():
    heading, tilt = 0.7, 0.2
    # Body turned about y by `heading`, then tilted about its own x: the twist about y stays `heading`
    # to first order and exactly `heading` with no tilt.
    pure = Rotation.from_rotvec([0.0, heading, 0.0])
    tilted = pure * Rotation.from_rotvec([tilt, 0.0, 0.0])
    np.testing.assert_allclose(twist_angle(pure.as_rotvec(), (0, 1, 0)), heading, atol=1e-12)
    assert abs(twist_angle(tilted.as_rotvec(), (0, 1, 0)) - heading) < 0.01
    np.testing.assert_allclose(twist_angle([0.0, -3.0, 0.0], (0, 1, 0)), -3.0, atol=1e-12)
    np.testing.assert_allclose(twist_angle([0.5, 0.0, 0.0], (0, 1, 0)), 0.0, atol=1e-12)
