"""The node's configuration: config.toml, checked against SCHEMA (model/tomlconfig.py has the rules)."""

from pathlib import Path

from model.tomlconfig import ConfigError, Key, load_toml

__all__ = ["SCHEMA", "ConfigError", "load_config"]

LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")

SCHEMA = {
    "data": {
        "h36m_root": Key(Path),
        "cmu_root": Key(Path),
    },
    "driver": {
        "kind": Key(str, ("replay",)),
        "recording": Key(Path),
        "rate": Key(float),
        "loop": Key(bool),
        "sensor_rpy_deg": Key(list, item=float),
        "sensor_xyz_m": Key(list, item=float),
    },
    "node": {
        "coast_after_s": Key(float),
        "lost_after_s": Key(float),
        "max_age_s": Key(float),
        "status_every_s": Key(float),
    },
    "model": {
        "path": Key(Path),
        "threads": Key(int),
    },
    "publish": {
        "endpoint": Key(str),
        "udp_targets": Key(list, item=str),
    },
    "logging": {
        "level": Key(str, LOG_LEVELS),
    },
}


def load_config(path):
    return load_toml(path, SCHEMA)
