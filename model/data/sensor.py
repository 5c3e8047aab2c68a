"""What a stereo camera's pose pipeline makes of a person: clean mocap windows in, camera-like keypoints out.

The node's camera driver (drivers/depthai_pose.py) runs YOLOv8-pose on the colour image and takes each
keypoint's depth from the stereo depth map. Each effect below is one function, applied in the camera's
optical frame (x right, y down, z forward) by `observe`; numpy only, seeded by the caller's Generator.

- Depth error along the ray (`depth_along_ray`). Stereo depth is focal x baseline / disparity, so a
  disparity error moves a point along its camera ray. Luxonis gives below 2 % absolute depth error below
  4 m for OAK-D (800P, 75 mm baseline, subpixel, textured target; below 2 % below 3 m for OAK-D Lite) and
  people are not textured boards, so the default is 2 % of the distance (one standard deviation). The
  error of one keypoint is correlated from frame to frame (the depth map's spatial and temporal filtering
  and the same patch of clothing): an AR(1) process with `depth_correlation` per 40-ms frame.
- Lateral error (`lateral_pixels`): the keypoint detector's pixel error, `lateral_px` pixels in the
  network's 512 x 288 input, i.e. `lateral_px` x depth / focal metres across the ray: about 1 cm at 3 m.
- Edge outliers (`edge_outliers`): a keypoint on a limb's silhouette (wrists, elbows, ankles, knees, head)
  whose depth window straddles the edge takes the background's depth: pushed away from the camera along
  its ray by 0.3-1.5 m, with probability `edge_outlier_prob` per keypoint and frame.
- Keypoint dropouts (`dropouts`): a keypoint below the driver's confidence threshold is missing (NaN).
  The far arm and leg are hidden behind the body in a side view: each of their joints is missing with
  probability `far_side_drop` x |cos| of the angle between the hip line and the camera ray (1 = side-on);
  every keypoint also drops at random with `keypoint_drop`.
- Missed detections (`missed_frames`): the detector loses the whole person for bursts of frames, a
  two-state (Gilbert) chain: a burst starts with `miss_start` per frame and lasts `miss_mean_frames` on
  average.
- Frame-time jitter (`jittered`): the pose is the one at the stamped time plus N(0, `jitter_ms`) (USB
  transfer and host-sync error), so a moving joint is off by its velocity times the jitter.
- Keypoint definitions (`keypoint_offsets`): COCO keypoints are surface landmarks and the canonical
  joints made from them (model/runtime/skeleton.py COCO_TO_CANONICAL: pelvis = mid hips, head = mid ears, ...)
  are not Human3.6M's joint centres. The offsets are not measured here: they are modelled as a constant
  offset per window and joint, `keypoint_offset_m` per axis (one standard deviation), in the person's
  frame.

The camera stands `distance_m` from the person's last observed pelvis, at a random bearing, at
`camera_height_m`, looking level at the person (the driver's level frame; its pitch only turns the rays).
"""

from dataclasses import dataclass, replace

import numpy as np

from skelcast.model.runtime.rate import FRAME_NS
from skelcast.model.runtime.skeleton import CANONICAL_JOINTS

EDGE_OUTLIER_M = (0.3, 1.5)

_J = {name: k for k, name in enumerate(CANONICAL_JOINTS)}
EDGE_JOINTS = [_J[n] for n in ("head", "left_elbow", "left_wrist", "right_elbow", "right_wrist",
                               "left_knee", "left_ankle", "right_knee", "right_ankle")]
LEFT_LIMBS = [_J[n] for n in ("left_elbow", "left_wrist", "left_knee", "left_ankle")]
RIGHT_LIMBS = [_J[n] for n in ("right_elbow", "right_wrist", "right_knee", "right_ankle")]


@dataclass(frozen=True)
class Camera:
    """The effects' strengths (the module docstring says what each default rests on);
    `Camera(depth_noise=0.0, ...)` switches one off."""

    depth_noise: float = 0.02
    depth_correlation: float = 0.5
    lateral_px: float = 1.5
    focal_px: float = 373.0  # 512-px-wide network input over the OAK-D colour camera's 69 degree field
    edge_outlier_prob: float = 0.01
    far_side_drop: float = 0.5
    keypoint_drop: float = 0.02
    miss_start: float = 0.02
    miss_mean_frames: float = 3.0
    jitter_ms: float = 3.0
    keypoint_offset_m: float = 0.02
    distance_m: float = 3.0
    camera_height_m: float = 1.2

    @classmethod
    def for_evaluation(cls, depth_noise, distance_m=3.0):
        """The camera `skelcast evaluate --camera` shows the observed frames to: every effect at its default
        but the depth noise, except two. No keypoint goes missing (so models that take complete windows
        only, as constant_velocity_xyz.onnx, can be scored) and no keypoint-definition offset (its size is a
        guess, not a measurement)."""
        return cls(depth_noise=depth_noise, distance_m=distance_m, far_side_drop=0.0, keypoint_drop=0.0,
                   miss_start=0.0, keypoint_offset_m=0.0)


def camera_poses(last_pelvis, distance_m, height_m, rng):
    """(R, t) per window: world -> optical p_cam = R (p - t), cameras at a random bearing around the pelvis."""
    bearing = rng.uniform(0, 2 * np.pi, len(last_pelvis))
    forward = -np.stack([np.cos(bearing), np.sin(bearing), np.zeros_like(bearing)], axis=-1)  # toward the person
    position = last_pelvis.copy()
    position[:, :2] -= distance_m * forward[:, :2]
    position[:, 2] = height_m
    up = np.array([0.0, 0.0, 1.0])
    right = np.cross(forward, up)
    rotation = np.stack([right, -np.broadcast_to(up, right.shape), forward], axis=1)  # rows: x right, y down, z fwd
    return rotation, position


def depth_along_ray(points, relative_std, correlation, rng):
    """Each point moved along its ray by an AR(1) fraction of its distance: p (1 + e_t), e ~ N(0, std)."""
    n, frames, joints, _ = points.shape
    innovation = rng.normal(0.0, relative_std, (n, frames, joints))
    error = np.empty_like(innovation)
    error[:, 0] = innovation[:, 0]
    for t in range(1, frames):
        error[:, t] = correlation * error[:, t - 1] + np.sqrt(1 - correlation ** 2) * innovation[:, t]
    return points * (1.0 + error[..., None])


def lateral_pixels(points, pixel_std, focal_px, rng):
    """Pixel noise of the detector: x and y moved by N(0, pixel_std) px x depth / focal."""
    scale = pixel_std * points[..., 2:3] / focal_px
    shift = rng.normal(0.0, 1.0, points.shape[:-1] + (2,)) * scale
    return np.concatenate([points[..., :2] + shift, points[..., 2:]], axis=-1)


def edge_outliers(points, probability, rng):
    """Edge keypoints that took the background's depth: pushed away along their ray by EDGE_OUTLIER_M."""
    hit = np.zeros(points.shape[:-1], dtype=bool)
    hit[..., EDGE_JOINTS] = rng.random(points.shape[:-2] + (len(EDGE_JOINTS),)) < probability
    extra = rng.uniform(*EDGE_OUTLIER_M, points.shape[:-1])
    distance = np.linalg.norm(points, axis=-1)
    return points * np.where(hit, 1.0 + extra / distance, 1.0)[..., None]


def dropouts(points, far_side_drop, keypoint_drop, rng):
    """(n, T, 17) bool: keypoints missing to self-occlusion of the far limbs and to low confidence."""
    rays = points[..., _J["pelvis"], :] / np.linalg.norm(points[..., _J["pelvis"], :], axis=-1, keepdims=True)
    hips = points[..., _J["left_hip"], :] - points[..., _J["right_hip"], :]  # right to left
    hips = hips / np.maximum(np.linalg.norm(hips, axis=-1, keepdims=True), 1e-6)
    toward_left = (hips * rays).sum(axis=-1)  # > 0: the left hip is further from the camera
    side_on = np.abs(toward_left)
    missing = rng.random(points.shape[:-1]) < keypoint_drop
    far = np.zeros_like(missing)
    far[..., LEFT_LIMBS] = (toward_left > 0)[..., None]
    far[..., RIGHT_LIMBS] = (toward_left < 0)[..., None]
    return missing | (far & (rng.random(points.shape[:-1]) < far_side_drop * side_on[..., None]))


def missed_frames(n, frames, start_prob, mean_frames, rng):
    """(n, T) bool: frames in which the detector lost the person (Gilbert chain, geometric bursts)."""
    missed = np.zeros((n, frames), dtype=bool)
    state = rng.random(n) < start_prob
    for t in range(frames):
        missed[:, t] = state
        state = np.where(state, rng.random(n) >= 1.0 / mean_frames, rng.random(n) < start_prob)
    return missed


def jittered(windows, jitter_ms, rng):
    """Each frame's pose taken at its stamp plus N(0, jitter): linear interpolation between the frames."""
    n, frames = windows.shape[:2]
    at = np.clip(np.arange(frames) + rng.normal(0.0, jitter_ms * 1e6 / FRAME_NS, (n, frames)), 0, frames - 1)
    lo = np.floor(at).astype(int).clip(max=frames - 2)
    w = (at - lo)[..., None, None]
    rows = np.arange(n)[:, None]
    return (1 - w) * windows[rows, lo] + w * windows[rows, lo + 1]


def keypoint_offsets(windows, offset_std, rng):
    """A constant offset per window and joint in the person's heading frame (x forward, y left, z up)."""
    hips = windows[:, -1, _J["left_hip"], :2] - windows[:, -1, _J["right_hip"], :2]
    left = hips / np.maximum(np.linalg.norm(hips, axis=-1, keepdims=True), 1e-6)
    forward = np.stack([left[:, 1], -left[:, 0]], axis=-1)
    local = rng.normal(0.0, offset_std, (len(windows), windows.shape[2], 3))
    world = local[..., :1] * np.pad(forward, ((0, 0), (0, 1)))[:, None] \
        + local[..., 1:2] * np.pad(left, ((0, 0), (0, 1)))[:, None] + local[..., 2:] * np.array([0, 0, 1.0])
    return windows + world[:, None]


def observe(windows, rng, camera=Camera(), watched=None):
    """Camera-like keypoints of clean world windows (n, T, 17, 3) metres: same shape, NaN = missing.

    The camera of each window is placed `distance_m` from `watched` (n, 3), by default its last frame's
    pelvis (`camera_poses`); the effects are applied in the order light and the pipeline meet them
    (definition, timing, depth, pixels, outliers, then what the detector drops).
    """
    windows = np.asarray(windows, dtype=np.float64)
    watched = windows[:, -1, _J["pelvis"]] if watched is None else np.asarray(watched, dtype=np.float64)
    rotation, position = camera_poses(watched, camera.distance_m, camera.camera_height_m, rng)
    seen = keypoint_offsets(windows, camera.keypoint_offset_m, rng) if camera.keypoint_offset_m else windows
    seen = jittered(seen, camera.jitter_ms, rng) if camera.jitter_ms else seen
    optical = np.einsum("nij,ntkj->ntki", rotation, seen - position[:, None, None])
    optical = depth_along_ray(optical, camera.depth_noise, camera.depth_correlation, rng)
    optical = lateral_pixels(optical, camera.lateral_px, camera.focal_px, rng)
    optical = edge_outliers(optical, camera.edge_outlier_prob, rng)
    missing = dropouts(optical, camera.far_side_drop, camera.keypoint_drop, rng)
    missing |= missed_frames(len(windows), windows.shape[1], camera.miss_start, camera.miss_mean_frames, rng)[..., None]
    world = np.einsum("nji,ntkj->ntki", rotation, optical) + position[:, None, None]
    world[missing] = np.nan
    return world.astype(np.float32)


def observe_track(positions, rng, camera=Camera()):
    """A whole recorded track (T, 17, 3) as one fixed camera sees it: looking at the mean of its pelvis path
    from `distance_m` beyond the farthest the pelvis goes from that mean, so the person is never nearer than
    `distance_m` (a camera placed from one frame would be walked past, or through, by someone crossing a
    room)."""
    pelvis = positions[:, _J["pelvis"]]
    centre = np.nanmean(pelvis, axis=0)
    reach = float(np.nanmax(np.linalg.norm((pelvis - centre)[:, :2], axis=-1)))
    return observe(positions[None], rng, replace(camera, distance_m=camera.distance_m + reach), centre[None])[0]
