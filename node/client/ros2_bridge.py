"""`skelcast ros2`: the node's forecast stream on the ROS 2 topics a robot's planner reads (the ros2 extra).

A ROS 2 node named `skelcast` subscribes to a running node's ZeroMQ stream (as `skelcast view` does: one socket
for the newest forecast, one for every status; node/client/clients.py `subscribe`, decoded by node/protocol.py) and
publishes, in the config's `[ros2] frame_id`:

- FORECAST_TOPIC (sensor_msgs/msg/PointCloud2): one cloud per forecast message, one point per person x step x
  joint (node/client/ros2_cloud.py), `header.stamp` the message's `origin_ns` to the nanosecond;
- MARKERS_TOPIC (visualization_msgs/msg/MarkerArray): per person its observed skeleton, one line skeleton per
  forecast step (fading), the radius as a sphere per joint and step, and a label; a lost person's markers are
  deleted, and all of them when the node restarts (a new session) (node/client/ros2_markers.py);
- DIAGNOSTICS_TOPIC (diagnostic_msgs/msg/DiagnosticArray): with each of the node's statuses, one status named
  DIAGNOSTIC_NAME, its level from the driver's state (health_level), its figures as key-values; STALE when
  no status came for STALE_PERIODS status periods.

All three are published reliable, keep last 10 (ROS 2's default), which subscribers with the default profile
and with the sensor-data profile (best effort) both receive. docs/protocol.md, "ROS 2 topics", is the
reference a planner reads.

A message on the stream that does not decode, or a forecast whose people do not have the shapes of
docs/protocol.md, is counted (`bridge.malformed` in the diagnostics), logged and never published.

The node never imports this module: rclpy and the ROS message packages are imported only here, in
ros2_cloud.py and ros2_markers.py beside it, and in node/checks/ros2_bench.py; the CLI imports them only
when `skelcast ros2` or `skelcast ros2-bench` runs.
"""

import logging
import time

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.qos import QoSProfile
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import PointCloud2
from visualization_msgs.msg import MarkerArray

from skelcast.model.runtime.wire import WireError
from skelcast.node.client.clients import subscribe
from skelcast.node.client.ros2_cloud import MalformedForecast, point_cloud
from skelcast.node.client.ros2_markers import MarkerScene
from skelcast.node.messages import STATUS_TRACK_STATES

NODE_NAME = "skelcast"
FORECAST_TOPIC = "/skelcast/forecast"
MARKERS_TOPIC = "/skelcast/markers"
DIAGNOSTICS_TOPIC = "/diagnostics"
DIAGNOSTIC_NAME = "skelcast"
QOS = QoSProfile(depth=10)  # reliable, volatile, keep last 10: best-effort subscribers match it too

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


def check_frame_id(frame_id):
    """ValueError unless `frame_id` is a frame name tf2 accepts: not empty, no leading slash."""
    if not frame_id or frame_id.startswith("/") or frame_id != frame_id.strip():
        raise ValueError(f"frame_id {frame_id!r} is not a ROS frame name (not empty, no leading '/', no spaces)")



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
        self.published = self.malformed = self.skipped = 0
        self._last = (None, None)  # (session, seq) of the newest forecast read
        self.last_malformed, self.hardware_id = "", ""
        self._warned_at = -WARN_EVERY_S
        self._heard_at = self._stale_at = time.monotonic()

    def forecast(self, body):
        """Publish one decoded forecast's cloud (what a planner waits for); its markers wait (publish_markers)."""
        self.count_skipped(body.get("session"), body.get("seq"))
        try:
            cloud = point_cloud(body, self.frame_id)
        except MalformedForecast as exc:
            self.refuse(exc)
            return
        self.cloud_publisher.publish(cloud)
        self.published += 1
        self.hardware_id = str(body.get("source", ""))
        self.scene.add(body)

    def count_skipped(self, session, seq):
        """Count the forecasts of a session that never reached the bridge: it reads the newest only, so one it
        was late for gives way to the next, and the gap in `seq` says how many. A new session starts again."""
        last_session, last_seq = self._last
        if not isinstance(seq, int):
            return
        if session == last_session and isinstance(last_seq, int) and seq > last_seq + 1:
            self.skipped += seq - last_seq - 1
        self._last = (session, seq)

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
                           ("bridge.forecasts_skipped", str(self.skipped)),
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
    """Bridge the node at `endpoint` to ROS 2 until `stop` is set; (clouds published, malformed messages, forecasts
    skipped).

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
    return bridge.published, bridge.malformed, bridge.skipped
