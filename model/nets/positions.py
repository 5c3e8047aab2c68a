"""The node's forecaster: the MHU of model/nets/mhu.py on canonical 17-joint world positions (torch).

World metres in, world metres out: `WorldPositionsModel` takes `history` (N, 30, 17, 3) at 25 Hz and
returns the next `steps` frames (N, steps, 17, 3) in the same frame, so a consumer feeds raw positions.
It is the graph model/training/export.py writes and the node runs (node/forecaster.py's PositionsForecaster);
model/nets/mocap_or_camera.py puts two of them in one graph, and model/training/augment.py makes the training
windows look like a sensor's.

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

import torch
from torch import nn

from skelcast.model.nets.mhu import MHUPredictor, gram_loss, mse_loss
from skelcast.model.runtime.contract import POSITIONS_HORIZON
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
