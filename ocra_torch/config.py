"""Frozen configuration dataclasses, loadable from plain dicts and YAML files.

Every tunable of the library lives in one of these: the loss weights, the solver
settings, the stream retargeter. Unknown keys are errors (a typo must not be
silently ignored), and each error names the key, the dataclass and the valid keys.
Every value is checked against its field's type hint (``int``, ``float``, ``bool``, ``str``,
``Literal[...]``, ``X | None``, ``tuple[...]``, ``Mapping[K, V]``, nested dataclasses): a
bool is not an int, an int is fine for a float, and a YAML 1.1 number that PyYAML reads as
a string (``1e-10``) is fine for a float. Errors are :class:`ConfigError`, naming the key,
the expected type and the value.
"""

from __future__ import annotations

import dataclasses
import re
import types
import typing
from pathlib import Path
from typing import Any, Mapping, TypeVar

import yaml

T = TypeVar("T")


class ConfigError(ValueError, TypeError):
    """A configuration value or mapping that does not fit its dataclass (names the key).

    A ValueError (the CLI reports it as a one-line error) and, for older callers, a TypeError."""


def from_dict(cls: type[T], data: Mapping[str, Any] | None, *, where: str = "") -> T:
    """Build dataclass ``cls`` from ``data``; nested dataclass fields are built recursively."""
    if data is None:
        return cls()
    if isinstance(data, cls):
        return data
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where or cls.__name__}: expected a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields), key=str)
    if unknown:
        raise ConfigError(
            f"{where or cls.__name__}: unknown key(s) {unknown}; valid keys are {sorted(fields)}"
        )
    here = where or cls.__name__
    kwargs = {}
    for name, value in data.items():
        sub = _dataclass_type(hints[name])
        if sub is not None and value is None and _allows_none(hints[name]):
            pass
        elif sub is not None and (value is None or isinstance(value, Mapping)):
            # An empty section (``loss:`` with nothing under it) means the defaults.
            value = from_dict(sub, value, where=f"{here}.{name}")
        elif sub is not None and not isinstance(value, sub):
            raise ConfigError(f"{here}.{name}: expected a mapping of {sub.__name__} settings, got {value!r}")
        else:
            value = check_value(hints[name], value, f"{here}.{name}")
        kwargs[name] = value
    required = [f.name for f in fields.values() if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    missing = [n for n in required if n not in kwargs]
    if missing:
        raise ConfigError(f"{here}: missing required key(s) {missing}")
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (ValueError, TypeError) as exc:  # the dataclass's own checks (ranges, choices)
        raise ConfigError(f"{here}: {exc}") from None


# A number as PyYAML 1.1 leaves it a string (``1e-10``: no dot); nan / inf are spelled .nan / .inf.
_NUMBER_RE = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$")
_NO_MATCH = object()


def type_name(hint: Any) -> str:
    """How a type hint reads in an error message (``int``, ``str or None``, ``one of 'a', 'b'``)."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is type(None):
        return "None"
    if origin is typing.Literal:
        return "one of " + ", ".join(repr(a) for a in args)
    if _is_union(hint):
        return " or ".join(type_name(a) for a in args)
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a list of {type_name(args[0])}"
        return f"a list of {len(args)} values ({', '.join(type_name(a) for a in args)})"
    if origin in (dict, Mapping, typing.Mapping) or _is_mapping_origin(origin):
        k, v = args if args else (Any, Any)
        return f"a mapping of {type_name(k)} to {type_name(v)}"
    if dataclasses.is_dataclass(hint):
        return f"a mapping of {hint.__name__} settings"
    return getattr(hint, "__name__", str(hint))


def check_value(hint: Any, value: Any, where: str) -> Any:
    """``value`` checked against type hint ``hint``; lists become tuples. Raises ConfigError."""
    out = _match(hint, value, where)
    if out is _NO_MATCH:
        raise ConfigError(f"{where}: expected {type_name(hint)}, got {_describe(value)}{_hint_for(hint, value)}")
    return out


def _describe(value: Any) -> str:
    return "null" if value is None else f"{type(value).__name__} {value!r}"


def _hint_for(hint: Any, value: Any) -> str:
    if hint is str and isinstance(value, (int, float)) and not isinstance(value, bool):
        return f" (quote it for a string: '{value}')"
    return ""


def _match(hint: Any, value: Any, where: str) -> Any:
    """The checked (and frozen) value, or ``_NO_MATCH`` when ``value`` does not fit ``hint``."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is Any or hint is object:
        return _freeze(value)
    if hint is type(None):
        return None if value is None else _NO_MATCH
    if _is_union(hint):
        for arm in args:
            out = _match(arm, value, where)
            if out is not _NO_MATCH:
                return out
        return _NO_MATCH
    if origin is typing.Literal:
        return value if any(value == a and type(value) is type(a) for a in args) else _NO_MATCH
    if hint is bool:
        return value if isinstance(value, bool) else _NO_MATCH
    if hint is int:
        return value if isinstance(value, int) and not isinstance(value, bool) else _NO_MATCH
    if hint is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return value
        if isinstance(value, str) and _NUMBER_RE.match(value.strip()):
            return float(value)
        return _NO_MATCH
    if hint is str:
        return value if isinstance(value, str) else _NO_MATCH
    if origin is tuple:
        return _match_tuple(args, value, where)
    if origin in (dict, Mapping, typing.Mapping) or _is_mapping_origin(origin):
        return _match_mapping(args, value, where)
    if dataclasses.is_dataclass(hint):
        if isinstance(value, hint):
            return value
        return from_dict(hint, value, where=where) if isinstance(value, Mapping) or value is None else _NO_MATCH
    if isinstance(hint, type):
        return value if isinstance(value, hint) else _NO_MATCH
    return _freeze(value)  # a hint this checker does not know: accepted as before


def _match_tuple(args: tuple, value: Any, where: str) -> Any:
    if not isinstance(value, (list, tuple)):
        return _NO_MATCH
    if len(args) == 2 and args[1] is Ellipsis:
        return tuple(check_value(args[0], v, f"{where}[{k}]") for k, v in enumerate(value))
    if not args:
        return _freeze(value)
    if len(value) != len(args):
        raise ConfigError(f"{where}: expected {type_name(tuple[args])}, got {len(value)} value(s) {list(value)!r}")
    return tuple(check_value(a, v, f"{where}[{k}]") for k, (a, v) in enumerate(zip(args, value)))


def _match_mapping(args: tuple, value: Any, where: str) -> Any:
    if not isinstance(value, Mapping):
        return _NO_MATCH
    k_hint, v_hint = args if len(args) == 2 else (Any, Any)
    return {check_value(k_hint, k, f"{where} key"): check_value(v_hint, v, f"{where}.{k}") for k, v in value.items()}


def _is_mapping_origin(origin: Any) -> bool:
    import collections.abc

    return origin in (collections.abc.Mapping, collections.abc.MutableMapping)


def _is_union(hint: Any) -> bool:
    return isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union


def _freeze(value: Any) -> Any:
    """Lists become tuples, also inside mappings, so configs compare and hash as values."""
    if isinstance(value, list):
        return tuple(_freeze(v) for v in value)
    if isinstance(value, Mapping):
        return {k: _freeze(v) for k, v in value.items()}
    return value


def _dataclass_type(hint: Any) -> type | None:
    if dataclasses.is_dataclass(hint):
        return hint
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        for arg in typing.get_args(hint):
            if dataclasses.is_dataclass(arg):
                return arg
    return None


def _allows_none(hint: Any) -> bool:
    return _is_union(hint) and type(None) in typing.get_args(hint)


# libyaml's safe loader where PyYAML was built with it (about 10x faster; the same documents)
_SAFE_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def load_yaml(path: str | Path) -> dict[str, Any]:
    """Read a YAML mapping, with an error that names the file when it is not one."""
    path = Path(path)
    try:
        data = yaml.load(path.read_text(), Loader=_SAFE_LOADER)
    except FileNotFoundError:
        raise FileNotFoundError(f"config file not found: {path}") from None
    except yaml.YAMLError as exc:
        raise ValueError(f"{path}: not valid YAML ({exc})") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a YAML mapping at the top level")
    return data


def to_dict(obj: Any) -> dict[str, Any]:
    """Plain-dict view of a config dataclass (tuples become lists), for JSON/YAML output."""

    def conv(v: Any) -> Any:
        if dataclasses.is_dataclass(v):
            return {f.name: conv(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, (tuple, list)):
            return [conv(x) for x in v]
        if isinstance(v, Mapping):  # dict, and the read-only mappings of frozen configs
            return {k: conv(x) for k, x in v.items()}
        return v

    return conv(obj)
