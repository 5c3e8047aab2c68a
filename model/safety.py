"""Whole-body safety sets: per-window radii scaled so that a whole forecast lies inside them with a stated miss rate.

A forecast's body score is its largest normalised error: max over steps k and joints j of |error[k, j]| / r[k, j],
r the model's per-window radius (model/window_radius.py, or the file's `radius_m` table). Every joint at every
step lies inside q r exactly when the body score is at most q, so a planner that keeps clear of the spheres
q r[k, j] keeps clear of the whole person over the whole horizon unless the score exceeds q.

Split conformal prediction (Vovk et al. 2005; Angelopoulos and Bates 2021) chooses q from n body scores of
windows the model and its radius never saw: the ceil((n + 1)(1 - alpha))-th smallest. If the n scores and a
new forecast's are exchangeable, the new score exceeds q with probability at most alpha. With fewer than
(1 - alpha) / alpha scores no finite q has that guarantee (999 for alpha = 0.001).

`fit_safety_scores` measures the scores on Human3.6M subject 11's subaction-2 files (no model is trained on
subject 11, and the per-window radius is fitted on its subaction-1 files, so the score function is fixed before
these windows are seen), as mocap and through the simulated camera, as the per-window radius fit does. The
scores go into the model file's metadata (`skelcast fit-safety`) so that the node can take the quantile at
its own `[safety] miss_rate` and keep it honest online (node/calibration.py BodyCalibration).
"""

import json
import math

import numpy as np

from skelcast.model.contract import HISTORY
from skelcast.model.data import H36M_VALIDATION_SUBJECT
from skelcast.model.radius import forecast_errors, sensor_histories, subaction_windows

CALIBRATION_SUBACTION = 2  # subject 11's files the per-window radius was not fitted on
REPORTED_MISS_RATES = (0.1, 0.01, 0.001)  # the miss-rate / size curve a check prints (issue 29)
SCORE_DECIMALS = 4  # stored scores are rounded up to this: a stored quantile is never below the measured one


def conformal_rank(n, miss_rate):
    """The 1-based rank ceil((n + 1)(1 - miss_rate)) of the split conformal quantile of n scores."""
    return math.ceil(round((n + 1) * (1.0 - miss_rate), 9))  # round: 1000 x 0.999 is 999.0000000000001 in floats


def conformal_quantile(scores, miss_rate):
    """The split conformal quantile of `scores` at level 1 - miss_rate: inf when there are too few for one."""
    scores = np.asarray(scores, dtype=np.float64)
    rank = conformal_rank(len(scores), miss_rate)
    if rank > len(scores):
        return math.inf
    return float(np.partition(scores, rank - 1)[rank - 1])


def min_scores(miss_rate):
    """The fewest scores whose conformal quantile at `miss_rate` is finite."""
    n = max(1, math.floor((1.0 - miss_rate) / miss_rate))  # (n + 1)(1 - a) <= n from here on, up to rounding
    while conformal_rank(n, miss_rate) > n:
        n += 1
    return n


def body_scores(errors, radius):
    """(n,) the largest normalised error of each forecast: errors and radius (n, H, 17) metres."""
    return (np.asarray(errors) / np.maximum(np.asarray(radius), 1e-6)).max(axis=(1, 2))


def fit_safety_scores(predict, radius_table, window_radius, takes_missing, h36m_root, seed=0):
    """(n,) sorted body scores of a positions forecaster on subject 11's calibration windows, each window's
    observed part as a sensor gives it (model/radius.py sensor_histories) and its error against the clean truth;
    normalised by `window_radius` (a WindowRadius) or, when None, by the (H, 17) `radius_table`."""
    windows = subaction_windows(h36m_root, CALIBRATION_SUBACTION, len(radius_table))
    histories, _ = sensor_histories(windows, takes_missing, np.random.default_rng(seed))
    errors = forecast_errors(predict, histories, windows)
    radius = (window_radius(histories) if window_radius is not None
              else np.broadcast_to(radius_table, errors.shape))
    return np.sort(body_scores(errors, radius))


def safety_metadata(scores):
    """The model-file metadata that carries the calibration scores, rounded up, and what they are."""
    rounded = np.ceil(np.asarray(scores) * 10**SCORE_DECIMALS) / 10**SCORE_DECIMALS
    return {"safety_scores": json.dumps([round(float(s), SCORE_DECIMALS) for s in rounded]),
            "safety_definition": f"body scores (max over steps and joints of error / per-window radius) of "
                                 f"{len(scores)} windows of Human3.6M subject {H36M_VALIDATION_SUBJECT}, subaction "
                                 f"{CALIBRATION_SUBACTION}, {HISTORY} ticks observed as mocap and through the "
                                 "simulated camera (model/safety.py)"}


def read_safety_scores(metadata):
    """(n,) float64 calibration scores from a model file's metadata; empty when it has none. ValueError when
    they are not finite non-negative numbers."""
    scores = np.asarray(json.loads(metadata.get("safety_scores", "[]")), dtype=np.float64)
    if scores.ndim != 1 or not np.isfinite(scores).all() or (scores < 0).any():
        raise ValueError("metadata safety_scores must be a list of finite non-negative numbers")
    return scores
