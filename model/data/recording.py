"""The recording format: skeleton frames in an MCAP file, msgpack-encoded (docs/protocol.md, "Recordings").

One channel, topic `/skelcast/skeleton`, message encoding `msgpack` (schemaless, as the MCAP registry
defines it); each message is one person's frame, logged at its capture time. A node recording its own
session adds the channel `/skelcast/forecast`: the forecast messages it published, as their msgpack
payloads, logged at their publish time. Readers of frames ignore it.

A recording must survive its writer being killed and must never be replayed corrupt. So the writer
closes a chunk every CHUNK_BYTES (about 1 s of one person's frames) and hands it to the OS at once: a
killed writer loses its open chunk, not the file. Every chunk carries a CRC, as does the data section,
and the reader checks both. It reads the file front to back, without the summary at its end, so a file
cut short (no footer) yields every complete chunk, with a warning naming the file. And each frame is
checked for sense (coordinates within MAX_COORDINATE_M, confidence in [0, 1], capture time = log time),
so even a file written without CRCs is refused when its data is garbage.

What only the data-section CRC covers (the metadata record, which MCAP keeps outside chunks; channels and
messages another writer put there) goes unchecked when a file has none: one cut short before it, or written
without it. The reader says which of what it used is so (`Recording.unverified`, a warning, `skelcast info`),
as it does of chunks written without a CRC.
"""

import gzip
import logging
import os
import struct
from dataclasses import dataclass
from pathlib import Path

import msgpack
import numpy as np
import zstandard
from mcap.exceptions import EndOfFile, McapError
from mcap.records import Channel, Chunk, DataEnd, Message, Metadata
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import Writer

from skelcast.model.data.mocap import DataFormatError, cmu_positions, h36m_positions
from skelcast.model.data.real import read_real, real_frames, real_source
from skelcast.model.runtime.contract import SkeletonFrame
from skelcast.model.runtime.rate import FRAME_NS
from skelcast.model.runtime.skeleton import CANONICAL_JOINTS, CANONICAL_PARENTS, CMU, H36M
from skelcast.model.runtime.wire import WireError, decode_array, encode_array

TOPIC = "/skelcast/skeleton"
FORECAST_TOPIC = "/skelcast/forecast"
MESSAGE_SCHEMA = "skelcast/skeleton_frame"
VERSION = 1
# Uncompressed bytes per chunk: 25 frames of one person (461 bytes each), so a writer killed loses about
# 1 s of input at most (less with more people, or with forecasts recorded too).
CHUNK_BYTES = 12 * 1024
# No workspace is a kilometre across, while a flipped exponent bit in a float32 coordinate gives 1e38 m.
MAX_COORDINATE_M = 1000.0

log = logging.getLogger(__name__)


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
    reach = np.abs(positions[~np.isnan(positions)]).max(initial=0.0)  # NaN = missing; inf is not
    if reach > MAX_COORDINATE_M:
        raise WireError(f"joint coordinates {reach:.3g} m, beyond the {MAX_COORDINATE_M:g} m of any workspace")
    if not ((confidence >= 0) & (confidence <= 1)).all():
        worst = confidence[~((confidence >= 0) & (confidence <= 1))][0]
        raise WireError(f"confidence {worst:.3g} outside [0, 1]")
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
    """Writes frames to a new MCAP recording; use as a context manager.

    With `remove_if_empty`, closing a recording that got no message deletes it: a node or a recorder that
    failed before its first frame leaves nothing behind that would block the next start (a recording is
    never overwritten).
    """

    def __init__(self, path, metadata=None, remove_if_empty=False):
        self.path = Path(path)
        self.remove_if_empty = remove_if_empty
        self._stream = open(self.path, "wb")  # noqa: SIM115 (the writer holds it open until close())
        self._writer = Writer(self._stream, chunk_size=CHUNK_BYTES, enable_crcs=True, enable_data_crcs=True)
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
        self._stream.flush()

    def _add(self, channel, log_time, data, publish_time):
        self._writer.add_message(channel, log_time=log_time, data=data, publish_time=publish_time,
                                 sequence=self._sequence)
        self._sequence += 1
        # A chunk the writer just closed goes to the OS now, not when Python's buffer fills: it must survive
        # a SIGKILL. (Nothing is buffered between chunks, so this is cheap.)
        self._stream.flush()

    def write(self, frame, publish_time_ns=None):
        """Log `frame` at its capture time; publish_time_ns is when it was recorded (default: same)."""
        stamp = int(frame.capture_time_ns)
        recorded = stamp if publish_time_ns is None else int(publish_time_ns)
        self._add(self._channel, stamp, encode_frame(frame), recorded)

    def write_forecast(self, payload, publish_time_ns):
        """Log one published forecast message (its msgpack payload, docs/protocol.md) at its publish time."""
        if self._forecast_channel is None:
            self._forecast_channel = self._writer.register_channel(
                topic=FORECAST_TOPIC, message_encoding="msgpack", schema_id=0,
                metadata={"skelcast.schema": "skelcast/forecast_stream", "skelcast.version": "1"})
        self._add(self._forecast_channel, int(publish_time_ns), payload, int(publish_time_ns))

    def close(self):
        """Finish the file (or delete it: `remove_if_empty` and no message); closing again does nothing (the node
        closes its recorder when it stops)."""
        if self._stream.closed:
            return
        self._writer.finish()
        self._stream.close()
        if self.remove_if_empty and self._sequence == 0:
            self.path.unlink()
            log.info("%s removed: nothing was recorded", self.path)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def write_recording(path, frames, metadata=None):
    with RecordingWriter(path, metadata) as writer:
        for frame in frames:
            writer.write(frame)


MAGIC = b"\x89MCAP0\r\n"
_READ_ERRORS = (McapError, EOFError, OSError, ValueError, KeyError, struct.error, zstandard.ZstdError)


def _unreadable(path, exc):
    return RecordingError(f"{path}: not a readable MCAP recording ({type(exc).__name__}: {exc})")


def _open(path):
    try:
        return open(path, "rb")
    except FileNotFoundError:
        raise RecordingError(f"recording not found: {path}") from None
    except OSError as exc:
        raise _unreadable(path, exc) from None


@dataclass
class Recording:
    """What a recording file holds, read front to back (`load_recording`)."""

    path: Path
    frames: list  # SkeletonFrames, in capture-time order
    forecasts: list  # (publish_time_ns, msgpack payload bytes) of the forecasts a node recorded, in time order
    metadata: dict  # the `skelcast.recording` metadata map ({} if none)
    truncated: bool  # cut short (its writer was killed): what is here is every complete chunk, the rest is lost
    unverified: dict  # what was used with no CRC to check it: {"metadata" / "channels" / "messages": count}

    def truncation_note(self):
        return f"{len(self.frames) + len(self.forecasts)} messages read, the rest lost"

    def unverified_note(self):
        what = ", ".join("the metadata" if kind == "metadata" else f"{count} {kind if count > 1 else kind[:-1]}"
                         for kind, count in self.unverified.items())
        why = "the file was cut short before its data-section CRC" if self.truncated else "the file has no data-section CRC"
        return f"no CRC checked {what} ({why}): it may be corrupt"


def load_recording(path):
    """A Recording of the file at `path`; RecordingError names the file and what is wrong. A file cut short
    gives what its complete chunks hold, with a warning; with none, it is an error."""
    path = Path(path)
    channels, frames, forecasts, metadata, truncated = {}, [], [], {}, False
    unverified = {}  # what was used with no CRC over it yet: kind -> count

    def use(record, checked):
        nonlocal metadata
        if isinstance(record, Channel):
            channels[record.id], kind = record, "channels"
        elif isinstance(record, Metadata) and record.name == "skelcast.recording":
            metadata, kind = dict(record.metadata), "metadata"
        elif isinstance(record, Message):
            channel, kind = channels[record.channel_id], "messages"
            if channel.topic == TOPIC:
                frames.append(_frame(path, channel, record, len(frames)))
            elif channel.topic == FORECAST_TOPIC:
                forecasts.append((record.log_time, record.data))
            else:
                return
        else:
            return
        if not checked:
            unverified[kind] = unverified.get(kind, 0) + 1

    with _open(path) as stream:
        if stream.read(len(MAGIC)) != MAGIC:
            raise RecordingError(f"{path}: not a readable MCAP recording (it does not start with the MCAP magic)")
        stream.seek(0)
        try:
            # Chunks broken up here, not by the reader, to know which carry a CRC (breakup_chunk checks it).
            in_summary = False  # after DataEnd: what the data section had, again; read on only to find the end
            for record in StreamReader(stream, validate_crcs=True, emit_chunks=True).records:
                if in_summary:
                    continue
                if isinstance(record, Chunk):
                    for inner in breakup_chunk(record, validate_crc=True):
                        use(inner, checked=record.uncompressed_crc != 0)
                elif isinstance(record, DataEnd):
                    in_summary = True
                    if record.data_section_crc != 0:
                        unverified.clear()  # the reader checked the CRC of everything before it
                else:
                    use(record, checked=False)
        except RecordingError:
            raise
        except (EndOfFile, struct.error) as exc:  # a read ran short: the file's end, or a corrupt length
            if stream.tell() < os.fstat(stream.fileno()).st_size:
                raise _unreadable(path, exc) from None
            truncated = True  # its writer stopped (killed) inside a chunk, or before the footer
        except _READ_ERRORS as exc:
            raise _unreadable(path, exc) from None
    topics = [c.topic for c in channels.values()]
    if channels and TOPIC not in topics:
        raise RecordingError(f"{path}: no {TOPIC} channel (found {topics})")
    recording = Recording(path, sorted(frames, key=lambda f: f.capture_time_ns),
                          sorted(forecasts, key=lambda f: f[0]), metadata, truncated, unverified)
    if truncated and not frames and not forecasts:
        raise RecordingError(f"{path}: not a readable MCAP recording (truncated before its first complete "
                             "chunk: nothing to recover)")
    notes = []
    if truncated:
        notes.append(f"truncated: {recording.truncation_note()} (its writer stopped without finishing the file)")
    if unverified:
        notes.append(recording.unverified_note())
    if notes:
        log.warning("%s: %s", path, "; ".join(notes))
    return recording


def _frame(path, channel, message, index):
    """The SkeletonFrame of the `index`th message on the frames channel; RecordingError says what is wrong."""
    if channel.message_encoding != "msgpack":
        raise RecordingError(f"{path}: channel {TOPIC} is {channel.message_encoding!r}, not msgpack")
    try:
        frame = decode_frame(message.data)
        if frame.capture_time_ns != message.log_time:
            raise WireError(f"capture time {frame.capture_time_ns} differs from the log time")
    except WireError as exc:
        raise RecordingError(f"{path}: message {index} (log time {message.log_time}): {exc}") from None
    return frame


def read_recording(path):
    """Yield the SkeletonFrames of a recording in capture-time order; RecordingError on a bad file."""
    yield from load_recording(path).frames


def read_forecasts(path):
    """Yield (publish_time_ns, msgpack payload bytes) of the forecasts a node recorded, in time order."""
    yield from load_recording(path).forecasts


def read_metadata(path):
    """The `skelcast.recording` metadata map of a recording ({} if it has none)."""
    return load_recording(path).metadata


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
    """All frames of a replayable file (a recording, a real depth-camera recording of a format model/data/real.py
    reads, or a Human3.6M / CMU exp-map text file), sorted by capture time."""
    path = Path(path)
    if path.suffix == ".mcap":
        frames = list(read_recording(path))
    elif real_source(path):
        frames = real_frames(read_real(path))
    else:
        frames = _text_frames(path)
    return sorted(frames, key=lambda f: f.capture_time_ns)


def describe_recording(path):
    """A few lines summing up a replayable file (a recording, or a Human3.6M / CMU text file, as load_frames
    reads it): metadata, frames, tracks, duration and rate, extent, body size, whether it was cut short, and what
    of it no CRC checked."""
    path = Path(path)
    if path.suffix == ".mcap":
        recording = load_recording(path)
        frames, metadata = recording.frames, recording.metadata
        notes = [f"truncated  yes: {recording.truncation_note()}"] if recording.truncated else []
        notes += [f"unverified {recording.unverified_note()}"] if recording.unverified else []
    elif real_source(path):
        frames, notes = load_frames(path), []
        metadata = {f"track {k} ({t.source} {t.name}, subject {t.subject})":
                    f"camera levelled by pitch {t.level_deg[0]:.1f} and roll {t.level_deg[1]:.1f} deg; "
                    + "; ".join(t.notes) for k, t in enumerate(read_real(path))}
    else:
        frames, metadata, notes = load_frames(path), {}, []
    if not frames:
        return "\n".join([f"{path}: no frames", *notes])
    stamps = np.array([f.capture_time_ns for f in frames], dtype=np.int64)
    positions = np.stack([f.positions for f in frames])
    duration = (stamps[-1] - stamps[0]) / 1e9
    heights = np.nanmax(positions[..., 2], axis=1) - np.nanmin(positions[..., 2], axis=1)
    lo, hi = np.nanmin(positions, axis=(0, 1)), np.nanmax(positions, axis=(0, 1))
    return "\n".join([
        f"recording  {path}",
        *(f"  {key}: {value}" for key, value in metadata.items()),
        (f"frames     {len(frames)} from {len({f.source for f in frames})} source(s), "
        f"tracks {sorted({f.track_id for f in frames})}"),
        f"duration   {duration:.2f} s, mean rate {(len(frames) / len({f.track_id for f in frames}) - 1) / duration:.2f} Hz per track" if duration > 0
        else "duration   0 s",
        (f"extent     x {lo[0]:.2f}..{hi[0]:.2f} m, y {lo[1]:.2f}..{hi[1]:.2f} m, z {lo[2]:.2f}..{hi[2]:.2f} m"
        f" (frame {frames[0].frame_id})"),
        (f"body       lowest-to-highest joint {np.nanmin(heights):.2f}..{np.nanmax(heights):.2f} m, "
        f"missing joints {int(np.isnan(positions).any(axis=2).sum())}"),
        *notes,
    ])
