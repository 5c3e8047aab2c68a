"""The evaluation room's commands (model/evaluation): the Human3.6M and real-camera protocols, their report tables,
pictures, motion transfer and the constant-velocity baseline model."""

import argparse
import json
from pathlib import Path

from skelcast.model.data.mocap import H36M_ACTIONS
from skelcast.model.evaluation.evaluate import METRICS, evaluate_model, report_tables
from skelcast.model.evaluation.evaluate_real import evaluate_real_model
from skelcast.model.runtime.contract import HISTORY
from skelcast.model.runtime.weights_manifest import repository_model
from skelcast.node.cli.common import (
    CommandError,
    add_command,
    check_new_file,
    data_options,
    data_root,
    force_option,
    write_json,
)
from skelcast.node.config import load_config

TRANSFER_MODEL = "mhu_h36m_transfer.onnx"  # in the repository only: too large for the wheel


def cmd_evaluate(args: argparse.Namespace) -> int:
    """Evaluate a model (.onnx or checkpoint .pt) with the Human3.6M protocol, zero-velocity beside it.

    --metric positions scores a positions model (the node's) by MPJPE, world and root-relative, with
    zero- and constant-velocity beside it; --cmu-root adds the cross-dataset check on CMU windows.
    """
    check_new_file(args.json, args.force)
    if args.real:
        if args.metric != "positions":
            raise CommandError("--real scores positions models: pass --metric positions")
        result, text = evaluate_real_model(args.model, args.real, args.split, args.source, args.threads)
    else:
        h36m_root = args.h36m_root or data_root(load_config(args.config), "h36m_root", "--h36m-root")
        result, text = evaluate_model(args.model, h36m_root, args.subject, args.metric, args.windows, args.noise_m,
                                      args.cmu_root, args.camera, args.threads, args.seen_frames)
    print(text)
    if args.json:
        print(write_json(args.json, result))
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    """Print markdown tables of evaluate --json results (same subject, metric and windows)."""
    named = {label: json.loads(Path(path).read_text()) for label, _, path in (r.partition("=") for r in args.results)}
    print(report_tables(named, args.actions))
    return 0


def cmd_render(args: argparse.Namespace) -> int:
    """Draw a clip's observed frames, ground truth and (with --model) forecast: a PNG strip or a GIF/MP4."""
    check_new_file(args.out, args.force)
    from skelcast.model.evaluation.clips import draw_clip

    print(draw_clip(args.clip, args.model or [], args.start, args.track, args.out))
    return 0


def cmd_transfer(args: argparse.Namespace) -> int:
    """Observe a Human3.6M clip, then generate the --to activity with the label-conditioned MHU, and draw it."""
    check_new_file(args.out, args.force)
    from skelcast.model.evaluation.transfer import draw_transfer

    h36m_root = args.h36m_root or load_config(args.config).data.h36m_root
    model = args.model or repository_model(TRANSFER_MODEL)
    print(draw_transfer(model, args.clip, args.start, args.seconds, args.to, args.out, args.against, h36m_root,
                        args.subject))
    return 0


def cmd_baseline(args: argparse.Namespace) -> int:
    """Build the constant-velocity positions model (ONNX) with its subject-11 error radii."""
    check_new_file(args.out, args.force)
    from skelcast.model.evaluation.baselines import write_constant_velocity_onnx  # needs onnx (train extras)

    h36m_root = args.h36m_root or data_root(load_config(args.config), "h36m_root", "--h36m-root")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    metadata = write_constant_velocity_onnx(args.out, h36m_root)
    print(f"wrote {args.out}: {metadata['radius_definition']}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(subparsers, "evaluate", cmd_evaluate, "Human3.6M protocol errors of a model beside zero-velocity",
                    "train")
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
    force_option(p)
    data_options(p, threads=2)

    p = add_command(subparsers, "report", cmd_report, "markdown tables of evaluate --json results")
    p.add_argument("results", nargs="+", metavar="LABEL=JSON")
    p.add_argument("--actions", nargs="*", default=["walking", "greeting", "walkingdog", "discussion", "posing",
                                                     "takingphoto"], help="per-action tables (default: Table 2's)")

    p = add_command(subparsers, "render", cmd_render,
                    "draw observed frames, ground truth and a forecast (PNG strip, GIF, MP4)", "render")
    p.add_argument("--clip", required=True, help="recording (.mcap) or Human3.6M / CMU text file")
    p.add_argument("--model", nargs="+", help="ONNX model (positions or exp-map) whose forecast is drawn; several: a "
                                              ".png grid of the truth and each model's forecast (the paper's Fig. 3)")
    p.add_argument("--start", type=float, default=0.0, help="seconds into the clip of the first observed frame")
    p.add_argument("--track", type=int, help="recording: the track to draw (default: the lowest id)")
    p.add_argument("--out", type=Path, required=True, help=".png (strip of frames), .gif or .mp4 (animation)")
    force_option(p)

    p = add_command(subparsers, "transfer", cmd_transfer,
                    "observe a clip, then generate another activity (motion transfer) and draw it", "render")
    p.add_argument("--clip", required=True, help="Human3.6M exp-map file whose frames are observed")
    p.add_argument("--to", required=True, help="activity to generate: " + ", ".join(H36M_ACTIONS))
    p.add_argument("--seconds", type=float, default=2.0, help="how long to generate")
    p.add_argument("--start", type=float, default=0.0, help="seconds into the clip of the first observed frame")
    p.add_argument("--model", help="label-conditioned exp-map ONNX model (default: the one fine-tuned for transfer, "
                                   f"model/weights/{TRANSFER_MODEL})")
    p.add_argument("--out", type=Path, required=True, help=".png (strip of frames), .gif or .mp4 (animation)")
    p.add_argument("--against", help="also generate this activity (e.g. the clip's own) and print how far "
                                     "the two motions are apart: the label's effect")
    p.add_argument("--subject", type=int, default=11, help="whose real clips of the generated and the observed "
                                                           "activity the motion is compared with (default 11)")
    force_option(p)
    data_options(p)

    p = add_command(subparsers, "baseline", cmd_baseline, "build the constant-velocity positions model", "train")
    p.add_argument("--out", type=Path, default=Path("runs/constant_velocity_xyz.onnx"),
                   help="the new file (default runs/constant_velocity_xyz.onnx; the shipped one in model/weights/ "
                        "only with --force)")
    force_option(p)
    data_options(p)
