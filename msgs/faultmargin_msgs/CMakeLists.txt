cmake_minimum_required(VERSION 3.8)
project(faultmargin_msgs)

find_package(ament_cmake REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)
find_package(rosidl_default_generators REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/PressureSchedule.msg"
  "msg/FailureForecast.msg"
  "msg/Decision.msg"
  DEPENDENCIES builtin_interfaces std_msgs
)

install(DIRECTORY launch config DESTINATION share/${PROJECT_NAME})

ament_export_dependencies(rosidl_default_runtime)
ament_package()
