"""ROS 2 message and service types generated from definitions, never written by hand.

Definitions come from the rosbags typestore for ROS 2 Jazzy (all of common_interfaces) and from the
interface packages the application registers (``goid_curriculum.ros.interface_packages``: a package
name and its ``msg/`` / ``srv/`` folder), parsed by rosbags' ``.msg`` parser. From one
definition this module builds:

- a plain Python message class (keyword construction, a default for every field, numpy arrays for
  numeric ``T[]`` / ``T[N]`` fields),
- a fast XCDR1 codec (``cdr.py``) that turns it into the bytes ROS 2 puts on the wire,
- the Cyclone IDL class with the ROS DDS name (``pkg::msg::dds_::Type_``) that registers the topic,
- the ``ros2msg`` schema text and the RIHS01 type hash.

A bag being replayed adds its own definitions (``register_definitions``): a type whose fields differ
from the one known here (an older ``sensor_msgs/msg/Range``) becomes a variant ``pkg/msg/Type__<hash>``
with the original's DDS name and the bag's type hash, so both versions coexist in one process.
Parsing schema text and naming variants live in ``goid_curriculum.ros.definitions``, shared with the reader.
"""

from __future__ import annotations

import keyword
import threading
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.typesys import Stores, TypesysError, get_typestore
from rosbags.typesys.base import Nodetype

from goid_curriculum.ros.definitions import add_definitions, uint8_for_char
from goid_curriculum.ros.interface_packages import (
    interface_packages,
    on_interface_package,
    package_types,
    split_srv,
    srv_half,
)

# ROS primitive name -> (numpy dtype, struct format, size in bytes).
PRIMITIVES: dict[str, tuple[str, str, int]] = {
    "bool": ("?", "?", 1),
    "byte": ("u1", "B", 1),
    "char": ("u1", "B", 1),
    "int8": ("i1", "b", 1),
    "uint8": ("u1", "B", 1),
    "int16": ("<i2", "<h", 2),
    "uint16": ("<u2", "<H", 2),
    "int32": ("<i4", "<i", 4),
    "uint32": ("<u4", "<I", 4),
    "int64": ("<i8", "<q", 8),
    "uint64": ("<u8", "<Q", 8),
    "float32": ("<f4", "<f", 4),
    "float64": ("<f8", "<d", 8),
}

_lock = threading.RLock()
_typestore = None
_classes: dict[str, type] = {}


class TypeNotFound(LookupError):
    """Raised for a type name that neither Jazzy's common_interfaces nor a registered package defines."""


def typestore():
    """The process-wide rosbags typestore: ROS 2 Jazzy plus every registered interface package."""
    global _typestore
    with _lock:
        if _typestore is None:
            store = get_typestore(Stores.ROS2_JAZZY)
            for package, root in interface_packages().items():
                store.register(package_types(package, root))
            _typestore = store
            on_interface_package(_add_package)
        return _typestore


def _add_package(package: str, root: Path) -> None:
    """A package registered after the typestore was built: add its types, forget cached hashes."""
    _register(package_types(package, root))


def normalize_name(name: str) -> str:
    """``pkg/Type`` -> ``pkg/msg/Type``; ``pkg/msg/Type``, ``pkg/srv/Type`` and ``pkg/action/Type_…`` stay."""
    parts = name.strip("/").split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    if len(parts) == 3 and parts[1] in ("msg", "srv", "action"):
        return "/".join(parts)
    raise TypeNotFound(f"not a ROS type name: {name!r} (expected pkg/msg/Type, pkg/srv/Type or pkg/action/Type)")


def is_service_name(full: str, fielddefs: dict) -> bool:
    """A service (``pkg/srv/X``, or an action's ``pkg/action/X_SendGoal`` / ``X_GetResult``), not a message."""
    return full.split("/")[1] in ("srv", "action") and full not in fielddefs and f"{full}_Request" in fielddefs


def dds_type_name(name: str) -> str:
    """ROS name ``std_msgs/msg/String`` -> DDS name ``std_msgs::msg::dds_::String_`` (a variant's is its original's)."""
    full = normalize_name(name)
    package, kind, base = _variants.get(full, (full, ""))[0].split("/")
    return f"{package}::{kind}::dds_::{base}_"


def fields_of(name: str) -> list[tuple[str, tuple]]:
    """The ``(field name, (Nodetype, detail))`` list of a message type."""
    store = typestore()
    if name not in store.fielddefs:
        raise TypeNotFound(
            f"unknown ROS type {name!r}: not in ROS 2 Jazzy's typestore nor in "
            f"the registered interface packages ({', '.join(interface_packages()) or 'none'})"
        )
    return list(store.fielddefs[name][1])


def constants_of(name: str) -> list[tuple[str, str, Any]]:
    """The ``(name, primitive type, value)`` constants of a message type."""
    return list(typestore().fielddefs[name][0])


# ---------------------------------------------------------------------------------------------------
# Message classes


class Message:
    """Base of every generated message class (rclpy-like: keyword construction, attribute access)."""

    __slots__ = ()
    __msgtype__: str = ""
    _fields: tuple[str, ...] = ()

    def __repr__(self) -> str:
        inner = ", ".join(f"{name}={getattr(self, name)!r}" for name in self._fields)
        return f"{self.__msgtype__}({inner})"

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return all(_values_equal(getattr(self, n), getattr(other, n)) for n in self._fields)

    __hash__ = None  # mutable like rclpy messages

    @classmethod
    def get_fields_and_field_types(cls) -> dict[str, str]:
        """Field names and their ROS types, like rclpy's method of the same name."""
        return {name: _describe(desc) for name, desc in fields_of(cls.__msgtype__)}


def _values_equal(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.array_equal(np.asarray(a), np.asarray(b))
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_values_equal(x, y) for x, y in zip(a, b))
    return a == b


def _describe(desc: tuple) -> str:
    kind, detail = desc
    if kind == Nodetype.BASE:
        return detail[0] if not detail[1] else f"{detail[0]}<={detail[1]}"
    if kind == Nodetype.NAME:
        return detail
    inner = _describe(detail[0])
    if kind == Nodetype.ARRAY:
        return f"{inner}[{detail[1]}]"
    return f"sequence<{inner}{', ' + str(detail[1]) if detail[1] else ''}>"


def default_factory(desc: tuple):
    """A zero-argument callable making the default value of a field description."""
    kind, detail = desc
    if kind == Nodetype.BASE:
        base = detail[0]
        if base in ("string", "wstring"):
            return str
        if base == "bool":
            return bool
        if base in ("float32", "float64"):
            return float
        return int
    if kind == Nodetype.NAME:
        return lambda: message_class(detail)()
    element, length = detail
    is_numeric = element[0] == Nodetype.BASE and element[1][0] in PRIMITIVES
    if kind == Nodetype.ARRAY:
        if is_numeric:
            dtype = np.dtype(PRIMITIVES[element[1][0]][0])
            return lambda: np.zeros(length, dtype)
        make = default_factory(element)
        return lambda: [make() for _ in range(length)]
    if is_numeric:
        dtype = np.dtype(PRIMITIVES[element[1][0]][0])
        return lambda: np.zeros(0, dtype)
    return list


def message_class(name: str) -> type:
    """The generated Python class of a message type (``pkg/msg/Type``), built once per process."""
    name = normalize_name(name)
    with _lock:
        cls = _classes.get(name)
        if cls is None:
            cls = _make_message_class(name)
            _classes[name] = cls
        return cls


def plain_name(field: str) -> bool:
    """True if a field name can be written as a Python argument and attribute (not `class`, `lambda`, `self`)."""
    return field.isidentifier() and not keyword.iskeyword(field) and field != "self"


def _make_message_class(name: str) -> type:
    fields = fields_of(name)
    field_names = tuple(field for field, _ in fields)
    factories = {field: default_factory(desc) for field, desc in fields}
    if all(plain_name(field) for field in field_names):
        # Generated __init__ so construction is as cheap as a hand-written class.
        params = ", ".join(f"{field}=None" for field in field_names)
        body = "\n".join(
            f"    self.{field} = _f_{field}() if {field} is None else {field}" for field in field_names
        )
        source = f"def __init__(self, *, {params}):\n{body or '    pass'}\n"
        scope: dict[str, Any] = {f"_f_{field}": factory for field, factory in factories.items()}
        exec(source, scope)  # noqa: S102 - code generated from type definitions, not user input
        init = scope["__init__"]
    else:  # a foreign type with fields named like Python keywords: the same, without generated code
        def init(*instance, **values):  # positional-only instance: a field may be called `self`
            (this,) = instance
            unknown = sorted(set(values) - set(field_names))
            if unknown:
                raise TypeError(f"{name} has no field {unknown[0]!r}")
            for field in field_names:
                value = values.get(field)
                setattr(this, field, factories[field]() if value is None else value)
    namespace: dict[str, Any] = {
        "__slots__": field_names,
        "__init__": init,
        "__msgtype__": name,
        "_fields": field_names,
        "__module__": "goid_curriculum.ros.generated",
        "__qualname__": name.split("/")[-1],
    }
    for const_name, _const_type, value in constants_of(name):
        namespace[const_name] = value
    return type(name.split("/")[-1], (Message,), namespace)


class ServiceType:
    """Base of generated service classes: ``.Request`` and ``.Response`` message classes."""

    __srvtype__: str = ""
    Request: type = Message
    Response: type = Message


@cache
def service_class(name: str) -> type:
    """The generated class of a service type (``pkg/srv/Type``) with ``.Request`` / ``.Response``."""
    name = normalize_name(name)
    request = message_class(f"{name}_Request")
    response = message_class(f"{name}_Response")
    base = name.split("/")[-1]
    return type(base, (ServiceType,), {"__srvtype__": name, "Request": request, "Response": response})


def get_type(name: str) -> type:
    """Any ROS 2 Jazzy common_interfaces or goid_interfaces message or service class, by name."""
    full = normalize_name(name)
    fielddefs = typestore().fielddefs
    if full.split("/")[1] == "srv" and full not in fielddefs and f"{full}_Request" not in fielddefs:
        raise TypeNotFound(f"unknown ROS service type {name!r}")
    if is_service_name(full, fielddefs):
        return service_class(full)
    return message_class(full)


def type_name_of(msg_or_type: Any) -> str:
    """The ROS name of a message instance, message class or service class."""
    for attr in ("__srvtype__", "__msgtype__"):
        value = getattr(msg_or_type, attr, "")
        if value:
            return value
    if isinstance(msg_or_type, str):
        return normalize_name(msg_or_type)
    raise TypeError(f"{msg_or_type!r} is not a generated ROS message or service type")


# ---------------------------------------------------------------------------------------------------
# Schema text and type hash


def msgdef(name: str) -> str:
    """The ``ros2msg`` schema text of a message with its dependencies (rosbag2's MCAP schema)."""
    return typestore().generate_msgdef(normalize_name(name), ros_version=2)[0]


def register_service_definition(name: str, text: str) -> None:
    """Add a ``.srv`` definition (e.g. ``std_srvs/srv/Trigger``) that neither typestore holds."""
    request_text, response_text = split_srv(text)
    _register({**srv_half(request_text, f"{name}_Request"), **srv_half(response_text, f"{name}_Response")})


def register_definitions(definitions: dict, name: str) -> str:
    """Add a bag's definitions of `name` and its dependencies; return the name to ``get_type`` it by.

    `definitions` is ``goid_curriculum.ros.definitions.parse_schema``'s result. Types not known here are
    added as they are; one that differs from the known type of its name is added as a variant (see
    the module docstring). Raises rosbags' TypesysError if a definition is refused.
    """
    circle = referring_to_itself(definitions, name)
    if circle:
        raise TypesysError(f"type {circle[0]} refers to itself ({' -> '.join(circle)}), which no ROS 2 type may")
    with _lock:
        added = add_definitions(typestore(), definitions, name)
        _variants.update(added.variants)
        _extra_types.update(added.types)
        _hash_store_cache.clear()
        type_hash.cache_clear()
    return added.name


def referring_to_itself(definitions: dict, name: str) -> list[str]:
    """A chain of type names from a type of `definitions` back to itself, empty if there is none."""
    def named(desc: tuple) -> list[str]:
        kind, detail = desc
        if kind == Nodetype.NAME:
            return [detail]
        if kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):
            return named(detail[0])
        return []

    free: set[str] = set()  # types already walked without coming back to themselves

    def walk(current: str, path: list[str]) -> list[str]:
        if current in path:
            return path[path.index(current):] + [current]
        if current not in definitions or current in free:
            return []
        for _field, desc in definitions[current][1]:
            for inner in named(desc):
                found = walk(inner, path + [current])
                if found:
                    return found
        free.add(current)
        return []

    for start in [name, *sorted(definitions)]:
        found = walk(start, [])
        if found:
            return found
    return []


def _register(types: dict) -> None:
    """Add definitions to the typestore and to the hash store's extras."""
    with _lock:
        typestore().register(types)
        _extra_types.update(types)
        _hash_store_cache.clear()
        type_hash.cache_clear()


_extra_types: dict = {}
_hash_store_cache: list = []
# A bag's variant of a known type -> (the name it stands for on the wire, the bag's RIHS01 hash of it).
_variants: dict[str, tuple[str, str]] = {}


def _hash_store():
    """A private typestore for hashing, where ``char`` is ``uint8`` as rosidl makes it.

    rosidl turns a ``.msg`` ``char`` into IDL ``uint8`` before hashing; rosbags hashes it as CHAR,
    which gives wrong hashes for e.g. service_msgs/ServiceEventInfo (checked against real Jazzy
    hashes of std_srvs/srv/SetBool in tests/test_ros_serialization.py).
    """
    with _lock:
        if not _hash_store_cache:
            store = get_typestore(Stores.ROS2_JAZZY)
            types: dict = {}
            for package, root in interface_packages().items():
                types.update(package_types(package, root))
            types.update(_extra_types)
            store.register(types)
            store.fielddefs = {
                name: (consts, [(field, uint8_for_char(desc)) for field, desc in fields])
                for name, (consts, fields) in store.fielddefs.items()
            }
            _hash_store_cache.append(store)
        return _hash_store_cache[0]


@cache
def type_hash(name: str) -> str:
    """The RIHS01 type hash of a message, or of a service (request, response and event together)."""
    full = normalize_name(name)
    if full in _variants:
        return _variants[full][1]  # hashed under its original name, as rosidl hashes the bag's definition
    if full.split("/")[1] == "srv" and full not in _hash_store().fielddefs:
        return _service_type_hash(full)
    if is_service_name(full, _hash_store().fielddefs):
        return _service_type_hash(full)  # an action's SendGoal / GetResult: hashed as rosidl hashes services
    return _hash_store().hash_rihs01(full)


def _service_type_hash(name: str) -> str:
    """RIHS01 of a service: rosidl hashes the service as a type with request, response and event.

    The service description is the message ``pkg/srv/X`` with fields ``request_message``,
    ``response_message`` and ``event_message`` (``pkg/srv/X_Event``: ``service_msgs/ServiceEventInfo
    info``, ``X_Request[<=1] request``, ``X_Response[<=1] response``). rosbags hashes messages only,
    so the two synthetic types are added to the private hashing typestore.
    """
    request, response, event = (f"{name}_Request", f"{name}_Response", f"{name}_Event")
    store = _hash_store()
    with _lock:
        if request not in store.fielddefs:
            raise TypeNotFound(f"unknown ROS service type {name!r}")
        store.fielddefs[event] = (
            [],
            [
                ("info", (Nodetype.NAME, "service_msgs/msg/ServiceEventInfo")),
                ("request", (Nodetype.SEQUENCE, ((Nodetype.NAME, request), 1))),
                ("response", (Nodetype.SEQUENCE, ((Nodetype.NAME, response), 1))),
            ],
        )
        store.fielddefs[name] = (
            [],
            [
                ("request_message", (Nodetype.NAME, request)),
                ("response_message", (Nodetype.NAME, response)),
                ("event_message", (Nodetype.NAME, event)),
            ],
        )
    return store.hash_rihs01(name)
