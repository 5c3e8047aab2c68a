"""The node end to end: `skelcast run` in its own process replaying the demo clip, subscribers here."""

import logging
import threading
import time

import msgpack
import numpy as np
import pytest

from skelcast.model.data.demo_clip import DEMO_CLIP
from skelcast.model.data.recording import load_frames, load_recording, read_forecasts, read_recording
from skelcast.node.config import load_config
from skelcast.node.forecaster import PositionsForecaster
from skelcast.node.transport import Subscriber


@pytest.fixture
def node(tmp_path, shipped_config, free_endpoint, skelcast):
    """`skelcast run` of the shipped config on a free port, its replay not looping, recording its session, and
    publishing the model's forecast unmixed (the mixture with the baselines is tests/node/test_experts.py's)."""
    config = shipped_config({"publish.endpoint": free_endpoint, "driver.loop": False,
                             "record.path": f"{tmp_path}/session-{{start}}.mcap", "node.expert_learning_rate": 0.0})
    return free_endpoint, skelcast.start("run", "--config", config), tmp_path, skelcast


def collect(subscriber, seconds):
    out, deadline = [], time.monotonic() + seconds
    while time.monotonic() < deadline:
        message = subscriber.receive(timeout_s=2)
        assert message is not None, "the node stopped publishing"
        out.append((time.monotonic(), message))
    return out


@pytest.mark.slow
def test_node_publishes_forecasts_at_25_hz_that_equal_the_model(node):
    endpoint, process, folder, skelcast = node
    every = Subscriber(endpoint, "forecast", conflate=False)
    status = Subscriber(endpoint, "status", conflate=False)
    slow = Subscriber(endpoint, "forecast")  # a 2 Hz reader with CONFLATE, connected all along
    ages, stop = [], threading.Event()

    def read_slowly():
        while not stop.wait(0.5):
            message = slow.receive(timeout_s=1)
            if message is not None:
                ages.append((time.time_ns() - message[1]["publish_ns"]) / 1e6)

    reader = threading.Thread(target=read_slowly)
    try:
        assert every.receive(timeout_s=10) is not None  # the track fills its 1.2 s window first
        reader.start()
        messages = collect(every, 10.5)  # the rate, measured while the slow reader is connected
        stop.set()
        reader.join()
        late = Subscriber(endpoint, "forecast")  # a late joiner gets the next message
        assert late.receive(timeout_s=1)[0] == "forecast"
        late.close()
        kind, last_status = status.latest()  # the newest: the queue's first was sent while the track warmed up
        assert skelcast.stop(process) == 0, skelcast.output(process)
    finally:
        stop.set()
        every.close()
        status.close()
        slow.close()

    (recording,) = folder.glob("session-*.mcap")  # [record]: the input frames and every forecast
    assert len(list(read_recording(recording))) > 250
    recorded = {msgpack.unpackb(payload)["seq"] for _, payload in read_forecasts(recording)}
    assert {body["seq"] for _, (_, body) in messages} <= recorded

    times = np.array([t for t, _ in messages])
    window = times[times <= times[0] + 10.0]
    rate = (len(window) - 1) / (window[-1] - window[0])
    assert abs(rate - 25.0) / 25.0 < 0.02, rate
    assert len(ages) >= 18 and max(ages) < 100, ages  # ms
    bodies = [body for _, (_, body) in messages]
    assert [b["seq"] for b in bodies] == list(range(bodies[0]["seq"], bodies[0]["seq"] + len(bodies)))
    assert np.all(np.diff([b["origin_ns"] for b in bodies]) == 40_000_000)
    for body in bodies:
        assert body["frame_id"] == "world" and body["horizon"] == 10 and len(body["joint_names"]) == 17
        (person,) = body["people"]
        assert person["forecast"].shape == (10, 17, 3) and person["radius"].shape == (10, 17)
        assert person["state"] == "tracked" and person["forecast"].dtype == np.float32
    assert kind == "status" and last_status["tracks"] == {"tracked": 1} and last_status["errors"] == 0

    # Replays start on the 25 Hz grid, so a full window is 30 consecutive clip frames: find them by the
    # published pose at the origin and run the model on them here.
    clip = np.stack([f.positions for f in load_frames(DEMO_CLIP)])
    person = bodies[-1]["people"][0]
    assert person["history_ticks"] == 30
    (k,) = np.flatnonzero((clip == person["observed"]).all(axis=(1, 2)))
    model = load_config(folder / "config.toml").model.path  # the model the node ran
    expected = PositionsForecaster(model)(clip[k - 29:k + 1][None])[0]
    np.testing.assert_array_equal(person["forecast"], expected)


@pytest.mark.slow
def test_a_session_recording_survives_sigkill(tmp_path, shipped_config, free_endpoint, skelcast, capsys, caplog):
    """`skelcast run` recording its session, killed with SIGKILL: what it recorded up to its last chunk reads back."""
    from skelcast.node.cli import main

    out = tmp_path / "session.mcap"
    config = shipped_config({"publish.endpoint": free_endpoint, "record.path": str(out)})
    process = skelcast.start("run", "--config", config)
    forecasts = Subscriber(free_endpoint, "forecast", conflate=False)
    try:
        _, first = forecasts.receive(timeout_s=20)  # running: the first forecast, after a 1.2 s window
        time.sleep(3.0)
        process.kill()
        killed_ns = time.time_ns()
        process.wait(timeout=10)
    finally:
        forecasts.close()
    recording = load_recording(out)
    frames, published = recording.frames, recording.forecasts
    [warning] = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert warning.startswith(f"{out}: truncated: {len(frames) + len(published)} messages read, the rest lost")
    # At 25 Hz from the first frame (30 before the first forecast) to the kill, less at most one chunk (< 1 s).
    received = 30 + (killed_ns - first["publish_ns"]) / 40e6
    assert received - 25 <= len(frames) <= received + 2, (len(frames), received)
    assert len(published) >= len(frames) - 30 - 25 and msgpack.unpackb(published[0][1])["seq"] == 0
    assert main(["info", str(out)]) == 0
    assert f"truncated  yes: {len(frames) + len(published)} messages read, the rest lost" in capsys.readouterr().out
