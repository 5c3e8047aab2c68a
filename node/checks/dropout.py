"""`skelcast dropout-check`: how often the node still forecasts when frames go missing, and how well its radius covers.

A session (one or more clips: recordings, or Human3.6M / CMU text files, read by model/data/recording.py
load_frames) is replayed through Node.step on a stepped clock (node/checks/harness.py: every 25 Hz tick, each
frame 1 ms after its tick), twice: as it is, and with frames dropped. The clips of a session follow one
another 1 s apart (harness.py `session_frames`), each clip's people under new track ids (someone walks in
mid-motion, the last one has left), and the list is played again until the session lasts `min_seconds`:
one node throughout, so its radius calibration carries over from clip to clip as it would in a cell where
people come and go.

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

from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from skelcast.model.data.sensor import Camera, observe_track
from skelcast.model.runtime.contract import SkeletonFrame
from skelcast.model.runtime.rate import FRAME_NS
from skelcast.node.checks.harness import load_clip, session_frames, stepped_replay
from skelcast.node.forecaster import PositionsForecaster

SETTLE_S = 10.0  # the online radius scale adapts from 1 over about this long; coverage is also given after it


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


def dropped_mask(count: int, rng: np.random.Generator, drop_prob: float, bursts: Sequence[int]) -> np.ndarray:
    """(count,) bool: the frames of one track to drop, at random and in bursts (the module docstring)."""
    dropped = rng.random(count) < drop_prob
    for i, length in enumerate(bursts):
        part_start, part_end = i * count // len(bursts), (i + 1) * count // len(bursts)
        start = rng.integers(part_start, max(part_start, part_end - length) + 1)
        dropped[start:start + length] = True
    return dropped


def drop_frames(frames: Sequence[SkeletonFrame], drop_prob: float, bursts: Sequence[int],
                seed: int) -> list[SkeletonFrame]:
    """The frames that remain after the drops (`dropped_mask` over the session's capture instants: a dropped
    instant loses every person's frame of it, as when a camera frame is lost), in time order."""
    instants = sorted({frame.capture_time_ns for frame in frames})
    dropped = dropped_mask(len(instants), np.random.default_rng(seed), drop_prob, bursts)
    lost = {instant for instant, drop in zip(instants, dropped) if drop}
    return [frame for frame in frames if frame.capture_time_ns not in lost]


def replay(forecaster: PositionsForecaster, frames: Sequence[SkeletonFrame], label: str, dropped: int = 0) -> Replay:
    """A Replay of `frames` (time order) through a fresh node (harness.py `stepped_replay`)."""
    settled_at = frames[0].capture_time_ns + int(SETTLE_S * 1e9)
    before, made = (0, 0), set()  # (track, origin) of every forecast made
    for node, tick, people in stepped_replay(forecaster, frames, "dropout-check"):
        made |= {(p["track_id"], p["origin_ns"]) for _, p in people}
        calibration = node.calibration
        if tick < settled_at:
            before = (calibration.scored.copy(), calibration.covered.copy())
    with_a_frame = {(f.track_id, f.capture_time_ns // FRAME_NS * FRAME_NS) for f in frames}
    with np.errstate(invalid="ignore", divide="ignore"):  # 0 / 0: a step never scored
        coverage = calibration.covered / calibration.scored
        settled = (calibration.covered - before[1]) / (calibration.scored - before[0])
    return Replay(label, len(frames), dropped, len(with_a_frame), len(with_a_frame & made), coverage, settled,
                  calibration.scale)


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

    def __str__(self) -> str:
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
                      f"  ... after the first {SETTLE_S:g} s "
                      + " ".join(f"{100 * c:5.1f}" for c in r.settled_coverage),
                      "  radius scale by step      " + " ".join(f"{s:5.2f}" for s in r.scale)]
        return "\n".join(lines)


def through_camera(frames: Sequence[SkeletonFrame], depth_noise: float,
                   rng: np.random.Generator) -> list[SkeletonFrame]:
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


def run_dropout_check(model_path: str | Path, clip_paths: Sequence[str | Path], drop_prob: float = 0.05,
                      bursts: Sequence[int] = (3, 5, 10), seed: int = 0, threads: int = 1, min_seconds: float = 0.0,
                      camera_noise: float | None = None) -> DropoutCheck:
    """A DropoutCheck of a session of clips (harness.py `session_frames`) through the node with the model at
    `model_path`; with `camera_noise`, each clip as a simulated camera sees it (`through_camera`, seeded by
    `seed`)."""
    clips, rng = [], np.random.default_rng(seed)
    for path in clip_paths:
        clips.append(load_clip(path))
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
