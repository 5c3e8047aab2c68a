"""node/checks/separation.py (`skelcast separation-check`): it measures to the volume a planner gets, the whole-body
set unless asked for the per-joint radius."""

from pathlib import Path

import numpy as np

from skelcast.model.data.recording import write_recording
from skelcast.node.checks.separation import run_separation_check
from skelcast.node.client.geometry import Robot
from skelcast.node.client.separation import RobotStop

MODEL = Path(__file__).resolve().parents[3] / "model" / "weights" / "constant_velocity_xyz.onnx"
ROBOT = Robot.of(points=[(1.0, 0.0, 1.0)])
STOP = RobotStop(reaction_time_s=0.1, stopping_time_s=0.3, stopping_distance_m=0.075, robot_speed_m_s=0.5,
                 intrusion_distance_m=0.0, sensing_uncertainty_m=0.05, robot_uncertainty_m=0.01)


def test_the_check_measures_to_the_whole_body_set_by_default_and_to_the_per_joint_radius_when_asked(demo_frames,
                                                                                                     tmp_path):
    clip = tmp_path / "first_4_s.mcap"
    write_recording(clip, [f for f in demo_frames if f.capture_time_ns < demo_frames[0].capture_time_ns + 4e9])
    whole_body = run_separation_check(MODEL, [clip], ROBOT, "point (1, 0, 1) m", STOP)
    per_joint_check = run_separation_check(MODEL, [clip], ROBOT, "point (1, 0, 1) m", STOP, radius_key="radius")
    (default,), (per_joint,) = whole_body.clips, per_joint_check.clips
    assert len(default.protective_m) == len(per_joint.protective_m) > 0  # the same forecasts, other volumes
    assert (default.human_travel_m >= per_joint.human_travel_m).all()
    assert default.human_travel_m.mean() > per_joint.human_travel_m.mean()
    np.testing.assert_array_equal(default.actual_approach_m, per_joint.actual_approach_m)  # what happened is the same
    assert str(whole_body).splitlines()[0].endswith("forecast volume: whole-body set (safety_radius, miss rate 0.001)")
    assert str(per_joint_check).splitlines()[0].endswith("forecast volume: per-joint radius")
