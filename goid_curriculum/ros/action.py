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
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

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
        message.goal_id.uuid = np.frombuffer(self.goal_id, np.uint8)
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
        now = time.time()
        with self.lock:
            self._forget_expired(now)
            accepted = goal_id not in self.goals and (self.goal_callback is None or
                                                      bool(self.goal_callback(request.goal)))
            if accepted:
                handle = ServerGoalHandle(self, goal_id, request.goal, now)
                self.goals[goal_id] = handle
        response.accepted, response.stamp = accepted, time_msg(now)
        if accepted:
            self.publish_status()
            threading.Thread(target=self._run, args=(handle,), name=f"action-{goal_id.hex()[:8]}",
                             daemon=True).start()
        return response

    def _on_get_result(self, request: Any, reply: Callable[[Any], None]) -> None:
        goal_id = bytes(np.asarray(request.goal_id.uuid, dtype=np.uint8))
        with self.lock:
            handle = self.goals.get(goal_id)
            if handle is not None and handle.is_active:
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
        response.goals_canceling = [goal_info(goal_id=self._uuid(h.goal_id), stamp=time_msg(h.accepted_at))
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

    def _uuid(self, goal_id: bytes) -> Any:
        return get_type("unique_identifier_msgs/msg/UUID")(uuid=np.frombuffer(goal_id, np.uint8))

    def publish_status(self) -> None:
        """The status of every goal kept, on ``/name/_action/status``."""
        goal_info = get_type("action_msgs/msg/GoalInfo")
        with self.lock:
            statuses = [self.goal_status_type(goal_info=goal_info(goal_id=self._uuid(h.goal_id),
                                                                  stamp=time_msg(h.accepted_at)),
                                              status=h.status) for h in self.goals.values()]
        self.status_pub.publish(self.status_array_type(status_list=statuses))
