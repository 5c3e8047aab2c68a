"""drivers/replay.py: recordings and mocap text files played as a live source."""

import gzip
import threading
from pathlib import Path

import numpy as np
import pytest

from skelcast.drivers.base import SensorTransform
from skelcast.drivers.replay import LOOP_GAP_NS, ReplayDriver
from skelcast.drivers.settings import ReplaySettings
from skelcast.model.data.demo_clip import DEMO_CLIP
from skelcast.model.data.mocap import DataFormatError
from skelcast.model.data.recording import load_frames, write_recording
from skelcast.model.runtime.contract import SkeletonFrame
from skelcast.node.assembly import build_driver
from skelcast.node.config import load_config


def clip(tmp_path, count=5, step_ns=40_000_000):
    frames = [SkeletonFrame(7_000 + k * step_ns, np.full((17, 3), k, np.float32), np.ones(17, np.float32), 3, "t")
              for k in range(count)]
    path = tmp_path / "clip.mcap"
    write_recording(path, frames)
    return path


def test_real_time_pacing_and_stamps(tmp_path, fake_clock):
    clock = fake_clock()
    driver = ReplayDriver(clip(tmp_path), rate=1.0, clock=clock, sleep=clock.sleep)
    out = list(driver.frames())
    stamps = [f.capture_time_ns for f in out]
    assert stamps == [clock.now - 4 * 40_000_000 + k * 40_000_000 for k in range(5)]
    assert [f.positions[0, 0] for f in out] == [0, 1, 2, 3, 4]
    assert out[0].track_id == 3 and driver.health().frames == 5 and driver.health().state == "finished"


def test_rate_factor_and_fast_mode(tmp_path, fake_clock):
    clock = fake_clock()
    out = list(ReplayDriver(clip(tmp_path), rate=2.0, clock=clock, sleep=clock.sleep).frames())
    assert np.diff([f.capture_time_ns for f in out]).tolist() == [20_000_000] * 4
    clock = fake_clock()
    out = list(ReplayDriver(clip(tmp_path), rate=0, clock=clock, sleep=clock.sleep).frames())
    assert clock.slept == []  # never waits
    assert np.diff([f.capture_time_ns for f in out]).tolist() == [40_000_000] * 4  # the recording's timeline


def test_loop_leaves_a_gap_between_passes(tmp_path):
    driver = ReplayDriver(clip(tmp_path), rate=0, loop=True)
    out = []
    for frame in driver.frames():
        out.append(frame)
        if len(out) == 12:
            driver.stop()
    stamps = np.array([f.capture_time_ns for f in out])
    assert len(out) == 12
    assert stamps[5] - stamps[4] == LOOP_GAP_NS + 0 * 40_000_000
    assert np.all(np.diff(stamps) > 0)


def test_stop_from_another_thread_ends_a_real_time_replay():
    driver = ReplayDriver(DEMO_CLIP, rate=1.0)
    seen = []
    thread = threading.Thread(target=lambda: seen.extend(driver.frames()))
    thread.start()
    threading.Timer(0.3, driver.stop).start()
    thread.join(timeout=5)
    assert not thread.is_alive() and 3 <= len(seen) <= 15 and driver.health().state == "stopped"


def test_text_files_replay_as_canonical_frames(h36m_root, cmu_root):
    h36m = load_frames(h36m_root / "S1" / "walking_1.txt.gz")
    cmu = load_frames(cmu_root / "walking" / "walking_1.txt.gz")
    for frames in (h36m, cmu):
        assert frames[0].positions.shape == (17, 3) and np.diff([f.capture_time_ns for f in frames[:3]]).tolist() == [
            40_000_000, 40_000_000]
        assert 1.3 < frames[10].positions[:, 2].max() - frames[10].positions[:, 2].min() < 1.9  # z up


def test_bad_files_are_clear_errors(tmp_path):
    wide = tmp_path / "wide_1.txt.gz"
    wide.write_bytes(gzip.compress(b"1,2,3\n"))
    with pytest.raises(DataFormatError, match=r"wide_1\.txt\.gz:1: 3 values: neither Human3\.6M \(99\) nor CMU"):
        ReplayDriver(wide)
    empty = tmp_path / "empty.mcap"
    write_recording(empty, [])
    with pytest.raises(ValueError, match="no frames to replay"):
        ReplayDriver(empty)
    with pytest.raises(ValueError, match="rate must be >= 0"):
        ReplayDriver(clip(tmp_path), rate=-1)


def test_sensor_transform():
    # A camera 1.2 m up, turned 90 degrees about z: its x axis is the world's y.
    transform = SensorTransform.from_config([0, 0, 90], [0, 0, 1.2])
    points = np.array([[1.0, 0.0, 0.0], [np.nan, 0.0, 0.0]])
    out = transform.apply(points)
    np.testing.assert_allclose(out[0], [0.0, 1.0, 1.2], atol=1e-6)
    assert np.isnan(out[1]).all() and out.dtype == np.float32


def test_an_inf_coordinate_makes_its_point_missing_and_no_other(recwarn):
    transform = SensorTransform.from_config([10, 20, 90], [0, 0, 1.2])  # no zero in the rotation: inf x 0 = NaN
    points = np.array([[1.0, 0.0, 0.0], [np.inf, 0.0, 0.0], [0.0, -np.inf, np.nan]])
    out = transform.apply(points)
    np.testing.assert_allclose(out[0], transform.rotation @ [1.0, 0.0, 0.0] + [0, 0, 1.2], atol=1e-6)
    assert np.isnan(out[1:]).all() and not recwarn.list  # NaN throughout, without "invalid value" warnings


def test_settings_come_from_the_driver_section_and_build_the_driver(tmp_path):
    config = load_config(Path(__file__).resolve().parents[2] / "config.toml")
    settings = config.driver.replay
    assert settings == ReplaySettings(DEMO_CLIP.resolve(), rate=1.0, loop=True)  # the shipped config's
    driver, transform = build_driver(config)
    assert isinstance(driver, ReplayDriver) and (driver.path, driver.rate, driver.loop) == (
        settings.recording, 1.0, True)
    np.testing.assert_array_equal(transform.apply(np.ones((1, 3))), np.ones((1, 3)))  # identity placement
