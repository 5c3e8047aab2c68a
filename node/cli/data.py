"""The data room's commands (model/data): recordings and mocap files summarised, the demo clip rebuilt, the datasets
loaded."""

import argparse
from pathlib import Path

from skelcast.model.data.demo_clip import DEMO_CLIP, build_demo_clip
from skelcast.model.data.mocap import describe_datasets
from skelcast.model.runtime.rate import FPS
from skelcast.node.cli.common import add_command, check_new_file, config_option, data_root, force_option
from skelcast.node.config import load_config


def cmd_info(args: argparse.Namespace) -> int:
    """Summarise a recording or a Human3.6M / CMU text file (default: the shipped demo clip)."""
    from skelcast.model.data.recording import describe_recording

    print(describe_recording(args.recording))
    return 0


def cmd_make_demo(args: argparse.Namespace) -> int:
    """Rebuild the demo clip from the CMU walking files (the shipped clip itself only with --force)."""
    check_new_file(args.out, args.force)
    cmu_root = args.cmu_root or data_root(load_config(args.config), "cmu_root", "--cmu-root")
    out, count = build_demo_clip(cmu_root, args.out)
    print(f"wrote {out}: {count} frames, {count / FPS:.1f} s at {FPS} Hz")
    return 0


def cmd_datasets(args: argparse.Namespace) -> int:
    """Load every Human3.6M subject and CMU file through the loaders; print sizes and time taken."""
    config = load_config(args.config)
    print(describe_datasets(data_root(config, "h36m_root", "--config"), data_root(config, "cmu_root", "--config"),
                            args.subjects))
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(subparsers, "info", cmd_info, "summarise a recording or mocap text file (default: the demo clip)")
    p.add_argument("recording", nargs="?", default=str(DEMO_CLIP),
                   help="recording (.mcap) or Human3.6M / CMU text file (.txt, .txt.gz)")

    p = add_command(subparsers, "make-demo", cmd_make_demo, "rebuild the demo clip from the CMU walking files")
    config_option(p, "file giving [data] cmu_root")
    p.add_argument("--cmu-root", type=Path, help="CMU folder (overrides the config)")
    p.add_argument("--out", type=Path, default=DEMO_CLIP)
    force_option(p)

    p = add_command(subparsers, "datasets", cmd_datasets, "load all mocap data through the loaders, print sizes and "
                                                          "time")
    config_option(p)
    p.add_argument("--subjects", type=int, nargs="+", default=[1, 6, 7, 8, 9, 11])
