"""The node's configuration: config.toml, checked against SCHEMA (model/tomlconfig.py has the rules)."""

from pathlib import Path

from model.tomlconfig import ConfigError, Key, load_toml

__all__ = ["SCHEMA", "ConfigError", "load_config"]

SCHEMA = {
    "data": {
        "h36m_root": Key(Path),
        "cmu_root": Key(Path),
    },
}


def load_config(path):
    return load_toml(path, SCHEMA)
