"""Other people's bags: types this package does not know, older versions of known ones, service events.

Every bag here is written by the `mcap` library as another ROS 2 recorder would write it (rosbag2's
`ros2msg` schema text, CDR messages), and every message is serialized by an independent rosbags
typestore built from that same text, never by this package. Each test is the hostile case first:
what used to fail (wrong decode, a TypesysError traceback, a skipped topic, a damaged file reported
as fine) and then what must happen now.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer as McapWriter
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.base import Nodetype

from goid_curriculum.bag.reader import BagError, BagFormatError, open_bag
from goid_curriculum.bag.replay import Player, PlayOptions, ReplayError
from goid_curriculum.bag.writer import BagWriter
from goid_curriculum.cli.main import main as goid_main

GOID = [
    sys.executable,
    "-c",
    "import sys; from goid_curriculum.cli.main import main; sys.exit(main(sys.argv[1:]))",
]
INTERFACES = Path(__file__).resolve().parents[1] / "interfaces"
TALKER = Path(__file__).resolve().parent / "data" / "ros2-bags" / "talker"
JAZZY = get_typestore(Stores.ROS2_JAZZY)
DELIMITER = "=" * 80
START_NS = 1_700_000_000_000_000_000

# sensor_msgs/msg/Range as ROS 2 Humble defines it (no `variance`: Jazzy added it), in rosbag2's
# ros2msg form with the comments a real .msg file has.
OLD_RANGE = f"""\
# Single range reading from an active ranger that emits energy and reports
# one range reading that is valid along an arc at the distance measured.

std_msgs/Header header  # timestamp in the header is the time the ranger
                        # returned the distance reading

# Radiation type enums
uint8 ULTRASOUND=0
uint8 INFRARED=1

uint8 radiation_type    # the type of radiation used by the sensor [enum]
float32 field_of_view   # the size of the arc that the distance reading is valid for [rad]
float32 min_range       # minimum range value [m]
float32 max_range       # maximum range value [m]
float32 range           # range data [m]
{DELIMITER}
MSG: std_msgs/Header
# Standard metadata for higher-level stamped data types.
builtin_interfaces/Time stamp
string frame_id
{DELIMITER}
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""

# A made-up package nobody registered, with a nested type of its own.
THING = f"""\
string label
float64[] values
my_pkg/Part part
{DELIMITER}
MSG: my_pkg/Part
int32 id
uint8[4] code
"""

# Jazzy's rosbag2 stores a service event topic's schema as the .srv text after an `SRV:` line.
ADD_TWO_INTS_EVENT = f"""\
{DELIMITER}
SRV: example_interfaces/srv/AddTwoInts
int64 a
int64 b
---
int64 sum
"""

# The Event message rosidl generates for a service, as .msg text under a msg name: an independent
# serializer for the bytes (CDR holds no type names, so the bytes are those of pkg/srv/X_Event).
EVENT_MSG = """\
service_msgs/ServiceEventInfo info
{pkg}/{name}_Request[<=1] request
{pkg}/{name}_Response[<=1] response
"""


def oracle(definitions: dict[str, str], base: Stores = Stores.ROS2_JAZZY):
    """A rosbags typestore (`base`, then the given `{name: .msg text}`), for serializing."""
    store = get_typestore(base)
    for name, text in definitions.items():
        types = get_types_from_msg(text, name)
        store.register({key: value for key, value in types.items() if key not in store.fielddefs})
    return store


def filled(store, name: str, **values):
    """A rosbags message of `name` with `values`; every other field empty (0, "", [] or a nested empty one)."""

    def empty(desc):
        kind, detail = desc
        if kind == Nodetype.NAME:
            return filled(store, detail)
        if kind == Nodetype.BASE:
            return {"bool": False, "string": ""}.get(detail[0], 0.0 if detail[0].startswith("float") else 0)
        if kind == Nodetype.SEQUENCE and detail[0][0] == Nodetype.BASE and detail[0][1][0] != "string":
            return np.zeros(0, np.uint8)  # no elements: the declared type decides the bytes
        return []

    fields = {field: values[field] if field in values else empty(desc) for field, desc in store.fielddefs[name][1]}
    return store.types[name](**fields)


def stamp(sec: int):
    return JAZZY.types["std_msgs/msg/Header"](
        stamp=JAZZY.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=5), frame_id="sonar"
    )


def write_mcap(path: Path, topics: dict[str, tuple[str, str]], messages: list[tuple[str, bytes]]) -> Path:
    """A bare .mcap as another recorder writes it: `{topic: (type, schema text)}`, then (topic, CDR) in order."""
    with open(path, "wb") as stream:
        writer = McapWriter(stream)
        writer.start(profile="ros2", library="someone else's recorder")
        channels = {}
        for topic, (msgtype, text) in topics.items():
            schema_id = writer.register_schema(name=msgtype, encoding="ros2msg", data=text.encode())
            channels[topic] = writer.register_channel(topic=topic, message_encoding="cdr", schema_id=schema_id)
        for index, (topic, data) in enumerate(messages):
            log_ns = START_NS + index * 50_000_000
            writer.add_message(channel_id=channels[topic], log_time=log_ns, data=data, publish_time=log_ns)
        writer.finish()
    return path


def old_ranges() -> list[bytes]:
    store = oracle({"sensor_msgs/msg/Range": OLD_RANGE}, base=Stores.EMPTY)  # nothing but the bag's text
    old_range = store.types["sensor_msgs/msg/Range"]
    return [
        bytes(
            store.serialize_cdr(
                old_range(
                    header=stamp(i),
                    radiation_type=1,
                    field_of_view=0.1,
                    min_range=0.02,
                    max_range=4.0,
                    range=1.5 + i,
                ),
                "sensor_msgs/msg/Range",
            )
        )
        for i in range(3)
    ]


def jsonl(capsys) -> list[dict]:
    return [json.loads(line) for line in capsys.readouterr().out.splitlines()]


# -- 1. the bag's own schema decodes, not the built-in definition of the same name ---------------


def test_an_old_range_without_variance_decodes_with_the_schema_the_bag_stores(tmp_path, capsys):
    new_range = JAZZY.types["sensor_msgs/msg/Range"]
    jazzy_data = bytes(
        JAZZY.serialize_cdr(
            new_range(
                header=stamp(9),
                radiation_type=0,
                field_of_view=0.5,
                min_range=0.1,
                max_range=2.0,
                range=0.75,
                variance=0.25,
            ),
            "sensor_msgs/msg/Range",
        )
    )
    old = old_ranges()
    bag_file = write_mcap(
        tmp_path / "humble.mcap",
        {
            "/range": ("sensor_msgs/msg/Range", OLD_RANGE),
            "/range_jazzy": ("sensor_msgs/msg/Range", JAZZY.generate_msgdef("sensor_msgs/msg/Range", ros_version=2)[0]),
        },
        [("/range", data) for data in old] + [("/range_jazzy", jazzy_data)],
    )
    # The hostile part: Humble's bytes are 4 short of Jazzy's Range, the built-in definition cannot read them.
    with pytest.raises(Exception):  # noqa: B017, PT011 - rosbags raises some decoding error
        JAZZY.deserialize_cdr(old[0], "sensor_msgs/msg/Range")

    bag = open_bag(bag_file)
    assert bag.topics["/range"].type == "sensor_msgs/msg/Range"
    ranges = [m.message for m in bag.messages(["/range"])]
    assert [r.range for r in ranges] == [1.5, 2.5, 3.5]
    assert [r.header.stamp.sec for r in ranges] == [0, 1, 2] and ranges[0].header.frame_id == "sonar"
    assert ranges[0].radiation_type == 1 and ranges[0].max_range == 4.0
    assert not hasattr(ranges[0], "variance")
    # Both versions of the type coexist in one bag: the Jazzy topic still has its variance.
    (jazzy,) = [m.message for m in bag.messages(["/range_jazzy"])]
    assert (jazzy.range, jazzy.variance) == (0.75, 0.25)

    assert goid_main(["export", str(bag_file), "--topic", "/range", "--format", "jsonl"]) == 0
    rows = jsonl(capsys)
    assert [row["range"] for row in rows] == [1.5, 2.5, 3.5]
    assert rows[0]["header.frame_id"] == "sonar" and "variance" not in rows[0]
    assert goid_main(["export", str(bag_file), "--topic", "/range_jazzy", "--format", "jsonl"]) == 0
    assert jsonl(capsys)[0]["variance"] == 0.25


# -- 2. service event topics ---------------------------------------------------------------------


def add_two_ints_events() -> list[bytes]:
    store = oracle(
        {
            "example_interfaces/msg/AddTwoInts_Request": "int64 a\nint64 b\n",
            "example_interfaces/msg/AddTwoInts_Response": "int64 sum\n",
            "example_interfaces/msg/AddTwoInts_Event": EVENT_MSG.format(pkg="example_interfaces", name="AddTwoInts"),
        }
    )
    t = store.types
    info = t["service_msgs/msg/ServiceEventInfo"]
    gid = np.arange(16, dtype=np.uint8)
    request = info(
        event_type=1, stamp=t["builtin_interfaces/msg/Time"](sec=3, nanosec=0), client_gid=gid, sequence_number=7
    )
    response = info(
        event_type=2, stamp=t["builtin_interfaces/msg/Time"](sec=4, nanosec=0), client_gid=gid, sequence_number=7
    )
    event = t["example_interfaces/msg/AddTwoInts_Event"]
    name = "example_interfaces/msg/AddTwoInts_Event"
    return [
        bytes(
            store.serialize_cdr(
                event(info=request, request=[t["example_interfaces/msg/AddTwoInts_Request"](a=2, b=3)], response=[]),
                name,
            )
        ),
        bytes(
            store.serialize_cdr(
                event(info=response, request=[], response=[t["example_interfaces/msg/AddTwoInts_Response"](sum=5)]),
                name,
            )
        ),
    ]


def evaluate_event() -> bytes:
    request_text, response_text = (INTERFACES / "srv" / "Evaluate.srv").read_text().split("---\n")
    store = oracle(
        {
            "goid_interfaces/msg/Evaluate_Request": request_text,
            "goid_interfaces/msg/Evaluate_Response": response_text,
            "goid_interfaces/msg/Evaluate_Event": EVENT_MSG.format(pkg="goid_interfaces", name="Evaluate"),
        }
    )
    t = store.types
    info = t["service_msgs/msg/ServiceEventInfo"](
        event_type=3,
        stamp=t["builtin_interfaces/msg/Time"](sec=8, nanosec=0),
        client_gid=np.zeros(16, np.uint8),
        sequence_number=1,
    )
    response = filled(store, "goid_interfaces/msg/Evaluate_Response", ok=True, success=np.array([0.5, 1.0], np.float32))
    event = t["goid_interfaces/msg/Evaluate_Event"](info=info, request=[], response=[response])
    return bytes(store.serialize_cdr(event, "goid_interfaces/msg/Evaluate_Event"))


def test_service_event_topics_decode_as_rosidls_event_type(tmp_path, capsys):
    bag_file = write_mcap(
        tmp_path / "services.mcap",
        {
            "/add_two_ints/_service_event": ("example_interfaces/srv/AddTwoInts_Event", ADD_TWO_INTS_EVENT),
            # A bare .srv text, no `SRV:` line: the form other tools store.
            "/sim/evaluate/_service_event": (
                "goid_interfaces/srv/Evaluate_Event",
                (INTERFACES / "srv" / "Evaluate.srv").read_text(),
            ),
        },
        [("/add_two_ints/_service_event", data) for data in add_two_ints_events()]
        + [("/sim/evaluate/_service_event", evaluate_event())],
    )
    bag = open_bag(bag_file)
    sent, replied = [m.message for m in bag.messages(["/add_two_ints/_service_event"])]
    assert sent.info.event_type == 1 and sent.info.sequence_number == 7
    assert list(sent.info.client_gid) == list(range(16))
    assert [(r.a, r.b) for r in sent.request] == [(2, 3)] and sent.response == []
    assert replied.request == [] and [r.sum for r in replied.response] == [5]
    (evaluated,) = [m.message for m in bag.messages(["/sim/evaluate/_service_event"])]
    assert evaluated.response[0].ok and list(evaluated.response[0].success) == [0.5, 1.0]

    assert goid_main(["export", str(bag_file), "--topic", "/add_two_ints/_service_event", "--format", "jsonl"]) == 0
    rows = jsonl(capsys)
    assert rows[0]["request"] == [{"a": 2, "b": 3}] and rows[0]["info.sequence_number"] == 7
    assert rows[1]["response"] == [{"sum": 5}]
    assert goid_main(["export", str(bag_file), "--topic", "/sim/evaluate/_service_event", "--format", "jsonl"]) == 0
    assert jsonl(capsys)[0]["response"][0]["success"] == [0.5, 1.0]


@pytest.mark.parametrize(
    ("schema", "data", "says"),
    [
        ("int64[ a\n---\nint64 sum\n", bytes(12), "cannot be read"),  # not .srv text
        ("int64 a\n---\nmy_pkg/Missing sum\n", bytes(12), "names my_pkg/msg/Missing"),  # a dependency left out
        ("int64 a\n---\nint64 sum\n", b"\x00\x01\x00\x00" + bytes(8), "does not decode"),  # bytes cut short
    ],
)
def test_an_undecodable_service_event_is_one_line_naming_topic_and_type(tmp_path, capsys, schema, data, says):
    topic, msgtype = "/broken/_service_event", "my_pkg/srv/Broken_Event"
    bag_file = write_mcap(tmp_path / "broken.mcap", {topic: (msgtype, schema)}, [(topic, data)])
    bag = open_bag(bag_file)
    with pytest.raises(BagError, match=says) as info:
        list(bag.messages())
    assert "\n" not in str(info.value) and topic in str(info.value) and msgtype in str(info.value)
    assert goid_main(["export", str(bag_file), "--topic", topic]) == 2
    err = capsys.readouterr().err
    assert err.startswith("goid export: error: ") and err.count("\n") == 1 and topic in err and msgtype in err
    # --verify names it too, as a failure of the bag (exit 1), not of the command line
    assert goid_main(["info", "--verify", str(bag_file)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("goid info: error: ") and err.count("\n") == 1 and says in err


# -- 3. replay publishes any type the bag defines ------------------------------------------------


def test_replay_publishes_types_the_runtime_did_not_know(ros_env, tmp_path):
    from goid_curriculum import ros

    thing_store = oracle({"my_pkg/msg/Thing": THING})
    thing = thing_store.types["my_pkg/msg/Thing"](
        label="first",
        values=np.array([1.0, 2.5]),
        part=thing_store.types["my_pkg/msg/Part"](id=42, code=np.array([1, 2, 3, 4], np.uint8)),
    )
    thing_data = bytes(thing_store.serialize_cdr(thing, "my_pkg/msg/Thing"))
    old = old_ranges()
    events = add_two_ints_events()
    topics = {
        "/thing": ("my_pkg/msg/Thing", THING),
        "/range": ("sensor_msgs/msg/Range", OLD_RANGE),
        "/add_two_ints/_service_event": ("example_interfaces/srv/AddTwoInts_Event", ADD_TWO_INTS_EVENT),
    }
    bag_file = write_mcap(
        tmp_path / "foreign.mcap",
        topics,
        [("/thing", thing_data)]
        + [("/range", data) for data in old]
        + [("/add_two_ints/_service_event", data) for data in events],
    )
    # The listener knows these types only as the bag defines them (a Humble node, someone's package).
    from goid_curriculum.ros.definitions import parse_schema
    from goid_curriculum.ros.typesys import register_definitions

    ros.init([])
    node = ros.Node("foreign_listener")
    received: dict[str, list[bytes]] = {topic: [] for topic in topics}
    for topic, (msgtype, text) in topics.items():
        msg_class = ros.get_type(register_definitions(parse_schema(msgtype, text), msgtype))
        node.create_subscription(msg_class, topic, received[topic].append, 10, raw=True)
    replay = subprocess.Popen(
        [*GOID, "replay", str(bag_file), "--rate", "5", "--wait-for-subscribers", "10"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=ros_env,
    )
    try:
        deadline = time.monotonic() + 60
        while sum(map(len, received.values())) < 6 and time.monotonic() < deadline and replay.poll() is None:
            ros.spin_once(node, timeout_sec=0.1)
        end = time.monotonic() + 2
        while sum(map(len, received.values())) < 6 and time.monotonic() < end:
            ros.spin_once(node, timeout_sec=0.1)
        _, err = replay.communicate(timeout=30)
    finally:
        if replay.poll() is None:
            replay.kill()
            replay.wait()
    assert replay.returncode == 0, err
    assert "not replaying" not in err, err
    # The bytes on the wire are the recorded ones (DDS pads a payload to a multiple of 4 with zeros).
    padded = [data + b"\0" * (-len(data) % 4) for data in old]
    assert [bytes(data) for data in received["/range"]] == padded
    (wire,) = received["/thing"]
    got = thing_store.deserialize_cdr(bytes(wire), "my_pkg/msg/Thing")
    assert got.label == "first" and list(got.values) == [1.0, 2.5] and got.part.id == 42
    assert list(got.part.code) == [1, 2, 3, 4]
    assert [bytes(data)[: len(e)] for data, e in zip(received["/add_two_ints/_service_event"], events)] == events
    node.destroy_node()


def test_a_write_dds_refuses_is_one_line_naming_the_topic_and_exit_1(ros_env, tmp_path):
    # Jazzy's Range schema, Humble's bytes (4 short): Cyclone refuses the write (code -3).
    jazzy_text = JAZZY.generate_msgdef("sensor_msgs/msg/Range", ros_version=2)[0]
    bag_file = write_mcap(
        tmp_path / "mislabelled.mcap",
        {"/range": ("sensor_msgs/msg/Range", jazzy_text)},
        [("/range", data) for data in old_ranges()],
    )
    result = subprocess.run(
        [*GOID, "replay", str(bag_file), "--rate", "20"], capture_output=True, text=True, env=ros_env, timeout=60
    )
    assert result.returncode == 1, result.stderr
    assert "Traceback" not in result.stderr
    (line,) = [line for line in result.stderr.splitlines() if "error" in line.lower()]
    assert line.startswith("goid replay: error: ") and "/range" in line and "--topics" in line
    assert "code -3" in line


def test_player_turns_a_failed_write_into_a_replay_error(tmp_path):
    """The same without DDS: the publisher raises as write_raw does, the player names the topic."""

    class RefusingPublisher:
        def publish_raw(self, data):
            raise RuntimeError("DDS write failed on rt/thing (code -3)")

        def get_subscription_count(self):
            return 1

    class Node:
        def create_publisher(self, msg_type, topic, qos):
            return RefusingPublisher()

    thing_store = oracle({"my_pkg/msg/Thing": THING})
    data = bytes(
        thing_store.serialize_cdr(
            thing_store.types["my_pkg/msg/Thing"](
                label="x",
                values=np.zeros(0),
                part=thing_store.types["my_pkg/msg/Part"](id=1, code=np.zeros(4, np.uint8)),
            ),
            "my_pkg/msg/Thing",
        )
    )
    bag = open_bag(write_mcap(tmp_path / "t.mcap", {"/thing": ("my_pkg/msg/Thing", THING)}, [("/thing", data)]))
    player = Player(Node(), bag, PlayOptions(rate=100.0))
    assert set(player.publishers) == {"/thing"}  # the bag's own type was registered, not skipped
    says = r"replaying /thing stopped .*\(0 sent before\): DDS write failed .*code -3.*--topics"
    with pytest.raises(ReplayError, match=says) as info:
        player.play()
    assert "\n" not in str(info.value)


# -- 4. goid info says what it checked; --verify reads every chunk -------------------------------


def write_chunked_bag(path: Path) -> Path:
    string = JAZZY.types["std_msgs/msg/String"]
    with BagWriter(path, chunk_size=2048) as bag:
        bag.add_topic("/chatter", "std_msgs/msg/String")
        for i in range(400):
            text = f"message {i} " + "x" * 40
            bag.write("/chatter", bytes(JAZZY.serialize_cdr(string(data=text), "std_msgs/msg/String")), START_NS + i)
    return path


def test_info_verify_names_the_first_unreadable_chunk(tmp_path, capsys):
    bag_dir = write_chunked_bag(tmp_path / "run")
    mcap_file = bag_dir / "run_0.mcap"
    with open(mcap_file, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert len(chunks) > 3
    # an intact bag verifies, and says so
    assert goid_main(["info", "--verify", str(bag_dir)]) == 0
    assert "verified: every chunk read and all 400 messages decoded" in capsys.readouterr().out
    # garbage in the middle of the second chunk's compressed data; the summary stays intact
    bad = chunks[1]
    data = bytearray(mcap_file.read_bytes())
    middle = bad.chunk_start_offset + bad.chunk_length // 2
    data[middle : middle + 16] = b"\xff" * 16
    mcap_file.write_bytes(bytes(data))
    # plain info cannot see it, and says that it read only the summary
    assert goid_main(["info", str(bag_dir)]) == 0
    out = capsys.readouterr().out
    assert "Messages:          400" in out and "summary only" in out and "--verify" in out
    # --verify reads every chunk: one line naming the file and the chunk's offset, exit 1
    assert goid_main(["info", "--verify", str(bag_dir)]) == 1
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err.count("\n") == 1
    assert captured.err.startswith("goid info: error: ")
    assert f"run_0.mcap is damaged: the chunk at byte {bad.chunk_start_offset} cannot be read" in captured.err
    with pytest.raises(BagFormatError, match=f"chunk at byte {bad.chunk_start_offset}"):
        open_bag(bag_dir).verify()


def test_info_verify_on_a_real_rosbag2_bag(capsys):
    assert goid_main(["info", "--verify", str(TALKER)]) == 0
    assert "verified: every chunk read and all 20 messages decoded" in capsys.readouterr().out


KEYWORDS = "int32 class\nstring self\nfloat64 lambda\nint32[] None\nint8 import\n"
TREE = "int32 value\nmy_pkg/Tree[] children\n"


def test_replay_plays_fields_named_like_python_keywords_and_names_a_type_that_refers_to_itself(ros_env, tmp_path):
    from goid_curriculum import ros
    from goid_curriculum.ros.definitions import parse_schema
    from goid_curriculum.ros.typesys import register_definitions

    odd_store = oracle({"my_pkg/msg/Odd": KEYWORDS})
    # Positional: rosbags renames such fields in its own classes (class_, self_ ...).
    odd = odd_store.types["my_pkg/msg/Odd"](7, "me", 2.5, np.array([1, 2], np.int32), -3)
    odd_data = bytes(odd_store.serialize_cdr(odd, "my_pkg/msg/Odd"))
    tree = b"\x00\x01\x00\x00" + (5).to_bytes(4, "little") + (0).to_bytes(4, "little")  # no children
    bag_file = write_mcap(tmp_path / "odd.mcap", {"/odd": ("my_pkg/msg/Odd", KEYWORDS),
                                                   "/tree": ("my_pkg/msg/Tree", TREE)},
                          [("/odd", odd_data), ("/tree", tree)])
    ros.init([])
    node = ros.Node("odd_listener")
    received: list = []
    odd_class = ros.get_type(register_definitions(parse_schema("my_pkg/msg/Odd", KEYWORDS), "my_pkg/msg/Odd"))
    node.create_subscription(odd_class, "/odd", received.append, 10)
    replay = subprocess.Popen([*GOID, "replay", str(bag_file), "--rate", "5", "--wait-for-subscribers", "10"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ros_env)
    try:
        deadline = time.monotonic() + 60
        while not received and time.monotonic() < deadline:
            ros.spin_once(node, timeout_sec=0.1)
        _, err = replay.communicate(timeout=30)
    finally:
        if replay.poll() is None:
            replay.kill()
            replay.wait()
        node.destroy_node()
    assert replay.returncode == 0 and "Traceback" not in err, err
    (got,) = received
    assert (getattr(got, "class"), got.self, getattr(got, "lambda"), getattr(got, "import")) == (7, "me", 2.5, -3)
    assert list(getattr(got, "None")) == [1, 2]
    (line,) = [line for line in err.splitlines() if "/tree" in line]
    assert "not replaying /tree" in line and "refers to itself" in line and "my_pkg/msg/Tree" in line
