"""The node's own commands: run it, record a driver's frames, check a config."""

import argparse
import logging
from dataclasses import replace
from pathlib import Path

from skelcast.drivers.settings import DRIVER_KINDS
from skelcast.node.assembly import build_node
from skelcast.node.cli.common import add_command, config_option
from skelcast.node.config import Config, load_config
from skelcast.node.signals import PROCESS_SIGNALS

log = logging.getLogger("skelcast")


def print_config(config: Config) -> None:
    for section, values in config.tables().items():
        print(f"[{section}]")
        for key, value in values.items():
            print(f"{key} = {str(value)!r}" if isinstance(value, Path) else f"{key} = {value!r}")
    if None in vars(config.data).values():
        print("# [data] roots are not set: the installed package's config names no data (write a config.toml "
              "that sets them)")


def cmd_config(args: argparse.Namespace) -> int:
    """Check a config file and print its resolved values."""
    print_config(load_config(args.config))
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    """Run the node: frames from the driver, forecasts published on ZeroMQ, until Ctrl-C or the end."""
    config = load_config(args.config)
    if args.endpoint:
        config = replace(config, publish=replace(config.publish, endpoint=args.endpoint))
    if args.print_config:
        print_config(config)
        return 0
    logging.getLogger().setLevel(args.log_level or config.logging.level)
    node, publisher = build_node(config, args.driver, args.port)
    log.info("publishing on %s, model %s, driver %s", publisher.endpoint, node.forecaster.name, node.driver.name)
    try:
        with PROCESS_SIGNALS.calling(node.stop_event.set):
            counters = node.run()
    finally:
        publisher.close()
    log.info("stopped: %s", counters)
    return 2 if node.driver_error else 0


def cmd_record(args: argparse.Namespace) -> int:
    """Record a driver's frames (world frame, after the sensor transform) to a new recording file."""
    from skelcast.node.recorder import record

    recorded = record(load_config(args.config), str(args.out), args.driver, args.port, args.seconds)
    if recorded.count:
        print(f"wrote {recorded.path}: {recorded.count} frames from {recorded.driver}")
        return 0
    if PROCESS_SIGNALS.received:  # asked to stop: nothing failed
        log.info("%s before the first frame: nothing recorded, so no %s (%s)", PROCESS_SIGNALS.received,
                 recorded.path, recorded.driver_state)
        return 0
    log.error("no frames recorded, so no %s: %s", recorded.path, recorded.driver_state)
    return 2


def driver_options(parser: argparse.ArgumentParser) -> None:
    """--config, --driver and --port of a command that runs a driver."""
    config_option(parser)
    parser.add_argument("--driver", choices=DRIVER_KINDS, help="driver kind (overrides [driver] kind)")
    parser.add_argument("--port", help="serial driver: the port (overrides [driver] serial_port)")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(subparsers, "run", cmd_run, "run the node (the main job)", runs_until_stopped=True)
    driver_options(p)
    p.add_argument("--endpoint", help="ZeroMQ endpoint to bind (overrides [publish] endpoint)")
    p.add_argument("--print-config", action="store_true", help="print the resolved config and exit")

    p = add_command(subparsers, "record", cmd_record, "record a driver's frames to a recording (MCAP)",
                    runs_until_stopped=True)
    p.add_argument("--out", type=Path, required=True,
                   help='new file; "{start}" becomes the UTC start time (a recording is never overwritten)')
    driver_options(p)
    p.add_argument("--seconds", type=float, help="stop after this long (default: Ctrl-C or the driver's end)")

    p = add_command(subparsers, "config", cmd_config, "check a config file and print its resolved values")
    config_option(p)
