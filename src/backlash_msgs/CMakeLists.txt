cmake_minimum_required(VERSION 3.8)
project(backlash_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/PulseEvents.msg"
  "msg/EngineTorque.msg"
  "msg/TorqueRequest.msg"
  "msg/DriverDemand.msg"
  "msg/AngleEstimates.msg"
  "msg/BacklashSize.msg"
  "msg/PowertrainStates.msg"
  "msg/ControllerStatus.msg"
  "msg/PlantTruth.msg"
  "msg/CanFrame.msg"
  DEPENDENCIES std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
