"""The node put together from a loaded config: driver, sensor transform, model, publisher, recorder.

`skelcast run` and `skelcast record` build what they run here. Each driver's settings are a dataclass in
the driver's own file (ReplaySettings, SerialSettings, DepthAISettings), built and checked from the
[driver] section there; a driver module is imported only when its kind is asked for, so a node without
depthai installed runs the other drivers. Problems are named by their config key: DriverError for a
[driver] key, ConfigError for [publish], FileExistsError for a recording that would be overwritten.
"""

import logging
import time
from dataclasses import replace
from pathlib import Path

from skelcast.drivers.base import DriverError, SensorTransform
from skelcast.node.config import ConfigError

log = logging.getLogger("skelcast")

DRIVERS = ("replay", "serial", "depthai")


def build_driver(config, driver_kind=None, port=None):
    """(driver, sensor-to-world transform) of a config's [driver] section; `port` overrides serial_port."""
    d = config["driver"]
    kind = driver_kind or d["kind"]
    placement = SensorTransform.from_config(d["sensor_rpy_deg"], d["sensor_xyz_m"])
    if kind == "replay":
        from skelcast.drivers.replay import ReplayDriver, ReplaySettings

        settings = ReplaySettings.from_config(d)
        return ReplayDriver(settings.recording, rate=settings.rate, loop=settings.loop), placement
    if kind == "serial":
        from skelcast.drivers.serial_bridge import SerialBridgeDriver, SerialSettings

        settings = SerialSettings.from_config(d)
        settings = replace(settings, port=port) if port else settings
        return SerialBridgeDriver(settings.port, settings.baud, settings.joint_map), placement
    if kind == "depthai":
        try:
            from skelcast.drivers.depthai_pose import DepthAIPoseDriver, DepthAISettings
        except ImportError as exc:
            raise DriverError(f"the depthai driver needs the depthai package ({exc}): pip install depthai") from None
        settings = DepthAISettings.from_config(d)
        return DepthAIPoseDriver(settings), settings.camera_transform().then(placement)
    raise DriverError(f"unknown driver {kind!r}: this build has {', '.join(DRIVERS)}")


def recording_path(template, start_ns):
    """A new recording's path from a template ("{start}" = UTC start time); an existing file is refused."""
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(start_ns / 1e9))
    path = Path(template.replace("{start}", stamp))
    if path.exists():
        raise FileExistsError(f"{path} exists: a recording is never overwritten")
    return path


def forecast_settings(config):
    """The Node keywords of a config that shape what it publishes (windows, radius, mixture, whole-body set), which
    a replay check needs as `skelcast run` has them."""
    n = config["node"]
    return {key: n[key] for key in ("max_gap_s", "min_history", "radius_target_coverage", "radius_learning_rate",
                                    "expert_learning_rate", "expert_memory_s")} | {
        "miss_rate": config["safety"]["miss_rate"]}


def build_node(config, driver_kind=None, port=None):
    """(node, its publisher, bound) of a config: driver, model, publisher, transform, recorder."""
    from skelcast.model.data.recording import RecordingWriter
    from skelcast.node.forecaster import PositionsForecaster
    from skelcast.node.plausibility import Plausibility
    from skelcast.node.runner import Node
    from skelcast.node.transport import Publisher, parse_udp_target

    n = config["node"]
    driver, transform = build_driver(config, driver_kind, port)
    forecaster = PositionsForecaster(config["model"]["path"], threads=config["model"]["threads"])
    try:
        targets = [parse_udp_target(target) for target in config["publish"]["udp_targets"]]
    except ValueError as exc:
        raise ConfigError(f"[publish] {exc}") from None
    publisher = Publisher(config["publish"]["endpoint"], udp_targets=targets)
    recorder = None
    if config["record"]["path"]:  # last: a start that fails must leave no file behind
        try:
            path = recording_path(config["record"]["path"], time.time_ns())
            recorder = RecordingWriter(path, {"origin": f"skelcast run, driver {driver.name}", "model": forecaster.name,
                                              "model_sha256": forecaster.sha256}, remove_if_empty=True)
        except OSError:
            publisher.close()
            raise
        log.info("recording input frames and forecasts to %s", path)
    node = Node(driver, forecaster, publisher, transform, coast_after_s=n["coast_after_s"],
                lost_after_s=n["lost_after_s"], max_age_s=n["max_age_s"], status_every_s=n["status_every_s"],
                recorder=recorder, state_path=n["state_path"], **forecast_settings(config),
                plausibility=Plausibility(n["workspace_xy_m"], n["workspace_z_min_m"], n["workspace_z_max_m"],
                                          n["max_joint_speed_m_s"]))
    return node, publisher


def record_frames(driver, transform, writer):
    """Write every frame of `driver`, moved to the world frame by `transform`, until it ends; the count."""
    count = 0
    for frame in driver.frames():
        frame.positions, frame.frame_id = transform.apply(frame.positions), "world"
        writer.write(frame, publish_time_ns=time.time_ns())
        count += 1
    return count
