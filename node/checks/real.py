"""`skelcast real-check`: real depth-camera recordings replayed through the node, scored as the node scores itself.

Per folder of ../shared/data/real (the test split of model/data/real_splits.py by default), the split's
recordings are played back to back as one session of one sensor (node/checks/harness.py `session_frames`:
each recording 1 s after the previous one, its people under new track ids), stepped through `Node.step` on
every 25 Hz tick (harness.py `stepped_replay`). The node publishes its mixture of the model and the baselines
(node/experts.py) with its radius calibrated online (node/calibration.py); both score every published
forecast step against the observed truth as it arrives. This check reads their running totals every
STRETCH_S seconds and reports per stretch, after the node's first WARMUP_S seconds on the sensor:

- the mean per-joint error (over all steps) of what was published, of the model, of zero-velocity and of
  constant velocity, and published / min(model, zero-velocity), the figure "never worse than doing
  nothing" is about;
- the coverage of the published radius (all steps together), and in the first WARMUP_S seconds.

The weights and the radius scale are the node's, so a sensor's warm-up is the node's first seconds on
it, not each person's: most recorded people are in view for 2-10 s.
"""

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from skelcast.model.data.real import load_real, real_frames
from skelcast.model.data.real_splits import split_tracks
from skelcast.model.data.real_track import RealTrack
from skelcast.model.runtime.contract import SkeletonFrame
from skelcast.node.checks.harness import session_frames, stepped_replay
from skelcast.node.experts import EXPERTS
from skelcast.node.forecaster import PositionsForecaster

STRETCH_S = 10.0
WARMUP_S = 5.0
MIN_STRETCH_STEPS = 500  # forecast steps scored in a stretch for it to count: 2 s of one person seen whole


def recording_clips(tracks: Sequence[RealTrack]) -> list[list[SkeletonFrame]]:
    """One clip (list of frames in time order) per recording: the people of one file together."""
    by_file = {}
    for track in tracks:
        by_file.setdefault(track.name.split("#")[0], []).append(track)
    return [real_frames(group) for group in by_file.values()]


@dataclass(frozen=True)
class Stretch:
    start_s: float
    end_s: float
    scored: int  # forecast steps scored
    error_mm: dict  # {"published", expert...}: mean per-joint error over all steps
    coverage: float  # of the published radius, all steps

    @property
    def ratio(self) -> float:
        return self.error_mm["published"] / min(self.error_mm["model"], self.error_mm["zero_velocity"])


@dataclass(frozen=True)
class SensorReplay:
    source: str
    recordings: int
    seconds: float
    warmup_coverage: float
    stretches: list
    weights: np.ndarray  # (E, H) at the end
    scale: np.ndarray  # (H,) radius scale at the end

    @property
    def counted(self) -> list[Stretch]:
        """The stretches with at least MIN_STRETCH_STEPS scored steps (the others: a recording's last seconds,
        or a sensor that saw people for a moment only)."""
        return [s for s in self.stretches if s.scored >= MIN_STRETCH_STEPS]

    def lines(self, each_stretch: bool = False) -> list[str]:
        counted = self.counted
        out = [(f"{self.source}: {self.recordings} recordings, {self.seconds:.0f} s, {len(counted)} stretches counted "
               f"({len(self.stretches) - len(counted)} with fewer than {MIN_STRETCH_STEPS} scored steps left out); "
               f"radius coverage in the first {WARMUP_S:g} s {100 * self.warmup_coverage:.1f} %")]
        if counted:
            ratios, coverage = [s.ratio for s in counted], [s.coverage for s in counted]
            total = sum(s.scored for s in counted)
            mean = {n: sum(s.error_mm[n] * s.scored for s in counted) / total for n in ("published", *EXPERTS)}
            out.append("  mean per-joint error, mm: " + ", ".join(f"{n} {v:.1f}" for n, v in mean.items()))
            out.append(f"  published / min(model, zero-velocity) per stretch: median {np.median(ratios):.3f}, worst "
                       f"{max(ratios):.3f}; radius coverage per stretch {100 * min(coverage):.1f}-"
                       f"{100 * max(coverage):.1f} %")
        for s in self.stretches if each_stretch else ():
            errors = " ".join(f"{name} {s.error_mm[name]:.1f}" for name in ("published", *EXPERTS))
            out.append(f"  {s.start_s:5.0f}-{s.end_s:4.0f} s  {s.scored:6d} steps  mm: {errors}  "
                       f"ratio {s.ratio:.3f}  coverage {100 * s.coverage:.1f} %")
        out.append("  weights at the end, step 1 / 10: " + ", ".join(
            f"{name} {self.weights[e, 0]:.2f} / {self.weights[e, -1]:.2f}" for e, name in enumerate(EXPERTS)))
        out.append(f"  radius scale at the end, step 1 / 10: {self.scale[0]:.2f} / {self.scale[-1]:.2f}")
        return out


def _totals(node):
    experts, calibration = node.experts, node.calibration
    return (experts.total_error.sum(axis=1), int(experts.scored.sum()), int(calibration.covered.sum()),
            int(calibration.scored.sum()))


def _stretch(start_s, end_s, before, after):
    error, scored = after[0] - before[0], after[1] - before[1]
    names = (*EXPERTS, "published")
    return Stretch(start_s, end_s, scored, {n: 1000.0 * e / max(scored, 1) for n, e in zip(names, error)},
                   (after[2] - before[2]) / max(after[3] - before[3], 1))


def replay_sensor(forecaster: PositionsForecaster, source: str, clips: Sequence[Sequence[SkeletonFrame]],
                  settings: dict) -> SensorReplay:
    """A SensorReplay of one folder's clips played as one session (module docstring)."""
    frames = session_frames(clips)
    start = frames[0].capture_time_ns
    marks = [start + int(WARMUP_S * 1e9)]
    stretches, before, at_warmup = [], None, None
    node = None
    for node, tick, _ in stepped_replay(forecaster, frames, "real-check", **settings):
        if tick >= marks[-1]:
            now = _totals(node)
            if before is None:
                at_warmup = now
            else:
                stretches.append(_stretch((marks[-2] - start) / 1e9, (tick - start) / 1e9, before, now))
            before = now
            marks.append(marks[-1] + int(STRETCH_S * 1e9))
    end = _totals(node)
    seconds = (frames[-1].capture_time_ns - start) / 1e9
    if before is not None and end[1] > before[1] and seconds - (marks[-2] - start) / 1e9 >= STRETCH_S / 2:
        stretches.append(_stretch((marks[-2] - start) / 1e9, seconds, before, end))  # a last stretch of >= 5 s
    warm = at_warmup or end
    return SensorReplay(source, len(clips), seconds, warm[2] / max(warm[3], 1), stretches,
                        node.experts.weights, node.calibration.scale)


@dataclass(frozen=True)
class RealCheck:
    model: str
    root: str
    split: str
    sensors: list
    each_stretch: bool = False

    def __str__(self) -> str:
        lines = [(f"model {self.model}, real recordings {self.root} ({self.split} split), one node per folder; "
                 f"per {STRETCH_S:g}-s stretch after the first {WARMUP_S:g} s: mean per-joint error of the "
                 "published forecast and of each expert (mm, all 10 steps), published / min(model, zero-velocity), "
                 "radius coverage")]
        for sensor in self.sensors:
            lines += sensor.lines(self.each_stretch)
        counted = [s for sensor in self.sensors for s in sensor.counted]
        if counted:
            worst = max(counted, key=lambda s: s.ratio)
            covered = [s.coverage for s in counted]
            lines.append(f"all {len(counted)} stretches: worst ratio {worst.ratio:.3f}, share within 1.02 "
                         f"{np.mean([s.ratio <= 1.02 for s in counted]):.0%}; radius coverage {100 * min(covered):.1f}-"
                         f"{100 * max(covered):.1f} %, within 93-97 % in "
                         f"{np.mean([0.93 <= c <= 0.97 for c in covered]):.0%}; first {WARMUP_S:g} s: "
                         + ", ".join(f"{s.source} {100 * s.warmup_coverage:.1f} %" for s in self.sensors))
        return "\n".join(lines)


def run_real_check(model_path: str | Path, root: str | Path, split: str = "test", sources: Sequence[str] | None = None,
                   threads: int = 1, settings: dict | None = None, each_stretch: bool = False) -> RealCheck:
    """A RealCheck of the recordings under `root` (model/data/real.py), one session per folder; `settings` are Node
    keywords (e.g. expert_learning_rate) beside the defaults."""
    forecaster = PositionsForecaster(model_path, threads=threads)
    tracks = split_tracks(load_real(root, sources), split)
    sensors = [replay_sensor(forecaster, source, recording_clips(ts), settings or {})
               for source, ts in tracks.items() if ts]
    return RealCheck(str(model_path), str(root), split, sensors, each_stretch)
