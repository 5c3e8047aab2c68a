"""Real depth-camera body tracking (numpy only): the recordings of ../shared/data/real as tracks and frames.

`read_real` reads one file in its format (model/data/real_formats.py) and levels its tracks into the world frame
(model/data/real_track.py); `load_real` reads a whole folder. Gaps stay gaps: nothing is interpolated there;
`grid_segments` puts a track on the node's 25 Hz grid only across holes short enough to bridge. Two people in one
file are two tracks.
"""

from pathlib import Path

import numpy as np

from skelcast.model.data.mocap import DataFormatError
from skelcast.model.data.real_formats import READERS
from skelcast.model.data.real_track import level
from skelcast.model.runtime.contract import SkeletonFrame
from skelcast.model.runtime.rate import FPS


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
    """{source: sorted files} under a ../shared/data/real-like root (every folder, or `sources`);
    FileNotFoundError when the root is not a folder or holds no recording of any of them."""
    root = Path(root)
    unknown = set(sources or ()) - set(READERS)
    if unknown:
        raise ValueError(f"unknown real sources {sorted(unknown)}; known: {', '.join(READERS)}")
    if not root.is_dir():
        raise FileNotFoundError(f"real recordings root not found: {root}")
    files = {source: sorted((root / source).glob(pattern)) for source, (pattern, _) in READERS.items()
             if sources is None or source in sources}
    if not any(files.values()):
        raise FileNotFoundError(f"no real recordings under {root} (folders {', '.join(files)}, as in docs/data.md)")
    return files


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
