"""Cyclone IDL classes with the ROS DDS names, generated from the same field definitions.

They only register topics (type name, keyless, XCDR1 final); samples travel as bytes from our own
codec (``cdr.py``), so the element-by-element sequence path of cyclonedds-python is never used.
"""

from __future__ import annotations

import threading
from typing import Any

from cyclonedds.idl import IdlStruct, make_idl_struct
from cyclonedds.idl import types as t
from rosbags.typesys.base import Nodetype

from goid_curriculum.ros.typesys import dds_type_name, fields_of, plain_name, type_name_of

_IDL_PRIMITIVES = {
    "bool": bool,
    "byte": t.uint8,
    "char": t.uint8,
    "int8": t.int8,
    "uint8": t.uint8,
    "int16": t.int16,
    "uint16": t.uint16,
    "int32": t.int32,
    "uint32": t.uint32,
    "int64": t.int64,
    "uint64": t.uint64,
    "float32": t.float32,
    "float64": t.float64,
}

_lock = threading.RLock()
_classes: dict[tuple[str, bool], type[IdlStruct]] = {}


def _idl_field(desc: tuple):
    kind, detail = desc
    if kind == Nodetype.BASE:
        base, bound = detail
        if base == "string":
            return t.bounded_str[bound] if bound else str
        return _IDL_PRIMITIVES[base]
    if kind == Nodetype.NAME:
        return _struct(detail, request_header=False)
    element, length = detail
    inner = _idl_field(element)
    if kind == Nodetype.ARRAY:
        return t.array[inner, length]
    return t.sequence[inner, length] if length else t.sequence[inner]


def idl_class(name: str) -> type[IdlStruct]:
    """The IDL struct of a ROS type, named ``pkg.msg.dds_.Type_`` (``pkg::msg::dds_::Type_`` on the wire).

    Service halves (``pkg/srv/X_Request``, ``X_Response``) get the 16-byte request header (``uint64
    guid``, ``int64 seq``) as their first members: Cyclone checks written bytes against the type, and
    rmw_cyclonedds's samples start so. Nested in another type (a service event's ``request``) they
    have no header, and neither has the event type itself.
    """
    is_half = name.split("/")[1] in ("srv", "action") and name.endswith(("_Request", "_Response"))
    return _struct(name, request_header=is_half)


def _struct(name: str, *, request_header: bool) -> type[IdlStruct]:
    with _lock:
        cls = _classes.get((name, request_header))
        if cls is None:
            fields = {}
            if request_header:
                fields = {"_client_guid": t.uint64, "_sequence_number": t.int64}
            # A member named like a Python keyword gets a trailing underscore (cyclonedds builds a dataclass);
            # samples travel as our own bytes, so only the registered type information sees the name.
            fields.update({field if plain_name(field) else field + "_": _idl_field(desc)
                           for field, desc in fields_of(name)})
            typename = dds_type_name(name).replace("::", ".")
            cls = make_idl_struct(typename.split(".")[-1], typename, fields)
            _classes[(name, request_header)] = cls
        return cls


def idl_instance(msg: Any, name: str | None = None) -> IdlStruct:
    """The same message as an instance of its cyclonedds-python IDL class (cyclonedds' own encoder).

    What a plain cyclonedds peer would write: `idl_instance(msg).serialize(use_version_2=True)` gives
    the PLAIN_CDR2 sample a non-ROS writer sends; tests and the fuzzer send such samples.
    """
    name = name or type_name_of(msg)

    def value(item: Any, desc: tuple) -> Any:
        kind, detail = desc
        if kind == Nodetype.NAME:
            return idl_instance(item, detail)
        if kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):
            element = detail[0]
            if element[0] == Nodetype.NAME:
                return [idl_instance(x, element[1]) for x in item]
            return [x.item() if hasattr(x, "item") else x for x in item]
        return item

    return idl_class(name)(**{field if plain_name(field) else field + "_": value(getattr(msg, field), desc)
                              for field, desc in fields_of(name)})
