"""The one small interface every skeleton source implements, and the sensor-to-world transform.

A driver yields `SkeletonFrame`s (model/runtime/contract.py): capture time in epoch ns (when the sensor saw
the pose, not when it arrived), canonical 17 joints float32 (17, 3) in metres in the driver's own frame
(NaN = missing joint), per-joint confidence, a track id and the source name. The node moves positions
into its world frame with the configured `SensorTransform` and asks `health()` for its status line.
"""

import threading
from abc import ABC, abstractmethod
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from skelcast.model.runtime.contract import SkeletonFrame


class DriverError(RuntimeError):
    """A driver set-up problem that retrying cannot fix (a missing model, an impossible setting)."""


@dataclass
class DriverHealth:
    connected: bool = False
    frames: int = 0  # frames yielded
    errors: int = 0  # bad input dropped (corrupt messages, lost device, ...)
    lost: int = 0  # frames the source numbered that never arrived (a serial bridge's sequence gaps)
    clock_resets: int = 0  # device clock re-synchronisations: restarts and jumps (drivers/device_clock.py)
    clock_outliers: int = 0  # device stamps too far from the clock's estimate, their messages dropped
    state: str = "stopped"  # a word: stopped, running, reconnecting, finished, failed
    last_error: str = ""


class Driver(ABC):
    """A source of skeleton frames. `frames()` blocks and yields until `stop()` or the source ends."""

    name = "driver"

    def __init__(self):
        self._health = DriverHealth()
        self._stop_requested = threading.Event()

    @abstractmethod
    def frames(self) -> Iterator[SkeletonFrame]:
        """Yield SkeletonFrames in the driver's frame until stopped or exhausted."""

    def stop(self) -> None:
        """Ask `frames()` to return soon; safe to call from another thread or a signal handler."""
        self._stop_requested.set()

    @property
    def _stopping(self):
        return self._stop_requested.is_set()

    def _pause(self, seconds):
        """Sleep before a retry, cut short by stop()."""
        self._stop_requested.wait(seconds)

    def health(self) -> DriverHealth:
        return DriverHealth(**vars(self._health))

    @classmethod
    def from_settings(cls, settings) -> "Driver":
        """The driver of its device settings (drivers/settings.py), as the factory builds it."""
        return cls(settings)


@dataclass(frozen=True)
class SensorTransform:
    """p_world = R p_sensor + t: a rotation given as roll, pitch, yaw (degrees, extrinsic x-y-z) and metres."""

    rotation: np.ndarray  # (3, 3)
    translation: np.ndarray  # (3,)

    @classmethod
    def from_config(cls, rpy_deg, translation_m) -> "SensorTransform":
        rotation = Rotation.from_euler("xyz", rpy_deg, degrees=True).as_matrix()
        return cls(rotation, np.asarray(translation_m, dtype=np.float64))

    @classmethod
    def identity(cls) -> "SensorTransform":
        return cls(np.eye(3), np.zeros(3))

    def then(self, outer: "SensorTransform") -> "SensorTransform":
        """The transform that applies this one, then `outer`."""
        return SensorTransform(outer.rotation @ self.rotation, outer.rotation @ self.translation + outer.translation)

    def apply(self, positions: np.ndarray) -> np.ndarray:
        """(..., 3) sensor-frame points -> world frame. A point with a non-finite coordinate (NaN = missing, or
        inf) comes out NaN: transformed as it is, an inf would make NaN of its other coordinates (inf x 0)."""
        points = np.asarray(positions, dtype=np.float64)
        finite = np.isfinite(points).all(axis=-1, keepdims=True)
        world = np.where(finite, points, 0.0) @ self.rotation.T + self.translation
        return np.where(finite, world, np.nan).astype(np.float32)
