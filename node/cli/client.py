"""The planner side's commands (node/client): the node's messages printed and timed, speed and separation
monitoring against a robot, the Foxglove view and the ROS 2 bridge."""

import argparse
import logging
import threading
from pathlib import Path

from skelcast.node.cli.common import CONFIG_HELP, CommandError, add_command
from skelcast.node.client.geometry import MissingRadiusError, Robot
from skelcast.node.client.separation import WHOLE_BODY, RobotStop, robot_geometry, watch
from skelcast.node.config import ConfigError, default_config_path, load_config
from skelcast.node.signals import PROCESS_SIGNALS

log = logging.getLogger("skelcast")
DEFAULT_ENDPOINT = "tcp://127.0.0.1:5555"


def cmd_echo(args: argparse.Namespace) -> int:
    """Print the node's messages readably (newest forecast first; --all for every message)."""
    from skelcast.node.client.clients import echo

    echo(args.endpoint, args.kind, count=args.count, timeout_s=args.timeout, every=args.all)
    return 0


def cmd_hz(args: argparse.Namespace) -> int:
    """Measure the forecast rate and capture-to-receive latency, like `ros2 topic hz`."""
    from skelcast.node.client.clients import measure_rate

    print(measure_rate(args.endpoint, seconds=args.seconds, timeout_s=args.timeout))
    return 0


def robot_stop_and_geometry(args: argparse.Namespace) -> tuple[RobotStop, Robot, str]:
    """(RobotStop from the config's [separation], Robot, its description) of a separation command's arguments."""
    try:
        robot, text = robot_geometry(args.robot, args.link)
    except ValueError as exc:
        raise CommandError(str(exc)) from None
    return RobotStop(**vars(load_config(args.config).separation)), robot, text


def radius_key(args: argparse.Namespace) -> str:
    """The radius a command's forecast volumes are built from: the whole-body set unless --per-joint-radius."""
    return "radius" if args.per_joint_radius else WHOLE_BODY


def without_whole_body_set(exc: MissingRadiusError) -> CommandError:
    """The CommandError of a forecast that lacks the whole-body set, naming the flag that does without it."""
    return CommandError(f"{exc}; --per-joint-radius uses the per-joint radius")


def cmd_separation(args: argparse.Namespace) -> int:
    """Speed and separation monitoring (ISO/TS 15066): for every forecast, each person's least distance from the
    robot over the horizon and the protective separation distance, with the human's travel from the forecast and
    at the ISO 13855 speed (1.6 m/s); robot figures from the config's [separation]. The forecast volume is the
    whole-body set's, its miss rate read from the node's meta, unless --per-joint-radius."""
    robot_stop, robot, _ = robot_stop_and_geometry(args)
    try:
        watch(args.endpoint, robot, robot_stop, args.json, count=args.count, timeout_s=args.timeout,
              radius_key=radius_key(args))
    except MissingRadiusError as exc:
        raise without_whole_body_set(exc) from None
    return 0


def cmd_view(args: argparse.Namespace) -> int:
    """A live 3D view in Foxglove: a Foxglove WebSocket server showing, in the world frame, each person's observed
    skeleton, forecast (fading with the step) and forecast volume (the whole-body set unless --per-joint-radius),
    the robot with its distances (--robot, --link; figures from the config's [separation]) and the node's status;
    from a running node, or a session recording's forecasts (--recording). --mcap also writes what it shows to an
    MCAP file Foxglove opens."""
    from skelcast.node.client.view import serve_view

    if args.rate < 0:
        raise CommandError(f"--rate {args.rate:g}: a rate is 0 (as fast as possible) or more")
    robot = robot_stop = None
    if args.robot or args.link:
        robot_stop, robot, text = robot_stop_and_geometry(args)
        log.info("robot: %s", text)
    try:
        count = serve_view(args.host, args.port, args.mcap, robot, robot_stop, args.endpoint, args.timeout,
                           args.recording, args.rate, args.seconds, radius_key(args))
    except MissingRadiusError as exc:
        raise without_whole_body_set(exc) from None
    print(f"showed {count} forecasts" + (f"; wrote {args.mcap}" if args.mcap else ""))
    return 0


def cmd_ros2(args: argparse.Namespace) -> int:
    """Bridge a running node to ROS 2: a node named `skelcast` publishing each forecast as a PointCloud2 on
    /skelcast/forecast, RViz markers on /skelcast/markers and the node's health on /diagnostics, in the config's
    [ros2] frame_id (docs/planner.md "ROS 2"; docs/protocol.md "ROS 2 topics"). It waits for the node, and for it again
    when it restarts. ROS's own arguments (remapping, namespace) go after --ros-args."""
    from skelcast.node.client.ros2_bridge import check_frame_id, run_bridge

    config = load_config(args.config)
    try:
        check_frame_id(config.ros2.frame_id)
    except ValueError as exc:
        raise ConfigError(f"{args.config or default_config_path()}: [ros2] {exc}") from None
    endpoint = args.endpoint or config.publish.endpoint
    stop = threading.Event()
    with PROCESS_SIGNALS.calling(stop.set):
        published, malformed, skipped = run_bridge(endpoint, config.ros2.frame_id, config.node.status_every_s,
                                                   args.ros_args, stop)
    print(f"published {published} forecasts on ROS 2; {malformed} malformed messages not published; {skipped} "
          f"forecasts skipped (a newer one came before the bridge read them)")
    return 0


def robot_options(parser: argparse.ArgumentParser) -> None:
    """--robot, --link, --config and --per-joint-radius of a separation command."""
    parser.add_argument("--robot", type=float, nargs="+", metavar="X Y Z",
                        help="robot points, world frame metres (x y z, repeated for more points)")
    parser.add_argument("--link", type=float, nargs=7, action="append",
                        metavar=("X0", "Y0", "Z0", "X1", "Y1", "Z1", "R"),
                        help="a robot link as a capsule from (X0, Y0, Z0) to (X1, Y1, Z1) of radius R metres; "
                             "repeatable")
    parser.add_argument("--config", help="config giving [separation]" + CONFIG_HELP)
    parser.add_argument("--per-joint-radius", action="store_true",
                        help="forecast volumes from each joint's radius (about 95 %% joint by joint) instead of the "
                             "whole-body set (safety_radius: the whole person inside with 1 - meta's miss_rate)")


def register(subparsers: argparse._SubParsersAction) -> None:
    for name, handler, text in (("echo", cmd_echo, "print the node's messages"),
                                ("hz", cmd_hz, "forecast rate and latency")):
        p = add_command(subparsers, name, handler, text)
        p.add_argument("--endpoint", default=DEFAULT_ENDPOINT)
        p.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for a message")
        if name == "echo":
            p.add_argument("--kind", choices=("forecast", "meta", "status"), default="forecast")
            p.add_argument("--count", type=int, default=0, help="stop after this many messages (0 = never)")
            p.add_argument("--all", action="store_true", help="every message, not only the newest")
        else:
            p.add_argument("--seconds", type=float, default=5.0)

    p = add_command(subparsers, "separation", cmd_separation,
                    "distance from a robot and ISO/TS 15066 protective distance per forecast")
    robot_options(p)
    p.add_argument("--endpoint", default=DEFAULT_ENDPOINT)
    p.add_argument("--timeout", type=float, default=5.0,
                   help="seconds to wait for a forecast, and at the start for the node's meta")
    p.add_argument("--count", type=int, default=0, help="stop after this many forecasts (0 = never)")
    p.add_argument("--json", action="store_true", help="one JSON object per person per forecast")

    p = add_command(subparsers, "view", cmd_view,
                    "a live 3D view in Foxglove (WebSocket server, optionally an MCAP file)", "view")
    robot_options(p)
    p.add_argument("--endpoint", default=DEFAULT_ENDPOINT, help="the node's ZeroMQ endpoint")
    p.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for the node's first forecast")
    p.add_argument("--recording", type=Path,
                   help="play the forecasts of a session recording (.mcap, [record] path) instead of a node's")
    p.add_argument("--rate", type=float, default=1.0,
                   help="--recording: times the recorded pace (0 = as fast as possible)")
    p.add_argument("--host", default="127.0.0.1", help="address the WebSocket server binds")
    p.add_argument("--port", type=int, default=8765, help="WebSocket port (0 = any free one)")
    p.add_argument("--mcap", type=Path, help="also write what is shown to this new MCAP file (never overwritten)")
    p.add_argument("--seconds", type=float, help="stop after this long (default: Ctrl-C)")

    p = add_command(subparsers, "ros2", cmd_ros2,
                    "publish a running node's forecasts, markers and health on ROS 2 (ros2 extra)", "ros2",
                    runs_until_stopped=True)
    p.add_argument("--endpoint", help="the node's ZeroMQ endpoint (default: the config's [publish] endpoint)")
    p.add_argument("--config", help="config giving [ros2] frame_id and [publish] endpoint" + CONFIG_HELP)
    p.add_argument("--ros-args", nargs=argparse.REMAINDER, default=[], metavar="ARG",
                   help="the rest of the line is ROS's own arguments, e.g. --ros-args -r __ns:=/cell1")
