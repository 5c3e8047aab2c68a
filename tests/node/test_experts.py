"""The published forecast as an online mixture of experts (node/experts.py) and the radius's conformal calibration
(node/calibration.py): the rules on synthetic data with a known answer, and both in the node, across a restart."""

import json
import logging
import math

import numpy as np
import pytest

from skelcast.drivers.base import SensorTransform
from skelcast.model.runtime.contract import SkeletonFrame
from skelcast.node.calibration import MIN_SCORES, START_SCALE, RadiusCalibration
from skelcast.node.config import packaged_config
from skelcast.node.experts import EXPERTS, PRIOR, ExpertMixture, baseline_forecasts
from skelcast.node.protocol import decode
from skelcast.node.runner import Node

START = 1_700_000_000_000_000_000
SHIPPED = packaged_config().node  # the shipped config.toml's [node] settings


def mixture_of(horizon, **changes):
    """An ExpertMixture with the shipped [node] learning rate and memory, but for `changes`."""
    return ExpertMixture(horizon, **{"learning_rate": SHIPPED.expert_learning_rate,
                                     "memory_s": SHIPPED.expert_memory_s, **changes})


def calibration_of(horizon, **changes):
    """A RadiusCalibration with the shipped [node] target coverage and learning rate, but for `changes`."""
    return RadiusCalibration(horizon, **{"target_coverage": SHIPPED.radius_target_coverage,
                                         "learning_rate": SHIPPED.radius_learning_rate, **changes})
TICK = 40_000_000


def test_the_baselines_hold_and_extrapolate_the_last_observed_step_and_defer_to_the_model_where_unseen():
    history = np.zeros((2, 30, 17, 3), np.float32)
    history[:, -2, :, 0], history[:, -1, :, 0] = 1.0, 1.1
    history[1, -1, 4] = np.nan
    model = np.full((2, 10, 17, 3), 7.0, np.float32)
    experts = baseline_forecasts(history, model)
    assert experts.shape == (3, 2, 10, 17, 3)
    np.testing.assert_array_equal(experts[0], model)
    np.testing.assert_allclose(experts[1, 0, :, :, 0], 1.1)
    np.testing.assert_allclose(experts[2, 0, :, 0, 0], 1.1 + 0.1 * np.arange(1, 11), atol=1e-5)
    np.testing.assert_array_equal(experts[1:, 1, :, 4], 7.0)  # unseen at the last tick: the model's


def scored_round(mixture, rng, biases, step=0, n=4):
    """One scoring call: n entries at `step` whose experts are the truth plus a bias of `biases[e]` metres along x
    (and a little noise); returns the published poses' mean per-joint error."""
    truth = rng.normal(size=(n, 17, 3))
    experts = np.repeat(truth[:, None], len(EXPERTS), axis=1) + 0.001 * rng.normal(size=(n, len(EXPERTS), 17, 3))
    experts[..., 0] += np.asarray(biases)[None, :, None]
    published = np.einsum("e,nejc->njc", mixture.weights[:, step], experts)
    mixture.score(np.full(n, step), experts, published, truth, np.ones((n, 17), bool))
    return np.linalg.norm(published - truth, axis=-1).mean()


def test_before_any_scoring_the_weights_are_the_prior():
    np.testing.assert_allclose(mixture_of(10).weights, np.repeat(np.array(PRIOR)[:, None], 10, axis=1))


def test_the_weights_go_to_the_expert_that_is_best_at_each_step():
    mixture, rng = ExpertMixture(10, learning_rate=5.0, memory_s=5.0), np.random.default_rng(0)
    for _ in range(300):
        scored_round(mixture, rng, [0.20, 0.05, 0.30], step=9)  # zero-velocity best at step 9
        scored_round(mixture, rng, [0.20, 0.10, 0.02], step=0)  # constant velocity best at step 0
    assert mixture.weights[1, 9] > 0.99 and mixture.weights[2, 0] > 0.99
    np.testing.assert_allclose(mixture.weights[:, 5], PRIOR)  # a step never scored keeps the prior
    assert mixture.status().weights[9][1] == pytest.approx(mixture.weights[1, 9])
    np.testing.assert_allclose(mixture.recent_error[:3, 9], [0.20, 0.05, 0.30], atol=0.01)


def test_the_mixture_stays_within_its_regret_bound_of_the_best_expert():
    """Undiscounted, losses in [0, B]: cumulative loss <= the best expert's + ln(1 / prior) / eta + eta T B^2 / 8."""
    eta, rounds, rng = 10.0, 2000, np.random.default_rng(1)
    mixture = ExpertMixture(1, learning_rate=eta, memory_s=0.0)  # 0: no discount, the theorem's rule
    totals, published = np.zeros(len(EXPERTS)), 0.0
    for t in range(rounds):
        biases = [0.12, 0.10, 0.30] if t < rounds // 2 else [0.08, 0.14, 0.30]  # the better one changes midway
        published += scored_round(mixture, rng, biases, n=1)
        totals += np.asarray(biases)
    bound = totals.min() + math.log(1 / PRIOR[1]) / eta + eta * rounds * 0.31 ** 2 / 8
    assert published <= bound
    assert published < totals.min() * 1.05  # and in practice far inside it


def test_a_forgotten_past_lets_the_weights_turn_when_the_best_expert_changes():
    mixture, rng = ExpertMixture(1, learning_rate=2.0, memory_s=2.0), np.random.default_rng(2)
    for _ in range(500):
        scored_round(mixture, rng, [0.20, 0.05, 0.30])
    assert mixture.weights[1, 0] > 0.9
    for _ in range(250):  # 10 s of ticks: the model is now the best
        scored_round(mixture, rng, [0.02, 0.15, 0.30])
    assert mixture.weights[0, 0] > 0.9


def test_the_experts_state_round_trips_and_a_wrong_one_is_refused():
    mixture, rng = mixture_of(10, learning_rate=3.0), np.random.default_rng(3)
    for _ in range(50):
        scored_round(mixture, rng, [0.1, 0.2, 0.3], step=2)
    restored = mixture_of(10, learning_rate=3.0)
    restored.load(json.loads(json.dumps(mixture.state())))
    np.testing.assert_allclose(restored.weights, mixture.weights)
    with pytest.raises(ValueError, match="shape"):
        mixture_of(5).load(mixture.state())


# --- the radius calibration ---------------------------------------------------------------------------------

def score_errors(calibration, errors, step=0, model_radius=1.0):
    """Score one entry per error (all 17 joints off by that much) at `step`, each with the radius published now."""
    for error in errors:
        truth = np.zeros((1, 17, 3))
        predicted = truth.copy()
        predicted[..., 0] = error
        radius = calibration.scaled(np.full((calibration.alpha.size, 17), model_radius))[step][None]
        calibration.score(np.array([step]), predicted, radius, np.full((1, 17), model_radius), truth,
                          np.ones((1, 17), bool))


def test_the_scale_starts_wide_and_is_the_conformal_quantile_of_the_scores():
    calibration = RadiusCalibration(10, target_coverage=0.9, learning_rate=1e-12)  # alpha stays 0.1
    np.testing.assert_array_equal(calibration.scale, START_SCALE)
    assert np.all(calibration_of(10, learning_rate=0.0).scale == 1.0)  # calibration off
    errors = np.random.default_rng(4).exponential(0.5, size=120)
    score_errors(calibration, errors, model_radius=0.5)
    scores = np.sort(np.repeat(errors / 0.5, 17))  # every joint's error over the model's radius
    n = len(scores)
    assert calibration.scale[0] == pytest.approx(scores[math.ceil((n + 1) * 0.9) - 1])
    assert calibration.scale[1] == START_SCALE  # a step never scored
    short = calibration_of(10)
    score_errors(short, [0.2], model_radius=1.0)  # 17 scores: fewer than MIN_SCORES
    assert 17 < MIN_SCORES and short.scale[0] == START_SCALE


def test_the_published_radius_covers_the_target_share_of_exchangeable_errors():
    calibration, rng = calibration_of(10), np.random.default_rng(5)
    covered = []
    for error in rng.lognormal(-2.0, 0.6, size=3000):
        radius = calibration.scale[0] * 0.1
        covered.append(error <= radius)
        score_errors(calibration, [error], model_radius=0.1)
    assert 0.935 <= np.mean(covered[200:]) <= 0.965


def test_the_calibration_state_round_trips():
    calibration = calibration_of(10)
    score_errors(calibration, np.linspace(0.1, 0.5, 80), step=3)
    restored = calibration_of(10)
    restored.load(json.loads(json.dumps(calibration.state())))
    np.testing.assert_array_equal(restored.scale, calibration.scale)
    np.testing.assert_array_equal(restored.recent_coverage()[3], calibration.recent_coverage()[3])
    bad = calibration.state()
    bad["scores"][3][0] = -1.0
    with pytest.raises(ValueError, match="step 3"):
        calibration_of(10).load(bad)


# --- in the node ---------------------------------------------------------------------------------------------

class DriftingModel:
    """A model that invents motion: a still person forecast drifting 0.5 m/s along x, radius 0.05 m."""

    horizon, takes_missing, window_radius = 10, False, None
    safety_scores = np.zeros(0)  # no calibration scores: the node starts its whole-body set uncalibrated
    radius = np.full((10, 17), 0.05, np.float32)

    def describe(self):
        return {"name": "drifting", "sha256": "d" * 64}

    def predict(self, history):
        forecast = np.repeat(history[:, -1:], 10, axis=1)
        forecast[..., 0] += 0.02 * np.arange(1, 11, dtype=np.float32)[None, :, None]
        return {"forecast": forecast.astype(np.float32)}


class Out:
    def __init__(self):
        self.messages = []

    def send(self, message):
        self.messages.append(message)


class Clock:
    def __init__(self, now):
        self.now = now

    def __call__(self):
        return self.now


class NoFrames:
    name = "test"

    def frames(self):
        return iter(())

    def stop(self):
        pass

    def health(self):
        from skelcast.drivers.base import DriverHealth

        return DriverHealth()


def still_person(count, start=START, seed=0):
    rng = np.random.default_rng(seed)
    pose = np.zeros((17, 3), np.float32)
    pose[:, 2] = np.linspace(0.1, 1.6, 17)
    return [SkeletonFrame(start + k * TICK, (pose + 0.005 * rng.normal(size=pose.shape)).astype(np.float32),
                          np.ones(17, np.float32), 1, "t") for k in range(count)]


def run_node(frames, **settings):
    node = Node(NoFrames(), DriftingModel(), Out(), SensorTransform.identity(), clock=Clock(START), **settings)
    for frame in frames:
        node.clock.now = frame.capture_time_ns + 1_000_000
        node.step([frame], node.clock())
    return node


def test_a_node_whose_model_invents_motion_publishes_what_holding_the_pose_would():
    node = run_node(still_person(25 * 10))
    weights = node.experts.weights
    assert weights[EXPERTS.index("zero_velocity"), -1] > 0.9
    last = node.tracks[1].published[-1][0]
    observed = node.tracks[1].buffer.window_positions()[-1]
    assert np.abs(last.forecast[-1] - observed).max() < 0.05  # the model alone would be 0.2 m off at step 10
    errors = np.array(node.status(node.clock()).experts.recent_error_m)  # (steps, experts)
    assert errors[-1, EXPERTS.index("model")] > 0.15 and errors[-1, EXPERTS.index("zero_velocity")] < 0.02
    unmixed = run_node(still_person(25 * 10), expert_learning_rate=0.0)
    np.testing.assert_allclose(unmixed.tracks[1].published[-1][0].forecast[-1, 0, 0] - unmixed.tracks[1].buffer
                               .window_positions()[-1][0, 0], 0.2, atol=1e-5)


def test_the_radius_is_wide_from_the_first_forecast_and_fits_within_seconds():
    frames = still_person(25 * 4)
    node = run_node(frames[:38])  # 1.5 s: the first forecasts' steps were scored, with the model trusted
    before = node.calibration.covered.sum(), node.calibration.scored.sum()
    for frame in frames[38:]:
        node.clock.now = frame.capture_time_ns + 1_000_000
        node.step([frame], node.clock())
    forecasts = [body for kind, body in map(decode, node.publisher.messages) if kind == "forecast"]
    first, last = forecasts[0]["people"][0], forecasts[-1]["people"][0]
    np.testing.assert_allclose(first["radius"], 0.05 * START_SCALE)  # nothing scored yet: wide
    covered, scored = node.calibration.covered.sum() - before[0], node.calibration.scored.sum() - before[1]
    assert covered / scored > 0.93  # from then on, while the mixture turned to holding the pose
    assert (last["radius"][0] < first["radius"][0]).all()  # step 1: its early misses already left the window


def test_a_restarted_node_starts_from_the_saved_sensor_state(tmp_path, caplog):
    path = tmp_path / "oak-1.json"
    first = run_node(still_person(25 * 12), state_path=path)
    first.stop()
    saved = json.loads(path.read_text())
    assert saved["format"] == "skelcast/sensor_state/1" and saved["model_sha256"] == "d" * 64
    second = Node(NoFrames(), DriftingModel(), Out(), SensorTransform.identity(), clock=Clock(START), state_path=path)
    np.testing.assert_allclose(second.calibration.scale, first.calibration.scale)
    np.testing.assert_allclose(second.experts.weights, first.experts.weights)
    assert len(saved["body_scores"]) == len(first.body.scores) > 0
    np.testing.assert_allclose(second.body.scores, first.body.scores, atol=1e-4)
    assert second.body.scale >= first.body.scale
    path.write_text("{not json")
    with caplog.at_level(logging.WARNING):
        fresh = Node(NoFrames(), DriftingModel(), Out(), SensorTransform.identity(), state_path=path)
    assert "cannot read the sensor state" in caplog.text and np.all(fresh.calibration.scale == START_SCALE)
    saved["model_sha256"] = "e" * 64
    path.write_text(json.dumps(saved))
    with caplog.at_level(logging.WARNING):
        Node(NoFrames(), DriftingModel(), Out(), SensorTransform.identity(), state_path=path)
    assert "saved for another model" in caplog.text
