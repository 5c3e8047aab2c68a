"""`skelcast evaluate` and `skelcast report`, and the paper's exp-map models on the Human3.6M protocol (numpy
only; no torch import).

The exp-map models, one function per protocol step, on Human3.6M exp-map rows (99 columns) at 25 Hz as
`model.data.load_h36m` returns them, on the windows of model/evaluation/protocol.py:
- `euler_error`: the seed paper's Euler-angle error, per window and frame;
- `mpjpe`: mean per-joint position error in mm, root-relative forward kinematics;
- `evaluate`: both of them and zero-velocity over the actions of one subject, as a JSON-serialisable dict;
- `format_table`, `markdown_tables`: that dict as text.

`evaluate_model` scores a model file or checkpoint as `skelcast evaluate` asks, an exp-map model here and a
positions model by model/evaluation/evaluate_positions.py; `report_tables` puts several results in one table.
"""

import json

import numpy as np

from skelcast.model.data.mocap import H36M_ACTIONS, cmu_files, h36m_path, load_h36m
from skelcast.model.data.sensor import Camera
from skelcast.model.evaluation.evaluate_positions import (
    POSITIONS_WINDOWS,
    evaluate_cmu_positions,
    evaluate_positions,
    format_positions_table,
    markdown_positions_tables,
)
from skelcast.model.evaluation.predictors import load_predictor, training_info
from skelcast.model.evaluation.protocol import (
    HORIZONS_MS,
    actions_with_both_subactions,
    at_horizons,
    protocol_windows,
    zero_velocity,
)
from skelcast.model.runtime.contract import EXPMAP_HORIZON, HISTORY
from skelcast.model.runtime.onnx_forecaster import OnnxForecaster
from skelcast.model.runtime.rate import FPS
from skelcast.model.runtime.rotations import expmap_to_euler_h36m
from skelcast.model.runtime.skeleton import expmap_positions, forward_kinematics

METRICS = ("euler", "mpjpe")


def _euler_columns(rows):
    """(..., 99) exp-map rows -> (..., 99) Euler rows: every joint's triplet converted, columns 0:6 zeroed."""
    euler = np.array(rows, dtype=np.float64)
    lead = euler.shape[:-1]
    euler[..., 3:] = expmap_to_euler_h36m(euler[..., 3:].reshape(lead + (32, 3))).reshape(lead + (96,))
    euler[..., 0:6] = 0.0
    return euler


def euler_error(pred_rows, true_rows):
    """(n, horizon) Euler-angle error of each window and frame (the seed paper's measure).

    Both sides go to Euler angles with columns 0:6 zeroed; per window, only the columns whose ground
    truth has a standard deviation > 1e-4 over the window's target frames are kept; the error of a
    frame is the square root of the sum of squared differences over those columns.
    """
    pred = _euler_columns(pred_rows)
    true = _euler_columns(true_rows)
    kept = np.std(true, axis=1, keepdims=True) > 1e-4  # (n, 1, 99)
    return np.sqrt(np.sum(np.where(kept, pred - true, 0.0) ** 2, axis=-1))


def mpjpe(pred_rows, true_rows):
    """(n, horizon) mean over the 32 joints of the position error in mm, root-relative.

    Forward kinematics with world=False: no global translation or rotation, as the 3D literature reports.
    """
    pred = np.asarray(pred_rows, dtype=np.float64)
    true = np.asarray(true_rows, dtype=np.float64)
    shape = true.shape[:-1]
    pred_joints = forward_kinematics(pred.reshape(-1, pred.shape[-1]), "h36m", world=False)
    true_joints = forward_kinematics(true.reshape(-1, true.shape[-1]), "h36m", world=False)
    distance_mm = 1000.0 * np.linalg.norm(pred_joints - true_joints, axis=-1)
    return distance_mm.mean(axis=-1).reshape(shape)


def joint_speed(last_rows, rows):
    """The mean joint speed (m/s) of exp-map windows (n, T, 99) after their last observed rows (n, 99), over
    windows, frames and joints of the canonical root-relative skeleton: how much motion a forecast keeps (a
    model that slows to a halt tends to 0, zero-velocity is 0)."""
    rows = np.concatenate([np.asarray(last_rows)[:, None], np.asarray(rows)], axis=1).astype(np.float64)
    joints = expmap_positions(rows.reshape(-1, rows.shape[-1])).reshape(*rows.shape[:2], -1, 3)
    return float(np.linalg.norm(np.diff(joints, axis=1), axis=-1).mean() * FPS)


def _predict(predict, history_rows, action=None):
    """Call the model and check its answer: float32 (n, 30, 99) in, (n, >= EXPMAP_HORIZON, 99) out.

    With `action` (a name), a label-conditioned model also gets its one-hot, `action` (n, 15).
    """
    history_rows = history_rows.astype(np.float32)
    if action is None:
        pred = np.asarray(predict(history_rows))
    else:
        pred = np.asarray(predict(history_rows, action=action_one_hot(action, len(history_rows))))
    n = len(history_rows)
    if pred.ndim != 3 or pred.shape[0] != n or pred.shape[1] < EXPMAP_HORIZON or pred.shape[2] != 99:
        raise ValueError(f"predict must return ({n}, >= {EXPMAP_HORIZON}, 99) rows, got {pred.shape}")
    return pred[:, :EXPMAP_HORIZON]


def action_one_hot(action, n):
    """(n, 15) float32 one-hot rows of an action, in the protocol's action order (H36M_ACTIONS)."""
    if action not in H36M_ACTIONS:
        raise ValueError(f"unknown action {action!r}: one of {', '.join(H36M_ACTIONS)}")
    return np.repeat(np.eye(len(H36M_ACTIONS), dtype=np.float32)[[H36M_ACTIONS.index(action)]], n, axis=0)


def evaluate(predict, h36m_root, subject, metric="euler", num_windows=8, actions=H36M_ACTIONS, labelled=False):
    """Evaluate `predict` (or only zero-velocity, when it is None) on one subject's protocol windows.

    `labelled`: `predict(history, action=one_hot)` is told each window's true activity (motion transfer).

    Returns a JSON-serialisable dict:
        {"subject", "metric", "units", "num_windows", "horizons_ms": [...],
         "actions": {action: {"model": [per horizon] or None, "zero_velocity": [per horizon]}},
         "mean": {"model": ..., "zero_velocity": ...}   (plain mean over the evaluated actions),
         "speed_m_s": {"actions": {action: {"model", "truth"}}, "mean": {"model", "truth"}}  (`joint_speed` of
                      the forecast and of the recorded future over the whole horizon; "model" None without one),
         "skipped": [actions missing a subaction]}
    """
    if metric not in METRICS:
        raise ValueError(f"metric must be one of {METRICS}, got {metric!r}")
    error = euler_error if metric == "euler" else mpjpe
    result = {
        "subject": subject, "metric": metric, "units": "rad" if metric == "euler" else "mm",
        "num_windows": num_windows, "horizons_ms": list(HORIZONS_MS),
        "actions": {}, "mean": {"model": None, "zero_velocity": None},
        "speed_m_s": {"actions": {}, "mean": {"model": None, "truth": None}}, "skipped": [],
    }
    for action, paths in actions_with_both_subactions(h36m_root, subject, actions, result["skipped"]):
        history, future = protocol_windows(*(load_h36m(p) for p in paths), num_windows=num_windows)
        predicted = None if predict is None else _predict(predict, history, action if labelled else None)
        result["actions"][action] = {
            "model": None if predicted is None else at_horizons(error(predicted, future)),
            "zero_velocity": at_horizons(error(zero_velocity(history, EXPMAP_HORIZON), future)),
        }
        result["speed_m_s"]["actions"][action] = {
            "model": None if predicted is None else joint_speed(history[:, -1], predicted),
            "truth": joint_speed(history[:, -1], future)}
    evaluated = list(result["actions"].values())
    for key in ("model", "zero_velocity"):
        if evaluated and evaluated[0][key] is not None:
            result["mean"][key] = [float(v) for v in np.mean([a[key] for a in evaluated], axis=0)]
    speeds = list(result["speed_m_s"]["actions"].values())
    for key in ("model", "truth"):
        if speeds and speeds[0][key] is not None:
            result["speed_m_s"]["mean"][key] = float(np.mean([a[key] for a in speeds]))
    return result


def format_table(result):
    """The result of `evaluate` as text: one line per action and predictor, one column per horizon (ms)."""
    decimals = 3 if result["metric"] == "euler" else 1
    rows = [(action, scores) for action, scores in result["actions"].items()] + [("mean", result["mean"])]
    name_width = max(len(action) for action, _ in rows) + 2
    title = f"S{result['subject']}, {result['metric']} ({result['units']}), {result['num_windows']} windows"
    horizons = "".join(f"{ms:>8}" for ms in result["horizons_ms"])
    lines = [title, "action".ljust(name_width) + "predictor".ljust(15) + horizons]
    for action, scores in rows:
        for key, label in (("model", "model"), ("zero_velocity", "zero-velocity")):
            if scores[key] is not None:
                values = "".join(f"{v:>8.{decimals}f}" for v in scores[key])
                lines.append(action.ljust(name_width) + label.ljust(15) + values)
    speed = result.get("speed_m_s", {}).get("mean", {})
    if speed.get("model") is not None:
        lines.append(f"mean joint speed over the {result['horizons_ms'][-1]} ms: model {speed['model']:.3f} m/s, "
                     f"recorded {speed['truth']:.3f} m/s")
    if result["skipped"]:
        lines.append("skipped (a subaction is missing): " + ", ".join(result["skipped"]))
    return "\n".join(lines)


def markdown_tables(named_results, actions, decimals=3):
    """Markdown tables of several `evaluate` results on the same windows: the mean, then each of `actions`.

    `named_results` maps a row label to a result; zero-velocity is taken from the first result (the
    windows are the same for all). A row's cell is bold where it beats zero-velocity.
    """
    first = next(iter(named_results.values()))
    header = "| | " + " | ".join(f"{ms} ms" for ms in first["horizons_ms"]) + " |"
    rule = "|---" * (len(first["horizons_ms"]) + 1) + "|"

    def table(pick):
        baseline = pick(first)["zero_velocity"]
        lines = [header, rule, "| zero-velocity | " + " | ".join(f"{v:.{decimals}f}" for v in baseline) + " |"]
        for label, result in named_results.items():
            values = pick(result)["model"]
            cells = [f"**{v:.{decimals}f}**" if v < z else f"{v:.{decimals}f}" for v, z in zip(values, baseline)]
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
        return "\n".join(lines)

    sections = [f"Mean over {len(first['actions'])} actions\n\n" + table(lambda r: r["mean"])]
    sections += [f"{action}\n\n" + table(lambda r, a=action: r["actions"][a]) for action in actions]
    with_speed = {label: r["speed_m_s"] for label, r in named_results.items()
                  if r.get("speed_m_s", {}).get("mean", {}).get("model") is not None}  # older results lack it
    if with_speed:
        truth = next(iter(with_speed.values()))["mean"]["truth"]
        lines = [(f"Mean joint speed of the {first['horizons_ms'][-1]}-ms forecast "
                 f"(m/s; the recorded future: {truth:.3f})"),
                 "", "| | mean | share of the recorded |", "|---|---|---|"]
        lines += [f"| {label} | {speed['mean']['model']:.3f} | {speed['mean']['model'] / truth:.0%} |"
                  for label, speed in with_speed.items()]
        sections.append("\n".join(lines))
    return "\n\n".join(sections)


MAX_CAMERA_DEPTH_NOISE = 0.2  # 20 % of the distance: far past any stereo camera's specification


class EvaluationError(ValueError):
    """An evaluation that cannot be run or reported as asked; the message says why."""


def evaluate_model(model, h36m_root, subject=11, metric="euler", num_windows=None, noise_m=0.0, cmu_root=None,
                   camera_depth_noise=None, threads=2, seen_frames=HISTORY):
    """`skelcast evaluate`: (result dict, printed text) of a model file or checkpoint (None: the baselines).

    metric "euler" or "mpjpe" runs the Human3.6M protocol on an exp-map model; "positions" scores a
    positions model by MPJPE (`evaluate_positions`), optionally with noise or a camera
    (`Camera.for_evaluation(camera_depth_noise)`) on the observed frames and with CMU windows beside.
    """
    if noise_m < 0:
        raise EvaluationError(f"--noise-m must be >= 0, got {noise_m}")
    if camera_depth_noise is not None and not 0 <= camera_depth_noise <= MAX_CAMERA_DEPTH_NOISE:
        raise EvaluationError(f"--camera must be a depth noise fraction in [0, {MAX_CAMERA_DEPTH_NOISE}], "
                              f"got {camera_depth_noise}")
    if not 2 <= seen_frames <= HISTORY:  # constant-velocity needs two frames
        raise EvaluationError(f"--seen-frames must be in [2, {HISTORY}], got {seen_frames}")
    _require_data(h36m_root, subject, cmu_root)
    predict = load_predictor(model, threads, "positions" if metric == "positions" else None) if model else None
    if seen_frames < HISTORY and isinstance(predict, OnnxForecaster) and not predict.contract().takes_missing:
        raise EvaluationError(f"--seen-frames {seen_frames}: {model} takes complete windows only (its metadata "
                              "does not say missing = 'nan')")
    if metric == "positions":
        camera = None if camera_depth_noise is None else Camera.for_evaluation(camera_depth_noise)
        result = evaluate_positions(predict, h36m_root, subject, num_windows=num_windows or POSITIONS_WINDOWS,
                                    noise_m=noise_m, camera=camera, seen_frames=seen_frames)
        text = format_positions_table(result)
        if cmu_root:
            result["cmu"] = evaluate_cmu_positions(predict, cmu_root, camera=camera)
            text += "\n\n" + format_positions_table(result["cmu"])
    else:
        result = evaluate(predict, h36m_root, subject, metric=metric, num_windows=num_windows or 8,
                          labelled=getattr(predict, "labelled", False))
        text = format_table(result)
    result["model"] = str(model) if model else None
    result["training"] = training_info(model) if model else None
    return result, text


def _require_data(h36m_root, subject, cmu_root):
    """EvaluationError naming where it looked, unless both subactions of some action (and, with `cmu_root`, some
    CMU files) are there: an empty table is no result."""
    if not any(None not in (h36m_path(h36m_root, subject, action, 1), h36m_path(h36m_root, subject, action, 2))
               for action in H36M_ACTIONS):
        raise EvaluationError(f"no Human3.6M data to evaluate: no action of subject {subject} has both subaction "
                              f"files (S{subject}/<action>_1.txt and _2.txt, or .txt.gz) in {h36m_root}; set [data] "
                              "h36m_root or pass --h36m-root")
    if cmu_root is not None and not cmu_files(cmu_root):
        raise EvaluationError(f"no CMU data to evaluate: no <action>/<action>_<n>.txt or .txt.gz file in {cmu_root}")


def report_tables(named_results, actions):
    """`skelcast report`: markdown tables of `evaluate_model` results, which must come from one evaluation."""
    keys = {(r["subject"], r["metric"], r["num_windows"], r.get("noise_m", 0.0),
             json.dumps(r.get("camera"), sort_keys=True), r.get("seen_frames", HISTORY))
            for r in named_results.values()}
    if len(keys) != 1:
        raise EvaluationError(f"results from different evaluations cannot share a table: {sorted(keys)}")
    metric = next(iter(keys))[1]
    if metric == "positions":
        return markdown_positions_tables(named_results, actions)
    return markdown_tables(named_results, actions, decimals=3 if metric == "euler" else 1)
