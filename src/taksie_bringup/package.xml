<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>taksie_bringup</name>
  <version>0.1.0</version>
  <description>The TaKSIE graph in one command (a YAML-driven process runner standing in for ros2 launch) and its closed-loop evaluation in the sim.</description>
  <maintainer email="taksie@example.org">TaKSIE developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>taksie_common</exec_depend>
  <exec_depend>taksie_ros</exec_depend>
  <exec_depend>taksie_sim_bridge</exec_depend>
  <exec_depend>taksie_demos</exec_depend>
  <exec_depend>taksie_learning</exec_depend>
  <exec_depend>taksie_generator</exec_depend>
  <exec_depend>taksie_evaluator</exec_depend>
  <exec_depend>taksie_policy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
