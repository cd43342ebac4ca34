<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>backlash_common</name>
  <version>0.1.0</version>
  <description>What the in-vehicle nodes (prefilters, estimators, arbiter) and the simulator share: vehicle parameter files, the estimators' design models, road load, pedal map and feed-forward torque, node helpers (parameters, QoS, diagnostics, executor), input checks (stamps, sequence counters), the project's parameter files. Depends on no other package of the project.</description>
  <maintainer email="maintainers@backlash-project.org">backlash maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
