"""`skelcast separation`: ISO/TS 15066 speed and separation monitoring from the node's forecasts.

For every forecast message and every person in it, with the robot's geometry (node/client/geometry.py Robot) and
its stopping figures (config.toml [separation], `RobotStop`):

- the least distance from the robot to the person's forecast volume (node/client/geometry.py) over the horizon,
  and the step where it is least; and the current separation S, the distance to the body at the origin. The
  volume is the whole-body set's (`safety_radius`) unless `radius_key="radius"` asks for the per-joint radius
  (`skelcast separation --per-joint-radius`); `watch` reads the miss rate the whole-body set is made for from
  the node's `meta` message and says it once it is known;
- the protective separation distance of ISO/TS 15066, S_p = S_h + S_r + S_s + C + Z_d + Z_r, where
  S_r = v_r T_r is the robot's travel during its reaction time T_r, S_s its stopping distance, C the
  intrusion distance (ISO 13855), Z_d and Z_r the position uncertainties of the human sensing and of the
  robot; and S_h the human's travel toward the robot during T_r + T_s (T_s the stopping time), two ways:
  - from the forecast: S_h = max(0, S - min_k d_k) over the forecast steps k that cover T_r + T_s (step k
    is at (k + 1) dt, dt = 40 ms; the steps up to the first at or after T_r + T_s), d_k the distance
    to the forecast volume of step k (its radius and the body thickness included). Where
    T_r + T_s is longer than the horizon (H dt = 0.4 s) the person is taken to approach at the ISO 13855
    speed for the rest: S_h = max(0, S - min_k d_k) + 1.6 m/s x (T_r + T_s - H dt);
  - with the standard's constant approach speed (ISO 13855, whole-body approach): S_h = 1.6 m/s x (T_r + T_s).
- the robot must stop (`stop`) while S < S_p.
"""

import json
import logging
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from skelcast.node.client.clients import subscribe
from skelcast.node.client.geometry import Robot, body_volume, distance, forecast_volume, valid_until_ns

ISO13855_SPEED_M_S = 1.6  # ISO 13855's whole-body approach speed
WHOLE_BODY = "safety_radius"  # the radius key of the whole-body set (node/client/geometry.py RADIUS_KEYS)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RobotStop:
    """How the robot stops: the figures ISO/TS 15066's protective separation distance is made of (seconds,
    metres, metres per second), as config.toml's [separation] gives them. `protective_distance` adds them to
    a human's travel; `iso13855_travel` is that travel at the standard's constant approach speed.
    """

    reaction_time_s: float  # T_r
    stopping_time_s: float  # T_s
    stopping_distance_m: float  # S_s
    robot_speed_m_s: float  # v_r, toward the person
    intrusion_distance_m: float  # C
    sensing_uncertainty_m: float  # Z_d
    robot_uncertainty_m: float  # Z_r

    @property
    def response_s(self) -> float:
        """T_r + T_s: how long the person moves before the robot stands still."""
        return self.reaction_time_s + self.stopping_time_s

    def protective_distance(self, human_travel_m: float) -> float:
        """S_p = S_h + v_r T_r + S_s + C + Z_d + Z_r, for the human's travel S_h."""
        return (human_travel_m + self.robot_speed_m_s * self.reaction_time_s + self.stopping_distance_m
                + self.intrusion_distance_m + self.sensing_uncertainty_m + self.robot_uncertainty_m)

    def iso13855_travel(self) -> float:
        """S_h at the constant ISO 13855 speed."""
        return ISO13855_SPEED_M_S * self.response_s


def robot_geometry(points: Sequence[float] = (), links: Iterable[Sequence[float]] = ()) -> tuple[Robot, str]:
    """(Robot, description) from flat point coordinates [x, y, z, ...] and links [[x0, y0, z0, x1, y1, z1, radius]];
    ValueError for anything else."""
    points, links = list(points or ()), [list(link) for link in links or ()]
    if len(points) % 3 or not (points or links):
        raise ValueError(f"robot points need x y z each (got {len(points)} numbers), and a point or a link is needed")
    if any(len(link) != 7 or link[6] < 0 for link in links):
        raise ValueError("a robot link is x0 y0 z0 x1 y1 z1 radius, radius >= 0")
    triples = [tuple(points[i:i + 3]) for i in range(0, len(points), 3)]
    robot = Robot.of(points=triples, links=[(link[:3], link[3:6], link[6]) for link in links])
    text = ", ".join([f"point ({x:g}, {y:g}, {z:g}) m" for x, y, z in triples]
                     + [f"link ({a:g}, {b:g}, {c:g})-({d:g}, {e:g}, {f:g}) m radius {r:g} m"
                        for a, b, c, d, e, f, r in links])
    return robot, text


def response_steps(response_s: float, dt_s: float) -> int:
    """How many forecast steps it takes to cover `response_s`: step k is at (k + 1) dt."""
    return max(1, math.ceil(response_s / dt_s - 1e-9))


def forecast_travel(current_m: float, per_step_m: np.ndarray, response_s: float, dt_s: float) -> float:
    """S_h from a forecast: the largest approach within the response time, the ISO speed beyond the horizon."""
    covered = min(response_steps(response_s, dt_s), len(per_step_m))
    beyond_s = max(0.0, response_s - len(per_step_m) * dt_s)
    return max(0.0, current_m - float(np.min(per_step_m[:covered]))) + ISO13855_SPEED_M_S * beyond_s


@dataclass(frozen=True)
class Separation:
    """One person of one forecast message against the robot (`assess`): how far it is now and over the forecast,
    the protective distance S_p from the forecast and from ISO 13855's constant speed, and whether each says
    stop (metres, times in epoch ns). `str` is one readable line, `dataclasses.asdict` the JSON of
    `skelcast separation --json`.
    """

    track_id: int
    state: str
    origin_ns: int
    valid_until_ns: int
    current_distance_m: float  # S: the robot to the body at the origin
    min_distance_m: float  # the robot to the forecast volume, least over the horizon
    min_distance_step: int  # where it is least (0-based; at origin + (step + 1) dt)
    human_travel_m: float  # S_h from the forecast
    protective_distance_m: float  # S_p with that S_h
    protective_distance_iso13855_m: float  # S_p with S_h at 1.6 m/s
    stop: bool  # S < S_p (forecast)
    stop_iso13855: bool  # S < S_p (ISO 13855)

    def __str__(self) -> str:
        return (f"track {self.track_id} {self.state}: now {self.current_distance_m:.3f} m, forecast min "
                f"{self.min_distance_m:.3f} m at step {self.min_distance_step}; protective distance "
                f"{self.protective_distance_m:.3f} m (forecast{', STOP' if self.stop else ''}) / "
                f"{self.protective_distance_iso13855_m:.3f} m (ISO 13855 1.6 m/s"
                f"{', STOP' if self.stop_iso13855 else ''})")


def assess(person: Mapping[str, Any], robot: Robot, robot_stop: RobotStop, dt_s: float,
           radius_key: str = WHOLE_BODY) -> Separation:
    """The Separation of one person map (decoded or raw msgpack) from `robot` (node/client/geometry.py Robot), its
    forecast volume inflated by `radius_key` (geometry.py forecast_volume)."""
    current = distance(body_volume(person), robot).min_m
    ahead = distance(forecast_volume(person, radius_key), robot)
    travel = forecast_travel(current, ahead.per_step, robot_stop.response_s, dt_s)
    protective = robot_stop.protective_distance(travel)
    iso = robot_stop.protective_distance(robot_stop.iso13855_travel())
    return Separation(int(person["track_id"]), str(person["state"]), int(person["origin_ns"]),
                      valid_until_ns(person, round(dt_s * 1e9)), current, ahead.min_m, ahead.step, travel, protective,
                      iso, current < protective, current < iso)


def assess_forecast(body: Mapping[str, Any], robot: Robot, robot_stop: RobotStop,
                    radius_key: str = WHOLE_BODY) -> list[Separation]:
    """[Separation] of every person in a forecast message's body, with `radius_key` (as `assess`)."""
    return [assess(person, robot, robot_stop, body["dt_s"], radius_key) for person in body["people"]]


def watch(endpoint: str, robot: Robot, robot_stop: RobotStop, as_json: bool = False, count: int = 0,
          timeout_s: float = 5.0, write: Callable[[str], Any] = print, radius_key: str = WHOLE_BODY) -> None:
    """For `count` forecasts (0 = for ever, newest only), write each person's Separation: a line, or JSON with
    `miss_rate`. With the whole-body set, the miss rate it is made for comes from the node's meta (sent with each
    status): it waits up to `timeout_s` for one before the first forecast, so that what it writes says what it
    protects to, and says so when none came (JSON: null until one does); with the per-joint radius there is none
    (null)."""
    forecasts = subscribe(endpoint, "forecast")
    metas = subscribe(endpoint, "meta") if radius_key == WHOLE_BODY else None
    miss_rate = None
    if metas is None:
        write_note(write, as_json, "per-joint radius: each joint at each step inside with about 95 %, the whole "
                                   "person less often; no miss rate")
    elif (meta := metas.receive(timeout_s=timeout_s)) is None:
        write_note(write, as_json, f"whole-body set: no meta from {endpoint} within {timeout_s:g} s, so the miss "
                                   "rate it protects to is unknown")
    else:
        miss_rate = meta[1].get("miss_rate")  # an older node's meta has none
        write_note(write, as_json, whole_body_note(miss_rate))
    try:
        for _ in range(count) if count else iter(int, 1):
            message = forecasts.receive(timeout_s=timeout_s)
            if message is None:
                raise TimeoutError(f"no forecast from {endpoint} within {timeout_s} s")
            while metas is not None and (meta := metas.receive(timeout_s=0)) is not None:
                if meta[1].get("miss_rate") != miss_rate:  # a node came, or restarted with another miss rate
                    miss_rate = meta[1].get("miss_rate")
                    write_note(write, as_json, whole_body_note(miss_rate))
            _, body = message
            separations = assess_forecast(body, robot, robot_stop, radius_key)
            if as_json:
                for separation in separations:
                    write(json.dumps(asdict(separation) | {"miss_rate": miss_rate}))
            else:
                write(f"forecast seq {body['seq']} origin {body['origin_ns']} ns, {len(separations)} people")
                for separation in separations:
                    write(f"  {separation}")
    finally:
        forecasts.close()
        if metas is not None:
            metas.close()


def whole_body_note(miss_rate: float | None) -> str:
    """What a node's meta says of the whole-body set: the miss rate it is made for, or that it says none."""
    if miss_rate is None:
        return "whole-body set: the node's meta gives no miss rate (a node before the whole-body set)"
    return f"whole-body set: protects to a miss rate of {miss_rate:g} (the node's meta)"


def write_note(write: Callable[[str], Any], as_json: bool, note: str) -> None:
    """A note on the radius used: a line of the text output; in JSON, where every line is an object, a log line."""
    if as_json:
        log.info(note)
    else:
        write(note)
