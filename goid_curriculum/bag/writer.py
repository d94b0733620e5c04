"""Write rosbag2 bag directories: `<name>_0.mcap` plus `metadata.yaml` version 9.

The MCAP file is what `ros2 bag record -s mcap` writes on Jazzy: profile `ros2`, one `ros2msg` schema
per type (with its dependencies), one `cdr` channel per topic carrying `offered_qos_profiles` and
`topic_type_hash`, zstd chunks, Statistics and a summary. Chunks are closed by size and by time, so a
recorder killed with SIGKILL leaves a file readable up to its last flushed chunk.

Like rosbag2's SequentialWriter + MCAP storage plugin, the file holds a Metadata record named
`rosbag2` whose `serialized_metadata` is the bare BagMetadata YAML (`version: 9`, `storage_identifier`,
... as rosbag2_storage/yaml.hpp encodes it; no `rosbag2_bagfile_information:` wrapper, which only
metadata.yaml has): one written when the file is opened (no messages yet) and one at close with the
same content as metadata.yaml. Jazzy's `ros2 bag play` / `ros2 bag info x.mcap` decode the last one.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import yaml
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

from goid_curriculum.bag.qos import DEFAULT_QOS, TopicQos, dump_qos_profiles, qos_to_dict
from goid_curriculum.ros import definitions

METADATA_VERSION = 9
ROS_DISTRO = "jazzy"
LIBRARY = "goid_curriculum.bag"
COMPRESSIONS = {"zstd": CompressionType.ZSTD, "none": CompressionType.NONE}


class BagWriteError(Exception):
    """A bag cannot be written as asked (exists already, unknown type, closed)."""


@dataclass
class _Topic:
    """What the writer tracks per topic, for metadata.yaml."""

    name: str
    msgtype: str
    channel_id: int
    qos: list[TopicQos]
    type_hash: str
    serialization_format: str
    message_count: int = 0


@dataclass
class _Times:
    """First and last log time written, in ns."""

    start_ns: int | None = None
    end_ns: int | None = None

    def add(self, log_time_ns: int) -> None:
        """Widen the span to include one log time."""
        self.start_ns = log_time_ns if self.start_ns is None else min(self.start_ns, log_time_ns)
        self.end_ns = log_time_ns if self.end_ns is None else max(self.end_ns, log_time_ns)


class BagWriter:
    """A rosbag2 bag directory being written; use as a context manager.

    `add_topic` declares a topic (type, offered QoS), `write` appends one serialized message with
    explicit nanosecond times: log time = when it was received, publish time = its source timestamp.
    Thread-safe: recorder callbacks may write from several executor threads.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        chunk_size: int = 1024 * 1024,
        flush_interval_s: float = 1.0,
        compression: str = "zstd",
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        """Create the bag directory `path` (it must not exist) and start its MCAP file."""
        self.path = Path(path)
        if self.path.exists():
            raise BagWriteError(f"{self.path} already exists; choose a new bag path (never overwritten)")
        if compression not in COMPRESSIONS:
            raise BagWriteError(f"compression {compression!r} is unknown; use one of {sorted(COMPRESSIONS)}")
        try:
            self.path.mkdir(parents=True)  # parents too, as rosbag2 does (fs::create_directories)
        except FileExistsError:
            raise BagWriteError(f"{self.path} already exists; choose a new bag path (never overwritten)") from None
        except OSError as exc:
            raise BagWriteError(f"cannot create bag directory {self.path}: {exc.strerror}") from None
        self.mcap_path = self.path / f"{self.path.name}_0.mcap"
        self.compression = compression
        self._flush_interval_s = flush_interval_s
        self._clock = clock
        self._lock = threading.Lock()
        self._file = open(self.mcap_path, "xb")  # noqa: SIM115 - closed in close()
        self._mcap = McapWriter(
            self._file,
            chunk_size=chunk_size,
            compression=COMPRESSIONS[compression],
            enable_crcs=True,
        )
        self._mcap.start(profile="ros2", library=LIBRARY)
        self._schema_ids: dict[str, int] = {}
        self._topics: dict[str, _Topic] = {}
        self._times = _Times()
        # rosbag2 writes the opening metadata (no messages yet) at once, so even a killed bag has one.
        self._add_rosbag2_record(self._bag_metadata())
        self._file.flush()  # the header reaches the disk at once, so even an early kill leaves MCAP
        self._last_flush = clock()
        self._closed = False

    # -- declaring topics ---------------------------------------------------------------------

    def add_topic(
        self,
        name: str,
        msgtype: str,
        *,
        qos: Sequence[TopicQos] = (DEFAULT_QOS,),
        msgdef: str | None = None,
        type_hash: str | None = None,
        serialization_format: str = "cdr",
    ) -> None:
        """Declare a topic before writing to it; re-declaring it with the same type is a no-op.

        `msgdef` and `type_hash` default to the known definition of `msgtype` (Jazzy or
        goid_interfaces); give them for any other type.
        """
        with self._lock:
            self._check_open()
            existing = self._topics.get(name)
            if existing is not None:
                if existing.msgtype != msgtype:
                    raise BagWriteError(
                        f"topic {name} is already recorded as {existing.msgtype}, not {msgtype}"
                    )
                return
            if msgdef is None or type_hash is None:
                if not definitions.known_type(msgtype):
                    raise BagWriteError(f"type {msgtype} of {name} is unknown; pass its msgdef and type_hash")
                msgdef = definitions.msgdef(msgtype) if msgdef is None else msgdef
                type_hash = definitions.type_hash(msgtype) if type_hash is None else type_hash
            schema_id = self._schema_ids.get(msgtype)
            if schema_id is None:
                schema_id = self._mcap.register_schema(msgtype, "ros2msg", msgdef.encode())
                self._schema_ids[msgtype] = schema_id
            channel_id = self._mcap.register_channel(
                topic=name,
                message_encoding=serialization_format,
                schema_id=schema_id,
                metadata={"offered_qos_profiles": dump_qos_profiles(qos), "topic_type_hash": type_hash},
            )
            self._topics[name] = _Topic(name, msgtype, channel_id, list(qos), type_hash, serialization_format)

    def has_topic(self, name: str) -> bool:
        """True once `name` has been declared with add_topic."""
        return name in self._topics

    # -- writing ------------------------------------------------------------------------------

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Append one serialized message (CDR with its 4-byte header) to a declared topic."""
        with self._lock:
            self._check_open()
            entry = self._topics.get(topic)
            if entry is None:
                raise BagWriteError(f"topic {topic} was not declared; call add_topic first")
            self._mcap.add_message(
                channel_id=entry.channel_id,
                log_time=log_time_ns,
                data=data,
                publish_time=log_time_ns if publish_time_ns is None else publish_time_ns,
                sequence=entry.message_count,
            )
            entry.message_count += 1
            self._times.add(log_time_ns)
            if self._clock() - self._last_flush >= self._flush_interval_s:
                self._flush_locked()

    def flush(self) -> None:
        """Close the chunk in progress and push it to the OS, so a killed process loses nothing."""
        with self._lock:
            if not self._closed:
                self._flush_locked()

    def flush_if_due(self) -> None:
        """Flush if the flush interval has passed since the last one (call from a timer)."""
        with self._lock:
            if not self._closed and self._clock() - self._last_flush >= self._flush_interval_s:
                self._flush_locked()

    def _flush_locked(self) -> None:
        self._mcap.flush()
        self._last_flush = self._clock()

    @property
    def message_count(self) -> int:
        """Messages written so far."""
        return sum(entry.message_count for entry in self._topics.values())

    def topic_counts(self) -> dict[str, int]:
        """Messages written so far per declared topic."""
        return {name: entry.message_count for name, entry in self._topics.items()}

    # -- closing ------------------------------------------------------------------------------

    def close(self) -> None:
        """Finish the MCAP file (summary, Statistics, footer) and write metadata.yaml; idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            info = self._bag_metadata()
            # Jazzy's MCAP storage keeps a copy of the metadata inside the file as well (bare, no wrapper).
            self._add_rosbag2_record(info)
            self._mcap.finish()
            self._file.close()
            _write_atomically(self.path / "metadata.yaml", metadata_yaml(info))

    def _add_rosbag2_record(self, info: dict[str, Any]) -> None:
        """The `rosbag2` Metadata record as rosbag2's MCAPStorage::update_metadata writes it."""
        self._mcap.add_metadata("rosbag2", {"serialized_metadata": serialized_metadata(info)})

    def _bag_metadata(self) -> dict[str, Any]:
        """The bag's BagMetadata so far, as rosbag2_storage's YAML converter encodes it (version 9)."""
        start_ns = self._times.start_ns or 0
        duration_ns = (self._times.end_ns or 0) - start_ns
        count = self.message_count
        info: dict[str, Any] = {
            "version": METADATA_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration_ns},
            "starting_time": {"nanoseconds_since_epoch": start_ns},
            "message_count": count,
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": entry.name,
                        "type": entry.msgtype,
                        "serialization_format": entry.serialization_format,
                        "offered_qos_profiles": [qos_to_dict(q) for q in entry.qos],
                        "type_description_hash": entry.type_hash,
                    },
                    "message_count": entry.message_count,
                }
                for entry in self._topics.values()
            ],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [self.mcap_path.name],
            "files": [
                {
                    "path": self.mcap_path.name,
                    "starting_time": {"nanoseconds_since_epoch": start_ns},
                    "duration": {"nanoseconds": duration_ns},
                    "message_count": count,
                }
            ],
            "custom_data": {},
            "ros_distro": ROS_DISTRO,
        }
        return info

    def _check_open(self) -> None:
        if self._closed:
            raise BagWriteError(f"bag {self.path} is closed")

    def __enter__(self) -> BagWriter:
        """Return the open writer."""
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        """Finish the bag, also when the block raised (what was written stays readable)."""
        self.close()


def serialized_metadata(info: dict[str, Any]) -> str:
    """`serialized_metadata` of the MCAP `rosbag2` record: the bare BagMetadata YAML, no wrapper."""
    return yaml.safe_dump(info, sort_keys=False)


def metadata_yaml(info: dict[str, Any]) -> str:
    """metadata.yaml: the BagMetadata under `rosbag2_bagfile_information` (MetadataIo::write_metadata)."""
    return yaml.safe_dump({"rosbag2_bagfile_information": info}, sort_keys=False)


def _write_atomically(path: Path, text: str) -> None:
    """Write `path` whole or not at all: a process killed mid-write leaves no half metadata.yaml."""
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with open(tmp, "w") as handle:
            handle.write(text)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
