"""SIGINT and SIGTERM at any moment: `skelcast run` and `record` stop with status 0, no traceback, and a
complete recording, however many signals come and whenever (node/signals.py, node/__main__.py)."""

import os
import random
import re
import signal
import threading
import time

import pytest

from skelcast.model.data.recording import load_recording
from skelcast.node.signals import StopSignals


def test_signals_call_the_stop_once_and_the_handlers_come_back_after():
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    signals, stopped = StopSignals(), []
    called = threading.Event()

    def stop():
        stopped.append(threading.current_thread().name)
        called.set()

    with signals.calling(stop):
        os.kill(os.getpid(), signal.SIGINT)
        os.kill(os.getpid(), signal.SIGTERM)
        assert called.wait(5)
        time.sleep(0.05)  # a second call would come now
    assert stopped == ["stop-signals"] and signals.received == "SIGINT"  # never from the handler itself
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before
    again = threading.Event()
    with signals.calling(again.set):  # a signal came already: the stop is called at once
        assert again.is_set()


def catches_sigterm(pid):
    """Whether the process catches SIGTERM (Linux): skelcast's handlers are in, for Python's own never catch it."""
    with open(f"/proc/{pid}/status") as status:
        caught = next(int(line.split()[1], 16) for line in status if line.startswith("SigCgt:"))
    return bool(caught >> (signal.SIGTERM - 1) & 1)


# (command, the moment the instants count from, their range (s), the signals sent 50 ms apart). The moments: skelcast
# took its signals over (before the command line's imports), the node's recorder was opened (it is being built),
# the node or the recorder started.
CASES = [("run", "takeover", (0.0, 0.6), ["SIGINT"]),
         ("run", "recording input frames and forecasts to", (0.0, 0.05), ["SIGTERM"]),
         ("run", "publishing on", (0.0, 0.3), ["SIGINT", "SIGINT"]),
         ("run", "publishing on", (1.0, 2.0), ["SIGTERM", "SIGINT"]),  # the first forecast comes at 1.2 s
         ("record", "takeover", (0.0, 0.6), ["SIGINT"]),
         ("record", "recording the frames of driver", (0.0, 1.0), ["SIGTERM", "SIGTERM"])]


def reached(process, moment):
    if moment == "takeover":
        return catches_sigterm(process.pid)
    return moment in process.log.read_text()


@pytest.mark.slow
@pytest.mark.skipif(not os.path.exists("/proc/self/status"), reason="reads a process's signal mask from /proc")
def test_signals_at_random_instants_stop_cleanly_with_every_frame_recorded(tmp_path, shipped_config, skelcast):
    """The commands in parallel, each signalled at a seeded random instant after a moment of its start. (The first
    ~60 ms of a process are the interpreter's own start, before any of skelcast runs.)"""
    rng = random.Random(31)
    processes = []
    for k, (command, moment, (low, high), names) in enumerate(CASES):
        out = tmp_path / f"{k}-{{start}}.mcap"
        config = shipped_config({"publish.endpoint": "tcp://127.0.0.1:*", "record.path": str(out)}, name=f"{k}.toml")
        args = ("run",) if command == "run" else ("record", "--out", out)
        process = skelcast.start(*args, "--config", config)
        process.case, process.after_s, process.pending = CASES[k], rng.uniform(low, high), list(names)
        process.files = lambda k=k: list(tmp_path.glob(f"{k}-*.mcap"))
        processes.append(process)
    deadline = time.monotonic() + 60
    while any(p.pending for p in processes):
        assert time.monotonic() < deadline, [(p.case, p.pending) for p in processes if p.pending]
        now = time.monotonic()
        for p in processes:
            if not hasattr(p, "due") and p.poll() is None and reached(p, p.case[1]):
                p.due = now + p.after_s
            if p.pending and hasattr(p, "due") and now >= p.due:
                p.send_signal(getattr(signal, p.pending.pop(0)))
                p.due = now + 0.05
        time.sleep(0.002)
    for p in processes:
        code, output = p.wait(timeout=30), skelcast.output(p)
        where = f"{p.case} {p.after_s:.2f} s after: {output[-2000:]}"
        assert code == 0 and "Traceback" not in output, where
        if p.case[0] == "run":
            stopped = re.search(r"stopped: \{'frames_in': (\d+).*'published': (\d+)", output)
            if stopped is None:  # signalled while the command line was imported
                assert re.search(r"SIG\w+ before run started: not started", output) and not p.files(), where
                continue
            frames, published = map(int, stopped.groups())
        else:
            wrote = re.search(r"wrote \S+: (\d+) frames", output)
            frames, published = (int(wrote[1]) if wrote else 0), 0
        if frames == 0:  # nothing came before the stop: no file either
            assert not p.files(), where
            continue
        recording = load_recording(p.files()[0])
        assert not recording.truncated and len(recording.frames) == frames, where
        assert len(recording.forecasts) == published, where
