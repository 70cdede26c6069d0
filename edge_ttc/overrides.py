"""``--set SECTION.KEY=VALUE``: the one override syntax of every command.

A command's settings are a frozen dataclass. Its dataclass-typed fields are sections (``dvs``,
``model``, ``filterbank`` ...), keyed ``SECTION.KEY``; its other fields form the command's own
section, named by the caller (``sim``, ``dataset``, ``train``, ``profile``, ``rig``,
``smoother``), so ``train.lr`` and ``model.hidden`` read alike. A bare ``KEY`` is taken for the
command's own section where no other section has that key (``lr=3e-4`` still works in
``train``); otherwise it is refused with the spellings it could mean.

Values are read from text against the field's annotation, never guessed: booleans are exactly
``true``/``false`` (or ``1``/``0``), integers are digits, numbers are finite, tuples are
comma-separated (brackets optional), strings may be quoted. Ranges are the dataclass's own
``__post_init__`` checks, whose message is prefixed with the keys that were set. Every refusal
is a ``ConfigError`` of one line that names the key and what it expects.

Stdlib only: the edge path (runtime, filterbank) imports it.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import re
import types
import typing
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from edge_ttc.errors import ConfigError

__all__ = ["Key", "apply", "help_lines", "keys", "parse", "parse_value", "split", "wants_help"]

_INT = re.compile(r"[+-]?\d+")
_BOOLS = {"true": True, "1": True, "false": False, "0": False}


@dataclass(frozen=True)
class Key:
    """One settable field: its command-line name, its path from the root, its annotation."""

    name: str  # "dvs.threshold_on", "train.lr"
    path: tuple[str, ...]  # ("dvs", "threshold_on"), ("lr",)
    type: Any


def keys(cls: type, root: str, internal: Sequence[str] = ()) -> dict[str, Key]:
    """Every key ``--set`` accepts for settings of type ``cls``, by command-line name.

    ``internal`` names top-level fields a user may not set (filled in by a loader)."""
    hints = typing.get_type_hints(cls)
    out: dict[str, Key] = {}
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        if f.name in internal:
            continue
        if dataclasses.is_dataclass(tp):
            sub = typing.get_type_hints(tp)
            for g in dataclasses.fields(tp):
                out[f"{f.name}.{g.name}"] = Key(f"{f.name}.{g.name}", (f.name, g.name),
                                                sub[g.name])
        else:
            out[f"{root}.{f.name}"] = Key(f"{root}.{f.name}", (f.name,), tp)
    return out


def split(item: str) -> tuple[str, str]:
    """``"dvs.threshold_on=0.3"`` -> ("dvs.threshold_on", "0.3")."""
    name, sep, text = item.partition("=")
    if not sep or not name.strip():
        raise ConfigError(f"--set {item!r}: expected SECTION.KEY=VALUE")
    return name.strip(), text.strip()


def wants_help(items: Iterable[str]) -> bool:
    """``--set help`` (or ``help=1``): list the keys instead of running."""
    return any(item.strip() in ("help", "help=1") for item in items)


def _resolve(name: str, table: dict[str, Key], root: str) -> Key:
    if name in table:
        return table[name]
    if "." not in name:
        same = [k for k in table if k.rpartition(".")[2] == name]
        if same == [f"{root}.{name}"]:
            return table[same[0]]  # the command's own key, spelled flat as it used to be
        if same:
            raise ConfigError(f"--set {name}: name the section: {' or '.join(same)}")
    near = difflib.get_close_matches(name, list(table), n=3, cutoff=0.8)
    hint = f" (did you mean {', '.join(near)}?)" if near else ""
    sections = sorted({k.partition(".")[0] for k in table})
    raise ConfigError(f"--set {name}: unknown key{hint}; expected SECTION.KEY with a section "
                      f"of {', '.join(sections)}")


def parse_value(tp: Any, text: str, name: str) -> Any:
    """``text`` as a value of annotation ``tp``, or a ConfigError naming ``name``."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (types.UnionType, typing.Union):
        if text.lower() in ("none", "null") and type(None) in args:
            return None
        return parse_value(next(a for a in args if a is not type(None)), text, name)
    if origin is tuple:
        return _parse_tuple(args, text, name)
    if tp is bool:
        if text.lower() not in _BOOLS:
            raise ConfigError(f"--set {name}={text}: expected true or false (or 1 or 0)")
        return _BOOLS[text.lower()]
    if tp is int:
        if not _INT.fullmatch(text):
            raise ConfigError(f"--set {name}={text}: expected an integer")
        return int(text)
    if tp is float:
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not math.isfinite(value):
            raise ConfigError(f"--set {name}={text}: expected a finite number")
        return value
    if tp is str:
        quoted = len(text) >= 2 and text[0] == text[-1] and text[0] in "\"'"
        return text[1:-1] if quoted else text
    raise ConfigError(f"--set {name}: cannot be set from the command line ({tp!r})")


def _parse_tuple(args: tuple, text: str, name: str) -> tuple:
    body = text[1:-1] if text[:1] + text[-1:] in ("[]", "()") else text
    parts = [p.strip() for p in body.split(",")] if body.strip() else []
    if len(args) == 2 and args[1] is Ellipsis:
        kinds = [args[0]] * len(parts)
    elif len(parts) != len(args):
        raise ConfigError(f"--set {name}={text}: expected {len(args)} comma-separated values")
    else:
        kinds = list(args)
    values = []
    for kind, part in zip(kinds, parts, strict=True):
        try:
            values.append(parse_value(kind, part, name))
        except ConfigError as exc:
            expected = str(exc).partition(": ")[2]
            raise ConfigError(f"--set {name}={text}: {part!r}: {expected}") from None
    return tuple(values)


def parse(items: Iterable[str], cls: type, root: str,
          internal: Sequence[str] = ()) -> dict[str, Any]:
    """``--set`` items as typed values keyed by their dotted path from the root ("lr",
    "model.hidden", "filterbank.step_us"); a later item wins over an earlier one."""
    table = keys(cls, root, internal)
    out: dict[str, Any] = {}
    for item in items:
        name, text = split(item)
        key = _resolve(name, table, root)
        out[".".join(key.path)] = parse_value(key.type, text, key.name)
    return out


def apply(cfg: Any, items: Iterable[str], root: str) -> Any:
    """A copy of the frozen dataclass ``cfg`` with ``items`` applied and checked."""
    values = parse(items, type(cfg), root)
    top: dict[str, Any] = {}
    sections: dict[str, dict[str, Any]] = {}
    for path, value in values.items():
        head, _, field = path.rpartition(".")
        (sections.setdefault(head, {}) if head else top)[field] = value
    changed = {}
    for head, kv in sections.items():
        changed[head] = _replace(getattr(cfg, head), kv, [f"{head}.{k}" for k in kv])
    return _replace(cfg, {**top, **changed}, [f"{root}.{k}" for k in top] or list(values))


def _replace(obj: Any, changes: dict[str, Any], names: list[str]) -> Any:
    try:
        return dataclasses.replace(obj, **changes)
    except ConfigError as exc:
        raise ConfigError(f"--set {', '.join(names)}: {exc}") from None


def help_lines(cfg: Any, root: str, internal: Sequence[str] = ()) -> list[str]:
    """``SECTION.KEY=VALUE`` for every key of ``cfg`` with its current value, as ``--set``
    spells it."""
    lines = []
    for key in keys(type(cfg), root, internal).values():
        value = cfg
        for part in key.path:
            value = getattr(value, part)
        lines.append(f"{key.name}={_text(value)}")
    return lines


def _text(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, tuple):
        return ",".join(_text(v) for v in value)
    return str(value)
