"""The node's forecaster: the MHU of model/nets/mhu.py on canonical 17-joint world positions (torch).

World metres in, world metres out: `WorldPositionsModel` takes `history` (N, 30, 17, 3) at 25 Hz and
returns the next `steps` frames (N, steps, 17, 3) in the same frame, so a consumer feeds raw positions.
It is the graph model/training/export.py writes and the node runs (node/forecaster.py's PositionsForecaster).

Choices, each with its reason:
- Canonical window frame (`window_frame`): the origin is the last observed pelvis, and the window is
  turned about the up axis (z) until the last observed hips point along +y, i.e. the person faces +x.
  A person moves the same whatever their heading and place in the room; the model only ever sees
  that one frame, and the output is turned back. Only a rotation about z: gravity is a real direction.
- The skeleton x fed to the embedding, the attention query and eq. 6-7 is [velocity; pose] of a frame
  (51 + 51 numbers, per-dimension standardised), and the highway of eq. 8 carries the velocity. The
  paper's temporal attention (eq. 3-5) sums the embeddings without their order, so from poses alone the
  decoder cannot tell which way the body was moving; with the velocity in x it can. An untrained MHU
  (U_vx = I on the velocity, gate bias 2) therefore starts near the constant-velocity baseline, and
  the gate learns which joints keep moving, the paper's motivation for the MHU. The pose is the running
  sum of the predicted velocities from the last observed pose.
- The observed window gives 29 velocities, so attention runs over the 29 frames that have one.
- Losses: the MSE of the predicted positions (canonical metres, so it is the world error) plus the
  gram loss of eq. 9-10 on consecutive predicted positions.

A camera-ready model (`[model] masked = true`, `denoise = true`) also takes what a camera gives:
- Missing joints and frames are NaN in `history` and the graph fills them (`fill_missing`: carried
  forward from the last sighting, else back from the first, else on the parent joint); x gains one flag
  per joint (1 = seen in both frames of its velocity) and attention skips frames with no joint seen, so a
  hole and a short history (a new track) are told apart from a still person.
- The first pose of the decoding loop is not the last noisy observation but the model's estimate of the
  true present pose (`PresentFilter`): per joint, a learned blend between the last observation and the
  end point of a straight-line fit through the last FIT_FRAMES frames, the blend set by how far those
  frames scatter about a straight line and about a parabola (scatter about both means noise; about the
  line only, a limb turning: a clean joint keeps its observation). The fit's
  slope is blended into the first velocity the same way. With `[model] present_correction = true` a small
  MLP over all joints of those frames then corrects the filtered present (`PresentCorrection`). The
  present is a second output, `present`, trained against the clean pose, and every forecast step is
  summed from it. (A correction read from the
  motion context instead trained badly: the context summarises the whole window, not the last pose.)
"""

import numpy as np
import torch
from torch import nn

from skelcast.model.data.sensor import Camera, observe
from skelcast.model.nets.mhu import MHUPredictor, gram_loss, mse_loss
from skelcast.model.runtime.contract import HISTORY, POSITIONS_HORIZON
from skelcast.model.runtime.skeleton import CANONICAL_JOINTS, CANONICAL_PARENTS

NUM_JOINTS = len(CANONICAL_JOINTS)
PELVIS = CANONICAL_JOINTS.index("pelvis")
LEFT_HIP = CANONICAL_JOINTS.index("left_hip")
RIGHT_HIP = CANONICAL_JOINTS.index("right_hip")
POSE_DIM = NUM_JOINTS * 3


def _depth(joint):
    return 0 if CANONICAL_PARENTS[joint] < 0 else 1 + _depth(CANONICAL_PARENTS[joint])


SKELETON_DEPTH = max(map(_depth, range(NUM_JOINTS)))  # bones from the pelvis to the farthest joint


def window_frame(last_pose):
    """Origin (N, 1, 1, 3) and heading (cos, sin), each (N, 1, 1), of the canonical frame of a window.

    (cos, sin) is the direction of the last observed hip line (right to left hip) in the xy plane.
    """
    origin = last_pose[:, PELVIS].reshape(-1, 1, 1, 3)
    hips = last_pose[:, LEFT_HIP, :2] - last_pose[:, RIGHT_HIP, :2]
    hips = hips / torch.linalg.vector_norm(hips, dim=-1, keepdim=True).clamp_min(1e-6)
    return origin, hips[:, 0].reshape(-1, 1, 1), hips[:, 1].reshape(-1, 1, 1)


def to_window_frame(points, origin, cos, sin):
    """World (N, T, 17, 3) -> canonical: shift to the origin, turn the hip line onto +y."""
    p = points - origin
    x, y = p[..., 0], p[..., 1]
    return torch.stack([sin * x - cos * y, cos * x + sin * y, p[..., 2]], dim=-1)


def from_window_frame(points, origin, cos, sin):
    """The inverse of `to_window_frame`."""
    x, y = points[..., 0], points[..., 1]
    return torch.stack([sin * x + cos * y, -cos * x + sin * y, points[..., 2]], dim=-1) + origin


FIT_FRAMES = 10  # 0.4 s: long enough to average stereo noise, short enough to follow a limb's turn


def polynomial_fit_weights(frames, degree):
    """(degree + 1, frames) weights of a least-squares polynomial through `frames` samples at t = 1 - frames
    .. 0: row 0 gives its value at t = 0 (the newest frame), row 1 its slope there."""
    t = torch.arange(1 - frames, 1, dtype=torch.float64)
    design = torch.stack([t ** k for k in range(degree + 1)], dim=1)
    return torch.linalg.pinv(design).to(torch.float32)


def fit_scatter(recent, weights):
    """(N, 17) metres: RMS over the frames of each joint's distance from its fitted polynomial."""
    t = torch.arange(1 - recent.shape[1], 1, dtype=recent.dtype, device=recent.device)
    powers = torch.stack([t ** k for k in range(weights.shape[0])])  # (degree + 1, frames)
    fitted = torch.einsum("kt,ntd->nkd", weights, recent)
    residual = recent - torch.einsum("nkd,kt->ntd", fitted, powers)
    return (residual ** 2).unflatten(-1, (NUM_JOINTS, 3)).sum(-1).mean(1).sqrt()


def bone_length_change(recent):
    """(N, 17) metres: the standard deviation over the frames of each joint's bone to its parent (the
    pelvis, which has none, takes the mean of the others)."""
    joints = recent.unflatten(-1, (NUM_JOINTS, 3))
    parents = torch.stack([joints[:, :, parent] for parent in CANONICAL_PARENTS[1:]], dim=2)  # no index tensor:
    bones = joints[:, :, 1:] - parents  # torch.export cannot put a constant one into a branch (MocapOrCameraModel)
    change = torch.linalg.vector_norm(bones, dim=-1).std(dim=1)  # (N, 16)
    return torch.cat([change.mean(dim=-1, keepdim=True), change], dim=-1)


class PresentFilter(nn.Module):
    """The present pose and velocity of canonical poses (N, T, 51), denoised where the input is jittery.

    Per joint j the present is a weighted mean of three estimates, the last observation p_T and the end
    points of a straight line and a parabola fitted through the last FIT_FRAMES poses (the line averages
    more noise away, the parabola follows a turning limb), and the velocity the same mean of v_T and the
    fits' end slopes. The weights are softmax(W log [rms_line; rms_parabola; bone_std] + b): the poses'
    scatter (metres) about each fit, and how much each joint's bone to its parent changes length over
    those frames. Scatter alone cannot tell a jerky limb from a noisy one (try 3 smoothed clean walking);
    a bone's length is constant on a real person, so its change is the sensor's noise. Starts with 96 %
    on p_T.
    """

    def __init__(self):
        super().__init__()
        self.register_buffer("line", polynomial_fit_weights(FIT_FRAMES, 1))
        self.register_buffer("parabola", polynomial_fit_weights(FIT_FRAMES, 2))
        self.weights = nn.Linear(3 * NUM_JOINTS, 3 * NUM_JOINTS)
        nn.init.zeros_(self.weights.weight)
        with torch.no_grad():
            self.weights.bias.copy_(torch.tensor([4.0, 0.0, 0.0]).repeat_interleave(NUM_JOINTS))

    def forward(self, poses):
        recent = poses[:, -FIT_FRAMES:]
        scatter = torch.cat([fit_scatter(recent, self.line), fit_scatter(recent, self.parabola),
                             bone_length_change(recent)], dim=-1)
        weights = torch.softmax(self.weights(torch.log(scatter + 1e-4)).unflatten(-1, (3, NUM_JOINTS)), dim=1)
        weights = weights.repeat_interleave(3, dim=-1)  # (N, 3 estimates, 51)
        line_end, line_slope = torch.einsum("kt,ntd->knd", self.line, recent)
        parabola_end, parabola_slope = torch.einsum("kt,ntd->knd", self.parabola[:2], recent)
        presents = torch.stack([poses[:, -1], line_end, parabola_end], dim=1)
        velocities = torch.stack([poses[:, -1] - poses[:, -2], line_slope, parabola_slope], dim=1)
        return (weights * presents).sum(dim=1), (weights * velocities).sum(dim=1)


class PresentCorrection(nn.Module):
    """A correction to the present filter's estimate, read from every joint of the last FIT_FRAMES poses.

    The filter fits each joint on its own. Two things tie the joints together that it cannot use: a
    real person's bones keep their length, and a stereo camera's error lies along its rays, so the noise
    of all joints shares one direction. A two-layer MLP sees the recent poses relative to the filtered
    present, and the present; its output layer starts at zero, so a warm-started model begins where the
    filter alone was.
    """

    def __init__(self, hidden=256):
        super().__init__()
        self.net = nn.Sequential(nn.Linear((FIT_FRAMES + 1) * POSE_DIM, hidden), nn.ReLU(), nn.Linear(hidden, POSE_DIM))
        nn.init.zeros_(self.net[-1].weight)
        nn.init.zeros_(self.net[-1].bias)

    def forward(self, poses, present):
        recent = poses[:, -FIT_FRAMES:] - present[:, None]
        return present + self.net(torch.cat([recent.flatten(1), present], dim=-1))


def observed_joints(history):
    """(N, T, 17) bool: the joints of a world history (N, T, 17, 3) that were seen (not NaN)."""
    return ~torch.isnan(history).any(dim=-1)


def fill_missing(history, seen):
    """`history` with every unseen joint filled, in a few whole-window steps on indices, so the graph is small and
    has no data-dependent shape.

    A joint is carried forward from its last sighting, or back from its first; a joint never seen in the
    window sits on its nearest seen ancestor (a zero-length bone, as the node's track buffer does), and a
    pelvis never seen on the mean of the joints that were. Which frame a joint comes from is a running max
    (last sighting) and min (first) of the frames it was seen in, by doubling: after the step that looks
    `shift` frames away each frame holds the extreme within 2 * shift, so five steps cover 30 frames. Which
    joint is the nearest seen ancestor, the same by pointer jumping up the skeleton. Its index constant cannot go
    into a torch.cond branch (see bone_length_change): call it before one.
    """
    frames = history.shape[1]
    frame = torch.arange(frames, device=history.device).view(1, frames, 1)
    last, first, shift = torch.where(seen, frame, -1), torch.where(seen, frame, frames), 1
    while shift < frames:
        last = torch.cat([last[:, :shift], torch.maximum(last[:, shift:], last[:, :-shift])], dim=1)
        first = torch.cat([torch.minimum(first[:, :-shift], first[:, shift:]), first[:, -shift:]], dim=1)
        shift *= 2
    source = torch.where(last >= 0, last, first.clamp_max(frames - 1))  # (N, T, 17): the frame each joint is from
    rows = history.flatten(0, 2)  # one row per (window, frame, joint), gathered whole: no index per coordinate
    window = (torch.ones_like(source[:, :1, :1]).cumsum(0) - 1) * frames  # (N, 1, 1): each window's first row
    joints = torch.arange(NUM_JOINTS, device=history.device)
    filled = rows[(window + source) * NUM_JOINTS + joints]
    ever = first[:, :1] < frames  # (N, 1, 17): seen anywhere in the window
    weight = ever.to(history.dtype).unsqueeze(-1)
    centre = torch.where(weight > 0, filled, torch.zeros_like(filled)).sum(dim=2) / weight.sum(dim=2).clamp_min(1)
    pelvis = torch.where(ever[:, :, :1, None], filled[:, :, :1], centre.unsqueeze(2))  # joint 0, the root
    rows = torch.cat([pelvis, filled[:, :, 1:]], dim=2).flatten(0, 2)
    parents = torch.tensor([max(parent, 0) for parent in CANONICAL_PARENTS], device=history.device)
    ancestor = torch.where(ever | (joints == 0), joints, parents)  # (N, 1, 17)
    for _ in range(SKELETON_DEPTH.bit_length()):  # 2^k jumps reach the root from the deepest joint
        ancestor = ancestor.gather(2, ancestor)
    return rows[(window + frame) * NUM_JOINTS + ancestor]


class PositionsPredictor(MHUPredictor):
    """Fig. 2's loop over canonical poses (N, T', 51) -> (N, steps, 51), metres; x = standardised [velocity; pose]
    (and, when `masked`, the per-joint seen flags)."""

    def __init__(self, feature_mean, feature_std, embed_dim, hidden_dim, attention_dim, masked=False,
                 denoise=False, present_correction=False):
        super().__init__(2 * POSE_DIM + (NUM_JOINTS if masked else 0), POSE_DIM, embed_dim, hidden_dim, attention_dim)
        self.register_buffer("feature_mean", torch.as_tensor(feature_mean, dtype=torch.float32))
        self.register_buffer("feature_std", torch.as_tensor(feature_std, dtype=torch.float32))
        self.masked = masked
        self.denoiser = PresentFilter() if denoise else None
        self.correction = PresentCorrection() if present_correction else None

    def features(self, velocity, pose, seen=None):
        x = (torch.cat([velocity, pose], dim=-1) - self.feature_mean) / self.feature_std
        if not self.masked:
            return x
        seen = torch.ones_like(x[..., :NUM_JOINTS]) if seen is None else seen.to(x.dtype)
        return torch.cat([x, seen], dim=-1)

    def observe(self, poses, mask=None):
        seen = None if mask is None else mask[:, 1:] & mask[:, :-1]
        return self.features(poses[:, 1:] - poses[:, :-1], poses[:, 1:], seen)

    def frames(self, mask):
        return None if mask is None or not self.masked else mask[:, 1:].any(dim=-1)

    def start(self, poses, observed, context_of):
        if self.denoiser is None:
            return poses[:, -1], observed[:, -1]
        present, velocity = self.denoiser(poses)
        if self.correction is not None:
            present = self.correction(poses, present)
        return present, self.features(velocity, present)

    def advance(self, state, pose):
        """(next pose, its velocity), metres, from the MHU's output and the pose before it."""
        velocity = state * self.feature_std[:POSE_DIM] + self.feature_mean[:POSE_DIM]  # the highway's is standardised
        return pose + velocity, velocity

    def next_frame(self, state, pose):
        pose, velocity = self.advance(state, pose)
        return pose, self.features(velocity, pose)


class WorldPositionsModel(nn.Module):
    """World positions (N, 30, 17, 3) -> (N, steps, 17, 3): canonical frame in, predictor, world out.

    A denoising model returns (forecast, present), present (N, 17, 3) its estimate of the last observed pose.
    """

    def __init__(self, predictor):
        super().__init__()
        self.predictor = predictor

    def forward(self, history, steps: int = POSITIONS_HORIZON, filled=None):
        frame, present, predicted = self.decode_canonical(history, steps, filled)
        forecast = from_window_frame(predicted.unflatten(2, (NUM_JOINTS, 3)), *frame)
        if self.predictor.denoiser is None:
            return forecast
        return forecast, from_window_frame(present.reshape(-1, 1, NUM_JOINTS, 3), *frame)[:, 0]

    def decode_canonical(self, history, steps, filled=None):
        """(window frame, starting pose (N, 51), predicted poses (N, steps, 51)), canonical metres. `filled`: the
        history's `fill_missing`, when the caller has it already (MocapOrCameraModel)."""
        mask = None
        if self.predictor.masked:
            mask = observed_joints(history)
            history = fill_missing(history, mask) if filled is None else filled
        frame = window_frame(history[:, -1])
        canonical = to_window_frame(history, *frame)
        present, predicted = self.predictor.decode(canonical.flatten(2), steps, mask=mask)
        return frame, present, predicted


def canonical_windows(windows, history_len):
    """Whole training windows (N, T, 17, 3) in the canonical frame of their last observed frame."""
    return to_window_frame(windows, *window_frame(windows[:, history_len - 1]))


def feature_stats(canonical):
    """Per-dimension mean and std of [velocity; pose] over canonical windows (N, T, 17, 3)."""
    poses = canonical.flatten(2)
    features = torch.cat([poses[:, 1:] - poses[:, :-1], poses[:, 1:]], dim=-1).reshape(-1, 2 * POSE_DIM)
    return features.mean(dim=0), features.std(dim=0).clamp_min(1e-4)


def positions_loss(model, observed, clean, history_len, mse_weight, gram_weight, present_weight=0.0):
    """Weighted MSE + gram loss (+ the present pose's MSE for a denoising model) of world windows (N, history +
    future, 17, 3), metres: `observed` as the sensor gave the history (NaN = unseen), `clean` the truth."""
    frame, start, predicted = model.decode_canonical(observed[:, :history_len], clean.shape[1] - history_len)
    truth = to_window_frame(clean, *frame).flatten(2)
    present, target = truth[:, history_len - 1], truth[:, history_len:]
    if model.predictor.denoiser is None:  # decoding starts at the observation, taken as the truth
        return mse_weight * mse_loss(predicted, target) + gram_weight * gram_loss(predicted, target, start)
    return (mse_weight * mse_loss(predicted, target) + gram_weight * gram_loss(predicted, target, start, present)
            + present_weight * mse_loss(start, present))


def augment(windows, history_len, rng, noise_m, missing_prob, scale_range, camera_prob=0.0, short_history_prob=0.0,
            min_history=HISTORY, clean_prob=0.0, still_prob=0.0):
    """Training windows (N, T, 17, 3) as a live driver would deliver them: (observed, clean), numpy in and out.

    Body size: each window scaled about its last observed pelvis by a factor in `scale_range`.
    Keypoint noise: Gaussian on the observed frames only, its standard deviation per coordinate drawn
    per window uniformly from [0, noise_m] metres, so clean and noisy inputs are both seen and the
    model can read the noise level from the window's jitter.
    Missing joints: with `missing_prob` per window, one joint (not the pelvis) drops out from a random
    observed frame on and is imputed as the node's track buffer does: carried from its last
    observation and moved with the pelvis.
    A camera: with `camera_prob` per window the history is instead what a stereo camera of random
    strengths (`random_camera`) makes of it (model/data/sensor.py), with NaN for what it missed.
    A new track: with `short_history_prob` per window only the last `min_history` to all frames of the
    history were seen, the earlier ones NaN.
    As recorded: with `clean_prob` per window none of the above but the body size, so a model that
    smooths noisy input also sees what clean mocap looks like (every other window carries some noise).
    A person standing still: with `still_prob` per window its last observed pose held for all T frames,
    so a model learns that no motion in means none out, whatever the skeleton (a motion learned per pose
    invents movement for a pose unlike the training subjects'), then augmented as any other window.
    The clean windows are the scaled ones: the truth for the future and for the present pose.
    """
    n = len(windows)
    windows = hold_still(windows, history_len, rng.random(n) < still_prob)
    centre = windows[:, history_len - 1:history_len, PELVIS:PELVIS + 1]
    scale = rng.uniform(*scale_range, size=(n, 1, 1, 1)).astype(windows.dtype)
    clean = centre + scale * (windows - centre)
    windows = clean.copy()
    sigma = rng.uniform(0.0, noise_m, size=(n, 1, 1, 1))
    windows[:, :history_len] += sigma * rng.standard_normal(size=windows[:, :history_len].shape)
    for i in rng.choice(n, size=rng.binomial(n, missing_prob), replace=False):
        joint, start = rng.integers(1, NUM_JOINTS), rng.integers(1, history_len)
        pelvis = windows[i, start:history_len, PELVIS]
        windows[i, start:history_len, joint] = (windows[i, start - 1, joint]
                                                + pelvis - windows[i, start - 1, PELVIS])
    if camera_prob:
        seen_by_camera = np.flatnonzero(rng.random(n) < camera_prob)
        for group in np.array_split(seen_by_camera, max(1, len(seen_by_camera) // CAMERA_GROUP)):
            if len(group):
                windows[group, :history_len] = observe(clean[group, :history_len], rng, random_camera(rng))
    if short_history_prob:
        for i in np.flatnonzero(rng.random(n) < short_history_prob):
            windows[i, :history_len - rng.integers(min_history, history_len + 1)] = np.nan
    if clean_prob:
        as_recorded = rng.random(n) < clean_prob
        windows[as_recorded] = clean[as_recorded]
    return windows, clean


CAMERA_GROUP = 8  # windows seen by one random camera


def hold_still(windows, history_len, still):
    """Windows (N, T, 17, 3) with those where `still` (N,) bool replaced by their last observed pose held."""
    return np.where(still[:, None, None, None], windows[:, history_len - 1:history_len], windows)


def random_camera(rng):
    """A camera with every effect of model/data/sensor.py at a random strength from none to a bad day."""
    return Camera(depth_noise=rng.uniform(0.0, 0.03), distance_m=rng.uniform(1.5, 5.0), lateral_px=rng.uniform(0, 3),
                  edge_outlier_prob=rng.uniform(0, 0.02), far_side_drop=rng.uniform(0, 0.6),
                  keypoint_drop=rng.uniform(0, 0.05), miss_start=rng.uniform(0, 0.05),
                  miss_mean_frames=rng.uniform(1, 6), jitter_ms=rng.uniform(0, 5),
                  keypoint_offset_m=rng.uniform(0, 0.02))


# --- one graph for either sensor ----------------------------------------------------------------------------

# A mocap system computes joints from a fitted rigid skeleton: over the last FIT_FRAMES frames the
# canonical bones of every Human3.6M subject-11 window change length by under 0.002 mm (std, mean over
# bones), and of every CMU window by under 0.9 mm (the 120 -> 25 Hz resampling's doing; those over
# RIGID_BONES_M blend towards the camera part). A stereo camera's keypoints give 9 mm and more even
# without depth noise (model/data/sensor.py at 0 %; 23 mm at 2 %). Real Kinect trackers smooth their joints over time and keep
# bones steadier than that, yet over 95 % of the windows of ../shared/data/real change them by more than
# CAMERA_BONES_M (tests/model/nets/test_positions.py); on the rest the camera part, trained on real recordings too,
# forecasts better than the mocap part (docs/results.md, "Real depth cameras"). Between the two bounds the
# forecasts are blended.
RIGID_BONES_M, CAMERA_BONES_M = 0.0003, 0.0006


# The camera part's present pose is a denoised estimate, learned on the simulated camera, which reads the
# noise partly from bones changing length. Real Kinect trackers smooth their joints over time yet let bones
# change length, and there that estimate is farther from the next observation than the raw last one
# (docs/results.md, "Real depth cameras"). What tells the two apart is how rough the joint paths are: the
# mean third difference over FIT_FRAMES is under NOISY_PATHS_M in over 95 % of the real windows and over
# it in over 95 % of subject 11's windows through the simulated camera even without depth noise
# (tests/model/nets/test_positions.py). Below SMOOTH_PATHS_M the camera part's forecast starts from the last
# observation, above NOISY_PATHS_M from its present, blended in between.
SMOOTH_PATHS_M, NOISY_PATHS_M = 0.05, 0.06


def path_roughness(history):
    """(N,) metres: over the last FIT_FRAMES frames of complete world histories (N, T, 17, 3), the mean norm
    of each joint's third difference (zero for a path of constant acceleration)."""
    recent = history[:, -FIT_FRAMES:]
    third = recent[:, 3:] - 3 * recent[:, 2:-1] + 3 * recent[:, 1:-2] - recent[:, :-3]
    return torch.linalg.vector_norm(third, dim=-1).mean(dim=(1, 2))


# A held pose (a person or a mocap skeleton standing perfectly still, or a driver repeating its last frame)
# carries no motion to forecast, yet the parts move a held real pose by 34-83 mm in 400 ms, pulling an
# unfamiliar posture towards the training subjects' (training on held poses, [augment] still_prob, left
# the camera part moving them 34-58 mm). So a window whose joints move under STILL_JOINTS_M a frame is
# forecast to stay, one over MOVING_JOINTS_M as the parts forecast it, blended in between. Under 1 % of
# subject 11's windows and of ../shared/data/real's move under MOVING_JOINTS_M (tests/model/nets/test_positions.py).
STILL_JOINTS_M, MOVING_JOINTS_M = 0.00025, 0.0005


def joint_motion(history):
    """(N,) metres per frame: over the last FIT_FRAMES frames of complete world histories (N, T, 17, 3), the
    mean distance a joint moves from one frame to the next."""
    return torch.linalg.vector_norm(torch.diff(history[:, -FIT_FRAMES:], dim=1), dim=-1).mean(dim=(1, 2))


def bone_length_jitter(history):
    """(N,) metres: over the last FIT_FRAMES frames of complete world histories (N, T, 17, 3), the standard
    deviation of each bone's length, averaged over the 16 bones."""
    return bone_length_change(history[:, -FIT_FRAMES:].flatten(2))[:, 1:].mean(dim=-1)


class MocapOrCameraModel(nn.Module):
    """Two trained positions models in one graph (N, 30, 17, 3) -> (forecast, present), for either sensor.

    `mocap` (trained on clean mocap, complete windows) forecasts a window whose joints were all seen and
    whose bones keep their length (`bone_length_jitter` under RIGID_BONES_M); `camera` (masked and
    denoising, trained on camera-like input) one with a joint or frame unseen or bones changing by over
    CAMERA_BONES_M; in between the two forecasts are blended linearly. The camera part's forecast is moved
    to start from the last observation where the joint paths are smooth (`path_roughness`), and a window
    whose joints do not move is forecast to stay (`joint_motion`). Each sensor so gets the model
    trained for it: a fine-tuned camera model is less accurate on clean mocap than the mocap model, and
    the mocap model can neither take missing joints nor denoise. The present of the mocap branch is the
    last observation.
    """

    def __init__(self, mocap, camera):
        super().__init__()
        self.mocap, self.camera = mocap, camera

    def camera_share(self, filled, seen):
        """(N,) in [0, 1]: the camera model's weight in each window's forecast."""
        share = ((bone_length_jitter(filled) - RIGID_BONES_M) / (CAMERA_BONES_M - RIGID_BONES_M)).clamp(0, 1)
        return torch.where(seen.flatten(1).all(dim=1), share, torch.ones_like(share))

    def forward(self, history, steps: int = POSITIONS_HORIZON):
        """A part runs only when some window of the batch needs it (an ONNX If in the exported graph), so a
        cell of cameras, or a mocap stage, pays for one model."""
        seen = observed_joints(history)
        filled = fill_missing(history, seen)
        share = self.camera_share(filled, seen)

        def camera(history, filled):
            forecast, present = self.camera(history, steps, filled)
            smooth = ((NOISY_PATHS_M - path_roughness(filled)) / (NOISY_PATHS_M - SMOOTH_PATHS_M)).clamp(0, 1)
            shift = smooth.reshape(-1, 1, 1) * (filled[:, -1] - present)  # from the present to the observation
            return forecast + shift[:, None], present + shift

        def mocap(history, filled):
            forecast = self.mocap(filled, steps, filled)  # a masked mocap part: fill_missing may not run in a branch
            if self.mocap.predictor.denoiser is not None:  # a denoising model as the mocap part: its forecast only
                forecast = forecast[0]
            return forecast, filled[:, -1].clone()  # a branch may not return a view of its input

        def unused(history, filled):  # contiguous, as the other branch's outputs, whatever the input's strides
            return history.new_zeros(history[:, :steps].shape), history.new_zeros(history[:, -1].shape)

        camera_forecast, camera_present = torch.cond((share > 0).any(), camera, unused, (history, filled))
        mocap_forecast, mocap_present = torch.cond((share < 1).any(), mocap, unused, (history, filled))
        share = share.reshape(-1, 1, 1)
        forecast = share[:, None] * camera_forecast + (1 - share[:, None]) * mocap_forecast
        present = share * camera_present + (1 - share) * mocap_present
        still = ((MOVING_JOINTS_M - joint_motion(filled)) / (MOVING_JOINTS_M - STILL_JOINTS_M)).clamp(0, 1)
        still = still.reshape(-1, 1, 1)
        return (still[:, None] * filled[:, -1:] + (1 - still[:, None]) * forecast,
                still * filled[:, -1] + (1 - still) * present)
