"""`skelcast separation-check --picture`: one forecast of a replayed clip and the robot, drawn from above and from
the side (matplotlib, imported when drawing), with the two protective distances of node/checks/separation.py, the
forecast volume from the same radius as the check's."""

from pathlib import Path

import numpy as np

from skelcast.model.data.recording import RecordingError
from skelcast.node.checks.harness import load_clip, replay_forecasts
from skelcast.node.checks.separation import SOURCE
from skelcast.node.client.geometry import (
    BONES,
    Capsules,
    Robot,
    body_volume,
    forecast_volume,
    person_array,
    segment_closest,
)
from skelcast.node.client.separation import WHOLE_BODY, RobotStop, Separation, assess
from skelcast.node.forecaster import PositionsForecaster


def _stadium(start, end, radius, points=24):
    """(2 points + 2, 2) outline of a 2D capsule: the exact orthographic picture of a 3D capsule."""
    heading = np.arctan2(*(end - start)[::-1]) if np.any(end != start) else 0.0
    half = np.linspace(-np.pi / 2, np.pi / 2, points)
    around = [start + radius * np.stack([np.cos(heading + np.pi + half), np.sin(heading + np.pi + half)], 1),
              end + radius * np.stack([np.cos(heading + half), np.sin(heading + half)], 1)]
    return np.concatenate(around)


def _add_capsule(ax, plane, start, end, radius, **style):
    """Draw a capsule projected on the `plane` axes (two of x, y, z) of matplotlib axes `ax`."""
    from matplotlib.patches import Polygon

    ax.add_patch(Polygon(_stadium(start[plane], end[plane], radius), closed=True, **style))


def _closest_points(capsules, robot):
    """The nearest surface points (body, robot) of one step's capsules and the robot's, or None at contact."""
    body = Capsules(capsules.start[:, None], capsules.end[:, None], capsules.radius[:, None])
    s, t = segment_closest(body.start, body.end, robot.start[None], robot.end[None])
    on_body = body.start + s[..., None] * (body.end - body.start)
    on_robot = robot.start[None] + t[..., None] * (robot.end - robot.start)[None]
    gap = np.linalg.norm(on_robot - on_body, axis=-1) - body.radius - robot.radius[None]
    i, j = np.unravel_index(np.argmin(gap), gap.shape)
    if gap[i, j] <= 0:
        return None
    direction = (on_robot[i, j] - on_body[i, j]) / np.linalg.norm(on_robot[i, j] - on_body[i, j])
    return on_body[i, j] + direction * body.radius[i, 0], on_robot[i, j] - direction * robot.radius[j]


def render_scene(person: dict, robot: Robot, robot_stop: RobotStop, dt_s: float, path: str | Path,
                 radius_key: str = WHOLE_BODY) -> Separation:
    """Draw one person's forecast and the robot from above (x-y) and the side (x-z) to `path` (.png): the body at
    the origin (grey, its skeleton black), the forecast volume of each step (light red; the step nearest the robot
    darker, the last step's skeleton dark red), the robot (blue), the nearest points of the forecast (green) and,
    from above, the two protective distances around the robot; the volume from `radius_key`; returns the
    forecast's Separation."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    separation = assess(person, robot, robot_stop, dt_s, radius_key)
    ahead, now, arm = forecast_volume(person, radius_key).capsules(), body_volume(person).capsules(), robot.capsules
    nearest_step = separation.min_distance_step
    nearest = _closest_points(Capsules(ahead.start[nearest_step], ahead.end[nearest_step], ahead.radius[nearest_step]),
                              arm)
    skeletons = ((person_array(person, "observed"), "0.1"), (person_array(person, "forecast")[-1], "darkred"))
    figure, axes = plt.subplots(1, 2, figsize=(12, 6))
    for ax, plane, name in zip(axes, ([0, 1], [0, 2]), ("from above (x-y)", "from the side (x-z)")):
        for k, i in np.ndindex(ahead.radius.shape):
            _add_capsule(ax, plane, ahead.start[k, i], ahead.end[k, i], ahead.radius[k, i], color="tab:red",
                         alpha=0.2 if k == nearest_step else 0.04, linewidth=0)
        for i in range(now.radius.shape[1]):
            _add_capsule(ax, plane, now.start[0, i], now.end[0, i], now.radius[0, i], color="0.4", alpha=0.25,
                         linewidth=0)
        for i in range(len(arm.radius)):
            _add_capsule(ax, plane, arm.start[i], arm.end[i], max(arm.radius[i], 0.02), color="tab:blue")
            if plane == [0, 1]:
                for protective, style in ((separation.protective_distance_m, "--"),
                                          (separation.protective_distance_iso13855_m, ":")):
                    _add_capsule(ax, plane, arm.start[i], arm.end[i], arm.radius[i] + protective, fill=False,
                                 edgecolor="tab:blue", linestyle=style, linewidth=1.5)
        for positions, colour in skeletons:
            for parent, child in BONES:
                ax.plot(*positions[[parent, child]][:, plane].T, color=colour, linewidth=1)
        if nearest is not None:
            ax.plot(*np.stack(nearest)[:, plane].T, color="tab:green", linewidth=2)
        ax.set_aspect("equal")
        ax.autoscale_view()
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)" if plane == [0, 1] else "z (m)")
        ax.set_title(name, fontsize=10)
    figure.suptitle(f"track {separation.track_id}: now {separation.current_distance_m:.2f} m from the robot, forecast "
                    f"min {separation.min_distance_m:.2f} m at +{(nearest_step + 1) * dt_s:.2f} s (green); protective "
                    f"distance {separation.protective_distance_m:.2f} m from the forecast (dashed), "
                    f"{separation.protective_distance_iso13855_m:.2f} m at 1.6 m/s (dotted)", fontsize=10)
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)
    return separation


def render_clip_moment(model_path: str | Path, clip: str | Path, at_s: float, robot: Robot, robot_stop: RobotStop,
                       path: str | Path, threads: int = 1, radius_key: str = WHOLE_BODY) -> Separation:
    """render_scene (with `radius_key`) of the forecast made nearest `at_s` seconds into `clip`; its Separation."""
    frames = load_clip(clip)
    made = replay_forecasts(PositionsForecaster(model_path, threads=threads), frames, SOURCE)
    if not made:
        raise RecordingError(f"{clip}: the node made no forecast")
    wanted_ns = frames[0].capture_time_ns + at_s * 1e9
    dt_s, person = min(made, key=lambda entry: abs(entry[1]["origin_ns"] - wanted_ns))
    return render_scene(person, robot, robot_stop, dt_s, path, radius_key)
