"""ROS parameters from frozen dataclasses: one field = one parameter, the default = SPEC's value.

``declare(node, Cls)`` declares every field of ``Cls`` as a parameter (dynamically typed, so
``watchdog_s: 1`` in a YAML file is accepted for a float) and returns a ``Cls`` built from
the values the node was started with (``--ros-args --params-file config/rx200.yaml``,
``-p name:=value``, or ``parameter_overrides``). A value of the wrong kind is an error
naming the parameter, the value and the expected type.
"""

from __future__ import annotations

import dataclasses
import typing
from typing import Any, TypeVar

T = TypeVar("T")


def _coerce(name: str, value: Any, kind: type) -> Any:
    try:
        if kind is bool:
            if isinstance(value, bool):
                return value
            if isinstance(value, str) and value.lower() in ("true", "false"):
                return value.lower() == "true"
            raise TypeError
        if kind is float:
            if isinstance(value, bool):
                raise TypeError
            return float(value)
        if kind is int:
            if isinstance(value, bool) or (isinstance(value, float) and not value.is_integer()):
                raise TypeError
            return int(value)
        if kind is str:
            if not isinstance(value, str):
                raise TypeError
            return value
        if typing.get_origin(kind) is tuple:
            (item,) = {a for a in typing.get_args(kind) if a is not Ellipsis}
            return tuple(_coerce(f"{name}[]", v, item) for v in list(value))
    except (TypeError, ValueError):
        pass
    else:
        raise TypeError(f"parameter {name!r}: unsupported field type {kind}")
    raise ValueError(f"parameter {name!r}: expected a {getattr(kind, '__name__', kind)}, got {value!r}")


def declare(node, cls: type[T]) -> T:
    """Declare the fields of ``cls`` on ``node`` and read them back as one ``cls`` instance."""
    from rcl_interfaces.msg import ParameterDescriptor

    hints = typing.get_type_hints(cls)
    values = {}
    for f in dataclasses.fields(cls):
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        ros_default = list(default) if isinstance(default, tuple) else default
        desc = ParameterDescriptor(description=f.metadata.get("help", ""), dynamic_typing=True)
        p = node.declare_parameter(f.name, ros_default, desc)
        value = p.value
        values[f.name] = default if value is None else _coerce(f.name, value, hints[f.name])
    return cls(**values)


def param(default: Any, help: str = "") -> Any:
    """A dataclass field with a description that shows in ``ros2 param describe``."""
    return dataclasses.field(default=default, metadata={"help": help})
