"""Hostile values at the boundaries: parameters beyond their wire type, policies the sim must refuse.

Each case is the exact bad value; each asserts the one-line refusal that names it and, for a node,
that it goes on serving a good request.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import torch
from safetensors.torch import save as save_safetensors

from goid_curriculum import ros
from goid_curriculum.common.pointcloud import goals_to_cloud
from goid_curriculum.common.policy import GaussianActor, PolicyFormatError, actor_from_bytes, actor_to_bytes
from goid_curriculum.ros.idl import idl_instance
from sim_node.node import SimNode

SEED_2_POW_70 = 1180591620717411303424


def policy_bytes(obs_dim=6, act_dim=2, fill=None):
    torch.manual_seed(0)
    actor = GaussianActor(obs_dim, act_dim)
    if fill is not None:
        with torch.no_grad():
            actor.mean[0].weight.fill_(fill)
    return actor_to_bytes(actor, version=1)


def claiming(hidden_sizes):
    """Tiny tensors whose metadata claims a network of `hidden_sizes` (a 6 KB request for a huge actor)."""
    metadata = {"format": "goid_curriculum.actor.v1", "obs_dim": "6", "act_dim": "2",
                "hidden_sizes": json.dumps(hidden_sizes), "version": "0"}
    return save_safetensors({"log_std": torch.zeros(2), "mean.0.weight": torch.zeros(4, 6)}, metadata=metadata)


def header_only(header: bytes) -> bytes:
    """Safetensors framing around a hand-written header: its 8-byte length, then the header."""
    return len(header).to_bytes(8, "little") + header


def with_metadata(**changes) -> bytes:
    """A real policy whose safetensors metadata has `changes` (values of the wrong JSON type)."""
    data = policy_bytes()
    length = int.from_bytes(data[:8], "little")
    header = json.loads(data[8:8 + length])
    header["__metadata__"].update(changes)
    return header_only(json.dumps(header).encode()) + data[8 + length:]


# Found by bench/fuzz_services.py: each raised something other than PolicyFormatError, which ended the
# sim's spin when it came on the latched /learner/policy.
@pytest.mark.parametrize("data, reason", [
    (header_only(b"[]"), "header is a list"),
    (header_only(b"null"), "header is a NoneType"),
    (header_only(b'{"__metadata__": ["format"]}'), "policy format"),
    (header_only(b"[" * 100_000), "nested too deep"),
    (with_metadata(obs_dim=[6]), "TypeError"),
    (with_metadata(hidden_sizes=[32, 32]), "TypeError"),
], ids=["list", "null", "metadata-list", "deep", "obs-dim-list", "hidden-list"])
def test_malformed_policy_headers_are_a_format_error(data, reason):
    with pytest.raises(PolicyFormatError, match=reason):
        actor_from_bytes(data)


@pytest.mark.parametrize("data, reason", [
    (policy_bytes(fill=float("nan")), "not finite"),
    (policy_bytes(fill=float("inf")), "not finite"),
    (claiming([16384, 16384]), "outside the limits"),
    (claiming([32]), "do not have the shapes"),
    (claiming("[32, 32"), "malformed"),
    (claiming([32, True]), "malformed"),
], ids=["nan", "inf", "huge", "shapes", "bad-json", "bool-size"])
def test_bad_policies_are_refused_before_anything_big_is_built(data, reason):
    start = time.monotonic()
    with pytest.raises(PolicyFormatError, match=reason):
        actor_from_bytes(data)
    assert time.monotonic() - start < 0.5  # no gigabyte allocated first
    actor, version = actor_from_bytes(policy_bytes())
    assert version == 1 and actor.hidden_sizes == (32, 32)


@pytest.mark.parametrize("name, value, says", [
    ("seed", SEED_2_POW_70, "outside int64"),
    ("init_log_std", float("nan"), "not a finite number"),
    ("collect_timeout", float("inf"), "not a finite number"),
])
def test_parameters_beyond_their_wire_type_are_refused_at_start(ros_env, name, value, says):
    from learner_node.node import LearnerNode

    with pytest.raises(ros.ParameterError, match=f"'{name}'.*{says}"):
        LearnerNode(parameter_overrides={name: value})


def test_a_node_process_names_a_seed_beyond_int64_in_one_line(ros_env):
    result = subprocess.run([sys.executable, "-m", "sim_node.node", "--ros-args", "-p", f"seed:={SEED_2_POW_70}"],
                            env=ros_env, capture_output=True, text=True, timeout=60)
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2 and len(lines) == 1, result.stderr
    assert "seed" in lines[0] and str(SEED_2_POW_70) in lines[0] and "int64" in lines[0]


def test_the_sim_refuses_a_nan_policy_and_serves_the_next_request(ros_env):
    Collect = ros.get_type("goid_interfaces/srv/Collect")
    sim = SimNode(parameter_overrides={"env": "point_mass_multipath", "num_envs": 4, "nthread": 1, "horizon": 10})
    client_node = ros.Node("hostile_client")
    executor = ros.MultiThreadedExecutor()
    for node in (sim, client_node):
        executor.add_node(node)
    threading.Thread(target=executor.spin, daemon=True).start()
    try:
        client = client_node.create_client(Collect, "/sim/collect")
        assert client.wait_for_service(timeout_sec=20.0)
        goals = goals_to_cloud(np.array([[0.0, 0.0]], dtype=np.float32))

        def collect(policy):
            request = Collect.Request(policy=np.frombuffer(policy, np.uint8), iteration=1, goals=goals,
                                      num_samples=40, seed=0)
            return client.call(request, timeout_sec=30.0)

        refused = collect(policy_bytes(fill=float("nan")))
        assert not refused.ok and "not finite" in refused.error and "mean.0.weight" in refused.error
        assert not collect(bytes(claiming([16384, 16384]))).ok
        good = collect(policy_bytes())
        assert good.ok, good.error
        assert good.batch.num_steps * good.batch.num_envs >= 40
    finally:
        executor.shutdown()
        sim.destroy_node()
        client_node.destroy_node()


@pytest.mark.parametrize("domain, says", [("233", "outside 0..232"), ("abc", "not an integer")])
def test_a_bad_domain_id_is_one_line_naming_it(ros_env, domain, says):
    env = {**ros_env, "ROS_DOMAIN_ID": domain}
    result = subprocess.run([sys.executable, "-m", "goid_curriculum.curriculum_node"], env=env,
                            capture_output=True, text=True, timeout=60)
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2 and len(lines) == 1, result.stderr
    assert "ROS_DOMAIN_ID" in lines[0] and says in lines[0]


def test_goid_train_names_a_bad_domain_id_before_making_a_run(ros_env, tmp_path, capsys, monkeypatch):
    from goid_curriculum.cli.main import main as goid_main

    monkeypatch.setenv("ROS_DOMAIN_ID", "abc")
    assert goid_main(["train", "--iterations", "1", "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "ROS_DOMAIN_ID='abc'" in err[0]
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("out, says", [("file", "is a file"), ("file/run", "cannot create it"),
                                       ("/proc/goid_run", "cannot create it")])
def test_goid_train_names_an_unusable_out_directory(ros_env, tmp_path, capsys, out, says):
    from goid_curriculum.cli.main import main as goid_main

    (tmp_path / "file").write_text("not a directory")
    target = out if out.startswith("/") else str(tmp_path / out)
    assert goid_main(["train", "--iterations", "1", "--out", target]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and target in err[0] and says in err[0], err
    assert (tmp_path / "file").read_text() == "not a directory"


@pytest.mark.parametrize("flags, says", [(["--num-envs", "100000"], "--num-envs 100000"),
                                         (["--num-goid", "10000000"], "--num-goid 10000000")])
def test_goid_train_refuses_absurd_sizes_before_starting(ros_env, tmp_path, capsys, flags, says):
    from goid_curriculum.cli.main import main as goid_main

    assert goid_main(["train", "--iterations", "1", "--out", str(tmp_path / "run"), *flags]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0], err
    assert not (tmp_path / "run").exists()  # refused before any run directory or graph


def test_a_coverage_grid_too_large_is_refused_before_it_is_made(ros_env):
    from goid_curriculum.curriculum_node import CurriculumNode

    start = time.monotonic()
    with pytest.raises(ros.ParameterError, match=r"'coverage_spacing' = 1e-09 .* at most 100,000"):
        CurriculumNode(parameter_overrides={"coverage_spacing": 1e-9})
    assert time.monotonic() - start < 5.0


def test_a_broken_params_file_is_one_line(ros_env, tmp_path):
    broken = tmp_path / "params.yaml"
    broken.write_text("/curriculum:\n  ros__parameters:\n    seed: [1, 2\n")
    result = subprocess.run([sys.executable, "-m", "goid_curriculum.curriculum_node", "--ros-args", "--params-file",
                             str(broken)], env=ros_env, capture_output=True, text=True, timeout=60)
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2 and len(lines) == 1, result.stderr
    assert str(broken) in lines[0] and "not valid YAML at line" in lines[0]


def test_a_cloud_of_zero_point_step_is_refused_before_allocating():
    from goid_curriculum.common.pointcloud import cloud_to_goals

    # 2^33 points of 0 bytes each and no data: a 64 GiB allocation killed the curriculum before.
    cloud = goals_to_cloud(np.zeros((0, 2)))
    cloud.width, cloud.height, cloud.point_step, cloud.row_step = 2**32 - 1, 2, 0, 0
    with pytest.raises(ValueError, match="point_step 0"):
        cloud_to_goals(cloud)


def test_a_cloud_field_of_unknown_datatype_or_offset_is_refused_by_name():
    from goid_curriculum.common.pointcloud import cloud_to_goals

    cloud = goals_to_cloud(np.array([[1.0, 2.0]], dtype=np.float32))
    cloud.fields[1].datatype = 42
    with pytest.raises(ValueError, match="field 'y' has datatype 42"):
        cloud_to_goals(cloud)
    cloud = goals_to_cloud(np.array([[1.0, 2.0]], dtype=np.float32))
    cloud.fields[1].offset = 1000
    with pytest.raises(ValueError, match="field 'y' at offset 1000 does not fit"):
        cloud_to_goals(cloud)


def test_coverage_goes_on_when_the_first_sim_is_gone(ros_env):
    """The curriculum evaluates on the first sim of sim_namespaces that answers (issue: a dead /sim_0 lost coverage)."""
    from goid_curriculum.curriculum_node import CurriculumNode, EvaluateError

    Evaluate = ros.get_type("goid_interfaces/srv/Evaluate")
    server = ros.Node("evaluate_stand_in", namespace="/sim_1")

    def answer(request, response):
        response.ok, response.success = True, np.full(request.goals.width, 0.75, dtype=np.float32)
        return response

    server.create_service(Evaluate, "/sim_1/evaluate", answer)
    curriculum = CurriculumNode(parameter_overrides={"sim_namespaces": ["/sim_0", "/sim_1"]})
    executor = ros.MultiThreadedExecutor()
    for node in (server, curriculum):
        executor.add_node(node)
    threading.Thread(target=executor.spin, daemon=True).start()
    try:
        goals = np.array([[0.0, 0.0], [1.0, 1.0]])
        np.testing.assert_array_equal(curriculum.evaluate_success(goals, rollouts=1), [0.75, 0.75])
        server.destroy_node()
        with pytest.raises(EvaluateError, match=r"/sim_0/evaluate is not available; /sim_1/evaluate is not available"):
            curriculum.evaluate_success(goals, rollouts=1)
    finally:
        executor.shutdown()
        curriculum.destroy_node()


def test_goid_train_names_a_bad_discovery_range_variable_before_making_a_run(ros_env, tmp_path, capsys,
                                                                              monkeypatch):
    from goid_curriculum.cli.main import main as goid_main

    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "WIDE")
    assert goid_main(["train", "--iterations", "1", "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "ROS_AUTOMATIC_DISCOVERY_RANGE='WIDE'" in err[0] and "LOCALHOST" in err[0]
    assert not (tmp_path / "run").exists()


# -- samples other peers may send ------------------------------------------------------------------------



def sample_messages():
    from goid_curriculum.common.pointcloud import goals_to_cloud as cloud

    Dim = ros.get_type("std_msgs/msg/MultiArrayDimension")
    policy = ros.get_type("std_msgs/msg/UInt8MultiArray")()
    policy.layout.dim = [Dim(label="safetensors v3", size=7, stride=1), Dim(label="x", size=2, stride=9)]
    policy.layout.data_offset = 3
    policy.data = np.frombuffer(policy_bytes(), np.uint8)
    Status = ros.get_type("diagnostic_msgs/msg/DiagnosticStatus")
    KeyValue = ros.get_type("diagnostic_msgs/msg/KeyValue")
    stats = ros.get_type("diagnostic_msgs/msg/DiagnosticArray")()
    stats.header.stamp.sec, stats.header.frame_id = 17, "map"
    stats.status = [Status(level=1, name="curriculum", message="ok", hardware_id="point_mass_multipath",
                           values=[KeyValue(key="coverage", value="0.5"), KeyValue(key="iteration", value="3")])]
    reports = cloud(np.array([[1.0, -2.0], [3.5, 0.25]], dtype=np.float32),
                    {"success": np.array([1.0, 0.0]), "iteration": np.array([2.0, 2.0]),
                     "goal_index": np.array([0, 1])})
    return {"std_msgs/msg/UInt8MultiArray": policy, "diagnostic_msgs/msg/DiagnosticArray": stats,
            "sensor_msgs/msg/PointCloud2": reports}


@pytest.mark.parametrize("version_2, big_endian", [(True, False), (True, True), (False, True)])
def test_samples_in_xcdr2_or_big_endian_decode_as_the_same_message(ros_env, version_2, big_endian):
    """What a plain cyclonedds writer sends (PLAIN_CDR2 00 07 / 00 06, XCDR1 BE 00 00) reads as our XCDR1 does."""
    from cyclonedds.idl._support import Endianness

    from goid_curriculum.ros import cdr

    for name, msg in sample_messages().items():
        wire = idl_instance(msg, name).serialize(use_version_2=version_2,
                                                     endianness=Endianness.Big if big_endian else Endianness.Little)
        assert wire[:2] == bytes([0, {(True, False): 7, (True, True): 6, (False, True): 0}[version_2, big_endian]])
        decoded = cdr.deserialize(wire, ros.get_type(name))
        assert cdr.serialize(decoded) == cdr.serialize(msg), name


@pytest.mark.parametrize("data, says", [
    (b"", "encapsulation none"), (b"\x00\x09\x00\x00\x00\x00\x00\x00", "D_CDR2_LE"),
    (b"\x00\x03\x00\x00", "PL_CDR_LE"), (b"\x12\x34\x00\x00", "unknown"),
    (b"\x00\x01\x00\x00\xff\xff\xff\x7f", "do not decode"), (b"\x00\x07\x00\x00\x01", "do not decode"),
])
def test_a_sample_that_does_not_decode_is_a_serialization_error(data, says):
    from goid_curriculum.ros import cdr

    for name in sample_messages():
        with pytest.raises(cdr.SerializationError, match=says):
            cdr.deserialize(data, ros.get_type(name))


def test_a_foreign_or_broken_sample_is_dropped_with_a_warning_and_the_node_goes_on(ros_env, caplog):
    """A sim node keeps its latest policy from an XCDR2 sample and drops one that does not decode."""
    from cyclonedds.core import Policy, Qos
    from cyclonedds.pub import DataWriter

    from goid_curriculum.ros.context import write_raw
    from goid_curriculum.ros.typesys import type_hash

    sim = SimNode(parameter_overrides={"env": "point_mass_multipath", "num_envs": 2, "nthread": 1, "horizon": 10,
                                       "pose_rate": 0.0})
    peer = ros.Node("foreign_peer")
    executor = ros.SingleThreadedExecutor()
    executor.add_node(sim)
    threading.Thread(target=executor.spin, daemon=True).start()
    warnings = []
    sim.get_logger().warning = lambda text: warnings.append(text) or True
    try:
        # A plain cyclonedds writer that may use XCDR2 as well as XCDR1, as a non-ROS peer's may.
        name = "std_msgs/msg/UInt8MultiArray"
        writer = DataWriter(peer.context.participant, peer.context.topic("rt/learner/policy", name), Qos(
            Policy.DataRepresentation(use_cdrv0_representation=True, use_xcdrv2_representation=True),
            Policy.Reliability.Reliable(10**9), Policy.Durability.TransientLocal, Policy.History.KeepLast(1),
            Policy.Userdata(f"typehash={type_hash(name)};".encode())))
        deadline = time.monotonic() + 10.0
        while not writer.get_matched_subscriptions() and time.monotonic() < deadline:
            time.sleep(0.02)
        subscription = next(e for e in sim._entities
                            if isinstance(e, ros.Subscription) and e.topic_name == "/learner/policy")
        # Cyclone checks what a writer writes against its type: a sequence count past the end is refused there.
        with pytest.raises(RuntimeError, match="code -3"):
            write_raw(writer, b"\x00\x01\x00\x00\xff\xff\xff\x7f")
        policy = ros.get_type(name)(data=np.frombuffer(policy_bytes(), np.uint8))
        policy.layout.dim = [ros.get_type("std_msgs/msg/MultiArrayDimension")(label="safetensors v5", size=1)]
        # ... but not that a string is UTF-8: this one passes Cyclone and does not decode here.
        not_utf8 = ros.serialize(policy).replace(b"safetensors v5", b"safetensors \xff\xfe")
        write_raw(writer, not_utf8)
        deadline = time.monotonic() + 10.0
        while subscription.dropped < 1 and time.monotonic() < deadline:  # keep last 1: one sample at a time
            time.sleep(0.02)
        write_raw(writer, idl_instance(policy, name).serialize(use_version_2=True))
        while sim.latest_policy is None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert sim.latest_policy is not None and subscription.dropped == 1
        assert len(warnings) == 1 and "/learner/policy" in warnings[0] and "do not decode" in warnings[0]
    finally:
        executor.shutdown()
        sim.destroy_node()
        peer.destroy_node()


@pytest.mark.parametrize("namespace, says", [
    ("//", "repeated '/'"), ("/a//b", "repeated '/'"), ("/a/", "must not end with '/'"),
    ("/1abc", "must not start with a digit"), ("/a b", "' ' is not allowed"), ("/ümlaut_ns", "'ü' is not allowed"),
    ("/" + "n" * 300, "at most 245"), ("/a/~/b", "'~' is not allowed"),
])
def test_namespaces_ros_refuses_are_refused_in_one_line(ros_env, namespace, says):
    from goid_curriculum.ros.names import InvalidNameError

    with pytest.raises(InvalidNameError, match=says) as error:
        ros.Node("checker", namespace=namespace)
    assert "\n" not in str(error.value)


@pytest.mark.parametrize("name, says", [
    ("", "must not be empty"), ("1node", "must not start with a digit"), ("a-b", "'-' is not allowed"),
    ("n" * 300, "at most 255"), ("wörd", "'ö' is not allowed"),
])
def test_node_names_ros_refuses_are_refused_in_one_line(ros_env, name, says):
    from goid_curriculum.ros.names import InvalidNameError

    with pytest.raises(InvalidNameError, match=says):
        ros.Node(name)


def test_names_ros_accepts_still_work(ros_env):
    for namespace, expected in (("/", "/"), ("/sim_0", "/sim_0"), ("robot/arm_2", "/robot/arm_2")):
        node = ros.Node("n_1", namespace=namespace)
        try:
            assert node.get_namespace() == expected
        finally:
            node.destroy_node()


def test_a_node_process_with_a_bad_namespace_is_one_line_and_exit_2(ros_env):
    result = subprocess.run([sys.executable, "-m", "sim_node.node", "--ros-args", "-r", "__ns:=/ümlaut_ns"],
                            env=ros_env, capture_output=True, text=True, timeout=60)
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2 and len(lines) == 1, result.stderr
    assert "ümlaut_ns" in lines[0] and "not allowed" in lines[0]


def test_the_same_report_twice_counts_once_and_unserved_episodes_are_dropped_alone(ros_env):
    from goid_curriculum.common.pointcloud import cloud_to_goals
    from goid_curriculum.curriculum_node import CurriculumNode

    node = CurriculumNode(parameter_overrides={"coverage_every": 0})
    try:
        RequestGoals = ros.get_type("goid_interfaces/srv/RequestGoals")
        response = node.on_request_goals(RequestGoals.Request(iteration=1, num_goid=4, num_easy=2),
                                         RequestGoals.Response())
        assert response.ok, response.error
        goals, _ = cloud_to_goals(response.goals)
        report = goals_to_cloud(goals, {"success": np.ones(6), "iteration": np.ones(6),
                                        "goal_index": np.arange(6)})
        node.on_reports(report)
        node.on_reports(report)  # a peer replaying it, or a bag played back into the run
        assert node.duplicate_reports == 6 and len(node.curriculum._report_index) == 6
        stranger = goals_to_cloud(np.vstack([goals[:2], [[3.9, -3.9]]]),
                                  {"success": np.zeros(3), "iteration": np.ones(3), "goal_index": [0, 1, 5]})
        rejected = node.rejected_reports
        node.on_reports(stranger)
        assert node.rejected_reports == rejected + 1 and len(node.curriculum._report_index) == 8
        values = {kv.key: kv.value for kv in node.stats_message().status[0].values}
        assert float(values["reports/duplicates"]) == 6
    finally:
        node.destroy_node()


# -- a run's graph is its own --------------------------------------------------------------------------------

def test_a_second_goid_train_on_the_same_domain_refuses_in_one_line_and_the_first_goes_on(ros_env, tmp_path):
    from e2e_helpers import TINY_BUDGET, finish, run_goid, start_goid, wait_for

    first_dir, second_dir = tmp_path / "first", tmp_path / "second"
    first = start_goid(ros_env, "train", *TINY_BUDGET, "--iterations", "3", "--out", str(first_dir),
                       stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        wait_for(lambda: (first_dir / "bag").exists(), 60, "the first run's bag", first)
        second = run_goid(ros_env, "train", *TINY_BUDGET, "--iterations", "1", "--out", str(second_dir))
        lines = second.stderr.strip().splitlines()
        assert second.returncode == 2 and len(lines) == 1, second.stderr
        assert "already holds a run's graph" in lines[0] and "/curriculum" in lines[0] and "ROS_DOMAIN_ID" in lines[0]
        assert not second_dir.exists()  # refused before its run directory was made
        out, err = first.communicate(timeout=180)
        assert first.returncode == 0, err[-2000:]
    finally:
        finish(first)


def test_only_the_younger_of_two_same_named_nodes_refuses(ros_env):
    """Two nodes of one name that find each other: the one announced after the other was made stops."""
    from types import SimpleNamespace

    from goid_curriculum.ros import cdr
    from goid_curriculum.ros.context import DISCOVERY_TYPE
    from goid_curriculum.ros.typesys import get_type

    node = ros.Node("twin")
    refused = []
    node.refuse_as_duplicate = refused.append  # the real one stops this test process's graph
    entities, entity, gid_type = (get_type(DISCOVERY_TYPE), get_type("rmw_dds_common/msg/NodeEntitiesInfo"),
                                  get_type("rmw_dds_common/msg/Gid"))

    def announce(peer: int, source_timestamp: int) -> None:
        gid = gid_type(data=[peer] * len(node.context.gid))
        twin = entity(node_namespace="/", node_name="twin", reader_gid_seq=[], writer_gid_seq=[])
        data = bytes(cdr.serialize_to_buffer(entities(gid=gid, node_entities_info_seq=[twin])))
        node.context._on_discovery(data, SimpleNamespace(source_timestamp=source_timestamp))

    announce(1, node.created_wall_ns + 1_000_000)  # a newcomer's: this node was first and serves on
    assert refused == []
    announce(2, node.created_wall_ns - 1_000_000)  # announced before this node was made: this one stops
    assert refused == [bytes([2] * len(node.context.gid))]
    announce(1, node.created_wall_ns + 5_000_000)  # the newcomer again (an endpoint it added): still the newcomer
    assert len(refused) == 1
    node.destroy_node()


def test_of_two_same_named_nodes_started_together_exactly_one_stops(ros_env):
    """Two processes that make /curriculum at once and see each other only then: the later stops, the other serves."""
    from e2e_helpers import terminate

    command = [sys.executable, "-m", "goid_curriculum.curriculum_node", "--ros-args", "-p", "coverage_every:=0"]
    both = [subprocess.Popen(command, env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            for _ in range(2)]
    try:
        deadline = time.monotonic() + 60
        while all(process.poll() is None for process in both):
            assert time.monotonic() < deadline, "neither of two same-named nodes stopped"
            time.sleep(0.05)
        time.sleep(2.0)  # long after both have seen each other's announcement
        stopped = [process for process in both if process.poll() is not None]
        assert len(stopped) == 1, "both same-named nodes stopped"
        _out, err = stopped[0].communicate(timeout=10)
        assert stopped[0].returncode == 2 and "node /curriculum is already on the graph" in err, err
    finally:
        statuses = [terminate(process) for process in both]
    assert sorted(statuses) == [0, 2]  # the one that served stops cleanly on SIGTERM


def test_a_second_node_of_a_name_on_the_graph_refuses_to_start(ros_env):
    command = [sys.executable, "-m", "goid_curriculum.curriculum_node", "--ros-args", "-p", "coverage_every:=0"]
    holder = subprocess.Popen(command, env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        node = ros.Node("graph_watcher")
        deadline = time.monotonic() + 30
        while not any(name == "curriculum" for _ns, name, _ in node.context.discovered_nodes()):
            assert time.monotonic() < deadline and holder.poll() is None, "the first curriculum node never showed up"
            time.sleep(0.05)
        # In this process, where the graph is known already: refused at construction.
        with pytest.raises(ros.DuplicateNodeError, match="node /curriculum is already on the graph"):
            ros.Node("curriculum")
        # A process of its own, which learns of the first only after it started: refused within moments.
        second = subprocess.run(command, env=ros_env, capture_output=True, text=True, timeout=60)
        errors = [line for line in second.stderr.splitlines() if "error" in line.lower()]
        assert second.returncode == 2, second.stderr
        assert errors and all("already on the graph" in line for line in errors), second.stderr
        assert holder.poll() is None  # the first one serves on
        node.destroy_node()
    finally:
        from e2e_helpers import terminate

        assert terminate(holder) == 0  # the first node stops cleanly on SIGTERM
