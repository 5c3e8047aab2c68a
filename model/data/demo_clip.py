"""The shipped demo clip: one person walking to and fro in front of the robot, from CMU walking files.

The five CMU training walking clips last 17 s together; the demo plays them twice (about 37 s), each
pass turned to walk along the world x axis, alternately toward the origin (where a robot would stand)
and away from it, starting 6 m out; the passes differ in length, so the turning points wander (`skelcast
info` prints the extent). Consecutive passes are joined by a short blend: the
pelvis-relative pose is interpolated in the walker's own heading frame while the heading turns, so no
joint jumps. Regenerate it with `skelcast make-demo`.
"""

from pathlib import Path

import numpy as np

from skelcast.model.data.mocap import cmu_positions
from skelcast.model.data.recording import write_recording
from skelcast.model.runtime.contract import SkeletonFrame
from skelcast.model.runtime.rate import FPS
from skelcast.model.runtime.skeleton import CANONICAL_JOINTS

DEMO_CLIP = Path(__file__).parent / "clips" / "cmu_walking.mcap"
DEMO_FILES = [f"walking/walking_{i}.txt.gz" for i in range(1, 6)]
DEMO_START_NS = 1_767_225_600_000_000_000  # 2026-01-01T00:00:00Z, a fixed stamp keeps the file reproducible
DEMO_SOURCE = "cmu-walking-demo"
PASSES = 2
BLEND_FRAMES = 8  # 0.32 s
START_X = 6.0

_PELVIS, _LEFT_HIP, _RIGHT_HIP = (CANONICAL_JOINTS.index(n) for n in ("pelvis", "left_hip", "right_hip"))


def _rotate_z(points, angle):
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return points @ rot.T


def _facing(frame):
    """Heading (rad about z) the body faces: the hips' left direction turned 90 degrees clockwise."""
    left = frame[_LEFT_HIP] - frame[_RIGHT_HIP]
    return np.arctan2(-left[0], left[1])


def _place(clip, heading, start_xy):
    """Turn a clip about z so it walks along `heading`, and move its first pelvis to `start_xy`."""
    travel = clip[-1, _PELVIS, :2] - clip[0, _PELVIS, :2]
    turned = _rotate_z(clip, heading - np.arctan2(travel[1], travel[0]))
    turned[..., :2] += np.asarray(start_xy) - turned[0, _PELVIS, :2]
    return turned


def _blend(a, b, frames):
    """`frames` poses between pose a and pose b (17, 3): pelvis path and local pose lerped, heading turned."""
    ha, hb = _facing(a), _facing(b)
    turn = (hb - ha + np.pi) % (2 * np.pi) - np.pi
    local_a = _rotate_z(a - a[_PELVIS], -ha)
    local_b = _rotate_z(b - b[_PELVIS], -hb)
    out = []
    for k in range(1, frames + 1):
        w = k / (frames + 1)
        pelvis = (1 - w) * a[_PELVIS] + w * b[_PELVIS]
        out.append(_rotate_z((1 - w) * local_a + w * local_b, ha + w * turn) + pelvis)
    return np.stack(out)


def build_demo_positions(cmu_root):
    """(N, 17, 3) float32 canonical world positions at 25 Hz."""
    clips = [cmu_positions(Path(cmu_root) / name) for name in DEMO_FILES]
    pieces, start = [], np.array([START_X, 0.0])
    for index, clip in enumerate(clips * PASSES):
        heading = np.pi if index % 2 == 0 else 0.0  # toward the origin first, then away
        placed = _place(clip, heading, start)
        if pieces:
            pieces.append(_blend(pieces[-1][-1], placed[0], BLEND_FRAMES))
        pieces.append(placed)
        start = placed[-1, _PELVIS, :2]
    return np.concatenate(pieces).astype(np.float32)


def build_demo_clip(cmu_root, out=DEMO_CLIP):
    positions = build_demo_positions(cmu_root)
    confidence = np.ones(len(CANONICAL_JOINTS), dtype=np.float32)
    step_ns = 1_000_000_000 // FPS
    frames = (SkeletonFrame(DEMO_START_NS + k * step_ns, pose, confidence, track_id=0, source=DEMO_SOURCE)
              for k, pose in enumerate(positions))
    write_recording(out, frames, metadata={
        "origin": "CMU Graphics Lab Motion Capture Database (mocap.cs.cmu.edu), walking clips of the "
                  "Li et al. 2018 exp-map conversion: " + ", ".join(DEMO_FILES),
        "licence": "CMU mocap: free to use and include in products, not to resell as data",
        "construction": f"{PASSES} passes, alternately toward and away from the origin along x, "
                        f"joined by {BLEND_FRAMES}-frame blends; see model/data/demo_clip.py",
        "fps": str(FPS),
    })
    return Path(out), len(positions)
