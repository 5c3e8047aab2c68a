"""Whole-body safety sets: per-window radii widened so that a whole forecast lies inside them with a stated miss rate.

The body score and the split conformal quantile are defined in model/runtime/conformal.py.

`fit_safety_scores` measures the scores on these windows, each as a sensor would give it:

- Human3.6M subject 11's subaction-2 files (the per-window radius is fitted on its subaction-1 files), as mocap
  and through the simulated camera, as the per-window radius fit sees them, against the clean truth;
- with a CMU root, the CMU files of CMU_CALIBRATION_TAKES, as recorded; the others stay out for checks;
- with a real-recordings root, the train split of the real depth-camera recordings (model/data/real_splits.py),
  as recorded and against their recorded future (what the node itself scores against). The shipped camera part
  trained on this split and the per-window radius was fitted on it, so its errors here are in-sample, smaller
  than on people no model saw; it is in the pool for its sensors' noise and skeletons, which no other source
  has. The checks use the test split.

Subject 11 alone under-covers other people and motions: a one-margin set calibrated on it alone missed 3.6 % of
the forecasts of all 32 CMU train files (running, jumping, basketball) and 0.3 % of the real test split's at a
miss rate of 0.001
(docs/history.md, "Whole-body set: one margin, a floor, and a pooled calibration"). The scores go into the model file's metadata
(`skelcast fit-safety`) so that the node can take the quantile at its own `[safety] miss_rate` and keep it honest
online (node/calibration.py BodyCalibration).
"""

import json
import re

import numpy as np

from skelcast.model.data.mocap import H36M_VALIDATION_SUBJECT, cmu_files
from skelcast.model.evaluation.radius import cmu_windows, forecast_errors, sensor_histories, subaction_windows
from skelcast.model.runtime.conformal import (
    BODY_FLOOR_M,
    SCORE_DECIMALS,
    SCORE_DEFINITION,
    body_scores,
    conformal_quantile,
)
from skelcast.model.runtime.contract import HISTORY

CALIBRATION_SUBACTION = 2  # subject 11's files the per-window radius was not fitted on
CMU_CALIBRATION_TAKES = (1, 2, 3)  # <action>_<n> files calibrated on; a check replays the others
REPORTED_MISS_RATES = (0.1, 0.01, 0.001)  # the miss-rate / size curve a check prints


def cmu_calibration_files(cmu_root):
    """The CMU files of CMU_CALIBRATION_TAKES under `cmu_root`."""
    return [p for p in cmu_files(cmu_root)
            if int(re.search(r"_(\d+)\.txt", p.name)[1]) in CMU_CALIBRATION_TAKES]


def fit_safety_scores(predict, radius_table, window_radius, takes_missing, h36m_root, cmu_root=None, real_root=None,
                      seed=0):
    """({source: windows}, (n,) sorted body scores) of a positions forecaster on the calibration windows (module
    docstring), normalised with `window_radius` (a WindowRadius) or, when None, the (H, 17) `radius_table`."""
    from skelcast.model.data.real_splits import pooled_real_windows

    horizon = len(radius_table)
    windows = subaction_windows(h36m_root, CALIBRATION_SUBACTION, horizon)
    histories, _ = sensor_histories(windows, takes_missing, np.random.default_rng(seed))
    pools = {f"Human3.6M subject {H36M_VALIDATION_SUBJECT}, subaction {CALIBRATION_SUBACTION}": (histories, windows)}
    if cmu_root is not None:
        recorded = cmu_windows(cmu_root, horizon, files=cmu_calibration_files(cmu_root)).astype(np.float32)
        pools[f"CMU takes {', '.join(map(str, CMU_CALIBRATION_TAKES))}"] = (recorded[:, :HISTORY], recorded)
    if real_root is not None:
        recorded = pooled_real_windows(real_root, "train")[:, :HISTORY + horizon]
        pools["real recordings, train split"] = (recorded[:, :HISTORY], recorded)
    scores = []
    for histories, windows in pools.values():
        errors = forecast_errors(predict, histories, windows)
        radius = (window_radius(histories) if window_radius is not None
                  else np.broadcast_to(radius_table, errors.shape))
        scores.append(body_scores(errors, radius))
    return {name: len(w) for name, (_, w) in pools.items()}, np.sort(np.concatenate(scores))


def describe_pools(pools):
    """`{source: windows}` as one line."""
    return "; ".join(f"{count} windows of {name}" for name, count in pools.items())


def safety_metadata(pools, scores):
    """The model-file metadata that carries the calibration scores, rounded up, and what they are."""
    rounded = np.ceil(np.asarray(scores) * 10**SCORE_DECIMALS) / 10**SCORE_DECIMALS
    return {"safety_scores": json.dumps([round(float(s), SCORE_DECIMALS) for s in rounded]),
            "safety_definition": f"body scores ({SCORE_DEFINITION}) of {HISTORY}-tick windows: "
                                 f"{describe_pools(pools)} (model/evaluation/safety.py)"}


def describe_scores(pools, scores: np.ndarray) -> str:
    """The lines `skelcast fit-safety` prints: the scores' windows, and the whole-body scale the node starts from at
    each of REPORTED_MISS_RATES."""
    lines = [f"{len(scores)} body scores (largest error over the per-window radius + {BODY_FLOOR_M:g} m): "
             + describe_pools(pools)]
    lines += [f"  miss rate {miss_rate:g}: whole-body scale {conformal_quantile(scores, miss_rate):.3f} x "
              f"(radius + {BODY_FLOOR_M:g} m)" for miss_rate in REPORTED_MISS_RATES]
    return "\n".join(lines)
