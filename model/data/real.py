"""Real depth-camera body tracking (numpy only): the formats of ../shared/data/real to canonical world frames.

Each reader turns one file into `RealTrack`s: canonical 17-joint positions (float32 metres, NaN where
the sensor did not track a joint) in the world frame, with the capture times the file gives or states.
Gaps stay gaps: nothing is interpolated here; `grid_segments` puts a track on the node's 25 Hz grid
only across holes short enough to bridge. Two people in one file are two tracks.

The world frame of a recording (REP-103: x forward, y left, z up) is the camera's own, levelled: the
camera pitch and roll that a recording does not state are estimated from the body (`level_rotation`:
the median direction from the mid ankles to the mid shoulders is taken as up), x points along the
camera's view, the origin is on the floor under the sensor (the floor put `ANKLE_HEIGHT_M` under the
median of each frame's lowest ankle). The joint mapping per sensor family, the frame rates and what
was checked on the data are in docs/data.md.
"""

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from skelcast.model.data.mocap import DataFormatError
from skelcast.model.runtime.contract import SkeletonFrame
from skelcast.model.runtime.rate import FPS
from skelcast.model.runtime.skeleton import CANONICAL_JOINTS

ANKLE_HEIGHT_M = 0.08  # the ankle joint above the floor (Human3.6M's median, standing)
MAX_LEVEL_DEG = 20.0  # a larger estimated tilt is taken as a posture, not a camera: no correction

# Source joint names per skeleton family, in file order.
KINECT_V1 = ("HipCenter", "Spine", "ShoulderCenter", "Head", "ShoulderLeft", "ElbowLeft", "WristLeft", "HandLeft",
             "ShoulderRight", "ElbowRight", "WristRight", "HandRight", "HipLeft", "KneeLeft", "AnkleLeft", "FootLeft",
             "HipRight", "KneeRight", "AnkleRight", "FootRight")
KINECT_V2 = ("SpineBase", "SpineMid", "Neck", "Head", "ShoulderLeft", "ElbowLeft", "WristLeft", "HandLeft",
             "ShoulderRight", "ElbowRight", "WristRight", "HandRight", "HipLeft", "KneeLeft", "AnkleLeft", "FootLeft",
             "HipRight", "KneeRight", "AnkleRight", "FootRight", "SpineShoulder", "HandTipLeft", "ThumbLeft",
             "HandTipRight", "ThumbRight")
MSR_ACTION3D = ("ShoulderLeft", "ShoulderRight", "ShoulderCenter", "Spine", "HipLeft", "HipRight", "HipCenter",
                "ElbowLeft", "ElbowRight", "WristLeft", "WristRight", "HandLeft", "HandRight", "KneeLeft", "KneeRight",
                "AnkleLeft", "AnkleRight", "FootLeft", "FootRight", "Head")
OPENNI_15 = ("Head", "Neck", "Torso", "ShoulderLeft", "ElbowLeft", "HandLeft", "ShoulderRight", "ElbowRight",
             "HandRight", "HipLeft", "KneeLeft", "FootLeft", "HipRight", "KneeRight", "FootRight")

# Canonical joint -> the source joints it is the mean of. Shared by every family: pelvis is the mid hips
# (Human3.6M's pelvis is exactly that; Kinect's HipCenter sits above it), thorax the mid shoulders, spine
# midway between them, neck the joint at the base of the head, head the head joint. OpenNI has no wrist,
# ankle or neck-above-shoulders joint: its hand, foot and "Neck" (the mid shoulders) stand in.
_PELVIS, _THORAX = ("HipLeft", "HipRight"), ("ShoulderLeft", "ShoulderRight")
_COMMON = {
    "pelvis": _PELVIS, "right_hip": ("HipRight",), "right_knee": ("KneeRight",), "left_hip": ("HipLeft",),
    "left_knee": ("KneeLeft",), "spine": _PELVIS + _THORAX, "thorax": _THORAX, "head": ("Head",),
    "left_shoulder": ("ShoulderLeft",), "left_elbow": ("ElbowLeft",), "right_shoulder": ("ShoulderRight",),
    "right_elbow": ("ElbowRight",),
}
_KINECT = {**_COMMON, "right_ankle": ("AnkleRight",), "left_ankle": ("AnkleLeft",), "left_wrist": ("WristLeft",),
           "right_wrist": ("WristRight",)}
CANONICAL_FROM = {
    "kinect_v1": (KINECT_V1, {**_KINECT, "neck": ("ShoulderCenter",)}),
    "kinect_v2": (KINECT_V2, {**_KINECT, "neck": ("Neck",)}),
    "msr_action3d": (MSR_ACTION3D, {**_KINECT, "neck": ("ShoulderCenter",)}),
    "openni_15": (OPENNI_15, {**_COMMON, "right_ankle": ("FootRight",), "left_ankle": ("FootLeft",),
                              "left_wrist": ("HandLeft",), "right_wrist": ("HandRight",),
                              "neck": ("Neck", "Head")}),
}


@dataclass
class RealTrack:
    """One person in one recording: canonical world positions and their capture times."""

    source: str  # the folder: precog, msr_action3d, utkinect, sbu, kinectc3d, kinectron
    name: str  # the file (and person) within the folder
    subject: str  # who was recorded, for splits that keep a person out of training
    times_s: np.ndarray  # (T,) float64 seconds, increasing
    positions: np.ndarray  # (T, 17, 3) float32 metres, world frame, NaN = not tracked
    level_deg: tuple = (0.0, 0.0)  # the estimated camera pitch and roll removed (degrees)
    notes: list = field(default_factory=list)  # what the reader decided about this file

    @property
    def duration_s(self):
        return float(self.times_s[-1] - self.times_s[0]) if len(self.times_s) else 0.0


def to_canonical_real(points, family):
    """(..., S, 3) source joints of a family (CANONICAL_FROM) -> (..., 17, 3); a NaN source makes NaN."""
    names, mapping = CANONICAL_FROM[family]
    points = np.asarray(points, dtype=np.float64)
    if points.shape[-2:] != (len(names), 3):
        raise ValueError(f"{family} points must be (..., {len(names)}, 3), got {points.shape}")
    index = {n: i for i, n in enumerate(names)}
    return np.stack([points[..., [index[n] for n in mapping[joint]], :].mean(axis=-2)
                     for joint in CANONICAL_JOINTS], axis=-2)


def camera_to_world(points):
    """Kinect camera space (x to the sensor's left, y up, z along the view) -> REP-103 axes.

    A cyclic permutation, so a rotation: x_world = z, y_world = x, z_world = y.
    """
    return np.asarray(points)[..., [2, 0, 1]]


def level_rotation(world):
    """(3, 3) rotation about the world x and y axes that makes a track's median body axis vertical.

    The body axis of a frame is mid ankles -> mid shoulders, which is vertical on average for a standing
    or walking person and leans for a pitched or rolled camera. A tilt over MAX_LEVEL_DEG (a person mostly
    lying or sitting) is not corrected: identity. Returns (rotation, (pitch_deg, roll_deg)).
    """
    j = {name: i for i, name in enumerate(CANONICAL_JOINTS)}
    axis = (world[:, [j["left_shoulder"], j["right_shoulder"]]].mean(axis=1)
            - world[:, [j["left_ankle"], j["right_ankle"]]].mean(axis=1))
    axis = axis[np.isfinite(axis).all(axis=1)]
    if len(axis) == 0:
        return np.eye(3), (0.0, 0.0)
    up = np.median(axis / np.linalg.norm(axis, axis=1, keepdims=True), axis=0)
    up /= np.linalg.norm(up)
    pitch = float(np.degrees(np.arctan2(up[0], up[2])))  # leaning toward +x (away from the camera)
    roll = float(np.degrees(np.arctan2(up[1], up[2])))
    if max(abs(pitch), abs(roll)) > MAX_LEVEL_DEG:
        return np.eye(3), (0.0, 0.0)
    target = np.array([0.0, 0.0, 1.0])
    v, c = np.cross(up, target), float(up @ target)
    skew = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + skew + skew @ skew / (1.0 + c), (pitch, roll)


def _track(source, name, subject, times_s, camera_points, family, notes=()):
    """A RealTrack from (T, S, 3) camera-space points in metres (NaN = not tracked), not yet levelled."""
    world = camera_to_world(to_canonical_real(camera_points, family))
    return RealTrack(source, name, subject, np.asarray(times_s, dtype=np.float64), world, notes=list(notes))


def level(tracks):
    """The tracks of one recording (one camera) levelled together and put on the floor (module docstring)."""
    if not tracks:
        return tracks
    together = np.concatenate([t.positions for t in tracks])
    rotation, tilt = level_rotation(together)
    j = {n: i for i, n in enumerate(CANONICAL_JOINTS)}
    ankles = (together @ rotation.T)[:, [j["left_ankle"], j["right_ankle"]], 2]
    seen = np.isfinite(ankles).any(axis=1)
    lift = ANKLE_HEIGHT_M - np.median(np.nanmin(ankles[seen], axis=1)) if seen.any() else 0.0
    for t in tracks:
        world = t.positions @ rotation.T
        world[..., 2] += lift
        t.positions, t.level_deg = world.astype(np.float32), tilt
    return tracks


def _untracked_as_nan(points):
    """Joints at exactly (0, 0, 0), a Kinect's "not tracked", become NaN."""
    points = np.array(points, dtype=np.float64)
    points[np.all(points == 0.0, axis=-1)] = np.nan
    return points


def _text(path):
    try:
        return Path(path).read_text(encoding="ascii")
    except UnicodeDecodeError as exc:
        raise DataFormatError(f"{path}: not a text file ({exc})") from None


def _numbers(path, line_no, fields, expected):
    try:
        values = [float(v) for v in fields]
    except ValueError:
        raise DataFormatError(f"{path}:{line_no}: not a number in {' '.join(fields)[:80]!r}") from None
    if len(values) != expected:
        raise DataFormatError(f"{path}:{line_no}: {len(values)} values, expected {expected}")
    if not np.isfinite(values).all():
        raise DataFormatError(f"{path}:{line_no}: a value is not finite")
    return values


def _increasing(path, times_s):
    if len(times_s) < 2:
        raise DataFormatError(f"{path}: fewer than 2 frames")
    return times_s


PRECOG_FPS = 30.0  # not stated: Kinect v1's rate, checked on the data (docs/data.md)


def read_precog(path):
    """precog/SeqK_N.csv: a header of 20 v1 joint names, then rows of 20 `x y z` fields and an action id."""
    path = Path(path)
    lines = _text(path).splitlines()
    if not lines or [n.strip() for n in lines[0].split(";")] != list(KINECT_V1):
        raise DataFormatError(f"{path}:1: the header does not name the 20 Kinect v1 joints in SDK order")
    frames = []
    for k, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        fields = line.split(";")
        if len(fields) != 21:
            raise DataFormatError(f"{path}:{k}: {len(fields)} fields, expected 20 joints and an action id")
        frames.append(_numbers(path, k, " ".join(fields[:20]).split(), 60))
    points = _untracked_as_nan(np.reshape(frames, (-1, 20, 3)))
    match = re.fullmatch(r"Seq(\d+)_(\d+)", path.stem)
    subject = f"precog-{match.group(2)}" if match else f"precog-{path.stem}"
    times = _increasing(path, np.arange(len(points)) / PRECOG_FPS)
    return [_track("precog", path.name, subject, times, points, "kinect_v1",
                   [f"no timestamps: {PRECOG_FPS:g} Hz"])]


MSR_FPS = 15.0


def read_msr_action3d(path):
    """msr_action3d/aAA_sSS_eEE_skeleton3D.txt: 20 rows `x y z confidence` per frame. A file of zeros has no
    track; frames whose joints are all zero are untracked (NaN)."""
    path = Path(path)
    rows = [_numbers(path, k, line.split(), 4) for k, line in enumerate(_text(path).splitlines(), start=1)
            if line.strip()]
    if not rows or len(rows) % 20:
        raise DataFormatError(f"{path}: {len(rows)} rows, not a whole number of 20-joint frames")
    values = np.reshape(rows, (-1, 20, 4))
    points = _untracked_as_nan(values[..., :3])
    if np.isnan(points).all():
        return []
    match = re.match(r"a(\d+)_s(\d+)_e(\d+)", path.name)
    subject = f"msr-{int(match.group(2))}" if match else f"msr-{path.stem}"
    times = _increasing(path, np.arange(len(points)) / MSR_FPS)
    return [_track("msr_action3d", path.name, subject, times, points, "msr_action3d", [f"{MSR_FPS:g} Hz stated"])]


UTKINECT_FPS = 30.0


def read_utkinect(path):
    """utkinect/joints_sNN_eNN.txt: rows of a 30 Hz frame number and 20 v1 joints. A repeated frame number
    keeps its first row (counted in the notes); the gaps between numbers are kept."""
    path = Path(path)
    rows = [_numbers(path, k, line.split(), 61) for k, line in enumerate(_text(path).splitlines(), start=1)
            if line.strip()]
    values = np.asarray(rows)
    if not len(values):
        raise DataFormatError(f"{path}: no frames")
    frame_numbers = values[:, 0]
    if np.any(np.diff(frame_numbers) < 0):
        raise DataFormatError(f"{path}: frame numbers go back")
    keep = np.concatenate([[True], np.diff(frame_numbers) > 0])
    match = re.match(r"joints_s(\d+)_e(\d+)", path.name)
    subject = f"utkinect-{int(match.group(1))}" if match else f"utkinect-{path.stem}"
    points = _untracked_as_nan(values[keep, 1:].reshape(-1, 20, 3))
    times = _increasing(path, (frame_numbers[keep] - frame_numbers[0]) / UTKINECT_FPS)
    return [_track("utkinect", path.name, subject, times, points, "kinect_v1",
                   [f"{int((~keep).sum())} repeated frame numbers dropped", "frame numbers at 30 Hz"])]


SBU_FPS = 15.0


def sbu_to_metres(normalised):
    """SBU's normalised (x, y, z) -> camera space metres (x to the sensor's left, y up, z along the view):
    the dataset's own conversion to millimetres, X = 1280 - 2560 x, Y = 960 - 1920 y, Z = 10000 z / 7.8125."""
    x, y, z = np.moveaxis(np.asarray(normalised, dtype=np.float64), -1, 0)
    return np.stack([1280.0 - 2560.0 * x, 960.0 - 1920.0 * y, z * 10000.0 / 7.8125], axis=-1) / 1000.0


def read_sbu(path):
    """sbu/sXXsYY/CC/NNN/skeleton_pos.txt: rows of a frame index then 2 people x 15 OpenNI joints, normalised.
    The two people are tracks 0 and 1, each recorded subject its own subject id."""
    path = Path(path)
    rows = [_numbers(path, k, line.split(","), 91) for k, line in enumerate(_text(path).splitlines(), start=1)
            if line.strip()]
    values = np.asarray(rows)
    if not len(values):
        raise DataFormatError(f"{path}: no frames")
    index = values[:, 0]
    if np.any(np.diff(index) <= 0):
        raise DataFormatError(f"{path}: frame indices do not increase")
    times = _increasing(path, (index - index[0]) / SBU_FPS)
    pair = path.parts[-4] if len(path.parts) >= 4 else "sbu"
    match = re.fullmatch(r"s(\d+)s(\d+)", pair)
    people = match.groups() if match else ("a", "b")
    take = "/".join(path.parts[-4:-1])
    tracks = []
    for person in range(2):
        normalised = values[:, 1 + 45 * person:1 + 45 * (person + 1)].reshape(-1, 15, 3)
        points = sbu_to_metres(normalised)
        points[np.all(normalised == 0.0, axis=-1)] = np.nan
        tracks.append(_track("sbu", f"{take}#{person}", f"sbu-{int(people[person]) if match else people[person]}",
                             times, points, "openni_15", [f"{SBU_FPS:g} Hz stated"]))
    return tracks


KINECTC3D_FPS = 20.0  # the file's 50 Hz time column is a default; the gait says about 20 Hz (docs/data.md)


def read_kinectc3d(path):
    """kinectc3d/skeleton_3d_*.txt: a header, then tab-separated rows of a time and 20 named v1 joints."""
    path = Path(path)
    lines = _text(path).splitlines()
    header = next((k for k, line in enumerate(lines) if line.startswith("Time\t")), None)
    if header is None:
        raise DataFormatError(f"{path}: no 'Time' header row")
    names = [n.replace(" ", "") for n in lines[header].split("\t")[1::3]][:20]
    expected = [_kinectc3d_name(n) for n in KINECT_V1]
    if names != expected:
        raise DataFormatError(f"{path}:{header + 1}: the first 20 joint columns are not the Kinect v1 joints "
                              f"({', '.join(expected[:3])}, ...): {', '.join(names[:3])}, ...")
    frames = []
    for k, line in enumerate(lines[header + 3:], start=header + 4):
        if not line.strip():
            continue
        fields = line.split("\t")
        frames.append(_numbers(path, k, fields[1:61], 60))
    if not frames:
        raise DataFormatError(f"{path}: no frames")
    points = _untracked_as_nan(np.reshape(frames, (-1, 20, 3)))
    times = _increasing(path, np.arange(len(points)) / KINECTC3D_FPS)
    return [_track("kinectc3d", path.name, f"kinectc3d-{path.stem}", times, points, "kinect_v1",
                   [f"time column ignored: {KINECTC3D_FPS:g} Hz"])]


def _kinectc3d_name(kinect_name):
    """The kinectc3d header's spelling of a Kinect v1 joint name, spaces removed: HipLeft -> LeftHip."""
    for side in ("Left", "Right"):
        if kinect_name.endswith(side):
            return side + kinect_name[: -len(side)]
    return kinect_name


def read_kinectron(path):
    """kinectron/recorded_skeleton.json: frames with 25 Kinect v2 `joints` (cameraX/Y/Z), `tracked`,
    `trackingId` and `record_timestamp` (ms); one track per trackingId, untracked frames left out."""
    path = Path(path)
    try:
        frames = json.loads(_text(path))
    except json.JSONDecodeError as exc:
        raise DataFormatError(f"{path}:{exc.lineno}: not JSON ({exc.msg})") from None
    if not isinstance(frames, list):
        raise DataFormatError(f"{path}: expected a list of frames")
    by_id = {}
    for k, frame in enumerate(frames):
        try:
            if not frame.get("tracked", True):
                continue
            joints = frame["joints"]
            if len(joints) != 25:
                raise DataFormatError(f"{path}: frame {k} has {len(joints)} joints, expected 25")
            point = [[float(j["cameraX"]), float(j["cameraY"]), float(j["cameraZ"])] for j in joints]
            stamp = float(frame["record_timestamp"]) / 1000.0
            by_id.setdefault(str(frame.get("trackingId", "0")), []).append((stamp, point))
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise DataFormatError(f"{path}: frame {k} lacks a field or value ({exc!r})") from None
    tracks = []
    for track_id, entries in by_id.items():
        entries.sort(key=lambda e: e[0])
        times = np.array([e[0] for e in entries])
        keep = np.concatenate([[True], np.diff(times) > 0])
        points = _untracked_as_nan(np.array([e[1] for e in entries])[keep])
        tracks.append(_track("kinectron", f"{path.name}#{track_id}", f"kinectron-{track_id}",
                             _increasing(path, times[keep] - times[0]), points, "kinect_v2",
                             ["record_timestamp (ms)"]))
    return tracks


READERS = {
    "precog": ("Seq*_*.csv", read_precog),
    "msr_action3d": ("a*_s*_e*_skeleton3D.txt", read_msr_action3d),
    "utkinect": ("joints_s*_e*.txt", read_utkinect),
    "sbu": ("s*s*/*/*/skeleton_pos.txt", read_sbu),
    "kinectc3d": ("skeleton_3d_*.txt", read_kinectc3d),
    "kinectron": ("recorded_skeleton.json", read_kinectron),
}


def real_source(path):
    """The format (READERS key) of a real recording, told by its file name as the source names its files,
    or None."""
    name = Path(path).name
    for source, (pattern, _) in READERS.items():
        if Path(name).match(pattern.rsplit("/", 1)[-1]):
            return source
    return None


def read_real(path):
    """The RealTracks of one real recording file, its format told by its folder and name."""
    source = real_source(path)
    if source is None:
        raise DataFormatError(f"{path}: not named as a real-recording format is ({', '.join(READERS)})")
    return level(READERS[source][1](path))


def real_frames(tracks):
    """The tracks of one recording as the frames a replay driver yields, in time order: track ids 0, 1, ...,
    capture times from the recording's own, confidence 1 for a tracked joint and 0 for a lost one (NaN)."""
    frames = []
    for track_id, track in enumerate(tracks):
        seen = np.isfinite(track.positions).all(axis=-1).astype(np.float32)
        frames += [SkeletonFrame(round(t * 1e9), pose, confidence, track_id, f"{track.source}:{track.name}")
                   for t, pose, confidence in zip(track.times_s, track.positions, seen)]
    return sorted(frames, key=lambda f: f.capture_time_ns)


def real_files(root, sources=None):
    """{source: sorted files} under a ../shared/data/real-like root (every folder, or `sources`)."""
    root = Path(root)
    unknown = set(sources or ()) - set(READERS)
    if unknown:
        raise ValueError(f"unknown real sources {sorted(unknown)}; known: {', '.join(READERS)}")
    return {source: sorted((root / source).glob(pattern)) for source, (pattern, _) in READERS.items()
            if sources is None or source in sources}


def load_real(root, sources=None):
    """{source: [RealTrack]} of every file under `root`."""
    return {source: [t for path in paths for t in read_real(path)] for source, paths in
            real_files(root, sources).items()}


def grid_segments(track, interpolate_s=0.1, bridge_s=0.4, fps=FPS):
    """(T, 17, 3) float32 runs of a track on an absolute `fps` grid, as the node's track buffer sees it.

    Between frames at most `interpolate_s` apart the ticks are linear in time; inside a longer hole of at
    most `bridge_s` they are NaN (unseen, as the node bridges a hole); a longer hole ends a run. A joint
    NaN at either end of an interval is NaN on the ticks inside it.
    """
    times, positions = track.times_s, track.positions.astype(np.float64)
    breaks = np.flatnonzero(np.diff(times) > bridge_s + 1e-9) + 1
    runs = []
    for lo, hi in zip(np.concatenate([[0], breaks]), np.concatenate([breaks, [len(times)]])):
        t, p = times[lo:hi], positions[lo:hi]
        ticks = np.arange(np.ceil(t[0] * fps - 1e-9), np.floor(t[-1] * fps + 1e-9) + 1) / fps
        if len(ticks) < 2:
            continue
        right = np.clip(np.searchsorted(t, ticks, side="left"), 1, len(t) - 1)
        left = right - 1
        span = t[right] - t[left]
        w = np.clip((ticks - t[left]) / np.where(span > 0, span, 1.0), 0.0, 1.0)[:, None, None]
        run = (1 - w) * p[left] + w * p[right]
        run[span > interpolate_s + 1e-9] = np.nan
        runs.append(run.astype(np.float32))
    return runs
