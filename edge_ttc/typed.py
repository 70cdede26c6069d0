"""Frozen dataclasses from TOML/JSON tables: typed, unknown keys refused, one message style.

Profiles (``edge_ttc.profiles``) and training configurations (``edge_ttc.train.config``) are
both built with :func:`build`, so a wrong type or an unknown key reads the same everywhere:
``<where>: <key> must be an integer, got 1.5``.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Mapping
from typing import Any

from edge_ttc.errors import ConfigError

__all__ = ["build", "plain"]


def build(cls: type, table: Any, where: str, section: str | None = None,
          internal: tuple[str, ...] = ()):
    """``cls(**table)`` with every value checked against the field's annotation.

    ``internal`` names fields the table may not set (filled in by the loader)."""
    label = f"[{section}]" if section else "the top level"
    if not isinstance(table, Mapping):
        raise ConfigError(f"{where}: {label} must be a table, got {type(table).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for key in table:
        if key not in fields or key in internal:
            raise ConfigError(f"{where}: unknown key {key!r} in {label} "
                              f"(known: {sorted(k for k in fields if k not in internal)})")
    kwargs = {}
    for name, f in fields.items():
        if name not in table:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(f"{where}: missing key {name!r} in {label}")
            continue
        sub = f"{section}.{name}" if section else name
        kwargs[name] = _convert(hints[name], table[name], where, sub)
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def _convert(tp: Any, value: Any, where: str, key: str) -> Any:
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if dataclasses.is_dataclass(tp):
        return build(tp, value, where, key)
    if origin in (types.UnionType, typing.Union):
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _convert(inner[0], value, where, key)
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{where}: {key} must be a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, where, key) for v in value)
        if len(value) != len(args):
            raise ConfigError(f"{where}: {key} must have {len(args)} values, got {len(value)}")
        return tuple(_convert(a, v, where, key) for a, v in zip(args, value, strict=True))
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: {key} must be true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: {key} must be an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}: {key} must be a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: {key} must be a string, got {value!r}")
        return value
    raise TypeError(f"field {key} has an unsupported annotation {tp!r}")


def plain(value: Any) -> Any:
    """A dataclass as JSON/TOML-ready dicts and lists."""
    if dataclasses.is_dataclass(value):
        return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, tuple):
        return [plain(v) for v in value]
    return value
