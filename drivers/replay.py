"""Replay driver: plays a recording (MCAP, docs/protocol.md) or a Human3.6M / CMU text file as a live source.

Frames come out on the host clock: a frame recorded at t (relative to the first) is released, and
stamped, at start + t / rate. rate = 0 releases frames as fast as they are read, stamped on the recording's
own timeline from the start time (tests and benchmarks). With `loop`, each pass starts LOOP_GAP_NS after
the previous one ended, longer than the node's interpolation limit, so a track is restarted rather than
interpolated across the jump from the last pose back to the first.
"""

import dataclasses
import time
from collections.abc import Iterator
from pathlib import Path

from skelcast.drivers.base import Driver
from skelcast.drivers.settings import ReplaySettings
from skelcast.model.data.recording import load_frames
from skelcast.model.runtime.contract import SkeletonFrame
from skelcast.model.runtime.rate import FRAME_NS

LOOP_GAP_NS = 200_000_000


class ReplayDriver(Driver):
    """The frames of a recording (MCAP) or a Human3.6M / CMU text file, released and stamped on the host clock.

    `rate` 1.0 plays in real time, 2.0 twice as fast, 0 as fast as frames can be read; with `loop` the file
    starts again after its end (LOOP_GAP_NS later, so a track restarts). `clock` and `sleep` are the host's
    unless a test passes fake ones. A file without frames, or a negative rate, is a ValueError.
    """

    name = "replay"

    def __init__(self, path: str | Path, rate: float = 1.0, loop: bool = False, clock=time.time_ns,
                 sleep=time.sleep):
        super().__init__()
        if rate < 0:
            raise ValueError(f"replay rate must be >= 0 (0 = as fast as possible), got {rate}")
        self.path, self.rate, self.loop = Path(path), rate, loop
        self._clock, self._sleep = clock, sleep
        self._frames = load_frames(self.path)
        if not self._frames:
            raise ValueError(f"{self.path}: no frames to replay")
        self._health.connected = True

    @classmethod
    def from_settings(cls, settings: ReplaySettings) -> "ReplayDriver":
        return cls(settings.recording, rate=settings.rate, loop=settings.loop)

    def _wait_until(self, target_ns):
        while not self._stopping:
            remaining = target_ns - self._clock()
            if remaining <= 0:
                return
            self._sleep(min(remaining, 50_000_000) / 1e9)

    def frames(self) -> Iterator[SkeletonFrame]:
        first = self._frames[0].capture_time_ns
        duration = self._frames[-1].capture_time_ns - first
        # Start on the 25 Hz grid: a 25 Hz recording then lands on the node's grid ticks and passes through
        # its resampling unchanged.
        start = -(-self._clock() // FRAME_NS) * FRAME_NS
        offset = 0
        self._health.state = "running"
        while not self._stopping:
            for frame in self._frames:
                at = offset + frame.capture_time_ns - first
                if self.rate > 0:
                    stamp = start + int(at / self.rate)
                    self._wait_until(stamp)
                else:
                    stamp = start + at
                if self._stopping:
                    break
                self._health.frames += 1
                yield dataclasses.replace(frame, capture_time_ns=stamp)
            if not self.loop:
                break
            offset += duration + LOOP_GAP_NS
        self._health.state = "stopped" if self._stopping else "finished"
