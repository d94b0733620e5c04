"""In-process pub/sub, services, timers, executors (one participant, several nodes)."""

import threading
import time

import numpy as np
import pytest

from goid_curriculum import ros


def test_pubsub_and_service_in_one_process(ros_env):
    ros.init([])
    string_type = ros.get_type("std_msgs/msg/String")
    collect = ros.get_type("goid_interfaces/srv/Collect")
    talker, listener = ros.Node("talker"), ros.Node("listener")
    received = []
    listener.create_subscription(string_type, "/chatter", lambda msg: received.append(msg.data), 10)
    publisher = talker.create_publisher(string_type, "/chatter", ros.qos.DEFAULT)
    assert publisher.wait_for_subscribers(1, timeout_sec=5.0)
    publisher.publish(string_type(data="hi"))
    assert ros.spin_once(listener, timeout_sec=5.0)
    assert received == ["hi"]

    def handle(request, response):
        response.ok = True
        response.batch.observations = np.arange(request.num_samples, dtype=np.float32)
        return response

    talker.create_service(collect, "/sim/collect", handle)
    client = listener.create_client(collect, "/sim/collect")
    assert client.wait_for_service(timeout_sec=5.0)
    future = client.call_async(collect.Request(num_samples=7))
    ros.spin_until_future_complete(talker, future, timeout_sec=5.0)
    response = future.result(timeout=1.0)
    assert response.ok
    np.testing.assert_array_equal(response.batch.observations, np.arange(7, dtype=np.float32))


def test_nested_service_call_does_not_deadlock(ros_env):
    """A handler of one node calls another in-process node's service (curriculum -> /sim/evaluate)."""
    ros.init([])
    evaluate = ros.get_type("goid_interfaces/srv/Evaluate")
    request_goals = ros.get_type("goid_interfaces/srv/RequestGoals")
    sim, curriculum, learner = ros.Node("sim"), ros.Node("curriculum"), ros.Node("learner")

    def on_evaluate(request, response):
        response.ok = True
        response.success = np.full(request.rollouts_per_goal, 0.5, np.float32)
        return response

    sim.create_service(evaluate, "/sim/evaluate", on_evaluate)
    inner = curriculum.create_client(evaluate, "/sim/evaluate")

    def on_request_goals(request, response):
        result = inner.call(evaluate.Request(rollouts_per_goal=3), timeout_sec=5.0)
        response.ok = bool(result.ok)
        response.iteration = request.iteration
        return response

    curriculum.create_service(request_goals, "/curriculum/request_goals", on_request_goals)
    outer = learner.create_client(request_goals, "/curriculum/request_goals")
    executor = ros.MultiThreadedExecutor(num_threads=3)
    for node in (sim, curriculum, learner):
        executor.add_node(node)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    assert inner.wait_for_service(5.0) and outer.wait_for_service(5.0)
    response = outer.call(request_goals.Request(iteration=4), timeout_sec=10.0)
    assert response.ok and response.iteration == 4
    executor.shutdown()


def test_timer_and_absent_service_timeout(ros_env):
    ros.init([])
    node = ros.Node("timed")
    ticks = []
    node.create_timer(0.02, lambda: ticks.append(time.monotonic()))
    deadline = time.monotonic() + 2.0
    while len(ticks) < 3 and time.monotonic() < deadline:
        ros.spin_once(node, timeout_sec=0.5)
    assert len(ticks) >= 3
    client = node.create_client(ros.get_type("goid_interfaces/srv/Collect"), "/nobody/home")
    assert not client.wait_for_service(timeout_sec=0.2)
    start = time.monotonic()
    with pytest.raises(ros.ServiceTimeout, match="/nobody/home"):
        client.call(client.srv_type.Request(), timeout_sec=0.3)
    assert time.monotonic() - start < 2.0


def test_the_graph_sees_publishers_come_and_go(ros_env):
    # The graph caches its builtin-topic reads until DDS delivers a sample not read before.
    ros.init([])
    string_type = ros.get_type("std_msgs/msg/String")
    node = ros.Node("watcher")
    assert node.count_publishers("/appears") == 0
    assert node.count_publishers("/appears") == 0  # the cached answer

    def wait_for(count: int) -> bool:
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            if node.count_publishers("/appears") == count:
                return True
            time.sleep(0.02)
        return False

    publishers = [ros.Node(f"talker_{i}").create_publisher(string_type, "/appears", ros.qos.DEFAULT) for i in range(2)]
    assert wait_for(2)
    assert ("/appears", ["std_msgs/msg/String"]) in node.get_topic_names_and_types()
    publishers[0].destroy()
    assert wait_for(1)
    publishers[1].destroy()
    assert wait_for(0)
    assert "/appears" not in dict(node.get_topic_names_and_types())


def test_a_deferred_service_answers_later_while_the_node_serves_on(ros_env):
    """A deferred handler returns at once; its reply comes from another thread, after later requests' replies."""
    ros.init([])
    evaluate = ros.get_type("goid_interfaces/srv/Evaluate")
    server, caller = ros.Node("slow_server"), ros.Node("caller")
    pending = []

    def later(request, reply):
        pending.append((request.rollouts_per_goal, reply))

    def now(request, response):
        response.ok, response.success = True, [float(request.rollouts_per_goal)]
        return response

    server.create_service(evaluate, "/slow", later, deferred=True)
    server.create_service(evaluate, "/fast", now)
    executor = ros.SingleThreadedExecutor()
    executor.add_node(server)
    threading.Thread(target=executor.spin, daemon=True).start()
    try:
        slow, fast = caller.create_client(evaluate, "/slow"), caller.create_client(evaluate, "/fast")
        assert slow.wait_for_service(timeout_sec=5.0) and fast.wait_for_service(timeout_sec=5.0)
        waiting = slow.call_async(evaluate.Request(rollouts_per_goal=3))
        # The node is not held by the open request: another service of it answers meanwhile.
        assert list(fast.call(evaluate.Request(rollouts_per_goal=5), timeout_sec=5.0).success) == [5.0]
        deadline = time.monotonic() + 5.0
        while not pending and time.monotonic() < deadline:
            time.sleep(0.01)
        assert not waiting.done()
        (rollouts, reply), = pending
        answer = evaluate.Response(ok=True, success=[float(rollouts)])
        threading.Thread(target=reply, args=(answer,)).start()
        assert list(waiting.result(timeout=5.0).success) == [3.0]
        reply(evaluate.Response(ok=False))  # a second reply to the same request is not sent
        assert list(fast.call(evaluate.Request(rollouts_per_goal=1), timeout_sec=5.0).success) == [1.0]
    finally:
        executor.shutdown()
        server.destroy_node()
        caller.destroy_node()
