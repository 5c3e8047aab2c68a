"""Online calibration of the published error radius: adaptive conformal inference (Gibbs and Candes, 2021).

The model gives each forecast a radius r[k, j] per step k and joint j: its per-window radius
(model/window_radius.py), which grows with the window's speed, noise, unseen joints and short history,
or, for a file without one, the 95th percentile of its validation error (`radius_m`), measured on
subject 11's mocap (the per-window radius also through a simulated camera). A live sensor is neither
(noise, a different body, a camera's misses, motion the model never saw), so the node checks its own forecasts as the truth arrives and
rescales: the published radius is s_k r[k, j], one scale per step. When step k of a forecast can be
scored (its time has come and the track's tick there has seen joints), err is the fraction of those
joints whose error exceeds the radius that was published for them, and

    log s_k += learning_rate * (err - (1 - target_coverage))

so s_k grows while more than 5 % of joints fall outside, and shrinks while fewer do. Gibbs and Candes
show that the long-run miss rate of such an update approaches the target whatever the data do,
without any assumption about them. The scale is kept in [SCALE_MIN, SCALE_MAX]: the upper bound stops a
broken stream (a swapped track id) from inflating every margin without end, the lower bound stops a
stretch of easy motion from shrinking the model's validated radius to nothing just before a hard one.
The truth the node scores against is what the sensor saw, so the radius covers the observed joints,
sensor noise included.

Why the default learning rate, 0.03: one track scores each step 25 times a second. While a radius is
far too small nearly every joint misses and each update raises log s_k by up to 0.03 (0.0285), less as
the misses thin out near the right scale: on a stream whose error is 3x the model's radius the scale is
within 10 % of 3 after about 5 s of forecasts and the realised coverage within 93-97 % after about 10 s
(tests/test_node.py; faster with more tracks). The way down is 20 times slower (-0.0015 per update while
every joint is inside: a radius twice too large halves in about 18 s), which errs on the safe side, and
once the scale fits it jitters by a few per cent. A larger rate adapts faster but jitters more.
"""

from collections import deque
from itertools import compress

import numpy as np

from skelcast.node.messages import RadiusCalibrationStatus

SCALE_MIN, SCALE_MAX = 0.5, 10.0
COVERAGE_WINDOW = 1000  # scored joint-steps per step behind the reported coverage


class RadiusCalibration:
    """One scale per forecast step, adapted from scored forecasts; `scaled(radius)` is what to publish now."""

    def __init__(self, horizon, target_coverage=0.95, learning_rate=0.03):
        self.target_coverage, self.learning_rate = target_coverage, learning_rate
        self.log_scale = np.zeros(horizon)
        self.recent = [deque(maxlen=COVERAGE_WINDOW) for _ in range(horizon)]  # per step: joint covered or not
        self.scored = np.zeros(horizon, np.int64)  # joint-steps since the start, per step
        self.covered = np.zeros(horizon, np.int64)

    @property
    def scale(self):
        return np.exp(self.log_scale)

    def scaled(self, radius):
        """(..., H, 17) float32 metres: the model's radius of a forecast times the current scale of each step."""
        return (radius * self.scale[:, None]).astype(np.float32)

    def score(self, steps, predicted, radius, truth, seen):
        """Score steps of published forecasts, in order: their poses `predicted` (n, 17, 3) and `radius` (n, 17) at
        `steps` (n,) against the observed `truth` (n, 17, 3) at the `seen` joints (n, 17) bool, each entry updating
        its step's scale in turn (so a tick's entries of all tracks are one call; an entry with no joint seen
        scores nothing)."""
        scored = seen.any(axis=1)
        if not scored.all():
            steps, predicted, radius, truth, seen = (a[scored] for a in (steps, predicted, radius, truth, seen))
        if not len(steps):
            return
        inside = (np.linalg.norm(predicted - truth, axis=-1) <= radius) & seen  # (n, 17); unseen: not counted
        counts, hits = seen.sum(axis=1), inside.sum(axis=1)
        miss_rate = 1.0 - hits / counts
        low, high, target_miss = np.log(SCALE_MIN), np.log(SCALE_MAX), 1.0 - self.target_coverage
        log_scale = self.log_scale.tolist()
        for step, missed, row, joints in zip(steps.tolist(), miss_rate.tolist(), inside.tolist(), seen.tolist()):
            log_scale[step] = min(max(log_scale[step] + self.learning_rate * (missed - target_miss), low), high)
            self.recent[step].extend(compress(row, joints))  # the seen joints' hits
        self.log_scale[:] = log_scale
        np.add.at(self.scored, steps, counts)
        np.add.at(self.covered, steps, hits)

    def recent_coverage(self):
        """(H,) the fraction of recently scored joint-steps inside their radius, per step; NaN before any."""
        return np.array([np.mean(r) if r else np.nan for r in self.recent])

    def status(self):
        return RadiusCalibrationStatus(
            target_coverage=float(self.target_coverage), scale=[float(s) for s in self.scale],
            coverage=[float(c) for c in self.recent_coverage()], scored=[len(r) for r in self.recent])
