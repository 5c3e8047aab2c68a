"""The Human3.6M motion-forecasting evaluation protocol, for both representations (numpy only; no torch import).

The paper's exp-map models, one function per protocol step (see the protocol note,
shared/reference/h36m-protocol.md), on Human3.6M exp-map rows (99 columns) at 25 Hz as
`model.data.load_h36m` returns them:
- `protocol_windows`: the seeded test windows of one action (both subactions, alternating);
- `euler_error`: the seed paper's Euler-angle error, per window and frame;
- `mpjpe`: mean per-joint position error in mm, root-relative forward kinematics;
- `zero_velocity`: the baseline that repeats the last observed frame;
- `evaluate`: all of the above over the actions of one subject, as a JSON-serialisable dict;
- `format_table`, `markdown_tables`: that dict as text.

The node's positions models, on canonical 17-joint world positions (metres) at 25 Hz:
- `evaluate_positions`: MPJPE in mm, world and root-relative (`position_errors`), on the same protocol
  windows of one subject, with zero- and constant-velocity beside the model;
- `evaluate_cmu_positions`: the same scores on CMU windows, the cross-dataset check;
- `format_positions_table`, `markdown_positions_tables`: those dicts as text.
"""

import json
import logging

import numpy as np

from skelcast.model.data.mocap import H36M_ACTIONS, cmu_files, cmu_positions, h36m_path, h36m_positions, load_h36m
from skelcast.model.data.sensor import Camera, observe
from skelcast.model.evaluation.baselines import constant_velocity
from skelcast.model.evaluation.predictors import load_predictor, training_info
from skelcast.model.runtime.contract import EXPMAP_HORIZON, HISTORY, POSITIONS_HORIZON
from skelcast.model.runtime.onnx_forecaster import OnnxForecaster
from skelcast.model.runtime.rate import FPS
from skelcast.model.runtime.rotations import expmap_to_euler_h36m
from skelcast.model.runtime.skeleton import expmap_positions, forward_kinematics

log = logging.getLogger(__name__)

FRAME_MS = 1000 // FPS
HORIZONS_MS = (80, 160, 320, 400, 560, 640, 720, 1000)
HORIZON_FRAMES = tuple(ms // FRAME_MS - 1 for ms in HORIZONS_MS)  # (1, 3, 7, 9, 13, 15, 17, 24)

SEED = 1234567890
METRICS = ("euler", "mpjpe")

# Positions mode: canonical 17-joint world positions, as the node's model forecasts them.
POSITIONS_HORIZONS_MS = (80, 160, 240, 320, 400)
POSITIONS_WINDOWS = 256
POSITIONS_FRAMES = ("world", "root_relative")
POSITIONS_PREDICTORS = ("model", "zero_velocity", "constant_velocity")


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


def zero_velocity(history_rows, horizon=EXPMAP_HORIZON):
    """(n, horizon, ...): every future frame is the last observed frame (exp-map rows or positions)."""
    history_rows = np.asarray(history_rows)
    return np.repeat(history_rows[:, -1:], horizon, axis=1)


def _at_horizons(errors, horizons_ms=HORIZONS_MS):
    """(n, horizon) errors -> the mean over windows at each of `horizons_ms`, as plain floats."""
    mean = errors.mean(axis=0)
    return [float(mean[ms // FRAME_MS - 1]) for ms in horizons_ms]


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


def _actions_with_both_subactions(h36m_root, subject, actions, skipped):
    """(action, [subaction 1 file, subaction 2 file]) of each action that has both; the others are
    logged and appended to `skipped`."""
    for action in actions:
        paths = [h36m_path(h36m_root, subject, action, sub) for sub in (1, 2)]
        if None in paths:
            log.warning("skipping %s of S%s: a subaction file is missing", action, subject)
            skipped.append(action)
            continue
        yield action, paths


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
    for action, paths in _actions_with_both_subactions(h36m_root, subject, actions, result["skipped"]):
        history, future = protocol_windows(*(load_h36m(p) for p in paths), num_windows=num_windows)
        predicted = None if predict is None else _predict(predict, history, action if labelled else None)
        result["actions"][action] = {
            "model": None if predicted is None else _at_horizons(error(predicted, future)),
            "zero_velocity": _at_horizons(error(zero_velocity(history, EXPMAP_HORIZON), future)),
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


def position_errors(predicted, true):
    """{"world", "root_relative"}: mean per-joint error in mm, (n, frames) each, of (n, frames, 17, 3) metres.

    Root-relative subtracts each frame's own pelvis (joint 0) from both, so it scores the pose alone.
    """
    world = np.linalg.norm(predicted - true, axis=-1)
    local = np.linalg.norm((predicted - predicted[..., :1, :]) - (true - true[..., :1, :]), axis=-1)
    return {"world": 1000.0 * world.mean(axis=-1), "root_relative": 1000.0 * local.mean(axis=-1)}


def score_positions(predict, history, future):
    """{frame: {predictor: [mm per horizon]}} of one set of windows; predict None scores the baselines only."""
    predictions = {"zero_velocity": zero_velocity(history, POSITIONS_HORIZON),
                   "constant_velocity": constant_velocity(history, POSITIONS_HORIZON)}
    if predict is not None:
        predicted = np.asarray(predict(history.astype(np.float32)))
        if (predicted.ndim != 4 or predicted.shape[0] != len(history) or predicted.shape[1] < POSITIONS_HORIZON
                or predicted.shape[2:] != history.shape[2:]):
            raise ValueError(f"predict must return ({len(history)}, >= {POSITIONS_HORIZON}, 17, 3) positions, "
                             f"got {predicted.shape}")
        predictions["model"] = predicted[:, :POSITIONS_HORIZON]
    scores = {frame: {"model": None} for frame in POSITIONS_FRAMES}
    for name, predicted in predictions.items():
        for frame, errors in position_errors(predicted, future).items():
            scores[frame][name] = _at_horizons(errors, POSITIONS_HORIZONS_MS)
    return scores


def _mean_scores(per_group):
    groups = list(per_group.values())
    return {frame: {name: None if not groups or groups[0][frame][name] is None else
                    [float(v) for v in np.mean([g[frame][name] for g in groups], axis=0)]
                    for name in POSITIONS_PREDICTORS} for frame in POSITIONS_FRAMES}


def evaluate_positions(predict, h36m_root, subject, num_windows=POSITIONS_WINDOWS, actions=H36M_ACTIONS,
                       noise_m=0.0, camera=None, seen_frames=HISTORY):
    """MPJPE (mm) of a positions forecaster on one subject's protocol windows, baselines beside it.

    The windows are the protocol's (same seed and starts as the Euler evaluation) on the canonical
    world positions of `model.data.h36m_positions`. `noise_m` > 0 adds Gaussian noise of that standard
    deviation (metres, per coordinate, seeded) to the observed frames given to every predictor; a
    `camera` (model/data/sensor.py) shows them to every predictor as that camera would (seeded). With
    `seen_frames` < HISTORY only the newest that many observed frames were seen (a new track) and the
    earlier ones are NaN, which only a model that takes missing joints accepts. The truth stays clean.
    Returns
        {"subject", "metric": "positions", "units": "mm", "num_windows", "noise_m", "camera", "horizons_ms",
         "actions": {action: {frame: {predictor: [per horizon]}}}, "mean": {frame: {predictor: ...}}, "skipped"}
    with frame in POSITIONS_FRAMES and predictor in POSITIONS_PREDICTORS (model None when predict is None).
    """
    result = {"subject": subject, "metric": "positions", "units": "mm", "num_windows": num_windows,
              "noise_m": noise_m, "camera": vars(camera) if camera else None, "seen_frames": seen_frames,
              "horizons_ms": list(POSITIONS_HORIZONS_MS), "actions": {}, "mean": None, "skipped": []}
    noise, camera_rng = np.random.RandomState(SEED + 1), np.random.default_rng(SEED + 2)
    for action, paths in _actions_with_both_subactions(h36m_root, subject, actions, result["skipped"]):
        history, future = protocol_windows(*(h36m_positions(p) for p in paths), num_windows=num_windows,
                                           horizon=POSITIONS_HORIZON)
        if noise_m:
            history = history + noise.normal(0.0, noise_m, history.shape).astype(np.float32)
        if camera:
            history = observe(history, camera_rng, camera)
        history[:, :HISTORY - seen_frames] = np.nan
        result["actions"][action] = score_positions(predict, history, future)
    result["mean"] = _mean_scores(result["actions"])
    return result


CMU_WINDOWS = 64  # per action


def evaluate_cmu_positions(predict, cmu_root, num_windows=CMU_WINDOWS, camera=None):
    """The positions scores on CMU files, the cross-dataset check: `num_windows` per action folder.

    Window i of an action draws (RandomState(SEED), fresh per action) a file uniformly, then a start
    uniformly among those leaving 30 + 10 frames; `camera` as in `evaluate_positions`. Same dict layout.
    """
    result = {"source": "CMU training files", "metric": "positions", "units": "mm", "num_windows": num_windows,
              "camera": vars(camera) if camera else None, "horizons_ms": list(POSITIONS_HORIZONS_MS),
              "actions": {}, "mean": None, "skipped": []}
    camera_rng = np.random.default_rng(SEED + 2)
    by_action = {}
    for path in cmu_files(cmu_root):
        by_action.setdefault(path.parent.name, []).append(path)
    length = HISTORY + POSITIONS_HORIZON
    for action, paths in sorted(by_action.items()):
        sequences = [s for s in map(cmu_positions, paths) if len(s) >= length]
        if not sequences:
            result["skipped"].append(action)
            continue
        rng = np.random.RandomState(SEED)
        windows = []
        for _ in range(num_windows):
            sequence = sequences[rng.randint(len(sequences))]
            start = rng.randint(len(sequence) - length + 1)
            windows.append(sequence[start:start + length])
        windows = np.stack(windows)
        history = observe(windows[:, :HISTORY], camera_rng, camera) if camera else windows[:, :HISTORY]
        result["actions"][action] = score_positions(predict, history, windows[:, HISTORY:])
    result["mean"] = _mean_scores(result["actions"])
    return result


def format_positions_table(result):
    """The result of `evaluate_positions` (or `evaluate_cmu_positions`) as text, one block per frame."""
    rows = list(result["actions"].items()) + [("mean", result["mean"])]
    name_width = max(len(name) for name, _ in rows) + 2
    horizons = "".join(f"{ms:>8}" for ms in result["horizons_ms"])
    source = result["source"] if "source" in result else f"Human3.6M S{result['subject']}"
    noise = f", observed frames with {result['noise_m'] * 1000:g} mm noise" if result.get("noise_m") else ""
    if result.get("seen_frames", HISTORY) < HISTORY:
        noise += f", only the newest {result['seen_frames']} of {HISTORY} observed frames seen"
    if result.get("camera"):
        noise += (f", seen by a camera at {result['camera']['distance_m']:g} m with "
                  f"{result['camera']['depth_noise'] * 100:g} % depth noise")
    lines = [f"{source}, MPJPE (mm), {result['num_windows']} windows per action{noise}"]
    for frame in POSITIONS_FRAMES:
        lines += ["", f"{frame}:", "action".ljust(name_width) + "predictor".ljust(19) + horizons]
        for name, scores in rows:
            for predictor in POSITIONS_PREDICTORS:
                if scores[frame][predictor] is not None:
                    values = "".join(f"{v:>8.1f}" for v in scores[frame][predictor])
                    lines.append(name.ljust(name_width) + predictor.replace("_", "-").ljust(19) + values)
    if result["skipped"]:
        lines.append("skipped (a subaction is missing): " + ", ".join(result["skipped"]))
    return "\n".join(lines)


def markdown_positions_tables(named_results, actions):
    """Markdown tables of `evaluate_positions` results: per frame, the mean then each of `actions`.

    Rows: zero- and constant-velocity (from the first result), then each named model, with its ratio
    to zero-velocity at 80 and 400 ms; bold where a model beats both baselines.
    """
    first = next(iter(named_results.values()))
    horizons = first["horizons_ms"]
    header = "| | " + " | ".join(f"{ms} ms" for ms in horizons) + " | ratio to zero-velocity, 80 / 400 ms |"
    rule = "|---" * (len(horizons) + 2) + "|"

    def table(pick):
        zero, constant = pick(first)["zero_velocity"], pick(first)["constant_velocity"]
        lines = [header, rule]
        for label, values in (("zero-velocity", zero), ("constant-velocity", constant)):
            lines.append(f"| {label} | " + " | ".join(f"{v:.1f}" for v in values) + " | |")
        for label, result in named_results.items():
            values = pick(result)["model"]
            cells = [f"**{v:.1f}**" if v < min(z, c) else f"{v:.1f}" for v, z, c in zip(values, zero, constant)]
            ratio = f"{values[0] / zero[0]:.2f} / {values[-1] / zero[-1]:.2f}"
            lines.append(f"| {label} | " + " | ".join(cells) + f" | {ratio} |")
        return "\n".join(lines)

    sections = []
    for frame in POSITIONS_FRAMES:
        sections.append(f"{frame}, mean over {len(first['actions'])} actions\n\n"
                        + table(lambda r, f=frame: r["mean"][f]))
        sections += [f"{frame}, {action}\n\n" + table(lambda r, f=frame, a=action: r["actions"][a][f])
                     for action in actions if action in first["actions"]]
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
