"""Whether the node uses what arrives: status `input` (docs/protocol.md), so a planner that gets no forecast can
tell nobody in view from a node that drops everything.

`flowing`: a frame was used (went into a track) within the last `starved_after_s`. `starved`: for that long
input kept arriving and every bit of it was dropped, each by a counter that says why (a frame too old, one
older than its track's newest, outside the workspace, a driver's corrupt or unmappable message, a wild
device stamp); the reason names those counters. `idle`: neither, nothing arrived (nobody in view, or the
sensor is silent: the driver's state says which). Starving is logged at WARNING, at most once per
`warn_every_s`, and its end once.
"""

import logging
from collections import Counter

from skelcast.node.messages import InputStatus

log = logging.getLogger(__name__)


class InputHealth:
    """Fed the node's timer times (monotonic) of frames used and of input dropped; says flowing, starved or idle."""

    def __init__(self, starved_after_s=1.0, warn_every_s=1.0):
        self.starved_after_ns, self.warn_every_ns = int(starved_after_s * 1e9), int(warn_every_s * 1e9)
        self._last_used_ns = None
        self._dropped = Counter()  # status counter -> what it dropped since the last frame used
        self._details = {}  # status counter -> what its newest drop was, when it says more than its name
        self._first_drop_ns = self._last_drop_ns = None  # since the last frame used
        self._warned_ns = None  # the last starving warning, while starved

    def used(self, now_ns: int) -> None:
        """A frame went into a track at `now_ns`."""
        self._last_used_ns = now_ns
        self._dropped.clear()
        self._details.clear()
        self._first_drop_ns = self._last_drop_ns = None

    def dropped(self, counter: str, now_ns: int, count: int = 1, detail: str = "") -> None:
        """`count` frames or messages dropped at `now_ns`, counted in status as `counter`; `detail` says more."""
        self._dropped[counter] += count
        if detail:
            self._details[counter] = detail
        self._last_drop_ns = now_ns
        if self._first_drop_ns is None:
            self._first_drop_ns = now_ns

    def status(self, now_ns: int) -> InputStatus:
        if self._last_used_ns is not None and now_ns - self._last_used_ns < self.starved_after_ns:
            return InputStatus("flowing", "")
        if (self._first_drop_ns is not None and now_ns - self._first_drop_ns >= self.starved_after_ns
                and now_ns - self._last_drop_ns < self.starved_after_ns):
            dropped = ", ".join(f"{count} {counter}" + (f" ({self._details[counter]})" if counter in self._details
                                                          else "") for counter, count in self._dropped.most_common())
            return InputStatus("starved", f"nothing used for {(now_ns - self._first_drop_ns) / 1e9:.1f} s, all "
                                          f"dropped: {dropped}")
        return InputStatus("idle", "")

    def check(self, now_ns: int) -> None:
        """Log starving when it starts, then at most once per warn_every_s while it lasts, and its end."""
        status = self.status(now_ns)
        if status.state == "starved":
            if self._warned_ns is None or now_ns - self._warned_ns >= self.warn_every_ns:
                log.warning("input starved: %s", status.reason)
                self._warned_ns = now_ns
        elif self._warned_ns is not None:
            log.warning("input no longer starved: %s", status.state)
            self._warned_ns = None
