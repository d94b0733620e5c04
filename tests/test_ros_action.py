"""ROS 2 actions on the wire: a client made only of ROS 2's action names and types against ActionServer."""

import threading
import time

import numpy as np
import pytest

from goid_curriculum import ros
from goid_curriculum.ros import action

ACTION = "goid_interfaces/action/ReachGoal"
JAZZY_CANCEL_GOAL_HASH = "RIHS01_573d8b0a534451d7bc2ac8c5ffde8ac14b8593b7001175d0cd6516dcbeb8689a"


def uuid(n: int):
    return ros.get_type("unique_identifier_msgs/msg/UUID")(uuid=np.full(16, n, np.uint8))


@pytest.fixture
def graph(ros_env):
    """A server node with /reach_goal (3 feedbacks then the result; goal [9, ...] runs until canceled)."""
    ros.init([])
    server_node, client_node = ros.Node("reach_server"), ros.Node("plain_client")
    feedback_type = ros.get_type(f"{ACTION}_Feedback")

    def execute(handle):
        far = handle.request.goal[0] == 9.0
        steps = 0
        while steps < 3 or far:
            if handle.is_cancel_requested:
                handle.canceled()
                break
            steps += 1
            handle.publish_feedback(feedback_type(distance=3.0 - steps, steps=steps))
            time.sleep(0.02)
        else:
            handle.succeed()
        return ros.get_type(f"{ACTION}_Result")(reached=not far, steps=steps, final_distance=0.0)

    server = action.ActionServer(server_node, ACTION, "/reach_goal", execute,
                                 goal_callback=lambda goal: len(goal.goal) == 2)
    executor = ros.MultiThreadedExecutor()
    for node in (server_node, client_node):
        executor.add_node(node)
    threading.Thread(target=executor.spin, daemon=True).start()
    yield server, client_node
    executor.shutdown()
    server_node.destroy_node()
    client_node.destroy_node()


def test_goal_feedback_result_cancel_and_statuses_as_ros2_defines_them(graph):
    server, node = graph
    send_goal = ros.get_type(f"{ACTION}_SendGoal")
    get_result = ros.get_type(f"{ACTION}_GetResult")
    cancel = ros.get_type("action_msgs/srv/CancelGoal")
    clients = {name: node.create_client(kind, f"/reach_goal/_action/{name}")
               for name, kind in (("send_goal", send_goal), ("get_result", get_result), ("cancel_goal", cancel))}
    feedback, statuses = [], []
    node.create_subscription(ros.get_type(f"{ACTION}_FeedbackMessage"), "/reach_goal/_action/feedback",
                             feedback.append, 10)
    node.create_subscription(ros.get_type("action_msgs/msg/GoalStatusArray"), "/reach_goal/_action/status",
                             statuses.append, action.STATUS_QOS)
    for client in clients.values():
        assert client.wait_for_service(timeout_sec=10.0)

    def goal(n, *values):
        request = send_goal.Request(goal_id=uuid(n))
        request.goal.goal = np.array(values, dtype=np.float64)
        return clients["send_goal"].call(request, timeout_sec=10.0)

    def result(n):
        return clients["get_result"].call_async(get_result.Request(goal_id=uuid(n)))

    accepted = goal(1, 1.0, 2.0)
    assert accepted.accepted and accepted.stamp.sec > 0
    outcome = result(1).result(timeout=10.0)
    assert outcome.status == action.STATUS_SUCCEEDED and outcome.result.reached and outcome.result.steps == 3
    def seen():
        return [s.status for array in statuses for s in array.status_list
                if bytes(s.goal_info.goal_id.uuid) == bytes([1] * 16)]

    deadline = time.monotonic() + 5.0
    while (not seen() or seen()[-1] != action.STATUS_SUCCEEDED) and time.monotonic() < deadline:
        time.sleep(0.02)  # the subscriptions' callbacks run in the executor, after the result's reply
    mine = [m for m in feedback if bytes(m.goal_id.uuid) == bytes([1] * 16)]
    assert [m.feedback.steps for m in mine] == [1, 2, 3]
    assert seen()[-1] == action.STATUS_SUCCEEDED and action.STATUS_EXECUTING in seen()

    assert not goal(1, 1.0, 2.0).accepted  # the id is in use
    assert not goal(3, 1.0, 2.0, 3.0).accepted  # the goal callback refuses a 3-D goal

    assert goal(2, 9.0, 0.0).accepted  # runs until canceled
    waiting = result(2)
    time.sleep(0.2)
    assert not waiting.done()
    answer = clients["cancel_goal"].call(cancel.Request(goal_info=ros.get_type("action_msgs/msg/GoalInfo")(
        goal_id=uuid(2))), timeout_sec=10.0)
    assert answer.return_code == action.ERROR_NONE and [bytes(g.goal_id.uuid) for g in answer.goals_canceling] == [
        bytes([2] * 16)]
    assert waiting.result(timeout=10.0).status == action.STATUS_CANCELED

    info = ros.get_type("action_msgs/msg/GoalInfo")
    assert clients["cancel_goal"].call(cancel.Request(goal_info=info(goal_id=uuid(7))),
                                       timeout_sec=10.0).return_code == action.ERROR_UNKNOWN_GOAL_ID
    assert clients["cancel_goal"].call(cancel.Request(goal_info=info(goal_id=uuid(1))),
                                       timeout_sec=10.0).return_code == action.ERROR_GOAL_TERMINATED
    assert result(7).result(timeout=10.0).status == action.STATUS_UNKNOWN


def test_the_wire_names_and_the_cancel_types_hash_are_ros2s(graph):
    server, node = graph
    assert ros.type_hash("action_msgs/srv/CancelGoal") == JAZZY_CANCEL_GOAL_HASH
    topics = set()
    deadline = time.monotonic() + 10.0
    wanted = {"rq/reach_goal/_action/send_goalRequest", "rr/reach_goal/_action/send_goalReply",
              "rq/reach_goal/_action/get_resultRequest", "rq/reach_goal/_action/cancel_goalRequest",
              "rt/reach_goal/_action/feedback", "rt/reach_goal/_action/status"}
    while not wanted <= topics and time.monotonic() < deadline:
        topics = {e.topic_name for kind in ("publications", "subscriptions") for e in node.context.endpoints(kind)}
        time.sleep(0.05)
    assert wanted <= topics, sorted(wanted - topics)


def test_a_result_asked_for_after_succeed_but_before_execute_returns_is_the_real_result(ros_env):
    # execute() ends the goal with succeed() and returns its result later: a get_result in between waits.
    ros.init([])
    server_node, client_node = ros.Node("finishing_server"), ros.Node("finishing_client")
    result_type = ros.get_type(f"{ACTION}_Result")
    succeeded, release = threading.Event(), threading.Event()

    def execute(handle):
        handle.succeed()
        succeeded.set()
        release.wait(10.0)
        return result_type(reached=True, steps=7, final_distance=0.1)

    action.ActionServer(server_node, ACTION, "/reach_goal", execute)
    executor = ros.MultiThreadedExecutor()
    for node in (server_node, client_node):
        executor.add_node(node)
    threading.Thread(target=executor.spin, daemon=True).start()
    try:
        client = action.ActionClient(client_node, ACTION, "/reach_goal")
        assert client.wait_for_server(timeout_sec=10.0)
        handle = client.send_goal_async(ros.get_type(f"{ACTION}_Goal")(goal=[1.0, 2.0])).result(timeout=10.0)
        assert succeeded.wait(10.0)
        pending = handle.get_result_async()
        time.sleep(0.3)  # the request reaches the server while the goal is SUCCEEDED without a result
        assert not pending.done()
        release.set()
        answer = pending.result(timeout=10.0)
        assert answer.status == action.STATUS_SUCCEEDED and answer.result.steps == 7 and answer.result.reached
    finally:
        release.set()
        executor.shutdown()
        server_node.destroy_node()
        client_node.destroy_node()
