"""DepthAI (OAK camera) pose driver: YOLOv8-pose keypoints lifted to 3D by stereo depth (depthai >= 3.4).

Device side (`build_pipeline`): the colour camera feeds a `SpatialDetectionNetwork` running a YOLOv8-pose
NN archive (depthai's own DetectionParser decodes the boxes and 17 COCO keypoints) with `StereoDepth` as
its depth source; the network aligns each depth frame to the frame it ran on, and its
SpatialLocationCalculator looks up the depth around every keypoint and fills
`SpatialKeypoint.spatialCoordinates`: millimetres in the camera's optical frame, x right, y down,
z forward (tests/drivers/test_depthai_pose.py checks this against the pinhole formula through depthai's
host-side calculator; depthai 2.x reported y up). The colour camera, the stereo pair and the network run
at one rate, so depth comes at the network's pace and is paired with the frame the keypoints come from.

Host side (no device needed, tested with real depthai objects): `people_from_detections` turns a
`SpatialImgDetections` message into canonical 17-joint skeletons in metres, `NearestTracker` keeps track
ids across frames, `capture_time_ns` maps the message's host-synced timestamp to epoch ns, and
`optical_to_level` (drivers/settings.py) the default sensor-to-world transform for a camera at a height, pitch
and roll.

Capture times go through a DeviceClock (drivers/device_clock.py) of the device's own timestamps against those
host-synced ones: depthai's sync sets the offset, and the clock keeps one wild stamp from moving it and follows
a jump (depthai re-syncing, the host clock stepping), each counted in health (`clock_outliers`,
`clock_resets`). A reconnected device has booted again: its clock is reset.

Failures are states, never hangs: no device -> "reconnecting" with backoff until one appears; a device
lost mid-run (an error, a closed queue, or silence) -> "reconnecting", then the pipeline is rebuilt; both
logged at WARNING, at once, then every WARN_EVERY_S while they last. What retrying cannot fix fails at once
with a DepthAIError naming the setting: depthai older than 3.4, a model that cannot be had (zoo download
offline, archive missing), an archive for another platform than the device's, a device without a colour
camera or stereo pair.
"""

import datetime
import logging
import re
import time
from collections.abc import Iterator
from pathlib import Path

import depthai as dai
import numpy as np
from scipy.optimize import linear_sum_assignment

from skelcast.drivers.base import Driver, DriverError
from skelcast.drivers.device_clock import DeviceClock
from skelcast.drivers.settings import USB_SPEED_NAMES, DepthAISettings
from skelcast.model.runtime.contract import SkeletonFrame
from skelcast.model.runtime.skeleton import to_canonical

log = logging.getLogger(__name__)

COCO_KEYPOINTS = 17
OPTICAL_FRAME = "oak_optical"  # x right, y down, z forward, metres
QUEUE_SIZE = 2  # newest detections only: a planner wants the latest pose, not a backlog
POLL_S = 0.1  # how long one queue read waits, so stop() and a lost device are noticed promptly
NO_MESSAGE_TIMEOUT_S = 5.0  # a running pipeline silent this long is treated as a lost device
MATCH_DISTANCE_M = 0.5  # a person moves well under this between frames at >= 10 Hz
FORGET_TRACK_S = 1.0  # as the shipped [node] lost_after_s: an id unseen this long is not reused
WARN_EVERY_S = 30.0  # a device that stays missing or lost is warned about again this often (health says it always)
MIN_DEPTHAI = (3, 4)  # the first with SpatialDetectionNetwork.spatialLocationCalculator and spatial keypoints
# [driver] depthai_usb_speed (drivers/settings.py USB_SPEED_NAMES): the fastest link the device may use.
USB_SPEEDS = dict(zip(USB_SPEED_NAMES, (dai.UsbSpeed.HIGH, dai.UsbSpeed.SUPER, dai.UsbSpeed.SUPER_PLUS), strict=True))


class DepthAIError(DriverError):
    """What retrying cannot fix: depthai too old, a model that cannot be had (the zoo offline, a missing,
    unreadable or other-platform archive), a device that cannot run the pipeline."""


def require_depthai(version: str) -> None:
    """DepthAIError unless `version` (depthai.__version__) is MIN_DEPTHAI or later."""
    found = tuple(int(number) for number in re.findall(r"\d+", version)[:2])
    if found < MIN_DEPTHAI:
        needed = ".".join(map(str, MIN_DEPTHAI))
        raise DepthAIError(f"the depthai driver needs depthai >= {needed} (keypoint depth in its "
                           f"SpatialDetectionNetwork), found {version}: pip install 'depthai>={needed},<4'")


def people_from_detections(detections, keypoint_confidence: float) -> tuple[list, int]:
    """Skeletons of a SpatialImgDetections message: [(positions (17, 3) m, confidence (17,))], optical frame.

    A keypoint with no depth (z <= 0: outside the depth thresholds or no stereo match), or below
    `keypoint_confidence`, is missing (NaN, confidence 0). A canonical joint averages its COCO keypoints
    (model/runtime/skeleton.py), its confidence the mean of theirs. Detections without 17 keypoints (a
    non-pose model) are skipped; their count is returned second.
    """
    people, malformed = [], 0
    for detection in detections.detections:
        keypoints = detection.getKeypoints()
        if len(keypoints) != COCO_KEYPOINTS:
            malformed += 1
            continue
        xyz = np.array([[k.spatialCoordinates.x, k.spatialCoordinates.y, k.spatialCoordinates.z]
                        for k in keypoints], dtype=np.float64) / 1000.0
        confidence = np.array([k.confidence for k in keypoints], dtype=np.float64)
        missing = ~np.isfinite(xyz).all(axis=1) | (xyz[:, 2] <= 0.0) | ~(confidence >= keypoint_confidence)
        xyz[missing] = np.nan
        confidence[missing] = np.nan
        positions = to_canonical(xyz, "coco")
        joint_confidence = to_canonical(np.repeat(confidence[:, None], 3, axis=1), "coco")[:, 0]
        people.append((positions.astype(np.float32), np.nan_to_num(joint_confidence).astype(np.float32)))
    return people, malformed


def capture_time_ns(timestamp, clock_now, epoch_now_ns: int) -> int:
    """Epoch ns of a message timestamp (a timedelta on depthai's host-synced steady clock, dai.Clock)."""
    age_ns = (clock_now - timestamp) // datetime.timedelta(microseconds=1) * 1000
    return epoch_now_ns - age_ns


class NearestTracker:
    """Track ids across frames: people are matched to recent tracks at the least total distance.

    Distance = between the centroids of the joints seen (robust to a missing pelvis); the matching is
    scipy's linear_sum_assignment, and a pair farther apart than `max_distance_m` is someone new.
    """

    def __init__(self, max_distance_m=MATCH_DISTANCE_M, forget_after_s=FORGET_TRACK_S):
        self.max_distance_m, self.forget_after_ns = max_distance_m, int(forget_after_s * 1e9)
        self._tracks = {}  # id -> (centroid, last seen ns)
        self._next_id = 0

    def assign(self, people_positions: list[np.ndarray], time_ns: int) -> list[int]:
        """Track ids for (17, 3) skeletons seen at `time_ns`, in their order."""
        self._tracks = {i: t for i, t in self._tracks.items() if time_ns - t[1] <= self.forget_after_ns}
        centroids = [np.nanmean(p, axis=0) if np.isfinite(p).any() else None for p in people_positions]
        seen, track_ids = [i for i, c in enumerate(centroids) if c is not None], list(self._tracks)
        ids = [None] * len(people_positions)
        if seen and track_ids:
            cost = np.array([[np.linalg.norm(centroids[i] - self._tracks[t][0]) for t in track_ids] for i in seen])
            for row, column in zip(*linear_sum_assignment(cost)):
                if cost[row, column] <= self.max_distance_m:
                    ids[seen[row]] = track_ids[column]
        for person, c in enumerate(centroids):
            if ids[person] is None:
                ids[person], self._next_id = self._next_id, self._next_id + 1
            if c is not None:
                self._tracks[ids[person]] = (c, time_ns)
        return ids


def describe_devices() -> list[str]:
    """One line per attached OAK device (`skelcast devices`): its id, name, platform and state."""
    return [f"{info.getDeviceId()}  name {info.name}  platform {info.platform.name}  state {info.state.name}"
            for info in dai.Device.getAllAvailableDevices()]


def resolve_model(model: str | Path, platform: str = "RVC2") -> "dai.NNArchive":
    """The NN archive of a zoo slug (str) or a local archive (Path); DepthAIError when it cannot be had."""
    if isinstance(model, Path):
        if not model.is_file():
            raise DepthAIError(f"[driver] depthai_archive: NN archive {model} does not exist")
        try:
            return dai.NNArchive(str(model))
        except RuntimeError as exc:
            raise DepthAIError(f"[driver] depthai_archive: {model} is not a readable NN archive: {exc}") from None
    try:
        cached = dai.getModelFromZoo(dai.NNModelDescription(model, platform=platform))
    except RuntimeError as exc:
        raise DepthAIError(
            f"[driver] depthai_model: cannot get {model!r} for {platform} from the Luxonis model zoo ({exc}). "
            "Offline, download the archive once on a connected machine and set [driver] depthai_archive to "
            "its .tar.xz path") from None
    return dai.NNArchive(str(cached))


def check_device(device, settings: DepthAISettings, archive) -> None:
    """DepthAIError naming the setting when `device` can never run the pipeline with `archive`: retrying
    would only fail the same way inside depthai's build, for ever."""
    where = f"OAK device {device.getDeviceId()} ({device.getDeviceName()})"
    if dai.CameraBoardSocket.CAM_A not in device.getConnectedCameras():
        raise DepthAIError(f"[driver] depthai_device_id: {where} has no colour camera on CAM_A; set "
                           "depthai_device_id to an OAK-D family camera (`skelcast devices`)")
    if not device.getAvailableStereoPairs():
        raise DepthAIError(f"[driver] depthai_device_id: {where} has no calibrated stereo pair; set "
                           "depthai_device_id to an OAK-D family camera (`skelcast devices`)")
    platform, supported = device.getPlatform(), archive.getSupportedPlatforms()
    if platform not in supported:
        key = "depthai_model" if settings.archive is None else "depthai_archive"
        raise DepthAIError(f"[driver] {key}: {settings.source} is for {', '.join(p.name for p in supported)}, "
                           f"{where} is {platform.name}: use an archive built for {platform.name}")


def build_pipeline(pipeline, settings: DepthAISettings, archive):
    """Camera + stereo depth + SpatialDetectionNetwork on `pipeline`; returns the detections queue.

    The colour sensor, the stereo pair (its cameras run at the rate their outputs are requested at) and the
    network all run at settings.fps: stereo at a faster rate would hand the calculator depth from another
    moment than the frame the keypoints come from.
    """
    camera = pipeline.create(dai.node.Camera).build(dai.CameraBoardSocket.CAM_A, sensorFps=settings.fps)
    stereo = pipeline.create(dai.node.StereoDepth).build(
        autoCreateCameras=True, size=tuple(settings.stereo_resolution), fps=settings.fps)
    # No StereoDepth.setDepthAlign: build() aligns the depth to the network's passthrough frame itself
    # (depthai-core SpatialDetectionNetwork::alignDepth); aligning it to CAM_A first would align it twice.
    network = pipeline.create(dai.node.SpatialDetectionNetwork).build(camera, stereo, archive, fps=settings.fps)
    network.setConfidenceThreshold(settings.detection_confidence)
    network.input.setBlocking(False)
    configure_keypoint_depth(network.spatialLocationCalculator.initialConfig, settings)
    return network.out.createOutputQueue(maxSize=QUEUE_SIZE, blocking=False)


def configure_keypoint_depth(config, settings: DepthAISettings):
    """The SpatialLocationCalculatorConfig that gives each keypoint its depth (device and host alike)."""
    config.setCalculateSpatialKeypoints(True)
    config.setKeypointRadius(settings.keypoint_radius_px)
    config.setDepthThresholds(round(settings.depth_min_m * 1000), round(settings.depth_max_m * 1000))
    config.setCalculationAlgorithm(dai.SpatialLocationCalculatorAlgorithm.MEDIAN)  # robust to edge pixels
    return config


class DepthAIPoseDriver(Driver):
    """Skeletons from an OAK camera, in its optical frame (frame_id "oak_optical"), one track per person.

    `settings` ([driver] depthai_*) choose the device, the network and the depth; a missing or lost device is
    retried with a backoff from `reconnect_s[0]` doubling up to `reconnect_s[1]` seconds (module docstring).
    """

    name = "depthai"

    def __init__(self, settings: DepthAISettings, reconnect_s: tuple[float, float] = (0.5, 5.0)):
        super().__init__()
        self.settings, self.reconnect_s = settings, reconnect_s
        self.tracker = NearestTracker()
        self.clock = DeviceClock(f"depthai:{settings.device_id}" if settings.device_id else "depthai", wrap_bits=None)

    def _wait(self, problem):
        """Report `problem` as "reconnecting", log it (at once, then every WARN_EVERY_S while problems last)
        and back off before the next try."""
        self._health.connected, self._health.state, self._health.last_error = False, "reconnecting", problem
        if self._warned_at is None or time.monotonic() - self._warned_at >= WARN_EVERY_S:
            log.warning("depthai: %s; retrying in %.1f s", problem, self._delay)
            self._warned_at = time.monotonic()
        self._pause(self._delay)
        self._delay = min(2 * self._delay, self.reconnect_s[1])

    def _find_device(self):
        """DeviceInfo of the configured device ("" = any), None when none is attached."""
        wanted = self.settings.device_id
        found = [d for d in dai.Device.getAllAvailableDevices() if not wanted or wanted in (d.getDeviceId(), d.name)]
        return found[0] if found else None

    def _set_ir_projector(self, device):
        intensity = self.settings.ir_projector
        if intensity > 0 and not (device.getIrDrivers() and device.setIrLaserDotProjectorIntensity(intensity)):
            log.warning("depthai: OAK device %s has no IR dot projector (an OAK-D Pro has one); "
                        "[driver] depthai_ir_projector %.2f ignored", device.getDeviceId(), intensity)

    def frames(self) -> Iterator[SkeletonFrame]:
        try:
            require_depthai(dai.__version__)
            yield from self._connected_frames()
        except DepthAIError:
            self._health.connected, self._health.state = False, "failed"
            raise
        self._health.connected, self._health.state = False, "stopped"

    def _connected_frames(self):
        archive, self._delay, self._warned_at = None, self.reconnect_s[0], None
        while not self._stopping:
            info = self._find_device()
            if info is None:
                self._wait(f"OAK device {self.settings.device_id} not found" if self.settings.device_id
                           else "no OAK device found")
                continue
            try:
                with dai.Device(info, USB_SPEEDS[self.settings.usb_speed]) as device:
                    # The driver alone reconnects: it rebuilds the whole pipeline, reports "reconnecting" and
                    # stops when asked. depthai's own reconnect would reopen the device while the driver's
                    # silence watchdog closes it, two owners racing for one device.
                    device.setMaxReconnectionAttempts(0)
                    if archive is None:
                        archive = resolve_model(self.settings.source, device.getPlatformAsString())
                    check_device(device, self.settings, archive)
                    self._set_ir_projector(device)
                    with dai.Pipeline(device) as pipeline:
                        queue = build_pipeline(pipeline, self.settings, archive)
                        pipeline.start()
                        self.clock.reset(f"OAK device {info.getDeviceId()} reconnected: its clock began again")
                        self._health.connected, self._health.state, self._warned_at = True, "running", None
                        yield from self._read(pipeline, queue)
                        if not self._stopping:
                            raise RuntimeError("the pipeline stopped")
            except DepthAIError:  # a RuntimeError too, but one that retrying cannot fix
                raise
            # Busy, unplugged or crashed: try again when it is back. A device lost mid-run closes the queues,
            # and a closed queue raises QueueException, which is no RuntimeError.
            except (RuntimeError, dai.MessageQueue.QueueException) as exc:
                self._health.errors += 1
                self._wait(f"OAK device {info.getDeviceId()}: {exc}")

    def _read(self, pipeline, queue):
        last_message = time.monotonic()
        while not self._stopping and pipeline.isRunning():
            message = queue.get(datetime.timedelta(seconds=POLL_S))
            if message is None:
                if time.monotonic() - last_message > NO_MESSAGE_TIMEOUT_S:
                    raise RuntimeError(f"no detections for {NO_MESSAGE_TIMEOUT_S:.0f} s")
                continue
            last_message, self._delay = time.monotonic(), self.reconnect_s[0]
            yield from self.convert(message, dai.Clock.now(), time.time_ns())

    def convert(self, message, clock_now, epoch_now_ns: int) -> list[SkeletonFrame]:
        """SkeletonFrames of one SpatialImgDetections message (the host side of the driver), and of any the device
        clock held before it; none while it holds this one (a stamp far from its estimate)."""
        synced = capture_time_ns(message.getTimestamp(), clock_now, epoch_now_ns)
        device_us = message.getTimestampDevice() // datetime.timedelta(microseconds=1)
        released = self.clock.stamp(message, device_us, synced)
        self._health.clock_resets, self._health.clock_outliers = self.clock.resets, self.clock.outliers
        for held, capture in released:
            yield from self._frames_of(held, capture)

    def _frames_of(self, message, capture):
        people, malformed = people_from_detections(message, self.settings.keypoint_confidence)
        if malformed:
            self._health.errors += malformed
            self._health.last_error = f"{malformed} detection(s) without {COCO_KEYPOINTS} keypoints: not a pose model?"
        for (positions, confidence), track_id in zip(people, self.tracker.assign([p for p, _ in people], capture)):
            self._health.frames += 1
            yield SkeletonFrame(capture, positions, confidence, track_id, "depthai", OPTICAL_FRAME)

