"""A forecast message as a sensor_msgs/PointCloud2 (the ros2 extra): one point per person x step x joint.

The layout (POINT_LAYOUT, and SAFETY_LAYOUT where every person carries a whole-body set) is the table of
docs/protocol.md, "ROS 2 topics". A forecast whose people do not have the shapes docs/protocol.md gives raises
`MalformedForecast`; node/client/ros2_bridge.py counts and drops it.
"""

import array

import numpy as np
from builtin_interfaces.msg import Time
from sensor_msgs.msg import PointCloud2, PointField

JOINTS = 17
# The cloud's point layout, little-endian and packed (24 bytes); docs/protocol.md has the same table. A later
# field goes after these, so their offsets never move.
POINT_LAYOUT = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("radius", "<f4"), ("track_id", "<u4"), ("step", "<u2"),
                ("joint", "<u2")]
# The whole-body set: a point carries it only when the node publishes it (each person's `safety_radius`).
SAFETY_LAYOUT = POINT_LAYOUT + [("safety_radius", "<f4")]
POINT_DATATYPES = {"<f4": PointField.FLOAT32, "<u4": PointField.UINT32, "<u2": PointField.UINT16}
CLOUD_STATES = ("tracked", "coasting")  # a lost person is gone: not in the cloud


class MalformedForecast(ValueError):
    """A forecast message that decodes but whose people do not have the shapes of docs/protocol.md."""


def stamp(ns):
    """builtin_interfaces/Time of epoch ns, exact."""
    return Time(sec=int(ns) // 1_000_000_000, nanosec=int(ns) % 1_000_000_000)


def point_fields(layout):
    """The PointFields of a point layout, offsets as numpy packs them."""
    dtype = np.dtype(layout)
    return [PointField(name=name, offset=dtype.fields[name][1], datatype=POINT_DATATYPES[code], count=1)
            for name, code in layout]


_FIELDS = {tuple(layout): point_fields(layout) for layout in (POINT_LAYOUT, SAFETY_LAYOUT)}


def _array(person, key, shape):
    value = np.asarray(person[key], np.float32)  # float32 already: an exact copy
    if value.shape != shape:
        raise MalformedForecast(f"track {person.get('track_id')}: {key} of shape {value.shape}, expected {shape}")
    return value


def cloud_points(body):
    """(structured points, layout) of a decoded forecast body: its tracked and coasting people, person by person,
    each step's 17 joints together. A point's step is counted from the message's origin: a coasting person's
    forecast starts at its own, older origin, so only its steps still ahead of the message's are kept, numbered
    from it; MalformedForecast when a person's arrays or origin do not fit."""
    try:
        origin_ns, horizon, step_ns = int(body["origin_ns"]), int(body["horizon"]), round(body["dt_s"] * 1e9)
        people = [p for p in body["people"] if p["state"] in CLOUD_STATES]
    except (KeyError, TypeError, ValueError) as exc:
        raise MalformedForecast(f"forecast without a valid {exc}") from None
    layout = SAFETY_LAYOUT if people and all("safety_radius" in p for p in people) else POINT_LAYOUT
    parts = []
    try:
        for person in people:
            _array(person, "observed", (JOINTS, 3))  # the markers draw it
            forecast = _array(person, "forecast", (horizon, JOINTS, 3))
            radius = _array(person, "radius", (horizon, JOINTS))
            lag, off_grid = divmod(origin_ns - int(person["origin_ns"]), step_ns)
            if lag < 0 or off_grid:
                raise MalformedForecast(f"track {person['track_id']}: origin {person['origin_ns']} is not a grid "
                                        f"tick at or before the message's {origin_ns}")
            points = np.empty((max(horizon - lag, 0), JOINTS), np.dtype(layout))
            points["x"], points["y"], points["z"] = np.moveaxis(forecast[lag:], -1, 0)
            points["radius"] = radius[lag:]
            points["track_id"] = person["track_id"]
            points["step"] = np.arange(len(points))[:, None]
            points["joint"] = np.arange(JOINTS)
            if layout is SAFETY_LAYOUT:
                points["safety_radius"] = _array(person, "safety_radius", (horizon, JOINTS))[lag:]
            parts.append(points.reshape(-1))
    except MalformedForecast:
        raise
    except (KeyError, TypeError, ValueError, OverflowError) as exc:  # OverflowError: a negative track id
        raise MalformedForecast(f"a person without a valid {exc}") from None
    return (np.concatenate(parts) if parts else np.empty(0, np.dtype(layout))), layout


def point_cloud(body, frame_id):
    """The PointCloud2 of a decoded forecast body (cloud_points), stamped with its origin_ns."""
    points, layout = cloud_points(body)
    cloud = PointCloud2(height=1, width=len(points), fields=_FIELDS[tuple(layout)], is_bigendian=False,
                        point_step=points.dtype.itemsize, row_step=points.nbytes,
                        is_dense=bool(all(np.isfinite(points[name]).all() for name, code in layout if code == "<f4")))
    cloud.header.stamp, cloud.header.frame_id = stamp(body["origin_ns"]), frame_id
    cloud.data = array.array("B", points.tobytes())  # the array type rclpy keeps: no per-byte check
    return cloud
