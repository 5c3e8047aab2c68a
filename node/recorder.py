"""`skelcast record`: a driver's frames, in the world frame, to a new recording until the driver ends, a signal
stops it or its time is up."""

import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from skelcast.model.data.recording import RecordingWriter
from skelcast.node.assembly import build_driver, record_frames, recording_path
from skelcast.node.signals import PROCESS_SIGNALS

log = logging.getLogger(__name__)


@dataclass
class Recorded:
    """What a recording session wrote: nothing (`count` 0, the empty file removed) when no frame came."""

    path: Path
    count: int
    driver: str  # the driver's name
    driver_state: str  # "driver NAME STATE (its last error)", for a session that recorded nothing


def record(config: dict, out_template: str, driver_kind: str | None = None, port: str | None = None,
           seconds: float | None = None) -> Recorded:
    """Record the frames of the config's driver (or `driver_kind`, `port`) to a new file named by `out_template`
    ("{start}" = the UTC start time; an existing file is refused), for `seconds` or until the driver ends or
    SIGINT / SIGTERM stops it."""
    driver, transform = build_driver(config, driver_kind, port)
    path = recording_path(out_template, time.time_ns())
    # A timer, not a check per frame: a source that sends nothing must stop too. Cancelled when the recording
    # stops sooner, or the interpreter would wait for it before exiting.
    timer = threading.Timer(seconds, driver.stop) if seconds else None
    log.info("recording the frames of driver %s to %s", driver.name, path)
    try:
        with (RecordingWriter(path, {"origin": f"skelcast record, driver {driver.name}"}, remove_if_empty=True)
              as writer, PROCESS_SIGNALS.calling(driver.stop)):
            if timer:
                timer.start()
            count = record_frames(driver, transform, writer)
    finally:
        if timer:
            timer.cancel()
    health = driver.health()
    state = f"driver {driver.name} {health.state}" + (f" ({health.last_error})" if health.last_error else "")
    return Recorded(path, count, driver.name, state)
