"""ROS 2 launch file: the goid_curriculum graph on a machine with ROS 2 Jazzy.

    ros2 launch goid_curriculum goid_launch.py env:=point_mass_multipath method:=perturbation

Starts curriculum_node, sim_node (namespace /sim), learner_node and recorder_node with the
experiment's parameter file from config/, plus the command-line overrides below. Without ROS 2,
`goid launch` starts the same processes.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription

PACKAGE = "goid_curriculum"


def nodes(context):
    """The four nodes, configured from config/<env>.yaml and the launch arguments."""
    env = LaunchConfiguration("env").perform(context)
    params_file = os.path.join(get_package_share_directory(PACKAGE), "config", f"{env}.yaml")
    method = LaunchConfiguration("method").perform(context)
    labeling = LaunchConfiguration("labeling").perform(context)
    seed = int(LaunchConfiguration("seed").perform(context))
    iterations = int(LaunchConfiguration("iterations").perform(context))
    out = LaunchConfiguration("out").perform(context)
    return [
        Node(package=PACKAGE, executable="recorder_node", name="recorder",
             parameters=[params_file, {"output": os.path.join(out, "bag")}]),
        Node(package=PACKAGE, executable="curriculum_node", name="curriculum",
             parameters=[params_file, {"generator": method, "labeling": labeling, "seed": seed}]),
        Node(package=PACKAGE, executable="sim_node", name="sim_node", namespace="sim",
             parameters=[params_file, {"seed": seed}]),
        Node(package=PACKAGE, executable="learner_node", name="learner",
             parameters=[params_file, {"seed": seed, "iterations": iterations,
                                       "checkpoint_dir": os.path.join(out, "checkpoint")}]),
    ]


def generate_launch_description():
    """Launch arguments with the paper's defaults, then the nodes."""
    return LaunchDescription([
        DeclareLaunchArgument("env", default_value="point_mass_multipath",
                              description="point_mass_multipath | free_ant | maze_ant"),
        DeclareLaunchArgument("method", default_value="perturbation",
                              description="perturbation | goalgan | trajectory | uniform"),
        DeclareLaunchArgument("labeling", default_value="training", description="training | rollouts"),
        DeclareLaunchArgument("seed", default_value="0"),
        DeclareLaunchArgument("iterations", default_value="500"),
        DeclareLaunchArgument("out", default_value="bags/launch", description="run directory"),
        OpaqueFunction(function=nodes),
    ])
