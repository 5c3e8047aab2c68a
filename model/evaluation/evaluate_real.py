"""Positions forecasters scored on real depth-camera recordings (numpy only), window by window.

The windows of model/data/real_splits.py, one every `WINDOW_STRIDE` ticks, are scored: world MPJPE (mm)
against the recorded (noisy) future, per folder and pooled over all windows, for the model beside
zero-velocity, constant velocity and the mean of the last 5 observed frames.
"""

import logging
from pathlib import Path

import numpy as np

from skelcast.model.data.real_splits import SPLITS, WINDOW_STRIDE, real_windows
from skelcast.model.evaluation.baselines import constant_velocity
from skelcast.model.evaluation.evaluate_positions import POSITIONS_HORIZONS_MS
from skelcast.model.evaluation.protocol import FRAME_MS
from skelcast.model.runtime.contract import HISTORY, POSITIONS_HORIZON

log = logging.getLogger(__name__)

MEAN_FRAMES = 5
REAL_PREDICTORS = ("model", "zero_velocity", "constant_velocity", "mean_5")


def baseline_forecasts(history, horizon=POSITIONS_HORIZON):
    """{name: (n, horizon, 17, 3)} of the baselines that need no model."""
    last = history[:, -1:]
    return {"zero_velocity": np.repeat(last, horizon, axis=1),
            "constant_velocity": constant_velocity(history, horizon),
            "mean_5": np.repeat(history[:, -MEAN_FRAMES:].mean(axis=1, keepdims=True), horizon, axis=1)}


def window_errors(forecasts, future):
    """{name: (n, horizon) mm}: each window's mean per-joint world error at each future tick."""
    return {name: 1000.0 * np.linalg.norm(f - future, axis=-1).mean(axis=-1) for name, f in forecasts.items()}


def _at_horizons(errors):
    """Mean over windows at POSITIONS_HORIZONS_MS, [mm per horizon]."""
    return [float(errors[:, ms // FRAME_MS - 1].mean()) for ms in POSITIONS_HORIZONS_MS]


def score_real(predict, windows_by_source, batch=256):
    """{"sources": {source: {"windows", predictor: [mm per horizon]}}, "pooled": ...} of a predictor
    (history (n, 30, 17, 3) -> (n, >= 10, 17, 3); None scores the baselines only)."""
    per_source, pooled = {}, {}
    for source, windows in windows_by_source.items():
        if not len(windows):
            per_source[source] = {"windows": 0}
            continue
        history, future = windows[:, :HISTORY], windows[:, HISTORY:]
        forecasts = baseline_forecasts(history)
        if predict is not None:
            forecasts["model"] = np.concatenate([np.asarray(predict(history[i:i + batch]))[:, :POSITIONS_HORIZON]
                                                 for i in range(0, len(history), batch)])
        errors = window_errors(forecasts, future)
        per_source[source] = {"windows": len(windows), **{n: _at_horizons(e) for n, e in errors.items()}}
        for name, e in errors.items():
            pooled.setdefault(name, []).append(e)
    result = {"horizons_ms": list(POSITIONS_HORIZONS_MS), "units": "mm", "sources": per_source,
              "pooled": {"windows": sum(s["windows"] for s in per_source.values()),
                         **{n: _at_horizons(np.concatenate(e)) for n, e in pooled.items()}}}
    return result


STILL_WINDOWS = 256  # per folder: the still-pose check repeats one observed pose per window


def pose_checks(model, windows_by_source, batch=256):
    """{source: {...}} of an ONNX positions model (runtime.OnnxForecaster) on the windows' poses, mm:

    - still: each window's last observed pose held for all 30 ticks (a person standing still, seen by a
      noiseless sensor) should be forecast to stay; `still_moved` is the mean per-joint distance of the
      400 ms forecast from that pose and `still_pelvis` the mean pelvis displacement (x forward, y left,
      z up), which shows a drift in a fixed direction;
    - present (files that estimate it): the mean per-joint distance to the next observation of the
      model's present pose and of the raw last observation, and between the two."""
    checks = {}
    for source, windows in windows_by_source.items():
        if not len(windows):
            continue
        picks = windows[np.linspace(0, len(windows) - 1, min(STILL_WINDOWS, len(windows))).astype(int)]
        poses = picks[:, HISTORY - 1]
        still = np.concatenate([model.run(np.repeat(poses[i:i + batch, None], HISTORY, axis=1))["forecast"]
                                for i in range(0, len(poses), batch)])[:, POSITIONS_HORIZON - 1]
        check = {"windows": len(picks),
                 "still_moved": float(1000 * np.linalg.norm(still - poses, axis=-1).mean()),
                 "still_pelvis": (1000 * (still[:, 0] - poses[:, 0]).mean(axis=0)).tolist()}
        if "present" in model.outputs:
            history, following = windows[:, :HISTORY], windows[:, HISTORY]
            present = np.concatenate([model.run(history[i:i + batch])["present"]
                                      for i in range(0, len(history), batch)])
            distance = lambda a, b: float(1000 * np.linalg.norm(a - b, axis=-1).mean())
            check.update(present_to_next=distance(present, following),
                         last_to_next=distance(history[:, -1], following),
                         present_to_last=distance(present, history[:, -1]))
        checks[source] = check
    return checks


def format_pose_checks(checks):
    lines = [("still pose held 30 ticks -> forecast at 400 ms: mean joint movement, mean pelvis movement "
              "(x forward, y left, z up), mm; present pose -> next observation, beside the last observation's")]
    for source, c in checks.items():
        line = (f"  {source:14s} {c['windows']:4d} poses: moved {c['still_moved']:5.1f}, pelvis "
                + " ".join(f"{v:+5.1f}" for v in c["still_pelvis"]))
        if "present_to_next" in c:
            line += (f"; present {c['present_to_next']:5.1f} vs last {c['last_to_next']:5.1f} "
                     f"(present - last {c['present_to_last']:4.1f})")
        lines.append(line)
    return "\n".join(lines)


def format_real_table(result):
    """The result of `score_real` as text: one block per folder and the pooled one, each predictor a row,
    with its ratio to zero-velocity at the last horizon."""
    horizons = result["horizons_ms"]
    lines = [f"{'':24s}" + "".join(f"{ms:>8d}" for ms in horizons) + "   / zero-vel. at 400 ms"]
    for source, scores in [*result["sources"].items(), ("pooled", result["pooled"])]:
        lines.append(f"{source} ({scores['windows']} windows)")
        zero = scores.get("zero_velocity")
        for name in REAL_PREDICTORS:
            if name in scores:
                ratio = f"{scores[name][-1] / zero[-1]:10.2f}" if zero and zero[-1] > 0 else ""
                lines.append(f"  {name:22s}" + "".join(f"{v:8.1f}" for v in scores[name]) + ratio)
    return "\n".join(lines)


def evaluate_real_model(model, root, split="test", sources=None, threads=2):
    """`skelcast evaluate --metric positions --real ROOT`: (result, text) of a positions model file or
    checkpoint (None: the baselines only) on one split of the real recordings."""
    from skelcast.model.evaluation.evaluate import EvaluationError
    from skelcast.model.evaluation.predictors import load_predictor

    if split not in SPLITS:
        raise EvaluationError(f"--split must be one of {', '.join(SPLITS)}, got {split!r}")
    if not Path(root).is_dir():
        raise EvaluationError(f"no real recordings to evaluate: {root} is not a folder (../shared/data/real)")
    windows = real_windows(root, split, sources)
    if not sum(len(w) for w in windows.values()):
        raise EvaluationError(f"no scorable window in the {split} split of {root}")
    predict = load_predictor(model, threads, "positions") if model else None
    result = score_real(predict, windows)
    result.update(model=str(model) if model else None, root=str(root), split=split, stride_ticks=WINDOW_STRIDE)
    text = (f"real recordings {root}, {split} split (world MPJPE, mm, against the recorded future; "
            f"a window every {WINDOW_STRIDE} ticks)\n" + format_real_table(result))
    if hasattr(predict, "run"):  # an ONNX file: the still-pose and present-pose checks
        result["pose_checks"] = pose_checks(predict, windows)
        text += "\n" + format_pose_checks(result["pose_checks"])
    return result, text
