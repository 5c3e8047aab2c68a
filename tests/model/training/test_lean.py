"""The lean graph (model/training/lean.py) forecasts what its model does, and a combined model runs only the parts it needs."""

import numpy as np
import pytest
import torch

from skelcast.model.nets.checkpoint import ModelConfig, build_model
from skelcast.model.nets.mocap_or_camera import MocapOrCameraModel, mirrored
from skelcast.model.runtime.contract import ModelFileError
from skelcast.model.runtime.onnx_forecaster import OnnxForecaster
from skelcast.model.training.lean import FoldedPredictor, lean
from skelcast.node.forecaster import PositionsForecaster

WEIGHTS = __import__("pathlib").Path(__file__).resolve().parents[3] / "model" / "weights"
DEFAULT = WEIGHTS / "mhu_xyz_adaptive_real_lean.onnx"  # config.toml's, the lean twin of mhu_xyz_adaptive_real.onnx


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
    from skelcast.model.nets.mhu import MotionPredictor

    with pytest.raises(ValueError, match="attention-context"):
        FoldedPredictor(MotionPredictor(6, 8, 8, 8, context="encoder"))


@pytest.mark.slow
def test_a_combined_model_forecasts_each_window_the_same_in_any_batch():
    combined = MocapOrCameraModel(trained_looking(0), trained_looking(1, masked=True, denoise=True))
    mocap, camera = moving_people(3, 2, rigid=True), moving_people(3, 3, rigid=False)
    with torch.no_grad():
        mixed = combined(torch.cat([mocap, camera]))
        alone = [combined(mocap), combined(camera)]  # one part runs on each of these batches
        parts = combined.mocap(mocap), combined.camera(camera)
        camera_mean = (parts[1][0] + mirrored(combined.camera(mirrored(camera))[0])) / 2  # with its mirror image
    for k in range(2):
        torch.testing.assert_close(torch.cat([alone[0][k], alone[1][k]]), mixed[k])
    torch.testing.assert_close(alone[0][0], parts[0])  # rigid, complete: the mocap part's forecast
    torch.testing.assert_close(alone[1][0], camera_mean)
    strided = torch.cat([mocap, camera]).permute(0, 1, 3, 2).contiguous().permute(0, 1, 3, 2)  # as numpy may give
    with torch.no_grad():
        torch.testing.assert_close(combined(strided)[0], mixed[0])  # torch.cond wants alike branches


@pytest.mark.slow
def test_the_default_lean_model_forecasts_as_its_reference(history_model):
    from skelcast.model.training.export import LEAN_TOLERANCE_M
    from skelcast.model.training.onnx_files import lean_check_windows

    windows = lean_check_windows(np.random.default_rng(5))
    assert np.isnan(windows).any() and (~np.isnan(windows).any(axis=(1, 2, 3))).any()  # both parts run
    reference = OnnxForecaster(history_model("mhu_xyz_adaptive_real.onnx", "72d244b")).run(windows)
    shipped = OnnxForecaster(DEFAULT).run(windows)
    for name in ("forecast", "present"):
        assert np.abs(shipped[name] - reference[name]).max() < LEAN_TOLERANCE_M


def test_the_node_takes_the_default_lean_model_checked_against_its_reference_when_written():
    import json

    from skelcast.model.training.export import LEAN_TOLERANCE_M

    forecaster = PositionsForecaster(DEFAULT)
    assert forecaster.takes_missing and forecaster.window_radius is not None
    assert forecaster.name == "mhu_xyz_adaptive_real_lean"  # what the node's messages and status call it
    graph = json.loads(forecaster.model.metadata["graph"])
    assert graph["lean_of"] == "mhu_xyz_adaptive_real.onnx" and graph["max_difference_m"] < LEAN_TOLERANCE_M


@pytest.mark.slow
def test_lean_refuses_a_graph_that_forecasts_otherwise_and_a_combined_file_without_its_parts(tmp_path, monkeypatch,
                                                                                            camera_model):
    import shutil

    from skelcast.model.training import export

    monkeypatch.setattr(export, "LEAN_TOLERANCE_M", 0.0)
    with pytest.raises(ModelFileError, match="more than 0.0 m; not written"):
        export.write_lean(camera_model, tmp_path / "lean.onnx")
    assert not (tmp_path / "lean.onnx").exists()
    with pytest.raises(ModelFileError, match="mhu_h36m.onnx: a expmap model; lean folds the node's positions models"):
        export.write_lean(WEIGHTS / "mhu_h36m.onnx", tmp_path / "lean.onnx")
    shutil.copy(DEFAULT, tmp_path / "alone.onnx")
    with pytest.raises(ModelFileError, match="combines mhu_xyz.onnx .* not found beside it"):
        export.write_lean(tmp_path / "alone.onnx", tmp_path / "lean.onnx")


def test_narrowing_cuts_what_the_forecast_does_not_use_and_keeps_what_it_does():
    model = trained_looking(0, masked=True, denoise=True)
    torch.manual_seed(0)  # frames far apart, so that attention has something to choose between
    windows = moving_people(8, 4, rigid=False) + 0.5 * torch.randn(8, 30, 17, 3)
    with torch.no_grad():
        p = model.predictor
        p.context.score.weight[:, 3:] = 0.0  # attention dimensions 3.. never change the scores
        p.context.score.weight[:, :3] = torch.tensor([3.0, -2.0, 4.0])  # ... and 0-2 change them much
        p.mhu.context_out.weight[:, 5:] = 0.0  # MHU context units 5.. never reach v
        p.mhu.context_out.weight[:, :5] *= 20.0
        expected = model(windows)
    twin = lean(model, (3, 5), windows)
    assert twin.predictor.widths == (3, 5)
    with torch.no_grad():
        for a, b in zip(expected, twin(windows)):
            torch.testing.assert_close(b, a, atol=1e-4, rtol=0)
        for widths in (2, 5), (3, 3):  # now a dimension the scores use, or a unit v uses, is cut
            assert (lean(model, widths, windows)(windows)[0] - expected[0]).abs().max() > 1e-3
    assert lean(model, (16, 20), windows).predictor.widths == (16, 20)  # the model's own widths: nothing cut
    with pytest.raises(ValueError, match="attention_width must be 1 to 16, the model's, got 17"):
        lean(model, (17, 5), windows)
    with pytest.raises(ValueError, match="context_width must be 1 to 20, the model's, got 0"):
        lean(model, (3, 0), windows)


@pytest.mark.slow
def test_a_combined_model_narrows_its_mocap_part_on_the_windows_seen_whole():
    combined = MocapOrCameraModel(trained_looking(0), trained_looking(1, masked=True, denoise=True))
    windows = torch.cat([moving_people(3, 2, rigid=True), moving_people(3, 3, rigid=False)])
    windows[4, :10] = float("nan")
    twin = lean(combined, (8, 10), windows)
    assert twin.mocap.predictor.widths == twin.camera.predictor.widths == (8, 10)
    with torch.no_grad():
        forecast, _ = twin(windows)
    assert torch.isfinite(forecast).all()


def test_lean_narrow_needs_both_widths_and_names_a_width_out_of_range(tmp_path, caplog, h36m_root, camera_model):
    from skelcast.node.cli import main

    lean_command = ["lean", "--model", str(camera_model), "--out", str(tmp_path / "n.onnx")]
    assert main([*lean_command, "--attention-width", "64"]) == 2
    assert "give both or neither" in caplog.text
    assert main([*lean_command, "--attention-width", "600", "--context-width", "64", "--h36m-root",
                 str(h36m_root)]) == 2
    assert "attention_width must be 1 to 32, the model's, got 600" in caplog.text  # camera_model's width
    assert not (tmp_path / "n.onnx").exists()


@pytest.mark.slow
def test_a_narrowed_file_carries_its_widths_cost_and_figures_measured_again(camera_model, small_mocap, tmp_path):
    import json

    from skelcast.model.training.export import write_lean

    full, _ = write_lean(camera_model, tmp_path / "lean.onnx")
    narrow, difference = write_lean(camera_model, tmp_path / "narrow.onnx", widths=(8, 16), roots=small_mocap)
    full_meta, meta = OnnxForecaster(full).metadata, OnnxForecaster(narrow).metadata
    assert json.loads(meta["graph"])["narrowed"] == {"attention_width": 8, "context_width": 16,
                                                     "chosen_on": json.loads(meta["graph"])["checked_on"]}
    assert json.loads(meta["graph"])["max_difference_m"] == difference > 0.0
    flops = [json.loads(m["cost"])["model"]["flops_per_window"] for m in (full_meta, meta)]
    assert flops[1] < flops[0]
    # The camera_model fixture was exported with a 0.25 m radius everywhere and no figures: measured now.
    assert not np.allclose(OnnxForecaster(narrow).contract().radius_m, 0.25)
    world = json.loads(meta["validation"])["world"]["model"]
    assert len(world) == 5 and all(np.isfinite(world))
    assert set(json.loads(meta["radius_calibration"])) == {"h36m_s11", "cmu_train"}
    assert PositionsForecaster(narrow).window_radius is not None
