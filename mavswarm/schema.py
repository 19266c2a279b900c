"""Build frozen dataclasses from plain YAML data, naming the key of every error.

Every float must be finite; each dataclass bounds its own keys (`check`, `within`) in its
`__post_init__`, where the key is defined. Error messages are short: values are cut.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from typing import Any

from mavswarm.safe_yaml import cut, short

MAX_ERROR = 300


class MissionError(ValueError):
    """A mission file that cannot be used: names the key and the offending value (cut)."""

    def __init__(self, message: str) -> None:
        super().__init__(cut(message, MAX_ERROR))


def check(cond: bool, key: str, value: object, rule: str) -> None:
    """Raise MissionError "key: rule, got value" unless `cond`."""
    if not cond:
        raise MissionError(f"{key}: {rule}, got {short(value)}")


def within(key: str, value: float | int, lo: float, hi: float, lo_open: bool = False) -> None:
    """`value` must lie in [lo, hi] ((lo, hi] if `lo_open`); NaN never does."""
    ok = (lo < value if lo_open else lo <= value) and value <= hi
    check(ok, key, value, f"must be in {'(' if lo_open else '['}{lo:g}, {hi:g}]")


def build(cls: type, data: Any, path: str) -> Any:
    """Instantiate dataclass `cls` from mapping `data`; unknown keys and wrong types raise."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise MissionError(f"{path or 'mission'}: expected a mapping, got {short(data)}")
    bad = [k for k in data if not isinstance(k, str)]
    if bad:
        raise MissionError(f"{path or 'mission'}: keys must be strings, got {short(bad[0])}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        where = f"{path}.{cut(unknown[0], 40)}" if path else cut(unknown[0], 40)
        raise MissionError(f"{where}: unknown key (allowed: {', '.join(sorted(fields))})")
    kwargs = {}
    for name, value in data.items():
        kwargs[name] = convert(hints[name], value, f"{path}.{name}" if path else name)
    try:
        return cls(**kwargs)
    except MissionError:
        raise
    except (ValueError, TypeError, ArithmeticError) as exc:
        raise MissionError(_prefixed(str(exc), path)) from None


def _prefixed(msg: str, path: str) -> str:
    """Qualify a dataclass' own 'key must ...' message with the section path."""
    head = path.rsplit(".", 1)[0] if "." in path else ""
    return f"{head}.{msg}" if head and not msg.startswith(head) else msg


def convert(tp: Any, value: Any, path: str) -> Any:
    """Check/convert one value against type hint `tp`."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return convert(arg, value, path)
            except MissionError as exc:
                errors.append(str(exc))
        raise MissionError(errors[-1] if errors else f"{path}: invalid value {short(value)}")
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise MissionError(f"{path}: expected a list, got {short(value)}")
        (item,) = typing.get_args(tp)[:1]
        return tuple(convert(item, v, f"{path}[{i}]") for i, v in enumerate(value))
    if dataclasses.is_dataclass(tp):
        return build(tp, value, path)
    return _scalar(tp, value, path)


def _scalar(tp: Any, value: Any, path: str) -> Any:
    if tp is bool:
        if isinstance(value, bool):
            return value
    elif tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif tp is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            try:
                number = float(value)
            except OverflowError:
                number = math.inf
            if not math.isfinite(number):
                raise MissionError(f"{path}: must be a finite number, got {short(value)}")
            return number
    elif tp is str:
        if isinstance(value, str):
            return value
    elif tp is dict:  # a free mapping, checked by its owner (e.g. a plug-in scheme's params)
        if isinstance(value, dict):
            return value
        raise MissionError(f"{path}: expected a mapping, got {value!r}")
    else:
        raise MissionError(f"{path}: unsupported type {tp!r}")
    raise MissionError(f"{path}: expected {tp.__name__}, got {short(value)}")
