<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>backlash_controller</name>
  <version>0.1.0</version>
  <description>Driver-pedal arbiter and backlash controllers (industrial fixed wait, PID, PID with torque compensator, active switching, LQ, MPC) and open-loop optimal control (Lagerberg 2004, Papers I-III).</description>
  <maintainer email="maintainers@backlash-project.org">backlash maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>backlash_msgs</exec_depend>
  <exec_depend>backlash_common</exec_depend>
  <exec_depend>backlash_estimator</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- casadi (the ocp tool, IPOPT) and highspy (the mpc_b / mpc_c laws) have no rosdep keys:
       pip-installed from requirements/base.txt -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <!-- The nodes run without the simulator; the simulation tools (closed_loop, tune, evaluate, demo, bench)
       import powertrain_sim and need it installed beside. -->
  <test_depend>powertrain_sim</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
