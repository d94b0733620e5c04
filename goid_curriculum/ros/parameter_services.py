"""The parameter services every rclcpp / rclpy node serves, so `ros2 param list|get|describe|dump` work.

Served under the node's name (``/learner/list_parameters`` …) with rcl_interfaces' types, as rclpy's
ParameterService does: undeclared names read as NOT_SET. Our nodes read their parameters once, when
they start, so a set request is refused with the reason and what to do instead (a
``--ros-args -p name:=value`` or a params file at start-up); the descriptors say read-only.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, Protocol

from goid_curriculum.ros.parameters import Parameter, ParameterType
from goid_curriculum.ros.typesys import get_type, register_service_definition


class ServiceHost(Protocol):
    """What the parameter services need of their node (`ros.Node` is one)."""

    def create_service(self, srv_type: Any, srv_name: str, callback: Callable[[Any, Any], Any]) -> Any: ...

    def get_fully_qualified_name(self) -> str: ...

# rcl_interfaces' .srv definitions (Jazzy), without their comments: rosbags' typestore has no services.
DEFINITIONS = {
    "ListParameters": "uint64 DEPTH_RECURSIVE=0\nstring[] prefixes\nuint64 depth\n---\nListParametersResult result\n",
    "GetParameters": "string[] names\n---\nParameterValue[] values\n",
    "GetParameterTypes": "string[] names\n---\nuint8[] types\n",
    "DescribeParameters": "string[] names\n---\nParameterDescriptor[] descriptors\n",
    "SetParameters": "Parameter[] parameters\n---\nSetParametersResult[] results\n",
    "SetParametersAtomically": "Parameter[] parameters\n---\nSetParametersResult result\n",
}
SERVICE_NAMES = {  # service name under the node -> rcl_interfaces service type
    "list_parameters": "ListParameters",
    "get_parameters": "GetParameters",
    "get_parameter_types": "GetParameterTypes",
    "describe_parameters": "DescribeParameters",
    "set_parameters": "SetParameters",
    "set_parameters_atomically": "SetParametersAtomically",
}
# rcl_interfaces/msg/ParameterType constants and the ParameterValue field of each type.
TYPE_CODES = {
    ParameterType.BOOL: (1, "bool_value"),
    ParameterType.INTEGER: (2, "integer_value"),
    ParameterType.DOUBLE: (3, "double_value"),
    ParameterType.STRING: (4, "string_value"),
    ParameterType.BYTE_ARRAY: (5, "byte_array_value"),
    ParameterType.BOOL_ARRAY: (6, "bool_array_value"),
    ParameterType.INTEGER_ARRAY: (7, "integer_array_value"),
    ParameterType.DOUBLE_ARRAY: (8, "double_array_value"),
    ParameterType.STRING_ARRAY: (9, "string_array_value"),
}
NOT_SET = 0


def service_type(base: str) -> type:
    """``rcl_interfaces/srv/<base>``, registered on first use."""
    name = f"rcl_interfaces/srv/{base}"
    try:
        return get_type(name)
    except LookupError:
        register_service_definition(name, DEFINITIONS[base])
        return get_type(name)


def parameter_value(parameter: Parameter | None) -> Any:
    """An rcl_interfaces/msg/ParameterValue of a declared parameter; NOT_SET for None."""
    message = get_type("rcl_interfaces/msg/ParameterValue")()
    if parameter is None:
        message.type = NOT_SET
        return message
    code, field = TYPE_CODES[parameter.type_]
    message.type = code
    value = parameter.value
    setattr(message, field, list(value) if isinstance(value, (list, tuple, bytes, bytearray)) else value)
    return message


def listed_names(names: list[str], prefixes: list[str], depth: int) -> tuple[list[str], list[str]]:
    """ListParameters' answer: the names under `prefixes` (all without any) within `depth` (0: any)."""
    chosen = []
    for name in sorted(names):
        if prefixes:
            under = [p for p in prefixes if name == p or name.startswith(p + ".")]
            if not under:
                continue
            rest = name[len(max(under, key=len)):].lstrip(".")
        else:
            rest = name
        if depth and rest.count(".") >= depth:
            continue
        chosen.append(name)
    return chosen, sorted({name.rsplit(".", 1)[0] for name in chosen if "." in name})


class ParameterServices:
    """The six rcl_interfaces parameter services of one node."""

    def __init__(self, node: ServiceHost, parameters: Mapping[str, Parameter]):
        self.node = node
        self.parameters = parameters  # the node's declared parameters, read live
        # Each service's handler is the method of its name.
        self.services = [node.create_service(service_type(base), f"~/{name}", getattr(self, name))
                         for name, base in SERVICE_NAMES.items()]

    def declared(self, name: str) -> Parameter | None:
        """The node's declared parameter `name`, None if it has none."""
        return self.parameters.get(name)

    def list_parameters(self, request: Any, response: Any) -> Any:
        names, prefixes = listed_names(list(self.parameters), list(request.prefixes), int(request.depth))
        response.result = get_type("rcl_interfaces/msg/ListParametersResult")(names=names, prefixes=prefixes)
        return response

    def get_parameters(self, request: Any, response: Any) -> Any:
        response.values = [parameter_value(self.declared(name)) for name in request.names]
        return response

    def get_parameter_types(self, request: Any, response: Any) -> Any:
        parameters = [self.declared(name) for name in request.names]
        response.types = [TYPE_CODES[p.type_][0] if p is not None else NOT_SET for p in parameters]
        return response

    def describe_parameters(self, request: Any, response: Any) -> Any:
        descriptor = get_type("rcl_interfaces/msg/ParameterDescriptor")
        descriptors = []
        for name in request.names:
            parameter = self.declared(name)
            if parameter is None:
                descriptors.append(descriptor(name=name, type=NOT_SET))
            else:
                descriptors.append(descriptor(
                    name=name, type=TYPE_CODES[parameter.type_][0], description=parameter.description,
                    additional_constraints="set at start-up only", read_only=True))
        response.descriptors = descriptors
        return response

    def refusal(self, name: str) -> Any:
        """Why setting `name` is refused: not declared, or read at start-up."""
        where = self.node.get_fully_qualified_name()
        if self.declared(name) is None:
            reason = f"parameter {name!r} is not declared by {where}"
        else:
            reason = (f"parameters of {where} are read once at start-up; restart it with "
                      f"--ros-args -p {name}:=<value> (or a --params-file)")
        return get_type("rcl_interfaces/msg/SetParametersResult")(successful=False, reason=reason)

    def set_parameters(self, request: Any, response: Any) -> Any:
        response.results = [self.refusal(parameter.name) for parameter in request.parameters]
        return response

    def set_parameters_atomically(self, request: Any, response: Any) -> Any:
        names = [parameter.name for parameter in request.parameters]
        response.result = self.refusal(names[0]) if names else get_type(
            "rcl_interfaces/msg/SetParametersResult")(successful=False, reason="no parameters given")
        return response
