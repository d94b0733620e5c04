<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>goid_curriculum</name>
  <version>0.1.0</version>
  <description>Goal-conditioned RL with an automatic curriculum of randomly perturbed goals of intermediate difficulty (GOID), as a ROS 2 node graph.</description>
  <maintainer email="dev@goid-curriculum.invalid">goid_curriculum developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>goid_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>action_msgs</exec_depend>
  <exec_depend>unique_identifier_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rmw_cyclonedds_cpp</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-pytorch-pip</exec_depend>
  <exec_depend>python3-mujoco-pip</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <!-- pip-only, no rosdep key: cyclonedds (pinned 11.0.1), mcap, mcap-ros2-support, safetensors,
       threadpoolctl, zstandard. requirements.txt installs them (and the rest) into the venv that
       runs the nodes; README "With ROS 2 tools" shows the venv for ros2 run / ros2 launch. -->

  <test_depend>python3-pytest</test_depend>
  <!-- the suite also uses pytest-timeout, hypothesis, ruff, gymnasium (requirements-dev.txt, pip) -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
