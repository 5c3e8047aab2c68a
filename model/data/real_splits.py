"""The real recordings cut for training and scoring, numpy only: the split by subject and 40-tick windows.

Each track of `model/data/real.py` is put on the 25 Hz grid as the node sees it (`grid_segments`) and cut into
windows of 30 observed + 10 future ticks whose every tick saw every joint. The split is by subject
(`TEST_SUBJECTS`): the test split is never trained on.
"""

import numpy as np

from skelcast.model.data.real import grid_segments, load_real
from skelcast.model.runtime.contract import HISTORY, POSITIONS_HORIZON

WINDOW_STRIDE = 5  # ticks between scored windows (200 ms): neighbours share most of their frames
SPLITS = ("train", "test", "all")

# Subjects kept out of training, per folder. kinectron (one Kinect v2 clip) is test only: the one
# sensor of its kind here, a check on a camera no model was trained on.
TEST_SUBJECTS = {
    "precog": {"precog-7", "precog-8"},
    "msr_action3d": {"msr-9", "msr-10"},
    "utkinect": {"utkinect-9", "utkinect-10"},
    "sbu": {"sbu-7"},
    "kinectc3d": {"kinectc3d-skeleton_3d_20h18m19"},
    "kinectron": None,  # every subject
}


def in_split(track, split, partners=()):
    """Whether a track belongs to `split`. A track recorded with a test subject (`partners`: the
    subjects of the same file, e.g. SBU's two people) is test data too."""
    if split == "all":
        return True
    test = TEST_SUBJECTS.get(track.source, set())
    is_test = test is None or track.subject in test or any(p in test for p in partners)
    return is_test == (split == "test")


def split_tracks(tracks_by_source, split):
    """{source: [track]} of the given split; SBU's two people of a take go to the same side."""
    out = {}
    for source, tracks in tracks_by_source.items():
        by_file = {}
        for t in tracks:
            by_file.setdefault(t.name.split("#")[0], []).append(t)
        out[source] = [t for group in by_file.values() for t in group
                       if in_split(t, split, [g.subject for g in group])]
    return out


def track_windows(track, stride=WINDOW_STRIDE, length=HISTORY + POSITIONS_HORIZON):
    """(n, 40, 17, 3) float32 windows of one track whose every tick saw every joint."""
    windows = []
    for run in grid_segments(track):
        seen = np.isfinite(run).all(axis=(1, 2))
        for start in range(0, len(run) - length + 1, stride):
            if seen[start:start + length].all():
                windows.append(run[start:start + length])
    return np.stack(windows) if windows else np.empty((0, length, 17, 3), np.float32)


def split_by_subjects(tracks_by_source, subjects):
    """({source: [track]} of the other subjects, {source: [track]} of `subjects`): a take with one of
    `subjects` in it goes to the second side whole, as in `split_tracks`."""
    others, chosen = {}, {}
    for source, tracks in tracks_by_source.items():
        by_file = {}
        for t in tracks:
            by_file.setdefault(t.name.split("#")[0], []).append(t)
        for group in by_file.values():
            side = chosen if any(t.subject in subjects for t in group) else others
            side.setdefault(source, []).extend(group)
    return others, chosen


def windows_of(tracks_by_source, stride=WINDOW_STRIDE):
    """{source: (n, 40, 17, 3) windows} of {source: [track]}."""
    return {source: (np.concatenate([track_windows(t, stride) for t in ts]) if ts
                     else np.empty((0, HISTORY + POSITIONS_HORIZON, 17, 3), np.float32))
            for source, ts in tracks_by_source.items()}


def real_windows(root, split="test", sources=None, stride=WINDOW_STRIDE):
    """{source: (n, 40, 17, 3) windows} of a real-recordings root, for one split."""
    return windows_of(split_tracks(load_real(root, sources), split), stride)


def pooled_real_windows(root, split):
    """(n, 40, 17, 3) the windows of one split of every folder together."""
    return np.concatenate(list(real_windows(root, split).values()))
