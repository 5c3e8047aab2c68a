"""node/checks/harness.py: the checks' replay of frames through Node.step on a stepped clock."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from skelcast.model.data.recording import RecordingError, write_recording
from skelcast.model.runtime.rate import FRAME_NS
from skelcast.node.checks.harness import (
    ARRIVAL_DELAY_NS,
    SESSION_GAP_S,
    load_clip,
    replay_forecasts,
    session_frames,
    stepped_replay,
)
from skelcast.node.forecaster import PositionsForecaster

MODEL = Path(__file__).resolve().parents[3] / "model" / "weights" / "constant_velocity_xyz.onnx"
FRAMES = 60


def test_the_node_is_stepped_on_every_tick_of_the_span_and_each_forecast_is_handed_over_once(demo_frames):
    frames = [f for k, f in enumerate(demo_frames[:FRAMES]) if not 40 <= k < 45]  # 200 ms without a frame
    steps, arrivals = [], []
    for step in stepped_replay(PositionsForecaster(MODEL), frames, "harness-test"):
        steps.append(step)
        arrivals.append(step.node.clock())
    ticks = [step.tick_ns for step in steps]
    assert ticks[0] == frames[0].capture_time_ns and ticks[-1] == frames[-1].capture_time_ns
    assert np.all(np.diff(ticks) == FRAME_NS)  # the silent ticks too
    assert arrivals == [tick + ARRIVAL_DELAY_NS for tick in ticks]
    made = [(person["track_id"], person["origin_ns"]) for step in steps for _, person in step.made]
    assert len(made) == len(set(made)) and made  # made once each, the re-sent ones of the silent ticks left out
    assert all(origin in {f.capture_time_ns for f in frames} for _, origin in made)
    assert all(dt_s == FRAME_NS / 1e9 for step in steps for dt_s, _ in step.made)
    again = replay_forecasts(PositionsForecaster(MODEL), frames, "harness-test")
    assert [(person["track_id"], person["origin_ns"]) for _, person in again] == made
    np.testing.assert_array_equal(np.stack([p["forecast"] for step in steps for _, p in step.made]),
                                  np.stack([p["forecast"] for _, p in again]))


def test_a_clip_without_frames_is_named(tmp_path):
    empty = tmp_path / "empty.mcap"
    write_recording(empty, [])
    with pytest.raises(RecordingError, match="empty.mcap: no frames to replay"):
        load_clip(empty)


def test_a_session_plays_its_clips_one_after_another_as_new_people(demo_frames):
    first, second = demo_frames[:50], [replace(f, track_id=7) for f in demo_frames[100:125]]
    session = session_frames([first, second], min_seconds=5.0)
    stamps = np.array([f.capture_time_ns for f in session])
    assert np.all(np.diff(stamps) >= 0) and (stamps[-1] - stamps[0]) / 1e9 >= 5.0
    gaps = np.diff(stamps)[np.diff(stamps) > 40_000_000]
    assert len(gaps) >= 3 and np.all(gaps == SESSION_GAP_S * 1e9)
    assert [f.track_id for f in session[:76]] == [0] * 50 + [1] * 25 + [2]  # a new id per clip played
    np.testing.assert_array_equal(session[50].positions, second[0].positions)
