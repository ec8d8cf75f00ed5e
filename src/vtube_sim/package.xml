<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>vtube_sim</name>
  <version>0.2.0</version>
  <description>vtube simulation: vehicle and motion capture models, the mocap-like sim node, the batch simulator and the benchmarks</description>
  <maintainer email="dev@vtube.local">vtube developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>vtube_msgs_py</exec_depend>
  <exec_depend>vtube_agent</exec_depend>
  <exec_depend>vtube_analysis</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
