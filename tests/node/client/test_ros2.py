"""`skelcast ros2` (node/client/ros2_bridge.py) end to end: `skelcast run` and `skelcast ros2` in processes of their own,
the topics read in a third (tests/node/client/ros2_reader.py), on a ROS_DOMAIN_ID of this test run's own with localhost-only
discovery. Skipped, with the reason, where the ros2 extra cannot be imported; SKELCAST_REQUIRE_ROS2=1 (CI, where
it installs) turns that into a failure."""

import base64
import json
import os
import random
import re
import socket
import subprocess
import sys
import threading
import time
import types
from pathlib import Path

import msgpack
import numpy as np
import pytest

try:
    from skelcast.node.client import ros2_bridge, ros2_cloud, ros2_markers
except ImportError as exc:  # the wheels are not installed, or their libraries do not load here
    REASON = f"the ros2 extra cannot be imported ({exc}): pip install '.[ros2]'"
    if os.environ.get("SKELCAST_REQUIRE_ROS2") == "1":
        pytest.fail(f"SKELCAST_REQUIRE_ROS2=1 but {REASON}", pytrace=False)
    pytest.skip(REASON, allow_module_level=True)

from conftest import SHIPPED_CONFIG, Processes, edit_config
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import PointCloud2
from visualization_msgs.msg import MarkerArray

from skelcast.model.data.recording import RecordingWriter
from skelcast.node.messages import Forecast, Person, wire_map
from skelcast.node.protocol import encode
from skelcast.node.transport import Publisher, Subscriber

REPO = Path(__file__).resolve().parents[3]
READER = Path(__file__).with_name("ros2_reader.py")
FRAME_ID = "skelcast_test_world"  # not the default: the bridge takes the config's
SHORT_CLIP_S = 2.4  # the replay each node plays: a track, coasting, then lost
OK, WARN, ERROR, STALE = 0, 1, 2, 3
DATATYPES = {"FLOAT32": 7, "UINT32": 6, "UINT16": 4}
NUMPY = {7: "<f4", 6: "<u4", 4: "<u2"}


def documented_fields():
    """[(name, offset, datatype, count)] of docs/protocol.md's `/skelcast/forecast` field table."""
    text = (REPO / "docs" / "protocol.md").read_text()
    section = text[text.index("### `/skelcast/forecast`"):text.index("### `/skelcast/markers`")]
    rows = re.findall(r"^\| `(\w+)` \| (\d+) \| (\w+) \((\d+)\) \| (\d+) \|", section, re.MULTILINE)
    assert all(DATATYPES[kind] == int(code) for _, _, kind, code, _ in rows), rows
    return [[name, int(offset), int(code), int(count)] for name, offset, _, code, count in rows]


def cloud_array(line):
    """The points of one cloud line of the reader, as the fields it carries say."""
    dtype = np.dtype({"names": [f[0] for f in line["fields"]], "formats": [NUMPY[f[2]] for f in line["fields"]],
                      "offsets": [f[1] for f in line["fields"]], "itemsize": line["point_step"]})
    return np.frombuffer(line["data"], dtype)


def expected_points(body):
    """What docs/protocol.md says a forecast's cloud holds, worked out here: per tracked or coasting person, the
    steps of its forecast still ahead of the message's origin, numbered from it, 17 joints each, with its whole-body
    set (the node publishes one for every person)."""
    rows = []
    for person in body["people"]:
        if person["state"] == "lost":
            continue
        lag = (body["origin_ns"] - person["origin_ns"]) // 40_000_000
        for step in range(lag, body["horizon"]):
            for joint in range(17):
                rows.append((*person["forecast"][step, joint], person["radius"][step, joint], person["track_id"],
                             step - lag, joint, person["safety_radius"][step, joint]))
    return rows


def ros_env():
    """This run's ROS_DOMAIN_ID (random, so runs side by side keep apart) and discovery on localhost only."""
    return {"ROS_DOMAIN_ID": str(random.randint(1, 101)), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
            "ROS_STATIC_PEERS": ""}


def ns_of(stamp):
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def decoded(line):
    """A reader's line with its message decoded into plain values."""
    if line["topic"] == "forecast":
        m = deserialize_message(base64.b64decode(line["raw"]), PointCloud2)
        return line | {"stamp_ns": ns_of(m.header.stamp), "frame_id": m.header.frame_id, "height": m.height,
                       "width": m.width, "fields": [[f.name, f.offset, f.datatype, f.count] for f in m.fields],
                       "is_bigendian": m.is_bigendian, "point_step": m.point_step, "row_step": m.row_step,
                       "is_dense": m.is_dense, "data": bytes(m.data)}
    if line["topic"] == "markers":
        m = deserialize_message(base64.b64decode(line["raw"]), MarkerArray)
        return line | {"markers": [{"ns": k.ns, "id": k.id, "type": k.type, "action": k.action,
                                    "frame_id": k.header.frame_id, "stamp_ns": ns_of(k.header.stamp),
                                    "points": len(k.points), "colors": len(k.colors), "scale": k.scale.x,
                                    "text": k.text} for k in m.markers]}
    if line["topic"] == "diagnostics":
        m = deserialize_message(base64.b64decode(line["raw"]), DiagnosticArray)
        return line | {"status": [{"name": s.name, "level": s.level[0], "message": s.message,
                                   "hardware_id": s.hardware_id, "values": {v.key: v.value for v in s.values}}
                                  for s in m.status]}
    return line


class TopicReader:
    """tests/node/client/ros2_reader.py in its own process: the JSON lines it prints, gathered as they come."""

    def __init__(self, folder):
        self.log = folder / "reader.log"
        with open(self.log, "w") as errors:
            self.process = subprocess.Popen([sys.executable, str(READER)], stdout=subprocess.PIPE, stderr=errors,
                                            text=True, cwd=folder)
        self.lines, self._changed = [], threading.Condition()
        threading.Thread(target=self._gather, daemon=True).start()
        self.wait_for(lambda line: line["topic"] == "ready", 30, "the reader to start")

    def _gather(self):
        for text in self.process.stdout:  # kept as it comes (decoded when asked for): the reader never waits on us
            with self._changed:
                self.lines.append(json.loads(text))
                self._changed.notify_all()

    def line(self, index):
        """Line `index`, decoded (once)."""
        if "raw" in self.lines[index]:
            self.lines[index] = decoded(self.lines[index])
            del self.lines[index]["raw"]
        return self.lines[index]

    def wait_for(self, predicate, timeout_s, what, start=0):
        """The first line from index `start` on that satisfies `predicate`; fails naming `what` after timeout_s."""
        deadline, index = time.monotonic() + timeout_s, start
        while True:
            with self._changed:
                count = len(self.lines)
            for i in range(index, count):
                if predicate(self.line(i)):
                    return self.lines[i]
            index = count
            with self._changed:
                if len(self.lines) == count and not self._changed.wait(max(0.0, deadline - time.monotonic())):
                    pytest.fail(f"no {what} within {timeout_s} s; reader: {self.log.read_text()[-2000:]}")

    def topic(self, name, profile=None):
        with self._changed:
            count = len(self.lines)
        return [line for line in map(self.line, range(count))
                if line["topic"] == name and profile in (None, line.get("profile"))]

    def close(self):
        self.process.terminate()
        try:
            self.process.wait(timeout=10)
        except subprocess.TimeoutExpired:  # a reader that did not hear the signal must not outlive the test
            self.process.kill()
            self.process.wait()


def gather(subscriber, into, stop):
    """Every message of `subscriber` into the list `into` until `stop` is set."""
    while not stop.is_set():
        message = subscriber.receive(timeout_s=0.1)
        if message is not None:
            into.append(message[1])


def free_tcp_endpoint():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp://127.0.0.1:{s.getsockname()[1]}"


def short_clip(demo_frames, path):
    first = demo_frames[0].capture_time_ns
    with RecordingWriter(path) as writer:
        for frame in demo_frames:
            if frame.capture_time_ns < first + SHORT_CLIP_S * 1e9:
                writer.write(frame)
    return path


@pytest.fixture(scope="module")
def bridged(tmp_path_factory, demo_frames):
    """One scenario, read by the tests below: a reader, a bridge, then a node replaying a short clip to its end (its
    track coasts and is lost), then a second node on the same endpoint (the first restarted), stopped, then the
    bridge stopped. Every forecast and status the nodes sent, as a ZeroMQ subscriber here got them, beside what the
    reader got."""
    folder = tmp_path_factory.mktemp("ros2")
    with pytest.MonkeyPatch.context() as env:
        for key, value in ros_env().items():
            env.setenv(key, value)
        endpoint = free_tcp_endpoint()
        clip = short_clip(demo_frames, folder / "short.mcap")
        config = folder / "config.toml"
        config.write_text(edit_config(SHIPPED_CONFIG.read_text(), {
            "publish.endpoint": endpoint, "driver.recording": str(clip), "driver.loop": False,
            "ros2.frame_id": FRAME_ID}))
        processes, reader = Processes(folder), TopicReader(folder)
        forecasts, statuses = Subscriber(endpoint, "forecast", conflate=False), Subscriber(endpoint, "status",
                                                                                            conflate=False)
        sent, status_sent, stop = [], [], threading.Event()
        threads = [threading.Thread(target=gather, args=(forecasts, sent, stop)),
                   threading.Thread(target=gather, args=(statuses, status_sent, stop))]
        try:
            for thread in threads:
                thread.start()
            bridge = processes.start("ros2", "--config", config)
            # the bridge is up and the reader hears it before the node starts, so no cloud is missed
            before = reader.wait_for(lambda line: line["topic"] == "diagnostics", 30, "diagnostics before a node")
            first = processes.start("run", "--config", config)
            assert first.wait(timeout=60) == 0, processes.output(first)  # the clip's end, its track lost
            time.sleep(0.5)  # the ZeroMQ subscriber here has the last messages
            first_session = list(sent)
            assert bridge.poll() is None, processes.output(bridge)
            restarted = processes.start("run", "--config", config)
            restart_at = len(reader.lines)
            reader.wait_for(lambda line: line["topic"] == "forecast" and line["stamp_ns"] > first_session[-1][
                "origin_ns"], 60, "cloud of the restarted node", start=restart_at)
            time.sleep(1.5)  # a few more, and a status
            assert processes.stop(restarted) == 0, processes.output(restarted)
            stopped_at = len(reader.lines)
            stale = reader.wait_for(lambda line: line["topic"] == "diagnostics" and line["status"][0]["level"] == STALE,
                                    15, "STALE diagnostics after the node stopped", start=stopped_at)
            time.sleep(0.5)
            bridge_code = processes.stop(bridge)
        finally:
            stop.set()
            for thread in threads:
                thread.join()
            forecasts.close()
            statuses.close()
            reader.close()
            processes.close()
    yield types.SimpleNamespace(
        reader=reader, first=first_session, restarted=sent[len(first_session):], statuses=status_sent,
        before=before["status"][0], stale=stale["status"][0],
        bridge_code=bridge_code, bridge_output=processes.output(bridge))


@pytest.mark.slow
def test_each_cloud_is_its_zeromq_forecast_bit_for_bit_stamped_with_its_origin(bridged):
    clouds = bridged.reader.topic("forecast", "default")
    by_origin = {}
    for body in bridged.first + bridged.restarted:
        by_origin.setdefault(body["origin_ns"], []).append(body)
    assert {c["stamp_ns"] for c in clouds} <= set(by_origin)  # nothing the nodes did not send
    # a cloud for every forecast of the first node (the bridge reads the newest: a loaded machine may skip one)
    first_origins = {b["origin_ns"] for b in bridged.first}
    assert len(first_origins & {c["stamp_ns"] for c in clouds}) >= 0.9 * len(first_origins)
    layout = np.dtype({"names": [f[0] for f in documented_fields()], "formats": [NUMPY[f[2]] for f in documented_fields()],
                       "offsets": [f[1] for f in documented_fields()], "itemsize": 28})
    for cloud in clouds:
        # a stamp comes more than once: a coasting person's re-sends (the same points), its lost message (none)
        expected = {np.array(expected_points(body), layout).tobytes() for body in by_origin[cloud["stamp_ns"]]}
        assert cloud["data"] in expected, cloud["stamp_ns"]
        assert cloud["frame_id"] == FRAME_ID and cloud["width"] == len(cloud["data"]) // 28
    assert sum(c["width"] > 0 for c in clouds) >= 40
    lost = next(b for b in bridged.first if b["people"][0]["state"] == "lost")
    assert [c["width"] for c in clouds if c["stamp_ns"] == lost["origin_ns"]][-1] == 0  # gone: an empty cloud


def test_a_coasting_persons_cloud_keeps_only_the_steps_still_ahead(bridged):
    coasting = [b for b in bridged.first if b["people"] and b["people"][0]["state"] == "coasting"]
    assert coasting, "the first node's track never coasted"
    widths = {}
    for cloud in bridged.reader.topic("forecast", "default"):
        widths.setdefault(cloud["stamp_ns"], []).append(cloud["width"])
    for body in coasting:
        assert body["origin_ns"] == body["people"][0]["origin_ns"]  # alone: the message's origin is its own
        assert 10 * 17 in widths[body["origin_ns"]]


def test_a_coasting_person_beside_a_tracked_one_keeps_its_steps_still_ahead_numbered_from_the_origin(demo_frames):
    origin = 1_800_000_000_000_000_000
    tracked = person_map(demo_frames, origin)
    coasting = person_map(demo_frames, origin - 3 * 40_000_000) | {"state": "coasting", "track_id": 5}
    lost = person_map(demo_frames, origin - 25 * 40_000_000) | {"state": "lost", "track_id": 6}
    body = {"origin_ns": origin, "horizon": 10, "dt_s": 0.04, "people": [tracked, coasting, lost]}
    points, layout = ros2_cloud.cloud_points(body)
    assert layout == ros2_cloud.POINT_LAYOUT and len(points) == (10 + 7) * 17
    ahead = points[points["track_id"] == 5].reshape(7, 17)
    assert np.all(ahead["step"] == np.arange(7)[:, None]) and np.all(ahead["joint"] == np.arange(17))
    np.testing.assert_array_equal(ahead["x"], coasting["forecast"][3:, :, 0])  # its step 3 is 40 ms after origin
    assert ros2_cloud.cloud_points(body | {"people": [lost]})[0].size == 0


def test_the_clouds_fields_are_the_documented_table(bridged):
    fields = documented_fields()
    assert [f[0] for f in fields] == ["x", "y", "z", "radius", "track_id", "step", "joint", "safety_radius"]
    for cloud in bridged.reader.topic("forecast"):
        # The node gives every person a whole-body set; an empty cloud (a lost person only) has nobody to carry one.
        assert cloud["fields"] == (fields if cloud["width"] else fields[:-1])
        point_step = 28 if cloud["width"] else 24
        assert (cloud["height"], cloud["point_step"], cloud["row_step"]) == (1, point_step, point_step * cloud["width"])
        assert cloud["is_bigendian"] is False and cloud["is_dense"] is True


def test_default_and_sensor_data_subscribers_both_receive_the_forecasts(bridged):
    reliable = [c["stamp_ns"] for c in bridged.reader.topic("forecast", "default")]
    best_effort = [c["stamp_ns"] for c in bridged.reader.topic("forecast", "sensor_data")]
    # each keeps the last 10 (or 5) unread: a reader slower for a moment than the bridge may lose one
    everything = set(reliable) | set(best_effort)
    assert len(everything) >= 50
    assert len(set(reliable)) >= 0.9 * len(everything) and len(set(best_effort)) >= 0.9 * len(everything)


def test_diagnostics_carry_the_nodes_status_at_its_rate_with_the_level_of_its_driver(bridged):
    statuses = [line["status"][0] for line in bridged.reader.topic("diagnostics")]
    assert {s["name"] for s in statuses} == {"skelcast"}
    running = [s for s in statuses if s["values"].get("driver.state") == "running"]
    assert running and all(s["level"] == OK for s in running)
    assert len(running) >= len([s for s in bridged.statuses if s["driver"]["state"] == "running"]) - 1
    finished = [s for s in statuses if s["values"].get("driver.state") == "finished"]
    assert finished and all(s["level"] == WARN and s["message"].startswith("driver finished") for s in finished)
    values = next(s["values"] for s in running if s["values"]["tracks.tracked"] == "1")
    for key in ("input_hz", "output_hz", "latency_ms.p99", "tracks.tracked", "tracks.coasting", "driver.errors",
                "rejected.forecasts", "rejected.speed_joints", "errors", "whole_body.scale", "bridge.malformed",
                "bridge.forecasts_skipped"):
        assert key in values, key
    assert values["bridge.malformed"] == "0" and "radius_calibration.scale" not in values
    assert running[-1]["hardware_id"] == "replay"
    for stale in (bridged.before, bridged.stale):  # before the first node; after the second stopped
        assert stale["level"] == STALE and stale["message"].startswith("no status from tcp://127.0.0.1:")


def test_a_lost_persons_markers_are_deleted_and_a_restart_clears_all(bridged):
    arrays = [line["markers"] for line in bridged.reader.topic("markers")]
    assert all(m["frame_id"] == FRAME_ID for markers in arrays for m in markers)
    deletion = next(i for i, markers in enumerate(arrays) if markers and markers[0]["action"] == 2)
    last_drawn = next(markers for markers in reversed(arrays[:deletion]) if markers and markers[0]["action"] == 0)
    drawn = {(m["ns"], m["id"]) for m in last_drawn if m["action"] == 0}
    spheres = [m for m in last_drawn if m["ns"] == "radius" and m["action"] == 0]
    assert drawn == {("observed", 0), ("label", 0)} | {("forecast", k) for k in range(10)} | {
        ("radius", m["id"]) for m in spheres}
    assert sum(m["points"] for m in spheres) == 170 and all(m["type"] == 7 for m in spheres)  # SPHERE_LIST
    assert [m["points"] for m in last_drawn if m["ns"] in ("observed", "forecast")] == [32] * 11  # 16 bones
    # the lost person: one DELETE for each marker it was last shown with
    assert {(m["ns"], m["id"]) for m in arrays[deletion]} == drawn
    lost = [b for b in bridged.first if any(p["state"] == "lost" for p in b["people"])]
    assert lost and arrays[deletion][0]["stamp_ns"] == lost[0]["origin_ns"]
    assert any(m["action"] == 3 for markers in arrays for m in markers), "no DELETEALL when the node restarted"


def test_the_radius_spheres_are_grouped_by_size_rounded_up_to_a_centimetre(demo_frames):
    person = person_map(demo_frames, 1_800_000_000_000_000_000)
    person["radius"][:] = 0.1
    person["radius"][9, 16], person["radius"][0, 0] = 0.2512, 0.0301
    markers = ros2_markers.PersonMarkers(7, 10, FRAME_ID)
    drawn = markers.update(person, ros2_cloud.stamp(1))
    spheres = {m.id: m for m in drawn if m.ns == "radius"}
    assert set(spheres) == {7 * 1000 + 10, 7 * 1000 + 26, 7 * 1000 + 4}
    assert spheres[7026].scale.x == pytest.approx(0.52) and len(spheres[7026].points) == 1
    assert (spheres[7026].points[0].x, spheres[7026].colors[0].a) == (pytest.approx(person["forecast"][9, 16, 0]),
                                                                      pytest.approx(0.12 * 0.2))  # the last step
    assert len(spheres[7010].points) == 168 and spheres[7004].scale.x == pytest.approx(0.08)
    person["radius"][:] = 0.1  # the 26 and 4 cm sizes unused now: deleted
    again = markers.update(person, ros2_cloud.stamp(2))
    assert {(m.id, m.action) for m in again if m.ns == "radius"} == {(7010, 0), (7026, 2), (7004, 2)}


def test_the_bridge_outlives_the_nodes_restart(bridged):
    restarted = {b["origin_ns"] for b in bridged.restarted}
    clouds = {c["stamp_ns"] for c in bridged.reader.topic("forecast", "default")}
    assert restarted and len(restarted & clouds) >= 10
    assert bridged.bridge_code == 0, bridged.bridge_output
    assert re.search(r"published \d+ forecasts on ROS 2; 0 malformed messages not published; \d+ forecasts skipped",
                     bridged.bridge_output)


def person_map(demo_frames, origin_ns, **extra):
    """A person of a forecast message, its poses from the demo clip (forecast: the next 10 frames)."""
    poses = np.stack([f.positions for f in demo_frames[:11]])
    return wire_map(Person(track_id=3, state="tracked", last_seen_ns=origin_ns, observed=poses[0],
                           confidence=np.ones(17, np.float32), imputed=np.zeros(17, bool), forecast=poses[1:],
                           radius=np.full((10, 17), 0.1, np.float32), origin_ns=origin_ns)) | extra


def forecast_message(people, origin_ns):
    return Forecast(origin_ns=origin_ns, seq=0, publish_ns=time.time_ns(), session="test", source="test",
                    horizon=10, model={"name": "test", "sha256": ""}, people=people).encode()


@pytest.mark.slow
def test_malformed_messages_on_the_stream_are_counted_and_never_published(tmp_path, free_endpoint, demo_frames,
                                                                         monkeypatch):
    for key, value in ros_env().items():
        monkeypatch.setenv(key, value)
    config = tmp_path / "config.toml"
    config.write_text(edit_config(SHIPPED_CONFIG.read_text(), {"ros2.frame_id": FRAME_ID}))
    stream, processes, reader = Publisher(free_endpoint), Processes(tmp_path), TopicReader(tmp_path)
    origin = 1_800_000_000_000_000_000
    try:
        bridge = processes.start("ros2", "--endpoint", free_endpoint, "--config", config)
        good = forecast_message([person_map(demo_frames, origin)], origin)
        for _ in range(300):  # until the bridge has connected (a message sent before is lost)
            stream.send(good)
            time.sleep(0.1)
            if any(c["stamp_ns"] == origin for c in reader.topic("forecast")):
                break
        short = person_map(demo_frames, origin + 40_000_000)
        short["forecast"] = short["forecast"][:9]
        off_grid = person_map(demo_frames, origin + 90_000_000)
        safe = person_map(demo_frames, origin + 160_000_000, safety_radius=np.full((10, 17), 0.3, np.float32))
        for message in (b"skelcast/forecast \xc1", forecast_message([short], origin + 40_000_000),
                        forecast_message([off_grid], origin + 120_000_000), b"skelcast/status " + msgpack.packb([1, 2]),
                        forecast_message([safe], origin + 160_000_000),
                        encode("status", {"driver": {"state": "failed", "last_error": "the port is gone"},
                                          "tracks": {"tracked": 1}})):
            stream.send(message)
            time.sleep(0.2)  # the bridge reads the newest forecast only: one at a time
        diagnostics = reader.wait_for(lambda line: line["topic"] == "diagnostics" and line["status"][0]["level"] == ERROR,
                                      20, "diagnostics of the failed driver")["status"][0]
        assert processes.stop(bridge) == 0
    finally:
        stream.close()
        reader.close()
        processes.close()
    assert diagnostics["message"] == "driver failed: the port is gone, 0 warming, 1 tracked, 0 coasting"
    assert diagnostics["values"]["bridge.malformed"] == "4"
    assert diagnostics["values"]["bridge.forecasts_skipped"] == "0"  # every message is seq 0
    assert diagnostics["values"]["bridge.last_malformed"] == "status: payload must be a map"
    stamps = {c["stamp_ns"] for c in reader.topic("forecast")}
    assert stamps == {origin, origin + 160_000_000}  # the malformed ones never published
    safe_cloud = next(c for c in reader.topic("forecast", "default") if c["stamp_ns"] == origin + 160_000_000)
    assert safe_cloud["fields"] == documented_fields() and safe_cloud["point_step"] == 28
    points = cloud_array(safe_cloud)
    assert np.all(points["safety_radius"] == np.float32(0.3)) and np.all(points["radius"] == np.float32(0.1))
    output = processes.output(bridge)
    assert "malformed message from " + free_endpoint in output and "4 malformed messages not published" in output


def test_the_bridge_counts_the_forecasts_a_newer_one_replaced_before_it_read_them():
    node = types.SimpleNamespace(create_publisher=lambda *args: types.SimpleNamespace(publish=lambda message: None))
    bridge = ros2_bridge.Bridge(node, "tcp://127.0.0.1:1", "world", 3.0)
    for session, seq in [("a", 0), ("a", 1), ("a", 4), ("a", 4), ("a", None), ("b", 0), ("b", 2), ("a", 0)]:
        bridge.count_skipped(session, seq)
    assert bridge.skipped == 3  # 2 and 3 of session a, 1 of b; a repeat, no seq and a new session count none


def test_the_level_follows_the_driver_and_a_starved_input():
    def level(status):
        return ros2_bridge.health_level(status)[0][0]

    assert [level({"driver": {"state": s}}) for s in ("running", "reconnecting", "stopped", "finished", "failed")] == [
        OK, WARN, WARN, WARN, ERROR]
    starved = {"driver": {"state": "running"}, "input": {"state": "starved", "reason": "all dropped"}}
    assert level(starved) == WARN and "input starved: all dropped" in ros2_bridge.health_level(starved)[1]
    assert level({"driver": {"state": "failed"}, "input": {"state": "starved"}}) == ERROR


@pytest.mark.parametrize("frame_id", ["", "/world", " world"])
def test_a_frame_id_ros_refuses_is_a_config_error(frame_id, tmp_path):
    config = tmp_path / "config.toml"
    config.write_text(edit_config(SHIPPED_CONFIG.read_text(), {"ros2.frame_id": frame_id}))
    result = Processes(tmp_path).run("ros2", "--config", config, timeout=60)
    assert result.returncode == 2 and "[ros2] frame_id" in result.stderr and "not a ROS frame name" in result.stderr


def test_the_documented_snippet_turns_a_cloud_into_people_steps_joints(bridged):
    planner_doc = (REPO / "docs" / "planner.md").read_text()
    snippet = re.search(r"```python\n(import numpy as np\nimport rclpy\n.*?)```", planner_doc, re.DOTALL)[1]
    assert len(snippet.strip().splitlines()) <= 20
    namespace = {}
    exec(snippet[:snippet.index("rclpy.init()")], namespace)  # noqa: S102 (the documented code, not a node that spins)
    cloud = next(c for c in bridged.reader.topic("forecast", "default") if c["width"] == 170)
    message = types.SimpleNamespace(fields=[types.SimpleNamespace(name=n, offset=o, datatype=d, count=c)
                                            for n, o, d, c in cloud["fields"]],
                                    point_step=cloud["point_step"], data=cloud["data"])
    tracks, people = namespace["people"](message)
    (body,) = [b for b in bridged.first + bridged.restarted if b["origin_ns"] == cloud["stamp_ns"]][:1]
    assert list(tracks) == [0] and people.shape == (1, 10, 17, 3)
    np.testing.assert_array_equal(people[0], body["people"][0]["forecast"])


WITHOUT_RCLPY = """
import sys

class NotInstalled:  # as if the ros2 extra were not installed
    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] == "rclpy":
            raise ModuleNotFoundError(f"No module named {name!r}")

sys.meta_path.insert(0, NotInstalled())
from skelcast.node.cli import main

sys.exit(main(["ros2"]))
"""


def test_ros2_without_the_extra_says_how_to_install_it(tmp_path):
    result = subprocess.run([sys.executable, "-c", WITHOUT_RCLPY], cwd=tmp_path, capture_output=True, text=True,
                            check=False, timeout=60)
    assert result.returncode == 2
    assert "skelcast ros2 needs the ros2 extra (No module named 'rclpy'): pip install 'skelcast[ros2]'" in \
        result.stderr
