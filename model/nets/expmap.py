"""The paper's representation: raw Human3.6M exp-map rows around the MHU of model/nets/mhu.py (torch).

`ExpmapForecaster` takes raw rows (N, 30, 99) at 25 Hz and returns the next `steps` rows (N, steps, 99): the
column selection and the [-1, 1] scaling are in the graph, so the exported file (model/training/export.py) takes the
standard files' rows as they are. `training_loss` is the exp-map training objective in the normalised space.
"""

import numpy as np
import torch
from torch import nn

from skelcast.model.nets.mhu import gram_loss, mse_loss
from skelcast.model.runtime.contract import EXPMAP_COLUMNS, EXPMAP_HORIZON

# Columns 0:6 are the root's per-frame translation and turn; the evaluation ignores them and they are
# mostly mocap noise for a rotation model, so they are not modelled: the forecast repeats the last
# observed value there. Of the 93 joint columns, those constant in the training data (std <= 1e-4, as the
# protocol's test) are not modelled either.
FIRST_JOINT_COLUMN = 6
CONSTANT_STD = 1e-4


class ExpmapForecaster(nn.Module):
    """Raw exp-map rows in, raw rows out: the column selection and [-1, 1] scaling live in the graph.

    Scaling is x_n = 2 (x - lo) / (hi - lo) - 1 per modelled column (see `normalisation_stats`).
    Selection and placement are 0/1 matrices so the exported graph is matmuls only.
    """

    def __init__(self, predictor, columns, lo, hi, num_columns=EXPMAP_COLUMNS):
        super().__init__()
        self.predictor = predictor
        select = torch.zeros(num_columns, len(columns))
        select[torch.as_tensor(columns), torch.arange(len(columns))] = 1.0
        self.register_buffer("select", select)
        self.register_buffer("keep", 1.0 - select.sum(dim=1))
        self.register_buffer("lo", torch.as_tensor(lo, dtype=torch.float32))
        self.register_buffer("hi", torch.as_tensor(hi, dtype=torch.float32))

    def normalise(self, rows):
        return 2.0 * (rows @ self.select - self.lo) / (self.hi - self.lo) - 1.0

    def denormalise(self, poses):
        return (poses + 1.0) / 2.0 * (self.hi - self.lo) + self.lo

    def forward(self, history, steps: int = EXPMAP_HORIZON, action=None):
        """Raw rows (N, T', 99) -> (N, steps, 99); `action` (N, 15) one-hot for a label-conditioned model."""
        poses = self.normalise(history)
        predicted = self.predictor(poses, steps) if action is None else self.predictor(poses, steps, action)
        return history[:, -1:, :] * self.keep + self.denormalise(predicted) @ self.select.T


def normalisation_stats(sequences, scaling):
    """Modelled columns and the (lo, hi) each maps to -1 and +1.

    "minmax" is the paper's literal [-1, 1] over the training rows; "sigma3" maps mean -+ 3 std to -+1, so
    the few outlier frames (angle wraps, mocap glitches) that stretch a column's range do not shrink its
    ordinary motion: the median normalised per-frame change is 0.003 with minmax.
    """
    rows = np.concatenate(sequences)
    joint = np.arange(FIRST_JOINT_COLUMN, rows.shape[1])
    columns = joint[rows[:, joint].std(axis=0) > CONSTANT_STD]
    if scaling == "minmax":
        return columns, rows[:, columns].min(axis=0), rows[:, columns].max(axis=0)
    mean, spread = rows[:, columns].mean(axis=0), 3.0 * rows[:, columns].std(axis=0)
    return columns, mean - spread, mean + spread


def offset_poses(poses, rng, std, fade_after=None, blend_rows=None):
    """Each window's poses shifted by a constant per column, N(0, std) in normalised units.

    The same motion from another starting pose: S11's posing holds joints outside the training range,
    and a model that learned the future from the absolute pose let them drift (docs/history.md).
    With `fade_after` (the history's length), the shift fades linearly out of the future over `blend_rows`
    rows, as `change_activity`'s gap does: the observed pose's offset from the activity's own is then what a
    forecast leaves behind, not what it keeps (motion transfer: a raised arm comes down when walking starts).
    """
    shift = torch.from_numpy(rng.normal(0.0, std, (len(poses), 1, poses.shape[-1])).astype(np.float32))
    if fade_after is None:
        return poses + shift
    profile = np.ones(poses.shape[1], np.float32)
    profile[fade_after:] = np.clip(1.0 - np.arange(1, poses.shape[1] - fade_after + 1) / blend_rows, 0.0, 1.0)
    return poses + shift * torch.from_numpy(profile)[None, :, None]


# Rows over which a changed activity's future is moved from where the observed one left off to its own
# poses: 0.4 s, about the time Human3.6M's actors take to settle into a new pose.
BLEND_ROWS = 10


def change_activity(windows, others, history_len, blend_rows=BLEND_ROWS):
    """Raw rows (N, history + future, 99): the history of `windows`, then the future of `others` (windows of
    other activities) moved by the gap between the two histories' last rows, the shift fading linearly to
    nothing over `blend_rows` rows. So the first predicted row continues the observed pose with the other
    activity's motion, and by `blend_rows` the future is the other activity's own: what motion transfer
    (model/evaluation/transfer.py) asks of a label model, which windows of a single activity never show it."""
    gap = windows[:, history_len - 1] - others[:, history_len - 1]
    fade = np.clip(1.0 - np.arange(1, windows.shape[1] - history_len + 1) / blend_rows, 0.0, 1.0)
    future = others[:, history_len:] + fade[None, :, None] * gap[:, None]
    return np.concatenate([windows[:, :history_len], future], axis=1).astype(windows.dtype)


SPEED_FLOOR = 1e-3  # normalised units per row: below it a column counts as still (median change: 0.003)


def speed_loss(predicted, target, last_observed):
    """The squared log ratio of the predicted to the true mean |row-to-row change| per window and column,
    from the last observed row on: a forecast that slows to a held pose pays for it even where its positions
    are near the truth's mean (not in the paper: an MSE-trained model regresses to the mean, and feeding its
    forecasts back, as motion transfer does, compounds the slowing)."""
    def speed(rows):
        return torch.diff(torch.cat([last_observed.unsqueeze(1), rows], dim=1), dim=1).abs().mean(dim=1)

    return ((torch.log(speed(predicted) + SPEED_FLOOR) - torch.log(speed(target) + SPEED_FLOOR)) ** 2).mean()


def decode_in_chunks(predictor, history, steps, chunk, labels=None):
    """`steps` normalised poses (N, steps, D) decoded `chunk` at a time, each call observing the last
    len(history) poses, observed or decoded: how motion transfer (model/evaluation/transfer.py) generates past one
    forecast, so a loss on them sees its slowing compound. Gradients flow through the poses fed back."""
    window, decoded = history, []
    for done in range(0, steps, chunk):
        rows = min(chunk, steps - done)
        decoded.append(predictor(window, rows) if labels is None else predictor(window, rows, labels))
        window = torch.cat([window, decoded[-1]], dim=1)[:, -history.shape[1]:]
    return torch.cat(decoded, dim=1)


def training_loss(forecaster, windows, config, rng=None, labels=None):
    """Weighted MSE + gram (+ speed) loss of one batch of raw (N, history + future, 99) windows, normalised space.

    With an `rng`, the poses get the [augment] pose_offset shift (training; validation passes none);
    `labels` (N, 15) one-hot activities, for a label-conditioned model. With [data] future_chunk, the
    future is decoded that many rows at a time (`decode_in_chunks`), else in one call.
    """
    history_len = config["data"]["history"]
    poses = forecaster.normalise(windows)
    if rng is not None and config["augment"]["pose_offset"]:
        fading = config["augment"]["offset_fades"]
        poses = offset_poses(poses, rng, config["augment"]["pose_offset"], history_len if fading else None,
                             config["augment"]["blend_rows"])
    history, target = poses[:, :history_len], poses[:, history_len:]
    predicted = decode_in_chunks(forecaster.predictor, history, target.shape[1],
                                 config["data"]["future_chunk"] or target.shape[1], labels)
    weights = config["loss"]
    loss = torch.zeros(())
    if weights["mse_weight"]:
        loss = loss + weights["mse_weight"] * mse_loss(predicted, target)
    if weights["gram_weight"]:
        loss = loss + weights["gram_weight"] * gram_loss(predicted, target, history[:, -1])
    if weights["speed_weight"]:
        loss = loss + weights["speed_weight"] * speed_loss(predicted, target, history[:, -1])
    return loss
