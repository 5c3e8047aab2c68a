"""The streaming node: driver frames -> per-track 25 Hz buffers -> one batched forecast per tick -> messages.

The node's logic is one method, `Node.step(frames, now_ns, timer_ns)`: it moves frames to the world frame,
feeds the track buffers and, for every grid tick that completed a window, runs the model once for all tracks
at that tick; then it moves silent tracks along their lifecycle and sends meta and status when they are
due. It never waits and reads no clock but for the stamps it publishes, so a test drives it with a fake
clock, frame by frame. Its two times: `now_ns` is host epoch time, that of capture stamps (how old a frame
is) and of what it stamps; `timer_ns`, on a monotonic clock in `run`, times everything it does when due (status,
the grid period, coasting and loss, state saving, the input's health), so a host clock stepped back (NTP, a
clock set by hand) silences none of it. `Node.run` is the pump around it (node/pump.py): a reader thread
pulls frames from the driver into a bounded queue, and the main thread hands what it finds there to `step`.

The model decides how a track is buffered (node/track_buffer.py): one that takes missing joints gets
NaN for what was not seen, holes up to `max_gap_s` bridged and a forecast from `min_history` seen ticks;
any other gets imputed joints, a restart after a 100 ms hole and a full window first.

Impossible input never reaches a track and an impossible forecast is never published (node/plausibility.py:
non-finite joints, frames outside the workspace, joints faster than a person, non-finite or runaway forecasts;
counted in status `rejected`).

Every frame dropped is counted once, by why (stale, out of order, outside the workspace, bad, or dropped in the
driver), and status `input` says when for a second everything that arrived was dropped (node/input_health.py).

The track lifecycle (tracked, coasting, lost; `warming` in status) is node/tracks.py's.

Every published forecast is scored when its steps' truth arrives (node/scoring.py).
"""

import gc
import logging
import threading
import time
import uuid
from collections import Counter, deque

import numpy as np

from skelcast.model.runtime.contract import JOINT_NAMES, SkeletonFrame
from skelcast.model.runtime.rate import FRAME_NS
from skelcast.node.calibration import BodyCalibration, RadiusCalibration
from skelcast.node.config import NodeSettings, SafetySettings, node_settings
from skelcast.node.experts import ExpertMixture, baseline_forecasts
from skelcast.node.input_health import InputHealth
from skelcast.node.messages import Forecast, Latency, Meta, Person, Status
from skelcast.node.plausibility import Plausibility
from skelcast.node.pump import DriverReader, collected_between_ticks
from skelcast.node.scoring import BodyScore, due_steps, score_steps
from skelcast.node.sensor_state import STATE_EVERY_NS, load_sensor_state, save_sensor_state
from skelcast.node.track_buffer import TrackBuffer
from skelcast.node.tracks import Track, advance_lifecycle, status_state

log = logging.getLogger(__name__)

JOINTS_XYZ = (len(JOINT_NAMES), 3)
WARN_EVERY_NS = 1_000_000_000  # a kind of bad frame is logged at most this often (status counts every one)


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
        self._start_learning()
        self.state_path = settings.state_path  # what the node learned of its sensor, kept (None: not kept)
        self._next_state_ns = None
        if self.state_path is not None:
            self.load_state()
        self.status_every_ns = int(settings.status_every_s * 1e9)
        self.clock = clock  # the host clock (epoch ns) of the stamps the node publishes, and of run()
        self.timer_clock = timer_clock  # run(): the monotonic clock (ns) its timers run on
        self.session = uuid.uuid4().hex[:12]
        self.tracks = {}
        self.stop_event = threading.Event()
        self.reader = DriverReader(driver, self.stop_event, queue_wait_s, self._driver_failed)
        self.seq = 0
        self.counters = {"frames_in": 0, "dropped_stale": 0, "dropped_out_of_order": 0, "published": 0, "errors": 0}
        self.input_health = InputHealth()
        self._bad_frames, self._warned_ns = Counter(), {}  # per kind of bad frame: how many, when last logged
        self._driver_drops = (0, 0)  # the driver's errors and clock outliers at the last step
        self.latencies_ms = deque(maxlen=1000)  # the status percentiles' window
        self._window_counts = (0, 0)  # frames_in, published at the last status
        self._last_status_ns = 0
        self._next_status_ns = self._next_period_ns = None  # set by the first step
        self.driver_error = None  # why the driver stopped, when it failed

    def _start_learning(self):
        """What the node learns of its sensor, from nothing: radius calibration, expert mixture, body scores."""
        horizon, s = self.forecaster.horizon, self.settings
        self.calibration = RadiusCalibration(horizon, s.radius_target_coverage, s.radius_learning_rate)
        self.experts = ExpertMixture(horizon, s.expert_learning_rate, s.expert_memory_s)
        self.body = BodyCalibration(self.safety.miss_rate, self.forecaster.safety_scores)

    # --- the node's logic: one step at a time -------------------------------------------------------
    def step(self, frames: list[SkeletonFrame], now_ns: int, timer_ns: int | None = None) -> None:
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
        coasting, lost = advance_lifecycle(self.tracks, timer_ns, self.coast_after_ns, self.lost_after_ns)
        people = lost + (coasting if period_elapsed else [])
        if people:  # a lost track's last forecast once more, a coasting one's once per grid period
            self._publish_forecast(max(p.origin_ns for p in people), people)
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

    def process(self, frames: list[SkeletonFrame], now_ns: int, timer_ns: int | None = None) -> None:
        """Buffer `frames`, scoring the forecasts each completed tick is the truth for, and forecast every tick
        they completed: one model call and one message per tick. (The times as step()'s.)"""
        pending, due = {}, []  # tick -> [(track, window snapshot)]; forecast steps to score, in arrival order
        for frame, ticks in self._ingest(frames, now_ns, now_ns if timer_ns is None else timer_ns):
            track = self.tracks[frame.track_id]
            for tick in ticks:
                due_steps(track.buffer, tick, track.published, due)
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
                present=present_pose, safety_radius=self.body.safety_radius(model_radii[k]))
            entry = (track.person, model_radii[k], experts[:, k], BodyScore())
            # A later frame of this batch may already hold the truth of its first steps.
            for truth_tick in range(tick_ns + FRAME_NS, track.buffer.last_tick_ns + 1, FRAME_NS):
                due_steps(track.buffer, truth_tick, [entry], due)
            track.published.append(entry)
            people.append(track.person)
            forecast.append(snapshot)
        self._score(due)
        if not people:
            return
        self._publish_forecast(tick_ns, people)
        now = self.clock()
        self.latencies_ms.extend((now - snapshot["completed_by_ns"]) / 1e6 for snapshot in forecast)

    def _score(self, due):
        score_steps(due, self.calibration, self.experts, self.body, self.forecaster.horizon)

    def _model_radius(self, seen_histories):
        """(N, H, 17) metres: the model's radius of each window (its seen joints, NaN elsewhere), unscaled."""
        if self.forecaster.window_radius is None:
            return np.broadcast_to(self.forecaster.radius, (len(seen_histories), *self.forecaster.radius.shape))
        return self.forecaster.window_radius(np.stack(seen_histories))

    def _publish_forecast(self, origin_ns, people):
        publish_ns = self.clock()
        message = Forecast(origin_ns=origin_ns, seq=self.seq, publish_ns=publish_ns, session=self.session,
                           source=self.driver.name, horizon=self.forecaster.horizon,
                           model=self.forecaster.describe(), people=people).encode()
        self.publisher.send(message)
        self._record(lambda: self.recorder.write_forecast(message.partition(b" ")[2], publish_ns))
        self.seq += 1
        self.counters["published"] += 1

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

    def load_state(self) -> None:
        """Start from what was learned of this sensor and saved at `state_path` (node/sensor_state.py); a file that
        does not fit is reported and the node starts fresh."""
        if not load_sensor_state(self.state_path, self.forecaster.describe()["sha256"], self.calibration,
                                 self.experts, self.body):
            self._start_learning()

    def save_state(self) -> None:
        """Save what was learned of this sensor to `state_path`; a failure is logged and counted, the node goes on."""
        if not save_sensor_state(self.state_path, self.forecaster.describe()["sha256"], self.calibration,
                                 self.experts, self.body):
            self.counters["errors"] += 1

    def meta(self) -> Meta:
        return Meta(horizon=self.forecaster.horizon, model=self.forecaster.describe(), miss_rate=self.body.miss_rate)

    def status(self, timer_ns: int) -> Status:
        seconds = max((timer_ns - self._last_status_ns) / 1e9, 1e-9) if self._last_status_ns else None
        frames, published = self._window_counts
        states = {}
        for track in self.tracks.values():
            state = status_state(track)
            states[state] = states.get(state, 0) + 1
        status = Status(
            input_hz=(self.counters["frames_in"] - frames) / seconds if seconds else 0.0,
            output_hz=(self.counters["published"] - published) / seconds if seconds else 0.0,
            latency_ms=Latency.of(self.latencies_ms), tracks=states, driver=self.driver.health(), **self.counters,
            rejected=dict(self.plausibility.rejected), radius_calibration=self.calibration.status(),
            experts=self.experts.status(), whole_body=self.body.status(), input=self.input_health.status(timer_ns))
        self._window_counts = (self.counters["frames_in"], self.counters["published"])
        self._last_status_ns = timer_ns
        return status

    def send_status(self, timer_ns: int) -> None:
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
    def _driver_failed(self, message):
        self.counters["errors"] += 1
        self.driver_error = message

    def run(self) -> dict[str, int]:
        """Run until stop() or the driver ends and its tracks are lost; returns the counters. Garbage is collected
        once per status period (node/pump.py `collected_between_ticks`)."""
        with collected_between_ticks():
            self.reader.start()
            while not self.stop_event.is_set():
                frames = self.reader.drain()
                self.step(frames, self.clock(), self.timer_clock())
                if self.reader.done and not self.tracks:
                    break
        self.stop()
        self.send_status(self.timer_clock())
        return dict(self.counters)

    def stop(self) -> None:
        """Stop the driver and the reader, close the recorder, save the sensor state."""
        self.stop_event.set()
        self.driver.stop()
        self.reader.join()
        if self.recorder is not None:
            self._record(self.recorder.close)
            self.recorder = None
        if self.state_path is not None:
            self.save_state()
