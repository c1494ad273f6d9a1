cmake_minimum_required(VERSION 3.8)
project(s2l_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(builtin_interfaces REQUIRED)

include(${CMAKE_CURRENT_SOURCE_DIR}/../cmake/fix_wheel_python_includes.cmake)
s2l_fix_wheel_python_includes(builtin_interfaces std_msgs)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Energyscape.msg"
  "msg/SelectorState.msg"
  DEPENDENCIES std_msgs builtin_interfaces
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
