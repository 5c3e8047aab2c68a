"""The node's positions models on the Human3.6M protocol and on CMU (numpy only; no torch import).

On canonical 17-joint world positions (metres) at 25 Hz, MPJPE in mm, world and root-relative, with zero-
and constant-velocity beside the model:
- `evaluate_positions`: the protocol windows of one Human3.6M subject (model/evaluation/protocol.py), optionally
  with noise, through a camera model, or with a short history;
- `evaluate_cmu_positions`: the same scores on CMU windows, the cross-dataset check;
- `format_positions_table`, `markdown_positions_tables`: those dicts as text.
"""

import numpy as np

from skelcast.model.data.mocap import H36M_ACTIONS, cmu_files, cmu_positions, h36m_positions
from skelcast.model.data.sensor import observe
from skelcast.model.evaluation.baselines import constant_velocity
from skelcast.model.evaluation.protocol import (
    SEED,
    actions_with_both_subactions,
    at_horizons,
    protocol_windows,
    zero_velocity,
)
from skelcast.model.runtime.contract import HISTORY, POSITIONS_HORIZON

POSITIONS_HORIZONS_MS = (80, 160, 240, 320, 400)
POSITIONS_WINDOWS = 256
POSITIONS_FRAMES = ("world", "root_relative")
POSITIONS_PREDICTORS = ("model", "zero_velocity", "constant_velocity")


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
            scores[frame][name] = at_horizons(errors, POSITIONS_HORIZONS_MS)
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
    for action, paths in actions_with_both_subactions(h36m_root, subject, actions, result["skipped"]):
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
