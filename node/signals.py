"""SIGINT and SIGTERM as requests to stop: at any moment, however many, never a traceback or a half-written file.

Python's own SIGINT raises KeyboardInterrupt wherever the main thread is (inside an import, halfway through
writing a recording) and SIGTERM kills at once. A command that runs until stopped (`skelcast run`, `record`)
instead registers what stops it (`calling`), and a signal calls that: once, on the first signal, from a thread
of its own. Not from the handler itself, which interrupts the main thread between any two bytecodes, perhaps
inside `Event.set` or `Event.wait` on the very lock a stop callback would take: the handler only puts the
signal on a SimpleQueue, whose put is reentrant, and the watcher thread takes it from there.

The entry point (node/__main__.py) installs this before the command line's imports, which take most of a
second: a signal that comes while they run is held, and the command does not start; one that comes while it is
being built (the model loading) is held until it registers its stop, which then runs at once.
"""

import contextlib
import logging
import queue
import signal
import threading

log = logging.getLogger(__name__)

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopSignals:
    """The process's SIGINT and SIGTERM turned into calls of the callbacks registered with `calling`."""

    def __init__(self):
        self.received = None  # the name of the first signal, once one came
        self._previous = None  # {signal: its handler before install()}, while installed
        self._callbacks = []
        self._lock = threading.Lock()
        self._signals = queue.SimpleQueue()
        self._watcher = None

    @property
    def installed(self):
        return self._previous is not None

    def install(self):
        """Take SIGINT and SIGTERM over (from the main thread); installing again does nothing."""
        if self.installed:
            return
        self._previous = {signum: signal.signal(signum, self._handle) for signum in SIGNALS}
        if self._watcher is None:
            self._watcher = threading.Thread(target=self._watch, name="stop-signals", daemon=True)
            self._watcher.start()

    def restore(self):
        """The handlers from before install() back (a command that Ctrl-C interrupts as Python does)."""
        if self.installed:
            for signum, handler in self._previous.items():
                signal.signal(signum, handler)
            self._previous = None

    def _handle(self, signum, frame):
        self._signals.put(signum)

    def _watch(self):
        while True:
            signum = self._signals.get()
            with self._lock:
                if self.received is not None:
                    continue  # already stopping: the same request again
                self.received = signal.Signals(signum).name
                callbacks = list(self._callbacks)
            log.info("%s: stopping", self.received)
            for callback in callbacks:
                callback()

    @contextlib.contextmanager
    def calling(self, stop):
        """Within this block, the first signal calls `stop` (at once if one came already). Installs the handlers
        for the block if they were not, and then restores them after it."""
        installed_here = not self.installed
        self.install()
        with self._lock:
            self._callbacks.append(stop)
            received = self.received
        try:
            if received is not None:
                stop()
            yield self
        finally:
            with self._lock:
                self._callbacks.remove(stop)
            if installed_here:
                self.restore()


PROCESS_SIGNALS = StopSignals()  # signal handlers are the process's: one for all
