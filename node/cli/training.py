"""The training room's commands (model/training): train, export, and what changes an exported file (quantize, lean,
fit-radius, fit-safety). Each imports its library inside the handler: only these commands need the train extra."""

import argparse
from pathlib import Path

from skelcast.model.runtime.contract import ModelFileError
from skelcast.model.runtime.tomlconfig import parse_override
from skelcast.node.cli.common import (
    CommandError,
    add_command,
    check_new_file,
    check_rewritable_model,
    data_options,
    data_root,
    force_option,
    write_json,
)
from skelcast.node.config import load_config


def cmd_train(args: argparse.Namespace) -> int:
    """Train a model from a training config (needs the train extras: torch)."""
    from skelcast.model.training.train import open_run

    trainer = open_run(args.config, [parse_override(text) for text in args.set], args.run_dir, args.resume,
                       args.threads)
    trainer.run(args.steps)
    print(f"run {trainer.run_dir}: step {trainer.step}, checkpoint {trainer.checkpoint_path}")
    return 0


def export_path(args) -> Path:
    """--out, else beside the checkpoint in its run folder: runs/NAME/NAME.onnx (never a shipped model by default)."""
    if args.out is not None:
        return args.out
    if args.combine:
        raise CommandError("export --combine needs --out FILE: the combined model's new file")
    return args.checkpoint.parent / f"{args.checkpoint.parent.name}.onnx"


def cmd_export(args: argparse.Namespace) -> int:
    """Export a trained checkpoint to a self-contained ONNX file, with its subject-11 figures.

    A positions checkpoint also gets its error radii (subject 11), their coverage on CMU windows and its
    per-window radii. --combine MOCAP CAMERA writes one graph of two positions model files instead: the
    mocap model for windows with rigid bones and every joint seen, the camera model for the others.
    """
    if not (args.combine or args.checkpoint):
        raise CommandError("export needs --checkpoint FILE or --combine MOCAP.onnx CAMERA.onnx")
    out = export_path(args)
    check_new_file(out, args.force)
    from skelcast.model.training.export import export_checkpoint, export_mocap_or_camera

    config = load_config(args.config)
    roots = (args.h36m_root or data_root(config, "h36m_root", "--h36m-root"), data_root(config, "cmu_root", "--config"),
             args.threads)
    if args.combine:
        _, text = export_mocap_or_camera(*args.combine, out, *roots)
    else:
        _, text = export_checkpoint(args.checkpoint, out, *roots)
    print(text)
    return 0


def cmd_quantize(args: argparse.Namespace) -> int:
    """Write an int8 or float16 copy of an ONNX model (its metadata kept; needs onnx, not torch).

    A speed option: measure its accuracy (`evaluate`) and speed (`bench`) against the original before using it.
    """
    check_new_file(args.out, args.force)
    from skelcast.model.training.onnx_files import describe_lowered, lower_precision

    lower_precision(args.model, args.out, args.to)
    print(describe_lowered(args.model, args.out))
    return 0


def cmd_lean(args: argparse.Namespace) -> int:
    """Write the lean twin of a positions model (model/training/lean.py): the same forecasts to 0.1 mm, checked, in
    fewer operations; its metadata kept, with what a forecast costs (needs the train extras: torch, onnx).

    With --attention-width and --context-width, also narrowed to the attention dimensions and MHU context units
    that count most: an approximation, so its figures and radii are measured again on the data.
    """
    check_new_file(args.out, args.force)
    if (args.attention_width is None) != (args.context_width is None):
        raise CommandError("--attention-width and --context-width narrow the model together: give both or neither")
    from skelcast.model.training.export import make_lean

    widths, roots = None, None
    if args.attention_width is not None:
        widths = args.attention_width, args.context_width
        config = load_config(args.config)
        roots = (args.h36m_root or data_root(config, "h36m_root", "--h36m-root"),
                 data_root(config, "cmu_root", "--config"))
    try:
        print(make_lean(args.model, args.out, args.threads, widths, roots))
    except ModelFileError:
        raise
    except ValueError as exc:  # a width out of range
        raise CommandError(str(exc)) from None
    return 0


def cmd_fit_radius(args: argparse.Namespace) -> int:
    """Fit per-window error radii to a positions model file and write them into its metadata (needs onnx).

    Fitted on subject 11's subaction-1 files, clean and through the simulated camera (and with --real on the
    real recordings' train split); checked on its subaction-2 files, with --cmu-root on CMU windows and with
    --real on the real test split: coverage and mean radius, beside the file's one table for every window.
    """
    check_rewritable_model(args.model, args.force, "fit-radius")
    check_new_file(args.json, args.force)
    from skelcast.model.training.onnx_files import write_window_radius

    config = load_config(args.config)
    fit = write_window_radius(args.model, args.h36m_root or config.data.h36m_root, args.cmu_root,
                              args.threads, args.real)
    print(fit)
    if args.json:
        print(write_json(args.json, fit.checks))
    print(f"wrote the per-window radii into {args.model}")
    return 0


def cmd_fit_safety(args: argparse.Namespace) -> int:
    """Measure a positions model file's whole-body calibration scores and write them into its metadata (needs
    onnx; run after fit-radius, whose per-window radius the scores are normalised by).

    The scores are of Human3.6M subject 11's subaction-2 windows (held out of training and of the per-window
    radius fit), as mocap and through the simulated camera, and with --cmu-root and --real of CMU's calibration
    takes and of the real recordings' train split; printed: how many, and the whole-body scale the node starts
    from at each miss rate (model/evaluation/safety.py).
    """
    check_rewritable_model(args.model, args.force, "fit-safety")
    from skelcast.model.evaluation.safety import describe_scores
    from skelcast.model.training.onnx_files import write_safety_scores

    config = load_config(args.config)
    pools, scores = write_safety_scores(args.model, args.h36m_root or config.data.h36m_root, args.threads,
                                        args.cmu_root, args.real)
    print(describe_scores(pools, scores))
    print(f"wrote the calibration scores into {args.model}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(subparsers, "train", cmd_train, "train a forecasting model from a training config", "train")
    p.add_argument("--config", required=True, help="training config, e.g. model/configs/mhu_full.toml")
    p.add_argument("--run-dir", type=Path, help="run directory (default runs/<config name>)")
    p.add_argument("--resume", action="store_true", help="continue the run in --run-dir from its checkpoint")
    p.add_argument("--steps", type=int, help="stop at this step (default: the config's steps)")
    p.add_argument("--threads", type=int, help="torch threads (overrides the config)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help='replace a key of the config, value in TOML syntax (e.g. --set model.context="encoder"); '
                        "repeatable, checked like the file")

    p = add_command(subparsers, "export", cmd_export,
                    "export a trained checkpoint to ONNX (or combine two positions models)", "train")
    p.add_argument("--checkpoint", type=Path)
    p.add_argument("--combine", type=Path, nargs=2, metavar=("MOCAP", "CAMERA"),
                   help="positions model files: the mocap model and the camera model, in one graph")
    p.add_argument("--out", type=Path,
                   help="the new file (default: runs/NAME/NAME.onnx beside runs/NAME/checkpoint.pt; needed with "
                        "--combine)")
    force_option(p)
    data_options(p, threads=2)

    p = add_command(subparsers, "quantize", cmd_quantize,
                    "write an int8 or float16 copy of an ONNX model (a speed option to measure)", "train")
    p.add_argument("--model", type=Path, required=True, help="ONNX model")
    p.add_argument("--out", type=Path, required=True, help="the new file")
    p.add_argument("--to", choices=("int8", "fp16"), default="int8", help="the precision (default int8)")
    force_option(p)

    p = add_command(subparsers, "lean", cmd_lean,
                    "write the lean twin of a positions model: the same forecasts, fewer operations", "train")
    p.add_argument("--model", type=Path, required=True, help="ONNX positions model (a combined one needs its parts "
                                                             "beside it)")
    p.add_argument("--out", type=Path, required=True, help="the new file")
    p.add_argument("--attention-width", type=int,
                   help="narrow: keep this many attention dimensions (model/training/lean.py)")
    p.add_argument("--context-width", type=int, help="narrow: keep this many MHU context units")
    force_option(p)
    data_options(p, threads=1)  # narrowing measures the new file's figures on the data

    p = add_command(subparsers, "fit-radius", cmd_fit_radius,
                    "fit per-window error radii into a positions model file", "train")
    p.add_argument("--model", type=Path, required=True,
                   help="ONNX positions model (rewritten in place; a shipped one only with --force)")
    p.add_argument("--cmu-root", type=Path, help="also check the radii on CMU windows from this folder")
    p.add_argument("--real", type=Path, metavar="ROOT", help="also fit on the train split of the real depth-camera "
                   "recordings under ROOT (../shared/data/real) and check on its test split")
    p.add_argument("--json", type=Path, help="also write the checks as JSON here")
    force_option(p)
    data_options(p, threads=2)

    p = add_command(subparsers, "fit-safety", cmd_fit_safety,
                    "measure whole-body calibration scores into a positions model file", "train")
    p.add_argument("--model", type=Path, required=True,
                   help="ONNX positions model (rewritten in place; a shipped one only with --force)")
    p.add_argument("--cmu-root", type=Path, help="also calibrate on the CMU files of takes 1-3 in this folder")
    p.add_argument("--real", type=Path, metavar="ROOT", help="also calibrate on the train split of the real "
                   "depth-camera recordings under ROOT (../shared/data/real)")
    force_option(p)
    data_options(p, threads=2)
