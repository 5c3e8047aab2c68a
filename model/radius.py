"""Error radii of a positions forecaster: how far each joint's true position may be from its forecast.

The node publishes, per horizon step and joint, the RADIUS_PERCENTILE of the validation error: the
margin a planner inflates its safety envelope by. `radius_coverage` checks it on other windows.
Numpy only.
"""

import numpy as np

from skelcast.model.contract import HISTORY, Contract
from skelcast.model.data import (
    H36M_VALIDATION_SUBJECT,
    cmu_files,
    cmu_positions,
    h36m_positions,
    load_h36m_subjects,
    sliding_windows,
)

RADIUS_PERCENTILE = 95
RADIUS_STRIDE = 5  # frames between validation windows: dense enough, far from the 9,000-window full set


def h36m_windows(h36m_root, subject, horizon, stride=RADIUS_STRIDE):
    """(n, 30 + horizon, 17, 3) sliding windows of one subject's canonical world positions."""
    sequences = load_h36m_subjects(h36m_root, [subject], loader=h36m_positions).values()
    return np.concatenate([sliding_windows(s, HISTORY + horizon, stride) for s in sequences])


def cmu_windows(cmu_root, horizon, stride=RADIUS_STRIDE):
    """The same from every CMU file under `cmu_root`."""
    return np.concatenate([sliding_windows(cmu_positions(p), HISTORY + horizon, stride) for p in cmu_files(cmu_root)])


def joint_errors(predict, windows):
    """(n, horizon, 17) metres between the forecast and the truth of each window."""
    horizon = windows.shape[1] - HISTORY
    predicted = np.asarray(predict(windows[:, :HISTORY].astype(np.float32)))[:, :horizon]
    return np.linalg.norm(predicted - windows[:, HISTORY:], axis=-1)


def subject_errors(predict, h36m_root, horizon, subject=H36M_VALIDATION_SUBJECT):
    """(n, horizon, 17) metres: `joint_errors` on a subject's sliding windows."""
    return joint_errors(predict, h36m_windows(h36m_root, subject, horizon))


def error_radius(errors):
    """(horizon, 17) metres: the RADIUS_PERCENTILE over windows of (n, horizon, 17) errors."""
    return np.percentile(errors, RADIUS_PERCENTILE, axis=0).astype(np.float32)


def radius_coverage(errors, radius):
    """Fraction of (window, step, joint) errors inside `radius`: overall and per horizon step."""
    inside = errors <= radius
    return {"overall": float(inside.mean()), "per_step": [float(v) for v in inside.mean(axis=(0, 2))],
            "windows": len(errors)}


def positions_metadata(name, radius, count, trained_on, takes_missing=False):
    """The ONNX metadata of a positions model: the contract (model/contract.py, which the node checks) with
    `radius` (horizon, 17) metres measured on `count` windows, a name and what it was trained on."""
    contract = Contract("positions", len(radius), radius_m=np.asarray(radius), takes_missing=takes_missing)
    return contract.metadata() | {
        "name": name,
        "radius_definition": f"{RADIUS_PERCENTILE}th percentile of the per-joint error on {count} windows "
                             f"(stride {RADIUS_STRIDE}) of Human3.6M subject {H36M_VALIDATION_SUBJECT}",
        "trained_on": trained_on,
    }
