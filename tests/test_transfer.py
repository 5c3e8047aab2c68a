"""Motion transfer's comparison with real clips (model/transfer.py): numpy only, on subject 11's files."""

import numpy as np
import pytest

from skelcast.model.transfer import (
    SEGMENT_STRIDE,
    TransferError,
    activity_clips,
    clip_activity,
    compare_with_activities,
    mean_joint_speed,
    nearest_segment_distance,
)


def test_a_segment_of_a_clip_is_nearest_to_its_own_clip(h36m_root):
    walking, sitting = activity_clips(h36m_root, 11, "walking"), activity_clips(h36m_root, 11, "sitting")
    assert len(walking) == 2 and all(clip.shape[1:] == (17, 3) for clip in walking)
    segment = walking[0][20 * SEGMENT_STRIDE:20 * SEGMENT_STRIDE + 100]
    assert nearest_segment_distance(segment, walking) == 0.0
    assert nearest_segment_distance(segment + [0.01, 0.0, 0.0], walking) == pytest.approx(0.01, abs=1e-6)
    assert nearest_segment_distance(segment, sitting) > 0.05  # a walk looks like no stretch of sitting
    still = np.repeat(segment[:1], 100, axis=0)
    comparison = compare_with_activities(still, "sitting", "walking", h36m_root, 11)
    assert comparison.speed == pytest.approx(np.mean([mean_joint_speed(c) for c in sitting]))
    assert comparison.observed_distance == nearest_segment_distance(still, walking)
    assert "generated / that: 0.00" in comparison.describe(mean_joint_speed(still), 11)


def test_clip_activities_are_read_from_the_file_name_and_a_missing_one_is_named(h36m_root, tmp_path):
    assert clip_activity("S11/walkingdog_2.txt.gz") == "walkingdog" and clip_activity("demo.mcap") is None
    with pytest.raises(TransferError, match="no walking clips of subject 3 under"):
        activity_clips(tmp_path, 3, "walking")
