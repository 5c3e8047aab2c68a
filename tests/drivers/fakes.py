"""Fakes the driver tests share: depthai's device side (dai.Device and dai.Pipeline that fail the way depthai
does) and real pseudo-terminals for the serial bridge."""

import datetime
import os
import time
from types import SimpleNamespace

import depthai as dai

from skelcast.drivers import depthai_pose
from skelcast.drivers.depthai_pose import DepthAIPoseDriver
from skelcast.drivers.serial_bridge import BITS_PER_BYTE
from skelcast.node.config import packaged_config

SHIPPED = packaged_config().driver.depthai  # the shipped config.toml's depthai settings


def spatial_detections(people, timestamp=datetime.timedelta(seconds=10), device_timestamp=None):
    """A SpatialImgDetections message of `people`, stamped `timestamp` (host-synced) and `device_timestamp` (the
    device's own clock; default the same)."""
    message = dai.SpatialImgDetections()
    detections = []
    for xyz, confidence in people:
        detection = dai.SpatialImgDetection()
        detection.setKeypoints([dai.SpatialKeypoint(0.5, 0.5, 0.0, *p, float(c)) for p, c in zip(xyz, confidence)])
        detection.confidence = 0.9
        detections.append(detection)
    message.detections = detections
    message.setTimestamp(timestamp)
    message.setTimestampDevice(timestamp if device_timestamp is None else device_timestamp)
    return message



FAKE_ID = "18443010C1E4F1BB00"


class FakeArchive:
    def __init__(self, platforms):
        self.platforms = list(platforms)

    def getSupportedPlatforms(self):
        return self.platforms


class FakeQueue:
    """A detections queue that plays `script` (messages, or exceptions to raise), then calls `when_done`;
    `before_each(item)` is called before each item is handed over."""

    def __init__(self, script, when_done, before_each):
        self.script, self.when_done, self.before_each = list(script), when_done, before_each

    def get(self, timeout):
        if not self.script:
            self.when_done()
            return None
        item = self.script.pop(0)
        self.before_each(item)
        if isinstance(item, BaseException):
            raise item
        return item


class FakeNode:
    """A node of any kind the driver creates: it records its build() and fails it as depthai would."""

    def __init__(self, pipeline, kind):
        self.pipeline, self.kind, self.built, self.confidence = pipeline, kind, None, None
        self.input = SimpleNamespace(setBlocking=lambda blocking: None)
        self.spatialLocationCalculator = SimpleNamespace(initialConfig=dai.SpatialLocationCalculatorConfig())
        self.out = SimpleNamespace(createOutputQueue=lambda maxSize, blocking: pipeline.queue)

    def build(self, *args, **kwargs):
        self.built = (args, kwargs)
        oak = self.pipeline.device.oak
        if self.kind == "Camera" and args[0] not in oak.cameras:
            raise RuntimeError("Camera socket not found on the connected device")
        if self.kind == "StereoDepth" and not oak.stereo_pairs:
            raise RuntimeError("Device OAK-1 (OAK-1) does not have stereo pair available")
        if self.kind == "SpatialDetectionNetwork" and oak.platform not in args[2].getSupportedPlatforms():
            raise RuntimeError("the NN archive has no model for this platform")
        return self

    def setConfidenceThreshold(self, confidence):
        self.confidence = confidence


class FakePipeline:
    def __init__(self, device):
        self.device, self.nodes, self.started = device, {}, False
        oak = device.oak
        self.queue = FakeQueue(oak.connections.pop(0) if oak.connections else [], oak.driver.stop, oak.before_each)
        oak.pipelines.append(self)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def create(self, kind):
        self.nodes[kind.__name__] = FakeNode(self, kind.__name__)
        return self.nodes[kind.__name__]

    def start(self):
        self.started = True

    def isRunning(self):
        return True


class FakeDevice:
    def __init__(self, oak, info, usb_speed):
        self.oak, self.info = oak, info
        self.opened = {"usb_speed": usb_speed, "reconnection_attempts": None, "ir_projector": None}
        oak.opened.append(self.opened)
        if len(oak.opened) > oak.max_opens:  # retried for ever: stop, so that the test ends and fails
            oak.driver.stop()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def setMaxReconnectionAttempts(self, attempts):
        self.opened["reconnection_attempts"] = attempts

    def getDeviceId(self):
        return self.info.getDeviceId()

    def getDeviceName(self):
        return "OAK-D"

    def getPlatform(self):
        return self.oak.platform

    def getPlatformAsString(self):
        return self.oak.platform.name

    def getConnectedCameras(self):
        return self.oak.cameras

    def getAvailableStereoPairs(self):
        return self.oak.stereo_pairs

    def getIrDrivers(self):
        return self.oak.ir_drivers

    def setIrLaserDotProjectorIntensity(self, intensity):
        self.opened["ir_projector"] = intensity
        return True


class FakeOak:
    """One attached OAK device behind fakes of dai.Device and dai.Pipeline. Each connection's detections
    queue plays the next script of `connections`; when it runs out the driver is stopped. `opened` records
    each open (the USB speed asked for, depthai's reconnection attempts, the IR projector intensity set).
    The model resolves to an archive for `archive_platforms`; None leaves resolve_model as it is. `before_each` is
    called with each item of a script before the queue hands it over."""

    def __init__(self, monkeypatch, connections=(), archive_platforms=(dai.Platform.RVC2,), stereo=True,
                 colour=True, ir_projector=False, max_opens=4, before_each=lambda item: None):
        self.connections, self.platform, self.max_opens = [list(c) for c in connections], dai.Platform.RVC2, max_opens
        self.before_each = before_each
        self.stereo_pairs = [dai.StereoPair()] if stereo else []
        self.cameras = [dai.CameraBoardSocket.CAM_B, dai.CameraBoardSocket.CAM_C]
        if colour:
            self.cameras.insert(0, dai.CameraBoardSocket.CAM_A)
        self.ir_drivers = [("LM3644", 2, 0x63)] if ir_projector else []
        self.opened, self.pipelines, self.driver = [], [], None
        oak = self

        class Device(FakeDevice):
            def __init__(self, info, usb_speed):
                super().__init__(oak, info, usb_speed)

            @staticmethod
            def getAllAvailableDevices():
                return [dai.DeviceInfo(FAKE_ID)]

        monkeypatch.setattr(dai, "Device", Device)
        monkeypatch.setattr(dai, "Pipeline", FakePipeline)
        if archive_platforms is not None:
            archive = FakeArchive(archive_platforms)
            monkeypatch.setattr(depthai_pose, "resolve_model", lambda model, platform: archive)

    def run(self, settings=None):
        self.driver = DepthAIPoseDriver(settings or SHIPPED, reconnect_s=(0.001, 0.002))
        return list(self.driver.frames())


class Pty:
    """A pseudo-terminal pair: bytes written to `master` arrive on the serial port at `path`."""

    def __init__(self, link=None):
        # The slave stays open here too: a master reads EIO while no slave is open.
        self.master, self._slave = os.openpty()
        self.slave_name = os.ttyname(self._slave)
        self.path = self.slave_name
        if link is not None:
            if os.path.lexists(link):
                os.remove(link)
            os.symlink(self.slave_name, link)
            self.path = str(link)

    def write_paced(self, data, baud):
        for i in range(0, len(data), 64):
            os.write(self.master, data[i:i + 64])
            time.sleep(64 * BITS_PER_BYTE / baud)

    def close(self):
        os.close(self.master)
        os.close(self._slave)
