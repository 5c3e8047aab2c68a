"""The streaming node: driver frames -> per-track 25 Hz buffers -> one batched forecast per tick -> messages.

The node's logic is one method, `Node.step(frames, now_ns, timer_ns)`: it moves frames to the world frame,
feeds the track buffers and, for every grid tick that completed a window, runs the model once for all tracks
at that tick; then it moves silent tracks along their lifecycle and sends meta and status when they are
due. It never waits and reads no clock but for the stamps it publishes, so a test drives it with a fake
clock, frame by frame. Its two times: `now_ns` is host epoch time, that of capture stamps (how old a frame
is) and of what it stamps; `timer_ns`, on a monotonic clock in `run`, times everything it does when due (status,
the grid period, coasting and loss, state saving, the input's health), so a host clock stepped back (NTP, a
clock set by hand) silences none of it. `Node.run` is the pump around it: a reader thread pulls frames from the driver
into a bounded queue (memory stays bounded; a full queue holds the driver back, and frames that waited
too long are dropped as stale and counted), and the main thread hands what it finds there to `step`,
waiting at most `queue_wait_s` for a frame when there is none.

Track lifecycle, on the timer clock: `tracked` while frames arrive; `coasting` after `coast_after_s`
without one (its last forecast is re-published on each grid period, flagged); `lost` after
`lost_after_s` (published once, then forgotten). With a model that takes missing joints, status calls a
tracked track `warming` while fewer than HISTORY of its window's ticks were seen: not forecast yet, or
forecast from a short or holed history. (With any other model status is as it was: `tracked` from the
first frame, though the first forecast waits for a full window.)

The model decides how a track is buffered (node/track_buffer.py): one that takes missing joints gets
NaN for what was not seen, holes up to `max_gap_s` bridged and a forecast from `min_history` seen ticks;
any other gets imputed joints, a restart after a 100 ms hole and a full window first.

Impossible input never reaches a track and an impossible forecast is never published (node/plausibility.py:
non-finite joints, frames outside the workspace, joints faster than a person, non-finite or runaway forecasts;
counted in status `rejected`).

Every frame dropped is counted once, by why (stale, out of order, outside the workspace, bad, or dropped in the
driver), and status `input` says when for a second everything that arrived was dropped (node/input_health.py).

Each forecast's radius is the model's for that window (model/runtime/window_radius.py: wider for a fast, noisy,
holed or short history), and every published forecast is scored when its steps' truth arrives, the
radius rescaled online to cover `radius_target_coverage` of the joints at each step
(node/calibration.py). Each forecast also gets a whole-body set, `safety_radius`: the model's radius times one
scale, the conformal quantile at `miss_rate` of recent forecasts' largest normalised errors (node/calibration.py
BodyCalibration), so that the whole person over the whole horizon lies inside it but for that miss rate. Each
track keeps its last H forecasts for the scoring (H the horizon: an older one has no step left), and a lost
track's go with it.
"""

import gc
import json
import logging
import os
import queue
import threading
import time
import uuid
from collections import Counter, deque
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from skelcast.model.runtime.contract import JOINT_NAMES
from skelcast.model.runtime.rate import FRAME_NS
from skelcast.node.calibration import BodyCalibration, RadiusCalibration
from skelcast.node.config import NodeSettings, SafetySettings, node_settings
from skelcast.node.experts import ExpertMixture, baseline_forecasts
from skelcast.node.input_health import InputHealth
from skelcast.node.messages import Forecast, Latency, Meta, Person, Status
from skelcast.node.plausibility import Plausibility
from skelcast.node.track_buffer import TrackBuffer

log = logging.getLogger(__name__)

QUEUE_FRAMES = 256
STATE_FORMAT = "skelcast/sensor_state/1"
STATE_EVERY_NS = 10_000_000_000  # how often the sensor state is saved while the node runs (and at stop)
JOINTS_XYZ = (len(JOINT_NAMES), 3)
WARN_EVERY_NS = 1_000_000_000  # a kind of bad frame is logged at most this often (status counts every one)


@contextmanager
def collected_between_ticks():
    """Python's automatic garbage collection off, and what exists now (modules, the model, the config) frozen out
    of it, while the node runs; Node.step collects once per status period instead, just after a tick's work.
    Left automatic, a collection falls inside a tick now and then: one track's p99 arrival-to-publish went from
    2.76-2.80 to 2.32-2.74 ms with this (`skelcast bench --tracks 1 --ticks 1000`, three runs each)."""
    gc.freeze()
    gc.disable()
    try:
        yield
    finally:
        gc.enable()
        gc.unfreeze()


@dataclass
class BodyScore:
    """One published forecast's largest normalised error over its steps scored so far."""

    value: float = 0.0


@dataclass
class Track:
    buffer: TrackBuffer
    # The last H forecasts published, to score as their steps' ticks arrive: (Person, the model's radius (H, 17)
    # before the online scale, the experts' forecasts (E, H, 17, 3), its BodyScore).
    published: deque
    state: str = "tracked"
    last_arrival_ns: int = 0  # timer clock
    person: Person = None  # the last published entry, for coasting


class Node:
    """The streaming node: a driver's frames in, one forecast message per completed grid tick out (module docstring).

    `driver` yields the frames, `forecaster` (node/forecaster.py) forecasts stacked windows, `publisher` sends the
    encoded messages, `transform` moves the driver's frames into the world frame. `settings` ([node]) and `safety`
    ([safety]) are the packaged config's when None, with `changes` of their fields by name (e.g. `max_age_s=1e9`).
    `clock` is the host's epoch clock of the published stamps, `timer_clock` the monotonic clock of `run`'s
    timers; `recorder` (model/data/recording.py RecordingWriter) records input frames and forecasts;
    `queue_wait_s` is how long one look at `run`'s queue waits for a frame.
    """

    def __init__(self, driver, forecaster, publisher, transform, settings: NodeSettings | None = None,
                 safety: SafetySettings | None = None, *, clock=time.time_ns, timer_clock=time.monotonic_ns,
                 recorder=None, queue_wait_s: float = 0.01, **changes):
        settings, safety = node_settings(settings, safety, **changes)
        self.driver, self.forecaster, self.publisher, self.transform = driver, forecaster, publisher, transform
        self.settings, self.safety = settings, safety
        self.recorder = recorder  # a model.recording.RecordingWriter: input frames and forecasts, or None
        self.plausibility = Plausibility(settings)  # refuses impossible frames, joints and forecasts
        self.coast_after_ns, self.lost_after_ns = int(settings.coast_after_s * 1e9), int(settings.lost_after_s * 1e9)
        self.max_age_ns = int(settings.max_age_s * 1e9)
        # How a model that takes missing joints is buffered.
        self.max_gap_ns, self.min_history = int(settings.max_gap_s * 1e9), settings.min_history
        horizon = forecaster.horizon
        self.calibration = RadiusCalibration(horizon, settings.radius_target_coverage, settings.radius_learning_rate)
        self.experts = ExpertMixture(horizon, settings.expert_learning_rate, settings.expert_memory_s)
        self.body = BodyCalibration(safety.miss_rate, forecaster.safety_scores)
        self.state_path = settings.state_path  # what the node learned of its sensor, kept (None: not kept)
        self._next_state_ns = None
        if self.state_path is not None:
            self.load_state()
        self.status_every_ns = int(settings.status_every_s * 1e9)
        self.clock = clock  # the host clock (epoch ns) of the stamps the node publishes, and of run()
        self.timer_clock = timer_clock  # run(): the monotonic clock (ns) its timers run on
        self.queue_wait_s = queue_wait_s  # run(): how long one look at the queue waits for a frame
        self.session = uuid.uuid4().hex[:12]
        self.tracks = {}
        self.queue = queue.Queue(maxsize=QUEUE_FRAMES)
        self.stop_event = threading.Event()
        self.seq = 0
        self.counters = {"frames_in": 0, "dropped_stale": 0, "dropped_out_of_order": 0, "published": 0, "errors": 0}
        self.input_health = InputHealth()
        self._bad_frames, self._warned_ns = Counter(), {}  # per kind of bad frame: how many, when last logged
        self._driver_drops = (0, 0)  # the driver's errors and clock outliers at the last step
        self.latencies_ms = deque(maxlen=1000)  # the status percentiles' window
        self._window_counts = (0, 0)  # frames_in, published at the last status
        self._last_status_ns = 0
        self._next_status_ns = self._next_period_ns = None  # set by the first step
        self._reader = None
        self.driver_error = None  # why the driver stopped, when it failed

    # --- the node's logic: one step at a time -------------------------------------------------------
    def step(self, frames, now_ns, timer_ns=None):
        """Everything the node does at host time `now_ns` (epoch) and timer time `timer_ns` (monotonic; default
        `now_ns`, for a fake clock that is both), given the frames that arrived since the last step.

        Buffers `frames` and forecasts every tick they completed; tracks silent for `coast_after_s` are
        coasting (their last forecast re-published once per grid period), for `lost_after_s` lost
        (published once more, then forgotten); meta and status go out every `status_every_s`, from the
        first step on. Never waits.
        """
        timer_ns = now_ns if timer_ns is None else timer_ns
        self.process(frames, now_ns, timer_ns)
        self._watch_driver(timer_ns)
        self.input_health.check(timer_ns)
        if self._next_period_ns is None:
            self._next_period_ns = self._next_status_ns = timer_ns
        period_elapsed = timer_ns >= self._next_period_ns
        if period_elapsed:
            self._next_period_ns = timer_ns + FRAME_NS
        self._update_lifecycle(timer_ns, period_elapsed)
        if timer_ns >= self._next_status_ns:
            self.send_status(timer_ns)
            self._next_status_ns = timer_ns + self.status_every_ns
            if not gc.isenabled():  # run(): collected here, just after a tick's work, not whenever allocations trip it
                gc.collect()
        if self.state_path is not None:
            if self._next_state_ns is not None and timer_ns >= self._next_state_ns:
                self.save_state()
            if self._next_state_ns is None or timer_ns >= self._next_state_ns:
                self._next_state_ns = timer_ns + STATE_EVERY_NS

    def _ingest(self, frames, now_ns, timer_ns):
        """Buffer `frames`, yielding each buffered frame with the grid ticks it completed for its track, right after
        it was added (so the buffer holds it and no later frame). The checks that need no track run on all frames
        at once: one frame at a time they were most of the node's own time with many people. (The times as
        step()'s.)"""
        self.counters["frames_in"] += len(frames)
        shaped = []
        for frame in frames:
            if np.shape(frame.positions) == JOINTS_XYZ:
                shaped.append(frame)
            else:
                self._warn("shape", timer_ns, "dropped a frame of track %s: positions must be %s, got %s",
                           frame.track_id, JOINTS_XYZ, np.shape(frame.positions))
                self._drop("errors", timer_ns, f"positions {np.shape(frame.positions)}")
        if not shaped:
            return
        ids = [frame.track_id for frame in shaped]
        world = self.transform.apply(self.plausibility.finite_joints([frame.positions for frame in shaped], ids))
        outside = self.plausibility.outside_workspace(world, ids)
        if outside.any():  # counted in status rejected by plausibility
            self.input_health.dropped("rejected.workspace_frames", timer_ns, int(outside.sum()))
        for frame, positions, dropped in zip(shaped, world, outside):
            frame.positions, frame.frame_id = positions, "world"
            if dropped:  # not recorded either, or no replay could read it
                continue
            self._record(lambda frame=frame: self.recorder.write(frame, publish_time_ns=now_ns))
            if now_ns - frame.capture_time_ns > self.max_age_ns:
                self._drop("dropped_stale", timer_ns, f"the newest {(now_ns - frame.capture_time_ns) / 1e9:.3g} s old")
                continue
            track = self.tracks.get(frame.track_id)
            if track is None:
                track = self.tracks[frame.track_id] = Track(self._new_buffer(frame.track_id),
                                                            deque(maxlen=self.forecaster.horizon))
            frame.positions = self.plausibility.without_jumps(frame, track.buffer)
            buffer = track.buffer
            late, bad = buffer.rejected_out_of_order, buffer.rejected_nonfinite
            try:
                ticks = buffer.add(frame)
            except ValueError as exc:
                self._warn("buffer", timer_ns, "dropped a frame of track %s: %s", frame.track_id, exc)
                self._drop("errors", timer_ns, str(exc))
                continue
            if buffer.rejected_out_of_order > late:  # its capture time is not after the track's newest
                behind_s = (buffer.last_frame_ns - frame.capture_time_ns) / 1e9
                self._drop("dropped_out_of_order", timer_ns, f"the newest {behind_s:.3g} s before its track's newest")
                continue
            if buffer.rejected_nonfinite > bad:
                self._drop("errors", timer_ns, "a capture time that is no int, or a non-finite confidence")
                continue
            track.last_arrival_ns, track.state = timer_ns, "tracked"
            self.input_health.used(timer_ns)
            if ticks:
                yield frame, ticks

    def _warn(self, kind, timer_ns, message, *args):
        """Log one bad frame of `kind` at WARNING, at most once per WARN_EVERY_NS for each kind, with how many of it
        came so far: a driver that sends them at 25 Hz must not flood the log."""
        self._bad_frames[kind] += 1
        last = self._warned_ns.get(kind)
        if last is None or timer_ns - last >= WARN_EVERY_NS:
            self._warned_ns[kind] = timer_ns
            log.warning(message + " (%d such frames so far)", *args, self._bad_frames[kind])

    def _drop(self, counter, timer_ns, detail):
        """One frame dropped: counted in `counter`, and told to the input health."""
        self.counters[counter] += 1
        self.input_health.dropped(counter, timer_ns, detail=detail)

    def _watch_driver(self, timer_ns):
        """Tell the input health what the driver dropped since the last step (while connected: a driver counts
        its failures to connect as errors too, and those are no input)."""
        health = self.driver.health()
        errors, outliers = self._driver_drops
        self._driver_drops = (health.errors, health.clock_outliers)
        if health.connected and health.errors > errors:
            self.input_health.dropped("driver.errors", timer_ns, health.errors - errors, health.last_error)
        if health.clock_outliers > outliers:
            self.input_health.dropped("driver.clock_outliers", timer_ns, health.clock_outliers - outliers)

    def _new_buffer(self, track_id):
        if self.forecaster.takes_missing:
            return TrackBuffer(track_id, impute=False, max_gap_ns=self.max_gap_ns, min_history=self.min_history)
        return TrackBuffer(track_id)

    def process(self, frames, now_ns, timer_ns=None):
        """Buffer `frames`, scoring the forecasts each completed tick is the truth for, and forecast every tick
        they completed: one model call and one message per tick. (The times as step()'s.)"""
        pending, due = {}, []  # tick -> [(track, window snapshot)]; forecast steps to score, in arrival order
        for frame, ticks in self._ingest(frames, now_ns, now_ns if timer_ns is None else timer_ns):
            track = self.tracks[frame.track_id]
            for tick in ticks:
                self._due(track, tick, track.published, due)
            # A frame that completes several ticks (a drop, a slow sensor) is forecast from the newest.
            if track.buffer.ready and track.buffer.last_tick_ns == ticks[-1]:
                pending.setdefault(ticks[-1], []).append((track, self._snapshot(track, frame, now_ns)))
        self._score(due)
        for tick in sorted(pending):
            self._forecast_tick(tick, pending[tick])

    @staticmethod
    def _snapshot(track, frame, now_ns):
        buffer = track.buffer
        history, imputed = buffer.window_positions(), buffer.window_imputed()
        return {"history": history, "observed": buffer.newest_positions(),
                "seen_history": np.where(imputed[..., None], np.nan, history),
                "confidence": buffer.newest_confidence(), "imputed": imputed[-1],
                "history_ticks": buffer.seen_ticks, "last_seen_ns": buffer.last_frame_ns,
                # Latency runs from the capture, or from the arrival of a frame stamped later than that (a replay
                # faster than real time, a sensor clock ahead of the host's): never negative.
                "completed_by_ns": min(frame.capture_time_ns, now_ns)}

    def _forecast_tick(self, tick_ns, entries):
        """One model call for every track whose window ended at `tick_ns`, one message."""
        histories = np.stack([snapshot["history"] for _, snapshot in entries])
        outputs = self.forecaster.predict(histories)
        experts = baseline_forecasts(histories, outputs["forecast"])
        published = self.experts.combine(experts) if self.experts.learning_rate else outputs["forecast"]
        present = outputs.get("present", [None] * len(entries))
        model_radii = self._model_radius([snapshot["seen_history"] for _, snapshot in entries])
        radii = self.calibration.scaled(model_radii)
        possible = self.plausibility.possible_forecasts(
            [track.buffer.track_id for track, _ in entries], np.stack([snapshot["observed"] for _, snapshot in entries]),
            published, outputs.get("present"))
        people, forecast, due = [], [], []
        for k, ((track, snapshot), predicted, present_pose, radius, publish) in enumerate(
                zip(entries, published, present, radii, possible)):
            if not publish:  # counted and logged; a planner never gets it, the track keeps its last forecast
                continue
            track.person = Person(
                track_id=track.buffer.track_id, state="tracked", last_seen_ns=snapshot["last_seen_ns"],
                observed=snapshot["observed"], confidence=snapshot["confidence"], imputed=snapshot["imputed"],
                forecast=predicted, radius=radius, origin_ns=tick_ns, history_ticks=snapshot["history_ticks"],
                present=present_pose, safety_radius=self.body.scaled(model_radii[k]))
            entry = (track.person, model_radii[k], experts[:, k], BodyScore())
            # A later frame of this batch may already hold the truth of its first steps.
            for truth_tick in range(tick_ns + FRAME_NS, track.buffer.last_tick_ns + 1, FRAME_NS):
                self._due(track, truth_tick, [entry], due)
            track.published.append(entry)
            people.append(track.person)
            forecast.append(snapshot)
        self._score(due)
        if not people:
            return
        self._publish_forecast(tick_ns, people)
        now = self.clock()
        self.latencies_ms.extend((now - snapshot["completed_by_ns"]) / 1e6 for snapshot in forecast)

    def _model_radius(self, seen_histories):
        """(N, H, 17) metres: the model's radius of each window (its seen joints, NaN elsewhere), unscaled."""
        if self.forecaster.window_radius is None:
            return np.broadcast_to(self.forecaster.radius, (len(seen_histories), *self.forecaster.radius.shape))
        return self.forecaster.window_radius(np.stack(seen_histories))

    @staticmethod
    def _due(track, tick_ns, forecasts, due):
        """Append to `due` each step of `forecasts` (the track's (Person, experts) entries) that falls on
        `tick_ns`, with what was seen there."""
        truth = track.buffer.seen_at(tick_ns)
        if truth is None:  # the track restarted since
            return
        for person, model_radius, experts, body_score in forecasts:
            step = (tick_ns - person.origin_ns) // FRAME_NS - 1  # step k: origin + (k + 1) dt
            if 0 <= step < len(person.forecast):
                due.append((step, person.forecast[step], person.radius[step], model_radius[step], experts[:, step],
                            body_score, *truth))

    def _score(self, due):
        """Score the `due` forecast steps against their truth: one call each to the radius calibration, the
        expert mixture and the whole-body calibration, for all tracks."""
        if due:
            steps, predicted, radius, model_radius, experts, body_scores, truth, seen = zip(*due)
            steps, predicted, truth, seen = np.array(steps), np.stack(predicted), np.stack(truth), np.stack(seen)
            model_radius = np.stack(model_radius)
            self.calibration.score(steps, predicted, np.stack(radius), model_radius, truth, seen)
            self.experts.score(steps, np.stack(experts), predicted, truth, seen)
            self._score_bodies(steps, predicted, model_radius, truth, seen, body_scores)

    def _score_bodies(self, steps, predicted, model_radius, truth, seen, body_scores):
        """Raise each scored forecast's BodyScore to its largest normalised error at the seen joints of this step;
        a forecast whose last step this is hands its score to the whole-body calibration."""
        normalised = np.linalg.norm(predicted - truth, axis=-1) / np.maximum(model_radius, 1e-6)
        worst = np.where(seen & np.isfinite(normalised), normalised, 0.0).max(axis=1)
        finished = []
        for step, value, body_score in zip(steps.tolist(), worst.tolist(), body_scores):
            body_score.value = max(body_score.value, value)
            if step == self.forecaster.horizon - 1:
                finished.append(body_score.value)
        self.body.add(finished)

    def _publish_forecast(self, origin_ns, people):
        publish_ns = self.clock()
        message = Forecast(origin_ns=origin_ns, seq=self.seq, publish_ns=publish_ns, session=self.session,
                           source=self.driver.name, horizon=self.forecaster.horizon,
                           model=self.forecaster.describe(), people=people).encode()
        self.publisher.send(message)
        self._record(lambda: self.recorder.write_forecast(message.partition(b" ")[2], publish_ns))
        self.seq += 1
        self.counters["published"] += 1

    def _update_lifecycle(self, timer_ns, period_elapsed):
        coasting, lost = [], []
        for track_id, track in list(self.tracks.items()):
            silent = timer_ns - track.last_arrival_ns
            if silent > self.lost_after_ns:
                lost.append(track.person.with_state("lost") if track.person else None)
                del self.tracks[track_id]
            elif silent > self.coast_after_ns:
                track.state = "coasting"
                if track.person:
                    coasting.append(track.person.with_state("coasting"))
        people = [p for p in lost if p] + (coasting if period_elapsed else [])
        if people:
            self._publish_forecast(max(p.origin_ns for p in people), people)

    def _record(self, write):
        """Run one recorder write; a failing recorder (disk full) is reported and switched off, the node goes on."""
        if self.recorder is None:
            return
        try:
            write()
        except (OSError, ValueError) as exc:
            log.error("recording to %s failed, recording stopped: %s", self.recorder.path, exc)
            self.counters["errors"] += 1
            self.recorder = None

    def load_state(self):
        """Start from the radius calibration, expert weights and body scores saved for this sensor at `state_path`. A
        file that does not fit (unreadable, another model, another horizon) is reported and the node starts fresh:
        wide radii and the model trusted, which is safe."""
        try:
            state = json.loads(self.state_path.read_text())
        except FileNotFoundError:
            log.info("no saved sensor state at %s yet: starting uncalibrated", self.state_path)
            return
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            log.warning("cannot read the sensor state %s (%s): starting uncalibrated", self.state_path, exc)
            return
        model = self.forecaster.describe()
        try:
            if not isinstance(state, dict) or state.get("format") != STATE_FORMAT:
                raise ValueError(f"not a {STATE_FORMAT} file")
            if state.get("model_sha256") != model["sha256"]:
                raise ValueError(f"saved for another model (sha256 {str(state.get('model_sha256'))[:12]}, this one "
                                 f"{model['sha256'][:12]})")
            self.calibration.load(state["radius_calibration"])
            self.experts.load(state["experts"])
            self.body.load(state.get("body_scores", []))  # a state saved before the whole-body set has none
        except (ValueError, KeyError, TypeError) as exc:
            log.warning("the sensor state %s does not fit (%s): starting uncalibrated", self.state_path, exc)
            self.calibration = RadiusCalibration(self.forecaster.horizon, self.calibration.target_coverage,
                                                 self.calibration.learning_rate)
            self.experts = ExpertMixture(self.forecaster.horizon, self.experts.learning_rate, self.experts.memory_s)
            self.body = BodyCalibration(self.body.miss_rate, self.forecaster.safety_scores)
            return
        log.info("started from the sensor state saved at %s", self.state_path)

    def save_state(self):
        """Write the radius calibration, expert weights and body scores to `state_path` (atomically); a failure is
        logged and counted, and the node goes on."""
        state = {"format": STATE_FORMAT, "model_sha256": self.forecaster.describe()["sha256"],
                 "radius_calibration": self.calibration.state(), "experts": self.experts.state(),
                 "body_scores": self.body.state()}
        temporary = self.state_path.with_name(self.state_path.name + ".tmp")
        try:
            temporary.write_text(json.dumps(state))
            os.replace(temporary, self.state_path)
        except OSError as exc:
            log.error("cannot save the sensor state to %s: %s", self.state_path, exc)
            self.counters["errors"] += 1

    def meta(self):
        return Meta(horizon=self.forecaster.horizon, model=self.forecaster.describe(), miss_rate=self.body.miss_rate)

    def status(self, timer_ns):
        seconds = max((timer_ns - self._last_status_ns) / 1e9, 1e-9) if self._last_status_ns else None
        frames, published = self._window_counts
        states = {}
        for track in self.tracks.values():
            state = self._status_state(track)
            states[state] = states.get(state, 0) + 1
        status = Status(
            input_hz=(self.counters["frames_in"] - frames) / seconds if seconds else 0.0,
            output_hz=(self.counters["published"] - published) / seconds if seconds else 0.0,
            latency_ms=Latency.of(self.latencies_ms), tracks=states, driver=self.driver.health(), **self.counters,
            rejected=dict(self.plausibility.rejected), radius_calibration=self.calibration.status(),
            experts=self.experts.status(), input=self.input_health.status(timer_ns))
        self._window_counts = (self.counters["frames_in"], self.counters["published"])
        self._last_status_ns = timer_ns
        return status

    @staticmethod
    def _status_state(track):
        """A track's state in status: `warming` while tracked with fewer than a full window of seen ticks, for a
        model that takes missing joints (the buffer does not impute)."""
        if track.state == "tracked" and not track.buffer.impute and track.buffer.seen_ticks < track.buffer.window:
            return "warming"
        return track.state

    def send_status(self, timer_ns):
        """Publish meta and status now, at timer time `timer_ns` (step() does when they are due; run() once more at
        the end)."""
        status = self.status(timer_ns)
        self.publisher.send(self.meta().encode())
        self.publisher.send(status.encode())
        driver = status.driver
        scale = status.radius_calibration.scale
        rejected = {reason: count for reason, count in status.rejected.items() if count}
        log.info("in %.1f Hz (%s), out %.1f Hz, latency p50 %.2f / p99 %.2f ms, tracks %s, radius x%.2f..%.2f, "
                 "stale %d, out of order %d, errors %d, %sdriver %s%s", status.input_hz, status.input.state,
                 status.output_hz, status.latency_ms.p50, status.latency_ms.p99, status.tracks, min(scale), max(scale),
                 status.dropped_stale, status.dropped_out_of_order, status.errors,
                 f"rejected {rejected}, " if rejected else "", driver.state,
                 f" ({driver.last_error})" if driver.state != "running" and driver.last_error else "")

    # --- the pump: a driver thread, a queue, and step() ---------------------------------------------
    def _drain(self):
        """Every frame waiting (None marks the driver's end), after waiting up to queue_wait_s for the first."""
        try:
            frames = [self.queue.get(timeout=self.queue_wait_s)]
        except queue.Empty:
            return []
        while True:
            try:
                frames.append(self.queue.get_nowait())
            except queue.Empty:
                return frames

    def _read_driver(self):
        try:
            for frame in self.driver.frames():
                while not self.stop_event.is_set():
                    try:
                        self.queue.put(frame, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if self.stop_event.is_set():
                    break
        except Exception as exc:  # noqa: BLE001 (a driver failure must reach the status line, not kill the node silently)
            log.error("driver %s failed: %s", self.driver.name, exc)
            self.counters["errors"] += 1
            self.driver_error = f"driver {self.driver.name} failed: {exc}"
        finally:
            self.queue.put(None)  # end of stream

    def run(self):
        """Run until stop() or the driver ends and its tracks are lost; returns the counters. Garbage is collected
        once per status period (`collected_between_ticks`)."""
        finished = False
        with collected_between_ticks():
            self._reader = threading.Thread(target=self._read_driver, name="driver", daemon=True)
            self._reader.start()
            while not self.stop_event.is_set():
                frames = self._drain()
                finished = finished or any(f is None for f in frames)
                self.step([f for f in frames if f is not None], self.clock(), self.timer_clock())
                if finished and not self.tracks and self.queue.empty():
                    break
        self.stop()
        self.send_status(self.timer_clock())
        return dict(self.counters)

    def stop(self):
        self.stop_event.set()
        self.driver.stop()
        if self._reader and self._reader is not threading.current_thread():
            self._reader.join(timeout=2)
        if self.recorder is not None:
            self._record(self.recorder.close)
            self.recorder = None
        if self.state_path is not None:
            self.save_state()
