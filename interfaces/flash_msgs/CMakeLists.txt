cmake_minimum_required(VERSION 3.8)
project(flash_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TrackedObject.msg"
  "msg/TrackedObjects.msg"
  "msg/AgentState.msg"
  "msg/TrajectoryPoint.msg"
  "msg/PredictedMode.msg"
  "msg/PredictedAgent.msg"
  "msg/PredictedAgents.msg"
  DEPENDENCIES builtin_interfaces std_msgs
)

ament_export_dependencies(rosidl_default_runtime)

# Wheel-based builds only (ROS 2 from PyPI): the wheels' exported *__rosidl_generator_py targets
# name the include folders of the machine that built them, which do not exist here, and CMake's
# generate step stops on them. The local Python and NumPy headers are found anyway, so the
# folders are cleared. Harmless with a system ROS install (the folders exist there and are
# found again through the same find_package calls).
get_directory_property(_flash_imported IMPORTED_TARGETS)
foreach(_target IN LISTS _flash_imported)
  if(_target MATCHES "__rosidl_generator_py$")
    set_property(TARGET ${_target} PROPERTY INTERFACE_INCLUDE_DIRECTORIES "")
  endif()
endforeach()

# Sourced by install/setup.bash: when this was built by a venv's Python (ROS 2 from PyPI wheels), put the
# venv on AMENT_PREFIX_PATH (`ros2 launch` finds launch's XML grammar through the ament index) and its
# bin/ on PATH (`ros2`). A no-op with a ROS 2 installation (its Python is not a venv).
find_package(Python3 REQUIRED COMPONENTS Interpreter)
ament_environment_hooks("${CMAKE_CURRENT_SOURCE_DIR}/venv_hook.sh.in")

ament_package()
