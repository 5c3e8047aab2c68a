"""The node's configuration: config.toml, checked against SCHEMA (model/tomlconfig.py has the rules) and, for
the keys with a range, against RANGES."""

from pathlib import Path

from skelcast.model.tomlconfig import ConfigError, Key, load_toml

__all__ = ["SCHEMA", "ConfigError", "load_config"]

LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")

SCHEMA = {
    "data": {
        "h36m_root": Key(Path),
        "cmu_root": Key(Path),
    },
    "driver": {
        "kind": Key(str, ("replay", "serial", "depthai")),
        "recording": Key(Path),
        "rate": Key(float),
        "loop": Key(bool),
        "serial_port": Key(str),
        "serial_baud": Key(int),
        "serial_joint_map": Key(list, item=int),
        "depthai_model": Key(str),
        "depthai_archive": Key(Path, optional=True),
        "depthai_device_id": Key(str),
        "depthai_fps": Key(float),
        "depthai_stereo_resolution": Key(list, item=int),
        "depthai_depth_min_m": Key(float),
        "depthai_depth_max_m": Key(float),
        "depthai_detection_confidence": Key(float),
        "depthai_keypoint_confidence": Key(float),
        "depthai_camera_height_m": Key(float),
        "depthai_camera_pitch_deg": Key(float),
        "sensor_rpy_deg": Key(list, item=float),
        "sensor_xyz_m": Key(list, item=float),
    },
    "node": {
        "coast_after_s": Key(float),
        "lost_after_s": Key(float),
        "max_age_s": Key(float),
        "status_every_s": Key(float),
        "max_gap_s": Key(float),
        "min_history": Key(int),
        "radius_target_coverage": Key(float),
        "radius_learning_rate": Key(float),
    },
    "model": {
        "path": Key(Path),
        "threads": Key(int),
    },
    "publish": {
        "endpoint": Key(str),
        "udp_targets": Key(list, item=str),
    },
    "record": {
        "path": Key(str),
    },
    "logging": {
        "level": Key(str, LOG_LEVELS),
    },
}


# (section, key) -> (lowest, highest) allowed, both included.
RANGES = {
    ("node", "max_gap_s"): (0.1, 1.2),  # from the 0.1 s the track buffer interpolates across to the 1.2 s window
    ("node", "min_history"): (2, 30),  # two seen ticks give the model one velocity; 30 is the whole window
    ("node", "radius_target_coverage"): (0.5, 0.999),
    ("node", "radius_learning_rate"): (0.0, 0.5),  # 0: the model's radius unchanged
}


# The shipped config.toml, installed with the package (a link to it in a checkout).
PACKAGED_CONFIG = Path(__file__).with_name("default_config.toml")


def default_config_path():
    """./config.toml when there is one, else the packaged copy of the shipped config."""
    local = Path("config.toml")
    return local if local.is_file() else PACKAGED_CONFIG


def load_config(path=None):
    """The config at `path`, or at default_config_path() when None."""
    path = default_config_path() if path is None else path
    config = load_toml(path, SCHEMA)
    for (section, key), (lowest, highest) in RANGES.items():
        value = config.get(section, {}).get(key)
        if value is not None and not lowest <= value <= highest:
            raise ConfigError(f"{path}: [{section}] {key} must be {lowest} to {highest}, got {value!r}")
    return config
