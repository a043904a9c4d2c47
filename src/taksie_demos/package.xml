<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>taksie_demos</name>
  <version>0.1.0</version>
  <description>Where demonstrations come from and go back out: teleoperation into the FR3 command contract, the episode recorder (rosbag2), the scripted teleoperator and demo generation for the sim, and bag replay.</description>
  <maintainer email="taksie@example.org">TaKSIE developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>taksie_common</exec_depend>
  <exec_depend>taksie_ros</exec_depend>
  <exec_depend>taksie_sim_bridge</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <!-- rosbags comes from PyPI (requirements.txt). -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
