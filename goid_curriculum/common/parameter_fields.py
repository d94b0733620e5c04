"""Dataclass fields that are also ROS parameters: a default, a description and a validator.

A pure config (`CurriculumConfig`, `TRPOConfig`-like) declares its fields with `parameter(...)`; a
node's parameter dataclass is that config (plus the node's own fields), and the runtime declares
each field as a ROS parameter with its description and validator (`goid_curriculum.ros.shell`).
Nothing here imports the DDS runtime.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

Validator = Callable[[Any], "bool | str"]


def parameter(default: Any, description: str, validator: Validator | None = None) -> Any:
    """A dataclass field that is also a ROS parameter with a description and a validator."""
    return dataclasses.field(default=default, metadata={"description": description, "validator": validator})


def positive(value: float) -> bool | str:
    """Validator: > 0."""
    return value > 0 or "must be > 0"


def non_negative(value: float) -> bool | str:
    """Validator: >= 0."""
    return value >= 0 or "must be >= 0"


def probability(value: float) -> bool | str:
    """Validator: in [0, 1]."""
    return 0.0 <= value <= 1.0 or "must be in [0, 1]"


def one_of(*choices: str) -> Validator:
    """Validator: one of the given names."""
    return lambda value: value in choices or f"must be one of {', '.join(choices)}"
