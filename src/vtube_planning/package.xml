<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>vtube_planning</name>
  <version>0.2.0</version>
  <description>vtube planning: tubes and exit areas planned from occupancy maps (no rclpy)</description>
  <maintainer email="dev@vtube.local">vtube developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>vtube_msgs_py</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-pil</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
