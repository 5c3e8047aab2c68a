"""Changes to an exported ONNX model file that need onnx and onnxruntime but not torch: its metadata (the fitted
per-window radii of `skelcast fit-radius`, the whole-body scores of `skelcast fit-safety`) and its precision
(`skelcast quantize`). A plain install with the onnx package runs these without the training stack.
"""

import json
from pathlib import Path

import numpy as np
import onnx

from skelcast.model.data.demo_clip import DEMO_CLIP
from skelcast.model.data.mocap import H36M_VALIDATION_SUBJECT
from skelcast.model.data.recording import load_frames
from skelcast.model.evaluation.radius import RADIUS_PERCENTILE, WindowRadiusFit, fit_window_radius, sensor_histories
from skelcast.model.evaluation.safety import fit_safety_scores, safety_metadata
from skelcast.model.runtime.contract import HISTORY, POSITIONS_HORIZON
from skelcast.model.runtime.onnx_forecaster import OnnxForecaster


def add_metadata(path: Path | str, metadata: dict[str, str]) -> None:
    """Add `metadata` to a file's, replacing entries of the same keys."""
    model = onnx.load(str(path))
    kept = [(p.key, p.value) for p in model.metadata_props if p.key not in metadata]
    del model.metadata_props[:]
    for key, value in kept + list(metadata.items()):
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.save(model, str(path))


def write_window_radius(path: Path | str, h36m_root: Path | str, cmu_root: Path | str | None = None, threads: int = 2,
                        real_root: Path | str | None = None) -> WindowRadiusFit:
    """Fit per-window radii to a positions model file (model/evaluation/radius.py fit_window_radius) and write them into
    its metadata, with what they were fitted on and their checks; returns the WindowRadiusFit."""
    forecaster = OnnxForecaster(path, threads=threads)
    contract = forecaster.contract()
    fit = fit_window_radius(forecaster, contract.radius_m, contract.takes_missing, h36m_root, cmu_root, real_root)
    real = (f" and {fit.real_fit_windows} windows of the real depth-camera recordings' train split "
            "(model/data/real_splits.py), as recorded" if fit.real_fit_windows else "")
    add_metadata(path, {
        "window_radius": fit.window_radius.to_json(),
        "window_radius_definition": f"per-window {RADIUS_PERCENTILE} % radii (model/runtime/window_radius.py) "
                                    f"fitted on {fit.fit_windows} windows of Human3.6M subject "
                                    f"{H36M_VALIDATION_SUBJECT} subaction 1, clean and through the simulated camera "
                                    "(model/data/sensor.py)" + real,
        "window_radius_checks": json.dumps(fit.checks)})
    return fit


def write_safety_scores(path: Path | str, h36m_root: Path | str, threads: int = 2, cmu_root: Path | str | None = None,
                        real_root: Path | str | None = None) -> tuple[dict, np.ndarray]:
    """Measure a positions model file's whole-body calibration scores (model/evaluation/safety.py fit_safety_scores)
    and write them into its metadata; returns ({source: windows}, the sorted scores)."""
    forecaster = OnnxForecaster(path, threads=threads)
    contract = forecaster.contract()
    pools, scores = fit_safety_scores(forecaster, contract.radius_m, contract.window_radius, contract.takes_missing,
                                      h36m_root, cmu_root, real_root)
    add_metadata(path, safety_metadata(pools, scores))
    return pools, scores


PRECISIONS = ("int8", "fp16")


def lower_precision(model: Path | str, out: Path | str, precision: str) -> Path:
    """`skelcast quantize`: write `out`, `model` in a lower precision, its metadata kept, every branch of the graph
    included. "int8": onnxruntime's dynamic quantisation (MatMul weights int8, activations quantised per call);
    "fp16": onnxruntime's float16 conversion, inputs and outputs kept float32. Returns `out`."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if precision == "int8":
        from onnxruntime.quantization import QuantType, quantize_dynamic

        quantize_dynamic(str(model), str(out), weight_type=QuantType.QInt8, extra_options={"EnableSubgraph": True})
        described = "int8 weights (onnxruntime dynamic quantisation)"
    elif precision == "fp16":
        from onnxruntime.transformers.float16 import convert_float_to_float16

        onnx.save(convert_float_to_float16(onnx.load(str(model)), keep_io_types=True), str(out))
        described = "float16 weights and arithmetic (onnxruntime float16 conversion)"
    else:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    add_metadata(out, {"precision": f"{described} of {Path(model).name}"})
    return out


def describe_lowered(model: Path | str, out: Path | str) -> str:
    """The lines `skelcast quantize` prints of `out`, `model` lowered: the sizes, and for a positions model how far a
    forecast moves with the batch it is in."""
    model, out = Path(model), Path(out)
    lines = [f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB, from {model.stat().st_size / 1e6:.1f} MB)"]
    if OnnxForecaster(out).contract().representation == "positions":
        lines.append(f"batch dependence: a demo-clip window's forecast alone and in a batch of 129 differs by up to "
                     f"{batch_dependence(out) * 1e3:.1f} mm (under 0.01 mm for float32: one person's forecast must "
                     "not move with who else is in the tick)")
    return "\n".join(lines)


def lean_check_windows(rng: np.random.Generator) -> np.ndarray:
    """Windows (n, 30, 17, 3) of the demo clip as mocap and through the simulated camera, holes included, in
    one batch: every part of a combined model runs on them, alone and mixed."""
    clip = np.stack([frame.positions for frame in load_frames(DEMO_CLIP)])
    windows = np.stack([clip[i:i + HISTORY + POSITIONS_HORIZON] for i in range(0, len(clip) - 40, 7)])
    return sensor_histories(windows, True, rng)[0]


def check_windows_for(forecaster: OnnxForecaster) -> np.ndarray:
    """`lean_check_windows` (seed 0) that `forecaster` takes: without the holed ones unless it takes missing joints."""
    windows = lean_check_windows(np.random.default_rng(0))
    if not forecaster.contract().takes_missing:
        windows = windows[~np.isnan(windows).any(axis=(1, 2, 3))]
    return windows


def batch_dependence(path: Path | str, threads: int = 1) -> float:
    """The largest change (m) of a positions model's forecast of one `lean_check_windows` window between running it
    alone and in one batch with the others. Rounding only (under 1e-5 m) for a float32 graph; dynamic int8
    quantises each call's activations with one scale for the whole batch, so there one person's forecast moves
    with who else is in the tick."""
    model = OnnxForecaster(path, threads)
    windows = check_windows_for(model)
    alone = np.concatenate([model(windows[i:i + 1]) for i in range(len(windows))])
    return float(np.linalg.norm(model(windows) - alone, axis=-1).max())
