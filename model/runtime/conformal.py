"""Conformal safety sets at run time: body scores, the split conformal quantile, the scores a model file carries.

A forecast's body score is its largest normalised error: max over steps k and joints j of
|error[k, j]| / (r[k, j] + BODY_FLOOR_M), r the model's per-window radius. Every joint at every step lies inside
q (r + BODY_FLOOR_M) exactly when the body score is at most q. Split conformal prediction (Vovk et al. 2005;
Angelopoulos and Bates 2021) chooses q from n scores of calibration windows: the ceil((n + 1)(1 - alpha))-th
smallest, whose miss rate on a new window exchangeable with them is at most alpha.

Why the floor: with the error over r alone, the score is heavy-tailed. Its worst forecasts have one joint far off
where r is small (a camera outlier, a dropout, a sudden move at an early step), so at a miss rate of 1e-3 its
quantile was 13 and one scale multiplied every radius by it: sets 120-250 times the ISO 13855 set's volume. With
no r at all (one margin everywhere) the sets are small on the motion they were calibrated on, but they lose the
radius's growth with speed, noise and short histories and under-cover faster motion and other sensors. The floor
keeps both: r still widens the hard windows, and an outlier where r is small no longer sets the scale of all.
docs/history.md ("Whole-body set: one margin, a floor, and a pooled calibration") has the designs compared. How
the shipped scores are measured: model/evaluation/safety.py.
"""

import json
import math

import numpy as np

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


BODY_FLOOR_M = 0.3  # metres added to the per-window radius in a body score (module docstring)
# How a model file's `safety_definition` names this score: scores of another definition are refused, not mixed in.
SCORE_DEFINITION = f"max over steps and joints of the error over the per-window radius + {BODY_FLOOR_M:g} m"


def body_normaliser(radius):
    """(..., H, 17) metres: what a forecast's errors are divided by for its body score, its per-window radius
    plus BODY_FLOOR_M; the whole-body set is q times it."""
    return np.asarray(radius, np.float64) + BODY_FLOOR_M


def body_scores(errors, radius):
    """(n,) the largest normalised error of each forecast: errors and per-window radius (n, H, 17) metres (NaN
    errors: not scored)."""
    return np.nanmax(np.asarray(errors, np.float64) / body_normaliser(radius), axis=(1, 2), initial=0.0)


def read_safety_scores(metadata):
    """(n,) float64 calibration scores from a model file's metadata; empty when it has none. ValueError when
    they are not finite non-negative numbers, or were measured with another score than SCORE_DEFINITION."""
    scores = np.asarray(json.loads(metadata.get("safety_scores", "[]")), dtype=np.float64)
    if scores.ndim != 1 or not np.isfinite(scores).all() or (scores < 0).any():
        raise ValueError("metadata safety_scores must be a list of finite non-negative numbers")
    if len(scores) and SCORE_DEFINITION not in metadata.get("safety_definition", ""):
        raise ValueError(f"metadata safety_scores are not body scores of this node's definition ({SCORE_DEFINITION}): "
                         "`skelcast fit-safety --model FILE` measures them again")
    return scores
