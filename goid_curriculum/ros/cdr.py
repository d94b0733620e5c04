"""XCDR1 little-endian codec for the generated message classes, with a numpy fast path.

The bytes written are exactly what rmw_cyclonedds_cpp (and rosbags' ``serialize_cdr``) produce: a
4-byte header ``00 01 00 00``, then the fields with natural alignment counted from after the header.
Numeric ``T[]`` / ``T[N]`` fields are written from and read into numpy arrays in one copy, so a 20 MB
experience batch costs milliseconds instead of the seconds an element-by-element path takes.

Reading also takes what other ROS 2 peers may send for these final types: XCDR1 big endian
(``00 00``) and PLAIN_CDR2 in either byte order (``00 07`` little, ``00 06`` big endian; XTypes 1.3
§7.4.3: 8-byte values aligned to 4, a DHEADER before every collection of non-primitive elements).
Any sample that does not decode raises SerializationError with the reason, never another error.

One encoder and one decoder function is generated per type (and wire variant) and cached.
"""

from __future__ import annotations

import struct
import threading
from typing import Any

import numpy as np
from rosbags.typesys.base import Nodetype

from goid_curriculum.ros.typesys import PRIMITIVES, fields_of, message_class, normalize_name, plain_name, type_name_of

CDR_HEADER = b"\x00\x01\x00\x00"
_PADDING = [b"\x00" * n for n in range(8)]

_lock = threading.RLock()
_encoders: dict[str, Any] = {}
_decoders: dict[tuple[str, bool, bool], Any] = {}
# Encapsulation identifier (the header's second byte) -> (big endian, XCDR2) of the variants read here.
ENCAPSULATIONS = {0x01: (False, False), 0x00: (True, False), 0x07: (False, True), 0x06: (True, True)}
ENCAPSULATION_NAMES = {0x02: "PL_CDR_BE", 0x03: "PL_CDR_LE", 0x08: "D_CDR2_BE", 0x09: "D_CDR2_LE",
                       0x0A: "PL_CDR2_BE", 0x0B: "PL_CDR2_LE"}


class SerializationError(ValueError):
    """A message value that does not fit its field (wrong array length, wrong type)."""


def as_array(value: Any, dtype: np.dtype) -> np.ndarray:
    """A 1-D contiguous little-endian numpy view/copy of a field value (list, bytes, array)."""
    if isinstance(value, (bytes, bytearray, memoryview)) and dtype.itemsize == 1:
        array = np.frombuffer(value, dtype=np.uint8).view(dtype)
    else:
        array = np.asarray(value, dtype=dtype)
    return np.ascontiguousarray(array.reshape(-1))


def _encode_string(value: str, buf: bytearray, field: str) -> None:
    if not isinstance(value, str):
        raise SerializationError(f"field {field!r}: expected str, got {type(value).__name__}")
    raw = value.encode()
    buf += _PADDING[(4 - len(buf)) % 4]
    buf += struct.pack("<I", len(raw) + 1)
    buf += raw
    buf += b"\x00"


def _encode_array(value: Any, dtype: np.dtype, buf: bytearray, length: int, field: str) -> None:
    """Write a numeric array; ``length`` > 0 is a fixed-size array (no count), 0 a sequence."""
    try:
        array = as_array(value, dtype)
    except (TypeError, ValueError) as error:
        raise SerializationError(f"field {field!r}: cannot convert to {dtype}: {error}") from None
    if length:
        if array.size != length:
            raise SerializationError(f"field {field!r}: expected {length} values, got {array.size}")
    else:
        buf += _PADDING[(4 - len(buf)) % 4]
        buf += struct.pack("<I", array.size)
        if not array.size:
            return
    buf += _PADDING[(4 - len(buf)) % dtype.itemsize]
    buf += array.data.cast("B")


def _check_length(values: Any, length: int, field: str) -> Any:
    if length and len(values) != length:
        raise SerializationError(f"field {field!r}: expected {length} elements, got {len(values)}")
    return values


def _gen_encoder(name: str):
    """Generate ``encode(msg, buf)`` for one type; ``buf`` starts with the 4-byte header."""
    lines = ["def encode(msg, buf):"]
    scope: dict[str, Any] = {
        "pack": struct.pack,
        "PAD": _PADDING,
        "enc_str": _encode_string,
        "enc_arr": _encode_array,
        "check": _check_length,
        "np": np,
        "Error": SerializationError,
    }
    for index, (field, (kind, detail)) in enumerate(fields_of(name)):
        value = f"msg.{field}" if plain_name(field) else f"getattr(msg, {field!r})"
        if kind == Nodetype.BASE:
            base = detail[0]
            if base == "string":
                lines.append(f"    enc_str({value}, buf, {field!r})")
            elif base in PRIMITIVES:
                _dtype, fmt, size = PRIMITIVES[base]
                if size > 1:
                    lines.append(f"    buf += PAD[(4 - len(buf)) % {size}]")
                lines.append("    try:")
                lines.append(f"        buf += pack({fmt!r}, {value})")
                lines.append("    except Exception as error:")
                lines.append(f"        raise Error({field!r} + ': ' + str(error)) from None")
            else:
                raise NotImplementedError(f"{name}.{field}: {base} is not supported")
        elif kind == Nodetype.NAME:
            scope[f"enc_{index}"] = encoder(detail)
            lines.append(f"    enc_{index}({value}, buf)")
        else:
            (sub_kind, sub_detail), length = detail
            if kind == Nodetype.SEQUENCE:
                length = 0
            if sub_kind == Nodetype.BASE and sub_detail[0] in PRIMITIVES:
                scope[f"dtype_{index}"] = np.dtype(PRIMITIVES[sub_detail[0]][0])
                lines.append(f"    enc_arr({value}, dtype_{index}, buf, {length}, {field!r})")
                continue
            lines.append(f"    values = check({value}, {length}, {field!r})")
            if not length:
                lines.append("    buf += PAD[(4 - len(buf)) % 4]")
                lines.append("    buf += pack('<I', len(values))")
            if sub_kind == Nodetype.BASE and sub_detail[0] == "string":
                lines.append("    for item in values:")
                lines.append(f"        enc_str(item, buf, {field!r})")
            elif sub_kind == Nodetype.NAME:
                scope[f"enc_{index}"] = encoder(sub_detail)
                lines.append("    for item in values:")
                lines.append(f"        enc_{index}(item, buf)")
            else:
                raise NotImplementedError(f"{name}.{field}: {sub_detail} elements are not supported")
    if len(lines) == 1:
        lines.append("    pass")
    exec("\n".join(lines), scope)  # noqa: S102 - generated from type definitions
    return scope["encode"]


def _gen_decoder(name: str, big_endian: bool = False, xcdr2: bool = False):
    """Generate ``decode(data, pos) -> (msg, pos)``; positions count from after the 4-byte header.

    The default is rmw_cyclonedds's XCDR1 little endian; `big_endian` and `xcdr2` give the other
    encodings a peer may use (XCDR2: alignment at most 4, a DHEADER before non-primitive collections).
    """
    cls = message_class(name)
    order = ">" if big_endian else "<"
    lines = ["def decode(data, pos):", "    msg = new(cls)"]
    scope: dict[str, Any] = {
        "new": object.__new__,
        "cls": cls,
        "unpack": struct.unpack_from,
        "frombuffer": np.frombuffer,
    }

    def align(size: int) -> int:
        return min(size, 4) if xcdr2 else size

    def fmt_of(fmt: str) -> str:
        return order + fmt.lstrip("<")

    for index, (field, (kind, detail)) in enumerate(fields_of(name)):
        target = f"msg.{field}" if plain_name(field) else "value"  # set with setattr below
        start = len(lines)
        if kind == Nodetype.BASE:
            base = detail[0]
            if base == "string":
                lines += _string_lines(target, order)
            elif base in PRIMITIVES:
                _dtype, fmt, size = PRIMITIVES[base]
                if size > 1:
                    lines.append(f"    pos += (-pos) % {align(size)}")
                lines.append(f"    {target}, = unpack({fmt_of(fmt)!r}, data, pos + 4)")
                lines.append(f"    pos += {size}")
            else:
                raise NotImplementedError(f"{name}.{field}: {base} is not supported")
        elif kind == Nodetype.NAME:
            scope[f"dec_{index}"] = decoder(detail, big_endian, xcdr2)
            lines.append(f"    {target}, pos = dec_{index}(data, pos)")
        else:
            (sub_kind, sub_detail), length = detail
            primitive = sub_kind == Nodetype.BASE and sub_detail[0] in PRIMITIVES
            if xcdr2 and not primitive:
                lines.append("    pos += (-pos) % 4 + 4")  # the DHEADER: the collection's size in bytes
            if kind == Nodetype.SEQUENCE:
                lines.append("    pos += (-pos) % 4")
                lines.append(f"    count, = unpack('{order}I', data, pos + 4)")
                lines.append("    pos += 4")
            else:
                lines.append(f"    count = {length}")
            if primitive:
                dtype = np.dtype(PRIMITIVES[sub_detail[0]][0])
                scope[f"dtype_{index}"] = dtype.newbyteorder(order) if dtype.itemsize > 1 else dtype
                scope[f"native_{index}"] = dtype
                if dtype.itemsize > 1:
                    lines.append("    if count:")
                    lines.append(f"        pos += (-pos) % {align(dtype.itemsize)}")
                lines.append(f"    {target} = frombuffer(data, dtype_{index}, count, pos + 4).astype(native_{index})")
                lines.append(f"    pos += count * {dtype.itemsize}")
            elif sub_kind == Nodetype.BASE and sub_detail[0] == "string":
                lines.append("    values = []")
                lines.append("    for _ in range(count):")
                lines += ["    " + line for line in _string_lines("item", order)]
                lines.append("        values.append(item)")
                lines.append(f"    {target} = values")
            elif sub_kind == Nodetype.NAME:
                scope[f"dec_{index}"] = decoder(sub_detail, big_endian, xcdr2)
                lines.append("    values = []")
                lines.append("    for _ in range(count):")
                lines.append(f"        item, pos = dec_{index}(data, pos)")
                lines.append("        values.append(item)")
                lines.append(f"    {target} = values")
            else:
                raise NotImplementedError(f"{name}.{field}: {sub_detail} elements are not supported")
        if not plain_name(field) and len(lines) > start:
            lines.append(f"    setattr(msg, {field!r}, value)")
    lines.append("    return msg, pos")
    exec("\n".join(lines), scope)  # noqa: S102 - generated from type definitions
    return scope["decode"]


def _string_lines(target: str, order: str = "<") -> list[str]:
    return [
        "    pos += (-pos) % 4",
        f"    size, = unpack('{order}I', data, pos + 4)",
        "    if size > len(data) - pos - 8 + 1:",
        "        raise ValueError(f'a string of {size} bytes runs past the sample\\'s end')",
        f"    {target} = bytes(data[pos + 8:pos + 7 + size]).decode() if size else ''",
        "    pos += 4 + size",
    ]


def encoder(name: str):
    """The cached generated encoder of a message type."""
    name = normalize_name(name)
    with _lock:
        function = _encoders.get(name)
        if function is None:
            function = _encoders[name] = _gen_encoder(name)
        return function


def decoder(name: str, big_endian: bool = False, xcdr2: bool = False):
    """The cached generated decoder of a message type, for one wire variant."""
    key = (normalize_name(name), big_endian, xcdr2)
    with _lock:
        function = _decoders.get(key)
        if function is None:
            function = _decoders[key] = _gen_decoder(*key)
        return function


def serialize(msg: Any, prefix: bytes = b"") -> bytes:
    """CDR bytes of a message, header included (identical to rosbags' ``serialize_cdr``).

    ``prefix`` (the 16-byte service header) goes right after the CDR header; it must be a multiple
    of 8 bytes so the body keeps its alignment.
    """
    return bytes(serialize_to_buffer(msg, prefix))


def serialize_to_buffer(msg: Any, prefix: bytes = b"") -> bytearray:
    """Like :func:`serialize` but returns the working ``bytearray``, saving a copy of big messages."""
    buf = bytearray(CDR_HEADER)
    buf += prefix
    encoder(type_name_of(msg))(msg, buf)
    return buf


def deserialize(data: bytes | memoryview, msg_type: Any, offset: int = 0) -> Any:
    """A message from CDR bytes (header included); ``offset`` skips a prefix after the header.

    XCDR1 and PLAIN_CDR2 in either byte order; SerializationError naming the reason otherwise.
    """
    data = memoryview(data)
    if len(data) < 4 or data[0] != 0 or data[1] not in ENCAPSULATIONS:
        header = bytes(data[:4]).hex(" ") or "none"
        kind = ENCAPSULATION_NAMES.get(data[1], "unknown") if len(data) >= 2 and data[0] == 0 else "unknown"
        raise SerializationError(f"encapsulation {header} ({kind}) is not XCDR1 or PLAIN_CDR2 of a final type")
    big_endian, xcdr2 = ENCAPSULATIONS[data[1]]
    try:
        msg, _pos = decoder(type_name_of(msg_type), big_endian, xcdr2)(data, offset)
    except (struct.error, ValueError, UnicodeDecodeError, IndexError, OverflowError, MemoryError) as error:
        reason = str(error).splitlines()[0] if str(error) else type(error).__name__
        raise SerializationError(f"{len(data)} bytes do not decode as {type_name_of(msg_type)}: {reason}") from None
    return msg
