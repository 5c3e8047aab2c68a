"""Whole-body safety sets: per-window radii scaled so that a whole forecast lies inside them with a stated miss rate.

The body score and the split conformal quantile are defined in model/runtime/conformal.py.

`fit_safety_scores` measures the scores on Human3.6M subject 11's subaction-2 files (no model is trained on
subject 11, and the per-window radius is fitted on its subaction-1 files, so the score function is fixed before
these windows are seen), as mocap and through the simulated camera, as the per-window radius fit does. The
scores go into the model file's metadata (`skelcast fit-safety`) so that the node can take the quantile at
its own `[safety] miss_rate` and keep it honest online (node/calibration.py BodyCalibration).
"""

import json

import numpy as np

from skelcast.model.data.mocap import H36M_VALIDATION_SUBJECT
from skelcast.model.evaluation.radius import forecast_errors, sensor_histories, subaction_windows
from skelcast.model.runtime.conformal import SCORE_DECIMALS, body_scores, conformal_quantile
from skelcast.model.runtime.contract import HISTORY

CALIBRATION_SUBACTION = 2  # subject 11's files the per-window radius was not fitted on
REPORTED_MISS_RATES = (0.1, 0.01, 0.001)  # the miss-rate / size curve a check prints


def fit_safety_scores(predict, radius_table, window_radius, takes_missing, h36m_root, seed=0):
    """(n,) sorted body scores of a positions forecaster on subject 11's calibration windows, each window's
    observed part as a sensor gives it (model/evaluation/radius.py sensor_histories) and its error against the clean truth;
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
                                 "simulated camera (model/evaluation/safety.py)"}


def describe_scores(scores: np.ndarray) -> str:
    """The lines `skelcast fit-safety` prints: how many scores, and the whole-body scale the node starts from at each
    of REPORTED_MISS_RATES."""
    lines = [f"{len(scores)} body scores (largest normalised error of a forecast) of subject 11, subaction 2"]
    lines += [f"  miss rate {miss_rate:g}: whole-body scale {conformal_quantile(scores, miss_rate):.3f} x the radius"
              for miss_rate in REPORTED_MISS_RATES]
    return "\n".join(lines)
