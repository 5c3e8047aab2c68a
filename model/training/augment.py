"""Training windows made to look like a sensor's, numpy arrays in and out: `augment` for mocap windows,
`mix_real` for the real recordings mixed into a batch (`turn_and_mirror` for more of their few subjects),
`hold_still` for a person standing still.

`augment` and `mix_real` return (observed, clean): the history as the positions model of model/nets/positions.py
is shown it (NaN = unseen) and the truth its loss (`positions_loss`) compares the forecast and the present pose
with.
"""

import numpy as np

from skelcast.model.data.sensor import Camera, observe
from skelcast.model.nets.positions import NUM_JOINTS, PELVIS
from skelcast.model.runtime.contract import HISTORY
from skelcast.model.runtime.skeleton import MIRRORED_JOINTS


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


def turn_and_mirror(windows, history_len, rng, turn_deg, mirror_prob):
    """Windows (N, T, 17, 3) each turned about the vertical (z) through its last observed pelvis by an angle drawn
    uniformly from [-turn_deg, turn_deg], and with `mirror_prob` mirrored (left and right swapped, y negated about
    the pelvis): the same motions by more people facing more ways. Physically possible, unlike a tilt."""
    windows = np.array(windows, dtype=np.float64)
    centre = windows[:, history_len - 1:history_len, PELVIS:PELVIS + 1].copy()
    local = windows - centre
    mirrored = rng.random(len(windows)) < mirror_prob
    local[mirrored] = local[mirrored][:, :, list(MIRRORED_JOINTS)] * np.array([1.0, -1.0, 1.0])
    angle = np.radians(rng.uniform(-turn_deg, turn_deg, len(windows)))[:, None, None]
    x, y = local[..., 0].copy(), local[..., 1].copy()
    local[..., 0], local[..., 1] = np.cos(angle) * x - np.sin(angle) * y, np.sin(angle) * x + np.cos(angle) * y
    return (local + centre).astype(np.float32)


def mix_real(observed, clean, real, share, history_len, rng, short_history_prob, min_history, still_prob=0.0,
             turn_deg=0.0, mirror_prob=0.0):
    """The batch with its first `share` windows replaced by real ones: the recording as observed, its
    recorded future as the truth, and for the present pose the mean of the ticks before, at and after the
    last observed one (the recording's noise averaged down, without the lag of a causal filter). With
    `still_prob` a window is a real pose held throughout instead, itself the truth (`hold_still`); with
    `turn_deg` and `mirror_prob` each is first turned and mirrored (`turn_and_mirror`)."""
    n = round(share * len(observed))
    still = rng.random(n) < still_prob
    picks = real[rng.integers(0, len(real), size=n)]
    if turn_deg or mirror_prob:
        picks = turn_and_mirror(picks, history_len, rng, turn_deg, mirror_prob)
    picks = hold_still(picks, history_len, still)
    truth = picks.copy()
    truth[:, history_len - 1] = picks[:, history_len - 2:history_len + 1].mean(axis=1)
    seen = picks.copy()
    for i in np.flatnonzero(rng.random(n) < short_history_prob):
        seen[i, :history_len - rng.integers(min_history, history_len + 1)] = np.nan
    observed, clean = observed.copy(), clean.copy()
    observed[:n], clean[:n] = seen, truth
    return observed, clean
