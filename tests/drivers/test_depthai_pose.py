"""The DepthAI pose driver (drivers/depthai_pose.py) with real depthai objects, no OAK device needed.

The host-only pipeline runs depthai's own SpatialLocationCalculator (the one the device's
SpatialDetectionNetwork uses for keypoint depth) on a synthetic depth frame. The device side runs on fakes
of dai.Device and dai.Pipeline (FakeOak) that fail the way depthai does.
"""

import datetime
import re
import sys
import threading
from dataclasses import replace
from pathlib import Path

import depthai as dai
import numpy as np
import pytest
from fakes import FAKE_ID, SHIPPED, FakeOak, spatial_detections

from skelcast.drivers.base import DriverError, SensorTransform
from skelcast.drivers.depthai_pose import (
    COCO_KEYPOINTS,
    OPTICAL_FRAME,
    USB_SPEEDS,
    DepthAIError,
    DepthAIPoseDriver,
    NearestTracker,
    capture_time_ns,
    configure_keypoint_depth,
    people_from_detections,
    require_depthai,
    resolve_model,
)
from skelcast.drivers.settings import USB_SPEED_NAMES, optical_to_level
from skelcast.model.runtime.skeleton import CANONICAL_JOINTS
from skelcast.node.assembly import build_driver
from skelcast.node.cli import main
from skelcast.node.config import ConfigError, load_config

J = CANONICAL_JOINTS.index
COCO_LEFT_HIP, COCO_RIGHT_HIP, COCO_NOSE, COCO_LEFT_EAR, COCO_RIGHT_EAR, COCO_LEFT_EYE, COCO_RIGHT_EYE = (
    11, 12, 0, 3, 4, 1, 2)
NO_DEVICE = not dai.Device.getAllAvailableDevices()


def coco_person(seed, depth_mm=2500.0):
    """17 plausible COCO keypoints (spatial mm, optical frame) around a person `depth_mm` away."""
    rng = np.random.default_rng(seed)
    xyz = np.column_stack([rng.uniform(-300, 300, COCO_KEYPOINTS), rng.uniform(-800, 800, COCO_KEYPOINTS),
                           depth_mm + rng.uniform(-150, 150, COCO_KEYPOINTS)])
    return xyz, np.full(COCO_KEYPOINTS, 0.9)


# --- conversion ----------------------------------------------------------------------------------------

def test_keypoints_become_canonical_joints_in_metres():
    xyz, confidence = coco_person(0)
    [(positions, joint_confidence)], malformed = people_from_detections(spatial_detections([(xyz, confidence)]), 0.5)
    assert malformed == 0 and positions.shape == (17, 3) and positions.dtype == np.float32
    metres = xyz / 1000.0
    np.testing.assert_allclose(positions[J("pelvis")], metres[[COCO_LEFT_HIP, COCO_RIGHT_HIP]].mean(axis=0), atol=1e-6)
    np.testing.assert_allclose(positions[J("left_hip")], metres[COCO_LEFT_HIP], atol=1e-6)
    np.testing.assert_allclose(positions[J("neck")], metres[COCO_NOSE], atol=1e-6)
    np.testing.assert_allclose(positions[J("head")], metres[[COCO_LEFT_EAR, COCO_RIGHT_EAR]].mean(axis=0), atol=1e-6)
    np.testing.assert_allclose(joint_confidence, 0.9, atol=1e-6)


def test_zero_depth_and_low_confidence_keypoints_are_missing_joints():
    xyz, confidence = coco_person(1)
    xyz[COCO_LEFT_HIP] = 0.0  # no depth: outside the thresholds or no stereo match
    confidence[COCO_RIGHT_EAR] = 0.2
    [(positions, joint_confidence)], _ = people_from_detections(spatial_detections([(xyz, confidence)]), 0.5)
    for joint in ("left_hip", "pelvis", "spine"):  # the hip and every joint averaged from it
        assert np.isnan(positions[J(joint)]).all() and joint_confidence[J(joint)] == 0.0, joint
    # head falls back to the eyes when an ear is missing
    np.testing.assert_allclose(positions[J("head")], xyz[[COCO_LEFT_EYE, COCO_RIGHT_EYE]].mean(axis=0) / 1000.0,
                               atol=1e-6)
    assert np.isfinite(positions[J("right_hip")]).all() and joint_confidence[J("right_hip")] == pytest.approx(0.9)


def test_detections_without_pose_keypoints_are_counted_not_converted():
    message = spatial_detections([coco_person(2)])
    box_only = dai.SpatialImgDetection()
    box_only.setKeypoints([dai.SpatialKeypoint(0.5, 0.5, 0.0, 0.0, 0.0, 1000.0, 0.9)] * 5)
    message.detections = [*message.detections, box_only]
    people, malformed = people_from_detections(message, 0.5)
    assert len(people) == 1 and malformed == 1

    driver = DepthAIPoseDriver(SHIPPED)
    frames = list(driver.convert(message, datetime.timedelta(seconds=10), 10**18))
    assert len(frames) == 1 and driver.health().errors == 1 and "17 keypoints" in driver.health().last_error


def test_convert_gives_frames_with_tracks_and_capture_times():
    driver = DepthAIPoseDriver(SHIPPED)
    near, far = coco_person(3, depth_mm=1500.0), coco_person(4, depth_mm=4000.0)
    epoch_now = 1_700_000_000_000_000_000
    first = list(driver.convert(spatial_detections([near, far], datetime.timedelta(seconds=100)),
                                datetime.timedelta(seconds=100, milliseconds=60), epoch_now))
    assert [f.track_id for f in first] == [0, 1]
    assert all(f.capture_time_ns == epoch_now - 60_000_000 for f in first)
    assert all(f.frame_id == OPTICAL_FRAME and f.source == "depthai" for f in first)
    # next frame, the people listed the other way round and moved a little: the ids follow the people
    moved = [(xyz + 30.0, c) for xyz, c in (far, near)]
    second = list(driver.convert(spatial_detections(moved, datetime.timedelta(seconds=100, milliseconds=40)),
                                 datetime.timedelta(seconds=100, milliseconds=60), epoch_now))
    assert [f.track_id for f in second] == [1, 0]
    assert driver.health().frames == 4


# --- tracker, clock, transform ---------------------------------------------------------------------------

def person_at(x, y=0.0, z=2.0):
    return np.tile(np.array([x, y, z], dtype=np.float32), (17, 1))


def test_tracker_keeps_ids_matches_nearest_and_forgets_old_tracks():
    tracker = NearestTracker(max_distance_m=0.5, forget_after_s=1.0)
    assert tracker.assign([person_at(0.0), person_at(1.0)], 0) == [0, 1]
    assert tracker.assign([person_at(1.1), person_at(0.1)], 40_000_000) == [1, 0]
    assert tracker.assign([person_at(3.0)], 80_000_000) == [2]  # too far from both: someone new
    partial = person_at(0.15)
    partial[:8] = np.nan  # half the joints missing: the centroid of the rest still matches
    assert tracker.assign([partial], 120_000_000) == [0]
    assert tracker.assign([person_at(1.1)], 2_000_000_000) == [3]  # track 1 unseen > 1 s: not reused
    assert tracker.assign([np.full((17, 3), np.nan, np.float32)], 2_040_000_000) == [4]


def test_capture_time_is_the_message_age_before_now():
    now = datetime.timedelta(hours=5, microseconds=123_456)
    assert capture_time_ns(now - datetime.timedelta(milliseconds=35), now, 10**18) == 10**18 - 35_000_000
    assert capture_time_ns(now, now, 42) == 42


def test_level_camera_turns_the_optical_frame_into_z_up():
    camera = optical_to_level(height_m=1.2, pitch_deg=0.0)
    ahead, right, below = camera.apply(np.array([[0.0, 0.0, 3.0], [0.5, 0.0, 3.0], [0.0, 0.4, 3.0]]))
    np.testing.assert_allclose(ahead, [3.0, 0.0, 1.2], atol=1e-6)  # forward is +x, at the camera's height
    np.testing.assert_allclose(right, [3.0, -0.5, 1.2], atol=1e-6)  # image right is -y (y is left)
    np.testing.assert_allclose(below, [3.0, 0.0, 0.8], atol=1e-6)  # image down is -z
    assert np.linalg.det(camera.rotation) == pytest.approx(1.0)  # a rotation: right-handed to right-handed


def test_pitched_camera_looks_down_and_placement_composes():
    camera = optical_to_level(height_m=2.0, pitch_deg=30.0)
    np.testing.assert_allclose(camera.apply(np.array([0.0, 0.0, 2.0])), [np.sqrt(3.0), 0.0, 1.0], atol=1e-6)
    placement = SensorTransform.from_config([0.0, 0.0, 90.0], [1.0, 2.0, 0.0])
    point = np.array([0.3, -0.2, 2.5])
    np.testing.assert_allclose(camera.then(placement).apply(point), placement.apply(camera.apply(point)),
                               atol=1e-6)


def test_camera_rolled_90_degrees_to_its_right_turns_the_image_about_the_viewing_axis():
    camera = optical_to_level(height_m=1.2, pitch_deg=0.0, roll_deg=90.0)
    ahead, right, below = camera.apply(np.array([[0.0, 0.0, 3.0], [0.5, 0.0, 3.0], [0.0, 0.4, 3.0]]))
    np.testing.assert_allclose(ahead, [3.0, 0.0, 1.2], atol=1e-6)  # the viewing axis does not move
    np.testing.assert_allclose(right, [3.0, 0.0, 0.7], atol=1e-6)  # image right now points down
    np.testing.assert_allclose(below, [3.0, 0.4, 1.2], atol=1e-6)  # image down now points left (+y)
    assert np.linalg.det(camera.rotation) == pytest.approx(1.0)
    np.testing.assert_allclose(optical_to_level(1.2, 0.0, -90.0).apply(np.array([0.5, 0.0, 3.0])), [3.0, 0.0, 1.7],
                               atol=1e-6)  # rolled to its left, image right points up


def test_roll_turns_about_the_pitched_viewing_axis_not_the_level_x_axis():
    s, c = np.sin(np.radians(30.0)), np.cos(np.radians(30.0))
    camera = optical_to_level(height_m=2.0, pitch_deg=30.0, roll_deg=90.0)
    np.testing.assert_allclose(camera.apply(np.array([0.0, 0.0, 2.0])), [2 * c, 0.0, 2.0 - 2 * s], atol=1e-6)
    # image right (0.5 m) points down in the camera's own frame, which then pitches down with it
    np.testing.assert_allclose(camera.apply(np.array([0.5, 0.0, 2.0])),
                               [2 * c - 0.5 * s, 0.0, 2.0 - 2 * s - 0.5 * c], atol=1e-6)


# --- the host-only pipeline: depthai's own keypoint depth on a synthetic depth frame --------------------

FX, FY, CX, CY, W, H = 450.0, 455.0, 318.0, 204.0, 640, 400


def run_host_calculator(depth, keypoints_px, settings):
    """One person through depthai's SpatialLocationCalculator on the host: the 17 keypoints' spatial
    coordinates (mm) and the driver's frames of that message.

    The pipeline runs as a context manager, which stops it and waits for its threads: a bare stop()
    without wait() deadlocked now and then when the pipeline was freed (3 of 3 runs of 40 pipelines).
    """
    pipeline = dai.Pipeline(createImplicitDevice=False)
    calculator = pipeline.create(dai.node.SpatialLocationCalculator)
    calculator.setRunOnHost(True)
    configure_keypoint_depth(calculator.initialConfig, settings)
    depth_in = calculator.inputDepth.createInputQueue()
    detections_in = calculator.inputDetections.createInputQueue()
    out = calculator.outputDetections.createOutputQueue()
    transformation = dai.ImgTransformation(W, H, [[FX, 0.0, CX], [0.0, FY, CY], [0.0, 0.0, 1.0]])
    frame = dai.ImgFrame()
    frame.setFrame(depth)
    frame.setWidth(W)
    frame.setHeight(H)
    frame.setType(dai.ImgFrame.Type.RAW16)
    frame.setTransformation(transformation)
    stamp = datetime.timedelta(seconds=7)
    frame.setTimestamp(stamp)
    detection = dai.ImgDetection()
    detection.setBoundingBox(dai.RotatedRect(dai.Rect(dai.Point2f(0.1, 0.1), dai.Point2f(0.9, 0.9)), 0))
    detection.setKeypoints([dai.Keypoint(dai.Point2f(u / W, v / H), 0.9) for u, v in keypoints_px])
    detection.confidence = 0.9
    message = dai.ImgDetections()
    message.detections = [detection]
    message.setTimestamp(stamp)
    message.setTransformation(transformation)
    with pipeline:
        pipeline.start()
        depth_in.send(frame)
        detections_in.send(message)
        result = out.get(datetime.timedelta(seconds=10))
        assert result is not None, "the host SpatialLocationCalculator produced nothing"
        [detection] = result.detections
        spatial = np.array([[k.spatialCoordinates.x, k.spatialCoordinates.y, k.spatialCoordinates.z]
                            for k in detection.getKeypoints()])
        return spatial, list(DepthAIPoseDriver(SHIPPED).convert(result, stamp, 10**18))


def synthetic_scene():
    """Depth frame (mm) with a constant patch under each of 17 keypoints; keypoint 16's is 8 m away."""
    rng = np.random.default_rng(5)
    u = rng.integers(40, W - 40, COCO_KEYPOINTS)
    v = rng.integers(30, H - 30, COCO_KEYPOINTS)
    u[16], v[16] = 600, 380
    depth_mm = rng.integers(1200, 4500, COCO_KEYPOINTS)
    depth_mm[16] = 8000
    depth = np.zeros((H, W), np.uint16)  # 0 = no depth everywhere else
    for ui, vi, d in zip(u, v, depth_mm):
        depth[vi - 8:vi + 9, ui - 8:ui + 9] = d
    return depth, np.column_stack([u, v]).astype(float), depth_mm.astype(float)


def test_host_pipeline_keypoints_match_the_pinhole_model_in_the_optical_frame():
    depth, pixels, depth_mm = synthetic_scene()
    got, frames = run_host_calculator(depth, pixels, replace(SHIPPED, depth_min_m=0.3, depth_max_m=6.0))
    expected = np.column_stack([(pixels[:, 0] - CX) / FX * depth_mm, (pixels[:, 1] - CY) / FY * depth_mm, depth_mm])
    # x right and y down (depthai 3.x; 2.x reported y up), millimetres
    np.testing.assert_allclose(got[:16], expected[:16], atol=1.0)
    assert got[16, 2] == 0.0  # beyond depth_max_m: no depth

    [frame] = frames
    assert frame.capture_time_ns == 10**18
    np.testing.assert_allclose(frame.positions[J("left_hip")], expected[COCO_LEFT_HIP] / 1000.0, atol=1e-3)
    assert np.isnan(frame.positions[J("right_ankle")]).all() and frame.confidence[J("right_ankle")] == 0.0


def test_host_pipeline_uses_the_configured_depth_range():
    depth, pixels, depth_mm = synthetic_scene()
    spatial, _ = run_host_calculator(depth, pixels, replace(SHIPPED, depth_min_m=0.3, depth_max_m=9.0))
    assert spatial[16, 2] == pytest.approx(8000.0, abs=1.0)
    spatial, _ = run_host_calculator(depth, pixels, replace(SHIPPED, depth_min_m=2.0, depth_max_m=9.0))
    z = spatial[:, 2]
    assert (z[depth_mm < 2000] == 0).all() and (z[depth_mm >= 2000] > 0).all()


# --- model, device and config errors ----------------------------------------------------------------

def test_zoo_model_offline_is_a_clear_error(monkeypatch, tmp_path):
    monkeypatch.setenv("DEPTHAI_ZOO_INTERNET_CHECK", "0")  # never download in a test
    monkeypatch.setenv("DEPTHAI_ZOO_CACHE_PATH", str(tmp_path))
    with pytest.raises(DepthAIError, match="depthai_archive"):
        resolve_model("luxonis/yolov8-nano-pose-estimation:coco-512x288")


def test_missing_or_corrupt_archive_is_a_clear_error(tmp_path):
    with pytest.raises(DepthAIError, match="does not exist"):
        resolve_model(tmp_path / "pose.tar.xz")
    corrupt = tmp_path / "corrupt.tar.xz"
    corrupt.write_bytes(b"not an archive at all")
    with pytest.raises(DepthAIError, match="not a readable NN archive"):
        resolve_model(corrupt)


@pytest.mark.skipif(not NO_DEVICE, reason="an OAK device is attached: this test is about having none")
def test_no_device_is_a_reconnecting_state_and_stop_is_prompt():
    driver = DepthAIPoseDriver(SHIPPED, reconnect_s=(0.05, 0.2))
    frames = []
    reader = threading.Thread(target=lambda: frames.extend(driver.frames()))
    reader.start()
    deadline = threading.Event()
    for _ in range(100):
        if driver.health().state == "reconnecting":
            break
        deadline.wait(0.02)
    health = driver.health()
    assert health.state == "reconnecting" and not health.connected and health.last_error == "no OAK device found"
    driver.stop()
    reader.join(timeout=2)
    assert not reader.is_alive() and frames == [] and driver.health().state == "stopped"


def test_config_builds_the_driver_and_its_camera_transform(shipped_config):
    config = load_config(shipped_config({
        "driver.kind": "depthai", "driver.depthai_camera_height_m": 1.5, "driver.depthai_camera_pitch_deg": 20.0,
        "driver.depthai_keypoint_confidence": 0.3, "driver.sensor_xyz_m": [1.0, 0.0, 0.0]}))
    driver, transform = build_driver(config)
    assert isinstance(driver, DepthAIPoseDriver) and driver.settings == replace(
        SHIPPED, keypoint_confidence=0.3, camera_height_m=1.5, camera_pitch_deg=20.0)  # the rest: the shipped defaults
    expected = optical_to_level(1.5, 20.0).then(SensorTransform.from_config([0, 0, 0], [1.0, 0.0, 0.0]))
    point = np.array([0.1, 0.2, 3.0])
    np.testing.assert_allclose(transform.apply(point), expected.apply(point), atol=1e-6)


def test_the_new_depthai_keys_reach_the_settings_and_the_transform(shipped_config):
    config = load_config(shipped_config({
        "driver.kind": "depthai", "driver.depthai_camera_roll_deg": 90.0, "driver.depthai_ir_projector": 0.4,
        "driver.depthai_usb_speed": "high", "driver.depthai_keypoint_radius_px": 8}))
    driver, transform = build_driver(config)
    assert driver.settings == replace(SHIPPED, camera_roll_deg=90.0, ir_projector=0.4, usb_speed="high",
                                              keypoint_radius_px=8)
    point = np.array([0.5, 0.0, 3.0])
    np.testing.assert_allclose(transform.apply(point), optical_to_level(1.2, 0.0, 90.0).apply(point), atol=1e-6)


def test_the_usb_speed_names_of_the_config_are_the_drivers():
    assert set(USB_SPEED_NAMES) == set(USB_SPEEDS)


@pytest.mark.parametrize("edits, add, message", [
    ({"driver.depthai_camera_roll_deg": 200.0}, None, "[driver] depthai_camera_roll_deg must be -180.0 to 180.0, got 200.0"),
    ({"driver.depthai_ir_projector": 1.5}, None, "[driver] depthai_ir_projector must be 0.0 to 1.0, got 1.5"),
    ({"driver.depthai_ir_projector": True}, None, "[driver] depthai_ir_projector must be float, got bool True"),
    ({"driver.depthai_usb_speed": "usb3"}, None,
     "[driver] depthai_usb_speed must be one of ['high', 'super', 'super-plus'], got 'usb3'"),
    ({"driver.depthai_keypoint_radius_px": 0}, None, "[driver] depthai_keypoint_radius_px must be 1 to 50, got 0"),
    ({"driver.depthai_keypoint_radius_px": 2.5}, None,
     "[driver] depthai_keypoint_radius_px must be int, got float 2.5"),
    (None, {"driver.depthai_camera_yaw_deg": 0.0}, "unknown key [driver] depthai_camera_yaw_deg"),
])
def test_bad_new_depthai_keys_are_refused_naming_the_key(shipped_config, edits, add, message):
    path = shipped_config(edits, add)
    with pytest.raises(ConfigError) as caught:
        load_config(path)
    assert str(caught.value).startswith(f"{path}: {message}")


@pytest.mark.parametrize("changes, message", [
    ({"driver.depthai_archive": "missing.tar.xz"}, r"^\[driver\] depthai_archive: NN archive .* does not exist$"),
])
def test_bad_depthai_settings_are_named(shipped_config, changes, message):
    config = load_config(shipped_config(changes))
    with pytest.raises(DriverError, match=message):
        build_driver(config, "depthai")
    with pytest.raises(DriverError, match=message):  # the check is the settings' own
        config.driver.depthai.check()


def test_a_depth_range_that_ends_before_it_starts_is_refused_with_the_config(shipped_config):
    path = shipped_config({"driver.depthai_depth_min_m": 3.0, "driver.depthai_depth_max_m": 1.0})
    with pytest.raises(ConfigError, match=re.escape(
            "[driver] depthai_depth_max_m (1.0) must be above [driver] depthai_depth_min_m (3.0)")):
        load_config(path)


def test_without_depthai_the_other_drivers_build_and_the_depthai_ones_say_what_is_missing(
        monkeypatch, shipped_config, caplog):
    monkeypatch.setitem(sys.modules, "depthai", None)  # import depthai now fails, as where it is not installed
    monkeypatch.delitem(sys.modules, "skelcast.drivers.depthai_pose")
    config = load_config(shipped_config())
    assert build_driver(config, "replay")[0].name == "replay"
    with pytest.raises(DriverError, match=r"^the depthai driver needs the depthai package \(.*\): pip install depthai$"):
        build_driver(config, "depthai")
    assert main(["devices"]) == 2
    assert "skelcast devices needs the oak extra (import of depthai halted" in caplog.text


@pytest.mark.skipif(not NO_DEVICE, reason="an OAK device is attached: this test is about having none")
def test_record_with_no_device_stops_on_time_and_says_why(tmp_path, caplog):
    out = tmp_path / "oak.mcap"
    assert main(["record", "--config", str(Path(__file__).resolve().parents[2] / "config.toml"), "--driver", "depthai",
                 "--seconds", "0.5", "--out", str(out)]) == 2
    assert "no OAK device found" in caplog.text and not out.exists()  # an empty recording is not kept


# --- on a real device ---------------------------------------------------------------------------------

@pytest.mark.skipif(NO_DEVICE, reason="no OAK device attached (dai.Device.getAllAvailableDevices() is empty)")
def test_a_real_device_starts_the_pipeline():
    """Needs the zoo model cached or the network; people in view are not required."""
    driver = DepthAIPoseDriver(SHIPPED)
    reader = threading.Thread(target=lambda: [None for _ in driver.frames()], daemon=True)
    reader.start()
    waited = threading.Event()
    for _ in range(300):
        if driver.health().state in ("running", "failed"):
            break
        waited.wait(0.1)
    state, error = driver.health().state, driver.health().last_error
    driver.stop()
    reader.join(timeout=5)
    assert state == "running", error


def test_a_device_that_cannot_be_opened_is_counted_and_retried(monkeypatch):
    """The path of a device that is listed but busy or gone (unplugged between listing and opening)."""
    monkeypatch.setenv("DEPTHAI_SEARCH_TIMEOUT", "200")  # ms: fail the open fast
    ghost = dai.DeviceInfo("14442C10D13EABCE00")
    monkeypatch.setattr(dai.Device, "getAllAvailableDevices", staticmethod(lambda: [ghost]))
    driver = DepthAIPoseDriver(replace(SHIPPED, device_id="14442C10D13EABCE00"), reconnect_s=(0.05, 0.1))
    reader = threading.Thread(target=lambda: list(driver.frames()))
    reader.start()
    waited = threading.Event()
    for _ in range(200):
        if driver.health().errors >= 2:
            break
        waited.wait(0.05)
    health = driver.health()
    driver.stop()
    reader.join(timeout=5)
    assert health.errors >= 2 and health.state == "reconnecting" and not health.connected
    assert health.last_error.startswith("OAK device 14442C10D13EABCE00:")
    assert not reader.is_alive() and driver.health().state == "stopped"


# --- the device side on fakes of dai.Device and dai.Pipeline (tests/drivers/fakes.py) --------------------


@pytest.mark.parametrize("version, ok", [
    ("3.0.0", False), ("3.3.9", False), ("2.30.0.0", False), ("3.4.0", True), ("3.12.0", True), ("3.10.1rc2", True)])
def test_depthai_version_floor(version, ok):
    if ok:
        require_depthai(version)
    else:
        with pytest.raises(DepthAIError, match=rf"needs depthai >= 3\.4 .*found {re.escape(version)}: pip install"):
            require_depthai(version)


def test_depthai_older_than_3_4_fails_at_open_naming_both_versions(monkeypatch):
    oak = FakeOak(monkeypatch, connections=[[spatial_detections([coco_person(0)])]])
    monkeypatch.setattr(dai, "__version__", "3.0.0")
    with pytest.raises(DepthAIError, match=r"^the depthai driver needs depthai >= 3\.4 .*, found 3\.0\.0: "):
        oak.run()
    assert oak.opened == [] and oak.driver.health().state == "failed"


def test_a_device_lost_mid_run_is_reconnected_not_fatal(monkeypatch, caplog):
    """depthai raises MessageQueue.QueueException, which is no RuntimeError, from a queue closed under it."""
    oak = FakeOak(monkeypatch, connections=[
        [spatial_detections([coco_person(0)]), dai.MessageQueue.QueueException("queue closed")],
        [spatial_detections([coco_person(1)])]])
    frames = oak.run()
    health = oak.driver.health()
    assert len(frames) == 2 and len(oak.opened) == 2 and all(p.started for p in oak.pipelines)
    assert health.errors == 1 and health.state == "stopped" and health.frames == 2
    assert f"OAK device {FAKE_ID}: queue closed; retrying" in caplog.text


def test_device_stamps_go_through_the_device_clock_wild_ones_dropped_and_jumps_followed(caplog):
    """Capture times are depthai's host-synced ones, through a DeviceClock of the device's own stamps: one stamp
    100 s off is dropped and counted, three in a row 5 s off are a jump, followed without losing them."""
    driver, person, epoch = DepthAIPoseDriver(SHIPPED), coco_person(0), 1_700_000_000_000_000_000

    def convert(k, device_shift_s=0.0):
        synced = datetime.timedelta(seconds=1000, milliseconds=100 * k)  # on dai.Clock
        device = synced - datetime.timedelta(seconds=900 - device_shift_s)  # up since 900 s on dai.Clock
        now = synced + datetime.timedelta(milliseconds=30)
        frames = list(driver.convert(spatial_detections([person], synced, device), now,
                                     epoch + now // datetime.timedelta(microseconds=1) * 1000))
        return [(f.capture_time_ns - epoch) // 1_000_000 for f in frames]  # ms on dai.Clock

    assert [convert(k) for k in range(10)] == [[1_000_000 + 100 * k] for k in range(10)]
    assert convert(10, device_shift_s=100.0) == [] and convert(11) == [1_001_100]
    health = driver.health()
    assert (health.clock_outliers, health.clock_resets, health.frames) == (1, 0, 11)
    assert [convert(k, device_shift_s=5.0) for k in (12, 13, 14)] == [[], [], [1_001_200, 1_001_300, 1_001_400]]
    health = driver.health()
    assert (health.clock_outliers, health.clock_resets, health.frames) == (1, 1, 14)
    assert any("depthai: clock re-synchronised (its time jumped" in m for m in caplog.messages)


def test_a_reconnected_device_resets_the_clock(monkeypatch):
    """Its clock began again with its boot: the next stamp sets the offset, no stamp is held or dropped."""
    before, after = datetime.timedelta(seconds=1000), datetime.timedelta(seconds=1)  # device time
    oak = FakeOak(monkeypatch, connections=[
        [spatial_detections([coco_person(0)], device_timestamp=before), dai.MessageQueue.QueueException("closed")],
        [spatial_detections([coco_person(1)], device_timestamp=after)]])
    assert len(oak.run()) == 2
    health = oak.driver.health()
    assert (health.clock_resets, health.clock_outliers, health.errors) == (1, 0, 1)


def test_the_driver_alone_reconnects(monkeypatch):
    oak = FakeOak(monkeypatch, connections=[[dai.MessageQueue.QueueException("queue closed")], []])
    oak.run()
    assert [o["reconnection_attempts"] for o in oak.opened] == [0, 0]  # depthai's own reconnect is off


@pytest.mark.parametrize("oak_kind, settings, message", [
    ({"stereo": False}, SHIPPED,
     rf"^\[driver\] depthai_device_id: OAK device {FAKE_ID} \(OAK-D\) has no calibrated stereo pair"),
    ({"colour": False}, SHIPPED,
     rf"^\[driver\] depthai_device_id: OAK device {FAKE_ID} \(OAK-D\) has no colour camera on CAM_A"),
    ({"archive_platforms": (dai.Platform.RVC4,)}, replace(SHIPPED, archive=Path("pose-rvc4.tar.xz")),
     rf"^\[driver\] depthai_archive: pose-rvc4.tar.xz is for RVC4, OAK device {FAKE_ID} \(OAK-D\) is RVC2"),
])
def test_settings_that_can_never_work_fail_at_once_naming_the_setting(monkeypatch, oak_kind, settings, message):
    oak = FakeOak(monkeypatch, connections=[[spatial_detections([coco_person(0)])]] * 10, **oak_kind)
    with pytest.raises(DepthAIError, match=message):
        oak.run(settings)
    assert len(oak.opened) == 1 and oak.driver.health().state == "failed"  # no retry


def test_a_zoo_model_that_cannot_be_resolved_fails_without_retry(monkeypatch, tmp_path):
    monkeypatch.setenv("DEPTHAI_ZOO_INTERNET_CHECK", "0")  # never download in a test
    monkeypatch.setenv("DEPTHAI_ZOO_CACHE_PATH", str(tmp_path))
    oak = FakeOak(monkeypatch, connections=[[]] * 10, archive_platforms=None)
    with pytest.raises(DepthAIError, match=r"^\[driver\] depthai_model: cannot get 'luxonis/no-such-model' for RVC2"):
        oak.run(replace(SHIPPED, model="luxonis/no-such-model"))
    assert len(oak.opened) == 1 and oak.driver.health().state == "failed"


def test_fps_defaults_to_10_and_stereo_runs_at_the_network_rate(monkeypatch, shipped_config):
    assert SHIPPED.fps == 10.0 and load_config(shipped_config()).driver.depthai.fps == 10.0
    for settings in (SHIPPED, replace(SHIPPED, fps=12.0, keypoint_radius_px=7)):
        oak = FakeOak(monkeypatch, connections=[[]])
        oak.run(settings)
        [pipeline] = oak.pipelines
        camera, stereo, network = (pipeline.nodes[k] for k in ("Camera", "StereoDepth", "SpatialDetectionNetwork"))
        assert camera.built[1]["sensorFps"] == settings.fps  # the colour sensor
        assert stereo.built[1] == {"autoCreateCameras": True, "size": (640, 400), "fps": settings.fps}  # the mono pair
        assert network.built[1]["fps"] == settings.fps and network.confidence == settings.detection_confidence
        # the network pairs depth with its own frames: it is given the stereo node, not a depth stream
        assert network.built[0][:2] == (camera, stereo)
        assert network.spatialLocationCalculator.initialConfig.getKeypointRadius() == settings.keypoint_radius_px


def test_usb_speed_and_ir_projector_reach_the_device(monkeypatch, caplog):
    oak = FakeOak(monkeypatch, connections=[[]], ir_projector=True)
    oak.run(replace(SHIPPED, usb_speed="high", ir_projector=0.6))
    assert oak.opened[0]["usb_speed"] == dai.UsbSpeed.HIGH and oak.opened[0]["ir_projector"] == 0.6
    oak = FakeOak(monkeypatch, connections=[[]])  # no IR projector on this one: left off, with a warning
    oak.run(replace(SHIPPED, ir_projector=0.6))
    assert oak.opened[0]["usb_speed"] == dai.UsbSpeed.SUPER and oak.opened[0]["ir_projector"] is None
    assert f"OAK device {FAKE_ID} has no IR dot projector" in caplog.text
    oak = FakeOak(monkeypatch, connections=[[]], ir_projector=True)
    oak.run(SHIPPED)
    assert oak.opened[0]["ir_projector"] is None  # 0: the projector stays as depthai starts it, off
