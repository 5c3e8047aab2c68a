"""The pump around `Node.step`: a driver's frames read on a thread of their own into a bounded queue.

The reader thread pulls frames from the driver into the queue (memory stays bounded; a full queue holds the
driver back, and frames that waited too long are dropped by the node as stale and counted), and the node's
main thread takes what it finds there, waiting at most `wait_s` for a frame when there is none. `None` in the
queue marks the driver's end. While the node runs, Python's automatic garbage collection is off
(`collected_between_ticks`): `Node.step` collects once per status period, just after a tick's work.
"""

import gc
import logging
import queue
import threading
from contextlib import contextmanager

from skelcast.drivers.base import Driver

log = logging.getLogger(__name__)

QUEUE_FRAMES = 256


@contextmanager
def collected_between_ticks():
    """Python's automatic garbage collection off, and what exists now (modules, the model, the config) frozen out
    of it, while the node runs; Node.step collects once per status period instead, just after a tick's work.
    Left automatic, a collection falls inside a tick now and then: one track's p99 arrival-to-publish went from
    2.76-2.80 to 2.32-2.74 ms with this (`skelcast bench --tracks 1 --ticks 1000`, three runs each)."""
    gc.freeze()
    gc.disable()
    try:
        yield
    finally:
        gc.enable()
        gc.unfreeze()


class DriverReader:
    """`driver`'s frames, read on a daemon thread into a bounded queue until it ends or `stop_event` is set.

    A driver that raises is logged and reported once to `on_failure(message)`; its end is queued either way.
    """

    def __init__(self, driver: Driver, stop_event: threading.Event, wait_s: float, on_failure):
        self.driver, self.stop_event, self.wait_s, self.on_failure = driver, stop_event, wait_s, on_failure
        self.queue = queue.Queue(maxsize=QUEUE_FRAMES)
        self.thread = None
        self.finished = False  # the driver's end was taken from the queue

    def start(self) -> None:
        self.thread = threading.Thread(target=self._read, name="driver", daemon=True)
        self.thread.start()

    def drain(self) -> list:
        """Every frame waiting, after waiting up to wait_s for the first; the driver's end sets `finished`."""
        try:
            frames = [self.queue.get(timeout=self.wait_s)]
        except queue.Empty:
            return []
        while True:
            try:
                frames.append(self.queue.get_nowait())
            except queue.Empty:
                break
        self.finished = self.finished or any(frame is None for frame in frames)
        return [frame for frame in frames if frame is not None]

    @property
    def done(self) -> bool:
        """The driver ended and every frame it sent was taken."""
        return self.finished and self.queue.empty()

    def join(self, timeout: float = 2.0) -> None:
        if self.thread and self.thread is not threading.current_thread():
            self.thread.join(timeout=timeout)

    def _read(self):
        try:
            for frame in self.driver.frames():
                while not self.stop_event.is_set():
                    try:
                        self.queue.put(frame, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if self.stop_event.is_set():
                    break
        except Exception as exc:  # noqa: BLE001 (a driver failure must reach the status line, not kill the node silently)
            log.error("driver %s failed: %s", self.driver.name, exc)
            self.on_failure(f"driver {self.driver.name} failed: {exc}")
        finally:
            self.queue.put(None)  # end of stream
