"""Our CDR bytes against real ROS 2 bytes (talker bag) and rosbags' independent serializer."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.base import Nodetype

from goid_curriculum import ros
from goid_curriculum.ros import typesys

TALKER_BAG = Path(__file__).resolve().parent / "data" / "ros2-bags" / "talker" / "talker.mcap"


def talker_messages():
    with TALKER_BAG.open("rb") as stream:
        return [
            (schema.name, message.data) for schema, _channel, message in make_reader(stream).iter_messages()
        ]


# Flat layouts of the two talker types, to find alignment padding in the real bytes by hand.
LAYOUTS = {
    "std_msgs/msg/String": ["string"],
    "rcl_interfaces/msg/Log": ["uint32", "uint32", "uint8", "string", "string", "string", "string", "uint32"],
}


def padding_positions(data, layout):
    """Byte positions real ROS 2 used as alignment padding (rmw leaves garbage in them)."""
    positions, pos = set(), 4
    for kind in layout:
        size = 1 if kind == "uint8" else 4
        while (pos - 4) % size:
            positions.add(pos)
            pos += 1
        pos += size + (int.from_bytes(data[pos : pos + 4], "little") if kind == "string" else 0)
    positions.update(range(pos, len(data)))  # trailing padding to a multiple of 4
    return positions


def test_talker_bag_reserializes_byte_for_byte():
    seen = {}
    for type_name, data in talker_messages():
        if type_name not in LAYOUTS:
            continue
        msg = ros.deserialize(data, ros.get_type(type_name))
        ours = ros.serialize(msg)
        padding = padding_positions(data, LAYOUTS[type_name])
        assert len(data) - len(ours) < 4
        assert all(data[i] == ours[i] for i in range(len(ours)) if i not in padding)
        assert all(ours[i] == 0 for i in padding if i < len(ours))
        seen[type_name] = seen.get(type_name, 0) + 1
        if type_name == "std_msgs/msg/String":
            assert msg.data == f"Hello, world! {seen[type_name] - 1}"
            assert ours == data  # no padding anywhere in these
        else:
            assert msg.name == "minimal_publisher" and msg.level == 20 and msg.line == 38
    assert seen == {"std_msgs/msg/String": 10, "rcl_interfaces/msg/Log": 10}


def to_tree(value):
    """Plain nested Python values of a message from either implementation (rosbags or ours)."""
    if dataclasses.is_dataclass(value):  # rosbags' class also lists constants as fields: skip them
        names = [name for name, _desc in typesys.fields_of(value.__msgtype__)]
        return {name: to_tree(getattr(value, name)) for name in names}
    if isinstance(value, ros.Message):
        return {name: to_tree(getattr(value, name)) for name in value._fields}
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return [to_tree(item) for item in value]
    return value


def random_message(name, rng, depth=0):
    """Our message with random non-trivial values for every field, built from the field definitions."""
    cls = ros.get_type(name)
    values = {}
    for field, desc in typesys.fields_of(name):
        values[field] = random_value(desc, rng, depth)
    return cls(**values)


def random_value(desc, rng, depth):
    kind, detail = desc
    if kind == Nodetype.BASE:
        base = detail[0]
        if base == "string":
            return "".join(rng.choice(list("abcxyz ÄΩ_/")) for _ in range(int(rng.integers(0, 9))))
        if base == "bool":
            return bool(rng.integers(0, 2))
        if base.startswith("float"):
            return float(np.float32(rng.normal())) if base == "float32" else float(rng.normal())
        if base == "byte":  # rosbags reads byte as int8, we as uint8 (rclpy: octet); same bytes below 128
            return int(rng.integers(0, 128))
        info = np.iinfo(np.dtype(typesys.PRIMITIVES[base][0]))
        return int(rng.integers(info.min, info.max, endpoint=True))
    if kind == Nodetype.NAME:
        return random_message(detail, rng, depth + 1)
    element, length = detail
    count = length if kind == Nodetype.ARRAY else int(rng.integers(0, 4 if depth else 6))
    if element[0] == Nodetype.BASE and element[1][0] in typesys.PRIMITIVES:
        return np.array(
            [random_value(element, rng, depth) for _ in range(count)],
            dtype=typesys.PRIMITIVES[element[1][0]][0],
        )
    return [random_value(element, rng, depth + 1) for _ in range(count)]


TYPES = [
    "geometry_msgs/msg/PoseStamped",
    "sensor_msgs/msg/PointCloud2",
    "visualization_msgs/msg/MarkerArray",
    "diagnostic_msgs/msg/DiagnosticArray",
    "std_msgs/msg/UInt8MultiArray",
    "std_msgs/msg/Empty",
    "rcl_interfaces/msg/Log",
    "rmw_dds_common/msg/ParticipantEntitiesInfo",
    "goid_interfaces/msg/ExperienceBatch",
    "goid_interfaces/msg/EpisodeOutcomes",
    "goid_interfaces/srv/Collect_Request",
    "goid_interfaces/srv/Collect_Response",
    "goid_interfaces/srv/Evaluate_Request",
    "goid_interfaces/srv/Evaluate_Response",
    "goid_interfaces/srv/RequestGoals_Request",
    "goid_interfaces/srv/RequestGoals_Response",
]


@pytest.mark.parametrize("name", TYPES)
def test_agrees_with_rosbags_on_random_values(name):
    store = typesys.typestore()  # Jazzy + goid_interfaces, registered from interfaces/ by rosbags' parser
    rng = np.random.default_rng(len(name))
    for _ in range(5):
        msg = random_message(name, rng)
        ours = ros.serialize(msg)
        theirs = store.deserialize_cdr(ours, name)
        assert store.serialize_cdr(theirs, name) == ours
        assert to_tree(theirs) == to_tree(msg)
        back = ros.deserialize(ours, type(msg))
        assert back == msg and ros.serialize(back) == ours


def test_known_values_pose_stamped_and_empty():
    pose_type = ros.get_type("geometry_msgs/msg/PoseStamped")
    msg = pose_type()
    msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id = 12, 34, "map"
    msg.pose.position.x, msg.pose.orientation.w = 1.5, 1.0
    store = get_typestore(Stores.ROS2_JAZZY)
    classes = store.types
    theirs = classes["geometry_msgs/msg/PoseStamped"](
        header=classes["std_msgs/msg/Header"](
            stamp=classes["builtin_interfaces/msg/Time"](sec=12, nanosec=34), frame_id="map"
        ),
        pose=classes["geometry_msgs/msg/Pose"](
            position=classes["geometry_msgs/msg/Point"](x=1.5, y=0.0, z=0.0),
            orientation=classes["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        ),
    )
    assert ros.serialize(msg) == store.serialize_cdr(theirs, "geometry_msgs/msg/PoseStamped")
    assert len(ros.serialize(msg)) == 76
    assert ros.serialize(ros.get_type("std_msgs/msg/Empty")()) == bytes.fromhex("0001000000")


def test_numpy_fast_path_for_big_arrays():
    batch_type = ros.get_type("goid_interfaces/msg/ExperienceBatch")
    observations = np.random.default_rng(0).normal(size=(1000, 41)).astype(np.float32)
    msg = batch_type(obs_dim=41, observations=observations, terminated=b"\x01\x00\x01")
    back = ros.deserialize(ros.serialize(msg), batch_type)
    assert isinstance(back.observations, np.ndarray) and back.observations.dtype == np.float32
    np.testing.assert_array_equal(back.observations.reshape(-1, 41), observations)
    assert back.terminated.tolist() == [1, 0, 1]


def test_wrong_values_raise_clear_errors():
    with pytest.raises(ros.SerializationError, match="data"):
        ros.serialize(ros.get_type("std_msgs/msg/String")(data=5))
    with pytest.raises(ros.SerializationError, match="data"):
        ros.serialize(ros.get_type("rmw_dds_common/msg/Gid")(data=[1, 2]))
    with pytest.raises(TypeError):
        ros.get_type("std_msgs/msg/String")(nonsense=1)
    with pytest.raises(ros.TypeNotFound):
        ros.get_type("no_pkg/msg/Nothing")


def test_msgdef_and_type_hash():
    text = ros.msgdef("geometry_msgs/msg/PoseStamped")
    assert text.startswith("std_msgs/Header header\ngeometry_msgs/Pose pose")
    assert "=" * 80 + "\nMSG: std_msgs/Header\n" in text
    assert ros.type_hash("std_msgs/msg/String") == (
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
    )
    assert ros.type_hash("goid_interfaces/srv/Collect").startswith("RIHS01_")
    collect = ros.get_type("goid_interfaces/srv/Collect")
    assert collect.Request.__msgtype__ == "goid_interfaces/srv/Collect_Request"
    assert ros.get_type("visualization_msgs/msg/Marker").SPHERE == 2


# RIHS01 hashes real ROS 2 Jazzy computes (rosidl) for std_srvs, as published in other projects' tests;
# rosbags alone gets the event and service ones wrong (it hashes .msg `char` as CHAR, rosidl as uint8).
JAZZY_STD_SRVS_HASHES = {
    "std_srvs/srv/SetBool": "RIHS01_abe9e4bb6b41b40e6789712c00ec8871923e089af3f667a79992a428cff2da0a",
    "std_srvs/srv/SetBool_Request": "RIHS01_c62fbb99d94e1b25e8ef9e109f9581956bb1b3361a45a4e5810c36a90d29932e",
    "std_srvs/srv/SetBool_Response": (
        "RIHS01_d0814e7f7b4880ab77e9c57426c7aa1562ab69f11eef8e2e968812f9cbd0b059"
    ),
    "std_srvs/srv/SetBool_Event": "RIHS01_3c4c20015afb4303eafd347b1d6a786f171a89c814726961a9593ef10df878cf",
    "std_srvs/srv/Trigger": "RIHS01_eeff2cd6fa5ad9d27cdf4dec64818317839b62f212a91e6b5304b634b2062c5f",
    "std_srvs/srv/Trigger_Request": "RIHS01_d010825374ce8918e72bfd826c82603e60f45419e932ea976f807b74a863a199",
}


def test_service_type_hashes_match_real_jazzy():
    ros.register_service_definition("std_srvs/srv/SetBool", "bool data\n---\nbool success\nstring message\n")
    ros.register_service_definition("std_srvs/srv/Trigger", "---\nbool success\nstring message\n")
    for name, expected in JAZZY_STD_SRVS_HASHES.items():
        assert ros.type_hash(name) == expected, name
    trigger = ros.get_type("std_srvs/srv/Trigger")
    assert ros.serialize(trigger.Request()) == bytes.fromhex("0001000000")


# What rosidl (Jazzy's rosidl_generator_type_description) writes into an interface package's
# share/<pkg>/action/Fibonacci.json for `int64 number --- int64[] sequence --- int64 progress`.
ROSIDL_FIBONACCI_HASHES = {
    "Fibonacci_Goal": "RIHS01_834005bd2bbbb0ec2dbe2754ce54e9d8c4788812c743ba04dd1eadb29694b74d",
    "Fibonacci_Result": "RIHS01_cf622af2777e926c87a6cca9464ba4066f5a50d2683f6094c8913ae921623b51",
    "Fibonacci_Feedback": "RIHS01_c1b73edc4ddf4f9a6b24fefda63f307fa081a30ba3b6703ddc7bab28b66cdda6",
    "Fibonacci_FeedbackMessage": "RIHS01_a941cc541674f910f08c54c0d6a8a5a63be0ee7697a74928f342b2583dcfa88a",
    "Fibonacci_SendGoal": "RIHS01_3d7412ff91ff9c5abfbf9f7f5dc2171a3f32cf6da2414b2c2c82f034d176fa01",
    "Fibonacci_SendGoal_Request": "RIHS01_f2b9a1cdae16d572911129a7206462218eb7ef274473133a5d92a8c10633ba62",
    "Fibonacci_SendGoal_Response": "RIHS01_d8af5e3d666fb61ed4635ec25692dd96e9343b1b51c4ed9843011b03adf8fccf",
    "Fibonacci_GetResult": "RIHS01_8ebe968757e1b88d729ad53e9aca6d14e4b2f113272786f55541cfb26acc91fc",
    "Fibonacci_GetResult_Request": "RIHS01_c52bf1a28eeaf18da1fb98ee28d46abd2a42feeb28879fe66433734b73d91662",
    "Fibonacci_GetResult_Response": "RIHS01_256035c9d33604dd898e5a50a931ecfdda4f073be7710d881beabd8bfa104e78",
}


def test_action_type_hashes_match_rosidl(tmp_path):
    """An .action in a registered package gives rosidl's eight types, hashed as rosidl hashes them."""
    from goid_curriculum.ros.interface_packages import add_interface_package

    (tmp_path / "action").mkdir()
    (tmp_path / "action" / "Fibonacci.action").write_text("int64 number\n---\nint64[] sequence\n---\nint64 progress\n")
    add_interface_package("rob599_msgs", tmp_path)
    for name, expected in ROSIDL_FIBONACCI_HASHES.items():
        assert ros.type_hash(f"rob599_msgs/action/{name}") == expected, name
    send_goal = ros.get_type("rob599_msgs/action/Fibonacci_SendGoal")
    assert ros.get_type("rob599_msgs/action/Fibonacci_SendGoal_Request")._fields == ("goal_id", "goal")
    assert send_goal.Request.__msgtype__ == "rob599_msgs/action/Fibonacci_SendGoal_Request"
    assert send_goal.Response.__msgtype__ == "rob599_msgs/action/Fibonacci_SendGoal_Response"


def test_reach_goal_action_types_and_their_dds_names():
    from goid_curriculum.ros.typesys import dds_type_name

    send_goal = ros.get_type("goid_interfaces/action/ReachGoal_SendGoal")
    request = send_goal.Request()
    request.goal_id.uuid = np.arange(16, dtype=np.uint8)
    request.goal.goal = np.array([1.5, -2.0])
    decoded = ros.deserialize(ros.serialize(request), send_goal.Request)
    assert list(decoded.goal_id.uuid) == list(range(16)) and list(decoded.goal.goal) == [1.5, -2.0]
    result = ros.get_type("goid_interfaces/action/ReachGoal_GetResult").Response(status=4)
    result.result.reached, result.result.steps = True, 57
    assert ros.deserialize(ros.serialize(result), type(result)).result.steps == 57
    feedback = ros.get_type("goid_interfaces/action/ReachGoal_FeedbackMessage")()
    assert {"distance", "steps", "pose"} <= set(feedback.feedback._fields)
    assert dds_type_name("goid_interfaces/action/ReachGoal_SendGoal_Request") == \
        "goid_interfaces::action::dds_::ReachGoal_SendGoal_Request_"
    assert ros.type_hash("goid_interfaces/action/ReachGoal_SendGoal").startswith("RIHS01_")
