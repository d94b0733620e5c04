"""ROS 2 actions over the runtime's services and topics, as rcl_action / rclpy.action define them.

An action ``/name`` of type ``pkg/action/X`` is, on the wire (rcl_action's names and types):

- services ``/name/_action/send_goal`` (``X_SendGoal``: goal id and goal -> accepted, stamp),
  ``/name/_action/get_result`` (``X_GetResult``: goal id -> status, result; answered once the goal has
  ended) and ``/name/_action/cancel_goal`` (``action_msgs/srv/CancelGoal``);
- topics ``/name/_action/feedback`` (``X_FeedbackMessage``) and ``/name/_action/status``
  (``action_msgs/msg/GoalStatusArray``, reliable, transient local, depth 1).

`ActionServer` runs each accepted goal's `execute(handle)` in a thread of its own, so the node keeps
serving cancel and result requests meanwhile; `execute` returns the result after calling
`handle.succeed()`, `handle.abort()` or `handle.canceled()` (none: succeeded, or canceled once a
cancel was requested). Results are kept `result_timeout_s` after their goal ended (rcl_action: 15 min).
The nil goal id (16 zero bytes) is refused: it is CancelGoal's "every goal".

`ActionClient` is rclpy.action.ActionClient's shape: `send_goal_async(goal, feedback_callback)` gives a
future of a `ClientGoalHandle` (accepted, goal id, stamp), whose `get_result_async()` and
`cancel_goal_async()` give the GetResult and CancelGoal responses; goal ids are random UUIDs (version 4).
"""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Callable
from typing import Any

import numpy as np

from goid_curriculum.ros.futures import Future
from goid_curriculum.ros.qos import DurabilityPolicy as Durability
from goid_curriculum.ros.qos import QoSProfile
from goid_curriculum.ros.typesys import get_type, register_service_definition

# action_msgs/msg/GoalStatus
STATUS_UNKNOWN, STATUS_ACCEPTED, STATUS_EXECUTING, STATUS_CANCELING = 0, 1, 2, 3
STATUS_SUCCEEDED, STATUS_CANCELED, STATUS_ABORTED = 4, 5, 6
TERMINAL = (STATUS_SUCCEEDED, STATUS_CANCELED, STATUS_ABORTED)
# action_msgs/srv/CancelGoal return codes
ERROR_NONE, ERROR_REJECTED, ERROR_UNKNOWN_GOAL_ID, ERROR_GOAL_TERMINATED = 0, 1, 2, 3
CANCEL_GOAL = "action_msgs/srv/CancelGoal"
# Jazzy's action_msgs/srv/CancelGoal.srv, without its comments (rosbags' typestore has no services).
CANCEL_GOAL_DEFINITION = ("GoalInfo goal_info\n---\nint8 ERROR_NONE=0\nint8 ERROR_REJECTED=1\n"
                          "int8 ERROR_UNKNOWN_GOAL_ID=2\nint8 ERROR_GOAL_TERMINATED=3\n"
                          "int8 return_code\nGoalInfo[] goals_canceling\n")
STATUS_QOS = QoSProfile(depth=1, durability=Durability.TRANSIENT_LOCAL)  # rcl_action's status default
RESULT_TIMEOUT_S = 900.0
NIL_GOAL_ID = bytes(16)
STATUS_NAMES = {STATUS_UNKNOWN: "UNKNOWN", STATUS_ACCEPTED: "ACCEPTED", STATUS_EXECUTING: "EXECUTING",
                STATUS_CANCELING: "CANCELING", STATUS_SUCCEEDED: "SUCCEEDED", STATUS_CANCELED: "CANCELED",
                STATUS_ABORTED: "ABORTED"}


def cancel_goal_type() -> type:
    """``action_msgs/srv/CancelGoal``, registered on first use."""
    try:
        return get_type(CANCEL_GOAL)
    except LookupError:
        register_service_definition(CANCEL_GOAL, CANCEL_GOAL_DEFINITION)
        return get_type(CANCEL_GOAL)


def action_names(name: str) -> dict[str, str]:
    """The five endpoint names of the action ``name`` (absolute)."""
    base = name.rstrip("/")
    return {part: f"{base}/_action/{part}" for part in ("send_goal", "get_result", "cancel_goal", "feedback",
                                                         "status")}


def time_msg(seconds: float) -> Any:
    """builtin_interfaces/msg/Time of a time in seconds."""
    stamp = get_type("builtin_interfaces/msg/Time")()
    stamp.sec, stamp.nanosec = int(seconds), int(round((seconds % 1) * 1e9)) % 1_000_000_000
    return stamp


def uuid_msg(goal_id: bytes) -> Any:
    """unique_identifier_msgs/msg/UUID of a goal id's 16 bytes."""
    return get_type("unique_identifier_msgs/msg/UUID")(uuid=np.frombuffer(goal_id, np.uint8))


def seconds_of(stamp: Any) -> float:
    return float(stamp.sec) + float(stamp.nanosec) * 1e-9


class ServerGoalHandle:
    """One goal of an ActionServer: its id, request, status and feedback."""

    def __init__(self, server: ActionServer, goal_id: bytes, request: Any, accepted_at: float):
        self.server, self.goal_id, self.request = server, goal_id, request
        self.accepted_at = accepted_at
        self.status = STATUS_ACCEPTED
        self.result: Any = None
        self.ended_at: float | None = None
        self.result_waiters: list[Callable[[Any], None]] = []
        self.cancel_requested = threading.Event()

    @property
    def is_cancel_requested(self) -> bool:
        """True once a cancel request was accepted for this goal."""
        return self.cancel_requested.is_set()

    @property
    def is_active(self) -> bool:
        """Accepted, executing or canceling: not ended."""
        return self.status not in TERMINAL

    def publish_feedback(self, feedback: Any) -> None:
        """Send feedback (an ``X_Feedback``) on the action's feedback topic."""
        message = self.server.feedback_type()
        message.goal_id = uuid_msg(self.goal_id)
        message.feedback = feedback
        self.server.feedback_pub.publish(message)

    def succeed(self) -> None:
        """End the goal as succeeded (its result follows from `execute`)."""
        self.server._set_status(self, STATUS_SUCCEEDED)

    def abort(self) -> None:
        """End the goal as aborted."""
        self.server._set_status(self, STATUS_ABORTED)

    def canceled(self) -> None:
        """End the goal as canceled (after a cancel request)."""
        self.server._set_status(self, STATUS_CANCELED)


class ActionServer:
    """Serves an action of type ``pkg/action/X`` under ``name`` on `node` (see the module docstring).

    `execute(handle) -> X_Result` runs per accepted goal in its own thread. `goal_callback(goal) ->
    bool` may refuse a goal (accepted: false); `cancel_callback(handle) -> bool` may refuse a cancel.
    A goal id already in use is refused, as rcl_action refuses it.
    """

    def __init__(self, node: Any, action_type: str, name: str, execute: Callable[[ServerGoalHandle], Any],
                 goal_callback: Callable[[Any], bool] | None = None,
                 cancel_callback: Callable[[ServerGoalHandle], bool] | None = None,
                 result_timeout_s: float = RESULT_TIMEOUT_S):
        self.node, self.action_type = node, action_type
        self.execute, self.goal_callback, self.cancel_callback = execute, goal_callback, cancel_callback
        self.result_timeout_s = result_timeout_s
        names = action_names(node.resolve_name(name))
        self.names = names
        self.send_goal_type = get_type(f"{action_type}_SendGoal")
        self.get_result_type = get_type(f"{action_type}_GetResult")
        self.feedback_type = get_type(f"{action_type}_FeedbackMessage")
        self.result_type = get_type(f"{action_type}_Result")
        self.status_array_type = get_type("action_msgs/msg/GoalStatusArray")
        self.goal_status_type = get_type("action_msgs/msg/GoalStatus")
        self.goals: dict[bytes, ServerGoalHandle] = {}
        self.lock = threading.RLock()
        self.feedback_pub = node.create_publisher(self.feedback_type, names["feedback"], 10)
        self.status_pub = node.create_publisher(self.status_array_type, names["status"], STATUS_QOS)
        node.create_service(self.send_goal_type, names["send_goal"], self._on_send_goal)
        node.create_service(self.get_result_type, names["get_result"], self._on_get_result, deferred=True)
        node.create_service(cancel_goal_type(), names["cancel_goal"], self._on_cancel_goal)
        self.publish_status()

    # -- the three services ----------------------------------------------------------------------

    def _on_send_goal(self, request: Any, response: Any) -> Any:
        goal_id = bytes(np.asarray(request.goal_id.uuid, dtype=np.uint8))
        handle = self._accept(goal_id, request.goal)
        response.accepted = handle is not None
        response.stamp = time_msg(handle.accepted_at if handle is not None else time.time())
        return response

    def start_goal(self, goal: Any) -> ServerGoalHandle | None:
        """Run a goal that reached the node another way (a topic) as if a client had sent it; None if refused.

        It gets a random id, appears on the status topic and sends feedback like any other goal.
        """
        return self._accept(uuid.uuid4().bytes, goal)

    def _accept(self, goal_id: bytes, goal: Any) -> ServerGoalHandle | None:
        now = time.time()
        with self.lock:
            self._forget_expired(now)
            if goal_id == NIL_GOAL_ID:
                self.node.get_logger().warning(f"action {self.names['send_goal']}: refused a goal with the nil "
                                               "goal id (16 zero bytes): send a random UUID")
                return None
            if goal_id in self.goals or (self.goal_callback is not None and not self.goal_callback(goal)):
                return None
            handle = ServerGoalHandle(self, goal_id, goal, now)
            self.goals[goal_id] = handle
        self.publish_status()
        threading.Thread(target=self._run, args=(handle,), name=f"action-{goal_id.hex()[:8]}", daemon=True).start()
        return handle

    def _on_get_result(self, request: Any, reply: Callable[[Any], None]) -> None:
        goal_id = bytes(np.asarray(request.goal_id.uuid, dtype=np.uint8))
        with self.lock:
            handle = self.goals.get(goal_id)
            # Between its terminal status and its stored result a goal is still finishing: wait for it.
            if handle is not None and (handle.is_active or handle.ended_at is None):
                handle.result_waiters.append(reply)
                return
        response = self.get_result_type.Response()
        if handle is None:
            response.status = STATUS_UNKNOWN
        else:
            response.status, response.result = handle.status, handle.result
        reply(response)

    def _on_cancel_goal(self, request: Any, response: Any) -> Any:
        goal_id = bytes(np.asarray(request.goal_info.goal_id.uuid, dtype=np.uint8))
        before = seconds_of(request.goal_info.stamp)
        everything = goal_id == bytes(16)
        with self.lock:
            if everything:
                wanted = [h for h in self.goals.values() if not before or h.accepted_at <= before]
            elif goal_id in self.goals:
                wanted = [self.goals[goal_id]] + [h for h in self.goals.values()
                                                  if before and h.accepted_at <= before and h.goal_id != goal_id]
            else:
                response.return_code = ERROR_UNKNOWN_GOAL_ID
                return response
            active = [h for h in wanted if h.is_active]
            if wanted and not active:
                response.return_code = ERROR_GOAL_TERMINATED
                return response
            canceling = [h for h in active if self.cancel_callback is None or self.cancel_callback(h)]
            for handle in canceling:
                handle.cancel_requested.set()
                if handle.status != STATUS_CANCELING:
                    handle.status = STATUS_CANCELING
        goal_info = get_type("action_msgs/msg/GoalInfo")
        response.goals_canceling = [goal_info(goal_id=uuid_msg(h.goal_id), stamp=time_msg(h.accepted_at))
                                    for h in canceling]
        response.return_code = ERROR_NONE if canceling or everything else ERROR_REJECTED
        if canceling:
            self.publish_status()
        return response

    # -- running a goal --------------------------------------------------------------------------

    def _run(self, handle: ServerGoalHandle) -> None:
        self._set_status(handle, STATUS_EXECUTING)
        try:
            result = self.execute(handle)
        except Exception as error:  # noqa: BLE001 - a failing goal is aborted, the server goes on
            self.node.get_logger().error(f"action {self.names['send_goal']}: {type(error).__name__}: {error}")
            result = None
            if handle.is_active:
                handle.abort()
        if handle.is_active:  # execute returned without ending the goal: succeeded, or canceled if asked to
            self._set_status(handle, STATUS_CANCELED if handle.is_cancel_requested else STATUS_SUCCEEDED)
        with self.lock:
            handle.result = result if result is not None else self.result_type()
            handle.ended_at = time.time()
            waiters, handle.result_waiters = handle.result_waiters, []
        for reply in waiters:
            response = self.get_result_type.Response()
            response.status, response.result = handle.status, handle.result
            reply(response)

    def _set_status(self, handle: ServerGoalHandle, status: int) -> None:
        with self.lock:
            if handle.status in TERMINAL:
                return
            handle.status = status
        self.publish_status()

    def _forget_expired(self, now: float) -> None:
        for goal_id in [g for g, h in self.goals.items() if h.ended_at and now - h.ended_at > self.result_timeout_s]:
            del self.goals[goal_id]

    def publish_status(self) -> None:
        """The status of every goal kept, on ``/name/_action/status``."""
        goal_info = get_type("action_msgs/msg/GoalInfo")
        with self.lock:
            statuses = [self.goal_status_type(goal_info=goal_info(goal_id=uuid_msg(h.goal_id),
                                                                  stamp=time_msg(h.accepted_at)),
                                              status=h.status) for h in self.goals.values()]
        self.status_pub.publish(self.status_array_type(status_list=statuses))


class ClientGoalHandle:
    """A goal an ActionClient sent: whether it was accepted, its id and stamp, its last known status."""

    def __init__(self, client: ActionClient, goal_id: bytes, accepted: bool, stamp: Any):
        self.client, self.goal_id, self.accepted, self.stamp = client, goal_id, accepted, stamp
        self.status = STATUS_ACCEPTED if accepted else STATUS_UNKNOWN

    def get_result_async(self) -> Future:
        """A future of the ``X_GetResult`` response (``status``, ``result``), done when the goal ends."""
        request = self.client.get_result_type.Request(goal_id=uuid_msg(self.goal_id))
        return self.client.get_result_client.call_async(request)

    def cancel_goal_async(self) -> Future:
        """A future of the ``action_msgs/srv/CancelGoal`` response for this goal."""
        info = get_type("action_msgs/msg/GoalInfo")(goal_id=uuid_msg(self.goal_id))
        return self.client.cancel_client.call_async(cancel_goal_type().Request(goal_info=info))


class ActionClient:
    """Sends goals to the action ``name`` of type ``pkg/action/X`` (see the module docstring)."""

    def __init__(self, node: Any, action_type: str, name: str):
        self.node, self.action_type = node, action_type
        self.names = action_names(node.resolve_name(name))
        self.send_goal_type = get_type(f"{action_type}_SendGoal")
        self.get_result_type = get_type(f"{action_type}_GetResult")
        self.goal_type = get_type(f"{action_type}_Goal")
        self.send_goal_client = node.create_client(self.send_goal_type, self.names["send_goal"])
        self.get_result_client = node.create_client(self.get_result_type, self.names["get_result"])
        self.cancel_client = node.create_client(cancel_goal_type(), self.names["cancel_goal"])
        self.lock = threading.Lock()
        self.feedback_callbacks: dict[bytes, Callable[[Any], None]] = {}
        self.handles: dict[bytes, ClientGoalHandle] = {}
        node.create_subscription(get_type(f"{action_type}_FeedbackMessage"), self.names["feedback"],
                                 self._on_feedback, 10)
        node.create_subscription(get_type("action_msgs/msg/GoalStatusArray"), self.names["status"],
                                 self._on_status, STATUS_QOS)

    def server_is_ready(self) -> bool:
        """True when the action's three services have a server."""
        return all(c.service_is_ready() for c in (self.send_goal_client, self.get_result_client, self.cancel_client))

    def wait_for_server(self, timeout_sec: float | None = None) -> bool:
        """Wait until the three services have a server; False after ``timeout_sec`` seconds."""
        deadline = None if timeout_sec is None else time.monotonic() + timeout_sec
        for client in (self.send_goal_client, self.get_result_client, self.cancel_client):
            remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
            if not client.wait_for_service(timeout_sec=remaining):
                return False
        return True

    def send_goal_async(self, goal: Any, feedback_callback: Callable[[Any], None] | None = None) -> Future:
        """Send ``goal`` (an ``X_Goal``); a future of its ClientGoalHandle once the server answers."""
        goal_id = uuid.uuid4().bytes
        if feedback_callback is not None:
            with self.lock:
                self.feedback_callbacks[goal_id] = feedback_callback
        request = self.send_goal_type.Request(goal_id=uuid_msg(goal_id), goal=goal)
        answer, handle_future = self.send_goal_client.call_async(request), Future()
        handle_future.timeout_message = f"action {self.names['send_goal']} did not answer"

        def accepted(done: Future) -> None:
            try:
                response = done.result(timeout=0)
            except Exception as error:  # noqa: BLE001 - the caller's future carries it
                handle_future.set_exception(error)
                return
            handle = ClientGoalHandle(self, goal_id, bool(response.accepted), response.stamp)
            with self.lock:
                if handle.accepted:
                    self.handles[goal_id] = handle
                else:
                    self.feedback_callbacks.pop(goal_id, None)
            handle_future.set_result(handle)

        answer.add_done_callback(accepted)
        return handle_future

    def send_goal(self, goal: Any, feedback_callback: Callable[[Any], None] | None = None,
                  timeout_sec: float | None = None) -> ClientGoalHandle:
        """`send_goal_async` and wait for the answer; ServiceTimeout after ``timeout_sec``."""
        return self.send_goal_async(goal, feedback_callback).result(timeout=timeout_sec)

    def forget(self, handle: ClientGoalHandle) -> None:
        """Stop routing feedback and status to a goal that has ended."""
        with self.lock:
            self.feedback_callbacks.pop(handle.goal_id, None)
            self.handles.pop(handle.goal_id, None)

    def _on_feedback(self, message: Any) -> None:
        with self.lock:
            callback = self.feedback_callbacks.get(bytes(np.asarray(message.goal_id.uuid, dtype=np.uint8)))
        if callback is not None:
            callback(message.feedback)

    def _on_status(self, message: Any) -> None:
        with self.lock:
            for status in message.status_list:
                handle = self.handles.get(bytes(np.asarray(status.goal_info.goal_id.uuid, dtype=np.uint8)))
                if handle is not None:
                    handle.status = int(status.status)

    def destroy(self) -> None:
        """Forget every goal (the node's endpoints go with the node)."""
        with self.lock:
            self.feedback_callbacks.clear()
            self.handles.clear()
