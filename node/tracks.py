"""One person's track in the node, and its lifecycle on the timer clock.

`tracked` while frames arrive; `coasting` after `coast_after_s` without one (its last forecast is re-published
on each grid period, flagged); `lost` after `lost_after_s` (published once, then forgotten). With a model that
takes missing joints, status calls a tracked track `warming` while fewer than HISTORY of its window's ticks were
seen: not forecast yet, or forecast from a short or holed history. (With any other model status says `tracked`
from the first frame, though the first forecast waits for a full window.)
"""

from collections import deque
from dataclasses import dataclass

from skelcast.node.messages import Person
from skelcast.node.track_buffer import TrackBuffer


@dataclass
class Track:
    """A track's buffer, the forecasts it published that are still being scored, and its lifecycle state."""

    buffer: TrackBuffer
    # The last H forecasts published, to score as their steps' ticks arrive (node/scoring.py).
    published: deque
    state: str = "tracked"
    last_arrival_ns: int = 0  # timer clock
    person: Person = None  # the last published entry, for coasting


def advance_lifecycle(tracks: dict, timer_ns: int, coast_after_ns: int,
                      lost_after_ns: int) -> tuple[list[Person], list[Person]]:
    """Move each of `tracks` ({track id: Track}) silent since its last frame along its lifecycle at `timer_ns`;
    lost tracks are removed. (the coasting tracks' last forecasts, the lost tracks' last forecasts), flagged."""
    coasting, lost = [], []
    for track_id, track in list(tracks.items()):
        silent = timer_ns - track.last_arrival_ns
        if silent > lost_after_ns:
            if track.person:
                lost.append(track.person.with_state("lost"))
            del tracks[track_id]
        elif silent > coast_after_ns:
            track.state = "coasting"
            if track.person:
                coasting.append(track.person.with_state("coasting"))
    return coasting, lost


def status_state(track: Track) -> str:
    """A track's state in status: `warming` while tracked with fewer than a full window of seen ticks, for a
    model that takes missing joints (the buffer does not impute)."""
    if track.state == "tracked" and not track.buffer.impute and track.buffer.seen_ticks < track.buffer.window:
        return "warming"
    return track.state
