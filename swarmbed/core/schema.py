"""Typed, frozen configuration from plain TOML data.

`build(cls, data, where)` turns a TOML table into the frozen dataclass `cls`, filling
defaults, and raises `ConfigError` naming the file, the dotted field and what was
expected for anything unknown or ill-typed. `to_toml(obj)` writes one back, every
field resolved, so a run folder's `scenario.toml` says exactly what ran.

Supported field types: bool, int, float (ints are accepted), str, Literal[...] of
strings, nested dataclasses, tuple[T, ...] and tuple[A, B, ...] of those, and
`T | None`.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from typing import Any, Literal, get_args, get_origin

from swarmbed.core.errors import UserError


class ConfigError(UserError, ValueError):
    """A scenario or parameter file that cannot be used: says where, which field, and what was expected."""


def _describe(tp: Any) -> str:
    origin = get_origin(tp)
    if origin is Literal:
        return " or ".join(repr(a) for a in get_args(tp))
    if origin is tuple:
        args = get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a list of {_describe(args[0])}"
        return f"a list of {len(args)} items ({', '.join(_describe(a) for a in args)})"
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_describe(a) for a in get_args(tp) if a is not type(None)) + " (or omitted)"
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return f"a table ([{tp.__name__}])"
    return {bool: "true or false", int: "an integer", float: "a number", str: "a string"}.get(tp, str(tp))


def _convert(tp: Any, value: Any, path: str, where: str) -> Any:
    def fail() -> typing.NoReturn:
        raise ConfigError(f"{where}: field '{path}' is {value!r}, expected {_describe(tp)}")

    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        present = [a for a in get_args(tp) if a is not type(None)]
        if value is None:
            return None
        return _convert(present[0], value, path, where)
    if origin is Literal:
        if value not in get_args(tp):
            fail()
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            fail()
        args = get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{path}[{i}]", where) for i, v in enumerate(value))
        if len(value) != len(args):
            fail()
        return tuple(_convert(a, v, f"{path}[{i}]", where) for i, (a, v) in enumerate(zip(args, value, strict=True)))
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, dict):
            fail()
        return build(tp, value, where, path)
    if tp is bool:
        if not isinstance(value, bool):
            fail()
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            fail()
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            fail()
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            fail()
        return value
    raise TypeError(f"unsupported config type {tp!r} at {path}")


def build(cls: type, data: dict[str, Any], where: str = "<config>", prefix: str = "") -> Any:
    """The frozen dataclass `cls` from a TOML table; defaults fill what is missing."""
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        known = ", ".join(sorted(fields))
        raise ConfigError(f"{where}: unknown field '{_join(prefix, unknown[0])}' (known fields here: {known})")
    kwargs = {}
    for name, f in fields.items():
        path = _join(prefix, name)
        if name in data:
            kwargs[name] = _convert(hints[name], data[name], path, where)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(f"{where}: field '{path}' is missing, expected {_describe(hints[name])}")
    try:
        return cls(**kwargs)
    except (ValueError, TypeError) as exc:  # __post_init__ range checks
        raise ConfigError(f"{where}: [{prefix or cls.__name__}] {exc}") from None


def _join(prefix: str, name: str) -> str:
    return f"{prefix}.{name}" if prefix else name


def to_plain(obj: Any) -> Any:
    """Dataclasses and tuples as TOML-ready dicts and lists (None fields left out)."""
    if dataclasses.is_dataclass(obj):
        return {
            f.name: to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj) if getattr(obj, f.name) is not None
        }
    if isinstance(obj, tuple | list):
        return [to_plain(v) for v in obj]
    return obj


def to_toml(obj: Any) -> str:
    """TOML text of a dataclass tree: tables for nested dataclasses, arrays of tables for tuples of them."""
    lines: list[str] = []
    _emit(to_plain(obj), [], lines)
    return "\n".join(lines).strip() + "\n"


def _is_table_array(v: Any) -> bool:
    return isinstance(v, list) and len(v) > 0 and all(isinstance(x, dict) for x in v)


def _emit(table: dict[str, Any], path: list[str], lines: list[str]) -> None:
    scalars = {k: v for k, v in table.items() if not isinstance(v, dict) and not _is_table_array(v)}
    for k, v in scalars.items():
        lines.append(f"{k} = {_value(v)}")
    for k, v in table.items():
        if isinstance(v, dict):
            lines.append("")
            lines.append(f"[{'.'.join(path + [k])}]")
            _emit(v, path + [k], lines)
        elif _is_table_array(v):
            for item in v:
                lines.append("")
                lines.append(f"[[{'.'.join(path + [k])}]]")
                _emit(item, path + [k], lines)


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} as TOML")
