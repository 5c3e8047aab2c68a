"""Motion transfer (model/evaluation/transfer.py): the comparison with real clips and the shipped transfer model's bar, on
subject 11's files (numpy and onnxruntime, no torch)."""

from functools import cache
from pathlib import Path

import numpy as np
import pytest

from skelcast.model.evaluation.transfer import (
    SEGMENT_STRIDE,
    TransferError,
    activity_clips,
    clip_activity,
    compare_with_activities,
    mean_joint_speed,
    nearest_segment_distance,
    transfer_clip,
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


TRANSFER_MODEL = Path(__file__).resolve().parents[3] / "model" / "weights" / "mhu_h36m_transfer.onnx"
TRANSFER_EXAMPLES = [("walking", "directions"), ("sitting", "walking"), ("directions", "walking"),
                     ("walking", "sitting")]


@pytest.mark.parametrize("observed,generated", TRANSFER_EXAMPLES)
def test_the_shipped_transfer_model_moves_at_the_target_activitys_speed(h36m_root, observed, generated):
    """The transfer bar, first half: over 4 s, a mean joint speed within a factor of 2 of the target
    activity's on subject 11."""
    comparison, speed = _transfer_example(h36m_root, observed, generated)
    assert 0.5 <= speed / comparison.speed <= 2.0, comparison


@pytest.mark.parametrize("observed,generated", TRANSFER_EXAMPLES)
def test_the_shipped_transfer_model_looks_more_like_the_target_activity(h36m_root, observed, generated):
    """The transfer bar, second half: the generated 4 s nearer to a real segment of the target activity than
    of the observed one."""
    comparison, _ = _transfer_example(h36m_root, observed, generated)
    assert comparison.distance < comparison.observed_distance, comparison


@cache  # both halves of the bar read the same generation
def _transfer_example(h36m_root, observed, generated):
    """A transfer example of docs/results.md: 4 s of `generated` after subject 11's `observed`_1 clip from 4 s,
    against real clips."""
    result = transfer_clip(TRANSFER_MODEL, h36m_root / "S11" / f"{observed}_1.txt.gz", 4.0, 4.0, generated)
    comparison = compare_with_activities(result.generated, generated, observed, h36m_root, 11)
    return comparison, mean_joint_speed(result.generated)
