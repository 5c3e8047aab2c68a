"""Human3.6M forward kinematics checked against an independent, deliberately slow reference.

The reference is written from shared/reference/h36m-protocol.md ("Data files" and "Skeleton (32
joints)") alone: parents and offsets are typed in again from the note, Rot is Rodrigues' formula
written out, and the loops go frame by frame and joint by joint. Nothing of the project's skeleton or
rotation code is used for it.
"""

import numpy as np
import pytest

from skelcast.model.data.mocap import integrate_root, read_h36m_rows
from skelcast.model.runtime.skeleton import forward_kinematics

PARENTS = [-1, 0, 1, 2, 3, 4, 0, 6, 7, 8, 9, 0, 11, 12, 13, 14, 12, 16, 17, 18, 19, 20, 19, 22, 12,
           24, 25, 26, 27, 28, 27, 30]
OFFSETS_MM = np.array([
    [0, 0, 0], [-132.948591, 0, 0], [0, -442.894612, 0], [0, -454.206447, 0], [0, 0, 162.767078],
    [0, 0, 74.999437], [132.948826, 0, 0], [0, -442.894413, 0], [0, -454.206590, 0],
    [0, 0, 162.767426], [0, 0, 74.999948], [0, 0.1, 0], [0, 233.383263, 0], [0, 257.077681, 0],
    [0, 121.134938, 0], [0, 115.002227, 0], [0, 257.077681, 0], [0, 151.034226, 0],
    [0, 278.882773, 0], [0, 251.733451, 0], [0, 0, 0], [0, 0, 99.999627], [0, 100.000188, 0],
    [0, 0, 0], [0, 257.077681, 0], [0, 151.031437, 0], [0, 278.892924, 0], [0, 251.728680, 0],
    [0, 0, 0], [0, 0, 99.999888], [0, 137.499922, 0], [0, 0, 0],
])
ATOL = 1e-6  # metres


def rot(r):
    """Rodrigues, column-vector matrix: R = I + sin(theta) K + (1 - cos(theta)) K^2, k = r / theta.

    The note's k = r / (theta + eps) guards theta = 0 only; applied to every frame, an eps of 1e-8
    shortens each per-frame root turn, and over 500 integrated frames that alone drifts ~2e-6 m
    (measured), so the guard is used only where it is needed.
    """
    theta = np.sqrt(r[0] ** 2 + r[1] ** 2 + r[2] ** 2)
    kx, ky, kz = np.asarray(r, dtype=np.float64) / (theta if theta > 0 else 1.0)
    K = np.array([[0.0, -kz, ky], [kz, 0.0, -kx], [-ky, kx, 0.0]])
    return np.eye(3) + np.sin(theta) * K + (1.0 - np.cos(theta)) * (K @ K)


def reference_pose(row, root_rot, root_trans_mm):
    """One frame, row vectors: R_j = Rot(e_j) R_parent, p_j = offset_j R_parent + p_parent (metres).

    The root is given its rotation and translation directly (a joint whose parent is the origin).
    """
    R = [None] * 32
    p = [None] * 32
    for j in range(32):
        parent = PARENTS[j]
        if parent == -1:
            R[j] = root_rot
            p[j] = OFFSETS_MM[j] + root_trans_mm
        else:
            R[j] = rot(row[3 + 3 * j:6 + 3 * j]) @ R[parent]
            p[j] = OFFSETS_MM[j] @ R[parent] + p[parent]
    return np.array(p) / 1000.0


def reference_world(rows):
    """Integrate the root deltas (R_t = Rot(d_t) R_{t-1}, T_t = T_{t-1} + R_{t-1}^T u_t, from I, 0)."""
    R, T = np.eye(3), np.zeros(3)
    poses = []
    for row in rows:
        T = T + R.T @ row[0:3]
        R = rot(row[3:6]) @ R
        poses.append(reference_pose(row, R, T))
    return np.array(poses)


@pytest.fixture(scope="module")
def walking(h36m_root):
    rows = read_h36m_rows(h36m_root / "S1" / "walking_1.txt.gz")
    assert rows.ndim == 2 and rows.shape[1] == 99 and rows.shape[0] > 1000
    return rows


def test_root_relative_fk_matches_reference(walking):
    frames = np.r_[0:200, np.linspace(200, len(walking) - 1, 12).astype(int)]
    rows = walking[frames]
    expected = np.array([reference_pose(row, np.eye(3), np.zeros(3)) for row in rows])
    np.testing.assert_allclose(forward_kinematics(rows), expected, rtol=0, atol=ATOL)


def test_world_fk_matches_reference_integration(walking):
    rows = walking[:500]
    got = forward_kinematics(integrate_root(rows, heading_only=False), world=True)
    np.testing.assert_allclose(got, reference_world(rows), rtol=0, atol=ATOL)


def test_bone_lengths_are_the_offsets(walking):
    pos = forward_kinematics(walking[::7])
    for j in range(1, 32):
        lengths = np.linalg.norm(pos[:, j] - pos[:, PARENTS[j]], axis=1)
        np.testing.assert_allclose(lengths, np.linalg.norm(OFFSETS_MM[j]) / 1000.0, rtol=0, atol=ATOL)


def test_zero_pose_is_cumulative_offsets():
    pos = forward_kinematics(np.zeros((1, 99)))[0]
    # Right foot 3 = offsets 1 + 2 + 3 = (-132.948591, -442.894612 - 454.206447, 0) mm.
    np.testing.assert_allclose(pos[3], [-0.132948591, -0.897101059, 0.0], rtol=0, atol=ATOL)
    # Head end 15 = offsets 11 + 12 + 13 + 14 + 15: y = 0.1 + 233.383263 + 257.077681 + 121.134938
    # + 115.002227 = 726.698109 mm.
    np.testing.assert_allclose(pos[15], [0.0, 0.726698109, 0.0], rtol=0, atol=ATOL)
    for j in range(1, 32):
        np.testing.assert_allclose(pos[j], pos[PARENTS[j]] + OFFSETS_MM[j] / 1000.0, rtol=0, atol=ATOL)


def test_bent_left_elbow():
    # Only LeftForeArm (18) turns: e_18 = (0, 0, pi/2), columns 3 + 3*18 = 57..59.
    # Rot = Rz(90) = [[0, -1, 0], [1, 0, 0], [0, 0, 1]] (column convention). Every R above 18 is I,
    # so the elbow stays at y = 0.1 + 233.383263 + 257.077681 + 151.034226 + 278.882773 = 920.477943.
    # Hand 19 = (0, 251.733451, 0) . Rot + elbow = 251.733451 * (row 1 of Rot) = (251.733451, 0, 0)
    # + elbow: the forearm now points along +x. R_19 = Rot(0) R_18 = Rot, so wrist end 22 =
    # (0, 100.000188, 0) . Rot + hand = hand + (100.000188, 0, 0).
    row = np.zeros((1, 99))
    row[0, 57:60] = [0.0, 0.0, np.pi / 2]
    pos = forward_kinematics(row)[0]
    np.testing.assert_allclose(pos[18], [0.0, 0.920477943, 0.0], rtol=0, atol=ATOL)
    np.testing.assert_allclose(pos[19], [0.251733451, 0.920477943, 0.0], rtol=0, atol=ATOL)
    np.testing.assert_allclose(pos[22], [0.351733639, 0.920477943, 0.0], rtol=0, atol=ATOL)


def test_turned_and_moved_root_in_world_frame():
    # Root rotation (0, pi/2, 0): Rot = Ry(90) = [[0, 0, 1], [0, 1, 0], [-1, 0, 0]] (column
    # convention); root translation (1000, 0, 0) mm. Row vectors: (x, y, 0) . Rot = x * (0, 0, 1)
    # + y * (0, 1, 0) = (0, y, x).
    # Right hip 1: (-132.948591, 0, 0) . Rot + T = (1000, 0, -132.948591) mm.
    # Right foot 3: (-132.948591, -897.101059, 0) . Rot + T = (1000, -897.101059, -132.948591) mm.
    row = np.zeros((1, 99))
    row[0, 0:6] = [1000.0, 0.0, 0.0, 0.0, np.pi / 2, 0.0]
    world = forward_kinematics(row, world=True)[0]
    np.testing.assert_allclose(world[0], [1.0, 0.0, 0.0], rtol=0, atol=ATOL)
    np.testing.assert_allclose(world[1], [1.0, 0.0, -0.132948591], rtol=0, atol=ATOL)
    np.testing.assert_allclose(world[3], [1.0, -0.897101059, -0.132948591], rtol=0, atol=ATOL)
    # world=False ignores both root channels: the hip is back at its offset.
    np.testing.assert_allclose(forward_kinematics(row)[0][1], [-0.132948591, 0.0, 0.0], rtol=0, atol=ATOL)
