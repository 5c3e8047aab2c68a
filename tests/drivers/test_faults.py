"""Fault injection: what real hardware does to the node, and that it recovers and says what happened.

A scripted serial bridge streams the demo clip at 25 Hz in the wire format, byte for byte, into the serial
driver (`SerialBridgeDriver.receive`, the bytes the port read and the host time they arrived) and the node
with the shipped model, stepped on a fake host clock; one test runs the real thing over a pseudo-terminal.
An OAK camera behind fakes of depthai's device and pipeline (tests/drivers/test_depthai_pose.py) streams the clip at
10 Hz into the DepthAI driver the same way. Each fault asserts that forecasts resume within 1 s of the first good
frame after it and that status names it.
"""

import dataclasses
import datetime
import json
import logging
import os
import re
import threading
import time
from types import SimpleNamespace

import depthai as dai
import numpy as np
import pytest
import zmq
from conftest import Collect
from test_depthai_pose import FAKE_ID, SHIPPED, FakeOak, spatial_detections
from test_serial_bridge import Pty, serial_settings

from skelcast.drivers import depthai_pose
from skelcast.drivers.base import SensorTransform
from skelcast.drivers.depthai_pose import DepthAIPoseDriver
from skelcast.drivers.serial_bridge import SerialBridgeDriver, encode_hello, encode_skeleton, joint_names_hash
from skelcast.model.runtime.rate import FRAME_NS
from skelcast.model.runtime.tomlconfig import PACKAGE_ROOT
from skelcast.node.client.clients import describe_message
from skelcast.node.forecaster import PositionsForecaster
from skelcast.node.protocol import topic_prefix
from skelcast.node.runner import Node
from skelcast.node.transport import Publisher, Subscriber

SHIPPED_MODEL = PACKAGE_ROOT / "model" / "weights" / "mhu_xyz_adaptive_real_lean.onnx"  # config.toml's
HOST0 = 1_700_000_000_000_000_000  # epoch ns, on the 25 Hz grid
ARRIVAL_NS = 3_000_000  # a frame arrives this long after the bridge captured it
FAULT = 60  # the tick of the first frame a fault touches (2.4 s in: forecasts are flowing)
TICKS = 150


@pytest.fixture(scope="module")
def forecaster():
    return PositionsForecaster(SHIPPED_MODEL)


class Bridge:
    """A serial bridge sending the demo clip's poses at 25 Hz; its clock counts microseconds from `device_us`
    and its messages from `sequence` (both wrap as on the wire)."""

    def __init__(self, poses, device_us=5_000_000, sequence=0):
        self.poses, self.device_us, self.sequence = poses, device_us, sequence

    def send(self, k, joints=17, device_shift_us=0):
        """Frame k's bytes (the pose of tick k), stamped `device_shift_us` off the bridge's clock."""
        frame = encode_skeleton(self.sequence, self.device_us + device_shift_us, self.poses[k][:joints])
        self.sequence, self.device_us = (self.sequence + 1) & 0xFFFF, self.device_us + FRAME_NS // 1000
        return frame

    def restart(self, hello=True):
        """The bridge reboots (within a frame period): a hello unless not, then numbers and time from 0."""
        self.sequence, self.device_us = 0, 0
        if not hello:
            return b""
        self.sequence += 1
        return b"\x00" + encode_hello(0, 0, 17, joint_names_hash(), 1, 25)


def arrival(k):
    return HOST0 + k * FRAME_NS + ARRIVAL_NS


def stream(forecaster, fake_clock, demo_frames, send, ticks=TICKS, bridge=None, **settings):
    """Tick by tick, the bytes `send(bridge, k)` arrive at the driver and what it makes of them at a node with
    `settings`. Returns what the node published."""
    bridge = bridge or Bridge([frame.positions for frame in demo_frames])
    driver = SerialBridgeDriver(serial_settings("/dev/ttyFAULTS"))
    driver._health.connected, driver._health.state = True, "running"  # as frames() leaves it with its port open
    out, clock = Collect(), fake_clock(HOST0)
    node = Node(driver, forecaster, out, SensorTransform.identity(), clock=clock, **settings)
    for k in range(ticks):
        clock.now = arrival(k)
        node.step(driver.receive(send(bridge, k), clock.now), clock.now)
    node.send_status(clock.now)
    return out


def fresh_forecast_times(out):
    """publish_ns of each forecast with a person forecast afresh (not coasting or lost)."""
    return np.array([f["publish_ns"] for f in out.kind("forecast") if any(p["state"] == "tracked" for p in f["people"])])


def assert_forecasts_resume(out, first_good_tick, ticks=TICKS, within_s=1.0):
    """Forecasts flowed before the fault, came again within `within_s` of the first good frame after it (its
    arrival) and kept coming to the end."""
    times = fresh_forecast_times(out)
    assert (times < arrival(FAULT)).sum() >= 10, "no forecasts before the fault"
    after = times[times >= arrival(first_good_tick)]
    assert len(after), "no forecast after the fault"
    assert (after[0] - arrival(first_good_tick)) / 1e9 <= within_s, f"resumed {(after[0] - arrival(first_good_tick)) / 1e9} s after"
    assert arrival(ticks - 1) - after[-1] <= 2 * FRAME_NS and np.all(np.diff(after) <= 3 * FRAME_NS)


def last_status(out):
    return out.kind("status")[-1]


def restart_with_hello(bridge, k):
    return (bridge.restart() if k == FAULT else b"") + bridge.send(k)


def restart_without_hello(bridge, k):
    return (bridge.restart(hello=False) if k == FAULT else b"") + bridge.send(k)


@pytest.mark.parametrize("restart, up_from", [(restart_with_hello, 0), (restart_without_hello, 0),
                                              (restart_without_hello, 40_000)])
def test_a_bridge_that_restarts_is_followed_at_once(forecaster, fake_clock, demo_frames, restart, up_from, caplog):
    """Sequence and device time from 0 again; `up_from`: the sequence number it had reached (40,000: a jump
    ahead on the wire, which only the device time going back tells from lost frames)."""
    bridge = Bridge([frame.positions for frame in demo_frames], sequence=up_from)
    with caplog.at_level(logging.WARNING):
        out = stream(forecaster, fake_clock, demo_frames, restart, bridge=bridge)
    assert_forecasts_resume(out, FAULT)
    status = last_status(out)
    assert status["driver"]["clock_resets"] == 1 and status["driver"]["clock_outliers"] == 0
    assert status["driver"]["lost"] == 0 and status["dropped_stale"] == 0 and status["input"]["state"] == "flowing"
    assert status["driver"]["frames"] == TICKS  # not one lost
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and warnings[0].startswith("serial:/dev/ttyFAULTS: clock re-synchronised (")
    # Up 5 s + 2.4 s, then from 0 (+ the hello's shorter time on the wire, for the hello).
    assert re.search(r"the bridge restarted\): offset moved \+7\.40\d s$", warnings[0]), warnings[0]


@pytest.mark.parametrize("shift_s", [100.0, -100.0])
def test_one_frame_stamped_far_off_is_dropped_counted_and_changes_nothing(forecaster, fake_clock, demo_frames, shift_s,
                                                                           caplog):
    def glitch(bridge, k):
        return bridge.send(k, device_shift_us=int(shift_s * 1e6) if k == FAULT else 0)

    with caplog.at_level(logging.WARNING):
        out = stream(forecaster, fake_clock, demo_frames, glitch)
    assert caplog.messages == [(f"serial:/dev/ttyFAULTS: dropped 1 wild stamp(s), device time {shift_s:+.3f} s off "
                                "the clock's estimate (1 so far)")]
    assert_forecasts_resume(out, FAULT + 1)
    driver = last_status(out)["driver"]
    assert (driver["clock_outliers"], driver["clock_resets"], driver["frames"]) == (1, 0, TICKS - 1)
    assert last_status(out)["dropped_stale"] == 0


@pytest.mark.parametrize("jump_s", [100.0, -100.0])
def test_a_clock_that_jumps_is_followed_within_three_frames_and_none_is_lost(forecaster, fake_clock, demo_frames,
                                                                              jump_s, caplog):
    def jump(bridge, k):
        return bridge.send(k, device_shift_us=int(jump_s * 1e6) if k >= FAULT else 0)

    with caplog.at_level(logging.WARNING):
        out = stream(forecaster, fake_clock, demo_frames, jump)
    assert_forecasts_resume(out, FAULT)
    driver = last_status(out)["driver"]
    assert (driver["clock_resets"], driver["clock_outliers"], driver["frames"]) == (1, 0, TICKS)
    assert any(f"its time jumped {jump_s:+.3f} s against the host's, 3 stamps in a row" in m for m in caplog.messages)


def test_sequence_and_device_time_wrap_without_a_fault(forecaster, fake_clock, demo_frames):
    """The sequence wraps at FAULT (65535 -> 0) and the u32 microseconds 10 frames later."""
    bridge = Bridge([frame.positions for frame in demo_frames], device_us=(1 << 32) - (FAULT + 10) * 40_000,
                    sequence=(1 << 16) - FAULT)
    out = stream(forecaster, fake_clock, demo_frames, lambda bridge, k: bridge.send(k), bridge=bridge)
    assert_forecasts_resume(out, FAULT)
    status = last_status(out)
    assert (status["driver"]["clock_resets"], status["driver"]["clock_outliers"], status["driver"]["lost"]) == (0, 0, 0)
    assert status["driver"]["frames"] == TICKS and status["dropped_stale"] == 0


@pytest.mark.parametrize("bad_frames", [3, 50])
def test_frames_of_the_wrong_joint_count_are_counted_and_starve_the_input_loudly(forecaster, fake_clock, demo_frames,
                                                                                 bad_frames, caplog):
    """10 joints where the joint map needs 17 (valid CRC): each counted in driver.errors; 50 of them (2 s) starve
    the input, which status says, with why, and the log warns of at most once a second."""
    def wrong(bridge, k):
        return bridge.send(k, joints=10 if FAULT <= k < FAULT + bad_frames else 17)

    with caplog.at_level(logging.WARNING):
        out = stream(forecaster, fake_clock, demo_frames, wrong)
    assert_forecasts_resume(out, FAULT + bad_frames)
    status = last_status(out)
    assert status["driver"]["errors"] == bad_frames and status["driver"]["frames"] == TICKS - bad_frames
    assert status["driver"]["last_error"] == "frame of 10 joints, joint_map needs 17"
    assert status["input"] == {"state": "flowing", "reason": ""}
    inputs = [s["input"] | {"body": s} for s in out.kind("status")]
    starving = [r.getMessage() for r in caplog.records if r.getMessage().startswith("input starved: ")]
    if bad_frames == 3:
        assert all(i["state"] == "flowing" for i in inputs) and not starving
        return
    starved = [i for i in inputs if i["state"] == "starved"]
    assert len(starved) == 1 and starved[0]["reason"].endswith(
        " driver.errors (frame of 10 joints, joint_map needs 17)")
    # Starved from 1 s after the first bad frame to the first good one: warned at once, then each second.
    assert 1 <= len(starving) <= 2 and "input no longer starved: flowing" in caplog.messages
    # What `skelcast echo --kind status` prints.
    head, body = describe_message("status", starved[0]["body"]).split("\n")
    assert head.startswith(f"status: input starved ({starved[0]['reason']}), driver running, in 0.0 Hz, out ")
    assert json.loads(body)["input"]["state"] == "starved"


def test_frames_that_all_arrive_stale_starve_the_input_and_status_says_so(forecaster, fake_clock, demo_frames):
    """A silent outage: every frame dropped as too old while status said `driver running` and nothing
    else. Here the link gets 0.3 s slower, which the clock takes for delay (it is within its tolerance), at a node
    that takes frames at most 0.2 s old."""
    def slower(bridge, k):
        return bridge.send(k, device_shift_us=-300_000 if k >= FAULT else 0)

    out = stream(forecaster, fake_clock, demo_frames, slower, ticks=140, max_age_s=0.2)
    assert not (fresh_forecast_times(out) > arrival(FAULT)).any()
    status = last_status(out)
    assert status["input"]["state"] == "starved" and status["dropped_stale"] == 140 - FAULT
    assert status["input"]["reason"] == (f"nothing used for 3.2 s, all dropped: {140 - FAULT} dropped_stale (the newest "
                                         "0.305 s old)")  # 0.3 s, + the 4.7 ms the frame takes on the wire
    assert status["driver"]["state"] == "running" and status["driver"]["errors"] == 0


def test_a_host_clock_stepped_back_an_hour_silences_no_timer(forecaster, fake_clock, demo_frames, caplog):
    """NTP steps the host clock back an hour at FAULT, and the driver's clock follows (its stamps an hour earlier):
    status, coasting and loss run on a monotonic clock, so status still comes every second and counts what was
    dropped, and the track, whose frames now come before its newest, is lost and started again."""
    out, clock, monotonic0 = Collect(), fake_clock(HOST0), 5_000_000_000
    node = Node(SerialBridgeDriver(serial_settings("/dev/ttyFAULTS")), forecaster, out, SensorTransform.identity(),
                clock=clock)
    back_ns = [3600 * 10**9 if k >= FAULT else 0 for k in range(TICKS)]
    for k, frame in enumerate(demo_frames[:TICKS]):
        clock.now = arrival(k) - back_ns[k]
        stamped = dataclasses.replace(frame, capture_time_ns=HOST0 + k * FRAME_NS - back_ns[k],
                                      positions=frame.positions.copy())
        node.step([stamped], clock.now, monotonic0 + k * FRAME_NS + ARRIVAL_NS)
    statuses = out.kind("status")
    assert len(statuses) == TICKS // 25  # one a second, from the first step
    assert statuses[-1]["dropped_out_of_order"] == 26 and statuses[-1]["input"]["state"] == "flowing"
    assert ("input starved: nothing used for 1.0 s, all dropped: 26 dropped_out_of_order (the newest 3.6e+03 s before "
            "its track's newest)") in caplog.messages  # the second until the track was lost
    times = np.array([f["publish_ns"] for f in out.kind("forecast") if any(p["state"] == "tracked" for p in f["people"])])
    after = times[times < arrival(0)]  # stamped on the stepped clock
    assert len(after) and (after[0] - (arrival(FAULT) - back_ns[FAULT])) / 1e9 <= 1.5


@pytest.mark.slow
def test_a_bridge_restarted_mid_stream_over_a_pty_is_forecast_again_within_a_second(forecaster, demo_frames):
    """In real time through the threaded node: after a bridge's reset (a hello, then its numbers and clock from 0)
    the node forecasts again without a restart."""
    bridge = Pty()
    driver = SerialBridgeDriver(serial_settings(bridge.path), reconnect_s=(0.05, 0.2))
    out = Collect()
    node = Node(driver, forecaster, out, SensorTransform.identity(), status_every_s=0.5)
    runner = threading.Thread(target=node.run, daemon=True)
    try:
        runner.start()
        time.sleep(0.3)  # the driver opens the port
        start = time.monotonic_ns()
        boot, sequence = start - 5_000_000_000, 0  # the bridge has been up 5 s
        for k in range(100):
            now = time.monotonic_ns()
            if k == 50:  # it restarts: a hello, then its numbers and clock from 0
                boot, restarted_ns = now, time.time_ns()
                os.write(bridge.master, b"\x00" + encode_hello(0, 0, 17, joint_names_hash(), 1, 25))
                sequence = 1
            os.write(bridge.master, encode_skeleton(sequence, (now - boot) // 1000, demo_frames[k].positions))
            sequence += 1
            time.sleep(max(0.0, (start + (k + 1) * FRAME_NS - time.monotonic_ns()) / 1e9))
    finally:
        node.stop()
        runner.join(timeout=5)
        bridge.close()
    times = fresh_forecast_times(out)
    after = times[times >= restarted_ns]
    assert len(after) >= 25 and (after[0] - restarted_ns) / 1e9 <= 1.0
    assert driver.health().clock_resets == 1 and out.kind("status")[-1]["input"]["state"] == "flowing"


# The canonical joint at each COCO keypoint (nose, eyes, ears, shoulders, elbows, wrists, hips, knees, ankles; left
# before right): what the DepthAI driver makes of them gives the canonical joints back (model/runtime/skeleton.py).
CANONICAL_OF_COCO = [9, 10, 10, 10, 10, 11, 14, 12, 15, 13, 16, 4, 1, 5, 2, 6, 3]
STEADY0 = datetime.timedelta(seconds=1000)  # dai.Clock (the host's steady clock) at HOST0


def test_a_depthai_queue_closing_mid_run_is_reconnected_and_forecast_again_within_a_second(
        forecaster, fake_clock, demo_frames, monkeypatch, caplog):
    """A lost camera: the detections queue closes under the driver (depthai's
    QueueException) 3 s in; the driver waits 0.5 s, opens the device again (booted anew: its clock from 0) and
    the node, stepped every 40 ms all along, forecasts again."""
    settings = SHIPPED
    camera = settings.camera_transform()
    clock = fake_clock(HOST0)

    def message(k, booted_s):
        """The k-th detections (10 Hz) of the clip's person, from a device booted at `booted_s` on dai.Clock."""
        world = demo_frames[round(k * 2.5)].positions
        optical_mm = (world - camera.translation) @ camera.rotation * 1000.0
        synced = STEADY0 + datetime.timedelta(milliseconds=100 * k)
        person = (optical_mm[CANONICAL_OF_COCO], np.full(17, 0.9))
        return spatial_detections([person], synced, synced - datetime.timedelta(seconds=booted_s))

    def arrival_ns(detections):  # 30 ms after the capture
        return HOST0 + (detections.getTimestamp() - STEADY0) // datetime.timedelta(microseconds=1) * 1000 + 30_000_000

    out, last_step = Collect(), [HOST0]

    def advance(to_ns):
        """The node steps every 40 ms, frames or none, as Node.run does, up to host time `to_ns`."""
        while last_step[0] + FRAME_NS < to_ns:
            last_step[0] = clock.now = last_step[0] + FRAME_NS
            node.step([], clock.now)
        clock.now = last_step[0] = to_ns

    first, second = [message(k, 900.0) for k in range(30)], [message(k, 1003.4) for k in range(36, 80)]
    oak = FakeOak(monkeypatch, connections=[first + [dai.MessageQueue.QueueException("queue closed")], second],
                  before_each=lambda item: advance(arrival_ns(item)) if isinstance(item, dai.SpatialImgDetections)
                  else None)
    monkeypatch.setattr(dai.Clock, "now", staticmethod(
        lambda: STEADY0 + datetime.timedelta(microseconds=(clock.now - HOST0) // 1000)))
    monkeypatch.setattr(depthai_pose, "time", SimpleNamespace(monotonic=lambda: clock.now / 1e9,
                                                              time_ns=lambda: clock.now))
    driver = oak.driver = DepthAIPoseDriver(settings, reconnect_s=(0.5, 0.5))
    driver._pause = lambda seconds: advance(clock.now + int(seconds * 1e9))
    node = Node(driver, forecaster, out, camera, clock=clock, status_every_s=0.25)
    with caplog.at_level(logging.WARNING):
        for frame in driver.frames():
            node.step([frame], clock.now)

    times, first_good = fresh_forecast_times(out), arrival_ns(second[0])
    assert (times < arrival_ns(first[-1])).sum() >= 10, "no forecasts before the fault"
    after = times[times >= first_good]
    assert len(after) and (after[0] - first_good) / 1e9 <= 1.0, (after[:1] - first_good) / 1e9
    assert arrival_ns(second[-1]) - after[-1] <= FRAME_NS and np.all(np.diff(after) <= 3 * FRAME_NS)
    outage = [s["driver"] for s in out.kind("status") if s["driver"]["state"] == "reconnecting"]
    assert outage and outage[0]["last_error"] == f"OAK device {FAKE_ID}: queue closed"
    final = [s for s in out.kind("status") if s["driver"]["state"] == "running"][-1]
    assert (final["driver"]["clock_resets"], final["driver"]["clock_outliers"], final["driver"]["errors"]) == (1, 0, 1)
    assert final["input"]["state"] == "flowing" and final["dropped_stale"] == 0
    assert (f"depthai: clock re-synchronised (OAK device {FAKE_ID} reconnected: its clock began again): offset moved "
            "+103.400 s") in caplog.messages


@pytest.mark.slow
def test_subscribers_that_never_read_hold_nothing_up(forecaster, fake_clock, demo_frames):
    """50 subscribers that never read: 45 planners (CONFLATE: their socket takes everything, keeping the newest)
    and 5 sockets of every message whose buffers are full (the node's queue to them fills and drops): the node's
    sends never wait or fail, and a planner reading beside them gets every forecast, in order. What they cost in
    time is a benchmark's question (python -m skelcast.node.checks.publish_bench), not this test's."""
    publisher = Publisher("tcp://127.0.0.1:*")
    idle = [Subscriber(publisher.endpoint, "forecast") for _ in range(45)]
    full = [zmq.Context.instance().socket(zmq.SUB) for _ in range(5)]
    for socket in full:
        socket.setsockopt(zmq.RCVHWM, 1)
        socket.setsockopt(zmq.RCVBUF, 4096)
        socket.setsockopt(zmq.SUBSCRIBE, b"")
        socket.setsockopt(zmq.LINGER, 0)
        socket.connect(publisher.endpoint)
    planner = Subscriber(publisher.endpoint, "forecast", conflate=False)
    seqs, done = [], threading.Event()

    def read():
        while not done.is_set() or planner._socket.poll(0):
            message = planner.receive(timeout_s=0.05)
            if message is not None:
                seqs.append(message[1]["seq"])

    reader = threading.Thread(target=read)
    try:
        time.sleep(0.5)  # every subscription reaches the publisher (a PUB socket drops what no subscriber wants)
        for _ in range(300):  # what fills the full ones' buffers: 20 MB of another topic than the planners', paced
            publisher.send(topic_prefix("meta") + bytes(65536))  # so that the node's queue to them keeps draining
            time.sleep(0.001)
        reader.start()
        clock = fake_clock(HOST0)
        node = Node(SerialBridgeDriver(serial_settings("/dev/ttyFAULTS")), forecaster, publisher,
                    SensorTransform.identity(), clock=clock)
        for k, frame in enumerate(demo_frames[:250]):
            clock.now = arrival(k)
            node.step([dataclasses.replace(frame, capture_time_ns=HOST0 + k * FRAME_NS,
                                           positions=frame.positions.copy())], clock.now)
        time.sleep(0.5)  # what is on its way arrives
        held = []  # the forecasts each full socket got
        for socket in full:
            held.append(0)
            while socket.poll(50):
                held[-1] += socket.recv().startswith(topic_prefix("forecast"))
    finally:
        done.set()
        reader.join(timeout=5)
        for socket in [planner, *idle, *full]:
            socket.close()
        publisher.close()
    assert node.counters["published"] >= 200 and node.counters["errors"] == 0
    assert seqs == list(range(node.seq)), (len(seqs), node.seq)
    assert max(held) < node.seq, held  # dropped for them, not waited for
