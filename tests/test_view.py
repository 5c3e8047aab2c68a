"""node/view.py (`skelcast view`): the Foxglove scene of real forecasts, decoded from its protobuf bytes."""

import json
from itertools import groupby
from pathlib import Path

import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from skelcast.drivers.base import SensorTransform
from skelcast.drivers.replay import ReplayDriver
from skelcast.model.demo_clip import DEMO_CLIP
from skelcast.node.forecaster import PositionsForecaster
from skelcast.node.geometry import BONES, Robot, body_volume, distance, forecast_volume
from skelcast.node.protocol import decode
from skelcast.node.runner import Node
from skelcast.node.separation import RobotStop
from skelcast.node.view import (
    ENTITY_LIFETIME_S,
    frame_transforms,
    plain_json,
    scene_update,
)

REPO = Path(__file__).resolve().parents[1]
MODEL = REPO / "model" / "weights" / "mhu_xyz.onnx"
STOP = RobotStop(reaction_time_s=0.1, stopping_time_s=0.3, stopping_distance_m=0.075, robot_speed_m_s=0.5,
                 intrusion_distance_m=0.02, sensing_uncertainty_m=0.05, robot_uncertainty_m=0.01)
ROBOT = Robot.of(points=[(1.0, 0.0, 1.0)], links=[((1.0, 0.0, 1.0), (1.0, 0.5, 1.5), 0.05)])


def message_class(name, file_descriptor_set):
    """The protobuf class of message `name` from a FileDescriptorSet (a Foxglove protobuf schema's data)."""
    pool = descriptor_pool.DescriptorPool()
    for file in descriptor_pb2.FileDescriptorSet.FromString(file_descriptor_set).file:
        pool.Add(file)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


def decoded(message):
    """An SDK message (they expose no fields) as protobuf, through its bytes and its own schema."""
    schema = type(message).get_schema()
    return message_class(schema.name, schema.data).FromString(message.encode())


class Collect:
    def __init__(self):
        self.messages = []

    def send(self, message):
        self.messages.append(decode(message))


@pytest.fixture(scope="module")
def node_forecasts(demo_frames):
    """Forecast bodies of the node's shipped model on the demo clip's first 2 s, stepped on a clock 5 ms after each
    capture, then idle steps until the track is lost (the last body: the `lost` message)."""
    out, now = Collect(), [0]
    node = Node(ReplayDriver(DEMO_CLIP, rate=0, loop=False), PositionsForecaster(MODEL), out,
                SensorTransform.identity(), clock=lambda: now[0])
    frames = [f for f in demo_frames if f.capture_time_ns < demo_frames[0].capture_time_ns + 2_000_000_000]
    for capture_ns, batch in groupby(frames, key=lambda f: f.capture_time_ns):
        now[0] = capture_ns + 5_000_000
        node.step(list(batch), now[0])
    while node.tracks:
        now[0] += 10_000_000
        node.step([], now[0])
    return [body for kind, body in out.messages if kind == "forecast"]


def entities_by_id(update):
    return {entity.id: entity for entity in update.entities}


def test_a_tracked_person_is_its_skeleton_fading_forecast_volume_and_label(node_forecasts):
    body = next(b for b in node_forecasts if b["people"][0]["state"] == "tracked")
    person = body["people"][0]
    update = decoded(scene_update(body))
    scene = entities_by_id(update)
    assert list(scene) == ["person/0", "person/0/forecast", "person/0/volume"] and not update.deletions
    for entity in scene.values():
        assert entity.frame_id == "world"
        assert entity.timestamp.seconds * 10**9 + entity.timestamp.nanos == body["publish_ns"]
        assert entity.lifetime.seconds + entity.lifetime.nanos / 1e9 == pytest.approx(ENTITY_LIFETIME_S)

    observed = scene["person/0"]
    (bones,) = observed.lines
    np.testing.assert_allclose([(p.x, p.y, p.z) for p in bones.points], person["observed"][BONES].reshape(-1, 3),
                               atol=1e-6)
    np.testing.assert_allclose([(s.pose.position.x, s.pose.position.y, s.pose.position.z) for s in observed.spheres],
                               person["observed"], atol=1e-6)
    assert [t.text for t in observed.texts] == ["track 0 (tracked)"]

    steps = scene["person/0/forecast"].lines
    assert len(steps) == len(person["forecast"]) == 10
    for step, pose in zip(steps, person["forecast"]):
        np.testing.assert_allclose([(p.x, p.y, p.z) for p in step.points], pose[BONES].reshape(-1, 3), atol=1e-6)
    alphas = [step.color.a for step in steps]
    assert np.all(np.diff(alphas) < 0) and alphas[-1] == pytest.approx(0.2 * alphas[0])

    volume, shapes = scene["person/0/volume"], forecast_volume(person)
    assert len(volume.spheres) == 10 * 17 and len(volume.cylinders) == 10 * 16
    np.testing.assert_allclose([s.size.x for s in volume.spheres], 2 * shapes.joints.radius.ravel(), rtol=1e-6)
    np.testing.assert_allclose([c.size.x for c in volume.cylinders], 2 * shapes.bones.radius.ravel(), rtol=1e-6)
    lengths = np.linalg.norm(shapes.bones.end - shapes.bones.start, axis=-1).ravel()
    np.testing.assert_allclose([c.size.z for c in volume.cylinders], lengths, rtol=1e-6)
    middles = ((shapes.bones.start + shapes.bones.end) / 2).reshape(-1, 3)
    np.testing.assert_allclose([(c.pose.position.x, c.pose.position.y, c.pose.position.z) for c in volume.cylinders],
                               middles, atol=1e-6)
    # a cylinder's axis (its z) turned onto its bone
    for c, start, end in zip(volume.cylinders, shapes.bones.start.reshape(-1, 3), shapes.bones.end.reshape(-1, 3)):
        x, y, z, w = c.pose.orientation.x, c.pose.orientation.y, c.pose.orientation.z, c.pose.orientation.w
        axis = [2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)]
        np.testing.assert_allclose(axis, (end - start) / np.linalg.norm(end - start), atol=1e-6)
    assert np.all(np.diff([s.color.a for s in volume.spheres[::17]]) < 0)  # each step's first joint


def test_the_robot_shows_its_distance_from_the_person_now_and_over_the_forecast(node_forecasts):
    body = next(b for b in node_forecasts if b["people"][0]["state"] == "tracked")
    person = body["people"][0]
    scene = entities_by_id(decoded(scene_update(body, ROBOT, STOP)))
    robot = scene["robot"]
    assert len(robot.spheres) == 1 + 2 and len(robot.cylinders) == 1  # the point; the link's ends and body
    assert robot.cylinders[0].size.x == pytest.approx(0.1) and not robot.HasField("lifetime")  # stays until replaced
    ahead, now = distance(forecast_volume(person), ROBOT), distance(body_volume(person), ROBOT)
    (text,) = scene["robot/distance"].texts
    assert text.text == (f"track 0: now {now.min_m:.2f} m, forecast min {ahead.min_m:.2f} m at step {ahead.step}")
    assert ahead.min_m > 1.0  # the demo clip walks far from this robot: no stop, the robot green
    assert robot.spheres[0].color.g > robot.spheres[0].color.r


def test_a_robot_the_person_walks_into_stops_and_turns_red(node_forecasts):
    body = next(b for b in node_forecasts if b["people"][0]["state"] == "tracked")
    pelvis = body["people"][0]["observed"][0].astype(float)
    scene = entities_by_id(decoded(scene_update(body, Robot.of(points=[pelvis + [0.3, 0, 0]]), STOP)))
    assert "STOP (S_p " in scene["robot/distance"].texts[0].text
    assert scene["robot"].spheres[0].color.r > scene["robot"].spheres[0].color.g


def test_a_lost_person_is_deleted_and_its_frame_follows_the_pelvis(node_forecasts):
    last = node_forecasts[-1]
    assert [p["state"] for p in last["people"]] == ["lost"]
    update = decoded(scene_update(last, ROBOT, STOP))
    assert [d.id for d in update.deletions] == ["person/0", "person/0/forecast", "person/0/volume"]
    assert list(entities_by_id(update)) == ["robot", "robot/distance"]
    assert entities_by_id(update)["robot/distance"].texts[0].text == "no people"
    assert not decoded(frame_transforms(last)).transforms

    body = node_forecasts[0]
    (transform,) = decoded(frame_transforms(body)).transforms
    assert (transform.parent_frame_id, transform.child_frame_id) == ("world", "track_0")
    t = transform.translation
    np.testing.assert_allclose((t.x, t.y, t.z), body["people"][0]["observed"][0], atol=1e-6)


def test_status_json_has_null_for_nan():
    assert json.dumps(plain_json({"coverage": [float("nan"), 0.9], "n": 3})) == '{"coverage": [null, 0.9], "n": 3}'
