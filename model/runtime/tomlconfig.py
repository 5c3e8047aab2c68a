"""TOML configuration files read with tomllib and checked against a schema (numpy-free, torch-free).

A schema maps section -> key -> Key. Every key is typed and required unless it has a default (a key added
after files and trained models already existed without it, whose behaviour then was the default); an
unknown, missing or mistyped key is a ConfigError naming the file and the key. A float is finite (no nan or inf: no setting means
"for ever" or "unknown"), and a list with a `length` has exactly that many items. Paths are resolved
relative to the config file's folder, so a config works from any working directory; a path written "package:<path>" is relative to
the installed skelcast packages instead (the shipped model and demo clip), so it also works in a config
copied anywhere. The node's schema is in node/config.py, the
trainer's in model/training/train.py.
"""

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

PACKAGE_PREFIX = "package:"
PACKAGE_ROOT = Path(__file__).resolve().parents[2]  # the folder holding the model, node and drivers packages


@dataclass(frozen=True)
class Key:
    kind: type  # str, int, float, bool, list, or Path (a string resolved against the config's folder)
    choices: tuple = ()
    item: type = None  # the type of a list's items
    optional: bool = False  # a Path that may be "" (read as None)
    length: int = None  # a list's exact number of items (None: any)
    default: object = None  # the value of a key the file leaves out (None: the key is required)


class ConfigError(ValueError):
    """A config file that cannot be used; the message names the file and the key."""


def _check(path, section, name, key, value):
    where = f"{path}: [{section}] {name}"
    if key.kind is list:
        if not isinstance(value, list):
            raise ConfigError(f"{where} must be a list, got {type(value).__name__} {value!r}")
        if key.length is not None and len(value) != key.length:
            raise ConfigError(f"{where} must have {key.length} items, got {len(value)}: {value!r}")
        return [_check(path, section, f"{name}[{i}]", Key(key.item, key.choices), v) for i, v in enumerate(value)]
    if key.kind is Path:
        if not isinstance(value, str):
            raise ConfigError(f"{where} must be a path string, got {type(value).__name__} {value!r}")
        if not value:
            if key.optional:
                return None
            raise ConfigError(f"{where} must not be empty")
        if value.startswith(PACKAGE_PREFIX):
            return (PACKAGE_ROOT / value.removeprefix(PACKAGE_PREFIX)).resolve()
        return (path.parent / value).resolve()
    # bool is an int in Python but never a valid int or float here; an int is a valid float.
    ok = isinstance(value, key.kind) and not (isinstance(value, bool) and key.kind is not bool)
    if key.kind is float and isinstance(value, int) and not isinstance(value, bool):
        value, ok = float(value), True
    if not ok:
        raise ConfigError(f"{where} must be {key.kind.__name__}, got {type(value).__name__} {value!r}")
    if key.kind is float and not math.isfinite(value):
        raise ConfigError(f"{where} must be a finite number, got {value!r}")
    if key.choices and value not in key.choices:
        raise ConfigError(f"{where} must be one of {list(key.choices)}, got {value!r}")
    return value


def parse_override(text):
    """"section.key=value" (value in TOML syntax, e.g. model.context="encoder") -> (section, key, value)."""
    name, sep, value = text.partition("=")
    section, dot, key = name.strip().partition(".")
    if not sep or not dot or not section or not key:
        raise ConfigError(f"override {text!r} is not section.key=value")
    try:
        return section, key, tomllib.loads(f"value = {value.strip()}")["value"]
    except tomllib.TOMLDecodeError:
        raise ConfigError(f"override {text!r}: {value.strip()!r} is not a TOML value (quote strings)") from None


def load_toml(path, schema, overrides=()):
    """{section: {key: value}} from a TOML file, validated against `schema`.

    `overrides` are (section, key, value) triples replacing keys of the file before it is checked, so an
    override obeys the same rules (an unknown key is still an error, a path is still relative to the file).
    """
    path = Path(path).resolve()
    try:
        with open(path, "rb") as f:
            raw = tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {path}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the config file: {exc}") from None
    for section, key, value in overrides:
        defaulted = key in schema.get(section, {}) and schema[section][key].default is not None
        if not isinstance(raw.get(section), dict) or (key not in raw[section] and not defaulted):
            raise ConfigError(f"{path}: override of [{section}] {key}: the file has no such key")
        raw[section][key] = value
    unknown = sorted(set(raw) - set(schema))
    if unknown:
        raise ConfigError(f"{path}: unknown section [{unknown[0]}] (known: {', '.join(schema)})")
    config = {}
    for section, keys in schema.items():
        table = raw.get(section)
        if table is None:
            raise ConfigError(f"{path}: missing section [{section}]")
        if not isinstance(table, dict):
            raise ConfigError(f"{path}: {section} must be a [section] table")
        extra = sorted(set(table) - set(keys))
        if extra:
            raise ConfigError(f"{path}: unknown key [{section}] {extra[0]} (known: {', '.join(keys)})")
        missing = [name for name, key in keys.items() if name not in table and key.default is None]
        if missing:
            raise ConfigError(f"{path}: missing key [{section}] {missing[0]}")
        config[section] = {name: _check(path, section, name, key, table.get(name, key.default))
                           for name, key in keys.items()}
    return config


def _read_default(key):
    """A key's default as a config holds it: an optional Path's "" reads as None, as in a file."""
    return None if key.kind is Path and key.optional and key.default == "" else key.default


def with_defaults(config, schema):
    """A config saved before some keys existed ({section: {key: value}}), with those keys at their defaults."""
    return {section: {**{name: _read_default(key) for name, key in keys.items() if key.default is not None},
                      **config.get(section, {})} for section, keys in schema.items()} | {
        section: values for section, values in config.items() if section not in schema}
