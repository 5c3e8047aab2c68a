"""The file formats of the real depth-camera recordings (../shared/data/real), one reader per format (numpy only).

Each reader turns one file into `RealTrack`s (model/data/real_track.py), not yet levelled: canonical 17-joint
positions (NaN where the sensor did not track a joint) with the capture times the file gives or states. A file
that is not what its format says raises DataFormatError naming the file and line. `READERS` maps each source
folder to the file names it holds and its reader.
"""

import json
import re
from pathlib import Path

import numpy as np

from skelcast.model.data.mocap import DataFormatError
from skelcast.model.data.real_track import KINECT_V1, camera_track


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
    return [camera_track("precog", path.name, subject, times, points, "kinect_v1",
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
    return [camera_track("msr_action3d", path.name, subject, times, points, "msr_action3d", [f"{MSR_FPS:g} Hz stated"])]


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
    return [camera_track("utkinect", path.name, subject, times, points, "kinect_v1",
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
        tracks.append(camera_track("sbu", f"{take}#{person}", f"sbu-{int(people[person]) if match else people[person]}",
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
    return [camera_track("kinectc3d", path.name, f"kinectc3d-{path.stem}", times, points, "kinect_v1",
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
        tracks.append(camera_track("kinectron", f"{path.name}#{track_id}", f"kinectron-{track_id}",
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
