import numpy as np
import pytest

from skelcast.model.runtime.skeleton import (
    CANONICAL_JOINTS,
    CANONICAL_PARENTS,
    CMU,
    H36M,
    forward_kinematics,
    native_to_world,
    to_canonical,
)

J = {name: i for i, name in enumerate(CANONICAL_JOINTS)}


def indexed(num_joints):
    """Source points whose x coordinate is the joint index, so a mapping's choices can be read off."""
    points = np.zeros((num_joints, 3))
    points[:, 0] = np.arange(num_joints)
    return points


def test_canonical_skeleton_is_a_tree_in_protocol_order():
    assert len(CANONICAL_JOINTS) == len(CANONICAL_PARENTS) == 17
    assert CANONICAL_PARENTS[0] == -1
    assert all(0 <= p < j for j, p in enumerate(CANONICAL_PARENTS) if j)


def test_h36m_mapping_is_the_protocol_subset():
    got = to_canonical(indexed(32), "h36m")[:, 0]
    np.testing.assert_array_equal(got, [0, 1, 2, 3, 6, 7, 8, 12, 13, 14, 15, 17, 18, 19, 25, 26, 27])


def test_cmu_mapping():
    got = dict(zip(CANONICAL_JOINTS, to_canonical(indexed(38), "cmu")[:, 0]))
    assert got["pelvis"] == (2 + 8) / 2  # mid hips
    assert got["thorax"] == (21 + 30) / 2  # mid shoulders
    assert got["spine"] == (2 + 8 + 21 + 30) / 4  # mid pelvis-thorax
    assert (got["neck"], got["head"]) == (17, 18)
    assert (got["left_hip"], got["left_knee"], got["left_ankle"]) == (2, 3, 4)
    assert (got["right_hip"], got["right_knee"], got["right_ankle"]) == (8, 9, 10)
    assert (got["left_shoulder"], got["left_elbow"], got["left_wrist"]) == (21, 22, 23)
    assert (got["right_shoulder"], got["right_elbow"], got["right_wrist"]) == (30, 31, 32)


def test_coco_mapping():
    got = dict(zip(CANONICAL_JOINTS, to_canonical(indexed(17), "coco")[:, 0]))
    assert got["pelvis"] == (11 + 12) / 2
    assert got["thorax"] == (5 + 6) / 2
    assert got["spine"] == (11 + 12 + 5 + 6) / 4
    assert got["neck"] == 0  # nose
    assert got["head"] == (3 + 4) / 2  # mid ears
    assert (got["left_hip"], got["left_knee"], got["left_ankle"]) == (11, 13, 15)
    assert (got["right_hip"], got["right_knee"], got["right_ankle"]) == (12, 14, 16)
    assert (got["left_shoulder"], got["left_elbow"], got["left_wrist"]) == (5, 7, 9)
    assert (got["right_shoulder"], got["right_elbow"], got["right_wrist"]) == (6, 8, 10)


def test_coco_missing_keypoints():
    points = indexed(17)
    points[3] = np.nan  # left ear hidden: head falls back to mid eyes
    out = to_canonical(points, "coco")
    assert out[J["head"], 0] == (1 + 2) / 2
    points[1] = np.nan  # and an eye: no head at all
    assert np.isnan(to_canonical(points, "coco")[J["head"]]).all()
    points = indexed(17)
    points[12] = np.nan  # a hip missing: pelvis and spine missing too, never half-computed
    out = to_canonical(points, "coco")
    missing = {name for name in CANONICAL_JOINTS if np.isnan(out[J[name]]).any()}
    assert missing == {"pelvis", "spine", "right_hip"}


def test_to_canonical_keeps_leading_dimensions_and_checks_joints():
    assert to_canonical(np.zeros((4, 5, 38, 3)), "cmu").shape == (4, 5, 17, 3)
    with pytest.raises(ValueError, match=r"coco points must be \(\.\.\., 17, 3\)"):
        to_canonical(np.zeros((32, 3)), "coco")


def test_native_to_world_is_rep103():
    # Native: x left, y up, z forward -> world: x forward, y left, z up.
    np.testing.assert_array_equal(native_to_world(np.array([1.0, 2.0, 3.0])), [3.0, 1.0, 2.0])
    permutation = native_to_world(np.eye(3))
    assert np.linalg.det(permutation) == 1.0  # a rotation: right-handed stays right-handed


@pytest.mark.parametrize("skeleton", [H36M, CMU], ids=lambda s: s.name)
def test_rest_pose_in_world_frame(skeleton):
    world = to_canonical(native_to_world(forward_kinematics(np.zeros((1, skeleton.num_columns)), skeleton)),
                         skeleton.name)[0]
    assert world[J["left_hip"], 1] > world[J["right_hip"], 1]  # left is +y
    # (The H3.6M rest pose holds both arms straight up, shoulders on the midline: no left/right there.)
    assert world[J["left_shoulder"], 1] >= world[J["right_shoulder"], 1]
    assert world[J["head"], 2] > world[J["thorax"], 2] > world[J["spine"], 2] > world[J["left_knee"], 2]
    assert 1.4 < world[J["head"], 2] - world[J["left_ankle"], 2] < 1.9


def test_canonical_bones_of_h36m_and_cmu_are_alike():
    def bones(skeleton):
        rest = to_canonical(forward_kinematics(np.zeros((1, skeleton.num_columns)), skeleton), skeleton.name)[0]
        return {name: np.linalg.norm(rest[j] - rest[CANONICAL_PARENTS[j]])
                for name, j in J.items() if name in ("left_knee", "left_ankle", "left_elbow", "left_wrist")}
    h36m, cmu = bones(H36M), bones(CMU)
    for name in h36m:
        assert abs(h36m[name] - cmu[name]) / h36m[name] < 0.25, (name, h36m[name], cmu[name])


def test_cmu_bent_elbow():
    # Left elbow (CMU joint 22) exp-map 90 degrees about native z. Row vectors: (x, 0, 0) . Rz(90) =
    # x * (first row of Rz) = (0, -x, 0), so the forearm (3.35554 x 70 mm along +x) hangs straight down
    # and the wrist (23) sits 0.2348878 m below the elbow.
    row = np.zeros((1, CMU.num_columns))
    row[0, 3 + 3 * 22: 6 + 3 * 22] = [0.0, 0.0, np.pi / 2]
    pos = forward_kinematics(row, CMU)[0]
    np.testing.assert_allclose(pos[23] - pos[22], [0.0, -3.35554 * 0.07, 0.0], atol=1e-9)


def test_cmu_world_translation_is_in_offset_units():
    row = np.zeros((1, CMU.num_columns))
    row[0, 0:3] = [1.0, 2.0, 3.0]
    np.testing.assert_allclose(forward_kinematics(row, CMU, world=True)[0, 0], [0.07, 0.14, 0.21])


def test_forward_kinematics_rejects_wrong_columns():
    with pytest.raises(ValueError, match=r"h36m rows must be \(N, 99\)"):
        forward_kinematics(np.zeros((3, 117)))
