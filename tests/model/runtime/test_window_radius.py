"""Per-window radii (model/runtime/window_radius.py): the features, the fit's coverage, the metadata (the node's use is in
test_node.py)."""

import json
from pathlib import Path

import numpy as np
import pytest

from skelcast.model.runtime.contract import Contract, ModelFileError
from skelcast.model.runtime.onnx_forecaster import OnnxForecaster
from skelcast.model.runtime.window_radius import FEATURES, SPEED_FLOOR, WindowRadius, window_features
from skelcast.node.forecaster import PositionsForecaster

SPEED, ROUGHNESS, UNSEEN, SHORT = (FEATURES.index(n) for n in ("joint_speed", "roughness", "unseen_share",
                                                               "short_history"))


def moving_windows(speeds, count=30):
    """(len(speeds), count, 17, 3): every joint moving along x at the window's speed (m/s), 25 Hz."""
    t = np.arange(count) / 25.0
    windows = np.zeros((len(speeds), count, 17, 3))
    windows[..., 0] = np.asarray(speeds)[:, None, None] * t[None, :, None]
    windows[..., 2] = np.linspace(0.1, 1.6, 17)
    return windows


def test_the_features_read_speed_unseen_joints_and_short_histories():
    windows = moving_windows([0.0, 1.0, 2.0])
    features = window_features(windows)
    np.testing.assert_allclose(np.exp(features[:, :, SPEED]) - SPEED_FLOOR, [[0.0] * 17, [1.0] * 17, [2.0] * 17],
                               atol=1e-9)
    assert (features[:, :, UNSEEN] == 0).all() and (features[:, :, SHORT] == 0).all()
    holed = windows.copy()
    holed[1, :20] = np.nan  # a new track: 10 of 30 ticks seen
    holed[1, -1, :5] = np.nan  # and 5 joints missing in the newest tick
    features = window_features(holed)
    assert features[1, 0, SHORT] == pytest.approx(20 / 30) and features[1, 0, UNSEEN] == pytest.approx(5 / 170)
    np.testing.assert_allclose(np.exp(features[1, :, SPEED]) - SPEED_FLOOR, 1.0, atol=1e-9)
    nothing = np.full((1, 30, 17, 3), np.nan)
    assert np.isfinite(window_features(nothing)).all()  # unseen everywhere: defined, not NaN


def test_noise_raises_the_roughness():
    windows = moving_windows([1.0, 1.0])
    windows[1] += np.random.default_rng(0).normal(0, 0.03, windows[1].shape)
    features = window_features(windows)
    assert features[1, 0, ROUGHNESS] > features[0, 0, ROUGHNESS] + 2


def synthetic(n, rng):
    """Windows at random speeds v and errors whose spread grows with it as the model says a radius does, by a
    power law: error = 0.05 (v + SPEED_FLOOR)^0.6 x (k + 1) / 10 x |z| at step k, z a standard normal 3-vector."""
    speeds = rng.uniform(0.0, 3.0, n)
    histories = moving_windows(speeds)
    spread = 0.05 * (speeds + SPEED_FLOOR)[:, None, None] ** 0.6 * np.arange(1, 11)[None, :, None] / 10
    errors = spread * np.linalg.norm(rng.standard_normal((n, 10, 17, 3)), axis=-1)
    return histories, errors, speeds


def test_a_fitted_radius_covers_95_percent_of_new_windows_fast_and_slow():
    rng = np.random.default_rng(1)
    histories, errors, _ = synthetic(2000, rng)
    window_radius = WindowRadius.fit(histories, errors)
    histories, errors, speeds = synthetic(2000, rng)
    radius = window_radius(histories)
    table = np.percentile(errors, 95, axis=0)  # one radius for every window, as before
    for chosen in (speeds < 0.5, speeds > 2.5):
        assert 0.93 <= (errors[chosen] <= radius[chosen]).mean() <= 0.97
    assert (errors[speeds > 2.5] <= table).mean() < 0.9  # the table is too narrow for the fast ...
    assert (errors[speeds < 0.5] <= table).mean() > 0.99  # ... and too wide for the slow
    assert radius[speeds < 0.5].mean() < 0.5 * table.mean()


def test_the_radius_model_survives_metadata_and_a_broken_one_is_named():
    rng = np.random.default_rng(2)
    histories, errors, _ = synthetic(300, rng)
    window_radius = WindowRadius.fit(histories, errors)
    contract = Contract("positions", 10, radius_m=np.full((10, 17), 0.1), window_radius=window_radius)
    read = Contract.read(contract.metadata(), "m.onnx").window_radius
    np.testing.assert_allclose(read(histories[:5]), window_radius(histories[:5]), rtol=1e-3)
    broken = contract.metadata() | {"window_radius": json.dumps({"features": list(FEATURES), "bias": [[0.0]]})}
    with pytest.raises(ModelFileError, match=r"m.onnx: metadata window_radius is unusable \(bias is \(1, 1\)"):
        Contract.read(broken, "m.onnx")


@pytest.mark.slow
def test_fit_radius_writes_a_radius_model_the_node_uses(tmp_path, h36m_root, capsys):
    from skelcast.node.cli import main

    model = tmp_path / "cv.onnx"
    model.write_bytes((Path(__file__).resolve().parents[3] / "model" / "weights" / "constant_velocity_xyz.onnx")
                      .read_bytes())
    assert PositionsForecaster(model).window_radius is None
    assert main(["fit-radius", "--model", str(model), "--h36m-root", str(h36m_root), "--threads", "1",
                 "--json", str(tmp_path / "checks.json")]) == 0
    printed = capsys.readouterr().out
    assert "S11 subaction 2          clean" in printed and f"into {model}" in printed
    forecaster = PositionsForecaster(model)
    checks = json.loads((tmp_path / "checks.json").read_text())["S11 subaction 2"]
    assert 0.85 < checks["clean"]["coverage"] < 1.0 and checks["clean"]["windows"] > 500
    windows = moving_windows([0.0, 2.0]).astype(np.float32)
    radius = forecaster.window_radius(windows)
    assert (radius[1] > radius[0]).all()  # faster, wider


@pytest.mark.parametrize("share_unseen", [0.0, 0.3, 0.9, 1.0])
def test_nan_median_is_numpys_bit_for_bit(share_unseen):
    import warnings

    from skelcast.model.runtime.window_radius import nan_median

    rng = np.random.default_rng(1)
    for shape, axis in (((64, 5, 17), 1), ((2, 136), 1), ((3, 4), 0)):
        values = rng.normal(size=shape)
        values[rng.random(shape) < share_unseen] = np.nan
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # numpy warns of all-NaN slices
            np.testing.assert_array_equal(nan_median(values, axis), np.nanmedian(values, axis=axis))


@pytest.mark.slow
def test_fit_radius_with_real_recordings_fits_on_their_train_split_and_covers_their_test_split(
        tmp_path, h36m_root, real_root, capsys):
    from skelcast.node.cli import main

    model = tmp_path / "cv.onnx"
    model.write_bytes((Path(__file__).resolve().parents[3] / "model" / "weights" / "constant_velocity_xyz.onnx")
                      .read_bytes())
    assert main(["fit-radius", "--model", str(model), "--h36m-root", str(h36m_root), "--real", str(real_root),
                 "--threads", "1", "--json", str(tmp_path / "checks.json")]) == 0
    assert "of the real recordings' train split" in capsys.readouterr().out
    real = json.loads((tmp_path / "checks.json").read_text())["real recordings, test split"]["as recorded"]
    assert real["windows"] > 1000 and 0.85 < real["coverage"] < 1.0
    assert "real depth-camera recordings' train split" in OnnxForecaster(model).metadata["window_radius_definition"]
