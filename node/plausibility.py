"""What no person does, refused before it is forecast or published.

A sensor, a bridge or a model can produce numbers no person makes: a non-finite coordinate (garbage bytes
read as a float, a driver's division by zero), a frame in the wrong units or frame (millimetres read as
metres, an offset of a kilometre), a joint that jumps metres between two frames (a depth outlier, a
tracker that swapped people), a forecast that is NaN or flies off. A planner that gets such a forecast as
`tracked` would steer around a ghost, or not around a person. So the node checks, per frame (in the world
frame, after the sensor transform; all frames of a batch at once) and per forecast:

- a joint with a non-finite coordinate (inf, or NaN in some of x, y, z) is a missing joint, like a NaN one;
- a frame with a seen joint outside the workspace (|x|, |y| <= `workspace_xy_m`, z from `workspace_z_min_m`
  to `workspace_z_max_m`) is dropped whole: one joint that far means the frame is wrong, not the person;
- a joint that moved faster than `max_joint_speed_m_s` since its track's previous frame is missing (one
  outlier costs that joint, not the frame; an outlier in the previous frame is not checked against);
- a forecast (or the model's present pose) that is not finite, or has a joint farther from the observed
  pose than `max_joint_speed_m_s` could carry it by that step, is not published.

Each is counted by reason (`rejected`, in the node's status) and logged at WARNING, at most once a second per
reason (the count says how many). The shipped config's limits reject nothing of the demo clip, Human3.6M or
CMU: their joints stay within 8 m of the origin and 2.3 m of the floor, and the fastest moves 47 m/s between two
frames (a pitcher's hand peaks near 40 m/s).
"""

import logging
import time

import numpy as np

from skelcast.model.runtime.contract import SkeletonFrame
from skelcast.model.runtime.rate import FRAME_NS
from skelcast.model.runtime.skeleton import CANONICAL_JOINTS
from skelcast.node.config import NodeSettings
from skelcast.node.track_buffer import TrackBuffer

log = logging.getLogger(__name__)

REASONS = ("nonfinite_joints", "workspace_frames", "speed_joints", "forecasts")
WARN_EVERY_S = 1.0  # per reason: a bad sensor must not flood the log; the counts are in status


class Plausibility:
    """The checks above with the workspace and joint speed of `settings` ([node]), and the count of what each
    refused (`rejected`, by reason); `clock` (monotonic seconds) paces the warnings."""

    def __init__(self, settings: NodeSettings, clock=time.monotonic):
        self.workspace_xy_m, self.max_joint_speed_m_s = settings.workspace_xy_m, settings.max_joint_speed_m_s
        self.workspace_z_m = (settings.workspace_z_min_m, settings.workspace_z_max_m)
        self.rejected = dict.fromkeys(REASONS, 0)
        self._clock, self._warned_s = clock, {}

    def _reject(self, reason, count, message, *args):
        self.rejected[reason] += int(count)
        now = self._clock()
        if now - self._warned_s.get(reason, -np.inf) >= WARN_EVERY_S:
            self._warned_s[reason] = now
            log.warning(message + " (%s: %d since the start)", *args, reason, self.rejected[reason])

    def finite_joints(self, positions: np.ndarray, track_ids: list) -> np.ndarray:
        """`positions` (F, 17, 3) of frames of `track_ids` with each joint that has a non-finite coordinate (not all
        NaN: that is a plain missing joint) made missing: NaN throughout. float32."""
        positions = np.array(positions, dtype=np.float32)
        nonfinite = ~np.isfinite(positions).all(axis=-1) & ~np.isnan(positions).all(axis=-1)
        if nonfinite.any():
            positions[nonfinite] = np.nan
            frame = int(np.flatnonzero(nonfinite.any(axis=1))[0])
            self._reject("nonfinite_joints", nonfinite.sum(), "track %s: joints %s had a non-finite coordinate, "
                         "taken as missing", track_ids[frame], _names(nonfinite[frame]))
        return positions

    def outside_workspace(self, positions: np.ndarray, track_ids: list) -> np.ndarray:
        """(F,) bool: whether a seen joint of each frame (F, 17, 3) world frame, of `track_ids`, lies outside the
        workspace; such a frame is dropped."""
        x, y, z = np.moveaxis(positions, -1, 0)
        low, high = self.workspace_z_m
        with np.errstate(invalid="ignore"):  # NaN (missing) compares False: never outside
            outside = (np.abs(x) > self.workspace_xy_m) | (np.abs(y) > self.workspace_xy_m) | (z < low) | (z > high)
        dropped = outside.any(axis=1)
        if dropped.any():
            frame = int(np.flatnonzero(dropped)[0])
            joint = int(np.flatnonzero(outside[frame])[0])
            self._reject("workspace_frames", dropped.sum(), "dropped a frame of track %s: its %s at (%.4g, %.4g, %.4g) m "
                         "is outside the workspace (|x|, |y| <= %g m, z %g to %g m)", track_ids[frame],
                         CANONICAL_JOINTS[joint], *positions[frame, joint], self.workspace_xy_m, low, high)
        return dropped

    def without_jumps(self, frame: SkeletonFrame, buffer: TrackBuffer) -> np.ndarray:
        """`frame.positions` with each joint that moved faster than max_joint_speed_m_s since the last frame
        `buffer` (its track's) accepted made missing."""
        previous_ns, previous = buffer.last_frame_ns, buffer.last_frame_positions
        if previous_ns is None or frame.capture_time_ns <= previous_ns:  # the buffer refuses an older frame
            return frame.positions
        with np.errstate(invalid="ignore"):  # a joint missing in either frame: NaN, never too fast
            speed = np.linalg.norm(frame.positions - previous, axis=-1) / ((frame.capture_time_ns - previous_ns) / 1e9)
            fast = speed > self.max_joint_speed_m_s
        if not fast.any():
            return frame.positions
        self._reject("speed_joints", fast.sum(), "track %s: joints %s moved up to %.4g m/s since the previous frame "
                     "(at most %g m/s), taken as missing", frame.track_id, _names(fast), np.nanmax(speed[fast]),
                     self.max_joint_speed_m_s)
        positions = frame.positions.copy()
        positions[fast] = np.nan
        return positions

    def possible_forecasts(self, track_ids: list, observed: np.ndarray, forecasts: np.ndarray,
                           present: np.ndarray | None = None) -> np.ndarray:
        """(N,) bool: whether each forecast (N, H, 17, 3) from its `observed` pose (N, 17, 3), and the model's
        `present` pose (N, 17, 3) if it has one, is finite and within max_joint_speed_m_s of the observed pose at
        every step."""
        reach = self.max_joint_speed_m_s * FRAME_NS / 1e9 * np.arange(1, forecasts.shape[1] + 1)[:, None]
        with np.errstate(invalid="ignore"):
            distance = np.linalg.norm(forecasts - observed[:, None], axis=-1)  # (N, H, 17)
        finite = np.isfinite(forecasts).all(axis=(1, 2, 3))
        if present is not None:
            finite &= np.isfinite(present).all(axis=(1, 2))
        possible = finite & (distance <= reach).all(axis=(1, 2))
        for n in np.flatnonzero(~possible):
            self._reject("forecasts", 1, "track %s: the model's forecast %s, not published", track_ids[n],
                         "is not finite" if not finite[n] else f"reaches {np.max(distance[n]):.4g} m from the "
                         f"observed pose (at most {self.max_joint_speed_m_s:g} m/s)")
        return possible


def _names(joints):
    return ", ".join(CANONICAL_JOINTS[j] for j in np.flatnonzero(joints))
