"""Every published forecast scored as its steps' truth arrives, for the three things the node learns online.

Each forecast's radius is the model's for that window (model/runtime/window_radius.py: wider for a fast, noisy,
holed or short history), rescaled online to cover `radius_target_coverage` of the joints at each step
(node/calibration.py RadiusCalibration). The published forecast is the expert mixture's (node/experts.py),
weighted by each expert's scored errors. Each forecast also gets a whole-body set, `safety_radius`: the model's
radius plus 0.3 m, times one scale, the conformal quantile at `miss_rate` of recent forecasts' largest normalised
errors (node/calibration.py BodyCalibration), so that the whole person over the whole horizon lies inside it but
for that miss rate. Each track keeps its last H forecasts for the scoring (H the horizon: an older one has no step
left), and a lost track's go with it.

A track's published entry is (Person, the model's radius (H, 17) before the online scale, the experts'
forecasts (E, H, 17, 3), its BodyScore).
"""

from dataclasses import dataclass

import numpy as np

from skelcast.model.runtime.conformal import body_normaliser
from skelcast.model.runtime.rate import FRAME_NS
from skelcast.node.calibration import BodyCalibration, RadiusCalibration
from skelcast.node.experts import ExpertMixture
from skelcast.node.track_buffer import TrackBuffer


@dataclass
class BodyScore:
    """One published forecast's largest normalised error over its steps scored so far."""

    value: float = 0.0


def due_steps(buffer: TrackBuffer, tick_ns: int, forecasts, due: list) -> None:
    """Append to `due` each step of `forecasts` (a track's published entries) that falls on `tick_ns`, with what
    its track's `buffer` saw there."""
    truth = buffer.seen_at(tick_ns)
    if truth is None:  # the track restarted since
        return
    for person, model_radius, experts, body_score in forecasts:
        step = (tick_ns - person.origin_ns) // FRAME_NS - 1  # step k: origin + (k + 1) dt
        if 0 <= step < len(person.forecast):
            due.append((step, person.forecast[step], person.radius[step], model_radius[step], experts[:, step],
                        body_score, *truth))


def score_steps(due: list, calibration: RadiusCalibration, experts: ExpertMixture, body: BodyCalibration,
                horizon: int) -> None:
    """Score the `due` forecast steps against their truth: one call each to the radius calibration, the expert
    mixture and the whole-body calibration, for all tracks."""
    if not due:
        return
    steps, predicted, radius, model_radius, expert_steps, body_scores, truth, seen = zip(*due)
    steps, predicted, truth, seen = np.array(steps), np.stack(predicted), np.stack(truth), np.stack(seen)
    model_radius = np.stack(model_radius)
    calibration.score(steps, predicted, np.stack(radius), model_radius, truth, seen)
    experts.score(steps, np.stack(expert_steps), predicted, truth, seen)
    _score_bodies(steps, predicted, model_radius, truth, seen, body_scores, body, horizon)


def _score_bodies(steps, predicted, model_radius, truth, seen, body_scores, body, horizon):
    """Raise each scored forecast's BodyScore to its largest normalised error (model/runtime/conformal.py) at the
    seen joints of this step; a forecast whose last step this is hands its score to the whole-body calibration."""
    normalised = np.linalg.norm(predicted - truth, axis=-1) / body_normaliser(model_radius)
    worst = np.where(seen & np.isfinite(normalised), normalised, 0.0).max(axis=1)
    finished = []
    for step, value, body_score in zip(steps.tolist(), worst.tolist(), body_scores):
        body_score.value = max(body_score.value, value)
        if step == horizon - 1:
            finished.append(body_score.value)
    body.add(finished)
