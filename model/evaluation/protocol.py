"""The Human3.6M test protocol both evaluations share (numpy only): the seeded windows of an action, the
frames scored and zero-velocity, the baseline every table starts from.

The protocol note (shared/reference/h36m-protocol.md) says where each rule comes from. model/evaluation/evaluate.py
scores the paper's exp-map models on it, model/evaluation/evaluate_positions.py the node's positions models.
"""

import logging

import numpy as np

from skelcast.model.data.mocap import h36m_path
from skelcast.model.runtime.contract import EXPMAP_HORIZON, HISTORY
from skelcast.model.runtime.rate import FPS

log = logging.getLogger(__name__)

FRAME_MS = 1000 // FPS
HORIZONS_MS = (80, 160, 320, 400, 560, 640, 720, 1000)
HORIZON_FRAMES = tuple(ms // FRAME_MS - 1 for ms in HORIZONS_MS)  # (1, 3, 7, 9, 13, 15, 17, 24)

SEED = 1234567890


def protocol_windows(rows_sub1, rows_sub2, num_windows=8, history=HISTORY, horizon=EXPMAP_HORIZON, seed=SEED):
    """The protocol's test windows of one action: (history rows (n, history, 99), future (n, horizon, 99)).

    A fresh RandomState(seed) per call; window i takes subaction (i % 2) + 1 and a start
    r = rng.randint(16, T - 150) in that subaction (T its 25 Hz length), drawn in that order. The observed
    frames are rows r+50-history .. r+49, the ground truth rows r+50 .. r+50+horizon-1.
    """
    rng = np.random.RandomState(seed)
    subactions = (np.asarray(rows_sub1, dtype=np.float32), np.asarray(rows_sub2, dtype=np.float32))
    past, future = [], []
    for i in range(num_windows):
        rows = subactions[i % 2]
        r = rng.randint(16, len(rows) - 150)
        past.append(rows[r + 50 - history:r + 50])
        future.append(rows[r + 50:r + 50 + horizon])
    return np.stack(past), np.stack(future)



def zero_velocity(history_rows, horizon=EXPMAP_HORIZON):
    """(n, horizon, ...): every future frame is the last observed frame (exp-map rows or positions)."""
    history_rows = np.asarray(history_rows)
    return np.repeat(history_rows[:, -1:], horizon, axis=1)


def at_horizons(errors, horizons_ms=HORIZONS_MS):
    """(n, horizon) errors -> the mean over windows at each of `horizons_ms`, as plain floats."""
    mean = errors.mean(axis=0)
    return [float(mean[ms // FRAME_MS - 1]) for ms in horizons_ms]



def actions_with_both_subactions(h36m_root, subject, actions, skipped):
    """(action, [subaction 1 file, subaction 2 file]) of each action that has both; the others are
    logged and appended to `skipped`."""
    for action in actions:
        paths = [h36m_path(h36m_root, subject, action, sub) for sub in (1, 2)]
        if None in paths:
            log.warning("skipping %s of S%s: a subaction file is missing", action, subject)
            skipped.append(action)
            continue
        yield action, paths
