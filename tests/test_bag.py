"""Bag writer, reader, info and export without DDS, checked against independent readers.

Oracles: the `mcap` library's reader (raw records, channel metadata, Statistics), rosbags'
AnyReader and rosbag2 Reader (typed messages, metadata.yaml), and a real rosbag2 bag recorded by
ROS 2 (tests/data/ros2-bags/talker: "Hello, world! 0".."9" on /topic).
"""

from __future__ import annotations

import csv
import io
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from rosbag2_record import check_final_record, decode_bag_metadata, rosbag2_records
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader as Rosbag2Reader
from rosbags.typesys import Stores, get_typestore

from goid_curriculum.bag import writer as bag_writer
from goid_curriculum.bag.export import export_topic, point_cloud_columns
from goid_curriculum.bag.qos import (
    INFINITE_NS,
    LATCHED_QOS,
    TopicQos,
    parse_qos_profiles,
    playback_qos,
    request_qos_for_offers,
)
from goid_curriculum.bag.reader import BagError, BagFormatError, BagNotFoundError, BagVersionError, open_bag
from goid_curriculum.bag.writer import BagWriteError, BagWriter
from goid_curriculum.cli.main import main as goid_main

TALKER = Path(__file__).resolve().parent / "data" / "ros2-bags" / "talker"

# An independent Jazzy typestore (not the one the bag package builds) to make the source messages.
JAZZY = get_typestore(Stores.ROS2_JAZZY)
T = JAZZY.types


def assert_same_message(a, b, where="msg"):
    """Field-by-field equality of two rosbags messages (arrays compared by value)."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        assert np.array_equal(np.asarray(a), np.asarray(b)), where
    elif hasattr(a, "__dataclass_fields__"):
        names = [n for n, f in a.__dataclass_fields__.items() if "ClassVar" not in str(f.type)]
        for name in names:
            assert_same_message(getattr(a, name), getattr(b, name), f"{where}.{name}")
    elif isinstance(a, list):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same_message(x, y, f"{where}[{i}]")
    else:
        assert a == b, f"{where}: {a!r} != {b!r}"


def stamp(sec, nanosec=0):
    return T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)


def header(sec, frame="map"):
    return T["std_msgs/msg/Header"](stamp=stamp(sec, 5), frame_id=frame)


def goal_cloud(points: np.ndarray, success: np.ndarray, sec: int):
    """A PointCloud2 with float32 x, y and uint8 success, laid out by hand with numpy."""
    layout = np.dtype(
        {
            "names": ["x", "y", "success"],
            "formats": ["<f4", "<f4", "u1"],
            "offsets": [0, 4, 8],
            "itemsize": 12,
        }
    )
    packed = np.zeros(len(points), dtype=layout)
    packed["x"], packed["y"], packed["success"] = points[:, 0], points[:, 1], success
    field = T["sensor_msgs/msg/PointField"]
    return T["sensor_msgs/msg/PointCloud2"](
        header=header(sec),
        height=1,
        width=len(points),
        fields=[
            field(name="x", offset=0, datatype=7, count=1),
            field(name="y", offset=4, datatype=7, count=1),
            field(name="success", offset=8, datatype=2, count=1),
        ],
        is_bigendian=False,
        point_step=12,
        row_step=12 * len(points),
        data=np.frombuffer(packed.tobytes(), dtype=np.uint8),
        is_dense=True,
    )


def diagnostics(sec: int, iteration: int):
    kv = T["diagnostic_msgs/msg/KeyValue"]
    status = T["diagnostic_msgs/msg/DiagnosticStatus"](
        level=b"\x00"[0],
        name="curriculum",
        message="ok",
        hardware_id="",
        values=[kv(key="iteration", value=str(iteration)), kv(key="coverage", value=f"{0.25 * iteration}")],
    )
    return T["diagnostic_msgs/msg/DiagnosticArray"](header=header(sec), status=[status])


def sample_messages():
    """(topic, type, qos, message, log_time_ns, publish_time_ns) for several types, incl. latched."""
    pose = T["geometry_msgs/msg/PoseStamped"](
        header=header(3),
        pose=T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=1.5, y=-2.0, z=0.25),
            orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        ),
    )
    rng = np.random.default_rng(0)
    out = []
    t0 = 1_700_000_000_000_000_000
    for i in range(3):
        out.append(
            ("/sim/agent_pose", "geometry_msgs/msg/PoseStamped", None, pose, t0 + i * 10, t0 + i * 10 - 3)
        )
        cloud = goal_cloud(
            rng.uniform(-4, 4, size=(5 + i, 2)).astype(np.float32), rng.integers(0, 2, 5 + i), i
        )
        out.append(
            (
                "/curriculum/goals",
                "sensor_msgs/msg/PointCloud2",
                LATCHED_QOS,
                cloud,
                t0 + i * 10 + 1,
                t0 + i * 10,
            )
        )
        out.append(
            (
                "/curriculum/stats",
                "diagnostic_msgs/msg/DiagnosticArray",
                None,
                diagnostics(i, i),
                t0 + i * 10 + 2,
                t0 + i * 10 + 1,
            )
        )
    policy = T["std_msgs/msg/UInt8MultiArray"](
        layout=T["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0),
        data=np.arange(1000, dtype=np.uint8),
    )
    out.append(("/learner/policy", "std_msgs/msg/UInt8MultiArray", LATCHED_QOS, policy, t0 + 100, t0 + 99))
    return out


def write_sample_bag(path: Path, **writer_args) -> list:
    samples = sample_messages()
    with BagWriter(path, **writer_args) as bag:
        for topic, msgtype, qos, message, log_ns, pub_ns in samples:
            bag.add_topic(topic, msgtype, qos=[qos] if qos else [TopicQos()])
            bag.write(topic, JAZZY.serialize_cdr(message, msgtype), log_ns, pub_ns)
    return samples


# -- the real rosbag2 bag -----------------------------------------------------------------------


def test_talker_bag_api_matches_mcap_reader():
    bag = open_bag(TALKER)
    assert bag.metadata_version == 4 and not bag.recovered
    assert bag.message_count == 20
    assert bag.topics["/topic"].type == "std_msgs/msg/String" and bag.topics["/topic"].count == 10
    assert bag.topics["/parameter_events"].count == 0
    assert bag.topics["/rosout"].qos[0].durability == "transient_local"
    assert bag.topics["/rosout"].qos[0].lifespan_ns == 10_000_000_000
    ours = list(bag.messages(["/topic"]))
    assert [m.message.data for m in ours] == [f"Hello, world! {i}" for i in range(10)]
    with open(TALKER / "talker.mcap", "rb") as f:
        oracle = [
            (m.data, m.log_time, m.publish_time)
            for _, c, m in make_reader(f).iter_messages(topics=["/topic"])
        ]
    assert [(m.data, m.log_time_ns, m.publish_time_ns) for m in ours] == oracle
    assert bag.start_time_ns == 1585866235112411371 and bag.duration_ns == 4531096768
    # the bare .mcap file opens too, without metadata.yaml
    bare = open_bag(TALKER / "talker.mcap")
    assert bare.metadata_version is None and bare.topics["/topic"].count == 10
    assert [m.message.data for m in bare.messages(["/topic"])][-1] == "Hello, world! 9"


def test_goid_info_on_talker(capsys):
    assert goid_main(["info", str(TALKER)]) == 0
    out = capsys.readouterr().out
    assert "Messages:          20" in out
    assert "Topic: /topic | Type: std_msgs/msg/String | Count: 10" in out
    assert "(1585866235.112411371)" in out and "Duration:          4.531096768s" in out
    assert "Recovered" not in out


def test_export_talker_csv_and_jsonl(tmp_path, capsys):
    csv_path = tmp_path / "topic.csv"
    assert (
        goid_main(["export", str(TALKER), "--topic", "/topic", "--format", "csv", "-o", str(csv_path)]) == 0
    )
    rows = list(csv.DictReader(csv_path.open()))
    assert [r["data"] for r in rows] == [f"Hello, world! {i}" for i in range(10)]
    assert goid_main(["export", str(TALKER), "--topic", "/rosout", "--format", "jsonl"]) == 0
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert len(lines) == 10 and lines[0]["name"] == "minimal_publisher" and "INFO" not in lines[0]


def test_zstd_file_compressed_bag_reads(tmp_path):
    """A rosbag2 bag with compression_mode file (`x.mcap.zstd`) reads like the plain one."""
    import zstandard

    bag_dir = tmp_path / "compressed"
    bag_dir.mkdir()
    (bag_dir / "talker.mcap.zstd").write_bytes(zstandard.compress((TALKER / "talker.mcap").read_bytes()))
    meta = yaml.safe_load((TALKER / "metadata.yaml").read_text())
    info = meta["rosbag2_bagfile_information"]
    info.update(compression_format="zstd", compression_mode="FILE", relative_file_paths=["talker.mcap.zstd"])
    (bag_dir / "metadata.yaml").write_text(yaml.safe_dump(meta))
    assert [m.message.data for m in open_bag(bag_dir).messages(["/topic"])][3] == "Hello, world! 3"


# -- our writer, read back by independent readers -----------------------------------------------


def test_written_bag_reads_back_in_rosbags_anyreader(tmp_path):
    samples = write_sample_bag(tmp_path / "run")
    with AnyReader([tmp_path / "run"], default_typestore=JAZZY) as reader:
        got = [(c.topic, c.msgtype, t, reader.deserialize(raw, c.msgtype)) for c, t, raw in reader.messages()]
        qos_by_topic = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
    assert [(g[0], g[1], g[2]) for g in got] == [(s[0], s[1], s[4]) for s in samples]
    for (_, _, _, decoded), sample in zip(got, samples):
        assert_same_message(decoded, sample[3])
    assert qos_by_topic["/curriculum/goals"][0].durability.name == "TRANSIENT_LOCAL"
    assert qos_by_topic["/curriculum/goals"][0].depth == 1
    assert qos_by_topic["/sim/agent_pose"][0].durability.name == "VOLATILE"


def test_written_bag_matches_mcap_reader_and_rosbag2_layout(tmp_path):
    samples = write_sample_bag(tmp_path / "run")
    mcap_file = tmp_path / "run" / "run_0.mcap"
    with open(mcap_file, "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        records = [(c.topic, m.data, m.log_time, m.publish_time) for _, c, m in reader.iter_messages()]
    assert records == [(s[0], JAZZY.serialize_cdr(s[3], s[1]), s[4], s[5]) for s in samples]
    assert summary.statistics.message_count == len(samples) and summary.statistics.chunk_count >= 1
    assert all(index.compression == "zstd" for index in summary.chunk_indexes)
    for channel in summary.channels.values():
        schema = summary.schemas[channel.schema_id]
        assert channel.message_encoding == "cdr" and schema.encoding == "ros2msg"
        assert schema.data.decode() == JAZZY.generate_msgdef(schema.name, ros_version=2)[0]
        assert channel.metadata["topic_type_hash"] == JAZZY.hash_rihs01(schema.name)
        offered = yaml.safe_load(channel.metadata["offered_qos_profiles"])
        assert offered[0]["reliability"] == "reliable"
    # metadata.yaml: version 9 as rosbag2 Jazzy writes it, readable by rosbags' rosbag2 reader
    info = yaml.safe_load((tmp_path / "run" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == ["run_0.mcap"] and info["message_count"] == len(samples)
    goals = next(
        t for t in info["topics_with_message_count"] if t["topic_metadata"]["name"] == "/curriculum/goals"
    )
    assert goals["message_count"] == 3
    assert goals["topic_metadata"]["offered_qos_profiles"][0]["durability"] == "transient_local"
    assert goals["topic_metadata"]["offered_qos_profiles"][0]["deadline"] == {
        "sec": 9223372036,
        "nsec": 854775807,
    }
    with Rosbag2Reader(tmp_path / "run") as rb:
        assert rb.message_count == len(samples)
        assert rb.duration == samples[-1][4] - samples[0][4] + 1  # rosbags counts the end inclusively


def test_rosbag2_record_is_bare_bag_metadata_as_jazzy_reads_it(tmp_path):
    """The MCAP `rosbag2` record decodes as rosbag2 Jazzy's BagMetadata (`ros2 bag play` / `info x.mcap`)."""
    samples = write_sample_bag(tmp_path / "run")
    mcap_file = tmp_path / "run" / "run_0.mcap"
    info = check_final_record(mcap_file)  # last record: counts = messages in the file = metadata.yaml
    assert info["message_count"] == len(samples) and len(info["topics_with_message_count"]) == 4
    # as rosbag2's SequentialWriter: one record when the file is opened (nothing written yet), one at close
    opening, final = rosbag2_records(mcap_file)
    assert not final.startswith("rosbag2_bagfile_information") and final.startswith("version: 9\n")
    opened = decode_bag_metadata(opening)
    assert opened["message_count"] == 0 and opened["topics_with_message_count"] == []
    assert opened["relative_file_paths"] == ["run_0.mcap"] and opened["files"][0]["message_count"] == 0
    # a bag without messages too
    BagWriter(tmp_path / "empty").close()
    empty = check_final_record(tmp_path / "empty" / "empty_0.mcap")
    assert empty["message_count"] == 0 and empty["topics_with_message_count"] == []


def test_reader_reads_bags_with_the_old_wrapped_record(tmp_path, monkeypatch):
    """Bags written before the fix (record wrapped like metadata.yaml) and new ones read the same."""
    write_sample_bag(tmp_path / "new")
    monkeypatch.setattr(bag_writer, "serialized_metadata", bag_writer.metadata_yaml)
    write_sample_bag(tmp_path / "old")
    assert rosbag2_records(tmp_path / "old" / "old_0.mcap")[-1].startswith("rosbag2_bagfile_information:")
    with pytest.raises(KeyError):  # what Jazzy rejected: `first invalid key: "version"`
        decode_bag_metadata(rosbag2_records(tmp_path / "old" / "old_0.mcap")[-1])
    for new, old in ((tmp_path / "new", tmp_path / "old"), (tmp_path / "new/new_0.mcap", tmp_path / "old/old_0.mcap")):
        a, b = open_bag(new), open_bag(old)
        assert (a.metadata_version, a.message_count, a.topics) == (b.metadata_version, b.message_count, b.topics)
        assert [(m.topic, m.data, m.log_time_ns) for m in a] == [(m.topic, m.data, m.log_time_ns) for m in b]


def test_writer_creates_missing_parent_directories(tmp_path):
    """`bags/launch/run` with no `bags/`: created with its parents, like rosbag2's create_directories."""
    with BagWriter(tmp_path / "bags" / "launch" / "run") as bag:
        bag.add_topic("/n", "std_msgs/msg/UInt32")
        bag.write("/n", b"\x00\x01\x00\x00\x05\x00\x00\x00", 1)
    assert [m.message.data for m in open_bag(tmp_path / "bags" / "launch" / "run")] == [5]
    (tmp_path / "a_file").write_text("x")
    with pytest.raises(BagWriteError, match="cannot create bag directory .*a_file/run"):
        BagWriter(tmp_path / "a_file" / "run")


def test_our_reader_round_trip_and_export(tmp_path):
    samples = write_sample_bag(tmp_path / "run")
    bag = open_bag(tmp_path / "run")
    assert bag.metadata_version == 9 and not bag.recovered and bag.message_count == len(samples)
    assert bag.topics["/curriculum/goals"].qos[0].latched
    for got, sample in zip(bag, samples):
        assert (got.topic, got.type, got.log_time_ns, got.publish_time_ns) == (
            sample[0],
            sample[1],
            sample[4],
            sample[5],
        )
        assert_same_message(got.message, sample[3])
    # export: one row per point with its fields, values from the hand-packed clouds
    out = io.StringIO()
    rows = export_topic(bag, "/curriculum/goals", out, "csv")
    clouds = [s[3] for s in samples if s[0] == "/curriculum/goals"]
    assert rows == sum(c.width for c in clouds)
    table = list(csv.DictReader(io.StringIO(out.getvalue())))
    first = np.frombuffer(
        clouds[0].data.tobytes(),
        dtype=np.dtype(
            {"names": ["x", "y", "s"], "formats": ["<f4", "<f4", "u1"], "offsets": [0, 4, 8], "itemsize": 12}
        ),
    )
    assert [float(r["x"]) for r in table[:5]] == pytest.approx(first["x"].tolist())
    assert [int(r["success"]) for r in table[:5]] == first["s"].tolist()
    assert {r["message_index"] for r in table} == {"0", "1", "2"} and table[0]["frame_id"] == "map"
    # diagnostics: key/values as columns, numbers as numbers in jsonl
    out = io.StringIO()
    export_topic(bag, "/curriculum/stats", out, "jsonl")
    stats = [json.loads(line) for line in out.getvalue().splitlines()]
    assert [(s["iteration"], s["coverage"], s["name"]) for s in stats] == [
        (0, 0.0, "curriculum"),
        (1, 0.25, "curriculum"),
        (2, 0.5, "curriculum"),
    ]


def test_point_cloud_columns_reads_strided_multi_row_cloud():
    """A cloud with padding, count > 1 and two rows (row_step > width * point_step)."""
    layout = np.dtype(
        {"names": ["v", "w"], "formats": [("<f8", 2), "<i2"], "offsets": [0, 16], "itemsize": 24}
    )
    rows = np.zeros((2, 3), dtype=layout)
    rows["v"] = np.arange(12, dtype=np.float64).reshape(2, 3, 2)
    rows["w"] = [[-1, -2, -3], [4, 5, 6]]
    data = b"".join(row.tobytes() + b"\xee" * 8 for row in rows)  # 8 bytes of row padding
    field = T["sensor_msgs/msg/PointField"]
    cloud = T["sensor_msgs/msg/PointCloud2"](
        header=header(0),
        height=2,
        width=3,
        fields=[
            field(name="v", offset=0, datatype=8, count=2),
            field(name="w", offset=16, datatype=3, count=1),
        ],
        is_bigendian=False,
        point_step=24,
        row_step=80,
        data=np.frombuffer(data, np.uint8),
        is_dense=True,
    )
    columns = point_cloud_columns(cloud)
    assert columns["v_0"].tolist() == [0, 2, 4, 6, 8, 10] and columns["v_1"].tolist() == [1, 3, 5, 7, 9, 11]
    assert columns["w"].tolist() == [-1, -2, -3, 4, 5, 6]


def test_writer_refuses_to_overwrite_and_unknown_types(tmp_path):
    (tmp_path / "exists").mkdir()
    with pytest.raises(BagWriteError, match="already exists"):
        BagWriter(tmp_path / "exists")
    with BagWriter(tmp_path / "new") as bag:
        with pytest.raises(BagWriteError, match="unknown"):
            bag.add_topic("/x", "nope_msgs/msg/Nope")
        bag.add_topic("/x", "nope_msgs/msg/Nope", msgdef="int32 a\n", type_hash="RIHS01_00")
        bag.write("/x", b"\x00\x01\x00\x00\x07\x00\x00\x00", 1)
        with pytest.raises(BagWriteError, match="already recorded as"):
            bag.add_topic("/x", "std_msgs/msg/String")
    # a type unknown to the typestore decodes from the schema the bag carries
    assert [m.message.a for m in open_bag(tmp_path / "new")] == [7]


# -- damage and recovery ------------------------------------------------------------------------


def test_unfinished_file_reads_up_to_last_flushed_chunk(tmp_path):
    """A writer that never closes (as after SIGKILL): flushed chunks read back, the rest is lost."""
    string = T["std_msgs/msg/String"]
    writer = BagWriter(tmp_path / "killed", chunk_size=1 << 30, flush_interval_s=1e9)
    writer.add_topic("/chatter", "std_msgs/msg/String")
    mcap_file = tmp_path / "killed" / "killed_0.mcap"
    sizes = []
    for i in range(25):
        writer.write("/chatter", JAZZY.serialize_cdr(string(data=f"m{i}"), "std_msgs/msg/String"), 1000 + i)
        if i in (9, 19):
            writer.flush()
            sizes.append(mcap_file.stat().st_size)
    snapshot = mcap_file.read_bytes()  # what the disk holds if the process died now
    killed = tmp_path / "copy"
    killed.mkdir()
    (killed / "killed_0.mcap").write_bytes(snapshot)
    bag = open_bag(killed)
    assert bag.recovered and bag.message_count == 20
    # what a killed rosbag2 leaves too: the opening `rosbag2` record, a valid BagMetadata of no messages
    (opening,) = rosbag2_records(killed / "killed_0.mcap")
    assert decode_bag_metadata(opening)["message_count"] == 0
    assert [m.message.data for m in bag] == [f"m{i}" for i in range(20)]
    assert "Recovered:" in __import__("goid_curriculum.bag.info", fromlist=["x"]).describe_bag(bag)
    # cut inside the second chunk record: only the first chunk survives
    (killed / "killed_0.mcap").write_bytes(snapshot[: sizes[0] + 40])
    assert open_bag(killed).message_count == 10


def test_sigkilled_writer_process_leaves_readable_bag(tmp_path):
    """A real SIGKILL of a process writing with timed flushes."""
    script = f"""
import sys, time
from goid_curriculum.bag.writer import BagWriter
w = BagWriter({str(tmp_path / "k")!r}, flush_interval_s=0.05)
w.add_topic('/n', 'std_msgs/msg/UInt32')
i = 0
while True:
    w.write('/n', b'\\x00\\x01\\x00\\x00' + i.to_bytes(4, 'little'), 1000 + i)
    if i == 200:
        print('ready', flush=True)
    i += 1
    time.sleep(0.0005)
"""
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        # Writing goes on: timed flushes (every 50 ms) must have covered message 200 well before this.
        time.sleep(0.5)
    finally:
        proc.kill()
        proc.wait()
    bag = open_bag(tmp_path / "k")
    values = [m.message.data for m in bag]
    assert bag.recovered and len(values) > 200
    assert values == list(range(len(values)))  # every message up to the last chunk, in order


@pytest.mark.parametrize(
    ("make", "error", "text"),
    [
        (lambda d: d / "missing", BagNotFoundError, "does not exist"),
        (
            lambda d: _file(d / "garbage.mcap", b"this is not an mcap file at all"),
            BagFormatError,
            "not an MCAP file",
        ),
        (
            lambda d: _file(d / "short.mcap", (TALKER / "talker.mcap").read_bytes()[:20]),
            BagFormatError,
            "truncated",
        ),
        (lambda d: _file(d / "magic.mcap", b"\x89MCA"), BagFormatError, "truncated"),
        (lambda d: _bag_with_version(d, 99), BagVersionError, "version 99"),
        (lambda d: _bag_with_version(d, "nine"), BagVersionError, "version 'nine'"),
        (lambda d: _mkdir(d / "empty"), BagNotFoundError, "no metadata.yaml"),
    ],
)
def test_bad_inputs_raise_one_line_errors(tmp_path, capsys, make, error, text):
    path = make(tmp_path)
    with pytest.raises(error, match=text) as info:
        open_bag(path)
    assert "\n" not in str(info.value)
    assert goid_main(["info", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("goid info: error: ") and "\n" not in err and text in err


def test_unknown_topic_is_an_error(tmp_path, capsys):
    with pytest.raises(BagError, match="/nope is not in"):
        list(open_bag(TALKER).messages(["/nope"]))
    assert goid_main(["export", str(TALKER), "--topic", "/nope"]) == 2
    assert "topic /nope is not in" in capsys.readouterr().err


def test_cli_error_has_no_traceback_in_a_real_process(tmp_path):
    bad = _file(tmp_path / "bad.mcap", b"garbage")
    result = subprocess.run([sys.executable, "-c", GOID, "info", str(bad)], capture_output=True, text=True)
    assert result.returncode == 2
    assert (
        result.stderr.count("\n") == 1
        and "Traceback" not in result.stderr
        and "not an MCAP file" in result.stderr
    )


GOID = "import sys; from goid_curriculum.cli.main import main; sys.exit(main(sys.argv[1:]))"


def _file(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


def _mkdir(path: Path) -> Path:
    path.mkdir()
    return path


def _bag_with_version(directory: Path, version) -> Path:
    bag = directory / "versioned"
    shutil.copytree(TALKER, bag)
    (bag / "metadata.yaml").chmod(0o644)
    text = (bag / "metadata.yaml").read_text().replace("version: 4", f"version: {version}")
    (bag / "metadata.yaml").write_text(text)
    return bag


# -- QoS ----------------------------------------------------------------------------------------


def test_qos_parsing_old_ints_and_v9_names():
    talker = yaml.safe_load((TALKER / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    old_text = talker["topics_with_message_count"][1]["topic_metadata"]["offered_qos_profiles"]
    assert isinstance(old_text, str)  # versions <= 8 hold a YAML string of rmw enum integers
    old = parse_qos_profiles(old_text)
    assert old[0].durability == "transient_local" and old[0].lifespan_ns == 10_000_000_000
    assert old[0].reliability == "reliable" and old[0].liveliness == "automatic"
    new = parse_qos_profiles(
        [
            {
                "history": "keep_last",
                "depth": 1,
                "reliability": "best_effort",
                "durability": "transient_local",
                "deadline": {"sec": 9223372036, "nsec": 854775807},
                "lifespan": {"sec": 2147483647, "nsec": 4294967295},
                "liveliness": "automatic",
                "liveliness_lease_duration": {"sec": 0, "nsec": 0},
                "avoid_ros_namespace_conventions": False,
            }
        ]
    )
    assert new[0] == TopicQos(
        history="keep_last",
        depth=1,
        reliability="best_effort",
        durability="transient_local",
        deadline_ns=INFINITE_NS,
        lifespan_ns=INFINITE_NS,
        liveliness_lease_duration_ns=0,
    )


def test_request_and_playback_qos():
    reliable_latched = TopicQos(depth=1, durability="transient_local")
    best_effort = TopicQos(depth=5, reliability="best_effort")
    assert request_qos_for_offers([reliable_latched, reliable_latched]).durability == "transient_local"
    mixed = request_qos_for_offers([reliable_latched, best_effort])
    assert (mixed.reliability, mixed.durability) == ("best_effort", "volatile")
    assert playback_qos([reliable_latched]) == reliable_latched
    assert playback_qos([reliable_latched, best_effort]) == TopicQos()
    assert playback_qos([]) == TopicQos()


def test_damaged_chunk_in_a_finished_file_is_an_error_when_read(tmp_path, capsys):
    write_sample_bag(tmp_path / "run")
    mcap_file = tmp_path / "run" / "run_0.mcap"
    data = bytearray(mcap_file.read_bytes())
    with open(mcap_file, "rb") as f:
        chunk = make_reader(f).get_summary().chunk_indexes[0]
    middle = chunk.chunk_start_offset + chunk.chunk_length // 2
    data[middle : middle + 16] = b"\xff" * 16  # garbage inside the compressed chunk
    mcap_file.write_bytes(bytes(data))
    bag = open_bag(tmp_path / "run")  # the summary is intact: info still works
    assert bag.message_count == len(sample_messages()) and not bag.recovered
    with pytest.raises(BagFormatError, match="is damaged"):
        list(bag)
    assert goid_main(["export", str(tmp_path / "run"), "--topic", "/curriculum/stats"]) == 2
    assert "is damaged" in capsys.readouterr().err


# -- metadata.yaml of the wrong shape or size ---------------------------------------------------------------

def _talker_with(directory: Path, edit) -> Path:
    """The real talker bag with its metadata.yaml's information block changed by `edit(info)` (or text)."""
    bag = directory / "edited"
    shutil.copytree(TALKER, bag)
    path = bag / "metadata.yaml"
    path.chmod(0o644)
    if callable(edit):
        document = yaml.safe_load(path.read_text())
        edit(document["rosbag2_bagfile_information"])
        path.write_text(yaml.safe_dump(document))
    else:
        path.write_text(edit)
    return bag


@pytest.mark.parametrize("edit, text", [
    (lambda info: info.update(topics_with_message_count=[1, 2, 3]), "topics_with_message_count is not a list of"),
    (lambda info: info.update(topics_with_message_count={"a": 1}), "topics_with_message_count is not a list"),
    (lambda info: info.update(relative_file_paths="talker.mcap"), "relative_file_paths is not a list"),
    (lambda info: info.update(ros_distro=["jazzy"]), "ros_distro is not a text"),
    (lambda info: info["topics_with_message_count"][0]["topic_metadata"].update(type=5), "the type of topic"),
    (lambda info: info.update(relative_file_paths=["../outside.mcap"]), "outside the bag directory"),
    (lambda info: info.update(relative_file_paths=["/etc/passwd"]), "outside the bag directory"),
    ("rosbag2_bagfile_information: &info\n  version: 4\nother: *info\n", "it uses a YAML alias"),
])
def test_metadata_of_the_wrong_shape_is_one_line(tmp_path, capsys, edit, text):
    (tmp_path / "outside.mcap").write_bytes((TALKER / "talker.mcap").read_bytes())
    bag = _talker_with(tmp_path, edit)
    with pytest.raises(BagFormatError, match=text) as info:
        open_bag(bag)
    assert "\n" not in str(info.value)
    assert goid_main(["info", str(bag)]) == 2
    assert text in capsys.readouterr().err


def test_a_huge_metadata_file_is_refused_before_it_is_parsed(tmp_path, monkeypatch):
    from goid_curriculum.bag import reader

    monkeypatch.setattr(reader, "METADATA_MAX_BYTES", 1000)  # the talker's metadata.yaml is about 1.3 kB
    bag = _talker_with(tmp_path, lambda info: None)
    with pytest.raises(BagFormatError, match=r"more than a rosbag2 metadata file can be"):
        open_bag(bag)


def test_a_file_cut_inside_its_trailing_magic_is_not_called_complete(tmp_path, capsys):
    data = (TALKER / "talker.mcap").read_bytes()
    for cut in (1, 4, 7):
        bag = tmp_path / f"cut{cut}.mcap"
        bag.write_bytes(data[:-cut])
        opened = open_bag(bag)
        assert opened.recovered and not opened.summary_only
        assert goid_main(["info", str(bag)]) == 0
        assert "Recovered:" in capsys.readouterr().out
