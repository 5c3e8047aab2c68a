"""model/recording.py (frames as msgpack, recordings as MCAP) and the shipped demo clip."""

from pathlib import Path

import msgpack
import numpy as np
import pytest
from mcap.writer import Writer

from skelcast.model.contract import SkeletonFrame
from skelcast.model.demo_clip import DEMO_CLIP, build_demo_clip
from skelcast.model.recording import (
    TOPIC,
    RecordingError,
    RecordingWriter,
    decode_frame,
    encode_frame,
    read_forecasts,
    read_metadata,
    read_recording,
    write_recording,
)
from skelcast.model.skeleton import CANONICAL_JOINTS
from skelcast.model.wire import WireError, encode_array

REPO = Path(__file__).resolve().parents[1]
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
    write_recording(path, [make_frame(STAMP + k, seed=k) for k in range(50)])
    data = path.read_bytes()
    path.write_bytes(data[:len(data) // 2])


BAD_FILES = {
    "missing": (lambda path: None, "recording not found"),
    "truncated": (write_truncated, "not a readable MCAP recording"),
    "garbage": (lambda path: path.write_bytes(np.random.default_rng(0).bytes(4096)),
                "not a readable MCAP recording"),
    "empty-file": (lambda path: path.write_bytes(b""), "not a readable MCAP recording"),
    "tiny-garbage": (lambda path: path.write_bytes(b"abc"), "not a readable MCAP recording"),
    "magic-only": (lambda path: path.write_bytes(b"\x89MCAP0\r\n"), "not a readable MCAP recording"),
    "other-topic": (write_other_topic, "no /skelcast/skeleton channel (found ['/camera/image'])"),
    "bad-message": (write_bad_message, "message 0 (log time 77): frame lacks"),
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
    assert DEMO_CLIP.parts[-3:] == ("model", "clips", "cmu_walking.mcap")
    assert DEMO_CLIP.read_bytes() == (REPO / "model" / "clips" / "cmu_walking.mcap").read_bytes()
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
