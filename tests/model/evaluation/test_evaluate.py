"""The Human3.6M evaluation protocol (model/evaluation/evaluate.py) against shared/reference/h36m-protocol.md."""

import json
import logging

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from skelcast.model.data.mocap import h36m_positions, load_h36m
from skelcast.model.evaluation.evaluate import euler_error, evaluate, format_table, markdown_tables, mpjpe
from skelcast.model.evaluation.evaluate_positions import (
    POSITIONS_WINDOWS,
    evaluate_cmu_positions,
    evaluate_positions,
    format_positions_table,
    position_errors,
)
from skelcast.model.evaluation.protocol import HORIZON_FRAMES, HORIZONS_MS, protocol_windows, zero_velocity
from skelcast.model.runtime.contract import POSITIONS_HORIZON

# The six horizons of the protocol note's tables, as indices into HORIZONS_MS.
PRINTED_MS = (80, 160, 320, 400, 560, 1000)
PRINTED = [HORIZONS_MS.index(ms) for ms in PRINTED_MS]


def printed(values, decimals):
    """The values at the protocol note's six horizons, rounded as the note prints them."""
    return [float(np.round(values[i], decimals)) for i in PRINTED]


# --- reference figures (zero-velocity, subject 11) ------------------------------------------------------

EULER_S11 = {
    "walking": [0.481, 0.765, 1.174, 1.269, 1.336, 1.407],
    "eating": [0.400, 0.663, 0.765, 0.862, 0.999, 1.318],
    "smoking": [0.202, 0.350, 0.570, 0.689, 0.908, 1.437],
    "discussion": [0.244, 0.460, 0.755, 0.874, 1.086, 1.572],
}
EULER_S11_MEAN = [0.306, 0.539, 0.825, 0.933, 1.067, 1.358]

MPJPE_S11_256 = {
    "walking": [35.6, 64.6, 106.0, 119.5, 135.3, 93.2],
    "eating": [17.0, 32.1, 58.1, 68.5, 85.2, 108.8],
}
MPJPE_S11_256_MEAN = [20.6, 38.2, 65.6, 75.7, 91.1, 111.5]


@pytest.fixture(scope="module")
def euler_s11(h36m_root):
    return evaluate(None, h36m_root, 11, metric="euler", num_windows=8)


@pytest.fixture(scope="module")
def mpjpe_s11(h36m_root):
    return evaluate(None, h36m_root, 11, metric="mpjpe", num_windows=256)


def test_s11_has_14_actions_and_skips_sittingdown(euler_s11):
    assert euler_s11["skipped"] == ["sittingdown"]
    assert len(euler_s11["actions"]) == 14
    assert euler_s11["mean"]["model"] is None


@pytest.mark.parametrize("action", sorted(EULER_S11))
def test_zero_velocity_euler_reference(euler_s11, action):
    # Exact to the note's 3 printed decimals (np.round equality, value by value).
    assert printed(euler_s11["actions"][action]["zero_velocity"], 3) == EULER_S11[action]


def test_zero_velocity_euler_reference_mean(euler_s11):
    assert printed(euler_s11["mean"]["zero_velocity"], 3) == EULER_S11_MEAN


@pytest.mark.slow
@pytest.mark.parametrize("action", sorted(MPJPE_S11_256))
def test_zero_velocity_mpjpe_reference(mpjpe_s11, action):
    assert printed(mpjpe_s11["actions"][action]["zero_velocity"], 1) == MPJPE_S11_256[action]


def test_zero_velocity_mpjpe_reference_mean(mpjpe_s11):
    assert len(mpjpe_s11["actions"]) == 14
    assert printed(mpjpe_s11["mean"]["zero_velocity"], 1) == MPJPE_S11_256_MEAN


# --- horizons and windows -------------------------------------------------------------------------------

def test_horizon_frames():
    assert HORIZONS_MS == (80, 160, 320, 400, 560, 640, 720, 1000)
    assert HORIZON_FRAMES == (1, 3, 7, 9, 13, 15, 17, 24)


def frame_numbered(length, base):
    """Rows whose every value is base + the row's index: a window's values say where it came from."""
    return np.repeat((base + np.arange(length, dtype=np.float32))[:, None], 99, axis=1)


def test_window_starts_follow_the_seeded_draws():
    lengths = (170, 190)
    sub1, sub2 = frame_numbered(lengths[0], 0), frame_numbered(lengths[1], 1000)
    history, future = protocol_windows(sub1, sub2, num_windows=8)
    assert history.shape == (8, 30, 99) and future.shape == (8, 25, 99)
    assert history.dtype == np.float32 and future.dtype == np.float32

    rng = np.random.RandomState(1234567890)
    for i in range(8):
        r = rng.randint(16, lengths[i % 2] - 150)
        base = 1000 * (i % 2)
        np.testing.assert_array_equal(history[i, :, 0], base + np.arange(r + 20, r + 50))
        np.testing.assert_array_equal(future[i, :, 0], base + np.arange(r + 50, r + 75))

    # A fresh generator per call: the same windows again, and the 256-window set starts with them.
    again, _ = protocol_windows(sub1, sub2, num_windows=8)
    np.testing.assert_array_equal(again, history)
    many, _ = protocol_windows(sub1, sub2, num_windows=256)
    assert many.shape == (256, 30, 99)
    np.testing.assert_array_equal(many[:8], history)


def test_window_lengths_are_parameters():
    history, future = protocol_windows(frame_numbered(170, 0), frame_numbered(170, 0), 2, history=50,
                                       horizon=10)
    r = np.random.RandomState(1234567890).randint(16, 20)
    np.testing.assert_array_equal(history[0, :, 0], np.arange(r, r + 50))
    np.testing.assert_array_equal(future[0, :, 0], np.arange(r + 50, r + 60))


# --- metrics --------------------------------------------------------------------------------------------

def random_rows(rng, shape):
    return rng.normal(scale=0.4, size=shape + (99,))


def test_euler_error_is_zero_for_identical_rows():
    rows = random_rows(np.random.default_rng(0), (3, 25))
    error = euler_error(rows, rows.copy())
    assert error.shape == (3, 25)
    np.testing.assert_array_equal(error, 0.0)


def test_euler_error_by_hand():
    # Ground truth: the rest pose, except joint 5 turning about x from 0.1 to 0.5 rad (column 18),
    # whose protocol Euler angles are (-a, 0, 0). The prediction is off by delta_t on that column only
    # among the kept columns, so the error of frame t is |delta_t|.
    frames = 25
    true = np.zeros((1, frames, 99))
    true[0, :, 18] = np.linspace(0.1, 0.5, frames)
    pred = true.copy()
    delta = np.linspace(-0.2, 0.3, frames)
    pred[0, :, 18] += delta
    # Differences the measure ignores: the root channels 0:6 (zeroed in both) and a joint whose
    # ground truth is constant over the window (joint 7, columns 24:27), wherever the prediction goes.
    pred[0, :, 0:6] = 1.0
    true[0, :, 24:27] = 0.3
    pred[0, :, 24:27] = np.linspace(-1.0, 1.0, frames)[:, None]
    np.testing.assert_allclose(euler_error(pred, true)[0], np.abs(delta), atol=1e-12)


def test_kept_columns_are_chosen_per_window():
    # Column 18 moves in window 0 only; the same wrong prediction counts there and not in window 1.
    frames = 25
    true = np.zeros((2, frames, 99))
    true[0, :, 18] = np.linspace(0.0, 0.4, frames)
    pred = true.copy()
    pred[:, :, 18] += 0.25
    error = euler_error(pred, true)
    np.testing.assert_allclose(error[0], 0.25, atol=1e-12)
    np.testing.assert_array_equal(error[1], 0.0)


def test_euler_error_equals_a_direct_computation():
    rng = np.random.default_rng(1)
    true, pred = random_rows(rng, (4, 25)), random_rows(rng, (4, 25))
    true[:, :, 30:33] = 0.2  # one constant joint, excluded
    expected = np.empty((4, 25))
    for i in range(4):
        # The protocol's Euler angles are minus scipy's intrinsic XYZ angles (away from gimbal lock).
        e_true = np.zeros((25, 99))
        e_pred = np.zeros((25, 99))
        e_true[:, 3:] = -Rotation.from_rotvec(true[i, :, 3:].reshape(-1, 3)).as_euler("XYZ").reshape(25, 96)
        e_pred[:, 3:] = -Rotation.from_rotvec(pred[i, :, 3:].reshape(-1, 3)).as_euler("XYZ").reshape(25, 96)
        e_true[:, 0:6] = e_pred[:, 0:6] = 0.0
        keep = np.where(np.std(e_true, axis=0) > 1e-4)[0]
        assert 30 not in keep and len(keep) == 99 - 6 - 3
        expected[i] = np.sqrt(np.sum((e_pred[:, keep] - e_true[:, keep]) ** 2, axis=1))
    np.testing.assert_allclose(euler_error(pred, true), expected, atol=1e-9)


def test_mpjpe_is_root_relative():
    rng = np.random.default_rng(2)
    true = random_rows(rng, (2, 5))
    pred = true.copy()
    pred[:, :, 0:6] = random_rows(rng, (2, 5))[:, :, 0:6]  # another global translation and rotation
    np.testing.assert_allclose(mpjpe(pred, true), 0.0, atol=1e-9)
    assert mpjpe(pred, true).shape == (2, 5)


def test_mpjpe_by_hand():
    # Rest pose vs the Neck (joint 13) turned by 90 degrees: only its descendants move, the Head (14,
    # 121.134938 mm from the neck) and the head end (15, 121.134938 + 115.002227 mm from it), each by
    # its distance from the neck * sqrt(2).
    true = np.zeros((1, 1, 99))
    pred = true.copy()
    pred[0, 0, 3 + 3 * 13 + 2] = np.pi / 2
    expected = np.sqrt(2) * (121.134938 + (121.134938 + 115.002227)) / 32
    np.testing.assert_allclose(mpjpe(pred, true), [[expected]], rtol=1e-9)


def test_zero_velocity_repeats_the_last_frame():
    history = random_rows(np.random.default_rng(3), (2, 30)).astype(np.float32)
    future = zero_velocity(history, 25)
    assert future.shape == (2, 25, 99) and future.dtype == np.float32
    np.testing.assert_array_equal(future, np.broadcast_to(history[:, -1:], (2, 25, 99)))


# --- evaluate on a synthetic root -----------------------------------------------------------------------

def write_text_rows(path, rows):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(",".join(f"{v:.6f}" for v in row) for row in rows) + "\n")


@pytest.fixture
def fake_root(tmp_path, private_cache):
    """S11 with walking (both subactions) and eating_1 only: 340 lines at 50 Hz, 170 frames at 25 Hz."""
    rng = np.random.default_rng(4)
    root = tmp_path / "h36m"
    for name in ("walking_1", "walking_2", "eating_1"):
        rows = np.cumsum(rng.normal(scale=0.02, size=(340, 99)), axis=0)  # smooth random motion
        write_text_rows(root / "S11" / f"{name}.txt", rows)
    return root


def oracle(root):
    """A `predict` that looks the truth up (30 frames, more than asked for)."""
    sub1, sub2 = (load_h36m(root / "S11" / f"walking_{s}.txt") for s in (1, 2))
    history, future = protocol_windows(sub1, sub2, num_windows=8, horizon=30)
    truth = {h.tobytes(): f for h, f in zip(history, future)}
    return lambda batch: np.stack([truth[h.tobytes()] for h in batch])


@pytest.mark.parametrize("metric", ["euler", "mpjpe"])
def test_true_predictions_score_zero_and_missing_subaction_is_skipped(fake_root, caplog, metric):
    with caplog.at_level(logging.WARNING, logger="skelcast.model.evaluation.protocol"):
        result = evaluate(oracle(fake_root), fake_root, 11, metric=metric, actions=("walking", "eating"))
    assert result["skipped"] == ["eating"]
    assert "eating" in caplog.text
    assert list(result["actions"]) == ["walking"]
    assert result["horizons_ms"] == list(HORIZONS_MS)
    walking = result["actions"]["walking"]
    assert walking["model"] == [0.0] * len(HORIZONS_MS)
    assert all(v > 0 for v in walking["zero_velocity"])
    assert result["mean"] == walking
    assert json.loads(json.dumps(result)) == result

    table = format_table(result)
    assert "walking" in table and "zero-velocity" in table and "skipped" in table and "eating" in table


def test_zero_velocity_only_and_no_action_left(fake_root):
    result = evaluate(None, fake_root, 11, actions=("walking",))
    assert result["actions"]["walking"]["model"] is None
    assert result["mean"]["model"] is None and result["mean"]["zero_velocity"] is not None
    assert "model " not in format_table(result)

    nothing = evaluate(None, fake_root, 11, actions=("eating",))
    assert nothing["actions"] == {} and nothing["skipped"] == ["eating"]
    assert nothing["mean"] == {"model": None, "zero_velocity": None}
    format_table(nothing)


def test_wrong_prediction_shape_is_an_error(fake_root):
    with pytest.raises(ValueError, match="predict must return"):
        evaluate(lambda batch: batch[:, :10], fake_root, 11, actions=("walking",))


# --- positions mode --------------------------------------------------------------------------------------

def positions_oracle(root):
    sub1, sub2 = (h36m_positions(root / "S11" / f"walking_{s}.txt") for s in (1, 2))
    history, future = protocol_windows(sub1, sub2, num_windows=POSITIONS_WINDOWS, horizon=POSITIONS_HORIZON)
    truth = {h.tobytes(): f for h, f in zip(history, future)}
    return lambda batch: np.stack([truth[h.tobytes()] for h in batch])


def test_positions_true_predictions_score_zero_beside_both_baselines(fake_root):
    result = evaluate_positions(positions_oracle(fake_root), fake_root, 11, actions=("walking", "eating"))
    assert result["skipped"] == ["eating"] and result["horizons_ms"] == [80, 160, 240, 320, 400]
    walking = result["actions"]["walking"]
    for frame in ("world", "root_relative"):
        assert walking[frame]["model"] == [0.0] * 5
        assert all(v > 0 for v in walking[frame]["zero_velocity"] + walking[frame]["constant_velocity"])
    assert result["mean"] == walking
    assert json.loads(json.dumps(result)) == result
    table = format_positions_table(result)
    assert "constant-velocity" in table and "root_relative" in table and "eating" in table


def test_position_errors_by_hand():
    true = np.zeros((1, 1, 17, 3))
    shifted = true + [0.003, 0.0, 0.004]  # every joint 5 mm off, the same way
    errors = position_errors(shifted, true)
    np.testing.assert_allclose(errors["world"], [[5.0]])
    np.testing.assert_allclose(errors["root_relative"], [[0.0]], atol=1e-12)  # a pure translation
    bent = true.copy()
    bent[..., 3, 2] = 0.017  # one joint of 17, 17 mm off
    np.testing.assert_allclose(position_errors(bent, true)["root_relative"], [[1.0]])


def test_positions_baselines_only_and_wrong_shape(fake_root):
    result = evaluate_positions(None, fake_root, 11, num_windows=4, actions=("walking",))
    assert result["mean"]["world"]["model"] is None and result["mean"]["world"]["zero_velocity"]
    assert evaluate_positions(None, fake_root, 11, actions=("eating",))["mean"]["world"]["model"] is None
    with pytest.raises(ValueError, match="predict must return"):
        evaluate_positions(lambda h: h[:, :5], fake_root, 11, num_windows=4, actions=("walking",))


@pytest.mark.slow
def test_cmu_positions_windows_are_seeded(cmu_root):
    first = evaluate_cmu_positions(None, cmu_root, num_windows=4)
    assert first == evaluate_cmu_positions(None, cmu_root, num_windows=4)
    assert "walking" in first["actions"] and first["skipped"] == []
    world = first["mean"]["world"]
    assert world["constant_velocity"][0] < world["zero_velocity"][0]  # people move: 80 ms


def test_the_joint_speed_of_the_truth_is_the_oracles_and_a_frozen_forecast_has_none(fake_root):
    from skelcast.model.evaluation.evaluate import joint_speed

    result = evaluate(oracle(fake_root), fake_root, 11, actions=("walking",))
    speed = result["speed_m_s"]["mean"]
    assert speed["model"] == pytest.approx(speed["truth"]) and speed["truth"] > 0.05  # a walk moves
    assert "mean joint speed over the 1000 ms: model" in format_table(result)
    assert "| oracle | " + f"{speed['model']:.3f} | 100% |" in markdown_tables({"oracle": result}, [])
    frozen = evaluate(lambda batch: zero_velocity(batch, 25), fake_root, 11, actions=("walking",))
    assert frozen["speed_m_s"]["mean"]["model"] == 0.0
    rows = np.zeros((1, 3, 99))
    rows[0, :, 0] = [0.0, 0.04, 0.08]  # the root moves 4 cm a frame: root-relative, no joint does
    assert joint_speed(rows[:, 0], rows[:, 1:]) == 0.0
