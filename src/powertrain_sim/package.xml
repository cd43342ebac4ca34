<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>powertrain_sim</name>
  <version>0.1.0</version>
  <description>Simulated automotive powertrain with backlash (Lagerberg 2004, Nordin et al. 1997): two inertias, flexible shaft with the physical backlash model, engine lag and delay, road load, tooth-wheel pulse sensors and ECS signal; vehicle parameter files and driving scenarios.</description>
  <maintainer email="maintainers@backlash-project.org">backlash maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>backlash_msgs</exec_depend>
  <exec_depend>backlash_common</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
