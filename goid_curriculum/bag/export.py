"""Turn a bag topic into table rows (CSV or JSON lines) for pandas or a spreadsheet.

A row is one point of a PointCloud2 (goal sets, labels, coverage maps: every point field a column),
one status of a DiagnosticArray (its key/values as columns), or one message of any other type with
its fields flattened to dotted column names. Every row starts with the message's log time.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Callable, Iterable, Iterator
from dataclasses import fields, is_dataclass
from typing import Any, TextIO

import numpy as np

from goid_curriculum.bag.reader import Bag, BagMessage

Row = dict[str, Any]
FORMATS = ("csv", "jsonl")

# sensor_msgs/PointField datatype codes -> numpy scalar types.
POINT_FIELD_DTYPES = {
    1: np.int8,
    2: np.uint8,
    3: np.int16,
    4: np.uint16,
    5: np.int32,
    6: np.uint32,
    7: np.float32,
    8: np.float64,
}


def stamp_ns(stamp: Any) -> int:
    """A builtin_interfaces/Time as integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def point_cloud_columns(cloud: Any) -> dict[str, np.ndarray]:
    """Every field of a PointCloud2 as one array per column (`name`, or `name_i` when count > 1).

    Reads the layout the message declares (offsets, datatypes, point_step, row_step, endianness),
    so it works for any producer, not only ours.
    """
    order = ">" if cloud.is_bigendian else "<"
    names, formats, offsets = [], [], []
    for point_field in cloud.fields:
        if point_field.datatype not in POINT_FIELD_DTYPES:
            raise ValueError(f"PointField {point_field.name} has unknown datatype {point_field.datatype}")
        base = np.dtype(POINT_FIELD_DTYPES[point_field.datatype]).newbyteorder(order)
        count = max(int(point_field.count), 1)
        for i in range(count):
            names.append(point_field.name if count == 1 else f"{point_field.name}_{i}")
            formats.append(base)
            offsets.append(int(point_field.offset) + i * base.itemsize)
    width, height = int(cloud.width), int(cloud.height)
    if not names or width * height == 0:
        return {name: np.zeros(0, dtype=fmt) for name, fmt in zip(names, formats)}
    dtype = np.dtype(
        {"names": names, "formats": formats, "offsets": offsets, "itemsize": int(cloud.point_step)}
    )
    raw = np.asarray(cloud.data, dtype=np.uint8).tobytes()
    rows = [
        np.frombuffer(raw, dtype=dtype, count=width, offset=row * int(cloud.row_step))
        for row in range(height)
    ]
    points = np.concatenate(rows)
    return {name: points[name] for name in names}


def _cloud_rows(message: Any) -> Iterator[Row]:
    columns = point_cloud_columns(message)
    count = len(next(iter(columns.values()))) if columns else 0
    header = {"stamp_ns": stamp_ns(message.header.stamp), "frame_id": message.header.frame_id}
    for index in range(count):
        row: Row = {**header, "point": index}
        row.update({name: values[index].item() for name, values in columns.items()})
        yield row


def _number_or_text(text: str) -> Any:
    """A diagnostic value as int or float when it reads as one, else the text."""
    for convert in (int, float):
        try:
            return convert(text)
        except ValueError:
            continue
    return text


def _diagnostic_rows(message: Any) -> Iterator[Row]:
    stamp = stamp_ns(message.header.stamp)
    for status in message.status:
        row: Row = {
            "stamp_ns": stamp,
            "name": status.name,
            "level": int(status.level),
            "message": status.message,
            "hardware_id": status.hardware_id,
        }
        for pair in status.values:
            row[pair.key] = _number_or_text(pair.value)
        yield row


def message_field_names(message: Any) -> list[str]:
    """The data fields of a message (rosbags lists constants as string-annotated ClassVars too)."""
    return [f.name for f in fields(message) if "ClassVar" not in str(f.type)]


def _plain(value: Any) -> Any:
    """A field value as JSON-ready data (arrays become lists)."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, list | tuple):
        return [_plain(item) for item in value]
    if is_dataclass(value):
        return {name: _plain(getattr(value, name)) for name in message_field_names(value)}
    return value


def flatten_message(message: Any, prefix: str = "") -> Row:
    """A message as `{dotted.field.name: value}`; nested messages recurse, arrays stay whole."""
    row: Row = {}
    for field_name in message_field_names(message):
        value = getattr(message, field_name)
        name = f"{prefix}{field_name}"
        if is_dataclass(value):
            row.update(flatten_message(value, prefix=f"{name}."))
        else:
            row[name] = _plain(value)
    return row


def _generic_rows(message: Any) -> Iterator[Row]:
    yield flatten_message(message)


# Per-type row makers; every other type is flattened.
ROW_MAKERS: dict[str, Callable[[Any], Iterator[Row]]] = {
    "sensor_msgs/msg/PointCloud2": _cloud_rows,
    "diagnostic_msgs/msg/DiagnosticArray": _diagnostic_rows,
}


def topic_rows(messages: Iterable[BagMessage]) -> Iterator[Row]:
    """Rows for a sequence of messages of one topic; each starts with log time and message index."""
    for index, item in enumerate(messages):
        make_rows = ROW_MAKERS.get(item.type, _generic_rows)
        for row in make_rows(item.message):
            yield {"log_time_ns": item.log_time_ns, "message_index": index, **row}


def _csv_cell(value: Any) -> Any:
    if isinstance(value, list | dict):
        return json.dumps(value)
    return value


def _json_safe(value: Any) -> Any:
    """NaN and infinities as null, since JSON has no spelling for them."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, list):
        return [_json_safe(item) for item in value]
    return value


def write_rows(rows: Iterable[Row], out: TextIO, fmt: str) -> int:
    """Write rows as CSV (header = union of all keys, first-seen order) or JSON lines; return the count."""
    if fmt not in FORMATS:
        raise ValueError(f"format {fmt!r} is unknown; use one of {', '.join(FORMATS)}")
    if fmt == "jsonl":
        count = 0
        for row in rows:
            out.write(json.dumps({key: _json_safe(value) for key, value in row.items()}) + "\n")
            count += 1
        return count
    table = list(rows)
    columns: dict[str, None] = {}
    for row in table:
        columns.update(dict.fromkeys(row))
    writer = csv.DictWriter(out, fieldnames=list(columns), lineterminator="\n")
    writer.writeheader()
    for row in table:
        writer.writerow({key: _csv_cell(value) for key, value in row.items()})
    return len(table)


def export_topic(bag: Bag, topic: str, out: TextIO, fmt: str) -> int:
    """Write every message of `topic` as rows in `fmt` (csv or jsonl); return the number of rows."""
    return write_rows(topic_rows(bag.messages([topic])), out, fmt)
