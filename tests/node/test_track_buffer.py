"""node/track_buffer.py: resampling frames onto the 25 Hz grid, gaps, rejections, imputation, readiness."""

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from skelcast.model.runtime.contract import HISTORY, SkeletonFrame
from skelcast.model.runtime.rate import FRAME_NS
from skelcast.model.runtime.skeleton import CANONICAL_JOINTS
from skelcast.node.track_buffer import MAX_GAP_NS, MIN_JOINTS, TrackBuffer

J = {name: i for i, name in enumerate(CANONICAL_JOINTS)}
MS = 1_000_000
T0 = 1_767_225_600_000_000_000  # epoch ns, a multiple of FRAME_NS
OFFSET = 7_654_321  # puts a stream's first frame off the grid

_rng = np.random.default_rng(0)
BASE = _rng.uniform(-1, 1, (17, 3))  # m
VELOCITY = _rng.uniform(-1, 1, (17, 3))  # m/s
PHASE = _rng.uniform(0, 2 * np.pi, (17, 3))
FREQ_HZ = 1.0
BRIDGE_NS = 400 * MS  # the node's default [node] max_gap_s, for a model that takes missing joints


def motion(times_ns, amplitude=0.0):
    """The true pose (..., 17, 3) at int ns times: linear per joint plus a 1 Hz sine of `amplitude` m."""
    s = (np.asarray(times_ns, dtype=np.int64) - T0)[..., None, None] / 1e9
    return BASE + VELOCITY * s + amplitude * np.sin(2 * np.pi * FREQ_HZ * s + PHASE)


def make_frame(time_ns, positions, confidence=None, track_id=0):
    confidence = np.ones(17) if confidence is None else confidence
    return SkeletonFrame(time_ns, np.asarray(positions, dtype=np.float32),
                         np.asarray(confidence, dtype=np.float32), track_id=track_id, source="test")


def stream_times(rate_hz, count, jitter_ns=0, seed=1):
    times = T0 + OFFSET + np.round(np.arange(count) * 1e9 / rate_hz).astype(np.int64)
    return times + np.random.default_rng(seed).integers(-jitter_ns, jitter_ns + 1, count)


def feed(buffer, frames):
    return [tick for frame in frames for tick in buffer.add(frame)]


def grid_between(first_ns, last_ns):
    """The grid ticks in [first_ns, last_ns]."""
    return list(range(-(-first_ns // FRAME_NS) * FRAME_NS, last_ns + 1, FRAME_NS))


def test_25hz_on_the_grid_passes_through_unchanged():
    rng = np.random.default_rng(2)
    frames = [make_frame(T0 + i * FRAME_NS, rng.normal(size=(17, 3)), rng.uniform(size=17)) for i in range(40)]
    buffer = TrackBuffer(0)
    for i, frame in enumerate(frames):
        assert buffer.add(frame) == [frame.capture_time_ns]
        assert buffer.ready == (i >= HISTORY - 1)
    last = frames[-HISTORY:]
    assert buffer.window_positions().dtype == np.float32
    assert buffer.window_positions().tobytes() == np.stack([f.positions for f in last]).tobytes()
    assert buffer.window_confidence().tobytes() == np.stack([f.confidence for f in last]).tobytes()
    assert buffer.newest_confidence().tobytes() == last[-1].confidence.tobytes()
    assert not buffer.window_imputed().any()
    assert buffer.window_ticks().tolist() == [f.capture_time_ns for f in last]
    assert buffer.last_tick_ns == buffer.last_frame_ns == frames[-1].capture_time_ns
    assert (buffer.frames, buffer.gaps) == (40, 0)
    assert buffer.rejected_out_of_order == buffer.rejected_nonfinite == 0


@pytest.mark.parametrize("rate_hz", [30, 60])
@pytest.mark.parametrize("amplitude", [0.0, 0.1])
def test_jittered_streams_are_resampled_onto_the_grid(rate_hz, amplitude):
    times = stream_times(rate_hz, int(2.5 * rate_hz), jitter_ns=3 * MS)
    buffer = TrackBuffer(0)
    ticks = feed(buffer, [make_frame(int(t), motion(t, amplitude)) for t in times])

    assert ticks == grid_between(int(times[0]), int(times[-1]))  # every tick, once, in order
    assert buffer.ready and buffer.window_ticks().tolist() == ticks[-HISTORY:]
    error = np.abs(buffer.window_positions() - motion(buffer.window_ticks(), amplitude)).max()
    # Linear motion is interpolated exactly (up to float32 storage, ~5e-7 m at 4 m). A sine of
    # amplitude A and angular frequency w has |x''| <= A w^2, and linear interpolation over a spacing h
    # errs by at most |x''| h^2 / 8: with A = 0.1 m, 1 Hz and h <= 33.3 + 6 ms (30 fps, +-3 ms jitter)
    # that is 0.77 mm. Sampling the nearest frame instead would be off by up to |v| h / 2 ~ 2 cm.
    h = np.diff(times).max() / 1e9
    bound = amplitude * (2 * np.pi * FREQ_HZ) ** 2 * h**2 / 8 + 1e-5
    assert error <= bound


def test_dropped_frames_are_bridged():
    times = stream_times(60, 180)
    dropped = (np.arange(180) % 7 == 3) | np.isin(np.arange(180), [100, 101])  # singles and one pair (50 ms)
    times = times[~dropped]
    buffer = TrackBuffer(0)
    ticks = feed(buffer, [make_frame(int(t), motion(t)) for t in times])
    assert ticks == grid_between(int(times[0]), int(times[-1]))
    assert buffer.gaps == 0 and buffer.ready
    np.testing.assert_allclose(buffer.window_positions(), motion(buffer.window_ticks()), atol=1e-5)


def test_a_150ms_hole_resets_the_track():
    times = stream_times(60, 300)
    hole_start = times[150]
    times = times[(times <= hole_start) | (times >= hole_start + 150 * MS)]
    before, after = int(hole_start), int(times[times > hole_start][0])
    buffer = TrackBuffer(0)
    ticks, new_ticks = [], 0
    for t in times:
        completed = buffer.add(make_frame(int(t), motion(t)))
        ticks += completed
        if t == before:
            assert buffer.ready
        if t >= after:
            new_ticks += len(completed)
            assert len(buffer) == min(new_ticks, HISTORY)
            assert buffer.ready == (new_ticks >= HISTORY)
    assert buffer.gaps == 1
    assert not [tick for tick in ticks if before < tick < after]  # nothing invented inside the hole
    assert ticks == grid_between(int(times[0]), before) + grid_between(after, int(times[-1]))
    assert buffer.window_ticks()[0] >= after


def test_gap_threshold_is_max_gap_ns():
    buffer = TrackBuffer(0)
    buffer.add(make_frame(T0 + 10 * MS, motion(T0)))
    assert buffer.add(make_frame(T0 + 10 * MS + MAX_GAP_NS, motion(T0))) == [T0 + 40 * MS, T0 + 80 * MS]
    assert buffer.gaps == 0
    assert buffer.add(make_frame(T0 + 10 * MS + 2 * MAX_GAP_NS + 1, motion(T0))) == []  # 100 ms + 1 ns
    assert buffer.gaps == 1 and len(buffer) == 0 and buffer.last_tick_ns is None


def test_out_of_order_and_duplicate_frames_are_rejected():
    p = np.random.default_rng(3).normal(size=(5, 17, 3)).astype(np.float32)
    buffer = TrackBuffer(0, window=3)
    feed(buffer, [make_frame(T0, p[0]), make_frame(T0 + 40 * MS, p[1])])
    assert buffer.add(make_frame(T0 + 20 * MS, p[4])) == []  # older than the last accepted
    assert buffer.add(make_frame(T0 + 40 * MS, p[4])) == []  # duplicate time
    assert buffer.rejected_out_of_order == 2 and buffer.frames == 2
    assert buffer.last_frame_ns == T0 + 40 * MS and len(buffer) == 2
    assert buffer.add(make_frame(T0 + 60 * MS, p[2])) == []
    assert buffer.add(make_frame(T0 + 100 * MS, p[3])) == [T0 + 80 * MS]
    expected = np.stack([p[0], p[1], (p[2] + p[3]) / 2])  # interpolated from accepted frames only
    np.testing.assert_allclose(buffer.window_positions(), expected, atol=1e-6)


def test_nonfinite_and_badly_timed_frames_are_rejected():
    buffer = TrackBuffer(0)
    pose = motion(T0)
    for bad in (np.inf, -np.inf):
        positions = pose.copy()
        positions[3, 1] = bad
        assert buffer.add(make_frame(T0, positions)) == []
    assert buffer.add(make_frame(float(T0), pose)) == []  # a float time has lost its last digits
    assert buffer.add(make_frame(True, pose)) == []
    confidence = np.ones(17)
    confidence[2] = np.nan  # on a present joint
    assert buffer.add(make_frame(T0, pose, confidence)) == []
    assert buffer.rejected_nonfinite == 5
    assert (buffer.frames, len(buffer), buffer.last_frame_ns) == (0, 0, None)

    positions, confidence = pose.copy(), np.ones(17)
    positions[2], confidence[2] = np.nan, np.nan  # NaN confidence on a missing joint is fine
    assert buffer.add(make_frame(np.int64(T0), positions, confidence)) == [T0]
    assert type(buffer.last_frame_ns) is int and buffer.rejected_nonfinite == 5


def test_imputed_flags_are_exactly_the_missing_joints():
    rng = np.random.default_rng(4)
    frames = []
    for i in range(35):
        positions = rng.normal(size=(17, 3))
        positions[rng.uniform(size=17) < 0.2] = np.nan
        positions[rng.integers(17), rng.integers(3)] = np.nan  # one coordinate missing: the joint is missing
        frames.append(make_frame(T0 + i * FRAME_NS, positions, rng.uniform(size=17)))
    buffer = TrackBuffer(0)
    feed(buffer, frames)
    source = np.stack([f.positions for f in frames[-HISTORY:]])
    missing = np.isnan(source).any(axis=-1)
    assert missing.any() and (buffer.window_imputed() == missing).all()
    out = buffer.window_positions()
    assert np.isfinite(out).all()
    assert (out[~missing] == source[~missing]).all()
    confidence = np.stack([f.confidence for f in frames[-HISTORY:]])
    assert (buffer.window_confidence() == np.where(missing, 0, confidence)).all()


def test_missing_joints_follow_the_pelvis_then_fall_back_to_their_parent():
    wrist, elbow, pelvis = J["left_wrist"], J["left_elbow"], J["pelvis"]
    poses = np.tile(motion(T0), (5, 1, 1))
    poses[0, wrist], poses[0, pelvis] = (1, 2, 3), (0, 0, 0)
    poses[1:, wrist] = np.nan
    poses[1, pelvis] = (0.25, 0, 0)
    poses[2, pelvis] = (0.5, 0.25, 0)
    poses[3, pelvis] = np.nan
    poses[4, pelvis] = (0.75, 0, 0)
    buffer = TrackBuffer(0, window=4)
    feed(buffer, [make_frame(T0 + i * FRAME_NS, pose) for i, pose in enumerate(poses)])
    got = buffer.window_positions()  # ticks 1 to 4
    np.testing.assert_allclose(got[0, wrist], (1.25, 2, 3))  # moved by the pelvis since tick 0
    np.testing.assert_allclose(got[1, wrist], (1.5, 2.25, 3))
    np.testing.assert_allclose(got[2, wrist], (1, 2, 3))  # pelvis missing: plain carry-forward
    np.testing.assert_allclose(got[2, pelvis], (0.5, 0.25, 0))  # the pelvis itself carried forward
    # Tick 0 has left the 4-tick window: the wrist was never seen in it, so it sits on its elbow.
    np.testing.assert_allclose(got[3, wrist], poses[4, elbow], atol=1e-6)
    assert buffer.window_imputed()[:, wrist].all()
    assert buffer.window_imputed()[:, pelvis].tolist() == [False, False, True, False]


def test_never_seen_joints_sit_on_their_nearest_known_ancestor():
    shoulder, elbow, wrist, knee = J["left_shoulder"], J["left_elbow"], J["left_wrist"], J["right_knee"]
    pose = motion(T0)
    poses = np.stack([pose, pose, pose + 0.1])  # the body moves 10 cm at the last tick
    poses[0, [elbow, wrist, knee]] = np.nan
    poses[1, wrist] = np.nan
    poses[2, [elbow, wrist]] = np.nan
    buffer = TrackBuffer(0, window=3)
    feed(buffer, [make_frame(T0 + i * FRAME_NS, p) for i, p in enumerate(poses)])
    got = buffer.window_positions()
    np.testing.assert_allclose(got[0, elbow], pose[shoulder], atol=1e-6)
    np.testing.assert_allclose(got[0, wrist], pose[shoulder], atol=1e-6)  # up two levels
    np.testing.assert_allclose(got[0, knee], pose[J["right_hip"]], atol=1e-6)
    np.testing.assert_allclose(got[1, wrist], pose[elbow], atol=1e-6)
    np.testing.assert_allclose(got[2, elbow], pose[elbow] + 0.1, atol=1e-6)  # carried along with the pelvis
    np.testing.assert_allclose(got[2, wrist], got[2, elbow])  # on its elbow's imputed position

    headless = pose.copy()
    headless[[J["pelvis"], J["left_hip"]]] = np.nan  # a pelvis never seen: the centre of the rest
    lost = TrackBuffer(0, window=1)
    lost.add(make_frame(T0, headless))
    centre = np.delete(pose, [J["pelvis"], J["left_hip"]], axis=0).mean(axis=0)
    np.testing.assert_allclose(lost.window_positions()[0, J["pelvis"]], centre, atol=1e-6)
    np.testing.assert_allclose(lost.window_positions()[0, J["left_hip"]], centre, atol=1e-6)


def test_interpolated_tick_is_missing_where_either_frame_is():
    knee, ankle = J["left_knee"], J["right_ankle"]
    before, after = motion(T0), motion(T0 + FRAME_NS)
    before[knee] = np.nan
    c_before, c_after = np.full(17, 0.2), np.full(17, 0.6)
    buffer = TrackBuffer(0, window=1)
    assert buffer.add(make_frame(T0 + 30 * MS, before, c_before)) == []
    assert buffer.add(make_frame(T0 + 50 * MS, after, c_after)) == [T0 + 40 * MS]
    assert np.flatnonzero(buffer.window_imputed()[0]).tolist() == [knee]
    np.testing.assert_allclose(buffer.window_confidence()[0, ankle], 0.4, atol=1e-6)
    assert buffer.window_confidence()[0, knee] == 0
    midpoint = (before[ankle] + after[ankle]) / 2
    np.testing.assert_allclose(buffer.window_positions()[0, ankle], midpoint, atol=1e-6)

    # A tick on a frame's time is that frame alone: the earlier frame's missing knee does not matter.
    assert buffer.add(make_frame(T0 + 80 * MS, after, c_after)) == [T0 + 80 * MS]
    assert not buffer.window_imputed().any()


def test_too_few_joints_keep_the_track_unready_for_a_window():
    rng = np.random.default_rng(5)
    buffer = TrackBuffer(0)

    def add(i, num_missing):
        positions = motion(T0 + i * FRAME_NS)
        positions[rng.choice(np.arange(1, 17), num_missing, replace=False)] = np.nan
        buffer.add(make_frame(T0 + i * FRAME_NS, positions))

    for i in range(HISTORY):
        add(i, 17 - MIN_JOINTS)  # exactly MIN_JOINTS present is enough
    assert buffer.ready
    add(HISTORY, 17 - MIN_JOINTS + 1)
    for i in range(HISTORY + 1, 2 * HISTORY):
        assert not buffer.ready
        add(i, 0)
    assert not buffer.ready  # the bad tick is still the oldest of the window
    add(2 * HISTORY, 0)
    assert buffer.ready


def test_memory_is_bounded():
    times = stream_times(60, 10_000, jitter_ns=3 * MS)
    poses = motion(times).astype(np.float32)
    buffer = TrackBuffer(0)
    for t, pose in zip(times, poses):
        buffer.add(make_frame(int(t), pose))
        assert len(buffer) <= HISTORY
    assert buffer.frames == 10_000 and len(buffer) == HISTORY and buffer.ready
    assert buffer.window_positions().shape == (HISTORY, 17, 3)


def test_wrong_track_and_short_window_raise():
    buffer = TrackBuffer(7)
    with pytest.raises(ValueError, match="track 3"):
        buffer.add(make_frame(T0, motion(T0), track_id=3))
    buffer.add(make_frame(T0, motion(T0), track_id=7))
    with pytest.raises(ValueError, match="1 of 30"):
        buffer.window_positions()


@settings(max_examples=60)
@given(st.lists(st.integers(1, 500 * MS), min_size=1, max_size=60), st.integers(0, FRAME_NS - 1), st.booleans())
def test_ticks_match_an_independent_oracle(intervals, start, impute):
    times = (T0 + start + np.cumsum([0] + intervals)).tolist()
    max_gap_ns = MAX_GAP_NS if impute else BRIDGE_NS
    buffer = TrackBuffer(0, window=5, impute=impute, max_gap_ns=max_gap_ns, min_history=None if impute else 2)
    expected, gaps = grid_between(times[0], times[0]), 0
    for previous, t in itertools.pairwise(times):
        if t - previous > max_gap_ns:
            expected, gaps = expected + grid_between(t, t), gaps + 1
        else:
            expected += grid_between(previous + 1, t)
    assert feed(buffer, [make_frame(t, motion(T0)) for t in times]) == expected
    assert buffer.gaps == gaps and len(buffer) <= 5


# --- a buffer for a model that takes missing joints (impute=False) ------------------------------------------

def nan_buffer(**settings):
    return TrackBuffer(0, impute=False, **({"max_gap_ns": BRIDGE_NS, "min_history": 8} | settings))


def test_a_hole_under_max_gap_is_bridged_with_unseen_ticks_not_interpolated():
    times = T0 + np.arange(60) * FRAME_NS
    times = np.delete(times, np.arange(40, 45))  # 5 frames missed: a 240 ms hole
    buffer = nan_buffer()
    ticks = feed(buffer, [make_frame(int(t), motion(t)) for t in times])
    assert ticks == grid_between(int(times[0]), int(times[-1])) and buffer.gaps == 0
    window_ticks = buffer.window_ticks()
    unseen = np.isin(window_ticks, T0 + np.arange(40, 45) * FRAME_NS)
    assert unseen.sum() == 5 and buffer.seen_ticks == HISTORY - 5 and buffer.ready
    positions = buffer.window_positions()
    assert np.isnan(positions[unseen]).all() and buffer.window_imputed()[unseen].all()
    assert (buffer.window_confidence()[unseen] == 0).all()
    np.testing.assert_allclose(positions[~unseen], motion(window_ticks[~unseen]), atol=1e-5)


def test_holes_up_to_max_gap_ns_are_still_interpolated():
    times = np.delete(T0 + np.arange(40) * FRAME_NS, [20, 30])  # single drops: 80 ms holes
    buffer = nan_buffer()
    feed(buffer, [make_frame(int(t), motion(t)) for t in times])
    assert buffer.seen_ticks == HISTORY and not buffer.window_imputed().any()
    np.testing.assert_allclose(buffer.window_positions(), motion(buffer.window_ticks()), atol=1e-5)


def test_a_hole_over_max_gap_restarts_and_min_history_seen_ticks_make_it_ready():
    buffer = nan_buffer()
    feed(buffer, [make_frame(T0 + i * FRAME_NS, motion(T0 + i * FRAME_NS)) for i in range(40)])
    restart = T0 + 39 * FRAME_NS + BRIDGE_NS + FRAME_NS  # 440 ms after the last frame
    for i in range(8):
        t = restart + i * FRAME_NS
        assert buffer.add(make_frame(t, motion(t))) == [t]
        assert buffer.ready == (i == 7) and buffer.seen_ticks == i + 1
    assert buffer.gaps == 1
    positions = buffer.window_positions()  # 22 ticks before the track restarted, NaN
    assert positions.shape == (HISTORY, 17, 3) and np.isnan(positions[:22]).all()
    np.testing.assert_allclose(positions[22:], motion(restart + np.arange(8) * FRAME_NS), atol=1e-5)
    assert buffer.window_ticks().tolist() == [restart + k * FRAME_NS for k in range(-22, 8)]
    assert buffer.window_imputed()[:22].all() and (buffer.window_confidence()[:22] == 0).all()


def test_missing_joints_are_nan_for_the_model_and_imputed_in_the_newest_pose():
    wrist = J["left_wrist"]
    buffer = nan_buffer()
    for i in range(10):
        pose = motion(T0 + i * FRAME_NS)
        if i >= 5:
            pose[wrist] = np.nan
        buffer.add(make_frame(T0 + i * FRAME_NS, pose))
    positions = buffer.window_positions()
    assert np.isnan(positions[-5:, wrist]).all() and np.isfinite(positions[-10:-5]).all()
    assert np.isfinite(buffer.newest_positions()).all()  # the published pose at the origin: imputed as ever
    np.testing.assert_array_equal(buffer.window_imputed()[-5:, wrist], True)


def test_the_newest_tick_needs_min_joints_and_a_short_track_is_not_ready():
    buffer = nan_buffer()
    for i in range(7):
        buffer.add(make_frame(T0 + i * FRAME_NS, motion(T0 + i * FRAME_NS)))
    assert not buffer.ready and buffer.seen_ticks == 7
    pose = motion(T0 + 7 * FRAME_NS)
    pose[1:17 - MIN_JOINTS + 2] = np.nan  # one joint fewer than MIN_JOINTS
    buffer.add(make_frame(T0 + 7 * FRAME_NS, pose))
    assert buffer.seen_ticks == 8 and not buffer.ready
    buffer.add(make_frame(T0 + 8 * FRAME_NS, motion(T0 + 8 * FRAME_NS)))
    assert buffer.ready


def test_seen_at_gives_a_held_tick_and_its_seen_joints():
    buffer = nan_buffer()
    pose = motion(T0)
    pose[3] = np.nan
    buffer.add(make_frame(T0, pose))
    buffer.add(make_frame(T0 + 5 * FRAME_NS, motion(T0 + 5 * FRAME_NS)))  # 4 unseen ticks between
    positions, seen = buffer.seen_at(T0)
    assert seen.sum() == 16 and not seen[3]
    np.testing.assert_allclose(positions[seen], pose[seen], atol=1e-6)
    assert not buffer.seen_at(T0 + 2 * FRAME_NS)[1].any()
    assert buffer.seen_at(T0 - FRAME_NS) is None and buffer.seen_at(T0 + 6 * FRAME_NS) is None
    assert buffer.seen_at(T0 + 1) is None


def test_only_a_buffer_for_a_model_that_takes_missing_joints_bridges_or_starts_short():
    with pytest.raises(ValueError, match="impute=False"):
        TrackBuffer(0, max_gap_ns=BRIDGE_NS)
    with pytest.raises(ValueError, match="impute=False"):
        TrackBuffer(0, min_history=8)
    with pytest.raises(ValueError, match="min_history must be 1..30, got 31"):
        TrackBuffer(0, impute=False, min_history=31)


@pytest.mark.parametrize("impute", [True, False])
def test_ready_and_seen_ticks_follow_the_held_ticks_through_holes_gaps_and_restarts(impute):
    rng = np.random.default_rng(3)
    buffer = TrackBuffer(0, impute=impute, **({} if impute else {"max_gap_ns": 400_000_000, "min_history": 8}))
    time_ns = 0
    for _ in range(400):
        time_ns += int(rng.choice([FRAME_NS, FRAME_NS, FRAME_NS, 3 * FRAME_NS, 15 * FRAME_NS]))
        positions = motion([time_ns])[0].copy()
        positions[rng.random(17) < rng.choice([0.0, 0.2, 0.8])] = np.nan
        buffer.add(make_frame(time_ns, positions))
        if not len(buffer):
            continue
        seen = np.array([17 - tick.imputed.sum() for tick in buffer._ticks])  # counted afresh from the held ticks
        assert buffer.seen_ticks == int((seen > 0).sum())
        if impute:
            assert buffer.ready == (len(buffer) == HISTORY and bool((seen >= MIN_JOINTS).all()))
        else:
            assert buffer.ready == ((seen > 0).sum() >= 8 and seen[-1] >= MIN_JOINTS)


@pytest.mark.parametrize("impute", [True, False])
def test_the_window_is_its_ticks_through_holes_gaps_and_restarts(impute):
    """The window arrays kept row by row are the held ticks, as `window_ticks` and `seen_at` give them."""
    rng = np.random.default_rng(11 if impute else 12)
    buffer = TrackBuffer(0, impute=impute, **({} if impute else {"max_gap_ns": 400_000_000, "min_history": 8}))
    time_ns, checked = 10 * FRAME_NS, 0
    for _ in range(400):
        gaps = [0.01, 0.005] if impute else [0.07, 0.03]  # an imputing buffer restarts at each: rarer
        time_ns += int(rng.choice([FRAME_NS, 33_000_000, 3 * FRAME_NS, 15 * FRAME_NS], p=[0.6, 0.4 - sum(gaps), *gaps]))
        positions = rng.normal(size=(len(CANONICAL_JOINTS), 3))
        positions[rng.random(len(CANONICAL_JOINTS)) < (0.03 if impute else 0.1)] = np.nan  # imputing: ready
        buffer.add(make_frame(time_ns, positions))
        if not (buffer.ready or (not impute and len(buffer))):
            continue
        held = [buffer.seen_at(t) for t in buffer.window_ticks()]
        expected = np.stack([np.full((17, 3), np.nan) if h is None else np.where(impute | h[1][:, None], h[0], np.nan)
                             for h in held]).astype(np.float32)
        assert buffer.window_positions().tobytes() == expected.tobytes()
        assert (buffer.window_imputed() == np.stack([np.ones(17, bool) if h is None else ~h[1] for h in held])).all()
        checked += 1
    assert checked > 100 and buffer.gaps > 0
