"""The node's forecaster: the MHU of model/mhu.py on canonical 17-joint world positions (torch).

World metres in, world metres out: `WorldPositionsModel` takes `history` (N, 30, 17, 3) at 25 Hz and
returns the next `steps` frames (N, steps, 17, 3) in the same frame, so a consumer feeds raw positions.
It is the graph model/export.py writes and the node runs (node/forecaster.py's PositionsForecaster).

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
"""

import torch
from skelcast.model.contract import POSITIONS_HORIZON
from skelcast.model.mhu import MHUPredictor, gram_loss, mse_loss
from skelcast.model.skeleton import CANONICAL_JOINTS
from torch import nn

NUM_JOINTS = len(CANONICAL_JOINTS)
PELVIS = CANONICAL_JOINTS.index("pelvis")
LEFT_HIP = CANONICAL_JOINTS.index("left_hip")
RIGHT_HIP = CANONICAL_JOINTS.index("right_hip")
POSE_DIM = NUM_JOINTS * 3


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


class PositionsPredictor(MHUPredictor):
    """Fig. 2's loop over canonical poses (N, T', 51) -> (N, steps, 51), metres; x = standardised [velocity; pose]."""

    def __init__(self, feature_mean, feature_std, embed_dim, hidden_dim, attention_dim):
        super().__init__(2 * POSE_DIM, POSE_DIM, embed_dim, hidden_dim, attention_dim)
        self.register_buffer("feature_mean", torch.as_tensor(feature_mean, dtype=torch.float32))
        self.register_buffer("feature_std", torch.as_tensor(feature_std, dtype=torch.float32))

    def features(self, velocity, pose):
        return (torch.cat([velocity, pose], dim=-1) - self.feature_mean) / self.feature_std

    def observe(self, poses):
        return self.features(poses[:, 1:] - poses[:, :-1], poses[:, 1:])

    def next_frame(self, state, pose):
        velocity = state * self.feature_std[:POSE_DIM] + self.feature_mean[:POSE_DIM]  # the highway's is standardised
        pose = pose + velocity
        return pose, self.features(velocity, pose)


class WorldPositionsModel(nn.Module):
    """World positions (N, 30, 17, 3) -> (N, steps, 17, 3): canonical frame in, predictor, world out."""

    def __init__(self, predictor):
        super().__init__()
        self.predictor = predictor

    def forward(self, history, steps: int = POSITIONS_HORIZON):
        frame = window_frame(history[:, -1])
        canonical = to_window_frame(history, *frame)
        predicted = self.predictor(canonical.flatten(2), steps)
        return from_window_frame(predicted.unflatten(2, (NUM_JOINTS, 3)), *frame)


def canonical_windows(windows, history_len):
    """Whole training windows (N, T, 17, 3) in the canonical frame of their last observed frame."""
    return to_window_frame(windows, *window_frame(windows[:, history_len - 1]))


def feature_stats(canonical):
    """Per-dimension mean and std of [velocity; pose] over canonical windows (N, T, 17, 3)."""
    poses = canonical.flatten(2)
    features = torch.cat([poses[:, 1:] - poses[:, :-1], poses[:, 1:]], dim=-1).reshape(-1, 2 * POSE_DIM)
    return features.mean(dim=0), features.std(dim=0).clamp_min(1e-4)


def positions_loss(predictor, canonical, history_len, mse_weight, gram_weight):
    """Weighted MSE + gram loss of canonical windows (N, history + future, 17, 3), metres."""
    poses = canonical.flatten(2)
    history, target = poses[:, :history_len], poses[:, history_len:]
    predicted = predictor(history, target.shape[1])
    return (mse_weight * mse_loss(predicted, target)
            + gram_weight * gram_loss(predicted, target, history[:, -1]))


def augment(windows, history_len, rng, noise_m, missing_prob, scale_range):
    """Training windows (N, T, 17, 3) as a live driver would deliver them (numpy in, numpy out).

    Body size: each window scaled about its last observed pelvis by a factor in `scale_range`.
    Keypoint noise: Gaussian on the observed frames only, its standard deviation per coordinate drawn
    per window uniformly from [0, noise_m] metres, so clean and noisy inputs are both seen and the
    model can read the noise level from the window's jitter.
    Missing joints: with `missing_prob` per window, one joint (not the pelvis) drops out from a random
    observed frame on and is imputed as the node's track buffer does: carried from its last
    observation and moved with the pelvis.
    """
    windows = windows.copy()
    n = len(windows)
    centre = windows[:, history_len - 1:history_len, PELVIS:PELVIS + 1]
    scale = rng.uniform(*scale_range, size=(n, 1, 1, 1)).astype(windows.dtype)
    windows = centre + scale * (windows - centre)
    sigma = rng.uniform(0.0, noise_m, size=(n, 1, 1, 1))
    windows[:, :history_len] += sigma * rng.standard_normal(size=windows[:, :history_len].shape)
    for i in rng.choice(n, size=rng.binomial(n, missing_prob), replace=False):
        joint, start = rng.integers(1, NUM_JOINTS), rng.integers(1, history_len)
        pelvis = windows[i, start:history_len, PELVIS]
        windows[i, start:history_len, joint] = (windows[i, start - 1, joint]
                                                + pelvis - windows[i, start - 1, PELVIS])
    return windows
