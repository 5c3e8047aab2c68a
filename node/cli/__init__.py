"""`skelcast`: the one command line. Each room's commands are a group here that registers its own subcommands
(`register(subparsers)`); a handler parses, calls one library function and prints. This package is the
composition root: the one place that imports every room (tests/test_layers.py).

A command fails with status 2 and one logged line, no traceback, for what is outside the code: a bad input
or setting, a missing or unreadable file, an extra that is not installed (EXPECTED_ERRORS, `main`).
"""

import argparse
import logging

from skelcast.drivers.base import DriverError
from skelcast.model.data.mocap import DataFormatError
from skelcast.model.data.recording import RecordingError
from skelcast.model.evaluation.clips import ClipError
from skelcast.model.evaluation.evaluate import EvaluationError
from skelcast.model.evaluation.render import RenderError
from skelcast.model.evaluation.transfer import TransferError
from skelcast.model.runtime.contract import ModelFileError
from skelcast.node.cli import checks, client, core, data, drivers, evaluation, training
from skelcast.node.cli.common import CommandError
from skelcast.node.config import LOG_LEVELS, ConfigError
from skelcast.node.signals import PROCESS_SIGNALS

log = logging.getLogger("skelcast")

# In the order `skelcast --help` lists them.
GROUPS = (core, data, drivers, client, checks, training, evaluation)

# What a command fails with when the cause is outside the code; each names the file or setting at fault.
EXPECTED_ERRORS = (CommandError, ConfigError, DataFormatError, DriverError, RecordingError, ModelFileError, ClipError,
                   EvaluationError, RenderError, TransferError, OSError)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="skelcast", description="Live human-skeleton forecasting node.")
    parser.add_argument("--log-level", choices=LOG_LEVELS, help="default INFO, or the config's for run")
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for group in GROUPS:
        group.register(subparsers)
    return parser


def missing_extra(exc: ImportError, args: argparse.Namespace) -> str | None:
    """The line naming the extra to install when `exc` is a command's optional dependency not being there, else
    None (an import of skelcast's own that fails is a bug, and keeps its traceback)."""
    if args.extra is None or (exc.name or "").partition(".")[0] == "skelcast":
        return None
    return f"skelcast {args.command} needs the {args.extra} extra ({exc}): pip install 'skelcast[{args.extra}]'"


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level or "INFO", format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if not args.runs_until_stopped:  # Ctrl-C interrupts it as Python does
        PROCESS_SIGNALS.restore()
    if PROCESS_SIGNALS.received:  # while the command line was imported (node/__main__.py holds signals till now)
        log.info("%s before %s started: not started", PROCESS_SIGNALS.received, args.command)
        return 0
    try:
        return args.func(args)
    except EXPECTED_ERRORS as exc:
        log.error("%s", exc)
        return 2
    except ImportError as exc:
        line = missing_extra(exc, args)
        if line is None:
            raise
        log.error("%s", line)
        return 2
