"""`skelcast ros2-bench`: the ROS 2 bridge's latency, ZeroMQ message to ROS message, on this machine.

Forecast messages of the node's shapes (the demo clip's poses, one person or more) go out at 25 Hz on a ZeroMQ
PUB socket here, into a `skelcast ros2` process; a ROS 2 subscriber here (the default profile) notes when each
cloud arrives. A message's latency is that arrival minus the moment just before it was sent, both on this host's
clock, so it holds ZeroMQ, the bridge's decoding and cloud, DDS and the subscriber's own executor. Both ends run
on a ROS_DOMAIN_ID of their own with localhost-only discovery: the made-up people never reach a robot's graph.

Then two floors under that figure, the same clouds published by rclpy to the same subscriber without ZeroMQ and
the bridge: from another process (one DDS hop between processes, the least any bridge or planner in a process of
its own pays) and from this process (DDS, rclpy and this machine's scheduling alone).
"""

import json
import os
import platform
import random
import re
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile
from rclpy.utilities import get_rmw_implementation_identifier
from sensor_msgs.msg import PointCloud2

from skelcast.model.data.demo_clip import DEMO_CLIP
from skelcast.model.data.recording import load_frames
from skelcast.model.runtime.rate import FRAME_NS
from skelcast.node.client.ros2_bridge import FORECAST_TOPIC, QOS
from skelcast.node.client.ros2_cloud import point_cloud
from skelcast.node.messages import Forecast, Person
from skelcast.node.protocol import decode
from skelcast.node.transport import Publisher

RATE_HZ = 25.0
FIRST_CLOUD_S = 60.0  # for the bridge to start and DDS to match it with the subscriber here
FLOOR_TOPIC = "/skelcast_bench/floor"
PROCESS_FLOOR_TOPIC = "/skelcast_bench/process_floor"


def bench_messages(count: int, people: int, first_origin_ns: int) -> list[tuple[int, bytes]]:
    """[(origin_ns, encoded forecast)]: `count` messages 40 ms apart, each with `people` tracked people whose
    poses walk along the demo clip (a person a metre to the side of the previous one)."""
    poses = np.stack([f.positions for f in load_frames(DEMO_CLIP)])
    out = []
    for i in range(count):
        origin_ns = first_origin_ns + i * FRAME_NS
        k = i % (len(poses) - 11)
        crowd = [Person(track_id=p, state="tracked", last_seen_ns=origin_ns, observed=poses[k] + [0, p, 0],
                        confidence=np.ones(17, np.float32), imputed=np.zeros(17, bool),
                        forecast=poses[k + 1:k + 11] + np.float32([0, p, 0]),
                        radius=np.full((10, 17), 0.1, np.float32), origin_ns=origin_ns) for p in range(people)]
        out.append((origin_ns, Forecast(origin_ns=origin_ns, seq=i, publish_ns=time.time_ns(), session="ros2-bench",
                                        source="ros2-bench", horizon=10, model={"name": "bench", "sha256": ""},
                                        people=crowd).encode()))
    return out


def free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp://127.0.0.1:{s.getsockname()[1]}"


def machine() -> str:
    cpuinfo = Path("/proc/cpuinfo")
    names = [line.split(":", 1)[1].strip() for line in (cpuinfo.read_text().splitlines() if cpuinfo.exists() else [])
             if line.startswith("model name")]
    return f"{os.cpu_count()} CPUs ({names[0] if names else platform.processor()}), Python {platform.python_version()}"


def send_paced(messages: Sequence[tuple[int, object]], send: Callable[[object], None]) -> dict[int, int]:
    """Call send(message) for each (origin_ns, message) at RATE_HZ; {origin_ns: host time just before}."""
    sent, start = {}, time.monotonic()
    for i, (origin_ns, message) in enumerate(messages):
        time.sleep(max(0.0, start + i / RATE_HZ - time.monotonic()))
        sent[origin_ns] = time.time_ns()
        send(message)
    time.sleep(1.0)  # the last ones arrive
    return sent


def publish_floor(count: int, people: int, first_origin_ns: int) -> None:
    """A floor process's part: the bench's clouds published by rclpy at RATE_HZ once the subscriber is matched; prints
    (JSON) {origin_ns: host time just before each publish}."""
    rclpy.init()
    node = rclpy.create_node("skelcast_ros2_bench_floor")
    publisher = node.create_publisher(PointCloud2, PROCESS_FLOOR_TOPIC, QOS)
    clouds = [(origin_ns, point_cloud(decode(message)[1], "world"))
              for origin_ns, message in bench_messages(count, people, first_origin_ns)]
    deadline = time.monotonic() + FIRST_CLOUD_S
    while publisher.get_subscription_count() == 0 and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.5)  # matched both ways before the first
    print(json.dumps(send_paced(clouds, publisher.publish)), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()


def process_floor(count: int, people: int, first_origin_ns: int) -> dict[int, int]:
    """{origin_ns: host time just before} of a publish_floor process's clouds."""
    code = (f"from skelcast.node.checks.ros2_bench import publish_floor; "
            f"publish_floor({count}, {people}, {first_origin_ns})")
    result = subprocess.run([sys.executable, "-c", code], check=False, capture_output=True, text=True,
                            timeout=FIRST_CLOUD_S + count / RATE_HZ + 30)
    if result.returncode != 0:
        raise RuntimeError(f"the floor process failed: {result.stderr[-2000:]}")
    return {int(origin_ns): sent for origin_ns, sent in json.loads(result.stdout.splitlines()[-1]).items()}


def percentiles(sent: dict[int, int], arrivals: dict[int, int]) -> str:
    latencies = np.array([(arrivals[o] - t) / 1e6 for o, t in sent.items() if o in arrivals])
    if not len(latencies):
        raise RuntimeError("no cloud arrived while measuring")
    return (f"{len(sent)} sent at {RATE_HZ:g} Hz, {len(latencies)} received; latency p50 "
            f"{np.percentile(latencies, 50):.2f} ms, p99 {np.percentile(latencies, 99):.2f} ms, max "
            f"{latencies.max():.2f} ms")


def run_ros2_bench(count: int, people: int, config: str | Path | None = None) -> str:
    """Send `count` forecasts of `people` people through a `skelcast ros2` process, then the same clouds straight
    from rclpy; the figures as text."""
    os.environ.update(ROS_DOMAIN_ID=str(random.randint(1, 101)), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                      ROS_STATIC_PEERS="")
    endpoint, arrivals, floor_arrivals, process_floor_arrivals = free_endpoint(), {}, {}, {}
    rclpy.init()
    node = rclpy.create_node("skelcast_ros2_bench")
    for topic, into in ((FORECAST_TOPIC, arrivals), (FLOOR_TOPIC, floor_arrivals),
                        (PROCESS_FLOOR_TOPIC, process_floor_arrivals)):
        node.create_subscription(PointCloud2, topic, lambda cloud, into=into: into.setdefault(
            cloud.header.stamp.sec * 1_000_000_000 + cloud.header.stamp.nanosec, time.time_ns()), QoSProfile(depth=10))
    floor = node.create_publisher(PointCloud2, FLOOR_TOPIC, QOS)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin)
    spinner.start()
    publisher = Publisher(endpoint)
    with tempfile.TemporaryFile("w+") as log:
        bridge = subprocess.Popen([sys.executable, "-m", "skelcast.node", "ros2", "--endpoint", endpoint,
                                   *(["--config", str(config)] if config else [])], stdout=log,
                                  stderr=subprocess.STDOUT)
        try:
            first_origin_ns = (time.time_ns() // FRAME_NS) * FRAME_NS
            warm_up = bench_messages(1, people, first_origin_ns - FRAME_NS)[0]
            deadline = time.monotonic() + FIRST_CLOUD_S
            while warm_up[0] not in arrivals:  # the bridge is up and matched: from here on none is lost to joining
                if time.monotonic() > deadline or bridge.poll() is not None:
                    log.seek(0)
                    raise RuntimeError(f"no cloud from `skelcast ros2` within {FIRST_CLOUD_S:g} s: "
                                       f"{log.read()[-2000:]}")
                publisher.send(warm_up[1])
                time.sleep(0.1)
            messages = bench_messages(count, people, first_origin_ns)
            sent = send_paced(messages, publisher.send)
        finally:
            bridge.terminate()
            bridge.wait(timeout=30)
            publisher.close()
            log.seek(0)
            skipped = re.search(r"(\d+) forecasts skipped", log.read())
    try:
        while floor.get_subscription_count() == 0:  # both ends are in this process: matched within moments
            time.sleep(0.01)
        clouds = [(origin_ns, point_cloud(decode(message)[1], "world")) for origin_ns, message in messages]
        floor_sent = send_paced(clouds, floor.publish)
        process_floor_sent = process_floor(count, people, first_origin_ns)
        load = os.getloadavg()[0]
    finally:
        executor.shutdown()  # spin returns
        spinner.join()
        node.destroy_node()
        rclpy.try_shutdown()
    return (f"ZeroMQ message -> ROS 2 message (PointCloud2 of {people} people, {people * 170} points, through "
            f"`skelcast ros2` to a subscriber with the default profile in another process): "
            f"{percentiles(sent, arrivals)}; the bridge skipped "
            f"{skipped[1] if skipped else 'an unknown number'} (read newest-only, a newer forecast came first)\n"
            f"floor between processes: the same clouds from an rclpy publisher in another process (no ZeroMQ, no "
            f"bridge): {percentiles(process_floor_sent, process_floor_arrivals)}\n"
            f"floor in one process: the same clouds from an rclpy publisher in the subscriber's own process (no ZeroMQ, no bridge): "
            f"{percentiles(floor_sent, floor_arrivals)}\n"
            f"on {machine()}, {get_rmw_implementation_identifier()}, ROS_DOMAIN_ID {os.environ['ROS_DOMAIN_ID']} "
            f"localhost only; load average {load:.2f} at the end")
