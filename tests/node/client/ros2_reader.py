"""A ROS 2 reader of `skelcast ros2`'s topics in a process of its own, for tests/node/client/test_ros2.py: every message it
receives is one JSON line on stdout, its topic, the profile it came by, when it arrived and its serialized bytes
(raw: decoding is left to the test, so this reader keeps up on a loaded machine). The forecast topic is read twice,
with the default profile (reliable, keep last 10) and the sensor-data profile (best effort). Run with ROS_DOMAIN_ID
set; SIGTERM or SIGINT ends it (rclpy's own handlers)."""

import base64
import json
import sys
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import ExternalShutdownException
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from sensor_msgs.msg import PointCloud2
from visualization_msgs.msg import MarkerArray

TOPICS = [("forecast", "default", PointCloud2, "/skelcast/forecast", QoSProfile(depth=10)),
          ("forecast", "sensor_data", PointCloud2, "/skelcast/forecast", qos_profile_sensor_data),
          ("markers", "default", MarkerArray, "/skelcast/markers", QoSProfile(depth=10)),
          ("diagnostics", "default", DiagnosticArray, "/diagnostics", QoSProfile(depth=10))]


def emit(line):
    print(json.dumps(line | {"received_ns": time.time_ns()}), flush=True)


def main():
    rclpy.init()
    node = rclpy.create_node("skelcast_test_reader")
    for topic, profile, message_type, name, qos in TOPICS:
        node.create_subscription(message_type, name, lambda raw, topic=topic, profile=profile: emit(
            {"topic": topic, "profile": profile, "raw": base64.b64encode(raw).decode()}), qos, raw=True)
    emit({"topic": "ready"})
    try:
        rclpy.spin(node)
    except ExternalShutdownException:
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
