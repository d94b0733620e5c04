cmake_minimum_required(VERSION 3.8)
project(goid_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(sensor_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(action_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/ExperienceBatch.msg"
  "msg/EpisodeOutcomes.msg"
  "srv/RequestGoals.srv"
  "srv/Collect.srv"
  "srv/Evaluate.srv"
  "srv/Checkpoint.srv"
  "action/ReachGoal.action"
  DEPENDENCIES sensor_msgs geometry_msgs action_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
