"""The node's configuration: config.toml, checked against SCHEMA (model/runtime/tomlconfig.py has the rules: types,
finite floats, list lengths), then against RANGES (every number's allowed values) and BELOW (keys that must
be smaller than another). A bad value is a ConfigError naming the file, the key, the value and what is
allowed, so `skelcast run` exits with status 2 before it publishes anything."""

from pathlib import Path

from skelcast.model.runtime.tomlconfig import ConfigError, Key, load_toml

__all__ = ["SCHEMA", "ConfigError", "load_config"]

LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")

SCHEMA = {
    "data": {
        "h36m_root": Key(Path),
        "cmu_root": Key(Path),
        "real_root": Key(Path),
    },
    "driver": {
        "kind": Key(str, ("replay", "serial", "depthai")),
        "recording": Key(Path),
        "rate": Key(float),
        "loop": Key(bool),
        "serial_port": Key(str),
        "serial_baud": Key(int),
        "serial_joint_map": Key(list, item=int, length=17),
        "depthai_model": Key(str),
        "depthai_archive": Key(Path, optional=True),
        "depthai_device_id": Key(str),
        "depthai_usb_speed": Key(str, ("high", "super", "super-plus")),  # drivers/depthai_pose.py USB_SPEEDS
        "depthai_fps": Key(float),
        "depthai_stereo_resolution": Key(list, item=int, length=2),
        "depthai_ir_projector": Key(float),
        "depthai_depth_min_m": Key(float),
        "depthai_depth_max_m": Key(float),
        "depthai_detection_confidence": Key(float),
        "depthai_keypoint_confidence": Key(float),
        "depthai_keypoint_radius_px": Key(int),
        "depthai_camera_height_m": Key(float),
        "depthai_camera_pitch_deg": Key(float),
        "depthai_camera_roll_deg": Key(float),
        "sensor_rpy_deg": Key(list, item=float, length=3),
        "sensor_xyz_m": Key(list, item=float, length=3),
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
        "expert_learning_rate": Key(float),
        "expert_memory_s": Key(float),
        "state_path": Key(Path, optional=True),
        "workspace_xy_m": Key(float),
        "workspace_z_min_m": Key(float),
        "workspace_z_max_m": Key(float),
        "max_joint_speed_m_s": Key(float),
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
    "separation": {
        "reaction_time_s": Key(float),
        "stopping_time_s": Key(float),
        "stopping_distance_m": Key(float),
        "robot_speed_m_s": Key(float),
        "intrusion_distance_m": Key(float),
        "sensing_uncertainty_m": Key(float),
        "robot_uncertainty_m": Key(float),
    },
    "ros2": {
        "frame_id": Key(str),
    },
    "safety": {
        "miss_rate": Key(float),
    },
}


# (section, key) -> (lowest, highest) allowed, both included; for a list, of each item.
RANGES = {
    ("driver", "rate"): (0.0, 100.0),  # 0: as fast as frames can be read
    ("driver", "serial_baud"): (1200, 12_000_000),
    ("driver", "serial_joint_map"): (0, 63),  # a wire frame has at most 64 joints (docs/protocol.md)
    ("driver", "depthai_fps"): (1.0, 120.0),
    ("driver", "depthai_stereo_resolution"): (64, 4096),  # pixels
    ("driver", "depthai_ir_projector"): (0.0, 1.0),  # depthai's intensity: 0 off, 1 full
    ("driver", "depthai_depth_min_m"): (0.0, 50.0),
    ("driver", "depthai_depth_max_m"): (0.0, 50.0),
    ("driver", "depthai_detection_confidence"): (0.0, 1.0),
    ("driver", "depthai_keypoint_confidence"): (0.0, 1.0),
    ("driver", "depthai_keypoint_radius_px"): (1, 50),  # depth-frame pixels around the keypoint
    ("driver", "depthai_camera_height_m"): (0.0, 10.0),  # above the floor
    ("driver", "depthai_camera_pitch_deg"): (-90.0, 90.0),
    ("driver", "depthai_camera_roll_deg"): (-180.0, 180.0),
    ("driver", "sensor_rpy_deg"): (-360.0, 360.0),
    ("driver", "sensor_xyz_m"): (-1000.0, 1000.0),
    ("node", "coast_after_s"): (0.04, 10.0),  # at least one 25 Hz period: a track coasts between two frames
    ("node", "lost_after_s"): (0.04, 60.0),
    ("node", "max_age_s"): (0.04, 60.0),  # 0 would drop every frame: none arrives the instant it is captured
    ("node", "status_every_s"): (0.1, 3600.0),  # at most 10 status lines a second
    ("node", "max_gap_s"): (0.1, 1.2),  # from the 0.1 s the track buffer interpolates across to the 1.2 s window
    ("node", "min_history"): (2, 30),  # two seen ticks give the model one velocity; 30 is the whole window
    ("node", "radius_target_coverage"): (0.5, 0.999),
    ("node", "radius_learning_rate"): (0.0, 0.5),  # 0: the model's radius unchanged
    ("node", "expert_learning_rate"): (0.0, 1000.0),  # 0: the model's forecast unmixed
    ("node", "expert_memory_s"): (1.0, 600.0),
    ("node", "workspace_xy_m"): (1.0, 1000.0),
    ("node", "workspace_z_min_m"): (-100.0, 100.0),
    ("node", "workspace_z_max_m"): (-100.0, 100.0),
    ("node", "max_joint_speed_m_s"): (10.0, 1000.0),  # a brisk walk's ankle moves 5 m/s: never refuse a person
    ("model", "threads"): (1, 256),
    # ISO/TS 15066 robot figures: none negative; the upper ends are far beyond any collaborative robot's.
    ("separation", "reaction_time_s"): (0.0, 2.0),
    ("separation", "stopping_time_s"): (0.0, 5.0),
    ("separation", "stopping_distance_m"): (0.0, 5.0),
    ("separation", "robot_speed_m_s"): (0.0, 5.0),
    ("separation", "intrusion_distance_m"): (0.0, 2.0),
    ("separation", "sensing_uncertainty_m"): (0.0, 1.0),
    ("separation", "robot_uncertainty_m"): (0.0, 1.0),
    # 0 has no finite set; below 1e-4 the node's window (node/calibration.py BODY_WINDOW) holds under two misses.
    ("safety", "miss_rate"): (0.0001, 0.5),
}

# (smaller, larger): each pair of (section, key) whose first value must be below the second.
BELOW = [
    (("node", "coast_after_s"), ("node", "lost_after_s")),  # a track coasts before it is lost
    (("node", "workspace_z_min_m"), ("node", "workspace_z_max_m")),
]


# The shipped config.toml, installed with the package (a link to it in a checkout).
PACKAGED_CONFIG = Path(__file__).with_name("default_config.toml")


def default_config_path():
    """./config.toml when there is one, else the packaged copy of the shipped config."""
    local = Path("config.toml")
    return local if local.is_file() else PACKAGED_CONFIG


def is_installed_copy(path):
    """Whether `path` is the packaged config as a package installs it: a file of its own inside the package
    (in a checkout, node/default_config.toml is a link to the repository's config.toml)."""
    return Path(path).resolve() == PACKAGED_CONFIG.resolve() and not PACKAGED_CONFIG.is_symlink()


def load_config(path=None):
    """The config at `path`, or at default_config_path() when None.

    The installed copy of the packaged config sets no [data] roots (None): its relative paths would name
    folders inside the installed package, where no data is. A command that needs one then says how to set it.
    """
    path = default_config_path() if path is None else path
    config = load_toml(path, SCHEMA)
    if is_installed_copy(path):
        config["data"] = dict.fromkeys(config["data"])
    for (section, key), (lowest, highest) in RANGES.items():
        value = config.get(section, {}).get(key)
        for name, item in ([(f"{key}[{i}]", v) for i, v in enumerate(value)] if isinstance(value, list)
                           else [(key, value)]):
            if item is not None and not lowest <= item <= highest:
                raise ConfigError(f"{path}: [{section}] {name} must be {lowest} to {highest}, got {item!r}")
    for smaller, larger in BELOW:
        low, high = (config.get(section, {}).get(key) for section, key in (smaller, larger))
        if low is not None and high is not None and not low < high:
            raise ConfigError(f"{path}: [{larger[0]}] {larger[1]} ({high!r}) must be above [{smaller[0]}] "
                              f"{smaller[1]} ({low!r})")
    return config
