cmake_minimum_required(VERSION 3.8)
project(softtrack_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Cycle.msg"
  "msg/JointCycle.msg"
  "msg/Event.msg"
  "msg/LoopTiming.msg"
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
