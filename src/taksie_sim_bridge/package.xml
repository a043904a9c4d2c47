<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>taksie_sim_bridge</name>
  <version>0.1.0</version>
  <description>PyBullet stand-in for the Franka Research 3 driver stack (franka_ros2 + CRISP/MoveIt Servo contracts) on a CALVIN-like desk, with a static RGB camera.</description>
  <maintainer email="taksie@example.org">TaKSIE developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>taksie_common</exec_depend>
  <exec_depend>taksie_ros</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-pil</exec_depend>
  <!-- pybullet comes from PyPI (requirements.txt); rosdep has no key for it. -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
