"""node/client/separation.py (`skelcast separation`, subscribed to a running node) and node/checks/separation.py
(`skelcast separation-check`, clips replayed through the node)."""

import itertools
import json
import threading
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import STOP

from skelcast.model.data.recording import write_recording
from skelcast.model.runtime.rate import FRAME_NS
from skelcast.node.checks.separation import check_clip
from skelcast.node.checks.separation_picture import render_scene
from skelcast.node.cli import main
from skelcast.node.client.geometry import Robot
from skelcast.node.client.separation import (
    ISO13855_SPEED_M_S,
    RobotStop,
    assess,
    forecast_travel,
    robot_geometry,
    watch,
)
from skelcast.node.config import ConfigError, load_config
from skelcast.node.forecaster import PositionsForecaster
from skelcast.node.messages import Forecast, Person, wire_map
from skelcast.node.transport import Publisher

REPO = Path(__file__).resolve().parents[3]
CONSTANT_VELOCITY = REPO / "model" / "weights" / "constant_velocity_xyz.onnx"
FAR_AHEAD = Robot.of(points=[(100.0, 0.0, 1.0)])  # far along +x: moving in x changes its distance by as much


def test_protective_distance_is_the_sum_of_iso_ts_15066_terms():
    # S_h + v_r T_r + S_s + C + Z_d + Z_r
    assert STOP.protective_distance(0.3) == pytest.approx(0.3 + 0.5 * 0.1 + 0.075 + 0.02 + 0.05 + 0.01)
    assert STOP.iso13855_travel() == pytest.approx(ISO13855_SPEED_M_S * 0.4) and ISO13855_SPEED_M_S == 1.6


def test_the_separation_config_section_is_range_checked(shipped_config):
    assert RobotStop(**vars(load_config(shipped_config()).separation)).response_s == pytest.approx(0.4)
    with pytest.raises(ConfigError, match=r"\[separation\] reaction_time_s must be 0.0 to 2.0, got -0.1"):
        load_config(shipped_config({"separation.reaction_time_s": -0.1}))


def test_forecast_travel_covers_the_response_time_and_goes_on_at_the_iso_speed_past_the_horizon():
    per_step = np.array([1.9, 1.8, 1.9, 2.0, 1.5])  # distances at 40, 80, ..., 200 ms; now 2.0 m
    assert forecast_travel(2.0, per_step, 0.12, 0.04) == pytest.approx(0.2)  # 3 steps: the least is 1.8
    assert forecast_travel(2.0, per_step, 0.01, 0.04) == pytest.approx(0.1)  # shorter than a step: the first
    assert forecast_travel(2.0, per_step, 0.2, 0.04) == pytest.approx(0.5)
    assert forecast_travel(2.0, per_step, 0.5, 0.04) == pytest.approx(0.5 + 1.6 * 0.3)  # 0.3 s past the horizon
    assert forecast_travel(1.0, per_step, 0.2, 0.04) == 0.0  # receding: no travel toward the robot


def moving_person(pose, speed_m_s, radius_m=0.0, safety_radius_m=0.0, steps=10):
    """A person map whose forecast moves `pose` along +x at `speed_m_s`, every joint's radius `radius_m` and its
    whole-body set `safety_radius_m`."""
    ahead = (np.arange(1, steps + 1) * FRAME_NS / 1e9 * speed_m_s)[:, None, None] * np.array([1.0, 0, 0])
    return wire_map(Person(track_id=7, state="tracked", last_seen_ns=FRAME_NS, observed=pose,
                           confidence=np.ones(17, np.float32), imputed=np.zeros(17, bool),
                           forecast=(pose + ahead).astype(np.float32),
                           radius=np.full((steps, 17), radius_m, np.float32), origin_ns=FRAME_NS,
                           safety_radius=np.full((steps, 17), safety_radius_m, np.float32)))


def test_a_person_forecast_to_walk_at_the_robot_travels_speed_times_response_plus_the_radius(demo_frames):
    pose = demo_frames[0].positions
    person = moving_person(pose, 1.0, radius_m=0.05, safety_radius_m=0.15)
    walking = assess(person, FAR_AHEAD, STOP, 0.04)  # the whole-body set
    assert walking.human_travel_m == pytest.approx(1.0 * 0.4 + 0.15, abs=1e-3)
    assert walking.min_distance_step == 9 and walking.min_distance_m == pytest.approx(
        walking.current_distance_m - 0.55, abs=1e-3)
    assert assess(person, FAR_AHEAD, STOP, 0.04, "radius").human_travel_m == pytest.approx(1.0 * 0.4 + 0.05, abs=1e-3)
    assert walking.protective_distance_m == pytest.approx(STOP.protective_distance(walking.human_travel_m))
    assert walking.protective_distance_iso13855_m == pytest.approx(STOP.protective_distance(0.64))
    assert walking.valid_until_ns == FRAME_NS * 11 and not walking.stop
    leaving = assess(moving_person(pose, -1.0), FAR_AHEAD, STOP, 0.04)
    assert leaving.human_travel_m == 0.0 and leaving.min_distance_step == 0


def test_robot_geometry_takes_points_and_links_and_refuses_anything_else():
    robot, text = robot_geometry([1, 0, 1, 2, 0, 1], [[0, 0, 0, 0, 0, 1, 0.1]])
    assert robot.capsules.radius.tolist() == [0, 0, 0.1] and "link (0, 0, 0)-(0, 0, 1) m radius 0.1 m" in text
    for points, links in (([1, 0], None), (None, None), ([1, 0, 1], [[0, 0, 0, 0, 0, 1, -1]])):
        with pytest.raises(ValueError):
            robot_geometry(points, links)


def straight_walk(demo_frames, speed_m_s, count=60):
    """Frames of the demo clip's first pose carried along +x at `speed_m_s`, 25 Hz."""
    pose = demo_frames[0].positions
    return [replace(demo_frames[0], capture_time_ns=i * FRAME_NS,
                    positions=(pose + [i * FRAME_NS / 1e9 * speed_m_s, 0, 0]).astype(np.float32))
            for i in range(count)]


def test_a_constant_velocity_approach_violates_only_the_iso_speed_when_faster(demo_frames, tmp_path):
    forecaster = PositionsForecaster(CONSTANT_VELOCITY)
    for speed, iso_violated in ((1.0, False), (2.5, True)):
        clip = tmp_path / f"walk_{speed}.mcap"
        write_recording(clip, straight_walk(demo_frames, speed))
        check = check_clip(forecaster, clip, FAR_AHEAD, STOP)
        # forecasts from the 30th frame on, each with 10 recorded frames after it
        assert len(check.protective_m) == 60 - 29 - 10
        np.testing.assert_allclose(check.actual_approach_m, speed * 0.4, atol=1e-3)
        assert (check.actual_approach_m <= check.human_travel_m).all()  # the forecast knew
        assert ((check.actual_approach_m > STOP.iso13855_travel()).all() if iso_violated
                else (check.actual_approach_m < STOP.iso13855_travel()).all())


@pytest.mark.slow
def test_the_scene_picture_is_drawn(demo_frames, tmp_path):
    person = moving_person(demo_frames[0].positions, 1.0, radius_m=0.05)
    robot = Robot.of(points=[(1.5, 0.0, 1.0)], links=[((1.5, 0.0, 1.0), (1.2, 0.5, 1.2), 0.05)])
    separation = render_scene(person, robot, STOP, 0.04, tmp_path / "scene.png")
    assert (tmp_path / "scene.png").stat().st_size > 10_000 and separation.track_id == 7


@pytest.mark.slow
def test_separation_check_command_prints_both_protective_distances(demo_frames, tmp_path, capsys):
    clip = tmp_path / "walk.mcap"
    write_recording(clip, straight_walk(demo_frames, 2.5))
    assert main(["separation-check", "--model", str(CONSTANT_VELOCITY), "--clips", str(clip), "--robot", "100", "0",
                 "1", "--picture", str(tmp_path / "scene.png"), "--picture-at", "1.5"]) == 0
    out = capsys.readouterr().out
    assert "ISO 13855: S_h 1.6 m/s x 0.4 s = 0.640 m, S_p 0.825 m" in out  # the shipped [separation]
    assert "walk.mcap: 21 forecasts" in out and "allowed for in 0 (0.00 %, by up to 0.000 m), than ISO 13855's in 21 " \
        "(100.00 %)" in out
    assert (tmp_path / "scene.png").is_file()


@contextmanager
def forecasts_only(person):
    """A sender of forecasts of `person` every 10 ms and nothing else (no meta, no status), like another node's or
    an older one's; yields its endpoint."""
    publisher, stop = Publisher("tcp://127.0.0.1:*"), threading.Event()

    def send_forecasts():
        for seq in itertools.count():
            publisher.send(Forecast(origin_ns=FRAME_NS, seq=seq, publish_ns=0, session="s", source="test", horizon=10,
                                    model={"name": "m", "sha256": "0"}, people=[person]).encode())
            if stop.wait(0.01):
                return

    sender = threading.Thread(target=send_forecasts)
    sender.start()
    try:
        yield publisher.endpoint
    finally:
        stop.set()
        sender.join()
        publisher.close()


def test_separation_says_the_miss_rate_is_unknown_when_no_meta_comes(demo_frames):
    lines, rows = [], []
    with forecasts_only(moving_person(demo_frames[0].positions, 0.0, safety_radius_m=0.15)) as endpoint:
        watch(endpoint, FAR_AHEAD, STOP, count=3, timeout_s=0.2, write=lines.append)
        watch(endpoint, FAR_AHEAD, STOP, as_json=True, count=3, timeout_s=0.2, write=rows.append)
    note = f"whole-body set: no meta from {endpoint} within 0.2 s, so the miss rate it protects to is unknown"
    assert lines[0] == note and not any("miss rate" in line for line in lines[1:])
    assert [json.loads(row)["miss_rate"] for row in rows] == [None] * 3


def test_separation_of_forecasts_without_the_whole_body_set_names_the_per_joint_flag(demo_frames, caplog, capsys):
    person = {k: v for k, v in moving_person(demo_frames[0].positions, 0.0).items() if k != "safety_radius"}
    with forecasts_only(person) as endpoint:
        command = ["separation", "--endpoint", endpoint, "--robot", "100", "0", "1", "--count", "1", "--timeout", "0.5"]
        assert main(command) == 2
        assert "no 'safety_radius'" in caplog.text and "--per-joint-radius uses the per-joint radius" in caplog.text
        assert main([*command, "--per-joint-radius"]) == 0 and "track 7 tracked" in capsys.readouterr().out


@pytest.fixture
def running_node(shipped_config, free_endpoint, skelcast):
    """`skelcast run` of the shipped config (the demo clip, looping) on a free port; (endpoint, config)."""
    config = shipped_config({"publish.endpoint": free_endpoint})
    skelcast.start("run", "--config", config)
    return free_endpoint, config


@pytest.mark.slow
def test_separation_prints_one_json_object_per_person_per_forecast_of_a_running_node(running_node, skelcast):
    endpoint, config = running_node
    done = skelcast.run("separation", "--endpoint", endpoint, "--config", config, "--robot", "1", "0", "1",
                        "--link", "1", "0", "1", "1", "0.5", "1.5", "0.05", "--json", "--count", "5",
                        "--timeout", "20")
    assert done.returncode == 0, done.stderr
    rows = [json.loads(line) for line in done.stdout.splitlines()]
    assert len(rows) >= 5  # one person per forecast in the demo clip
    # the whole-body set's miss rate, from the node's meta (it waited for one before the first forecast)
    assert {row["miss_rate"] for row in rows} == {load_config(config).safety.miss_rate}
    stop = RobotStop(**vars(load_config(config).separation))
    for row in rows:
        assert {"track_id", "origin_ns", "min_distance_m", "min_distance_step", "protective_distance_m",
                "protective_distance_iso13855_m"} <= set(row)
        assert row["valid_until_ns"] == row["origin_ns"] + 10 * FRAME_NS and 0 <= row["min_distance_step"] < 10
        assert 0 <= row["min_distance_m"] and row["current_distance_m"] - row["min_distance_m"] <= row[
            "human_travel_m"] + 1e-9
        assert row["protective_distance_m"] == pytest.approx(stop.protective_distance(row["human_travel_m"]))
        assert row["protective_distance_iso13855_m"] == pytest.approx(stop.protective_distance(1.6 * 0.4))
    text = skelcast.run("separation", "--endpoint", endpoint, "--config", config, "--robot", "1", "0", "1",
                        "--count", "30", "--timeout", "20")
    assert text.returncode == 0 and "protective distance" in text.stdout and "(ISO 13855 1.6 m/s" in text.stdout
    assert text.stdout.startswith("whole-body set: protects to a miss rate of 0.001 (the node's meta)\n")
    assert text.stdout.count("miss rate") == 1  # said once, while the node's meta says the same


@pytest.mark.slow
def test_separation_with_the_per_joint_radius_has_no_miss_rate(running_node, skelcast):
    endpoint, config = running_node
    common = ("separation", "--endpoint", endpoint, "--config", config, "--robot", "1", "0", "1", "--count", "3",
              "--timeout", "20", "--per-joint-radius")
    done = skelcast.run(*common, "--json")
    assert done.returncode == 0, done.stderr
    assert [json.loads(line)["miss_rate"] for line in done.stdout.splitlines()] == [None] * 3
    text = skelcast.run(*common)
    assert text.returncode == 0 and text.stdout.startswith("per-joint radius: each joint at each step inside with "
                                                           "about 95 %") and "miss rate of" not in text.stdout


@pytest.mark.slow
def test_separation_refuses_a_bad_robot_and_names_a_silent_endpoint(free_endpoint, skelcast):
    bad = skelcast.run("separation", "--endpoint", free_endpoint, "--robot", "1", "0")
    assert bad.returncode == 2 and "robot points need x y z each" in bad.stderr
    silent = skelcast.run("separation", "--endpoint", free_endpoint, "--robot", "1", "0", "1", "--timeout", "0.2",
                          "--count", "1")
    assert silent.returncode == 2 and f"no forecast from {free_endpoint} within 0.2 s" in silent.stderr
