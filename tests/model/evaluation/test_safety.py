"""model/evaluation/safety.py (the split conformal quantile and body scores) and node/calibration.py BodyCalibration."""

import json
import math
import re
from fractions import Fraction

import numpy as np
import pytest

from skelcast.model.evaluation.safety import safety_metadata
from skelcast.model.runtime.conformal import (
    BODY_FLOOR_M,
    body_scores,
    conformal_quantile,
    min_scores,
    read_safety_scores,
)
from skelcast.node.calibration import UNCALIBRATED_BODY_SCALE, BodyCalibration


def brute_force_quantile(scores, miss_rate):
    """The smallest score s with at least (n + 1)(1 - miss_rate) of the n scores at or below it, in exact
    arithmetic; inf when no score has that many."""
    needed = (len(scores) + 1) * (1 - Fraction(str(miss_rate)))
    candidates = [s for s in sorted(scores) if sum(x <= s for x in scores) >= needed]
    return candidates[0] if candidates else math.inf


@pytest.mark.parametrize("n, miss_rate", [(9, 0.1), (10, 0.1), (99, 0.01), (150, 0.05), (999, 0.001), (1000, 0.001),
                                          (998, 0.001), (30, 0.5)])
def test_the_conformal_quantile_is_the_brute_force_one(n, miss_rate):
    rng = np.random.default_rng(n)
    for scores in (rng.exponential(size=n), rng.integers(0, 5, n).astype(float)):  # ties too
        assert conformal_quantile(scores, miss_rate) == brute_force_quantile(scores.tolist(), miss_rate)


def test_too_few_scores_have_no_finite_quantile():
    for miss_rate in (0.1, 0.01, 0.001, 0.0001):
        n = min_scores(miss_rate)
        assert math.isfinite(conformal_quantile(np.ones(n), miss_rate))
        assert conformal_quantile(np.ones(n - 1), miss_rate) == math.inf
    assert min_scores(0.001) == 999


def test_the_whole_body_set_misses_at_most_the_miss_rate_on_exchangeable_errors():
    """Forecasts with heavy-tailed, per-joint and per-step different errors: the scale from 4,000 calibration
    forecasts holds whole test forecasts (every joint at every step) but for the miss rate, and does not
    overshoot it by much (the finite-sample quantile is tight for continuous scores)."""
    rng = np.random.default_rng(0)
    radius = rng.uniform(0.02, 0.3, (10, 17))

    def forecasts(n):
        errors = radius * np.abs(rng.standard_t(3, (n, 10, 17))) * rng.lognormal(0, 0.5, (n, 1, 1))
        return errors, np.broadcast_to(radius, errors.shape)

    miss_rate = 0.01
    scale = conformal_quantile(body_scores(*forecasts(4000)), miss_rate)
    errors, test_radius = forecasts(100_000)
    missed = (errors > scale * (test_radius + BODY_FLOOR_M)).any(axis=(1, 2)).mean()
    spread = math.sqrt(miss_rate * (1 - miss_rate) / 4000)  # the coverage given a calibration set varies this much
    assert miss_rate - 4 * spread < missed <= miss_rate + 4 * spread


def test_body_scores_are_the_largest_error_over_the_radius_and_floor_unscored_joints_left_out():
    errors = np.zeros((3, 10, 17))
    errors[0, 3, 5], errors[1, 9, 16] = 0.3, 0.05
    errors[1, 0, 0] = np.nan  # not seen
    errors[2] = np.nan  # nothing scored
    radius = np.full((3, 10, 17), 0.1)
    radius[1, 9, 16] = 0.4
    np.testing.assert_allclose(body_scores(errors, radius),
                               [0.3 / (0.1 + BODY_FLOOR_M), 0.05 / (0.4 + BODY_FLOOR_M), 0.0])


def test_the_metadata_rounds_scores_up_and_reads_back():
    metadata = safety_metadata({"Human3.6M subject 11, subaction 2": 2}, np.array([0.12341, 2.5]))
    np.testing.assert_array_equal(read_safety_scores(metadata), [0.1235, 2.5])
    assert "2 windows of Human3.6M subject 11, subaction 2" in metadata["safety_definition"]
    assert f"+ {BODY_FLOOR_M:g} m" in metadata["safety_definition"]
    assert len(read_safety_scores({})) == 0
    with pytest.raises(ValueError, match="finite non-negative"):
        read_safety_scores({"safety_scores": json.dumps([1.0, -2.0])})


def test_the_body_calibration_starts_from_the_file_and_follows_the_node_s_scores():
    prior = np.random.default_rng(1).exponential(size=2000)
    body = BodyCalibration(0.001, prior, window=3000)
    assert body.scale == conformal_quantile(prior, 0.001)
    safety_radius = body.safety_radius(np.full((2, 10, 17), 0.1))
    assert safety_radius.shape == (2, 10, 17) and safety_radius.dtype == np.float32
    np.testing.assert_allclose(safety_radius, (0.1 + BODY_FLOOR_M) * body.scale, rtol=1e-6)
    assert body.status().node_scores == 0 and body.status().scores == 2000
    body.add(np.full(3000, 7.0))  # a harder sensor: its scores push the file's out of the window
    assert body.scale == 7.0 and len(body.scores) == 3000
    assert body.status().node_scores == 3000 and body.status().scale == 7.0


def test_without_enough_scores_the_body_margin_is_wide_and_uncalibrated():
    body = BodyCalibration(0.001)
    assert body.scale == UNCALIBRATED_BODY_SCALE
    body.add(np.full(998, 0.5))
    assert body.scale == UNCALIBRATED_BODY_SCALE
    body.add([0.5])
    assert body.scale == 0.5


def test_the_shipped_default_model_carries_enough_calibration_scores_for_the_default_miss_rate():
    from skelcast.node.config import load_config
    from skelcast.node.forecaster import PositionsForecaster

    config = load_config()
    forecaster = PositionsForecaster(config.model.path)
    assert len(forecaster.safety_scores) >= min_scores(config.safety.miss_rate)
    scale = conformal_quantile(forecaster.safety_scores, config.safety.miss_rate)
    assert scale < UNCALIBRATED_BODY_SCALE  # a scale measured, narrower than the uncalibrated one
    assert f"+ {BODY_FLOOR_M:g} m" in forecaster.model.metadata["safety_definition"]  # scored as the node scores


def test_the_body_calibration_keeps_the_newest_window_of_scores_oldest_first():
    body = BodyCalibration(0.1, [1.0, 2.0, 3.0], window=4)
    body.add([4.0, 5.0])
    np.testing.assert_array_equal(body.scores, [2.0, 3.0, 4.0, 5.0])
    body.add(np.arange(10.0, 16.0))  # more than the window at once: its newest
    np.testing.assert_array_equal(body.scores, [12.0, 13.0, 14.0, 15.0])


def test_a_saved_body_state_restores_on_top_of_the_file_s_scores_and_a_bad_one_is_refused():
    first = BodyCalibration(0.1, [1.0, 2.0], window=5)
    first.add([3.12341, 4.0])
    restored = BodyCalibration(0.1, [9.0, 9.0], window=5)
    restored.load(first.state())
    np.testing.assert_array_equal(restored.scores, [9.0, 1.0, 2.0, 3.1235, 4.0])  # rounded up
    with pytest.raises(ValueError, match="finite non-negative"):
        restored.load([1.0, float("nan")])


@pytest.mark.slow
def test_fit_safety_pools_subject_11_cmu_s_calibration_takes_and_the_real_train_split(camera_model, small_mocap,
                                                                                       real_root, tmp_path, capsys):
    import shutil

    from skelcast.model.evaluation.safety import cmu_calibration_files
    from skelcast.node.cli import main
    from skelcast.node.forecaster import PositionsForecaster

    model = tmp_path / "camera.onnx"
    shutil.copy(camera_model, model)
    h36m, cmu = small_mocap
    assert main(["fit-safety", "--model", str(model), "--h36m-root", str(h36m), "--cmu-root", str(cmu),
                 "--real", str(real_root), "--threads", "1"]) == 0
    printed = capsys.readouterr().out
    counts = [int(n) for n in re.findall(r"(\d+) windows of", printed)]
    assert len(counts) == 3 and "CMU takes 1, 2, 3" in printed and "real recordings, train split" in printed
    assert {p.name for p in cmu_calibration_files(cmu)} == {"walking_1.txt.gz", "walking_2.txt.gz"}
    scores = PositionsForecaster(model).safety_scores
    assert len(scores) == sum(counts) and np.all(np.diff(scores) >= 0)
    scale = float(re.search(r"miss rate 0.01: whole-body scale ([\d.]+)", printed)[1])
    assert scale == pytest.approx(conformal_quantile(scores, 0.01), abs=1e-3)
    assert BodyCalibration(0.01, scores).scale == conformal_quantile(scores, 0.01)


def test_scores_of_another_body_score_definition_are_refused_by_name():
    old = {"safety_scores": json.dumps([13.2, 14.0]),
           "safety_definition": "body scores (max over steps and joints of error / per-window radius) of 2 windows"}
    with pytest.raises(ValueError, match=r"not body scores of this node's definition .*skelcast fit-safety"):
        read_safety_scores(old)
    with pytest.raises(ValueError, match="definition"):
        read_safety_scores({"safety_scores": json.dumps([1.0])})  # no definition at all
