"""model/data/recording.py (frames as msgpack, recordings as MCAP) and the shipped demo clip."""

import logging
import re
from pathlib import Path

import msgpack
import numpy as np
import pytest
from mcap.records import Chunk, DataEnd
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from skelcast.model.data.demo_clip import DEMO_CLIP, build_demo_clip
from skelcast.model.data.recording import (
    CHUNK_BYTES,
    TOPIC,
    RecordingError,
    RecordingWriter,
    decode_frame,
    describe_recording,
    encode_frame,
    load_recording,
    read_forecasts,
    read_metadata,
    read_recording,
    write_recording,
)
from skelcast.model.runtime.contract import SkeletonFrame
from skelcast.model.runtime.skeleton import CANONICAL_JOINTS
from skelcast.model.runtime.wire import WireError, encode_array

REPO = Path(__file__).resolve().parents[3]
STAMP = 1_767_225_600_123_456_789  # epoch ns: needs all 64 bits, a float would lose the last digits
FRAME_KEYS = ["capture_time_ns", "confidence", "frame_id", "positions", "schema", "source", "track_id",
              "version"]


def make_frame(capture_time_ns=STAMP, track_id=0, seed=0):
    rng = np.random.default_rng(seed)
    positions = rng.normal(size=(17, 3)).astype(np.float32)
    positions[5] = np.nan  # a missing joint
    return SkeletonFrame(capture_time_ns, positions, rng.uniform(size=17).astype(np.float32),
                         track_id=track_id, source="oak-d", frame_id="camera")


def assert_same_frame(actual, expected):
    assert actual.capture_time_ns == expected.capture_time_ns
    assert actual.positions.dtype == np.float32 and actual.positions.shape == (17, 3)
    assert actual.positions.tobytes() == np.asarray(expected.positions, dtype=np.float32).tobytes()
    assert actual.confidence.tobytes() == np.asarray(expected.confidence, dtype=np.float32).tobytes()
    assert (actual.track_id, actual.source, actual.frame_id) == (expected.track_id, expected.source,
                                                                 expected.frame_id)


def frame_map(**changes):
    """The msgpack map of a valid frame, with some fields replaced."""
    return {**msgpack.unpackb(encode_frame(make_frame()), raw=False), **changes}


# --- frames ---------------------------------------------------------------------------------------------

def test_frame_round_trip_keeps_nan_and_every_field():
    frame = make_frame()
    decoded = decode_frame(encode_frame(frame))
    assert_same_frame(decoded, frame)
    assert np.isnan(decoded.positions[5]).all()
    assert not np.isnan(np.delete(decoded.positions, 5, axis=0)).any()
    assert decoded.extra == {}


def test_frame_positions_in_float64_are_stored_as_float32():
    frame = make_frame()
    wide = SkeletonFrame(frame.capture_time_ns, frame.positions.astype(np.float64), frame.confidence)
    assert decode_frame(encode_frame(wide)).positions.tobytes() == frame.positions.tobytes()


def test_frame_keeps_fields_a_newer_writer_added():
    decoded = decode_frame(msgpack.packb(frame_map(velocity_hint=1.5)))
    assert decoded.extra == {"velocity_hint": 1.5}


@pytest.mark.parametrize("data, fragment", [
    (b"\xc1", "not msgpack"),
    (b"\x85\xa6schema", "not msgpack"),  # truncated map
    (msgpack.packb([1, 2, 3]), "must be a msgpack map"),
    (msgpack.packb("frame"), "must be a msgpack map"),
    *[(msgpack.packb({k: v for k, v in frame_map().items() if k != key}), f"frame lacks ['{key}']")
      for key in FRAME_KEYS],
    (msgpack.packb(frame_map(schema="other/frame")), "this reader knows 'skelcast/skeleton_frame' version 1"),
    (msgpack.packb(frame_map(version=2)), "version 2; this reader knows 'skelcast/skeleton_frame' version 1"),
    (msgpack.packb(frame_map(positions=encode_array(np.zeros((16, 3), np.float32)))), "got (16, 3)"),
    (msgpack.packb(frame_map(positions=encode_array(np.zeros((17, 2), np.float32)))), "got (17, 2)"),
    (msgpack.packb(frame_map(positions=encode_array(np.zeros(51, np.float32)))), "got (51,)"),
    (msgpack.packb(frame_map(confidence=encode_array(np.zeros(16, np.float32)))), "and (16,)"),
    (msgpack.packb(frame_map(positions=[0.0] * 51)), "positions: expected a map"),
    (msgpack.packb(frame_map(confidence={"dtype": "<f4"})), "confidence: expected a map"),
    (msgpack.packb(frame_map(capture_time_ns=float(STAMP))), "capture_time_ns must be int, got float"),
    (msgpack.packb(frame_map(capture_time_ns=str(STAMP))), "capture_time_ns must be int, got str"),
    (msgpack.packb(frame_map(track_id="3")), "track_id must be int, got str"),
    (msgpack.packb(frame_map(track_id=None)), "track_id must be int, got NoneType"),
    (msgpack.packb(frame_map(source=7)), "source must be str, got int"),
    (msgpack.packb(frame_map(source=b"oak-d")), "source must be str, got bytes"),
    (msgpack.packb(frame_map(frame_id=["world"])), "frame_id must be str, got list"),
])
def test_decode_rejects_malformed_frames(data, fragment):
    with pytest.raises(WireError) as caught:
        decode_frame(data)
    assert fragment in str(caught.value)


@pytest.mark.parametrize("positions, confidence, fragment", [
    ((4, 0, -1.1e38), None, "joint coordinates 1.1e+38 m, beyond the 1000 m of any workspace"),
    ((0, 2, np.inf), None, "joint coordinates inf m"),
    ((16, 1, 1000.5), None, "joint coordinates 1e+03 m"),
    (None, (3, 1.5), "confidence 1.5 outside [0, 1]"),
    (None, (3, -0.25), "confidence -0.25 outside [0, 1]"),
    (None, (3, np.nan), "confidence nan outside [0, 1]"),
])
def test_decode_refuses_implausible_frames(positions, confidence, fragment):
    """What a corrupt file decodes to (a flipped exponent bit makes a coordinate 1e38 m) is refused by name."""
    frame = make_frame()
    if positions:
        frame.positions[positions[:2]] = positions[2]
    if confidence:
        frame.confidence[confidence[0]] = confidence[1]
    with pytest.raises(WireError, match=re.escape(fragment)):
        decode_frame(encode_frame(frame))


def test_decode_takes_missing_joints_and_far_but_possible_coordinates():
    frame = make_frame()
    frame.positions[:] = np.nan
    frame.positions[0] = (999.0, -999.0, 0.0)
    frame.confidence[:] = (0.0, 1.0) * 8 + (0.5,)
    assert_same_frame(decode_frame(encode_frame(frame)), frame)


@pytest.mark.parametrize("changes", [{"capture_time_ns": True}, {"track_id": False}, {"version": True}],
                         ids=["capture_time_ns", "track_id", "version"])
def test_decode_rejects_booleans_for_int_fields(changes):
    with pytest.raises(WireError):
        decode_frame(msgpack.packb(frame_map(**changes)))


# --- recordings -----------------------------------------------------------------------------------------

@pytest.fixture
def frames():
    """Two people seen alternately, 40 ms apart."""
    return [make_frame(STAMP + k * 40_000_000, track_id=k % 2 + 1, seed=k) for k in range(6)]


def test_recording_round_trip_keeps_frames_in_order_and_metadata(tmp_path, frames):
    path = tmp_path / "two_people.mcap"
    write_recording(path, frames, metadata={"site": "lab", "fps": 25})
    read = list(read_recording(path))
    assert len(read) == len(frames)
    for actual, expected in zip(read, frames):
        assert_same_frame(actual, expected)
    assert [f.track_id for f in read] == [1, 2, 1, 2, 1, 2]
    assert read_metadata(path) == {"site": "lab", "fps": "25"}


def test_recording_is_read_in_capture_time_order(tmp_path, frames):
    path = tmp_path / "shuffled.mcap"
    with RecordingWriter(path) as writer:
        for frame in reversed(frames):
            writer.write(frame, publish_time_ns=STAMP + 10**9)
    assert [f.capture_time_ns for f in read_recording(path)] == [f.capture_time_ns for f in frames]


def test_recording_without_frames_or_metadata(tmp_path):
    path = tmp_path / "empty.mcap"
    write_recording(path, [])
    assert list(read_recording(path)) == []
    assert read_metadata(path) == {}


def write_other_topic(path):
    with open(path, "wb") as stream:
        writer = Writer(stream)
        writer.start()
        channel = writer.register_channel(topic="/camera/image", message_encoding="json", schema_id=0)
        writer.add_message(channel, log_time=1, publish_time=1, data=b"{}")
        writer.finish()


def write_bad_message(path):
    with open(path, "wb") as stream:
        writer = Writer(stream)
        writer.start()
        channel = writer.register_channel(topic=TOPIC, message_encoding="msgpack", schema_id=0)
        writer.add_message(channel, log_time=77, publish_time=77, data=msgpack.packb({"schema": "x"}))
        writer.finish()


def write_truncated(path):
    """A recording cut short inside its first chunk: nothing to recover."""
    write_recording(path, [make_frame(STAMP + k, seed=k) for k in range(50)])
    data = path.read_bytes()
    path.write_bytes(data[:300 + CHUNK_BYTES // 2])


def write_without_crcs(path, frames):
    """A recording as another tool might write it: one uncompressed chunk, no CRCs."""
    with open(path, "wb") as stream:
        writer = Writer(stream, compression=CompressionType.NONE, enable_crcs=False)
        writer.start()
        channel = writer.register_channel(topic=TOPIC, message_encoding="msgpack", schema_id=0)
        for frame in frames:
            writer.add_message(channel, log_time=frame.capture_time_ns, publish_time=frame.capture_time_ns,
                               data=encode_frame(frame))
        writer.finish()


def write_implausible(path):
    frames = [make_frame(STAMP + k * 40_000_000, seed=k) for k in range(130)]
    frames[123].positions[4, 0] = -1.1e38
    write_without_crcs(path, frames)


BAD_FILES = {
    "missing": (lambda path: None, "recording not found"),
    "truncated": (write_truncated, "truncated before its first complete chunk: nothing to recover"),
    "garbage": (lambda path: path.write_bytes(np.random.default_rng(0).bytes(4096)),
                "not a readable MCAP recording"),
    "empty-file": (lambda path: path.write_bytes(b""), "not a readable MCAP recording"),
    "tiny-garbage": (lambda path: path.write_bytes(b"abc"), "does not start with the MCAP magic"),
    "magic-only": (lambda path: path.write_bytes(b"\x89MCAP0\r\n"), "not a readable MCAP recording"),
    "other-topic": (write_other_topic, "no /skelcast/skeleton channel (found ['/camera/image'])"),
    "bad-message": (write_bad_message, "message 0 (log time 77): frame lacks"),
    "implausible": (write_implausible, "message 123 (log time 1767225605043456789): joint coordinates 1.1e+38 m"),
}
@pytest.mark.parametrize("kind", list(BAD_FILES))
def test_unreadable_recording_names_the_file(tmp_path, kind):
    write, fragment = BAD_FILES[kind]
    path = tmp_path / f"{kind}.mcap"
    write(path)
    with pytest.raises(RecordingError) as caught:
        list(read_recording(path))
    assert str(path) in str(caught.value)
    assert fragment in str(caught.value)


def test_a_recording_cut_short_gives_every_complete_chunk_and_warns(tmp_path, frames_per_second, caplog):
    written = [make_frame(STAMP + k * 40_000_000, seed=k) for k in range(500)]
    whole = tmp_path / "whole.mcap"
    write_recording(whole, written)
    data = whole.read_bytes()
    for cut in (len(data) // 3, len(data) // 2, len(data) - 1000, len(data) - 1):
        path = tmp_path / f"cut-{cut}.mcap"
        path.write_bytes(data[:cut])
        caplog.clear()
        read = list(read_recording(path))
        expected = round(500 * cut / len(data))  # the frames before the cut, about
        assert expected - 2 * frames_per_second <= len(read) <= 500, (cut, len(read))
        for actual, original in zip(read, written):
            assert_same_frame(actual, original)
        [warning] = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
        assert warning.startswith(f"{path}: truncated: {len(read)} messages read, the rest lost")


@pytest.fixture
def frames_per_second():
    """Frames of one person in a chunk: about a second at 25 Hz, the most a killed writer loses."""
    frames = CHUNK_BYTES // len(encode_frame(make_frame())) + 1
    assert 20 <= frames <= 30
    return frames


def test_a_killed_writer_loses_only_its_open_chunk(tmp_path, frames_per_second, caplog):
    path = tmp_path / "killed.mcap"
    writer = RecordingWriter(path, {"origin": "test"})
    written = [make_frame(STAMP + k * 40_000_000, seed=k) for k in range(300)]
    for frame in written:
        writer.write(frame)
    writer.write_forecast(b"\x80", STAMP)
    left = tmp_path / "left.mcap"
    left.write_bytes(path.read_bytes())  # what a SIGKILL leaves: the file as it is now, never finished
    recording = load_recording(left)
    assert recording.truncated and recording.metadata == {"origin": "test"}
    assert 300 - frames_per_second <= len(recording.frames) < 300
    assert "truncated: " in caplog.text and str(left) in caplog.text
    writer.close()
    assert not load_recording(path).truncated


def flipped(data, text):
    """`data` with one bit of the first byte of `text` flipped: a change no length field notices."""
    at = data.index(text)
    return data[:at] + bytes([data[at] ^ 0x01]) + data[at + 1:]


def test_metadata_no_crc_checked_is_reported_as_unverified_never_silently_trusted(tmp_path, caplog):
    """MCAP keeps metadata outside chunks, under the data-section CRC alone: a file cut short has none."""
    path = tmp_path / "killed.mcap"
    writer = RecordingWriter(path, {"origin": "skelcast run, driver serial"})
    for k in range(100):
        writer.write(make_frame(STAMP + k * 40_000_000, seed=k))
    left = tmp_path / "left.mcap"
    left.write_bytes(flipped(path.read_bytes(), b"serial"))  # what a SIGKILL leaves, one bit flipped
    recording = load_recording(left)
    assert recording.truncated and recording.metadata == {"origin": "skelcast run, driver rerial"}
    assert recording.unverified == {"metadata": 1}  # its frames are in chunks with CRCs
    note = ("no CRC checked the metadata (the file was cut short before its data-section CRC): it may be corrupt")
    assert recording.unverified_note() == note
    [warning] = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert warning.startswith(f"{left}: truncated: ") and warning.endswith(f"; {note}")
    assert f"\nunverified {note}" in describe_recording(left)
    writer.close()
    assert load_recording(path).unverified == {}  # finished: the data-section CRC checks it
    path.write_bytes(flipped(path.read_bytes(), b"serial"))
    with pytest.raises(RecordingError, match="crc validation failed in DataEnd"):
        load_recording(path)


def test_what_a_writer_without_crcs_wrote_is_reported_as_unverified(tmp_path, caplog):
    path = tmp_path / "no-crc.mcap"
    write_without_crcs(path, [make_frame(STAMP + k * 40_000_000, seed=k) for k in range(30)])
    recording = load_recording(path)
    assert not recording.truncated and len(recording.frames) == 30
    assert recording.unverified == {"channels": 1, "messages": 30}
    assert recording.unverified_note() == ("no CRC checked 1 channel, 30 messages (the file has no data-section "
                                           "CRC): it may be corrupt")
    assert caplog.messages == [f"{path}: {recording.unverified_note()}"]


def test_only_an_empty_recording_is_removed_when_asked(tmp_path):
    empty, kept, default = tmp_path / "empty.mcap", tmp_path / "kept.mcap", tmp_path / "default.mcap"
    RecordingWriter(empty, {"origin": "test"}, remove_if_empty=True).close()
    with RecordingWriter(kept, remove_if_empty=True) as writer:
        writer.write(make_frame())
    RecordingWriter(default).close()
    assert not empty.exists() and len(list(read_recording(kept))) == 1 and list(read_recording(default)) == []


def inverted(data, start, count=200):
    out = bytearray(data)
    out[start:start + count] = bytes(b ^ 0xFF for b in out[start:start + count])
    return bytes(out)


@pytest.mark.parametrize("where", [0.1, 0.5, 0.8])
def test_a_corrupt_demo_clip_is_refused_naming_the_file(tmp_path, where):
    path = tmp_path / "corrupt.mcap"
    data = DEMO_CLIP.read_bytes()
    path.write_bytes(inverted(data, int(len(data) * where)))
    with pytest.raises(RecordingError, match=f"^{re.escape(str(path))}: not a readable MCAP recording"):
        list(read_recording(path))


def test_a_corrupt_recording_without_crcs_is_refused_by_its_frames(tmp_path):
    path = tmp_path / "no-crc.mcap"
    write_without_crcs(path, [make_frame(STAMP + k * 40_000_000, seed=k) for k in range(130)])
    data = path.read_bytes()
    path.write_bytes(inverted(data, len(data) // 2))
    with pytest.raises(RecordingError, match=f"^{re.escape(str(path))}: "):
        list(read_recording(path))


def test_a_frame_whose_capture_time_is_not_its_log_time_is_refused(tmp_path):
    path = tmp_path / "stamps.mcap"
    with open(path, "wb") as stream:
        writer = Writer(stream)
        writer.start()
        channel = writer.register_channel(topic=TOPIC, message_encoding="msgpack", schema_id=0)
        writer.add_message(channel, log_time=STAMP + 1, publish_time=STAMP, data=encode_frame(make_frame()))
        writer.finish()
    with pytest.raises(RecordingError, match=f"message 0 .*: capture time {STAMP} differs from the log time"):
        list(read_recording(path))


def test_recordings_carry_chunk_and_data_crcs_and_so_does_the_demo_clip(tmp_path):
    path = tmp_path / "new.mcap"
    write_recording(path, [make_frame(STAMP + k * 40_000_000, seed=k) for k in range(100)])
    for recording in (path, DEMO_CLIP):
        with open(recording, "rb") as stream:
            records = list(StreamReader(stream, emit_chunks=True).records)
        chunks = [r for r in records if isinstance(r, Chunk)]
        assert len(chunks) >= 3 and all(c.uncompressed_crc and c.uncompressed_size <= CHUNK_BYTES * 1.1
                                        for c in chunks)
        assert [r.data_section_crc != 0 for r in records if isinstance(r, DataEnd)] == [True]


@pytest.mark.parametrize("kind", [
    "truncated", "garbage", "empty-file", "tiny-garbage", "missing", "magic-only",
])
def test_unreadable_metadata_names_the_file(tmp_path, kind):
    path = tmp_path / f"{kind}.mcap"
    BAD_FILES[kind][0](path)
    with pytest.raises(RecordingError) as caught:
        read_metadata(path)
    assert str(path) in str(caught.value)


# --- the shipped demo clip ------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def demo_positions(demo_frames):
    return np.stack([f.positions for f in demo_frames]).astype(np.float64)


def test_demo_clip_is_a_recording_of_canonical_frames(demo_frames, demo_positions):
    # the packaged clip (installed, or this checkout in an editable install) is the repository's
    assert DEMO_CLIP.parts[-4:] == ("model", "data", "clips", "cmu_walking.mcap")
    assert DEMO_CLIP.read_bytes() == (REPO / "model" / "data" / "clips" / "cmu_walking.mcap").read_bytes()
    assert len(demo_frames) > 0
    assert demo_positions.shape == (len(demo_frames), len(CANONICAL_JOINTS), 3)
    assert np.isfinite(demo_positions).all()
    assert {f.frame_id for f in demo_frames} == {"world"}


def test_demo_clip_is_25_hz_and_30_to_45_s_long(demo_frames):
    stamps = np.array([f.capture_time_ns for f in demo_frames], dtype=np.int64)
    assert set(np.diff(stamps).tolist()) == {40_000_000}
    assert 30.0 <= (stamps[-1] - stamps[0]) / 1e9 <= 45.0


def test_demo_clip_is_one_fully_confident_person(demo_frames):
    assert {f.track_id for f in demo_frames} == {0}
    assert len({f.source for f in demo_frames}) == 1
    assert all((f.confidence == 1.0).all() for f in demo_frames)


def test_demo_clip_stands_upright_on_the_floor(demo_positions):
    z = demo_positions[..., 2]
    height = z.max(axis=1) - z.min(axis=1)
    assert height.min() >= 1.4 and height.max() <= 1.9, (height.min(), height.max())
    assert (CANONICAL_JOINTS[3], CANONICAL_JOINTS[6]) == ("right_ankle", "left_ankle")
    assert z[:, [3, 6]].min() >= -0.05


def test_demo_clip_has_no_jumps(demo_positions):
    step = np.linalg.norm(np.diff(demo_positions, axis=0), axis=2)
    frame, joint = np.unravel_index(step.argmax(), step.shape)
    assert step.max() <= 0.30, f"joint {CANONICAL_JOINTS[joint]} moves {step.max():.3f} m after frame {frame}"


def test_demo_clip_metadata_names_cmu_and_the_licence():
    metadata = read_metadata(DEMO_CLIP)
    assert "CMU" in metadata["origin"]
    assert "CMU" in metadata["licence"] and "resell" in metadata["licence"]
    assert metadata["fps"] == "25"


def test_demo_clip_regenerates_bit_for_bit(cmu_root, tmp_path, demo_frames):
    out, count = build_demo_clip(cmu_root, out=tmp_path / "x.mcap")
    rebuilt = list(read_recording(out))
    assert count == len(rebuilt) == len(demo_frames)
    for actual, expected in zip(rebuilt, demo_frames):
        assert_same_frame(actual, expected)
    assert read_metadata(out) == read_metadata(DEMO_CLIP)


def test_forecasts_of_a_corrupt_recording_are_a_clear_error(tmp_path):
    path = tmp_path / "bad.mcap"
    path.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 64)
    with pytest.raises(RecordingError, match="not a readable MCAP recording"):
        list(read_forecasts(path))
