"""The people of the forecast stream as RViz markers (the ros2 extra): visualization_msgs/MarkerArray.

Per person its observed skeleton, one line skeleton per forecast step (fading), the radius as spheres per joint
and step, and a label; a lost person's markers are deleted, and all of them when the node restarts (a new
session). `MarkerScene` keeps them across messages, `PersonMarkers` builds one person's once and updates them.
"""

import numpy as np
from builtin_interfaces.msg import Duration
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from skelcast.model.runtime.skeleton import CANONICAL_EDGES
from skelcast.node.client.ros2_cloud import JOINTS, stamp

BONES = np.array(CANONICAL_EDGES)  # (16, 2): parent, child joint indices
# Longer than the node's gaps between a person's forecasts (40 ms, and 40 ms while coasting), so a person the
# bridge stops hearing about (the node died) disappears from RViz soon.
MARKER_LIFETIME_S = 0.5
OBSERVED = (0.25, 0.55, 1.0, 1.0)  # RGBA
FORECAST = (0.9, 0.2, 0.15)
OUT_OF_DATE = (0.6, 0.6, 0.6)  # a coasting person's forecast
FORECAST_ALPHA, RADIUS_ALPHA = 0.9, 0.12  # of the first step
LAST_STEP_ALPHA = 0.2  # of the first step's: how far the forecast fades by its last step
BONE_LINE_M, FORECAST_LINE_M = 0.02, 0.01
LABEL_M, LABEL_ABOVE_M = 0.12, 0.35  # text height; a label's height above the highest joint
RADIUS_BIN_M = 0.01  # the radius spheres' sizes: each sphere's radius rounded up to a multiple of this
RADIUS_BINS = 1000  # sizes up to 10 m (a larger radius is drawn at 10 m)


def step_alpha(step, horizon):
    """1 at the first forecast step, LAST_STEP_ALPHA at the last: later steps are less certain."""
    return 1.0 - (1.0 - LAST_STEP_ALPHA) * step / max(horizon - 1, 1)


def _marker(namespace, marker_id, kind, frame_id, scale, rgba):
    marker = Marker(ns=namespace, id=marker_id, type=kind, action=Marker.ADD, frame_locked=False)
    marker.header.frame_id = frame_id
    marker.pose.orientation.w = 1.0
    marker.scale.x, marker.scale.y, marker.scale.z = scale
    marker.color.r, marker.color.g, marker.color.b, marker.color.a = rgba
    marker.lifetime = Duration(sec=0, nanosec=int(MARKER_LIFETIME_S * 1e9))
    return marker


def _set_points(marker, xyz):
    for point, (x, y, z) in zip(marker.points, xyz.tolist()):
        point.x, point.y, point.z = x, y, z


def _deletion(marker, header_stamp):
    gone = Marker(ns=marker.ns, id=marker.id, action=Marker.DELETE)
    gone.header.frame_id, gone.header.stamp = marker.header.frame_id, header_stamp
    return gone


class PersonMarkers:
    """One person's markers, built once and updated in place (rclpy builds a Marker in about 50 us and converts
    one for publishing in about 20 us, so a person's radius spheres are grouped by size: one SPHERE_LIST per size
    RADIUS_BIN_M apart, each sphere's radius rounded up to its size, the fading per sphere in `colors`).

    Namespaces and ids (derived from the track id alone): `observed` and `label` id = track id; `forecast` id =
    track id x H + step; `radius` id = track id x RADIUS_BINS + size index (radius size index x RADIUS_BIN_M)."""

    def __init__(self, track_id, horizon, frame_id):
        self.track_id, self.horizon, self.frame_id = track_id, horizon, frame_id
        lines = len(BONES) * 2
        self.observed = _marker("observed", track_id, Marker.LINE_LIST, frame_id, (BONE_LINE_M, 0, 0), OBSERVED)
        self.observed.points = [Point() for _ in range(lines)]
        self.label = _marker("label", track_id, Marker.TEXT_VIEW_FACING, frame_id, (0, 0, LABEL_M), (1, 1, 1, 1))
        self.steps = []
        for k in range(horizon):
            step = _marker("forecast", track_id * horizon + k, Marker.LINE_LIST, frame_id, (FORECAST_LINE_M, 0, 0),
                           (*FORECAST, FORECAST_ALPHA * step_alpha(k, horizon)))
            step.points = [Point() for _ in range(lines)]
            self.steps.append(step)
        self.centers = [Point() for _ in range(horizon * JOINTS)]  # step by step, 17 joints each
        self.step_colors = [ColorRGBA(a=RADIUS_ALPHA * step_alpha(k, horizon)) for k in range(horizon)]
        self.sizes = {}  # size index -> its SPHERE_LIST
        self.shown_sizes = set()

    def _spheres(self, size):
        if size not in self.sizes:
            diameter = 2 * size * RADIUS_BIN_M
            self.sizes[size] = _marker("radius", self.track_id * RADIUS_BINS + size, Marker.SPHERE_LIST,
                                       self.frame_id, (diameter, diameter, diameter), (1, 1, 1, 1))
        return self.sizes[size]

    def update(self, person, header_stamp):
        """The markers of one present person map of a decoded forecast, stamped `header_stamp`, and DELETEs for its
        sphere sizes no longer used."""
        observed = np.asarray(person["observed"], np.float64)
        forecast = np.asarray(person["forecast"], np.float64)
        radius = np.asarray(person["radius"], np.float64)
        rgb = FORECAST if person["state"] == "tracked" else OUT_OF_DATE
        _set_points(self.observed, observed[BONES].reshape(-1, 3))
        top = observed[observed[:, 2].argmax()]
        position = self.label.pose.position
        position.x, position.y, position.z = float(top[0]), float(top[1]), float(top[2] + LABEL_ABOVE_M)
        self.label.text = f"track {person['track_id']} ({person['state']})"
        for step, pose in zip(self.steps, forecast):
            _set_points(step, pose[BONES].reshape(-1, 3))
            step.color.r, step.color.g, step.color.b = rgb
        for point, (x, y, z) in zip(self.centers, forecast.reshape(-1, 3).tolist()):
            point.x, point.y, point.z = x, y, z
        for color in self.step_colors:
            color.r, color.g, color.b = rgb
        by_size = {}
        # rounded to a millionth of a size first: a float32 radius on a size (0.1 m) is that size, not the next
        sizes = np.clip(np.ceil(np.round(radius.reshape(-1) / RADIUS_BIN_M, 6)), 1, RADIUS_BINS - 1).astype(int)
        for index, size in enumerate(sizes.tolist()):
            by_size.setdefault(size, []).append(index)
        spheres = []
        for size, indices in by_size.items():
            marker = self._spheres(size)
            marker.points = [self.centers[i] for i in indices]
            marker.colors = [self.step_colors[i // JOINTS] for i in indices]
            spheres.append(marker)
        unused = [_deletion(self.sizes[size], header_stamp) for size in self.shown_sizes - by_size.keys()]
        self.shown_sizes = set(by_size)
        markers = [self.observed, self.label, *self.steps, *spheres]
        for marker in markers:
            marker.header.stamp = header_stamp
        return markers + unused

    def deleted(self, header_stamp):
        """DELETE markers for every marker of this person shown."""
        return [_deletion(m, header_stamp) for m in [self.observed, self.label, *self.steps,
                                                      *(self.sizes[size] for size in self.shown_sizes)]]


class MarkerScene:
    """The people the markers show, across forecast messages and node sessions. `add` takes every forecast (cheap);
    `take` hands out what to publish, a MarkerArray at a time: first what is gone (a lost person's DELETEs, a
    DELETEALL when the node restarted), then one present person's markers (of its newest forecast)."""

    def __init__(self, frame_id):
        self.frame_id, self.session = frame_id, None
        self.people = {}  # track id -> PersonMarkers, every person shown
        self.waiting = {}  # track id -> (person map, header stamp, horizon): the newest of each, not yet drawn
        self.removals = []  # DELETE / DELETEALL markers not yet published

    def add(self, body):
        """Take in one decoded forecast body."""
        header_stamp = stamp(body["origin_ns"])
        if body.get("session") != self.session:
            if self.session is not None:  # the old session's people are gone with it
                clear = Marker(action=Marker.DELETEALL)
                clear.header.frame_id, clear.header.stamp = self.frame_id, header_stamp
                self.removals = [clear]
                self.people.clear()
                self.waiting.clear()
            self.session = body.get("session")
        for person in body["people"]:
            track_id = int(person["track_id"])
            if person["state"] == "lost":
                self.waiting.pop(track_id, None)
                if track_id in self.people:
                    self.removals += self.people.pop(track_id).deleted(header_stamp)
            else:
                self.waiting[track_id] = person, header_stamp, int(body["horizon"])

    def has_removals(self):
        return bool(self.removals)

    def take(self):
        """The next MarkerArray to publish, or None when nothing waits."""
        if self.removals:
            markers, self.removals = self.removals, []
            return MarkerArray(markers=markers)
        if not self.waiting:
            return None
        track_id, (person, header_stamp, horizon) = self.waiting.popitem()
        markers = self.people.get(track_id)
        if markers is None or markers.horizon != horizon:
            markers = self.people[track_id] = PersonMarkers(track_id, horizon, self.frame_id)
        return MarkerArray(markers=markers.update(person, header_stamp))
