"""The model-node contract: the rate, window and joints every forecaster shares, and its ONNX metadata.

Training, export, evaluation and the node all take these numbers from here. An exported model file
carries them as ONNX metadata: `Contract.metadata()` writes the keys, `Contract.read()` checks them when a
file is loaded, so the writer and the checker cannot drift apart. Numpy only (no torch, no onnxruntime).

The drivers' output, `SkeletonFrame`, is defined here too: one person's canonical joints at one
capture time, the unit every driver yields and the node's track buffers take.

Two representations share the contract:
- "positions", the node's: `history` float32 [N, 30, 17, 3] canonical joints in world metres at 25 Hz in,
  `forecast` [N, 10, 17, 3] out, with per-step, per-joint error radii (`radius_m`, [10][17] metres).
- "expmap", the paper's: `history` [N, 30, 99] raw Human3.6M exp-map rows in, `forecast` [N, 25, 99] out;
  a label-conditioned model also takes `action` [N, 15] (one-hot in `action_order`).
"""

import json
from dataclasses import dataclass, field

import numpy as np

from skelcast.model.runtime.rate import FPS
from skelcast.model.runtime.skeleton import CANONICAL_JOINTS, CANONICAL_PARENTS
from skelcast.model.runtime.window_radius import WindowRadius

HISTORY = 30  # observed frames (1.2 s)
POSITIONS_HORIZON = 10  # frames the node forecasts (400 ms)
EXPMAP_HORIZON = 25  # frames the paper's model forecasts (1 s: its tables reach 1000 ms)
JOINT_NAMES = CANONICAL_JOINTS
EXPMAP_COLUMNS = 99

# The metadata value of each representation. The strings are what the shipped files carry.
REPRESENTATIONS = {
    "positions": "canonical-17 positions, metres, world frame (x forward, y left, z up)",
    "expmap": "h36m-expmap-99 (raw rows of the standard Human3.6M files)",
}
HORIZONS = {"positions": POSITIONS_HORIZON, "expmap": EXPMAP_HORIZON}
# `forecast` [N, H, ...] always; a positions model that estimates the present pose also has `present` [N, 17, 3].
OUTPUTS = ("forecast", "present")


class ModelFileError(ValueError):
    """A model file that cannot be used; the message names the file and what is wrong."""


def input_shape(representation, history=HISTORY):
    """The `history` input's shape after the batch axis."""
    return [history, len(JOINT_NAMES), 3] if representation == "positions" else [history, EXPMAP_COLUMNS]


@dataclass(frozen=True)
class Contract:
    """What a model file promises: its representation, rate, window and horizon (and, by representation,
    its joints and error radii, or its activity labels)."""

    representation: str
    horizon: int
    history: int = HISTORY
    fps: int = FPS
    radius_m: np.ndarray = field(default=None, compare=False)  # positions: (horizon, 17) float32 metres
    action_order: tuple | None = None  # expmap with labels: the activities of the one-hot `action` input
    takes_missing: bool = False  # positions: `history` may hold NaN for unseen joints and frames (metadata
    #                              "missing": "nan"; files without the key take complete windows only)
    window_radius: object = field(default=None, compare=False)  # positions: a model/runtime/window_radius.py
    #                              WindowRadius (metadata "window_radius"), or None: `radius_m` for every window

    def metadata(self):
        """The contract's ONNX metadata entries (strings)."""
        entries = {"representation": REPRESENTATIONS[self.representation], "fps": str(self.fps),
                   "history": str(self.history), "horizon": str(self.horizon)}
        if self.representation == "positions":
            entries |= {"joint_names": json.dumps(list(JOINT_NAMES)),
                        "joint_parents": json.dumps(list(CANONICAL_PARENTS)), "units": "m",
                        "radius_m": json.dumps(np.asarray(self.radius_m).round(5).tolist()),
                        "missing": "nan" if self.takes_missing else "none"}
            if self.window_radius is not None:
                entries["window_radius"] = self.window_radius.to_json()
        else:
            entries["action_order"] = json.dumps(list(self.action_order)) if self.action_order else "null"
        return entries

    @classmethod
    def read(cls, metadata, where):
        """The contract of a file's metadata (a str -> str map); ModelFileError names `where` and the key."""
        def value(key):
            if key not in metadata:
                raise ModelFileError(f"{where}: metadata lacks {key!r}")
            return metadata[key]

        def as_json(key):
            try:
                return json.loads(value(key))
            except json.JSONDecodeError as exc:
                raise ModelFileError(f"{where}: metadata {key!r} is not JSON ({exc})") from None

        known = {text: name for name, text in REPRESENTATIONS.items()}
        if value("representation") not in known:
            raise ModelFileError(f"{where}: metadata representation {metadata['representation']!r} is none of "
                                 f"{list(REPRESENTATIONS.values())}")
        representation = known[metadata["representation"]]
        for key, expected in (("fps", FPS), ("history", HISTORY)):
            if value(key) != str(expected):
                raise ModelFileError(f"{where}: metadata {key} is {metadata[key]!r}, skelcast runs {expected}")
        try:
            horizon = int(value("horizon"))
        except ValueError:
            raise ModelFileError(f"{where}: metadata horizon {metadata['horizon']!r} is not an int") from None
        if representation == "expmap":
            labels = as_json("action_order") if "action_order" in metadata else None
            return cls("expmap", horizon, action_order=tuple(labels) if labels else None)
        names = as_json("joint_names")
        if names != list(JOINT_NAMES):
            raise ModelFileError(f"{where}: joint_names {names} are not the canonical 17 {list(JOINT_NAMES)}")
        if as_json("joint_parents") != list(CANONICAL_PARENTS):
            raise ModelFileError(f"{where}: joint_parents {metadata['joint_parents']} are not the canonical "
                                 f"{list(CANONICAL_PARENTS)}")
        if value("units") != "m":
            raise ModelFileError(f"{where}: metadata units {metadata['units']!r}; positions are in metres ('m')")
        radius = as_json("radius_m")
        try:
            radius = np.asarray(radius, dtype=np.float32)
        except (TypeError, ValueError):
            raise ModelFileError(f"{where}: radius_m is not a table of numbers") from None
        if radius.shape != (horizon, len(JOINT_NAMES)) or not (np.isfinite(radius) & (radius >= 0)).all():
            raise ModelFileError(f"{where}: radius_m is {radius.shape}, expected ({horizon}, {len(JOINT_NAMES)}) "
                                 f"metres >= 0")
        if metadata.get("missing", "none") not in ("nan", "none"):
            raise ModelFileError(f"{where}: metadata missing is {metadata['missing']!r}, not 'nan' or 'none'")
        window_radius = None
        if "window_radius" in metadata:
            try:
                window_radius = WindowRadius.from_json(metadata["window_radius"], horizon, len(JOINT_NAMES))
            except (ValueError, TypeError, KeyError) as exc:
                raise ModelFileError(f"{where}: metadata window_radius is unusable ({exc})") from None
        return cls("positions", horizon, radius_m=radius, takes_missing=metadata.get("missing") == "nan",
                   window_radius=window_radius)


@dataclass
class SkeletonFrame:
    """One person's pose at one instant: what every driver yields, the node buffers and recordings store."""

    capture_time_ns: int  # epoch ns at which the sensor saw the pose (not when it arrived)
    positions: np.ndarray  # (17, 3) float32 metres, canonical joint order (JOINT_NAMES); NaN = missing joint
    confidence: np.ndarray  # (17,) float32 in [0, 1]
    track_id: int = 0
    source: str = ""
    frame_id: str = "world"  # the frame the positions are in
    extra: dict = field(default_factory=dict)  # fields a newer minor writer added; kept, not used
