"""Read rosbag2 MCAP bags: our own, real rosbag2 ones (metadata versions 1-9), and bare `.mcap` files.

`open_bag(path)` returns a `Bag`: its topics (type, count, offered QoS), time span, and an iterator
of typed messages. A file without its summary (a recorder killed by SIGKILL) is read up to its last
complete record and reported as `recovered`. Counts of a file with a summary come from that summary
alone (`summary_only`); `Bag.verify()` reads and decodes every chunk and message.

Messages decode with the definitions the bag stores (its `ros2msg` schemas) whenever it has them, so
other people's types, older versions of known ones and service event topics read as recorded; the
built-in (Jazzy) definition is used only for a type whose schema is missing.
"""

from __future__ import annotations

import io
import os
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import IO, Any

import yaml
import zstandard
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Footer, Header, Message, Schema, Statistics
from mcap.stream_reader import CRCValidationError, StreamReader
from rosbags.typesys import TypesysError
from rosbags.typesys.store import Typestore

from goid_curriculum.bag.qos import TopicQos, parse_qos_profiles
from goid_curriculum.ros import definitions

MCAP_MAGIC = b"\x89MCAP0\r\n"
KNOWN_METADATA_VERSIONS = range(1, 10)
# What a cut-off or damaged MCAP stream raises while being parsed.
_STREAM_ERRORS = (
    McapError,
    CRCValidationError,
    struct.error,
    zstandard.ZstdError,
    UnicodeDecodeError,
    ValueError,
    MemoryError,
)


class BagError(Exception):
    """A bag cannot be read; the message is one line naming the path and what to do."""


class BagNotFoundError(BagError):
    """The path does not exist or holds no bag."""


class BagFormatError(BagError):
    """The file is not MCAP, is cut off before any data, or is damaged."""


class BagVersionError(BagError):
    """metadata.yaml has a version or storage this reader does not know."""


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag, like a line of `ros2 bag info`."""

    name: str
    type: str
    count: int
    qos: tuple[TopicQos, ...] = ()
    type_hash: str = ""
    serialization_format: str = "cdr"


@dataclass(frozen=True)
class BagMessage:
    """One recorded message: its topic and type, raw CDR bytes, times in ns, and the decoded message."""

    topic: str
    type: str
    data: bytes
    log_time_ns: int
    publish_time_ns: int
    message: Any = None


@dataclass
class _FileScan:
    """What one pass over an MCAP file found."""

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    counts: dict[int, int] = field(default_factory=dict)
    start_ns: int | None = None
    end_ns: int | None = None
    complete: bool = False
    message_count: int = 0
    from_summary: bool = False


class Bag:
    """An opened bag; iterate it for `BagMessage`s. Build it with `open_bag`."""

    def __init__(self, path: Path, files: list[Path], metadata: dict[str, Any] | None) -> None:
        """Scan `files` (summary when present, records up to the damage otherwise)."""
        self.path = path
        self.files = files
        self.metadata_version: int | None = None
        self.storage_identifier = "mcap"
        self.ros_distro = ""
        self.compression_format = ""
        self.compression_mode = ""
        declared: dict[str, dict[str, Any]] = {}
        if metadata is not None:
            self.metadata_version = int(metadata["version"])
            self.ros_distro = str(metadata.get("ros_distro") or "")
            self.compression_format = str(metadata.get("compression_format") or "")
            self.compression_mode = str(metadata.get("compression_mode") or "").lower()
            for item in metadata.get("topics_with_message_count") or []:
                topic = item.get("topic_metadata") or {}
                if "name" in topic:
                    declared[topic["name"]] = topic
        self._scans = [self._scan(file) for file in files]
        self.recovered = not all(scan.complete for scan in self._scans)
        self.message_count = sum(scan.message_count for scan in self._scans)
        starts = [scan.start_ns for scan in self._scans if scan.start_ns is not None]
        ends = [scan.end_ns for scan in self._scans if scan.end_ns is not None]
        self.start_time_ns = min(starts) if starts else 0
        self.end_time_ns = max(ends) if ends else 0
        # True when some file's counts are only what its summary says (no chunk was read).
        self.summary_only = any(scan.from_summary for scan in self._scans)
        self._schemas: dict[str, Schema] = {}
        self.topics = self._topics(declared)
        self._store: Typestore | None = None
        self._decoders: dict[tuple[str, str, bytes], tuple[Typestore, str]] = {}

    @property
    def duration_ns(self) -> int:
        """Time from the first to the last message, in ns."""
        return self.end_time_ns - self.start_time_ns

    @property
    def size_bytes(self) -> int:
        """Total size of the bag's files."""
        return sum(file.stat().st_size for file in self.files)

    # -- scanning -----------------------------------------------------------------------------

    def _open_stream(self, file: Path) -> IO[bytes]:
        if self.compression_mode == "file" or file.suffix == ".zstd":
            with open(file, "rb") as handle:
                data = zstandard.ZstdDecompressor().stream_reader(handle).read()
            return io.BytesIO(data)
        return open(file, "rb")  # noqa: SIM115 - closed by the caller

    def _records(self, file: Path) -> Iterator[Any]:
        """Every record of `file` in order; stops quietly where a cut-off file ends."""
        with self._open_stream(file) as stream:
            head = stream.read(len(MCAP_MAGIC))
            if head != MCAP_MAGIC:
                if len(head) < len(MCAP_MAGIC) and MCAP_MAGIC.startswith(head):
                    raise BagFormatError(f"{file} is truncated: it ends inside the MCAP magic bytes")
                raise BagFormatError(f"{file} is not an MCAP file (bad magic bytes); pass a rosbag2 MCAP bag")
            stream.seek(0)
            records = StreamReader(stream, validate_crcs=True, record_size_limit=1 << 32).records
            seen_header = False
            while True:
                # The reader reads exactly one top-level record per step: here the next one starts.
                offset = stream.tell()
                try:
                    record = next(records)
                except StopIteration:
                    return
                except _STREAM_ERRORS as exc:
                    if not seen_header:
                        raise BagFormatError(
                            f"{file} is truncated or damaged before its MCAP header ({type(exc).__name__})"
                        ) from None
                    # A killed writer leaves a partial record at the end: everything before it stands.
                    stream.seek(offset)
                    kind = "chunk" if stream.read(1) == bytes([Opcode.CHUNK]) else "record"
                    yield _Damaged(offset, kind, type(exc).__name__)
                    return
                seen_header = seen_header or isinstance(record, Header)
                yield record

    def _scan(self, file: Path) -> _FileScan:
        summary = self._summary_scan(file)
        return summary if summary is not None else self._full_scan(file)

    def _summary_scan(self, file: Path) -> _FileScan | None:
        """Counts and channels from the file's summary (no decompression); None without one."""
        if self.compression_mode == "file" or file.suffix == ".zstd":
            return None
        try:
            with open(file, "rb") as stream:
                if stream.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                    return None
                # A file is complete only with its trailing magic: one cut inside it is read record by record.
                stream.seek(-len(MCAP_MAGIC), os.SEEK_END)
                if stream.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                    return None
                stream.seek(0)
                summary = make_reader(stream).get_summary()
        except (*_STREAM_ERRORS, OSError):
            return None
        if summary is None or summary.statistics is None:
            return None
        stats = summary.statistics
        scan = _FileScan(
            schemas=dict(summary.schemas),
            channels=dict(summary.channels),
            counts=dict(stats.channel_message_counts),
            complete=True,
            message_count=stats.message_count,
            from_summary=True,
        )
        if stats.message_count:
            scan.start_ns, scan.end_ns = stats.message_start_time, stats.message_end_time
        return scan

    def _ends_with_magic(self, file: Path) -> bool:
        with self._open_stream(file) as stream:
            stream.seek(0, os.SEEK_END)
            if stream.tell() < 2 * len(MCAP_MAGIC):
                return False
            stream.seek(-len(MCAP_MAGIC), os.SEEK_END)
            return stream.read(len(MCAP_MAGIC)) == MCAP_MAGIC

    def _full_scan(self, file: Path) -> _FileScan:
        scan = _FileScan()
        summary_stats: Statistics | None = None
        for record in self._records(file):
            if isinstance(record, Schema):
                scan.schemas[record.id] = record
            elif isinstance(record, Channel):
                scan.channels[record.id] = record
            elif isinstance(record, Message):
                scan.counts[record.channel_id] = scan.counts.get(record.channel_id, 0) + 1
                scan.message_count += 1
                t = record.log_time
                scan.start_ns = t if scan.start_ns is None else min(scan.start_ns, t)
                scan.end_ns = t if scan.end_ns is None else max(scan.end_ns, t)
            elif isinstance(record, Statistics):
                summary_stats = record
            elif isinstance(record, Footer):
                scan.complete = True
        # A footer without the trailing magic after it: the file was cut at its very end.
        scan.complete = scan.complete and self._ends_with_magic(file)
        if scan.complete and summary_stats is not None and summary_stats.message_count != scan.message_count:
            raise BagFormatError(
                f"{file} is damaged: its summary counts {summary_stats.message_count} messages "
                f"but {scan.message_count} were readable"
            )
        return scan

    def _topics(self, declared: dict[str, dict[str, Any]]) -> dict[str, TopicInfo]:
        counts: dict[str, int] = {}
        channels: dict[str, tuple[Channel, Schema | None]] = {}
        for scan in self._scans:
            for channel_id, channel in scan.channels.items():
                counts[channel.topic] = counts.get(channel.topic, 0) + scan.counts.get(channel_id, 0)
                channels.setdefault(channel.topic, (channel, scan.schemas.get(channel.schema_id)))
        self._schemas = {name: schema for name, (_, schema) in channels.items() if schema is not None}
        topics: dict[str, TopicInfo] = {}
        for name in list(declared) + [name for name in channels if name not in declared]:
            topic = declared.get(name, {})
            channel, schema = channels.get(name, (None, None))
            channel_meta = channel.metadata if channel is not None else {}
            qos_source = topic.get("offered_qos_profiles") or channel_meta.get("offered_qos_profiles")
            try:
                qos = tuple(parse_qos_profiles(qos_source))
            except (ValueError, TypeError, AttributeError, yaml.YAMLError):
                raise BagFormatError(
                    f"offered_qos_profiles of {name} in {self.path} cannot be read; the bag is damaged"
                ) from None
            topics[name] = TopicInfo(
                name=name,
                type=str(topic.get("type") or (schema.name if schema is not None else "")),
                count=counts.get(name, 0),
                qos=qos,
                type_hash=str(topic.get("type_description_hash") or channel_meta.get("topic_type_hash", "")),
                serialization_format=str(
                    topic.get("serialization_format") or (channel.message_encoding if channel is not None else "cdr")
                ),
            )
        return topics

    # -- reading messages ---------------------------------------------------------------------

    def messages(self, topics: Iterable[str] | None = None, *, decode: bool = True) -> Iterator[BagMessage]:
        """Messages in file order (log time order for recorded bags), optionally only some topics.

        Raises BagError if a topic in `topics` is not in the bag.
        """
        wanted = self._check_topics(topics)
        for file, scan in zip(self.files, self._scans):
            schemas: dict[int, Schema] = {}
            channels: dict[int, Channel] = {}
            decoders: dict[int, tuple[Typestore, str]] = {}  # per channel, so schemas are looked up once
            for record in self._records(file):
                if isinstance(record, _Damaged) and scan.complete:
                    raise BagFormatError(
                        f"{file} is damaged: the {record.kind} at byte {record.offset} cannot be read "
                        f"({record.reason}); restore the file from a copy"
                    )
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    channel = channels[record.channel_id]
                    if wanted is not None and channel.topic not in wanted:
                        continue
                    data = bytes(record.data)
                    if self.compression_mode == "message":
                        data = zstandard.ZstdDecompressor().decompress(data)
                    msgtype = self.topics[channel.topic].type
                    message = None
                    if decode:
                        decoder = decoders.get(channel.id)
                        if decoder is None:
                            decoder = self._decoder(channel.topic, msgtype, schemas.get(channel.schema_id))
                            decoders[channel.id] = decoder
                        message = self._decode(channel.topic, msgtype, data, record.log_time, decoder)
                    yield BagMessage(channel.topic, msgtype, data, record.log_time, record.publish_time, message)

    def verify(self) -> int:
        """Read and decode every message of every file; return how many there are.

        Raises BagFormatError naming the file and the byte offset of the first chunk that cannot be
        read, or the first message that does not decode, or a count that differs from the summary's.
        """
        count = sum(1 for _ in self.messages())
        if count != self.message_count:
            raise BagFormatError(
                f"{self.path} is damaged: its summary counts {self.message_count} messages "
                f"but {count} are readable"
            )
        return count

    def __iter__(self) -> Iterator[BagMessage]:
        """All messages, decoded."""
        return self.messages()

    def _check_topics(self, topics: Iterable[str] | None) -> set[str] | None:
        if topics is None:
            return None
        wanted = set(topics)
        unknown = sorted(wanted - set(self.topics))
        if unknown:
            raise BagError(f"topic {unknown[0]} is not in {self.path}; its topics are: {', '.join(self.topics)}")
        return wanted

    def definitions(self, topic: str) -> dict | None:
        """The definitions the bag stores for `topic`'s type and its dependencies; None without a ros2msg schema.

        Raises BagError (one line naming the topic and type) if the schema cannot be parsed.
        """
        return self._definitions(topic, self.topics[topic].type, self._schemas.get(topic))

    def _definitions(self, topic: str, msgtype: str, schema: Schema | None) -> dict | None:
        if schema is None or schema.encoding != "ros2msg" or not schema.data:
            return None
        try:
            return definitions.parse_schema(msgtype, bytes(schema.data).decode())
        except (definitions.SchemaError, UnicodeDecodeError) as exc:
            raise BagError(
                f"the schema of {topic} ({msgtype}) in {self.path} cannot be read: {exc}; "
                f"export other topics, or re-record with a ROS 2 that writes ros2msg schemas"
            ) from None

    def _decoder(self, topic: str, msgtype: str, schema: Schema | None) -> tuple[Typestore, str]:
        """The typestore and type name that decode `topic`: the bag's own schema when it has one."""
        key = (msgtype, schema.encoding, bytes(schema.data)) if schema is not None else (msgtype, "", b"")
        found = self._decoders.get(key)
        if found is None:
            found = self._decoders[key] = self._make_decoder(topic, msgtype, schema)
        return found

    def _make_decoder(self, topic: str, msgtype: str, schema: Schema | None) -> tuple[Typestore, str]:
        stored = self._definitions(topic, msgtype, schema)
        if stored is None:
            if definitions.known_type(msgtype):
                return definitions.shared_typestore(), msgtype
            encoding = f"its schema is {schema.encoding or 'empty'}" if schema is not None else "it has none"
            raise BagError(
                f"topic {topic} has type {msgtype}, which is not built in, and the bag holds no ros2msg "
                f"schema for it ({encoding}); export other topics"
            )
        missing = definitions.missing_types(definitions.shared_typestore(), stored)
        if missing:
            raise BagError(
                f"the schema of {topic} ({msgtype}) in {self.path} names {missing[0]}, which it does not "
                f"define and which is not built in; the bag's recorder left it out"
            )
        if definitions.fits(definitions.shared_typestore(), stored):
            return definitions.shared_typestore(), msgtype  # the bag's definitions are the built-in ones
        # Unknown types, or other versions of known ones: a store of this bag's own, variants renamed.
        if self._store is None:
            self._store = definitions.new_typestore()
        try:
            return self._store, definitions.add_definitions(self._store, stored, msgtype).name
        except TypesysError as exc:
            raise BagError(f"the schema of {topic} ({msgtype}) in {self.path} cannot be used: {exc}") from None

    def _decode(self, topic: str, msgtype: str, data: bytes, log_time_ns: int, decoder: tuple) -> Any:
        info = self.topics[topic]
        if info.serialization_format != "cdr":
            raise BagError(f"topic {topic} is stored as {info.serialization_format}; only cdr is decoded")
        store, typename = decoder
        try:
            return store.deserialize_cdr(data, typename)
        except Exception as exc:  # rosbags raises several kinds for bytes that do not fit the type
            reason = " ".join(str(exc).split())[:120]
            raise BagFormatError(
                f"the message on {topic} logged at {log_time_ns} ns does not decode as {msgtype} "
                f"({type(exc).__name__}: {reason})"
            ) from None

    def close(self) -> None:
        """Nothing stays open between iterations; kept for the context-manager protocol."""

    def __enter__(self) -> Bag:
        """Return the bag."""
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        """Close the bag."""
        self.close()


@dataclass(frozen=True)
class _Damaged:
    """Marks where a cut-off or damaged file stopped being readable: byte offset, record kind, error."""

    offset: int
    kind: str
    reason: str


METADATA_MAX_BYTES = 16 << 20  # rosbag2 writes a few KB; a bag of 10,000 topics stays well below this


class _NoAliasLoader(yaml.SafeLoader):
    """YAML without anchors and aliases: rosbag2 never writes them, and a value may not stand for a tree."""

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise yaml.composer.ComposerError(None, None, "it uses a YAML alias", event.start_mark)
        return super().compose_node(parent, index)


def _load_metadata(path: Path) -> dict[str, Any]:
    size = path.stat().st_size
    if size > METADATA_MAX_BYTES:
        raise BagFormatError(f"{path} is {size / 1e6:.0f} MB, more than a rosbag2 metadata file can be "
                             f"({METADATA_MAX_BYTES >> 20} MB); delete it to read the .mcap files directly")
    try:
        document = yaml.load(path.read_text(), Loader=_NoAliasLoader)  # noqa: S506 - a SafeLoader
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        line = getattr(getattr(exc, "problem_mark", None), "line", None)
        where = f" at line {line + 1}" if line is not None else ""
        problem = getattr(exc, "problem", None)
        why = f" ({problem})" if problem == "it uses a YAML alias" else ""
        raise BagFormatError(
            f"{path} is not valid rosbag2 YAML{where}{why}; restore it, or delete it to read the .mcap files directly"
        ) from None
    info = document.get("rosbag2_bagfile_information") if isinstance(document, dict) else None
    if not isinstance(info, dict):
        raise BagFormatError(f"{path} has no rosbag2_bagfile_information; is this a rosbag2 bag?")
    version = info.get("version")
    if not isinstance(version, int) or version not in KNOWN_METADATA_VERSIONS:
        raise BagVersionError(
            f"{path} has metadata version {version!r}; this reader knows rosbag2 versions "
            f"{KNOWN_METADATA_VERSIONS.start}-{KNOWN_METADATA_VERSIONS.stop - 1}"
        )
    storage = info.get("storage_identifier", "mcap")
    if storage != "mcap":
        raise BagVersionError(
            f"{path.parent} uses storage {storage!r}; only mcap is read (convert with `ros2 bag convert`)"
        )
    _check_metadata_fields(path, info)
    return info


def _check_metadata_fields(path: Path, info: dict[str, Any]) -> None:
    """Every key this reader uses has the type rosbag2 writes; BagFormatError naming the first that does not."""
    def bad(key: str, what: str) -> BagFormatError:
        return BagFormatError(f"{path}: {key} is not {what}; the file is damaged (delete it to read the "
                              f".mcap files directly)")

    for key in ("ros_distro", "compression_format", "compression_mode"):
        if info.get(key) is not None and not isinstance(info[key], str):
            raise bad(key, "a text")
    files = info.get("relative_file_paths")
    if files is not None and (not isinstance(files, list) or not all(isinstance(f, str) and f for f in files)):
        raise bad("relative_file_paths", "a list of file names")
    topics = info.get("topics_with_message_count")
    if topics is not None:
        if not isinstance(topics, list):
            raise bad("topics_with_message_count", "a list")
        for item in topics:
            topic = item.get("topic_metadata") if isinstance(item, dict) else None
            if not isinstance(topic, dict) or not isinstance(topic.get("name", ""), str):
                raise bad("topics_with_message_count", "a list of topic_metadata entries")
            for key in ("type", "serialization_format", "type_description_hash"):
                if topic.get(key) is not None and not isinstance(topic[key], str):
                    raise bad(f"the {key} of topic {topic.get('name')!r}", "a text")
            if topic.get("offered_qos_profiles") is not None and not isinstance(topic["offered_qos_profiles"],
                                                                                 (str, list)):
                raise bad(f"the offered_qos_profiles of topic {topic.get('name')!r}", "a YAML text or list")


def _bag_files(path: Path, metadata_path: Path, names: list[str]) -> list[Path]:
    """The bag's files as metadata.yaml lists them, each inside the bag directory (no `..`, no absolute path)."""
    root = path.resolve()
    files = []
    for name in names:
        file = (path / name).resolve()
        if Path(name).is_absolute() or os.path.commonpath([root, file]) != str(root):
            raise BagFormatError(f"{metadata_path} lists {name!r}, which is outside the bag directory {path}; "
                                 f"a bag's files lie in its directory")
        files.append(path / name)
    return files


def open_bag(path: str | Path) -> Bag:
    """Open a bag directory (with or without metadata.yaml) or a bare `.mcap` file.

    Raises BagNotFoundError, BagFormatError or BagVersionError with a one-line message.
    """
    path = Path(path)
    if not path.exists():
        raise BagNotFoundError(f"{path} does not exist; pass a bag directory or an .mcap file")
    if path.is_file():
        if path.name == "metadata.yaml":
            return open_bag(path.parent)
        return Bag(path, [path], None)
    metadata_path = path / "metadata.yaml"
    if metadata_path.is_file():
        metadata = _load_metadata(metadata_path)
        files = _bag_files(path, metadata_path, metadata.get("relative_file_paths") or [])
        missing = [file for file in files if not file.is_file()]
        if missing:
            raise BagNotFoundError(f"{missing[0]} is listed in {metadata_path} but missing")
        if not files:
            raise BagFormatError(f"{metadata_path} lists no files")
        return Bag(path, files, metadata)
    # No metadata.yaml: a recorder that was killed writes it never; read the MCAP files directly.
    files = sorted(path.glob("*.mcap")) + sorted(path.glob("*.mcap.zstd"))
    if not files:
        raise BagNotFoundError(f"{path} holds no metadata.yaml and no .mcap file; is it a bag directory?")
    return Bag(path, files, None)
