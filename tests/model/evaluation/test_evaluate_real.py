"""Scoring on real recordings (model/evaluation/evaluate_real.py): the windows, the baselines, the split, the command."""

import itertools
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from skelcast.model.data.real_splits import TEST_SUBJECTS, real_windows, split_tracks, track_windows
from skelcast.model.data.real_track import RealTrack
from skelcast.model.evaluation.evaluate_real import baseline_forecasts, pose_checks, score_real

REPO = Path(__file__).resolve().parents[3]


def moving_track(seconds=3.0, rate=30.0, speed=0.5, subject="s", name="x"):
    """A rigid body moving along world x at `speed` m/s, sampled at `rate`."""
    times = np.arange(0, seconds, 1 / rate)
    positions = np.zeros((len(times), 17, 3), np.float32)
    positions[..., 2] = np.linspace(0.1, 1.7, 17)
    positions[..., 0] += (speed * times)[:, None]
    return RealTrack("precog", name, subject, times, positions)


def test_windows_are_cut_on_the_grid_every_stride_ticks_where_every_tick_was_seen():
    track = moving_track(3.0)  # 3 s at 30 Hz: 75 ticks on the 25 Hz grid
    windows = track_windows(track, stride=5)
    assert windows.shape == ((75 - 40) // 5 + 1, 40, 17, 3)
    np.testing.assert_allclose(np.diff(windows[0, :, 0, 0]), 0.5 * 0.04, atol=1e-6)
    track.positions[30, 3] = np.nan  # one joint lost for one frame: the interval's ticks are unseen
    assert len(track_windows(track, stride=1)) < 75 - 40 + 1


def test_the_baselines_are_what_they_say():
    windows = track_windows(moving_track(), stride=5)
    history, future = windows[:, :30], windows[:, 30:]
    forecasts = baseline_forecasts(history)
    np.testing.assert_allclose(forecasts["constant_velocity"], future, atol=1e-5)  # exact on straight motion
    np.testing.assert_allclose(forecasts["zero_velocity"], np.repeat(history[:, -1:], 10, axis=1))
    np.testing.assert_allclose(forecasts["mean_5"][:, 0], history[:, -5:].mean(axis=1), atol=1e-6)
    result = score_real(lambda h: np.repeat(h[:, -1:], 10, axis=1), {"precog": windows})
    assert result["sources"]["precog"]["model"] == result["sources"]["precog"]["zero_velocity"]
    assert result["pooled"]["constant_velocity"][-1] < 1e-3
    assert result["pooled"]["zero_velocity"][-1] == pytest.approx(0.5 * 0.4 * 1000, rel=1e-4)  # 0.2 m at 400 ms


def test_a_test_subject_is_never_in_the_train_split_and_sbu_pairs_stay_together():
    pair = [RealTrack("sbu", f"s01s07/01/001#{k}", subject, np.arange(3.0), np.zeros((3, 17, 3), np.float32))
            for k, subject in enumerate(("sbu-1", "sbu-7"))]
    tracks = {"precog": [moving_track(subject="precog-7", name="Seq1_7.csv"),
                         moving_track(subject="precog-1", name="Seq1_1.csv")], "sbu": pair}
    train, test = split_tracks(tracks, "train"), split_tracks(tracks, "test")
    assert [t.subject for t in train["precog"]] == ["precog-1"] and [t.subject for t in test["precog"]] == ["precog-7"]
    assert train["sbu"] == [] and len(test["sbu"]) == 2  # subject 7 is held out, so is the person with them
    assert TEST_SUBJECTS["kinectron"] is None


@pytest.mark.slow
def test_evaluate_real_on_the_shared_recordings(real_root, tmp_path):
    out = tmp_path / "real.json"
    text = subprocess.run([sys.executable, "-m", "skelcast.node.cli", "evaluate", "--metric", "positions", "--real",
                           str(real_root), "--model", str(REPO / "model" / "weights" / "constant_velocity_xyz.onnx"),
                           "--json", str(out)], capture_output=True, text=True, check=True, cwd=REPO).stdout
    assert "pooled" in text and "zero_velocity" in text and "test split" in text
    result = json.loads(out.read_text())
    windows = real_windows(real_root, "test")
    assert result["pooled"]["windows"] == sum(len(w) for w in windows.values()) > 1000
    np.testing.assert_allclose(result["pooled"]["model"], result["pooled"]["constant_velocity"], rtol=1e-4)
    assert result["sources"]["utkinect"]["windows"] == 0  # its frames are 133 ms apart: no 40 seen ticks
    zero = result["pooled"]["zero_velocity"]
    assert all(a < b for a, b in itertools.pairwise(zero))


@pytest.mark.slow
def test_evaluate_real_refuses_a_missing_folder_and_another_metric(tmp_path):
    run = subprocess.run([sys.executable, "-m", "skelcast.node.cli", "evaluate", "--metric", "positions", "--real",
                          str(tmp_path / "nowhere")], capture_output=True, text=True, cwd=REPO, check=False)
    assert run.returncode == 2 and "is not a folder" in run.stderr and "Traceback" not in run.stderr
    run = subprocess.run([sys.executable, "-m", "skelcast.node.cli", "evaluate", "--real", str(tmp_path)],
                         capture_output=True, text=True, cwd=REPO, check=False)
    assert run.returncode == 2 and "--metric positions" in run.stderr


class DriftingModel:
    """A stand-in ONNX file: forecasts the last pose moved by `drift` at every step, its present `lag` behind."""

    outputs = ("forecast", "present")

    def __init__(self, drift, lag):
        self.drift, self.lag = np.asarray(drift, np.float32), lag

    def run(self, history):
        last = history[:, -1]
        return {"forecast": np.repeat(last[:, None], 10, axis=1) + self.drift,
                "present": last - self.lag * (history[:, -1] - history[:, -2])}


def test_pose_checks_measure_a_drift_from_a_held_pose_and_a_present_behind_the_last_observation():
    windows = track_windows(moving_track(speed=0.5, rate=25.0), stride=5)
    checks = pose_checks(DriftingModel([0.03, 0.0, -0.04], lag=1.0), {"precog": windows})["precog"]
    assert checks["still_moved"] == pytest.approx(50.0, abs=0.01)
    np.testing.assert_allclose(checks["still_pelvis"], [30.0, 0.0, -40.0], atol=0.01)
    assert checks["last_to_next"] == pytest.approx(20.0, abs=0.01)  # 0.5 m/s over one 40-ms tick
    assert checks["present_to_next"] == pytest.approx(40.0, abs=0.01)
    assert checks["present_to_last"] == pytest.approx(20.0, abs=0.01)


@pytest.mark.slow
def test_the_default_model_beats_holding_the_pose_on_the_real_test_split(real_root):
    from skelcast.model.evaluation.evaluate_real import evaluate_real_model

    default = REPO / "model" / "weights" / "mhu_xyz_adaptive_real_lean.onnx"  # config.toml's
    result, _ = evaluate_real_model(default, real_root)
    pooled = result["pooled"]
    assert all(m < z for m, z in zip(pooled["model"], pooled["zero_velocity"], strict=True))
    assert pooled["model"][-1] < 0.85 * pooled["zero_velocity"][-1]  # docs/results.md: 0.84
    for source, checks in result["pose_checks"].items():
        assert checks["still_moved"] < 0.5, source  # a held pose stays
        assert checks["present_to_next"] < checks["last_to_next"] + 1.0, source
