"""Node parameters: typed values with descriptions and validators, overridden from the command line."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum
from typing import Any


class ParameterError(ValueError):
    """A parameter value of the wrong type or one its validator rejects; the message says which."""


class ParameterType(Enum):
    """rcl_interfaces/ParameterType, by name."""

    BOOL = "bool"
    INTEGER = "integer"
    DOUBLE = "double"
    STRING = "string"
    BYTE_ARRAY = "byte array"
    BOOL_ARRAY = "bool array"
    INTEGER_ARRAY = "integer array"
    DOUBLE_ARRAY = "double array"
    STRING_ARRAY = "string array"


def type_of(value: Any) -> ParameterType:
    """The parameter type a Python value has (bool before int: True is an int in Python)."""
    if isinstance(value, bool):
        return ParameterType.BOOL
    if isinstance(value, int):
        return ParameterType.INTEGER
    if isinstance(value, float):
        return ParameterType.DOUBLE
    if isinstance(value, str):
        return ParameterType.STRING
    if isinstance(value, (bytes, bytearray)):
        return ParameterType.BYTE_ARRAY
    if isinstance(value, (list, tuple)):
        if all(isinstance(item, bool) for item in value) and value:
            return ParameterType.BOOL_ARRAY
        if all(isinstance(item, int) and not isinstance(item, bool) for item in value) and value:
            return ParameterType.INTEGER_ARRAY
        if all(isinstance(item, (int, float)) and not isinstance(item, bool) for item in value) and value:
            return ParameterType.DOUBLE_ARRAY
        if all(isinstance(item, str) for item in value):
            return ParameterType.STRING_ARRAY
    raise ParameterError(f"unsupported parameter value {value!r} ({type(value).__name__})")


def coerce(value: Any, expected: ParameterType, name: str, source: str) -> Any:
    """``value`` as the declared type; an int is accepted where a double is declared, nothing else."""
    try:
        actual = type_of(value)
    except ParameterError:
        actual = None
    if actual == expected:
        return list(value) if isinstance(value, tuple) else value
    if expected == ParameterType.DOUBLE and actual == ParameterType.INTEGER:
        return float(value)
    if expected == ParameterType.DOUBLE_ARRAY and actual in (ParameterType.INTEGER_ARRAY,):
        return [float(item) for item in value]
    if isinstance(value, (list, tuple)) and not value and expected.value.endswith("array"):
        return []
    got = actual.value if actual else type(value).__name__
    raise ParameterError(
        f"parameter {name!r}: expected a value of type {expected.value}, got {got} {value!r} (from {source})"
    )


@dataclass
class Parameter:
    """A declared parameter: name, value, type, description (rclpy's ``Parameter`` + descriptor)."""

    name: str
    value: Any
    type_: ParameterType | None = None
    description: str = ""
    read_only: bool = False
    validator: Callable[[Any], Any] | None = None

    def __post_init__(self) -> None:
        if self.type_ is None:
            self.type_ = type_of(self.value)

    def get_parameter_value(self) -> Any:
        """The value (rclpy returns a ParameterValue message here; the plain value is what is used)."""
        return self.value


INT64_MIN, INT64_MAX = -(2**63), 2**63 - 1


def check_wire_range(value: Any, name: str, source: str) -> None:
    """Refuse what rcl_interfaces/ParameterValue cannot carry (integers beyond int64) and non-finite doubles.

    A 2**70 seed killed the node at the next `ros2 param get`; NaN passes every `v > 0` style check.
    """
    items = value if isinstance(value, list) else [value]
    for item in items:
        if isinstance(item, bool):
            continue
        if isinstance(item, int) and not INT64_MIN <= item <= INT64_MAX:
            raise ParameterError(f"parameter {name!r} = {item} (from {source}) is outside int64 "
                                 f"[{INT64_MIN}, {INT64_MAX}]")
        if isinstance(item, float) and not math.isfinite(item):
            raise ParameterError(f"parameter {name!r} = {item} (from {source}) is not a finite number")


def validate(parameter: Parameter, value: Any, source: str) -> Any:
    """Type-check and validate a candidate value; return it (coerced) or raise ParameterError."""
    value = coerce(value, parameter.type_, parameter.name, source)
    check_wire_range(value, parameter.name, source)
    if parameter.validator is not None:
        verdict = parameter.validator(value)
        if verdict is False or isinstance(verdict, str):
            reason = verdict if isinstance(verdict, str) else "rejected by its validator"
            raise ParameterError(f"parameter {parameter.name!r} = {value!r} (from {source}): {reason}")
    return value
