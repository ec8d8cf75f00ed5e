<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>vtube_tube_server</name>
  <version>0.2.0</version>
  <description>vtube tube server: publishes the latched tube and its markers</description>
  <maintainer email="dev@vtube.local">vtube developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>vtube_msgs_py</exec_depend>
  <exec_depend>vtube_planning</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
