"""`skelcast view`: the node's forecasts as a live 3D scene in Foxglove (the view extra, foxglove-sdk).

What is drawn, in the world frame (x forward, y left, z up, metres), from each forecast message:

- per person, entity `person/<track id>`: the observed skeleton (the 16 bones as lines, the 17 joints as
  spheres, the node's guesses for unseen joints (`imputed`) in yellow) and a label with the track id and state;
- `person/<id>/forecast`: one line skeleton per forecast step, fading from the first step to the last (grey
  while the track is coasting: its forecast is out of date);
- `person/<id>/volume`: what node/client/geometry.py's `forecast_volume` says the person may occupy, per step a sphere
  per joint and a cylinder per bone's capsule (the whole-body set's `safety_radius`, or with `--per-joint-radius`
  the per-joint `radius`, plus the body's thickness), fading the same way;
- with a robot (`--robot`, `--link`), `robot`: points as small spheres, links as cylinders with spherical ends,
  red while speed and separation monitoring would stop it; and `robot/distance`, per person the current
  distance and the forecast's least over the horizon (node/client/separation.py `assess`).

A person's entities live ENTITY_LIFETIME_S after its last forecast, so a person the view stops hearing about
vanishes; a track the node reports `lost` is deleted at once. Foxglove ages entities by the stamps of the
messages around them, so every message is stamped on one clock: from a running node, the view's host clock when
the message arrived (a node on another host, its clock off, cannot make entities expire early); from a
recording, the forecast's recorded `publish_ns`, so a recording played again shows (and writes to MCAP) its own
times, and lifetimes hold at any playback rate.

Channels, with Foxglove's own schemas: SCENE_TOPIC (`foxglove.SceneUpdate`), TRANSFORMS_TOPIC
(`foxglove.FrameTransforms`: a frame `track_<id>` per person at its pelvis, under the root `world`, for the 3D
panel to follow a person) and STATUS_TOPIC (the node's status messages as JSON, for the Raw Messages panel).
The same messages go to the WebSocket server and, when asked, to an MCAP file.

The node never imports this module: foxglove is imported here only, and node/cli/client.py imports this module
inside `cmd_view`.
"""

import logging
import math
import signal
import threading
import time
from contextlib import closing
from pathlib import Path

import foxglove
import numpy as np
from foxglove.channels import FrameTransformsChannel, SceneUpdateChannel
from foxglove.messages import (
    Color,
    CylinderPrimitive,
    Duration,
    FrameTransform,
    FrameTransforms,
    LinePrimitive,
    LinePrimitiveLineType,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneEntityDeletion,
    SceneUpdate,
    SpherePrimitive,
    TextPrimitive,
    Timestamp,
    Vector3,
)

from skelcast.model.data.recording import RecordingError, load_recording
from skelcast.model.runtime.wire import WireError
from skelcast.node.client.clients import subscribe
from skelcast.node.client.geometry import BONES, Robot, forecast_volume, person_array
from skelcast.node.client.separation import WHOLE_BODY, RobotStop, assess
from skelcast.node.messages import FRAME_ID
from skelcast.node.protocol import decode, topic_prefix

SCENE_TOPIC = "/skelcast/scene"
TRANSFORMS_TOPIC = "/skelcast/transforms"
STATUS_TOPIC = "/skelcast/status"
# JSON, any object: the status map of docs/protocol.md as the node sends it; the title names it in Foxglove.
STATUS_SCHEMA = {"type": "object", "title": "skelcast/status"}

# Longer than the node's gaps between a track's forecasts (40 ms, and 40 ms while coasting), short enough that a
# person the view stops hearing about (the node stopped, the view missed the `lost` message) goes soon.
ENTITY_LIFETIME_S = 0.5
LAST_STEP_ALPHA = 0.2  # of the first step's: how far the forecast fades by its last step
BONE_LINE_M, FORECAST_LINE_M = 0.02, 0.01  # line thickness, metres
JOINT_MARKER_M = 0.05  # diameter of an observed joint's sphere
POINT_MARKER_M = 0.06  # diameter of a robot point's sphere (a point has no size of its own)
LABEL_ABOVE_M = 0.35  # a label's height above the highest joint or the robot
FONT_PX = 14

OBSERVED = (0.25, 0.55, 1.0)
IMPUTED = (1.0, 0.8, 0.1)
FORECAST = (0.9, 0.2, 0.15)
OUT_OF_DATE = (0.6, 0.6, 0.6)  # a coasting track's forecast
FORECAST_ALPHA, VOLUME_ALPHA = 0.9, 0.12  # of the first step
ROBOT, ROBOT_STOPPED = (0.2, 0.8, 0.3), (1.0, 0.1, 0.1)
TEXT = (1.0, 1.0, 1.0)

log = logging.getLogger(__name__)


def color(rgb, alpha=1.0):
    return Color(r=rgb[0], g=rgb[1], b=rgb[2], a=alpha)


def vector(xyz):
    return Vector3(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2]))


UPRIGHT = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)


def at(xyz, orientation=None):
    """A Pose at `xyz`, upright unless an orientation is given."""
    return Pose(position=vector(xyz), orientation=UPRIGHT if orientation is None else orientation)


def timestamp(ns):
    return Timestamp(int(ns) // 1_000_000_000, int(ns) % 1_000_000_000)


def step_alpha(step, horizon):
    """1 at the first forecast step, LAST_STEP_ALPHA at the last: later steps are less certain."""
    return 1.0 - (1.0 - LAST_STEP_ALPHA) * step / max(horizon - 1, 1)


def z_to(direction):
    """The Quaternion turning +z onto `direction` (a cylinder's axis is its z)."""
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    if d[2] < -1 + 1e-9:  # opposite to +z: any half turn about a horizontal axis
        return Quaternion(x=1.0, y=0.0, z=0.0, w=0.0)
    x, y, z = np.cross([0.0, 0.0, 1.0], d)
    w = 1.0 + d[2]
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    return Quaternion(x=x / norm, y=y / norm, z=z / norm, w=w / norm)


def skeleton_lines(pose, rgb, alpha, thickness):
    """The 16 bones of a (17, 3) pose as one LinePrimitive (a list of point pairs)."""
    points = [Point3(x=float(x), y=float(y), z=float(z)) for x, y, z in pose[BONES].reshape(-1, 3)]
    return LinePrimitive(type=LinePrimitiveLineType.LineList, pose=at((0, 0, 0)), thickness=thickness,
                         points=points, color=color(rgb, alpha))


def ball(center, diameter, rgb, alpha=1.0):
    return SpherePrimitive(pose=at(center), size=vector([diameter] * 3), color=color(rgb, alpha))


def cylinder(start, end, radius, rgb, alpha=1.0):
    """A CylinderPrimitive of `radius` from `start` to `end` (a cylinder's axis is its z); None when they coincide."""
    start, end = np.asarray(start, float), np.asarray(end, float)
    length = float(np.linalg.norm(end - start))
    if length < 1e-9:
        return None
    return CylinderPrimitive(pose=at((start + end) / 2, z_to(end - start)),
                             size=vector([2 * radius, 2 * radius, length]), bottom_scale=1.0, top_scale=1.0,
                             color=color(rgb, alpha))


def person_ids(track_id):
    """The ids of one person's entities: observed, forecast, volume."""
    return [f"person/{track_id}", f"person/{track_id}/forecast", f"person/{track_id}/volume"]


def person_entities(person, stamp_ns, radius_key=WHOLE_BODY):
    """The three SceneEntities of one person map of a decoded forecast message, its volume from `radius_key`."""
    observed, imputed = person_array(person, "observed"), person_array(person, "imputed").astype(bool)
    forecast = person_array(person, "forecast")
    horizon = len(forecast)
    common = {"timestamp": timestamp(stamp_ns), "frame_id": FRAME_ID,
              "lifetime": Duration.from_secs(ENTITY_LIFETIME_S)}
    observed_id, forecast_id, volume_id = person_ids(person["track_id"])
    joints = [ball(p, JOINT_MARKER_M, IMPUTED if guessed else OBSERVED) for p, guessed in zip(observed, imputed)]
    label = TextPrimitive(pose=at(observed[observed[:, 2].argmax()] + [0, 0, LABEL_ABOVE_M]), billboard=True,
                          font_size=FONT_PX, scale_invariant=True, color=color(TEXT),
                          text=f"track {person['track_id']} ({person['state']})")
    rgb = FORECAST if person["state"] == "tracked" else OUT_OF_DATE
    steps = [skeleton_lines(pose, rgb, FORECAST_ALPHA * step_alpha(k, horizon), FORECAST_LINE_M)
             for k, pose in enumerate(forecast)]
    volume = forecast_volume(person, radius_key)
    spheres, cylinders = [], []
    for k in range(horizon):  # the bones' cylinders end inside the joints' spheres: together, the capsules
        alpha = VOLUME_ALPHA * step_alpha(k, horizon)
        spheres += [ball(p, 2 * r, rgb, alpha) for p, r in zip(volume.joints.start[k], volume.joints.radius[k])]
        cylinders += [c for a, b, r in zip(volume.bones.start[k], volume.bones.end[k], volume.bones.radius[k])
                      if (c := cylinder(a, b, r, rgb, alpha)) is not None]
    return [SceneEntity(id=observed_id, lines=[skeleton_lines(observed, OBSERVED, 1.0, BONE_LINE_M)], spheres=joints,
                        texts=[label], **common),
            SceneEntity(id=forecast_id, lines=steps, **common),
            SceneEntity(id=volume_id, spheres=spheres, cylinders=cylinders, **common)]


def robot_entities(robot, separations, stamp_ns):
    """The robot (its capsules; lasting until replaced) and the distances of `separations` (node/client/separation.py
    Separation of each person of one forecast) as a text above it (living as long as a person's entities)."""
    capsules = robot.capsules
    stopped = any(s.stop for s in separations)
    rgb = ROBOT_STOPPED if stopped else ROBOT
    spheres, cylinders = [], []
    for start, end, radius in zip(capsules.start, capsules.end, capsules.radius):
        drawn = max(float(radius), POINT_MARKER_M / 2)  # a point, or a link of radius 0, is still seen
        spheres.append(ball(start, 2 * drawn, rgb))
        if (body := cylinder(start, end, drawn, rgb)) is not None:  # a link: a capsule; a point: its sphere alone
            spheres.append(ball(end, 2 * drawn, rgb))
            cylinders.append(body)
    lines = [f"track {s.track_id}: now {s.current_distance_m:.2f} m, forecast min {s.min_distance_m:.2f} m "
             f"at step {s.min_distance_step}" + (f", STOP (S_p {s.protective_distance_m:.2f} m)" if s.stop else "")
             for s in separations] or ["no people"]
    ends = np.concatenate([capsules.start, capsules.end])
    top = ends[ends[:, 2].argmax()]
    text = TextPrimitive(pose=at(top + [0, 0, LABEL_ABOVE_M]), billboard=True, font_size=FONT_PX,
                         scale_invariant=True, color=color(ROBOT_STOPPED if stopped else TEXT), text="\n".join(lines))
    return [SceneEntity(timestamp=timestamp(stamp_ns), frame_id=FRAME_ID, id="robot", spheres=spheres,
                        cylinders=cylinders),
            SceneEntity(timestamp=timestamp(stamp_ns), frame_id=FRAME_ID, id="robot/distance", texts=[text],
                        lifetime=Duration.from_secs(ENTITY_LIFETIME_S))]


def scene_update(body, stamp_ns, robot=None, robot_stop=None, radius_key=WHOLE_BODY):
    """The SceneUpdate of one forecast message's body (node/protocol.py decode's), stamped `stamp_ns`: the people's
    entities (a `lost` one's deleted instead) and, with a robot (node/client/geometry.py Robot, and its RobotStop), the
    robot's; the forecast volumes and distances from `radius_key` (geometry.py forecast_volume)."""
    entities, deletions = [], []
    for person in body["people"]:
        if person["state"] == "lost":
            deletions += [SceneEntityDeletion(timestamp=timestamp(stamp_ns), id=entity_id)
                          for entity_id in person_ids(person["track_id"])]
        else:
            entities += person_entities(person, stamp_ns, radius_key)
    if robot is not None:
        present = [p for p in body["people"] if p["state"] != "lost"]
        entities += robot_entities(robot, [assess(p, robot, robot_stop, body["dt_s"], radius_key) for p in present],
                                   stamp_ns)
    return SceneUpdate(entities=entities, deletions=deletions)


def frame_transforms(body, stamp_ns):
    """A frame `track_<id>` at each present person's pelvis (joint 0), under `world`, stamped `stamp_ns`."""
    return FrameTransforms(transforms=[
        FrameTransform(timestamp=timestamp(stamp_ns), parent_frame_id=FRAME_ID,
                       child_frame_id=f"track_{p['track_id']}", translation=vector(person_array(p, "observed")[0]),
                       rotation=UPRIGHT)
        for p in body["people"] if p["state"] != "lost"])


def plain_json(value):
    """A status body as JSON values: NaN and inf (a coverage not yet scored) become null, which JSON has."""
    if isinstance(value, dict):
        return {str(k): plain_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain_json(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


class View:
    """The Foxglove channels of one view, logging to a WebSocket server and optionally an MCAP file."""

    def __init__(self, host, port, mcap_path=None, robot=None, robot_stop=None, radius_key=WHOLE_BODY):
        self.robot, self.robot_stop, self.radius_key = robot, robot_stop, radius_key
        self._context = foxglove.Context()  # its own, not the SDK's global one: nothing else logs into this view
        try:
            self.server = foxglove.start_server(name="skelcast", host=host, port=port, context=self._context)
        except RuntimeError as exc:  # the SDK's FoxgloveError: the port in use, an unknown host
            raise OSError(f"cannot serve Foxglove on {host}:{port}: {exc}") from None
        self.url = f"ws://{host}:{self.server.port}"
        self._mcap = None
        if mcap_path is not None:  # after the server: a server that cannot start leaves no file behind
            try:
                self._mcap = foxglove.open_mcap(mcap_path, context=self._context)
            except OSError as exc:  # the file exists, its folder does not
                self.server.stop()
                raise OSError(f"cannot write {mcap_path}: {exc}") from None
        self._scene = SceneUpdateChannel(SCENE_TOPIC, context=self._context)
        self._transforms = FrameTransformsChannel(TRANSFORMS_TOPIC, context=self._context)
        self._status = foxglove.Channel(STATUS_TOPIC, schema=STATUS_SCHEMA, context=self._context)
        self.shown = 0

    def show(self, kind, body, stamp_ns):
        """Log one message of the node (a forecast or a status), stamped `stamp_ns`."""
        stamp_ns = int(stamp_ns)
        if kind == "forecast":
            self._scene.log(scene_update(body, stamp_ns, self.robot, self.robot_stop, self.radius_key),
                            log_time=stamp_ns)
            self._transforms.log(frame_transforms(body, stamp_ns), log_time=stamp_ns)
            self.shown += 1
        elif kind == "status":
            self._status.log(plain_json(body), log_time=stamp_ns)

    def close(self):
        self.server.stop()
        if self._mcap is not None:
            self._mcap.close()


POLL_S = 0.05  # how long a live view waits for a forecast before it looks at statuses and the stop flag again


def node_messages(endpoint, timeout_s, stop):
    """Yield (kind, body, arrival on the host clock, epoch ns) of a running node's forecasts (the newest only) and
    statuses (every one) until `stop` is set; TimeoutError when the first forecast does not come within
    timeout_s."""
    forecasts, statuses = subscribe(endpoint, "forecast"), subscribe(endpoint, "status")
    try:
        first = forecasts.receive(timeout_s=timeout_s)
        if first is None:
            raise TimeoutError(f"no forecast from {endpoint} within {timeout_s:g} s (is `skelcast run` publishing "
                               "there?)")
        yield *first, time.time_ns()
        last_ns, warned = time.monotonic_ns(), False
        while not stop.is_set():
            while (status := statuses.receive(timeout_s=0)) is not None:
                yield *status, time.time_ns()
            message = forecasts.receive(timeout_s=POLL_S)
            if message is not None:
                last_ns, warned = time.monotonic_ns(), False
                yield *message, time.time_ns()
            elif not warned and time.monotonic_ns() - last_ns > timeout_s * 1e9:
                log.warning("no forecast from %s for %g s: nobody in view, or the node stopped", endpoint, timeout_s)
                warned = True
    finally:
        forecasts.close()
        statuses.close()


def recorded_forecasts(path):
    """[(publish_ns, body)] of the forecasts a node recorded in a session recording, decoded; RecordingError when
    there are none or one is corrupt."""
    recording = load_recording(path)
    if not recording.forecasts:
        raise RecordingError(f"{path}: no forecasts recorded (a node records its forecasts with [record] path)")
    forecasts = []
    for index, (publish_ns, payload) in enumerate(recording.forecasts):
        try:
            forecasts.append((publish_ns, decode(topic_prefix("forecast") + payload)[1]))
        except WireError as exc:
            raise RecordingError(f"{path}: recorded forecast {index}: {exc}") from None
    return forecasts


def paced(forecasts, rate, stop):
    """Yield ("forecast", body, recorded publish_ns) of recorded forecasts at `rate` times their recorded pace (0: at
    once), until `stop` is set."""
    start, first_ns = time.monotonic(), forecasts[0][0]
    for publish_ns, body in forecasts:
        due_s = (publish_ns - first_ns) / 1e9 / rate if rate else 0.0
        if stop.wait(max(0.0, due_s - (time.monotonic() - start))):
            return
        yield "forecast", body, publish_ns


def run_view(view, messages, stop, seconds=None):
    """Show `messages` ((kind, body, stamp_ns)) in `view` until they end, `stop` is set or `seconds` have passed; then
    keep serving what was shown until `stop` or `seconds`. The number of forecasts shown."""
    if seconds:  # a timer, not a check per message: a silent node must stop too
        timer = threading.Timer(seconds, stop.set)
        timer.daemon = True
        timer.start()
    with closing(messages):  # a live source's sockets close here, whatever stopped the loop
        for kind, body, stamp_ns in messages:
            view.show(kind, body, stamp_ns)
            if stop.is_set():
                break
    if not stop.is_set():
        log.info("%d forecasts shown; serving %s until %s", view.shown, view.url,
                 f"{seconds:g} s have passed" if seconds else "Ctrl-C")
        stop.wait()
    return view.shown


def serve_view(host: str, port: int, mcap_path: Path | None = None, robot: Robot | None = None,
               robot_stop: RobotStop | None = None, endpoint: str | None = None, timeout_s: float = 5.0,
               recording: Path | None = None, rate: float = 1.0, seconds: float | None = None,
               radius_key: str = WHOLE_BODY) -> int:
    """`skelcast view`: a View on `host`:`port` (and `mcap_path`) serving the forecasts of a session recording
    (paced at `rate` times the recorded pace) or of the node at `endpoint`, until SIGINT or SIGTERM or `seconds`,
    its forecast volumes from `radius_key`. The number of forecasts shown."""
    recorded = recorded_forecasts(recording) if recording else None  # a bad file fails before serving
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    view = View(host, port, mcap_path, robot, robot_stop, radius_key)
    log.info("Foxglove WebSocket server on %s (in Foxglove: Open connection, Foxglove WebSocket, this URL)", view.url)
    try:
        messages = paced(recorded, rate, stop) if recorded else node_messages(endpoint, timeout_s, stop)
        return run_view(view, messages, stop, seconds)
    finally:
        view.close()
