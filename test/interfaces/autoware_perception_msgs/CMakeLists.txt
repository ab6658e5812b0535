# TEST ONLY. A stand-in for Autoware's autoware_perception_msgs (not installable from PyPI), with
# its package name, message names and field layout written from Autoware's documented field
# lists, so that the DDS type names and the CDR layout match the real package. Only the messages
# flash_ros reads and writes are here. Built by `make test-interfaces` into its own prefix; never
# installed beside flash_ros.
cmake_minimum_required(VERSION 3.8)
project(autoware_perception_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(std_msgs REQUIRED)
find_package(unique_identifier_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/ObjectClassification.msg"
  "msg/Shape.msg"
  "msg/TrackedObjectKinematics.msg"
  "msg/TrackedObject.msg"
  "msg/TrackedObjects.msg"
  "msg/PredictedPath.msg"
  "msg/PredictedObjectKinematics.msg"
  "msg/PredictedObject.msg"
  "msg/PredictedObjects.msg"
  DEPENDENCIES builtin_interfaces geometry_msgs std_msgs unique_identifier_msgs
)

ament_export_dependencies(rosidl_default_runtime)

# Wheel-based builds only: see interfaces/flash_msgs/CMakeLists.txt.
get_directory_property(_imported IMPORTED_TARGETS)
foreach(_target IN LISTS _imported)
  if(_target MATCHES "__rosidl_generator_py$")
    set_property(TARGET ${_target} PROPERTY INTERFACE_INCLUDE_DIRECTORIES "")
  endif()
endforeach()

ament_package()
