"""node/client/geometry.py: segment and capsule distances against brute-force sampling of the same shapes, and the
volume of a real forecast message."""

import msgpack
import numpy as np
import pytest
from scipy.spatial import cKDTree

from skelcast.model.runtime.rate import FRAME_NS
from skelcast.model.runtime.skeleton import CANONICAL_JOINTS
from skelcast.node.client.geometry import (
    BONE_THICKNESS_M,
    BONES,
    JOINT_THICKNESS_M,
    Capsules,
    Robot,
    capsule_distance,
    distance,
    forecast_volume,
    segment_closest,
    segment_distance,
    valid_until_ns,
)
from skelcast.node.messages import Forecast, Person, wire_map

AXIS = np.linspace(0.0, 1.0, 2001)


def brute_segment_distance(p0, p1, q0, q1):
    """Least distance between 2,001 points along each segment."""
    p = p0 + AXIS[:, None] * (p1 - p0)
    q = q0 + AXIS[:, None] * (q1 - q0)
    return cKDTree(p).query(q)[0].min()


def capsule_surface(start, end, radius, rings=80, around=48, sphere=1500):
    """Points on a capsule's surface (the cylinder's) and on two whole spheres at its ends: those inside the
    capsule are never nearer an outside shape than its surface, so the least distance is unchanged."""
    start, end = np.asarray(start, float), np.asarray(end, float)
    k = np.arange(sphere) + 0.5  # a Fibonacci sphere: near-even points
    polar, azimuth = np.arccos(1 - 2 * k / sphere), np.pi * (1 + 5 ** 0.5) * k
    ball = radius * np.stack([np.cos(azimuth) * np.sin(polar), np.sin(azimuth) * np.sin(polar), np.cos(polar)], 1)
    points = [start + ball, end + ball]
    axis = end - start
    if np.linalg.norm(axis) > 0:
        u = axis / np.linalg.norm(axis)
        v = np.cross(u, [1.0, 0, 0] if abs(u[0]) < 0.9 else [0, 1.0, 0])
        v /= np.linalg.norm(v)
        w = np.cross(u, v)
        angle = np.linspace(0, 2 * np.pi, around, endpoint=False)
        ring = radius * (np.cos(angle)[:, None] * v + np.sin(angle)[:, None] * w)
        along = np.linspace(0, 1, rings)[:, None, None] * axis
        points.append((start + along + ring[None]).reshape(-1, 3))
    return np.concatenate(points)


def brute_capsule_distance(first, second):
    """Least distance between the sampled surfaces of two capsules (start, end, radius), 0 if they overlap."""
    return cKDTree(capsule_surface(*first)).query(capsule_surface(*second))[0].min()


def capsules(*shapes):
    start, end, radius = zip(*shapes)
    return Capsules(np.array(start, float), np.array(end, float), np.array(radius, float))


def random_segment_pairs(count, seed=0):
    """Pairs of random segments, with degenerate, parallel, collinear and crossing ones among them."""
    rng = np.random.default_rng(seed)
    for i in range(count):
        p0, p1, q0, q1 = rng.normal(size=(4, 3))
        if i % 6 == 1:
            p1 = p0.copy()  # a point and a segment
        elif i % 6 == 2:
            p1, q1 = p0.copy(), q0.copy()  # two points
        elif i % 6 == 3:
            q1 = q0 + (p1 - p0) * rng.uniform(-2, 2)  # parallel, offset
        elif i % 6 == 4:
            q0, q1 = p0 + (p1 - p0) * rng.uniform(-1, 2), p0 + (p1 - p0) * rng.uniform(-1, 2)  # collinear
        elif i % 6 == 5:
            middle = (p0 + p1) / 2
            q0, q1 = middle - (q1 - q0), middle + (q1 - q0)  # crossing at the middle of p
        yield p0, p1, q0, q1


@pytest.mark.slow
def test_segment_distance_matches_dense_sampling_including_degenerate_and_parallel_segments():
    for p0, p1, q0, q1 in random_segment_pairs(240):
        exact, sampled = segment_distance(p0, p1, q0, q1), brute_segment_distance(p0, p1, q0, q1)
        # the closed form is the least distance; sampling every 1/2000 of a segment (< 3 mm here) comes close
        assert exact <= sampled + 1e-9
        assert sampled - exact < 3e-3


def test_segment_distance_broadcasts_and_is_exact_in_known_cases():
    p0, p1 = np.array([[0.0, 0, 0], [0, 0, 0]]), np.array([[1.0, 0, 0], [1, 0, 0]])
    q0, q1 = np.array([[0.5, 1, 0], [2, 0, 0]]), np.array([[0.5, 1, 3], [3, 0, 0]])
    np.testing.assert_allclose(segment_distance(p0, p1, q0, q1), [1.0, 1.0])  # skew; collinear, 1 m apart
    np.testing.assert_allclose(segment_distance(p0[0], p1[0], np.array([0.2, 0, 0]), np.array([0.7, 0, 0])), 0)
    np.testing.assert_allclose(segment_distance(p0[0], p0[0], np.array([3.0, 4, 0]), np.array([3.0, 4, 0])), 5)
    np.testing.assert_allclose(segment_distance(p0[0], p1[0], np.array([-1.0, 1, 0]), np.array([3.0, 1, 0])), 1)


@pytest.mark.parametrize("first, second", [
    (([0, 0, 0], [1, 0, 0], 0.1), ([0.5, 0.6, 0.2], [0.5, 0.6, 0.9], 0.05)),  # skew
    (([0, 0, 0], [1, 0, 0], 0.2), ([0.3, 0.5, 0], [1.4, 0.5, 0], 0.1)),  # parallel, overlapping in x
    (([0, 0, 0], [0, 0, 0], 0.15), ([0.4, 0.3, 0], [0.4, 0.3, 1], 0.05)),  # a sphere and a capsule
    (([0, 0, 0], [0, 0, 0.5], 0.1), ([0.6, 0, 0.8], [0.6, 0, 0.8], 0.0)),  # a capsule and a robot point
    (([0, 0, 0], [1, 1, 0], 0.08), ([1.3, 1.2, 0.1], [2, 0, 0.4], 0.12)),  # end cap to end cap
])
def test_capsule_distance_matches_the_sampled_surfaces(first, second):
    exact = capsule_distance(capsules(first), capsules(second))[0]
    sampled = brute_capsule_distance(first, second)
    assert exact > 0
    assert exact <= sampled + 1e-9 and sampled - exact < 6e-3  # the sampling's spacing, a few mm


def test_a_robot_inside_or_touching_a_capsule_is_at_distance_zero():
    limb = capsules(([0, 0, 0], [1, 0, 0], 0.1))
    inside = capsules(([0.5, 0.05, 0], [0.5, 0.05, 0], 0.0), ([0.5, 0, 0], [0.5, 0, 0], 0.0))  # off and on the axis
    np.testing.assert_array_equal(capsule_distance(limb, inside), [0.0, 0.0])
    crossing_link = capsules(([0.5, -1, 0], [0.5, 1, 0], 0.02))
    touching_sphere = capsules(([1.3, 0, 0], [1.3, 0, 0], 0.2))
    assert capsule_distance(limb, crossing_link)[0] == 0.0
    assert capsule_distance(limb, touching_sphere)[0] == pytest.approx(0.0, abs=1e-12)


def forecast_person(steps=10, origin_ns=1_000_000_000_000, seed=1):
    """A person map (arrays as numpy, as the Subscriber decodes it): a random walk of a random pose, growing radii,
    the whole-body set 3 times the per-joint radius."""
    rng = np.random.default_rng(seed)
    pose = rng.normal(scale=0.3, size=(17, 3)) + [1.0, 0.5, 1.0]
    forecast = (pose + np.cumsum(rng.normal(scale=0.03, size=(steps, 17, 3)), axis=0)).astype(np.float32)
    radius = (np.linspace(0.02, 0.2, steps)[:, None] * rng.uniform(0.5, 1.5, 17)).astype(np.float32)
    return wire_map(Person(track_id=3, state="tracked", last_seen_ns=origin_ns, observed=pose.astype(np.float32),
                           confidence=np.ones(17, np.float32), imputed=np.zeros(17, bool), forecast=forecast,
                           radius=radius, origin_ns=origin_ns, safety_radius=3 * radius))


def raw_person(person):
    """The person as it is in the msgpack of a published forecast, arrays as {dtype, shape, data} maps."""
    message = Forecast(origin_ns=person["origin_ns"], seq=0, publish_ns=0, session="s", source="test",
                       horizon=len(person["forecast"]), model={"name": "m", "sha256": "0"}, people=[person])
    return msgpack.unpackb(message.encode().partition(b" ")[2])["people"][0]


def test_the_per_joint_volume_is_16_bones_and_17_joints_per_step_inflated_by_radius_and_thickness():
    person = forecast_person()
    volume = forecast_volume(raw_person(person), "radius")  # straight from msgpack
    assert volume.bones.radius.shape == (10, 16) and volume.joints.radius.shape == (10, 17)
    assert len(BONES) == 16 and set(BONE_THICKNESS_M) == {(CANONICAL_JOINTS[p], CANONICAL_JOINTS[c]) for p, c in BONES}
    for i, (parent, child) in enumerate(BONES):
        thickness = BONE_THICKNESS_M[CANONICAL_JOINTS[parent], CANONICAL_JOINTS[child]]
        expected = np.maximum(person["radius"][:, parent], person["radius"][:, child]) + thickness
        np.testing.assert_allclose(volume.bones.radius[:, i], expected, rtol=1e-6)
        np.testing.assert_array_equal(volume.bones.start[:, i], person["forecast"][:, parent])
        np.testing.assert_array_equal(volume.bones.end[:, i], person["forecast"][:, child])
    thickness = np.array([JOINT_THICKNESS_M[name] for name in CANONICAL_JOINTS])
    np.testing.assert_allclose(volume.joints.radius, person["radius"] + thickness, rtol=1e-6)
    np.testing.assert_array_equal(volume.joints.start, person["forecast"])


def test_distance_per_step_and_over_the_horizon_matches_sampling_the_volume():
    person = forecast_person()
    robot = Robot.of(points=[(2.3, 0.0, 1.1)], links=[((2.6, -0.6, 0.4), (2.4, 1.2, 1.6), 0.05)])
    volume = forecast_volume(person, "radius")  # the smaller set: the robot stays clear of it at every step
    result = distance(volume, robot)
    volume = volume.capsules()
    robot_points = np.concatenate([capsule_surface(robot.capsules.start[i], robot.capsules.end[i],
                                                   robot.capsules.radius[i]) for i in range(2)])
    sampled = np.array([cKDTree(np.concatenate([capsule_surface(volume.start[k, i], volume.end[k, i],
                                                                volume.radius[k, i]) for i in range(33)])
                                ).query(robot_points)[0].min() for k in range(10)])
    assert (result.per_step > 0).all()
    assert (result.per_step <= sampled + 1e-9).all() and (sampled - result.per_step < 6e-3).all()
    assert result.step == int(np.argmin(result.per_step)) and result.min_m == result.per_step.min()


def test_a_robot_point_inside_the_body_is_at_distance_zero_at_that_step():
    person = forecast_person()
    elbow = CANONICAL_JOINTS.index("left_elbow")
    result = distance(forecast_volume(person), Robot.of(points=[person["forecast"][6, elbow]]))
    assert result.per_step[6] == 0.0 and result.min_m == 0.0 and result.step <= 6


def test_valid_until_is_the_origin_plus_the_horizon():
    person = forecast_person(origin_ns=5 * FRAME_NS)
    assert valid_until_ns(person) == 15 * FRAME_NS
    assert valid_until_ns(raw_person(person)) == 15 * FRAME_NS


def test_the_volume_is_built_from_the_whole_body_set_by_default_and_refuses_other_keys():
    person = forecast_person() | {"safety_radius": np.full((10, 17), 0.5, np.float32)}
    volume = forecast_volume(raw_person(person))
    thickness = np.array([JOINT_THICKNESS_M[name] for name in CANONICAL_JOINTS])
    np.testing.assert_allclose(volume.joints.radius, 0.5 + np.broadcast_to(thickness, (10, 17)), rtol=1e-6)
    bone_thickness = [BONE_THICKNESS_M[CANONICAL_JOINTS[p], CANONICAL_JOINTS[c]] for p, c in BONES]
    np.testing.assert_allclose(volume.bones.radius, 0.5 + np.broadcast_to(bone_thickness, (10, 16)), rtol=1e-6)
    with pytest.raises(ValueError, match="radius_key must be one of"):
        forecast_volume(person, "confidence")


def test_a_bone_lies_in_its_capsule_whenever_its_two_joints_lie_in_their_spheres():
    """The capsule-holds-spheres property: true joints anywhere inside their (random, unequal) spheres put every
    point of the true bone within the capsule's radius, less its thickness, of the forecast bone."""
    rng = np.random.default_rng(7)
    person = forecast_person(seed=3)
    radius = rng.uniform(0.01, 0.6, (10, 17))
    volume = forecast_volume(person | {"safety_radius": radius.astype(np.float32)}, "safety_radius")
    direction = rng.normal(size=(500, 10, 17, 3))
    direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
    # On the sphere's surface (the worst case) or inside it.
    depth = np.where(rng.random((500, 10, 17, 1)) < 0.5, 1.0, rng.random((500, 10, 17, 1)))
    truth = person["forecast"] + direction * depth * radius.astype(np.float32)[..., None]
    mix = rng.random((500, 10, 16, 1))
    points = (1 - mix) * truth[:, :, BONES[:, 0]] + mix * truth[:, :, BONES[:, 1]]  # (500, 10, 16, 3) on true bones
    s, _ = segment_closest(volume.bones.start, volume.bones.end, points, points)
    nearest = volume.bones.start + s[..., None] * (volume.bones.end - volume.bones.start)
    reach = volume.bones.radius - np.array([BONE_THICKNESS_M[CANONICAL_JOINTS[p], CANONICAL_JOINTS[c]]
                                            for p, c in BONES])
    assert (np.linalg.norm(points - nearest, axis=-1) <= reach + 1e-6).all()
    # With the smaller of the two radii some true bone would stick out: the larger one is what makes it hold.
    smaller = np.minimum(radius[:, BONES[:, 0]], radius[:, BONES[:, 1]])
    assert (np.linalg.norm(points - nearest, axis=-1) > smaller + 1e-6).any()


def test_the_default_volume_is_the_whole_body_sets_bigger_than_the_per_joint_one():
    person = forecast_person()
    whole_body, per_joint = forecast_volume(person), forecast_volume(person, "radius")
    np.testing.assert_allclose(whole_body.joints.radius - per_joint.joints.radius, 2 * person["radius"], rtol=1e-6)
    assert (whole_body.bones.radius > per_joint.bones.radius).all()
    robot = Robot.of(points=[(2.3, 0.0, 1.1)])
    assert distance(whole_body, robot).min_m < distance(per_joint, robot).min_m


def test_a_person_without_the_whole_body_set_is_an_error_naming_the_key_and_the_per_joint_radius():
    person = {k: v for k, v in forecast_person().items() if k != "safety_radius"}  # an older node's, or another's
    for sent in (person, raw_person(person)):
        with pytest.raises(ValueError, match=r"no 'safety_radius'.*radius_key=\"radius\""):
            forecast_volume(sent)
        assert forecast_volume(sent, "radius").joints.radius.shape == (10, 17)
