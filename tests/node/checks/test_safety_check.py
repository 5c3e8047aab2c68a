"""node/checks/safety.py: the volumes it measures and what it scores on a replayed clip."""

import math
from pathlib import Path

import numpy as np
import pytest

from skelcast.model.data.demo_clip import DEMO_CLIP
from skelcast.model.runtime.contract import SkeletonFrame
from skelcast.model.runtime.rate import FRAME_NS
from skelcast.node.checks.harness import load_clip
from skelcast.node.checks.safety import (
    check_clip,
    grid_truth,
    inside_any,
    iso13855_capsules,
    real_sessions,
    sensed,
    summary,
    union_volume,
)
from skelcast.node.client.geometry import Capsules, capsule_distance
from skelcast.node.forecaster import PositionsForecaster

MODEL = Path(__file__).resolve().parents[3] / "model" / "weights" / "constant_velocity_xyz.onnx"


def test_the_measured_volume_of_a_sphere_and_of_two_overlapping_capsules_is_the_closed_form_one():
    rng = np.random.default_rng(0)
    sphere = Capsules(np.zeros((1, 3)), np.zeros((1, 3)), np.array([0.5]))
    assert abs(union_volume(sphere, rng) - 4 / 3 * math.pi * 0.5**3) < 0.02
    # Two capsules along x, overlapping for 0.5 m: one capsule 1.5 m long.
    overlapping = Capsules(np.array([[0.0, 0, 0], [0.5, 0, 0]]), np.array([[1.0, 0, 0], [1.5, 0, 0]]),
                           np.array([0.3, 0.3]))
    assert abs(union_volume(overlapping, rng) - (4 / 3 * math.pi * 0.3**3 + math.pi * 0.3**2 * 1.5)) < 0.02


def test_a_point_is_inside_a_capsule_exactly_when_geometry_puts_it_at_distance_zero():
    rng = np.random.default_rng(1)
    start, end, radius = rng.uniform(-1, 1, (20, 3)), rng.uniform(-1, 1, (20, 3)), rng.uniform(0.05, 0.4, 20)
    points = rng.uniform(-1.5, 1.5, (3000, 3))
    probe = Capsules(points[:, None], points[:, None], np.zeros((3000, 1)))
    expected = (capsule_distance(probe, Capsules(start, end, radius)) <= 0).any(axis=1)
    np.testing.assert_array_equal(inside_any(points, start, end, radius), expected)


def test_the_iso_set_is_the_body_grown_at_1_6_m_s():
    person = {"observed": np.zeros((17, 3), np.float32)}
    body = iso13855_capsules(person, 0.4)
    assert body.radius.shape == (1, 33) and np.all(body.radius >= 0.64)


@pytest.mark.slow
def test_a_replayed_clip_scores_each_settled_forecast_against_its_recorded_future():
    forecaster = PositionsForecaster(MODEL)
    check = check_clip(forecaster, "demo", load_clip(DEMO_CLIP), miss_rate=0.1, settle_s=2.0, volume_every=100)
    assert len(check.whole_inside) > 20
    np.testing.assert_array_equal(check.whole_inside, check.joint_inside.all(axis=(1, 2)))
    assert check.joint_scored.all()  # mocap: every joint seen
    # A walk at 1.3 m/s: its swinging feet leave the 1.6 m/s set in some forecasts, the body stays in.
    assert 0.5 < check.whole_inside_iso.mean() < 1.0
    assert len(check.volume_m3) == len(check.iso_volume_m3) == math.ceil(len(check.whole_inside) / 100)
    assert (check.volume_m3 > 0).all() and (check.iso_volume_m3 > 0).all()
    line = summary("demo", [check])
    assert line.startswith(f"demo: miss rate 0.1, {len(check.whole_inside)} forecasts; whole future inside the set in")
    assert f"inside the ISO 13855 set in {100 * check.whole_inside_iso.mean():.2f} %" in line


def frame(track_id, time_ns, x, unseen=()):
    positions = np.zeros((17, 3), np.float32)
    positions[:, 0] = x
    positions[list(unseen)] = np.nan
    return SkeletonFrame(capture_time_ns=time_ns, track_id=track_id, positions=positions,
                         confidence=np.ones(17, np.float32), source="test")


def test_the_truth_on_the_grid_is_the_frame_there_or_the_interpolation_of_close_frames_never_across_a_hole():
    # A 30 Hz sensor: frames 33.3 ms apart, x moving at 1 m/s, then a hole of 200 ms, joint 3 unseen at the end.
    times = [0, 33_333_333, 66_666_667, 100_000_000, 300_000_000, 333_333_333]
    frames = [frame(7, t, t / 1e9, unseen=(3,) if t == 333_333_333 else ()) for t in times]
    truth = grid_truth(frames)
    assert sorted(tick for _, tick in truth) == [0, FRAME_NS, 2 * FRAME_NS, 8 * FRAME_NS]
    for tick in (FRAME_NS, 2 * FRAME_NS):  # between two frames 33 ms apart: on the line
        np.testing.assert_allclose(truth[7, tick][:, 0], tick / 1e9, atol=1e-6)
    assert not any(3 * FRAME_NS <= tick < 8 * FRAME_NS for _, tick in truth)  # inside the 200 ms hole: none
    assert np.isnan(truth[7, 8 * FRAME_NS][3]).all() and np.isfinite(truth[7, 8 * FRAME_NS][4]).all()


@pytest.mark.slow
def test_a_real_folder_is_one_session_whose_unseen_joints_are_not_scored(real_root):
    sessions = dict(real_sessions(real_root, "test"))
    name = next(n for n in sessions if n.startswith("kinectron"))
    frames = sessions[name]
    assert [f.capture_time_ns for f in frames] == sorted(f.capture_time_ns for f in frames)
    check = check_clip(PositionsForecaster(MODEL), name, frames, miss_rate=0.1, settle_s=0.0, volume_every=100)
    assert len(check.whole_inside) > 50  # a 30 Hz sensor off the 25 Hz grid: its truth interpolated
    assert check.joint_scored.any(axis=(1, 2)).all()
    np.testing.assert_array_equal(check.joint_inside[~check.joint_scored], True)


def test_the_node_may_see_a_clip_through_the_camera_with_drops_while_the_recording_stays_the_truth():
    frames = load_clip(DEMO_CLIP)[:200]
    [(name, seen, recorded)] = sensed([("demo", frames)], camera_noise=0.02, drop_prob=0.2, bursts=[5])
    assert name == "demo" and recorded is frames
    assert 100 < len(seen) < 190  # a fifth at random and a burst of 5 dropped
    by_time = {f.capture_time_ns: f.positions for f in frames}
    moved = [np.nanmax(np.abs(f.positions - by_time[f.capture_time_ns])) for f in seen
             if np.isfinite(f.positions).any()]
    assert np.median(moved) > 0.005  # what the camera saw is not the recording
    [(_, same, _)] = sensed([("demo", frames)], camera_noise=None, drop_prob=0.0, bursts=[])
    assert same is frames
