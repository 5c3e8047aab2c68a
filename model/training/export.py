"""Exporting a trained forecaster to a self-contained ONNX file with its metadata (`skelcast export`).

Both representations of model/runtime/contract.py: a positions checkpoint (the node's model) becomes history
[N, 30, 17, 3] -> forecast [N, 10, 17, 3] world metres, with its per-joint error radii (model/evaluation/radius.py)
measured on subject 11 and their coverage on CMU windows; an exp-map checkpoint (the paper's model)
becomes history [N, 30, 99] (and action [N, 15] if label-conditioned) -> forecast [N, 25, 99] raw rows.
`export_checkpoint` is the command: it measures the figures, writes the file and checks it through ONNX. What
changes a written file with onnx alone (its metadata, its precision) is model/training/onnx_files.py.
"""

import hashlib
import json
import subprocess
from pathlib import Path

import numpy as np
import onnx
import torch
from torch.utils.flop_counter import FlopCounterMode

from skelcast.model.data.mocap import H36M_ACTIONS, H36M_VALIDATION_SUBJECT
from skelcast.model.evaluation.evaluate import evaluate, format_table
from skelcast.model.evaluation.evaluate_positions import evaluate_positions, format_positions_table
from skelcast.model.evaluation.predictors import load_predictor, training_seconds
from skelcast.model.evaluation.radius import (
    cmu_windows,
    error_radius,
    joint_errors,
    positions_metadata,
    radius_coverage,
    subject_errors,
)
from skelcast.model.nets.checkpoint import load_checkpoint, load_state, model_from_onnx
from skelcast.model.nets.mocap_or_camera import MocapOrCameraModel
from skelcast.model.runtime.contract import (
    EXPMAP_COLUMNS,
    EXPMAP_HORIZON,
    HISTORY,
    POSITIONS_HORIZON,
    Contract,
    ModelFileError,
)
from skelcast.model.runtime.onnx_forecaster import OnnxForecaster
from skelcast.model.training.lean import lean
from skelcast.model.training.onnx_files import add_metadata, check_windows_for, write_window_radius


class _FixedHorizon(torch.nn.Module):
    def __init__(self, forecaster, horizon):
        super().__init__()
        self.forecaster, self.horizon = forecaster, horizon

    def forward(self, history, action=None):
        if action is None:
            return self.forecaster(history, self.horizon)
        return self.forecaster(history, self.horizon, action)


def git_commit():
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True,
                              cwd=Path(__file__).parent).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def export_onnx(checkpoint, out, validation=None):
    """Write `out` (input history [N, 30, 99], output forecast [N, 25, 99]); returns the metadata."""
    forecaster, state = load_checkpoint(checkpoint)
    config, labelled = state["config"], state["model_config"]["num_labels"] > 0
    examples = {"history": torch.zeros(2, config["data"]["history"], EXPMAP_COLUMNS)}
    if labelled:
        examples["action"] = torch.zeros(2, len(H36M_ACTIONS))
    _save_graph(forecaster, EXPMAP_HORIZON, examples, out)
    contract = Contract("expmap", EXPMAP_HORIZON, history=config["data"]["history"],
                        action_order=tuple(H36M_ACTIONS) if labelled else None)
    metadata = contract.metadata() | {
        "trained_on": "Human3.6M subjects " + ",".join(map(str, config["data"]["train_subjects"]))
                      + " (non-commercial research licence)",
        "training_steps": str(state["step"]),
        "training_seconds": json.dumps(training_seconds(checkpoint, state["step"])),
        "training_config": json.dumps(config),
        "git_commit": git_commit(),
        "validation": json.dumps(validation) if validation is not None else "null",
    }
    add_metadata(out, metadata)
    return metadata


def _save_graph(forecaster, horizon, examples, out, outputs=("forecast",)):
    """`examples`: {input name: example tensor}, batch first (dynamic in the file); `outputs` the output names."""
    batch = torch.export.Dim("batch")
    program = torch.onnx.export(
        _FixedHorizon(forecaster, horizon).eval(), tuple(examples.values()), input_names=list(examples),
        output_names=list(outputs), dynamo=True, dynamic_shapes={name: {0: batch} for name in examples},
        external_data=False)
    program.save(str(out))
    model = onnx.load(str(out))
    _drop_node_metadata(model.graph)
    onnx.save(model, str(out))


def _drop_node_metadata(graph):
    """The exporter's per-node notes (a Python stack trace each: most of a file with branches)."""
    for node in graph.node:
        del node.metadata_props[:]
        for attribute in node.attribute:
            if attribute.type == onnx.AttributeProto.GRAPH:
                _drop_node_metadata(attribute.g)


def export_positions_onnx(checkpoint, out, radius, radius_count, validation, calibration):
    """Write the node's model `out` (history [N, 30, 17, 3] -> forecast [N, 10, 17, 3], world metres).

    `radius` is the (10, 17) error radius from model/evaluation/radius.py; `validation` and `calibration` are the
    figures to carry in the metadata. Returns the metadata.
    """
    forecaster, state = load_checkpoint(checkpoint)
    config = state["config"]
    model_config = state["model_config"]
    _save_graph(forecaster, POSITIONS_HORIZON, {"history": torch.zeros(2, config["data"]["history"], 17, 3)}, out,
                ("forecast", "present") if model_config["denoise"] else ("forecast",))
    metadata = positions_metadata(
        Path(out).stem, radius, radius_count,
        "Human3.6M subjects " + ",".join(map(str, config["data"]["train_subjects"]))
        + " (non-commercial research licence)", takes_missing=model_config["masked"])
    metadata |= {
        "frame_convention": "REP-103 world frame: x forward, y left, z up; any origin and heading (the model "
                            "canonicalises each window inside the graph)",
        "training_steps": str(state["step"]),
        "training_seconds": json.dumps(training_seconds(checkpoint, state["step"])),
        "training_config": json.dumps(config),
        "git_commit": git_commit(),
        "validation": json.dumps(validation),
        "radius_calibration": json.dumps(calibration),
    }
    add_metadata(out, metadata)
    return metadata


def _positions_figures(predict, h36m_root, cmu_root):
    """(radius, windows it was measured on, its coverage, the subject-11 validation) of a positions model."""
    errors = subject_errors(predict, h36m_root, POSITIONS_HORIZON, H36M_VALIDATION_SUBJECT)
    radius = error_radius(errors)
    cmu_errors = joint_errors(predict, cmu_windows(cmu_root, POSITIONS_HORIZON))
    calibration = {"h36m_s11": radius_coverage(errors, radius), "cmu_train": radius_coverage(cmu_errors, radius)}
    return radius, len(errors), calibration, evaluate_positions(predict, h36m_root, H36M_VALIDATION_SUBJECT)


def _positions_report(out, calibration, h36m_root, cmu_root, threads):
    """The printed lines for a written positions file: its table through ONNX, its radius coverage, and its
    per-window radii, which this fits and writes into it."""
    return [format_positions_table(evaluate_positions(OnnxForecaster(out), h36m_root, H36M_VALIDATION_SUBJECT)),
            "radius coverage: " + json.dumps({k: round(v["overall"], 4) for k, v in calibration.items()}),
            str(write_window_radius(out, h36m_root, cmu_root, threads))]


def export_mocap_or_camera(mocap, camera, out, h36m_root, cmu_root, threads):
    """`skelcast export --combine`: write `out`, one graph of two positions model files
    (model/nets/mocap_or_camera.py MocapOrCameraModel), with its figures measured as for a checkpoint.
    Returns (metadata, the text to print)."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    model = MocapOrCameraModel(model_from_onnx(mocap), model_from_onnx(camera)).eval()
    _save_graph(model, POSITIONS_HORIZON, {"history": torch.zeros(2, HISTORY, 17, 3)}, out, ("forecast", "present"))
    radius, count, calibration, validation = _positions_figures(OnnxForecaster(out, threads), h36m_root, cmu_root)
    parts = {role: OnnxForecaster(path).metadata for role, path in (("mocap", mocap), ("camera", camera))}
    metadata = positions_metadata(out.stem, radius, count, " and ".join(
        f"{role}: {m.get('trained_on', 'unknown')}" for role, m in parts.items()), takes_missing=True) | {
        "frame_convention": parts["mocap"].get("frame_convention", ""),
        "combines": json.dumps({role: {"file": Path(path).name, "sha256": sha256(Path(path))}
                                for role, path in (("mocap", mocap), ("camera", camera))}),
        "git_commit": git_commit(),
        "validation": json.dumps(validation["mean"]),
        "radius_calibration": json.dumps(calibration),
    }
    add_metadata(out, metadata)
    lines = _positions_report(out, calibration, h36m_root, cmu_root, threads)
    lines.append(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB) from {mocap} and {camera}")
    return metadata, "\n".join(lines)


LEAN_TOLERANCE_M = 1e-4


def _parts_of(path):
    """The torch model of a positions file: a trained model, or a combined one rebuilt from its two part files
    (next to it, as its `combines` metadata names them, each checked by its sha256)."""
    combines = OnnxForecaster(path).metadata.get("combines")
    if combines is None:
        return model_from_onnx(path)
    parts = {}
    for role, part in json.loads(combines).items():
        part_path = Path(path).parent / part["file"]
        if not part_path.is_file() or sha256(part_path) != part["sha256"]:
            raise ModelFileError(f"{path}: combines {part['file']} (sha256 {part['sha256'][:12]}), not found "
                                 f"beside it as that file")
        parts[role] = model_from_onnx(part_path)
    return MocapOrCameraModel(parts["mocap"], parts["camera"]).eval()


def forecast_cost(model):
    """{part: {"flops_per_window", "weight_bytes"}} of a positions torch model (one part unless combined):
    multiply-adds counted by torch's FlopCounterMode on one window (2 FLOPs each), and the fp32 bytes of its
    weights, all of which a forecast reads."""
    combined = isinstance(model, MocapOrCameraModel)
    parts = {"mocap": model.mocap, "camera": model.camera} if combined else {"model": model}
    cost = {}
    for role, part in parts.items():
        runs = 2 if role == "camera" else 1  # the combined model's camera part forecasts each window mirrored too
        with torch.no_grad(), FlopCounterMode(display=False) as counter:
            part(torch.zeros(runs, HISTORY, 17, 3), POSITIONS_HORIZON)
        cost[role] = {"flops_per_window": int(counter.get_total_flops()),
                      "weight_bytes": int(sum(t.numel() * 4 for t in part.state_dict().values()))}
    return cost


def write_lean(model, out, threads=1, widths=None, roots=None):
    """`skelcast lean`: write `out`, the lean twin (model/training/lean.py) of the positions model file `model`, with its
    metadata and figures (the forecasts are the same to LEAN_TOLERANCE_M, which this checks on
    `lean_check_windows`, else ModelFileError) and its `cost`. Returns (out, the largest difference in metres).

    With `widths` (attention dimensions, MHU context units) the twin is also narrowed to them, chosen on the same
    windows. That is an approximation: the difference is recorded, not held to the tolerance, and the figures
    that depend on the forecasts (subject-11 validation, radii and their coverage, per-window radii) are
    measured again on `roots` (h36m_root, cmu_root), as `skelcast export` measures them."""
    model, out = Path(model), Path(out)
    representation = OnnxForecaster(model).contract().representation
    if representation != "positions":
        raise ModelFileError(f"{model}: a {representation} model; lean folds the node's positions models")
    if widths and roots is None:
        raise ValueError("a narrowed file's figures are measured again: it needs the data roots")
    original = OnnxForecaster(model, threads)
    windows = check_windows_for(original)
    folded = lean(_parts_of(model), widths, torch.from_numpy(windows))
    _save_graph(folded, POSITIONS_HORIZON, {"history": torch.zeros(2, HISTORY, 17, 3)}, out,
                [o for o in original.outputs])
    difference = float(np.abs(OnnxForecaster(out, threads)(windows) - original(windows)).max())
    if not widths and not difference <= LEAN_TOLERANCE_M:
        out.unlink()
        raise ModelFileError(f"{out}: the lean graph forecasts up to {difference:.2e} m from {model.name}'s, more "
                             f"than {LEAN_TOLERANCE_M} m; not written")
    graph = {"lean_of": model.name, "sha256": sha256(model), "max_difference_m": difference,
             "checked_on": f"{len(windows)} demo-clip windows, mocap and camera-like"}
    metadata = dict(original.metadata)
    if widths:
        graph["narrowed"] = {"attention_width": widths[0], "context_width": widths[1],
                             "chosen_on": graph["checked_on"]}
        radius, count, calibration, validation = _positions_figures(OnnxForecaster(out, threads), *roots)
        metadata |= positions_metadata(out.stem, radius, count, metadata.get("trained_on", "unknown"),
                                       takes_missing=original.contract().takes_missing) | {
            "git_commit": git_commit(), "validation": json.dumps(validation["mean"]),
            "radius_calibration": json.dumps(calibration)}
    add_metadata(out, metadata | {"name": out.stem, "graph": json.dumps(graph),
                                   "cost": json.dumps(forecast_cost(folded))})
    if widths:
        write_window_radius(out, *roots, threads)
    return out, difference


def make_lean(model: Path | str, out: Path | str, threads: int = 1, widths: tuple[int, int] | None = None,
              roots: tuple[Path, Path] | None = None) -> str:
    """`skelcast lean`: `write_lean`, and the lines the command prints: how near the forecasts are, and for a
    narrowed file its figures measured again."""
    out, difference = write_lean(model, out, threads, widths, roots)
    lines = [f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB): forecasts within {difference:.1e} m of {model}"]
    if widths:
        metadata = OnnxForecaster(out).metadata
        world = json.loads(metadata["validation"])["world"]["model"]
        coverage = {name: round(c["overall"], 4) for name, c in json.loads(metadata["radius_calibration"]).items()}
        lines.append(f"narrowed to {widths[0]} attention dimensions and {widths[1]} MHU context units; measured "
                     f"again: subject 11 world MPJPE {' / '.join(f'{e:.1f}' for e in world)} mm at 80-400 ms, radius "
                     f"coverage {coverage}, per-window radii refitted")
    return "\n".join(lines)


def sha256(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def export_checkpoint(checkpoint, out, h36m_root, cmu_root, threads):
    """`skelcast export`: write `out` from a trainer checkpoint, with its subject-11 figures measured through
    torch into the metadata and again through the written file for the printed table.

    A positions checkpoint also gets its error radii (subject 11), their coverage on the CMU windows of
    `cmu_root` and its per-window radii (`write_window_radius`). Returns (metadata, the text to print).
    """
    out = Path(out)
    predict = load_predictor(checkpoint, threads)
    out.parent.mkdir(parents=True, exist_ok=True)
    subject = H36M_VALIDATION_SUBJECT
    if load_state(checkpoint)["model_config"]["representation"] == "positions":
        radius, count, calibration, validation = _positions_figures(predict, h36m_root, cmu_root)
        metadata = export_positions_onnx(checkpoint, out, radius, count, validation["mean"], calibration)
        lines = _positions_report(out, calibration, h36m_root, cmu_root, threads)
    else:
        validation = evaluate(predict, h36m_root, subject, labelled=predict.labelled)
        metadata = export_onnx(checkpoint, out, validation)
        exported = load_predictor(out, threads)
        lines = [format_table(evaluate(exported, h36m_root, subject, labelled=exported.labelled))]
    lines.append(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB) after {metadata['training_steps']} steps")
    return metadata, "\n".join(lines)
