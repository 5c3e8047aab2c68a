"""The node's positions MHU (model/nets/positions.py): canonical frame, invariances, augmentation, training, export."""

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from skelcast.model.data.mocap import h36m_positions
from skelcast.model.evaluation.predictors import load_predictor
from skelcast.model.nets.checkpoint import load_checkpoint
from skelcast.model.nets.positions import (
    LEFT_HIP,
    PELVIS,
    RIGHT_HIP,
    PositionsPredictor,
    WorldPositionsModel,
    fill_missing,
    from_window_frame,
    observed_joints,
    to_window_frame,
    window_frame,
)
from skelcast.model.runtime.skeleton import CANONICAL_PARENTS
from skelcast.model.training.augment import augment
from skelcast.model.training.export import export_positions_onnx
from skelcast.model.training.train import PositionsTrainer
from skelcast.model.training.train_config import load_train_config
from skelcast.node.forecaster import PositionsForecaster

CONFIGS = Path(__file__).resolve().parents[3] / "model" / "configs"


def random_history(n=5, seed=0, frames=30):
    rng = np.random.default_rng(seed)
    body = rng.normal(scale=0.3, size=(n, 1, 17, 3))
    drift = np.cumsum(rng.normal(scale=0.01, size=(n, frames, 17, 3)), axis=1)
    return torch.from_numpy((body + drift + [0.0, 0.0, 1.0]).astype(np.float32))


def small_forecaster(seed=0):
    torch.manual_seed(seed)
    predictor = PositionsPredictor(torch.zeros(102), torch.full((102,), 0.1), 16, 16, 16)
    for p in predictor.parameters():  # a non-trivial model, far from its near-identity start
        p.data.add_(0.1 * torch.randn_like(p))
    return WorldPositionsModel(predictor).eval()



def test_a_fixed_seed_forecast_is_the_recorded_one():
    # A fixed-seed forecast pins the decoding loop the positions and exp-map predictors share.
    torch.manual_seed(0)
    predictor = PositionsPredictor(torch.linspace(-0.01, 0.01, 102), torch.linspace(0.01, 0.1, 102), 8, 8, 8)
    for p in predictor.parameters():
        p.data.add_(0.1 * torch.randn_like(p))
    history = torch.cumsum(0.01 * torch.randn(2, 30, 51), dim=1)
    with torch.no_grad():
        out = predictor.eval()(history, 3)
    expected = [[-0.12675243616104126, -0.1246686726808548, -0.07400186359882355, 0.07187832146883011],
                [0.012254264205694199, -9.22810286283493e-05, 0.05630088970065117, 0.03725219890475273]]
    torch.testing.assert_close(out[:, -1, :4], torch.tensor(expected), rtol=1e-5, atol=1e-6)

def turn_about_z(points, angle, shift):
    c, s = math.cos(angle), math.sin(angle)
    rotation = torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return points @ rotation.T + torch.tensor(shift)


def test_window_frame_puts_the_last_pelvis_at_the_origin_facing_x():
    history = random_history()
    frame = window_frame(history[:, -1])
    canonical = to_window_frame(history, *frame)
    last = canonical[:, -1]
    torch.testing.assert_close(last[:, PELVIS], torch.zeros(5, 3), atol=1e-6, rtol=0)
    hips = last[:, LEFT_HIP] - last[:, RIGHT_HIP]
    torch.testing.assert_close(hips[:, 0], torch.zeros(5), atol=1e-6, rtol=0)  # hip line along +y
    assert (hips[:, 1] > 0).all()
    torch.testing.assert_close(from_window_frame(canonical, *frame), history, atol=1e-6, rtol=0)
    # Distances are kept: it is a rigid motion.
    torch.testing.assert_close(torch.cdist(canonical[0, 0], canonical[0, 0]),
                               torch.cdist(history[0, 0], history[0, 0]), atol=1e-5, rtol=0)


@pytest.mark.parametrize("angle,shift", [(0.7, [2.0, -1.0, 0.0]), (-2.5, [0.0, 3.0, 0.2]), (math.pi, [0, 0, 0])])
def test_forecast_moves_with_the_person(angle, shift):
    forecaster, history = small_forecaster(), random_history()
    with torch.no_grad():
        forecast = forecaster(history, 10)
        moved = forecaster(turn_about_z(history, angle, shift), 10)
    assert forecast.shape == (5, 10, 17, 3)
    assert (forecast - history[:, -1:]).abs().max() > 0.05  # it does forecast something
    torch.testing.assert_close(moved, turn_about_z(forecast, angle, shift), atol=1e-4, rtol=1e-4)


def test_augment_scales_adds_noise_and_imputes_like_the_node():
    rng = np.random.default_rng(3)
    windows = random_history(n=40, seed=1, frames=40).numpy()
    out, clean = augment(windows, 30, np.random.default_rng(5), noise_m=0.0, missing_prob=0.0, scale_range=(2.0, 2.0))
    centre = windows[:, 29:30, PELVIS:PELVIS + 1]
    np.testing.assert_allclose(out, centre + 2.0 * (windows - centre), rtol=0, atol=1e-5)
    np.testing.assert_array_equal(out, clean)
    noisy, clean = augment(windows, 30, rng, noise_m=0.01, missing_prob=0.0, scale_range=(1.0, 1.0))
    np.testing.assert_allclose(clean, windows, rtol=0, atol=1e-6)
    per_window = (noisy[:, :30] - windows[:, :30]).std(axis=(1, 2, 3))  # each window's own noise level
    assert per_window.max() < 0.0105 and per_window.min() < 0.003 and per_window.max() > 0.007
    np.testing.assert_allclose(noisy[:, 30:], windows[:, 30:], rtol=0, atol=1e-6)  # the targets stay clean
    dropped, _ = augment(windows, 30, rng, noise_m=0.0, missing_prob=1.0, scale_range=(1.0, 1.0))
    changed = np.abs(dropped - windows).max(axis=(1, 3)) > 1e-6  # (window, joint)
    assert (changed.sum(axis=1) == 1).all() and not changed[:, PELVIS].any()
    for i in range(len(windows)):
        joint = np.flatnonzero(changed[i])[0]
        moved = np.abs(dropped[i, :, joint] - windows[i, :, joint]).max(axis=1) > 1e-6
        start = np.flatnonzero(moved)[0]
        offset = dropped[i, start:30, joint] - dropped[i, start:30, PELVIS]
        np.testing.assert_allclose(offset, np.broadcast_to(offset[0], offset.shape), rtol=0, atol=1e-5)  # rides the pelvis
        np.testing.assert_allclose(offset[0], windows[i, start - 1, joint] - windows[i, start - 1, PELVIS], rtol=0, atol=1e-5)


def small_config(h36m_root, **train):
    config = load_train_config(CONFIGS / "mhu_xyz.toml")
    config["data"]["h36m_root"] = h36m_root
    config["data"]["train_subjects"] = [1]
    config["model"].update(embed_dim=32, hidden_dim=32, attention_dim=32)
    config["train"].update(batch_size=16, validate_every=10_000, checkpoint_every=5, threads=1, **train)
    return config


def test_shipped_positions_config_loads():
    config = load_train_config(CONFIGS / "mhu_xyz.toml")
    assert config["model"]["representation"] == "positions" and config["augment"]["noise_m"] == 0.01
    assert config["data"]["train_subjects"] == [1, 6, 7, 8, 9] and config["data"]["validation_subject"] == 11


@pytest.mark.slow
def test_a_few_steps_lower_the_positions_loss_on_real_data(h36m_root, tmp_path):
    trainer = PositionsTrainer(small_config(h36m_root, learning_rate=0.003), tmp_path / "run")
    rng = np.random.default_rng(7)
    fixed = np.stack([s[i:i + 40] for s in trainer.sequences[:8] for i in rng.integers(0, len(s) - 40, 8)])
    augmentation = {"noise_m": 0.0, "missing_prob": 0.0, "scale_min": 1.0, "scale_max": 1.0, "camera_prob": 0.0,
                    "short_history_prob": 0.0, "min_history": 30, "clean_prob": 0.0, "still_prob": 0.0}

    def fixed_loss():
        saved = trainer.config["augment"]
        trainer.config["augment"] = augmentation
        with torch.no_grad():
            loss = trainer.batch_loss(fixed, None).item()  # the positions model ignores the sequence
        trainer.config["augment"] = saved
        return loss

    before = fixed_loss()
    for _ in range(40):
        trainer.train_step()
    assert fixed_loss() < 0.9 * before


@pytest.mark.slow
def test_positions_resume_continues_exactly(h36m_root, straight_and_resumed):
    straight, second = straight_and_resumed(PositionsTrainer, small_config(h36m_root), stop=5, total=10)
    for a, b in zip(straight.forecaster.state_dict().values(), second.forecaster.state_dict().values()):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


@pytest.mark.slow
def test_positions_export_matches_torch_and_the_node_accepts_it(h36m_root, tmp_path):
    trainer = PositionsTrainer(small_config(h36m_root), tmp_path / "run")
    trainer.run(steps=5)
    out = tmp_path / "mhu_xyz.onnx"
    radius = np.full((10, 17), 0.25, dtype=np.float32)
    calibration = {"h36m_s11": {"overall": 0.95}}
    metadata = export_positions_onnx(trainer.checkpoint_path, out, radius, 123, {"world": [1.0]}, calibration)
    node_model = PositionsForecaster(out)
    forecaster, _ = load_checkpoint(trainer.checkpoint_path)
    windows = np.stack([s[200:230] for s in trainer.sequences[:7]])  # world positions, N = 7
    windows = turn_about_z(torch.from_numpy(windows), 1.0, [3.0, -2.0, 0.0]).numpy()
    with torch.no_grad():
        expected = forecaster(torch.from_numpy(windows)).numpy()
    got = node_model(windows)
    assert got.shape == (7, 10, 17, 3) and got.dtype == np.float32
    # evaluate and export take a checkpoint through load_predictor, which once passed positions models an action
    np.testing.assert_array_equal(load_predictor(trainer.checkpoint_path, threads=1)(windows), expected)
    assert np.abs(got - expected).max() < 1e-4
    np.testing.assert_array_equal(node_model.radius, radius)
    meta = node_model.model.metadata
    for key in ("frame_convention", "training_config", "git_commit", "validation", "radius_calibration", "units"):
        assert meta[key] == metadata[key]
    assert json.loads(meta["radius_calibration"]) == calibration
    assert meta["units"] == "m" and json.loads(meta["training_config"])["model"]["representation"] == "positions"


MOCAP_PART = ("mhu_xyz.onnx", "3bef618")  # the default's mocap part, in the git history


@pytest.mark.slow
def test_the_mocap_part_reproduces_its_recorded_figures(h36m_root, history_model):
    from skelcast.model.evaluation.evaluate_positions import evaluate_positions

    model = PositionsForecaster(history_model(*MOCAP_PART))
    meta = model.model.metadata
    recorded = json.loads(meta["validation"])  # measured with the torch checkpoint at export
    result = evaluate_positions(model, h36m_root, 11)
    for frame in ("world", "root_relative"):
        np.testing.assert_allclose(result["mean"][frame]["model"], recorded[frame]["model"], atol=0.05)
        assert all(m < z for m, z in zip(result["mean"][frame]["model"], result["mean"][frame]["zero_velocity"]))
    assert model.horizon == 10 and (model.radius > 0).all()
    assert np.all(np.diff(model.radius[:, PELVIS]) > 0)  # the further ahead, the wider
    assert abs(json.loads(meta["radius_calibration"])["h36m_s11"]["overall"] - 0.95) < 0.005
    assert json.loads(meta["training_config"])["model"]["representation"] == "positions"


def test_a_bad_representation_is_named(tmp_path):
    from skelcast.model.runtime.tomlconfig import ConfigError

    path = tmp_path / "bad.toml"
    path.write_text((CONFIGS / "mhu_xyz.toml").read_text().replace('representation = "positions"',
                                                                  'representation = "quaternions"'))
    with pytest.raises(ConfigError, match=r"\[model\] representation must be one of \['expmap', 'positions'\]"):
        load_train_config(path)


def test_fill_missing_keeps_a_complete_window_and_fills_holes_as_documented():
    history = random_history(n=3, seed=4)
    seen = observed_joints(history)
    assert seen.all()
    torch.testing.assert_close(fill_missing(history, seen), history, rtol=0, atol=0)
    holed = history.clone()
    holed[0, 10:20, 13] = float("nan")  # a wrist hidden for 10 frames: carried from frame 9
    holed[1, :5] = float("nan")  # a new track: the first 5 frames missed, filled back from frame 5
    holed[2, :, 13] = float("nan")  # a wrist never seen: on its parent, the elbow
    filled = fill_missing(holed, observed_joints(holed))
    assert not torch.isnan(filled).any()
    torch.testing.assert_close(filled[0, 10:20, 13], history[0, 9:10, 13].expand(10, 3))
    torch.testing.assert_close(filled[1, :5], history[1, 5:6].expand(5, 17, 3))
    torch.testing.assert_close(filled[2, :, 13], history[2, :, CANONICAL_PARENTS[13]])


def test_fill_missing_puts_a_joint_never_seen_on_its_nearest_seen_ancestor_and_a_lost_pelvis_on_the_mean():
    history = random_history(n=2, seed=6)
    holed = history.clone()
    arm = [11, 12, 13]  # a shoulder, elbow and wrist never seen: all on the thorax (8), their nearest seen ancestor
    holed[0, :, arm] = float("nan")
    holed[1, :, 0] = float("nan")  # a pelvis never seen: on the mean of the other joints
    holed[1, :, 1] = float("nan")  # and a hip never seen: on that pelvis
    filled = fill_missing(holed, observed_joints(holed))
    for joint in arm:
        torch.testing.assert_close(filled[0, :, joint], history[0, :, 8], rtol=0, atol=0)
    torch.testing.assert_close(filled[0, :, 14:], history[0, :, 14:], rtol=0, atol=0)  # the other arm as seen
    torch.testing.assert_close(filled[1, :, 0], history[1, :, 2:].mean(dim=1))
    torch.testing.assert_close(filled[1, :, 1], filled[1, :, 0], rtol=0, atol=0)


def test_fill_missing_carries_each_joint_from_its_last_sighting_or_back_from_its_first():
    rng = np.random.default_rng(7)
    history = random_history(n=6, seed=5)
    holed = history.clone()
    holed[torch.from_numpy(rng.random((6, 30, 17)) < 0.4)] = float("nan")
    holed[0, :, 3] = float("nan")  # never seen: on its parent, checked above
    filled = fill_missing(holed, observed_joints(holed))
    seen = ~torch.isnan(holed).any(-1)
    for n, j in zip(*torch.nonzero(seen.any(dim=1), as_tuple=True)):  # each joint seen somewhere in its window
        sightings = torch.nonzero(seen[n, :, j]).flatten().tolist()
        for t in range(30):
            source = max([s for s in sightings if s <= t], default=sightings[0])
            assert torch.equal(filled[n, t, j], holed[n, source, j]), (n, t, j)


def camera_config(h36m_root):
    config = small_config(h36m_root)
    config["model"].update(masked=True, denoise=True)
    config["loss"]["present_weight"] = 1.0
    config["augment"].update(camera_prob=1.0, short_history_prob=0.5, min_history=8)
    return config


@pytest.mark.slow
def test_a_camera_model_trains_on_holed_windows_and_exports_nan_in_present_out(h36m_root, tmp_path):
    trainer = PositionsTrainer(camera_config(h36m_root), tmp_path / "run")
    trainer.run(steps=5, log_every=1)
    losses = [json.loads(line)["loss"] for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert len(losses) == 5 and all(np.isfinite(losses)) and trainer.skipped_updates == 0
    out = tmp_path / "camera.onnx"
    export_positions_onnx(trainer.checkpoint_path, out, np.full((10, 17), 0.25, np.float32), 1, {}, {})
    node_model = PositionsForecaster(out)
    assert node_model.model.contract().takes_missing and node_model.model.outputs == ["forecast", "present"]
    windows = np.stack([s[200:230] for s in trainer.sequences[:4]]).astype(np.float32)
    windows[0, :22] = np.nan  # a track seen for 8 frames
    windows[1, 5:9, 13] = np.nan
    forecaster, _ = load_checkpoint(trainer.checkpoint_path)
    with torch.no_grad():
        forecast, present = (t.numpy() for t in forecaster(torch.from_numpy(windows)))
    outputs = node_model.model.run(windows)
    assert np.isfinite(outputs["forecast"]).all() and outputs["present"].shape == (4, 17, 3)
    assert np.abs(outputs["forecast"] - forecast).max() < 1e-4 and np.abs(outputs["present"] - present).max() < 1e-4


@pytest.mark.slow
@pytest.mark.parametrize("masked", [False, True])
def test_a_warm_start_from_a_model_file_forecasts_as_it_does(h36m_root, history_model, masked):
    from skelcast.model.nets.checkpoint import ModelConfig, build_model, warm_start

    donor = history_model(*MOCAP_PART)
    model = warm_start(build_model(ModelConfig("positions", 512, 512, 512, masked=masked)), donor).eval()
    sequence = h36m_positions(h36m_root / "S11" / "walking_1.txt.gz")
    windows = np.stack([sequence[i:i + 30] for i in range(0, 500, 50)]).astype(np.float32)
    with torch.no_grad():
        forecast = model(torch.from_numpy(windows)).numpy()
    assert np.abs(forecast - PositionsForecaster(donor)(windows)).max() < 1e-5


@pytest.mark.slow
def test_the_first_camera_model_takes_missing_joints_and_reproduces_its_recorded_figures(h36m_root, history_model):
    from skelcast.model.evaluation.evaluate_positions import evaluate_positions

    model = PositionsForecaster(history_model("mhu_xyz_camera.onnx", "3bef618"))
    assert model.model.contract().takes_missing and model.model.outputs == ["forecast", "present"]
    recorded = json.loads(model.model.metadata["validation"])  # measured with the torch checkpoint at export
    result = evaluate_positions(model, h36m_root, 11)
    np.testing.assert_allclose(result["mean"]["world"]["model"], recorded["world"]["model"], atol=0.05)
    windows = np.stack([h36m_positions(h36m_root / "S11" / "walking_1.txt.gz")[i:i + 30] for i in (0, 100)])
    windows[0, :22] = np.nan  # a track seen for 8 frames
    windows[1, 10:20, 13] = np.nan  # a wrist hidden for 0.4 s
    assert np.isfinite(model(windows.astype(np.float32))).all()


@pytest.mark.parametrize("section, key, value, message", [
    ("augment", "camera_prob", 1.5, "[augment] camera_prob is a probability in [0, 1], got 1.5"),
    ("augment", "clean_prob", -0.1, "[augment] clean_prob is a probability in [0, 1], got -0.1"),
    ("augment", "still_prob", 2.0, "[augment] still_prob is a probability in [0, 1], got 2.0"),
    ("augment", "min_history", 1, "[augment] min_history must be in [2, 30] frames, got 1"),
    ("train", "init_from", Path("/nonexistent/model.onnx"), "[train] init_from: model file /nonexistent/model.onnx"),
    ("train", "precision", "bf16", "[train] precision: a positions model trains in fp32 only"),
])
def test_a_bad_camera_training_key_is_named(h36m_root, tmp_path, section, key, value, message):
    from skelcast.model.runtime.tomlconfig import ConfigError

    config = small_config(h36m_root)
    config[section][key] = value
    with pytest.raises(ConfigError, match=re.escape(message)):
        PositionsTrainer(config, tmp_path / "run")


def test_a_present_correction_starts_as_the_filter_alone():
    from skelcast.model.nets.checkpoint import ModelConfig, build_model

    torch.manual_seed(2)
    plain = build_model(ModelConfig("positions", 16, 16, 16, masked=True, denoise=True)).eval()
    corrected = build_model(ModelConfig("positions", 16, 16, 16, masked=True, denoise=True,
                                        present_correction=True)).eval()
    corrected.load_state_dict(plain.state_dict(), strict=False)  # all but the correction's weights
    windows = torch.randn(3, 30, 17, 3)
    with torch.no_grad():
        for a, b in zip(plain(windows), corrected(windows)):
            torch.testing.assert_close(a, b)
    assert any(p.requires_grad for p in corrected.predictor.correction.parameters())
