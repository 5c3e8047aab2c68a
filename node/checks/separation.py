"""`skelcast separation-check`: the two ISO/TS 15066 protective distances on replayed clips, and what happened.

Each clip (a recording, or a Human3.6M / CMU text file) is replayed through Node.step on a stepped clock
(node/checks/harness.py: every 25 Hz tick, each frame 1 ms after its tick), and every forecast the node made
(a tracked person's, not a re-sent one) is assessed by node/client/separation.py against a fixed robot: the
protective distance S_p with the human's travel S_h from the forecast and at the ISO 13855 speed. As a planner
would, it measures to the forecast volume of the whole-body set (`safety_radius`, made for the packaged
config's [safety] miss_rate), or of the per-joint radius when asked (`--per-joint-radius`).

The recorded future says what the person really did. With S the distance from the robot to the body at
the forecast's origin and s_k the distance to the recorded body at origin + (k + 1) dt (the same shapes,
without a radius), for the steps k that cover T_r + T_s (node/client/separation.py response_steps; past the
horizon too), the actual approach is A = max(0, S - min_k s_k). The forecast-based S_p is violated when
A exceeds its S_h (the person came closer within the robot's response than it allowed for), the ISO 13855
one when A exceeds 1.6 m/s x (T_r + T_s). Forecasts whose recorded future ends before T_r + T_s are left out.
"""

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from skelcast.model.runtime.rate import FRAME_NS
from skelcast.node.checks.harness import load_clip, replay_forecasts
from skelcast.node.client.geometry import Robot, distance, shapes
from skelcast.node.client.separation import ISO13855_SPEED_M_S, WHOLE_BODY, RobotStop, assess, response_steps
from skelcast.node.config import node_settings
from skelcast.node.forecaster import PositionsForecaster

SOURCE = "separation-check"  # the replayed node's messages' source


@dataclass(frozen=True)
class ClipCheck:
    """One clip's forecasts: the protective distance and travel from the forecast, the actual approach (metres)."""

    clip: str
    protective_m: np.ndarray  # (N,) S_p with S_h from the forecast
    human_travel_m: np.ndarray  # (N,) S_h from the forecast
    actual_approach_m: np.ndarray  # (N,) A


def check_clip(forecaster: PositionsForecaster, clip: str | Path, robot: Robot, robot_stop: RobotStop,
               radius_key: str = WHOLE_BODY) -> ClipCheck:
    """The ClipCheck of one clip against `robot` stopping as `robot_stop`, the forecast volumes from `radius_key`."""
    frames = load_clip(clip)
    recorded = {(f.track_id, f.capture_time_ns): f.positions for f in frames if f.capture_time_ns % FRAME_NS == 0}
    poses = np.stack(list(recorded.values()))
    body_m = dict(zip(recorded, distance(shapes(poses, np.zeros(poses.shape[:2])), robot).per_step))
    rows = []
    for dt_s, person in replay_forecasts(forecaster, frames, SOURCE):
        steps = response_steps(robot_stop.response_s, dt_s)
        future = [(person["track_id"], person["origin_ns"] + (k + 1) * round(dt_s * 1e9)) for k in range(steps)]
        if not all(key in body_m for key in future):
            continue  # the recording ends (or the track has a hole) before the robot would stand still
        separation = assess(person, robot, robot_stop, dt_s, radius_key)
        actual = max(0.0, separation.current_distance_m - min(body_m[key] for key in future))
        rows.append((separation.protective_distance_m, separation.human_travel_m, actual))
    return ClipCheck(Path(clip).name, *(np.array(column, float) for column in (zip(*rows) if rows else ((),) * 3)))


@dataclass(frozen=True)
class SeparationCheck:
    """Clips replayed against one robot; str() is the report."""

    model: str
    robot: str  # how the robot was given, for the report
    volume: str  # which radius the forecast volumes were built from, for the report
    robot_stop: RobotStop
    clips: list  # [ClipCheck]

    def summary(self, label: str, checks: Sequence[ClipCheck]) -> str:
        """One line: the forecasts of `checks` together."""
        protective, travel, actual = (np.concatenate([getattr(c, f) for c in checks])
                                      for f in ("protective_m", "human_travel_m", "actual_approach_m"))
        if not len(protective):
            return f"{label}: no forecast with its recorded future"
        iso_travel = self.robot_stop.iso13855_travel()
        iso = self.robot_stop.protective_distance(iso_travel)
        over, over_iso, count = int((actual > travel).sum()), int((actual > iso_travel).sum()), len(protective)
        excess = max(0.0, float((actual - travel).max()))
        return (f"{label}: {count} forecasts; S_p from the forecast mean {protective.mean():.3f} m, 5th percentile "
                f"{np.percentile(protective, 5):.3f} m, 95th {np.percentile(protective, 95):.3f} m, max "
                f"{protective.max():.3f} m (the mean {iso - protective.mean():.3f} m under ISO 13855's, above it in "
                f"{int((protective > iso).sum())}); the person came closer than S_h allowed for in "
                f"{over} ({100 * over / count:.2f} %, by up to {excess:.3f} m), than ISO 13855's in {over_iso} "
                f"({100 * over_iso / count:.2f} %); actual approach mean {actual.mean():.3f} m, 95th "
                f"{np.percentile(actual, 95):.3f} m, max {actual.max():.3f} m")

    def __str__(self) -> str:
        stop = self.robot_stop
        iso = stop.protective_distance(stop.iso13855_travel())
        lines = [f"model {self.model}; robot {self.robot}; forecast volume: {self.volume}",
                 (f"T_r {stop.reaction_time_s:g} s, T_s {stop.stopping_time_s:g} s, S_s "
                  f"{stop.stopping_distance_m:g} m, v_r {stop.robot_speed_m_s:g} m/s, C "
                  f"{stop.intrusion_distance_m:g} m, Z_d {stop.sensing_uncertainty_m:g} m, Z_r "
                  f"{stop.robot_uncertainty_m:g} m; ISO 13855: S_h "
                  f"{ISO13855_SPEED_M_S:g} m/s x {stop.response_s:g} s = {stop.iso13855_travel():.3f} m, "
                  f"S_p {iso:.3f} m")]
        lines += [self.summary(c.clip, [c]) for c in self.clips]
        lines.append(self.summary("all", self.clips))
        return "\n".join(lines)


def run_separation_check(model_path: str | Path, clips: Sequence[str | Path], robot: Robot, robot_text: str,
                         robot_stop: RobotStop, threads: int = 1, radius_key: str = WHOLE_BODY) -> SeparationCheck:
    """A SeparationCheck of `clips` through the node with the model at `model_path`, the forecast volumes from
    `radius_key`."""
    forecaster = PositionsForecaster(model_path, threads=threads)
    volume = (f"whole-body set (safety_radius, miss rate {node_settings()[1].miss_rate:g})" if radius_key == WHOLE_BODY
              else "per-joint radius")
    return SeparationCheck(str(model_path), robot_text, volume, robot_stop,
                           [check_clip(forecaster, clip, robot, robot_stop, radius_key) for clip in clips])
