<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>vtube_bringup</name>
  <version>0.2.0</version>
  <description>vtube bringup: the launcher (process supervision, ROS environment, live monitor) and the rosbag2 recorder</description>
  <maintainer email="dev@vtube.local">vtube developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>vtube_msgs_py</exec_depend>
  <exec_depend>vtube_agent</exec_depend>
  <exec_depend>vtube_analysis</exec_depend>
  <exec_depend>vtube_tube_server</exec_depend>
  <exec_depend>vtube_sim</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- rosbags and foxglove-sdk have no rosdep keys; they are installed from PyPI. -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
