"""node/checks/dropout.py and `skelcast dropout-check`: demo-clip sessions replayed through the node, frames dropped."""

from pathlib import Path

import numpy as np
import pytest

from skelcast.model.data.recording import write_recording
from skelcast.node.checks.dropout import dropped_mask, run_dropout_check
from skelcast.node.cli import main

MODEL = Path(__file__).resolve().parents[3] / "model" / "weights" / "constant_velocity_xyz.onnx"
FRAMES = 200  # 8 s of the demo clip


@pytest.fixture
def short_clip(tmp_path, demo_frames):
    path = tmp_path / "short.mcap"
    write_recording(path, demo_frames[:FRAMES])
    return path


def runs(mask):
    """Lengths of the runs of True in a bool array."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(int), [0]])))
    return (edges[1::2] - edges[::2]).tolist()


def test_the_drops_are_seeded_bursts_in_their_own_parts_plus_random_frames():
    bursts = dropped_mask(300, np.random.default_rng(1), 0.0, (3, 5, 10))
    assert runs(bursts) == [3, 5, 10]
    assert [np.flatnonzero(bursts[i * 100:(i + 1) * 100]).size for i in range(3)] == [3, 5, 10]
    both = dropped_mask(300, np.random.default_rng(1), 0.05, (3, 5, 10))
    np.testing.assert_array_equal(both, dropped_mask(300, np.random.default_rng(1), 0.05, (3, 5, 10)))
    assert 18 + 5 <= both.sum() <= 18 + 30


@pytest.mark.slow
def test_a_model_that_takes_missing_joints_keeps_forecasting_through_drops(short_clip, camera_model):
    baseline = run_dropout_check(MODEL, [short_clip])
    camera = run_dropout_check(camera_model, [short_clip])
    assert not baseline.takes_missing and camera.takes_missing
    for check, first_forecast in ((baseline, 29), (camera, 7)):  # full window or [node] min_history
        plain, dropped = check.replays
        assert plain.dropped == 0 and plain.ticks_with_a_frame == FRAMES
        assert plain.forecast_ticks == FRAMES - first_forecast
        assert dropped.dropped >= 18 and dropped.frames_in == dropped.ticks_with_a_frame == FRAMES - dropped.dropped
        for replay in check.replays:
            assert np.all((replay.coverage >= 0) & (replay.coverage <= 1)) and np.all(replay.scale > 0)
    share = [r.forecast_ticks / r.ticks_with_a_frame for check in (baseline, camera) for r in check.replays[1:]]
    # Every burst restarts a track of the baseline (29 ticks without a forecast); the camera model bridges
    # the 3- and 5-frame ones and restarts after the 10-frame one (440 ms) in 7 ticks.
    assert share[0] < 0.6 and share[1] > 0.88


def test_the_cli_prints_both_replays(short_clip, capsys):
    assert main(["dropout-check", "--model", str(MODEL), "--clip", str(short_clip), "--bursts", "4"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[1] == "drops: each frame with probability 0.05, plus bursts of 4 frames (seed 0)"
    assert lines[2].startswith(f"no drops: {FRAMES} frames in (0 dropped), a forecast on {FRAMES - 29} of {FRAMES}")
    assert lines[6].startswith("with drops: ") and len(lines) == 10
    assert len(lines[3].split()) == 5 + 10 and len(lines[5].split()) == 4 + 10  # one figure per step
    assert lines[4].startswith("  ... after the first 10 s ") and len(lines[4].split()) == 6 + 10


@pytest.mark.slow
def test_the_cli_replays_a_session_of_several_clips(short_clip, capsys):
    assert main(["dropout-check", "--model", str(MODEL), "--clip", str(short_clip), str(short_clip),
                 "--min-seconds", "20", "--drop-prob", "0", "--bursts"]) == 0
    lines = capsys.readouterr().out.splitlines()
    # The list of two 8-s clips played twice, 1 s apart: 34.8 s.
    assert "34.8 s session of" in lines[0] and lines[0].count("short.mcap") == 2
    assert lines[2].startswith(f"no drops: {4 * FRAMES} frames in (0 dropped), a forecast on {4 * (FRAMES - 29)} ")


@pytest.mark.slow
def test_the_camera_option_replays_what_a_camera_feeds_and_the_default_model_keeps_forecasting(short_clip):
    from skelcast.model.data.recording import load_frames
    from skelcast.node.checks.dropout import through_camera

    frames = load_frames(short_clip)
    seen = through_camera(frames, 0.02, np.random.default_rng(0))
    truth, observed = np.stack([f.positions for f in frames]), np.stack([f.positions for f in seen])
    assert [(f.capture_time_ns, f.track_id) for f in seen] == [(f.capture_time_ns, f.track_id) for f in frames]
    assert np.isnan(observed).any() and 0.005 < np.nanmean(np.abs(observed - truth)) < 0.2
    default = Path(__file__).resolve().parents[3] / "model" / "weights" / "mhu_xyz_adaptive_real_lean.onnx"
    check = run_dropout_check(default, [short_clip], camera_noise=0.02)
    assert "through a camera with 0.02 depth noise" in str(check).splitlines()[0]
    plain, dropped = check.replays
    assert plain.forecast_ticks / plain.ticks_with_a_frame > 0.8 and dropped.forecast_ticks > 0


@pytest.mark.parametrize("flag, value, message", [
    ("--min-seconds", "-5", "--min-seconds must be in [0, 3600], got -5.0"),
    ("--min-seconds", "nan", "--min-seconds must be in [0, 3600], got nan"),
    ("--drop-prob", "1.5", "--drop-prob must be in [0, 1], got 1.5"),
    ("--camera", "-0.02", "--camera must be in [0, 0.2], got -0.02"),
    ("--bursts", "0", "--bursts lengths must be at least 1 frame, got [0]"),
])
def test_the_cli_names_an_option_out_of_range(short_clip, caplog, flag, value, message):
    assert main(["dropout-check", "--model", str(MODEL), "--clip", str(short_clip), flag, value]) == 2
    assert message in caplog.text
