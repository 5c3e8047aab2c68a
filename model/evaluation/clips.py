"""Clips cut for pictures and motion transfer: HISTORY observed frames from a start time, the truth after
them and a model's forecast, from a recording or a Human3.6M / CMU file. Numpy only (onnxruntime for a model).
"""

from pathlib import Path

import numpy as np

from skelcast.model.data.mocap import load_h36m
from skelcast.model.data.recording import load_frames
from skelcast.model.evaluation.render import Motion, render, render_comparison
from skelcast.model.runtime.contract import HISTORY
from skelcast.model.runtime.onnx_forecaster import OnnxForecaster
from skelcast.model.runtime.rate import FPS
from skelcast.model.runtime.skeleton import expmap_positions

UNFORECAST_FUTURE = 10  # frames of ground truth drawn when no model says how many


class ClipError(ValueError):
    """A clip that cannot be cut as asked; the message names the clip and why."""


def observed_window(sequence, start_s, clip):
    """The HISTORY frames (or rows) of `sequence` from `start_s` seconds on; ClipError if the clip is short."""
    start = round(start_s * FPS)
    window = sequence[start:start + HISTORY]
    if len(window) < HISTORY:
        raise ClipError(f"{clip}: {len(sequence)} frames; {HISTORY} observed frames from --start {start_s} s need "
                        f"{start + HISTORY}")
    return window


def track_positions(clip, track=None):
    """(T, 17, 3) world positions of one track of a recording or mocap file (default: the lowest track id)."""
    frames = load_frames(clip)
    tracks = sorted({f.track_id for f in frames})
    chosen = tracks[0] if track is None and tracks else track
    frames = [f for f in frames if f.track_id == chosen]
    if not frames:
        raise ClipError(f"{clip}: no frames of track {chosen} (tracks: {tracks})")
    stamps = np.array([f.capture_time_ns for f in frames])
    period_ms = float(np.median(np.diff(stamps))) / 1e6 if len(stamps) > 1 else 0.0
    if abs(period_ms - 1000 / FPS) > 4:
        raise ClipError(f"{clip}: frames {period_ms:.1f} ms apart; render draws {FPS} Hz clips")
    return np.stack([f.positions for f in frames])


def clip_motion(clip, model_path=None, start_s=0.0, track=None):
    """(Motion, title) of a clip from `start_s`: HISTORY observed frames, the truth after them, a forecast.

    A positions model (and no model) takes a recording or a Human3.6M / CMU text file in the world frame;
    an exp-map model takes a Human3.6M file and is drawn root-relative, as the protocol scores it.
    """
    clip = Path(clip)
    model = OnnxForecaster(model_path) if model_path else None
    end = round(start_s * FPS) + HISTORY  # the first frame after the observed ones
    if model is not None and model.contract().representation == "expmap":
        rows = load_h36m(clip)  # exp-map rows at 25 Hz; a file of another width is a DataFormatError
        observed = observed_window(rows, start_s, clip)
        forecast = model(observed[None])[0]
        truth = rows[end:end + len(forecast)]
        observed, forecast = expmap_positions(observed), expmap_positions(forecast)
        truth = expmap_positions(truth) if len(truth) else None
    else:
        sequence = track_positions(clip, track)
        observed = observed_window(sequence, start_s, clip)
        if model is not None and np.isnan(observed).any():
            raise ClipError(f"{clip}: joints missing in the observed window at --start {start_s} s: pick another")
        forecast = model(observed[None])[0] if model is not None else None
        truth = sequence[end:end + (len(forecast) if forecast is not None else UNFORECAST_FUTURE)]
        truth = truth if len(truth) else None
    title = f"{clip.name} from {start_s:.2f} s" + (f", {Path(model_path).name}" if model_path else "")
    return Motion(observed, truth, forecast, 1.0 / FPS), title


def draw_clip(clip: Path | str, model_paths: list[str], start_s: float, track: int | None, out: Path) -> str:
    """`skelcast render`: `clip`'s motion from `start_s` drawn to `out`, with the forecast of the one model of
    `model_paths`, or with several a grid of the truth and each one's forecast. Returns the line it prints."""
    if len(model_paths) > 1:
        motions = {Path(m).stem: clip_motion(clip, m, start_s, track)[0] for m in model_paths}
        count = render_comparison(motions, out, f"{Path(clip).name} from {start_s:.2f} s")
        return f"wrote {out}: {count} panels"
    motion, title = clip_motion(clip, model_paths[0] if model_paths else None, start_s, track)
    return f"wrote {out}: {render(motion, out, title)} frames"
