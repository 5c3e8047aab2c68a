"""`skelcast`: the one command line, with subcommands."""

import argparse
import json
import logging
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np
from skelcast.drivers.base import DriverError
from skelcast.model.contract import FPS, ModelFileError
from skelcast.model.data import (
    CMU_FPS,
    H36M_ACTIONS,
    DataFormatError,
    cmu_files,
    cmu_positions,
    h36m_positions,
    load_cmu,
    load_h36m,
    load_h36m_subjects,
    walking_gait,
)
from skelcast.model.demo_clip import DEMO_CLIP, build_demo_clip
from skelcast.model.evaluate import (
    METRICS,
    POSITIONS_WINDOWS,
    action_one_hot,
    evaluate,
    evaluate_cmu_positions,
    evaluate_positions,
    format_positions_table,
    format_table,
    markdown_positions_tables,
    markdown_tables,
)
from skelcast.model.predictors import load_predictor, training_info
from skelcast.model.recording import RecordingError, read_metadata, read_recording
from skelcast.model.runtime import OnnxForecaster
from skelcast.model.skeleton import forward_kinematics, native_to_world, to_canonical
from skelcast.model.tomlconfig import PACKAGE_ROOT, parse_override
from skelcast.node.config import LOG_LEVELS, ConfigError, load_config

log = logging.getLogger("skelcast")


CONFIG_HELP = " (default ./config.toml, else the packaged one)"


class CommandError(Exception):
    """A command that cannot do what was asked; main() logs it and exits 2."""


def cmd_info(args):
    """Summarise a recording (default: the shipped demo clip)."""
    path = Path(args.recording)
    frames = list(read_recording(path))
    if not frames:
        print(f"{path}: no frames")
        return 0
    stamps = np.array([f.capture_time_ns for f in frames], dtype=np.int64)
    positions = np.stack([f.positions for f in frames])
    duration = (stamps[-1] - stamps[0]) / 1e9
    heights = np.nanmax(positions[..., 2], axis=1) - np.nanmin(positions[..., 2], axis=1)
    lo, hi = np.nanmin(positions, axis=(0, 1)), np.nanmax(positions, axis=(0, 1))
    print(f"recording  {path}")
    for key, value in read_metadata(path).items():
        print(f"  {key}: {value}")
    print(f"frames     {len(frames)} from {len({f.source for f in frames})} source(s), "
          f"tracks {sorted({f.track_id for f in frames})}")
    print(f"duration   {duration:.2f} s, mean rate {(len(frames) - 1) / duration:.2f} Hz" if duration > 0
          else "duration   0 s")
    print(f"extent     x {lo[0]:.2f}..{hi[0]:.2f} m, y {lo[1]:.2f}..{hi[1]:.2f} m, z {lo[2]:.2f}..{hi[2]:.2f} m"
          f" (frame {frames[0].frame_id})")
    print(f"body       lowest-to-highest joint {np.nanmin(heights):.2f}..{np.nanmax(heights):.2f} m, "
          f"missing joints {int(np.isnan(positions).any(axis=2).sum())}")
    return 0


def cmd_make_demo(args):
    """Rebuild the demo clip from the CMU walking files."""
    cmu_root = args.cmu_root or load_config(args.config)["data"]["cmu_root"]
    out, count = build_demo_clip(cmu_root, args.out)
    print(f"wrote {out}: {count} frames, {count / FPS:.1f} s at {FPS} Hz")
    return 0


def cmd_datasets(args):
    """Load every Human3.6M subject and CMU file through the loaders; print sizes and time taken."""
    config = load_config(args.config)
    start = time.perf_counter()
    rows = load_h36m_subjects(config["data"]["h36m_root"], args.subjects)
    positions = load_h36m_subjects(config["data"]["h36m_root"], args.subjects, loader=h36m_positions)
    h36m_time = time.perf_counter() - start
    for subject in args.subjects:
        frames = sum(len(v) for (s, _, _), v in rows.items() if s == subject)
        files = sum(1 for s, _, _ in rows if s == subject)
        print(f"H3.6M S{subject:<3} {files:3d} files, {frames:7d} frames at 25 Hz ({frames / FPS / 60:.1f} min)")
    start = time.perf_counter()
    print(f"H3.6M      canonical positions: {sum(len(p) for p in positions.values())} frames")
    cmu = {p: (load_cmu(p), cmu_positions(p)) for p in cmu_files(config["data"]["cmu_root"])}
    cmu_time = time.perf_counter() - start
    cmu_frames = sum(len(r) for r, _ in cmu.values())
    print(f"CMU        {len(cmu):3d} files, {cmu_frames:7d} frames at 25 Hz ({cmu_frames / FPS / 60:.1f} min)")
    for path in cmu_files(config["data"]["cmu_root"], actions=("walking",)):
        speed, stride = walking_gait(path)
        print(f"  {path.name}: at {CMU_FPS} Hz walks {speed:.2f} m/s with a {stride:.2f} s stride")
    print(f"loaded in {h36m_time:.2f} s (H3.6M rows and positions) + {cmu_time:.2f} s (CMU rows and positions)")
    return 0


def print_config(config):
    for section, values in config.items():
        print(f"[{section}]")
        for key, value in values.items():
            print(f"{key} = {str(value)!r}" if isinstance(value, Path) else f"{key} = {value!r}")


def cmd_config(args):
    """Check a config file and print its resolved values."""
    print_config(load_config(args.config))
    return 0


def cmd_train(args):
    """Train a model from a training config (needs the train extras: torch)."""
    from skelcast.model.train import (  # torch: only for this command
        CHECKPOINT_NAME,
        PositionsTrainer,
        Trainer,
        load_train_config,
    )

    config = load_train_config(args.config, [parse_override(text) for text in args.set])
    if args.threads:
        config["train"]["threads"] = args.threads
    run_dir = args.run_dir or Path("runs") / Path(args.config).stem
    checkpoint = run_dir / CHECKPOINT_NAME
    if args.resume and not checkpoint.exists():
        raise CommandError(f"nothing to resume: {checkpoint} does not exist")
    if not args.resume and checkpoint.exists():
        raise CommandError(f"{run_dir} already holds a run: pass --resume or another --run-dir")
    trainer = (PositionsTrainer if config["model"]["representation"] == "positions" else Trainer)(config, run_dir)
    if args.resume:
        trainer.resume()
        log.info("resumed %s at step %d", run_dir, trainer.step)
    trainer.run(args.steps)
    print(f"run {run_dir}: step {trainer.step}, checkpoint {trainer.checkpoint_path}")
    return 0


def cmd_evaluate(args):
    """Evaluate a model (.onnx or checkpoint .pt) with the Human3.6M protocol, zero-velocity beside it.

    --metric positions scores a positions model (the node's) by MPJPE, world and root-relative, with
    zero- and constant-velocity beside it; --cmu-root adds the cross-dataset check on CMU windows.
    """
    h36m_root = args.h36m_root or load_config(args.config)["data"]["h36m_root"]
    if args.noise_m < 0:
        raise CommandError(f"--noise-m must be >= 0, got {args.noise_m}")
    if args.metric == "positions" and args.model and Path(args.model).suffix != ".pt":
        from skelcast.node.forecaster import PositionsForecaster

        predict = PositionsForecaster(args.model, threads=args.threads)  # refuses a non-positions model by name
    else:
        predict = load_predictor(args.model, args.threads) if args.model else None
    if args.metric == "positions":
        result = evaluate_positions(predict, h36m_root, args.subject, num_windows=args.windows or POSITIONS_WINDOWS,
                                    noise_m=args.noise_m)
        print(format_positions_table(result))
        if args.cmu_root:
            result["cmu"] = evaluate_cmu_positions(predict, args.cmu_root)
            print()
            print(format_positions_table(result["cmu"]))
    else:
        result = evaluate(predict, h36m_root, args.subject, metric=args.metric, num_windows=args.windows or 8,
                          labelled=getattr(predict, "labelled", False))
        print(format_table(result))
    result["model"] = str(args.model) if args.model else None
    result["training"] = training_info(args.model) if args.model else None
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


def cmd_export(args):
    """Export a trained checkpoint to a self-contained ONNX file, with its subject-11 figures.

    A positions checkpoint also gets its error radii (subject 11) and their coverage on CMU windows.
    """
    from skelcast.model.export import export_checkpoint  # torch and onnx: only for this command

    config = load_config(args.config)
    _, text = export_checkpoint(args.checkpoint, args.out, args.h36m_root or config["data"]["h36m_root"],
                                config["data"]["cmu_root"], args.threads)
    print(text)
    return 0


def cmd_report(args):
    """Print markdown tables of evaluate --json results (same subject, metric and windows)."""
    named = {}
    for item in args.results:
        label, _, path = item.partition("=")
        named[label] = json.loads(Path(path).read_text())
    keys = {(r["subject"], r["metric"], r["num_windows"], r.get("noise_m", 0.0)) for r in named.values()}
    if len(keys) != 1:
        raise CommandError(f"results from different evaluations cannot share a table: {sorted(keys)}")
    metric = next(iter(keys))[1]
    if metric == "positions":
        print(markdown_positions_tables(named, args.actions))
    else:
        print(markdown_tables(named, args.actions, decimals=3 if metric == "euler" else 1))
    return 0


def cmd_baseline(args):
    """Build the constant-velocity positions model (ONNX) with its subject-11 error radii."""
    from skelcast.model.baselines import write_constant_velocity_onnx  # needs onnx (train extras)

    h36m_root = args.h36m_root or load_config(args.config)["data"]["h36m_root"]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    metadata = write_constant_velocity_onnx(args.out, h36m_root)
    print(f"wrote {args.out}: {metadata['radius_definition']}")
    return 0


DRIVERS = ("replay", "serial", "depthai")


def build_driver(config, driver_kind=None, port=None):
    """(driver, sensor-to-world transform) of a config's [driver] section; `port` overrides serial_port."""
    from skelcast.drivers.base import SensorTransform

    d = config["driver"]
    kind = driver_kind or d["kind"]
    placement = SensorTransform.from_config(d["sensor_rpy_deg"], d["sensor_xyz_m"])
    if kind == "replay":
        from skelcast.drivers.replay import ReplayDriver

        return ReplayDriver(d["recording"], rate=d["rate"], loop=d["loop"]), placement
    if kind == "serial":
        from skelcast.drivers.serial_bridge import SerialBridgeDriver

        try:
            return SerialBridgeDriver(port or d["serial_port"], d["serial_baud"], d["serial_joint_map"]), placement
        except ValueError as exc:
            raise CommandError(f"[driver] serial_joint_map: {exc}") from None
    if kind == "depthai":
        return build_depthai_driver(d, placement)
    raise CommandError(f"unknown driver {kind!r}: this build has {', '.join(DRIVERS)}")


def build_depthai_driver(d, placement):
    """The OAK driver of the [driver] depthai_* keys, and its optical-to-world transform."""
    try:
        from skelcast.drivers.depthai_pose import DepthAIPoseDriver, DepthAISettings, optical_to_level
    except ImportError as exc:
        raise CommandError(f"the depthai driver needs the depthai package ({exc}): pip install depthai") from None
    if d["depthai_archive"] is not None and not d["depthai_archive"].is_file():
        raise CommandError(f"[driver] depthai_archive: NN archive {d['depthai_archive']} does not exist")
    if len(d["depthai_stereo_resolution"]) != 2:
        raise CommandError(f"[driver] depthai_stereo_resolution must be [width, height], "
                           f"got {d['depthai_stereo_resolution']}")
    if not 0 <= d["depthai_depth_min_m"] < d["depthai_depth_max_m"]:
        raise CommandError(f"[driver] depthai_depth_min_m ({d['depthai_depth_min_m']}) must be >= 0 and below "
                           f"depthai_depth_max_m ({d['depthai_depth_max_m']})")
    settings = DepthAISettings(
        model=d["depthai_archive"] or d["depthai_model"], device_id=d["depthai_device_id"], fps=d["depthai_fps"],
        stereo_resolution=tuple(d["depthai_stereo_resolution"]), depth_min_m=d["depthai_depth_min_m"],
        depth_max_m=d["depthai_depth_max_m"], detection_confidence=d["depthai_detection_confidence"],
        keypoint_confidence=d["depthai_keypoint_confidence"])
    camera = optical_to_level(d["depthai_camera_height_m"], d["depthai_camera_pitch_deg"])
    return DepthAIPoseDriver(settings), camera.then(placement)


def recording_path(template, start_ns):
    """A new recording's path from a template ("{start}" = UTC start time); an existing file is refused."""
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(start_ns / 1e9))
    path = Path(template.replace("{start}", stamp))
    if path.exists():
        raise CommandError(f"{path} exists: a recording is never overwritten")
    return path


def build_node(config, driver_kind=None, port=None):
    """The node of a config: driver, model, publisher (bound), transform, recorder."""
    from skelcast.model.recording import RecordingWriter
    from skelcast.node.forecaster import PositionsForecaster
    from skelcast.node.runner import Node
    from skelcast.node.transport import Publisher

    n = config["node"]
    driver, transform = build_driver(config, driver_kind, port)
    forecaster = PositionsForecaster(config["model"]["path"], threads=config["model"]["threads"])
    targets = []
    for target in config["publish"]["udp_targets"]:
        host, _, port = target.rpartition(":")
        if not host or not port.isdigit():
            raise CommandError(f"[publish] udp_targets entry {target!r} is not host:port")
        targets.append((host, int(port)))
    recorder = None
    if config["record"]["path"]:
        path = recording_path(config["record"]["path"], time.time_ns())
        recorder = RecordingWriter(path, {"origin": f"skelcast run, driver {driver.name}",
                                          "model": forecaster.name, "model_sha256": forecaster.sha256})
        log.info("recording input frames and forecasts to %s", path)
    publisher = Publisher(config["publish"]["endpoint"], udp_targets=targets)
    node = Node(driver, forecaster, publisher, transform, coast_after_s=n["coast_after_s"],
                lost_after_s=n["lost_after_s"], max_age_s=n["max_age_s"], recorder=recorder)
    return node, publisher


def cmd_devices(args):
    """List the attached OAK (DepthAI) devices: the ids [driver] depthai_device_id takes."""
    try:
        import depthai as dai
    except ImportError as exc:
        raise CommandError(f"listing OAK devices needs the depthai package ({exc}): pip install depthai") from None
    devices = dai.Device.getAllAvailableDevices()
    for info in devices:
        print(f"{info.getDeviceId()}  name {info.name}  platform {info.platform.name}  state {info.state.name}")
    if not devices:
        print("no OAK device found (check the USB cable, and on Linux the udev rule in the README)")
    return 0


RENDER_FUTURE = 10  # frames of ground truth drawn when no model says otherwise
LABEL_MODEL = PACKAGE_ROOT / "model/weights/mhu_h36m_label.onnx"


def expmap_positions(rows):
    """Human3.6M exp-map rows -> canonical positions, root-relative (as the protocol scores them)."""
    return to_canonical(native_to_world(forward_kinematics(rows, "h36m")), "h36m")


def clip_motion(clip, model_path=None, start_s=0.0, track=None):
    """(Motion, title) of a clip from `start_s`: 30 observed frames, the truth after them, a model's forecast.

    A positions model (and no model) takes a recording or a Human3.6M / CMU text file in the world frame;
    an exp-map model takes a Human3.6M file and is drawn root-relative, as the protocol scores it.
    """
    from skelcast.drivers.replay import load_frames
    from skelcast.model.render import Motion

    clip, start = Path(clip), round(start_s * FPS)
    model = OnnxForecaster(model_path) if model_path else None
    expmap = model is not None and len(model.session.get_inputs()[0].shape) == 3
    if expmap:
        rows = load_h36m(clip)  # exp-map rows at 25 Hz; a file of another width is a DataFormatError
        window = rows[start:start + 30]
        forecast_rows = model(window[None])[0] if len(window) == 30 else None
        sequence = rows
    else:
        frames = load_frames(clip)
        tracks = sorted({f.track_id for f in frames})
        chosen = tracks[0] if track is None and tracks else track
        frames = [f for f in frames if f.track_id == chosen]
        if not frames:
            raise CommandError(f"{clip}: no frames of track {chosen} (tracks: {tracks})")
        stamps = np.array([f.capture_time_ns for f in frames])
        period_ms = float(np.median(np.diff(stamps))) / 1e6 if len(stamps) > 1 else 0.0
        if abs(period_ms - 1000 / FPS) > 4:
            raise CommandError(f"{clip}: frames {period_ms:.1f} ms apart; render draws {FPS} Hz clips")
        sequence = np.stack([f.positions for f in frames])
    observed = sequence[start:start + 30]
    if len(observed) < 30:
        raise CommandError(f"{clip}: {len(sequence)} frames; 30 observed frames from --start {start_s} s need "
                           f"{start + 30}")
    if expmap:
        horizon = len(forecast_rows)
        truth, forecast = sequence[start + 30:start + 30 + horizon], expmap_positions(forecast_rows)
        observed, truth = expmap_positions(observed), expmap_positions(truth) if len(truth) else None
    else:
        if model is not None and np.isnan(observed).any():
            raise CommandError(f"{clip}: joints missing in the observed window at --start {start_s} s: pick another")
        forecast = model(observed[None])[0] if model is not None else None
        horizon = len(forecast) if forecast is not None else RENDER_FUTURE
        truth = sequence[start + 30:start + 30 + horizon]
        truth = truth if len(truth) else None
    title = f"{clip.name} from {start_s:.2f} s" + (f", {Path(model_path).name}" if model_path else "")
    return Motion(observed, truth, forecast, 1.0 / FPS), title


def cmd_transfer(args):
    """Observe a Human3.6M clip, then generate the --to activity with the label-conditioned MHU, and draw it."""
    from skelcast.model.render import Motion, RenderError, render

    model = OnnxForecaster(args.model)
    if "action" not in [i.name for i in model.session.get_inputs()]:
        raise CommandError(f"{args.model} takes no activity label: export a model trained with [model] labels = true")
    labels = {}
    for option, action in (("--to", args.to), ("--against", args.against)):
        try:
            labels[option] = None if action is None else action_one_hot(action, 1)
        except ValueError as exc:
            raise CommandError(f"{option}: {exc}") from None
    rows, start = load_h36m(Path(args.clip)), round(args.start * FPS)
    observed_rows = rows[start:start + 30]
    if len(observed_rows) < 30:
        raise CommandError(f"{args.clip}: {len(rows)} frames; 30 observed frames from --start {args.start} s "
                           f"need {start + 30}")
    frames = round(args.seconds * FPS)
    generated = expmap_positions(generate_with_label(model, observed_rows, labels["--to"], frames))
    observed = expmap_positions(observed_rows)
    motion = Motion(observed, None, generated, 1.0 / FPS)
    try:
        count = render(motion, args.out, f"{Path(args.clip).name} from {args.start:.2f} s, then {args.to}")
    except RenderError as exc:
        raise CommandError(str(exc)) from None
    print(f"wrote {args.out}: {count} frames ({frames} generated)")
    print(f"mean joint speed: observed {mean_joint_speed(observed):.3f} m/s, "
          f"generated {mean_joint_speed(generated):.3f} m/s")
    if labels["--against"] is not None:  # the label's effect: the same observation generated as another activity
        other = expmap_positions(generate_with_label(model, observed_rows, labels["--against"], frames))
        distance = np.linalg.norm(generated - other, axis=-1).mean(axis=-1)
        marks = [f"{s:g} s {distance[round(s * FPS) - 1]:.3f} m" for s in (0.4, 1.0, 2.0, 4.0)
                 if round(s * FPS) <= frames]
        print(f"mean joint distance from the {args.against} generation: " + ", ".join(marks))
    return 0


def generate_with_label(model, observed_rows, label, frames):
    """`frames` exp-map rows generated after `observed_rows` (30), 25 at a time, each call observing the last 30."""
    history, generated = observed_rows, []
    while sum(map(len, generated)) < frames:
        generated.append(model(history[None], action=label)[0])
        history = np.concatenate([history, generated[-1]])[-30:]
    return np.concatenate(generated)[:frames]


def mean_joint_speed(positions, fps=FPS):
    """Mean over frames and joints of |position change| x fps, in m/s (positions (T, joints, 3) in metres)."""
    return float(np.linalg.norm(np.diff(positions, axis=0), axis=-1).mean() * fps)


def cmd_render(args):
    """Draw a clip's observed frames, ground truth and (with --model) forecast: a PNG strip or a GIF/MP4."""
    from skelcast.model.render import RenderError, render

    motion, title = clip_motion(args.clip, args.model, args.start, args.track)
    try:
        count = render(motion, args.out, title)
    except RenderError as exc:
        raise CommandError(str(exc)) from None
    print(f"wrote {args.out}: {count} frames")
    return 0


def cmd_record(args):
    """Record a driver's frames (world frame, after the sensor transform) to a new recording file."""
    from skelcast.model.recording import RecordingWriter

    config = load_config(args.config)
    driver, transform = build_driver(config, args.driver, args.port)
    path = recording_path(str(args.out), time.time_ns())
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: driver.stop())
    if args.seconds:  # a timer, not a check per frame: a source that sends nothing must stop too
        threading.Timer(args.seconds, driver.stop).start()
    count = 0
    with RecordingWriter(path, {"origin": f"skelcast record, driver {driver.name}"}) as writer:
        for frame in driver.frames():
            frame.positions, frame.frame_id = transform.apply(frame.positions), "world"
            writer.write(frame, publish_time_ns=time.time_ns())
            count += 1
    print(f"wrote {path}: {count} frames from {driver.name}")
    if count == 0:
        health = driver.health()
        log.error("no frames recorded: driver %s %s%s", driver.name, health.state,
                  f" ({health.last_error})" if health.last_error else "")
        return 2
    return 0


def cmd_serial_send(args):
    """Stream a recording over a serial port at its real rate, as a mocap bridge would (wire format v1)."""
    import serial
    from skelcast.drivers.replay import ReplayDriver
    from skelcast.drivers.serial_bridge import encode_hello, encode_skeleton, joint_names_hash

    driver = ReplayDriver(args.recording, rate=1.0, loop=False)
    try:
        port = serial.Serial(args.port, args.baud)
    except (serial.SerialException, OSError) as exc:
        raise CommandError(f"cannot open {args.port}: {exc}") from None
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: driver.stop())
    start, sent = time.monotonic_ns(), 0
    with port:
        port.write(b"\x00" + encode_hello(0, 0, 17, joint_names_hash(), 1, FPS))  # 0x00: resync
        for sequence, frame in enumerate(driver.frames(), start=1):
            device_us = (time.monotonic_ns() - start) // 1000
            port.write(encode_skeleton(sequence, device_us, frame.positions, frame.confidence, args.millimetres))
            sent += 1
    print(f"sent {sent} frames of {args.recording} to {args.port}")
    return 0


def cmd_run(args):
    """Run the node: frames from the driver, forecasts published on ZeroMQ, until Ctrl-C or the end."""
    config = load_config(args.config)
    if args.endpoint:
        config["publish"]["endpoint"] = args.endpoint
    if args.print_config:
        print_config(config)
        return 0
    logging.getLogger().setLevel(args.log_level or config["logging"]["level"])
    node, publisher = build_node(config, args.driver, args.port)
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: node.stop_event.set())
    log.info("publishing on %s, model %s, driver %s", publisher.endpoint, node.forecaster.name, node.driver.name)
    try:
        counters = node.run(status_every_s=config["node"]["status_every_s"])
    finally:
        publisher.close()
    log.info("stopped: %s", counters)
    return 2 if node.driver_error else 0


def _subscriber(args, kind):
    from skelcast.node.transport import Subscriber

    return Subscriber(args.endpoint, kind, conflate=kind == "forecast" and not args.all)


def cmd_echo(args):
    """Print the node's messages readably (newest forecast first; --all for every message)."""
    subscriber = _subscriber(args, args.kind)
    try:
        for _ in range(args.count) if args.count else iter(int, 1):
            message = subscriber.receive(timeout_s=args.timeout)
            if message is None:
                raise CommandError(f"no {args.kind} message from {args.endpoint} within {args.timeout} s")
            print(describe_message(*message))
    finally:
        subscriber.close()
    return 0


def describe_message(kind, body):
    if kind != "forecast":
        return f"{kind}: " + json.dumps({k: v for k, v in body.items() if k not in ("schema", "version", "kind")},
                                        default=str)
    lines = [f"forecast seq {body['seq']} origin {body['origin_ns']} ns, {len(body['people'])} people, "
             f"horizon {body['horizon']} x {body['dt_s'] * 1000:.0f} ms, model {body['model']['name']}"]
    for person in body["people"]:
        pelvis_now, pelvis_end = person["observed"][0], person["forecast"][-1, 0]
        lines.append(f"  track {person['track_id']} {person['state']}: pelvis "
                     f"({pelvis_now[0]:.2f}, {pelvis_now[1]:.2f}, {pelvis_now[2]:.2f}) m -> "
                     f"({pelvis_end[0]:.2f}, {pelvis_end[1]:.2f}, {pelvis_end[2]:.2f}) m at "
                     f"+{body['horizon'] * body['dt_s']:.2f} s, radius up to {person['radius'][-1].max():.2f} m, "
                     f"imputed {int(person['imputed'].sum())}")
    return "\n".join(lines)


def cmd_hz(args):
    """Measure the forecast rate and capture-to-receive latency, like `ros2 topic hz`."""
    args.all = True
    subscriber = _subscriber(args, "forecast")
    try:
        arrivals, latencies, deadline = [], [], time.monotonic() + args.seconds
        while time.monotonic() < deadline:
            message = subscriber.receive(timeout_s=args.timeout)
            if message is None:
                raise CommandError(f"no forecast from {args.endpoint} within {args.timeout} s")
            arrivals.append(time.monotonic())
            latencies.append((time.time_ns() - message[1]["origin_ns"]) / 1e6)
        gaps = np.diff(arrivals)
        print(f"rate {1 / gaps.mean():.2f} Hz over {len(arrivals)} messages (min gap {gaps.min() * 1000:.1f} ms, "
              f"max {gaps.max() * 1000:.1f} ms); capture-to-receive latency p50 {np.percentile(latencies, 50):.1f} ms, "
              f"p99 {np.percentile(latencies, 99):.1f} ms")
    finally:
        subscriber.close()
    return 0


def cmd_bench(args):
    """Forecast and arrival-to-publish latency for 1, 4 and 16 tracks, the node's way and the naive way."""
    from skelcast.node.bench import format_rows, run_bench

    model = args.model or load_config(args.config)["model"]["path"]
    print(format_rows(run_bench(model, args.tracks, args.ticks, args.threads), model, args.threads))
    return 0


def build_parser():
    parser = argparse.ArgumentParser(prog="skelcast", description="Live human-skeleton forecasting node.")
    parser.add_argument("--log-level", choices=LOG_LEVELS, help="default INFO, or the config's for run")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def add(name, func, help_text):
        p = sub.add_parser(name, help=help_text, description=func.__doc__)
        p.set_defaults(func=func)
        return p

    p = add("info", cmd_info, "summarise a recording (default: the demo clip)")
    p.add_argument("recording", nargs="?", default=str(DEMO_CLIP))

    p = add("make-demo", cmd_make_demo, "rebuild the demo clip from the CMU walking files")
    p.add_argument("--config", help="config file giving [data] cmu_root" + CONFIG_HELP)
    p.add_argument("--cmu-root", type=Path, help="CMU folder (overrides the config)")
    p.add_argument("--out", type=Path, default=DEMO_CLIP)

    p = add("datasets", cmd_datasets, "load all mocap data through the loaders, print sizes and time")
    p.add_argument("--config", help="config file" + CONFIG_HELP)
    p.add_argument("--subjects", type=int, nargs="+", default=[1, 6, 7, 8, 9, 11])

    p = add("train", cmd_train, "train a forecasting model from a training config")
    p.add_argument("--config", required=True, help="training config, e.g. model/configs/mhu_full.toml")
    p.add_argument("--run-dir", type=Path, help="run directory (default runs/<config name>)")
    p.add_argument("--resume", action="store_true", help="continue the run in --run-dir from its checkpoint")
    p.add_argument("--steps", type=int, help="stop at this step (default: the config's steps)")
    p.add_argument("--threads", type=int, help="torch threads (overrides the config)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help='replace a key of the config, value in TOML syntax (e.g. --set model.context="encoder"); '
                        "repeatable, checked like the file")

    p = add("evaluate", cmd_evaluate, "Human3.6M protocol errors of a model beside zero-velocity")
    p.add_argument("--model", help=".onnx file or trainer checkpoint .pt (omit: zero-velocity only)")
    p.add_argument("--subject", type=int, default=11)
    p.add_argument("--metric", choices=METRICS + ("positions",), default="euler",
                   help="euler or mpjpe for exp-map models, positions for the node's models")
    p.add_argument("--windows", type=int, help="per action: 8 (the seed paper; default) or 256 (the 3D "
                                               "literature; the positions default)")
    p.add_argument("--cmu-root", type=Path, help="positions: also score CMU windows from this folder")
    p.add_argument("--noise-m", type=float, default=0.0,
                   help="positions: Gaussian noise (metres) added to the observed frames of every predictor")
    p.add_argument("--json", type=Path, help="also write the result as JSON here")
    p.add_argument("--config", help="config giving [data] h36m_root" + CONFIG_HELP)
    p.add_argument("--h36m-root", type=Path, help="Human3.6M folder (overrides the config)")
    p.add_argument("--threads", type=int, default=2)

    p = add("export", cmd_export, "export a trained checkpoint to ONNX")
    p.add_argument("--checkpoint", type=Path, required=True)
    p.add_argument("--out", type=Path, default=Path("model/weights/mhu_h36m.onnx"))
    p.add_argument("--config", help="config giving [data] h36m_root" + CONFIG_HELP)
    p.add_argument("--h36m-root", type=Path, help="Human3.6M folder (overrides the config)")
    p.add_argument("--threads", type=int, default=2)

    p = add("report", cmd_report, "markdown tables of evaluate --json results")
    p.add_argument("results", nargs="+", metavar="LABEL=JSON")
    p.add_argument("--actions", nargs="*", default=["walking", "greeting", "walkingdog", "discussion", "posing",
                                                     "takingphoto"], help="per-action tables (default: Table 2's)")

    p = add("record", cmd_record, "record a driver's frames to a recording (MCAP)")
    p.add_argument("--out", type=Path, required=True, help='new file; "{start}" becomes the UTC start time')
    p.add_argument("--config", help="config file" + CONFIG_HELP)
    p.add_argument("--driver", choices=DRIVERS, help="driver kind (overrides [driver] kind)")
    p.add_argument("--seconds", type=float, help="stop after this long (default: Ctrl-C or the driver's end)")

    p.add_argument("--port", help="serial driver: the port (overrides [driver] serial_port)")

    add("devices", cmd_devices, "list the attached OAK (DepthAI) devices")

    p = add("render", cmd_render, "draw observed frames, ground truth and a forecast (PNG strip, GIF, MP4)")
    p.add_argument("--clip", required=True, help="recording (.mcap) or Human3.6M / CMU text file")
    p.add_argument("--model", help="ONNX model (positions or exp-map) whose forecast is drawn")
    p.add_argument("--start", type=float, default=0.0, help="seconds into the clip of the first observed frame")
    p.add_argument("--track", type=int, help="recording: the track to draw (default: the lowest id)")
    p.add_argument("--out", type=Path, required=True, help=".png (strip of frames), .gif or .mp4 (animation)")

    p = add("transfer", cmd_transfer, "observe a clip, then generate another activity (motion transfer) and draw it")
    p.add_argument("--clip", required=True, help="Human3.6M exp-map file whose frames are observed")
    p.add_argument("--to", required=True, help="activity to generate: " + ", ".join(H36M_ACTIONS))
    p.add_argument("--seconds", type=float, default=2.0, help="how long to generate")
    p.add_argument("--start", type=float, default=0.0, help="seconds into the clip of the first observed frame")
    p.add_argument("--model", default=str(LABEL_MODEL), help="label-conditioned exp-map ONNX model")
    p.add_argument("--out", type=Path, required=True, help=".png (strip of frames), .gif or .mp4 (animation)")
    p.add_argument("--against", help="also generate this activity (e.g. the clip's own) and print how far "
                                     "the two motions are apart: the label's effect")

    p = add("serial-send", cmd_serial_send, "stream a recording over a serial port in the bridge's wire format")
    p.add_argument("--port", required=True)
    p.add_argument("--baud", type=int, default=460800)
    p.add_argument("--millimetres", action="store_true", help="int16 mm frames (type 2) instead of float32")
    p.add_argument("recording", nargs="?", default=str(DEMO_CLIP))

    p = add("run", cmd_run, "run the node (the main job)")
    p.add_argument("--config", help="config file" + CONFIG_HELP)
    p.add_argument("--driver", choices=DRIVERS, help="driver kind (overrides [driver] kind)")
    p.add_argument("--port", help="serial driver: the port (overrides [driver] serial_port)")
    p.add_argument("--endpoint", help="ZeroMQ endpoint to bind (overrides [publish] endpoint)")
    p.add_argument("--print-config", action="store_true", help="print the resolved config and exit")

    for name, func, text in (("echo", cmd_echo, "print the node's messages"),
                             ("hz", cmd_hz, "forecast rate and latency")):
        p = add(name, func, text)
        p.add_argument("--endpoint", default="tcp://127.0.0.1:5555")
        p.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for a message")
        if name == "echo":
            p.add_argument("--kind", choices=("forecast", "meta", "status"), default="forecast")
            p.add_argument("--count", type=int, default=0, help="stop after this many messages (0 = never)")
            p.add_argument("--all", action="store_true", help="every message, not only the newest")
        else:
            p.add_argument("--seconds", type=float, default=5.0)

    p = add("bench", cmd_bench, "node latency and tick rate on this machine (a benchmark, prints figures)")
    p.add_argument("--model", type=Path, help="ONNX positions model (default: the config's)")
    p.add_argument("--config", help="config file" + CONFIG_HELP)
    p.add_argument("--tracks", type=int, nargs="+", default=[1, 4, 16])
    p.add_argument("--ticks", type=int, default=200)
    p.add_argument("--threads", type=int, default=1, help="onnxruntime threads (1 = one core)")

    p = add("baseline", cmd_baseline, "build the constant-velocity positions model")
    p.add_argument("--out", type=Path, default=Path("model/weights/constant_velocity_xyz.onnx"))
    p.add_argument("--config", help="config giving [data] h36m_root" + CONFIG_HELP)
    p.add_argument("--h36m-root", type=Path, help="Human3.6M folder (overrides the config)")

    p = add("config", cmd_config, "check a config file and print its resolved values")
    p.add_argument("--config", help="config file" + CONFIG_HELP)
    return parser


def main(argv=None):
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level or "INFO", format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        return args.func(args)
    except (CommandError, ConfigError, DataFormatError, DriverError, RecordingError, ModelFileError, OSError) as exc:
        log.error("%s", exc)
        return 2


if __name__ == "__main__":
    sys.exit(main())
