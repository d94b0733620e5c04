"""The nodes' stats topics as diagnostic_msgs/DiagnosticArray: one OK status of key/value strings, stamped now.

`/curriculum/stats`, `/learner/stats` and `/sim/stats` (docs/design.md §3) all build their message here.
"""

from __future__ import annotations

import time
from typing import Any

from goid_curriculum.ros.typesys import get_type

DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"


def diagnostic_array(name: str, message: str, hardware_id: str, values: dict[str, Any]) -> Any:
    """A DiagnosticArray of one OK DiagnosticStatus; each value is given as its string (str(value))."""
    status_type = get_type("diagnostic_msgs/msg/DiagnosticStatus")
    key_value_type = get_type("diagnostic_msgs/msg/KeyValue")
    status = status_type(level=status_type.OK, name=name, message=message, hardware_id=hardware_id,
                         values=[key_value_type(key=key, value=str(value)) for key, value in values.items()])
    array = get_type(DIAGNOSTIC_ARRAY)(status=[status])
    array.header.stamp.sec, array.header.stamp.nanosec = divmod(time.time_ns(), 1_000_000_000)
    return array
