"""`skelcast`: the one command line, with subcommands."""

import argparse
import json
import logging
import signal
import sys
import threading
import time
from pathlib import Path

from skelcast.drivers.base import DriverError
from skelcast.model.data.demo_clip import DEMO_CLIP, build_demo_clip
from skelcast.model.data.mocap import (
    H36M_ACTIONS,
    DataFormatError,
    describe_datasets,
)
from skelcast.model.data.recording import RecordingError
from skelcast.model.evaluation.clips import ClipError
from skelcast.model.evaluation.evaluate import (
    METRICS,
    EvaluationError,
    evaluate_model,
    report_tables,
)
from skelcast.model.evaluation.evaluate_real import evaluate_real_model
from skelcast.model.evaluation.render import RenderError
from skelcast.model.evaluation.transfer import TransferError
from skelcast.model.runtime.contract import HISTORY, ModelFileError
from skelcast.model.runtime.rate import FPS
from skelcast.model.runtime.tomlconfig import PACKAGE_ROOT, parse_override
from skelcast.node.assembly import (
    DRIVERS,
    build_driver,
    build_node,
    forecast_settings,
    record_frames,
    recording_path,
)
from skelcast.node.config import LOG_LEVELS, ConfigError, default_config_path, load_config
from skelcast.node.signals import PROCESS_SIGNALS

log = logging.getLogger("skelcast")


CONFIG_HELP = " (default ./config.toml, else the packaged one)"


class CommandError(Exception):
    """A command that cannot do what was asked; main() logs it and exits 2."""


def cmd_info(args):
    """Summarise a recording or a Human3.6M / CMU text file (default: the shipped demo clip)."""
    from skelcast.model.data.recording import describe_recording

    print(describe_recording(args.recording))
    return 0


def data_root(config, key, flag):
    """A [data] root of a loaded config; CommandError saying how to set it when the config sets none."""
    root = config["data"][key]
    if root is None:
        raise CommandError(f"[data] {key} is not set: the installed package's config (used when there is no "
                           f"./config.toml) names no data; pass {flag}, or --config with a config.toml that sets it")
    return root


def cmd_make_demo(args):
    """Rebuild the demo clip from the CMU walking files."""
    cmu_root = args.cmu_root or data_root(load_config(args.config), "cmu_root", "--cmu-root")
    out, count = build_demo_clip(cmu_root, args.out)
    print(f"wrote {out}: {count} frames, {count / FPS:.1f} s at {FPS} Hz")
    return 0


def cmd_datasets(args):
    """Load every Human3.6M subject and CMU file through the loaders; print sizes and time taken."""
    config = load_config(args.config)
    print(describe_datasets(data_root(config, "h36m_root", "--config"), data_root(config, "cmu_root", "--config"),
                            args.subjects))
    return 0


def print_config(config):
    for section, values in config.items():
        print(f"[{section}]")
        for key, value in values.items():
            print(f"{key} = {str(value)!r}" if isinstance(value, Path) else f"{key} = {value!r}")
    if None in config["data"].values():
        print("# [data] roots are not set: the installed package's config names no data (write a config.toml "
              "that sets them)")


def cmd_config(args):
    """Check a config file and print its resolved values."""
    print_config(load_config(args.config))
    return 0


def cmd_train(args):
    """Train a model from a training config (needs the train extras: torch)."""
    from skelcast.model.training.train import open_run  # torch: only for this command

    trainer = open_run(args.config, [parse_override(text) for text in args.set], args.run_dir, args.resume,
                       args.threads)
    trainer.run(args.steps)
    print(f"run {trainer.run_dir}: step {trainer.step}, checkpoint {trainer.checkpoint_path}")
    return 0


def cmd_evaluate(args):
    """Evaluate a model (.onnx or checkpoint .pt) with the Human3.6M protocol, zero-velocity beside it.

    --metric positions scores a positions model (the node's) by MPJPE, world and root-relative, with
    zero- and constant-velocity beside it; --cmu-root adds the cross-dataset check on CMU windows.
    """
    if args.real:
        if args.metric != "positions":
            raise CommandError("--real scores positions models: pass --metric positions")
        result, text = evaluate_real_model(args.model, args.real, args.split, args.source, args.threads)
        print(text)
        if args.json:
            Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
            print(f"wrote {args.json}")
        return 0
    h36m_root = args.h36m_root or data_root(load_config(args.config), "h36m_root", "--h36m-root")
    result, text = evaluate_model(args.model, h36m_root,
                                  args.subject, args.metric, args.windows, args.noise_m, args.cmu_root, args.camera,
                                  args.threads, args.seen_frames)
    print(text)
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


def cmd_export(args):
    """Export a trained checkpoint to a self-contained ONNX file, with its subject-11 figures.

    A positions checkpoint also gets its error radii (subject 11), their coverage on CMU windows and its
    per-window radii. --combine MOCAP CAMERA writes one graph of two positions model files instead: the
    mocap model for windows with rigid bones and every joint seen, the camera model for the others.
    """
    from skelcast.model.training.export import export_checkpoint, export_mocap_or_camera  # torch and onnx

    config = load_config(args.config)
    roots = (args.h36m_root or data_root(config, "h36m_root", "--h36m-root"), data_root(config, "cmu_root", "--config"),
             args.threads)
    if args.combine:
        _, text = export_mocap_or_camera(*args.combine, args.out, *roots)
    elif args.checkpoint:
        _, text = export_checkpoint(args.checkpoint, args.out, *roots)
    else:
        raise CommandError("export needs --checkpoint FILE or --combine MOCAP.onnx CAMERA.onnx")
    print(text)
    return 0


def cmd_quantize(args):
    """Write an int8 or float16 copy of an ONNX model (its metadata kept; needs onnx).

    A speed option: measure its accuracy (`evaluate`) and speed (`bench`) against the original before using it.
    """
    from skelcast.model.runtime.onnx_forecaster import OnnxForecaster
    from skelcast.model.training.onnx_files import batch_dependence, lower_precision  # onnx: only for this command

    if args.out.exists():
        raise CommandError(f"{args.out} exists: quantize writes a new file")
    print(f"wrote {lower_precision(args.model, args.out, args.to)} ({args.out.stat().st_size / 1e6:.1f} MB, from "
          f"{args.model.stat().st_size / 1e6:.1f} MB)")
    if OnnxForecaster(args.out).contract().representation == "positions":
        print(f"batch dependence: a demo-clip window's forecast alone and in a batch of 129 differs by up to "
              f"{batch_dependence(args.out) * 1e3:.1f} mm (under 0.01 mm for float32: one person's forecast must "
              "not move with who else is in the tick)")
    return 0


def cmd_lean(args):
    """Write the lean twin of a positions model (model/training/lean.py): the same forecasts to 0.1 mm, checked, in
    fewer operations; its metadata kept, with what a forecast costs (needs the train extras: torch, onnx).

    With --attention-width and --context-width, also narrowed to the attention dimensions and MHU context units
    that count most: an approximation, so its figures and radii are measured again on the data.
    """
    from skelcast.model.training.export import write_lean  # torch and onnx: only for this command

    if args.out.exists():
        raise CommandError(f"{args.out} exists: lean writes a new file")
    if (args.attention_width is None) != (args.context_width is None):
        raise CommandError("--attention-width and --context-width narrow the model together: give both or neither")
    widths, roots = None, None
    if args.attention_width is not None:
        widths = args.attention_width, args.context_width
        config = load_config(args.config)
        roots = args.h36m_root or data_root(config, "h36m_root", "--h36m-root"), data_root(config, "cmu_root",
                                                                                           "--config")
    try:
        out, difference = write_lean(args.model, args.out, args.threads, widths, roots)
    except ModelFileError:
        raise
    except ValueError as exc:  # a width out of range
        raise CommandError(str(exc)) from None
    print(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB): forecasts within {difference:.1e} m of {args.model}")
    if widths:
        from skelcast.model.runtime.onnx_forecaster import OnnxForecaster

        metadata = OnnxForecaster(out).metadata
        world = json.loads(metadata["validation"])["world"]["model"]
        coverage = {name: round(c["overall"], 4) for name, c in json.loads(metadata["radius_calibration"]).items()}
        print(f"narrowed to {widths[0]} attention dimensions and {widths[1]} MHU context units; measured again: "
              f"subject 11 world MPJPE {' / '.join(f'{e:.1f}' for e in world)} mm at 80-400 ms, radius coverage "
              f"{coverage}, per-window radii refitted")
    return 0


def cmd_fit_safety(args):
    """Measure a positions model file's whole-body calibration scores and write them into its metadata (needs
    onnx; run after fit-radius, whose per-window radius the scores are normalised by).

    The scores are of Human3.6M subject 11's subaction-2 windows (held out of training and of the per-window
    radius fit), as mocap and through the simulated camera; printed: how many, and the whole-body scale the node
    starts from at each miss rate (model/evaluation/safety.py).
    """
    from skelcast.model.evaluation.safety import REPORTED_MISS_RATES
    from skelcast.model.runtime.conformal import conformal_quantile
    from skelcast.model.training.onnx_files import write_safety_scores  # onnx: only for this command

    config = load_config(args.config)
    scores = write_safety_scores(args.model, args.h36m_root or config["data"]["h36m_root"], args.threads)
    print(f"{len(scores)} body scores (largest normalised error of a forecast) of subject 11, subaction 2")
    for miss_rate in REPORTED_MISS_RATES:
        print(f"  miss rate {miss_rate:g}: whole-body scale {conformal_quantile(scores, miss_rate):.3f} x the radius")
    print(f"wrote the calibration scores into {args.model}")
    return 0


def cmd_fit_radius(args):
    """Fit per-window error radii to a positions model file and write them into its metadata (needs onnx).

    Fitted on subject 11's subaction-1 files, clean and through the simulated camera (and with --real on the
    real recordings' train split); checked on its subaction-2 files, with --cmu-root on CMU windows and with
    --real on the real test split: coverage and mean radius, beside the file's one table for every window.
    """
    from skelcast.model.training.onnx_files import write_window_radius  # onnx: only for this command

    config = load_config(args.config)
    fit = write_window_radius(args.model, args.h36m_root or config["data"]["h36m_root"], args.cmu_root,
                              args.threads, args.real)
    print(fit)
    if args.json:
        Path(args.json).write_text(json.dumps(fit.checks, indent=2) + "\n")
        print(f"wrote {args.json}")
    print(f"wrote the per-window radii into {args.model}")
    return 0


def cmd_report(args):
    """Print markdown tables of evaluate --json results (same subject, metric and windows)."""
    named = {label: json.loads(Path(path).read_text()) for label, _, path in (r.partition("=") for r in args.results)}
    print(report_tables(named, args.actions))
    return 0


def cmd_baseline(args):
    """Build the constant-velocity positions model (ONNX) with its subject-11 error radii."""
    from skelcast.model.evaluation.baselines import write_constant_velocity_onnx  # needs onnx (train extras)

    h36m_root = args.h36m_root or data_root(load_config(args.config), "h36m_root", "--h36m-root")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    metadata = write_constant_velocity_onnx(args.out, h36m_root)
    print(f"wrote {args.out}: {metadata['radius_definition']}")
    return 0


def cmd_devices(args):
    """List the attached OAK (DepthAI) devices: the ids [driver] depthai_device_id takes."""
    try:
        from skelcast.drivers.depthai_pose import describe_devices
    except ImportError as exc:
        raise CommandError(f"listing OAK devices needs the depthai package ({exc}): pip install depthai") from None
    devices = describe_devices()
    for line in devices:
        print(line)
    if not devices:
        print("no OAK device found (check the USB cable, and on Linux the udev rule in the README)")
    return 0


TRANSFER_MODEL = PACKAGE_ROOT / "model/weights/mhu_h36m_transfer.onnx"


def cmd_transfer(args):
    """Observe a Human3.6M clip, then generate the --to activity with the label-conditioned MHU, and draw it."""
    from skelcast.model.evaluation.render import Motion, render
    from skelcast.model.evaluation.transfer import (
        clip_activity,
        compare_with_activities,
        mean_joint_speed,
        transfer_clip,
    )

    result = transfer_clip(args.model, args.clip, args.start, args.seconds, args.to, args.against)
    count = render(Motion(result.observed, None, result.generated, 1.0 / FPS), args.out,
                   f"{Path(args.clip).name} from {args.start:.2f} s, then {args.to}")
    print(f"wrote {args.out}: {count} frames ({len(result.generated)} generated)")
    print(result.describe(args.against))
    h36m_root, observed = args.h36m_root or load_config(args.config)["data"]["h36m_root"], clip_activity(args.clip)
    if h36m_root is None or observed is None:
        print("(no comparison with real clips: " + ("no [data] h36m_root; pass --h36m-root)" if h36m_root is None
                                                    else f"{Path(args.clip).name} names no Human3.6M activity)"))
    else:
        comparison = compare_with_activities(result.generated, args.to, observed, h36m_root, args.subject)
        print(comparison.describe(mean_joint_speed(result.generated), args.subject))
    return 0


def cmd_render(args):
    """Draw a clip's observed frames, ground truth and (with --model) forecast: a PNG strip or a GIF/MP4."""
    from skelcast.model.evaluation.clips import clip_motion
    from skelcast.model.evaluation.render import render

    if len(args.model or []) > 1:
        from skelcast.model.evaluation.render import render_comparison

        motions = {Path(m).stem: clip_motion(args.clip, m, args.start, args.track)[0] for m in args.model}
        title = f"{Path(args.clip).name} from {args.start:.2f} s"
        print(f"wrote {args.out}: {render_comparison(motions, args.out, title)} panels")
        return 0
    motion, title = clip_motion(args.clip, args.model[0] if args.model else None, args.start, args.track)
    print(f"wrote {args.out}: {render(motion, args.out, title)} frames")
    return 0


def cmd_record(args):
    """Record a driver's frames (world frame, after the sensor transform) to a new recording file."""
    from skelcast.model.data.recording import RecordingWriter

    config = load_config(args.config)
    driver, transform = build_driver(config, args.driver, args.port)
    path = recording_path(str(args.out), time.time_ns())
    # A timer, not a check per frame: a source that sends nothing must stop too. Cancelled when the recording
    # stops sooner, or the interpreter would wait for it before exiting.
    timer = threading.Timer(args.seconds, driver.stop) if args.seconds else None
    log.info("recording the frames of driver %s to %s", driver.name, path)
    try:
        with (RecordingWriter(path, {"origin": f"skelcast record, driver {driver.name}"}, remove_if_empty=True)
              as writer, PROCESS_SIGNALS.calling(driver.stop)):
            if timer:
                timer.start()
            count = record_frames(driver, transform, writer)
    finally:
        if timer:
            timer.cancel()
    if count == 0:  # the writer removed the empty file
        health = driver.health()
        driver_state = f"driver {driver.name} {health.state}" + (f" ({health.last_error})" if health.last_error else "")
        if PROCESS_SIGNALS.received:  # asked to stop: nothing failed
            log.info("%s before the first frame: nothing recorded, so no %s (%s)", PROCESS_SIGNALS.received, path,
                     driver_state)
            return 0
        log.error("no frames recorded, so no %s: %s", path, driver_state)
        return 2
    print(f"wrote {path}: {count} frames from {driver.name}")
    return 0


def cmd_serial_send(args):
    """Stream a recording over a serial port at its real rate, as a mocap bridge would (wire format v1)."""
    from skelcast.drivers.replay import ReplayDriver
    from skelcast.drivers.serial_bridge import open_port, send_recording

    driver = ReplayDriver(args.recording, rate=1.0, loop=False)
    link = open_port(args.port, args.baud)
    with PROCESS_SIGNALS.calling(driver.stop):
        sent = send_recording(driver, link, millimetres=args.millimetres)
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
    log.info("publishing on %s, model %s, driver %s", publisher.endpoint, node.forecaster.name, node.driver.name)
    try:
        with PROCESS_SIGNALS.calling(node.stop_event.set):
            counters = node.run()
    finally:
        publisher.close()
    log.info("stopped: %s", counters)
    return 2 if node.driver_error else 0


def cmd_echo(args):
    """Print the node's messages readably (newest forecast first; --all for every message)."""
    from skelcast.node.client.clients import echo

    echo(args.endpoint, args.kind, count=args.count, timeout_s=args.timeout, every=args.all)
    return 0


def cmd_hz(args):
    """Measure the forecast rate and capture-to-receive latency, like `ros2 topic hz`."""
    from skelcast.node.client.clients import measure_rate

    print(measure_rate(args.endpoint, seconds=args.seconds, timeout_s=args.timeout))
    return 0


def cmd_bench(args):
    """Forecast and arrival-to-publish latency for 1, 4 and 16 tracks, the node's way and the naive way."""
    from skelcast.node.checks.bench import format_rows, run_bench

    check_ranges(("--camera", args.camera, 0.0, CAMERA_NOISE_MAX))
    model = args.model or load_config(args.config)["model"]["path"]
    rows, rates, part = run_bench(model, args.tracks, args.ticks, args.threads, camera_noise=args.camera,
                                  naive=not args.no_naive)
    print(format_rows(rows, rates, part, model, args.threads, args.camera))
    return 0


CAMERA_NOISE_MAX = 0.2  # a depth error of 20 % of the distance: past any stereo camera worth simulating


def check_ranges(*ranges):
    """CommandError naming the first (option, value, low, high) whose value is outside [low, high] (NaN too)."""
    for name, value, low, high in ranges:
        if value is not None and not low <= value <= high:
            raise CommandError(f"{name} must be in [{low:g}, {high:g}], got {value}")


def cmd_real_check(args):
    """Replay the real depth-camera recordings through the node, one session per folder: per 10-s stretch, the
    published forecast's error beside the model's and the baselines', and the radius coverage."""
    from skelcast.node.checks.real import run_real_check

    config = load_config(args.config)
    root = args.real or data_root(config, "real_root", "--real")
    if not Path(root).is_dir():
        raise CommandError(f"{root} is not a folder of real recordings (../shared/data/real); pass --real")
    print(run_real_check(args.model or config["model"]["path"], root, args.split, args.source, args.threads,
                         forecast_settings(config), each_stretch=args.each_stretch))
    return 0


def cmd_dropout_check(args):
    """Replay a session of clips through the node as it is and with frames dropped (seeded: at random, plus
    bursts): how often a track with a frame got a forecast, and the realised radius coverage per step."""
    from skelcast.node.checks.dropout import run_dropout_check

    check_ranges(("--drop-prob", args.drop_prob, 0.0, 1.0), ("--min-seconds", args.min_seconds, 0.0, 3600.0),
                 ("--camera", args.camera, 0.0, CAMERA_NOISE_MAX))
    if any(length < 1 for length in args.bursts):
        raise CommandError(f"--bursts lengths must be at least 1 frame, got {args.bursts}")
    print(run_dropout_check(args.model, args.clip, args.drop_prob, args.bursts, args.seed, args.threads,
                            args.min_seconds, args.camera))
    return 0


def robot_stop_and_geometry(args):
    """(RobotStop from the config's [separation], Robot, its description) of a separation command's arguments."""
    from skelcast.node.client.separation import RobotStop, robot_geometry

    try:
        robot, text = robot_geometry(args.robot, args.link)
    except ValueError as exc:
        raise CommandError(str(exc)) from None
    return RobotStop(**load_config(args.config)["separation"]), robot, text


def cmd_separation(args):
    """Speed and separation monitoring (ISO/TS 15066): for every forecast, each person's least distance from the
    robot over the horizon and the protective separation distance, with the human's travel from the forecast and
    at the ISO 13855 speed (1.6 m/s); robot figures from the config's [separation]."""
    from skelcast.node.client.separation import watch

    robot_stop, robot, _ = robot_stop_and_geometry(args)
    watch(args.endpoint, robot, robot_stop, args.json, count=args.count, timeout_s=args.timeout)
    return 0


def cmd_separation_check(args):
    """Replay clips through the node against a robot: the two protective distances of every forecast, and how
    often the person's recorded approach exceeded what each allowed for; --picture draws one forecast."""
    from skelcast.node.checks.separation import render_clip_moment, run_separation_check

    robot_stop, robot, text = robot_stop_and_geometry(args)
    print(run_separation_check(args.model, args.clips, robot, text, robot_stop, args.threads))
    if args.picture:
        render_clip_moment(args.model, args.clips[0], args.picture_at, robot, robot_stop, args.picture, args.threads)
        print(f"wrote {args.picture}: {Path(args.clips[0]).name} at {args.picture_at:g} s")
    return 0


def cmd_safety_check(args):
    """Replay clips through the node, once per miss rate, and print what a planner gets from the whole-body set: the
    share of forecasts whose whole recorded future lay inside it, per-joint coverage (of `safety_radius` and of
    `radius`), and the median and 95th-percentile volume of the set beside the ISO 13855 set's (node/checks/safety.py)."""
    from skelcast.node.checks.safety import run_safety_check
    from skelcast.node.forecaster import PositionsForecaster

    if not all(0 < m < 1 for m in args.miss_rates):
        raise CommandError(f"--miss-rates {args.miss_rates}: each is above 0 and below 1")
    forecaster = PositionsForecaster(args.model, threads=args.threads)
    print(run_safety_check(forecaster, args.clips, args.miss_rates, args.settle_s, args.volume_every))
    return 0


def cmd_view(args):
    """A live 3D view in Foxglove: a Foxglove WebSocket server showing, in the world frame, each person's observed
    skeleton, forecast (fading with the step) and forecast volume, the robot with its distances (--robot, --link;
    figures from the config's [separation]) and the node's status; from a running node, or a session recording's
    forecasts (--recording). --mcap also writes what it shows to an MCAP file Foxglove opens."""
    try:
        from skelcast.node.client.view import View, node_messages, paced, recorded_forecasts, run_view
    except ImportError as exc:
        raise CommandError(f"skelcast view needs the view extra ({exc}): pip install 'skelcast[view]'") from None

    if args.rate < 0:
        raise CommandError(f"--rate {args.rate:g}: a rate is 0 (as fast as possible) or more")
    robot = robot_stop = None
    if args.robot or args.link:
        robot_stop, robot, text = robot_stop_and_geometry(args)
        log.info("robot: %s", text)
    recorded = recorded_forecasts(args.recording) if args.recording else None  # a bad file fails before serving
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    view = View(args.host, args.port, args.mcap, robot, robot_stop)
    log.info("Foxglove WebSocket server on %s (in Foxglove: Open connection, Foxglove WebSocket, this URL)", view.url)
    try:
        messages = paced(recorded, args.rate, stop) if recorded else node_messages(args.endpoint, args.timeout, stop)
        count = run_view(view, messages, stop, args.seconds)
    finally:
        view.close()
    print(f"showed {count} forecasts" + (f"; wrote {args.mcap}" if args.mcap else ""))
    return 0


def cmd_ros2(args):
    """Bridge a running node to ROS 2: a node named `skelcast` publishing each forecast as a PointCloud2 on
    /skelcast/forecast, RViz markers on /skelcast/markers and the node's health on /diagnostics, in the config's
    [ros2] frame_id (README "ROS 2"; docs/protocol.md "ROS 2 topics"). It waits for the node, and for it again
    when it restarts. ROS's own arguments (remapping, namespace) go after --ros-args."""
    try:
        from skelcast.node.client.ros2_bridge import check_frame_id, run_bridge
    except ImportError as exc:
        raise CommandError(f"skelcast ros2 needs the ros2 extra ({exc}): pip install 'skelcast[ros2]'") from None

    config = load_config(args.config)
    try:
        check_frame_id(config["ros2"]["frame_id"])
    except ValueError as exc:
        raise ConfigError(f"{args.config or default_config_path()}: [ros2] {exc}") from None
    endpoint = args.endpoint or config["publish"]["endpoint"]
    stop = threading.Event()
    with PROCESS_SIGNALS.calling(stop.set):
        published, malformed = run_bridge(endpoint, config["ros2"]["frame_id"], config["node"]["status_every_s"],
                                          args.ros_args, stop)
    print(f"published {published} forecasts on ROS 2; {malformed} malformed messages not published")
    return 0


def cmd_ros2_bench(args):
    """Measure the bridge's latency, ZeroMQ message to ROS message (a benchmark, prints figures): synthetic
    forecasts of the demo clip's poses at 25 Hz into a `skelcast ros2` process, received by a ROS 2 subscriber
    here, on an isolated ROS_DOMAIN_ID with localhost-only discovery (fake people never reach a robot's graph)."""
    try:
        from skelcast.node.checks.ros2_bench import run_ros2_bench
    except ImportError as exc:
        raise CommandError(f"skelcast ros2-bench needs the ros2 extra ({exc}): pip install 'skelcast[ros2]'") from None

    print(run_ros2_bench(args.messages, args.people, args.config))
    return 0


def robot_options(p):
    """--robot, --link and --config of a separation command."""
    p.add_argument("--robot", type=float, nargs="+", metavar="X Y Z",
                   help="robot points, world frame metres (x y z, repeated for more points)")
    p.add_argument("--link", type=float, nargs=7, action="append", metavar=("X0", "Y0", "Z0", "X1", "Y1", "Z1", "R"),
                   help="a robot link as a capsule from (X0, Y0, Z0) to (X1, Y1, Z1) of radius R metres; repeatable")
    p.add_argument("--config", help="config giving [separation]" + CONFIG_HELP)


def data_options(p, threads=None):
    """--config and --h36m-root of a command that reads Human3.6M (and --threads when it runs a model)."""
    p.add_argument("--config", help="config giving [data] h36m_root" + CONFIG_HELP)
    p.add_argument("--h36m-root", type=Path, help="Human3.6M folder (overrides the config)")
    if threads:
        p.add_argument("--threads", type=int, default=threads)


def build_parser():
    parser = argparse.ArgumentParser(prog="skelcast", description="Live human-skeleton forecasting node.")
    parser.add_argument("--log-level", choices=LOG_LEVELS, help="default INFO, or the config's for run")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def add(name, func, help_text):
        p = sub.add_parser(name, help=help_text, description=func.__doc__)
        p.set_defaults(func=func)
        return p

    p = add("info", cmd_info, "summarise a recording or mocap text file (default: the demo clip)")
    p.add_argument("recording", nargs="?", default=str(DEMO_CLIP),
                   help="recording (.mcap) or Human3.6M / CMU text file (.txt, .txt.gz)")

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
    p.add_argument("--camera", type=float, metavar="DEPTH_NOISE",
                   help="positions: the observed frames of every predictor as a stereo camera 3 m away sees them, "
                        "with this depth noise (a fraction of the distance, e.g. 0.02; model/data/sensor.py)")
    p.add_argument("--seen-frames", type=int, default=HISTORY,
                   help="positions: only the newest this many observed frames were seen, the rest NaN (a new track; "
                        "for models that take missing joints)")
    p.add_argument("--real", type=Path, metavar="ROOT",
                   help="positions: score on real depth-camera recordings under ROOT (../shared/data/real) instead, "
                        "per folder and pooled, beside zero-velocity, constant velocity and a 5-frame mean")
    p.add_argument("--split", default="test", choices=("train", "test", "all"),
                   help="--real: which subjects (model/data/real_splits.py TEST_SUBJECTS; default test)")
    p.add_argument("--source", action="append", help="--real: only this folder (repeatable)")
    p.add_argument("--json", type=Path, help="also write the result as JSON here")
    data_options(p, threads=2)

    p = add("export", cmd_export, "export a trained checkpoint to ONNX (or combine two positions models)")
    p.add_argument("--checkpoint", type=Path)
    p.add_argument("--combine", type=Path, nargs=2, metavar=("MOCAP", "CAMERA"),
                   help="positions model files: the mocap model and the camera model, in one graph")
    p.add_argument("--out", type=Path, default=Path("model/weights/mhu_h36m.onnx"))
    data_options(p, threads=2)

    p = add("quantize", cmd_quantize, "write an int8 or float16 copy of an ONNX model (a speed option to measure)")
    p.add_argument("--model", type=Path, required=True, help="ONNX model")
    p.add_argument("--out", type=Path, required=True, help="the new file")
    p.add_argument("--to", choices=("int8", "fp16"), default="int8", help="the precision (default int8)")

    p = add("lean", cmd_lean, "write the lean twin of a positions model: the same forecasts, fewer operations")
    p.add_argument("--model", type=Path, required=True, help="ONNX positions model (a combined one needs its parts "
                                                             "beside it)")
    p.add_argument("--out", type=Path, required=True, help="the new file")
    p.add_argument("--attention-width", type=int, help="narrow: keep this many attention dimensions (model/training/lean.py)")
    p.add_argument("--context-width", type=int, help="narrow: keep this many MHU context units")
    data_options(p, threads=1)  # narrowing measures the new file's figures on the data

    p = add("fit-radius", cmd_fit_radius, "fit per-window error radii into a positions model file")
    p.add_argument("--model", type=Path, required=True, help="ONNX positions model (rewritten in place)")
    p.add_argument("--cmu-root", type=Path, help="also check the radii on CMU windows from this folder")
    p.add_argument("--real", type=Path, metavar="ROOT", help="also fit on the train split of the real depth-camera "
                   "recordings under ROOT (../shared/data/real) and check on its test split")
    p.add_argument("--json", type=Path, help="also write the checks as JSON here")
    data_options(p, threads=2)

    p = add("fit-safety", cmd_fit_safety, "measure whole-body calibration scores into a positions model file")
    p.add_argument("--model", type=Path, required=True, help="ONNX positions model (rewritten in place)")
    data_options(p, threads=2)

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
    p.add_argument("--model", nargs="+", help="ONNX model (positions or exp-map) whose forecast is drawn; several: a "
                                              ".png grid of the truth and each model's forecast (the paper's Fig. 3)")
    p.add_argument("--start", type=float, default=0.0, help="seconds into the clip of the first observed frame")
    p.add_argument("--track", type=int, help="recording: the track to draw (default: the lowest id)")
    p.add_argument("--out", type=Path, required=True, help=".png (strip of frames), .gif or .mp4 (animation)")

    p = add("transfer", cmd_transfer, "observe a clip, then generate another activity (motion transfer) and draw it")
    p.add_argument("--clip", required=True, help="Human3.6M exp-map file whose frames are observed")
    p.add_argument("--to", required=True, help="activity to generate: " + ", ".join(H36M_ACTIONS))
    p.add_argument("--seconds", type=float, default=2.0, help="how long to generate")
    p.add_argument("--start", type=float, default=0.0, help="seconds into the clip of the first observed frame")
    p.add_argument("--model", default=str(TRANSFER_MODEL),
                   help="label-conditioned exp-map ONNX model (default: the one fine-tuned for transfer)")
    p.add_argument("--out", type=Path, required=True, help=".png (strip of frames), .gif or .mp4 (animation)")
    p.add_argument("--against", help="also generate this activity (e.g. the clip's own) and print how far "
                                     "the two motions are apart: the label's effect")
    p.add_argument("--subject", type=int, default=11, help="whose real clips of the generated and the observed "
                                                           "activity the motion is compared with (default 11)")
    data_options(p)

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

    p = add("separation", cmd_separation, "distance from a robot and ISO/TS 15066 protective distance per forecast")
    robot_options(p)
    p.add_argument("--endpoint", default="tcp://127.0.0.1:5555")
    p.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for a forecast")
    p.add_argument("--count", type=int, default=0, help="stop after this many forecasts (0 = never)")
    p.add_argument("--json", action="store_true", help="one JSON object per person per forecast")

    p = add("separation-check", cmd_separation_check,
            "replay clips against a robot: protective distances and how often what happened exceeded them")
    robot_options(p)
    p.add_argument("--model", type=Path, required=True, help="ONNX positions model")
    p.add_argument("--clips", nargs="+", required=True, help="recordings (.mcap) or Human3.6M / CMU text files")
    p.add_argument("--threads", type=int, default=1, help="onnxruntime threads")
    p.add_argument("--picture", type=Path, help="also draw one forecast of the first clip and the robot (.png)")
    p.add_argument("--picture-at", type=float, default=5.0, help="seconds into the first clip of that forecast")

    p = add("safety-check", cmd_safety_check, "replay clips: coverage and volume of the whole-body set")
    p.add_argument("--model", type=Path, required=True, help="ONNX positions model")
    p.add_argument("--clips", nargs="+", required=True, help="recordings (.mcap) or Human3.6M / CMU text files")
    p.add_argument("--miss-rates", nargs="+", type=float, default=[0.1, 0.01, 0.001], help="one replay each")
    p.add_argument("--settle-s", type=float, default=30.0, help="score forecasts from this far into each clip")
    p.add_argument("--volume-every", type=int, default=50, help="measure the volumes of every Nth scored forecast")
    p.add_argument("--threads", type=int, default=1, help="onnxruntime threads")

    p = add("view", cmd_view, "a live 3D view in Foxglove (WebSocket server, optionally an MCAP file)")
    robot_options(p)
    p.add_argument("--endpoint", default="tcp://127.0.0.1:5555", help="the node's ZeroMQ endpoint")
    p.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for the node's first forecast")
    p.add_argument("--recording", type=Path,
                   help="play the forecasts of a session recording (.mcap, [record] path) instead of a node's")
    p.add_argument("--rate", type=float, default=1.0,
                   help="--recording: times the recorded pace (0 = as fast as possible)")
    p.add_argument("--host", default="127.0.0.1", help="address the WebSocket server binds")
    p.add_argument("--port", type=int, default=8765, help="WebSocket port (0 = any free one)")
    p.add_argument("--mcap", type=Path, help="also write what is shown to this new MCAP file")
    p.add_argument("--seconds", type=float, help="stop after this long (default: Ctrl-C)")

    p = add("ros2", cmd_ros2, "publish a running node's forecasts, markers and health on ROS 2 (ros2 extra)")
    p.add_argument("--endpoint", help="the node's ZeroMQ endpoint (default: the config's [publish] endpoint)")
    p.add_argument("--config", help="config giving [ros2] frame_id and [publish] endpoint" + CONFIG_HELP)
    p.add_argument("--ros-args", nargs=argparse.REMAINDER, default=[], metavar="ARG",
                   help="the rest of the line is ROS's own arguments, e.g. --ros-args -r __ns:=/cell1")

    p = add("ros2-bench", cmd_ros2_bench, "the ROS 2 bridge's latency, ZeroMQ message to ROS message (prints "
                                          "figures)")
    p.add_argument("--messages", type=int, default=1000, help="forecasts to send, 25 a second (default 1000)")
    p.add_argument("--people", type=int, default=1, help="people in each forecast (default 1)")
    p.add_argument("--config", help="config the bridge runs with" + CONFIG_HELP)

    p = add("bench", cmd_bench, "node latency and tick rate on this machine (a benchmark, prints figures)")
    p.add_argument("--model", type=Path, help="ONNX positions model (default: the config's)")
    p.add_argument("--config", help="config file" + CONFIG_HELP)
    p.add_argument("--tracks", type=int, nargs="+", default=[1, 4, 16])
    p.add_argument("--ticks", type=int, default=200)
    p.add_argument("--threads", type=int, default=1, help="onnxruntime threads (1 = one core)")
    p.add_argument("--camera", type=float, metavar="DEPTH_NOISE",
                   help="feed each person as a stereo camera with this depth noise sees them (e.g. 0.02; "
                        "model/data/sensor.py): noise and missing joints")
    p.add_argument("--no-naive", action="store_true", help="only the node's way (skip the per-track naive way)")

    p = add("real-check", cmd_real_check, "replay the real depth-camera recordings through the node: "
                                           "published error beside the model's and zero-velocity's, radius coverage")
    p.add_argument("--model", type=Path, help="ONNX positions model (default: the config's [model] path)")
    p.add_argument("--real", type=Path, help="the recordings (default: the config's [data] real_root)")
    p.add_argument("--config", help="config giving [data] real_root, [model] path and the [node] mixture and radius "
                                    "settings" + CONFIG_HELP)
    p.add_argument("--split", default="test", choices=("train", "test", "all"),
                   help="which subjects (model/data/real_splits.py TEST_SUBJECTS; default test)")
    p.add_argument("--source", action="append", help="only this folder (repeatable)")
    p.add_argument("--each-stretch", action="store_true", help="print every 10-s stretch")
    p.add_argument("--threads", type=int, default=1, help="onnxruntime threads")

    p = add("dropout-check", cmd_dropout_check, "replay a clip with dropped frames: forecasts kept, radius coverage")
    p.add_argument("--model", type=Path, required=True, help="ONNX positions model")
    p.add_argument("--clip", nargs="+", default=[str(DEMO_CLIP)],
                   help="recordings (.mcap) or Human3.6M / CMU text files, played one after another as one session "
                        "(default: the demo clip)")
    p.add_argument("--min-seconds", type=float, default=0.0,
                   help="play the clips again until the session lasts this long")
    p.add_argument("--drop-prob", type=float, default=0.05, help="chance that any one frame is dropped")
    p.add_argument("--bursts", type=int, nargs="*", default=[3, 5, 10], help="lengths of runs of frames dropped")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="onnxruntime threads")
    p.add_argument("--camera", type=float, metavar="DEPTH_NOISE",
                   help="replay every clip as a stereo camera with this depth noise sees it (e.g. 0.02; "
                        "model/data/sensor.py, every effect on): noise, missing keypoints and frames, before the drops")

    p = add("baseline", cmd_baseline, "build the constant-velocity positions model")
    p.add_argument("--out", type=Path, default=Path("model/weights/constant_velocity_xyz.onnx"))
    data_options(p)

    p = add("config", cmd_config, "check a config file and print its resolved values")
    p.add_argument("--config", help="config file" + CONFIG_HELP)
    return parser


# The commands that run until stopped: a SIGINT or SIGTERM at any moment stops them cleanly, status 0
# (node/signals.py). Every other command gets Python's own handling back: Ctrl-C interrupts it.
STOPPED_BY_SIGNALS = {cmd_run, cmd_record, cmd_serial_send, cmd_ros2}


def main(argv=None):
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level or "INFO", format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if args.func not in STOPPED_BY_SIGNALS:
        PROCESS_SIGNALS.restore()
    if PROCESS_SIGNALS.received:  # while the command line was imported (node/__main__.py holds signals till now)
        log.info("%s before %s started: not started", PROCESS_SIGNALS.received, args.command)
        return 0
    try:
        return args.func(args)
    except (CommandError, ConfigError, DataFormatError, DriverError, RecordingError, ModelFileError, ClipError,
            EvaluationError, RenderError, TransferError, OSError) as exc:
        log.error("%s", exc)
        return 2


if __name__ == "__main__":
    sys.exit(main())
