"""A device's clock mapped to the host's: capture times that survive restarts, jumps and wild stamps.

A sensor stamps each message with its own clock (a bridge's microseconds since boot, a camera's device time).
The host time a message was sent is that stamp plus an offset, and each message gives one candidate
offset: (host time it was sent) - (its device time). A candidate is the true offset plus the time the
message waited (buffers, a busy host), never less, so the estimate is a low quantile of the recent
candidates: close to the least-delayed message, but never the single lowest, so one wild stamp does not set it.

What real devices do, and what this does about it:
- a stamp far (over `tolerance_s`) from the estimate is held, not used: alone it is an outlier (dropped
  and counted); `confirm` such stamps in a row that agree with each other are a jump (the device or the
  host clock stepped, or the device restarted without saying so), and the clock re-synchronises on them
  and releases what it held, so a jump loses nothing;
- a device that says it restarted (a hello, a sequence that went back) calls `reset`, and the next stamp
  re-synchronises the clock at once;
- device time that wraps (a u32 of microseconds after 71.6 minutes) is unwrapped to the nearest of its
  possible values, so a wild stamp counts no wraps.
Each re-synchronisation is counted (`resets`) and logged at WARNING; each outlier is counted (`outliers`) and
logged at WARNING too, at most once a second (of the host's time the stamps were sent).
"""

import logging
from collections import deque

log = logging.getLogger(__name__)

WARN_EVERY_NS = 1_000_000_000  # outliers are logged at most this often


class DeviceClock:
    """Device time (integer ticks of `tick_ns`, wrapping at 2**`wrap_bits`, or never with None) -> host time (ns).

    `stamp` takes each message's device time and the host time it was sent and returns the messages it
    releases with their host times. `name` says whose clock it is in the log.
    """

    def __init__(self, name, wrap_bits=32, tick_ns=1000, window=100, tolerance_s=0.5, confirm=3):
        self.name, self.tick_ns, self.confirm = name, tick_ns, confirm
        self.wrap = None if wrap_bits is None else 1 << wrap_bits
        self.tolerance_ns = int(tolerance_s * 1e9)
        self.offset_ns = None  # host - device time, ns; None until the first stamp (or after a reset)
        self.resets = self.outliers = 0
        self._offsets = deque(maxlen=window)  # the candidates of the recent stamps used
        self._anchor = None  # (device time, unwrapped ticks) of the newest stamp used
        self._held = []  # [(item, device time, unwrapped ticks, offset)]: far stamps in a row that agree
        self._resync = None  # (why, the offset before) from a reset until the next stamp re-synchronises
        self._sent_ns = None  # host time of the newest stamp
        self._warned_ns = None  # of the last outlier warning

    def _candidate(self, device_time, sent_ns):
        """(unwrapped ticks, candidate offset ns) of one stamp."""
        unwrapped = device_time
        if self._anchor is not None and self.wrap is not None:
            last_time, last_unwrapped = self._anchor
            step = (device_time - last_time) % self.wrap
            unwrapped = last_unwrapped + (step - self.wrap if step >= self.wrap // 2 else step)
        return unwrapped, sent_ns - unwrapped * self.tick_ns

    def behind(self, device_time: int, sent_ns: int) -> bool:
        """Whether this stamp puts the device's clock more than the tolerance behind the host's: the device
        restarted (its time began again) or its clock went back."""
        return self.offset_ns is not None and self._candidate(device_time, sent_ns)[1] - self.offset_ns > self.tolerance_ns

    def reset(self, why: str) -> None:
        """The device says it restarted: forget the offset, so the next stamp sets it. Counted, and logged
        with `why` once the next stamp re-synchronises, unless the clock was never synchronised."""
        self._drop_held()
        if self.offset_ns is None:
            return
        self.resets += 1
        self._resync = (why, self.offset_ns)
        self.offset_ns, self._anchor = None, None
        self._offsets.clear()

    def stamp(self, item, device_time: int, sent_ns: int) -> list[tuple[object, int]]:
        """[(item, host ns)] for what this stamp releases: `item` itself with its host time, nothing while it
        is held (far from the estimate), or every held item with its own once `confirm` agree."""
        self._sent_ns = sent_ns
        unwrapped, offset = self._candidate(device_time, sent_ns)
        if self.offset_ns is None or abs(offset - self.offset_ns) <= self.tolerance_ns:
            self._drop_held()
            self._use(device_time, unwrapped, offset)
            self._say_resynchronised()
            return [(item, unwrapped * self.tick_ns + self.offset_ns)]
        if self._held and abs(offset - self._held[0][3]) > self.tolerance_ns:
            self._drop_held()
        self._held.append((item, device_time, unwrapped, offset))
        if len(self._held) < self.confirm:
            return []
        held, self._held = self._held, []
        self.reset(f"its time jumped {(self.offset_ns - offset) / 1e9:+.3f} s against the host's, {len(held)} "
                   "stamps in a row")
        for _, held_time, held_unwrapped, held_offset in held:
            self._use(held_time, held_unwrapped, held_offset)
        self._say_resynchronised()
        return [(held_item, held_unwrapped * self.tick_ns + self.offset_ns) for held_item, _, held_unwrapped, _ in held]

    def _use(self, device_time, unwrapped, offset):
        self._anchor = (device_time, unwrapped)
        self._offsets.append(offset)
        # The 10th percentile, and never the lowest of two or more: one stamp too early cannot set it.
        rank = min(len(self._offsets) - 1, max(1, len(self._offsets) // 10))
        self.offset_ns = sorted(self._offsets)[rank]

    def _say_resynchronised(self):
        if self._resync is not None:
            why, before = self._resync
            self._resync = None
            log.warning("%s: clock re-synchronised (%s): offset moved %+.3f s", self.name, why,
                        (self.offset_ns - before) / 1e9)

    def _drop_held(self):
        """The held stamps were wild: drop them, counted."""
        if not self._held:
            return
        self.outliers += len(self._held)
        if self._warned_ns is None or self._sent_ns - self._warned_ns >= WARN_EVERY_NS:
            log.warning("%s: dropped %d wild stamp(s), device time %+.3f s off the clock's estimate (%d so far)",
                        self.name, len(self._held), (self.offset_ns - self._held[0][3]) / 1e9, self.outliers)
            self._warned_ns = self._sent_ns
        self._held.clear()
