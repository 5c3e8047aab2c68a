"""Online calibration of the published error radius: adaptive conformal inference over a rolling window.

The model gives each forecast a radius r[k, j] per step k and joint j: its per-window radius
(model/runtime/window_radius.py), which grows with the window's speed, noise, unseen joints and short history,
or, for a file without one, the 95th percentile of its validation error (`radius_m`), measured on
subject 11's mocap (the per-window radius also through a simulated camera). A live sensor is neither
(noise, a different body, a camera's misses, motion the model never saw), so the node checks its own
forecasts as the truth arrives and publishes s_k r[k, j], one scale per step, chosen as split conformal
prediction would choose it from the node's recent forecasts (Gibbs and Candes, 2021, adaptive conformal
inference):

- When step k of a forecast can be scored (its time has come and the track's tick there has seen
  joints), each seen joint gives a normalised score, its error over the model's radius r[k, j]; the
  last WINDOW scores of each step are kept.
- s_k is the conformal quantile of those scores at level 1 - alpha_k: the ceil((n + 1)(1 - alpha_k))-th
  smallest of the n kept (the largest when that rank is beyond n), so that a new score is below it with
  probability at least 1 - alpha_k were they exchangeable.
- They are not (people change, the scene changes), so alpha_k is adapted from what happened to the
  published radius: err = the fraction of the scored joints outside the radius that was published,
  and alpha_k += learning_rate * ((1 - target_coverage) - err). Gibbs and Candes show that the long-run
  miss rate of this rule approaches 1 - target_coverage whatever the data do (alpha_k is kept in
  [0, ALPHA_MAX]: at 0 the quantile is the window's largest score).

Before a step has MIN_SCORES scores its scale is START_SCALE: a node that knows nothing of its sensor
starts wide, and narrows as soon as a few forecasts were scored (within a second of the first forecast
for one track). The scale is kept in [SCALE_MIN, SCALE_MAX]: the upper bound stops a broken stream (a
swapped track id) from inflating every margin without end, the lower bound stops a stretch of easy
motion from shrinking the model's validated radius to nothing just before a hard one. The truth the node
scores against is what the sensor saw, so the radius covers the observed joints, sensor noise included.
`state()` and `load()` carry the window and alpha across a restart (`[node] state_path`).

BodyCalibration is the whole-body set's one scale: a rolling conformal quantile of forecasts' largest normalised
errors, for a planner that needs the whole person inside with a small stated miss rate.
"""

import math

import numpy as np

from skelcast.model.runtime.conformal import body_normaliser, conformal_quantile
from skelcast.node.messages import RadiusCalibrationStatus, WholeBodyStatus

SCALE_MIN, SCALE_MAX = 0.5, 10.0
START_SCALE = 3.0  # before a step was scored: wide, as a real tracker may need several times the model's radius
WINDOW = 1000  # scored joint-steps per step behind the quantile and the reported coverage
MIN_SCORES = 2 * 17  # two forecasts' joints
ALPHA_MAX = 0.5


class RadiusCalibration:
    """One scale per forecast step from the recent scored forecasts; `scaled(radius)` is what to publish now."""

    def __init__(self, horizon: int, target_coverage: float, learning_rate: float, window: int = WINDOW):
        self.target_coverage, self.learning_rate, self.window = target_coverage, learning_rate, window
        self.alpha = np.full(horizon, 1.0 - target_coverage)
        self.scores = np.zeros((horizon, window))  # ring buffers of normalised scores, per step
        self.inside = np.zeros((horizon, window), bool)  # ring buffers: was the joint inside its published radius
        self.filled = np.zeros(horizon, np.int64)  # entries ever written to each ring
        self.scored = np.zeros(horizon, np.int64)  # joint-steps since the start, per step
        self.covered = np.zeros(horizon, np.int64)
        self._scale = self._scales()

    @property
    def scale(self) -> np.ndarray:
        return self._scale

    def scaled(self, radius: np.ndarray) -> np.ndarray:
        """(..., H, 17) float32 metres: the model's radius of a forecast times the current scale of each step."""
        return (radius * self._scale[:, None]).astype(np.float32)

    def _scales(self):
        if not self.learning_rate:  # calibration off: the model's radius as it is
            return np.ones(len(self.alpha))
        scales = np.full(len(self.alpha), START_SCALE)
        for k, alpha in enumerate(self.alpha):
            n = min(self.filled[k], self.window)
            if n < MIN_SCORES:
                continue
            rank = min(math.ceil((n + 1) * (1.0 - alpha)), n)  # 1-based
            scales[k] = np.partition(self.scores[k, :n], rank - 1)[rank - 1]
        return np.clip(scales, SCALE_MIN, SCALE_MAX)

    def score(self, steps: np.ndarray, predicted: np.ndarray, radius: np.ndarray, model_radius: np.ndarray,
              truth: np.ndarray, seen: np.ndarray) -> None:
        """Score steps of published forecasts, in order: their poses `predicted` (n, 17, 3), published `radius` and
        the model's `model_radius` (n, 17) at `steps` (n,) against the observed `truth` (n, 17, 3) at the `seen`
        joints (n, 17) bool, each entry updating its step's alpha in turn (so a tick's entries of all tracks are
        one call; an entry with no joint seen scores nothing)."""
        scored = seen.any(axis=1)
        if not scored.all():
            steps, predicted, radius, model_radius, truth, seen = (
                a[scored] for a in (steps, predicted, radius, model_radius, truth, seen))
        if not len(steps):
            return
        error = np.linalg.norm(predicted - truth, axis=-1)
        inside = (error <= radius) & seen  # (n, 17); unseen: not counted
        counts, hits = seen.sum(axis=1), inside.sum(axis=1)
        target_miss = 1.0 - self.target_coverage
        alpha = self.alpha.tolist()
        for step, missed in zip(steps.tolist(), (1.0 - hits / counts).tolist()):
            alpha[step] = min(max(alpha[step] + self.learning_rate * (target_miss - missed), 0.0), ALPHA_MAX)
        self.alpha[:] = alpha
        normalised = error / np.maximum(model_radius, 1e-6)
        for step in np.unique(steps):
            at = steps == step
            self._append(step, normalised[at][seen[at]], inside[at][seen[at]])
        np.add.at(self.scored, steps, counts)
        np.add.at(self.covered, steps, hits)
        self._scale = self._scales()

    def _append(self, step, scores, inside):
        scores, inside = scores[-self.window:], inside[-self.window:]
        at = (self.filled[step] + np.arange(len(scores))) % self.window
        self.scores[step, at], self.inside[step, at] = scores, inside
        self.filled[step] += len(scores)

    def recent_coverage(self) -> np.ndarray:
        """(H,) the fraction of recently scored joint-steps inside their radius, per step; NaN before any."""
        n = np.minimum(self.filled, self.window)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.array([self.inside[k, :n[k]].sum() for k in range(len(n))]) / n

    def status(self) -> RadiusCalibrationStatus:
        return RadiusCalibrationStatus(
            target_coverage=float(self.target_coverage), scale=[float(s) for s in self._scale],
            coverage=[float(c) for c in self.recent_coverage()],
            scored=[int(n) for n in np.minimum(self.filled, self.window)])

    def state(self) -> dict:
        """What a restarted node needs to start calibrated: alpha and each step's recent scores, oldest first."""
        n = np.minimum(self.filled, self.window)
        order = [(self.filled[k] - n[k] + np.arange(n[k])) % self.window for k in range(len(n))]
        return {"alpha": self.alpha.tolist(), "scores": [self.scores[k, o].tolist() for k, o in enumerate(order)],
                "inside": [self.inside[k, o].tolist() for k, o in enumerate(order)]}

    def load(self, state: dict) -> None:
        """Restore `state()`; ValueError naming what does not fit this calibration's horizon."""
        alpha, scores, inside = (np.asarray(state[key], dtype=object) for key in ("alpha", "scores", "inside"))
        if len(alpha) != len(self.alpha) or len(scores) != len(self.alpha) or len(inside) != len(self.alpha):
            raise ValueError(f"radius calibration state for {len(alpha)} steps, the model has {len(self.alpha)}")
        self.alpha[:] = np.clip(np.asarray(state["alpha"], dtype=float), 0.0, ALPHA_MAX)
        self.filled[:] = 0
        for k in range(len(self.alpha)):
            values = np.asarray(state["scores"][k], dtype=float)
            flags = np.asarray(state["inside"][k], dtype=bool)
            if values.shape != flags.shape or not np.isfinite(values).all() or (values < 0).any():
                raise ValueError(f"radius calibration state: step {k}'s scores are not finite non-negative numbers")
            self._append(k, values, flags)
        self._scale = self._scales()


BODY_WINDOW = 20_000  # forecasts behind the whole-body quantile: 13 minutes of one person, 20 misses at 1e-3
# While too few scores give a finite quantile: wide (the shipped model's calibration scores give 2.74 at a miss rate
# of 0.001, `skelcast fit-safety`), and with no guarantee.
UNCALIBRATED_BODY_SCALE = 5.0


class BodyCalibration:
    """The whole-body set's scale from a rolling conformal quantile of forecasts' body scores (model/runtime/conformal.py).

    A published forecast's body score is its largest normalised error over the joints seen at its scored steps
    (error over the model's per-window radius r plus BODY_FLOOR_M, before the per-step scale); it is added when the
    forecast's last step is scored. The scale q is the split conformal quantile at level 1 - miss_rate of the last
    `window` body scores, starting from the model file's calibration scores (`skelcast fit-safety`) which the
    node's own push out as they come. The published `safety_radius` is q (r + BODY_FLOOR_M).

    What it guarantees: if the window's scores and the next forecast's are exchangeable, the next forecast
    has a joint at a step outside its safety radius with probability at most miss_rate. A rolling quantile
    rather than an adaptive step (RadiusCalibration): at miss rate 1e-3 a per-forecast correction of the level
    learns from one miss in a thousand forecasts, far slower than the window follows a new sensor. Overlapping
    forecasts of one track are not independent and a scene can drift faster than the window, so the guarantee
    is approximate on live data; the window is long so that its quantile rests on about
    window x miss_rate misses. Forecasts whose last step is never scored (a track lost or restarted) add
    nothing. While fewer than model/runtime/conformal.py min_scores(miss_rate) scores are held the scale is
    UNCALIBRATED_BODY_SCALE, with no guarantee.
    """

    def __init__(self, miss_rate, prior_scores=(), window=BODY_WINDOW):
        self.miss_rate, self.window = miss_rate, window
        self._ring = np.zeros(window)  # a ring buffer: a quantile of a numpy array costs a fifth of a deque's
        self._filled = 0  # entries ever written
        self._write(np.asarray(prior_scores, dtype=np.float64))
        self._prior = self._filled  # the model file's; a loaded state's and the node's own come after
        self._scale = self._quantile()

    @property
    def scores(self) -> np.ndarray:
        """(n,) the body scores held, oldest first."""
        n = min(self._filled, self.window)
        return self._ring[(self._filled - n + np.arange(n)) % self.window]

    @property
    def scale(self) -> float:
        return self._scale

    def safety_radius(self, radius: np.ndarray) -> np.ndarray:
        """(..., H, 17) float32 metres: the whole-body set of a forecast whose per-window radius is `radius`."""
        return (self._scale * body_normaliser(radius)).astype(np.float32)

    def _quantile(self):
        quantile = conformal_quantile(self._ring[:min(self._filled, self.window)], self.miss_rate)  # order is moot
        return UNCALIBRATED_BODY_SCALE if math.isinf(quantile) else quantile

    def _write(self, scores):
        scores = scores[-self.window:]
        self._ring[(self._filled + np.arange(len(scores))) % self.window] = scores
        self._filled += len(scores)

    def add(self, scores: list[float]) -> None:
        """Add finished forecasts' body scores, oldest first."""
        if len(scores):
            self._write(np.asarray(scores, dtype=np.float64))
            self._scale = self._quantile()

    def status(self) -> WholeBodyStatus:
        held = min(self._filled, self.window)
        return WholeBodyStatus(miss_rate=float(self.miss_rate), scale=float(self._scale), scores=held,
                               node_scores=min(self._filled - self._prior, held))

    def state(self) -> list[float]:
        """The scores held, oldest first, rounded up to 1e-4 (a restored quantile is never below this one)."""
        return (np.ceil(self.scores * 1e4) / 1e4).tolist()

    def load(self, scores: list[float]) -> None:
        """Add `state()` scores of a node that ran before, on top of the file's; ValueError when they are not finite
        non-negative numbers."""
        scores = np.asarray(scores, dtype=np.float64)
        if scores.ndim != 1 or not np.isfinite(scores).all() or (scores < 0).any():
            raise ValueError("body calibration state: the scores are not finite non-negative numbers")
        self.add(scores)
