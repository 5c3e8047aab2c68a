"""The node put together from a loaded config: driver, sensor transform, model, publisher, recorder.

`skelcast run` and `skelcast record` build what they run here. Each driver's settings are a dataclass in
drivers/settings.py, built and range-checked with the rest of config.toml by `load_config`; a driver module is
imported only when its kind is asked for, so a node without depthai installed runs the other drivers. Problems
are named by their config key: DriverError for a [driver] key, ConfigError for [publish], FileExistsError for a
recording that would be overwritten.
"""

import logging
import time
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from skelcast.drivers.base import Driver, SensorTransform
from skelcast.node.config import Config, ConfigError

if TYPE_CHECKING:  # imported when a node is built: a driver-only command needs neither
    from skelcast.node.runner import Node
    from skelcast.node.transport import Publisher

log = logging.getLogger("skelcast")


def build_driver(config: Config, driver_kind: str | None = None,
                 port: str | None = None) -> tuple[Driver, SensorTransform]:
    """(driver, its frame -> the world frame) of a config's [driver] table (`driver_kind` overrides its kind,
    `port` its serial_port)."""
    settings = config.driver
    if port:
        settings = replace(settings, serial=replace(settings.serial, port=port))
    return settings.make_driver(driver_kind)


def recording_path(template: str, start_ns: int) -> Path:
    """A new recording's path from a template ("{start}" = UTC start time); an existing file is refused."""
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(start_ns / 1e9))
    path = Path(template.replace("{start}", stamp))
    if path.exists():
        raise FileExistsError(f"{path} exists: a recording is never overwritten")
    return path


def forecast_settings(config: Config) -> dict:
    """The Node keywords of a config that shape what it publishes (windows, radius, mixture, whole-body set), which
    a replay check needs as `skelcast run` has them."""
    return {key: getattr(config.node, key) for key in (
        "max_gap_s", "min_history", "radius_target_coverage", "radius_learning_rate", "expert_learning_rate",
        "expert_memory_s")} | {"miss_rate": config.safety.miss_rate}


def build_node(config: Config, driver_kind: str | None = None, port: str | None = None) -> tuple["Node", "Publisher"]:
    """(node, its publisher, bound) of a config: driver, model, publisher, transform, recorder."""
    from skelcast.model.data.recording import RecordingWriter
    from skelcast.node.forecaster import PositionsForecaster
    from skelcast.node.runner import Node
    from skelcast.node.transport import Publisher, parse_udp_target

    driver, transform = build_driver(config, driver_kind, port)
    forecaster = PositionsForecaster(config.model.path, threads=config.model.threads)
    try:
        targets = [parse_udp_target(target) for target in config.publish.udp_targets]
    except ValueError as exc:
        raise ConfigError(f"[publish] {exc}") from None
    publisher = Publisher(config.publish.endpoint, udp_targets=targets)
    recorder = None
    if config.record.path:  # last: a start that fails must leave no file behind
        try:
            path = recording_path(config.record.path, time.time_ns())
            recorder = RecordingWriter(path, {"origin": f"skelcast run, driver {driver.name}", "model": forecaster.name,
                                              "model_sha256": forecaster.sha256}, remove_if_empty=True)
        except OSError:
            publisher.close()
            raise
        log.info("recording input frames and forecasts to %s", path)
    node = Node(driver, forecaster, publisher, transform, config.node, config.safety, recorder=recorder)
    return node, publisher


def record_frames(driver: Driver, transform: SensorTransform, writer) -> int:
    """Write every frame of `driver`, moved to the world frame by `transform`, until it ends; the count."""
    count = 0
    for frame in driver.frames():
        frame.positions, frame.frame_id = transform.apply(frame.positions), "world"
        writer.write(frame, publish_time_ns=time.time_ns())
        count += 1
    return count
