"""The node in-process: model contract checks, lifecycle (tracked, coasting, lost), batching, stale input.

The node's logic is stepped by hand on a fake clock (Node.step: no threads, no waiting); the last tests
run the real threaded pump around it (Node.run).
"""

import dataclasses
import json
import logging
import math
import re
import threading
import time
from itertools import groupby
from pathlib import Path

import numpy as np
import onnx
import onnx.helper
import onnx.numpy_helper
import pytest
from conftest import Collect

from skelcast.drivers.base import Driver, SensorTransform
from skelcast.model.data.recording import RecordingWriter, read_forecasts, read_recording
from skelcast.model.evaluation.baselines import constant_velocity
from skelcast.model.runtime.conformal import BODY_FLOOR_M, conformal_quantile
from skelcast.model.runtime.contract import ModelFileError, SkeletonFrame
from skelcast.node.calibration import SCALE_MIN, UNCALIBRATED_BODY_SCALE
from skelcast.node.forecaster import PositionsForecaster
from skelcast.node.protocol import decode
from skelcast.node.runner import Node

MODEL = Path(__file__).resolve().parents[2] / "model" / "weights" / "constant_velocity_xyz.onnx"
SHIPPED_MODEL = MODEL.with_name("mhu_xyz_adaptive_real_lean.onnx")  # with per-window radii (model/runtime/window_radius.py)


def edited_model(tmp_path, **metadata):
    model = onnx.load(str(MODEL))
    props = {p.key: p.value for p in model.metadata_props}
    props.update(metadata)
    del model.metadata_props[:]
    for key, value in props.items():
        if value is not None:
            entry = model.metadata_props.add()
            entry.key, entry.value = key, value
    path = tmp_path / "edited.onnx"
    onnx.save(model, str(path))
    return path


def test_shipped_baseline_meets_the_contract_and_is_constant_velocity():
    forecaster = PositionsForecaster(MODEL)
    history = np.random.default_rng(0).normal(size=(3, 30, 17, 3)).astype(np.float32)
    np.testing.assert_allclose(forecaster(history), constant_velocity(history), atol=1e-6)
    assert forecaster.radius.shape == (10, 17) and (forecaster.radius > 0).all()
    assert np.all(np.diff(forecaster.radius.mean(axis=1)) > 0)  # uncertainty grows with the horizon


@pytest.mark.parametrize("metadata, fragment", [
    ({"joint_names": json.dumps(["a"] * 17)}, "are not the canonical 17"),
    ({"fps": "30"}, "metadata fps is '30', skelcast runs 25"),
    ({"horizon": "ten"}, "metadata horizon 'ten' is not an int"),
    ({"radius_m": json.dumps([[0.1] * 17] * 3)}, "radius_m is (3, 17), expected (10, 17) metres"),
    ({"radius_m": None}, "metadata lacks 'radius_m'"),
    ({"joint_parents": json.dumps([-1] * 17)}, "are not the canonical [-1, 0, 1"),
    ({"units": "mm"}, "metadata units 'mm'; positions are in metres"),
    ({"missing": "zeros"}, "metadata missing is 'zeros', not 'nan' or 'none'"),
    ({"radius_m": "[1, 2"}, "metadata 'radius_m' is not JSON"),
])
def test_contract_breaks_are_refused_by_name(tmp_path, metadata, fragment):
    with pytest.raises(ModelFileError, match=re.escape(fragment)):
        PositionsForecaster(edited_model(tmp_path, **metadata))


def appended_model(tmp_path, name, operator, operand):
    """The shipped baseline with one more operation on its forecast: `operator`(forecast, `operand`)."""
    model = onnx.load(str(MODEL))
    for node in model.graph.node:
        node.output[:] = ["raw" if output == "forecast" else output for output in node.output]
    model.graph.initializer.append(onnx.numpy_helper.from_array(operand, "operand"))
    model.graph.node.append(onnx.helper.make_node(operator, ["raw", "operand"], ["forecast"]))
    path = tmp_path / name
    onnx.save(model, str(path))
    return path


def test_a_model_whose_forecast_breaks_the_contract_is_refused_at_load(tmp_path):
    """One forecast at load, of a person standing still: another horizon than the metadata's, or NaN."""
    five = edited_model(tmp_path, horizon="5", radius_m=json.dumps([[0.1] * 17] * 5))
    with pytest.raises(ModelFileError) as caught:
        PositionsForecaster(five)
    assert str(caught.value) == (f"{five}: output forecast came out (1, 10, 17, 3), expected (1, 5, 17, 3): windows, "
                                 "the metadata's horizon 5, joints, xyz")
    with pytest.raises(ModelFileError, match=r"nan.onnx: its forecast of a person standing still is not finite "
                                             r"\(510 NaN, 0 inf\)$"):
        PositionsForecaster(appended_model(tmp_path, "nan.onnx", "Mul", np.array(np.nan, np.float32)))
    with pytest.raises(ModelFileError, match=r"reshape.onnx: a forecast at load failed \(.*Reshape"):
        PositionsForecaster(appended_model(tmp_path, "reshape.onnx", "Reshape", np.array([7, 7])))


class ListDriver(Driver):
    """Yields prepared frames, then waits until stopped (a sensor that went quiet)."""

    name = "list"

    def __init__(self, frames, then_wait=True):
        super().__init__()
        self._frames, self._then_wait = frames, then_wait

    def frames(self):
        yield from self._frames
        while self._then_wait and not self._stopping:
            threading.Event().wait(0.01)


def walking_frames(track_id, count, start_ns, step_ns=40_000_000, speed=1.0):
    frames = []
    for k in range(count):
        pose = np.zeros((17, 3), np.float32)
        pose[:, 0] = speed * k * step_ns / 1e9
        pose[:, 2] = np.linspace(0.1, 1.6, 17)
        frames.append(SkeletonFrame(start_ns + k * step_ns, pose, np.ones(17, np.float32), track_id, "t"))
    return frames


START = 1_000_000_000_000  # epoch ns, on the 25 Hz grid
MS = 1_000_000  # the node's fake clock: every reading is 1 ms after the previous one


@pytest.fixture
def stepped_node(fake_clock):
    """make(out, transform=identity, forecaster=None, **settings): a node with the shipped baseline model (or
    `forecaster`), a fake clock at START and no driver thread, to drive with step(). It publishes the model's
    forecast unmixed unless `expert_learning_rate` is given (the mixture has tests of its own)."""
    def make(out, transform=None, forecaster=None, **settings):
        settings = {"max_age_s": 10.0, "expert_learning_rate": 0.0} | settings
        return Node(ListDriver([]), forecaster or PositionsForecaster(MODEL), out, transform or SensorTransform.identity(),
                    clock=fake_clock(START, MS), **settings)
    return make


def drive(node, frames, delay_ns=0, idle_step_ns=10_000_000):
    """What run() does with `frames`, stepped on the node's fake clock; returns the counters.

    The frames of one capture time arrive together, `delay_ns` after it (plus the clock's 1 ms); then the
    node steps with no frames every `idle_step_ns` until every track is lost, stops and sends its last status.
    """
    clock = node.clock
    for capture_ns, batch in groupby(frames, key=lambda f: f.capture_time_ns):
        clock.now = max(clock.now, capture_ns + delay_ns)
        node.step(list(batch), clock())
    for _ in range(10_000):
        if not node.tracks:
            break
        clock.now += idle_step_ns
        node.step([], clock())
    assert not node.tracks, "the tracks were never lost"
    node.stop()
    node.send_status(clock())
    return dict(node.counters)


def test_two_tracks_batched_per_tick_then_coasting_then_lost(stepped_node):
    frames = sorted(walking_frames(1, 40, START) + walking_frames(2, 40, START, speed=-0.5),
                    key=lambda f: f.capture_time_ns)
    out = Collect()
    node = stepped_node(out, coast_after_s=0.2, lost_after_s=1.0, status_every_s=0.5)
    counters = drive(node, frames)
    forecasts = out.kind("forecast")
    live = [f for f in forecasts if all(p["state"] == "tracked" for p in f["people"])]
    assert len(live) == 11  # ticks 29..39 of both tracks, one message each
    assert all(sorted(p["track_id"] for p in f["people"]) == [1, 2] for f in live)
    pelvis = live[0]["people"][0]
    np.testing.assert_allclose(pelvis["forecast"][-1, 0, 0] - pelvis["observed"][0, 0], 0.4, atol=1e-5)
    states = [p["state"] for f in forecasts for p in f["people"]]
    assert "coasting" in states and states.count("lost") == 2 and states[-1] == "lost"
    # Coasting: the last forecast again, once per grid period, from 200 ms of silence until 1 s (lost).
    coasting = [f for f in forecasts if f["people"][0]["state"] == "coasting"]
    assert 18 <= len(coasting) <= 21 and all(f["origin_ns"] == live[-1]["origin_ns"] for f in coasting)
    assert np.all(np.diff([f["publish_ns"] for f in coasting]) >= 40_000_000)
    assert counters["errors"] == 0 and not node.tracks
    assert out.kind("meta")[0]["joint_names"][0] == "pelvis"
    statuses = out.kind("status")  # every 0.5 s of the 2.6 s stepped, from the first step, and at the end
    assert len(statuses) == 7 and statuses[-1]["frames_in"] == 80 and statuses[-1]["tracks"] == {}


def test_stale_frames_are_dropped_and_counted(stepped_node):
    out = Collect()
    node = stepped_node(out, max_age_s=0.5)
    counters = drive(node, walking_frames(1, 40, START), delay_ns=5_000_000_000)  # each 5 s after its capture
    assert counters["dropped_stale"] == 40 and not out.kind("forecast")
    assert out.kind("status")[-1]["dropped_stale"] == 40


def test_frames_the_track_buffer_refuses_are_counted_by_why_and_keep_no_track_alive(stepped_node):
    """A frame older than its track's newest, and one with a non-finite confidence for a seen joint, were once
    dropped without a count."""
    frames = walking_frames(1, 40, START)
    older = dataclasses.replace(frames[5], capture_time_ns=frames[19].capture_time_ns - 20 * MS)
    bad = dataclasses.replace(frames[6], capture_time_ns=frames[19].capture_time_ns + 10 * MS,
                              confidence=np.full(17, np.nan, np.float32))
    out = Collect()
    node = stepped_node(out)
    counters = drive(node, [*frames[:20], older, bad, *frames[20:]])
    assert (counters["dropped_out_of_order"], counters["errors"], counters["frames_in"]) == (1, 1, 42)
    assert out.kind("status")[-1]["dropped_out_of_order"] == 1
    # Frames that all go nowhere let their track coast and be lost, as silence would (1 s); the next starts a new
    # track (the sensor's clock went back).
    out = Collect()
    node = stepped_node(out, lost_after_s=1.0)
    for frame in frames[:35]:
        node.clock.now = frame.capture_time_ns
        node.step([frame], node.clock())
    for k in range(60):  # 2.4 s of frames stamped before the track's newest
        node.clock.now += 40 * MS
        node.step([dataclasses.replace(frames[0], capture_time_ns=START + k * MS)], node.clock())
    assert 24 <= node.counters["dropped_out_of_order"] <= 26
    assert [p["state"] for f in out.kind("forecast") for p in f["people"]][-1] == "lost"
    assert node.tracks[1].buffer.frames == 60 - node.counters["dropped_out_of_order"]


@pytest.mark.parametrize("rate_hz", [30.0, 60.0])
def test_jittery_30_and_60_hz_input_with_drops_holes_and_nan_joints(stepped_node, rate_hz):
    """Forecasts come on the 25 Hz grid from any input rate; NaN joints are imputed and flagged; a
    300 ms hole resets the track, which forecasts again once a full window has refilled."""
    rng = np.random.default_rng(int(rate_hz))
    start = START
    times = start + np.arange(0, 4.0, 1 / rate_hz) * 1e9 + rng.uniform(-3e6, 3e6, size=int(4.0 * rate_hz))
    times = times[rng.random(len(times)) > 0.05]  # 5 % dropped
    hole = (times > start + 2.0e9) & (times < start + 2.3e9)
    times = np.sort(times[~hole]).astype(np.int64)
    wrist = 13
    frames = []
    for t in times:
        pose = np.zeros((17, 3), np.float32)
        pose[:, 0] = (t - start) / 1e9  # walking at 1 m/s
        pose[:, 2] = np.linspace(0.1, 1.6, 17)
        if start + 1.5e9 < t < start + 1.7e9:
            pose[wrist] = np.nan  # the wrist is hidden for 200 ms
        frames.append(SkeletonFrame(int(t), pose, np.ones(17, np.float32), 7, "jitter"))
    out = Collect()
    counters = drive(stepped_node(out), frames)
    people = [(f["origin_ns"], p) for f in out.kind("forecast") for p in f["people"] if p["state"] == "tracked"]
    origins = np.array([o for o, _ in people])
    assert counters["errors"] == 0
    assert np.all((origins - start) % 40_000_000 == 0)
    assert np.all(np.diff(origins) > 0)
    before, after = origins[origins < start + 2.0e9], origins[origins > start + 2.3e9]
    # The first window ends at tick 29 (1.16 s). A frame that completes two ticks after a drop is
    # forecast once, from the newer tick: steps of 80 ms, never more (longer holes reset the track).
    assert before[0] == start + 29 * 40_000_000
    first_after = (int(times[times > start + 2.3e9][0]) - start + 39_999_999) // 40_000_000 * 40_000_000
    assert after[0] == start + first_after + 29 * 40_000_000
    for segment in (before, after):
        steps = np.diff(segment)
        assert set(steps) <= {40_000_000, 80_000_000} and np.mean(steps == 40_000_000) > 0.85
    for origin, person in people:
        assert np.isfinite(person["forecast"]).all()
        hidden = start + 1.5e9 < origin < start + 1.7e9
        near_an_edge = abs(origin - start - 1.5e9) < 40e6 or abs(origin - start - 1.7e9) < 40e6
        assert person["imputed"][wrist] == hidden or near_an_edge
        if hidden:
            assert person["confidence"][wrist] == 0
            assert not person["imputed"][np.arange(17) != wrist].any()
            # Carried with the pelvis: the imputed wrist keeps its height and moves with the body.
            np.testing.assert_allclose(person["observed"][wrist, 2], np.linspace(0.1, 1.6, 17)[wrist], atol=1e-6)
            np.testing.assert_allclose(person["observed"][wrist, 0], person["observed"][0, 0], atol=1e-6)


class BrokenRecorder:
    path = "broken.mcap"

    def write(self, frame, publish_time_ns=None):
        raise OSError("No space left on device")


def test_node_records_its_input_frames_and_forecasts(stepped_node, tmp_path):
    path = tmp_path / "session.mcap"
    out = Collect()
    shift = SensorTransform.from_config([0.0, 0.0, 90.0], [1.0, 2.0, 0.0])
    frames = walking_frames(1, 40, START)
    sent = [f.positions.copy() for f in frames]
    with RecordingWriter(path) as recorder:
        drive(stepped_node(out, shift, recorder=recorder), frames)
    recorded = list(read_recording(path))
    assert [f.capture_time_ns for f in recorded] == [f.capture_time_ns for f in frames]
    assert all(f.frame_id == "world" for f in recorded)
    np.testing.assert_allclose(recorded[3].positions, shift.apply(sent[3]), atol=1e-6)  # in the world frame
    published = [body for body in out.kind("forecast")]
    replayed = [decode(b"skelcast/forecast " + payload)[1] for _, payload in read_forecasts(path)]
    assert [b["seq"] for b in replayed] == [b["seq"] for b in published] and len(replayed) > 10
    np.testing.assert_array_equal(replayed[0]["people"][0]["forecast"], published[0]["people"][0]["forecast"])


def test_a_failing_recorder_is_reported_and_the_node_goes_on(stepped_node, caplog):
    out = Collect()
    counters = drive(stepped_node(out, recorder=BrokenRecorder()), walking_frames(1, 40, START))
    assert counters["errors"] == 1 and "No space left on device" in caplog.text and "broken.mcap" in caplog.text
    assert len([f for f in out.kind("forecast") if f["people"][0]["state"] == "tracked"]) == 11


# --- a model that takes missing joints: warm starts and bridged holes -----------------------------------------

class KeepsInputs:
    """A forecaster that keeps the histories it was given."""

    def __init__(self, forecaster):
        self.forecaster, self.histories = forecaster, []

    def __getattr__(self, name):  # everything but predict is the forecaster's own
        return getattr(self.forecaster, name)

    def predict(self, history):
        self.histories.append(history.copy())
        return self.forecaster.predict(history)


def fresh_people(out):
    """(origin_ns, person) of every forecast made (not re-sent while coasting), in order."""
    return [(f["origin_ns"], p) for f in out.kind("forecast") for p in f["people"] if p["state"] == "tracked"]


def test_a_model_that_takes_missing_joints_starts_early_and_bridges_short_holes(stepped_node, camera_model):
    wrist = 13
    frames = walking_frames(1, 100, START)
    for frame in frames[20:26]:
        frame.positions[wrist] = np.nan
    kept = frames[:40] + frames[45:60] + frames[72:]  # a 240 ms hole (bridged), a 520 ms one (a restart)
    forecaster = KeepsInputs(PositionsForecaster(camera_model))
    out = Collect()
    counters = drive(stepped_node(out, forecaster=forecaster, status_every_s=0.2), kept)
    assert counters["errors"] == 0
    people = fresh_people(out)
    ticks = [(origin - START) // 40_000_000 for origin, _ in people]
    # From the 8th tick of a track on ([node] min_history), and from the first frame after a bridged hole.
    assert ticks == list(range(7, 40)) + list(range(45, 60)) + list(range(79, 100))
    seen = [p["history_ticks"] for _, p in people]
    assert seen[:33] == [min(k + 1, 30) for k in range(7, 40)]
    assert seen[33] == 25 and seen[-21] == 8  # 5 unseen ticks in the window; restarted
    for _, person in people:
        assert person["present"].shape == (17, 3) and np.isfinite(person["present"]).all()
        assert np.isfinite(person["forecast"]).all() and np.isfinite(person["observed"]).all()
    first, hidden, bridged = (forecaster.histories[ticks.index(k)][0] for k in (7, 22, 45))
    assert np.isnan(first[:22]).all() and np.isfinite(first[22:]).all()  # ticks before the track: NaN
    assert np.isnan(hidden[-3:, wrist]).all() and not np.isnan(np.delete(hidden[-3:], wrist, axis=1)).any()
    assert people[ticks.index(22)][1]["imputed"][wrist] and np.isfinite(people[ticks.index(22)][1]["observed"]).all()
    assert np.isnan(bridged[-6:-1]).all() and np.isfinite(bridged[-1]).all()  # the hole's ticks: unseen
    states = [status["tracks"] for status in out.kind("status")]
    assert {"warming": 1} in states and {"tracked": 1} in states


def test_the_baseline_model_forecasts_from_full_windows_and_its_status_is_as_before(stepped_node):
    out = Collect()
    drive(stepped_node(out, status_every_s=0.2), walking_frames(1, 40, START))
    people = fresh_people(out)
    assert people[0][0] == START + 29 * 40_000_000 and {p["history_ticks"] for _, p in people} == {30}
    assert "present" not in people[0][1]
    states = [status["tracks"] for status in out.kind("status")]
    assert states[:7] == [{"tracked": 1}] * 7  # from the first frame, as before warming was there


# --- online radius calibration ----------------------------------------------------------------------------------

class NoisyStill:
    """A model of a person standing still: the last pose plus Gaussian noise whose error (a joint's distance)
    has its 95th percentile at `factor` times the model's radius of 0.1 m."""

    horizon, takes_missing, window_radius = 10, False, None
    safety_scores = np.zeros(0)  # no calibration scores: the node starts its whole-body set uncalibrated
    radius = np.full((10, 17), 0.1, np.float32)
    CHI3_95 = 2.7955  # the 95th percentile of the length of a standard normal 3-vector

    def __init__(self, factor, seed=0):
        self.sigma, self.rng = factor * 0.1 / self.CHI3_95, np.random.default_rng(seed)

    def describe(self):
        return {"name": "noisy-still", "sha256": "0"}

    def predict(self, history):
        noise = self.sigma * self.rng.standard_normal((len(history), self.horizon, 17, 3))
        return {"forecast": (history[:, -1:] + noise).astype(np.float32)}


def still_frames(count, track_id=1, start_ns=START):
    pose = np.zeros((17, 3), np.float32)
    pose[:, 2] = np.linspace(0.1, 1.6, 17)
    return [SkeletonFrame(start_ns + k * 40_000_000, pose, np.ones(17, np.float32), track_id, "t")
            for k in range(count)]


@pytest.mark.parametrize("factor", [3.0, 0.3])
def test_the_radius_scale_follows_the_true_error(stepped_node, factor):
    out = Collect()
    node = stepped_node(out, forecaster=NoisyStill(factor))
    drive(node, still_frames(25 * 20))  # 20 s
    calibration = out.kind("status")[-1]["radius_calibration"]
    assert calibration["target_coverage"] == 0.95 and calibration["scored"] == [1000] * 10
    if factor > 1:  # too small a radius: it grows until 95 % of the joints are inside
        assert all(0.93 <= c <= 0.97 for c in calibration["coverage"]), calibration["coverage"]
        assert all(2.7 < s < 3.3 for s in calibration["scale"]), calibration["scale"]
    else:  # far too large: it shrinks, no further than SCALE_MIN
        assert all(c == 1.0 for c in calibration["coverage"]), calibration["coverage"]
        assert all(SCALE_MIN <= s < 0.6 for s in calibration["scale"]), calibration["scale"]
    people = fresh_people(out)
    np.testing.assert_allclose(people[-1][1]["radius"], 0.1 * np.array(calibration["scale"])[:, None] *
                               np.ones(17), rtol=0.05)  # what is published is the model's radius x the scale


def test_the_node_publishes_each_windows_radius_times_the_scale(stepped_node):
    forecaster = PositionsForecaster(SHIPPED_MODEL)
    assert forecaster.window_radius is not None
    out = Collect()
    node = stepped_node(out, forecaster=forecaster)
    frames = sorted(walking_frames(1, 40, START, speed=0.0) + walking_frames(2, 40, START, speed=2.0),
                    key=lambda f: f.capture_time_ns)
    drive(node, frames)
    last = {p["track_id"]: p for f in out.kind("forecast") for p in f["people"] if p["state"] == "tracked"}
    still, fast = last[1]["radius"], last[2]["radius"]
    assert (fast > still).all()  # every step and joint
    history = np.stack([f.positions for f in frames if f.track_id == 2][-30:])[None]
    scale = np.array(out.kind("status")[-1]["radius_calibration"]["scale"])
    np.testing.assert_allclose(fast, forecaster.window_radius(history)[0] * scale[:, None], rtol=1e-4)


def test_a_forecast_is_scored_once_per_step_when_its_truth_arrives(stepped_node):
    out = Collect()
    node = stepped_node(out, forecaster=NoisyStill(1.0))
    frames = still_frames(45)
    for frame in frames[:40]:
        node.clock.now = frame.capture_time_ns
        node.step([frame], node.clock())
    # Forecasts from ticks 29..39; tick 39 is the truth of step 9 of tick 29's ... step 0 of tick 38's.
    assert node.calibration.scored.tolist() == [17 * (10 - k) for k in range(10)]
    node.clock.now = frames[44].capture_time_ns
    node.step(frames[40:45], node.clock())  # five frames in one step: scored after their forecasts
    assert node.calibration.scored.tolist() == [17 * (15 - k) for k in range(10)]
    assert len(node.tracks[1].published) == 10  # bounded: the last horizon's worth


def test_the_whole_body_set_is_the_conformal_quantile_of_the_finished_forecasts_body_scores(stepped_node):
    """Each published safety_radius is (the model's radius + BODY_FLOOR_M) x the conformal quantile of the body
    scores of the forecasts whose last step was scored before it (each score recomputed here from what was
    published)."""
    out, miss_rate = Collect(), 0.01
    node = stepped_node(out, forecaster=NoisyStill(1.0), miss_rate=miss_rate)
    frames = still_frames(25 * 12)
    drive(node, frames)
    truth = frames[0].positions
    fresh = [p for f in out.kind("forecast") for p in f["people"] if p["state"] == "tracked"]
    last_scored = frames[-1].capture_time_ns - 10 * 40_000_000  # later forecasts never had their last step
    expected = [float((np.linalg.norm(p["forecast"] - truth, axis=-1) / (0.1 + BODY_FLOOR_M)).max())
                for p in fresh if p["origin_ns"] <= last_scored]
    np.testing.assert_allclose(list(node.body.scores), expected, rtol=1e-5)
    for k, person in enumerate(fresh):  # forecast k was published after the scores of forecasts 0..k-10
        quantile = conformal_quantile(expected[:max(k - 9, 0)], miss_rate)
        scale = UNCALIBRATED_BODY_SCALE if math.isinf(quantile) else quantile
        np.testing.assert_allclose(person["safety_radius"], np.full((10, 17), (0.1 + BODY_FLOOR_M) * scale),
                                   rtol=1e-4)
    assert out.kind("meta")[-1]["miss_rate"] == miss_rate
    assert fresh[-1]["safety_radius"].max() < UNCALIBRATED_BODY_SCALE * (0.1 + BODY_FLOOR_M)  # calibrated by then
    status = out.kind("status")[-1]["whole_body"]
    assert status["node_scores"] == status["scores"] == len(expected) and status["miss_rate"] == miss_rate


def test_a_lost_tracks_pending_forecasts_are_dropped(stepped_node):
    out = Collect()
    node = stepped_node(out, forecaster=NoisyStill(1.0), coast_after_s=0.05, lost_after_s=0.1)
    frames = still_frames(60)
    for frame in frames[:40]:
        node.clock.now = frame.capture_time_ns
        node.step([frame], node.clock())
    scored = node.calibration.scored.copy()
    for _ in range(3):  # 120 ms of silence: lost, while its last forecasts still had steps to come
        node.clock.now += 40_000_000
        node.step([], node.clock())
    assert 1 not in node.tracks
    for frame in frames[43:50]:  # the same id again: a new track, nothing of the old one's is scored
        node.clock.now = frame.capture_time_ns
        node.step([frame], node.clock())
    assert (node.calibration.scored == scored).all()


# --- the threaded pump: Node.run -----------------------------------------------------------------------------

def test_run_pumps_the_driver_thread_through_step_until_its_tracks_are_lost(fake_clock):
    out = Collect()
    node = Node(ListDriver(walking_frames(1, 40, START), then_wait=False), PositionsForecaster(MODEL), out,
                SensorTransform.identity(), max_age_s=10.0, clock=fake_clock(START, MS), queue_wait_s=0.0005)
    counters = node.run()
    assert not node.reader.thread.is_alive() and not node.tracks
    assert counters["frames_in"] == 40 and counters["errors"] == 0
    forecasts = out.kind("forecast")
    assert len([f for f in forecasts if f["people"][0]["state"] == "tracked"]) == 11
    assert forecasts[-1]["people"][0]["state"] == "lost"
    assert out.messages[-1][0] == "status" and out.messages[-1][1]["frames_in"] == 40  # the last word


def test_stop_ends_a_run_whose_driver_went_quiet():
    out = Collect()
    frames = walking_frames(1, 40, time.time_ns() // 40_000_000 * 40_000_000 - 2_000_000_000)  # the last 2 s
    driver = ListDriver(frames, then_wait=True)
    node = Node(driver, PositionsForecaster(MODEL), out, SensorTransform.identity(), max_age_s=10.0)
    threading.Timer(0.3, node.stop_event.set).start()  # as `skelcast run` does on SIGTERM
    started = time.monotonic()
    counters = node.run()
    assert time.monotonic() - started < 3 and not node.reader.thread.is_alive() and driver._stopping
    assert counters["frames_in"] == 40 and len(out.kind("forecast")) >= 11


def test_a_run_collects_garbage_itself_and_gives_automatic_collection_back_when_it_ends():
    import gc

    class Watching(ListDriver):
        def frames(self):
            self.automatic = gc.isenabled()
            yield from super().frames()

    frames = walking_frames(1, 40, time.time_ns() // 40_000_000 * 40_000_000 - 2_000_000_000)
    driver = Watching(frames, then_wait=False)
    node = Node(driver, PositionsForecaster(MODEL), Collect(), SensorTransform.identity(), max_age_s=10.0,
                lost_after_s=0.1)
    assert gc.isenabled()
    node.run()
    assert driver.automatic is False and gc.isenabled() and gc.get_freeze_count() == 0


class FailingDriver(Driver):
    name = "failing"

    def frames(self):
        yield from walking_frames(1, 3, START)
        raise OSError("device unplugged")


def test_a_failing_driver_ends_the_run_and_is_reported(fake_clock):
    out = Collect()
    node = Node(FailingDriver(), PositionsForecaster(MODEL), out, SensorTransform.identity(), max_age_s=10.0,
                lost_after_s=0.05, clock=fake_clock(START, MS), queue_wait_s=0.0005)
    counters = node.run()
    assert node.driver_error == "driver failing failed: device unplugged"
    assert counters["errors"] == 1 and counters["frames_in"] == 3
    assert out.kind("status")[-1]["errors"] == 1


# --- impossible input and output: refused, counted in status, never published (node/plausibility.py) ----------

def tracked_people(out):
    return [p for f in out.kind("forecast") for p in f["people"] if p["state"] == "tracked"]


def test_a_frame_of_the_wrong_shape_is_dropped_and_counted_and_the_others_of_its_batch_go_on(stepped_node, caplog):
    frames = sorted(walking_frames(1, 40, START) + walking_frames(2, 40, START), key=lambda f: f.capture_time_ns)
    broken = next(f for f in frames if f.track_id == 1 and f.capture_time_ns == START + 35 * 40_000_000)
    broken.positions = broken.positions[:16]  # a driver that lost a joint's row
    out = Collect()
    counters = drive(stepped_node(out), frames)
    assert counters["errors"] == 1
    assert "dropped a frame of track 1: positions must be (17, 3), got (16, 3)" in caplog.text
    per_track = [sum(p["track_id"] == track for p in tracked_people(out)) for track in (1, 2)]
    assert per_track == [10, 11]  # track 1's next frame completes both ticks and is forecast from the newest


def test_frames_of_the_wrong_shape_are_logged_at_most_once_a_second(stepped_node, caplog):
    """A driver that sends every frame short of a joint: each counted, but the log warns once a second."""
    frames = walking_frames(1, 100, START)  # 4 s
    for frame in frames:
        frame.positions = frame.positions[:16]
    counters = drive(stepped_node(Collect()), frames)
    assert counters["errors"] == 100
    warnings = [r.getMessage() for r in caplog.records if r.name == "skelcast.node.runner" and r.levelno == logging.WARNING]
    assert [w.split(" (")[-1] for w in warnings] == ["1 such frames so far)", "26 such frames so far)",
                                                     "51 such frames so far)", "76 such frames so far)"]
    assert warnings[0] == "dropped a frame of track 1: positions must be (17, 3), got (16, 3) (1 such frames so far)"


def test_an_inf_coordinate_is_one_missing_joint_not_a_lost_frame(stepped_node, caplog):
    frames = walking_frames(1, 40, START)
    frames[35].positions[13, 0] = np.inf  # the left wrist of one frame
    out = Collect()
    turned = SensorTransform.from_config([0.0, 0.0, 90.0], [1.0, 2.0, 0.0])  # inf x 0 would spread NaN
    counters = drive(stepped_node(out, turned), frames)
    people = tracked_people(out)
    assert len(people) == 11 and counters["errors"] == 0  # the track went on: no reset, no frame lost
    assert all(np.isfinite(p["forecast"]).all() for p in people)
    at_inf = people[35 - 29]
    assert at_inf["imputed"].tolist() == [j == 13 for j in range(17)]  # that joint only, the node's guess
    assert out.kind("status")[-1]["rejected"] == {"nonfinite_joints": 1, "workspace_frames": 0, "speed_joints": 0,
                                                   "forecasts": 0}
    assert "track 1: joints left_wrist had a non-finite coordinate, taken as missing" in caplog.text


@pytest.mark.parametrize("how", ["one frame x 1e6", "every frame + 1 km"])
def test_frames_outside_the_workspace_are_dropped_counted_and_never_forecast(stepped_node, caplog, how):
    frames = walking_frames(1, 40, START)
    for frame in frames[10:11] if how == "one frame x 1e6" else frames:
        frame.positions = frame.positions * 1e6 if how == "one frame x 1e6" else frame.positions + [1000.0, 0, 0]
    out = Collect()
    counters = drive(stepped_node(out), frames)
    rejected = out.kind("status")[-1]["rejected"]
    people = tracked_people(out)
    if how == "one frame x 1e6":  # the frame is dropped, the track interpolates across its 40 ms
        assert rejected["workspace_frames"] == 1 and len(people) == 11
        assert max(np.abs(p["forecast"]).max() for p in people) < 5.0
    else:
        assert rejected["workspace_frames"] == 40 and people == [] and not out.kind("forecast")
    assert counters["frames_in"] == 40 and "is outside the workspace (|x|, |y| <= 50 m, z -3 to 6 m)" in caplog.text
    assert len([r for r in caplog.records if "outside the workspace" in r.getMessage()]) == 1  # once a second


def test_a_joint_faster_than_a_person_is_taken_as_missing(stepped_node, caplog):
    frames = walking_frames(1, 40, START)
    frames[33].positions[16] += [0.0, 4.0, 0.0]  # the right wrist 4 m aside for 40 ms: 100 m/s
    out = Collect()
    drive(stepped_node(out), frames)
    people = tracked_people(out)
    assert len(people) == 11 and people[33 - 29]["imputed"][16] and not people[33 - 29]["imputed"][:16].any()
    assert np.abs(people[33 - 29]["observed"][16, 1]) < 0.01  # carried with the body, not 4 m aside
    assert out.kind("status")[-1]["rejected"]["speed_joints"] == 1
    assert "joints right_wrist moved up to 100 m/s since the previous frame (at most 60 m/s)" in caplog.text


class Broken:
    """The baseline model, its forecast replaced: NaN, or thrown 1e8 m away."""

    def __init__(self, how):
        self.forecaster, self.how = PositionsForecaster(MODEL), how
        self.horizon, self.radius, self.takes_missing = 10, self.forecaster.radius, False
        self.window_radius, self.describe = None, self.forecaster.describe
        self.safety_scores = self.forecaster.safety_scores

    def predict(self, history):
        forecast = self.forecaster.predict(history)["forecast"]
        return {"forecast": np.full_like(forecast, np.nan) if self.how == "nan" else forecast + 1e8}


@pytest.mark.parametrize("how, why", [
    ("nan", "is not finite"),
    ("far", "reaches 1.732e+08 m from the observed pose (at most 60 m/s)"),
])
def test_an_impossible_forecast_is_never_published(stepped_node, caplog, how, why):
    caplog.set_level("INFO")
    out = Collect()
    counters = drive(stepped_node(out, forecaster=Broken(how)), walking_frames(1, 40, START))
    assert tracked_people(out) == [] and not out.kind("forecast") and counters["published"] == 0
    status = out.kind("status")[-1]
    assert status["rejected"]["forecasts"] == 11 and status["published"] == 0
    assert f"track 1: the model's forecast {why}" in caplog.text and "not published" in caplog.text
    assert "rejected {'forecasts': 11}" in caplog.text  # the status line says so


@pytest.mark.slow
def test_the_demo_clip_is_never_refused(stepped_node, demo_frames):
    out = Collect()
    frames = [dataclasses.replace(f, positions=f.positions.copy()) for f in demo_frames]
    drive(stepped_node(out, forecaster=PositionsForecaster(SHIPPED_MODEL)), frames)
    assert set(out.kind("status")[-1]["rejected"].values()) == {0}
    assert len(tracked_people(out)) > 800


@pytest.mark.slow
def test_human36m_and_cmu_are_never_refused(data_root):
    from types import SimpleNamespace

    from skelcast.model.data.mocap import cmu_files, cmu_positions, h36m_positions
    from skelcast.node.config import packaged_config
    from skelcast.node.plausibility import Plausibility

    plausibility = Plausibility(packaged_config().node)
    files = sorted((data_root / "h3.6m" / "dataset").glob("S*/*.txt*"))
    sequences = [h36m_positions(p) for p in files] + [cmu_positions(p) for p in cmu_files(data_root / "cmu/train")]
    assert len(sequences) > 100
    for sequence in sequences:
        previous = SimpleNamespace(last_frame_ns=None, last_frame_positions=None)
        for k, pose in enumerate(sequence):
            frame = SkeletonFrame(k * 40_000_000, plausibility.finite_joints(pose[None], [0])[0], np.ones(17), 0)
            assert not plausibility.outside_workspace(frame.positions[None], [0]).any()
            assert np.array_equal(plausibility.without_jumps(frame, previous), frame.positions, equal_nan=True)
            previous = SimpleNamespace(last_frame_ns=frame.capture_time_ns, last_frame_positions=frame.positions)
    assert set(plausibility.rejected.values()) == {0}


def test_latency_is_never_negative_when_frames_are_stamped_ahead_of_the_host_clock():
    """A replay at rate 0 stamps frames on the clip's own timeline, which runs ahead of the host clock."""
    from skelcast.drivers.replay import ReplayDriver
    from skelcast.model.data.demo_clip import DEMO_CLIP

    out = Collect()
    node = Node(ReplayDriver(DEMO_CLIP, rate=0, loop=False), PositionsForecaster(MODEL), out,
                SensorTransform.identity(), lost_after_s=0.1, queue_wait_s=0.001)
    node.run()
    latency = out.kind("status")[-1]["latency_ms"]
    assert out.kind("status")[-1]["published"] > 800
    assert 0 <= latency["p50"] <= latency["max"] < 10_000, latency  # not minus the clip's 37 s


def test_one_calibration_call_for_many_tracks_scores_as_one_call_per_entry_in_order():
    from skelcast.node.calibration import RadiusCalibration
    from skelcast.node.config import packaged_config

    rng = np.random.default_rng(3)
    n = 200
    steps = rng.integers(0, 10, n)
    predicted, truth = rng.normal(size=(n, 17, 3)), rng.normal(size=(n, 17, 3))
    radius = rng.uniform(0.5, 3.0, (n, 17))
    seen = rng.random((n, 17)) < 0.8
    seen[5] = False  # nothing seen at that tick: scores nothing
    coverage = packaged_config().node.radius_target_coverage
    together, one_by_one = RadiusCalibration(10, coverage, 0.3), RadiusCalibration(10, coverage, 0.3)
    model_radius = radius / 2
    together.score(steps, predicted, radius, model_radius, truth, seen)
    for i in range(n):
        one_by_one.score(steps[i:i + 1], predicted[i:i + 1], radius[i:i + 1], model_radius[i:i + 1], truth[i:i + 1],
                         seen[i:i + 1])
    assert together.alpha.min() == 0.0  # the clip was reached on the way: order matters there
    np.testing.assert_array_equal(together.alpha, one_by_one.alpha)
    np.testing.assert_array_equal(together.scored, one_by_one.scored)
    np.testing.assert_array_equal(together.covered, one_by_one.covered)
    np.testing.assert_array_equal(together.scale, one_by_one.scale)
    assert together.state() == one_by_one.state()
    assert together.scored.sum() == seen.sum()
