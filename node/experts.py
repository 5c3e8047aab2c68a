"""Never worse than doing nothing: the published forecast as an online mixture of the model and two baselines.

A model can be wrong for a sensor, a skeleton or a motion it never saw, and then a planner would be
better off holding the last pose. So the node treats the model, zero-velocity (the last observed pose
held) and constant velocity (the last observed step repeated) as experts and publishes, per forecast
step k, their exponentially weighted average (Cesa-Bianchi and Lugosi, "Prediction, Learning, and
Games", 2006, section 2.1):

    forecast[k] = sum_e w[e, k] f_e[k],    w[e, k] proportional to exp(-learning_rate * L[e, k])

where L[e, k] is expert e's discounted loss at step k: whenever step k of a published forecast can be
scored (its tick arrived with seen joints), each expert's loss there is its mean per-joint error in
metres over the seen joints, and

    L[e, k] = discount * L[e, k] + mean of those losses over the tracks scored in that call

with discount = exp(-tick / memory_s) per call that scored step k (one call per tick). Before any
scoring the weights are PRIOR (the model's 0.9): L starts at -ln(PRIOR) / learning_rate. The loss is
convex in the forecast, so the mixture's loss is at most the weighted mean of the experts' (Jensen),
and for losses in [0, B] the undiscounted rule with learning rate eta has regret at most
ln(1 / PRIOR[e]) / eta + eta T B^2 / 8 against any single expert e after T rounds (Theorem 2.2 there,
with a prior); the
discount makes that hold over the last memory_s of scoring instead of since the start, so the weights
follow a sensor whose best expert changes. The weights are shared by the node's tracks: they describe
the sensor and the kind of motion in front of it, and most people are seen for a few seconds only, so
a new person starts from what the earlier ones taught.

A joint that the window did not see at its last tick has no baseline there: those joints are the
model's at every weight. The radius the node publishes is scored on the published forecast
(node/calibration.py), so it follows the mixture.
"""

import numpy as np

from skelcast.model.runtime.rate import FRAME_NS
from skelcast.node.messages import ExpertsStatus

EXPERTS = ("model", "zero_velocity", "constant_velocity")
PRIOR = (0.9, 0.05, 0.05)  # the weights before anything was scored: the model trusted until shown otherwise


def baseline_forecasts(history: np.ndarray, model_forecast: np.ndarray) -> np.ndarray:
    """(E, N, H, 17, 3): the experts' forecasts of windows `history` (N, 30, 17, 3; NaN = unseen), the model's
    forecast (N, H, 17, 3) first. A joint unseen at the window's last tick (or, for constant velocity, at the
    one before) takes the model's forecast in the baselines."""
    horizon = model_forecast.shape[1]
    last, previous = history[:, -1:], history[:, -2:-1]
    steps = np.arange(1, horizon + 1, dtype=np.float32)[None, :, None, None]
    zero = np.broadcast_to(last, model_forecast.shape)
    constant = last + steps * (last - previous)
    zero = np.where(np.isfinite(zero), zero, model_forecast)
    constant = np.where(np.isfinite(constant), constant, model_forecast)
    return np.stack([model_forecast, zero, constant]).astype(np.float32)


class ExpertMixture:
    """Per-step weights over EXPERTS, learned online from the node's scored forecasts (module docstring)."""

    def __init__(self, horizon: int, learning_rate: float, memory_s: float):
        self.horizon, self.learning_rate, self.memory_s = horizon, learning_rate, memory_s
        self.discount = float(np.exp(-FRAME_NS / 1e9 / memory_s)) if memory_s > 0 else 1.0
        prior = -np.log(PRIOR) / learning_rate if learning_rate else np.zeros(len(EXPERTS))
        self.loss = np.repeat(prior[:, None], horizon, axis=1)  # discounted, per expert and step
        self.recent_error = np.full((len(EXPERTS) + 1, horizon), np.nan)  # metres, published last
        self.total_error = np.zeros((len(EXPERTS) + 1, horizon))  # metres summed over scored entries, published last
        self.scored = np.zeros(horizon, np.int64)

    @property
    def weights(self) -> np.ndarray:
        """(E, H): each expert's weight at each step, summing to 1 per step; the model's alone unmixed."""
        if not self.learning_rate:
            return np.eye(len(EXPERTS), 1).repeat(self.horizon, axis=1)
        logits = -self.learning_rate * (self.loss - self.loss.min(axis=0))
        w = np.exp(logits)
        return w / w.sum(axis=0)

    def combine(self, experts: np.ndarray) -> np.ndarray:
        """(N, H, 17, 3) float32: the published forecasts of the experts' (E, N, H, 17, 3)."""
        return np.einsum("ek,enkjc->nkjc", self.weights, experts).astype(np.float32)

    def score(self, steps: np.ndarray, experts: np.ndarray, published: np.ndarray, truth: np.ndarray,
              seen: np.ndarray) -> None:
        """Update from scored forecast steps of one tick: `steps` (n,), the experts' poses there (n, E, 17, 3), the
        published pose (n, 17, 3), the observed truth (n, 17, 3) and the `seen` joints (n, 17) bool."""
        scored = seen.any(axis=1)
        if not scored.any():
            return
        steps, experts, published, truth, seen = (a[scored] for a in (steps, experts, published, truth, seen))
        poses = np.concatenate([experts, published[:, None]], axis=1)  # (n, E + 1, 17, 3)
        error = np.linalg.norm(poses - truth[:, None], axis=-1)  # (n, E + 1, 17)
        per_entry = (np.where(seen[:, None], error, 0.0).sum(axis=-1) / seen.sum(axis=1)[:, None])  # (n, E + 1)
        for step in np.unique(steps):
            at = steps == step
            mean = per_entry[at].mean(axis=0)
            self.loss[:, step] = self.discount * self.loss[:, step] + mean[:-1]
            self.total_error[:, step] += per_entry[at].sum(axis=0)
            self.scored[step] += int(at.sum())
            recent = self.recent_error[:, step]
            self.recent_error[:, step] = np.where(np.isnan(recent), mean, recent + (1 - self.discount) * (mean - recent))

    def state(self) -> dict:
        """What a restarted node needs to start from these weights."""
        return {"loss": self.loss.tolist(), "recent_error": self.recent_error.tolist()}

    def load(self, state: dict) -> None:
        """Restore `state()`; ValueError naming what does not fit."""
        loss, recent = np.asarray(state["loss"], dtype=float), np.asarray(state["recent_error"], dtype=float)
        if loss.shape != self.loss.shape or recent.shape != self.recent_error.shape:
            raise ValueError(f"expert state of shape {loss.shape}, this node's is {self.loss.shape}")
        if not np.isfinite(loss).all():
            raise ValueError("expert state: a loss is not finite")
        self.loss[:], self.recent_error[:] = loss, recent

    def status(self) -> ExpertsStatus:
        return ExpertsStatus(experts=list(EXPERTS), learning_rate=float(self.learning_rate),
                             weights=self.weights.T.tolist(), recent_error_m=self.recent_error[:-1].T.tolist(),
                             published_error_m=self.recent_error[-1].tolist(), scored=self.scored.tolist())
