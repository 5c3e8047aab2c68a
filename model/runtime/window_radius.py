"""Per-window error radii: a radius that grows with what makes a window hard to forecast.

The model's table `radius_m` (model/evaluation/radius.py) is one 95th percentile per step and joint over all of
subject 11: too wide for a person standing still, too narrow for one running behind a noisy camera. A
`WindowRadius` scales it by what the observed window shows, with features read from the history alone
(NaN = unseen), per window n and joint j:

- `joint_speed`: the joint's median speed over the last 5 tick pairs seen (m/s); a fast joint can go
  further off in 400 ms;
- `body_speed`: the mean of the joints' speeds;
- `roughness`: the median second difference over the last 10 ticks (m/s^2): sensor noise and sudden
  moves both show there, and both make the start of a forecast uncertain;
- `unseen_share`: the share of joint-ticks not seen over the last 10 ticks (dropouts, imputed joints);
- `short_history`: the share of the 30 ticks with nothing seen (a new or restarted track).

Speeds and roughness enter as logs (a radius scales with them by a power law), the shares as they are:

    log r[n, k, j] = bias[k, j] + sum_f weight[k, f] * feature[n, j, f]

`fit` takes the least-squares line through log(error) against the features, per step (the conditional
median of the error up to a constant), then moves each bias by the 95th percentile of the errors divided
by the line's value, so that the radius covers 95 % of the fitting windows' errors at each step and joint
(normalized split-conformal radii, Papadopoulos et al. 2002, Lei et al. 2018). Features outside the range
they had in the fit are clipped to it: the fit says nothing beyond it, and the node's online scale
(node/calibration.py) takes care of what the windows never showed. Numpy only.
"""

import json
from dataclasses import dataclass

import numpy as np

from skelcast.model.runtime.rate import FPS

FEATURES = ("joint_speed", "body_speed", "roughness", "unseen_share", "short_history")
SPEED_FLOOR = 0.05  # m/s: below it a joint is still, whatever the noise says
ROUGHNESS_FLOOR = 0.5  # m/s^2
ROUGHNESS_UNKNOWN = 20.0  # m/s^2, for a window with no three consecutive ticks seen: treated as noisy
SPEED_TICKS, ROUGHNESS_TICKS, UNSEEN_TICKS = 5, 10, 10


def nan_median(values, axis):
    """np.nanmedian along `axis` (NaN where all are NaN), by one sort: NaN sort last. numpy's own takes its
    masked-array path for arrays this small, about 1 ms per call: most of the node's own time at one track."""
    ordered = np.sort(np.moveaxis(values, axis, -1), axis=-1)
    rows = ordered.reshape(-1, ordered.shape[-1])
    count = np.isfinite(rows).sum(axis=-1)
    row = np.arange(len(rows))
    median = (rows[row, np.maximum(count - 1, 0) // 2] + rows[row, count // 2]) / 2
    return np.where(count > 0, median, np.nan).reshape(ordered.shape[:-1])


def _norm(vectors):
    """np.linalg.norm over the last axis, by its own formula, without its checks (the node calls this per tick)."""
    return np.sqrt(np.add.reduce(vectors * vectors, axis=-1))


def window_features(history):
    """(n, 17, len(FEATURES)) float64 of histories (n, 30, 17, 3) metres, NaN where unseen."""
    history = np.asarray(history, dtype=np.float64)
    seen = np.isfinite(history).all(axis=-1)  # (n, 30, 17)
    features = np.empty((len(history), history.shape[2], len(FEATURES)))
    with np.errstate(all="ignore"):  # NaN where nothing was seen: filled below
        recent = history[:, -ROUGHNESS_TICKS:]
        joint_speed = nan_median(_norm(recent[:, -SPEED_TICKS:] - recent[:, -SPEED_TICKS - 1:-1]) * FPS, axis=1)
        speeds = ~np.isnan(joint_speed)  # (n, 17)
        body_speed = np.where(speeds, joint_speed, 0.0).sum(axis=1) / speeds.sum(axis=1)
        second = _norm(recent[:, 2:] - 2 * recent[:, 1:-1] + recent[:, :-2]) * FPS**2
        roughness = nan_median(second.reshape(len(history), -1), axis=1)
    body_speed = np.nan_to_num(body_speed, nan=0.0)
    joint_speed = np.where(np.isnan(joint_speed), body_speed[:, None], joint_speed)  # unseen: moves with the body
    features[..., 0] = np.log(joint_speed + SPEED_FLOOR)
    features[..., 1] = np.log(body_speed + SPEED_FLOOR)[:, None]
    features[..., 2] = np.log(np.nan_to_num(roughness, nan=ROUGHNESS_UNKNOWN) + ROUGHNESS_FLOOR)[:, None]
    features[..., 3] = 1.0 - seen[:, -UNSEEN_TICKS:].mean(axis=(1, 2))[:, None]
    features[..., 4] = 1.0 - seen.any(axis=-1).mean(axis=1)[:, None]
    return features


@dataclass(frozen=True)
class WindowRadius:
    """log radius = bias[k, j] + weight[k] . features (the module docstring), features clipped to [low, high]."""

    bias: np.ndarray  # (H, 17)
    weight: np.ndarray  # (H, len(FEATURES))
    low: np.ndarray  # (len(FEATURES),)
    high: np.ndarray
    percentile: float

    def __call__(self, history):
        """(n, H, 17) float32 metres: the radius of each window's forecast, per step and joint."""
        features = np.clip(window_features(history), self.low, self.high)
        return np.exp(self.bias + np.einsum("njf,kf->nkj", features, self.weight)).astype(np.float32)

    @classmethod
    def fit(cls, histories, errors, percentile=95.0):
        """Fitted to histories (n, 30, 17, 3) and their forecasts' errors (n, H, 17) metres."""
        features = window_features(histories)
        n, horizon, joints = errors.shape
        design = np.concatenate([features.reshape(n * joints, -1), np.tile(np.eye(joints), (n, 1))], axis=1)
        weight, bias = np.zeros((horizon, len(FEATURES))), np.zeros((horizon, joints))
        for k in range(horizon):
            log_error = np.log(errors[:, k] + 1e-3).reshape(-1)  # 1 mm: an exact forecast is no -inf
            coefficients = np.linalg.lstsq(design, log_error, rcond=None)[0]
            weight[k], bias[k] = coefficients[:len(FEATURES)], coefficients[len(FEATURES):]
        line = np.exp(bias + np.einsum("njf,kf->nkj", features, weight))
        bias += np.log(np.percentile(errors / line, percentile, axis=0))
        return cls(bias, weight, features.min(axis=(0, 1)), features.max(axis=(0, 1)), percentile)

    def to_json(self):
        return json.dumps({"features": list(FEATURES), "percentile": self.percentile,
                           "bias": self.bias.round(5).tolist(), "weight": self.weight.round(5).tolist(),
                           "low": self.low.round(5).tolist(), "high": self.high.round(5).tolist()})

    @classmethod
    def from_json(cls, text, horizon, joints):
        """The radius model of a model file's metadata; ValueError says what is wrong with it."""
        entries = json.loads(text)
        if entries.get("features") != list(FEATURES):
            raise ValueError(f"features {entries.get('features')}, expected {list(FEATURES)}")
        shapes = {"bias": (horizon, joints), "weight": (horizon, len(FEATURES)), "low": (len(FEATURES),),
                  "high": (len(FEATURES),)}
        arrays = {}
        for key, shape in shapes.items():
            arrays[key] = np.asarray(entries.get(key), dtype=np.float64)
            if arrays[key].shape != shape or not np.isfinite(arrays[key]).all():
                raise ValueError(f"{key} is {arrays[key].shape}, expected {shape} finite numbers")
        return cls(percentile=float(entries["percentile"]), **arrays)
