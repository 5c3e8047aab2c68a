"""The developer checks' commands (node/checks): the node's speed, and clips replayed through it (real recordings,
dropped frames, a robot's protective distances, the whole-body set), each printing its figures."""

import argparse
from pathlib import Path

from skelcast.model.data.demo_clip import DEMO_CLIP
from skelcast.node.assembly import forecast_settings
from skelcast.node.cli.client import radius_key, robot_options, robot_stop_and_geometry
from skelcast.node.cli.common import (
    CAMERA_NOISE_MAX,
    CONFIG_HELP,
    CommandError,
    add_command,
    check_new_file,
    check_ranges,
    config_option,
    data_root,
    force_option,
)
from skelcast.node.config import load_config


def cmd_bench(args: argparse.Namespace) -> int:
    """Forecast and arrival-to-publish latency for 1, 4 and 16 tracks, the node's way and the naive way."""
    from skelcast.node.checks.bench import format_rows, run_bench

    check_ranges(("--camera", args.camera, 0.0, CAMERA_NOISE_MAX))
    model = args.model or load_config(args.config).model.path
    rows, rates, part = run_bench(model, args.tracks, args.ticks, args.threads, camera_noise=args.camera,
                                  naive=not args.no_naive)
    print(format_rows(rows, rates, part, model, args.threads, args.camera))
    return 0


def cmd_real_check(args: argparse.Namespace) -> int:
    """Replay the real depth-camera recordings through the node, one session per folder: per 10-s stretch, the
    published forecast's error beside the model's and the baselines', and the radius coverage."""
    from skelcast.node.checks.real import run_real_check

    config = load_config(args.config)
    root = args.real or data_root(config, "real_root", "--real")
    if not Path(root).is_dir():
        raise CommandError(f"{root} is not a folder of real recordings (../shared/data/real); pass --real")
    print(run_real_check(args.model or config.model.path, root, args.split, args.source, args.threads,
                         forecast_settings(config), each_stretch=args.each_stretch))
    return 0


def cmd_dropout_check(args: argparse.Namespace) -> int:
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


def cmd_separation_check(args: argparse.Namespace) -> int:
    """Replay clips through the node against a robot: the two protective distances of every forecast, and how
    often the person's recorded approach exceeded what each allowed for; --picture draws one forecast. The forecast
    volume is the whole-body set's, as a planner's, unless --per-joint-radius."""
    from skelcast.node.checks.separation import run_separation_check
    from skelcast.node.checks.separation_picture import render_clip_moment

    check_new_file(args.picture, args.force)
    robot_stop, robot, text = robot_stop_and_geometry(args)
    print(run_separation_check(args.model, args.clips, robot, text, robot_stop, args.threads, radius_key(args)))
    if args.picture:
        render_clip_moment(args.model, args.clips[0], args.picture_at, robot, robot_stop, args.picture, args.threads,
                           radius_key(args))
        print(f"wrote {args.picture}: {Path(args.clips[0]).name} at {args.picture_at:g} s")
    return 0


def cmd_safety_check(args: argparse.Namespace) -> int:
    """Replay clips through the node, once per miss rate, and print what a planner gets from the whole-body set: the
    share of forecasts whose whole recorded future lay inside it, per-joint coverage (of `safety_radius` and of
    `radius`), and the median and 95th-percentile volume of the set beside the ISO 13855 set's
    (node/checks/safety.py)."""
    from skelcast.node.checks.safety import clip_files, real_sessions, run_safety_check, sensed
    from skelcast.node.forecaster import PositionsForecaster

    check_ranges(("--drop-prob", args.drop_prob, 0.0, 1.0), ("--camera", args.camera, 0.0, CAMERA_NOISE_MAX))
    if not all(0 < m < 1 for m in args.miss_rates):
        raise CommandError(f"--miss-rates {args.miss_rates}: each is above 0 and below 1")
    if not args.clips and not args.real:
        raise CommandError("give --clips, --real or both: there is nothing to replay")
    if args.real and not Path(args.real).is_dir():
        raise CommandError(f"{args.real} is not a folder of real recordings (../shared/data/real)")
    clips = clip_files(args.clips or []) + (real_sessions(args.real, args.split) if args.real else [])
    print(run_safety_check(PositionsForecaster(args.model, threads=args.threads),
                           sensed(clips, args.camera, args.drop_prob, args.bursts), args.miss_rates, args.settle_s,
                           args.volume_every))
    return 0


def cmd_ros2_bench(args: argparse.Namespace) -> int:
    """Measure the bridge's latency, ZeroMQ message to ROS message (a benchmark, prints figures): synthetic
    forecasts of the demo clip's poses at 25 Hz into a `skelcast ros2` process, received by a ROS 2 subscriber
    here, on an isolated ROS_DOMAIN_ID with localhost-only discovery (fake people never reach a robot's graph)."""
    from skelcast.node.checks.ros2_bench import run_ros2_bench

    print(run_ros2_bench(args.messages, args.people, args.config))
    return 0


def model_option(parser: argparse.ArgumentParser, default_text: str | None = None) -> None:
    """--model of a check: required, or with `default_text` saying where the default comes from."""
    if default_text is None:
        parser.add_argument("--model", type=Path, required=True, help="ONNX positions model")
    else:
        parser.add_argument("--model", type=Path, help=f"ONNX positions model (default: {default_text})")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(subparsers, "bench", cmd_bench,
                    "node latency and tick rate on this machine (a benchmark, prints figures)")
    model_option(p, "the config's")
    config_option(p)
    p.add_argument("--tracks", type=int, nargs="+", default=[1, 4, 16])
    p.add_argument("--ticks", type=int, default=200)
    p.add_argument("--threads", type=int, default=1, help="onnxruntime threads (1 = one core)")
    p.add_argument("--camera", type=float, metavar="DEPTH_NOISE",
                   help="feed each person as a stereo camera with this depth noise sees them (e.g. 0.02; "
                        "model/data/sensor.py): noise and missing joints")
    p.add_argument("--no-naive", action="store_true", help="only the node's way (skip the per-track naive way)")

    p = add_command(subparsers, "real-check", cmd_real_check,
                    "replay the real depth-camera recordings through the node: published error beside the model's "
                    "and zero-velocity's, radius coverage")
    model_option(p, "the config's [model] path")
    p.add_argument("--real", type=Path, help="the recordings (default: the config's [data] real_root)")
    p.add_argument("--config", help="config giving [data] real_root, [model] path and the [node] mixture and radius "
                                    "settings" + CONFIG_HELP)
    p.add_argument("--split", default="test", choices=("train", "test", "all"),
                   help="which subjects (model/data/real_splits.py TEST_SUBJECTS; default test)")
    p.add_argument("--source", action="append", help="only this folder (repeatable)")
    p.add_argument("--each-stretch", action="store_true", help="print every 10-s stretch")
    p.add_argument("--threads", type=int, default=1, help="onnxruntime threads")

    p = add_command(subparsers, "dropout-check", cmd_dropout_check,
                    "replay a clip with dropped frames: forecasts kept, radius coverage")
    model_option(p)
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

    p = add_command(subparsers, "separation-check", cmd_separation_check,
                    "replay clips against a robot: protective distances and how often what happened exceeded them")
    robot_options(p)
    model_option(p)
    p.add_argument("--clips", nargs="+", required=True, help="recordings (.mcap) or Human3.6M / CMU text files")
    p.add_argument("--threads", type=int, default=1, help="onnxruntime threads")
    p.add_argument("--picture", type=Path, help="also draw one forecast of the first clip and the robot (.png)")
    p.add_argument("--picture-at", type=float, default=5.0, help="seconds into the first clip of that forecast")
    force_option(p)

    p = add_command(subparsers, "safety-check", cmd_safety_check,
                    "replay clips: coverage and volume of the whole-body set")
    model_option(p)
    p.add_argument("--clips", nargs="+", help="recordings (.mcap), real depth-camera recordings or Human3.6M / CMU "
                   "text files")
    p.add_argument("--real", help="a folder of real recordings (../shared/data/real): each folder's --split recordings "
                   "as one session")
    p.add_argument("--split", choices=("train", "test", "all"), default="test", help="of --real (default test)")
    p.add_argument("--camera", type=float, metavar="DEPTH_NOISE",
                   help="the node sees each clip through a stereo camera with this depth noise (e.g. 0.02); scored "
                   "against the recording")
    p.add_argument("--drop-prob", type=float, default=0.0, help="chance that any one frame is dropped (default 0)")
    p.add_argument("--bursts", type=int, nargs="*", default=[], help="lengths of runs of frames dropped (default none)")
    p.add_argument("--miss-rates", nargs="+", type=float, default=[0.1, 0.01, 0.001], help="one replay each")
    p.add_argument("--settle-s", type=float, default=30.0, help="score forecasts from this far into each clip")
    p.add_argument("--volume-every", type=int, default=50, help="measure the volumes of every Nth scored forecast")
    p.add_argument("--threads", type=int, default=1, help="onnxruntime threads")

    p = add_command(subparsers, "ros2-bench", cmd_ros2_bench,
                    "the ROS 2 bridge's latency, ZeroMQ message to ROS message (prints figures)", "ros2")
    p.add_argument("--messages", type=int, default=1000, help="forecasts to send, 25 a second (default 1000)")
    p.add_argument("--people", type=int, default=1, help="people in each forecast (default 1)")
    p.add_argument("--config", help="config the bridge runs with" + CONFIG_HELP)
