"""Error radii of a positions forecaster: how far each joint's true position may be from its forecast.

The node publishes, per horizon step and joint, the RADIUS_PERCENTILE of the validation error: the
margin a planner inflates its safety envelope by. `radius_coverage` checks it on other windows.
Numpy only.
"""

from dataclasses import dataclass

import numpy as np

from skelcast.model.data.mocap import (
    H36M_VALIDATION_SUBJECT,
    cmu_files,
    cmu_positions,
    h36m_positions,
    load_h36m_subjects,
    sliding_windows,
)
from skelcast.model.data.sensor import Camera, observe
from skelcast.model.runtime.contract import HISTORY, Contract
from skelcast.model.runtime.window_radius import FEATURES, SPEED_FLOOR, WindowRadius, window_features

RADIUS_PERCENTILE = 95
RADIUS_STRIDE = 5  # frames between validation windows: dense enough, far from the 9,000-window full set


def h36m_windows(h36m_root, subject, horizon, stride=RADIUS_STRIDE):
    """(n, 30 + horizon, 17, 3) sliding windows of one subject's canonical world positions."""
    sequences = load_h36m_subjects(h36m_root, [subject], loader=h36m_positions).values()
    return np.concatenate([sliding_windows(s, HISTORY + horizon, stride) for s in sequences])


def cmu_windows(cmu_root, horizon, stride=RADIUS_STRIDE, files=None):
    """The same from every CMU file under `cmu_root` (or from `files`)."""
    return np.concatenate([sliding_windows(cmu_positions(p), HISTORY + horizon, stride)
                           for p in (cmu_files(cmu_root) if files is None else files)])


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
    """The ONNX metadata of a positions model: the contract (model/runtime/contract.py, which the node checks) with
    `radius` (horizon, 17) metres measured on `count` windows, a name and what it was trained on."""
    contract = Contract("positions", len(radius), radius_m=np.asarray(radius), takes_missing=takes_missing)
    return contract.metadata() | {
        "name": name,
        "radius_definition": f"{RADIUS_PERCENTILE}th percentile of the per-joint error on {count} windows "
                             f"(stride {RADIUS_STRIDE}) of Human3.6M subject {H36M_VALIDATION_SUBJECT}",
        "trained_on": trained_on,
    }


# --- per-window radii (model/runtime/window_radius.py): fitted and checked on what a sensor gives -----------------

# What the fit and the check show the model, each on an equal share of the windows: mocap as recorded, a
# stereo camera 3 m away (model/data/sensor.py) at 1 and 2 % depth noise, and, for a model that takes missing
# joints, the camera with its dropouts and misses. Such a model also sees SHORT_SHARE of the windows as a
# new track: only the newest MIN_SEEN..30 ticks seen.
CONDITIONS = {"clean": None, "camera 1 %": Camera.for_evaluation(0.01), "camera 2 %": Camera.for_evaluation(0.02),
              "camera, dropouts": Camera()}
SHORT_SHARE, MIN_SEEN = 0.25, 8
STILL_SPEED = 0.1  # m/s: a window whose joints moved slower than this on average shows a person standing still


def sensor_histories(windows, takes_missing, rng):
    """The observed part of clean windows (n, 30 + H, 17, 3) as the node would get it: (histories, condition
    index per window into CONDITIONS)."""
    names = list(CONDITIONS) if takes_missing else [n for n in CONDITIONS if n != "camera, dropouts"]
    condition = rng.permutation(np.arange(len(windows)) % len(names))
    histories = windows[:, :HISTORY].astype(np.float32)
    for index, name in enumerate(names):
        chosen = condition == index
        if CONDITIONS[name] is not None and chosen.any():
            histories[chosen] = observe(windows[chosen, :HISTORY], rng, CONDITIONS[name])
    if takes_missing:
        for n in np.flatnonzero(rng.random(len(windows)) < SHORT_SHARE):
            histories[n, :HISTORY - rng.integers(MIN_SEEN, HISTORY + 1)] = np.nan
    return histories, np.array([list(CONDITIONS).index(names[c]) for c in condition])


def forecast_errors(predict, histories, windows, batch=256):
    """(n, H, 17) metres from the clean truth of `windows` to the forecasts of `histories`."""
    horizon = windows.shape[1] - HISTORY
    forecasts = np.concatenate([np.asarray(predict(histories[i:i + batch]))[:, :horizon]
                                for i in range(0, len(histories), batch)])
    return np.linalg.norm(forecasts - windows[:, HISTORY:], axis=-1)


def subaction_windows(h36m_root, subaction, horizon, subject=H36M_VALIDATION_SUBJECT):
    """`h36m_windows` of one subaction's files only."""
    sequences = load_h36m_subjects(h36m_root, [subject], loader=h36m_positions)
    return np.concatenate([sliding_windows(s, HISTORY + horizon, RADIUS_STRIDE)
                           for (_, _, sub), s in sequences.items() if sub == subaction])


@dataclass(frozen=True)
class WindowRadiusFit:
    """A WindowRadius fitted on subject 11's subaction-1 files and checked on its subaction-2 files and on
    CMU; str() is the report."""

    window_radius: WindowRadius
    model: str
    fit_windows: int
    checks: dict  # test set -> condition -> {"windows", "coverage", "coverage_table", "radius_mm", ...}
    real_fit_windows: int = 0  # windows of the real recordings' train split in the fit

    def __str__(self):
        lines = [(f"model {self.model}: per-window radii fitted on {self.fit_windows} windows of subject "
                  f"{H36M_VALIDATION_SUBJECT}, subaction 1 (every condition, errors against the clean truth)"
                  + (f" and {self.real_fit_windows} of the real recordings' train split (against the recorded "
                     "future)" if self.real_fit_windows else "")),
                 "weights per step (" + ", ".join(FEATURES) + "):"]
        lines += [f"  step {k + 1:2d}: " + " ".join(f"{w:+.3f}" for w in row)
                  for k, row in enumerate(self.window_radius.weight)]
        lines.append("coverage of the 95 % radii (per window | the model's table) and mean radius in mm:")
        for test_set, conditions in self.checks.items():
            for condition, c in conditions.items():
                lines.append(f"  {test_set:<24} {condition:<18} {c['windows']:5d} windows  coverage "
                             f"{100 * c['coverage']:5.1f} | {100 * c['coverage_table']:5.1f} %  radius "
                             f"{c['radius_mm']:6.1f} | {c['radius_table_mm']:6.1f} mm")
        return "\n".join(lines)


def fit_window_radius(predict, radius_table, takes_missing, h36m_root, cmu_root=None, real_root=None, seed=0):
    """Fit per-window radii for a positions forecaster (`predict`, with its contract's `radius_table` and
    `takes_missing`) and check them: a WindowRadiusFit. With `real_root` (model/data/real.py) the train split of
    the real recordings joins the fit, as recorded and scored against its recorded future, and the test
    split is checked."""
    from skelcast.model.data.real_splits import pooled_real_windows

    rng = np.random.default_rng(seed)
    fit_windows = subaction_windows(h36m_root, 1, len(radius_table))
    histories, _ = sensor_histories(fit_windows, takes_missing, rng)
    errors = forecast_errors(predict, histories, fit_windows)
    real_fit = 0
    if real_root is not None:
        recorded = pooled_real_windows(real_root, "train")[:, :HISTORY + len(radius_table)]
        real_fit = len(recorded)
        histories = np.concatenate([histories, recorded[:, :HISTORY]])
        errors = np.concatenate([errors, forecast_errors(predict, recorded[:, :HISTORY], recorded)])
    window_radius = WindowRadius.fit(histories, errors, RADIUS_PERCENTILE)
    test_sets = {f"S{H36M_VALIDATION_SUBJECT} subaction 2": subaction_windows(h36m_root, 2, len(radius_table))}
    if cmu_root is not None:
        test_sets["CMU train"] = cmu_windows(cmu_root, len(radius_table))
    checks = {}
    for test_set, windows in test_sets.items():
        histories, condition = sensor_histories(windows, takes_missing, rng)
        groups = {name: condition == index for index, name in enumerate(CONDITIONS) if (condition == index).any()}
        still = window_features(windows[:, :HISTORY])[:, 0, FEATURES.index("body_speed")] < np.log(
            STILL_SPEED + SPEED_FLOOR)
        groups["clean, standing still"] = (condition == 0) & still
        checks[test_set] = _coverage_checks(predict, histories, windows, window_radius, radius_table, groups)
    if real_root is not None:
        windows = pooled_real_windows(real_root, "test")[:, :HISTORY + len(radius_table)]
        checks["real recordings, test split"] = _coverage_checks(
            predict, windows[:, :HISTORY], windows, window_radius, radius_table, {"as recorded": slice(None)})
    return WindowRadiusFit(window_radius, getattr(predict, "path", "model"), len(fit_windows), checks, real_fit)


def _coverage_checks(predict, histories, windows, window_radius, radius_table, groups):
    """{group: {"windows", "coverage", ...}} of the radii on windows whose observed part is `histories`."""
    errors, radius = forecast_errors(predict, histories, windows), window_radius(histories)
    return {name: {
        "windows": len(errors[chosen]),
        "coverage": float((errors[chosen] <= radius[chosen]).mean()),
        "coverage_table": float((errors[chosen] <= radius_table).mean()),
        "coverage_per_step": (errors[chosen] <= radius[chosen]).mean(axis=(0, 2)).round(4).tolist(),
        "radius_mm": float(1000 * radius[chosen].mean()),
        "radius_table_mm": float(1000 * np.mean(radius_table))} for name, chosen in groups.items()
        if len(errors[chosen])}
