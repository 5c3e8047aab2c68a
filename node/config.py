"""The node's settings: one frozen dataclass per table of config.toml, built once by `load_config`.

The config file is the one place where values are (every key is required); these classes are the one place
where the keys' names, types and allowed values are (model/runtime/settings.py: `Annotated[float, Allowed(...)]`;
each driver's in drivers/settings.py). `load_config` checks the file against the schema they make (types,
finite floats, list lengths: model/runtime/tomlconfig.py), then every range and order; a bad value is a
ConfigError naming the file, the table, the key, the value and what is allowed, so `skelcast run` exits with
status 2 before it publishes anything.
"""

import functools
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Annotated

from skelcast.drivers.settings import DriverSettings
from skelcast.model.runtime.settings import Allowed, build, schema
from skelcast.model.runtime.tomlconfig import ConfigError, Key, load_toml

__all__ = ["SCHEMA", "Config", "ConfigError", "Key", "NodeSettings", "SafetySettings", "load_config",
           "node_settings", "packaged_config"]

LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")


@dataclass(frozen=True)
class DataSettings:
    """[data]: the mocap and recording folders training, evaluation and the checks read (None: not set, in the
    installed copy of the packaged config)."""

    h36m_root: Path | None  # <h36m_root>/S<n>/<action>_<subaction>.txt[.gz]
    cmu_root: Path | None  # <cmu_root>/<action>/<action>_<n>.txt[.gz]
    real_root: Path | None  # one folder per depth-camera source format (model/data/real.py)


@dataclass(frozen=True)
class NodeSettings:
    """[node]: the track lifecycle, the windows, the online radius and mixture, and what input is impossible."""

    # At least one 25 Hz period: a track coasts between two frames; it coasts before it is lost.
    coast_after_s: Annotated[float, Allowed(0.04, 10.0, below="lost_after_s")]
    lost_after_s: Annotated[float, Allowed(0.04, 60.0)]
    # 0 would drop every frame: none arrives the instant it is captured.
    max_age_s: Annotated[float, Allowed(0.04, 60.0)]
    status_every_s: Annotated[float, Allowed(0.1, 3600.0)]  # at most 10 status lines a second
    # From the 0.1 s the track buffer interpolates across to the 1.2 s window.
    max_gap_s: Annotated[float, Allowed(0.1, 1.2)]
    # Two seen ticks give the model one velocity; 30 is the whole window.
    min_history: Annotated[int, Allowed(2, 30)]
    radius_target_coverage: Annotated[float, Allowed(0.5, 0.999)]
    radius_learning_rate: Annotated[float, Allowed(0.0, 0.5)]  # 0: the model's radius unchanged
    expert_learning_rate: Annotated[float, Allowed(0.0, 1000.0)]  # 0: the model's forecast unmixed
    expert_memory_s: Annotated[float, Allowed(1.0, 600.0)]
    state_path: Annotated[Path | None, Allowed(may_be_empty=True)]  # None: the sensor state is not kept
    workspace_xy_m: Annotated[float, Allowed(1.0, 1000.0)]
    workspace_z_min_m: Annotated[float, Allowed(-100.0, 100.0, below="workspace_z_max_m")]
    workspace_z_max_m: Annotated[float, Allowed(-100.0, 100.0)]
    # A brisk walk's ankle moves 5 m/s: never refuse a person.
    max_joint_speed_m_s: Annotated[float, Allowed(10.0, 1000.0)]


@dataclass(frozen=True)
class ModelSettings:
    """[model]: the ONNX forecaster and its onnxruntime intra-op threads."""

    path: Path
    threads: Annotated[int, Allowed(1, 256)]


@dataclass(frozen=True)
class PublishSettings:
    """[publish]: the ZeroMQ PUB endpoint and the "host:port" UDP copies of every message."""

    endpoint: str
    udp_targets: tuple[str, ...]


@dataclass(frozen=True)
class RecordSettings:
    """[record]: the session recording's path template ("" = off; "{start}" = the UTC start time)."""

    path: str


@dataclass(frozen=True)
class LoggingSettings:
    """[logging]: the root log level."""

    level: Annotated[str, Allowed(choices=LOG_LEVELS)]


@dataclass(frozen=True)
class SeparationSettings:
    """[separation]: the robot's ISO/TS 15066 figures (the fields of node/client/separation.py RobotStop). None
    negative; the upper ends are far beyond any collaborative robot's."""

    reaction_time_s: Annotated[float, Allowed(0.0, 2.0)]
    stopping_time_s: Annotated[float, Allowed(0.0, 5.0)]
    stopping_distance_m: Annotated[float, Allowed(0.0, 5.0)]
    robot_speed_m_s: Annotated[float, Allowed(0.0, 5.0)]
    intrusion_distance_m: Annotated[float, Allowed(0.0, 2.0)]
    sensing_uncertainty_m: Annotated[float, Allowed(0.0, 1.0)]
    robot_uncertainty_m: Annotated[float, Allowed(0.0, 1.0)]


@dataclass(frozen=True)
class Ros2Settings:
    """[ros2]: the frame_id of every message `skelcast ros2` publishes."""

    frame_id: str


@dataclass(frozen=True)
class SafetySettings:
    """[safety]: the whole-body set's miss rate."""

    # 0 has no finite set; below 1e-4 the node's window (node/calibration.py BODY_WINDOW) holds under two misses.
    miss_rate: Annotated[float, Allowed(0.0001, 0.5)]


@dataclass(frozen=True)
class Config:
    """A whole config.toml, one field per table."""

    data: DataSettings
    driver: DriverSettings
    node: NodeSettings
    model: ModelSettings
    publish: PublishSettings
    record: RecordSettings
    logging: LoggingSettings
    separation: SeparationSettings
    ros2: Ros2Settings
    safety: SafetySettings

    def tables(self) -> dict[str, dict[str, object]]:
        """{table: {key: value}} as the file writes them (each driver's keys with their prefix), lists as lists."""
        return {f.name: _table(getattr(self, f.name)) for f in fields(self)}


def _table(settings, prefix=""):
    table = {}
    for f in fields(settings):
        value = getattr(settings, f.name)
        if hasattr(value, "__dataclass_fields__"):
            table |= _table(value, prefix + value.prefix)
        else:
            table[prefix + f.name] = list(value) if isinstance(value, tuple) else value
    return table


TABLES = {f.name: f.type for f in fields(Config)}
SCHEMA = {name: schema(settings) for name, settings in TABLES.items()}

# The shipped config.toml, installed with the package (a link to it in a checkout).
PACKAGED_CONFIG = Path(__file__).with_name("default_config.toml")


def default_config_path() -> Path:
    """./config.toml when there is one, else the packaged copy of the shipped config."""
    local = Path("config.toml")
    return local if local.is_file() else PACKAGED_CONFIG


def is_installed_copy(path: str | Path) -> bool:
    """Whether `path` is the packaged config as a package installs it: a file of its own inside the package
    (in a checkout, node/default_config.toml is a link to the repository's config.toml)."""
    return Path(path).resolve() == PACKAGED_CONFIG.resolve() and not PACKAGED_CONFIG.is_symlink()


def load_config(path: str | Path | None = None) -> Config:
    """The config at `path`, or at default_config_path() when None.

    The installed copy of the packaged config sets no [data] roots (None): its relative paths would name
    folders inside the installed package, where no data is. A command that needs one then says how to set it.
    """
    path = default_config_path() if path is None else path
    raw = load_toml(path, SCHEMA)
    resolved = Path(path).resolve()
    config = Config(**{name: build(settings, raw[name], resolved, name) for name, settings in TABLES.items()})
    if is_installed_copy(path):
        config = replace(config, data=DataSettings(None, None, None))
    return config


def node_settings(node: NodeSettings | None = None, safety: SafetySettings | None = None,
                  **changes) -> tuple[NodeSettings, SafetySettings]:
    """([node], [safety]) settings, the packaged config's where None, with `changes` of their fields by name (not
    range-checked: a test or a check may step outside what a config file allows). An unknown name is a TypeError."""
    node, safety = node or packaged_config().node, safety or packaged_config().safety
    names = {f.name for f in fields(NodeSettings)}
    unknown = set(changes) - names - {f.name for f in fields(SafetySettings)}
    if unknown:
        raise TypeError(f"no such node setting: {', '.join(sorted(unknown))}")
    return (replace(node, **{k: v for k, v in changes.items() if k in names}),
            replace(safety, **{k: v for k, v in changes.items() if k not in names}))


@functools.cache
def packaged_config() -> Config:
    """The packaged config.toml's settings: the values a Node or a check starts from when it is given none."""
    return load_config(PACKAGED_CONFIG)
