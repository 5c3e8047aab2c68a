"""The combined positions model (model/nets/mocap_or_camera.py): which part forecasts which window, the bounds
its routing rests on, and `export --combine`."""

import json

import numpy as np
import pytest
import torch
from conftest import SHIPPED_CONFIG, edit_config

from skelcast.model.data.mocap import h36m_positions
from skelcast.model.nets.mocap_or_camera import (
    CAMERA_BONES_M,
    MOVING_JOINTS_M,
    NOISY_PATHS_M,
    RIGID_BONES_M,
    SMOOTH_PATHS_M,
    STILL_JOINTS_M,
    MocapOrCameraModel,
    bone_length_jitter,
    joint_motion,
    mirrored,
    path_roughness,
)
from skelcast.model.nets.positions import fill_missing, observed_joints
from skelcast.node.forecaster import PositionsForecaster


def tiny_model(seed, **config):
    from skelcast.model.nets.checkpoint import ModelConfig, build_model

    torch.manual_seed(seed)
    return build_model(ModelConfig("positions", 16, 16, 16, **config)).eval()


def mirror_averaged(camera, windows):
    """(forecast, present) the combined model takes from its camera part: the mean of the part's forecast of
    the windows and the mirrored forecast of the mirrored windows."""
    forecast, present = camera(windows)
    twin_forecast, twin_present = camera(mirrored(windows))
    return (forecast + mirrored(twin_forecast)) / 2, (present + mirrored(twin_present)) / 2


@pytest.mark.slow
def test_the_combined_model_forecasts_rigid_complete_windows_with_mocap_and_the_rest_with_camera(h36m_root):
    mocap, camera = tiny_model(0), tiny_model(1, masked=True, denoise=True)
    combined = MocapOrCameraModel(mocap, camera)
    sequence = h36m_positions(h36m_root / "S11" / "walking_1.txt.gz")
    clean = torch.from_numpy(np.stack([sequence[i:i + 30] for i in (0, 200, 400, 600)]).astype(np.float32))
    holed, noisy, between = clean.clone(), clean.clone(), clean.clone()
    holed[1, -3:, 13] = float("nan")  # a wrist unseen for 3 frames
    noisy[2] += 0.02 * torch.randn(noisy[2].shape, generator=torch.Generator().manual_seed(0))
    between[3] += 0.0003 * torch.randn(between[3].shape, generator=torch.Generator().manual_seed(1))
    windows = torch.stack([clean[0], holed[1], noisy[2], between[3]])
    jitter = bone_length_jitter(torch.nan_to_num(windows))
    assert jitter[0] < RIGID_BONES_M and jitter[2] > CAMERA_BONES_M and RIGID_BONES_M < jitter[3] < CAMERA_BONES_M
    with torch.no_grad():
        forecast, present = combined(windows)
        camera_forecast, camera_present = mirror_averaged(camera, windows)
        filled = fill_missing(windows, observed_joints(windows))
        mocap_forecast = mocap(filled)
    torch.testing.assert_close(forecast[0], mocap_forecast[0])  # mocap: rigid bones, every joint seen
    torch.testing.assert_close(present[0], windows[0, -1])
    # a joint unseen, or bones that change length: the camera model, from the observation where the paths are
    # smooth (the next test), else from its present
    assert path_roughness(filled[[1, 3]]).max() < SMOOTH_PATHS_M < NOISY_PATHS_M < path_roughness(filled[[2]])
    from_observation = camera_forecast + (filled[:, -1] - camera_present)[:, None]
    torch.testing.assert_close(forecast[1], from_observation[1])
    torch.testing.assert_close(forecast[2], camera_forecast[2])
    torch.testing.assert_close(present[2], camera_present[2])
    share = (jitter[3] - RIGID_BONES_M) / (CAMERA_BONES_M - RIGID_BONES_M)
    torch.testing.assert_close(forecast[3], share * from_observation[3] + (1 - share) * mocap_forecast[3])


@pytest.mark.slow
def test_combine_writes_one_file_that_takes_missing_joints_with_its_figures(camera_model, small_mocap, tmp_path,
                                                                            capsys):
    from skelcast.model.nets.checkpoint import model_from_onnx
    from skelcast.node.cli import main

    h36m_root, cmu_root = small_mocap  # what export writes is checked here, not its figures
    config = tmp_path / "config.toml"
    config.write_text(edit_config(SHIPPED_CONFIG.read_text(), {"data.cmu_root": str(cmu_root)}))
    out = tmp_path / "combined.onnx"
    # The tiny camera model plays both parts (a masked model forecasts complete windows too): quick to evaluate.
    assert main(["export", "--combine", str(camera_model), str(camera_model), "--out", str(out),
                 "--h36m-root", str(h36m_root), "--config", str(config), "--threads", "1"]) == 0
    assert f"wrote {out}" in capsys.readouterr().out
    combined = PositionsForecaster(out)
    contract = combined.model.contract()
    assert contract.takes_missing and combined.window_radius is not None and combined.estimates_present
    assert set(json.loads(combined.model.metadata["combines"])) == {"mocap", "camera"}
    sequence = h36m_positions(h36m_root / "S11" / "walking_1.txt.gz")
    windows = np.stack([sequence[i:i + 30] for i in (0, 100)]).astype(np.float32)
    np.testing.assert_allclose(combined(windows), PositionsForecaster(camera_model)(windows), atol=1e-4)
    windows[1, -2:, 13] = np.nan
    camera = model_from_onnx(camera_model)
    holed = torch.from_numpy(windows[1:])
    with torch.no_grad():
        forecast, present = mirror_averaged(camera, holed)
    filled = fill_missing(holed, observed_joints(holed))
    expected = (forecast + (filled[:, -1] - present)[:, None]).numpy()  # a smooth walk: from the observation
    np.testing.assert_allclose(combined(windows)[1:], expected, atol=1e-4)
    assert main(["export", "--out", str(out)]) == 2  # neither a checkpoint nor two files to combine


@pytest.mark.slow
def test_the_combined_model_starts_the_camera_forecast_from_the_observation_where_paths_are_smooth(h36m_root):
    mocap, camera = tiny_model(0), tiny_model(1, masked=True, denoise=True)
    combined = MocapOrCameraModel(mocap, camera)
    sequence = h36m_positions(h36m_root / "S11" / "walking_1.txt.gz")
    windows = torch.from_numpy(np.stack([sequence[i:i + 30] for i in (0, 200)]).astype(np.float32))
    windows[1] += 0.02 * torch.randn(windows[1].shape, generator=torch.Generator().manual_seed(0))
    windows[:, -3:, 13] = float("nan")  # a wrist unseen: the camera part for both
    filled = fill_missing(windows, observed_joints(windows))
    roughness = path_roughness(filled)
    assert roughness[0] < SMOOTH_PATHS_M < NOISY_PATHS_M < roughness[1]  # smooth mocap; stereo-like noise
    with torch.no_grad():
        forecast, present = combined(windows)
        camera_forecast, camera_present = mirror_averaged(camera, windows)
    torch.testing.assert_close(present[0], filled[0, -1])
    torch.testing.assert_close(forecast[0], camera_forecast[0] + (filled[0, -1] - camera_present[0]))
    torch.testing.assert_close(forecast[1], camera_forecast[1])
    torch.testing.assert_close(present[1], camera_present[1])


@pytest.mark.slow
def test_the_combined_model_forecasts_a_mirrored_camera_window_as_the_mirrored_forecast(h36m_root):
    camera = tiny_model(1, masked=True, denoise=True)
    combined = MocapOrCameraModel(tiny_model(0), camera)
    sequence = h36m_positions(h36m_root / "S11" / "walking_1.txt.gz")
    windows = torch.from_numpy(np.stack([sequence[i:i + 30] for i in (0, 300)]).astype(np.float32))
    windows[:, -3:, 13] = float("nan")  # a wrist unseen: the camera part
    shift = torch.tensor([0.4, -1.3, 0.0])
    with torch.no_grad():
        forecast, present = combined(windows)
        twin_forecast, twin_present = combined(mirrored(windows))
        # the part alone is not symmetric, and mirroring about y = 0 stands for any vertical plane because
        # the part does not depend on where the window is
        assert (camera(mirrored(windows))[0] - mirrored(camera(windows)[0])).abs().max() > 1e-3
        torch.testing.assert_close(camera(windows + shift)[0], camera(windows)[0] + shift, atol=1e-5, rtol=0)
    torch.testing.assert_close(twin_forecast, mirrored(forecast), atol=1e-5, rtol=0)
    torch.testing.assert_close(twin_present, mirrored(present), atol=1e-5, rtol=0)
    left_wrist, right_wrist = 13, 16
    assert torch.isnan(mirrored(windows)[:, -1, right_wrist]).all() and not torch.isnan(mirrored(windows)[:, -1, left_wrist]).any()


@pytest.mark.slow
def test_the_combined_model_forecasts_a_held_pose_to_stay(h36m_root):
    combined = MocapOrCameraModel(tiny_model(0), tiny_model(1, masked=True, denoise=True))
    walk = torch.from_numpy(h36m_positions(h36m_root / "S11" / "walking_1.txt.gz")[:60].astype(np.float32))
    sequence = walk[:30]
    windows = torch.stack([sequence[-1:].expand(30, 17, 3), sequence, walk[30:]])  # a held pose, two walks
    assert (joint_motion(windows[1:]) > MOVING_JOINTS_M).all()
    with torch.no_grad():
        forecast, present = combined(windows)
        moving = MocapOrCameraModel(combined.mocap, combined.camera)(windows[1:])[0]
    torch.testing.assert_close(forecast[0], sequence[-1:].expand(10, 17, 3))
    torch.testing.assert_close(present[0], sequence[-1])
    torch.testing.assert_close(forecast[1:], moving)
    assert (forecast[1] - sequence[-1]).abs().max() > 0.01  # a walk is forecast to move


@pytest.mark.slow
def test_the_routing_bounds_separate_what_docs_results_says_they_do(h36m_root, real_root):
    """The shares that model/nets/mocap_or_camera.py's routing bounds rest on (docs/history.md, "Real depth cameras")."""
    from skelcast.model.data.real_splits import real_windows
    from skelcast.model.data.sensor import Camera, observe
    s11 = np.concatenate([np.stack([s[i:i + 30] for i in range(0, len(s) - 30, 10)]) for s in (
        h36m_positions(f) for f in sorted((h36m_root / "S11").glob("*_1.txt.gz")))]).astype(np.float32)
    camera = observe(s11, np.random.default_rng(0), Camera.for_evaluation(0.0))
    real = np.concatenate([w[:, :30] for w in real_windows(real_root, "all").values() if len(w)])
    measure = lambda f, windows: f(torch.from_numpy(np.nan_to_num(windows)).float()).numpy()
    assert (measure(path_roughness, camera) > NOISY_PATHS_M).mean() > 0.95  # the simulated camera: noisy paths
    assert (measure(path_roughness, real) < NOISY_PATHS_M).mean() > 0.95  # real trackers: smooth ones
    assert (measure(joint_motion, s11) < MOVING_JOINTS_M).mean() < 0.01  # a held pose is rare in mocap...
    assert (measure(joint_motion, real) < MOVING_JOINTS_M).mean() < 0.01  # ...and on a real tracker
    assert (measure(joint_motion, real) < STILL_JOINTS_M).sum() == 0
    assert (measure(bone_length_jitter, real) > CAMERA_BONES_M).mean() > 0.95  # real windows: the camera part
