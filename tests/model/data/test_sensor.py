"""The camera sensor model (model/data/sensor.py): each effect does what its physics says, and only that."""

import numpy as np
import pytest

from skelcast.model.data.sensor import EDGE_JOINTS, LEFT_LIMBS, RIGHT_LIMBS, Camera, missed_frames, observe
from skelcast.model.runtime.skeleton import CANONICAL_JOINTS

OFF = Camera(depth_noise=0.0, lateral_px=0.0, edge_outlier_prob=0.0, far_side_drop=0.0, keypoint_drop=0.0,
             miss_start=0.0, jitter_ms=0.0, keypoint_offset_m=0.0)


def standing_windows(n=400, frames=30, seed=0):
    """A T-posed skeleton at random places and headings, 1 m tall-ish, still."""
    rng = np.random.default_rng(seed)
    body = rng.normal(0.0, 0.25, (17, 3)) + np.array([0.0, 0.0, 1.0])
    body[CANONICAL_JOINTS.index("left_hip")] = [0.0, 0.12, 0.95]
    body[CANONICAL_JOINTS.index("right_hip")] = [0.0, -0.12, 0.95]
    body[0] = [0.0, 0.0, 0.95]
    yaw = rng.uniform(0, 2 * np.pi, n)
    turn = np.stack([np.cos(yaw), -np.sin(yaw), 0 * yaw, np.sin(yaw), np.cos(yaw), 0 * yaw,
                     0 * yaw, 0 * yaw, 1 + 0 * yaw], axis=-1).reshape(n, 3, 3)
    place = np.concatenate([rng.uniform(-3, 3, (n, 2)), np.zeros((n, 1))], axis=-1)
    people = np.einsum("nij,kj->nki", turn, body) + place[:, None]
    return np.repeat(people[:, None], frames, axis=1)


def test_with_every_effect_off_the_camera_sees_the_truth():
    windows = standing_windows(50)
    np.testing.assert_allclose(observe(windows, np.random.default_rng(1), OFF), windows, atol=1e-5)


@pytest.mark.parametrize("distance", [1.5, 3.0, 5.0])
def test_depth_noise_is_along_the_ray_and_proportional_to_distance(distance):
    windows = standing_windows()
    camera = OFF.__class__(**{**vars(OFF), "depth_noise": 0.02, "distance_m": distance})
    seen = observe(windows, np.random.default_rng(2), camera)
    error = np.linalg.norm(seen - windows, axis=-1)
    # a joint is about `distance` from the camera: the error's spread is 2 % of that (within sampling error)
    assert 0.017 * distance < np.sqrt((error ** 2).mean()) < 0.023 * distance


def test_lateral_noise_is_about_a_centimetre_at_three_metres():
    windows = standing_windows()
    seen = observe(windows, np.random.default_rng(3), OFF.__class__(**{**vars(OFF), "lateral_px": 1.5}))
    rms = np.sqrt((np.linalg.norm(seen - windows, axis=-1) ** 2).mean())
    assert 0.008 < rms < 0.02


def test_edge_outliers_push_only_edge_joints_away_from_the_camera():
    windows = standing_windows()
    seen = observe(windows, np.random.default_rng(4), OFF.__class__(**{**vars(OFF), "edge_outlier_prob": 0.1}))
    moved = np.linalg.norm(seen - windows, axis=-1) > 1e-4
    others = [j for j in range(17) if j not in EDGE_JOINTS]
    assert not moved[..., others].any()
    assert 0.07 < moved[..., EDGE_JOINTS].mean() < 0.13
    assert np.linalg.norm(seen - windows, axis=-1)[moved].min() >= 0.3 - 1e-4


def test_far_side_limbs_drop_more_than_near_ones_and_missed_frames_come_in_bursts():
    windows = standing_windows()
    seen = observe(windows, np.random.default_rng(5), OFF.__class__(**{**vars(OFF), "far_side_drop": 0.5}))
    missing = np.isnan(seen).any(axis=-1)
    assert not missing[..., [0, 7, 8]].any()  # pelvis, spine, thorax never hide behind the body
    left, right = missing[..., LEFT_LIMBS].any(axis=-1), missing[..., RIGHT_LIMBS].any(axis=-1)
    assert left.any() and right.any() and not (left & right).any()  # only the far side hides, never both
    # 8 limb joints, half of them far, each missing with 0.5 x |cos| (mean 2 / pi over bearings)
    assert abs(missing.mean() - 4 / 17 * 0.5 * 2 / np.pi) < 0.01
    bursts = missed_frames(2000, 200, 0.02, 3.0, np.random.default_rng(6))
    starts = (bursts[:, 1:] & ~bursts[:, :-1]).sum()
    assert 2.5 < bursts[:, 1:].sum() / starts < 3.5  # mean burst length



def test_evaluate_with_a_camera_is_seeded_and_noisier_than_clean_input(h36m_root, tmp_path):
    from skelcast.model.evaluation.evaluate_positions import evaluate_positions
    from skelcast.node.cli import main

    clean = evaluate_positions(None, h36m_root, 11, num_windows=16, actions=("walking",))
    seen = [evaluate_positions(None, h36m_root, 11, num_windows=16, actions=("walking",),
                               camera=Camera.for_evaluation(0.02)) for _ in range(2)]
    assert seen[0]["mean"] == seen[1]["mean"] and seen[0]["camera"]["depth_noise"] == 0.02
    noisy, sharp = seen[0]["mean"]["world"]["zero_velocity"], clean["mean"]["world"]["zero_velocity"]
    assert all(n > c for n, c in zip(noisy, sharp))
    out = tmp_path / "camera.json"
    assert main(["evaluate", "--metric", "positions", "--windows", "4", "--camera", "0.01", "--h36m-root",
                 str(h36m_root), "--json", str(out)]) == 0
    assert '"depth_noise": 0.01' in out.read_text()


@pytest.mark.slow
def test_evaluate_with_a_short_history_needs_a_model_that_takes_missing_joints(h36m_root, camera_model, caplog):
    from skelcast.model.evaluation.evaluate import evaluate_model
    from skelcast.node.cli import main

    result, text = evaluate_model(camera_model, h36m_root, metric="positions", num_windows=8, seen_frames=8)
    assert "only the newest 8 of 30 observed frames seen" in text and result["seen_frames"] == 8
    assert np.isfinite(result["mean"]["world"]["model"]).all()
    shipped = "model/weights/constant_velocity_xyz.onnx"
    assert main(["evaluate", "--metric", "positions", "--model", shipped, "--seen-frames", "8", "--h36m-root",
                 str(h36m_root)]) == 2
    assert "takes complete windows only" in caplog.text


@pytest.mark.parametrize("argv, message", [
    (["--camera", "-0.01"], "--camera must be a depth noise fraction in [0, 0.2], got -0.01"),
    (["--camera", "nan"], "--camera must be a depth noise fraction in [0, 0.2], got nan"),
    (["--seen-frames", "0"], "--seen-frames must be in [2, 30], got 0"),
    (["--seen-frames", "31"], "--seen-frames must be in [2, 30], got 31"),
])
def test_evaluate_names_a_bad_camera_or_seen_frames_value(h36m_root, caplog, argv, message):
    from skelcast.node.cli import main

    assert main(["evaluate", "--metric", "positions", "--h36m-root", str(h36m_root), *argv]) == 2
    assert message in caplog.text


def test_a_camera_watching_a_whole_track_is_never_nearer_than_its_distance():
    from skelcast.model.data.sensor import Camera, observe_track

    track = np.zeros((100, 17, 3))
    track[..., 2] = 1.0
    track[:, :, 0] = np.linspace(-5, 5, 100)[:, None]  # a walk of 10 m along x
    rng = np.random.default_rng(0)
    seen = observe_track(track, rng, Camera(depth_noise=0.0, lateral_px=0.0, edge_outlier_prob=0.0, far_side_drop=0.0,
                                            keypoint_drop=0.0, miss_start=0.0, jitter_ms=0.0, keypoint_offset_m=0.0))
    np.testing.assert_allclose(seen, track, atol=1e-6)  # every effect off: what was there
    noisy = observe_track(track, np.random.default_rng(1), Camera(depth_noise=0.02, keypoint_drop=0.0, miss_start=0.0,
                                                                  far_side_drop=0.0, edge_outlier_prob=0.0))
    # 2 % of at least 3 m, along the ray: no frame is seen from nearer than the camera's distance
    error = np.linalg.norm(noisy - track, axis=-1)
    assert np.nanmedian(error) > 0.02
