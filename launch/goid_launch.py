"""ROS 2 launch file: the goid_curriculum graph on a machine with ROS 2 Jazzy.

    ros2 launch goid_curriculum goid_launch.py env:=point_mass_multipath method:=perturbation

Starts curriculum_node, sim_node (namespace /sim), learner_node and recorder_node with the
experiment's parameter file from config/, plus the command-line overrides below. Without ROS 2,
`goid launch` starts the same processes.

Shutdown goes in the order that keeps the last checkpoint (SHUTDOWN_STAGES): when the learner exits
(training done, or SIGINT) the curriculum and the sim get SIGINT, once both are gone the recorder,
and once it is gone the launch ends. A node that exits first (a crash) starts the same chain at the
learner. On Ctrl-C the terminal's SIGINT reaches every node at once (ros2 launch then sends none of
its own); the nodes themselves keep the order (the curriculum answers the learner's last checkpoint
request, the sim aborts its collect) and each stops within 2 s, well inside sigterm_timeout.

The ordering is plain functions (`shutdown_stage`, `to_signal`) so it can be tested without ROS 2;
`launch` and `launch_ros` are imported only when the description is generated.
"""

import os
import signal

PACKAGE = "goid_curriculum"
# Who gets SIGINT when, by node name: the learner first (it saves its last complete iteration, asking
# the curriculum), then the curriculum and the sim, the recorder last (it records all of it).
SHUTDOWN_STAGES = (("learner",), ("curriculum", "sim_node"), ("recorder",))
# Seconds from the shutdown to SIGTERM (ros2 launch's default is 5) and from SIGTERM to SIGKILL. Every
# node stops within 2 s of SIGINT; the recorder may need longer to close a large bag.
SIGTERM_TIMEOUT_S = {"recorder": "10"}
DEFAULT_SIGTERM_TIMEOUT_S = "5"


def shutdown_stage(name: str) -> int:
    """The index in SHUTDOWN_STAGES of a node name (anything unknown goes last)."""
    for index, stage in enumerate(SHUTDOWN_STAGES):
        if name in stage:
            return index
    return len(SHUTDOWN_STAGES)


def to_signal(names, exited, signalled):
    """Names to SIGINT now that the nodes in `exited` have exited, in SHUTDOWN_STAGES order.

    The first stage with a live node is the one to stop; of it, the nodes not signalled yet (a
    repeated SIGINT long after the first would force a node to stop). Empty once all have exited or
    the current stage was signalled already.
    """
    stages = {}
    for name in names:
        stages.setdefault(shutdown_stage(name), []).append(name)
    for index in sorted(stages):
        alive = [name for name in stages[index] if name not in exited]
        if alive:
            return [name for name in alive if name not in signalled]
    return []


def nodes(context):
    """The four nodes, configured from config/<env>.yaml and the launch arguments, shut down in order."""
    from ament_index_python.packages import get_package_share_directory
    from launch.actions import EmitEvent, RegisterEventHandler
    from launch.event_handlers import OnProcessExit
    from launch.events import Shutdown, matches_action
    from launch.events.process import SignalProcess
    from launch.substitutions import LaunchConfiguration
    from launch_ros.actions import Node

    env = LaunchConfiguration("env").perform(context)
    params_file = os.path.join(get_package_share_directory(PACKAGE), "config", f"{env}.yaml")
    method = LaunchConfiguration("method").perform(context)
    labeling = LaunchConfiguration("labeling").perform(context)
    seed = int(LaunchConfiguration("seed").perform(context))
    iterations = int(LaunchConfiguration("iterations").perform(context))
    out = LaunchConfiguration("out").perform(context)

    def node(executable, name, parameters, **kwargs):
        return Node(package=PACKAGE, executable=executable, name=name, parameters=[params_file, parameters],
                    sigterm_timeout=SIGTERM_TIMEOUT_S.get(name, DEFAULT_SIGTERM_TIMEOUT_S), **kwargs)

    actions = {
        "recorder": node("recorder_node", "recorder", {"output": os.path.join(out, "bag")}),
        "curriculum": node("curriculum_node", "curriculum", {"generator": method, "labeling": labeling,
                                                             "seed": seed,
                                                             "checkpoint_dir": os.path.join(out, "checkpoint")}),
        "sim_node": node("sim_node", "sim_node", {"seed": seed}, namespace="sim"),
        "learner": node("learner_node", "learner", {"seed": seed, "iterations": iterations,
                                                    "checkpoint_dir": os.path.join(out, "checkpoint")}),
    }
    exited, signalled = set(), set()

    def on_exit(name):
        def handler(_event, launch_context):
            exited.add(name)
            names = to_signal(list(actions), exited, signalled)
            signalled.update(names)
            events = [EmitEvent(event=SignalProcess(signal_number=signal.SIGINT,
                                                    process_matcher=matches_action(actions[other])))
                      for other in names]
            if len(exited) == len(actions) and not launch_context.is_shutdown:
                events.append(EmitEvent(event=Shutdown(reason="every goid_curriculum node has exited")))
            return events
        return handler

    handlers = [RegisterEventHandler(OnProcessExit(target_action=action, on_exit=on_exit(name)))
                for name, action in actions.items()]
    return [*actions.values(), *handlers]


def generate_launch_description():
    """Launch arguments with the paper's defaults, then the nodes."""
    from launch.actions import DeclareLaunchArgument, OpaqueFunction

    from launch import LaunchDescription

    return LaunchDescription([
        DeclareLaunchArgument("env", default_value="point_mass_multipath",
                              description="point_mass_multipath | point_mass_cross | free_ant | maze_ant "
                                          "| free_ant_rk4 | maze_ant_rk4 | free_ant_20hz | maze_ant_20hz"),
        DeclareLaunchArgument("method", default_value="perturbation",
                              description="perturbation | goalgan | trajectory | uniform"),
        DeclareLaunchArgument("labeling", default_value="training", description="training | rollouts"),
        DeclareLaunchArgument("seed", default_value="0"),
        DeclareLaunchArgument("iterations", default_value="500"),
        DeclareLaunchArgument("out", default_value="bags/launch", description="run directory"),
        OpaqueFunction(function=nodes),
    ])
