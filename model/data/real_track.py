"""A real recording's people in the canonical world frame (numpy only): `RealTrack`, the joint mapping of each
sensor family to the 17 canonical joints, the camera's axes, and levelling.

The world frame of a recording (REP-103: x forward, y left, z up) is the camera's own, levelled: the
camera pitch and roll that a recording does not state are estimated from the body (`level_rotation`:
the median direction from the mid ankles to the mid shoulders is taken as up), x points along the
camera's view, the origin is on the floor under the sensor (the floor put `ANKLE_HEIGHT_M` under the
median of each frame's lowest ankle). The joint mapping per sensor family, the frame rates and what
was checked on the data are in docs/data.md.
"""

from dataclasses import dataclass, field

import numpy as np

from skelcast.model.runtime.skeleton import CANONICAL_JOINTS

ANKLE_HEIGHT_M = 0.08  # the ankle joint above the floor (Human3.6M's median, standing)
MAX_LEVEL_DEG = 20.0  # a larger estimated tilt is taken as a posture, not a camera: no correction

# Source joint names per skeleton family, in file order.
KINECT_V1 = ("HipCenter", "Spine", "ShoulderCenter", "Head", "ShoulderLeft", "ElbowLeft", "WristLeft", "HandLeft",
             "ShoulderRight", "ElbowRight", "WristRight", "HandRight", "HipLeft", "KneeLeft", "AnkleLeft", "FootLeft",
             "HipRight", "KneeRight", "AnkleRight", "FootRight")
KINECT_V2 = ("SpineBase", "SpineMid", "Neck", "Head", "ShoulderLeft", "ElbowLeft", "WristLeft", "HandLeft",
             "ShoulderRight", "ElbowRight", "WristRight", "HandRight", "HipLeft", "KneeLeft", "AnkleLeft", "FootLeft",
             "HipRight", "KneeRight", "AnkleRight", "FootRight", "SpineShoulder", "HandTipLeft", "ThumbLeft",
             "HandTipRight", "ThumbRight")
MSR_ACTION3D = ("ShoulderLeft", "ShoulderRight", "ShoulderCenter", "Spine", "HipLeft", "HipRight", "HipCenter",
                "ElbowLeft", "ElbowRight", "WristLeft", "WristRight", "HandLeft", "HandRight", "KneeLeft", "KneeRight",
                "AnkleLeft", "AnkleRight", "FootLeft", "FootRight", "Head")
OPENNI_15 = ("Head", "Neck", "Torso", "ShoulderLeft", "ElbowLeft", "HandLeft", "ShoulderRight", "ElbowRight",
             "HandRight", "HipLeft", "KneeLeft", "FootLeft", "HipRight", "KneeRight", "FootRight")

# Canonical joint -> the source joints it is the mean of. Shared by every family: pelvis is the mid hips
# (Human3.6M's pelvis is exactly that; Kinect's HipCenter sits above it), thorax the mid shoulders, spine
# midway between them, neck the joint at the base of the head, head the head joint. OpenNI has no wrist,
# ankle or neck-above-shoulders joint: its hand, foot and "Neck" (the mid shoulders) stand in.
_PELVIS, _THORAX = ("HipLeft", "HipRight"), ("ShoulderLeft", "ShoulderRight")
_COMMON = {
    "pelvis": _PELVIS, "right_hip": ("HipRight",), "right_knee": ("KneeRight",), "left_hip": ("HipLeft",),
    "left_knee": ("KneeLeft",), "spine": _PELVIS + _THORAX, "thorax": _THORAX, "head": ("Head",),
    "left_shoulder": ("ShoulderLeft",), "left_elbow": ("ElbowLeft",), "right_shoulder": ("ShoulderRight",),
    "right_elbow": ("ElbowRight",),
}
_KINECT = {**_COMMON, "right_ankle": ("AnkleRight",), "left_ankle": ("AnkleLeft",), "left_wrist": ("WristLeft",),
           "right_wrist": ("WristRight",)}
CANONICAL_FROM = {
    "kinect_v1": (KINECT_V1, {**_KINECT, "neck": ("ShoulderCenter",)}),
    "kinect_v2": (KINECT_V2, {**_KINECT, "neck": ("Neck",)}),
    "msr_action3d": (MSR_ACTION3D, {**_KINECT, "neck": ("ShoulderCenter",)}),
    "openni_15": (OPENNI_15, {**_COMMON, "right_ankle": ("FootRight",), "left_ankle": ("FootLeft",),
                              "left_wrist": ("HandLeft",), "right_wrist": ("HandRight",),
                              "neck": ("Neck", "Head")}),
}


@dataclass
class RealTrack:
    """One person in one recording: canonical world positions and their capture times."""

    source: str  # the folder: precog, msr_action3d, utkinect, sbu, kinectc3d, kinectron
    name: str  # the file (and person) within the folder
    subject: str  # who was recorded, for splits that keep a person out of training
    times_s: np.ndarray  # (T,) float64 seconds, increasing
    positions: np.ndarray  # (T, 17, 3) float32 metres, world frame, NaN = not tracked
    level_deg: tuple = (0.0, 0.0)  # the estimated camera pitch and roll removed (degrees)
    notes: list = field(default_factory=list)  # what the reader decided about this file

    @property
    def duration_s(self):
        return float(self.times_s[-1] - self.times_s[0]) if len(self.times_s) else 0.0


def to_canonical_real(points, family):
    """(..., S, 3) source joints of a family (CANONICAL_FROM) -> (..., 17, 3); a NaN source makes NaN."""
    names, mapping = CANONICAL_FROM[family]
    points = np.asarray(points, dtype=np.float64)
    if points.shape[-2:] != (len(names), 3):
        raise ValueError(f"{family} points must be (..., {len(names)}, 3), got {points.shape}")
    index = {n: i for i, n in enumerate(names)}
    return np.stack([points[..., [index[n] for n in mapping[joint]], :].mean(axis=-2)
                     for joint in CANONICAL_JOINTS], axis=-2)


def camera_to_world(points):
    """Kinect camera space (x to the sensor's left, y up, z along the view) -> REP-103 axes.

    A cyclic permutation, so a rotation: x_world = z, y_world = x, z_world = y.
    """
    return np.asarray(points)[..., [2, 0, 1]]


def level_rotation(world):
    """(3, 3) rotation about the world x and y axes that makes a track's median body axis vertical.

    The body axis of a frame is mid ankles -> mid shoulders, which is vertical on average for a standing
    or walking person and leans for a pitched or rolled camera. A tilt over MAX_LEVEL_DEG (a person mostly
    lying or sitting) is not corrected: identity. Returns (rotation, (pitch_deg, roll_deg)).
    """
    j = {name: i for i, name in enumerate(CANONICAL_JOINTS)}
    axis = (world[:, [j["left_shoulder"], j["right_shoulder"]]].mean(axis=1)
            - world[:, [j["left_ankle"], j["right_ankle"]]].mean(axis=1))
    axis = axis[np.isfinite(axis).all(axis=1)]
    if len(axis) == 0:
        return np.eye(3), (0.0, 0.0)
    up = np.median(axis / np.linalg.norm(axis, axis=1, keepdims=True), axis=0)
    up /= np.linalg.norm(up)
    pitch = float(np.degrees(np.arctan2(up[0], up[2])))  # leaning toward +x (away from the camera)
    roll = float(np.degrees(np.arctan2(up[1], up[2])))
    if max(abs(pitch), abs(roll)) > MAX_LEVEL_DEG:
        return np.eye(3), (0.0, 0.0)
    target = np.array([0.0, 0.0, 1.0])
    v, c = np.cross(up, target), float(up @ target)
    skew = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + skew + skew @ skew / (1.0 + c), (pitch, roll)


def camera_track(source, name, subject, times_s, camera_points, family, notes=()):
    """A RealTrack from (T, S, 3) camera-space points in metres (NaN = not tracked), not yet levelled."""
    world = camera_to_world(to_canonical_real(camera_points, family))
    return RealTrack(source, name, subject, np.asarray(times_s, dtype=np.float64), world, notes=list(notes))


def level(tracks):
    """The tracks of one recording (one camera) levelled together and put on the floor (module docstring)."""
    if not tracks:
        return tracks
    together = np.concatenate([t.positions for t in tracks])
    rotation, tilt = level_rotation(together)
    j = {n: i for i, n in enumerate(CANONICAL_JOINTS)}
    ankles = (together @ rotation.T)[:, [j["left_ankle"], j["right_ankle"]], 2]
    seen = np.isfinite(ankles).any(axis=1)
    lift = ANKLE_HEIGHT_M - np.median(np.nanmin(ankles[seen], axis=1)) if seen.any() else 0.0
    for t in tracks:
        world = t.positions @ rotation.T
        world[..., 2] += lift
        t.positions, t.level_deg = world.astype(np.float32), tilt
    return tracks
