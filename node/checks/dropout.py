"""`skelcast dropout-check`: how often the node still forecasts when frames go missing, and how well its radius covers.

A session (one or more clips: recordings, or Human3.6M / CMU text files, read by model/data/recording.py
load_frames) is replayed through Node.step on a stepped clock, twice: as it is, and with frames dropped.
The clips of a session follow one another SESSION_GAP_S apart, each clip's people under new track ids
(someone walks in mid-motion, the last one has left), and the list is played again until the session
lasts `min_seconds`: one node throughout, so its radius calibration carries over from clip to clip as it
would in a cell where people come and go. The node is stepped on
every 25 Hz tick from the clip's first frame to its last, whether a frame came or not (so silent tracks
coast as they would live), and each frame arrives 1 ms after the grid tick at or after its capture.

The drops, over the session's capture instants (a dropped instant loses every person's frame of it, as
when the camera loses a frame), from one generator seeded with `seed`: every instant is dropped with
probability `drop_prob`, and for each burst length b one run of b consecutive instants is dropped, the
i-th burst at a random place inside the i-th of len(bursts) equal parts of the session (so bursts never
overlap). For a clip of one person at 25 Hz that is the same as dropping its frames.

Reported per replay: of the 25 Hz ticks that had an input frame of a track (the newest tick at or before
the frame's capture: the one the node forecasts from), the fraction on which a forecast for that track
was published from that tick; and per forecast step, the realised coverage of the published radius (of
every joint-step the node scored during the replay, node/calibration.py, the fraction inside it; the scale
starts at 1, so the replay's first seconds of adaptation count) and the scale at the end. The node runs
with its defaults ([node] max_gap_s 0.4, min_history 8, radius target 0.95, learning rate 0.03).

With `camera_noise` every clip is first seen by a simulated stereo camera (`through_camera`): what a robot
cell's camera would feed the node, before the drops. Coverage is then scored, as in the node, against what
the camera saw at each step (noise included), not against the true joints.
"""

from collections import defaultdict
from dataclasses import dataclass, replace

import numpy as np

from skelcast.drivers.base import Driver, SensorTransform
from skelcast.model.data.recording import RecordingError, load_frames
from skelcast.model.data.sensor import Camera, observe_track
from skelcast.model.runtime.rate import FRAME_NS
from skelcast.node.forecaster import PositionsForecaster
from skelcast.node.protocol import decode
from skelcast.node.runner import Node

ARRIVAL_DELAY_NS = 1_000_000  # capture (or its grid tick) to arrival at the node
STATUS_EVERY_S = 1e6  # status (and its log line) only at the first step: it is not what this measures
SETTLE_S = 10.0  # the online radius scale adapts from 1 over about this long; coverage is also given after it
SESSION_GAP_S = 1.0  # between one clip's last frame and the next one's first


@dataclass(frozen=True)
class Replay:
    """What one replay of a clip gave."""

    label: str
    frames_in: int
    dropped: int
    ticks_with_a_frame: int  # (track, tick) pairs
    forecast_ticks: int  # of those, the ones a forecast was published from
    coverage: np.ndarray  # (H,) realised radius coverage per step, NaN where nothing was scored
    settled_coverage: np.ndarray  # (H,) the same for the forecasts scored after the first SETTLE_S seconds
    scale: np.ndarray  # (H,) the radius scale at the end


class NoDriver(Driver):
    """The node's driver while frames are handed to step() directly; `name` is the messages' source."""

    def __init__(self, name):
        super().__init__()
        self.name = name

    def frames(self):
        return iter(())


class SteppedClock:
    """The node's host clock: it reads `now`, which the replay sets."""

    def __init__(self):
        self.now = 0

    def __call__(self):
        return self.now


class _FreshForecasts:
    """A publisher keeping (track, origin) of every forecast made (not the re-sent ones of silent tracks)."""

    def __init__(self):
        self.made = set()

    def send(self, message):
        kind, body = decode(message)
        if kind == "forecast":
            self.made |= {(p["track_id"], p["origin_ns"]) for p in body["people"] if p["state"] == "tracked"}


def dropped_mask(count, rng, drop_prob, bursts):
    """(count,) bool: the frames of one track to drop, at random and in bursts (the module docstring)."""
    dropped = rng.random(count) < drop_prob
    for i, length in enumerate(bursts):
        part_start, part_end = i * count // len(bursts), (i + 1) * count // len(bursts)
        start = rng.integers(part_start, max(part_start, part_end - length) + 1)
        dropped[start:start + length] = True
    return dropped


def drop_frames(frames, drop_prob, bursts, seed):
    """The frames that remain after the drops (`dropped_mask` over the session's capture instants: a dropped
    instant loses every person's frame of it, as when a camera frame is lost), in time order."""
    instants = sorted({frame.capture_time_ns for frame in frames})
    dropped = dropped_mask(len(instants), np.random.default_rng(seed), drop_prob, bursts)
    lost = {instant for instant, drop in zip(instants, dropped) if drop}
    return [frame for frame in frames if frame.capture_time_ns not in lost]


def stepped_replay(forecaster, publisher, name, frames, **settings):
    """Step a fresh node (Node keyword `settings` beside the defaults) through `frames` (time order) on every
    25 Hz tick of their span, each frame arriving ARRIVAL_DELAY_NS after the grid tick at or after its capture;
    yields (node, tick) after each step."""
    clock = SteppedClock()
    node = Node(NoDriver(name), forecaster, publisher, SensorTransform.identity(), clock=clock,
                status_every_s=STATUS_EVERY_S, **settings)
    arrivals = defaultdict(list)  # grid tick at or after the capture -> frames
    for frame in frames:
        arrivals[-(-frame.capture_time_ns // FRAME_NS) * FRAME_NS].append(replace(frame))
    for tick in range(min(arrivals), max(arrivals) + 1, FRAME_NS):
        clock.now = tick + ARRIVAL_DELAY_NS
        node.step(arrivals.get(tick, []), clock.now)
        yield node, tick


def replay(forecaster, frames, label, dropped=0):
    """A Replay of `frames` (time order) through a fresh node (`stepped_replay`)."""
    published = _FreshForecasts()
    settled_at = frames[0].capture_time_ns + int(SETTLE_S * 1e9)
    before = (0, 0)
    for node, tick in stepped_replay(forecaster, published, "dropout-check", frames):
        calibration = node.calibration
        if tick < settled_at:
            before = (calibration.scored.copy(), calibration.covered.copy())
    with_a_frame = {(f.track_id, f.capture_time_ns // FRAME_NS * FRAME_NS) for f in frames}
    with np.errstate(invalid="ignore", divide="ignore"):  # 0 / 0: a step never scored
        coverage = calibration.covered / calibration.scored
        settled = (calibration.covered - before[1]) / (calibration.scored - before[0])
    return Replay(label, len(frames), dropped, len(with_a_frame), len(with_a_frame & published.made), coverage,
                  settled, calibration.scale)


def session_frames(clips, min_seconds=0.0):
    """The frames of `clips` (lists of frames, each in time order) as one session: each clip starts
    SESSION_GAP_S after the previous one ends, its track ids renumbered past every earlier one; the list is
    repeated until the session spans `min_seconds`."""
    session, start_ns, next_id = [], None, 0
    while not session or (session[-1].capture_time_ns - session[0].capture_time_ns) / 1e9 < min_seconds:
        for frames in clips:
            start_ns = frames[0].capture_time_ns if start_ns is None else session[-1].capture_time_ns + int(
                SESSION_GAP_S * 1e9)
            shift = start_ns - frames[0].capture_time_ns
            ids = {track: next_id + k for k, track in enumerate(sorted({f.track_id for f in frames}))}
            session += [replace(f, capture_time_ns=f.capture_time_ns + shift, track_id=ids[f.track_id])
                        for f in frames]
            next_id += len(ids)
    return session


@dataclass(frozen=True)
class DropoutCheck:
    """A session replayed through the node without and with drops; str() is the report."""

    model: str
    clips: tuple
    seconds: float  # the session's span
    takes_missing: bool  # the model's contract
    drop_prob: float
    bursts: tuple
    seed: int
    replays: list  # [Replay without drops, Replay with drops]
    camera_noise: float | None = None  # the clips as a simulated camera with this depth noise saw them

    def __str__(self):
        seen = "" if self.camera_noise is None else f", through a camera with {self.camera_noise:g} depth noise"
        lines = [(f"model {self.model} (takes missing joints: {'yes' if self.takes_missing else 'no'}), "
                  f"{self.seconds:.1f} s session of " + ", ".join(self.clips) + seen),
                 (f"drops: each frame with probability {self.drop_prob:g}, plus bursts of "
                 f"{', '.join(map(str, self.bursts))} frames (seed {self.seed})")]
        for r in self.replays:
            share = 100 * r.forecast_ticks / r.ticks_with_a_frame
            lines += [(f"{r.label}: {r.frames_in} frames in ({r.dropped} dropped), a forecast on {r.forecast_ticks} "
                      f"of {r.ticks_with_a_frame} ticks with a frame ({share:.1f} %)"),
                      "  radius coverage % by step " + " ".join(f"{100 * c:5.1f}" for c in r.coverage),
                      f"  ... after the first {SETTLE_S:g} s " + " ".join(f"{100 * c:5.1f}" for c in r.settled_coverage),
                      "  radius scale by step      " + " ".join(f"{s:5.2f}" for s in r.scale)]
        return "\n".join(lines)


def through_camera(frames, depth_noise, rng):
    """`frames` (time order) as a stereo camera with `depth_noise` and every other effect of model/data/sensor.py at
    its default sees each track: noisy, with keypoints and whole frames missing (NaN). One fixed camera per
    track, never nearer than 3 m to it (model/data/sensor.py `observe_track`)."""
    out = list(frames)
    for track in sorted({f.track_id for f in frames}):
        index = [k for k, f in enumerate(frames) if f.track_id == track]
        seen = observe_track(np.stack([frames[k].positions for k in index]), rng, Camera(depth_noise=depth_noise))
        for k, positions in zip(index, seen):
            out[k] = replace(frames[k], positions=positions)
    return out


def run_dropout_check(model_path, clip_paths, drop_prob=0.05, bursts=(3, 5, 10), seed=0, threads=1,
                      min_seconds=0.0, camera_noise=None):
    """A DropoutCheck of a session of clips (`session_frames`) through the node with the model at `model_path`;
    with `camera_noise`, each clip as a simulated camera sees it (`through_camera`, seeded by `seed`)."""
    clips, rng = [], np.random.default_rng(seed)
    for path in clip_paths:
        clips.append(load_frames(path))
        if not clips[-1]:
            raise RecordingError(f"{path}: no frames to replay")
        if camera_noise is not None:
            clips[-1] = through_camera(clips[-1], camera_noise, rng)
    frames = session_frames(clips, min_seconds)
    forecaster = PositionsForecaster(model_path, threads=threads)
    kept = drop_frames(frames, drop_prob, bursts, seed)
    replays = [replay(forecaster, frames, "no drops"),
               replay(forecaster, kept, "with drops", dropped=len(frames) - len(kept))]
    seconds = (frames[-1].capture_time_ns - frames[0].capture_time_ns) / 1e9
    return DropoutCheck(str(model_path), tuple(map(str, clip_paths)), seconds, forecaster.takes_missing, drop_prob,
                        tuple(bursts), seed, replays, camera_noise)
