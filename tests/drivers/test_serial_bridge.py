"""The serial mocap bridge (drivers/serial_bridge.py): codec, receiver, clock, and real pseudo-terminals."""

import logging
import os
import select
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from fakes import Pty
from hypothesis import given
from hypothesis import strategies as st

from skelcast.drivers.base import DriverError
from skelcast.drivers.replay import ReplayDriver
from skelcast.drivers.serial_bridge import (
    BITS_PER_BYTE,
    HEARTBEAT,
    HELLO,
    MAX_FRAME_BYTES,
    SKELETON_F32,
    SKELETON_I16,
    Receiver,
    SerialBridgeDriver,
    cobs_decode,
    cobs_encode,
    crc16,
    encode_heartbeat,
    encode_hello,
    encode_skeleton,
    joint_names_hash,
    open_port,
    send_recording,
    sequence_step,
)
from skelcast.model.data.recording import write_recording
from skelcast.model.runtime.contract import SkeletonFrame
from skelcast.node.config import ConfigError, load_config, packaged_config


def serial_settings(port, **changes):
    """The shipped config.toml's serial settings at `port`, with `changes`."""
    return replace(packaged_config().driver.serial, port=str(port), **changes)


def pose(seed, joints=17):
    return np.random.default_rng(seed).normal(scale=0.5, size=(joints, 3)).astype(np.float32)


def test_crc_is_ccitt_false():
    assert crc16(b"123456789") == 0x29B1


@given(st.binary(max_size=700))
def test_cobs_round_trip_has_no_zero_bytes(data):
    encoded = cobs_encode(data)
    assert 0 not in encoded and cobs_decode(encoded) == data
    assert len(encoded) <= len(data) + 1 + len(data) // 254


def test_skeleton_float32_and_int16_round_trip():
    positions, confidence = pose(1), np.linspace(0, 1, 17)
    positions[5] = np.nan
    (f32,) = Receiver().feed(encode_skeleton(7, 123456, positions, confidence))
    assert (f32.kind, f32.sequence, f32.device_time_us) == (SKELETON_F32, 7, 123456)
    np.testing.assert_array_equal(f32.positions, positions)  # NaN = missing, bit for bit otherwise
    np.testing.assert_allclose(f32.confidence, np.round(confidence * 255) / 255)
    (i16,) = Receiver().feed(encode_skeleton(8, 0, positions, None, millimetres=True))
    assert np.isnan(i16.positions[5]).all() and (i16.confidence == 1).all()
    np.testing.assert_allclose(i16.positions[np.arange(17) != 5], positions[np.arange(17) != 5], atol=0.0005)


def test_heartbeat_and_hello():
    messages = Receiver().feed(encode_heartbeat(1, 10) + encode_hello(2, 20, 17, joint_names_hash(), 3, 25))
    assert [m.kind for m in messages] == [HEARTBEAT, HELLO]
    assert messages[1].hello == (17, joint_names_hash(), 3, 25)


def test_documented_frame_sizes_and_minimum_baud():
    # docs/protocol.md quotes these: bytes on the wire per 17-joint frame with confidences, and the
    # least baud rate (8N1) for 25 and 60 Hz.
    f32 = len(encode_skeleton(0, 0, pose(0), np.ones(17)))
    i16 = len(encode_skeleton(0, 0, pose(0), np.ones(17), millimetres=True))
    assert (f32, i16) == (235, 133)  # header 10 + joints + confidences 17 + CRC 2 + COBS 1 + delimiter 1
    assert [f32 * BITS_PER_BYTE * hz for hz in (25, 60)] == [58_750, 141_000]
    assert [i16 * BITS_PER_BYTE * hz for hz in (25, 60)] == [33_250, 79_800]


@given(st.integers(0, 233), st.integers(0, 7), st.integers(0, 1000))
def test_a_flipped_bit_is_never_accepted_and_the_next_frame_is(byte, bit, seed):
    good, flipped = encode_skeleton(1, 5, pose(seed)), bytearray(encode_skeleton(2, 6, pose(seed + 1)))
    byte = byte % (len(flipped) - 1)  # any byte but the delimiter
    flipped[byte] ^= 1 << bit
    receiver = Receiver()
    messages = receiver.feed(bytes(flipped) + good)
    assert [m.sequence for m in messages] == [1]
    np.testing.assert_array_equal(messages[0].positions, pose(seed))
    assert receiver.counts["crc_errors"] + receiver.counts["malformed"] >= 1


def test_garbage_truncation_and_runaway_input_are_dropped_and_counted():
    frames = [encode_skeleton(k, 1000 * k, pose(k)) for k in range(4)]
    stream = (b"\x13\x37garbage before the first frame\x00" + frames[0] + frames[1][:50] + b"\x00"
              + frames[2] + b"\xff" * (3 * MAX_FRAME_BYTES) + b"\x00" + frames[3])
    receiver = Receiver()
    messages = [m for i in range(0, len(stream), 7) for m in receiver.feed(stream[i:i + 7])]  # any chunking
    assert [m.sequence for m in messages] == [0, 2, 3]
    assert receiver.counts["overflow"] >= 1 and receiver.counts["crc_errors"] + receiver.counts["malformed"] >= 2
    assert len(receiver._buffer) <= MAX_FRAME_BYTES


def test_sequence_steps_wrap_and_go_back():
    assert sequence_step(4, 5) == 1 and sequence_step(4, 7) == 3
    assert sequence_step(65535, 0) == 1 and sequence_step(65534, 1) == 3
    assert sequence_step(250, 0) == -250 and sequence_step(7, 7) == 0 and sequence_step(0, 65535) == -1


def test_the_driver_maps_device_time_across_its_wrap_with_the_least_delay():
    driver = SerialBridgeDriver(serial_settings("/dev/null-not-opened", baud=1_000_000))
    host0 = 1_700_000_000_000_000_000
    near_wrap = (1 << 32) - 20_000  # us
    # Frames every 10 ms across the u32 wrap, arriving 2 ms (the first), then 0.5, 3, 0.5 and 0.6 ms after they
    # were sent (arrival is of the last byte: + the frame's time on the wire).
    stamps = []
    for k, delay_ms in enumerate([2.0, 0.5, 3.0, 0.5, 0.6]):
        frame = encode_skeleton(k, (near_wrap + 10_000 * k) & 0xFFFFFFFF, pose(k))
        wire_ns = len(frame) * BITS_PER_BYTE * 1000
        (received,) = driver.receive(frame, host0 + k * 10_000_000 + int(delay_ms * 1e6) + wire_ns)
        stamps.append(received.capture_time_ns - host0)
    # The offset is never the lowest of two or more stamps: the 2 ms delay holds until a second 0.5 ms frame
    # confirms the first (frame 3); from there each stamp is 0.5 ms after its true send time, across the wrap.
    assert stamps == [2_000_000, 12_000_000, 22_000_000, 30_500_000, 40_500_000]
    assert driver.health().clock_resets == driver.health().clock_outliers == 0


def test_frames_with_too_few_joints_are_each_counted_and_stay_counted():
    """The receiver's own tally once overwrote the driver's: 10-joint frames were dropped with errors 0."""
    driver, now = SerialBridgeDriver(serial_settings("/dev/null-not-opened")), time.time_ns()
    assert driver.receive(b"".join(encode_skeleton(k, 40_000 * k, pose(k, joints=10)) for k in range(5)), now) == []
    assert driver.receive(encode_skeleton(5, 200_000, pose(5)) + b"\x01\x02\x00", now + 40_000_000)  # + a corrupt one
    health = driver.health()
    assert (health.errors, health.frames, health.lost) == (6, 1, 0)
    assert health.last_error == "malformed COBS block"
    driver.receive(encode_skeleton(6, 240_000, pose(6, joints=10)), now + 80_000_000)
    assert driver.health().errors == 7 and driver.health().last_error == "frame of 10 joints, joint_map needs 17"


# --- real pseudo-terminals --------------------------------------------------------------------------------

def collect(driver, count, timeout_s=20):
    frames, done = [], threading.Event()

    def run():
        for frame in driver.frames():
            frames.append(frame)
            if len(frames) >= count:
                break
        done.set()

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return frames, done, thread


def test_pty_stream_with_corruption_wraps_and_an_unplug(tmp_path):
    baud = packaged_config().driver.serial.baud
    link = tmp_path / "ttyBRIDGE"
    first = Pty(link)
    driver = SerialBridgeDriver(serial_settings(link, baud=baud), reconnect_s=(0.05, 0.2))
    rng = np.random.default_rng(0)
    intact, sent_ns = [], []

    def chunk(k):
        """Frame k as the bridge sends it now: its clock counts real microseconds and wraps 50 ms after frame 0."""
        sequence = (65520 + k) & 0xFFFF
        sent_ns.append(time.monotonic_ns())
        device_us = ((1 << 32) - 50_000 + (sent_ns[-1] - sent_ns[0]) // 1000) & 0xFFFFFFFF
        frame = encode_skeleton(sequence, device_us, pose(k), np.full(17, 0.5))
        kind = k % 5
        if kind == 1:  # a bit flip inside the frame: rejected
            frame = bytearray(frame)
            frame[rng.integers(0, len(frame) - 1)] ^= 1 << rng.integers(0, 8)
            frame = bytes(frame)
        elif kind == 3:  # truncated: rejected
            frame = frame[:rng.integers(1, len(frame) - 1)] + b"\x00"
        else:
            intact.append(k)
        noise = rng.integers(1, 256, size=rng.integers(0, 40)).astype(np.uint8).tobytes() + b"\x00"
        return noise + frame if kind == 4 else frame  # noise bursts before some intact frames

    expected = len([k for k in range(40) if k % 5 not in (1, 3)])
    frames, done, thread = collect(driver, expected)
    try:
        time.sleep(0.3)  # the driver opens the port
        first.write_paced(b"\x55\xaa startup garbage\x00", baud)  # a sender starts with a delimiter
        for k in range(20):
            first.write_paced(chunk(k), baud)
        time.sleep(0.3)
        first.close()  # unplugged
        os.remove(link)
        deadline = time.monotonic() + 5
        while driver.health().state != "reconnecting" and time.monotonic() < deadline:
            time.sleep(0.02)
        assert driver.health().state == "reconnecting" and not driver.health().connected
        second = Pty(link)  # plugged back in (a new device node, the same configured path)
        deadline = time.monotonic() + 5
        while not driver.health().connected and time.monotonic() < deadline:
            time.sleep(0.02)
        assert driver.health().connected
        for k in range(20, 40):
            second.write_paced(chunk(k), baud)
        assert done.wait(10), f"got {len(frames)} of {expected} frames"
        second.close()
    finally:
        driver.stop()
        thread.join(timeout=3)
    assert len(frames) == expected
    for frame, k in zip(frames, intact):
        np.testing.assert_array_equal(frame.positions, pose(k))
    stamps = np.array([f.capture_time_ns for f in frames])
    assert np.all(np.diff(stamps) > 0)  # across the u32 device-time wrap
    assert (sent_ns[19] - sent_ns[0]) / 1e9 > 0.05  # which the first half crossed
    assert driver.health().clock_resets == driver.health().clock_outliers == 0
    counts = driver.receiver.counts
    assert counts["crc_errors"] + counts["malformed"] >= 8 + 8  # every flipped and truncated frame
    assert driver.health().errors >= 16


def test_a_joint_map_reorders_a_bridge_layout():
    reverse = list(range(16, -1, -1))
    driver = SerialBridgeDriver(serial_settings("/dev/null-not-opened", joint_map=reverse))
    (frame,) = driver.receive(encode_skeleton(0, 0, pose(3)), time.time_ns())
    np.testing.assert_array_equal(frame.positions, pose(3)[reverse])
    with pytest.raises(ValueError, match="joint_map needs 17"):
        SerialBridgeDriver(serial_settings("/dev/x", joint_map=(0, 1)))


def test_the_config_builds_the_serial_settings_and_names_a_bad_key(shipped_config):
    config = load_config(shipped_config({"driver.serial_port": "/dev/ttyUSB3", "driver.serial_baud": 115200}))
    assert (config.driver.serial.port, config.driver.serial.baud) == ("/dev/ttyUSB3", 115200)
    assert config.driver.serial.joint_map == tuple(range(17))
    with pytest.raises(ConfigError, match=r"\[driver\] serial_joint_map must have 17 items, got 3"):
        load_config(shipped_config({"driver.serial_joint_map": [0, 1, 2]}))


def test_send_recording_streams_the_hello_then_every_frame(tmp_path):
    clip = tmp_path / "clip.mcap"
    write_recording(clip, [SkeletonFrame(k * 40_000_000, pose(k), np.full(17, 0.5, np.float32), 0, "t")
                           for k in range(5)])
    port = Pty()
    try:
        ticks = iter(range(0, 10**9, 40_000_000))  # the sender's clock: 40 ms a reading
        sent = send_recording(ReplayDriver(clip, rate=0), open_port(port.path, packaged_config().driver.serial.baud), millimetres=True,
                              clock=lambda: next(ticks))
        stream = b""
        while select.select([port.master], [], [], 0.2)[0]:
            stream += os.read(port.master, 4096)
    finally:
        port.close()
    assert sent == 5 and stream.startswith(b"\x00")  # a receiver resynchronises on the first 0x00
    hello, *skeletons = Receiver().feed(stream)
    assert hello.kind == HELLO and hello.hello == (17, joint_names_hash(), 1, 25)
    assert [m.kind for m in skeletons] == [SKELETON_I16] * 5 and [m.sequence for m in skeletons] == [1, 2, 3, 4, 5]
    assert [m.device_time_us for m in skeletons] == [40_000, 80_000, 120_000, 160_000, 200_000]
    np.testing.assert_allclose(skeletons[3].positions, pose(3), atol=0.0005)  # int16 millimetres
    with pytest.raises(OSError, match=f"cannot open {tmp_path / 'absent'}: "):
        open_port(str(tmp_path / "absent"), packaged_config().driver.serial.baud)


@pytest.mark.slow
def test_node_forecasts_from_serial_send_over_a_corrupting_pty_chain(shipped_config, free_endpoint, skelcast):
    """serial-send -> pty A -> a relay that injects noise and bit flips -> pty B -> skelcast run --driver serial."""
    from skelcast.node.transport import Subscriber

    sender_side, node_side = Pty(), Pty()
    endpoint = free_endpoint
    config = shipped_config({"driver.kind": "serial"})
    stop, relayed = threading.Event(), {"frames": 0, "corrupted": 0}
    rng = np.random.default_rng(1)

    def relay():
        while not stop.is_set():
            ready, _, _ = select.select([sender_side.master], [], [], 0.05)
            if not ready:
                continue
            try:
                data = bytearray(os.read(sender_side.master, 4096))
            except OSError:
                return
            for end in [i for i, b in enumerate(data) if b == 0]:
                relayed["frames"] += 1
                if relayed["frames"] % 7 == 0 and end > 5:  # a flipped bit in this frame
                    data[end - 3] ^= 0x10
                    relayed["corrupted"] += 1
            if rng.random() < 0.2:
                data += rng.integers(1, 256, size=30).astype(np.uint8).tobytes() + b"\x00"  # a noise burst
            os.write(node_side.master, bytes(data))

    relay_thread = threading.Thread(target=relay, daemon=True)
    relay_thread.start()
    node = skelcast.start("run", "--config", config, "--port", node_side.path, "--endpoint", endpoint)
    time.sleep(1.0)  # the node opens its port
    sender = skelcast.start("serial-send", "--port", sender_side.path)
    forecasts = Subscriber(endpoint, "forecast", conflate=False)
    status = Subscriber(endpoint, "status")  # the newest only
    try:
        assert forecasts.receive(timeout_s=10) is not None
        start, count = time.monotonic(), 0
        while time.monotonic() - start < 4.0:
            _kind, body = forecasts.receive(timeout_s=2)
            assert np.isfinite(body["people"][0]["forecast"]).all()
            count += 1
        _, health = status.receive(timeout_s=3)
        for process in (sender, node):
            assert skelcast.stop(process) == 0, skelcast.output(process)
    finally:
        stop.set()
        forecasts.close()
        status.close()
        skelcast.close()  # before the ptys close under them
        sender_side.close()
        node_side.close()
    assert relayed["corrupted"] >= 5
    # 25 Hz for 4 s less the corrupted frames: one in 7 is dropped, and the frame after a drop completes
    # two ticks, forecast once (node/runner.py), so about 25 x 6/7 forecasts a second.
    assert 80 <= count <= 105, count
    assert health["driver"]["connected"] and health["driver"]["errors"] >= 1


@pytest.mark.slow
def test_record_captures_a_serial_bridge(tmp_path, shipped_config, skelcast):
    from skelcast.model.data.recording import read_recording

    bridge, out = Pty(), tmp_path / "bridge.mcap"
    recorder = skelcast.start("record", "--config", shipped_config(), "--driver", "serial", "--port", bridge.path,
                              "--seconds", "1.5", "--out", out)
    sent = 0
    try:  # the bridge streams until the recorder has recorded its 1.5 s, however long it takes to start
        while recorder.poll() is None and sent < 1000:
            os.write(bridge.master, encode_skeleton(sent, 40_000 * sent, pose(sent)))
            sent += 1
            time.sleep(0.04)
        assert recorder.wait(timeout=10) == 0, skelcast.output(recorder)
    finally:
        skelcast.close()
        bridge.close()
    frames = list(read_recording(out))
    assert 20 <= len(frames) <= sent and frames[0].source.startswith("serial:")
    first = next(k for k in range(sent) if np.array_equal(frames[0].positions, pose(k)))  # identity transform
    for k, frame in enumerate(frames[:20], start=first):  # then every frame as sent, none lost
        np.testing.assert_array_equal(frame.positions, pose(k))


def test_lost_frames_reach_the_status_message(tmp_path):
    """A bridge that skips 15 sequence numbers: status says driver.lost = 15; a hello restarts the count."""
    from skelcast.drivers.base import SensorTransform
    from skelcast.node.forecaster import PositionsForecaster
    from skelcast.node.protocol import decode
    from skelcast.node.runner import Node

    bridge = Pty()
    driver = SerialBridgeDriver(serial_settings(bridge.path), reconnect_s=(0.05, 0.2))
    sequences = [*range(10), *range(25, 35)]  # 10..24 never arrive (sent in a burst: their stamps 1 ms apart)
    frames, done, thread = collect(driver, len(sequences) + 5)
    try:
        time.sleep(0.3)  # the driver opens the port
        for sequence in sequences:
            os.write(bridge.master, encode_skeleton(sequence, 1000 * sequence, pose(sequence)))
        # The bridge restarts: a hello, then numbers from 0 again; no gap.
        os.write(bridge.master, encode_hello(0, 0, 17, joint_names_hash(), 1, 25))
        for sequence in range(1, 6):
            os.write(bridge.master, encode_skeleton(sequence, 1000 * sequence, pose(sequence)))
        assert done.wait(10), f"got {len(frames)} frames"
    finally:
        driver.stop()
        thread.join(timeout=3)
        bridge.close()
    assert driver.health().lost == 15 and driver.health().errors == 0 and driver.health().clock_resets == 1
    model = Path(__file__).resolve().parents[2] / "model" / "weights" / "constant_velocity_xyz.onnx"
    node = Node(driver, PositionsForecaster(model), None, SensorTransform.identity())
    kind, body = decode(node.status(time.time_ns()).encode())
    assert kind == "status" and body["driver"]["lost"] == 15


def test_a_port_that_cannot_be_opened_warns_at_once_then_rarely_and_status_says_why(tmp_path, caplog):
    not_a_tty = tmp_path / "ttyNOT"
    not_a_tty.write_bytes(b"")  # exists, but is no terminal: every open fails
    driver = SerialBridgeDriver(serial_settings(str(not_a_tty)), reconnect_s=(0.01, 0.02), warn_every_s=0.5)
    thread = threading.Thread(target=lambda: list(driver.frames()), daemon=True)
    with caplog.at_level(logging.WARNING, logger="skelcast.drivers.serial_bridge"):
        thread.start()
        time.sleep(1.2)
        health = driver.health()
        driver.stop()
        thread.join(timeout=3)
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert 2 <= len(warnings) <= 4, warnings  # at 0, 0.5 and 1.0 s; not one per try (there were dozens)
    assert warnings[0].startswith(f"serial port {not_a_tty} cannot be opened (1 tries so far): ")
    assert "Inappropriate ioctl for device" in warnings[0]
    assert (health.connected, health.state) == (False, "reconnecting")
    assert health.last_error.startswith(f"{not_a_tty}: ") and "Inappropriate ioctl" in health.last_error


def test_a_port_that_does_not_exist_fails_the_driver_by_name(tmp_path):
    driver = SerialBridgeDriver(serial_settings(str(tmp_path / "ttyTYPO")))
    with pytest.raises(DriverError, match=rf"^serial port {tmp_path / 'ttyTYPO'} does not exist \(serial ports "
                                          r"here: .*; \[driver\] serial_port or --port\)$"):
        next(driver.frames())
    assert driver.health().state == "failed" and not driver.health().connected


@pytest.mark.parametrize("port", ["missing", "silent"])
def test_record_on_a_bad_port_leaves_no_file_and_says_why(tmp_path, shipped_config, caplog, port):
    from skelcast.node.cli import main

    bridge = Pty() if port == "silent" else None
    path = bridge.path if bridge else str(tmp_path / "ttyTYPO")
    out = tmp_path / "capture.mcap"
    try:
        assert main(["record", "--config", str(shipped_config()), "--driver", "serial", "--port", path,
                     "--seconds", "0.5", "--out", str(out)]) == 2
    finally:
        if bridge:
            bridge.close()
    assert not out.exists()
    errors = [r.getMessage() for r in caplog.records if r.levelno == logging.ERROR]
    expected = (f"no frames recorded, so no {out}: driver serial stopped" if bridge
                else f"serial port {path} does not exist")
    assert any(message.startswith(expected) for message in errors), errors


@pytest.mark.slow
def test_run_on_a_port_that_cannot_be_opened_warns_and_publishes_why(tmp_path, shipped_config, free_endpoint,
                                                                     skelcast):
    """Even at --log-level WARNING a port that never opens is said, and status names it and the OS error."""
    from skelcast.node.transport import Subscriber

    not_a_tty = tmp_path / "ttyNOT"
    not_a_tty.write_bytes(b"")
    node = skelcast.start("--log-level", "WARNING", "run", "--config", shipped_config(), "--driver", "serial",
                          "--port", not_a_tty, "--endpoint", free_endpoint)
    status = Subscriber(free_endpoint, "status")
    try:
        _, body = status.receive(timeout_s=20)
        assert skelcast.stop(node) == 0, skelcast.output(node)
    finally:
        status.close()
    driver = body["driver"]
    assert (driver["connected"], driver["state"], driver["frames"]) == (False, "reconnecting", 0)
    assert driver["last_error"].startswith(f"{not_a_tty}: ") and "Inappropriate ioctl" in driver["last_error"]
    output = skelcast.output(node)
    assert f"WARNING skelcast.drivers.serial_bridge: serial port {not_a_tty} cannot be opened (1 tries so far)" in output
    assert " INFO " not in output
