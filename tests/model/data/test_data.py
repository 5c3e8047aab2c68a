import gzip
import logging

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from skelcast.model.data.mocap import (
    CMU_FPS,
    DataFormatError,
    cmu_positions,
    h36m_path,
    h36m_positions,
    integrate_root,
    load_cmu,
    load_h36m,
    load_h36m_subjects,
    read_cmu_rows,
    read_h36m_rows,
    read_rows,
    resample_expmap,
    sample_windows,
    sliding_windows,
    walking_gait,
)
from skelcast.model.runtime.skeleton import CANONICAL_JOINTS

J = {name: i for i, name in enumerate(CANONICAL_JOINTS)}


pytestmark = pytest.mark.usefixtures("private_cache")


def write_rows(path, rows):
    text = "\n".join(",".join(f"{v:.7f}" for v in row) for row in rows) + "\n"
    if path.suffix == ".gz":
        path.write_bytes(gzip.compress(text.encode()))
    else:
        path.write_text(text)
    return path


def small_h36m(rng, frames=40):
    rows = rng.normal(scale=0.3, size=(frames, 99))
    rows[0, :6] = 0.0
    return rows


# --- file formats and errors ---------------------------------------------------------------------------

def test_txt_and_gz_read_the_same(tmp_path):
    rows = small_h36m(np.random.default_rng(0))
    plain = read_h36m_rows(write_rows(tmp_path / "walking_1.txt", rows))
    packed = read_h36m_rows(write_rows(tmp_path / "walking_2.txt.gz", rows))
    np.testing.assert_array_equal(plain, packed)
    np.testing.assert_allclose(plain, rows, atol=5e-8)
    assert plain.dtype == np.float64 and plain.shape == (40, 99)


def test_load_h36m_keeps_every_second_row_as_float32(tmp_path):
    rows = small_h36m(np.random.default_rng(1), frames=41)
    loaded = load_h36m(write_rows(tmp_path / "a_1.txt", rows))
    assert loaded.dtype == np.float32 and loaded.shape == (21, 99)
    np.testing.assert_allclose(loaded, rows[::2], atol=1e-6)


@pytest.mark.parametrize("edit, message", [
    (lambda lines: lines.__setitem__(4, lines[4].rsplit(",", 1)[0]), r":5: expected 99 values, found 98"),
    (lambda lines: lines.__setitem__(2, lines[2].replace(",", ",abc,", 1).rsplit(",", 1)[0]),
     r":3: column 2 is not a number: 'abc'"),
    (lambda lines: lines.__setitem__(7, "nan," + lines[7].split(",", 1)[1]), r":8: column 1 is not finite: 'nan'"),
    (lambda lines: lines.clear(), r": no frames"),
])
def test_malformed_file_names_file_and_line(tmp_path, edit, message):
    path = write_rows(tmp_path / "bad_1.txt", small_h36m(np.random.default_rng(2)))
    lines = path.read_text().splitlines()
    edit(lines)
    path.write_text("\n".join(lines))
    with pytest.raises(DataFormatError, match=str(path).replace(".", r"\.") + message):
        read_h36m_rows(path)


def test_wrong_column_count_for_the_format(tmp_path):
    path = write_rows(tmp_path / "walking_1.txt", small_h36m(np.random.default_rng(3)))
    with pytest.raises(DataFormatError, match=r"walking_1\.txt:1: expected 117 values, found 99"):
        read_cmu_rows(path)


def test_unreadable_files(tmp_path):
    broken = tmp_path / "broken_1.txt.gz"
    broken.write_bytes(gzip.compress(b"1,2,3\n")[:-6])
    with pytest.raises(DataFormatError, match=r"broken_1\.txt\.gz: not a readable gzip file"):
        read_h36m_rows(broken)
    binary = tmp_path / "binary_1.txt"
    binary.write_bytes(bytes(range(256)))
    with pytest.raises(DataFormatError, match=r"binary_1\.txt: not a text file"):
        read_h36m_rows(binary)
    with pytest.raises(FileNotFoundError, match=r"mocap file not found: .*absent_1\.txt"):
        read_h36m_rows(tmp_path / "absent_1.txt")


def test_missing_subaction_is_skipped_with_a_warning(tmp_path, caplog):
    rng = np.random.default_rng(4)
    (tmp_path / "S1").mkdir()
    write_rows(tmp_path / "S1" / "walking_1.txt", small_h36m(rng))
    write_rows(tmp_path / "S1" / "eating_2.txt.gz", small_h36m(rng))
    with caplog.at_level(logging.WARNING):
        found = load_h36m_subjects(tmp_path, [1], actions=("walking", "eating"))
    assert sorted(found) == [(1, "eating", 2), (1, "walking", 1)]
    assert "S1/walking_2" in caplog.text and "S1/eating_1" in caplog.text
    with pytest.raises(FileNotFoundError, match="Human3.6M root not found"):
        load_h36m_subjects(tmp_path / "nowhere", [1])


def test_plain_txt_is_preferred_over_gz(tmp_path):
    (tmp_path / "S1").mkdir()
    write_rows(tmp_path / "S1" / "walking_1.txt.gz", small_h36m(np.random.default_rng(5)))
    write_rows(tmp_path / "S1" / "walking_1.txt", small_h36m(np.random.default_rng(5)))
    assert h36m_path(tmp_path, 1, "walking", 1).name == "walking_1.txt"
    assert h36m_path(tmp_path, 1, "walking", 2) is None


# --- cache ---------------------------------------------------------------------------------------------

def test_cache_is_keyed_by_content(tmp_path, private_cache):
    path = write_rows(tmp_path / "walking_1.txt", small_h36m(np.random.default_rng(6)))
    first = read_h36m_rows(path)
    entries = list(private_cache.glob("*.npy"))
    assert len(entries) == 1
    np.testing.assert_array_equal(np.load(entries[0]), first)
    np.testing.assert_array_equal(read_h36m_rows(path), first)
    changed = small_h36m(np.random.default_rng(7))
    write_rows(path, changed)
    np.testing.assert_allclose(read_h36m_rows(path), changed, atol=5e-8)
    assert len(list(private_cache.glob("*.npy"))) == 2


def test_corrupt_cache_entry_is_parsed_again(tmp_path, private_cache):
    rows = small_h36m(np.random.default_rng(8))
    path = write_rows(tmp_path / "walking_1.txt", rows)
    read_h36m_rows(path)
    (entry,) = private_cache.glob("*.npy")
    entry.write_bytes(b"not an npy file")
    np.testing.assert_allclose(read_h36m_rows(path), rows, atol=5e-8)


def test_unwritable_cache_still_loads(tmp_path, monkeypatch, caplog):
    blocker = tmp_path / "file"
    blocker.write_text("")
    monkeypatch.setenv("SKELCAST_CACHE_DIR", str(blocker / "cache"))
    rows = small_h36m(np.random.default_rng(9))
    with caplog.at_level(logging.WARNING):
        np.testing.assert_allclose(read_rows(write_rows(tmp_path / "w_1.txt", rows), 99), rows, atol=5e-8)
    assert "cannot write the parse cache" in caplog.text


# --- root integration ----------------------------------------------------------------------------------

def test_heading_only_equals_full_integration_for_pure_turns():
    rng = np.random.default_rng(10)
    rows = np.zeros((50, 99))
    rows[1:, 0] = rng.normal(scale=5.0, size=49)
    rows[1:, 2] = 10.0 + rng.normal(size=49)
    rows[1:, 4] = rng.normal(scale=0.05, size=49)  # turns about the up axis only
    full, heading = integrate_root(rows, heading_only=False), integrate_root(rows, heading_only=True)
    np.testing.assert_allclose(heading[:, 0:3], full[:, 0:3], atol=1e-9)
    np.testing.assert_allclose(Rotation.from_rotvec(heading[:, 3:6]).as_matrix(),
                               Rotation.from_rotvec(full[:, 3:6]).as_matrix(), atol=1e-9)


def test_heading_only_drops_tilt_and_vertical_steps():
    rows = np.zeros((30, 99))
    rows[1:, 1] = 2.0  # climbing 2 mm a frame in the root's frame
    rows[1:, 3] = 0.01  # pitching 0.01 rad a frame
    heading = integrate_root(rows, heading_only=True)
    np.testing.assert_array_equal(heading[:, 0:6], 0.0)
    full = integrate_root(rows, heading_only=False)
    assert np.abs(full[-1, 3]) > 0.25 and full[-1, 1] > 50


# --- canonical positions on real data --------------------------------------------------------------------

def check_walking(positions, fps=25):
    """The sanity every walking clip must pass (see docs/data.md)."""
    assert positions.dtype == np.float32 and positions.shape[1:] == (17, 3)
    assert np.isfinite(positions).all()
    height = positions[..., 2].max(axis=1) - positions[..., 2].min(axis=1)
    assert np.mean((height >= 1.4) & (height <= 1.9)) >= 0.99 and height.max() <= 1.9, np.percentile(height, [0, 1, 50])
    lowest_ankle = positions[:, [J["left_ankle"], J["right_ankle"]], 2].min(axis=1)
    assert -0.05 <= lowest_ankle.min() and lowest_ankle.max() <= 0.15, (lowest_ankle.min(), lowest_ankle.max())
    assert (positions[:, J["thorax"], 2] - positions[:, J["pelvis"], 2]).min() > 0.35  # z is up
    jump = np.linalg.norm(np.diff(positions, axis=0), axis=2)
    assert jump.max() < 0.30, np.unravel_index(jump.argmax(), jump.shape)
    speed = np.linalg.norm(np.diff(positions[:, J["pelvis"], :2], axis=0), axis=1).mean() * fps
    assert 0.4 < speed < 2.0, speed
    # Left is +y of the walker: the left hip lies to the left of the walking direction.
    step = np.gradient(positions[:, J["pelvis"], :2], axis=0)
    left = positions[:, J["left_hip"], :2] - positions[:, J["right_hip"], :2]
    assert np.mean(step[:, 0] * left[:, 1] - step[:, 1] * left[:, 0] > 0) > 0.9


@pytest.mark.parametrize("subject", [1, 11])
@pytest.mark.parametrize("subaction", [1, 2])
def test_h36m_walking_positions_are_sane(h36m_root, subject, subaction):
    path = h36m_path(h36m_root, subject, "walking", subaction)
    positions = h36m_positions(path)
    assert len(positions) == (len(read_h36m_rows(path)) + 1) // 2
    check_walking(positions)
    # Heading-only integration keeps the walk inside the capture room (about 3 x 3.3 m).
    assert np.ptp(positions[:, J["pelvis"], :2], axis=0).max() < 4.0


@pytest.mark.parametrize("clip", range(1, 6))
def test_cmu_walking_positions_are_sane(cmu_root, clip):
    positions = cmu_positions(cmu_root / "walking" / f"walking_{clip}.txt.gz")
    check_walking(positions)


def test_cmu_frame_rate_is_120_hz(cmu_root):
    """At 120 Hz the CMU walks have a human speed and stride; at 60 or 240 Hz they would not."""
    for clip in range(1, 6):
        path = cmu_root / "walking" / f"walking_{clip}.txt.gz"
        speed, stride = walking_gait(path, fps=120)
        assert 1.0 < speed < 1.8 and 0.9 < stride < 1.3, (clip, speed, stride)
        for wrong in (60, 240):
            speed, stride = walking_gait(path, fps=wrong)
            assert not (1.0 < speed < 1.8 and 0.9 < stride < 1.3), (clip, wrong, speed, stride)


def test_load_cmu_matches_positions(cmu_root):
    path = cmu_root / "walking" / "walking_1.txt.gz"
    rows = load_cmu(path)
    assert rows.dtype == np.float32 and rows.shape[1] == 117
    assert len(rows) == len(cmu_positions(path)) == int((len(read_cmu_rows(path)) - 1) / CMU_FPS * 25) + 1


# --- resampling and windows ---------------------------------------------------------------------------

def test_resample_integer_ratio_keeps_samples():
    rows = np.random.default_rng(11).normal(scale=0.5, size=(21, 117))
    out = resample_expmap(rows, 100, 25)
    assert out.shape == (6, 117)
    np.testing.assert_allclose(out[:, :3], rows[::4, :3])
    np.testing.assert_allclose(Rotation.from_rotvec(out[:, 3:].reshape(-1, 3)).as_matrix(),
                               Rotation.from_rotvec(rows[::4, 3:].reshape(-1, 3)).as_matrix(), atol=1e-12)


def test_resample_slerps_between_samples():
    rows = np.zeros((2, 117))
    rows[1, 0] = 10.0
    rows[1, 3:6] = [0.0, 0.0, 1.0]
    out = resample_expmap(rows, 1, 4)  # samples at 0, 0.25, 0.5, 0.75, 1 s
    np.testing.assert_allclose(out[:, 0], [0, 2.5, 5, 7.5, 10])
    np.testing.assert_allclose(out[:, 5], [0, 0.25, 0.5, 0.75, 1.0], atol=1e-12)


def test_sliding_windows():
    seq = np.arange(10 * 2).reshape(10, 2)
    windows = sliding_windows(seq, 4, stride=3)
    assert windows.shape == (3, 4, 2)
    np.testing.assert_array_equal(windows[1], seq[3:7])
    assert sliding_windows(seq, 11).shape == (0, 11, 2)


def test_sample_windows_is_seeded_and_skips_short_sequences():
    sequences = [np.arange(5)[:, None], np.arange(100, 140)[:, None], np.arange(200, 260)[:, None]]
    a, where = sample_windows(sequences, 40, 64, np.random.default_rng(12))
    b, _ = sample_windows(sequences, 40, 64, np.random.default_rng(12))
    np.testing.assert_array_equal(a, b)
    assert a.shape == (64, 40, 1) and set(where[:, 0]) <= {1, 2}
    for window, (index, start) in zip(a, where):
        np.testing.assert_array_equal(window, sequences[index][start:start + 40])
    with pytest.raises(ValueError, match="no sequence has 100 frames"):
        sample_windows(sequences, 100, 4, np.random.default_rng(0))
