"""Record a live graph running in another process; read the bag back with rosbags and mcap.

The publisher peer and the recorder (`goid record`) are separate OS processes on loopback DDS in
the test's own domain. The expected content is plain data (RECIPE below), so the check does not
reuse the code that wrote the bag.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from rosbag2_record import check_final_record, decode_bag_metadata, rosbag2_records
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from goid_curriculum.bag.info import describe_bag
from goid_curriculum.bag.reader import open_bag

GOID = [
    sys.executable,
    "-c",
    "import sys; from goid_curriculum.cli.main import main; sys.exit(main(sys.argv[1:]))",
]
JAZZY = get_typestore(Stores.ROS2_JAZZY)

GOALS = [[0.5, -1.0], [1.5, 2.0], [-3.0, 0.25], [4.0, 4.0]]
SUCCESS = [1.0, 0.0, 1.0, 0.0]
CHATTER = [f"hello {i}" for i in range(20)]
POSES = [(0.1 * i, -0.2 * i, 0.0) for i in range(5)]
STATS = [{"iteration": str(i), "coverage": f"{0.1 * i:.1f}"} for i in range(3)]

# The peer: a latched goal cloud published before the recorder starts, then on "go" a burst of
# String, PoseStamped and DiagnosticArray messages and samples of a type nobody knows.
PEER = r"""
import json, sys, time
import numpy as np
from cyclonedds.idl import make_idl_struct
from cyclonedds.idl.types import int32
from cyclonedds.pub import DataWriter
from cyclonedds.topic import Topic
from goid_curriculum import ros
from goid_curriculum.common.pointcloud import goals_to_cloud

recipe = json.loads(sys.argv[1])
ros.init([])
node = ros.Node("graph_peer")
T = ros.get_type
goals = node.create_publisher(T("sensor_msgs/msg/PointCloud2"), "/curriculum/goals", ros.qos.LATCHED)
goals.publish(goals_to_cloud(np.array(recipe["goals"]), attributes={"success": np.array(recipe["success"])}))
chatter = node.create_publisher(T("std_msgs/msg/String"), "/chatter", ros.qos.DEFAULT)
pose = node.create_publisher(T("geometry_msgs/msg/PoseStamped"), "/sim/agent_pose", ros.qos.DEFAULT)
stats = node.create_publisher(T("diagnostic_msgs/msg/DiagnosticArray"), "/curriculum/stats", ros.qos.DEFAULT)
hidden = node.create_publisher(T("std_msgs/msg/String"), "/_hidden/x", ros.qos.DEFAULT)

Bar_ = make_idl_struct("Bar_", "foo_msgs.msg.dds_.Bar_", {"value": int32})
unknown = DataWriter(node.context.participant, Topic(node.context.participant, "rt/foo", Bar_))
print("ready", flush=True)
sys.stdin.readline()
# The recorder has created its readers; wait until our writers have matched them too, or the first
# volatile samples can go out before the match (as with any DDS subscriber that just appeared).
for publisher in (chatter, pose, stats):
    assert publisher.wait_for_subscribers(1, timeout_sec=20.0), publisher
for i, text in enumerate(recipe["chatter"]):
    chatter.publish(T("std_msgs/msg/String")(data=text))
    if i < len(recipe["poses"]):
        msg = T("geometry_msgs/msg/PoseStamped")()
        msg.header.frame_id = "map"
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = recipe["poses"][i]
        msg.pose.orientation.w = 1.0
        pose.publish(msg)
    if i < len(recipe["stats"]):
        status = T("diagnostic_msgs/msg/DiagnosticStatus")(name="curriculum", message="ok", values=[
            T("diagnostic_msgs/msg/KeyValue")(key=k, value=v) for k, v in recipe["stats"][i].items()])
        stats.publish(T("diagnostic_msgs/msg/DiagnosticArray")(status=[status]))
    unknown.write(Bar_(value=i))
    hidden.publish(T("std_msgs/msg/String")(data="hidden"))
    time.sleep(0.01)
for pub in (chatter, pose, stats):
    pub._writer.wait_for_acks(2_000_000_000)
print("done", flush=True)
sys.stdin.readline()
"""

RECIPE = json.dumps({"goals": GOALS, "success": SUCCESS, "chatter": CHATTER, "poses": POSES, "stats": STATS})
EXPECTED_TOPICS = ("/chatter", "/curriculum/goals", "/sim/agent_pose", "/curriculum/stats")


def wait_for_lines(stream, wanted: set[str], timeout_s: float, seen: list[str]) -> None:
    """Read lines until each wanted text appeared in one of them (or fail after timeout_s)."""
    deadline = time.monotonic() + timeout_s
    missing = set(wanted)
    while missing:
        assert time.monotonic() < deadline, f"never saw {missing}; got:\n" + "".join(seen)
        line = stream.readline()
        if not line:
            raise AssertionError("process ended; output:\n" + "".join(seen))
        seen.append(line)
        missing = {text for text in missing if text not in line}


def test_record_live_graph_and_read_back_with_two_readers(ros_env, tmp_path):
    bag_dir = tmp_path / "run"
    peer = subprocess.Popen(
        [sys.executable, "-c", PEER, RECIPE],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        env=ros_env,
        text=True,
    )
    recorder = None
    try:
        assert peer.stdout.readline().strip() == "ready"
        recorder = subprocess.Popen(
            [*GOID, "record", str(bag_dir)], stderr=subprocess.PIPE, env=ros_env, text=True
        )
        log: list[str] = []
        wait_for_lines(recorder.stderr, {f"recording {t} " for t in EXPECTED_TOPICS}, 20, log)
        peer.stdin.write("go\n")
        peer.stdin.flush()
        assert peer.stdout.readline().strip() == "done"
        time.sleep(0.3)
        recorder.send_signal(signal.SIGINT)
        rest = recorder.communicate(timeout=15)[1]
        log.append(rest)
        assert recorder.returncode == 0, "".join(log)
    finally:
        for proc in (peer, recorder):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()
    text = "".join(log)
    # the unknown type is reported once and skipped; hidden topics are left out like ros2 bag -a
    assert text.count("not recording /foo: type foo_msgs/msg/Bar is unknown") == 1, text
    assert "/_hidden/x" not in text

    # -- reader 1: rosbags AnyReader, typed messages compared with the recipe ---------------
    by_topic: dict[str, list] = {}
    with AnyReader([bag_dir], default_typestore=JAZZY) as reader:
        connections = {c.topic: c for c in reader.connections}
        assert set(EXPECTED_TOPICS) <= set(connections) and "/foo" not in connections
        for connection, log_ns, raw in reader.messages():
            by_topic.setdefault(connection.topic, []).append(
                (log_ns, reader.deserialize(raw, connection.msgtype))
            )
    assert [m.data for _, m in by_topic["/chatter"]] == CHATTER
    poses = [m.pose for _, m in by_topic["/sim/agent_pose"]]
    assert [(p.position.x, p.position.y, p.position.z, p.orientation.w) for p in poses] == [
        (*xyz, 1.0) for xyz in POSES
    ]
    stats = [{kv.key: kv.value for kv in m.status[0].values} for _, m in by_topic["/curriculum/stats"]]
    assert stats == STATS and by_topic["/curriculum/stats"][0][1].status[0].name == "curriculum"
    ((_, cloud),) = by_topic["/curriculum/goals"]  # latched before the recorder started: still recorded
    offsets = {f.name: f.offset for f in cloud.fields}
    assert cloud.width == len(GOALS) and all(f.datatype == 7 for f in cloud.fields)
    rows = np.frombuffer(cloud.data.tobytes(), dtype=np.uint8).reshape(cloud.width, cloud.point_step)
    column = lambda name: rows[:, offsets[name] : offsets[name] + 4].copy().view("<f4").ravel()  # noqa: E731
    assert np.array_equal(np.stack([column("x"), column("y")], axis=1), np.array(GOALS, dtype=np.float32))
    assert column("success").tolist() == SUCCESS
    goals_qos = connections["/curriculum/goals"].ext.offered_qos_profiles[0]
    assert goals_qos.durability.name == "TRANSIENT_LOCAL" and goals_qos.depth == 1
    assert connections["/chatter"].ext.offered_qos_profiles[0].durability.name == "VOLATILE"

    # -- reader 2: the mcap library, raw records and file layout ------------------------------
    with open(bag_dir / "run_0.mcap", "rb") as f:
        mcap = make_reader(f)
        assert mcap.get_header().profile == "ros2"
        summary = mcap.get_summary()
        raw = [(c.topic, s.name, m) for s, c, m in mcap.iter_messages()]
    assert summary.statistics.message_count == len(raw)
    chatter_raw = [m for topic, _, m in raw if topic == "/chatter"]
    assert [JAZZY.deserialize_cdr(m.data, "std_msgs/msg/String").data for m in chatter_raw] == CHATTER
    for _topic, _name, message in raw:
        # log time = receive time, publish time = DDS source timestamp (same clock, same host)
        assert 0 <= message.log_time - message.publish_time < 5_000_000_000
    for channel in summary.channels.values():
        schema = summary.schemas[channel.schema_id]
        assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
        assert schema.data.decode() == JAZZY.generate_msgdef(schema.name, ros_version=2)[0]
        assert channel.metadata["topic_type_hash"] == JAZZY.hash_rihs01(schema.name)
        assert yaml.safe_load(channel.metadata["offered_qos_profiles"])
    # every field of the rosbags view equals the mcap view (same bytes, same times)
    with AnyReader([bag_dir], default_typestore=JAZZY) as reader:
        assert [(c.topic, t, bytes(d)) for c, t, d in reader.messages()] == [
            (topic, m.log_time, bytes(m.data)) for topic, _, m in raw
        ]
    info = yaml.safe_load((bag_dir / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["message_count"] == len(raw)
    # the MCAP `rosbag2` record, alone: a bare BagMetadata as `ros2 bag play` on Jazzy decodes it
    record = check_final_record(bag_dir / "run_0.mcap")
    assert record["message_count"] == len(raw)
    assert {t["topic_metadata"]["name"] for t in record["topics_with_message_count"]} >= set(EXPECTED_TOPICS)


KILL_PEER = r"""
import sys, time
from goid_curriculum import ros
ros.init([])
node = ros.Node("steady_peer")
String = ros.get_type("std_msgs/msg/String")
pub = node.create_publisher(String, "/count", ros.qos.DEFAULT)
print("ready", flush=True)
i = 0
while True:
    pub.publish(String(data=str(i)))
    i += 1
    time.sleep(0.002)
"""


def test_sigkill_recorder_leaves_bag_readable_to_last_chunk(ros_env, tmp_path):
    bag_dir = tmp_path / "killed"
    peer = subprocess.Popen([sys.executable, "-c", KILL_PEER], stdout=subprocess.PIPE, env=ros_env, text=True)
    recorder = None
    try:
        assert peer.stdout.readline().strip() == "ready"
        recorder = subprocess.Popen(
            [*GOID, "record", str(bag_dir), "--include", "^/count$"],
            stderr=subprocess.PIPE,
            env=ros_env,
            text=True,
        )
        wait_for_lines(recorder.stderr, {"recording /count "}, 20, [])
        mcap_file = bag_dir / "killed_0.mcap"
        deadline = time.monotonic() + 15
        # wait for a few timed flushes (1 s interval) to reach the disk, then kill without warning
        while mcap_file.stat().st_size < 4000 and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(1.2)
        recorder.send_signal(signal.SIGKILL)
        recorder.wait(timeout=10)
    finally:
        for proc in (peer, recorder):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()
    assert not (bag_dir / "metadata.yaml").exists()
    bag = open_bag(bag_dir)
    assert bag.recovered and list(bag.topics) == ["/count"]
    values = [int(m.message.data) for m in bag]
    assert len(values) >= 50 and bag.message_count == len(values)
    # every message up to the last chunk: consecutive, none missing in the middle
    assert values == list(range(values[0], values[0] + len(values)))
    assert "Recovered:" in describe_bag(bag)
    # the killed file keeps the record written when it was opened (as a killed rosbag2 does): a valid
    # BagMetadata of no messages yet; the final one (counts) is written only by a clean stop
    (opening,) = rosbag2_records(bag_dir / "killed_0.mcap")
    opened = decode_bag_metadata(opening)
    assert opened["version"] == 9 and opened["storage_identifier"] == "mcap" and opened["message_count"] == 0
    assert opened["relative_file_paths"] == ["killed_0.mcap"]
    result = subprocess.run([*GOID, "info", str(bag_dir)], capture_output=True, text=True, env=ros_env)
    assert (
        result.returncode == 0
        and f"{len(values)} messages read up to the last complete chunk" in result.stdout
    )


def test_record_refuses_existing_output_and_bad_regex(ros_env, tmp_path):
    (tmp_path / "exists").mkdir()
    result = subprocess.run(
        [*GOID, "record", str(tmp_path / "exists")], capture_output=True, text=True, env=ros_env
    )
    assert result.returncode == 2 and "already exists" in result.stderr and "Traceback" not in result.stderr
    result = subprocess.run(
        [*GOID, "record", str(tmp_path / "new"), "--include", "(unclosed"],
        capture_output=True,
        text=True,
        env=ros_env,
    )
    assert (
        result.returncode == 2 and "--include '(unclosed' is not a valid regular expression" in result.stderr
    )
    assert result.stderr.count("\n") == 1 and not Path(tmp_path / "new").exists()


@pytest.mark.parametrize(
    "signals",
    [("SIGINT", "SIGINT"), ("SIGINT", "SIGINT", "SIGINT"), ("SIGINT", "SIGTERM")],
    ids=["2xINT", "3xINT", "INT+TERM"],
)
def test_repeated_signals_still_finish_the_bag(ros_env, tmp_path, signals):
    """A Ctrl-C under `ros2 launch` is two SIGINTs (the terminal's, launch's): the bag is finished anyway.

    The recorder_node process also creates its output's missing parents (`bags/launch/` here).
    """
    bag_dir = tmp_path / "bags" / "launch" / "run"
    peer = subprocess.Popen([sys.executable, "-c", KILL_PEER], stdout=subprocess.PIPE, env=ros_env, text=True)
    recorder = None
    try:
        assert peer.stdout.readline().strip() == "ready"
        recorder = subprocess.Popen(
            [sys.executable, "-m", "goid_curriculum.bag.recorder_node", "--output", str(bag_dir)],
            stderr=subprocess.PIPE,
            env=ros_env,
            text=True,
        )
        log: list[str] = []
        wait_for_lines(recorder.stderr, {"recording /count "}, 20, log)
        time.sleep(0.3)  # messages keep arriving while the signals come
        first, first_ns = time.monotonic(), time.time_ns()
        for i, name in enumerate(signals):
            if i:
                time.sleep(0.02)
            recorder.send_signal(getattr(signal, name))
        rest = recorder.communicate(timeout=15)[1]
        elapsed = time.monotonic() - first
        log.append(rest)
    finally:
        for proc in (peer, recorder):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()
    text = "".join(log)
    assert recorder.returncode == 0 and "Traceback" not in text, text
    assert elapsed < 2.0, f"stopped {elapsed:.2f} s after the first signal"
    info = yaml.safe_load((bag_dir / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    with AnyReader([bag_dir], default_typestore=JAZZY) as reader:
        values = [
            int(reader.deserialize(raw, c.msgtype).data) for c, _, raw in reader.messages() if c.topic == "/count"
        ]
    assert len(values) > 10 and values == list(range(values[0], values[0] + len(values)))
    # The peer was still on the graph: the recorder recorded on after the signal (as it does for the
    # learner's last checkpoint under a terminal Ctrl-C), then stopped by itself in time.
    with AnyReader([bag_dir], default_typestore=JAZZY) as reader:
        last_ns = max(timestamp for c, timestamp, _ in reader.messages() if c.topic == "/count")
    assert last_ns > first_ns + 0.5e9, "no message recorded after the signal"
    record = check_final_record(bag_dir / "run_0.mcap")  # summary present, counts agree with metadata.yaml
    assert record == info and not open_bag(bag_dir).recovered


def test_topics_appearing_after_the_start_are_recorded(ros_env, tmp_path):
    # The recorder considers the graph only when its publications change: a topic that appears
    # later, and a later publisher offering less (best effort), must still be picked up.
    from goid_curriculum import ros
    from goid_curriculum.bag.recorder import Recorder

    ros.init([])
    string_type = ros.get_type("std_msgs/msg/String")
    node = ros.Node("recorder")
    recorder = Recorder(node, tmp_path / "bag", include=["/late"], discovery_period_s=0.02)
    recorder.start()
    spinning = threading.Event()
    spinning.set()

    def spin() -> None:  # the recorder's samples arrive through its node's callbacks
        while spinning.is_set():
            ros.spin_once(node, timeout_sec=0.05)

    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    try:
        time.sleep(0.3)  # several polls of an unchanged graph
        assert recorder.topics == {}
        reliable = ros.Node("reliable_talker").create_publisher(string_type, "/late", ros.qos.DEFAULT)

        def wait_until(condition) -> bool:
            deadline = time.monotonic() + 10.0
            while not condition() and time.monotonic() < deadline:
                time.sleep(0.02)
            return condition()

        assert wait_until(lambda: recorder.topics == {"/late": "std_msgs/msg/String"})
        assert reliable.wait_for_subscribers(1, timeout_sec=5.0)
        reliable.publish(string_type(data="reliable"))
        best_effort = ros.Node("best_effort_talker").create_publisher(string_type, "/late", ros.qos.SENSOR_DATA)
        # Re-subscribed as best effort so that both publishers match.
        assert wait_until(lambda: best_effort.get_subscription_count() == 1)
        best_effort.publish(string_type(data="best effort"))
        time.sleep(0.3)
    finally:
        spinning.clear()
        spinner.join(timeout=5.0)
        recorder.stop()
    with open_bag(tmp_path / "bag") as bag:
        received = [item.message.data for item in bag.messages(["/late"])]
    assert "best effort" in received and "reliable" in received
