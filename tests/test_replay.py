"""`goid replay`: timing logic without DDS, then a real replay to a subscriber in another process."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest
from rosbags.typesys import Stores, get_typestore

from goid_curriculum.bag.qos import LATCHED_QOS, TopicQos
from goid_curriculum.bag.reader import BagMessage, open_bag
from goid_curriculum.bag.replay import Player, PlayOptions, schedule
from goid_curriculum.bag.writer import BagWriter
from goid_curriculum.cli.main import main as goid_main

GOID = [
    sys.executable,
    "-c",
    "import sys; from goid_curriculum.cli.main import main; sys.exit(main(sys.argv[1:]))",
]
JAZZY = get_typestore(Stores.ROS2_JAZZY)
START_NS = 1_700_000_000_000_000_000
SPACING_NS = 60_000_000
CHATTER = [f"hello {i}" for i in range(12)]  # "hello 10" and "hello 11" are 17 bytes: DDS pads them to 20


def write_replay_bag(path):
    """/latched at t=0 (transient_local, depth 1), then /chatter every 60 ms, then /other."""
    string = JAZZY.types["std_msgs/msg/String"]
    with BagWriter(path) as bag:
        bag.add_topic("/latched", "std_msgs/msg/String", qos=[LATCHED_QOS])
        bag.add_topic("/chatter", "std_msgs/msg/String", qos=[TopicQos()])
        bag.add_topic("/other", "std_msgs/msg/String", qos=[TopicQos()])
        bag.write("/latched", JAZZY.serialize_cdr(string(data="latched"), "std_msgs/msg/String"), START_NS)
        for i, text in enumerate(CHATTER):
            log_ns = START_NS + (i + 1) * SPACING_NS
            bag.write("/chatter", JAZZY.serialize_cdr(string(data=text), "std_msgs/msg/String"), log_ns)
        bag.write("/other", JAZZY.serialize_cdr(string(data="x"), "std_msgs/msg/String"), log_ns + 1)
    return path


# -- timing logic, no DDS -----------------------------------------------------------------------


def _message(topic, log_ns):
    return BagMessage(topic, "std_msgs/msg/String", b"", log_ns, log_ns)


def test_schedule_orders_by_log_time_and_applies_rate_and_offset():
    messages = [_message("/a", 3_000_000_000), _message("/a", 1_000_000_000), _message("/b", 2_000_000_000)]
    due = [(t, m.log_time_ns) for t, m in schedule(messages, 1_000_000_000, PlayOptions(rate=2.0))]
    assert due == [(0.0, 1_000_000_000), (0.5, 2_000_000_000), (1.0, 3_000_000_000)]
    due = [(t, m.log_time_ns) for t, m in schedule(messages, 1_000_000_000, PlayOptions(start_offset_s=1.5))]
    assert due == [(0.5, 3_000_000_000)]


class FakePublisher:
    def __init__(self, log, topic):
        self.log, self.topic = log, topic

    def publish_raw(self, data):
        self.log.append((self.topic, bytes(data), time.monotonic()))

    def get_subscription_count(self):
        return 1


class FakeNode:
    """Just enough of a node for Player: publishers that log what they send."""

    def __init__(self):
        self.sent, self.qos = [], {}

    def create_publisher(self, msg_type, topic, qos):
        self.qos[topic] = qos
        return FakePublisher(self.sent, topic)

    def destroy_publisher(self, publisher):
        pass


def test_player_topics_offset_loop_and_qos(tmp_path):
    bag = open_bag(write_replay_bag(tmp_path / "b"))
    node = FakeNode()
    player = Player(node, bag, PlayOptions(rate=20.0, topics=("/chatter", "/latched"), start_offset_s=0.3))
    assert set(node.qos) == {"/chatter", "/latched"}
    assert node.qos["/latched"].durability.value == "transient_local" and node.qos["/latched"].depth == 1
    assert node.qos["/chatter"].durability.value == "volatile"
    player.play()
    sent = [JAZZY.deserialize_cdr(data, "std_msgs/msg/String").data for _, data, _ in node.sent]
    assert sent == CHATTER[4:]  # offset 0.3 s skips the latched message and chatter at 60..240 ms
    # loop: plays again from the start until keep_going says stop
    node = FakeNode()
    looping = Player(node, bag, PlayOptions(rate=50.0, topics=("/other",), loop=True))
    looping.play(keep_going=lambda: len(node.sent) < 3)
    assert [topic for topic, _, _ in node.sent] == ["/other"] * 3


def test_replay_bad_inputs_are_one_line_errors(tmp_path, capsys):
    bag = write_replay_bag(tmp_path / "b")
    for args, text in [
        (["--topics", "/nope"], "topic /nope is not in"),
        (["--rate", "0"], "--rate 0.0 must be > 0"),
        (["--start-offset", "-1"], "--start-offset -1.0 must be >= 0"),
        (["--wait-for-subscribers", "-2"], "--wait-for-subscribers -2.0 must be >= 0"),
    ]:
        assert goid_main(["replay", str(bag), *args]) == 2
        err = capsys.readouterr().err
        assert err.startswith("goid replay: error: ") and text in err and err.count("\n") == 1
    assert goid_main(["replay", str(tmp_path / "missing")]) == 2
    assert "does not exist" in capsys.readouterr().err


# -- a real replay over DDS ---------------------------------------------------------------------

# Subscribes to /chatter at once and to the latched topic only after the 4th chatter message,
# so the latched message (replayed at t=0) can only arrive through transient_local durability.
SUBSCRIBER = r"""
import json, sys
from goid_curriculum import ros
ros.init([])
node = ros.Node("replay_listener")
String = ros.get_type("std_msgs/msg/String")
total = int(sys.argv[1])
seen = []

def record(topic):
    def callback(data, info):
        seen.append(topic)
        row = {"topic": topic, "hex": bytes(data).hex(), "t": info.received_timestamp_ns}
        print(json.dumps(row), flush=True)
        if topic == "/chatter" and seen.count("/chatter") == 4:
            late = record("/latched")
            node.create_subscription(String, "/latched", late, ros.qos.LATCHED, raw=True, with_info=True)
        if len(seen) == total:
            ros.get_context().request_shutdown()
    return callback

node.create_subscription(String, "/chatter", record("/chatter"), ros.qos.DEFAULT, raw=True, with_info=True)
print("ready", flush=True)
ros.spin(node)
"""


@pytest.mark.parametrize("rate", [1.0, 4.0])
def test_replay_to_subscriber_same_bytes_order_and_timing(ros_env, tmp_path, rate):
    bag_dir = write_replay_bag(tmp_path / "b")
    expected = [m.data for m in open_bag(bag_dir).messages(["/chatter"], decode=False)]
    listener = subprocess.Popen(
        [sys.executable, "-c", SUBSCRIBER, str(len(CHATTER) + 1)],
        stdout=subprocess.PIPE,
        env=ros_env,
        text=True,
    )
    try:
        assert listener.stdout.readline().strip() == "ready"
        replay = subprocess.run(
            [
                *GOID,
                "replay",
                str(bag_dir),
                "--rate",
                str(rate),
                "--topics",
                "/chatter",
                "/latched",
                "--wait-for-subscribers",
                "10",
            ],
            capture_output=True,
            text=True,
            env=ros_env,
            timeout=60,
        )
        assert replay.returncode == 0, replay.stderr
        out, _ = listener.communicate(timeout=20)
    finally:
        if listener.poll() is None:
            listener.kill()
            listener.wait()
    received = [json.loads(line) for line in out.splitlines()]
    chatter = [r for r in received if r["topic"] == "/chatter"]
    latched = [r for r in received if r["topic"] == "/latched"]
    # same bytes, same order (DDS pads CDR payloads to a multiple of 4 with zeros)
    assert [bytes.fromhex(r["hex"]) for r in chatter] == [
        data + b"\0" * (-len(data) % 4) for data in expected
    ]
    # latched stays latched: a subscriber that joined after it was sent still got it
    assert [JAZZY.deserialize_cdr(bytes.fromhex(r["hex"]), "std_msgs/msg/String").data for r in latched] == [
        "latched"
    ]
    # timing: gaps between arrivals follow the recorded gaps divided by the rate
    arrivals = [(r["t"] - chatter[0]["t"]) / 1e9 for r in chatter]
    wanted = [i * SPACING_NS / rate / 1e9 for i in range(len(chatter))]
    errors = [abs(a - w) for a, w in zip(arrivals, wanted)]
    assert max(errors) < 0.05, list(zip(arrivals, wanted))
