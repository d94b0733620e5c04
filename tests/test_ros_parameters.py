"""--ros-args parsing, params files, parameter types and validation, remapping, discovery config."""

import pytest
from e2e_helpers import terminate

from goid_curriculum import ros
from goid_curriculum.ros import config
from goid_curriculum.ros.arguments import parse_ros_args

PARAMS_YAML = """
/curriculum:
  ros__parameters:
    batch_size: 32
    success_min: 0.2
    generator: goalgan
    buffer:
      max_size: 100
/**:
  ros__parameters:
    seed: 9
other_node:
  ros__parameters:
    batch_size: 1
"""


def test_init_splits_ros_args_from_program_args():
    ros_args, rest = parse_ros_args(
        ["prog", "--env", "x", "--ros-args", "-p", "a:=1", "-r", "__ns:=/sim", "--", "--iterations", "3"]
    )
    assert rest == ["prog", "--env", "x", "--iterations", "3"]
    assert ros_args.parameters == [(None, "a", 1)]
    assert ros_args.remaps == [(None, "__ns", "/sim")]


def test_params_file_and_command_line_overrides(ros_env, tmp_path):
    params = tmp_path / "params.yaml"
    params.write_text(PARAMS_YAML)
    rest = ros.init(
        [
            "goid",
            "--ros-args",
            "--params-file",
            str(params),
            "-p",
            "success_min:=0.3",
            "-p",
            "name:=[1, 2]",
            "--",
            "train",
        ]
    )
    assert rest == ["goid", "train"]
    node = ros.Node("curriculum")
    assert node.declare_parameter("batch_size", 64, description="goals per batch").value == 32
    assert node.declare_parameter("success_min", 0.1).value == 0.3  # -p wins over the file
    assert node.declare_parameter("generator", "perturbation").value == "goalgan"
    assert node.declare_parameter("buffer.max_size", 300).value == 100  # nested keys are dotted
    assert node.declare_parameter("seed", 0).value == 9  # /** applies to every node
    assert node.declare_parameter("untouched", 1.5).value == 1.5
    assert node.get_parameter("batch_size").value == 32
    other = ros.Node("other_node")
    assert other.declare_parameter("batch_size", 64).value == 1


def test_wrong_type_and_validator_rejections(ros_env):
    ros.init(["x", "--ros-args", "-p", "batch_size:=abc", "-p", "rate:=0", "-p", "ratio:=2"])
    node = ros.Node("learner")
    with pytest.raises(ros.ParameterError, match=r"'batch_size'.*integer.*string 'abc'.*-p batch_size:=abc"):
        node.declare_parameter("batch_size", 64)
    with pytest.raises(ros.ParameterError, match="'rate'.*must be > 0"):
        node.declare_parameter("rate", 10, validator=lambda v: v > 0 or "must be > 0")
    assert node.declare_parameter("ratio", 0.5).value == 2.0  # an int is a fine double
    results = node.set_parameters([ros.Parameter("ratio", "high")])
    assert not results[0].successful and "double" in results[0].reason
    with pytest.raises(ros.ParameterError, match="not declared"):
        node.get_parameter("missing")


def test_node_and_namespace_remapping(ros_env):
    ros.init(["x", "--ros-args", "-r", "__ns:=/robot", "-r", "worker:__node:=sim_0", "-r", "/chatter:=/talk"])
    node = ros.Node("worker")
    assert node.get_fully_qualified_name() == "/robot/sim_0"
    assert node.resolve_name("goals") == "/robot/goals"
    assert node.resolve_name("~/stats") == "/robot/sim_0/stats"
    assert node.resolve_name("/chatter") == "/talk"
    local = ros.Node("plain", cli_args=["--ros-args", "-r", "__ns:=/other"])
    assert local.get_namespace() == "/other"
    assert node.get_logger().name == "robot.sim_0"


def test_discovery_environment_to_cyclone_config():
    assert config.domain_id({}) == 0 and config.domain_id({"ROS_DOMAIN_ID": "42"}) == 42
    with pytest.raises(ValueError):
        config.domain_id({"ROS_DOMAIN_ID": "300"})
    assert config.discovery_range({"ROS_LOCALHOST_ONLY": "1"}) == "LOCALHOST"
    localhost = config.cyclone_config({"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"})
    assert (
        "<AllowMulticast>false</AllowMulticast>" in localhost and '<Peer address="localhost"/>' in localhost
    )
    subnet = config.cyclone_config({})
    assert "AllowMulticast" not in subnet and "<MaxMessageSize>65000B</MaxMessageSize>" in subnet
    peers = config.cyclone_config({"ROS_STATIC_PEERS": "10.0.0.2;host.example"})
    assert '<Peer address="10.0.0.2"/>' in peers and '<Peer address="host.example"/>' in peers
    user = config.cyclone_config({"CYCLONEDDS_URI": "file:///etc/cyclone.xml"})
    assert user.endswith(",file:///etc/cyclone.xml")  # the user's own configuration comes last and wins
    env = ros.loopback_env(7)
    assert env["ROS_DOMAIN_ID"] == "7" and '<NetworkInterface name="lo"/>' in env["CYCLONEDDS_URI"]
    assert "<AllowMulticast>false</AllowMulticast>" in env["CYCLONEDDS_URI"]


def test_logger_writes_stderr_and_rosout(ros_env, capsys):
    ros.init([])
    node = ros.Node("chatty")
    lines = []
    listener = ros.Node("rosout_listener")
    listener.create_subscription(
        ros.get_type("rcl_interfaces/msg/Log"), "/rosout", lines.append, ros.qos.ROSOUT
    )
    node.get_logger().info("hello rosout")
    node.get_logger().debug("hidden at INFO")
    assert "[INFO]" in capsys.readouterr().err
    import time

    deadline = time.monotonic() + 5.0
    while not any(line.msg == "hello rosout" for line in lines) and time.monotonic() < deadline:
        ros.spin_once(listener, timeout_sec=0.2)
    (line,) = [line for line in lines if line.msg == "hello rosout"]
    assert (
        line.level == 20 and line.name == "chatty" and line.function == "test_logger_writes_stderr_and_rosout"
    )
    assert not any(line.msg == "hidden at INFO" for line in lines)


# RIHS01 hashes from ROS 2 Jazzy's generated rcl_interfaces (rosidl_generator_c's list_parameters__description.c).
JAZZY_PARAMETER_HASHES = {
    "rcl_interfaces/srv/ListParameters": "RIHS01_3e6062bfbb27bfb8730d4cef2558221f51a11646d78e7bb30a1e83afac3aad9d",
    "rcl_interfaces/srv/ListParameters_Request":
        "RIHS01_a1b0b5d6b967a5b8ac5bc8563c3ea678f349e312a6a4967227c5a96bc5ce38df",
    "rcl_interfaces/srv/ListParameters_Response":
        "RIHS01_31b937b82de3612426be79f231e386259f97e8dc843e3f2845288b4bfa296bdd",
    "rcl_interfaces/msg/ListParametersResult":
        "RIHS01_237ae3428413dcbcfb452b510c42355f3a2b021dc091afa3e18526d57022f1cd",
}


def test_parameter_service_types_hash_as_ros2_jazzy():
    from goid_curriculum.ros.parameter_services import DEFINITIONS, service_type
    from goid_curriculum.ros.typesys import type_hash

    for base in DEFINITIONS:
        assert service_type(base).Request and service_type(base).Response
    assert {name: type_hash(name) for name in JAZZY_PARAMETER_HASHES} == JAZZY_PARAMETER_HASHES


def test_listed_names_follow_prefixes_and_depth():
    from goid_curriculum.ros.parameter_services import listed_names

    names = ["seed", "buffer.max_size", "buffer.noise.variance", "env"]
    assert listed_names(names, [], 0) == (sorted(names), ["buffer", "buffer.noise"])
    assert listed_names(names, [], 1) == (["env", "seed"], [])
    assert listed_names(names, ["buffer"], 1) == (["buffer.max_size"], ["buffer"])
    assert listed_names(names, ["buffer"], 0) == (["buffer.max_size", "buffer.noise.variance"],
                                                 ["buffer", "buffer.noise"])


def test_ros2_param_services_of_a_node_process(ros_env):
    """`ros2 param list / get / describe / set` on a real curriculum_node process, over DDS."""
    import subprocess
    import sys
    from pathlib import Path

    from goid_curriculum.ros.parameter_services import service_type

    node_process = subprocess.Popen(
        [str(Path(sys.executable).parent / "curriculum_node"), "--ros-args", "-p", "generator:=goalgan",
         "-p", "num_goid:=7"], env=ros_env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        ros.init([])
        client_node = ros.Node("param_client", start_parameter_services=False)

        def call(name: str, base: str, **fields):
            client = client_node.create_client(service_type(base), f"/curriculum/{name}")
            assert client.wait_for_service(timeout_sec=20.0), f"/curriculum/{name} did not appear"
            return client.call(service_type(base).Request(**fields), timeout_sec=10.0)

        listed = call("list_parameters", "ListParameters").result
        assert {"env", "generator", "num_goid", "noise_variance"} <= set(listed.names)
        assert list(listed.names) == sorted(listed.names) and not listed.prefixes

        values = call("get_parameters", "GetParameters", names=["generator", "num_goid", "noise_variance",
                                                                  "no_such_parameter"]).values
        assert [(v.type, v.string_value, v.integer_value, v.double_value) for v in values] == [
            (4, "goalgan", 0, 0.0), (2, "", 7, 0.0), (3, "", 0, 0.5), (0, "", 0, 0.0)]

        types = call("get_parameter_types", "GetParameterTypes", names=["generator", "num_goid", "nope"]).types
        assert list(types) == [4, 2, 0]

        (descriptor,) = call("describe_parameters", "DescribeParameters", names=["noise_variance"]).descriptors
        assert (descriptor.name, descriptor.type, descriptor.read_only) == ("noise_variance", 3, True)
        assert descriptor.description == "variance per component of the Gaussian perturbation (Algorithm 2)"

        parameter = ros.get_type("rcl_interfaces/msg/Parameter")
        value = ros.get_type("rcl_interfaces/msg/ParameterValue")
        results = call("set_parameters", "SetParameters", parameters=[
            parameter(name="num_goid", value=value(type=2, integer_value=9)),
            parameter(name="nope", value=value(type=2, integer_value=1))]).results
        assert [r.successful for r in results] == [False, False]
        assert "--ros-args -p num_goid:=<value>" in results[0].reason
        assert "'nope' is not declared by /curriculum" in results[1].reason
        # Refused, nothing changed, still serving.
        (after,) = call("get_parameters", "GetParameters", names=["num_goid"]).values
        assert after.integer_value == 7
    finally:
        status = terminate(node_process)
    assert status == 0, f"curriculum_node ended with {status} on SIGTERM (None: killed after 20 s)"
