"""Check the `rosbag2` Metadata record of an MCAP file as ROS 2 Jazzy's MCAP storage plugin reads it.

Independent of goid_curriculum's reader: the file is opened with the `mcap` library, and the record's
`serialized_metadata` is decoded with the rules of rosbag2 (branch jazzy)
rosbag2_storage/include/rosbag2_storage/yaml.hpp `convert<BagMetadata>::decode`: which keys must be
there at which version and what they must hold. MCAPStorage::read_metadata decodes every `rosbag2`
record in file order, so the last one counts. A wrapped document (`rosbag2_bagfile_information:` at
the top, as in metadata.yaml) fails there with `invalid node; first invalid key: "version"`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml
from mcap.reader import make_reader
from mcap.records import Channel, Message, Metadata
from mcap.stream_reader import StreamReader

QOS_KEYS = (
    "history",
    "depth",
    "reliability",
    "durability",
    "deadline",
    "lifespan",
    "liveliness",
    "liveliness_lease_duration",
    "avoid_ros_namespace_conventions",
)


def _uint(node: Any, where: str) -> int:
    assert isinstance(node, int) and not isinstance(node, bool) and node >= 0, f"{where}: {node!r} is not a uint64"
    return node


def _str(node: Any, where: str) -> str:
    assert isinstance(node, str), f"{where}: {node!r} is not a string"
    return node


def _time_point(node: Any, where: str) -> int:
    assert isinstance(node, dict), f"{where}: {node!r} is not a map"
    return _uint(node["nanoseconds_since_epoch"], f"{where}.nanoseconds_since_epoch")


def _duration(node: Any, where: str) -> int:
    assert isinstance(node, dict), f"{where}: {node!r} is not a map"
    return _uint(node["nanoseconds"], f"{where}.nanoseconds")


def decode_bag_metadata(text: str) -> dict[str, Any]:
    """Decode `serialized_metadata` as rosbag2 Jazzy does; returns the document, fails like rosbag2 would."""
    node = yaml.safe_load(text)
    assert isinstance(node, dict), f"serialized_metadata is not a map: {node!r}"
    version = node["version"]  # KeyError for a wrapped document, like rosbag2's "first invalid key"
    assert isinstance(version, int) and not isinstance(version, bool), f"version {version!r} is not an int"
    _str(node["storage_identifier"], "storage_identifier")
    _duration(node["duration"], "duration")
    _time_point(node["starting_time"], "starting_time")
    _uint(node["message_count"], "message_count")
    topics = node["topics_with_message_count"]
    assert isinstance(topics, list), "topics_with_message_count is not a sequence"
    for i, info in enumerate(topics):
        where = f"topics_with_message_count[{i}]"
        topic = info["topic_metadata"]
        for key in ("name", "type", "serialization_format"):
            _str(topic[key], f"{where}.topic_metadata.{key}")
        if version >= 9:  # a sequence of QoS maps with policy names
            profiles = topic["offered_qos_profiles"]
            assert isinstance(profiles, list), f"{where}: offered_qos_profiles is not a sequence"
            for profile in profiles:
                assert all(key in profile for key in QOS_KEYS), f"{where}: QoS {profile!r}"
                for key in ("deadline", "lifespan", "liveliness_lease_duration"):
                    _uint(profile[key]["sec"], f"{where}.{key}.sec")
                    _uint(profile[key]["nsec"], f"{where}.{key}.nsec")
        elif version >= 4:
            _str(topic["offered_qos_profiles"], f"{where}.offered_qos_profiles")
        if version >= 7:
            _str(topic["type_description_hash"], f"{where}.type_description_hash")
        _uint(info["message_count"], f"{where}.message_count")
    paths = node["relative_file_paths"]
    assert isinstance(paths, list) and all(isinstance(p, str) for p in paths), "relative_file_paths"
    if version >= 3:
        _str(node["compression_format"], "compression_format")
        _str(node["compression_mode"], "compression_mode")
    if version >= 5:
        files = node["files"]
        assert isinstance(files, list), "files is not a sequence"
        for i, file in enumerate(files):
            _str(file["path"], f"files[{i}].path")
            _time_point(file["starting_time"], f"files[{i}].starting_time")
            _duration(file["duration"], f"files[{i}].duration")
            _uint(file["message_count"], f"files[{i}].message_count")
    if version >= 6:
        custom = node["custom_data"]
        assert custom is None or (
            isinstance(custom, dict) and all(isinstance(v, str) for v in custom.values())
        ), "custom_data is not a string map"
    if version >= 8:
        _str(node["ros_distro"], "ros_distro")
    return node


def rosbag2_records(mcap_file: Path) -> list[str]:
    """The `serialized_metadata` of every `rosbag2` Metadata record, in file order (also of a cut-off file)."""
    texts = []
    with open(mcap_file, "rb") as stream:
        try:
            for record in StreamReader(stream).records:
                if isinstance(record, Metadata) and record.name == "rosbag2":
                    texts.append(record.metadata["serialized_metadata"])
        except Exception:  # noqa: BLE001 - the cut-off tail of a killed recorder's file
            pass
    return texts


def stream_message_counts(mcap_file: Path) -> dict[str, int]:
    """Messages per topic really in the file, by scanning its records (a cut-off file up to the cut)."""
    channels: dict[int, str] = {}
    counts: dict[str, int] = {}
    with open(mcap_file, "rb") as stream:
        try:
            for record in StreamReader(stream).records:
                if isinstance(record, Channel):
                    channels[record.id] = record.topic
                    counts.setdefault(record.topic, 0)
                elif isinstance(record, Message):
                    topic = channels[record.channel_id]
                    counts[topic] += 1
        except Exception:  # noqa: BLE001 - the cut-off tail of a killed recorder's file
            pass
    return counts


def check_final_record(mcap_file: Path) -> dict[str, Any]:
    """The last `rosbag2` record of a finished file: a Jazzy BagMetadata whose counts match the file.

    Also checks it against the file's own Statistics and against metadata.yaml (same content,
    unwrapped), as rosbag2's SequentialWriter::close writes both from one BagMetadata.
    """
    texts = rosbag2_records(mcap_file)
    assert texts, f"{mcap_file} has no rosbag2 metadata record"
    info = decode_bag_metadata(texts[-1])
    assert info["version"] == 9 and info["storage_identifier"] == "mcap" and info["ros_distro"] == "jazzy"
    assert info["relative_file_paths"] == [mcap_file.name]
    assert [f["path"] for f in info["files"]] == [mcap_file.name]
    counts = stream_message_counts(mcap_file)
    total = sum(counts.values())
    assert info["message_count"] == total == info["files"][0]["message_count"]
    assert {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]} == counts
    with open(mcap_file, "rb") as stream:
        summary = make_reader(stream).get_summary()
        assert summary is not None and summary.statistics is not None
        stats = summary.statistics
        by_channel = {summary.channels[cid].topic: n for cid, n in stats.channel_message_counts.items()}
        types = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        hashes = {c.topic: c.metadata["topic_type_hash"] for c in summary.channels.values()}
    assert stats.message_count == total and {t: by_channel.get(t, 0) for t in counts} == counts
    for topic in info["topics_with_message_count"]:
        meta = topic["topic_metadata"]
        assert meta["type"] == types[meta["name"]] and meta["serialization_format"] == "cdr"
        assert meta["type_description_hash"] == hashes[meta["name"]] and meta["offered_qos_profiles"]
    if total:
        assert info["starting_time"]["nanoseconds_since_epoch"] == stats.message_start_time
        assert info["duration"]["nanoseconds"] == stats.message_end_time - stats.message_start_time
    metadata_yaml = mcap_file.parent / "metadata.yaml"
    if metadata_yaml.exists():
        wrapped = yaml.safe_load(metadata_yaml.read_text())
        assert wrapped == {"rosbag2_bagfile_information": info}
    return info
