"""`skelcast ros2`: the node's forecast stream on the ROS 2 topics a robot's planner reads (the ros2 extra).

A ROS 2 node named `skelcast` subscribes to a running node's ZeroMQ stream (as `skelcast view` does: one socket
for the newest forecast, one for every status; node/client/clients.py `subscribe`, decoded by node/protocol.py) and
publishes, in the config's `[ros2] frame_id`:

- FORECAST_TOPIC (sensor_msgs/msg/PointCloud2): one cloud per forecast message, one point per person x step x
  joint, fields POINT_FIELDS, `header.stamp` the message's `origin_ns` to the nanosecond;
- MARKERS_TOPIC (visualization_msgs/msg/MarkerArray): per person its observed skeleton, one line skeleton per
  forecast step (fading), the radius as a sphere per joint and step, and a label; a lost person's markers are
  deleted, and all of them when the node restarts (a new session);
- DIAGNOSTICS_TOPIC (diagnostic_msgs/msg/DiagnosticArray): with each of the node's statuses, one status named
  DIAGNOSTIC_NAME, its level from the driver's state (health_level), its figures as key-values; STALE when
  no status came for STALE_PERIODS status periods.

All three are published reliable, keep last 10 (ROS 2's default), which subscribers with the default profile
and with the sensor-data profile (best effort) both receive. docs/protocol.md, "ROS 2 topics", is the
reference a planner reads.

A message on the stream that does not decode, or a forecast whose people do not have the shapes of
docs/protocol.md, is counted (`bridge.malformed` in the diagnostics), logged and never published.

The node never imports this module: rclpy is imported here and in node/checks/ros2_bench.py only, and node/cli.py
imports them inside `cmd_ros2` and `cmd_ros2_bench`.
"""

import array
import logging
import time

import numpy as np
import rclpy
from builtin_interfaces.msg import Duration, Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point
from rclpy.qos import QoSProfile
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from skelcast.model.runtime.skeleton import CANONICAL_EDGES
from skelcast.model.runtime.wire import WireError
from skelcast.node.client.clients import subscribe
from skelcast.node.messages import STATUS_TRACK_STATES

NODE_NAME = "skelcast"
FORECAST_TOPIC = "/skelcast/forecast"
MARKERS_TOPIC = "/skelcast/markers"
DIAGNOSTICS_TOPIC = "/diagnostics"
DIAGNOSTIC_NAME = "skelcast"
QOS = QoSProfile(depth=10)  # reliable, volatile, keep last 10: best-effort subscribers match it too

JOINTS = 17
# The cloud's point layout, little-endian and packed (24 bytes); docs/protocol.md has the same table. A later
# field goes after these, so their offsets never move.
POINT_LAYOUT = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("radius", "<f4"), ("track_id", "<u4"), ("step", "<u2"),
                ("joint", "<u2")]
# Issue 29's whole-body set: a point carries it only when the node publishes it (each person's `safety_radius`).
SAFETY_LAYOUT = POINT_LAYOUT + [("safety_radius", "<f4")]
POINT_DATATYPES = {"<f4": PointField.FLOAT32, "<u4": PointField.UINT32, "<u2": PointField.UINT16}
CLOUD_STATES = ("tracked", "coasting")  # a lost person is gone: not in the cloud

BONES = np.array(CANONICAL_EDGES)  # (16, 2): parent, child joint indices
# Longer than the node's gaps between a person's forecasts (40 ms, and 40 ms while coasting), so a person the
# bridge stops hearing about (the node died) disappears from RViz soon.
MARKER_LIFETIME_S = 0.5
OBSERVED = (0.25, 0.55, 1.0, 1.0)  # RGBA
FORECAST = (0.9, 0.2, 0.15)
OUT_OF_DATE = (0.6, 0.6, 0.6)  # a coasting person's forecast
FORECAST_ALPHA, RADIUS_ALPHA = 0.9, 0.12  # of the first step
LAST_STEP_ALPHA = 0.2  # of the first step's: how far the forecast fades by its last step
BONE_LINE_M, FORECAST_LINE_M = 0.02, 0.01
LABEL_M, LABEL_ABOVE_M = 0.12, 0.35  # text height; a label's height above the highest joint
RADIUS_BIN_M = 0.01  # the radius spheres' sizes: each sphere's radius rounded up to a multiple of this
RADIUS_BINS = 1000  # sizes up to 10 m (a larger radius is drawn at 10 m)

# The driver's state (docs/protocol.md, status `driver.state`) as ROS's health convention says it.
DRIVER_LEVELS = {"running": DiagnosticStatus.OK, "reconnecting": DiagnosticStatus.WARN,
                 "stopped": DiagnosticStatus.WARN, "finished": DiagnosticStatus.WARN,
                 "failed": DiagnosticStatus.ERROR}
# Per-step tables (one entry per forecast step), not health figures: left out of the key-values.
NOT_HEALTH = {"schema", "version", "kind", "radius_calibration", "experts"}
STALE_PERIODS = 3  # statuses missed before the diagnostics say STALE
MIN_STALE_S = 3.0
POLL_S = 0.05  # how long the loop waits for a forecast before it reads statuses and checks staleness
# Markers cost several milliseconds of CPU a person (rclpy converts each of its 182 Marker objects), so they go
# out once the stream has been quiet for MARKER_DELAY_S after a cloud (on a busy CPU the cloud's readers run
# first), one person at a time (a cloud waits for one person's at most), each person at most every
# MARKER_PERIOD_S (RViz's 10 Hz; a lost person's DELETE at once).
MARKER_DELAY_S = 0.005
MARKER_PERIOD_S = 0.1
WARN_EVERY_S = 1.0  # malformed messages: at most one warning a second

log = logging.getLogger(__name__)


class MalformedForecast(ValueError):
    """A forecast message that decodes but whose people do not have the shapes of docs/protocol.md."""


def check_frame_id(frame_id):
    """ValueError unless `frame_id` is a frame name tf2 accepts: not empty, no leading slash."""
    if not frame_id or frame_id.startswith("/") or frame_id != frame_id.strip():
        raise ValueError(f"frame_id {frame_id!r} is not a ROS frame name (not empty, no leading '/', no spaces)")


def stamp(ns):
    """builtin_interfaces/Time of epoch ns, exact."""
    return Time(sec=int(ns) // 1_000_000_000, nanosec=int(ns) % 1_000_000_000)


def point_fields(layout):
    """The PointFields of a point layout, offsets as numpy packs them."""
    dtype = np.dtype(layout)
    return [PointField(name=name, offset=dtype.fields[name][1], datatype=POINT_DATATYPES[code], count=1)
            for name, code in layout]


_FIELDS = {tuple(layout): point_fields(layout) for layout in (POINT_LAYOUT, SAFETY_LAYOUT)}


def _array(person, key, shape):
    value = np.asarray(person[key], np.float32)  # float32 already: an exact copy
    if value.shape != shape:
        raise MalformedForecast(f"track {person.get('track_id')}: {key} of shape {value.shape}, expected {shape}")
    return value


def cloud_points(body):
    """(structured points, layout) of a decoded forecast body: its tracked and coasting people, person by person,
    each step's 17 joints together. A point's step is counted from the message's origin: a coasting person's
    forecast starts at its own, older origin, so only its steps still ahead of the message's are kept, numbered
    from it; MalformedForecast when a person's arrays or origin do not fit."""
    try:
        origin_ns, horizon, step_ns = int(body["origin_ns"]), int(body["horizon"]), round(body["dt_s"] * 1e9)
        people = [p for p in body["people"] if p["state"] in CLOUD_STATES]
    except (KeyError, TypeError, ValueError) as exc:
        raise MalformedForecast(f"forecast without a valid {exc}") from None
    layout = SAFETY_LAYOUT if people and all("safety_radius" in p for p in people) else POINT_LAYOUT
    parts = []
    try:
        for person in people:
            _array(person, "observed", (JOINTS, 3))  # the markers draw it
            forecast = _array(person, "forecast", (horizon, JOINTS, 3))
            radius = _array(person, "radius", (horizon, JOINTS))
            lag, off_grid = divmod(origin_ns - int(person["origin_ns"]), step_ns)
            if lag < 0 or off_grid:
                raise MalformedForecast(f"track {person['track_id']}: origin {person['origin_ns']} is not a grid "
                                        f"tick at or before the message's {origin_ns}")
            points = np.empty((max(horizon - lag, 0), JOINTS), np.dtype(layout))
            points["x"], points["y"], points["z"] = np.moveaxis(forecast[lag:], -1, 0)
            points["radius"] = radius[lag:]
            points["track_id"] = person["track_id"]
            points["step"] = np.arange(len(points))[:, None]
            points["joint"] = np.arange(JOINTS)
            if layout is SAFETY_LAYOUT:
                points["safety_radius"] = _array(person, "safety_radius", (horizon, JOINTS))[lag:]
            parts.append(points.reshape(-1))
    except MalformedForecast:
        raise
    except (KeyError, TypeError, ValueError, OverflowError) as exc:  # OverflowError: a negative track id
        raise MalformedForecast(f"a person without a valid {exc}") from None
    return (np.concatenate(parts) if parts else np.empty(0, np.dtype(layout))), layout


def point_cloud(body, frame_id):
    """The PointCloud2 of a decoded forecast body (cloud_points), stamped with its origin_ns."""
    points, layout = cloud_points(body)
    cloud = PointCloud2(height=1, width=len(points), fields=_FIELDS[tuple(layout)], is_bigendian=False,
                        point_step=points.dtype.itemsize, row_step=points.nbytes,
                        is_dense=bool(all(np.isfinite(points[name]).all() for name, code in layout if code == "<f4")))
    cloud.header.stamp, cloud.header.frame_id = stamp(body["origin_ns"]), frame_id
    cloud.data = array.array("B", points.tobytes())  # the array type rclpy keeps: no per-byte check
    return cloud


def step_alpha(step, horizon):
    """1 at the first forecast step, LAST_STEP_ALPHA at the last: later steps are less certain."""
    return 1.0 - (1.0 - LAST_STEP_ALPHA) * step / max(horizon - 1, 1)


def _marker(namespace, marker_id, kind, frame_id, scale, rgba):
    marker = Marker(ns=namespace, id=marker_id, type=kind, action=Marker.ADD, frame_locked=False)
    marker.header.frame_id = frame_id
    marker.pose.orientation.w = 1.0
    marker.scale.x, marker.scale.y, marker.scale.z = scale
    marker.color.r, marker.color.g, marker.color.b, marker.color.a = rgba
    marker.lifetime = Duration(sec=0, nanosec=int(MARKER_LIFETIME_S * 1e9))
    return marker


def _set_points(marker, xyz):
    for point, (x, y, z) in zip(marker.points, xyz.tolist()):
        point.x, point.y, point.z = x, y, z


def _deletion(marker, header_stamp):
    gone = Marker(ns=marker.ns, id=marker.id, action=Marker.DELETE)
    gone.header.frame_id, gone.header.stamp = marker.header.frame_id, header_stamp
    return gone


class PersonMarkers:
    """One person's markers, built once and updated in place (rclpy builds a Marker in about 50 us and converts
    one for publishing in about 20 us, so a person's radius spheres are grouped by size: one SPHERE_LIST per size
    RADIUS_BIN_M apart, each sphere's radius rounded up to its size, the fading per sphere in `colors`).

    Namespaces and ids (derived from the track id alone): `observed` and `label` id = track id; `forecast` id =
    track id x H + step; `radius` id = track id x RADIUS_BINS + size index (radius size index x RADIUS_BIN_M)."""

    def __init__(self, track_id, horizon, frame_id):
        self.track_id, self.horizon, self.frame_id = track_id, horizon, frame_id
        lines = len(BONES) * 2
        self.observed = _marker("observed", track_id, Marker.LINE_LIST, frame_id, (BONE_LINE_M, 0, 0), OBSERVED)
        self.observed.points = [Point() for _ in range(lines)]
        self.label = _marker("label", track_id, Marker.TEXT_VIEW_FACING, frame_id, (0, 0, LABEL_M), (1, 1, 1, 1))
        self.steps = []
        for k in range(horizon):
            step = _marker("forecast", track_id * horizon + k, Marker.LINE_LIST, frame_id, (FORECAST_LINE_M, 0, 0),
                           (*FORECAST, FORECAST_ALPHA * step_alpha(k, horizon)))
            step.points = [Point() for _ in range(lines)]
            self.steps.append(step)
        self.centers = [Point() for _ in range(horizon * JOINTS)]  # step by step, 17 joints each
        self.step_colors = [ColorRGBA(a=RADIUS_ALPHA * step_alpha(k, horizon)) for k in range(horizon)]
        self.sizes = {}  # size index -> its SPHERE_LIST
        self.shown_sizes = set()

    def _spheres(self, size):
        if size not in self.sizes:
            diameter = 2 * size * RADIUS_BIN_M
            self.sizes[size] = _marker("radius", self.track_id * RADIUS_BINS + size, Marker.SPHERE_LIST,
                                       self.frame_id, (diameter, diameter, diameter), (1, 1, 1, 1))
        return self.sizes[size]

    def update(self, person, header_stamp):
        """The markers of one present person map of a decoded forecast, stamped `header_stamp`, and DELETEs for its
        sphere sizes no longer used."""
        observed = np.asarray(person["observed"], np.float64)
        forecast = np.asarray(person["forecast"], np.float64)
        radius = np.asarray(person["radius"], np.float64)
        rgb = FORECAST if person["state"] == "tracked" else OUT_OF_DATE
        _set_points(self.observed, observed[BONES].reshape(-1, 3))
        top = observed[observed[:, 2].argmax()]
        position = self.label.pose.position
        position.x, position.y, position.z = float(top[0]), float(top[1]), float(top[2] + LABEL_ABOVE_M)
        self.label.text = f"track {person['track_id']} ({person['state']})"
        for step, pose in zip(self.steps, forecast):
            _set_points(step, pose[BONES].reshape(-1, 3))
            step.color.r, step.color.g, step.color.b = rgb
        for point, (x, y, z) in zip(self.centers, forecast.reshape(-1, 3).tolist()):
            point.x, point.y, point.z = x, y, z
        for color in self.step_colors:
            color.r, color.g, color.b = rgb
        by_size = {}
        # rounded to a millionth of a size first: a float32 radius on a size (0.1 m) is that size, not the next
        sizes = np.clip(np.ceil(np.round(radius.reshape(-1) / RADIUS_BIN_M, 6)), 1, RADIUS_BINS - 1).astype(int)
        for index, size in enumerate(sizes.tolist()):
            by_size.setdefault(size, []).append(index)
        spheres = []
        for size, indices in by_size.items():
            marker = self._spheres(size)
            marker.points = [self.centers[i] for i in indices]
            marker.colors = [self.step_colors[i // JOINTS] for i in indices]
            spheres.append(marker)
        unused = [_deletion(self.sizes[size], header_stamp) for size in self.shown_sizes - by_size.keys()]
        self.shown_sizes = set(by_size)
        markers = [self.observed, self.label, *self.steps, *spheres]
        for marker in markers:
            marker.header.stamp = header_stamp
        return markers + unused

    def deleted(self, header_stamp):
        """DELETE markers for every marker of this person shown."""
        return [_deletion(m, header_stamp) for m in [self.observed, self.label, *self.steps,
                                                      *(self.sizes[size] for size in self.shown_sizes)]]


class MarkerScene:
    """The people the markers show, across forecast messages and node sessions. `add` takes every forecast (cheap);
    `take` hands out what to publish, a MarkerArray at a time: first what is gone (a lost person's DELETEs, a
    DELETEALL when the node restarted), then one present person's markers (of its newest forecast)."""

    def __init__(self, frame_id):
        self.frame_id, self.session = frame_id, None
        self.people = {}  # track id -> PersonMarkers, every person shown
        self.waiting = {}  # track id -> (person map, header stamp, horizon): the newest of each, not yet drawn
        self.removals = []  # DELETE / DELETEALL markers not yet published

    def add(self, body):
        """Take in one decoded forecast body."""
        header_stamp = stamp(body["origin_ns"])
        if body.get("session") != self.session:
            if self.session is not None:  # the old session's people are gone with it
                clear = Marker(action=Marker.DELETEALL)
                clear.header.frame_id, clear.header.stamp = self.frame_id, header_stamp
                self.removals = [clear]
                self.people.clear()
                self.waiting.clear()
            self.session = body.get("session")
        for person in body["people"]:
            track_id = int(person["track_id"])
            if person["state"] == "lost":
                self.waiting.pop(track_id, None)
                if track_id in self.people:
                    self.removals += self.people.pop(track_id).deleted(header_stamp)
            else:
                self.waiting[track_id] = person, header_stamp, int(body["horizon"])

    def has_removals(self):
        return bool(self.removals)

    def take(self):
        """The next MarkerArray to publish, or None when nothing waits."""
        if self.removals:
            markers, self.removals = self.removals, []
            return MarkerArray(markers=markers)
        if not self.waiting:
            return None
        track_id, (person, header_stamp, horizon) = self.waiting.popitem()
        markers = self.people.get(track_id)
        if markers is None or markers.horizon != horizon:
            markers = self.people[track_id] = PersonMarkers(track_id, horizon, self.frame_id)
        return MarkerArray(markers=markers.update(person, header_stamp))


def health_level(status):
    """(level, message) of a decoded status body: from the driver's state (running OK, failed ERROR, otherwise
    WARN), and WARN too while the node drops all its input (status `input.state` starved)."""
    driver = status.get("driver") or {}
    state = driver.get("state")
    level = DRIVER_LEVELS.get(state, DiagnosticStatus.WARN)
    message = f"driver {state}" + (f": {driver['last_error']}" if level != DiagnosticStatus.OK and
                                   driver.get("last_error") else "")
    input_health = status.get("input") or {}
    if input_health.get("state") == "starved":
        level = max(level, DiagnosticStatus.WARN)
        message += f"; input starved: {input_health.get('reason', '')}"
    tracks = status.get("tracks") or {}
    return level, message + ", " + ", ".join(f"{tracks.get(s, 0)} {s}" for s in STATUS_TRACK_STATES)


def _text(value):
    return f"{value:.6g}" if isinstance(value, float) else str(value)


def key_values(status, prefix=""):
    """(key, text) of a status body's figures, nested maps as `driver.state`, per-step tables left out; every track
    state present, 0 when none."""
    if not prefix:
        status = {**status, "tracks": dict.fromkeys(STATUS_TRACK_STATES, 0) | (status.get("tracks") or {})}
    for key, value in status.items():
        if not prefix and key in NOT_HEALTH:
            continue
        if isinstance(value, dict):
            yield from key_values(value, f"{prefix}{key}.")
        elif not isinstance(value, (list, np.ndarray)):
            yield f"{prefix}{key}", _text(value)


class Bridge:
    """The ROS 2 side: the node's publishers and what the bridge counts."""

    def __init__(self, node, endpoint, frame_id, stale_after_s):
        self.node, self.endpoint, self.frame_id, self.stale_after_s = node, endpoint, frame_id, stale_after_s
        self.cloud_publisher = node.create_publisher(PointCloud2, FORECAST_TOPIC, QOS)
        self.marker_publisher = node.create_publisher(MarkerArray, MARKERS_TOPIC, QOS)
        self.diagnostics_publisher = node.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, QOS)
        self.scene = MarkerScene(frame_id)
        self._markers_due = time.monotonic()  # when the next person's markers may go out
        self.published = self.malformed = 0
        self.last_malformed, self.hardware_id = "", ""
        self._warned_at = -WARN_EVERY_S
        self._heard_at = self._stale_at = time.monotonic()

    def forecast(self, body):
        """Publish one decoded forecast's cloud (what a planner waits for); its markers wait (publish_markers)."""
        try:
            cloud = point_cloud(body, self.frame_id)
        except MalformedForecast as exc:
            self.refuse(exc)
            return
        self.cloud_publisher.publish(cloud)
        self.published += 1
        self.hardware_id = str(body.get("source", ""))
        self.scene.add(body)

    def markers_due_in(self):
        """Seconds until markers are due (0: now; a removal is due at once), None when none wait."""
        if self.scene.has_removals():
            return 0.0
        return max(0.0, self._markers_due - time.monotonic()) if self.scene.waiting else None

    def publish_markers(self):
        """Publish the next MarkerArray the scene hands out (removals, or one person's)."""
        removal = self.scene.has_removals()
        markers = self.scene.take()
        if markers is not None:
            self.marker_publisher.publish(markers)
        if not removal and not self.scene.waiting:  # every person drawn: the next round after the period
            self._markers_due = time.monotonic() + MARKER_PERIOD_S

    def status(self, body):
        """Publish the diagnostics of one decoded status."""
        self._heard_at = time.monotonic()
        level, message = health_level(body)
        self.publish_diagnostics(level, message, list(key_values(body)))

    def refuse(self, error):
        """Count a malformed message (never published) and warn, at most once a second."""
        self.malformed += 1
        self.last_malformed = str(error)
        if time.monotonic() - self._warned_at >= WARN_EVERY_S:
            self._warned_at = time.monotonic()
            log.warning("malformed message from %s not published (%d so far): %s", self.endpoint, self.malformed,
                        error)

    def check_stale(self):
        """While no status comes, say so as a STALE status, once per stale_after_s."""
        now = time.monotonic()
        if now - self._heard_at >= self.stale_after_s and now - self._stale_at >= self.stale_after_s:
            self._stale_at = now
            self.publish_diagnostics(DiagnosticStatus.STALE, f"no status from {self.endpoint} for "
                                     f"{now - self._heard_at:.0f} s (is `skelcast run` publishing there?)", [])

    def publish_diagnostics(self, level, message, values):
        values = values + [("bridge.endpoint", self.endpoint), ("bridge.clouds_published", str(self.published)),
                           ("bridge.malformed", str(self.malformed)), ("bridge.last_malformed", self.last_malformed)]
        status = DiagnosticStatus(level=level, name=DIAGNOSTIC_NAME, message=message, hardware_id=self.hardware_id,
                                  values=[KeyValue(key=k, value=v) for k, v in values])
        diagnostics = DiagnosticArray(status=[status])
        diagnostics.header.stamp = self.node.get_clock().now().to_msg()
        self.diagnostics_publisher.publish(diagnostics)


def _read(subscriber, timeout_s, handle, bridge):
    """Read one message of `subscriber` into `handle`; a message that does not decode is refused. Whether one came."""
    try:
        message = subscriber.receive(timeout_s=timeout_s)
    except WireError as exc:
        bridge.refuse(exc)
        return True
    if message is None:
        return False
    handle(message[1])
    return True


def run_bridge(endpoint, frame_id, status_every_s, ros_args, stop):
    """Bridge the node at `endpoint` to ROS 2 until `stop` is set; (clouds published, malformed messages).

    `ros_args` are ROS's own arguments (`-r from:=to`, `-p name:=value`, `--log-level`), as after `--ros-args`.
    A node that is not there yet, stops or restarts is waited for: ZeroMQ reconnects by itself. `frame_id` is
    taken as it is (check_frame_id it first)."""
    rclpy.init(args=["skelcast", "--ros-args", *ros_args], signal_handler_options=SignalHandlerOptions.NO)
    try:
        # No parameter services: nothing spins this node (its publishers need no executor), so a parameter
        # request would hang instead of failing.
        node = rclpy.create_node(NODE_NAME, start_parameter_services=False)
        bridge = Bridge(node, endpoint, frame_id, max(STALE_PERIODS * status_every_s, MIN_STALE_S))
        forecasts, statuses = subscribe(endpoint, "forecast"), subscribe(endpoint, "status")
        log.info("bridging %s to ROS 2 node %s (ROS_DOMAIN_ID %s): %s, %s, %s in frame %r", endpoint,
                 node.get_fully_qualified_name(), node.context.get_domain_id(), FORECAST_TOPIC, MARKERS_TOPIC,
                 DIAGNOSTICS_TOPIC, frame_id)
        try:
            while not stop.is_set():
                due_in = bridge.markers_due_in()
                wait_s = POLL_S if due_in is None else min(POLL_S, max(MARKER_DELAY_S, due_in))
                if not _read(forecasts, wait_s, bridge.forecast, bridge) and bridge.markers_due_in() == 0.0:
                    bridge.publish_markers()
                while _read(statuses, 0, bridge.status, bridge):
                    pass
                bridge.check_stale()
        finally:
            forecasts.close()
            statuses.close()
            node.destroy_node()
    finally:
        rclpy.try_shutdown()
    return bridge.published, bridge.malformed
