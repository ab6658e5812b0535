<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>flash_ros</name>
  <version>0.1.0</version>
  <description>Flash: fast and light motion prediction with Bayesian inverse planning and learned motion profiles, for ROS 2 Jazzy.</description>
  <maintainer email="maintainers@flash-ros.dev">flash_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- rosdep keys only (ROS packages, rosdistro's python.yaml); the pip-only dependencies (rosbags,
       mcap, mcap-ros2-support, pyxodr, lanelet2, numba: tested at 0.68.1, Noble's apt numba not
       tried) are listed with their pins in requirements.txt. torch is not a
       run dependency: the node runs the experts in numpy and numba; only `train` imports torch (pip). -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>flash_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- what the pip-only rosbags and pyxodr need and rosdep has (README: the pip-only packages go in with no deps) -->
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-shapely</exec_depend>
  <exec_depend>python3-lxml</exec_depend>
  <exec_depend>python3-rich</exec_depend>
  <exec_depend>python3-ruamel.yaml</exec_depend>
  <exec_depend>python3-typing-extensions</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
