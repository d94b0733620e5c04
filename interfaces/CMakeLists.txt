cmake_minimum_required(VERSION 3.8)
project(goid_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(sensor_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/ExperienceBatch.msg"
  "msg/EpisodeOutcomes.msg"
  "srv/RequestGoals.srv"
  "srv/Collect.srv"
  "srv/Evaluate.srv"
  "srv/Checkpoint.srv"
  DEPENDENCIES sensor_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
