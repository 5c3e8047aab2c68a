"""Rotation conversions (numpy), vectorised over any leading shape.

scipy's `Rotation` does the work; this module fixes the conventions the project relies on:
- exp-map (axis-angle) vectors r, angle |r| in radians, as in the Human3.6M and CMU files;
- rotation matrices are the active (column-vector) matrices of Rodrigues' formula; the skeleton
  code applies them to row vectors, p_child = offset @ R_parent, as the datasets' own code does;
- quaternions are (x, y, z, w), scalar last, as in scipy and ROS;
- Euler angles follow the Human3.6M evaluation protocol (see `matrix_to_euler_h36m`).
"""

import numpy as np
from scipy.spatial.transform import Rotation


def _flat(a, tail):
    a = np.asarray(a, dtype=np.float64)
    return a.reshape((-1,) + tail), a.shape[: a.ndim - len(tail)]


def expmap_to_matrix(r):
    """(..., 3) exp-map -> (..., 3, 3) rotation matrix."""
    flat, lead = _flat(r, (3,))
    return Rotation.from_rotvec(flat).as_matrix().reshape(lead + (3, 3))


def matrix_to_expmap(m):
    """(..., 3, 3) rotation matrix -> (..., 3) exp-map with angle in [0, pi]."""
    flat, lead = _flat(m, (3, 3))
    return Rotation.from_matrix(flat).as_rotvec().reshape(lead + (3,))


def expmap_to_quat(r):
    """(..., 3) exp-map -> (..., 4) unit quaternion (x, y, z, w) with w >= 0."""
    flat, lead = _flat(r, (3,))
    return Rotation.from_rotvec(flat).as_quat(canonical=True).reshape(lead + (4,))


def quat_to_expmap(q):
    """(..., 4) quaternion (x, y, z, w), any norm > 0 -> (..., 3) exp-map."""
    flat, lead = _flat(q, (4,))
    return Rotation.from_quat(flat).as_rotvec().reshape(lead + (3,))


def matrix_to_quat(m):
    """(..., 3, 3) rotation matrix -> (..., 4) quaternion (x, y, z, w) with w >= 0."""
    flat, lead = _flat(m, (3, 3))
    return Rotation.from_matrix(flat).as_quat(canonical=True).reshape(lead + (4,))


def quat_to_matrix(q):
    """(..., 4) quaternion (x, y, z, w) -> (..., 3, 3) rotation matrix."""
    flat, lead = _flat(q, (4,))
    return Rotation.from_quat(flat).as_matrix().reshape(lead + (3, 3))


def matrix_to_euler_h36m(m):
    """(..., 3, 3) rotation matrix -> (..., 3) Euler angles (E1, E2, E3) of the H3.6M protocol.

    Written out rather than taken from scipy because the protocol's reference figures depend on its
    exact handling of gimbal lock (R[0,2] = +-1 gives E3 = 0); away from it this equals
    -Rotation.as_euler("XYZ").
    """
    m = np.asarray(m, dtype=np.float64)
    r02 = m[..., 0, 2]
    locked = np.abs(r02) == 1.0
    e2 = -np.arcsin(np.clip(r02, -1.0, 1.0))
    cos_e2 = np.where(locked, 1.0, np.cos(e2))
    e1 = np.arctan2(m[..., 1, 2] / cos_e2, m[..., 2, 2] / cos_e2)
    e3 = np.arctan2(m[..., 0, 1] / cos_e2, m[..., 0, 0] / cos_e2)
    delta = np.arctan2(m[..., 0, 1], m[..., 0, 2])
    e1 = np.where(locked, delta, e1)
    e2 = np.where(locked, np.where(r02 > 0, -np.pi / 2, np.pi / 2), e2)
    e3 = np.where(locked, 0.0, e3)
    return np.stack([e1, e2, e3], axis=-1)


def expmap_to_euler_h36m(r):
    """(..., 3) exp-map -> (..., 3) Euler angles of the H3.6M protocol."""
    return matrix_to_euler_h36m(expmap_to_matrix(r))


def twist_angle(r, axis):
    """Signed angle (radians, in [-pi, pi]) of the rotation `r` (exp-map, (..., 3)) about the unit `axis`.

    This is the twist of the swing-twist decomposition: the heading a rotation contributes about the
    up axis, whatever tilt comes with it.
    """
    q = expmap_to_quat(r)
    along = q[..., :3] @ np.asarray(axis, dtype=np.float64)
    # w >= 0 (canonical quaternion), so the angle lands in [-pi, pi].
    return 2.0 * np.arctan2(along, q[..., 3])
