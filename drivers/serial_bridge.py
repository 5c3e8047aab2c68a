"""Serial mocap bridge: skeleton frames over a serial line (pyserial), wire format v1 of docs/protocol.md.

Each frame on the wire is COBS(payload || crc16) || 0x00, CRC-16/CCITT-FALSE (binascii.crc_hqx with
0xFFFF) over the payload, little-endian. This file holds the codec, the sender of `skelcast serial-send`
(`send_recording`), the receiver that turns a byte stream into checked messages, and the driver with
reconnection, which follows the bridge's sequence numbers and maps its clock to the host's
(drivers/device_clock.py); it is the one module that imports pyserial. COBS is written
here: the PyPI `cobs` package ships no wheel for this Python.
"""

import binascii
import hashlib
import logging
import os
import struct
import time
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import serial
from serial.tools.list_ports import comports

from skelcast.drivers.base import Driver, DriverError
from skelcast.drivers.device_clock import DeviceClock
from skelcast.drivers.settings import SerialSettings
from skelcast.model.runtime.contract import SkeletonFrame
from skelcast.model.runtime.rate import FPS
from skelcast.model.runtime.skeleton import CANONICAL_JOINTS

VERSION = 1
SKELETON_F32, SKELETON_I16, HEARTBEAT, HELLO = 1, 2, 3, 4
FLAG_CONFIDENCE = 0x01
HEADER = struct.Struct("<BBHIBB")  # version, type, sequence, device time (us), joint count, flags
HELLO_BODY = struct.Struct("<BIHH")  # joint count, joint-names hash, firmware version, nominal rate (Hz)
MAX_JOINTS = 64
# The largest legal frame (64 float32 joints with confidences) plus COBS overhead: a longer run without
# a delimiter is noise and is discarded.
MAX_FRAME_BYTES = 2 * (HEADER.size + MAX_JOINTS * 13 + 2)
BITS_PER_BYTE = 10  # 8N1: start + 8 data + stop
WARN_EVERY_S = 30.0  # a port that stays closed is warned about again this often (the status says it always)

log = logging.getLogger(__name__)


def joint_names_hash(names: tuple[str, ...] = CANONICAL_JOINTS) -> int:
    """u32: the first 4 bytes (little-endian) of SHA-256 over the comma-joined joint names."""
    return int.from_bytes(hashlib.sha256(",".join(names).encode()).digest()[:4], "little")


def crc16(payload: bytes) -> int:
    return binascii.crc_hqx(payload, 0xFFFF)


def cobs_encode(data: bytes) -> bytes:
    """Consistent overhead byte stuffing: `data` without any 0x00 byte (the delimiter is not appended)."""
    out, block = bytearray(), bytearray()
    for byte in data:
        if byte == 0:
            out += bytes([len(block) + 1]) + block
            block.clear()
        else:
            block.append(byte)
            if len(block) == 254:
                out += b"\xff" + block
                block.clear()
    return bytes(out + bytes([len(block) + 1]) + block)


def cobs_decode(data: bytes) -> bytes:
    """The inverse of `cobs_encode`; ValueError for a malformed block."""
    out, i, n = bytearray(), 0, len(data)
    while i < n:
        code = data[i]
        if code == 0 or i + code > n:
            raise ValueError("malformed COBS block")
        out += data[i + 1:i + code]
        i += code
        if code < 0xFF and i < n:
            out.append(0)
    return bytes(out)


def frame_bytes(payload: bytes) -> bytes:
    """One wire frame: COBS(payload || crc16 LE) || 0x00."""
    return cobs_encode(payload + struct.pack("<H", crc16(payload))) + b"\x00"


def encode_skeleton(sequence: int, device_time_us: int, positions: np.ndarray, confidence: np.ndarray | None = None,
                    millimetres: bool = False) -> bytes:
    """A skeleton frame: positions (J, 3) metres (NaN = missing), confidence (J,) in [0, 1] or None.

    Message type 2 (int16 mm) sends a missing joint as -32768 on every axis.
    """
    positions = np.asarray(positions, dtype=np.float64)
    flags = FLAG_CONFIDENCE if confidence is not None else 0
    kind = SKELETON_I16 if millimetres else SKELETON_F32
    body = HEADER.pack(VERSION, kind, sequence & 0xFFFF, device_time_us & 0xFFFFFFFF, len(positions), flags)
    if millimetres:
        mm = np.where(np.isnan(positions), -32768, np.clip(np.round(positions * 1000), -32767, 32767))
        body += mm.astype("<i2").tobytes()
    else:
        body += positions.astype("<f4").tobytes()
    if confidence is not None:
        body += np.round(np.clip(np.asarray(confidence), 0, 1) * 255).astype(np.uint8).tobytes()
    return frame_bytes(body)


def encode_heartbeat(sequence: int, device_time_us: int) -> bytes:
    return frame_bytes(HEADER.pack(VERSION, HEARTBEAT, sequence & 0xFFFF, device_time_us & 0xFFFFFFFF, 0, 0))


def encode_hello(sequence: int, device_time_us: int, joint_count: int, names_hash: int, firmware_version: int,
                 rate_hz: int) -> bytes:
    header = HEADER.pack(VERSION, HELLO, sequence & 0xFFFF, device_time_us & 0xFFFFFFFF, 0, 0)
    return frame_bytes(header + HELLO_BODY.pack(joint_count, names_hash, firmware_version, rate_hz))


def open_port(port: str, baud: int) -> "serial.Serial":
    """The serial port at `port` opened to send at `baud`; OSError names the port when it cannot be opened."""
    try:
        return serial.Serial(port, baud)
    except (serial.SerialException, OSError) as exc:
        raise OSError(f"cannot open {port}: {exc}") from None


def send_recording(driver: Driver, link, millimetres: bool = False, clock=time.monotonic_ns) -> int:
    """Stream a driver's frames (for `skelcast serial-send`, a real-time replay) over an open serial `link`
    as a bridge would: a 0x00 to resynchronise, the hello, then one skeleton frame per frame (int16 mm with
    `millimetres`, else float32) stamped with the microseconds since the start. Closes the link when the
    driver ends or is stopped, and returns the frames sent."""
    start, sent = clock(), 0
    with link:
        link.write(b"\x00" + encode_hello(0, 0, len(CANONICAL_JOINTS), joint_names_hash(), 1, FPS))
        for sequence, frame in enumerate(driver.frames(), start=1):
            device_us = (clock() - start) // 1000
            link.write(encode_skeleton(sequence, device_us, frame.positions, frame.confidence, millimetres))
            sent += 1
    return sent


@dataclass
class Message:
    kind: int
    sequence: int
    device_time_us: int
    wire_bytes: int  # the frame's length on the wire, delimiter included
    positions: np.ndarray = None  # (J, 3) float32 metres, NaN = missing (skeleton kinds)
    confidence: np.ndarray = None  # (J,) float32 (ones when the frame carries none)
    hello: tuple = None  # (joint count, names hash, firmware version, rate Hz)


def parse_payload(payload: bytes, wire_bytes: int) -> "Message":
    """A checked payload (CRC removed) -> Message; ValueError says what is wrong."""
    if len(payload) < HEADER.size:
        raise ValueError(f"payload of {len(payload)} bytes is shorter than the {HEADER.size}-byte header")
    version, kind, sequence, device_us, joints, flags = HEADER.unpack_from(payload)
    if version != VERSION:
        raise ValueError(f"wire version {version}, this receiver knows {VERSION}")
    body = payload[HEADER.size:]
    if kind == HEARTBEAT and not body:
        return Message(kind, sequence, device_us, wire_bytes)
    if kind == HELLO and len(body) == HELLO_BODY.size:
        return Message(kind, sequence, device_us, wire_bytes, hello=HELLO_BODY.unpack(body))
    if kind not in (SKELETON_F32, SKELETON_I16):
        raise ValueError(f"message type {kind} with {len(body)} body bytes is not a known message")
    width = 4 if kind == SKELETON_F32 else 2
    expected = joints * 3 * width + (joints if flags & FLAG_CONFIDENCE else 0)
    if joints == 0 or joints > MAX_JOINTS or len(body) != expected:
        raise ValueError(f"skeleton of {joints} joints needs {expected} body bytes, got {len(body)}")
    raw = np.frombuffer(body, dtype="<f4" if width == 4 else "<i2", count=joints * 3).reshape(joints, 3)
    if kind == SKELETON_F32:
        positions = raw.astype(np.float32)
    else:
        positions = np.where(raw == -32768, np.nan, raw / 1000.0).astype(np.float32)
    if flags & FLAG_CONFIDENCE:
        confidence = np.frombuffer(body, dtype=np.uint8, offset=joints * 3 * width).astype(np.float32) / 255
    else:
        confidence = np.ones(joints, dtype=np.float32)
    return Message(kind, sequence, device_us, wire_bytes, positions, confidence)


class Receiver:
    """Bytes in (any chunking), checked messages out; every rejected frame is counted by its reason."""

    def __init__(self):
        self._buffer = bytearray()
        self.counts = {"messages": 0, "crc_errors": 0, "malformed": 0, "overflow": 0}
        self.last_error = ""  # why the newest rejected frame was

    @property
    def rejected(self) -> int:
        """Frames (and runaway buffers) dropped so far, whatever the reason."""
        return self.counts["crc_errors"] + self.counts["malformed"] + self.counts["overflow"]

    def feed(self, data: bytes) -> list["Message"]:
        """Messages completed by `data`, in order."""
        self._buffer += data
        messages = []
        while True:
            end = self._buffer.find(0)
            if end < 0:
                if len(self._buffer) > MAX_FRAME_BYTES:  # runaway input: no delimiter for too long
                    self.counts["overflow"] += 1
                    self.last_error = f"no frame delimiter in {len(self._buffer)} bytes"
                    self._buffer.clear()
                return messages
            frame = bytes(self._buffer[:end])
            del self._buffer[:end + 1]
            if frame:
                message = self._check(frame)
                if message is not None:
                    messages.append(message)

    def _check(self, frame):
        try:
            decoded = cobs_decode(frame)
        except ValueError as exc:
            self.counts["malformed"] += 1
            self.last_error = str(exc)
            return None
        if len(decoded) < 3 or crc16(decoded[:-2]) != struct.unpack("<H", decoded[-2:])[0]:
            self.counts["crc_errors"] += 1
            self.last_error = f"a {len(frame) + 1}-byte frame failed its CRC"
            return None
        try:
            message = parse_payload(decoded[:-2], len(frame) + 1)
        except ValueError as exc:
            self.counts["malformed"] += 1
            self.last_error = str(exc)
            return None
        self.counts["messages"] += 1
        return message


def sequence_step(previous: int, sequence: int) -> int:
    """Steps from one u16 sequence number to the next, across the wrap: 1 when consecutive, more after lost
    messages, 0 or less when the numbering went back (the bridge restarted)."""
    return ((sequence - previous + 0x8000) & 0xFFFF) - 0x8000


def check_joint_map(joint_map) -> None:
    """ValueError unless `joint_map` has one entry (a wire joint index) per canonical joint."""
    if len(joint_map) != len(CANONICAL_JOINTS):
        raise ValueError(f"joint_map needs {len(CANONICAL_JOINTS)} entries, got {len(joint_map)}")


class SerialBridgeDriver(Driver):
    """Frames from a serial mocap bridge at `settings.port` and `settings.baud`, one track (`track_id`);
    `settings.joint_map[i]` is the wire joint that is canonical joint i.

    A port that does not exist when the driver starts is a DriverError (a mistyped port would otherwise
    wait for ever); one that exists but cannot be opened, or that goes away later (unplugged), is
    retried with backoff, reported as `reconnecting` with the OS error, and logged at WARNING on the
    first failure and every `warn_every_s` after.

    A bridge that restarts (a hello, a sequence that goes back, or one that jumps while the device time
    goes back) resets the device clock, which re-synchronises on the next stamp; the clock itself catches
    jumps and wild stamps. Every message dropped is counted once: `errors` (corrupt, malformed, or too few
    joints for the map), `clock_outliers` (a wild stamp), `lost` (never arrived).
    """

    name = "serial"

    def __init__(self, settings: SerialSettings, track_id: int = 0, reconnect_s: tuple[float, float] = (0.1, 2.0),
                 warn_every_s: float = WARN_EVERY_S):
        super().__init__()
        self.port, self.baud, self.track_id = settings.port, settings.baud, track_id
        self.joint_map = list(settings.joint_map)
        check_joint_map(self.joint_map)
        self.reconnect_s, self.warn_every_s = reconnect_s, warn_every_s
        self.receiver = Receiver()
        self.clock = DeviceClock(f"serial:{self.port}")
        self._sequence = None  # the newest message's

    def _check_port_exists(self):
        if not os.path.exists(self.port):
            ports = sorted(p.device for p in comports())
            self._health.state = "failed"
            self._health.last_error = f"serial port {self.port} does not exist"
            raise DriverError(f"{self._health.last_error} (serial ports here: {', '.join(ports) or 'none'}; "
                              "[driver] serial_port or --port)")

    def _open(self):
        delay, failures, warned_at = self.reconnect_s[0], 0, None
        while not self._stopping:
            try:
                port = serial.Serial(self.port, self.baud, timeout=0.05)
            except (serial.SerialException, OSError) as exc:
                failures += 1
                self._health.connected, self._health.state = False, "reconnecting"
                self._health.last_error = f"{self.port}: {exc}"
                if warned_at is None or time.monotonic() - warned_at >= self.warn_every_s:
                    log.warning("serial port %s cannot be opened (%d tries so far): %s; retrying", self.port,
                                failures, exc)
                    warned_at = time.monotonic()
                self._pause(delay)
                delay = min(2 * delay, self.reconnect_s[1])
                continue
            if failures:  # at WARNING too: whoever saw the failures sees them end
                log.warning("serial port %s open after %d failed tries", self.port, failures)
            return port
        return None

    def frames(self) -> Iterator[SkeletonFrame]:
        self._check_port_exists()
        while not self._stopping:
            port = self._open()
            if port is None:
                break
            self._health.connected, self._health.state = True, "running"
            try:
                while not self._stopping:
                    data = port.read(port.in_waiting or 1)
                    yield from self.receive(data, time.time_ns())
            except (serial.SerialException, OSError) as exc:  # unplugged: report, then reconnect
                self._health.connected, self._health.state = False, "reconnecting"
                self._health.last_error = f"{self.port}: {exc}"
                log.warning("serial port %s lost: %s; reconnecting", self.port, exc)
            finally:
                port.close()
        self._health.connected, self._health.state = False, "stopped"

    def receive(self, data: bytes, arrival_ns: int) -> list[SkeletonFrame]:
        """The frames completed by `data`, bytes read from the port at host time `arrival_ns` (epoch ns); the
        health counts the rest. frames() calls it with each read."""
        rejected = self.receiver.rejected
        messages = self.receiver.feed(data)
        if self.receiver.rejected > rejected:
            self._health.errors += self.receiver.rejected - rejected
            self._health.last_error = self.receiver.last_error
        frames = []
        for message in messages:
            # Arrival is of the frame's last byte; it was sent when its first byte was.
            sent_ns = arrival_ns - message.wire_bytes * BITS_PER_BYTE * 1_000_000_000 // self.baud
            self._follow_sequence(message, sent_ns)
            for released, capture_ns in self.clock.stamp(message, message.device_time_us, sent_ns):
                frame = self._frame(released, capture_ns)
                if frame is not None:
                    frames.append(frame)
        self._health.frames += len(frames)
        self._health.clock_resets, self._health.clock_outliers = self.clock.resets, self.clock.outliers
        return frames

    def _follow_sequence(self, message, sent_ns):
        """Count the messages lost before this one, or reset the clock when the bridge restarted: it says so
        with a hello, or its numbering went back, or jumped while its time went back."""
        previous, self._sequence = self._sequence, message.sequence
        if message.kind == HELLO:
            self.clock.reset("a hello: the bridge restarted")
        elif previous is not None:
            step = sequence_step(previous, message.sequence)
            if step <= 0:
                self.clock.reset(f"sequence went from {previous} back to {message.sequence}: the bridge restarted")
            elif step > 1 and self.clock.behind(message.device_time_us, sent_ns):
                self.clock.reset(f"sequence jumped from {previous} to {message.sequence} and device time went back: "
                                 "the bridge restarted")
            else:
                self._health.lost += step - 1

    def _frame(self, message, capture_ns):
        if message.positions is None:  # a heartbeat or a hello: only for the clock
            return None
        if max(self.joint_map) >= len(message.positions):
            self._health.errors += 1
            self._health.last_error = (f"frame of {len(message.positions)} joints, joint_map needs "
                                       f"{max(self.joint_map) + 1}")
            return None
        return SkeletonFrame(capture_ns, message.positions[self.joint_map], message.confidence[self.joint_map],
                             self.track_id, f"serial:{self.port}")
