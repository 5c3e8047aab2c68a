"""Typed settings read from a TOML table: a frozen dataclass whose fields are the table's keys.

A field's type says what its key holds (str, int, float, bool, Path, `Path | None` for a path that may be
written "", `tuple[float, ...]` for a list) and an `Allowed` beside it (`Annotated[float, Allowed(0.0, 1.0)]`)
which values it may take: a range, choices, a list's length, a key it must stay below. The values themselves
are written only in the config file. `schema` turns a class into the tomlconfig schema that `load_toml` checks
the types against; `build` makes the dataclass of a checked table and checks the ranges. A field whose type is
itself a settings class reads the same table, its keys prefixed by that class's `prefix` (each driver's keys
in [driver]).
"""

import dataclasses
import types
import typing
from dataclasses import dataclass
from pathlib import Path

from skelcast.model.runtime.tomlconfig import ConfigError, Key

__all__ = ["Allowed", "build", "fields_with_rules", "schema"]

@dataclass(frozen=True)
class Allowed:
    """A settings field's rules: its value (each item, for a list) from `low` to `high`, both included, or one of
    `choices`; a list of exactly `length` items; a path that may be "" (read as None); a value smaller than the
    field named `below`."""

    low: float | None = None
    high: float | None = None
    choices: tuple = ()
    length: int | None = None
    may_be_empty: bool = False
    below: str | None = None


def _is_settings(kind) -> bool:
    return isinstance(kind, type) and dataclasses.is_dataclass(kind)


def fields_with_rules(cls) -> list[tuple[str, object, Allowed]]:
    """(name, type, rules) of each field of the settings class `cls`, in order."""
    hints = typing.get_type_hints(cls, include_extras=True)
    found = []
    for f in dataclasses.fields(cls):
        kind, rules = hints[f.name], Allowed()
        if typing.get_origin(kind) is typing.Annotated:
            kind, rules = typing.get_args(kind)[0], hints[f.name].__metadata__[0]
        found.append((f.name, kind, rules))
    return found


def _key(kind, rules) -> Key:
    if typing.get_origin(kind) is tuple:
        return Key(list, rules.choices, item=typing.get_args(kind)[0], length=rules.length)
    if isinstance(kind, types.UnionType):  # `Path | None`
        kind = next(arg for arg in typing.get_args(kind) if arg is not type(None))
    return Key(kind, rules.choices, optional=rules.may_be_empty)


def schema(cls, prefix: str = "") -> dict[str, Key]:
    """{key: Key} of the table that `cls` reads, nested settings classes' keys included, in field order."""
    keys = {}
    for name, kind, rules in fields_with_rules(cls):
        if _is_settings(kind):
            keys |= schema(kind, prefix + kind.prefix)
        else:
            keys[prefix + name] = _key(kind, rules)
    return keys


def build(cls, table: dict, path: Path, section: str, prefix: str = ""):
    """The `cls` of a table that `load_toml` checked against `schema(cls)`; a value out of its range, or not
    below the key it must stay below, is a ConfigError naming `path`, [section] and the key."""
    values = {}
    for name, kind, rules in fields_with_rules(cls):
        if _is_settings(kind):
            values[name] = build(kind, table, path, section, prefix + kind.prefix)
            continue
        value = table[prefix + name]
        if rules.low is not None:
            lowest, highest = rules.low, rules.high
            items = [(f"{name}[{i}]", v) for i, v in enumerate(value)] if isinstance(value, list) else [(name, value)]
            for item_name, item in items:
                if item is not None and not lowest <= item <= highest:
                    raise ConfigError(f"{path}: [{section}] {prefix}{item_name} must be {lowest} to {highest}, "
                                      f"got {item!r}")
        values[name] = tuple(value) if isinstance(value, list) else value
    for name, _, rules in fields_with_rules(cls):
        larger = rules.below
        if larger is not None and not values[name] < values[larger]:
            raise ConfigError(f"{path}: [{section}] {prefix}{larger} ({values[larger]!r}) must be above "
                              f"[{section}] {prefix}{name} ({values[name]!r})")
    return cls(**values)
