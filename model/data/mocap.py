"""Mocap loaders (numpy only): Human3.6M and CMU exp-map text files, 25 Hz rows and canonical positions.

Human3.6M: `<root>/S<n>/<action>_<sub>.txt[.gz]`, 99 columns at 50 Hz; the root channels (0:6) are
per-frame deltas in the root's local frame (see docs/data.md). CMU (Li et al. 2018 conversion):
`<root>/<action>/<action>_<n>.txt[.gz]`, 117 columns at 120 Hz, absolute root translation and rotation.

Parsed files are cached as .npy under the user cache directory, keyed by a hash of the file's bytes,
so an edited file is parsed again and a renamed one is not.
"""

import gzip
import hashlib
import io
import logging
import os
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from skelcast.model.runtime.rate import FPS
from skelcast.model.runtime.rotations import twist_angle
from skelcast.model.runtime.skeleton import CMU, H36M, forward_kinematics, native_to_world, to_canonical

log = logging.getLogger(__name__)

H36M_FPS = 50
CMU_FPS = 120  # not in the files: derived from walking speed and stride, see docs/data.md

H36M_ACTIONS = (
    "walking", "eating", "smoking", "discussion", "directions", "greeting", "phoning", "posing",
    "purchases", "sitting", "sittingdown", "takingphoto", "waiting", "walkingdog", "walkingtogether",
)
H36M_TRAIN_SUBJECTS = (1, 6, 7, 8, 9)
H36M_VALIDATION_SUBJECT = 11

_CACHE_FORMAT = 1  # bump when the parsed array's meaning changes


class DataFormatError(ValueError):
    """A mocap file that cannot be read as the expected format; the message names file and line."""


def cache_dir():
    """$SKELCAST_CACHE_DIR, else $XDG_CACHE_HOME/skelcast, else ~/.cache/skelcast."""
    explicit = os.environ.get("SKELCAST_CACHE_DIR")
    if explicit:
        return Path(explicit)
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "skelcast"


def _read_bytes(path):
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise FileNotFoundError(f"mocap file not found: {path}") from None
    if path.suffix == ".gz":
        try:
            return raw, gzip.decompress(raw)
        except (OSError, EOFError) as exc:
            raise DataFormatError(f"{path}: not a readable gzip file ({exc})") from None
    return raw, raw


def _locate_bad_line(path, text, num_columns):
    """Find the first line that is not `num_columns` finite comma-separated numbers."""
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        fields = line.split(",")
        if len(fields) != num_columns:
            return DataFormatError(f"{path}:{lineno}: expected {num_columns} values, found {len(fields)}")
        for col, field in enumerate(fields):
            try:
                value = float(field)
            except ValueError:
                return DataFormatError(f"{path}:{lineno}: column {col + 1} is not a number: {field.strip()!r}")
            if not np.isfinite(value):
                return DataFormatError(f"{path}:{lineno}: column {col + 1} is not finite: {field.strip()!r}")
    return DataFormatError(f"{path}: cannot be parsed as rows of {num_columns} comma-separated numbers")


def read_rows(path, num_columns):
    """All rows of a comma-separated mocap file as float64 (N, num_columns), through the cache."""
    raw, data = _read_bytes(path)
    digest = hashlib.sha256(raw).hexdigest()[:32]
    cached = cache_dir() / f"{digest}-{num_columns}-v{_CACHE_FORMAT}.npy"
    try:
        rows = np.load(cached)
        if rows.ndim == 2 and rows.shape[1] == num_columns:
            return rows
    except (OSError, ValueError):
        pass  # absent or unreadable cache entry: parse the file
    try:
        text = data.decode("ascii")
    except UnicodeDecodeError as exc:
        raise DataFormatError(f"{path}: not a text file ({exc})") from None
    if not text.strip():
        raise DataFormatError(f"{path}: no frames")
    try:
        rows = np.loadtxt(io.StringIO(text), delimiter=",", dtype=np.float64, ndmin=2)
        ok = rows.shape[1] == num_columns and np.isfinite(rows).all()
    except ValueError:
        ok = False
    if not ok:
        raise _locate_bad_line(path, text, num_columns)
    try:
        cached.parent.mkdir(parents=True, exist_ok=True)
        tmp = cached.with_suffix(f".{os.getpid()}.tmp.npy")
        np.save(tmp, rows)
        os.replace(tmp, cached)
    except OSError as exc:
        log.warning("cannot write the parse cache %s: %s", cached, exc)
    return rows


# --- Human3.6M --------------------------------------------------------------------------------------

def read_h36m_rows(path):
    """Raw Human3.6M rows (N, 99) float64 at 50 Hz, root channels as per-frame deltas."""
    return read_rows(path, H36M.num_columns)


def load_h36m(path):
    """(N, 99) float32 exp-map rows at 25 Hz: rows 0, 2, 4, ... of the file, as the protocol does.

    The root delta channels (0:6) of the kept rows still describe one 50 Hz step each; use
    `h36m_positions` for the body moving in the world.
    """
    return read_h36m_rows(path)[:: H36M_FPS // FPS].astype(np.float32)


def _rot_about_y(angle):
    return Rotation.from_rotvec(np.outer(angle, (0.0, 1.0, 0.0))).as_matrix()


def integrate_root(rows, heading_only=True):
    """Replace the H3.6M root deltas (columns 0:6, native frame) by absolute translation and rotation.

    heading_only=False integrates exactly as the protocol note states, R_t = Rot(d_t) R_{t-1},
    T_t = T_{t-1} + R_{t-1}^T u_t from I, 0; over a long file that tilts the body by tens of degrees.
    heading_only=True (the default) keeps only the turn about the up axis (y) and the horizontal part
    of each step, so the body stays upright; the root height (T_y) is left at 0. Integrate 50 Hz rows:
    down-sampling a delta channel first throws half the motion away.
    """
    rows = np.array(rows, dtype=np.float64)
    steps, turns = rows[:, 0:3], rows[:, 3:6]
    if heading_only:
        heading = np.cumsum(twist_angle(turns, (0.0, 1.0, 0.0)))
        previous = _rot_about_y(np.concatenate([[0.0], heading[:-1]]))
        horizontal = steps * (1.0, 0.0, 1.0)
        rows[:, 0:3] = np.cumsum(np.einsum("ni,nij->nj", horizontal, previous), axis=0)
        rows[:, 3:6] = np.outer(heading, (0.0, 1.0, 0.0))
        return rows
    turn_matrices = Rotation.from_rotvec(turns).as_matrix()
    rot, trans = np.eye(3), np.zeros(3)
    absolute = np.empty((len(rows), 3, 3))
    for t in range(len(rows)):
        trans = trans + steps[t] @ rot  # row-vector form of R_{t-1}^T u_t
        rot = turn_matrices[t] @ rot
        rows[t, 0:3] = trans
        absolute[t] = rot
    rows[:, 3:6] = Rotation.from_matrix(absolute).as_rotvec()
    return rows


def h36m_positions(path):
    """(N, 17, 3) float32 canonical positions at 25 Hz, metres, world frame (x forward, y left, z up).

    The root is integrated heading-only at 50 Hz (see `integrate_root`); x is the subject's heading
    in the first frame, the origin the first frame's pelvis on the floor. The files carry no usable root
    height, so each frame is lowered or raised until its lowest joint (of all 32) touches z = 0: sitting
    then lowers the pelvis instead of lifting the feet.
    """
    rows = integrate_root(read_h36m_rows(path), heading_only=True)[:: H36M_FPS // FPS]
    joints = native_to_world(forward_kinematics(rows, H36M, world=True))
    joints[..., 2] -= joints[..., 2].min(axis=1, keepdims=True)
    return to_canonical(joints, "h36m").astype(np.float32)


def h36m_path(root, subject, action, subaction):
    """The file of one subaction, `.txt` preferred over `.txt.gz`; None if neither exists."""
    stem = Path(root) / f"S{subject}" / f"{action}_{subaction}"
    for candidate in (stem.with_suffix(".txt"), Path(f"{stem}.txt.gz")):
        if candidate.is_file():
            return candidate
    return None


def load_h36m_subjects(root, subjects, actions=H36M_ACTIONS, loader=load_h36m):
    """{(subject, action, subaction): loader(file)} for every file present; missing ones are logged."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"Human3.6M root not found: {root}")
    sequences = {}
    for subject in subjects:
        for action in actions:
            for subaction in (1, 2):
                path = h36m_path(root, subject, action, subaction)
                if path is None:
                    log.warning("skipping missing Human3.6M file S%s/%s_%s", subject, action, subaction)
                    continue
                sequences[(subject, action, subaction)] = loader(path)
    return sequences


# --- CMU ----------------------------------------------------------------------------------------------

def read_cmu_rows(path):
    """CMU rows (N, 117) float64 at 120 Hz: absolute root translation (offset units) and rotations.

    Row 0 of every file is the same rest pose (with row 1's translation), not motion; it is dropped.
    """
    return read_rows(path, CMU.num_columns)[1:]


def resample_expmap(rows, src_fps, dst_fps):
    """Resample absolute exp-map rows (translation + per-joint rotations) from src_fps to dst_fps.

    Translation is interpolated linearly, each joint's rotation by slerp; output frame k is at k/dst_fps.
    """
    rows = np.asarray(rows, dtype=np.float64)
    src_t = np.arange(len(rows)) / src_fps
    dst_t = np.arange(int(np.floor(src_t[-1] * dst_fps + 1e-9)) + 1) / dst_fps
    out = np.empty((len(dst_t), rows.shape[1]))
    for c in range(3):
        out[:, c] = np.interp(dst_t, src_t, rows[:, c])
    for col in range(3, rows.shape[1], 3):
        out[:, col:col + 3] = Slerp(src_t, Rotation.from_rotvec(rows[:, col:col + 3]))(dst_t).as_rotvec()
    return out


def load_cmu(path):
    """(N, 117) float32 exp-map rows at 25 Hz (slerp-resampled from the files' 120 Hz)."""
    return resample_expmap(read_cmu_rows(path), CMU_FPS, FPS).astype(np.float32)


def cmu_positions(path):
    """(N, 17, 3) float32 canonical positions at 25 Hz, metres, world frame (x forward, y left, z up).

    The CMU root is absolute, so this is the capture's own heading and path, axes renamed to REP-103.
    Its height zero is not the floor (one skeleton serves subjects of all sizes), so the clip is shifted
    by one constant: the median over frames of the lowest joint (of all 38) goes to z = 0.
    """
    rows = resample_expmap(read_cmu_rows(path), CMU_FPS, FPS)
    joints = native_to_world(forward_kinematics(rows, CMU, world=True))
    joints[..., 2] -= np.median(joints[..., 2].min(axis=1))
    return to_canonical(joints, "cmu").astype(np.float32)


def walking_gait(path, fps=CMU_FPS):
    """(speed m/s, stride s) of a CMU walking file read at `fps`: how CMU_FPS was checked.

    Speed is the root's horizontal travel over the clip's duration; the stride is the first peak (after
    1/3 s) of the autocorrelation of the left-minus-right ankle height, one full gait cycle.
    """
    rows = read_cmu_rows(path)
    travel = np.linalg.norm(rows[-1, [0, 2]] - rows[0, [0, 2]]) * CMU.translation_to_m
    joints = forward_kinematics(rows, CMU, world=True)
    feet = joints[:, 4, 1] - joints[:, 10, 1]
    feet = feet - feet.mean()
    correlation = np.correlate(feet, feet, "full")[len(feet) - 1:]
    skip = fps // 3
    return travel / ((len(rows) - 1) / fps), (np.argmax(correlation[skip:]) + skip) / fps


def cmu_files(root, actions=None):
    """Sorted CMU files under `root` (`<root>/<action>/<action>_<n>.txt[.gz]`), optionally some actions."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"CMU root not found: {root}")
    files = sorted(p for p in root.glob("*/*.txt*") if p.name.endswith((".txt", ".txt.gz")))
    return [p for p in files if actions is None or p.parent.name in actions]


# --- training windows ---------------------------------------------------------------------------------

def sliding_windows(sequence, length, stride=1):
    """All windows of `length` frames of a (T, ...) sequence, every `stride` frames: (n, length, ...)."""
    sequence = np.asarray(sequence)
    if len(sequence) < length:
        return np.empty((0, length) + sequence.shape[1:], dtype=sequence.dtype)
    view = np.lib.stride_tricks.sliding_window_view(sequence, length, axis=0)[::stride]
    return np.moveaxis(view, -1, 1)


def sample_windows(sequences, length, batch, rng):
    """`batch` windows of `length` frames, each from a sequence drawn uniformly, at a uniform start.

    Sequences shorter than `length` are never drawn. Returns (batch, length, ...) and the
    (sequence index, start) of each window.
    """
    usable = [i for i, s in enumerate(sequences) if len(s) >= length]
    if not usable:
        raise ValueError(f"no sequence has {length} frames")
    picks = rng.choice(usable, size=batch)
    starts = np.array([rng.integers(0, len(sequences[i]) - length + 1) for i in picks])
    windows = np.stack([sequences[i][s:s + length] for i, s in zip(picks, starts)])
    return windows, np.stack([picks, starts], axis=1)


def describe_datasets(h36m_root, cmu_root, subjects):
    """Every Human3.6M subject and CMU file loaded through the loaders: sizes, load times, the CMU gait check."""
    lines, start = [], time.perf_counter()
    rows = load_h36m_subjects(h36m_root, subjects)
    positions = load_h36m_subjects(h36m_root, subjects, loader=h36m_positions)
    h36m_time = time.perf_counter() - start
    for subject in subjects:
        frames = sum(len(v) for (s, _, _), v in rows.items() if s == subject)
        files = sum(1 for s, _, _ in rows if s == subject)
        lines.append(f"H3.6M S{subject:<3} {files:3d} files, {frames:7d} frames at {FPS} Hz "
                     f"({frames / FPS / 60:.1f} min)")
    start = time.perf_counter()
    lines.append(f"H3.6M      canonical positions: {sum(len(p) for p in positions.values())} frames")
    cmu = {p: (load_cmu(p), cmu_positions(p)) for p in cmu_files(cmu_root)}
    cmu_time = time.perf_counter() - start
    cmu_frames = sum(len(r) for r, _ in cmu.values())
    lines.append(f"CMU        {len(cmu):3d} files, {cmu_frames:7d} frames at {FPS} Hz "
                 f"({cmu_frames / FPS / 60:.1f} min)")
    for path in cmu_files(cmu_root, actions=("walking",)):
        speed, stride = walking_gait(path)
        lines.append(f"  {path.name}: at {CMU_FPS} Hz walks {speed:.2f} m/s with a {stride:.2f} s stride")
    lines.append(f"loaded in {h36m_time:.2f} s (H3.6M rows and positions) + {cmu_time:.2f} s "
                 "(CMU rows and positions)")
    return "\n".join(lines)
