"""node/client/view.py (`skelcast view`): the Foxglove scene of real forecasts, decoded from its protobuf bytes, and the
command end to end, seen by a plain WebSocket client speaking the Foxglove WebSocket protocol."""

import base64
import json
import logging
import socket
import struct
import subprocess
import sys
import time
from itertools import groupby
from pathlib import Path

import numpy as np
import pytest
from conftest import STOP, Collect
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader
from websockets.exceptions import WebSocketException
from websockets.sync.client import connect

from skelcast.drivers.base import SensorTransform
from skelcast.drivers.replay import ReplayDriver
from skelcast.model.data.demo_clip import DEMO_CLIP
from skelcast.model.data.recording import RecordingWriter
from skelcast.node.cli import main
from skelcast.node.client.geometry import BONES, Robot, body_volume, distance, forecast_volume
from skelcast.node.client.view import (
    ENTITY_LIFETIME_S,
    SCENE_TOPIC,
    STATUS_TOPIC,
    TRANSFORMS_TOPIC,
    frame_transforms,
    plain_json,
    scene_update,
)
from skelcast.node.forecaster import PositionsForecaster
from skelcast.node.runner import Node

REPO = Path(__file__).resolve().parents[3]
MODEL = REPO / "model" / "weights" / "mhu_xyz_adaptive_real_lean.onnx"
LAYOUT = REPO / "docs" / "foxglove_layout.json"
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
    update = decoded(scene_update(body, body["publish_ns"]))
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

    volume, shapes = scene["person/0/volume"], forecast_volume(person, "safety_radius")  # the whole-body set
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


def test_the_volume_drawn_is_the_whole_body_set_unless_the_per_joint_radius_is_asked_for(node_forecasts):
    body = next(b for b in node_forecasts if b["people"][0]["state"] == "tracked")
    person = body["people"][0]
    drawn = {key: [s.size.x for s in entities_by_id(decoded(scene_update(body, body["publish_ns"], radius_key=key)))[
        "person/0/volume"].spheres] for key in ("safety_radius", "radius")}
    for key, sizes in drawn.items():
        np.testing.assert_allclose(sizes, 2 * forecast_volume(person, key).joints.radius.ravel(), rtol=1e-6)
    assert (np.array(drawn["safety_radius"]) > np.array(drawn["radius"])).all()


def test_the_robot_shows_its_distance_from_the_person_now_and_over_the_forecast(node_forecasts):
    body = next(b for b in node_forecasts if b["people"][0]["state"] == "tracked")
    person = body["people"][0]
    now = distance(body_volume(person), ROBOT)
    for key in ("safety_radius", "radius"):
        scene = entities_by_id(decoded(scene_update(body, body["publish_ns"], ROBOT, STOP, key)))
        robot = scene["robot"]
        assert len(robot.spheres) == 1 + 2 and len(robot.cylinders) == 1  # the point; the link's ends and body
        assert robot.cylinders[0].size.x == pytest.approx(0.1) and not robot.HasField("lifetime")  # until replaced
        ahead = distance(forecast_volume(person, key), ROBOT)
        (text,) = scene["robot/distance"].texts
        assert text.text.startswith(f"track 0: now {now.min_m:.2f} m, forecast min {ahead.min_m:.2f} m at step "
                                    f"{ahead.step}")
    # the demo clip walks far from this robot and its per-joint volume stays clear of it: no stop, the robot green
    # (the node's whole-body set of a track's first forecasts is metres wide and reaches it)
    assert ahead.min_m > 1.0 and "STOP" not in text.text and robot.spheres[0].color.g > robot.spheres[0].color.r


def test_a_robot_the_person_walks_into_stops_and_turns_red(node_forecasts):
    body = next(b for b in node_forecasts if b["people"][0]["state"] == "tracked")
    pelvis = body["people"][0]["observed"][0].astype(float)
    in_the_way = Robot.of(points=[pelvis + [0.3, 0, 0]])
    scene = entities_by_id(decoded(scene_update(body, body["publish_ns"], in_the_way, STOP)))
    assert "STOP (S_p " in scene["robot/distance"].texts[0].text
    assert scene["robot"].spheres[0].color.r > scene["robot"].spheres[0].color.g


def test_a_lost_person_is_deleted_and_its_frame_follows_the_pelvis(node_forecasts):
    last = node_forecasts[-1]
    assert [p["state"] for p in last["people"]] == ["lost"]
    update = decoded(scene_update(last, last["publish_ns"], ROBOT, STOP))
    assert [d.id for d in update.deletions] == ["person/0", "person/0/forecast", "person/0/volume"]
    assert list(entities_by_id(update)) == ["robot", "robot/distance"]
    assert entities_by_id(update)["robot/distance"].texts[0].text == "no people"
    assert not decoded(frame_transforms(last, last["publish_ns"])).transforms

    body = node_forecasts[0]
    (transform,) = decoded(frame_transforms(body, body["publish_ns"])).transforms
    assert (transform.parent_frame_id, transform.child_frame_id) == ("world", "track_0")
    t = transform.translation
    np.testing.assert_allclose((t.x, t.y, t.z), body["people"][0]["observed"][0], atol=1e-6)


def test_status_json_has_null_for_nan():
    assert json.dumps(plain_json({"coverage": [float("nan"), 0.9], "n": 3})) == '{"coverage": [null, 0.9], "n": 3}'


def test_the_layout_file_is_json_showing_the_views_channels_in_the_world_frame():
    layout = json.loads(LAYOUT.read_text())
    panels = layout["configById"]
    (scene,) = [config for name, config in panels.items() if name.startswith("3D!")]
    assert scene["followTf"] == "world"
    assert scene["topics"][SCENE_TOPIC]["visible"]  # frames need no topic setting: the panel reads every transform
    (status,) = [config for name, config in panels.items() if name.startswith("RawMessages!")]
    assert status["topicPath"] == STATUS_TOPIC
    tree = layout["layout"]
    assert {tree["first"], tree["second"]} == set(panels)


# --- the command --------------------------------------------------------------------------------------------------

def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# The Foxglove WebSocket protocol: foxglove-sdk 0.30 speaks it as foxglove.sdk.v1, the same protocol as
# foxglove.websocket.v1 under a new name, and refuses a client offering only the old name (HTTP 400).
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


def foxglove_client(url, timeout_s=60):
    """A plain WebSocket connection with the Foxglove subprotocol, retried while the server starts."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return connect(url, subprotocols=SUBPROTOCOLS, open_timeout=5)
        except (OSError, WebSocketException):
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def advertised_channels(ws, topics, timeout_s=30):
    """{topic: channel} from the server's serverInfo and advertise messages, once `topics` are all advertised."""
    channels, deadline = {}, time.monotonic() + timeout_s
    while not set(topics) <= set(channels):
        message = json.loads(ws.recv(timeout=max(0.1, deadline - time.monotonic())))
        if message["op"] == "advertise":
            channels |= {channel["topic"]: channel for channel in message["channels"]}
    return channels


def message_data(ws, timeout_s=30):
    """Yield (subscription id, timestamp ns, payload) of the server's message data frames (opcode 1, then a uint32
    subscription id and a uint64 timestamp, little-endian, then the message)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        frame = ws.recv(timeout=max(0.1, deadline - time.monotonic()))
        if isinstance(frame, bytes) and frame[0] == 1:
            yield *struct.unpack_from("<IQ", frame, 1), frame[13:]


@pytest.mark.slow
def test_view_serves_a_running_nodes_people_to_a_foxglove_websocket_client_and_writes_mcap(
        shipped_config, free_endpoint, skelcast, tmp_path):
    config = shipped_config({"publish.endpoint": free_endpoint})
    node = skelcast.start("run", "--config", config)
    port, mcap = free_port(), tmp_path / "view.mcap"
    view = skelcast.start("view", "--endpoint", free_endpoint, "--port", port, "--timeout", 30, "--seconds", 60,
                          "--robot", "1", "0", "1", "--config", config, "--mcap", mcap)
    with foxglove_client(f"ws://127.0.0.1:{port}") as ws:
        assert ws.subprotocol == "foxglove.sdk.v1"
        channels = advertised_channels(ws, [SCENE_TOPIC, TRANSFORMS_TOPIC, STATUS_TOPIC])
        scene = channels[SCENE_TOPIC]
        assert (scene["encoding"], scene["schemaName"], scene["schemaEncoding"]) == (
            "protobuf", "foxglove.SceneUpdate", "protobuf")
        assert channels[TRANSFORMS_TOPIC]["schemaName"] == "foxglove.FrameTransforms"
        assert channels[STATUS_TOPIC]["encoding"] == "json"
        update_class = message_class("foxglove.SceneUpdate", base64.b64decode(scene["schema"]))
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": 7, "channelId": scene["id"]}, {"id": 8, "channelId": channels[STATUS_TOPIC]["id"]}]}))
        update = status = None
        for subscription, stamp_ns, payload in message_data(ws):
            if subscription == 7 and "person/0" in entities_by_id(candidate := update_class.FromString(payload)):
                update, update_stamp_ns = candidate, stamp_ns
            elif subscription == 8:
                assert b"NaN" not in payload  # a coverage not scored yet is null: JSON has no NaN
                node_status = json.loads(payload)
                status = node_status if node_status["tracks"] else None  # the first may come before the person
            if update and status:
                break
    assert status["kind"] == "status" and sum(status["tracks"].values()) == 1  # the node's, as JSON
    people = entities_by_id(update)
    assert {"person/0/forecast", "person/0/volume", "robot", "robot/distance"} <= set(people)
    assert people["person/0"].texts[0].text == "track 0 (tracked)" and len(people["person/0/forecast"].lines) == 10
    assert abs(update_stamp_ns - time.time_ns()) < 30e9  # stamped on the view's clock as it arrived: now
    assert people["robot/distance"].texts[0].text.startswith("track 0: now ")

    assert skelcast.stop(view) == 0, skelcast.output(view)
    assert skelcast.stop(node) == 0
    with open(mcap, "rb") as f:
        written = {channel.topic: schema.name for schema, channel, _ in make_reader(f).iter_messages()}
    assert written == {SCENE_TOPIC: "foxglove.SceneUpdate", TRANSFORMS_TOPIC: "foxglove.FrameTransforms",
                       STATUS_TOPIC: "skelcast/status"}


@pytest.mark.slow
def test_view_plays_a_session_recordings_forecasts_into_an_mcap_file(demo_frames, tmp_path, capsys):
    session = tmp_path / "session.mcap"
    out, now = Collect(), [0]
    with RecordingWriter(session) as recorder:
        node = Node(ReplayDriver(DEMO_CLIP, rate=0, loop=False), PositionsForecaster(MODEL), out,
                    SensorTransform.identity(), clock=lambda: now[0], recorder=recorder)
        for capture_ns, batch in groupby(demo_frames[:50], key=lambda f: f.capture_time_ns):
            now[0] = capture_ns + 5_000_000
            node.step(list(batch), now[0])
    published = [body for kind, body in out.messages if kind == "forecast"]
    mcap = tmp_path / "scene.mcap"
    assert main(["view", "--recording", str(session), "--rate", "0", "--port", "0", "--mcap", str(mcap),
                 "--seconds", "3"]) == 0
    assert f"showed {len(published)} forecasts; wrote {mcap}" in capsys.readouterr().out
    with open(mcap, "rb") as f:
        scenes = [(schema, message) for schema, channel, message in make_reader(f).iter_messages()
                  if channel.topic == SCENE_TOPIC]
    schema = scenes[0][0]
    assert (schema.name, schema.encoding) == ("foxglove.SceneUpdate", "protobuf")
    # stamped with the recorded publish times, so the file plays back at the recorded pace
    assert [message.log_time for _, message in scenes] == [body["publish_ns"] for body in published]
    update_class = message_class(schema.name, schema.data)  # as a reader of the file decodes it: with its schema
    assert "person/0" in entities_by_id(update_class.FromString(scenes[-1][1].data))


def error_messages(caplog):
    return [r.getMessage() for r in caplog.records if r.levelno == logging.ERROR and r.name == "skelcast"]


def test_view_names_a_silent_node_a_port_in_use_and_a_bad_recording(tmp_path, free_endpoint, caplog):
    assert main(["view", "--endpoint", free_endpoint, "--port", "0", "--timeout", "0.2"]) == 2
    assert error_messages(caplog)[-1].startswith(f"no forecast from {free_endpoint} within 0.2 s")
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert main(["view", "--endpoint", free_endpoint, "--port", str(port)]) == 2
    assert error_messages(caplog)[-1].startswith(f"cannot serve Foxglove on 127.0.0.1:{port}")
    corrupt = tmp_path / "corrupt.mcap"
    corrupt.write_bytes(b"\x89MCAP0\r\n" + bytes(100))
    assert main(["view", "--recording", str(corrupt), "--port", "0"]) == 2
    assert error_messages(caplog)[-1].startswith(f"{corrupt}: not a readable MCAP recording")
    assert main(["view", "--recording", str(DEMO_CLIP), "--port", "0"]) == 2  # frames, no forecasts
    assert error_messages(caplog)[-1] == f"{DEMO_CLIP}: no forecasts recorded (a node records its forecasts with " \
                                         "[record] path)"
    assert main(["view", "--robot", "1", "0", "--port", "0"]) == 2
    assert "robot points need x y z each" in error_messages(caplog)[-1]
    existing = tmp_path / "existing.mcap"
    existing.write_bytes(b"keep")
    assert main(["view", "--endpoint", free_endpoint, "--port", "0", "--mcap", str(existing)]) == 2
    assert error_messages(caplog)[-1].startswith(f"cannot write {existing}: File exists")
    assert existing.read_bytes() == b"keep"


WITHOUT_FOXGLOVE = """
import sys

class NotInstalled:  # as if foxglove-sdk were not installed
    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] == "foxglove":
            raise ModuleNotFoundError(f"No module named {name!r}")

sys.meta_path.insert(0, NotInstalled())
from skelcast.node.cli import main

sys.exit(main(["view", "--port", "0"]))
"""


def test_view_without_the_view_extra_says_how_to_install_it(tmp_path):
    result = subprocess.run([sys.executable, "-c", WITHOUT_FOXGLOVE], cwd=tmp_path, capture_output=True, text=True,
                            check=False)
    assert result.returncode == 2
    assert "skelcast view needs the view extra (No module named 'foxglove'): pip install 'skelcast[view]'" in \
        result.stderr
