"""Each driver's settings, one frozen dataclass per device, and the factory that builds the configured driver.

A device's settings are the keys of config.toml's [driver] table that start with its `prefix` (the replay
driver's have none: recording, rate, loop); the table's own keys are the driver kind and the sensor-to-world
transform (`DriverSettings`). Names, types and ranges are here, the values only in config.toml: node/config.py
builds these once when it loads the file. This module imports no hardware library, so a config is checked where
depthai or pyserial is not installed; `DriverSettings.make_driver`, the factory, imports a driver's module only
when it builds that driver (by name, so this module depends on none of them).
"""

import importlib
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, ClassVar

import numpy as np

from skelcast.drivers.base import Driver, DriverError, SensorTransform
from skelcast.model.runtime.settings import Allowed

# The fastest USB link an OAK device may use (drivers/depthai_pose.py USB_SPEEDS maps each to depthai's).
USB_SPEED_NAMES = ("high", "super", "super-plus")


class DeviceSettings:
    """What every device's settings have: the driver kind they configure, their keys' prefix in [driver], the
    driver class they build ("module.Class", its `from_settings`) and the package it needs beyond the core's."""

    kind: ClassVar[str]
    prefix: ClassVar[str]
    driver: ClassVar[str]
    package: ClassVar[str | None] = None

    def check(self) -> None:
        """DriverError naming a [driver] key these settings cannot be used with (beyond its type and range)."""

    def camera_transform(self) -> SensorTransform:
        """The driver's own frame -> the frame the [driver] sensor transform starts from."""
        return SensorTransform.identity()


@dataclass(frozen=True)
class ReplaySettings(DeviceSettings):
    """[driver] recording, rate, loop: a recording played as a live source (drivers/replay.py)."""

    kind: ClassVar[str] = "replay"
    prefix: ClassVar[str] = ""
    driver: ClassVar[str] = "skelcast.drivers.replay.ReplayDriver"

    recording: Path  # a recording (MCAP) or a Human3.6M / CMU text file
    rate: Annotated[float, Allowed(0.0, 100.0)]  # 1.0 = real time, 0 = as fast as frames can be read
    loop: bool


@dataclass(frozen=True)
class SerialSettings(DeviceSettings):
    """[driver] serial_*: a serial mocap bridge (drivers/serial_bridge.py, wire format in docs/protocol.md)."""

    kind: ClassVar[str] = "serial"
    prefix: ClassVar[str] = "serial_"
    driver: ClassVar[str] = "skelcast.drivers.serial_bridge.SerialBridgeDriver"

    port: str
    baud: Annotated[int, Allowed(1200, 12_000_000)]
    # Entry i: the wire joint that is canonical joint i (a wire frame has at most 64 joints, docs/protocol.md).
    joint_map: Annotated[tuple[int, ...], Allowed(0, 63, length=17)]


@dataclass(frozen=True)
class DepthAISettings(DeviceSettings):
    """[driver] depthai_*: YOLOv8-pose with stereo depth on an OAK camera (drivers/depthai_pose.py)."""

    kind: ClassVar[str] = "depthai"
    prefix: ClassVar[str] = "depthai_"
    driver: ClassVar[str] = "skelcast.drivers.depthai_pose.DepthAIPoseDriver"
    package: ClassVar[str] = "depthai"

    model: str  # a Luxonis zoo slug
    archive: Annotated[Path | None, Allowed(may_be_empty=True)]  # a local NN archive (offline), used instead
    device_id: str  # "" = the first device found
    usb_speed: Annotated[str, Allowed(choices=USB_SPEED_NAMES)]
    fps: Annotated[float, Allowed(1.0, 120.0)]  # the colour camera, the stereo pair and the network alike
    stereo_resolution: Annotated[tuple[int, ...], Allowed(64, 4096, length=2)]  # width, height of the depth map
    ir_projector: Annotated[float, Allowed(0.0, 1.0)]  # 0 off, 1 full; devices without one ignore it
    depth_min_m: Annotated[float, Allowed(0.0, 50.0, below="depth_max_m")]
    depth_max_m: Annotated[float, Allowed(0.0, 50.0)]
    detection_confidence: Annotated[float, Allowed(0.0, 1.0)]
    keypoint_confidence: Annotated[float, Allowed(0.0, 1.0)]
    keypoint_radius_px: Annotated[int, Allowed(1, 50)]  # depth-frame pixels around the keypoint
    camera_height_m: Annotated[float, Allowed(0.0, 10.0)]  # above the floor
    camera_pitch_deg: Annotated[float, Allowed(-90.0, 90.0)]  # positive = looking down
    camera_roll_deg: Annotated[float, Allowed(-180.0, 180.0)]  # about the viewing axis, positive = rolled right

    @property
    def source(self) -> str | Path:
        """What the network is loaded from: the local archive when one is set, else the zoo slug."""
        return self.model if self.archive is None else self.archive

    def check(self) -> None:
        if self.archive is not None and not self.archive.is_file():
            raise DriverError(f"[driver] depthai_archive: NN archive {self.archive} does not exist")

    def camera_transform(self) -> SensorTransform:
        """The optical frame -> the level frame on the floor under the camera."""
        return optical_to_level(self.camera_height_m, self.camera_pitch_deg, self.camera_roll_deg)


DEVICE_SETTINGS = {settings.kind: settings for settings in (ReplaySettings, SerialSettings, DepthAISettings)}
DRIVER_KINDS = tuple(DEVICE_SETTINGS)


@dataclass(frozen=True)
class DriverSettings:
    """config.toml's [driver] table: which driver runs, every device's settings, and where the sensor sits."""

    kind: Annotated[str, Allowed(choices=DRIVER_KINDS)]
    replay: ReplaySettings
    serial: SerialSettings
    depthai: DepthAISettings
    # p_world = R p_sensor + t: R from roll, pitch, yaw in degrees (extrinsic x, y, z), t in metres.
    sensor_rpy_deg: Annotated[tuple[float, ...], Allowed(-360.0, 360.0, length=3)]
    sensor_xyz_m: Annotated[tuple[float, ...], Allowed(-1000.0, 1000.0, length=3)]

    def device(self, kind: str | None = None) -> DeviceSettings:
        """The settings of driver `kind` (default: the configured kind)."""
        kind = kind or self.kind
        if kind not in DEVICE_SETTINGS:
            raise DriverError(f"unknown driver {kind!r}: this build has {', '.join(DRIVER_KINDS)}")
        return getattr(self, kind)

    def make_driver(self, kind: str | None = None) -> tuple[Driver, SensorTransform]:
        """(driver, its frame -> the world frame) of driver `kind` (default: the configured kind)."""
        device = self.device(kind)
        device.check()
        module, _, name = device.driver.rpartition(".")
        try:
            driver_class = getattr(importlib.import_module(module), name)
        except ImportError as exc:
            if device.package is None:
                raise
            raise DriverError(f"the {device.kind} driver needs the {device.package} package ({exc}): "
                              f"pip install {device.package}") from None
        placement = SensorTransform.from_config(self.sensor_rpy_deg, self.sensor_xyz_m)
        return driver_class.from_settings(device), device.camera_transform().then(placement)


def optical_to_level(height_m: float, pitch_deg: float, roll_deg: float = 0.0) -> SensorTransform:
    """Sensor transform of a camera `height_m` above the floor, pitched down by `pitch_deg` and rolled by
    `roll_deg` about its viewing axis (its optical frame: x right, y down, z forward).

    The world frame is the floor under the camera, x along the camera's heading, z up (REP-103). The angles
    are those of sensor_rpy_deg (extrinsic x-y-z, here with no yaw): roll about the camera's forward axis,
    then pitch about the level y axis, so a roll turns the image about the optical axis whatever the pitch.
    A positive pitch turns x toward -z (the camera looks down), a positive roll turns y toward z (the
    camera's left side goes up).
    """
    optical_to_body = SensorTransform(OPTICAL_TO_BODY, np.zeros(3))
    return optical_to_body.then(SensorTransform.from_config([roll_deg, pitch_deg, 0.0], [0.0, 0.0, height_m]))


# Optical (x right, y down, z forward) -> REP-103 body of a level camera (x forward, y left, z up).
OPTICAL_TO_BODY = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
