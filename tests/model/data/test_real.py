"""Real depth-camera recordings (model/data/real.py): each format read from small files the tests write, bad files
refused by name, the world frame, the 25 Hz grid, and the checks on ../shared/data/real that docs/data.md states."""

import itertools
import json

import numpy as np
import pytest

from skelcast.model.data.mocap import DataFormatError
from skelcast.model.data.real import grid_segments, load_real, read_real, real_frames, real_source
from skelcast.model.data.real_track import (
    KINECT_V1,
    KINECT_V2,
    MSR_ACTION3D,
    OPENNI_15,
    RealTrack,
    camera_to_world,
    level_rotation,
    to_canonical_real,
)
from skelcast.model.data.recording import describe_recording, load_frames
from skelcast.model.runtime.skeleton import CANONICAL_JOINTS

J = {name: i for i, name in enumerate(CANONICAL_JOINTS)}

# A person standing 2.5 m in front of a Kinect, facing it, in camera space (x to the sensor's left, y up, z
# along the view): the person's left side is at -x.
_STANDING = {
    "HipCenter": (0.0, 0.0, 2.5), "Spine": (0.0, 0.07, 2.5), "ShoulderCenter": (0.0, 0.45, 2.5),
    "Head": (0.0, 0.62, 2.5), "Neck": (0.0, 0.5, 2.5), "SpineShoulder": (0.0, 0.42, 2.5), "SpineBase": (0.0, 0.0, 2.5),
    "SpineMid": (0.0, 0.2, 2.5), "Torso": (0.0, 0.2, 2.5),
}
for side, sign in (("Left", -1.0), ("Right", 1.0)):
    _STANDING.update({
        f"Shoulder{side}": (sign * 0.18, 0.38, 2.5), f"Elbow{side}": (sign * 0.22, 0.12, 2.5),
        f"Wrist{side}": (sign * 0.24, -0.12, 2.5), f"Hand{side}": (sign * 0.25, -0.2, 2.5),
        f"Hip{side}": (sign * 0.08, -0.05, 2.5), f"Knee{side}": (sign * 0.09, -0.5, 2.5),
        f"Ankle{side}": (sign * 0.09, -0.9, 2.5), f"Foot{side}": (sign * 0.09, -0.95, 2.42),
        f"HandTip{side}": (sign * 0.25, -0.25, 2.5), f"Thumb{side}": (sign * 0.23, -0.2, 2.48),
    })


def pose(names, shift=0.0):
    """(J, 3) camera-space points of the standing person in a family's joint order, moved `shift` m along x."""
    return np.array([_STANDING[n] for n in names]) + np.array([shift, 0.0, 0.0])


def frames_of(names, count=10, step=0.01):
    return [pose(names, k * step) for k in range(count)]


def write_precog(path, frames, header=True):
    lines = ["; ".join(KINECT_V1)] if header else []
    lines += [";".join(" ".join(f"{v:.6f}" for v in joint) for joint in f) + ";3" for f in frames]
    path.write_text("\n".join(lines) + "\n")


def write_msr(path, frames):
    path.write_text("".join(f"{x:.6f} {y:.6f} {z:.6f} 1.000000\n" for f in frames for x, y, z in f))


def write_utkinect(path, numbers, frames):
    path.write_text("".join(f"{n}  " + "  ".join(f"{v:.6f}" for v in f.ravel()) + "\n" for n, f in zip(numbers, frames)))


def to_sbu_normalised(points):
    """Camera metres -> SBU's normalised numbers (the inverse of its documented conversion)."""
    mm = points * 1000.0
    return np.stack([(1280.0 - mm[..., 0]) / 2560.0, (960.0 - mm[..., 1]) / 1920.0, mm[..., 2] * 7.8125 / 10000.0], -1)


def write_sbu(path, people_frames):
    rows = []
    for k, (a, b) in enumerate(zip(*people_frames)):
        rows.append(",".join([str(k + 1)] + [f"{v:.6f}" for v in np.concatenate([to_sbu_normalised(a).ravel(),
                                                                                  to_sbu_normalised(b).ravel()])]))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(rows) + "\n")


def write_kinectc3d(path, frames):
    spaced = {"HipCenter": "Hip Center", "ShoulderCenter": "Shoulder Center"}
    names = []
    for n in KINECT_V1:
        side = next((s for s in ("Left", "Right") if n.endswith(s)), None)
        names.append(f"{side} {n[:-len(side)]}" if side else spaced.get(n, n))
    header = "Time\t" + "".join(f"{n}\t\t\t" for n in names) + "Left Knee Angle"
    lines = [f"Frame number\t{len(frames)}", "First frame\t1", "Point frequency\t50", "Analog frequency\t50", "",
             header, "s\t" + "m\t" * 60, "\t" + "X\tY\tZ\t" * 20]
    lines += [f"{0.02 * k:g}\t" + "\t".join(f"{v:.6f}" for v in f.ravel()) + "\t170.0" for k, f in enumerate(frames)]
    path.write_text("\n".join(lines) + "\n")


def write_kinectron(path, frames, stamps_ms, tracked=None):
    tracked = tracked or [True] * len(frames)
    body = [{"bodyIndex": 0, "tracked": t, "trackingId": "7", "record_timestamp": s, "record_startime": 0,
             "joints": [{"cameraX": x, "cameraY": y, "cameraZ": z, "depthX": 0.5} for x, y, z in f]}
            for f, s, t in zip(frames, stamps_ms, tracked)]
    path.write_text(json.dumps(body))


def assert_standing_in_world(track):
    """The canonical joints of the standing person, levelled: head above pelvis above ankles, the person
    facing the camera (-x), their left at -y, feet on the floor."""
    p = track.positions[0]
    assert p[J["head"], 2] > p[J["thorax"], 2] > p[J["pelvis"], 2] > p[J["left_knee"], 2] > p[J["left_ankle"], 2]
    assert p[J["left_hip"], 1] < p[J["right_hip"], 1] and p[J["left_wrist"], 1] < p[J["right_wrist"], 1]
    forward = np.cross(p[J["left_hip"]] - p[J["right_hip"]], [0.0, 0.0, 1.0])
    assert forward[0] < 0  # toward the sensor at the origin
    assert np.nanmin(p[[J["left_ankle"], J["right_ankle"]], 2]) == pytest.approx(0.08, abs=1e-4)
    np.testing.assert_allclose(p[J["pelvis"], 0], 2.5, atol=0.05)  # 2.5 m along the view


def test_camera_space_to_the_world_is_a_rotation():
    rotation = camera_to_world(np.eye(3)).T  # columns: where the camera axes go
    assert np.linalg.det(rotation) == pytest.approx(1.0)
    np.testing.assert_array_equal(camera_to_world(np.array([0.1, 0.2, 3.0])), [3.0, 0.1, 0.2])


@pytest.mark.parametrize("source,name,write,names", [
    ("precog", "Seq1_3.csv", lambda p, f: write_precog(p, f), KINECT_V1),
    ("msr_action3d", "a02_s03_e01_skeleton3D.txt", write_msr, MSR_ACTION3D),
    ("kinectc3d", "skeleton_3d_10h00m00.txt", write_kinectc3d, KINECT_V1),
])
def test_each_single_person_format_reads_to_canonical_world_frames(tmp_path, source, name, write, names):
    path = tmp_path / name
    write(path, frames_of(names))
    assert real_source(path) == source
    (track,) = read_real(path)
    assert track.source == source and track.positions.shape == (10, 17, 3) and track.positions.dtype == np.float32
    assert_standing_in_world(track)
    np.testing.assert_allclose(np.diff(track.positions[:, J["pelvis"], 1]), 0.01, atol=1e-5)  # camera x -> world y
    assert np.all(np.diff(track.times_s) > 0)


def test_precog_subject_and_stated_rate(tmp_path):
    write_precog(tmp_path / "Seq4_7.csv", frames_of(KINECT_V1, 31))
    (track,) = read_real(tmp_path / "Seq4_7.csv")
    assert track.subject == "precog-7" and track.duration_s == pytest.approx(1.0)  # 30 Hz


def test_kinect_zeros_are_untracked_joints_and_an_all_zero_file_has_no_track(tmp_path):
    frames = frames_of(MSR_ACTION3D)
    frames[3][MSR_ACTION3D.index("WristLeft")] = 0.0
    write_msr(tmp_path / "a01_s01_e01_skeleton3D.txt", frames)
    (track,) = read_real(tmp_path / "a01_s01_e01_skeleton3D.txt")
    assert np.isnan(track.positions[3, J["left_wrist"]]).all() and np.isfinite(track.positions[2]).all()
    write_msr(tmp_path / "a01_s02_e01_skeleton3D.txt", [np.zeros((20, 3))] * 4)
    assert read_real(tmp_path / "a01_s02_e01_skeleton3D.txt") == []


def test_utkinect_keeps_gaps_and_drops_repeated_frame_numbers(tmp_path):
    numbers = [100, 104, 104, 106, 200]
    write_utkinect(tmp_path / "joints_s03_e02.txt", numbers, [pose(KINECT_V1).ravel()] * 5)
    (track,) = read_real(tmp_path / "joints_s03_e02.txt")
    np.testing.assert_allclose(track.times_s, np.array([0, 4, 6, 100]) / 30.0)
    assert track.subject == "utkinect-3" and "1 repeated frame numbers dropped" in track.notes


def test_sbu_two_people_are_two_tracks_in_metres(tmp_path):
    path = tmp_path / "s02s05" / "04" / "001" / "skeleton_pos.txt"
    write_sbu(path, (frames_of(OPENNI_15, 6), frames_of(OPENNI_15, 6, step=-0.01)))
    a, b = read_real(path)
    assert (a.subject, b.subject) == ("sbu-2", "sbu-5") and a.name == "s02s05/04/001#0"
    assert_standing_in_world(a)
    np.testing.assert_allclose(np.diff(a.times_s), 1 / 15)
    np.testing.assert_allclose(np.diff(b.positions[:, J["pelvis"], 1]), -0.01, atol=1e-4)


def test_kinectron_uses_its_timestamps_and_leaves_untracked_frames_out(tmp_path):
    path = tmp_path / "recorded_skeleton.json"
    write_kinectron(path, frames_of(KINECT_V2, 4), [0, 33, 66, 100], tracked=[True, False, True, True])
    (track,) = read_real(path)
    np.testing.assert_allclose(track.times_s, [0.0, 0.066, 0.1])
    assert_standing_in_world(track)


def test_a_pitched_camera_is_levelled():
    tilt = np.radians(10.0)  # the camera looking down: the body leans away from it
    rotation = np.array([[np.cos(tilt), 0, np.sin(tilt)], [0, 1, 0], [-np.sin(tilt), 0, np.cos(tilt)]])
    world = camera_to_world(to_canonical_real(pose(KINECT_V1), "kinect_v1"))[None] @ rotation.T
    level, (pitch, roll) = level_rotation(np.repeat(world, 5, axis=0))
    assert pitch == pytest.approx(10.0, abs=0.5) and roll == pytest.approx(0.0, abs=0.5)
    shoulders, ankles = ([J[f"left_{n}"], J[f"right_{n}"]] for n in ("shoulder", "ankle"))
    axis = level @ (world[0, shoulders].mean(axis=0) - world[0, ankles].mean(axis=0))
    np.testing.assert_allclose(axis[:2], 0.0, atol=1e-9)
    assert level_rotation(np.repeat(world @ rotation.T @ rotation.T, 5, axis=0))[1] == (0.0, 0.0)  # 30 deg: a posture


@pytest.mark.parametrize("name,text,where", [
    ("Seq1_1.csv", "HipCenter; Spine\n", "Seq1_1.csv:1"),
    ("Seq1_1.csv", "; ".join(KINECT_V1) + "\n1 2 3;4 5\n", "Seq1_1.csv:2"),
    ("Seq1_1.csv", "; ".join(KINECT_V1) + "\n" + ";".join(["1 2 x"] * 20) + ";1\n", "Seq1_1.csv:2"),
    ("a01_s01_e01_skeleton3D.txt", "1 2 3 1\n" * 19, "a01_s01_e01_skeleton3D.txt: 19 rows"),
    ("a01_s01_e01_skeleton3D.txt", "1 2 nan 1\n" * 20, "a01_s01_e01_skeleton3D.txt:1"),
    ("joints_s01_e01.txt", "5 1 2 3\n", "joints_s01_e01.txt:1"),
    ("joints_s01_e01.txt", "5" + " 0.5" * 60 + "\n3" + " 0.5" * 60 + "\n", "frame numbers go back"),
    ("skeleton_3d_1.txt", "Frame number\t3\n", "no 'Time' header"),
    ("recorded_skeleton.json", '[{"joints": [', "recorded_skeleton.json:1"),
    ("recorded_skeleton.json", '[{"tracked": true, "joints": []}]', "frame 0 has 0 joints"),
    ("recorded_skeleton.json", '[{"tracked": true}]', "frame 0 lacks"),
    ("Seq1_1.csv", b"\xff\xfe", "not a text file"),
])
def test_malformed_and_truncated_files_are_refused_naming_file_and_place(tmp_path, name, text, where):
    path = tmp_path / name
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    with pytest.raises(DataFormatError, match=where.replace(".", r"\.").replace("(", r"\(")):
        read_real(path)


def test_a_file_of_no_known_format_is_refused(tmp_path):
    with pytest.raises(DataFormatError, match="not named as a real-recording format"):
        read_real(tmp_path / "walk.txt")


def _track(times, values):
    positions = np.repeat(np.asarray(values, np.float32)[:, None, None], 17, axis=1).repeat(3, axis=2)
    return RealTrack("t", "t", "t", np.asarray(times, float), positions)


def test_grid_segments_interpolate_bridge_and_break_as_the_node_does():
    # 30 Hz for 0.2 s, a 0.3 s hole (bridged: unseen ticks), 30 Hz again, a 0.6 s hole (a new run).
    times = list(np.arange(7) / 30) + list(0.5 + np.arange(7) / 30) + [1.8, 1.84, 1.88]
    values = [t * 10 for t in times]
    first, second = grid_segments(_track(times, values))
    ticks = np.arange(len(first)) * 0.04
    seen = np.isfinite(first[:, 0, 0])
    np.testing.assert_allclose(first[seen, 0, 0], ticks[seen] * 10, atol=1e-5)  # linear in time
    assert not seen[(ticks > 0.2 + 1e-9) & (ticks < 0.5 - 1e-9)].any() and seen[ticks <= 0.2].all()
    np.testing.assert_allclose(second[:, 0, 0], [18.0, 18.4, 18.8], atol=1e-5)


def test_real_frames_are_what_the_replay_driver_plays(tmp_path):
    path = tmp_path / "s01s02" / "01" / "001" / "skeleton_pos.txt"
    write_sbu(path, (frames_of(OPENNI_15, 5), frames_of(OPENNI_15, 5, step=-0.01)))
    frames = load_frames(path)
    assert len(frames) == 10 and {f.track_id for f in frames} == {0, 1}
    assert all(a.capture_time_ns <= b.capture_time_ns for a, b in itertools.pairwise(frames))
    assert frames[-1].capture_time_ns == round(4 / 15 * 1e9)
    again = real_frames(read_real(path))
    assert [(f.track_id, f.capture_time_ns) for f in frames] == [(f.track_id, f.capture_time_ns) for f in again]
    text = describe_recording(path)
    assert "tracks [0, 1]" in text and "15 Hz stated" in text and "levelled by pitch" in text


# --- the shared recordings: what docs/data.md says was checked -------------------------------------------

@pytest.fixture(scope="module")
def real_tracks(real_root):
    return load_real(real_root)


@pytest.mark.slow
def test_every_folder_reads_with_its_people_and_duration(real_tracks):
    counts = {source: len(tracks) for source, tracks in real_tracks.items()}
    assert counts == {"precog": 48, "msr_action3d": 566, "utkinect": 20, "sbu": 564, "kinectc3d": 4, "kinectron": 1}
    for tracks in real_tracks.values():
        for t in tracks:
            assert np.all(np.diff(t.times_s) > 0) and t.positions.shape == (len(t.times_s), 17, 3)


def test_people_face_the_sensor_except_sbus_who_face_each_other(real_tracks):
    """The joint sides of every family (MSR Action3D's order included) are the person's own: facing the
    camera, their left is at -y; SBU's two people, filmed from the side, face each other."""
    for source, tracks in real_tracks.items():
        if source == "sbu":
            continue
        facing = [np.nanmedian(np.cross(t.positions[:, J["left_hip"]] - t.positions[:, J["right_hip"]],
                                        [0.0, 0.0, 1.0])[:, 0]) for t in tracks]
        assert np.mean(np.array(facing) < 0) > 0.99, source
    toward = []
    tracks = real_tracks["sbu"]
    for a, b in zip(tracks[::2], tracks[1::2]):
        for me, other in ((a, b), (b, a)):
            forward = np.cross(me.positions[:, J["left_hip"]] - me.positions[:, J["right_hip"]], [0.0, 0.0, 1.0])
            to_other = other.positions[:, J["pelvis"]] - me.positions[:, J["pelvis"]]
            toward.append(np.nanmedian(np.sum(forward[:, :2] * to_other[:, :2], axis=1)))
    assert np.mean(np.array(toward) > 0) > 0.85


def test_the_bodies_stand_on_the_floor_at_human_heights(real_tracks):
    for source, tracks in real_tracks.items():
        head = np.nanmedian(np.concatenate([t.positions[:, J["head"], 2] for t in tracks]))
        assert 1.3 < head < 1.8, (source, head)
        pitch = np.array([t.level_deg[0] for t in tracks])
        assert np.abs(pitch).max() <= 20.0


def test_a_missing_or_empty_real_root_is_named_not_read_as_no_windows(tmp_path):
    from skelcast.model.data.real import real_files

    with pytest.raises(FileNotFoundError, match=f"real recordings root not found: {tmp_path / 'absent'}"):
        real_files(tmp_path / "absent")
    (tmp_path / "precog").mkdir()
    with pytest.raises(FileNotFoundError, match=f"no real recordings under {tmp_path}"):
        load_real(tmp_path)
