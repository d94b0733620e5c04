"""Message types for bags: rosbags' ROS 2 Jazzy typestore plus the registered interface packages.

The reader decodes and the writer takes schema text and type hashes from here, so a bag's
`ros2msg` schemas and its decoded messages come from the same definitions. The packages are the
application's (`goid_curriculum.ros.interface_packages`); this module names none.

Other people's bags bring their own definitions: `parse_schema` reads a bag's `ros2msg` schema text
(service event topics included) and `add_definitions` registers it in a typestore, under a variant
name where it differs from the definition the store already has, so both can coexist.
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass, field

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.base import Nodetype
from rosbags.typesys.store import Typestore

from goid_curriculum.ros.interface_packages import (
    interface_packages,
    on_interface_package,
    package_types,
    split_srv,
    srv_half,
)


def new_typestore() -> Typestore:
    """A fresh Jazzy typestore with every registered interface package (callers may register more)."""
    store = get_typestore(Stores.ROS2_JAZZY)
    for package, root in interface_packages().items():
        store.register(package_types(package, root))
    return store


@functools.cache
def shared_typestore() -> Typestore:
    """The process-wide typestore for known types (never extended by bag contents)."""
    return new_typestore()


def known_type(msgtype: str) -> bool:
    """True if `msgtype` (e.g. `std_msgs/msg/String`) is a Jazzy or goid_interfaces type."""
    return msgtype in shared_typestore().fielddefs


def msgdef(msgtype: str) -> str:
    """The `ros2msg` schema text of a known type, with its dependencies (rosbag2's format).

    An action's messages (`pkg/action/X_FeedbackMessage`) nest types under `action/`, which rosbags'
    generator cannot name; they keep their full name (`MSG: pkg/action/X_Feedback`), which rosbags parses
    back to the same type and RIHS01 hash. rosidl's strict ros2msg parser (mcap_ros2's) refuses any
    rosidl-generated action type name (an underscore), so it cannot decode these topics.
    """
    store = shared_typestore()
    if "/action/" not in msgtype and not any("/action/" in name for name in dependencies(store, msgtype)):
        text, _ = store.generate_msgdef(msgtype, ros_version=2)
        return text
    order = [msgtype] + [name for name in dependencies(store, msgtype) if name != msgtype]
    parts = [definition_text(store, order[0])]
    parts += [f"{'=' * 80}\nMSG: {schema_name(name)}\n{definition_text(store, name)}" for name in order[1:]]
    return "".join(parts)


def schema_name(msgtype: str) -> str:
    """`pkg/msg/X` -> `pkg/X` as rosbag2 writes field types; other kinds (`pkg/action/X`) stay whole."""
    package, kind, name = msgtype.split("/")
    return f"{package}/{name}" if kind == "msg" else msgtype


def dependencies(store: Typestore, msgtype: str) -> list[str]:
    """The types `msgtype` nests, depth first in field order, each once."""
    found: list[str] = []

    def visit(name: str) -> None:
        for _field, desc in store.fielddefs[name][1]:
            inner = desc[1][0] if desc[0] in (Nodetype.ARRAY, Nodetype.SEQUENCE) else desc
            if inner[0] == Nodetype.NAME and inner[1] not in found:
                found.append(inner[1])
                visit(inner[1])

    visit(msgtype)
    return found


def definition_text(store: Typestore, msgtype: str) -> str:
    """One type's own lines of a ros2msg definition (constants, then fields), as rosbags writes them."""
    lines = [f"{typ} {name}={value}" for name, typ, value in store.fielddefs[msgtype][0]]
    for name, desc in store.fielddefs[msgtype][1]:
        if name == "structure_needs_at_least_one_member":
            continue
        suffix = ""
        if desc[0] in (Nodetype.ARRAY, Nodetype.SEQUENCE):
            (inner, count) = desc[1]
            suffix = f"[{count}]" if desc[0] == Nodetype.ARRAY else (f"[<={count}]" if count else "[]")
            desc = inner
        if desc[0] == Nodetype.BASE:
            base, limit = desc[1]
            typ = f"string<={limit}" if base == "string" and limit else base
        else:
            typ = schema_name(desc[1])
        lines.append(f"{typ}{suffix} {name}")
    return "\n".join(lines + [""])


def type_hash(msgtype: str) -> str:
    """The RIHS01 type description hash of a known type."""
    return shared_typestore().hash_rihs01(msgtype)


# A package registered after the shared store was built is seen from then on.
on_interface_package(lambda _package, _root: shared_typestore.cache_clear())


# ---------------------------------------------------------------------------------------------------
# Definitions stored in a bag (other people's types, older versions of known ones, service events)


class SchemaError(ValueError):
    """A bag's schema text that cannot be parsed; the message is one line saying which part and why."""


# rosbag2's delimiter before each dependent definition: a line of `=` then `MSG: pkg/msg/Type`.
_DELIMITER = re.compile(r"^=+[ \t]*\r?\n(MSG|SRV|IDL):[ \t]*(\S+)[^\n]*\n?", re.MULTILINE)
_SRV_SEPARATOR = re.compile(r"^---[ \t]*\r?$", re.MULTILINE)
_EVENT_TYPE = re.compile(r"^([A-Za-z][A-Za-z0-9_]*/srv/[A-Za-z][A-Za-z0-9_]*)_Event$")


def full_name(name: str) -> str:
    """`pkg/Type` -> `pkg/msg/Type`; `pkg/msg/Type` and `pkg/srv/Type` stay as they are."""
    parts = name.strip("/").split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else "/".join(parts)


def service_of_event(msgtype: str) -> str:
    """`pkg/srv/X` for a service event type `pkg/srv/X_Event`, else the empty string."""
    match = _EVENT_TYPE.match(msgtype)
    return match.group(1) if match else ""


def event_definition(service: str) -> dict:
    """The `pkg/srv/X_Event` message rosidl generates for every service (rosidl_parser's Service)."""
    return {
        f"{service}_Event": (
            [],
            [
                ("info", (Nodetype.NAME, "service_msgs/msg/ServiceEventInfo")),
                ("request", (Nodetype.SEQUENCE, ((Nodetype.NAME, f"{service}_Request"), 1))),
                ("response", (Nodetype.SEQUENCE, ((Nodetype.NAME, f"{service}_Response"), 1))),
            ],
        )
    }


def parse_schema(msgtype: str, text: str) -> dict:
    """The definitions in a `ros2msg` schema of `msgtype`: the type and every type it names.

    `text` is rosbag2's format: the type's `.msg` text, then each dependency after a line of `=` and
    `MSG: pkg/msg/Type`. A service event type (`pkg/srv/X_Event`) holds the service's `.srv` text
    instead (after `SRV: pkg/srv/X`, or bare), from which the Event type rosidl defines is built.
    Raises SchemaError.
    """
    pieces = _DELIMITER.split(text)
    sections = [("", msgtype, pieces[0])]
    sections += [(pieces[i], pieces[i + 1], pieces[i + 2]) for i in range(1, len(pieces), 3)]
    service = service_of_event(msgtype)
    definitions: dict = {}
    for kind, name, body in sections:
        if not kind and not body.strip():
            continue  # Jazzy's service schemas start with the delimiter: no bare first section
        what = f"the {kind} section {name}" if kind else f"the definition of {msgtype}"
        try:
            if kind == "SRV" or (not kind and service and _SRV_SEPARATOR.search(body)):
                srv = full_name(name) if kind else service
                request, response = split_srv(body)
                definitions.update(srv_half(request, f"{srv}_Request"))
                definitions.update(srv_half(response, f"{srv}_Response"))
            elif kind == "IDL":
                raise SchemaError(f"{what} is IDL, which this reader does not parse")
            else:
                definitions.update(get_types_from_msg(body, full_name(name)))
        except SchemaError:
            raise
        except Exception as exc:  # rosbags' parser raises several kinds for text it cannot read
            reason = " ".join(str(exc).split())  # rosbags' parse errors span several lines
            raise SchemaError(f"{what} does not parse ({type(exc).__name__}: {reason[:120]})") from None
    if service and msgtype not in definitions:
        definitions.update(event_definition(service))
    if msgtype not in definitions:
        raise SchemaError(f"it does not define {msgtype}")
    return definitions


def _names_in(desc: tuple) -> set[str]:
    """The message types a field description refers to."""
    kind, detail = desc
    if kind == Nodetype.NAME:
        return {detail}
    if kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):
        return _names_in(detail[0])
    return set()


def rename_fields(fields: list, renames: dict[str, str]) -> list:
    """`fields` with every referenced type name in `renames` replaced."""

    def rename(desc: tuple) -> tuple:
        kind, detail = desc
        if kind == Nodetype.NAME:
            return (kind, renames.get(detail, detail))
        if kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):
            return (kind, (rename(detail[0]), detail[1]))
        return desc

    return [(field, rename(desc)) for field, desc in fields]


def _same_fields(have: list, new: list) -> bool:
    """Field lists equal as rosbags' Typestore.register compares them (names case-insensitive)."""
    return [(name.lower(), desc) for name, desc in have] == [(name.lower(), desc) for name, desc in new]


def changed_types(store: Typestore, definitions: dict) -> set[str]:
    """Names in `definitions` whose fields differ from `store`'s, and every type that names one of them."""
    changed = {
        name
        for name, (_, fields) in definitions.items()
        if name in store.fielddefs and not _same_fields(store.fielddefs[name][1], fields)
    }
    # A type naming a changed type has another layout on the wire even if its own text is the same.
    grew = True
    while grew:
        grew = False
        for name, (_, fields) in definitions.items():
            if name not in changed and any(_names_in(desc) & changed for _, desc in fields):
                changed.add(name)
                grew = True
    return changed


def missing_types(store: Typestore, definitions: dict) -> list[str]:
    """Types that `definitions` name but neither define nor find in `store`, sorted."""
    named = {name for _, fields in definitions.values() for _, desc in fields for name in _names_in(desc)}
    return sorted(named - definitions.keys() - store.fielddefs.keys())


def fits(store: Typestore, definitions: dict) -> bool:
    """True if `store` already holds every one of `definitions` as it is."""
    return all(name in store.fielddefs for name in definitions) and not changed_types(store, definitions)


def uint8_for_char(desc: tuple) -> tuple:
    """A field description with `char` as `uint8`, as rosidl hashes it (rosbags hashes it as CHAR)."""
    kind, detail = desc
    if kind == Nodetype.BASE and detail[0] == "char":
        return (kind, ("uint8", detail[1]))
    if kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):
        return (kind, (uint8_for_char(detail[0]), detail[1]))
    return desc


def rihs01(fielddefs: dict, name: str) -> str:
    """The RIHS01 type hash of `name` as `fielddefs` define it and the types it names."""
    store = Typestore()
    store.fielddefs = {
        key: (consts, [(field, uint8_for_char(desc)) for field, desc in fields])
        for key, (consts, fields) in fielddefs.items()
    }
    return store.hash_rihs01(name)


@dataclass(frozen=True)
class Added:
    """What add_definitions registered in a store.

    `name` is the name the bag's type has there, `types` the definitions added, `variants` maps each
    renamed type to its original name and the RIHS01 hash rosidl gives the bag's definition of it.
    """

    name: str
    types: dict
    variants: dict[str, tuple[str, str]] = field(default_factory=dict)


def add_definitions(store: Typestore, definitions: dict, name: str) -> Added:
    """Register a bag's `definitions` of `name` and its dependencies in `store`; say what name it has there.

    A type the store lacks is added under its own name. One whose fields differ from the store's
    type of that name (an older sensor_msgs/msg/Range), or that names such a type, is added as the
    variant `pkg/msg/Type__<hash>` (12 hex digits of its RIHS01), so both definitions coexist.
    Raises TypesysError if rosbags refuses a definition.
    """
    changed = changed_types(store, definitions)
    as_recorded = {**store.fielddefs, **definitions}
    renames: dict[str, str] = {}
    variants: dict[str, tuple[str, str]] = {}
    for original in sorted(changed):
        digest = rihs01(as_recorded, original)
        renames[original] = f"{original}__{digest.removeprefix('RIHS01_')[:12]}"
        variants[renames[original]] = (original, digest)
    added = {
        renames.get(key, key): (consts, rename_fields(fields, renames))
        for key, (consts, fields) in definitions.items()
        if key in renames or key not in store.fielddefs
    }
    if added:
        store.register(added)
    return Added(renames.get(name, name), added, variants)
