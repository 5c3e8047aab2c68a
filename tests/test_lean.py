"""The lean graph (model/lean.py) forecasts what its model does, and a combined model runs only the parts it needs."""

import numpy as np
import pytest
import torch

from skelcast.model.checkpoint import ModelConfig, build_model
from skelcast.model.contract import ModelFileError
from skelcast.model.lean import FoldedPredictor, lean
from skelcast.model.positions import MocapOrCameraModel
from skelcast.model.runtime import OnnxForecaster
from skelcast.node.forecaster import PositionsForecaster

WEIGHTS = __import__("pathlib").Path(__file__).resolve().parents[1] / "model" / "weights"


def trained_looking(seed, **config):
    """A small positions model far from its near-identity start, as a trained one is."""
    torch.manual_seed(seed)
    model = build_model(ModelConfig("positions", 24, 20, 16, **config))
    for p in model.parameters():
        p.data.add_(0.05 * torch.randn_like(p))
    return model.eval()


def moving_people(n, seed, rigid):
    """World windows (n, 30, 17, 3): bodies that drift joint by joint, or (rigid) move as one piece."""
    rng = np.random.default_rng(seed)
    body = rng.normal(scale=0.3, size=(n, 1, 17, 3)) + [0.0, 0.0, 1.0]
    steps = rng.normal(scale=0.02, size=(n, 30, 1 if rigid else 17, 3))
    return torch.from_numpy((body + np.cumsum(steps, axis=1)).astype(np.float32))


@pytest.mark.parametrize("config", [{}, {"masked": True, "denoise": True, "present_correction": True}])
def test_the_folded_model_forecasts_as_the_model_it_was_made_from(config):
    model = trained_looking(0, **config)
    windows = moving_people(6, 1, rigid=False)
    if config:
        windows[2, -4:, 9] = float("nan")  # a joint unseen for the last 4 frames
        windows[3, :12] = float("nan")  # a new track
    with torch.no_grad():
        expected, folded = model(windows), lean(model)(windows)
    for a, b in zip(expected if config else [expected], folded if config else [folded]):
        torch.testing.assert_close(b, a, atol=1e-5, rtol=0)


def test_folding_leaves_out_the_layers_it_replaces_and_refuses_an_encoder_context():
    folded = FoldedPredictor(trained_looking(0).predictor)
    names = " ".join(folded.state_dict())
    assert "embedding.second" not in names and "context.key" not in names and "mhu.context_in" not in names
    from skelcast.model.mhu import MotionPredictor

    with pytest.raises(ValueError, match="attention-context"):
        FoldedPredictor(MotionPredictor(6, 8, 8, 8, context="encoder"))


def test_a_combined_model_forecasts_each_window_the_same_in_any_batch():
    combined = MocapOrCameraModel(trained_looking(0), trained_looking(1, masked=True, denoise=True))
    mocap, camera = moving_people(3, 2, rigid=True), moving_people(3, 3, rigid=False)
    with torch.no_grad():
        mixed = combined(torch.cat([mocap, camera]))
        alone = [combined(mocap), combined(camera)]  # one part runs on each of these batches
        parts = combined.mocap(mocap), combined.camera(camera)
    for k in range(2):
        torch.testing.assert_close(torch.cat([alone[0][k], alone[1][k]]), mixed[k])
    torch.testing.assert_close(alone[0][0], parts[0])  # rigid, complete: the mocap part's forecast
    torch.testing.assert_close(alone[1][0], parts[1][0])
    strided = torch.cat([mocap, camera]).permute(0, 1, 3, 2).contiguous().permute(0, 1, 3, 2)  # as numpy may give
    with torch.no_grad():
        torch.testing.assert_close(combined(strided)[0], mixed[0])  # torch.cond wants alike branches


def test_the_shipped_lean_model_forecasts_as_its_reference_and_the_node_takes_it():
    from skelcast.model.export import LEAN_TOLERANCE_M, lean_check_windows

    windows = lean_check_windows(np.random.default_rng(5))
    assert np.isnan(windows).any() and (~np.isnan(windows).any(axis=(1, 2, 3))).any()  # both parts run
    reference = OnnxForecaster(WEIGHTS / "mhu_xyz_adaptive.onnx").run(windows)
    shipped = OnnxForecaster(WEIGHTS / "mhu_xyz_adaptive_lean.onnx").run(windows)
    for name in ("forecast", "present"):
        assert np.abs(shipped[name] - reference[name]).max() < LEAN_TOLERANCE_M
    forecaster = PositionsForecaster(WEIGHTS / "mhu_xyz_adaptive_lean.onnx")
    assert forecaster.takes_missing and forecaster.window_radius is not None
    assert forecaster.name == "mhu_xyz_adaptive_lean"  # what the node's messages and status call it


def test_lean_refuses_a_graph_that_forecasts_otherwise_and_a_combined_file_without_its_parts(tmp_path, monkeypatch):
    import shutil

    from skelcast.model import export

    monkeypatch.setattr(export, "LEAN_TOLERANCE_M", 0.0)
    with pytest.raises(ModelFileError, match="more than 0.0 m; not written"):
        export.write_lean(WEIGHTS / "mhu_xyz.onnx", tmp_path / "lean.onnx")
    assert not (tmp_path / "lean.onnx").exists()
    with pytest.raises(ModelFileError, match="mhu_h36m.onnx: a expmap model; lean folds the node's positions models"):
        export.write_lean(WEIGHTS / "mhu_h36m.onnx", tmp_path / "lean.onnx")
    shutil.copy(WEIGHTS / "mhu_xyz_adaptive.onnx", tmp_path / "alone.onnx")
    with pytest.raises(ModelFileError, match="combines mhu_xyz.onnx .* not found beside it"):
        export.write_lean(tmp_path / "alone.onnx", tmp_path / "lean.onnx")
