<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>backlash_estimator</name>
  <version>0.1.0</version>
  <description>Event-based pulse prefilters, switched Kalman filter for the backlash size and switched EKF for the powertrain state and the position in the backlash gap (Lagerberg and Egardt, Papers IV-VI); offline replay of recorded drives.</description>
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
  <!-- The nodes run without the simulator; the simulation tools (bench)
       import powertrain_sim and need it installed beside. -->
  <test_depend>powertrain_sim</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
