"""Planner geometry (numpy only): a person's forecast as capsules and spheres, and its distance from a robot.

A planner imports this module and hands it a person map of a `forecast` message (docs/protocol.md), either
decoded by node/transport.py's Subscriber (arrays as numpy) or straight from msgpack (arrays as the
{dtype, shape, data} maps of model/runtime/wire.py):

- `forecast_volume(person)`: the volume the person may occupy at each of the H forecast steps: per step,
  a capsule per bone (the 16 parent-child edges of the canonical skeleton, `BONES`) whose radius is the
  larger of its two joints' radii plus the bone's body thickness (`BONE_THICKNESS_M`), and a sphere per
  joint of radius its radius plus the joint's thickness (`JOINT_THICKNESS_M`). The radii are the whole-body
  set's, `safety_radius` (docs/protocol.md "The whole-body set": the whole person over the whole horizon
  inside with probability 1 - `meta.miss_rate`): a bone's true segment lies within the larger of its joints'
  radii of the forecast segment whenever both true joints lie in their spheres (each point of a segment is
  the same mix of its ends), so the capsules hold the whole body whenever the joints' spheres hold the joints.
  `forecast_volume(person, "radius")` builds the same shapes from the per-joint radius instead (each joint
  at each step inside with about 95 %, so the whole body far less often). A person without `safety_radius`
  (an older node, another sender) is a ValueError rather than the smaller per-joint set in its place.
  `body_volume(person)` is the same shapes around the observed pose with no radius: the body now.
- `Robot`: the robot's geometry as points and capsule links (a point is a link of length and radius 0).
- `distance(volume, robot)`: per step, the least distance from the robot to the volume, and the step
  where it is least over the whole horizon.
- `valid_until_ns(person)`: origin + H x dt; the forecast says nothing about later times, so a planner
  must not use it after this (a coasting track's forecast can be out of date on arrival).

Distances are between surfaces and clamped at 0: a robot point inside a capsule or sphere, or a link that
touches or crosses one, is at distance 0 (how deep it is does not matter to a planner: it is a contact).

The thicknesses are design values, not measurements: the skeleton's joints lie inside the body, so each
bone is a capsule about as thick as the largest adult's limb there (half the width or depth, rounded up),
and the skeleton has no hands or feet, so the wrist and ankle spheres are as large as a hand (about 0.19 m
from the wrist to the fingertips) and a foot (about 0.2 m from the ankle to the toes) in any pose. A
planner for a cell whose people differ (protective clothing, tools in hand) should widen them.

Between two forecast steps (40 ms) a joint moves by up to its speed x 40 ms (8 cm at 2 m/s) outside both
steps' shapes; the per-step shapes do not cover that, nor does the published radius, which is calibrated
at the steps only.

The distance of two segments is the closed-form clamped one (Ericson, Real-Time Collision Detection,
2005, section 5.1.9): the closest parameters of the two infinite lines, clamped to the segments, and
the other recomputed after a clamp; degenerate (zero-length) segments are points.
"""

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from skelcast.model.runtime.rate import FRAME_NS
from skelcast.model.runtime.skeleton import CANONICAL_EDGES, CANONICAL_JOINTS
from skelcast.model.runtime.wire import decode_array

BONES = np.array(CANONICAL_EDGES)  # (16, 2): parent, child joint indices

# Metres added to the published radius of each bone's capsule (design values, module docstring).
BONE_THICKNESS_M = {
    ("pelvis", "right_hip"): 0.12, ("pelvis", "left_hip"): 0.12,  # the pelvis and buttocks
    ("right_hip", "right_knee"): 0.09, ("left_hip", "left_knee"): 0.09,  # thigh
    ("right_knee", "right_ankle"): 0.06, ("left_knee", "left_ankle"): 0.06,  # shank
    ("pelvis", "spine"): 0.15, ("spine", "thorax"): 0.15,  # the trunk's depth
    ("thorax", "neck"): 0.08,
    ("neck", "head"): 0.11,  # the head: neck (nose) to the top of the head
    ("thorax", "left_shoulder"): 0.10, ("thorax", "right_shoulder"): 0.10,  # the upper chest
    ("left_shoulder", "left_elbow"): 0.06, ("right_shoulder", "right_elbow"): 0.06,  # upper arm
    ("left_elbow", "left_wrist"): 0.05, ("right_elbow", "right_wrist"): 0.05,  # forearm
}
# Metres added to the published radius of each joint's sphere: the hand and foot beyond the last joint, else
# the thickest bone at the joint.
HAND_M, FOOT_M = 0.20, 0.20
JOINT_THICKNESS_M = {
    name: max(t for bone, t in BONE_THICKNESS_M.items() if name in bone) for name in CANONICAL_JOINTS
} | {"left_wrist": HAND_M, "right_wrist": HAND_M, "left_ankle": FOOT_M, "right_ankle": FOOT_M}

_BONE_THICKNESS = np.array([BONE_THICKNESS_M[CANONICAL_JOINTS[p], CANONICAL_JOINTS[c]] for p, c in BONES])
_JOINT_THICKNESS = np.array([JOINT_THICKNESS_M[name] for name in CANONICAL_JOINTS])
_EPS = 1e-12  # squared length (m^2) below which a segment is a point


@dataclass(frozen=True)
class Capsules:
    """Capsules in any leading shape (...): the points within `radius` of the segment `start`-`end`, metres.

    A sphere is a capsule whose `start` and `end` are the same point, a point one of radius 0 as well. The three
    arrays broadcast against each other, so `capsule_distance` measures whole sets at once.
    """

    start: np.ndarray  # (..., 3) metres
    end: np.ndarray  # (..., 3)
    radius: np.ndarray  # (...)


@dataclass(frozen=True)
class Volume:
    """Where a person may be over H forecast steps: per step, a capsule per bone and a sphere per joint.

    `bones` are (H, 16) capsules along the canonical skeleton's edges (`BONES`) and `joints` (H, 17) spheres,
    each as wide as the published radius plus the body's thickness there (module docstring). Step k is at
    origin + (k + 1) dt. Made by `forecast_volume` (the forecast) or `body_volume` (the body now, H = 1), and
    measured against a Robot by `distance`.
    """

    bones: Capsules
    joints: Capsules

    def capsules(self) -> Capsules:
        """Bones and joints together as (H, 33) capsules."""
        return Capsules(*(np.concatenate([getattr(self.bones, f), getattr(self.joints, f)], axis=1)
                          for f in ("start", "end", "radius")))


@dataclass(frozen=True)
class Robot:
    """The robot's geometry in the node's world frame, metres: P points and L capsule links, as P + L capsules.

    Build it with `Robot.of`, as the planner knows the robot at the moment it asks (a point per tool tip, a
    link per arm segment and its radius), e.g.

        robot = Robot.of(points=[(1.0, 0.0, 1.2)], links=[((0.8, 0.3, 0.0), (0.8, 0.3, 1.1), 0.08)])
        distance(forecast_volume(person), robot).min_m  # to the whole-body set
    """

    capsules: Capsules  # (P + L,)

    @classmethod
    def of(cls, points: Iterable[Sequence[float]] = (),
           links: Iterable[tuple[Sequence[float], Sequence[float], float]] = ()) -> "Robot":
        """From points [(x, y, z)] and links [((x0, y0, z0), (x1, y1, z1), radius)]."""
        points = np.asarray(points, float).reshape(-1, 3)
        starts = np.array([a for a, _, _ in links], float).reshape(-1, 3)
        ends = np.array([b for _, b, _ in links], float).reshape(-1, 3)
        radii = np.array([r for _, _, r in links], float)
        return cls(Capsules(np.concatenate([points, starts]), np.concatenate([points, ends]),
                            np.concatenate([np.zeros(len(points)), radii])))


@dataclass(frozen=True)
class Distance:
    """The robot's least distance from a Volume (`distance`), surface to surface: per step, and over the horizon
    with the step where it is least. 0 is contact: a robot point or link inside or touching the volume.
    """

    per_step: np.ndarray  # (H,) metres, surface to surface, 0 at contact
    min_m: float
    step: int  # the first step with min_m (0-based: at origin + (step + 1) dt)


def segment_closest(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray,
                    q1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(s, t) in [0, 1] of the closest points p0 + s (p1 - p0) and q0 + t (q1 - q0) of two segments (broadcast over
    leading axes; a zero-length segment is a point)."""
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a, e = np.einsum("...i,...i", d1, d1), np.einsum("...i,...i", d2, d2)
    b, c, f = np.einsum("...i,...i", d1, d2), np.einsum("...i,...i", d1, r), np.einsum("...i,...i", d2, r)
    p_point, q_point = a <= _EPS, e <= _EPS
    a_safe, e_safe = np.where(p_point, 1.0, a), np.where(q_point, 1.0, e)
    denom = a * e - b * b
    parallel = denom <= _EPS * a_safe * e_safe  # any s is as good: start from 0, the clamp below fixes t
    s = np.where(parallel, 0.0, np.clip((b * f - c * e) / np.where(parallel, 1.0, denom), 0.0, 1.0))
    t = (b * s + f) / e_safe
    t_clamped = np.clip(t, 0.0, 1.0)
    s = np.where(t != t_clamped, np.clip((b * t_clamped - c) / a_safe, 0.0, 1.0), s)
    t = t_clamped
    s, t = np.where(q_point, np.clip(-c / a_safe, 0.0, 1.0), s), np.where(q_point, 0.0, t)
    s, t = np.where(p_point, 0.0, s), np.where(p_point, np.clip(f / e_safe, 0.0, 1.0), t)
    return s, t


def segment_distance(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    """Least distance between segments p0-p1 and q0-q1 (broadcast over leading axes)."""
    s, t = segment_closest(p0, p1, q0, q1)
    gap = p0 + s[..., None] * (p1 - p0) - (q0 + t[..., None] * (q1 - q0))
    return np.linalg.norm(gap, axis=-1)


def capsule_distance(first: Capsules, second: Capsules) -> np.ndarray:
    """Surface distance of two sets of capsules, broadcast against each other, clamped at 0 (contact)."""
    axis = segment_distance(first.start, first.end, second.start, second.end)
    return np.maximum(axis - first.radius - second.radius, 0.0)


def person_array(person: Mapping[str, Any], key: str) -> np.ndarray:
    """A person map's array field as float64 numpy, from a decoded map or a raw msgpack one."""
    value = person[key]
    return np.asarray(decode_array(value, key) if isinstance(value, dict) else value, dtype=np.float64)


def shapes(positions: np.ndarray, radius: np.ndarray) -> Volume:
    """The Volume of poses (H, 17, 3) inflated by radius (H, 17) metres plus the body thicknesses."""
    positions, radius = np.asarray(positions, np.float64), np.asarray(radius, np.float64)
    parent, child = BONES[:, 0], BONES[:, 1]
    bones = Capsules(positions[:, parent], positions[:, child],
                     np.maximum(radius[:, parent], radius[:, child]) + _BONE_THICKNESS)
    joints = Capsules(positions, positions, radius + _JOINT_THICKNESS)
    return Volume(bones, joints)


RADIUS_KEYS = ("radius", "safety_radius")  # a person's per-joint radius and its whole-body set


class MissingRadiusError(ValueError):
    """A person map without the radius a volume was asked to be built from (node/cli/client.py names its flag)."""


def forecast_volume(person: Mapping[str, Any], radius_key: str = "safety_radius") -> Volume:
    """The Volume a person map's forecast may occupy: H steps, inflated by its `radius_key` (one of RADIUS_KEYS):
    the whole-body set unless asked for the per-joint "radius". MissingRadiusError (a ValueError) when the person
    lacks that key."""
    if radius_key not in RADIUS_KEYS:
        raise ValueError(f"radius_key must be one of {RADIUS_KEYS}, got {radius_key!r}")
    if person.get(radius_key) is None:
        raise MissingRadiusError(f"the person has no {radius_key!r} (a node before the whole-body set, or another sender); "
                         'forecast_volume(person, radius_key="radius") builds the volume from the per-joint radius')
    return shapes(person_array(person, "forecast"), person_array(person, radius_key))


def body_volume(person: Mapping[str, Any]) -> Volume:
    """The person's body at the origin (`observed`, no radius) as a one-step Volume."""
    observed = person_array(person, "observed")[None]
    return shapes(observed, np.zeros(observed.shape[:2]))


def distance(volume: Volume, robot: Robot) -> Distance:
    """The Distance from `robot` (a Robot) to `volume` (a Volume) per step and over its steps."""
    body = volume.capsules()
    parts = Capsules(body.start[..., None, :], body.end[..., None, :], body.radius[..., None])
    per_step = capsule_distance(parts, robot.capsules).min(axis=(1, 2))  # (H, 33, P + L) -> (H,)
    step = int(np.argmin(per_step))
    return Distance(per_step, float(per_step[step]), step)


def valid_until_ns(person: Mapping[str, Any], dt_ns: int = FRAME_NS) -> int:
    """The time (epoch ns) after which the person's forecast must not be used: its origin + H steps."""
    return int(person["origin_ns"]) + len(person_array(person, "radius")) * dt_ns
