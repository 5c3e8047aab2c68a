"""The developer checks' replay harness: frames stepped through `Node.step` on a stepped clock, and the forecasts
the node made collected.

A check's frames (clips: recordings, or Human3.6M / CMU text files, read by model/data/recording.py
load_frames; several clips played as one session by `session_frames`) go to a fresh node without a driver.
The node is stepped on every 25 Hz tick from the first frame's to the last one's, whether a frame came or
not (so silent tracks coast as they would live), and each frame arrives ARRIVAL_DELAY_NS after the grid tick
at or after its capture. After each step the check gets the node, the tick and the forecasts the node made
in that step: a tracked person's, not the ones re-sent for a silent track.
"""

from collections import defaultdict
from collections.abc import Iterator, Sequence
from dataclasses import replace
from pathlib import Path
from typing import NamedTuple

from skelcast.drivers.base import Driver, SensorTransform
from skelcast.model.data.recording import RecordingError, load_frames
from skelcast.model.runtime.contract import SkeletonFrame
from skelcast.model.runtime.rate import FRAME_NS
from skelcast.node.forecaster import PositionsForecaster
from skelcast.node.protocol import decode
from skelcast.node.runner import Node

ARRIVAL_DELAY_NS = 1_000_000  # capture (or its grid tick) to arrival at the node
STATUS_EVERY_S = 1e6  # status (and its log line) only at the first step: it is not what a check measures
SESSION_GAP_S = 1.0  # between one clip's last frame and the next one's first


class NoDriver(Driver):
    """The node's driver while frames are handed to step() or process() directly; `name` is the messages'
    source."""

    def __init__(self, name: str):
        super().__init__()
        self.name = name

    def frames(self) -> Iterator[SkeletonFrame]:
        return iter(())


class SteppedClock:
    """The node's host clock: it reads `now`, which the replay sets."""

    def __init__(self):
        self.now = 0

    def __call__(self) -> int:
        return self.now


class MadeForecasts:
    """The node's publisher in a replay: keeps (dt_s, person map) of every person of every forecast the node made
    (tracked, not re-sent for a silent track) until `take` hands them over."""

    def __init__(self):
        self._people = []

    def send(self, message: bytes) -> None:
        kind, body = decode(message)
        if kind == "forecast":
            self._people += [(body["dt_s"], p) for p in body["people"] if p["state"] == "tracked"]

    def take(self) -> list[tuple[float, dict]]:
        """The forecasts kept since the last take."""
        people, self._people = self._people, []
        return people


def driverless_node(forecaster: PositionsForecaster, publisher, source: str, **settings) -> Node:
    """A node without a driver, sensor and world frames the same, for frames handed to it directly and messages
    sent to `publisher` (anything with `send(message: bytes)`); `settings` are Node keywords: `clock`, or [node]
    and [safety] settings changed by name (e.g. `max_age_s=1e9`)."""
    return Node(NoDriver(source), forecaster, publisher, SensorTransform.identity(), **settings)


class Step(NamedTuple):
    """One step of a replay."""

    node: Node
    tick_ns: int  # the 25 Hz grid tick the node was stepped on
    made: list[tuple[float, dict]]  # (dt_s, person map) of every forecast made in the step


def stepped_replay(forecaster: PositionsForecaster, frames: Sequence[SkeletonFrame], source: str,
                   **settings) -> Iterator[Step]:
    """Step a fresh node (`driverless_node`, `settings` its keywords) through `frames` (time order) on every 25 Hz
    tick of their span, each frame arriving ARRIVAL_DELAY_NS after the grid tick at or after its capture; a Step
    after each."""
    clock, published = SteppedClock(), MadeForecasts()
    node = driverless_node(forecaster, published, source, clock=clock, status_every_s=STATUS_EVERY_S, **settings)
    arrivals = defaultdict(list)  # grid tick at or after the capture -> frames
    for frame in frames:
        arrivals[-(-frame.capture_time_ns // FRAME_NS) * FRAME_NS].append(replace(frame))
    for tick in range(min(arrivals), max(arrivals) + 1, FRAME_NS):
        clock.now = tick + ARRIVAL_DELAY_NS
        node.step(arrivals.get(tick, []), clock.now)
        yield Step(node, tick, published.take())


def replay_forecasts(forecaster: PositionsForecaster, frames: Sequence[SkeletonFrame], source: str,
                     **settings) -> list[tuple[float, dict]]:
    """(dt_s, person map) of every forecast a fresh node made stepped through `frames` (`stepped_replay`)."""
    return [made for step in stepped_replay(forecaster, frames, source, **settings) for made in step.made]


def load_clip(path: str | Path) -> list[SkeletonFrame]:
    """The frames of a clip to replay (model/data/recording.py load_frames); RecordingError when it has none."""
    frames = load_frames(path)
    if not frames:
        raise RecordingError(f"{path}: no frames to replay")
    return frames


def session_frames(clips: Sequence[Sequence[SkeletonFrame]], min_seconds: float = 0.0) -> list[SkeletonFrame]:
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
