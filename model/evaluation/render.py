"""Pictures of motion (matplotlib): observed frames, forecast and ground truth as 3D skeletons.

`render` writes a strip of frames (.png, like the paper's figures) or an animation (.gif, .mp4), chosen by
the file's suffix. Every panel shares one set of axes (a cube around all poses, so motion is comparable
from panel to panel) and carries its time relative to the last observed frame.
"""

from dataclasses import dataclass

import numpy as np

from skelcast.model.runtime.skeleton import CANONICAL_EDGES

COLOURS = {"observed": "0.35", "truth": "tab:blue", "forecast": "tab:red"}
LABELS = {"observed": "observed", "truth": "ground truth", "forecast": "forecast"}
STRIP_PANELS = 8
STRIP_OBSERVED_PANELS = 3
PANEL_INCHES = 3.0


class RenderError(ValueError):
    """A picture that cannot be made as asked; the message says why."""


@dataclass
class Motion:
    """Canonical 17-joint poses in metres (x forward, y left, z up), all `dt_s` apart."""

    observed: np.ndarray  # (T_o, 17, 3)
    truth: np.ndarray | None  # (T_t, 17, 3): the clip's frames after the observed ones
    forecast: np.ndarray | None  # (T_f, 17, 3)
    dt_s: float

    def frames(self):
        """[(seconds after the last observed frame, {kind: (17, 3) pose})], observed first."""
        last = len(self.observed) - 1
        out = [((k - last) * self.dt_s, {"observed": pose}) for k, pose in enumerate(self.observed)]
        future = {kind: seq for kind, seq in (("truth", self.truth), ("forecast", self.forecast)) if seq is not None}
        for k in range(max((len(seq) for seq in future.values()), default=0)):
            out.append(((k + 1) * self.dt_s, {kind: seq[k] for kind, seq in future.items() if k < len(seq)}))
        return out


def _cube(motion):
    """(centre, half-size) of the cube holding every joint of every pose."""
    points = np.concatenate([p.reshape(-1, 3) for p in (motion.observed, motion.truth, motion.forecast)
                             if p is not None])
    lo, hi = np.nanmin(points, axis=0), np.nanmax(points, axis=0)
    return (lo + hi) / 2, max(float(np.max(hi - lo)) / 2, 0.5) * 1.05


def _draw(ax, poses, cube, seconds, axis_labels=True):
    centre, half = cube
    for kind, pose in poses.items():
        for parent, child in CANONICAL_EDGES:
            ax.plot(*pose[[parent, child]].T, color=COLOURS[kind], linewidth=2)
    for axis, c in zip("xyz", centre):
        getattr(ax, f"set_{axis}lim")(c - half, c + half)
    ax.set_box_aspect((1, 1, 1))
    if axis_labels:
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_zlabel("z (m)")
    ax.tick_params(labelsize=7)
    ax.view_init(elev=15, azim=-60)
    ax.set_title(f"{seconds:+.2f} s", fontsize=10)


def _legend(figure, motion):
    from matplotlib.lines import Line2D

    kinds = [k for k in COLOURS if getattr(motion, k) is not None]
    figure.legend([Line2D([], [], color=COLOURS[k], linewidth=2) for k in kinds], [LABELS[k] for k in kinds],
                  loc="lower center", ncol=len(kinds), frameon=False)


def _pyplot():
    try:
        import matplotlib
    except ImportError:
        raise RenderError("drawing needs matplotlib, the render extra: pip install 'skelcast[render]' "
                          "(from a clone: pip install '.[render]')") from None
    matplotlib.use("Agg")  # files only: no display needed
    from matplotlib import pyplot as plt

    return plt


def render(motion, path, title=""):
    """Write `motion` to `path` (.png strip, .gif or .mp4 animation); returns the number of frames drawn."""
    plt = _pyplot()

    suffix = path.suffix.lower()
    if suffix not in (".png", ".gif", ".mp4"):
        raise RenderError(f"{path}: write a .png (strip), .gif or .mp4 (animation)")
    frames, cube = motion.frames(), _cube(motion)
    if suffix == ".png":
        # A few observed panels ending at the last observed frame (0 s), the rest spread over the future.
        observed = len(motion.observed)
        picked = np.unique(np.concatenate([
            np.linspace(0, observed - 1, STRIP_OBSERVED_PANELS),
            np.linspace(observed, len(frames) - 1, min(STRIP_PANELS - STRIP_OBSERVED_PANELS, len(frames) - observed)),
        ]).round().astype(int))
        figure = plt.figure(figsize=(PANEL_INCHES * len(picked), PANEL_INCHES + 0.8))
        for column, index in enumerate(picked):
            _draw(figure.add_subplot(1, len(picked), column + 1, projection="3d"), frames[index][1], cube,
                  frames[index][0], axis_labels=column == 0)
        _legend(figure, motion)
        figure.suptitle(title)
        figure.subplots_adjust(left=0.01, right=0.99, bottom=0.1, top=0.88, wspace=0.02)
        figure.savefig(path, dpi=90)
        plt.close(figure)
        return len(picked)
    from matplotlib import animation

    if suffix == ".mp4" and not animation.writers.is_available("ffmpeg"):
        raise RenderError(f"{path}: an .mp4 needs ffmpeg on the PATH; write a .gif instead")
    figure = plt.figure(figsize=(5, 5.4))
    ax = figure.add_subplot(projection="3d")
    _legend(figure, motion)
    figure.suptitle(title)

    def draw(index):
        ax.cla()
        _draw(ax, frames[index][1], cube, frames[index][0])

    fps = round(1.0 / motion.dt_s)
    writer = animation.PillowWriter(fps=fps) if suffix == ".gif" else animation.FFMpegWriter(fps=fps)
    animation.FuncAnimation(figure, draw, frames=len(frames)).save(path, writer=writer)
    plt.close(figure)
    return len(frames)


COMPARISON_STEPS = (2, 4, 8, 10, 14, 18, 25)  # 80, 160, 320, 400, 560, 720 and 1000 ms: the paper's horizons


def render_comparison(motions, path, title=""):
    """A .png grid in the manner of the paper's Fig. 3: the last observed pose, then the ground truth (first
    row) and each model's forecast (a row each) at COMPARISON_STEPS. `motions` {model label: Motion} of one
    clip and start (the same observed frames and truth). Returns the number of panels drawn."""
    plt = _pyplot()
    if path.suffix.lower() != ".png":
        raise RenderError(f"{path}: a comparison of models is a .png grid")
    first = next(iter(motions.values()))
    steps = [k for k in COMPARISON_STEPS if first.truth is not None and k <= len(first.truth)
             and all(m.forecast is not None and k <= len(m.forecast) for m in motions.values())]
    if not steps:
        raise RenderError("no step of the truth and every forecast to compare: the clip or a forecast is too short")
    rows = [("ground truth", "truth", first.truth)] + [(label, "forecast", m.forecast) for label, m in motions.items()]
    cube = _cube(Motion(first.observed, first.truth, np.concatenate([m.forecast for m in motions.values()]),
                        first.dt_s))
    columns = len(steps) + 1
    figure = plt.figure(figsize=(PANEL_INCHES * 0.8 * columns, PANEL_INCHES * 0.8 * len(rows) + 0.6))
    for row, (label, kind, poses) in enumerate(rows):
        ax = figure.add_subplot(len(rows), columns, row * columns + 1, projection="3d")
        _draw(ax, {"observed": first.observed[-1]}, cube, 0.0, axis_labels=False)
        ax.text2D(-0.1, 0.5, label, transform=ax.transAxes, rotation=90, va="center", fontsize=11)
        for column, k in enumerate(steps):
            ax = figure.add_subplot(len(rows), columns, row * columns + column + 2, projection="3d")
            _draw(ax, {kind: poses[k - 1]}, cube, k * first.dt_s, axis_labels=False)
    figure.suptitle(title)
    figure.subplots_adjust(left=0.03, right=0.99, bottom=0.02, top=0.92, wspace=0.02, hspace=0.15)
    figure.savefig(path, dpi=80)
    plt.close(figure)
    return len(rows) * columns
