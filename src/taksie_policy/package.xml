<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>taksie_policy</name>
  <version>0.1.0</version>
  <description>TaKSIE's goal-conditioned diffusion policy (D-GCBC) and its language-conditioned baseline (D-LCBC): training from bags and the node that streams end-effector and gripper commands.</description>
  <maintainer email="taksie@example.org">TaKSIE developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>taksie_common</exec_depend>
  <exec_depend>taksie_ros</exec_depend>
  <exec_depend>taksie_learning</exec_depend>
  <exec_depend>taksie_sim_bridge</exec_depend>  <!-- bench: the policy node against the sim -->
  <exec_depend>python3-numpy</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
