"""What the command groups of `skelcast` share: the error a command fails with, how a command is added, the options
several take, and the guard on the files a command writes."""

import argparse
import json
from collections.abc import Callable
from pathlib import Path

from skelcast.model.runtime.tomlconfig import PACKAGE_ROOT
from skelcast.node.config import Config

CONFIG_HELP = " (default ./config.toml, else the packaged one)"
SHIPPED_MODELS = PACKAGE_ROOT / "model" / "weights"
CAMERA_NOISE_MAX = 0.2  # a depth error of 20 % of the distance: past any stereo camera worth simulating


class CommandError(Exception):
    """A command that cannot do what was asked; main() logs it and exits 2."""


Handler = Callable[[argparse.Namespace], int]


def add_command(subparsers: argparse._SubParsersAction, name: str, handler: Handler, help_text: str,
                extra: str | None = None, runs_until_stopped: bool = False) -> argparse.ArgumentParser:
    """A subcommand's parser, described by its handler's docstring.

    `extra`: the optional dependency group (pyproject.toml) the command imports; a missing one is named by main().
    `runs_until_stopped`: SIGINT and SIGTERM stop it cleanly (node/signals.py) instead of interrupting it.
    """
    parser = subparsers.add_parser(name, help=help_text, description=handler.__doc__)
    parser.set_defaults(func=handler, extra=extra, runs_until_stopped=runs_until_stopped)
    return parser


def data_root(config: Config, key: str, flag: str) -> Path:
    """A [data] root of a loaded config; CommandError saying how to set it when the config sets none."""
    root = getattr(config.data, key)
    if root is None:
        raise CommandError(f"[data] {key} is not set: the installed package's config (used when there is no "
                           f"./config.toml) names no data; pass {flag}, or --config with a config.toml that sets it")
    return root


def check_ranges(*ranges: tuple[str, float | None, float, float]) -> None:
    """CommandError naming the first (option, value, low, high) whose value is outside [low, high] (NaN too)."""
    for name, value, low, high in ranges:
        if value is not None and not low <= value <= high:
            raise CommandError(f"{name} must be in [{low:g}, {high:g}], got {value}")


def is_shipped_model(path: Path) -> bool:
    """Whether `path` is under the package's model/weights/ (or a clone's, seen from its root)."""
    resolved = Path(path).resolve()
    return resolved.is_relative_to(SHIPPED_MODELS.resolve()) or resolved.parent.parts[-2:] == ("model", "weights")


def check_new_file(path: Path | None, force: bool) -> None:
    """CommandError unless a command may write `path`: a shipped model or an existing file only with --force."""
    if path is None or force:
        return
    if is_shipped_model(path):
        raise CommandError(f"{path} is a shipped model (model/weights/): pass --force to replace it")
    if Path(path).exists():
        raise CommandError(f"{path} exists: pass --force to overwrite it")


def check_rewritable_model(path: Path, force: bool, command: str) -> None:
    """CommandError unless `command` may rewrite the model file `path` in place: a shipped one only with --force."""
    if not force and is_shipped_model(path):
        raise CommandError(f"{path} is a shipped model (model/weights/): {command} rewrites its metadata in place; "
                           "pass --force to rewrite it, or give a copy")


def write_json(path: Path, value: object) -> str:
    """Write `value` as JSON to `path`; the line a command prints for it."""
    Path(path).write_text(json.dumps(value, indent=2) + "\n")
    return f"wrote {path}"


def force_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--force", action="store_true",
                        help="overwrite an existing file or a shipped model (model/weights/)")


def config_option(parser: argparse.ArgumentParser, what: str = "file") -> None:
    """--config of a command; `what`: the help's words for the file (what the command reads from it)."""
    parser.add_argument("--config", help=f"config {what}" + CONFIG_HELP)


def data_options(parser: argparse.ArgumentParser, threads: int | None = None) -> None:
    """--config and --h36m-root of a command that reads Human3.6M (and --threads when it runs a model)."""
    config_option(parser, "giving [data] h36m_root")
    parser.add_argument("--h36m-root", type=Path, help="Human3.6M folder (overrides the config)")
    if threads:
        parser.add_argument("--threads", type=int, default=threads)
