<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>vtube_analysis</name>
  <version>0.2.0</version>
  <description>vtube analysis: rosbag2 I/O through rosbags (no rclpy), run metrics, reports and figures</description>
  <maintainer email="dev@vtube.local">vtube developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>vtube_msgs_py</exec_depend>
  <exec_depend>vtube_planning</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- rosbags and mcap have no rosdep keys; they are installed from PyPI (requirements.txt). -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
