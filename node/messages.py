"""The node's published messages, schema v1, in code: one class per kind, the fields of docs/protocol.md.

docs/protocol.md ("Forecast stream (ZeroMQ), version 1") is the schema in prose; these classes are the
same schema in code, and tests/node/test_protocol.py checks the one against the other. A field's value goes
on the wire as it is (numpy arrays as array maps, node/protocol.py), nested dataclasses as maps, and the
fields' order here is their order in the msgpack map. An optional field (`OPTIONAL`) is left out of the
map while it is None. `encode()` gives the bytes to publish, with the topic, `schema`, `version` and
`kind` that node/protocol.py adds to every message.
"""

from dataclasses import dataclass, field, fields, is_dataclass, replace
from typing import ClassVar

import numpy as np

from skelcast.model.runtime.contract import HISTORY
from skelcast.model.runtime.rate import FRAME_NS
from skelcast.model.runtime.skeleton import CANONICAL_EDGES, CANONICAL_JOINTS, CANONICAL_PARENTS
from skelcast.node.protocol import encode

FRAME_ID = "world"  # x forward, y left, z up, metres
DT_S = FRAME_NS / 1e9  # the forecast step and the input grid period
TRACK_STATES = ("tracked", "coasting", "lost")  # a person's, in a forecast message
# A live track's, in status: "warming" (a model that takes missing joints) while fewer than HISTORY of its
# window's ticks were seen.
STATUS_TRACK_STATES = ("warming", "tracked", "coasting")
# Status `input`: a frame used within the last second; everything that arrived for a second dropped; neither.
INPUT_STATES = ("flowing", "starved", "idle")
OPTIONAL = {"optional": True}  # field metadata: left out of the message while None


def wire_map(value):
    """The msgpack map of a message or one of its parts: a dataclass's fields in order (optional ones only when
    set), maps kept."""
    if is_dataclass(value) and not isinstance(value, type):
        return {f.name: wire_map(getattr(value, f.name)) for f in fields(value)
                if not (f.metadata.get("optional") and getattr(value, f.name) is None)}
    if isinstance(value, list):
        return [wire_map(v) for v in value]
    return value


class _Message:
    kind: ClassVar[str]

    def body(self):
        """The message's map, before node/protocol.py adds schema, version and kind."""
        return wire_map(self)

    def encode(self):
        """Topic + msgpack: the bytes to publish."""
        return encode(self.kind, self.body())


@dataclass(frozen=True, eq=False)
class Person:
    """One track in a `forecast` message."""

    track_id: int
    state: str  # one of TRACK_STATES
    last_seen_ns: int  # capture time of the track's newest frame
    observed: np.ndarray  # <f4 (17, 3): the pose at the origin
    confidence: np.ndarray  # <f4 (17,)
    imputed: np.ndarray  # |b1 (17,)
    forecast: np.ndarray  # <f4 (H, 17, 3) metres, step k at origin + (k + 1) dt
    radius: np.ndarray  # <f4 (H, 17) metres: the model's radius x the node's online scale of each step
    origin_ns: int  # the grid tick this forecast starts from (older than the message's while coasting)
    history_ticks: int = HISTORY  # of the window's ticks, those seen (fewer: a warm start or a hole)
    present: np.ndarray = field(default=None, metadata=OPTIONAL)  # <f4 (17, 3): the model's denoised present pose
    # <f4 (H, 17) metres: the whole-body set, (the model's radius + 0.3 m) x the whole-body scale (node/calibration.py)
    safety_radius: np.ndarray = field(default=None, metadata=OPTIONAL)

    def with_state(self, state):
        return replace(self, state=state)


@dataclass(frozen=True, kw_only=True, eq=False)
class Forecast(_Message):
    kind: ClassVar[str] = "forecast"

    origin_ns: int
    frame_id: str = FRAME_ID
    seq: int
    publish_ns: int
    session: str
    source: str
    dt_s: float = DT_S
    horizon: int
    joint_names: list = field(default_factory=lambda: list(CANONICAL_JOINTS))
    model: dict  # name, sha256 (PositionsForecaster.describe())
    people: list  # Person entries (or maps with a Person's fields)


@dataclass(frozen=True, kw_only=True, eq=False)
class Meta(_Message):
    kind: ClassVar[str] = "meta"

    joint_names: list = field(default_factory=lambda: list(CANONICAL_JOINTS))
    parents: list = field(default_factory=lambda: list(CANONICAL_PARENTS))
    edges: list = field(default_factory=lambda: [list(e) for e in CANONICAL_EDGES])
    frame_id: str = FRAME_ID
    units: str = "m"
    input_rate_hz: float = 1e9 / FRAME_NS
    horizon: int
    dt_s: float = DT_S
    model: dict
    miss_rate: float  # [safety] miss_rate: what each forecast's safety_radius is made for


@dataclass(frozen=True)
class Latency:
    """Capture of the frame that completed a forecast's window to its publication, ms, over recent forecasts."""

    p50: float
    p95: float
    p99: float
    max: float

    @classmethod
    def of(cls, latencies_ms):
        latency = np.array(latencies_ms) if len(latencies_ms) else np.zeros(1)
        return cls(*(float(np.percentile(latency, q)) for q in (50, 95, 99)), float(latency.max()))


@dataclass(frozen=True)
class RadiusCalibrationStatus:
    """The online radius scale (node/calibration.py): per forecast step, the scale and the realised coverage."""

    target_coverage: float
    scale: list  # [float] per step: published radius / model radius
    coverage: list  # [float] per step: fraction of recently scored joint-steps inside their radius (NaN: none yet)
    scored: list  # [int] per step: the joint-steps behind `coverage` (at most COVERAGE_WINDOW)


@dataclass(frozen=True)
class ExpertsStatus:
    """The published forecast's mixture (node/experts.py): per forecast step, each expert's weight and error."""

    experts: list  # [str]: model, zero_velocity, constant_velocity
    learning_rate: float  # [node] expert_learning_rate, 1/m; 0: the model's forecast is published unmixed
    weights: list  # [[float] per expert] per step, each step's summing to 1
    recent_error_m: list  # [[float] per expert] per step: mean per-joint error, averaged over the recent scoring
    published_error_m: list  # [float] per step: the same for what was published
    scored: list  # [int] per step: forecast steps scored since the start


@dataclass(frozen=True)
class WholeBodyStatus:
    """The whole-body set's scale (node/calibration.py BodyCalibration) and the scores behind it."""

    miss_rate: float  # [safety] miss_rate
    scale: float  # safety_radius / (the model's per-window radius + BODY_FLOOR_M, 0.3 m)
    scores: int  # body scores in the quantile's window: the model file's and this node's
    node_scores: int  # of those, this node's own (forecasts whose last step it scored) and a restored state's


@dataclass(frozen=True)
class InputStatus:
    """Whether the node uses what arrives (node/input_health.py)."""

    state: str  # one of INPUT_STATES
    reason: str  # while starved, what dropped the input, by status counter; "" otherwise


@dataclass(frozen=True, kw_only=True, eq=False)
class Status(_Message):
    kind: ClassVar[str] = "status"

    input_hz: float  # frames in per second since the previous status
    output_hz: float  # forecasts out per second since the previous status
    latency_ms: Latency
    tracks: dict  # state (STATUS_TRACK_STATES) -> count
    driver: object  # the driver's DriverHealth (drivers/base.py)
    input: InputStatus
    frames_in: int
    dropped_stale: int
    dropped_out_of_order: int  # frames whose capture time was not after their track's newest
    published: int
    errors: int
    rejected: dict  # reason (node/plausibility.py REASONS) -> count since the start
    radius_calibration: RadiusCalibrationStatus
    experts: ExpertsStatus
    whole_body: WholeBodyStatus
