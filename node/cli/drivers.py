"""The drivers' commands: the attached OAK devices, and a recording streamed as a serial mocap bridge sends it."""

import argparse

from skelcast.model.data.demo_clip import DEMO_CLIP
from skelcast.node.cli.common import add_command
from skelcast.node.signals import PROCESS_SIGNALS


def cmd_devices(args: argparse.Namespace) -> int:
    """List the attached OAK (DepthAI) devices: the ids [driver] depthai_device_id takes."""
    from skelcast.drivers.depthai_pose import describe_devices

    devices = describe_devices()
    for line in devices:
        print(line)
    if not devices:
        print("no OAK device found (check the USB cable, and on Linux the udev rule in docs/drivers.md)")
    return 0


def cmd_serial_send(args: argparse.Namespace) -> int:
    """Stream a recording over a serial port at its real rate, as a mocap bridge would (wire format v1)."""
    from skelcast.drivers.replay import ReplayDriver
    from skelcast.drivers.serial_bridge import open_port, send_recording
    from skelcast.node.config import packaged_config

    driver = ReplayDriver(args.recording, rate=1.0, loop=False)
    link = open_port(args.port, args.baud or packaged_config().driver.serial.baud)
    with PROCESS_SIGNALS.calling(driver.stop):
        sent = send_recording(driver, link, millimetres=args.millimetres)
    print(f"sent {sent} frames of {args.recording} to {args.port}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    add_command(subparsers, "devices", cmd_devices, "list the attached OAK (DepthAI) devices", "oak")

    p = add_command(subparsers, "serial-send", cmd_serial_send,
                    "stream a recording over a serial port in the bridge's wire format", runs_until_stopped=True)
    p.add_argument("--port", required=True)
    p.add_argument("--baud", type=int, help="baud rate (default: the shipped config's [driver] serial_baud)")
    p.add_argument("--millimetres", action="store_true", help="int16 mm frames (type 2) instead of float32")
    p.add_argument("recording", nargs="?", default=str(DEMO_CLIP))
