"""`goid play`: a run's policy as the policy node; `goid goal`: send it a goal and watch the feedback."""

from __future__ import annotations

import argparse
import math
import threading
import time
from pathlib import Path

from goid_curriculum.common.tasks import TASKS, format_goal

FEEDBACK_EVERY_S = 0.5  # seconds between the feedback lines `goid goal` prints


def cmd_play(args: argparse.Namespace) -> int:
    from goid_curriculum.cli.main import CliError
    from policy_node.node import main as policy_node_main

    if args.run is None and not args.straight:
        raise CliError("give a RUN (a run directory, bag or actor .safetensors file), or --straight with --env")
    if args.export_policy is not None:
        return export_policy(args)
    argv = ["--rate", repr(args.rate), "--sample", str(args.sample).lower(), "--seed", str(args.seed),
            "--horizon", str(args.horizon), "--from-start", str(not args.from_here).lower()]
    if args.run is not None:
        argv += ["--run", str(args.run)]
    if args.iteration is not None:
        argv += ["--iteration", str(args.iteration)]
    if args.env:
        argv += ["--env", args.env]
    if args.straight:
        argv += ["--policy", "straight"]
    print("give a goal: RViz's 2D Goal Pose (/goal_pose), `goid goal X Y`, or "
          "`ros2 action send_goal /reach_goal goid_interfaces/action/ReachGoal \"{goal: [X, Y]}\" --feedback`; "
          "Ctrl-C stops", flush=True)
    return policy_node_main(argv + (["--ros-args", *args.ros_args] if args.ros_args is not None else []))


def export_policy(args: argparse.Namespace) -> int:
    """Write the actor `goid play` would play to a .safetensors file, and stop."""
    from goid_curriculum.cli.main import CliError
    from goid_curriculum.cli.paths import checked_output_file
    from goid_curriculum.runs.policy_source import ACTOR_SUFFIX, load_played_policy

    checked_output_file(args.export_policy, "--export-policy", suffixes=(ACTOR_SUFFIX,))
    try:
        played = load_played_policy(args.run, args.iteration, args.env or "")
    except ValueError as error:
        raise CliError(str(error)) from None
    temporary = args.export_policy.with_name(args.export_policy.name + ".tmp")
    temporary.write_bytes(played.data)
    temporary.replace(args.export_policy)
    print(f"wrote {args.export_policy}: {played.describe()}; play it with goid play {args.export_policy} "
          f"--env {played.env}")
    return 0


def cmd_goal(args: argparse.Namespace) -> int:
    from goid_curriculum import ros
    from goid_curriculum.cli.main import CliError
    from goid_curriculum.ros.action import STATUS_NAMES, STATUS_SUCCEEDED, ActionClient
    from policy_node.node import ACTION_TYPE

    if not all(math.isfinite(v) for v in args.goal):
        raise CliError(f"goal {args.goal} is not finite; give numbers, e.g. goid goal 2 0")
    ros.init([])
    node = ros.Node(f"goid_goal_{int(time.time() * 1000) % 1_000_000}")
    executor = ros.MultiThreadedExecutor()
    executor.add_node(node)
    try:
        threading.Thread(target=executor.spin, daemon=True).start()
        client = ActionClient(node, ACTION_TYPE, args.action)
        if not client.wait_for_server(timeout_sec=args.wait):
            raise CliError(f"no server of {args.action} after {args.wait:g} s; start one with `goid play RUN`")
        shown = format_goal(args.goal)
        last_line = [0.0]

        def on_feedback(feedback) -> None:
            now = time.monotonic()
            if now - last_line[0] >= FEEDBACK_EVERY_S:
                last_line[0] = now
                print(f"  step {feedback.steps:5d}  {feedback.distance:6.2f} m to go  at "
                      f"({feedback.pose.position.x:.2f}, {feedback.pose.position.y:.2f})", flush=True)

        goal = ros.get_type(f"{ACTION_TYPE}_Goal")(goal=list(args.goal))
        handle = client.send_goal(goal, feedback_callback=on_feedback, timeout_sec=10.0)
        if not handle.accepted:
            raise CliError(f"goal {shown} refused by {args.action} (its log says why: a wall, outside the goal "
                           "space, or the wrong number of values)")
        print(f"goal {shown} accepted", flush=True)
        result_future = handle.get_result_async()
        if args.cancel_after is not None and not result_future.wait(args.cancel_after):
            handle.cancel_goal_async().result(timeout=10.0)
        answer = result_future.result(timeout=args.timeout)
        result = answer.result
        print(f"{STATUS_NAMES.get(answer.status, answer.status)}: {'reached' if result.reached else 'not reached'} "
              f"after {result.steps} steps ({result.seconds:.2f} s simulated), {result.final_distance:.2f} m from "
              f"the goal")
        return 0 if answer.status == STATUS_SUCCEEDED and result.reached else 1
    except ros.ServiceTimeout as error:
        raise CliError(f"{error}; is the policy node still running?") from None
    finally:
        executor.shutdown()
        node.destroy_node()
        ros.shutdown()


def register(subparsers) -> None:
    """Add play and goal to `goid`."""
    play = subparsers.add_parser(
        "play", help="serve a run's policy as an action: give it goals from RViz, Foxglove or ros2 action",
        description="The policy node in this process: the run's policy drives one copy of its task at real time "
                    "to the goals it gets on /reach_goal (goid_interfaces/action/ReachGoal) or /goal_pose "
                    "(RViz's 2D Goal Pose), and publishes /policy/agent_pose, /policy/path, /policy/goal_marker, "
                    "/policy/scene and /tf.")
    play.add_argument("run", type=Path, nargs="?", metavar="RUN",
                      help="run directory (bags/NAME), one of its bags, or an actor .safetensors file (with --env)")
    play.add_argument("--iteration", type=int, help="the policy after this iteration (default: the last logged)")
    play.add_argument("--rate", type=float, default=1.0,
                      help="simulated time per real time (default 1.0; 0: as fast as possible)")
    play.add_argument("--sample", action="store_true", help="sample actions (default: the policy's mean action)")
    play.add_argument("--seed", type=int, default=0, help="seed of sampled actions and reset noise (default 0)")
    play.add_argument("--horizon", type=int, default=0, help="control steps per goal (default: the env's)")
    play.add_argument("--from-here", action="store_true",
                      help="each goal from where the agent is (default: from the task's start at rest, as trained)")
    play.add_argument("--env", choices=sorted(TASKS), help="task (default: the run's)")
    play.add_argument("--straight", action="store_true",
                      help="drive a point mass straight at the goal instead of a policy (no run needed)")
    play.add_argument("--export-policy", type=Path, metavar="FILE.safetensors",
                      help="write the policy to this actor file (for goid play FILE --env ENV) instead of playing it")
    play.add_argument("--ros-args", dest="ros_args", nargs=argparse.REMAINDER, default=None,
                      help="ROS arguments for the node, last: --ros-args -r __ns:=/robot -p idle_rate:=5.0")
    play.set_defaults(func=cmd_play)

    goal = subparsers.add_parser(
        "goal", help="send a goal to a playing policy and print its feedback",
        description="A ReachGoal action client: sends the goal, prints feedback every 0.5 s and the result. "
                    "Exit status 0 reached, 1 not reached (timed out, canceled, preempted), 2 refused.")
    goal.add_argument("goal", type=float, nargs="+", metavar="VALUE", help="the goal, e.g. 2 0 for (x, y)")
    goal.add_argument("--action", default="/reach_goal", help="the action's name (default /reach_goal)")
    goal.add_argument("--wait", type=float, default=10.0, help="seconds to wait for the server (default 10)")
    goal.add_argument("--timeout", type=float, default=600.0, help="seconds to wait for the result (default 600)")
    goal.add_argument("--cancel-after", type=float, metavar="S", help="cancel the goal after S seconds")
    goal.set_defaults(func=cmd_goal)
