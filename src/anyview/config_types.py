"""Type checks for plain dataclass configs: a mistyped ``key=value`` override names its key and
the type it expects, instead of failing deep inside training with a TypeError."""

from __future__ import annotations

import types
import typing
from dataclasses import fields

from anyview.errors import BadConfigError


def _ok(value, tp) -> bool:
    origin = typing.get_origin(tp)
    if tp is typing.Any:
        return True
    if origin in (typing.Union, types.UnionType):
        return any(_ok(value, a) for a in typing.get_args(tp))
    if tp is type(None):
        return value is None
    if tp is bool:
        return isinstance(value, bool)
    if tp is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if tp is float:  # YAML reads 1e-4 as a string without a dot; ints are fine floats
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if tp is str:
        return isinstance(value, str)
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            return False
        args = typing.get_args(tp)
        if not args:
            return True
        if origin is tuple and not (len(args) == 2 and args[1] is Ellipsis):
            return len(value) == len(args) and all(_ok(v, a) for v, a in zip(value, args))
        return all(_ok(v, args[0]) for v in value)
    if origin is dict or tp is dict:
        return isinstance(value, dict)
    return True  # nested configs and other types are checked by their own constructors


def _name(tp) -> str:
    s = str(tp).replace("typing.", "")
    return tp.__name__ if isinstance(tp, type) else s


def check_types(cls, d: dict, prefix: str = "") -> None:
    """Raise BadConfigError naming the first key of ``d`` whose value does not fit ``cls``'s field."""
    hints = typing.get_type_hints(cls)
    for f in fields(cls):
        if f.name in d and f.name in hints and not _ok(d[f.name], hints[f.name]):
            raise BadConfigError(
                f"config key {prefix}{f.name} expects {_name(hints[f.name])}, got {d[f.name]!r} ({type(d[f.name]).__name__})"
            )
