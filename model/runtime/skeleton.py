"""Skeletons, forward kinematics and the node's canonical 17-joint skeleton (numpy only).

Two dataset skeletons share one file layout: a row is the root translation (3 columns) followed by one
exp-map per joint (joint j in columns 3+3j .. 5+3j), and one forward kinematics, row-vector convention:
    R_j = Rot(r_j) @ R_parent,    p_j = offset_j @ R_parent + p_parent.
Both are drawn in their native frame: x left, y up, z forward (the toes point along +z, the left hip
sits at +x). The node's world frame is REP-103: x forward, y left, z up; `native_to_world` swaps axes.
"""

from dataclasses import dataclass

import numpy as np

from skelcast.model.runtime.rotations import expmap_to_matrix


@dataclass(frozen=True)
class Skeleton:
    name: str
    parents: tuple[int, ...]
    offsets_m: np.ndarray  # (J, 3) bone offsets in metres, native frame
    translation_to_m: float  # file root-translation units -> metres
    joint_names: tuple[str, ...]

    @property
    def num_joints(self):
        return len(self.parents)

    @property
    def num_columns(self):
        return 3 + 3 * self.num_joints


_H36M_OFFSETS_MM = [
    (0, 0, 0), (-132.948591, 0, 0), (0, -442.894612, 0), (0, -454.206447, 0), (0, 0, 162.767078),
    (0, 0, 74.999437), (132.948826, 0, 0), (0, -442.894413, 0), (0, -454.206590, 0), (0, 0, 162.767426),
    (0, 0, 74.999948), (0, 0.1, 0), (0, 233.383263, 0), (0, 257.077681, 0), (0, 121.134938, 0),
    (0, 115.002227, 0), (0, 257.077681, 0), (0, 151.034226, 0), (0, 278.882773, 0), (0, 251.733451, 0),
    (0, 0, 0), (0, 0, 99.999627), (0, 100.000188, 0), (0, 0, 0), (0, 257.077681, 0), (0, 151.031437, 0),
    (0, 278.892924, 0), (0, 251.728680, 0), (0, 0, 0), (0, 0, 99.999888), (0, 137.499922, 0), (0, 0, 0),
]

H36M = Skeleton(
    name="h36m",
    parents=(-1, 0, 1, 2, 3, 4, 0, 6, 7, 8, 9, 0, 11, 12, 13, 14, 12, 16, 17, 18, 19, 20, 19, 22, 12,
             24, 25, 26, 27, 28, 27, 30),
    offsets_m=np.array(_H36M_OFFSETS_MM) / 1000.0,
    translation_to_m=1e-3,
    # H3.6M's own names; its end sites, all called "Site" there, are named after their joint.
    joint_names=(
        "Hips", "RightUpLeg", "RightLeg", "RightFoot", "RightToeBase", "RightToeSite",
        "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase", "LeftToeSite",
        "Spine", "Spine1", "Neck", "Head", "HeadSite",
        "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand", "LeftHandThumb", "LeftHandThumbSite",
        "LeftWristEnd", "LeftWristEndSite",
        "RightShoulder", "RightArm", "RightForeArm", "RightHand", "RightHandThumb", "RightHandThumbSite",
        "RightWristEnd", "RightWristEndSite",
    ),
)

# CMU (Li et al. 2018 conversion): offsets are 70 x these numbers in mm; the root translation in the
# files is in the same units before the x70.
_CMU_OFFSET_UNITS = [
    (0, 0, 0), (0, 0, 0), (1.65674, -1.80282, 0.62477), (2.5972, -7.13576, 0), (2.49236, -6.8477, 0),
    (0.19704, -0.54136, 2.14581), (0, 0, 1.11249), (0, 0, 0), (-1.6107, -1.80282, 0.62476),
    (-2.59502, -7.12977, 0), (-2.4678, -6.78024, 0), (-0.23024, -0.63258, 2.13368), (0, 0, 1.11569),
    (0, 0, 0), (0.01961, 2.0545, -0.14112), (0.01021, 2.06436, -0.05921), (0, 0, 0),
    (0.00713, 1.56711, 0.14968), (0.03429, 1.56041, -0.10006), (0.01305, 1.6256, -0.05265), (0, 0, 0),
    (3.54205, 0.90436, -0.17364), (4.86513, 0, 0), (3.35554, 0, 0), (0, 0, 0), (0.66117, 0, 0),
    (0.53306, 0, 0), (0, 0, 0), (0.5412, 0, 0.5412), (0, 0, 0), (-3.49802, 0.75994, -0.32616),
    (-5.02649, 0, 0), (-3.36431, 0, 0), (0, 0, 0), (-0.73041, 0, 0), (-0.58887, 0, 0), (0, 0, 0),
    (-0.59786, 0, 0.59786),
]

CMU = Skeleton(
    name="cmu",
    parents=(-1, 0, 1, 2, 3, 4, 5, 0, 7, 8, 9, 10, 11, 0, 13, 14, 15, 16, 17, 18, 15, 20, 21, 22, 23,
             24, 25, 23, 27, 15, 29, 30, 31, 32, 33, 34, 32, 36),
    offsets_m=np.array(_CMU_OFFSET_UNITS) * 70.0 / 1000.0,
    translation_to_m=70.0 / 1000.0,
    joint_names=(
        "root", "lhipjoint", "lhip", "lknee", "lankle", "ltoes", "ltoes_end",
        "rhipjoint", "rhip", "rknee", "rankle", "rtoes", "rtoes_end",
        "lowerback", "upperback", "thorax", "lowerneck", "upperneck", "head", "head_end",
        "lclavicle", "lshoulder", "lelbow", "lwrist", "lhand", "lfingers", "lfingers_end",
        "lthumb", "lthumb_end",
        "rclavicle", "rshoulder", "relbow", "rwrist", "rhand", "rfingers", "rfingers_end",
        "rthumb", "rthumb_end",
    ),
)

SKELETONS = {s.name: s for s in (H36M, CMU)}


def forward_kinematics(expmap, skeleton="h36m", world=False):
    """Joint positions (N, J, 3) in metres, native frame (y up), from (N, 3 + 3J) rows.

    world=False drops the root translation and rotation (root at the origin, the literature's
    convention). world=True reads columns 0:3 as the root's absolute translation (file units) and
    columns 3:6 as its absolute rotation. Human3.6M files hold per-frame deltas there instead: turn them
    into absolute channels with `model.data.integrate_root` first.
    """
    sk = SKELETONS[skeleton] if isinstance(skeleton, str) else skeleton
    rows = np.asarray(expmap, dtype=np.float64)
    if rows.ndim != 2 or rows.shape[1] != sk.num_columns:
        raise ValueError(f"{sk.name} rows must be (N, {sk.num_columns}), got {rows.shape}")
    n = rows.shape[0]
    local = expmap_to_matrix(rows[:, 3:].reshape(n, sk.num_joints, 3))
    rot = np.empty_like(local)
    pos = np.empty((n, sk.num_joints, 3))
    for j, parent in enumerate(sk.parents):
        if parent < 0:
            if world:
                rot[:, j] = local[:, j]
                pos[:, j] = sk.offsets_m[j] + rows[:, 0:3] * sk.translation_to_m
            else:
                rot[:, j] = np.eye(3)
                pos[:, j] = sk.offsets_m[j]
            continue
        rot[:, j] = local[:, j] @ rot[:, parent]
        pos[:, j] = sk.offsets_m[j] @ rot[:, parent] + pos[:, parent]
    return pos


def native_to_world(points):
    """Native skeleton axes (x left, y up, z forward) -> REP-103 (x forward, y left, z up).

    A cyclic permutation of the axes, so handedness is kept.
    """
    return np.asarray(points)[..., [2, 0, 1]]


# The node's canonical skeleton: the 17-joint subset of the H3.6M protocol, in its order.
CANONICAL_JOINTS = (
    "pelvis", "right_hip", "right_knee", "right_ankle", "left_hip", "left_knee", "left_ankle",
    "spine", "thorax", "neck", "head", "left_shoulder", "left_elbow", "left_wrist",
    "right_shoulder", "right_elbow", "right_wrist",
)
CANONICAL_PARENTS = (-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 9, 8, 11, 12, 8, 14, 15)
CANONICAL_EDGES = tuple((p, j) for j, p in enumerate(CANONICAL_PARENTS) if p >= 0)
# Each canonical joint's mirror image: left and right swapped, the midline joints kept.
MIRRORED_JOINTS = tuple(CANONICAL_JOINTS.index(n.replace("left_", "@").replace("right_", "left_").replace("@", "right_"))
                        for n in CANONICAL_JOINTS)

# Each canonical joint is the mean of the listed source joints; a NaN source makes it NaN (missing),
# except where a fallback list is given.
#
# Human3.6M-32: the protocol's subset 0,1,2,3,6,7,8,12,13,14,15,17,18,19,25,26,27 as it is. The H3.6M
# hips joint is already the midpoint of the two hip joints (their offsets are symmetric), and its
# thorax (Neck, 13) is where the shoulder girdle attaches, so no averaging is needed.
H36M_TO_CANONICAL = tuple((j,) for j in (0, 1, 2, 3, 6, 7, 8, 12, 13, 14, 15, 17, 18, 19, 25, 26, 27))

# CMU-38: pelvis = mid hips (the CMU root sits 13 cm above and 4 cm behind them); thorax = mid
# shoulders (the humerus heads 21 and 30); spine = mid pelvis-thorax; neck = upperneck (17) and head =
# head (18), which sit 11 and 22 cm above the CMU thorax joint as the H3.6M neck and head sit 12 and
# 24 cm above theirs (docs/data.md).
_CMU_PELVIS = (2, 8)
_CMU_THORAX = (21, 30)
CMU_TO_CANONICAL = (
    _CMU_PELVIS, (8,), (9,), (10,), (2,), (3,), (4,), _CMU_PELVIS + _CMU_THORAX, _CMU_THORAX,
    (17,), (18,), (21,), (22,), (23,), (30,), (31,), (32,),
)

# COCO-17 keypoints (0 nose, 1/2 left/right eye, 3/4 left/right ear, 5/6 shoulders, 7/8 elbows,
# 9/10 wrists, 11/12 hips, 13/14 knees, 15/16 ankles; left before right): pelvis = mid hips, thorax =
# mid shoulders, spine = mid pelvis-thorax (the mean of the four), neck = nose (the H3.6M "neck/nose"
# joint), head = mid ears, or mid eyes when an ear is missing (ears are often hidden in side views).
_COCO_PELVIS = (11, 12)
_COCO_THORAX = (5, 6)
COCO_TO_CANONICAL = (
    _COCO_PELVIS, (12,), (14,), (16,), (11,), (13,), (15,), _COCO_PELVIS + _COCO_THORAX, _COCO_THORAX,
    (0,), (3, 4), (5,), (7,), (9,), (6,), (8,), (10,),
)
_COCO_FALLBACKS = {CANONICAL_JOINTS.index("head"): (1, 2)}

_MAPPINGS = {
    "h36m": (H36M_TO_CANONICAL, {}, 32),
    "cmu": (CMU_TO_CANONICAL, {}, 38),
    "coco": (COCO_TO_CANONICAL, _COCO_FALLBACKS, 17),
}


def to_canonical(points, source):
    """(..., S, 3) source joints -> (..., 17, 3) canonical joints; `source` is h36m, cmu or coco.

    Only selects and averages joints: the frame of the input is kept.
    """
    mapping, fallbacks, num_source = _MAPPINGS[source]
    points = np.asarray(points)
    if points.shape[-2:] != (num_source, 3):
        raise ValueError(f"{source} points must be (..., {num_source}, 3), got {points.shape}")
    out = np.stack([points[..., idx, :].mean(axis=-2) for idx in mapping], axis=-2)
    for k, idx in fallbacks.items():
        fallback = points[..., idx, :].mean(axis=-2)
        missing = np.isnan(out[..., k, :]).any(axis=-1, keepdims=True)
        out[..., k, :] = np.where(missing, fallback, out[..., k, :])
    return out


def expmap_positions(rows):
    """Human3.6M exp-map rows -> canonical positions, root-relative (as the protocol scores them)."""
    return to_canonical(native_to_world(forward_kinematics(rows, "h36m")), "h36m")
