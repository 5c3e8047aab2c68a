"""The recording format: skeleton frames in an MCAP file, msgpack-encoded (docs/protocol.md, "Recordings").

One channel, topic `/skelcast/skeleton`, message encoding `msgpack` (schemaless, as the MCAP registry
defines it); each message is one person's frame, logged at its capture time. A node recording its own
session adds the channel `/skelcast/forecast`: the forecast messages it published, as their msgpack
payloads, logged at their publish time. Readers of frames ignore it.
"""

import gzip
import struct
from pathlib import Path

import msgpack
import numpy as np
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.writer import Writer

from skelcast.model.contract import FRAME_NS, SkeletonFrame
from skelcast.model.data import DataFormatError, cmu_positions, h36m_positions
from skelcast.model.skeleton import CANONICAL_JOINTS, CANONICAL_PARENTS, CMU, H36M
from skelcast.model.wire import WireError, decode_array, encode_array

TOPIC = "/skelcast/skeleton"
FORECAST_TOPIC = "/skelcast/forecast"
MESSAGE_SCHEMA = "skelcast/skeleton_frame"
VERSION = 1


class RecordingError(ValueError):
    """A recording that cannot be read; the message names the file and, where known, the message."""


def encode_frame(frame):
    return msgpack.packb({
        "schema": MESSAGE_SCHEMA,
        "version": VERSION,
        "capture_time_ns": int(frame.capture_time_ns),
        "track_id": int(frame.track_id),
        "source": frame.source,
        "frame_id": frame.frame_id,
        "positions": encode_array(np.asarray(frame.positions, dtype="<f4")),
        "confidence": encode_array(np.asarray(frame.confidence, dtype="<f4")),
    })


_FRAME_KEYS = {"schema", "version", "capture_time_ns", "track_id", "source", "frame_id", "positions",
               "confidence"}


def decode_frame(data):
    """A SkeletonFrame from message bytes; WireError says what is wrong."""
    try:
        msg = msgpack.unpackb(data, raw=False)
    except (ValueError, msgpack.UnpackException) as exc:
        raise WireError(f"not msgpack: {exc}") from None
    if not isinstance(msg, dict):
        raise WireError("a frame must be a msgpack map")
    missing = _FRAME_KEYS - set(msg)
    if missing:
        raise WireError(f"frame lacks {sorted(missing)}")
    if msg["schema"] != MESSAGE_SCHEMA or type(msg["version"]) is not int or msg["version"] != VERSION:
        raise WireError(f"unsupported frame {msg['schema']!r} version {msg['version']!r}; "
                        f"this reader knows {MESSAGE_SCHEMA!r} version {VERSION}")
    positions = decode_array(msg["positions"], "positions")
    confidence = decode_array(msg["confidence"], "confidence")
    n = len(CANONICAL_JOINTS)
    if positions.shape != (n, 3) or confidence.shape != (n,):
        raise WireError(f"positions must be ({n}, 3) and confidence ({n},), "
                        f"got {positions.shape} and {confidence.shape}")
    for key, kind in (("capture_time_ns", int), ("track_id", int), ("source", str), ("frame_id", str)):
        if type(msg[key]) is not kind:  # exact: a msgpack bool is not an int here
            raise WireError(f"{key} must be {kind.__name__}, got {type(msg[key]).__name__}")
    return SkeletonFrame(
        capture_time_ns=msg["capture_time_ns"],
        positions=positions.astype(np.float32),
        confidence=confidence.astype(np.float32),
        track_id=msg["track_id"],
        source=msg["source"],
        frame_id=msg["frame_id"],
        extra={k: v for k, v in msg.items() if k not in _FRAME_KEYS},
    )


class RecordingWriter:
    """Writes frames to a new MCAP recording; use as a context manager."""

    def __init__(self, path, metadata=None):
        self.path = Path(path)
        self._stream = open(self.path, "wb")
        self._writer = Writer(self._stream)
        self._writer.start(profile="", library="skelcast")
        self._channel = self._writer.register_channel(
            topic=TOPIC,
            message_encoding="msgpack",
            schema_id=0,
            metadata={
                "skelcast.schema": MESSAGE_SCHEMA,
                "skelcast.version": str(VERSION),
                "joint_names": ",".join(CANONICAL_JOINTS),
                "joint_parents": ",".join(str(p) for p in CANONICAL_PARENTS),
                "units": "m",
            },
        )
        self._forecast_channel = None
        self._sequence = 0
        if metadata:
            self._writer.add_metadata("skelcast.recording", {k: str(v) for k, v in metadata.items()})

    def write(self, frame, publish_time_ns=None):
        """Log `frame` at its capture time; publish_time_ns is when it was recorded (default: same)."""
        stamp = int(frame.capture_time_ns)
        self._writer.add_message(self._channel, log_time=stamp, data=encode_frame(frame),
                                 publish_time=stamp if publish_time_ns is None else int(publish_time_ns),
                                 sequence=self._sequence)
        self._sequence += 1

    def write_forecast(self, payload, publish_time_ns):
        """Log one published forecast message (its msgpack payload, docs/protocol.md) at its publish time."""
        if self._forecast_channel is None:
            self._forecast_channel = self._writer.register_channel(
                topic=FORECAST_TOPIC, message_encoding="msgpack", schema_id=0,
                metadata={"skelcast.schema": "skelcast/forecast_stream", "skelcast.version": "1"})
        stamp = int(publish_time_ns)
        self._writer.add_message(self._forecast_channel, log_time=stamp, data=payload, publish_time=stamp,
                                 sequence=self._sequence)
        self._sequence += 1

    def close(self):
        """Finish the file; closing again does nothing (the node closes its recorder when it stops)."""
        if self._stream.closed:
            return
        self._writer.finish()
        self._stream.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def write_recording(path, frames, metadata=None):
    with RecordingWriter(path, metadata) as writer:
        for frame in frames:
            writer.write(frame)


_READ_ERRORS = (McapError, EOFError, OSError, ValueError, KeyError, struct.error)


def _unreadable(path, exc):
    return RecordingError(f"{path}: not a readable MCAP recording ({type(exc).__name__}: {exc})")


def _open(path):
    path = Path(path)
    try:
        return open(path, "rb")
    except FileNotFoundError:
        raise RecordingError(f"recording not found: {path}") from None
    except OSError as exc:
        raise _unreadable(path, exc) from None


def read_recording(path):
    """Yield the SkeletonFrames of a recording in log-time order; RecordingError on a bad file."""
    with _open(path) as stream:
        try:
            reader = make_reader(stream)
            summary = reader.get_summary()
            channels = summary.channels if summary else {}
            ours = [c for c in channels.values() if c.topic == TOPIC]
            if channels and not ours:
                raise RecordingError(f"{path}: no {TOPIC} channel (found {[c.topic for c in channels.values()]})")
            for index, (_, channel, message) in enumerate(reader.iter_messages(topics=[TOPIC])):
                if channel.message_encoding != "msgpack":
                    raise RecordingError(f"{path}: channel {TOPIC} is {channel.message_encoding!r}, not msgpack")
                try:
                    yield decode_frame(message.data)
                except WireError as exc:
                    raise RecordingError(f"{path}: message {index} (log time {message.log_time}): {exc}") from None
        except RecordingError:
            raise
        except _READ_ERRORS as exc:
            raise _unreadable(path, exc) from None


def read_forecasts(path):
    """Yield (publish_time_ns, msgpack payload bytes) of the forecasts a node recorded, in time order."""
    with _open(path) as stream:
        try:
            for _, _, message in make_reader(stream).iter_messages(topics=[FORECAST_TOPIC]):
                yield message.log_time, message.data
        except _READ_ERRORS as exc:
            raise _unreadable(path, exc) from None


def read_metadata(path):
    """The `skelcast.recording` metadata map of a recording ({} if it has none)."""
    with _open(path) as stream:
        try:
            for record in make_reader(stream).iter_metadata():
                if record.name == "skelcast.recording":
                    return dict(record.metadata)
        except _READ_ERRORS as exc:
            raise _unreadable(path, exc) from None
    return {}


def _text_frames(path):
    """A Human3.6M or CMU exp-map text file as canonical world frames at 25 Hz (told apart by width)."""
    opener = gzip.open if path.suffix == ".gz" else open
    try:
        with opener(path, "rt") as f:
            width = len(f.readline().split(","))
    except (OSError, UnicodeDecodeError) as exc:
        raise DataFormatError(f"{path}: not a readable mocap text file ({exc})") from None
    loaders = {H36M.num_columns: h36m_positions, CMU.num_columns: cmu_positions}
    if width not in loaders:
        raise DataFormatError(f"{path}:1: {width} values: neither Human3.6M (99) nor CMU (117) rows")
    positions = loaders[width](path)
    confidence = np.ones(positions.shape[1], dtype=np.float32)
    return [SkeletonFrame(k * FRAME_NS, pose, confidence, 0, path.name) for k, pose in enumerate(positions)]


def load_frames(path):
    """All frames of a replayable file (a recording, or a Human3.6M / CMU exp-map text file), sorted by capture
    time."""
    path = Path(path)
    if path.suffix == ".mcap":
        frames = list(read_recording(path))
    else:
        frames = _text_frames(path)
    return sorted(frames, key=lambda f: f.capture_time_ns)


def describe_recording(path):
    """A few lines summing up a replayable file (a recording, or a Human3.6M / CMU text file, as load_frames
    reads it): metadata, frames, tracks, duration and rate, extent, body size."""
    path = Path(path)
    frames = load_frames(path)
    if not frames:
        return f"{path}: no frames"
    stamps = np.array([f.capture_time_ns for f in frames], dtype=np.int64)
    positions = np.stack([f.positions for f in frames])
    duration = (stamps[-1] - stamps[0]) / 1e9
    heights = np.nanmax(positions[..., 2], axis=1) - np.nanmin(positions[..., 2], axis=1)
    lo, hi = np.nanmin(positions, axis=(0, 1)), np.nanmax(positions, axis=(0, 1))
    return "\n".join([
        f"recording  {path}",
        *(f"  {key}: {value}" for key, value in (read_metadata(path) if path.suffix == ".mcap" else {}).items()),
        f"frames     {len(frames)} from {len({f.source for f in frames})} source(s), "
        f"tracks {sorted({f.track_id for f in frames})}",
        f"duration   {duration:.2f} s, mean rate {(len(frames) - 1) / duration:.2f} Hz" if duration > 0
        else "duration   0 s",
        f"extent     x {lo[0]:.2f}..{hi[0]:.2f} m, y {lo[1]:.2f}..{hi[1]:.2f} m, z {lo[2]:.2f}..{hi[2]:.2f} m"
        f" (frame {frames[0].frame_id})",
        f"body       lowest-to-highest joint {np.nanmin(heights):.2f}..{np.nanmax(heights):.2f} m, "
        f"missing joints {int(np.isnan(positions).any(axis=2).sum())}",
    ])
