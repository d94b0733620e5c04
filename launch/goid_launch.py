"""ROS 2 launch file: the goid_curriculum graph on a machine with ROS 2 Jazzy.

    ros2 launch goid_curriculum goid_launch.py env:=point_mass_multipath method:=perturbation out:=bags/run
    ros2 launch goid_curriculum goid_launch.py out:=bags/run      # again, after Ctrl-C: the run continues

Prepares the run directory as `goid launch` does (`goid prepare-launch`, which runs
`goid_curriculum.runs.launch.prepare_launch_run`: run.json, params.yaml, the next bag), then starts
curriculum_node, sim_node (namespace /sim), learner_node and recorder_node with that params file.
Launching again with the same `out` continues the run (`resume:=auto`): a new bag `bag_N/`, the learner
and the curriculum from their last complete checkpoint; a directory that cannot be continued is refused
in one line before any node starts. Any run directory is resumable by `goid train --resume`,
`goid launch --resume` and this file alike.
Without ROS 2, `goid launch` starts the same processes.

Shutdown goes in the order that keeps the last checkpoint (SHUTDOWN_STAGES): when the learner exits
(training done, or SIGINT) the curriculum and the sim get SIGINT, once both are gone the recorder,
and once it is gone the launch ends. A node that exits first (a crash) starts the same chain at the
learner. On Ctrl-C the terminal's SIGINT reaches every node at once (ros2 launch then sends none of
its own); the nodes themselves keep the order (the curriculum answers the learner's last checkpoint
request, the sim aborts its collect) and each stops within 2 s, well inside sigterm_timeout.

The ordering is plain functions (`shutdown_stage`, `to_signal`) so it can be tested without ROS 2;
`launch` and `launch_ros` are imported only when the description is generated.
"""

import json
import os
import signal
import subprocess

PACKAGE = "goid_curriculum"
LAUNCH_ARGUMENTS = ("out", "resume", "env", "method", "labeling", "seed", "iterations")
HELD = []  # the `goid prepare-launch --hold` processes locking the run directory until this process ends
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


def prepare_run(goid, arguments):
    """Prepare the run directory with the installed `goid` (the nodes' Python); its JSON line as a dict.

    Not an import: ros2 launch runs this file in ROS 2's own Python, which need not have the project's
    dependencies. The `goid prepare-launch --hold` process keeps the directory locked while this process
    lives (its standard input is our pipe, kept open in HELD); a refusal is one line, before any node starts.
    """
    command = [goid, "prepare-launch", arguments.get("out", ""), "--hold"]
    for name, value in arguments.items():
        if name != "out":
            command += [f"--{name}", value]
    try:
        process = subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                   text=True)
    except OSError as error:
        raise RuntimeError(f"goid_curriculum: cannot run {goid} ({error.strerror or error}); build the package "
                           "with colcon from the project's venv, as its README says") from None
    line = process.stdout.readline()
    if not line:
        error = process.stderr.read().strip().splitlines() or [f"{goid} exited {process.wait()}"]
        process.wait()
        raise RuntimeError(f"goid_curriculum: {error[-1].split(': error: ', 1)[-1]}")
    HELD.append(process)
    return json.loads(line)


def nodes(context):
    """The four nodes, from the run directory's params file (as `goid launch` writes it), shut down in order."""
    from ament_index_python.packages import get_package_prefix
    from launch.actions import EmitEvent, RegisterEventHandler
    from launch.event_handlers import OnProcessExit
    from launch.events import Shutdown, matches_action
    from launch.events.process import SignalProcess
    from launch.substitutions import LaunchConfiguration
    from launch_ros.actions import Node

    def argument(name):
        return LaunchConfiguration(name).perform(context)

    goid = os.path.join(get_package_prefix(PACKAGE), "lib", PACKAGE, "goid")
    prepared = prepare_run(goid, {name: argument(name) for name in LAUNCH_ARGUMENTS})
    params_file = prepared["params_file"]
    print(f"goid_curriculum: {'resuming' if prepared['resumed'] else 'new'} run {prepared['run_dir']}, "
          f"bag {prepared['bag']}", flush=True)

    def node(executable, name, **kwargs):
        return Node(package=PACKAGE, executable=executable, name=name, parameters=[str(params_file)],
                    sigterm_timeout=SIGTERM_TIMEOUT_S.get(name, DEFAULT_SIGTERM_TIMEOUT_S), **kwargs)

    actions = {
        "recorder": node("recorder_node", "recorder"),
        "curriculum": node("curriculum_node", "curriculum"),
        "sim_node": node("sim_node", "sim_node", namespace="sim"),
        "learner": node("learner_node", "learner"),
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
        DeclareLaunchArgument("env", default_value="",
                              description="point_mass_multipath (a new run's default) | point_mass_cross | free_ant "
                                          "| maze_ant | free_ant_rk4 | maze_ant_rk4 | free_ant_20hz | maze_ant_20hz "
                                          "| point_nd2 ... point_nd6; a resumed run keeps its own"),
        DeclareLaunchArgument("method", default_value="",
                              description="perturbation (default) | goalgan | trajectory | uniform | oracle"),
        DeclareLaunchArgument("labeling", default_value="", description="training (default) | rollouts"),
        DeclareLaunchArgument("seed", default_value="", description="0 by default"),
        DeclareLaunchArgument("iterations", default_value="", description="500 by default; a resume may raise it"),
        DeclareLaunchArgument("out", default_value="bags/launch", description="run directory"),
        DeclareLaunchArgument("resume", default_value="auto",
                              description="auto: continue out if it holds a run (next bag bag_N), else start "
                                          "one; true: continue it; false: a new run only"),
        OpaqueFunction(function=nodes),
    ])
