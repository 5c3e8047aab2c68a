"""Per-track ring buffer: one person's last HISTORY poses, resampled onto a 25 Hz grid of capture times.

Why a grid. The forecaster was trained on 25 Hz clips, so it must see poses exactly 40 ms apart whatever
the sensor does (30 fps cameras, 60 Hz mocap, jitter, drops). Grid ticks are multiples of FRAME_NS in
absolute epoch time, not offsets from a track's first frame: every track of every sensor is sampled at
the same instants, so forecasts of different people line up, and a track that restarts lands on the
same grid.

Why linear interpolation, completed by the next frame. A tick is only produced once a frame at or after
it has arrived, so nothing is extrapolated and the added latency is at most one sensor period. Between
frames at most MAX_GAP_NS apart a joint's path is smooth: linear interpolation errs by at most
a * h**2 / 8 for an acceleration a over a frame spacing h (0.7 mm for a hand accelerating at 5 m/s^2
seen at 30 fps), and anything of higher order (splines) would need more future frames, hence more latency. A
tick that falls on a frame's time is that frame, bit for bit, so 25 Hz input and recordings pass
through unchanged.

Why reset on a gap. Across more than MAX_GAP_NS (2.5 ticks) a straight line between two poses invents
motion the person did not make; the model would forecast from fabricated history. The buffer is
cleared instead and the track is ready again HISTORY ticks later. Late frames are dropped rather than
reordered: their ticks have already been emitted and may have been forecast from.

Why a model that takes missing joints changes that (`impute=False`, for a model whose contract says
`takes_missing`: it fills NaN joints and frames itself). Such a model can be told what was not seen, so
nothing has to be invented: the ticks inside a hole longer than MAX_GAP_NS are stored as unseen (NaN,
confidence 0, flagged imputed) instead of resetting the track, up to `max_gap_ns`; only a longer hole
restarts it. A new or restarted track is ready once `min_history` of its ticks were seen, the window's
earlier ticks NaN, instead of after a full window. Holes up to MAX_GAP_NS are interpolated as before.

Why this imputation. The model needs all 17 joints. A joint that drops out (occlusion, detector miss)
is carried forward from its last observation in the window and moved with the pelvis since then, so a
hidden arm keeps travelling with a walking body instead of being left behind; with no pelvis to follow
it simply stays. A joint not observed anywhere in the window is put on its parent (a zero-length bone):
the least-wrong guess that keeps it on the body. Imputation runs once, when a tick is stored, from
earlier ticks only, so a tick never changes after the model has seen it; `window_imputed` says which
values are guesses, and ticks with too few real joints keep the track from being ready. For a model that
takes missing joints the guesses stay out of its input (`window_positions` has NaN there) and serve only
the published pose at the origin (`newest_positions`), which a planner must be able to use as it is.
"""

from collections import deque
from numbers import Integral
from typing import NamedTuple

import numpy as np

from skelcast.model.runtime.contract import HISTORY, SkeletonFrame
from skelcast.model.runtime.rate import FRAME_NS
from skelcast.model.runtime.skeleton import CANONICAL_JOINTS, CANONICAL_PARENTS

MAX_GAP_NS = 100_000_000  # never interpolate across a longer hole between frames
# 12 of 17: a side view hides the far arm (3 joints) and a couple more; past that, over a third of the
# body would be guessed and the forecast would mostly extrapolate the imputation, not the person.
MIN_JOINTS = 12

_NUM_JOINTS = len(CANONICAL_JOINTS)
_PELVIS = CANONICAL_PARENTS.index(-1)


class _Tick(NamedTuple):
    time_ns: int
    positions: np.ndarray  # (17, 3) float64, imputed where `imputed`
    imputed: np.ndarray  # (17,) bool: missing before imputation
    confidence: np.ndarray  # (17,) float64, 0 where imputed
    seen_joints: int  # joints not imputed


class TrackBuffer:
    """The last `window` grid ticks of one track; feed it frames with `add`.

    `impute=True` (a model that needs every joint): missing joints are imputed, a hole over `max_gap_ns`
    (at most MAX_GAP_NS) restarts the track, and it is ready with a full window. `impute=False` (a model
    that takes NaN, model/runtime/contract.py `takes_missing`): `window_positions` keeps unseen joints and ticks
    NaN, holes up to `max_gap_ns` are bridged with unseen ticks, and the track is ready once `min_history`
    ticks were seen.
    """

    def __init__(self, track_id, window=HISTORY, grid_ns=FRAME_NS, max_gap_ns=MAX_GAP_NS,
                 min_joints=MIN_JOINTS, impute=True, min_history=None):
        min_history = window if min_history is None else min_history
        if impute and (max_gap_ns > MAX_GAP_NS or min_history != window):
            raise ValueError("only a buffer for a model that takes missing joints (impute=False) bridges holes "
                             f"over {MAX_GAP_NS / 1e6:.0f} ms or is ready before a full window")
        if not 1 <= min_history <= window:
            raise ValueError(f"min_history must be 1..{window}, got {min_history}")
        self.track_id = track_id
        self.window = window
        self.grid_ns = grid_ns
        self.max_gap_ns = max_gap_ns
        self.min_joints = min_joints
        self.impute = impute
        self.min_history = min_history
        self._ticks = deque(maxlen=window)
        # Held ticks with fewer than min_joints seen, and with any seen: kept as ticks come and go, since
        # `ready` and `seen_ticks` are asked at every frame of every track.
        self._thin_ticks = self._seen_ticks = 0
        # The model's input window, shifted by one row as each tick is stored, for the same reason: it is read
        # at every tick of every track, and stacking 30 ticks each time was most of that.
        self._positions = np.empty((window, _NUM_JOINTS, 3), np.float32)
        self._imputed = np.empty((window, _NUM_JOINTS), bool)
        self._clear()
        self._last = None  # (capture_time_ns, positions, confidence) of the last accepted frame
        self.frames = 0  # accepted frames
        self.rejected_out_of_order = 0
        self.gaps = 0
        self.rejected_nonfinite = 0

    def __len__(self):
        """Ticks held (at most `window`)."""
        return len(self._ticks)

    def add(self, frame: SkeletonFrame) -> list[int]:
        """Take one frame of this track; return the grid ticks (int ns) it completed, oldest first."""
        if frame.track_id != self.track_id:
            raise ValueError(f"frame of track {frame.track_id} given to the buffer of track {self.track_id}")
        positions = np.array(frame.positions, dtype=np.float64)
        confidence = np.array(frame.confidence, dtype=np.float64)
        if positions.shape != (_NUM_JOINTS, 3) or confidence.shape != (_NUM_JOINTS,):
            raise ValueError(f"positions must be ({_NUM_JOINTS}, 3) and confidence ({_NUM_JOINTS},), "
                             f"got {positions.shape} and {confidence.shape}")
        time_ns = frame.capture_time_ns
        missing = np.isnan(positions).any(axis=1)
        if (not isinstance(time_ns, Integral) or isinstance(time_ns, bool) or np.isinf(positions).any()
                or not np.isfinite(confidence[~missing]).all()):
            self.rejected_nonfinite += 1
            return []
        time_ns = int(time_ns)
        if self._last is not None and time_ns <= self._last[0]:
            self.rejected_out_of_order += 1
            return []
        positions[missing] = np.nan
        current = (time_ns, positions, confidence)
        previous, self._last = self._last, current
        self.frames += 1

        if previous is not None and time_ns - previous[0] > self.max_gap_ns:
            self.gaps += 1
            self._clear()
            previous = None
        # Ticks up to the previous frame were completed by it; alone, a frame completes only its own time.
        after = time_ns - 1 if previous is None else previous[0]
        first = (after // self.grid_ns + 1) * self.grid_ns
        completed = list(range(first, time_ns + 1, self.grid_ns))
        bridged = previous is not None and time_ns - previous[0] > MAX_GAP_NS  # too long to interpolate across
        for tick_ns in completed:
            if bridged and tick_ns != time_ns:
                self._store(tick_ns, np.full((_NUM_JOINTS, 3), np.nan), np.zeros(_NUM_JOINTS))
            else:
                self._store(tick_ns, *self._interpolate(tick_ns, previous, current))
        return completed

    @staticmethod
    def _interpolate(tick_ns, previous, current):
        time_ns, positions, confidence = current
        if tick_ns == time_ns:
            return positions, confidence
        before_ns, before_positions, before_confidence = previous
        w = (tick_ns - before_ns) / (time_ns - before_ns)
        # A joint missing in either frame comes out NaN; _store zeroes its confidence.
        return (1 - w) * before_positions + w * positions, (1 - w) * before_confidence + w * confidence

    def _clear(self):
        """Hold no ticks: the window before a track's first tick is unseen (NaN, imputed)."""
        self._ticks.clear()
        self._thin_ticks = self._seen_ticks = 0
        self._positions.fill(np.nan)
        self._imputed.fill(True)

    def _store(self, tick_ns, positions, confidence):
        missing = np.isnan(positions[:, 0])
        tick = _Tick(tick_ns, positions.copy(), missing, np.where(missing, 0.0, confidence),
                     _NUM_JOINTS - int(missing.sum()))
        if len(self._ticks) == self.window:
            self._count(self._ticks[0], -1)  # about to leave the window
        self._ticks.append(tick)
        self._count(tick, 1)
        if missing.any():
            earlier = list(self._ticks)[:-1]  # the ticks that share the window with this one
            for joint in np.flatnonzero(missing):  # parents first: CANONICAL_PARENTS lists them so
                tick.positions[joint] = self._impute(joint, tick, earlier)
        self._positions[:-1], self._imputed[:-1] = self._positions[1:], self._imputed[1:]
        self._positions[-1], self._imputed[-1] = tick.positions, missing
        if not self.impute:
            self._positions[-1, missing] = np.nan

    @staticmethod
    def _impute(joint, tick, earlier):
        for past in reversed(earlier):
            if not past.imputed[joint]:
                if tick.imputed[_PELVIS] or past.imputed[_PELVIS]:
                    return past.positions[joint]
                return past.positions[joint] + tick.positions[_PELVIS] - past.positions[_PELVIS]
        parent = CANONICAL_PARENTS[joint]
        if parent >= 0:
            return tick.positions[parent]  # already final: present, carried forward or its own parent's
        present = ~tick.imputed  # a pelvis never seen: the centre of what is seen, if anything is
        return tick.positions[present].mean(axis=0) if present.any() else np.zeros(3)

    @property
    def ready(self) -> bool:
        """Imputing: `window` consecutive ticks are held, each with at least `min_joints` real joints.
        Otherwise: `min_history` seen ticks, the newest with at least `min_joints` real joints."""
        if self.impute:
            return len(self._ticks) == self.window and self._thin_ticks == 0
        return (self.seen_ticks >= self.min_history and self._ticks[-1].seen_joints >= self.min_joints)

    @property
    def seen_ticks(self) -> int:
        """How many of the window's ticks had at least one joint seen (not a hole, not before the track began)."""
        return self._seen_ticks

    def _count(self, tick, sign):
        self._thin_ticks += sign * (tick.seen_joints < self.min_joints)
        self._seen_ticks += sign * (tick.seen_joints > 0)

    @property
    def last_tick_ns(self) -> int | None:
        return self._ticks[-1].time_ns if self._ticks else None

    @property
    def last_frame_ns(self) -> int | None:
        return self._last[0] if self._last else None

    @property
    def last_frame_positions(self) -> np.ndarray | None:
        """(17, 3) float64 of the last accepted frame, NaN where missing; None before the first."""
        return self._last[1] if self._last else None

    def _stack(self, field, dtype, before_first):
        """One field of every tick, oldest first; a non-imputing buffer pads the ticks before its first with
        `before_first`, an imputing one needs a full window."""
        values = [getattr(tick, field) for tick in self._ticks]
        missing = self.window - len(values)
        if missing and (self.impute or not values):
            raise ValueError(f"track {self.track_id} holds {len(self._ticks)} of {self.window} ticks")
        return np.array([before_first(back) for back in range(missing, 0, -1)] + values, dtype=dtype)

    def window_ticks(self) -> np.ndarray:
        """(window,) int64 tick times, oldest first (a short track's window reaches back before its first)."""
        return self._stack("time_ns", np.int64, lambda back: self._ticks[0].time_ns - back * self.grid_ns)

    def _held_window(self):
        if not self._ticks or (self.impute and len(self._ticks) < self.window):
            raise ValueError(f"track {self.track_id} holds {len(self._ticks)} of {self.window} ticks")

    def window_positions(self) -> np.ndarray:
        """(window, 17, 3) float32 metres, oldest first: the model's input. Imputing: imputed (no NaN);
        otherwise NaN for unseen joints and for the ticks before the track's first."""
        self._held_window()
        return self._positions.copy()

    def window_imputed(self) -> np.ndarray:
        """(window, 17) bool: True where the joint was missing (its position imputed, or NaN for the model)."""
        self._held_window()
        return self._imputed.copy()

    def window_confidence(self) -> np.ndarray:
        """(window, 17) float32, interpolated like the positions; 0 for imputed joints."""
        return self._stack("confidence", np.float32, lambda back: np.zeros(_NUM_JOINTS))

    def newest_confidence(self) -> np.ndarray:
        """(17,) float32: the newest tick's confidence (`window_confidence()[-1]` without the window)."""
        return self._ticks[-1].confidence.astype(np.float32)

    def newest_positions(self) -> np.ndarray:
        """(17, 3) float32: the newest tick's pose, missing joints imputed (no NaN), whatever the model takes."""
        return self._ticks[-1].positions.astype(np.float32)

    def seen_at(self, tick_ns: int) -> tuple[np.ndarray, np.ndarray] | None:
        """(positions (17, 3), seen (17,) bool) of a held tick, or None when it is not held."""
        if not self._ticks:
            return None
        back, off_grid = divmod(self._ticks[-1].time_ns - tick_ns, self.grid_ns)
        if off_grid or not 0 <= back < len(self._ticks):
            return None
        tick = self._ticks[-1 - back]
        return tick.positions, ~tick.imputed
