"""One graph for either sensor (torch): `MocapOrCameraModel`, two trained positions models of
model/nets/positions.py, and the measures of a window that route it between them. Each bound below is what its
measure was found to be on the data; tests/model/nets/test_mocap_or_camera.py checks them.
"""

import torch
from torch import nn

from skelcast.model.nets.positions import FIT_FRAMES, bone_length_change, fill_missing, observed_joints
from skelcast.model.runtime.contract import POSITIONS_HORIZON
from skelcast.model.runtime.skeleton import MIRRORED_JOINTS

# A mocap system computes joints from a fitted rigid skeleton: over the last FIT_FRAMES frames the
# canonical bones of every Human3.6M subject-11 window change length by under 0.002 mm (std, mean over
# bones), and of every CMU window by under 0.9 mm (the 120 -> 25 Hz resampling's doing; those over
# RIGID_BONES_M blend towards the camera part). A stereo camera's keypoints give 9 mm and more even
# without depth noise (model/data/sensor.py at 0 %; 23 mm at 2 %). Real Kinect trackers smooth their
# joints over time and keep bones steadier than that, yet over 95 % of the windows of ../shared/data/real
# change them by more than CAMERA_BONES_M (tests/model/nets/test_mocap_or_camera.py); on the rest the
# camera part, trained on real recordings too, forecasts better than the mocap part (docs/history.md,
# "Real depth cameras"). Between the two bounds the forecasts are blended.
RIGID_BONES_M, CAMERA_BONES_M = 0.0003, 0.0006


# The camera part's present pose is a denoised estimate, learned on the simulated camera, which reads the
# noise partly from bones changing length. Real Kinect trackers smooth their joints over time yet let bones
# change length, and there that estimate is farther from the next observation than the raw last one
# (docs/history.md, "Real depth cameras"). What tells the two apart is how rough the joint paths are: the
# mean third difference over FIT_FRAMES is under NOISY_PATHS_M in over 95 % of the real windows and over
# it in over 95 % of subject 11's windows through the simulated camera even without depth noise
# (tests/model/nets/test_mocap_or_camera.py). Below SMOOTH_PATHS_M the camera part's forecast starts from
# the last observation, above NOISY_PATHS_M from its present, blended in between.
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
# subject 11's windows and of ../shared/data/real's move under MOVING_JOINTS_M
# (tests/model/nets/test_mocap_or_camera.py).
STILL_JOINTS_M, MOVING_JOINTS_M = 0.00025, 0.0005


def joint_motion(history):
    """(N,) metres per frame: over the last FIT_FRAMES frames of complete world histories (N, T, 17, 3), the
    mean distance a joint moves from one frame to the next."""
    return torch.linalg.vector_norm(torch.diff(history[:, -FIT_FRAMES:], dim=1), dim=-1).mean(dim=(1, 2))


def _runs(order):
    """[(start, stop)] of the contiguous runs of a permutation: the slices whose concatenation reorders by it."""
    runs = [[order[0], order[0] + 1]]
    for index in order[1:]:
        if index == runs[-1][1]:
            runs[-1][1] += 1
        else:
            runs.append([index, index + 1])
    return [tuple(run) for run in runs]


# Slices, not an index tensor: a constant made inside a torch.cond branch does not export.
_MIRRORED_RUNS = _runs(MIRRORED_JOINTS)


# The camera part learned from few real subjects, and it forecasts a window and its mirror image (left and
# right swapped) differently, though a mirrored person is as likely as the person. The mean of its
# forecast of a window and the mirrored forecast of the mirrored window is 2.4 % nearer the real test
# split's future at 400 ms pooled, nearer in four of its five folders (docs/history.md, "Real depth
# cameras: the camera part averaged with its mirror image"). The mocap part is not averaged: on subject 11
# averaging it is 4 % farther at 400 ms, the subjects' own handedness (a phone in the right hand) lost.
def mirrored(positions):
    """(..., 17, 3) world positions mirrored in the x-z plane: y negated, left and right joints swapped. The
    parts are invariant to the window's origin and heading, so any vertical mirror plane gives the same."""
    swapped = torch.cat([positions[..., start:stop, :] for start, stop in _MIRRORED_RUNS], dim=-2)
    return torch.cat([swapped[..., :1], -swapped[..., 1:2], swapped[..., 2:]], dim=-1)


def bone_length_jitter(history):
    """(N,) metres: over the last FIT_FRAMES frames of complete world histories (N, T, 17, 3), the standard
    deviation of each bone's length, averaged over the 16 bones."""
    return bone_length_change(history[:, -FIT_FRAMES:].flatten(2))[:, 1:].mean(dim=-1)


class MocapOrCameraModel(nn.Module):
    """Two trained positions models in one graph (N, 30, 17, 3) -> (forecast, present), for either sensor.

    `mocap` (trained on clean mocap, complete windows) forecasts a window whose joints were all seen and
    whose bones keep their length (`bone_length_jitter` under RIGID_BONES_M); `camera` (masked and
    denoising, trained on camera-like input) one with a joint or frame unseen or bones changing by over
    CAMERA_BONES_M; in between the two forecasts are blended linearly. The camera part's forecast is the
    mean of its forecasts of the window and of its mirror image (`mirrored`), moved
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
            count = history.shape[0]
            forecast, present = self.camera(torch.cat([history, mirrored(history)]), steps,
                                            torch.cat([filled, mirrored(filled)]))
            forecast = (forecast[:count] + mirrored(forecast[count:])) / 2
            present = (present[:count] + mirrored(present[count:])) / 2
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
